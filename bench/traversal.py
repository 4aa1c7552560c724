"""Ray traversal throughput: causticl (PoCL) against Embree (embreex), per core, on the same rays.

    python bench/traversal.py [--rays N] [--reps R] [--meshes ico80k,ico1.3M] [--threads 1,2] [--json FILE]

Meshes: ico80k = trimesh icosphere(6) (81,920 triangles), ico1.3M = icosphere(8) (1,310,720).
Rays: coherent = a 1000x1000 pinhole camera at z = -3 looking at the sphere (vertical fov 45
degrees, scanline order); incoherent = origins uniform in [-1.5, 1.5]^3, uniform directions.
Queries: closest hit (trace_rays) against Embree's rtcIntersect1 (embreex `run`), any hit
against rtcOccluded1 (query='OCCLUDED').

causticl runs in a worker subprocess per thread count (POCL_MAX_PTHREAD_COUNT=1 for the per-core
figure). Its rays/s come from finish()-bracketed launches after a warm-up launch, the median of
R. In the 1-thread worker Embree (single-threaded) traces the same rays, its repetitions
alternating with causticl's, so that the load of a shared machine weighs on both alike. Both are
reported by wall time and by CPU time of the process (rays per CPU second, which time-sharing
with other jobs does not change); the ratio per core is causticl 1 thread over Embree 1 thread.
The hit agreement (same closest primitive) is printed as a check.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

MESHES = {"ico80k": 6, "ico1.3M": 8}
CAMERA_RES = 1000
CAMERA_Z = -3.0
CAMERA_FOV_DEG = 45.0
BOX_HALF = 1.5
SEED = 20261213


def mesh_triangles(name: str) -> np.ndarray:
    import trimesh

    return trimesh.creation.icosphere(MESHES[name]).triangles.astype(np.float32)


def camera_rays(n: int) -> tuple[np.ndarray, np.ndarray]:
    res = int(round(np.sqrt(n)))
    half = np.tan(np.radians(CAMERA_FOV_DEG) / 2)
    px = (np.arange(res) + 0.5) / res * 2 - 1
    x, y = np.meshgrid(px * half, -px * half)  # row-major scanlines
    d = np.stack([x.ravel(), y.ravel(), np.ones(res * res)], axis=1)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    o = np.broadcast_to(np.array([0.0, 0.0, CAMERA_Z]), d.shape)
    return o.astype(np.float32), d.astype(np.float32)


def random_rays(n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    o = rng.uniform(-BOX_HALF, BOX_HALF, (n, 3))
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return o.astype(np.float32), d.astype(np.float32)


def _timed(fn) -> tuple[float, float]:
    w, c = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - w, time.process_time() - c


def run_worker(data_path: str, reps: int, with_embree: bool) -> dict:
    """causticl (and Embree) on every mesh and ray set; runs in a subprocess."""
    import pyopencl as cl

    from causticl.opencl import program
    from causticl.opencl.device import select_devices, traversal_defines
    from causticl.upload import bvh

    data = np.load(data_path)
    device = select_devices("cpu")[0]
    ctx = cl.Context([device.cl_device])
    queue = cl.CommandQueue(ctx)
    mf = cl.mem_flags
    out: dict = {"compute_units": int(device.cl_device.max_compute_units), "meshes": {}}
    for mesh in (str(m) for m in data["meshes"]):
        tris = mesh_triangles(mesh)
        bvh.build(tris[:1000])  # the first build compiles the build kernel; keep that out of the timing
        geom = bvh.build(tris)
        defines = {**traversal_defines(device), **geom.defines()}
        out["switches"] = sorted(defines)
        kernel = program.build(ctx, device, ["passes/trace_rays.cl"], defines).kernel("trace_rays")
        gargs = geom.device_buffers(ctx)
        res: dict = {
            "build_s": geom.build_s,
            "nodes": geom.num_nodes,
            "leaves": geom.num_leaves,
            "packets": geom.num_packets,
            "sah_cost": geom.sah_cost,
            "device_mb": geom.nbytes / 2**20,
        }
        scene = None
        if with_embree:
            from embreex import rtcore_scene as rtcs
            from embreex.mesh_construction import TriangleMesh

            t0 = time.perf_counter()
            scene = rtcs.EmbreeScene()
            TriangleMesh(scene, tris)
            scene.run(np.zeros((1, 3), np.float32), np.ones((1, 3), np.float32))  # Embree builds on the first query
            res["embree_build_s"] = time.perf_counter() - t0
        for kind in ("coherent", "incoherent"):
            o3, d3 = data[f"{kind}_o"], data[f"{kind}_d"]
            n = len(o3)
            o = np.zeros((n, 4), np.float32)
            d = np.zeros((n, 4), np.float32)
            o[:, :3], d[:, :3] = o3, d3
            bo = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=o)
            bd = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=d)
            bout = cl.Buffer(ctx, mf.WRITE_ONLY, size=16 * n)
            gs = -(-n // program.LOCAL_SIZE) * program.LOCAL_SIZE
            o3c, d3c = np.ascontiguousarray(o3), np.ascontiguousarray(d3)
            for any_hit, query in ((0, "closest"), (1, "any")):
                args = (*gargs, bo, bd, bout, np.int32(n), np.int32(any_hit))

                def ours():
                    kernel(queue, (gs,), (program.LOCAL_SIZE,), *args)
                    queue.finish()

                def theirs():
                    return scene.run(o3c, d3c) if query == "closest" else scene.run(o3c, d3c, query="OCCLUDED")

                ours()  # warm-up (and native code generation of this kernel variant)
                if scene is not None:
                    theirs()
                t_ours, t_theirs = [], []
                for _ in range(reps):
                    t_ours.append(_timed(ours))
                    if scene is not None:
                        t_theirs.append(_timed(theirs))
                key = f"{kind}_{query}"
                res[key] = {"wall": n / float(np.median([t[0] for t in t_ours])), "cpu": n / float(np.median([t[1] for t in t_ours]))}
                if scene is not None:
                    res[f"embree_{key}"] = {"wall": n / float(np.median([t[0] for t in t_theirs])), "cpu": n / float(np.median([t[1] for t in t_theirs]))}
                    if query == "closest":
                        hits = np.empty((n, 4), np.float32)
                        cl.enqueue_copy(queue, hits, bout)
                        queue.finish()
                        res[f"agree_{kind}"] = float(np.mean(hits[:, 3].view(np.int32) == np.asarray(scene.run(o3c, d3c))))
        out["meshes"][mesh] = res
    return out


def worker_subprocess(data_path: str, reps: int, threads: int, with_embree: bool) -> dict:
    env = dict(os.environ, POCL_MAX_PTHREAD_COUNT=str(threads))
    cmd = [sys.executable, __file__, "--worker", data_path, "--reps", str(reps)] + (["--embree"] if with_embree else [])
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
    if r.returncode != 0:
        raise RuntimeError(f"worker failed:\n{r.stderr}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rays", type=int, default=CAMERA_RES * CAMERA_RES)
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--meshes", default=",".join(MESHES))
    ap.add_argument("--threads", default="1,2", help="causticl thread counts; 1 (the per-core figure) is always run")
    ap.add_argument("--json", help="write the figures here")
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    ap.add_argument("--embree", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        print(json.dumps(run_worker(args.worker, args.reps, args.embree)))
        return

    meshes = [m for m in args.meshes.split(",") if m]
    threads = sorted({1, *(int(t) for t in args.threads.split(",") if t)})
    rng = np.random.default_rng(SEED)
    co, cd = camera_rays(args.rays)
    io, idr = random_rays(len(co), rng)
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory() as tmp:
        data_path = os.path.join(tmp, "rays.npz")
        np.savez(data_path, meshes=np.array(meshes), coherent_o=co, coherent_d=cd, incoherent_o=io, incoherent_d=idr)
        runs = {t: worker_subprocess(data_path, args.reps, t, with_embree=(t == 1)) for t in threads}
    load_after = os.getloadavg()

    one = runs[1]["meshes"]
    print(f"rays per set: {len(co)}; causticl switches: {', '.join(runs[1]['switches'])}; Embree: embreex, 1 thread")
    print(f"load average (1 min) before/after: {load_before[0]:.2f} / {load_after[0]:.2f} on {os.cpu_count()} CPUs")
    print()
    cols = f"{'mesh':8} {'rays':10} {'query':7} | {'causticl 1T':>11} {'Embree 1T':>9} {'ratio':>5} | {'causticl 1T':>11} {'Embree 1T':>9} {'ratio':>5} |"
    cols += "".join(f" {'causticl ' + str(t) + 'T':>11}" for t in threads if t != 1) + f" {'agree':>7}"
    print(f"{'':28}| {'wall time (Mrays/s)':^27} | {'CPU time (Mrays per CPU s)':^27} |")
    print(cols)
    print("-" * len(cols))
    table = []
    for mesh in meshes:
        r = one[mesh]
        for kind in ("coherent", "incoherent"):
            for q in ("closest", "any"):
                key = f"{kind}_{q}"
                ours, theirs = r[key], r[f"embree_{key}"]
                row = {
                    "mesh": mesh,
                    "rays": kind,
                    "query": q,
                    "causticl_1t_wall": ours["wall"] / 1e6,
                    "embree_1t_wall": theirs["wall"] / 1e6,
                    "ratio_wall": ours["wall"] / theirs["wall"],
                    "causticl_1t_cpu": ours["cpu"] / 1e6,
                    "embree_1t_cpu": theirs["cpu"] / 1e6,
                    "ratio_cpu": ours["cpu"] / theirs["cpu"],
                    "agreement": r[f"agree_{kind}"] if q == "closest" else None,
                }
                line = f"{mesh:8} {kind:10} {q:7} | {row['causticl_1t_wall']:11.2f} {row['embree_1t_wall']:9.2f} {row['ratio_wall']:5.2f} |"
                line += f" {row['causticl_1t_cpu']:11.2f} {row['embree_1t_cpu']:9.2f} {row['ratio_cpu']:5.2f} |"
                for t in threads:
                    if t != 1:
                        row[f"causticl_{t}t_wall"] = runs[t]["meshes"][mesh][key]["wall"] / 1e6
                        line += f" {row[f'causticl_{t}t_wall']:11.2f}"
                line += f" {row['agreement']:7.4f}" if row["agreement"] is not None else f" {'':7}"
                table.append(row)
                print(line)
    print()
    print(f"{'mesh':8} {'causticl build':>15} {'Embree build':>13} {'wide nodes':>11} {'leaves':>8} {'packets':>8} {'SAH':>6} {'device MB':>10}")
    for mesh in meshes:
        r = one[mesh]
        builds = " / ".join(f"{runs[t]['meshes'][mesh]['build_s']:.2f}" for t in threads)
        print(f"{mesh:8} {builds + ' s':>15} {r['embree_build_s']:12.2f}s {r['nodes']:11d} {r['leaves']:8d} {r['packets']:8d} {r['sah_cost']:6.2f} {r['device_mb']:10.1f}")
    print(f"(causticl build with {' / '.join(str(t) for t in threads)} PoCL threads; Embree's includes embreex's copy of the triangles)")
    if args.json:
        Path(args.json).write_text(json.dumps({"table": table, "runs": {str(k): v for k, v in runs.items()}, "load": [load_before, load_after]}, indent=2))


if __name__ == "__main__":
    main()
