// Tangent-space normal maps for the specular casters: bilinear slope lookup with its analytic
// derivatives, the level blend of the mip pyramid (smoothing, for the two-stage walk), the LEAN
// slope moments, and the normal-mapped shading frame with its derivatives (LEAN:
// Olano and Baker, "LEAN Mapping", 2010).
//
// Buffers (packed by hostpy/causticl/upload/normalmaps.py, pack_normalmaps):
//   infos:   one NormalMapInfo per map.
//   texels:  float4 per texel, all maps and levels, rows of v (first row at v = 0), left to
//            right in u: (slope_x, slope_y) of texel (x, y) and of its right neighbour
//            (x + 1, clamped to the last column), so a bilinear lookup is two aligned loads.
//   moments: float4 per texel, parallel to texels: (E[x^2], E[xy], E[y^2], 0) of the slopes,
//            box-filtered down the pyramid with them (LEAN).
// The map normal of slopes (sx, sy) is (-sx, -sy, 1), unnormalized, in the base shading frame.
//
// The types are declared without the feature switch (a type generates no code, and the layout
// probe of tests/kernels/test_structs.py includes this header without feature defines); every function
// exists only with HAS_NORMALMAP. The frame type and the frame without a normal map live in
// geometry/frame.h, which the walk includes in every scene.
#pragma once
#include "common/math.h"
#include "geometry/frame.h"

// Levels a map may have: sizes up to 65535 texels a side (level l is width >> l).
#define NM_MAX_LEVELS 16

typedef struct {
    int4 level_offset0;  // first texel of levels 0-3 in the texel and moment buffers
    int4 level_offset1;  // levels 4-7
    int4 level_offset2;  // levels 8-11
    int4 level_offset3;  // levels 12-15
    int width;           // level 0; level l is max(1, width >> l) by max(1, height >> l)
    int height;
    int levels;          // down to 1x1: bit length of max(width, height)
    float tiles;         // the map repeats `tiles` times per unit of u and of v
} NormalMapInfo;

#ifdef HAS_NORMALMAP

// Smallest slope variance nm_lean returns: the reference's base roughness alpha_b = 1e-4 as a
// variance (0.5 alpha_b^2). Level-0 texels have zero variance, and float cancellation in
// E[x^2] - mu^2 can make it negative; the stage-1 Gaussian sampling divides by sigma_x sigma_y.
#define NM_LEAN_VARIANCE_FLOOR 5e-9f

inline int nm_level_offset(__global const NormalMapInfo* info, int level) {
    int4 q = level < 4 ? info->level_offset0 : level < 8 ? info->level_offset1 : level < 12 ? info->level_offset2 : info->level_offset3;
    int k = level & 3;
    return k == 0 ? q.x : k == 1 ? q.y : k == 2 ? q.z : q.w;
}

// Texel-space position of one axis: pos = uv * res - 0.5, clamped to the edge texel centres.
// Returns the lower texel index and the fraction; *dpos = d(pos)/d(uv), zero in the clamped
// half-texel border (the lookup is constant there).
inline int nm_axis(float uv, int res, float* frac, float* dpos) {
    float fres = (float)res;
    float pos = uv * fres - 0.5f;
    float hi = fres - 1.0f;
    *dpos = (pos > 0.0f && pos < hi) ? fres : 0.0f;
    // m_clamp maps NaN to 0: a broken uv reads texel 0, never outside the map.
    pos = m_clamp(pos, 0.0f, hi);
    float p0 = m_floor(pos);
    *frac = pos - p0;
    return (int)p0;
}

// Bilinear slopes at one level (uv already tiled) and their derivatives along u and v.
inline float2 nm_level_slope(__global const float4* texels, int offset, int w, int h, float2 uv, float2* d_du, float2* d_dv) {
    float fx, fy, gx, gy;
    int x0 = nm_axis(uv.x, w, &fx, &gx);
    int y0 = nm_axis(uv.y, h, &fy, &gy);
    int y1 = y0 + 1 < h ? y0 + 1 : h - 1;
    float4 r0 = texels[offset + y0 * w + x0];  // (v00, v10)
    float4 r1 = texels[offset + y1 * w + x0];  // (v01, v11)
    float2 v00 = r0.xy, v10 = r0.zw, v01 = r1.xy, v11 = r1.zw;
    float2 dx0 = v10 - v00, dx1 = v11 - v01;
    float2 top = v00 + dx0 * fx;
    float2 bot = v01 + dx1 * fx;
    *d_du = (dx0 + (dx1 - dx0) * fy) * gx;
    *d_dv = (bot - top) * gy;
    return top + (bot - top) * fy;
}

