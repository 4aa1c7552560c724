"""The longest specular chain a scene can produce, which sizes the manifold walk (MAX_CHAIN).

A ray that enters a closed dielectric must leave it again, so a closed dielectric (sphere,
closed mesh) contributes two vertices; a conductor or an open dielectric sheet (rectangle, disk,
open mesh, open cylinder) one. Chains between several casters are bounded by the sum, capped at
MAX_CHAIN_LIMIT: longer chains carry little energy and grow the per-walk arrays. `sms.max_chain`
overrides the derived value.
"""

from __future__ import annotations

import numpy as np

from causticl.scene.model import Scene
from causticl.scene.roles import shape_is_caster

MAX_CHAIN_LIMIT = 4


def _is_closed(shape) -> bool:
    if shape.kind == "sphere":
        return True
    if shape.kind == "mesh" and shape.faces is not None and len(shape.faces):
        f = np.asarray(shape.faces)
        edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
        _, counts = np.unique(edges, axis=0, return_counts=True)
        return bool(np.all(counts == 2))
    return False


def caster_shapes(scene: Scene) -> list[int]:
    return [i for i, s in enumerate(scene.shapes) if shape_is_caster(s, scene) or s.bouncer]


def longest_chain(scene: Scene) -> int:
    if scene.sms.max_chain is not None:
        return max(0, min(int(scene.sms.max_chain), MAX_CHAIN_LIMIT))
    total = 0
    for i in caster_shapes(scene):
        s = scene.shapes[i]
        total += 2 if scene.materials[s.material].is_dielectric and _is_closed(s) else 1
    return min(total, MAX_CHAIN_LIMIT)
