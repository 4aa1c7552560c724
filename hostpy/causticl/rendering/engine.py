"""`causticl.render` and what it stands on: scene -> program + device buffers -> passes -> film -> result and stats."""

from __future__ import annotations

import math
import signal
import sys
import threading
import time as _time
from dataclasses import dataclass, field

import numpy as np

from causticl.version import __version__
from causticl.errors import InputError
from causticl.opencl import program
from causticl.opencl.context import context_and_queue
from causticl.opencl.device import select_devices
from causticl.rendering.film import Film, relmse, rmse
from causticl.scene import checks
from causticl.scene.model import Scene
from causticl.upload import scenegpu
from causticl.upload.features import FeatureSet, derive_features

# Samples (pixels x spp) in a full-size pass: about a quarter second of path tracing on two CPU
# cores, short enough that a time budget is met closely and the progress bar moves, long enough
# that launch and read-back overheads stay negligible. Pass sizes depend only on this, the image size and
# the samples already done, never on timing, so a render with a sample budget is partitioned
# the same way every time: same seed, same image, bitwise, also when resumed or split.
PASS_SAMPLES = 1 << 19
DEFAULT_SPP = 16
# Error-vs-time samples (design 6): one after the first pass, then each time the elapsed time
# has doubled, and one at the end.
PROGRESS_GROWTH = 2.0
# Tile size under a time budget: a tenth of a second or so of the slowest method on two cores.
TIME_TILE_PIXELS = 1 << 13
MAX_SPP = checks.MAX_SPP  # far beyond any render; guards integer sample offsets


def integrator_class(method: str, features):
    """The integrator for a method; a scene without specular casters needs no SMS at all."""
    from causticl.integrators.base import PassIntegrator

    if method == "pt" or not features.has("SMS"):
        return PassIntegrator
    from causticl.integrators import sms

    return sms.integrator_for(method)


