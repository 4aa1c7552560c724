"""BSDF kernels (kernels/bsdf) against Mitsuba 3 `scalar_rgb`, float64 numpy formulas, and the
laws the models obey (reciprocity, the two-sided rule, a build for every feature subset).

The statistical checks (chi-square of the samplers, white furnace) are in test_bsdf_stats.py,
which reuses the helpers defined here: `Spec` describes one material once, for both our Material
struct and Mitsuba's load_dict; `BsdfKernels` runs tests/kernels/cl/bsdf_test.cl.
"""

from __future__ import annotations

import functools
import itertools
import math
import re
import zlib
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pytest
from kernel_harness import build, run

from causticl.opencl import constants, kernelsrc, structs

mi = pytest.importorskip("mitsuba")
mi.set_variant("scalar_rgb")

# harness.run looks each kernel up by name per launch; pyopencl warns about that, harmlessly.
pytestmark = pytest.mark.filterwarnings("ignore::pyopencl.RepeatedKernelRetrieval")

KERNELS = kernelsrc.kernels_dir()
ALL_FEATURES = ("HAS_DIFFUSE", "HAS_CONDUCTOR", "HAS_ROUGHCONDUCTOR", "HAS_DIELECTRIC", "HAS_ROUGHDIELECTRIC", "HAS_PLASTIC",
                "HAS_THINDIELECTRIC", "HAS_ROUGHPLASTIC")


# MAT_* and BSDF_* are the host's constants, which tests/kernels/test_structs.py probes against
# the kernel headers, so these tests cannot drift from them.
K = {n: constants.value(n) for n in constants.HEADERS if n.startswith(("MAT_", "BSDF_"))}
KIND = dict(constants.MAT_KIND)
R, T, DELTA, DIFFUSE, GLOSSY = (K[f"BSDF_{n}"] for n in ("REFLECTION", "TRANSMISSION", "DELTA", "DIFFUSE", "GLOSSY"))
MI_TYPE_TO_FLAGS = {
    int(mi.BSDFFlags.DiffuseReflection): R | DIFFUSE,
    int(mi.BSDFFlags.GlossyReflection): R | GLOSSY,
    int(mi.BSDFFlags.GlossyTransmission): T | GLOSSY,
    int(mi.BSDFFlags.DeltaReflection): R | DELTA,
    int(mi.BSDFFlags.DeltaTransmission): T | DELTA,
}

# Oracle tolerances. Mitsuba scalar_rgb is float32 too, so the two differ by rounding order only
# (PoCL contracts to FMA); 1e-4 relative leaves room for the amplification in exp(-tan^2/alpha^2)
# at alpha = 0.05. The absolute floor covers values that are ill-conditioned by nature (1 - F
# next to total internal reflection cancels): they are at most 1e-7 apart and below 1e-3 in size.
ORACLE_RTOL = 1e-4
ORACLE_ATOL = 1e-7
# Sampled directions and the quantities derived from them are compared where the mapping is
# well-conditioned: refraction close to grazing (in the macro or micro frame) amplifies a one-ulp
# difference of the microfacet normal without bound.
WELL_CONDITIONED_COS = 0.1
# Rough transmission with wo or wi within this cosine of the microfacet's tangent plane is the
# 0 * Inf limit of (1 - F) times the refraction Jacobian next to total internal reflection; there
# float32 rounding decides the digits in either renderer, so eval / pdf pairs there are skipped.
MICRO_GRAZING_COS = 0.02
SAMPLE_WO_ATOL = 1e-4
SAMPLE_RTOL = 1e-3


@dataclass(frozen=True)
class Spec:
    """One material, in the form both renderers take."""

    kind: str
    distribution: str = "beckmann"
    alpha: tuple[float, float] = (0.1, 0.1)
    visible: bool = True
    color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    color2: tuple[float, float, float] = (1.0, 1.0, 1.0)
    eta: tuple[float, float, float] = (0.0, 0.0, 0.0)  # conductor: real IOR per channel
    k: tuple[float, float, float] = (1.0, 1.0, 1.0)  # conductor: imaginary IOR per channel
    metal: str | None = None  # conductor: Mitsuba's named material, its RGB eta / k read back
    int_ior: float = 1.5
    ext_ior: float = 1.0
    twosided: bool = False

    def __str__(self) -> str:
        s = self.kind
        if self.kind.startswith("rough"):
            a = f"{self.alpha[0]}" if self.alpha[0] == self.alpha[1] else f"{self.alpha[0]}x{self.alpha[1]}"
            s += f"-{self.distribution}-a{a}-{'vis' if self.visible else 'all'}"
        if self.kind.endswith("dielectric"):
            s += f"-eta{self.int_ior / self.ext_ior:.3g}"
        if self.metal:
            s += f"-{self.metal}"
        if self.twosided:
            s += "-twosided"
        return s

    @property
    def is_dielectric(self) -> bool:
        return self.kind.endswith("dielectric")

    @property
    def is_delta(self) -> bool:
        return self.kind in ("conductor", "dielectric")

    def mitsuba_dict(self) -> dict:
        rgb = lambda v: {"type": "rgb", "value": list(v)}  # noqa: E731
        d: dict = {"type": self.kind}
        if self.kind == "diffuse":
            d["reflectance"] = rgb(self.color)
        elif self.kind.endswith("conductor"):
            if self.metal:
                d["material"] = self.metal
            else:
                d["eta"], d["k"] = rgb(self.eta), rgb(self.k)
            d["specular_reflectance"] = rgb(self.color)
        else:
            d.update(int_ior=self.int_ior, ext_ior=self.ext_ior)
            d["specular_reflectance"], d["specular_transmittance"] = rgb(self.color), rgb(self.color2)
        if self.kind.startswith("rough"):
            d.update(distribution=self.distribution, sample_visible=self.visible)
            d.update(alpha_u=self.alpha[0], alpha_v=self.alpha[1])
        return {"type": "twosided", "bsdf": d} if self.twosided else d

    def material(self) -> np.ndarray:
        a = structs.zeros("Material", 1)
        eta, k = self.eta, self.k
        if self.metal:
            eta, k = mitsuba_metal_ior(self.metal)
        a["color"][0] = (*self.color, 0.0)
        a["color2"][0] = (*self.color2, 0.0)
        if self.is_dielectric:
            r = self.int_ior / self.ext_ior
            a["eta"][0] = (r, r, r, 0.0)
        else:
            a["eta"][0] = (*eta, 0.0)
            a["k"][0] = (*k, 0.0)
        a["kind"] = KIND[self.kind]
        flags = K["MAT_TWOSIDED"] if self.twosided else 0
        if self.distribution == "ggx":
            flags |= K["MAT_GGX"]
        if self.visible:
            flags |= K["MAT_SAMPLE_VISIBLE"]
        a["flags"] = flags
        a["texture"] = -1
        a["normalmap"] = -1
        a["alpha_u"], a["alpha_v"] = self.alpha
        return a


