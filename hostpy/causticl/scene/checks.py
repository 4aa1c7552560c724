"""Names, limits and checks that the scene loaders, the Python API and the command line share.

The method list lives here, at the bottom of the layers, because the scene files name a method
(`render.method`) and the loaders validate it before any integrator exists; the integrator
registry (causticl.integrators.registry) checks at import that it has a class for each name.

Both file formats (causticl.scene.formats) and the dispatcher (causticl.scene.loader) build on
this module: the limits on what a scene may ask for, LoadContext (where a file is, how the files
it refers to are resolved and checked, how missing textures are handled), the typed conversion
of parameter values (scene/params.py), and the final validation of a Scene.
"""

from __future__ import annotations

import math

import numpy as np

from causticl.errors import InputError
from causticl.scene import model
from causticl.scene.context import LoadContext, gray_texture, role_flags  # noqa: F401  (the loaders' names)
from causticl.scene.envmap import ENV_NOT_CAUSTIC, ENVIRONMENT_KINDS, check_envmap

# The limits, also under this module's name: the loaders and the layers above import them from here.
from causticl.scene.limits import (  # noqa: F401
    CONSTRAINTS,
    FOV_AXES,
    INT32_MAX,
    MAX_COORDINATE,
    MAX_EMISSION,
    MAX_FILM_SIDE,
    MAX_IMAGE_SIDE,
    MAX_IOR,
    MAX_NEWTON_ITERATIONS,
    MAX_PATH_DEPTH,
    MAX_PHASE1_SPP,
    MAX_REUSE_RECORDS,
    MAX_REUSE_SIZE,
    MAX_ROUGHNESS,
    MAX_SPP,
    MAX_TRIALS,
    METHODS,
    MISSING_TEXTURE_GRAY,
    MISSING_TEXTURE_MODES,
    OUTLIER_MODES,
    RFILTERS,
    SMS_METHODS,
    UINT32_MAX,
    one_line,
)
from causticl.scene.params import PARAM_SECTIONS, TYPE_WORDS, check_params, convert, field_types  # noqa: F401  (the loaders' names)

# ---------------------------------------------------------------------------------------------
# Validation shared by both formats


