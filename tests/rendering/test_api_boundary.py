"""The Python API validates the scene it is handed: a scene built or
mutated in Python gets the same one-line InputError a file would, never a crash, another
exception type, or an image with discarded (non-finite) samples.

Renders run in a worker subprocess (tests/support/scene_worker.py): a segfault there fails the
case that caused it, and pytest lives on.
"""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import causticl
from causticl.errors import InputError

import scene_worker

REPO = Path(__file__).resolve().parents[2]
# The property test's base scenes: every analytic shape kind, a mesh, conductors, a dielectric,
# a tiled texture and a normal map among them.
BASE_SCENES = ("ring", "sphere", "slab")
NAN, INF = float("nan"), float("inf")


class Worker:
    def __init__(self):
        self.proc = None

    def start(self):
        env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO / "hostpy"), str(REPO / "tests" / "support")])}
        self.proc = subprocess.Popen(
            [sys.executable, str(REPO / "tests" / "support" / "scene_worker.py")],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, env=env,
        )

    def ask(self, name, method, edits):
        if self.proc is None or self.proc.poll() is not None:
            self.start()
        try:
            scene_worker.write_msg(self.proc.stdin, (name, method, edits))
            reply = scene_worker.read_msg(self.proc.stdout)
        except (BrokenPipeError, EOFError):
            reply = None
        if reply is None:
            rc = self.proc.wait()
            self.proc = None
            return ("crash", rc)
        return reply

    def close(self):
        if self.proc is not None and self.proc.poll() is None:
            self.proc.stdin.close()
            self.proc.wait(timeout=30)


@pytest.fixture(scope="module")
def worker():
    w = Worker()
    yield w
    w.close()


def assert_refused_or_clean(reply, case):
    assert reply[0] in ("ok", "InputError"), f"{case}: {reply}"
    if reply[0] == "ok":
        assert reply[1] == 0 and reply[2], f"{case}: rendered with {reply[1]} non-finite samples (image finite: {reply[2]})"
    else:
        assert "\n" not in reply[1], f"{case}: the message is not one line: {reply[1]!r}"


# ---------------------------------------------------------------------------------------------
# the cases of the issue, each refused with a one-line InputError

ISSUE_CASES = {
    "nan-fov": ("ring", "pt", [(("camera", "fov"), NAN)], "camera.fov"),
    "inf-fov": ("ring", "pt", [(("camera", "fov"), INF)], "camera fov"),
    "negative-fov": ("ring", "pt", [(("camera", "fov"), -30.0)], "camera fov"),
    "nan-to-world": ("ring", "pt", [(("camera", "to_world"), np.full((4, 4), NAN))], "camera to_world"),
    "nan-radius-reuse": ("ring", "reuse", [(("shapes", 1, "radius"), NAN)], "radius"),
    "negative-width": ("ring", "pt", [(("camera", "width"), -8)], "film width"),
    "zero-width": ("ring", "pt", [(("camera", "width"), 0)], "film width"),
    "fractional-width": ("ring", "pt", [(("camera", "width"), 8.5)], "camera.width"),
    "string-width": ("ring", "pt", [(("camera", "width"), "8")], "camera.width"),
    "no-materials": ("ring", "pt", [(("materials",), [])], "which does not exist (the scene has 0 materials)"),
    "material-index": ("ring", "pt", [(("shapes", 0, "material"), 7)], "material 7, which does not exist"),
    "string-scene": ("ring", "pt", [((), "ring")], "expected a causticl Scene"),
    "none-scene": ("ring", "pt", [((), None)], "expected a causticl Scene"),
    "negative-radiance": ("ring", "pt", [(("emitters", 0, "radiance"), np.array([-1.0, 1.0, 1.0]))], "radiance"),
    "nan-radiance": ("ring", "pt", [(("emitters", 0, "radiance"), np.array([NAN, 1.0, 1.0]))], "radiance"),
    "zero-trials": ("ring", "sms", [(("sms", "trials"), 0)], "sms.trials"),
    "negative-trials": ("ring", "sms", [(("sms", "trials"), -5)], "sms.trials"),
    "huge-depth": ("ring", "pt", [(("render", "max_depth"), 10**6)], "render.max_depth"),
    "negative-depth": ("ring", "pt", [(("render", "max_depth"), -1)], "render.max_depth"),
    "crop-beyond-film": ("ring", "pt", [(("camera", "crop_size"), (16, 12))], "does not fit"),
    "emitter-shape": ("ring", "pt", [(("emitters", 0, "shape"), 9)], "area light attached to shape 9"),
    "unknown-method": ("ring", "bogus", [], "method 'bogus'"),
}


