"""Mitsuba 3's `spot` emitter: the importer against Mitsuba's own properties, the profile's
power against numpy quadrature, causticl's path tracer against Mitsuba 3 renders of the same
file, and SMS through a mirror lit by a spot: the profile is taken along the chain's last
segment (a spot whose cone holds the whole caster casts the point light's caustic, one whose
cone misses the caster casts none, even onto floor it lights)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from causticl.errors import InputError
from causticl.scene import load_scene
from causticl.scene.formats.toml_writer import dumps_toml
from causticl.upload.scenegpu import spot_solid_angle

W, H = 32, 24
HEADER = f"""<scene version="3.0.0">
    <default name="width" value="{W}"/>
    <default name="height" value="{H}"/>
    <default name="spp" value="16"/>
    <integrator type="{{integrator}}">{{integrator_props}}</integrator>
    <sensor type="perspective">
        <float name="fov" value="60"/>
        <transform name="to_world"><lookat origin="0, 3, 3" target="0, 0, 0" up="0, 1, 0"/></transform>
        <sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>
        <film type="hdrfilm">
            <integer name="width" value="$width"/><integer name="height" value="$height"/>
            <rfilter type="box"/>
        </film>
    </sensor>
    <shape type="rectangle">
        <transform name="to_world"><scale value="3"/><rotate x="1" angle="-90"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.6"/></bsdf>
    </shape>
