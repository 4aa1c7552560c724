"""Mitsuba 3 (scalar_rgb) as an independent oracle, for the tests: renders of the same XML files
and the statistic comparing two sets of independent renders within their own variance. The
implementations are causticl.commands.report's (the references' validation ladder uses them too)."""

from __future__ import annotations

from causticl.commands.report import agreement, block_means  # noqa: F401  (re-exported for the tests)
from causticl.commands.report import mitsuba_scene_text as mitsuba_xml_text  # noqa: F401
from causticl.commands.report import render_mitsuba as _render_mitsuba


def render_mitsuba(path, spp: int, seed: int, **params):
    """Mitsuba render at the size given as the scene's own parameters (width/height or res)."""
    if "res" in params:
        w = h = int(params["res"])
    else:
        w, h = int(params["width"]), int(params["height"])
    return _render_mitsuba(path, spp, seed, w, h)
