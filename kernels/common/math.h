// The inline math layer every kernel is written on.
//
// PoCL 3.0 from PyPI compiles OpenCL builtins (sqrt, fma, fmin, dot, normalize ...) to out-of-line
// calls that are 10-90x slower than the same operation written out, and they block
// vectorization; clang's __builtin_* forms inline. Other compilers (NVIDIA, AMD, Intel) inline
// their builtins, so there we use them. The host defines CAUSTICL_POCL for PoCL devices.
#pragma once

// ---- inlining: what another compiler taught ----
// Intel's CPU compiler (oneAPI OpenCL CPU runtime 2026.x) miscompiles calls it keeps out of
// line, or inlines late, in a kernel it vectorizes across work-items: the callee's arguments
// reach lane 0 intact and lanes 1-7 as other values. It hit functions that loop and take
// per-work-item pointers (the manifold walk cast rays in garbage directions, inf and NaN, and
// the SMS pass crashed when one sent the BVH traversal past its stack), but also plain ones
// taking a struct by value or returning through pointers (microfacet sampling, the (u, v) of an
// analytic hit: wrong on 7 of 8 work-items, the path tracer lost a fifth of its light). Forced
// inline, every function is vectorized as part of its caller, correctly, so on compilers other
// than PoCL (which inlines everything anyway) and Oclgrind (below) every `inline` function is
// forced: the rule cannot be forgotten on a new helper. SIMD_SAFE_INLINE marks the functions
// where the miscompile was seen, forced on every compiler but PoCL. This header must be the
// first thing of every program (every entry file includes it first, directly or through its headers).
#if defined(CAUSTICL_OCLGRIND)
// Oclgrind's programs are built unoptimized (opencl/program.py) and inline only what is forced;
// its interpreter cannot load what inlining a struct-returning function leaves (a noalias scope
// declaration, also made for `restrict` arguments), so there neither is used.
#define SIMD_SAFE_INLINE inline
#define restrict
#elif defined(CAUSTICL_POCL)
// PoCL inlines these anyway; forcing it there more than doubles its compile time (the SMS
// program of ring: 8.7 s against 21 s, cold).
#define SIMD_SAFE_INLINE inline
#else
#define SIMD_SAFE_INLINE __attribute__((always_inline)) inline
#ifndef CAUSTICL_POCL
#define inline __attribute__((always_inline)) __inline__
#endif
#endif

#define PI_F 3.14159265358979323846f
#define INV_PI_F 0.31830988618379067154f
#define INV_TWO_PI_F 0.15915494309189533577f
#define TWO_PI_F 6.28318530717958647692f
#define INF_F INFINITY

#ifdef CAUSTICL_POCL
#define m_sqrt(x) __builtin_sqrtf(x)
#define m_abs(x) __builtin_fabsf(x)
#define m_min(a, b) __builtin_fminf(a, b)
#define m_max(a, b) __builtin_fmaxf(a, b)
#define m_floor(x) __builtin_floorf(x)
#define m_copysign(a, b) __builtin_copysignf(a, b)
#define m_fma(a, b, c) __builtin_fmaf(a, b, c)
#else
#define m_sqrt(x) sqrt(x)
#define m_abs(x) fabs(x)
#define m_min(a, b) fmin(a, b)
#define m_max(a, b) fmax(a, b)
#define m_floor(x) floor(x)
#define m_copysign(a, b) copysign(a, b)
#define m_fma(a, b, c) fma(a, b, c)
#endif

// Transcendentals are calls on PoCL either way; they are kept out of the hottest loops.
#define m_exp(x) exp(x)
#define m_log(x) log(x)
#define m_pow(a, b) pow(a, b)
#define m_acos(x) acos(x)
#define m_atan2(y, x) atan2(y, x)

inline float m_sqr(float x) { return x * x; }
inline float m_clamp(float x, float lo, float hi) { return m_min(m_max(x, lo), hi); }
inline float m_saturate(float x) { return m_min(m_max(x, 0.0f), 1.0f); }
inline float m_safe_sqrt(float x) { return m_sqrt(m_max(x, 0.0f)); }
inline float m_lerp(float t, float a, float b) { return a + t * (b - a); }
// NaN and Inf tests written as comparisons: the builtins are calls on PoCL, and the build never
// uses finite-math-only, so these stay exact.
inline bool m_isfinite(float x) { return m_abs(x) <= FLT_MAX; }
inline bool m_isnan(float x) { return x != x; }

