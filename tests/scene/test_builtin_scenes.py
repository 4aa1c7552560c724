"""The built-in scenes (scenes/*.toml, *.xml): every one renders; the paper's scenes carry the
reference files' cameras, lights, casters, receivers, materials, flags and render settings (the
numbers read from the scene files of the SMS reference implementation, Zeltner, Georgiev and
Jakob 2020, written out here), and their procedural normal maps and slab mesh have the slope
statistics of the reference textures and mesh."""

from __future__ import annotations

import fnmatch
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import tomllib
from scipy import ndimage

from causticl.errors import InputError
from causticl.normalmaps import procedural as textures
from causticl.normalmaps.pyramid import normalmap_from_normals
from causticl.paths import package_data_dir
from causticl.scene import load_scene, scenes
from causticl.scene.checks import LoadContext
from causticl.scene.formats.toml_format import parse_toml_scene
from causticl.upload import normalmaps as nm_upload

REPO = Path(__file__).resolve().parents[2]
SCENES = REPO / "scenes"
PAPER_SCENES = ["ring", "ring-normalmapped", "plane", "sphere", "slab", "plane-rough", "moving-light", "deforming"]
# The Plane and the scenes derived from it share its camera, light and caster.
PLANE_FAMILY = ["plane", "plane-rough", "moving-light", "deforming"]
SQRT_HALF = math.sqrt(0.5)
# Mitsuba's IOR table entries for bk7 and air (the reference glass and its surroundings).
BK7, AIR = 1.5046, 1.000277


def flags(s):
    """(caster, caster_multi, bouncer, receiver) after tag inference (untagged reads False)."""
    return tuple(bool(x) for x in (s.caster, s.caster_multi, s.bouncer, s.receiver))


def shape(scene, name):
    return next(s for s in scene.shapes if s.name == name)


def material(scene, s):
    return scene.materials[s.material]


def unit(v):
    v = np.asarray(v, np.float64)
    return v / np.linalg.norm(v)


def flat_shape_frame(s):
    """Centre, unit normal, dp_du, dp_dv and area of a rectangle from its to_world (Mitsuba's
    rectangle: local [-1, 1]^2 at z = 0, normal +z, uv = (local + 1) / 2)."""
    m = s.to_world
    centre = m[:3, 3]
    normal = unit(np.linalg.inv(m[:3, :3]).T @ np.array([0.0, 0.0, 1.0]))
    dp_du, dp_dv = 2.0 * m[:3, 0], 2.0 * m[:3, 1]
    return centre, normal, dp_du, dp_dv, float(np.linalg.norm(np.cross(dp_du, dp_dv)))


def map_slopes(mat, frame_blur: float = 0.0):
    """Level-0 slopes (H, W, 2) of a material's normal map as the renderer loads it."""
    loaded = nm_upload.normalmap_from_model(mat.normalmap)
    if frame_blur > 0.0:
        loaded = normalmap_from_normals(textures.blur_normalmap(loaded.normals, frame_blur))
    return loaded.pyramid.slopes[0]


def autocorr(a, d, axis):
    """Correlation of a with itself shifted d texels along axis (1: x, 0: y)."""
    a = a - a.mean()
    x, y = (a[:, :-d], a[:, d:]) if axis == 1 else (a[:-d], a[d:])
    return float((x * y).mean() / np.sqrt((x * x).mean() * (y * y).mean()))


def seam_ratio(s, axis):
    """Mean slope jump across the wrap edge over the mean between neighbours: about 1 for a
    tileable map, well above 1 where the wrap shows a seam."""
    edge = np.abs(np.take(s, 0, axis=axis) - np.take(s, -1, axis=axis)).mean()
    return float(edge / np.abs(np.diff(s, axis=axis)).mean())


# ---- every built-in scene renders ---------------------------------------------------------------


def test_the_paper_scenes_are_built_in():
    assert set(PAPER_SCENES) <= set(scenes())
    assert {"box", "gold-ring", "glass-sphere", "rough-plane"} <= set(scenes())


