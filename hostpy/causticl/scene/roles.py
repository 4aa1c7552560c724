"""The caustic roles of a shape, from the scene alone: the flag the file or causticl.scene.infer
set, else what the material implies (a scene built in Python may leave the flags unset).

A caster is a shape that manifold walks run on: one flagged so, or one with a specular
material. A receiver is where caustics are gathered: one flagged so, or any shape that neither
casts nor emits.
"""

from __future__ import annotations

from causticl.scene.model import Scene, Shape


def shape_is_caster(s: Shape, scene: Scene) -> bool:
    return bool(s.caster) if s.caster is not None else scene.materials[s.material].is_specular


def shape_is_receiver(s: Shape, scene: Scene) -> bool:
    if s.receiver is not None:
        return bool(s.receiver)
    return not shape_is_caster(s, scene) and s.emitter is None
