"""Sphere emitters are sampled by the cone they subtend (Mitsuba 3's sphere sample_direction),
with the solid-angle density in next-event estimation and in MIS with BSDF sampling.

Direct light on a diffuse floor from a sphere of radiance L and radius r wholly above its
horizon is exactly rho L (r / d)^2 cos(theta) (d the distance to the centre, theta its angle from
the normal): the rendered floor must match it in float64 numpy, integrated over each pixel, and
two seeds must agree to the low noise of cone sampling (area sampling put half its points on the
far side and left 36 % noise per pixel at this sample count, against 1.4 % now). Light selection by power is
checked on the host: uniform where the powers are equal, proportional to them otherwise.
"""

import numpy as np

from causticl.rendering.engine import render
from causticl.scene import load_scene
from causticl.upload.scenegpu import _camera_array, light_select_pdfs

W, H, SPP = 24, 24, 16
RHO, L, R, C = 0.5, 10.0, 0.5, np.array([3.0, 4.0, 0.0])

SCENE = f"""
version = 1
name = "sphere-light"
[render]
max_depth = 2
[camera]
origin = [0, 8, 0]
target = [0, 0, 0]
up = [0, 0, -1]
fov = 60
[film]
width = {W}
height = {H}
filter = "box"
[materials.floor]
kind = "diffuse"
reflectance = [{RHO}, {RHO}, {RHO}]
[materials.black]
kind = "diffuse"
reflectance = [0, 0, 0]
[[shapes]]
kind = "rectangle"
material = "floor"
transform = [{{ scale = 20 }}, {{ rotate = [1, 0, 0], angle = -90 }}]
[[shapes]]
kind = "sphere"
material = "black"
center = [{C[0]}, {C[1]}, {C[2]}]
radius = {R}
emitter = {{ radiance = {L} }}
"""


def _expected(scene, sub=4):
    cam = _camera_array(scene)[0]
    o, f, r, u = (cam[k][:3].astype(np.float64) for k in ("origin", "forward", "right", "up"))
    out = np.zeros((H, W))
    for j in range(sub):
        for i in range(sub):
            ys, xs = np.mgrid[0:H, 0:W]
            fx = (xs + (i + 0.5) / sub) / W * 2 - 1
            fy = 1 - (ys + (j + 0.5) / sub) / H * 2
            d = f + fx[..., None] * r + fy[..., None] * u
            t = -o[1] / d[..., 1]
            p = o + t[..., None] * d
            v = C - p
            dist = np.linalg.norm(v, axis=-1)
            out += RHO * L * (R / dist) ** 2 * (v[..., 1] / dist)
    return out / sub**2


def test_sphere_light_direct_matches_analytic(tmp_path):
    path = tmp_path / "sphere-light.toml"
    path.write_text(SCENE)
    scene = load_scene(path)
    a = np.asarray(render(scene, method="pt", spp=SPP, seed=1, progress=False).image, np.float64).mean(-1)
    b = np.asarray(render(scene, method="pt", spp=SPP, seed=2, progress=False).image, np.float64).mean(-1)
    ref = _expected(scene)
    rel = (a - ref) / ref
    noise = np.sqrt(np.mean(((a - b) / ref) ** 2) / 2)
    print(f"mean {a.mean():.6f} vs analytic {ref.mean():.6f}; max |rel| {np.abs(rel).max():.4f}; per-pixel noise {noise:.4f}")
    assert noise < 0.02
    assert abs(a.mean() / ref.mean() - 1) < 4 * noise / np.sqrt(a.size) + 1e-3
    assert np.abs(rel).max() < 6 * noise + 2e-3


def test_light_selection_by_power(tmp_path):
    two = SCENE + f"""
[[shapes]]
kind = "sphere"
material = "black"
center = [-3, 4, 0]
radius = {R}
emitter = {{ radiance = {{L}} }}
"""
    path = tmp_path / "two.toml"
    path.write_text(two.replace("{L}", str(L)))
    assert np.allclose(light_select_pdfs(load_scene(path)), [0.5, 0.5])
    path.write_text(two.replace("{L}", str(3 * L)))
    assert np.allclose(light_select_pdfs(load_scene(path)), [0.25, 0.75])
