"""Stiff and extreme configurations of the manifold walk (issue "multi-bounce specular chains
and numerical stability", item 2): grazing incidence, the total-internal-reflection boundary,
relative IOR near 1 and high, directions along the world poles, translated and scaled scenes,
tiny and point lights, high-frequency normal maps, half-vector degeneracy and sliver triangles.

Every case checks that nothing is NaN or infinite, that a configuration without a solution
fails with a counted cause, and that solutions agree with the float64 walk (walk_fp64=True) and
with the float64 numpy reference (tests/manifold_ref.py) or a closed form. Tolerances come from
the conditioning of each configuration: a walk stops once |C| < threshold, which leaves its
vertex up to |dp/dC| * threshold from the exact solution (dp/dC from the reference's Jacobian).
"""

import manifold_ref as ref
import manifold_scenes as ms
import numpy as np
import pytest

from causticl import manifold
from causticl.integrators.sms import CAUSES
from causticl.scene import transform as T

F32_EPS = float(np.finfo(np.float32).eps)
THRESHOLD = 1e-5  # the walk's default
# The float64 walk converges far below float32's reach; a longer budget covers the extra steps
# its tighter threshold takes where every step is halved (grazing seeds near a mirror's edge).
THRESHOLD_64 = 1e-10
ITERATIONS_64 = 40
# Solution error allowed beyond the threshold's own: the linearised bound |dp/dC| |C| is exact
# only to first order, and the walk's last step overshoots or undershoots by as much again.
NONLINEAR_FACTOR = 2.0
# The walk's failure codes, the host's names of them (tests/integrators/test_kernel_constants.py
# checks those against the kernel's WALK_* codes).
WALK_OK, WALK_SINGULAR, WALK_TIR = (CAUSES.index(c) for c in ("success", "singular", "tir"))
# Where a configuration is stiff (|dC/dp| large) the threshold's displacement is negligible and
# the float32 walk is limited by the resolution of its positions instead: it stops once a Newton
# step is below 4 ulps of the coordinates (kernels/manifold/walk_impl.h, WALK_RESOLUTION_ULPS).
RESOLUTION_ULPS = 4.0


def f32(a):
    """What the kernel sees of a float64 input: every point goes to the device as float32."""
    return np.asarray(a, np.float64).astype(np.float32).astype(np.float64)


def unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def solve(sc, x0, xl, init, fp64=False, **kw):
    if fp64:
        kw.setdefault("threshold", THRESHOLD_64)
        kw.setdefault("max_iterations", ITERATIONS_64)
    out = manifold.solve(sc, x0, xl, init, walk_fp64=fp64, **kw)
    assert_clean(out)
    return out


def assert_clean(out):
    """Finite outputs everywhere a chain exists, and a known cause for every walk."""
    k = out["chain_length"]
    for i in range(out["vertices"].shape[1]):
        have = k > i
        assert np.isfinite(out["vertices"][have, i]).all(), "non-finite vertex in a traced chain"
    assert ((out["failure"] >= 0) & (out["failure"] < len(CAUSES))).all()
    assert (out["iterations"] >= 0).all()
    assert (out["converged"] == (out["failure"] == WALK_OK)).all()


def threshold_displacement(shapes, x0, xl, exact, threshold, kind="angle"):
    """|dp/dC| * threshold at the exact solution chains (N, K, 3): how far a walk that stopped
    at |C_i| < threshold at every vertex may be from them (linearised, from the reference's
    Jacobian; shapes[i] carries vertex i). For one vertex both forms of the angle constraint
    count, where valid: next to the TIR boundary a walk may stop on the other side of it, where
    the other form applies with its own conditioning."""
    out = []
    for a, b, chain_p in zip(x0, xl, exact):
        chain, prev = [], a
        for shape, q in zip(shapes, chain_p):
            chain.append(shape.vertex(q, wi=unit(prev - q)))
            prev = q
        k = len(chain)
        D = np.zeros((3 * k, 2 * k))
        for i, v in enumerate(chain):
            D[3 * i : 3 * i + 3, 2 * i] = v["dp_du"]
            D[3 * i : 3 * i + 3, 2 * i + 1] = v["dp_dv"]
        frames = [None]
        if kind == "angle" and k == 1:
            q = chain_p[0]
            frames = [[dict(form="primary", F=ref.angle_frame(unit(b - q)))], [dict(form="fallback", F=ref.angle_frame(unit(a - q)))]]
        worst = 0.0
        for fr in frames:
            try:
                _, blocks, _ = ref.constraint(chain, a, b, kind, frames=fr)
            except ref.ManifoldFailure:
                continue
            J = ref.assemble_dense(blocks["A"], blocks["B"], blocks["C"])
            worst = max(worst, np.linalg.norm(D @ np.linalg.inv(J), 2) * np.sqrt(k))
        out.append(worst * threshold)
    return np.array(out)


def check_solutions(out, shapes, x0, xl, exact, fp64, kind="angle"):
    """Converged walks of `out` within the threshold's displacement of the exact solution
    chains (N, K, 3), plus what float32 resolves (RESOLUTION_ULPS: the float32 walk's positions,
    and for both walks the scene itself, stored in float32 with its normals and axes rounded
    apart) and the rounding of the returned vertices."""
    threshold = THRESHOLD_64 if fp64 else THRESHOLD
    exact = exact.reshape(len(exact), -1, 3)
    k = exact.shape[1]
    ok = out["converged"]
    err = np.linalg.norm(out["vertices"][ok, :k] - exact[ok], axis=2).max(axis=1)
    scale = np.abs(exact[ok]).max(axis=(1, 2))
    resolution = RESOLUTION_ULPS * F32_EPS * scale
    rounding = 0.5 * F32_EPS * np.sqrt(3.0) * scale
    tol = NONLINEAR_FACTOR * threshold_displacement(shapes, x0[ok], xl[ok], exact[ok], threshold, kind) + resolution + 2 * rounding
    assert (err <= tol).all(), f"worst error / tolerance {np.max(err / tol):.3g} ({'float64' if fp64 else 'float32'})"


