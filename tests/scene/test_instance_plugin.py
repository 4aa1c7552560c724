"""Mitsuba 3's instancing (`shapegroup` and `instance`), flattened by the importer into copies of
the group's shapes: their geometry against numpy's composition of the transforms and against
rays Mitsuba 3 (scalar_rgb) traces through its own instances; the errors for what Mitsuba 3
refuses; causticl's path tracer on an instanced scene against Mitsuba 3 renders of the same
file; `causticl render` of that file."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import REPO

from causticl.errors import InputError
from causticl.imageio import read_image
from causticl.scene import load_scene

# A quad with its own normals, off the plane z = 0 so that the normals' transform shows.
QUAD_OBJ = """v -1 -1 0
v 1 -1 0
v 1 1 0.5
v -1 1 0.5
vn 0 -0.24253563 0.9701425
vn 0 -0.24253563 0.9701425
vn 0 -0.24253563 0.9701425
vn 0 -0.24253563 0.9701425
vt 0 0
vt 1 0
vt 1 1
vt 0 1
f 1/1/1 2/2/2 3/3/3
f 1/1/1 3/3/3 4/4/4
"""
QUAD_V = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0.5], [-1, 1, 0.5]], float)
QUAD_N = np.array([0.0, -0.24253563, 0.9701425])

# Rotation axes are unit vectors: Mitsuba 3 does not normalise them (causticl does, with a warning).
GROUP = """
    <shape type="shapegroup" id="thing">
        <shape type="obj" id="quad">
            <string name="filename" value="quad.obj"/>
            <transform name="to_world"><scale x="0.5" y="2" z="1"/><translate x="0.25" z="-1"/></transform>
            <boolean name="caustic_receiver" value="true"/>
            <bsdf type="diffuse" id="paint"><rgb name="reflectance" value="0.3, 0.6, 0.2"/></bsdf>
        </shape>
        <shape type="sphere">
            <point name="center" x="0.3" y="0" z="0"/>
            <float name="radius" value="0.4"/>
            <transform name="to_world"><scale value="2"/><translate y="1"/></transform>
            <boolean name="caustic_caster_single" value="true"/>
            <bsdf type="dielectric"/>
        </shape>
    </shape>
"""
INSTANCES = """
    <shape type="instance" id="left">
        <ref id="thing"/>
        <transform name="to_world"><rotate x="0.6" z="0.8" angle="35"/><scale value="1.5"/><translate x="-3" y="0.5" z="1"/></transform>
        <boolean name="caustic_caster_single" value="false"/>
    </shape>
    <shape type="instance">
        <ref id="thing"/>
        <transform name="to_world"><scale value="0.5"/><rotate y="1" angle="-70"/><translate x="4" y="-1" z="2"/></transform>
    </shape>
"""
LEFT = dict(axis=(0.6, 0.0, 0.8), angle=35.0, scale=1.5, translate=(-3.0, 0.5, 1.0), first="rotate")
RIGHT = dict(axis=(0.0, 1.0, 0.0), angle=-70.0, scale=0.5, translate=(4.0, -1.0, 2.0), first="scale")


def _rotation(axis, angle) -> np.ndarray:
    k = np.asarray(axis, float) / np.linalg.norm(axis)
    a = np.radians(angle)
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    r = np.eye(4)
    r[:3, :3] = np.eye(3) + np.sin(a) * kx + (1 - np.cos(a)) * kx @ kx
    return r


def _affine(scale=(1, 1, 1), translate=(0, 0, 0)) -> np.ndarray:
    m = np.diag([*np.broadcast_to(scale, 3), 1.0]).astype(float)
    m[:3, 3] = translate
    return m


def _instance_matrix(ops: dict) -> np.ndarray:
    """An instance's to_world, its operations in file order (the later one on the left)."""
    r, s, t = _rotation(ops["axis"], ops["angle"]), _affine(ops["scale"]), _affine(translate=ops["translate"])
    return t @ s @ r if ops["first"] == "rotate" else t @ r @ s



def write(folder: Path, name: str, text: str) -> Path:
    p = folder / name
    p.write_text(text)
    return p


def instanced_scene(tmp_path: Path, body: str = GROUP + INSTANCES) -> Path:
    write(tmp_path, "quad.obj", QUAD_OBJ)
    return write(tmp_path, "inst.xml", f'<scene version="3.0.0">{body}'
                 '<emitter type="point"><point name="position" x="0" y="5" z="0"/></emitter></scene>')


# ---------------------------------------------------------------------------------------------
# geometry


