"""Method `reuse` (Xu, Wang and Wang): phase 1 records the specular paths biased SMS finds at a
low sample rate; phase 2 starts the manifold walks of every pixel from the records of its reuse
range (kernels/passes/reuse.cl). Records of the previous frame can be merged in (temporal reuse).

Progressive reuse (reuse.progressive, on by default): every phase-2 launch also makes
reuse.explore_rate fresh trials per caster (in expectation), and the solutions a pixel finds that its own
records do not lead to join its records for the next launch. A pixel's record set then grows
with its samples, up to reuse.max_records, so the sum over the distinct solutions it knows
approaches the sum over all of them: the estimator converges to the unbiased image as spp grows,
where a fixed phase 1 keeps the bias of the solutions it missed (docs/architecture.md,
"Progressive reuse").

The record pool is packed on the host (each chunk's per-pixel scratch is read back and merged in
pixel order), so its size is the number of records found, not a per-pixel worst case."""

from __future__ import annotations

import numpy as np
import pyopencl as cl

from causticl.errors import InputError
from causticl.integrators.base import register_integrator
from causticl.integrators.sms import (
    sum_stats,
    SMS_MAX_SPP_PER_LAUNCH,
    SMS_REQUESTS_PER_SAMPLE,
    SMS_STATS_N,
    STAT,
    SMSIntegrator,
    chunk_pixels,
    manifold_stats,
)
from causticl.opencl.program import LOCAL_SIZE
from causticl.scene.limits import MAX_TRIALS
from causticl.upload.scenegpu import check_plan

# The kernel's numbers (kernels/passes/reuse.cl): records one pixel collects in phase 1, and the
# size of a record (a float4). tests/integrators/test_kernel_constants.py checks them against it.
REUSE_SCRATCH = 16
RECORD_BYTES = 16
# Phase 1 draws its samples from its own streams, so phase 2's samples stay independent of them.
PHASE1_SEED_SALT = 0x6A09E667
# A pool that must grow takes this much more than it needs: progressive reuse adds records at
# every launch, and one reallocation per launch would copy the whole pool each time.
POOL_GROWTH = 1.5


