"""`causticl bench devices --quick`: runs on the PoCL CPU device and writes every
field, with values that hold by construction of the workload (hits do not depend on the
work-group size, a cold cache misses and a warm one hits, the first device agrees with itself)."""

from __future__ import annotations

import json
import math

import pytest

from causticl.commands import cli
from causticl.commands.bench_devices import QUICK, TARGET_RMSE_FACTOR
from causticl.commands.report import time_to_rmse
from causticl.opencl.device import select_devices


# Every build of a bench is cold (empty caches, PyOpenCL's own too): minutes on 2 cores.
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    path = tmp_path_factory.mktemp("bench") / "devices.json"
    rc = cli.main(["bench", "devices", "--quick", "--json", str(path), "--device", "cpu"])
    assert rc == 0
    return json.loads(path.read_text())


def test_one_row_per_device_variant(bench):
    cpu = select_devices("cpu")[0]
    rows = bench["results"]
    assert [r["walk"] for r in rows] == (["fp32", "fp64"] if cpu.has_fp64 else ["fp32"])
    assert all(r["device"] == cpu.spec and "error" not in r for r in rows)
    assert (bench["width"], bench["height"], bench["spp"]) == (QUICK.width, QUICK.height, QUICK.spp)


def test_build_times_cold_and_cached(bench):
    for r in bench["results"]:
        b = r["build"]
        assert b["cold_cache_hit"] is False and b["cached_cache_hit"] is True
        assert b["cold_s"] > b["cached_s"] > 0.0
        assert r["first_launch_s"] > 0.0


def test_rays_per_work_group_size(bench):
    (entry,) = bench["devices"]
    sizes = [r["local_size"] for r in entry["rays"]]
    assert sizes == list(QUICK.local_sizes)
    for r in entry["rays"]:
        assert r["rays_per_s"] > 0 and r["first_launch_s"] > 0
        assert r["same_hits_as_first_size"] is True
        assert 0.0 < r["hit_fraction"] < 1.0
    for row in bench["results"]:
        assert row["rays_per_s"] == next(r["rays_per_s"] for r in entry["rays"] if r["local_size"] == bench["render_local_size"])


def test_walk_rates_and_time_to_target(bench):
    first = bench["results"][0]
    assert bench["target_rmse"] == pytest.approx(TARGET_RMSE_FACTOR * first["render"]["rmse"])
    for r in bench["results"]:
        rd = r["render"]
        assert rd["spp"] == QUICK.spp and rd["nonfinite_samples"] == 0
        assert rd["walks"] > 0
        assert rd["walks_per_s"] == pytest.approx(rd["walks"] / rd["time_s"])
        assert rd["newton_iterations_per_s"] == pytest.approx(rd["walks"] * rd["newton_iterations_mean"] / rd["time_s"])
        assert rd["progress"][-1]["rmse"] == rd["rmse"]
        t = r["time_to_target_s"]
        assert t is not None and 0.0 < t <= rd["time_s"]
        assert t == time_to_rmse(rd["progress"], bench["target_rmse"])


def test_portability_figures(bench):
    first, *others = bench["results"]
    assert first["rmse_to_first"] == 0.0 and first["portability_ratio"] == 0.0 and first["agrees"]
    for r in others:
        assert math.isfinite(r["rmse_to_first"]) and r["rmse_to_first"] >= 0.0
        assert r["portability_ratio"] == pytest.approx(r["rmse_to_first"] / r["render"]["rmse"])
        # Same seed, same device: float64 walks change a few paths, not the image's noise.
        assert r["agrees"], r


def test_bench_needs_a_subcommand(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["bench"])
    assert exc.value.code == 2
