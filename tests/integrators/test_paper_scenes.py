"""The paper's scenes with every SMS method (issues 5 and 7): finite images, and caustics where path
tracing shows only scattered fireflies."""

import numpy as np
import pytest

from causticl.rendering.engine import render
from causticl.scene import load_scene

SIZE = (64, 36)


@pytest.mark.parametrize("name", ["ring", pytest.param("plane", marks=pytest.mark.slow), pytest.param("sphere", marks=pytest.mark.slow)])
def test_sms_methods_show_the_caustic_pt_misses(name):
    sc = load_scene(name, width=SIZE[0], height=SIZE[1])
    pt = render(sc, method="pt", spp=4, caustics_layer=True, progress=False)
    assert pt.stats["nonfinite_samples"] == 0
    pt_cover = (pt.caustic.max(axis=2) > 0).mean()
    for method in ("sms", "sms-unbiased", "mnee"):
        r = render(sc, method=method, spp=4, caustics_layer=True, progress=False)
        assert r.stats["nonfinite_samples"] == 0, method
        assert np.all(np.isfinite(r.image))
        assert r.stats["manifold"]["successes"] > 0, method
        cover = (r.caustic.max(axis=2) > 0).mean()
        # SMS fills the caustic region; PT at the same spp only hits it by chance.
        assert cover > 2.0 * pt_cover and cover > 0.01, (method, cover, pt_cover)


@pytest.mark.parametrize("name", ["ring", pytest.param("ring-normalmapped", marks=pytest.mark.slow), pytest.param("plane", marks=pytest.mark.slow), pytest.param("sphere", marks=pytest.mark.slow), pytest.param("slab", marks=pytest.mark.slow), pytest.param("plane-rough", marks=pytest.mark.slow)])
def test_reuse_renders_are_finite(name):
    sc = load_scene(name, width=SIZE[0], height=SIZE[1])
    r = render(sc, method="reuse", spp=2, progress=False)
    assert r.stats["nonfinite_samples"] == 0
    assert np.all(np.isfinite(r.image))
    assert r.stats["reuse"]["stored_paths"] > 0
