"""Validation of the float64 manifold-walk reference (tests/manifold_ref.py).

Every expected value is computed independently of the code under test: central finite
differences, closed-form or bisection solutions of the optics, Mitsuba 3 (scalar_rgb) for the
Fresnel terms, and an energy-conservation (light tracing) form of the irradiance.
"""

import math

import manifold_ref as mr
import mitsuba as mi
import numpy as np
import pytest

from causticl.scene import transform as tf

mi.set_variant("scalar_rgb")

# Central-difference step in uv units: truncation ~ h^2 and round-off ~ 1e-16 / h stay < 1e-9.
FD_H = 1e-6
# Allowed |analytic - finite difference| relative to the block's largest entry.
FD_RTOL = 2e-6
# Converged vertices must match closed forms to this fraction of the scene scale.
POSITION_RTOL = 1e-9
# Newton threshold for closed-form comparisons: far below POSITION_RTOL after one more step.
TIGHT = 1e-12

AU = mr.Conductor(eta=(0.14303597807884216, 0.3753070831298828, 1.4420453310012817),
                  k=(3.982996940612793, 2.38555645942688, 1.6033592224121094))
AU2 = mr.Conductor(eta=AU.eta, k=AU.k, twosided=True)
GLASS = mr.Dielectric(1.5, 1.0)


def unit(v):
    return v / np.linalg.norm(v)


def ring_cylinder():
    T = tf.rotate([0, 1, 0], 140) @ tf.rotate([1, 0, 0], -90) @ tf.scale([10, 10, 4])
    return mr.Cylinder.from_to_world(T, AU2)


def random_slopes(rng, res=8):
    return rng.normal(0.0, 0.25, size=(res, res, 2))


def interior_uv(rng, res, tiles=1.0):
    """A uv whose +-FD_H neighbourhood stays inside one bilinear cell (no kink, no clamp)."""
    cell = rng.integers(0, res - 1, size=2)
    frac = rng.uniform(0.1, 0.9, size=2)
    return (cell + 0.5 + frac) / (res * tiles)


# ---------------------------------------------------------------------------------------------
# Shapes


def shape_zoo(rng):
    nm = mr.NormalMappedRectangle([0.3, -0.2, 0.1], [1.5, 0.2, 0.0], [0.1, -0.3, 1.2], AU, random_slopes(rng))
    return [
        mr.Rectangle.from_to_world(tf.translate([1, 2, 3]) @ tf.rotate([1, 2, 0.5], 33) @ tf.scale([2, 3, 1]), AU),
        mr.Sphere([0.5, -1.0, 2.0], 1.7, GLASS, axes=tf.rotate([0.3, 1, 0.2], 50)[:3, :3].T),
        mr.Cylinder([1.0, 0.0, -1.0], [0.2, 1.0, 0.3], 2.5, 0.8, AU, ex=[1.0, 0.0, 0.0]),
        ring_cylinder(),
        nm,
    ]


def shape_uvs(shape, rng, count=4):
    if isinstance(shape, mr.NormalMappedRectangle):
        return [interior_uv(rng, shape.slopes.shape[0]) for _ in range(count)]
    return [rng.uniform(0.15, 0.85, size=2) for _ in range(count)]


def fd_field(shape, uv, key, h=FD_H):
    out = []
    for k in range(2):
        e = np.zeros(2)
        e[k] = h
        a = shape.vertex(shape.point(*(uv + e)))[key]
        b = shape.vertex(shape.point(*(uv - e)))[key]
        out.append((a - b) / (2 * h))
    return out


def test_uv_roundtrip_and_position_derivatives(rng):
    for shape in shape_zoo(rng):
        for uv in shape_uvs(shape, rng):
            v = shape.vertex(shape.point(*uv))
            np.testing.assert_allclose(v["uv"], uv, atol=1e-12)
            du, dv = fd_field(shape, uv, "p")
            scale = np.linalg.norm(v["dp_du"]) + np.linalg.norm(v["dp_dv"])
            np.testing.assert_allclose(v["dp_du"], du, atol=1e-7 * scale)
            np.testing.assert_allclose(v["dp_dv"], dv, atol=1e-7 * scale)
            assert abs(v["n"] @ v["dp_du"]) < 1e-9 * scale or isinstance(shape, mr.NormalMappedRectangle)


def test_normals_and_frames(rng):
    for shape in shape_zoo(rng):
        for uv in shape_uvs(shape, rng):
            v = shape.vertex(shape.point(*uv))
            F = np.array([v["s"], v["t"], v["n"]])
            np.testing.assert_allclose(F @ F.T, np.eye(3), atol=1e-12)
            assert np.linalg.det(F) > 0
            dn = fd_field(shape, uv, "n")
            ds = fd_field(shape, uv, "s")
            dt = fd_field(shape, uv, "t")
            # The frame derivative ignores second derivatives of p: add that term back
            # from a finite difference of dp_du before comparing with the exact derivative of s.
            ddp = fd_field(shape, uv, "dp_du")
            s_raw = np.linalg.norm(v["dp_du"] - v["n"] * (v["n"] @ v["dp_du"]))
            for k, key in enumerate(("du", "dv")):
                np.testing.assert_allclose(v["dn_" + key], dn[k], atol=1e-6)
                x = ddp[k] - v["n"] * (v["n"] @ ddp[k])
                corr = (x - v["s"] * (v["s"] @ x)) / s_raw
                np.testing.assert_allclose(v["ds_" + key] + corr, ds[k], atol=1e-6)
                np.testing.assert_allclose(v["dt_" + key] + np.cross(v["n"], corr), dt[k], atol=1e-6)


def test_plane_frames_need_no_correction(rng):
    # Planar parameterizations have constant dp_du: the reference frame derivative is exact.
    zoo = shape_zoo(rng)
    for shape in (zoo[0], zoo[4]):
        for uv in shape_uvs(shape, rng):
            v = shape.vertex(shape.point(*uv))
            ds = fd_field(shape, uv, "s")
            for k, key in enumerate(("du", "dv")):
                np.testing.assert_allclose(v["ds_" + key], ds[k], atol=1e-6)


