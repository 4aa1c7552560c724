"""Mitsuba 3's `plastic` (kernels/bsdf/plastic.h) lobe by lobe against Mitsuba 3 `scalar_rgb`
and float64 numpy: the host's per-material numbers (fdr_int, the specular sampling weight and
the texture means it rests on), eval and pdf of the diffuse lobe, samples of both lobes drawn
with the same random numbers, and the sampler against its own pdf and eval (lobe frequencies,
the cosine distribution, the directional albedo against quadrature)."""

from __future__ import annotations

import math
import types
from dataclasses import dataclass, replace
from typing import ClassVar

import numpy as np
import pytest
from test_bsdf import (  # noqa: F401  (bk is a fixture)
    DELTA,
    DIFFUSE,
    MI_TYPE_TO_FLAGS,
    ORACLE_ATOL,
    ORACLE_RTOL,
    SAMPLE_RTOL,
    SAMPLE_WO_ATOL,
    R,
    Samples,
    _hemisphere_quadrature,
    bk,
    direction,
    edge_incidences,
    np_fresnel_dielectric,
    seed_for,
    uniform_sphere,
)

from causticl.opencl import constants
from causticl.scene import ior, model
from causticl.upload import materials

mi = pytest.importorskip("mitsuba")
mi.set_variant("scalar_rgb")

pytestmark = pytest.mark.filterwarnings("ignore::pyopencl.RepeatedKernelRetrieval")

# Where Mitsuba's checkerboard is colour0 (both fractional coordinates below 1/2).
CHECKER_UV = (0.25, 0.25)


@dataclass(frozen=True, kw_only=True)
class Plastic:
    """One plastic, in the form both renderers take. specular None: the property left out, so
    that Mitsuba's default path (no specular texture, s_mean = 1) is the one tested. Keyword-only,
    so that test_roughplastic's RoughPlastic can put its interface first."""

    KIND: ClassVar[str] = "plastic"

    diffuse: tuple[float, float, float] = (0.5, 0.5, 0.5)
    specular: tuple[float, float, float] | None = None
    int_ior: float | str | None = None  # None: Mitsuba's default (polypropylene)
    ext_ior: float | str | None = None
    nonlinear: bool = False
    twosided: bool = False
    checker: bool = False  # diffuse_reflectance is Mitsuba's default checkerboard (0.4 / 0.2)

    def __str__(self) -> str:
        s = "checker" if self.checker else "d" + ",".join(f"{c:g}" for c in self.diffuse)
        if self.specular is not None:
            s += "-s" + ",".join(f"{c:g}" for c in self.specular)
        if self.int_ior is not None or self.ext_ior is not None:
            s += f"-ior{self.int_ior}/{self.ext_ior}"
        return s + ("-nonlinear" if self.nonlinear else "") + ("-twosided" if self.twosided else "")

    def model(self) -> model.Material:
        m = model.Material(kind=self.KIND, nonlinear=self.nonlinear, twosided=self.twosided, **self.interface())
        m.int_ior = ior.dielectric_ior(ior.DEFAULT_PLASTIC_INT_IOR if self.int_ior is None else self.int_ior)
        m.ext_ior = ior.dielectric_ior(ior.DEFAULT_EXT_IOR if self.ext_ior is None else self.ext_ior)
        if self.checker:
            m.reflectance = model.Texture(kind="checker", color0=np.full(3, 0.4), color1=np.full(3, 0.2))
        else:
            m.reflectance = model.Texture(kind="constant", value=np.array(self.diffuse, float))
        if self.specular is not None:
            m.specular_reflectance = np.array(self.specular, float)
        return m

    @property
    def base(self) -> np.ndarray:
        """The diffuse reflectance at the shading point (the checkerboard's at CHECKER_UV)."""
        return np.full(3, 0.4) if self.checker else np.array(self.diffuse, float)

    def material(self) -> np.ndarray:
        """The Material record exactly as the renderer packs it (upload.materials), with the
        harness's base colour (bsdf_test.cl passes Material.color as the evaluated texture)."""
        scene = types.SimpleNamespace(materials=[self.model()])
        pack = materials.texture_arrays(scene)
        rec = materials.material_array(scene, pack, {})
        rec["color"][0, :3] = self.base
        return rec

    def interface(self) -> dict:
        """The model.Material fields of a rough coating (none for the smooth one)."""
        return {}

    def mitsuba_interface(self) -> dict:
        """Mitsuba's properties of a rough coating (none for the smooth one)."""
        return {}

    def mitsuba_dict(self, **override) -> dict:
        """Mitsuba's dictionary (mitsuba_bsdf loads it); `override` replaces entries."""
        rgb = lambda v: {"type": "rgb", "value": list(v)}  # noqa: E731
        d: dict = {"type": self.KIND, **self.mitsuba_interface(), "nonlinear": self.nonlinear}
        d["diffuse_reflectance"] = {"type": "checkerboard"} if self.checker else rgb(self.diffuse)
        if self.specular is not None:
            d["specular_reflectance"] = rgb(self.specular)
        if self.int_ior is not None:
            d["int_ior"] = self.int_ior
        if self.ext_ior is not None:
            d["ext_ior"] = self.ext_ior
        d.update(override)
        return {"type": "twosided", "bsdf": d} if self.twosided else d