"""


def write(folder: Path, name: str, text: str) -> Path:
    p = folder / name
    p.write_text(text)
    return p


def scene_xml(body: str, integrator: str = "path", integrator_props: str = '<integer name="max_depth" value="4"/>') -> str:
    return HEADER.format(integrator=integrator, integrator_props=integrator_props) + body + "</scene>\n"


def mitsuba_profile(cos_theta: np.ndarray, cutoff_deg: float, beam_deg: float) -> np.ndarray:
    """Mitsuba 3's spot falloff (emitters/spot.cpp), written here from its documentation: full
    within the beam, linear in angle down to 0 at the cutoff."""
    c, b = math.radians(cutoff_deg), math.radians(beam_deg)
    theta = np.arccos(np.clip(cos_theta, -1.0, 1.0))
    ramp = (c - theta) / (c - b) if c > b else np.ones_like(theta)
    return np.where(theta <= b, 1.0, np.where(theta < c, ramp, 0.0))


# ---------------------------------------------------------------------------------------------
# import


def test_spot_reads_as_mitsuba_does(tmp_path):
    mi = pytest.importorskip("mitsuba")
    mi.set_variant("scalar_rgb")
    body = """<emitter type="spot" id="a"/>
    <emitter type="spot" id="b">
        <transform name="to_world"><lookat origin="1, 2, 3" target="1, 0, 2" up="0, 1, 0"/></transform>
        <rgb name="intensity" value="2, 3, 4"/><float name="cutoff_angle" value="40"/>
    </emitter>
    <emitter type="spot" id="c">
        <transform name="to_world"><scale value="3"/><rotate x="1" angle="30"/></transform>
        <float name="cutoff_angle" value="10"/><float name="beam_width" value="10"/>
    </emitter>"""
    path = write(tmp_path, "s.xml", scene_xml(body))
    a, b, c = load_scene(path).emitters
    assert (a.kind, a.cutoff_angle, a.beam_width) == ("spot", 20.0, 15.0)
    np.testing.assert_allclose(a.position, [0, 0, 0])
    np.testing.assert_allclose(a.direction, [0, 0, 1])
    np.testing.assert_allclose(b.intensity, [2, 3, 4])
    assert (b.cutoff_angle, b.beam_width) == (40.0, 30.0)
    assert (c.cutoff_angle, c.beam_width) == (10.0, 10.0)
    # Mitsuba's own placement: where its sample_position puts the light and which way it points
    theirs = {e.id(): e for e in mi.load_file(str(path)).emitters()}
    for ours, name in ((a, "a"), (b, "b"), (c, "c")):
        ps, _ = theirs[name].sample_position(0.0, mi.Point2f(0.5, 0.5))
        np.testing.assert_allclose(ours.position, np.array(ps.p), atol=1e-6)
        np.testing.assert_allclose(ours.direction, np.array(ps.n) / np.linalg.norm(np.array(ps.n)), atol=1e-6)


@pytest.mark.parametrize("props, line, needle", [
    ('\n<texture name="texture" type="bitmap"><string name="filename" value="x.png"/></texture>', 2, "property 'texture': a projected texture is not supported"),
    ('\n<transform name="to_world"><scale x="1" y="2" z="1"/></transform>', 2, "property 'to_world': must be a rotation, translation and uniform scale"),
    ('<float name="cutoff_angle" value="10"/>\n<float name="beam_width" value="12"/>', 2, "property 'beam_width': 12 must lie within [0, cutoff_angle = 10]"),
    ('\n<float name="cutoff_angle" value="0"/>', 2, "property 'cutoff_angle': 0 must lie within (0, 180]"),
    ('\n<point name="position" x="1" y="2" z="3"/>', 2, "position"),  # Mitsuba's spot has only to_world
])
def test_spot_errors_name_the_line_and_property(tmp_path, props, line, needle):
    path = write(tmp_path, "s.xml", f'<scene version="3.0.0"><emitter type="spot">{props}</emitter></scene>')
    with pytest.raises(InputError) as err:
        load_scene(path)
    msg = str(err.value)
    assert "\n" not in msg and f"s.xml:{line}:" in msg and needle in msg, msg


def test_spot_round_trips_through_toml(tmp_path):
    body = """<emitter type="spot"><transform name="to_world"><lookat origin="1, 2, 3" target="0, 0, 0" up="0, 1, 0"/></transform>
        <rgb name="intensity" value="5"/><float name="cutoff_angle" value="35"/><float name="beam_width" value="5"/></emitter>"""
    ours = load_scene(write(tmp_path, "s.xml", scene_xml(body)))
    back = load_scene(write(tmp_path, "s.toml", dumps_toml(ours, base_dir=tmp_path)))
    (e,), (f,) = ours.emitters, back.emitters
    assert (f.kind, f.cutoff_angle, f.beam_width) == ("spot", 35.0, 5.0)
    for name in ("position", "direction", "intensity"):
        np.testing.assert_allclose(getattr(f, name), getattr(e, name), atol=1e-12)


@pytest.mark.parametrize("cutoff, beam", [(20.0, 15.0), (60.0, 0.0), (10.0, 10.0), (180.0, 90.0)])
def test_spot_power_is_the_integral_of_mitsubas_profile(cutoff, beam):
    """The light-selection weight: the profile integrated over the sphere, by quadrature in cos."""
    mu = np.linspace(-1.0, 1.0, 2_000_001)
    f = mitsuba_profile(mu, cutoff, beam)
    numeric = 2.0 * math.pi * float(np.sum(0.5 * (f[1:] + f[:-1]) * np.diff(mu)))
    assert spot_solid_angle(cutoff, beam) == pytest.approx(numeric, rel=1e-4)


# ---------------------------------------------------------------------------------------------
# the path tracer against Mitsuba 3

# Two spots: Mitsuba's default profile, and a hard-edged one (beam as wide as the cutoff) placed by
# a uniformly scaled transform, over a floor and a diffuse cube; both cones end on the floor.
PT_SCENE = scene_xml("""
    <shape type="cube">
        <transform name="to_world"><scale value="0.3"/><rotate y="1" angle="30"/><translate x="0.4" y="0.3"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.3, 0.5, 0.7"/></bsdf>
    </shape>
    <emitter type="spot">
        <transform name="to_world"><lookat origin="-0.5, 2, 0.5" target="0.2, 0, -0.2" up="0, 1, 0"/></transform>
        <rgb name="intensity" value="20, 18, 15"/>
        <float name="cutoff_angle" value="30"/>
    </emitter>
    <emitter type="spot">
        <transform name="to_world"><scale value="2"/><lookat origin="1, 1.5, 1" target="1, 0, 0.8" up="0, 0, 1"/></transform>
        <rgb name="intensity" value="4, 6, 8"/>
        <float name="cutoff_angle" value="25"/><float name="beam_width" value="25"/>
    </emitter>