@functools.lru_cache(maxsize=None)
def mitsuba_bsdf(spec: Spec):
    return mi.load_dict(spec.mitsuba_dict())


@functools.lru_cache(maxsize=None)
def mitsuba_metal_ior(name: str) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Mitsuba's RGB (eta, k) for a named conductor, the values its scalar_rgb renderer uses."""
    params = mi.traverse(mi.load_dict({"type": "roughconductor", "material": name}))
    return tuple(float(x) for x in params["eta.value"]), tuple(float(x) for x in params["k.value"])


# ---- kernels ----


def _f4(x) -> np.ndarray:
    x = np.atleast_2d(np.asarray(x, np.float64))
    out = np.zeros((x.shape[0], 4), np.float32)
    out[:, : x.shape[1]] = x
    return out


@dataclass
class Samples:
    wo: np.ndarray  # (n, 3)
    pdf: np.ndarray
    weight: np.ndarray  # (n, 3)
    eta: np.ndarray
    flags: np.ndarray

    @property
    def valid(self) -> np.ndarray:
        return self.flags != 0


class BsdfKernels:
    """kernels/tests/bsdf_test.cl built with every material kind."""

    def __init__(self, cl_env):
        self.env = cl_env
        src = (Path(__file__).resolve().parent / "cl" / "bsdf_test.cl").read_text()
        self.prog = build(cl_env, src, dict.fromkeys(ALL_FEATURES, 1), name="tests/bsdf_test.cl")

    def _run(self, kernel, n, *args):
        run(self.env, self.prog, kernel, n, *args)

    def _sample_out(self, n):
        return np.zeros((n, 4), np.float32), np.zeros((n, 4), np.float32), np.zeros(n, np.int32)

    @staticmethod
    def _samples(wo_pdf, weight_eta, flags) -> Samples:
        return Samples(wo_pdf[:, :3].astype(np.float64), wo_pdf[:, 3].astype(np.float64),
                       weight_eta[:, :3].astype(np.float64), weight_eta[:, 3].astype(np.float64), flags)

    @staticmethod
    def _tables(tables) -> np.ndarray:
        """The BSDF table buffer: the material's (rough plastic), else one unused entry."""
        return np.zeros(1, np.float32) if tables is None else np.ascontiguousarray(tables, np.float32)

    def sample(self, mat, wi, rnd, tables=None) -> Samples:
        """rnd[:, 0] = u_lobe, rnd[:, 1:3] = u; one wi per row."""
        n = len(wi)
        outs = self._sample_out(n)
        self._run("bsdf_sample_given", n, mat, self._tables(tables), _f4(wi), _f4(rnd), *outs, np.int32(n))
        return self._samples(*outs)

    def sample_rng(self, mat, wi, n, seed, tables=None) -> Samples:
        outs = self._sample_out(n)
        self._run("bsdf_sample_rng", n, mat, self._tables(tables), _f4(wi), np.uint32(seed), *outs, np.int32(n))
        return self._samples(*outs)

    def eval_pdf(self, mat, wi, wo, tables=None) -> tuple[np.ndarray, np.ndarray]:
        """wi is one direction or one per wo."""
        wi = np.asarray(wi)
        n = len(wo)
        stride = 1 if wi.ndim == 2 else 0
        out = np.zeros((n, 4), np.float32)
        self._run("bsdf_eval_pdf", n, mat, self._tables(tables), _f4(wi), _f4(wo), out, np.int32(stride), np.int32(n))
        return out[:, :3].astype(np.float64), out[:, 3].astype(np.float64)

    def is_delta(self, mat) -> bool:
        out = np.zeros(1, np.int32)
        self._run("bsdf_is_delta_test", 1, mat, out)
        return bool(out[0])

    def fresnel_conductor(self, cos_i, eta, k) -> np.ndarray:
        n = len(cos_i)
        out = np.zeros((n, 4), np.float32)
        self._run("fresnel_conductor_test", n, np.asarray(cos_i, np.float32), _f4(eta), _f4(k), out, np.int32(n))
        return out[:, :3].astype(np.float64)

    def fresnel_dielectric(self, cos_i, eta) -> np.ndarray:
        """Columns F, cos_t, eta_it, eta_ti."""
        n = len(cos_i)
        inp = np.stack([cos_i, eta], axis=1).astype(np.float32)
        out = np.zeros((n, 4), np.float32)
        self._run("fresnel_dielectric_test", n, inp, out, np.int32(n))
        return out.astype(np.float64)

    @staticmethod
    def _mf_params(ggx, alpha, visible):
        return _f4([alpha[0], alpha[1], float(ggx), float(visible)])

    def mf_eval(self, ggx, alpha, visible, wi, m, wo) -> np.ndarray:
        """Columns D(m), G1(wi, m), pdf(wi, m), G(wi, wo, m)."""
        n = len(m)
        out = np.zeros((n, 4), np.float32)
        self._run("mf_eval_test", n, self._mf_params(ggx, alpha, visible), _f4(wi), _f4(m), _f4(wo), out, np.int32(n))
        return out.astype(np.float64)

    def mf_sample(self, ggx, alpha, visible, wi, u) -> tuple[np.ndarray, np.ndarray]:
        n = len(u)
        out = np.zeros((n, 4), np.float32)
        self._run("mf_sample_test", n, self._mf_params(ggx, alpha, visible), _f4(wi), _f4(u), out, np.int32(n))
        return out[:, :3].astype(np.float64), out[:, 3].astype(np.float64)

    def erf(self, x) -> tuple[np.ndarray, np.ndarray]:
        n = len(x)
        out = np.zeros((n, 2), np.float32)
        self._run("erf_test", n, np.asarray(x, np.float32), out, np.int32(n))
        return out[:, 0].astype(np.float64), out[:, 1].astype(np.float64)


@pytest.fixture(scope="session")
def bk(cl_env):
    return BsdfKernels(cl_env)


