"""Statistical checks of the BSDF samplers: chi-square goodness of fit of each sampler against its
own pdf, the mass of that pdf, and white-furnace energy balances against float64 quadrature.

Chi-square (after pbrt / Mitsuba): 1e6 samples from the device binned on the sphere in
(cos theta, phi); expected counts from the device pdf integrated per bin in float64 (Gauss-Legendre
nodes in every bin); bins expecting fewer than 5 pooled; Pearson's statistic conditioned on the
number of valid samples, at significance 0.01 Sidak-adjusted over every case (the slow ones too).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest
from test_bsdf import (  # noqa: F401  (bk is a fixture)
    GLASS,
    ROUGH_ALPHAS,
    R,
    Spec,
    bk,
    direction,
    np_D,
    np_fresnel_dielectric,
    np_G1,
    np_G1_beckmann_exact,
    seed_for,
    uniform_sphere,
)

pytestmark = pytest.mark.filterwarnings("ignore::pyopencl.RepeatedKernelRetrieval")

# ---- chi-square machinery ----

CHI2_SAMPLES = 1_000_000
CHI2_MIN_EXPECTED = 5.0  # Pearson's statistic is chi-square distributed only for well-filled bins
CHI2_NZ, CHI2_NPHI = 64, 128  # bins in cos(theta) and phi: 0.03 x 0.05 rad at the equator
CHI2_NODES = 4  # Gauss-Legendre nodes per bin and dimension to start with
CHI2_MAX_NODES = 128  # refinement stops here (a bin with a kink converges only algebraically)
# A bin's integral is converged when doubling its nodes changes it by less than this: 1e-8 of the
# mass is 0.01 expected samples out of 1e6, and 8192 bins add up to < 1e-4 at worst.
BIN_INTEGRAL_ATOL = 1e-8
BIN_INTEGRAL_RTOL = 1e-5
PDF_MASS_TOL = 1e-4
SIGNIFICANCE = 0.01


def chi2_sf(x: float, dof: int) -> float:
    """P(X > x) for X ~ chi-square(dof): the regularised upper incomplete gamma Q(dof / 2, x / 2)."""
    a, z = 0.5 * dof, 0.5 * x
    if z <= 0.0:
        return 1.0
    log_front = a * math.log(z) - z - math.lgamma(a)
    if z < a + 1.0:
        # Series for the lower function P: sum z^n / (a (a+1) ... (a+n)).
        term = total = 1.0 / a
        n = 0
        while abs(term) > 1e-16 * abs(total):
            n += 1
            term *= z / (a + n)
            total += term
        return max(0.0, 1.0 - math.exp(log_front) * total)
    # Continued fraction for Q (modified Lentz).
    tiny = 1e-300
    b = z + 1.0 - a
    c, d = 1.0 / tiny, 1.0 / b
    h = d
    for i in range(1, 10000):
        an = -i * (i - a)
        b += 2.0
        d = an * d + b
        d = tiny if abs(d) < tiny else d
        c = b + an / c
        c = tiny if abs(c) < tiny else c
        d = 1.0 / d
        step = d * c
        h *= step
        if abs(step - 1.0) < 1e-15:
            break
    return math.exp(log_front) * h


def test_chi2_sf_matches_closed_forms():
    for x in (0.01, 0.5, 1.0, 3.0, 10.0, 40.0):
        assert chi2_sf(x, 2) == pytest.approx(math.exp(-x / 2), rel=1e-12)
        assert chi2_sf(x, 1) == pytest.approx(math.erfc(math.sqrt(x / 2)), rel=1e-10)
        assert chi2_sf(x, 4) == pytest.approx(math.exp(-x / 2) * (1 + x / 2), rel=1e-12)
    # The median of chi-square(k) is close to k (1 - 2 / (9k))^3 for large k.
    k = 3000
    assert chi2_sf(k * (1 - 2 / (9 * k)) ** 3, k) == pytest.approx(0.5, abs=2e-3)


class SphereBins:
    """Bins in (z = cos theta, phi) on the whole sphere (dz dphi is the solid angle), with per-bin
    Gauss-Legendre integration refined until it converges: a narrow lobe seen at grazing incidence
    is squeezed in phi by cos(theta_i) and needs far more nodes than the rest of the sphere."""

    def __init__(self, nz=CHI2_NZ, nphi=CHI2_NPHI):
        self.nz, self.nphi = nz, nphi
        self.dz, self.dphi = 2.0 / nz, 2.0 * math.pi / nphi

    @property
    def count(self) -> int:
        return self.nz * self.nphi

    def nodes(self, bins: np.ndarray, q: int) -> tuple[np.ndarray, np.ndarray]:
        """q x q Gauss-Legendre directions and weights inside each of `bins`, bin-major."""
        x, w = np.polynomial.legendre.leggauss(q)
        iz, ip = np.divmod(bins, self.nphi)
        z = -1.0 + self.dz * (iz[:, None] + 0.5 * (x + 1.0))  # (b, q)
        phi = self.dphi * (ip[:, None] + 0.5 * (x + 1.0))
        Z = np.repeat(z[:, :, None], q, axis=2)
        P = np.repeat(phi[:, None, :], q, axis=1)
        s = np.sqrt(np.maximum(0.0, 1.0 - Z * Z))
        dirs = np.stack([s * np.cos(P), s * np.sin(P), Z], axis=-1).reshape(-1, 3)
        weights = np.broadcast_to(0.25 * self.dz * self.dphi * w[:, None] * w[None, :], (len(bins), q, q)).reshape(-1)
        return dirs, weights

    def _integrate(self, f, bins, q) -> np.ndarray:
        dirs, weights = self.nodes(bins, q)
        return (f(dirs) * weights).reshape(len(bins), q * q).sum(axis=1)

    def integrate(self, f, q0=CHI2_NODES, q_max=CHI2_MAX_NODES) -> np.ndarray:
        """Per-bin integrals of f(dirs), each bin doubling its node count until two orders agree."""
        bins = np.arange(self.count)
        result = self._integrate(f, bins, q0)
        q = q0
        while len(bins) and q < q_max:
            q *= 2
            finer = self._integrate(f, bins, q)
            unconverged = np.abs(finer - result[bins]) > BIN_INTEGRAL_ATOL + BIN_INTEGRAL_RTOL * np.abs(finer)
            result[bins] = finer
            bins = bins[unconverged]
        return result

    def index(self, wo: np.ndarray) -> np.ndarray:
        iz = np.clip(np.floor((wo[:, 2] + 1.0) / self.dz).astype(np.int64), 0, self.nz - 1)
        phi = np.mod(np.arctan2(wo[:, 1], wo[:, 0]), 2.0 * math.pi)
        ip = np.clip(np.floor(phi / self.dphi).astype(np.int64), 0, self.nphi - 1)
        return iz * self.nphi + ip


def pooled_chi2(observed: np.ndarray, expected: np.ndarray) -> tuple[float, int]:
    """Pearson's statistic with bins expecting < CHI2_MIN_EXPECTED pooled into one; (stat, dof)."""
    order = np.argsort(expected)
    e, o = expected[order], observed[order]
    small = e < CHI2_MIN_EXPECTED
    pool_e, pool_o = e[small].sum(), o[small].sum()
    e, o = list(e[~small]), list(o[~small])
    if pool_e > 0 or pool_o > 0:
        if pool_e < CHI2_MIN_EXPECTED and e:
            # Still too small: merge it with the smallest remaining bin.
            pool_e += e.pop(0)
            pool_o += o.pop(0)
        e.append(pool_e)
        o.append(pool_o)
    e, o = np.array(e), np.array(o)
    if np.any((e == 0) & (o > 0)):
        return math.inf, len(e) - 1
    stat = float(np.sum((o - e) ** 2 / np.where(e > 0, e, 1.0)))
    return stat, len(e) - 1


