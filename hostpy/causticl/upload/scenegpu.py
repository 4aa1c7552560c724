"""Scene model -> the arrays kernels read, and the generated kernel argument list for them.

SCENE_BUFFERS is the single list of scene buffers: it generates the C macros SCENE_ARGS and
SCENE_INIT (kernels/scene/scene.h includes them) and drives what the host allocates, so a buffer a
feature does not need is neither a kernel argument nor device memory.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pyopencl as cl

from causticl.errors import DeviceError, InputError
from causticl.opencl import structs
from causticl.opencl.constants import (
    FILTER_BOX,
    FILTER_GAUSSIAN,
    LIGHT_CAUSTIC,
    LIGHT_KIND,
    SHAPE_BOUNCER,
    SHAPE_CASTER,
    SHAPE_FLIP_NORMALS,
    SHAPE_HAS_NORMALS,
    SHAPE_HAS_UV,
    SHAPE_KIND,
    SHAPE_PERPENDICULAR_EDGES,
    SHAPE_RECEIVER,
)
from causticl.scene.infer import scene_diagonal, shape_area
from causticl.scene.model import Scene, Shape
from causticl.scene.roles import shape_is_caster, shape_is_receiver
from causticl.upload import bvh
from causticl.scene.envmap import ENVIRONMENT_KINDS
from causticl.upload.envmap import envmap_arrays, mean_radiance
from causticl.upload.features import FeatureSet
from causticl.upload.materials import bsdf_tables, material_array, texture_arrays
from causticl.upload.normalmaps import scene_normalmaps

# (C parameter type, argument name, field of SceneData it fills, the feature switch it needs: None
# for always, a name, or a tuple of names all needed)
SCENE_BUFFERS: list[tuple[str, str, str, str | tuple[str, ...] | None]] = [
    ("__global const ShapeInfo*", "shapes", "surf.shapes", None),
    ("__global const AnalyticPrim*", "analytic", "surf.analytic", None),
    ("__global const int4*", "tri_vidx", "surf.tri_vidx", "HAS_TRIANGLES"),
    ("__global const float4*", "vert_pos", "surf.vert_pos", "HAS_TRIANGLES"),
    ("__global const float4*", "vert_n", "surf.vert_n", "HAS_TRIANGLES"),
    ("__global const float2*", "vert_uv", "surf.vert_uv", "HAS_TRIANGLES"),
    ("__global const int*", "shape_tris", "shape_tris", "HAS_TRIANGLES"),
    ("__global const float*", "shape_tri_cdf", "shape_tri_cdf", "HAS_TRIANGLES"),
    ("__global const Material*", "materials", "materials", None),
    ("__global const float*", "bsdf_tables", "bsdf_tables", "HAS_ROUGHPLASTIC"),
    ("__global const TextureInfo*", "tex_infos", "tex.infos", "HAS_TEXTURES"),
    ("__global const float4*", "tex_texels", "tex.texels", "HAS_TEXTURES"),
    ("__global const NormalMapInfo*", "nm_infos", "nm_infos", "HAS_NORMALMAP"),
    ("__global const float4*", "nm_texels", "nm_texels", "HAS_NORMALMAP"),
    # slope moments feed only the two-stage walk's LEAN sampling (kernels/integrator/sms_core.h)
    ("__global const float4*", "nm_moments", "nm_moments", ("HAS_NORMALMAP", "SMS")),
    ("__global const Light*", "lights", "lights", None),
    ("__global const EnvMapInfo*", "env_info", "env.info", "HAS_ENVMAP"),
    ("__global const float4*", "env_texels", "env.texels", "HAS_ENVMAP"),
    ("__global const float*", "env_tables", "env.tables", "HAS_ENVMAP"),
    ("__global const CameraParams*", "camera", "cam", None),
    ("__global const SceneConsts*", "consts", "consts", None),
]

def buffer_needed(feat, features: FeatureSet) -> bool:
    """Whether a SCENE_BUFFERS row's switch (None, a name or a tuple of names) is on."""
    if feat is None:
        return True
    return all(features.has(f) for f in ((feat,) if isinstance(feat, str) else feat))


