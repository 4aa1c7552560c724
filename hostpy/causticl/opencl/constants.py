"""Integer constants the host shares with the kernels: kinds, flag bits and the BVH layout.

This module is the host's one definition of each. A name here is the name of the kernel's macro,
and HEADERS says which kernel file defines it; tests/kernels/test_structs.py compiles a kernel
that writes every one of them into a buffer and compares it with the value here, so that an edit
on one side only fails a test instead of mislabelling shapes or materials.
"""

from __future__ import annotations

# ---- kernels/common/structs.h: ShapeInfo.kind and AnalyticPrim.kind
SHAPE_MESH = 0
SHAPE_RECTANGLE = 1
SHAPE_DISK = 2
SHAPE_SPHERE = 3
SHAPE_CYLINDER = 4

# ShapeInfo.flags
SHAPE_FLIP_NORMALS = 1
SHAPE_CASTER = 2
SHAPE_RECEIVER = 4
SHAPE_BOUNCER = 8
SHAPE_HAS_NORMALS = 16
SHAPE_HAS_UV = 32
SHAPE_PERPENDICULAR_EDGES = 64

# Material.kind and Material.flags
MAT_DIFFUSE = 0
MAT_CONDUCTOR = 1
MAT_ROUGHCONDUCTOR = 2
MAT_DIELECTRIC = 3
MAT_ROUGHDIELECTRIC = 4
MAT_PLASTIC = 5
MAT_THINDIELECTRIC = 6
MAT_ROUGHPLASTIC = 7
MAT_TWOSIDED = 1
MAT_GGX = 2
MAT_SAMPLE_VISIBLE = 4
MAT_NONLINEAR = 8
MAT_BUMP_FLIP = 16
MAT_BUMP_SHADOWING = 32
MAT_BUMP_TWOSIDED = 64
# Entries of a rough plastic's external-transmittance table (Material.table, bsdf/roughplastic.h):
# Mitsuba 3's resolution, so that both interpolate the same nodes.
MAT_TABLE_RES = 64

# TextureInfo.kind
TEX_BITMAP = 0
TEX_CHECKER = 1
TEX_TILES = 2

# Light.kind and Light.flags
LIGHT_AREA = 0
LIGHT_POINT = 1
LIGHT_DIRECTIONAL = 2
LIGHT_CONSTANT = 3
LIGHT_SPOT = 4
LIGHT_ENVMAP = 5
LIGHT_CAUSTIC = 1

# CameraParams.filter
FILTER_BOX = 0
FILTER_GAUSSIAN = 1

# ---- kernels/bsdf/types.h: BSDFSample.flags
BSDF_REFLECTION = 1
BSDF_TRANSMISSION = 2
BSDF_DELTA = 4
BSDF_DIFFUSE = 8
BSDF_GLOSSY = 16

# ---- kernels/geometry/traverse.h: the 8-wide node and its child slots
BVH_WIDTH = 8
BVH_NODE_ROWS = 7  # lo_x hi_x lo_y hi_y lo_z hi_z, then the child row
BVH_CHILD_ROW = 6
BVH_STACK_SIZE = 192
BVH_LEAF_ANALYTIC = 1
BVH_LEAF_COUNT_SHIFT = 1
BVH_LEAF_COUNT_MASK = 7
BVH_LEAF_OFFSET_SHIFT = 4

# ---- kernels/geometry/intersect.h: triangle packets
TRI_PACKET = 4
TRI_PACKET_FLOAT4S = 10
TRI_PACKET_ID_ROW = 9

# ---- kernels/passes/bvh_build.cl: the split a build task reports
SPLIT_LEAF = 0

# Scene-model names -> kernel kinds.
SHAPE_KIND = {"mesh": SHAPE_MESH, "rectangle": SHAPE_RECTANGLE, "disk": SHAPE_DISK, "sphere": SHAPE_SPHERE, "cylinder": SHAPE_CYLINDER}
MAT_KIND = {
    "diffuse": MAT_DIFFUSE,
    "conductor": MAT_CONDUCTOR,
    "roughconductor": MAT_ROUGHCONDUCTOR,
    "dielectric": MAT_DIELECTRIC,
    "roughdielectric": MAT_ROUGHDIELECTRIC,
    "plastic": MAT_PLASTIC,
    "thindielectric": MAT_THINDIELECTRIC,
    "roughplastic": MAT_ROUGHPLASTIC,
}
LIGHT_KIND = {"area": LIGHT_AREA, "point": LIGHT_POINT, "directional": LIGHT_DIRECTIONAL, "constant": LIGHT_CONSTANT, "spot": LIGHT_SPOT,
              "envmap": LIGHT_ENVMAP}
TEX_KIND = {"bitmap": TEX_BITMAP, "checker": TEX_CHECKER, "tiles": TEX_TILES}


def _header_of(prefixes: tuple[str, ...], header: str) -> dict[str, str]:
    return {n: header for n in globals() if n.isupper() and n.startswith(prefixes) and isinstance(globals()[n], int)}


# Kernel macro -> the kernel file that defines it (PROBE_DEFINES switch on the conditional ones).
HEADERS: dict[str, str] = {
    **_header_of(("SHAPE_", "MAT_", "TEX_", "LIGHT_", "FILTER_"), "common/structs.h"),
    **_header_of(("BSDF_",), "bsdf/types.h"),
    **_header_of(("BVH_",), "geometry/traverse.h"),
    **_header_of(("TRI_",), "geometry/intersect.h"),
    **_header_of(("SPLIT_",), "passes/bvh_build.cl"),
}
PROBE_DEFINES = {"HAS_TRIANGLES": 1}  # TRI_PACKET* are defined with the triangle code only


def value(name: str) -> int:
    return globals()[name]


def probe_source(names: list[str], headers: dict[str, str] = HEADERS) -> str:
    """A kernel writing the value of each named kernel macro to out[i], in the order given;
    `headers` names the kernel file of each."""
    lines = [f'#include "{h}"' for h in sorted({headers[n] for n in names})]
    lines.append("__kernel void constants_probe(__global int* out) {")
    lines += [f"    out[{i}] = (int)({n});" for i, n in enumerate(names)]
    lines.append("}")
    return "\n".join(lines) + "\n"
