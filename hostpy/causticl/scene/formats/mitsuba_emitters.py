"""Mitsuba XML scene files, the emitter builders of the plugin stage (mitsuba_plugins.py's
SceneBuilder holds them): area (on a shape), point, spot, directional, constant and envmap, with
Mitsuba 3's parameters and defaults.
"""

from __future__ import annotations

import math

import numpy as np

from causticl.scene import model
from causticl.scene import transform as tf
from causticl.scene.checks import role_flags
from causticl.scene.envmap import ENV_NOT_CAUSTIC, ENVIRONMENT_KINDS, load_envmap_file, rotation_problem
from causticl.scene.formats.mitsuba_tree import Node, Props


class EmitterBuilder:
    """The emitter plugins; the builder that uses it provides doc, ctx and scene."""

    def emitter(self, node: Node, shape_index: int | None) -> int:
        self.doc.check_attrs(node, {"type", "id"})
        kind = node.attrs.get("type")
        p = Props(self.doc, node)
        index = len(self.scene.emitters)
        e = model.Emitter(kind=kind, name=node.attrs.get("id") or f"{kind}_{index}")
        e.caustic, e.caustic_multi = role_flags(p.bool("caustic_emitter_single"), p.bool("caustic_emitter_multi"))
        if kind == "area":
            if shape_index is None:
                raise self.ctx.error(node.line, "<emitter type='area'> must be nested in a <shape>")
            e.shape = shape_index
            e.radiance = p.color("radiance", 1.0)
        elif kind == "point":
            m = p.transform("to_world")
            if m is not None and p.has("position"):
                raise self.ctx.error(p.line_of("position"), "<emitter type='point'>: give either position or to_world")
            e.position = tf.transform_point(m, np.zeros(3)) if m is not None else p.vec3("position", (0.0, 0.0, 0.0))
            e.intensity = p.color("intensity", 1.0)
        elif kind == "spot":
            self._spot(e, p, node)
        elif kind == "directional":
            m = p.transform("to_world")
            if m is not None and p.has("direction"):
                raise self.ctx.error(p.line_of("direction"), "<emitter type='directional'>: give either direction or to_world")
            d = tf.transform_vector(m, np.array([0.0, 0.0, 1.0])) if m is not None else p.vec3("direction", (0.0, 0.0, 1.0))
            n = float(np.linalg.norm(d))
            if not n > 0:
                raise self.ctx.error(p.line_of("direction"), "<emitter type='directional'>: the direction has zero length")
            e.direction = d / n
            e.irradiance = p.color("irradiance", 1.0)
        elif kind == "constant":
            e.radiance = p.color("radiance", 1.0)
        elif kind == "envmap":
            self._envmap(e, p, node)
        else:
            raise self.ctx.error(node.line, f"<emitter type='{kind}'> is not supported (area, point, spot, directional, constant, envmap)")
        if kind in ENVIRONMENT_KINDS and e.caustic:
            flag = "caustic_emitter_multi" if p.has("caustic_emitter_multi") else "caustic_emitter_single"
            raise self.ctx.error(p.line_of(flag), f"<emitter type='{kind}'>: an environment cannot be a caustic emitter ({ENV_NOT_CAUSTIC})")
        p.finish()
        self.scene.emitters.append(e)
        return index

    def _envmap(self, e: model.Emitter, p: Props, node: Node) -> None:
        """Mitsuba 3's envmap: filename, scale, to_world (a rotation); mis_compensation changes
        only how it is sampled, so it is read and dropped."""
        e.scale = p.float("scale", 1.0)
        if not (math.isfinite(e.scale) and e.scale >= 0.0):
            raise self.ctx.error(p.line_of("scale"), f"{p.where('scale')}: {e.scale:g} must be a finite number >= 0")
        m = p.transform("to_world")
        if m is not None and rotation_problem(m):
            raise self.ctx.error(p.line_of("to_world"), f"{p.where('to_world')}: {rotation_problem(m)}")
        e.to_world = np.eye(4) if m is None else m
        p.bool("mis_compensation", False)
        fname = p.string("filename")
        if fname is None:
            raise self.ctx.error(node.line, "<emitter type='envmap'> needs a filename")
        load_envmap_file(self.ctx, e, fname, p.line_of("filename"), "<emitter type='envmap'> filename")

    def _spot(self, e: model.Emitter, p: Props, node: Node) -> None:
        """Mitsuba 3's spot: at the origin of to_world, along its +z, intensity, cutoff_angle and
        beam_width in degrees (defaults 20 and 3/4 of the cutoff)."""
        if p.has("texture"):
            p.plugin("texture")
            raise self.ctx.error(p.line_of("texture"), f"{p.where('texture')}: a projected texture is not supported")
        m = p.transform("to_world")
        m = np.eye(4) if m is None else m
        lin = m[:3, :3]
        gram = lin.T @ lin
        scale2 = float(np.max(np.diag(gram)))
        # The profile is taken in the light's frame; under a similarity that is the angle to the
        # axis, under a non-uniform scale or shear the cone would be elliptic.
        if not (np.isfinite(m).all() and scale2 > 0 and np.abs(gram - np.eye(3) * np.mean(np.diag(gram))).max() <= tf.ISOTROPY_RTOL * scale2):
            raise self.ctx.error(p.line_of("to_world"), f"{p.where('to_world')}: must be a rotation, translation and uniform scale (a spot's cone stays circular)")
        e.position = tf.transform_point(m, np.zeros(3))
        axis = lin @ np.array([0.0, 0.0, 1.0])
        e.direction = axis / np.linalg.norm(axis)
        e.intensity = p.color("intensity", 1.0)
        e.cutoff_angle = p.float("cutoff_angle", 20.0)
        e.beam_width = p.float("beam_width", e.cutoff_angle * 0.75)
        if not 0.0 < e.cutoff_angle <= 180.0:
            raise self.ctx.error(p.line_of("cutoff_angle"), f"{p.where('cutoff_angle')}: {e.cutoff_angle:g} must lie within (0, 180] degrees")
        if not 0.0 <= e.beam_width <= e.cutoff_angle:
            raise self.ctx.error(p.line_of("beam_width"), f"{p.where('beam_width')}: {e.beam_width:g} must lie within [0, cutoff_angle = {e.cutoff_angle:g}] degrees")