def scene_args_header(features: FeatureSet) -> str:
    rows = [r for r in SCENE_BUFFERS if buffer_needed(r[3], features)]
    params = ", ".join(f"{ctype} {name}" for ctype, name, _, _ in rows)
    init = " ".join(f"sc.{path} = {name};" for _, name, path, _ in rows)
    return (
        "#pragma once\n"
        f"#define SCENE_ARGS GEOMETRY_ARGS, {params}\n"
        "#define SCENE_INIT(sc) GEOMETRY_INIT(sc##_geometry); SceneData sc; sc.geom = sc##_geometry; "
        f"{init} sc.surf.num_triangles = sc.consts->num_triangles;\n"
    )


def _f4(v, w: float = 0.0) -> np.ndarray:
    a = np.asarray(v, dtype=np.float64).reshape(-1)
    return np.array([a[0], a[1], a[2], w], dtype=np.float32)


def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    n = np.linalg.norm(v)
    return v / n if n > 0 else v


def _orthonormal_axes(m: np.ndarray, z: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unit axes of a transform's rotation (Gram-Schmidt), optionally with z imposed."""
    z = _unit(m[:3, 2] if z is None else z)
    x = m[:3, 0] - z * np.dot(m[:3, 0], z)
    if np.linalg.norm(x) < 1e-12:
        x = np.cross([0.0, 1.0, 0.0] if abs(z[1]) < 0.9 else [1.0, 0.0, 0.0], z)
    x = _unit(x)
    return x, np.cross(z, x), z


def analytic_prim(s: Shape) -> np.ndarray:
    """AnalyticPrim record and the area of an analytic shape."""
    p = structs.zeros("AnalyticPrim", 1)[0]
    m = np.asarray(s.to_world, dtype=np.float64)
    p["kind"] = SHAPE_KIND[s.kind]
    if s.kind in ("rectangle", "disk"):
        c, ax, ay = m[:3, 3], m[:3, 0], m[:3, 1]
        minv = np.linalg.inv(m[:3, :3])
        n = _unit(minv.T @ np.array([0.0, 0.0, 1.0]))  # normals transform by the inverse transpose
        p["center"], p["ax"], p["ay"], p["az"] = _f4(c), _f4(ax, np.linalg.norm(ax)), _f4(ay, np.linalg.norm(ay)), _f4(n)
        p["inv_x"], p["inv_y"] = _f4(minv[0]), _f4(minv[1])
    elif s.kind == "sphere":
        ax, ay, az = _orthonormal_axes(m)
        p["center"] = _f4(s.center, s.radius)
        p["ax"], p["ay"], p["az"] = _f4(ax), _f4(ay), _f4(az)
    elif s.kind == "cylinder":
        axis = np.asarray(s.p1, float) - np.asarray(s.p0, float)
        length = float(np.linalg.norm(axis))
        ax, ay, az = _orthonormal_axes(m, axis)
        p["center"] = _f4(s.p0, s.radius)
        p["ax"], p["ay"] = _f4(ax), _f4(ay)
        p["az"] = _f4(az, length)
    return p


def analytic_area(s: Shape) -> float:
    m = np.asarray(s.to_world, dtype=np.float64)
    if s.kind == "rectangle":
        return 4.0 * float(np.linalg.norm(np.cross(m[:3, 0], m[:3, 1])))
    if s.kind == "disk":
        return math.pi * float(np.linalg.norm(np.cross(m[:3, 0], m[:3, 1])))
    if s.kind == "sphere":
        return 4.0 * math.pi * s.radius**2
    length = float(np.linalg.norm(np.asarray(s.p1, float) - np.asarray(s.p0, float)))
    return 2.0 * math.pi * s.radius * length


def analytic_bbox(s: Shape) -> tuple[np.ndarray, np.ndarray]:
    m = np.asarray(s.to_world, dtype=np.float64)
    if s.kind in ("rectangle", "disk"):
        corners = np.array([m[:3, 3] + sx * m[:3, 0] + sy * m[:3, 1] for sx in (-1, 1) for sy in (-1, 1)])
        return corners.min(0), corners.max(0)
    if s.kind == "sphere":
        c = np.asarray(s.center, float)
        return c - s.radius, c + s.radius
    p0, p1 = np.asarray(s.p0, float), np.asarray(s.p1, float)
    d = _unit(p1 - p0)
    ext = s.radius * np.sqrt(np.clip(1.0 - d * d, 0.0, 1.0))
    return np.minimum(p0, p1) - ext, np.maximum(p0, p1) + ext


@dataclass
class HostScene:
    """The scene's arrays on the host, in the order and layout the kernels expect."""

    arrays: dict[str, np.ndarray]
    triangles: np.ndarray  # (T, 3, 3) world positions, for the BVH
    analytic: np.ndarray  # AnalyticPrim records
    consts: np.ndarray
    scene_radius: float
    bbox: tuple[np.ndarray, np.ndarray]
    warnings: list[str] = field(default_factory=list)


def _camera_array(scene: Scene) -> np.ndarray:
    cam = scene.camera
    r = structs.zeros("CameraParams", 1)
    fw, fh = cam.width, cam.height
    aspect = fw / fh
    axis = cam.fov_axis
    if axis == "smaller":
        axis = "y" if fw > fh else "x"
    elif axis == "larger":
        axis = "x" if fw > fh else "y"
    t = math.tan(math.radians(cam.fov) * 0.5)
    if axis == "x":
        tx, ty = t, t / aspect
    elif axis == "y":
        tx, ty = t * aspect, t
    else:  # diagonal
        diag = math.hypot(fw, fh)
        tx, ty = t * fw / diag, t * fh / diag
    m = np.asarray(cam.to_world, dtype=np.float64)
    fwd = _unit(m[:3, 2])
    up = _unit(m[:3, 1])
    left = _unit(m[:3, 0])
    # Mitsuba's camera space has +x to the left of the image, so the image's right is -x.
    r["origin"] = _f4(m[:3, 3])
    r["forward"] = _f4(fwd)
    r["right"] = _f4(-left * tx)
    r["up"] = _f4(up * ty)
    r["full_width"], r["full_height"] = fw, fh
    cx, cy = cam.crop_offset if cam.crop_size else (0, 0)
    r["crop_x"], r["crop_y"] = cx, cy
    r["width"], r["height"] = scene.width, scene.height
    r["filter"] = FILTER_GAUSSIAN if cam.rfilter == "gaussian" else FILTER_BOX
    r["filter_stddev"] = cam.filter_stddev
    r["near_clip"], r["far_clip"] = cam.near_clip, cam.far_clip
    return r


def check_area_lights(scene: Scene) -> None:
    """A scene built or edited in Python (not loaded from a file, which the loader checks) whose
    area light names a shape that is not there would make the kernels read past the shape table."""
    for i, e in enumerate(scene.emitters):
        if e.kind == "area" and not (isinstance(e.shape, (int, np.integer)) and 0 <= e.shape < len(scene.shapes)):
            raise InputError(f"emitter {i}: area light attached to shape {e.shape}, but the scene has {len(scene.shapes)} shapes")


@dataclass
class _Geometry:
    """The shapes' geometry gathered for the buffers, in shape order."""

    tri_pos: list = field(default_factory=list)  # (T_s, 3, 3) world positions per mesh
    tri_idx: list = field(default_factory=list)  # (T_s, 4) vertex indices and shape
    vpos: list = field(default_factory=list)
    vn: list = field(default_factory=list)
    vuv: list = field(default_factory=list)
    shape_tris: list = field(default_factory=list)
    shape_cdf: list = field(default_factory=list)
    analytic: list = field(default_factory=list)  # AnalyticPrim records
    num_vertices: int = 0
    num_triangles: int = 0


# A rectangle whose edges meet within this cosine of a right angle is sampled by solid angle as a
# rectangle: a rotation's columns are perpendicular to ~1e-16, any shear a scene means is far larger.
RECT_PERPENDICULAR_COS = 1e-9


def rectangle_edges_perpendicular(s: Shape) -> bool:
    m = np.asarray(s.to_world, dtype=np.float64)
    ax, ay = m[:3, 0], m[:3, 1]
    return abs(float(np.dot(ax, ay))) <= RECT_PERPENDICULAR_COS * float(np.linalg.norm(ax) * np.linalg.norm(ay))


def _shape_flags(s: Shape, scene: Scene) -> int:
    flags = 0
    if s.kind == "rectangle" and rectangle_edges_perpendicular(s):
        flags |= SHAPE_PERPENDICULAR_EDGES
    if s.flip_normals:
        flags |= SHAPE_FLIP_NORMALS
    if shape_is_caster(s, scene):
        flags |= SHAPE_CASTER
    if shape_is_receiver(s, scene):
        flags |= SHAPE_RECEIVER
    if s.bouncer:
        flags |= SHAPE_BOUNCER
    return flags


def _add_mesh(geo: _Geometry, s: Shape, si: int, rec) -> tuple[int, np.ndarray, np.ndarray]:
    """Appends a mesh's triangles and vertices; fills its ShapeInfo's range and area. Returns its
    vertex-attribute flags and its box."""
    flags = 0
    v = np.asarray(s.vertices, dtype=np.float64)
    f = np.asarray(s.faces, dtype=np.int64)
    tris = v[f]
    geo.tri_pos.append(tris)
    idx = np.zeros((len(f), 4), np.int32)
    idx[:, :3] = f + geo.num_vertices
    idx[:, 3] = si
    geo.tri_idx.append(idx)
    geo.vpos.append(v)
    if s.normals is not None:
        flags |= SHAPE_HAS_NORMALS
        geo.vn.append(np.asarray(s.normals, dtype=np.float64))
    else:
        geo.vn.append(np.zeros_like(v))
    if s.uvs is not None:
        flags |= SHAPE_HAS_UV
        geo.vuv.append(np.asarray(s.uvs, dtype=np.float64))
    else:
        geo.vuv.append(np.zeros((len(v), 2)))
    areas = 0.5 * np.linalg.norm(np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]), axis=1)
    total = float(areas.sum())
    cdf = np.cumsum(areas) / total if total > 0 else np.linspace(1.0 / len(f), 1.0, len(f))
    cdf[-1] = 1.0
    # Each mesh's triangle list is its own triangles in order, so the list position is the id.
    rec["prim_begin"], rec["prim_count"] = geo.num_triangles, len(f)
    geo.shape_tris.append(np.arange(geo.num_triangles, geo.num_triangles + len(f), dtype=np.int32))
    geo.shape_cdf.append(cdf.astype(np.float32))
    rec["area"] = total
    geo.num_vertices += len(v)
    geo.num_triangles += len(f)
    return flags, v.min(0), v.max(0)


