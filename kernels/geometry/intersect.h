// Ray-primitive intersection: packets of four triangles (watertight) and the analytic shapes.
//
// Rays are o + t d with t > 0; d need not be unit length and t is measured in units of |d|.
#pragma once
#include "common/math.h"
#include "common/structs.h"

// Each section exists only when its feature switch is on (HAS_TRIANGLES, HAS_RECTANGLE, ...).

#ifdef HAS_TRIANGLES
// ---------------------------------------------------------------------------------------------
// Triangles: the watertight test of Woop, Benthin and Wald (JCGT 2013), four triangles at once.
//
// A packet is TRI_PACKET_FLOAT4S float4 rows: rows 3 * k + c hold coordinate c (x, y, z) of
// vertex k of the four triangles (one per lane), row 9 holds their primitive ids (as int bits).
// A leaf with fewer than four triangles repeats its last one; a repeat never wins because hits
// must be strictly nearer than the best so far.
// ---------------------------------------------------------------------------------------------
#define TRI_PACKET 4
#define TRI_PACKET_FLOAT4S 10
#define TRI_PACKET_ID_ROW 9

// Per-ray part of the watertight test, computed once per ray.
typedef struct {
    int kx, ky, kz;        // axes permuted so that kz is the largest |d| component
    float sx, sy, sz;      // shear taking d to (0, 0, 1) in the permuted axes
    float okx, oky, okz;   // origin in the permuted axes
} TriRay;

inline float v3_comp(vec3 v, int k) { return k == 0 ? v.x : (k == 1 ? v.y : v.z); }

inline TriRay tri_ray_setup(vec3 o, vec3 d) {
    TriRay r;
    float ax = m_abs(d.x), ay = m_abs(d.y), az = m_abs(d.z);
    r.kz = ax > ay ? (ax > az ? 0 : 2) : (ay > az ? 1 : 2);
    r.kx = r.kz == 2 ? 0 : r.kz + 1;
    r.ky = r.kx == 2 ? 0 : r.kx + 1;
    float dz = v3_comp(d, r.kz);
    if (dz < 0.0f) {  // keep the handedness of the permuted frame
        int k = r.kx;
        r.kx = r.ky;
        r.ky = k;
    }
    r.sz = 1.0f / dz;
    r.sx = v3_comp(d, r.kx) * r.sz;
    r.sy = v3_comp(d, r.ky) * r.sz;
    r.okx = v3_comp(o, r.kx);
    r.oky = v3_comp(o, r.ky);
    r.okz = v3_comp(o, r.kz);
    return r;
}

// Edge functions and depth terms of one packet; contraction is off because watertightness needs
// the edge function of an edge shared by two triangles to be the exact negation in the other.
typedef struct {
    float4 u, v, w;  // edge functions: weights of vertex 0, 1, 2 (scaled by det)
    float4 t;        // hit distance scaled by det
    float4 det;
} TriPacketEdges;

inline TriPacketEdges tri_packet_edges(__global const float4* pk, const TriRay* r) {
#pragma OPENCL FP_CONTRACT OFF
    float4 ax = pk[r->kx] - r->okx, ay = pk[r->ky] - r->oky, az = pk[r->kz] - r->okz;
    float4 bx = pk[3 + r->kx] - r->okx, by = pk[3 + r->ky] - r->oky, bz = pk[3 + r->kz] - r->okz;
    float4 cx = pk[6 + r->kx] - r->okx, cy = pk[6 + r->ky] - r->oky, cz = pk[6 + r->kz] - r->okz;
    ax = ax - r->sx * az;
    ay = ay - r->sy * az;
    bx = bx - r->sx * bz;
    by = by - r->sy * bz;
    cx = cx - r->sx * cz;
    cy = cy - r->sy * cz;
    TriPacketEdges e;
    e.u = cx * by - cy * bx;
    e.v = ax * cy - ay * cx;
    e.w = bx * ay - by * ax;
#ifdef CAUSTICL_HAS_FP64
    // An edge function that rounds to exactly zero has an uncertain sign: the paper's fallback
    // recomputes it in double, where the products of floats are exact and the sign is right.
    int4 zero = (e.u == 0.0f) | (e.v == 0.0f) | (e.w == 0.0f);
    if (zero.x | zero.y | zero.z | zero.w) {
#define TRI_EDGE_FP64_LANE(L)                                                                     \
    if (zero.L) {                                                                                 \
        e.u.L = (float)((double)cx.L * (double)by.L - (double)cy.L * (double)bx.L);               \
        e.v.L = (float)((double)ax.L * (double)cy.L - (double)ay.L * (double)cx.L);               \
        e.w.L = (float)((double)bx.L * (double)ay.L - (double)by.L * (double)ax.L);               \
    }
        TRI_EDGE_FP64_LANE(x)
        TRI_EDGE_FP64_LANE(y)
        TRI_EDGE_FP64_LANE(z)
        TRI_EDGE_FP64_LANE(w)
#undef TRI_EDGE_FP64_LANE
    }
#endif
    e.det = e.u + e.v + e.w;
    e.t = e.u * (r->sz * az) + e.v * (r->sz * bz) + e.w * (r->sz * cz);
    return e;
}