@pytest.mark.parametrize("name", scenes())
def test_renders_with_pt(name, cl_device):
    from causticl.rendering.engine import render

    scene = load_scene(name, width=64, height=36)
    result = render(scene, method="pt", spp=1, device=cl_device, progress=False)
    assert result.stats["nonfinite_samples"] == 0
    assert result.image.shape[:2] == (36, 64)
    assert np.isfinite(result.image).all()
    assert result.image.mean() > 0.01  # lit: the scene's light reaches the camera


@pytest.mark.parametrize("name", PAPER_SCENES)
def test_needs_no_files_outside_the_package(name):
    """Renderable on a fresh install: colour textures and normal maps are procedural, meshes lie
    in the package's scenes folder (the repository's in an editable install, the installed copy
    otherwise) and match pyproject's package-data patterns."""
    scene = load_scene(name)
    installed_scenes = package_data_dir("scenes").resolve()
    assert not scene.warnings
    for mat in scene.materials:
        assert mat.reflectance.kind != "bitmap"
        assert mat.normalmap is None or (mat.normalmap.filename is None and mat.normalmap.procedural is not None)
    patterns = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]["causticl.scenes"]
    for s in scene.shapes:
        if s.kind == "mesh":
            rel = Path(s.filename).resolve().relative_to(installed_scenes).as_posix()
            assert any(fnmatch.fnmatch(rel, p) for p in patterns), rel


# ---- cameras (the reference scene files' sensors) ------------------------------------------------

CAMERAS = {
    # name: origin, forward, up, fov, fov_axis, film, atol (the precision the values were read to)
    "ring": ((0, 40, 40), (0, -SQRT_HALF, -SQRT_HALF), (0, SQRT_HALF, -SQRT_HALF), 28.0, "larger", (720, 540), 1e-9),
    "ring-normalmapped": ((0, 40, 40), (0, -SQRT_HALF, -SQRT_HALF), (0, SQRT_HALF, -SQRT_HALF), 28.0, "larger", (720, 540), 1e-9),
    "plane": ((-3, 40, 40), (0, -SQRT_HALF, -SQRT_HALF), (0, SQRT_HALF, -SQRT_HALF), 25.0, "smaller", (1920, 1080), 1e-9),
    "plane-rough": ((-3, 40, 40), (0, -SQRT_HALF, -SQRT_HALF), (0, SQRT_HALF, -SQRT_HALF), 25.0, "smaller", (1080, 1080), 1e-9),
    "moving-light": ((-3, 40, 40), (0, -SQRT_HALF, -SQRT_HALF), (0, SQRT_HALF, -SQRT_HALF), 25.0, "smaller", (1920, 1080), 1e-9),
    "deforming": ((-3, 40, 40), (0, -SQRT_HALF, -SQRT_HALF), (0, SQRT_HALF, -SQRT_HALF), 25.0, "smaller", (1920, 1080), 1e-9),
    # lookat (10, 11, 10) -> (0, 0.5, 0): forward (-10, -10.5, -10) / 17.61, up its Gram-Schmidt partner of +y.
    "sphere": ((10, 11, 10), unit((-10, -10.5, -10)), unit(np.array([0, 1, 0]) - unit((-10, -10.5, -10))[1] * unit((-10, -10.5, -10))),
               48.0, "smaller", (1920, 1080), 1e-9),
    "slab": ((3.009096, 3.606013, 2.395111), (-0.655, -0.629, -0.419), (-0.525, 0.778, -0.346), 39.597752, "smaller", (1920, 1080), 1e-3),
}


@pytest.mark.parametrize("name", PAPER_SCENES)
def test_camera(name):
    origin, forward, up, fov, axis, film, atol = CAMERAS[name]
    cam = load_scene(name).camera
    np.testing.assert_allclose(cam.origin, origin, atol=1e-9)
    np.testing.assert_allclose(cam.forward, forward, atol=atol)
    np.testing.assert_allclose(cam.up, up, atol=atol)
    assert cam.fov == pytest.approx(fov, abs=1e-12) and cam.fov_axis == axis
    assert (cam.width, cam.height) == film and cam.crop_size is None
    assert cam.rfilter == "gaussian"
    if name != "slab":  # the slab's file leaves the clip planes at Mitsuba's defaults
        assert (cam.near_clip, cam.far_clip) == (1e-4, 1e6)


# ---- lights -------------------------------------------------------------------------------------

