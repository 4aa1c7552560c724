"""Mitsuba 3's envmap emitter in the scene model: its image, read when the scene is loaded (a
missing or unreadable file is the loader's one-line error naming the file and line, not a
failure at render time), and the checks of its fields that the loaders and the Python API share.

The lat-long convention, the sampling and the device tables are kernels/scene/envmap.h's and
upload/envmap.py's.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from causticl.errors import InputError
from causticl.imageio import LINEAR_IMAGE_SUFFIXES, read_image, srgb_decode
from causticl.scene.limits import MAX_EMISSION, MAX_IMAGE_SIDE, one_line

# Largest |R^T R - I| of an envmap's to_world rotation: a rotation written out as a matrix of
# 6-decimal numbers is orthonormal to about 1e-6; a scale or a shear is off by far more.
ROTATION_TOLERANCE = 1e-5

# The kinds of environment emitter; a scene holds at most one (Mitsuba 3's rule).
ENVIRONMENT_KINDS = ("constant", "envmap")
# Why an environment is never a caustic emitter (docs/architecture.md, "Environment light and SMS").
ENV_NOT_CAUSTIC = "SMS solves chains to points on lights; environment light reaches caustics by path tracing, counted once"


def read_envmap(path) -> np.ndarray:
    """(H, W, 3) float32 linear radiance, as Mitsuba 3 converts an envmap's image: the values of
    EXR, HDR and PFM files as stored, other formats sRGB-decoded; one channel is gray."""
    rgb = read_image(path)
    if Path(path).suffix.lower() not in LINEAR_IMAGE_SUFFIXES:
        rgb = srgb_decode(rgb.astype(np.float64)).astype(np.float32)
    return rgb


def rotation_problem(m) -> str | None:
    """Why a to_world cannot turn an envmap, or None: Mitsuba 3 maps directions by its linear
    part without normalising them, so only a rotation (a reflection too) keeps them unit."""
    try:
        m = np.asarray(m, dtype=np.float64)
    except (TypeError, ValueError):
        return "must be a finite 4x4 transform"
    if m.shape != (4, 4) or not np.all(np.isfinite(m)):
        return "must be a finite 4x4 transform"
    lin = m[:3, :3]
    if not np.abs(lin.T @ lin - np.eye(3)).max() <= ROTATION_TOLERANCE:
        return "must be a rotation (an envmap turns; its translation is ignored, a scale or shear would distort it)"
    return None


def data_problem(data, scale: float) -> str | None:
    """Why an envmap's image cannot be its radiance, or None."""
    try:
        a = np.asarray(data)
    except ValueError:  # ragged nested lists
        return "data must be an (H, W, 3) array of numbers"
    if a.ndim != 3 or a.shape[2] != 3 or a.dtype.kind not in "fiu":
        return f"data must be an (H, W, 3) array of numbers, got shape {a.shape}"
    if min(a.shape[:2]) < 1 or max(a.shape[:2]) > MAX_IMAGE_SIDE:
        return f"{a.shape[1]}x{a.shape[0]} pixels, beyond the limit of {MAX_IMAGE_SIDE} pixels per side"
    lo, hi = float(np.min(a)), float(np.max(a))
    if not (math.isfinite(lo) and math.isfinite(hi)) or lo < 0.0 or hi * scale > MAX_EMISSION:
        return f"radiance values {lo:g}..{hi:g} (scale {scale:g}) must be finite and lie within 0..{MAX_EMISSION:g}"
    return None


def check_envmap(where: str, label: str, e) -> None:
    """The envmap's own fields: scale, to_world, and an image (data, or a file name to read)."""
    s = e.scale
    if isinstance(s, bool) or not isinstance(s, (int, float, np.integer, np.floating)) or not (math.isfinite(s) and s >= 0.0):
        raise InputError(one_line(f"{where}: {label} scale {s!r} must be a finite number >= 0"))
    e.scale = float(s)
    problem = rotation_problem(e.to_world)
    if problem:
        raise InputError(one_line(f"{where}: {label} to_world {problem}"))
    e.to_world = np.asarray(e.to_world, dtype=np.float64)
    if e.filename is not None and not isinstance(e.filename, str):
        raise InputError(one_line(f"{where}: {label} filename must be a string, got {e.filename!r}"))
    if e.data is None:
        if not e.filename:
            raise InputError(f"{where}: {label} has neither data nor a filename")
        return
    problem = data_problem(e.data, e.scale)
    if problem:
        raise InputError(one_line(f"{where}: {label} {problem}"))
    e.data = np.asarray(e.data)


def load_envmap_file(ctx, e, name: str, line: int | None, what: str) -> None:
    """Reads the envmap's file for a loader (a LoadContext `ctx`): e.filename and e.data, or the
    one-line error naming the file and the line."""
    path = ctx.image_file(name, what, line)
    try:
        data = read_envmap(path)
    except InputError as err:
        raise ctx.error(line, f"{what} '{name}': {err}") from None
    problem = data_problem(data, e.scale)
    if problem:
        raise ctx.error(line, f"{what} '{name}': {problem}")
    e.filename, e.data = str(path), data


def envmap_data(e) -> np.ndarray:
    """The envmap's image as float32 (H, W, 3): its data, else its file, read now."""
    if e.data is not None:
        return np.asarray(e.data, dtype=np.float32)
    data = read_envmap(e.filename)
    problem = data_problem(data, e.scale)
    if problem:
        raise InputError(one_line(f"envmap {e.filename}: {problem}"))
    return data
