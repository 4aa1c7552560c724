"""Hostile-input fuzzing shared by tests/test_fuzz.py (a few examples, CI) and bench/fuzz.py (many).

Scenes are mutated from the built-in and test scenes in scenes/ (values first: numbers to
extremes, NaN, infinities, other types; then structure: keys and elements removed, duplicated,
added), meshes are generated (degenerate, NaN, huge, empty, bad indices) and written as OBJ or
PLY. Every case must either render a tiny image at 1 spp with finite pixels and no non-finite
samples, or be refused with an InputError whose message is one line; anything else (another
exception, a crash, a hang past the time bound) fails.

Mutations change numbers far more often than kinds: each distinct feature set is a kernel build
(1-5 s), so the feature sets stay the few of the base scenes and their subsets.
"""

from __future__ import annotations

import contextlib
import copy
import faulthandler
import json
import math
import signal
import struct
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import tomllib
from hypothesis import strategies as st

REPO = Path(__file__).resolve().parents[2]
SCENES = REPO / "scenes"

# Tiny renders: enough pixels for every code path, cheap at 1 spp.
FUZZ_WIDTH, FUZZ_HEIGHT = 8, 6
# One case (load + build on a cache miss + render) stays well under this; past it is a hang.
# The in-process alarm turns a Python-level hang into a test failure; the faulthandler watchdog
# (a little later) also ends one blocked inside a driver call, dumping every thread's stack.
CASE_TIMEOUT_S = 60
WATCHDOG_EXTRA_S = 30

# Base scenes without files of their own (a mutated copy is written to a temporary folder) and
# the method each is rendered with; the SMS bases only get number mutations so that their
# feature set (the chain length) stays put.
TOML_BASES = {"ring": "pt", "plane": "pt", "sphere": "pt"}
XML_BASES = {"box": "pt", "rough-plane": "pt", "glass-sphere": "sms", "gold-ring": "sms"}
# A small TOML scene of the test kind: a diffuse sphere on a floor under a rectangle light.
TINY_TOML = """
version = 1
name = "tiny"
[camera]
origin = [0, 2, 6]
target = [0, 0.5, 0]
fov = 40
[film]
width = 32
height = 24
[materials.floor]
kind = "diffuse"
reflectance = [0.5, 0.4, 0.3]
[materials.ball]
kind = "roughconductor"
material = "Cu"
alpha = 0.2
[[shapes]]
kind = "rectangle"
material = "floor"
transform = [{ scale = 5 }, { rotate = [1, 0, 0], angle = -90 }]
[[shapes]]
kind = "sphere"
material = "ball"
center = [0, 0.5, 0]
radius = 0.5
[[shapes]]
kind = "rectangle"
transform = [{ scale = 0.5 }, { rotate = [1, 0, 0], angle = 90 }, { translate = [0, 3, 0] }]
emitter = { radiance = 20 }
"""

SPECIAL_NUMBERS = [0, -1, 1, 2, 1e-300, 1e-38, 1e-7, 0.5, 1e7, 1e19, 1e38, 1e300, -1e300, 2**31 - 1, 2**31, 2**32, 2**63 - 1,
                   10**9, -(10**9), math.nan, math.inf, -math.inf, 180, 360, -90]
HOSTILE_STRINGS = ["", " ", "nan", "inf", "-1", "1e400", "abc", "1, 2", "0 0 0 0", "$nope", "../../etc/passwd",
                   "/etc/passwd", "/dev/zero", "~/x.obj", "file:///etc/passwd", "x" * 300, "\u00e9\u4e2d", "\\", "%s%n"]


