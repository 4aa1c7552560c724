"""Every method renders a scene translated far from the world origin as it renders the
untranslated scene: the thresholds that compare positions or directions are relative to the
coordinates' magnitude (ulps), not absolute, and rays leave analytic surfaces from the hit itself
(geometry/ray.h). Two scenes with different emitter shapes: the gold ring under a small sphere
emitter (tests/data/gold-ring-sphere.xml) and the built-in ring under its small square light. Where
float32 walks cannot resolve the casters, a one-line warning names --fp64, and float64 walks then
pass the same test.

Paired seeds: the translated and the untranslated scene are rendered with the same SEEDS, so both
follow the same random numbers and their difference is what the translation changes (rounding),
plus the noise of the paths that rounding sends elsewhere. For the image, its caustic layer and the
rest of the image, the per-seed differences of the image means give a mean difference d and its
standard error se; the translated scene passes when |d| <= tol * mean + Z_MAX * se. An independent
third seed against the spread of two others, as this test had it before, has a standard error of
6 % of the SMS caustic at this size: it passed the 1.6-2.8 % loss of the caustic at 1e5 (float64
walks) and the 0.4-0.7 % more direct light at the ring's shadow edge that ray origins offset from
analytic surfaces caused. The paired differences' standard errors are 0.05-0.6 % of the caustic
(2 % for sms-unbiased and for pt's caustic through the sphere light) and 0.01 % of the rest.
"""

import warnings
from pathlib import Path

import numpy as np
import pytest

from causticl.commands import cli
from causticl.rendering.engine import render
from causticl.scene import load_scene
from causticl.scene.formats.toml_writer import save_toml
from causticl.scene.precision import float32_walk_warning
from causticl.scene.transform import translate_scene

DATA = Path(__file__).resolve().parent.parent / "data"
W, H = 48, 36
SPP = 4
SEEDS = tuple(range(11, 23))
# Standard errors the mean difference may be off beyond the tolerance: with 12 seeds (t, 11
# degrees of freedom) a false alarm is 5e-3 per comparison where the noise dominates, far less
# where the tolerance does.
Z_MAX = 3.5
# Rounding far from the origin moves the caustic's sharp edges (and its image in the ring's
# mirror) by ulps of the coordinates, 8e-3 at 1e5: measured, mnee within 0.2 % of the caustic,
# the others within 0.8 % at under 3 standard errors.
CAUSTIC_REL_TOL = 0.005
# ... and the shadow edges of the direct light: measured within 0.03 % of the rest of the image.
IMAGE_REL_TOL = 0.001
METHODS = ("pt", "sms", "sms-unbiased", "mnee", "reuse")
OFFSETS = (1e3, 1e4, 1e5)
_cache: dict = {}


def _scene(name):
    if name == "sphere":
        return load_scene(DATA / "gold-ring-sphere.xml", width=W, height=H)
    return load_scene("ring", width=W, height=H)


def _direction(offset):
    return np.array([1.0, 0.7, -0.4]) * offset


def _far(name, offset):
    return translate_scene(_scene(name), _direction(offset))


def _means(scene, method, fp64=False):
    """(image, caustic, rest) means per seed, shape (len(SEEDS), 3)."""
    out = []
    for seed in SEEDS:
        r = render(scene, method=method, spp=SPP, seed=seed, progress=False, caustics_layer=True, walk_fp64=fp64)
        img, cau = np.asarray(r.image, np.float64).mean(-1), np.asarray(r.caustic, np.float64).mean(-1)
        out.append((img.mean(), cau.mean(), (img - cau).mean()))
    return np.array(out), r.stats


def _near(name, method):
    if (name, method) not in _cache:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            _cache[(name, method)] = _means(_scene(name), method)[0]
    return _cache[(name, method)]