def check_against_exact(sc, shape, x0, xl, init, exact, min_success, kind="angle"):
    """float32 and float64 walks from the same seeds against the exact solutions, and the
    float32 walk's successes against the float64 reference walk's."""
    out32 = solve(sc, x0, xl, init, constraint=kind)
    out64 = solve(sc, x0, xl, init, fp64=True, constraint=kind)
    r = ref.solve([shape], x0, xl, init, 0, constraint=kind)
    c32, c64 = out32["converged"], out64["converged"]
    assert c32.mean() >= min_success, np.bincount(out32["failure"], minlength=len(CAUSES))
    assert (c32 == r["converged"]).mean() >= 0.95, (c32.mean(), r["converged"].mean())
    assert c64.mean() >= c32.mean() - 0.1
    check_solutions(out32, [shape], x0, xl, exact, False, kind)
    check_solutions(out64, [shape], x0, xl, exact, True, kind)
    return out32, out64


def _incidence(rng, n, theta_deg):
    """Unit directions at polar angle theta from +z, random azimuth, and their mirror images."""
    th = np.radians(theta_deg)
    ph = rng.uniform(0, 2 * np.pi, n)
    d = np.c_[np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.full(n, np.cos(th))]
    return d, d * np.array([-1.0, -1.0, 1.0])


# ---------------------------------------------------------------------------------------------
# Grazing incidence


@pytest.mark.parametrize("theta", [86.0, 88.0, 89.5])
def test_grazing_mirror(theta, rng):
    sc, shapes = ms.mirror_plane()
    n = 64
    p = np.c_[rng.uniform(-1.5, 1.5, n), rng.uniform(-1.5, 1.5, n), np.zeros(n)]
    d, r = _incidence(rng, n, theta)
    x0 = f32(p + d * rng.uniform(1, 3, (n, 1)))
    xl = f32(p + r * rng.uniform(1, 3, (n, 1)))
    exact = np.array([ref.mirror_point_plane(a, b, np.zeros(3), np.array([0, 0, 1.0])) for a, b in zip(x0, xl)])
    check_against_exact(sc, shapes[0], x0, xl, rng.random((n, 2)), exact, min_success=0.9)


@pytest.mark.parametrize("theta", [86.0, 89.0])
def test_grazing_glass(theta, rng):
    """Light entering glass at grazing incidence from outside (the refracted ray is steep)."""
    sc, shapes = ms.glass_plane()
    n = 64
    p = np.c_[rng.uniform(-2, 2, n), rng.uniform(-2, 2, n), np.zeros(n)]
    d, _ = _incidence(rng, n, theta)
    sin_t = np.sin(np.radians(theta)) / 1.5  # Snell: the refracted ray, on the far side of the normal
    hor = d[:, :2] / np.linalg.norm(d[:, :2], axis=1, keepdims=True)
    down = np.c_[-hor * sin_t, -np.full(n, np.sqrt(1 - sin_t**2))]
    x0 = f32(p + d * rng.uniform(1, 3, (n, 1)))
    xl = f32(p + down * rng.uniform(1, 3, (n, 1)))
    exact = np.array([ref.layered_path(a, b, np.array([0, 0, 1.0]), [0.0], [1.0, 1.5])[0] for a, b in zip(x0, xl)])
    check_against_exact(sc, shapes[0], x0, xl, rng.random((n, 2)), exact, min_success=0.9)


# ---------------------------------------------------------------------------------------------
# The total-internal-reflection boundary


def _exit_rays(rng, n, theta_out, eta=1.5):
    """Points on the z = 0 interface, the outside direction at theta_out from +z and the inside
    direction (down into the glass) that refracts into it."""
    p = np.c_[rng.uniform(-2, 2, n), rng.uniform(-2, 2, n), np.zeros(n)]
    up, _ = _incidence(rng, n, theta_out)
    s = np.sin(np.radians(theta_out)) / eta
    hor = up[:, :2] / np.linalg.norm(up[:, :2], axis=1, keepdims=True)
    down = np.c_[-hor * s, -np.full(n, np.sqrt(1 - s * s))]
    return p, up, down


@pytest.mark.parametrize("theta_out", [89.9, 89.99])
def test_refraction_at_tir_boundary(theta_out, rng):
    """x0 inside the glass, the light outside: the solution's inside ray is a hair short of the
    critical angle, its outside ray a hair short of grazing (theta_out from the normal)."""
    sc, shapes = ms.glass_plane()
    n = 64
    p, up, down = _exit_rays(rng, n, theta_out)
    x0 = f32(p + down * rng.uniform(1, 3, (n, 1)))
    xl = f32(p + up * rng.uniform(1, 3, (n, 1)))
    exact = np.array([ref.layered_path(a, b, np.array([0, 0, 1.0]), [0.0], [1.5, 1.0])[0] for a, b in zip(x0, xl)])
    check_against_exact(sc, shapes[0], x0, xl, rng.random((n, 2)), exact, min_success=0.9)


def test_just_beyond_tir_fails_with_tir(rng):
    """x0 and the light both inside the glass, mirror images about points where the incidence is
    0.05 degrees beyond the critical angle: no refraction path exists. Started there, every walk
    (float32, float64, reference) fails at once with TIR; started anywhere on the interface, no
    walk succeeds and every one ends with a counted cause."""
    sc, shapes = ms.glass_plane()
    n = 48
    theta = np.degrees(np.arcsin(1 / 1.5)) + 0.05
    p = np.c_[rng.uniform(-2, 2, n), rng.uniform(-2, 2, n), np.zeros(n)]
    d, r = _incidence(rng, n, theta)
    x0 = f32(p - r * rng.uniform(1, 3, (n, 1)))  # below the interface, inside the glass
    xl = f32(p - d * rng.uniform(1, 3, (n, 1)))
    start = p[:, None, :]
    for fp64 in (False, True):
        out = solve(sc, x0, xl, start, fp64=fp64)
        assert (out["failure"] == WALK_TIR).all(), np.bincount(out["failure"], minlength=len(CAUSES))
        assert (out["iterations"] == 0).all()
    assert (ref.solve(shapes, x0, xl, start, 0)["failure"] == ref.TIR).all()
    for fp64 in (False, True):
        out = solve(sc, x0, xl, rng.random((n, 2)), fp64=fp64)
        assert not out["converged"].any()
        assert (out["chain_length"] == 1).all()  # every seed reached the interface: a real walk failed


# ---------------------------------------------------------------------------------------------
# Relative IOR close to 1 and high


def _through_interface(rng, n, eta):
    eta = float(f32(eta))  # the device stores the IOR in float32: the reference gets the same
    sc, shapes = ms.glass_plane(eta)
    x0 = f32(np.c_[rng.uniform(-1, 1, n), rng.uniform(-1, 1, n), rng.uniform(1, 3, n)])
    xl = f32(np.c_[rng.uniform(-1, 1, n), rng.uniform(-1, 1, n), -rng.uniform(1, 3, n)])
    exact = np.array([ref.layered_path(a, b, np.array([0, 0, 1.0]), [0.0], [1.0, eta])[0] for a, b in zip(x0, xl)])
    return sc, shapes, x0, xl, exact


