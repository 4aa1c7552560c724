"""Mitsuba 3's `roughplastic` in the renderer, against Mitsuba 3 renders of the same files: the path
tracer on rough plastic objects (a GGX sphere, a nonlinear Beckmann cube with a tinted coating, a
checkerboard floor, a twosided wall) under an area light, and biased SMS on a gold mirror's
caustic thrown onto a rough plastic floor. A rough plastic has no delta lobe, so there the floor
is SMS's receiver for both lobes: SMS weighs its chains by the whole bsdf_eval, the coating's
glossy reflection of the light in the mirror included, and the path tracer counts none of them."""

from __future__ import annotations

import pytest

from mitsuba_oracle import scene_header, write
from test_plastic_render import SMS_SCENE as PLASTIC_SMS_SCENE

W, H = 32, 24

PT_SCENE = scene_header(W, H, fov=55, lookat='origin="0.3, 1.2, 2.7" target="0, 0.4, 0"') + """
    <shape type="rectangle">
        <transform name="to_world"><scale value="3"/><rotate x="1" angle="-90"/></transform>
        <bsdf type="roughplastic">
            <texture type="checkerboard" name="diffuse_reflectance">
                <rgb name="color0" value="0.7, 0.6, 0.5"/><rgb name="color1" value="0.2, 0.25, 0.3"/>
                <transform name="to_uv"><scale value="6"/></transform>
            </texture>
            <float name="int_ior" value="1.6"/><float name="alpha" value="0.15"/>
        </bsdf>
    </shape>
    <shape type="sphere">
        <point name="center" x="-0.5" y="0.45" z="0"/><float name="radius" value="0.45"/>
        <bsdf type="roughplastic">
            <string name="distribution" value="ggx"/><float name="alpha" value="0.3"/>
            <rgb name="diffuse_reflectance" value="0.1, 0.27, 0.36"/><float name="int_ior" value="1.9"/>
        </bsdf>
    </shape>
    <shape type="cube">
        <transform name="to_world"><scale value="0.3"/><rotate y="1" angle="35"/><translate x="0.6" y="0.3" z="-0.1"/></transform>
        <bsdf type="roughplastic">
            <rgb name="diffuse_reflectance" value="0.8, 0.3, 0.1"/>
            <rgb name="specular_reflectance" value="0.9, 0.8, 0.6"/>
            <boolean name="nonlinear" value="true"/><boolean name="sample_visible" value="false"/>
        </bsdf>
    </shape>
    <shape type="rectangle">
        <transform name="to_world"><scale value="0.5"/><rotate x="1" angle="90"/><translate x="0.3" y="2.2" z="0.6"/></transform>
        <emitter type="area"><rgb name="radiance" value="10"/></emitter>
    </shape>
    <shape type="rectangle">
        <transform name="to_world"><scale value="3"/><translate y="2" z="-1.5"/></transform>
        <bsdf type="twosided"><bsdf type="roughplastic"><rgb name="diffuse_reflectance" value="0.5"/><float name="alpha" value="0.4"/></bsdf></bsdf>
    </shape>
    <emitter type="constant"><rgb name="radiance" value="0.1"/></emitter>
</scene>
"""

# The plastic render test's mirror scene with a rough floor: the light behind and above the
# camera faces a gold mirror that throws its image onto the floor, where the coating's glossy
# lobe also shows the light's image in the mirror.
SMOOTH_FLOOR = '<bsdf type="plastic"><rgb name="diffuse_reflectance" value="{floor}"/><float name="int_ior" value="2.4"/></bsdf>'
ROUGH_FLOOR = """<bsdf type="roughplastic">
            <rgb name="diffuse_reflectance" value="{floor}"/><float name="int_ior" value="2.4"/>
            <string name="distribution" value="ggx"/><float name="alpha" value="0.08"/>
        </bsdf>"""
assert SMOOTH_FLOOR in PLASTIC_SMS_SCENE
SMS_SCENE = PLASTIC_SMS_SCENE.replace(SMOOTH_FLOOR, ROUGH_FLOOR)
RUNS = 6


def test_roughplastic_pt_agrees_with_mitsuba(tmp_path, cl_device):
    pytest.importorskip("mitsuba")
    from mitsuba_oracle import assert_agrees, pt_agreement

    a, _, _ = pt_agreement(write(tmp_path, "roughplastic.xml", PT_SCENE), "roughplastic pt", cl_device)
    assert a["mean_b"] > 0.05 and a["nonfinite"] == 0
    assert_agrees(a, 0.01)


# Slow: its own SMS program builds cold, and Mitsuba needs many samples for the caustic.
@pytest.mark.slow
def test_sms_caustic_on_a_roughplastic_floor_agrees_with_mitsuba(tmp_path, cl_device):
    pytest.importorskip("mitsuba")
    from mitsuba_oracle import assert_agrees, sms_coating_agreement

    a, regions = sms_coating_agreement(tmp_path, SMS_SCENE, "roughplastic sms", cl_device, spp=32, mitsuba_spp=1024, runs=RUNS)
    assert_agrees(a, 0.01)
    for name, mean_a, mean_b, se in regions:
        assert abs(mean_a - mean_b) < 4.0 * se, (name, mean_a, mean_b, se)
        assert abs(mean_a / mean_b - 1.0) < 0.05, (name, mean_a, mean_b)
