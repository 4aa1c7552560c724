// Dielectric interfaces with relative IOR Material.eta.x = int_ior / ext_ior, specular
// reflectance Material.color and transmittance Material.color2: the smooth interface (Mitsuba's
// "dielectric", two delta lobes) and the microfacet model (Mitsuba's "roughdielectric"). Both are
// two-sided by nature: from inside (wi.z < 0) the interface is seen with 1 / eta.
//
// Transport convention: Mitsuba's radiance mode (paths start at the camera). A transmitted
// sample's weight carries eta_ti^2 = 1 / eta_it^2, eta_it being the IOR behind the interface over
// the IOR in front of it, both seen along the camera path: radiance reaching the camera from
// inside glass is divided by 2.25 (eta 1.5), and multiplied back where the path leaves it. The
// rough model's eval and pdf carry the same convention, so its weight is eval / pdf.
#pragma once

#include "bsdf/types.h"
#include "bsdf/fresnel.h"
#include "bsdf/microfacet.h"

#ifdef HAS_DIELECTRIC
inline BSDFSample dielectric_sample(const Material* mat, vec3 wi, float u_lobe) {
    BSDFSample bs = bsdf_no_sample();
    float cos_t, eta_it, eta_ti;
    float F = fresnel_dielectric(wi.z, mat->eta.x, &cos_t, &eta_it, &eta_ti);
    // `<=` as in Mitsuba, so that the same u_lobe picks the same lobe; a lobe of probability 0 is
    // never picked (index-matched interface, u_lobe = 0).
    if (F > 0.0f && u_lobe <= F) {
        bs.wo = v3(-wi.x, -wi.y, wi.z);
        bs.weight = v3_from4(mat->color);
        bs.pdf = F;
        bs.eta = 1.0f;
        bs.flags = BSDF_REFLECTION | BSDF_DELTA;
    } else {
        bs.wo = v3(-eta_ti * wi.x, -eta_ti * wi.y, cos_t);
        bs.weight = v3_from4(mat->color2) * (eta_ti * eta_ti);
        bs.pdf = 1.0f - F;
        bs.eta = eta_it;
        bs.flags = BSDF_TRANSMISSION | BSDF_DELTA;
    }
    return bs;
}
#endif

#ifdef HAS_ROUGHDIELECTRIC
// Walter et al.'s trick for sampling all normals: a slightly wider distribution lowers the
// sampling weights' variance. Visible-normal sampling does not need it (Mitsuba uses it likewise).
inline Microfacet roughdielectric_sampling_distribution(Microfacet d, float cos_i) {
    return d.visible ? d : mf_scaled(d, 1.2f - 0.2f * m_sqrt(m_abs(cos_i)));
}

inline BSDFSample roughdielectric_sample(const Material* mat, vec3 wi, float u_lobe, float2 u) {
    BSDFSample bs = bsdf_no_sample();
    float cos_i = wi.z;
    if (cos_i == 0.0f) return bs;
    Microfacet d = mf_from_material(mat);
    Microfacet ds = roughdielectric_sampling_distribution(d, cos_i);
    float side = m_copysign(1.0f, cos_i);
    float pdf_m;
    vec3 m = mf_sample(ds, wi * side, u, &pdf_m);
    float wi_m = v3_dot(wi, m);
    // A normal facing away from wi (possible when sampling all normals) is masked: no sample.
    if (!(pdf_m > 0.0f && wi_m * cos_i > 0.0f)) return bs;
    float cos_t, eta_it, eta_ti;
    float F = fresnel_dielectric(wi_m, mat->eta.x, &cos_t, &eta_it, &eta_ti);
    vec3 wo, tint;
    float lobe_p, dwh_dwo;
    if (F > 0.0f && u_lobe <= F) {
        wo = m * (2.0f * wi_m) - wi;
        if (!(wo.z * cos_i > 0.0f)) return bs;
        lobe_p = F;
        dwh_dwo = 1.0f / (4.0f * v3_dot(wo, m));
        tint = v3_from4(mat->color);
        bs.eta = 1.0f;
        bs.flags = BSDF_REFLECTION | BSDF_GLOSSY;
    } else {
        wo = m * (wi_m * eta_ti + cos_t) - wi * eta_ti;
        if (!(wo.z * cos_i < 0.0f)) return bs;
        lobe_p = 1.0f - F;
        float wo_m = v3_dot(wo, m);
        float denom = wi_m + eta_it * wo_m;
        dwh_dwo = eta_it * eta_it * wo_m / (denom * denom);
        tint = v3_from4(mat->color2) * (eta_ti * eta_ti);
        bs.eta = eta_it;
        bs.flags = BSDF_TRANSMISSION | BSDF_GLOSSY;
    }
    // f cos / pdf = D G |wi.m| / (|cos_i| pdf_m) for both lobes; with visible normals that is G1(wo).
    float g = d.visible ? mf_G1(d, wo, m) : mf_D(d, m) * mf_G(d, wi, wo, m) * m_abs(wi_m) / (m_abs(cos_i) * pdf_m);
    float pdf = pdf_m * lobe_p * m_abs(dwh_dwo);
    if (!(g > 0.0f && pdf > 0.0f)) {
        bs.eta = 1.0f;
        bs.flags = 0;
        return bs;
    }
    bs.wo = wo;
    bs.weight = tint * g;
    bs.pdf = pdf;
    return bs;
}

