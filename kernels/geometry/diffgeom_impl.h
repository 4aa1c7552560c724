// Differential geometry at a point of a primitive, in the current precision (common/real.h):
// position, geometric and shading normals, uv, dp/du, dp/dv and the shading normal's dn/du,
// dn/dv, with Mitsuba's parameterizations (the manifold walk differentiates
// through them). Included once per precision; no #pragma once.
#include "common/real.h"
#include "common/real_vec_impl.h"

typedef struct {
    rfloat3 p;
    rfloat3 ng;     // geometric normal (after flip_normals)
    rfloat3 ns;     // shading normal before normal mapping (interpolated on meshes)
    rfloat3 dpdu, dpdv;
    rfloat3 dndu, dndv;  // derivatives of ns
    rfloat2 uv;
    int prim;
    int shape;
} RS(DiffGeom);

// Sphere and cylinder azimuth in Mitsuba's [0, 2 pi).
inline rfloat RS(wrap_phi)(rfloat phi) { return phi < RL(0.0) ? phi + RL(TWO_PI_F) : phi; }

#ifdef HAS_TRIANGLES
inline void RS(dg_triangle)(const SurfaceData* sd, int tri, rfloat b1, rfloat b2, RS(DiffGeom)* g) {
    int4 idx = sd->tri_vidx[tri];
    __global const ShapeInfo* shp = &sd->shapes[idx.w];
    rfloat3 p0 = RS(r3_from4)(sd->vert_pos[idx.x]), p1 = RS(r3_from4)(sd->vert_pos[idx.y]), p2 = RS(r3_from4)(sd->vert_pos[idx.z]);
    rfloat b0 = RL(1.0) - b1 - b2;
    // Barycentric interpolation is exact to rounding wherever the triangle is, unlike o + t d.
    g->p = p0 * b0 + p1 * b1 + p2 * b2;
    rfloat3 e1 = p1 - p0, e2 = p2 - p0;
    rfloat3 ng = RS(rnormalize)(RS(rcross)(e1, e2));
    rfloat2 uv0 = (rfloat2)(RL(0.0), RL(0.0)), uv1 = (rfloat2)(RL(1.0), RL(0.0)), uv2 = (rfloat2)(RL(0.0), RL(1.0));
    if (shp->flags & SHAPE_HAS_UV) {
        float2 a = sd->vert_uv[idx.x], b = sd->vert_uv[idx.y], c = sd->vert_uv[idx.z];
        uv0 = (rfloat2)(a.x, a.y);
        uv1 = (rfloat2)(b.x, b.y);
        uv2 = (rfloat2)(c.x, c.y);
    }
    g->uv = uv0 * b0 + uv1 * b1 + uv2 * b2;
    rfloat2 duv1 = uv1 - uv0, duv2 = uv2 - uv0;
    rfloat det = duv1.x * duv2.y - duv1.y * duv2.x;
    // A uv map that degenerates on this triangle: use the per-triangle default parameterization
    // (Mitsuba SMS does the same for meshes without texture coordinates).
    if (!(r_abs(det) > RL(1e-12))) {
        duv1 = (rfloat2)(RL(1.0), RL(0.0));
        duv2 = (rfloat2)(RL(0.0), RL(1.0));
        det = RL(1.0);
    }
    rfloat inv = RL(1.0) / det;
    // Solve [e1 e2] = [dpdu dpdv] [duv1 duv2] for the position partials.
    g->dpdu = (e1 * duv2.y - e2 * duv1.y) * inv;
    g->dpdv = (e2 * duv1.x - e1 * duv2.x) * inv;
    if (shp->flags & SHAPE_HAS_NORMALS) {
        rfloat3 n0 = RS(r3_from4)(sd->vert_n[idx.x]), n1 = RS(r3_from4)(sd->vert_n[idx.y]), n2 = RS(r3_from4)(sd->vert_n[idx.z]);
        rfloat3 n = n0 * b0 + n1 * b1 + n2 * b2;
        rfloat inv_len = RL(1.0) / RS(rlen)(n);
        rfloat3 ns = n * inv_len;
        // d(n/|n|)/du = (I - ns ns^T) (dn/du) / |n|, dn/du from the same linear solve as dpdu.
        rfloat3 dn1 = n1 - n0, dn2 = n2 - n0;
        rfloat3 dndu = (dn1 * duv2.y - dn2 * duv1.y) * inv;
        rfloat3 dndv = (dn2 * duv1.x - dn1 * duv2.x) * inv;
        g->dndu = (dndu - ns * RS(rdot)(ns, dndu)) * inv_len;
        g->dndv = (dndv - ns * RS(rdot)(ns, dndv)) * inv_len;
        g->ns = ns;
        // The geometric normal on the side of the interpolated one, as the mesh's author meant.
        if (RS(rdot)(ng, ns) < RL(0.0)) ng = -ng;
    } else {
        g->ns = ng;
        g->dndu = (rfloat3)(RL(0.0));
        g->dndv = (rfloat3)(RL(0.0));
    }
    if (shp->flags & SHAPE_FLIP_NORMALS) {
        ng = -ng;
        g->ns = -g->ns;
        g->dndu = -g->dndu;
        g->dndv = -g->dndv;
    }
    g->ng = ng;
    g->shape = idx.w;
}
#endif

