"""Variance parity with Mitsuba 3 on the suite of bench/pt_throughput.py (one XML scene per
emitter and BSDF family): causticl's path tracer at 64 spp has the mean of a long Mitsuba 3
`scalar_rgb` reference and at most 1.1x the RMSE of Mitsuba's own 64-spp renders against it, over
32 independent runs of each."""

import importlib.util
import sys
from pathlib import Path

import pytest

pytest.importorskip("mitsuba")
REPO = Path(__file__).resolve().parent.parent.parent


def _bench():
    sys.path.insert(0, str(REPO / "bench"))
    spec = importlib.util.spec_from_file_location("pt_throughput", REPO / "bench" / "pt_throughput.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


BENCH = _bench()


@pytest.mark.slow
@pytest.mark.parametrize("name", list(BENCH.SUITE))
def test_pt_variance_parity_with_mitsuba(name):
    BENCH.write_assets()
    path = BENCH.SUITE[name]
    w, h = BENCH.size_of(path, 64)
    m = BENCH.parity(path, w, h, spp=64, runs=32, ref_spp=4096)
    m.pop("_ref")
    print(name, m)
    assert abs(m["mean ratio"] - 1.0) < 4 * m["mean se"] + 2e-3
    assert m["rmse ratio"] <= BENCH.PARITY_BOUND
