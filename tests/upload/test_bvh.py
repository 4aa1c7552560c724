"""The BVH builder (hostpy/causticl/upload/bvh*.py): structure, layout contract, bounds, determinism."""

from __future__ import annotations

import numpy as np
import pyopencl as cl
import pytest
import trimesh
from kernel_harness import build, run

from causticl.opencl import structs
from causticl.opencl.constants import BVH_STACK_SIZE, SHAPE_CYLINDER, SHAPE_DISK, SHAPE_RECTANGLE, SHAPE_SPHERE
from causticl.opencl.device import traversal_defines
from causticl.upload import bvh
from causticl.upload.bvh_check import check_invariants


def unit(v):
    v = np.asarray(v, np.float64)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def analytic_set(rng, n_each=5):
    """Records with arbitrary orientations, built from their definitions in common/structs.h."""
    recs = []
    for kind in (SHAPE_RECTANGLE, SHAPE_DISK, SHAPE_SPHERE, SHAPE_CYLINDER):
        for _ in range(n_each):
            p = structs.zeros("AnalyticPrim", 1)[0]
            p["kind"] = kind
            q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
            c = rng.uniform(-2, 2, 3)
            if kind in (SHAPE_RECTANGLE, SHAPE_DISK):
                ax, ay = q[:, 0] * rng.uniform(0.1, 1), (q[:, 1] + 0.3 * q[:, 0]) * rng.uniform(0.1, 1)
                az = unit(np.cross(ax, ay))
                minv = np.linalg.inv(np.column_stack([ax, ay, az]))
                p["center"][:3], p["ax"][:3], p["ay"][:3], p["az"][:3] = c, ax, ay, az
                p["inv_x"][:3], p["inv_y"][:3] = minv[0], minv[1]
            elif kind == SHAPE_SPHERE:
                p["center"] = [*c, rng.uniform(0.1, 1)]
                p["ax"][:3], p["ay"][:3], p["az"][:3] = q[:, 0], q[:, 1], q[:, 2]
            else:
                p["center"] = [*c, rng.uniform(0.05, 0.5)]
                p["ax"][:3], p["ay"][:3] = q[:, 0], q[:, 1]
                p["az"] = [*q[:, 2], rng.uniform(0.2, 3)]
            recs.append(p)
    return np.array(recs, dtype=structs.DTYPES["AnalyticPrim"])


def surface_samples(p, rng, n=4000):
    """Points on one analytic shape, in float64, from its definition."""
    c = p["center"][:3].astype(np.float64)
    kind = int(p["kind"])
    if kind in (SHAPE_RECTANGLE, SHAPE_DISK):
        xy = rng.uniform(-1, 1, (n, 2))
        if kind == SHAPE_DISK:
            a = rng.uniform(0, 2 * np.pi, n)
            xy = np.stack([np.cos(a), np.sin(a)], 1) * np.sqrt(rng.random((n, 1)))
        corners = np.array([[sx, sy] for sx in (-1, 1) for sy in (-1, 1)]) if kind == SHAPE_RECTANGLE else np.zeros((0, 2))
        xy = np.concatenate([xy, corners])
        return c + xy[:, :1] * p["ax"][:3] + xy[:, 1:] * p["ay"][:3]
    if kind == SHAPE_SPHERE:
        return c + unit(rng.normal(size=(n, 3))) * float(p["center"][3])
    axis = p["az"][:3].astype(np.float64)
    a = rng.uniform(0, 2 * np.pi, n)
    z = np.concatenate([rng.uniform(0, 1, n - 2), [0.0, 1.0]])
    radial = np.cos(a)[:, None] * p["ax"][:3] + np.sin(a)[:, None] * p["ay"][:3]
    return c + z[:, None] * axis * float(p["az"][3]) + radial * float(p["center"][3])


def bumpy(rng, sub):
    m = trimesh.creation.icosphere(sub)
    v = m.vertices * (1 + 0.1 * rng.uniform(-1, 1, (len(m.vertices), 1)))
    return v[m.faces].astype(np.float32)


