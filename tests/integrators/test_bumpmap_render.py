"""Mitsuba 3's `bumpmap` in the renderer, against Mitsuba 3 renders of the same files: the path
tracer on bump-mapped receivers of every kind of frame it has to get right (a floor whose height
is tiled by to_uv, a sphere, whose dp_du and dp_dv turn and shrink toward the poles, under a
rough plastic, and two panels seen from behind: twosided(bumpmap(plastic)) and
bumpmap(twosided(diffuse)), which Mitsuba shades differently), under a directional light, a
point light and a dim environment; and (slow) a gold mirror's caustic on a bump-mapped floor by
each SMS method, whose chains end at the receiver and are weighed by its BSDF in the tilted
frame, times the bump map's side test and shadowing."""

from __future__ import annotations

import numpy as np
import pytest

from envmaps import write_height_map
from mitsuba_oracle import scene_header, write
from test_plastic_render import SMS_SCENE as PLASTIC_SMS_SCENE

W, H = 32, 24


def _height_map(folder) -> None:
    pytest.importorskip("OpenImageIO")
    write_height_map(folder / "h.png", 16, seed=4)


def _height(folder, to_uv: str = "") -> str:
    return (f'<texture type="bitmap"><string name="filename" value="{folder / "h.png"}"/><boolean name="raw" value="true"/>'
            f'{to_uv}</texture>')


def pt_scene(folder) -> str:
    h = lambda uv="": _height(folder, uv)  # noqa: E731
    return scene_header(W, H, fov=50, lookat='origin="0.4, 2.2, 2.8" target="0, 0.3, 0"') + f"""
    <shape type="rectangle">
        <transform name="to_world"><scale value="2"/><rotate x="1" angle="-90"/></transform>
        <bsdf type="bumpmap">{h('<transform name="to_uv"><scale value="2"/></transform>')}<float name="scale" value="0.15"/>
            <bsdf type="diffuse"><rgb name="reflectance" value="0.6, 0.5, 0.4"/></bsdf>
        </bsdf>
    </shape>
    <shape type="sphere">
        <point name="center" x="-0.5" y="0.5" z="0"/><float name="radius" value="0.5"/>
        <bsdf type="bumpmap">{h('<transform name="to_uv"><scale x="4" y="2"/></transform>')}<float name="scale" value="0.04"/>
            <bsdf type="roughplastic"><float name="alpha" value="0.15"/><rgb name="diffuse_reflectance" value="0.2, 0.35, 0.5"/></bsdf>
        </bsdf>
    </shape>
    <shape type="rectangle">
        <transform name="to_world"><scale value="0.45"/><rotate y="1" angle="150"/><translate x="0.75" y="0.5" z="-0.2"/></transform>
        <bsdf type="twosided"><bsdf type="bumpmap">{h()}<float name="scale" value="0.1"/>
            <bsdf type="plastic"><rgb name="diffuse_reflectance" value="0.7, 0.3, 0.2"/></bsdf>
        </bsdf></bsdf>
    </shape>
    <shape type="rectangle">
        <transform name="to_world"><scale value="0.45"/><rotate y="1" angle="-160"/><translate x="-0.6" y="0.5" z="-1.0"/></transform>
        <bsdf type="bumpmap">{h()}<float name="scale" value="0.1"/>
            <bsdf type="twosided"><bsdf type="diffuse"><rgb name="reflectance" value="0.3, 0.6, 0.3"/></bsdf></bsdf>
        </bsdf>
    </shape>
    <emitter type="directional"><vector name="direction" x="-0.4" y="-1" z="-0.5"/><rgb name="irradiance" value="2.5"/></emitter>
    <emitter type="point"><point name="position" x="0.5" y="1.5" z="1.8"/><rgb name="intensity" value="2"/></emitter>
    <emitter type="constant"><rgb name="radiance" value="0.15"/></emitter>
</scene>
"""


def test_bumpmap_pt_agrees_with_mitsuba(tmp_path, cl_device):
    pytest.importorskip("mitsuba")
    from mitsuba_oracle import assert_agrees, pt_agreement

    _height_map(tmp_path)
    a, _, _ = pt_agreement(write(tmp_path, "bump.xml", pt_scene(tmp_path)), "bumpmap pt", cl_device)
    assert a["nonfinite"] == 0
    assert a["mean_b"] > 0.05
    assert_agrees(a, 0.01)


# The plastic render test's scene, a gold mirror tilted to throw the small light's image onto the
# floor below the camera's line of sight, with a bump-mapped diffuse floor: the caustic is the
# light seen in the mirror from a floor whose shading frame tilts at every texel of the height,
# steeply enough (slopes near 2) that the side test and the shadowing weigh on the chains.
PLASTIC_FLOOR = '<bsdf type="plastic"><rgb name="diffuse_reflectance" value="{floor}"/><float name="int_ior" value="2.4"/></bsdf>'
BUMPED_FLOOR = """<bsdf type="bumpmap">{height}<float name="scale" value="1.6"/>
            <bsdf type="diffuse"><rgb name="reflectance" value="0.6, 0.5, 0.4"/></bsdf>
        </bsdf>"""
assert PLASTIC_FLOOR in PLASTIC_SMS_SCENE
SMS_SCENE = PLASTIC_SMS_SCENE.replace(PLASTIC_FLOOR, BUMPED_FLOOR)


# Slow: each method builds its own SMS program cold, and Mitsuba's path tracer needs many samples
# for the caustic of a small light.
@pytest.mark.slow
@pytest.mark.parametrize("method", ["sms", "sms-unbiased", "mnee", "reuse"])
def test_sms_caustic_on_a_bump_mapped_floor_agrees_with_mitsuba(tmp_path, cl_device, method):
    pytest.importorskip("mitsuba")
    from mitsuba_oracle import agreement, region_means, render_mitsuba

    from causticl.rendering.engine import render
    from causticl.scene import load_scene

    _height_map(tmp_path)
    path = write(tmp_path, "mirror.xml", SMS_SCENE.format(height=_height(tmp_path, '<transform name="to_uv"><scale value="2"/></transform>')))
    scene = load_scene(path)
    runs = 6
    results = [render(scene, method=method, spp=16, seed=10 + k, device=cl_device, progress=False, caustics_layer=True) for k in range(runs)]
    ours = [r.image.astype(np.float64) for r in results]
    theirs = [render_mitsuba(path, 512, seed=k, width=str(W), height=str(H)) for k in range(runs)]
    assert all(r.stats["nonfinite_samples"] == 0 for r in results)
    assert sum(r.stats["manifold"]["solutions"] for r in results) > 2000  # SMS did solve the caustic
    caustic = np.mean([r.caustic for r in results], axis=0).mean(axis=-1)
    mask = caustic > 0.25 * caustic.max()
    assert mask.sum() >= 10
    a = agreement(ours, theirs, block=2)
    mean_a, mean_b, se = region_means(ours, theirs, mask)
    print(f"bumpmap {method}: image ratio {a['mean_a'] / a['mean_b']:.4f} (se {a['mean_se'] / a['mean_b']:.4f}), max |z| {a['max_abs_z']:.2f} "
          f"< {a['threshold']:.2f}; caustic ({mask.sum()} pixels) ratio {mean_a / mean_b:.4f} (se {se / mean_b:.4f})")
    assert a["max_abs_z"] < a["threshold"], a
    assert abs(a["mean_a"] - a["mean_b"]) < 4.0 * a["mean_se"] + 1e-4, a
    assert abs(mean_a - mean_b) < 4.0 * se and abs(mean_a / mean_b - 1.0) < 0.05, (mean_a, mean_b, se)