def test_copies_are_the_group_placed_by_each_instance(tmp_path):
    path = instanced_scene(tmp_path)
    sc = load_scene(path)
    names = [s.name for s in sc.shapes]
    assert names == ["left/quad", "left/sphere_1", "instance_1/quad", "instance_1/sphere_1"]
    quad_m = _affine((0.5, 2.0, 1.0), (0.25, 0.0, -1.0))
    sphere_m = _affine(2.0, (0.0, 1.0, 0.0))
    for k, ops in enumerate((LEFT, RIGHT)):
        inst = _instance_matrix(ops)
        quad, ball = sc.shapes[2 * k], sc.shapes[2 * k + 1]

        m = inst @ quad_m
        assert quad.kind == "mesh" and quad.filename == str(tmp_path / "quad.obj")
        np.testing.assert_allclose(quad.to_world, m, atol=1e-12)
        np.testing.assert_allclose(quad.vertices, QUAD_V @ m[:3, :3].T + m[:3, 3], atol=1e-12)
        n = np.linalg.inv(m[:3, :3]).T @ QUAD_N
        np.testing.assert_allclose(quad.normals, np.tile(n / np.linalg.norm(n), (4, 1)), atol=1e-7)
        np.testing.assert_array_equal(quad.faces, [[0, 1, 2], [0, 2, 3]])

        m = inst @ sphere_m
        assert ball.kind == "sphere"
        np.testing.assert_allclose(ball.center, m[:3, :3] @ [0.3, 0.0, 0.0] + m[:3, 3], atol=1e-12)
        assert ball.radius == pytest.approx(0.4 * 2.0 * ops["scale"], rel=1e-12)

    # The copies of a member share its BSDF; the instance's caster flag overrides the member's,
    # a flag it does not give is the member's own.
    assert sc.shapes[0].material == sc.shapes[2].material and sc.shapes[1].material == sc.shapes[3].material
    assert sc.materials[sc.shapes[0].material].name == "paint"
    assert sc.materials[sc.shapes[1].material].name == "thing/sphere_1.bsdf"
    assert [s.caster for s in sc.shapes] == [False, False, False, True]
    assert sc.shapes[0].receiver and sc.shapes[2].receiver
    lines = path.read_text().splitlines()
    instance_lines = [i for i, text in enumerate(lines, 1) if 'type="instance"' in text]
    assert [s.source for s in sc.shapes] == [f"{path}:{instance_lines[k // 2]}" for k in range(4)]


def test_copies_are_where_mitsuba_intersects_its_instances(tmp_path):
    """Rays that Mitsuba 3 traces through its instances hit the flattened copies: a ray from
    outside toward a sphere copy's centre at |o - c| - r, a ray down a quad copy's normal onto a
    triangle's centroid at the distance it started from."""
    mi = pytest.importorskip("mitsuba")
    from mitsuba_oracle import mitsuba_xml_text

    mi.set_variant("scalar_rgb")
    path = instanced_scene(tmp_path)
    sc = load_scene(path)
    mscene = mi.load_file(str(write(tmp_path, "inst_mitsuba.xml", mitsuba_xml_text(path))))
    checked = 0
    for s in sc.shapes:
        if s.kind == "sphere":
            for d in np.eye(3):
                o = s.center + 3.0 * s.radius * d
                si = mscene.ray_intersect(mi.Ray3f(o, -d))
                assert si.is_valid() and float(si.t) == pytest.approx(2.0 * s.radius, abs=1e-4)
                checked += 1
        else:
            for f in s.faces:
                tri = s.vertices[f]
                c = tri.mean(axis=0)
                n = np.cross(tri[1] - tri[0], tri[2] - tri[0])
                n /= np.linalg.norm(n)
                si = mscene.ray_intersect(mi.Ray3f(c + 0.05 * n, -n))
                assert si.is_valid() and float(si.t) == pytest.approx(0.05, abs=1e-4)
                checked += 1
    assert checked == 2 * 3 + 2 * 2


def test_an_unreferenced_group_renders_nothing(tmp_path):
    sc = load_scene(instanced_scene(tmp_path, GROUP + '<shape type="sphere" id="alone"/>'))
    assert [s.name for s in sc.shapes] == ["alone"]


def test_a_group_to_world_is_ignored_as_mitsuba_ignores_it(tmp_path):
    body = GROUP.replace('id="thing">', 'id="thing"><transform name="to_world"><translate x="9"/></transform>') + INSTANCES
    sc = load_scene(instanced_scene(tmp_path, body))
    ref = load_scene(instanced_scene(tmp_path))
    for a, b in zip(sc.shapes, ref.shapes):
        np.testing.assert_array_equal(a.to_world, b.to_world)
    assert any("inst.xml:2:" in w and "to_world is ignored" in w for w in sc.warnings)


