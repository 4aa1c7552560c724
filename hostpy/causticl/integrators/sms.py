"""Methods sms, sms-unbiased and mnee: the path pass writes SMS requests at receiver vertices,
the SMS pass (kernels/passes/sms.cl) evaluates them pixel by pixel. The frame is processed in chunks of
pixels so that the request buffer stays bounded whatever the resolution."""

from __future__ import annotations

import numpy as np
import pyopencl as cl

from causticl.integrators.base import PassIntegrator, register_integrator
from causticl.opencl import structs
from causticl.opencl.program import LOCAL_SIZE

structs.register(
    "SMSRequest",
    [("float4", n) for n in ("p", "ng", "ns", "ss", "wi", "beta", "base", "n0")]
    + [("int", n) for n in ("prim", "material", "depth", "sample", "pixel", "slot", "pad0", "pad1")],
    "integrator/sms.h",
)
structs.register(
    "SMSConfig",
    [("float", n) for n in ("solver_threshold", "uniqueness_threshold", "outlier_min", "outlier_base")]
    + [("int", n) for n in ("trials", "max_trials", "max_iterations", "halfvector", "twostage", "clamp_geometry", "max_depth", "reuse_max_iterations")],
    "integrator/sms.h",
)

# The kernels' numbers (kernels/integrator/sms.h, SMS_*): tests/integrators/test_kernel_constants.py
# has a kernel write its own values and compares them with these.
SMS_REQUESTS_PER_SAMPLE = 2
SMS_STATS_N = 33
STAT = {
    "walks": 0,
    "successes": 1,
    "iterations": 2,
    "walks_stage1": 3,
    "iterations_stage1": 4,
    "walks_stage2": 5,
    "iterations_stage2": 6,
    "seed_failures": 7,
    "solutions": 8,
    "clamped": 9,
    "trial_cap": 10,
    "reuse_requests": 21,
    "reuse_starts": 22,
    "reuse_empty": 23,
    "reuse_dropped": 24,
    "too_deep": 25,
    "duplicates": 26,
    "duplicate_iterations": 27,
    "weight_full": 28,
    "weight_removed": 29,
    "explore_walks": 30,
    "explore_iterations": 31,
    "stalled": 32,
}
# Slots that hold float bits (luminance sums), summed as floats; the totals are float64 for all.
FLOAT_STATS = [STAT["weight_full"], STAT["weight_removed"]]
FAILURE0 = 11  # SMS_STAT_FAILURE0: the counter of failure cause c is FAILURE0 + c
# The walk's failure causes: CAUSES[c] is kernels/manifold/walk_impl.h's WALK_* code c.
CAUSES = ["success", "missed", "singular", "tir", "no_progress", "budget", "wrong_event", "degenerate", "occluded", "other_shape"]

# Path samples per pixel in one launch, and the request-buffer budget that sizes the chunks.
SMS_MAX_SPP_PER_LAUNCH = 4
REQUEST_BUFFER_BYTES = 96 << 20


def sms_config(scene, method: str) -> np.ndarray:
    p = scene.sms
    c = structs.zeros("SMSConfig", 1)
    c["solver_threshold"] = p.solver_threshold
    c["uniqueness_threshold"] = p.uniqueness_threshold
    # M: biased SMS's trials per caster, or for reuse its phase 1's (reuse.trials).
    c["trials"] = scene.reuse.trials if method == "reuse" else p.trials
    c["max_trials"] = p.max_trials
    c["max_iterations"] = p.max_iterations
    c["halfvector"] = 1 if p.constraint == "halfvector" else 0
    c["twostage"] = 0 if p.twostage is False else 1
    c["clamp_geometry"] = 1 if p.clamp_for(method) else 0
    c["outlier_min"] = scene.render.outlier_min
    c["outlier_base"] = scene.render.outlier_base
    c["max_depth"] = scene.render.max_depth
    c["reuse_max_iterations"] = scene.reuse.max_iterations if scene.reuse.max_iterations else p.max_iterations
    return c


