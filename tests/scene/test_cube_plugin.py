"""Mitsuba 3's `cube` shape: the mesh the importer builds against numpy's transformed box and
against the mesh Mitsuba 3 (scalar_rgb) itself builds from the same XML; causticl's path tracer
on cube scenes (diffuse, glass and metal cubes, a cube light, a room that is a cube turned inside
out) against Mitsuba 3 renders of the same files; `causticl render` of a cube scene."""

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

# A scale that is not uniform, a rotation about a tilted axis and a translation: every face of
# the box then has its own normal and area. The axis is a unit vector because Mitsuba 3 does not
# normalise rotation axes (causticl does, with a warning).
CUBE_TRANSFORM = (
    '<transform name="to_world"><scale x="0.5" y="2" z="1.5"/>'
    '<rotate x="0.48" y="0.6" z="0.64" angle="37"/><translate x="1" y="-2" z="3"/></transform>'
)
CUBE_MATRIX_OPS = dict(scale=(0.5, 2.0, 1.5), axis=(0.48, 0.6, 0.64), angle=37.0, translate=(1.0, -2.0, 3.0))


def _expected_matrix() -> np.ndarray:
    """CUBE_TRANSFORM as a matrix, built here from Rodrigues' formula."""
    s = np.diag([*CUBE_MATRIX_OPS["scale"], 1.0])
    k = np.asarray(CUBE_MATRIX_OPS["axis"]) / np.linalg.norm(CUBE_MATRIX_OPS["axis"])
    a = np.radians(CUBE_MATRIX_OPS["angle"])
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    r = np.eye(4)
    r[:3, :3] = np.eye(3) + np.sin(a) * kx + (1 - np.cos(a)) * kx @ kx
    t = np.eye(4)
    t[:3, 3] = CUBE_MATRIX_OPS["translate"]
    return t @ r @ s


def write(folder: Path, name: str, text: str) -> Path:
    p = folder / name
    p.write_text(text)
    return p


def cube_scene(tmp_path: Path, shape_body: str) -> Path:
    return write(tmp_path, "cube.xml", f'<scene version="3.0.0"><shape type="cube">{shape_body}</shape>'
                 '<emitter type="point"><point name="position" x="0" y="5" z="0"/></emitter></scene>')


# ---------------------------------------------------------------------------------------------
# geometry


def test_cube_mesh_is_the_transformed_box(tmp_path):
    sc = load_scene(cube_scene(tmp_path, CUBE_TRANSFORM))
    (shape,) = sc.shapes
    m = _expected_matrix()
    lin = m[:3, :3]
    assert shape.kind == "mesh" and shape.filename is None
    assert shape.vertices.shape == (24, 3) and shape.faces.shape == (12, 3) and shape.uvs.shape == (24, 2)
    np.testing.assert_allclose(shape.to_world, m, atol=1e-12)

    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float) @ lin.T + m[:3, 3]
    # Every vertex is a corner of the transformed box and every corner is used by three faces.
    d = np.linalg.norm(shape.vertices[:, None] - corners[None], axis=2)
    assert np.all(d.min(axis=1) < 1e-12)
    assert np.bincount(d.argmin(axis=1), minlength=8).tolist() == [3] * 8

    area = 0.0
    normal_matrix = np.linalg.inv(lin).T
    seen = set()
    for f in range(6):
        tri = shape.faces[2 * f:2 * f + 2]
        quad = sorted(set(tri.ravel().tolist()))
        assert quad == list(range(4 * f, 4 * f + 4))  # each face has its own four vertices
        local = np.linalg.solve(lin, (shape.vertices[quad] - m[:3, 3]).T).T
        axis = int(np.flatnonzero(np.all(np.isclose(local, local[0]), axis=0))[0])
        side = float(np.sign(local[0, axis]))
        seen.add((axis, side))
        n_local = np.zeros(3)
        n_local[axis] = side
        n = normal_matrix @ n_local
        n /= np.linalg.norm(n)
        np.testing.assert_allclose(shape.normals[quad], np.tile(n, (4, 1)), atol=1e-12)  # flat, outward
        for t in tri:
            v0, v1, v2 = shape.vertices[t]
            c = np.cross(v1 - v0, v2 - v0)
            np.testing.assert_allclose(c / np.linalg.norm(c), n, atol=1e-12)  # wound outward
            area += 0.5 * np.linalg.norm(c)
        np.testing.assert_allclose(sorted(map(tuple, shape.uvs[quad])), [(0, 0), (0, 1), (1, 0), (1, 1)])
    assert len(seen) == 6
    e = [lin[:, i] * 2.0 for i in range(3)]
    expected_area = 2.0 * sum(np.linalg.norm(np.cross(e[i], e[j])) for i, j in ((0, 1), (1, 2), (0, 2)))
    assert area == pytest.approx(expected_area, rel=1e-12)


