"""The TOML scene format: the documented example, round trips (TOML -> Scene -> TOML, Mitsuba XML
-> TOML), parameter overrides and built-in scene lookup."""

from __future__ import annotations

import dataclasses
import math
import re
from pathlib import Path

import numpy as np
import pytest
from conftest import REFERENCE_SCENES as REF
from conftest import needs_reference_scenes

from causticl.errors import InputError
from causticl.scene import apply_overrides, load_scene, model, scenes
from causticl.scene import ior as ior_tables
from causticl.scene.formats.toml_writer import dumps_toml, save_toml

REPO = Path(__file__).resolve().parents[2]
FLOOR_OBJ = """v -5 0 5
v 5 0 5
v -5 0 -5
v 5 0 -5
vt 0 0
vt 1 0
vt 0 1
vt 1 1
f 2/2 3/3 1/1
f 2/2 4/4 3/3
"""


def doc_example() -> str:
    text = (REPO / "docs" / "scene-format.md").read_text()
    section = text[text.index("## Complete example"):]
    return re.search(r"```toml\n(.*?)```", section, re.S).group(1)


@pytest.fixture
def example(tmp_path) -> Path:
    (tmp_path / "meshes").mkdir()
    (tmp_path / "meshes" / "floor.obj").write_text(FLOOR_OBJ)
    (tmp_path / "textures").mkdir()
    (tmp_path / "textures" / "wood.png").write_bytes(b"stand-in: only its existence is checked at load time")
    path = tmp_path / "example.toml"
    path.write_text(doc_example())
    return path


def assert_same(a, b, path="scene", skip=("path", "warnings", "source")):
    """Field-by-field equality of two models (numpy arrays exactly)."""
    if dataclasses.is_dataclass(a):
        assert type(a) is type(b), path
        for f in dataclasses.fields(a):
            if f.name not in skip:
                assert_same(getattr(a, f.name), getattr(b, f.name), f"{path}.{f.name}", skip)
    elif isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=path)
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            assert_same(x, y, f"{path}[{i}]", skip)
    elif isinstance(a, dict):
        assert a.keys() == b.keys(), path
        for k in a:
            assert_same(a[k], b[k], f"{path}[{k}]", skip)
    else:
        assert a == b, f"{path}: {a!r} != {b!r}"


