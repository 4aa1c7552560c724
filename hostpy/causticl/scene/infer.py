"""Caustic tags where the scene file gives none: which shapes SMS walks on (casters), where it
runs (receivers) and which lights it samples (caustic emitters).

The reference implementation needs explicit flags (caustic_caster_single, ...). A file that
gives at least one flag of a category is taken as given for that category (unflagged = False);
otherwise the category is inferred:

- casters: shapes whose material is specular (conductor, dielectric) or near-specular (a rough
  one with alpha at most NEAR_SPECULAR_MAX_ALPHA), and that are not lights. They may be the
  first vertex of a chain (caster_multi) and a later one (bouncer) too.
- receivers: every other shape that is not a light.
- caustic emitters: point, spot and directional lights, and area lights that are small relative to
  the scene (see SMALL_EMITTER_SIZE_RATIO). An environment (constant, envmap) never is: SMS
  solves chains to points on lights, and the path tracer keeps environment light (checks.py
  refuses a tagged one).
"""

from __future__ import annotations

import math

import numpy as np

from causticl.scene import model
from causticl.scene import transform as tf

# The roughest microfacet alpha still treated as a caster: SMS is shown working on glossy
# casters up to alpha = 0.1 (the paper's roughness study uses 0.005, 0.02 and 0.1); above that the
# caustic is blurred enough that path tracing with light sampling handles it.
NEAR_SPECULAR_MAX_ALPHA = 0.1

# An area light is a caustic emitter when its linear size, sqrt(area), is below this fraction of
# the diagonal of the scene's bounding box. Why size matters: path tracing finds a caustic only
# when a path leaving a specular bounce happens to hit the light, with a probability proportional
# to the solid angle the light subtends; for a small light that probability is tiny and SMS,
# which connects to the light deterministically, is what makes the caustic converge. The
# paper's lights are 0.02 % to 0.1 % of their scene's diagonal; a light of 5 % already makes a
# soft caustic that PT resolves.
SMALL_EMITTER_SIZE_RATIO = 0.05


def shape_area(shape: model.Shape) -> float:
    """Surface area in world units (open cylinder, no caps; rectangle and disk one-sided)."""
    m = shape.to_world
    if shape.kind == "rectangle":
        return float(4.0 * np.linalg.norm(np.cross(m[:3, 0], m[:3, 1])))
    if shape.kind == "disk":
        return float(math.pi * np.linalg.norm(np.cross(m[:3, 0], m[:3, 1])))
    if shape.kind == "sphere":
        return 4.0 * math.pi * shape.radius**2
    if shape.kind == "cylinder":
        return 2.0 * math.pi * shape.radius * float(np.linalg.norm(shape.p1 - shape.p0))
    if shape.kind == "mesh":
        v, f = shape.vertices, shape.faces
        return float(0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1).sum())
    raise ValueError(f"unknown shape kind '{shape.kind}'")


def shape_bounds(shape: model.Shape) -> tuple[np.ndarray, np.ndarray]:
    """Axis-aligned bounds (lower, upper); exact except for the cylinder (conservative)."""
    m = shape.to_world
    if shape.kind == "rectangle":
        pts = tf.transform_point(m, np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], dtype=np.float64))
        return pts.min(0), pts.max(0)
    if shape.kind == "disk":
        c = m[:3, 3]
        ext = np.sqrt(m[:3, 0] ** 2 + m[:3, 1] ** 2)  # extent of an ellipse c + a cos t + b sin t
        return c - ext, c + ext
    if shape.kind == "sphere":
        return shape.center - shape.radius, shape.center + shape.radius
    if shape.kind == "cylinder":
        lo = np.minimum(shape.p0, shape.p1) - shape.radius
        hi = np.maximum(shape.p0, shape.p1) + shape.radius
        return lo, hi
    if shape.kind == "mesh":
        return shape.vertices[shape.faces].reshape(-1, 3).min(0), shape.vertices[shape.faces].reshape(-1, 3).max(0)
    raise ValueError(f"unknown shape kind '{shape.kind}'")


def scene_diagonal(scene: model.Scene) -> float:
    if not scene.shapes:
        return 0.0
    bounds = [shape_bounds(s) for s in scene.shapes]
    lo = np.min([b[0] for b in bounds], axis=0)
    hi = np.max([b[1] for b in bounds], axis=0)
    return float(np.linalg.norm(hi - lo))


def is_near_specular(mat: model.Material) -> bool:
    if not mat.is_specular:
        return False
    return not mat.is_rough or max(mat.alpha_u, mat.alpha_v) <= NEAR_SPECULAR_MAX_ALPHA


def emitter_size_ratio(scene: model.Scene, e: model.Emitter) -> float | None:
    """sqrt(area) / scene diagonal for an area light, else None."""
    if e.kind != "area" or e.shape is None:
        return None
    diag = scene_diagonal(scene)
    return math.sqrt(shape_area(scene.shapes[e.shape])) / diag if diag > 0 else 0.0


