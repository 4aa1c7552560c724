"""Float64 numpy reference of specular manifold sampling: the oracle for the OpenCL walk kernel.

Written from the equations of specular manifold sampling (Zeltner, Georgiev, Jakob, "Specular
Manifold Sampling for Rendering High-Frequency Caustics and Glints", 2020) and manifold
exploration (Jakob and Marschner 2012), with the conventions the kernel implements; it uses no causticl code at all.

Public API
----------
Materials
    Conductor(eta=(0,0,0), k=(1,1,1), twosided=False)      reflects; (eta, k) only for Fresnel
    Dielectric(int_ior=1.5046, ext_ior=1.000277)           refracts; .eta = int_ior / ext_ior
    A shape with material=None is an occluder: hitting it ends a chain (reprojection failure).

Shapes (all float64, world space)
    Rectangle(center, ax, ay, material, az=None)           p = c + x ax + y ay, (x, y) in [-1,1]^2
    Rectangle.from_to_world(T, material)                   Mitsuba's rectangle under a 4x4 T
    NormalMappedRectangle(center, ax, ay, material, slopes, tiles=1.0, az=None)
                                                           slopes: (H, W, 2) array (sx, sy), row y
                                                           is v, column x is u
    Sphere(center, radius, material, axes=None, flip_normals=False)
                                                           axes: rows ex, ey, ez (object frame)
    Cylinder(p0, axis, length, radius, material, ex=None, flip_normals=False)
    Cylinder.from_to_world(T, material)                    Mitsuba's cylinder under a 4x4 T
    Every shape has
      .intersect(o, d, tmin=0.0) -> t                      vectorised over leading axes; inf = miss
      .vertex(p, wi=None) -> dict                          keys p, n, gn, dp_du, dp_dv, dn_du,
                                                           dn_dv, s, t, ds_du, ds_dv, dt_du, dt_dv,
                                                           uv, material, shape; wi (unit, toward
                                                           the previous path point) selects the
                                                           side of a two-sided conductor
      .point(u, v) -> p                                    inverse of the uv parameterization
      .sample(u1, u2) -> p                                 uniform by area (seeding), vectorised
      .bounds() -> (lo, hi), .area

Scattering
    reflect(w, m), d_reflect(w, m, dw, dm)
    refract(w, m, eta) -> direction or None (TIR), d_refract(w, m, dw, dm, eta)
    scatter(w, m, material), d_scatter(w, m, dw, dm, material)
    Derivative arguments dw, dm are (k, 3) arrays: one row per parameter.

Constraints and linear algebra
    angle_frame(r0, basis=None) -> (3, 3) rows e_x, e_y, e_z;  sph_frame(w, F);  d_sph_frame(w, dw, F)
    vertex_constraint(v, x_prev, x_next, dP_prev=None, dP_next=None, offset=None, kind='angle',
                      frame=None, min_segment=0.0) -> (C_i (2,), (A_i, B_i, C_i), frame)
    constraint(chain, x0, xl, kind='angle'|'halfvector', frames=None, offsets=None,
               min_segment=0.0, light_tangents=None) -> (C (K, 2), blocks, frames)
        blocks = dict(A=(K,2,2), B=(K,2,2), C=(K,2,2)): A_i = dC_i/d(u,v)_{i-1}, B_i = dC_i/d(u,v)_i,
        C_i = dC_i/d(u,v)_{i+1}; A_0 = 0, and C_{K-1} = 0 unless light_tangents (2, 3) are given,
        then C_{K-1} = dC_{K-1}/d(light tangent coordinates).
        frames: per vertex dict(form='primary'|'fallback', F=(3,3)) for 'angle', None for
        'halfvector'; pass them back in to evaluate C with the frames held fixed.
        Raises ManifoldFailure(code) (codes below) for TIR / degenerate segments / h = 0.
    solve_blocks(A, B, C, r, scales=None) -> dx      block Thomas; r (K, 2) or (K, 2, m)
    assemble_dense(A, B, C) -> (2K, 2K);  solve_dense(A, B, C, r) -> dx

Walk
    trace_chain(shapes, x0, target, chain_length, first_shape=None, expected=None,
                offsets=None, tmin=0.0) -> (chain, shape_indices) or None
    walk(shapes, x0, xl, first_shape, init_point=None, sample=None, chain_length=1,
         constraint='angle', max_iterations=20, threshold=1e-5, offsets=None,
         scene_scale=None) -> dict(vertices (K,3), converged, iterations, failure, shapes,
                                   chain, residual)
    solve(shapes, shading_points, light_points, init, first_shape, chain_length=1, **walk_kw)
        -> dict of arrays vertices (N,K,3), converged (N,), iterations (N,), failure (N,)
        (the layout of causticl.manifold.solve); init is (N, 2) primary samples or (N, K, 3)
        initial chains (only the first vertex seeds the trace, the rest is re-traced).
    event_check(chain, x0, xl) -> bool;  scene_scale(shapes) -> float;  visible(shapes, a, b, scale)

Contribution
    orthonormalize(vertex) -> vertex with an orthonormal unit-speed (u, v)   (Gram-Schmidt on dp_du, dp_dv)
    orthonormal_tangents(dp_du, dp_dv) -> (2, 3);  perpendicular_basis(d) -> (2, 3) tangents of d
    geometry_term(chain, x0, xl, light_tangents=None, clamp=False, offsets=None) -> float
        light_tangents None: point light (tangents perpendicular to light -> last vertex)
    fresnel_dielectric(cos_i, eta), fresnel_conductor(cos_i, eta, k)
    vertex_throughput(vertex, x_prev, x_next, offset=None), specular_throughput(chain, x0, xl)

Closed forms
    mirror_point_plane(x0, xl, c, n);  layered_path(x0, xl, n, plane_heights, iors)
    sphere_reflection_point(c, r, x0, xl)

Failure codes (the kernel uses the same numbers)
    SUCCESS 0, MISSED_REPROJECTION 1, SINGULAR 2, TIR 3, NO_PROGRESS 4, BUDGET 5, WRONG_EVENT 6,
    DEGENERATE_SEGMENT 7.

Conventions decided here (beyond the papers)
- Singular system: a pivot block P_i of the block Thomas elimination is singular when
  |det P_i| < SINGULAR_DET_REL * |dp_du_i| |dp_dv_i| (i.e. below 1e-12 in metric units,
  constraint radians per length squared) or not finite. The half-vector constraint also reports
  SINGULAR when |wi + eta wo| vanishes (h undefined).
- A seed or reprojection trace fails (code 1) on a miss, another shape than expected, a hit on
  an occluder, or TIR while re-scattering (the chain cannot keep its length).
- Iterations count step attempts (accepted or halved). After a halving, beta < BETA_MIN gives
  NO_PROGRESS before the budget is checked; the budget is checked after the convergence test.
- Two-sided conductors flip n, dn (hence t, dt; s is unchanged) when wi is behind n; normal-
  mapped rectangles never flip (the map is expressed in the base frame, as the reference).
- Sphere seeding is uniform in world axes (z = 1 - 2 u2, phi = 2 pi u1 about c), Mitsuba 3 style;
  the uv parameterization uses the object axes.
- Dielectric throughput: (1 - F) * (n_x0side / n_lightside)^2, i.e. eta^2 when the light side
  (wo) is the exterior, 1/eta^2 when it is the interior (radiance L / n^2 is invariant).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# ---------------------------------------------------------------------------------------------
# Constants

SUCCESS = 0
MISSED_REPROJECTION = 1
SINGULAR = 2
TIR = 3
NO_PROGRESS = 4
BUDGET = 5
WRONG_EVENT = 6
DEGENERATE_SEGMENT = 7

# Ray mint relative to the scene scale: excludes the self-hit of a ray leaving a vertex, whose
# float64 intersection error is ~1e-15 of the scale, while no real second hit is that close.
RAY_EPS_REL = 1e-9
# Pivot determinant floor relative to |dp_du||dp_dv| (metric units): only true singularities.
SINGULAR_DET_REL = 1e-12
# Step scale below which halving is hopeless: 14 halvings of a full step.
BETA_MIN = 1e-4
# Segment length floor relative to the scene scale: below it wi / wo have no direction.
DEGENERATE_SEGMENT_REL = 1e-7
# |wi + eta wo| below this: the half vector has no direction.
HALF_VECTOR_MIN = 1e-12

TWO_PI = 2.0 * math.pi


class ManifoldFailure(Exception):
    """A constraint evaluation or solve that cannot go on; .code is one of the failure codes."""

    def __init__(self, code: int, what: str = ""):
        super().__init__(f"manifold failure {code}: {what}")
        self.code = code


def _unit(v):
    return v / np.linalg.norm(v)


def _dot(a, b):
    return np.sum(a * b, axis=-1)


# ---------------------------------------------------------------------------------------------
# Materials


@dataclass(frozen=True)
class Conductor:
    eta: tuple = (0.0, 0.0, 0.0)
    k: tuple = (1.0, 1.0, 1.0)
    twosided: bool = False
    is_dielectric = False


@dataclass(frozen=True)
class Dielectric:
    int_ior: float = 1.5046
    ext_ior: float = 1.000277
    is_dielectric = True
    twosided = False

    @property
    def eta(self) -> float:
        return self.int_ior / self.ext_ior


# ---------------------------------------------------------------------------------------------
# Frames


def shading_frame(n, dp_du, dn_du, dn_dv):
    """s, t and their derivatives from n, dp_du, dn (second derivatives of p ignored)."""
    s_raw = dp_du - n * (n @ dp_du)
    length = np.linalg.norm(s_raw)
    if not length > 0.0:
        # Singular parameterization (sphere pole: dp_du = 0): any tangent frame, frozen. The
        # Jacobian then has a zero column and the solve reports SINGULAR.
        s, t = perpendicular_basis(n)
        zero = np.zeros(3)
        return s, t, zero, zero, zero, zero
    s = s_raw / length
    t = np.cross(n, s)
    ds = []
    for dn in (dn_du, dn_dv):
        d = (-dn * (n @ dp_du) - n * (dn @ dp_du)) / length
        ds.append(d - s * (s @ d))
    dt = [np.cross(dn, s) + np.cross(n, dsk) for dn, dsk in zip((dn_du, dn_dv), ds)]
    return s, t, ds[0], ds[1], dt[0], dt[1]


def _make_vertex(shape, p, n, gn, dp_du, dp_dv, dn_du, dn_dv, uv, wi):
    material = shape.material
    if material is not None and material.twosided and wi is not None and n @ wi < 0.0:
        n, dn_du, dn_dv = -n, -dn_du, -dn_dv
    if n @ gn < 0.0:
        gn = -gn
    s, t, ds_du, ds_dv, dt_du, dt_dv = shading_frame(n, dp_du, dn_du, dn_dv)
    return dict(p=p, n=n, gn=gn, dp_du=dp_du, dp_dv=dp_dv, dn_du=dn_du, dn_dv=dn_dv, s=s, t=t,
                ds_du=ds_du, ds_dv=ds_dv, dt_du=dt_du, dt_dv=dt_dv, uv=np.asarray(uv, float),
                material=material, shape=shape)


def orthonormalize(v):
    """The vertex reparameterized so that (dp_du, dp_dv) is orthonormal.

    Every derivative pair (p, n, s, t) gets the same linear map, so the result is the exact
    derivative with respect to the new parameters."""
    a = np.linalg.norm(v["dp_du"])
    b = (v["dp_du"] @ v["dp_dv"]) / a
    c = np.linalg.norm(v["dp_dv"] - v["dp_du"] * (b / a))
    out = dict(v)
    for f in ("p", "n", "s", "t"):
        fu, fv = v["d" + f + "_du"], v["d" + f + "_dv"]
        out["d" + f + "_du"] = fu / a
        out["d" + f + "_dv"] = (fv - fu * (b / a)) / c
    return out


def orthonormal_tangents(dp_du, dp_dv):
    e1 = _unit(np.asarray(dp_du, float))
    e2 = np.asarray(dp_dv, float) - e1 * (e1 @ dp_dv)
    return np.array([e1, _unit(e2)])


def perpendicular_basis(d):
    d = _unit(d)
    a = np.zeros(3)
    a[int(np.argmin(np.abs(d)))] = 1.0
    e1 = _unit(np.cross(d, a))
    return np.array([e1, np.cross(d, e1)])


# ---------------------------------------------------------------------------------------------
# Shapes


class Rectangle:
    def __init__(self, center, ax, ay, material, az=None):
        self.c = np.asarray(center, float)
        self.ax = np.asarray(ax, float)
        self.ay = np.asarray(ay, float)
        az = np.cross(self.ax, self.ay) if az is None else np.asarray(az, float)
        self.M = np.column_stack([self.ax, self.ay, az])
        self.Minv = np.linalg.inv(self.M)
        # Normals transform with the inverse transpose (Mitsuba's Normal3f transform).
        self.n = _unit(self.Minv.T @ np.array([0.0, 0.0, 1.0]))
        self.material = material

    @classmethod
    def from_to_world(cls, T, material):
        T = np.asarray(T, float)
        return cls(T[:3, 3], T[:3, 0], T[:3, 1], material, az=T[:3, 2])

    @property
    def area(self):
        return 4.0 * np.linalg.norm(np.cross(self.ax, self.ay))

    def bounds(self):
        corners = np.array([self.c + sx * self.ax + sy * self.ay for sx in (-1, 1) for sy in (-1, 1)])
        return corners.min(0), corners.max(0)

    def intersect(self, o, d, tmin=0.0):
        o = np.asarray(o, float)
        d = np.asarray(d, float)
        denom = _dot(d, self.n)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = _dot(self.c - o, self.n) / denom
            p = o + t[..., None] * d
            local = (p - self.c) @ self.Minv.T
            hit = (denom != 0.0) & (t > tmin) & (np.abs(local[..., 0]) <= 1.0) & (np.abs(local[..., 1]) <= 1.0)
        return np.where(hit, t, np.inf)

    def _base(self, p):
        x, y, _ = self.Minv @ (p - self.c)
        p = self.c + x * self.ax + y * self.ay
        zero = np.zeros(3)
        return p, self.n, 2.0 * self.ax, 2.0 * self.ay, zero, zero, ((x + 1.0) / 2.0, (y + 1.0) / 2.0)

    def vertex(self, p, wi=None):
        p, n, dp_du, dp_dv, dn_du, dn_dv, uv = self._base(np.asarray(p, float))
        return _make_vertex(self, p, n, n, dp_du, dp_dv, dn_du, dn_dv, uv, wi)

    def point(self, u, v):
        return self.c + (2.0 * u - 1.0) * self.ax + (2.0 * v - 1.0) * self.ay

    def sample(self, u1, u2):
        u1 = np.asarray(u1, float)[..., None]
        u2 = np.asarray(u2, float)[..., None]
        return self.c + (2.0 * u1 - 1.0) * self.ax + (2.0 * u2 - 1.0) * self.ay


def slope_lookup(slopes, uv, tiles=1.0):
    """Bilinear slope lookup with texel centres at (i + 0.5) / res, clamp to edge, tiling.

    Returns (value (2,), d/du (2,), d/dv (2,)); the derivative is the per-texel constant one of
    the bilinear interpolant, zero where the clamp is active."""
    H, W = slopes.shape[:2]
    u = (uv[0] * tiles) % 1.0
    v = (uv[1] * tiles) % 1.0

    def axis(coord, res):
        pos = coord * res - 0.5
        clamped = pos < 0.0 or pos > res - 1
        pos = min(max(pos, 0.0), res - 1.0)
        i0 = min(int(math.floor(pos)), max(res - 2, 0))
        i1 = min(i0 + 1, res - 1)
        return i0, i1, pos - i0, (0.0 if clamped or res == 1 else res * tiles)

    x0, x1, wx, sx = axis(u, W)
    y0, y1, wy, sy = axis(v, H)
    s00, s10, s01, s11 = slopes[y0, x0], slopes[y0, x1], slopes[y1, x0], slopes[y1, x1]
    value = (1 - wy) * ((1 - wx) * s00 + wx * s10) + wy * ((1 - wx) * s01 + wx * s11)
    d_du = sx * ((s10 - s00) * (1 - wy) + (s11 - s01) * wy)
    d_dv = sy * ((s01 - s00) * (1 - wx) + (s11 - s10) * wx)
    return value, d_du, d_dv


class NormalMappedRectangle(Rectangle):
    def __init__(self, center, ax, ay, material, slopes, tiles=1.0, az=None):
        super().__init__(center, ax, ay, material, az=az)
        self.slopes = np.asarray(slopes, float)
        self.tiles = float(tiles)

    def vertex(self, p, wi=None):
        p, n, dp_du, dp_dv, dn_du, dn_dv, uv = self._base(np.asarray(p, float))
        s, t, ds_du, ds_dv, dt_du, dt_dv = shading_frame(n, dp_du, dn_du, dn_dv)
        sl, dsl_du, dsl_dv = slope_lookup(self.slopes, uv, self.tiles)
        # Map normal (-sx, -sy, 1) in the base frame; its derivative includes the base frame's.
        n_raw = -sl[0] * s - sl[1] * t + n
        length = np.linalg.norm(n_raw)
        nm = n_raw / length
        dnm = []
        for dsl, dsk, dtk, dnk in ((dsl_du, ds_du, dt_du, dn_du), (dsl_dv, ds_dv, dt_dv, dn_dv)):
            d = -dsl[0] * s - sl[0] * dsk - dsl[1] * t - sl[1] * dtk + dnk
            dnm.append((d - nm * (nm @ d)) / length)
        gn = n if nm @ n >= 0.0 else -n
        s2, t2, ds2_du, ds2_dv, dt2_du, dt2_dv = shading_frame(nm, dp_du, dnm[0], dnm[1])
        return dict(p=p, n=nm, gn=gn, dp_du=dp_du, dp_dv=dp_dv, dn_du=dnm[0], dn_dv=dnm[1], s=s2, t=t2,
                    ds_du=ds2_du, ds_dv=ds2_dv, dt_du=dt2_du, dt_dv=dt2_dv, uv=np.asarray(uv, float),
                    material=self.material, shape=self)


def _solve_quadratic(a, b, c):
    """Both roots (t_near, t_far) of a t^2 + b t + c, cancellation-free; nan where none."""
    disc = b * b - 4.0 * a * c
    with np.errstate(invalid="ignore", divide="ignore"):
        sq = np.sqrt(disc)
        q = -0.5 * (b + np.copysign(sq, b))
        t1 = q / a
        t2 = c / q
    lo = np.where(disc >= 0.0, np.minimum(t1, t2), np.nan)
    hi = np.where(disc >= 0.0, np.maximum(t1, t2), np.nan)
    return lo, hi


class Sphere:
    def __init__(self, center, radius, material, axes=None, flip_normals=False):
        self.c = np.asarray(center, float)
        self.r = float(radius)
        self.axes = np.eye(3) if axes is None else np.asarray(axes, float)  # rows ex, ey, ez
        self.material = material
        self.sign = -1.0 if flip_normals else 1.0

    @property
    def area(self):
        return 4.0 * math.pi * self.r**2

    def bounds(self):
        return self.c - self.r, self.c + self.r

    def intersect(self, o, d, tmin=0.0):
        oc = np.asarray(o, float) - self.c
        d = np.asarray(d, float)
        lo, hi = _solve_quadratic(_dot(d, d), 2.0 * _dot(oc, d), _dot(oc, oc) - self.r**2)
        t = np.where(lo > tmin, lo, np.where(hi > tmin, hi, np.inf))
        return np.where(np.isnan(t), np.inf, t)

    def vertex(self, p, wi=None):
        q = _unit(np.asarray(p, float) - self.c)
        ex, ey, ez = self.axes
        lx, ly, lz = self.axes @ q
        rxy = math.hypot(lx, ly)
        phi = math.atan2(ly, lx) % TWO_PI
        theta = math.acos(min(max(lz, -1.0), 1.0))
        cphi, sphi = (lx / rxy, ly / rxy) if rxy > 0.0 else (1.0, 0.0)
        r = self.r
        dp_du = TWO_PI * r * (-ly * ex + lx * ey)
        dp_dv = math.pi * r * (lz * cphi * ex + lz * sphi * ey - rxy * ez)
        n = self.sign * q
        return _make_vertex(self, self.c + r * q, n, n, dp_du, dp_dv, self.sign * dp_du / r,
                            self.sign * dp_dv / r, (phi / TWO_PI, theta / math.pi), wi)

    def point(self, u, v):
        phi, theta = TWO_PI * u, math.pi * v
        ex, ey, ez = self.axes
        return self.c + self.r * (math.sin(theta) * (math.cos(phi) * ex + math.sin(phi) * ey) + math.cos(theta) * ez)

    def sample(self, u1, u2):
        u1 = np.asarray(u1, float)
        z = 1.0 - 2.0 * np.asarray(u2, float)
        rho = np.sqrt(np.maximum(0.0, 1.0 - z * z))
        phi = TWO_PI * u1
        q = np.stack([rho * np.cos(phi), rho * np.sin(phi), z], axis=-1)
        return self.c + self.r * q


class Cylinder:
    """Open cylinder from p0 along the unit axis ez for `length`, radius r (no caps)."""

    def __init__(self, p0, axis, length, radius, material, ex=None, flip_normals=False):
        self.p0 = np.asarray(p0, float)
        self.ez = _unit(np.asarray(axis, float))
        if ex is None:
            ex = perpendicular_basis(self.ez)[0]
        ex = np.asarray(ex, float)
        self.ex = _unit(ex - self.ez * (self.ez @ ex))
        self.ey = np.cross(self.ez, self.ex)
        self.L = float(length)
        self.r = float(radius)
        self.material = material
        self.sign = -1.0 if flip_normals else 1.0

    @classmethod
    def from_to_world(cls, T, material, flip_normals=False):
        """Mitsuba's cylinder (local z in [0, 1], radius 1) under T; radius from T's x column."""
        T = np.asarray(T, float)
        p0 = T[:3, 3]
        axis = T[:3, 2]
        return cls(p0, axis, np.linalg.norm(axis), np.linalg.norm(T[:3, 0]), material, ex=T[:3, 0],
                   flip_normals=flip_normals)

    @property
    def area(self):
        return TWO_PI * self.r * self.L

    def bounds(self):
        ends = np.array([self.p0, self.p0 + self.L * self.ez])
        # A circle of radius r perpendicular to ez extends r * sqrt(1 - ez_i^2) along axis i.
        ext = self.r * np.sqrt(np.maximum(0.0, 1.0 - self.ez**2))
        return ends.min(0) - ext, ends.max(0) + ext

    def intersect(self, o, d, tmin=0.0):
        o = np.asarray(o, float) - self.p0
        d = np.asarray(d, float)
        oz = _dot(o, self.ez)
        dz = _dot(d, self.ez)
        op = o - oz[..., None] * self.ez
        dp = d - dz[..., None] * self.ez
        lo, hi = _solve_quadratic(_dot(dp, dp), 2.0 * _dot(op, dp), _dot(op, op) - self.r**2)

        def ok(t):
            z = oz + t * dz
            return (t > tmin) & (z >= 0.0) & (z <= self.L)

        with np.errstate(invalid="ignore"):
            t = np.where(ok(lo), lo, np.where(ok(hi), hi, np.inf))
        return np.where(np.isnan(t), np.inf, t)

    def vertex(self, p, wi=None):
        rel = np.asarray(p, float) - self.p0
        z = rel @ self.ez
        q = _unit(rel - z * self.ez)
        lx, ly = q @ self.ex, q @ self.ey
        phi = math.atan2(ly, lx) % TWO_PI
        r = self.r
        dp_du = TWO_PI * r * (-ly * self.ex + lx * self.ey)
        dp_dv = self.L * self.ez
        n = self.sign * q
        return _make_vertex(self, self.p0 + z * self.ez + r * q, n, n, dp_du, dp_dv, self.sign * dp_du / r,
                            np.zeros(3), (phi / TWO_PI, z / self.L), wi)

    def point(self, u, v):
        phi = TWO_PI * u
        return self.p0 + self.r * (math.cos(phi) * self.ex + math.sin(phi) * self.ey) + v * self.L * self.ez

    def sample(self, u1, u2):
        phi = TWO_PI * np.asarray(u1, float)[..., None]
        z = np.asarray(u2, float)[..., None] * self.L
        return self.p0 + self.r * (np.cos(phi) * self.ex + np.sin(phi) * self.ey) + z * self.ez


def scene_scale(shapes) -> float:
    """Diagonal of the union of the shapes' bounding boxes: the length unit of all epsilons."""
    lo = np.min([s.bounds()[0] for s in shapes], axis=0)
    hi = np.max([s.bounds()[1] for s in shapes], axis=0)
    return float(np.linalg.norm(hi - lo))