@pytest.mark.parametrize("eta", [1.0001, 2.42])
def test_extreme_ior_angle_constraint(eta, rng):
    sc, shapes, x0, xl, exact = _through_interface(rng, 64, eta)
    check_against_exact(sc, shapes[0], x0, xl, rng.random((64, 2)), exact, min_success=0.9)


def test_high_ior_halfvector_constraint(rng):
    sc, shapes, x0, xl, exact = _through_interface(rng, 64, 2.42)
    check_against_exact(sc, shapes[0], x0, xl, rng.random((64, 2)), exact, min_success=0.8, kind="halfvector")


def test_ior_near_one_halfvector_constraint(rng):
    """At eta = 1.0001 the half vector wi + eta wo nearly cancels (|.| ~ 1e-4): the half-vector
    constraint saturates a distance ~(eta - 1) from the solution, so only walks started that
    close converge. Those find it as the float64 walks do; walks from random seeds fail, with a
    counted cause, wherever the reference's fail."""
    eta = 1.0001
    sc, shapes, x0, xl, exact = _through_interface(rng, 64, eta)
    near = (exact + 1e-5 * np.c_[rng.normal(size=(64, 2)), np.zeros(64)])[:, None, :]
    out32 = solve(sc, x0, xl, near, constraint="halfvector")
    out64 = solve(sc, x0, xl, near, fp64=True, constraint="halfvector")
    assert out32["converged"].mean() >= 0.95 and out64["converged"].all()
    check_solutions(out32, shapes, x0, xl, exact, False, "halfvector")
    check_solutions(out64, shapes, x0, xl, exact, True, "halfvector")
    seeds = rng.random((64, 2))
    far = solve(sc, x0, xl, seeds, constraint="halfvector")
    r = ref.solve(shapes, x0, xl, seeds, 0, constraint="halfvector")
    assert (far["converged"] == r["converged"]).mean() >= 0.95
    assert far["converged"].mean() < 0.2


# ---------------------------------------------------------------------------------------------
# Directions along the poles of world spherical coordinates

# A generic rotation (no axis, no angle of symmetry) for the rotated copies.
GENERIC_AXIS, GENERIC_ANGLE = [0.3, -0.5, 0.8], 37.0
GENERIC_ROTATION = T.rotate(GENERIC_AXIS, GENERIC_ANGLE)[:3, :3]


def _mirror(rot, normal_axis="z"):
    ax, ay = np.array([2.0, 0, 0]), (np.array([0, 2.0, 0]) if normal_axis == "z" else np.array([0, 0, -2.0]))
    c, ax, ay = np.zeros(3), rot @ ax, rot @ ay
    sc = ms.build([ms.rectangle(c, ax, ay, ms.conductor())], [ms.conductor()])
    return sc, [ref.Rectangle(c, ax, ay, ref.Conductor(ms.AU_ETA, ms.AU_K))]


def _slab(rot, eta=1.5, thickness=0.3):
    ax, ay, back_c = rot @ np.array([3.0, 0, 0]), rot @ np.array([0, 3.0, 0]), rot @ np.array([0, 0, -thickness])
    front = ms.rectangle(np.zeros(3), ax, ay, ms.dielectric(eta))
    back = ms.rectangle(back_c, ax, ay, ms.dielectric(eta))
    back.caster, back.bouncer = False, True
    sc = ms.build([front, back], [ms.dielectric(eta)])
    sc.sms.max_chain = 2
    rm = ref.Dielectric(eta, 1.0)
    return sc, [ref.Rectangle(np.zeros(3), ax, ay, rm), ref.Rectangle(back_c, ax, ay, rm)]


def _pole_case(case, rng, n):
    """Solutions p, with x0 and the light straight above / below them along a world axis, and
    the exact solution chains (N, K, 3) of given (x0, xl)."""
    h0, h1 = rng.uniform(1, 3, n)[:, None], rng.uniform(1, 3, n)[:, None]
    if case.startswith("mirror"):
        axis = np.array([0, 0, 1.0]) if case.endswith("+z") else np.array([0, 1.0, 0])
        p = f32(np.c_[rng.uniform(-1.5, 1.5, n), rng.uniform(-1.5, 1.5, n)] @ np.delete(np.eye(3), np.argmax(axis), axis=0))

        def exact(x0, xl):
            return np.array([ref.mirror_point_plane(a, b, np.zeros(3), axis) for a, b in zip(x0, xl)])[:, None, :]

        return _mirror, {"normal_axis": "z" if axis[2] else "y"}, p, p + h0 * axis, p + h1 * axis, exact
    p = f32(np.c_[rng.uniform(-1.5, 1.5, n), rng.uniform(-1.5, 1.5, n), np.zeros(n)])
    z = np.array([0, 0, 1.0])

    def exact(x0, xl):
        return np.array([ref.layered_path(a, b, z, [0.0, -0.3], [1.0, 1.5, 1.0]) for a, b in zip(x0, xl)])

    return _slab, {}, p, p + h0 * z, p - (0.3 + h1) * z, exact


@pytest.mark.parametrize("case", ["mirror, light along +z", "mirror, light along +y", "slab, light along -z"])
def test_pole_directions_match_rotated_copy(case, rng):
    """x0, the caster's solution point and the light on one world axis: wi and wo lie on the
    pole of world spherical coordinates. The constraint frame keeps them on its equator, so the
    walk near the solution is conditioned exactly as in a generically rotated copy: the same
    walks converge, in the same number of steps, to the same (rotated) solutions, in float32
    and in float64."""
    n = 96
    build, kw, p, x0, xl, exact = _pole_case(case, rng, n)
    shapes = build(np.eye(3), **kw)[1]
    plane_axes = p.max(0) > p.min(0)
    start = p + 0.1 * rng.normal(size=(n, 3)) * plane_axes  # near the solution, on the caster
    for fp64 in (False, True):
        outs = []
        for rot in (np.eye(3), GENERIC_ROTATION):
            sc, _ = build(rot, **kw)
            x0r, xlr = f32(x0 @ rot.T), f32(xl @ rot.T)
            out = solve(sc, x0r, xlr, f32(start @ rot.T)[:, None, :], fp64=fp64, caster=0)
            # Back to the unrotated frame, where the rounded inputs have their exact solutions.
            out["vertices"] = out["vertices"] @ rot
            check_solutions(out, shapes, x0r @ rot, xlr @ rot, exact(x0r @ rot, xlr @ rot), fp64)
            outs.append(out)
        a, b = outs
        assert a["converged"].all() and b["converged"].all()
        same = a["iterations"] == b["iterations"]
        assert same.mean() >= 0.97 and np.abs(a["iterations"] - b["iterations"]).max() <= 1, (a["iterations"][~same], b["iterations"][~same])


