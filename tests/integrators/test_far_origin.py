"""Every method renders a scene translated far from the world origin within noise of the
untranslated scene: the thresholds that compare positions or directions are relative to the
coordinates' magnitude (ulps), not absolute. Two scenes with different emitter shapes: the
gold ring under a small sphere emitter (tests/data/gold-ring-sphere.xml) and the built-in ring
under its small square light. Where float32 walks cannot resolve the casters, a warning names
--fp64, and float64 walks then pass the same test.

The tolerance comes from the per-seed spread: two seeds of the untranslated scene give the
per-pixel variance (half the mean squared difference of the two images), hence the standard
error of the difference of two image means; the translated scene, rendered with a third seed,
must be within Z_MAX standard errors of the untranslated one, for the image, the caustic layer
and the rest of the image.
"""

import warnings
from pathlib import Path

import numpy as np
import pytest

from causticl.rendering.engine import render
from causticl.scene import load_scene
from causticl.scene.precision import float32_walk_warning
from causticl.scene.transform import translate_scene

DATA = Path(__file__).resolve().parent.parent / "data"
W, H = 48, 36
SPP = 4
# Standard errors a translated mean may be off: 4 leaves a false alarm at 6e-5 per comparison.
Z_MAX = 4.0
METHODS = ("pt", "sms", "sms-unbiased", "mnee", "reuse")
_cache: dict = {}


def _scene(name):
    if name == "sphere":
        return load_scene(DATA / "gold-ring-sphere.xml", width=W, height=H)
    return load_scene("ring", width=W, height=H)


def _direction(offset):
    return np.array([1.0, 0.7, -0.4]) * offset


def _render(scene, method, seed, fp64=False):
    r = render(scene, method=method, spp=SPP, seed=seed, progress=False, caustics_layer=True, walk_fp64=fp64)
    return np.asarray(r.image, np.float64).mean(-1), np.asarray(r.caustic, np.float64).mean(-1), r.stats


def _baseline(name, method):
    key = (name, method)
    if key not in _cache:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            a = _render(_scene(name), method, 11)
            b = _render(_scene(name), method, 12)
        _cache[key] = (a, b)
    return _cache[key]


def _z(x, a, b):
    """z of mean(x) - mean(a) against the standard error from the spread of seeds a and b."""
    n = a.size
    var_pix = 0.5 * np.mean((a - b) ** 2)
    se = np.sqrt(2.0 * var_pix / n)
    d = x.mean() - a.mean()
    return d / se if se > 0 else (0.0 if d == 0 else np.inf)


def check_far(name, method, offset, fp64=False):
    (img_a, cau_a, _), (img_b, cau_b, _) = _baseline(name, method)
    far = translate_scene(_scene(name), _direction(offset))
    img, cau, stats = _render(far, method, 13, fp64)
    z_img, z_cau = _z(img, img_a, img_b), _z(cau, cau_a, cau_b)
    # The rest of the image (direct light and diffuse interreflection) is far less noisy than the
    # caustic paths: its own test has the power to see a loss of light to offsets or shadow rays.
    z_rest = _z(img - cau, img_a - cau_a, img_b - cau_b)
    fails = {k: v for k, v in stats.get("manifold", {}).get("failures", {}).items() if v}
    print(f"{name} {method} {offset:g}{' fp64' if fp64 else ''}: mean {img.mean():.5f} vs {img_a.mean():.5f} (z {z_img:+.2f}), "
          f"caustic {cau.mean():.5f} vs {cau_a.mean():.5f} (z {z_cau:+.2f}), rest z {z_rest:+.2f}, failures {fails}")
    assert abs(z_img) < Z_MAX and abs(z_cau) < Z_MAX and abs(z_rest) < Z_MAX, (z_img, z_cau, z_rest)
    return stats


def test_float32_warning_names_fp64():
    near = _scene("sphere")
    assert float32_walk_warning(near) is None
    assert float32_walk_warning(translate_scene(near, _direction(1e4))) is None
    msg = float32_walk_warning(translate_scene(near, _direction(1e5)))
    assert msg is not None and "--fp64" in msg and "\n" not in msg
    with pytest.warns(RuntimeWarning, match="--fp64"):
        render(translate_scene(near, _direction(1e5)), method="mnee", spp=1, seed=1, progress=False)


@pytest.mark.parametrize("method", ["pt", pytest.param("sms-unbiased", marks=pytest.mark.slow)])
def test_far_origin_sphere_1e4(method):
    check_far("sphere", method, 1e4)


@pytest.mark.slow
@pytest.mark.parametrize("offset", [1e3, 1e4, 1e5])
@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("name", ["sphere", "rectangle"])
def test_far_origin(name, method, offset):
    scene = translate_scene(_scene(name), _direction(offset))
    needs_fp64 = method != "pt" and float32_walk_warning(scene) is not None
    check_far(name, method, offset, fp64=needs_fp64)