def check_film(ctx_where: str, width, height, what: str = "film") -> None:
    for side, v in (("width", width), ("height", height)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
            raise InputError(f"{ctx_where}: {what} {side} must be an integer, got {v!r}")
        if v < 1:
            raise InputError(f"{ctx_where}: {what} {side} {v} must be at least 1")
        if v > MAX_FILM_SIDE:
            raise InputError(f"{ctx_where}: {what} {side} {v} exceeds the limit of {MAX_FILM_SIDE} pixels per side")


def check_crop(ctx_where: str, cam: model.Camera) -> None:
    """Normalises a crop covering the whole film to no crop; refuses one that leaves the film."""
    if cam.crop_size is None:
        if cam.crop_offset != (0, 0):
            raise InputError(f"{ctx_where}: film crop offset {cam.crop_offset} given without a crop size")
        return
    (ox, oy), (cw, ch) = cam.crop_offset, cam.crop_size
    if min(ox, oy) < 0 or cw < 1 or ch < 1 or ox + cw > cam.width or oy + ch > cam.height:
        raise InputError(
            f"{ctx_where}: film crop (offset {ox},{oy}, size {cw}x{ch}) does not fit the {cam.width}x{cam.height} film"
        )
    if (ox, oy) == (0, 0) and (cw, ch) == (cam.width, cam.height):
        cam.crop_size = None


def _check_magnitude(where: str, what: str, values) -> None:
    a = np.abs(np.asarray(values, dtype=np.float64))
    bad = ~(a <= MAX_COORDINATE)  # NaN counts as bad
    if bad.any():
        v = float(np.asarray(values, dtype=np.float64).reshape(-1)[np.flatnonzero(bad.reshape(-1))[0]])
        raise InputError(f"{where}: {what} has the value {v:g}, beyond the limit of {MAX_COORDINATE:g} on coordinates and sizes")


def _check_albedo(where: str, what: str, color) -> None:
    c = np.asarray(color, dtype=np.float64)
    if not np.all((c >= 0.0) & (c <= 1.0)):
        raise InputError(
            f"{where}: {what} {np.round(c, 6).tolist()} must lie within 0..1 (a surface cannot reflect or transmit more light than reaches it)"
        )


def check_colors(scene: model.Scene, where: str) -> None:
    """Reflectances and transmittances within 0..1 (more than 1 gains energy at every bounce,
    which overflows float32 path weights after enough bounces), emission within MAX_EMISSION."""
    for i, m in enumerate(scene.materials):
        label = f"material {m.name or i}"
        if m.has_base_color:
            t = m.reflectance
            if t.kind == "constant":
                _check_albedo(where, f"{label} reflectance", t.value)
            elif t.kind in ("checker", "tiles"):
                _check_albedo(where, f"{label} reflectance color0", t.color0)
                _check_albedo(where, f"{label} reflectance color1", t.color1)
        if m.kind != "diffuse":
            _check_albedo(where, f"{label} specular_reflectance", m.specular_reflectance)
            if m.has_transmittance:
                _check_albedo(where, f"{label} specular_transmittance", m.specular_transmittance)
    for i, e in enumerate(scene.emitters):
        value = {"point": e.intensity, "spot": e.intensity, "directional": e.irradiance}.get(e.kind, e.radiance)
        v = np.asarray(value, dtype=np.float64)
        if not np.all((v >= 0.0) & (v <= MAX_EMISSION)):
            word = {"point": "intensity", "spot": "intensity", "directional": "irradiance"}.get(e.kind, "radiance")
            raise InputError(f"{where}: emitter {e.name or i} {word} {v.tolist()} must lie within 0..{MAX_EMISSION:g} (the limit on emission)")


def check_magnitudes(scene: model.Scene, where: str) -> None:
    """Refuses positions and sizes the float32 kernels cannot represent (MAX_COORDINATE)."""
    _check_magnitude(where, "camera to_world", scene.camera.to_world)
    for i, s in enumerate(scene.shapes):
        label = f"shape {s.name or i}" + (f" ({s.source})" if s.source and s.source != where else "")
        _check_magnitude(where, f"{label} to_world", s.to_world)
        if s.kind == "sphere":
            _check_magnitude(where, f"{label} center", s.center)
            _check_magnitude(where, f"{label} radius", s.radius)
        elif s.kind == "cylinder":
            _check_magnitude(where, f"{label} p0", s.p0)
            _check_magnitude(where, f"{label} p1", s.p1)
            _check_magnitude(where, f"{label} radius", s.radius)
        elif s.kind == "mesh" and s.vertices is not None:
            _check_magnitude(where, f"{label} vertices", s.vertices)
    for i, e in enumerate(scene.emitters):
        if e.kind in ("point", "spot"):
            _check_magnitude(where, f"emitter {e.name or i} position", e.position)


# ---------------------------------------------------------------------------------------------
# The model itself: types, shapes of arrays, finiteness, ranges and indices of every field, so
# that a scene built or edited in Python is refused with the same one-line InputError as a file.

SHAPE_KINDS = ("rectangle", "disk", "sphere", "cylinder", "mesh")
MATERIAL_KINDS = ("diffuse", "conductor", "roughconductor", "dielectric", "roughdielectric", "plastic", "roughplastic", "thindielectric")
EMITTER_KINDS = ("area", "point", "spot", "directional", "constant", "envmap")
TEXTURE_KINDS = ("constant", "bitmap", "checker", "tiles")
TEXTURE_FILTERS = ("bilinear", "nearest")
DISTRIBUTIONS = ("beckmann", "ggx")
ANIMATION_KINDS = ("rotate", "translate", "blur")
ANIMATION_TARGETS = {"emitter": "emitters", "shape": "shapes", "normalmap": "materials"}


def is_int(v) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_))


def is_real(v) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))


def _bad(where: str, what: str, v, need: str) -> InputError:
    return InputError(one_line(f"{where}: {what} {_short(v)} must be {need}"))


def _short(v) -> str:
    text = repr(v)
    return text if len(text) <= 60 else text[:57] + "..."


def _real(where: str, what: str, v, ok, need: str) -> float:
    if not is_real(v) or not ok(float(v)):
        raise _bad(where, what, v, need)
    return float(v)


def _positive(where: str, what: str, v, limit: float = MAX_COORDINATE) -> float:
    return _real(where, what, v, lambda f: 0.0 < f <= limit, f"a positive number up to {limit:g}")


def _index(where: str, what: str, v, n: int, things: str, optional: bool = False) -> None:
    if v is None and optional:
        return
    if not is_int(v) or not 0 <= v < n:
        raise InputError(one_line(f"{where}: {what} {_short(v)}, which does not exist (the scene has {n} {things})"))


