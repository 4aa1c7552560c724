"""Mitsuba 3's `envmap` emitter in the scene layer: the XML importer against what Mitsuba 3 reads
from the same file (scale, to_world, the image), the TOML reader and writer (a round trip), the
feature switch, animation turning the map, and the one-line errors naming the file and line: a
missing or unreadable image, a to_world that is no rotation, a negative scale, a caustic tag on
an environment, two environments in one scene, and the same refusals from the Python API."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from envmaps import write_map

from causticl.errors import InputError
from causticl.scene import load_scene, model
from causticl.scene.formats.toml_writer import dumps_toml
from causticl.upload.features import derive_features


def write(folder: Path, name: str, text: str) -> Path:
    p = folder / name
    p.write_text(text)
    return p


def sky(folder: Path, name: str = "sky.exr", h: int = 6, w: int = 10) -> np.ndarray:
    data = np.random.default_rng(7).uniform(0.0, 2.0, (h, w, 3)).astype(np.float32)
    write_map(folder / name, data)
    return data


def scene_xml(emitter: str, extra: str = "") -> str:
    return ('<scene version="3.0.0">\n<shape type="sphere"><bsdf type="diffuse"/></shape>\n'
            f"{emitter}\n{extra}</scene>\n")


ENVMAP = """<emitter type="envmap" id="sky">
    <string name="filename" value="sky.exr"/>
    <float name="scale" value="2.5"/>
    <transform name="to_world"><rotate y="1" angle="30"/><rotate x="1" angle="-20"/></transform>
</emitter>"""


def test_envmap_reads_as_mitsuba_does(tmp_path):
    mi = pytest.importorskip("mitsuba")
    mi.set_variant("scalar_rgb")
    data = sky(tmp_path)
    path = write(tmp_path, "e.xml", scene_xml(ENVMAP))
    sc = load_scene(path)
    (e,) = sc.emitters
    assert (e.kind, e.name, e.scale, e.filename) == ("envmap", "sky", 2.5, str(tmp_path / "sky.exr"))
    np.testing.assert_array_equal(e.data, data)
    emitter = mi.load_file(str(path)).emitters()[0]
    params = mi.traverse(emitter)
    assert params["scale"] == pytest.approx(e.scale)
    np.testing.assert_allclose(np.array(params["to_world"].matrix), e.to_world, atol=1e-6)
    assert not e.caustic  # an environment is never a caustic emitter (inferred)
    d = derive_features(sc, "pt").defines
    assert d.get("HAS_ENVMAP") == 1 and "HAS_ENV_LIGHT" not in d
    # the defaults: scale 1, no rotation
    sc = load_scene(write(tmp_path, "d.xml", scene_xml('<emitter type="envmap"><string name="filename" value="sky.exr"/></emitter>')))
    assert sc.emitters[0].scale == 1.0 and np.array_equal(sc.emitters[0].to_world, np.eye(4))


def test_envmap_round_trips_through_toml(tmp_path):
    sky(tmp_path)
    ours = load_scene(write(tmp_path, "e.xml", scene_xml(ENVMAP)))
    text = dumps_toml(ours, base_dir=tmp_path)
    assert 'kind = "envmap"' in text and 'filename = "sky.exr"' in text and "scale = 2.5" in text
    back = load_scene(write(tmp_path, "e.toml", text))
    a, b = ours.emitters[0], back.emitters[0]
    assert (b.kind, b.scale, b.filename) == (a.kind, a.scale, a.filename)
    np.testing.assert_allclose(b.to_world, a.to_world, atol=1e-12)
    np.testing.assert_array_equal(b.data, a.data)


def test_toml_envmap_keys_and_defaults(tmp_path):
    sky(tmp_path, "sky.hdr")
    text = """version = 1