@dataclass(frozen=True)
class Chi2Case:
    spec: Spec
    cos_i: float
    slow: bool = False

    def __str__(self):
        return f"{self.spec}-cos{self.cos_i:g}"


def _chi2_cases() -> list[Chi2Case]:
    cases = [Chi2Case(Spec("diffuse", color=(0.5, 0.5, 0.5)), 0.7), Chi2Case(Spec("diffuse", twosided=True), -0.5)]
    for d in ("beckmann", "ggx"):
        for v in (True, False):
            for a in ROUGH_ALPHAS:
                spec = Spec("roughconductor", d, a, v, color=(0.9, 0.8, 0.7), eta=(0.2, 0.9, 1.5), k=(3.0, 2.5, 1.1))
                cases += [Chi2Case(spec, c) for c in (0.9, 0.1)]
                cases += [Chi2Case(spec, c, slow=True) for c in (0.5, 0.02)]
    default_rd = [(d, (0.3, 0.3), v, c) for d in ("beckmann", "ggx") for v in (True, False) for c in (0.6, -0.8)]
    default_rd += [("ggx", (0.05, 0.05), True, 0.1), ("ggx", (0.05, 0.05), True, -0.95)]
    default_rd += [("beckmann", (0.1, 0.4), True, 0.5), ("beckmann", (0.1, 0.4), True, -0.7)]
    for d, a, v, c in default_rd:
        cases.append(Chi2Case(Spec("roughdielectric", d, a, v, **GLASS), c))
    bubble = Spec("roughdielectric", "ggx", (0.3, 0.3), True, int_ior=1.0, ext_ior=1.33, **GLASS)
    cases += [Chi2Case(bubble, 0.6), Chi2Case(bubble, -0.6)]
    for d in ("beckmann", "ggx"):
        for v in (True, False):
            for a in ROUGH_ALPHAS:
                for c in (0.9, 0.3, 0.05, -0.9, -0.5, -0.05):
                    cases.append(Chi2Case(Spec("roughdielectric", d, a, v, **GLASS), c, slow=True))
    return cases