def _choice(where: str, what: str, v, choices) -> None:
    if not isinstance(v, str) or v not in choices:
        raise _bad(where, what, v, f"one of {', '.join(choices)}")


def _flag(where: str, what: str, v, optional: bool = True) -> None:
    if not (isinstance(v, (bool, np.bool_)) or (optional and v is None)):
        raise _bad(where, what, v, "true or false" + (" or None" if optional else ""))


def _optional_str(where: str, what: str, v) -> None:
    if v is not None and not isinstance(v, str):
        raise _bad(where, what, v, "a file name or None")


def _array(where: str, what: str, v, shape: tuple, *, integer: bool = False) -> np.ndarray:
    """v as a float64 (or integer) array of `shape` (-1: any length), every value finite."""
    try:
        a = np.asarray(v)
        if a.dtype == object or a.dtype.kind not in ("iuf" if not integer else "iu"):
            raise TypeError
        a = a.astype(np.int64 if integer else np.float64)
    except (TypeError, ValueError, OverflowError):
        raise _bad(where, what, v, "an array of " + ("integers" if integer else "numbers")) from None
    if a.ndim != len(shape) or any(s not in (-1, n) for s, n in zip(shape, a.shape)):
        dims = "x".join("N" if s == -1 else str(s) for s in shape)
        raise InputError(one_line(f"{where}: {what} has the shape {a.shape}, expected {dims}"))
    if not integer and not np.isfinite(a).all():
        raise InputError(one_line(f"{where}: {what} has a value that is not finite"))
    return a


def _vec3(where: str, what: str, v) -> np.ndarray:
    return _array(where, what, np.asarray(v).reshape(-1) if isinstance(v, np.ndarray) else v, (3,))


def check_param_types(scene: model.Scene, where: str) -> None:
    """The plain parameters (render, sms, reuse, camera) have their field's type."""
    tests = {
        "int": is_int,
        "float": lambda x: is_real(x) and not math.isnan(x),
        "bool": lambda x: isinstance(x, (bool, np.bool_)),
        "str": lambda x: isinstance(x, str),
    }
    for section, attr in PARAM_SECTIONS.items():
        obj = getattr(scene, attr)
        want = getattr(model, type(obj).__name__, None)
        if want is None or not isinstance(obj, want):
            raise InputError(f"{where}: scene.{attr} is a {type(obj).__name__}, expected causticl.scene.model.{attr.capitalize()}")
        for name, (typ, optional) in field_types(obj).items():
            v = getattr(obj, name)
            if not ((v is None and optional) or tests[typ](v)):
                raise InputError(one_line(f"{where}: {section}.{name}={_short(v)}: expected {'none or ' if optional else ''}{TYPE_WORDS[typ]}"))


def _pair(where: str, what: str, v) -> tuple[int, int]:
    if not (isinstance(v, (tuple, list)) and len(v) == 2 and all(is_int(x) for x in v)):
        raise _bad(where, what, v, "a pair of integers")
    return int(v[0]), int(v[1])


def check_camera(scene: model.Scene, where: str) -> None:
    cam = scene.camera
    check_film(where, cam.width, cam.height)
    cam.crop_offset = _pair(where, "camera crop_offset", cam.crop_offset)
    if cam.crop_size is not None:
        cam.crop_size = _pair(where, "camera crop_size", cam.crop_size)
    check_crop(where, cam)
    _choice(where, "camera fov_axis", cam.fov_axis, FOV_AXES)
    _real(where, "camera fov", cam.fov, lambda f: 0.0 < f < 180.0, "between 0 and 180 degrees")
    m = _array(where, "camera to_world", cam.to_world, (4, 4))
    if abs(np.linalg.det(m[:3, :3])) == 0.0:
        raise InputError(f"{where}: camera to_world is singular or not finite")
    if not cam.near_clip < cam.far_clip:
        raise InputError(f"{where}: camera near_clip {cam.near_clip!r} must be below far_clip {cam.far_clip!r}")


