"""Mitsuba 3's `bumpmap` (kernels/scene/bumpmap.h, the height's gradient in kernels/scene/texture.h)
against Mitsuba 3 `scalar_rgb` and a float64 numpy model: the bitmap gradient (eval_1_grad, with
to_uv, luminance and sRGB decoding, nearest lookups), the tilted shading frame at random
differential geometry (tilted and stretched dp_du / dp_dv, a shading normal off the geometric
one), and the nested BSDF evaluated and sampled in it, with Mitsuba's side test and
shadow-terminator factor, for diffuse, plastic, rough plastic, rough conductor and rough
dielectric lobes, both nestings of twosided, and the flip_invalid_normals and
use_shadowing_function options. Materials come from the XML loader and the host's packing
(upload/materials.py), so both nestings of twosided are read as a file gives them."""

from __future__ import annotations

import zlib
from pathlib import Path

import numpy as np
import pytest
from kernel_harness import build, run
from test_bsdf import ALL_FEATURES

from causticl.scene import load_scene
from causticl.upload import materials

mi = pytest.importorskip("mitsuba")
mi.set_variant("scalar_rgb")
oiio = pytest.importorskip("OpenImageIO")

pytestmark = pytest.mark.filterwarnings("ignore::pyopencl.RepeatedKernelRetrieval")

# Both renderers work in float32; the values compared are smooth in the inputs wherever the
# queries keep MARGIN from a discontinuity (a texel edge, where the bilinear gradient jumps, and
# the sign tests of the frame and of the side test), so they agree to rounding.
RTOL = 2e-4
ATOL = 2e-6
MARGIN = 2e-3
# The frame normal against the float64 model (float32 cross products of tangents up to 3 long).
NORMAL_ATOL = 2e-5
QUERIES = 96


def _write_exr(path: Path, h: np.ndarray) -> None:
    out = oiio.ImageOutput.create(str(path))
    spec = oiio.ImageSpec(h.shape[1], h.shape[0], 1, "float")
    spec.channelnames = ("Y",)
    out.open(str(path), spec)
    out.write_image(np.ascontiguousarray(h, np.float32)[..., None])  # (H, W, 1): OIIO misreads a 2-D array
    out.close()


def _write_png(path: Path, rgb8: np.ndarray) -> None:
    out = oiio.ImageOutput.create(str(path))
    out.open(str(path), oiio.ImageSpec(rgb8.shape[1], rgb8.shape[0], 3, "uint8"))
    out.write_image(rgb8)
    out.close()


@pytest.fixture(scope="module")
def heights(tmp_path_factory):
    """A one-channel linear EXR (7 x 5) and an sRGB 8-bit colour PNG (6 x 9): Mitsuba takes the
    channel of the first and the luminance of the decoded second."""
    d = tmp_path_factory.mktemp("bump")
    rng = np.random.default_rng(7)
    _write_exr(d / "h.exr", rng.random((5, 7)))
    _write_png(d / "c.png", rng.integers(0, 256, (9, 6, 3), dtype=np.uint8))
    return d


@pytest.fixture(scope="module")
def bump_prog(cl_env):
    src = (Path(__file__).resolve().parent / "cl" / "bumpmap_test.cl").read_text()
    defines = dict.fromkeys(ALL_FEATURES + ("HAS_TEXTURES", "HAS_BUMPMAP"), 1)
    return build(cl_env, src, defines, name="tests/bumpmap_test.cl")


def _scene_with(folder: Path, bsdf: str):
    """The loaded scene of one rectangle with the given BSDF element."""
    p = folder / "s.xml"
    p.write_text(f'<scene version="3.0.0"><shape type="rectangle">{bsdf}</shape></scene>')
    return load_scene(p)


def _packed(sc):
    textures = materials.texture_arrays(sc)
    tables, table_index = materials.bsdf_tables(sc)
    mats = materials.material_array(sc, textures, {}, table_index)
    return mats, textures, tables


def _f4(a) -> np.ndarray:
    a = np.asarray(a, np.float64).reshape(-1, a.shape[-1] if np.ndim(a) > 1 else np.size(a))
    out = np.zeros((len(a), 4), np.float32)
    out[:, : a.shape[1]] = a
    return out


# ---- the gradient ----

