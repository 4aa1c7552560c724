"""Small scenes built twice, once as causticl scene models and once as the float64 reference's
shapes (tests/manifold_ref.py), so that the kernel's walk can be compared with the reference."""

from __future__ import annotations

import manifold_ref as ref
import numpy as np

from causticl.scene.ior import conductor_ior
from causticl.scene.model import Emitter, Material, NormalMap, Scene, Shape

AU_ETA, AU_K = (np.asarray(a, float) for a in conductor_ior("Au"))


def _frame(ax, ay):
    ax, ay = np.asarray(ax, float), np.asarray(ay, float)
    n = np.cross(ax, ay)
    return n / np.linalg.norm(n)


def rectangle(center, ax, ay, material: Material):
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = ax, ay, _frame(ax, ay), center
    return Shape(kind="rectangle", material=0, to_world=m, caster=True)


def build(shapes, materials, name="test"):
    """causticl Scene from model shapes (material indices already set) plus one point light."""
    sc = Scene(name=name)
    sc.materials = list(materials)
    sc.shapes = list(shapes)
    sc.emitters = [Emitter(kind="point", position=np.array([0.0, 50.0, 0.0]), intensity=np.ones(3), caustic=True)]
    sc.camera.width, sc.camera.height = 8, 8
    return sc


def conductor(twosided=False):
    return Material(kind="conductor", eta=AU_ETA.copy(), k=AU_K.copy(), twosided=twosided)


def dielectric(eta=1.5):
    return Material(kind="dielectric", int_ior=eta, ext_ior=1.0)


def mirror_plane():
    """A 4 x 4 gold mirror in the plane z = 0 (normal +z)."""
    c, ax, ay = np.zeros(3), np.array([2.0, 0, 0]), np.array([0, 2.0, 0])
    sc = build([rectangle(c, ax, ay, conductor())], [conductor()])
    return sc, [ref.Rectangle(c, ax, ay, ref.Conductor(AU_ETA, AU_K))]


def glass_plane(eta=1.5):
    c, ax, ay = np.zeros(3), np.array([3.0, 0, 0]), np.array([0, 3.0, 0])
    sc = build([rectangle(c, ax, ay, dielectric(eta))], [dielectric(eta)])
    return sc, [ref.Rectangle(c, ax, ay, ref.Dielectric(eta, 1.0))]


def sphere(material_kind="conductor", radius=1.5):
    rot = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # object axes as columns
    mat = conductor() if material_kind == "conductor" else dielectric()
    m = np.eye(4)
    m[:3, :3] = rot
    s = Shape(kind="sphere", center=np.array([0.2, -0.1, 0.3]), radius=radius, to_world=m, caster=True)
    r_mat = ref.Conductor(AU_ETA, AU_K) if material_kind == "conductor" else ref.Dielectric(1.5, 1.0)
    return build([s], [mat]), [ref.Sphere(s.center, radius, r_mat, axes=rot.T)]


def ring():
    """The ring of ring.xml: radius 10, height 4 along +y, seam as the file's transforms give."""
    from causticl.scene import transform as T

    m = T.compose([T.scale([10, 10, 4]), T.rotate([1, 0, 0], -90), T.rotate([0, 1, 0], 140)])
    p0 = m[:3, 3]
    axis = m[:3, 2]
    s = Shape(kind="cylinder", p0=p0, p1=p0 + axis, radius=10.0, to_world=m, caster=True)
    sc = build([s], [conductor(twosided=True)])
    return sc, [ref.Cylinder.from_to_world(m, ref.Conductor(AU_ETA, AU_K, twosided=True))]


def normalmapped_plane(slope_std=0.1, res=64, seed=3):
    from causticl.normalmaps.convert import normals_to_slopes
    from causticl.normalmaps.procedural import gaussian_normalmap

    normals = gaussian_normalmap(slope_std, 6.0, res, tileable=True, seed=seed)
    # The device stores float32 slopes: give the reference exactly those.
    slopes = normals_to_slopes(normals).astype(np.float32).astype(np.float64)
    c, ax, ay = np.zeros(3), np.array([2.0, 0, 0]), np.array([0, 2.0, 0])
    mat = conductor()
    mat.normalmap = NormalMap(data=normals, tiles=1.0)
    sc = build([rectangle(c, ax, ay, mat)], [mat])
    return sc, [ref.NormalMappedRectangle(c, ax, ay, ref.Conductor(AU_ETA, AU_K), slopes)]


def slab(eta=1.5, thickness=0.3):
    """Two parallel glass sheets: z = 0 (front, caster) and z = -thickness (back, bouncer)."""
    ax, ay = np.array([3.0, 0, 0]), np.array([0, 3.0, 0])
    front = rectangle(np.zeros(3), ax, ay, dielectric(eta))
    back = rectangle(np.array([0, 0, -thickness]), ax, ay, dielectric(eta))
    back.caster, back.bouncer = False, True
    sc = build([front, back], [dielectric(eta)])
    sc.sms.max_chain = 2
    rm = ref.Dielectric(eta, 1.0)
    return sc, [ref.Rectangle(np.zeros(3), ax, ay, rm), ref.Rectangle(np.array([0, 0, -thickness]), ax, ay, rm)]
