"""The scene's envmap -> the buffers of kernels/scene/envmap.h: its texels (times scale) and the
tables that sample it by luminance, built once here in float64.

A cell is the bilinear patch between four texel centres (W per band, H - 1 bands between the
rows, which lie at v = y / (H - 1)); its weight is its mean corner luminance times its solid
angle, 2 pi / W times the band's height in cos(theta), which is where the sin(theta) of the
lat-long parameterisation enters. The kernel picks a band by the marginal CDF, a cell by the
band's CDF, and a direction uniformly in solid angle within the cell, so the density over a
cell is its probability over its solid angle.
"""

from __future__ import annotations

import math

import numpy as np

from causticl.opencl import structs
from causticl.scene.envmap import envmap_data
from causticl.scene.model import Emitter, Scene
from causticl.upload.materials import LUMINANCE

# Mitsuba 3 pads an envmap's image to at least this many columns and rows (Bitmap::pad_to,
# repeating the last column and row), so that its lookups have two texels each way.
MIN_WIDTH, MIN_HEIGHT = 2, 3


def padded(data: np.ndarray) -> np.ndarray:
    """The image as Mitsuba 3 stores it: float64, padded to MIN_WIDTH x MIN_HEIGHT by edge copies."""
    a = np.asarray(data, dtype=np.float64)
    h, w = a.shape[:2]
    return np.pad(a, ((0, max(MIN_HEIGHT - h, 0)), (0, max(MIN_WIDTH - w, 0)), (0, 0)), mode="edge")


def band_edges(h: int) -> tuple[np.ndarray, np.ndarray]:
    """cos(theta) at the top edge of each of the h - 1 bands (theta_j = pi j / (h - 1)) and the
    band's height in cos(theta), as a product of sines: no cancellation near the poles."""
    theta = np.pi * np.arange(h) / (h - 1)
    height = 2.0 * np.sin(0.5 * (theta[1:] + theta[:-1])) * np.sin(0.5 * (theta[1:] - theta[:-1]))
    return np.cos(theta[:-1]), height


def cell_means(v: np.ndarray) -> np.ndarray:
    """(H - 1, W) means of each cell's four corner values, for (H, W) values at the texel centres
    (the last cell of a band wraps to the first column)."""
    rows = v[:-1] + v[1:]
    return 0.25 * (rows + np.roll(rows, -1, axis=1))


def cell_weights(texels: np.ndarray) -> np.ndarray:
    """(H - 1, W) sampling weights of the cells: mean corner luminance times solid angle; uniform
    for a black map (nothing to favour, and the tables stay defined)."""
    h, w = texels.shape[:2]
    _, height = band_edges(h)
    weight = cell_means(np.maximum(texels @ LUMINANCE, 0.0)) * (2.0 * math.pi / w) * height[:, None]
    if not weight.sum() > 0.0:
        weight = np.ones_like(weight) * height[:, None]
    return weight


def _cdf(weights: np.ndarray) -> np.ndarray:
    """Normalised running sums along the last axis with a leading 0, the last entry exactly 1; a
    zero row becomes uniform (it is never chosen: its marginal probability is 0)."""
    c = np.cumsum(weights, axis=-1)
    total = c[..., -1:]
    uniform = np.broadcast_to(np.arange(1, weights.shape[-1] + 1) / weights.shape[-1], c.shape)
    c = np.where(total > 0.0, c / np.where(total > 0.0, total, 1.0), uniform)
    c[..., -1] = 1.0
    return np.concatenate([np.zeros(c.shape[:-1] + (1,)), c], axis=-1)


def envmap_tables(texels: np.ndarray) -> np.ndarray:
    """The float32 table buffer of kernels/scene/envmap.h for (H, W, 3) padded texels."""
    h, w = texels.shape[:2]
    weight = cell_weights(texels)
    top, height = band_edges(h)
    marginal = _cdf(weight.sum(axis=1))
    bands = _cdf(weight)
    return np.concatenate([top, height, marginal, bands.reshape(-1)]).astype(np.float32)


def mean_radiance(e: Emitter) -> float:
    """The channel mean of the radiance averaged over the sphere of directions (the bilinear
    patches' mean corner values over their solid angles), times scale: the envmap's weight for
    light selection."""
    texels = padded(envmap_data(e))
    h, w = texels.shape[:2]
    _, height = band_edges(h)
    return float((cell_means(texels.mean(axis=2)) * height[:, None]).sum() * (2.0 * math.pi / w) / (4.0 * math.pi)) * e.scale


def envmap_arrays(scene: Scene) -> dict[str, np.ndarray]:
    """env_info, env_texels and env_tables for the scene's envmap; a black placeholder for a
    program that has the switch without an envmap (bench/specialization.py's everything-on)."""
    e = next((x for x in scene.emitters if x.kind == "envmap"), None)
    texels = padded(envmap_data(e)) * e.scale if e is not None else np.zeros((MIN_HEIGHT, MIN_WIDTH, 3))
    rot = np.asarray(e.to_world, dtype=np.float64)[:3, :3] if e is not None else np.eye(3)
    info = structs.zeros("EnvMapInfo", 1)
    for k, name in enumerate(("axis_x", "axis_y", "axis_z")):
        info[name] = np.append(rot[:, k], 0.0)
    info["height"], info["width"] = texels.shape[:2]
    rgba = np.zeros(texels.shape[:2] + (4,), np.float32)
    rgba[..., :3] = texels
    return {"env_info": info, "env_texels": rgba.reshape(-1, 4), "env_tables": envmap_tables(texels)}