TEXTURES = {
    "exr": '<texture type="bitmap"><string name="filename" value="{d}/h.exr"/><boolean name="raw" value="true"/></texture>',
    "png srgb": '<texture type="bitmap"><string name="filename" value="{d}/c.png"/></texture>',
    "png raw, to_uv": ('<texture type="bitmap"><string name="filename" value="{d}/c.png"/><boolean name="raw" value="true"/>'
                       '<transform name="to_uv"><scale x="2" y="3"/><rotate z="1" angle="30"/><translate x="0.2" y="-0.4"/></transform></texture>'),
    "nearest": ('<texture type="bitmap"><string name="filename" value="{d}/h.exr"/><boolean name="raw" value="true"/>'
                '<string name="filter_type" value="nearest"/></texture>'),
}


@pytest.mark.parametrize("name", list(TEXTURES))
def test_gradient_matches_mitsuba_eval_1_grad(cl_env, bump_prog, heights, name):
    tex = TEXTURES[name].format(d=heights)
    scale = -0.7
    sc = _scene_with(heights, f'<bsdf type="bumpmap">{tex}<float name="scale" value="{scale}"/><bsdf type="diffuse"/></bsdf>')
    textures = materials.texture_arrays(sc)
    rng = np.random.default_rng(11)
    uv = rng.uniform(-1.0, 2.0, (200, 2))
    q = np.zeros((len(uv), 4), np.float32)
    q[:, :2], q[:, 2] = uv, textures.bump[0]
    out = np.zeros((len(uv), 2), np.float32)
    run(cl_env, bump_prog, "grad_query", len(uv), textures.infos, textures.texels, q, out, np.int32(len(uv)))
    mtex = mi.load_string(f'<texture version="3.0.0" {tex[len("<texture "):]}'.replace("{d}", str(heights)))
    si = mi.SurfaceInteraction3f()
    want = []
    for u, v in uv:
        si.uv = mi.Point2f(float(u), float(v))
        want.append(np.array(mtex.eval_1_grad(si), np.float64) * scale)
    want = np.array(want)
    if name == "nearest":
        assert np.all(out == 0.0) and np.all(want == 0.0)
        return
    assert np.abs(want).max() > 1.0  # the maps do vary
    # Texel edges (where the gradient jumps) in the transformed uv, as Mitsuba computes it.
    info = textures.infos[textures.bump[0]]
    m = np.array([info["uv_row0"][:3], info["uv_row1"][:3]], np.float64)
    tuv = uv @ m[:, :2].T + m[:, 2]
    pos = tuv * [info["width"], info["height"]] - 0.5
    frac = pos - np.floor(pos)
    ok = np.all((frac > MARGIN) & (frac < 1 - MARGIN), axis=1)
    assert ok.sum() > 150
    np.testing.assert_allclose(out[ok], want[ok], rtol=RTOL, atol=1e-4 * np.abs(want).max())


# ---- the frame, eval and sample ----

NESTED = {
    "diffuse": '<bsdf type="diffuse"><rgb name="reflectance" value="0.6, 0.5, 0.4"/></bsdf>',
    "plastic": '<bsdf type="plastic"><rgb name="diffuse_reflectance" value="0.3, 0.4, 0.5"/><float name="int_ior" value="1.6"/></bsdf>',
    "roughplastic": '<bsdf type="roughplastic"><string name="distribution" value="ggx"/><float name="alpha" value="0.3"/></bsdf>',
    "roughconductor": '<bsdf type="roughconductor"><string name="material" value="Au"/><float name="alpha" value="0.2"/></bsdf>',
    "roughdielectric": '<bsdf type="roughdielectric"><float name="alpha" value="0.3"/><float name="int_ior" value="1.4"/></bsdf>',
}


def _bump(nested: str, tex: str, scale: float = 0.35, options: str = "") -> str:
    return f'<bsdf type="bumpmap">{tex}<float name="scale" value="{scale}"/>{options}{nested}</bsdf>'


def _twosided(inner: str) -> str:
    return f'<bsdf type="twosided">{inner}</bsdf>'


