"""Property-based fuzzing of scene files and meshes (tests/fuzz_scenes.py): every mutated TOML or
Mitsuba XML scene and every generated mesh either renders (8x6, 1 spp) with finite pixels and no
non-finite samples, or is refused with a one-line InputError (exit status 2 through the CLI);
never another exception, a crash or a hang.

A bounded, derandomized run for CI (the same examples every time, so that a failure here is a
regression, not luck); bench/fuzz.py runs the same strategies with many random examples.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from hypothesis import HealthCheck, event, given, note, settings
from hypothesis import strategies as st

from fuzz_scenes import (
    CASE_TIMEOUT_S,
    FUZZ_HEIGHT,
    FUZZ_WIDTH,
    mesh_case,
    render_or_refuse,
    toml_scene,
    write_case,
    xml_scene,
)

CAUSTICL = str(Path(sys.executable).with_name("causticl"))


def ci(examples: int):
    return settings(
        max_examples=examples,
        deadline=None,  # a case's first render includes a kernel build
        derandomize=True,
        database=None,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.filter_too_much],
    )


@ci(30)
@given(case=toml_scene())
def test_mutated_toml_scenes_render_or_are_refused(tmp_path_factory, case):
    text, name, method, what = case
    path = write_case(tmp_path_factory.mktemp("toml"), f"{name}.toml", text)
    note(what)
    event(render_or_refuse(path, method))


@ci(30)
@given(case=xml_scene())
def test_mutated_xml_scenes_render_or_are_refused(tmp_path_factory, case):
    data, name, method, what = case
    path = write_case(tmp_path_factory.mktemp("xml"), f"{name}.xml", data)
    note(what)
    event(render_or_refuse(path, method))


@ci(25)
@given(case=mesh_case())
def test_generated_meshes_render_or_are_refused(tmp_path_factory, case):
    files, text, what = case
    path = write_case(tmp_path_factory.mktemp("mesh"), "s.toml", text, files)
    note(what)
    event(render_or_refuse(path, "pt"))


@ci(4)
@given(case=st.one_of(toml_scene(), xml_scene()))
def test_mutated_scenes_through_the_cli_exit_0_or_2(tmp_path_factory, case):
    data, name, method, what = case
    folder = tmp_path_factory.mktemp("cli")
    suffix = "xml" if isinstance(data, bytes) else "toml"
    path = write_case(folder, f"{name}.{suffix}", data)
    note(what)
    proc = subprocess.run(
        [CAUSTICL, "render", str(path), "--method", method, "--spp", "1", "--width", str(FUZZ_WIDTH), "--height", str(FUZZ_HEIGHT),
         "--quiet", "-o", str(folder / "o.exr")],
        capture_output=True, text=True, timeout=CASE_TIMEOUT_S,
    )
    assert "Traceback" not in proc.stderr, (what, proc.stderr)
    if proc.returncode == 0:
        assert (folder / "o.exr").exists()
    else:
        lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
        assert proc.returncode == 2 and len(lines) == 1 and lines[0].startswith("causticl: error: "), (what, proc.returncode, proc.stderr)
