"""Mitsuba 3's `plastic` in the scene layer: the XML importer against the properties Mitsuba 3
itself reads from the same file (defaults, named IORs, textures, nonlinear, twosided), the TOML
reader and writer (a round trip), the feature switches a plastic scene derives, and the one-line
errors: a plastic tagged as a caustic caster or bouncer (no manifold walk solves through it), a
specular_reflectance texture, a property plastic does not have."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from causticl.errors import InputError
from causticl.scene import load_scene
from causticl.scene.formats.toml_writer import dumps_toml
from causticl.upload.features import derive_features


def write(folder: Path, name: str, text: str) -> Path:
    p = folder / name
    p.write_text(text)
    return p


def one_line_error(path: Path) -> str:
    """The message of the InputError that loading `path` raises, checked to be one line."""
    with pytest.raises(InputError) as err:
        load_scene(path)
    msg = str(err.value)
    assert "\n" not in msg, msg
    return msg


def scene_xml(*bsdfs: str, shape_extra: str = "") -> str:
    shapes = "".join(
        f'<shape type="sphere"><point name="center" x="{2 * i}" y="0" z="0"/>{b}{shape_extra}</shape>\n' for i, b in enumerate(bsdfs)
    )
    return (f'<scene version="3.0.0">\n{shapes}'
            '<emitter type="point"><point name="position" x="0" y="5" z="0"/></emitter>\n</scene>\n')


BSDFS = {
    "defaults": '<bsdf type="plastic" id="defaults"/>',
    "shiny": '<bsdf type="plastic" id="shiny"><rgb name="diffuse_reflectance" value="0.1, 0.27, 0.36"/><float name="int_ior" value="1.9"/></bsdf>',
    "named": ('<bsdf type="plastic" id="named"><string name="int_ior" value="bk7"/><string name="ext_ior" value="water"/>'
              '<rgb name="specular_reflectance" value="0.9, 0.8, 0.7"/><boolean name="nonlinear" value="true"/></bsdf>'),
    "checker": ('<bsdf type="plastic" id="checker"><texture type="checkerboard" name="diffuse_reflectance">'
                '<rgb name="color0" value="0.8, 0.1, 0.1"/><rgb name="color1" value="0.1, 0.1, 0.8"/></texture></bsdf>'),
    "twosided": '<bsdf type="twosided" id="twosided"><bsdf type="plastic"><float name="diffuse_reflectance" value="0.3"/></bsdf></bsdf>',
}


def test_plastic_reads_as_mitsuba_does(tmp_path):
    mi = pytest.importorskip("mitsuba")
    mi.set_variant("scalar_rgb")
    path = write(tmp_path, "p.xml", scene_xml(*BSDFS.values()))
    sc = load_scene(path)
    mats = {m.name: m for m in sc.materials}
    theirs = {s.bsdf().id(): mi.traverse(s.bsdf()) for s in mi.load_file(str(path)).shapes()}
    for name, m in mats.items():
        assert m.kind == "plastic", name
        assert m.int_ior / m.ext_ior == pytest.approx(theirs[name]["eta"] if name != "twosided" else mi.traverse(
            mi.load_dict({"type": "plastic"}))["eta"], rel=1e-6), name
    d = mats["defaults"]
    assert (d.int_ior, d.ext_ior) == pytest.approx((1.49, 1.000277), rel=1e-6)  # polypropylene, air
    np.testing.assert_allclose(d.reflectance.value, 0.5)
    np.testing.assert_allclose(d.specular_reflectance, 1.0)
    assert not d.nonlinear and not d.twosided
    np.testing.assert_allclose(mats["shiny"].reflectance.value, np.array(theirs["shiny"]["diffuse_reflectance.value"]), rtol=1e-6)
    named = mats["named"]
    assert named.nonlinear
    np.testing.assert_allclose(named.specular_reflectance, np.array(theirs["named"]["specular_reflectance.value"]), rtol=1e-6)
    chk = mats["checker"].reflectance
    assert chk.kind == "checker"
    np.testing.assert_allclose(chk.color0, np.array(theirs["checker"]["diffuse_reflectance.color0.value"]), rtol=1e-6)
    np.testing.assert_allclose(chk.color1, np.array(theirs["checker"]["diffuse_reflectance.color1.value"]), rtol=1e-6)
    two = mats["twosided"]
    assert two.twosided and two.reflectance.value.tolist() == [0.3, 0.3, 0.3]
    # plastic receives caustics and never casts them
    assert all(s.receiver and not s.caster for s in sc.shapes)


def test_plastic_round_trips_through_toml(tmp_path):
    ours = load_scene(write(tmp_path, "p.xml", scene_xml(*BSDFS.values())))
    text = dumps_toml(ours, base_dir=tmp_path)
    assert 'kind = "plastic"' in text and "diffuse_reflectance = " in text and "nonlinear = true" in text
    back = load_scene(write(tmp_path, "p.toml", text))
    assert len(back.materials) == len(ours.materials)
    for a, b in zip(ours.materials, back.materials):
        assert (b.kind, b.twosided, b.nonlinear) == (a.kind, a.twosided, a.nonlinear)
        assert (b.int_ior, b.ext_ior) == (a.int_ior, a.ext_ior)
        np.testing.assert_array_equal(b.specular_reflectance, a.specular_reflectance)
        assert b.reflectance.kind == a.reflectance.kind
        for f in ("value", "color0", "color1"):
            np.testing.assert_array_equal(getattr(b.reflectance, f), getattr(a.reflectance, f))


def test_toml_plastic_defaults_and_names(tmp_path):
    text = """version = 1
