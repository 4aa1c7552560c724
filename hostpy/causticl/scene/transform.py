"""4x4 affine transforms in float64 with Mitsuba 3's conventions.

A transform list is composed in Mitsuba's order: every later operation left-multiplies, so for
operations T_1 ... T_n listed in a file, to_world = T_n @ ... @ T_1 (the first listed is applied
first to an object-space point). Angles are in degrees. Points are column vectors.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np

# Below this length a direction (rotation axis, lookat view or up vector) has no usable direction.
DEGENERATE_LENGTH = 1e-12


def identity() -> np.ndarray:
    return np.eye(4)


def translate(v) -> np.ndarray:
    m = np.eye(4)
    m[:3, 3] = np.asarray(v, dtype=np.float64).reshape(3)
    return m


def scale(v) -> np.ndarray:
    s = np.asarray(v, dtype=np.float64).reshape(-1)
    if s.size == 1:
        s = np.repeat(s, 3)
    return np.diag([s[0], s[1], s[2], 1.0])


def rotate(axis, angle_deg: float, *, normalize: bool = True) -> np.ndarray:
    """Right-handed rotation by `angle_deg` about `axis`: c I + (1 - c) a a^T + s [a]_x.

    normalize=False uses the axis as given, as Mitsuba 3 does (its XML rotate does not normalise
    the axis, so a non-unit axis gives a matrix that also scales and shears)."""
    a = np.asarray(axis, dtype=np.float64).reshape(3)
    n = float(np.linalg.norm(a))
    if not n > DEGENERATE_LENGTH:
        raise ValueError("rotation axis has zero length")
    x, y, z = a / n if normalize else a
    th = math.radians(angle_deg)
    c, s = math.cos(th), math.sin(th)
    t = 1.0 - c
    m = np.eye(4)
    m[:3, :3] = [
        [x * x * t + c, x * y * t - z * s, x * z * t + y * s],
        [y * x * t + z * s, y * y * t + c, y * z * t - x * s],
        [z * x * t - y * s, z * y * t + x * s, z * z * t + c],
    ]
    return m


def lookat(origin, target, up) -> np.ndarray:
    """Camera-style frame at `origin` looking at `target`: columns (left, up', forward, origin).

    Mitsuba's lookat: forward = normalize(target - origin), left = normalize(up x forward),
    up' = forward x left, so a camera looks along local +z with local +y up and +x to the left.
    """
    o = np.asarray(origin, dtype=np.float64).reshape(3)
    d = np.asarray(target, dtype=np.float64).reshape(3) - o
    dn = float(np.linalg.norm(d))
    if not dn > DEGENERATE_LENGTH:
        raise ValueError("lookat: origin and target coincide")
    d /= dn
    left = np.cross(np.asarray(up, dtype=np.float64).reshape(3), d)
    ln = float(np.linalg.norm(left))
    if not ln > DEGENERATE_LENGTH:
        raise ValueError("lookat: up is parallel to the view direction (or zero)")
    left /= ln
    new_up = np.cross(d, left)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = left, new_up, d, o
    return m


def coordinate_system(n) -> tuple[np.ndarray, np.ndarray]:
    """Two unit tangents completing unit `n` to a right-handed frame, as Mitsuba's
    coordinate_system (the branch-free construction of Duff et al. 2017). Mitsuba builds the
    p0/p1 cylinder frame with it, so the cylinder's uv seam depends on this exact choice."""
    nx, ny, nz = (float(c) for c in n)
    sign = math.copysign(1.0, nz)
    a = -1.0 / (sign + nz)
    b = nx * ny * a
    s = np.array([1.0 + sign * nx * nx * a, sign * b, -sign * nx])
    t = np.array([b, sign + ny * ny * a, -ny])
    return s, t


def to_frame(n) -> np.ndarray:
    """Rotation taking local (x, y, z) to (s, t, n) with n's coordinate_system tangents."""
    n = np.asarray(n, dtype=np.float64).reshape(3)
    s, t = coordinate_system(n)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2] = s, t, n
    return m


def compose(ops: Iterable[np.ndarray]) -> np.ndarray:
    """Mitsuba order: the first operation is applied first, each later one left-multiplies."""
    m = np.eye(4)
    for op in ops:
        m = np.asarray(op, dtype=np.float64) @ m
    return m


def transform_point(m: np.ndarray, p) -> np.ndarray:
    p = np.asarray(p, dtype=np.float64)
    return p @ m[:3, :3].T + m[:3, 3]


def transform_vector(m: np.ndarray, v) -> np.ndarray:
    return np.asarray(v, dtype=np.float64) @ m[:3, :3].T


def normal_matrix(m: np.ndarray) -> np.ndarray:
    """Inverse transpose of the linear part: how normals transform."""
    return np.linalg.inv(m[:3, :3]).T


