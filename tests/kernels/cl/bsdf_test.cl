// Test entry points for kernels/bsdf: thin wrappers that run one BSDF or microfacet function per
// work-item on host-supplied inputs. Built with every HAS_* material switch (tests/test_bsdf.py).
// The material comes in as a one-element buffer and is copied to private memory, as a renderer
// kernel would; for the diffuse kind its colour doubles as the textured base colour. `tables` is
// the BSDF table buffer (rough plastic's transmittance), one entry of 0 for the other kinds.
#include "bsdf/bsdf.h"
#include "common/rng.h"

inline void store_sample(BSDFSample bs, int i, __global float4* wo_pdf, __global float4* weight_eta, __global int* flags) {
    wo_pdf[i] = v4_from3(bs.wo, bs.pdf);
    weight_eta[i] = v4_from3(bs.weight, bs.eta);
    flags[i] = bs.flags;
}

// rnd[i] = (u_lobe, u.x, u.y, unused)
__kernel void bsdf_sample_given(__global const Material* mat, BSDFTables tables, __global const float4* wi, __global const float4* rnd,
                                __global float4* wo_pdf, __global float4* weight_eta, __global int* flags, int n) {
    int i = get_global_id(0);
    if (i >= n) return;
    Material m = mat[0];
    float4 r = rnd[i];
    BSDFSample bs = bsdf_sample(&m, tables, v3_from4(m.color), v3_from4(wi[i]), r.x, (float2)(r.y, r.z));
    store_sample(bs, i, wo_pdf, weight_eta, flags);
}

// One incident direction, n samples from the counter-based RNG (stream = sample index).
__kernel void bsdf_sample_rng(__global const Material* mat, BSDFTables tables, __global const float4* wi, uint seed,
                              __global float4* wo_pdf, __global float4* weight_eta, __global int* flags, int n) {
    int i = get_global_id(0);
    if (i >= n) return;
    Material m = mat[0];
    Rng rng = rng_make((uint)i, 0u, seed);
    float u_lobe = rng_next(&rng);
    float2 u = rng_next2(&rng);
    BSDFSample bs = bsdf_sample(&m, tables, v3_from4(m.color), v3_from4(wi[0]), u_lobe, u);
    store_sample(bs, i, wo_pdf, weight_eta, flags);
}

// out[i] = (eval, pdf); wi_stride 0 uses wi[0] for every item (pdf grids), 1 pairs wi[i] with wo[i].
__kernel void bsdf_eval_pdf(__global const Material* mat, BSDFTables tables, __global const float4* wi, __global const float4* wo,
                            __global float4* out, int wi_stride, int n) {
    int i = get_global_id(0);
    if (i >= n) return;
    Material m = mat[0];
    vec3 a = v3_from4(wi[i * wi_stride]), b = v3_from4(wo[i]);
    out[i] = v4_from3(bsdf_eval(&m, tables, v3_from4(m.color), a, b), bsdf_pdf(&m, tables, a, b));
}

__kernel void bsdf_is_delta_test(__global const Material* mat, __global int* out) {
    Material m = mat[0];
    out[0] = bsdf_is_delta(&m) ? 1 : 0;
}

__kernel void fresnel_conductor_test(__global const float* cos_i, __global const float4* eta, __global const float4* k,
                                     __global float4* out, int n) {
    int i = get_global_id(0);
    if (i >= n) return;
    out[i] = v4_from3(fresnel_conductor(cos_i[i], v3_from4(eta[i]), v3_from4(k[i])), 0.0f);
}

// in[i] = (cos_i, eta); out[i] = (F, cos_t, eta_it, eta_ti)
__kernel void fresnel_dielectric_test(__global const float2* in, __global float4* out, int n) {
    int i = get_global_id(0);
    if (i >= n) return;
    float cos_t, eta_it, eta_ti;
    float F = fresnel_dielectric(in[i].x, in[i].y, &cos_t, &eta_it, &eta_ti);
    out[i] = (float4)(F, cos_t, eta_it, eta_ti);
}

// params[0] = (alpha_u, alpha_v, ggx, visible); out[i] = (D(m), G1(wi, m), pdf(wi, m), G(wi, wo, m))
__kernel void mf_eval_test(__global const float4* params, __global const float4* wi, __global const float4* m, __global const float4* wo,
                           __global float4* out, int n) {
    int i = get_global_id(0);
    if (i >= n) return;
    float4 p = params[0];
    Microfacet d = mf_make(p.x, p.y, p.z != 0.0f, p.w != 0.0f);
    vec3 a = v3_from4(wi[i]), h = v3_from4(m[i]), b = v3_from4(wo[i]);
    out[i] = (float4)(mf_D(d, h), mf_G1(d, a, h), mf_pdf(d, a, h), mf_G(d, a, b, h));
}

// out[i] = (m, pdf) for wi[i] and u[i].xy
__kernel void mf_sample_test(__global const float4* params, __global const float4* wi, __global const float4* u, __global float4* out, int n) {
    int i = get_global_id(0);
    if (i >= n) return;
    float4 p = params[0];
    Microfacet d = mf_make(p.x, p.y, p.z != 0.0f, p.w != 0.0f);
    float pdf;
    vec3 m = mf_sample(d, v3_from4(wi[i]), (float2)(u[i].x, u[i].y), &pdf);
    out[i] = v4_from3(m, pdf);
}

// out[i] = (erf(x), erfinv(x))
__kernel void erf_test(__global const float* x, __global float2* out, int n) {
    int i = get_global_id(0);
    if (i >= n) return;
    out[i] = (float2)(mf_erf(x[i]), mf_erfinv(x[i]));
}
