"""Normal maps: pyramid and LEAN moments, loading, packing, and the device lookup and frame.

References are written here from the formulas, in float64 numpy: a texel-centre
bilinear lookup with clamp to edge, the frame construction, and central finite differences of
both for every derivative the device computes analytically.
"""


from pathlib import Path

import numpy as np
import pytest
from conftest import REFERENCE_SCENES, needs_reference_scenes
from kernel_harness import build, run

from causticl.errors import InputError
from causticl.normalmaps import convert, pyramid
from causticl.opencl import structs
from causticl.opencl.kernelsrc import assemble
from causticl.upload import normalmaps as nm_upload

KERNEL = "tests/normalmap_test.cl"
FLOOR = convert.LEAN_VARIANCE_FLOOR


@pytest.fixture(scope="module")
def prog(cl_env):
    return build(cl_env, (Path(__file__).resolve().parents[1] / "kernels" / "cl" / "normalmap_test.cl").read_text(), {"HAS_NORMALMAP": 1}, name=KERNEL)


def random_map(rng, w, h, std=0.2, tiles=1.0):
    return pyramid.normalmap_from_normals(convert.slopes_to_normals(rng.normal(0.0, std, (h, w, 2))), tiles=tiles)


# ---- independent float64 references -----------------------------------------------------------


def ref_bilinear(grid, uv):
    """Texel-centre bilinear interpolation, clamp to edge, of grid (h, w, C) at uv (N, 2)."""
    h, w = grid.shape[:2]
    px = np.clip(uv[:, 0] * w - 0.5, 0.0, w - 1.0)
    py = np.clip(uv[:, 1] * h - 0.5, 0.0, h - 1.0)
    x0 = np.floor(px).astype(int)
    y0 = np.floor(py).astype(int)
    x1 = np.minimum(x0 + 1, w - 1)
    y1 = np.minimum(y0 + 1, h - 1)
    fx = (px - x0)[:, None]
    fy = (py - y0)[:, None]
    return (
        grid[y0, x0] * (1 - fx) * (1 - fy)
        + grid[y0, x1] * fx * (1 - fy)
        + grid[y1, x0] * (1 - fx) * fy
        + grid[y1, x1] * fx * fy
    )


def device_levels(m, what="slopes"):
    """The pyramid levels as the device holds them (float32), back in float64."""
    return [a.astype(np.float32).astype(np.float64) for a in getattr(m.pyramid, what)]


def ref_tiled(uv, tiles, float32=False):
    if float32:  # the device computes frac(uv * tiles) in float32
        t = uv.astype(np.float32) * np.float32(tiles)
        return (t - np.floor(t)).astype(np.float64)
    t = uv * tiles
    return t - np.floor(t)


def ref_level_blend(n_levels, smoothing):
    level = smoothing * (n_levels - 1)
    l0 = int(np.floor(level))
    return l0, min(l0 + 1, n_levels - 1), level - l0


def ref_lookup(levels, tiles, uv, smoothing, float32=False):
    t = ref_tiled(uv, tiles, float32)
    l0, l1, f = ref_level_blend(len(levels), smoothing)
    return (1 - f) * ref_bilinear(levels[l0], t) + f * ref_bilinear(levels[l1], t)


def normalize(a):
    return a / np.linalg.norm(a, axis=-1, keepdims=True)


def ref_frame(n, dpdu, sl):
    """Mapped frame from base normal n, tangent dp_du and slopes sl (N, 2): the map normal
    (-sx, -sy, 1) in the base frame, and the tangent re-projected onto its plane."""
    s_b = normalize(dpdu - n * np.sum(n * dpdu, -1, keepdims=True))
    t_b = np.cross(n, s_b)
    nw = normalize(-sl[:, :1] * s_b - sl[:, 1:] * t_b + n)
    s = normalize(dpdu - nw * np.sum(nw * dpdu, -1, keepdims=True))
    return nw, s, np.cross(nw, s)


def ref_base_frame(n, dpdu):
    s = normalize(dpdu - n * np.sum(n * dpdu, -1, keepdims=True))
    return n, s, np.cross(n, s)


# ---- shapes, with Mitsuba's parameterizations, world = rot @ object + centre -------------------