LIGHTS = {
    # name: centre, normal, area, radiance, caustic_emitter_multi (else _single), atol
    "ring": ((-12, 10, 8), (0, -1, 0), 0.04, 70000, False, 1e-9),
    "plane": ((-27.83, 25.00, 33.17), (0.557, -0.500, -0.663), 0.04, 80000, False, 5e-3),
    "sphere": ((43.30, 25.00, 0), (-0.866, -0.5, 0), 0.16, 50000, False, 5e-3),
    "slab": ((0, 1, -1.5), (0, 0, 1), 0.0377700**2, 100000, True, 1e-9),
}
LIGHTS["ring-normalmapped"] = LIGHTS["ring"]
for _n in PLANE_FAMILY:
    LIGHTS[_n] = LIGHTS["plane"]


@pytest.mark.parametrize("name", PAPER_SCENES)
def test_light(name):
    centre, normal, area, radiance, multi, atol = LIGHTS[name]
    scene = load_scene(name)
    assert len(scene.emitters) == 1
    e = scene.emitters[0]
    s = scene.shapes[e.shape]
    assert e.kind == "area" and s.kind == "rectangle"
    c, n, _, _, a = flat_shape_frame(s)
    np.testing.assert_allclose(c, centre, atol=atol)
    np.testing.assert_allclose(n, normal, atol=atol)
    assert a == pytest.approx(area, rel=1e-6)
    np.testing.assert_allclose(e.radiance, radiance)
    assert e.caustic is True and bool(e.caustic_multi) is multi
    assert scene.flag_sources == {"casters": "file", "receivers": "file", "emitters": "file"}


def test_sphere_light_is_black():
    """sphere_sms.xml gives its light an explicit black diffuse BSDF."""
    scene = load_scene("sphere")
    mat = material(scene, scene.shapes[scene.emitters[0].shape])
    assert mat.kind == "diffuse" and np.all(mat.reflectance.value == 0.0)


# ---- casters and receivers ----------------------------------------------------------------------


def assert_gold(mat, twosided):
    from causticl.scene.ior import conductor_ior

    eta, k = conductor_ior("Au")
    np.testing.assert_array_equal(mat.eta, eta)
    np.testing.assert_array_equal(mat.k, k)
    assert mat.twosided is twosided


@pytest.mark.parametrize("name", ["ring", "ring-normalmapped"])
def test_ring_caster_and_floor(name):
    scene = load_scene(name)
    ring = shape(scene, "ring")
    assert ring.kind == "cylinder"
    np.testing.assert_allclose(ring.p0, (0, 0, 0), atol=1e-12)
    np.testing.assert_allclose(ring.p1, (0, 4, 0), atol=1e-12)  # axis +y, height 4
    assert ring.radius == pytest.approx(10.0)
    # The uv seam (phi = 0, local +x) points along (-0.766, 0, -0.643): rotate y by 140 degrees.
    np.testing.assert_allclose(unit(ring.to_world[:3, 0]), (-0.766, 0, -0.643), atol=5e-4)
    assert flags(ring) == (True, False, False, False)
    mat = material(scene, ring)
    if name == "ring":
        assert mat.kind == "conductor" and mat.normalmap is None
        assert_gold(mat, twosided=True)
    else:  # ring_notebook_normalmapped.xml: normalmap(twosided(conductor none))
        assert mat.kind == "conductor" and mat.twosided and mat.normalmap is not None
        np.testing.assert_array_equal(mat.eta, 0.0)
        np.testing.assert_array_equal(mat.k, 1.0)
    floor = shape(scene, "floor")
    c, n, du, dv, area = flat_shape_frame(floor)
    np.testing.assert_allclose(c, 0, atol=1e-12)
    np.testing.assert_allclose(n, (0, 1, 0), atol=1e-12)
    assert area == pytest.approx(200.0 * 200.0)
    assert flags(floor) == (False, False, False, True)
    np.testing.assert_allclose(material(scene, floor).reflectance.value, (0.1, 0.1, 0.14))


