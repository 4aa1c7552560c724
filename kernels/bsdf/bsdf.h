// The BSDF interface: one sample / eval / pdf for every material kind, dispatched on
// Material.kind, with Mitsuba 3's scalar_rgb semantics. Directions live in the local shading frame
// (z = shading normal), are unit length and point away from the surface; wi is the direction the
// path came from (camera side), wo the other one (Mitsuba's si.wi / wo).
//
// Feature switches from the host (HAS_DIFFUSE, HAS_CONDUCTOR, HAS_ROUGHCONDUCTOR, HAS_DIELECTRIC,
// HAS_ROUGHDIELECTRIC, HAS_PLASTIC, HAS_THINDIELECTRIC, HAS_ROUGHPLASTIC) decide which kinds are compiled
// in; any subset builds, and a kind left out dispatches to "no sample" / zero. `tables` holds the
// host's per-material tables (rough plastic's transmittance); without HAS_ROUGHPLASTIC it is 0.
#pragma once

#include "bsdf/types.h"

#include "bsdf/fresnel.h"
#include "bsdf/microfacet.h"
#include "bsdf/diffuse.h"
#include "bsdf/conductor.h"
#include "bsdf/dielectric.h"
#include "bsdf/plastic.h"
#include "bsdf/thindielectric.h"
#include "bsdf/roughplastic.h"

// Glass, smooth or thin: the delta surfaces that both reflect and refract, where a path picks
// one of two lobes.
inline bool bsdf_has_two_delta_lobes(const Material* m) {
#ifdef HAS_DIELECTRIC
    if (m->kind == MAT_DIELECTRIC) return true;
#endif
#ifdef HAS_THINDIELECTRIC
    if (m->kind == MAT_THINDIELECTRIC) return true;
#endif
    return false;
}

// Smooth conductors, dielectrics and thin dielectrics: only bsdf_sample sees them; eval and pdf
// are 0, and no light is sampled at them. Plastic's delta lobe sits beside a diffuse one, so
// plastic is not delta: eval and pdf give the diffuse lobe, and a sample of the delta lobe says
// so in its flags.
inline bool bsdf_is_delta(const Material* m) {
#ifdef HAS_CONDUCTOR
    if (m->kind == MAT_CONDUCTOR) return true;
#endif
    return bsdf_has_two_delta_lobes(m);
}

// Mitsuba's "twosided" around a reflecting BSDF: seen from below, the surface behaves as seen
// from above with both directions mirrored through the tangent plane. Without MAT_TWOSIDED a
// reflecting BSDF is black from below. Dielectrics, thin ones too, are two-sided by nature and
// ignore the flag.
inline bool bsdf_flip_side(const Material* m, vec3 wi) {
    return (m->flags & MAT_TWOSIDED) && wi.z < 0.0f && m->kind != MAT_DIELECTRIC && m->kind != MAT_ROUGHDIELECTRIC &&
           m->kind != MAT_THINDIELECTRIC;
}

inline BSDFSample bsdf_sample(const Material* m, BSDFTables tables, vec3 base_color, vec3 wi, float u_lobe, float2 u) {
    BSDFSample bs = bsdf_no_sample();
    bool flip = bsdf_flip_side(m, wi);
    vec3 wi_up = flip ? v3(wi.x, wi.y, -wi.z) : wi;
    switch (m->kind) {
#ifdef HAS_DIFFUSE
    case MAT_DIFFUSE:
        bs = diffuse_sample(base_color, wi_up, u);
        break;
#endif
#ifdef HAS_CONDUCTOR
    case MAT_CONDUCTOR:
        bs = conductor_sample(m, wi_up);
        break;
#endif
#ifdef HAS_ROUGHCONDUCTOR
    case MAT_ROUGHCONDUCTOR:
        bs = roughconductor_sample(m, wi_up, u);
        break;
#endif
#ifdef HAS_DIELECTRIC
    case MAT_DIELECTRIC:
        return dielectric_sample(m, wi, u_lobe);
#endif
#ifdef HAS_ROUGHDIELECTRIC
    case MAT_ROUGHDIELECTRIC:
        return roughdielectric_sample(m, wi, u_lobe, u);
#endif
#ifdef HAS_PLASTIC
    case MAT_PLASTIC:
        bs = plastic_sample(m, base_color, wi_up, u_lobe, u);
        break;
#endif
#ifdef HAS_THINDIELECTRIC
    case MAT_THINDIELECTRIC:
        return thindielectric_sample(m, wi, u_lobe);
#endif
#ifdef HAS_ROUGHPLASTIC
    case MAT_ROUGHPLASTIC:
        bs = roughplastic_sample(m, tables, base_color, wi_up, u_lobe, u);
        break;
#endif
    default:
        break;
    }
    if (flip) bs.wo.z = -bs.wo.z;
    return bs;
}

// f(wi, wo) |cos(wo)|; 0 for delta lobes.
inline vec3 bsdf_eval(const Material* m, BSDFTables tables, vec3 base_color, vec3 wi, vec3 wo) {
    if (bsdf_flip_side(m, wi)) {
        wi.z = -wi.z;
        wo.z = -wo.z;
    }
    switch (m->kind) {
#ifdef HAS_DIFFUSE
    case MAT_DIFFUSE:
        return diffuse_eval(base_color, wi, wo);
#endif
#ifdef HAS_ROUGHCONDUCTOR
    case MAT_ROUGHCONDUCTOR:
        return roughconductor_eval(m, wi, wo);
#endif
#ifdef HAS_ROUGHDIELECTRIC
    case MAT_ROUGHDIELECTRIC:
        return roughdielectric_eval(m, wi, wo);
#endif
#ifdef HAS_PLASTIC
    case MAT_PLASTIC:
        return plastic_eval(m, base_color, wi, wo);
#endif
#ifdef HAS_ROUGHPLASTIC
    case MAT_ROUGHPLASTIC:
        return roughplastic_eval(m, tables, base_color, wi, wo);
#endif
    default:
        return v3s(0.0f);
    }
}

// Solid-angle density of bsdf_sample's wo (all lobes together); 0 for delta lobes.
inline float bsdf_pdf(const Material* m, BSDFTables tables, vec3 wi, vec3 wo) {
    if (bsdf_flip_side(m, wi)) {
        wi.z = -wi.z;
        wo.z = -wo.z;
    }
    switch (m->kind) {
#ifdef HAS_DIFFUSE
    case MAT_DIFFUSE:
        return diffuse_pdf(wi, wo);
#endif
#ifdef HAS_ROUGHCONDUCTOR
    case MAT_ROUGHCONDUCTOR:
        return roughconductor_pdf(m, wi, wo);
#endif
#ifdef HAS_ROUGHDIELECTRIC
    case MAT_ROUGHDIELECTRIC:
        return roughdielectric_pdf(m, wi, wo);
#endif
#ifdef HAS_PLASTIC
    case MAT_PLASTIC:
        return plastic_pdf(m, wi, wo);
#endif
#ifdef HAS_ROUGHPLASTIC
    case MAT_ROUGHPLASTIC:
        return roughplastic_pdf(m, tables, wi, wo);
#endif
    default:
        return 0.0f;
    }
}