@register_integrator("reuse")
class ReuseIntegrator(SMSIntegrator):
    entries = ["passes/pt.cl", "passes/reuse.cl"]
    # A tile's path records live on the device that recorded them.
    needs_static_tiles = True
    per_session_state = ("records", "record_counts")

    def __init__(self, ctx, queue, program, devscene, features, scene):
        rp = scene.reuse
        if rp.size < 1 or rp.size & (rp.size - 1):
            raise InputError(f"reuse.size: {rp.size} is not a power of two (the reuse range is size x size pixels)")
        if rp.phase1_spp < 1:
            raise InputError(f"reuse.phase1_spp: {rp.phase1_spp} must be at least 1")
        if not 1 <= rp.temporal_phase1_spp <= rp.phase1_spp:
            raise InputError(f"reuse.temporal_phase1_spp: {rp.temporal_phase1_spp} must be between 1 and reuse.phase1_spp ({rp.phase1_spp})")
        if rp.max_records < 1:
            raise InputError(f"reuse.max_records: {rp.max_records} must be at least 1")
        if not 0 <= rp.explore_rate <= MAX_TRIALS:
            raise InputError(f"reuse.explore_rate: {rp.explore_rate} must be between 0 and {MAX_TRIALS}")
        self.phase1_spp = int(rp.phase1_spp)
        self.temporal_phase1_spp = int(rp.temporal_phase1_spp)
        self.progressive = bool(rp.progressive)
        self.max_records = int(rp.max_records)
        super().__init__(ctx, queue, program, devscene, features, scene)
        mf = cl.mem_flags
        n = self.num_pixels
        self.scratch = cl.Buffer(ctx, mf.READ_WRITE, self.chunk * REUSE_SCRATCH * RECORD_BYTES)
        self.scratch_counts = cl.Buffer(ctx, mf.READ_WRITE, self.chunk * 4)
        self.host_scratch = np.zeros((self.chunk, REUSE_SCRATCH, 4), np.float32)
        self.host_scratch_counts = np.zeros(self.chunk, np.int32)
        self.pool = None
        self.pool_capacity = 0
        self.offsets = cl.Buffer(ctx, mf.READ_WRITE, 4 * n)
        self.counts = cl.Buffer(ctx, mf.READ_WRITE, 4 * n)
        self.host_offsets = np.zeros(n, np.int32)
        self.host_counts = np.zeros(n, np.int32)
        self.host_records = np.zeros((0, 4), np.float32)
        self.phase1_totals = np.zeros(SMS_STATS_N, np.float64)
        self.stored = 0
        self.records_fresh = 0  # records progressive reuse added this frame
        self.records_capped = 0  # records left out because their pixel held reuse.max_records
        self.prev_stored = 0
        self.record_kernel = program.kernel("reuse_record")
        self.reuse_kernel = program.kernel("reuse_pass")
        self._records_ready = False  # phase 1 has run for this frame (frame_ready)
        # Temporal reuse: the previous frame's (pool, offsets, counts, capacity), double-buffered
        # with the current ones.
        self.temporal = False
        self.prev = None
        self.frames_done = 0

    def enable_temporal(self) -> None:
        self.temporal = True

    def frame_ready(self) -> bool:
        return self._records_ready

    def discard_frame_state(self) -> None:
        self._records_ready = False

    def frame_phase1_spp(self) -> int:
        """Phase 1's sample rate this frame: lower once the previous frame's records are merged
        in, which already hold most of the paths a full-rate phase 1 would find."""
        return self.temporal_phase1_spp if self.temporal and self.prev is not None else self.phase1_spp

    def new_frame(self, scene, devscene) -> None:
        super().new_frame(scene, devscene)
        self.phase1_totals[:] = 0
        self.records_fresh = self.records_capped = 0
        if self.temporal and self._records_ready:
            cur = (self.pool, self.offsets, self.counts, self.pool_capacity)
            self.prev_stored = max(self.stored, 1)
            if self.prev is None:
                mf = cl.mem_flags
                n = self.num_pixels
                self.prev = (None, cl.Buffer(self.ctx, mf.READ_WRITE, 4 * n), cl.Buffer(self.ctx, mf.READ_WRITE, 4 * n), 0)
            # Swap: this frame's pool becomes the previous one, the old previous buffers are reused.
            self.pool, self.offsets, self.counts, self.pool_capacity = self.prev
            self.prev = cur
        self._records_ready = False

    @classmethod
    def request_slots(cls, scene) -> int:
        return max(SMS_MAX_SPP_PER_LAUNCH, int(scene.reuse.phase1_spp))

    @classmethod
    def pass_plan(cls, scene, features):
        n = scene.width * scene.height
        chunk = chunk_pixels(n, cls.request_slots(scene))
        plan = super().pass_plan(scene, features)
        return plan + [
            ("reuse.scratch", chunk * REUSE_SCRATCH * RECORD_BYTES + 4 * chunk),
            ("reuse.offsets", 4 * n),
            ("reuse.counts", 4 * n),
        ]

    def tile_align(self) -> int:
        return self.scene.reuse.region

    def prime_tile(self, tile) -> None:
        # Phase 1 over one pixel, then phase 2 on its records; the frame's own phase 1 follows
        # at the first pass, from an empty pool.
        self.record_phase(0, [tile])
        super().prime_tile(tile)
        self.host_counts[:] = 0
        self.host_offsets[:] = 0
        self.host_records = np.zeros((0, 4), np.float32)
        self.phase1_totals[:] = 0
        self.pool, self.pool_capacity, self.stored = None, 0, 0
        self.records_fresh = self.records_capped = 0
        self._records_ready = False

    # ---- phase 1 ----
    def _read_scratch(self, tile) -> tuple[np.ndarray, np.ndarray]:
        """The records a launch left in the per-pixel scratch of `tile`: (records, pixels)."""
        count = tile.count
        cl.enqueue_copy(self.queue, self.host_scratch_counts[:count], self.scratch_counts)
        c = self.host_scratch_counts[:count]
        if not c.any():  # most launches late in a render find nothing fresh
            return np.zeros((0, 4), np.float32), np.zeros(0, np.int64)
        cl.enqueue_copy(self.queue, self.host_scratch[:count], self.scratch)
        self.queue.finish()
        mask = np.arange(REUSE_SCRATCH)[None, :] < c[:, None]
        return self.host_scratch[:count][mask], np.repeat(tile.pixels(self.scene.width), c)

    def _record_tile(self, tile, seed: int) -> tuple[np.ndarray, np.ndarray]:
        count = tile.count
        p1_seed = np.uint32(seed ^ PHASE1_SEED_SALT)
        spp = self.frame_phase1_spp()
        slots = spp * SMS_REQUESTS_PER_SAMPLE
        self.enqueue_pt(tile, 0, spp, int(p1_seed), center_first=True, paths=1)
        prev = self.previous_pool_args()
        args = [self.requests, np.int32(slots), self.config, np.float32(self.scene.reuse.dedup_threshold), *prev]
        args += [np.int32(self.scene.reuse.max_age), self.scratch, self.scratch_counts, self.stats_buf, tile.vec(), p1_seed]
        self.record_kernel(self.queue, (tile.global_size,), (LOCAL_SIZE,), *self.devscene.args, *args)
        cl.enqueue_copy(self.queue, self.host_stats[:count], self.stats_buf)
        records = self._read_scratch(tile)
        self.phase1_totals += sum_stats(self.host_stats[:count])
        return records

    def previous_pool_args(self) -> list:
        """The previous frame's pool for temporal reuse, or placeholders with use_prev = 0."""
        if self.temporal and self.prev is not None and self.prev[0] is not None:
            return [self.prev[0], self.prev[1], self.prev[2], np.int32(1)]
        return [self.counts, self.offsets, self.counts, np.int32(0)]

    def record_phase(self, seed: int, tiles=None) -> None:
        """Phase 1 over `tiles` (default: the whole frame); the pool is packed in pixel order."""
        tiles = self.tiles() if tiles is None else tiles
        self.host_counts[:] = 0
        self.host_records = np.zeros((0, 4), np.float32)
        for tile in tiles:
            self._merge(*self._record_tile(tile, seed))
        self.stored = len(self.host_records)
        self.upload_pool()
        self._records_ready = True

    def _merge(self, records: np.ndarray, pixels: np.ndarray) -> int:
        """Adds records (in pixel order) to the host pool, at most max_records per pixel; returns
        how many were added. A pixel's old records come first, then the new in their order."""
        if not len(records):
            return 0
        uniq, first, per = np.unique(pixels, return_index=True, return_counts=True)
        room = np.clip(self.max_records - self.host_counts[uniq], 0, None)
        take = np.minimum(per, room)
        rank = np.arange(len(pixels)) - np.repeat(first, per)
        keep = rank < np.repeat(take, per)
        self.records_capped += int(len(pixels) - keep.sum())
        old_pixels = np.repeat(np.arange(self.num_pixels), self.host_counts)
        all_pixels = np.concatenate([old_pixels, pixels[keep]])
        order = np.argsort(all_pixels, kind="stable")
        self.host_records = np.concatenate([self.host_records, records[keep]])[order]
        self.host_counts[uniq] += take.astype(np.int32)
        self._recount_offsets()
        return int(keep.sum())

    def _recount_offsets(self) -> None:
        """Each pixel's first record in the pool packed in pixel order."""
        self.host_offsets[:] = np.concatenate([[0], np.cumsum(self.host_counts)[:-1]]).astype(np.int32)

    def upload_pool(self) -> None:
        need = max(len(self.host_records), 1)
        if self.pool is None or need > self.pool_capacity:
            # A still that never grows gets exactly what phase 1 found; growth takes headroom.
            grow = self.progressive or self.temporal
            self.pool_capacity = int(need * POOL_GROWTH) if grow and self.pool is not None else need
            self.pool = self._pool_buffer(self.pool_capacity)
        if len(self.host_records):
            cl.enqueue_copy(self.queue, self.pool, np.ascontiguousarray(self.host_records, np.float32))
        cl.enqueue_copy(self.queue, self.offsets, self.host_offsets)
        cl.enqueue_copy(self.queue, self.counts, self.host_counts)
        self.queue.finish()

    # ---- phase 2 ----
    def launch_spp(self) -> int:
        # Progressive records are merged after every launch; one sample per launch makes the
        # image independent of how the samples are grouped into passes (a resumed, a cluster and
        # a split render see the same records at every sample).
        return 1 if self.progressive else super().launch_spp()

    def estimate(self, tile, spp: int, seed: int) -> None:
        rp = self.scene.reuse
        explore = float(rp.explore_rate) if self.progressive else 0.0
        args = [self.requests, np.int32(spp * SMS_REQUESTS_PER_SAMPLE), self.config, self.pool, self.offsets, self.counts]
        args += [np.int32(rp.size), np.int32(rp.region), np.float32(rp.dedup_threshold), np.float32(explore), np.int32(1 if self.progressive else 0)]
        args += [self.scratch, self.scratch_counts, self.out_rgb, self.out_nonfinite]
        if self.caustics:
            args.append(self.out_caustic)
        args += self.sms_out_args()
        args += [self.stats_buf, tile.vec(), np.uint32(seed)]
        self.reuse_kernel(self.queue, (tile.global_size,), (LOCAL_SIZE,), *self.devscene.args, *args)
        if self.progressive:
            # The next launch starts from the grown records. A tile's ranges lie in the tile, so
            # no other tile reads them: the result does not depend on the tiles' order or on how
            # the frame is split among devices.
            added = self._merge(*self._read_scratch(tile))
            if added:
                self.records_fresh += added
                self.stored = len(self.host_records)
                self.upload_pool()

    def run_pass(self, film, tiles, sample_offset, spp, seed, until=None):
        if not self._records_ready:
            self.record_phase(seed, tiles)
        return super().run_pass(film, tiles, sample_offset, spp, seed, until)

    def _pool_buffer(self, capacity: int) -> cl.Buffer:
        """The record pool, sized only after phase 1 has counted the records: checked against the
        device's limits like the planned buffers."""
        prev = self.prev[3] if self.prev else 0
        check_plan([("reuse.pool", capacity * RECORD_BYTES)], self.program.device, [("reuse.previous_pool", prev * RECORD_BYTES)])
        return cl.Buffer(self.ctx, cl.mem_flags.READ_WRITE, capacity * RECORD_BYTES)

    def storage_bytes(self) -> int:
        """What the records take (this frame's and the previous frame's pool, offsets and counts);
        the allocation's growth headroom is dynamic_bytes's."""
        prev = self.prev_stored if self.prev else 0
        return (max(self.stored, 1) + prev) * RECORD_BYTES + 8 * self.num_pixels * (2 if self.prev else 1)

    def dynamic_bytes(self) -> int:
        prev = self.prev[3] if self.prev else 0
        return (self.pool_capacity + prev) * RECORD_BYTES

    def state(self) -> dict:
        """The counters and, for progressive reuse, the records found so far: a resumed render
        starts its next launch from the same records as the uninterrupted one."""
        out = super().state()
        if self._records_ready:
            counters = np.array([self.records_fresh, self.records_capped], np.int64)
            out.update(records=self.host_records.copy(), record_counts=self.host_counts.copy(), phase1_totals=self.phase1_totals.copy(), record_counters=counters)
        return out

    def load_state(self, state: dict) -> None:
        super().load_state(state)
        recs, counts = state.get("records"), state.get("record_counts")
        if recs is None or counts is None or len(counts) != self.num_pixels or int(np.sum(counts)) != len(recs):
            self._records_ready = False  # phase 1 runs again at the next pass
            return
        self.host_records = np.asarray(recs, np.float32).reshape(-1, 4)
        self.host_counts[:] = counts
        self._recount_offsets()
        if "phase1_totals" in state:
            self.phase1_totals[:] = state["phase1_totals"]
        if "record_counters" in state:
            self.records_fresh, self.records_capped = (int(v) for v in state["record_counters"])
        self.stored = len(self.host_records)
        self.upload_pool()
        self._records_ready = True

    def method_stats_from(self, totals: np.ndarray, integrators: list) -> dict:
        t = totals
        requests = int(t[STAT["reuse_requests"]])
        p1 = sum(i.phase1_totals for i in integrators)
        return {
            **super().method_stats_from(t, integrators),
            "reuse": {
                "phase1_spp": self.frame_phase1_spp(),
                "size": int(self.scene.reuse.size),
                "stored_paths": int(sum(i.stored for i in integrators)),
                "storage_bytes": int(sum(i.storage_bytes() for i in integrators)),
                "trials_mean": float(t[STAT["reuse_starts"]]) / requests if requests else 0.0,
                "requests": requests,
                "requests_without_records": int(t[STAT["reuse_empty"]]),
                # Solutions a pixel's scratch had no room for, in phase 1 and phase 2, and records
                # left out because their pixel held reuse.max_records already.
                "records_dropped": int(p1[STAT["reuse_dropped"]] + t[STAT["reuse_dropped"]]) + sum(i.records_capped for i in integrators),
                "progressive": self.progressive,
                "records_fresh": int(sum(i.records_fresh for i in integrators)),
                "temporal": self.temporal,
                "phase1": manifold_stats(p1),
            },
        }