@pytest.mark.parametrize("name", PLANE_FAMILY)
def test_plane_caster_and_floor(name):
    scene = load_scene(name)
    mirror = shape(scene, "mirror")
    c, n, du, dv, area = flat_shape_frame(mirror)
    np.testing.assert_allclose(c, (0, 8, 0), atol=1e-12)
    np.testing.assert_allclose(n, (-0.5, 0, 0.866), atol=5e-4)
    np.testing.assert_allclose(du, (13.86, 0, 8), atol=5e-3)
    np.testing.assert_allclose(dv, (0, 16, 0), atol=1e-12)
    assert area == pytest.approx(256.0)
    assert flags(mirror) == (True, False, False, False)
    mat = material(scene, mirror)
    assert_gold(mat, twosided=False)
    if name == "plane-rough":
        assert mat.kind == "roughconductor" and mat.distribution == "beckmann"
        assert mat.alpha_u == mat.alpha_v == 0.02
    else:
        assert mat.kind == "conductor"
    assert mat.normalmap.tiles == 1.0 and mat.normalmap.use_slopes
    floor = shape(scene, "floor")
    c, n, du, dv, area = flat_shape_frame(floor)
    np.testing.assert_allclose(n, (0, 1, 0), atol=1e-12)
    assert area == pytest.approx(800.0 * 800.0)
    assert flags(floor) == (False, False, False, True)
    tex = material(scene, floor).reflectance
    assert tex.kind == "tiles"  # Tiles71 in the file: procedural tiles, its uv scale 40
    np.testing.assert_allclose(tex.uv_transform, [[40, 0, 0], [0, 40, 0]])


def test_sphere_caster_and_floor():
    scene = load_scene("sphere")
    ball = shape(scene, "sphere")
    assert ball.kind == "sphere" and ball.radius == pytest.approx(6.5)
    np.testing.assert_allclose(ball.center, 0, atol=1e-12)
    np.testing.assert_allclose(ball.to_world[:3, :3] / 6.5, np.eye(3), atol=1e-12)  # poles on the floor line, as the file
    assert flags(ball) == (True, False, False, False)
    mat = material(scene, ball)
    assert mat.kind == "dielectric" and not mat.twosided
    assert mat.int_ior == pytest.approx(BK7, abs=1e-6) and mat.ext_ior == pytest.approx(AIR, abs=1e-6)
    assert mat.eta_rel == pytest.approx(1.50418, abs=5e-6)
    floor = shape(scene, "floor")
    _, n, _, _, area = flat_shape_frame(floor)
    np.testing.assert_allclose(n, (0, 1, 0), atol=1e-12)
    assert area == pytest.approx(800.0 * 800.0) and flags(floor) == (False, False, False, True)
    tex = material(scene, floor).reflectance
    assert tex.kind == "tiles"
    np.testing.assert_allclose(tex.uv_transform, [[50, 0, 0], [0, 50, 0]])


def test_slab_panes_and_floor():
    scene = load_scene("slab")
    front, back, border, floor = (shape(scene, n) for n in ("front_pane", "back_pane", "border", "floor"))
    for pane in (front, back):
        mat = material(scene, pane)
        assert mat.kind == "dielectric" and mat.int_ior == 1.5 and mat.ext_ior == pytest.approx(AIR, abs=1e-6)
        assert mat.eta_rel == pytest.approx(1.49958, abs=5e-6)
    assert flags(front) == (True, True, False, False)
    assert flags(back) == (False, False, True, False)
    assert flags(border) == (False, False, False, False)
    assert material(scene, border).kind == "diffuse" and np.all(material(scene, border).reflectance.value == 0.04)
    # Back pane: flat at z = -0.290545 over x in [-1, 1], y in [0, 2], normal (0, 0, -1).
    c, n, du, dv, area = flat_shape_frame(back)
    np.testing.assert_allclose(c, (0, 1, -0.290545), atol=1e-12)
    np.testing.assert_allclose(n, (0, 0, -1), atol=1e-12)
    assert area == pytest.approx(4.0)
    # Front pane: a heightfield near z = 0 over the same square, normals out of the glass (+z).
    v = front.vertices
    np.testing.assert_allclose(v[:, :2].min(0), (-1, 0))
    np.testing.assert_allclose(v[:, :2].max(0), (1, 2))
    assert abs(v[:, 2].mean()) < 1e-6 and v[:, 2].std() == pytest.approx(0.03, rel=1e-3)
    assert (front.normals[:, 2] > 0.9).all()
    assert v[:, 2].mean() - (-0.290545) == pytest.approx(0.29, abs=0.005)  # thickness
    # Directional slope rms about 0.13 (the reference slab mesh's), by finite differences on the vertex grid.
    n_side = int(round(math.sqrt(len(v))))
    h = v[:, 2].reshape(n_side, n_side)
    step = 2.0 / (n_side - 1)
    slopes = np.concatenate([(np.diff(h, axis=1) / step).ravel(), (np.diff(h, axis=0) / step).ravel()])
    assert np.sqrt((slopes**2).mean()) == pytest.approx(0.13, rel=0.05)
    # Floor: the 24.82 x 24.82 quad of floor.obj at y = 0, wood-coloured tiles with its uv scale 3.
    c, n, _, _, area = flat_shape_frame(floor)
    np.testing.assert_allclose(c, 0, atol=1e-12)
    np.testing.assert_allclose(n, (0, 1, 0), atol=1e-12)
    assert area == pytest.approx((2 * 12.410716) ** 2) and flags(floor) == (False, False, False, True)
    tex = material(scene, floor).reflectance
    assert tex.kind == "tiles"
    np.testing.assert_allclose(tex.uv_transform, [[3, 0, 0], [0, 3, 0]])


