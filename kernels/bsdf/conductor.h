// Conductors with a complex IOR (eta + i k per RGB channel, Material.eta / .k) times a specular
// reflectance (Material.color): the smooth mirror (Mitsuba's "conductor", a delta lobe) and the
// microfacet model (Mitsuba's "roughconductor"). One-sided; bsdf.h applies the two-sided rule.
#pragma once

#include "bsdf/types.h"
#include "bsdf/fresnel.h"
#include "bsdf/microfacet.h"

#ifdef HAS_CONDUCTOR
inline BSDFSample conductor_sample(const Material* mat, vec3 wi) {
    BSDFSample bs = bsdf_no_sample();
    if (!(wi.z > 0.0f)) return bs;
    bs.wo = v3(-wi.x, -wi.y, wi.z);
    bs.weight = v3_from4(mat->color) * fresnel_conductor(wi.z, v3_from4(mat->eta), v3_from4(mat->k));
    bs.pdf = 1.0f;
    bs.flags = BSDF_REFLECTION | BSDF_DELTA;
    return bs;
}
#endif

#ifdef HAS_ROUGHCONDUCTOR
inline BSDFSample roughconductor_sample(const Material* mat, vec3 wi, float2 u) {
    BSDFSample bs = bsdf_no_sample();
    float cos_i = wi.z;
    if (!(cos_i > 0.0f)) return bs;
    Microfacet d = mf_from_material(mat);
    float pdf_m;
    vec3 m = mf_sample(d, wi, u, &pdf_m);
    float wi_m = v3_dot(wi, m);
    vec3 wo = m * (2.0f * wi_m) - wi;
    if (!(pdf_m > 0.0f && wo.z > 0.0f)) return bs;
    // f cos / pdf: with visible normals D and G1(wi) cancel against the density.
    float g = d.visible ? mf_G1(d, wo, m) : mf_G(d, wi, wo, m) * wi_m / (cos_i * m.z);
    float pdf = pdf_m / (4.0f * v3_dot(wo, m));
    if (!(g > 0.0f && pdf > 0.0f)) return bs;
    bs.wo = wo;
    bs.weight = v3_from4(mat->color) * fresnel_conductor(wi_m, v3_from4(mat->eta), v3_from4(mat->k)) * g;
    bs.pdf = pdf;
    bs.flags = BSDF_REFLECTION | BSDF_GLOSSY;
    return bs;
}

inline vec3 roughconductor_eval(const Material* mat, vec3 wi, vec3 wo) {
    float cos_i = wi.z;
    if (!(cos_i > 0.0f && wo.z > 0.0f)) return v3s(0.0f);
    Microfacet d = mf_from_material(mat);
    vec3 h = v3_normalize(wi + wo);
    float D = mf_D(d, h);
    if (D == 0.0f) return v3s(0.0f);
    float value = D * mf_G(d, wi, wo, h) / (4.0f * cos_i);
    return v3_from4(mat->color) * fresnel_conductor(v3_dot(wi, h), v3_from4(mat->eta), v3_from4(mat->k)) * value;
}

inline float roughconductor_pdf(const Material* mat, vec3 wi, vec3 wo) {
    float cos_i = wi.z;
    if (!(cos_i > 0.0f && wo.z > 0.0f)) return 0.0f;
    vec3 h = v3_normalize(wi + wo);
    float wo_h = v3_dot(wo, h);
    if (!(v3_dot(wi, h) > 0.0f && wo_h > 0.0f)) return 0.0f;
    Microfacet d = mf_from_material(mat);
    // Visible normals: D G1(wi) |wi.h| / cos_i, times the reflection Jacobian 1 / (4 wo.h), wo.h = wi.h.
    if (d.visible) return mf_D(d, h) * mf_G1(d, wi, h) / (4.0f * cos_i);
    return mf_pdf(d, wi, h) / (4.0f * wo_h);
}
#endif
