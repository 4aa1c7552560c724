"""The microfacet integrals Mitsuba 3's rough plastic rests on, in float64 numpy: the light a
rough dielectric interface lets through, by angle of incidence (its external-transmittance table,
which the kernel interpolates), and the share of the diffuse light it reflects back inside (its
internal reflectance). A shading point cannot afford them; the host computes them once per
material (upload/materials.py).

Mitsuba defines both by one quadrature, and these functions take the same one, so that the
numbers agree to rounding rather than to a quadrature's error: Gauss-Legendre nodes over the
square of random numbers that its visible-normal sampler maps to microfacet normals, so each
node's weight already carries the normals' visible density. Per normal the integrand is what
crosses (1 - F, or F for the reflection) times the masking of the outgoing direction.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from causticl.opencl.constants import MAT_TABLE_RES

# Mitsuba's distributions raise the roughness to at least this (alpha = 0 would make D a delta).
MITSUBA_MIN_ALPHA = 1e-4
# Incidence cosines of the table: MAT_TABLE_RES evenly spaced on [0, 1], the first raised off
# the horizon, where the incident direction has no visible normals.
TABLE_MIN_COS = 1e-6
# Gauss-Legendre nodes per axis of the sample square: more where the interface is seen from its
# denser side, whose total internal reflection cuts the integrand off inside the square.
QUAD_NODES_DENSER_OUTSIDE = 32
QUAD_NODES_DENSER_INSIDE = 128
# Mitsuba's visible-normal sampler keeps its random numbers this far from 0 and 1, where the
# Beckmann inversion's logarithm and erfinv diverge; the quadrature nodes never reach it.
BECKMANN_U_EPS = 1e-6
# Newton steps of the Beckmann inversion: Mitsuba's three, from its closed-form first guess (the
# sampler's normals, and so the quadrature, depend on where those steps leave it).
BECKMANN_NEWTON_STEPS = 3
# Keeps that iterate inside erfinv's domain (-1, 1).
ERF_DOMAIN_EPS = 1e-15
# Smith's Beckmann masking is Walter et al.'s rational fit, exactly 1 beyond this a = 1 / (alpha tan).
BECKMANN_G1_A_MAX = 1.6

_erf = np.vectorize(math.erf, otypes=[np.float64])


def _erfinv(y: np.ndarray) -> np.ndarray:
    """Inverse error function on (-1, 1): Giles' single-precision form refined by Newton on erf."""
    y = np.asarray(y, np.float64)
    w = -np.log((1.0 - y) * (1.0 + y))
    central = w < 5.0
    wc, wt = w - 2.5, np.sqrt(np.maximum(w, 5.0)) - 3.0
    pc = np.polyval([2.81022636e-08, 3.43273939e-07, -3.5233877e-06, -4.39150654e-06, 0.00021858087,
                     -0.00125372503, -0.00417768164, 0.246640727, 1.50140941], wc)
    pt = np.polyval([-0.000200214257, 0.000100950558, 0.00134934322, -0.00367342844, 0.00573950773,
                     -0.0076224613, 0.00943887047, 1.00167406, 2.83297682], wt)
    x = np.where(central, pc, pt) * y
    for _ in range(3):
        x = x - (_erf(x) - y) / (2.0 / math.sqrt(math.pi) * np.exp(-x * x))
    return x


