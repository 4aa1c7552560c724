"""What a Dask worker runs for causticl.rendering.cluster: a tile set of a still, or a chunk of
consecutive frames of a sequence. Everything here runs in the worker's process, on its own
OpenCL device and kernel cache; nothing in it imports Dask at module level, so the tasks are
plain functions any Dask worker with causticl installed can unpickle.

A still's task renders every pass of its tiles (the pass sizes of the whole frame, so each pixel
gets the same pass partition as a one-device render) into a film of its own pixels, and returns
the float64 per-pixel sums; the client copies them into place, which is why the merged image is
the one-device image bit for bit. A chunk's task renders its frames with `render_sequence` (so
temporal reuse holds within it) and writes each frame itself: to a temporary name, then renamed,
and marked done in the job's folder so that a re-run of the chunk after a worker died re-renders
the frames it needs for its records but writes none twice.
"""

from __future__ import annotations

import json
import os
import tempfile
import time as _time
from collections import OrderedDict
from pathlib import Path

import numpy as np

from causticl.imageio import json_default, write_image
from causticl.rendering import engine
from causticl.rendering.sequence import render_sequence

# Sessions a worker keeps open between the tasks of a still (program, buffers, BVH), newest last.
MAX_CACHED_SESSIONS = 2
_SESSIONS: "OrderedDict[tuple, object]" = OrderedDict()
# The job folder beside the frames: one `<frame>.json` (its stats) per frame written.
JOB_PREFIX = ".causticl-job-"


class Cancelled(Exception):
    """The client asked the job to stop (Ctrl-C): the chunk ends after the frame in flight."""


class SubFilm:
    """The film of a set of tiles: Film's accumulation (float64 += float32, in pass order) over
    the tiles' pixels only, packed tile after tile, each tile row-major."""

    def __init__(self, tiles, caustics: bool, state: dict | None = None):
        self.offsets, n = {}, 0
        for t in tiles:
            self.offsets[(t.x, t.y, t.w, t.h)] = n
            n += t.count
        self.rgb = np.zeros((n, 3), np.float64)
        self.count = np.zeros(n, np.float64)
        self.caustic = np.zeros((n, 3), np.float64) if caustics else None
        self.nonfinite = 0
        self.spp = 0
        if state is not None:
            self.rgb[:] = state["rgb"]
            self.count[:] = state["count"]
            if self.caustic is not None and state.get("caustic") is not None:
                self.caustic[:] = state["caustic"]
            self.spp = int(state["spp"])

    def add_pass(self, tile, rgb_count, nonfinite, caustic=None, clamped=None, cascades=None) -> None:
        # The cluster's tiles carry the image and the caustics layer only: the `clamped` layer
        # and the outlier cascades are single-machine features (cluster.py refuses the latter).
        o = self.offsets[(tile.x, tile.y, tile.w, tile.h)]
        n = tile.count
        self.rgb[o : o + n] += rgb_count[:n, :3]
        self.count[o : o + n] += rgb_count[:n, 3]
        self.nonfinite += int(nonfinite.sum())
        if self.caustic is not None and caustic is not None:
            self.caustic[o : o + n] += caustic[:n, :3]


def _session(key: tuple, scene, method: str, device, flags: dict):
    """This worker's session for (scene, method, flags), opened once and kept for later tasks."""

    sess = _SESSIONS.pop(key, None)
    if sess is None:
        sess = engine.open_session(scene, method, device, **flags)
        while len(_SESSIONS) >= MAX_CACHED_SESSIONS:
            _SESSIONS.popitem(last=False)
    _SESSIONS[key] = sess
    # A fresh frame of the same scene: the method's per-frame counters and records start over.
    sess.integrator.new_frame(sess.scene, sess.devscene)
    return sess


def _worker_name() -> str:
    try:
        from distributed import get_worker

        return get_worker().address
    except (ImportError, ValueError):
        return f"pid {os.getpid()}"


