"""Mitsuba 3's `bumpmap` in the scene layer: the XML importer against what Mitsuba 3 itself reads
from the same file (the nested texture whatever its name, scale, the options and their defaults,
both nestings of twosided), the TOML reader and writer (a round trip), the feature switches, the
caster rule (a bump-mapped mirror or glass is never inferred a caster; tagged, it is a one-line
error naming the plugin and its line, from XML, TOML and Python), and the one-line errors of a
malformed adapter (no texture or two, no BSDF or two, a texture that is no bitmap, a bump map
and a normal map on one material, an anisotropic lobe under it)."""

from __future__ import annotations

import numpy as np
import pytest
from test_plastic_plugin import one_line_error, write

from causticl.errors import InputError
from causticl.scene import load_scene
from causticl.scene.formats.toml_writer import dumps_toml
from causticl.upload.features import derive_features

HEIGHT = '<texture type="bitmap" name="{name}"><string name="filename" value="h.png"/><boolean name="raw" value="true"/></texture>'
UNNAMED_HEIGHT = HEIGHT.replace(' name="{name}"', "")
DIFFUSE = '<bsdf type="diffuse"><rgb name="reflectance" value="0.3, 0.4, 0.5"/></bsdf>'


@pytest.fixture
def folder(tmp_path):
    oiio = pytest.importorskip("OpenImageIO")
    out = oiio.ImageOutput.create(str(tmp_path / "h.png"))
    out.open(str(tmp_path / "h.png"), oiio.ImageSpec(6, 4, 1, "uint8"))
    out.write_image(np.arange(24, dtype=np.uint8).reshape(4, 6, 1) * 10)
    out.close()
    return tmp_path


def scene_xml(*bsdfs: str, shape_extra: str = "") -> str:
    """One rectangle per BSDF, each on its own line (line 2 onwards), and a point light."""
    shapes = "".join(f'<shape type="rectangle">{b}{shape_extra}</shape>\n' for b in bsdfs)
    return f'<scene version="3.0.0">\n{shapes}<emitter type="point"><point name="position" x="0" y="0" z="5"/></emitter>\n</scene>\n'


BSDFS = {
    "defaults": f'<bsdf type="bumpmap" id="defaults">{HEIGHT.format(name="arbitrary")}{DIFFUSE}</bsdf>',
    "options": (f'<bsdf type="bumpmap" id="options"><float name="scale" value="-2.5"/>{HEIGHT.format(name="h")}'
                '<boolean name="flip_invalid_normals" value="false"/><boolean name="use_shadowing_function" value="false"/>'
                '<bsdf type="roughplastic"><float name="alpha" value="0.2"/></bsdf></bsdf>'),
    "unnamed": f'<bsdf type="bumpmap" id="unnamed">{UNNAMED_HEIGHT}{DIFFUSE}</bsdf>',
    "outside": f'<bsdf type="twosided" id="outside"><bsdf type="bumpmap">{HEIGHT.format(name="t")}{DIFFUSE}</bsdf></bsdf>',
    "inside": f'<bsdf type="bumpmap" id="inside">{HEIGHT.format(name="t")}<bsdf type="twosided">{DIFFUSE}</bsdf></bsdf>',
    "mirror": f'<bsdf type="bumpmap" id="mirror">{HEIGHT.format(name="t")}<bsdf type="conductor"/></bsdf>',
}


