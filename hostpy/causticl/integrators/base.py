"""What every method shares: pass buffers, the path-tracing pass kernel, reading a pass back,
and the table of integrator classes by the method names they serve.

An integrator does not own the image. It hands each launch's per-pixel sums to a `PassSink`
that its caller passes in (the rendering layer's Film, which accumulates them in float64); so
this layer needs nothing from the rendering layer above it, and a test may pass any object with
an `add_pass` method.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
import pyopencl as cl

from causticl.opencl.program import LOCAL_SIZE, BuiltProgram

# Method name -> the integrator class that renders it, in the spirit of Mitsuba 3's
# register_integrator: each integrator module registers its classes with @register_integrator,
# and causticl.integrators.registry looks them up (and checks that every method has one).
INTEGRATORS: dict[str, type] = {}


def register_integrator(*methods: str):
    """Class decorator: `cls` renders `methods`; a method has exactly one class."""

    def register(cls: type) -> type:
        for m in methods:
            if m in INTEGRATORS:
                raise ValueError(f"method '{m}' is served by {INTEGRATORS[m].__name__} already")
            INTEGRATORS[m] = cls
        return cls

    return register


class PassSink(Protocol):
    """Where an integrator hands a launch's per-pixel sums (rendering.film.Film is one)."""

    def add_pass(self, tile: "Tile", rgb_count: np.ndarray, nonfinite: np.ndarray, caustic: np.ndarray | None = None, **layers) -> None: ...

    # layers (only those the program has): clamped (n, 4), what the geometry clamp removed, with
    # the caustics layer; cascades (n, K, 4), render.outliers=reweight's SMS contributions.


