"""Names, limits and checks that the scene loaders, the Python API and the command line share.

The method list lives here, at the bottom of the layers, because the scene files name a method
(`render.method`) and the loaders validate it before any integrator exists; the integrator
registry (causticl.integrators.registry) checks at import that it has a class for each name.

Both file formats (causticl.scene.formats) and the dispatcher (causticl.scene.loader) build on
this module: the limits on what a scene may ask for, LoadContext (where a file is, how the files
it refers to are resolved and checked, how missing textures are handled), the typed conversion
of parameter values, and the final validation of a Scene.
"""

from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from causticl.errors import InputError
from causticl.scene import model

# Every rendering method, in the order the documentation and `--help` list them.
METHODS = ("pt", "sms", "sms-unbiased", "mnee", "reuse")
# The methods that solve specular chains with manifold walks (everything but the path tracer).
SMS_METHODS = tuple(m for m in METHODS if m != "pt")

# Films above this many pixels per side are refused: 16384 x 16384 float4 accumulation is already
# 4 GiB; anything larger is a typo (or a hostile file), not a render.
MAX_FILM_SIDE = 16384
# Image files (textures, normal maps) above this many pixels per side are refused before their
# pixels are read: 16384^2 RGB float is 3 GiB already.
MAX_IMAGE_SIDE = MAX_FILM_SIDE
# Samples per pixel: far beyond any render; keeps sample indices (pixel x spp) within the kernels'
# 32-bit counters.
MAX_SPP = 1 << 24
# The kernels take these as 32-bit integers; anything larger would wrap or fail to convert.
INT32_MAX = 2**31 - 1
UINT32_MAX = 2**32 - 1
# Bounces per path. Russian roulette ends all but a vanishing fraction of paths long before this
# (Mitsuba's unbounded -1 becomes 64 here); a larger bound only turns a typo into a hang.
MAX_PATH_DEPTH = 1024
# Manifold-walk trials per shading point (biased SMS's M, reuse's M): the paper uses 1..32; more
# than this is hours per frame, not a setting.
MAX_TRIALS = 1 << 16
# Newton iterations of one walk: the reference uses 20 and converges within about 10.
MAX_NEWTON_ITERATIONS = 1000
# Phase-1 samples per pixel of method reuse (the paper: 1 or 2); each sizes the request buffers.
MAX_PHASE1_SPP = 1024
# Reuse range side in pixels (the paper: 2..8); every pixel gathers size^2 pixels' records.
MAX_REUSE_SIZE = 64
# Emitted radiance, intensity or irradiance above this is refused: the paper's lights are 1e5,
# and float32 path weights (emission x BSDF x geometry / density) need the remaining headroom.
MAX_EMISSION = 1e20
# Scene coordinates (vertices, centres, radii, light and camera positions) above this magnitude
# are refused: the kernels work in float32, whose squared lengths overflow near 1.8e19, and
# ray offsets scaled to such magnitudes leave no precision for the geometry anyway.
MAX_COORDINATE = 1e15

FOV_AXES = ("x", "y", "smaller", "larger", "diagonal")
RFILTERS = ("box", "gaussian")
CONSTRAINTS = ("angle", "halfvector")
OUTLIER_MODES = ("none", "reweight")
MISSING_TEXTURE_MODES = ("error", "gray")
# What a missing colour texture becomes with missing_textures='gray'.
MISSING_TEXTURE_GRAY = 0.5


def one_line(text: str) -> str:
    """`text` with newlines and other unprintable characters escaped: messages quote what a
    file holds (keys, values, names), and an error message must stay one line."""
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)