def intersect_scene(shapes, o, d, tmin=0.0):
    """(index of the first shape hit, t); (-1, inf) for a miss."""
    ts = [float(s.intersect(o, d, tmin)) for s in shapes]
    j = int(np.argmin(ts))
    return (j, ts[j]) if np.isfinite(ts[j]) else (-1, np.inf)


def visible(shapes, a, b, scale):
    """No shape between points a and b (both ends excluded by the ray epsilon)."""
    d = b - a
    dist = np.linalg.norm(d)
    eps = RAY_EPS_REL * scale
    _, t = intersect_scene(shapes, a, d / dist, eps)
    return t >= dist - eps


# ---------------------------------------------------------------------------------------------
# Scattering and its derivatives


def reflect(w, m):
    return 2.0 * (w @ m) * m - w


def d_reflect(w, m, dw, dm):
    dwm = dw @ m + dm @ w
    return 2.0 * (dwm[:, None] * m + (w @ m) * dm) - dw


def _refract_side(w, m, eta):
    if w @ m >= 0.0:
        return 1.0 / eta, 1.0
    return eta, -1.0


def refract(w, m, eta):
    """Refracted direction of unit w (pointing away from the surface) about unit m; None on TIR."""
    ep, sign = _refract_side(w, m, eta)
    mp = sign * m
    c = w @ mp
    k = 1.0 - ep * ep * (1.0 - c * c)
    if k < 0.0:
        return None
    return -ep * (w - c * mp) - mp * math.sqrt(k)


