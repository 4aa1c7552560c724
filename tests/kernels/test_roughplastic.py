"""Mitsuba 3's `roughplastic` (kernels/bsdf/roughplastic.h) against Mitsuba 3 `scalar_rgb`: the
host's transmittance table and internal reflectance (upload/microfacet_tables.py), read back from
Mitsuba's own diffuse lobe; the packed constants; eval and pdf; samples drawn with the same random
numbers; and the sampler against its own pdf and eval (lobe frequencies, directional albedo
against quadrature). The table is also checked against the smooth interface it tends to."""

from __future__ import annotations

import functools
import math
import types
from dataclasses import dataclass, replace
from typing import ClassVar

import numpy as np
import pytest
from test_bsdf import (  # noqa: F401  (bk is a fixture)
    DIFFUSE,
    GLOSSY,
    ORACLE_ATOL,
    ORACLE_RTOL,
    SAMPLE_RTOL,
    SAMPLE_WO_ATOL,
    R,
    _hemisphere_quadrature,
    bk,
    direction,
    edge_incidences,
    np_fresnel_dielectric,
    seed_for,
    uniform_sphere,
)
from test_plastic import Plastic, _mi_si, mitsuba_bsdf, mitsuba_eval_pdf, mitsuba_sample

from causticl.opencl import constants
from causticl.scene import ior, model
from causticl.upload import materials, microfacet_tables

mi = pytest.importorskip("mitsuba")
mi.set_variant("scalar_rgb")

pytestmark = pytest.mark.filterwarnings("ignore::pyopencl.RepeatedKernelRetrieval")

RES = constants.MAT_TABLE_RES


@dataclass(frozen=True)
class RoughPlastic(Plastic):
    """One rough plastic in the form both renderers take: test_plastic's Plastic (its base and
    coating, None: the property left out) under a microfacet interface."""

    KIND: ClassVar[str] = "roughplastic"
    distribution: str = "beckmann"
    alpha: float = 0.1
    visible: bool = True

    def __str__(self) -> str:
        return f"{self.distribution}-a{self.alpha:g}" + ("" if self.visible else "-all") + "-" + super().__str__()

    def interface(self) -> dict:
        return dict(distribution=self.distribution, alpha_u=self.alpha, alpha_v=self.alpha, sample_visible=self.visible)

    def mitsuba_interface(self) -> dict:
        return {"distribution": self.distribution, "alpha": self.alpha, "sample_visible": self.visible}

    @property
    def eta(self) -> float:
        m = self.model()
        return m.int_ior / m.ext_ior

    def packed(self) -> tuple[np.ndarray, np.ndarray]:
        """(Material record, BSDF table buffer) exactly as the renderer packs them, with the
        harness's base colour (bsdf_test.cl passes Material.color as the evaluated texture)."""
        scene = types.SimpleNamespace(materials=[self.model()])
        tables, index = materials.bsdf_tables(scene)
        rec = materials.material_array(scene, materials.texture_arrays(scene), {}, index)
        rec["color"][0, :3] = self.base
        return rec, tables


SPECS = [
    RoughPlastic(),  # Mitsuba's defaults: Beckmann 0.1 over polypropylene
    RoughPlastic("ggx", 0.3, diffuse=(0.1, 0.27, 0.36), int_ior=1.9),
    RoughPlastic("beckmann", 0.5, diffuse=(0.8, 0.3, 0.1), specular=(0.9, 0.7, 0.5), int_ior=1.5, nonlinear=True),
    RoughPlastic("ggx", 0.05, visible=False, diffuse=(0.9, 0.6, 0.2), int_ior=2.4),
    RoughPlastic("beckmann", 0.2, visible=False, diffuse=(0.3, 0.6, 0.9), nonlinear=True),
    RoughPlastic("ggx", 0.15, diffuse=(0.95, 0.95, 0.95), int_ior="bk7", ext_ior="water", nonlinear=True),
    # a coating of lower index than the outside: total internal reflection seen from outside
    RoughPlastic("beckmann", 0.3, diffuse=(0.5, 0.4, 0.3), int_ior=1.0, ext_ior=1.33),
    RoughPlastic("ggx", 0.2, diffuse=(0.3, 0.6, 0.9), twosided=True),
    RoughPlastic("ggx", 0.4, diffuse=(0.0, 0.0, 0.0)),  # black base: the coating alone
    RoughPlastic("beckmann", 0.1, diffuse=(0.6, 0.5, 0.4), specular=(0.0, 0.0, 0.0)),  # untinted coating
    RoughPlastic("ggx", 0.25, checker=True, specular=(0.7, 0.8, 0.9)),
]