CASES = {
    **{k: _bump(v, TEXTURES["exr"]) for k, v in NESTED.items()},
    "diffuse, srgb luminance, to_uv": _bump(NESTED["diffuse"], TEXTURES["png raw, to_uv"], scale=0.05),
    "diffuse, no flip, no shadowing": _bump(NESTED["diffuse"], TEXTURES["exr"], scale=0.6,
                                            options='<boolean name="flip_invalid_normals" value="false"/><boolean name="use_shadowing_function" value="false"/>'),
    "diffuse, no flip": _bump(NESTED["diffuse"], TEXTURES["exr"], scale=0.6, options='<boolean name="flip_invalid_normals" value="false"/>'),
    "twosided(bumpmap(diffuse))": _twosided(_bump(NESTED["diffuse"], TEXTURES["exr"])),
    "bumpmap(twosided(diffuse))": _bump(_twosided(NESTED["diffuse"]), TEXTURES["exr"]),
    "twosided(bumpmap(plastic))": _twosided(_bump(NESTED["plastic"], TEXTURES["exr"], scale=-0.4)),
    "bumpmap(twosided(roughplastic))": _bump(_twosided(NESTED["roughplastic"]), TEXTURES["exr"], scale=-0.4),
    "twosided(bumpmap(diffuse)), no flip": _twosided(_bump(NESTED["diffuse"], TEXTURES["exr"], scale=0.6,
                                                           options='<boolean name="flip_invalid_normals" value="false"/>')),
}


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _geometry(rng, n: int, aligned: bool):
    """Random differential geometry: a shading normal, a geometric one up to ~17 degrees off it,
    dp_du and dp_dv of lengths 0.5-3 with components along the normal; `aligned`: the shading
    frame is the world's axes (ns = z, dp_du along x), where Mitsuba's tilted tangent is defined
    the same way in both renderers and samples can be compared."""
    if aligned:
        ns = np.tile([0.0, 0.0, 1.0], (n, 1))
        dpdu = np.c_[rng.uniform(0.5, 3.0, n), np.zeros(n), rng.uniform(-0.5, 0.5, n)]
    else:
        ns = _unit(rng.normal(size=(n, 3)))
        dpdu = rng.normal(size=(n, 3)) * rng.uniform(0.5, 3.0, (n, 1))
    ng = _unit(ns + 0.3 * rng.normal(size=(n, 3)) * (rng.random((n, 1)) < 0.5))
    ng[np.einsum("ij,ij->i", ng, ns) < 0.2] = ns[np.einsum("ij,ij->i", ng, ns) < 0.2]
    t = _unit(np.cross(ns, dpdu))
    dpdv = (t + 0.4 * rng.normal(size=(n, 3))) * rng.uniform(0.5, 3.0, (n, 1))
    return ns, ng, dpdu, dpdv


def _np_frame(ns, ng, dpdu, dpdv, g, wi, flip: bool, mirror: bool):
    """Mitsuba's BumpMap::frame in float64, written its own way (in the local coordinates of the
    untilted shading frame, twosided(bumpmap) as wi mirrored in them): the world normal the
    nested BSDF sees, the untilted normal's side (+1, or -1 where twosided mirrored), and the
    margins of its sign decisions."""
    s0 = _unit(dpdu - ns * (ns @ dpdu))
    t0 = np.cross(ns, s0)
    to_local = np.array([s0, t0, ns])
    wl = to_local @ wi
    side = 1.0
    if mirror and wl[2] < 0:
        wl[2], side = -wl[2], -1.0
    du = dpdu + ns * (g[0] - ns @ dpdu)
    dv = dpdv + ns * (g[1] - ns @ dpdv)
    n = np.cross(du, dv)
    n /= np.linalg.norm(n)
    margins = [abs(ng @ n), abs(wl[2]) if mirror else 1.0]
    if ng @ n < 0:
        n = -n
    nl = to_local @ n
    if flip:
        margins.append(abs(wl[2] * (wl @ nl)))
        if wl[2] * (wl @ nl) <= 0:
            nl = np.array([-nl[0], -nl[1], nl[2]])
    if side < 0:
        nl = np.array([nl[0], nl[1], -nl[2]])
    return to_local.T @ nl, side, margins


def _mitsuba_si(ns, ng, dpdu, dpdv, uv, wi):
    s0 = _unit(dpdu - ns * (ns @ dpdu))
    t0 = np.cross(ns, s0)
    si = mi.SurfaceInteraction3f()
    si.n = mi.Normal3f(*map(float, ng))
    si.sh_frame = mi.Frame3f(mi.Vector3f(*map(float, s0)), mi.Vector3f(*map(float, t0)), mi.Vector3f(*map(float, ns)))
    si.dp_du, si.dp_dv = mi.Vector3f(*map(float, dpdu)), mi.Vector3f(*map(float, dpdv))
    si.uv = mi.Point2f(*map(float, uv))
    si.wi = mi.Vector3f(*map(float, np.array([s0, t0, ns]) @ wi))
    return si, np.array([s0, t0, ns])