CHI2_CASES = _chi2_cases()
# Sidak: the probability that any of the cases fails by chance stays at SIGNIFICANCE.
SIDAK_ALPHA = 1.0 - (1.0 - SIGNIFICANCE) ** (1.0 / len(CHI2_CASES))


def beckmann_visible_mass_factor(spec: Spec, wi: np.ndarray) -> float:
    """Mitsuba's Beckmann masking is Walter's rational fit while the visible-normal sampler inverts
    the exact distribution, so samples arrive with density pdf * G1_exact / G1_fit: a constant factor
    for a given wi (shape unchanged), within 0.35% of 1."""
    if spec.distribution != "beckmann" or not spec.visible or not spec.kind.startswith("rough"):
        return 1.0
    v = (wi * math.copysign(1.0, wi[2]))[None]
    if v[0, 0] == 0.0 and v[0, 1] == 0.0:
        return 1.0
    return float(np_G1_beckmann_exact(spec.alpha, v)[0] / np_G1(False, spec.alpha, v, np.array([[0.0, 0.0, 1.0]]))[0])


_BINS = SphereBins()


@pytest.mark.parametrize("case", [pytest.param(c, marks=pytest.mark.slow) if c.slow else c for c in CHI2_CASES], ids=str)
def test_sampling_matches_pdf_chi2(bk, case):
    spec, wi = case.spec, direction(case.cos_i)
    mat = spec.material()
    s = bk.sample_rng(mat, wi, CHI2_SAMPLES, seed_for(case))
    valid = s.valid
    n_valid = int(valid.sum())
    assert n_valid > CHI2_SAMPLES // 20
    assert np.all(np.isfinite(s.weight[valid])) and np.all(s.pdf[valid] > 0)

    integrals = _BINS.integrate(lambda dirs: bk.eval_pdf(mat, wi, dirs)[1])
    mass = float(integrals.sum())

    # The pdf's mass equals the fraction of samples that succeed: at most 1, and the rest is what
    # falls below the horizon or on a back-facing microfacet.
    factor = beckmann_visible_mass_factor(spec, wi)
    f = n_valid / CHI2_SAMPLES
    sigma = math.sqrt(max(f * (1.0 - f), 1.0 / CHI2_SAMPLES) / CHI2_SAMPLES)
    assert abs(mass * factor - f) < 5.0 * sigma + PDF_MASS_TOL, f"pdf mass {mass} x {factor} vs sampled fraction {f}"
    assert mass * factor <= 1.0 + PDF_MASS_TOL
    if spec.kind == "diffuse":
        assert abs(mass - 1.0) < PDF_MASS_TOL

    observed = np.bincount(_BINS.index(s.wo[valid]), minlength=_BINS.count).astype(np.float64)
    expected = integrals / mass * n_valid
    stat, dof = pooled_chi2(observed, expected)
    p = chi2_sf(stat, dof)
    assert p > SIDAK_ALPHA, f"chi2 {stat:.1f} with {dof} dof: p = {p:.2e} < {SIDAK_ALPHA:.2e}"


