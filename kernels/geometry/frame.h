// Shading frame with its derivatives along the surface parameters (u, v): the one frame type the
// manifold walk uses, with or without a normal map.
//
// This header has no feature switch: the walk needs the frame derivatives of the plain
// (interpolated) shading normal in every scene. normalmap.h builds the mapped frame with it.
//
// Convention (the reference's): s = normalize(dp_du - n (n . dp_du)), t = n x s. The derivatives
// of s come from differentiating that projection; the plain functions treat dp_du as locally
// constant (second derivatives of p ignored, as the reference does). That keeps the components of
// ds, dt along n exact (n . ds = -s . dn always holds) and leaves out only the turn of (s, t)
// about n that d(dp_du) causes where it is not along n: nothing on rectangles and triangles (p is
// linear in uv) or for a cylinder's base frame (d(dp_du)/du lies along its normal); the tangents
// of a tilted (normal-mapped) n on a cylinder or sphere miss that turn; and on the sphere's u
// direction the base frame itself turns (2 pi cos(theta) per unit u), which through the slopes
// also enters the mapped normal's dn_du. The _d2p variants take d(dp_du)/du and d(dp_du)/dv and
// give the exact derivatives.
#pragma once
#include "common/math.h"

typedef struct {
    vec3 n, s, t;           // unit, right-handed: t = n x s
    vec3 dn_du, dn_dv;
    vec3 ds_du, ds_dv;
    vec3 dt_du, dt_dv;
} NMFrame;

// dp_du closer than this (as a sine of the angle) to n leaves no usable tangent direction, e.g.
// at a sphere pole where dp_du vanishes; float32 keeps the direction of even a tiny dp_du exact,
// so only a near-parallel or zero tangent triggers the fallback.
#define FRAME_TANGENT_MIN_SIN 1e-6f
// Squared length below which the projected tangent is treated as zero (its inverse would
// overflow float32's range once squared).
#define FRAME_TANGENT_MIN_LEN2 1e-30f

// Frame around the unit normal n with s along dp_du projected onto the tangent plane, and its
// derivatives given the normal's derivatives dndu, dndv and the tangent's own derivatives
// d2p_duu = d(dp_du)/du, d2p_duv = d(dp_du)/dv.
inline void base_frame_derivs_d2p(vec3 n, vec3 dpdu, vec3 dndu, vec3 dndv, vec3 d2p_duu, vec3 d2p_duv, NMFrame* out) {
    out->n = n;
    out->dn_du = dndu;
    out->dn_dv = dndv;
    float n_dp = v3_dot(n, dpdu);
    vec3 st = dpdu - n * n_dp;
    float l2 = v3_len2(st);
    if (!(l2 > FRAME_TANGENT_MIN_SIN * FRAME_TANGENT_MIN_SIN * v3_len2(dpdu)) || !(l2 > FRAME_TANGENT_MIN_LEN2)) {
        // No tangent to follow: any basis, kept orthonormal to first order by letting s and t
        // move only along n (n . ds = -s . dn), without a rotation about n.
        v3_basis(n, &out->s, &out->t);
        out->ds_du = n * -v3_dot(out->s, dndu);
        out->ds_dv = n * -v3_dot(out->s, dndv);
        out->dt_du = n * -v3_dot(out->t, dndu);
        out->dt_dv = n * -v3_dot(out->t, dndv);
        return;
    }
    float inv_l = 1.0f / m_sqrt(l2);
    vec3 s = st * inv_l;
    out->s = s;
    out->t = v3_cross(n, s);
    // d(dp_du - n (n . dp_du)) = (I - n n^T) d(dp_du) - dn (n . dp_du) - n (dn . dp_du), then the
    // derivative of a normalization: remove the component along s and divide by the length.
    vec3 dst_du = d2p_duu - n * v3_dot(n, d2p_duu) - dndu * n_dp - n * v3_dot(dndu, dpdu);
    vec3 dst_dv = d2p_duv - n * v3_dot(n, d2p_duv) - dndv * n_dp - n * v3_dot(dndv, dpdu);
    out->ds_du = (dst_du - s * v3_dot(s, dst_du)) * inv_l;
    out->ds_dv = (dst_dv - s * v3_dot(s, dst_dv)) * inv_l;
    out->dt_du = v3_cross(dndu, s) + v3_cross(n, out->ds_du);
    out->dt_dv = v3_cross(dndv, s) + v3_cross(n, out->ds_dv);
}

// The SMS reference's base frame derivative: dp_du treated as locally constant (no second
// derivatives of p).
inline void base_frame_derivs(vec3 n, vec3 dpdu, vec3 dndu, vec3 dndv, NMFrame* out) {
    base_frame_derivs_d2p(n, dpdu, dndu, dndv, v3s(0.0f), v3s(0.0f), out);
}
