"""numpy twins of the structs in kernels/common/structs.h (and of any kernel file's shared struct).

Each struct is written once here as a field list; the dtype gets C's layout (float4 aligned to
16 bytes, the size rounded up to the largest alignment). `layout_probe_source` writes a kernel
that reports `offsetof` and `sizeof` for every field (tests/kernels/test_structs.py runs it), so
a drift between the two declarations is a test failure, not a silent corruption. The kinds and
flags stored in these structs are opencl/constants.py's.
"""

from __future__ import annotations

import numpy as np

# C type name -> (numpy base type, shape, alignment in bytes)
_CTYPES = {
    "float": (np.float32, (), 4),
    "int": (np.int32, (), 4),
    "uint": (np.uint32, (), 4),
    "float2": (np.float32, (2,), 8),
    "float4": (np.float32, (4,), 16),
    "int2": (np.int32, (2,), 8),
    "int4": (np.int32, (4,), 16),
    "uint4": (np.uint32, (4,), 16),
}


def c_dtype(fields: list[tuple[str, str]]) -> np.dtype:
    names, formats, offsets = [], [], []
    off, align_max = 0, 4
    for ctype, name in fields:
        base, shape, align = _CTYPES[ctype]
        off = (off + align - 1) // align * align
        names.append(name)
        formats.append((base, shape) if shape else base)
        offsets.append(off)
        off += np.dtype(base).itemsize * (int(np.prod(shape)) if shape else 1)
        align_max = max(align_max, align)
    size = (off + align_max - 1) // align_max * align_max
    return np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": size})


def _f4(*names: str) -> list[tuple[str, str]]:
    return [("float4", n) for n in names]


def _i(*names: str) -> list[tuple[str, str]]:
    return [("int", n) for n in names]


def _f(*names: str) -> list[tuple[str, str]]:
    return [("float", n) for n in names]


# name -> field list; the C declaration of each lives in the header named in HEADERS.
FIELDS: dict[str, list[tuple[str, str]]] = {
    "AnalyticPrim": _f4("center", "ax", "ay", "az", "inv_x", "inv_y") + _i("kind", "shape", "pad0", "pad1"),
    "ShapeInfo": _f4("bbox_min", "bbox_max")
    + _i("kind", "material", "emitter", "flags", "prim_begin", "prim_count")
    + _f("area", "inv_area"),
    "Material": _f4("color", "color2", "eta", "k")
    + _i("kind", "flags", "texture", "normalmap")
    + _f("alpha_u", "alpha_v")
    + _i("table")
    + _f("pad1"),
    "TextureInfo": _f4("color0", "color1", "uv_row0", "uv_row1")
    + _i("kind", "width", "height", "offset")
    + _f("tiles", "grout")
    + _i("nearest", "pad0"),
    "Light": _f4("radiance", "position", "direction", "spot") + _i("kind", "shape", "flags") + _f("select_pdf"),
    "EnvMapInfo": _f4("axis_x", "axis_y", "axis_z") + _i("width", "height", "pad0", "pad1"),
    "CameraParams": _f4("origin", "forward", "right", "up")
    + _i("full_width", "full_height", "crop_x", "crop_y", "width", "height", "filter")
    + _f("filter_stddev", "near_clip", "far_clip")
    + _i("pad0", "pad1"),
    "SceneConsts": _f4("bbox_min", "bbox_max")
    + _f("scene_radius")
    + _i("num_lights", "num_shapes", "num_triangles", "num_analytic", "env_light", "max_depth", "rr_depth", "hide_emitters")
    + _i("pad0", "pad1", "pad2"),
}

HEADERS: dict[str, str] = {name: "common/structs.h" for name in FIELDS}

DTYPES: dict[str, np.dtype] = {name: c_dtype(f) for name, f in FIELDS.items()}


def register(name: str, fields: list[tuple[str, str]], header: str) -> np.dtype:
    """Adds a struct declared in another kernel header (normal maps, sample records ...)."""
    FIELDS[name] = fields
    HEADERS[name] = header
    DTYPES[name] = c_dtype(fields)
    return DTYPES[name]


def zeros(name: str, n: int) -> np.ndarray:
    return np.zeros(max(n, 0), dtype=DTYPES[name])


def layout_probe_source(names: list[str]) -> tuple[str, list[tuple[str, str]]]:
    """A kernel writing sizeof and every offsetof of the named structs, in FIELDS order."""
    headers = sorted({HEADERS[n] for n in names})
    lines = [f'#include "{h}"' for h in headers]
    lines.append("__kernel void struct_layout(__global int* out) {")
    rows: list[tuple[str, str]] = []
    for n in names:
        lines.append(f"    out[{len(rows)}] = (int)sizeof({n});")
        rows.append((n, "sizeof"))
        for _, f in FIELDS[n]:
            lines.append(f"    out[{len(rows)}] = (int)__builtin_offsetof({n}, {f});")
            rows.append((n, f))
    lines.append("}")
    return "\n".join(lines) + "\n", rows
