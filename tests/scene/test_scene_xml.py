"""Mitsuba XML import: the paper's reference scenes against the values read from the scene
files of the SMS reference implementation (Zeltner, Georgiev and Jakob 2020), and transforms,
shapes, meshes, textures and IOR tables against hand-computed matrices and against Mitsuba 3
(scalar_rgb) itself."""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np
import pytest
from conftest import REFERENCE_SCENES as REF
from conftest import needs_reference_scenes

from causticl.errors import InputError
from causticl.scene import describe_inference, load_scene
from causticl.scene import ior as ior_tables
from causticl.scene import transform as tf

TILES = "textures/[2K]Tiles71/Tiles71_col.jpg"


@pytest.fixture(scope="module")
def mi():
    mitsuba = pytest.importorskip("mitsuba")
    mitsuba.set_variant("scalar_rgb")
    return mitsuba


def unit(v):
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


def rect_geometry(shape):
    """Centre, unit normal, dp_du, dp_dv, area of a Mitsuba rectangle (local [-1,1]^2, z = 0)."""
    m = shape.to_world
    centre = m[:3, 3]
    normal = unit(np.linalg.inv(m[:3, :3]).T @ [0.0, 0.0, 1.0])
    dp_du, dp_dv = m[:3, :3] @ [2.0, 0.0, 0.0], m[:3, :3] @ [0.0, 2.0, 0.0]
    return centre, normal, dp_du, dp_dv, float(np.linalg.norm(np.cross(dp_du, dp_dv)))


def light_of(scene):
    (e,) = scene.emitters
    assert e.kind == "area"
    return e, scene.shapes[e.shape]


def write(folder: Path, name: str, text: str) -> Path:
    p = folder / name
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(text)
    return p


# ---------------------------------------------------------------------------------------------
# Reference scenes (the SMS reference implementation's scene files)


