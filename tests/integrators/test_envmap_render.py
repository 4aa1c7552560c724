"""Mitsuba 3's `envmap` in the renderer, against Mitsuba 3 renders of the same files, each under
a lat-long map written into the test's folder (a sky gradient with a small bright sun, turned by
to_world and scaled).

The path tracer: a diffuse floor, a diffuse and a rough gold sphere, the sky behind them (escaped
rays see the map, MIS-weighted against its light sampling, which next-event estimation uses), and
`hide_emitters`: camera rays see neither the map nor an area light, which they pass through, while
the map still shows in a mirror.

The SMS methods: the environment is no caustic emitter (SMS solves chains to points on lights),
so the light it sends through a glass sphere and off a gold mirror onto a diffuse floor is the
path tracer's, in the SMS methods too: found once, by the path tracer's sampling, never by SMS.
With a small caustic area light beside the map, SMS solves that light's caustic and the path
tracer the map's, each counted once.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
from envmaps import write_map

from causticl.scene import load_scene

from mitsuba_oracle import region_means, scene_header

W, H = 32, 24
MAP_W, MAP_H = 64, 32
RUNS = 8


def sky_map() -> np.ndarray:
    """Blue at the zenith (row 0), warm at the horizon, dark below, and a sun 30 degrees above
    the horizon, a few texels wide."""
    v = (np.arange(MAP_H) + 0.5) / MAP_H
    u = (np.arange(MAP_W) + 0.5) / MAP_W
    vv, uu = np.meshgrid(v, u, indexing="ij")
    up = np.clip(1.0 - 2.0 * vv, 0.0, 1.0)[..., None]
    img = up * np.array([0.3, 0.5, 1.0]) + (1.0 - up) * np.array([0.9, 0.7, 0.5])
    img[vv > 0.5] = [0.1, 0.08, 0.06]
    img *= (0.8 + 0.2 * np.cos(2 * np.pi * uu))[..., None]
    sun = (np.abs(vv - 1.0 / 3.0) < 2.0 / MAP_H) & (np.abs(uu - 0.3) < 2.0 / MAP_W)
    img[sun] = [60.0, 50.0, 35.0]
    return img.astype(np.float32)


ENVMAP = """    <emitter type="envmap">
        <string name="filename" value="sky.exr"/><float name="scale" value="1.3"/>
        <transform name="to_world"><rotate y="1" angle="{turn}"/></transform>
    </emitter>
"""



def floor(size: float, reflectance: str, extra: str = "") -> str:
    return f"""    <shape type="rectangle">
        <transform name="to_world"><scale value="{size}"/><rotate x="1" angle="-90"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="{reflectance}"/></bsdf>{extra}
    </shape>
"""


PT_SCENE = scene_header(W, H, fov=60, lookat='origin="0, 1.1, 3" target="0, 0.5, 0"') + floor(2.5, "0.6, 0.55, 0.5") + """
    <shape type="sphere">
        <point name="center" x="-0.55" y="0.45" z="0"/><float name="radius" value="0.45"/>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.2, 0.45, 0.7"/></bsdf>
    </shape>
    <shape type="sphere">
        <point name="center" x="0.55" y="0.45" z="0.1"/><float name="radius" value="0.45"/>
        <bsdf type="roughconductor"><string name="material" value="Au"/><float name="alpha" value="0.2"/></bsdf>
    </shape>
""" + ENVMAP.format(turn=-35) + "</scene>\n"

# hide_emitters: the light hangs between the camera and a diffuse ceiling, which the camera sees
# through it; below the ceiling's far edge it sees the sky, which stays black, and the mirror
# shows the sky and the light.
HIDE_SCENE = scene_header(W, H, fov=60, lookat='origin="0, 1.1, 3" target="0, 0.5, 0"').replace(
    '<integer name="max_depth" value="6"/>', '<integer name="max_depth" value="6"/><boolean name="hide_emitters" value="true"/>'
) + floor(2.5, "0.6") + """
    <shape type="sphere">
        <point name="center" x="0.1" y="0.55" z="0"/><float name="radius" value="0.55"/>
        <bsdf type="conductor"/>
    </shape>
    <shape type="rectangle">
        <transform name="to_world"><scale x="0.5" y="0.3"/><rotate x="1" angle="80"/><translate x="-0.3" y="1.3" z="1.2"/></transform>
        <emitter type="area"><rgb name="radiance" value="6"/></emitter>
    </shape>
    <shape type="rectangle">
        <transform name="to_world"><scale x="4" y="3"/><rotate x="1" angle="90"/><translate y="1.9" z="-1"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.8"/></bsdf>
    </shape>
