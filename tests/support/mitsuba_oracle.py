"""Mitsuba 3 (scalar_rgb) as an independent oracle, for the tests: renders of the same XML files
and the statistic comparing two sets of independent renders within their own variance. The
implementations are causticl.commands.report's (the references' validation ladder uses them too)."""

from __future__ import annotations

import numpy as np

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


def scene_header(width: int, height: int, fov: float, lookat: str) -> str:
    """The opening of a small test scene for both renderers: a path integrator (depth 6), a
    perspective camera looking as `lookat` says, a box-filtered film; spp is the `$spp` default."""
    return f"""<scene version="3.0.0">
    <default name="width" value="{width}"/>
    <default name="height" value="{height}"/>
    <default name="spp" value="16"/>
    <integrator type="path"><integer name="max_depth" value="6"/></integrator>
    <sensor type="perspective">
        <float name="fov" value="{fov}"/>
        <transform name="to_world"><lookat {lookat} up="0, 1, 0"/></transform>
        <sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>
        <film type="hdrfilm">
            <integer name="width" value="$width"/><integer name="height" value="$height"/>
            <rfilter type="box"/>
        </film>
    </sensor>
"""


def region_means(ours: list, theirs: list, mask) -> tuple[float, float, float]:
    """The mean over the pixels of `mask` (all channels) of two sets of independent renders: both
    means and the standard error of their difference, from the spread of the runs."""
    a = np.array([o.mean(axis=-1)[mask].mean() for o in ours])
    b = np.array([t.mean(axis=-1)[mask].mean() for t in theirs])
    se = np.hypot(a.std(ddof=1) / np.sqrt(len(a)), b.std(ddof=1) / np.sqrt(len(b)))
    return a.mean(), b.mean(), se
