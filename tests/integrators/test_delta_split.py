"""Emission splitting at smooth dielectrics (kernels/integrator/path.h, SPLIT_DELTA_LOBES): a
camera looks down at a glass sheet between two large emitters, one above it (seen in the sheet's
reflection) and one below (seen through it). Every camera ray then reaches F L_top by reflection
and (1 - F) L_bottom / eta^2 by refraction, so a pixel's value is fixed by its rays' angles, and
the path tracer, which counts the emission behind both lobes at each sample, must give it at a
few samples per pixel with no noise. Picking one lobe a sample (with probability F) would give
either L_top or L_bottom / eta^2, a few percent off at 4 spp. The expected values are the
unpolarised Fresnel term in float64 numpy, averaged over each pixel's footprint."""

from __future__ import annotations

import numpy as np
import pytest

from mitsuba_oracle import scene_header, write

W = H = 8
FOV = 20.0  # degrees, horizontal: cos theta from 1 down to about 0.97 at the corners
ETA = 1.5
L_TOP, L_BOTTOM = 1.0, 2.0

SCENE = scene_header(W, H, fov=FOV, lookat='origin="0, 0, 2" target="0, 0, 0"', max_depth=4) + f"""
    <shape type="rectangle">
        <transform name="to_world"><scale value="50"/></transform>
        <bsdf type="dielectric"><float name="int_ior" value="{ETA}"/><float name="ext_ior" value="1"/></bsdf>
    </shape>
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


def fresnel_unpolarised(cos_i: np.ndarray, eta: float) -> np.ndarray:
    sin_t2 = (1.0 - cos_i**2) / eta**2
    cos_t = np.sqrt(1.0 - sin_t2)
    rs = (cos_i - eta * cos_t) / (cos_i + eta * cos_t)
    rp = (eta * cos_i - cos_t) / (eta * cos_i + cos_t)
    return 0.5 * (rs**2 + rp**2)


def expected_image(sub: int = 64) -> np.ndarray:
    """Each pixel's mean over a sub x sub grid of its footprint (a box filter)."""
    t = np.tan(np.radians(FOV) / 2.0)
    u = (np.arange(W * sub) + 0.5) / (W * sub)
    v = (np.arange(H * sub) + 0.5) / (H * sub)
    x = (2.0 * u[None, :] - 1.0) * t
    y = (2.0 * v[:, None] - 1.0) * t * H / W
    cos_i = 1.0 / np.sqrt(1.0 + x**2 + y**2)
    F = fresnel_unpolarised(cos_i, ETA)
    value = F * L_TOP + (1.0 - F) * L_BOTTOM / ETA**2
    return value.reshape(H, sub, W, sub).mean(axis=(1, 3))


@pytest.mark.parametrize("method", ["pt", "sms"])
def test_both_lobes_of_a_glass_sheet_are_counted_at_every_sample(tmp_path, cl_device, method):
    from causticl.rendering.engine import render
    from causticl.scene import load_scene

    scene = load_scene(write(tmp_path, "glass-sheet.xml", SCENE))
    image = render(scene, method=method, spp=4, seed=3, device=cl_device, progress=False).image[..., :3].astype(np.float64)
    expected = expected_image()
    # Lobe picking would leave about 2 % of noise at 4 spp; float32 paths agree to 1e-5.
    np.testing.assert_allclose(image, np.broadcast_to(expected[..., None], image.shape), rtol=2e-4)