def next_pass_spp(done: int, num_pixels: int) -> int:
    """Samples per pixel of the next pass: doubling from 1 (a first image fast) up to the cap."""
    cap = max(1, PASS_SAMPLES // max(num_pixels, 1))
    return max(1, min(done, cap))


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
        from causticl.imageio import read_image

        ref = read_image(str(reference))
    ref = np.asarray(ref, dtype=np.float32)[..., :3]
    if ref.shape[:2] != (height, width):
        raise InputError(f"--reference: image is {ref.shape[1]}x{ref.shape[0]}, the render is {width}x{height}")
    return ref


@dataclass
class Session:
    """A scene made ready on one device for one method: program, buffers, integrator."""

    scene: Scene
    method: str
    device: object
    features: object
    built: object
    devscene: object
    integrator: object
    extra_plan: list
    ctx: object = None
    prime_s: float = 0.0  # first launch of every kernel (the driver's native code generation)

    @property
    def device_bytes(self) -> int:
        return self.devscene.nbytes + sum(b for _, b in self.extra_plan) + self.integrator.dynamic_bytes()


def build_program(scene: Scene, method: str, dev, ctx, *, caustics_layer=False, walk_fp64=False, temporal=False, extra_defines=None):
    """The build step of a render alone: (features, integrator class, BuiltProgram) of (scene,
    method) on `dev`, through the build cache; causticl.commands.warm builds ahead of time with it.

    extra_defines: switches forced on beside the derived ones. Only bench/specialization.py passes
    it (to time an everything-enabled program against the specialised one); renders never do."""
    features = derive_features(scene, method, caustics_layer=caustics_layer, walk_fp64=walk_fp64, temporal=temporal)
    if extra_defines:
        features = FeatureSet(features.method, {**features.defines, **extra_defines})
    cls = integrator_class(method, features)
    built = program.build(ctx, dev, cls.entries, features.defines, generated={"generated/scene_args.h": scenegpu.scene_args_header(features)})
    return features, cls, built


def open_session(
    scene: Scene,
    method: str,
    device=None,
    *,
    caustics_layer=False,
    walk_fp64=False,
    temporal=False,
    progress=False,
    verbose=False,
    log=None,
    frame: int = 0,
    normalmap_cache: dict | None = None,
    extra_defines: dict | None = None,
) -> Session:
    """extra_defines: see build_program (bench/specialization.py only)."""
    log = log or (lambda msg: print(msg, file=sys.stderr))
    dev = select_devices(device)[0] if not hasattr(device, "cl_device") else device
    ctx, queue = context_and_queue(dev)
    if progress:
        log(f"compiling kernels for {dev.name}...")
    features, cls, built = build_program(
        scene, method, dev, ctx, caustics_layer=caustics_layer, walk_fp64=walk_fp64, temporal=temporal, extra_defines=extra_defines
    )
    host = scenegpu.host_scene(scene, features, frame=frame, normalmap_cache=normalmap_cache)
    extra_plan = cls.pass_plan(scene, features)
    # Before anything is allocated on the device (the BVH build included): the scene and pass
    # buffers; then once more with the BVH's actual size.
    scenegpu.check_plan(scenegpu.scene_buffer_plan(host, features), dev, extra_plan)
    devscene = scenegpu.upload(host, features, ctx, dev)
    scenegpu.check_plan(devscene.plan, dev, extra_plan)
    if verbose:
        log("features: " + " ".join(features.names))
        for name, nbytes in devscene.plan + extra_plan:
            log(f"  buffer {name:<24} {nbytes:>12} bytes")
    integ = cls(ctx, queue, built, devscene, features, scene)
    tp = _time.perf_counter()
    integ.prime()
    return Session(scene, method, dev, features, built, devscene, integ, extra_plan, ctx, _time.perf_counter() - tp)


def next_frame(sess: Session, scene: Scene, *, frame: int, normalmap_cache: dict | None = None) -> None:
    """Moves a session on to the next frame of a sequence: same program, the frame's buffers."""
    features = derive_features(
        scene, sess.method, caustics_layer=sess.features.has("CAUSTICS_LAYER"), walk_fp64=sess.features.has("WALK_FP64"), temporal=sess.features.has("TEMPORAL")
    )
    if features.defines != sess.features.defines:
        raise InputError(f"frame {frame}: the animation changes the scene's feature set ({' '.join(features.names)}), which a sequence cannot")
    host = scenegpu.host_scene(scene, features, frame=frame, normalmap_cache=normalmap_cache)
    sess.devscene = scenegpu.upload(host, features, sess.ctx, sess.device)
    sess.scene = scene
    sess.integrator.new_frame(scene, sess.devscene)


def check_budget(spp, time, seed) -> None:
    """Refuses sample budgets, time budgets and seeds the passes cannot honour, before any build."""
    if spp is not None and (isinstance(spp, bool) or not isinstance(spp, (int, np.integer)) or not 1 <= spp <= MAX_SPP):
        raise InputError(f"--spp: {spp} is outside 1..{MAX_SPP} (the limit on samples per pixel)")
    if time is not None and not (isinstance(time, (int, float, np.number)) and time > 0 and math.isfinite(time)):
        raise InputError(f"--time: {time} is not a positive number of seconds")
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= seed <= checks.UINT32_MAX):
        raise InputError(f"--seed: {seed} is outside 0..{checks.UINT32_MAX} (the kernels' 32-bit seed)")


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
    checkpoint: tuple | None = None,
    resume=None,
    split_devices: int | None = None,
) -> RenderResult:
    """Renders `scene` (design 5.2). checkpoint=(path, seconds) saves the film periodically and
    on interruption; resume=path continues a checkpointed render. `device` may name several
    devices (or `all`), and split_devices=N splits each CPU device into N sub-devices: they
    render the frame together (causticl.rendering.multidevice)."""
    method = method or scene.render.method
    seed = scene.render.seed if seed is None else seed
    if spp is None and time is None:
        spp = scene.render.spp or DEFAULT_SPP
        time = scene.render.time
    check_budget(spp, time, seed)
    ref = load_reference(reference, scene.width, scene.height)
    devices = [device] if hasattr(device, "cl_device") else select_devices(device, split_devices)
    kw = dict(caustics_layer=caustics_layer, walk_fp64=walk_fp64, progress=progress, verbose=verbose)
    if len(devices) > 1:
        from causticl.rendering.multidevice import open_group

        group = open_group(scene, method, devices, open_session, log=log, **kw)
        return run_passes(group.sessions[0], spp=spp, time=time, seed=seed, reference=ref, progress=progress, checkpoint=checkpoint, resume=resume, group=group)
    sess = open_session(scene, method, devices[0], log=log, **kw)
    return run_passes(sess, spp=spp, time=time, seed=seed, reference=ref, progress=progress, checkpoint=checkpoint, resume=resume)


