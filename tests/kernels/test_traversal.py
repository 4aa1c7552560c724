"""Ray queries (kernels/geometry/traverse.h through kernels/passes/trace_rays.cl) against float64 numpy references.

The references are written from the geometry, not from the kernel: triangles by the plane and
in-plane barycentric coordinates, quadrics by the closest approach of the ray to the centre or
axis, planar shapes by the plane and their local coordinates. Disagreements on hit or miss must
be rare (below 1e-4 of the rays) and each must be a ray within float32 rounding of the edge of
the primitive involved or grazing it.
"""

from __future__ import annotations

import itertools

import numpy as np
import pyopencl as cl
import pytest
import trimesh

from causticl.opencl import program, structs
from causticl.opencl.constants import SHAPE_CYLINDER, SHAPE_DISK, SHAPE_RECTANGLE, SHAPE_SPHERE
from causticl.opencl.device import traversal_defines
from causticl.upload import bvh
from causticl.upload.bvh_check import check_invariants

N_RAYS = 100_000
DISAGREE_FRACTION = 1e-4
# A ray whose hit or miss may differ from float64: within this (dimensionless) distance of the
# primitive's boundary, or this close to parallel to a planar primitive. float32 rounding moves
# these quantities by about 1e-6; 1e-4 leaves a wide margin and is still a tiny set of rays.
BOUNDARY_MARGIN = 1e-4
# Hit distance tolerances. float32 inputs are rounded to ~1e-7 of the scene size, and a hit's
# condition number kappa (triangle aspect ratio over |cos| of the ray with the normal) amplifies
# that into its t: any float32 method has |dt| ~ kappa * 1e-7 * scene. So every hit must satisfy
# |dt| <= T_REL * t + kappa * POS_ROUNDING * scene (64 float32 ulps of the scene size), and hits
# with kappa * scene / t <= WELL_CONDITIONED, where rounding cannot reach 1e-5 of t, must meet
# the project's relative bound T_REL.
T_REL = 1e-5
POS_ROUNDING = 2.0**-17
WELL_CONDITIONED = 100.0
# Barycentrics and local coordinates are O(1); measured errors of well-conditioned hits are
# below 1e-5 (above WELL_CONDITIONED the bound grows with kappa, as for t).
UV_ABS = 5e-5

KINDS = {"rectangle": SHAPE_RECTANGLE, "disk": SHAPE_DISK, "sphere": SHAPE_SPHERE, "cylinder": SHAPE_CYLINDER}
FEATURES = ["HAS_TRIANGLES", "HAS_RECTANGLE", "HAS_DISK", "HAS_SPHERE", "HAS_CYLINDER"]


# ---------------------------------------------------------------------------------------------
# scenes


def unit(v):
    v = np.asarray(v, np.float64)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def random_rotation(rng) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    return q * np.sign(np.diag(r))


def planar_prim(kind: int, center, ax, ay) -> np.ndarray:
    p = structs.zeros("AnalyticPrim", 1)[0]
    ax, ay = np.asarray(ax, np.float64), np.asarray(ay, np.float64)
    az = unit(np.cross(ax, ay))
    minv = np.linalg.inv(np.column_stack([ax, ay, az]))
    p["kind"] = kind
    p["center"][:3], p["ax"][:3], p["ay"][:3], p["az"][:3] = center, ax, ay, az
    p["inv_x"][:3], p["inv_y"][:3] = minv[0], minv[1]
    return p


def sphere_prim(center, radius, rot) -> np.ndarray:
    p = structs.zeros("AnalyticPrim", 1)[0]
    p["kind"] = SHAPE_SPHERE
    p["center"] = [*center, radius]
    p["ax"][:3], p["ay"][:3], p["az"][:3] = rot[:, 0], rot[:, 1], rot[:, 2]
    return p


def cylinder_prim(p0, p1, radius) -> np.ndarray:
    p = structs.zeros("AnalyticPrim", 1)[0]
    p0, p1 = np.asarray(p0, np.float64), np.asarray(p1, np.float64)
    length = float(np.linalg.norm(p1 - p0))
    az = (p1 - p0) / length
    ax = unit(np.cross(az, [0.0, 1.0, 0.0] if abs(az[1]) < 0.9 else [1.0, 0.0, 0.0]))
    p["kind"] = SHAPE_CYLINDER
    p["center"] = [*p0, radius]
    p["ax"][:3], p["ay"][:3] = ax, np.cross(az, ax)
    p["az"] = [*az, length]
    return p


def random_analytic(rng, kind: int, n: int, box: float = 1.0) -> np.ndarray:
    out = []
    for _ in range(n):
        c = rng.uniform(-box, box, 3)
        size = np.exp(rng.uniform(np.log(0.05), np.log(0.5)))
        if kind in (SHAPE_RECTANGLE, SHAPE_DISK):
            rot = random_rotation(rng)
            shear = rng.uniform(-0.5, 0.5)  # non-orthogonal axes exercise inv_x / inv_y
            ax = rot[:, 0] * size * rng.uniform(0.3, 1.0)
            ay = (rot[:, 1] + shear * rot[:, 0]) * size * rng.uniform(0.3, 1.0)
            out.append(planar_prim(kind, c, ax, ay))
        elif kind == SHAPE_SPHERE:
            out.append(sphere_prim(c, size, random_rotation(rng)))
        else:
            axis = unit(rng.normal(size=3))
            length = size * rng.uniform(1.0, 4.0)
            out.append(cylinder_prim(c - axis * length / 2, c + axis * length / 2, size * rng.uniform(0.2, 0.8)))
    return np.array(out, dtype=structs.DTYPES["AnalyticPrim"])


def bumpy_sphere(rng, subdivisions: int = 3) -> np.ndarray:
    m = trimesh.creation.icosphere(subdivisions)
    v = m.vertices * (1.0 + 0.1 * rng.uniform(-1.0, 1.0, (len(m.vertices), 1)))
    return v[m.faces]


