"""Mitsuba 3's `thindielectric` (kernels/bsdf/thindielectric.h) against Mitsuba 3 `scalar_rgb`
and float64 numpy: samples of both delta lobes drawn with the same random numbers from the front
and the back of the pane, eval and pdf (zero: nothing but delta lobes), the pane's reflectance
against the series of its internal reflections, the transmitted share against Mitsuba's
eval_null_transmission, and the sampler's lobe frequencies and energy. The Material records are
packed by upload.materials, as the renderer packs them."""

from __future__ import annotations

import math
import types
from dataclasses import dataclass, replace

import numpy as np
import pytest
from test_bsdf import (  # noqa: F401  (bk is a fixture)
    DELTA,
    MI_TYPE_TO_FLAGS,
    ORACLE_ATOL,
    ORACLE_RTOL,
    SAMPLE_RTOL,
    R,
    T,
    Samples,
    bk,
    direction,
    np_fresnel_dielectric,
    seed_for,
    uniform_sphere,
)

from causticl.scene import ior, model
from causticl.upload import materials

mi = pytest.importorskip("mitsuba")
mi.set_variant("scalar_rgb")

pytestmark = pytest.mark.filterwarnings("ignore::pyopencl.RepeatedKernelRetrieval")

# Mitsuba labels the straight-through lobe Null (the pane lets the light pass as if it were not
# there); the kernels call it a delta transmission.
MI_FLAGS = {**MI_TYPE_TO_FLAGS, int(mi.BSDFFlags.Null): T | DELTA}


@dataclass(frozen=True)
class Thin:
    """One thin dielectric, in the form both renderers take. None: the property left out, so that
    Mitsuba's default is the one tested (bk7 in air, no tint textures at all)."""

    int_ior: float | str | None = None
    ext_ior: float | str | None = None
    reflectance: tuple[float, float, float] | None = None
    transmittance: tuple[float, float, float] | None = None
    twosided: bool = False

    def __str__(self) -> str:
        s = f"ior{self.int_ior}/{self.ext_ior}"
        if self.reflectance is not None:
            s += "-r" + ",".join(f"{c:g}" for c in self.reflectance)
        if self.transmittance is not None:
            s += "-t" + ",".join(f"{c:g}" for c in self.transmittance)
        return s + ("-twosided" if self.twosided else "")

    def model(self) -> model.Material:
        m = model.Material(kind="thindielectric", twosided=self.twosided)
        m.int_ior = ior.dielectric_ior(ior.DEFAULT_INT_IOR if self.int_ior is None else self.int_ior)
        m.ext_ior = ior.dielectric_ior(ior.DEFAULT_EXT_IOR if self.ext_ior is None else self.ext_ior)
        if self.reflectance is not None:
            m.specular_reflectance = np.array(self.reflectance, float)
        if self.transmittance is not None:
            m.specular_transmittance = np.array(self.transmittance, float)
        return m

    @property
    def eta(self) -> float:
        m = self.model()
        return m.int_ior / m.ext_ior

    def tints(self) -> tuple[np.ndarray, np.ndarray]:
        return (np.ones(3) if self.reflectance is None else np.array(self.reflectance, float),
                np.ones(3) if self.transmittance is None else np.array(self.transmittance, float))

    def material(self) -> np.ndarray:
        scene = types.SimpleNamespace(materials=[self.model()])
        return materials.material_array(scene, materials.texture_arrays(scene), {})

    def mitsuba_dict(self) -> dict:
        rgb = lambda v: {"type": "rgb", "value": list(v)}  # noqa: E731
        d: dict = {"type": "thindielectric"}
        if self.int_ior is not None:
            d["int_ior"] = self.int_ior
        if self.ext_ior is not None:
            d["ext_ior"] = self.ext_ior
        if self.reflectance is not None:
            d["specular_reflectance"] = rgb(self.reflectance)
        if self.transmittance is not None:
            d["specular_transmittance"] = rgb(self.transmittance)
        return d  # Mitsuba refuses twosided around a transmitting BSDF; the pane is two-sided anyway


SPECS = [
    Thin(),
    Thin(int_ior=1.33),
    Thin(int_ior="diamond"),
    Thin(int_ior=1.9, ext_ior=1.2),
    Thin(int_ior="pet", ext_ior="water"),
    # an air gap in glass: the pane is of lower index, and from |cos| < 0.75 all is reflected
    Thin(int_ior=1.0, ext_ior=1.5),
    Thin(int_ior=1.5, ext_ior=1.5),  # index-matched: nothing reflected
    Thin(reflectance=(0.9, 0.6, 0.3)),
    Thin(int_ior=1.7, transmittance=(0.2, 0.7, 0.95)),
    Thin(int_ior=1.6, reflectance=(0.5, 0.5, 0.5), transmittance=(0.8, 0.9, 1.0)),
    Thin(reflectance=(0.0, 0.0, 0.0)),  # a pane without its reflection: the light is lost there
]