// hu, hv: the local parameters the traversal reports (rectangle/disk: local x, y); p_hit: the
// hit point, which curved shapes project back onto their exact surface.
inline void RS(dg_analytic)(const SurfaceData* sd, int a, rfloat3 p_hit, rfloat hu, rfloat hv, RS(DiffGeom)* g) {
    __global const AnalyticPrim* ap = &sd->analytic[a];
    rfloat3 c = RS(r3_from4)(ap->center);
    rfloat3 ax = RS(r3_from4)(ap->ax), ay = RS(r3_from4)(ap->ay), az = RS(r3_from4)(ap->az);
    rfloat nsign = (sd->shapes[ap->shape].flags & SHAPE_FLIP_NORMALS) ? RL(-1.0) : RL(1.0);
    g->shape = ap->shape;
    g->dndu = (rfloat3)(RL(0.0));
    g->dndv = (rfloat3)(RL(0.0));
    switch (ap->kind) {
#ifdef HAS_RECTANGLE
    case SHAPE_RECTANGLE:
        g->p = c + ax * hu + ay * hv;
        g->uv = (rfloat2)(RL(0.5) * (hu + RL(1.0)), RL(0.5) * (hv + RL(1.0)));
        g->dpdu = ax * RL(2.0);
        g->dpdv = ay * RL(2.0);
        g->ng = az * nsign;
        break;
#endif
#ifdef HAS_DISK
    case SHAPE_DISK: {
        g->p = c + ax * hu + ay * hv;
        rfloat r = r_sqrt(hu * hu + hv * hv);
        g->uv = (rfloat2)(r, RS(wrap_phi)(r_atan2(hv, hu)) * RL(INV_TWO_PI_F));
        rfloat inv_r = r > RL(0.0) ? RL(1.0) / r : RL(0.0);
        g->dpdu = (ax * hu + ay * hv) * inv_r;
        g->dpdv = (ay * hu - ax * hv) * RL(TWO_PI_F);
        g->ng = az * nsign;
        break;
    }
#endif
#ifdef HAS_SPHERE
    case SHAPE_SPHERE: {
        rfloat r = (rfloat)ap->center.w;
        rfloat3 q = RS(rnormalize)(p_hit - c);
        g->p = c + q * r;
        rfloat lx = RS(rdot)(q, ax), ly = RS(rdot)(q, ay), lz = RS(rdot)(q, az);
        rfloat rxy = r_sqrt(lx * lx + ly * ly);
        g->uv = (rfloat2)(RS(wrap_phi)(r_atan2(ly, lx)) * RL(INV_TWO_PI_F), r_acos(RS(rclamp)(lz, RL(-1.0), RL(1.0))) * RL(INV_PI_F));
        g->dpdu = (ay * lx - ax * ly) * (RL(TWO_PI_F) * r);
        // At the poles any tangent keeps the frame defined (Mitsuba does the same).
        g->dpdv = rxy > RL(0.0) ? (ax * (lz * lx / rxy) + ay * (lz * ly / rxy) - az * rxy) * (RL(PI_F) * r) : ax;
        g->ng = q * nsign;
        g->dndu = g->dpdu * (nsign / r);
        g->dndv = g->dpdv * (nsign / r);
        break;
    }
#endif
#ifdef HAS_CYLINDER
    case SHAPE_CYLINDER: {
        rfloat r = (rfloat)ap->center.w, len = (rfloat)ap->az.w;
        rfloat3 pw = p_hit - c;
        rfloat lz = RS(rdot)(pw, az);
        rfloat3 q = RS(rnormalize)(pw - az * lz);
        g->p = c + az * lz + q * r;
        rfloat lx = RS(rdot)(q, ax), ly = RS(rdot)(q, ay);
        g->uv = (rfloat2)(RS(wrap_phi)(r_atan2(ly, lx)) * RL(INV_TWO_PI_F), lz / len);
        g->dpdu = (ay * lx - ax * ly) * (RL(TWO_PI_F) * r);
        g->dpdv = az * len;
        g->ng = q * nsign;
        g->dndu = g->dpdu * (nsign / r);
        break;
    }
#endif
    default:
        g->p = p_hit;
        g->uv = (rfloat2)(RL(0.0), RL(0.0));
        g->dpdu = ax;
        g->dpdv = ay;
        g->ng = az;
        break;
    }
    g->ns = g->ng;
}

// Differential geometry of primitive `prim` at local hit parameters (hu, hv) (triangles:
// barycentrics of v1, v2) or, for curved shapes, at the hit point p_hit.
inline void RS(diffgeom)(const SurfaceData* sd, int prim, rfloat3 p_hit, rfloat hu, rfloat hv, RS(DiffGeom)* g) {
    g->prim = prim;
#ifdef HAS_TRIANGLES
    if (prim < sd->num_triangles) {
        RS(dg_triangle)(sd, prim, hu, hv, g);
        return;
    }
#endif
    RS(dg_analytic)(sd, prim - sd->num_triangles, p_hit, hu, hv, g);
}