def test_intersections_hit_the_surface(rng):
    for shape in shape_zoo(rng):
        lo, hi = shape.bounds()
        centre = 0.5 * (lo + hi)
        for uv in shape_uvs(shape, rng, 6):
            p = shape.point(*uv)
            o = centre + unit(rng.normal(size=3)) * 3 * np.linalg.norm(hi - lo)
            d = unit(p - o)
            t = shape.intersect(o, d)
            assert np.isfinite(t) and t <= np.linalg.norm(p - o) * (1 + 1e-12)
            hit = o + t * d
            np.testing.assert_allclose(shape.vertex(hit)["p"], hit, atol=1e-9)
            assert lo.min() - 1e-9 <= hit.min() and hit.max() <= hi.max() + 1e-9
            # Batched rays agree with the single ones.
            tb = shape.intersect(np.array([o, o]), np.array([d, -d]))
            assert tb[0] == t


def test_samples_lie_on_the_shape_and_cover_it(rng):
    u = rng.random((4000, 2))
    cyl = ring_cylinder()
    p = cyl.sample(u[:, 0], u[:, 1])
    np.testing.assert_allclose(np.hypot(p[:, 0], p[:, 2]), 10.0, rtol=1e-12)
    assert p[:, 1].min() >= 0 and p[:, 1].max() <= 4
    sph = mr.Sphere([1, 2, 3], 2.0, GLASS)
    q = (sph.sample(u[:, 0], u[:, 1]) - sph.c) / 2.0
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, rtol=1e-12)
    # Uniform on the sphere: every coordinate has mean 0 and second moment 1/3 (4000 samples:
    # standard errors 0.009 and 0.0047, tolerances at about 5 sigma).
    assert np.all(np.abs(q.mean(0)) < 0.05) and np.all(np.abs((q**2).mean(0) - 1 / 3) < 0.025)


def test_ring_cylinder_axes_from_the_xml_transforms():
    cyl = ring_cylinder()
    np.testing.assert_allclose(cyl.ex, [-0.766044443, 0, -0.642787610], atol=1e-9)
    np.testing.assert_allclose(cyl.ez, [0, 1, 0], atol=1e-15)
    assert cyl.r == pytest.approx(10) and cyl.L == pytest.approx(4)
    np.testing.assert_allclose(cyl.point(0.0, 0.0), 10 * cyl.ex, atol=1e-12)


def test_slope_lookup_matches_explicit_bilinear(rng):
    slopes = random_slopes(rng, 4)
    for _ in range(20):
        uv = rng.uniform(0.0, 1.0, size=2)
        x, y = uv * 4 - 0.5
        xc, yc = np.clip(x, 0, 3), np.clip(y, 0, 3)

        def tex(i, j):
            return slopes[min(max(j, 0), 3), min(max(i, 0), 3)]

        i0, j0 = int(min(math.floor(xc), 2)), int(min(math.floor(yc), 2))
        fx, fy = xc - i0, yc - j0
        expect = ((1 - fx) * (1 - fy) * tex(i0, j0) + fx * (1 - fy) * tex(i0 + 1, j0)
                  + (1 - fx) * fy * tex(i0, j0 + 1) + fx * fy * tex(i0 + 1, j0 + 1))
        value, _, _ = mr.slope_lookup(slopes, uv)
        np.testing.assert_allclose(value, expect, atol=1e-14)
    # Tiling repeats the map; in the clamped border band the derivative vanishes.
    np.testing.assert_allclose(mr.slope_lookup(slopes, [0.3, 0.6], 2.0)[0], mr.slope_lookup(slopes, [0.8, 0.1], 2.0)[0])
    assert np.all(mr.slope_lookup(slopes, [0.05, 0.5])[1] == 0)


def test_normal_map_normal_is_the_map_normal_in_the_base_frame(rng):
    slopes = random_slopes(rng)
    shape = mr.NormalMappedRectangle([0, 0, 0], [2, 0, 0], [0, 3, 0], AU, slopes, tiles=1.0)
    uv = interior_uv(rng, 8)
    v = shape.vertex(shape.point(*uv))
    sx, sy = mr.slope_lookup(slopes, uv)[0]
    np.testing.assert_allclose(v["n"], unit(np.array([-sx, -sy, 1.0])), atol=1e-14)
    shape2 = mr.NormalMappedRectangle([0, 0, 0], [2, 0, 0], [0, 3, 0], AU, slopes, tiles=2.0)
    uv2 = interior_uv(rng, 8, tiles=2.0)
    dn = fd_field(shape2, uv2, "n")
    v2 = shape2.vertex(shape2.point(*uv2))
    np.testing.assert_allclose(v2["dn_du"], dn[0], atol=1e-6)
    np.testing.assert_allclose(v2["dn_dv"], dn[1], atol=1e-6)


def test_twosided_flip_follows_the_incoming_side():
    cyl = ring_cylinder()
    p = cyl.point(0.3, 0.5)
    outward = unit(np.array([p[0], 0, p[2]]))
    v_in = cyl.vertex(p, wi=-outward)
    v_out = cyl.vertex(p, wi=outward)
    np.testing.assert_allclose(v_in["n"], -outward, atol=1e-12)
    np.testing.assert_allclose(v_out["n"], outward, atol=1e-12)
    np.testing.assert_allclose(v_in["dn_du"], -v_out["dn_du"], atol=1e-12)
    np.testing.assert_allclose(v_in["gn"], v_in["n"], atol=1e-12)
    np.testing.assert_allclose(v_in["s"], v_out["s"], atol=1e-12)


# ---------------------------------------------------------------------------------------------
# Scattering


def snell_direction(w, n, n_w_side, n_other_side):
    """Independent Snell's law: keep the tangential momentum, flip to the other side."""
    c = w @ n
    tang = -(w - c * n) * (n_w_side / n_other_side)
    st2 = tang @ tang
    if st2 > 1:
        return None
    return tang - np.sign(c) * n * math.sqrt(1 - st2)


def test_refract_is_snell_from_both_sides(rng):
    for _ in range(50):
        n = unit(rng.normal(size=3))
        w = unit(rng.normal(size=3))
        outside = w @ n >= 0
        expect = snell_direction(w, n, 1.0 if outside else 1.5, 1.5 if outside else 1.0)
        got = mr.refract(w, n, 1.5)
        if expect is None:
            assert got is None
        else:
            np.testing.assert_allclose(got, expect, atol=1e-13)


