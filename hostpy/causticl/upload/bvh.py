"""The scene BVH: a binned-SAH build over triangles and analytic primitives, collapsed to 8-wide nodes.

Build, in three steps:
1. A top-down binary build with binned SAH (up to 32 bins per axis), one level at a time. The
   per-primitive work of a level (binning, SAH, partition, children's bounds) runs in
   `kernels/bvh_build.cl` on the CPU OpenCL device, one task per work-item; numpy keeps the
   tasks and nodes. Leaves hold one kind of primitive, at most 8.
2. The binary tree is collapsed to WIDTH-wide nodes by dynamic programming on the SAH cost.
3. Nodes are laid out depth-first, and triangles in leaf order as packets of four
   (kernels/geometry/intersect.h), so that a subtree's data is contiguous in memory.

Device layout (kernels/traverse.h is the other half of this contract):
  nodes         float32 (N, 7, 8): rows lo_x hi_x lo_y hi_y lo_z hi_z, then 8 int32 child slots
  tris          float32 (P, 10, 4): packets, rows 3 k + c = coordinate c of vertex k, row 9 = ids
  tri_loc       int32 (T,): triangle id -> packet * 4 + lane (-1 for a triangle left out)
  analytic      AnalyticPrim (A,): as given
  analytic_ids  int32: analytic leaf entries -> AnalyticPrim index
followed by the scalar num_triangles (GEOMETRY_ARGS). Primitive ids are the caller's: triangles
0..T-1 in the order given, analytic primitives T + i. Primitives with non-finite coordinates are
left out (they can never be hit).
"""

from __future__ import annotations

import platform
import time
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
import pyopencl as cl

from causticl.errors import DeviceError, InputError
from causticl.opencl import program, structs

# Layout constants mirrored in kernels/traverse.h and geometry/intersect.h (tests/test_bvh.py
# compares them with the compiled header).
WIDTH = 8
NODE_ROWS = 7
PACKET = 4
PACKET_ROWS = 10
STACK_SIZE = 192
LEAF_ANALYTIC = 1
LEAF_COUNT_SHIFT = 1
LEAF_COUNT_MASK = 7
LEAF_OFFSET_SHIFT = 4
MAX_LEAF_ENTRIES = LEAF_COUNT_MASK + 1

SHAPE_RECTANGLE, SHAPE_DISK, SHAPE_SPHERE, SHAPE_CYLINDER = 1, 2, 3, 4
KIND_DEFINES = {SHAPE_RECTANGLE: "HAS_RECTANGLE", SHAPE_DISK: "HAS_DISK", SHAPE_SPHERE: "HAS_SPHERE", SHAPE_CYLINDER: "HAS_CYLINDER"}

# Analytic boxes are padded by this fraction of their largest coordinate: it covers the rounding
# of the float32 parameters and of the intersection routines (a few ulps), so a hit the routine
# reports always lies inside its leaf's box.
BOUNDS_PAD_REL = 2.0**-20

# SAH cost of the final tree, in units of one packet (or analytic) test; an 8-wide node test
# costs about the same.
SAH_NODE_COST = 1.0
SAH_PRIM_COST = 1.0

_SPLIT_LEAF = 0
_BUILD_KERNEL = "passes/bvh_build.cl"


@dataclass
class BVH:
    """Host arrays of the device layout (module docstring) and figures of the build."""

    nodes: np.ndarray
    tris: np.ndarray
    tri_loc: np.ndarray
    analytic: np.ndarray
    analytic_ids: np.ndarray
    num_triangles: int
    num_analytic: int
    build_s: float
    num_nodes: int  # wide nodes
    num_leaves: int
    num_binary_nodes: int
    sah_cost: float  # relative to the root box, SAH_NODE_COST per node and SAH_PRIM_COST per packet
    max_stack: int  # largest traversal stack a ray can need
    bounds: np.ndarray  # (2, 3) scene box, float32
    kinds: set = field(default_factory=set)  # feature switches the primitives need

    @property
    def num_packets(self) -> int:
        return len(self.tris)

    def host_arrays(self) -> list[np.ndarray]:
        """The device arrays in GEOMETRY_ARGS order; empty ones become one placeholder element."""
        arrays = [self.nodes, self.tris, self.tri_loc, self.analytic, self.analytic_ids]
        return [a if a.size else np.zeros(1, dtype=a.dtype) for a in arrays]

    @property
    def nbytes(self) -> int:
        return int(sum(a.nbytes for a in self.host_arrays()))

    def device_buffers(self, ctx: cl.Context) -> list:
        """pyopencl Buffers and scalars in the order of the GEOMETRY_ARGS kernel parameters."""
        mf = cl.mem_flags
        bufs: list = [cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=np.ascontiguousarray(a)) for a in self.host_arrays()]
        bufs.append(np.int32(self.num_triangles))
        return bufs

    def defines(self) -> dict[str, int]:
        """The HAS_* switches for the primitive kinds present."""
        return {k: 1 for k in sorted(self.kinds)}