@functools.lru_cache(maxsize=None)
def _mitsuba_variant(spec: RoughPlastic, nonlinear: bool, diffuse: float):
    """Mitsuba's plugin for `spec` with a grey base and the nonlinear flag given."""
    return mi.load_dict(spec.mitsuba_dict(nonlinear=nonlinear, diffuse_reflectance={"type": "rgb", "value": diffuse}))


def mitsuba_table(spec: RoughPlastic) -> tuple[np.ndarray, float]:
    """Mitsuba's transmittance table and internal reflectance, read back from its diffuse lobe
    alone (component 1) at the table's nodes: with wi along the normal, eval / cos_o is
    d / (1 - R) / (pi eta^2) T(1) T(cos_o) (nonlinear: d / (1 - d R)), so the normal's value
    gives T(1), the ratio of the two forms R, and each node its T."""
    d = 0.5
    ctx = mi.BSDFContext()
    ctx.component = 1
    mu = np.maximum(microfacet_tables.TABLE_MIN_COS, np.linspace(0.0, 1.0, RES))
    vals = {}
    for nonlinear in (False, True):
        bsdf = _mitsuba_variant(spec, nonlinear, d)
        si = _mi_si([0.0, 0.0, 1.0])
        vals[nonlinear] = np.array([bsdf.eval(ctx, si, mi.Vector3f(float(np.sqrt(1 - m * m)), 0.0, float(m)))[0] for m in mu]) / mu
    ratio = vals[False][-1] / vals[True][-1]  # (1 - d R) / (1 - R)
    r = (ratio - 1.0) / (ratio - d)
    k = d / (1.0 - r) / (math.pi * spec.eta**2)
    t1 = math.sqrt(vals[False][-1] / k)
    return vals[False] / (k * t1), r


# ---- the host's per-material numbers ----


TABLE_SPECS = [replace(s, twosided=False) for s in SPECS[:7]] + [RoughPlastic("ggx", 0.8, int_ior=1.2, ext_ior=1.5),
                                                                  RoughPlastic("beckmann", 1e-5, int_ior=1.6)]


@pytest.mark.parametrize("spec", TABLE_SPECS, ids=str)
def test_tables_are_mitsubas(spec):
    """The same quadrature in float64 as Mitsuba's in float32: the tables agree to its rounding
    (absolute 1e-7 where total internal reflection leaves next to nothing through; 1e-5 at the
    first node, cos 1e-6, where float32's grazing direction decides the digits)."""
    table, r_int = microfacet_tables.rough_interface_tables(spec.distribution, spec.alpha, spec.eta)
    theirs, r_theirs = mitsuba_table(spec)
    assert table.shape == (RES,)
    np.testing.assert_allclose(table[1:], theirs[1:], rtol=2e-5, atol=1e-7)
    assert table[0] == pytest.approx(theirs[0], abs=1e-5)
    assert r_int == pytest.approx(r_theirs, rel=2e-5)
    assert 0.0 < r_int < 1.0 and np.all((table >= 0.0) & (table <= 1.0))