def _shape_array(scene: Scene) -> tuple[np.ndarray, _Geometry, np.ndarray, np.ndarray]:
    """ShapeInfo per shape, the geometry behind them and the scene box (lo, hi)."""
    shapes = structs.zeros("ShapeInfo", len(scene.shapes))
    geo = _Geometry()
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    light_of_shape = {e.shape: i for i, e in enumerate(scene.emitters) if e.kind == "area"}
    for si, s in enumerate(scene.shapes):
        rec = shapes[si]
        rec["kind"] = SHAPE_KIND[s.kind]
        rec["material"] = s.material
        rec["emitter"] = light_of_shape.get(si, -1)
        flags = _shape_flags(s, scene)
        if s.kind == "mesh":
            mesh_flags, b0, b1 = _add_mesh(geo, s, si, rec)
            flags |= mesh_flags
        else:
            rec["prim_begin"], rec["prim_count"] = len(geo.analytic), 1
            p = analytic_prim(s)
            p["shape"] = si
            geo.analytic.append(p)
            rec["area"] = analytic_area(s)
            b0, b1 = analytic_bbox(s)
        rec["flags"] = flags
        rec["inv_area"] = 1.0 / rec["area"] if rec["area"] > 0 else 0.0
        rec["bbox_min"], rec["bbox_max"] = _f4(b0), _f4(b1)
        lo, hi = np.minimum(lo, b0), np.maximum(hi, b1)
    return shapes, geo, lo, hi


