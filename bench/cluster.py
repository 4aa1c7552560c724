"""Throughput on a Dask LocalCluster of 1, 2, ... worker processes against one local process, for
a sequence (chunks of frames) and a still (tile sets), and what crosses the network per frame and
per tile against the image's size.

    python bench/cluster.py [--workers 1,2] [--frames 8] [--chunk 4] [--repeat 2]

Each worker count gets its own LocalCluster (one thread a worker, PoCL pinned to cores/workers,
as `causticl ... --workers N` starts it), warmed by a small job first, so neither the cluster's
start nor the kernels' first build is timed; the local process renders with PoCL on every core.
ratio = throughput / the local process's throughput. The local process already uses every core,
so on one machine N workers holding those cores reach at most ratio 1: efficiency at N workers is
ratio / min(1, N * (C // N) / C) on C cores (1 worker and 2 workers on 2 cores: the ratio itself).
What a sequence sends per frame (its chunk's parameters and its stats) does not depend on the
image size; the table says from which size on it is below 1 % of the frame's float32 RGB image.
"""

from __future__ import annotations

import argparse
import logging
import os
import tempfile
import time
from pathlib import Path

from common import print_table

from causticl.rendering import cluster, engine
from causticl.rendering.sequence import render_sequence
from causticl.scene import load_scene


def best(fn, repeat: int):
    out = None
    for _ in range(repeat):
        t = time.perf_counter()
        r = fn()
        dt = time.perf_counter() - t
        if out is None or dt < out[0]:
            out = (dt, r)
    return out


def local_sequence(sc, frames, folder, **kw):
    from causticl.imageio import write_image

    def write(f, r):
        write_image(Path(folder) / f"local_{f:04d}.exr", r.image)

    return render_sequence(sc, frames, progress=False, on_frame=write, **kw)


def start_cluster(n, seq_scene, still_scene, seq_kw, still_kw, folder):
    """A LocalCluster of n workers, warmed: imports, device and program builds on every worker."""
    import distributed

    lc = distributed.LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=":0", env=cluster.worker_env(n), silence_logs=logging.ERROR)
    quiet = dict(progress=False, log=lambda m: None, scheduler=lc.scheduler_address)
    cluster.render_sequence_cluster(seq_scene, n, str(Path(folder) / f"warm{n}_%04d.exr"), chunk=1, **quiet, **seq_kw)
    cluster.render_cluster(still_scene, **quiet, **still_kw)
    return lc, quiet


def interleaved(args, seq_scene, still_scene, seq_kw, still_kw, folder) -> tuple[dict, dict]:
    """Best times of every configuration, measured in turn (local, 1 worker, 2 workers, ...,
    again) so that a change in the machine's load reaches them all alike."""
    counts = [int(n) for n in args.workers.split(",")]
    clusters = {n: start_cluster(n, seq_scene, still_scene, seq_kw, still_kw, folder) for n in counts}
    jobs = {"local": (lambda: local_sequence(seq_scene, args.frames, folder, **seq_kw), lambda: engine.render(still_scene, progress=False, **still_kw))}
    for n, (_, quiet) in clusters.items():
        pattern = str(Path(folder) / f"w{n}_%04d.exr")
        jobs[n] = (lambda q=quiet, p=pattern: cluster.render_sequence_cluster(seq_scene, args.frames, p, chunk=args.chunk, **q, **seq_kw),
                   lambda q=quiet: cluster.render_cluster(still_scene, **q, **still_kw))
    times = {k: {"seq_t": float("inf"), "still_t": float("inf")} for k in jobs}
    try:
        for _ in range(args.repeat):
            for k, (seq_job, still_job) in jobs.items():
                for name, job in (("seq", seq_job), ("still", still_job)):
                    t, r = best(job, 1)
                    if t < times[k][name + "_t"]:
                        times[k][name + "_t"], times[k][name] = t, r
    finally:
        for lc, _ in clusters.values():
            lc.close()
    local = times.pop("local")
    return local, times