SPECS = [
    Plastic(),
    Plastic(diffuse=(0.1, 0.27, 0.36), int_ior=1.9),  # Mitsuba's documented "shiny" plastic
    Plastic(diffuse=(0.8, 0.3, 0.1), specular=(0.9, 0.7, 0.5), int_ior=1.5),
    Plastic(diffuse=(0.8, 0.3, 0.1), nonlinear=True),
    Plastic(diffuse=(0.9, 0.6, 0.2), int_ior=2.4, nonlinear=True),
    Plastic(diffuse=(0.95, 0.95, 0.95), int_ior="bk7", ext_ior="water", nonlinear=True),
    # a coating of lower index than the outside: total internal reflection seen from outside
    Plastic(diffuse=(0.5, 0.4, 0.3), int_ior=1.0, ext_ior=1.33),
    Plastic(diffuse=(0.3, 0.6, 0.9), twosided=True),
    Plastic(diffuse=(0.0, 0.0, 0.0)),  # black base: every sample is the coating's reflection
    Plastic(diffuse=(0.6, 0.5, 0.4), specular=(0.0, 0.0, 0.0)),  # untinted coating: never sampled
    Plastic(checker=True, specular=(0.7, 0.8, 0.9)),
]


_MI_CACHE: dict = {}


def mitsuba_bsdf(spec: Plastic):
    if spec not in _MI_CACHE:
        _MI_CACHE[spec] = mi.load_dict(spec.mitsuba_dict())
    return _MI_CACHE[spec]


def _mi_si(wi):
    si = mi.SurfaceInteraction3f()
    si.n = mi.Normal3f(0.0, 0.0, 1.0)
    si.sh_frame = mi.Frame3f(mi.Vector3f(0.0, 0.0, 1.0))
    si.uv = mi.Point2f(*CHECKER_UV)
    si.wi = mi.Vector3f(*map(float, wi))
    return si


def mitsuba_eval_pdf(spec, wi, wo):
    bsdf, ctx = mitsuba_bsdf(spec), mi.BSDFContext()
    ev, pdf = np.zeros((len(wo), 3)), np.zeros(len(wo))
    for i in range(len(wo)):
        si, w = _mi_si(wi[i]), mi.Vector3f(*map(float, wo[i]))
        ev[i] = bsdf.eval(ctx, si, w)
        pdf[i] = bsdf.pdf(ctx, si, w)
    return ev, pdf


def mitsuba_sample(spec, wi, rnd) -> Samples:
    bsdf, ctx = mitsuba_bsdf(spec), mi.BSDFContext()
    n = len(wi)
    s = Samples(np.zeros((n, 3)), np.zeros(n), np.zeros((n, 3)), np.zeros(n), np.zeros(n, np.int32))
    for i in range(n):
        bs, w = bsdf.sample(ctx, _mi_si(wi[i]), float(rnd[i, 0]), mi.Point2f(float(rnd[i, 1]), float(rnd[i, 2])))
        s.wo[i], s.pdf[i], s.weight[i], s.eta[i] = bs.wo, bs.pdf, w, bs.eta
        s.flags[i] = MI_TYPE_TO_FLAGS.get(int(bs.sampled_type), 0) if np.any(np.asarray(w) != 0) else 0
    return s


# ---- float64 references, written from plastic.cpp's formulas ----


