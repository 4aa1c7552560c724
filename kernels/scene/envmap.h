// Mitsuba 3's envmap emitter: a lat-long map of radiance at infinity, sampled by luminance.
//
// The model is Mitsuba's (emitters/envmap.cpp). A unit direction l in the map's frame (world
// directions turned by the inverse of to_world's rotation) has u = atan2(l.x, -l.z) / 2 pi,
// wrapped to [0, 1), and v = acos(l.y) / pi: v = 0 is the map's +y (the first row), u = 0 its -z
// and u = 1/4 its +x. The radiance is the bilinear interpolation of the texels, texel (x, y)
// centred at u = (x + 1/2) / W, periodic in u, and at v = y / (H - 1): the first and last rows
// lie on the poles, and v is clamped between them.
//
// Sampling (tables built once on the host, upload/envmap.py): the bilinear patches between four
// texel centres are the cells, W to a band and H - 1 bands. A cell is chosen with probability
// proportional to its mean corner luminance times its solid angle (the sin(theta) Jacobian,
// integrated over its band), then a direction uniformly in solid angle within it (u uniform,
// cos(theta) uniform between the band's edges). The density is constant over a cell, without a
// 1 / sin(theta) pole, and it is positive wherever the radiance is (a cell is black only if its
// four corners are).
#pragma once
#include "common/math.h"
#include "common/structs.h"

#ifdef HAS_ENVMAP
typedef struct {
    __global const EnvMapInfo* info;
    __global const float4* texels;  // W x H, row-major, radiance times scale
    // For the H - 1 bands: cos(theta) at the band's top edge, then its height in cos(theta)
    // (from float64: near a pole the difference of two float cosines would vanish); the
    // marginal CDF over the bands (H values, 0 first and exactly 1 last); each band's CDF over
    // its W cells (W + 1 values).
    __global const float* tables;
} EnvMapData;

// The largest float below 1: a rescaled remainder must stay in [0, 1).
#define ENVMAP_ONE_MINUS_EPS 0x1.fffffep-1f

inline vec3 envmap_to_local(__global const EnvMapInfo* e, vec3 d) {
    return (vec3)(v3_dot(d, v3_from4(e->axis_x)), v3_dot(d, v3_from4(e->axis_y)), v3_dot(d, v3_from4(e->axis_z)));
}

inline vec3 envmap_to_world(__global const EnvMapInfo* e, vec3 l) {
    return v3_from4(e->axis_x) * l.x + v3_from4(e->axis_y) * l.y + v3_from4(e->axis_z) * l.z;
}

// The cell (column i, band j) holding map position (u, v) and the bilinear weights within it:
// the cell between texel columns i and i + 1 (mod W) and rows j and j + 1.
typedef struct {
    int i, j;
    float wx, wy;
} EnvCell;

inline EnvCell envmap_cell(int w, int h, float u, float v) {
    EnvCell c;
    float fx = u * (float)w - 0.5f;
    float x0 = m_floor(fx);
    c.wx = fx - x0;
    int i = (int)x0;  // -1 .. w - 1 for u in [0, 1]
    if (i < 0) i += w;
    if (i >= w) i -= w;
    c.i = i;
    float fy = m_clamp(v, 0.0f, 1.0f) * (float)(h - 1);
    int j = (int)m_floor(fy);
    if (j > h - 2) j = h - 2;
    c.j = j;
    c.wy = fy - (float)j;
    return c;
}

inline vec3 envmap_bilinear(const EnvMapData* em, EnvCell c) {
    int w = em->info->width;
    int i1 = c.i + 1 == w ? 0 : c.i + 1;
    __global const float4* row0 = em->texels + c.j * w;
    __global const float4* row1 = row0 + w;
    vec3 top = v3_from4(row0[c.i]) * (1.0f - c.wx) + v3_from4(row0[i1]) * c.wx;
    vec3 bottom = v3_from4(row1[c.i]) * (1.0f - c.wx) + v3_from4(row1[i1]) * c.wx;
    return top * (1.0f - c.wy) + bottom * c.wy;
}

// Solid-angle density of the directions of cell (i, j) under envmap_sample.
inline float envmap_cell_pdf(const EnvMapData* em, int i, int j) {
    int w = em->info->width, h = em->info->height;
    __global const float* marginal = em->tables + 2 * (h - 1);
    __global const float* band = marginal + h + j * (w + 1);
    float p = (marginal[j + 1] - marginal[j]) * (band[i + 1] - band[i]);
    float omega = (TWO_PI_F / (float)w) * em->tables[h - 1 + j];
    return omega > 0.0f ? p / omega : 0.0f;
}

// Radiance arriving from the world direction d (unit; the light travels along -d), and in *pdf
// the solid-angle density with which envmap_sample picks d.
inline vec3 envmap_eval(const EnvMapData* em, vec3 d, float* pdf) {
    vec3 l = envmap_to_local(em->info, d);
    float u = m_atan2(l.x, -l.z) * INV_TWO_PI_F;
    u -= m_floor(u);
    float v = m_acos(m_clamp(l.y, -1.0f, 1.0f)) * INV_PI_F;
    EnvCell c = envmap_cell(em->info->width, em->info->height, u, v);
    *pdf = envmap_cell_pdf(em, c.i, c.j);
    return envmap_bilinear(em, c);
}

// The k with cdf[k] <= x < cdf[k + 1], for cdf[0] = 0 <= x < cdf[n] = 1: a cell of zero
// probability (equal neighbours) is never chosen.
inline int envmap_search(__global const float* cdf, int n, float x) {
    int lo = 0, hi = n;
    while (hi - lo > 1) {
        int mid = (lo + hi) >> 1;
        if (cdf[mid] <= x) lo = mid;
        else hi = mid;
    }
    return lo;
}

// A direction toward the map, by luminance: *wi the world direction, *pdf its solid-angle
// density; returns the radiance arriving from it. u.y picks the band, u.x the cell; their
// rescaled remainders place the direction within the cell.
inline vec3 envmap_sample(const EnvMapData* em, float2 u, vec3* wi, float* pdf) {
    int w = em->info->width, h = em->info->height;
    __global const float* marginal = em->tables + 2 * (h - 1);
    int j = envmap_search(marginal, h - 1, u.y);
    float p_band = marginal[j + 1] - marginal[j];
    float tj = m_min((u.y - marginal[j]) / p_band, ENVMAP_ONE_MINUS_EPS);
    __global const float* band = marginal + h + j * (w + 1);
    int i = envmap_search(band, w, u.x);
    float p_cell = band[i + 1] - band[i];
    float ti = m_min((u.x - band[i]) / p_cell, ENVMAP_ONE_MINUS_EPS);
    float dz = em->tables[h - 1 + j];
    float z = em->tables[j] - tj * dz;
    float su = ((float)i + 0.5f + ti) / (float)w;
    if (su >= 1.0f) su -= 1.0f;
    float2 sc = m_sincos_2pi(su);
    float st = m_safe_sqrt((1.0f - z) * (1.0f + z));
    *wi = envmap_to_world(em->info, (vec3)(sc.x * st, z, -sc.y * st));
    *pdf = p_band * p_cell / ((TWO_PI_F / (float)w) * dz);
    float v = m_acos(m_clamp(z, -1.0f, 1.0f)) * INV_PI_F;
    return envmap_bilinear(em, envmap_cell(w, h, su, v));
}
#endif
