// Microfacet normal distributions (Beckmann and GGX, anisotropic) with Mitsuba 3's conventions:
// D, Smith's separable shadowing-masking G1 / G, sampling of all normals (D cos) or of visible
// normals (Heitz and d'Eon 2014; Jakob's numerical inversion for Beckmann, Heitz 2018's
// hemisphere construction for GGX) and the matching densities. All vectors are in the local
// shading frame (z = macro-surface normal); sampling expects wi.z > 0.
#pragma once

#include "common/math.h"
#include "common/structs.h"

#if defined(HAS_MICROFACET) || defined(HAS_ROUGHCONDUCTOR) || defined(HAS_ROUGHDIELECTRIC) || defined(HAS_ROUGHPLASTIC)

#include "bsdf/warp.h"

// Mitsuba clamps roughness to this: alpha = 0 would make D a delta and every density infinite.
#define MF_MIN_ALPHA 1e-4f
// D * cos(theta_m) below this is treated as zero, as in Mitsuba, so that far tails and normals
// at the horizon cannot feed Inf / NaN (0 * Inf, 0 / 0) into the pdf and weights.
#define MF_D_CUTOFF 1e-20f
// Beckmann G1 rational approximation (Walter et al. 2007, < 0.35% relative error): beyond this
// value of a = 1 / (alpha tan theta) the masking is 1.
#define MF_BECKMANN_G1_A_MAX 1.6f
// The Beckmann visible-slope inversion works on [eps, 1 - eps]: erfinv and log diverge at the ends.
#define MF_BECKMANN_U_EPS 1e-6f
// Keeps the Newton iterate strictly inside erfinv's domain (-1, 1).
#define MF_ERF_DOMAIN_EPS 6e-8f
// Below this squared length the stretched incident direction is taken as the normal itself
// and its azimuth as 0 (Mitsuba uses 4 float epsilons on sin^2 theta).
#define MF_AZIMUTH_EPS2 4.8e-7f
#define MF_INV_SQRT_PI 0.56418958354775628695f

typedef struct {
    float alpha_u;  // roughness along the tangent s (x)
    float alpha_v;  // roughness along the bitangent t (y)
    int ggx;        // GGX / Trowbridge-Reitz if nonzero, else Beckmann
    int visible;    // sample visible normals (else D cos)
} Microfacet;

inline Microfacet mf_make(float alpha_u, float alpha_v, int ggx, int visible) {
    Microfacet d;
    d.alpha_u = m_max(alpha_u, MF_MIN_ALPHA);
    d.alpha_v = m_max(alpha_v, MF_MIN_ALPHA);
    d.ggx = ggx;
    d.visible = visible;
    return d;
}

inline Microfacet mf_from_material(const Material* mat) {
    return mf_make(mat->alpha_u, mat->alpha_v, (mat->flags & MAT_GGX) != 0, (mat->flags & MAT_SAMPLE_VISIBLE) != 0);
}

inline Microfacet mf_scaled(Microfacet d, float s) {
    d.alpha_u *= s;
    d.alpha_v *= s;
    return d;
}

// ---- error function and its inverse (erf is not inlined on PoCL; erfinv is not in OpenCL) ----

// Abramowitz and Stegun 7.1.26: absolute error below 1.5e-7, one exp.
inline float mf_erf(float x) {
    float ax = m_abs(x);
    float t = 1.0f / (1.0f + 0.3275911f * ax);
    float poly = t * (0.254829592f + t * (-0.284496736f + t * (1.421413741f + t * (-1.453152027f + t * 1.061405429f))));
    float r = 1.0f - poly * m_exp(-ax * ax);
    return m_copysign(r, x);
}

// Giles 2010, "Approximating the erfinv function" (single-precision variant), one log.
inline float mf_erfinv(float x) {
    float w = -m_log((1.0f - x) * (1.0f + x));
    float p;
    if (w < 5.0f) {
        w = w - 2.5f;
        p = 2.81022636e-08f;
        p = 3.43273939e-07f + p * w;
        p = -3.5233877e-06f + p * w;
        p = -4.39150654e-06f + p * w;
        p = 0.00021858087f + p * w;
        p = -0.00125372503f + p * w;
        p = -0.00417768164f + p * w;
        p = 0.246640727f + p * w;
        p = 1.50140941f + p * w;
    } else {
        w = m_sqrt(w) - 3.0f;
        p = -0.000200214257f;
        p = 0.000100950558f + p * w;
        p = 0.00134934322f + p * w;
        p = -0.00367342844f + p * w;
        p = 0.00573950773f + p * w;
        p = -0.0076224613f + p * w;
        p = 0.00943887047f + p * w;
        p = 1.00167406f + p * w;
        p = 2.83297682f + p * w;
    }
    return p * x;
}

