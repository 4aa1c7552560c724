"""Light-sampling variance parity with Mitsuba 3 on a small sphere emitter over a rough mirror
(bench/sphere_light_variance.py): causticl PT at 256 spp has the mean of Mitsuba's long
reference and at most 1.1x the RMSE of Mitsuba 3 `scalar_rgb` at 256 spp against it."""

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("mitsuba")
REPO = Path(__file__).resolve().parent.parent.parent


def _bench():
    spec = importlib.util.spec_from_file_location("sphere_light_variance", REPO / "bench" / "sphere_light_variance.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.slow
def test_sphere_light_variance_parity_with_mitsuba():
    m = _bench().measure(spp=256, ref_spp=8192, runs=4)
    print(m)
    runs = np.array(m["mean_causticl_runs"])
    se = runs.std(ddof=1) / np.sqrt(len(runs))
    assert abs(m["mean_causticl"] - m["mean_ref"]) < 4 * se + 2e-3 * m["mean_ref"]
    assert m["rmse_ratio"] <= 1.1
