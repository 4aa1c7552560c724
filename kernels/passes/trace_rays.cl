// Batch ray queries for tests, benchmarks and the demo: one ray per work-item.
//
// out[i] = (t, u, v, as_float(prim)) for a closest hit, (INFINITY, 0, 0, as_float(-1)) for a
// miss; with any_hit set, t = 1 when the ray is occluded before tmax, else INFINITY.
#include "geometry/traverse.h"

inline float4 trace_one(const Geometry* g, float4 o4, float4 d4, float tmax, int skip_prim, int any_hit) {
    vec3 o = v3_from4(o4), d = v3_from4(d4);
    if (any_hit) {
        bool occluded = trace_any(g, o, d, tmax, skip_prim);
        return (float4)(occluded ? 1.0f : INF_F, 0.0f, 0.0f, as_float(occluded ? 0 : -1));
    }
    Hit h;
    if (trace_closest(g, o, d, tmax, skip_prim, &h)) return (float4)(h.t, h.u, h.v, as_float(h.prim));
    return (float4)(INF_F, 0.0f, 0.0f, as_float(-1));
}

__kernel void trace_rays(GEOMETRY_ARGS, __global const float4* origins, __global const float4* dirs,
                         __global float4* out, int n, int any_hit) {
    int gid = (int)get_global_id(0);
    if (gid >= n) return;
    GEOMETRY_INIT(g);
    out[gid] = trace_one(&g, origins[gid], dirs[gid], INF_F, -1, any_hit);
}

// The same with a per-ray tmax and skip_prim (the primitive the ray leaves, or -1).
__kernel void trace_rays_ext(GEOMETRY_ARGS, __global const float4* origins, __global const float4* dirs,
                             __global const float* tmax, __global const int* skip_prim, __global float4* out, int n,
                             int any_hit) {
    int gid = (int)get_global_id(0);
    if (gid >= n) return;
    GEOMETRY_INIT(g);
    out[gid] = trace_one(&g, origins[gid], dirs[gid], tmax[gid], skip_prim[gid], any_hit);
}

// Hit data the renderer derives from a hit: geometric normal and refined position, for rays
// given with their closest hit (t, u, v, prim) as trace_rays returned it.
__kernel void hit_surface(GEOMETRY_ARGS, __global const float4* origins, __global const float4* dirs,
                          __global const float4* hits, __global float4* normals, __global float4* positions, int n) {
    int gid = (int)get_global_id(0);
    if (gid >= n) return;
    GEOMETRY_INIT(g);
    float4 h4 = hits[gid];
    Hit h;
    h.t = h4.x;
    h.u = h4.y;
    h.v = h4.z;
    h.prim = as_int(h4.w);
    if (h.prim < 0) {
        normals[gid] = (float4)(0.0f);
        positions[gid] = (float4)(0.0f);
        return;
    }
    vec3 o = v3_from4(origins[gid]), d = v3_from4(dirs[gid]);
    normals[gid] = v4_from3(hit_geometric_normal(&g, &h, o, d), 0.0f);
    positions[gid] = v4_from3(hit_position(&g, &h, o, d), 0.0f);
}
