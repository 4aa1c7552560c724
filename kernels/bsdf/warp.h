// Square-to-disk and square-to-hemisphere warps shared by the diffuse lobe and visible-normal
// sampling. They use Mitsuba 3's parameterisation (Shirley-Chiu concentric map, same quadrant
// orientation), so that the same random numbers give the same direction in both renderers;
// the tests compare samples one to one.
#pragma once

#include "common/math.h"

// Concentric map of [0, 1)^2 onto the unit disk: area-preserving and continuous, so nearby
// random numbers stay nearby (stratification survives the warp).
inline float2 warp_disk_concentric(float2 u) {
    float x = 2.0f * u.x - 1.0f;
    float y = 2.0f * u.y - 1.0f;
    bool steep = m_abs(x) < m_abs(y);
    float r = steep ? y : x;
    float rp = steep ? x : y;
    float phi = (r != 0.0f) ? 0.25f * PI_F * (rp / r) : 0.0f;
    if (steep) phi = 0.5f * PI_F - phi;
    float2 sc = m_sincos_pi(phi);
    return (float2)(r * sc.y, r * sc.x);
}

// Cosine-weighted direction on the upper hemisphere; its density is z / pi.
inline vec3 warp_cosine_hemisphere(float2 u) {
    float2 p = warp_disk_concentric(u);
    return v3(p.x, p.y, m_safe_sqrt(1.0f - p.x * p.x - p.y * p.y));
}