_MI_CACHE: dict = {}


def mitsuba_bsdf(spec: Thin):
    key = replace(spec, twosided=False)
    if key not in _MI_CACHE:
        _MI_CACHE[key] = mi.load_dict(key.mitsuba_dict())
    return _MI_CACHE[key]


def _mi_si(wi):
    si = mi.SurfaceInteraction3f()
    si.n = mi.Normal3f(0.0, 0.0, 1.0)
    si.sh_frame = mi.Frame3f(mi.Vector3f(0.0, 0.0, 1.0))
    si.wi = mi.Vector3f(*map(float, wi))
    return si


def mitsuba_sample(spec, wi, rnd) -> Samples:
    bsdf, ctx = mitsuba_bsdf(spec), mi.BSDFContext()
    n = len(wi)
    s = Samples(np.zeros((n, 3)), np.zeros(n), np.zeros((n, 3)), np.zeros(n), np.zeros(n, np.int32))
    for i in range(n):
        bs, w = bsdf.sample(ctx, _mi_si(wi[i]), float(rnd[i, 0]), mi.Point2f(float(rnd[i, 1]), float(rnd[i, 2])))
        s.wo[i], s.pdf[i], s.weight[i], s.eta[i] = bs.wo, bs.pdf, w, bs.eta
        s.flags[i] = MI_FLAGS.get(int(bs.sampled_type), 0) if np.any(np.asarray(w) != 0) else 0
    return s


def mitsuba_null_transmission(spec, wi) -> np.ndarray:
    bsdf = mitsuba_bsdf(spec)
    return np.array([np.asarray(bsdf.eval_null_transmission(_mi_si(w))) for w in wi], float)


# ---- float64 references ----


def np_pane_reflectance(spec: Thin, cos_i) -> np.ndarray:
    """The pane's reflectance as the series of its paths: R at the front, then, of the light that
    enters (1 - R), the share that the back face reflects (R_b) and the front lets out again
    (1 - R_b), again and again: R + (1 - R)^2 R_b sum (R_b^2)^k = R + (1 - R)^2 R_b / (1 - R_b^2).
    R_b is the back face's Fresnel term seen from inside at the refracted angle (equal to R,
    which Mitsuba's closed form 2 R / (1 + R) takes for granted)."""
    c = np.abs(np.asarray(cos_i, np.float64))
    r, cos_t, *_ = np_fresnel_dielectric(c, spec.eta)
    r_b, *_ = np_fresnel_dielectric(cos_t, spec.eta)  # cos_t < 0: inside, looking at the back face
    r_b = np.where(r >= 1.0, 0.0, r_b)
    return np.where(r >= 1.0, 1.0, r + (1.0 - r) ** 2 * r_b / (1.0 - r_b * r_b))


def _edge(spec: Thin, wi, rnd) -> np.ndarray:
    """Where the lobe choice is float32 rounding's: u_lobe on the reflectance to within 1e-5."""
    return np.abs(rnd[:, 0] - np_pane_reflectance(spec, wi[:, 2])) < 1e-5