def triangle_soup(rng, n: int) -> np.ndarray:
    """Overlapping triangles of mixed sizes, slivers among them."""
    c = rng.uniform(-1.0, 1.0, (n, 1, 3))
    size = np.exp(rng.uniform(np.log(0.02), np.log(0.6), (n, 1, 1)))
    t = rng.normal(size=(n, 3, 3)) * size
    sliver = rng.random(n) < 0.2
    t[sliver, 2] = t[sliver, 0] + (t[sliver, 1] - t[sliver, 0]) * 0.5 + rng.normal(size=(int(sliver.sum()), 3)) * 1e-3 * size[sliver, 0]
    return c + t


def random_rays(rng, n: int, box: float = 1.5) -> tuple[np.ndarray, np.ndarray]:
    return rng.uniform(-box, box, (n, 3)), unit(rng.normal(size=(n, 3)))


def transform_analytic(prims: np.ndarray, scale: float, shift: float) -> np.ndarray:
    p = prims.copy()
    p["center"][:, :3] = prims["center"][:, :3] * scale + shift
    planar = np.isin(p["kind"], [SHAPE_RECTANGLE, SHAPE_DISK])
    p["ax"][planar, :3] *= scale
    p["ay"][planar, :3] *= scale
    p["inv_x"][planar, :3] /= scale
    p["inv_y"][planar, :3] /= scale
    quad = ~planar
    p["center"][quad, 3] *= scale  # radius
    cyl = p["kind"] == SHAPE_CYLINDER
    p["az"][cyl, 3] *= scale  # length
    return p


# ---------------------------------------------------------------------------------------------
# float64 references


def ref_triangles(o, d, tris, chunk=256, skip=None):
    """Nearest t > 0 over triangles: the plane, then barycentrics from the plane's dual vectors.
    skip: per-ray triangle index to leave out (or -1)."""
    o, d, tr = (np.asarray(x, np.float64) for x in (o, d, tris))
    v0, e1, e2 = tr[:, 0], tr[:, 1] - tr[:, 0], tr[:, 2] - tr[:, 0]
    n = np.cross(e1, e2)
    nn = np.einsum("tk,tk->t", n, n)
    good = nn > 0
    nn = np.where(good, nn, 1.0)
    m1 = np.cross(e2, n) / nn[:, None]  # b1 = (p - v0) . m1
    m2 = np.cross(n, e1) / nn[:, None]  # b2 = (p - v0) . m2
    k0 = np.where(good, np.einsum("tk,tk->t", n, v0), np.nan)
    k1, k2 = np.einsum("tk,tk->t", m1, v0), np.einsum("tk,tk->t", m2, v0)
    nT, m1T, m2T = n.T.copy(), m1.T.copy(), m2.T.copy()
    count = len(o)
    best_t, best_p = np.full(count, np.inf), np.full(count, -1)
    best_b1, best_b2 = np.zeros(count), np.zeros(count)
    for s in range(0, count, chunk):
        oc, dc = o[s : s + chunk], d[s : s + chunk]
        t = oc @ nT
        np.subtract(k0, t, out=t)
        with np.errstate(divide="ignore", invalid="ignore"):
            t /= dc @ nT
        b1 = dc @ m1T
        b1 *= t
        b1 += oc @ m1T
        b1 -= k1
        b2 = dc @ m2T
        b2 *= t
        b2 += oc @ m2T
        b2 -= k2
        ok = (b1 >= 0) & (b2 >= 0) & (b1 + b2 <= 1) & (t > 0)
        t[~ok] = np.inf
        if skip is not None:
            sk = skip[s : s + chunk]
            rows = np.nonzero((sk >= 0) & (sk < t.shape[1]))[0]
            t[rows, sk[rows]] = np.inf
        j = np.argmin(t, axis=1)
        r = np.arange(len(j))
        tj = t[r, j]
        best_t[s : s + chunk] = tj
        best_p[s : s + chunk] = np.where(np.isfinite(tj), j, -1)
        best_b1[s : s + chunk], best_b2[s : s + chunk] = b1[r, j], b2[r, j]
    return best_t, best_p, best_b1, best_b2


def tri_margin(o, d, tri):
    """Distance of the ray's plane crossing from the triangle's boundary (in barycentric units)
    and |cos| of the ray with the plane normal, in float64."""
    tri = np.asarray(tri, np.float64)
    v0, e1, e2 = tri[0], tri[1] - tri[0], tri[2] - tri[0]
    n = np.cross(e1, e2)
    nd = np.dot(d, n)
    cos = abs(nd) / (np.linalg.norm(n) * np.linalg.norm(d))
    if nd == 0:
        return 0.0, 0.0
    t = np.dot(n, v0 - o) / nd
    p = o + t * d - v0
    nn = np.dot(n, n)
    b1, b2 = np.dot(p, np.cross(e2, n)) / nn, np.dot(p, np.cross(n, e1)) / nn
    return float(min(abs(b1), abs(b2), abs(1 - b1 - b2))), float(cos)


def _quadric(f, d, r):
    """Roots of |f + t d| = r by the closest approach of the line to the centre (float64)."""
    a = np.einsum("nk,nk->n", d, d)
    tc = -np.einsum("nk,nk->n", f, d) / np.where(a > 0, a, 1.0)
    closest = f + tc[:, None] * d
    l2 = np.einsum("nk,nk->n", closest, closest)
    h = np.sqrt(np.maximum(r * r - l2, 0.0) / np.where(a > 0, a, 1.0))
    valid = (r * r >= l2) & (a > 0)
    return tc - h, tc + h, valid, np.sqrt(l2)