def _visible_slopes_beckmann(cos_i: np.ndarray, u1: np.ndarray, u2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Slopes of the alpha = 1 Beckmann normals visible from cos_i (the incident direction in
    the xz-plane): the x slope by Newton on its marginal CDF in the erf domain (Jakob 2014)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        tan_i = np.sqrt(np.maximum(0.0, 1.0 - cos_i * cos_i)) / cos_i
        cot_i = 1.0 / tan_i
    maxval = _erf(cot_i)
    u1 = np.clip(u1, BECKMANN_U_EPS, 1.0 - BECKMANN_U_EPS)
    u2 = np.clip(u2, BECKMANN_U_EPS, 1.0 - BECKMANN_U_EPS)
    x = maxval - (maxval + 1.0) * _erf(np.sqrt(-np.log(u1)))
    c = tan_i / math.sqrt(math.pi)
    target = u1 * (1.0 + maxval + c * np.exp(-cot_i * cot_i))
    for _ in range(BECKMANN_NEWTON_STEPS):
        slope = _erfinv(x)
        value = 1.0 + x + c * np.exp(-slope * slope) - target
        x = np.clip(x - value / (1.0 - slope * tan_i), -1.0 + ERF_DOMAIN_EPS, 1.0 - ERF_DOMAIN_EPS)
    return _erfinv(x), np.broadcast_to(_erfinv(2.0 * u2 - 1.0), x.shape)


def _disk_concentric(u1: np.ndarray, u2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Shirley and Chiu's concentric map with Mitsuba's quadrant orientation."""
    x, y = 2.0 * u1 - 1.0, 2.0 * u2 - 1.0
    steep = np.abs(x) < np.abs(y)
    r, rp = np.where(steep, y, x), np.where(steep, x, y)
    with np.errstate(divide="ignore", invalid="ignore"):
        phi = np.where(r != 0.0, 0.25 * np.pi * rp / r, 0.0)
    phi = np.where(steep, 0.5 * np.pi - phi, phi)
    return r * np.cos(phi), r * np.sin(phi)


def _visible_slopes_ggx(cos_i: np.ndarray, u1: np.ndarray, u2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Slopes of the alpha = 1 GGX normals visible from cos_i: a disk point projected from the
    incident direction onto the hemisphere (Heitz 2018)."""
    px, py = _disk_concentric(u1, u2)
    s = 0.5 * (1.0 + cos_i)
    h = np.sqrt(np.maximum(0.0, 1.0 - px * px))
    py = h + s * (py - h)
    z = np.sqrt(np.maximum(0.0, 1.0 - px * px - py * py))
    sin_i = np.sqrt(np.maximum(0.0, 1.0 - cos_i * cos_i))
    norm = 1.0 / (sin_i * py + cos_i * z)
    return (cos_i * py - sin_i * z) * norm, np.broadcast_to(px * norm, (cos_i * py).shape)


def _masking(ggx: bool, alpha: float, v: np.ndarray, m: np.ndarray) -> np.ndarray:
    """Smith's G1 of direction v over normals m (last axis xyz), Mitsuba's forms."""
    xy2 = alpha * alpha * (v[..., 0] ** 2 + v[..., 1] ** 2)
    with np.errstate(divide="ignore", invalid="ignore"):
        tan2 = xy2 / (v[..., 2] ** 2)
        if ggx:
            g = 2.0 / (1.0 + np.sqrt(1.0 + tan2))
        else:
            a = 1.0 / np.sqrt(tan2)
            g = np.where(a >= BECKMANN_G1_A_MAX, 1.0, (3.535 * a + 2.181 * a * a) / (1.0 + 2.276 * a + 2.577 * a * a))
    g = np.where(xy2 == 0.0, 1.0, g)
    return np.where(np.sum(v * m, axis=-1) * v[..., 2] <= 0.0, 0.0, g)


def _fresnel(cos_i: np.ndarray, eta: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Dielectric Fresnel for signed cos_i and relative IOR eta: (F, signed cos_t, eta_ti)."""
    outside = cos_i >= 0.0
    eta_it = np.where(outside, eta, 1.0 / eta)
    eta_ti = 1.0 / eta_it
    cos_t2 = 1.0 - (1.0 - cos_i * cos_i) * eta_ti * eta_ti
    ci, ct = np.abs(cos_i), np.sqrt(np.maximum(0.0, cos_t2))
    with np.errstate(divide="ignore", invalid="ignore"):
        a_s = (ci - eta_it * ct) / (ci + eta_it * ct)
        a_p = (ct - eta_it * ci) / (ct + eta_it * ci)
    f = np.where(cos_t2 <= 0.0, 1.0, 0.5 * (a_s * a_s + a_p * a_p))
    f = np.where(ci == 0.0, 1.0, f) if eta != 1.0 else np.zeros_like(ci)
    return f, np.where(outside, -ct, ct), eta_ti


def _quadrature(ggx: bool, alpha: float, eta: float):
    """(wi, m, weights): the table's incident directions (T, 1, 3), the visible normals that the
    nodes map to (T, N, 3) and the nodes' weights (N,), summing to 1."""
    res = QUAD_NODES_DENSER_OUTSIDE if eta > 1.0 else QUAD_NODES_DENSER_INSIDE
    nodes, weights = np.polynomial.legendre.leggauss(res)
    u = 0.5 * nodes + 0.5
    w = (np.outer(weights, weights) * 0.25).reshape(-1)  # node (u[j], u[i]) at i * res + j
    mu = np.maximum(TABLE_MIN_COS, np.linspace(0.0, 1.0, MAT_TABLE_RES))[:, None]
    wi = np.stack([np.sqrt(1.0 - mu * mu), np.zeros_like(mu), mu], axis=-1)
    # The incident direction stretched to alpha = 1; it stays in the xz-plane, so the slopes
    # need no rotation back.
    cos_s = mu / np.sqrt(alpha * alpha * (1.0 - mu * mu) + mu * mu)
    if ggx:
        sx, sy = _visible_slopes_ggx(cos_s, np.tile(u, res)[None, :], np.repeat(u, res)[None, :])
    else:
        # Beckmann's x slope depends on u[j] alone and its y slope on u[i] alone: solve per node
        # row, then spread over the square.
        sx, sy = _visible_slopes_beckmann(cos_s, u[None, :], u[None, :])
        sx, sy = np.tile(sx, res), np.repeat(sy, res, axis=-1)
    m = np.stack([-alpha * sx, -alpha * sy, np.ones_like(sx)], axis=-1)
    return wi, m / np.linalg.norm(m, axis=-1, keepdims=True), w


def external_transmittance(ggx: bool, alpha: float, eta: float) -> np.ndarray:
    """The share of the light from each table direction that a rough interface of relative IOR
    eta lets into the lower medium, unmasked: the mean of (1 - F) G1(refracted) over visible normals."""
    wi, m, w = _quadrature(ggx, alpha, eta)
    cos_im = np.sum(wi * m, axis=-1)
    f, cos_t, eta_ti = _fresnel(cos_im, eta)
    wt = m * (cos_im * eta_ti + cos_t)[..., None] - wi * eta_ti[..., None]
    g = _masking(ggx, alpha, wt, m) * (1.0 - f)
    g = np.where(wt[..., 2] * wi[..., 2] >= 0.0, 0.0, g)
    return g @ w


def internal_reflectance(ggx: bool, alpha: float, eta: float) -> float:
    """The share of diffuse light from below that the interface reflects back down, as Mitsuba
    takes it: twice the mean over the table directions of cos times the reflectance seen from
    inside (relative IOR 1 / eta)."""
    wi, m, w = _quadrature(ggx, alpha, 1.0 / eta)
    cos_im = np.sum(wi * m, axis=-1)
    f, _, _ = _fresnel(cos_im, 1.0 / eta)
    wr = 2.0 * cos_im[..., None] * m - wi
    g = _masking(ggx, alpha, wr, m) * f
    g = np.where((wr[..., 2] <= 0.0) | (wi[..., 2] <= 0.0), 0.0, g)
    return float(2.0 * np.mean((g @ w) * wi[:, 0, 2]))


@functools.lru_cache(maxsize=64)
def rough_interface_tables(distribution: str, alpha: float, eta: float) -> tuple[np.ndarray, float]:
    """(external transmittance table, internal reflectance) of one rough coating of relative
    IOR eta, cached: materials that share a coating share its quadrature."""
    ggx, alpha = distribution == "ggx", max(float(alpha), MITSUBA_MIN_ALPHA)
    table = external_transmittance(ggx, alpha, eta)
    table.setflags(write=False)
    return table, internal_reflectance(ggx, alpha, eta)

