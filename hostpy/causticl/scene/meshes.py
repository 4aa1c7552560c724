"""Triangle meshes from OBJ, PLY or GLB files (through trimesh), in world space, and Mitsuba 3's
built-in cube.

Files are read with process=False so vertex order, duplicated seam vertices and the file's
normals are kept (merging vertices would change which normals and uvs are interpolated). Normals
the file gives are kept; missing ones are computed area-weighted. Positions go through `to_world`,
normals through its inverse transpose, as Mitsuba does.
"""

from __future__ import annotations

import io
import json
import os
import urllib.parse
import warnings as _pywarnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from causticl.errors import InputError
from causticl.scene import transform as tf

MESH_SUFFIXES = (".obj", ".ply", ".glb", ".gltf")

# Twice a triangle's area over its longest edge squared (a shape measure independent of scale):
# below this the three corners are collinear or coincide up to float64 rounding and the triangle
# has no normal; such triangles are dropped (and counted).
DEGENERATE_AREA_RATIO = 1e-12
# Vertices or faces per mesh file beyond this are refused: 2^24 triangles already take gigabytes
# of host memory through loading, BVH building and the float32 upload. A PLY header is checked
# before trimesh reads it, since a few bytes of header can claim 10^9 elements.
MAX_MESH_ELEMENTS = 1 << 24
# A PLY header longer than this is not a header (the element and property lines of any real
# file take a few hundred bytes).
PLY_HEADER_MAX_BYTES = 1 << 16


@dataclass
class MeshData:
    vertices: np.ndarray  # (N, 3) float64, world space
    faces: np.ndarray  # (M, 3) int64
    normals: np.ndarray | None  # (N, 3) unit, world space; None with face_normals
    uvs: np.ndarray | None  # (N, 2)
    dropped_degenerate: int  # zero-area triangles removed
    normals_from_file: bool


def _check_ply_header(path: Path, label: str) -> None:
    """Refuses a PLY whose header claims more than MAX_MESH_ELEMENTS of anything; other header
    faults are left for trimesh to report."""
    try:
        with open(path, "rb") as f:
            head = f.read(PLY_HEADER_MAX_BYTES)
    except OSError as e:
        raise InputError(f"{label}: cannot read mesh file: {e.strerror or e}") from None
    end = head.find(b"end_header")
    if not head.startswith(b"ply"):
        return
    if end < 0:
        raise InputError(f"{label}: PLY header has no end_header within its first {PLY_HEADER_MAX_BYTES} bytes")
    for line in head[:end].decode("ascii", "replace").splitlines():
        parts = line.split()
        if len(parts) == 3 and parts[0] == "element":
            try:
                n = int(parts[2])
            except ValueError:
                raise InputError(f"{label}: PLY header: element '{parts[1]}' has the count '{parts[2]}', not an integer") from None
            if not 0 <= n <= MAX_MESH_ELEMENTS:
                raise InputError(f"{label}: PLY header claims {n} '{parts[1]}' elements, beyond the limit of {MAX_MESH_ELEMENTS} per mesh")


def _check_gltf_uris(path: Path, label: str) -> None:
    """A .gltf names its buffers and images by URI: each must be embedded (data:) or a file
    beside it, in its folder, links resolved."""
    try:
        doc = json.loads(path.read_text(encoding="utf-8", errors="replace"))
    except (OSError, ValueError):
        return  # not JSON: trimesh reports it
    if not isinstance(doc, dict):
        return
    base = os.path.realpath(path.parent)
    for kind in ("buffers", "images"):
        for item in doc.get(kind) or []:
            uri = item.get("uri") if isinstance(item, dict) else None
            if not isinstance(uri, str) or uri.startswith("data:"):
                continue
            real = os.path.realpath(os.path.join(base, urllib.parse.unquote(uri)))
            if "://" in uri or os.path.commonpath([base, real]) != base:
                raise InputError(f"{label}: its {kind[:-1]} '{uri}' lies outside the mesh's folder (a glTF's buffers and images must be embedded or beside it)")


