"""Mitsuba 3's `thindielectric` in the renderer, against Mitsuba 3 renders of the same files.

The path tracer: a tinted pane between an area light and a diffuse floor with a diffuse sphere,
and a second pane standing on the floor that the camera sees from its back. As in Mitsuba 3 a
pane blocks shadow rays (it is delta: no light is sampled at it, and the light it lets through
arrives by the sampled transmission), so the pane's shadow is lit only by paths that pass it.

Biased SMS: a gold mirror throws an area light's image onto a diffuse floor, and two panes stand
in the way of part of it, one between the mirror and the light (floor -> mirror -> pane ->
light) and one between the floor and the mirror (floor -> pane -> mirror -> light). SMS does not
walk through a pane (its walks and shadow rays stop there), so those paths must stay the path
tracer's: each caustic path is counted by exactly one of them, never by neither, never by both.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from causticl.scene import load_scene

from mitsuba_oracle import region_means, scene_header

W, H = 32, 24

# The light's footprint on the floor is cut by the tilted pane above it (its shadow is the
# light's image through the pane, tinted); the standing pane, whose normal faces away from the
# camera, is seen from behind, with the sphere's lower half through it.
PT_SCENE = scene_header(W, H, fov=55, lookat='origin="0.2, 1.5, 2.6" target="0, 0.3, 0"') + """
    <shape type="rectangle">
        <transform name="to_world"><scale value="3"/><rotate x="1" angle="-90"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.6, 0.55, 0.5"/></bsdf>
    </shape>
    <shape type="sphere">
        <point name="center" x="-0.35" y="0.4" z="-0.1"/><float name="radius" value="0.4"/>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.2, 0.4, 0.7"/></bsdf>
    </shape>
    <shape type="rectangle">
        <transform name="to_world"><scale x="0.7" y="0.5"/><rotate x="1" angle="-70"/><translate x="0.35" y="1.3" z="0"/></transform>
        <bsdf type="thindielectric">
            <float name="int_ior" value="1.7"/>
            <rgb name="specular_transmittance" value="0.95, 0.75, 0.5"/>
        </bsdf>
    </shape>
    <shape type="rectangle">
        <transform name="to_world"><scale x="0.45" y="0.25"/><rotate y="1" angle="180"/><translate x="-0.3" y="0.25" z="0.45"/></transform>
        <bsdf type="thindielectric"><string name="int_ior" value="bk7"/></bsdf>
    </shape>
    <shape type="rectangle">
        <transform name="to_world"><scale value="0.4"/><rotate x="1" angle="90"/><translate x="0.2" y="2.2" z="0"/></transform>
        <emitter type="area"><rgb name="radiance" value="12"/></emitter>
    </shape>
    <emitter type="constant"><rgb name="radiance" value="0.1"/></emitter>
</scene>
"""

# The mirror faces the light behind and above the camera and throws its image onto the floor in
# front of it; the light's plane runs through the caustic, so there the caustic outshines the
# light's own grazing illumination. Pane A stands in the mirror-to-light beam on the +x side,
# pane B in the floor-to-mirror beam on the -x side. The light is wider than the gap between
# them, so most caustic pixels receive both paths through a pane and paths SMS solves.
# PANES_OUT lifts both panes out of the scene, for the variant that shows where the caustic falls.
SMS_SCENE = scene_header(W, H, fov=50, lookat='origin="0, 1.87, 2.34" target="0, 0.3, -0.3"') + """
    <shape type="rectangle">
        <transform name="to_world"><scale value="4"/><rotate x="1" angle="-90"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.6, 0.5, 0.4"/></bsdf>
        <boolean name="caustic_receiver" value="true"/>
    </shape>
    <shape type="rectangle">
        <transform name="to_world"><scale x="0.5" y="0.35"/><rotate x="1" angle="6.5"/><translate y="0.8" z="-1"/></transform>
        <bsdf type="conductor"><string name="material" value="Au"/></bsdf>
        <boolean name="caustic_caster_single" value="true"/>
    </shape>
    <shape type="rectangle">
        <transform name="to_world"><scale x="0.4" y="0.45"/><rotate x="1" angle="-25.6"/><translate x="0.5" y="{pane_a_y}" z="0.25"/></transform>
        <bsdf type="thindielectric"><rgb name="specular_transmittance" value="0.9, 0.9, 0.7"/></bsdf>
    </shape>
    <shape type="rectangle">
        <transform name="to_world"><scale x="0.35" y="0.3"/><rotate x="1" angle="38.6"/><translate x="-0.55" y="{pane_b_y}" z="-0.5"/></transform>
        <bsdf type="thindielectric"><float name="int_ior" value="1.8"/></bsdf>
    </shape>
    <shape type="rectangle">
        <transform name="to_world"><scale value="0.8"/><rotate x="1" angle="216.9"/><translate y="2" z="1.5"/></transform>
        <emitter type="area"><rgb name="radiance" value="5"/><boolean name="caustic_emitter_single" value="true"/></emitter>
    </shape>