def _triangle_arrays(geo: _Geometry) -> dict[str, np.ndarray]:
    # The switch without meshes (bench/specialization.py's everything-enabled program) gets
    # empty arrays: upload() turns them into one-element placeholders.
    def cat(parts, empty_shape, dtype):
        return np.concatenate(parts).astype(dtype) if parts else np.zeros(empty_shape, dtype)

    return {
        "tri_vidx": cat(geo.tri_idx, (0, 4), np.int32),
        "vert_pos": cat([np.c_[a, np.zeros(len(a))] for a in geo.vpos], (0, 4), np.float32),
        "vert_n": cat([np.c_[a, np.zeros(len(a))] for a in geo.vn], (0, 4), np.float32),
        "vert_uv": cat(geo.vuv, (0, 2), np.float32),
        "shape_tris": cat(geo.shape_tris, (0,), np.int32),
        "shape_tri_cdf": cat(geo.shape_cdf, (0,), np.float32),
    }


def emitter_power(scene: Scene, e) -> float:
    """Emitted power of an emitter (mean over the colour channels), the light-selection weight of
    next-event estimation: area lights pi L A (one-sided, cosine-weighted), point lights 4 pi I,
    spot lights I times the solid angle their profile weights (spot_solid_angle), and the lights without a shape over the scene's bounding disk (directional: pi R^2 E) or
    sphere (constant environment: 4 pi^2 R^2 L; an envmap: L its radiance averaged over the
    directions), as pbrt-v4's power light sampler does."""
    if e.kind == "area":
        return math.pi * float(np.mean(e.radiance)) * shape_area(scene.shapes[e.shape])
    if e.kind == "point":
        return 4.0 * math.pi * float(np.mean(e.intensity))
    if e.kind == "spot":
        return spot_solid_angle(e.cutoff_angle, e.beam_width) * float(np.mean(e.intensity))
    r = 0.5 * scene_diagonal(scene)
    if e.kind == "directional":
        return math.pi * r * r * float(np.mean(e.irradiance))
    radiance = mean_radiance(e) if e.kind == "envmap" else float(np.mean(e.radiance))
    return 4.0 * math.pi * math.pi * r * r * radiance


