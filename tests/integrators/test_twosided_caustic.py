"""Caustics through the back of a mirror, against Mitsuba 3 renders of the same files. A gold
mirror whose normal faces away from the light and the floor patch it lights: wrapped in
Mitsuba's `twosided` its back reflects as its front would, and the caustic on the floor comes
from the back alone; one-sided, a conductor seen from behind is black (Mitsuba's conductor has
no reflection below its normal), and there is no caustic. The manifold walk solves the
reflection through either side (its constraint has none), so whether a solution counts is the
caster's side rule: every SMS method must follow the material's twosided flag, as the path
tracer's BSDF does. The Ring's cardioid is such a caustic too: it comes from the inside of a
twosided cylinder, whose normals face out."""

from __future__ import annotations

import numpy as np
import pytest

from causticl.rendering.engine import render
from causticl.scene import load_scene

from mitsuba_oracle import scene_header, write

W, H = 32, 24
GOLD = '<bsdf type="conductor"><string name="material" value="Au"/></bsdf>'
ROUGH_GOLD = '<bsdf type="roughconductor"><string name="material" value="Au"/><string name="distribution" value="ggx"/><float name="alpha" value="0.05"/></bsdf>'


def mirror_scene(mirror_bsdf: str) -> str:
    """A square light faces up, at a gold mirror above it whose own normal faces up and away
    (20.9 degrees off vertical): the mirror's underside is its back, and it throws the light's
    image onto the floor beside the light. The floor lies wholly behind the light's plane, so
    only the mirror lights it, besides a dim sky."""
    return scene_header(W, H, fov=40, lookat='origin="2.3, 2.4, 3.4" target="1.3, 0.1, 0"') + f"""
    <shape type="rectangle">
        <transform name="to_world"><scale value="4"/><rotate x="1" angle="-90"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.6, 0.5, 0.4"/></bsdf>
        <boolean name="caustic_receiver" value="true"/>
    </shape>
    <shape type="rectangle">
        <transform name="to_world"><scale value="0.4"/><rotate x="1" angle="-90"/><rotate z="1" angle="-20.9"/><translate x="0.5" y="1.5"/></transform>
        {mirror_bsdf}
        <boolean name="caustic_caster_single" value="true"/>
    </shape>
    <shape type="rectangle">
        <transform name="to_world"><scale value="0.6"/><rotate x="1" angle="-90"/><translate x="-1.6" y="0.6"/></transform>
        <emitter type="area"><rgb name="radiance" value="10"/><boolean name="caustic_emitter_single" value="true"/></emitter>
    </shape>
    <emitter type="constant"><rgb name="radiance" value="0.02"/></emitter>
</scene>
"""


def twosided(bsdf: str) -> str:
    return f'<bsdf type="twosided">{bsdf}</bsdf>'


def causticl_runs(path, method: str, spp: int, runs: int, device, seed: int = 40):
    scene = load_scene(path)
    results = [render(scene, method=method, spp=spp, seed=seed + k, device=device, progress=False, caustics_layer=True) for k in range(runs)]
    assert all(r.stats["nonfinite_samples"] == 0 for r in results), method
    return results


def mitsuba_runs(path, spp: int, runs: int):
    from mitsuba_oracle import render_mitsuba

    return [render_mitsuba(path, spp, seed=k, width=str(W), height=str(H)) for k in range(runs)]


def compare(label: str, results, theirs, mask):
    """Block agreement of the images (4-pixel blocks) and the ratio over the caustic's pixels;
    prints both and returns (agreement, (mean_a, mean_b, se))."""
    from mitsuba_oracle import agreement, region_means

    ours = [r.image.astype(np.float64) for r in results]
    a = agreement(ours, theirs, block=4)
    region = region_means(ours, theirs, mask)
    mean_a, mean_b, se = region
    caustic = np.mean([r.caustic.mean() for r in results])
    print(f"{label}: image ratio {a['mean_a'] / a['mean_b']:.4f} (se {a['mean_se'] / a['mean_b']:.4f}), max |z| {a['max_abs_z']:.2f} < {a['threshold']:.2f}; "
          f"caustic pixels ({mask.sum()}) causticl {mean_a:.4f}, Mitsuba {mean_b:.4f}, ratio {mean_a / mean_b:.4f} (se {se / mean_b:.4f}); caustic layer mean {caustic:.6f}")
    return a, region


def caustic_mask(results):
    """Where the SMS caustic lies: its layer above a quarter of its peak."""
    c = np.mean([r.caustic for r in results], axis=0).mean(axis=-1)
    mask = c > 0.25 * c.max()
    assert mask.sum() >= 10
    return mask


