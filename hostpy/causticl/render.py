"""`causticl.render`: scene -> program + device buffers -> passes -> film -> result and stats."""

from __future__ import annotations

import math
import sys
import time as _time
from dataclasses import dataclass, field

import numpy as np

from . import __version__, program, scenegpu
from .clcontext import context_and_queue
from .device import select_devices
from .errors import InputError
from .features import derive_features
from .film import Film, relmse, rmse
from .scene.model import Scene

# A pass should take about this long: short enough that a time budget is met closely and the
# progress bar moves, long enough that launch and read-back overheads stay negligible.
TARGET_PASS_S = 0.25
DEFAULT_SPP = 16
# Error-vs-time samples (design 6): one after the first pass, then each time the elapsed time
# has doubled, and one at the end.
PROGRESS_GROWTH = 2.0
MAX_SPP = 1 << 24  # far beyond any render; guards integer sample offsets


def integrator_class(method: str, features):
    """The integrator for a method; a scene without specular casters needs no SMS at all."""
    from .integrators.base import PassIntegrator

    if method == "pt" or not features.has("SMS"):
        return PassIntegrator
    from .integrators import sms

    return sms.integrator_for(method)


@dataclass
class RenderResult:
    image: np.ndarray
    stats: dict
    caustic: np.ndarray | None = None
    interrupted: bool = False
    film: Film | None = field(default=None, repr=False)


def _progress_bar(enabled: bool, spp: int | None, time_budget: float | None):
    if not enabled:
        return None
    from tqdm import tqdm

    if time_budget is not None:
        return tqdm(total=round(time_budget, 1), unit="s", file=sys.stderr, desc="rendering", bar_format="{l_bar}{bar}| {n:.1f}/{total:.1f}s {postfix}")
    return tqdm(total=spp, unit="spp", file=sys.stderr, desc="rendering")


def load_reference(reference, width: int, height: int) -> np.ndarray | None:
    if reference is None:
        return None
    if isinstance(reference, np.ndarray):
        ref = reference
    else:
        from .imageio import read_image

        ref = read_image(str(reference))
    ref = np.asarray(ref, dtype=np.float32)[..., :3]
    if ref.shape[:2] != (height, width):
        raise InputError(f"--reference: image is {ref.shape[1]}x{ref.shape[0]}, the render is {width}x{height}")
    return ref


def render(
    scene: Scene,
    method: str | None = None,
    spp: int | None = None,
    time: float | None = None,
    device=None,
    seed: int | None = None,
    reference=None,
    progress: bool = True,
    caustics_layer: bool = False,
    walk_fp64: bool = False,
    verbose: bool = False,
    log=None,
) -> RenderResult:
    method = method or scene.render.method
    seed = scene.render.seed if seed is None else seed
    if spp is None and time is None:
        spp = scene.render.spp or DEFAULT_SPP
        time = scene.render.time
    if spp is not None and not (1 <= spp <= MAX_SPP):
        raise InputError(f"--spp: {spp} is outside 1..{MAX_SPP}")
    if time is not None and not (time > 0 and math.isfinite(time)):
        raise InputError(f"--time: {time} is not a positive number of seconds")
    log = log or (lambda msg: print(msg, file=sys.stderr))
    ref = load_reference(reference, scene.width, scene.height)

    dev = select_devices(device)[0] if not hasattr(device, "cl_device") else device
    features = derive_features(scene, method, caustics_layer=caustics_layer, walk_fp64=walk_fp64)
    cls = integrator_class(method, features)
    ctx, queue = context_and_queue(dev)
    if progress:
        log(f"compiling kernels for {dev.name}...")
    host = scenegpu.host_scene(scene, features)
    built = program.build(ctx, dev, cls.entries, features.defines, generated={"generated/scene_args.h": scenegpu.scene_args_header(features)})
    devscene = scenegpu.upload(host, features, ctx, dev)
    extra_plan = cls.pass_plan(scene, features)
    scenegpu.check_plan(devscene.plan, dev, extra_plan)
    if verbose:
        log("features: " + " ".join(features.names))
        for name, nbytes in devscene.plan + extra_plan:
            log(f"  buffer {name:<24} {nbytes:>12} bytes")
    integ = cls(ctx, queue, built, devscene, features, scene)
    film = Film(scene.width, scene.height, caustics_layer)
    npix = scene.width * scene.height

    bar = _progress_bar(progress, spp, time)
    samples: list[dict] = []
    interrupted = False
    t0 = _time.perf_counter()
    next_sample_t = 0.0
    spp_pass = 1
    try:
        while True:
            elapsed = _time.perf_counter() - t0
            if spp is not None and film.spp >= spp:
                break
            if time is not None and elapsed >= time:
                break
            n = spp_pass
            if spp is not None:
                n = min(n, spp - film.spp)
            tp = _time.perf_counter()
            integ.run_pass(film, 0, npix, film.spp, n, seed)
            film.spp += n
            dt = _time.perf_counter() - tp
            elapsed = _time.perf_counter() - t0
            # Size the next pass from this one's throughput, and never past a time budget.
            per_spp = dt / n
            want = TARGET_PASS_S / max(per_spp, 1e-9)
            if time is not None:
                want = min(want, max((time - elapsed) / max(per_spp, 1e-9), 1.0))
            spp_pass = int(max(1, min(want, 2 * n + 1, MAX_SPP)))
            if ref is not None and elapsed >= next_sample_t:
                samples.append({"time_s": elapsed, "spp": film.spp, "rmse": rmse(film.image(), ref)})
                next_sample_t = elapsed * PROGRESS_GROWTH
            if bar is not None:
                if time is not None:
                    bar.n = round(min(elapsed, time), 1)
                else:
                    bar.n = film.spp
                bar.set_postfix_str(f"{film.spp} spp, {film.spp * npix / max(elapsed, 1e-9) / 1e6:.2f} Msamples/s")
                bar.refresh()
    except KeyboardInterrupt:
        interrupted = True
    render_s = _time.perf_counter() - t0
    if bar is not None:
        bar.close()
    image = film.image()
    stats = {
        "scene": scene.name,
        "method": method,
        "width": scene.width,
        "height": scene.height,
        "spp": film.spp,
        "seed": seed,
        "device": dev.stats_info(),
        "time_s": render_s,
        "build_s": built.build_s,
        "cache_hit": built.cache_hit,
        "features": features.names,
        "device_bytes": devscene.nbytes + sum(b for _, b in extra_plan),
        "nonfinite_samples": film.nonfinite,
        "samples_per_second": film.spp * npix / render_s if render_s > 0 else 0.0,
        "version": __version__,
        "interrupted": interrupted,
    }
    stats.update(integ.method_stats())
    if ref is not None:
        final = {"time_s": render_s, "spp": film.spp, "rmse": rmse(image, ref)}
        if not samples or samples[-1]["spp"] != film.spp:
            samples.append(final)
        else:
            samples[-1] = final
        stats["error"] = {"rmse": final["rmse"], "relmse": relmse(image, ref)}
        stats["progress"] = samples
    return RenderResult(image, stats, film.caustic_image(), interrupted, film)
