"""The command line and API contracts that scripts rely on (README; docs/architecture.md,
"Outputs and their contracts"): devices, render outputs and stats, determinism, kernel-build
failures."""

import json

import numpy as np
import pytest
from conftest import REPO

from causticl.commands import cli
from causticl.errors import DeviceError, InputError
from causticl.imageio import read_image, read_metadata, write_image
from causticl.opencl.device import select_devices
from causticl.rendering.engine import render
from causticl.scene import load_scene

DEVICE_FIELDS = {"name", "vendor", "version", "driver", "compute_units", "global_mem_bytes", "local_mem_bytes", "max_alloc_bytes", "fp64"}


def test_devices_json_lists_the_pocl_cpu(capsys):
    assert cli.main(["devices", "--json"]) == 0
    devs = json.loads(capsys.readouterr().out)["devices"]
    pocl = [d for d in devs if "Portable Computing Language" in d["platform"] and "CPU" in d["type"]]
    assert pocl, devs
    assert DEVICE_FIELDS <= set(pocl[0])
    assert pocl[0]["compute_units"] >= 1 and pocl[0]["global_mem_bytes"] > 0


def test_device_specs():
    cpu = select_devices("cpu")[0]
    assert select_devices(cpu.spec)[0].cl_device == cpu.cl_device
    assert select_devices("pthread")[0].cl_device == cpu.cl_device  # part of the name
    assert len(select_devices("cpu", split_devices=2)) == 2
    with pytest.raises(InputError, match="no device matches 'warp-drive'"):
        select_devices("warp-drive")


def test_render_writes_exr_with_metadata_png_and_stats(tmp_path):
    out, stats = tmp_path / "r.exr", tmp_path / "r.json"
    code = cli.main(["render", "gold-ring", "--spp", "4", "--width", "32", "--height", "24", "--method", "sms", "--caustics",
                     "-o", str(out), "--stats", str(stats), "--quiet"])
    assert code == 0
    img, caustic = read_image(out), read_image(out, layer="caustics")
    assert img.shape == (24, 32, 3) and caustic.shape == (24, 32, 3)
    assert np.all(caustic <= img + 1e-6) and caustic.max() > 0
    meta = read_metadata(out)
    assert meta["method"] == "sms" and meta["spp"] == "4" and "device" in meta and "version" in meta
    s = json.loads(stats.read_text())
    for k in ("scene", "method", "width", "height", "spp", "seed", "device", "time_s", "build_s", "cache_hit", "features", "device_bytes", "manifold", "nonfinite_samples"):
        assert k in s, k
    assert set(s["device"]) >= {"name", "platform", "version", "driver"}
    assert {"walks", "successes", "newton_iterations_mean", "newton_iterations_mean_stage1", "newton_iterations_mean_stage2", "failures"} <= set(s["manifold"])
    png = tmp_path / "r.png"
    assert cli.main(["render", "box", "--spp", "1", "--width", "16", "--height", "16", "-o", str(png), "--quiet"]) == 0
    assert read_image(png).shape == (16, 16, 3)


def test_reference_adds_error_and_progress(tmp_path):
    sc = load_scene(REPO / "scenes" / "box.xml", width=32, height=32)
    ref = render(sc, spp=64, seed=5, progress=False).image
    write_image(tmp_path / "ref.exr", ref)
    r = render(sc, spp=32, reference=tmp_path / "ref.exr", progress=False)
    e = r.stats["error"]
    assert e["rmse"] == pytest.approx(float(np.sqrt(np.mean((r.image.astype(np.float64) - ref) ** 2))), rel=1e-6)
    prog = r.stats["progress"]
    assert prog[-1]["rmse"] == pytest.approx(e["rmse"]) and prog[-1]["spp"] == 32
    assert [p["spp"] for p in prog] == sorted(p["spp"] for p in prog)


# reuse's bitwise repeatability is also checked by tests/portability (every method, every platform).
@pytest.mark.parametrize("method", ["pt", "sms", pytest.param("reuse", marks=pytest.mark.slow)])
def test_same_seed_same_image_bitwise(method):
    sc = load_scene(REPO / "scenes" / "gold-ring.xml", width=40, height=30)
    a = render(sc, method=method, spp=6, seed=3, progress=False).image
    b = render(sc, method=method, spp=6, seed=3, progress=False).image
    c = render(sc, method=method, spp=6, seed=4, progress=False).image
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


def test_failed_kernel_build_names_file_and_line(tmp_path, cl_env):
    from causticl.opencl import program

    device, ctx, _ = cl_env
    with pytest.raises(DeviceError) as exc:
        program.build(ctx, device, [("broken.cl", "__kernel void k(__global float* x) {\n    x[0] = undefined_thing;\n}\n")], {})
    assert "broken.cl:2" in str(exc.value) and "undefined_thing" in str(exc.value)


def test_cli_exit_status_3_on_a_build_failure(monkeypatch, capsys):
    from causticl.opencl import program

    def broken(*a, **k):
        raise DeviceError("kernel build failed for test device: pt.cl:1: error: simulated")

    monkeypatch.setattr(program, "build", broken)
    assert cli.main(["render", "box", "--spp", "1", "--width", "8", "--height", "8", "-o", "/tmp/never.exr", "--quiet"]) == 3
    assert "pt.cl:1" in capsys.readouterr().err
