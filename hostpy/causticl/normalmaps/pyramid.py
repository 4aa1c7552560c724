"""The slope pyramid of a normal map with its LEAN moments, and its float64 host lookup.

Conventions shared with kernels/scene/normalmap.h:
- Texel (x, y) sits at uv = ((x + 0.5) / w, (y + 0.5) / h); y counts rows as stored in the file
  (the first scanline is at v near 0), as the reference's lookup.
- Bilinear lookup with pos = uv * res - 0.5 clamped to [0, res - 1] (clamp to edge, no wrap).
- `tiles`: uv <- frac(uv * tiles) before the lookup; derivatives scaled by tiles.
- Pyramid: level l is max(1, w >> l) by max(1, h >> l) down to 1x1; each level is the exact box
  filter of the one above (an output texel averages the input area it covers, fractional texels
  weighted by coverage), so odd sizes lose nothing and the 1x1 level is the exact mean.
- smoothing in [0, 1] selects level smoothing * (levels - 1), blending the two nearest levels
  linearly; smoothing 1 is the 1x1 mean level.
"""

from __future__ import annotations

import os
import warnings
from dataclasses import dataclass, field, replace

import numpy as np

from causticl.errors import InputError
from causticl.normalmaps.convert import LEAN_VARIANCE_FLOOR, NM_MAX_LEVELS, normals_to_slopes, read_normal_image, slopes_to_normals


def level_sizes(width: int, height: int) -> list[tuple[int, int]]:
    """(w, h) of every level: max(1, w >> l) by max(1, h >> l), l = 0 .. bit_length(max(w, h)) - 1."""
    levels = max(width, height).bit_length()
    return [(max(1, width >> lv), max(1, height >> lv)) for lv in range(levels)]


def _box_taps(n_in: int, n_out: int) -> tuple[np.ndarray, np.ndarray]:
    """Input indices and weights of the exact box filter from n_in to n_out samples along one axis.

    Output i averages the input interval [i r, (i + 1) r), r = n_in / n_out, each input texel
    weighted by the length of its overlap with that interval.
    """
    r = n_in / n_out
    start = np.arange(n_out, dtype=np.float64) * r
    end = np.arange(1, n_out + 1, dtype=np.float64) * r
    first = np.floor(start).astype(np.int64)
    taps = int(np.ceil(r)) + 1
    idx = first[:, None] + np.arange(taps)[None, :]
    w = np.clip(np.minimum(end[:, None], idx + 1) - np.maximum(start[:, None], idx), 0.0, None) / r
    return np.minimum(idx, n_in - 1), w


def _box_axis(a: np.ndarray, n_out: int, axis: int) -> np.ndarray:
    n_in = a.shape[axis]
    if n_in == n_out:
        return a
    idx, w = _box_taps(n_in, n_out)
    shape = [1] * a.ndim
    shape[axis] = n_out
    out = np.zeros(a.shape[:axis] + (n_out,) + a.shape[axis + 1 :], np.float64)
    for k in range(idx.shape[1]):
        out += np.take(a, idx[:, k], axis=axis) * w[:, k].reshape(shape)
    return out


def box_downsample(a: np.ndarray, width: int, height: int) -> np.ndarray:
    """Exact box filter of an (H, W, C) array to (height, width, C), separably."""
    return _box_axis(_box_axis(np.asarray(a, np.float64), width, 1), height, 0)


@dataclass(frozen=True)
class SlopePyramid:
    """slopes[l]: (h_l, w_l, 2) float64 mean slopes; moments[l]: (h_l, w_l, 3) E[x^2], E[xy], E[y^2]."""

    slopes: tuple[np.ndarray, ...]
    moments: tuple[np.ndarray, ...]

    @property
    def levels(self) -> int:
        return len(self.slopes)

    @property
    def width(self) -> int:
        return self.slopes[0].shape[1]

    @property
    def height(self) -> int:
        return self.slopes[0].shape[0]


def build_pyramid(slopes: np.ndarray) -> SlopePyramid:
    s = np.asarray(slopes, np.float64)
    h, w = s.shape[:2]
    if max(w, h) >= 1 << NM_MAX_LEVELS:
        raise InputError(f"normal map of {w}x{h} texels: sides must stay below {1 << NM_MAX_LEVELS}")
    m = np.stack([s[..., 0] ** 2, s[..., 0] * s[..., 1], s[..., 1] ** 2], axis=-1)
    both = np.concatenate([s, m], axis=-1)
    levels = [both]
    for lw, lh in level_sizes(w, h)[1:]:
        levels.append(box_downsample(levels[-1], lw, lh))
    return SlopePyramid(tuple(lv[..., :2] for lv in levels), tuple(lv[..., 2:] for lv in levels))


# ---------------------------------------------------------------------------------------------
# Host lookup (float64 twin of nm_slope / nm_lean, for host-side references)