@pytest.mark.parametrize("case", sorted(ISSUE_CASES))
def test_hostile_scene_fields_are_refused_with_one_line(worker, case):
    name, method, edits, needle = ISSUE_CASES[case]
    reply = worker.ask(name, method, edits)
    assert reply[0] == "InputError", f"{case}: {reply}"
    assert needle in reply[1] and "\n" not in reply[1], reply[1]


def test_fractional_spp_says_it_is_not_an_integer():
    scene = causticl.load_scene("ring", width=8, height=6)
    with pytest.raises(InputError, match=r"--spp: 2\.5 is not an integer"):
        causticl.render(scene, method="pt", spp=2.5, progress=False)


# ---------------------------------------------------------------------------------------------
# the property: every field, hostile values


def field_paths(scene) -> list[tuple]:
    """Every field of the scene model, as worker paths, and the lists and items themselves."""
    paths: list[tuple] = [(), ("shapes",), ("materials",), ("emitters",)]

    def walk(obj, prefix):
        for f in dataclasses.fields(obj):
            paths.append((*prefix, f.name))
            v = getattr(obj, f.name)
            if dataclasses.is_dataclass(v):
                walk(v, (*prefix, f.name))

    for section in ("camera", "render", "sms", "reuse"):
        walk(getattr(scene, section), (section,))
    for attr in ("shapes", "materials", "emitters"):
        for i, item in enumerate(getattr(scene, attr)):
            paths.append((attr, i))
            walk(item, (attr, i))
    return [p for p in paths if p[-1:] not in (("name",), ("source",), ("warnings",), ("path",), ("flag_sources",), ("procedural",))]


PATHS = {name: field_paths(causticl.load_scene(name, width=8, height=6)) for name in BASE_SCENES}

HOSTILE = st.sampled_from(
    [NAN, INF, -INF, -1, 0, -5, 0.0, -1.0, 2.5, 1e300, -1e300, 1e-300, 2**40, -(2**40), 3, 7, 1e6, "abc", "", None, True, [],
     np.full(3, NAN), np.full(3, INF), np.zeros(3), -np.ones(3), np.full(3, 1e30), np.zeros((4, 4)), np.full((4, 4), NAN),
     np.eye(4) * 1e20, (1, 2), (-1, 0), (64, 64)]
)


@st.composite
def mutations(draw):
    name = draw(st.sampled_from(BASE_SCENES))
    method = draw(st.sampled_from(("pt", "pt", "sms")))
    edits = [(draw(st.sampled_from(PATHS[name])), draw(HOSTILE)) for _ in range(draw(st.integers(1, 2)))]
    return name, method, edits


@settings(max_examples=40, deadline=None, suppress_health_check=list(HealthCheck), derandomize=True)
@given(case=mutations())
def test_hostile_mutations_render_cleanly_or_are_refused(worker, case):
    assert_refused_or_clean(worker.ask(*case), case)


@pytest.mark.slow
@settings(max_examples=600, deadline=None, suppress_health_check=list(HealthCheck))
@given(case=mutations())
def test_hostile_mutations_many(worker, case):
    assert_refused_or_clean(worker.ask(*case), case)


def test_valid_scene_still_renders(worker):
    reply = worker.ask("ring", "pt", [(("camera", "fov"), 30.0)])
    assert reply[0] == "ok" and reply[1] == 0 and reply[2], reply
