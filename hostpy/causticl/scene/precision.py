"""Whether float32 manifold walks can resolve a scene's casters where they are.

A float32 coordinate of magnitude M is good to one unit in the last place, about M * 2^-23; the
walk and the identity tests of the SMS estimators work to a few such units (walk_impl.h). Far from
the world origin a small caster then spans too few representable positions for the walks to tell
its solutions apart, and the caustic estimate drifts: float64 walks (walk_fp64, `--fp64`) keep
resolving it.
"""

from __future__ import annotations

import numpy as np

from causticl.scene.infer import shape_bounds
from causticl.scene.model import Scene
from causticl.scene.roles import shape_is_caster

# float32's relative spacing (2^-23).
FLOAT32_ULP_REL = 2.0**-23
# Float32 walks are trusted while one ulp of the caster's coordinates stays below this fraction of
# its smallest extent: the walk's identity tolerance is 8 ulps (WALK_ROOT_ULPS), so a caster of
# 1 / 1e-3 ulps is cut into about 125 distinguishable solutions across; finer than that the
# translated scenes of tests/integrators/test_far_origin.py stay within noise of the untranslated.
CASTER_RESOLUTION_MAX = 2e-4
# A flat caster (a rectangle, a disk) turned by its transform keeps an extent of float64 round-off
# across its plane (1e-15 of its size after a rotation by 180 degrees): extents below this share
# of its largest are that, not a size.
FLAT_EXTENT_REL = 1e-9


def caster_resolution(scene: Scene) -> tuple[float, str] | None:
    """The worst ratio of float32's ulp at a caster to that caster's smallest extent, and the
    caster's name; None without casters."""
    worst = None
    for i, s in enumerate(scene.shapes):
        if not shape_is_caster(s, scene):
            continue
        lo, hi = shape_bounds(s)
        ext = hi - lo
        real = ext > FLAT_EXTENT_REL * float(np.max(ext))
        size = float(np.min(ext[real])) if np.any(real) else 0.0
        mag = float(np.max(np.abs(np.concatenate([lo, hi]))))
        ratio = np.inf if size <= 0.0 else mag * FLOAT32_ULP_REL / size
        if worst is None or ratio > worst[0]:
            worst = (ratio, s.name or f"shape {i}")
    return worst


def float32_walk_warning(scene: Scene) -> str | None:
    """One line saying that float32 walks cannot resolve the scene and naming `--fp64`, or None."""
    worst = caster_resolution(scene)
    if worst is None or not worst[0] > CASTER_RESOLUTION_MAX:
        return None
    ratio, name = worst
    return (
        f"float32 cannot resolve caster '{name}' this far from the origin (one ulp is {ratio:.1e} of its size, "
        f"above {CASTER_RESOLUTION_MAX:g}): manifold walks may be biased; render with --fp64 (walk_fp64=True)"
    )