""" + ENVMAP.format(turn=20) + "</scene>\n"

# Glass and a gold mirror on a diffuse floor, lit by the map alone ({light} adds a small area light
# as a caustic emitter); the sun sits behind them, so the floor in front holds the glass's
# caustic and the mirror's reflection of the sky. {glass}: the glass sphere's BSDF.
SMS_SCENE = scene_header(W, H, fov=50, lookat='origin="0, 2.0, 2.6" target="0, 0.3, 0"') + floor(
    3, "0.7, 0.65, 0.6", '\n        <boolean name="caustic_receiver" value="true"/>') + """
    <shape type="sphere">
        <point name="center" x="-0.35" y="0.45" z="-0.2"/><float name="radius" value="0.45"/>
        {glass}
        <boolean name="caustic_caster_multi" value="true"/>
    </shape>
    <shape type="rectangle">
        <transform name="to_world"><scale x="0.4" y="0.3"/><rotate x="1" angle="-50"/><translate x="0.6" y="0.45" z="-0.5"/></transform>
        <bsdf type="conductor"><string name="material" value="Au"/></bsdf>
        <boolean name="caustic_caster_single" value="true"/>
    </shape>
{light}""" + ENVMAP.format(turn=180) + "</scene>\n"
GLASS = '<bsdf type="dielectric"/>'
OCCLUDER = '<bsdf type="diffuse"><rgb name="reflectance" value="0"/></bsdf>'
SMALL_LIGHT = """    <shape type="sphere">
        <point name="center" x="-0.9" y="1.6" z="-1.4"/><float name="radius" value="0.06"/>
        <emitter type="area"><rgb name="radiance" value="400"/><boolean name="caustic_emitter_single" value="true"/></emitter>
    </shape>
"""


def write(folder: Path, name: str, text: str) -> Path:
    write_map(folder / "sky.exr", sky_map())
    p = folder / name
    p.write_text(text)
    return p


def renders(scene, path, method, spp, mitsuba_spp, cl_device, seed0, **kw):
    from mitsuba_oracle import render_mitsuba

    from causticl.rendering.engine import render

    t0 = time.perf_counter()
    runs = [render(scene, method=method, spp=spp, seed=seed0 + k, device=cl_device, progress=False, **kw) for k in range(RUNS)]
    t1 = time.perf_counter()
    theirs = [render_mitsuba(path, mitsuba_spp, seed=k, width=W, height=H) for k in range(RUNS)]
    t2 = time.perf_counter()
    assert all(r.stats["nonfinite_samples"] == 0 for r in runs)
    return runs, [r.image.astype(np.float64) for r in runs], theirs, (t1 - t0, t2 - t1)


def check_agreement(name, ours, theirs, times, block=8, rel=0.01):
    from mitsuba_oracle import agreement

    a = agreement(ours, theirs, block=block)
    print(f"{name}: causticl {a['mean_a']:.5f} ({times[0]:.1f} s), Mitsuba {a['mean_b']:.5f} ({times[1]:.1f} s), "
          f"ratio {a['mean_a'] / a['mean_b']:.4f} (se of the difference {a['mean_se'] / a['mean_b']:.4f}), "
          f"max |z| {a['max_abs_z']:.2f} < {a['threshold']:.2f}")
    assert a["mean_b"] > 0.05  # lit: a black image would agree trivially
    assert a["max_abs_z"] < a["threshold"], a
    assert abs(a["mean_a"] - a["mean_b"]) < 4.0 * a["mean_se"] + 1e-4, a
    assert abs(a["mean_a"] / a["mean_b"] - 1.0) < rel, a
    return a


def test_envmap_pt_agrees_with_mitsuba(tmp_path, cl_device):
    pytest.importorskip("mitsuba")
    path = write(tmp_path, "sky.xml", PT_SCENE)
    scene = load_scene(path)
    assert [e.kind for e in scene.emitters] == ["envmap"]
    _, ours, theirs, times = renders(scene, path, "pt", 64, 64, cl_device, seed0=300)
    check_agreement("envmap pt", ours, theirs, times)


def test_hide_emitters_agrees_with_mitsuba(tmp_path, cl_device):
    pytest.importorskip("mitsuba")
    from mitsuba_oracle import render_mitsuba

    path = write(tmp_path, "hide.xml", HIDE_SCENE)
    scene = load_scene(path)
    assert scene.render.hide_emitters
    _, ours, theirs, times = renders(scene, path, "pt", 64, 64, cl_device, seed0=400)
    check_agreement("hide_emitters pt", ours, theirs, times, rel=0.02)
    # where Mitsuba's camera sees the sky or the light once they are shown
    shown = render_mitsuba(write(tmp_path, "shown.xml", HIDE_SCENE.replace('<boolean name="hide_emitters" value="true"/>', "")),
                           64, seed=77, width=W, height=H).mean(axis=-1)
    hidden, ours_mean = np.mean(theirs, axis=0).mean(axis=-1), np.mean(ours, axis=0).mean(axis=-1)
    sky = (shown > 0) & (hidden == 0)
    light = (shown > 4.0) & (hidden > 0) & (hidden < 2.0)  # the ceiling behind the light
    print(f"  sky seen directly: {sky.sum()} pixels, the light: {light.sum()} pixels")
    assert sky.sum() >= 10 and (ours_mean[sky] == 0).all()
    # there the light's own black surface, were it not passed through, would show 0
    assert light.sum() >= 4 and (ours_mean[light] > 0).all() and (ours_mean[light] < 2.0).all()


def _through_glass(tmp_path, spp=256):
    """Floor pixels the glass sends the map's light to: where Mitsuba's render with the glass is
    brighter than with a black sphere in its place, by a quarter of the largest such excess."""
    from mitsuba_oracle import render_mitsuba

    glass = render_mitsuba(write(tmp_path, "glass.xml", SMS_SCENE.format(glass=GLASS, light="")), spp, seed=91, width=W, height=H)
    black = render_mitsuba(write(tmp_path, "black.xml", SMS_SCENE.format(glass=OCCLUDER, light="")), spp, seed=92, width=W, height=H)
    excess = (glass - black).mean(axis=-1)
    return excess > 0.25 * excess.max()


SMS_METHODS = ["sms", pytest.param("sms-unbiased", marks=pytest.mark.slow), pytest.param("mnee", marks=pytest.mark.slow),
               pytest.param("reuse", marks=pytest.mark.slow)]


@pytest.mark.parametrize("method", SMS_METHODS)
def test_sms_methods_under_an_envmap_agree_with_mitsuba(method, tmp_path, cl_device):
    """Lit by the map alone: SMS has no light point to solve to (no walk is made), and the image,
    the glass's caustic included, is the path tracer's, equal to Mitsuba's within noise."""
    pytest.importorskip("mitsuba")
    path = write(tmp_path, "casters.xml", SMS_SCENE.format(glass=GLASS, light=""))
    scene = load_scene(path)
    assert sum(s.caster for s in scene.shapes) == 2 and not scene.emitters[0].caustic
    runs, ours, theirs, times = renders(scene, path, method, 64, 64, cl_device, seed0=500)
    assert "SMS" in runs[0].stats["features"]
    assert sum(r.stats["manifold"]["walks"] for r in runs) == 0
    check_agreement(f"envmap {method}", ours, theirs, times, rel=0.02)
    mask = _through_glass(tmp_path)
    assert mask.sum() >= 10
    mean_a, mean_b, se = region_means(ours, theirs, mask)
    print(f"  through the glass ({mask.sum()} pixels): causticl {mean_a:.4f}, Mitsuba {mean_b:.4f}, ratio {mean_a / mean_b:.4f} (se {se / mean_b:.4f})")
    assert abs(mean_a - mean_b) < 4.0 * se and abs(mean_a / mean_b - 1.0) < 0.1, (mean_a, mean_b, se)


