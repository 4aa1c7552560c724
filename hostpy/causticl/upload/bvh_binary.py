"""The binary half of the BVH build: top-down binned SAH, one level of the tree at a time.

The per-primitive work of a level (binning, SAH, partition, children's bounds) runs in
`kernels/passes/bvh_build.cl` on the CPU OpenCL device, one task per work-item; numpy keeps the
tasks and the nodes. Leaves hold one kind of primitive (triangles or analytic), at most 8.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pyopencl as cl

from causticl.errors import DeviceError, InputError
from causticl.opencl import program
from causticl.opencl.constants import SPLIT_LEAF
from causticl.opencl.context import context_and_queue
from causticl.opencl.device import select_devices

_BUILD_KERNEL = "passes/bvh_build.cl"
# Bytes per task the kernel writes: one int4 split, and two children of four float4 boxes each.
_SPLIT_BYTES = 16
_CHILD_BOX_BYTES = 128

_BUILD_ENV: dict = {}


def _build_env():
    """CPU device, context, queue and the build kernel, made once per process."""
    if not _BUILD_ENV:
        try:
            device = select_devices("cpu")[0]
        except InputError as exc:
            raise DeviceError("the BVH build needs an OpenCL CPU device (pocl-binary-distribution provides one)") from exc
        ctx, queue = context_and_queue(device)
        built = program.build(ctx, device, [_BUILD_KERNEL], {})
        _BUILD_ENV.update(device=device, ctx=ctx, queue=queue, kernel=built.kernel("bvh_split_level"))
    return _BUILD_ENV


@dataclass
class Binary:
    lo: np.ndarray
    hi: np.ndarray
    left: np.ndarray  # -1 for a leaf
    right: np.ndarray
    begin: np.ndarray  # leaf: range in perm
    count: np.ndarray
    perm: np.ndarray  # primitive ids in leaf order
    n: int
    level_starts: list  # node ids are allocated level by level: level k is level_starts[k]..[k+1]


@dataclass
class _Tasks:
    """The nodes of one level still to split: box rows (box lo, box hi, centroid lo, centroid hi),
    range of primitives, how many of them are analytic, and the node each task fills."""

    box: np.ndarray  # (n, 4, 4) float32
    begin: np.ndarray
    count: np.ndarray
    analytic: np.ndarray
    node: np.ndarray


def _root_task(scene_box: np.ndarray, nv: int, n_analytic: int) -> _Tasks:
    # The root's centroid box may be its whole box: binning clamps, and its children get exact ones.
    box = np.zeros((1, 4, 4), np.float32)
    box[0, 0, :3] = box[0, 2, :3] = scene_box[0]
    box[0, 1, :3] = box[0, 3, :3] = scene_box[1]
    return _Tasks(box, np.zeros(1, np.int64), np.array([nv], np.int64), np.array([n_analytic], np.int64), np.zeros(1, np.int64))


class _DeviceLevels:
    """The build's device buffers: boxes and ids in task order, which the kernel partitions into
    the other set of buffers level by level, and the leaf order it writes to perm. (Ids stay out
    of the boxes' spare lane: as floats they are denormals, which cost x86 a microcode assist in
    every add.)"""

    def __init__(self, prim_lo: np.ndarray, prim_hi: np.ndarray, valid_ids: np.ndarray, num_triangles: int) -> None:
        env = _build_env()
        self.ctx, self.queue, self.kernel = env["ctx"], env["queue"], env["kernel"]
        self.num_triangles = num_triangles
        nv = len(valid_ids)
        mf = cl.mem_flags
        lo4 = np.zeros((nv, 4), np.float32)
        hi4 = np.zeros((nv, 4), np.float32)
        lo4[:, :3] = prim_lo[valid_ids]
        hi4[:, :3] = prim_hi[valid_ids]
        ids = valid_ids.astype(np.int32)
        self.src = [cl.Buffer(self.ctx, mf.READ_WRITE | mf.COPY_HOST_PTR, hostbuf=a) for a in (lo4, hi4, ids)]
        self.dst = [cl.Buffer(self.ctx, mf.READ_WRITE, size=a.nbytes) for a in (lo4, hi4, ids)]
        self.perm = np.empty(nv, np.int32)
        self.d_perm = cl.Buffer(self.ctx, mf.WRITE_ONLY, size=self.perm.nbytes)

    def split(self, t: _Tasks, depth: int) -> tuple[np.ndarray, cl.Buffer]:
        """Runs the kernel over one level: each task's split (int4) and its children's boxes."""
        ctx, mf, local = self.ctx, cl.mem_flags, program.LOCAL_SIZE
        nt = len(t.begin)
        tasks = np.zeros((nt, 4), np.int32)
        tasks[:, 0] = t.begin
        tasks[:, 1] = t.count
        tasks[:, 2] = depth
        tasks[:, 3] = t.analytic
        # Per-level buffers: a level holds up to one task per primitive (type splits of pairs).
        d_tasks = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=tasks)
        d_task_box = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=np.ascontiguousarray(t.box, np.float32))
        d_split = cl.Buffer(ctx, mf.WRITE_ONLY, size=_SPLIT_BYTES * nt)
        d_child_box = cl.Buffer(ctx, mf.WRITE_ONLY, size=_CHILD_BOX_BYTES * nt)
        groups = max(2, -(-nt // local))
        self.kernel(self.queue, (groups * local,), (local,), *self.src, *self.dst, self.d_perm, d_tasks, d_task_box, d_split,
                    d_child_box, np.int32(nt), np.int32(groups), np.int32(self.num_triangles))
        self.src, self.dst = self.dst, self.src
        split = np.empty((nt, 4), np.int32)
        cl.enqueue_copy(self.queue, split, d_split)
        return split, d_child_box

    def child_boxes(self, d_child_box: cl.Buffer, nt: int) -> np.ndarray:
        child_box = np.empty((nt, 2, 4, 4), np.float32)
        cl.enqueue_copy(self.queue, child_box, d_child_box)
        return child_box

    def leaf_order(self) -> np.ndarray:
        cl.enqueue_copy(self.queue, self.perm, self.d_perm)
        self.queue.finish()
        return self.perm


def _children(t: _Tasks, split: np.ndarray, child_box: np.ndarray, s: np.ndarray, kids: np.ndarray) -> _Tasks:
    """The next level's tasks: both children of every task split at this one."""
    nl = split[s, 1].astype(np.int64)
    sb, sc = t.begin[s], t.count[s]
    return _Tasks(
        box=child_box[s].reshape(2 * len(kids), 4, 4),
        begin=np.stack([sb, sb + nl], axis=1).reshape(-1),
        count=np.stack([nl, sc - nl], axis=1).reshape(-1),
        analytic=split[s, 2:4].astype(np.int64).reshape(-1),
        node=np.stack([kids, kids + 1], axis=1).reshape(-1),
    )