def random_rotation(rng):
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def shape_geometry(kind, u, v, rot):
    """p, n, dpdu, dpdv, dndu, dndv, d2p_duu, d2p_duv (each (N, 3), world) at (u, v) (N,)."""
    z = np.zeros_like(u)
    if kind == "rectangle":  # to_world with scale and shear: p = A (2u - 1, 2v - 1, 0)
        a = rot @ np.array([[1.7, 0.4, 0.0], [0.0, 0.9, 0.0], [0.0, 0.0, 1.0]])
        loc = np.stack([2 * u - 1, 2 * v - 1, z], -1)
        p = loc @ a.T
        dpdu = np.broadcast_to(a[:, 0] * 2, p.shape)
        dpdv = np.broadcast_to(a[:, 1] * 2, p.shape)
        n = np.broadcast_to(normalize(np.cross(a[:, 0], a[:, 1])), p.shape)
        zero = np.zeros_like(p)
        return p, n, dpdu, dpdv, zero, zero, zero, zero
    phi = 2 * np.pi * u
    cp, sp = np.cos(phi), np.sin(phi)
    if kind == "sphere":
        r = 1.3
        th = np.pi * v
        ct, st = np.cos(th), np.sin(th)
        loc = r * np.stack([st * cp, st * sp, ct], -1)
        dpdu = 2 * np.pi * np.stack([-loc[:, 1], loc[:, 0], z], -1)
        dpdv = np.pi * np.stack([loc[:, 2] * cp, loc[:, 2] * sp, -r * st], -1)
        d2uu = -4 * np.pi**2 * np.stack([loc[:, 0], loc[:, 1], z], -1)
        d2uv = 2 * np.pi**2 * r * ct[:, None] * np.stack([-sp, cp, z], -1)
        n, dndu, dndv = loc / r, dpdu / r, dpdv / r
    else:  # cylinder along z, length L
        r, length = 0.8, 2.5
        loc = np.stack([r * cp, r * sp, v * length], -1)
        dpdu = 2 * np.pi * np.stack([-loc[:, 1], loc[:, 0], z], -1)
        dpdv = np.stack([z, z, np.full_like(u, length)], -1)
        d2uu = -4 * np.pi**2 * np.stack([loc[:, 0], loc[:, 1], z], -1)
        d2uv = np.zeros_like(loc)
        n = np.stack([cp, sp, z], -1)
        dndu, dndv = dpdu / r, np.zeros_like(loc)
    w = lambda a: a @ rot.T  # noqa: E731
    return loc @ rot.T + np.array([0.3, -0.2, 1.1]), w(n), w(dpdu), w(dpdv), w(dndu), w(dndv), w(d2uu), w(d2uv)


def away_from_kinks(m, uv, smoothing, margin=0.1):
    """Points whose lookup is smooth nearby at every level the smoothing blends."""
    t = ref_tiled(uv, m.tiles)
    ok = np.all((t > 0.01) & (t < 0.99), axis=1)
    l0, l1, _ = ref_level_blend(m.levels, smoothing)
    for lv in {l0, l1}:
        h, w = m.pyramid.slopes[lv].shape[:2]
        for coord, res in ((t[:, 0], w), (t[:, 1], h)):
            pos = coord * res - 0.5
            ok &= np.abs(pos - np.round(pos)) > margin  # texel boundaries and clamp edges
    return ok


def central_fd(fn, u, v, h):
    du = [(a - b) / (2 * h) for a, b in zip(fn(u + h, v), fn(u - h, v))]
    dv = [(a - b) / (2 * h) for a, b in zip(fn(u, v + h), fn(u, v - h))]
    return du, dv


def f4(a):
    out = np.zeros(a.shape[:-1] + (4,), np.float32)
    out[..., : a.shape[-1]] = a
    return out


def assert_close(dev, ref, tol, what):
    err = np.linalg.norm(dev - ref, axis=-1) / (1.0 + np.linalg.norm(ref, axis=-1))
    assert err.max() < tol, f"{what}: max relative error {err.max():.2e}"


# ---- struct, feature switch ---------------------------------------------------------------------


def test_normalmap_info_layout_matches_c(cl_env):
    src, rows = structs.layout_probe_source(["NormalMapInfo"])
    out = np.full(len(rows), -1, np.int32)
    run(cl_env, build(cl_env, src), "struct_layout", 1, out)
    dt = structs.DTYPES["NormalMapInfo"]
    for (_, field), c_value in zip(rows, out):
        assert c_value == (dt.itemsize if field == "sizeof" else dt.fields[field][1]), field


def test_feature_switch_leaves_only_the_base_frame():
    off = assemble(["scene/normalmap.h"], {}).source
    on = assemble(["scene/normalmap.h"], {"HAS_NORMALMAP": 1}).source
    for name in ("nm_slope", "nm_frame", "nm_lean", "nm_level_slope", "NM_LEAN_VARIANCE_FLOOR"):
        assert name not in off and name in on
    assert "base_frame_derivs(" in off and "base_frame_derivs_d2p(" in off


# ---- pyramid ------------------------------------------------------------------------------------


