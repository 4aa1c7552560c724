"""Emission behind glass counted over every lobe (kernels/integrator/path.h, SPLIT_DELTA_LOBES),
against float64 numpy:

- a camera looks down at a glass sheet, or a glass slab, between two large emitters, one above
  (seen by reflection) and one below (seen through the glass), or at the sheet under a constant
  environment. A camera path through glass alone reaches the lights by a fixed set of lobe
  sequences, which the path tracer sums (delta_tree_emission). So each pixel's value is fixed by
  its rays' angles, and must come out at 4 spp with no noise. Picking one lobe a vertex (with
  probability F) would be a few percent off at 4 spp;
- a diffuse floor lit through a thin glass pane by a large emitter above it, or by a constant
  environment, and a small floor lit through a thick slab by a square light: past the floor, the
  lobes of the glass are summed too, and the floor's mean radiance must be the Fresnel-weighted
  integral, with SMS's chains counted once.

The Fresnel terms are the unpolarised ones, averaged over each pixel's footprint."""

from __future__ import annotations

import numpy as np
import pytest

from fresnel64 import fresnel_from_outside
from mitsuba_oracle import scene_header, write

W = H = 8
FOV = 20.0  # degrees, horizontal: cos theta from 1 down to about 0.97 at the corners
ETA = 1.5
L_TOP, L_BOTTOM = 1.0, 2.0

GLASS = f'<bsdf type="dielectric"><float name="int_ior" value="{ETA}"/><float name="ext_ior" value="1"/></bsdf>'
# One emitter above the glass facing down, one below it facing up, both wider than any ray's reach.
EMITTERS = f"""
    <shape type="rectangle">
        <transform name="to_world"><scale value="500"/><rotate x="1" angle="180"/><translate z="3"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0"/></bsdf>
        <emitter type="area"><rgb name="radiance" value="{L_TOP}"/></emitter>
    </shape>
    <shape type="rectangle">
        <transform name="to_world"><scale value="500"/><translate z="-1"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0"/></bsdf>
        <emitter type="area"><rgb name="radiance" value="{L_BOTTOM}"/></emitter>
    </shape>
</scene>
"""
CAMERA = 'origin="0, 0, 2" target="0, 0, 0"'
SHEET_GLASS = scene_header(W, H, fov=FOV, lookat=CAMERA, max_depth=4) + f"""
    <shape type="rectangle">
        <transform name="to_world"><scale value="50"/></transform>
        {GLASS}
    </shape>
"""
SHEET = SHEET_GLASS + EMITTERS
# The slab's faces: the top one facing up, the bottom one down, so that the glass lies between.
SLAB = scene_header(W, H, fov=FOV, lookat=CAMERA, max_depth=5) + f"""
    <shape type="rectangle">
        <transform name="to_world"><scale value="50"/></transform>
        {GLASS}
    </shape>
    <shape type="rectangle">
        <transform name="to_world"><scale value="50"/><rotate x="1" angle="180"/><translate z="-0.5"/></transform>
        {GLASS}
    </shape>
""" + EMITTERS
# A constant environment of L_TOP instead of the emitters. Through a one-sided sheet it is seen
# from inside the glass: L_TOP / eta^2.
ENVIRONMENT = f"""
    <emitter type="constant"><rgb name="radiance" value="{L_TOP}"/></emitter>
</scene>
"""
SHEET_ENV = SHEET_GLASS + ENVIRONMENT


def expected_image(slab: bool = False, env: bool = False, sub: int = 64) -> np.ndarray:
    """Each pixel's mean over a sub x sub grid of its footprint (a box filter). The slab's faces
    are parallel, so each sees the same F; at max_depth 5 a path meets the lights after 1 to 4
    vertices: F L_top, (1 - F)^2 L_bottom, F (1 - F)^2 L_top and F^2 (1 - F)^2 L_bottom (entering
    divides the radiance by eta^2, leaving multiplies it back)."""
    t = np.tan(np.radians(FOV) / 2.0)
    u = (np.arange(W * sub) + 0.5) / (W * sub)
    v = (np.arange(H * sub) + 0.5) / (H * sub)
    x = (2.0 * u[None, :] - 1.0) * t
    y = (2.0 * v[:, None] - 1.0) * t * H / W
    cos_i = 1.0 / np.sqrt(1.0 + x**2 + y**2)
    F = fresnel_from_outside(cos_i, ETA)
    if slab:
        T = 1.0 - F
        value = F * L_TOP + T**2 * L_BOTTOM + F * T**2 * L_TOP + F**2 * T**2 * L_BOTTOM
    else:
        value = F * L_TOP + (1.0 - F) * (L_TOP if env else L_BOTTOM) / ETA**2
    return value.reshape(H, sub, W, sub).mean(axis=(1, 3))