def d_refract(w, m, dw, dm, eta):
    ep, sign = _refract_side(w, m, eta)
    mp, dmp = sign * m, sign * dm
    c = w @ mp
    dc = dw @ mp + dmp @ w
    sk = math.sqrt(1.0 - ep * ep * (1.0 - c * c))
    return -ep * (dw - (dc[:, None] * mp + c * dmp)) - (dmp * sk + mp * (ep * ep * c / sk) * dc[:, None])


def scatter(w, m, material):
    if material.is_dielectric:
        return refract(w, m, material.eta)
    return reflect(w, m)


def d_scatter(w, m, dw, dm, material):
    if material.is_dielectric:
        return d_refract(w, m, dw, dm, material.eta)
    return d_reflect(w, m, dw, dm)


# ---------------------------------------------------------------------------------------------
# Constraints


def angle_frame(r0, basis=None):
    """Rows e_x = r0, e_y, e_z: r0 sits on the equator, far from the poles of (theta, phi).

    e_z is r0 x a for the axis a of `basis` (rows; the vertex's shading frame s, t, n, so that the
    constraint turns with the scene; world x, y, z when None) least aligned with r0, the first
    of tied axes in row order."""
    r0 = np.asarray(r0, float)
    basis = np.eye(3) if basis is None else np.asarray(basis, float)
    a = basis[int(np.argmin(np.abs(basis @ r0)))]
    ez = _unit(np.cross(r0, a))
    return np.array([r0, np.cross(ez, r0), ez])


