// Test entry points for kernels/normalmap.h and kernels/geometry/frame.h (tests/test_normalmap.py).
// One work-item per query; the global size is rounded up to the work-group size, hence `n`.
#ifndef HAS_NORMALMAP
#error normalmap_test.cl needs HAS_NORMALMAP
#endif
#include "scene/normalmap.h"

// query: (u, v, smoothing, -); out: 2 per query: (slope, dslope_du), (dslope_dv, 0, 0).
__kernel void nm_slope_test(__global const NormalMapInfo* infos, __global const float4* texels, __global const int* maps, __global const float4* query, __global float4* out, int n) {
    int i = get_global_id(0);
    if (i >= n) return;
    float4 q = query[i];
    float2 du, dv;
    float2 s = nm_slope(infos, texels, maps[i], q.xy, q.z, &du, &dv);
    out[2 * i] = (float4)(s.x, s.y, du.x, du.y);
    out[2 * i + 1] = (float4)(dv.x, dv.y, 0.0f, 0.0f);
}

inline void store_frame(const NMFrame* f, __global float4* o) {
    o[0] = v4_from3(f->n, 0.0f);
    o[1] = v4_from3(f->s, 0.0f);
    o[2] = v4_from3(f->t, 0.0f);
    o[3] = v4_from3(f->dn_du, 0.0f);
    o[4] = v4_from3(f->dn_dv, 0.0f);
    o[5] = v4_from3(f->ds_du, 0.0f);
    o[6] = v4_from3(f->ds_dv, 0.0f);
    o[7] = v4_from3(f->dt_du, 0.0f);
    o[8] = v4_from3(f->dt_dv, 0.0f);
}

// geom: 7 per query: n, dpdu, dpdv, dndu, dndv, d2p_duu, d2p_duv; exact != 0 uses the _d2p
// variant; out: 9 per query in NMFrame order (n, s, t, dn_du, dn_dv, ds_du, ds_dv, dt_du, dt_dv).
__kernel void nm_frame_test(__global const NormalMapInfo* infos, __global const float4* texels, __global const int* maps, __global const float4* query, __global const float4* geom, int exact, __global float4* out, int n) {
    int i = get_global_id(0);
    if (i >= n) return;
    float4 q = query[i];
    __global const float4* g = geom + 7 * i;
    NMFrame f;
    if (exact)
        nm_frame_d2p(infos, texels, maps[i], q.xy, q.z, v3_from4(g[0]), v3_from4(g[1]), v3_from4(g[2]), v3_from4(g[3]), v3_from4(g[4]), v3_from4(g[5]), v3_from4(g[6]), &f);
    else
        nm_frame(infos, texels, maps[i], q.xy, q.z, v3_from4(g[0]), v3_from4(g[1]), v3_from4(g[2]), v3_from4(g[3]), v3_from4(g[4]), &f);
    store_frame(&f, out + 9 * i);
}

__kernel void base_frame_test(__global const float4* geom, int exact, __global float4* out, int n) {
    int i = get_global_id(0);
    if (i >= n) return;
    __global const float4* g = geom + 7 * i;
    NMFrame f;
    if (exact)
        base_frame_derivs_d2p(v3_from4(g[0]), v3_from4(g[1]), v3_from4(g[3]), v3_from4(g[4]), v3_from4(g[5]), v3_from4(g[6]), &f);
    else
        base_frame_derivs(v3_from4(g[0]), v3_from4(g[1]), v3_from4(g[3]), v3_from4(g[4]), &f);
    store_frame(&f, out + 9 * i);
}

// out: 2 per query: (mu, 0, 0), sigma = (sxx, sxy, syy, 0).
__kernel void nm_lean_test(__global const NormalMapInfo* infos, __global const float4* texels, __global const float4* moments, __global const int* maps, __global const float4* query, __global float4* out, int n) {
    int i = get_global_id(0);
    if (i >= n) return;
    float4 q = query[i];
    float2 mu;
    float4 sigma;
    nm_lean(infos, texels, moments, maps[i], q.xy, q.z, &mu, &sigma);
    out[2 * i] = (float4)(mu.x, mu.y, 0.0f, 0.0f);
    out[2 * i + 1] = sigma;
}
