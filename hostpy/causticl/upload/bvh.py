"""The scene BVH: a binned-SAH build over triangles and analytic primitives, collapsed to 8-wide nodes.

Build, in three steps:
1. A top-down binary build with binned SAH (up to 32 bins per axis), one level at a time, on the
   CPU OpenCL device (upload/bvh_binary.py). Leaves hold one kind of primitive, at most 8.
2. The binary tree is collapsed to BVH_WIDTH-wide nodes by dynamic programming on the SAH cost
   (upload/bvh_wide.py).
3. Nodes are laid out depth-first, and triangles in leaf order as packets of four
   (kernels/geometry/intersect.h), so that a subtree's data is contiguous in memory.

Device layout (kernels/geometry/traverse.h is the other half of this contract; the constants are
opencl/constants.py's):
  nodes         float32 (N, 7, 8): rows lo_x hi_x lo_y hi_y lo_z hi_z, then 8 int32 child slots
  tris          float32 (P, 10, 4): packets, rows 3 k + c = coordinate c of vertex k, row 9 = ids
  tri_loc       int32 (T,): triangle id -> packet * 4 + lane (-1 for a triangle left out)
  analytic      AnalyticPrim (A,): as given
  analytic_ids  int32: analytic leaf entries -> AnalyticPrim index
followed by the scalar num_triangles (GEOMETRY_ARGS). Primitive ids are the caller's: triangles
0..T-1 in the order given, analytic primitives T + i. Primitives with non-finite coordinates are
left out (they can never be hit). upload/bvh_check.py checks these invariants.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import pyopencl as cl

from causticl.opencl import structs
from causticl.opencl.constants import BVH_STACK_SIZE, SHAPE_CYLINDER, SHAPE_DISK, SHAPE_RECTANGLE, SHAPE_SPHERE
from causticl.upload.bvh_binary import build_binary
from causticl.upload.bvh_bounds import analytic_bounds
from causticl.upload.bvh_wide import collapse, layout

KIND_DEFINES = {SHAPE_RECTANGLE: "HAS_RECTANGLE", SHAPE_DISK: "HAS_DISK", SHAPE_SPHERE: "HAS_SPHERE", SHAPE_CYLINDER: "HAS_CYLINDER"}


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
    sah_cost: float  # relative to the root box, bvh_wide.SAH_NODE_COST per node and SAH_PRIM_COST per packet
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

    binary = build_binary(prim_lo, prim_hi, valid_ids, nt, scene_box)
    levels = collapse(binary, nt)
    nodes, packets, tri_loc, analytic_ids, n_leaves, max_stack, sah = layout(binary, levels, tris, nt)
    if max_stack > BVH_STACK_SIZE:
        raise ValueError(f"BVH needs a traversal stack of {max_stack} entries, more than BVH_STACK_SIZE {BVH_STACK_SIZE}")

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