# ---- white furnace ----

FURNACE_SAMPLES = 200_000
# Quadrature error of the float64 references below (checked against twice the resolution).
FURNACE_QUAD_TOL = 2e-4


def _mc_mean(values: np.ndarray) -> tuple[float, float]:
    """Mean and its standard error."""
    return float(values.mean()), float(values.std(ddof=1) / math.sqrt(len(values)))


def test_diffuse_white_furnace(bk, rng):
    spec = Spec("diffuse")
    mat = spec.material()
    for cos_i in (1.0, 0.6, 0.05):
        wi = direction(cos_i)
        s = bk.sample_rng(mat, wi, FURNACE_SAMPLES, 7)
        assert s.valid.mean() > 0.9999
        np.testing.assert_array_equal(s.weight[s.valid], 1.0)
        # Independent of the sampler: uniform directions on the sphere, eval / (1 / 4 pi).
        wo = uniform_sphere(FURNACE_SAMPLES, rng)
        ev, _ = bk.eval_pdf(mat, wi, wo)
        mean, err = _mc_mean(ev[:, 0] * 4.0 * math.pi)
        assert abs(mean - 1.0) < 5.0 * err


def _half_vector_quadrature(alpha, n_theta_panels=16, nodes=24, n_phi=512):
    """Microfacet normals on the upper hemisphere with solid-angle weights, theta panels graded
    geometrically towards the pole (where a lobe of width alpha lives)."""
    edges = [0.0] + list(np.geomspace(min(alpha) / 32, math.pi / 2, n_theta_panels))
    x, w = np.polynomial.legendre.leggauss(nodes)
    th = np.concatenate([0.5 * (b - a) * x + 0.5 * (a + b) for a, b in zip(edges[:-1], edges[1:])])
    tw = np.concatenate([0.5 * (b - a) * w for a, b in zip(edges[:-1], edges[1:])])
    phi = (np.arange(n_phi) + 0.5) * (2 * math.pi / n_phi)
    T, P = np.meshgrid(th, phi, indexing="ij")
    W = (tw * np.sin(th))[:, None] * np.full(n_phi, 2 * math.pi / n_phi)
    m = np.stack([np.sin(T) * np.cos(P), np.sin(T) * np.sin(P), np.cos(T)], axis=-1).reshape(-1, 3)
    return m, W.reshape(-1)


def reference_energy(spec: Spec, wi: np.ndarray, **quad) -> float:
    """Single-scattering energy of the microfacet model (Mitsuba's equations, float64), integrated
    over microfacet normals: int D |wi.m| / |cos_i| [F G(wi, wo_r) + (1 - F) G(wi, wo_t)] dm, with
    F = 1 for the perfect conductor and without the eta^2 radiance scaling of transmission."""
    ggx = spec.distribution == "ggx"
    m, w = _half_vector_quadrature(spec.alpha, **quad)
    wi_b = np.broadcast_to(wi, m.shape)
    wi_m = m @ wi
    D = np_D(ggx, spec.alpha, m)
    G1_i = np_G1(ggx, spec.alpha, wi_b, m)
    wo_r = 2.0 * wi_m[:, None] * m - wi
    if spec.kind == "roughconductor":
        F = np.ones(len(m))
        t_term = 0.0
    else:
        F, cos_t, _, eta_ti = np_fresnel_dielectric(wi_m, spec.int_ior / spec.ext_ior)
        wo_t = m * (wi_m * eta_ti + cos_t)[:, None] - wi * eta_ti[:, None]
        t_term = (1.0 - F) * np_G1(ggx, spec.alpha, wo_t, m)
    r_term = F * np_G1(ggx, spec.alpha, wo_r, m)
    return float(np.sum(D * np.abs(wi_m) / abs(wi[2]) * G1_i * (r_term + t_term) * w))


