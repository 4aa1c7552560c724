"""SMS estimators against path tracing and Mitsuba 3 (issues 5 and 6): unbiased SMS agrees with
PT within both renders' variance where PT converges; biased SMS gains energy with M."""

import numpy as np
import pytest
from conftest import REPO
from mitsuba_oracle import agreement, render_mitsuba

from causticl.rendering.engine import render
from causticl.scene import load_scene

W, H = 64, 48
RUNS = 6


def _runs(scene, method, spp, seed0, **kw):
    return [render(scene, method=method, spp=spp, seed=seed0 + k, progress=False, **kw) for k in range(RUNS)]


def _images(results):
    return [r.image.astype(np.float64) for r in results]


@pytest.mark.parametrize("name", [pytest.param("gold-ring", marks=pytest.mark.slow), pytest.param("rough-plane", marks=pytest.mark.slow)])
def test_unbiased_sms_agrees_with_pt(name):
    scene = load_scene(REPO / "scenes" / f"{name}.xml", width=W, height=H)
    sms = _runs(scene, "sms-unbiased", 24, 100)
    pt = _runs(scene, "pt", 128, 200)
    assert all(r.stats["nonfinite_samples"] == 0 for r in sms)
    assert sum(r.stats["manifold"]["successes"] for r in sms) > 1000  # SMS did find the caustic
    a = agreement(_images(sms), _images(pt))
    assert a["max_abs_z"] < a["threshold"], a
    assert abs(a["mean_a"] - a["mean_b"]) < 4 * a["mean_se"], a


@pytest.mark.slow
@pytest.mark.parametrize("name", ["gold-ring", "rough-plane", "glass-sphere"])
def test_unbiased_sms_agrees_with_mitsuba(name):
    path = REPO / "scenes" / f"{name}.xml"
    scene = load_scene(path, width=W, height=H)
    sms = _runs(scene, "sms-unbiased", 32, 300)
    mi = [render_mitsuba(path, 256, seed=k, width=str(W), height=str(H)) for k in range(RUNS)]
    a = agreement(_images(sms), mi)
    assert a["max_abs_z"] < a["threshold"], a
    assert abs(a["mean_a"] - a["mean_b"]) < 4 * a["mean_se"], a


@pytest.mark.slow
def test_unbiased_sms_two_vertex_chain_agrees_with_pt():
    """The glass sphere on a floor: floor -> enter -> leave -> light, a chain on one shape."""
    scene = load_scene(REPO / "scenes" / "glass-sphere.xml", width=W, height=H)
    sms = _runs(scene, "sms-unbiased", 32, 400)
    assert max(r.stats["features"].count("MAX_CHAIN") for r in sms) == 1
    pt = _runs(scene, "pt", 256, 500)
    a = agreement(_images(sms), _images(pt))
    assert a["max_abs_z"] < a["threshold"], a
    assert abs(a["mean_a"] - a["mean_b"]) < 4 * a["mean_se"], a


@pytest.mark.slow
def test_biased_sms_energy_grows_with_trials():
    """Biased SMS loses the solutions its M trials miss (paper eq. 2): more trials, more energy,
    up to the unbiased estimate."""
    scene = load_scene(REPO / "scenes" / "gold-ring.xml", width=48, height=36)
    means, ses = [], []
    for m in (1, 4, 16):
        scene.sms.trials = m
        imgs = _images(_runs(scene, "sms", 8, 600 + 10 * m))
        per_run = np.array([x.mean() for x in imgs])
        means.append(per_run.mean())
        ses.append(per_run.std(ddof=1) / np.sqrt(RUNS))
    unb = np.array([x.mean() for x in _images(_runs(scene, "sms-unbiased", 16, 700))])
    for i in range(len(means) - 1):
        assert means[i + 1] > means[i] - 3 * np.hypot(ses[i], ses[i + 1]), (means, ses)
    assert means[0] < means[-1]
    assert means[-1] < unb.mean() + 3 * np.hypot(ses[-1], unb.std(ddof=1) / np.sqrt(RUNS)), (means, unb.mean())


@pytest.mark.slow
def test_unbiased_sms_slab_with_a_large_light_agrees_with_pt():
    """The Slab's double refraction (floor -> bumpy pane -> flat pane -> light) with its light
    made 20 times wider (and as much dimmer per area), so that path tracing converges too."""
    scene = load_scene("slab", width=48, height=27)
    light = next(s for s in scene.shapes if s.emitter is not None)
    grow = 20.0
    light.to_world = light.to_world.copy()
    light.to_world[:3, :2] *= grow
    scene.emitters[light.emitter].radiance = scene.emitters[light.emitter].radiance / grow**2
    sms = _runs(scene, "sms-unbiased", 16, 800)
    assert sum(r.stats["manifold"]["successes"] for r in sms) > 1000
    pt = _runs(scene, "pt", 512, 900)
    a = agreement(_images(sms), _images(pt), block=6)
    assert a["max_abs_z"] < a["threshold"], a
    assert abs(a["mean_a"] - a["mean_b"]) < 4 * a["mean_se"], a