""")
RUNS = 8
SPP = 64


def test_spot_pt_agrees_with_mitsuba(tmp_path, cl_device):
    pytest.importorskip("mitsuba")
    from mitsuba_oracle import agreement, render_mitsuba

    from causticl.rendering.engine import render

    path = write(tmp_path, "spot.xml", PT_SCENE)
    scene = load_scene(path)
    ours = [render(scene, method="pt", spp=SPP, seed=700 + k, device=cl_device, progress=False).image.astype(np.float64) for k in range(RUNS)]
    theirs = [render_mitsuba(path, SPP, seed=k, width=str(W), height=str(H)) for k in range(RUNS)]
    a = agreement(ours, theirs, block=8)
    print(f"spot pt: causticl {a['mean_a']:.5f}, Mitsuba {a['mean_b']:.5f}, ratio {a['mean_a'] / a['mean_b']:.4f} "
          f"(se of the difference {a['mean_se'] / a['mean_b']:.4f}), max |z| {a['max_abs_z']:.2f} < {a['threshold']:.2f}")
    assert a["mean_b"] > 0.02
    assert a["max_abs_z"] < a["threshold"], a
    assert abs(a["mean_a"] - a["mean_b"]) < 4.0 * a["mean_se"] + 1e-4, a
    assert abs(a["mean_a"] / a["mean_b"] - 1.0) < 0.02, a


# ---------------------------------------------------------------------------------------------
# SMS: a silver sphere's reflection caustic on the floor

MIRROR = """
    <shape type="sphere"><point name="center" x="0" y="0.5" z="0"/><float name="radius" value="0.4"/>
        <bsdf type="conductor"><string name="material" value="Ag"/></bsdf></shape>
"""
LIGHT_AT = 'origin="-1, 1.5, 0.5"'
LIGHTS = {
    "point": '<emitter type="point"><point name="position" x="-1" y="1.5" z="0.5"/><rgb name="intensity" value="10"/></emitter>',
    # aimed at the sphere, whose 15.5 degrees from the light lie within the 35 degree beam
    "spot_on_caster": f"""<emitter type="spot"><transform name="to_world"><lookat {LIGHT_AT} target="0, 0.5, 0" up="0, 1, 0"/></transform>
        <rgb name="intensity" value="10"/><float name="cutoff_angle" value="40"/><float name="beam_width" value="35"/></emitter>""",
    # aimed at the floor beside the sphere, where part of the caustic falls, the sphere outside
    "spot_off_caster": f"""<emitter type="spot"><transform name="to_world"><lookat {LIGHT_AT} target="-1.1, 0, 0.4" up="0, 1, 0"/></transform>
        <rgb name="intensity" value="10"/><float name="cutoff_angle" value="27"/></emitter>""",
}


# Slow: its own SMS program builds cold in CI (the default suite's 15-minute budget).
@pytest.mark.slow
def test_spot_sms_takes_the_profile_along_the_chain(tmp_path, cl_device):
    from causticl.rendering.engine import render

    sms = '<boolean name="biased" value="true"/><integer name="max_trials" value="8"/>'
    out = {}
    for name, light in LIGHTS.items():
        scene = load_scene(write(tmp_path, f"{name}.xml", scene_xml(MIRROR + light, "path_sms_ss", sms)))
        r = render(scene, method="sms", spp=8, seed=3, device=cl_device, progress=False, caustics_layer=True)
        out[name] = (r.image.astype(np.float64), r.caustic.astype(np.float64))
    point_caustic = out["point"][1]
    assert point_caustic.sum() > 0.0
    # Every chain leaves the light within the beam: the caustic is the point light's, sample for sample.
    np.testing.assert_allclose(out["spot_on_caster"][1], point_caustic, rtol=1e-5, atol=1e-7)
    # No chain leaves the light within the cone: no caustic, though the cone lights caustic pixels.
    image, caustic = out["spot_off_caster"]
    lit = (image - caustic).mean(axis=-1) > 0.0
    in_caustic = point_caustic.mean(axis=-1) > 0.0
    assert (lit & in_caustic).sum() >= 20
    assert caustic.max() == 0.0


def test_an_animated_spot_turns_its_axis_with_its_position(tmp_path):
    from causticl.rendering.sequence import scene_at
    from causticl.scene.model import AnimationKey

    body = '<emitter type="spot"><transform name="to_world"><lookat origin="1, 0, 0" target="1, -1, 0" up="1, 0, 0"/></transform></emitter>'
    scene = load_scene(write(tmp_path, "s.xml", scene_xml(body)))
    scene.animation.append(AnimationKey(target="emitter:0", kind="rotate", axis=np.array([0.0, 0.0, 1.0]), center=np.zeros(3), degrees_per_frame=90.0))
    (e,) = scene_at(scene, 1).emitters
    np.testing.assert_allclose(e.position, [0, 1, 0], atol=1e-12)  # (1, 0, 0) a quarter turn about z
    np.testing.assert_allclose(e.direction, [1, 0, 0], atol=1e-12)  # -y turned with it