# ---- Mitsuba ----


def _mi_si(wi):
    si = mi.SurfaceInteraction3f()
    si.n = mi.Normal3f(0.0, 0.0, 1.0)
    si.sh_frame = mi.Frame3f(mi.Vector3f(0.0, 0.0, 1.0))
    si.wi = mi.Vector3f(*map(float, wi))
    return si


def mitsuba_eval_pdf(spec: Spec, wi, wo):
    bsdf, ctx = mitsuba_bsdf(spec), mi.BSDFContext()
    ev, pdf = np.zeros((len(wo), 3)), np.zeros(len(wo))
    for i in range(len(wo)):
        si, w = _mi_si(wi[i]), mi.Vector3f(*map(float, wo[i]))
        ev[i] = bsdf.eval(ctx, si, w)
        pdf[i] = bsdf.pdf(ctx, si, w)
    return ev, pdf


def mitsuba_sample(spec: Spec, wi, rnd) -> Samples:
    bsdf, ctx = mitsuba_bsdf(spec), mi.BSDFContext()
    n = len(wi)
    s = Samples(np.zeros((n, 3)), np.zeros(n), np.zeros((n, 3)), np.zeros(n), np.zeros(n, np.int32))
    for i in range(n):
        bs, w = bsdf.sample(ctx, _mi_si(wi[i]), float(rnd[i, 0]), mi.Point2f(float(rnd[i, 1]), float(rnd[i, 2])))
        s.wo[i], s.pdf[i], s.weight[i], s.eta[i] = bs.wo, bs.pdf, w, bs.eta
        # Mitsuba marks a failed sample by a zero weight.
        s.flags[i] = MI_TYPE_TO_FLAGS.get(int(bs.sampled_type), 0) if np.any(np.asarray(w) != 0) else 0
    return s


# ---- float64 references, written from the formulas ----


def np_fresnel_dielectric(cos_i, eta):
    """Fresnel equations for relative IOR eta (inside / outside) and signed cos_i: F, cos_t, eta_it, eta_ti."""
    cos_i = np.asarray(cos_i, np.float64)
    eta = np.broadcast_to(np.asarray(eta, np.float64), cos_i.shape)
    outside = cos_i >= 0
    n_i = np.where(outside, 1.0, eta)  # IOR on the incident side, relative to the outside
    n_t = np.where(outside, eta, 1.0)
    c_i = np.abs(cos_i)
    sin_t2 = (n_i / n_t) ** 2 * (1.0 - c_i**2)
    c_t = np.sqrt(np.maximum(0.0, 1.0 - sin_t2))
    with np.errstate(invalid="ignore", divide="ignore"):
        r_s = (n_i * c_i - n_t * c_t) / (n_i * c_i + n_t * c_t)
        r_p = (n_t * c_i - n_i * c_t) / (n_t * c_i + n_i * c_t)
    F = np.where(sin_t2 >= 1.0, 1.0, 0.5 * (r_s**2 + r_p**2))
    F = np.where(eta == 1.0, 0.0, np.where(c_i == 0.0, 1.0, F))
    return F, np.where(outside, -c_t, c_t), n_t / n_i, n_i / n_t


def np_fresnel_conductor(cos_i, eta, k):
    """Unpolarized reflectance for complex IOR n = eta + ik from the complex Fresnel amplitudes."""
    c = np.asarray(cos_i, np.float64)[:, None]
    n = np.asarray(eta, np.float64) + 1j * np.asarray(k, np.float64)
    root = np.sqrt(n * n - (1.0 - c * c) + 0j)  # principal root: the transmitted wave decays
    r_s = (c - root) / (c + root)
    r_p = (n * n * c - root) / (n * n * c + root)
    return 0.5 * (np.abs(r_s) ** 2 + np.abs(r_p) ** 2)


def np_D(ggx, alpha, m):
    """Mitsuba's microfacet distribution (its 1e-20 cut-off included)."""
    au, av = alpha
    m = np.asarray(m, np.float64)
    c2 = m[:, 2] ** 2
    ex2 = (m[:, 0] / au) ** 2 + (m[:, 1] / av) ** 2
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        if ggx:
            D = 1.0 / (np.pi * au * av * (ex2 + c2) ** 2)
        else:
            D = np.exp(-ex2 / c2) / (np.pi * au * av * c2 * c2)
    return np.where(np.nan_to_num(D * m[:, 2]) > 1e-20, D, 0.0)


def np_G1(ggx, alpha, v, m):
    """Mitsuba's Smith masking: exact for GGX, Walter's rational approximation for Beckmann."""
    au, av = alpha
    v, m = np.asarray(v, np.float64), np.asarray(m, np.float64)
    xy2 = (au * v[:, 0]) ** 2 + (av * v[:, 1]) ** 2
    with np.errstate(divide="ignore", invalid="ignore"):
        if ggx:
            g = 2.0 / (1.0 + np.sqrt(1.0 + xy2 / v[:, 2] ** 2))
        else:
            a = np.abs(v[:, 2]) / np.sqrt(xy2)
            g = np.where(a >= 1.6, 1.0, (3.535 * a + 2.181 * a * a) / (1.0 + 2.276 * a + 2.577 * a * a))
    g = np.where(xy2 == 0.0, 1.0, g)
    return np.where(np.sum(v * m, axis=1) * v[:, 2] <= 0.0, 0.0, g)


def np_G1_beckmann_exact(alpha, v):
    """Smith masking of the Beckmann surface from its Lambda, 1 / (1 + Lambda), without approximation."""
    au, av = alpha
    v = np.asarray(v, np.float64)
    a = np.abs(v[:, 2]) / np.sqrt((au * v[:, 0]) ** 2 + (av * v[:, 1]) ** 2)
    erf = np.vectorize(math.erf)
    lam = 0.5 * (erf(a) - 1.0 + np.exp(-a * a) / (a * math.sqrt(math.pi)))
    return 1.0 / (1.0 + lam)


def seed_for(spec, salt=""):
    """A fixed seed per test case (Python's hash() of a string changes between runs)."""
    return zlib.crc32(f"{spec}/{salt}".encode())


def uniform_sphere(n, rng):
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def direction(cos_theta, phi_deg=30.0):
    s = math.sqrt(max(0.0, 1.0 - cos_theta * cos_theta))
    p = math.radians(phi_deg)
    return np.array([s * math.cos(p), s * math.sin(p), cos_theta])


