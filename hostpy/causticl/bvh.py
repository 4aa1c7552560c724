"""The scene BVH: a binned-SAH build over triangles and analytic primitives, collapsed to 8-wide nodes.

Build: a top-down binary build, one level at a time. The per-primitive work of a level (bounds,
binning, SAH, partition) runs in `kernels/bvh_build.cl` on the CPU OpenCL device, one task per
work-item; numpy keeps the tasks and nodes. The binary tree is then collapsed to BVH_WIDTH-wide
nodes (each node repeatedly opens its largest child) and triangles are laid out in leaf order as
packets of four (kernels/geometry/intersect.h), so a leaf's data is contiguous in memory.

Device layout (kernels/traverse.h is the other half of this contract):
  nodes         float32 (N, 7, 8): rows lo_x hi_x lo_y hi_y lo_z hi_z, then 8 int32 child slots
  tris          float32 (P, 10, 4): packets, rows 3 k + c = coordinate c of vertex k, row 9 = ids
  tri_loc       int32 (T,): triangle id -> packet * 4 + lane (-1 for a triangle left out)
  analytic      AnalyticPrim (A,): as given
  analytic_ids  int32: analytic leaf entries -> AnalyticPrim index
Primitives with non-finite coordinates are left out (they can never be hit).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import pyopencl as cl

from . import program, structs
from .errors import DeviceError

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
_BUILD_KERNEL = "bvh_build.cl"


@dataclass
class BVH:
    nodes: np.ndarray
    tris: np.ndarray
    tri_loc: np.ndarray
    analytic: np.ndarray
    analytic_ids: np.ndarray
    num_triangles: int
    num_analytic: int
    build_s: float
    num_nodes: int
    num_leaves: int
    num_binary_nodes: int
    sah_cost: float
    max_stack: int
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
        from .clcontext import context_and_queue
        from .device import select_devices

        cpus = select_devices("cpu")
        if not cpus:
            raise DeviceError("the BVH build needs an OpenCL CPU device (pocl-binary-distribution provides one)")
        device = cpus[0]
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
        return _Binary(lo[:0], hi[:0], left[:0], right[:0], begin[:0], count[:0], valid_ids.astype(np.int32), 0)

    env = _build_env()
    ctx, queue, kernel = env["ctx"], env["queue"], env["kernel"]
    mf = cl.mem_flags
    lo4 = np.zeros((len(prim_lo), 4), np.float32)
    hi4 = np.zeros((len(prim_hi), 4), np.float32)
    lo4[:, :3] = prim_lo
    hi4[:, :3] = prim_hi
    d_lo = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=lo4)
    d_hi = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=hi4)
    perm = valid_ids.astype(np.int32)
    d_perm = cl.Buffer(ctx, mf.READ_WRITE | mf.COPY_HOST_PTR, hostbuf=perm)
    d_scratch = cl.Buffer(ctx, mf.READ_WRITE, size=perm.nbytes)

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
        kernel(queue, (groups * local,), (local,), d_lo, d_hi, d_perm, d_scratch, d_tasks, d_task_box, d_split,
               d_child_box, np.int32(nt), np.int32(groups), np.int32(num_triangles))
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
    return _Binary(lo[:n], hi[:n], left[:n], right[:n], begin[:n], count[:n], perm, n)


# ---------------------------------------------------------------------------------------------
# wide collapse and layout


def _collapse(b: _Binary) -> list[np.ndarray]:
    """Wide nodes level by level: each row lists the binary nodes that become its children."""
    if b.n == 0:
        return [np.full((1, WIDTH), -1, np.int64)]
    area = _half_area(b.lo, b.hi)
    inner = b.left >= 0
    if not inner[0]:
        row = np.full((1, WIDTH), -1, np.int64)
        row[0, 0] = 0
        return [row]
    levels = []
    roots = np.zeros(1, np.int64)
    while len(roots):
        n = len(roots)
        ch = np.full((n, WIDTH), -1, np.int64)
        ch[:, 0] = b.left[roots]
        ch[:, 1] = b.right[roots]
        nch = np.full(n, 2, np.int64)
        rows = np.arange(n)
        for _ in range(WIDTH - 2):
            safe = np.maximum(ch, 0)
            openable = (ch >= 0) & inner[safe]
            score = np.where(openable, area[safe], -1.0)
            j = np.argmax(score, axis=1)
            ok = score[rows, j] >= 0.0
            if not ok.any():
                break
            r, jj = rows[ok], j[ok]
            old = ch[r, jj]
            ch[r, jj] = b.left[old]
            ch[r, nch[ok]] = b.right[old]
            nch[ok] += 1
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

    # Leaves in breadth-first order of their slots, so that siblings' data is adjacent.
    slots = np.concatenate(levels, axis=0)  # (n_wide, WIDTH) binary ids or -1
    used = slots >= 0
    safe = np.maximum(slots, 0)
    is_inner_slot = used & (inner[safe] if b.n else False)
    is_leaf_slot = used & ~is_inner_slot
    # Inner slots point at the wide node made from them: wide ids follow the same order.
    child[is_inner_slot] = 1 + np.arange(int(is_inner_slot.sum()), dtype=np.int32)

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

    # Largest stack a root-to-leaf path can push: each node pushes at most (children - 1).
    # Children have larger ids than their parents (breadth-first), so levels are swept deepest first.
    need = np.maximum(used.sum(axis=1) - 1, 0).astype(np.int64)
    below = np.zeros(n_wide, np.int64)
    starts = np.cumsum([0] + [len(L) for L in levels])
    for li in range(len(levels) - 1, -1, -1):
        rows = slice(starts[li], starts[li + 1])
        kid = np.where(is_inner_slot[rows], child[rows], 0)
        below[rows] = np.where(is_inner_slot[rows], need[kid] + below[kid], 0).max(axis=1)
    max_stack = int(need[0] + below[0])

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
    levels = _collapse(binary)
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