def _read_trimesh(path: Path, label: str):
    import trimesh

    if path.suffix.lower() == ".ply":
        _check_ply_header(path, label)
    try:
        with _pywarnings.catch_warnings():
            _pywarnings.simplefilter("ignore")
            # OBJ and PLY: the renderer takes its materials from the scene, so the material and
            # image files a mesh names are never opened (nor decoded, nor size-bombed); their uvs
            # are kept. (glTF keeps its uvs only with its materials.)
            skip = {"skip_materials": True} if path.suffix.lower() in (".obj", ".ply") else {}
            if path.suffix.lower() == ".obj":
                # OBJ is text of no declared encoding: UTF-8, else Latin-1 (which decodes any
                # byte), so a comment or name in another encoding does not stop the load.
                data = path.read_bytes()
                try:
                    text = data.decode("utf-8")
                except UnicodeDecodeError:
                    text = data.decode("latin-1")
                loaded = trimesh.load(io.BytesIO(text.encode("utf-8")), file_type="obj", process=False, maintain_order=True, **skip)
            else:
                if path.suffix.lower() == ".gltf":
                    _check_gltf_uris(path, label)
                loaded = trimesh.load(str(path), process=False, maintain_order=True, **skip)
    except Exception as e:  # trimesh raises many types for malformed files
        detail = " ".join(str(e).split())  # messages stay one line
        raise InputError(f"{label}: cannot read mesh file: {type(e).__name__}: {detail}") from None
    parts = []
    if isinstance(loaded, trimesh.Scene):
        # A scene (GLB, or an OBJ with several objects): each geometry with its node transform.
        for node in loaded.graph.nodes_geometry:
            matrix, geom_name = loaded.graph[node]
            geom = loaded.geometry[geom_name]
            if isinstance(geom, trimesh.Trimesh):
                parts.append((geom, np.asarray(matrix, dtype=np.float64)))
    elif isinstance(loaded, trimesh.Trimesh):
        parts.append((loaded, np.eye(4)))
    else:
        raise InputError(f"{label}: the file holds no triangle mesh (found {type(loaded).__name__})")
    return parts


def _uv_of(geom) -> np.ndarray | None:
    uv = getattr(geom.visual, "uv", None)
    if uv is None:
        return None
    uv = np.asarray(uv, dtype=np.float64)
    if uv.shape != (len(geom.vertices), 2):
        return None
    return uv