[[shapes]]
kind = "sphere"
[[emitters]]
kind = "envmap"
filename = "sky.hdr"
"""
    sc = load_scene(write(tmp_path, "a.toml", text))
    e = sc.emitters[0]
    assert (e.kind, e.scale) == ("envmap", 1.0) and np.array_equal(e.to_world, np.eye(4)) and e.data.shape == (6, 10, 3)
    sc = load_scene(write(tmp_path, "b.toml", text + 'scale = 0.5\nto_world = [{ rotate = [0, 1, 0], angle = 90 }]\n'))
    np.testing.assert_allclose(sc.emitters[0].to_world[:3, :3] @ [0, 0, 1], [1, 0, 0], atol=1e-12)
    assert sc.emitters[0].scale == 0.5


def test_a_rotate_key_turns_the_map():
    from causticl.rendering.sequence import scene_at

    e = model.Emitter(kind="envmap", data=np.ones((3, 4, 3), np.float32))
    sc = model.Scene(emitters=[e], animation=[model.AnimationKey(target="emitter:0", kind="rotate", axis=np.array([0.0, 1.0, 0.0]),
                                                                 degrees_per_frame=30.0)])
    turned = scene_at(sc, 3).emitters[0].to_world
    np.testing.assert_allclose(turned[:3, :3] @ [0, 0, 1], [1, 0, 0], atol=1e-12)


MISSING = '<emitter type="envmap">\n<string name="filename" value="nowhere.exr"/></emitter>'
XML_ERRORS = {
    "missing file": (MISSING, 4, "nowhere.exr' not found"),
    "unreadable file": ('<emitter type="envmap">\n<string name="filename" value="junk.exr"/></emitter>', 4, "junk.exr"),
    "no filename": ('<emitter type="envmap">\n<float name="scale" value="2"/></emitter>', 3, "needs a filename"),
    "scaled to_world": ('<emitter type="envmap"><string name="filename" value="sky.exr"/>\n'
                        '<transform name="to_world"><scale value="2"/></transform></emitter>', 4, "must be a rotation"),
    "negative scale": ('<emitter type="envmap"><string name="filename" value="sky.exr"/>\n<float name="scale" value="-1"/></emitter>', 4, ">= 0"),
    "caustic tag": ('<emitter type="envmap"><string name="filename" value="sky.exr"/>\n'
                    '<boolean name="caustic_emitter_single" value="true"/></emitter>', 4, "cannot be a caustic emitter"),
    "caustic constant": ('<emitter type="constant">\n<boolean name="caustic_emitter_multi" value="true"/></emitter>', 4,
                         "cannot be a caustic emitter"),
    "unknown property": ('<emitter type="envmap"><string name="filename" value="sky.exr"/>\n<float name="gamma" value="2"/></emitter>', 4,
                         "gamma"),
    "two environments": (ENVMAP, None, "are all environments; a scene has one at most"),
}


@pytest.mark.parametrize("case", XML_ERRORS)
def test_envmap_errors_name_the_file_and_line(tmp_path, case):
    sky(tmp_path)
    (tmp_path / "junk.exr").write_bytes(b"not an image at all")
    emitter, line, needle = XML_ERRORS[case]
    extra = '<emitter type="constant"/>\n' if case == "two environments" else ""
    path = write(tmp_path, "e.xml", scene_xml(emitter, extra))
    with pytest.raises(InputError) as err:
        load_scene(path)
    msg = str(err.value)
    assert "\n" not in msg and needle in msg and "e.xml" in msg and (line is None or f"e.xml:{line}:" in msg), msg


def test_toml_envmap_errors_name_the_key(tmp_path):
    base = 'version = 1\n[[shapes]]\nkind = "sphere"\n[[emitters]]\nkind = "envmap"\n'
    sky(tmp_path)
    cases = {
        'filename = "gone.exr"\n': "emitters[0].filename: envmap 'gone.exr' not found",
        'scale = 2\n': "emitters[0].filename: missing",
        'filename = "sky.exr"\nto_world = [{ scale = [1, 2, 1] }]\n': "emitters[0].to_world: must be a rotation",
        'filename = "sky.exr"\ncaustic_emitter_single = true\n': "emitters[0].caustic_emitter_single: an environment cannot be a caustic emitter",
    }
    for i, (body, needle) in enumerate(cases.items()):
        with pytest.raises(InputError) as err:
            load_scene(write(tmp_path, f"t{i}.toml", base + body))
        assert "\n" not in str(err.value) and needle in str(err.value), (body, str(err.value))


@pytest.mark.parametrize("edit, needle", [
    (lambda e: setattr(e, "data", None), "has neither data nor a filename"),
    (lambda e: e.data.__setitem__((0, 0, 0), np.nan), "must be finite"),
    (lambda e: e.data.__setitem__((1, 2, 1), -0.5), "must be finite and lie within 0.."),
    (lambda e: setattr(e, "data", np.ones((4, 5))), "(H, W, 3) array"),
    (lambda e: setattr(e, "scale", float("inf")), "scale inf must be a finite number >= 0"),
    (lambda e: setattr(e, "to_world", np.diag([1.0, 1.0, 3.0, 1.0])), "to_world must be a rotation"),
    (lambda e: setattr(e, "caustic", True), "cannot be a caustic emitter"),
])
def test_the_python_api_validates_as_the_loaders_do(tmp_path, edit, needle):
    from causticl.rendering.engine import check_scene

    sky(tmp_path)
    sc = load_scene(write(tmp_path, "e.xml", scene_xml(ENVMAP)))
    e = sc.emitters[0]
    e.data, e.filename = e.data.copy(), None
    edit(e)
    with pytest.raises(InputError) as err:
        check_scene(sc, "pt")
    assert "\n" not in str(err.value) and needle in str(err.value), str(err.value)


# ---------------------------------------------------------------------------------------------
# the command line


def test_causticl_render_of_an_envmap_scene(tmp_path, capsys):
    from causticl.commands.cli import main as cli_main
    from causticl.imageio import read_image

    sky(tmp_path)
    film = ('<sensor type="perspective"><transform name="to_world"><lookat origin="0, 0, 4" target="0, 0, 0" up="0, 1, 0"/></transform>'
            '<film type="hdrfilm"><integer name="width" value="12"/><integer name="height" value="8"/></film></sensor>')
    path = write(tmp_path, "e.xml", scene_xml(ENVMAP, film))
    out = tmp_path / "e.exr"
    assert cli_main(["render", str(path), "--spp", "2", "-o", str(out), "--quiet"]) == 0
    img = read_image(out)
    assert img.shape == (8, 12, 3) and np.isfinite(img).all() and img.mean() > 0.1
    # a missing map: exit status 2 and one line naming the file and the line
    capsys.readouterr()
    path = write(tmp_path, "m.xml", scene_xml(MISSING, film))
    assert cli_main(["render", str(path), "--spp", "1", "-o", str(tmp_path / "m.exr"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "m.xml:4:" in err and "nowhere.exr' not found" in err, err