def exact_box(a, w2, h2):
    """Box filter by supersampling: each texel repeated w2 x h2 times, then averaged in blocks."""
    h, w, c = a.shape
    up = np.repeat(np.repeat(a, h2, axis=0), w2, axis=1)  # (h h2, w w2): block size h x w
    return up.reshape(h2, h, w2, w, c).mean(axis=(1, 3))


def test_level_sizes_halve_down_to_one():
    assert pyramid.level_sizes(512, 512) == [(512 >> k, 512 >> k) for k in range(10)]
    assert pyramid.level_sizes(37, 23) == [(37, 23), (18, 11), (9, 5), (4, 2), (2, 1), (1, 1)]
    assert pyramid.level_sizes(1, 6) == [(1, 6), (1, 3), (1, 1)]


def test_box_filter_is_exact_on_odd_sizes(rng):
    s = rng.normal(0.0, 0.3, (23, 37, 2))
    pyr = pyramid.build_pyramid(s)
    assert pyr.levels == 6
    prods = np.stack([s[..., 0] ** 2, s[..., 0] * s[..., 1], s[..., 1] ** 2], -1)
    for lv in range(1, pyr.levels):
        h, w = pyr.slopes[lv].shape[:2]
        ph, pw = pyr.slopes[lv - 1].shape[:2]
        np.testing.assert_allclose(pyr.slopes[lv], exact_box(pyr.slopes[lv - 1], w, h), atol=1e-14)
        np.testing.assert_allclose(pyr.moments[lv], exact_box(pyr.moments[lv - 1], w, h), atol=1e-14)
        # every level keeps the mean of the full-resolution slopes and moments
        np.testing.assert_allclose(pyr.slopes[lv].mean(axis=(0, 1)), s.mean(axis=(0, 1)), atol=1e-14)
        np.testing.assert_allclose(pyr.moments[lv].mean(axis=(0, 1)), prods.mean(axis=(0, 1)), atol=1e-14)
    np.testing.assert_allclose(pyr.moments[0], prods, atol=0)
    # a 5-texel row halves to 2 texels of 2.5 texels each: the middle one is shared half and half
    row = pyramid.box_downsample(np.arange(5.0).reshape(1, 5, 1), 2, 1)[0, :, 0]
    np.testing.assert_allclose(row, [(0 + 1 + 0.5 * 2) / 2.5, (0.5 * 2 + 3 + 4) / 2.5])