// ---- distribution ----

inline float mf_D(Microfacet d, vec3 m) {
    float cos2 = m.z * m.z;
    float ex = m.x / d.alpha_u, ey = m.y / d.alpha_v;
    float D;
    if (d.ggx) {
        float t = ex * ex + ey * ey + cos2;
        D = 1.0f / (PI_F * d.alpha_u * d.alpha_v * t * t);
    } else {
        D = m_exp(-(ex * ex + ey * ey) / cos2) / (PI_F * d.alpha_u * d.alpha_v * cos2 * cos2);
    }
    return (D * m.z > MF_D_CUTOFF) ? D : 0.0f;
}

// Smith's masking of direction v by microfacets of normal m; 0 when v sees the back of m or m
// the back of the macro-surface from v's side.
inline float mf_G1(Microfacet d, vec3 v, vec3 m) {
    float xy2 = m_sqr(d.alpha_u * v.x) + m_sqr(d.alpha_v * v.y);
    float g;
    if (d.ggx) {
        float tan2 = xy2 / (v.z * v.z);
        g = 2.0f / (1.0f + m_sqrt(1.0f + tan2));
    } else {
        float a = m_abs(v.z) / m_sqrt(xy2);
        g = (a >= MF_BECKMANN_G1_A_MAX) ? 1.0f : (3.535f * a + 2.181f * a * a) / (1.0f + 2.276f * a + 2.577f * a * a);
    }
    if (xy2 == 0.0f) g = 1.0f;
    if (v3_dot(v, m) * v.z <= 0.0f) g = 0.0f;
    return g;
}

inline float mf_G(Microfacet d, vec3 wi, vec3 wo, vec3 m) { return mf_G1(d, wi, m) * mf_G1(d, wo, m); }

// Density (solid angle of m) of mf_sample's normals.
inline float mf_pdf(Microfacet d, vec3 wi, vec3 m) {
    float D = mf_D(d, m);
    if (d.visible) return D * mf_G1(d, wi, m) * m_abs(v3_dot(wi, m)) / wi.z;
    return D * m.z;
}

// ---- sampling ----

// Visible normal of the alpha = 1 Beckmann surface seen at cos_i, unnormalised, in the frame where
// the incident direction lies in the xz-plane (x > 0). The x slope is found by Newton iterations
// on its marginal CDF expressed in the erf domain, which stays smooth in u (Jakob 2014).
inline vec3 mf_beckmann_visible_11(float cos_i, float2 u) {
    float sin_i = m_safe_sqrt(1.0f - cos_i * cos_i);
    float tan_i = sin_i / cos_i;
    float cot_i = cos_i / sin_i;
    float maxval = mf_erf(cot_i);
    u.x = m_clamp(u.x, MF_BECKMANN_U_EPS, 1.0f - MF_BECKMANN_U_EPS);
    u.y = m_clamp(u.y, MF_BECKMANN_U_EPS, 1.0f - MF_BECKMANN_U_EPS);
    // Initial guess: the analytic inverse for theta_i = pi/2, the most nonlinear case.
    float x = maxval - (maxval + 1.0f) * mf_erf(m_sqrt(-m_log(u.x)));
    float c = MF_INV_SQRT_PI * tan_i;
    float target = u.x * (1.0f + maxval + c * m_exp(-cot_i * cot_i));
    for (int i = 0; i < 3; ++i) {
        float slope = mf_erfinv(x);
        float value = 1.0f + x + c * m_exp(-slope * slope) - target;
        float derivative = 1.0f - slope * tan_i;
        x = m_clamp(x - value / derivative, -1.0f + MF_ERF_DOMAIN_EPS, 1.0f - MF_ERF_DOMAIN_EPS);
    }
    return v3(-mf_erfinv(x), -mf_erfinv(2.0f * u.y - 1.0f), 1.0f);
}