def _check_texture(where: str, label: str, t) -> None:
    if not isinstance(t, model.Texture):
        raise _bad(where, label, t, "a causticl.scene.model.Texture")
    _choice(where, f"{label} kind", t.kind, TEXTURE_KINDS)
    _optional_str(where, f"{label} filename", t.filename)
    for name in ("value", "color0", "color1"):
        setattr(t, name, _vec3(where, f"{label} {name}", getattr(t, name)))
    _array(where, f"{label} uv_transform", t.uv_transform, (2, 3))
    _choice(where, f"{label} filter", t.filter, TEXTURE_FILTERS)
    _flag(where, f"{label} raw", t.raw, optional=False)
    if t.kind == "tiles":
        _positive(where, f"{label} tiles", t.tiles)
        _real(where, f"{label} grout", t.grout, lambda f: 0.0 <= f < 1.0, "within 0..1 (a fraction of a tile)")
    if t.kind == "bitmap":
        if t.data is None and not isinstance(t.filename, str):
            raise InputError(f"{where}: {label} is a bitmap without data or a file name")
        if t.data is not None:
            _array(where, f"{label} data", t.data, (-1, -1, 3))


def _check_normalmap(where: str, label: str, nm) -> None:
    if not isinstance(nm, model.NormalMap):
        raise _bad(where, label, nm, "a causticl.scene.model.NormalMap or None")
    _positive(where, f"{label} tiles", nm.tiles)
    _optional_str(where, f"{label} filename", nm.filename)
    if nm.procedural is not None and not isinstance(nm.procedural, dict):
        raise _bad(where, f"{label} procedural", nm.procedural, "a recipe (dict) or None")
    _flag(where, f"{label} use_slopes", nm.use_slopes, optional=False)
    if nm.data is None and not isinstance(nm.filename, str) and not isinstance(nm.procedural, dict):
        raise InputError(f"{where}: {label} has no data, file name or procedural recipe")
    if nm.data is not None:
        _array(where, f"{label} data", nm.data, (-1, -1, 3))


def check_material_fields(m, where: str, label: str) -> None:
    if not isinstance(m, model.Material):
        raise _bad(where, label, m, "a causticl.scene.model.Material")
    _choice(where, f"{label} kind", m.kind, MATERIAL_KINDS)
    _check_texture(where, f"{label} reflectance", m.reflectance)
    for name in ("specular_reflectance", "specular_transmittance", "eta", "k"):
        setattr(m, name, _vec3(where, f"{label} {name}", getattr(m, name)))
    if m.is_conductor and not ((m.eta >= 0.0).all() and (m.k >= 0.0).all() and (m.eta + m.k > 0.0).all()):
        raise InputError(one_line(f"{where}: {label} eta {m.eta.tolist()} and k {m.k.tolist()} must be non-negative and not both zero"))
    for name in ("int_ior", "ext_ior"):
        _positive(where, f"{label} {name}", getattr(m, name), MAX_IOR)
    for name in ("alpha_u", "alpha_v"):
        _positive(where, f"{label} {name}", getattr(m, name), MAX_ROUGHNESS)
    _choice(where, f"{label} distribution", m.distribution, DISTRIBUTIONS)
    _flag(where, f"{label} sample_visible", m.sample_visible, optional=False)
    _flag(where, f"{label} twosided", m.twosided, optional=False)
    _flag(where, f"{label} nonlinear", m.nonlinear, optional=False)
    problem = roughplastic_problem(m)
    if problem:
        raise InputError(one_line(f"{where}: {label} {problem[1]}"))
    if m.normalmap is not None:
        _check_normalmap(where, f"{label} normalmap", m.normalmap)


def roughplastic_problem(m) -> tuple[str, str] | None:
    """(field, why) where a rough plastic breaks Mitsuba 3's rules for it: its roughness is
    isotropic and its coating must change the index (the loaders give the field's line)."""
    if m.kind != "roughplastic":
        return None
    if m.alpha_u != m.alpha_v:
        return "alpha_u", f"alpha_u {m.alpha_u:g} and alpha_v {m.alpha_v:g} differ: a rough plastic's roughness is isotropic (give alpha)"
    if m.int_ior == m.ext_ior:
        return "int_ior", f"int_ior and ext_ior are both {m.int_ior:g}: a rough plastic's coating must change the index"
    return None


def _check_mesh(where: str, label: str, s) -> None:
    v = _array(where, f"{label} vertices", s.vertices, (-1, 3))
    f = _array(where, f"{label} faces", s.faces, (-1, 3), integer=True)
    if len(f) == 0:
        raise InputError(f"{where}: {label}: the mesh has no faces")
    if f.min() < 0 or f.max() >= len(v):
        raise InputError(f"{where}: {label}: a face refers to a vertex index outside 0..{len(v) - 1}")
    if s.normals is not None:
        _array(where, f"{label} normals", s.normals, (len(v), 3))
    if s.uvs is not None:
        _array(where, f"{label} uvs", s.uvs, (len(v), 2))


