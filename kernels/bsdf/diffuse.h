// Lambertian reflection (Mitsuba's "diffuse"): f = albedo / pi on the upper hemisphere, sampled
// with the cosine-weighted hemisphere. One-sided; bsdf.h applies the two-sided rule.
#pragma once

#include "bsdf/types.h"

#ifdef HAS_DIFFUSE

#include "bsdf/warp.h"

inline BSDFSample diffuse_sample(vec3 albedo, vec3 wi, float2 u) {
    BSDFSample bs = bsdf_no_sample();
    if (!(wi.z > 0.0f)) return bs;
    vec3 wo = warp_cosine_hemisphere(u);
    float pdf = wo.z * INV_PI_F;
    if (!(pdf > 0.0f)) return bs;
    bs.wo = wo;
    bs.weight = albedo;
    bs.pdf = pdf;
    bs.flags = BSDF_REFLECTION | BSDF_DIFFUSE;
    return bs;
}

inline vec3 diffuse_eval(vec3 albedo, vec3 wi, vec3 wo) {
    if (!(wi.z > 0.0f && wo.z > 0.0f)) return v3s(0.0f);
    return albedo * (INV_PI_F * wo.z);
}

inline float diffuse_pdf(vec3 wi, vec3 wo) {
    if (!(wi.z > 0.0f && wo.z > 0.0f)) return 0.0f;
    return wo.z * INV_PI_F;
}

#endif