def _incident(n, rng) -> np.ndarray:
    """Directions over the whole sphere (front and back), a fifth of them grazing, where the
    reflectance varies fastest."""
    wi = uniform_sphere(n, rng)
    g = wi[: n // 5]
    g[:, 2] = np.sign(g[:, 2]) * rng.uniform(1e-4, 0.05, len(g))
    wi /= np.linalg.norm(wi, axis=1, keepdims=True)
    return np.float32(wi).astype(np.float64)


# ---- against Mitsuba ----


@pytest.mark.parametrize("spec", SPECS, ids=str)
def test_sample_matches_mitsuba(bk, spec):
    """Same random numbers, same lobe, same direction, weight, pdf and eta, from either side."""
    rng = np.random.default_rng(seed_for(spec, "sample"))
    n = 2000
    wi = _incident(n, rng)
    rnd = np.float32(rng.random((n, 3))).astype(np.float64)
    ours = bk.sample(spec.material(), wi, rnd)
    ref = mitsuba_sample(spec, wi, rnd)
    edge = _edge(spec, wi, rnd)
    # Mitsuba marks a failed sample by a zero weight only: an untinted lobe (black reflectance).
    live = ours.valid & np.any(ours.weight != 0, axis=1)
    assert ref.valid.sum() > n // 2
    assert np.all((live == ref.valid) | edge)
    both = live & ref.valid & ~edge
    assert np.all(ours.flags[both] == ref.flags[both])
    assert np.all(np.isin(ours.flags[ours.valid], [R | DELTA, T | DELTA]))
    assert ours.valid.all()  # a pane always reflects or lets through
    np.testing.assert_array_equal(ours.eta, 1.0)
    np.testing.assert_allclose(ours.wo[both], ref.wo[both], rtol=0, atol=1e-7)
    np.testing.assert_allclose(ours.pdf[both], ref.pdf[both], rtol=ORACLE_RTOL, atol=ORACLE_ATOL)
    np.testing.assert_allclose(ours.weight[both], ref.weight[both], rtol=ORACLE_RTOL, atol=ORACLE_ATOL)
    # front and back: both sides were sampled, and both lobes (where the pane has two)
    for side in (wi[:, 2] > 0, wi[:, 2] < 0):
        assert (both & side).sum() > n // 4
    refl, trans = ours.flags == (R | DELTA), ours.flags == (T | DELTA)
    assert trans.any() and refl.any() == (spec.eta != 1.0)
    # the lobes' directions, exactly: the mirror image through the pane, and straight on
    np.testing.assert_array_equal(ours.wo[refl], wi[refl] * [-1, -1, 1])
    np.testing.assert_array_equal(ours.wo[trans], -wi[trans])


@pytest.mark.parametrize("spec", SPECS, ids=str)
def test_eval_and_pdf_are_zero_as_in_mitsuba(bk, spec):
    """Only delta lobes: no density anywhere, not even at the mirror or the straight-through
    direction."""
    rng = np.random.default_rng(seed_for(spec, "eval"))
    n = 600
    wi = _incident(n, rng)
    wo = uniform_sphere(n, rng)
    wo[: n // 3] = wi[: n // 3] * [-1, -1, 1]
    wo[n // 3: 2 * n // 3] = -wi[n // 3: 2 * n // 3]
    ev, pdf = bk.eval_pdf(spec.material(), wi, wo)
    bsdf, ctx = mitsuba_bsdf(spec), mi.BSDFContext()
    for i in range(0, n, 7):
        si, w = _mi_si(wi[i]), mi.Vector3f(*map(float, wo[i]))
        assert np.all(np.asarray(bsdf.eval(ctx, si, w)) == 0) and bsdf.pdf(ctx, si, w) == 0
    assert np.all(ev == 0) and np.all(pdf == 0)
    assert bk.is_delta(spec.material())


@pytest.mark.parametrize("spec", SPECS, ids=str)
def test_transmitted_share_is_mitsubas_null_transmission(bk, spec):
    """What the pane lets through, pdf times weight of the transmission sample, is Mitsuba's
    eval_null_transmission: (1 - R') times the transmittance."""
    rng = np.random.default_rng(seed_for(spec, "null"))
    n = 500
    wi = _incident(n, rng)
    # u_lobe = 1 takes the transmission lobe wherever it has a probability (beyond the critical
    # angle of a pane of lower index there is none: all is reflected)
    s = bk.sample(spec.material(), wi, np.ones((n, 3)))
    trans = s.flags == (T | DELTA)
    assert trans.sum() > n // 10
    ours = np.where(trans[:, None], s.pdf[:, None] * s.weight, 0.0)
    theirs = mitsuba_null_transmission(spec, wi)
    np.testing.assert_allclose(ours, theirs, rtol=ORACLE_RTOL, atol=ORACLE_ATOL)


# ---- against float64 ----


@pytest.mark.parametrize("spec", SPECS, ids=str)
def test_reflectance_is_the_series_of_internal_reflections(bk, spec):
    """The reflection lobe's probability (its pdf, at u_lobe = 0) is the pane's reflectance from
    the series of its paths in float64, on both sides, at normal and grazing incidence."""
    cos = np.concatenate([np.linspace(-1.0, 1.0, 801), [1e-4, -1e-4, 0.999999]])
    cos = cos[cos != 0.0]
    wi = np.stack([np.sqrt(1.0 - cos**2), np.zeros_like(cos), cos], axis=1)
    wi = np.float32(wi).astype(np.float64)
    s = bk.sample(spec.material(), wi, np.zeros((len(cos), 3)))
    ref = np_pane_reflectance(spec, wi[:, 2])
    refl = s.flags == (R | DELTA)
    assert np.all(refl == (ref > 0.0))
    np.testing.assert_allclose(np.where(refl, s.pdf, 0.0), ref, rtol=2e-5, atol=1e-7)
    # the closed form Mitsuba uses, 2 R / (1 + R), is the series
    r, *_ = np_fresnel_dielectric(np.abs(wi[:, 2]), spec.eta)
    np.testing.assert_allclose(2.0 * r / (1.0 + r), ref, rtol=1e-9, atol=1e-15)
    # at normal incidence R = ((eta - 1) / (eta + 1))^2 on either side
    r0 = ((spec.eta - 1.0) / (spec.eta + 1.0)) ** 2
    normal = bk.sample(spec.material(), np.array([[0.0, 0.0, 1.0], [0.0, 0.0, -1.0]]), np.zeros((2, 3)))
    np.testing.assert_allclose(np.where(normal.flags == (R | DELTA), normal.pdf, 0.0), 2.0 * r0 / (1.0 + r0), rtol=1e-5)


@pytest.mark.parametrize("spec", [SPECS[0], SPECS[2], SPECS[5], SPECS[9]], ids=str)
@pytest.mark.parametrize("cos_i", [0.95, 0.5, 0.1, -0.3])
def test_sampler_frequencies_and_energy(bk, spec, cos_i):
    """From one wi, 200k samples of the counter-based RNG: reflection is picked with the pane's
    reflectance R', and the mean weight is R' tint_r + (1 - R') tint_t, which is 1 for an
    untinted pane (a thin dielectric absorbs nothing)."""
    n = 200_000
    wi = direction(cos_i, 40.0)
    s = bk.sample_rng(spec.material(), wi[None], n, seed_for(spec, f"rng{cos_i}"))
    assert np.all(np.isin(s.flags, [R | DELTA, T | DELTA]))
    r = float(np_pane_reflectance(spec, np.array([cos_i]))[0])
    frac = float(np.mean(s.flags == (R | DELTA)))
    assert abs(frac - r) < 4.0 * math.sqrt(r * (1 - r) / n) + 1e-6, (frac, r)
    tint_r, tint_t = spec.tints()
    albedo = r * tint_r + (1.0 - r) * tint_t
    se = s.weight.std(axis=0) / math.sqrt(n)
    assert np.all(np.abs(s.weight.mean(axis=0) - albedo) < 4.0 * se + 1e-6), (s.weight.mean(axis=0), albedo)
    if spec.reflectance is None and spec.transmittance is None:
        np.testing.assert_allclose(albedo, 1.0)


def test_the_two_sides_are_mirror_images(bk, rng):
    """Seen from the back the pane behaves as from the front with both directions mirrored
    through its plane; the twosided flag changes nothing (the pane has two sides by nature)."""
    n = 3000
    up = uniform_sphere(n, rng)
    up[:, 2] = np.abs(up[:, 2]) + 1e-3
    up = np.float32(up / np.linalg.norm(up, axis=1, keepdims=True)).astype(np.float64)
    down = up * [1, 1, -1]
    rnd = rng.random((n, 3))
    spec = SPECS[9]
    for mat in (spec.material(), replace(spec, twosided=True).material()):
        above, below = bk.sample(mat, up, rnd), bk.sample(mat, down, rnd)
        assert (above.flags == (R | DELTA)).any() and (above.flags == (T | DELTA)).any()
        np.testing.assert_array_equal(below.flags, above.flags)
        np.testing.assert_array_equal(below.wo, above.wo * [1, 1, -1])
        np.testing.assert_array_equal(below.weight, above.weight)
        np.testing.assert_array_equal(below.pdf, above.pdf)
    one, two = bk.sample(spec.material(), down, rnd), bk.sample(replace(spec, twosided=True).material(), down, rnd)
    np.testing.assert_array_equal(one.wo, two.wo)
    np.testing.assert_array_equal(one.weight, two.weight)


@pytest.mark.parametrize("spec", SPECS, ids=str)
def test_no_nonfinite_values_at_the_edges(bk, rng, spec):
    n = 2000
    wi = uniform_sphere(n, rng)
    for j, z in enumerate([0.0, 1e-7, 1e-5, 1e-3, 1.0]):
        rows = slice(j * 200, j * 200 + 200)
        xy = wi[rows, :2] / np.linalg.norm(wi[rows, :2], axis=1, keepdims=True) * math.sqrt(1 - z * z)
        wi[rows] = np.column_stack([xy, np.where(np.arange(200) % 2, z, -z)])
    ends = np.array([0.0, 0.5, 1.0 - 2.0**-24])
    rnd = rng.random((n, 3))
    rnd[:1000] = ends[rng.integers(0, 3, (1000, 3))]
    s = bk.sample(spec.material(), wi, rnd)
    for name in ("wo", "pdf", "weight", "eta"):
        assert np.all(np.isfinite(getattr(s, name))), name
    assert np.all(s.pdf >= 0) and np.all(s.weight >= 0) and np.all(s.pdf <= 1)
    # a sample with a lobe of probability 0 is never drawn (index-matched pane at u_lobe = 0)
    assert np.all(s.pdf[s.valid & np.any(s.weight > 0, axis=1)] > 0)