def test_scatter_derivatives_match_finite_differences(rng):
    for material in (AU, GLASS):
        for _ in range(30):
            w = unit(rng.normal(size=3))
            m = unit(rng.normal(size=3))
            if mr.scatter(w, m, material) is None or abs(w @ m) < 0.2:
                continue
            if material.is_dielectric and 1 - 1.5**2 * (1 - (w @ m) ** 2) < 0.05 and w @ m < 0:
                continue  # within reach of the 1/sqrt(k) TIR singularity: FD meaningless
            dw = rng.normal(size=(2, 3))
            dm = rng.normal(size=(2, 3))
            got = mr.d_scatter(w, m, dw, dm, material)
            for k in range(2):
                h = 1e-7
                a = mr.scatter(w + h * dw[k], m + h * dm[k], material)
                b = mr.scatter(w - h * dw[k], m - h * dm[k], material)
                np.testing.assert_allclose(got[k], (a - b) / (2 * h), atol=1e-6)


def test_angle_frame():
    for r0, axis in (([0.6, 0.0, 0.8], 1), ([0.0, 0.0, 1.0], 0), ([0.8, 0.6, 0.0], 2), ([0.6, 0.0, -0.8], 1)):
        F = mr.angle_frame(np.array(r0))
        np.testing.assert_allclose(F @ F.T, np.eye(3), atol=1e-15)
        assert np.linalg.det(F) == pytest.approx(1.0)
        np.testing.assert_allclose(F[0], r0)
        a = np.zeros(3)
        a[axis] = 1
        np.testing.assert_allclose(F[2], unit(np.cross(r0, a)), atol=1e-15)
        np.testing.assert_allclose(mr.sph_frame(np.array(r0), F), [math.pi / 2, 0.0], atol=1e-15)


def test_phi_difference_is_wrapped_with_a_held_frame():
    # A frame held from an earlier linearization puts r at phi = -0.01 and T(wi) at pi - 0.005:
    # the raw difference -pi - 0.005 must come back as pi - 0.005.
    mirror = mr.Rectangle([0, 0, 0], [5, 0, 0], [0, 5, 0], AU)
    p = np.zeros(3)
    wi = np.array([math.cos(0.005), math.sin(0.005), 1.0])  # reflects to azimuth pi + 0.005
    wo = np.array([1.0, 0.0, 1.0])  # azimuth 0
    e_x = np.array([math.cos(0.01), math.sin(0.01), 0.0])
    F = np.array([e_x, np.cross([0, 0, 1.0], e_x), [0, 0, 1.0]])
    C, _, _ = mr.constraint([mirror.vertex(p)], p + wi, p + wo, "angle", frames=[dict(form="primary", F=F)])
    assert C[0, 1] == pytest.approx(math.pi - 0.005, abs=1e-12)
    assert C[0, 0] == pytest.approx(0.0, abs=1e-12)


# ---------------------------------------------------------------------------------------------
# Constraint Jacobians


def build_chain(shapes, uvs, x0, exact_frames=False):
    """Vertices at the given uvs, two-sided flips decided by the previous point; with
    exact_frames, ds/dt of curved shapes are replaced by finite differences (the reference
    drops second derivatives of p there, tested separately above)."""
    chain = []
    prev = x0
    for shape, uv in zip(shapes, uvs):
        p = shape.point(*uv)
        v = shape.vertex(p, wi=unit(prev - p))
        if exact_frames and isinstance(shape, (mr.Sphere, mr.Cylinder)):
            for key in ("s", "t"):
                for k, fd in zip(("du", "dv"), fd_chain_field(shape, uv, key, prev)):
                    v["d" + key + "_" + k] = fd
        chain.append(v)
        prev = v["p"]
    return chain


def fd_chain_field(shape, uv, key, prev):
    out = []
    for k in range(2):
        e = np.zeros(2)
        e[k] = FD_H
        vals = []
        for sgn in (1, -1):
            p = shape.point(*(uv + sgn * e))
            vals.append(shape.vertex(p, wi=unit(prev - p))[key])
        out.append((vals[0] - vals[1]) / (2 * FD_H))
    return out


def check_blocks(shapes, uvs, x0, xl, kind, offsets=None, expect_form=None):
    uvs = [np.asarray(u, float) for u in uvs]
    curved_frames = kind == "halfvector" or offsets is not None
    chain = build_chain(shapes, uvs, x0, exact_frames=curved_frames)
    C, blocks, frames = mr.constraint(chain, x0, xl, kind, offsets=offsets)
    if expect_form is not None:
        assert [f["form"] for f in frames] == expect_form
    K = len(chain)
    J = mr.assemble_dense(blocks["A"], blocks["B"], blocks["C"])
    Jfd = np.zeros_like(J)
    for j in range(K):
        for k in range(2):
            vals = []
            for sgn in (1, -1):
                pert = [u.copy() for u in uvs]
                pert[j][k] += sgn * FD_H
                ch = build_chain(shapes, pert, x0)
                vals.append(mr.constraint(ch, x0, xl, kind, frames=frames, offsets=offsets)[0].reshape(-1))
            Jfd[:, 2 * j + k] = (vals[0] - vals[1]) / (2 * FD_H)
    np.testing.assert_allclose(J, Jfd, atol=FD_RTOL * np.abs(Jfd).max())
    return C, frames


def test_blocks_rectangle_reflection_and_refraction(rng):
    mirror = mr.Rectangle([0, 0, 0], [2, 0.3, 0], [0, 0.1, 1.5], AU)
    glass = mr.Rectangle([0, 0, 0], [2, 0.3, 0], [0, 0.1, 1.5], GLASS)
    n = mirror.n
    for _ in range(3):
        uv = rng.uniform(0.2, 0.8, size=2)
        a = 3 * n + rng.normal(size=3)
        b = 4 * n + rng.normal(size=3)
        for kind in ("angle", "halfvector"):
            check_blocks([mirror], [uv], a, b, kind)
            check_blocks([glass], [uv], a, -b, kind)  # from the exterior
            check_blocks([glass], [uv], -a, b, kind)  # from the interior


def test_blocks_tir_fallback():
    glass = mr.Rectangle([0, 0, 0], [5, 0, 0], [0, 5, 0], GLASS)
    x0 = np.array([-4.0, 0.3, -0.5])  # inside the glass, grazing: T(wi) is TIR
    xl = np.array([1.0, -0.5, 2.0])
    check_blocks([glass], [[0.5, 0.5]], x0, xl, "angle", expect_form=["fallback"])
    check_blocks([glass], [[0.5, 0.5]], xl, x0, "angle", expect_form=["primary"])


