// Mitsuba 3's "thindielectric": a pane of relative IOR Material.eta.x so thin that the light it
// lets through leaves along the direction it came (a window modelled as one sheet). Two delta
// lobes: the pane's reflection, tinted by Material.color, and the straight-through transmission,
// tinted by Material.color2. Both faces are alike, so the pane is two-sided by nature.
//
// Radiance is not rescaled by eta^2 as at a dielectric interface: the light enters and leaves the
// glass again, and the two scalings cancel.
#pragma once

#include "bsdf/types.h"
#include "bsdf/fresnel.h"

#ifdef HAS_THINDIELECTRIC

// The pane's reflectance: the front face's R plus the light that enters, is reflected inside
// 1, 3, 5, ... times and leaves again by the front, R + T^2 R (1 + R^2 + R^4 + ...) with
// T = 1 - R, which sums to 2 R / (1 + R). Both faces see the light at the same angle, so one
// Fresnel term at |cos| serves either side, as in Mitsuba.
inline float thindielectric_reflectance(float cos_i, float eta) {
    float cos_t, eta_it, eta_ti;
    float r = fresnel_dielectric(m_abs(cos_i), eta, &cos_t, &eta_it, &eta_ti);
    return r * (2.0f / (1.0f + r));
}

// Picks reflection with probability R' and transmission with 1 - R', so that the lobes' weights
// are their tints alone (Mitsuba's sampling).
inline BSDFSample thindielectric_sample(const Material* mat, vec3 wi, float u_lobe) {
    BSDFSample bs = bsdf_no_sample();
    float r = thindielectric_reflectance(wi.z, mat->eta.x);
    // `<=` as in Mitsuba, so that the same u_lobe picks the same lobe; a lobe of probability 0 is
    // never picked (index-matched pane, u_lobe = 0).
    if (r > 0.0f && u_lobe <= r) {
        bs.wo = v3(-wi.x, -wi.y, wi.z);
        bs.weight = v3_from4(mat->color);
        bs.pdf = r;
        bs.flags = BSDF_REFLECTION | BSDF_DELTA;
    } else {
        bs.wo = -wi;
        bs.weight = v3_from4(mat->color2);
        bs.pdf = 1.0f - r;
        bs.flags = BSDF_TRANSMISSION | BSDF_DELTA;
    }
    bs.eta = 1.0f;
    return bs;
}

#endif