@lru_cache(maxsize=1)
def _host_has_avx() -> bool:
    if platform.machine().lower() not in ("x86_64", "amd64"):
        return False
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("flags"):
                    return " avx " in f" {line.split(':', 1)[1].strip()} "
    except OSError:
        pass
    return False


def device_defines(device) -> dict[str, int]:
    """Traversal switches that depend on the device rather than the scene.

    CAUSTICL_X86_AVX: the child-mask extraction of the 8-wide node test becomes one vmovmskps
    (10% faster where node tests dominate), and pushed children are prefetched (10-20% on
    incoherent rays). Only for PoCL CPU devices on an x86-64 host with AVX, where PoCL compiles
    for the host CPU and all address spaces are one; elsewhere the portable forms are used.
    """
    if device.is_pocl and device.is_cpu and _host_has_avx():
        return {"CAUSTICL_X86_AVX": 1}
    return {}


# ---------------------------------------------------------------------------------------------
# bounds


def _round_out(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """float64 box -> the smallest float32 box around it."""
    lo32 = lo.astype(np.float32)
    hi32 = hi.astype(np.float32)
    lo32 = np.where(lo32.astype(np.float64) > lo, np.nextafter(lo32, np.float32(-np.inf)), lo32)
    hi32 = np.where(hi32.astype(np.float64) < hi, np.nextafter(hi32, np.float32(np.inf)), hi32)
    return lo32, hi32


def analytic_bounds(analytic: np.ndarray) -> np.ndarray:
    """(A, 2, 3) float32 boxes (min, max) of AnalyticPrim records, padded by BOUNDS_PAD_REL."""
    a = np.asarray(analytic)
    n = len(a)
    if n == 0:
        return np.zeros((0, 2, 3), np.float32)
    c = a["center"][:, :3].astype(np.float64)
    r = a["center"][:, 3].astype(np.float64)[:, None]
    ax = a["ax"][:, :3].astype(np.float64)
    ay = a["ay"][:, :3].astype(np.float64)
    az = a["az"][:, :3].astype(np.float64)
    length = a["az"][:, 3].astype(np.float64)[:, None]
    kind = a["kind"]
    ext = np.full((n, 3), np.nan)
    lo = np.full((n, 3), np.nan)
    hi = np.full((n, 3), np.nan)
    rect = kind == SHAPE_RECTANGLE
    ext[rect] = np.abs(ax[rect]) + np.abs(ay[rect])
    disk = kind == SHAPE_DISK
    ext[disk] = np.sqrt(ax[disk] ** 2 + ay[disk] ** 2)  # exact box of an ellipse
    sph = kind == SHAPE_SPHERE
    ext[sph] = np.broadcast_to(np.abs(r[sph]), (int(sph.sum()), 3))
    planar_or_sphere = rect | disk | sph
    lo[planar_or_sphere] = c[planar_or_sphere] - ext[planar_or_sphere]
    hi[planar_or_sphere] = c[planar_or_sphere] + ext[planar_or_sphere]
    cyl = kind == SHAPE_CYLINDER
    if cyl.any():
        p0 = c[cyl]
        axis = az[cyl] / np.linalg.norm(az[cyl], axis=1, keepdims=True)
        p1 = p0 + axis * length[cyl]
        rim = np.abs(r[cyl]) * np.sqrt(np.clip(1.0 - axis**2, 0.0, 1.0))
        lo[cyl] = np.minimum(p0, p1) - rim
        hi[cyl] = np.maximum(p0, p1) + rim
    unknown = ~(planar_or_sphere | cyl)
    if unknown.any():
        raise ValueError(f"AnalyticPrim kind {int(kind[unknown][0])} is not a known analytic shape")
    pad = BOUNDS_PAD_REL * np.maximum(np.abs(lo).max(axis=1), np.abs(hi).max(axis=1))[:, None]
    lo32, hi32 = _round_out(lo - pad, hi + pad)
    return np.stack([lo32, hi32], axis=1)


def _half_area(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    e = np.maximum(hi.astype(np.float64) - lo.astype(np.float64), 0.0)
    return e[..., 0] * e[..., 1] + e[..., 1] * e[..., 2] + e[..., 2] * e[..., 0]


# ---------------------------------------------------------------------------------------------
# binary build (levels on the OpenCL CPU device)

_BUILD_ENV: dict = {}


def _build_env():
    """CPU device, context, queue and the build kernel, made once per process."""
    if not _BUILD_ENV:
        from causticl.opencl.context import context_and_queue
        from causticl.opencl.device import select_devices

        try:
            device = select_devices("cpu")[0]
        except InputError as exc:
            raise DeviceError("the BVH build needs an OpenCL CPU device (pocl-binary-distribution provides one)") from exc
        ctx, queue = context_and_queue(device)
        built = program.build(ctx, device, [_BUILD_KERNEL], {})
        _BUILD_ENV.update(device=device, ctx=ctx, queue=queue, kernel=built.kernel("bvh_split_level"))
    return _BUILD_ENV


@dataclass
class _Binary:
    lo: np.ndarray
    hi: np.ndarray
    left: np.ndarray  # -1 for a leaf
    right: np.ndarray
    begin: np.ndarray  # leaf: range in perm
    count: np.ndarray
    perm: np.ndarray  # primitive ids in leaf order
    n: int
    level_starts: list  # node ids are allocated level by level: level k is level_starts[k]..[k+1]


def _build_binary(
    prim_lo: np.ndarray, prim_hi: np.ndarray, valid_ids: np.ndarray, num_triangles: int, scene_box: np.ndarray
) -> _Binary:
    nv = len(valid_ids)
    cap = max(2 * nv - 1, 1)
    lo = np.zeros((cap, 3), np.float32)
    hi = np.zeros((cap, 3), np.float32)
    left = np.full(cap, -1, np.int64)
    right = np.full(cap, -1, np.int64)
    begin = np.zeros(cap, np.int64)
    count = np.zeros(cap, np.int64)
    if nv == 0:
        return _Binary(lo[:0], hi[:0], left[:0], right[:0], begin[:0], count[:0], valid_ids.astype(np.int32), 0, [0])

    env = _build_env()
    ctx, queue, kernel = env["ctx"], env["queue"], env["kernel"]
    mf = cl.mem_flags
    # Boxes and ids in task order; the kernel partitions them into the other set of buffers level
    # by level, and writes a leaf's ids to perm. (Ids stay out of the boxes' spare lane: as floats
    # they are denormals, which cost x86 a microcode assist in every add.)
    lo4 = np.zeros((nv, 4), np.float32)
    hi4 = np.zeros((nv, 4), np.float32)
    lo4[:, :3] = prim_lo[valid_ids]
    hi4[:, :3] = prim_hi[valid_ids]
    ids = valid_ids.astype(np.int32)
    src = [cl.Buffer(ctx, mf.READ_WRITE | mf.COPY_HOST_PTR, hostbuf=a) for a in (lo4, hi4, ids)]
    dst = [cl.Buffer(ctx, mf.READ_WRITE, size=a.nbytes) for a in (lo4, hi4, ids)]
    perm = np.empty(nv, np.int32)
    d_perm = cl.Buffer(ctx, mf.WRITE_ONLY, size=perm.nbytes)

    # The root's centroid box may be its whole box: binning clamps, and its children get exact ones.
    t_box = np.zeros((1, 4, 4), np.float32)
    t_box[0, 0, :3] = t_box[0, 2, :3] = scene_box[0]
    t_box[0, 1, :3] = t_box[0, 3, :3] = scene_box[1]
    t_begin = np.zeros(1, np.int64)
    t_count = np.array([nv], np.int64)
    t_analytic = np.array([int((valid_ids >= num_triangles).sum())], np.int64)
    t_node = np.zeros(1, np.int64)
    depth = 0
    n_nodes = 1
    level_starts = [0, 1]
    local = program.LOCAL_SIZE
    while len(t_begin):
        nt = len(t_begin)
        tasks = np.zeros((nt, 4), np.int32)
        tasks[:, 0] = t_begin
        tasks[:, 1] = t_count
        tasks[:, 2] = depth
        tasks[:, 3] = t_analytic
        # Per-level buffers: a level holds up to one task per primitive (type splits of pairs).
        d_tasks = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=tasks)
        d_task_box = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=np.ascontiguousarray(t_box, np.float32))
        d_split = cl.Buffer(ctx, mf.WRITE_ONLY, size=16 * nt)
        d_child_box = cl.Buffer(ctx, mf.WRITE_ONLY, size=128 * nt)
        groups = max(2, -(-nt // local))
        kernel(queue, (groups * local,), (local,), *src, *dst, d_perm, d_tasks, d_task_box, d_split, d_child_box,
               np.int32(nt), np.int32(groups), np.int32(num_triangles))
        src, dst = dst, src
        split = np.empty((nt, 4), np.int32)
        cl.enqueue_copy(queue, split, d_split)
        lo[t_node] = t_box[:, 0, :3]
        hi[t_node] = t_box[:, 1, :3]
        is_leaf = split[:, 0] == _SPLIT_LEAF
        leaf_nodes = t_node[is_leaf]
        begin[leaf_nodes] = t_begin[is_leaf]
        count[leaf_nodes] = t_count[is_leaf]
        s = ~is_leaf
        ns = int(s.sum())
        if ns == 0:
            break
        child_box = np.empty((nt, 2, 4, 4), np.float32)
        cl.enqueue_copy(queue, child_box, d_child_box)
        kids = n_nodes + 2 * np.arange(ns, dtype=np.int64)
        left[t_node[s]] = kids
        right[t_node[s]] = kids + 1
        n_nodes += 2 * ns
        level_starts.append(n_nodes)
        nl = split[s, 1].astype(np.int64)
        sb, sc = t_begin[s], t_count[s]
        t_begin = np.stack([sb, sb + nl], axis=1).reshape(-1)
        t_count = np.stack([nl, sc - nl], axis=1).reshape(-1)
        t_analytic = split[s, 2:4].astype(np.int64).reshape(-1)
        t_node = np.stack([kids, kids + 1], axis=1).reshape(-1)
        t_box = child_box[s].reshape(2 * ns, 4, 4)
        depth += 1
    cl.enqueue_copy(queue, perm, d_perm)
    queue.finish()
    n = n_nodes
    return _Binary(lo[:n], hi[:n], left[:n], right[:n], begin[:n], count[:n], perm, n, level_starts)


# ---------------------------------------------------------------------------------------------
# wide collapse and layout


def _leaf_units(b: _Binary, num_triangles: int) -> np.ndarray:
    """Tests a binary leaf costs: triangle packets, or analytic primitives one by one."""
    first = b.perm[np.minimum(b.begin, max(len(b.perm) - 1, 0))].astype(np.int64) if len(b.perm) else np.zeros(b.n, np.int64)
    return np.where(first >= num_triangles, b.count, (b.count + PACKET - 1) // PACKET)


def _collapse(b: _Binary, num_triangles: int) -> list[np.ndarray]:
    """Groups the binary tree into WIDTH-wide nodes with the least SAH cost.

    Dynamic programming over the binary tree (after Ylitie, Karras and Laine 2017): cost(n, j) is
    the cheapest way to hand subtree n to a wide parent as at most j child slots, either n itself
    (a leaf, or a wide node made at n) or a split of the j slots between n's two children. Greedy
    top-down collapsing leaves bottom nodes with two children when the tree's depth is not a
    multiple of log2(WIDTH); the optimum fills them. Returns the wide nodes level by level, each
    row listing the binary nodes that become its children.
    """
    if b.n == 0:
        return [np.full((1, WIDTH), -1, np.int64)]
    inner = b.left >= 0
    if not inner[0]:
        row = np.full((1, WIDTH), -1, np.int64)
        row[0, 0] = 0
        return [row]
    area = _half_area(b.lo, b.hi)
    as_slot = np.where(inner, 0.0, SAH_PRIM_COST * area * _leaf_units(b, num_triangles))  # cost(n, 1..W)
    cost = np.repeat(as_slot[:, None], WIDTH + 1, axis=1)
    cost[:, 0] = np.inf
    choice = np.zeros((b.n, WIDTH + 1), np.int8)  # 0: n is one slot; k: k slots left, j - k right
    node_split = np.zeros(b.n, np.int8)  # the split of WIDTH slots when n is a wide node
    starts = b.level_starts
    for lv in range(len(starts) - 2, -1, -1):
        ids = np.arange(starts[lv], starts[lv + 1])
        ids = ids[inner[ids]]
        if not len(ids):
            continue
        cl, cr = cost[b.left[ids]], cost[b.right[ids]]
        split = np.full((len(ids), WIDTH + 1), np.inf)
        best_k = np.zeros((len(ids), WIDTH + 1), np.int8)
        rows = np.arange(len(ids))
        for j in range(2, WIDTH + 1):
            cand = cl[:, 1:j] + cr[:, j - 1 : 0 : -1]  # k = 1..j-1 slots left, j-k right
            k = np.argmin(cand, axis=1)
            split[:, j] = cand[rows, k]
            best_k[:, j] = k + 1
        as_node = SAH_NODE_COST * area[ids] + split[:, WIDTH]
        node_split[ids] = best_k[:, WIDTH]
        cheaper = split[:, 2:] < as_node[:, None]
        cost[ids, 1] = as_node
        cost[ids, 2:] = np.where(cheaper, split[:, 2:], as_node[:, None])
        choice[ids, 2:] = np.where(cheaper, best_k[:, 2:], 0)

    levels = []
    roots = np.zeros(1, np.int64)
    while len(roots):
        n = len(roots)
        k = node_split[roots].astype(np.int64)
        e_row = np.concatenate([np.arange(n), np.arange(n)])
        e_node = np.concatenate([b.left[roots], b.right[roots]])
        e_budget = np.concatenate([k, WIDTH - k])
        out_row, out_node = [], []
        while len(e_row):
            c = choice[e_node, e_budget].astype(np.int64)
            take = c == 0
            out_row.append(e_row[take])
            out_node.append(e_node[take])
            x, kx, jx, rx = e_node[~take], c[~take], e_budget[~take], e_row[~take]
            e_row = np.concatenate([rx, rx])
            e_node = np.concatenate([b.left[x], b.right[x]])
            e_budget = np.concatenate([kx, jx - kx])
        r = np.concatenate(out_row)
        nodes = np.concatenate(out_node)
        order = np.argsort(r, kind="stable")
        r, nodes = r[order], nodes[order]
        first = np.searchsorted(r, np.arange(n))
        col = np.arange(len(r)) - first[r]
        ch = np.full((n, WIDTH), -1, np.int64)
        ch[r, col] = nodes
        levels.append(ch)
        kids = ch[ch >= 0]
        roots = kids[inner[kids]]
    return levels


def _layout(b: _Binary, levels: list[np.ndarray], tris: np.ndarray, num_triangles: int):
    inner = b.left >= 0 if b.n else np.zeros(0, bool)
    n_wide = sum(len(L) for L in levels)
    nodes = np.zeros((n_wide, NODE_ROWS, WIDTH), np.float32)
    nodes[:, 0:6:2, :] = np.inf
    nodes[:, 1:6:2, :] = -np.inf
    child = np.zeros((n_wide, WIDTH), np.int32)

    # Wide nodes come from `levels` breadth-first: the inner slots, in row-major order, are wide
    # nodes 1, 2, ... Subtree sizes and stack needs are gathered bottom-up in that numbering.
    slots_bfs = np.concatenate(levels, axis=0)  # (n_wide, WIDTH) binary ids or -1
    used_bfs = slots_bfs >= 0
    inner_bfs = used_bfs & (inner[np.maximum(slots_bfs, 0)] if b.n else False)
    kid_bfs = np.zeros((n_wide, WIDTH), np.int64)
    kid_bfs[inner_bfs] = 1 + np.arange(int(inner_bfs.sum()))
    starts = np.cumsum([0] + [len(L) for L in levels])
    size = np.ones(n_wide, np.int64)
    # Largest stack a root-to-leaf path can push: each node pushes at most (children - 1).
    need = np.maximum(used_bfs.sum(axis=1) - 1, 0).astype(np.int64)
    below = np.zeros(n_wide, np.int64)
    for li in range(len(levels) - 1, -1, -1):
        rows = slice(starts[li], starts[li + 1])
        kid = np.where(inner_bfs[rows], kid_bfs[rows], 0)
        size[rows] = 1 + np.where(inner_bfs[rows], size[kid], 0).sum(axis=1)
        below[rows] = np.where(inner_bfs[rows], need[kid] + below[kid], 0).max(axis=1)
    max_stack = int(need[0] + below[0])
    # Depth-first (preorder) numbering keeps each subtree's nodes, and its leaves' packets,
    # together in memory.
    pre = np.zeros(n_wide, np.int64)
    for li in range(len(levels)):
        rows = slice(starts[li], starts[li + 1])
        inn = inner_bfs[rows]
        sz = np.where(inn, size[np.where(inn, kid_bfs[rows], 0)], 0)
        first = pre[rows][:, None] + 1 + np.cumsum(sz, axis=1) - sz
        pre[kid_bfs[rows][inn]] = first[inn]
    order = np.argsort(pre)
    slots = slots_bfs[order]
    used = slots >= 0
    safe = np.maximum(slots, 0)
    is_inner_slot = inner_bfs[order]
    is_leaf_slot = used & ~is_inner_slot
    child[is_inner_slot] = pre[kid_bfs[order][is_inner_slot]]

    leaf_bin = slots[is_leaf_slot]
    leaf_begin = b.begin[leaf_bin] if b.n else np.zeros(0, np.int64)
    leaf_count = b.count[leaf_bin] if b.n else np.zeros(0, np.int64)
    first = b.perm[leaf_begin].astype(np.int64) if len(leaf_bin) else np.zeros(0, np.int64)
    leaf_is_an = first >= num_triangles

    # Triangle packets.
    tl = ~leaf_is_an
    t_begin, t_count = leaf_begin[tl], leaf_count[tl]
    t_npk = (t_count + PACKET - 1) // PACKET
    pk_base = np.cumsum(t_npk) - t_npk
    n_pk = int(t_npk.sum())
    pk_leaf = np.repeat(np.arange(len(t_npk)), t_npk)
    pk_index = np.arange(n_pk) - pk_base[pk_leaf]
    lane_pos = pk_index[:, None] * PACKET + np.arange(PACKET)[None, :]
    real = lane_pos < t_count[pk_leaf][:, None]
    lane_pos = np.minimum(lane_pos, t_count[pk_leaf][:, None] - 1)
    lane_prim = b.perm[t_begin[pk_leaf][:, None] + lane_pos].astype(np.int64)
    packets = np.zeros((n_pk, PACKET_ROWS, PACKET), np.float32)
    if n_pk:
        packets[:, :9, :] = tris.reshape(-1, 9)[lane_prim].transpose(0, 2, 1)  # (P, 9 coords, 4 lanes)
        packets[:, 9, :] = lane_prim.astype(np.int32).view(np.float32)
    tri_loc = np.full(num_triangles, -1, np.int32)
    loc = (np.arange(n_pk)[:, None] * PACKET + np.arange(PACKET)[None, :]).astype(np.int32)
    tri_loc[lane_prim[real]] = loc[real]

    # Analytic runs.
    a_begin, a_count = leaf_begin[leaf_is_an], leaf_count[leaf_is_an]
    a_base = np.cumsum(a_count) - a_count
    a_pos = np.repeat(a_begin - a_base, a_count) + np.arange(int(a_count.sum()))
    analytic_ids = (b.perm[a_pos].astype(np.int64) - num_triangles).astype(np.int32)

    code = np.zeros(len(leaf_bin), np.int64)
    code[tl] = (pk_base << LEAF_OFFSET_SHIFT) | ((t_npk - 1) << LEAF_COUNT_SHIFT)
    code[leaf_is_an] = (a_base << LEAF_OFFSET_SHIFT) | ((a_count - 1) << LEAF_COUNT_SHIFT) | LEAF_ANALYTIC
    if len(code) and (code.max() >= 2**31 or (t_npk > MAX_LEAF_ENTRIES).any() or (a_count > MAX_LEAF_ENTRIES).any()):
        raise ValueError("BVH leaf does not fit the child slot encoding")
    child[is_leaf_slot] = (~code).astype(np.int32)

    if b.n:
        for axis in range(3):
            nodes[:, 2 * axis, :] = np.where(used, b.lo[safe, axis], np.inf)
            nodes[:, 2 * axis + 1, :] = np.where(used, b.hi[safe, axis], -np.inf)
    nodes[:, 6, :] = child.view(np.float32)

    # SAH cost relative to the root box.
    root_area = float(_half_area(b.lo[0], b.hi[0])) if b.n else 0.0
    if root_area > 0.0:
        wide_area = np.zeros(n_wide)
        wide_area[0] = root_area
        wide_area[child[is_inner_slot]] = _half_area(b.lo[slots[is_inner_slot]], b.hi[slots[is_inner_slot]])
        leaf_area = _half_area(b.lo[leaf_bin], b.hi[leaf_bin])
        units = np.where(leaf_is_an, leaf_count, (leaf_count + PACKET - 1) // PACKET)
        sah = (SAH_NODE_COST * wide_area.sum() + SAH_PRIM_COST * float((leaf_area * units).sum())) / root_area
    else:
        sah = 0.0
    return nodes, packets, tri_loc, analytic_ids, len(leaf_bin), max_stack, sah


def build(triangles: np.ndarray, analytic: np.ndarray | None = None) -> BVH:
    """BVH over triangles (T, 3, 3) and AnalyticPrim records (A,); either may be empty."""
    t0 = time.perf_counter()
    tris = np.ascontiguousarray(np.asarray(triangles, dtype=np.float32).reshape(-1, 3, 3))
    if analytic is None:
        analytic = structs.zeros("AnalyticPrim", 0)
    analytic = np.ascontiguousarray(np.asarray(analytic, dtype=structs.DTYPES["AnalyticPrim"]).reshape(-1))
    nt, na = len(tris), len(analytic)
    tri_lo = np.minimum(np.minimum(tris[:, 0], tris[:, 1]), tris[:, 2])
    tri_hi = np.maximum(np.maximum(tris[:, 0], tris[:, 1]), tris[:, 2])
    ab = analytic_bounds(analytic)
    prim_lo = np.concatenate([tri_lo, ab[:, 0]], axis=0)
    prim_hi = np.concatenate([tri_hi, ab[:, 1]], axis=0)
    valid = np.isfinite(prim_lo).all(axis=1) & np.isfinite(prim_hi).all(axis=1)
    valid_ids = np.nonzero(valid)[0]
    if len(valid_ids) and len(valid_ids) == len(valid):
        scene_box = np.stack([prim_lo.min(axis=0), prim_hi.max(axis=0)])
    elif len(valid_ids):
        scene_box = np.stack([prim_lo[valid].min(axis=0), prim_hi[valid].max(axis=0)])
    else:
        scene_box = np.zeros((2, 3), np.float32)

    binary = _build_binary(prim_lo, prim_hi, valid_ids, nt, scene_box)
    levels = _collapse(binary, nt)
    nodes, packets, tri_loc, analytic_ids, n_leaves, max_stack, sah = _layout(binary, levels, tris, nt)
    if max_stack > STACK_SIZE:
        raise ValueError(f"BVH needs a traversal stack of {max_stack} entries, more than BVH_STACK_SIZE {STACK_SIZE}")

    kinds = set()
    if valid[:nt].any():
        kinds.add("HAS_TRIANGLES")
    for k in np.unique(analytic["kind"][valid[nt:]]) if na else []:
        kinds.add(KIND_DEFINES[int(k)])
    return BVH(
        nodes=nodes,
        tris=packets,
        tri_loc=tri_loc,
        analytic=analytic,
        analytic_ids=analytic_ids,
        num_triangles=nt,
        num_analytic=na,
        build_s=time.perf_counter() - t0,
        num_nodes=len(nodes),
        num_leaves=n_leaves,
        num_binary_nodes=binary.n,
        sah_cost=sah,
        max_stack=max_stack,
        bounds=scene_box.astype(np.float32),
        kinds=kinds,
    )


# ---------------------------------------------------------------------------------------------
# invariants (used by the tests)


def check_invariants(bvh: BVH, triangles: np.ndarray, analytic: np.ndarray | None = None) -> list[str]:
    """Problems found in the BVH's arrays (empty when it is sound):
    every finite primitive in exactly one leaf and no other primitive in any, each child's box
    inside its parent's box, each primitive's box inside its leaf's box, no node reachable twice."""
    problems: list[str] = []
    tris = np.asarray(triangles, dtype=np.float32).reshape(-1, 3, 3)
    analytic = structs.zeros("AnalyticPrim", 0) if analytic is None else np.asarray(analytic)
    nt = len(tris)
    ab = analytic_bounds(analytic)
    prim_lo = np.concatenate([tris.min(axis=1) if nt else np.zeros((0, 3), np.float32), ab[:, 0]])
    prim_hi = np.concatenate([tris.max(axis=1) if nt else np.zeros((0, 3), np.float32), ab[:, 1]])
    valid = np.isfinite(prim_lo).all(axis=1) & np.isfinite(prim_hi).all(axis=1)

    nodes = bvh.nodes
    n = len(nodes)
    child = nodes[:, 6, :].view(np.int32)
    lo = np.stack([nodes[:, 0], nodes[:, 2], nodes[:, 4]], axis=-1)  # (n, W, 3)
    hi = np.stack([nodes[:, 1], nodes[:, 3], nodes[:, 5]], axis=-1)
    used = (lo <= hi).all(axis=-1)

    seen_parent = np.zeros(n, np.int64)
    parent_lo = np.full((n, 3), -np.inf, np.float32)
    parent_hi = np.full((n, 3), np.inf, np.float32)
    inner = used & (child >= 0)
    if (child[inner] >= n).any() or (child[inner] == 0).any():
        problems.append("a child slot points outside the node array or back at the root")
        return problems
    np.add.at(seen_parent, child[inner], 1)
    if n and (seen_parent[1:] != 1).any():
        problems.append(f"{int((seen_parent[1:] != 1).sum())} nodes do not have exactly one parent")
    r, s = np.nonzero(inner)
    parent_lo[child[r, s]] = lo[r, s]
    parent_hi[child[r, s]] = hi[r, s]
    inside = (lo >= parent_lo[:, None, :]) & (hi <= parent_hi[:, None, :])
    bad = used & ~inside.all(axis=-1)
    if bad.any():
        problems.append(f"{int(bad.sum())} child boxes stick out of their parent's box")

    leaf = used & (child < 0)
    code = ~child[leaf]
    kind = code & LEAF_ANALYTIC
    count = ((code >> LEAF_COUNT_SHIFT) & LEAF_COUNT_MASK) + 1
    offset = code >> LEAF_OFFSET_SHIFT
    llo, lhi = lo[leaf], hi[leaf]
    owner_count = np.zeros(len(valid), np.int64)
    ids_row = bvh.tris[:, 9, :].view(np.int32) if len(bvh.tris) else np.zeros((0, PACKET), np.int32)
    for li in range(len(code)):
        if kind[li] == 0:
            pk = np.arange(offset[li], offset[li] + count[li])
            if len(pk) and pk[-1] >= len(bvh.tris):
                problems.append("a triangle leaf points past the packet array")
                continue
            ids = np.unique(ids_row[pk])
            if (ids >= nt).any() or (ids < 0).any():
                problems.append("a triangle leaf holds a non-triangle id")
                continue
            v = bvh.tris[pk, :9, :].reshape(len(pk), 3, 3, PACKET)  # vertex, coord, lane
            if (v.min(axis=(0, 1, 3)) < llo[li]).any() or (v.max(axis=(0, 1, 3)) > lhi[li]).any():
                problems.append("triangle vertices outside their leaf box")
        else:
            ent = np.arange(offset[li], offset[li] + count[li])
            if len(ent) and ent[-1] >= len(bvh.analytic_ids):
                problems.append("an analytic leaf points past analytic_ids")
                continue
            ids = bvh.analytic_ids[ent].astype(np.int64) + nt
        owner_count[ids] += 1
        if (prim_lo[ids] < llo[li]).any() or (prim_hi[ids] > lhi[li]).any():
            problems.append("a primitive's box sticks out of its leaf box")
    missing = valid & (owner_count != 1)
    if missing.any():
        problems.append(f"{int(missing.sum())} primitives are not in exactly one leaf")
    stray = ~valid & (owner_count != 0)
    if stray.any():
        problems.append(f"{int(stray.sum())} non-finite primitives are in leaves")
    # Packets must hold the true vertex data of their ids.
    if len(bvh.tris):
        ids = ids_row.reshape(-1)
        v = bvh.tris[:, :9, :].reshape(-1, 3, 3, PACKET).transpose(0, 3, 1, 2).reshape(-1, 3, 3)
        if not np.array_equal(v, tris[ids]):
            problems.append("packet vertex data differs from the input triangles")
        loc = bvh.tri_loc[valid[:nt]]
        if (loc < 0).any() or not np.array_equal(ids[loc], np.nonzero(valid[:nt])[0]):
            problems.append("tri_loc does not point at each triangle's packet lane")
    return problems