// Sine and cosine of x in [-pi, pi] (sampling angles are generated in that range) as odd/even
// minimax-style polynomials after folding to [-pi/2, pi/2]; absolute error below 2e-7, which is
// well under the 2^-24 granularity of the random numbers that feed them.
inline float2 m_sincos_pi(float x) {
    float s_sign = 1.0f, c_sign = 1.0f;
    if (x > 0.5f * PI_F) {
        x = PI_F - x;
        c_sign = -1.0f;
    } else if (x < -0.5f * PI_F) {
        x = -PI_F - x;
        c_sign = -1.0f;
    }
    float x2 = x * x;
    float s = x * (1.0f + x2 * (-1.6666667e-1f + x2 * (8.3333331e-3f + x2 * (-1.9840874e-4f + x2 * (2.7525562e-6f - x2 * 2.3889859e-8f)))));
    float c = 1.0f + x2 * (-0.5f + x2 * (4.1666638e-2f + x2 * (-1.3888378e-3f + x2 * (2.4760495e-5f - x2 * 2.6051615e-7f))));
    return (float2)(s * s_sign, c * c_sign);
}
// atan2(y, x) without the builtin call, for sampling code that needs it per sample: the octant
// folded to a ratio in [0, 1], then to |a| <= tan(pi / 8) by atan a = pi / 4 + atan((a - 1) / (a + 1)),
// and Cephes' atanf polynomial there. Relative error below 2.1e-7, absolute below 2.8e-7 (float64
// reference over 1e-9..1e9 ratios); 0 for (0, 0).
inline float m_atan2_poly(float y, float x) {
    float ax = m_abs(x), ay = m_abs(y);
    float mx = m_max(ax, ay), mn = m_min(ax, ay);
    float a = mx > 0.0f ? mn / mx : 0.0f;
    bool big = a > 0.41421356f;
    if (big) a = (a - 1.0f) / (a + 1.0f);
    float z = a * a;
    float r = ((((8.05374449538e-2f * z - 1.38776856032e-1f) * z + 1.99777106478e-1f) * z - 3.33329491539e-1f) * z) * a + a;
    if (big) r += 0.25f * PI_F;
    if (ay > ax) r = 0.5f * PI_F - r;
    if (x < 0.0f) r = PI_F - r;
    return m_copysign(r, y);
}
// Sine and cosine of 2*pi*u for u in [0, 1).
inline float2 m_sincos_2pi(float u) { return m_sincos_pi(TWO_PI_F * u - PI_F) * -1.0f; }

// ---- float3 helpers (float3 lives in registers only; buffers never hold float3) ----
typedef float3 vec3;

inline vec3 v3(float x, float y, float z) { return (vec3)(x, y, z); }
inline vec3 v3s(float s) { return (vec3)(s, s, s); }
inline vec3 v3_from4(float4 a) { return (vec3)(a.x, a.y, a.z); }
inline float4 v4_from3(vec3 a, float w) { return (float4)(a.x, a.y, a.z, w); }
inline float v3_dot(vec3 a, vec3 b) { return a.x * b.x + a.y * b.y + a.z * b.z; }
inline vec3 v3_cross(vec3 a, vec3 b) { return (vec3)(a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x); }
inline float v3_len2(vec3 a) { return v3_dot(a, a); }
inline float v3_len(vec3 a) { return m_sqrt(v3_dot(a, a)); }
inline vec3 v3_normalize(vec3 a) { return a * (1.0f / m_sqrt(v3_dot(a, a))); }
inline vec3 v3_abs(vec3 a) { return (vec3)(m_abs(a.x), m_abs(a.y), m_abs(a.z)); }
inline vec3 v3_min(vec3 a, vec3 b) { return (vec3)(m_min(a.x, b.x), m_min(a.y, b.y), m_min(a.z, b.z)); }
inline vec3 v3_max(vec3 a, vec3 b) { return (vec3)(m_max(a.x, b.x), m_max(a.y, b.y), m_max(a.z, b.z)); }
inline float v3_max_comp(vec3 a) { return m_max(a.x, m_max(a.y, a.z)); }
inline float v3_max_abs(vec3 a) { return v3_max_comp(v3_abs(a)); }
inline float v3_avg(vec3 a) { return (a.x + a.y + a.z) * (1.0f / 3.0f); }
inline bool v3_isfinite(vec3 a) { return m_isfinite(a.x) && m_isfinite(a.y) && m_isfinite(a.z); }
inline bool v3_is_black(vec3 a) { return a.x == 0.0f && a.y == 0.0f && a.z == 0.0f; }
inline vec3 v3_reflect(vec3 w, vec3 n) { return n * (2.0f * v3_dot(w, n)) - w; }  // w points away from the surface
inline vec3 v3_lerp(float t, vec3 a, vec3 b) { return a + (b - a) * t; }

// Orthonormal basis around a unit normal without a branch on a threshold (Duff et al. 2017).
inline void v3_basis(vec3 n, vec3* s, vec3* t) {
    float sign = m_copysign(1.0f, n.z);
    float a = -1.0f / (sign + n.z);
    float b = n.x * n.y * a;
    *s = (vec3)(1.0f + sign * n.x * n.x * a, sign * b, -sign * n.x);
    *t = (vec3)(b, sign + n.y * n.y * a, -n.y);
}

// Local shading frame: s, t tangents and n normal (all unit, right-handed).
typedef struct {
    vec3 s, t, n;
} Frame;

inline Frame frame_from_normal(vec3 n) {
    Frame f;
    f.n = n;
    v3_basis(n, &f.s, &f.t);
    return f;
}
// Frame with s along the projection of a tangent onto the plane of n (Mitsuba's shading frame).
inline Frame frame_from_normal_tangent(vec3 n, vec3 dpdu) {
    Frame f;
    f.n = n;
    vec3 s = dpdu - n * v3_dot(n, dpdu);
    float l2 = v3_len2(s);
    if (!(l2 > 1e-20f)) return frame_from_normal(n);
    f.s = s * (1.0f / m_sqrt(l2));
    f.t = v3_cross(n, f.s);
    return f;
}
inline vec3 frame_to_local(Frame f, vec3 w) { return (vec3)(v3_dot(w, f.s), v3_dot(w, f.t), v3_dot(w, f.n)); }
inline vec3 frame_to_world(Frame f, vec3 w) { return f.s * w.x + f.t * w.y + f.n * w.z; }