def _is_small_emitter(scene: model.Scene, e: model.Emitter) -> bool:
    if e.kind in ("point", "spot", "directional"):
        return True
    if e.kind == "area":
        return emitter_size_ratio(scene, e) < SMALL_EMITTER_SIZE_RATIO
    return False


def infer_flags(scene: model.Scene) -> None:
    """Fills every caustic tag that is None (see the module docstring) and records in
    scene.flag_sources whether each category came from the file or was inferred."""
    light_shapes = {e.shape for e in scene.emitters if e.kind == "area"}

    caster_fields = ("caster", "caster_multi", "bouncer")
    if any(getattr(s, f) is not None for s in scene.shapes for f in caster_fields):
        scene.flag_sources["casters"] = "file"
        for s in scene.shapes:
            for f in caster_fields:
                if getattr(s, f) is None:
                    setattr(s, f, False)
        for i, s in enumerate(scene.shapes):
            if (s.caster or s.caster_multi or s.bouncer) and not scene.materials[s.material].is_specular:
                scene.warnings.append(
                    f"shape '{s.name}' is flagged as a caustic caster but its material is {scene.materials[s.material].kind}"
                )
    else:
        scene.flag_sources["casters"] = "inferred"
        for i, s in enumerate(scene.shapes):
            v = i not in light_shapes and is_near_specular(scene.materials[s.material])
            s.caster = s.caster_multi = s.bouncer = v

    if any(s.receiver is not None for s in scene.shapes):
        scene.flag_sources["receivers"] = "file"
        for s in scene.shapes:
            if s.receiver is None:
                s.receiver = False
    else:
        scene.flag_sources["receivers"] = "inferred"
        for i, s in enumerate(scene.shapes):
            s.receiver = i not in light_shapes and not (s.caster or s.caster_multi or s.bouncer)

    if any(e.caustic is not None or e.caustic_multi is not None for e in scene.emitters):
        scene.flag_sources["emitters"] = "file"
        for e in scene.emitters:
            e.caustic = bool(e.caustic)
            e.caustic_multi = bool(e.caustic_multi)
    else:
        scene.flag_sources["emitters"] = "inferred"
        for e in scene.emitters:
            e.caustic = e.caustic_multi = _is_small_emitter(scene, e)


def _material_text(mat: model.Material) -> str:
    s = mat.kind
    if mat.is_rough:
        s += f" alpha={mat.alpha_u:g}" + (f"/{mat.alpha_v:g}" if mat.alpha_v != mat.alpha_u else "")
    if mat.has_transmittance:
        s += f" eta={mat.eta_rel:.5g}"
    if mat.twosided:
        s = "twosided " + s
    if mat.normalmap is not None:
        s += " + normal map"
    return s


def describe_inference(scene: model.Scene) -> list[str]:
    """Human-readable lines (for --verbose): every shape's and light's caustic tags and why."""
    src = scene.flag_sources
    lines = [
        f"casters: {src.get('casters', 'not resolved')}"
        + ("" if src.get("casters") != "inferred" else f" (specular, or rough with alpha <= {NEAR_SPECULAR_MAX_ALPHA})"),
        f"receivers: {src.get('receivers', 'not resolved')}" + ("" if src.get("receivers") != "inferred" else " (every non-caster that is not a light)"),
        f"caustic emitters: {src.get('emitters', 'not resolved')}"
        + ("" if src.get("emitters") != "inferred" else f" (point, spot, directional, and area lights under {SMALL_EMITTER_SIZE_RATIO:.0%} of the scene diagonal)"),
    ]
    light_shapes = {e.shape: i for i, e in enumerate(scene.emitters) if e.kind == "area"}
    for i, s in enumerate(scene.shapes):
        tags = [t for t, v in (("caster", s.caster), ("caster_multi", s.caster_multi), ("bouncer", s.bouncer), ("receiver", s.receiver)) if v]
        if i in light_shapes:
            tags.append(f"light (emitter {light_shapes[i]})")
        lines.append(f"shape {i} '{s.name}' ({s.kind}, {_material_text(scene.materials[s.material])}): {', '.join(tags) or 'no caustic role'}")
    diag = scene_diagonal(scene)
    for i, e in enumerate(scene.emitters):
        roles = [t for t, v in (("caustic emitter", e.caustic), ("multi-bounce", e.caustic_multi)) if v]
        detail = e.kind
        ratio = emitter_size_ratio(scene, e)
        if ratio is not None:
            detail += f" on shape '{scene.shapes[e.shape].name}', size {math.sqrt(shape_area(scene.shapes[e.shape])):.4g} = {ratio:.3%} of the scene diagonal {diag:.4g}"
        lines.append(f"emitter {i} '{e.name}' ({detail}): {', '.join(roles) or 'not sampled by SMS'}")
    if not any(s.caster or s.caster_multi for s in scene.shapes):
        lines.append("no caster: SMS has nothing to walk on (the caustic methods reduce to path tracing)")
    return lines
