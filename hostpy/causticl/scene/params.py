"""The overridable parameters (`--set KEY=VALUE`, the [render]/[sms]/[reuse]/[camera] tables):
the typed conversion of a value to its field's type, and the range and choice checks.

Re-exported by scene/checks.py, whose names the loaders and the command line use.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from causticl.errors import InputError
from causticl.scene import model
from causticl.scene.limits import (
    CONSTRAINTS,
    FOV_AXES,
    INT32_MAX,
    MAX_FILM_SIDE,
    MAX_NEWTON_ITERATIONS,
    MAX_PATH_DEPTH,
    MAX_PHASE1_SPP,
    MAX_PT_PATHS,
    MAX_REUSE_RECORDS,
    MAX_REUSE_SIZE,
    MAX_SPP,
    MAX_TRIALS,
    METHODS,
    OUTLIER_MODES,
    RFILTERS,
    SAMPLERS,
    UINT32_MAX,
)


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
    "render.sampler": (lambda v: v in SAMPLERS, f"one of {', '.join(SAMPLERS)}"),
    "render.pt_paths": (lambda v: 1 <= v <= MAX_PT_PATHS, f"a positive integer up to the limit of {MAX_PT_PATHS}"),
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
    "reuse.explore_rate": (lambda v: 0 <= v <= MAX_TRIALS and math.isfinite(v), f"between 0 and the limit of {MAX_TRIALS}"),
    "reuse.max_records": (lambda v: 1 <= v <= MAX_REUSE_RECORDS, f"a positive integer up to the limit of {MAX_REUSE_RECORDS}"),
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
