"""`causticl bench devices`: one fixed workload on every OpenCL device present, and on variants of
each device (float32 and, where the device has fp64, float64 manifold walks; ray queries at
several work-group sizes).

    causticl bench devices [--scene S] [--json FILE] [--quick] [--device SPEC] [--method M]

Per device and variant:
- build time, cold and cached: the render program built in a subprocess whose causticl and PoCL
  caches start empty (cold), then again from the cache it just filled (cached). Without --quick,
  first-launch figures too: drivers generate native code at a kernel's first launch (PoCL:
  about a second per kernel), which the build figure does not include.
- rays/s: kernels/trace_rays.cl (closest hit) on a fixed set of rays through the scene's BVH,
  median of a few launches, at each work-group size in the settings. The renderer launches
  everything at program.LOCAL_SIZE; the ray kernel takes its size as a launch parameter here
  (program.LOCAL_SIZE is left alone), and each size's first launch is timed apart
  (first_launch_s): PoCL builds a work-group function for each local size it is launched with.
- manifold walks/s and Newton iterations/s: walks and their mean iteration count from the stats
  of a render of the method at fixed spp, divided by its render time;
- time to reach a given RMSE against a reference made on the first device: the render's error
  samples (stats['progress']), interpolated; the target is TARGET_RMSE_FACTOR times the RMSE the
  first device's first variant ends with, so that every device reaches it within the samples;
- portability: the RMSE between each variant's image and the first one's at equal spp and seed,
  beside its own RMSE to the reference, and their ratio.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import tempfile
import time as _time
from dataclasses import asdict, dataclass

import numpy as np
import pyopencl as cl

from causticl.commands.common import EXIT_DEVICE, EXIT_OK, parse_sets, write_json
from causticl.commands.compare import warm_up
from causticl.commands.report import REFERENCE_SEED, reference_method, time_to_rmse
from causticl.errors import CausticlError, InputError
from causticl.integrators.registry import integrator_class
from causticl.opencl import program
from causticl.opencl.context import context_and_queue
from causticl.opencl.device import list_devices, select_devices
from causticl.rendering.engine import open_session, render, run_passes
from causticl.rendering.film import rmse
from causticl.scene import load_scene
from causticl.upload import bvh, scenegpu
from causticl.upload.features import derive_features
from causticl.version import __version__

DEFAULT_SCENE = "gold-ring"  # PT converges there (a quick exact reference) and it has a caster
DEFAULT_METHOD = "reuse"
BENCH_SEED = 1  # the timed renders' seed; the reference uses report.REFERENCE_SEED
RAY_SEED = 20261213
# The target RMSE is reached by the first device at about 1 / TARGET_RMSE_FACTOR^2 of its samples
# (RMSE ~ spp^-1/2), so devices a little noisier than it still get there.
TARGET_RMSE_FACTOR = 1.5
# Devices agree within noise when their images differ from the first device's by at most what
# two independent renders of that noise would (sqrt 2 times its RMSE to the reference) and their
# own RMSE to the reference is no larger than the first one's, both up to AGREE_SLACK: the RMSE of
# one image is itself uncertain by several percent (more with fireflies).
AGREE_SLACK = 1.25


@dataclass(frozen=True)
class Settings:
    width: int | None  # None: the scene's own film size
    height: int | None
    spp: int  # samples per pixel of the timed render
    reference_time: float  # seconds of the reference render on the first device
    rays: int
    ray_reps: int
    local_sizes: tuple[int, ...]
    first_launch: bool  # also measure cold and cached first launches (native code generation)


# --quick: CI-sized (seconds on PoCL); full: what bench/device_portability.py runs.
QUICK = Settings(width=32, height=24, spp=8, reference_time=1.5, rays=1 << 15, ray_reps=3, local_sizes=(32, 64), first_launch=False)
FULL = Settings(width=None, height=None, spp=64, reference_time=120.0, rays=1 << 20, ray_reps=5, local_sizes=(16, 32, 64, 128, 256), first_launch=True)


def register(subparsers) -> None:
    b = subparsers.add_parser("bench", help="benchmarks")
    bsub = b.add_subparsers(dest="bench_command", required=True)
    d = bsub.add_parser("devices", help="the same workload on every OpenCL device and variant")
    d.add_argument("--scene", default=DEFAULT_SCENE, help=f"scene (default {DEFAULT_SCENE})")
    d.add_argument("--json", help="write the results here")
    d.add_argument("--quick", action="store_true", help="tiny image and few samples (seconds, for CI)")
    d.add_argument("--device", help="devices to bench (a --device spec list; default all)")
    d.add_argument("--method", default=DEFAULT_METHOD, help=f"method of the timed render (default {DEFAULT_METHOD})")
    d.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scene or method parameter")
    d.set_defaults(func=cmd_bench_devices)


# ---------------------------------------------------------------------------------------------
# build probe: a subprocess with empty caches


def _probe_main(spec: dict) -> dict:
    """Runs in the probe subprocess (see probe_build)."""
    scene = load_scene(spec["scene"], **spec["load"])
    dev = select_devices(spec["device"])[0]
    features = derive_features(scene, spec["method"], walk_fp64=spec["fp64"])
    cls = integrator_class(spec["method"], features)
    ctx, _ = context_and_queue(dev)
    gen = {"generated/scene_args.h": scenegpu.scene_args_header(features)}
    cold = program.build(ctx, dev, cls.entries, features.defines, generated=gen)
    cached = program.build(ctx, dev, cls.entries, features.defines, generated=gen)
    out = {"cold_s": cold.build_s, "cold_cache_hit": cold.cache_hit, "cached_s": cached.build_s, "cached_cache_hit": cached.cache_hit}
    if spec["first_launch"]:
        # The BVH builder's own kernel is compiled first, so that it does not count here.
        bvh.build(np.array([[[0, 0, 0], [1, 0, 0], [0, 1, 0]]], np.float32))
        out["first_launch_cold_s"] = warm_up(scene, spec["method"], dev)
        out["first_launch_cached_s"] = warm_up(scene, spec["method"], dev)
    return out


def probe_build(scene_arg: str, load_kw: dict, device_spec: str, method: str, fp64: bool, first_launch: bool) -> dict:
    """Cold and cached build times of the render program, measured in a subprocess whose
    causticl and PoCL caches start empty (and the NVIDIA driver's cache and PyOpenCL's own off:
    PyOpenCL keeps the binaries of other drivers, Intel's CPU runtime included, so their cold
    builds measured 0.1 s)."""
    spec = {"scene": scene_arg, "load": load_kw, "device": device_spec, "method": method, "fp64": fp64, "first_launch": first_launch}
    with tempfile.TemporaryDirectory(prefix="causticl-bench-cache-") as tmp:
        env = dict(os.environ, CAUSTICL_CACHE_DIR=tmp, POCL_CACHE_DIR=os.path.join(tmp, "pocl"), CUDA_CACHE_DISABLE="1", PYOPENCL_NO_CACHE="1")
        proc = subprocess.run([sys.executable, "-m", "causticl.commands.bench_devices", json.dumps(spec)], env=env, capture_output=True, text=True)
    if proc.returncode != 0:
        lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
        raise CausticlError(f"build probe failed: {lines[-1] if lines else 'exit status ' + str(proc.returncode)}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


# ---------------------------------------------------------------------------------------------
# rays


def ray_workload(bounds: np.ndarray, n: int, seed: int = RAY_SEED) -> tuple[np.ndarray, np.ndarray]:
    """n rays (float4 origins, directions): origins uniform in the scene's box, directions
    uniform on the sphere; the same rays for every device."""
    rng = np.random.default_rng(seed)
    lo, hi = np.asarray(bounds[0], np.float64), np.asarray(bounds[1], np.float64)
    o = np.zeros((n, 4), np.float32)
    d = np.zeros((n, 4), np.float32)
    o[:, :3] = lo + (hi - lo) * rng.random((n, 3))
    v = rng.normal(size=(n, 3))
    d[:, :3] = v / np.linalg.norm(v, axis=1, keepdims=True)
    return o, d


def measure_rays(ctx, queue, device, geometry, n: int, reps: int, local_sizes: tuple[int, ...]) -> list[dict]:
    """Closest-hit rays/s through `geometry` at each work-group size the kernel allows."""
    built = program.build(ctx, device, ["passes/trace_rays.cl"], geometry.defines())
    kernel = built.kernel("trace_rays")
    limit = int(kernel.get_work_group_info(cl.kernel_work_group_info.WORK_GROUP_SIZE, device.cl_device))
    o, d = ray_workload(geometry.bounds, n)
    mf = cl.mem_flags
    bo = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=o)
    bd = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=d)
    bout = cl.Buffer(ctx, mf.WRITE_ONLY, size=16 * n)
    gargs = geometry.device_buffers(ctx)
    out = []
    first_hits = None
    for ls in local_sizes:
        if ls > limit:
            out.append({"local_size": ls, "skipped": f"above the kernel's work-group limit {limit}"})
            continue
        gs = -(-n // ls) * ls
        args = (*gargs, bo, bd, bout, np.int32(n), np.int32(0))
        t0 = _time.perf_counter()
        kernel(queue, (gs,), (ls,), *args)
        queue.finish()
        first = _time.perf_counter() - t0
        times = []
        for _ in range(reps):
            t0 = _time.perf_counter()
            kernel(queue, (gs,), (ls,), *args)
            queue.finish()
            times.append(_time.perf_counter() - t0)
        hits = np.empty((n, 4), np.float32)
        cl.enqueue_copy(queue, hits, bout)
        queue.finish()
        prim = hits[:, 3].view(np.int32)
        if first_hits is None:
            first_hits = prim.copy()
        out.append({
            "local_size": ls,
            "rays_per_s": n / float(np.median(times)),
            "first_launch_s": first,
            "hit_fraction": float((prim >= 0).mean()),
            "same_hits_as_first_size": bool(np.array_equal(prim, first_hits)),
        })
    return out


# ---------------------------------------------------------------------------------------------
# the bench


def _variants(device) -> list[bool]:
    """walk_fp64 values to bench on `device`."""
    return [False, True] if device.has_fp64 else [False]


def _render_row(scene, method: str, dev, fp64: bool, settings: Settings, ref: np.ndarray):
    first_launch = warm_up(scene, method, dev)
    sess = open_session(scene, method, dev, walk_fp64=fp64)
    r = run_passes(sess, spp=settings.spp, seed=BENCH_SEED, reference=ref)
    s = r.stats
    m = s.get("manifold") or {}
    walks = int(m.get("walks", 0))
    it_mean = float(m.get("newton_iterations_mean", 0.0))
    t = s["time_s"]
    render = {
        "spp": s["spp"],
        "time_s": t,
        "rmse": s["error"]["rmse"],
        "relmse": s["error"]["relmse"],
        "walks": walks,
        "newton_iterations_mean": it_mean if m else None,
        "walks_per_s": walks / t if m and t > 0 else None,
        "newton_iterations_per_s": walks * it_mean / t if m and t > 0 else None,
        "samples_per_s": s["samples_per_second"],
        "nonfinite_samples": s["nonfinite_samples"],
        "build_s": s["build_s"],
        "cache_hit": s["cache_hit"],
        "features": s["features"],
        "progress": s["progress"],
    }
    return sess, r.image, render, first_launch


def bench_devices(scene_arg: str, settings: Settings, *, method: str = DEFAULT_METHOD, device_spec: str | None = None, overrides: dict | None = None, log=None) -> dict:
    """Runs the bench (module docstring) and returns what --json writes."""
    log = log or (lambda msg: None)
    overrides = dict(overrides or {})
    load_kw = {k: v for k, v in (("width", settings.width), ("height", settings.height)) if v}
    scene = load_scene(scene_arg, **load_kw, **overrides)
    # Unless named, a simulator is left out: it would take hours over the workload.
    devices = select_devices(device_spec) if device_spec else [d for d in list_devices() if not d.is_simulator]
    if not devices:
        raise InputError("--device: no device to bench")

    ref_method, ref_reason = reference_method(scene)
    log(f"reference: {ref_method} for {settings.reference_time:g} s on {devices[0].name} ({ref_reason})")
    ref_result = render(scene, method=ref_method, time=settings.reference_time, device=devices[0], seed=REFERENCE_SEED, progress=False)
    ref = ref_result.image
    out = {
        "scene": scene.name,
        "width": scene.width,
        "height": scene.height,
        "method": method,
        "spp": settings.spp,
        "seed": BENCH_SEED,
        "settings": asdict(settings),
        "version": __version__,
        "render_local_size": program.LOCAL_SIZE,
        "reference": {"method": ref_method, "why": ref_reason, "spp": ref_result.stats["spp"], "time_s": ref_result.stats["time_s"], "seed": REFERENCE_SEED, "device": devices[0].spec},
        "devices": [],
        "results": [],
    }
    first_image = None
    for dev in devices:
        entry = {"device": dev.info(), "rays": None}
        out["devices"].append(entry)
        for fp64 in _variants(dev):
            row = {"device": dev.spec, "device_name": dev.name, "walk": "fp64" if fp64 else "fp32"}
            out["results"].append(row)
            log(f"{dev.spec} {dev.name} [{row['walk']} walk]: build probe")
            try:
                row["build"] = probe_build(scene_arg, {**load_kw, **overrides}, dev.spec, method, fp64, settings.first_launch)
                log(f"{dev.spec} [{row['walk']}]: {method} render, {settings.spp} spp")
                sess, image, row["render"], row["first_launch_s"] = _render_row(scene, method, dev, fp64, settings, ref)
                if entry["rays"] is None:
                    log(f"{dev.spec}: rays")
                    integ = sess.integrator
                    entry["rays"] = measure_rays(integ.ctx, integ.queue, dev, sess.devscene.geometry, settings.rays, settings.ray_reps, settings.local_sizes)
            except (CausticlError, cl.Error) as exc:  # a device that fails is reported, the others still run
                row["error"] = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
                log(f"{dev.spec} [{row['walk']}]: failed: {row['error']}")
                continue
            at_default = [r for r in entry["rays"] or [] if r.get("local_size") == program.LOCAL_SIZE and "rays_per_s" in r]
            row["rays_per_s"] = at_default[0]["rays_per_s"] if at_default else None
            if first_image is None:
                first_image = image
                out["target_rmse"] = TARGET_RMSE_FACTOR * row["render"]["rmse"]
                out["first"] = {"device": dev.spec, "walk": row["walk"], "rmse": row["render"]["rmse"]}
            row["rmse_to_first"] = rmse(image, first_image)
            row["time_to_target_s"] = time_to_rmse(row["render"]["progress"], out["target_rmse"])
    first_rmse = out.get("first", {}).get("rmse")
    for row in out["results"]:
        if "render" not in row or not first_rmse:
            continue
        own = row["render"]["rmse"]
        row["portability_ratio"] = row["rmse_to_first"] / own if own > 0 else None
        row["agrees"] = bool(row["rmse_to_first"] <= math.sqrt(2.0) * AGREE_SLACK * first_rmse and own <= AGREE_SLACK * first_rmse)
    return out


# ---------------------------------------------------------------------------------------------
# output


def _fmt(v, spec: str, none: str = "-") -> str:
    return none if v is None else format(v, spec)


def format_table(res: dict) -> list[str]:
    ref = res["reference"]
    lines = [
        f"scene {res['scene']} {res['width']}x{res['height']}; timed render: {res['method']}, {res['spp']} spp, seed {res['seed']}; "
        f"reference: {ref['method']} {ref['spp']} spp ({ref['time_s']:.1f} s) on {ref['device']}; target RMSE {_fmt(res.get('target_rmse'), '.4g')}",
    ]
    head = (
        f"{'device':<34} {'walk':<4} {'build cold':>10} {'cached':>7} {'launch cold':>11} {'warm':>6} {'Mrays/s':>8} {'walks/s':>9} "
        f"{'Newton it/s':>11} {'t(target)':>9} {'RMSE ref':>9} {'RMSE 1st':>9} {'ratio':>6} agree"
    )
    lines += [head, "-" * len(head)]
    for row in res["results"]:
        name = f"{row['device']} {row['device_name']}"[:34]
        if "error" in row:
            lines.append(f"{name:<34} {row['walk']:<4} failed: {row['error']}")
            continue
        b, r = row["build"], row["render"]
        mrays = row["rays_per_s"] / 1e6 if row.get("rays_per_s") else None
        t_target = row.get("time_to_target_s")
        launch_cold = b.get("first_launch_cold_s")
        lines.append(
            f"{name:<34} {row['walk']:<4} {b['cold_s']:>9.2f}s {b['cached_s']:>6.2f}s {(_fmt(launch_cold, '.2f') + 's') if launch_cold is not None else '-':>11} "
            f"{row['first_launch_s']:>5.2f}s {_fmt(mrays, '8.2f'):>8} {_fmt(r['walks_per_s'], '9.3g'):>9} {_fmt(r['newton_iterations_per_s'], '11.3g'):>11} "
            f"{(_fmt(t_target, '.3g') + 's') if t_target is not None else 'not hit':>9} "
            f"{r['rmse']:>9.4g} {row['rmse_to_first']:>9.4g} {_fmt(row.get('portability_ratio'), '6.3g'):>6} {'yes' if row.get('agrees') else 'NO'}"
        )
    for entry in res["devices"]:
        if not entry["rays"]:
            continue
        parts = []
        for r in entry["rays"]:
            if "skipped" in r:
                parts.append(f"{r['local_size']}: skipped")
            else:
                parts.append(f"{r['local_size']}: {r['rays_per_s'] / 1e6:.2f} M/s (first launch {r['first_launch_s']:.2f} s)")
        lines.append(f"rays by work-group size on {entry['device']['spec']} {entry['device']['name']}: " + ", ".join(parts))
    if any(e["device"]["platform"].lower().startswith("portable computing language") for e in res["devices"]):
        lines.append("(PoCL builds native code for a kernel, and a work-group function for each local size, at first launch: see the launch times)")
    lines.append("build: program from source with empty caches (cold) and from causticl's cache; launch cold: first 8x8 render with empty caches; warm: with this machine's caches")
    return lines


def cmd_bench_devices(args) -> int:
    settings = QUICK if args.quick else FULL
    log = lambda msg: print(f"bench: {msg}", file=sys.stderr)  # noqa: E731
    res = bench_devices(args.scene, settings, method=args.method, device_spec=args.device, overrides=parse_sets(args.set), log=log)
    for line in format_table(res):
        print(line)
    if args.json:
        write_json(args.json, res)
    failed = [r for r in res["results"] if "error" in r]
    return EXIT_DEVICE if failed and len(failed) == len(res["results"]) else EXIT_OK


if __name__ == "__main__":  # the build probe (probe_build runs this in a subprocess)
    print(json.dumps(_probe_main(json.loads(sys.argv[1]))))