def scenes():
    rng = np.random.default_rng(7)
    soup = (rng.uniform(-1, 1, (1, 3)) + rng.normal(size=(2000, 3, 3)) * np.exp(rng.uniform(-4, 0, (2000, 1, 1)))).astype(np.float32)
    dup = np.repeat(bumpy(rng, 0)[:1], 300, axis=0)
    with_nan = bumpy(rng, 2)
    with_nan[[3, 17, 40], 1, 0] = np.nan
    with_nan[5, 2, 2] = np.inf
    # Sizes growing geometrically along a line: the SAH would peel one triangle per level.
    base = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32)
    line = np.stack([base * 1.5**k + np.array([1.5 ** (k + 1), 0, 0]) for k in range(60)]).astype(np.float32)
    empty = np.zeros((0, 3, 3), np.float32)
    return {
        "bumpy_sphere": (bumpy(rng, 3), None),
        "soup": (soup, None),
        "duplicates": (dup, None),
        "non_finite": (with_nan, None),
        "geometric_line": (line, None),
        "single": (bumpy(rng, 0)[:1], None),
        "mixed": (bumpy(rng, 2), analytic_set(rng)),
        "analytic_only": (empty, analytic_set(rng, 9)),
        "one_sphere": (empty, analytic_set(rng, 1)[2:3]),
        "empty": (empty, None),
        "large": (bumpy(rng, 6), None),
    }


SCENES = scenes()


@pytest.mark.parametrize("name", list(SCENES))
def test_invariants_hold(name):
    tris, prims = SCENES[name]
    geom = bvh.build(tris, prims)
    assert check_invariants(geom, tris, prims) == []
    assert geom.max_stack <= BVH_STACK_SIZE
    finite = np.isfinite(tris).all(axis=(1, 2))
    assert int((geom.tri_loc >= 0).sum()) == int(finite.sum())
    if len(tris) + (0 if prims is None else len(prims)):
        assert geom.num_leaves >= 1 and geom.build_s > 0


def test_checker_detects_corruption():
    """The invariant checker is not vacuous: each kind of damage is reported."""
    tris, prims = SCENES["mixed"]
    geom = bvh.build(tris, prims)

    def damaged(edit):
        g = bvh.build(tris, prims)
        edit(g)
        return check_invariants(g, tris, prims)

    child = geom.nodes[:, 6, :].view(np.int32)
    inner = np.argwhere((child > 0) & (geom.nodes[:, 0, :] <= geom.nodes[:, 1, :]))
    r, s = inner[0]

    def shrink_child_box(g):
        k = g.nodes[:, 6, :].view(np.int32)[r, s]
        g.nodes[k, 0, :] = g.nodes[k, 1, :]  # lo_x = hi_x: now narrower than what it holds
        g.nodes[k, 1, :] += 1.0  # and sticking out of the parent's box

    def duplicate_triangle(g):
        ids = g.tris[:, 9, :].view(np.int32)
        ids[1, 0] = ids[0, 0]

    def drop_a_leaf(g):
        leaf = np.argwhere((g.nodes[:, 6, :].view(np.int32) < 0) & (g.nodes[:, 0, :] <= g.nodes[:, 1, :]))[0]
        g.nodes[leaf[0], 0:6:2, leaf[1]] = np.inf
        g.nodes[leaf[0], 1:6:2, leaf[1]] = -np.inf

    def second_parent(g):
        k = g.nodes[:, 6, :].view(np.int32)
        k[r, s] = k[inner[1][0], inner[1][1]]

    assert any("stick out" in p for p in damaged(shrink_child_box))
    assert any("exactly one leaf" in p for p in damaged(duplicate_triangle))
    assert any("exactly one leaf" in p for p in damaged(drop_a_leaf))
    assert any("exactly one parent" in p for p in damaged(second_parent))


def test_hit_record_is_16_bytes(cl_env):
    """The layout constants themselves are probed with every other shared constant
    (tests/kernels/test_structs.py); the Hit record the traversal returns is 16 bytes."""
    src = '#include "geometry/traverse.h"\n__kernel void k(__global int* out) {\n    out[0] = (int)sizeof(Hit);\n}\n'
    out = np.zeros(1, np.int32)
    run(cl_env, build(cl_env, src, {"HAS_TRIANGLES": 1}), "k", 1, out)
    assert out[0] == 16


def test_build_is_deterministic():
    tris, prims = SCENES["mixed"]
    a, b = bvh.build(tris, prims), bvh.build(tris, prims)
    for x, y in zip(a.host_arrays(), b.host_arrays()):
        assert x.tobytes() == y.tobytes()


def test_analytic_bounds_contain_and_hug_each_shape():
    rng = np.random.default_rng(8)
    prims = analytic_set(rng, 6)
    boxes = bvh.analytic_bounds(prims)
    assert boxes.shape == (len(prims), 2, 3) and boxes.dtype == np.float32
    for p, box in zip(prims, boxes):
        pts = surface_samples(p, rng)
        assert (pts >= box[0]).all() and (pts <= box[1]).all()
        # Tight: the sampled extremes come within 2% of the box size (samples miss the exact
        # extremes of curved outlines by a little; the padding itself is ~1e-6).
        size = float((box[1] - box[0]).max())
        assert (pts.min(axis=0) - box[0] <= 0.02 * size).all()
        assert (box[1] - pts.max(axis=0) <= 0.02 * size).all()


