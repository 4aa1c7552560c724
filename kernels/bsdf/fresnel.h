// Fresnel reflectance of smooth interfaces, unpolarized, with Mitsuba 3's conventions.
//
// Each half is compiled only for the material kinds that need it, so that a scene without
// metals carries no conductor code and one without glass or plastic no dielectric code.
#pragma once

#include "common/math.h"

#if defined(HAS_CONDUCTOR) || defined(HAS_ROUGHCONDUCTOR)
// Reflectance of a conductor with complex relative IOR eta + i k (per RGB channel), lit from
// outside (cos_i >= 0). Written with the real quantities a^2 + b^2 = |n^2 - sin^2| and
// a = Re(sqrt(n^2 - sin^2)), so no complex arithmetic is needed; eta = 0, k = 1 gives 1 (a
// perfect mirror, Mitsuba's material "none").
inline vec3 fresnel_conductor(float cos_i, vec3 eta, vec3 k) {
    float cos2 = cos_i * cos_i;
    float sin2 = 1.0f - cos2;
    float sin4 = sin2 * sin2;
    vec3 t = eta * eta - k * k - v3s(sin2);
    vec3 q = t * t + 4.0f * eta * eta * k * k;
    vec3 a2b2 = (vec3)(m_safe_sqrt(q.x), m_safe_sqrt(q.y), m_safe_sqrt(q.z));
    vec3 h = 0.5f * (a2b2 + t);
    vec3 a = (vec3)(m_safe_sqrt(h.x), m_safe_sqrt(h.y), m_safe_sqrt(h.z));
    vec3 s_num = a2b2 + v3s(cos2);
    vec3 s_cross = 2.0f * cos_i * a;
    vec3 r_s = (s_num - s_cross) / (s_num + s_cross);
    vec3 p_num = a2b2 * cos2 + v3s(sin4);
    vec3 p_cross = s_cross * sin2;
    vec3 r_p = r_s * (p_num - p_cross) / (p_num + p_cross);
    return 0.5f * (r_s + r_p);
}
#endif

#if defined(HAS_DIELECTRIC) || defined(HAS_ROUGHDIELECTRIC) || defined(HAS_PLASTIC) || defined(HAS_THINDIELECTRIC) || \
    defined(HAS_ROUGHPLASTIC)
// Reflectance of a dielectric interface with relative IOR eta = int / ext (Mitsuba's fresnel()).
// cos_i is signed: negative means the incident direction lies inside (below the normal), and the
// interface is then seen with 1 / eta. Outputs: cos_t the signed cosine of the refracted
// direction (opposite side to cos_i; 0 under total internal reflection, where F = 1), eta_it
// the relative IOR along the direction of travel and eta_ti = 1 / eta_it, which also scales the
// tangential components of the refracted direction. eta == 1 reflects nothing; cos_i == 0
// reflects everything.
inline float fresnel_dielectric(float cos_i, float eta, float* cos_t, float* eta_it, float* eta_ti) {
    bool outside = cos_i >= 0.0f;
    float inv_eta = 1.0f / eta;
    float e_it = outside ? eta : inv_eta;
    float e_ti = outside ? inv_eta : eta;
    float cos_t2 = 1.0f - (1.0f - cos_i * cos_i) * (e_ti * e_ti);
    float ci = m_abs(cos_i);
    float ct = m_safe_sqrt(cos_t2);
    float a_s = (ci - e_it * ct) / (ci + e_it * ct);
    float a_p = (ct - e_it * ci) / (ct + e_it * ci);
    float r = 0.5f * (a_s * a_s + a_p * a_p);
    if (eta == 1.0f)
        r = 0.0f;
    else if (ci == 0.0f)
        r = 1.0f;
    *cos_t = outside ? -ct : ct;
    *eta_it = e_it;
    *eta_ti = e_ti;
    return r;
}
#endif