@pytest.mark.parametrize("method", ["pt", "sms"])
@pytest.mark.parametrize("case", ["sheet", "slab", "sheet-environment"])
def test_camera_paths_through_glass_are_summed_over_every_lobe(tmp_path, cl_device, method, case):
    from causticl.rendering.engine import render
    from causticl.scene import load_scene

    text = {"sheet": SHEET, "slab": SLAB, "sheet-environment": SHEET_ENV}[case]
    scene = load_scene(write(tmp_path, "glass.xml", text))
    image = render(scene, method=method, spp=4, seed=3, device=cl_device, progress=False).image[..., :3].astype(np.float64)
    expected = expected_image(slab=case == "slab", env=case == "sheet-environment")
    # Lobe picking would leave about 2 % of noise at 4 spp; float32 paths agree to 1e-5.
    np.testing.assert_allclose(image, np.broadcast_to(expected[..., None], image.shape), rtol=2e-4)


PANE_ALBEDO = 0.5
PANE_FLOOR = scene_header(W, H, fov=FOV, lookat='origin="0, 0, 0.5" target="0, 0, 0"', max_depth=3) + f"""
    <shape type="rectangle">
        <transform name="to_world"><scale value="500"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="{PANE_ALBEDO}"/></bsdf>
    </shape>
    <shape type="rectangle">
        <transform name="to_world"><scale value="500"/><translate z="1"/></transform>
        <bsdf type="thindielectric"><float name="int_ior" value="{ETA}"/><float name="ext_ior" value="1"/></bsdf>
    </shape>
"""
PANE = PANE_FLOOR + f"""
    <shape type="rectangle">
        <transform name="to_world"><scale value="5000"/><rotate x="1" angle="180"/><translate z="2"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0"/></bsdf>
        <emitter type="area"><rgb name="radiance" value="{L_TOP}"/></emitter>
    </shape>
</scene>
"""
PANE_ENV = PANE_FLOOR + ENVIRONMENT


@pytest.mark.parametrize("light", ["area", "environment"])
def test_the_lobe_not_taken_after_a_diffuse_vertex_gets_its_share(tmp_path, cl_device, light):
    """The floor's radiance is albedo L times the cosine-weighted mean of the pane's
    transmittance (1 - R) / (1 + R) (R + T^2 R (1 + R^2 + ...) reflected). Next-event estimation
    sees the light blocked by the pane, so all of it comes from BSDF samples through the pane,
    whose two lobes the path tracer sums there."""
    from causticl.rendering.engine import render
    from causticl.scene import load_scene

    theta = (np.arange(200000) + 0.5) / 200000 * (np.pi / 2)
    R = fresnel_from_outside(np.cos(theta), ETA)
    transmittance = (1.0 - R) / (1.0 + R)
    expected = PANE_ALBEDO * L_TOP * np.sum(transmittance * 2.0 * np.cos(theta) * np.sin(theta)) * (np.pi / 2) / theta.size
    scene = load_scene(write(tmp_path, "pane.xml", PANE if light == "area" else PANE_ENV))
    spp = 256
    image = render(scene, method="pt", spp=spp, seed=5, device=cl_device, progress=False).image[..., 0].astype(np.float64)
    # Each sample is albedo L (1 - R) / (1 + R) at its direction: its spread is under 0.3 of the
    # mean, so the image mean's standard error is under 0.3 / sqrt(pixels x spp).
    se = 0.3 * expected / np.sqrt(image.size * spp)
    assert abs(image.mean() - expected) < 5.0 * se, (image.mean(), expected, se)


# A small diffuse floor at z = 0 (half-size FLOOR_HALF: what the slab reflects back to it is under
# 1e-4 of its light), a thick glass slab above it (bottom face facing down at z = 1, top facing up
# at z = 1.5, of half-size SLAB_HALF: every ray from the floor to the light stays inside it), a
# square light of half-size LIGHT_HALF facing down at z = 2 and tagged
# for SMS. A narrow camera looks at the floor's centre from z = 0.5.
FLOOR_HALF, LIGHT_HALF, SLAB_HALF = 0.05, 1.0, 2.0
SLAB_BOTTOM, SLAB_TOP, LIGHT_Z = 1.0, 1.5, 2.0
SLAB_LIT = scene_header(16, 16, fov=2.0, lookat='origin="0, 0, 0.5" target="0, 0, 0"', max_depth=-1) + f"""
    <shape type="rectangle">
        <transform name="to_world"><scale value="{FLOOR_HALF}"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="{PANE_ALBEDO}"/></bsdf>
    </shape>
    <shape type="rectangle">
        <transform name="to_world"><scale value="{SLAB_HALF}"/><rotate x="1" angle="180"/><translate z="{SLAB_BOTTOM}"/></transform>
        {GLASS}
    </shape>
    <shape type="rectangle">
        <transform name="to_world"><scale value="{SLAB_HALF}"/><translate z="{SLAB_TOP}"/></transform>
        {GLASS}
    </shape>
    <shape type="rectangle">
        <transform name="to_world"><scale value="{LIGHT_HALF}"/><rotate x="1" angle="180"/><translate z="{LIGHT_Z}"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0"/></bsdf>
        <emitter type="area">
            <rgb name="radiance" value="{L_TOP}"/>
            <boolean name="caustic_emitter_multi" value="true"/>
        </emitter>
    </shape>
</scene>
"""