def _ratio(num, den) -> float:
    return float(num) / float(den) if den > 0 else 0.0


def sum_stats(block: np.ndarray) -> np.ndarray:
    """The totals (float64) of per-pixel int32 stats rows: counts as integers, FLOAT_STATS as floats."""
    out = block.sum(axis=0, dtype=np.int64).astype(np.float64)
    out[FLOAT_STATS] = block.view(np.float32)[:, FLOAT_STATS].sum(axis=0, dtype=np.float64)
    return out


def manifold_stats(totals: np.ndarray) -> dict:
    t = np.asarray(totals)
    full = float(t[STAT["weight_full"]])
    t = t.astype(np.int64)
    walks = int(t[STAT["walks"]])

    def mean(num, den):
        return _ratio(t[STAT[num]], t[STAT[den]])

    return {
        "walks": walks,
        "successes": int(t[STAT["successes"]]),
        "newton_iterations_mean": mean("iterations", "walks"),
        "newton_iterations_mean_stage1": mean("iterations_stage1", "walks_stage1"),
        "newton_iterations_mean_stage2": mean("iterations_stage2", "walks_stage2"),
        "failures": {CAUSES[i]: int(t[FAILURE0 + i]) for i in range(1, len(CAUSES)) if t[FAILURE0 + i] > 0},
        "seed_failures": int(t[STAT["seed_failures"]]),
        "solutions": int(t[STAT["solutions"]]),
        "clamped": int(t[STAT["clamped"]]),
        # The share of the summed SMS path weight (luminance, unclamped) that the clamp removed.
        "clamped_weight_fraction": _ratio(float(totals[STAT["weight_removed"]]), full),
        "trial_cap_hits": int(t[STAT["trial_cap"]]),
        "too_deep": int(t[STAT["too_deep"]]),
        # Walks of reuse's phase 2 stopped where Newton predicted a solution already found
        # (included in walks and successes), and the iterations per walk of the others.
        "stopped_as_duplicate": int(t[STAT["duplicates"]]),
        "newton_iterations_mean_completed": _ratio(t[STAT["iterations"]] - t[STAT["duplicate_iterations"]], walks - t[STAT["duplicates"]]),
        # Progressive reuse's fresh trials (included in walks and iterations), and the mean of
        # the walks started from records alone (the paper's Table 1 counts those).
        "explore_walks": int(t[STAT["explore_walks"]]),
        "newton_iterations_mean_explore": mean("explore_iterations", "explore_walks"),
        "newton_iterations_mean_recorded": _ratio(t[STAT["iterations"]] - t[STAT["explore_iterations"]], walks - t[STAT["explore_walks"]]),
        # Walks stopped because their residual stopped falling (in failures' no_progress too):
        # reuse's walks from records (kernels/passes/reuse.cl, REUSE_STALL_STEPS).
        "stalled": int(t[STAT["stalled"]]),
    }