def ref_analytic_one(o, d, p, t_min=None):
    """t of the nearest hit of each ray with one AnalyticPrim (inf for a miss), float64."""
    o, d = np.asarray(o, np.float64), np.asarray(d, np.float64)
    kind = int(p["kind"])
    c = p["center"][:3].astype(np.float64)
    t_min = np.zeros(len(o)) if t_min is None else t_min
    if kind in (SHAPE_RECTANGLE, SHAPE_DISK):
        n = p["az"][:3].astype(np.float64)
        nd = d @ n
        with np.errstate(divide="ignore", invalid="ignore"):
            t = ((c - o) @ n) / nd
        q = o + t[:, None] * d - c
        x, y = q @ p["inv_x"][:3].astype(np.float64), q @ p["inv_y"][:3].astype(np.float64)
        inside = (np.abs(x) <= 1) & (np.abs(y) <= 1) if kind == SHAPE_RECTANGLE else (x * x + y * y <= 1)
        ok = inside & (t > 0) & (nd != 0)
        return np.where(ok, t, np.inf)
    r = float(p["center"][3])
    if kind == SHAPE_SPHERE:
        t0, t1, valid, _ = _quadric(o - c, d, r)
        ok0, ok1 = valid & (t0 > t_min), valid & (t1 > t_min)
    else:
        axis = p["az"][:3].astype(np.float64)
        length = float(p["az"][3])
        f = o - c
        fa, da = f @ axis, d @ axis
        t0, t1, valid, _ = _quadric(f - fa[:, None] * axis, d - da[:, None] * axis, r)
        z0, z1 = fa + t0 * da, fa + t1 * da
        ok0 = valid & (t0 > t_min) & (z0 >= 0) & (z0 <= length)
        ok1 = valid & (t1 > t_min) & (z1 >= 0) & (z1 <= length)
    return np.where(ok0, t0, np.where(ok1, t1, np.inf))


def analytic_margin(o, d, p):
    """Dimensionless closeness of a ray to the hit/miss boundary of one analytic primitive."""
    o, d = np.asarray(o, np.float64)[None], np.asarray(d, np.float64)[None]
    kind = int(p["kind"])
    c = p["center"][:3].astype(np.float64)
    if kind in (SHAPE_RECTANGLE, SHAPE_DISK):
        n = p["az"][:3].astype(np.float64)
        nd = float(d[0] @ n)
        if nd == 0:
            return 0.0
        t = float((c - o[0]) @ n) / nd
        q = o[0] + t * d[0] - c
        x, y = float(q @ p["inv_x"][:3]), float(q @ p["inv_y"][:3])
        edge = abs(1 - max(abs(x), abs(y))) if kind == SHAPE_RECTANGLE else abs(1 - np.hypot(x, y))
        return min(edge, abs(nd) / np.linalg.norm(d[0]))
    r = float(p["center"][3])
    if kind == SHAPE_SPHERE:
        t0, t1, _, l = _quadric(o - c, d, r)
        return float(min(abs(l[0] - r) / r, abs(t0[0]) / r, abs(t1[0]) / r))
    axis = p["az"][:3].astype(np.float64)
    length = float(p["az"][3])
    f = o - c
    fa, da = f @ axis, d @ axis
    t0, t1, _, l = _quadric(f - fa[:, None] * axis, d - da[:, None] * axis, r)
    zs = [abs(z) / length for z in (fa + t0 * da, fa + t1 * da, fa + t0 * da - length, fa + t1 * da - length)]
    return float(min(abs(l[0] - r) / r, min(z[0] for z in zs), abs(t0[0]) / r, abs(t1[0]) / r))


def conditioning(o, d, t, prim, tris, analytic):
    """Condition number of each hit's t: aspect ratio (triangles) over |cos| with the normal."""
    o, d = np.asarray(o, np.float64), unit(d)
    kappa = np.ones(len(o))
    nt = len(tris)
    tri = prim < nt
    if tri.any():
        tv = np.asarray(tris, np.float64)[prim[tri]]
        n = np.cross(tv[:, 1] - tv[:, 0], tv[:, 2] - tv[:, 0])
        nlen = np.linalg.norm(n, axis=1)
        longest = np.max([np.linalg.norm(tv[:, a] - tv[:, b], axis=1) for a, b in ((0, 1), (1, 2), (2, 0))], axis=0)
        cos = np.abs(np.einsum("nk,nk->n", n, d[tri])) / nlen
        kappa[tri] = longest**2 / nlen / np.maximum(cos, 1e-30)
    for i in np.nonzero(~tri)[0]:
        p = analytic[prim[i] - nt]
        kind = int(p["kind"])
        c = p["center"][:3].astype(np.float64)
        x = o[i] + t[i] * d[i] - c
        if kind in (SHAPE_RECTANGLE, SHAPE_DISK):
            n = p["az"][:3].astype(np.float64)
        elif kind == SHAPE_SPHERE:
            n = unit(x)
        else:
            axis = p["az"][:3].astype(np.float64)
            n = unit(x - np.dot(x, axis) * axis)
        kappa[i] = 1.0 / max(abs(float(np.dot(n, d[i]))), 1e-30)
    return kappa


def ref_closest(o, d, tris, analytic, skip=None, tmax=None):
    """(t, prim) of the nearest hit over a whole scene, with the kernel's skip_prim rules."""
    nt = len(tris)
    if nt:
        t, prim, _, _ = ref_triangles(o, d, tris, skip=skip)
    else:
        t, prim = np.full(len(o), np.inf), np.full(len(o), -1)
    for k, p in enumerate(analytic):
        pid = nt + k
        t_min = None
        ta = None
        if skip is not None:
            leaving = skip == pid
            if int(p["kind"]) in (SHAPE_RECTANGLE, SHAPE_DISK):
                ta = np.where(leaving, np.inf, ref_analytic_one(o, d, p))
            else:
                # The kernel's re-hit bound (quadric_tmin): 1e-4 of the radius, and at least 32
                # ulps (2^-23 each) of the origin's largest coordinate.
                bound = np.maximum(1e-4 * float(p["center"][3]), 32 * 2.0**-23 * np.abs(o).max(axis=1))
                t_min = np.where(leaving, bound / np.linalg.norm(d, axis=1), 0.0)
        if ta is None:
            ta = ref_analytic_one(o, d, p, t_min)
        closer = ta < t
        t, prim = np.where(closer, ta, t), np.where(closer, pid, prim)
    if tmax is not None:
        beyond = t >= tmax
        t, prim = np.where(beyond, np.inf, t), np.where(beyond, -1, prim)
    return t, prim


# ---------------------------------------------------------------------------------------------
# kernel side

_PROGRAMS: dict = {}