// Visible normal of the alpha = 1 GGX surface (Heitz 2018: a point on the disk projected from
// the incident direction, lifted onto the hemisphere), same frame as above, unnormalised.
// The disk axes follow Mitsuba's orientation so that samples agree one to one.
inline vec3 mf_ggx_visible_11(float cos_i, float2 u) {
    float2 p = warp_disk_concentric(u);
    float s = 0.5f * (1.0f + cos_i);
    p.y = (1.0f - s) * m_safe_sqrt(1.0f - p.x * p.x) + s * p.y;
    float z = m_safe_sqrt(1.0f - p.x * p.x - p.y * p.y);
    float sin_i = m_safe_sqrt(1.0f - cos_i * cos_i);
    return v3(sin_i * z - cos_i * p.y, -p.x, sin_i * p.y + cos_i * z);
}

inline vec3 mf_sample_visible(Microfacet d, vec3 wi, float2 u, float* pdf) {
    // Stretch to the alpha = 1 configuration, sample there, rotate back and unstretch.
    vec3 ws = v3_normalize(v3(d.alpha_u * wi.x, d.alpha_v * wi.y, wi.z));
    float r2 = ws.x * ws.x + ws.y * ws.y;
    float cos_phi = 1.0f, sin_phi = 0.0f;
    if (r2 > MF_AZIMUTH_EPS2) {
        float inv_r = 1.0f / m_sqrt(r2);
        cos_phi = ws.x * inv_r;
        sin_phi = ws.y * inv_r;
    }
    vec3 n = d.ggx ? mf_ggx_visible_11(ws.z, u) : mf_beckmann_visible_11(ws.z, u);
    vec3 m = v3_normalize(v3(d.alpha_u * (cos_phi * n.x - sin_phi * n.y), d.alpha_v * (sin_phi * n.x + cos_phi * n.y), m_max(n.z, 0.0f)));
    *pdf = mf_D(d, m) * mf_G1(d, wi, m) * m_abs(v3_dot(wi, m)) / wi.z;
    return m;
}

// Normals distributed as D(m) cos(theta_m).
inline vec3 mf_sample_all(Microfacet d, float2 u, float* pdf) {
    // Azimuth: (cos, sin) proportional to (alpha_u cos 2 pi u, alpha_v sin 2 pi u), the exact
    // inverse of the anisotropic azimuthal CDF without the tan() of the textbook form.
    float2 sc = m_sincos_2pi(u.y);
    float px = d.alpha_u * sc.y, py = d.alpha_v * sc.x;
    float inv_len = 1.0f / m_sqrt(px * px + py * py);
    float cos_phi = px * inv_len, sin_phi = py * inv_len;
    float alpha2 = 1.0f / (m_sqr(cos_phi / d.alpha_u) + m_sqr(sin_phi / d.alpha_v));
    float cos_t, density;
    float norm = PI_F * d.alpha_u * d.alpha_v;
    if (d.ggx) {
        float tan2 = alpha2 * u.x / (1.0f - u.x);
        cos_t = 1.0f / m_sqrt(1.0f + tan2);
        float cos3 = m_max(cos_t * cos_t * cos_t, MF_D_CUTOFF);
        float q = 1.0f + tan2 / alpha2;
        density = 1.0f / (norm * cos3 * q * q);
    } else {
        cos_t = 1.0f / m_sqrt(1.0f - alpha2 * m_log(1.0f - u.x));
        float cos3 = m_max(cos_t * cos_t * cos_t, MF_D_CUTOFF);
        density = (1.0f - u.x) / (norm * cos3);
    }
    float sin_t = m_safe_sqrt(1.0f - cos_t * cos_t);
    *pdf = density;
    return v3(cos_phi * sin_t, sin_phi * sin_t, cos_t);
}

// A microfacet normal for incident direction wi (wi.z > 0) and its density mf_pdf(d, wi, m).
inline vec3 mf_sample(Microfacet d, vec3 wi, float2 u, float* pdf) {
    return d.visible ? mf_sample_visible(d, wi, u, pdf) : mf_sample_all(d, u, pdf);
}

#endif
