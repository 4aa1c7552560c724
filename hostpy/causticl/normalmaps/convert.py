"""Normal maps as slopes: decoding normal images, normals <-> slopes, and the numeric limits.

A map is a tangent-space normal map with z up, stored in files as rgb = 0.5 (n + 1) (the
reference's maps). Internally everything works on slopes (sx, sy) = (-n_x / n_z, -n_y / n_z):
the map normal is (-sx, -sy, 1) in the base shading frame, slopes interpolate and filter
linearly, and their first and second moments (E[x^2], E[xy], E[y^2]) give the LEAN slope
Gaussian of any pyramid level (Olano and Baker, "LEAN Mapping", 2010); normalmaps/pyramid.py
builds the levels, upload/normalmaps.py packs them for kernels/scene/normalmap.h.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path

import numpy as np

from causticl.errors import InputError

# Levels the device struct can describe (kernels/scene/normalmap.h NM_MAX_LEVELS): sides below 65536.
NM_MAX_LEVELS = 16
# Smallest slope variance lean() returns (kernels/scene/normalmap.h NM_LEAN_VARIANCE_FLOOR): the
# reference's base roughness 1e-4 as a variance; keeps the stage-1 Gaussian sampling finite.
LEAN_VARIANCE_FLOOR = 5e-9
# Texel normals with n_z below this (grazing or pointing below the surface: broken texels) are
# read as if n_z were this, i.e. slopes up to 100 keep their direction instead of blowing up.
NORMAL_Z_MIN = 1e-2
# Shorter decoded normals than this (e.g. rgb = 0.5 everywhere) carry no direction: read as flat.
NORMAL_MIN_LENGTH = 1e-3


class NormalMapPrecisionWarning(UserWarning):
    """An 8-bit normal map: its slope quantization is too coarse for manifold-walk derivatives."""


class NormalMapTexelWarning(UserWarning):
    """Texels that decode to no usable normal were replaced (see NORMAL_Z_MIN, NORMAL_MIN_LENGTH)."""


# ---------------------------------------------------------------------------------------------
# Normals <-> slopes


def normals_to_slopes(normals: np.ndarray, name: str = "normal map") -> np.ndarray:
    """(H, W, 3) normals, z up (need not be unit) -> (H, W, 2) float64 slopes (-n_x/n_z, -n_y/n_z)."""
    n = np.asarray(normals, dtype=np.float64)
    if n.ndim != 3 or n.shape[2] != 3 or n.shape[0] < 1 or n.shape[1] < 1:
        raise InputError(f"{name}: expected normals of shape (H, W, 3), got {n.shape}")
    length = np.linalg.norm(n, axis=2)
    bad = ~np.isfinite(length) | (length < NORMAL_MIN_LENGTH)
    nz = np.where(bad, 1.0, n[..., 2])
    tilted = ~bad & (nz < NORMAL_Z_MIN * length)
    nz = np.where(tilted, NORMAL_Z_MIN * length, nz)
    slopes = np.empty(n.shape[:2] + (2,), np.float64)
    slopes[..., 0] = np.where(bad, 0.0, -n[..., 0] / nz)
    slopes[..., 1] = np.where(bad, 0.0, -n[..., 1] / nz)
    if bad.any() or tilted.any():
        warnings.warn(
            f"{name}: {int(bad.sum())} texels without a direction read as flat, {int(tilted.sum())} texels "
            f"tilted beyond the tangent plane clamped to n_z = {NORMAL_Z_MIN}",
            NormalMapTexelWarning,
            stacklevel=2,
        )
    return slopes


def slopes_to_normals(slopes: np.ndarray) -> np.ndarray:
    """(H, W, 2) slopes -> (H, W, 3) float32 unit normals normalize(-sx, -sy, 1)."""
    s = np.asarray(slopes, dtype=np.float64)
    m = np.stack([-s[..., 0], -s[..., 1], np.ones(s.shape[:-1])], axis=-1)
    return (m / np.linalg.norm(m, axis=-1, keepdims=True)).astype(np.float32)



def read_normal_image(path: str | os.PathLike) -> np.ndarray:
    """Reads an RGB(A) normal-map image (EXR, PNG, JPEG ...) -> (H, W, 3) float32 decoded normals.

    rgb = 0.5 (n + 1) is decoded to 2 rgb - 1 (not normalized here). 8-bit files warn with
    NormalMapPrecisionWarning: 256 levels per channel give slope steps of about 0.008, as large
    as the per-texel slope change of the reference maps, so walk derivatives would be noise.
    """
    p = Path(path)
    if not p.is_file():
        raise InputError(f"normal map file not found: {p}")
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(str(p))
    if inp is None:
        raise InputError(f"normal map {p}: cannot read ({oiio.geterror()})")
    try:
        spec = inp.spec()
        if spec.nchannels < 3:
            raise InputError(f"normal map {p}: needs 3 channels (RGB), the file has {spec.nchannels}")
        data = inp.read_image(0, 0, 0, 3, "float")
        if data is None:
            raise InputError(f"normal map {p}: cannot read pixels ({inp.geterror()})")
        bits = spec.format.size() * 8
    finally:
        inp.close()
    if bits <= 8:
        warnings.warn(
            f"normal map {p} has 8 bits per channel: too coarse for manifold-walk derivatives; use a float EXR",
            NormalMapPrecisionWarning,
            stacklevel=2,
        )
    rgb = np.asarray(data, np.float32).reshape(spec.height, spec.width, 3)
    return 2.0 * rgb - 1.0