def test_documented_example_loads_with_the_documented_meaning(example):
    s = load_scene(example)
    assert s.name == "gold-ring-demo"
    assert (s.render.method, s.render.spp, s.render.max_depth) == ("reuse", 64, 6)
    assert (s.sms.trials, s.sms.uniqueness_threshold, s.sms.twostage, s.reuse.size) == (16, 1e-5, True, 2)
    cam = s.camera
    np.testing.assert_allclose(cam.origin, [0, 40, 40])
    np.testing.assert_allclose(cam.forward, np.array([0, -1, -1]) / math.sqrt(2), atol=1e-15)
    assert (cam.fov, cam.fov_axis, cam.width, cam.height, cam.rfilter) == (28.0, "larger", 720, 540, "gaussian")

    mats = {m.name: m for m in s.materials}
    np.testing.assert_array_equal(mats["gold"].eta, ior_tables.CONDUCTOR_IOR["Au"][0])
    assert mats["gold"].twosided
    assert (mats["bumpy_gold"].alpha_u, mats["bumpy_gold"].distribution) == (0.02, "beckmann")
    assert mats["bumpy_gold"].normalmap.procedural == {
        "kind": "gaussian", "slope_std": 0.1, "correlation_length": 8, "resolution": 256, "seed": 3, "tileable": True}
    assert (mats["glass"].int_ior, mats["glass"].ext_ior) == (ior_tables.DIELECTRIC_IOR["bk7"], ior_tables.DIELECTRIC_IOR["air"])
    floor_tex = mats["floor"].reflectance
    assert floor_tex.kind == "bitmap" and Path(floor_tex.filename) == example.parent / "textures" / "wood.png"
    np.testing.assert_array_equal(floor_tex.uv_transform, [[3, 0, 0], [0, 3, 0]])
    tiles = mats["tiles"].reflectance
    assert (tiles.kind, tiles.tiles, tiles.grout) == ("tiles", 8.0, 0.05)
    np.testing.assert_array_equal(tiles.color1, [0.1] * 3)

    by = {sh.name: sh for sh in s.shapes}
    ring = by["ring"]
    np.testing.assert_allclose(ring.p0, [0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(ring.p1, [0, 4, 0], atol=1e-12)
    assert ring.radius == pytest.approx(10)
    np.testing.assert_allclose(by["ball"].center, [15, 3, 0])
    assert by["ball"].radius == 3.0
    floor = by["floor"]
    assert floor.kind == "mesh" and len(floor.faces) == 2 and floor.flip_tex_coords
    np.testing.assert_allclose(floor.normals, np.tile([0.0, 1.0, 0.0], (4, 1)))  # computed: the file has none
    np.testing.assert_allclose(floor.uvs[1], [1, 1])  # vt (1, 0) flipped to (1, 1)

    light, fill = s.emitters
    assert light.kind == "area" and s.shapes[light.shape].name == "light" and light.caustic
    np.testing.assert_allclose(s.shapes[light.shape].to_world[:3, 3], [-12, 10, 8])
    assert fill.kind == "point" and not fill.caustic  # the file tags emitters, fill has none
    np.testing.assert_array_equal(fill.intensity, [50.0] * 3)
    rot, blur = s.animation
    assert (rot.target, rot.kind, rot.degrees_per_frame) == (f"shape:{s.shapes.index(ring)}", "rotate", 2.0)
    assert (blur.target, blur.kind, blur.blur_per_frame) == (f"normalmap:{s.materials.index(mats['bumpy_gold'])}", "blur", 0.25)
    assert s.flag_sources == {"casters": "file", "receivers": "file", "emitters": "file"}


@needs_reference_scenes
def test_ring_in_toml_equals_ring_xml(example):
    """The example's ring, light and camera are written as in ring.xml: same numbers."""
    t = load_scene(example)
    x = load_scene(REF / "ring.xml")
    np.testing.assert_allclose(t.camera.to_world, x.camera.to_world, atol=1e-14)
    t_ring = next(sh for sh in t.shapes if sh.name == "ring")
    x_ring = next(sh for sh in x.shapes if sh.kind == "cylinder")
    np.testing.assert_allclose(t_ring.to_world, x_ring.to_world, atol=1e-14)
    np.testing.assert_allclose(t.shapes[t.emitters[0].shape].to_world, x.shapes[x.emitters[0].shape].to_world, atol=1e-14)


def test_toml_round_trip(example):
    first = load_scene(example)
    out = example.parent / "again.toml"
    save_toml(first, out)
    second = load_scene(out)
    second.name = first.name
    assert_same(first, second)
    assert dumps_toml(second, base_dir=example.parent) == out.read_text()


@needs_reference_scenes
@pytest.mark.parametrize("name", ["ring.xml", "sphere_sms.xml"])
def test_xml_to_toml_round_trip(tmp_path, name):
    x = load_scene(REF / name, missing_textures="gray")
    out = tmp_path / "scene.toml"
    out.write_text(dumps_toml(x))  # no base folder: absolute file names
    t = load_scene(out, allow_outside_paths=True)
    assert_same(x, t)


def test_small_scene_without_flags_infers_them(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text("""
[materials.mirror]
kind = "conductor"
[[shapes]]
kind = "disk"
material = "mirror"
transform = [{ scale = 2 }, { translate = [0, 0, 1] }]
[[shapes]]
kind = "rectangle"
transform = [{ scale = 10 }]
[[emitters]]
kind = "point"
position = [0, 0, 5]
intensity = [1, 2, 3]
""")
    s = load_scene(path)
    disk, floor = s.shapes
    assert (disk.caster, disk.receiver, floor.caster, floor.receiver) == (True, False, False, True)
    assert s.emitters[0].caustic and s.flag_sources["emitters"] == "inferred"
    np.testing.assert_array_equal(s.materials[disk.material].eta, [0, 0, 0])  # Mitsuba's 'none'
    assert s.materials[floor.material].name == "default"
    text = dumps_toml(s)
    assert "caustic_caster_single" not in text  # inferred tags are not written, they are inferred again
    out = tmp_path / "t.toml"
    out.write_text(text)
    assert_same(s, load_scene(out))


# ---------------------------------------------------------------------------------------------
# Overrides


def test_overrides_convert_types(example):
    s = load_scene(example)
    apply_overrides(s, {"sms.trials": "32", "reuse.size": "4", "render.max_depth": "4", "sms.twostage": "false",
                        "render.spp": "none", "camera.fov": "30.5", "sms.solver_threshold": "1e-6", "reuse.temporal": "no"})
    assert (s.sms.trials, s.reuse.size, s.render.max_depth, s.sms.twostage) == (32, 4, 4, False)
    assert (s.render.spp, s.camera.fov, s.sms.solver_threshold, s.reuse.temporal) == (None, 30.5, 1e-6, False)
    s2 = load_scene(example, sms__trials=8, **{"render.method": "sms", "camera.width": 100})
    assert (s2.sms.trials, s2.render.method, s2.camera.width, s2.camera.height) == (8, "sms", 100, 540)


@pytest.mark.parametrize("key,value,message", [
    ("sms.trails", "16", r"unknown parameter 'sms\.trails' \(known in sms: .*trials"),
    ("foo.bar", "1", r"unknown parameter 'foo\.bar'"),
    ("trials", "1", r"unknown parameter 'trials'"),
    ("reuse.size", "3", r"reuse\.size=3: must be a power of two"),
    ("render.method", "fast", r"render\.method='fast': must be one of pt, sms, sms-unbiased, mnee, reuse"),
    ("sms.trials", "abc", r"sms\.trials='abc': expected an integer"),
    ("sms.max_trials", "1.5", r"sms\.max_trials='1\.5': expected an integer"),
    ("sms.twostage", "maybe", r"sms\.twostage='maybe': expected none or true or false"),
    ("render.max_depth", "0", r"render\.max_depth=0: must be at least 1"),
    ("camera.width", "20000", r"camera\.width=20000: must be between 1 and 16384"),
    ("param.light_angle", "3", r"param\.light_angle: takes effect only while a scene file is read"),
])
def test_bad_overrides_name_the_key(example, key, value, message):
    s = load_scene(example)
    with pytest.raises(InputError, match=message):
        apply_overrides(s, {key: value})


@needs_reference_scenes
def test_width_height_override_drops_crop():
    crop = {"param.crop_offset_x": 420, "param.crop_width": 1080}
    s = load_scene(REF / "plane_sms.xml", missing_textures="gray", **crop)
    assert (s.camera.crop_offset, s.camera.crop_size, s.width, s.height) == ((420, 0), (1080, 1080), 1080, 1080)
    s = load_scene(REF / "plane_sms.xml", missing_textures="gray", width=480, height=270, **crop)
    assert (s.camera.width, s.camera.height, s.camera.crop_size, s.width) == (480, 270, None, 480)
    s = load_scene(REF / "ring.xml", width=360)
    assert (s.camera.width, s.camera.height) == (360, 270)


def test_builtin_scenes_by_name(tmp_path, monkeypatch, example):
    import causticl.paths

    folder = tmp_path / "builtin"
    folder.mkdir()
    (folder / "demo.toml").write_text(example.read_text().replace("filename = \"textures/wood.png\", ", "").replace(
        'kind = "bitmap", to_uv', 'kind = "checker", to_uv').replace('filename = "meshes/floor.obj"', 'filename = "floor.obj"'))
    (folder / "floor.obj").write_text(FLOOR_OBJ)
    (folder / "tiny.xml").write_text('<scene version="3.0.0"><emitter type="point"/><shape type="sphere"/></scene>')
    (folder / "notes.txt").write_text("not a scene")
    monkeypatch.setattr(causticl.paths, "package_data_dir", lambda name: folder)
    assert scenes() == ["demo", "tiny"]
    assert load_scene("demo").name == "gold-ring-demo"
    assert load_scene("tiny").shapes[0].kind == "sphere"
    with pytest.raises(InputError, match=r"unknown scene 'ringg' \(built-in scenes: demo, tiny"):
        load_scene("ringg")


def test_model_defaults_are_unchanged_by_loading(example):
    """Loading must not write into the dataclass defaults shared by other scenes."""
    load_scene(example, **{"sms.trials": 99})
    assert model.SMSParams().trials == 16 and model.Camera().width == 768


def test_glb_mesh_with_node_transform_and_normals(tmp_path):
    import trimesh

    from causticl.scene import transform as tf

    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0.5]])
    n = np.array([[0, 0, 1], [0.1, 0, 1], [0, 0.2, 1], [0.1, 0.1, 1]])
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    uv = np.array([[0, 0], [1, 0], [0, 1], [1, 1.0]])
    mesh = trimesh.Trimesh(v, [[0, 1, 2], [1, 3, 2]], vertex_normals=n, visual=trimesh.visual.TextureVisuals(uv=uv), process=False)
    node = tf.translate([1, 2, 3]) @ tf.rotate([0, 0, 1], 90)
    gltf = trimesh.Scene()
    gltf.add_geometry(mesh, transform=node)
    (tmp_path / "m.glb").write_bytes(gltf.export(file_type="glb"))
    p = tmp_path / "s.toml"
    p.write_text('[[shapes]]\nkind = "mesh"\nfilename = "m.glb"\ntransform = [{ scale = 2 }]\n'
                 'caustic_caster_multi = true\n[[emitters]]\nkind = "point"\ncaustic_emitter_multi = true\n')
    s = load_scene(p)
    sh = s.shapes[0]
    full = tf.scale(2) @ node
    np.testing.assert_allclose(sh.vertices, tf.transform_point(full, v), atol=1e-6)  # GLB stores float32
    np.testing.assert_allclose(sh.normals, tf.transform_normal(full, n), atol=1e-6)
    np.testing.assert_allclose(sh.uvs, uv, atol=1e-7)
    assert not sh.flip_tex_coords
    # a _multi tag implies the role; the model round-trips through the writer
    assert (sh.caster, sh.caster_multi, sh.bouncer, s.emitters[0].caustic, s.emitters[0].caustic_multi) == (True, True, False, True, True)
    out = tmp_path / "t.toml"
    save_toml(s, out)
    assert_same(s, load_scene(out))