def spot_solid_angle(cutoff_deg: float, beam_deg: float) -> float:
    """The integral of a spot's profile over the sphere: 2 pi (1 - cos b) over the beam, plus the
    linear ramp from the beam width b to the cutoff c, which integrates to
    2 pi [1 - (sin c - sin b) / (c - b)] in all (2 pi (1 - cos c) as b reaches c)."""
    c, b = math.radians(cutoff_deg), math.radians(beam_deg)
    if c - b < 1e-6:
        return 2.0 * math.pi * (1.0 - math.cos(c))
    return 2.0 * math.pi * (1.0 - (math.sin(c) - math.sin(b)) / (c - b))


def spot_params(cutoff_deg: float, beam_deg: float) -> np.ndarray:
    """Light.spot: cos(cutoff), cos(beam width), cutoff in radians, 1 / (cutoff - beam width);
    a beam as wide as the cutoff has no ramp, and a large finite slope keeps 0 * slope finite."""
    c, b = math.radians(cutoff_deg), math.radians(beam_deg)
    slope = 1.0 / (c - b) if c - b > 1e-6 else 1e30
    return np.array([math.cos(c), math.cos(b), c, slope], dtype=np.float32)


def light_select_pdfs(scene: Scene) -> np.ndarray:
    """Selection probability of each emitter in next-event estimation: proportional to its power,
    or uniform where all powers are equal (or any is not positive and finite), so that those
    scenes keep their uniform choice bit for bit. The kernel walks these in order (a discrete CDF
    over the short emitter list)."""
    n = len(scene.emitters)
    if n == 0:
        return np.zeros(0)
    power = np.array([emitter_power(scene, e) for e in scene.emitters], dtype=np.float64)
    if not np.all(np.isfinite(power) & (power > 0.0)) or np.all(power == power[0]):
        return np.full(n, 1.0 / n)
    return power / power.sum()


