"""`causticl.render` and what it stands on: scene -> program + device buffers -> passes -> film -> result and stats."""

from __future__ import annotations

import math
import signal
import sys
import threading
import time as _time
import warnings
from dataclasses import dataclass, field

import numpy as np
import pyopencl as cl

from causticl.errors import InputError, InputWarning
from causticl.imageio import read_image
from causticl.integrators.base import PassIntegrator
from causticl.integrators.registry import integrator_class
from causticl.opencl import cache, program
from causticl.opencl.context import context_and_queue
from causticl.opencl.device import Device, select_devices
from causticl.opencl.program import BuiltProgram
from causticl.rendering import checkpoint as ckpt
from causticl.rendering.film import Film, relmse, rmse
from causticl.rendering.multidevice import DeviceGroup, open_group
from causticl.scene import checks
from causticl.scene.model import Scene
from causticl.scene.precision import float32_walk_warning
from causticl.upload import scenegpu
from causticl.upload.features import FeatureSet, derive_features
from causticl.upload.scenegpu import DeviceScene
from causticl.version import __version__

# Samples (pixels x spp) in a full-size pass: about a quarter second of path tracing on two CPU
# cores, short enough that a time budget is met closely and the progress bar moves, long enough
# that launch and read-back overheads stay negligible. Pass sizes depend only on this, the image size and
# the samples already done, never on timing, so a render with a sample budget is partitioned
# the same way every time: same seed, same image, bitwise, also when resumed or split.
PASS_SAMPLES = 1 << 19
DEFAULT_SPP = 16
# Error-vs-time samples (the error curves of `causticl compare`): one after the first pass, then
# each time the elapsed time has doubled, and one at the end.
PROGRESS_GROWTH = 2.0
# Tile size under a time budget: a tenth of a second or so of the slowest method on two cores.
TIME_TILE_PIXELS = 1 << 13
MAX_SPP = checks.MAX_SPP  # far beyond any render; guards integer sample offsets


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
    # What the geometry clamp removed per pixel (with the caustics layer, SMS methods).
    clamped: np.ndarray | None = None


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
        ref, name = reference, "--reference"
    else:
        name = f"--reference {reference}"
        if not str(reference).lower().endswith(".exr"):
            raise InputError(f"{name}: a reference must be a linear EXR image (a PNG is tone-mapped and clipped)")
        ref = read_image(str(reference))
    ref = np.asarray(ref, dtype=np.float32)[..., :3]
    if ref.ndim != 3 or ref.shape[:2] != (height, width):
        raise InputError(f"{name}: image is {ref.shape[1] if ref.ndim > 1 else '?'}x{ref.shape[0]}, the render is {width}x{height}")
    bad = int((~np.isfinite(ref)).any(axis=-1).sum())
    if bad:
        raise InputError(f"{name}: {bad} of its {width * height} pixels are not finite (NaN or Inf)")
    return ref


def film_for(scene: Scene, features: FeatureSet) -> Film:
    """The film of a render with these switches: its layers and outlier cascades."""
    sms = features.has("SMS")
    r = scene.render
    return Film(
        scene.width,
        scene.height,
        features.has("CAUSTICS_LAYER"),
        clamped_layer=sms and features.has("CAUSTICS_LAYER"),
        cascades=features.defines.get("OUTLIER_CASCADES", 0) if sms else 0,
        outlier_min=r.outlier_min,
        outlier_base=r.outlier_base,
    )


@dataclass
class Session:
    """A scene made ready on one device for one method: program, buffers, integrator."""

    scene: Scene
    method: str
    device: Device
    features: FeatureSet
    built: BuiltProgram
    devscene: DeviceScene
    integrator: PassIntegrator
    extra_plan: list[tuple[str, int]]
    ctx: cl.Context | None = None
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


