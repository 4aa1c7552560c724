"""Renders on a Dask cluster: a still as tile sets, a sequence as chunks of frames.

    causticl render SCENE --spp N --workers 2                  an embedded LocalCluster of 2 processes
    causticl render SCENE --spp N --scheduler tcp://host:8786  the workers of a running cluster
    causticl sequence SCENE --frames 1000 -o f_%04d.exr --workers 8 --chunk 10

Dask schedules; causticl only cuts the work and merges it. A still is cut into the Morton tiles
of causticl.rendering.multidevice (sides a multiple of the reuse range, so reuse's records never
straddle two tasks), grouped into tile sets; every task renders all passes of its tiles on the
worker's own device and returns their float64 sums, which the client copies into the film. Each
pixel has one owner and the same pass partition as on one device, so the image is the
one-device image bit for bit. A sequence is cut into chunks of consecutive frames, one task each,
rendered by `render_sequence` on the worker (temporal reuse holds within a chunk; its first frame
starts spatial-only) and written by the worker (causticl.rendering.cluster_tasks).

Reuse's records stay on the workers' devices. What crosses the network is counted in
`stats["cluster"]["bytes_sent"]`: the pickled scene (once per worker), each task's parameters and
tiles, and each task's results (a still's per-pixel sums; a chunk's stats). Frames written by the
workers go to the shared filesystem and are not counted.

Dask is imported only here, lazily: the base install does not need it.
"""

from __future__ import annotations

import hashlib
import logging
import os
import pickle
import shutil
import sys
import time as _time
import uuid
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from causticl.errors import InputError
from causticl.integrators.base import morton_tiles
from causticl.integrators.sms import STAT, manifold_stats
from causticl.rendering import checkpoint as ckpt
from causticl.rendering import cluster_tasks, engine
from causticl.rendering.film import Film, relmse, rmse
from causticl.rendering.multidevice import tile_size
from causticl.upload.features import derive_features
from causticl.version import __version__

EXTRA_HINT = 'pip install "causticl[cluster]"'
# Tile sets per worker of a still: enough for the faster workers to take more and for a lost
# worker to cost little, few enough that the scheduling overhead stays negligible.
TASKS_PER_WORKER = 4
DEFAULT_CHUNK = 8
POLL_S = 0.25


def require_dask():
    """The distributed module, or the one-line error that names the extra."""
    try:
        import distributed
    except ImportError:
        raise InputError(f"--workers needs the cluster extra: {EXTRA_HINT}") from None
    return distributed