def check_back_caustics(tmp_path, device, bsdf: str, methods: dict, runs: int, mitsuba_spp: int, ratio_tol: float):
    """Per method, the mirror twosided and one-sided against Mitsuba: the images agree, the
    one-sided mirror adds no caustic, and what the twosided back adds over the caustic's pixels
    (twosided minus one-sided, each renderer's own) agrees within ratio_tol."""
    from mitsuba_oracle import assert_agrees

    two = write(tmp_path, "twosided.xml", mirror_scene(twosided(bsdf)))
    one = write(tmp_path, "onesided.xml", mirror_scene(bsdf))
    # One-sided, the floor there has the sky's light only, which a quarter of the samples resolve.
    theirs = {"twosided": mitsuba_runs(two, mitsuba_spp, runs), "one-sided": mitsuba_runs(one, mitsuba_spp // 4, runs)}
    mask = None
    for method, spp in methods.items():
        ours = {"twosided": causticl_runs(two, method, spp, runs, device), "one-sided": causticl_runs(one, method, spp, runs, device)}
        if mask is None:
            mask = caustic_mask(ours["twosided"])
        regions = {}
        for side, results in ours.items():
            a, regions[side] = compare(f"{side} back, {method}", results, theirs[side], mask)
            assert_agrees(a, 0.02)
            mean_a, mean_b, se = regions[side]
            assert abs(mean_a - mean_b) < 4.0 * se + 1e-4, (method, side, regions[side])
            if method != "pt":
                # The walks converge on either side (the reflection constraint has none).
                assert sum(r.stats["manifold"]["solutions"] for r in results) > 0.5 * runs * mask.sum() * spp, (method, side)
        assert all(not r.caustic.any() for r in ours["one-sided"]), method
        (a2, b2, se2), (a1, b1, se1) = regions["twosided"], regions["one-sided"]
        back_a, back_b, se = a2 - a1, b2 - b1, float(np.hypot(se2, se1))
        print(f"  the back's light on the caustic's pixels: causticl {back_a:.4f}, Mitsuba {back_b:.4f}, ratio {back_a / back_b:.4f} (se {se / back_b:.4f})")
        assert back_b > 10.0 * se, (back_b, se)  # in Mitsuba, the back lights the floor only when twosided
        assert abs(back_a - back_b) < 4.0 * se and abs(back_a / back_b - 1.0) < ratio_tol, (method, back_a, back_b, se)


def test_sms_caustic_from_the_back_of_a_twosided_mirror_agrees_with_mitsuba(tmp_path, cl_device):
    pytest.importorskip("mitsuba")
    # Mitsuba's path-traced caustic is the noisy side: at 4 x 512 spp the back's light is known
    # to about 2.5 %, enough to tell a lost or halved caustic, not a percent.
    check_back_caustics(tmp_path, cl_device, GOLD, {"sms": 8}, runs=4, mitsuba_spp=512, ratio_tol=0.12)


# Slow: 8 x 2048 spp of Mitsuba per side (the back's light to under 1 %), and a program per method.
@pytest.mark.slow
def test_every_method_on_a_mirrors_back_agrees_with_mitsuba(tmp_path, cl_device):
    pytest.importorskip("mitsuba")
    check_back_caustics(tmp_path, cl_device, GOLD, {"sms": 16, "sms-unbiased": 16, "mnee": 16, "reuse": 16, "pt": 256}, runs=8, mitsuba_spp=2048,
                        ratio_tol=0.04)


@pytest.mark.slow
def test_sms_on_a_rough_mirrors_back_agrees_with_mitsuba(tmp_path, cl_device):
    pytest.importorskip("mitsuba")
    check_back_caustics(tmp_path, cl_device, ROUGH_GOLD, {"sms": 16, "sms-unbiased": 16}, runs=8, mitsuba_spp=2048, ratio_tol=0.04)


def big_light_ring(tmp_path):
    """The paper's Ring with its light 10x larger (100x the area, 1/100 the radiance): the same
    twosided gold cylinder, whose inside (its back: the cylinder's normals face out) focuses the
    cardioid, but PT finds the light often enough to converge in a minute."""
    from pathlib import Path

    text = (Path(__file__).resolve().parents[2] / "scenes" / "ring.toml").read_text()
    old_light = "transform = [{ scale = 0.1 }, { rotate = [1, 0, 0], angle = 90 }"
    assert old_light in text and "radiance = 70000" in text and "twosided = true" in text
    text = text.replace(old_light, "transform = [{ scale = 1.0 }, { rotate = [1, 0, 0], angle = 90 }").replace("radiance = 70000", "radiance = 700")
    p = tmp_path / "ring-big-light.toml"
    p.write_text(text)
    return p


@pytest.mark.slow
def test_the_rings_inside_is_its_back_and_sms_keeps_its_caustic(tmp_path, cl_device):
    # A curved caster's back: the walk's flipped frame carries the flipped normal derivatives
    # into the geometry term. Measured (48x36): PT 0.03003 twosided, 0.02282 one-sided (the inside
    # is 24 % of the caustic); sms-unbiased / PT 0.993 +- 0.010 and 1.001 +- 0.006. The built-in
    # ring itself (its small light) gave 0.953 +- 0.029 and 0.949 +- 0.023 against 8 x 16384 spp
    # of PT, whose caustic there is a few fireflies per run.
    path = big_light_ring(tmp_path)
    energy = {}
    for two in (True, False):
        sc = load_scene(str(path), width=48, height=36)
        (gold,) = [m for m in sc.materials if m.kind == "conductor"]
        gold.twosided = two
        pt = np.array([render(sc, method="pt", spp=4096, seed=100 + k, device=cl_device, progress=False, caustics_layer=True).caustic.mean() for k in range(8)])
        sms = np.array([render(sc, method="sms-unbiased", spp=32, seed=1 + k, device=cl_device, progress=False, caustics_layer=True).caustic.mean() for k in range(4)])
        se = float(np.hypot(pt.std(ddof=1) / np.sqrt(len(pt)), sms.std(ddof=1) / np.sqrt(len(sms))))
        print(f"ring twosided={two}: PT {pt.mean():.5f}, sms-unbiased {sms.mean():.5f}, ratio {sms.mean() / pt.mean():.4f} (se {se / pt.mean():.4f})")
        assert abs(sms.mean() - pt.mean()) < 4.0 * se, (two, sms.mean(), pt.mean(), se)
        energy[two] = pt.mean(), sms.mean()
    # The inside's share of the caustic, which a one-sided ring loses in both estimators.
    assert energy[False][0] < 0.85 * energy[True][0] and energy[False][1] < 0.85 * energy[True][1], energy