class StopRequest:
    """SIGINT and SIGTERM while passes run: the first asks the loop to stop once the pass in
    flight has ended, so that the film, the stats and any checkpoint hold whole passes only (a
    checkpoint written mid-pass would make --resume count part of a pass twice); a second one
    stops at once. Only signals that already interrupt Python code (Ctrl-C's default handler,
    the CLI's SIGTERM handler) are deferred; ignored or process-killing ones are left alone, and
    outside the main thread nothing changes."""

    def __init__(self):
        self.requested = False
        self._saved: dict = {}

    def _handler(self, signum, frame):
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True

    def __enter__(self) -> "StopRequest":
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                old = signal.getsignal(sig)
                if callable(old):
                    self._saved[sig] = old
                    signal.signal(sig, self._handler)
        return self

    def __exit__(self, *exc) -> bool:
        for sig, old in self._saved.items():
            signal.signal(sig, old)
        self._saved.clear()
        return False


def identity(sess: "Session", seed: int) -> dict:
    """What a checkpoint of this render must match to be resumed by it."""
    s = sess.scene
    return {"scene": s.name, "method": sess.method, "seed": int(seed), "width": s.width, "height": s.height, "features": sess.features.names}


def run_passes(
    sess: Session,
    *,
    spp=None,
    time=None,
    seed=0,
    reference=None,
    progress=False,
    film: Film | None = None,
    checkpoint: tuple | None = None,
    resume=None,
    group=None,
) -> RenderResult:
    """Renders passes until the sample or time budget is spent (or Ctrl-C); the film is valid
    after every pass. With a device group, its devices share every pass. checkpoint: (path, seconds) to save the film every so often (and on
    Ctrl-C); resume: a checkpoint path to continue from."""
    scene, integ, dev, built, features = sess.scene, sess.integrator, sess.device, sess.built, sess.features
    ref = reference
    method = sess.method
    film = film or Film(scene.width, scene.height, features.has("CAUSTICS_LAYER"))
    npix = scene.width * scene.height
    # Under a time budget the passes are cut into smaller tiles, so that a slow method can stop
    # within a tile of the budget instead of finishing a pass far past it.
    tiles = integ.tiles(TIME_TILE_PIXELS if time is not None else None)
    elapsed_before = 0.0
    if resume is not None:
        from causticl.rendering import checkpoint as ckpt

        film_state, integ_state, elapsed_before = ckpt.load(resume, identity(sess, seed))
        if spp is not None and int(film_state["spp"]) > spp:
            raise InputError(f"--resume: {resume} already holds {film_state['spp']} spp, more than the {spp} asked for")
        film.load_state(film_state)
        integ.load_state(integ_state)
    last_save = _time.perf_counter()

    def save_checkpoint(elapsed):
        from causticl.rendering import checkpoint as ckpt

        ckpt.save(checkpoint[0], film, integ.state(), identity(sess, seed), elapsed_before + elapsed)

    bar = _progress_bar(progress, spp, time)
    samples: list[dict] = []
    interrupted = False
    t0 = _time.perf_counter()
    next_sample_t = 0.0
    spp_start = film.spp
    per_spp = 0.0
    in_pass = torn = False
    partial_tiles = 0
    stop = StopRequest()

    def past_budget() -> bool:
        nonlocal next_sample_t
        if film.spp == 0:
            return False  # the first pass always completes: every pixel gets a sample
        el = _time.perf_counter() - t0
        if ref is not None and el >= next_sample_t:
            samples.append({"time_s": el, "spp": film.spp, "rmse": rmse(film.image(), ref)})
            next_sample_t = el * PROGRESS_GROWTH
        return el >= time
    try:
        stop.__enter__()
        while True:
            elapsed = _time.perf_counter() - t0
            if stop.requested:
                interrupted = True
                break
            if spp is not None and film.spp >= spp:
                break
            if time is not None and elapsed >= time:
                break
            n = next_pass_spp(film.spp, npix)
            if spp is not None:
                n = min(n, spp - film.spp)
            elif time is not None and film.spp > spp_start:
                # Under a time budget only: do not start a pass that cannot end in time.
                n = max(1, min(n, int((time - elapsed) / max(per_spp, 1e-9))))
            tp = _time.perf_counter()
            in_pass = True
            if group is not None:
                group.run_pass(film, film.spp, n, seed)
                done_tiles = len(tiles)
            else:
                done_tiles = integ.run_pass(film, tiles, film.spp, n, seed, until=past_budget if time is not None else None)
            in_pass = False
            if done_tiles < len(tiles):
                # The budget ran out inside the pass: the tiles done keep their samples (the film
                # normalises per pixel); spp counts whole passes.
                partial_tiles = done_tiles
                break
            film.spp += n
            dt = _time.perf_counter() - tp
            elapsed = _time.perf_counter() - t0
            per_spp = dt / n
            if checkpoint is not None and _time.perf_counter() - last_save >= checkpoint[1]:
                save_checkpoint(elapsed)
                last_save = _time.perf_counter()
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
        # A second signal: the pass in flight may have reached part of the film only.
        interrupted, torn = True, in_pass
    finally:
        stop.__exit__()
    render_s = _time.perf_counter() - t0
    if checkpoint is not None and interrupted and not torn:
        save_checkpoint(render_s)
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
        "build_s": built.build_s + sess.prime_s,
        "cache_hit": built.cache_hit,
        "features": features.names,
        "device_bytes": sum(x.device_bytes for x in group.sessions) if group is not None else sess.device_bytes,
        "nonfinite_samples": film.nonfinite,
        "samples_per_second": (film.spp - spp_start) * npix / render_s if render_s > 0 else 0.0,
        "version": __version__,
        "interrupted": interrupted,
    }
    if partial_tiles:
        stats["partial_pass_tiles"] = partial_tiles  # tiles of the last, unfinished pass
    if torn:
        stats["torn_pass"] = True  # stopped inside a pass: the last pass reached part of the film
    if group is not None:
        from causticl.integrators.sms import merged_method_stats

        stats.update(merged_method_stats([x.integrator for x in group.sessions]))
        stats.update(group.stats())
    else:
        stats.update(integ.method_stats())
    if ref is not None:
        final = {"time_s": render_s, "spp": film.spp, "rmse": rmse(image, ref)}
        # The curve ends at the final image: a sample taken right at the end is replaced by it.
        if samples and samples[-1]["spp"] == film.spp and render_s - samples[-1]["time_s"] < 1e-3:
            samples[-1] = final
        else:
            samples.append(final)
        stats["error"] = {"rmse": final["rmse"], "relmse": relmse(image, ref)}
        stats["progress"] = samples
    return RenderResult(image, stats, film.caustic_image(), interrupted, film)