@pytest.mark.parametrize("case", ["mirror, light along +z", "slab, light along -z"])
def test_pole_directions_rotated_copy_from_random_seeds(case, rng):
    """From uniformly sampled seeds too, the pole configuration and its generically rotated copy
    walk alike: the constraint frame is built on the vertex's shading frame, which turns with the
    scene, so the same seeds succeed (up to float32 rounding of the rotated inputs)."""
    n = 256
    build, kw, p, x0, xl, exact = _pole_case(case, rng, n)
    u = rng.random((n, 2))
    outs = []
    for rot in (np.eye(3), GENERIC_ROTATION):
        sc, _ = build(rot, **kw)
        outs.append(solve(sc, f32(x0 @ rot.T), f32(xl @ rot.T), u, caster=0))
    a, b = outs
    assert (a["converged"] == b["converged"]).mean() >= 0.98
    both = a["converged"] & b["converged"]
    assert (a["iterations"][both] == b["iterations"][both]).mean() >= 0.9


@pytest.mark.parametrize("case", ["mirror, light along +z", "slab, light along -z"])
def test_pole_directions_from_random_seeds(case, rng):
    """The same configurations walked from seeds all over the caster: successes as the float64
    reference's, solutions exact."""
    n = 96
    build, kw, p, x0, xl, exact = _pole_case(case, rng, n)
    sc, shapes = build(np.eye(3), **kw)
    # Over the caster's middle, where every seed ray that crosses the slab reaches its back pane
    # (a full-length chain, as the reference's trace requires).
    seeds = rng.uniform(0.25, 0.75, (n, 2))
    out = solve(sc, f32(x0), f32(xl), seeds, caster=0)
    x0, xl = f32(x0), f32(xl)
    ex = exact(x0, xl)
    r = ref.solve(shapes, x0, xl, seeds, 0, chain_length=ex.shape[1])
    assert out["converged"].mean() >= 0.85
    assert (out["converged"] == r["converged"]).mean() >= 0.95
    check_solutions(out, shapes, x0, xl, ex, False)


# ---------------------------------------------------------------------------------------------
# Half-vector degeneracy


def test_collinear_halfvector_is_singular(rng):
    """x0, the mirror point and the light on one line, the light behind the mirror: wi = -wo and
    the half vector wi + wo vanishes. Dyadic coordinates make the three points exactly collinear
    in float32 too. A half-vector walk started there reports SINGULAR at once (float32, float64
    and the reference alike); from anywhere else on the mirror it fails with a counted cause
    (there is no reflection path to the light behind the mirror), never with a NaN."""
    sc, shapes = ms.mirror_plane()
    n = 64
    p = np.c_[rng.integers(-24, 25, (n, 2)) / 16, np.zeros(n)]
    d = np.c_[rng.choice([-0.5, -0.25, 0.25, 0.5], (n, 2)), np.ones(n)]
    x0 = p + d * rng.choice([1.0, 1.5, 2.0, 3.0], (n, 1))
    xl = p - d * rng.choice([1.0, 1.5, 2.0, 3.0], (n, 1))
    assert (f32(x0) == x0).all() and (f32(xl) == xl).all()
    for fp64 in (False, True):
        out = solve(sc, x0, xl, p[:, None, :], fp64=fp64, constraint="halfvector")
        assert (out["failure"] == WALK_SINGULAR).all() and (out["iterations"] == 0).all(), np.bincount(out["failure"], minlength=len(CAUSES))
        for kind in ("halfvector", "angle"):
            out = solve(sc, x0, xl, rng.random((n, 2)), fp64=fp64, constraint=kind)
            assert not out["converged"].any()
    assert (ref.solve(shapes, x0, xl, p[:, None, :], 0, constraint="halfvector")["failure"] == ref.SINGULAR).all()


# ---------------------------------------------------------------------------------------------
# High-frequency normal maps and texel-boundary derivative jumps

NM_RES = 64
# Slope standard deviation 0.3 and a correlation length of 3 texels: slopes change by about
# their own size from one texel to the next.
NM_SLOPE_STD, NM_CORRELATION = 0.3, 3.0
# float32 kernel vs float64 reference: relative agreement of the constraint and its blocks
# (as tests/test_manifold_kernel.py); the map's derivatives are ~res * slope = 20 per unit uv.
NM_REL_TOL = 1e-4
# Two walks found the same solution when this close: distinct solutions on the map lie a good
# fraction of a texel (0.06 units) apart, one walk's threshold error is below 1e-5.
NM_SAME_SOLUTION = 1e-4


def _nm_plane():
    from causticl.normalmaps.convert import normals_to_slopes
    from causticl.normalmaps.procedural import gaussian_normalmap
    from causticl.scene.model import NormalMap

    normals = gaussian_normalmap(NM_SLOPE_STD, NM_CORRELATION, NM_RES, tileable=True, seed=11)
    slopes = normals_to_slopes(normals).astype(np.float32).astype(np.float64)  # as the device stores them
    c, ax, ay = np.zeros(3), np.array([2.0, 0, 0]), np.array([0, 2.0, 0])
    mat = ms.conductor()
    mat.normalmap = NormalMap(data=normals, tiles=1.0)
    sc = ms.build([ms.rectangle(c, ax, ay, mat)], [mat])
    return sc, [ref.NormalMappedRectangle(c, ax, ay, ref.Conductor(ms.AU_ETA, ms.AU_K), slopes)]


def _ref_constraint(shape, x0, xl, q):
    v = shape.vertex(q, wi=unit(x0 - q))
    C, blocks, _ = ref.constraint([v], x0, xl, "angle")
    return C[0], blocks["B"][0]


