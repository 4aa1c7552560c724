"""Mitsuba 3's `thindielectric` in the scene layer: the XML importer against the properties
Mitsuba 3 itself reads from the same file (defaults, named and numeric IORs, tints), the TOML
reader and writer (a round trip), the feature switch and the caustic roles a pane gets, and the
one-line errors: a pane tagged as a caustic caster or bouncer (it bends no light, so no manifold
walk solves through it), a tint texture, a property the pane does not have."""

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


def scene_xml(*bsdfs: str, shape_extra: str = "", extra: str = "") -> str:
    shapes = "".join(
        f'<shape type="rectangle"><transform name="to_world"><translate x="{3 * i}"/></transform>{b}{shape_extra}</shape>\n'
        for i, b in enumerate(bsdfs)
    )
    return (f'<scene version="3.0.0">\n{shapes}{extra}'
            '<emitter type="point"><point name="position" x="0" y="5" z="0"/></emitter>\n</scene>\n')


BSDFS = {
    "defaults": '<bsdf type="thindielectric" id="defaults"/>',
    "numeric": '<bsdf type="thindielectric" id="numeric"><float name="int_ior" value="1.9"/><float name="ext_ior" value="1.2"/></bsdf>',
    "named": ('<bsdf type="thindielectric" id="named"><string name="int_ior" value="pet"/><string name="ext_ior" value="water"/>'
              '<rgb name="specular_reflectance" value="0.9, 0.8, 0.7"/><rgb name="specular_transmittance" value="0.2, 0.6, 0.95"/></bsdf>'),
    "grey": '<bsdf type="thindielectric" id="grey"><float name="specular_transmittance" value="0.5"/></bsdf>',
}


def test_thindielectric_reads_as_mitsuba_does(tmp_path):
    mi = pytest.importorskip("mitsuba")
    mi.set_variant("scalar_rgb")
    path = write(tmp_path, "t.xml", scene_xml(*BSDFS.values()))
    sc = load_scene(path)
    mats = {m.name: m for m in sc.materials}
    theirs = {s.bsdf().id(): mi.traverse(s.bsdf()) for s in mi.load_file(str(path)).shapes()}
    assert set(mats) == set(theirs) == set(BSDFS)
    for name, m in mats.items():
        assert m.kind == "thindielectric", name
        assert m.int_ior / m.ext_ior == pytest.approx(theirs[name]["eta"], rel=1e-6), name
        # Mitsuba keeps a tint only where the file gives one; its absence is 1
        for attr in ("specular_reflectance", "specular_transmittance"):
            want = np.array(theirs[name][f"{attr}.value"]) if f"{attr}.value" in theirs[name] else np.ones(3)
            np.testing.assert_allclose(getattr(m, attr), np.broadcast_to(want, (3,)), rtol=1e-6, err_msg=f"{name} {attr}")
    d = mats["defaults"]
    assert (d.int_ior, d.ext_ior) == pytest.approx((1.5046, 1.000277), rel=1e-6)  # bk7 in air
    assert not d.twosided and d.normalmap is None
    # a pane casts no caustics: it is no caster, bouncer or chain vertex
    assert not any(s.caster or s.caster_multi or s.bouncer for s in sc.shapes)
    d = derive_features(sc, "pt").defines
    assert d.get("HAS_THINDIELECTRIC") == 1 and d.get("HAS_RECTANGLE") == 1
    assert not {"HAS_DIFFUSE", "HAS_DIELECTRIC", "HAS_TEXTURES"} & set(d)
    assert "SMS" not in derive_features(sc, "sms").defines  # no caster, no chain


def test_thindielectric_round_trips_through_toml(tmp_path):
    ours = load_scene(write(tmp_path, "t.xml", scene_xml(*BSDFS.values())))
    text = dumps_toml(ours, base_dir=tmp_path)
    assert text.count('kind = "thindielectric"') == len(BSDFS) and "specular_transmittance = " in text
    back = load_scene(write(tmp_path, "t.toml", text))
    assert len(back.materials) == len(ours.materials)
    for a, b in zip(ours.materials, back.materials):
        assert (b.kind, b.name, b.twosided) == (a.kind, a.name, a.twosided)
        assert (b.int_ior, b.ext_ior) == (a.int_ior, a.ext_ior)
        np.testing.assert_array_equal(b.specular_reflectance, a.specular_reflectance)
        np.testing.assert_array_equal(b.specular_transmittance, a.specular_transmittance)
    assert dumps_toml(back, base_dir=tmp_path) == text