[materials.p]
kind = "plastic"
[materials.q]
kind = "plastic"
diffuse_reflectance = { kind = "checker", color0 = 0.6, color1 = 0.1 }
int_ior = "acrylic glass"
nonlinear = true
[[shapes]]
kind = "sphere"
material = "p"
[[shapes]]
kind = "sphere"
center = [3, 0, 0]
material = "q"
[[emitters]]
kind = "point"
position = [0, 4, 0]
"""
    sc = load_scene(write(tmp_path, "p.toml", text))
    p, q = sc.materials
    assert p.kind == q.kind == "plastic"
    assert (p.int_ior, p.ext_ior) == pytest.approx((1.49, 1.000277), rel=1e-6)
    np.testing.assert_allclose(p.reflectance.value, 0.5)
    assert q.nonlinear and q.reflectance.kind == "checker" and q.int_ior == pytest.approx(1.49, rel=1e-6)
    d = derive_features(sc, "pt").defines
    assert d.get("HAS_PLASTIC") == 1 and d.get("HAS_TEXTURES") == 1 and "HAS_DIFFUSE" not in d
    assert "SMS" not in derive_features(sc, "sms").defines  # no caster, no chain


@pytest.mark.parametrize("tag", ["caustic_caster_single", "caustic_caster_multi", "caustic_bouncer"])
def test_a_plastic_caster_is_a_one_line_error(tmp_path, tag):
    path = write(tmp_path, "c.xml", scene_xml(BSDFS["shiny"], shape_extra=f'<boolean name="{tag}" value="true"/>'))
    with pytest.raises(InputError) as err:
        load_scene(path)
    msg = str(err.value)
    assert "\n" not in msg and "c.xml" in msg and "shape sphere_0" in msg and tag in msg and "plastic" in msg, msg
    toml = f"""version = 1
[materials.p]
kind = "plastic"
[[shapes]]
kind = "sphere"
name = "ball"
material = "p"
{tag} = true
"""
    with pytest.raises(InputError, match=rf"shape ball is tagged {tag}, but its material is plastic"):
        load_scene(write(tmp_path, "c.toml", toml))


def test_a_plastic_caster_made_in_python_is_refused_at_render(tmp_path):
    from causticl.rendering.engine import check_scene

    sc = load_scene(write(tmp_path, "c.xml", scene_xml(BSDFS["shiny"])))
    sc.shapes[0].caster = True
    with pytest.raises(InputError, match=r"shape sphere_0 is tagged caustic_caster_single, but its material is plastic"):
        check_scene(sc, "sms")


@pytest.mark.parametrize("bsdf, line, needle", [
    ('<bsdf type="plastic">\n<texture type="checkerboard" name="specular_reflectance"/></bsdf>', 3, "a texture is not supported here"),
    ('<bsdf type="plastic">\n<float name="alpha" value="0.1"/></bsdf>', 3, "alpha"),
    ('<bsdf type="plastic">\n<string name="int_ior" value="unobtainium"/></bsdf>', 3, "unobtainium"),
    ('<bsdf type="plastic">\n<rgb name="diffuse_reflectance" value="1.5, 0.2, 0.2"/></bsdf>', None, "must lie within 0..1"),
])
def test_plastic_errors_name_the_line_and_property(tmp_path, bsdf, line, needle):
    path = write(tmp_path, "e.xml", scene_xml(bsdf))
    with pytest.raises(InputError) as err:
        load_scene(path)
    msg = str(err.value)
    assert "\n" not in msg and needle in msg and (line is None or f"e.xml:{line}:" in msg), msg