# ---------------------------------------------------------------------------------------------
# errors


GROUP_OF = '<shape type="shapegroup" id="g">\n{}\n</shape>\n<shape type="instance"><ref id="g"/></shape>'
ERRORS = {
    "emitter": (GROUP_OF.format('<shape type="sphere">\n<emitter type="area"/></shape>'), r":3: <emitter type='area'> .* does not instance emitters"),
    "nested group": (GROUP_OF.format('<shape type="shapegroup" id="h"><shape type="sphere"/></shape>'), r":2: .* does not nest shapegroups"),
    "nested instance": ('<shape type="shapegroup" id="h"><shape type="sphere"/></shape>\n' + GROUP_OF.format('<shape type="instance"><ref id="h"/></shape>'),
                        r":3: .* does not nest instancing"),
    "bsdf in group": (GROUP_OF.format('<bsdf type="diffuse"/>'), r":2: <bsdf type='diffuse'> inside .*holds only shapes"),
    "flag on group": (GROUP_OF.format('<boolean name="caustic_caster_single" value="true"/>'), r":2: .*caustic_\* flags go on its shapes or on its instances"),
    "unknown ref": ('\n<shape type="instance"><ref id="nothing"/></shape>', r":2: <ref id='nothing'> refers to an id that is not defined"),
    "ref to a bsdf": ('<bsdf type="diffuse" id="b"/>\n<shape type="instance">\n<ref id="b"/></shape>', r":3: .*<ref id='b'> names <bsdf type='diffuse'> \(line 1\), not a shapegroup"),
    "ref to a shape": ('<shape type="sphere" id="s"/>\n<shape type="instance"><ref id="s"/></shape>', r":2: .*names <shape type='sphere'> .*not a shapegroup"),
    "no ref": ('\n\n<shape type="instance"><transform name="to_world"><translate x="1"/></transform></shape>', r":3: <shape type='instance'> needs a <ref"),
    "two refs": ('<shape type="shapegroup" id="g"/><shape type="shapegroup" id="h"/>\n<shape type="instance"><ref id="g"/>\n<ref id="h"/></shape>', r":3: .*only one shapegroup per instance"),
    "inline group": ('<shape type="instance">\n<shape type="shapegroup"><shape type="sphere"/></shape></shape>', r":2: <shape type='shapegroup'> inside <shape type='instance'>: an instance takes only a <ref>"),
    "bsdf on instance": ('<shape type="shapegroup" id="g"/><shape type="instance"><ref id="g"/>\n<bsdf type="diffuse"/></shape>', r":2: <bsdf type='diffuse'> inside <shape type='instance'>"),
    "other property": ('<shape type="shapegroup" id="g"/><shape type="instance"><ref id="g"/>\n<boolean name="flip_normals" value="true"/></shape>', r":2: .*property 'flip_normals' is not supported"),
    "ellipsoid": (('<shape type="shapegroup" id="g"><shape type="sphere"/></shape>\n<shape type="instance" id="i"><ref id="g"/>'
                  '<transform name="to_world"><scale x="2"/></transform></shape>'),
        r":2: <shape type='sphere'> \(line 1\) of <shape type='instance' id='i'> \(line 2\): to_world scales the sphere non-uniformly"),
    "oval cylinder": (('<shape type="shapegroup" id="g"><shape type="cylinder"/></shape>\n\n<shape type="instance"><ref id="g"/>'
                      '<transform name="to_world"><scale y="3"/></transform></shape>'),
        r":3: <shape type='cylinder'> \(line 1\) of .*non-circular"),
    "flat disk": (('<shape type="shapegroup" id="g"><shape type="disk"/></shape>\n<shape type="instance"><ref id="g"/>'
                  '<transform name="to_world"><scale z="0"/></transform></shape>'),
        r":2: <shape type='disk'> .* to_world is singular"),
    "unsupported member": (GROUP_OF.format('<shape type="bezier"/>'), r":2: <shape type='bezier'> is not supported \(.*shapegroup, instance\)"),
}


@pytest.mark.parametrize("case", sorted(ERRORS))
def test_instancing_errors_name_the_file_and_line(case, tmp_path):
    body, pattern = ERRORS[case]
    path = instanced_scene(tmp_path, body)
    with pytest.raises(InputError, match=r"inst\.xml" + pattern) as info:
        load_scene(path)
    assert "\n" not in str(info.value)


# ---------------------------------------------------------------------------------------------
# renders against Mitsuba 3

