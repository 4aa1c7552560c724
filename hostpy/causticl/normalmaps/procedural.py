"""Procedural normal maps, their blur for deforming-surface sequences, and normal-map EXR files.

Gaussian random heightfields in the manner of Heitz, "Generating Procedural Beckmann Surfaces":
the height is a sum of N cosines h(x) = sum_i cos(2 pi f_i . x + phi_i) with uniform random phases
phi_i and Gaussian-distributed frequency vectors f_i ~ N(0, diag(nu_x^2, nu_y^2)). By the central
limit theorem the heights and their slopes are Gaussian; the height autocorrelation is
exp(-x^2 / l_x^2 - y^2 / l_y^2) with nu = 1 / (sqrt(2) pi l), l the correlation length.

Units: positions x, y and correlation lengths are in texels of the generated map (x along the
columns = u, y along the rows = v). For the slopes the documented autocorrelations follow from
the height's: at an offset r along the slope's own axis (1 - 2 r^2 / l^2) exp(-r^2 / l^2), across
it exp(-r^2 / l^2), so l is the offset at which a slope's transverse correlation falls to 1/e.

The slopes are the exact gradient of the heightfield (sums of sines, no finite differences), then
each axis is scaled so that the map's own slope standard deviation is the requested one. With
different per-axis values the map is not exactly a gradient field any more, which a normal map
need not be.

slope_correlation rho correlates the two slopes (the waves map of the SMS reference's Sphere scene
measures rho = -0.27): the frequencies are drawn from N(0, C) with
C = [[nu_x^2, rho nu_x nu_y], [rho nu_x nu_y, nu_y^2]], an anisotropic spectrum turned off the axes, so the slopes stay a gradient field and their
correlation is rho in expectation. The height autocorrelation becomes exp(-2 pi^2 r^T C r): along
each axis still exp(-r^2 / l^2), so l keeps its meaning; a slope's transverse autocorrelation
becomes (1 - 2 rho^2 r^2 / l^2) exp(-r^2 / l^2). rho = 0 draws exactly the uncorrelated map.
"""

from __future__ import annotations

import os

import numpy as np

from causticl.errors import InputError
from causticl.normalmaps.convert import normals_to_slopes, read_normal_image, slopes_to_normals

# Cosines summed per map: the slope histogram is Gaussian to within the sampling noise of a
# 512^2 map, and the cost (two matrix products of N x W by N x H) stays well under a second.
DEFAULT_NUM_WAVES = 1024
# Tileable maps round frequencies to the integer lattice of the torus; a draw landing on the
# zero frequency (no slope) is drawn again, this many times at most before giving up.
TILEABLE_REDRAWS = 64
# |slope_correlation| must stay below this: at 1 the frequency covariance is singular (every
# wave runs along one diagonal, the map degenerates to ridges).
MAX_SLOPE_CORRELATION = 0.99


def _pair(value, what: str) -> tuple[float, float]:
    a = np.asarray(value, np.float64).reshape(-1)
    if a.size == 1:
        a = np.repeat(a, 2)
    if a.size != 2 or not np.all(np.isfinite(a)):
        raise InputError(f"{what}: expected one or two finite numbers, got {value!r}")
    return float(a[0]), float(a[1])


def _frequencies(z: np.ndarray, nu: np.ndarray, rho: float) -> np.ndarray:
    """Standard normal draws (N, 2) -> frequencies ~ N(0, C) (module docstring), through the
    Cholesky factor of C; rho = 0 gives exactly z * nu."""
    fx = z[:, 0] * nu[0]
    fy = (rho * z[:, 0] + np.sqrt(1.0 - rho * rho) * z[:, 1]) * nu[1]
    return np.stack([fx, fy], axis=1)


def _resolution(resolution) -> tuple[int, int]:
    r = np.asarray(resolution).reshape(-1)
    if r.size == 1:
        r = np.repeat(r, 2)
    if r.size != 2 or np.any(r < 1) or np.any(r != np.floor(r)):
        raise InputError(f"resolution: expected (width, height) positive integers, got {resolution!r}")
    return int(r[0]), int(r[1])


