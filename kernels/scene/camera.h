// Perspective camera with filter importance sampling: each sample's film offset is drawn from
// the reconstruction filter, so every sample lands in exactly one pixel with weight 1. A pixel
// then has a single owner (no atomics, bitwise reproducible) and the expected image equals the
// filtered one.
#pragma once
#include "common/math.h"
#include "common/rng.h"
#include "common/structs.h"

// Mitsuba's Gaussian filter has radius 4 sigma; offsets beyond it are folded back by clamping
// (probability about 6e-5 per axis at sigma 0.5: far below the noise of any render).
#define GAUSSIAN_RADIUS_SIGMAS 4.0f

inline float2 filter_offset(int filter, float stddev, float4 u) {
    if (filter == FILTER_GAUSSIAN) {
        // Box-Muller: two Gaussian offsets from two uniforms; 1 - u keeps the log argument > 0.
        float r = stddev * m_sqrt(-2.0f * m_log(1.0f - u.x));
        float2 sc = m_sincos_2pi(u.y);
        float lim = GAUSSIAN_RADIUS_SIGMAS * stddev;
        return (float2)(m_clamp(r * sc.y, -lim, lim), m_clamp(r * sc.x, -lim, lim));
    }
    return (float2)(u.x - 0.5f, u.y - 0.5f);
}

#ifdef PIXEL_LOW_DISCREPANCY
// render.sampler "low-discrepancy": a pixel's film positions follow the 2D Kronecker sequence R2
// (Roberts 2018: steps 1/g and 1/g^2, g the plastic number) in the sample index, shifted by a
// random offset per pixel (a Cranley-Patterson rotation). Each position is still uniform over the
// pixel, so the image's expectation is unchanged, but a pixel's first N samples cover it evenly:
// an edge, or a highlight smaller than the pixel, is then found with an error nearer 1/N than
// 1/sqrt(N). In 32-bit fixed point the sequence is exact at any sample index.
#define R2_STEP_X 3242174889u  // round(2^32 / g)
#define R2_STEP_Y 2447445414u  // round(2^32 / g^2)
inline float2 pixel_position(uint pixel, uint sample, uint seed) {
    // A tuple that no Rng draw (stream, sample, dim, seed) forms: its dim would be 0x6a09e667.
    uint4 shift = rng_pcg4d((uint4)(pixel, seed, 0x6a09e667u, 0xbb67ae85u));
    return (float2)(rng_u01(sample * R2_STEP_X + shift.x), rng_u01(sample * R2_STEP_Y + shift.y));
}
#endif

// Primary ray through pixel (px, py) of the rendered window. `center` puts the sample at the
// pixel centre (the reuse method records the first sample of a pixel there).
inline void camera_ray(__global const CameraParams* cam, int px, int py, float4 u, bool center, vec3* o, vec3* d) {
    float2 off = center ? (float2)(0.0f, 0.0f) : filter_offset(cam->filter, cam->filter_stddev, u);
    float fx = ((float)(px + cam->crop_x) + 0.5f + off.x) / (float)cam->full_width;
    float fy = ((float)(py + cam->crop_y) + 0.5f + off.y) / (float)cam->full_height;
    vec3 dir = v3_from4(cam->forward) + v3_from4(cam->right) * (2.0f * fx - 1.0f) + v3_from4(cam->up) * (1.0f - 2.0f * fy);
    dir = v3_normalize(dir);
    // Mitsuba starts primary rays at the near plane, a distance near_clip along the view axis.
    float t_near = cam->near_clip / v3_dot(dir, v3_from4(cam->forward));
    *d = dir;
    *o = v3_from4(cam->origin) + dir * t_near;
}