def test_cube_mesh_is_mitsubas(tmp_path):
    """Vertex for vertex, triangle for triangle: uvs and normal maps then land where Mitsuba's do."""
    mi = pytest.importorskip("mitsuba")
    mi.set_variant("scalar_rgb")
    path = cube_scene(tmp_path, CUBE_TRANSFORM + '<boolean name="flip_normals" value="true"/>')
    (shape,) = load_scene(path).shapes
    params = mi.traverse(mi.load_file(str(path)).shapes()[0])
    np.testing.assert_allclose(shape.vertices, np.array(params["vertex_positions"]).reshape(-1, 3), atol=1e-5)
    np.testing.assert_allclose(shape.normals, np.array(params["vertex_normals"]).reshape(-1, 3), atol=1e-5)
    np.testing.assert_allclose(shape.uvs, np.array(params["vertex_texcoords"]).reshape(-1, 2), atol=0)
    np.testing.assert_array_equal(shape.faces, np.array(params["faces"]).reshape(-1, 3))
    assert shape.flip_normals


def test_cube_errors_name_the_line(tmp_path):
    bad = cube_scene(tmp_path, '\n<transform name="to_world"><scale z="0"/></transform>')
    with pytest.raises(InputError, match=r"cube\.xml:2: <shape type='cube'>: to_world is singular"):
        load_scene(bad)
    extra = cube_scene(tmp_path, '\n\n<string name="filename" value="box.obj"/>')
    with pytest.raises(InputError, match=r"cube\.xml:3: .*filename"):
        load_scene(extra)
    unknown = write(tmp_path, "u.xml", '<scene version="3.0.0">\n<shape type="tetrahedron"/></scene>')
    with pytest.raises(InputError, match=r"u\.xml:2: .*tetrahedron.*cube"):
        load_scene(unknown)


# ---------------------------------------------------------------------------------------------
# renders against Mitsuba 3