@pytest.mark.slow
def test_sms_caustic_of_a_small_light_beside_an_envmap_agrees_with_mitsuba(tmp_path, cl_device):
    """A small sphere light is the caustic emitter: SMS solves its caustic through the glass and
    off the mirror, the path tracer the map's light; neither is counted twice or dropped."""
    pytest.importorskip("mitsuba")
    path = write(tmp_path, "both.xml", SMS_SCENE.format(glass=GLASS, light=SMALL_LIGHT))
    scene = load_scene(path)
    assert [e.caustic for e in scene.emitters] == [True, False]
    runs, ours, theirs, times = renders(scene, path, "sms", 32, 1024, cl_device, seed0=600, caustics_layer=True)
    assert sum(r.stats["manifold"]["solutions"] for r in runs) > 1000  # SMS solved the light's caustic
    check_agreement("envmap + small light sms", ours, theirs, times, block=4, rel=0.03)
    # where SMS put the light's caustic: there the map's light (the path tracer's) and the
    # light's (SMS's) add up to Mitsuba's
    caustic = np.mean([r.caustic for r in runs], axis=0).mean(axis=-1)
    mask = caustic > 0.25 * caustic.max()
    assert mask.sum() >= 10
    mean_a, mean_b, se = region_means(ours, theirs, mask)
    share = float(caustic[mask].sum() / np.mean(ours, axis=0).mean(axis=-1)[mask].sum())
    print(f"  the light's caustic ({mask.sum()} pixels, {share:.0%} of it SMS's): causticl {mean_a:.4f}, Mitsuba {mean_b:.4f}, "
          f"ratio {mean_a / mean_b:.4f} (se {se / mean_b:.4f})")
    assert abs(mean_a - mean_b) < 4.0 * se and abs(mean_a / mean_b - 1.0) < 0.1, (mean_a, mean_b, se)
