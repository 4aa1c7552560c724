"""Boxes of the BVH's primitives: exact float32 boxes of the analytic shapes, and box areas."""

from __future__ import annotations

import numpy as np

from causticl.opencl.constants import SHAPE_CYLINDER, SHAPE_DISK, SHAPE_RECTANGLE, SHAPE_SPHERE

# Analytic boxes are padded by this fraction of their largest coordinate: it covers the rounding
# of the float32 parameters and of the intersection routines (a few ulps), so a hit the routine
# reports always lies inside its leaf's box.
BOUNDS_PAD_REL = 2.0**-20


def _round_out(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """float64 box -> the smallest float32 box around it."""
    lo32 = lo.astype(np.float32)
    hi32 = hi.astype(np.float32)
    lo32 = np.where(lo32.astype(np.float64) > lo, np.nextafter(lo32, np.float32(-np.inf)), lo32)
    hi32 = np.where(hi32.astype(np.float64) < hi, np.nextafter(hi32, np.float32(np.inf)), hi32)
    return lo32, hi32


def analytic_bounds(analytic: np.ndarray) -> np.ndarray:
    """(A, 2, 3) float32 boxes (min, max) of AnalyticPrim records, padded by BOUNDS_PAD_REL."""
    a = np.asarray(analytic)
    n = len(a)
    if n == 0:
        return np.zeros((0, 2, 3), np.float32)
    c = a["center"][:, :3].astype(np.float64)
    r = a["center"][:, 3].astype(np.float64)[:, None]
    ax = a["ax"][:, :3].astype(np.float64)
    ay = a["ay"][:, :3].astype(np.float64)
    az = a["az"][:, :3].astype(np.float64)
    length = a["az"][:, 3].astype(np.float64)[:, None]
    kind = a["kind"]
    ext = np.full((n, 3), np.nan)
    lo = np.full((n, 3), np.nan)
    hi = np.full((n, 3), np.nan)
    rect = kind == SHAPE_RECTANGLE
    ext[rect] = np.abs(ax[rect]) + np.abs(ay[rect])
    disk = kind == SHAPE_DISK
    ext[disk] = np.sqrt(ax[disk] ** 2 + ay[disk] ** 2)  # exact box of an ellipse
    sph = kind == SHAPE_SPHERE
    ext[sph] = np.broadcast_to(np.abs(r[sph]), (int(sph.sum()), 3))
    planar_or_sphere = rect | disk | sph
    lo[planar_or_sphere] = c[planar_or_sphere] - ext[planar_or_sphere]
    hi[planar_or_sphere] = c[planar_or_sphere] + ext[planar_or_sphere]
    cyl = kind == SHAPE_CYLINDER
    if cyl.any():
        p0 = c[cyl]
        axis = az[cyl] / np.linalg.norm(az[cyl], axis=1, keepdims=True)
        p1 = p0 + axis * length[cyl]
        rim = np.abs(r[cyl]) * np.sqrt(np.clip(1.0 - axis**2, 0.0, 1.0))
        lo[cyl] = np.minimum(p0, p1) - rim
        hi[cyl] = np.maximum(p0, p1) + rim
    unknown = ~(planar_or_sphere | cyl)
    if unknown.any():
        raise ValueError(f"AnalyticPrim kind {int(kind[unknown][0])} is not a known analytic shape")
    pad = BOUNDS_PAD_REL * np.maximum(np.abs(lo).max(axis=1), np.abs(hi).max(axis=1))[:, None]
    lo32, hi32 = _round_out(lo - pad, hi + pad)
    return np.stack([lo32, hi32], axis=1)


def half_area(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    e = np.maximum(hi.astype(np.float64) - lo.astype(np.float64), 0.0)
    return e[..., 0] * e[..., 1] + e[..., 1] * e[..., 2] + e[..., 2] * e[..., 0]