def test_slab_meshes_are_small_and_reproducible(tmp_path):
    for f in ("slab_front.obj", "slab_border.obj"):
        assert (SCENES / "meshes" / f).stat().st_size < 2_000_000
    subprocess.run([sys.executable, str(REPO / "bench" / "make_slab_mesh.py"), "--out", str(tmp_path)], check=True, capture_output=True)
    for f in ("slab_front.obj", "slab_border.obj"):
        assert (tmp_path / f).read_bytes() == (SCENES / "meshes" / f).read_bytes(), f


def test_slab_border_closes_the_glass():
    """The side walls join the front pane's edge to the back pane: every front-pane boundary
    vertex is a wall vertex, and the walls reach z = -0.290545."""
    scene = load_scene("slab")
    front, walls = shape(scene, "front_pane").vertices, shape(scene, "border").vertices
    on_edge = (np.abs(np.abs(front[:, 0]) - 1) < 1e-9) | (np.abs(front[:, 1]) < 1e-9) | (np.abs(front[:, 1] - 2) < 1e-9)
    wall_set = {tuple(np.round(p, 6)) for p in walls}
    assert all(tuple(np.round(p, 6)) in wall_set for p in front[on_edge])
    assert walls[:, 2].min() == pytest.approx(-0.290545)


# ---- render defaults ----------------------------------------------------------------------------

RENDER = {
    # name: method, spp, max_depth, (solver, uniqueness threshold), max_trials, max_chain, twostage, (phase1_spp, size)
    "ring": ("sms-unbiased", 200, 64, (1e-5, 1e-7), 100000, 1, False, (2, 2)),
    "ring-normalmapped": ("sms", 200, 64, (1e-5, 1e-7), 100000, 1, True, (2, 2)),
    "plane": ("sms", 32, 6, (1e-5, 1e-7), 10000000, 1, True, (1, 2)),
    "sphere": ("sms", 32, 6, (1e-5, 1e-7), 10000000, 1, True, (2, 2)),
    "slab": ("sms", 32, 8, (1e-5, 1e-7), 10000000, 2, False, (1, 2)),
    "plane-rough": ("sms", 32, 6, (1e-4, 1e-4), 10000000, 1, True, (1, 4)),
    "moving-light": ("sms", 32, 6, (1e-5, 1e-5), 10000000, 1, True, (2, 4)),
    "deforming": ("sms", 32, 6, (1e-5, 1e-5), 10000000, 1, True, (1, 2)),
}


@pytest.mark.parametrize("name", PAPER_SCENES)
def test_render_defaults(name):
    method, spp, depth, (solver, unique), max_trials, chain, twostage, (phase1, size) = RENDER[name]
    scene = load_scene(name)
    assert (scene.render.method, scene.render.spp, scene.render.max_depth, scene.render.rr_depth) == (method, spp, depth, 5)
    assert (scene.sms.solver_threshold, scene.sms.uniqueness_threshold, scene.sms.max_iterations) == (solver, unique, 20)
    assert (scene.sms.max_trials, scene.sms.max_chain, scene.sms.twostage, scene.sms.constraint) == (max_trials, chain, twostage, "angle")
    assert (scene.reuse.phase1_spp, scene.reuse.size) == (phase1, size)