def _query(cl_env, bump_prog, heights, case: str, aligned: bool, seed: int):
    xml = CASES[case].format(d=heights)
    sc = _scene_with(heights, xml)
    mats, textures, tables = _packed(sc)
    rng = np.random.default_rng(seed)
    n = QUERIES
    ns, ng, dpdu, dpdv = _geometry(rng, n, aligned)
    uv = rng.uniform(-1.0, 2.0, (n, 2))
    wi, wo = _unit(rng.normal(size=(n, 3))), _unit(rng.normal(size=(n, 3)))
    twosided = "twosided" in case
    if not twosided:  # a one-sided surface is seen from the front
        wi *= np.sign(np.einsum("ij,ij->i", wi, ng))[:, None]
    rnd = rng.random((n, 3))
    geom = np.zeros((n, 8, 4), np.float32)
    for k, a in enumerate((ns, ng, dpdu, dpdv)):
        geom[:, k, :3] = a
    geom[:, 4, :2], geom[:, 5, :3], geom[:, 6, :3], geom[:, 7, :3] = uv, wi, wo, rnd
    out = np.zeros((n, 5, 4), np.float32)
    run(cl_env, bump_prog, "bump_query", n, mats, textures.infos, textures.texels, tables, np.zeros(n, np.int32),
        geom.reshape(-1, 4), out.reshape(-1, 4), np.int32(n))
    bsdf = mi.load_string(xml.replace("<bsdf ", '<bsdf version="3.0.0" ', 1))
    mtex = mi.load_string(TEXTURES["exr" if "to_uv" not in case else "png raw, to_uv"].format(d=heights).replace("<texture ", '<texture version="3.0.0" ', 1))
    scale = sc.materials[0].bumpmap.scale
    info = textures.infos[textures.bump[0]]
    m = np.array([info["uv_row0"][:3], info["uv_row1"][:3]], np.float64)
    return dict(sc=sc, bsdf=bsdf, mtex=mtex, scale=scale, m=m, info=info, n=n, ns=ns, ng=ng, dpdu=dpdu, dpdv=dpdv, uv=uv, wi=wi, wo=wo,
                rnd=rnd, out=out, flip="no flip" not in case, mirror=case.startswith("twosided("))


class Reference:
    """Query i of a _query as both references see it: Mitsuba's interaction (si, and its
    to_local matrix), the float64 frame normal, the side of the untilted normal, and the margins
    of the frame's and the texel lookup's discontinuities (`margin(wo)` adds the side tests of a
    direction wo)."""

    def __init__(self, q: dict, i: int):
        self.q, self.i = q, i
        ns, wi = q["ns"][i], q["wi"][i]
        self.si, self.to_local = _mitsuba_si(ns, q["ng"][i], q["dpdu"][i], q["dpdv"][i], q["uv"][i], wi)
        g = np.array(q["mtex"].eval_1_grad(self.si), np.float64) * q["scale"]
        self.n, self.side, margins = _np_frame(ns, q["ng"][i], q["dpdu"][i], q["dpdv"][i], g, wi, q["flip"], q["mirror"])
        pos = (q["uv"][i] @ q["m"][:, :2].T + q["m"][:, 2]) * [q["info"]["width"], q["info"]["height"]] - 0.5
        frac = pos - np.floor(pos)
        self.margins = margins + list(frac) + list(1 - frac) + [abs(wi @ self.n)]

    def margin(self, wo) -> float:
        return min(self.margins + [abs(wo @ self.q["ns"][self.i]), abs(wo @ self.n)])

    def local(self, wo):
        return mi.Vector3f(*map(float, self.to_local @ wo))


