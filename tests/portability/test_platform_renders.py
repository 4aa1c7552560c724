"""Every method on every OpenCL platform present: a tiny render is finite, drops no sample, and
is bitwise the same when rendered again on the same platform (counter-based random numbers, one
writer per pixel); across platforms the images agree with PoCL's within their noise.

The agreement test renders SEEDS seeds on PoCL and on the other platform and compares their
block means by Welch's t statistic, each platform's variance estimated from its seeds. Equal seeds
draw the same random numbers on both platforms, so their noise is correlated and the statistic
assumes more noise than there is: a false alarm is rarer than the threshold's FAMILY_ALPHA.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from causticl.scene import scenes

from platforms import METHODS, RENDER_PLATFORMS, render_tiny, skip_unless_present

SIZE = (16, 12)
SPP = 2
SEED = 11
# Block side in pixels of the agreement test: 12 blocks of 16 pixels, enough pixels per block
# for its mean to be near-normal, enough blocks to localise a caustic that moved.
BLOCK = 4
SEEDS = 6
# Chance, over all blocks of a method, that two correct platforms fail the test.
FAMILY_ALPHA = 1e-3


@pytest.mark.parametrize("platform", RENDER_PLATFORMS)
@pytest.mark.parametrize("method", METHODS)
def test_renders_finite_and_deterministic(platform, method):
    skip_unless_present(platform)
    a, sa = render_tiny(platform, method, width=SIZE[0], height=SIZE[1], spp=SPP, seed=SEED)
    b, _ = render_tiny(platform, method, width=SIZE[0], height=SIZE[1], spp=SPP, seed=SEED)
    assert np.isfinite(a).all()
    assert sa["nonfinite_samples"] == 0
    assert a.mean() > 0.0  # the ring is lit
    assert np.array_equal(a, b)


def block_luminance(img: np.ndarray) -> np.ndarray:
    """Mean luminance (Rec. 709 weights) of each BLOCK x BLOCK block, flattened."""
    lum = img[..., :3] @ np.array([0.2126, 0.7152, 0.0722])
    h, w = lum.shape
    return lum.reshape(h // BLOCK, BLOCK, w // BLOCK, BLOCK).mean(axis=(1, 3)).ravel()


def welch_t(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per column: Welch's t of the means of samples x and y (rows), and its degrees of freedom."""
    n = x.shape[0]
    vx, vy = x.var(axis=0, ddof=1) / n, y.var(axis=0, ddof=1) / n
    se2 = vx + vy
    t = np.where(se2 > 0, (x.mean(axis=0) - y.mean(axis=0)) / np.sqrt(np.where(se2 > 0, se2, 1.0)), 0.0)
    dof = np.where(se2 > 0, se2**2 / np.maximum(vx**2 / (n - 1) + vy**2 / (n - 1), 1e-300), n - 1)
    # A block without noise on both platforms (black background) must agree exactly.
    flat = se2 == 0
    t[flat] = np.where(x.mean(axis=0)[flat] == y.mean(axis=0)[flat], 0.0, np.inf)
    return t, dof


def assert_agree(method: str, other: str, scene: str = "ring") -> None:
    per = {}
    for p in ("pocl", other):
        rows = []
        for s in range(SEEDS):
            img, st = render_tiny(p, method, width=SIZE[0], height=SIZE[1], spp=SPP, seed=s, scene=scene)
            assert np.isfinite(img).all() and st["nonfinite_samples"] == 0, (p, scene, method, s)
            rows.append(block_luminance(img))
        per[p] = np.stack(rows)
    t, dof = welch_t(per["pocl"], per[other])
    limit = stats.t.ppf(1.0 - FAMILY_ALPHA / (2 * t.size), np.maximum(dof, 1.0))
    worst = int(np.argmax(np.abs(t) / limit))
    assert (np.abs(t) <= limit).all(), f"{scene}, block {worst}: t = {t[worst]:.2f} beyond {limit[worst]:.2f} (PoCL {per['pocl'][:, worst].mean():.4g}, {other} {per[other][:, worst].mean():.4g})"


@pytest.mark.parametrize("other", [p for p in RENDER_PLATFORMS if p != "pocl"])
@pytest.mark.parametrize("method", METHODS)
def test_agrees_with_pocl(method, other):
    skip_unless_present(other)
    assert_agree(method, other)


# Every built-in scene with every method: each builds its own programs (its features), which
# takes 20-50 s a program on Intel's compiler, so the matrix is in the slow set; the default set
# keeps the ring above.
@pytest.mark.slow
@pytest.mark.parametrize("other", [p for p in RENDER_PLATFORMS if p != "pocl"])
@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("scene", scenes())
def test_builtin_scene_agrees_with_pocl(scene, method, other):
    skip_unless_present(other)
    assert_agree(method, other, scene)