@dataclass
class LoadContext:
    """Per-file state while parsing: the file (for messages), the folder relative paths start
    from, the options that change how referenced files are treated, and collected warnings."""

    file: Path
    allow_outside_paths: bool = False
    missing_textures: str = "error"
    warnings: list[str] = field(default_factory=list)

    @property
    def base_dir(self) -> Path:
        return self.file.parent

    def where(self, line: int | None = None) -> str:
        return f"{self.file}:{line}" if line else str(self.file)

    def error(self, line: int | None, message: str) -> InputError:
        return InputError(one_line(f"{self.where(line)}: {message}"))

    def resolve(self, name: str, what: str, line: int | None) -> Path:
        """A file the scene refers to, relative to the scene's folder. Paths that leave the
        folder (absolute, or climbing out with ..) are refused unless allow_outside_paths: a
        scene file from elsewhere should not make the renderer read arbitrary files."""
        if not name:
            raise self.error(line, f"{what}: empty file name")
        p = Path(name).expanduser()
        full = Path(os.path.normpath(p if p.is_absolute() else self.base_dir / p))
        base = Path(os.path.normpath(self.base_dir.absolute()))
        if not self.allow_outside_paths:
            try:
                Path(os.path.normpath(full.absolute())).relative_to(base)
            except ValueError:
                raise self.error(
                    line, f"{what} '{name}' lies outside the scene's folder {base} (allow it with --allow-outside-paths, or allow_outside_paths=True in the API)"
                ) from None
        return full

    def existing_file(self, name: str, what: str, line: int | None) -> Path:
        full = self.resolve(name, what, line)
        if not full.is_file():
            raise self.error(line, f"{what} '{name}' not found (looked for {full})")
        return full

    def image_file(self, name: str, what: str, line: int | None) -> Path:
        """An existing image file, its size within MAX_IMAGE_SIDE (see check_image)."""
        full = self.existing_file(name, what, line)
        self.check_image(full, name, what, line)
        return full

    def check_image(self, full: Path, name: str, what: str, line: int | None) -> None:
        """Refuses an image whose header claims more than MAX_IMAGE_SIDE pixels per side, before
        any pixel is read. A file without a readable header is left to the reader of its
        pixels, which reports it when the scene is rendered."""
        # OpenImageIO is a large native library: loaded only once a scene names an image.
        import OpenImageIO as oiio

        inp = oiio.ImageInput.open(str(full))
        if inp is None:
            oiio.geterror()  # clears OIIO's error state for the later reader
            return
        try:
            spec = inp.spec()
            w, h = int(spec.width), int(spec.height)
        finally:
            inp.close()
        if min(w, h) < 1 or max(w, h) > MAX_IMAGE_SIDE:
            raise self.error(line, f"{what} '{name}': {w}x{h} pixels, beyond the limit of {MAX_IMAGE_SIDE} pixels per side")

    def texture_file(self, name: str, what: str, line: int | None) -> Path | None:
        """Resolved path of a colour texture, or None when it is missing and missing textures
        are replaced by gray (with a warning)."""
        full = self.resolve(name, what, line)
        if full.is_file():
            self.check_image(full, name, what, line)
            return full
        if self.missing_textures == "gray":
            self.warnings.append(
                f"{self.where(line)}: {what} '{name}' not found: using constant gray {MISSING_TEXTURE_GRAY} (textures.missing=gray)"
            )
            return None
        raise self.error(line, f"{what} '{name}' not found (looked for {full}; load with textures.missing=gray to use gray)")


def role_flags(single: bool | None, multi: bool | None) -> tuple[bool | None, bool | None]:
    """The model's (role, multi) pair from a file's caustic_*_single / caustic_*_multi flags: the
    role (Shape.caster, Emitter.caustic) holds if either flag does, and `multi` is kept; both
    None when the file gives neither (then causticl.scene.infer decides)."""
    if single is None and multi is None:
        return None, None
    return bool(single) or bool(multi), multi


def gray_texture() -> model.Texture:
    return model.Texture(kind="constant", value=np.full(3, MISSING_TEXTURE_GRAY))


# ---------------------------------------------------------------------------------------------
# Parameter values (`--set KEY=VALUE`, [render]/[sms]/... tables): types, ranges, choices

PARAM_SECTIONS = {"render": "render", "sms": "sms", "reuse": "reuse", "camera": "camera"}
_TRUE = ("true", "1", "yes", "on")
_FALSE = ("false", "0", "no", "off")


def _is_pow2(n: int) -> bool:
    return n >= 1 and (n & (n - 1)) == 0


