"""The wide half of the BVH build: the binary tree collapsed to BVH_WIDTH-wide nodes by dynamic
programming on the SAH cost, then laid out depth-first for the device (kernels/geometry/traverse.h),
with triangles in leaf order as packets of four (kernels/geometry/intersect.h), so that a
subtree's data is contiguous in memory.
"""

from __future__ import annotations

import numpy as np

from causticl.opencl.constants import (
    BVH_CHILD_ROW,
    BVH_LEAF_ANALYTIC,
    BVH_LEAF_COUNT_MASK,
    BVH_LEAF_COUNT_SHIFT,
    BVH_LEAF_OFFSET_SHIFT,
    BVH_NODE_ROWS,
    BVH_WIDTH,
    TRI_PACKET,
    TRI_PACKET_FLOAT4S,
)
from causticl.upload.bvh_binary import Binary
from causticl.upload.bvh_bounds import half_area

WIDTH = BVH_WIDTH
PACKET = TRI_PACKET
MAX_LEAF_ENTRIES = BVH_LEAF_COUNT_MASK + 1  # the count field of a leaf slot holds entries - 1

# SAH cost of the final tree, in units of one packet (or analytic) test; an 8-wide node test
# costs about the same.
SAH_NODE_COST = 1.0
SAH_PRIM_COST = 1.0