def np_fdr(eta: float) -> float:
    """Fresnel's diffuse reflectance, by quadrature of the exact Fresnel equations over the
    cosine-weighted hemisphere (what Mitsuba's fits approximate)."""
    mu = (np.arange(200000) + 0.5) / 200000
    F, *_ = np_fresnel_dielectric(mu, eta)
    return float(np.sum(2.0 * mu * F) / len(mu))


def np_constants(spec: Plastic) -> tuple[float, float, float]:
    m = spec.model()
    eta = m.int_ior / m.ext_ior
    d_mean = 0.3 if spec.checker else float(np.mean(spec.diffuse))
    s_mean = 1.0 if spec.specular is None else float(np.mean(spec.specular))
    return eta, materials.fresnel_diffuse_reflectance(1.0 / eta), s_mean / (d_mean + s_mean)


def np_lobe_probability(spec: Plastic, cos_i):
    eta, _, w = np_constants(spec)
    f_i, *_ = np_fresnel_dielectric(np.abs(cos_i), eta)
    ws, wd = f_i * w, (1.0 - f_i) * (1.0 - w)
    with np.errstate(invalid="ignore", divide="ignore"):
        return ws / (ws + wd), f_i


def np_eval_pdf(spec: Plastic, wi, wo):
    """One-sided (or mirrored, for twosided) diffuse lobe, from the formulas."""
    wi, wo = np.array(wi, float), np.array(wo, float)
    if spec.twosided:
        flip = wi[:, 2] < 0
        wi[flip, 2] *= -1
        wo[flip, 2] *= -1
    eta, fdr, _ = np_constants(spec)
    ok = (wi[:, 2] > 0) & (wo[:, 2] > 0)
    f_i, *_ = np_fresnel_dielectric(np.abs(wi[:, 2]), eta)
    f_o, *_ = np_fresnel_dielectric(np.abs(wo[:, 2]), eta)
    base = spec.base
    albedo = base / (1.0 - base * fdr) if spec.nonlinear else base / (1.0 - fdr)
    ev = albedo[None, :] * (wo[:, 2] / np.pi * (1 - f_i) * (1 - f_o) / eta**2)[:, None]
    p_spec, _ = np_lobe_probability(spec, wi[:, 2])
    pdf = wo[:, 2] / np.pi * (1.0 - p_spec)
    return np.where(ok[:, None], ev, 0.0), np.where(ok, pdf, 0.0)


# ---- the host's per-material numbers ----


@pytest.mark.parametrize("eta", [1.0 / 1.49, 1.0 / 1.5, 1.0 / 2.4, 0.5, 1.33, 1.5, 2.4, 1.0 / 1.000277])
def test_fresnel_diffuse_reflectance_is_mitsubas(eta):
    ours = materials.fresnel_diffuse_reflectance(eta)
    # The fits' terms cancel to a tenth of their size; Mitsuba's float32 evaluation keeps ~1e-6 of it.
    assert ours == pytest.approx(mi.fresnel_diffuse_reflectance(eta), rel=1e-5, abs=1e-6)
    # and the fit is the integral it stands for (Mitsuba's stated accuracy: 0.1 % to 0.6 % below eta 2)
    assert ours == pytest.approx(np_fdr(eta), rel=0.01, abs=2e-3)


def test_texture_means_are_mitsubas(tmp_path):
    """The specular sampling weight rests on Texture::mean(): a colour's channel mean, a
    checkerboard's two colours, a bitmap's mean luminance after sRGB decoding (or raw)."""
    assert materials.texture_mean(model.Texture(kind="constant", value=np.array([0.2, 0.5, 0.8]))) == pytest.approx(
        mi.load_dict({"type": "rgb", "value": [0.2, 0.5, 0.8]}).mean(), rel=1e-6)
    chk = model.Texture(kind="checker", color0=np.array([0.9, 0.1, 0.3]), color1=np.array([0.2, 0.2, 0.7]))
    theirs = mi.load_dict({"type": "checkerboard", "color0": {"type": "rgb", "value": [0.9, 0.1, 0.3]},
                           "color1": {"type": "rgb", "value": [0.2, 0.2, 0.7]}}).mean()
    assert materials.texture_mean(chk) == pytest.approx(theirs, rel=1e-6)
    pixels = np.random.default_rng(4).integers(0, 256, (6, 5, 3), dtype=np.uint8)
    path = tmp_path / "t.png"
    mi.Bitmap(pixels).write(str(path))
    for raw in (False, True):
        ours = materials.texture_mean(model.Texture(kind="bitmap", filename=str(path), raw=raw))
        theirs = mi.load_dict({"type": "bitmap", "filename": str(path), "raw": raw}).mean()
        assert ours == pytest.approx(theirs, rel=1e-5), raw