def test_top_level_is_mean_and_covariance(rng):
    a, b = rng.normal(0.05, 0.15, (2, 29, 41))
    s = np.stack([a, 0.6 * a + 0.4 * b], -1)  # correlated slopes
    m = pyramid.normalmap_from_normals(convert.slopes_to_normals(s))
    level0 = m.pyramid.slopes[0].reshape(-1, 2)
    top_mean = m.pyramid.slopes[-1].reshape(2)
    np.testing.assert_allclose(top_mean, level0.mean(axis=0), rtol=1e-12, atol=1e-15)
    mu, sigma = m.lean(1.0)
    np.testing.assert_allclose(mu[0], level0.mean(axis=0), rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(sigma[0], np.cov(level0.T, bias=True), rtol=1e-10)
    assert sigma[0, 0, 1] > 0.01  # the correlation survives (the reference would clamp only negatives)


# ---- loading ------------------------------------------------------------------------------------


def seam_rgb(normals, axis):
    """(mean |rgb| difference across the wrap edge, between interior neighbours): a seamless map
    has the first about as small as the second."""
    rgb = 0.5 * (normals.astype(np.float64) + 1.0)
    first, last = np.take(rgb, 0, axis=axis), np.take(rgb, -1, axis=axis)
    return np.abs(first - last).mean(), np.abs(np.diff(rgb, axis=axis)).mean()


@needs_reference_scenes
@pytest.mark.parametrize(
    "name, std, seam",
    [("normalmap_gaussian.exr", (0.101, 0.108), (0.037, 0.002)), ("normalmap_waves.exr", (0.145, 0.144), (0.003, 0.0023))],
)
def test_reference_maps_load_with_the_notes_statistics(name, std, seam):
    m = pyramid.load_normalmap(REFERENCE_SCENES / "textures" / name)
    assert (m.width, m.height, m.levels) == (512, 512, 10)
    assert m.warnings == []
    sl = m.pyramid.slopes[0]
    np.testing.assert_allclose(sl.reshape(-1, 2).std(axis=0), std, atol=6e-4)
    edge, interior = seam_rgb(m.normals, axis=1)
    assert edge == pytest.approx(seam[0], abs=6e-4) and interior == pytest.approx(seam[1], abs=6e-4)


def test_png_loads_with_a_precision_warning(tmp_path, rng):
    import OpenImageIO as oiio

    s = rng.normal(0.0, 0.2, (9, 14, 2))
    rgb8 = np.round((0.5 * (convert.slopes_to_normals(s).astype(np.float64) + 1.0)) * 255).astype(np.uint8)
    path = tmp_path / "bumps.png"
    out = oiio.ImageOutput.create(str(path))
    assert out.open(str(path), oiio.ImageSpec(14, 9, 3, "uint8")) and out.write_image(rgb8)
    out.close()
    with pytest.warns(convert.NormalMapPrecisionWarning, match="8 bits"):
        m = pyramid.load_normalmap(path)
    assert (m.width, m.height) == (14, 9) and any("8 bits" in w for w in m.warnings)
    decoded = normalize(rgb8 / 255.0 * 2.0 - 1.0)
    np.testing.assert_allclose(m.normals, decoded, atol=1e-6)


def test_missing_file_names_it(tmp_path):
    missing = tmp_path / "no_such_map.exr"
    with pytest.raises(InputError, match="no_such_map.exr"):
        pyramid.load_normalmap(missing)


def test_odd_sized_exr_round_trip(tmp_path, rng):
    from causticl.normalmaps.procedural import write_normalmap_exr

    normals = convert.slopes_to_normals(rng.normal(0.0, 0.3, (23, 37, 2)))
    write_normalmap_exr(tmp_path / "odd.exr", normals)
    m = pyramid.load_normalmap(tmp_path / "odd.exr", tiles=2.0)
    assert (m.width, m.height, m.levels, m.tiles) == (37, 23, 6, 2.0)
    np.testing.assert_allclose(m.normals, normals, atol=2e-7)


def test_broken_texels_are_replaced_with_a_warning():
    n = np.tile(np.array([0.0, 0.0, 1.0], np.float32), (3, 4, 1))
    n[0, 0] = 0.0  # no direction
    n[1, 2] = [1.0, 0.0, -0.5]  # below the tangent plane
    with pytest.warns(convert.NormalMapTexelWarning):
        m = pyramid.normalmap_from_normals(n)
    s = m.pyramid.slopes[0]
    assert np.all(np.isfinite(s)) and tuple(s[0, 0]) == (0.0, 0.0)
    assert s[1, 2, 0] == pytest.approx(-1.0 / (convert.NORMAL_Z_MIN * np.sqrt(1.25)))


def test_model_sources(tmp_path, rng):
    from causticl.normalmaps.procedural import gaussian_normalmap, write_normalmap_exr
    from causticl.scene.model import NormalMap

    normals = convert.slopes_to_normals(rng.normal(0.0, 0.1, (8, 8, 2)))
    write_normalmap_exr(tmp_path / "m.exr", normals)
    from_file = nm_upload.normalmap_from_model(NormalMap(filename="m.exr", tiles=3.0), base_dir=tmp_path)
    from_data = nm_upload.normalmap_from_model(NormalMap(data=normals))
    recipe = {"slope_std": 0.1, "correlation_length": 3.0, "resolution": (16, 12), "seed": 4}
    procedural = nm_upload.normalmap_from_model(NormalMap(procedural=recipe))
    np.testing.assert_allclose(from_file.normals, normals, atol=2e-7)
    assert from_file.tiles == 3.0
    np.testing.assert_allclose(from_data.normals, normals, atol=2e-7)
    np.testing.assert_allclose(procedural.normals, gaussian_normalmap(0.1, 3.0, (16, 12), seed=4), atol=2e-7)
    with pytest.raises(InputError):
        nm_upload.normalmap_from_model(NormalMap())


# ---- packing ------------------------------------------------------------------------------------


def test_pack_layout_and_sharing(rng):
    a, b = random_map(rng, 6, 5), random_map(rng, 3, 4, tiles=2.0)
    infos, texels, moments = nm_upload.pack_normalmaps([a, b, a.with_tiles(5.0)])
    sizes = [w * h for w, h in pyramid.level_sizes(6, 5)] + [w * h for w, h in pyramid.level_sizes(3, 4)]
    assert texels.shape == moments.shape == (sum(sizes), 4)
    offs = lambda i: np.concatenate([infos[i][f"level_offset{q}"] for q in range(4)])  # noqa: E731
    assert list(offs(0)[: a.levels]) == list(np.cumsum([0] + sizes[: a.levels - 1]))
    assert offs(1)[0] == sum(sizes[: a.levels]) and list(offs(2)) == list(offs(0))
    assert (infos[2]["tiles"], infos[1]["width"], infos[1]["height"], infos[1]["levels"]) == (5.0, 3, 4, 3)
    lv0 = texels[: 30].reshape(5, 6, 4)
    s0 = a.pyramid.slopes[0].astype(np.float32)
    np.testing.assert_array_equal(lv0[..., :2], s0)
    np.testing.assert_array_equal(lv0[:, :-1, 2:], s0[:, 1:])
    np.testing.assert_array_equal(lv0[:, -1, 2:], s0[:, -1])
    m0 = moments[:30].reshape(5, 6, 4)
    np.testing.assert_allclose(m0[..., 0], s0[..., 0].astype(np.float64) ** 2, rtol=1e-6)
    assert np.all(m0[..., 3] == 0.0)
    empty = nm_upload.pack_normalmaps([])
    assert empty[0].shape == (0,) and empty[1].shape == (0, 4)


# ---- device lookup ------------------------------------------------------------------------------


def run_slope(cl_env, prog, maps, which, uv, smoothing):
    infos, texels, _ = nm_upload.pack_normalmaps(maps)
    n = len(uv)
    query = f4(np.column_stack([uv, smoothing]))
    out = np.zeros((2 * n, 4), np.float32)
    run(cl_env, prog, "nm_slope_test", n, infos, texels, which.astype(np.int32), query, out, np.int32(n))
    return out[0::2, :2].astype(np.float64), out[0::2, 2:].astype(np.float64), out[1::2, :2].astype(np.float64)


def test_device_lookup_equals_numpy_bilinear(cl_env, prog, rng):
    maps = [random_map(rng, 24, 16), random_map(rng, 13, 7, tiles=3.0)]
    maps.append(maps[0].with_tiles(2.5))
    n = 3000
    which = rng.integers(0, 3, n)
    uv = rng.uniform(-0.3, 1.3, (n, 2))
    uv[:40] = rng.choice([0.0, 1.0, 1e-3, 1 - 1e-3], (40, 2))  # edges: clamp and tile wrap
    smoothing = rng.choice([0.0, 0.0, 0.37, 0.5, 0.8, 1.0], n)
    s, _, _ = run_slope(cl_env, prog, maps, which, uv.astype(np.float32), smoothing)
    for k, m in enumerate(maps):
        for sm in np.unique(smoothing):
            sel = (which == k) & (smoothing == sm)
            ref = ref_lookup(device_levels(m), m.tiles, uv[sel].astype(np.float32), float(np.float32(sm)), float32=True)
            np.testing.assert_allclose(s[sel], ref, atol=2e-6, err_msg=f"map {k} smoothing {sm}")


@pytest.mark.parametrize("tiles", [1.0, 3.0])
@pytest.mark.parametrize("smoothing", [0.0, 0.4])
def test_slope_derivatives_match_finite_differences(cl_env, prog, rng, tiles, smoothing):
    m = random_map(rng, 24, 16, tiles=tiles)
    uv = rng.uniform(0.0, 1.0, (600, 2))
    uv = uv[away_from_kinks(m, uv, smoothing)].astype(np.float32).astype(np.float64)
    n = len(uv)
    assert n > 100
    s, du, dv = run_slope(cl_env, prog, [m], np.zeros(n), uv, np.full(n, smoothing))
    levels = device_levels(m)
    fn = lambda u, v: (ref_lookup(levels, tiles, np.column_stack([u, v]), smoothing),)  # noqa: E731
    (fd_u,), (fd_v,) = central_fd(fn, uv[:, 0], uv[:, 1], 1e-6)
    assert np.abs(fd_u).max() > 1.0  # the test points see real slope changes
    # float32 frac(uv * tiles) places the point to ~4e-6 texel; the derivative along u changes
    # with the v fraction by up to ~res * tiles * 0.5 per texel: relative errors near 1e-5
    assert_close(du, fd_u, 1e-4, "dslope_du")
    assert_close(dv, fd_v, 1e-4, "dslope_dv")
    np.testing.assert_allclose(s, fn(uv[:, 0], uv[:, 1])[0], atol=2e-6)


def test_host_lookup_twin_matches(rng):
    m = random_map(rng, 11, 6, tiles=2.0)
    uv = rng.uniform(-1.0, 2.0, (500, 2))
    for sm in (0.0, 0.3, 1.0):
        s, _, _ = m.slope(uv, sm)
        ref = ref_lookup([a.copy() for a in m.pyramid.slopes], 2.0, uv, sm)
        np.testing.assert_allclose(s, ref, atol=1e-12)


# ---- device frame -------------------------------------------------------------------------------


def run_frame(cl_env, prog, maps, uv, smoothing, geom, exact, kernel="nm_frame_test"):
    n = len(uv)
    g = np.stack([f4(a) for a in geom[1:]], axis=1).reshape(-1, 4)  # n, dpdu, dpdv, dndu, dndv, d2uu, d2uv
    out = np.zeros((9 * n, 4), np.float32)
    if kernel == "nm_frame_test":
        infos, texels, _ = nm_upload.pack_normalmaps(maps)
        query = f4(np.column_stack([uv, np.full(n, smoothing)]))
        run(cl_env, prog, kernel, n, infos, texels, np.zeros(n, np.int32), query, g, np.int32(exact), out, np.int32(n))
    else:
        run(cl_env, prog, kernel, n, g, np.int32(exact), out, np.int32(n))
    return out.reshape(n, 9, 4)[..., :3].astype(np.float64)


FRAME_NAMES = ["n", "s", "t", "dn_du", "dn_dv", "ds_du", "ds_dv", "dt_du", "dt_dv"]


def fd_frame(kind, rot, uv, frame_fn, frozen):
    """(n, s, t) at uv and their central differences along u and v (float64).

    frozen: hold dp_du at its value at the point (the reference's convention, second derivatives
    of p ignored); otherwise the true derivative of the construction on the shape.
    """
    u0, v0 = uv[:, 0], uv[:, 1]
    dpdu0 = shape_geometry(kind, u0, v0, rot)[2]

    def fn(u, v):
        _, n, dpdu = shape_geometry(kind, u, v, rot)[:3]
        return frame_fn(n, dpdu0 if frozen else dpdu, u, v)

    du, dv = central_fd(fn, u0, v0, 1e-6)
    return list(fn(u0, v0)) + [du[0], dv[0], du[1], dv[1], du[2], dv[2]]


def check_frame(dev, ref, names, tol):
    for k, name in enumerate(FRAME_NAMES):
        if name in names:
            assert_close(dev[:, k], ref[k], tol, name)


@pytest.mark.parametrize("kind", ["rectangle", "sphere", "cylinder"])
@pytest.mark.parametrize("tiles", [1.0, 3.0])
def test_frame_derivatives_match_finite_differences(cl_env, prog, rng, kind, tiles):
    m = random_map(rng, 24, 16, std=0.15, tiles=tiles)
    rot = random_rotation(rng)
    uv = rng.uniform(0.0, 1.0, (600, 2))
    uv = uv[away_from_kinks(m, uv, 0.0) & (uv[:, 1] > 0.1) & (uv[:, 1] < 0.9)].astype(np.float32).astype(np.float64)
    assert len(uv) > 100
    levels = device_levels(m)

    def mapped(n, dpdu, u, v):
        return ref_frame(n, dpdu, ref_lookup(levels, tiles, np.column_stack([u, v]), 0.0))

    geom = shape_geometry(kind, uv[:, 0], uv[:, 1], rot)
    # the test's own analytic shape derivatives are right
    (fd_pu, fd_nu, fd_dpdu_u), (fd_pv, fd_nv, fd_dpdu_v) = central_fd(
        lambda u, v: [shape_geometry(kind, u, v, rot)[i] for i in (0, 1, 2)], uv[:, 0], uv[:, 1], 1e-6
    )
    pairs = ((fd_pu, 2), (fd_pv, 3), (fd_nu, 4), (fd_nv, 5), (fd_dpdu_u, 6), (fd_dpdu_v, 7))
    for fd, k in pairs:
        assert_close(geom[k], fd, 1e-7, "shape formulas")

    true_fd = fd_frame(kind, rot, uv, mapped, frozen=False)
    frozen_fd = fd_frame(kind, rot, uv, mapped, frozen=True)
    exact = run_frame(cl_env, prog, [m], uv, 0.0, geom, exact=1)
    plain = run_frame(cl_env, prog, [m], uv, 0.0, geom, exact=0)
    tol = 2e-4  # float32 frac(uv * tiles): see test_slope_derivatives_match_finite_differences
    check_frame(exact, true_fd, FRAME_NAMES, tol)
    check_frame(plain, frozen_fd, FRAME_NAMES, tol)
    if kind in ("rectangle", "cylinder"):
        # the normal and its derivatives need no second derivatives of p here
        check_frame(plain, true_fd, ["n", "s", "t", "dn_du", "dn_dv"] + (FRAME_NAMES if kind == "rectangle" else []), tol)
    else:
        # on the sphere the base frame turns about n along u, and the mapped normal with it
        gap = np.linalg.norm(true_fd[3] - frozen_fd[3], axis=-1)
        assert gap.max() > 100 * tol
    for d in exact[:, 3:], plain[:, 3:]:
        assert np.all(np.isfinite(d))
    # frames are orthonormal and right-handed
    np.testing.assert_allclose(np.sum(exact[:, 0] * exact[:, 1], -1), 0.0, atol=1e-6)
    np.testing.assert_allclose(np.cross(exact[:, 0], exact[:, 1]), exact[:, 2], atol=1e-6)


@pytest.mark.parametrize("kind", ["sphere", "cylinder"])
def test_base_frame_derivatives_match_finite_differences(cl_env, prog, rng, kind):
    rot = random_rotation(rng)
    uv = rng.uniform([0.0, 0.1], [1.0, 0.9], (200, 2))
    geom = shape_geometry(kind, uv[:, 0], uv[:, 1], rot)
    base = lambda n, dpdu, u, v: ref_base_frame(n, dpdu)  # noqa: E731
    plain = run_frame(cl_env, prog, [], uv, 0.0, geom, exact=0, kernel="base_frame_test")
    exact = run_frame(cl_env, prog, [], uv, 0.0, geom, exact=1, kernel="base_frame_test")
    check_frame(plain, fd_frame(kind, rot, uv, base, frozen=True), FRAME_NAMES, 1e-5)
    check_frame(exact, fd_frame(kind, rot, uv, base, frozen=False), FRAME_NAMES, 1e-5)


def test_base_frame_without_tangent_stays_orthonormal(cl_env, prog, rng):
    n = normalize(rng.normal(size=(64, 3)))
    dndu, dndv = rng.normal(size=(2, 64, 3))
    dndu -= n * np.sum(n * dndu, -1, keepdims=True)
    dndv -= n * np.sum(n * dndv, -1, keepdims=True)
    dpdu = np.zeros_like(n)  # a sphere pole: no tangent direction at all
    dpdu[32:] = n[32:] * 3.0  # a tangent along the normal
    z = np.zeros_like(n)
    f = run_frame(cl_env, prog, [], np.zeros((64, 2)), 0.0, (z, n, dpdu, z, dndu, dndv, z, z), exact=0, kernel="base_frame_test")
    assert np.all(np.isfinite(f))
    np.testing.assert_allclose(np.einsum("nki,nli->nkl", f[:, :3], f[:, :3]), np.broadcast_to(np.eye(3), (64, 3, 3)), atol=1e-6)
    np.testing.assert_allclose(np.cross(f[:, 0], f[:, 1]), f[:, 2], atol=1e-6)
    # first-order orthonormality: n . ds = -s . dn, n . dt = -t . dn
    for ds, dt, dn in ((f[:, 5], f[:, 7], dndu), (f[:, 6], f[:, 8], dndv)):
        np.testing.assert_allclose(np.sum(f[:, 0] * ds, -1), -np.sum(f[:, 1] * dn, -1), atol=1e-5)
        np.testing.assert_allclose(np.sum(f[:, 0] * dt, -1), -np.sum(f[:, 2] * dn, -1), atol=1e-5)


# ---- device LEAN --------------------------------------------------------------------------------


def run_lean(cl_env, prog, maps, uv, smoothing):
    infos, texels, moments = nm_upload.pack_normalmaps(maps)
    n = len(uv)
    out = np.zeros((2 * n, 4), np.float32)
    query = f4(np.column_stack([uv, smoothing]))
    run(cl_env, prog, "nm_lean_test", n, infos, texels, moments, np.zeros(n, np.int32), query, out, np.int32(n))
    return out[0::2, :2].astype(np.float64), out[1::2, :3].astype(np.float64)


def test_lean_on_device(cl_env, prog, rng):
    a, b = rng.normal(0.0, 0.15, (2, 16, 24))
    s = np.stack([a, -0.5 * a + 0.3 * b], -1)  # negatively correlated, like the waves map
    m = pyramid.normalmap_from_normals(convert.slopes_to_normals(s), tiles=2.0)
    level0 = device_levels(m)[0].reshape(-1, 2)
    # smoothing 1: the global mean and covariance, wherever it is asked
    uv = rng.uniform(0.0, 1.0, (50, 2))
    mu, sig = run_lean(cl_env, prog, [m], uv, np.ones(50))
    cov = np.cov(level0.T, bias=True)
    np.testing.assert_allclose(mu, np.broadcast_to(level0.mean(0), mu.shape), atol=1e-7)
    np.testing.assert_allclose(sig, np.broadcast_to([cov[0, 0], cov[0, 1], cov[1, 1]], sig.shape), rtol=2e-5)
    assert sig[0, 1] < -0.005
    # smoothing 0 at texel centres: zero variance, floored, never a NaN for the Gaussian sampling
    xy = np.stack([rng.integers(0, 24, 50), rng.integers(0, 16, 50)], -1)
    centres = (xy + 0.5) / np.array([24, 16]) / 2.0  # tiles = 2
    mu, sig = run_lean(cl_env, prog, [m], centres, np.zeros(50))
    np.testing.assert_allclose(mu, m.pyramid.slopes[0][xy[:, 1], xy[:, 0]], atol=1e-7)
    assert np.all(sig[:, [0, 2]] >= np.float32(FLOOR)) and np.all(sig[:, [0, 2]] < 1e-8)
    rho = sig[:, 1] / np.sqrt(sig[:, 0] * sig[:, 2])
    assert np.all(np.isfinite(rho)) and np.all(np.abs(rho) <= 1.0)
    # fractional levels anywhere: the moments of the blended levels, recentred
    uv = rng.uniform(0.0, 1.0, (200, 2))
    for sm in (0.3, 0.75):
        mu, sig = run_lean(cl_env, prog, [m], uv, np.full(200, sm))
        mu_ref = ref_lookup(device_levels(m), 2.0, uv, sm, float32=True)
        e = ref_lookup(device_levels(m, "moments"), 2.0, uv, sm, float32=True)
        var = np.maximum(np.stack([e[:, 0] - mu_ref[:, 0] ** 2, e[:, 2] - mu_ref[:, 1] ** 2], -1), FLOOR)
        np.testing.assert_allclose(mu, mu_ref, atol=2e-6)
        np.testing.assert_allclose(sig[:, [0, 2]], var, rtol=1e-3, atol=2e-7)
        np.testing.assert_allclose(sig[:, 1], e[:, 1] - mu_ref[:, 0] * mu_ref[:, 1], atol=2e-7)
    host_mu, host_sigma = m.lean(0.75, uv)  # the host twin, for host-side references
    np.testing.assert_allclose(host_mu, mu, atol=2e-6)
    np.testing.assert_allclose(host_sigma[:, [0, 1, 1], [0, 1, 0]], sig[:, [0, 2, 1]], rtol=1e-3, atol=2e-7)


# ---- a scene's maps -----------------------------------------------------------------------------


def test_scene_normalmaps_share_sources_and_apply_blur_keys(tmp_path, rng):
    from causticl.normalmaps.procedural import gaussian_normalmap, write_normalmap_exr
    from causticl.scene.model import AnimationKey, Material, NormalMap, Scene

    write_normalmap_exr(tmp_path / "m.exr", convert.slopes_to_normals(rng.normal(0.0, 0.1, (8, 12, 2))))
    recipe = {"kind": "gaussian", "slope_std": 0.2, "correlation_length": 2.0, "resolution": 16, "tileable": True}
    scene = Scene(
        materials=[
            Material(kind="conductor", normalmap=NormalMap(filename="m.exr", tiles=2.0)),
            Material(kind="diffuse"),
            Material(kind="dielectric", normalmap=NormalMap(procedural=recipe)),
            Material(kind="conductor", normalmap=NormalMap(filename=str(tmp_path / "m.exr"), tiles=5.0)),
        ],
        animation=[AnimationKey(target="normalmap:2", kind="blur", blur_start=0.5, blur_per_frame=0.5)],
        path=tmp_path / "scene.toml",
    )
    cache: dict = {}
    texel_count = sum(w * h for w, h in pyramid.level_sizes(12, 8)) + sum(w * h for w, h in pyramid.level_sizes(16, 16))
    rest = gaussian_normalmap(0.2, 2.0, 16, tileable=True)
    stds = []
    for frame in (0, 3):
        infos, texels, moments, index = nm_upload.scene_normalmaps(scene, frame, cache)
        assert index == {0: 0, 2: 1, 3: 2}
        assert list(infos["tiles"]) == [2.0, 1.0, 5.0] and texels.shape == (texel_count, 4)
        assert infos[2]["level_offset0"][0] == infos[0]["level_offset0"][0]  # one file, one pyramid
        off = infos[1]["level_offset0"][0]
        stds.append(texels[off : off + 256, :2].std(axis=0))
    # blur radius 0.5 at frame 0 and 2.0 at frame 3 (wrapping: the recipe is tileable)
    from causticl.normalmaps.procedural import blur_normalmap

    for k, r in enumerate((0.5, 2.0)):
        n = blur_normalmap(rest, r, wrap=True).astype(np.float64)
        want = (-n[..., :2] / n[..., 2:]).reshape(-1, 2).std(axis=0)
        np.testing.assert_allclose(stds[k], want, rtol=1e-5)
    assert np.all(stds[1] < stds[0])
    assert len(cache) == 2