def test_bounds_of_a_translated_sphere_cover_float32_rounding():
    p = structs.zeros("AnalyticPrim", 1)
    p["kind"] = SHAPE_SPHERE
    p["center"] = [1e4 + 0.3, -2e4, 5e3, 0.001]
    box = bvh.analytic_bounds(p)[0].astype(np.float64)
    c = p["center"][0, :3].astype(np.float64)
    # The box keeps the whole sphere with a margin of at least a few float32 ulps at 2e4.
    ulp = np.spacing(np.float32(2e4))
    assert (box[0] <= c - 0.001 - 2 * ulp).all() and (box[1] >= c + 0.001 + 2 * ulp).all()


def test_sah_separates_distant_clusters():
    """Two clusters far apart: no root child's box spans the gap (a non-SAH split by index
    over the interleaved input would)."""
    rng = np.random.default_rng(9)
    a = rng.normal(size=(1000, 3, 3)) * 0.05 + np.array([-10.0, 0, 0])
    b = rng.normal(size=(1000, 3, 3)) * 0.05 + np.array([10.0, 0, 0])
    tris = np.empty((2000, 3, 3), np.float32)
    tris[0::2], tris[1::2] = a, b
    geom = bvh.build(tris)
    lo, hi = geom.nodes[0, 0, :], geom.nodes[0, 1, :]
    used = lo <= hi
    assert used.sum() >= 2
    assert ((hi[used] < 0) | (lo[used] > 0)).all()


def test_nonfinite_triangles_are_never_hit(cl_env):
    tris, _ = SCENES["non_finite"]
    geom = bvh.build(tris)
    bad = ~np.isfinite(tris).all(axis=(1, 2))
    assert (geom.tri_loc[bad] == -1).all()
    device, ctx, queue = cl_env
    from causticl.opencl import program

    built = program.build(ctx, device, ["passes/trace_rays.cl"], {**traversal_defines(device), **geom.defines()})
    n = 4096
    rng = np.random.default_rng(10)
    o = np.zeros((n, 4), np.float32)
    d = np.zeros((n, 4), np.float32)
    o[:, :3] = rng.uniform(-0.5, 0.5, (n, 3))
    d[:, :3] = unit(rng.normal(size=(n, 3)))
    out = np.zeros((n, 4), np.float32)
    mf = cl.mem_flags
    bufs = [cl.Buffer(ctx, mf.READ_WRITE | mf.COPY_HOST_PTR, hostbuf=a) for a in (o, d, out)]
    built.kernel("trace_rays")(queue, (n,), (64,), *geom.device_buffers(ctx), *bufs, np.int32(n), np.int32(0))
    cl.enqueue_copy(queue, out, bufs[2])
    queue.finish()
    prim = out[:, 3].view(np.int32)
    assert not np.isin(prim, np.nonzero(bad)[0]).any()
    # Rays from inside the (closed but for the dropped faces) sphere mostly hit it.
    assert (prim >= 0).mean() > 0.95


def test_device_buffers_follow_geometry_args(cl_env):
    _, ctx, _ = cl_env
    tris, prims = SCENES["mixed"]
    geom = bvh.build(tris, prims)
    bufs = geom.device_buffers(ctx)
    assert len(bufs) == 6
    sizes = [geom.nodes.nbytes, geom.tris.nbytes, geom.tri_loc.nbytes, geom.analytic.nbytes, geom.analytic_ids.nbytes]
    assert [b.size for b in bufs[:5]] == sizes
    assert isinstance(bufs[5], np.int32) and int(bufs[5]) == len(tris)
    assert geom.nbytes == sum(sizes)
    # Empty arrays still get a (placeholder) buffer, so every subset has the same argument list.
    empty = bvh.build(tris).device_buffers(ctx)
    assert all(b.size > 0 for b in empty[:5])


def test_stack_bound_holds_for_a_long_chain():
    """Geometrically growing sizes push the SAH to peel one primitive per level; the depth limit
    keeps the traversal stack within BVH_STACK_SIZE anyway."""
    k = np.arange(4000, dtype=np.float64)
    base = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]])
    tris = (base[None] * (1.002**k)[:, None, None] + (1.002 ** (k + 1))[:, None, None] * np.array([1.0, 0, 0])).astype(np.float32)
    geom = bvh.build(tris)
    assert check_invariants(geom, tris) == []
    assert geom.max_stack <= BVH_STACK_SIZE