def floor_radiance_through_slab(n: int = 4000, round_trips: int = 6) -> float:
    """The floor centre's radiance, albedo / pi times the integral over the upper hemisphere of
    cos theta times the light seen along each direction after k round trips inside the slab, each
    passing (1 - F)^2 F^(2k) (F the same at both faces by reciprocity): the ray's reach on the
    light's plane is (bottom + light - top) tan theta + (2k + 1) thickness tan theta_t."""
    theta = (np.arange(n) + 0.5) / n * (np.pi / 2)
    phi = (np.arange(n) + 0.5) / n * (2.0 * np.pi)
    F = fresnel_from_outside(np.cos(theta), ETA)
    tan_t = np.tan(np.arcsin(np.sin(theta) / ETA))
    total = 0.0
    for k in range(round_trips):
        reach = (SLAB_BOTTOM + LIGHT_Z - SLAB_TOP) * np.tan(theta) + (2 * k + 1) * (SLAB_TOP - SLAB_BOTTOM) * tan_t
        x, y = reach[:, None] * np.cos(phi)[None, :], reach[:, None] * np.sin(phi)[None, :]
        seen = (np.abs(x) <= LIGHT_HALF) & (np.abs(y) <= LIGHT_HALF)
        passed = (1.0 - F) ** 2 * F ** (2 * k) * np.cos(theta) * np.sin(theta)
        total += np.sum(passed[:, None] * seen) * (np.pi / 2 / n) * (2.0 * np.pi / n)
    return PANE_ALBEDO / np.pi * L_TOP * total


@pytest.mark.parametrize("method", ["pt", "sms", "sms-unbiased"])
def test_light_through_a_thick_slab_onto_a_floor_is_counted_once(tmp_path, cl_device, method):
    """Past the floor (a vertex that is not delta) the slab's lobes are summed as a tree
    (delta_tree_emission). With SMS the floor -> refract -> refract -> light chain is SMS's, so
    the tree must leave that lobe sequence out and count the rest (the light after reflections
    inside the slab) once."""
    from causticl.rendering.engine import render
    from causticl.scene import load_scene

    expected = floor_radiance_through_slab()
    scene = load_scene(write(tmp_path, "slab_floor.xml", SLAB_LIT))
    image = render(scene, method=method, spp=64, seed=7, device=cl_device, progress=False).image[..., 0].astype(np.float64)
    # The pixels are independent estimates of the same radiance (the camera's footprint on the
    # floor is 0.02 wide, where the radiance varies by about 1e-4).
    se = image.std(ddof=1) / np.sqrt(image.size)
    assert abs(image.mean() - expected) < 5.0 * se, (image.mean(), expected, se)


@pytest.mark.parametrize("method,paths", [("sms", 8), ("sms-unbiased", 3)])
def test_a_samples_later_paths_leave_out_what_sms_covers(tmp_path, cl_device, method, paths):
    """With pt_paths above 1 only a sample's first path hands SMS its receivers, and the light SMS
    does not cover is the mean over its paths. The later paths must leave out the SMS-covered
    chains (floor -> refract -> refract -> light) as the first does: counted, each adds its share
    of the refracted light again (0.241 with 8 paths, 0.215 with 3, against 0.129)."""
    from causticl.rendering.engine import render
    from causticl.scene import load_scene

    expected = floor_radiance_through_slab()
    scene = load_scene(write(tmp_path, "slab_floor.xml", SLAB_LIT))
    scene.render.pt_paths = paths
    image = render(scene, method=method, spp=32, seed=11, device=cl_device, progress=False).image[..., 0].astype(np.float64)
    se = image.std(ddof=1) / np.sqrt(image.size)
    assert abs(image.mean() - expected) < 5.0 * se, (image.mean(), expected, se)
