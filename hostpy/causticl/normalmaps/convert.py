"""Normal maps of the specular casters: loading, slope pyramid with LEAN moments, device packing.

A map is a tangent-space normal map with z up, stored in files as rgb = 0.5 (n + 1) (the
reference's maps). Internally everything works on slopes (sx, sy) = (-n_x / n_z, -n_y / n_z):
the map normal is (-sx, -sy, 1) in the base shading frame, slopes interpolate and filter
linearly, and their first and second moments (E[x^2], E[xy], E[y^2]) give the LEAN slope
Gaussian of any pyramid level (notes 1.6).

Conventions shared with kernels/normalmap.h:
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
from pathlib import Path

import numpy as np

from causticl.errors import InputError
from causticl.opencl import structs

# Levels the device struct can describe (kernels/normalmap.h NM_MAX_LEVELS): sides below 65536.
NM_MAX_LEVELS = 16
# Smallest slope variance lean() returns (kernels/normalmap.h NM_LEAN_VARIANCE_FLOOR): the
# reference's base roughness 1e-4 as a variance; keeps the stage-1 Gaussian sampling finite.
LEAN_VARIANCE_FLOOR = 5e-9
# Texel normals with n_z below this (grazing or pointing below the surface: broken texels) are
# read as if n_z were this, i.e. slopes up to 100 keep their direction instead of blowing up.
NORMAL_Z_MIN = 1e-2
# Shorter decoded normals than this (e.g. rgb = 0.5 everywhere) carry no direction: read as flat.
NORMAL_MIN_LENGTH = 1e-3

_NORMALMAP_INFO_FIELDS = [
    ("int4", "level_offset0"),
    ("int4", "level_offset1"),
    ("int4", "level_offset2"),
    ("int4", "level_offset3"),
    ("int", "width"),
    ("int", "height"),
    ("int", "levels"),
    ("float", "tiles"),
]
NORMALMAP_INFO = structs.register("NormalMapInfo", _NORMALMAP_INFO_FIELDS, "scene/normalmap.h")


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


# ---------------------------------------------------------------------------------------------
# Pyramid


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


def normalmap_from_model(nm, base_dir: str | os.PathLike | None = None) -> LoadedNormalMap:
    """From the scene model's NormalMap: `data` if set, else `filename` (relative to base_dir),
    else the `procedural` recipe (causticl.normalmaps.procedural.normalmap_from_recipe)."""
    if nm.data is not None:
        return normalmap_from_normals(nm.data, nm.tiles, nm.filename or "normal map data")
    if nm.filename:
        p = Path(nm.filename)
        if base_dir is not None and not p.is_absolute():
            p = Path(base_dir) / p
        return load_normalmap(p, nm.tiles)
    if nm.procedural is not None:
        from causticl.normalmaps.procedural import normalmap_from_recipe

        return normalmap_from_normals(normalmap_from_recipe(nm.procedural), nm.tiles, "procedural normal map")
    raise InputError("normal map without data, filename or procedural recipe")


# ---------------------------------------------------------------------------------------------
# Device packing


def pack_normalmaps(maps: list[LoadedNormalMap]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(infos, texels, moments) for kernels/normalmap.h.

    infos: NormalMapInfo per map, in the order given (the materials' normalmap index).
    texels: (T, 4) float32: (sx, sy) of each texel and of its right neighbour (clamped).
    moments: (T, 4) float32: (E[x^2], E[xy], E[y^2], 0), parallel to texels.
    Maps sharing one pyramid (LoadedNormalMap.with_tiles) share their texels.
    """
    infos = structs.zeros("NormalMapInfo", len(maps))
    texel_parts, moment_parts = [], []
    placed: dict[int, list[int]] = {}
    total = 0
    for i, m in enumerate(maps):
        pyr = m.pyramid
        offsets = placed.get(id(pyr))
        if offsets is None:
            offsets = []
            for s, e in zip(pyr.slopes, pyr.moments):
                h, w = s.shape[:2]
                t = np.empty((h, w, 4), np.float32)
                t[..., :2] = s
                t[:, :-1, 2:] = s[:, 1:]
                t[:, -1, 2:] = s[:, -1]
                mo = np.zeros((h, w, 4), np.float32)
                mo[..., :3] = e
                offsets.append(total)
                texel_parts.append(t.reshape(-1, 4))
                moment_parts.append(mo.reshape(-1, 4))
                total += h * w
            if total >= 2**31:
                raise InputError("normal maps exceed 2^31 texels in all")
            placed[id(pyr)] = offsets
        padded = np.zeros(NM_MAX_LEVELS, np.int32)
        padded[: len(offsets)] = offsets
        for q in range(4):
            infos[i][f"level_offset{q}"] = padded[4 * q : 4 * q + 4]
        infos[i]["width"] = pyr.width
        infos[i]["height"] = pyr.height
        infos[i]["levels"] = pyr.levels
        infos[i]["tiles"] = m.tiles
    if texel_parts:
        return infos, np.concatenate(texel_parts), np.concatenate(moment_parts)
    return infos, np.zeros((0, 4), np.float32), np.zeros((0, 4), np.float32)