def sph_frame(w, F):
    x, y, z = F @ w
    return np.array([math.acos(min(max(z, -1.0), 1.0)), math.atan2(y, x)])


def d_sph_frame(w, dw, F):
    """(k, 2) derivatives (d theta, d phi) for the (k, 3) direction derivatives dw."""
    x, y, z = F @ w
    dl = dw @ F.T
    dtheta = -dl[:, 2] / math.sqrt(max(1.0 - z * z, 0.0))
    dphi = (x * dl[:, 1] - y * dl[:, 0]) / (x * x + y * y)
    return np.stack([dtheta, dphi], axis=1)


def _wrap_pi(a):
    return (a + math.pi) % TWO_PI - math.pi


def _offset_normal(v, o):
    """World offset normal m and its (2, 3) own-parameter derivative."""
    m = o[0] * v["s"] + o[1] * v["t"] + o[2] * v["n"]
    dm = np.array([o[0] * v["ds_" + k] + o[1] * v["dt_" + k] + o[2] * v["dn_" + k] for k in ("du", "dv")])
    return m, dm


def _direction_and_derivatives(p, dP, x_other, dP_other, min_segment):
    """Unit direction p -> x_other, its length, and its derivatives w.r.t. the own (u, v) and
    the other end's (u, v) (zero rows when the other end is fixed)."""
    w = x_other - p
    L = np.linalg.norm(w)
    if not L > min_segment:
        raise ManifoldFailure(DEGENERATE_SEGMENT, "segment too short")
    w = w / L
    d_own = -(dP - np.outer(dP @ w, w)) / L
    d_other = np.zeros((2, 3)) if dP_other is None else (dP_other - np.outer(dP_other @ w, w)) / L
    return w, L, d_own, d_other