def test_blocks_sphere_and_cylinder(rng):
    sph_glass = mr.Sphere([0, 0, 0], 1.3, GLASS, axes=tf.rotate([1, 1, 0], 40)[:3, :3].T)
    sph_mirror = mr.Sphere([0, 0, 0], 1.3, AU)
    cyl = ring_cylinder()
    for _ in range(2):
        uv = rng.uniform(0.25, 0.75, size=2)
        p = sph_glass.point(*uv)
        x0 = p * 3 + rng.normal(size=3) * 0.3
        inside = -0.3 * p
        for kind in ("angle", "halfvector"):
            check_blocks([sph_mirror], [uv], x0, 2.5 * p + rng.normal(size=3) * 0.5, kind)
            check_blocks([sph_glass], [uv], x0, inside, kind)
            check_blocks([sph_glass], [uv], inside, x0, kind)
            # Inside of the two-sided ring: the shading normal faces x0.
            check_blocks([cyl], [uv], np.array([4.218, 0, -3.074]), np.array([-11.982, 10, 8.05]), kind)


def test_blocks_normal_mapped_plane_with_offsets(rng):
    slopes = random_slopes(rng)
    for material in (AU, GLASS):
        shape = mr.NormalMappedRectangle([0, 0, 0], [2, 0, 0.2], [0, 2, 0], material, slopes, tiles=1.0)
        uv = interior_uv(rng, 8)
        x0 = np.array([0.5, -0.3, 3.0])
        xl = np.array([-1.0, 0.8, 2.5 if material is AU else -2.5])
        for kind in ("angle", "halfvector"):
            check_blocks([shape], [uv], x0, xl, kind)
            check_blocks([shape], [uv], x0, xl, kind, offsets=[unit(np.array([0.1, -0.15, 1.0]))])
    # Offsets on a curved shape (frames from finite differences, see build_chain).
    sph = mr.Sphere([0, 0, 0], 1.0, AU)
    check_blocks([sph], [[0.3, 0.4]], np.array([3.0, 2.0, 1.0]), np.array([2.0, 3.0, -1.0]), "angle",
                 offsets=[unit(np.array([-0.1, 0.2, 1.0]))])


def test_blocks_two_vertex_chains(rng):
    top = mr.Rectangle([0, 0, 0], [2, 0, 0], [0, 2, 0], GLASS)
    bottom = mr.Rectangle([0, 0, -0.3], [2, 0, 0], [0, -2, 0], GLASS)  # normal -z: glass above it
    sph = mr.Sphere([0, 0, 0], 1.0, GLASS)
    for kind in ("angle", "halfvector"):
        check_blocks([top, bottom], [[0.45, 0.55], [0.6, 0.35]], np.array([0.2, 0.1, 2.0]),
                     np.array([-0.3, 0.4, -2.0]), kind)
        check_blocks([sph, sph], [[0.1, 0.45], [0.55, 0.6]], np.array([2.5, 0.3, 0.2]),
                     np.array([-2.5, 0.2, 0.3]), kind)


def test_blocks_three_vertex_mixed_chain(rng):
    nm = mr.NormalMappedRectangle([0, 0, 0], [2, 0, 0], [0, 2, 0], GLASS, random_slopes(rng))
    sph = mr.Sphere([0.2, 0.1, -3.0], 1.0, AU)
    cyl = mr.Cylinder([3.0, -1.0, -2.0], [0, 1, 0], 2.0, 0.7, GLASS, ex=[1, 0, 0])
    uvs = [interior_uv(rng, 8), [0.0, 0.3], [0.4, 0.5]]
    for kind in ("angle", "halfvector"):
        check_blocks([nm, sph, cyl], uvs, np.array([0.3, 0.2, 2.0]), np.array([6.0, 0.0, -1.0]), kind)


def test_block_thomas_equals_dense(rng):
    for K in (1, 2, 3, 5):
        A = rng.normal(size=(K, 2, 2))
        B = rng.normal(size=(K, 2, 2)) + 3 * np.eye(2)
        Cn = rng.normal(size=(K, 2, 2))
        A[0] = 0
        Cn[K - 1] = 0
        r = rng.normal(size=(K, 2))
        np.testing.assert_allclose(mr.solve_blocks(A, B, Cn, r), mr.solve_dense(A, B, Cn, r), atol=1e-12)
        J = mr.assemble_dense(A, B, Cn)
        np.testing.assert_allclose(J @ mr.solve_blocks(A, B, Cn, r).reshape(-1), r.reshape(-1), atol=1e-12)
        R = rng.normal(size=(K, 2, 3))
        np.testing.assert_allclose(mr.solve_blocks(A, B, Cn, R), mr.solve_dense(A, B, Cn, R), atol=1e-12)
    B = np.array([[[1.0, 2.0], [2.0, 4.0 + 1e-13]]])
    with pytest.raises(mr.ManifoldFailure) as e:
        mr.solve_blocks(np.zeros((1, 2, 2)), B, np.zeros((1, 2, 2)), np.ones((1, 2)), scales=[1.0])
    assert e.value.code == mr.SINGULAR


# ---------------------------------------------------------------------------------------------
# Closed forms (the helpers are checked against the optical laws they solve)


def test_closed_form_helpers_obey_the_laws(rng):
    c, n = np.array([0, 8, 0]), unit(np.array([-0.5, 0, 0.866]))
    x0, xl = np.array([-3.0, 0.0, 6.0]), np.array([-27.83, 25.0, 33.17])
    p = mr.mirror_point_plane(x0, xl, c, n)
    assert abs(n @ (p - c)) < 1e-12
    np.testing.assert_allclose(mr.reflect(unit(x0 - p), n), unit(xl - p), atol=1e-14)
    n3 = np.array([0, 0, 1.0])
    pts = mr.layered_path(np.array([0.1, 0.2, 1.5]), np.array([2.0, -1.0, -2.0]), n3, [0.0, -0.5, -1.0],
                          [1.0, 1.5, 1.2, 1.0])
    path = [np.array([0.1, 0.2, 1.5])] + list(pts) + [np.array([2.0, -1.0, -2.0])]
    iors = [1.0, 1.5, 1.2, 1.0]
    inv = [iors[k] * np.linalg.norm(np.cross(unit(path[k + 1] - path[k]), n3)) for k in range(4)]
    np.testing.assert_allclose(inv, inv[0], rtol=1e-13)
    np.testing.assert_allclose([q[2] for q in pts], [0.0, -0.5, -1.0], atol=1e-15)
    q = mr.sphere_reflection_point([1, 2, 3], 1.5, [5, 1, 2], [0, 7, 4])
    nq = unit(q - np.array([1, 2, 3]))
    np.testing.assert_allclose(mr.reflect(unit(np.array([5, 1, 2]) - q), nq), unit(np.array([0, 7, 4]) - q), atol=1e-13)


