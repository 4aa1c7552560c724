// Mitsuba 3's "roughplastic": a rough dielectric coating of relative IOR Material.eta.x (a
// microfacet interface, Beckmann or GGX, isotropic alpha) over a Lambertian base of albedo `base`.
// Two lobes, both with densities, so the BSDF is neither delta nor split between estimators:
// - the coating's glossy reflection, F D G / (4 cos_i) tinted by Material.color2;
// - the base seen through the coating, (base / (1 - R_int)) / (pi eta^2) times T(cos_i) T(cos_o),
//   where T is the light the rough interface lets through at that incidence (Mitsuba's external
//   transmittance) and R_int (Material.eta.y) the share of diffuse light the coating reflects back
//   onto the base, summed over the inter-reflections; MAT_NONLINEAR divides per channel by
//   1 - base R_int instead, as Mitsuba's `nonlinear` does.
// T is a table of MAT_TABLE_RES values on [0, 1] in cos, interpolated linearly; the host computes it
// and R_int from the interface's microfacet integrals (upload/microfacet_tables.py), and the
// specular sampling weight (Material.eta.z) from the texture's mean. Sampling picks the glossy
// lobe with probability (1 - T_i) s / ((1 - T_i) s + T_i (1 - s)), then weighs the direction by
// the whole BSDF over the mixture's density, as Mitsuba does. One-sided; bsdf.h applies the
// two-sided rule.
#pragma once

#include "bsdf/types.h"
#include "bsdf/fresnel.h"
#include "bsdf/microfacet.h"

#ifdef HAS_ROUGHPLASTIC

#include "bsdf/warp.h"

// The interface's transmittance at incidence cos_theta in (0, 1], by linear interpolation of the
// table (callers pass only positive cosines).
inline float roughplastic_transmittance(BSDFTables tables, const Material* mat, float cos_theta) {
    __global const float* t = tables + mat->table;
    float x = cos_theta * (float)(MAT_TABLE_RES - 1);
    int i = (int)x;
    if (i > MAT_TABLE_RES - 2) i = MAT_TABLE_RES - 2;  // cos = 1 interpolates the last interval
    float f = x - (float)i;
    return t[i] + f * (t[i + 1] - t[i]);
}

// Probability that sampling picks the glossy lobe, at incident transmittance t_i; 0 where
// the weights both vanish (a coating that lets nothing through over a black base: any choice is black).
inline float roughplastic_prob_glossy(const Material* mat, float t_i) {
    float s = mat->eta.z;
    float w_glossy = (1.0f - t_i) * s, w_diffuse = t_i * (1.0f - s);
    float sum = w_glossy + w_diffuse;
    return sum > 0.0f ? w_glossy / sum : 0.0f;
}

inline vec3 roughplastic_eval(const Material* mat, BSDFTables tables, vec3 base, vec3 wi, vec3 wo) {
    float cos_i = wi.z, cos_o = wo.z;
    if (!(cos_i > 0.0f && cos_o > 0.0f)) return v3s(0.0f);
    float eta = mat->eta.x;
    Microfacet d = mf_from_material(mat);
    vec3 h = v3_normalize(wi + wo);
    float cos_t, eta_it, eta_ti;
    float F = fresnel_dielectric(v3_dot(wi, h), eta, &cos_t, &eta_it, &eta_ti);
    vec3 glossy = v3_from4(mat->color2) * (F * mf_D(d, h) * mf_G(d, wi, wo, h) / (4.0f * cos_i));
    float r_int = mat->eta.y;
    vec3 albedo = (mat->flags & MAT_NONLINEAR)
                      ? (vec3)(base.x / (1.0f - base.x * r_int), base.y / (1.0f - base.y * r_int), base.z / (1.0f - base.z * r_int))
                      : base * (1.0f / (1.0f - r_int));
    float t_i = roughplastic_transmittance(tables, mat, cos_i), t_o = roughplastic_transmittance(tables, mat, cos_o);
    return glossy + albedo * (INV_PI_F * cos_o * t_i * t_o / (eta * eta));
}

// The mixture's density: each lobe's density times the probability that sampling picks it.
inline float roughplastic_pdf(const Material* mat, BSDFTables tables, vec3 wi, vec3 wo) {
    float cos_i = wi.z, cos_o = wo.z;
    if (!(cos_i > 0.0f && cos_o > 0.0f)) return 0.0f;
    float p_glossy = roughplastic_prob_glossy(mat, roughplastic_transmittance(tables, mat, cos_i));
    Microfacet d = mf_from_material(mat);
    vec3 h = v3_normalize(wi + wo);
    // The reflection's Jacobian is 1 / (4 wo.h); with visible normals wo.h = wi.h cancels.
    float glossy = d.visible ? mf_D(d, h) * mf_G1(d, wi, h) / (4.0f * cos_i) : mf_pdf(d, wi, h) / (4.0f * v3_dot(wo, h));
    return p_glossy * glossy + (1.0f - p_glossy) * cos_o * INV_PI_F;
}

inline BSDFSample roughplastic_sample(const Material* mat, BSDFTables tables, vec3 base, vec3 wi, float u_lobe, float2 u) {
    BSDFSample bs = bsdf_no_sample();
    if (!(wi.z > 0.0f)) return bs;
    float t_i = roughplastic_transmittance(tables, mat, wi.z);
    // `<` as in Mitsuba, so that the same u_lobe picks the same lobe. Both directions are drawn
    // and one selected: Intel's CPU compiler, vectorizing a branch around the microfacet sampler,
    // took one work-item's choice for all eight of its SIMD lanes.
    bool glossy = u_lobe < roughplastic_prob_glossy(mat, t_i);
    float pdf_m;
    vec3 m = mf_sample(mf_from_material(mat), wi, u, &pdf_m);
    vec3 wo = glossy ? m * (2.0f * v3_dot(wi, m)) - wi : warp_cosine_hemisphere(u);
    float pdf = roughplastic_pdf(mat, tables, wi, wo);
    if (!(pdf > 0.0f)) return bs;
    bs.wo = wo;
    bs.weight = roughplastic_eval(mat, tables, base, wi, wo) * (1.0f / pdf);
    bs.pdf = pdf;
    bs.flags = BSDF_REFLECTION | (glossy ? BSDF_GLOSSY : BSDF_DIFFUSE);
    return bs;
}

#endif