# ---------------------------------------------------------------------------------------------
# TOML writing (tomllib reads only): every table inline, which TOML reads as the same data


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        # Non-ASCII stays literal: json's surrogate-pair escapes are not valid TOML.
        return json.dumps(v, ensure_ascii=False).replace("\x7f", "\\u007f")
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{_toml_value(str(k))} = {_toml_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(type(v).__name__)


def toml_dumps(data: dict) -> str:
    return "\n".join(f"{_toml_value(str(k))} = {_toml_value(v)}" for k, v in data.items()) + "\n"


# ---------------------------------------------------------------------------------------------
# Mutations of a parsed TOML document


def _walk(node, path=()):
    """(path, value) of every node below the document (containers and leaves)."""
    items = node.items() if isinstance(node, dict) else enumerate(node) if isinstance(node, list) else ()
    for k, v in items:
        yield path + (k,), v
        yield from _walk(v, path + (k,))


def _parent(doc, path):
    node = doc
    for k in path[:-1]:
        node = node[k]
    return node


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


numbers = st.one_of(st.sampled_from(SPECIAL_NUMBERS), st.floats(allow_nan=True, allow_infinity=True),
                    st.integers(min_value=-(2**70), max_value=2**70))
texts = st.one_of(st.sampled_from(HOSTILE_STRINGS), st.text(max_size=12))
scalars = st.one_of(numbers, texts, st.booleans())
values = st.recursive(scalars, lambda inner: st.one_of(st.lists(inner, max_size=4), st.dictionaries(st.text(max_size=6), inner, max_size=3)),
                      max_leaves=6)


@st.composite
def toml_mutation(draw, doc: dict, numbers_only: bool = False):
    """One in-place change of `doc`; returns a short description for the failure report."""
    nodes = list(_walk(doc))
    num_paths = [p for p, v in nodes if _is_number(v) and p != ("version",)]  # a wrong version stops at once
    op = "number" if numbers_only else draw(st.sampled_from(["number"] * 6 + ["type", "delete", "add", "duplicate", "string"]))
    if op == "number" and num_paths:
        path = draw(st.sampled_from(num_paths))
        old = _parent(doc, path)[path[-1]]
        new = draw(st.one_of(numbers, st.sampled_from([-old, old * 1e30, old * 1e-30, old + 1, old * 0.0])))
        _parent(doc, path)[path[-1]] = new
        return f"{'.'.join(map(str, path))}: {old!r} -> {new!r}"
    if not nodes:
        return "nothing to mutate"
    path, old = draw(st.sampled_from(nodes))
    parent = _parent(doc, path)
    if op == "type":
        parent[path[-1]] = new = draw(values)
        return f"{'.'.join(map(str, path))}: {type(old).__name__} -> {new!r}"
    if op == "delete":
        del parent[path[-1]]
        return f"delete {'.'.join(map(str, path))}"
    if op == "add":
        target = old if isinstance(old, dict) else parent if isinstance(parent, dict) else doc
        key = draw(st.text(min_size=1, max_size=8))
        target[key] = draw(values)
        return f"add {key!r} near {'.'.join(map(str, path))}"
    if op == "duplicate" and isinstance(parent, list):
        parent.append(copy.deepcopy(old))
        return f"duplicate {'.'.join(map(str, path))}"
    strings = [p for p, v in nodes if isinstance(v, str)]
    if strings:
        path = draw(st.sampled_from(strings))
        _parent(doc, path)[path[-1]] = new = draw(texts)
        return f"{'.'.join(map(str, path))}: string -> {new!r}"
    return "no string to mutate"


@st.composite
def toml_scene(draw, numbers_only: bool = False):
    """(text, base name, method, description) of a mutated TOML scene."""
    name = draw(st.sampled_from(["tiny", *TOML_BASES]))
    text = TINY_TOML if name == "tiny" else (SCENES / f"{name}.toml").read_text()
    method = "pt" if name == "tiny" else TOML_BASES[name]
    doc = tomllib.loads(text)
    done = [draw(toml_mutation(doc, numbers_only)) for _ in range(draw(st.integers(1, 3)))]
    return toml_dumps(doc), name, method, "; ".join(done)


# ---------------------------------------------------------------------------------------------
# Mutations of a Mitsuba XML scene

# Attributes that hold numbers or vectors in Mitsuba XML.
_NUMERIC_ATTRS = ("value", "x", "y", "z", "angle", "origin", "target", "up")


@st.composite
def xml_mutation(draw, root: ET.Element, numbers_only: bool = False):
    elements = [e for e in root.iter() if e is not root]
    numeric = [(e, a) for e in elements for a in _NUMERIC_ATTRS if a in e.attrib and e.tag not in ("string", "boolean")]
    op = "number" if numbers_only else draw(st.sampled_from(["number"] * 6 + ["attr", "delete", "duplicate", "tag", "add"]))
    if op == "number" and numeric:
        e, a = draw(st.sampled_from(numeric))
        parts = e.attrib[a].replace(",", " ").split()
        i = draw(st.integers(0, max(0, len(parts) - 1)))
        new = draw(st.one_of(numbers.map(repr), st.sampled_from(["1e400", "-0", "0x10", "1_000", "+inf", "nan"])))
        if parts:
            parts[i] = new
        e.attrib[a] = ", ".join(parts) if parts else new
        return f"<{e.tag} {a}>: -> {e.attrib[a]!r}"
    if not elements:
        return "nothing to mutate"
    e = draw(st.sampled_from(elements))
    parent = next(p for p in root.iter() if e in list(p))
    if op == "attr" and e.attrib:
        a = draw(st.sampled_from(sorted(e.attrib)))
        e.attrib[a] = new = draw(texts)
        return f"<{e.tag} {a}> -> {new!r}"
    if op == "delete":
        parent.remove(e)
        return f"delete <{e.tag} {e.attrib}>"
    if op == "duplicate":
        parent.insert(list(parent).index(e), copy.deepcopy(e))
        return f"duplicate <{e.tag}>"
    if op == "tag":
        old, e.tag = e.tag, draw(st.sampled_from(["float", "integer", "rgb", "point", "vector", "shape", "bsdf", "ref", "include", "medium", "x"]))
        return f"<{old}> -> <{e.tag}>"
    key = draw(st.sampled_from(["name", "type", "id", "value", "bogus"]))
    e.attrib[key] = draw(texts)
    return f"<{e.tag}> gets {key}={e.attrib[key]!r}"


@st.composite
def xml_scene(draw, numbers_only: bool = False):
    """(bytes, base name, method, description) of a mutated Mitsuba XML scene."""
    name = draw(st.sampled_from(sorted(XML_BASES)))
    method = XML_BASES[name]
    sms = method != "pt"
    root = ET.fromstring((SCENES / f"{name}.xml").read_bytes())
    done = [draw(xml_mutation(root, numbers_only or sms)) for _ in range(draw(st.integers(1, 3)))]
    data = ET.tostring(root)
    if not (numbers_only or sms):
        byte_op = draw(st.sampled_from(["none"] * 6 + ["truncate", "insert", "doctype"]))
        if byte_op == "truncate":
            cut = draw(st.integers(0, len(data)))
            data, done = data[:cut], done + [f"truncate at {cut}"]
        elif byte_op == "insert":
            at = draw(st.integers(0, len(data)))
            junk = draw(st.binary(min_size=1, max_size=8))
            data, done = data[:at] + junk + data[at:], done + [f"insert {junk!r} at {at}"]
        elif byte_op == "doctype":
            dtd = draw(st.sampled_from([
                b'<!DOCTYPE scene [<!ENTITY a "aaaaaaaaaa"><!ENTITY b "&a;&a;&a;&a;&a;&a;&a;&a;&a;&a;">]>',
                b'<!DOCTYPE scene [<!ENTITY x SYSTEM "file:///etc/passwd">]>',
                b'<!DOCTYPE scene [<!ENTITY x SYSTEM "http://127.0.0.1:9/x">]>',
                b'<!DOCTYPE scene SYSTEM "http://127.0.0.1:9/scene.dtd">',
            ]))
            data, done = dtd + data, done + [f"prepend {dtd[:40]!r}"]
    return data, name, method, "; ".join(done)


# ---------------------------------------------------------------------------------------------
# Random meshes in a fixed scene

MESH_SCENE = """
version = 1
name = "mesh"
[camera]
origin = [0, 1, 5]
target = [0, 0, 0]
fov = 45
[film]
width = 16
height = 12
[materials.m]
kind = "{material}"
[[shapes]]
kind = "mesh"
filename = "{filename}"
material = "m"
[[shapes]]
kind = "rectangle"
transform = [{{ scale = 0.5 }}, {{ rotate = [1, 0, 0], angle = 90 }}, {{ translate = [0, 3, 0] }}]
emitter = {{ radiance = 10 }}
"""

HOSTILE_COORDS = [0.0, 1e-30, -1e-30, 1e16, -1e16, 1e38, 3.5e38, 1e300, math.nan, math.inf, -math.inf]


@st.composite
def mesh_case(draw):
    """(files {name: bytes}, scene text, description) for a generated mesh."""
    n = draw(st.integers(0, 8))
    verts = np.array(draw(st.lists(st.tuples(*[st.floats(-2, 2)] * 3), min_size=n, max_size=n)), dtype=np.float64).reshape(-1, 3)
    # A few hostile coordinates at most, so that most meshes get as far as the renderer.
    for _ in range(draw(st.integers(0, 2)) if n else 0):
        verts[draw(st.integers(0, n - 1)), draw(st.integers(0, 2))] = draw(st.sampled_from(HOSTILE_COORDS))
    if n and draw(st.booleans()):
        verts = np.vstack([verts, verts[:1]])  # a coincident vertex: zero-area triangles
    nv = len(verts)
    index = st.integers(0, nv - 1) if nv else st.integers(-1, 1)
    if draw(st.integers(0, 4)) == 0:
        index = st.integers(-2, nv + 1)  # some out of range
    faces = draw(st.lists(st.tuples(index, index, index), max_size=10))
    fmt = draw(st.sampled_from(["obj", "ply-ascii", "ply-binary"]))
    if fmt == "obj":
        lines = [f"v {x!r} {y!r} {z!r}" for x, y, z in verts.tolist()]
        # OBJ indices are 1-based; 0 and negatives (relative indices) stay as drawn.
        lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
        data, fname = ("\n".join(lines) + "\n").encode(), "m.obj"
    else:
        ascii_ = fmt == "ply-ascii"
        head = (f"ply\nformat {'ascii' if ascii_ else 'binary_little_endian'} 1.0\nelement vertex {nv}\n"
                "property float x\nproperty float y\nproperty float z\n"
                f"element face {len(faces)}\nproperty list uchar int vertex_indices\nend_header\n").encode()
        if ascii_:
            body = "".join(f"{x!r} {y!r} {z!r}\n" for x, y, z in verts.tolist()) + "".join(f"3 {a} {b} {c}\n" for a, b, c in faces)
            data = head + body.encode()
        else:
            with np.errstate(over="ignore"):
                v32 = verts.astype("<f4")
            data = head + v32.tobytes() + b"".join(struct.pack("<Biii", 3, a, b, c) for a, b, c in faces)
        fname = "m.ply"
    material = draw(st.sampled_from(["diffuse", "conductor", "dielectric"]))
    return {fname: data}, MESH_SCENE.format(filename=fname, material=material), f"{fmt}, {nv} vertices, faces {faces}, {material}"


# ---------------------------------------------------------------------------------------------
# Running a case


class CaseTimeout(AssertionError):
    pass


@contextlib.contextmanager
def time_limit(seconds: float):
    def on_alarm(signum, frame):
        raise CaseTimeout(f"case ran past {seconds} s")

    old = signal.signal(signal.SIGALRM, on_alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    faulthandler.dump_traceback_later(seconds + WATCHDOG_EXTRA_S, exit=True)
    try:
        yield
    finally:
        faulthandler.cancel_dump_traceback_later()
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def render_or_refuse(path: Path, method: str, timeout_s: float = CASE_TIMEOUT_S) -> str:
    """'rendered' or 'refused'; raises AssertionError for anything else."""
    from causticl import render
    from causticl.errors import InputError
    from causticl.scene import load_scene

    with time_limit(timeout_s):
        try:
            scene = load_scene(path, width=FUZZ_WIDTH, height=FUZZ_HEIGHT)
            result = render(scene, method=method, spp=1, seed=0, progress=False)
        except InputError as e:
            msg = str(e)
            assert msg and "\n" not in msg, f"refusal message is not one line: {msg!r}"
            return "refused"
    assert result.image.shape == (FUZZ_HEIGHT, FUZZ_WIDTH, 3)
    assert np.isfinite(result.image).all(), "non-finite pixels"
    assert result.stats["nonfinite_samples"] == 0, f"{result.stats['nonfinite_samples']} non-finite samples"
    return "rendered"


def write_case(folder: Path, name: str, data: bytes | str, extra: dict | None = None) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    for fname, content in (extra or {}).items():
        (folder / fname).write_bytes(content)
    p = folder / name
    p.write_bytes(data.encode() if isinstance(data, str) else data)
    return p


def case_file(folder: Path, case: tuple) -> tuple[Path, str, str]:
    """Writes a generated case to `folder`: a mutated scene (data, name, method, what), XML as
    bytes and TOML as text, or a mesh case (files, text, what) rendered with pt.
    -> (scene path, method, what was done to it)."""
    if len(case) == 3:
        files, text, what = case
        return write_case(folder, "s.toml", text, files), "pt", what
    data, name, method, what = case
    suffix = "xml" if isinstance(data, bytes) else "toml"
    return write_case(folder, f"{name}.{suffix}", data), method, what


CAUSTICL = str(Path(sys.executable).with_name("causticl"))


def cli_render_or_refuse(path: Path, method: str, folder: Path, what: str = "") -> str:
    """render_or_refuse through the causticl CLI, in a process of its own: 'rendered' (exit 0, the
    image written) or 'refused' (exit 2, one error line); raises AssertionError otherwise."""
    out = folder / "o.exr"
    proc = subprocess.run(
        [CAUSTICL, "render", str(path), "--method", method, "--spp", "1", "--width", str(FUZZ_WIDTH), "--height", str(FUZZ_HEIGHT),
         "--quiet", "-o", str(out)],
        capture_output=True, text=True, timeout=CASE_TIMEOUT_S,
    )
    assert "Traceback" not in proc.stderr, (what, proc.stderr)
    if proc.returncode == 0:
        assert out.exists()
        return "rendered"
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert proc.returncode == 2 and len(lines) == 1 and lines[0].startswith("causticl: error: "), (what, proc.returncode, proc.stderr)
    return "refused"