// Lanes of a packet hit with 0 < t < t_max (all -1 bits), primitive skip_prim excluded.
// *t_signed and *det_abs return t * |det| and |det|.
inline int4 tri_packet_mask(__global const float4* pk, const TriPacketEdges* e, float t_max, int skip_prim,
                            float4* t_signed, float4* det_abs) {
    int4 neg = (e->u < 0.0f) | (e->v < 0.0f) | (e->w < 0.0f);
    int4 pos = (e->u > 0.0f) | (e->v > 0.0f) | (e->w > 0.0f);
    int4 sign = as_int4(e->det) & (int4)(0x80000000);
    float4 ts = as_float4(as_int4(e->t) ^ sign);
    float4 ad = as_float4(as_int4(e->det) ^ sign);
    int4 ids = as_int4(pk[TRI_PACKET_ID_ROW]);
    *t_signed = ts;
    *det_abs = ad;
    // The comparison with t_max * |det| avoids a division for lanes that lose.
    return ~(neg & pos) & (e->det != 0.0f) & (ts > 0.0f) & (ts < t_max * ad) & (ids != (int4)(skip_prim));
}

inline bool tri_packet_any(__global const float4* pk, const TriRay* r, float t_max, int skip_prim) {
    TriPacketEdges e = tri_packet_edges(pk, r);
    float4 ts, ad;
    int4 m = tri_packet_mask(pk, &e, t_max, skip_prim, &ts, &ad);
    return (m.x | m.y | m.z | m.w) != 0;
}

// Updates *t_best, the barycentrics (of vertices 1 and 2) and *prim if a lane is nearer.
inline void tri_packet_closest(__global const float4* pk, const TriRay* r, int skip_prim, float* t_best, float* bu,
                               float* bv, int* prim) {
    TriPacketEdges e = tri_packet_edges(pk, r);
    float4 ts, ad;
    int4 m = tri_packet_mask(pk, &e, *t_best, skip_prim, &ts, &ad);
    if ((m.x | m.y | m.z | m.w) == 0) return;
    float4 t = m ? ts / ad : (float4)(INF_F);
    float tmin = m_min(m_min(t.x, t.y), m_min(t.z, t.w));
    if (!(tmin < *t_best)) return;
    int4 ids = as_int4(pk[TRI_PACKET_ID_ROW]);
    float inv_det, v, w;
    int id;
    // det and the edge functions share their sign, so dividing by det gives positive weights.
    if (t.x == tmin) {
        inv_det = 1.0f / e.det.x, v = e.v.x, w = e.w.x, id = ids.x;
    } else if (t.y == tmin) {
        inv_det = 1.0f / e.det.y, v = e.v.y, w = e.w.y, id = ids.y;
    } else if (t.z == tmin) {
        inv_det = 1.0f / e.det.z, v = e.v.z, w = e.w.z, id = ids.z;
    } else {
        inv_det = 1.0f / e.det.w, v = e.v.w, w = e.w.w, id = ids.w;
    }
    *t_best = tmin;
    *bu = v * inv_det;
    *bv = w * inv_det;
    *prim = id;
}
#endif  // HAS_TRIANGLES

// ---------------------------------------------------------------------------------------------
// Analytic shapes (parameters in kernels/common/structs.h, AnalyticPrim).
//
// Quadrics solve |f + t d|^2 = r^2 (f the origin relative to the centre, in the plane normal to
// the axis for a cylinder) in the form pbrt-v4 uses: the discriminant comes from the distance of
// the line to the centre, (r - l)(r + l), which stays accurate for origins far from the shape
// where b^2 - 4ac would cancel; the two roots are q/a and c/q, neither of which cancels.
// ---------------------------------------------------------------------------------------------

// A sphere or cylinder may be hit again by a ray that leaves it (from the inside, or at the
// far side); the hit it leaves, at t ~ 0, is rejected by requiring t |d| > SKIP_REHIT_REL * r.
// A chord this short belongs to a ray within 5e-5 rad of grazing, where missing it is harmless.
#define SKIP_REHIT_REL 1e-4f
// ... and by at least SKIP_REHIT_ULPS ulps of the origin's largest coordinate: the origin (a
// hit_position, not offset: geometry/ray.h) lies within sqrt(3) ulps of the surface, so the hit it
// leaves is within sqrt(3) ulps / sin(angle to the tangent plane) along the ray; 32 ulps reject it
// beyond 3.1 degrees of grazing. Far from the world origin this bound is the larger one (a ring of
// radius 8 at 1e5: 0.5 against 8e-4), and the chords it gives up are within 2 degrees of grazing.
#define SKIP_REHIT_ULPS 32.0f

