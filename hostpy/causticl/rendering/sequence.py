"""Sequences: per-frame scenes from animation keys, rendered one after another on one session, with
temporal reuse carrying the reuse method's path records from each frame into the next
(`causticl sequence`, causticl.commands.sequence, is the command line of it)."""

from __future__ import annotations

import copy
import sys

import numpy as np

from causticl.errors import InputError
from causticl.rendering import engine
from causticl.scene.model import Scene


def _rotation(axis, degrees: float) -> np.ndarray:
    a = np.asarray(axis, float)
    a = a / np.linalg.norm(a)
    t = np.radians(degrees)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(t) * k + (1 - np.cos(t)) * (k @ k)


def key_matrix(key, frame: int) -> np.ndarray:
    """The 4x4 world transform a rotate/translate key applies at `frame` (on top of the rest pose)."""
    m = np.eye(4)
    if key.kind == "rotate":
        r = _rotation(key.axis, key.degrees_per_frame * frame)
        c = np.zeros(3) if key.center is None else np.asarray(key.center, float)
        m[:3, :3] = r
        m[:3, 3] = c - r @ c
    elif key.kind == "translate":
        m[:3, 3] = np.asarray(key.offset_per_frame, float) * frame
    return m


def _move_shape(shape, m: np.ndarray) -> None:
    lin, t = m[:3, :3], m[:3, 3]
    shape.to_world = m @ np.asarray(shape.to_world, float)
    shape.center = lin @ np.asarray(shape.center, float) + t
    shape.p0 = lin @ np.asarray(shape.p0, float) + t
    shape.p1 = lin @ np.asarray(shape.p1, float) + t
    if shape.vertices is not None:
        shape.vertices = np.asarray(shape.vertices, float) @ lin.T + t
    if shape.normals is not None:
        n = np.asarray(shape.normals, float) @ np.linalg.inv(lin)
        shape.normals = n / np.linalg.norm(n, axis=1, keepdims=True)


def scene_at(scene: Scene, frame: int) -> Scene:
    """The scene at `frame`: its rotate/translate keys applied to their shapes and emitters (blur
    keys act when the normal maps are built for the frame, causticl.upload.normalmaps.scene_normalmaps)."""
    out = copy.deepcopy(scene)
    out.frame = frame
    for key in scene.animation:
        if key.kind == "blur":
            continue
        cat, _, idx = key.target.partition(":")
        i = int(idx)
        m = key_matrix(key, frame)
        if cat == "shape":
            _move_shape(out.shapes[i], m)
        elif cat == "emitter":
            e = out.emitters[i]
            if e.kind == "area" and e.shape is not None:
                _move_shape(out.shapes[e.shape], m)
            elif e.kind in ("point", "spot"):
                e.position = m[:3, :3] @ np.asarray(e.position, float) + m[:3, 3]
                if e.kind == "spot":  # rigid keys: the axis turns with the light
                    e.direction = m[:3, :3] @ np.asarray(e.direction, float)
            elif e.kind == "directional":
                e.direction = m[:3, :3] @ np.asarray(e.direction, float)
            elif e.kind == "envmap":  # rigid keys turn the map; its translation is ignored
                e.to_world = m @ np.asarray(e.to_world, float)
        else:
            raise InputError(f"animation target '{key.target}': expected shape:, emitter: or normalmap:")
    return out


def frame_seed(seed: int, frame: int) -> int:
    # Independent random streams per frame (the RNG hashes the seed with every counter).
    return (int(seed) + 0x9E3779B1 * frame) & 0xFFFFFFFF


def render_sequence(
    scene: Scene,
    frames: int,
    *,
    method: str | None = None,
    temporal: bool | None = None,
    spp: int | None = None,
    time: float | None = None,
    device=None,
    seed: int | None = None,
    progress: bool = True,
    on_frame=None,
    start: int = 0,
    keep_stats: bool = True,
) -> list[dict]:
    """Renders frames start..start+frames-1; on_frame(frame, result) is called after each.
    Returns the per-frame stats (the stats JSON's keys plus `frame`); keep_stats=False returns an
    empty list instead, for sequences too long to hold every frame's stats (on_frame sees them)."""
    if frames < 1:
        raise InputError(f"--frames: {frames} must be at least 1")
    method = method or scene.render.method
    temporal = scene.reuse.temporal if temporal is None else temporal
    use_temporal = bool(temporal) and method == "reuse"
    seed = scene.render.seed if seed is None else seed
    if spp is None and time is None:
        spp = scene.render.spp or engine.DEFAULT_SPP
    engine.check_budget(spp, time, seed)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=frames, unit="frame", file=sys.stderr, desc="sequence")
    sess = None
    nm_cache: dict = {}
    stats_all = []
    for k in range(frames):
        f = start + k
        fscene = scene_at(scene, f)
        if sess is None:
            sess = engine.open_session(fscene, method, device, temporal=use_temporal, progress=progress, normalmap_cache=nm_cache, frame=f)
            if use_temporal:
                sess.integrator.enable_temporal()
        else:
            engine.next_frame(sess, fscene, frame=f, normalmap_cache=nm_cache)
        result = engine.run_passes(sess, spp=spp, time=time, seed=frame_seed(seed, f), progress=False)
        result.stats["frame"] = f
        result.stats["temporal"] = use_temporal
        if keep_stats:
            stats_all.append(result.stats)
        if on_frame is not None:
            on_frame(f, result)
        if bar is not None:
            bar.update(1)
            bar.set_postfix_str(f"frame {f}: {result.stats['spp']} spp, {result.stats['time_s']:.2f} s")
        if result.interrupted:
            break
    if bar is not None:
        bar.close()
    return stats_all
