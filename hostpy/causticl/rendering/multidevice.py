"""One frame on several OpenCL devices at once.

Every device gets its own session (context, queue, program built for it, buffers). The frame is
cut into Morton-ordered square tiles whose side is a multiple of the reuse range, so a range
never straddles two devices. For pt and SMS a shared queue hands the tiles of a pass to whichever
device is free, so faster devices simply take more; for an integrator that says it
needs_static_tiles (reuse: a tile's path records live on the device that recorded them) each
device keeps a fixed run of the Morton order, sized by its share of the compute units. Since random numbers are
per pixel and sample, and every pixel's pass partition is the same, the split does not change
the image: identical devices give the single-device render bit for bit.
"""

from __future__ import annotations

import queue as _queue
import sys
import threading
import time as _time

import pyopencl as cl

from causticl.errors import CausticlError, DeviceError
from causticl.integrators.base import morton_tiles

# Tile side in pixels: large enough that a launch amortises its overhead, small enough that the
# queue balances two or more devices over a frame of a few hundred pixels a side.
TILE_SIZE = 64


def tile_size(scene) -> int:
    """TILE_SIZE rounded to whole reuse regions, which no tile may cut."""
    s = scene.reuse.region
    return max(TILE_SIZE // s, 1) * s


class DeviceGroup:
    def __init__(self, sessions: list, failures: list[dict], log=None):
        if not sessions:
            raise DeviceError("no device could render: " + "; ".join(f"{f['name']}: {f['error']}" for f in failures))
        self.sessions = sessions
        self.failures = failures
        self.log = log or (lambda m: print(m, file=sys.stderr))
        scene = sessions[0].scene
        self.tiles = morton_tiles(scene.width, scene.height, tile_size(scene))
        self.static = sessions[0].integrator.needs_static_tiles
        cu = [max(1, s.device.cl_device.max_compute_units) for s in sessions]
        self.weights = [c / sum(cu) for c in cu]
        self.owned = self._assign(self.weights) if self.static else None
        self.per_device = [{"name": s.device.name, "spec": s.device.spec, "tiles": 0, "samples": 0, "time_s": 0.0, "bytes": s.device_bytes} for s in sessions]

    def _assign(self, weights: list[float]) -> list[list]:
        """Contiguous runs of the Morton order, in proportion to the weights."""
        n = len(self.tiles)
        out, start, acc = [], 0, 0.0
        for i, w in enumerate(weights):
            acc += w
            end = n if i == len(weights) - 1 else int(round(acc * n))
            out.append(self.tiles[start:end])
            start = end
        return out

    def _drop(self, i: int, exc: Exception) -> None:
        s = self.sessions[i]
        self.failures.append({"name": s.device.name, "spec": s.device.spec, "error": str(exc)})
        self.log(f"causticl: warning: device {s.device.name} failed ({exc}); continuing on the others")
        del self.sessions[i]
        del self.per_device[i]
        del self.weights[i]
        if not self.sessions:
            raise DeviceError("every device failed: " + "; ".join(f"{f['name']}: {f['error']}" for f in self.failures))
        total = sum(self.weights)
        self.weights = [w / total for w in self.weights]
        if self.static:
            # The tiles' records were on the lost device: every survivor records its new share.
            self.owned = self._assign(self.weights)
            for s in self.sessions:
                s.integrator.discard_frame_state()

    def run_pass(self, film, sample_offset: int, spp: int, seed: int) -> None:
        work = _queue.Queue()
        if not self.static:
            for t in self.tiles:
                work.put(t)
        errors: dict[int, Exception] = {}
        done_tiles: list[list] = [[] for _ in self.sessions]

        def worker(i: int) -> None:
            integ = self.sessions[i].integrator
            t0 = _time.perf_counter()
            try:
                if self.static:
                    integ.run_pass(film, self.owned[i], sample_offset, spp, seed)
                    done_tiles[i] = list(self.owned[i])
                else:
                    while True:
                        try:
                            tile = work.get_nowait()
                        except _queue.Empty:
                            break
                        try:
                            integ.run_pass(film, [tile], sample_offset, spp, seed)
                        except BaseException:
                            work.put(tile)  # another device renders it
                            raise
                        done_tiles[i].append(tile)
            except (cl.Error, CausticlError, MemoryError) as exc:
                errors[i] = exc
            self.per_device[i]["time_s"] += _time.perf_counter() - t0

        threads = [threading.Thread(target=worker, args=(i,), daemon=True) for i in range(len(self.sessions))]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        for i, tiles in enumerate(done_tiles):
            self.per_device[i]["tiles"] += len(tiles)
            self.per_device[i]["samples"] += spp * sum(t.count for t in tiles)
        for i in sorted(errors, reverse=True):
            self._drop(i, errors[i])
        if errors and not self.static:
            # Tiles the failed devices left in the queue are rendered now by the others.
            rest = []
            while not work.empty():
                rest.append(work.get_nowait())
            for tile in rest:
                self.sessions[0].integrator.run_pass(film, [tile], sample_offset, spp, seed)

    def stats(self) -> dict:
        return {"devices": self.per_device, "device_failures": self.failures}


def open_group(scene, method, devices, open_session, log=None, **kw) -> DeviceGroup:
    sessions, failures = [], []
    for dev in devices:
        try:
            sessions.append(open_session(scene, method, dev, log=log, **kw))
        except (DeviceError, cl.Error, MemoryError) as exc:
            failures.append({"name": dev.name, "spec": dev.spec, "error": str(exc)})
            (log or (lambda m: print(m, file=sys.stderr)))(f"causticl: warning: device {dev.name} cannot render ({exc}); continuing on the others")
    group = DeviceGroup(sessions, failures, log)
    if group.static:
        # Priming left no records; each device records its own share at the first pass.
        for s in sessions:
            s.integrator.discard_frame_state()
    return group