def check_shape_fields(scene: model.Scene, i: int, s, where: str) -> None:
    label = f"shape {i}"
    if not isinstance(s, model.Shape):
        raise _bad(where, label, s, "a causticl.scene.model.Shape")
    label = f"shape {s.name or i}"
    _choice(where, f"{label} kind", s.kind, SHAPE_KINDS)
    _optional_str(where, f"{label} filename", s.filename)
    _index(where, f"{label} refers to material", s.material, len(scene.materials), "materials")
    _index(where, f"{label} refers to emitter", s.emitter, len(scene.emitters), "emitters", optional=True)
    for name in ("flip_normals", "face_normals", "flip_tex_coords"):
        _flag(where, f"{label} {name}", getattr(s, name), optional=False)
    for name in ("caster", "caster_multi", "bouncer", "receiver"):
        _flag(where, f"{label} {name}", getattr(s, name))
    _check_caster_roles(scene, s, where, label)
    m = _array(where, f"{label} to_world", s.to_world, (4, 4))
    if s.kind in ("rectangle", "disk") and abs(np.linalg.det(m[:3, :3])) == 0.0:
        raise InputError(f"{where}: {label} to_world is singular (a flat shape needs an invertible transform for its normal)")
    if s.kind == "sphere":
        s.center = _vec3(where, f"{label} center", s.center)
        _positive(where, f"{label} radius", s.radius)
    elif s.kind == "cylinder":
        s.p0, s.p1 = _vec3(where, f"{label} p0", s.p0), _vec3(where, f"{label} p1", s.p1)
        _positive(where, f"{label} radius", s.radius)
        if not np.linalg.norm(s.p1 - s.p0) > 0.0:
            raise InputError(f"{where}: {label}: p0 and p1 coincide (a cylinder needs an axis)")
    elif s.kind == "mesh":
        _check_mesh(where, label, s)


# A manifold walk solves through a surface that reflects or refracts all the light smoothly, so
# that the chain's directions are the surface's to choose. Plastic, smooth or rough, reflects
# part of the light and scatters the rest; a thin dielectric reflects part and lets the rest through unbent, so it
# focuses nothing and SMS treats it as an obstacle (the path tracer carries the light through it).
_NOT_CASTERS = {
    "plastic": "which SMS cannot walk through (it is a receiver: drop the tag or give the shape a conductor or dielectric)",
    "roughplastic": "which SMS cannot walk through (it is a receiver: drop the tag or give the shape a conductor or dielectric)",
    "thindielectric": ("which lets light through without bending it, so no manifold walk solves through it (the path tracer "
                       "carries the light it passes: drop the tag, or model the glass as a closed dielectric shape)"),
}


def _check_caster_roles(scene: model.Scene, s, where: str, label: str) -> None:
    kind = scene.materials[s.material].kind
    if kind not in _NOT_CASTERS:
        return
    for name, tag in (("caster_multi", "caustic_caster_multi"), ("caster", "caustic_caster_single"), ("bouncer", "caustic_bouncer")):
        if getattr(s, name):
            raise InputError(one_line(f"{where}: {label} is tagged {tag}, but its material is {kind}, {_NOT_CASTERS[kind]}"))


def check_emitter_fields(scene: model.Scene, i: int, e, where: str) -> None:
    label = f"emitter {i}"
    if not isinstance(e, model.Emitter):
        raise _bad(where, label, e, "a causticl.scene.model.Emitter")
    label = f"emitter {e.name or i}"
    _choice(where, f"{label} kind", e.kind, EMITTER_KINDS)
    for name in ("radiance", "intensity", "irradiance", "position", "direction"):
        setattr(e, name, _vec3(where, f"{label} {name}", getattr(e, name)))
    if e.kind == "area" and not (is_int(e.shape) and 0 <= e.shape < len(scene.shapes)):
        raise InputError(one_line(f"{where}: {label}: area light attached to shape {_short(e.shape)}, but the scene has {len(scene.shapes)} shapes"))
    if e.kind in ("directional", "spot") and not np.linalg.norm(e.direction) > 0.0:
        raise InputError(f"{where}: {label} direction is zero")
    if e.kind == "spot":
        cutoff = _real(where, f"{label} cutoff_angle", e.cutoff_angle, lambda f: 0.0 < f <= 180.0, "an angle in degrees within (0, 180]")
        _real(where, f"{label} beam_width", e.beam_width, lambda f: 0.0 <= f <= cutoff, f"an angle in degrees within [0, cutoff_angle = {cutoff:g}]")
    _flag(where, f"{label} caustic", e.caustic)
    _flag(where, f"{label} caustic_multi", e.caustic_multi)
    if e.kind == "envmap":
        check_envmap(where, label, e)
    if e.kind in ENVIRONMENT_KINDS and e.caustic:
        raise InputError(f"{where}: {label} is a {e.kind} environment, which cannot be a caustic emitter ({ENV_NOT_CAUSTIC})")