def area_weighted_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Vertex normals as the sum of adjacent face normals weighted by face area, normalised.

    cross(e1, e2) already has length 2·area, so summing the raw cross products weights by area.
    Vertices no face uses get +z (they are never shaded).
    """
    v0, v1, v2 = (vertices[faces[:, i]] for i in range(3))
    fn = np.cross(v1 - v0, v2 - v0)
    acc = np.zeros_like(vertices)
    for i in range(3):
        np.add.at(acc, faces[:, i], fn)
    length = np.linalg.norm(acc, axis=1)
    unused = length == 0.0
    acc[unused] = (0.0, 0.0, 1.0)
    length[unused] = 1.0
    return acc / length[:, None]


def _gather(path: Path, label: str) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray | None]:
    """The file's geometries merged into one mesh in the file's space (each through its node
    transform): vertices, faces, and the normals and uvs when every geometry has them."""
    verts, faces, norms, uvs = [], [], [], []
    have_normals, have_uvs, offset = True, True, 0
    for geom, node_matrix in _read_trimesh(path, label):
        v = np.asarray(geom.vertices, dtype=np.float64)
        f = np.asarray(geom.faces, dtype=np.int64).reshape(-1, 3)
        for what, n in (("vertices", offset + len(v)), ("faces", sum(len(x) for x in faces) + len(f))):
            if n > MAX_MESH_ELEMENTS:
                raise InputError(f"{label}: {n} {what}, beyond the limit of {MAX_MESH_ELEMENTS} per mesh")
        bad = ~np.isfinite(v).all(axis=1)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise InputError(f"{label}: vertex {i + offset} is not finite ({v[i].tolist()}); {int(bad.sum())} such vertices")
        if f.size and (f.min() < 0 or f.max() >= len(v)):
            raise InputError(f"{label}: a face refers to a vertex index outside 0..{len(v) - 1}")
        # trimesh keeps normals that came from the file in its cache and computes them lazily
        # otherwise; the cache is the only place that tells the two apart.
        if "vertex_normals" in geom._cache:
            n = np.asarray(geom.vertex_normals, dtype=np.float64)
            norms.append(tf.transform_normal(node_matrix, n))
        else:
            have_normals = False
        uv = _uv_of(geom)
        if uv is None:
            have_uvs = False
        else:
            uvs.append(uv)
        verts.append(tf.transform_point(node_matrix, v))
        faces.append(f + offset)
        offset += len(v)

    if not verts or sum(len(f) for f in faces) == 0:
        raise InputError(f"{label}: the mesh has no faces")
    normals = np.concatenate(norms) if have_normals and norms else None
    uv_all = np.concatenate(uvs) if have_uvs and uvs else None
    return np.concatenate(verts), np.concatenate(faces), normals, uv_all


def _drop_degenerate(world_v: np.ndarray, faces: np.ndarray, label: str) -> tuple[np.ndarray, int]:
    """The faces without the zero-area ones (see DEGENERATE_AREA_RATIO), and how many went."""
    v0, v1, v2 = (world_v[faces[:, i]] for i in range(3))
    twice_area = np.linalg.norm(np.cross(v1 - v0, v2 - v0), axis=1)
    longest = np.max(np.stack([np.sum((v1 - v0) ** 2, 1), np.sum((v2 - v1) ** 2, 1), np.sum((v0 - v2) ** 2, 1)]), axis=0)
    degenerate = ~(twice_area > DEGENERATE_AREA_RATIO * longest)
    dropped = int(degenerate.sum())
    faces = faces[~degenerate]
    if len(faces) == 0:
        raise InputError(f"{label}: all {dropped} triangles have zero area")
    return faces, dropped


def load_mesh(
    path: Path | str,
    *,
    to_world: np.ndarray | None = None,
    face_normals: bool = False,
    flip_tex_coords: bool = False,
    label: str | None = None,
) -> MeshData:
    """Reads a mesh file into world space. `label` names the file in messages (the path as the
    scene wrote it). Raises InputError for a missing or unreadable file, non-finite data, no
    faces or out-of-range indices."""
    path = Path(path)
    label = label or str(path)
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise InputError(f"{label}: unsupported mesh format '{path.suffix}' (supported: {', '.join(MESH_SUFFIXES)})")
    if not path.is_file():
        raise InputError(f"{label}: mesh file not found (looked for {path})")
    m = np.eye(4) if to_world is None else np.asarray(to_world, dtype=np.float64)

    vertices, faces_all, normals, uv_all = _gather(path, label)
    if normals is not None:
        length = np.linalg.norm(normals, axis=1)
        bad = ~(np.isfinite(length) & (length > 0.0))
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise InputError(f"{label}: vertex normal {i} is zero or not finite ({normals[i].tolist()})")
    if uv_all is not None:
        if not np.isfinite(uv_all).all():
            raise InputError(f"{label}: texture coordinates are not finite")
        if flip_tex_coords:
            uv_all = uv_all.copy()
            uv_all[:, 1] = 1.0 - uv_all[:, 1]

    world_v = tf.transform_point(m, vertices)
    if not np.isfinite(world_v).all():
        raise InputError(f"{label}: vertices are not finite after the shape's to_world transform")
    faces_all, dropped = _drop_degenerate(world_v, faces_all, label)

    from_file = normals is not None
    if face_normals:
        world_n = None
    elif normals is not None:
        world_n = tf.transform_normal(m, normals)
    else:
        world_n = area_weighted_normals(world_v, faces_all)
    return MeshData(world_v, faces_all, world_n, uv_all, dropped, from_file)


# Mitsuba 3's cube (shapes/cube.cpp), corner for corner: textures, normal maps and the order of
# the triangles (which decides which triangle a hit on a face diagonal lands on) then match its
# renders. Each face has its own four corners, so its normals are flat and its uvs the unit square.
CUBE_FACE_CORNERS = np.array([
    [[1, -1, -1], [1, -1, 1], [-1, -1, 1], [-1, -1, -1]],  # -y
    [[1, 1, -1], [-1, 1, -1], [-1, 1, 1], [1, 1, 1]],  # +y
    [[1, -1, -1], [1, 1, -1], [1, 1, 1], [1, -1, 1]],  # +x
    [[1, -1, 1], [1, 1, 1], [-1, 1, 1], [-1, -1, 1]],  # +z
    [[-1, -1, 1], [-1, 1, 1], [-1, 1, -1], [-1, -1, -1]],  # -x
    [[1, 1, -1], [1, -1, -1], [-1, -1, -1], [-1, 1, -1]],  # -z
], dtype=np.float64)
CUBE_FACE_NORMALS = np.array([[0, -1, 0], [0, 1, 0], [1, 0, 0], [0, 0, 1], [-1, 0, 0], [0, 0, -1]], dtype=np.float64)
CUBE_CORNER_UVS = np.array([[0, 1], [1, 1], [1, 0], [0, 0]], dtype=np.float64)
CUBE_FACE_TRIANGLES = np.array([[0, 1, 2], [3, 0, 2]], dtype=np.int64)


def cube_mesh(to_world: np.ndarray, label: str = "cube") -> MeshData:
    """The box [-1, 1]^3 through `to_world` as 24 vertices and 12 triangles, normals through the
    inverse transpose (Mitsuba gives its cube vertex normals, so a mirroring transform shades as
    Mitsuba's does). Raises InputError, prefixed by `label`, for a transform without an inverse
    (no normals) or one that leaves vertices not finite."""
    m = np.asarray(to_world, dtype=np.float64)
    if abs(np.linalg.det(m[:3, :3])) == 0.0:
        raise InputError(f"{label}: to_world is singular (the cube's faces need an invertible transform for their normals)")
    vertices = tf.transform_point(m, CUBE_FACE_CORNERS.reshape(-1, 3))
    if not np.isfinite(vertices).all():
        raise InputError(f"{label}: vertices are not finite after the shape's to_world transform")
    normals = tf.transform_normal(m, np.repeat(CUBE_FACE_NORMALS, 4, axis=0))
    faces = (CUBE_FACE_TRIANGLES[None] + 4 * np.arange(6)[:, None, None]).reshape(-1, 3)
    # A transform that is invertible yet flattens the box to rounding leaves faces without area.
    faces, dropped = _drop_degenerate(vertices, faces, label)
    uvs = np.tile(CUBE_CORNER_UVS, (6, 1))
    return MeshData(vertices, faces, normals, uvs, dropped, True)