def bytes_rows(args, seq_scene, still_scene, runs) -> list[dict]:
    rows = []
    for n, r in runs.items():
        c = r["seq"]["cluster"]
        per_frame = (c["bytes"]["parameters"] + c["bytes"]["results"]) / args.frames
        img = seq_scene.width * seq_scene.height * 12
        rows.append({"job": f"sequence, {n} workers", "total B": c["bytes_sent"], "scene B x copies": f"{c['bytes']['scene']} x {c['bytes']['scene_copies']}",
                     "per unit B": per_frame, "unit": "frame", "unit image B": img, "per unit / image": per_frame / img,
                     "below 1 % from": f"{int((per_frame * 100 / 12) ** 0.5) + 1}^2 px"})
        s = r["still"].stats["cluster"]
        ntiles = len(cluster.cluster_tiles(still_scene, s["workers"]))
        per_tile = (s["bytes"]["parameters"] + s["bytes"]["results"]) / ntiles
        timg = s["tile_size"] ** 2 * 12
        rows.append({"job": f"still, {n} workers", "total B": s["bytes_sent"], "scene B x copies": f"{s['bytes']['scene']} x {s['bytes']['scene_copies']}",
                     "per unit B": per_tile, "unit": f"tile {s['tile_size']}x{s['tile_size']}", "unit image B": timg, "per unit / image": per_tile / timg})
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--workers", default="1,2")
    ap.add_argument("--sequence-scene", default="moving-light")
    ap.add_argument("--still-scene", default="ring")
    ap.add_argument("--method", default="sms")
    ap.add_argument("--width", type=int, default=128)
    ap.add_argument("--height", type=int, default=96)
    ap.add_argument("--frames", type=int, default=8)
    ap.add_argument("--chunk", type=int, default=4)
    ap.add_argument("--spp", type=int, default=4, help="per frame of the sequence")
    ap.add_argument("--still-spp", type=int, default=16)
    ap.add_argument("--repeat", type=int, default=2)
    args = ap.parse_args()
    logging.getLogger("distributed").setLevel(logging.WARNING)  # the clusters' start and close
    seq_scene = load_scene(args.sequence_scene, width=args.width, height=args.height)
    still_scene = load_scene(args.still_scene, width=args.width, height=args.height)
    seq_kw = dict(method=args.method, spp=args.spp, device="cpu", seed=1)
    still_kw = dict(method=args.method, spp=args.still_spp, device="cpu", seed=1)
    cores = os.cpu_count() or 1
    with tempfile.TemporaryDirectory() as folder:
        local_sequence(seq_scene, 1, folder, **seq_kw)  # builds
        engine.render(still_scene, progress=False, **{**still_kw, "spp": 1})
        local, runs = interleaved(args, seq_scene, still_scene, seq_kw, still_kw, folder)
    local_seq_t, local_still_t = local["seq_t"], local["still_t"]
    rows = [{"job": "sequence", "processes": "local (1 process)", "s": local_seq_t, "frames/s": args.frames / local_seq_t, "ratio": 1.0},
            {"job": "still", "processes": "local (1 process)", "s": local_still_t, "ratio": 1.0}]
    for n, r in runs.items():
        ceiling = min(1.0, n * max(1, cores // n) / cores)
        seq_ratio, still_ratio = local_seq_t / r["seq_t"], local_still_t / r["still_t"]
        rows.append({"job": "sequence", "processes": f"{n} workers", "s": r["seq_t"], "frames/s": args.frames / r["seq_t"], "ratio": seq_ratio, "efficiency": seq_ratio / ceiling})
        rows.append({"job": "still", "processes": f"{n} workers", "s": r["still_t"], "ratio": still_ratio, "efficiency": still_ratio / ceiling, "tasks": r["still"].stats["cluster"]["tasks"]})
    print(f"{cores} cores, load average {os.getloadavg()[0]:.1f} at the end; sequence {args.sequence_scene} {args.width}x{args.height} {args.method} {args.spp} spp, {args.frames} frames, chunk {args.chunk}; "
          f"still {args.still_scene} {args.width}x{args.height} {args.method} {args.still_spp} spp; best of {args.repeat}, measured in turn")
    print_table(rows, ["job", "processes", "s", "frames/s", "ratio", "efficiency", "tasks"])
    print("\nwhat crosses the network (pickled; frames written by the workers are not counted):")
    print_table(bytes_rows(args, seq_scene, still_scene, runs), ["job", "total B", "scene B x copies", "unit", "per unit B", "unit image B", "per unit / image", "below 1 % from"])


if __name__ == "__main__":
    main()
