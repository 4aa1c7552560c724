// Uniform-by-area position sampling on every shape kind: area lights draw their emission
// points with it and SMS draws the initial vertex of a manifold walk with it.
#pragma once
#include "common/math.h"
#include "common/structs.h"

typedef struct {
    vec3 p;
    vec3 n;         // geometric normal after flip_normals
    float pdf_area; // density with respect to area: 1 / shape area
} PositionSample;

#ifdef HAS_DISK
inline float2 square_to_uniform_disk_concentric(float2 u) {
    float x = 2.0f * u.x - 1.0f, y = 2.0f * u.y - 1.0f;
    if (x == 0.0f && y == 0.0f) return (float2)(0.0f, 0.0f);
    float r, phi;
    if (m_abs(x) > m_abs(y)) {
        r = x;
        phi = (PI_F * 0.25f) * (y / x);
    } else {
        r = y;
        phi = (PI_F * 0.5f) - (PI_F * 0.25f) * (x / y);
    }
    float2 sc = m_sincos_pi(phi);
    return (float2)(r * sc.y, r * sc.x);
}
#endif

#if defined(HAS_SPHERE) || defined(HAS_ENV_LIGHT)
inline vec3 square_to_uniform_sphere(float2 u) {
    float z = 1.0f - 2.0f * u.y;
    float r = m_safe_sqrt(1.0f - z * z);
    float2 sc = m_sincos_2pi(u.x);
    return (vec3)(r * sc.y, r * sc.x, z);
}
#endif

#ifdef HAS_TRIANGLES
// Index of the first cdf entry above u in cdf[0..n) (cdf ascending, cdf[n-1] == 1).
inline int cdf_search(__global const float* cdf, int n, float u) {
    int lo = 0, hi = n - 1;
    while (lo < hi) {
        int mid = (lo + hi) >> 1;
        if (cdf[mid] > u) hi = mid;
        else lo = mid + 1;
    }
    return lo;
}

inline PositionSample sample_mesh(__global const ShapeInfo* shp, __global const int* shape_tris, __global const float* shape_tri_cdf,
                                  __global const int4* tri_vidx, __global const float4* vert_pos, __global const float4* vert_n,
                                  float2 u, float u_tri) {
    int k = cdf_search(shape_tri_cdf + shp->prim_begin, shp->prim_count, u_tri);
    int4 idx = tri_vidx[shape_tris[shp->prim_begin + k]];
    vec3 p0 = v3_from4(vert_pos[idx.x]), p1 = v3_from4(vert_pos[idx.y]), p2 = v3_from4(vert_pos[idx.z]);
    float su = m_sqrt(u.x);
    float b1 = 1.0f - su, b2 = u.y * su;
    PositionSample ps;
    ps.p = p0 * (1.0f - b1 - b2) + p1 * b1 + p2 * b2;
    vec3 ng = v3_normalize(v3_cross(p1 - p0, p2 - p0));
    if (shp->flags & SHAPE_HAS_NORMALS) {
        vec3 ns = v3_from4(vert_n[idx.x]) * (1.0f - b1 - b2) + v3_from4(vert_n[idx.y]) * b1 + v3_from4(vert_n[idx.z]) * b2;
        if (v3_dot(ng, ns) < 0.0f) ng = -ng;
    }
    ps.n = (shp->flags & SHAPE_FLIP_NORMALS) ? -ng : ng;
    ps.pdf_area = shp->inv_area;
    return ps;
}
#endif

inline PositionSample sample_analytic(__global const ShapeInfo* shp, __global const AnalyticPrim* ap, float2 u) {
    PositionSample ps;
    vec3 c = v3_from4(ap->center), ax = v3_from4(ap->ax), ay = v3_from4(ap->ay), az = v3_from4(ap->az);
    float nsign = (shp->flags & SHAPE_FLIP_NORMALS) ? -1.0f : 1.0f;
    ps.pdf_area = shp->inv_area;
    switch (ap->kind) {
#ifdef HAS_RECTANGLE
    case SHAPE_RECTANGLE:
        ps.p = c + ax * (2.0f * u.x - 1.0f) + ay * (2.0f * u.y - 1.0f);
        ps.n = az * nsign;
        break;
#endif
#ifdef HAS_DISK
    case SHAPE_DISK: {
        float2 q = square_to_uniform_disk_concentric(u);
        ps.p = c + ax * q.x + ay * q.y;
        ps.n = az * nsign;
        break;
    }
#endif
#ifdef HAS_SPHERE
    case SHAPE_SPHERE: {
        vec3 q = square_to_uniform_sphere(u);
        ps.p = c + q * ap->center.w;
        ps.n = q * nsign;
        break;
    }
#endif
#ifdef HAS_CYLINDER
    case SHAPE_CYLINDER: {
        float2 sc = m_sincos_2pi(u.x);
        vec3 q = ax * sc.y + ay * sc.x;
        ps.p = c + az * (u.y * ap->az.w) + q * ap->center.w;
        ps.n = q * nsign;
        break;
    }
#endif
    default:
        ps.p = c;
        ps.n = az;
        break;
    }
    return ps;
}