@pytest.mark.parametrize("spec", SPECS, ids=str)
def test_packed_constants_are_mitsubas(spec):
    """eta, fdr_int and the specular sampling weight, against the values Mitsuba prints."""
    text = str(mitsuba_bsdf(replace(spec, twosided=False)))
    printed = {k: float(v) for k, v in (line.strip().rstrip(",").split(" = ") for line in text.splitlines()
                                         if line.strip().split(" = ")[0] in ("eta", "fdr_int", "specular_sampling_weight"))}
    eta, fdr, weight = (float(x) for x in spec.material()["eta"][0, :3])
    assert eta == pytest.approx(mi.traverse(mitsuba_bsdf(replace(spec, twosided=False)))["eta"], rel=1e-7)
    # Mitsuba prints six significant digits (and computes fdr_int in float32, see above)
    assert fdr == pytest.approx(printed["fdr_int"], rel=1e-5, abs=1e-6)
    assert weight == pytest.approx(printed["specular_sampling_weight"], rel=5e-6, abs=1e-6)
    assert bool(spec.material()["flags"][0] & constants.MAT_NONLINEAR) == spec.nonlinear


# ---- eval, pdf and sample against Mitsuba and float64 ----


def _directions(spec, n, rng):
    wi = uniform_sphere(n, rng)
    wo = uniform_sphere(n, rng)
    # A quarter of the pairs close to the coating's mirror direction, where the delta lobe is
    # (eval and pdf must not see it), a quarter at grazing angles, where F varies fastest.
    q = n // 4
    wo[:q] = wi[:q] * [-1, -1, 1] + 1e-3 * rng.normal(size=(q, 3))
    g = wo[q:2 * q]
    g[:, 2] = np.sign(g[:, 2]) * rng.uniform(0.0, 0.05, q)
    wo /= np.linalg.norm(wo, axis=1, keepdims=True)
    return np.float32(wi).astype(np.float64), np.float32(wo).astype(np.float64)


@pytest.mark.parametrize("spec", SPECS, ids=str)
def test_eval_and_pdf_match_mitsuba(bk, spec):
    rng = np.random.default_rng(seed_for(spec))
    n = 2000
    wi, wo = _directions(spec, n, rng)
    ev, pdf = bk.eval_pdf(spec.material(), wi, wo)
    ref_ev, ref_pdf = mitsuba_eval_pdf(spec, wi, wo)
    if spec.base.max() == 0.0:
        assert not ref_pdf.any()  # a black base is never sampled: all is the coating's reflection
    else:
        assert np.count_nonzero(ref_pdf) > n // 20, "the test pairs must exercise the lobe"
    np.testing.assert_allclose(ev, ref_ev, rtol=ORACLE_RTOL, atol=ORACLE_ATOL)
    np.testing.assert_allclose(pdf, ref_pdf, rtol=ORACLE_RTOL, atol=ORACLE_ATOL)
    np_ev, np_pdf = np_eval_pdf(spec, wi, wo)
    np.testing.assert_allclose(ev, np_ev, rtol=ORACLE_RTOL, atol=ORACLE_ATOL)
    np.testing.assert_allclose(pdf, np_pdf, rtol=ORACLE_RTOL, atol=ORACLE_ATOL)


