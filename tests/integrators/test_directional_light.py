"""Mitsuba 3's `directional` emitter as a caustic emitter: SMS solves chains whose last segment
has the light's fixed direction, weighed by its irradiance. A directional light is a delta light,
so no path-traced connection reaches it through a smooth caster (Mitsuba 3's `path` renders no
such caustic either), and the path tracer leaves next-event estimation from a rough caster to
SMS: every SMS method must end chains in the light's direction, or that light is lost.

Oracles: the analytic caustics of a flat mirror and of a flat water surface; Mitsuba 3's particle
tracer (`ptracer`, which follows light from the emitter and so finds these caustics) on curved
smooth casters; Mitsuba 3's path tracer on a rough caster, whose caustic it finds by next-event
estimation at the caster."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fresnel64 import fresnel_from_outside
from mitsuba_oracle import scene_header, write

# ---------------------------------------------------------------------------------------------
# analytic: a flat mirror and a flat water surface under a directional light at 45 degrees

SIDE = 24
FOV = 25.0
EYE = (-0.2, 5.0)  # (x, height): the camera looks straight down, image columns along +x, rows along +z
ALBEDO, IRRADIANCE, ETA = 0.5, 3.0, 1.33
WATER_Y = 0.3
# max_depth 4 keeps the paths of the analytic values: camera, floor (through the water or not),
# the caster, the light; deeper ones add the floor's light reflected back by the caster.
FLAT_SCENE = scene_header(SIDE, SIDE, FOV, f'origin="{EYE[0]}, {EYE[1]}, 0" target="{EYE[0]}, 0, 0"', up="0, 0, -1", max_depth=4) + f"""
    <shape type="rectangle">
        <transform name="to_world"><scale value="2"/><rotate x="1" angle="-90"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="{ALBEDO}"/></bsdf>
    </shape>
    <!-- a perfect mirror at x = 1 facing -x, y 0.25..0.75, z -0.5..0.5 (exact matrices: a
         rotation's rounding would give the planes a 1e-17 thickness) -->
    <shape type="rectangle">
        <transform name="to_world"><matrix value="0 0 -1 1  0 0.25 0 0.5  0.5 0 0 0  0 0 0 1"/></transform>
        <bsdf type="conductor"><string name="material" value="none"/></bsdf>
    </shape>
    <!-- a water surface at y = {WATER_Y} facing up, x -1.5..-0.3, z -0.6..0.6 -->
    <shape type="rectangle">
        <transform name="to_world"><matrix value="0.6 0 0 -0.9  0 0 0.6 {WATER_Y}  0 -0.6 0 0  0 0 0 1"/></transform>
        <bsdf type="dielectric"><float name="int_ior" value="{ETA}"/><float name="ext_ior" value="1"/></bsdf>
    </shape>
    <emitter type="directional"><vector name="direction" x="1" y="-1" z="0"/><rgb name="irradiance" value="{IRRADIANCE}"/></emitter>
</scene>
"""
COS_I = math.sqrt(0.5)  # the light's cosine on the floor, the mirror and the water alike


def pixel_rays(sub: int = 4):
    """Unit directions of sub x sub rays per pixel of the camera, shape (SIDE, SIDE, sub * sub, 3)."""
    t = math.tan(math.radians(FOV / 2))
    s = (np.arange(SIDE)[:, None] + (np.arange(sub)[None, :] + 0.5) / sub - SIDE / 2).ravel() / (SIDE / 2) * t
    col, row = np.meshgrid(s, s)
    d = np.stack([col, -np.ones_like(col), row], axis=-1)
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    return d.reshape(SIDE, sub, SIDE, sub, 3).transpose(0, 2, 1, 3, 4).reshape(SIDE, SIDE, sub * sub, 3)


def flat_expectations():
    """Per pixel, from float64 geometry: the mirror patch (floor whose whole footprint gets the
    mirror's beam), the water patch (floor seen through the water whose whole footprint gets only
    light refracted by it) with its expected caustic layer, and the floor lit directly only."""
    d = pixel_rays()
    eye = np.array([EYE[0], EYE[1], 0.0])
    p = eye + d * (EYE[1] / -d[..., 1:2])  # straight to the floor
    x, z = p[..., 0], p[..., 2]
    # the mirror reflects the light (travelling +x and down at 45 degrees) onto x = 1 - y
    beam_xz = (x > 0.25) & (x < 0.75) & (np.abs(z) < 0.5)
    mirror = beam_xz.all(-1)
    # through the water: refracted at y = WATER_Y toward the normal
    q = eye + d * ((EYE[1] - WATER_Y) / -d[..., 1:2])
    on_water = (q[..., 0] > -1.5) & (q[..., 0] < -0.3) & (np.abs(q[..., 2]) < 0.6)
    cos_v = -d[..., 1]
    sin_t = np.sqrt(1.0 - cos_v**2) / ETA
    horiz = d[..., [0, 2]] / np.linalg.norm(d[..., [0, 2]], axis=-1, keepdims=True)
    f = q[..., [0, 2]] + horiz * (WATER_Y * sin_t / np.sqrt(1.0 - sin_t**2))[..., None]
    # The light refracted at the surface reaches the floor at x in (-1.5, -0.3) + shift; direct
    # light gets under the surface only where x < -1.5 + WATER_Y (its open side).
    sin_l = COS_I / ETA
    shift = WATER_Y * sin_l / math.sqrt(1.0 - sin_l**2)
    refracted_only = (f[..., 0] > -1.5 + WATER_Y) & (f[..., 0] < -0.3 + shift) & (np.abs(f[..., 1]) < 0.6)
    water = (on_water & refracted_only).all(-1)
    near_beam = (x > 0.2) & (x < 0.8) & (np.abs(z) < 0.55)
    # direct light crosses the surface's height at x - WATER_Y: beside the water for x > 0
    direct = ((x > -0.3 + WATER_Y + 0.02) & (np.abs(z) < 2) & ~near_beam).all(-1)
    beam = ALBEDO / math.pi * IRRADIANCE * COS_I  # a diffuse floor lit at 45 degrees
    # The floor under the water gets E (1 - F) cos(theta_i) (the beam's footprint is the
    # surface's) and is seen through it, by radiance scaled by (1 - F) / eta^2 (Mitsuba's radiance
    # mode): a camera sample either transmits, weighing 1 / eta^2, or reflects, with probability F.
    under = beam * (1.0 - fresnel_from_outside(COS_I, ETA))
    expected = under * ((1.0 - fresnel_from_outside(cos_v, ETA)) / ETA**2).mean(-1)
    return mirror, water, direct, beam, expected, under / ETA**2


def check_flat(r, label: str, unbiased: bool = False):
    mirror, water, direct, beam, water_expected, water_cap = flat_expectations()
    assert mirror.sum() >= 20 and water.sum() >= 40 and direct.sum() >= 100
    caustic = r.caustic.astype(np.float64).mean(-1)
    image = r.image.astype(np.float64).mean(-1)
    m = caustic[mirror]
    w = caustic[water]
    w_se = w.std(ddof=1) / math.sqrt(w.size)
    print(f"{label}: mirror patch {m.mean():.6f} (analytic {beam:.6f}, {m.min():.6f}..{m.max():.6f}); "
          f"water patch {w.mean():.5f} +- {w_se:.5f} (analytic {water_expected[water].mean():.5f}), "
          f"solutions {r.stats['manifold']['solutions']}")
    assert r.stats["nonfinite_samples"] == 0
    # the mirror's beam: F = 1, the solid angle maps one to one (G = 1): exact per pixel (unbiased
    # SMS: the walk from any point of the mirror finds the solution at its first trial)
    np.testing.assert_allclose(m, beam, rtol=1e-3)
    # the water: (1 - F) E cos(theta_i) on the floor, seen through the surface; the camera ray's
    # Fresnel reflection (a few per cent of the samples) is the only noise
    assert abs(w.mean() - water_expected[water].mean()) < 4.0 * w_se + 1e-4 * water_expected[water].mean()
    if not unbiased:  # no sample above the fully transmitted value (unbiased SMS weighs by trial counts)
        assert w.max() <= water_cap * (1.0 + 1e-3)
    # the floor lit directly gets no caustic; the path tracer's image of it is its direct light
    # (and, near the mirror, the floor's own light the mirror sends back)
    assert np.abs(caustic[direct]).max() == 0.0
    path_traced = image - caustic
    assert path_traced[direct].min() > beam * (1.0 - 1e-3) and path_traced[mirror].min() > beam * (1.0 - 1e-3)
    assert np.median(path_traced[direct]) == pytest.approx(beam, rel=1e-3)


def test_sms_renders_directional_caustics_of_a_mirror_and_water(tmp_path, cl_device):
    from causticl.rendering.engine import render
    from causticl.scene import load_scene

    scene = load_scene(write(tmp_path, "flat.xml", FLAT_SCENE))
    assert all(e.caustic for e in scene.emitters)
    r = render(scene, method="sms", spp=16, seed=1, device=cl_device, progress=False, caustics_layer=True)
    check_flat(r, "sms")


# Slow: each method builds its own program.
@pytest.mark.slow
@pytest.mark.parametrize("method", ["sms-unbiased", "mnee", "reuse"])
def test_every_caustic_method_renders_directional_caustics(tmp_path, cl_device, method):
    from causticl.rendering.engine import render
    from causticl.scene import load_scene

    scene = load_scene(write(tmp_path, "flat.xml", FLAT_SCENE))
    r = render(scene, method=method, spp=16, seed=2, device=cl_device, progress=False, caustics_layer=True)
    check_flat(r, method, unbiased=method == "sms-unbiased")


# ---------------------------------------------------------------------------------------------
# curved casters against Mitsuba 3

W, H = 32, 24
SPHERE = '<shape type="sphere"><point name="center" x="0" y="0.5" z="0"/><float name="radius" value="0.4"/>{bsdf}</shape>'
CASTERS = {
    "silver": '<bsdf type="conductor"><string name="material" value="Ag"/></bsdf>',
    # Without its reflection (specular_reflectance 0) glass casts the caustic SMS estimates: both
    # refractions. With it, the floor -> glass -> light reflections and the internal reflections
    # are caustics that neither SMS nor the path tracer finds (measured: 0.28 % of the floor
    # against Mitsuba's particle tracer), for a directional light as for a point light.
    "glass": '<bsdf type="dielectric"><rgb name="specular_reflectance" value="0"/></bsdf>',
    "rough": '<bsdf type="roughconductor"><string name="material" value="Ag"/><float name="alpha" value="0.05"/></bsdf>',
}
LIGHT = '<emitter type="directional"><vector name="direction" x="0.3" y="-1" z="-0.2"/><rgb name="irradiance" value="2"/></emitter>'
EYE_3D, TARGET = (0.0, 2.2, 2.2), (0.0, 0.2, 0.0)
FOV_3D = 50.0


def sphere_scene(caster: str, integrator: str) -> str:
    header = scene_header(W, H, FOV_3D, f'origin="{", ".join(map(str, EYE_3D))}" target="{", ".join(map(str, TARGET))}"', integrator=integrator)
    floor = """<shape type="rectangle">
        <transform name="to_world"><scale value="2"/><rotate x="1" angle="-90"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.6"/></bsdf>
    </shape>"""
    return header + floor + SPHERE.format(bsdf=CASTERS[caster]) + LIGHT + "</scene>\n"


def floor_pixels(sub: int = 4) -> np.ndarray:
    """Pixels whose every ray (sub x sub per pixel) meets the floor and not the sphere: the
    particle tracer sees those directly (it cannot look through a smooth caster). The scene is
    symmetric in x, so the film's handedness does not matter."""
    o, tgt = np.array(EYE_3D), np.array(TARGET)
    f = (tgt - o) / np.linalg.norm(tgt - o)
    left = np.cross([0.0, 1.0, 0.0], f)
    left /= np.linalg.norm(left)
    up = np.cross(f, left)
    t = math.tan(math.radians(FOV_3D / 2))
    ok = np.ones((H, W), bool)
    for sy in range(sub):
        for sx in range(sub):
            px = (np.arange(W) + (sx + 0.5) / sub - W / 2) / (W / 2) * t
            py = -(np.arange(H) + (sy + 0.5) / sub - H / 2) / (W / 2) * t
            d = f + px[None, :, None] * left + py[:, None, None] * up
            d /= np.linalg.norm(d, axis=-1, keepdims=True)
            oc = o - np.array([0.0, 0.5, 0.0])
            b = (d * oc).sum(-1)
            sphere = b * b - (oc @ oc - 0.16) > 0.0
            tf = -o[1] / d[..., 1]
            p = o + tf[..., None] * d
            ok &= (tf > 0) & (np.abs(p[..., 0]) < 2) & (np.abs(p[..., 2]) < 2) & ~sphere
    return ok


RUNS = 6


def sphere_agreement(tmp_path, cl_device, caster: str, method: str, oracle: str, mitsuba_spp: int):
    """causticl's `method` against Mitsuba's `oracle` on the floor pixels: (ours, theirs, se) of
    their means, and the 4-pixel block agreement there."""
    from mitsuba_oracle import agreement, region_means, render_mitsuba

    from causticl.rendering.engine import render
    from causticl.scene import load_scene

    path = write(tmp_path, f"{caster}.xml", sphere_scene(caster, "path"))
    theirs_path = write(tmp_path, f"{caster}_{oracle}.xml", sphere_scene(caster, oracle))
    scene = load_scene(path)
    results = [render(scene, method=method, spp=16, seed=1 + k, device=cl_device, progress=False) for k in range(RUNS)]
    assert all(r.stats["nonfinite_samples"] == 0 for r in results)
    ours = [r.image.astype(np.float64) for r in results]
    theirs = [render_mitsuba(theirs_path, mitsuba_spp, seed=100 + k, width=str(W), height=str(H)) for k in range(RUNS)]
    mask = floor_pixels()
    a = agreement([o * mask[..., None] for o in ours], [t * mask[..., None] for t in theirs], block=4)
    mean_a, mean_b, se = region_means(ours, theirs, mask)
    print(f"{caster} {method} vs Mitsuba {oracle}, {mask.sum()} floor pixels: {mean_a:.5f} vs {mean_b:.5f}, ratio {mean_a / mean_b:.4f} "
          f"(se {se / mean_b:.4f}), max |z| {a['max_abs_z']:.2f} < {a['threshold']:.2f}")
    return mean_a, mean_b, se, a


@pytest.mark.slow
@pytest.mark.parametrize("caster", ["silver", "glass"])
def test_smooth_caster_caustics_agree_with_mitsubas_particle_tracer(tmp_path, cl_device, caster):
    pytest.importorskip("mitsuba")
    mean_a, mean_b, se, a = sphere_agreement(tmp_path, cl_device, caster, "sms", "ptracer", mitsuba_spp=1024)
    assert a["max_abs_z"] < a["threshold"], a
    assert abs(mean_a - mean_b) < 4.0 * se
    assert abs(mean_a / mean_b - 1.0) < 0.005


# The rough sphere's glossy caustic is SMS's (a caster of alpha 0.05): before directional lights
# had chains, the path tracer left it to SMS and SMS dropped it (measured: the floor 1.9 % dark).
# The blocks are not compared: on the far floor, which sees the sphere near its silhouette, SMS on
# a glossy caster exceeds Mitsuba by up to 0.8 % there for a distant point light just the same.
@pytest.mark.slow
def test_rough_caster_caustic_agrees_with_mitsubas_path_tracer(tmp_path, cl_device):
    pytest.importorskip("mitsuba")
    mean_a, mean_b, se, _ = sphere_agreement(tmp_path, cl_device, "rough", "sms", "path", mitsuba_spp=256)
    assert abs(mean_a - mean_b) < 4.0 * se
    assert abs(mean_a / mean_b - 1.0) < 0.005