FURNACE_CASES = [
    (Spec("roughconductor", d, a, v), c)
    for d in ("beckmann", "ggx")
    for a in ROUGH_ALPHAS
    for v in (True, False)
    for c in (1.0, 0.5, 0.1)
] + [
    (Spec("roughdielectric", d, a, v), c)
    for d in ("beckmann", "ggx")
    for a in ((0.05, 0.05), (0.5, 0.5))
    for v in (True, False)
    for c in (0.8, 0.1, -0.8, -0.3)
]


@pytest.mark.parametrize("case", FURNACE_CASES, ids=lambda c: f"{c[0]}-cos{c[1]:g}")
def test_microfacet_white_furnace(bk, case):
    """A non-absorbing microfacet surface (perfect conductor eta 0, k 1; clear dielectric) returns the
    energy its single-scattering model keeps: the mean sampled weight (with transmission's eta^2
    radiance scaling undone) equals the model's float64 integral, which is at most 1."""
    spec, cos_i = case
    wi = direction(cos_i)
    ref = reference_energy(spec, wi)
    assert ref <= 1.0 + FURNACE_QUAD_TOL
    if min(spec.alpha) <= 0.05 and abs(cos_i) >= 0.5 and spec.kind == "roughconductor":
        assert ref > 0.99  # a nearly smooth mirror loses almost nothing
    s = bk.sample_rng(spec.material(), wi, FURNACE_SAMPLES, seed_for(spec, str(cos_i)))
    energy = s.weight[:, 0] * np.where(s.valid, s.eta, 1.0) ** 2
    mean, err = _mc_mean(energy)
    expected = ref * beckmann_visible_mass_factor(spec, wi)
    assert abs(mean - expected) < 5.0 * err + FURNACE_QUAD_TOL, f"mean {mean} +- {err}, model {expected}"


def test_furnace_reference_is_converged():
    """The quadrature behind the furnace references agrees with twice its resolution."""
    for spec, cos_i in [(Spec("roughconductor", "ggx", (0.05, 0.05)), 0.1), (Spec("roughdielectric", "beckmann", (0.5, 0.5)), -0.3),
                        (Spec("roughconductor", "beckmann", (0.1, 0.4)), 0.5)]:
        wi = direction(cos_i)
        a = reference_energy(spec, wi)
        b = reference_energy(spec, wi, n_theta_panels=24, nodes=32, n_phi=1024)
        assert abs(a - b) < FURNACE_QUAD_TOL / 2


@pytest.mark.parametrize("spec", [Spec("dielectric"), Spec("dielectric", int_ior=1.0, ext_ior=1.33)], ids=str)
def test_smooth_dielectric_furnace(bk, spec):
    """Reflection and transmission share the energy: the lobe is picked with probability F, the weights
    are 1 and eta_ti^2, so weight / eta_ti^2 is exactly 1 and the mean weight is F + (1 - F) eta_ti^2."""
    eta = spec.int_ior / spec.ext_ior
    for cos_i in (0.9, 0.3, 0.02, -0.95, -0.6, -0.2):
        wi = direction(cos_i)
        s = bk.sample_rng(spec.material(), wi, FURNACE_SAMPLES, seed_for(spec, str(cos_i)))
        assert s.valid.all()
        np.testing.assert_allclose(s.weight[:, 0] * s.eta**2, 1.0, rtol=1e-6)
        F, _, _, eta_ti = np_fresnel_dielectric(np.array([cos_i]), eta)
        F, eta_ti = float(F[0]), float(eta_ti[0])
        refl = (s.flags & R) != 0
        assert abs(refl.mean() - F) < 5.0 * math.sqrt(max(F * (1 - F), 1e-12) / FURNACE_SAMPLES) + 1e-6
        mean, err = _mc_mean(s.weight[:, 0])
        assert abs(mean - (F + (1 - F) * eta_ti**2)) < 5.0 * err + 1e-6