@needs_reference_scenes
def test_ring_matches_reference_files():
    s = load_scene(REF / "ring.xml")
    cam = s.camera
    np.testing.assert_allclose(cam.origin, [0, 40, 40], atol=1e-12)
    np.testing.assert_allclose(cam.forward, unit([0, -40, -40]), atol=1e-12)
    # lookat with up +y: up' = forward x normalize(up x forward)
    np.testing.assert_allclose(cam.up, [0, math.sqrt(0.5), -math.sqrt(0.5)], atol=1e-12)
    assert (cam.fov, cam.fov_axis, cam.width, cam.height, cam.crop_size) == (28.0, "larger", 720, 540, None)

    e, lshape = light_of(s)
    c, n, _, _, area = rect_geometry(lshape)
    np.testing.assert_allclose(c, [-12, 10, 8], atol=1e-12)
    np.testing.assert_allclose(n, [0, -1, 0], atol=1e-12)
    assert area == pytest.approx(0.04, rel=1e-12)
    np.testing.assert_array_equal(e.radiance, [70000.0] * 3)
    assert e.caustic is True and e.caustic_multi is False

    ring = next(sh for sh in s.shapes if sh.kind == "cylinder")
    np.testing.assert_allclose(ring.p0, [0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(ring.p1, [0, 4, 0], atol=1e-12)
    assert ring.radius == pytest.approx(10.0, rel=1e-12)
    seam = unit(ring.to_world[:3, :3] @ [1.0, 0.0, 0.0])
    np.testing.assert_allclose(seam, [-0.766, 0, -0.643], atol=5e-4)
    assert 2 * math.pi * ring.radius * np.linalg.norm(ring.p1 - ring.p0) == pytest.approx(251.3, abs=0.05)
    mat = s.materials[ring.material]
    assert mat.kind == "conductor" and mat.twosided and mat.normalmap is None
    np.testing.assert_array_equal(mat.eta, ior_tables.CONDUCTOR_IOR["Au"][0])
    assert ring.caster is True and ring.receiver is False

    floor = next(sh for sh in s.shapes if sh.receiver)
    c, n, du, dv, area = rect_geometry(floor)
    np.testing.assert_allclose(c, [0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(n, [0, 1, 0], atol=1e-12)
    assert area == pytest.approx(200.0 * 200.0, rel=1e-12)
    np.testing.assert_allclose(s.materials[floor.material].reflectance.value, [0.1, 0.1, 0.14])

    # path_sms_ss without parameters: the reference SMSConfig defaults
    assert s.render.method == "sms-unbiased" and s.render.spp == 200
    assert (s.sms.max_iterations, s.sms.solver_threshold, s.sms.uniqueness_threshold) == (20, 1e-5, 1e-4)
    assert (s.sms.constraint, s.sms.twostage, s.sms.max_chain) == ("angle", False, 1)


@needs_reference_scenes
def test_plane_matches_reference_files():
    s = load_scene(REF / "plane_sms.xml", missing_textures="gray")
    cam = s.camera
    np.testing.assert_allclose(cam.origin, [-3, 40, 40], atol=1e-12)
    np.testing.assert_allclose(cam.forward, unit([0, -40, -40]), atol=1e-12)
    assert (cam.fov, cam.fov_axis, cam.width, cam.height, cam.crop_size) == (25.0, "smaller", 1920, 1080, None)

    e, lshape = light_of(s)
    c, n, _, _, area = rect_geometry(lshape)
    np.testing.assert_allclose(c, [-27.83, 25.00, 33.17], atol=0.005)
    np.testing.assert_allclose(n, [0.557, -0.500, -0.663], atol=0.0005)
    assert np.linalg.norm(c) == pytest.approx(50.0, rel=1e-12)
    assert area == pytest.approx(0.04, rel=1e-12)
    np.testing.assert_array_equal(e.radiance, [80000.0] * 3)

    mirror = next(sh for sh in s.shapes if sh.caster)
    c, n, du, dv, area = rect_geometry(mirror)
    np.testing.assert_allclose(c, [0, 8, 0], atol=1e-12)
    np.testing.assert_allclose(n, [-0.5, 0, 0.866], atol=0.0005)
    np.testing.assert_allclose(du, [13.86, 0, 8], atol=0.005)
    np.testing.assert_allclose(dv, [0, 16, 0], atol=1e-12)
    assert area == pytest.approx(256.0, rel=1e-12)
    corners = tf.transform_point(mirror.to_world, np.array([[-1, -1, 0], [1, 1, 0]], dtype=float))
    np.testing.assert_allclose(np.abs(corners[:, [0, 2]]), [[6.93, 4], [6.93, 4]], atol=0.005)
    np.testing.assert_allclose(corners[:, 1], [0, 16], atol=1e-12)
    mat = s.materials[mirror.material]
    assert mat.kind == "conductor" and not mat.twosided
    np.testing.assert_array_equal(mat.k, ior_tables.CONDUCTOR_IOR["Au"][1])
    assert Path(mat.normalmap.filename) == REF / "textures" / "normalmap_gaussian.exr"
    assert (mat.normalmap.tiles, mat.normalmap.use_slopes) == (1.0, True)

    floor = next(sh for sh in s.shapes if sh.receiver)
    c, n, _, _, area = rect_geometry(floor)
    np.testing.assert_allclose(n, [0, 1, 0], atol=1e-12)
    assert area == pytest.approx(800.0 * 800.0, rel=1e-12)

    assert (s.render.method, s.render.max_depth, s.render.spp) == ("sms-unbiased", 6, 32)
    assert (s.sms.uniqueness_threshold, s.sms.solver_threshold, s.sms.max_trials) == (1e-5, 1e-5, 10_000_000)


@needs_reference_scenes
def test_plane_floor_texture_uv_scale_when_present(tmp_path):
    """With the photo texture present the floor is a bitmap with Mitsuba's to_uv scale 40."""
    shutil.copy(REF / "plane_sms.xml", tmp_path)
    (tmp_path / "textures").mkdir()
    # A copy, not a link: a link to a file outside the scene's folder is refused as leaving it.
    shutil.copy(REF / "textures" / "normalmap_gaussian.exr", tmp_path / "textures")
    write(tmp_path, TILES, "stand-in: only its existence is checked at load time")
    s = load_scene(tmp_path / "plane_sms.xml")
    tex = s.materials[next(sh for sh in s.shapes if sh.receiver).material].reflectance
    assert tex.kind == "bitmap" and Path(tex.filename) == tmp_path / TILES and not tex.raw
    np.testing.assert_array_equal(tex.uv_transform, [[40, 0, 0], [0, 40, 0]])
    assert s.warnings == []


@needs_reference_scenes
def test_sphere_matches_reference_files():
    s = load_scene(REF / "sphere_sms.xml", missing_textures="gray")
    cam = s.camera
    np.testing.assert_allclose(cam.origin, [10, 11, 10], atol=1e-12)
    np.testing.assert_allclose(cam.forward, unit([-10, -10.5, -10]), atol=1e-12)
    assert (cam.fov, cam.fov_axis, cam.width, cam.height) == (48.0, "smaller", 1920, 1080)

    e, lshape = light_of(s)
    c, n, _, _, area = rect_geometry(lshape)
    np.testing.assert_allclose(c, [43.30, 25.00, 0], atol=0.005)
    np.testing.assert_allclose(n, [-0.866, -0.5, 0], atol=0.0005)
    assert area == pytest.approx(0.16, rel=1e-12)
    np.testing.assert_array_equal(e.radiance, [50000.0] * 3)
    np.testing.assert_array_equal(s.materials[lshape.material].reflectance.value, [0, 0, 0])

    ball = next(sh for sh in s.shapes if sh.caster)
    assert ball.kind == "sphere" and ball.radius == pytest.approx(6.5, rel=1e-12)
    np.testing.assert_allclose(ball.center, [0, 0, 0], atol=1e-12)
    mat = s.materials[ball.material]
    assert mat.kind == "dielectric" and (mat.int_ior, mat.ext_ior) == (ior_tables.DIELECTRIC_IOR["bk7"], ior_tables.DIELECTRIC_IOR["air"])
    assert mat.eta_rel == pytest.approx(1.50418, abs=5e-6)
    assert Path(mat.normalmap.filename).name == "normalmap_waves.exr" and mat.normalmap.tiles == 1.0 and mat.normalmap.use_slopes

    floor = next(sh for sh in s.shapes if sh.receiver)
    assert rect_geometry(floor)[4] == pytest.approx(640000.0, rel=1e-12)
    assert s.render.max_depth == 6 and s.sms.uniqueness_threshold == 1e-5


@needs_reference_scenes
def test_rough_plane_needs_alpha_and_takes_it_as_parameter():
    with pytest.raises(InputError, match=r"plane_rough_sms\.xml:84: .*undefined parameter \$alpha.*param\.alpha"):
        load_scene(REF / "plane_rough_sms.xml", missing_textures="gray")
    s = load_scene(REF / "plane_rough_sms.xml", missing_textures="gray", **{"param.alpha": 0.02})
    mirror = next(sh for sh in s.shapes if sh.caster)
    mat = s.materials[mirror.material]
    assert (mat.kind, mat.alpha_u, mat.alpha_v, mat.distribution) == ("roughconductor", 0.02, 0.02, "beckmann")
    assert mat.normalmap is not None
    assert (s.camera.width, s.camera.height, s.camera.crop_size) == (1080, 1080, None)
    assert (s.sms.solver_threshold, s.sms.uniqueness_threshold) == (1e-4, 1e-4)
    c, n, du, dv, _ = rect_geometry(mirror)
    np.testing.assert_allclose(c, [0, 8, 0], atol=1e-12)


@needs_reference_scenes
@pytest.mark.parametrize("name", ["plane_sms.xml", "sphere_sms.xml", "plane_rough_sms.xml"])
def test_missing_photo_texture_is_an_error_unless_gray(name):
    params = {"param.alpha": 0.1} if "rough" in name else {}
    with pytest.raises(InputError) as err:
        load_scene(REF / name, **params)
    assert TILES in str(err.value) and "textures.missing=gray" in str(err.value)
    s = load_scene(REF / name, **params, **{"textures.missing": "gray"})
    floor = next(sh for sh in s.shapes if sh.receiver)
    tex = s.materials[floor.material].reflectance
    assert tex.kind == "constant"
    np.testing.assert_array_equal(tex.value, [0.5, 0.5, 0.5])
    assert len(s.warnings) == 1 and TILES in s.warnings[0]


@needs_reference_scenes
def test_slab_names_the_missing_mesh():
    with pytest.raises(InputError, match=r"slab_sms\.xml:46: meshes/plane_1\.obj: mesh file not found"):
        load_scene(REF / "slab_sms.xml", missing_textures="gray")


@needs_reference_scenes
def test_slab_without_plane_1_matches_reference_files(tmp_path):
    text = (REF / "slab_sms.xml").read_text()
    start = text.index('    <shape type="obj">\n        <string name="filename" value="meshes/plane_1.obj"/>')
    end = text.index("</shape>", start) + len("</shape>")
    write(tmp_path, "slab.xml", text[:start] + text[end:])
    shutil.copytree(REF / "meshes", tmp_path / "meshes")
    s = load_scene(tmp_path / "slab.xml", missing_textures="gray")
    cam = s.camera
    np.testing.assert_allclose(cam.origin, [3.009, 3.606, 2.395], atol=0.0005)
    np.testing.assert_allclose(cam.forward, [-0.655, -0.629, -0.419], atol=0.0005)
    # The values were read to three decimals, up_y = 0.778; Mitsuba 3 composes the same rotations
    # to 0.77749, so the written value is rounded from 0.7775: allow 0.0006 there.
    np.testing.assert_allclose(cam.up, [-0.525, 0.778, -0.346], atol=0.0006)
    np.testing.assert_allclose(cam.up[1], 0.77749, atol=5e-6)
    assert (cam.fov, cam.fov_axis, cam.width, cam.height) == (39.597752, "smaller", 1920, 1080)

    e, light = light_of(s)
    assert light.kind == "mesh" and e.caustic_multi is True and e.caustic is True  # multi implies the role
    np.testing.assert_array_equal(e.radiance, [100000.0] * 3)
    v = light.vertices
    np.testing.assert_allclose(v.mean(0), [0, 1, -1.5], atol=1e-6)
    np.testing.assert_allclose(np.ptp(v, axis=0), [0.0378, 0.0378, 0], atol=5e-5)
    np.testing.assert_allclose(light.normals, np.tile([0, 0, 1.0], (len(v), 1)), atol=1e-12)
    tri = v[light.faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum()
    assert area == pytest.approx(1.43e-3, abs=5e-6)

    glass = next(sh for sh in s.shapes if sh.bouncer)
    assert len(glass.faces) == 2048 and glass.uvs is not None
    np.testing.assert_allclose(glass.vertices[:, 2], -0.290545, atol=1e-12)
    np.testing.assert_allclose(glass.vertices.min(0)[:2], [-1, 0], atol=1e-12)
    np.testing.assert_allclose(glass.vertices.max(0)[:2], [1, 2], atol=1e-12)
    np.testing.assert_allclose(glass.normals, np.tile([0, 0, -1.0], (len(glass.vertices), 1)), atol=1e-12)
    mat = s.materials[glass.material]
    assert mat.kind == "dielectric" and mat.int_ior == 1.5 and mat.eta_rel == pytest.approx(1.49958, abs=5e-6)
    assert (s.render.max_depth, s.sms.max_chain) == (8, 2)
    assert not any(sh.caster or sh.caster_multi for sh in s.shapes)  # the caster_multi plane was removed


# ---------------------------------------------------------------------------------------------
# Transforms: by hand and against Mitsuba 3

SHAPE_XML = """<scene version="3.0.0">
  <default name="ang" value="30"/>
  <emitter type="point"><point name="position" x="0" y="5" z="0"/></emitter>
  {body}
</scene>"""


def test_transform_order_and_ops_by_hand(tmp_path):
    body = """<shape type="rectangle"><transform name="to_world">
        <scale x="2" y="3"/><rotate z="1" angle="90"/><translate value="1 2 3"/></transform></shape>"""
    s = load_scene(write(tmp_path, "a.xml", SHAPE_XML.format(body=body)))
    # translate . rotate_z(90) . scale(2, 3, 1): x -> (0, 2, 0), y -> (-3, 0, 0)
    expected = np.array([[0, -3, 0, 1], [2, 0, 0, 2], [0, 0, 1, 3], [0, 0, 0, 1]], dtype=float)
    np.testing.assert_allclose(s.shapes[0].to_world, expected, atol=1e-15)
    np.testing.assert_allclose(tf.rotate([1, 0, 0], 90), [[1, 0, 0, 0], [0, 0, -1, 0], [0, 1, 0, 0], [0, 0, 0, 1]], atol=1e-15)
    body = '<shape type="rectangle"><transform name="to_world"><rotate x="0" y="0" z="2" angle="90"/></transform></shape>'
    s = load_scene(write(tmp_path, "b.xml", SHAPE_XML.format(body=body)))
    np.testing.assert_allclose(s.shapes[0].to_world, tf.rotate([0, 0, 1], 90), atol=1e-15)  # the axis is normalised
    (warning,) = [w for w in s.warnings if "rotate" in w]
    assert "has length 2" in warning and "b.xml:4" in warning
    la = tf.lookat([1, 0, 0], [1, 0, 5], [0, 1, 0])  # looking along +z: left = up x forward = +x
    np.testing.assert_allclose(la, [[1, 0, 0, 1], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]], atol=1e-15)


def test_transforms_match_mitsuba(mi, tmp_path):
    body = """
  <shape type="rectangle" id="r">
    <transform name="to_world">
      <scale value="2"/><scale x="1" y="3" z="0.5"/>
      <rotate value="0.6, 0.8, 0" angle="$ang"/><rotate x="0" y="-0.8" z="0.6" angle="-71"/>
      <matrix value="1 0.2 0 4  0 1 0 5  0.1 0 2 6  0 0 0 1"/>
      <translate x="-3" z="2"/>
    </transform>
  </shape>
  <shape type="disk" id="d">
    <transform name="to_world"><lookat origin="1, 2, 3" target="-2, 0.5, 7" up="0.1, 1, 0"/><scale value="0.5"/></transform>
  </shape>
  <shape type="sphere" id="s">
    <point name="center" x="1" y="2" z="3"/><float name="radius" value="0.75"/>
    <transform name="to_world"><rotate x="0.6" y="0" z="0.8" angle="40"/><scale value="2"/><translate y="1"/></transform>
  </shape>
  <shape type="cylinder" id="c">
    <point name="p0" value="1 2 3"/><point name="p1" x="2" y="5" z="1"/><float name="radius" value="0.5"/>
    <transform name="to_world"><rotate y="1" angle="25"/><translate x="1"/></transform>
  </shape>
  <shape type="cylinder" id="c2"><point name="p0" value="0 0 0"/><point name="p1" value="0 0 -2"/></shape>
  <sensor type="perspective">
    <float name="fov" value="33"/>
    <transform name="to_world"><lookat origin="0, 40, 40" target="0, 0, 0" up="0, 1, 0"/><translate x="-3"/><rotate y="1" angle="10"/></transform>
    <film type="hdrfilm"><integer name="width" value="64"/><integer name="height" value="48"/></film>
  </sensor>"""
    path = write(tmp_path, "a.xml", SHAPE_XML.format(body=body))
    ours = load_scene(path)
    theirs = mi.load_file(str(path))
    refs = {ref.id(): ref for ref in theirs.shapes()}
    assert sorted(refs) == sorted(sh.name for sh in ours.shapes)
    for sh in ours.shapes:
        m = np.array(mi.traverse(refs[sh.name])["to_world"].matrix, dtype=np.float64)
        np.testing.assert_allclose(sh.to_world, m, rtol=1e-5, atol=1e-5, err_msg=sh.name)
    sensor_m = np.array(theirs.sensors()[0].world_transform().matrix, dtype=np.float64)
    np.testing.assert_allclose(ours.camera.to_world, sensor_m, rtol=1e-5, atol=1e-5)
    sphere = ours.shapes[2]
    np.testing.assert_allclose(sphere.center, tf.transform_point(sphere.to_world, [0, 0, 0]))
    assert sphere.radius == pytest.approx(1.5, rel=1e-12)
    cyl = ours.shapes[3]
    assert cyl.radius == pytest.approx(0.5, rel=1e-12)
    assert np.linalg.norm(cyl.p1 - cyl.p0) == pytest.approx(math.sqrt(14), rel=1e-12)


@pytest.mark.parametrize("width,height", [(1920, 1080), (540, 720)])
@pytest.mark.parametrize("fov", ['<float name="fov" value="40"/>', '<float name="fov" value="40"/><string name="fov_axis" value="y"/>',
                                 '<float name="fov" value="40"/><string name="fov_axis" value="smaller"/>',
                                 '<float name="fov" value="40"/><string name="fov_axis" value="larger"/>',
                                 '<float name="fov" value="40"/><string name="fov_axis" value="diagonal"/>',
                                 '<string name="focal_length" value="35mm"/>', ""])
def test_field_of_view_matches_mitsuba(mi, tmp_path, fov, width, height):
    body = f"""<sensor type="perspective">{fov}
      <film type="hdrfilm"><integer name="width" value="{width}"/><integer name="height" value="{height}"/></film></sensor>"""
    path = write(tmp_path, "a.xml", SHAPE_XML.format(body=body))
    expected = float(mi.traverse(mi.load_file(str(path)).sensors()[0])["x_fov"])
    assert load_scene(path).camera.x_fov == pytest.approx(expected, rel=1e-5)


OBJ_TEXT = """v 0 0 0
v 1 0 0
v 0 1 0.5
v 1 1 1
vt 0.1 0.2
vt 0.9 0.1
vt 0.2 0.7
vt 0.8 0.9
vn 0 0 1
vn 0.3 0 1
vn 0 0.4 1
vn 0.2 0.2 1
f 1/1/1 2/2/2 3/3/3
f 2/2/2 4/4/4 3/3/3
"""


def corners(vertices, faces, data):
    return data[faces].reshape(len(faces), 3, -1)


def test_obj_mesh_matches_mitsuba(mi, tmp_path):
    write(tmp_path, "m.obj", OBJ_TEXT)
    body = """<shape type="obj"><string name="filename" value="m.obj"/>
      <transform name="to_world"><scale x="2" y="1" z="3"/><rotate x="0" y="0.6" z="0.8" angle="50"/><translate x="1"/></transform></shape>"""
    path = write(tmp_path, "a.xml", SHAPE_XML.format(body=body))
    mesh = load_scene(path).shapes[0]
    ref = mi.traverse(mi.load_file(str(path)).shapes()[0])
    f = np.array(ref["faces"]).reshape(-1, 3)
    rv = np.array(ref["vertex_positions"], dtype=np.float64).reshape(-1, 3)
    rn = np.array(ref["vertex_normals"], dtype=np.float64).reshape(-1, 3)
    ruv = np.array(ref["vertex_texcoords"], dtype=np.float64).reshape(-1, 2)
    assert mesh.flip_tex_coords  # Mitsuba's OBJ default: v -> 1 - v
    np.testing.assert_allclose(corners(mesh.vertices, mesh.faces, mesh.vertices), corners(rv, f, rv), atol=1e-5)
    np.testing.assert_allclose(corners(mesh.vertices, mesh.faces, mesh.normals), corners(rv, f, rn), atol=1e-5)
    np.testing.assert_allclose(corners(mesh.vertices, mesh.faces, mesh.uvs), corners(rv, f, ruv), atol=1e-6)


def test_ply_texcoords_are_not_flipped_like_mitsuba(mi, tmp_path):
    import trimesh

    m = trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]], visual=trimesh.visual.TextureVisuals(uv=[[0.1, 0.2], [0.9, 0.3], [0.2, 0.8]]), process=False)
    (tmp_path / "t.ply").write_bytes(trimesh.exchange.ply.export_ply(m, encoding="ascii"))
    path = write(tmp_path, "a.xml", SHAPE_XML.format(body='<shape type="ply"><string name="filename" value="t.ply"/></shape>'))
    ours = load_scene(path).shapes[0]
    ruv = np.array(mi.traverse(mi.load_file(str(path)).shapes()[0])["vertex_texcoords"], dtype=np.float64).reshape(-1, 2)
    assert not ours.flip_tex_coords
    np.testing.assert_allclose(ours.uvs, ruv, atol=1e-6)


def test_default_bsdf_is_mitsubas_and_black_on_lights(mi, tmp_path):
    body = """<shape type="rectangle" id="a"/><shape type="cube" id="b"><emitter type="area"/></shape>
      <shape type="sphere" id="c"><emitter type="area"/></shape><shape type="disk" id="d"/>"""
    path = write(tmp_path, "a.xml", SHAPE_XML.format(body=body))
    s = load_scene(path)
    ours = [s.materials[sh.material] for sh in s.shapes]
    # Mitsuba lists its shapes in an order of its own: by id
    theirs = [mi.traverse(sh)["bsdf.reflectance.value"] for sh in sorted(mi.load_file(str(path)).shapes(), key=lambda sh: sh.id())]
    assert [m.kind for m in ours] == ["diffuse"] * 4
    np.testing.assert_allclose([m.reflectance.value for m in ours], np.repeat(np.array(theirs)[:, None], 3, axis=1))
    assert theirs == [0.5, 0.0, 0.0, 0.5]
    assert s.shapes[1].material == s.shapes[2].material and s.shapes[0].material == s.shapes[3].material  # shared


def test_bitmap_to_uv_matches_mitsuba(mi, tmp_path):
    mi.Bitmap(np.full((2, 2, 3), 0.25, dtype=np.float32)).write(str(tmp_path / "t.exr"))
    tex = """<texture name="reflectance" type="bitmap"><string name="filename" value="t.exr"/>
      <transform name="to_uv"><scale x="40" y="20"/><rotate z="1" angle="30"/><translate x="0.5" y="0.25"/></transform></texture>"""
    write(tmp_path, "b.xml", f'<bsdf version="3.0.0" type="diffuse">{tex}</bsdf>')
    ref = np.array(mi.traverse(mi.load_file(str(tmp_path / "b.xml")))["reflectance.to_uv"].matrix, dtype=np.float64)
    path = write(tmp_path, "a.xml", SHAPE_XML.format(body=f'<shape type="rectangle"><bsdf type="diffuse">{tex}</bsdf></shape>'))
    ours = load_scene(path).materials[0].reflectance
    assert ours.kind == "bitmap" and ours.raw  # EXR data is linear already
    np.testing.assert_allclose(ours.uv_transform, ref[:2], atol=1e-5)


# ---------------------------------------------------------------------------------------------
# IOR tables re-derived from Mitsuba


def test_dielectric_ior_table_matches_mitsuba(mi):
    for name, value in ior_tables.DIELECTRIC_IOR.items():
        eta = mi.traverse(mi.load_dict({"type": "dielectric", "int_ior": name, "ext_ior": 1.0}))["eta"]
        assert float(eta) == value, name


def test_conductor_table_matches_mitsuba(mi):
    def rgb(v):
        return [float(v[i]) for i in range(3)] if hasattr(v, "__len__") else [float(v)] * 3

    for name, (eta, k) in ior_tables.CONDUCTOR_IOR.items():
        p = mi.traverse(mi.load_dict({"type": "conductor", "material": name}))
        assert rgb(p["eta.value"]) == list(eta), name
        assert rgb(p["k.value"]) == list(k), name


def test_named_iors_in_xml(tmp_path):
    body = """<shape type="sphere"><bsdf type="roughdielectric">
        <string name="int_ior" value="diamond"/><string name="ext_ior" value="water"/><float name="alpha_u" value="0.05"/>
        <float name="alpha_v" value="0.2"/><string name="distribution" value="ggx"/></bsdf></shape>
      <shape type="sphere"><bsdf type="roughconductor"><rgb name="eta" value="0.2, 0.9, 1.1"/><rgb name="k" value="3.9"/></bsdf>
        <point name="center" x="3"/></shape>"""
    s = load_scene(write(tmp_path, "a.xml", SHAPE_XML.format(body=body)))
    d, c = s.materials
    assert (d.int_ior, d.ext_ior, d.alpha_u, d.alpha_v, d.distribution) == (2.4189999103546143, 1.3329999446868896, 0.05, 0.2, "ggx")
    np.testing.assert_array_equal(c.eta, [0.2, 0.9, 1.1])
    np.testing.assert_array_equal(c.k, [3.9] * 3)
    assert c.alpha_u == c.alpha_v == 0.1  # Mitsuba's default roughness


# ---------------------------------------------------------------------------------------------
# Integrator mapping, refs, emitters, parameters


def test_sms_integrator_variants(tmp_path):
    def scene(integrator):
        return load_scene(write(tmp_path, "a.xml", SHAPE_XML.format(body=integrator)))

    s = scene("""<integrator type="path_sms_ss"><boolean name="biased" value="true"/><integer name="max_trials" value="8"/>
        <boolean name="halfvector_constraints" value="true"/><boolean name="twostage" value="true"/></integrator>""")
    assert (s.render.method, s.sms.trials, s.sms.constraint, s.sms.twostage, s.sms.max_chain) == ("sms", 8, "halfvector", True, 1)
    s = scene("""<integrator type="path_sms_ss"><boolean name="biased" value="true"/><boolean name="mnee_init" value="true"/>
        <integer name="max_trials" value="1"/><boolean name="biased_mnee" value="true"/></integrator>""")
    assert (s.render.method, s.sms.trials, s.sms.biased_mnee) == ("mnee", 1, True)
    s = scene("""<integrator type="path_sms_ms"><integer name="max_depth" value="-1"/><float name="timeout" value="5"/></integrator>""")
    assert (s.render.method, s.sms.max_chain, s.render.time, s.render.max_depth) == ("sms-unbiased", 2, 5.0, 64)
    s = scene("""<integrator type="path"><integer name="max_depth" value="4"/><integer name="rr_depth" value="3"/>
        <boolean name="hide_emitters" value="true"/></integrator>""")
    assert (s.render.method, s.render.max_depth, s.render.rr_depth, s.render.hide_emitters) == ("pt", 4, 3, True)
    s = scene("""<integrator type="path_sms_ss"><boolean name="biased" value="true"/></integrator>""")
    assert s.render.method == "sms" and any("zero trials" in w for w in s.warnings)


def test_refs_twosided_normalmap_texture_checkerboard_and_emitters(tmp_path):
    (tmp_path / "nm.exr").write_bytes(b"stand-in")
    body = """
  <bsdf type="twosided" id="gold"><bsdf type="conductor"><string name="material" value="Cu"/></bsdf></bsdf>
  <texture type="checkerboard" id="check"><rgb name="color0" value="0.9"/><rgb name="color1" value="0.1, 0.2, 0.3"/>
    <transform name="to_uv"><scale value="4"/></transform></texture>
  <shape type="rectangle" id="a"><ref id="gold"/></shape>
  <shape type="disk" id="b"><ref id="gold"/><boolean name="caustic_caster_single" value="true"/></shape>
  <shape type="rectangle" id="c"><bsdf type="diffuse"><ref name="reflectance" id="check"/></bsdf></shape>
  <shape type="sphere" id="d"><bsdf type="normalmap"><texture name="normalmap" type="bitmap"><string name="filename" value="nm.exr"/>
      <boolean name="raw" value="true"/></texture><float name="tiles" value="3"/><boolean name="use_slopes" value="false"/>
      <bsdf type="dielectric"/></bsdf></shape>
  <emitter type="directional"><vector name="direction" x="0" y="-2" z="0"/><rgb name="irradiance" value="3"/>
    <boolean name="caustic_emitter_single" value="true"/></emitter>
  <emitter type="constant"><spectrum name="radiance" value="0.25"/></emitter>
  <emitter type="point"><transform name="to_world"><translate x="1" y="2" z="3"/></transform><rgb name="intensity" value="5, 6, 7"/></emitter>"""
    s = load_scene(write(tmp_path, "a.xml", SHAPE_XML.format(body=body)))
    a, b, c, d = s.shapes
    assert a.material == b.material and s.materials[a.material].name == "gold" and s.materials[a.material].twosided
    np.testing.assert_array_equal(s.materials[a.material].eta, ior_tables.CONDUCTOR_IOR["Cu"][0])
    tex = s.materials[c.material].reflectance
    assert tex.kind == "checker"
    np.testing.assert_array_equal(tex.color0, [0.9] * 3)
    np.testing.assert_array_equal(tex.uv_transform, [[4, 0, 0], [0, 4, 0]])
    nm = s.materials[d.material].normalmap
    assert (Path(nm.filename), nm.tiles, nm.use_slopes) == (tmp_path / "nm.exr", 3.0, False)
    point0, directional, constant, point = s.emitters
    np.testing.assert_array_equal(directional.direction, [0, -1, 0])
    np.testing.assert_array_equal(point.position, [1, 2, 3])
    np.testing.assert_array_equal(constant.radiance, [0.25] * 3)
    # flags: casters given in the file (only b), receivers and emitters given (directional only)
    assert [sh.caster for sh in s.shapes] == [False, True, False, False]
    assert s.flag_sources == {"casters": "file", "receivers": "inferred", "emitters": "file"}
    assert [e.caustic for e in s.emitters] == [False, True, False, False]
    assert [sh.receiver for sh in s.shapes] == [True, False, True, True]


def test_parameters_override_defaults(tmp_path):
    body = """<default name="r" value="1"/><shape type="sphere"><float name="radius" value="$r"/></shape>"""
    path = write(tmp_path, "a.xml", SHAPE_XML.format(body=body))
    assert load_scene(path).shapes[0].radius == 1.0
    assert load_scene(path, **{"param.r": 2.5}).shapes[0].radius == 2.5
    assert load_scene(path, param__r="0.5").shapes[0].radius == 0.5
    with pytest.raises(InputError, match=r"param\.rr: .*has no parameter \$rr"):
        load_scene(path, **{"param.rr": 2})


def test_inference_without_flags(tmp_path):
    body = """
  <shape type="sphere" id="glass"><bsdf type="dielectric"/></shape>
  <shape type="sphere" id="gloss"><bsdf type="roughconductor"><float name="alpha" value="0.05"/></bsdf><point name="center" x="3"/></shape>
  <shape type="sphere" id="matte_metal"><bsdf type="roughconductor"><float name="alpha" value="0.3"/></bsdf><point name="center" x="-3"/></shape>
  <shape type="rectangle" id="floor"><transform name="to_world"><scale value="50"/></transform></shape>
  <shape type="rectangle" id="small"><emitter type="area"/><transform name="to_world"><scale value="0.1"/><translate z="9"/></transform></shape>
  <shape type="rectangle" id="big"><emitter type="area"/><transform name="to_world"><scale value="20"/><translate z="10"/></transform></shape>
  <emitter type="constant"/>"""
    s = load_scene(write(tmp_path, "a.xml", SHAPE_XML.format(body=body)))
    by = {sh.name: sh for sh in s.shapes}
    assert [by[n].caster for n in ("glass", "gloss", "matte_metal", "floor", "small")] == [True, True, False, False, False]
    assert [by[n].receiver for n in ("glass", "gloss", "matte_metal", "floor", "small")] == [False, False, True, True, False]
    point, small, big, const = s.emitters
    assert (point.caustic, small.caustic, big.caustic, const.caustic) == (True, True, False, False)
    assert s.flag_sources == {"casters": "inferred", "receivers": "inferred", "emitters": "inferred"}
    text = "\n".join(describe_inference(s))
    assert "shape 0 'glass' (sphere, dielectric eta=1.5042): caster, caster_multi, bouncer" in text
    assert "shape 2 'matte_metal' (sphere, roughconductor alpha=0.3): receiver" in text
    assert "emitter 2 'area_2'" in text and "not sampled by SMS" in text
