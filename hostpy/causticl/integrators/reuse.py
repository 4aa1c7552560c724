"""Method `reuse` (Xu, Wang and Wang): phase 1 records the specular paths biased SMS finds at a
low sample rate; phase 2 starts the manifold walks of every pixel from the records of its reuse
range (kernels/passes/reuse.cl). Records of the previous frame can be merged in (temporal reuse).

The record pool is packed on the host after phase 1 (each chunk's per-pixel scratch is read
back and compacted), so its size is the number of records found, not a per-pixel worst case."""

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
from causticl.upload.scenegpu import check_plan

# The kernel's numbers (kernels/passes/reuse.cl): records one pixel collects in phase 1, and the
# size of a record (a float4). tests/integrators/test_kernel_constants.py checks them against it.
REUSE_SCRATCH = 16
RECORD_BYTES = 16
# Phase 1 draws its samples from its own streams, so phase 2's samples stay independent of them.
PHASE1_SEED_SALT = 0x6A09E667
# A sequence's record pool holds this many times the first frame's records (plus one per pixel):
# temporal merging adds the previous frame's records to each frame's own.
TEMPORAL_POOL_HEADROOM = 3


@register_integrator("reuse")
class ReuseIntegrator(SMSIntegrator):
    entries = ["passes/pt.cl", "passes/reuse.cl"]
    # A tile's path records live on the device that recorded them.
    needs_static_tiles = True

    def __init__(self, ctx, queue, program, devscene, features, scene):
        rp = scene.reuse
        if rp.size < 1 or rp.size & (rp.size - 1):
            raise InputError(f"reuse.size: {rp.size} is not a power of two (the reuse range is size x size pixels)")
        if rp.phase1_spp < 1:
            raise InputError(f"reuse.phase1_spp: {rp.phase1_spp} must be at least 1")
        if not 1 <= rp.temporal_phase1_spp <= rp.phase1_spp:
            raise InputError(f"reuse.temporal_phase1_spp: {rp.temporal_phase1_spp} must be between 1 and reuse.phase1_spp ({rp.phase1_spp})")
        self.phase1_spp = int(rp.phase1_spp)
        self.temporal_phase1_spp = int(rp.temporal_phase1_spp)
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
        self.phase1_totals = np.zeros(SMS_STATS_N, np.float64)
        self.stored = 0
        self.records_truncated = 0
        self.record_kernel = program.kernel("reuse_record")
        self.reuse_kernel = program.kernel("reuse_pass")
        self._records_ready = False  # phase 1 has run for this frame (frame_ready)
        # Temporal reuse: the previous frame's pool, offsets and counts (double-buffered with the
        # current ones), and a pool capacity fixed at the first frame so that device memory does
        # not grow over a sequence.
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
        self.records_truncated = 0
        if self.temporal and self._records_ready:
            cur = (self.pool, self.offsets, self.counts, self.host_offsets.copy(), self.host_counts.copy())
            if self.prev is None:
                mf = cl.mem_flags
                n = self.num_pixels
                self.prev = (cl.Buffer(self.ctx, mf.READ_WRITE, self.pool_capacity * RECORD_BYTES), cl.Buffer(self.ctx, mf.READ_WRITE, 4 * n), cl.Buffer(self.ctx, mf.READ_WRITE, 4 * n), None, None)
            # Swap: this frame's pool becomes the previous one, the old previous buffers are reused.
            self.pool, self.offsets, self.counts = self.prev[0], self.prev[1], self.prev[2]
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
        return int(self.scene.reuse.size)

    def prime_tile(self, tile) -> None:
        # Phase 1 over one pixel, then phase 2 on its records; the frame's own phase 1 follows
        # at the first pass, from an empty pool.
        self.record_phase(0, [tile])
        super().prime_tile(tile)
        self.host_counts[:] = 0
        self.host_offsets[:] = 0
        self.phase1_totals[:] = 0
        self.pool, self.pool_capacity, self.stored = None, 0, 0
        self._records_ready = False

    # ---- phase 1 ----
    def _record_tile(self, tile, seed: int) -> tuple[np.ndarray, np.ndarray]:
        count = tile.count
        p1_seed = np.uint32(seed ^ PHASE1_SEED_SALT)
        spp = self.frame_phase1_spp()
        slots = spp * SMS_REQUESTS_PER_SAMPLE
        self.enqueue_pt(tile, 0, spp, int(p1_seed), center_first=True)
        prev = self.previous_pool_args()
        args = [self.requests, np.int32(slots), self.config, np.float32(self.scene.reuse.dedup_threshold), *prev]
        args += [np.int32(self.scene.reuse.max_age), self.scratch, self.scratch_counts, self.stats_buf, tile.vec(), p1_seed]
        self.record_kernel(self.queue, (tile.global_size,), (LOCAL_SIZE,), *self.devscene.args, *args)
        cl.enqueue_copy(self.queue, self.host_scratch_counts[:count], self.scratch_counts)
        cl.enqueue_copy(self.queue, self.host_scratch[:count], self.scratch)
        cl.enqueue_copy(self.queue, self.host_stats[:count], self.stats_buf)
        self.queue.finish()
        self.phase1_totals += sum_stats(self.host_stats[:count])
        c = self.host_scratch_counts[:count]
        pixels = tile.pixels(self.scene.width)
        self.host_counts[pixels] = c
        mask = np.arange(REUSE_SCRATCH)[None, :] < c[:, None]
        return self.host_scratch[:count][mask], np.repeat(pixels, c)

    def previous_pool_args(self) -> list:
        """The previous frame's pool for temporal reuse, or placeholders with use_prev = 0."""
        if self.temporal and self.prev is not None:
            return [self.prev[0], self.prev[1], self.prev[2], np.int32(1)]
        return [self.counts, self.offsets, self.counts, np.int32(0)]

    def record_phase(self, seed: int, tiles=None) -> None:
        """Phase 1 over `tiles` (default: the whole frame); the pool is packed in pixel order."""
        tiles = self.tiles() if tiles is None else tiles
        self.host_counts[:] = 0
        recs, pix = [], []
        for tile in tiles:
            r, p = self._record_tile(tile, seed)
            recs.append(r)
            pix.append(p)
        records = np.concatenate(recs) if recs else np.zeros((0, 4), np.float32)
        order = np.argsort(np.concatenate(pix) if pix else np.zeros(0, np.int64), kind="stable")
        records = records[order]
        self.host_offsets[:] = np.concatenate([[0], np.cumsum(self.host_counts)[:-1]]).astype(np.int32)
        self.stored = len(records)
        self.host_records = records  # (stored, 4): what phase 2 reads, kept for inspection
        self.upload_pool(records)
        self._records_ready = True

    def upload_pool(self, records: np.ndarray) -> None:
        mf = cl.mem_flags
        need = max(len(records), 1)
        if self.pool is None:
            # A sequence keeps the first frame's capacity, with headroom for the records temporal
            # merging adds; a still gets exactly what it found.
            self.pool_capacity = need if not self.temporal else TEMPORAL_POOL_HEADROOM * need + self.num_pixels
            self.pool = self._pool_buffer(self.pool_capacity)
        elif need > self.pool_capacity:
            if self.temporal:
                records = self._truncate(records)
            else:
                self.pool_capacity = need
                self.pool = self._pool_buffer(self.pool_capacity)
        if len(records):
            cl.enqueue_copy(self.queue, self.pool, np.ascontiguousarray(records, np.float32))
        cl.enqueue_copy(self.queue, self.offsets, self.host_offsets)
        cl.enqueue_copy(self.queue, self.counts, self.host_counts)
        self.queue.finish()

    # ---- phase 2 ----
    def estimate(self, tile, spp: int, seed: int) -> None:
        rp = self.scene.reuse
        args = [self.requests, np.int32(spp * SMS_REQUESTS_PER_SAMPLE), self.config, self.pool, self.offsets, self.counts]
        args += [np.int32(rp.size), np.float32(rp.dedup_threshold), self.out_rgb, self.out_nonfinite]
        if self.caustics:
            args.append(self.out_caustic)
        args += self.sms_out_args()
        args += [self.stats_buf, tile.vec(), np.uint32(seed)]
        self.reuse_kernel(self.queue, (tile.global_size,), (LOCAL_SIZE,), *self.devscene.args, *args)

    def run_pass(self, film, tiles, sample_offset, spp, seed, until=None):
        if not self._records_ready:
            self.record_phase(seed, tiles)
        return super().run_pass(film, tiles, sample_offset, spp, seed, until)

    def _pool_buffer(self, capacity: int) -> cl.Buffer:
        """The record pool, sized only after phase 1 has counted the records: checked against the
        device's limits like the planned buffers."""
        check_plan([("reuse.pool", capacity * RECORD_BYTES)], self.program.device, [("reuse.previous_pool", capacity * RECORD_BYTES if self.prev else 0)])
        return cl.Buffer(self.ctx, cl.mem_flags.READ_WRITE, capacity * RECORD_BYTES)

    def _truncate(self, records: np.ndarray) -> np.ndarray:
        """Keeps the records that fit the fixed pool, pixel by pixel in order (counted)."""
        cap = self.pool_capacity
        keep = np.clip(cap - self.host_offsets, 0, self.host_counts)
        self.records_truncated += int((self.host_counts - keep).sum())
        # The pool is packed pixel by pixel: a record's index within its pixel decides.
        within = np.arange(len(records)) - np.repeat(self.host_offsets, self.host_counts)
        mask = within < np.repeat(keep, self.host_counts)
        self.host_counts[:] = keep
        self.host_offsets[:] = np.concatenate([[0], np.cumsum(keep)[:-1]]).astype(np.int32)
        return records[mask]

    def storage_bytes(self) -> int:
        pools = 2 if self.prev is not None else 1
        return pools * (self.pool_capacity * RECORD_BYTES + 8 * self.num_pixels)

    def dynamic_bytes(self) -> int:
        return self.pool_capacity * RECORD_BYTES * (2 if self.prev is not None else 1)

    def method_stats_from(self, totals: np.ndarray, integrators: list) -> dict:
        t = totals
        requests = int(t[STAT["reuse_requests"]])
        p1 = sum(i.phase1_totals for i in integrators)
        return {
            "manifold": manifold_stats(t),
            "reuse": {
                "phase1_spp": self.frame_phase1_spp(),
                "size": int(self.scene.reuse.size),
                "stored_paths": int(sum(i.stored for i in integrators)),
                "storage_bytes": int(sum(i.storage_bytes() for i in integrators)),
                "trials_mean": float(t[STAT["reuse_starts"]]) / requests if requests else 0.0,
                "requests": requests,
                "requests_without_records": int(t[STAT["reuse_empty"]]),
                "records_dropped": int(p1[STAT["reuse_dropped"]]) + sum(i.records_truncated for i in integrators),
                "temporal": self.temporal,
                "phase1": manifold_stats(p1),
            },
        }