@pytest.mark.parametrize("spec", SPECS, ids=str)
def test_sample_matches_mitsuba(bk, spec):
    """Same random numbers, same lobe, same direction, weight and pdf (for the delta lobe the
    discrete probability Mitsuba reports)."""
    rng = np.random.default_rng(seed_for(spec, "sample"))
    n = 2000
    wi = np.float32(uniform_sphere(n, rng)).astype(np.float64)
    rnd = np.float32(rng.random((n, 3))).astype(np.float64)
    ours = bk.sample(spec.material(), wi, rnd)
    ref = mitsuba_sample(spec, wi, rnd)
    # The lobe choice may differ only where u_lobe sits on the lobe probability to within
    # rounding, validity only where a direction sits on the horizon.
    p_spec, _ = np_lobe_probability(spec, wi[:, 2])
    edge = (np.abs(rnd[:, 0] - np.nan_to_num(p_spec)) < 1e-5) | (np.abs(wi[:, 2]) < 1e-3) | (np.abs(ref.wo[:, 2]) < 1e-3)
    # Mitsuba marks a failed sample by a zero weight only; a diffuse sample into the coating's
    # total internal reflection (F_o = 1) carries zero weight in both.
    live = ours.valid & np.any(ours.weight != 0, axis=1)
    assert ref.valid.sum() > n // 5
    assert np.all((live == ref.valid) | edge)
    both = live & ref.valid & ~edge
    assert np.all(ours.flags[both] == ref.flags[both])
    assert np.all(np.isin(ours.flags[ours.valid], [R | DELTA, R | DIFFUSE]))
    np.testing.assert_allclose(ours.eta[both], 1.0)
    assert np.max(np.abs(ours.wo - ref.wo)[both]) < SAMPLE_WO_ATOL
    np.testing.assert_allclose(ours.pdf[both], ref.pdf[both], rtol=SAMPLE_RTOL, atol=ORACLE_ATOL)
    np.testing.assert_allclose(ours.weight[both], ref.weight[both], rtol=SAMPLE_RTOL, atol=ORACLE_ATOL)
    delta = both & (ours.flags == (R | DELTA))
    diffuse = both & (ours.flags == (R | DIFFUSE))
    weight_spec = not (spec.specular is not None and max(spec.specular) == 0.0)
    assert delta.any() == weight_spec and (diffuse.any() or spec.base.max() == 0.0)
    # the delta lobe's weight from the formulas: tint F_i / P(specular)
    p, f_i = np_lobe_probability(spec, np.abs(wi[delta, 2]))
    tint = np.ones(3) if spec.specular is None else np.array(spec.specular)
    np.testing.assert_allclose(ours.weight[delta], tint[None, :] * (f_i / p)[:, None], rtol=SAMPLE_RTOL)
    np.testing.assert_allclose(ours.pdf[delta], p, rtol=SAMPLE_RTOL)