# ---------------------------------------------------------------------------------------------
# Walks with closed-form answers


def plane_scene_mirror(material=AU):
    T = tf.translate([0, 8, 0]) @ tf.rotate([0, 1, 0], -30) @ tf.scale(8)
    return mr.Rectangle.from_to_world(T, material)


PLANE_LIGHT = np.array([-27.83, 25.00, 33.17])


@pytest.mark.parametrize("kind", ["angle", "halfvector"])
def test_walk_planar_mirror(rng, kind):
    mirror = plane_scene_mirror()
    scale = mr.scene_scale([mirror])
    done = 0
    while done < 12:
        x0 = np.array([rng.uniform(-6, 6), 0.0, rng.uniform(2, 12)])
        exact = mr.mirror_point_plane(x0, PLANE_LIGHT, mirror.c, mirror.n)
        if not np.all(np.abs(mirror.Minv @ (exact - mirror.c))[:2] < 0.95):
            continue
        r = mr.walk([mirror], x0, PLANE_LIGHT, 0, sample=tuple(rng.random(2)), constraint=kind, threshold=TIGHT)
        assert r["failure"] == mr.SUCCESS and r["iterations"] <= 8
        assert np.linalg.norm(r["vertices"][0] - exact) < POSITION_RTOL * scale
        done += 1


@pytest.mark.parametrize("kind", ["angle", "halfvector"])
@pytest.mark.parametrize("x0_inside", [False, True])
def test_walk_refracting_interface(rng, kind, x0_inside):
    glass = mr.Rectangle([0, 0, 0], [6, 0, 0], [0, 6, 0], GLASS)
    scale = mr.scene_scale([glass])
    for _ in range(8):
        x0 = np.array([*rng.uniform(-1, 1, 2), -rng.uniform(0.5, 2)])
        xl = np.array([*rng.uniform(-2, 2, 2), rng.uniform(1, 4)])
        if not x0_inside:
            x0, xl = xl, x0
        iors = [1.5, 1.0] if x0_inside else [1.0, 1.5]
        exact = mr.layered_path(x0, xl, [0, 0, 1], [0.0], iors)[0]
        if kind == "angle":
            r = mr.walk([glass], x0, xl, 0, sample=tuple(rng.uniform(0.3, 0.7, 2)), constraint=kind, threshold=TIGHT)
        else:
            # The half-vector form has a small basin for refraction: where wi_z + eta wo_z = 0,
            # h lies in the tangent plane, |C| = 1 is maximal and Newton steps fly off; seed nearby.
            init = exact + np.array([*rng.uniform(-0.1, 0.1, 2), 0.0])
            r = mr.walk([glass], x0, xl, 0, init_point=init, constraint=kind, threshold=TIGHT)
        assert r["failure"] == mr.SUCCESS and r["iterations"] <= 10
        assert np.linalg.norm(r["vertices"][0] - exact) < POSITION_RTOL * scale


@pytest.mark.parametrize("kind", ["angle", "halfvector"])
def test_walk_slab_and_three_layers(rng, kind):
    top = mr.Rectangle([0, 0, 0], [4, 0, 0], [0, 4, 0], GLASS)
    bottom = mr.Rectangle([0, 0, -0.3], [4, 0, 0], [0, -4, 0], GLASS)
    mid = mr.Rectangle([0, 0, -0.5], [4, 0, 0], [0, 4, 0], mr.Dielectric(1.2, 1.5))
    low = mr.Rectangle([0, 0, -1.0], [4, 0, 0], [0, -4, 0], mr.Dielectric(1.2, 1.0))
    for shapes, heights, iors in (([top, bottom], [0.0, -0.3], [1.0, 1.5, 1.0]),
                                  ([top, mid, low], [0.0, -0.5, -1.0], [1.0, 1.5, 1.2, 1.0])):
        scale = mr.scene_scale(shapes)
        for _ in range(4):
            x0 = np.array([*rng.uniform(-1, 1, 2), rng.uniform(1, 2)])
            xl = np.array([*rng.uniform(-1, 1, 2), -1.5 - rng.uniform(0, 1)])
            exact = mr.layered_path(x0, xl, [0, 0, 1], heights, iors)
            # Half-vector refraction needs seeds near the solution (see test_walk_refracting_interface).
            spread = 0.8 if kind == "angle" else 0.05
            init = exact[0] + np.array([*rng.uniform(-spread, spread, 2), 0.0])
            r = mr.walk(shapes, x0, xl, 0, init_point=init, chain_length=len(shapes), constraint=kind,
                        threshold=TIGHT)
            assert r["failure"] == mr.SUCCESS and r["iterations"] <= 10
            assert r["shapes"] == list(range(len(shapes)))
            assert np.max(np.linalg.norm(r["vertices"] - exact, axis=1)) < POSITION_RTOL * scale


def test_walk_sphere_reflection(rng):
    sph = mr.Sphere([1.0, 0.5, -0.5], 2.0, AU)
    scale = mr.scene_scale([sph])
    x0, xl = np.array([6.0, 1.0, 0.0]), np.array([2.0, 7.0, 3.0])
    exact = mr.sphere_reflection_point(sph.c, sph.r, x0, xl)
    outcomes = []
    for _ in range(24):
        r = mr.walk([sph], x0, xl, 0, sample=tuple(rng.random(2)), threshold=TIGHT)
        outcomes.append(r["failure"])
        if r["converged"]:
            assert np.linalg.norm(r["vertices"][0] - exact) < POSITION_RTOL * scale
    # Seeds on the far side of the sphere miss at iteration 0; most visible ones converge.
    assert set(outcomes) <= {mr.SUCCESS, mr.MISSED_REPROJECTION, mr.NO_PROGRESS, mr.BUDGET}
    assert outcomes.count(mr.SUCCESS) >= 6