W, H = 32, 24
HEADER = f"""<scene version="3.0.0">
    <default name="width" value="{W}"/>
    <default name="height" value="{H}"/>
    <default name="spp" value="16"/>
    <integrator type="path"><integer name="max_depth" value="6"/></integrator>
    <sensor type="perspective">
        <float name="fov" value="55"/>
        <transform name="to_world"><lookat origin="0.3, 1.6, 2.7" target="0, 0.9, 0" up="0, 1, 0"/></transform>
        <sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>
        <film type="hdrfilm">
            <integer name="width" value="$width"/><integer name="height" value="$height"/>
            <rfilter type="box"/>
        </film>
    </sensor>
"""
# The room is a cube turned inside out (one-sided diffuse walls are black from behind unless
# flip_normals turns them to face the inside); the light is a small emitting cube.
DIFFUSE_SCENE = HEADER + """
    <shape type="cube">
        <transform name="to_world"><scale x="2.5" y="1.5" z="3"/><translate y="1.5"/></transform>
        <boolean name="flip_normals" value="true"/>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.7, 0.6, 0.5"/></bsdf>
    </shape>
    <shape type="cube">
        <transform name="to_world"><scale value="0.4"/><rotate y="1" angle="30"/><translate x="-0.2" y="0.4"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.2, 0.5, 0.8"/></bsdf>
    </shape>
    <shape type="cube">
        <transform name="to_world"><scale x="0.6" y="0.05" z="0.6"/><translate y="2.8"/></transform>
        <emitter type="area"><rgb name="radiance" value="3, 2.75, 2.25"/></emitter>
    </shape>
</scene>
"""
# Glass and gold cubes on a diffuse floor before a wall, under a rectangle light and a dim
# environment: refraction and reflection on the cube's flat faces and across its edges. The wall
# hides the environment: a block that sees only the environment is constant in every run, and
# the two renderers' float32 roundings of it differ. Rotation axes are unit vectors (see CUBE_TRANSFORM).
SPECULAR_SCENE = HEADER + """
    <shape type="rectangle">
        <transform name="to_world"><scale value="3"/><rotate x="1" angle="-90"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.6"/></bsdf>
    </shape>
    <shape type="cube">
        <transform name="to_world"><scale value="0.35"/><rotate x="0.6" y="0.8" angle="25"/><translate x="-0.5" y="0.5"/></transform>
        <bsdf type="dielectric"><float name="int_ior" value="1.5"/></bsdf>
    </shape>
    <shape type="cube">
        <transform name="to_world"><scale value="0.3"/><rotate y="1" angle="40"/><translate x="0.6" y="0.3" z="-0.2"/></transform>
        <bsdf type="conductor"><string name="material" value="Au"/></bsdf>
    </shape>
    <shape type="rectangle">
        <transform name="to_world"><scale value="0.6"/><rotate x="1" angle="90"/><translate x="0.3" y="2.5" z="0.5"/></transform>
        <emitter type="area"><rgb name="radiance" value="8"/></emitter>
    </shape>
    <shape type="rectangle">
        <transform name="to_world"><scale value="3"/><translate y="2" z="-2"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.5"/></bsdf>
    </shape>
    <emitter type="constant"><rgb name="radiance" value="0.2"/></emitter>
</scene>
"""
RUNS = 8
SPP = 128


@pytest.mark.parametrize("name", ["diffuse", "specular"])
def test_cube_scenes_agree_with_mitsuba(name, tmp_path, cl_device):
    pytest.importorskip("mitsuba")
    from mitsuba_oracle import agreement, render_mitsuba

    from causticl.rendering.engine import render

    path = write(tmp_path, f"{name}.xml", DIFFUSE_SCENE if name == "diffuse" else SPECULAR_SCENE)
    scene = load_scene(path)
    t0 = time.perf_counter()
    ours = [render(scene, method="pt", spp=SPP, seed=500 + k, device=cl_device, progress=False).image.astype(np.float64) for k in range(RUNS)]
    t1 = time.perf_counter()
    theirs = [render_mitsuba(path, SPP, seed=k, width=str(W), height=str(H)) for k in range(RUNS)]
    t2 = time.perf_counter()
    a = agreement(ours, theirs, block=8)
    print(f"{name}: causticl {a['mean_a']:.5f} ({t1 - t0:.1f} s), Mitsuba {a['mean_b']:.5f} ({t2 - t1:.1f} s), "
          f"ratio {a['mean_a'] / a['mean_b']:.4f} (se of the difference {a['mean_se'] / a['mean_b']:.4f}), max |z| {a['max_abs_z']:.2f} < {a['threshold']:.2f}")
    assert a["mean_b"] > 0.02  # the scene is lit: a black image would agree trivially
    assert a["max_abs_z"] < a["threshold"], a
    assert abs(a["mean_a"] - a["mean_b"]) < 4.0 * a["mean_se"] + 1e-4, a
    assert abs(a["mean_a"] / a["mean_b"] - 1.0) < 0.02, a


# ---------------------------------------------------------------------------------------------
# the command line


def test_causticl_render_of_a_cube_scene(tmp_path):
    path = write(tmp_path, "diffuse.xml", DIFFUSE_SCENE)
    out = tmp_path / "cube.exr"
    env = {**os.environ, "PYTHONPATH": str(REPO / "hostpy")}
    proc = subprocess.run([sys.executable, "-m", "causticl.commands.cli", "render", str(path), "--spp", "4", "-o", str(out), "--quiet"],
                          capture_output=True, text=True, env=env, timeout=600)
    assert proc.returncode == 0, proc.stderr
    img = read_image(out)
    assert img.shape == (H, W, 3) and np.isfinite(img).all() and img.mean() > 0.0