def assert_true_solution(shape, x0, xl, q, threshold):
    """The reference's constraint at a returned vertex q is below the walk's threshold, up to
    what moving q by its float32 rounding (and the float32 resolution) changes it by."""
    v = shape.vertex(q, wi=unit(x0 - q))
    C, blocks, _ = ref.constraint([v], x0, xl, "angle")
    dP = np.array([v["dp_du"], v["dp_dv"]])
    per_length = np.linalg.norm(blocks["B"][0] @ np.linalg.pinv(dP.T), 2)  # |dC/dp|
    move = (RESOLUTION_ULPS + np.sqrt(3.0)) * F32_EPS * np.abs(q).max()
    assert np.linalg.norm(C[0]) < NONLINEAR_FACTOR * threshold + per_length * move


def _plane_point(uv):
    return np.c_[(uv * 2.0 - 1.0) * 2.0, np.zeros(len(uv))]


def test_normalmap_constraint_at_texel_boundaries(rng):
    """The kernel's constraint and Jacobian on a high-frequency map against the reference: inside
    texel cells, and on the cell boundaries (texel centres, where the bilinear derivative jumps),
    where C is continuous and B is one of its two one-sided values."""
    sc, shapes = _nm_plane()
    n = 128
    x0 = f32(np.c_[rng.uniform(-1, 1, n), rng.uniform(-1, 1, n), rng.uniform(1, 3, n)])
    xl = f32(np.c_[rng.uniform(-1, 1, n), rng.uniform(-1, 1, n), rng.uniform(1, 3, n)])
    cell = rng.integers(1, NM_RES - 2, (n, 2)) + 0.5  # texel-centre lines: the cell boundaries
    inside = f32(_plane_point((cell + rng.uniform(0.2, 0.8, (n, 2))) / NM_RES))
    on_u = f32(_plane_point(np.c_[cell[:, 0], cell[:, 1] + rng.uniform(0.2, 0.8, n)] / NM_RES))
    for pts, boundary in ((inside, False), (on_u, True)):
        out = manifold.evaluate(sc, x0, xl, pts[:, None, :])
        assert (out["error"] == 0).all()
        C, B = out["C"][:, 0], out["B"][:, 0]
        assert np.isfinite(C).all() and np.isfinite(B).all()
        for i in range(n):
            Cr, Br = _ref_constraint(shapes[0], x0[i], xl[i], pts[i])
            scale = max(np.abs(Br).max(), 1e-3)
            assert np.abs(C[i] - Cr).max() < NM_REL_TOL * max(np.abs(Cr).max(), 1.0)
            if not boundary:
                assert np.abs(B[i] - Br).max() < NM_REL_TOL * scale
                continue
            # one-sided blocks, a millionth of a texel to either side of the boundary in u
            du = np.array([2.0 * 2.0 / NM_RES * 1e-6, 0.0, 0.0])
            sides = [_ref_constraint(shapes[0], x0[i], xl[i], pts[i] + s * du)[1] for s in (-1.0, 1.0)]
            assert min(np.abs(B[i] - Bs).max() for Bs in sides) < NM_REL_TOL * scale
            assert np.abs(sides[0] - sides[1]).max() > 100 * NM_REL_TOL * scale  # the jump is real


@pytest.mark.parametrize("twostage", [pytest.param(False, marks=pytest.mark.slow), pytest.param(True, marks=pytest.mark.slow)])
def test_normalmap_walks(twostage, rng):
    """Walks on the high-frequency map, from random seeds and from seeds on texel boundaries:
    each converges to a true solution (by the reference's constraint) or fails with a counted
    cause; success rates as the reference's; where float32 and float64 walks from one seed both
    converge, mostly to the same solution."""
    sc, shapes = _nm_plane()
    n = 192
    x0 = f32(np.c_[rng.uniform(-1, 1, n), rng.uniform(-1, 1, n), rng.uniform(1, 3, n)])
    xl = f32(np.c_[rng.uniform(-1, 1, n), rng.uniform(-1, 1, n), rng.uniform(1, 3, n)])
    seeds = rng.random((n, 2))
    on_boundaries = f32(_plane_point((rng.integers(1, NM_RES - 2, (n, 2)) + 0.5) / NM_RES))[:, None, :]
    for init in (seeds, on_boundaries):
        out32 = solve(sc, x0, xl, init, twostage=twostage)
        # The float64 walk evaluates the map in float32 (kernels/normalmap.h), which floors its
        # residual near 1e-7: 1e-6 is the tightest threshold it reaches reliably.
        out64 = solve(sc, x0, xl, init, fp64=True, twostage=twostage, threshold=1e-6)
        for out, thr in ((out32, THRESHOLD), (out64, 1e-6)):
            for i in np.flatnonzero(out["converged"]):
                assert_true_solution(shapes[0], x0[i], xl[i], out["vertices"][i, 0], thr)
        both = out32["converged"] & out64["converged"]
        assert both.sum() >= 10
        same = np.linalg.norm(out32["vertices"][both, 0] - out64["vertices"][both, 0], axis=1) < NM_SAME_SOLUTION
        assert same.mean() >= 0.8
        if not twostage:
            r = ref.solve(shapes, x0, xl, init, 0)
            p32, pr = out32["converged"].mean(), r["converged"].mean()
            assert abs(p32 - pr) < 4 * np.sqrt(pr * (1 - pr) / n) + 1 / n, (p32, pr)


# ---------------------------------------------------------------------------------------------
# Degenerate and sliver triangles on a caster mesh

# Strips of the 4 x 4 mirror in z = 0, split at these x; the strips 1e-3, 1e-5 and 1e-6 wide
# make needle triangles (aspect down to 2.5e-7; 1e-6 is 8 float32 ulps at x = 0.5).
SLIVER_XS = [-2.0, -1.0, -1.0 + 1e-3, 0.0, 1e-5, 0.5, 0.5 + 1e-6, 2.0]
SLIVER_STARTS = [-1.0 + 5e-4, 5e-6, 0.5 + 5e-7]  # the middles of the three needle strips

SLIVER_TOML = """version = 1
name = "slivers"
[camera]
origin = [0, 0, 10]
target = [0, 0, 0]
up = [0, 1, 0]
[film]
width = 8
height = 8
[materials.gold]
kind = "conductor"
material = "Au"
[[shapes]]
kind = "mesh"
name = "mirror"
filename = "slivers.obj"
material = "gold"
caustic_caster_single = true
{transform}
[[emitters]]
kind = "point"
position = [0, 0, 20]
intensity = 1
"""


