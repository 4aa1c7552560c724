"""Robustness and security: hostile scene files, absurd sizes, bad input through the command line
(the exit statuses of causticl.commands.common), the device memory plan, checkpoints and resume (bitwise against an
uninterrupted render), Ctrl-C and SIGTERM, concurrent runs on one build cache, corrupt cache
entries. Fuzzing is tests/test_fuzz.py; the long soak is bench/soak.py."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

import causticl
from causticl.errors import DeviceError, InputError
from causticl.imageio import read_image
from causticl.opencl import cache
from causticl.scene import load_scene
from causticl.upload import scenegpu

CAUSTICL = str(Path(sys.executable).with_name("causticl"))
# A CLI case that only loads a scene ends within a few seconds; one that renders a tiny image on
# a warm cache within tens. Past this it hangs.
CLI_TIMEOUT_S = 120
# Loading a hostile file may allocate what parsing a small file needs, never what its claims
# would: far below this (a 10^6 x 10^6 film is terabytes, a 10^9-face mesh tens of gigabytes).
HOSTILE_PEAK_BYTES = 32 << 20
POLL_S = 0.01
# How long a test waits for a signal it sent itself to be handled (normally well under 0.1 s).
SIGNAL_WAIT_S = 5.0

LIGHT_TOML = '[[emitters]]\nkind = "point"\nposition = [0, 3, 3]\nintensity = 10\n'
CAMERA_TOML = '[camera]\norigin = [0, 1, 4]\ntarget = [0, 0, 0]\n[film]\nwidth = 8\nheight = 6\n'
TRIANGLE_OBJ = "v -1 0 -1\nv 1 0 -1\nv 0 0 1\nf 1 3 2\n"


def cli(*args, cwd=None, env=None, timeout=CLI_TIMEOUT_S) -> subprocess.CompletedProcess:
    return subprocess.run([CAUSTICL, *map(str, args)], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)


def assert_refused(proc: subprocess.CompletedProcess, *needles: str, code: int = 2) -> str:
    """Exit status `code`, one error line on stderr (no traceback) holding every needle."""
    assert proc.returncode == code, f"exit {proc.returncode}, stderr:\n{proc.stderr}"
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("causticl: error: "), proc.stderr
    assert "Traceback" not in proc.stderr
    for n in needles:
        assert n in lines[0], f"{n!r} not in {lines[0]!r}"
    return lines[0]


def write(path: Path, text: str | bytes) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    (path.write_bytes if isinstance(text, bytes) else path.write_text)(text)
    return path


def mesh_scene(folder: Path, filename: str, name: str = "s.toml") -> Path:
    return write(folder / name, CAMERA_TOML + LIGHT_TOML + f'[[shapes]]\nkind = "mesh"\nfilename = "{filename}"\n')


def peak_bytes(fn, *args, **kwargs):
    """(exception raised by fn, peak traced allocation in bytes while it ran)."""
    tracemalloc.start()
    try:
        fn(*args, **kwargs)
    except Exception as e:  # what fn raised is the result
        err = e
    else:
        err = None
    finally:
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
    return err, peak


# ---------------------------------------------------------------------------------------------
# Hostile XML


BILLION_LAUGHS = (
    '<?xml version="1.0"?>\n<!DOCTYPE scene [\n <!ENTITY a "lollollollollol">\n'
    + "".join(f' <!ENTITY {chr(98 + i)} "{("&" + chr(97 + i) + ";") * 10}">\n' for i in range(8))
    + ']>\n<scene version="3.0.0"><string name="x" value="&i;"/></scene>\n'
)


def test_cli_refuses_entity_expansion(tmp_path):
    p = write(tmp_path / "bomb.xml", BILLION_LAUGHS)
    assert_refused(cli("render", p, "--quiet", "-o", tmp_path / "o.exr"), "bomb.xml", "refused", "DTD")
    assert not (tmp_path / "o.exr").exists()


@pytest.mark.parametrize("ref", ["file:///etc/passwd", "http://127.0.0.1:9/secret"])
def test_cli_refuses_external_entities(tmp_path, ref):
    p = write(tmp_path / "ext.xml", f'<?xml version="1.0"?>\n<!DOCTYPE scene [<!ENTITY x SYSTEM "{ref}">]>\n'
                                    '<scene version="3.0.0"><string name="s" value="&x;"/></scene>\n')
    line = assert_refused(cli("render", p, "--quiet"), "ext.xml", "refused")
    assert "root:" not in line  # nothing of the file leaked into the message


def test_cli_refuses_an_external_dtd(tmp_path):
    p = write(tmp_path / "dtd.xml", '<?xml version="1.0"?>\n<!DOCTYPE scene SYSTEM "http://127.0.0.1:9/scene.dtd">\n<scene version="3.0.0"/>\n')
    assert_refused(cli("render", p, "--quiet"), "dtd.xml", "refused")


# ---------------------------------------------------------------------------------------------
# Paths a scene may refer to


def test_relative_paths_resolve_against_the_scene_folder(tmp_path):
    scene = mesh_scene(tmp_path / "scene", "m.obj")
    write(tmp_path / "scene" / "m.obj", TRIANGLE_OBJ)
    write(tmp_path / "elsewhere" / "m.obj", "not a mesh")  # the working folder must not matter
    out = tmp_path / "o.exr"
    proc = cli("render", scene, "--spp", "1", "--quiet", "-o", out, cwd=tmp_path / "elsewhere")
    assert proc.returncode == 0, proc.stderr
    assert out.exists()


@pytest.mark.parametrize("where", ["parent", "absolute"])
def test_paths_leaving_the_scene_folder_need_the_option(tmp_path, where):
    outside = write(tmp_path / "m.obj", TRIANGLE_OBJ)
    scene = mesh_scene(tmp_path / "scene", "../m.obj" if where == "parent" else str(outside))
    with pytest.raises(InputError, match=r"s\.toml: shapes\[0\]\.filename: mesh file '.*m\.obj' lies outside the scene's folder"):
        load_scene(scene)
    assert load_scene(scene, allow_outside_paths=True).shapes[0].faces.shape == (1, 3)
    assert_refused(cli("render", scene, "--quiet", "-o", tmp_path / "o.exr"), "s.toml", "shapes[0].filename", "lies outside", "--allow-outside-paths")
    proc = cli("render", scene, "--allow-outside-paths", "--spp", "1", "--quiet", "-o", tmp_path / "o.exr")
    assert proc.returncode == 0, proc.stderr


def test_sequence_takes_the_option_too(tmp_path):
    write(tmp_path / "m.obj", TRIANGLE_OBJ)
    scene = mesh_scene(tmp_path / "scene", "../m.obj")
    pattern = tmp_path / "f_%02d.exr"
    assert_refused(cli("sequence", scene, "--frames", "1", "--quiet", "-o", pattern), "lies outside")
    proc = cli("sequence", scene, "--frames", "1", "--spp", "1", "--allow-outside-paths", "--quiet", "-o", pattern)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "f_00.exr").exists()


def test_mesh_files_do_not_pull_in_other_files(tmp_path):
    # An OBJ's material library is never opened (trimesh would otherwise read it and the images
    # it names): a library that is a device would never end, one that is a secret would be read.
    write(tmp_path / "m.obj", "mtllib /dev/zero\nusemtl x\n" + TRIANGLE_OBJ)
    scene = mesh_scene(tmp_path, "m.obj")
    code = (
        "import sys\n"
        "opened = []\n"
        "sys.addaudithook(lambda e, a: opened.append(a[0]) if e == 'open' and isinstance(a[0], str) and a[0].startswith('/dev/') else None)\n"
        "from causticl.scene import load_scene\n"
        f"faces = load_scene({str(scene)!r}).shapes[0].faces\n"
        "print(len(faces), opened)\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=CLI_TIMEOUT_S)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == ["1", "[]"]


# ---------------------------------------------------------------------------------------------
# Absurd sizes: refused before anything is allocated, the limit named


def ply_claiming(faces: int) -> bytes:
    return (f"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
            f"element face {faces}\nproperty list uchar int vertex_indices\nend_header\n").encode() + np.zeros(9, "<f4").tobytes()


@pytest.mark.parametrize(
    "text, files, pattern",
    [
        (CAMERA_TOML.replace("width = 8", "width = 1000000").replace("height = 6", "height = 1000000") + LIGHT_TOML, {},
         r"s\.toml: film: film width 1000000 exceeds the limit of 16384 pixels per side"),
        ('[render]\nspp = 1000000000\n' + CAMERA_TOML + LIGHT_TOML, {}, r"s\.toml: render\.spp=1000000000: .*limit of 16777216"),
        (CAMERA_TOML + LIGHT_TOML + '[[shapes]]\nkind = "sphere"\nradius = -1\n', {}, r"s\.toml: shapes\[0\]\.radius: radius -1\.0 must be positive"),
        (None, {"m.ply": ply_claiming(10**9)}, r"s\.toml: shapes\[0\]\.filename: m\.ply: PLY header claims 1000000000 'face' elements, beyond the limit of 16777216"),
        ('[render]\nmax_depth = 10000000000\n' + CAMERA_TOML + LIGHT_TOML, {}, r"render\.max_depth=10000000000: .*limit of 1024"),
        ('[sms]\ntrials = 10000000000\n' + CAMERA_TOML + LIGHT_TOML, {}, r"sms\.trials=10000000000: .*limit of 65536"),
        ('[render]\nseed = 1099511627776\n' + CAMERA_TOML + LIGHT_TOML, {}, r"render\.seed=1099511627776: .*at most 4294967295"),
        (CAMERA_TOML + LIGHT_TOML + '[[shapes]]\nkind = "sphere"\ncenter = [1e20, 0, 0]\n', {}, r"sphere_0 .* (to_world|center) has the value 1e\+20, beyond the limit of 1e\+15"),
        (None, {"m.obj": "v 0 0 0\nv 1e30 0 0\nv 0 1e30 0\nf 1 2 3\n".encode()}, r"vertices has the value 1e\+30, beyond the limit of 1e\+15"),
        (CAMERA_TOML + LIGHT_TOML.replace("intensity = 10", "intensity = 1e30"), {}, r"intensity \[1e\+30, 1e\+30, 1e\+30\] must lie within 0\.\.1e\+20"),
        (CAMERA_TOML + LIGHT_TOML + '[materials.m]\nkind = "diffuse"\nreflectance = 2\n[[shapes]]\nkind = "sphere"\nmaterial = "m"\n', {},
         r"material m reflectance \[2\.0, 2\.0, 2\.0\] must lie within 0\.\.1"),
    ],
    ids=["film", "spp", "radius", "ply-faces", "max-depth", "trials", "seed", "centre", "vertex", "emission", "albedo"],
)
def test_absurd_values_are_refused_before_allocation(tmp_path, text, files, pattern):
    for name, data in files.items():
        write(tmp_path / name, data)
    p = mesh_scene(tmp_path, next(iter(files))) if text is None else write(tmp_path / "s.toml", text)
    err, peak = peak_bytes(load_scene, p)
    assert isinstance(err, InputError), err
    assert "\n" not in str(err)
    assert re.search(pattern, str(err)), str(err)
    assert peak < HOSTILE_PEAK_BYTES, f"loading allocated {peak} bytes before refusing"


def test_absurd_options_through_the_cli(tmp_path):
    p = write(tmp_path / "s.toml", CAMERA_TOML + LIGHT_TOML + '[[shapes]]\nkind = "sphere"\n')
    assert_refused(cli("render", p, "--width", "1000000", "--height", "1000000", "--quiet"), "s.toml", "exceeds the limit of 16384")
    assert_refused(cli("render", p, "--spp", "1000000000", "--quiet"), "--spp", "16777216")
    assert_refused(cli("render", p, "--seed", str(2**40), "--quiet"), "--seed", "4294967295")
    assert_refused(cli("render", p, "--set", "render.max_depth=10000000000", "--quiet"), "render.max_depth", "1024")
    assert_refused(cli("sequence", p, "--frames", "2", "--spp", "1000000000", "--quiet", "-o", tmp_path / "f%d.exr"), "--spp", "16777216")
    assert_refused(cli("sequence", p, "--frames", "2", "--quiet", "-o", tmp_path / "f%s%d.exr"), "not a pattern")


def test_oversized_texture_refused_from_its_header(tmp_path):
    import OpenImageIO as oiio

    wide = 20000  # over the 16384 limit, yet a few kilobytes on disk
    out = oiio.ImageOutput.create(str(tmp_path / "wide.png"))
    assert out.open(str(tmp_path / "wide.png"), oiio.ImageSpec(wide, 1, 3, "uint8"))
    out.write_image(np.zeros((1, wide, 3), np.uint8))
    out.close()
    p = write(tmp_path / "s.toml", CAMERA_TOML + LIGHT_TOML + '[materials.m]\nkind = "diffuse"\n'
              'reflectance = { kind = "bitmap", filename = "wide.png" }\n[[shapes]]\nkind = "rectangle"\nmaterial = "m"\n')
    with pytest.raises(InputError, match=r"texture 'wide\.png': 20000x1 pixels, beyond the limit of 16384 pixels per side"):
        load_scene(p)


def test_bitmap_texture_from_a_file_renders_as_its_linear_value(tmp_path):
    import OpenImageIO as oiio

    code = 140  # an sRGB-encoded 8-bit texel
    srgb = code / 255.0
    linear = ((srgb + 0.055) / 1.055) ** 2.4  # the sRGB transfer function, independent of causticl
    out = oiio.ImageOutput.create(str(tmp_path / "t.png"))
    assert out.open(str(tmp_path / "t.png"), oiio.ImageSpec(4, 4, 3, "uint8"))
    out.write_image(np.full((4, 4, 3), code, np.uint8))
    out.close()
    body = CAMERA_TOML.replace("width = 8", "width = 16").replace("height = 6", "height = 12") + LIGHT_TOML
    shape = '[[shapes]]\nkind = "rectangle"\nmaterial = "m"\ntransform = [{ scale = 3 }, { rotate = [1, 0, 0], angle = -90 }]\n'
    tex = write(tmp_path / "tex.toml", body + '[materials.m]\nkind = "diffuse"\nreflectance = { kind = "bitmap", filename = "t.png" }\n' + shape)
    const = write(tmp_path / "const.toml", body + f'[materials.m]\nkind = "diffuse"\nreflectance = {linear!r}\n' + shape)
    a = causticl.render(load_scene(tex), method="pt", spp=4, seed=1, progress=False)
    b = causticl.render(load_scene(const), method="pt", spp=4, seed=1, progress=False)
    assert b.image.max() > 0
    np.testing.assert_allclose(a.image, b.image, rtol=1e-5, atol=1e-7)


# ---------------------------------------------------------------------------------------------
# The foundation's bad-input list, through the CLI: one line naming file and field, exit 2


BAD_INPUTS = {
    "missing-mesh": (CAMERA_TOML + LIGHT_TOML + '[[shapes]]\nkind = "mesh"\nfilename = "meshes/none.obj"\n', {},
                     ["s.toml", "shapes[0].filename", "meshes/none.obj", "not found"]),
    "malformed-toml": ("[camera\nfov = 3\n", {}, ["s.toml", "TOML syntax error", "line 1"]),
    "nan-vertex": (None, {"m.obj": "v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n"}, ["s.toml", "shapes[0].filename", "m.obj", "vertex 1 is not finite"]),
    "unknown-key": (CAMERA_TOML + LIGHT_TOML + '[[shapes]]\nkind = "sphere"\nradious = 2\n', {}, ["s.toml", "shapes[0].radious", "unknown key"]),
}


@pytest.mark.parametrize("case", sorted(BAD_INPUTS))
def test_bad_input_exit_status_2(tmp_path, case):
    text, files, needles = BAD_INPUTS[case]
    for name, data in files.items():
        write(tmp_path / name, data)
    p = mesh_scene(tmp_path, next(iter(files))) if text is None else write(tmp_path / "s.toml", text)
    assert_refused(cli("render", p, "--quiet", "-o", tmp_path / "o.exr"), *needles)
    assert not (tmp_path / "o.exr").exists()


@pytest.mark.parametrize("lights", ["", LIGHT_TOML.replace("intensity = 10", "intensity = 0"), LIGHT_TOML.replace("intensity = 10", "intensity = 0") * 2])
def test_scene_without_light_power_renders_with_one_warning(tmp_path, lights):
    """No emitter, or emitters of zero power only: the same one-line warning, once, and a black
    image (zero-power lights rendered black without a word)."""
    p = write(tmp_path / "s.toml", CAMERA_TOML + lights + '[[shapes]]\nkind = "sphere"\n')
    proc = cli("render", p, "--quiet", "--spp", "1", "-o", tmp_path / "o.exr")
    assert proc.returncode == 0, proc.stderr
    warnings = [ln for ln in proc.stderr.splitlines() if "causticl: warning:" in ln]
    assert len(warnings) == 1 and "s.toml: the scene has no light" in warnings[0], proc.stderr
    assert np.all(read_image(tmp_path / "o.exr") == 0.0)


def test_malformed_xml_exit_status_2(tmp_path):
    p = write(tmp_path / "a.xml", '<scene version="3.0.0">\n  <shape type="sphere">\n  </shap>\n</scene>\n')
    assert_refused(cli("render", p, "--quiet"), "a.xml:3:", "XML syntax error")
    p = write(tmp_path / "b.xml", '<scene version="3.0.0">\n<shape type="sphere"><float name="radius" value="abc"/></shape>\n</scene>\n')
    assert_refused(cli("render", p, "--quiet"), "b.xml:2", "radius", "not a number")


def test_zero_area_triangles_are_dropped_with_a_counted_warning(tmp_path):
    write(tmp_path / "m.obj", TRIANGLE_OBJ + "v 3 0 -1\nf 1 2 4\nf 2 2 3\n")  # collinear corners, a repeated corner
    out = tmp_path / "o.exr"
    proc = cli("render", mesh_scene(tmp_path, "m.obj"), "--spp", "1", "--quiet", "-o", out)
    assert proc.returncode == 0, proc.stderr
    assert "causticl: warning:" in proc.stderr and "m.obj: dropped 2 zero-area triangles" in proc.stderr
    assert out.exists()


def test_nothing_but_causticl_errors_reach_the_user(tmp_path):
    # A missing scene, an unknown method value and an unknown --set key: usage errors, exit 2.
    assert_refused(cli("render", tmp_path / "none.toml", "--quiet"), "none.toml", "scene file not found")
    p = write(tmp_path / "s.toml", CAMERA_TOML + LIGHT_TOML)
    assert_refused(cli("render", p, "--set", "sms.trails=3", "--quiet"), "unknown parameter 'sms.trails'")
    proc = cli("render", p, "--method", "fast", "--quiet")
    assert proc.returncode == 2 and "invalid choice" in proc.stderr  # argparse's own usage error


# ---------------------------------------------------------------------------------------------
# The device memory plan


def tiny_box(width=16, height=12):
    return load_scene("box", width=width, height=height)


def test_memory_plan_refuses_a_buffer_over_the_max_allocation_before_allocating(monkeypatch):
    import pyopencl as cl

    max_alloc = 1 << 20
    monkeypatch.setattr(scenegpu, "device_memory_limits", lambda device: (1 << 30, max_alloc))
    made = []
    real_buffer = cl.Buffer

    def counting_buffer(*args, **kwargs):
        made.append(args)
        return real_buffer(*args, **kwargs)

    monkeypatch.setattr(cl, "Buffer", counting_buffer)
    scene = tiny_box(512, 512)  # within the loader's limit: 512^2 pixels x 16 bytes = 4 MiB of pass buffer
    with pytest.raises(DeviceError) as err:
        causticl.render(scene, method="pt", spp=1, progress=False)
    msg = str(err.value)
    assert f"buffer 'pass.rgb' needs {16 * 512 * 512} bytes, more than the device's max allocation of {max_alloc} bytes" in msg
    assert err.value.exit_code == 3
    assert made == []  # refused before the first device buffer


def test_memory_plan_refuses_a_total_over_the_global_memory(monkeypatch):
    total_limit = 1 << 20
    monkeypatch.setattr(scenegpu, "device_memory_limits", lambda device: (total_limit, 1 << 30))
    scene = tiny_box(256, 256)
    pass_bytes = (16 + 4) * 256 * 256  # pass.rgb and pass.nonfinite alone exceed the limit
    with pytest.raises(DeviceError, match=rf"the render needs (\d+) bytes of device memory, the device has {total_limit}") as err:
        causticl.render(scene, method="pt", spp=1, progress=False)
    needed = int(re.search(r"needs (\d+) bytes", str(err.value)).group(1))
    assert needed >= pass_bytes


def test_memory_plan_error_through_the_cli_is_exit_3(tmp_path):
    code = ("import sys; import causticl.upload.scenegpu as g; g.device_memory_limits = lambda d: (1 << 40, 1 << 16); "
            "from causticl.commands.cli import main; sys.exit(main(sys.argv[1:]))")
    proc = subprocess.run([sys.executable, "-c", code, "render", "box", "--width", "256", "--height", "256", "--quiet", "-o", str(tmp_path / "o.exr")],
                          capture_output=True, text=True, timeout=CLI_TIMEOUT_S)
    assert_refused(proc, "buffer 'pass.rgb' needs 1048576 bytes", "max allocation of 65536 bytes", code=3)


def test_driver_failure_mid_render_is_exit_3_not_a_traceback(tmp_path):
    code = ("import sys, pyopencl as cl; from causticl.integrators import base\n"
            "def fail(*a, **k): raise cl.MemoryError('clEnqueueNDRangeKernel failed: OUT_OF_RESOURCES')\n"
            "base.PassIntegrator.run_pass = fail\n"
            "from causticl.commands.cli import main; sys.exit(main(sys.argv[1:]))")
    proc = subprocess.run([sys.executable, "-c", code, "render", "box", "--width", "8", "--height", "6", "--quiet", "-o", str(tmp_path / "o.exr")],
                          capture_output=True, text=True, timeout=CLI_TIMEOUT_S)
    assert_refused(proc, "OpenCL: MemoryError", "OUT_OF_RESOURCES", code=3)


# ---------------------------------------------------------------------------------------------
# Checkpoints and resume: the same image, bitwise, as an uninterrupted render

# Small scenes per method; SMS trials lowered so that hundreds of spp take a second or two.
METHOD_SCENES = {
    "pt": ("box", {}),
    "sms": ("gold-ring", {"sms.trials": 2}),
    "reuse": ("gold-ring", {"sms.trials": 2, "reuse.trials": 2}),
}
STAT_KEYS_TIMELESS = ("spp", "seed", "width", "height", "features", "nonfinite_samples", "manifold", "reuse")


def method_scene(method, width=16, height=12):
    name, sets = METHOD_SCENES[method]
    return load_scene(name, width=width, height=height, **sets)


def timeless(stats: dict) -> dict:
    """The stats that must agree between a resumed and an uninterrupted render (not times)."""
    out = {k: stats[k] for k in STAT_KEYS_TIMELESS if k in stats}
    if "reuse" in out:
        out["reuse"] = {k: v for k, v in out["reuse"].items() if "time" not in k}
    return out


@pytest.mark.parametrize("method", sorted(METHOD_SCENES))
def test_resume_gives_the_uninterrupted_image_bitwise(tmp_path, method):
    ck = tmp_path / "r.ckpt.npz"
    first = causticl.render(method_scene(method), method=method, spp=16, seed=7, progress=False, checkpoint=(ck, 0.0))
    assert first.stats["spp"] == 16 and ck.exists()
    resumed = causticl.render(method_scene(method), method=method, spp=64, seed=7, progress=False, resume=ck)
    direct = causticl.render(method_scene(method), method=method, spp=64, seed=7, progress=False)
    assert resumed.image.dtype == direct.image.dtype == np.float32
    assert np.array_equal(resumed.image, direct.image), f"max difference {np.abs(resumed.image - direct.image).max()}"
    assert timeless(resumed.stats) == timeless(direct.stats)
    assert not np.array_equal(first.image, direct.image)  # the resumed render did add samples


def test_resume_refuses_a_checkpoint_of_another_render(tmp_path):
    ck = tmp_path / "r.ckpt.npz"
    causticl.render(tiny_box(), method="pt", spp=2, seed=1, progress=False, checkpoint=(ck, 0.0))
    with pytest.raises(InputError, match=r"--resume: .* was made with seed=1, this render has 2"):
        causticl.render(tiny_box(), method="pt", spp=4, seed=2, progress=False, resume=ck)
    with pytest.raises(InputError, match=r"was made with width=16, this render has 8"):
        causticl.render(tiny_box(8, 6), method="pt", spp=4, seed=1, progress=False, resume=ck)
    whole = ck.read_bytes()
    for damaged in (whole[:100], whole[: len(whole) // 2], b"", b"PK\x03\x04 not a zip"):
        write(ck, damaged)
        with pytest.raises(InputError, match=r"--resume: .* is not a readable causticl checkpoint"):
            causticl.render(tiny_box(), method="pt", spp=4, seed=1, progress=False, resume=ck)
    causticl.render(tiny_box(), method="pt", spp=8, seed=1, progress=False, checkpoint=(ck, 0.0))
    with pytest.raises(InputError, match=r"--resume: .* already holds 8 spp, more than the 4 asked for"):
        causticl.render(tiny_box(), method="pt", spp=4, seed=1, progress=False, resume=ck)
    np.savez(ck, meta=np.frombuffer(b'{"format": "causticl-checkpoint-1"}', np.uint8))  # a description without identity
    with pytest.raises(InputError, match=r"is not a readable causticl checkpoint \(its description is incomplete\)"):
        causticl.render(tiny_box(), method="pt", spp=4, seed=1, progress=False, resume=ck)


def checkpoint_spp(path: Path) -> int | None:
    """The spp a checkpoint file holds, or None while there is none (or it is being replaced)."""
    try:
        with np.load(path) as z:
            return json.loads(bytes(z["meta"]).decode())["spp"]
    except (OSError, ValueError, KeyError):
        return None


def start_render(args, out: Path, min_spp: int, timeout=CLI_TIMEOUT_S) -> subprocess.Popen:
    """Starts `causticl render ... --checkpoint 0` and returns once its checkpoint holds at least
    min_spp samples (the render is then mid-way: its passes double, the last is half the work)."""
    proc = subprocess.Popen([CAUSTICL, "render", *map(str, args), "-o", str(out), "--checkpoint", "0", "--quiet"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    ck = out.with_name(out.name + ".ckpt.npz")
    deadline = time.monotonic() + timeout
    while (checkpoint_spp(ck) or 0) < min_spp:
        if proc.poll() is not None:
            raise AssertionError(f"render ended (exit {proc.returncode}) before its checkpoint reached {min_spp} spp: {proc.stderr.read()}")
        if time.monotonic() > deadline:
            proc.kill()
            raise AssertionError("no checkpoint in time")
        time.sleep(POLL_S)
    return proc


# Enough work that the render is still running, by far, when its checkpoint first holds
# KILL_AT_SPP (its passes double: the first two are a few hundredths of the whole): (width,
# height) per method, path tracing being the fastest.
KILL_TOTAL_SPP = 512
KILL_AT_SPP = 2
KILL_FILM = {"pt": (48, 36), "sms": (16, 12), "reuse": (16, 12)}


@pytest.mark.parametrize("method", sorted(METHOD_SCENES))
def test_killed_render_resumes_to_the_uninterrupted_image(tmp_path, method):
    name, sets = METHOD_SCENES[method]
    width, height = KILL_FILM[method]
    args = [name, "--method", method, "--spp", KILL_TOTAL_SPP, "--seed", 11, "--width", width, "--height", height]
    for k, v in sets.items():
        args += ["--set", f"{k}={v}"]
    out = tmp_path / "o.exr"
    proc = start_render(args, out, KILL_AT_SPP)
    proc.kill()  # SIGKILL: no handler runs, only the last checkpoint survives
    proc.communicate(timeout=CLI_TIMEOUT_S)
    ck = out.with_name(out.name + ".ckpt.npz")
    done = checkpoint_spp(ck)
    assert done is not None and KILL_AT_SPP <= done < KILL_TOTAL_SPP
    assert not out.exists()
    stats = tmp_path / "s.json"
    resumed = cli("render", *args, "-o", out, "--resume", "--stats", stats, "--quiet")
    assert resumed.returncode == 0, resumed.stderr
    assert not ck.exists()  # the finished image supersedes it
    direct = causticl.render(method_scene(method, width, height), method=method, spp=KILL_TOTAL_SPP, seed=11, progress=False)
    assert np.array_equal(read_image(out), direct.image)
    assert timeless(json.loads(stats.read_text())) == json.loads(json.dumps(timeless(direct.stats), default=lambda o: o.item()))


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_interrupt_writes_the_partial_image_and_stats_and_exits_130(tmp_path, sig):
    out, stats = tmp_path / "o.exr", tmp_path / "s.json"
    args = ["box", "--method", "pt", "--spp", 4096, "--seed", 3, "--width", 32, "--height", 24, "--stats", stats]
    proc = start_render(args, out, 2)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=CLI_TIMEOUT_S)
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    s = json.loads(stats.read_text())
    assert s["interrupted"] is True and 2 <= s["spp"] < 4096
    # Whole passes only (passes are 1, 1, 2, 4 ... spp): the partial image is a complete render
    # of that many samples, and the checkpoint holds the same.
    assert s["spp"] & (s["spp"] - 1) == 0
    assert checkpoint_spp(out.with_name(out.name + ".ckpt.npz")) == s["spp"]
    partial = causticl.render(load_scene("box", width=32, height=24), method="pt", spp=s["spp"], seed=3, progress=False)
    assert np.array_equal(read_image(out), partial.image)


def test_stop_request_defers_the_first_signal_and_not_the_second():
    from causticl.rendering.engine import StopRequest

    def wait_for(flag):
        # The main thread runs the handler at its next check, which a loop of calls reaches and a
        # single sleep may not.
        deadline = time.monotonic() + SIGNAL_WAIT_S
        while not flag() and time.monotonic() < deadline:
            time.sleep(POLL_S)

    # raise_signal delivers to this thread. os.kill(getpid()) lets the kernel pick any thread,
    # and late in a full run (the OpenCL drivers' threads alive) the first signal was, twice, never
    # seen within SIGNAL_WAIT_S, though the test passes alone and after every folder by itself.
    with StopRequest() as stop:
        signal.raise_signal(signal.SIGINT)
        wait_for(lambda: stop.requested)
        assert stop.requested
        with pytest.raises(KeyboardInterrupt):
            signal.raise_signal(signal.SIGINT)
            wait_for(lambda: False)
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


# ---------------------------------------------------------------------------------------------
# The build cache: concurrent first runs, corrupt entries


def test_two_renders_at_once_share_a_fresh_cache(tmp_path):
    # Our program cache is fresh; PoCL's own kernel cache (its business) stays the suite's.
    env = {**os.environ, cache.CACHE_ENV: str(tmp_path / "cache")}
    procs = [subprocess.Popen([CAUSTICL, "render", "box", "--spp", "2", "--width", "8", "--height", "6", "--quiet",
                               "-o", str(tmp_path / f"o{i}.exr"), "--stats", str(tmp_path / f"s{i}.json")],
                              env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for i in range(2)]
    for p in procs:
        _, err = p.communicate(timeout=CLI_TIMEOUT_S)
        assert p.returncode == 0, err
    assert np.array_equal(read_image(tmp_path / "o0.exr"), read_image(tmp_path / "o1.exr"))
    files = [p for p in (tmp_path / "cache" / "programs").rglob("*") if p.is_file()]
    assert files and all(p.suffix == ".bin" for p in files), files  # no temp file left behind
    assert all(cache.load_binary(p.stem) is not None for p in files)  # every entry whole (checksum)
    third = cli("render", "box", "--spp", "2", "--width", "8", "--height", "6", "--quiet", "-o", tmp_path / "o2.exr",
                "--stats", tmp_path / "s2.json", env=env)
    assert third.returncode == 0, third.stderr
    assert json.loads((tmp_path / "s2.json").read_text())["cache_hit"] is True
    assert np.array_equal(read_image(tmp_path / "o2.exr"), read_image(tmp_path / "o0.exr"))


def test_corrupt_cache_entries_are_detected_and_rebuilt(tmp_path, monkeypatch):
    monkeypatch.setenv(cache.CACHE_ENV, str(tmp_path))
    first = causticl.render(tiny_box(8, 6), method="pt", spp=1, seed=0, progress=False)
    assert first.stats["cache_hit"] is False
    (entry,) = list((tmp_path / "programs").rglob("*.bin"))
    whole = entry.read_bytes()
    for damaged in (whole[: len(whole) // 2], whole[:-1] + bytes([whole[-1] ^ 0xFF]), b""):  # truncated, one bit off, empty
        entry.write_bytes(damaged)
        again = causticl.render(tiny_box(8, 6), method="pt", spp=1, seed=0, progress=False)
        assert again.stats["cache_hit"] is False  # detected: built from source, not loaded
        assert cache.load_binary(entry.stem) is not None  # and stored again whole
        assert np.array_equal(again.image, first.image)
    assert causticl.render(tiny_box(8, 6), method="pt", spp=1, seed=0, progress=False).stats["cache_hit"] is True


def test_far_light_mis_weights_stay_finite(tmp_path):
    """A light 3.5e6 away: its sampling density squared overflows float32, which the power
    heuristic must never form (kernels/lights.h mis_power)."""
    from fuzz_scenes import TINY_TOML

    from causticl.rendering.engine import render
    from causticl.scene import load_scene

    text = TINY_TOML.replace("{ translate = [0, 3, 0] }", "{ translate = [3.5e6, 3, 0] }")
    path = tmp_path / "far.toml"
    path.write_text(text)
    r = render(load_scene(path), method="pt", spp=16, progress=False)
    assert r.stats["nonfinite_samples"] == 0