// The two pyramid levels a smoothing value blends: level = smoothing * (levels - 1).
inline int nm_blend_levels(__global const NormalMapInfo* info, float smoothing, float* f) {
    float level = m_saturate(smoothing) * (float)(info->levels - 1);
    float l0 = m_floor(level);
    *f = level - l0;
    return (int)l0;
}

inline float2 nm_tile(__global const NormalMapInfo* info, float2 uv) {
    float2 t = uv * info->tiles;
    return (float2)(t.x - m_floor(t.x), t.y - m_floor(t.y));
}

// Slopes (sx, sy) at uv and their derivatives along the surface's u and v (tiles applied).
inline float2 nm_slope(__global const NormalMapInfo* infos, __global const float4* texels, int map, float2 uv, float smoothing, float2* dslope_du, float2* dslope_dv) {
    __global const NormalMapInfo* info = infos + map;
    float2 tuv = nm_tile(info, uv);
    float f;
    int l0 = nm_blend_levels(info, smoothing, &f);
    int w = info->width >> l0, h = info->height >> l0;
    w = w > 1 ? w : 1;
    h = h > 1 ? h : 1;
    float2 du, dv;
    float2 s = nm_level_slope(texels, nm_level_offset(info, l0), w, h, tuv, &du, &dv);
    if (f > 0.0f) {
        int l1 = l0 + 1;
        int w1 = info->width >> l1, h1 = info->height >> l1;
        w1 = w1 > 1 ? w1 : 1;
        h1 = h1 > 1 ? h1 : 1;
        float2 du1, dv1;
        float2 s1 = nm_level_slope(texels, nm_level_offset(info, l1), w1, h1, tuv, &du1, &dv1);
        s = s + (s1 - s) * f;
        du = du + (du1 - du) * f;
        dv = dv + (dv1 - dv) * f;
    }
    *dslope_du = du * info->tiles;
    *dslope_dv = dv * info->tiles;
    return s;
}

// Normal-mapped frame with exact derivatives, given also d(dp_du)/du and d(dp_du)/dv (see
// geometry/frame.h for what the plain nm_frame leaves out). dpdv does not enter the frame (the
// reference builds s from dp_du alone); it is taken so that callers hand over one bundle.
inline void nm_frame_d2p(__global const NormalMapInfo* infos, __global const float4* texels, int map, float2 uv, float smoothing, vec3 base_n, vec3 dpdu, vec3 dpdv, vec3 dndu, vec3 dndv, vec3 d2p_duu, vec3 d2p_duv, NMFrame* out) {
    NMFrame b;
    base_frame_derivs_d2p(base_n, dpdu, dndu, dndv, d2p_duu, d2p_duv, &b);
    float2 ds_du, ds_dv;
    float2 sl = nm_slope(infos, texels, map, uv, smoothing, &ds_du, &ds_dv);
    // m = base.to_world(-sx, -sy, 1) and its derivative: the slopes' own change plus the turn of
    // the base frame underneath them (the latter nonzero on curved shapes).
    vec3 m = b.n - b.s * sl.x - b.t * sl.y;
    vec3 dm_du = b.dn_du - b.ds_du * sl.x - b.dt_du * sl.y - b.s * ds_du.x - b.t * ds_du.y;
    vec3 dm_dv = b.dn_dv - b.ds_dv * sl.x - b.dt_dv * sl.y - b.s * ds_dv.x - b.t * ds_dv.y;
    float inv_len = 1.0f / v3_len(m);
    vec3 n = m * inv_len;
    vec3 dn_du = (dm_du - n * v3_dot(n, dm_du)) * inv_len;
    vec3 dn_dv = (dm_dv - n * v3_dot(n, dm_dv)) * inv_len;
    base_frame_derivs_d2p(n, dpdu, dn_du, dn_dv, d2p_duu, d2p_duv, out);
}