def test_bumpmap_reads_as_mitsuba_does(folder):
    mi = pytest.importorskip("mitsuba")
    mi.set_variant("scalar_rgb")
    path = write(folder, "b.xml", scene_xml(*BSDFS.values()))
    sc = load_scene(path)
    mats = {m.name: m for m in sc.materials}
    theirs = {s.bsdf().id(): s.bsdf() for s in mi.load_file(str(path)).shapes()}
    for name, m in mats.items():
        assert m.bumpmap is not None and m.bumpmap.texture.kind == "bitmap" and m.bumpmap.texture.raw, name
        assert m.bumpmap.source == f"{path}:{2 + list(BSDFS).index(name)}", name
        if name != "outside":
            assert m.bumpmap.scale == pytest.approx(mi.traverse(theirs[name])["scale"]), name
    d, o = mats["defaults"], mats["options"]
    assert (d.bumpmap.scale, d.bumpmap.flip_invalid_normals, d.bumpmap.use_shadowing_function) == (1.0, True, True)
    assert d.kind == "diffuse" and d.reflectance.value.tolist() == pytest.approx([0.3, 0.4, 0.5])
    assert (o.bumpmap.scale, o.bumpmap.flip_invalid_normals, o.bumpmap.use_shadowing_function) == (-2.5, False, False)
    assert o.kind == "roughplastic" and o.alpha_u == pytest.approx(0.2)
    assert mats["outside"].twosided and mats["outside"].bumpmap.inside_twosided
    assert mats["inside"].twosided and not mats["inside"].bumpmap.inside_twosided
    assert not d.twosided and not d.bumpmap.inside_twosided
    # A bump-mapped mirror is no caster (SMS cannot walk on it); it and the rest receive.
    assert not any(s.caster or s.caster_multi or s.bouncer for s in sc.shapes)
    feats = derive_features(sc, "sms").defines
    assert feats.get("HAS_BUMPMAP") == 1 and feats.get("HAS_TEXTURES") == 1 and "SMS" not in feats
    assert "HAS_BUMPMAP" not in derive_features(load_scene(write(folder, "p.xml", scene_xml(DIFFUSE))), "pt").defines


def test_bumpmap_round_trips_through_toml(folder):
    ours = load_scene(write(folder, "b.xml", scene_xml(*BSDFS.values())))
    text = dumps_toml(ours, base_dir=folder)
    assert "bumpmap = {" in text and "inside_twosided = true" in text
    back = load_scene(write(folder, "b.toml", text))
    assert len(back.materials) == len(ours.materials)
    for a, b in zip(ours.materials, back.materials):
        assert (b.kind, b.twosided) == (a.kind, a.twosided)
        for f in ("scale", "flip_invalid_normals", "use_shadowing_function", "inside_twosided"):
            assert getattr(b.bumpmap, f) == getattr(a.bumpmap, f), f
        ta, tb = a.bumpmap.texture, b.bumpmap.texture
        assert (tb.kind, tb.filename, tb.raw, tb.filter) == (ta.kind, ta.filename, ta.raw, ta.filter)
        np.testing.assert_array_equal(tb.uv_transform, ta.uv_transform)


@pytest.mark.parametrize("bsdf, line, needle", [
    (f'<bsdf type="bumpmap">\n{DIFFUSE}</bsdf>', 2, "needs exactly one nested texture (the height map), found 0"),
    (f'<bsdf type="bumpmap">{HEIGHT.format(name="a")}\n{HEIGHT.format(name="b")}{DIFFUSE}</bsdf>', 3, "found 2"),
    (f'<bsdf type="bumpmap">{HEIGHT.format(name="a")}</bsdf>', 2, "needs exactly one nested BSDF, found 0"),
    (f'<bsdf type="bumpmap">{HEIGHT.format(name="a")}{DIFFUSE}\n{DIFFUSE}</bsdf>', 3, "needs exactly one nested BSDF, found 2"),
    ('<bsdf type="bumpmap">\n<texture type="checkerboard" name="h"/>' + DIFFUSE + "</bsdf>", 3, "the height map must be a bitmap"),
    (f'<bsdf type="bumpmap">{HEIGHT.format(name="a")}<bsdf type="bumpmap">{HEIGHT.format(name="b")}{DIFFUSE}</bsdf></bsdf>', 2,
     "nested bump maps are not supported"),
    (f'<bsdf type="normalmap"><string name="filename" value="h.png"/><bsdf type="bumpmap">{HEIGHT.format(name="a")}{DIFFUSE}</bsdf></bsdf>', 2,
     "one tilt of the shading frame"),
    (f'<bsdf type="bumpmap">{HEIGHT.format(name="a")}<bsdf type="normalmap"><string name="filename" value="h.png"/>{DIFFUSE}</bsdf></bsdf>', 2,
     "one tilt of the shading frame"),
    (f'<bsdf type="bumpmap">{HEIGHT.format(name="a")}<bsdf type="roughconductor"><float name="alpha_u" value="0.1"/>'
     '<float name="alpha_v" value="0.3"/></bsdf></bsdf>', 2, "anisotropic lobe"),
    (f'<bsdf type="bumpmap">{HEIGHT.format(name="a")}\n<float name="scale" value="inf"/>{DIFFUSE}</bsdf>', 3, "not a finite number"),
    (f'<bsdf type="bumpmap">{HEIGHT.format(name="a")}\n<float name="strength" value="2"/>{DIFFUSE}</bsdf>', 3, "'strength' is not supported"),
])
def test_bumpmap_errors_name_the_line(folder, bsdf, line, needle):
    msg = one_line_error(write(folder, "e.xml", scene_xml(bsdf)))
    assert needle in msg and f"e.xml:{line}:" in msg, msg