@pytest.mark.parametrize("spec", [s for s in SPECS if s.base.max() > 0.0], ids=str)
def test_sample_weight_is_eval_over_pdf(bk, spec):
    rng = np.random.default_rng(seed_for(spec, "consistency"))
    n = 20000
    wi = uniform_sphere(n, rng)
    wi = np.float32(wi).astype(np.float64)
    s = bk.sample(spec.material(), wi, rng.random((n, 3)))
    d = s.flags == (R | DIFFUSE)
    assert d.sum() > n // 10
    assert np.all(np.isfinite(s.weight[s.valid])) and np.all(s.pdf[s.valid] > 0)
    np.testing.assert_allclose(np.linalg.norm(s.wo[s.valid], axis=1), 1.0, atol=2e-6)
    ev, pdf = bk.eval_pdf(spec.material(), wi[d], s.wo[d])
    np.testing.assert_allclose(s.pdf[d], pdf, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(s.weight[d], ev / pdf[:, None], rtol=1e-5, atol=1e-7)
    # a delta sample leaves along the mirror direction, which has no density of its own
    m = s.flags == (R | DELTA)
    np.testing.assert_array_equal(s.wo[m], wi[m] * [-1, -1, 1])


@pytest.mark.parametrize("spec", [SPECS[0], SPECS[2], SPECS[4], SPECS[6]], ids=str)
@pytest.mark.parametrize("cos_i", [0.95, 0.5, 0.1])
def test_sampler_follows_its_pdf_and_albedo(bk, spec, cos_i):
    """From one wi, 400k samples: the delta lobe is picked with the probability pdf implies
    (1 - the diffuse lobe's integral), the diffuse directions are cosine distributed (cos^2 is
    uniform), and the mean weight is the directional albedo: F_i tint plus the quadrature of eval."""
    n = 400_000
    wi = direction(cos_i, 70.0)
    mat = spec.material()
    s = bk.sample_rng(mat, wi[None], n, seed_for(spec, f"rng{cos_i}"))
    q_dir, q_w = _hemisphere_quadrature(0.5)
    ev, pdf = bk.eval_pdf(mat, wi, q_dir)
    p_diffuse = float(np.sum(pdf * q_w))
    frac = float(np.mean(s.flags == (R | DIFFUSE)))
    assert abs(frac - p_diffuse) < 4.0 * math.sqrt(p_diffuse * (1 - p_diffuse) / n) + 1e-4, (frac, p_diffuse)
    # no sample only where the cosine warp lands on the horizon (density 0)
    assert np.all(np.isin(s.flags, [0, R | DELTA, R | DIFFUSE])) and np.mean(s.flags == 0) < 1e-4, np.mean(s.flags == 0)
    c2 = s.wo[s.flags == (R | DIFFUSE), 2] ** 2
    if len(c2) > 0 or p_diffuse > 0.0:  # beyond the critical angle of a low-index coating, none
        counts, _ = np.histogram(c2, bins=20, range=(0.0, 1.0))
        expected = len(c2) / 20
        chi2 = float(np.sum((counts - expected) ** 2 / expected))
        assert chi2 < 50.0, chi2  # 19 degrees of freedom: p < 1e-4
    tint = np.ones(3) if spec.specular is None else np.array(spec.specular)
    _, f_i = np_lobe_probability(spec, np.array([wi[2]]))
    albedo = tint * f_i[0] + np.sum(ev * q_w[:, None], axis=0)
    mean = s.weight.mean(axis=0)
    se = s.weight.std(axis=0) / math.sqrt(n)
    assert np.all(np.abs(mean - albedo) < 4.0 * se + 1e-5), (mean, albedo, se)
    assert np.all(albedo <= 1.0 + 1e-6)


def test_one_sided_and_twosided(bk, rng):
    n = 3000
    up = uniform_sphere(n, rng)
    up[:, 2] = np.abs(up[:, 2]) + 1e-3
    up /= np.linalg.norm(up, axis=1, keepdims=True)
    down = up * [1, 1, -1]
    wo = uniform_sphere(n, rng)
    rnd = rng.random((n, 3))
    one = Plastic(diffuse=(0.3, 0.6, 0.9)).material()
    two = Plastic(diffuse=(0.3, 0.6, 0.9), twosided=True).material()
    assert not bk.sample(one, down, rnd).valid.any()
    ev, pdf = bk.eval_pdf(one, down, wo)
    assert np.all(ev == 0) and np.all(pdf == 0)
    above, below = bk.sample(two, up, rnd), bk.sample(two, down, rnd)
    assert (above.flags == (R | DELTA)).any() and (above.flags == (R | DIFFUSE)).any()
    np.testing.assert_array_equal(below.flags, above.flags)
    np.testing.assert_array_equal(below.wo, above.wo * [1, 1, -1])
    np.testing.assert_array_equal(below.weight, above.weight)
    np.testing.assert_array_equal(below.pdf, above.pdf)
    ev_up, pdf_up = bk.eval_pdf(two, up, wo)
    ev_down, pdf_down = bk.eval_pdf(two, down, wo * [1, 1, -1])
    np.testing.assert_array_equal(ev_up, ev_down)
    np.testing.assert_array_equal(pdf_up, pdf_down)


def test_plastic_is_not_a_delta_bsdf(bk):
    """Next-event estimation runs at a plastic vertex (its diffuse lobe), so bsdf_is_delta is false."""
    for spec in SPECS:
        assert not bk.is_delta(spec.material())


@pytest.mark.parametrize("spec", SPECS, ids=str)
def test_no_nonfinite_values_at_the_edges(bk, rng, spec):
    n = 3000
    wi = edge_incidences(n, rng)
    ends = np.array([0.0, 0.5, 1.0 - 2.0**-24])
    rnd = rng.random((n, 3))
    rnd[:1500] = ends[rng.integers(0, 3, (1500, 3))]
    s = bk.sample(spec.material(), wi, rnd)
    for name in ("wo", "pdf", "weight", "eta"):
        assert np.all(np.isfinite(getattr(s, name))), name
    assert np.all(s.pdf >= 0) and np.all(s.weight >= 0)
    wo = np.where(s.valid[:, None], s.wo, [0.0, 0.0, 1.0])
    wo[n // 2:] = uniform_sphere(n - n // 2, rng)
    ev, pdf = bk.eval_pdf(spec.material(), wi, wo)
    assert np.all(np.isfinite(ev)) and np.all(np.isfinite(pdf)) and np.all(ev >= 0) and np.all(pdf >= 0)
