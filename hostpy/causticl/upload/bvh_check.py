"""Soundness checks of a built BVH's device arrays (the tests run them on every build they make)."""

from __future__ import annotations

import numpy as np

from causticl.opencl import structs
from causticl.opencl.constants import (
    BVH_CHILD_ROW,
    BVH_LEAF_ANALYTIC,
    BVH_LEAF_COUNT_MASK,
    BVH_LEAF_COUNT_SHIFT,
    BVH_LEAF_OFFSET_SHIFT,
    TRI_PACKET,
    TRI_PACKET_ID_ROW,
)
from causticl.upload.bvh_bounds import analytic_bounds


def check_invariants(bvh, triangles: np.ndarray, analytic: np.ndarray | None = None) -> list[str]:
    """Problems found in the BVH's arrays (empty when it is sound):
    every finite primitive in exactly one leaf and no other primitive in any, each child's box
    inside its parent's box, each primitive's box inside its leaf's box, no node reachable twice."""
    tris = np.asarray(triangles, dtype=np.float32).reshape(-1, 3, 3)
    analytic = structs.zeros("AnalyticPrim", 0) if analytic is None else np.asarray(analytic)
    nt = len(tris)
    ab = analytic_bounds(analytic)
    prim_lo = np.concatenate([tris.min(axis=1) if nt else np.zeros((0, 3), np.float32), ab[:, 0]])
    prim_hi = np.concatenate([tris.max(axis=1) if nt else np.zeros((0, 3), np.float32), ab[:, 1]])
    valid = np.isfinite(prim_lo).all(axis=1) & np.isfinite(prim_hi).all(axis=1)

    nodes = bvh.nodes
    child = nodes[:, BVH_CHILD_ROW, :].view(np.int32)
    lo = np.stack([nodes[:, 0], nodes[:, 2], nodes[:, 4]], axis=-1)  # (n, W, 3)
    hi = np.stack([nodes[:, 1], nodes[:, 3], nodes[:, 5]], axis=-1)
    used = (lo <= hi).all(axis=-1)
    problems, readable = _check_nodes(child, lo, hi, used)
    if not readable:
        return problems
    problems += _check_leaves(bvh, child, lo, hi, used, prim_lo, prim_hi, valid, nt)
    problems += _check_packets(bvh, tris, valid, nt)
    return problems


def _check_nodes(child: np.ndarray, lo: np.ndarray, hi: np.ndarray, used: np.ndarray) -> tuple[list[str], bool]:
    """Every node but the root has exactly one parent, and lies inside its parent's box. The flag
    is False when a child slot points nowhere, so the leaves cannot be read."""
    problems: list[str] = []
    n = len(child)
    seen_parent = np.zeros(n, np.int64)
    parent_lo = np.full((n, 3), -np.inf, np.float32)
    parent_hi = np.full((n, 3), np.inf, np.float32)
    inner = used & (child >= 0)
    if (child[inner] >= n).any() or (child[inner] == 0).any():
        problems.append("a child slot points outside the node array or back at the root")
        return problems, False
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
    return problems, True


def _leaf_ids(
    bvh, kind: int, offset: int, count: int, ids_row: np.ndarray, nt: int, llo, lhi
) -> tuple[np.ndarray | None, list[str]]:
    """The primitive ids of one leaf, or None with the problem that stops reading it."""
    if kind == 0:
        pk = np.arange(offset, offset + count)
        if len(pk) and pk[-1] >= len(bvh.tris):
            return None, ["a triangle leaf points past the packet array"]
        ids = np.unique(ids_row[pk])
        if (ids >= nt).any() or (ids < 0).any():
            return None, ["a triangle leaf holds a non-triangle id"]
        v = bvh.tris[pk, :9, :].reshape(len(pk), 3, 3, TRI_PACKET)  # vertex, coord, lane
        if (v.min(axis=(0, 1, 3)) < llo).any() or (v.max(axis=(0, 1, 3)) > lhi).any():
            return ids, ["triangle vertices outside their leaf box"]
        return ids, []
    ent = np.arange(offset, offset + count)
    if len(ent) and ent[-1] >= len(bvh.analytic_ids):
        return None, ["an analytic leaf points past analytic_ids"]
    return bvh.analytic_ids[ent].astype(np.int64) + nt, []


def _check_leaves(bvh, child, lo, hi, used, prim_lo, prim_hi, valid, nt: int) -> list[str]:
    """Each finite primitive in exactly one leaf, inside its box; no non-finite one in any."""
    problems: list[str] = []
    leaf = used & (child < 0)
    code = ~child[leaf]
    kind = code & BVH_LEAF_ANALYTIC
    count = ((code >> BVH_LEAF_COUNT_SHIFT) & BVH_LEAF_COUNT_MASK) + 1
    offset = code >> BVH_LEAF_OFFSET_SHIFT
    llo, lhi = lo[leaf], hi[leaf]
    owner_count = np.zeros(len(valid), np.int64)
    ids_row = bvh.tris[:, TRI_PACKET_ID_ROW, :].view(np.int32) if len(bvh.tris) else np.zeros((0, TRI_PACKET), np.int32)
    for li in range(len(code)):
        ids, found = _leaf_ids(bvh, kind[li], offset[li], count[li], ids_row, nt, llo[li], lhi[li])
        problems += found
        if ids is None:
            continue
        owner_count[ids] += 1
        if (prim_lo[ids] < llo[li]).any() or (prim_hi[ids] > lhi[li]).any():
            problems.append("a primitive's box sticks out of its leaf box")
    missing = valid & (owner_count != 1)
    if missing.any():
        problems.append(f"{int(missing.sum())} primitives are not in exactly one leaf")
    stray = ~valid & (owner_count != 0)
    if stray.any():
        problems.append(f"{int(stray.sum())} non-finite primitives are in leaves")
    return problems


def _check_packets(bvh, tris: np.ndarray, valid: np.ndarray, nt: int) -> list[str]:
    """Packets hold the true vertex data of their ids, and tri_loc finds each triangle's lane."""
    problems: list[str] = []
    if len(bvh.tris):
        ids = bvh.tris[:, TRI_PACKET_ID_ROW, :].view(np.int32).reshape(-1)
        v = bvh.tris[:, :9, :].reshape(-1, 3, 3, TRI_PACKET).transpose(0, 3, 1, 2).reshape(-1, 3, 3)
        if not np.array_equal(v, tris[ids]):
            problems.append("packet vertex data differs from the input triangles")
        loc = bvh.tri_loc[valid[:nt]]
        if (loc < 0).any() or not np.array_equal(ids[loc], np.nonzero(valid[:nt])[0]):
            problems.append("tri_loc does not point at each triangle's packet lane")
    return problems