def still_task(key: tuple, scene, method: str, tiles: list, spp: int, seed: int, device, flags: dict, state: dict | None = None) -> dict:
    """Renders `spp` samples per pixel of `tiles` (continuing from `state`, a resumed film's sums
    over these tiles); returns the sums, the counters and the worker's timings."""

    t0 = _time.perf_counter()
    sess = _session(key, scene, method, device, flags)
    open_s = _time.perf_counter() - t0
    integ = sess.integrator
    film = SubFilm(tiles, sess.features.has("CAUSTICS_LAYER"), state)
    npix = scene.width * scene.height
    t1 = _time.perf_counter()
    while film.spp < spp:
        # The pass sizes of the whole frame: the same per-pixel partition as run_passes.
        n = min(engine.next_pass_spp(film.spp, npix), spp - film.spp)
        integ.run_pass(film, tiles, film.spp, n, seed)
        film.spp += n
    out = {
        "rgb": film.rgb,
        "count": film.count,
        "caustic": film.caustic,
        "nonfinite": film.nonfinite,
        "spp": film.spp,
        "method_stats": integ.method_stats(),
        # Copies: the session's counters are reset by the worker's next task, maybe before this
        # result has been sent.
        "totals": _copy(getattr(integ, "totals", None)),
        "phase1_totals": _copy(getattr(integ, "phase1_totals", None)),
        "stored": int(getattr(integ, "stored", 0)),
        "storage_bytes": int(integ.storage_bytes()) if hasattr(integ, "storage_bytes") else 0,
        "records_capped": int(getattr(integ, "records_capped", 0)),
        "records_fresh": int(getattr(integ, "records_fresh", 0)),
        "device": sess.device.stats_info(),
        "device_bytes": sess.device_bytes,
        "build_s": sess.built.build_s + sess.prime_s,
        "cache_hit": sess.built.cache_hit,
        "features": sess.features.names,
        "open_s": open_s,
        "render_s": _time.perf_counter() - t1,
        "worker": _worker_name(),
    }
    return out


def _copy(a):
    return None if a is None else np.array(a, copy=True)


# ---- sequences ----
def job_dir(pattern: str, job: str) -> Path:
    return Path(pattern % 0).parent / f"{JOB_PREFIX}{job}"


def temp_name(final: Path, job: str) -> Path:
    """A frame's temporary name while it is written: hidden, with the job's id, same suffix."""
    return final.with_name(f".causticl-{job}-{os.getpid()}-{final.name}")


def write_frame(path: Path, image, meta: dict, job: str) -> None:
    """Writes a frame under a temporary name and renames it: a reader sees the whole frame or
    none of it."""

    tmp = temp_name(path, job)
    try:
        write_image(tmp, image, metadata=meta)
        os.replace(tmp, path)
    except BaseException:
        if tmp.exists():
            tmp.unlink()
        raise


def _mark_done(marks: Path, frame: int, stats: dict) -> None:
    fd, tmp = tempfile.mkstemp(dir=marks, prefix=".mark-")
    with os.fdopen(fd, "w") as f:
        json.dump(stats, f, default=json_default)
    os.replace(tmp, marks / f"{frame}.json")


def _cancel_event(name: str | None):
    if name is None:
        return None
    try:
        from distributed import Event

        return Event(name)
    except (ImportError, ValueError):  # not inside a Dask worker (called directly)
        return None


def chunk_task(scene, start: int, count: int, pattern: str, job: str, options: dict, cancel: str | None = None) -> list[dict]:
    """Renders frames start..start+count-1 with temporal reuse within the chunk, writes each one
    not already written by this job, and returns their stats in frame order."""

    marks = job_dir(pattern, job)
    marks.mkdir(parents=True, exist_ok=True)
    event = _cancel_event(cancel)
    worker = _worker_name()
    stats: list[dict] = []

    def on_frame(f, result):
        s = result.stats
        s["cluster"] = {"worker": worker, "chunk_start": start, "chunk_first": f == start}
        mark = marks / f"{f}.json"
        if mark.exists():
            s["cluster"]["rewritten"] = False  # a re-run of the chunk: written by the first try
        else:
            meta = {k: s[k] for k in ("method", "spp", "time_s", "seed", "version", "scene", "frame")}
            write_frame(Path(pattern % f), result.image, meta, job)
            _mark_done(marks, f, s)
        stats.append(s)
        if event is not None and event.is_set():
            raise Cancelled

    try:
        render_sequence(scene, count, start=start, progress=False, on_frame=on_frame, keep_stats=False, **options)
    except Cancelled:
        pass
    return stats
