"""Bad scene input: every case is an InputError (exit status 2) with a one-line message naming
the file and the field, or a warning where the input is usable (degenerate triangles)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from causticl.errors import InputError
from causticl.scene import load_scene

LIGHT = '<emitter type="point"><point name="position" value="0 5 0"/></emitter>'


def xml(tmp_path: Path, body: str, name: str = "a.xml") -> Path:
    p = tmp_path / name
    p.write_text(f'<scene version="3.0.0">\n{body}\n</scene>\n')
    return p


def toml(tmp_path: Path, text: str, name: str = "s.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def expect(pattern: str, fn, *args, **kwargs) -> str:
    with pytest.raises(InputError) as err:
        fn(*args, **kwargs)
    msg = str(err.value)
    assert err.value.exit_code == 2
    assert "\n" not in msg, msg
    assert __import__("re").search(pattern, msg), f"{pattern!r} not in {msg!r}"
    return msg


# ---------------------------------------------------------------------------------------------
# Syntax and hardening


def test_xml_syntax_error_names_file_and_line(tmp_path):
    p = tmp_path / "a.xml"
    p.write_text('<scene version="3.0.0">\n  <shape type="sphere">\n  </shap>\n</scene>\n')
    expect(r"a\.xml:3:\d+: XML syntax error: mismatched tag", load_scene, p)


def test_xml_entity_expansion_is_refused(tmp_path):
    p = tmp_path / "bomb.xml"
    p.write_text('<?xml version="1.0"?>\n<!DOCTYPE scene [\n <!ENTITY a "aaaaaaaaaa">\n <!ENTITY b "&a;&a;&a;&a;&a;&a;&a;&a;">\n]>\n'
                 '<scene version="3.0.0"><string name="x" value="&b;"/></scene>\n')
    expect(r"bomb\.xml:\d+: refused: the file declares a DTD", load_scene, p)


def test_xml_external_entity_is_refused(tmp_path):
    (tmp_path / "secret.txt").write_text("secret")
    p = tmp_path / "ext.xml"
    p.write_text(f'<?xml version="1.0"?>\n<!DOCTYPE scene [<!ENTITY x SYSTEM "file://{tmp_path}/secret.txt">]>\n<scene version="3.0.0">&x;</scene>\n')
    expect(r"ext\.xml:\d+: refused", load_scene, p)


def test_toml_syntax_error_names_file_and_line(tmp_path):
    p = toml(tmp_path, '[camera]\nfov = 28\norigin = = [0, 1]\n')
    expect(r"s\.toml: TOML syntax error: .*line 3", load_scene, p)


def test_unknown_toml_key_names_its_table(tmp_path):
    p = toml(tmp_path, '[materials.gold]\nkind = "conductor"\nalph = 0.1\n')
    expect(r"s\.toml: materials\.gold\.alph: unknown key", load_scene, p)
    p = toml(tmp_path, '[[shapes]]\nkind = "sphere"\nradious = 2\n')
    expect(r"s\.toml: shapes\[0\]\.radious: unknown key", load_scene, p)
    p = toml(tmp_path, '[sms]\ntrails = 3\n')
    expect(r"s\.toml: sms\.trails: unknown key \(known in \[sms\]: .*trials", load_scene, p)


def test_missing_or_odd_scene_files(tmp_path):
    expect(r"nope\.xml: scene file not found", load_scene, tmp_path / "nope.xml")
    (tmp_path / "s.json").write_text("{}")
    expect(r"s\.json: unsupported scene file type '\.json'", load_scene, tmp_path / "s.json")
    p = xml(tmp_path, "")
    p.write_text("")
    expect(r"a\.xml:\d+:\d+: XML syntax error", load_scene, p)


# ---------------------------------------------------------------------------------------------
# Referenced files


def test_missing_mesh_file(tmp_path):
    p = xml(tmp_path, f'{LIGHT}\n<shape type="obj"><string name="filename" value="meshes/none.obj"/></shape>')
    expect(r"a\.xml:3: meshes/none\.obj: mesh file not found", load_scene, p)
    p = toml(tmp_path, '[[shapes]]\nkind = "mesh"\nfilename = "meshes/none.ply"\n[[emitters]]\nkind = "point"\n')
    expect(r"s\.toml: shapes\[0\]\.filename: meshes/none\.ply: mesh file not found", load_scene, p)


def test_missing_texture_file_error_or_gray(tmp_path):
    text = ('[materials.f]\nkind = "diffuse"\nreflectance = { kind = "bitmap", filename = "tex/wood.jpg" }\n'
            '[[shapes]]\nkind = "rectangle"\nmaterial = "f"\n[[emitters]]\nkind = "point"\n')
    p = toml(tmp_path, text)
    expect(r"s\.toml: materials\.f\.reflectance\.filename: texture 'tex/wood\.jpg' not found", load_scene, p)
    s = load_scene(p, **{"textures.missing": "gray"})
    assert s.materials[0].reflectance.kind == "constant" and "tex/wood.jpg" in s.warnings[0]
    expect(r"textures\.missing='grey': must be one of error, gray", load_scene, p, missing_textures="grey")


def test_missing_normal_map_is_an_error_even_with_gray(tmp_path):
    p = xml(tmp_path, f'{LIGHT}\n<shape type="sphere"><bsdf type="normalmap"><string name="filename" value="nm.exr"/>'
                      '<bsdf type="dielectric"/></bsdf></shape>')
    expect(r"a\.xml:3: normal map 'nm\.exr' not found", load_scene, p, missing_textures="gray")


def test_paths_outside_the_scene_folder(tmp_path):
    (tmp_path / "m.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    sub = tmp_path / "scenes"
    sub.mkdir()
    p = xml(sub, f'{LIGHT}\n<shape type="obj"><string name="filename" value="../m.obj"/></shape>')
    expect(r"a\.xml:3: mesh file '\.\./m\.obj' lies outside the scene's folder .*allow_outside_paths=True", load_scene, p)
    assert len(load_scene(p, allow_outside_paths=True).shapes[0].faces) == 1
    p = xml(sub, f'{LIGHT}\n<shape type="obj"><string name="filename" value="{tmp_path / "m.obj"}"/></shape>', "b.xml")
    expect(r"b\.xml:3: mesh file '/.*m\.obj' lies outside", load_scene, p)


def test_symlinks_out_of_the_scene_folder_are_refused(tmp_path):
    """The check was lexical, so a link inside the folder was followed out of it."""
    (tmp_path / "m.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    sub = tmp_path / "scenes"
    sub.mkdir()
    (sub / "link.obj").symlink_to(tmp_path / "m.obj")
    (sub / "inside.obj").symlink_to(sub / "link.obj")  # a link that stays inside resolves outside too
    (sub / "own.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    (sub / "alias.obj").symlink_to("own.obj")
    for name in ("link.obj", "inside.obj"):
        p = xml(sub, f'{LIGHT}\n<shape type="obj"><string name="filename" value="{name}"/></shape>', f"{name}.xml")
        expect(rf"{name}\.xml:3: mesh file '{name}' lies outside the scene's folder", load_scene, p)
        assert len(load_scene(p, allow_outside_paths=True).shapes[0].faces) == 1
    p = xml(sub, f'{LIGHT}\n<shape type="obj"><string name="filename" value="alias.obj"/></shape>', "alias.xml")
    assert len(load_scene(p).shapes[0].faces) == 1


def test_gltf_buffers_outside_its_folder_are_refused(tmp_path):
    """The message of a glTF naming a file outside its folder is ours, one line,
    without a trimesh flag to set."""
    (tmp_path / "m.gltf").write_text('{"asset": {"version": "2.0"}, "buffers": [{"uri": "../secret.bin", "byteLength": 4}]}')
    msg = expect(r"m\.gltf: its buffer '\.\./secret\.bin' lies outside the mesh's folder", load_scene, toml(tmp_path, '[[emitters]]\nkind = "point"\n[[shapes]]\nkind = "mesh"\nfilename = "m.gltf"\n'))
    assert "trimesh" not in msg


def test_infinite_scale_is_named_as_not_finite(tmp_path):
    """An infinite scale was reported as "not affine"."""
    text = '[[emitters]]\nkind = "point"\n[[shapes]]\nkind = "sphere"\ntransform = [{ scale = inf }]\n'
    msg = expect(r"s\.toml: .*transform.*not finite", load_scene, toml(tmp_path, text))
    assert "affine" not in msg
    body = f'{LIGHT}\n<shape type="rectangle"><transform name="to_world"><scale value="inf"/></transform></shape>'
    msg = expect(r"a\.xml:\d+: .*not (a )?finite", load_scene, xml(tmp_path, body))
    assert "affine" not in msg


def test_latin1_obj_loads(tmp_path):
    """A valid OBJ with a Latin-1 comment failed on a missing charset_normalizer."""
    (tmp_path / "l.obj").write_bytes("# caf\xe9 mod\xe8le\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n".encode("latin-1"))
    p = xml(tmp_path, f'{LIGHT}\n<shape type="obj"><string name="filename" value="l.obj"/></shape>')
    s = load_scene(p)
    assert len(s.shapes[0].faces) == 1 and np.allclose(s.shapes[0].vertices[1], [1, 0, 0])


# ---------------------------------------------------------------------------------------------
# Mesh content


def obj_scene(tmp_path, obj_text: str) -> Path:
    (tmp_path / "bad.obj").write_text(obj_text)
    return xml(tmp_path, f'{LIGHT}\n<shape type="obj"><string name="filename" value="bad.obj"/></shape>')


def test_nan_vertex(tmp_path):
    p = obj_scene(tmp_path, "v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n")
    expect(r"a\.xml:3: bad\.obj: vertex 1 is not finite", load_scene, p)


def test_mesh_without_faces(tmp_path):
    p = obj_scene(tmp_path, "v 0 0 0\nv 1 0 0\nv 0 1 0\n")
    expect(r"a\.xml:3: bad\.obj: (the mesh has no faces|the file holds no triangle mesh)", load_scene, p)


def test_unreadable_mesh(tmp_path):
    (tmp_path / "bad.ply").write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 99\nproperty float x\nend_header\n\x00\x01")
    p = xml(tmp_path, f'{LIGHT}\n<shape type="ply"><string name="filename" value="bad.ply"/></shape>')
    expect(r"a\.xml:3: bad\.ply: (cannot read mesh file|the mesh has no faces|the file holds no triangle mesh)", load_scene, p)


def test_degenerate_triangles_are_dropped_and_counted(tmp_path):
    p = obj_scene(tmp_path, "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 2 0 0\nf 1 2 3\nf 1 2 4\nf 1 1 3\n")
    s = load_scene(p)
    np.testing.assert_array_equal(s.shapes[0].faces, [[0, 1, 2]])
    assert any("bad.obj: dropped 2 zero-area triangles" in w for w in s.warnings)


def test_area_weighted_normals_when_the_file_has_none(tmp_path):
    # two triangles sharing vertex 0: one in z = 0 (area 2), one in x = 0 (area 0.5)
    p = obj_scene(tmp_path, "v 0 0 0\nv 2 0 0\nv 0 2 0\nv 0 0 1\nv 0 1 0\nf 1 2 3\nf 1 5 4\n")
    n = load_scene(p).shapes[0].normals
    expected0 = np.array([0, 0, 4.0]) + np.array([1.0, 0, 0])  # cross products: 2 x area
    np.testing.assert_allclose(n[0], expected0 / np.linalg.norm(expected0), atol=1e-15)
    np.testing.assert_allclose(n[1], [0, 0, 1], atol=1e-15)
    np.testing.assert_allclose(n[3], [1, 0, 0], atol=1e-15)


# ---------------------------------------------------------------------------------------------
# Scene content


def test_scene_without_light_loads_with_the_light_warning(tmp_path):
    """No emitter, or only emitters of zero power: the scene loads (it renders black), and
    checks.light_warning gives both the same one line."""
    from causticl.scene.checks import light_warning

    for s in (load_scene(xml(tmp_path, '<shape type="sphere"/>')), load_scene(toml(tmp_path, '[[shapes]]\nkind = "sphere"\n'))):
        assert light_warning(s, "w").startswith("w: the scene has no light")
    dark = load_scene(toml(tmp_path, '[[shapes]]\nkind = "sphere"\n[[emitters]]\nkind = "point"\nintensity = 0\n', "d.toml"))
    msg = light_warning(dark, "w")
    assert msg.startswith("w: the scene has no light") and "zero power" in msg and "\n" not in msg
    dark.emitters[0].intensity = np.array([0.0, 0.0, 1e-3])
    assert light_warning(dark, "w") is None


def test_negative_radius(tmp_path):
    p = xml(tmp_path, f'{LIGHT}\n<shape type="sphere">\n<float name="radius" value="-1"/></shape>')
    expect(r"a\.xml:4: <shape type='sphere'> property radius: radius -1\.0 must be positive", load_scene, p)
    p = xml(tmp_path, f'{LIGHT}\n<shape type="cylinder">\n<float name="radius" value="0"/></shape>', "c.xml")
    expect(r"c\.xml:4: <shape type='cylinder'> property radius: radius 0\.0 must be positive", load_scene, p)
    p = toml(tmp_path, '[[shapes]]\nkind = "cylinder"\nradius = -2\n[[emitters]]\nkind = "point"\n')
    expect(r"s\.toml: shapes\[0\]\.radius: radius -2\.0 must be positive", load_scene, p)


def test_non_uniformly_scaled_sphere(tmp_path):
    p = xml(tmp_path, f'{LIGHT}\n<shape type="sphere"><transform name="to_world">\n<scale x="1" y="2" z="1"/></transform></shape>')
    expect(r"a\.xml:3: <shape type='sphere'>: to_world scales the sphere non-uniformly", load_scene, p)


def test_absurd_film_sizes(tmp_path):
    body = f'{LIGHT}\n<sensor type="perspective"><film type="hdrfilm">\n<integer name="width" value="20000"/></film></sensor>'
    expect(r"a\.xml:4: <film> width 20000 exceeds the limit of 16384 pixels per side", load_scene, xml(tmp_path, body))
    body = f'{LIGHT}\n<sensor type="perspective"><film type="hdrfilm">\n<integer name="height" value="0"/></film></sensor>'
    expect(r"b\.xml:4: <film> height 0 must be at least 1", load_scene, xml(tmp_path, body, "b.xml"))
    p = toml(tmp_path, '[film]\nwidth = 100\nheight = 99999\n[[emitters]]\nkind = "point"\n')
    expect(r"s\.toml: film: film height 99999 exceeds the limit of 16384", load_scene, p)
    ok = toml(tmp_path, '[[emitters]]\nkind = "point"\n', "ok.toml")
    expect(r"ok\.toml \(width/height override\): film width 17000 exceeds the limit of 16384", load_scene, ok, width=17000, height=10)
    body = f'{LIGHT}\n<sensor type="perspective"><film type="hdrfilm">\n<integer name="crop_offset_x" value="700"/></film></sensor>'
    expect(r"d\.xml:\d+: film crop \(offset 700,0, size 768x576\) does not fit the 768x576 film", load_scene, xml(tmp_path, body, "d.xml"))


@pytest.mark.parametrize("body,pattern", [
    ('<shape type="sphere">\n<bsdf type="blendbsdf"/></shape>', r":4: <bsdf type='blendbsdf'> is not supported"),
    ('<shape type="sphere"><bsdf type="roughconductor">\n<float name="alpah" value="0.1"/></bsdf></shape>',
     r":4: <bsdf type='roughconductor'>: property 'alpah' is not supported by causticl"),
    ('\n<shape type="bsplinecurve"/>', r":4: <shape type='bsplinecurve'> is not supported"),
    ('\n<include filename="other.xml"/>', r":4: <include> is not supported"),
    ('\n<foo/>', r":4: unknown element <foo> in <scene>"),
    ('<shape type="sphere">\n<ref id="nothing"/></shape>', r":4: <ref id='nothing'> refers to an id that is not defined"),
    ('<bsdf type="twosided" id="loop">\n<ref id="loop"/></bsdf><shape type="sphere"><ref id="loop"/></shape>',
     r":3: <bsdf type='twosided'> contains itself \(a circular <ref>\)"),
    ('\n<emitter type="projector"/>', r":4: <emitter type='projector'> is not supported \(area, point, spot, directional, constant, envmap\)"),
    ('<shape type="sphere">\n<float name="radius" value="two"/></shape>', r":4: .*'two' is not a number"),
    ('<shape type="sphere">\n<rgb name="radius" value="1"/></shape>', r":4: <shape type='sphere'> property 'radius' must be a <float>"),
    ('\n<integrator type="bdpt"/>', r":4: <integrator type='bdpt'> is not supported"),
    ('<integrator type="path_sms_ss">\n<boolean name="disable_reflected_emitters" value="true"/></integrator>',
     r":4: .*disable_reflected_emitters.*true is not supported"),
    ('<shape type="sphere"><bsdf type="diffuse">\n<spectrum name="reflectance" value="400:0.1, 700:0.5"/></bsdf></shape>',
     r":4: .*wavelength:value spectra are not supported"),
    ('<shape type="sphere"><bsdf type="conductor">\n<string name="material" value="Unobtainium"/></bsdf></shape>',
     r":4: .*unknown conductor material 'Unobtainium' \(known: .*Au"),
    ('<shape type="sphere"><bsdf type="dielectric">\n<string name="int_ior" value="glass"/></bsdf></shape>',
     r":4: .*unknown IOR name 'glass' \(known: .*bk7"),
    ('<shape type="rectangle"><transform name="to_world">\n<skew value="1"/></transform></shape>', r":4: unknown transform operation <skew>"),
    ('<shape type="rectangle"><transform name="to_world">\n<rotate x="1" angel="3"/></transform></shape>',
     r":4: <rotate>: unexpected attribute 'angel'"),
    ('<sensor type="perspective">\n<float name="fov" value="200"/></sensor>', r":4: .*fov.*must be between 0 and 180"),
    ('<sensor type="thinlens"/>', r":3: <sensor type='thinlens'> is not supported"),
    ('<shape type="sphere">\n<string name="filename" value="$nope"/></shape>', r":4: .*undefined parameter \$nope"),
])
def test_unsupported_or_wrong_xml_names_element_and_line(tmp_path, body, pattern):
    expect(r"a\.xml" + pattern, load_scene, xml(tmp_path, f"{LIGHT}\n{body}"))


def test_old_or_missing_scene_version(tmp_path):
    p = tmp_path / "a.xml"
    p.write_text('<scene version="0.6.0"/>')
    expect(r"a\.xml:1: <scene version='0\.6\.0'>: Mitsuba 0\.x scenes use other names", load_scene, p)
    p.write_text("<scene/>")
    expect(r"a\.xml:1: <scene> has no version attribute", load_scene, p)


@pytest.mark.parametrize("text,pattern", [
    ('[[shapes]]\nkind = "cone"\n', r"shapes\[0\]\.kind: 'cone' must be one of rectangle, disk, sphere, cylinder, mesh"),
    ('[[shapes]]\nkind = "sphere"\nmaterial = "gold"\n', r"shapes\[0\]\.material: no material named 'gold'"),
    ('[materials.m]\nkind = "roughconductor"\nalpha = -0.1\n', r"materials\.m\.alpha: -0\.1 must be positive"),
    ('[materials.m]\nkind = "diffuse"\nreflectance = [0.5, -0.1, 0.2]\n', r"materials\.m\.reflectance: colour .* negative"),
    ('[camera]\norigin = [0, 0, 0]\ntarget = [0, 0, 0]\n', r"camera\.origin: lookat: origin and target coincide"),
    ('[[shapes]]\nkind = "rectangle"\ntransform = [{ scale = 2, translate = [1, 0, 0] }]\n',
     r"shapes\[0\]\.transform\[0\]: each operation has exactly one of"),
    ('[materials.m]\nkind = "diffuse"\nnormalmap = { kind = "gaussian", slope_std = 0.1 }\n',
     r"materials\.m\.normalmap\.correlation_length: missing"),
    ('[[animation]]\ntarget = "shape:ghost"\nkind = "rotate"\naxis = [0, 1, 0]\n', r"animation\[0\]\.target: no shape 'ghost'"),
    ('version = 2\n', r"version: this causticl reads scene format version 1, not 2"),
    ('[render]\nspp = "many"\n', r"render\.spp: expected an integer, got 'many'"),
])
def test_bad_toml_values_name_the_key(tmp_path, text, pattern):
    expect(r"s\.toml: " + pattern, load_scene, toml(tmp_path, text + '[[emitters]]\nkind = "point"\n'))


def test_area_light_on_a_missing_shape_is_refused():
    """A scene edited in Python so that its area light names a shape no longer there: a one-line
    error naming the emitter, before any kernel reads past the shape table."""
    from causticl.rendering.engine import render

    scene = load_scene(Path(__file__).resolve().parents[2] / "scenes" / "gold-ring.xml", width=8, height=6)
    scene.shapes = [s for s in scene.shapes if s.kind != "cylinder"]  # the light's shape index now dangles
    with pytest.raises(InputError, match=r"emitter \S+: area light attached to shape 2, but the scene has 2 shapes"):
        render(scene, method="pt", spp=1, progress=False)