def vertex_constraint(v, x_prev, x_next, dP_prev=None, dP_next=None, offset=None, kind="angle",
                      frame=None, min_segment=0.0):
    """C_i (2,) and its blocks (A, B, C) (2x2 each, columns u, v) at one vertex, plus the frame."""
    o = np.array([0.0, 0.0, 1.0]) if offset is None else np.asarray(offset, float)
    p = v["p"]
    dP = np.array([v["dp_du"], v["dp_dv"]])
    wi, Li, dwi_own, dwi_prev = _direction_and_derivatives(p, dP, x_prev, dP_prev, min_segment)
    wo, Lo, dwo_own, dwo_next = _direction_and_derivatives(p, dP, x_next, dP_next, min_segment)
    zero = np.zeros((2, 3))
    # Rows of all derivative arrays: prev u, prev v, own u, own v, next u, next v.
    dwi = np.concatenate([dwi_prev, dwi_own, zero])
    dwo = np.concatenate([zero, dwo_own, dwo_next])
    m, dm_own = _offset_normal(v, o)
    dm = np.concatenate([zero, dm_own, zero])
    mat = v["material"]

    if kind == "angle":
        if frame is None:
            form = "primary" if scatter(wi, m, mat) is not None else "fallback"
        else:
            form = frame["form"]
        r, dr, src, dsrc = (wo, dwo, wi, dwi) if form == "primary" else (wi, dwi, wo, dwo)
        target = scatter(src, m, mat)
        if target is None:
            raise ManifoldFailure(TIR, "no valid constraint form")
        F = angle_frame(r, np.array([v["s"], v["t"], v["n"]])) if frame is None else frame["F"]
        C = sph_frame(r, F) - sph_frame(target, F)
        C[1] = _wrap_pi(C[1])
        dC = d_sph_frame(r, dr, F) - d_sph_frame(target, d_scatter(src, m, dsrc, dm, mat), F)
        frame = dict(form=form, F=F)
    elif kind == "halfvector":
        if mat.is_dielectric:
            eta = mat.eta if wi @ v["gn"] >= 0.0 else 1.0 / mat.eta
        else:
            eta = 1.0
        h_raw = wi + eta * wo
        H = np.linalg.norm(h_raw)
        if not H > HALF_VECTOR_MIN:
            raise ManifoldFailure(SINGULAR, "half vector undefined")
        hu = h_raw / H
        sign = 1.0 if eta == 1.0 else -1.0
        h = sign * hu
        dh_raw = dwi + eta * dwo
        dh = sign * (dh_raw - np.outer(dh_raw @ hu, hu)) / H
        C = np.array([h @ v["s"] - o[0], h @ v["t"] - o[1]])
        dC = np.stack([dh @ v["s"], dh @ v["t"]], axis=1)
        dC[2:4, 0] += np.array([v["ds_du"], v["ds_dv"]]) @ h
        dC[2:4, 1] += np.array([v["dt_du"], v["dt_dv"]]) @ h
        frame = None
    else:
        raise ValueError(f"unknown constraint kind '{kind}'")
    return C, (dC[0:2].T, dC[2:4].T, dC[4:6].T), frame