@pytest.mark.parametrize("case", list(CASES))
def test_frame_and_eval_match_mitsuba(cl_env, bump_prog, heights, case):
    q = _query(cl_env, bump_prog, heights, case, aligned=False, seed=zlib.crc32(case.encode()) % 1000)
    ctx = mi.BSDFContext()
    checked = 0
    nonzero = 0
    for i in range(q["n"]):
        ref, wo = Reference(q, i), q["wo"][i]
        if ref.margin(wo) < MARGIN:
            continue
        checked += 1
        np.testing.assert_allclose(q["out"][i, 0, :3], ref.n, atol=NORMAL_ATOL, err_msg=f"query {i}: frame normal")
        # n0 as bump_frame reports it: the untilted normal (mirrored on a twosided back side) in the tilted frame.
        np.testing.assert_allclose(q["out"][i, 2, 2], ref.side * (q["ns"][i] @ ref.n), atol=NORMAL_ATOL)
        want = np.array(q["bsdf"].eval(ctx, ref.si, ref.local(wo)), np.float64)
        want_pdf = float(q["bsdf"].pdf(ctx, ref.si, ref.local(wo)))
        nonzero += bool(want.max() > 0)
        np.testing.assert_allclose(q["out"][i, 1, :3], want, rtol=RTOL, atol=ATOL * max(1.0, want.max()), err_msg=f"query {i}: eval")
        np.testing.assert_allclose(q["out"][i, 1, 3], want_pdf, rtol=RTOL, atol=ATOL * max(1.0, want_pdf), err_msg=f"query {i}: pdf")
    assert checked > 0.6 * q["n"], checked
    assert nonzero > 0.15 * q["n"], nonzero


@pytest.mark.parametrize("case", ["diffuse", "roughplastic", "twosided(bumpmap(diffuse))", "bumpmap(twosided(diffuse))", "diffuse, no flip, no shadowing"])
def test_samples_match_mitsuba(cl_env, bump_prog, heights, case):
    """Same random numbers, where the untilted frame is the world's: there Mitsuba's tangent of
    the tilted frame is dp_du projected, as here (elsewhere it differs by a turn about n, and on
    the back of twosided(bumpmap(...)) by a mirror image, which no isotropic lobe sees but the
    sampled direction does: test_sample_weights_are_mitsubas_eval_over_pdf covers those)."""
    q = _query(cl_env, bump_prog, heights, case, aligned=True, seed=5 + len(case))
    ctx = mi.BSDFContext()
    checked = live = eligible = 0
    for i in range(q["n"]):
        if q["mirror"] and q["wi"][i] @ q["ns"][i] < 0:
            continue
        eligible += 1
        ref, r = Reference(q, i), q["rnd"][i]
        bs, w = q["bsdf"].sample(ctx, ref.si, float(r[0]), mi.Point2f(float(r[1]), float(r[2])))
        w = np.array(w, np.float64)
        wo = ref.to_local.T @ np.array(bs.wo, np.float64)
        if min(ref.margin(wo), abs(r[0] - 0.5)) < MARGIN:
            continue
        checked += 1
        weight = q["out"][i, 4, :3].astype(np.float64)
        np.testing.assert_allclose(weight, w, rtol=1e-3, atol=1e-6, err_msg=f"query {i}: sample weight")
        if w.max() > 0:
            live += 1
            np.testing.assert_allclose(q["out"][i, 3, :3], wo, atol=1e-4, err_msg=f"query {i}: sampled direction")
    assert checked > 0.5 * eligible and live > 0.2 * eligible and eligible > 0.4 * q["n"], (checked, live, eligible)


@pytest.mark.parametrize("case", [c for c in CASES if "plastic" not in c or "rough" in c])
def test_sample_weights_are_mitsubas_eval_over_pdf(cl_env, bump_prog, heights, case):
    """At general geometry: each sampled direction's weight and pdf are Mitsuba's eval / pdf and
    pdf there (the smooth plastic is left out: its delta lobe has neither)."""
    q = _query(cl_env, bump_prog, heights, case, aligned=False, seed=50 + len(case))
    ctx = mi.BSDFContext()
    checked = 0
    for i in range(q["n"]):
        weight, pdf = q["out"][i, 4, :3].astype(np.float64), float(q["out"][i, 3, 3])
        wo = q["out"][i, 3, :3].astype(np.float64)
        ref = Reference(q, i)
        if not weight.max() > 0 or ref.margin(wo) < MARGIN:
            continue
        ev, mpdf = np.array(q["bsdf"].eval(ctx, ref.si, ref.local(wo)), np.float64), float(q["bsdf"].pdf(ctx, ref.si, ref.local(wo)))
        checked += 1
        np.testing.assert_allclose(pdf, mpdf, rtol=1e-3, err_msg=f"query {i}: pdf")
        np.testing.assert_allclose(weight, ev / mpdf, rtol=1e-3, atol=1e-6, err_msg=f"query {i}: weight")
    assert checked > 0.2 * q["n"], checked