def check_scene(scene: Scene, method) -> str:
    """The API boundary's validation of a scene it is handed (causticl.scene.checks, the same
    as a file gets) and of the method; warns once of a scene without any light's power.
    Returns the method to use."""
    where = checks.where_of(scene)
    with np.errstate(over="ignore", invalid="ignore", divide="ignore", under="ignore"):
        checks.validate_scene(scene, where)
    method = scene.render.method if method is None else method
    if method not in checks.METHODS:
        raise InputError(checks.one_line(f"method {method!r}: must be one of {', '.join(checks.METHODS)}"))
    msg = checks.light_warning(scene, where)
    if msg is not None:
        warnings.warn(msg, InputWarning, stacklevel=3)
    return method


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
    validated: bool = False,
) -> Session:
    """extra_defines: see build_program (bench/specialization.py only). validated: the caller
    has checked the scene already (check_scene)."""
    if not validated:
        method = check_scene(scene, method)
    log = log or (lambda msg: print(msg, file=sys.stderr))
    dev = select_devices(device)[0] if not hasattr(device, "cl_device") else device
    ctx, queue = context_and_queue(dev)
    if progress:
        log(f"compiling kernels for {dev.name}...")
    features, cls, built = build_program(
        scene, method, dev, ctx, caustics_layer=caustics_layer, walk_fp64=walk_fp64, temporal=temporal, extra_defines=extra_defines
    )
    if features.has("SMS") and not features.has("WALK_FP64"):
        warn_float32_walks(scene)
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
    with cache.build_lock():  # the first launches compile into PoCL's cache too
        integ.prime()
    return Session(scene, method, dev, features, built, devscene, integ, extra_plan, ctx, _time.perf_counter() - tp)


def warn_float32_walks(scene: Scene) -> None:
    """One warning line where float32 walks cannot resolve the scene's casters (scene/precision.py)."""
    import warnings

    msg = float32_walk_warning(scene)
    if msg:
        warnings.warn(msg, RuntimeWarning, stacklevel=3)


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
    if spp is not None and not checks.is_int(spp):
        raise InputError(checks.one_line(f"--spp: {spp!r} is not an integer (samples per pixel)"))
    if spp is not None and not 1 <= spp <= MAX_SPP:
        raise InputError(f"--spp: {spp} is outside 1..{MAX_SPP} (the limit on samples per pixel)")
    if time is not None and not (isinstance(time, (int, float, np.number)) and time > 0 and math.isfinite(time)):
        raise InputError(f"--time: {time} is not a positive number of seconds")
    if seed is not None and (not checks.is_int(seed) or not 0 <= seed <= checks.UINT32_MAX):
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
    """Renders `scene` with `method` (default: the scene's) to a sample budget `spp` or a time
    budget `time` in seconds (default: the scene's, else DEFAULT_SPP). checkpoint=(path, seconds) saves the film periodically and
    on interruption; resume=path continues a checkpointed render. `device` may name several
    devices (or `all`), and split_devices=N splits each CPU device into N sub-devices: they
    render the frame together (causticl.rendering.multidevice)."""
    method = check_scene(scene, method)
    seed = scene.render.seed if seed is None else seed
    if spp is None and time is None:
        spp = scene.render.spp or DEFAULT_SPP
        time = scene.render.time
    check_budget(spp, time, seed)
    ref = load_reference(reference, scene.width, scene.height)
    devices = [device] if hasattr(device, "cl_device") else select_devices(device, split_devices)
    kw = dict(caustics_layer=caustics_layer, walk_fp64=walk_fp64, progress=progress, verbose=verbose, validated=True)
    if len(devices) > 1:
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
    """What a checkpoint of this render must match to be resumed by it (its content included)."""
    return ckpt.render_identity(sess.scene, sess.method, seed, sess.features.names)