def symmetric_sphere_passage(radius, eta, a, z0):
    """x0 = (a, 0, -z0) and xl = (a, 0, z0) through a glass sphere at the origin: by symmetry
    the inner segment is parallel to z, x1 = R(sin al, 0, -cos al); Snell at x1 fixes al."""

    def mismatch(al):
        n = np.array([math.sin(al), 0.0, -math.cos(al)])
        x1 = radius * n
        d = unit(x1 - np.array([a, 0.0, -z0]))
        # Tangential momentum about the y axis: sin(incidence) = eta sin(transmission).
        return (d[2] * n[0] - d[0] * n[2]) - eta * (1.0 * n[0] - 0.0)

    grid = np.linspace(-math.pi / 2 + 1e-3, math.pi / 2 - 1e-3, 2000)
    vals = np.array([mismatch(g) for g in grid])
    changes = np.nonzero(np.sign(vals[:-1]) != np.sign(vals[1:]))[0]
    assert len(changes) == 1  # the symmetric path is unique for this configuration
    k = int(changes[0])
    lo, hi = grid[k], grid[k + 1]
    flip = vals[k] > 0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if mid <= lo or mid >= hi:
            break
        if (mismatch(mid) > 0) != flip:
            hi = mid
        else:
            lo = mid
    al = 0.5 * (lo + hi)
    return np.array([[radius * math.sin(al), 0, -radius * math.cos(al)], [radius * math.sin(al), 0, radius * math.cos(al)]])


@pytest.mark.parametrize("kind", ["angle", "halfvector"])
def test_walk_through_a_glass_sphere(rng, kind):
    sph = mr.Sphere([0, 0, 0], 1.0, GLASS)
    x0, xl = np.array([0.4, 0.0, -3.0]), np.array([0.4, 0.0, 3.0])
    exact = symmetric_sphere_passage(1.0, 1.5, 0.4, 3.0)
    converged = 0
    # The source sits inside the focal distance (1.5 from the centre): the symmetric path is a
    # strongly bent one that crosses the axis, x1 = (-0.57, 0, -0.82), near the silhouette seen
    # from x0, so some seed rays miss the sphere (failure 1 at iteration 0).
    spread = 0.15 if kind == "angle" else 0.03
    for _ in range(10):
        target = exact[0] + spread * rng.normal(size=3)
        r = mr.walk([sph], x0, xl, 0, init_point=target, chain_length=2, constraint=kind, threshold=TIGHT)
        if r["converged"]:
            converged += 1
            assert np.max(np.linalg.norm(r["vertices"] - exact, axis=1)) < POSITION_RTOL * 2
        else:
            assert (r["failure"], r["iterations"]) == (mr.MISSED_REPROJECTION, 0)
    assert converged >= 5


def test_walk_normal_mapped_mirror_matches_the_map(rng):
    slopes = random_slopes(rng) * 0.3
    shape = mr.NormalMappedRectangle([0, 0, 0], [2, 0, 0], [0, 2, 0], AU, slopes)
    x0, xl = np.array([0.3, -0.2, 3.0]), np.array([-0.4, 0.5, 2.0])
    found = 0
    for _ in range(10):
        r = mr.walk([shape], x0, xl, 0, sample=tuple(rng.uniform(0.3, 0.7, 2)), threshold=TIGHT)
        if not r["converged"]:
            continue
        found += 1
        p = r["vertices"][0]
        uv = (p[:2] / 2 + 1) / 2
        sx, sy = mr.slope_lookup(slopes, uv)[0]  # base frame = world frame for this rectangle
        h = unit(unit(x0 - p) + unit(xl - p))
        np.testing.assert_allclose(h, unit(np.array([-sx, -sy, 1.0])), atol=1e-10)
    assert found >= 5


def test_ring_scene_three_solutions(rng):
    cyl = ring_cylinder()
    x0, xl = np.array([4.218, 0, -3.074]), np.array([-11.982, 10, 8.05])
    expected = np.array([[9.476, 2.711, 3.194], [0.731, 2.595, -9.973], [7.808, 1.641, -6.248]])
    solutions = []
    for _ in range(64):
        r = mr.walk([cyl], x0, xl, 0, sample=tuple(rng.random(2)))
        if r["converged"]:
            d = unit(r["vertices"][0] - x0)
            if all(abs(d @ unit(s - x0) - 1) >= 1e-5 for s in solutions):
                solutions.append(r["vertices"][0])
    assert len(solutions) == 3
    for e in expected:
        assert min(np.linalg.norm(s - e) for s in solutions) < 1e-2


def test_batch_solve_layout(rng):
    cyl = ring_cylinder()
    x0 = np.tile([4.218, 0, -3.074], (5, 1))
    xl = np.tile([-11.982, 10, 8.05], (5, 1))
    u = rng.random((5, 2))
    out = mr.solve([cyl], x0, xl, u, 0)
    assert out["vertices"].shape == (5, 1, 3) and out["failure"].shape == (5,)
    for i in range(5):
        r = mr.walk([cyl], x0[i], xl[i], 0, sample=tuple(u[i]))
        assert out["failure"][i] == r["failure"] and out["iterations"][i] == r["iterations"]
        np.testing.assert_array_equal(out["vertices"][i], r["vertices"])


# ---------------------------------------------------------------------------------------------
# Failure codes and bookkeeping


def test_already_converged_start_is_a_zero_iteration_success():
    mirror = plane_scene_mirror()
    x0 = np.array([-3.0, 0.0, 6.0])
    exact = mr.mirror_point_plane(x0, PLANE_LIGHT, mirror.c, mirror.n)
    r = mr.walk([mirror], x0, PLANE_LIGHT, 0, init_point=exact)
    assert r["failure"] == mr.SUCCESS and r["iterations"] == 0


