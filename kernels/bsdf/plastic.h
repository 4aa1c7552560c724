// Mitsuba 3's "plastic": a smooth dielectric coating of relative IOR Material.eta.x over a
// Lambertian base of albedo `base` (the diffuse reflectance, texture already evaluated). Two
// lobes: the coating's delta reflection, Fresnel F_i times Material.color2, and the base seen
// through the coating, scaled by (1 - F_i)(1 - F_o) / eta^2 (each crossing transmits 1 - F and
// the radiance leaving a medium of higher index spreads over eta^2 more solid angle) and divided
// by 1 - fdr_int, the sum of the light the coating reflects back to the base again and again.
// Material.eta.y holds fdr_int (Fresnel's diffuse reflectance from inside), eta.z Mitsuba's
// specular sampling weight; both depend on the whole texture and are the host's to compute.
// One-sided; bsdf.h applies the two-sided rule.
#pragma once

#include "bsdf/types.h"
#include "bsdf/fresnel.h"

#ifdef HAS_PLASTIC

#include "bsdf/warp.h"

inline float plastic_fresnel(float cos_theta, float eta) {
    float cos_t, eta_it, eta_ti;
    return fresnel_dielectric(cos_theta, eta, &cos_t, &eta_it, &eta_ti);
}

// The base's albedo after the inter-reflections under the coating: divided by 1 - fdr_int, or
// with MAT_NONLINEAR by 1 - albedo fdr_int per channel, which darkens and saturates the colour
// as Mitsuba's `nonlinear` does.
inline vec3 plastic_albedo(const Material* mat, vec3 base) {
    float fdr = mat->eta.y;
    if (mat->flags & MAT_NONLINEAR) return (vec3)(base.x / (1.0f - base.x * fdr), base.y / (1.0f - base.y * fdr), base.z / (1.0f - base.z * fdr));
    return base * (1.0f / (1.0f - fdr));
}

// The two lobes' unnormalised selection weights at incidence F_i; their sum is 0 only where no
// lobe reflects anything (an index-matched coating over a black base).
inline void plastic_lobe_weights(const Material* mat, float f_i, float* w_spec, float* w_diff) {
    float s = mat->eta.z;
    *w_spec = f_i * s;
    *w_diff = (1.0f - f_i) * (1.0f - s);
}

inline BSDFSample plastic_sample(const Material* mat, vec3 base, vec3 wi, float u_lobe, float2 u) {
    BSDFSample bs = bsdf_no_sample();
    if (!(wi.z > 0.0f)) return bs;
    float eta = mat->eta.x;
    float f_i = plastic_fresnel(wi.z, eta);
    float w_spec, w_diff;
    plastic_lobe_weights(mat, f_i, &w_spec, &w_diff);
    if (!(w_spec + w_diff > 0.0f)) return bs;
    float prob_spec = w_spec / (w_spec + w_diff);
    // `<` as in Mitsuba, so that the same u_lobe picks the same lobe.
    if (u_lobe < prob_spec) {
        bs.wo = v3(-wi.x, -wi.y, wi.z);
        bs.weight = v3_from4(mat->color2) * (f_i / prob_spec);
        bs.pdf = prob_spec;
        bs.flags = BSDF_REFLECTION | BSDF_DELTA;
        return bs;
    }
    float prob_diff = 1.0f - prob_spec;
    vec3 wo = warp_cosine_hemisphere(u);
    float pdf = prob_diff * wo.z * INV_PI_F;
    if (!(pdf > 0.0f)) return bs;
    float f_o = plastic_fresnel(wo.z, eta);
    bs.wo = wo;
    bs.weight = plastic_albedo(mat, base) * ((1.0f - f_i) * (1.0f - f_o) / (eta * eta * prob_diff));
    bs.pdf = pdf;
    bs.flags = BSDF_REFLECTION | BSDF_DIFFUSE;
    return bs;
}

// The diffuse lobe only: the delta reflection has no density.
inline vec3 plastic_eval(const Material* mat, vec3 base, vec3 wi, vec3 wo) {
    if (!(wi.z > 0.0f && wo.z > 0.0f)) return v3s(0.0f);
    float eta = mat->eta.x;
    float f_i = plastic_fresnel(wi.z, eta), f_o = plastic_fresnel(wo.z, eta);
    return plastic_albedo(mat, base) * (wo.z * INV_PI_F * (1.0f - f_i) * (1.0f - f_o) / (eta * eta));
}

// The diffuse lobe's density, times the probability that sample picks it.
inline float plastic_pdf(const Material* mat, vec3 wi, vec3 wo) {
    if (!(wi.z > 0.0f && wo.z > 0.0f)) return 0.0f;
    float w_spec, w_diff;
    plastic_lobe_weights(mat, plastic_fresnel(wi.z, mat->eta.x), &w_spec, &w_diff);
    if (!(w_spec + w_diff > 0.0f)) return 0.0f;
    return wo.z * INV_PI_F * (w_diff / (w_spec + w_diff));
}

#endif