def test_rough_plane_alpha_is_a_parameter():
    """plane-rough declares alpha in [params] (default 0.02); param.alpha=VALUE replaces it."""
    path = SCENES / "plane-rough.toml"
    for given, want in (({}, 0.02), ({"alpha": "0.1"}, 0.1), ({"alpha": 0.005}, 0.005)):
        scene = parse_toml_scene(LoadContext(file=path), given)
        mat = material(scene, shape(scene, "mirror"))
        assert mat.alpha_u == mat.alpha_v == want


# ---- procedural normal maps (statistics of the reference textures) ------------------------------


@pytest.mark.parametrize("name", ["plane", "ring-normalmapped", "plane-rough", "moving-light", "deforming"])
def test_gaussian_map_statistics(name):
    """normalmap_gaussian.exr: slope std (0.101, 0.108), slope autocorrelation along its own
    axis 0.78 at 8 texels and 0.29 at 16, not tileable (seam jump 18-23 times a neighbour step)."""
    scene = load_scene(name)
    mat = next(m for m in scene.materials if m.normalmap is not None)
    s = map_slopes(mat)
    assert s.shape == (512, 512, 2)
    np.testing.assert_allclose(s.reshape(-1, 2).std(0), (0.101, 0.108), rtol=0.05)
    assert abs(s.reshape(-1, 2).mean(0)).max() < 0.01
    assert autocorr(s[..., 0], 8, 1) == pytest.approx(0.78, abs=0.03)
    assert autocorr(s[..., 0], 16, 1) == pytest.approx(0.29, abs=0.03)
    assert min(seam_ratio(s, 0), seam_ratio(s, 1)) > 5.0


def test_waves_map_statistics():
    """normalmap_waves.exr: slope std (0.145, 0.144), correlation -0.27 between the axes,
    autocorrelation 0.86 at 8 texels and 0.60 at 16 (a Gaussian spectrum matches the first to
    0.03), tileable (seam jump about one neighbour step)."""
    s = map_slopes(material(load_scene("sphere"), shape(load_scene("sphere"), "sphere")))
    assert s.shape == (512, 512, 2)
    np.testing.assert_allclose(s.reshape(-1, 2).std(0), (0.145, 0.144), rtol=0.05)
    assert np.corrcoef(s[..., 0].ravel(), s[..., 1].ravel())[0, 1] == pytest.approx(-0.27, abs=0.02)
    assert autocorr(s[..., 0], 8, 1) == pytest.approx(0.86, abs=0.035)
    assert autocorr(s[..., 0], 16, 1) == pytest.approx(0.60, abs=0.03)
    assert max(seam_ratio(s, 0), seam_ratio(s, 1)) < 2.0


# ---- animations (Figures 11, 12) ----------------------------------------------------------------


def rotate_y(p, degrees):
    a = math.radians(degrees)
    c, s = math.cos(a), math.sin(a)
    return np.array([c * p[0] + s * p[2], p[1], -s * p[0] + c * p[2]])


def test_moving_light_turns_about_the_vertical_axis():
    scene = load_scene("moving-light")
    (key,) = scene.animation
    light = scene.shapes[scene.emitters[0].shape]
    assert key.kind == "rotate" and key.target == f"shape:{scene.shapes.index(light)}"
    np.testing.assert_allclose(key.axis, (0, 1, 0))
    np.testing.assert_allclose(key.center, 0)
    assert key.degrees_per_frame == 3.0
    # Over frames 0-9 the light stays in front of the mirror (its caustic never vanishes) and the
    # mirror image of the light, which sets where the spray lands, moves by several units.
    from causticl.rendering.sequence import scene_at

    centre0, normal0 = flat_shape_frame(light)[:2]
    p, n = np.array([0.0, 8.0, 0.0]), np.array([-0.5, 0.0, math.sqrt(0.75)])
    images = []
    for frame in range(10):
        c = rotate_y(centre0, key.degrees_per_frame * frame)
        moved = flat_shape_frame(scene_at(scene, frame).shapes[scene.shapes.index(light)])
        np.testing.assert_allclose(moved[0], c, atol=1e-9)
        np.testing.assert_allclose(moved[1], rotate_y(normal0, key.degrees_per_frame * frame), atol=1e-12)
        assert np.dot(c - p, n) > 0.0
        images.append(c - 2.0 * np.dot(c - p, n) * n)
    assert np.linalg.norm(images[9] - images[0]) > 10.0


