"""Rectangle emitters sampled by solid angle (kernels/geometry/spherical_rectangle.h) in the path
tracer, against Mitsuba 3 (which samples them by area) on the same file: a large rotated,
non-uniformly scaled rectangle light low over a diffuse floor and a rough gold plate, where next-event
estimation samples it by solid angle from most points and BSDF sampling hits it often (MIS with
area_light_pdf), beside a sheared one (a parallelogram: area sampling). Per-block agreement within
both renders' own variance and equal image means."""

from __future__ import annotations

from mitsuba_oracle import assert_agrees, pt_agreement, scene_header, write

W, H = 32, 24

SCENE = scene_header(W, H, fov=60, lookat='origin="0, 2.6, 3.6" target="0, 0, -0.2"', max_depth=4) + """
    <shape type="rectangle">
        <transform name="to_world"><scale value="4"/><rotate x="1" angle="-90"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.6, 0.5, 0.4"/></bsdf>
    </shape>
    <shape type="rectangle">
        <transform name="to_world"><scale x="0.7" y="0.5"/><rotate x="1" angle="-90"/><translate x="0.9" y="0.01" z="0.6"/></transform>
        <bsdf type="roughconductor"><string name="material" value="Au"/><float name="alpha" value="0.15"/></bsdf>
    </shape>
    <shape type="rectangle">
        <transform name="to_world">
            <scale x="1.1" y="0.6"/><rotate x="1" angle="65"/><rotate y="1" angle="20"/><translate x="-0.3" y="0.45" z="-0.6"/>
        </transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0"/></bsdf>
        <emitter type="area"><rgb name="radiance" value="3, 2.6, 2"/></emitter>
    </shape>
    <shape type="rectangle">
        <transform name="to_world">
            <matrix value="0.3 0.2 0 -1.6  0 0 -1 0.9  0 0.25 0 0.4  0 0 0 1"/>
        </transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0"/></bsdf>
        <emitter type="area"><rgb name="radiance" value="2, 3, 4"/></emitter>
    </shape>
</scene>
"""


def test_rect_light_solid_angle_sampling_agrees_with_mitsuba(tmp_path, cl_device):
    path = write(tmp_path, "rect-light.xml", SCENE)
    a, _, _ = pt_agreement(path, "rect-light", cl_device, spp=64, runs=6)
    assert a["nonfinite"] == 0
    assert_agrees(a, max_ratio_error=0.02)
