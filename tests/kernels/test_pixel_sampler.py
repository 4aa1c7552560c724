"""render.sampler "low-discrepancy" (kernels/scene/camera.h, pixel_position): a pixel's film
positions, against exact areas in float64 numpy.

- every position is uniform over the pixel, across pixels (so the image keeps its expectation);
- a pixel's first N positions cover it evenly: the share of them inside a half-plane, or inside
  a small square (a highlight smaller than the pixel), is near that region's area, far nearer
  than N independent positions come (their spread is sqrt(a (1 - a) / N))."""

from __future__ import annotations

import numpy as np
import pytest
from kernel_harness import build, run
from mitsuba_oracle import scene_header

pytestmark = pytest.mark.filterwarnings("ignore::pyopencl.RepeatedKernelRetrieval")

SRC = """
#include "scene/camera.h"
__kernel void pixel_position_test(__global float2* out, int pixels, int spp, uint seed) {
    int i = get_global_id(0);
    if (i >= pixels * spp) return;
    out[i] = pixel_position((uint)(i / spp), (uint)(i % spp), seed);
}
"""


def positions(cl_env, pixels: int, spp: int, seed: int = 3) -> np.ndarray:
    """(pixels, spp, 2) film positions in [0, 1)^2."""
    out = np.zeros((pixels * spp, 2), np.float32)
    built = build(cl_env, SRC, defines={"PIXEL_LOW_DISCREPANCY": 1}, name="tests/pixel_position_test.cl")
    run(cl_env, built, "pixel_position_test", pixels * spp, out, np.int32(pixels), np.int32(spp), np.uint32(seed))
    return out.reshape(pixels, spp, 2).astype(np.float64)


def half_plane_area(nx: float, ny: float, c: float) -> float:
    """Area of {p in [0, 1]^2 : n . p < c}, by clipping the square (Sutherland-Hodgman) and the
    shoelace formula."""
    poly = [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)]
    out = []
    for i, p in enumerate(poly):
        q = poly[(i + 1) % len(poly)]
        fp, fq = nx * p[0] + ny * p[1] - c, nx * q[0] + ny * q[1] - c
        if fp < 0.0:
            out.append(p)
        if (fp < 0.0) != (fq < 0.0):
            t = fp / (fp - fq)
            out.append((p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1])))
    if len(out) < 3:
        return 0.0
    x, y = np.array(out).T
    return 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def test_every_position_is_uniform_over_the_pixel(cl_env):
    """Sample k of 4096 pixels: its positions' histogram over an 8 x 8 grid of the pixel is flat
    within chi-square's spread, for the first, a middle and a late sample index."""
    p = positions(cl_env, 4096, 64)
    for k in (0, 17, 63):
        h, _, _ = np.histogram2d(p[:, k, 0], p[:, k, 1], bins=8, range=[[0, 1], [0, 1]])
        expected = 4096 / 64
        chi2 = ((h - expected) ** 2 / expected).sum()
        # 63 degrees of freedom: mean 63, standard deviation 11.2; 120 is past 5 of them.
        assert chi2 < 120.0, (k, chi2)
    assert np.all((p >= 0.0) & (p < 1.0))


@pytest.mark.parametrize("spp", [16, 64])
def test_a_pixels_positions_cover_it_evenly(cl_env, spp):
    p = positions(cl_env, 256, spp)
    rng = np.random.default_rng(11)
    half_err, box_err = [], []
    for _ in range(64):
        angle = rng.uniform(0.0, 2.0 * np.pi)
        nx, ny = np.cos(angle), np.sin(angle)
        c = rng.uniform(min(0.0, nx) + min(0.0, ny), max(0.0, nx) + max(0.0, ny))
        area = half_plane_area(nx, ny, c)
        inside = (p[..., 0] * nx + p[..., 1] * ny < c).mean(axis=1)
        half_err.append((inside - area) / np.sqrt(max(area * (1.0 - area), 1e-3) / spp))
        x0, y0 = rng.uniform(0.0, 0.8, 2)
        inside = ((p[..., 0] >= x0) & (p[..., 0] < x0 + 0.2) & (p[..., 1] >= y0) & (p[..., 1] < y0 + 0.2)).mean(axis=1)
        box_err.append((inside - 0.04) / np.sqrt(0.04 * 0.96 / spp))
    # Errors in units of independent sampling's spread, which 64 x 256 independent pixels would
    # put at 1 within about 0.01. Measured: 0.74 and 0.66 at 16 spp, 0.52 and 0.47 at 64 (the
    # error falls nearer N^-0.75 than N^-0.5).
    half_rms, box_rms = np.sqrt(np.mean(np.square(half_err))), np.sqrt(np.mean(np.square(box_err)))
    bound = {16: 0.85, 64: 0.65}[spp]
    assert half_rms < bound and box_rms < bound, (half_rms, box_rms)


W, H, L = 16, 12, 2.0
# A camera looks down at an emitter that fills the half-plane x > 0 of z = 0 turned by 30 degrees
# about the view axis: its edge runs through the image's centre, so it fills exactly half of the
# film, at any angle.
EDGE = scene_header(W, H, fov=30.0, lookat='origin="0, 0, 2" target="0, 0, 0"', max_depth=2) + f"""
    <shape type="rectangle">
        <transform name="to_world"><scale value="100"/><translate x="100"/><rotate z="1" angle="30"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0"/></bsdf>
        <emitter type="area"><rgb name="radiance" value="{L}"/></emitter>
    </shape>
</scene>
"""


@pytest.mark.parametrize("kind", ["independent", "stratified", "ldsampler"])
def test_mitsubas_samplers_and_the_edge_they_render(tmp_path, cl_device, kind):
    """Mitsuba's stratified, multijitter, orthogonal and ldsampler load as render.sampler
    "low-discrepancy" (with a warning that says so), independent as itself; either way the image
    of the edge has the mean L / 2 within its noise (the pixels' own errors are the test above)."""
    from causticl.rendering.engine import render
    from causticl.scene import load_scene

    path = tmp_path / "edge.xml"
    path.write_text(EDGE.replace('<sampler type="independent">', f'<sampler type="{kind}">'))
    scene = load_scene(path)
    low = kind != "independent"
    assert scene.render.sampler == ("low-discrepancy" if low else "independent")
    assert any("low-discrepancy" in w for w in scene.warnings) == low
    image = render(scene, spp=16, seed=2, device=cl_device, progress=False).image[..., 0].astype(np.float64)
    # Only the pixels the edge crosses (at most W + H) vary, each by at most L^2 / 4 / spp.
    se = 0.5 * L * np.sqrt((W + H) / 16) / image.size
    assert abs(image.mean() - 0.5 * L) < 5.0 * se, (image.mean(), se)


def test_an_unknown_sampler_is_refused_by_name():
    from causticl.errors import InputError
    from causticl.scene import load_scene

    with pytest.raises(InputError, match=r"render\.sampler='sobol': must be one of independent, low-discrepancy"):
        load_scene("ring", **{"render.sampler": "sobol"})