def chunk_pixels(num_pixels: int, spp: int) -> int:
    per_pixel = spp * SMS_REQUESTS_PER_SAMPLE * structs.DTYPES["SMSRequest"].itemsize
    n = max(LOCAL_SIZE, REQUEST_BUFFER_BYTES // per_pixel // LOCAL_SIZE * LOCAL_SIZE)
    return min(num_pixels, n)


@register_integrator("sms", "sms-unbiased", "mnee")
class SMSIntegrator(PassIntegrator):
    entries = ["passes/pt.cl", "passes/sms.cl"]

    @classmethod
    def request_slots(cls, scene) -> int:
        """Path samples per pixel that one launch may write requests for."""
        return SMS_MAX_SPP_PER_LAUNCH

    def __init__(self, ctx, queue, program, devscene, features, scene):
        super().__init__(ctx, queue, program, devscene, features, scene)
        mf = cl.mem_flags
        spp_slots = self.request_slots(scene)
        self.chunk = chunk_pixels(self.num_pixels, spp_slots)
        rq = structs.DTYPES["SMSRequest"].itemsize
        self.requests = cl.Buffer(ctx, mf.READ_WRITE, self.chunk * spp_slots * SMS_REQUESTS_PER_SAMPLE * rq)
        self.config = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=sms_config(scene, features.method))
        self.stats_buf = cl.Buffer(ctx, mf.WRITE_ONLY, self.chunk * SMS_STATS_N * 4)
        self.host_stats = np.zeros((self.chunk, SMS_STATS_N), np.int32)
        self.totals = np.zeros(SMS_STATS_N, np.float64)
        self.sms_kernel = program.kernel("sms_pass") if "passes/sms.cl" in self.entries else None

    @classmethod
    def pass_plan(cls, scene, features):
        n = scene.width * scene.height
        spp_slots = cls.request_slots(scene)
        chunk = chunk_pixels(n, spp_slots)
        rq = structs.DTYPES["SMSRequest"].itemsize
        return super().pass_plan(scene, features) + [
            ("sms.requests", chunk * spp_slots * SMS_REQUESTS_PER_SAMPLE * rq),
            ("sms.config", structs.DTYPES["SMSConfig"].itemsize),
            ("sms.stats", chunk * SMS_STATS_N * 4),
        ]

    def max_tile_pixels(self) -> int:
        return self.chunk

    def enqueue_sms(self, tile, spp: int, seed: int) -> None:
        args = [self.requests, np.int32(spp * SMS_REQUESTS_PER_SAMPLE), self.config, self.out_rgb, self.out_nonfinite]
        if self.caustics:
            args.append(self.out_caustic)
        args += self.sms_out_args()
        args += [self.stats_buf, tile.vec(), np.uint32(seed)]
        self.sms_kernel(self.queue, (tile.global_size,), (LOCAL_SIZE,), *self.devscene.args, *args)

    def pt_extra_args(self) -> list:
        return [self.requests]

    def read_stats(self, count: int) -> None:
        cl.enqueue_copy(self.queue, self.host_stats[:count], self.stats_buf)
        self.queue.finish()
        self.totals += sum_stats(self.host_stats[:count])

    def estimate(self, tile, spp: int, seed: int) -> None:
        """The method's estimator launch after the path launch of `tile`."""
        self.enqueue_sms(tile, spp, seed)

    def prime_tile(self, tile) -> None:
        self.enqueue_pt(tile, 0, 1, 0)
        self.estimate(tile, 1, 0)
        self.queue.finish()
        self.totals[:] = 0

    def launch_spp(self) -> int:
        """Path samples per pixel in one launch."""
        return SMS_MAX_SPP_PER_LAUNCH

    def render_tile(self, film, tile, sample_offset, spp, seed):
        done = 0
        while done < spp:
            n = min(self.launch_spp(), spp - done)
            self.enqueue_pt(tile, sample_offset + done, n, seed)
            self.estimate(tile, n, seed)
            self.read_pass(film, tile)
            self.read_stats(tile.count)
            done += n

    def method_stats(self) -> dict:
        return self.method_stats_from(self.totals, [self])

    @classmethod
    def merged_method_stats(cls, integrators: list) -> dict:
        """Their counters added."""
        return integrators[0].method_stats_from(sum(i.totals for i in integrators), integrators)

    def method_stats_from(self, totals: np.ndarray, integrators: list) -> dict:
        # pt_paths: the camera paths each sample averaged for the light SMS does not cover.
        return {"manifold": manifold_stats(totals), "pt_paths": self.pt_paths}

    def new_frame(self, scene, devscene) -> None:
        super().new_frame(scene, devscene)
        self.totals[:] = 0  # the stats are per frame

    def state(self) -> dict:
        return {"totals": self.totals.copy()}

    def load_state(self, state: dict) -> None:
        self.totals[:] = state["totals"]