# ---------------------------------------------------------------------------------------------
# A scene's normal maps


def _source_key(nm, base_dir) -> tuple:
    if nm.data is not None:
        return ("data", id(nm.data))
    if nm.filename:
        p = Path(nm.filename)
        if base_dir is not None and not p.is_absolute():
            p = Path(base_dir) / p
        return ("file", str(p.resolve()))
    return ("recipe", repr(sorted((nm.procedural or {}).items())))


def blur_radii(scene, frame: int) -> dict[int, float]:
    """Material index -> blur radius (texels) of its normal map at `frame`, from the blur keys.

    A key's radius is blur_start + blur_per_frame * frame (at least 0); several keys on one map
    combine as Gaussian blurs do, sqrt(sum of squares).
    """
    sq: dict[int, float] = {}
    for key in scene.animation:
        if key.kind == "blur" and key.target.startswith("normalmap:"):
            i = int(key.target.partition(":")[2])
            r = max(0.0, key.blur_start + key.blur_per_frame * frame)
            sq[i] = sq.get(i, 0.0) + r * r
    return {i: float(np.sqrt(v)) for i, v in sq.items() if v > 0.0}


def scene_normalmaps(scene, frame: int = 0, cache: dict | None = None):
    """(infos, texels, moments, index) for the materials of `scene` that carry a normal map.

    index maps a material's position in scene.materials to its row of infos. Materials with the
    same source (file, data array or recipe) share one pyramid whatever their tiles. Blur keys of
    the animation are applied for `frame` (procedural tileable maps blur with wrap-around).
    cache: a dict kept by the caller across frames of a sequence, so files load once.
    Warnings of loading (8-bit files, broken texels) are added to scene.warnings.
    """
    from causticl.normalmaps.procedural import blur_normalmap

    cache = {} if cache is None else cache
    base_dir = scene.path.parent if getattr(scene, "path", None) else None
    radii = blur_radii(scene, frame)
    maps: list[LoadedNormalMap] = []
    index: dict[int, int] = {}

    def note(msg: str) -> None:
        if msg not in scene.warnings:
            scene.warnings.append(msg)

    for i, mat in enumerate(scene.materials):
        nm = mat.normalmap
        if nm is None:
            continue
        if not getattr(nm, "use_slopes", True):
            msg = f"material '{mat.name or i}': normal map use_slopes = false is not supported; its slopes are interpolated"
            warnings.warn(msg, stacklevel=2)
            note(msg)
        key = _source_key(nm, base_dir)
        rest = cache.get(key)
        if rest is None:
            rest = cache[key] = normalmap_from_model(nm, base_dir)
        for msg in rest.warnings:
            note(msg)
        loaded = rest
        if i in radii:
            wrap = bool(nm.data is None and not nm.filename and (nm.procedural or {}).get("tileable", False))
            loaded = normalmap_from_normals(blur_normalmap(rest.normals, radii[i], wrap=wrap), name=rest.name)
        index[i] = len(maps)
        maps.append(loaded.with_tiles(nm.tiles))
    infos, texels, moments = pack_normalmaps(maps)
    return infos, texels, moments, index