def check_animation(scene: model.Scene, where: str) -> None:
    for k in scene.animation:
        if not isinstance(k, model.AnimationKey):
            raise _bad(where, "animation key", k, "a causticl.scene.model.AnimationKey")
        _choice(where, "animation kind", k.kind, ANIMATION_KINDS)
        kind, _, idx = k.target.partition(":") if isinstance(k.target, str) else ("", "", "")
        things = ANIMATION_TARGETS.get(kind)
        if things is None or not idx.isdigit() or int(idx) >= len(getattr(scene, things)):
            raise _bad(where, "animation target", k.target, f"emitter:I, shape:I or normalmap:I naming one of the scene's {things or 'items'}")
        for name in ("degrees_per_frame", "blur_per_frame", "blur_start"):
            _real(where, f"animation {name}", getattr(k, name), math.isfinite, "a finite number")
        for name in ("axis", "center", "offset_per_frame"):
            if getattr(k, name) is not None:
                _vec3(where, f"animation {name}", getattr(k, name))


def check_model(scene: model.Scene, where: str) -> None:
    """Every field of the model: its type, the shape of its arrays, finite values, indices."""
    for attr in ("shapes", "materials", "emitters", "animation"):
        if not isinstance(getattr(scene, attr), list):
            raise _bad(where, f"scene.{attr}", getattr(scene, attr), "a list")
    check_param_types(scene, where)
    check_camera(scene, where)
    for i, m in enumerate(scene.materials):
        check_material_fields(m, where, f"material {getattr(m, 'name', '') or i}")
    for i, s in enumerate(scene.shapes):
        check_shape_fields(scene, i, s, where)
    for i, e in enumerate(scene.emitters):
        check_emitter_fields(scene, i, e, where)
    env = [e.name or str(i) for i, e in enumerate(scene.emitters) if e.kind in ENVIRONMENT_KINDS]
    if len(env) > 1:
        raise InputError(f"{where}: emitters {', '.join(env)} are all environments; a scene has one at most (as in Mitsuba 3)")
    check_animation(scene, where)


def emitter_power(e: model.Emitter) -> float:
    if e.kind == "envmap":  # an image not read yet (the API's filename) counts as bright
        return e.scale * (float(np.max(e.data)) if e.data is not None and np.size(e.data) else 1.0)
    value = {"point": e.intensity, "spot": e.intensity, "directional": e.irradiance}.get(e.kind, e.radiance)
    return float(np.max(np.asarray(value, dtype=np.float64)))


def light_warning(scene: model.Scene, where: str) -> str | None:
    """The one-line warning of a scene that cannot light anything: no emitter, or none with
    power above zero. The image is black; it is rendered, as the scene asks."""
    if any(emitter_power(e) > 0.0 for e in scene.emitters):
        return None
    what = "no light" if not scene.emitters else f"no light with power above zero ({len(scene.emitters)} emitters, all of zero power)"
    return f"{where}: the scene has {what}: the image will be black (give a shape an area emitter, or add a point, spot, directional, constant or envmap emitter, with radiance above zero)"


def validate_scene(scene: model.Scene, where: str) -> None:
    """The validation the loaders and the Python API (causticl.render, open_session) share."""
    if not isinstance(scene, model.Scene):
        raise InputError(one_line(f"{where}: expected a causticl Scene (from causticl.load_scene), got {type(scene).__name__} {_short(scene)}"))
    check_model(scene, where)
    check_magnitudes(scene, where)
    check_colors(scene, where)
    try:
        check_params(scene)
    except InputError as e:
        raise InputError(f"{where}: {e}") from None


def where_of(scene) -> str:
    """How messages name a scene handed to the API: its file, else its name."""
    path = getattr(scene, "path", None)
    return str(path) if path else f"scene '{getattr(scene, 'name', '?')}'"
