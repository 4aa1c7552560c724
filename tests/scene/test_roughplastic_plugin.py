"""Mitsuba 3's `roughplastic` in the scene layer: the XML importer against the properties Mitsuba 3
itself reads from the same file (defaults, distribution, roughness, named IORs, textures,
nonlinear, twosided), the TOML reader and writer (a round trip), the feature switches, and the
one-line errors: a rough plastic tagged as a caustic caster, an anisotropic roughness and a
coating that does not change the index (Mitsuba 3 refuses both), from XML, TOML and Python."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from test_plastic_plugin import scene_xml, write

from causticl.errors import InputError
from causticl.scene import load_scene
from causticl.scene.formats.toml_writer import dumps_toml
from causticl.upload.features import derive_features

BSDFS = {
    "defaults": '<bsdf type="roughplastic" id="defaults"/>',
    "ggx": ('<bsdf type="roughplastic" id="ggx"><string name="distribution" value="ggx"/><float name="alpha" value="0.3"/>'
            '<rgb name="diffuse_reflectance" value="0.1, 0.27, 0.36"/><float name="int_ior" value="1.9"/>'
            '<boolean name="sample_visible" value="false"/></bsdf>'),
    "named": ('<bsdf type="roughplastic" id="named"><string name="int_ior" value="bk7"/><string name="ext_ior" value="water"/>'
              '<float name="alpha_u" value="0.2"/><float name="alpha_v" value="0.2"/>'
              '<rgb name="specular_reflectance" value="0.9, 0.8, 0.7"/><boolean name="nonlinear" value="true"/></bsdf>'),
    "checker": ('<bsdf type="roughplastic" id="checker"><texture type="checkerboard" name="diffuse_reflectance">'
                '<rgb name="color0" value="0.8, 0.1, 0.1"/><rgb name="color1" value="0.1, 0.1, 0.8"/></texture></bsdf>'),
    "twosided": ('<bsdf type="twosided" id="twosided"><bsdf type="roughplastic"><float name="diffuse_reflectance" value="0.3"/>'
                 '<float name="alpha" value="0.05"/></bsdf></bsdf>'),
}


def _printed(bsdf) -> dict[str, str]:
    return dict(line.strip().rstrip(",").split(" = ", 1) for line in str(bsdf).splitlines() if " = " in line)


def test_roughplastic_reads_as_mitsuba_does(tmp_path):
    mi = pytest.importorskip("mitsuba")
    mi.set_variant("scalar_rgb")
    path = write(tmp_path, "p.xml", scene_xml(*BSDFS.values()))
    sc = load_scene(path)
    mats = {m.name: m for m in sc.materials}
    theirs = {s.bsdf().id(): s.bsdf() for s in mi.load_file(str(path)).shapes()}
    for name, m in mats.items():
        assert m.kind == "roughplastic", name
        if name == "twosided":
            continue
        params, printed = mi.traverse(theirs[name]), _printed(theirs[name])
        assert m.int_ior / m.ext_ior == pytest.approx(params["eta"], rel=1e-6), name
        assert m.alpha_u == m.alpha_v == pytest.approx(params["alpha"], rel=1e-6), name
        assert m.distribution == printed["distribution"], name
        assert m.sample_visible == (printed["sample_visible"] == "1"), name
        assert m.nonlinear == (printed["nonlinear"] == "1"), name
    d = mats["defaults"]
    assert (d.int_ior, d.ext_ior) == pytest.approx((1.49, 1.000277), rel=1e-6)  # polypropylene, air
    assert (d.distribution, d.alpha_u, d.sample_visible) == ("beckmann", pytest.approx(0.1), True)
    np.testing.assert_allclose(d.reflectance.value, 0.5)
    np.testing.assert_allclose(d.specular_reflectance, 1.0)
    assert not d.nonlinear and not d.twosided
    np.testing.assert_allclose(mats["ggx"].reflectance.value, np.array(mi.traverse(theirs["ggx"])["diffuse_reflectance.value"]), rtol=1e-6)
    np.testing.assert_allclose(mats["named"].specular_reflectance, np.array(mi.traverse(theirs["named"])["specular_reflectance.value"]), rtol=1e-6)
    assert mats["checker"].reflectance.kind == "checker"
    two = mats["twosided"]
    assert two.twosided and two.alpha_u == pytest.approx(0.05) and two.reflectance.value.tolist() == [0.3, 0.3, 0.3]
    assert all(s.receiver and not s.caster for s in sc.shapes)  # receives caustics, never casts them
    feats = derive_features(sc, "pt").defines
    assert feats.get("HAS_ROUGHPLASTIC") == 1 and feats.get("HAS_TEXTURES") == 1 and "HAS_PLASTIC" not in feats


def test_roughplastic_round_trips_through_toml(tmp_path):
    ours = load_scene(write(tmp_path, "p.xml", scene_xml(*BSDFS.values())))
    text = dumps_toml(ours, base_dir=tmp_path)
    assert 'kind = "roughplastic"' in text and 'distribution = "ggx"' in text and "nonlinear = true" in text
    back = load_scene(write(tmp_path, "p.toml", text))
    assert len(back.materials) == len(ours.materials)
    for a, b in zip(ours.materials, back.materials):
        for f in ("kind", "twosided", "nonlinear", "int_ior", "ext_ior", "alpha_u", "alpha_v", "distribution", "sample_visible"):
            assert getattr(b, f) == getattr(a, f), f
        np.testing.assert_array_equal(b.specular_reflectance, a.specular_reflectance)
        assert b.reflectance.kind == a.reflectance.kind
        for f in ("value", "color0", "color1"):
            np.testing.assert_array_equal(getattr(b.reflectance, f), getattr(a.reflectance, f))


TOML_SHAPE = """
[[shapes]]
kind = "sphere"
name = "ball"
material = "p"
"""


def test_toml_roughplastic_defaults(tmp_path):
    sc = load_scene(write(tmp_path, "p.toml", 'version = 1\n[materials.p]\nkind = "roughplastic"\nalpha = 0.25\n' + TOML_SHAPE))
    p = sc.materials[0]
    assert p.kind == "roughplastic" and (p.alpha_u, p.alpha_v, p.distribution, p.sample_visible) == (0.25, 0.25, "beckmann", True)
    assert (p.int_ior, p.ext_ior) == pytest.approx((1.49, 1.000277), rel=1e-6)


@pytest.mark.parametrize("tag", ["caustic_caster_single", "caustic_caster_multi", "caustic_bouncer"])
def test_a_roughplastic_caster_is_a_one_line_error(tmp_path, tag):
    path = write(tmp_path, "c.xml", scene_xml(BSDFS["ggx"], shape_extra=f'<boolean name="{tag}" value="true"/>'))
    with pytest.raises(InputError) as err:
        load_scene(path)
    msg = str(err.value)
    assert "\n" not in msg and "c.xml" in msg and "shape sphere_0" in msg and tag in msg and "roughplastic" in msg, msg
    toml = 'version = 1\n[materials.p]\nkind = "roughplastic"\n' + TOML_SHAPE + f"{tag} = true\n"
    with pytest.raises(InputError, match=rf"shape ball is tagged {tag}, but its material is roughplastic"):
        load_scene(write(tmp_path, "c.toml", toml))


@pytest.mark.parametrize("bsdf, line, needle", [
    ('<bsdf type="roughplastic">\n<float name="alpha_u" value="0.1"/><float name="alpha_v" value="0.3"/></bsdf>', 3,
     "roughness is isotropic"),
    ('<bsdf type="roughplastic">\n<string name="int_ior" value="water"/><string name="ext_ior" value="water"/></bsdf>', 3,
     "must change the index"),
    ('<bsdf type="roughplastic">\n<string name="distribution" value="phong"/></bsdf>', 3, "beckmann or ggx"),
    ('<bsdf type="roughplastic">\n<texture type="checkerboard" name="alpha"/></bsdf>', 3, "roughness texture"),
])
def test_roughplastic_errors_name_the_line_and_property(tmp_path, bsdf, line, needle):
    path = write(tmp_path, "e.xml", scene_xml(bsdf))
    with pytest.raises(InputError) as err:
        load_scene(path)
    msg = str(err.value)
    assert "\n" not in msg and needle in msg and f"e.xml:{line}:" in msg, msg


def test_toml_and_python_get_the_same_errors(tmp_path):
    from causticl.rendering.engine import check_scene

    toml = 'version = 1\n[materials.p]\nkind = "roughplastic"\nalpha_u = 0.1\nalpha_v = 0.2\n' + TOML_SHAPE
    with pytest.raises(InputError, match=r"p.toml: materials.p.alpha_u: .*roughness is isotropic"):
        load_scene(write(tmp_path, "p.toml", toml))
    sc = load_scene(write(tmp_path, "q.toml", 'version = 1\n[materials.p]\nkind = "roughplastic"\n' + TOML_SHAPE))
    sc.materials[0].alpha_v = 0.3
    with pytest.raises(InputError, match=r"roughness is isotropic"):
        check_scene(sc, "pt")
    sc.materials[0].alpha_v = sc.materials[0].alpha_u
    sc.materials[0].ext_ior = sc.materials[0].int_ior
    with pytest.raises(InputError, match=r"must change the index"):
        check_scene(sc, "pt")
    sc.materials[0].ext_ior = 1.0
    sc.shapes[0].caster = True
    with pytest.raises(InputError, match=r"shape ball is tagged caustic_caster_single, but its material is roughplastic"):
        check_scene(sc, "sms")
