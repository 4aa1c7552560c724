// Test entry points for kernels/scene/bumpmap.h (tests/kernels/test_bumpmap.py): the bump-mapped
// frame at given differential geometry and the nested BSDF evaluated and sampled in it, as the
// path tracer does (integrator/path.h). One work-item per query; `n` bounds the rounded-up size.
#ifndef HAS_BUMPMAP
#error bumpmap_test.cl needs HAS_BUMPMAP
#endif
#include "common/math.h"
#include "common/structs.h"
#include "scene/texture.h"
#include "scene/bumpmap.h"
#include "bsdf/bsdf.h"

// geom: 8 per query, world space: ns, ng, dpdu, dpdv, (u, v, -, -), wi, wo, (u_lobe, u1, u2, -).
// out: 5 per query: the frame's n; (eval of wo, pdf); n0 (bump_frame's, local); the sample's
// world direction and its pdf; its weight (bump_weight applied) and flags.
__kernel void bump_query(__global const Material* mats, __global const TextureInfo* tex_infos, __global const float4* tex_texels, BSDFTables tables,
                         __global const int* mat_of, __global const float4* geom, __global float4* out, int n) {
    int i = get_global_id(0);
    if (i >= n) return;
    TextureData td;
    td.infos = tex_infos;
    td.texels = tex_texels;
    Material m = mats[mat_of[i]];
    __global const float4* g = geom + 8 * i;
    SurfaceHit sh;
    sh.ns = v3_from4(g[0]);
    sh.ng = v3_from4(g[1]);
    sh.dpdu = v3_from4(g[2]);
    sh.dpdv = v3_from4(g[3]);
    sh.uv = g[4].xy;
    vec3 wi_w = v3_from4(g[5]), wo_w = v3_from4(g[6]);
    float4 r = g[7];
    vec3 n0;
    Frame f = bump_frame(&td, &m, &sh, wi_w, &n0);
    vec3 wi = frame_to_local(f, wi_w), wo = frame_to_local(f, wo_w);
    vec3 base = v3_from4(m.color);
    vec3 fv = bsdf_eval(&m, tables, base, wi, wo) * bump_weight(&m, n0, wo);
    float pdf = bump_weight(&m, n0, wo) > 0.0f ? bsdf_pdf(&m, tables, wi, wo) : 0.0f;
    BSDFSample bs = bsdf_sample(&m, tables, base, wi, r.x, r.yz);
    bs.weight *= bump_weight(&m, n0, bs.wo);
    __global float4* o = out + 5 * i;
    o[0] = v4_from3(f.n, 0.0f);
    o[1] = v4_from3(fv, pdf);
    o[2] = v4_from3(n0, 0.0f);
    o[3] = v4_from3(frame_to_world(f, bs.wo), bs.pdf);
    o[4] = v4_from3(bs.weight, (float)bs.flags);
}

// query: (u, v, texture, -); out: the gradient of channel x.
__kernel void grad_query(__global const TextureInfo* tex_infos, __global const float4* tex_texels, __global const float4* query, __global float2* out, int n) {
    int i = get_global_id(0);
    if (i >= n) return;
    TextureData td;
    td.infos = tex_infos;
    td.texels = tex_texels;
    float4 q = query[i];
    out[i] = tex_grad_x(&td, (int)q.z, q.xy);
}