def _dP(v):
    return np.array([v["dp_du"], v["dp_dv"]])


def constraint(chain, x0, xl, kind="angle", frames=None, offsets=None, min_segment=0.0, light_tangents=None):
    """Stacked constraint of a chain x0 -> chain[0] -> ... -> chain[K-1] -> xl (see module doc)."""
    K = len(chain)
    pts = [np.asarray(x0, float)] + [v["p"] for v in chain] + [np.asarray(xl, float)]
    C = np.zeros((K, 2))
    A = np.zeros((K, 2, 2))
    B = np.zeros((K, 2, 2))
    Cn = np.zeros((K, 2, 2))
    out_frames = []
    for i, v in enumerate(chain):
        dP_prev = _dP(chain[i - 1]) if i > 0 else None
        if i < K - 1:
            dP_next = _dP(chain[i + 1])
        else:
            dP_next = None if light_tangents is None else np.asarray(light_tangents, float)
        C[i], (A[i], B[i], Cn[i]), fr = vertex_constraint(
            v, pts[i], pts[i + 2], dP_prev, dP_next, None if offsets is None else offsets[i], kind,
            None if frames is None else frames[i], min_segment)
        out_frames.append(fr)
    return C, dict(A=A, B=B, C=Cn), out_frames


# ---------------------------------------------------------------------------------------------
# Linear solves


def solve_blocks(A, B, Cn, r, scales=None):
    """Block Thomas solve of the block tridiagonal J dx = r (one 2x2 block per vertex).

    scales: per-vertex |dp_du||dp_dv| for the singularity rule (module doc); None: exact zero only.
    Raises ManifoldFailure(SINGULAR)."""
    K = len(B)
    r = np.asarray(r, float)
    Lam = [None] * K
    T = [None] * K
    y = [None] * K

    def invert(P, i):
        det = np.linalg.det(P)
        floor = 0.0 if scales is None else SINGULAR_DET_REL * scales[i]
        if not (np.isfinite(det) and abs(det) > floor):
            raise ManifoldFailure(SINGULAR, f"pivot {i} det {det}")
        return np.linalg.inv(P)

    Lam[0] = invert(B[0], 0)
    y[0] = r[0]
    for i in range(1, K):
        T[i] = A[i] @ Lam[i - 1]
        Lam[i] = invert(B[i] - T[i] @ Cn[i - 1], i)
        y[i] = r[i] - T[i] @ y[i - 1]
    dx = [None] * K
    dx[K - 1] = Lam[K - 1] @ y[K - 1]
    for i in range(K - 2, -1, -1):
        dx[i] = Lam[i] @ (y[i] - Cn[i] @ dx[i + 1])
    return np.array(dx)


def assemble_dense(A, B, Cn):
    K = len(B)
    J = np.zeros((2 * K, 2 * K))
    for i in range(K):
        J[2 * i:2 * i + 2, 2 * i:2 * i + 2] = B[i]
        if i > 0:
            J[2 * i:2 * i + 2, 2 * i - 2:2 * i] = A[i]
        if i < K - 1:
            J[2 * i:2 * i + 2, 2 * i + 2:2 * i + 4] = Cn[i]
    return J


def solve_dense(A, B, Cn, r):
    r = np.asarray(r, float)
    K = len(B)
    x = np.linalg.solve(assemble_dense(A, B, Cn), r.reshape(2 * K, -1))
    return x.reshape(r.shape)


# ---------------------------------------------------------------------------------------------
# Chains and the walk


def trace_chain(shapes, x0, target, chain_length, first_shape=None, expected=None, offsets=None, tmin=0.0):
    """Trace x0 -> target and scatter deterministically until chain_length specular vertices.

    Returns (chain, shape indices) or None on a miss, an unexpected shape, an occluder or TIR."""
    o = np.asarray(x0, float)
    d = _unit(np.asarray(target, float) - o)
    chain, idx = [], []
    for k in range(chain_length):
        j, t = intersect_scene(shapes, o, d, tmin)
        if j < 0 or shapes[j].material is None:
            return None
        if (k == 0 and first_shape is not None and j != first_shape) or (expected is not None and j != expected[k]):
            return None
        v = shapes[j].vertex(o + t * d, wi=-d)
        chain.append(v)
        idx.append(j)
        if k < chain_length - 1:
            m, _ = _offset_normal(v, np.array([0.0, 0.0, 1.0]) if offsets is None else np.asarray(offsets[k], float))
            d = scatter(-d, m, v["material"])
            if d is None:
                return None
            d = _unit(d)
            o = v["p"]
    return chain, idx