def transform_normal(m: np.ndarray, n) -> np.ndarray:
    """Normals through the inverse transpose, renormalised (rows of `n` are normals)."""
    out = np.asarray(n, dtype=np.float64) @ normal_matrix(m).T
    length = np.linalg.norm(out, axis=-1, keepdims=True)
    return out / np.where(length > 0.0, length, 1.0)


def is_affine(m: np.ndarray) -> bool:
    return bool(np.allclose(m[3], [0.0, 0.0, 0.0, 1.0], rtol=0.0, atol=1e-12))


def uv_transform_from_4x4(m: np.ndarray) -> np.ndarray:
    """Mitsuba's 2D texture transform from a `to_uv` 4x4: the upper-left 2x2 block and the
    translation column (Transform4f::extract), as a 2x3 matrix acting on (u, v, 1)."""
    return np.array([[m[0, 0], m[0, 1], m[0, 3]], [m[1, 0], m[1, 1], m[1, 3]]], dtype=np.float64)


def uv_transform_to_4x4(uv: np.ndarray) -> np.ndarray:
    m = np.eye(4)
    m[0, 0], m[0, 1], m[0, 3] = uv[0]
    m[1, 0], m[1, 1], m[1, 3] = uv[1]
    return m


# Relative tolerance for "uniform scale, no shear" checks on sphere and cylinder placements:
# far above float64 rounding of composed rotations, far below any intended anisotropy.
ISOTROPY_RTOL = 1e-6


def sphere_placement(to_world: np.ndarray, center, radius: float) -> tuple[np.ndarray, np.ndarray, float]:
    """Mitsuba 3's sphere: the unit sphere placed by to_world . translate(center) . scale(radius).
    Returns (unit-sphere-to-world, world centre, world radius). ValueError for a non-positive
    radius or a placement that is not a similarity (an ellipsoid)."""
    if not radius > 0:
        raise ValueError(f"radius {radius} must be positive")
    full = np.asarray(to_world, dtype=np.float64) @ translate(center) @ scale(radius)
    cols = full[:3, :3]
    lengths = np.linalg.norm(cols, axis=0)
    gram = cols.T @ cols
    scale2 = float(lengths.max()) ** 2
    if lengths.min() == 0 or np.abs(gram - np.diag([lengths.mean() ** 2] * 3)).max() > ISOTROPY_RTOL * scale2:
        raise ValueError("to_world scales the sphere non-uniformly or shears it (an ellipsoid is not supported)")
    return full, transform_point(full, np.zeros(3)), float(lengths.mean())


def cylinder_placement(to_world: np.ndarray, p0, p1, radius: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Mitsuba 3's cylinder: the unit cylinder (radius 1, z from 0 to 1) placed by
    to_world . translate(p0) . frame(p1 - p0) . scale(radius, radius, |p1 - p0|).
    Returns (unit-cylinder-to-world, world p0, world p1, world radius). ValueError for a
    non-positive radius, p0 == p1, or a non-circular or sheared placement."""
    if not radius > 0:
        raise ValueError(f"radius {radius} must be positive")
    p0 = np.asarray(p0, dtype=np.float64).reshape(3)
    d = np.asarray(p1, dtype=np.float64).reshape(3) - p0
    length = float(np.linalg.norm(d))
    if not length > 0:
        raise ValueError("p0 and p1 coincide")
    full = np.asarray(to_world, dtype=np.float64) @ translate(p0) @ to_frame(d / length) @ scale([radius, radius, length])
    cols = full[:3, :3]
    rx, ry = float(np.linalg.norm(cols[:, 0])), float(np.linalg.norm(cols[:, 1]))
    gram = cols.T @ cols
    off = gram - np.diag(np.diag(gram))
    if rx == 0 or abs(rx - ry) > ISOTROPY_RTOL * max(rx, ry) or np.abs(off).max() > ISOTROPY_RTOL * gram.max():
        raise ValueError("to_world makes the cross-section non-circular or shears the cylinder (not supported)")
    return full, transform_point(full, np.zeros(3)), transform_point(full, np.array([0.0, 0.0, 1.0])), rx


def translate_scene(scene, offset):
    """A copy of `scene` with every shape, emitter and the camera moved by `offset`."""
    import copy

    s = copy.deepcopy(scene)
    t = np.asarray(offset, dtype=np.float64).reshape(3)
    m = translate(t)
    for sh in s.shapes:
        sh.to_world = m @ sh.to_world
        sh.center = sh.center + t
        sh.p0 = sh.p0 + t
        sh.p1 = sh.p1 + t
        if sh.vertices is not None:
            sh.vertices = sh.vertices + t
    for e in s.emitters:
        e.position = e.position + t
    s.camera.to_world = m @ s.camera.to_world
    return s