# key -> (predicate on the converted value, what is required); None values skip the check.
_CHECKS = {
    "render.method": (lambda v: v in METHODS, f"one of {', '.join(METHODS)}"),
    "render.spp": (lambda v: 1 <= v <= MAX_SPP, f"a positive integer up to the limit of {MAX_SPP}"),
    "render.time": (lambda v: v > 0 and math.isfinite(v), "a positive number of seconds"),
    "render.max_depth": (lambda v: 1 <= v <= MAX_PATH_DEPTH, f"at least 1 and at most the limit of {MAX_PATH_DEPTH}"),
    "render.rr_depth": (lambda v: 1 <= v <= MAX_PATH_DEPTH, f"at least 1 and at most the limit of {MAX_PATH_DEPTH}"),
    "render.seed": (lambda v: 0 <= v <= UINT32_MAX, f"non-negative and at most {UINT32_MAX}"),
    "render.outliers": (lambda v: v in OUTLIER_MODES, f"one of {', '.join(OUTLIER_MODES)}"),
    "render.outlier_min": (lambda v: v > 0 and math.isfinite(v), "a positive number"),
    "render.outlier_base": (lambda v: v > 1 and math.isfinite(v), "a number above 1"),
    "sms.trials": (lambda v: 1 <= v <= MAX_TRIALS, f"a positive integer up to the limit of {MAX_TRIALS}"),
    "sms.max_trials": (lambda v: 1 <= v <= INT32_MAX, f"a positive integer up to {INT32_MAX}"),
    "sms.max_iterations": (lambda v: 1 <= v <= MAX_NEWTON_ITERATIONS, f"a positive integer up to the limit of {MAX_NEWTON_ITERATIONS}"),
    "sms.solver_threshold": (lambda v: v > 0 and math.isfinite(v), "a positive number"),
    "sms.uniqueness_threshold": (lambda v: v > 0 and math.isfinite(v), "a positive number"),
    "sms.constraint": (lambda v: v in CONSTRAINTS, f"one of {', '.join(CONSTRAINTS)}"),
    "sms.max_chain": (lambda v: 1 <= v <= INT32_MAX, "a positive integer"),
    "reuse.phase1_spp": (lambda v: 1 <= v <= MAX_PHASE1_SPP, f"a positive integer up to the limit of {MAX_PHASE1_SPP}"),
    "reuse.size": (lambda v: _is_pow2(v) and v <= MAX_REUSE_SIZE, f"a power of two up to the limit of {MAX_REUSE_SIZE}"),
    "reuse.trials": (lambda v: 1 <= v <= MAX_TRIALS, f"a positive integer up to the limit of {MAX_TRIALS}"),
    "reuse.dedup_threshold": (lambda v: v > 0 and math.isfinite(v), "a positive number"),
    "reuse.temporal_phase1_spp": (lambda v: 1 <= v <= MAX_PHASE1_SPP, f"a positive integer up to the limit of {MAX_PHASE1_SPP}"),
    "reuse.max_age": (lambda v: 0 <= v <= INT32_MAX, f"non-negative and at most {INT32_MAX}"),
    "reuse.max_iterations": (lambda v: 1 <= v <= MAX_NEWTON_ITERATIONS, f"a positive integer up to the limit of {MAX_NEWTON_ITERATIONS}"),
    "camera.fov": (lambda v: 0 < v < 180, "between 0 and 180 degrees"),
    "camera.fov_axis": (lambda v: v in FOV_AXES, f"one of {', '.join(FOV_AXES)}"),
    "camera.near_clip": (lambda v: v > 0 and math.isfinite(v), "a positive number"),
    "camera.far_clip": (lambda v: v > 0, "a positive number"),
    "camera.width": (lambda v: 1 <= v <= MAX_FILM_SIDE, f"between 1 and {MAX_FILM_SIDE} pixels"),
    "camera.height": (lambda v: 1 <= v <= MAX_FILM_SIDE, f"between 1 and {MAX_FILM_SIDE} pixels"),
    "camera.rfilter": (lambda v: v in RFILTERS, f"one of {', '.join(RFILTERS)}"),
    "camera.filter_stddev": (lambda v: v > 0 and math.isfinite(v), "a positive number"),
}

# Overridable fields: the plain scalars of these dataclasses (no arrays, no matrices).
_SCALAR_TYPES = {"int", "float", "str", "bool"}