def _light_array(scene: Scene) -> tuple[np.ndarray, int]:
    """Light per emitter, and the index of the environment light (-1 for none; at most one,
    checks.validate_scene). An envmap's radiance is its texels (upload/envmap.py)."""
    lights = structs.zeros("Light", len(scene.emitters))
    env = -1
    select = light_select_pdfs(scene)
    for i, e in enumerate(scene.emitters):
        r = lights[i]
        r["kind"] = LIGHT_KIND[e.kind]
        r["shape"] = -1 if e.shape is None else e.shape
        r["select_pdf"] = select[i]
        r["flags"] = LIGHT_CAUSTIC if e.caustic else 0
        if e.kind in ("area", "constant"):
            r["radiance"] = _f4(e.radiance)
        elif e.kind == "point":
            r["radiance"], r["position"] = _f4(e.intensity), _f4(e.position)
        elif e.kind == "spot":
            r["radiance"], r["position"], r["direction"] = _f4(e.intensity), _f4(e.position), _f4(_unit(e.direction))
            r["spot"] = spot_params(e.cutoff_angle, e.beam_width)
        elif e.kind == "directional":
            r["radiance"], r["direction"] = _f4(e.irradiance), _f4(_unit(e.direction))
        if e.kind in ENVIRONMENT_KINDS:
            env = i
    return lights, env


def _consts_array(
    scene: Scene, box: tuple[np.ndarray, np.ndarray], radius: float, num_triangles: int, num_analytic: int, env: int
) -> np.ndarray:
    consts = structs.zeros("SceneConsts", 1)
    c = consts[0]
    c["bbox_min"], c["bbox_max"] = _f4(box[0]), _f4(box[1])
    c["scene_radius"] = radius
    c["num_lights"] = len(scene.emitters)
    c["num_shapes"] = len(scene.shapes)
    c["num_triangles"] = num_triangles
    c["num_analytic"] = num_analytic
    c["env_light"] = env
    c["max_depth"] = scene.render.max_depth
    c["rr_depth"] = scene.render.rr_depth
    c["hide_emitters"] = int(bool(scene.render.hide_emitters))
    return consts


def host_scene(scene: Scene, features: FeatureSet, frame: int = 0, normalmap_cache: dict | None = None) -> HostScene:
    """Every array the kernels need, laid out for them; nothing for absent features."""
    check_area_lights(scene)
    shapes, geo, lo, hi = _shape_array(scene)
    for e in scene.emitters:
        if e.kind in ("point", "spot"):
            lo, hi = np.minimum(lo, e.position), np.maximum(hi, e.position)
    radius = 0.5 * float(np.linalg.norm(hi - lo)) if np.all(np.isfinite(lo)) else 1.0

    arrays: dict[str, np.ndarray] = {"shapes": shapes}
    n_analytic = len(geo.analytic)
    arrays["analytic"] = np.array(geo.analytic, dtype=structs.DTYPES["AnalyticPrim"]) if n_analytic else structs.zeros("AnalyticPrim", 1)
    triangles = np.concatenate(geo.tri_pos) if geo.tri_pos else np.zeros((0, 3, 3))
    if features.has("HAS_TRIANGLES"):
        arrays.update(_triangle_arrays(geo))
    textures = None
    if features.has("HAS_TEXTURES"):
        textures = texture_arrays(scene)
        arrays["tex_infos"], arrays["tex_texels"] = textures.infos, textures.texels
    nm_index: dict[int, int] = {}
    if features.has("HAS_NORMALMAP"):
        arrays["nm_infos"], arrays["nm_texels"], arrays["nm_moments"], nm_index = scene_normalmaps(scene, frame=frame, cache=normalmap_cache)
    table_index: dict[int, int] = {}
    if features.has("HAS_ROUGHPLASTIC"):
        arrays["bsdf_tables"], table_index = bsdf_tables(scene)
    arrays["materials"] = material_array(scene, textures, nm_index, table_index)
    arrays["lights"], env = _light_array(scene)
    if features.has("HAS_ENVMAP"):
        arrays.update(envmap_arrays(scene))
    arrays["camera"] = _camera_array(scene)
    consts = _consts_array(scene, (lo, hi), radius, len(triangles), n_analytic, env)
    arrays["consts"] = consts
    return HostScene(arrays, triangles, arrays["analytic"][:n_analytic], consts, radius, (lo, hi))