def check_far(name, method, offset, fp64=False):
    near = _near(name, method)
    with warnings.catch_warnings():
        # A render the test trusts must not be one the renderer warns about.
        warnings.filterwarnings("error", message="float32 cannot resolve")
        far, stats = _means(_far(name, offset), method, fp64)
    diff = far - near
    d, se, mean = diff.mean(0), diff.std(0, ddof=1) / np.sqrt(len(SEEDS)), near.mean(0)
    tol = np.array([IMAGE_REL_TOL, CAUSTIC_REL_TOL, IMAGE_REL_TOL]) * mean
    fails = {k: v for k, v in stats.get("manifold", {}).get("failures", {}).items() if v}
    line = ", ".join(
        f"{k} {m:.5f} {100 * x / m if m else 0:+.2f}% (z {x / s if s > 0 else 0:+.2f})"
        for k, m, x, s in zip(("image", "caustic", "rest"), mean, d, se)
    )
    print(f"{name} {method} {offset:g}{' fp64' if fp64 else ''}: {line}; failures {fails}")
    assert (np.abs(d) <= tol + Z_MAX * se).all(), line
    return d, se


def test_float32_warning_names_fp64(tmp_path, capsys):
    for name in ("sphere", "rectangle"):
        for offset in OFFSETS[:2]:
            assert float32_walk_warning(_far(name, offset)) is None
        msg = float32_walk_warning(_far(name, 1e5))
        assert msg is not None and "--fp64" in msg and "\n" not in msg
    far = _far("sphere", 1e5)
    msg = float32_walk_warning(far)
    with pytest.warns(RuntimeWarning, match="--fp64"):
        render(far, method="mnee", spp=1, seed=1, progress=False)
    # The command line prints it as one line of its own (with --fp64 it has nothing to say: the
    # slow tests render with walk_fp64 and no warning).
    path = tmp_path / "far.toml"
    save_toml(far, path)
    assert float32_walk_warning(load_scene(path)) == msg
    args = ["render", str(path), "--method", "mnee", "--spp", "1", "--width", "16", "--height", "12", "--quiet"]
    assert cli.main([*args, "-o", str(tmp_path / "a.exr")]) == 0
    lines = [ln for ln in capsys.readouterr().err.splitlines() if "--fp64" in ln]
    assert lines == [f"causticl: warning: {msg}"]


def test_a_flat_caster_turned_over_is_resolved_at_the_origin(tmp_path):
    """A rectangle turned over by its transform (rotate 180 degrees about x) keeps an extent of
    float64 round-off, 1e-15 of its size, across its plane: that is no size, and at the origin
    float32 resolves the rectangle."""
    from mitsuba_oracle import scene_header, write

    text = scene_header(16, 12, fov=40, lookat='origin="0, 0, 3" target="0, 0, 0"') + """
    <shape type="rectangle">
        <transform name="to_world"><scale value="2"/></transform>
        <bsdf type="diffuse"/>
    </shape>
    <shape type="rectangle">
        <transform name="to_world"><rotate x="1" angle="180"/><translate z="1"/></transform>
        <bsdf type="dielectric"/>
    </shape>
    <shape type="sphere">
        <point name="center" x="0" y="0" z="2"/><float name="radius" value="0.1"/>
        <emitter type="area"><rgb name="radiance" value="10"/></emitter>
    </shape>
</scene>
"""
    scene = load_scene(write(tmp_path, "turned.xml", text))
    assert float32_walk_warning(scene) is None


@pytest.mark.parametrize("method", ["pt", pytest.param("sms-unbiased", marks=pytest.mark.slow)])
def test_far_origin_sphere_1e4(method):
    check_far("sphere", method, 1e4)


@pytest.mark.slow
@pytest.mark.parametrize("offset", OFFSETS)
@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("name", ["sphere", "rectangle"])
def test_far_origin(name, method, offset):
    needs_fp64 = method != "pt" and float32_walk_warning(_far(name, offset)) is not None
    assert needs_fp64 == (offset == 1e5 and method != "pt")
    if needs_fp64:
        with pytest.warns(RuntimeWarning, match="--fp64"):
            render(_far(name, offset), method=method, spp=1, seed=1, progress=False)
    check_far(name, method, offset, fp64=needs_fp64)