W, H = 32, 24
# A glass sphere on a gold cube, the group instanced twice (turned, scaled, moved) over a
# diffuse floor before a wall, under a rectangle light. The wall hides the black background.
RENDER_SCENE = f"""<scene version="3.0.0">
    <default name="width" value="{W}"/>
    <default name="height" value="{H}"/>
    <default name="spp" value="16"/>
    <integrator type="path"><integer name="max_depth" value="6"/></integrator>
    <sensor type="perspective">
        <float name="fov" value="55"/>
        <transform name="to_world"><lookat origin="0.3, 1.6, 2.7" target="0, 0.5, 0" up="0, 1, 0"/></transform>
        <sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>
        <film type="hdrfilm">
            <integer name="width" value="$width"/><integer name="height" value="$height"/>
            <rfilter type="box"/>
        </film>
    </sensor>
    <shape type="shapegroup" id="ornament">
        <shape type="cube">
            <transform name="to_world"><scale value="0.25"/><translate y="0.25"/></transform>
            <bsdf type="conductor"><string name="material" value="Au"/></bsdf>
        </shape>
        <shape type="sphere" id="ball">
            <point name="center" x="0" y="0.8" z="0"/>
            <float name="radius" value="0.3"/>
            <bsdf type="dielectric"><float name="int_ior" value="1.5"/></bsdf>
        </shape>
    </shape>
    <shape type="instance" id="a">
        <ref id="ornament"/>
        <transform name="to_world"><rotate y="1" angle="30"/><translate x="-0.6"/></transform>
    </shape>
    <shape type="instance" id="b">
        <ref id="ornament"/>
        <transform name="to_world"><scale value="0.7"/><rotate x="0.6" y="0.8" angle="-20"/><translate x="0.7" y="0.1" z="-0.3"/></transform>
    </shape>
    <shape type="rectangle">
        <transform name="to_world"><scale value="3"/><rotate x="1" angle="-90"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.6"/></bsdf>
    </shape>
    <shape type="rectangle">
        <transform name="to_world"><scale value="3"/><translate y="2" z="-2"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.5"/></bsdf>
    </shape>
    <shape type="rectangle">
        <transform name="to_world"><scale value="0.6"/><rotate x="1" angle="90"/><translate x="0.3" y="2.5" z="0.5"/></transform>
        <emitter type="area"><rgb name="radiance" value="8"/></emitter>
    </shape>
</scene>
"""
RUNS = 8
SPP = 256


def test_an_instanced_scene_agrees_with_mitsuba(tmp_path, cl_device):
    pytest.importorskip("mitsuba")
    from mitsuba_oracle import agreement, render_mitsuba

    from causticl.rendering.engine import render

    path = write(tmp_path, "instanced.xml", RENDER_SCENE)
    scene = load_scene(path)
    assert [s.name for s in scene.shapes][:4] == ["a/cube_0", "a/ball", "b/cube_0", "b/ball"]
    t0 = time.perf_counter()
    ours = [render(scene, method="pt", spp=SPP, seed=700 + k, device=cl_device, progress=False).image.astype(np.float64) for k in range(RUNS)]
    t1 = time.perf_counter()
    theirs = [render_mitsuba(path, SPP, seed=k, width=str(W), height=str(H)) for k in range(RUNS)]
    t2 = time.perf_counter()
    a = agreement(ours, theirs, block=8)
    print(f"instanced: causticl {a['mean_a']:.5f} ({t1 - t0:.1f} s), Mitsuba {a['mean_b']:.5f} ({t2 - t1:.1f} s), "
          f"ratio {a['mean_a'] / a['mean_b']:.4f} (se of the difference {a['mean_se'] / a['mean_b']:.4f}), max |z| {a['max_abs_z']:.2f} < {a['threshold']:.2f}")
    assert a["mean_b"] > 0.02  # the scene is lit: a black image would agree trivially
    assert a["max_abs_z"] < a["threshold"], a
    assert abs(a["mean_a"] - a["mean_b"]) < 4.0 * a["mean_se"] + 1e-4, a
    assert abs(a["mean_a"] / a["mean_b"] - 1.0) < 0.02, a


# ---------------------------------------------------------------------------------------------
# the command line


def test_causticl_render_of_an_instanced_scene(tmp_path):
    path = write(tmp_path, "instanced.xml", RENDER_SCENE)
    out = tmp_path / "instanced.exr"
    env = {**os.environ, "PYTHONPATH": str(REPO / "hostpy")}
    proc = subprocess.run([sys.executable, "-m", "causticl.commands.cli", "render", str(path), "--spp", "4", "-o", str(out), "--quiet"],
                          capture_output=True, text=True, env=env, timeout=600)
    assert proc.returncode == 0, proc.stderr
    img = read_image(out)
    assert img.shape == (H, W, 3) and np.isfinite(img).all() and img.mean() > 0.0