def _program(cl_env, defines: dict, device_switches: bool = True):
    """trace_rays.cl with the scene's switches and, as the renderer has them, the device's."""
    device, ctx, _ = cl_env
    defines = {**(traversal_defines(device) if device_switches else {}), **defines}
    key = tuple(sorted(defines.items()))
    if key not in _PROGRAMS:
        _PROGRAMS[key] = program.build(ctx, device, ["passes/trace_rays.cl"], defines)
    return _PROGRAMS[key]


def trace(cl_env, geom, o, d, *, any_hit=False, tmax=None, skip=None, defines=None, device_switches=True):
    """(t, u, v, prim) from trace_rays (or trace_rays_ext with tmax / skip)."""
    device, ctx, queue = cl_env
    built = _program(cl_env, geom.defines() if defines is None else defines, device_switches)
    n = len(o)
    o4 = np.zeros((n, 4), np.float32)
    d4 = np.zeros((n, 4), np.float32)
    o4[:, :3], d4[:, :3] = o, d
    mf = cl.mem_flags
    bo = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=o4)
    bd = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=d4)
    bout = cl.Buffer(ctx, mf.WRITE_ONLY, size=16 * n)
    gs = -(-n // program.LOCAL_SIZE) * program.LOCAL_SIZE
    gargs = geom.device_buffers(ctx)
    if tmax is None and skip is None:
        built.kernel("trace_rays")(queue, (gs,), (program.LOCAL_SIZE,), *gargs, bo, bd, bout, np.int32(n), np.int32(any_hit))
    else:
        tm = np.full(n, np.inf, np.float32) if tmax is None else np.asarray(tmax, np.float32)
        sk = np.full(n, -1, np.int32) if skip is None else np.asarray(skip, np.int32)
        btm = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=tm)
        bsk = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=sk)
        built.kernel("trace_rays_ext")(
            queue, (gs,), (program.LOCAL_SIZE,), *gargs, bo, bd, btm, bsk, bout, np.int32(n), np.int32(any_hit)
        )
    out = np.empty((n, 4), np.float32)
    cl.enqueue_copy(queue, out, bout)
    queue.finish()
    return out[:, 0].astype(np.float64), out[:, 1], out[:, 2], out[:, 3].view(np.int32).copy()


