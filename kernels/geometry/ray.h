// Origins of rays spawned at a surface point.
#pragma once
#include "common/math.h"

// Offset of a ray's origin spawned on a triangle, relative to the largest coordinate of the
// point: 2^-20 is 8 to 16 float32 ulps of that coordinate, above the few-ulp error of a point
// computed by hit_position (barycentric interpolation), and small enough that a scene translated
// by 1e4 moves its origins by 1e-2 at most where float32 itself resolves only 1e-3. Being
// relative, it scales with the scene (1e-3 or 1e3 alike). A point at the exact world origin gets
// no offset: it relies on skip_prim there. Rays leaving analytic primitives are not offset at all
// (spawn_ray_origin).
#define RAY_OFFSET_REL 0x1p-20f

// p moved along the geometric normal ng (unit, either orientation) toward the side that the new
// direction d leaves into.
inline vec3 offset_ray_origin_rel(vec3 p, vec3 ng, vec3 d, float rel) {
    vec3 off = ng * (v3_max_abs(p) * rel);
    return v3_dot(d, ng) < 0.0f ? p - off : p + off;
}
inline vec3 offset_ray_origin(vec3 p, vec3 ng, vec3 d) { return offset_ray_origin_rel(p, ng, d, RAY_OFFSET_REL); }

// Origin of a ray leaving point p of primitive `prim` (ids below num_tris are triangles). Only a
// triangle's is offset: its neighbours are not skipped. The ray skips a planar analytic
// primitive, and a quadric's re-hit at t ~ 0 is rejected (quadric_tmin), so their rays leave from
// p itself: the offset would move them off their line by 8 to 16 ulps of the coordinates, which
// far from the origin moves shadow edges and mirror images by as much (gold-ring translated by
// 1e5: +0.7 % of the direct light at the ring's shadow edge, -1.5 % of the caustic seen in it).
inline vec3 spawn_ray_origin(int num_tris, int prim, vec3 p, vec3 ng, vec3 d, float rel) {
    return prim < num_tris ? offset_ray_origin_rel(p, ng, d, rel) : p;
}