def gaussian_slopes(
    slope_std,
    correlation_length,
    resolution,
    *,
    tileable: bool = False,
    seed: int = 0,
    num_waves: int = DEFAULT_NUM_WAVES,
    slope_correlation: float = 0.0,
) -> np.ndarray:
    """(H, W, 2) float64 slopes of a Gaussian random heightfield (see the module docstring).

    slope_std: standard deviation of the slopes, one value or (x, y).
    correlation_length: l in texels, one value or (l_x, l_y).
    resolution: (width, height) or one int for a square map.
    tileable: frequencies on the integer lattice of the map's torus, so the map wraps seamlessly.
    slope_correlation: correlation between the x and y slopes, in (-MAX_SLOPE_CORRELATION,
    MAX_SLOPE_CORRELATION) (module docstring).
    """
    sx_std, sy_std = _pair(slope_std, "slope_std")
    lx, ly = _pair(correlation_length, "correlation_length")
    w, h = _resolution(resolution)
    if sx_std < 0.0 or sy_std < 0.0:
        raise InputError(f"slope_std must not be negative, got {slope_std!r}")
    if lx <= 0.0 or ly <= 0.0:
        raise InputError(f"correlation_length must be positive, got {correlation_length!r}")
    if int(num_waves) < 1:
        raise InputError(f"num_waves must be at least 1, got {num_waves!r}")
    rho = float(slope_correlation)
    if not abs(rho) < MAX_SLOPE_CORRELATION:
        raise InputError(f"slope_correlation must lie within +-{MAX_SLOPE_CORRELATION}, got {slope_correlation!r}")
    n = int(num_waves)
    rng = np.random.default_rng(seed)
    nu = np.array([1.0 / (np.sqrt(2.0) * np.pi * lx), 1.0 / (np.sqrt(2.0) * np.pi * ly)])
    f = _frequencies(rng.normal(0.0, 1.0, (n, 2)), nu, rho)
    if tileable:
        res = np.array([w, h], np.float64)
        k = np.rint(f * res)
        for _ in range(TILEABLE_REDRAWS):
            zero = np.all(k == 0.0, axis=1)
            if not zero.any():
                break
            k[zero] = np.rint(_frequencies(rng.normal(0.0, 1.0, (int(zero.sum()), 2)), nu, rho) * res)
        else:
            raise InputError(
                f"correlation_length {correlation_length!r} is too long for a tileable {w}x{h} map: "
                "its frequencies round to zero on the texel lattice"
            )
        f = k / res
    phase = rng.uniform(0.0, 2.0 * np.pi, n)
    # cos(a + b) with a along x and b along y: the N x (W H) sum becomes matrix products of
    # N x W and N x H factors, sin(a + b) = sin a cos b + cos a sin b.
    a = 2.0 * np.pi * f[:, 0:1] * np.arange(w)[None, :]
    b = 2.0 * np.pi * f[:, 1:2] * np.arange(h)[None, :] + phase[:, None]
    sa, ca, sb, cb = np.sin(a), np.cos(a), np.sin(b), np.cos(b)
    slopes = np.empty((h, w, 2), np.float64)
    for axis, target in ((0, sx_std), (1, sy_std)):
        omega = 2.0 * np.pi * f[:, axis : axis + 1]
        g = -(cb.T @ (omega * sa) + sb.T @ (omega * ca))  # d/dx_axis of sum cos(a + b)
        std = g.std()
        slopes[..., axis] = g * (target / std) if std > 0.0 else 0.0
    return slopes


def gaussian_normalmap(
    slope_std,
    correlation_length,
    resolution,
    *,
    tileable: bool = False,
    seed: int = 0,
    num_waves: int = DEFAULT_NUM_WAVES,
    slope_correlation: float = 0.0,
) -> np.ndarray:
    """(H, W, 3) float32 unit normals (z up) of gaussian_slopes(...) (same parameters)."""
    return slopes_to_normals(
        gaussian_slopes(
            slope_std, correlation_length, resolution, tileable=tileable, seed=seed, num_waves=num_waves,
            slope_correlation=slope_correlation,
        )
    )


