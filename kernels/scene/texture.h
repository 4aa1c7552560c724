// Diffuse reflectance textures: bitmaps (bilinear, repeat), checkerboard and procedural tiles;
// with HAS_BUMPMAP also a bitmap's uv gradient, the height of a bump map.
#pragma once
#include "common/math.h"
#include "common/structs.h"

#ifdef HAS_TEXTURES
typedef struct {
    __global const TextureInfo* infos;
    __global const float4* texels;
} TextureData;

inline float tex_wrap(float x) { return x - m_floor(x); }

inline vec3 tex_texel(const TextureData* td, __global const TextureInfo* ti, int x, int y) {
    // Repeat wrap, Mitsuba's default for bitmaps.
    x %= ti->width;
    y %= ti->height;
    if (x < 0) x += ti->width;
    if (y < 0) y += ti->height;
    return v3_from4(td->texels[ti->offset + y * ti->width + x]);
}

inline vec3 tex_eval(const TextureData* td, int tex, float2 uv_in) {
    __global const TextureInfo* ti = &td->infos[tex];
    float2 uv = (float2)(ti->uv_row0.x * uv_in.x + ti->uv_row0.y * uv_in.y + ti->uv_row0.z,
                         ti->uv_row1.x * uv_in.x + ti->uv_row1.y * uv_in.y + ti->uv_row1.z);
    switch (ti->kind) {
    case TEX_CHECKER: {
        // Mitsuba's checkerboard: colour0 where both fractional coordinates fall on the same side
        // of 1/2, colour1 elsewhere.
        bool a = tex_wrap(uv.x) > 0.5f, b = tex_wrap(uv.y) > 0.5f;
        return v3_from4(a == b ? ti->color0 : ti->color1);
    }
    case TEX_TILES: {
        float u = tex_wrap(uv.x * ti->tiles), v = tex_wrap(uv.y * ti->tiles);
        float g = 0.5f * ti->grout;
        bool grout = u < g || u > 1.0f - g || v < g || v > 1.0f - g;
        return v3_from4(grout ? ti->color1 : ti->color0);
    }
    default: {
        // Bitmap: row 0 of the image is v = 0, as in Mitsuba 3.
        float x = uv.x * (float)ti->width - 0.5f;
        float y = uv.y * (float)ti->height - 0.5f;
        float fx = m_floor(x), fy = m_floor(y);
        int ix = (int)fx, iy = (int)fy;
        if (ti->nearest) return tex_texel(td, ti, (int)m_floor(x + 0.5f), (int)m_floor(y + 0.5f));
        float wx = x - fx, wy = y - fy;
        vec3 c00 = tex_texel(td, ti, ix, iy), c10 = tex_texel(td, ti, ix + 1, iy);
        vec3 c01 = tex_texel(td, ti, ix, iy + 1), c11 = tex_texel(td, ti, ix + 1, iy + 1);
        return (c00 * (1.0f - wx) + c10 * wx) * (1.0f - wy) + (c01 * (1.0f - wx) + c11 * wx) * wy;
    }
    }
}

#ifdef HAS_BUMPMAP
// Gradient along (u, v) of a bitmap's channel x, Mitsuba 3's bitmap eval_1_grad: the derivative
// of the bilinear interpolant (zero for nearest lookups), brought back through to_uv. Mitsuba
// applies to_uv's transpose before the resolution; the chain rule would scale first. The two
// agree unless to_uv mixes u and v on a map that is not square, and Mitsuba is the model.
inline float2 tex_grad_x(const TextureData* td, int tex, float2 uv_in) {
    __global const TextureInfo* ti = &td->infos[tex];
    if (ti->nearest) return (float2)(0.0f, 0.0f);
    float2 uv = (float2)(ti->uv_row0.x * uv_in.x + ti->uv_row0.y * uv_in.y + ti->uv_row0.z,
                         ti->uv_row1.x * uv_in.x + ti->uv_row1.y * uv_in.y + ti->uv_row1.z);
    float x = uv.x * (float)ti->width - 0.5f;
    float y = uv.y * (float)ti->height - 0.5f;
    float fx = m_floor(x), fy = m_floor(y);
    int ix = (int)fx, iy = (int)fy;
    float wx = x - fx, wy = y - fy;
    float f00 = tex_texel(td, ti, ix, iy).x, f10 = tex_texel(td, ti, ix + 1, iy).x;
    float f01 = tex_texel(td, ti, ix, iy + 1).x, f11 = tex_texel(td, ti, ix + 1, iy + 1).x;
    float dx = (1.0f - wy) * (f10 - f00) + wy * (f11 - f01);
    float dy = (1.0f - wx) * (f01 - f00) + wx * (f11 - f10);
    return (float2)((ti->uv_row0.x * dx + ti->uv_row1.x * dy) * (float)ti->width, (ti->uv_row0.y * dx + ti->uv_row1.y * dy) * (float)ti->height);
}
#endif
#endif