def test_a_missing_height_file_under_missing_gray_drops_the_bump(folder):
    text = scene_xml(f'<bsdf type="bumpmap">{HEIGHT.format(name="a").replace("h.png", "nope.png")}{DIFFUSE}</bsdf>')
    with pytest.raises(InputError, match=r"e\.xml:2: .*nope\.png' not found"):
        load_scene(write(folder, "e.xml", text))
    sc = load_scene(write(folder, "e.xml", text), **{"textures.missing": "gray"})
    assert sc.materials[0].bumpmap is None and sc.materials[0].kind == "diffuse"
    assert any("nope.png" in w for w in sc.warnings)


TOML = """version = 1
[materials.m]
kind = "conductor"
bumpmap = {{ texture = {{ kind = "bitmap", filename = "h.png", raw = true }}, scale = 0.5 }}

[[shapes]]
kind = "rectangle"
name = "plate"
material = "m"
{extra}"""


@pytest.mark.parametrize("tag", ["caustic_caster_single", "caustic_caster_multi", "caustic_bouncer"])
def test_a_bump_mapped_caster_is_a_one_line_error(folder, tag):
    path = write(folder, "c.xml", scene_xml(BSDFS["mirror"], shape_extra=f'\n<boolean name="{tag}" value="true"/>'))
    msg = one_line_error(path)
    assert "c.xml:3: " in msg and tag in msg and f"<bsdf type='bumpmap'> at {path}:2" in msg, msg
    assert "bump-mapped conductor" in msg and "SMS does not walk" in msg
    with pytest.raises(InputError, match=rf"shape plate is tagged {tag}, but its material is a bump-mapped conductor \(<bsdf type='bumpmap'> at .*c\.toml materials\.m\.bumpmap\)"):
        load_scene(write(folder, "c.toml", TOML.format(extra=f"{tag} = true\n")))


def test_python_api_gets_the_same_errors(folder):
    from causticl.rendering.engine import check_scene

    sc = load_scene(write(folder, "p.toml", TOML.format(extra="")))
    assert sc.materials[0].bumpmap.scale == 0.5 and not sc.shapes[0].caster
    sc.shapes[0].caster = True
    with pytest.raises(InputError, match=r"tagged caustic_caster_single, but its material is a bump-mapped conductor"):
        check_scene(sc, "sms")
    sc.shapes[0].caster = False
    sc.materials[0].bumpmap.texture.kind = "checker"
    with pytest.raises(InputError, match=r"bumpmap texture is checker: a bump map's height must be a bitmap"):
        check_scene(sc, "pt")
    sc.materials[0].bumpmap.texture.kind = "bitmap"
    sc.materials[0].bumpmap.scale = float("nan")
    with pytest.raises(InputError, match=r"bumpmap scale"):
        check_scene(sc, "pt")
    with pytest.raises(InputError, match=r"materials\.m\.bumpmap\.texture: expected a bitmap texture table"):
        load_scene(write(folder, "q.toml", TOML.format(extra="").replace('kind = "bitmap", ', 'kind = "checker", ')))