def hit_surface(cl_env, geom, o, d, hits):
    device, ctx, queue = cl_env
    built = _program(cl_env, geom.defines())
    n = len(o)
    mf = cl.mem_flags
    arrs = []
    for a in (o, d):
        a4 = np.zeros((n, 4), np.float32)
        a4[:, :3] = a
        arrs.append(cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=a4))
    bh = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=np.ascontiguousarray(hits, np.float32))
    bn = cl.Buffer(ctx, mf.WRITE_ONLY, size=16 * n)
    bp = cl.Buffer(ctx, mf.WRITE_ONLY, size=16 * n)
    gs = -(-n // program.LOCAL_SIZE) * program.LOCAL_SIZE
    built.kernel("hit_surface")(queue, (gs,), (program.LOCAL_SIZE,), *geom.device_buffers(ctx), *arrs, bh, bn, bp, np.int32(n))
    normals, positions = np.empty((n, 4), np.float32), np.empty((n, 4), np.float32)
    cl.enqueue_copy(queue, normals, bn)
    cl.enqueue_copy(queue, positions, bp)
    queue.finish()
    return normals[:, :3].astype(np.float64), positions[:, :3].astype(np.float64)


# ---------------------------------------------------------------------------------------------
# comparison


def _margin(o, d, prim, tris, analytic):
    nt = len(tris)
    if prim < nt:
        edge, cos = tri_margin(o, d, tris[prim])
        return min(edge, cos)
    return analytic_margin(o, d, analytic[prim - nt])


def check_against_reference(o, d, got_t, got_p, ref_t, ref_p, tris, analytic, scene_size, any_hit=False):
    """Asserts the kernel's hits agree with the reference; returns the measured figures."""
    n = len(o)
    got_hit = np.isfinite(got_t)
    ref_hit = np.isfinite(ref_t)
    if any_hit:
        bad = np.nonzero(got_hit != ref_hit)[0]
    else:
        # A different primitive at the same distance (a shared edge or vertex) is the same hit.
        with np.errstate(invalid="ignore"):
            tie = np.abs(got_t - ref_t) <= T_REL * np.where(ref_hit, ref_t, 0) + POS_ROUNDING * scene_size
        same = (got_hit == ref_hit) & (~ref_hit | (got_p == ref_p) | tie)
        bad = np.nonzero(~same)[0]
    assert len(bad) <= DISAGREE_FRACTION * n, f"{len(bad)} of {n} rays disagree with the float64 reference"
    for i in bad:
        # The primitive one side accepted and the other did not must be a boundary case.
        involved = sorted({int(x) for x in (got_p[i], ref_p[i]) if x >= 0})
        margins = [_margin(o[i], d[i], p, tris, analytic) for p in involved]
        assert margins and min(margins) < BOUNDARY_MARGIN, (
            f"ray {i}: kernel (t={got_t[i]}, prim={got_p[i]}) vs reference (t={ref_t[i]}, prim={ref_p[i]}), "
            f"margins {margins}"
        )
    figures = {"disagree": len(bad)}
    if not any_hit:
        both = np.nonzero(got_hit & ref_hit & (got_p == ref_p))[0]
        err = np.abs(got_t[both] - ref_t[both])
        kappa = conditioning(o[both], d[both], ref_t[both], ref_p[both], tris, analytic)
        allowed = T_REL * ref_t[both] + kappa * POS_ROUNDING * scene_size
        worst = np.argmax(err / allowed) if len(both) else 0
        assert (err <= allowed).all(), f"t error {err[worst]} at t={ref_t[both][worst]}, condition {kappa[worst]}"
        well = kappa * scene_size / ref_t[both] <= WELL_CONDITIONED
        rel = err[well] / ref_t[both][well]
        assert rel.max(initial=0.0) < T_REL, f"relative t error {rel.max()}"
        figures["max_rel_t"] = float(rel.max(initial=0.0))
        figures["well_conditioned"] = float(well.mean())
    return figures


# ---------------------------------------------------------------------------------------------
# tests

TRANSFORMS = {"identity": (1.0, 0.0), "translated_1e4": (1.0, 1e4), "scaled_1e-3": (1e-3, 0.0), "scaled_1e3": (1e3, 0.0)}


@pytest.mark.parametrize("transform", [pytest.param(t, marks=pytest.mark.slow) if t.startswith("scaled") else t for t in TRANSFORMS])
def test_mesh_closest_and_any_hit_match_float64(cl_env, transform):
    rng = np.random.default_rng(1)
    scale, shift = TRANSFORMS[transform]
    tris64 = np.concatenate([bumpy_sphere(rng, 3), triangle_soup(rng, 200)])
    tris = (tris64 * scale + shift).astype(np.float32)
    o64, d = random_rays(rng, N_RAYS)
    o = (o64 * scale + shift).astype(np.float32)
    d = d.astype(np.float32)
    geom = bvh.build(tris)
    ref_t, ref_p, ref_b1, ref_b2 = ref_triangles(o, d, tris)
    size = 3.0 * scale
    t, u, v, p = trace(cl_env, geom, o, d)
    check_against_reference(o, d, t, p, ref_t, ref_p, tris, [], size)
    same = np.nonzero((p == ref_p) & (p >= 0))[0]
    # Like t, barycentrics of a sliver or a grazing hit carry the input rounding times kappa.
    kappa = conditioning(o[same], d[same], ref_t[same], ref_p[same], tris, [])
    allowed = UV_ABS * np.maximum(kappa / WELL_CONDITIONED, 1.0)
    assert (np.abs(u[same] - ref_b1[same]) < allowed).all()
    assert (np.abs(v[same] - ref_b2[same]) < allowed).all()
    t_any, _, _, _ = trace(cl_env, geom, o, d, any_hit=True)
    check_against_reference(o, d, t_any, p, ref_t, ref_p, tris, [], size, any_hit=True)


def test_closed_mesh_is_watertight(cl_env):
    """Rays from inside a closed mesh always hit it, also when aimed exactly at vertices and edges."""
    rng = np.random.default_rng(2)
    m = trimesh.creation.icosphere(4)
    verts = (m.vertices * (1.0 + 0.05 * rng.uniform(-1, 1, (len(m.vertices), 1)))).astype(np.float32)
    tris = verts[m.faces]
    geom = bvh.build(tris)
    edges = m.edges_unique
    targets = np.concatenate([verts, 0.5 * (verts[edges[:, 0]] + verts[edges[:, 1]]), verts[m.faces].mean(axis=1)])
    origins = np.concatenate(
        [np.zeros((len(targets), 3)), rng.uniform(-0.3, 0.3, (len(targets), 3)), rng.uniform(-0.5, 0.5, (N_RAYS, 3))]
    )
    aims = np.concatenate([targets, targets, rng.normal(size=(N_RAYS, 3))])
    k = 2 * len(targets)
    dirs = np.concatenate([aims[:k] - origins[:k], aims[k:]])
    t, _, _, p = trace(cl_env, geom, origins.astype(np.float32), unit(dirs).astype(np.float32))
    assert (p >= 0).all(), f"{int((p < 0).sum())} rays leaked through the closed mesh"
    t_any, _, _, _ = trace(cl_env, geom, origins.astype(np.float32), unit(dirs).astype(np.float32), any_hit=True)
    assert np.isfinite(t_any).all()


@pytest.mark.slow
def test_large_mesh_matches_float64(cl_env):
    """A deep tree (80k triangles): a sample of rays against the brute-force reference."""
    rng = np.random.default_rng(3)
    tris = bumpy_sphere(rng, 6).astype(np.float32)
    geom = bvh.build(tris)
    o, d = random_rays(rng, 3000)
    o, d = o.astype(np.float32), d.astype(np.float32)
    ref_t, ref_p, _, _ = ref_triangles(o, d, tris, chunk=16)
    t, _, _, p = trace(cl_env, geom, o, d)
    # 3000 rays: the allowed disagreement rounds down to none.
    check_against_reference(o, d, t, p, ref_t, ref_p, tris, [], 3.0)


@pytest.mark.parametrize("kind", list(KINDS))
def test_analytic_kind_matches_float64(cl_env, kind):
    rng = np.random.default_rng(10 + KINDS[kind])
    prims = random_analytic(rng, KINDS[kind], 40)
    geom = bvh.build(np.zeros((0, 3, 3), np.float32), prims)
    assert geom.defines() == {f"HAS_{kind.upper()}": 1}
    o, d = random_rays(rng, N_RAYS)
    o, d = o.astype(np.float32), d.astype(np.float32)
    ref_t, ref_p = ref_closest(o, d, np.zeros((0, 3, 3)), prims)
    t, u, v, p = trace(cl_env, geom, o, d)
    check_against_reference(o, d, t, p, ref_t, ref_p, np.zeros((0, 3, 3)), prims, 3.0)
    t_any, _, _, _ = trace(cl_env, geom, o, d, any_hit=True)
    check_against_reference(o, d, t_any, p, ref_t, ref_p, np.zeros((0, 3, 3)), prims, 3.0, any_hit=True)
    # Local parameters of the hits (documented in kernels/traverse.h).
    hit = p >= 0
    pr = prims[p[hit]]
    q = o[hit] + t[hit, None] * d[hit] - pr["center"][:, :3]
    if kind in ("rectangle", "disk"):
        exp_u, exp_v = np.einsum("nk,nk->n", q, pr["inv_x"][:, :3]), np.einsum("nk,nk->n", q, pr["inv_y"][:, :3])
    elif kind == "sphere":
        nrm = unit(q)
        exp_u, exp_v = np.einsum("nk,nk->n", nrm, pr["ax"][:, :3]), np.einsum("nk,nk->n", nrm, pr["ay"][:, :3])
    else:
        axis = pr["az"][:, :3].astype(np.float64)
        z = np.einsum("nk,nk->n", q, axis)
        nrm = unit(q - z[:, None] * axis)
        exp_u, exp_v = np.einsum("nk,nk->n", nrm, pr["ax"][:, :3]), z / pr["az"][:, 3]
    assert np.abs(u[hit] - exp_u).max() < UV_ABS
    assert np.abs(v[hit] - exp_v).max() < UV_ABS


def mixed_scene(rng, scale=1.0, shift=0.0):
    tris = np.concatenate([bumpy_sphere(rng, 2) * 0.6, triangle_soup(rng, 150)])
    prims = np.concatenate([random_analytic(rng, k, 12) for k in KINDS.values()])
    return (tris * scale + shift).astype(np.float32), transform_analytic(prims, scale, shift)


@pytest.mark.parametrize("transform", ["identity", "translated_1e4", "scaled_1e-3"])
def test_mixed_scene_matches_float64(cl_env, transform):
    rng = np.random.default_rng(20)
    scale, shift = TRANSFORMS[transform]
    tris, prims = mixed_scene(rng, scale, shift)
    geom = bvh.build(tris, prims)
    assert set(geom.defines()) == set(FEATURES)
    assert check_invariants(geom, tris, prims) == []
    o, d = random_rays(rng, N_RAYS)
    o, d = (o * scale + shift).astype(np.float32), d.astype(np.float32)
    ref_t, ref_p = ref_closest(o, d, tris, prims)
    t, _, _, p = trace(cl_env, geom, o, d)
    check_against_reference(o, d, t, p, ref_t, ref_p, tris, prims, 3.0 * scale)
    t_any, _, _, _ = trace(cl_env, geom, o, d, any_hit=True)
    check_against_reference(o, d, t_any, p, ref_t, ref_p, tris, prims, 3.0 * scale, any_hit=True)


def mixed_scene_and_rays(rng, n=20_000):
    """mixed_scene, its BVH and n float32 random rays through it."""
    tris, prims = mixed_scene(rng)
    o, d = random_rays(rng, n)
    return tris, prims, bvh.build(tris, prims), o.astype(np.float32), d.astype(np.float32)


def test_tmax_limits_both_queries(cl_env):
    rng = np.random.default_rng(21)
    tris, prims, geom, o, d = mixed_scene_and_rays(rng)
    ref_t, ref_p = ref_closest(o, d, tris, prims)
    tmax = rng.uniform(0.0, 2.0, len(o))
    # Keep clear of the ambiguous case of a hit at tmax itself.
    tmax = np.where(np.abs(tmax - ref_t) < 1e-4, tmax + 2e-4, tmax).astype(np.float32)
    exp_t, exp_p = ref_closest(o, d, tris, prims, tmax=tmax)
    t, _, _, p = trace(cl_env, geom, o, d, tmax=tmax)
    check_against_reference(o, d, t, p, exp_t, exp_p, tris, prims, 3.0)
    t_any, _, _, _ = trace(cl_env, geom, o, d, tmax=tmax, any_hit=True)
    check_against_reference(o, d, t_any, p, exp_t, exp_p, tris, prims, 3.0, any_hit=True)


def _surface_points(rng, tris, prims, n):
    """Points on primitives (float64), with their primitive ids and outward geometric normals."""
    nt = len(tris)
    ids = rng.integers(0, nt + len(prims), n)
    pts, nrm = np.zeros((n, 3)), np.zeros((n, 3))
    for i, pid in enumerate(ids):
        if pid < nt:
            a, b = rng.random(2)
            if a + b > 1:
                a, b = 1 - a, 1 - b
            tri = tris[pid].astype(np.float64)
            pts[i] = tri[0] + a * (tri[1] - tri[0]) + b * (tri[2] - tri[0])
            nrm[i] = unit(np.cross(tri[1] - tri[0], tri[2] - tri[0]))
            continue
        p = prims[pid - nt]
        c = p["center"][:3].astype(np.float64)
        kind = int(p["kind"])
        if kind in (SHAPE_RECTANGLE, SHAPE_DISK):
            x, y = rng.uniform(-0.9, 0.9, 2)
            if kind == SHAPE_DISK:
                x, y = 0.6 * x, 0.6 * y
            pts[i] = c + x * p["ax"][:3] + y * p["ay"][:3]
            nrm[i] = p["az"][:3]
        elif kind == SHAPE_SPHERE:
            nrm[i] = unit(rng.normal(size=3))
            pts[i] = c + float(p["center"][3]) * nrm[i]
        else:
            axis = p["az"][:3].astype(np.float64)
            radial = unit(np.cross(axis, rng.normal(size=3)))
            nrm[i] = radial
            pts[i] = c + axis * rng.uniform(0.1, 0.9) * float(p["az"][3]) + float(p["center"][3]) * radial
    return pts, nrm, ids


# Shapes of 5 to 50 units 1e5 from the origin, where float32 positions are 8e-3 apart.
FAR_SCALED = (100.0, 1e5)


@pytest.mark.parametrize("transform", ["identity", "far"])
def test_skip_prim_rules(cl_env, transform):
    """Rays leaving a primitive: planar ones are never reported again; spheres and cylinders
    report only the re-hit across their inside, with t above the re-hit epsilon. Far from the
    origin that epsilon is the coordinates' ulps (the radius's 1e-4 is below them)."""
    rng = np.random.default_rng(22)
    scale, shift = {"identity": (1.0, 0.0), "far": FAR_SCALED}[transform]
    tris, prims = mixed_scene(rng, scale, shift)
    geom = bvh.build(tris, prims)
    pts, nrm, ids = _surface_points(rng, tris, prims, 20_000)
    d = unit(rng.normal(size=pts.shape))
    o = pts.astype(np.float32)
    d = d.astype(np.float32)
    t, _, _, p = trace(cl_env, geom, o, d, skip=ids)
    nt = len(tris)
    planar = (ids < nt) | np.isin(prims["kind"][np.maximum(ids - nt, 0)], [SHAPE_RECTANGLE, SHAPE_DISK])
    assert not (planar & (p == ids)).any(), "a planar primitive was hit by the ray leaving it"
    # Quadrics: a ray leaving into the inside must re-hit the same shape (nothing else intrudes
    # when the chord is short) at the far end of the chord.
    ref_t, ref_p = ref_closest(o, d, tris, prims, skip=ids)
    check_against_reference(o, d, t, p, ref_t, ref_p, tris, prims, 3.0 * scale)
    quad = ~planar
    inward = quad & (np.einsum("nk,nk->n", d, nrm) < -1e-3)
    rehit = inward & (p == ids)
    assert rehit.sum() > 0.5 * inward.sum()  # the rest hit something nearer inside the shape
    # Without skip_prim a ray from a point on a planar primitive may hit it at t ~ 0; with it,
    # the same rays agree with a reference that removes that primitive (checked above).
    t_any, _, _, _ = trace(cl_env, geom, o, d, skip=ids, any_hit=True)
    check_against_reference(o, d, t_any, p, ref_t, ref_p, tris, prims, 3.0 * scale, any_hit=True)


SPAWN_SOURCE = """
#include "geometry/traverse.h"
#include "geometry/ray.h"
// Traces o + t d, then spawns from the hit (the renderer's way: hit_position, geometric normal,
// spawn_ray_origin) a reflected ray (mode 0) or one turned into the surface (mode 1).
__kernel void spawn(GEOMETRY_ARGS, __global const float4* origins, __global const float4* dirs,
                    __global const float4* jitter, __global float4* out, int n, int mode) {
    int i = get_global_id(0);
    if (i >= n) return;
    GEOMETRY_INIT(g);
    vec3 o = v3_from4(origins[i]), d = v3_from4(dirs[i]);
    Hit h;
    out[i] = (float4)(INF_F, 0.0f, as_float(-1), as_float(-1));
    if (!trace_closest(&g, o, d, INF_F, -1, &h)) return;
    vec3 p = hit_position(&g, &h, o, d);
    vec3 ng = hit_geometric_normal(&g, &h, o, d);
    if (v3_dot(ng, d) > 0.0f) ng = -ng;  // the side the ray came from
    vec3 d2 = mode == 0 ? d - ng * (2.0f * v3_dot(d, ng)) : v3_normalize(-ng + v3_from4(jitter[i]) * 0.3f);
    Hit h2;
    bool again = trace_closest(&g, spawn_ray_origin(g.num_tris, h.prim, p, ng, d2, RAY_OFFSET_REL), d2, INF_F, h.prim, &h2);
    out[i] = (float4)(again ? h2.t : INF_F, 0.0f, as_float(h.prim), as_float(again ? h2.prim : -1));
}
"""


@pytest.mark.parametrize("transform", ["identity", "translated_1e4", "translated_1e5", "scaled_1e-3", "scaled_1e3"])
def test_spawned_rays_do_not_self_intersect(cl_env, transform):
    """Rays reflected off a convex mesh or a sphere never hit the shape they left; rays turned
    into it hit its far side, never the near side they start on. At 1e5 the sphere's rays leave
    from the hit itself, within ulps of 8e-3 of the surface (geometry/ray.h)."""
    from kernel_harness import build, run

    rng = np.random.default_rng(23)
    scale, shift = {**TRANSFORMS, "translated_1e5": (1.0, 1e5)}[transform]
    m = trimesh.creation.icosphere(3)
    tris = (m.triangles * scale + shift).astype(np.float32)
    sphere_c = np.array([2.5, 0.0, 0.0])
    prims = np.array([sphere_prim(sphere_c * scale + shift, 0.7 * scale, np.eye(3))], dtype=structs.DTYPES["AnalyticPrim"])
    geom = bvh.build(tris, prims)
    n = 20_000
    target = np.where(rng.random((n, 1)) < 0.5, np.zeros(3), sphere_c)
    o = (target + unit(rng.normal(size=(n, 3))) * 4.0) * scale + shift
    aim = (target + rng.normal(size=(n, 3)) * 0.3) * scale + shift
    arrays = [np.zeros((n, 4), np.float32) for _ in range(4)]
    arrays[0][:, :3], arrays[1][:, :3], arrays[2][:, :3] = o, unit(aim - o), unit(rng.normal(size=(n, 3)))
    _, ctx, _ = cl_env
    built = build(cl_env, SPAWN_SOURCE, {**traversal_defines(cl_env[0]), **geom.defines()}, name="spawn_test.cl")
    nt = len(tris)
    for mode in (0, 1):
        out = np.zeros((n, 4), np.float32)
        run(cl_env, built, "spawn", n, *geom.device_buffers(ctx), arrays[0], arrays[1], arrays[2], out, np.int32(n), np.int32(mode))
        first, second = out[:, 2].view(np.int32), out[:, 3].view(np.int32)
        hit = first >= 0
        assert hit.mean() > 0.3
        same_shape = (second >= 0) & ((second < nt) == (first < nt))
        if mode == 0:
            assert not same_shape[hit].any(), f"{int(same_shape[hit].sum())} reflected rays hit the shape they left"
        else:
            assert same_shape[hit].all(), f"{int((~same_shape[hit]).sum())} rays into the shape missed its far side"
            # The far side is a good part of the shape's size away (unit mesh, sphere radius 0.7).
            assert (out[hit, 0] > 0.1 * scale).all()


def test_normals_and_positions_match_float64(cl_env):
    rng = np.random.default_rng(24)
    tris, prims, geom, o, d = mixed_scene_and_rays(rng)
    t, u, v, p = trace(cl_env, geom, o, d)
    hit = p >= 0
    hits = np.stack([t, u, v, p.view(np.float32)], axis=1).astype(np.float32)[hit]
    ng, pos = hit_surface(cl_env, geom, o[hit], d[hit], hits)
    ph = p[hit]
    exact = o[hit].astype(np.float64) + t[hit, None] * d[hit]
    nt = len(tris)
    exp_n = np.zeros_like(ng)
    tri = ph < nt
    tv = tris[ph[tri]].astype(np.float64)
    exp_n[tri] = unit(np.cross(tv[:, 1] - tv[:, 0], tv[:, 2] - tv[:, 0]))
    for k in np.nonzero(~tri)[0]:
        pr = prims[ph[k] - nt]
        c = pr["center"][:3].astype(np.float64)
        kind = int(pr["kind"])
        if kind in (SHAPE_RECTANGLE, SHAPE_DISK):
            exp_n[k] = pr["az"][:3]
        elif kind == SHAPE_SPHERE:
            exp_n[k] = unit(exact[k] - c)
        else:
            axis = pr["az"][:3].astype(np.float64)
            f = exact[k] - c
            exp_n[k] = unit(f - np.dot(f, axis) * axis)
    assert np.abs(np.linalg.norm(ng, axis=1) - 1).max() < 1e-5
    assert np.abs(ng - exp_n).max() < 1e-4
    assert np.abs(pos - exact).max() < 1e-5 * 3.0


def _subset_scene(rng, features):
    tris = bumpy_sphere(rng, 1) * 0.5 if "HAS_TRIANGLES" in features else np.zeros((0, 3, 3))
    prims = [random_analytic(rng, KINDS[f[4:].lower()], 6) for f in features if f != "HAS_TRIANGLES"]
    prims = np.concatenate(prims) if prims else structs.zeros("AnalyticPrim", 0)
    return tris.astype(np.float32), prims


SUBSETS = [s for r in range(1, len(FEATURES) + 1) for s in itertools.combinations(FEATURES, r)]


@pytest.mark.parametrize("features", SUBSETS, ids=lambda s: "+".join(f[4:].lower() for f in s))
def test_every_feature_subset_builds_and_traces(cl_env, features):
    rng = np.random.default_rng(100 + SUBSETS.index(features))
    tris, prims = _subset_scene(rng, features)
    geom = bvh.build(tris, prims)
    defines = {f: 1 for f in features}
    assert geom.defines() == defines
    built = _program(cl_env, defines)
    absent = [f for f in FEATURES if f not in features]
    # Code of an absent kind is gone from the program, not just unused.
    markers = {"HAS_TRIANGLES": "tri_packet_edges", "HAS_RECTANGLE": "rectangle_intersect", "HAS_DISK": "disk_intersect",
               "HAS_SPHERE": "sphere_intersect", "HAS_CYLINDER": "cylinder_intersect"}
    for f in absent:
        assert markers[f] not in built.source
    o, d = random_rays(rng, 4000)
    o, d = o.astype(np.float32), d.astype(np.float32)
    ref_t, ref_p = ref_closest(o, d, tris, prims)
    t, _, _, p = trace(cl_env, geom, o, d, defines=defines)
    check_against_reference(o, d, t, p, ref_t, ref_p, tris, prims, 3.0)
    t_any, _, _, _ = trace(cl_env, geom, o, d, any_hit=True, defines=defines)
    check_against_reference(o, d, t_any, p, ref_t, ref_p, tris, prims, 3.0, any_hit=True)


def test_portable_mask_extraction_gives_identical_hits(cl_env):
    """The device switch (CAUSTICL_X86_AVX where the host has it) changes speed, not results."""
    rng = np.random.default_rng(27)
    tris, prims, geom, o, d = mixed_scene_and_rays(rng)
    for any_hit in (False, True):
        a = trace(cl_env, geom, o, d, any_hit=any_hit)
        b = trace(cl_env, geom, o, d, any_hit=any_hit, device_switches=False)
        for x, y in zip(a, b):
            assert np.array_equal(x, y, equal_nan=True)


def test_empty_scene_misses(cl_env):
    geom = bvh.build(np.zeros((0, 3, 3), np.float32))
    rng = np.random.default_rng(25)
    o, d = random_rays(rng, 1000)
    t, _, _, p = trace(cl_env, geom, o.astype(np.float32), d.astype(np.float32), defines={"HAS_TRIANGLES": 1})
    assert (p == -1).all() and np.isinf(t).all()


def test_offset_ray_origin_is_relative(cl_env):
    from kernel_harness import build, run

    src = """
#include "geometry/ray.h"
__kernel void k(__global const float4* p, __global const float4* n, __global const float4* d, __global float4* out, int count) {
    int i = get_global_id(0);
    if (i >= count) return;
    out[i] = v4_from3(offset_ray_origin(v3_from4(p[i]), v3_from4(n[i]), v3_from4(d[i])), 0.0f);
}
"""
    rng = np.random.default_rng(26)
    m = 4000
    for scale, shift in TRANSFORMS.values():
        p = np.zeros((m, 4), np.float32)
        p[:, :3] = rng.uniform(-1, 1, (m, 3)) * scale + shift
        nrm = np.zeros((m, 4), np.float32)
        nrm[:, :3] = unit(rng.normal(size=(m, 3)))
        d = np.zeros((m, 4), np.float32)
        d[:, :3] = unit(rng.normal(size=(m, 3)))
        out = np.zeros((m, 4), np.float32)
        run(cl_env, build(cl_env, src), "k", m, p, nrm, d, out, np.int32(m))
        delta = out[:, :3].astype(np.float64) - p[:, :3]
        along = np.einsum("nk,nk->n", delta, nrm[:, :3].astype(np.float64))
        side = np.sign(np.einsum("nk,nk->n", d[:, :3], nrm[:, :3]))
        mag = np.abs(p[:, :3]).max(axis=1).astype(np.float64)
        # Moved toward d's side, by 2^-20 of max|p| (up to float32 rounding of the sum).
        assert (np.sign(along) == side).all()
        assert np.allclose(np.abs(along), mag * 2.0**-20, rtol=0.25)


def test_non_finite_rays_miss(cl_env):
    """A ray with a NaN or infinite origin or direction, or a NaN tmax, misses in both queries.
    NaN makes every box test pass, empty child slots (slot 0: the root) included, and the
    traversal once pushed the root until it ran past its stack (a segfault of the renderer)."""
    rng = np.random.default_rng(23)
    tris, prims, geom, o, d = mixed_scene_and_rays(rng, n=64)
    bad = [np.nan, np.inf, -np.inf]
    o, d = o.copy(), d.copy()
    tmax = np.full(len(o), np.inf, np.float32)
    for i in range(len(o)):
        kind = i % 4
        if kind == 0:
            o[i, i % 3] = bad[i % 3]
        elif kind == 1:
            d[i, i % 3] = bad[i % 3]
        elif kind == 2:
            d[i, :] = np.nan
        else:
            tmax[i] = np.nan
    for any_hit in (False, True):
        t, _, _, p = trace(cl_env, geom, o, d, tmax=tmax, any_hit=any_hit)
        assert np.all(p == -1) and np.all(np.isinf(t))