def test_failure_codes():
    mirror = plane_scene_mirror()
    x0 = np.array([-3.0, 0.0, 6.0])
    # 1: the seed ray x0 -> sampled point on sphere 0 first hits sphere 1 (the back of sphere 0
    # itself would still count as a hit on the right shape).
    sph, blocker = mr.Sphere([0, 0, 0], 1.0, AU), mr.Sphere([0, 0, 3.0], 0.5, AU)
    r = mr.walk([sph, blocker], np.array([0, 0, 5.0]), np.array([3, 0, 3.0]), 0, init_point=[0, 0, 1.0])
    assert (r["failure"], r["iterations"]) == (mr.MISSED_REPROJECTION, 0)
    # 2 (parameterization): a vertex exactly at the sphere's uv pole has dp_du = 0.
    r = mr.walk([sph], np.array([0, 0, 5.0]), np.array([3, 0, 3.0]), 0, init_point=[0, 0, 1.0])
    assert (r["failure"], r["iterations"]) == (mr.SINGULAR, 0)
    # 2: conductor with x0, xl on opposite sides on a straight line: h = wi + wo = 0.
    r = mr.walk([mirror], x0, 2 * mirror.c - x0, 0, init_point=mirror.c, constraint="halfvector")
    assert (r["failure"], r["iterations"]) == (mr.SINGULAR, 0)
    # 3: both ends inside the glass at grazing angles: T(wi) and T(wo) are both TIR.
    glass = mr.Rectangle([0, 0, 0], [20, 0, 0], [0, 20, 0], GLASS)
    r = mr.walk([glass], np.array([-10, 0, -0.5]), np.array([10, 0.5, -0.5]), 0, init_point=[0, 0, 0])
    assert (r["failure"], r["iterations"]) == (mr.TIR, 0)
    # 4: the solution lies off a small mirror: steps keep leaving it until beta underflows.
    small = mr.Rectangle([0, 0, 0], [0.2, 0, 0], [0, 0.2, 0], AU)
    r = mr.walk([small], np.array([-3.0, 0, 1.0]), np.array([-1.0, 0.5, 1.0]), 0, init_point=[0.1, 0.1, 0],
                max_iterations=200)
    assert r["failure"] == mr.NO_PROGRESS and r["iterations"] < 200
    # 5: one step is not enough from a far start.
    r = mr.walk([mirror], x0, PLANE_LIGHT, 0, sample=(0.9, 0.9), max_iterations=1)
    assert (r["failure"], r["iterations"]) == (mr.BUDGET, 1)
    # 6: half-vector walk on glass with both ends outside converges to a "reflection".
    r = mr.walk([glass], np.array([-1.0, 0, 1.0]), np.array([1.0, 0.2, 2.0]), 0, init_point=[0, 0, 0],
                constraint="halfvector")
    assert r["failure"] == mr.WRONG_EVENT and r["residual"] < 1e-5
    # 7: the light point sits on the vertex.
    exact = mr.mirror_point_plane(x0, PLANE_LIGHT, mirror.c, mirror.n)
    r = mr.walk([mirror], x0, exact, 0, init_point=exact)
    assert (r["failure"], r["iterations"]) == (mr.DEGENERATE_SEGMENT, 0)


def test_budget_allows_testing_after_the_last_step():
    mirror = plane_scene_mirror()
    x0 = np.array([-3.0, 0.0, 6.0])
    full = mr.walk([mirror], x0, PLANE_LIGHT, 0, sample=(0.8, 0.3))
    assert full["converged"] and full["iterations"] >= 2
    exact_budget = mr.walk([mirror], x0, PLANE_LIGHT, 0, sample=(0.8, 0.3), max_iterations=full["iterations"])
    assert exact_budget["converged"] and exact_budget["iterations"] == full["iterations"]
    short = mr.walk([mirror], x0, PLANE_LIGHT, 0, sample=(0.8, 0.3), max_iterations=full["iterations"] - 1)
    assert short["failure"] == mr.BUDGET


# ---------------------------------------------------------------------------------------------
# Generalized geometry term


def test_geometry_term_planar_mirror_analytic(rng):
    mirror = plane_scene_mirror()
    light_n = unit(np.array([0.557, -0.500, -0.663]))
    lt = mr.perpendicular_basis(light_n) * 0.1
    for _ in range(4):
        x0 = np.array([rng.uniform(-3, 3), 0.0, rng.uniform(3, 8)])
        r = mr.walk([mirror], x0, PLANE_LIGHT, 0, sample=(0.5, 0.5), threshold=TIGHT)
        assert r["converged"]
        p = r["vertices"][0]
        unfolded = np.linalg.norm(p - x0) + np.linalg.norm(PLANE_LIGHT - p)
        # Unfolded path: the mirror image of the light seen directly, G = |cos_L| / D^2.
        cos_l = abs(light_n @ unit(p - PLANE_LIGHT))
        G = mr.geometry_term(r["chain"], x0, PLANE_LIGHT, light_tangents=lt)
        assert G == pytest.approx(cos_l / unfolded**2, rel=1e-10)
        assert mr.geometry_term(r["chain"], x0, PLANE_LIGHT) == pytest.approx(1 / unfolded**2, rel=1e-10)


def spherical_triangle(a, b, c):
    return 2 * math.atan2(abs(a @ np.cross(b, c)), 1 + a @ b + b @ c + c @ a)


def fd_solid_angle(shapes, x0, xl, tangents, start, chain_length, eps):
    """Solid angle at x0 of the directions to the first vertex over a light square of side eps
    (corners solved by the walk), divided by the square's area."""
    dirs = []
    for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
        corner = xl + 0.5 * eps * (sx * tangents[0] + sy * tangents[1])
        r = mr.walk(shapes, x0, corner, 0, init_point=start, chain_length=chain_length, threshold=TIGHT)
        assert r["converged"]
        dirs.append(unit(r["vertices"][0] - x0))
    return (spherical_triangle(dirs[0], dirs[1], dirs[2]) + spherical_triangle(dirs[0], dirs[2], dirs[3])) / eps**2


# A ball lens (R = 1, eta = 1.5, focal distance 1.5 from the centre) with the light near its
# focal point and x0 far away: |det dx1/dx_light| is far above 1.
LENS_X0, LENS_LIGHT = np.array([0.3, 0.1, 10.0]), np.array([0.05, 0.0, -1.5])


@pytest.mark.parametrize("case", ["mirror", "sphere", "ring", "slab", "glass_sphere", "lens"])
def test_geometry_term_equals_finite_solid_angle(case):
    if case == "mirror":
        shapes, K = [plane_scene_mirror()], 1
        x0, xl, start = np.array([-3.0, 0.0, 6.0]), PLANE_LIGHT, [0.0, 8.0, 0.0]
    elif case == "sphere":
        shapes, K = [mr.Sphere([1.0, 0.5, -0.5], 2.0, AU)], 1
        x0, xl = np.array([6.0, 1.0, 0.0]), np.array([2.0, 7.0, 3.0])
        start = mr.sphere_reflection_point(shapes[0].c, 2.0, x0, xl)
    elif case == "lens":
        shapes, K = [mr.Sphere([0, 0, 0], 1.0, GLASS)], 2
        x0, xl, start = LENS_X0, LENS_LIGHT, [0.02, 0.0, 0.9998]
    elif case == "ring":
        shapes, K = [ring_cylinder()], 1
        x0, xl, start = np.array([4.218, 0, -3.074]), np.array([-11.982, 10, 8.05]), [9.476, 2.711, 3.194]
    elif case == "slab":
        shapes = [mr.Rectangle([0, 0, 0], [4, 0, 0], [0, 4, 0], GLASS),
                  mr.Rectangle([0, 0, -0.3], [4, 0, 0], [0, -4, 0], GLASS)]
        K = 2
        x0, xl, start = np.array([0.2, 0.1, 1.5]), np.array([-0.5, 0.7, -2.0]), [0.0, 0.2, 0.0]
    else:
        shapes, K = [mr.Sphere([0, 0, 0], 1.0, GLASS)], 2
        x0, xl, start = np.array([0.4, 0.0, -3.0]), np.array([0.5, 0.1, 3.0]), [0.3, 0.0, -0.95]
    center = mr.walk(shapes, x0, xl, 0, init_point=start, chain_length=K, threshold=TIGHT)
    assert center["converged"]
    # Patch side: relative FD error ~ (eps / curvature length)^2; the lens near its focus is the
    # most curved map here.
    eps = 1e-4 * np.linalg.norm(xl - center["vertices"][-1])
    for tangents in (mr.orthonormal_tangents([1.0, 0.2, 0.3], [-0.1, 1.0, 0.4]), None):
        G = mr.geometry_term(center["chain"], x0, xl, light_tangents=tangents)
        t = mr.perpendicular_basis(center["vertices"][-1] - xl) if tangents is None else tangents
        omega = fd_solid_angle(shapes, x0, xl, t, center["vertices"][0], K, eps)
        assert G == pytest.approx(omega, rel=1e-5)