def blur_slopes(slopes: np.ndarray, radius: float, *, wrap: bool = False) -> np.ndarray:
    """Gaussian blur of (H, W, C) slopes with standard deviation `radius` texels.

    Done in the Fourier domain (each frequency f scaled by exp(-2 pi^2 radius^2 |f|^2)), so blurs
    compose exactly (radius a then b equals sqrt(a^2 + b^2)) and the variance falls strictly with
    the radius. wrap: periodic (for tileable maps); otherwise mirrored at the edges (the map is
    extended by its reflection, which keeps edge texels from mixing with the opposite side).
    """
    r = float(radius)
    if not np.isfinite(r) or r < 0.0:
        raise InputError(f"blur radius must be a finite number >= 0, got {radius!r}")
    s = np.asarray(slopes, np.float64)
    if r == 0.0:
        return s.copy()
    h, w = s.shape[:2]
    ext = s if wrap else np.concatenate([np.concatenate([s, s[:, ::-1]], 1), np.concatenate([s[::-1], s[::-1, ::-1]], 1)], 0)
    eh, ew = ext.shape[:2]
    fy = np.fft.fftfreq(eh)[:, None]
    fx = np.fft.rfftfreq(ew)[None, :]
    g = np.exp(-2.0 * np.pi**2 * r * r * (fx * fx + fy * fy))
    spec = np.fft.rfft2(ext, axes=(0, 1)) * g[..., None]
    out = np.fft.irfft2(spec, s=(eh, ew), axes=(0, 1))
    return out[:h, :w]


def blur_normalmap(normals: np.ndarray, radius: float, *, wrap: bool = False) -> np.ndarray:
    """Blurs a normal map through its slopes (blur_slopes) and renormalizes: (H, W, 3) float32.

    radius 0 returns the input unchanged (as float32).
    """
    if float(radius) == 0.0:
        return np.array(normals, np.float32, copy=True)
    return slopes_to_normals(blur_slopes(normals_to_slopes(normals), radius, wrap=wrap))


def write_normalmap_exr(path: str | os.PathLike, normals: np.ndarray) -> None:
    """Writes (H, W, 3) normals (z up; normalized here) as a float RGB EXR, rgb = 0.5 (n + 1)."""
    import OpenImageIO as oiio

    n = np.asarray(normals, np.float64)
    if n.ndim != 3 or n.shape[2] != 3:
        raise InputError(f"normal map to write: expected shape (H, W, 3), got {n.shape}")
    length = np.linalg.norm(n, axis=2, keepdims=True)
    rgb = (0.5 * (n / np.where(length > 0.0, length, 1.0) + 1.0)).astype(np.float32)
    spec = oiio.ImageSpec(n.shape[1], n.shape[0], 3, "float")
    spec.channelnames = ("R", "G", "B")
    spec.attribute("compression", "zip")
    out = oiio.ImageOutput.create(str(path))
    if out is None:
        raise InputError(f"cannot write normal map {path}: {oiio.geterror()}")
    try:
        if not out.open(str(path), spec) or not out.write_image(np.ascontiguousarray(rgb)):
            raise InputError(f"cannot write normal map {path}: {out.geterror()}")
    finally:
        out.close()


def read_normalmap_exr(path: str | os.PathLike) -> np.ndarray:
    """Reads a normal map written by write_normalmap_exr (or any RGB image): (H, W, 3) float32 unit normals."""
    n = read_normal_image(path).astype(np.float64)
    length = np.linalg.norm(n, axis=2, keepdims=True)
    return (n / np.where(length > 0.0, length, 1.0)).astype(np.float32)


_RECIPE_KEYS = {"kind", "slope_std", "correlation_length", "resolution", "tileable", "seed", "num_waves", "slope_correlation", "blur"}


def normalmap_from_recipe(recipe: dict) -> np.ndarray:
    """Normals from a scene's procedural recipe (scene.model.NormalMap.procedural).

    Keys: kind ('gaussian', the only one), the parameters of gaussian_normalmap (slope_std,
    correlation_length, resolution required; tileable, seed, num_waves, slope_correlation
    optional) and blur (a
    radius in texels, wrapping for tileable maps).
    """
    unknown = set(recipe) - _RECIPE_KEYS
    if unknown:
        raise InputError(f"procedural normal map: unknown keys {sorted(unknown)}")
    kind = recipe.get("kind", "gaussian")
    if kind != "gaussian":
        raise InputError(f"procedural normal map: unknown kind {kind!r} (known: 'gaussian')")
    missing = {"slope_std", "correlation_length", "resolution"} - set(recipe)
    if missing:
        raise InputError(f"procedural normal map: missing {sorted(missing)}")
    tileable = bool(recipe.get("tileable", False))
    normals = gaussian_normalmap(
        recipe["slope_std"],
        recipe["correlation_length"],
        recipe["resolution"],
        tileable=tileable,
        seed=int(recipe.get("seed", 0)),
        num_waves=int(recipe.get("num_waves", DEFAULT_NUM_WAVES)),
        slope_correlation=float(recipe.get("slope_correlation", 0.0)),
    )
    return blur_normalmap(normals, float(recipe.get("blur", 0.0)), wrap=tileable)