def event_check(chain, x0, xl):
    """Post-convergence check: dielectrics refract, conductors reflect (geometric normal)."""
    pts = [np.asarray(x0, float)] + [v["p"] for v in chain] + [np.asarray(xl, float)]
    for i, v in enumerate(chain):
        wx = pts[i] - v["p"]
        wy = pts[i + 2] - v["p"]
        refracts = (v["gn"] @ wx) * (v["gn"] @ wy) < 0.0
        if refracts != v["material"].is_dielectric:
            return False
    return True


# walk() takes parameters named `constraint` and `scene_scale` (the public API); these aliases
# keep the module functions reachable inside it.
_chain_constraint = constraint
_scene_scale_of = scene_scale


def _shape_index(shapes, s):
    if isinstance(s, (int, np.integer)):
        return int(s)
    return next(i for i, x in enumerate(shapes) if x is s)


def walk(shapes, x0, xl, first_shape, init_point=None, sample=None, chain_length=1, constraint="angle",
         max_iterations=20, threshold=1e-5, offsets=None, scene_scale=None):
    """Newton manifold walk (Newton steps reprojected onto the surfaces); see the module doc."""
    kind = constraint
    x0 = np.asarray(x0, float)
    xl = np.asarray(xl, float)
    first = _shape_index(shapes, first_shape)
    scale = _scene_scale_of(shapes) if scene_scale is None else float(scene_scale)
    tmin = RAY_EPS_REL * scale
    min_segment = DEGENERATE_SEGMENT_REL * scale
    if sample is not None:
        target = shapes[first].sample(*sample)
    else:
        target = np.asarray(init_point, float).reshape(-1, 3)[0]

    def result(failure, chain, idx, it, residual=np.nan):
        verts = np.full((chain_length, 3), np.nan) if chain is None else np.array([v["p"] for v in chain])
        return dict(vertices=verts, converged=failure == SUCCESS, iterations=it, failure=failure,
                    shapes=idx, chain=chain, residual=residual)

    traced = trace_chain(shapes, x0, target, chain_length, first_shape=first, offsets=offsets, tmin=tmin)
    if traced is None:
        return result(MISSED_REPROJECTION, None, None, 0)
    chain, idx = traced
    beta = 1.0
    it = 0
    while True:
        try:
            C, blocks, _ = _chain_constraint(chain, x0, xl, kind, offsets=offsets, min_segment=min_segment)
        except ManifoldFailure as e:
            return result(e.code, chain, idx, it)
        residual = float(np.max(np.linalg.norm(C, axis=1)))
        if residual < threshold:
            return result(SUCCESS if event_check(chain, x0, xl) else WRONG_EVENT, chain, idx, it, residual)
        if it >= max_iterations:
            return result(BUDGET, chain, idx, it, residual)
        scales = [np.linalg.norm(v["dp_du"]) * np.linalg.norm(v["dp_dv"]) for v in chain]
        try:
            dX = solve_blocks(blocks["A"], blocks["B"], blocks["C"], C, scales)
        except ManifoldFailure as e:
            return result(e.code, chain, idx, it, residual)
        v0 = chain[0]
        while True:
            it += 1
            proposal = v0["p"] - beta * (v0["dp_du"] * dX[0, 0] + v0["dp_dv"] * dX[0, 1])
            traced = trace_chain(shapes, x0, proposal, chain_length, first_shape=first, expected=idx,
                                 offsets=offsets, tmin=tmin)
            if traced is not None:
                chain = traced[0]
                beta = min(1.0, 2.0 * beta)
                break
            beta *= 0.5
            if beta < BETA_MIN:
                return result(NO_PROGRESS, chain, idx, it, residual)
            if it >= max_iterations:
                return result(BUDGET, chain, idx, it, residual)


def solve(shapes, shading_points, light_points, init, first_shape, chain_length=1, **walk_kw):
    """Batch of walks in the layout of causticl.manifold.solve (module doc)."""
    x0s = np.asarray(shading_points, float)
    xls = np.asarray(light_points, float)
    init = np.asarray(init, float)
    N = len(x0s)
    out = dict(vertices=np.full((N, chain_length, 3), np.nan), converged=np.zeros(N, bool),
               iterations=np.zeros(N, np.int64), failure=np.zeros(N, np.int64))
    for i in range(N):
        if init.ndim == 2 and init.shape[1] == 2:
            r = walk(shapes, x0s[i], xls[i], first_shape, sample=tuple(init[i]), chain_length=chain_length, **walk_kw)
        else:
            r = walk(shapes, x0s[i], xls[i], first_shape, init_point=init[i], chain_length=chain_length, **walk_kw)
        out["vertices"][i] = r["vertices"]
        out["converged"][i] = r["converged"]
        out["iterations"][i] = r["iterations"]
        out["failure"][i] = r["failure"]
    return out


# ---------------------------------------------------------------------------------------------
# Contribution: generalized geometry term and Fresnel throughput


def geometry_term(chain, x0, xl, light_tangents=None, clamp=False, offsets=None):
    """G = |cos theta_1| / |x0 - x1|^2 * |det dx1/dx_light| (Zeltner et al. 2020), from the half-vector
    constraint with orthonormal tangent parameterizations at every vertex and at the light.

    light_tangents: the area light's (dp_du, dp_dv) (orthonormalized here); None for a point
    light (tangents perpendicular to the direction light -> last vertex). Returns 0 for a
    singular system."""
    x0 = np.asarray(x0, float)
    xl = np.asarray(xl, float)
    ortho = [orthonormalize(v) for v in chain]
    if light_tangents is None:
        tl = perpendicular_basis(ortho[-1]["p"] - xl)
    else:
        tl = orthonormal_tangents(*light_tangents)
    _, blocks, _ = constraint(ortho, x0, xl, "halfvector", offsets=offsets, light_tangents=tl)
    K = len(chain)
    rhs = np.zeros((K, 2, 2))
    rhs[K - 1] = blocks["C"][K - 1]
    inner_C = blocks["C"].copy()
    inner_C[K - 1] = 0.0
    try:
        X = solve_blocks(blocks["A"], blocks["B"], inner_C, rhs, scales=np.ones(K))
    except ManifoldFailure:
        return 0.0
    det = abs(np.linalg.det(-X[0]))
    if clamp:
        det = min(1.0, det)
    d = x0 - chain[0]["p"]
    dist2 = d @ d
    cos1 = abs(chain[0]["gn"] @ d) / math.sqrt(dist2)
    return cos1 / dist2 * det


