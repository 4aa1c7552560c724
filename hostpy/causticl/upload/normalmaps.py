"""A scene's normal maps packed for the device (kernels/scene/normalmap.h): one NormalMapInfo per
mapped material, the texels of every pyramid level and their slope moments.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path

import numpy as np

from causticl.errors import InputError
from causticl.normalmaps.convert import NM_MAX_LEVELS
from causticl.normalmaps.procedural import blur_normalmap, normalmap_from_recipe
from causticl.normalmaps.pyramid import LoadedNormalMap, load_normalmap, normalmap_from_normals
from causticl.opencl import structs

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


def normalmap_from_model(nm, base_dir: str | os.PathLike | None = None) -> LoadedNormalMap:
    """From the scene model's NormalMap: `data` if set, else `filename` (relative to base_dir),
    else the `procedural` recipe (normalmaps.procedural.normalmap_from_recipe)."""
    if nm.data is not None:
        return normalmap_from_normals(nm.data, nm.tiles, nm.filename or "normal map data")
    if nm.filename:
        p = Path(nm.filename)
        if base_dir is not None and not p.is_absolute():
            p = Path(base_dir) / p
        return load_normalmap(p, nm.tiles)
    if nm.procedural is not None:
        return normalmap_from_normals(normalmap_from_recipe(nm.procedural), nm.tiles, "procedural normal map")
    raise InputError("normal map without data, filename or procedural recipe")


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