@pytest.mark.parametrize("eta", [1.5, 2.4, 1.0 / 1.33])
def test_table_of_a_nearly_smooth_coating_is_one_minus_fresnel(eta):
    """As alpha -> 0 every visible normal is the macro normal: T(cos) = 1 - F(cos), exactly
    Fresnel's, and the internal reflectance is Mitsuba's 64-node mean of 2 cos F(cos, 1 / eta)."""
    table, r_int = microfacet_tables.rough_interface_tables("ggx", 1e-4, eta)
    mu = np.maximum(microfacet_tables.TABLE_MIN_COS, np.linspace(0.0, 1.0, RES))
    f, *_ = np_fresnel_dielectric(mu, eta)
    away = mu > 0.05  # the masking of near-grazing directions is not yet 1 at alpha 1e-4
    np.testing.assert_allclose(table[away], 1.0 - f[away], rtol=1e-4, atol=1e-6)
    f_in, *_ = np_fresnel_dielectric(mu, 1.0 / eta)
    assert r_int == pytest.approx(2.0 * np.mean(mu * f_in), rel=2e-3)


@pytest.mark.parametrize("spec", SPECS, ids=str)
def test_packed_constants_are_mitsubas(spec):
    rec, tables = spec.packed()
    eta, r_int, weight = (float(x) for x in rec["eta"][0, :3])
    bsdf = mitsuba_bsdf(replace(spec, twosided=False))
    printed = {k: float(v) for k, v in (line.strip().rstrip(",").split(" = ") for line in str(bsdf).splitlines()
                                         if line.strip().split(" = ")[0] == "specular_sampling_weight")}
    assert eta == pytest.approx(mi.traverse(bsdf)["eta"], rel=1e-7)
    assert weight == pytest.approx(printed["specular_sampling_weight"], rel=5e-6, abs=1e-6)
    assert r_int == pytest.approx(mitsuba_table(replace(spec, twosided=False, checker=False))[1], rel=2e-5)
    assert rec["table"][0] == 0 and len(tables) == RES and rec["kind"][0] == constants.MAT_ROUGHPLASTIC
    assert bool(rec["flags"][0] & constants.MAT_NONLINEAR) == spec.nonlinear
    assert bool(rec["flags"][0] & constants.MAT_GGX) == (spec.distribution == "ggx")
    assert bool(rec["flags"][0] & constants.MAT_SAMPLE_VISIBLE) == spec.visible


def test_tables_buffer_holds_each_rough_plastic_once_in_order():
    a, b = RoughPlastic(), RoughPlastic("ggx", 0.3, int_ior=1.9)
    scene = types.SimpleNamespace(materials=[a.model(), model.Material(kind="diffuse"), b.model()])
    tables, index = materials.bsdf_tables(scene)
    assert index == {0: 0, 2: RES} and tables.dtype == np.float32 and len(tables) == 2 * RES
    np.testing.assert_allclose(tables[RES:], microfacet_tables.rough_interface_tables("ggx", 0.3, b.eta)[0], rtol=1e-7)
    rec = materials.material_array(scene, materials.texture_arrays(scene), {}, index)
    assert list(rec["table"]) == [0, -1, RES]


# ---- eval, pdf and sample against Mitsuba ----


def _directions(n, rng):
    wi, wo = uniform_sphere(n, rng), uniform_sphere(n, rng)
    # A quarter of the pairs near the mirror direction, where the glossy lobe peaks, a quarter
    # at grazing angles, where the table's ends and Fresnel matter most.
    q = n // 4
    wo[:q] = wi[:q] * [-1, -1, 1] + 0.05 * rng.normal(size=(q, 3))
    g = wo[q:2 * q]
    g[:, 2] = np.sign(g[:, 2]) * rng.uniform(0.0, 0.05, q)
    wo /= np.linalg.norm(wo, axis=1, keepdims=True)
    return np.float32(wi).astype(np.float64), np.float32(wo).astype(np.float64)