def fresnel_dielectric(cos_i, eta):
    """Unpolarized Fresnel reflectance; cos_i >= 0 in the incident medium, eta = n_t / n_i."""
    sin2_t = (1.0 - cos_i * cos_i) / (eta * eta)
    if sin2_t >= 1.0:
        return 1.0
    cos_t = math.sqrt(1.0 - sin2_t)
    rs = (cos_i - eta * cos_t) / (cos_i + eta * cos_t)
    rp = (eta * cos_i - cos_t) / (eta * cos_i + cos_t)
    return 0.5 * (rs * rs + rp * rp)


def fresnel_conductor(cos_i, eta, k):
    """Unpolarized Fresnel reflectance of a conductor with complex IOR eta + i k (per channel)."""
    cos_i = abs(cos_i)
    n2 = (np.asarray(eta, float) + 1j * np.asarray(k, float)) ** 2
    root = np.sqrt(n2 - (1.0 - cos_i * cos_i))
    rs = (cos_i - root) / (cos_i + root)
    rp = (n2 * cos_i - root) / (n2 * cos_i + root)
    return 0.5 * (np.abs(rs) ** 2 + np.abs(rp) ** 2)


def vertex_throughput(v, x_prev, x_next, offset=None):
    """Per-channel (3,) factor of one specular vertex, wo toward the light side (x_next).

    Conductor: complex Fresnel at |m.wo|. Dielectric: (1 - F) * (n_prev_side / n_next_side)^2,
    F for incidence from the light side; m = the (offset) shading normal."""
    o = np.array([0.0, 0.0, 1.0]) if offset is None else np.asarray(offset, float)
    m, _ = _offset_normal(v, o)
    wo = _unit(np.asarray(x_next, float) - v["p"])
    mat = v["material"]
    c = m @ wo
    if not mat.is_dielectric:
        return fresnel_conductor(c, mat.eta, mat.k)
    if c >= 0.0:  # light side is the exterior: radiance grows by (int/ext)^2 going inside
        value = (1.0 - fresnel_dielectric(c, mat.eta)) * mat.eta**2
    else:
        value = (1.0 - fresnel_dielectric(-c, 1.0 / mat.eta)) / mat.eta**2
    return np.full(3, value)


def specular_throughput(chain, x0, xl, offsets=None):
    pts = [np.asarray(x0, float)] + [v["p"] for v in chain] + [np.asarray(xl, float)]
    out = np.ones(3)
    for i, v in enumerate(chain):
        out = out * vertex_throughput(v, pts[i], pts[i + 2], None if offsets is None else offsets[i])
    return out


# ---------------------------------------------------------------------------------------------
# Closed forms


def mirror_point_plane(x0, xl, c, n):
    """Reflection point on the plane (c, n) for x0 and xl on its same side: mirror-image construction."""
    x0, xl, c, n = (np.asarray(a, float) for a in (x0, xl, c, n))
    n = _unit(n)
    image = xl - 2.0 * n * (n @ (xl - c))
    t = (n @ (c - x0)) / (n @ (image - x0))
    return x0 + t * (image - x0)


def _bisect(f, lo, hi, iterations=200):
    """Root of a function increasing on [lo, hi]; iterates until the bracket stops shrinking."""
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        if mid <= lo or mid >= hi:
            break
        if f(mid) < 0.0:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def layered_path(x0, xl, n, plane_heights, iors):
    """Refraction path through parallel planes {x : n.x = h} listed in order from x0 to xl.

    iors[k]: refractive index of region k counted from x0 (len(plane_heights) + 1 entries).
    The invariant p = n_k sin(theta_k) solves sum_k d_k p / sqrt(n_k^2 - p^2) = rho (monotonic in
    p), found by bisection to the last bit. Returns the (len(plane_heights), 3) crossing points."""
    x0, xl, n = (np.asarray(a, float) for a in (x0, xl, n))
    n = _unit(n)
    heights = [n @ x0] + list(plane_heights) + [n @ xl]
    thick = np.abs(np.diff(heights))
    iors = np.asarray(iors, float)
    horiz = (xl - x0) - n * (n @ (xl - x0))
    rho = np.linalg.norm(horiz)
    e = horiz / rho if rho > 0.0 else np.zeros(3)

    def excess(p):
        return float(np.sum(thick * p / np.sqrt(iors**2 - p * p))) - rho

    p = _bisect(excess, 0.0, float(np.min(iors))) if rho > 0.0 else 0.0
    offsets = np.cumsum(thick * p / np.sqrt(iors**2 - p * p))
    return np.array([x0 + e * offsets[j] + n * (plane_heights[j] - heights[0]) for j in range(len(plane_heights))])


def sphere_reflection_point(c, r, x0, xl):
    """Visible reflection point on a mirror sphere for x0, xl outside it (Alhazen's problem).

    The point lies on the great circle in the plane of c, x0, xl, between the directions of x0
    and xl; the reflection law is the zero of the signed tangential mismatch, by bisection."""
    c, x0, xl = (np.asarray(a, float) for a in (c, x0, xl))
    a0 = _unit(x0 - c)
    b = xl - c
    e2 = _unit(b - a0 * (a0 @ b))
    alpha_l = math.atan2(_unit(b) @ e2, _unit(b) @ a0)

    def point(alpha):
        return c + r * (math.cos(alpha) * a0 + math.sin(alpha) * e2)

    def mismatch(alpha):
        # Reflection law: wi and wo have opposite tangential components; positive at alpha = 0
        # (wi radial, wo leaning toward xl), negative at alpha_l.
        p = point(alpha)
        tang = -math.sin(alpha) * a0 + math.cos(alpha) * e2
        return float(_unit(xl - p) @ tang + _unit(x0 - p) @ tang)

    return point(_bisect(lambda a: -mismatch(a), 0.0, alpha_l))