def worker_env(workers: int) -> dict:
    """Environment of embedded workers: each PoCL device gets its share of the cores."""
    n = str(max(1, (os.cpu_count() or 1) // max(workers, 1)))
    return {"POCL_MAX_PTHREAD_COUNT": n, "POCL_CPU_MAX_CU_COUNT": n, "OMP_NUM_THREADS": "1"}


@contextmanager
def connect(workers: int | None = None, scheduler: str | None = None, log=None):
    """A Client: of the cluster at `scheduler`, or of an embedded LocalCluster of `workers`
    processes (one thread each, PoCL pinned to its share of the cores)."""
    distributed = require_dask()
    log = log or (lambda m: print(m, file=sys.stderr))
    cluster = None
    if scheduler:
        client = distributed.Client(scheduler)
    else:
        n = int(workers or 1)
        if n < 1:
            raise InputError(f"--workers: {n} must be at least 1")
        cluster = distributed.LocalCluster(
            n_workers=n, threads_per_worker=1, processes=True, dashboard_address=":0", env=worker_env(n), silence_logs=logging.ERROR
        )
        client = distributed.Client(cluster)
    try:
        link = dashboard(client)
        if link:
            log(f"causticl: Dask dashboard: {link}")
        yield client
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def dashboard(client) -> str | None:
    """The link to Dask's dashboard, when the scheduler serves one (it needs bokeh)."""
    try:
        if "dashboard" not in client.scheduler_info().get("services", {}):
            return None
        return client.dashboard_link
    except Exception:  # an address the client cannot format: no link
        return None


def nbytes(obj) -> int:
    """What `obj` weighs on the wire (its pickle; Dask's own framing is a few bytes more)."""
    return len(pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL))


def retries_of(client, keys: list) -> int:
    """How many times the scheduler saw a worker die while it ran these tasks (each time, Dask
    ran the task again elsewhere)."""

    def count(dask_scheduler, keys=tuple(keys)):
        return sum(getattr(dask_scheduler.tasks.get(k), "suspicious", 0) or 0 for k in keys)

    try:
        return int(client.run_on_scheduler(count))
    except Exception:  # an older scheduler without the counter: none reported
        return 0


def worker_count(client) -> int:
    return len(client.scheduler_info().get("workers", {}))


# ---- stills ----
def cluster_tiles(scene, workers: int) -> list:
    """The frame's Morton tiles (sides a multiple of the reuse region), halved while there are
    fewer than TASKS_PER_WORKER per worker, down to the reuse region itself."""

    side, align = tile_size(scene), scene.reuse.region
    tiles = morton_tiles(scene.width, scene.height, side)
    while len(tiles) < TASKS_PER_WORKER * workers and side // 2 >= align and (side // 2) % align == 0:
        side //= 2
        tiles = morton_tiles(scene.width, scene.height, side)
    return tiles


def tile_sets(tiles: list, n: int) -> list[list]:
    """`n` contiguous runs of the Morton order (fewer if there are fewer tiles)."""
    n = max(1, min(n, len(tiles)))
    bounds = [round(i * len(tiles) / n) for i in range(n + 1)]
    return [tiles[bounds[i] : bounds[i + 1]] for i in range(n)]


def _region(a: np.ndarray, width: int, height: int, tile) -> np.ndarray:
    return a.reshape(height, width, *a.shape[1:])[tile.y : tile.y + tile.h, tile.x : tile.x + tile.w]


def _packed(a: np.ndarray, width: int, height: int, tiles: list) -> np.ndarray:
    """A full-frame per-pixel array's values over `tiles`, packed as SubFilm packs them."""
    return np.concatenate([_region(a, width, height, t).reshape(t.count, *a.shape[1:]) for t in tiles])


def resume_states(film_state: dict, scene, sets: list[list]) -> list[dict]:
    """A checkpoint's film cut into the tile sets' starting sums."""
    w, h = scene.width, scene.height
    out = []
    for tiles in sets:
        s = {"spp": int(film_state["spp"]), "rgb": _packed(film_state["rgb"], w, h, tiles), "count": _packed(film_state["count"], w, h, tiles)}
        if "caustic" in film_state:
            s["caustic"] = _packed(film_state["caustic"], w, h, tiles)
        out.append(s)
    return out


def merge_into(film: Film, tiles: list, result: dict) -> None:
    """Copies a task's sums into the film (each pixel has one owner: no addition, no order)."""
    o = 0
    for t in tiles:
        n = t.count
        _region(film.rgb, film.width, film.height, t)[...] = result["rgb"][o : o + n].reshape(t.h, t.w, 3)
        _region(film.count, film.width, film.height, t)[...] = result["count"][o : o + n].reshape(t.h, t.w)
        if film.caustic is not None and result["caustic"] is not None:
            _region(film.caustic, film.width, film.height, t)[...] = result["caustic"][o : o + n].reshape(t.h, t.w, 3)
        o += n


def merged_method_stats(results: list[dict], integ_state: dict | None = None) -> dict:
    """The method's stats of the whole frame: the tasks' counters added (a resumed render's
    counters once)."""

    stats = dict(results[0]["method_stats"])
    if results[0]["totals"] is None:
        return stats
    totals = sum(r["totals"] for r in results) + (integ_state or {}).get("totals", 0)
    stats["manifold"] = manifold_stats(np.asarray(totals))
    if "reuse" in stats:
        reuse = dict(stats["reuse"])
        p1 = sum(r["phase1_totals"] for r in results)
        requests = int(totals[STAT["reuse_requests"]])
        reuse.update(
            stored_paths=sum(r["stored"] for r in results),
            storage_bytes=sum(r["storage_bytes"] for r in results),
            trials_mean=float(totals[STAT["reuse_starts"]]) / requests if requests else 0.0,
            requests=requests,
            requests_without_records=int(totals[STAT["reuse_empty"]]),
            records_dropped=int(p1[STAT["reuse_dropped"]] + totals[STAT["reuse_dropped"]]) + sum(r["records_capped"] for r in results),
            records_fresh=sum(r["records_fresh"] for r in results),
            phase1=manifold_stats(p1),
        )
        stats["reuse"] = reuse
    return stats


def _check_still(spp, time, checkpoint) -> None:
    if time is not None:
        raise InputError("--time: a cluster render takes --spp (a time budget would cut the tile sets at different samples)")
    if checkpoint is not None:
        raise InputError("--checkpoint: a cluster render cannot checkpoint (its tile sets finish at different times); --resume continues a local checkpoint on the cluster")


def _load_resume(resume, scene, method, seed, spp, flags):
    # The same identity a local render checks, content included, so a resume on the cluster
    # refuses a checkpoint of another scene or other parameters just as a local one does.
    features = derive_features(scene, method, caustics_layer=flags["caustics_layer"], walk_fp64=flags["walk_fp64"])
    ident = ckpt.render_identity(scene, method, int(seed), features.names)
    film_state, integ_state, _ = ckpt.load(resume, ident)
    if int(film_state["spp"]) > spp:
        raise InputError(f"--resume: {resume} already holds {film_state['spp']} spp, more than the {spp} asked for")
    return film_state, integ_state


def render_cluster(
    scene,
    method=None,
    spp=None,
    time=None,
    device=None,
    seed=None,
    reference=None,
    progress=True,
    caustics_layer=False,
    walk_fp64=False,
    verbose=False,
    log=None,
    checkpoint=None,
    resume=None,
    split_devices=None,
    *,
    workers=None,
    scheduler=None,
):
    """`engine.render` on a cluster: same arguments (a sample budget only), same RenderResult,
    the same image bit for bit; stats gain `cluster`."""

    method = method or scene.render.method
    seed = scene.render.seed if seed is None else seed
    spp = spp if spp is not None else (scene.render.spp or engine.DEFAULT_SPP)
    _check_still(spp, time, checkpoint)
    engine.check_budget(spp, None, seed)
    ref = engine.load_reference(reference, scene.width, scene.height)
    flags = {"caustics_layer": caustics_layer, "walk_fp64": walk_fp64}
    resumed = _load_resume(resume, scene, method, seed, spp, flags) if resume is not None else None
    log = log or (None if progress else (lambda m: None))  # --quiet: not even the dashboard's link
    with connect(workers, scheduler, log) as client:
        job = _run_still(client, scene, method, spp, seed, device, flags, resumed, progress)
    return _still_result(scene, method, spp, seed, ref, job, resumed)


def _submit_still(client, scene, method, sets, spp, seed, device, flags, states):
    scene_bytes = pickle.dumps(scene, protocol=pickle.HIGHEST_PROTOCOL)
    key = (hashlib.sha256(scene_bytes).hexdigest(), method, str(device), tuple(sorted(flags.items())))
    scene_f = client.scatter(scene, hash=False)
    futures, sent = [], 0
    for tiles, state in zip(sets, states):
        args = (key, method, tiles, spp, seed, device, flags, state)
        sent += nbytes(args)
        futures.append(client.submit(cluster_tasks.still_task, key, scene_f, *args[1:], pure=False))
    return futures, sent, len(scene_bytes)


def _run_still(client, scene, method, spp, seed, device, flags, resumed, progress) -> dict:
    distributed = require_dask()
    nw = worker_count(client)
    sets = tile_sets(cluster_tiles(scene, max(nw, 1)), TASKS_PER_WORKER * max(nw, 1))
    states = resume_states(resumed[0], scene, sets) if resumed else [None] * len(sets)
    spp_start = int(resumed[0]["spp"]) if resumed else 0
    t0 = _time.perf_counter()
    futures, sent, scene_b = _submit_still(client, scene, method, sets, spp, seed, device, flags, states)
    index = {f.key: i for i, f in enumerate(futures)}
    results: list = [None] * len(futures)
    bar = _bar(progress, scene.width * scene.height * (spp - spp_start), "rendering", "sample")
    received, interrupted = 0, False
    try:
        for fut in distributed.as_completed(futures):
            i = index[fut.key]
            results[i] = fut.result()
            received += nbytes(results[i])
            if bar is not None:
                bar.update(sum(t.count for t in sets[i]) * (spp - spp_start))
    except KeyboardInterrupt:
        interrupted = True
        client.cancel(futures)
    retries = 0 if interrupted else retries_of(client, list(index))
    if bar is not None:
        bar.close()
    used = {r["worker"] for r in results if r is not None}
    return {
        "sets": sets, "results": results, "interrupted": interrupted, "time_s": _time.perf_counter() - t0,
        "cluster": {
            "workers": nw, "tasks": len(futures), "retries": retries,
            "bytes_sent": scene_b * max(len(used), 1) + sent + received,
            "bytes": {"scene": scene_b, "scene_copies": max(len(used), 1), "parameters": sent, "results": received},
            "tile_size": sets[0][0].w if sets and sets[0] else 0, "dashboard": dashboard(client),
            "workers_used": len(used),
        },
    }


def _still_result(scene, method, spp, seed, ref, job, resumed):

    done = [r for r in job["results"] if r is not None]
    if not done:
        raise KeyboardInterrupt
    first = done[0]
    if "OUTLIER_CASCADES" in first["features"]:
        raise InputError("render.outliers=reweight renders on one machine only (the cluster's tiles carry no cascades)")
    film = Film(scene.width, scene.height, "CAUSTICS_LAYER" in first["features"])
    if resumed:
        film.load_state(resumed[0])
    for tiles, r in zip(job["sets"], job["results"]):
        if r is not None:
            merge_into(film, tiles, r)
    film.spp = spp if not job["interrupted"] else int(resumed[0]["spp"]) if resumed else 0
    film.nonfinite = sum(r["nonfinite"] for r in done) + (int(resumed[0]["nonfinite"]) if resumed else 0)
    image, render_s = film.image(), job["time_s"]
    npix = scene.width * scene.height
    spp_start = int(resumed[0]["spp"]) if resumed else 0
    stats = {
        "scene": scene.name, "method": method, "width": scene.width, "height": scene.height, "spp": film.spp, "seed": seed,
        "device": first["device"], "time_s": render_s, "build_s": max(r["build_s"] for r in done),
        "cache_hit": all(r["cache_hit"] for r in done), "features": first["features"],
        "device_bytes": sum({r["worker"]: r["device_bytes"] for r in done}.values()), "nonfinite_samples": film.nonfinite,
        "samples_per_second": (spp - spp_start) * npix / render_s if render_s > 0 and not job["interrupted"] else 0.0,
        "version": __version__, "interrupted": job["interrupted"],
    }
    stats.update(merged_method_stats(done, resumed[1] if resumed else None))
    stats["cluster"] = job["cluster"]
    if job["interrupted"]:
        stats["cluster"]["tiles_done"] = sum(len(t) for t, r in zip(job["sets"], job["results"]) if r is not None)
    if ref is not None:
        stats["error"] = {"rmse": rmse(image, ref), "relmse": relmse(image, ref)}
        stats["progress"] = [{"time_s": render_s, "spp": film.spp, "rmse": stats["error"]["rmse"]}]
    return engine.RenderResult(image, stats, film.caustic_image(), job["interrupted"], film)


def _bar(enabled: bool, total: int, desc: str, unit: str):
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, unit=unit, unit_scale=unit == "sample", file=sys.stderr, desc=desc)