# ---- materials under test ----

AU = Spec("roughconductor", "ggx", (0.3, 0.3), color=(0.95, 0.9, 0.85), metal="Au")
METAL = dict(color=(0.9, 0.7, 0.5), eta=(0.2, 0.9, 1.5), k=(3.0, 2.5, 1.1))
GLASS = dict(color=(0.9, 0.8, 0.7), color2=(0.6, 0.7, 0.8))
ROUGH_ALPHAS = ((0.05, 0.05), (0.5, 0.5), (0.1, 0.4))

ORACLE_SPECS = (
    [Spec("diffuse", color=(0.2, 0.5, 0.8)), Spec("diffuse", color=(0.2, 0.5, 0.8), twosided=True)]
    + [Spec("roughconductor", d, a, v, **METAL) for d in ("beckmann", "ggx") for a in ROUGH_ALPHAS for v in (True, False)]
    + [AU, Spec("roughconductor", "beckmann", (0.2, 0.2), **METAL, twosided=True)]
    + [Spec("roughdielectric", d, a, v, **GLASS) for d in ("beckmann", "ggx") for a in ROUGH_ALPHAS for v in (True, False)]
    + [Spec("roughdielectric", "ggx", (0.3, 0.3), True, int_ior=1.0, ext_ior=1.33, **GLASS)]
)
DELTA_SPECS = [
    Spec("conductor", **METAL),
    Spec("conductor", color=(0.95, 0.9, 0.85), metal="Au"),
    Spec("conductor", **METAL, twosided=True),
    Spec("dielectric", **GLASS),
    Spec("dielectric", int_ior=1.0, ext_ior=1.33, **GLASS),
]


# ---- error function (used by Beckmann visible-normal sampling) ----


def test_erf_and_erfinv_match_float64(bk):
    x = np.linspace(-4.0, 4.0, 2001)
    erf, _ = bk.erf(x)
    ref = np.array([math.erf(v) for v in np.float32(x).astype(np.float64)])
    # Abramowitz-Stegun 7.1.26's 1.5e-7, plus float32 rounding of 1 - poly * exp(-x^2) near erf = 0.
    assert np.max(np.abs(erf - ref)) < 5e-7

    y = np.concatenate([np.linspace(-0.999999, 0.999999, 4001), [-0.9, 0.0, 0.5]])
    _, inv = bk.erf(y)
    # erf(erfinv(y)) = y, judged in float64 through the derivative so that the tails count fairly.
    back = np.array([math.erf(v) for v in inv])
    deriv = 2.0 / math.sqrt(math.pi) * np.exp(-inv * inv)
    x_err = np.abs(back - np.float32(y)) / deriv
    assert np.max(x_err / np.maximum(np.abs(inv), 1e-3)) < 2e-6


# ---- Fresnel ----


def test_fresnel_dielectric_matches_float64(bk, rng):
    cos_i = np.concatenate([rng.uniform(-1, 1, 4000), [0.0, 1.0, -1.0, 0.5, -0.5]])
    for eta in (1.5, 1.33, 1.0 / 1.5, 2.4):
        out = bk.fresnel_dielectric(cos_i, np.full(len(cos_i), eta))
        c32, e32 = np.float32(cos_i).astype(np.float64), float(np.float32(eta))
        F, cos_t, eta_it, eta_ti = np_fresnel_dielectric(c32, e32)
        # Near the critical angle F has an infinite slope in cos_t, so allow the float32 error of
        # cos_t (1e-7 absolute on cos_t^2) to carry through there.
        tol = 2e-6 + 2e-7 / np.maximum(np.abs(cos_t), 1e-4)
        assert np.all(np.abs(out[:, 0] - F) <= tol), f"eta {eta}"
        assert np.all(np.abs(out[:, 1] - cos_t) <= 2e-6 + 2e-7 / np.maximum(np.abs(cos_t), 1e-4))
        np.testing.assert_allclose(out[:, 2], eta_it, rtol=1e-6)
        np.testing.assert_allclose(out[:, 3], eta_ti, rtol=1e-6)
        tir = (1 - c32**2) * (np.where(c32 >= 0, 1 / e32, e32)) ** 2 > 1 + 1e-5
        assert np.all(out[tir, 0] == 1.0) and np.all(out[tir, 1] == 0.0)
        # Snell's law on the returned cosine: eta_it^2 sin_t^2 = sin_i^2 where light is refracted.
        ok = ~tir & (np.abs(cos_t) > 1e-3)
        np.testing.assert_allclose(out[ok, 2] ** 2 * (1 - out[ok, 1] ** 2), 1 - c32[ok] ** 2, atol=3e-6)
        assert np.all(np.sign(out[ok, 1]) == -np.sign(np.where(c32[ok] >= 0, 1.0, -1.0)))
    index_matched = bk.fresnel_dielectric(np.array([0.3, -0.7]), np.array([1.0, 1.0]))
    assert np.all(index_matched[:, 0] == 0.0)


def test_fresnel_conductor_matches_complex_float64(bk, rng):
    n = 4000
    cos_i = np.concatenate([rng.uniform(0, 1, n), [0.0, 1.0]])
    eta = np.concatenate([rng.uniform(0.05, 3.0, (n, 3)), [[0.2, 1.5, 2.0], [0.2, 1.5, 2.0]]])
    k = np.concatenate([rng.uniform(0.0, 6.0, (n, 3)), [[3.0, 0.0, 1.0], [3.0, 0.0, 1.0]]])
    out = bk.fresnel_conductor(cos_i, eta, k)
    ref = np_fresnel_conductor(np.float32(cos_i), np.float32(eta), np.float32(k))
    assert np.max(np.abs(out - ref)) < 5e-6
    # Mitsuba's material "none" (eta 0, k 1) is a perfect mirror at every angle.
    mirror = bk.fresnel_conductor(np.linspace(0, 1, 11), np.zeros((11, 3)), np.ones((11, 3)))
    np.testing.assert_allclose(mirror, 1.0, atol=1e-6)
    au_eta, au_k = mitsuba_metal_ior("Au")
    au = bk.fresnel_conductor(np.linspace(0, 1, 101), np.tile(au_eta, (101, 1)), np.tile(au_k, (101, 1)))
    np.testing.assert_allclose(au, np_fresnel_conductor(np.float32(np.linspace(0, 1, 101)), au_eta, au_k), atol=5e-6)