// Normal-mapped shading frame in world space and its derivatives along u and v, the reference's
// way (dp_du locally constant). base_n: unit shading normal of the surface before mapping (already
// flipped for a back-facing twosided side); dndu, dndv: its derivatives.
inline void nm_frame(__global const NormalMapInfo* infos, __global const float4* texels, int map, float2 uv, float smoothing, vec3 base_n, vec3 dpdu, vec3 dpdv, vec3 dndu, vec3 dndv, NMFrame* out) {
    nm_frame_d2p(infos, texels, map, uv, smoothing, base_n, dpdu, dpdv, dndu, dndv, v3s(0.0f), v3s(0.0f), out);
}

// Bilinear (slopes, moments) at one level, for the LEAN Gaussian.
inline void nm_level_moments(__global const float4* texels, __global const float4* moments, int offset, int w, int h, float2 uv, float2* mu, float4* m2) {
    float fx, fy, gx, gy;
    int x0 = nm_axis(uv.x, w, &fx, &gx);
    int y0 = nm_axis(uv.y, h, &fy, &gy);
    int x1 = x0 + 1 < w ? x0 + 1 : w - 1;
    int y1 = y0 + 1 < h ? y0 + 1 : h - 1;
    float4 r0 = texels[offset + y0 * w + x0], r1 = texels[offset + y1 * w + x0];
    float2 top = r0.xy + (r0.zw - r0.xy) * fx;
    float2 bot = r1.xy + (r1.zw - r1.xy) * fx;
    *mu = top + (bot - top) * fy;
    float4 m00 = moments[offset + y0 * w + x0], m10 = moments[offset + y0 * w + x1];
    float4 m01 = moments[offset + y1 * w + x0], m11 = moments[offset + y1 * w + x1];
    float4 mt = m00 + (m10 - m00) * fx;
    float4 mb = m01 + (m11 - m01) * fx;
    *m2 = mt + (mb - mt) * fy;
}

// Mean slope and slope covariance (LEAN) at uv for a smoothing value: the moments of the two
// blended levels are mixed linearly, then Sigma = E[s s^T] - mu mu^T. sigma = (sxx, sxy, syy, 0)
// with both variances at least NM_LEAN_VARIANCE_FLOOR and |sxy| <= sqrt(sxx syy), so the
// Gaussian is never degenerate. (The reference clamps every negative entry to 0, the covariance
// included, which drops a genuine negative correlation; here only the variances are floored.)
// At smoothing 1 (the 1x1 level, what the two-stage walk uses) uv does not matter.
inline void nm_lean(__global const NormalMapInfo* infos, __global const float4* texels, __global const float4* moments, int map, float2 uv, float smoothing, float2* mu, float4* sigma) {
    __global const NormalMapInfo* info = infos + map;
    float2 tuv = nm_tile(info, uv);
    float f;
    int l0 = nm_blend_levels(info, smoothing, &f);
    int w = info->width >> l0, h = info->height >> l0;
    w = w > 1 ? w : 1;
    h = h > 1 ? h : 1;
    float2 m;
    float4 e;
    nm_level_moments(texels, moments, nm_level_offset(info, l0), w, h, tuv, &m, &e);
    if (f > 0.0f) {
        int l1 = l0 + 1;
        int w1 = info->width >> l1, h1 = info->height >> l1;
        w1 = w1 > 1 ? w1 : 1;
        h1 = h1 > 1 ? h1 : 1;
        float2 m1;
        float4 e1;
        nm_level_moments(texels, moments, nm_level_offset(info, l1), w1, h1, tuv, &m1, &e1);
        m = m + (m1 - m) * f;
        e = e + (e1 - e) * f;
    }
    float sxx = m_max(e.x - m.x * m.x, NM_LEAN_VARIANCE_FLOOR);
    float syy = m_max(e.z - m.y * m.y, NM_LEAN_VARIANCE_FLOOR);
    float lim = m_sqrt(sxx * syy);
    float sxy = m_clamp(e.y - m.x * m.y, -lim, lim);
    *mu = m;
    *sigma = (float4)(sxx, sxy, syy, 0.0f);
}

#endif  // HAS_NORMALMAP