</scene>
"""
PANES_IN = {"pane_a_y": 1.4, "pane_b_y": 0.4}
PANES_OUT = {"pane_a_y": 40.0, "pane_b_y": 41.0}
RUNS = 6
SMS_SPP, SMS_TRIALS = 48, 4


def write(folder: Path, name: str, text: str) -> Path:
    p = folder / name
    p.write_text(text)
    return p


def test_thindielectric_pt_agrees_with_mitsuba(tmp_path, cl_device):
    pytest.importorskip("mitsuba")
    from mitsuba_oracle import agreement, render_mitsuba

    from causticl.rendering.engine import render

    path = write(tmp_path, "panes.xml", PT_SCENE)
    scene = load_scene(path)
    assert [m.kind for m in scene.materials].count("thindielectric") == 2
    spp = 64
    t0 = time.perf_counter()
    runs = [render(scene, method="pt", spp=spp, seed=700 + k, device=cl_device, progress=False) for k in range(8)]
    t1 = time.perf_counter()
    theirs = [render_mitsuba(path, spp, seed=k, width=str(W), height=str(H)) for k in range(8)]
    t2 = time.perf_counter()
    assert all(r.stats["nonfinite_samples"] == 0 for r in runs)
    ours = [r.image.astype(np.float64) for r in runs]
    a = agreement(ours, theirs, block=8)
    print(f"thindielectric pt: causticl {a['mean_a']:.5f} ({t1 - t0:.1f} s), Mitsuba {a['mean_b']:.5f} ({t2 - t1:.1f} s), "
          f"ratio {a['mean_a'] / a['mean_b']:.4f} (se of the difference {a['mean_se'] / a['mean_b']:.4f}), max |z| {a['max_abs_z']:.2f} < {a['threshold']:.2f}")
    assert a["mean_b"] > 0.05
    assert a["max_abs_z"] < a["threshold"], a
    assert abs(a["mean_a"] - a["mean_b"]) < 4.0 * a["mean_se"] + 1e-4, a
    assert abs(a["mean_a"] / a["mean_b"] - 1.0) < 0.02, a


# Slow: its own SMS program builds cold in CI (the default suite's 15-minute budget).
@pytest.mark.slow
def test_sms_caustic_through_thin_panes_agrees_with_mitsuba(tmp_path, cl_device):
    pytest.importorskip("mitsuba")
    from mitsuba_oracle import agreement, render_mitsuba

    from causticl.rendering.engine import render

    path = write(tmp_path, "mirror.xml", SMS_SCENE.format(**PANES_IN))
    scene = load_scene(path)
    # A flat mirror has one solution per light point: a few trials find it, and the time goes to
    # samples, which the path-traced share of the caustic needs.
    scene.sms.trials = SMS_TRIALS
    t0 = time.perf_counter()
    runs = [render(scene, method="sms", spp=SMS_SPP, seed=30 + k, device=cl_device, progress=False, caustics_layer=True) for k in range(RUNS)]
    t1 = time.perf_counter()
    theirs = [render_mitsuba(path, 512, seed=k, width=str(W), height=str(H)) for k in range(RUNS)]
    t2 = time.perf_counter()
    ours = [r.image.astype(np.float64) for r in runs]
    assert all(r.stats["nonfinite_samples"] == 0 for r in runs)
    assert sum(r.stats["manifold"]["solutions"] for r in runs) > 1000  # SMS solved the part the panes leave

    # Where the whole caustic falls (the panes lifted out: the same program, another BVH), and the
    # part of it SMS estimates with the panes in place; the rest reaches the floor through a pane
    # and is the path tracer's to find. The light spans the pane's edges, so both kinds of path
    # land on most caustic pixels: floor -> mirror -> pane A -> light mostly right of the image's
    # centre (the camera looks down -z, +x to the right), floor -> pane B -> mirror -> light left.
    clear_scene = load_scene(write(tmp_path, "clear.xml", SMS_SCENE.format(**PANES_OUT)))
    clear_scene.sms.trials = SMS_TRIALS
    clear = render(clear_scene, method="sms", spp=8, seed=99, device=cl_device, progress=False, caustics_layer=True).caustic.mean(axis=-1)
    sms_part = np.mean([r.caustic for r in runs], axis=0).mean(axis=-1)
    in_caustic = clear > 0.25 * clear.max()
    column = np.broadcast_to(np.arange(W)[None, :], (H, W))
    halves = {"right, pane A": in_caustic & (column >= W // 2), "left, pane B": in_caustic & (column < W // 2)}
    pt_share = {name: 1.0 - sms_part[m].sum() / clear[m].sum() for name, m in halves.items()}
    assert all(m.sum() >= 20 for m in halves.values()), {n: m.sum() for n, m in halves.items()}
    # a large share of the caustic is the path tracer's: were it dropped, or counted twice, the
    # comparison below would see it
    assert all(share > 0.3 for share in pt_share.values()), pt_share

    a = agreement(ours, theirs, block=4)
    print(f"thindielectric sms: causticl {a['mean_a']:.5f} ({t1 - t0:.1f} s), Mitsuba {a['mean_b']:.5f} ({t2 - t1:.1f} s), "
          f"ratio {a['mean_a'] / a['mean_b']:.4f} (se {a['mean_se'] / a['mean_b']:.4f}), max |z| {a['max_abs_z']:.2f} < {a['threshold']:.2f}")
    assert a["max_abs_z"] < a["threshold"], a
    assert abs(a["mean_a"] - a["mean_b"]) < 4.0 * a["mean_se"] + 1e-4, a
    for name, mask in halves.items():
        mean_a, mean_b, se = region_means(ours, theirs, mask)
        print(f"  caustic {name} ({mask.sum()} pixels, {pt_share[name]:.0%} of it through the pane): causticl {mean_a:.4f}, "
              f"Mitsuba {mean_b:.4f}, ratio {mean_a / mean_b:.4f} (se {se / mean_b:.4f})")
        assert abs(mean_a - mean_b) < 4.0 * se, (name, mean_a, mean_b, se)
        assert abs(mean_a / mean_b - 1.0) < 0.15, (name, mean_a, mean_b)