# ---- sequences ----
def chunks(start: int, frames: int, chunk: int) -> list[tuple[int, int]]:
    """(first frame, frame count) of each chunk of `chunk` consecutive frames."""
    if chunk < 1:
        raise InputError(f"--chunk: {chunk} must be at least 1")
    return [(s, min(chunk, start + frames - s)) for s in range(start, start + frames, chunk)]


def render_sequence_cluster(scene, frames: int, pattern: str, *, chunk: int = DEFAULT_CHUNK, workers=None, scheduler=None, progress=True, log=None, **options) -> dict:
    """Renders a sequence's frames in chunks on the cluster; the workers write the frames under
    `pattern`. options: render_sequence's (method, temporal, spp, time, device, seed). Returns
    {"frames": per-frame stats in frame order, "cluster": ..., "interrupted": bool}."""
    if frames < 1:
        raise InputError(f"--frames: {frames} must be at least 1")
    start = int(options.pop("start", 0))
    parts = chunks(start, frames, chunk)
    job = uuid.uuid4().hex[:12]
    marks = cluster_tasks.job_dir(pattern, job)
    log = log or (None if progress else (lambda m: None))
    try:
        with connect(workers, scheduler, log) as client:
            out = _run_chunks(client, scene, parts, pattern, job, options, progress)
        out["frames"] = _gather_frames(out.pop("results"), marks)
    finally:
        cleanup(pattern, job)
    for s in out["frames"]:
        s.setdefault("cluster", {}).update(out["cluster"])
    return out