def build_binary(
    prim_lo: np.ndarray, prim_hi: np.ndarray, valid_ids: np.ndarray, num_triangles: int, scene_box: np.ndarray
) -> Binary:
    nv = len(valid_ids)
    cap = max(2 * nv - 1, 1)
    lo = np.zeros((cap, 3), np.float32)
    hi = np.zeros((cap, 3), np.float32)
    left = np.full(cap, -1, np.int64)
    right = np.full(cap, -1, np.int64)
    begin = np.zeros(cap, np.int64)
    count = np.zeros(cap, np.int64)
    if nv == 0:
        return Binary(lo[:0], hi[:0], left[:0], right[:0], begin[:0], count[:0], valid_ids.astype(np.int32), 0, [0])

    dev = _DeviceLevels(prim_lo, prim_hi, valid_ids, num_triangles)
    t = _root_task(scene_box, nv, int((valid_ids >= num_triangles).sum()))
    depth = 0
    n_nodes = 1
    level_starts = [0, 1]
    while len(t.begin):
        split, d_child_box = dev.split(t, depth)
        lo[t.node] = t.box[:, 0, :3]
        hi[t.node] = t.box[:, 1, :3]
        is_leaf = split[:, 0] == SPLIT_LEAF
        leaf_nodes = t.node[is_leaf]
        begin[leaf_nodes] = t.begin[is_leaf]
        count[leaf_nodes] = t.count[is_leaf]
        s = ~is_leaf
        ns = int(s.sum())
        if ns == 0:
            break
        child_box = dev.child_boxes(d_child_box, len(t.begin))
        kids = n_nodes + 2 * np.arange(ns, dtype=np.int64)
        left[t.node[s]] = kids
        right[t.node[s]] = kids + 1
        n_nodes += 2 * ns
        level_starts.append(n_nodes)
        t = _children(t, split, child_box, s, kids)
        depth += 1
    perm = dev.leaf_order()
    n = n_nodes
    return Binary(lo[:n], hi[:n], left[:n], right[:n], begin[:n], count[:n], perm, n, level_starts)
