"""The geometry clamp at caustic folds: its defaults per method, its cost made visible (the stat
manifold.clamped_weight_fraction and the `clamped` layer), and render.outliers=reweight, the
consistent alternative that converges to the unclamped image."""

import numpy as np
import pytest

from causticl.integrators.sms import sms_config
from causticl.rendering import outliers
from causticl.rendering.engine import render
from causticl.scene import load_scene
from causticl.scene.checks import METHODS
from causticl.scene.formats.toml_writer import dumps_toml
from causticl.scene.model import SMSParams

LUMA = np.array([0.2126, 0.7152, 0.0722])


def _energy(img: np.ndarray) -> float:
    return float((img.astype(np.float64) @ LUMA).mean())


def test_defaults_per_method():
    clamped = {m: SMSParams().clamp_for(m) for m in METHODS}
    assert clamped == {"pt": False, "sms": True, "sms-unbiased": False, "mnee": True, "reuse": True}
    scene = load_scene("ring", width=8, height=6)
    assert scene.sms.clamp_geometry is None  # auto
    assert sms_config(scene, "sms")["clamp_geometry"][0] == 1
    assert sms_config(scene, "sms-unbiased")["clamp_geometry"][0] == 0
    off = load_scene("ring", width=8, height=6, **{"sms.clamp_geometry": "false"})
    on = load_scene("ring", width=8, height=6, **{"sms.clamp_geometry": True})
    assert not any(off.sms.clamp_for(m) for m in METHODS)
    assert all(on.sms.clamp_for(m) for m in METHODS)
    auto = load_scene("ring", width=8, height=6, **{"sms.clamp_geometry": "auto"})
    assert auto.sms.clamp_geometry is None


def test_toml_keeps_auto_and_explicit(tmp_path):
    scene = load_scene("ring", width=8, height=6)
    assert "clamp_geometry" not in dumps_toml(scene)
    for value in (True, False):
        scene.sms.clamp_geometry = value
        path = tmp_path / f"ring_{value}.toml"
        path.write_text(dumps_toml(scene))
        assert load_scene(path).sms.clamp_geometry is value


def _sms(scene, clamp, spp=4, seed=5, **kw):
    scene = load_scene(scene, **kw, **{"sms.clamp_geometry": clamp}) if isinstance(scene, str) else scene
    return render(scene, method="sms", spp=spp, seed=seed, progress=False, caustics_layer=True)


def test_clamp_that_never_triggers_changes_nothing():
    on, off = (_sms("plane", c, width=32, height=18) for c in (True, False))
    assert on.stats["manifold"]["clamped"] == 0
    assert on.stats["manifold"]["clamped_weight_fraction"] == 0.0
    assert np.array_equal(on.image, off.image) and np.array_equal(on.caustic, off.caustic)
    assert not on.clamped.any()


def _ring_fold_window(clamp):
    """A 24x24 window of the 240x180 ring where the cardioid's folds cross it."""
    scene = load_scene("ring", width=240, height=180, **{"sms.clamp_geometry": clamp})
    scene.camera.crop_offset, scene.camera.crop_size = (136, 56), (24, 24)
    return scene


def test_clamp_fraction_matches_the_energy_it_removes():
    on, off = (_sms(_ring_fold_window(c), c, spp=16) for c in (True, False))
    m = on.stats["manifold"]
    assert m["clamped"] > 0 and off.stats["manifold"]["clamped"] == 0
    assert not np.array_equal(on.image, off.image)
    # Same random streams, same solutions: the unclamped caustics are the clamped ones plus the
    # removed layer, pixel by pixel, up to float32 rounding of the sums.
    np.testing.assert_allclose(off.caustic, on.caustic + on.clamped, rtol=1e-4, atol=1e-6)
    # The stat is a share of the SMS path weight; the image difference a share of the caustics
    # layer, which also holds the (few) caustic paths path tracing finds beside SMS. Both in
    # luminance, so the light's colour does not enter; 2 % relative covers the PT share here.
    removed = (_energy(off.caustic) - _energy(on.caustic)) / _energy(off.caustic)
    assert removed > 0
    assert m["clamped_weight_fraction"] == pytest.approx(removed, rel=0.02)


def test_unbiased_method_does_not_clamp_by_default():
    r = render(load_scene("ring", width=24, height=18), method="sms-unbiased", spp=2, seed=1, progress=False, caustics_layer=True)
    assert r.stats["manifold"]["clamped"] == 0 and r.stats["manifold"]["clamped_weight_fraction"] == 0.0


def test_cascade_weights_are_one_where_the_counts_are_high():
    rng = np.random.default_rng(1)
    c = np.zeros((6, 7, 4, 3))
    c[..., 0, :] = rng.random((6, 7, 3))
    c[..., 2, :] = 64.0 * 10.0  # ten samples of cascade 2's size in every pixel
    c[3, 3, 3, :] = 512.0  # one lone sample of cascade 3's size
    w = outliers.weights(c, 1.0, 8.0)
    assert np.all(w[..., 0] == 1.0) and np.all(w[..., 2] == 1.0)
    # Its own count (1/9 over the 3x3) and cascade 2's ten samples a pixel, at 1/8 of its size.
    assert w[3, 3, 3] == 1.0
    c[..., 2, :] = 0.0
    assert outliers.weights(c, 1.0, 8.0)[3, 3, 3] == pytest.approx(1.0 / 9.0)
    out = outliers.reweight(c.reshape(-1, 4, 3), 7, 6, 1.0, 8.0).reshape(6, 7, 3)
    np.testing.assert_allclose(out[0, 0], c[0, 0].sum(axis=0))


def _ring_caustic(spp, seed, outl):
    scene = load_scene("ring", width=32, height=24, **{"sms.clamp_geometry": False, "render.outliers": outl})
    return render(scene, method="sms", spp=spp, seed=seed, progress=False, caustics_layer=True).caustic.astype(np.float64)


def _reweight_convergence(spps, ref_spp, seeds):
    ref = _ring_caustic(ref_spp, 99, "none")
    fold = ref.sum(-1) >= np.quantile(ref.sum(-1), 0.95)
    rows = {}
    for spp in spps:
        for outl in ("none", "reweight"):
            imgs = [_ring_caustic(spp, s, outl) for s in seeds]
            rows[spp, outl] = (
                np.sqrt(np.mean([np.mean((i - ref) ** 2) for i in imgs])),
                np.sqrt(np.mean([np.mean((i - ref)[fold] ** 2) for i in imgs])),
                abs(np.mean([_energy(i) for i in imgs]) / _energy(ref) - 1.0),
            )
    return rows


def _check_convergence(rows, spps):
    lo, hi = spps[0], spps[-1]
    # The error of the re-weighted image falls with spp, in RMSE and in caustic energy ...
    assert rows[hi, "reweight"][0] < rows[lo, "reweight"][0]
    assert rows[hi, "reweight"][2] < max(rows[lo, "reweight"][2], 0.01)
    # ... and, at few samples, the fold pixels' error is below the plain unclamped estimate's.
    assert rows[lo, "reweight"][1] < rows[lo, "none"][1]


@pytest.mark.slow
def test_reweight_converges_to_the_unclamped_image():
    spps = (4, 32)
    _check_convergence(_reweight_convergence(spps, 128, (1, 2, 3, 4)), spps)


@pytest.mark.slow
def test_reweight_converges_to_the_unclamped_image_long():
    spps = (4, 64, 256)
    rows = _reweight_convergence(spps, 2048, (1, 2, 3))
    _check_convergence(rows, spps)
    assert rows[64, "reweight"][0] < rows[4, "reweight"][0]
