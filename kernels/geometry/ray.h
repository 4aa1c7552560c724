// Origins of rays spawned at a surface point.
#pragma once
#include "common/math.h"

// Offset of a spawned ray's origin, relative to the largest coordinate of the point: 2^-20 is
// 8 to 16 float32 ulps of that coordinate, above the few-ulp error of a point computed by
// hit_position (barycentric interpolation, or projection onto the analytic surface), and small
// enough that a scene translated by 1e4 moves its origins by 1e-2 at most where float32 itself
// resolves only 1e-3. Being relative, it scales with the scene (1e-3 or 1e3 alike). A point at
// the exact world origin gets no offset: planar primitives rely on skip_prim there, curved ones on
// their re-hit epsilon (kernels/geometry/intersect.h).
#define RAY_OFFSET_REL 0x1p-20f

// p moved along the geometric normal ng (unit, either orientation) toward the side that the new
// direction d leaves into.
inline vec3 offset_ray_origin_rel(vec3 p, vec3 ng, vec3 d, float rel) {
    vec3 off = ng * (v3_max_abs(p) * rel);
    return v3_dot(d, ng) < 0.0f ? p - off : p + off;
}
inline vec3 offset_ray_origin(vec3 p, vec3 ng, vec3 d) { return offset_ray_origin_rel(p, ng, d, RAY_OFFSET_REL); }
