"""Mitsuba 3's `plastic` in the renderer, against Mitsuba 3 renders of the same files: the path
tracer on plastic objects (a sphere, a nonlinear cube with a tinted coating, a checkerboard
floor, a twosided wall) under an area light, and biased SMS on a gold mirror's caustic thrown onto
a plastic floor. There the floor is SMS's receiver (its diffuse lobe weighs the chains) while
the coating's delta lobe stays the path tracer's: the light's image in the mirror, seen in the
floor's coating, is a floor -> mirror -> light path that SMS must not claim."""

from __future__ import annotations

import pytest

from mitsuba_oracle import scene_header, write

W, H = 32, 24

PT_SCENE = scene_header(W, H, fov=55, lookat='origin="0.3, 1.2, 2.7" target="0, 0.4, 0"') + """
    <shape type="rectangle">
        <transform name="to_world"><scale value="3"/><rotate x="1" angle="-90"/></transform>
        <bsdf type="plastic">
            <texture type="checkerboard" name="diffuse_reflectance">
                <rgb name="color0" value="0.7, 0.6, 0.5"/><rgb name="color1" value="0.2, 0.25, 0.3"/>
                <transform name="to_uv"><scale value="6"/></transform>
            </texture>
            <float name="int_ior" value="1.6"/>
        </bsdf>
    </shape>
    <shape type="sphere">
        <point name="center" x="-0.5" y="0.45" z="0"/><float name="radius" value="0.45"/>
        <bsdf type="plastic"><rgb name="diffuse_reflectance" value="0.1, 0.27, 0.36"/><float name="int_ior" value="1.9"/></bsdf>
    </shape>
    <shape type="cube">
        <transform name="to_world"><scale value="0.3"/><rotate y="1" angle="35"/><translate x="0.6" y="0.3" z="-0.1"/></transform>
        <bsdf type="plastic">
            <rgb name="diffuse_reflectance" value="0.8, 0.3, 0.1"/>
            <rgb name="specular_reflectance" value="0.9, 0.8, 0.6"/>
            <boolean name="nonlinear" value="true"/>
        </bsdf>
    </shape>
    <shape type="rectangle">
        <transform name="to_world"><scale value="0.5"/><rotate x="1" angle="90"/><translate x="0.3" y="2.2" z="0.6"/></transform>
        <emitter type="area"><rgb name="radiance" value="10"/></emitter>
    </shape>
    <shape type="rectangle">
        <transform name="to_world"><scale value="3"/><translate y="2" z="-1.5"/></transform>
        <bsdf type="twosided"><bsdf type="plastic"><rgb name="diffuse_reflectance" value="0.5"/></bsdf></bsdf>
    </shape>
    <emitter type="constant"><rgb name="radiance" value="0.1"/></emitter>
</scene>
"""

# The light lies behind and above the camera and faces a gold mirror tilted to throw its image onto
# the floor below the camera's line of sight, at the point whose coating reflects the mirror's
# image of the light back to the camera: one floor patch holds both the SMS caustic and the
# path-traced reflection.
SMS_SCENE = scene_header(W, H, fov=50, lookat='origin="0, 1.87, 2.34" target="0, 0.3, -0.3"') + """
    <shape type="rectangle">
        <transform name="to_world"><scale value="4"/><rotate x="1" angle="-90"/></transform>
        <bsdf type="plastic"><rgb name="diffuse_reflectance" value="{floor}"/><float name="int_ior" value="2.4"/></bsdf>
        <boolean name="caustic_receiver" value="true"/>
    </shape>
    <shape type="rectangle">
        <transform name="to_world"><scale x="0.5" y="0.35"/><rotate x="1" angle="6.5"/><translate y="0.8" z="-1"/></transform>
        <bsdf type="conductor"><string name="material" value="Au"/></bsdf>
        <boolean name="caustic_caster_single" value="true"/>
    </shape>
    <shape type="rectangle">
        <transform name="to_world"><scale value="0.4"/><rotate x="1" angle="154.3"/><translate y="2" z="1.5"/></transform>
        <emitter type="area"><rgb name="radiance" value="8"/><boolean name="caustic_emitter_single" value="true"/></emitter>
    </shape>
</scene>
"""
RUNS = 6


def test_plastic_pt_agrees_with_mitsuba(tmp_path, cl_device):
    pytest.importorskip("mitsuba")
    from mitsuba_oracle import assert_agrees, pt_agreement

    a, _, _ = pt_agreement(write(tmp_path, "plastic.xml", PT_SCENE), "plastic pt", cl_device)
    assert a["mean_b"] > 0.05
    assert_agrees(a, 0.02)


# Slow: its own SMS program builds cold in CI (the default suite's 15-minute budget).
@pytest.mark.slow
def test_sms_caustic_on_a_plastic_floor_agrees_with_mitsuba(tmp_path, cl_device):
    pytest.importorskip("mitsuba")
    from mitsuba_oracle import sms_coating_agreement

    a, regions = sms_coating_agreement(tmp_path, SMS_SCENE, "plastic sms", cl_device, spp=16, mitsuba_spp=512, runs=RUNS)
    assert a["max_abs_z"] < a["threshold"], a
    assert abs(a["mean_a"] - a["mean_b"]) < 4.0 * a["mean_se"] + 1e-4, a
    for name, mean_a, mean_b, se in regions:
        assert abs(mean_a - mean_b) < 4.0 * se, (name, mean_a, mean_b, se)
        assert abs(mean_a / mean_b - 1.0) < 0.15, (name, mean_a, mean_b)