// The generalised half vector of (wi, wo), oriented to the macro-surface's upper side; eta is the
// relative IOR seen from wi's side. Returns false for the degenerate wi + eta wo = 0.
inline bool roughdielectric_half(vec3 wi, vec3 wo, bool reflect, float eta, vec3* m) {
    vec3 h = wi + wo * (reflect ? 1.0f : eta);
    float l2 = v3_len2(h);
    if (!(l2 > 0.0f)) return false;
    h = h * (m_copysign(1.0f, h.z) / m_sqrt(l2));
    *m = h;
    return true;
}

inline vec3 roughdielectric_eval(const Material* mat, vec3 wi, vec3 wo) {
    float cos_i = wi.z, cos_o = wo.z;
    if (cos_i == 0.0f) return v3s(0.0f);
    bool reflect = cos_i * cos_o > 0.0f;
    float eta = cos_i > 0.0f ? mat->eta.x : 1.0f / mat->eta.x;
    vec3 m;
    if (!roughdielectric_half(wi, wo, reflect, eta, &m)) return v3s(0.0f);
    Microfacet d = mf_from_material(mat);
    float D = mf_D(d, m);
    float G = mf_G(d, wi, wo, m);
    float wi_m = v3_dot(wi, m);
    float cos_t, eta_it, eta_ti;
    float F = fresnel_dielectric(wi_m, mat->eta.x, &cos_t, &eta_it, &eta_ti);
    if (reflect) return v3_from4(mat->color) * (F * D * G / (4.0f * m_abs(cos_i)));
    // Radiance mode: Walter's eta^2 (solid-angle compression) and Mitsuba's 1 / eta^2 cancel.
    float wo_m = v3_dot(wo, m);
    float denom = wi_m + eta * wo_m;
    float value = m_abs((1.0f - F) * D * G * wi_m * wo_m / (cos_i * denom * denom));
    return v3_from4(mat->color2) * value;
}

inline float roughdielectric_pdf(const Material* mat, vec3 wi, vec3 wo) {
    float cos_i = wi.z, cos_o = wo.z;
    if (cos_i == 0.0f) return 0.0f;
    bool reflect = cos_i * cos_o > 0.0f;
    float eta = cos_i > 0.0f ? mat->eta.x : 1.0f / mat->eta.x;
    vec3 m;
    if (!roughdielectric_half(wi, wo, reflect, eta, &m)) return 0.0f;
    float wi_m = v3_dot(wi, m), wo_m = v3_dot(wo, m);
    // The side tests G1 applies in eval and sample, so that pdf is zero exactly where they are.
    if (!(wi_m * cos_i > 0.0f && wo_m * cos_o > 0.0f)) return 0.0f;
    float dwh_dwo;
    if (reflect) {
        dwh_dwo = 1.0f / (4.0f * wo_m);
    } else {
        float denom = wi_m + eta * wo_m;
        dwh_dwo = eta * eta * wo_m / (denom * denom);
    }
    Microfacet ds = roughdielectric_sampling_distribution(mf_from_material(mat), cos_i);
    float prob = mf_pdf(ds, wi * m_copysign(1.0f, cos_i), m);
    float cos_t, eta_it, eta_ti;
    float F = fresnel_dielectric(wi_m, mat->eta.x, &cos_t, &eta_it, &eta_ti);
    prob *= reflect ? F : 1.0f - F;
    return prob * m_abs(dwh_dwo);
}
#endif