def _run_chunks(client, scene, parts, pattern, job, options, progress) -> dict:
    distributed = require_dask()
    scene_b = nbytes(scene)
    scene_f = client.scatter(scene, hash=False)
    cancel = f"causticl-cancel-{job}"
    event = distributed.Event(cancel, client=client)
    futures, sent = [], 0
    t0 = _time.perf_counter()
    for s, n in parts:
        sent += nbytes((s, n, pattern, job, options, cancel))
        futures.append(client.submit(cluster_tasks.chunk_task, scene_f, s, n, pattern, job, options, cancel, pure=False))
    total = sum(n for _, n in parts)
    bar = _bar(progress, total, "sequence", "frame")
    results, received, interrupted = {}, 0, False
    try:
        pending = set(futures)
        while pending:
            try:
                done, pending = distributed.wait(pending, timeout=POLL_S, return_when="FIRST_COMPLETED")
            except TimeoutError:  # none finished within POLL_S: the frames marked move the bar
                done = set()
            for fut in done:
                results[fut.key] = fut.result()
                received += nbytes(results[fut.key])
            n = max(_frames_marked(pattern, job), sum(len(r) for r in results.values()))
            if bar is not None and n != bar.n:
                bar.n = n
                bar.refresh()
    except KeyboardInterrupt:
        interrupted = True
        event.set()
        client.cancel(futures)
    retries = 0 if interrupted else retries_of(client, [f.key for f in futures])
    if bar is not None:
        bar.close()
    ordered = [results[f.key] for f in futures if f.key in results]
    nw = worker_count(client)
    used = {s["cluster"]["worker"] for r in ordered for s in r}
    copies = max(len(used), 1)
    return {
        "results": ordered, "interrupted": interrupted, "time_s": _time.perf_counter() - t0,
        "cluster": {
            "workers": nw, "tasks": len(futures), "retries": retries, "bytes_sent": scene_b * copies + sent + received,
            "bytes": {"scene": scene_b, "scene_copies": copies, "parameters": sent, "results": received},
            "chunk": max(n for _, n in parts), "dashboard": dashboard(client),
        },
    }


def _frames_marked(pattern: str, job: str) -> int:
    try:
        return sum(1 for p in cluster_tasks.job_dir(pattern, job).iterdir() if p.suffix == ".json" and not p.name.startswith("."))
    except OSError:
        return 0


def _gather_frames(results: list[list[dict]], marks: Path) -> list[dict]:
    """Per-frame stats in frame order: from the chunks that returned, and, for frames of
    cancelled chunks that were written, from their marks."""
    import json

    by_frame = {s["frame"]: s for r in results for s in r}
    try:
        for p in marks.iterdir():
            if p.suffix == ".json" and p.stem.isdigit() and int(p.stem) not in by_frame:
                by_frame[int(p.stem)] = json.loads(p.read_text())
    except OSError:
        pass
    return [by_frame[f] for f in sorted(by_frame)]


def cleanup(pattern: str, job: str) -> None:
    """Removes the job's marks and any temporary frame a killed worker left behind."""
    folder = Path(pattern % 0).parent
    shutil.rmtree(cluster_tasks.job_dir(pattern, job), ignore_errors=True)
    for p in folder.glob(f"*causticl-{job}-*"):
        try:
            p.unlink()
        except OSError:
            pass