def test_deforming_blurs_the_plane_map():
    """Frame f blurs the Plane's map by 2 f texels (a Gaussian filter on the slopes, checked
    against scipy's spatial filter with mirrored edges); the slope std falls to about 0.04 by
    frame 9."""
    scene = load_scene("deforming")
    (key,) = scene.animation
    assert key.kind == "blur" and (key.blur_start, key.blur_per_frame) == (0.0, 2.0)
    mat = next(m for m in scene.materials if m.normalmap is not None)
    assert key.target == f"normalmap:{scene.materials.index(mat)}"
    plane_mat = next(m for m in load_scene("plane").materials if m.normalmap is not None)
    assert mat.normalmap.procedural == plane_mat.normalmap.procedural
    rest = map_slopes(mat)
    stds = []
    for frame in (0, 3, 9):
        radius = nm_upload.blur_radii(scene, frame).get(scene.materials.index(mat), 0.0)
        assert radius == pytest.approx(2.0 * frame)
        s = map_slopes(mat, radius)
        if radius > 0:
            want = np.stack([ndimage.gaussian_filter(rest[..., c], radius, mode="reflect", truncate=6.0) for c in (0, 1)], -1)
            np.testing.assert_allclose(s.reshape(-1, 2).std(0), want.reshape(-1, 2).std(0), rtol=0.01)
        stds.append(s.reshape(-1, 2).std(0))
    assert (np.diff(np.array(stds), axis=0) < 0).all()
    np.testing.assert_allclose(stds[-1], 0.04, rtol=0.1)


# ---- the generator and format features these scenes use ----------------------------------------


def test_slope_correlation_is_realised():
    """gaussian_slopes(slope_correlation=rho): the frequency covariance has correlation rho, so
    the x and y slopes correlate by rho in expectation; rho = 0 is the uncorrelated map exactly."""
    for rho in (-0.5, 0.3):
        got = [np.corrcoef(*textures.gaussian_slopes(0.1, 6.0, 128, seed=seed, slope_correlation=rho).reshape(-1, 2).T)[0, 1] for seed in range(6)]
        assert np.mean(got) == pytest.approx(rho, abs=0.05)
    np.testing.assert_array_equal(textures.gaussian_slopes(0.1, 6.0, 64, seed=4, slope_correlation=0.0), textures.gaussian_slopes(0.1, 6.0, 64, seed=4))
    with pytest.raises(InputError, match="slope_correlation"):
        textures.gaussian_slopes(0.1, 6.0, 64, slope_correlation=1.0)


def test_toml_params(tmp_path):
    """[params] declares defaults that "$name" values take; a caller's value replaces one; an
    undeclared $name or an unknown caller parameter is an error naming it."""
    src = (SCENES / "plane-rough.toml").read_text()
    path = tmp_path / "p.toml"
    path.write_text(src)
    scene = parse_toml_scene(LoadContext(file=path), {"light_angle": "-30"})
    np.testing.assert_allclose(flat_shape_frame(shape(scene, "light"))[0], (-21.65, 25.0, 37.5), atol=5e-3)  # 43.30 (sin, cos)(-30)
    with pytest.raises(InputError, match=r"has no parameter \$beta"):
        parse_toml_scene(LoadContext(file=path), {"beta": "1"})
    with pytest.raises(InputError, match=r"param\.alpha"):
        parse_toml_scene(LoadContext(file=path), {"alpha": "rough"})
    path.write_text(src.replace('alpha = "$alpha"', 'alpha = "$roughness"'))
    with pytest.raises(InputError, match=r"materials\.bumpy_gold\.alpha: uses the undefined parameter \$roughness"):
        parse_toml_scene(LoadContext(file=path))
