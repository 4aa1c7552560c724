"""Progressive reuse converges toward the unbiased image, where reuse with phase 1's records
alone keeps the energy of the solutions phase 1 missed out for good.

The reference is `sms-unbiased` (Bernoulli trials, an unbiased estimate of every solution's
contribution; it agrees with path tracing, tests/integrators/test_reference_energy.py), with the
clamp off everywhere: both methods then aim at the same image. The window is a crop of plane at
its bench resolution (480x270), inside the caustic spray of the normal-mapped mirror, whose
pixels each see about 11 solutions with small basins: 16 trials find under half of them."""

import numpy as np
import pytest

from causticl.rendering.engine import render
from causticl.scene import load_scene

LUMA = np.array([0.2126, 0.7152, 0.0722])
FULL = (480, 270)
CROP_OFFSET, CROP_SIZE = (258, 126), (24, 18)


def _caustic_energy(method: str, spp: int, seed: int, **sets) -> float:
    s = load_scene("plane", width=FULL[0], height=FULL[1], **{"sms.clamp_geometry": False, **sets})
    s.camera.crop_offset, s.camera.crop_size = CROP_OFFSET, CROP_SIZE
    r = render(s, method=method, spp=spp, seed=seed, progress=False, caustics_layer=True)
    return float((r.caustic[..., :3].astype(np.float64) @ LUMA).mean())


@pytest.fixture(scope="module")
def reference() -> float:
    return _caustic_energy("sms-unbiased", 96, seed=101)


def test_progressive_reuse_deficit_shrinks_with_samples(reference):
    share = {spp: _caustic_energy("reuse", spp, seed=3) / reference for spp in (8, 64)}
    fixed = _caustic_energy("reuse", 64, seed=3, **{"reuse.progressive": False}) / reference
    # Measured (reuse.explore_rate 0.25, 128 records, moving ranges): fixed records 0.91 of the
    # reference at 64 spp; progressive 0.92 at 8 spp, 0.963 at 64, 0.980 at 256 (biased SMS with
    # 16 trials, whose pixels here find most solutions, 0.981 at 256).
    assert fixed < 0.93
    assert share[64] > fixed + 0.025
    assert 1.0 - share[64] < 0.8 * (1.0 - share[8])
    assert share[64] < 1.03  # never above the unbiased image beyond its noise