def _sliver_obj(with_uv):
    verts = [(x, y, 0.0) for x in SLIVER_XS for y in (-2.0, 2.0)]
    faces = []
    for i in range(len(SLIVER_XS) - 1):
        a, b, c, d = 2 * i, 2 * i + 1, 2 * i + 2, 2 * i + 3
        faces += [(a, c, d), (a, d, b)]
    # zero area: a repeated corner, and three collinear corners along the edge y = -2
    faces += [(0, 0, 3), (0, 4, 8)]
    lines = [f"v {x!r} {y!r} {z!r}" for x, y, z in verts]
    if with_uv:
        lines += [f"vt {(x + 2) / 4!r} {(y + 2) / 4!r}" for x, y, _ in verts]
    lines += ["f " + " ".join(f"{i + 1}/{i + 1}" if with_uv else f"{i + 1}" for i in f) for f in faces]
    return "\n".join(lines) + "\n"


def _sliver_scene(tmp_path, with_uv, rotated=False):
    from causticl.scene import load_scene

    (tmp_path / "slivers.obj").write_text(_sliver_obj(with_uv))
    transform = f"transform = [{{ rotate = {GENERIC_AXIS}, angle = {GENERIC_ANGLE} }}]" if rotated else ""
    (tmp_path / "slivers.toml").write_text(SLIVER_TOML.format(transform=transform))
    return load_scene(tmp_path / "slivers.toml")


@pytest.mark.parametrize("with_uv", [pytest.param(False, marks=pytest.mark.slow), True])
def test_sliver_triangles(with_uv, tmp_path, rng):
    """A mirror mesh of needle triangles plus two zero-area ones: loading drops the zero-area
    triangles with a warning; walks started anywhere, and on the needles themselves, cross the
    needles and converge to the mirror's exact reflection point (float32 and float64), or fail
    with a counted cause. Without texture coordinates every triangle has its own default (u, v)
    with dp/du and dp/dv along its edges, nearly parallel on a needle."""
    sc = _sliver_scene(tmp_path, with_uv)
    assert any("dropped 2 zero-area triangles" in w for w in sc.warnings), sc.warnings
    assert len(sc.shapes[0].faces) == 2 * (len(SLIVER_XS) - 1)
    shape = ref.Rectangle(np.zeros(3), np.array([2.0, 0, 0]), np.array([0, 2.0, 0]), ref.Conductor(ms.AU_ETA, ms.AU_K))
    n = 128
    x0 = f32(np.c_[rng.uniform(-1, 1, n), rng.uniform(-1, 1, n), rng.uniform(1, 3, n)])
    xl = f32(np.c_[rng.uniform(-1, 1, n), rng.uniform(-1, 1, n), rng.uniform(1, 3, n)])
    exact = np.array([ref.mirror_point_plane(a, b, np.zeros(3), np.array([0, 0, 1.0])) for a, b in zip(x0, xl)])
    on_needles = f32(np.c_[rng.choice(SLIVER_STARTS, n), rng.uniform(-1.9, 1.9, n), np.zeros(n)])[:, None, :]
    for init in (rng.random((n, 2)), on_needles):
        for fp64 in (False, True):
            out = solve(sc, x0, xl, init, fp64=fp64)
            assert out["converged"].mean() >= 0.95, np.bincount(out["failure"], minlength=len(CAUSES))
            check_solutions(out, [shape], x0, xl, exact, fp64)


def test_sliver_triangles_rotated(tmp_path, rng):
    """The same mesh turned off the axes: float32 vertices no longer lie in one plane, and a
    needle 8 ulps wide gets a normal tilted by rounding. Walks still end finite, converged or
    with a counted cause, and the float32 and float64 walks from one seed agree wherever both
    converge off the two narrowest needles."""
    sc = _sliver_scene(tmp_path, False, rotated=True)
    rot = GENERIC_ROTATION
    n = 128
    x0 = f32(np.c_[rng.uniform(-1, 1, n), rng.uniform(-1, 1, n), rng.uniform(1, 3, n)] @ rot.T)
    xl = f32(np.c_[rng.uniform(-1, 1, n), rng.uniform(-1, 1, n), rng.uniform(1, 3, n)] @ rot.T)
    init = rng.random((n, 2))
    out32 = solve(sc, x0, xl, init)
    out64 = solve(sc, x0, xl, init, fp64=True)
    assert out32["converged"].mean() >= 0.9 and out64["converged"].mean() >= 0.9
    local = out32["vertices"][:, 0] @ rot  # back in the mesh's own frame: x says which strip
    near_narrowest = (np.abs(local[:, 0] - SLIVER_XS[4] / 2) < 1e-4) | (np.abs(local[:, 0] - SLIVER_XS[5]) < 1e-4)
    wide = ~near_narrowest
    both = out32["converged"] & out64["converged"] & wide
    assert both.sum() > n // 2
    shape = ref.Rectangle(np.zeros(3), rot @ [2.0, 0, 0], rot @ [0, 2.0, 0], ref.Conductor(ms.AU_ETA, ms.AU_K))
    out32 = {k: v[both] for k, v in out32.items()}
    check_solutions(out32, [shape], x0[both], xl[both], out64["vertices"][both, :1], fp64=False)


# ---------------------------------------------------------------------------------------------
# Rendered images: translated and scaled scenes, tiny and point lights

RENDER_W, RENDER_H = 32, 24
RENDER_RUNS = 6
RENDER_SPP = 8


def _renders(scene, method, seed0, runs=RENDER_RUNS, spp=RENDER_SPP, layer=False):
    from causticl.rendering.engine import render

    out = [render(scene, method=method, spp=spp, seed=seed0 + k, progress=False, caustics_layer=layer) for k in range(runs)]
    for r in out:
        assert r.stats["nonfinite_samples"] == 0
        assert np.isfinite(r.image).all() and (not layer or np.isfinite(r.caustic).all())
        st = r.stats["manifold"]
        # every walk ends in a success or a counted cause (occlusion is counted after a success)
        failures = {k: v for k, v in st["failures"].items() if k != "occluded"}
        assert st["walks"] == st["successes"] + sum(failures.values()) > 0, st
        assert set(st["failures"]) <= set(CAUSES[1:])
    return out


def _assert_images_agree(a_runs, b_runs):
    """Block z-test of two sets of independent renders, each within its own noise."""
    from mitsuba_oracle import agreement

    a = agreement([x.astype(np.float64) for x in a_runs], [x.astype(np.float64) for x in b_runs], block=4)
    assert a["max_abs_z"] < a["threshold"], a
    assert abs(a["mean_a"] - a["mean_b"]) < 4 * a["mean_se"], a