def test_geometry_term_clamp_option():
    sph = mr.Sphere([0, 0, 0], 1.0, GLASS)
    r = mr.walk([sph], LENS_X0, LENS_LIGHT, 0, init_point=[0.02, 0.0, 0.9998], chain_length=2, threshold=TIGHT)
    assert r["converged"]
    G = mr.geometry_term(r["chain"], LENS_X0, LENS_LIGHT)
    Gc = mr.geometry_term(r["chain"], LENS_X0, LENS_LIGHT, clamp=True)
    d = LENS_X0 - r["vertices"][0]
    d2 = d @ d
    cos1 = abs(r["chain"][0]["gn"] @ unit(d))
    assert G * d2 / cos1 > 10  # the clamp bites: |det dx1/dx_light| > 1
    assert Gc == pytest.approx(cos1 / d2, rel=1e-12)


# ---------------------------------------------------------------------------------------------
# Fresnel and radiance scaling


def test_fresnel_matches_mitsuba(rng):
    for cos_i in rng.uniform(0.01, 1.0, 10):
        for eta in (1.5, 1 / 1.5, 1.33):
            F_mi = mi.fresnel(mi.Float(cos_i), mi.Float(eta))[0]
            assert mr.fresnel_dielectric(cos_i, eta) == pytest.approx(float(F_mi), abs=2e-6)
        for c in range(3):
            F_mi = mi.fresnel_conductor(mi.Float(cos_i), mi.Complex2f(AU.eta[c], AU.k[c]))
            assert mr.fresnel_conductor(cos_i, AU.eta, AU.k)[c] == pytest.approx(float(F_mi), abs=2e-6)


def light_trace_irradiance_density(xl, light_n, x1, interface_z, receiver_z, n_light, n_recv, Le):
    """d E(x0) / d A_light by energy conservation: the power Le cos_l dw dA leaving the light
    toward x1, times the Fresnel transmittance (Mitsuba), spread over the receiver area that
    the pencil of directions covers (Jacobian of the forward-traced map, finite differences).
    No radiance scaling enters anywhere."""
    wc = unit(x1 - xl)
    e = mr.perpendicular_basis(wc)

    def arrive(a, b):
        w = unit(wc + a * e[0] + b * e[1])
        p = xl + w * (interface_z - xl[2]) / w[2]
        wt = snell_direction(-w, np.array([0, 0, 1.0]) * np.sign(-w[2]), n_light, n_recv)
        q = p + wt * (receiver_z - p[2]) / wt[2]
        return q[:2]

    h = 1e-6
    J = np.column_stack([(arrive(h, 0) - arrive(-h, 0)) / (2 * h), (arrive(0, h) - arrive(0, -h)) / (2 * h)])
    cos_l = abs(light_n @ wc)
    cos_int = abs(wc[2])
    # Mitsuba's eta = n_interior / n_exterior, cos > 0 from the exterior; here glass is below z=0.
    light_outside = xl[2] > interface_z
    F = mi.fresnel(mi.Float(cos_int if light_outside else -cos_int), mi.Float(1.5))[0]
    return Le * cos_l * (1 - float(F)) / abs(np.linalg.det(J))


@pytest.mark.parametrize("light_outside", [True, False])
def test_sms_irradiance_under_a_refracting_interface(light_outside):
    glass = mr.Rectangle([0, 0, 0], [50, 0, 0], [0, 50, 0], GLASS)  # glass below z = 0
    if light_outside:
        x0, recv_n = np.array([0.0, 0.0, -1.0]), np.array([0, 0, 1.0])
        centre, light_n = np.array([0.8, 0.3, 2.0]), np.array([0, 0, -1.0])
        n_light, n_recv = 1.0, 1.5
    else:
        x0, recv_n = np.array([0.0, 0.0, 1.0]), np.array([0, 0, -1.0])
        centre, light_n = np.array([0.8, 0.3, -2.0]), np.array([0, 0, 1.0])
        n_light, n_recv = 1.5, 1.0
    side, Le = 0.5, 3.0
    tangents = np.array([[1.0, 0, 0], [0, 1.0, 0]])
    nodes, weights = np.polynomial.legendre.leggauss(3)
    E_sms = E_lt = 0.0
    for a, wa in zip(nodes, weights):
        for b, wb in zip(nodes, weights):
            xl = centre + 0.5 * side * (a * tangents[0] + b * tangents[1])
            w = wa * wb * (0.5 * side) ** 2
            r = mr.walk([glass], x0, xl, 0, init_point=[0, 0, 0], threshold=TIGHT)
            assert r["converged"]
            x1 = r["vertices"][0]
            sms = (recv_n @ unit(x1 - x0)) * mr.specular_throughput(r["chain"], x0, xl)[0] \
                * mr.geometry_term(r["chain"], x0, xl, light_tangents=tangents) * Le
            lt = light_trace_irradiance_density(xl, light_n, x1, 0.0, x0[2], n_light, n_recv, Le)
            assert sms == pytest.approx(lt, rel=1e-6)
            E_sms += w * sms
            E_lt += w * lt
    assert E_sms == pytest.approx(E_lt, rel=1e-6)