def test_toml_thindielectric_defaults_and_names(tmp_path):
    text = """version = 1
[materials.pane]
kind = "thindielectric"
[materials.tinted]
kind = "thindielectric"
int_ior = "acrylic glass"
ext_ior = 1.33
specular_transmittance = [0.3, 0.6, 0.9]
[[shapes]]
kind = "rectangle"
material = "pane"
[[shapes]]
kind = "disk"
material = "tinted"
[[emitters]]
kind = "point"
position = [0, 4, 0]
"""
    sc = load_scene(write(tmp_path, "t.toml", text))
    pane, tinted = sc.materials
    assert pane.kind == tinted.kind == "thindielectric"
    assert (pane.int_ior, pane.ext_ior) == pytest.approx((1.5046, 1.000277), rel=1e-6)
    np.testing.assert_array_equal(pane.specular_reflectance, 1.0)
    np.testing.assert_array_equal(pane.specular_transmittance, 1.0)
    assert (tinted.int_ior, tinted.ext_ior) == pytest.approx((1.49, 1.33), rel=1e-6)
    np.testing.assert_allclose(tinted.specular_transmittance, [0.3, 0.6, 0.9])
    assert derive_features(sc, "pt").defines.get("HAS_THINDIELECTRIC") == 1


@pytest.mark.parametrize("tag", ["caustic_caster_single", "caustic_caster_multi", "caustic_bouncer"])
def test_a_thindielectric_caster_is_a_one_line_error(tmp_path, tag):
    # The pane is tagged beside a gold mirror that may cast: only the pane's tag is refused.
    gold = ('<shape type="sphere" id="ball"><point name="center" x="0" y="2" z="0"/><bsdf type="conductor"/>'
            '<boolean name="caustic_caster_single" value="true"/></shape>\n')
    path = write(tmp_path, "c.xml", scene_xml(BSDFS["named"], shape_extra=f'<boolean name="{tag}" value="true"/>', extra=gold))
    with pytest.raises(InputError) as err:
        load_scene(path)
    msg = str(err.value)
    assert "\n" not in msg and "c.xml" in msg and "shape rectangle_0" in msg and tag in msg and "thindielectric" in msg, msg
    toml = f"""version = 1
[materials.pane]
kind = "thindielectric"
[[shapes]]
kind = "rectangle"
name = "window"
material = "pane"
{tag} = true
"""
    with pytest.raises(InputError, match=rf"shape window is tagged {tag}, but its material is thindielectric") as err:
        load_scene(write(tmp_path, "c.toml", toml))
    assert "\n" not in str(err.value)


def test_a_thindielectric_caster_made_in_python_is_refused_at_render(tmp_path):
    from causticl.rendering.engine import check_scene

    sc = load_scene(write(tmp_path, "c.xml", scene_xml(BSDFS["defaults"])))
    sc.shapes[0].bouncer = True
    with pytest.raises(InputError, match=r"shape rectangle_0 is tagged caustic_bouncer, but its material is thindielectric"):
        check_scene(sc, "sms")


@pytest.mark.parametrize("bsdf, line, needle", [
    ('<bsdf type="thindielectric">\n<texture type="checkerboard" name="specular_transmittance"/></bsdf>', 3, "a texture is not supported here"),
    ('<bsdf type="thindielectric">\n<float name="alpha" value="0.1"/></bsdf>', 3, "alpha"),
    ('<bsdf type="thindielectric">\n<string name="int_ior" value="unobtainium"/></bsdf>', 3, "unobtainium"),
    ('<bsdf type="thindielectric">\n<rgb name="specular_transmittance" value="1.5, 0.2, 0.2"/></bsdf>', None, "must lie within 0..1"),
    ('<bsdf type="thindielectric">\n<float name="int_ior" value="-1.5"/></bsdf>', None, "int_ior"),
])
def test_thindielectric_errors_name_the_line_and_property(tmp_path, bsdf, line, needle):
    path = write(tmp_path, "e.xml", scene_xml(bsdf))
    with pytest.raises(InputError) as err:
        load_scene(path)
    msg = str(err.value)
    assert "\n" not in msg and needle in msg and (line is None or f"e.xml:{line}:" in msg), msg