def _bilinear(grid: np.ndarray, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Texel-centre bilinear lookup, clamp to edge: values (N, C) and d/du, d/dv (N, C)."""
    h, w = grid.shape[:2]
    out = []
    for coord, res in ((uv[:, 0], w), (uv[:, 1], h)):
        pos = coord * res - 0.5
        dpos = np.where((pos > 0.0) & (pos < res - 1), float(res), 0.0)
        pos = np.clip(pos, 0.0, res - 1)
        i0 = np.floor(pos).astype(np.int64)
        out.append((i0, np.minimum(i0 + 1, res - 1), (pos - i0)[:, None], dpos[:, None]))
    (x0, x1, fx, gx), (y0, y1, fy, gy) = out
    v00, v10, v01, v11 = grid[y0, x0], grid[y0, x1], grid[y1, x0], grid[y1, x1]
    top = v00 + (v10 - v00) * fx
    bot = v01 + (v11 - v01) * fx
    d_du = ((v10 - v00) * (1.0 - fy) + (v11 - v01) * fy) * gx
    return top + (bot - top) * fy, d_du, (bot - top) * gy


@dataclass
class LoadedNormalMap:
    """A normal map ready for the device: level-0 normals, slope pyramid, tiling."""

    normals: np.ndarray  # (H, W, 3) float32 unit normals, z up
    pyramid: SlopePyramid
    tiles: float = 1.0
    name: str = ""
    warnings: list[str] = field(default_factory=list)

    @property
    def width(self) -> int:
        return self.pyramid.width

    @property
    def height(self) -> int:
        return self.pyramid.height

    @property
    def levels(self) -> int:
        return self.pyramid.levels

    def with_tiles(self, tiles: float) -> "LoadedNormalMap":
        """The same texels (shared, packed once) with another tiling."""
        return replace(self, tiles=float(tiles))

    def blend_levels(self, smoothing: float) -> tuple[int, int, float]:
        level = min(max(float(smoothing), 0.0), 1.0) * (self.levels - 1)
        l0 = int(np.floor(level))
        return l0, min(l0 + 1, self.levels - 1), level - l0

    def _tiled(self, uv) -> np.ndarray:
        t = np.asarray(uv, np.float64).reshape(-1, 2) * self.tiles
        return t - np.floor(t)

    def slope(self, uv, smoothing: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Slopes (N, 2) at uv (N, 2) and their derivatives d/du, d/dv (N, 2), as nm_slope."""
        t = self._tiled(uv)
        l0, l1, f = self.blend_levels(smoothing)
        s, du, dv = _bilinear(self.pyramid.slopes[l0], t)
        if f > 0.0:
            s1, du1, dv1 = _bilinear(self.pyramid.slopes[l1], t)
            s, du, dv = s + (s1 - s) * f, du + (du1 - du) * f, dv + (dv1 - dv) * f
        return s, du * self.tiles, dv * self.tiles

    def lean(self, smoothing: float = 1.0, uv=(0.5, 0.5)) -> tuple[np.ndarray, np.ndarray]:
        """Mean slope (N, 2) and slope covariance (N, 2, 2) at uv, as nm_lean (N = 1 for one uv)."""
        t = self._tiled(uv)
        l0, l1, f = self.blend_levels(smoothing)
        mu, _, _ = _bilinear(self.pyramid.slopes[l0], t)
        e, _, _ = _bilinear(self.pyramid.moments[l0], t)
        if f > 0.0:
            mu1, _, _ = _bilinear(self.pyramid.slopes[l1], t)
            e1, _, _ = _bilinear(self.pyramid.moments[l1], t)
            mu, e = mu + (mu1 - mu) * f, e + (e1 - e) * f
        sxx = np.maximum(e[:, 0] - mu[:, 0] ** 2, LEAN_VARIANCE_FLOOR)
        syy = np.maximum(e[:, 2] - mu[:, 1] ** 2, LEAN_VARIANCE_FLOOR)
        lim = np.sqrt(sxx * syy)
        sxy = np.clip(e[:, 1] - mu[:, 0] * mu[:, 1], -lim, lim)
        sigma = np.stack([np.stack([sxx, sxy], -1), np.stack([sxy, syy], -1)], -2)
        return mu, sigma



# ---------------------------------------------------------------------------------------------
# Loading


def _warned(fn, *args):
    """Runs fn, passing its warnings on and also returning their texts (for Scene.warnings)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = fn(*args)
    for w in caught:
        warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    return result, [str(w.message) for w in caught]


def normalmap_from_normals(normals: np.ndarray, tiles: float = 1.0, name: str = "") -> LoadedNormalMap:
    """A LoadedNormalMap from (H, W, 3) normals, z up (any size; normalized here)."""
    slopes, msgs = _warned(normals_to_slopes, normals, name or "normal map")
    return LoadedNormalMap(slopes_to_normals(slopes), build_pyramid(slopes), float(tiles), name, msgs)


def load_normalmap(path: str | os.PathLike, tiles: float = 1.0) -> LoadedNormalMap:
    """Loads an EXR (float) or PNG/JPEG (8-bit, warns) normal map of any size.

    Warnings are issued (NormalMapPrecisionWarning, NormalMapTexelWarning) and their texts kept
    in the result's `warnings`.
    """
    normals, msgs = _warned(read_normal_image, path)
    nm = normalmap_from_normals(normals, tiles, str(path))
    nm.warnings[:0] = msgs
    return nm