#if defined(HAS_SPHERE) || defined(HAS_CYLINDER)
inline bool quadric_roots(vec3 f, vec3 d, float r, float* t_lo, float* t_hi) {
    float a = v3_dot(d, d);
    if (!(a > 0.0f)) return false;
    float bh = v3_dot(f, d);
    vec3 v = f - d * (bh / a);
    float l = v3_len(v);
    float disc = (r - l) * (r + l);
    if (!(disc >= 0.0f)) return false;
    float q = -(bh + m_copysign(m_sqrt(a * disc), bh));
    if (q == 0.0f) return false;  // origin at the point of tangency
    float c = v3_dot(f, f) - r * r;
    float t0 = q / a, t1 = c / q;
    *t_lo = m_min(t0, t1);
    *t_hi = m_max(t0, t1);
    return true;
}

inline float quadric_tmin(float r, vec3 o, vec3 d, bool leaving) {
    return leaving ? m_max(SKIP_REHIT_REL * r, SKIP_REHIT_ULPS * FLT_EPSILON * v3_max_abs(o)) / m_sqrt(v3_dot(d, d)) : 0.0f;
}

#endif

#ifdef HAS_SPHERE
// Nearest t in (t_min, t_max) on the sphere.
inline bool sphere_intersect(__global const AnalyticPrim* s, vec3 o, vec3 d, float t_min, float t_max, float* t_hit) {
    float4 c = s->center;
    float lo, hi;
    if (!quadric_roots(o - v3_from4(c), d, c.w, &lo, &hi)) return false;
    float t = lo > t_min ? lo : hi;
    if (!(t > t_min && t < t_max)) return false;
    *t_hit = t;
    return true;
}

#endif

#ifdef HAS_CYLINDER
// Nearest t in (t_min, t_max) on the open cylinder between its end planes.
inline bool cylinder_intersect(__global const AnalyticPrim* s, vec3 o, vec3 d, float t_min, float t_max, float* t_hit) {
    float4 p0 = s->center, az = s->az;
    vec3 axis = v3_from4(az);
    vec3 f = o - v3_from4(p0);
    float fa = v3_dot(f, axis), da = v3_dot(d, axis);
    float lo, hi;
    // Parallel to the axis the ray stays inside or outside: quadric_roots sees a == 0.
    if (!quadric_roots(f - axis * fa, d - axis * da, p0.w, &lo, &hi)) return false;
    float z = fa + lo * da;
    if (lo > t_min && lo < t_max && z >= 0.0f && z <= az.w) {
        *t_hit = lo;
        return true;
    }
    z = fa + hi * da;
    if (hi > t_min && hi < t_max && z >= 0.0f && z <= az.w) {
        *t_hit = hi;
        return true;
    }
    return false;
}

#endif

#if defined(HAS_RECTANGLE) || defined(HAS_DISK)
// Plane hit of a rectangle or disk and its local coordinates (x, y) = (inv_x, inv_y) . (p - c).
inline bool planar_hit(__global const AnalyticPrim* s, vec3 o, vec3 d, float t_max, float* t_hit, float* x, float* y) {
    vec3 n = v3_from4(s->az);
    float dn = v3_dot(d, n);
    if (dn == 0.0f) return false;
    vec3 oc = o - v3_from4(s->center);
    float t = -v3_dot(oc, n) / dn;
    if (!(t > 0.0f && t < t_max)) return false;
    vec3 q = oc + d * t;
    *x = v3_dot(v3_from4(s->inv_x), q);
    *y = v3_dot(v3_from4(s->inv_y), q);
    *t_hit = t;
    return true;
}

#endif

#ifdef HAS_RECTANGLE
inline bool rectangle_intersect(__global const AnalyticPrim* s, vec3 o, vec3 d, float t_max, float* t_hit) {
    float x, y;
    return planar_hit(s, o, d, t_max, t_hit, &x, &y) && m_abs(x) <= 1.0f && m_abs(y) <= 1.0f;
}

#endif

#ifdef HAS_DISK
inline bool disk_intersect(__global const AnalyticPrim* s, vec3 o, vec3 d, float t_max, float* t_hit) {
    float x, y;
    return planar_hit(s, o, d, t_max, t_hit, &x, &y) && x * x + y * y <= 1.0f;
}
#endif