@pytest.mark.parametrize("spec", SPECS, ids=str)
def test_eval_and_pdf_match_mitsuba(bk, spec):
    rng = np.random.default_rng(seed_for(spec))
    n = 2000
    wi, wo = _directions(n, rng)
    rec, tables = spec.packed()
    ev, pdf = bk.eval_pdf(rec, wi, wo, tables)
    ref_ev, ref_pdf = mitsuba_eval_pdf(spec, wi, wo)
    assert np.count_nonzero(ref_pdf) > n // 5, "the test pairs must exercise the lobes"
    np.testing.assert_allclose(ev, ref_ev, rtol=ORACLE_RTOL, atol=ORACLE_ATOL)
    np.testing.assert_allclose(pdf, ref_pdf, rtol=ORACLE_RTOL, atol=ORACLE_ATOL)


@pytest.mark.parametrize("spec", SPECS, ids=str)
def test_sample_matches_mitsuba(bk, spec):
    """Same random numbers, same lobe, same direction, and Mitsuba's weight (the whole BSDF over
    the mixture's density) and pdf."""
    rng = np.random.default_rng(seed_for(spec, "sample"))
    n = 2000
    wi = np.float32(uniform_sphere(n, rng)).astype(np.float64)
    rnd = np.float32(rng.random((n, 3))).astype(np.float64)
    rec, tables = spec.packed()
    ours = bk.sample(rec, wi, rnd, tables)
    ref = mitsuba_sample(spec, wi, rnd)
    assert ref.valid.sum() > n // 5
    # The lobe choice may differ only where u_lobe sits on the lobe probability to within
    # rounding; validity and the direction's digits where a direction is near the horizon
    # (where the Beckmann inversion and the refraction are ill-conditioned).
    t_i = np.interp(np.abs(wi[:, 2]), np.linspace(0, 1, RES), tables)
    s = float(rec["eta"][0, 2])
    with np.errstate(invalid="ignore", divide="ignore"):
        p_glossy = (1 - t_i) * s / ((1 - t_i) * s + t_i * (1 - s))
    edge = (np.abs(rnd[:, 0] - np.nan_to_num(p_glossy)) < 1e-4) | (np.abs(wi[:, 2]) < 0.02) | (np.abs(ref.wo[:, 2]) < 0.02)
    live = ours.valid & np.any(ours.weight != 0, axis=1)
    assert np.all((live == ref.valid) | edge)
    both = live & ref.valid & ~edge
    assert both.sum() > n // 5
    assert np.all(ours.flags[both] == ref.flags[both])
    assert np.all(np.isin(ours.flags[ours.valid], [R | GLOSSY, R | DIFFUSE]))
    glossy_sampled = (ours.flags[both] == (R | GLOSSY)).any()
    assert glossy_sampled == (spec.specular is None or max(spec.specular) > 0.0)
    np.testing.assert_allclose(ours.eta[both], 1.0)
    assert np.max(np.abs(ours.wo - ref.wo)[both]) < SAMPLE_WO_ATOL
    np.testing.assert_allclose(ours.pdf[both], ref.pdf[both], rtol=SAMPLE_RTOL, atol=ORACLE_ATOL)
    np.testing.assert_allclose(ours.weight[both], ref.weight[both], rtol=SAMPLE_RTOL, atol=ORACLE_ATOL)