class _PassLoop:
    """One run of passes over a session (run_passes): the budgets, the film, the error curve,
    the checkpoints and the state an interruption leaves behind."""

    def __init__(self, sess: Session, film: Film, *, spp, time, seed, reference, checkpoint, group: DeviceGroup | None):
        self.sess, self.film, self.group = sess, film, group
        self.spp, self.time, self.seed, self.ref, self.checkpoint = spp, time, seed, reference, checkpoint
        self.integ = sess.integrator
        self.npix = sess.scene.width * sess.scene.height
        # Under a time budget the passes are cut into smaller tiles, so that a slow method can stop
        # within a tile of the budget instead of finishing a pass far past it.
        self.tiles = self.integ.tiles(TIME_TILE_PIXELS if time is not None else None)
        self.elapsed_before = 0.0
        self.samples: list[dict] = []  # the error curve against the reference
        self.next_sample_t = 0.0
        self.per_spp = 0.0
        self.in_pass = self.torn = self.interrupted = False
        self.partial_tiles = 0
        self.t0 = self.last_save = _time.perf_counter()
        self.spp_start = film.spp
        # Computed once: the content hash reads the files the model names (mesh files).
        self.identity = identity(sess, seed)

    def integrators(self) -> list:
        return [x.integrator for x in self.group.sessions] if self.group is not None else [self.integ]

    def resume(self, path) -> None:
        film_state, states, self.elapsed_before = ckpt.load(path, self.identity)
        if self.spp is not None and int(film_state["spp"]) > self.spp:
            raise InputError(f"--resume: {path} already holds {film_state['spp']} spp, more than the {self.spp} asked for")
        self.film.load_state(film_state)
        integs = self.integrators()
        if len(states) != len(integs):
            # Another number of devices: the counters are sums, so the first session takes them all.
            # Per-session state that does not add up (reuse's records, one pool per device) is
            # left out: the method makes it again (phase 1 runs at the next pass).
            keys = [k for k in set().union(*states) if all(k in st for st in states) and len({np.shape(st[k]) for st in states}) == 1]
            total = {k: sum(np.asarray(st[k]) for st in states) for k in keys if k not in integs[0].per_session_state}
            states = [total] + [{k: np.zeros_like(v) for k, v in total.items()} for _ in integs[1:]]
        for integ, state in zip(integs, states):
            integ.load_state(state)
        self.spp_start = self.film.spp
        if self.time is not None:
            # A time budget counts the time the checkpoint's render already spent.
            self.time = self.time - self.elapsed_before

    def save_checkpoint(self, elapsed: float) -> None:
        states = [integ.state() for integ in self.integrators()]
        ckpt.save(self.checkpoint[0], self.film, states, self.identity, self.elapsed_before + elapsed)

    def sample_error(self, elapsed: float) -> None:
        if self.ref is not None and elapsed >= self.next_sample_t:
            self.samples.append({"time_s": elapsed, "spp": self.film.spp, "rmse": rmse(self.film.image(), self.ref)})
            self.next_sample_t = elapsed * PROGRESS_GROWTH

    def past_budget(self) -> bool:
        """Called between the tiles of a pass under a time budget: true once it is spent."""
        if self.film.spp == 0:
            return False  # the first pass always completes: every pixel gets a sample
        el = _time.perf_counter() - self.t0
        self.sample_error(el)
        return el >= self.time

    def next_spp(self, elapsed: float) -> int | None:
        """Samples per pixel of the next pass, or None when the budget is spent."""
        film, spp, time = self.film, self.spp, self.time
        if (spp is not None and film.spp >= spp) or (time is not None and elapsed >= time):
            return None
        n = next_pass_spp(film.spp, self.npix)
        if spp is not None:
            n = min(n, spp - film.spp)
        elif time is not None and film.spp > self.spp_start:
            # Under a time budget only: do not start a pass that cannot end in time.
            n = max(1, min(n, int((time - elapsed) / max(self.per_spp, 1e-9))))
        return n

    def run_pass(self, n: int) -> bool:
        """One pass of n spp; false when the time budget ran out inside it."""
        self.in_pass = True
        if self.group is not None:
            self.group.run_pass(self.film, self.film.spp, n, self.seed)
            done_tiles = len(self.tiles)
        else:
            until = self.past_budget if self.time is not None else None
            done_tiles = self.integ.run_pass(self.film, self.tiles, self.film.spp, n, self.seed, until=until)
        self.in_pass = False
        if done_tiles < len(self.tiles):
            # The tiles done keep their samples (the film normalises per pixel); spp counts whole passes.
            self.partial_tiles = done_tiles
            return False
        return True

    def after_pass(self, n: int, tp: float, bar) -> None:
        film = self.film
        film.spp += n
        dt = _time.perf_counter() - tp
        elapsed = _time.perf_counter() - self.t0
        self.per_spp = dt / n
        if self.checkpoint is not None and _time.perf_counter() - self.last_save >= self.checkpoint[1]:
            self.save_checkpoint(elapsed)
            self.last_save = _time.perf_counter()
        self.sample_error(elapsed)
        if bar is not None:
            bar.n = round(min(elapsed, self.time), 1) if self.time is not None else film.spp
            bar.set_postfix_str(f"{film.spp} spp, {film.spp * self.npix / max(elapsed, 1e-9) / 1e6:.2f} Msamples/s")
            bar.refresh()

    def loop(self, bar) -> None:
        """Passes until the budget is spent or a stop is requested (StopRequest)."""
        stop = StopRequest()
        try:
            stop.__enter__()
            while True:
                elapsed = _time.perf_counter() - self.t0
                if stop.requested:
                    self.interrupted = True
                    break
                n = self.next_spp(elapsed)
                if n is None:
                    break
                tp = _time.perf_counter()
                if not self.run_pass(n):
                    break
                self.after_pass(n, tp, bar)
        except KeyboardInterrupt:
            # A second signal: the pass in flight may have reached part of the film only.
            self.interrupted, self.torn = True, self.in_pass
        finally:
            stop.__exit__()

    def stats(self, render_s: float) -> dict:
        sess, film, group, scene = self.sess, self.film, self.group, self.sess.scene
        stats = {
            "scene": scene.name,
            "method": sess.method,
            "width": scene.width,
            "height": scene.height,
            "spp": film.spp,
            "seed": self.seed,
            "device": sess.device.stats_info(),
            "time_s": self.elapsed_before + render_s,  # a resumed render's total
            "build_s": sess.built.build_s + sess.prime_s,
            "cache_hit": sess.built.cache_hit,
            "features": sess.features.names,
            "device_bytes": sum(x.device_bytes for x in group.sessions) if group is not None else sess.device_bytes,
            "nonfinite_samples": film.nonfinite,
            "samples_per_second": (film.spp - self.spp_start) * self.npix / render_s if render_s > 0 else 0.0,
            "version": __version__,
            "interrupted": self.interrupted,
        }
        if self.partial_tiles:
            stats["partial_pass_tiles"] = self.partial_tiles  # tiles of the last, unfinished pass
        if self.torn:
            stats["torn_pass"] = True  # stopped inside a pass: the last pass reached part of the film
        if group is not None:
            integrators = [x.integrator for x in group.sessions]
            stats.update(integrators[0].merged_method_stats(integrators))
            stats.update(group.stats())
        else:
            stats.update(self.integ.method_stats())
        return stats

    def error_stats(self, image: np.ndarray, render_s: float) -> dict:
        final = {"time_s": render_s, "spp": self.film.spp, "rmse": rmse(image, self.ref)}
        samples = self.samples
        # The curve ends at the final image: a sample taken right at the end is replaced by it.
        if samples and samples[-1]["spp"] == self.film.spp and render_s - samples[-1]["time_s"] < 1e-3:
            samples[-1] = final
        else:
            samples.append(final)
        return {"error": {"rmse": final["rmse"], "relmse": relmse(image, self.ref)}, "progress": samples}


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
    group: DeviceGroup | None = None,
) -> RenderResult:
    """Renders passes until the sample or time budget is spent (or Ctrl-C); the film is valid
    after every pass. With a device group, its devices share every pass. checkpoint: (path,
    seconds) to save the film every so often (and on Ctrl-C); resume: a checkpoint path to
    continue from."""
    film = film or film_for(sess.scene, sess.features)
    run = _PassLoop(sess, film, spp=spp, time=time, seed=seed, reference=reference, checkpoint=checkpoint, group=group)
    if resume is not None:
        run.resume(resume)
    run.last_save = _time.perf_counter()
    bar = _progress_bar(progress, spp, time)
    run.t0 = _time.perf_counter()
    run.loop(bar)
    render_s = _time.perf_counter() - run.t0
    if checkpoint is not None and run.interrupted and not run.torn:
        run.save_checkpoint(render_s)
    if bar is not None:
        bar.close()
    image = film.image()
    stats = run.stats(render_s)
    if reference is not None:
        stats.update(run.error_stats(image, render_s))
    return RenderResult(image, stats, film.caustic_image(), run.interrupted, film, film.clamped_image())