def transform_scene(scene, scale, offset):
    """The whole scene under x -> scale x + offset: shapes, lights, camera (its clip planes with
    it). Area-light radiance is unchanged by a uniform scaling, so is the image; a point light's
    intensity grows with scale^2 to keep its irradiance."""
    import copy

    sc = copy.deepcopy(scene)
    t = np.asarray(offset, float) * np.ones(3)
    M = np.diag([scale, scale, scale, 1.0])
    M[:3, 3] = t
    for s in sc.shapes:
        s.to_world = M @ s.to_world
        if s.kind == "sphere":
            s.center, s.radius = scale * np.asarray(s.center) + t, s.radius * scale
        elif s.kind == "cylinder":
            s.p0, s.p1, s.radius = scale * np.asarray(s.p0) + t, scale * np.asarray(s.p1) + t, s.radius * scale
        elif s.kind == "mesh":
            s.vertices = scale * np.asarray(s.vertices) + t
    for e in sc.emitters:
        if e.kind == "point":
            e.position, e.intensity = scale * np.asarray(e.position) + t, e.intensity * scale**2
    cam = sc.camera
    cam.to_world = cam.to_world.copy()
    cam.to_world[:3, 3] = scale * cam.to_world[:3, 3] + t
    cam.near_clip, cam.far_clip = cam.near_clip * scale, cam.far_clip * scale
    return sc


def _ring_scene():
    from conftest import REPO

    from causticl.scene import load_scene

    sc = load_scene(REPO / "scenes" / "gold-ring.xml", width=RENDER_W, height=RENDER_H)
    sc.sms.trials = 4
    return sc


@pytest.mark.slow
@pytest.mark.parametrize("scale, offset", [(1e-3, 0.0), (1e3, 0.0), (1.0, 1e3)])
def test_transformed_scene_image(scale, offset):
    """gold-ring.xml (the ring's caustic by biased SMS, the rest by path tracing) scaled by 1e-3
    and 1e3 and moved 1e3 away from the origin: the image is the untransformed one, within the
    noise of both."""
    base = _ring_scene()
    a = _renders(base, "sms", 100)
    b = _renders(transform_scene(base, scale, offset), "sms", 200)
    assert sum(r.stats["manifold"]["successes"] for r in b) > 0.9 * sum(r.stats["manifold"]["successes"] for r in a)
    _assert_images_agree([r.image for r in a], [r.image for r in b])


def test_translated_scene_image_and_caustic_layer():
    """The same scene 1e4 from the origin, where float32 positions are 1e-3 apart: the image, and
    its caustic (the SMS layer) alone, are the untransformed ones within noise. (The far floor
    once went dark here: shadow rays aimed along the unoffset direction hit the light itself.)"""
    base = _ring_scene()
    a = _renders(base, "sms", 300, layer=True)
    b = _renders(transform_scene(base, 1.0, 1e4), "sms", 400, layer=True)
    assert sum(r.stats["manifold"]["successes"] for r in b) > 0.9 * sum(r.stats["manifold"]["successes"] for r in a)
    _assert_images_agree([r.image for r in a], [r.image for r in b])
    _assert_images_agree([r.caustic for r in a], [r.caustic for r in b])


def _transformed_shapes(scale, offset):
    """The ring (one vertex, a cylinder) and the slab (two vertices, planes) as causticl scenes
    under x -> scale x + offset, with the float64 reference shapes of the untransformed ones."""
    ring, ring_ref = ms.ring()
    slab, slab_ref = ms.slab()
    return [(transform_scene(ring, scale, offset), ring_ref, 1), (transform_scene(slab, scale, offset), slab_ref, 2)]


def _ring_and_slab_configs(rng, n):
    ang, rad = rng.uniform(0, 2 * np.pi, n), rng.uniform(0, 7, n)
    ring = (np.c_[rad * np.cos(ang), np.zeros(n), rad * np.sin(ang)], np.tile([-11.982, 10, 8.05], (n, 1)) + rng.normal(size=(n, 3)))
    slab = (np.c_[rng.uniform(-1, 1, n), rng.uniform(-1, 1, n), rng.uniform(1, 3, n)], np.c_[rng.uniform(-2, 2, n), rng.uniform(-2, 2, n), rng.uniform(-4, -2, n)])
    return [ring, slab]


@pytest.mark.parametrize("scale, offset", [(1.0, 1e4), (1e-3, 0.0), (1e3, 0.0)])
def test_transformed_scene_walks(scale, offset, rng):
    """manifold.solve on the ring and the slab, transformed as a whole, from the same seeds as
    the untransformed scenes: the same walks succeed (up to the few whose float32 path differs),
    and their solutions, transformed back, agree within the threshold's displacement and the
    float32 resolution of the transformed coordinates."""
    n = 128
    base = _transformed_shapes(1.0, 0.0)
    moved = _transformed_shapes(scale, offset)
    for (sc0, shapes, k), (sc1, _, _), (x0, xl) in zip(base, moved, _ring_and_slab_configs(rng, n)):
        seeds = rng.random((n, 2))
        a = solve(sc0, f32(x0), f32(xl), seeds, caster=0)
        b = solve(sc1, f32(scale * x0 + offset), f32(scale * xl + offset), seeds, caster=0)
        assert a["converged"].mean() > 0.5
        assert (a["converged"] == b["converged"]).mean() >= 0.9
        assert abs(a["converged"].mean() - b["converged"].mean()) < 0.05
        both = a["converged"] & b["converged"]
        # A seed ray that grazes the back pane's edge may keep it in one scene and not the other.
        same_length = a["chain_length"] == b["chain_length"]
        assert same_length[both].mean() >= 0.95
        both &= same_length
        back = (b["vertices"] - offset) / scale
        for length in range(1, k + 1):  # slab seeds that leave the back pane walk one vertex
            sel = both & (a["chain_length"] == length)
            exact = a["vertices"][sel, :length]
            err = np.linalg.norm(back[sel, :length] - exact, axis=2).max(axis=1)
            disp = threshold_displacement(shapes[:length], f32(x0)[sel], f32(xl)[sel], exact, THRESHOLD)
            # Float32 at the transformed coordinates: each walk's resolution, the inputs' and
            # the outputs' rounding (about 1 ulp each), counted for both walks.
            coords = np.abs(exact).max(axis=(1, 2)) + abs(offset) / scale
            tol = 2 * NONLINEAR_FACTOR * disp + 2 * (RESOLUTION_ULPS + 2) * F32_EPS * coords
            assert (err <= tol).all(), np.max(err / tol)


