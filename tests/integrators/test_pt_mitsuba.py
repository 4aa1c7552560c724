"""causticl's path tracer against Mitsuba 3's `path` integrator on the same XML files:
per-block agreement within both renders' own variance, and equal image means."""

import numpy as np
import pytest
from conftest import REPO
from mitsuba_oracle import agreement, render_mitsuba

from causticl.rendering.engine import render
from causticl.scene import load_scene

RUNS = 8
SPP = 128
SCENES = {
    # name: (width, height, Mitsuba parameters giving that size)
    "box": (48, 48, {"res": "48"}),
    "gold-ring": (64, 48, {"width": "64", "height": "48"}),
    "glass-sphere": (64, 48, {"width": "64", "height": "48"}),
    "rough-plane": (64, 48, {"width": "64", "height": "48"}),
}


# box and rough-plane run in the slow set: the other two cover the same kernels at lower cost.
@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.slow) if n in ("box", "rough-plane") else n for n in sorted(SCENES)])
def test_pt_agrees_with_mitsuba(name, cl_device):
    w, h, params = SCENES[name]
    path = REPO / "scenes" / f"{name}.xml"
    scene = load_scene(path, width=w, height=h)
    ours = [render(scene, method="pt", spp=SPP, seed=1000 + k, device=cl_device, progress=False).image.astype(np.float64) for k in range(RUNS)]
    theirs = [render_mitsuba(path, SPP, seed=k, **params) for k in range(RUNS)]
    a = agreement(ours, theirs, block=8)
    assert a["max_abs_z"] < a["threshold"], a
    assert abs(a["mean_a"] - a["mean_b"]) < 4.0 * a["mean_se"] + 1e-4, a