@dataclass
class DeviceScene:
    """The scene on one device: geometry buffers first (GEOMETRY_ARGS), then SCENE_BUFFERS."""

    host: HostScene
    geometry: object
    buffers: dict[str, cl.Buffer]
    args: list
    plan: list[tuple[str, int]]  # (buffer name, bytes): the memory plan

    @property
    def nbytes(self) -> int:
        return sum(b for _, b in self.plan)


def scene_buffer_plan(host: HostScene, features: FeatureSet) -> list[tuple[str, int]]:
    """The scene buffers' sizes, known before the BVH is built (one element for an empty one)."""
    plan = []
    for _, name, _, feat in SCENE_BUFFERS:
        if buffer_needed(feat, features):
            a = host.arrays[name]
            plan.append((name, int(max(a.nbytes, a.dtype.itemsize))))
    return plan


def memory_plan(host: HostScene, geometry, features: FeatureSet) -> list[tuple[str, int]]:
    plan = [("bvh", int(geometry.nbytes))]
    for _, name, _, feat in SCENE_BUFFERS:
        if buffer_needed(feat, features):
            plan.append((name, int(host.arrays[name].nbytes)))
    return plan


def device_memory_limits(device) -> tuple[int, int]:
    """(global memory, largest single allocation) of the device, in bytes."""
    return int(device.cl_device.global_mem_size), int(device.cl_device.max_mem_alloc_size)


def check_plan(plan: list[tuple[str, int]], device, extra: list[tuple[str, int]] = ()) -> None:
    """Refuses a render whose buffers cannot fit, before anything is allocated."""
    total = sum(b for _, b in plan) + sum(b for _, b in extra)
    limit_total, limit_alloc = device_memory_limits(device)
    for name, b in list(plan) + list(extra):
        if b > limit_alloc:
            raise DeviceError(
                f"buffer '{name}' needs {b} bytes, more than the device's max allocation of {limit_alloc} bytes ({device.name})"
            )
    if total > limit_total:
        raise DeviceError(f"the render needs {total} bytes of device memory, the device has {limit_total} ({device.name})")


def upload(host: HostScene, features: FeatureSet, ctx: cl.Context, device, geometry=None) -> DeviceScene:
    geometry = geometry or bvh.build(host.triangles, host.analytic)
    plan = memory_plan(host, geometry, features)
    check_plan(plan, device)
    mf = cl.mem_flags
    buffers: dict[str, cl.Buffer] = {}
    args: list = list(geometry.device_buffers(ctx))
    for _, name, _, feat in SCENE_BUFFERS:
        if buffer_needed(feat, features):
            a = np.ascontiguousarray(host.arrays[name])
            if a.nbytes == 0:
                a = np.zeros(1, dtype=a.dtype)
            buffers[name] = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=a)
            args.append(buffers[name])
    return DeviceScene(host, geometry, buffers, args, plan)