def _leaf_units(b: Binary, num_triangles: int) -> np.ndarray:
    """Tests a binary leaf costs: triangle packets, or analytic primitives one by one."""
    first = b.perm[np.minimum(b.begin, max(len(b.perm) - 1, 0))].astype(np.int64) if len(b.perm) else np.zeros(b.n, np.int64)
    return np.where(first >= num_triangles, b.count, (b.count + PACKET - 1) // PACKET)


def collapse(b: Binary, num_triangles: int) -> list[np.ndarray]:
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
    choice, node_split = _collapse_costs(b, inner, num_triangles)
    return _wide_levels(b, inner, choice, node_split)


def _collapse_costs(b: Binary, inner: np.ndarray, num_triangles: int) -> tuple[np.ndarray, np.ndarray]:
    """The dynamic program, bottom-up one binary level at a time: for each node and slot budget j
    the best split (choice, 0 for "n is one slot"), and the split of WIDTH slots at a wide node."""
    area = half_area(b.lo, b.hi)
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
    return choice, node_split


def _wide_levels(b: Binary, inner: np.ndarray, choice: np.ndarray, node_split: np.ndarray) -> list[np.ndarray]:
    """Follows the choices top-down: each wide node's slots, level by level."""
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


def _depth_first(b: Binary, levels: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
    """Renumbers the wide nodes depth-first. Returns the slots of each wide node in that order
    (binary ids or -1), which slots hold inner nodes, the inner slots' wide node ids, the preorder
    number of each breadth-first node, and the largest stack a ray can need.

    Wide nodes come from `levels` breadth-first: the inner slots, in row-major order, are wide
    nodes 1, 2, ... Subtree sizes and stack needs are gathered bottom-up in that numbering.
    """
    inner = b.left >= 0 if b.n else np.zeros(0, bool)
    n_wide = sum(len(L) for L in levels)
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
    return slots_bfs[order], inner_bfs[order], kid_bfs[order], pre, max_stack


def _packets(b: Binary, t_begin: np.ndarray, t_count: np.ndarray, tris: np.ndarray, num_triangles: int):
    """Triangle leaves -> packets of PACKET triangles (the last lane of a short packet repeats the
    leaf's last triangle), each leaf's packet count and first packet, and tri_loc."""
    t_npk = (t_count + PACKET - 1) // PACKET
    pk_base = np.cumsum(t_npk) - t_npk
    n_pk = int(t_npk.sum())
    pk_leaf = np.repeat(np.arange(len(t_npk)), t_npk)
    pk_index = np.arange(n_pk) - pk_base[pk_leaf]
    lane_pos = pk_index[:, None] * PACKET + np.arange(PACKET)[None, :]
    real = lane_pos < t_count[pk_leaf][:, None]
    lane_pos = np.minimum(lane_pos, t_count[pk_leaf][:, None] - 1)
    lane_prim = b.perm[t_begin[pk_leaf][:, None] + lane_pos].astype(np.int64)
    packets = np.zeros((n_pk, TRI_PACKET_FLOAT4S, PACKET), np.float32)
    if n_pk:
        packets[:, :9, :] = tris.reshape(-1, 9)[lane_prim].transpose(0, 2, 1)  # (P, 9 coords, 4 lanes)
        packets[:, 9, :] = lane_prim.astype(np.int32).view(np.float32)
    tri_loc = np.full(num_triangles, -1, np.int32)
    loc = (np.arange(n_pk)[:, None] * PACKET + np.arange(PACKET)[None, :]).astype(np.int32)
    tri_loc[lane_prim[real]] = loc[real]
    return packets, tri_loc, t_npk, pk_base


def _sah_cost(
    b: Binary, n_wide: int, child: np.ndarray, slots: np.ndarray, is_inner_slot: np.ndarray, leaf_bin, leaf_count, leaf_is_an
) -> float:
    """SAH cost of the wide tree relative to the root box."""
    root_area = float(half_area(b.lo[0], b.hi[0])) if b.n else 0.0
    if not root_area > 0.0:
        return 0.0
    wide_area = np.zeros(n_wide)
    wide_area[0] = root_area
    wide_area[child[is_inner_slot]] = half_area(b.lo[slots[is_inner_slot]], b.hi[slots[is_inner_slot]])
    leaf_area = half_area(b.lo[leaf_bin], b.hi[leaf_bin])
    units = np.where(leaf_is_an, leaf_count, (leaf_count + PACKET - 1) // PACKET)
    return (SAH_NODE_COST * wide_area.sum() + SAH_PRIM_COST * float((leaf_area * units).sum())) / root_area


def layout(b: Binary, levels: list[np.ndarray], tris: np.ndarray, num_triangles: int):
    """The device arrays of the wide tree: (nodes, packets, tri_loc, analytic_ids, leaves,
    max_stack, sah)."""
    n_wide = sum(len(L) for L in levels)
    slots, is_inner_slot, kid, pre, max_stack = _depth_first(b, levels)
    used = slots >= 0
    safe = np.maximum(slots, 0)
    is_leaf_slot = used & ~is_inner_slot
    child = np.zeros((n_wide, WIDTH), np.int32)
    child[is_inner_slot] = pre[kid[is_inner_slot]]

    leaf_bin = slots[is_leaf_slot]
    leaf_begin = b.begin[leaf_bin] if b.n else np.zeros(0, np.int64)
    leaf_count = b.count[leaf_bin] if b.n else np.zeros(0, np.int64)
    first = b.perm[leaf_begin].astype(np.int64) if len(leaf_bin) else np.zeros(0, np.int64)
    leaf_is_an = first >= num_triangles

    tl = ~leaf_is_an
    packets, tri_loc, t_npk, pk_base = _packets(b, leaf_begin[tl], leaf_count[tl], tris, num_triangles)
    # Analytic leaves: runs of analytic_ids.
    a_begin, a_count = leaf_begin[leaf_is_an], leaf_count[leaf_is_an]
    a_base = np.cumsum(a_count) - a_count
    a_pos = np.repeat(a_begin - a_base, a_count) + np.arange(int(a_count.sum()))
    analytic_ids = (b.perm[a_pos].astype(np.int64) - num_triangles).astype(np.int32)

    code = np.zeros(len(leaf_bin), np.int64)
    code[tl] = (pk_base << BVH_LEAF_OFFSET_SHIFT) | ((t_npk - 1) << BVH_LEAF_COUNT_SHIFT)
    code[leaf_is_an] = (a_base << BVH_LEAF_OFFSET_SHIFT) | ((a_count - 1) << BVH_LEAF_COUNT_SHIFT) | BVH_LEAF_ANALYTIC
    if len(code) and (code.max() >= 2**31 or (t_npk > MAX_LEAF_ENTRIES).any() or (a_count > MAX_LEAF_ENTRIES).any()):
        raise ValueError("BVH leaf does not fit the child slot encoding")
    child[is_leaf_slot] = (~code).astype(np.int32)

    nodes = np.zeros((n_wide, BVH_NODE_ROWS, WIDTH), np.float32)
    nodes[:, 0:6:2, :] = np.inf
    nodes[:, 1:6:2, :] = -np.inf
    if b.n:
        for axis in range(3):
            nodes[:, 2 * axis, :] = np.where(used, b.lo[safe, axis], np.inf)
            nodes[:, 2 * axis + 1, :] = np.where(used, b.hi[safe, axis], -np.inf)
    nodes[:, BVH_CHILD_ROW, :] = child.view(np.float32)
    sah = _sah_cost(b, n_wide, child, slots, is_inner_slot, leaf_bin, leaf_count, leaf_is_an)
    return nodes, packets, tri_loc, analytic_ids, len(leaf_bin), max_stack, sah