def global_size(n: int) -> int:
    return max(LOCAL_SIZE, (n + LOCAL_SIZE - 1) // LOCAL_SIZE * LOCAL_SIZE)


@dataclass(frozen=True)
class Tile:
    """A pixel rectangle of the rendered window: the unit of work of one launch."""

    x: int
    y: int
    w: int
    h: int
    launch: int = 0  # work-items to launch when more than the tile's pixels (priming)

    @property
    def count(self) -> int:
        return self.w * self.h

    @property
    def global_size(self) -> int:
        return global_size(max(self.count, self.launch))

    def vec(self) -> np.ndarray:
        return np.array([self.x, self.y, self.w, self.h], np.int32)

    def pixels(self, width: int) -> np.ndarray:
        ys, xs = np.mgrid[self.y : self.y + self.h, self.x : self.x + self.w]
        return (ys * width + xs).reshape(-1)


def band_tiles(width: int, height: int, max_pixels: int, align: int = 1) -> list[Tile]:
    """Full-width bands of rows, each at most max_pixels (whole rows, a multiple of `align` rows,
    so that aligned align x align reuse ranges never straddle two bands)."""
    rows = max(align, (max_pixels // max(width, 1)) // align * align)
    return [Tile(0, y, width, min(rows, height - y)) for y in range(0, height, rows)]


def _morton2(x: int, y: int) -> int:
    code = 0
    for b in range(16):
        code |= ((x >> b) & 1) << (2 * b) | ((y >> b) & 1) << (2 * b + 1)
    return code


def morton_tiles(width: int, height: int, size: int) -> list[Tile]:
    """size x size tiles (clipped at the image's edges) in Morton order of their positions."""
    tiles = [Tile(x, y, min(size, width - x), min(size, height - y)) for y in range(0, height, size) for x in range(0, width, size)]
    return sorted(tiles, key=lambda t: _morton2(t.x // size, t.y // size))


@register_integrator("pt")
class PassIntegrator:
    """A method that renders in passes of `spp` samples per pixel over a pixel range."""

    entries: list[str] = ["passes/pt.cl"]
    name = "pt"
    # Whether each device of a group must keep the same tiles pass after pass (state that lives
    # on the device that made it, such as reuse's path records), rather than take tiles from a
    # shared queue.
    needs_static_tiles = False

    def __init__(self, ctx: cl.Context, queue: cl.CommandQueue, program: BuiltProgram, devscene, features, scene):
        self.ctx, self.queue, self.program = ctx, queue, program
        self.devscene, self.features, self.scene = devscene, features, scene
        self.num_pixels = scene.width * scene.height
        self.caustics = features.has("CAUSTICS_LAYER")
        mf = cl.mem_flags
        n = self.num_pixels
        sms = features.has("SMS")
        # The path tracer writes these; the SMS and reuse passes then add to them in place, and
        # reading a WRITE_ONLY buffer is undefined (Oclgrind reports it): the flags say what the
        # kernels of this program do.
        summed = mf.READ_WRITE if sms else mf.WRITE_ONLY
        self.out_rgb = cl.Buffer(ctx, summed, 16 * n)
        self.out_nonfinite = cl.Buffer(ctx, summed, 4 * n)
        self.out_caustic = cl.Buffer(ctx, summed, 16 * n) if self.caustics else None
        self.host_rgb = np.zeros((n, 4), np.float32)
        self.host_nonfinite = np.zeros(n, np.int32)
        self.host_caustic = np.zeros((n, 4), np.float32) if self.caustics else None
        self.pt_kernel = program.kernel("pt_pass")
        # Camera paths a sample averages for the light that SMS does not cover; a path tracer's
        # sample is one path.
        self.pt_paths = scene.render.pt_paths if sms else 1
        # The SMS pass's own per-pixel outputs: what the clamp removed (with the caustics layer)
        # and the outlier cascades.
        self.clamped_layer = self.caustics and sms
        self.cascades = features.defines.get("OUTLIER_CASCADES", 0) if sms else 0
        self.out_clamped = cl.Buffer(ctx, mf.WRITE_ONLY, 16 * n) if self.clamped_layer else None
        self.host_clamped = np.zeros((n, 4), np.float32) if self.clamped_layer else None
        self.out_cascades = cl.Buffer(ctx, mf.WRITE_ONLY, 16 * n * self.cascades) if self.cascades else None
        self.host_cascades = np.zeros((n, self.cascades, 4), np.float32) if self.cascades else None

    @classmethod
    def pass_plan(cls, scene, features) -> list[tuple[str, int]]:
        n = scene.width * scene.height
        plan = [("pass.rgb", 16 * n), ("pass.nonfinite", 4 * n)]
        if features.has("CAUSTICS_LAYER"):
            plan.append(("pass.caustic", 16 * n))
        if features.has("SMS"):
            if features.has("CAUSTICS_LAYER"):
                plan.append(("pass.clamped", 16 * n))
            if features.has("OUTLIER_CASCADES"):
                plan.append(("pass.cascades", 16 * n * features.defines["OUTLIER_CASCADES"]))
        return plan

    # Pixels one launch may cover (the pass buffers' size); methods with per-sample buffers lower it.
    def max_tile_pixels(self) -> int:
        return self.num_pixels

    def tiles(self, max_pixels: int | None = None) -> list[Tile]:
        """The single-device tiling: bands as large as a launch allows (or max_pixels)."""
        cap = self.max_tile_pixels() if max_pixels is None else min(max_pixels, self.max_tile_pixels())
        return band_tiles(self.scene.width, self.scene.height, cap, self.tile_align())

    def prime(self) -> None:
        """Launches every kernel once, over a full-size grid with one live work-item: PoCL
        generates a kernel's native code at its first launch for each grid class (about a
        second each), and this keeps that cost out of the timed render."""
        tile = Tile(0, 0, 1, 1, launch=min(self.max_tile_pixels(), self.num_pixels))
        self.prime_tile(tile)
        self.queue.finish()

    def prime_tile(self, tile: Tile) -> None:
        self.enqueue_pt(tile, 0, 1, 0)

    def tile_align(self) -> int:
        return 1

    def pass_args(self, tile: Tile, sample_offset: int, spp: int, seed: int, center_first: bool, paths: int) -> list:
        args = [self.out_rgb, self.out_nonfinite]
        if self.caustics:
            args.append(self.out_caustic)
        return args + [tile.vec(), np.int32(sample_offset), np.int32(spp), np.uint32(seed), np.int32(center_first), np.int32(paths)]

    def pt_extra_args(self) -> list:
        return []

    def sms_out_args(self) -> list:
        """The SMS pass's arguments after out_caustic: out_clamped, out_cascades (where present)."""
        return [b for b in (self.out_clamped, self.out_cascades) if b is not None]

    def enqueue_pt(self, tile: Tile, sample_offset: int, spp: int, seed: int, center_first: bool = False, paths: int | None = None) -> None:
        """paths: camera paths a sample averages (default: the scene's pt_paths where SMS runs);
        reuse's phase 1, whose image is not kept, traces one."""
        self.pt_kernel(
            self.queue,
            (tile.global_size,),
            (LOCAL_SIZE,),
            *self.devscene.args,
            *self.pass_args(tile, sample_offset, spp, seed, center_first, self.pt_paths if paths is None else paths),
            *self.pt_extra_args(),
        )

    def read_pass(self, film: PassSink, tile: Tile) -> None:
        count = tile.count
        cl.enqueue_copy(self.queue, self.host_rgb[:count], self.out_rgb)
        cl.enqueue_copy(self.queue, self.host_nonfinite[:count], self.out_nonfinite)
        if self.caustics:
            cl.enqueue_copy(self.queue, self.host_caustic[:count], self.out_caustic)
        layers = {}
        if self.clamped_layer:
            cl.enqueue_copy(self.queue, self.host_clamped[:count], self.out_clamped)
            layers["clamped"] = self.host_clamped[:count]
        if self.cascades:
            cl.enqueue_copy(self.queue, self.host_cascades[:count], self.out_cascades)
            layers["cascades"] = self.host_cascades[:count]
        self.queue.finish()
        film.add_pass(
            tile,
            self.host_rgb[:count],
            self.host_nonfinite[:count],
            self.host_caustic[:count] if self.caustics else None,
            **layers,
        )

    def run_pass(self, film: PassSink, tiles: list[Tile], sample_offset: int, spp: int, seed: int, until=None) -> int:
        """Renders `spp` samples of every tile; returns how many tiles were done. `until`: a
        function called after each tile, true when the rest of the pass must be left (a time
        budget that a whole pass of a slow method would overrun)."""
        for k, tile in enumerate(tiles):
            self.render_tile(film, tile, sample_offset, spp, seed)
            if until is not None and k + 1 < len(tiles) and until():
                return k + 1
        return len(tiles)

    def render_tile(self, film: PassSink, tile: Tile, sample_offset: int, spp: int, seed: int) -> None:
        self.enqueue_pt(tile, sample_offset, spp, seed)
        self.read_pass(film, tile)

    def method_stats(self) -> dict:
        return {}

    @classmethod
    def merged_method_stats(cls, integrators: list) -> dict:
        """The method's stats of a frame rendered by several devices (one integrator each)."""
        return integrators[0].method_stats()

    def frame_ready(self) -> bool:
        """Whether the frame's per-frame state exists (reuse: phase 1's records); a method
        without any is always ready."""
        return True

    def discard_frame_state(self) -> None:
        """Forgets the frame's per-frame state, so the next pass makes it again (a device of a
        group that takes a new share of the tiles)."""

    def new_frame(self, scene, devscene) -> None:
        """The next frame of a sequence: same program and pass buffers, the frame's scene buffers."""
        self.scene, self.devscene = scene, devscene

    def dynamic_bytes(self) -> int:
        """Device memory allocated during the render beyond the pass plan (the reuse pools)."""
        return 0

    # Keys of state() that belong to one session and do not add up over sessions (a resume on
    # another number of devices leaves them out).
    per_session_state: tuple[str, ...] = ()

    def state(self) -> dict:
        """The method's counters, for checkpoints (the film holds the image)."""
        return {}

    def load_state(self, state: dict) -> None:
        pass
