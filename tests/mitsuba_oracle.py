"""Mitsuba 3 (scalar_rgb) as an independent oracle: renders of the same XML files, and the
statistics that compare two sets of independent renders within their own variance."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np

_CAUSTIC_FLAG = re.compile(r'<boolean name="caustic_[a-z_]+" value="[a-z]+"\s*/>')


def mitsuba_xml_text(path: Path) -> str:
    """The scene text Mitsuba accepts: causticl's caustic_* flags are not Mitsuba 3 properties."""
    return _CAUSTIC_FLAG.sub("", Path(path).read_text())


def render_mitsuba(path: Path, spp: int, seed: int, **params) -> np.ndarray:
    import mitsuba as mi

    mi.set_variant("scalar_rgb")
    scene = mi.load_string(mitsuba_xml_text(path), spp=spp, **{k: v for k, v in params.items()})
    return np.array(mi.render(scene, seed=seed, spp=spp), dtype=np.float64)


def block_means(img: np.ndarray, block: int) -> np.ndarray:
    h, w = img.shape[:2]
    h, w = h // block * block, w // block * block
    a = img[:h, :w].reshape(h // block, block, w // block, block, -1)
    return a.mean(axis=(1, 3))


def agreement(a_runs: list[np.ndarray], b_runs: list[np.ndarray], block: int = 8, alpha: float = 1e-3) -> dict:
    """Two-sample z-test per image block and channel on independent runs of each renderer.

    The variance of each block mean is estimated from the spread of the runs, so the tolerance
    comes from the renders' own noise; the threshold is Bonferroni-corrected over all blocks
    (and a Student-t quantile would be stricter than needed: the runs are few but each block mean
    averages many samples). Returns the worst |z|, the threshold and the means.
    """
    from scipy import stats

    A = np.stack([block_means(x, block) for x in a_runs])
    B = np.stack([block_means(x, block) for x in b_runs])
    ma, mb = A.mean(0), B.mean(0)
    va = A.var(0, ddof=1) / len(a_runs)
    vb = B.var(0, ddof=1) / len(b_runs)
    # A floor for blocks that are exactly constant in both (black background): no evidence.
    z = (ma - mb) / np.sqrt(np.maximum(va + vb, 1e-20))
    n = z.size
    dof = len(a_runs) + len(b_runs) - 2
    threshold = float(stats.t.ppf(1.0 - alpha / (2 * n), dof))
    ia, ib = np.stack(a_runs).mean(0), np.stack(b_runs).mean(0)
    se_mean = math.sqrt(np.stack(a_runs).mean(axis=(1, 2, 3)).var(ddof=1) / len(a_runs) + np.stack(b_runs).mean(axis=(1, 2, 3)).var(ddof=1) / len(b_runs))
    return {
        "max_abs_z": float(np.abs(z).max()),
        "threshold": threshold,
        "mean_a": float(ia.mean()),
        "mean_b": float(ib.mean()),
        "mean_se": se_mean,
        "blocks": n,
    }
