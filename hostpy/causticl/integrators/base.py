"""What every method shares: pass buffers, the path-tracing pass kernel, reading a pass back."""

from __future__ import annotations

import numpy as np
import pyopencl as cl

from ..film import Film
from ..program import LOCAL_SIZE, BuiltProgram


def global_size(n: int) -> int:
    return max(LOCAL_SIZE, (n + LOCAL_SIZE - 1) // LOCAL_SIZE * LOCAL_SIZE)


class PassIntegrator:
    """A method that renders in passes of `spp` samples per pixel over a pixel range."""

    entries: list[str] = ["pt.cl"]
    name = "pt"

    def __init__(self, ctx: cl.Context, queue: cl.CommandQueue, program: BuiltProgram, devscene, features, scene):
        self.ctx, self.queue, self.program = ctx, queue, program
        self.devscene, self.features, self.scene = devscene, features, scene
        self.num_pixels = scene.width * scene.height
        self.caustics = features.has("CAUSTICS_LAYER")
        mf = cl.mem_flags
        n = self.num_pixels
        self.out_rgb = cl.Buffer(ctx, mf.WRITE_ONLY, 16 * n)
        self.out_nonfinite = cl.Buffer(ctx, mf.WRITE_ONLY, 4 * n)
        self.out_caustic = cl.Buffer(ctx, mf.WRITE_ONLY, 16 * n) if self.caustics else None
        self.host_rgb = np.zeros((n, 4), np.float32)
        self.host_nonfinite = np.zeros(n, np.int32)
        self.host_caustic = np.zeros((n, 4), np.float32) if self.caustics else None
        self.pt_kernel = program.kernel("pt_pass")

    @classmethod
    def pass_plan(cls, scene, features) -> list[tuple[str, int]]:
        n = scene.width * scene.height
        plan = [("pass.rgb", 16 * n), ("pass.nonfinite", 4 * n)]
        if features.has("CAUSTICS_LAYER"):
            plan.append(("pass.caustic", 16 * n))
        return plan

    def pass_args(self, pixel_begin: int, count: int, sample_offset: int, spp: int, seed: int, center_first: bool = False) -> list:
        args = [self.out_rgb, self.out_nonfinite]
        if self.caustics:
            args.append(self.out_caustic)
        return args + [np.int32(count), np.int32(pixel_begin), np.int32(sample_offset), np.int32(spp), np.uint32(seed), np.int32(center_first)]

    def pt_extra_args(self) -> list:
        return []

    def enqueue_pt(self, pixel_begin: int, count: int, sample_offset: int, spp: int, seed: int, center_first: bool = False) -> None:
        self.pt_kernel(
            self.queue,
            (global_size(count),),
            (LOCAL_SIZE,),
            *self.devscene.args,
            *self.pass_args(pixel_begin, count, sample_offset, spp, seed, center_first),
            *self.pt_extra_args(),
        )

    def read_pass(self, film: Film, pixel_begin: int, count: int) -> None:
        cl.enqueue_copy(self.queue, self.host_rgb[:count], self.out_rgb)
        cl.enqueue_copy(self.queue, self.host_nonfinite[:count], self.out_nonfinite)
        if self.caustics:
            cl.enqueue_copy(self.queue, self.host_caustic[:count], self.out_caustic)
        self.queue.finish()
        film.add_pass(
            pixel_begin,
            self.host_rgb[:count],
            self.host_nonfinite[:count],
            self.host_caustic[:count] if self.caustics else None,
        )

    def run_pass(self, film: Film, pixel_begin: int, count: int, sample_offset: int, spp: int, seed: int) -> None:
        self.enqueue_pt(pixel_begin, count, sample_offset, spp, seed)
        self.read_pass(film, pixel_begin, count)

    def method_stats(self) -> dict:
        return {}

    def new_frame(self, scene, devscene) -> None:
        """The next frame of a sequence: same program and pass buffers, the frame's scene buffers."""
        self.scene, self.devscene = scene, devscene

    def dynamic_bytes(self) -> int:
        """Device memory allocated during the render beyond the pass plan (the reuse pools)."""
        return 0

    def state(self) -> dict:
        """The method's counters, for checkpoints (the film holds the image)."""
        return {}

    def load_state(self, state: dict) -> None:
        pass
