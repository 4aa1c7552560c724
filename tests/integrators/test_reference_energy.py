"""The unbiased references agree with path tracing: the caustic energy (mean of the
caustics layer) of `sms-unbiased` and of long PT runs agree within PT's noise.

The estimate PT is checked against is independent of the manifold walk: plain path tracing with
its own light sampling. The gap this guards against: unbiased SMS identified "the same solution
again" with the biased methods' uniqueness threshold (1 - cos < 1e-5 .. 1e-4), which merges the
close pairs of distinct solutions that normal-mapped casters have near every fold, and so
estimated the p-weighted mean of each pair instead of its sum (-6.5 % on plane, -12 % on
ring-normalmapped).
"""

from pathlib import Path

import numpy as np
import pytest

from causticl.rendering.engine import render
from causticl.scene import apply_overrides, load_scene

SCENES = Path(__file__).resolve().parents[2] / "scenes"


def caustic_mean(scene, method, spp, seed):
    r = render(scene, method=method, spp=spp, seed=seed, progress=False, caustics_layer=True)
    assert r.stats["nonfinite_samples"] == 0
    return float(np.asarray(r.caustic)[..., :3].mean())


def pt_mean_and_se(scene, spp, seeds):
    m = np.array([caustic_mean(scene, "pt", spp, s) for s in seeds])
    return m.mean(), m.std(ddof=1) / np.sqrt(len(m))


def big_light_plane(tmp_path):
    """The paper's Plane with its light 20x larger (400x the area, 1/400 the radiance): the
    same normal-mapped gold mirror and caustic network, but PT finds the light often enough to
    converge in seconds."""
    text = (SCENES / "plane.toml").read_text()
    old_light = "transform = [{ scale = 0.1 }, { rotate = [1, 0, 0], angle = 90 }"
    assert old_light in text and "radiance = 80000" in text
    text = text.replace(old_light, "transform = [{ scale = 2.0 }, { rotate = [1, 0, 0], angle = 90 }").replace("radiance = 80000", "radiance = 200")
    p = tmp_path / "plane-big-light.toml"
    p.write_text(text)
    return p


def test_unbiased_sms_sums_close_solutions(tmp_path):
    # A loose uniqueness threshold (1 - cos < 1e-3, 0.045 rad) exaggerates the merging: with it
    # as the identity of unbiased SMS's Bernoulli trials, the estimate here was 0.67 of PT's
    # (0.0108 against 0.0162); a threshold for telling solutions apart in biased SMS must not
    # bias the unbiased estimator. Fixed seeds: deterministic on one device.
    sc = load_scene(str(big_light_plane(tmp_path)), width=32, height=18)
    sc = apply_overrides(sc, {"sms.uniqueness_threshold": "1e-3"})
    pt = caustic_mean(sc, "pt", 2048, 1)
    sms = caustic_mean(sc, "sms-unbiased", 8, 1)
    # PT's noise at 2048 spp here is about 6 %, sms-unbiased's at 8 spp about as much.
    assert abs(sms / pt - 1.0) < 0.2, (sms, pt)


# (scene, film, PT spp per seed, PT seeds, sms-unbiased spp, seeds): PT's standard error on these
# is a few per cent (plane's small light makes PT's caustic heavy-tailed: it needs the most).
PAPER = [
    ("plane", (64, 36), 16384, 12, 16, 3),
    ("ring-normalmapped", (64, 48), 8192, 8, 8, 3),
    ("ring", (64, 48), 4096, 8, 16, 2),
    ("sphere", (64, 36), 4096, 8, 16, 2),
    ("slab", (64, 36), 4096, 8, 16, 2),
]


@pytest.mark.slow
@pytest.mark.parametrize("name,film,pt_spp,pt_seeds,sms_spp,sms_seeds", PAPER, ids=[p[0] for p in PAPER])
def test_unbiased_sms_matches_long_pt(name, film, pt_spp, pt_seeds, sms_spp, sms_seeds):
    sc = load_scene(name, width=film[0], height=film[1])
    pt, pt_se = pt_mean_and_se(sc, pt_spp, range(100, 100 + pt_seeds))
    sms = np.array([caustic_mean(sc, "sms-unbiased", sms_spp, s) for s in range(1, 1 + sms_seeds)])
    sms_se = sms.std(ddof=1) / np.sqrt(len(sms))
    se = np.hypot(pt_se, sms_se)
    assert abs(sms.mean() - pt) < 3.0 * se, (name, sms.mean(), sms_se, pt, pt_se)


@pytest.mark.slow
def test_biased_sms_with_many_trials_reaches_the_unbiased_energy():
    # Biased SMS sums the distinct solutions its trials find; with enough trials that is all of
    # them, if the identity tells close pairs apart without counting one root twice. With the
    # converged vertices as identity, 1 - cos < 1e-5 gave 0.943 of the unbiased energy here and
    # 1e-7 gave 2.4x (two walks to one root stop up to ~2e-4 rad apart); with the roots that the
    # last Newton step predicts, 1e-7 gives 1.007. Clamp off on both: the same target.
    sc = apply_overrides(load_scene("plane", width=32, height=18), {"sms.clamp_geometry": "false"})
    ref = caustic_mean(sc, "sms-unbiased", 512, 1)
    sms = caustic_mean(apply_overrides(sc, {"sms.trials": "1024"}), "sms", 8, 3)
    assert 0.97 < sms / ref < 1.04, (sms, ref)