# ---- microfacet distribution ----

MF_CASES = [(ggx, a, vis) for ggx in (False, True) for a in ROUGH_ALPHAS for vis in (True, False)]


def _mf_id(case):
    ggx, a, vis = case
    return f"{'ggx' if ggx else 'beckmann'}-{a[0]}x{a[1]}-{'vis' if vis else 'all'}"


def _mitsuba_microfacet(ggx, alpha, visible):
    t = mi.MicrofacetType.GGX if ggx else mi.MicrofacetType.Beckmann
    return mi.MicrofacetDistribution(t, alpha[0], alpha[1], visible)


@pytest.mark.parametrize("case", MF_CASES, ids=_mf_id)
def test_microfacet_functions_match_mitsuba(bk, rng, case):
    ggx, alpha, visible = case
    n = 1500
    wi = uniform_sphere(n, rng)
    wi[:, 2] = np.abs(wi[:, 2])
    # Normals near the lobe (where values are large) and anywhere on the hemisphere.
    m = uniform_sphere(n, rng)
    m[:, 2] = np.abs(m[:, 2])
    near = rng.normal(size=(n // 2, 3)) * [alpha[0], alpha[1], 0.0] + [0.0, 0.0, 1.0]
    m[: n // 2] = near / np.linalg.norm(near, axis=1, keepdims=True)
    wo = uniform_sphere(n, rng)
    ours = bk.mf_eval(ggx, alpha, visible, wi, m, wo)
    d = _mitsuba_microfacet(ggx, alpha, visible)
    ref = np.zeros((n, 4))
    for i in range(n):
        a, h, b = (mi.Vector3f(*map(float, v)) for v in (np.float32(wi[i]), np.float32(m[i]), np.float32(wo[i])))
        ref[i] = (d.eval(h), d.smith_g1(a, h), d.pdf(a, h), d.G(a, b, h))
    np.testing.assert_allclose(ours, ref, rtol=ORACLE_RTOL, atol=ORACLE_ATOL)
    # And the float64 formulas, which pin the model independently of either float32 code.
    m32 = np.float32(m).astype(np.float64)
    np.testing.assert_allclose(ours[:, 0], np_D(ggx, alpha, m32), rtol=ORACLE_RTOL, atol=ORACLE_ATOL)
    np.testing.assert_allclose(ours[:, 1], np_G1(ggx, alpha, np.float32(wi), m32), rtol=ORACLE_RTOL, atol=ORACLE_ATOL)

    u = rng.random((n, 2))
    ms, pdf = bk.mf_sample(ggx, alpha, visible, wi, u)
    ref_m, ref_pdf = np.zeros((n, 3)), np.zeros(n)
    for i in range(n):
        h, p = d.sample(mi.Vector3f(*map(float, np.float32(wi[i]))), mi.Point2f(*map(float, np.float32(u[i]))))
        ref_m[i], ref_pdf[i] = h, p
    good = wi[:, 2] > WELL_CONDITIONED_COS
    assert np.max(np.abs(ms - ref_m)[good]) < SAMPLE_WO_ATOL
    np.testing.assert_allclose(pdf[good], ref_pdf[good], rtol=SAMPLE_RTOL, atol=ORACLE_ATOL)
    np.testing.assert_allclose(np.linalg.norm(ms, axis=1), 1.0, atol=1e-6)
    assert np.all(ms[:, 2] >= 0.0)


def _hemisphere_quadrature(alpha_min, n_phi=256, nodes=24):
    """Directions and solid-angle weights on the upper hemisphere, graded towards the pole so that a
    lobe of width alpha there is resolved (geometric panels in theta, each with Gauss-Legendre)."""
    edges = [0.0] + list(np.geomspace(alpha_min / 16, math.pi / 2, 14))
    x, w = np.polynomial.legendre.leggauss(nodes)
    th, tw = [], []
    for a, b in zip(edges[:-1], edges[1:]):
        th.append(0.5 * (b - a) * x + 0.5 * (a + b))
        tw.append(0.5 * (b - a) * w)
    th, tw = np.concatenate(th), np.concatenate(tw)
    phi = (np.arange(n_phi) + 0.5) * (2 * math.pi / n_phi)  # periodic: the midpoint rule is spectral
    T, P = np.meshgrid(th, phi, indexing="ij")
    W = (tw * np.sin(th))[:, None] * np.full(n_phi, 2 * math.pi / n_phi)[None, :]
    d = np.stack([np.sin(T) * np.cos(P), np.sin(T) * np.sin(P), np.cos(T)], axis=-1).reshape(-1, 3)
    return d, W.reshape(-1)


@pytest.mark.parametrize("ggx", [False, True], ids=["beckmann", "ggx"])
def test_microfacet_densities_are_normalised(bk, ggx):
    """Analytic: D cos integrates to 1; the visible-normal density integrates to 1 exactly for GGX
    (Smith G1 is exact there) and to G1_approx / G1_exact for Beckmann, whose G1 is Walter's
    rational approximation while the sampler inverts the exact distribution."""
    for alpha in ROUGH_ALPHAS:
        m, w = _hemisphere_quadrature(min(alpha))
        for cos_i in (1.0, 0.7, 0.2, 0.05):
            wi = np.tile(direction(cos_i), (len(m), 1))
            out = bk.mf_eval(ggx, alpha, True, wi, m, wi)
            assert abs(np.sum(out[:, 0] * m[:, 2] * w) - 1.0) < 2e-4, (alpha, cos_i)
            expected = 1.0
            if not ggx and cos_i < 1.0:
                v = direction(cos_i)[None]
                expected = np_G1(False, alpha, v, np.array([[0.0, 0.0, 1.0]]))[0] / np_G1_beckmann_exact(alpha, v)[0]
            assert abs(np.sum(out[:, 2] * w) - expected) < 2e-4, (alpha, cos_i)


# ---- BSDFs against Mitsuba ----


@pytest.mark.parametrize("spec", ORACLE_SPECS, ids=str)
def test_eval_and_pdf_match_mitsuba(bk, spec):
    rng = np.random.default_rng(seed_for(spec))
    n = 2000
    wi = np.float32(uniform_sphere(n, rng)).astype(np.float64)
    wo = np.float32(uniform_sphere(n, rng)).astype(np.float64)
    # Half of the pairs near the specular configurations, where the rough lobes have their mass.
    h = n // 2
    refl = np.stack([-wi[:h, 0], -wi[:h, 1], wi[:h, 2]], axis=1) + 0.5 * min(spec.alpha) * rng.normal(size=(h, 3))
    wo[:h] = np.float32(refl / np.linalg.norm(refl, axis=1, keepdims=True))
    if spec.is_dielectric:
        wo[: h // 2, 2] *= -1.0  # near the refracted direction too (mirrored reflection is close enough)
    ev, pdf = bk.eval_pdf(spec.material(), wi, wo)
    ref_ev, ref_pdf = mitsuba_eval_pdf(spec, wi, wo)
    assert np.count_nonzero(ref_pdf) > n // 4, "the test pairs must exercise the lobe"
    keep = ~micro_grazing(spec, wi, wo)
    assert keep.sum() > 0.9 * n
    np.testing.assert_allclose(ev[keep], ref_ev[keep], rtol=ORACLE_RTOL, atol=ORACLE_ATOL)
    np.testing.assert_allclose(pdf[keep], ref_pdf[keep], rtol=ORACLE_RTOL, atol=ORACLE_ATOL)


def micro_cosines(spec, wi, wo):
    """min(|wi.m|, |wo.m|) for the generalised half vector m of a rough dielectric (1 elsewhere)."""
    if spec.kind != "roughdielectric":
        return np.ones(len(wi))
    refl = wi[:, 2] * wo[:, 2] > 0
    eta = np.where(wi[:, 2] > 0, spec.int_ior / spec.ext_ior, spec.ext_ior / spec.int_ior)
    m = wi + wo * np.where(refl, 1.0, eta)[:, None]
    m /= np.linalg.norm(m, axis=1, keepdims=True) + 1e-300
    return np.minimum(np.abs(np.sum(wi * m, axis=1)), np.abs(np.sum(wo * m, axis=1)))


def micro_grazing(spec, wi, wo):
    return micro_cosines(spec, wi, wo) < MICRO_GRAZING_COS


def _well_conditioned(spec, wi, s: Samples):
    good = (np.abs(wi[:, 2]) > WELL_CONDITIONED_COS) & (np.abs(s.wo[:, 2]) > WELL_CONDITIONED_COS)
    return good & (micro_cosines(spec, wi, s.wo) > WELL_CONDITIONED_COS)


@pytest.mark.parametrize("spec", ORACLE_SPECS + DELTA_SPECS, ids=str)
def test_sample_matches_mitsuba(bk, spec):
    """Same random numbers, same sample: Mitsuba's parameterisations are followed one to one.
    For smooth lobes this compares the discrete weights and the lobe probabilities (pdf)."""
    rng = np.random.default_rng(seed_for(spec, "sample"))
    n = 2000
    wi = np.float32(uniform_sphere(n, rng)).astype(np.float64)
    rnd = np.float32(rng.random((n, 3))).astype(np.float64)
    ours = bk.sample(spec.material(), wi, rnd)
    ref = mitsuba_sample(spec, wi, rnd)
    assert ref.valid.sum() > n // 5
    # Validity may differ only where a direction sits on the horizon to within rounding.
    edge = (np.abs(wi[:, 2]) < 1e-3) | (np.abs(ref.wo[:, 2]) < 1e-3) | (np.abs(ours.wo[:, 2]) < 1e-3)
    assert np.all((ours.valid == ref.valid) | edge)
    both = ours.valid & ref.valid
    assert np.all(ours.flags[both] == ref.flags[both])
    np.testing.assert_allclose(ours.eta[both], ref.eta[both], rtol=1e-6)
    good = both & _well_conditioned(spec, wi, ref)
    assert good.sum() > n // 5
    assert np.max(np.abs(ours.wo - ref.wo)[good]) < SAMPLE_WO_ATOL
    np.testing.assert_allclose(ours.pdf[good], ref.pdf[good], rtol=SAMPLE_RTOL, atol=ORACLE_ATOL)
    ref_weight = ref.weight
    if spec.kind == "roughdielectric" and not spec.visible:
        # Mitsuba's sampled weight here ignores its own Walter alpha scaling (weight != eval / pdf,
        # off by D / D_scaled); our weight is eval / pdf, so compare with Mitsuba's eval / pdf.
        ev, pdf = mitsuba_eval_pdf(spec, wi[good], ours.wo[good])
        ref_weight = np.zeros_like(ref.weight)
        ref_weight[good] = ev / pdf[:, None]
    np.testing.assert_allclose(ours.weight[good], ref_weight[good], rtol=SAMPLE_RTOL, atol=ORACLE_ATOL)


def test_delta_lobes_have_no_eval_or_pdf(bk, rng):
    wi, wo = uniform_sphere(500, rng), uniform_sphere(500, rng)
    for spec in DELTA_SPECS:
        mat = spec.material()
        assert bk.is_delta(mat)
        ev, pdf = bk.eval_pdf(mat, wi, wo)
        assert np.all(ev == 0.0) and np.all(pdf == 0.0)
    for spec in ORACLE_SPECS:
        assert not bk.is_delta(spec.material())


def test_dielectric_transmission_weight_carries_eta_squared(bk):
    """Radiance transport: entering glass of eta 1.5 divides by 2.25, leaving multiplies by it."""
    spec = Spec("dielectric")
    wi = np.array([direction(0.8), direction(-0.9)])
    s = bk.sample(spec.material(), wi, np.array([[0.999, 0.5, 0.5], [0.999, 0.5, 0.5]]))
    assert np.all(s.flags == (T | DELTA))
    np.testing.assert_allclose(s.weight[:, 0], [1 / 2.25, 2.25], rtol=1e-6)
    np.testing.assert_allclose(s.eta, [1.5, 1 / 1.5], rtol=1e-6)
    F, *_ = np_fresnel_dielectric(wi[:, 2], 1.5)
    np.testing.assert_allclose(s.pdf, 1.0 - F, rtol=1e-5)


# ---- consistency of sample, eval and pdf ----

CONSISTENCY_SPECS = [s for s in ORACLE_SPECS if not s.metal]


@pytest.mark.parametrize("spec", CONSISTENCY_SPECS, ids=str)
def test_sample_weight_is_eval_over_pdf(bk, spec):
    rng = np.random.default_rng(seed_for(spec, "consistency"))
    n = 20000
    wi = uniform_sphere(n, rng)
    s = bk.sample(spec.material(), wi, rng.random((n, 3)))
    v = s.valid
    assert v.sum() > n // 3
    assert np.all(np.isfinite(s.weight[v])) and np.all(s.pdf[v] > 0)
    np.testing.assert_allclose(np.linalg.norm(s.wo[v], axis=1), 1.0, atol=2e-6)
    ev, pdf = bk.eval_pdf(spec.material(), wi[v], s.wo[v])
    good = _well_conditioned(spec, wi[v], Samples(s.wo[v], s.pdf[v], s.weight[v], s.eta[v], s.flags[v]))
    assert np.all(pdf > 0), "a sampled direction must have a nonzero pdf"
    np.testing.assert_allclose(s.pdf[v][good], pdf[good], rtol=SAMPLE_RTOL)
    np.testing.assert_allclose(s.weight[v][good], ev[good] / pdf[good][:, None], rtol=SAMPLE_RTOL, atol=ORACLE_ATOL)
    # Everywhere, conditioning aside, the sampled pdf and the evaluated one agree to a few percent.
    np.testing.assert_allclose(s.pdf[v], pdf, rtol=0.05)
    assert np.all(s.weight[~v] == 0.0)


# ---- reciprocity and the two-sided rule ----


@pytest.mark.parametrize(
    "spec",
    [Spec("diffuse", color=(0.3, 0.6, 0.9))]
    + [Spec("roughconductor", d, a, v, **METAL) for d in ("beckmann", "ggx") for a in ROUGH_ALPHAS for v in (True, False)]
    + [Spec("roughconductor", "ggx", (0.2, 0.3), **METAL, twosided=True)],
    ids=str,
)
def test_reciprocity(bk, rng, spec):
    """f(wi, wo) = f(wo, wi): eval / |cos wo| is symmetric."""
    n = 3000
    wi, wo = uniform_sphere(n, rng), uniform_sphere(n, rng)
    wi[:, 2] = np.abs(wi[:, 2])
    # Half of the pairs near the mirror configuration, where a narrow lobe is nonzero.
    h = n // 2
    near = wi[:h] * [-1, -1, 1] + 0.5 * min(spec.alpha) * rng.normal(size=(h, 3))
    wo[:h] = near / np.linalg.norm(near, axis=1, keepdims=True)
    wo[:, 2] = np.abs(wo[:, 2])
    if spec.twosided:
        wi[: n // 2, 2] *= -1
        wo[: n // 2, 2] *= -1
    wi, wo = np.float32(wi).astype(np.float64), np.float32(wo).astype(np.float64)
    a, _ = bk.eval_pdf(spec.material(), wi, wo)
    b, _ = bk.eval_pdf(spec.material(), wo, wi)
    f_ab = a / np.abs(wo[:, 2:3])
    f_ba = b / np.abs(wi[:, 2:3])
    assert np.count_nonzero(f_ab[:, 0]) > n // 2
    np.testing.assert_allclose(f_ab, f_ba, rtol=1e-4, atol=1e-7)


@pytest.mark.parametrize(
    "spec",
    [Spec("diffuse", color=(0.3, 0.6, 0.9)), Spec("conductor", **METAL)]
    + [Spec("roughconductor", d, (0.1, 0.4), v, **METAL) for d in ("beckmann", "ggx") for v in (True, False)],
    ids=str,
)
def test_twosided_rule(bk, rng, spec):
    """One-sided reflectors are black from below; MAT_TWOSIDED mirrors both directions through the
    tangent plane (Mitsuba's twosided with one nested BSDF)."""
    n = 3000
    up = uniform_sphere(n, rng)
    up[:, 2] = np.abs(up[:, 2]) + 1e-3
    up /= np.linalg.norm(up, axis=1, keepdims=True)
    down = up * [1, 1, -1]
    wo = uniform_sphere(n, rng)
    rnd = rng.random((n, 3))
    one = spec.material()
    two = replace(spec, twosided=True).material()

    s = bk.sample(one, down, rnd)
    assert not s.valid.any()
    ev, pdf = bk.eval_pdf(one, down, wo)
    assert np.all(ev == 0) and np.all(pdf == 0)

    above = bk.sample(two, up, rnd)
    below = bk.sample(two, down, rnd)
    assert above.valid.sum() > n // 3
    assert np.array_equal(above.flags, below.flags)
    np.testing.assert_array_equal(below.wo, above.wo * [1, 1, -1])
    np.testing.assert_array_equal(below.weight, above.weight)
    np.testing.assert_array_equal(below.pdf, above.pdf)
    ev_up, pdf_up = bk.eval_pdf(two, up, wo)
    ev_down, pdf_down = bk.eval_pdf(two, down, wo * [1, 1, -1])
    np.testing.assert_array_equal(ev_up, ev_down)
    np.testing.assert_array_equal(pdf_up, pdf_down)
    # Seen from above, the flag changes nothing.
    ev_one, pdf_one = bk.eval_pdf(one, up, wo)
    np.testing.assert_array_equal(ev_one, ev_up)
    np.testing.assert_array_equal(pdf_one, pdf_up)


@pytest.mark.parametrize("spec", [Spec("dielectric", **GLASS), Spec("roughdielectric", "ggx", (0.3, 0.3), **GLASS)], ids=str)
def test_dielectrics_ignore_the_twosided_flag(bk, rng, spec):
    n = 2000
    wi, wo, rnd = uniform_sphere(n, rng), uniform_sphere(n, rng), rng.random((n, 3))
    two = replace(spec, twosided=True)
    a, b = bk.sample(spec.material(), wi, rnd), bk.sample(two.material(), wi, rnd)
    np.testing.assert_array_equal(a.wo, b.wo)
    np.testing.assert_array_equal(a.weight, b.weight)
    ea, pa = bk.eval_pdf(spec.material(), wi, wo)
    eb, pb = bk.eval_pdf(two.material(), wi, wo)
    np.testing.assert_array_equal(ea, eb)
    np.testing.assert_array_equal(pa, pb)


# ---- feature switches ----

SUBSET_KERNEL = """
#include "bsdf/bsdf.h"
__kernel void bsdf_subset(__global const Material* mat, __global float4* out) {
    Material m = mat[0];
    vec3 wi = v3(0.0f, 0.6f, 0.8f), wo = v3(0.0f, -0.6f, 0.8f);
    BSDFTables tables = 0;
    BSDFSample bs = bsdf_sample(&m, tables, v3s(0.5f), wi, 0.3f, (float2)(0.2f, 0.7f));
    out[0] = v4_from3(bs.wo, bs.pdf);
    out[1] = v4_from3(bs.weight, (float)bs.flags);
    out[2] = v4_from3(bsdf_eval(&m, tables, v3s(0.5f), wi, wo), bsdf_pdf(&m, tables, wi, wo));
    out[3] = (float4)(bsdf_is_delta(&m) ? 1.0f : 0.0f, 0.0f, 0.0f, 0.0f);
}
"""

# Symbols that must be in the program exactly when one of the listed switches is on.
FEATURE_SYMBOLS = {
    "diffuse_sample": {"HAS_DIFFUSE"},
    "conductor_sample": {"HAS_CONDUCTOR"},
    "roughconductor_sample": {"HAS_ROUGHCONDUCTOR"},
    "dielectric_sample": {"HAS_DIELECTRIC"},
    "roughdielectric_sample": {"HAS_ROUGHDIELECTRIC"},
    "plastic_sample": {"HAS_PLASTIC"},
    "thindielectric_sample": {"HAS_THINDIELECTRIC"},
    "roughplastic_sample": {"HAS_ROUGHPLASTIC"},
    "roughplastic_transmittance": {"HAS_ROUGHPLASTIC"},
    "fresnel_conductor": {"HAS_CONDUCTOR", "HAS_ROUGHCONDUCTOR"},
    "fresnel_dielectric": {"HAS_DIELECTRIC", "HAS_ROUGHDIELECTRIC", "HAS_PLASTIC", "HAS_THINDIELECTRIC", "HAS_ROUGHPLASTIC"},
    "mf_D": {"HAS_ROUGHCONDUCTOR", "HAS_ROUGHDIELECTRIC", "HAS_ROUGHPLASTIC"},
    "mf_erfinv": {"HAS_ROUGHCONDUCTOR", "HAS_ROUGHDIELECTRIC", "HAS_ROUGHPLASTIC"},
    "warp_disk_concentric": {"HAS_DIFFUSE", "HAS_ROUGHCONDUCTOR", "HAS_ROUGHDIELECTRIC", "HAS_PLASTIC", "HAS_ROUGHPLASTIC"},
}

SUBSETS = [frozenset(c) for r in range(len(ALL_FEATURES) + 1) for c in itertools.combinations(ALL_FEATURES, r)]


def test_absent_features_leave_no_code():
    for subset in SUBSETS:
        src = kernelsrc.assemble([("tests/bsdf_subset.cl", SUBSET_KERNEL)], dict.fromkeys(subset, 1)).source
        for symbol, needs in FEATURE_SYMBOLS.items():
            present = re.search(rf"\b{symbol}\s*\(", src) is not None
            assert present == bool(needs & subset), f"{symbol} with {sorted(subset)}"


def _build_subset(cl_env, subset):
    return build(cl_env, SUBSET_KERNEL, dict.fromkeys(subset, 1), name="tests/bsdf_subset.cl")


@pytest.mark.parametrize(
    "subset", [frozenset(), frozenset(ALL_FEATURES)] + [frozenset([f]) for f in ALL_FEATURES], ids=lambda s: "+".join(sorted(s)) or "none"
)
def test_dispatcher_builds(cl_env, subset):
    _build_subset(cl_env, subset)


@pytest.mark.slow
@pytest.mark.parametrize("subset", SUBSETS, ids=lambda s: "+".join(sorted(s)) or "none")
def test_dispatcher_builds_every_subset(cl_env, subset):
    _build_subset(cl_env, subset)


def test_kind_left_out_gives_no_sample(cl_env):
    prog = _build_subset(cl_env, {"HAS_DIFFUSE"})
    out = np.zeros((4, 4), np.float32)
    run(cl_env, prog, "bsdf_subset", 1, Spec("roughconductor", **METAL).material(), out)
    assert out[1, 3] == 0 and np.all(out[1, :3] == 0) and np.all(out[2] == 0) and out[3, 0] == 0
    run(cl_env, prog, "bsdf_subset", 1, Spec("diffuse", color=(0.5, 0.5, 0.5)).material(), out)
    assert out[1, 3] == (R | DIFFUSE)
    np.testing.assert_allclose(out[2, :3], 0.5 / math.pi * 0.8, rtol=1e-6)


def edge_incidences(n: int, rng) -> np.ndarray:
    """n uniform directions whose first 1000 are 200 each at |cos| 1e-7, 1e-5, 1e-3, 1e-2 and 1
    (alternately above and below): the grazing and normal incidences where a lobe's formulas
    divide by small numbers."""
    wi = uniform_sphere(n, rng)
    for j, z in enumerate([1e-7, 1e-5, 1e-3, 1e-2, 1.0]):
        rows = slice(j * 200, j * 200 + 200)
        xy = wi[rows, :2] / np.linalg.norm(wi[rows, :2], axis=1, keepdims=True) * math.sqrt(1 - z * z)
        wi[rows] = np.column_stack([xy, np.where(np.arange(200) % 2, z, -z)])
    return wi


@pytest.mark.parametrize("spec", ORACLE_SPECS + DELTA_SPECS, ids=str)
def test_no_nonfinite_values_at_the_edges(bk, rng, spec):
    """Grazing and normal incidence, random numbers at the ends of [0, 1): never NaN or Inf (the
    renderer counts non-finite samples and must report none)."""
    n = 4000
    wi = edge_incidences(n, rng)
    ends = np.array([0.0, 0.5, 1.0 - 2.0**-24])
    rnd = rng.random((n, 3))
    rnd[:2700] = ends[np.array(list(itertools.product(range(3), repeat=3)))[rng.integers(0, 27, 2700)]]
    s = bk.sample(spec.material(), wi, rnd)
    for name in ("wo", "pdf", "weight", "eta"):
        assert np.all(np.isfinite(getattr(s, name))), name
    assert np.all(s.pdf >= 0) and np.all(s.weight >= 0)
    # Half of the pairs at the sampled directions (failed samples: the normal instead).
    wo = np.where(s.valid[:, None], s.wo, [0.0, 0.0, 1.0])
    wo[n // 2 :] = uniform_sphere(n - n // 2, rng)
    ev, pdf = bk.eval_pdf(spec.material(), wi, wo)
    assert np.all(np.isfinite(ev)) and np.all(np.isfinite(pdf))
    assert np.all(ev >= 0) and np.all(pdf >= 0)