// The hit point on primitive h->prim of the ray from o along d, and its local parameters, in the
// current precision. The traversal (float, from the offset origin o_trace) only decides which
// primitive is hit; the intersection with that primitive is recomputed from the true origin o.
// Otherwise the point would sit on the offset ray, 2^-20 of the origin's coordinates off the ray
// the walk means (geometry/ray.h): a bias of the walk's fixed point that is 1e-2 at 1e4 from
// the world origin, and the float64 walk would be limited by float ray casting. Where the
// recomputation finds no hit (a grazing ray that the float traversal saw touch), the
// traversal's own hit stays.
inline void RS(hit_point)(const SurfaceData* sd, const Hit* h, rfloat3 o_trace, rfloat3 o, rfloat3 d, rfloat3* p, rfloat* hu, rfloat* hv) {
    *hu = (rfloat)h->u;
    *hv = (rfloat)h->v;
    *p = o_trace + d * (rfloat)h->t;
#ifdef HAS_TRIANGLES
    if (h->prim < sd->num_triangles) {
        int4 idx = sd->tri_vidx[h->prim];
        rfloat3 p0 = RS(r3_from4)(sd->vert_pos[idx.x]), p1 = RS(r3_from4)(sd->vert_pos[idx.y]), p2 = RS(r3_from4)(sd->vert_pos[idx.z]);
        rfloat3 e1 = p1 - p0, e2 = p2 - p0, pv = RS(rcross)(d, e2);
        rfloat det = RS(rdot)(e1, pv);
        if (r_abs(det) > RL(0.0)) {
            rfloat3 tv = o - p0, qv = RS(rcross)(tv, e1);
            rfloat inv = RL(1.0) / det;
            *hu = RS(rdot)(tv, pv) * inv;
            *hv = RS(rdot)(d, qv) * inv;
            *p = o + d * (RS(rdot)(e2, qv) * inv);
        }
        return;
    }
#endif
    __global const AnalyticPrim* ap = &sd->analytic[h->prim - sd->num_triangles];
    rfloat3 c = RS(r3_from4)(ap->center), az = RS(r3_from4)(ap->az);
    if (ap->kind == SHAPE_RECTANGLE || ap->kind == SHAPE_DISK) {
        rfloat dn = RS(rdot)(az, d);
        if (r_abs(dn) > RL(0.0)) {
            // Relative to the centre first: o - c and the short d t keep their precision far
            // from the world origin, where o + d t would not.
            rfloat3 q = (o - c) + d * (RS(rdot)(az, c - o) / dn);
#ifdef REAL_DOUBLE
            // Local coordinates from the dual basis of the axes themselves, computed in double:
            // the float32 inv_x, inv_y rows would distort them by 1e-8 relative, a floor the
            // float64 walk's residual cannot get under.
            rfloat3 ax = RS(r3_from4)(ap->ax), ay = RS(r3_from4)(ap->ay);
            rfloat gxx = RS(rdot)(ax, ax), gxy = RS(rdot)(ax, ay), gyy = RS(rdot)(ay, ay);
            rfloat qx = RS(rdot)(ax, q), qy = RS(rdot)(ay, q), ig = RL(1.0) / (gxx * gyy - gxy * gxy);
            *hu = (gyy * qx - gxy * qy) * ig;
            *hv = (gxx * qy - gxy * qx) * ig;
#else
            *hu = RS(rdot)(RS(r3_from4)(ap->inv_x), q);
            *hv = RS(rdot)(RS(r3_from4)(ap->inv_y), q);
#endif
            *p = c + q;
        }
        return;
    }
    // Sphere and cylinder: the quadratic |q_perp(t)|^2 = r^2 in the components that matter,
    // solved in the form that avoids cancellation; the root nearest the traversal's hit is kept.
    rfloat r = (rfloat)ap->center.w;
    rfloat3 oc = o - c, dd = d;
    if (ap->kind == SHAPE_CYLINDER) {
        oc = oc - az * RS(rdot)(oc, az);
        dd = d - az * RS(rdot)(d, az);
    }
    rfloat a = RS(rdot)(dd, dd);
    if (!(a > RL(0.0))) return;
    rfloat b = RS(rdot)(oc, dd);
    // discriminant as r^2 - |oc - (oc.dd/a) dd|^2 (times a): no catastrophic cancellation far away
    rfloat3 perp = oc - dd * (b / a);
    rfloat disc = a * (r * r - RS(rdot)(perp, perp));
    if (disc < RL(0.0)) return;
    rfloat q = -(b + r_copysign(r_sqrt(disc), b));
    rfloat t0 = q / a, t1 = (q != RL(0.0)) ? (RS(rdot)(oc, oc) - r * r) / q : t0;
    // The traversal's distance, measured from o instead of o_trace (d is unit).
    rfloat tf = (rfloat)h->t + RS(rdot)(o_trace - o, d);
    rfloat t = r_abs(t0 - tf) < r_abs(t1 - tf) ? t0 : t1;
    *p = o + d * t;
}