# A gold mirror standing on a diffuse floor, lit by a point light or a tiny square light: the
# caustic is the light's mirror image seen through the mirror, in closed form (image source).
MIRROR_CENTER, MIRROR_AX, MIRROR_AY = np.array([-6.0, 2.0, 0.0]), np.array([0, 1.5, 0.0]), np.array([0, 0, 2.0])  # normal +x
FLOOR_ALBEDO = 0.5
LIGHT_POS = np.array([-2.0, 4.0, 0.0])
LIGHT_INTENSITY = 50.0  # W/sr (the tiny light: radiance x area, along its normal)
SCENE_SIZE = 20.0  # the floor's side
TINY_LIGHT_SIDE = 1e-4 * SCENE_SIZE


def _mirror_caustic_scene(light):
    from causticl.scene.model import Camera, Emitter, Material, Shape, Texture

    floor = Shape(kind="rectangle", material=1, to_world=T.compose([T.scale(SCENE_SIZE / 2), T.rotate([1, 0, 0], -90)]), receiver=True, caster=False)
    mirror = ms.rectangle(MIRROR_CENTER, MIRROR_AX, MIRROR_AY, ms.conductor())
    sc = ms.build([mirror, floor], [ms.conductor(), Material(kind="diffuse", reflectance=Texture(value=np.full(3, FLOOR_ALBEDO)))])
    if light == "point":
        sc.emitters = [Emitter(kind="point", position=LIGHT_POS, intensity=np.full(3, LIGHT_INTENSITY), caustic=True)]
    else:
        h = TINY_LIGHT_SIDE / 2
        m = np.eye(4)
        m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = [0, h, 0], [0, 0, -h], [-1.0, 0, 0], LIGHT_POS  # facing the mirror (-x)
        sc.materials.append(Material(kind="diffuse", reflectance=Texture(value=np.zeros(3))))
        sc.shapes.append(Shape(kind="rectangle", material=2, to_world=m, emitter=0, caster=False, receiver=False))
        sc.emitters = [Emitter(kind="area", radiance=np.full(3, LIGHT_INTENSITY / TINY_LIGHT_SIDE**2), shape=2, caustic=True)]
    sc.camera = Camera(to_world=T.lookat([2.0, 20.0, 0.0], [2.0, 0.0, 0.0], [0, 0, -1.0]), fov=36.0, fov_axis="x", width=RENDER_W, height=RENDER_H, rfilter="box")
    sc.render.max_depth = 4
    return sc


def _analytic_caustic(sc, light, sub=8):
    """Expected caustic layer: per pixel, the average over a sub x sub grid of the floor's
    radiance albedo / pi * E, E = I F(cos_i) cos_x / |x - x_l'|^2 through the mirror's aperture
    (x_l' the light's mirror image)."""
    from causticl.upload import scenegpu

    cam = scenegpu._camera_array(sc)[0]
    fwd, right, up, org = (np.asarray(cam[k][:3], float) for k in ("forward", "right", "up", "origin"))
    n_m = unit(np.cross(MIRROR_AX, MIRROR_AY))
    image_src = LIGHT_POS - 2 * n_m * (n_m @ (LIGHT_POS - MIRROR_CENTER))
    img = np.zeros((sc.height, sc.width, 3))
    f = (np.arange(sub) + 0.5) / sub
    for py in range(sc.height):
        for px in range(sc.width):
            fx, fy = ((px + f[None, :]) / sc.width).repeat(sub, 0).ravel(), ((py + f[:, None]) / sc.height).repeat(sub, 1).ravel()
            d = fwd + right * (2 * fx - 1)[:, None] + up * (1 - 2 * fy)[:, None]
            x = org + d * (-org[1] / d[:, 1])[:, None]  # the floor y = 0
            to_img = image_src - x
            dist = np.linalg.norm(to_img, axis=1)
            t = (n_m @ MIRROR_CENTER - x @ n_m) / (to_img @ n_m)  # crossing of the mirror plane
            q = x + t[:, None] * to_img - MIRROR_CENTER
            inside = (np.abs(q @ MIRROR_AX) <= MIRROR_AX @ MIRROR_AX) & (np.abs(q @ MIRROR_AY) <= MIRROR_AY @ MIRROR_AY) & (t > 0) & (t < 1)
            cos_x = to_img[:, 1] / dist
            cos_i = np.abs(to_img @ n_m) / dist
            intensity = np.full(len(x), LIGHT_INTENSITY)
            if light == "tiny":  # the square's intensity toward the mirror point, cos-weighted
                mpt = x + t[:, None] * to_img
                intensity = intensity * np.maximum((mpt - LIGHT_POS) @ np.array([-1.0, 0, 0]), 0) / np.linalg.norm(mpt - LIGHT_POS, axis=1)
            F = np.array([ref.fresnel_conductor(c, ms.AU_ETA, ms.AU_K) for c in cos_i])
            E = (intensity * inside * cos_x / dist**2)[:, None] * F
            img[py, px] = FLOOR_ALBEDO / np.pi * E.mean(0)
    return img


@pytest.mark.parametrize("light", [pytest.param("point", marks=pytest.mark.slow), pytest.param("tiny", marks=pytest.mark.slow)])
def test_point_and_tiny_light_caustic(light):
    """Unbiased SMS of the mirror's caustic from a point light and from a square light 1e-4 of
    the scene across: finite, present, and equal to the closed form within its noise (path
    tracing cannot sample either light through the mirror)."""
    sc = _mirror_caustic_scene(light)
    runs = _renders(sc, "sms-unbiased", 500, runs=4, layer=True)
    expected = _analytic_caustic(sc, light)
    from mitsuba_oracle import block_means
    from scipy import stats

    A = np.stack([block_means(r.caustic.astype(np.float64), 4) for r in runs])
    e = block_means(expected, 4)
    m, se = A.mean(0), A.std(0, ddof=1) / np.sqrt(len(runs))
    lit = e > 0.05 * e.max()
    assert lit.mean() > 0.2  # the caustic covers a good part of the view
    z = (m - e) / np.maximum(se, 1e-12)
    threshold = stats.t.ppf(1 - 1e-3 / (2 * z.size), len(runs) - 1)
    assert np.abs(z).max() < threshold, (np.abs(z).max(), threshold)
    assert abs(m.mean() - e.mean()) < 4 * np.sqrt((se**2).sum()) / se.size + 1e-3 * e.mean()
