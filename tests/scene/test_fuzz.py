"""Property-based fuzzing of scene files and meshes (tests/fuzz_scenes.py): every mutated TOML or
Mitsuba XML scene and every generated mesh either renders (8x6, 1 spp) with finite pixels and no
non-finite samples, or is refused with a one-line InputError (exit status 2 through the CLI);
never another exception, a crash or a hang.

A bounded, derandomized run for CI (the same examples every time, so that a failure here is a
regression, not luck); bench/fuzz.py runs the same strategies with many random examples.
"""

from __future__ import annotations

from fuzz_scenes import case_file, cli_render_or_refuse, mesh_case, render_or_refuse, toml_scene, xml_scene
from hypothesis import HealthCheck, event, given, note, settings
from hypothesis import strategies as st


def ci(examples: int):
    return settings(
        max_examples=examples,
        deadline=None,  # a case's first render includes a kernel build
        derandomize=True,
        database=None,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.filter_too_much],
    )


def _render_case(folder, case):
    path, method, what = case_file(folder, case)
    note(what)
    event(render_or_refuse(path, method))


@ci(30)
@given(case=toml_scene())
def test_mutated_toml_scenes_render_or_are_refused(tmp_path_factory, case):
    _render_case(tmp_path_factory.mktemp("toml"), case)


@ci(30)
@given(case=xml_scene())
def test_mutated_xml_scenes_render_or_are_refused(tmp_path_factory, case):
    _render_case(tmp_path_factory.mktemp("xml"), case)


@ci(25)
@given(case=mesh_case())
def test_generated_meshes_render_or_are_refused(tmp_path_factory, case):
    _render_case(tmp_path_factory.mktemp("mesh"), case)


@ci(4)
@given(case=st.one_of(toml_scene(), xml_scene()))
def test_mutated_scenes_through_the_cli_exit_0_or_2(tmp_path_factory, case):
    folder = tmp_path_factory.mktemp("cli")
    path, method, what = case_file(folder, case)
    note(what)
    cli_render_or_refuse(path, method, folder, what)