@pytest.mark.parametrize("spec", [SPECS[0], SPECS[1], SPECS[3], SPECS[6]], ids=str)
@pytest.mark.parametrize("cos_i", [0.9, 0.3])
def test_sampler_follows_its_pdf_and_albedo(bk, spec, cos_i):
    """From one wi, 200k samples: the share of glossy samples is the probability pdf gives that
    lobe (the table's lerp at cos_i), the sample weights are eval / pdf, and their mean is the
    directional albedo, the quadrature of eval over the hemisphere."""
    n = 200_000
    wi = direction(cos_i, 70.0)
    rec, tables = spec.packed()
    s = bk.sample_rng(rec, wi[None], n, seed_for(spec, f"rng{cos_i}"), tables)
    t_i = float(np.interp(cos_i, np.linspace(0, 1, RES), tables))
    w = float(rec["eta"][0, 2])
    p_glossy = (1 - t_i) * w / ((1 - t_i) * w + t_i * (1 - w))
    # A glossy sample whose reflection leaves below the horizon has no density there and fails;
    # a cosine-sampled one practically never does.
    frac = float(np.mean((s.flags == (R | GLOSSY)) | (s.flags == 0)))
    assert abs(frac - p_glossy) < 4.0 * math.sqrt(p_glossy * (1 - p_glossy) / n) + 1e-4, (frac, p_glossy)
    ok = s.valid
    ev, pdf = bk.eval_pdf(rec, wi, s.wo[ok][:5000], tables)
    np.testing.assert_allclose(s.pdf[ok][:5000], pdf, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(s.weight[ok][:5000], ev / pdf[:, None], rtol=1e-5, atol=1e-7)
    q_dir, q_w = _hemisphere_quadrature(spec.alpha)
    q_ev, _ = bk.eval_pdf(rec, wi, q_dir, tables)
    albedo = np.sum(q_ev * q_w[:, None], axis=0)
    mean, se = s.weight.mean(axis=0), s.weight.std(axis=0) / math.sqrt(n)
    assert np.all(np.abs(mean - albedo) < 4.0 * se + 2e-4), (mean, albedo, se)
    assert np.all(albedo <= 1.0 + 1e-4)


def test_one_sided_and_twosided(bk, rng):
    n = 3000
    up = uniform_sphere(n, rng)
    up[:, 2] = np.abs(up[:, 2]) + 1e-3
    up /= np.linalg.norm(up, axis=1, keepdims=True)
    down, wo, rnd = up * [1, 1, -1], uniform_sphere(n, rng), rng.random((n, 3))
    one, tables = RoughPlastic("ggx", 0.2, diffuse=(0.3, 0.6, 0.9)).packed()
    two, _ = RoughPlastic("ggx", 0.2, diffuse=(0.3, 0.6, 0.9), twosided=True).packed()
    assert not bk.sample(one, down, rnd, tables).valid.any()
    ev, pdf = bk.eval_pdf(one, down, wo, tables)
    assert np.all(ev == 0) and np.all(pdf == 0)
    above, below = bk.sample(two, up, rnd, tables), bk.sample(two, down, rnd, tables)
    assert (above.flags == (R | GLOSSY)).any() and (above.flags == (R | DIFFUSE)).any()
    np.testing.assert_array_equal(below.flags, above.flags)
    np.testing.assert_array_equal(below.wo, above.wo * [1, 1, -1])
    np.testing.assert_array_equal(below.weight, above.weight)
    ev_up, pdf_up = bk.eval_pdf(two, up, wo, tables)
    ev_down, pdf_down = bk.eval_pdf(two, down, wo * [1, 1, -1], tables)
    np.testing.assert_array_equal(ev_up, ev_down)
    np.testing.assert_array_equal(pdf_up, pdf_down)
    assert not bk.is_delta(one)


@pytest.mark.parametrize("spec", SPECS[:4] + SPECS[6:9], ids=str)
def test_no_nonfinite_values_at_the_edges(bk, rng, spec):
    n = 3000
    wi = edge_incidences(n, rng)
    ends = np.array([0.0, 0.5, 1.0 - 2.0**-24])
    rnd = rng.random((n, 3))
    rnd[:1500] = ends[rng.integers(0, 3, (1500, 3))]
    rec, tables = spec.packed()
    s = bk.sample(rec, wi, rnd, tables)
    for name in ("wo", "pdf", "weight", "eta"):
        assert np.all(np.isfinite(getattr(s, name))), name
    assert np.all(s.pdf >= 0) and np.all(s.weight >= 0)
    wo = np.where(s.valid[:, None], s.wo, [0.0, 0.0, 1.0])
    wo[n // 2:] = uniform_sphere(n - n // 2, rng)
    ev, pdf = bk.eval_pdf(rec, wi, wo, tables)
    assert np.all(np.isfinite(ev)) and np.all(np.isfinite(pdf)) and np.all(ev >= 0) and np.all(pdf >= 0)