def field_types(obj) -> dict[str, tuple[str, bool]]:
    out = {}
    for f in dataclasses.fields(obj):
        parts = [p.strip() for p in str(f.type).split("|")]
        optional = "None" in parts
        base = [p for p in parts if p != "None"]
        if len(base) == 1 and base[0] in _SCALAR_TYPES:
            out[f.name] = (base[0], optional)
    return out


TYPE_WORDS = {"int": "an integer", "float": "a number", "bool": "true or false", "str": "a string"}


def convert(key: str, value, typ: str, optional: bool):
    """`value` (text from the command line, or a Python value) as the field type `typ`."""
    bad = InputError(f"{key}={value!r}: expected {'none or ' if optional else ''}{TYPE_WORDS[typ]}")
    if value is None or (isinstance(value, str) and value.strip().lower() in ("none", "auto") and optional):
        if optional:
            return None
        raise bad
    if typ == "bool":
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.strip().lower() in _TRUE + _FALSE:
            return value.strip().lower() in _TRUE
        raise bad
    if typ == "int":
        if isinstance(value, bool):
            raise bad
        if isinstance(value, (int, np.integer)):
            return int(value)
        try:
            f = float(value)
        except (TypeError, ValueError):
            raise bad from None
        if not (math.isfinite(f) and f == int(f)):
            raise bad
        return int(f)
    if typ == "float":
        if isinstance(value, bool):
            raise bad
        try:
            f = float(value)
        except (TypeError, ValueError):
            raise bad from None
        if math.isnan(f):
            raise bad
        return f
    if not isinstance(value, str):
        raise bad
    return value.strip()


def check_params(scene: model.Scene, keys=None) -> None:
    """Range and choice checks of the overridable parameters (all, or the given keys)."""
    for key, (pred, need) in _CHECKS.items():
        if keys is not None and key not in keys:
            continue
        section, name = key.split(".", 1)
        value = getattr(getattr(scene, PARAM_SECTIONS[section]), name)
        if value is not None and not pred(value):
            raise InputError(f"{key}={value!r}: must be {need}")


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
        if m.kind == "diffuse":
            t = m.reflectance
            if t.kind == "constant":
                _check_albedo(where, f"{label} reflectance", t.value)
            elif t.kind in ("checker", "tiles"):
                _check_albedo(where, f"{label} reflectance color0", t.color0)
                _check_albedo(where, f"{label} reflectance color1", t.color1)
        else:
            _check_albedo(where, f"{label} specular_reflectance", m.specular_reflectance)
            if m.is_dielectric:
                _check_albedo(where, f"{label} specular_transmittance", m.specular_transmittance)
    for i, e in enumerate(scene.emitters):
        value = {"point": e.intensity, "directional": e.irradiance}.get(e.kind, e.radiance)
        v = np.asarray(value, dtype=np.float64)
        if not np.all((v >= 0.0) & (v <= MAX_EMISSION)):
            word = {"point": "intensity", "directional": "irradiance"}.get(e.kind, "radiance")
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
        if e.kind == "point":
            _check_magnitude(where, f"emitter {e.name or i} position", e.position)


def validate_scene(scene: model.Scene, where: str) -> None:
    if not scene.emitters:
        raise InputError(f"{where}: the scene has no light (give a shape an area emitter, or add a point, directional or constant emitter)")
    cam = scene.camera
    check_film(where, cam.width, cam.height)
    check_crop(where, cam)
    if cam.fov_axis not in FOV_AXES:
        raise InputError(f"{where}: camera fov_axis '{cam.fov_axis}' must be one of {', '.join(FOV_AXES)}")
    if not np.isfinite(cam.to_world).all() or abs(np.linalg.det(cam.to_world[:3, :3])) == 0.0:
        raise InputError(f"{where}: camera to_world is singular or not finite")
    for i, s in enumerate(scene.shapes):
        if not 0 <= s.material < len(scene.materials):
            raise InputError(f"{where}: shape {s.name or i} refers to material {s.material}, which does not exist")
    check_magnitudes(scene, where)
    check_colors(scene, where)
    try:
        check_params(scene)
    except InputError as e:
        raise InputError(f"{where}: {e}") from None
