"""Variance parity with Mitsuba 3 on the suite of bench/pt_throughput.py (one XML scene per
emitter and BSDF family): causticl's path tracer at 64 spp has the mean of a long Mitsuba 3
`scalar_rgb` reference and at most 1.1x the RMSE of Mitsuba's own 64-spp renders against it, over
32 independent runs of each. Over 32 runs the ratio of two equal variances still spreads by about
10 % on the caustic scenes (their MSE is dominated by rare bright samples), so the test asks that
the ratio is not significantly above 1.1 (the 5th percentile of its bootstrap interval) and
fails outright above RATIO_CEILING; the bench prints the point estimates."""

import importlib.util
import shutil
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
# Far above the spread of 32 runs at equal variance, far below any real sampling defect (area
# sampling of a small sphere emitter was 28x).
RATIO_CEILING = 1.25


@pytest.mark.slow
@pytest.mark.parametrize("name", list(BENCH.SUITE))
def test_pt_variance_parity_with_mitsuba(name, tmp_path):
    path = BENCH.SUITE[name]
    if path.parent == BENCH.PARITY:  # with the image files it names, written outside the tree
        path = Path(shutil.copy(path, tmp_path))
        BENCH.write_assets(tmp_path)
    w, h = BENCH.size_of(path, 64)
    m = BENCH.parity(path, w, h, spp=64, runs=32, ref_spp=4096)
    m.pop("_ref"), m.pop("_noise")
    print(name, m)
    assert abs(m["mean ratio"] - 1.0) < 4 * m["mean se"] + 2e-3
    assert m["5%"] <= BENCH.PARITY_BOUND
    assert m["rmse ratio"] <= RATIO_CEILING
