// The specular manifold walk (Zeltner et al. 2020; Jakob and Marschner 2012), in the precision
// chosen by common/real.h: a chain of up to MAX_CHAIN specular vertices between a shading point
// x0 and a fixed light point xl (or, for a directional light, a fixed light direction), Newton
// iterations on the per-vertex constraints with a block-tridiagonal Jacobian, reprojection by
// re-tracing the chain from x0, and the generalized geometry term of a solution. manifold/manifold.h includes this file once, in float or (with
// WALK_FP64) in double, after the differential geometry of that precision; no #pragma once.
//
// Constraint (Zeltner et al. 2020's angle form): the angle difference between the outgoing direction and the scattered
// incoming direction, in spherical coordinates of a frame whose equator passes through the
// reference direction, so neither direction is ever near a pole, with the azimuth wrapped.
#include "common/real.h"

// ---- numerics (each relative, so that a scene scaled by 1e-3 or 1e3 walks the same) ----
// A pivot block whose determinant is below this fraction of its entries' product scale is
// singular: beyond it the Newton step is dominated by rounding.
#define WALK_DET_REL RL(1e-10)
// A segment shorter than this fraction of the scene radius has no direction worth the name.
#define WALK_MIN_SEGMENT_REL RL(1e-7)
// Step halving below this fraction of the full Newton step means the walk cannot progress.
#define WALK_MIN_BETA RL(1e-4)
// A converged vertex's remaining Newton step may be this many times the threshold's angle times
// its distance from the previous vertex: at a regular root it is below one (the Jacobian maps
// displacement to angle with gain ~2 / distance), so the factor only rejects the flat
// neighbourhoods of folds.
#define WALK_STEP_REL RL(10.0)
// |wi + eta wo| below this many ulps (per unit of 1 + eta) is rounding noise of the two unit
// directions, each good to ~2 ulps and moved by as much again by the vertex's own rounding: the
// half vector has no direction (x0, the vertex and the light collinear, the light behind).
#define WALK_HALFVECTOR_MIN_ULPS RL(8.0)
// A Newton step shorter than this many units in the last place of its vertex's coordinates
// cannot reach a better representable point: the walk has converged as far as the precision of
// the positions allows. Far from the world origin (a scene translated by 1e4: float32 positions
// on a 1e-3 grid) the threshold's angle is finer than that grid and would otherwise never be met.
// Where segments are about as long as the coordinates are large, 4 ulps move a constraint by
// ~1e-6 at most, below the threshold: the rule only fires where the threshold asks for more than
// the positions resolve. Two ulps are rounding noise, so the rule needs twice that.
#define WALK_RESOLUTION_ULPS RL(4.0)
// Two first vertices this many ulps of their coordinates apart are one solution (twice
// WALK_RESOLUTION_ULPS: each walk stops within it of the root); sms_core.h's SMS_ROOT_ULPS.
#define WALK_ROOT_ULPS RL(8.0)
// Offset of the origins of a chain's rays, relative to the largest coordinate. The offset moves
// the ray off its line by as much, and far from the origin that is no longer small against the
// casters (2^-20 of 1e5 is 0.12 units: rays aimed below a ring's rim passed over it, and float64
// walks lost 5 % of the caustic at 1e5). Float64 walks compute their vertices in double and need
// only clear the float32 traversal's few-ulp error: 2^-22 (2 to 4 ulps); float32 walks keep the
// rays' common RAY_OFFSET_REL. Only rays leaving a triangle are offset (spawn_ray_origin).
#undef WALK_RAY_OFFSET_REL
#ifdef REAL_DOUBLE
#define WALK_RAY_OFFSET_REL 0x1p-22f
#else
#define WALK_RAY_OFFSET_REL RAY_OFFSET_REL
#endif

typedef struct {
    rfloat3 p, gn, n, s, t;
    rfloat3 dp_du, dp_dv;
    rfloat3 dn_du, dn_dv, ds_du, ds_dv, dt_du, dt_dv;
    rfloat3 o;   // offset normal in the local (s, t, n) frame: (0, 0, 1) on smooth surfaces
    rfloat eta;  // 1: reflection (conductor); otherwise the relative IOR int/ext (dielectric)
    float2 uv;
    int shape, prim, material;
} RS(MVertex);

typedef struct {
    RS(MVertex) v[MAX_CHAIN];
    // The first vertex's root as the last Newton step predicts it (v[0].p until a walk converges):
    // walks that converge to one root stop up to the convergence test's step bound apart, their
    // predictions agree to its square, so solutions are told apart by it (sms_core.h).
    rfloat3 root;
    int k;  // vertices in the chain
} RS(Chain);

// 2x2 matrices as (m00, m01, m10, m11), rows = the two constraint components, columns = (u, v).
inline rfloat RS(m2_det)(rfloat4 m) { return m.x * m.w - m.y * m.z; }
inline rfloat4 RS(m2_mul)(rfloat4 a, rfloat4 b) {
    return (rfloat4)(a.x * b.x + a.y * b.z, a.x * b.y + a.y * b.w, a.z * b.x + a.w * b.z, a.z * b.y + a.w * b.w);
}
inline rfloat2 RS(m2_apply)(rfloat4 m, rfloat2 v) { return (rfloat2)(m.x * v.x + m.y * v.y, m.z * v.x + m.w * v.y); }
inline bool RS(m2_inverse)(rfloat4 m, rfloat4* inv) {
    rfloat det = RS(m2_det)(m);
    rfloat scale = r_abs(m.x * m.w) + r_abs(m.y * m.z);
    if (!(r_abs(det) > WALK_DET_REL * scale) || !(scale > RL(0.0))) return false;
    rfloat id = RL(1.0) / det;
    *inv = (rfloat4)(m.w * id, -m.y * id, -m.z * id, m.x * id);
    return true;
}

// ---- the shading frame of a vertex and its derivatives (second derivatives of p ignored) ----
#ifdef REAL_DOUBLE
// Double-precision twin of base_frame_derivs (geometry/frame.h), for vertices without a normal map.
inline void RS(base_frame)(rfloat3 n, rfloat3 dpdu, rfloat3 dndu, rfloat3 dndv, RS(MVertex)* v) {
    v->n = n;
    v->dn_du = dndu;
    v->dn_dv = dndv;
    rfloat n_dp = RS(rdot)(n, dpdu);
    rfloat3 st = dpdu - n * n_dp;
    rfloat l = RS(rlen)(st);
    if (!(l > RL(1e-12) * RS(rlen)(dpdu))) {
        float3 s, t;
        v3_basis(RS(r3_to_f3)(n), &s, &t);
        v->s = RS(r3_from3)(s);
        v->t = RS(rcross)(n, v->s);
        v->ds_du = n * -RS(rdot)(v->s, dndu);
        v->ds_dv = n * -RS(rdot)(v->s, dndv);
        v->dt_du = n * -RS(rdot)(v->t, dndu);
        v->dt_dv = n * -RS(rdot)(v->t, dndv);
        return;
    }
    rfloat3 s = st / l;
    v->s = s;
    v->t = RS(rcross)(n, s);
    rfloat3 dst_du = -dndu * n_dp - n * RS(rdot)(dndu, dpdu);
    rfloat3 dst_dv = -dndv * n_dp - n * RS(rdot)(dndv, dpdu);
    v->ds_du = (dst_du - s * RS(rdot)(s, dst_du)) / l;
    v->ds_dv = (dst_dv - s * RS(rdot)(s, dst_dv)) / l;
    v->dt_du = RS(rcross)(dndu, s) + RS(rcross)(n, v->ds_du);
    v->dt_dv = RS(rcross)(dndv, s) + RS(rcross)(n, v->ds_dv);
}
#endif

inline void RS(vertex_frame_from_nm)(const NMFrame* f, RS(MVertex)* v) {
    v->n = RS(r3_from3)(f->n);
    v->s = RS(r3_from3)(f->s);
    v->t = RS(r3_from3)(f->t);
    v->dn_du = RS(r3_from3)(f->dn_du);
    v->dn_dv = RS(r3_from3)(f->dn_dv);
    v->ds_du = RS(r3_from3)(f->ds_du);
    v->ds_dv = RS(r3_from3)(f->ds_dv);
    v->dt_du = RS(r3_from3)(f->dt_du);
    v->dt_dv = RS(r3_from3)(f->dt_dv);
}

// Vertex at a hit of the ray from o along d, traced from the offset origin o_trace:
// differential geometry, frame (normal-mapped at the given smoothing, for two-stage walks), the scattering
// type. A twosided conductor faces the side the ray came from (a ring's caustic comes from its
// inside).
SIMD_SAFE_INLINE void RS(make_vertex)(const SceneData* sc, const Hit* h, rfloat3 o_trace, rfloat3 o, rfloat3 d, float smoothing, rfloat3 offset,
                            RS(MVertex)* v) {
    RS(DiffGeom) g;
    rfloat3 p_hit;
    rfloat hu, hv;
    RS(hit_point)(&sc->surf, h, o_trace, o, d, &p_hit, &hu, &hv);
    RS(diffgeom)(&sc->surf, h->prim, p_hit, hu, hv, &g);
    __global const ShapeInfo* shp = &sc->surf.shapes[g.shape];
    __global const Material* m = &sc->materials[shp->material];
    v->p = g.p;
    v->gn = g.ng;
    v->dp_du = g.dpdu;
    v->dp_dv = g.dpdv;
    v->uv = (float2)((float)g.uv.x, (float)g.uv.y);
    v->shape = g.shape;
    v->prim = g.prim;
    v->material = shp->material;
    v->o = offset;
    bool dielectric = m->kind == MAT_DIELECTRIC || m->kind == MAT_ROUGHDIELECTRIC;
    v->eta = dielectric ? (rfloat)m->eta.x : RL(1.0);
    rfloat3 ns = g.ns, dndu = g.dndu, dndv = g.dndv;
    bool twosided = !dielectric && (m->flags & MAT_TWOSIDED);
#ifdef HAS_NORMALMAP
    if (m->normalmap >= 0) {
        // The map perturbs the surface's own normal, and a twosided reflector then faces the side
        // the ray came from with that perturbed normal: the path tracer's shading frame and
        // bsdf_flip_side, and Mitsuba 3's normalmap(twosided(...)), as the reference scene nests
        // them. Flipping the base normal before mapping (as for unmapped shapes below) mirrors
        // the map's slopes seen from the back into another normal field, and a direction below
        // the mapped normal but above the geometric surface got no reflection.
        NMFrame f;
        nm_frame(sc->nm_infos, sc->nm_texels, m->normalmap, v->uv, smoothing, RS(r3_to_f3)(ns), RS(r3_to_f3)(g.dpdu),
                 RS(r3_to_f3)(g.dpdv), RS(r3_to_f3)(dndu), RS(r3_to_f3)(dndv), &f);
        RS(vertex_frame_from_nm)(&f, v);
        if (twosided && RS(rdot)(v->n, d) > RL(0.0)) {
            // (s, -t, -n): right-handed, the same reflection, the Fresnel cosine of the side seen.
            v->n = -v->n;
            v->dn_du = -v->dn_du;
            v->dn_dv = -v->dn_dv;
            v->t = -v->t;
            v->dt_du = -v->dt_du;
            v->dt_dv = -v->dt_dv;
        }
        if (twosided && RS(rdot)(v->gn, d) > RL(0.0)) v->gn = -v->gn;
        return;
    }
#endif
    if (twosided && RS(rdot)(ns, d) > RL(0.0)) {
        ns = -ns;
        dndu = -dndu;
        dndv = -dndv;
        v->gn = -v->gn;
    }
#ifdef REAL_DOUBLE
    RS(base_frame)(ns, g.dpdu, dndu, dndv, v);
#else
    NMFrame f;
    base_frame_derivs(ns, g.dpdu, dndu, dndv, &f);
    RS(vertex_frame_from_nm)(&f, v);
#endif
}

// World offset normal m = ox s + oy t + oz n and its derivatives.
inline rfloat3 RS(offset_normal)(const RS(MVertex)* v, rfloat3* dm_du, rfloat3* dm_dv) {
    *dm_du = v->ds_du * v->o.x + v->dt_du * v->o.y + v->dn_du * v->o.z;
    *dm_dv = v->ds_dv * v->o.x + v->dt_dv * v->o.y + v->dn_dv * v->o.z;
    return v->s * v->o.x + v->t * v->o.y + v->n * v->o.z;
}

// ---- scattering T(w) about the normal m and its derivative along (dw, dm) ----
// w points away from the surface. Reflection when eta == 1, else refraction through the
// interface of relative IOR eta (int/ext), from whichever side w is on. False on TIR.
inline bool RS(scatter)(rfloat3 w, rfloat3 m, rfloat eta, rfloat3 dw, rfloat3 dm, rfloat3* t_out, rfloat3* dt_out) {
    rfloat c = RS(rdot)(w, m);
    rfloat dc = RS(rdot)(dw, m) + RS(rdot)(w, dm);
    if (eta == RL(1.0)) {
        *t_out = m * (RL(2.0) * c) - w;
        *dt_out = (m * dc + dm * c) * RL(2.0) - dw;
        return true;
    }
#if defined(HAS_DIELECTRIC) || defined(HAS_ROUGHDIELECTRIC)
    rfloat3 mp = m, dmp = dm;
    rfloat e = RL(1.0) / eta;
    if (c < RL(0.0)) {
        mp = -m;
        dmp = -dm;
        e = eta;
        c = -c;
        dc = -dc;
    }
    rfloat k = RL(1.0) - e * e * (RL(1.0) - c * c);
    if (!(k > RL(0.0))) return false;
    rfloat sk = r_sqrt(k);
    *t_out = -(w - mp * c) * e - mp * sk;
    // dk = 2 e^2 c dc; d sqrt(k) = e^2 c dc / sqrt(k): singular only at the TIR boundary, where
    // k > 0 has already been required.
    *dt_out = -(dw - mp * dc - dmp * c) * e - dmp * sk - mp * (e * e * c * dc / sk);
    return true;
#else
    return false;  // eta != 1 only at dielectric vertices (make_vertex)
#endif
}

// Frame whose x axis is r (unit): z = r x a for the axis a of the vertex's shading frame (s, t, n)
// least aligned with r, so the spherical coordinates of directions near r have theta near pi/2
// and phi near 0, and the constraint turns with the scene (a rotated copy walks the same way).
inline void RS(constraint_frame)(rfloat3 r, const RS(MVertex)* v, rfloat3* ex, rfloat3* ey, rfloat3* ez) {
    rfloat as = r_abs(RS(rdot)(r, v->s)), at = r_abs(RS(rdot)(r, v->t)), an = r_abs(RS(rdot)(r, v->n));
    rfloat3 a = (as <= at && as <= an) ? v->s : (at <= an) ? v->t : v->n;
    *ex = r;
    *ez = RS(rnormalize)(RS(rcross)(r, a));
    *ey = RS(rcross)(*ez, r);
}

inline rfloat RS(wrap_pi)(rfloat a) {
    if (a > RL(PI_F)) return a - RL(TWO_PI_F);
    if (a < -RL(PI_F)) return a + RL(TWO_PI_F);
    return a;
}

// sph(a) - sph(b), (theta, phi) = (acos(w.ez), atan2(w.ey, w.ex)), phi wrapped into [-pi, pi].
// The theta difference is taken as asin(b.ez) - asin(a.ez), the same value without subtracting
// two angles near pi/2 (directions near the frame's x axis have w.ez near 0): in float that
// subtraction floors the constraint at the ulps of pi/2 (1.2e-7 each, and acos is good to a few),
// above what the positions resolve. asin(z) = atan2(z, sqrt(1 - z^2)) keeps to the walk's two
// transcendentals.
inline rfloat RS(asin_unit)(rfloat z) { return r_atan2(z, r_sqrt(r_max(RL(1.0) - z * z, RL(0.0)))); }

inline rfloat2 RS(sph_difference)(rfloat3 a, rfloat3 b, rfloat3 ex, rfloat3 ey, rfloat3 ez) {
    rfloat za = RS(rclamp)(RS(rdot)(a, ez), RL(-1.0), RL(1.0)), zb = RS(rclamp)(RS(rdot)(b, ez), RL(-1.0), RL(1.0));
    rfloat dphi = r_atan2(RS(rdot)(a, ey), RS(rdot)(a, ex)) - r_atan2(RS(rdot)(b, ey), RS(rdot)(b, ex));
    return (rfloat2)(RS(asin_unit)(zb) - RS(asin_unit)(za), RS(wrap_pi)(dphi));
}

// d sph(w)[dw]: theta' = -(dw.ez) / sqrt(1 - (w.ez)^2), phi' = (x dy - y dx) / (x^2 + y^2).
inline rfloat2 RS(dsph)(rfloat3 w, rfloat3 dw, rfloat3 ex, rfloat3 ey, rfloat3 ez) {
    rfloat z = RS(rdot)(w, ez), x = RS(rdot)(w, ex), y = RS(rdot)(w, ey);
    rfloat dx = RS(rdot)(dw, ex), dy = RS(rdot)(dw, ey), dz = RS(rdot)(dw, ez);
    return (rfloat2)(-dz / r_sqrt(r_max(RL(1.0) - z * z, R_EPS)), (x * dy - y * dx) / r_max(x * x + y * y, R_EPS));
}


// Constraint of one vertex: value C and the 2x2 blocks with respect to the previous vertex (A),
// itself (B) and the next (N). prev_dp / next_dp: the neighbours' position partials (zero for a
// fixed endpoint). next_dir: xn is no point but the unit direction toward a light at infinity
// (a directional light): wo is fixed, so moving the vertex leaves it, and dpn_du / dpn_dv are
// unit tangents of that direction (N = dC/d(direction)). Returns a failure code (0 = fine).
#define WALK_OK 0
#define WALK_MISSED 1
#define WALK_SINGULAR 2
#define WALK_TIR 3
#define WALK_NO_PROGRESS 4
#define WALK_BUDGET 5
#define WALK_WRONG_EVENT 6
#define WALK_DEGENERATE 7
#define WALK_OCCLUDED 8
#define WALK_OTHER_SHAPE 9
#define WALK_NUM_CAUSES 10
// Not failures of the walk: its solution's path would exceed max_depth (sms_core.h); its Newton
// prediction reached a solution the caller already holds (WalkParams.known_*).
#define WALK_TOO_DEEP 10
#define WALK_DUPLICATE 11
// A failure, counted as WALK_NO_PROGRESS and apart (sms_core.h): the residual has not reached a
// new low for WalkParams.stall_steps iterations.
#define WALK_STALLED 12

SIMD_SAFE_INLINE int RS(vertex_constraint)(const RS(MVertex)* v, rfloat3 xp, rfloat3 dpp_du, rfloat3 dpp_dv, rfloat3 xn, rfloat3 dpn_du,
                                 rfloat3 dpn_dv, bool next_dir, bool halfvector, rfloat min_seg, rfloat2* C, rfloat4* A, rfloat4* B, rfloat4* N) {
    rfloat3 dp = xp - v->p, dq = next_dir ? xn : xn - v->p;
    rfloat li = RS(rlen)(dp), lo = RS(rlen)(dq);  // a direction's lo is 1 to rounding
    // Nor has a segment within two ulps of the vertex's coordinates (far from the origin).
    min_seg = r_max(min_seg, RL(2.0) * R_EPS * RS(rmax_abs)(v->p));
    if (!(li > min_seg) || !(next_dir || lo > min_seg)) return WALK_DEGENERATE;
    rfloat3 wi = dp / li, wo = dq / lo;
    rfloat3 dm_du, dm_dv;
    rfloat3 m = RS(offset_normal)(v, &dm_du, &dm_dv);
    // Derivatives of wi, wo along the six parameters: own u, own v, prev u, prev v, next u, next v.
    rfloat3 dwi[6], dwo[6], dmm[6];
    rfloat3 z = (rfloat3)(RL(0.0));
    dwi[0] = -(v->dp_du - wi * RS(rdot)(wi, v->dp_du)) / li;
    dwi[1] = -(v->dp_dv - wi * RS(rdot)(wi, v->dp_dv)) / li;
    dwo[0] = next_dir ? z : -(v->dp_du - wo * RS(rdot)(wo, v->dp_du)) / lo;
    dwo[1] = next_dir ? z : -(v->dp_dv - wo * RS(rdot)(wo, v->dp_dv)) / lo;
    dwi[2] = (dpp_du - wi * RS(rdot)(wi, dpp_du)) / li;
    dwi[3] = (dpp_dv - wi * RS(rdot)(wi, dpp_dv)) / li;
    dwo[2] = z;
    dwo[3] = z;
    dwi[4] = z;
    dwi[5] = z;
    dwo[4] = (dpn_du - wo * RS(rdot)(wo, dpn_du)) / lo;
    dwo[5] = (dpn_dv - wo * RS(rdot)(wo, dpn_dv)) / lo;
    dmm[0] = dm_du;
    dmm[1] = dm_dv;
    dmm[2] = dmm[3] = dmm[4] = dmm[5] = z;
    rfloat2 dc[6];
    if (halfvector) {
        // h = sign (wi + eta' wo) / |.| (generalized half vector); eta' inverted when wi is on the back side.
        rfloat eta = v->eta;
        if (eta != RL(1.0) && RS(rdot)(wi, v->gn) < RL(0.0)) eta = RL(1.0) / eta;
        rfloat sign = eta == RL(1.0) ? RL(1.0) : RL(-1.0);
        rfloat3 ht = (wi + wo * eta) * sign;
        rfloat hl = RS(rlen)(ht);
        if (!(hl > WALK_HALFVECTOR_MIN_ULPS * R_EPS * (RL(1.0) + eta))) return WALK_SINGULAR;
        rfloat3 h = ht / hl;
        *C = (rfloat2)(RS(rdot)(h, v->s) - v->o.x, RS(rdot)(h, v->t) - v->o.y);
        for (int j = 0; j < 6; ++j) {
            rfloat3 dht = (dwi[j] + dwo[j] * eta) * sign;
            rfloat3 dh = (dht - h * RS(rdot)(h, dht)) / hl;
            dc[j] = (rfloat2)(RS(rdot)(v->s, dh), RS(rdot)(v->t, dh));
        }
        dc[0] += (rfloat2)(RS(rdot)(v->ds_du, h), RS(rdot)(v->dt_du, h));
        dc[1] += (rfloat2)(RS(rdot)(v->ds_dv, h), RS(rdot)(v->dt_dv, h));
    } else {
        rfloat3 tdir, tmp;
        bool primary = RS(scatter)(wi, m, v->eta, z, z, &tdir, &tmp);
        if (!primary && !RS(scatter)(wo, m, v->eta, z, z, &tdir, &tmp)) return WALK_TIR;
        rfloat3 r = primary ? wo : wi;
        rfloat3 ex, ey, ez;
        RS(constraint_frame)(r, v, &ex, &ey, &ez);
        *C = RS(sph_difference)(r, tdir, ex, ey, ez);
        for (int j = 0; j < 6; ++j) {
            rfloat3 dt;
            if (primary) {
                RS(scatter)(wi, m, v->eta, dwi[j], dmm[j], &tmp, &dt);
                dc[j] = RS(dsph)(wo, dwo[j], ex, ey, ez) - RS(dsph)(tdir, dt, ex, ey, ez);
            } else {
                RS(scatter)(wo, m, v->eta, dwo[j], dmm[j], &tmp, &dt);
                dc[j] = RS(dsph)(wi, dwi[j], ex, ey, ez) - RS(dsph)(tdir, dt, ex, ey, ez);
            }
        }
    }
    *B = (rfloat4)(dc[0].x, dc[1].x, dc[0].y, dc[1].y);
    *A = (rfloat4)(dc[2].x, dc[3].x, dc[2].y, dc[3].y);
    *N = (rfloat4)(dc[4].x, dc[5].x, dc[4].y, dc[5].y);
    return WALK_OK;
}

// Constraints of the whole chain x0 -> v[0..k) -> xl. light_du/light_dv: tangents of the light
// point when its derivative block is wanted (geometry term), else zero. xl_dir: xl is the unit
// direction toward a directional light (then light_du/light_dv are unit tangents of it).
typedef struct {
    rfloat2 C[MAX_CHAIN];
    rfloat4 A[MAX_CHAIN], B[MAX_CHAIN], N[MAX_CHAIN];
} RS(ChainSystem);

SIMD_SAFE_INLINE int RS(chain_system)(const RS(Chain)* ch, rfloat3 x0, rfloat3 xl, bool xl_dir, rfloat3 light_du, rfloat3 light_dv, bool halfvector,
                            rfloat min_seg, RS(ChainSystem)* sys) {
    rfloat3 z = (rfloat3)(RL(0.0));
    for (int i = 0; i < ch->k; ++i) {
        const RS(MVertex)* v = &ch->v[i];
        rfloat3 xp = i == 0 ? x0 : ch->v[i - 1].p;
        rfloat3 pdu = i == 0 ? z : ch->v[i - 1].dp_du, pdv = i == 0 ? z : ch->v[i - 1].dp_dv;
        bool last = i == ch->k - 1;
        rfloat3 xn = last ? xl : ch->v[i + 1].p;
        rfloat3 ndu = last ? light_du : ch->v[i + 1].dp_du, ndv = last ? light_dv : ch->v[i + 1].dp_dv;
        int err = RS(vertex_constraint)(v, xp, pdu, pdv, xn, ndu, ndv, last && xl_dir, halfvector, min_seg, &sys->C[i], &sys->A[i], &sys->B[i], &sys->N[i]);
        if (err != WALK_OK) return err;
    }
    return WALK_OK;
}

// Solves J x = r for the block-tridiagonal J (diagonal B, sub-diagonal A, super-diagonal N) by
// block elimination (Thomas algorithm on 2x2 blocks). False when a pivot block is singular.
SIMD_SAFE_INLINE bool RS(solve_chain)(const RS(ChainSystem)* sys, int k, const rfloat2* r, rfloat2* x) {
    rfloat4 inv_piv[MAX_CHAIN];
    rfloat2 y[MAX_CHAIN];
    rfloat4 piv = sys->B[0];
    if (!RS(m2_inverse)(piv, &inv_piv[0])) return false;
    y[0] = r[0];
    for (int i = 1; i < k; ++i) {
        // T_i = A_i piv_{i-1}^-1; piv_i = B_i - T_i N_{i-1}; y_i = r_i - T_i y_{i-1}
        rfloat4 t = RS(m2_mul)(sys->A[i], inv_piv[i - 1]);
        piv = sys->B[i] - RS(m2_mul)(t, sys->N[i - 1]);
        if (!RS(m2_inverse)(piv, &inv_piv[i])) return false;
        y[i] = r[i] - RS(m2_apply)(t, y[i - 1]);
    }
    x[k - 1] = RS(m2_apply)(inv_piv[k - 1], y[k - 1]);
    for (int i = k - 2; i >= 0; --i) x[i] = RS(m2_apply)(inv_piv[i], y[i] - RS(m2_apply)(sys->N[i], x[i + 1]));
    return true;
}

// ---- tracing a chain: seeding, and reprojection of each Newton step onto the surfaces ----
// Rays are cast in float through the BVH; the hit primitive's differential geometry is then
// evaluated in the walk's precision.
typedef struct {
    int shapes[MAX_CHAIN];  // required shape per vertex (reprojection), -1 = any caster
    rfloat3 offsets[MAX_CHAIN];
    float smoothing;
    int k;                  // vertices to trace; 0 = as many as the casters give (seeding)
} RS(ChainSpec);

inline bool RS(is_chain_shape)(const SceneData* sc, int shape, int index) {
    int f = sc->surf.shapes[shape].flags;
    return index == 0 ? (f & SHAPE_CASTER) != 0 : (f & (SHAPE_CASTER | SHAPE_BOUNCER)) != 0;
}

SIMD_SAFE_INLINE int RS(trace_chain)(const SceneData* sc, rfloat3 x0, vec3 x0_ng, int x0_prim, rfloat3 dir, const RS(ChainSpec)* spec, RS(Chain)* ch) {
    bool seeding = spec->k == 0;
    int want = seeding ? MAX_CHAIN : spec->k;
    float3 of = spawn_ray_origin(sc->geom.num_tris, x0_prim, RS(r3_to_f3)(x0), x0_ng, RS(r3_to_f3)(dir), WALK_RAY_OFFSET_REL);
    rfloat3 origin = x0;  // the true origin of the current segment (of is its offset copy)
    int skip = x0_prim;
    ch->k = 0;
    for (int i = 0; i < want; ++i) {
        Hit h;
        // A seed chain ends where its ray leaves the casters; a reprojected one must keep its
        // length and shapes.
        if (!trace_closest(&sc->geom, of, RS(r3_to_f3)(dir), INF_F, skip, &h)) return (seeding && i > 0) ? WALK_OK : WALK_MISSED;
        int shape = prim_shape(&sc->surf, h.prim);
        if (spec->shapes[i] >= 0 ? shape != spec->shapes[i] : !RS(is_chain_shape)(sc, shape, i))
            return (seeding && i > 0) ? WALK_OK : WALK_OTHER_SHAPE;
        rfloat3 ofr = RS(r3_from3)(of);
        RS(MVertex)* v = &ch->v[i];
        RS(make_vertex)(sc, &h, ofr, origin, dir, spec->smoothing, spec->offsets[i], v);
        ch->k = i + 1;
        if (i + 1 == want) break;
        rfloat3 dm_du, dm_dv, nd, tmp;
        rfloat3 z = (rfloat3)(RL(0.0));
        rfloat3 m = RS(offset_normal)(v, &dm_du, &dm_dv);
        if (!RS(scatter)(-dir, m, v->eta, z, z, &nd, &tmp)) return seeding ? WALK_OK : WALK_TIR;
        dir = RS(rnormalize)(nd);
        of = spawn_ray_origin(sc->geom.num_tris, v->prim, RS(r3_to_f3)(v->p), RS(r3_to_f3)(v->gn), RS(r3_to_f3)(dir), WALK_RAY_OFFSET_REL);
        origin = v->p;
        skip = v->prim;
    }
    ch->root = ch->v[0].p;
    return WALK_OK;
}

typedef struct {
    int max_iterations;
    rfloat threshold;   // on the norm of every vertex's constraint
    bool halfvector;
    rfloat min_seg;     // shortest admissible segment (absolute: relative constant x scene radius)
    // Solutions already found for this x0 (directions from x0 and chain lengths), or none.
    const vec3* known_dir;
    const int* known_k;
    int known_n;
    float known_threshold;  // same_solution's: 1 - cos of the angle between directions
    // Iterations in a row without a new lowest residual after which the walk has stalled
    // (WALK_STALLED); 0: never.
    int stall_steps;
} RS(WalkParams);

// After convergence: a dielectric vertex must refract and a conductor reflect, judged with the
// geometric normal (the half-vector form also converges to the wrong event type). A neighbour
// within WALK_ROOT_ULPS ulps of the vertex's coordinates of its tangent plane is on neither side
// as far as the positions tell (far from the origin a grazing segment's side is rounding), and
// does not decide.
SIMD_SAFE_INLINE bool RS(event_types_ok)(const RS(Chain)* ch, rfloat3 x0, rfloat3 xl, bool xl_dir) {
    for (int i = 0; i < ch->k; ++i) {
        const RS(MVertex)* v = &ch->v[i];
        rfloat3 xp = i == 0 ? x0 : ch->v[i - 1].p;
        bool to_dir = xl_dir && i == ch->k - 1;
        rfloat3 xn = i == ch->k - 1 ? xl : ch->v[i + 1].p;
        rfloat a = RS(rdot)(v->gn, xp - v->p), b = RS(rdot)(v->gn, to_dir ? xn : xn - v->p);
        rfloat res = WALK_ROOT_ULPS * R_EPS * RS(rmax_abs)(v->p);
        // A light direction is no position: its side is rounding only within the ulps of a unit vector.
        if (!(r_abs(a) > res) || !(r_abs(b) > (to_dir ? WALK_ROOT_ULPS * R_EPS : res))) continue;
        bool refracts = a * b < RL(0.0);
        if (refracts != (v->eta != RL(1.0))) return false;
    }
    return true;
}

// Every vertex's Newton step dx (in its (u, v)) is below the resolution of its coordinates.
SIMD_SAFE_INLINE bool RS(step_below_resolution)(const RS(Chain)* ch, const rfloat2* dx) {
    for (int i = 0; i < ch->k; ++i) {
        const RS(MVertex)* v = &ch->v[i];
        rfloat3 step = v->dp_du * dx[i].x + v->dp_dv * dx[i].y;
        rfloat coord = RS(rmax_abs)(v->p);
        if (!(RS(rlen)(step) <= WALK_RESOLUTION_ULPS * R_EPS * coord)) return false;
    }
    return true;
}

// Every vertex's full Newton step is within the residual threshold's angle seen from the
// previous vertex (times WALK_STEP_REL): at a regular root the step is about threshold x
// distance / 2, near a fold (a near-singular Jacobian) it is much longer.
SIMD_SAFE_INLINE bool RS(step_within_threshold)(const RS(Chain)* ch, rfloat3 x0, const rfloat2* dx, rfloat thr) {
    for (int i = 0; i < ch->k; ++i) {
        const RS(MVertex)* v = &ch->v[i];
        rfloat3 step = v->dp_du * dx[i].x + v->dp_dv * dx[i].y;
        rfloat3 prev = i == 0 ? x0 : ch->v[i - 1].p;
        if (!(RS(rlen)(step) <= WALK_STEP_REL * thr * RS(rlen)(v->p - prev))) return false;
    }
    return true;
}

// Whether the Newton step dx lands the first vertex on a known solution (within the threshold
// that tells solutions apart). Close to a regular root the prediction's error is quadratic in
// the step, so the walk would converge to that solution, and summing it again is refused
// anyway. Far from a root the prediction lands on a known direction only by chance, and then
// at most a solution within the uniqueness threshold of a known one (the same, by that rule)
// is given up for it.
SIMD_SAFE_INLINE bool RS(predicts_known)(const RS(Chain)* ch, rfloat3 x0, const rfloat2* dx, const RS(WalkParams)* wp) {
    if (wp->known_n == 0) return false;
    const RS(MVertex)* v0 = &ch->v[0];
    rfloat3 p = v0->p - (v0->dp_du * dx[0].x + v0->dp_dv * dx[0].y);
    vec3 d = v3_normalize(RS(r3_to_f3)(p - x0));
    // Within the resolution of the positions the prediction is the known solution too (the
    // identity rule of the caller, sms_core.h: WALK_ROOT_ULPS ulps of the coordinates).
    rfloat dist = RS(rlen)(p - x0);
    rfloat coord = r_max(RS(rmax_abs)(p), RS(rmax_abs)(x0));
    float res = dist > RL(0.0) ? (float)(WALK_ROOT_ULPS * R_EPS * coord / dist) : INF_F;
    for (int j = 0; j < wp->known_n; ++j) {
        vec3 e = wp->known_dir[j];
        if (wp->known_k[j] == ch->k && v3_len2(d - e) < m_max(2.0f * wp->known_threshold, res * res)) return true;
    }
    return false;
}

// The square of the largest vertex constraint's norm (what converged() compares with the threshold).
SIMD_SAFE_INLINE rfloat RS(residual2)(const RS(ChainSystem)* sys, int k) {
    rfloat r = RL(0.0);
    for (int i = 0; i < k; ++i) r = r_max(r, sys->C[i].x * sys->C[i].x + sys->C[i].y * sys->C[i].y);
    return r;
}

SIMD_SAFE_INLINE bool RS(converged)(const RS(ChainSystem)* sys, int k, rfloat thr) {
    for (int i = 0; i < k; ++i)
        if (!(RS(rdot)((rfloat3)(sys->C[i].x, sys->C[i].y, RL(0.0)), (rfloat3)(sys->C[i].x, sys->C[i].y, RL(0.0))) < thr * thr)) return false;
    return true;
}

// Newton walk on the chain `ch` (traced from x0 by the caller) toward the light point xl (xl_dir:
// the light direction xl). The step moves the first vertex in its (u, v) parameters; reprojection
// re-traces the whole chain from x0, so the shapes stay those of the start chain. A failed
// reprojection halves the step (one iteration each); a successful one lets it grow back.
// Convergence is tested before every step, so a start that already satisfies the constraints
// succeeds with zero iterations, and after the last allowed step; a Newton step below the
// resolution of the positions, once taken, is convergence too (WALK_RESOLUTION_ULPS). With
// wp->stall_steps, a walk whose residual has not reached a new low in that many iterations stops
// (WALK_STALLED): near a regular root Newton's residual falls at every step, near a fold to about a
// quarter at each, and a walk toward no solution wanders. Returns a WALK_* cause; *iterations
// counts the steps tried.
SIMD_SAFE_INLINE int RS(walk)(const SceneData* sc, rfloat3 x0, vec3 x0_ng, int x0_prim, rfloat3 xl, bool xl_dir, RS(ChainSpec)* spec, RS(Chain)* ch,
                    const RS(WalkParams)* wp, int* iterations) {
    rfloat3 z = (rfloat3)(RL(0.0));
    spec->k = ch->k;
    for (int i = 0; i < ch->k; ++i) spec->shapes[i] = ch->v[i].shape;
    rfloat beta = RL(1.0);
    int it = 0;
    bool at_resolution = false;
    RS(ChainSystem) sys;
    rfloat best = RL(0.0);
    int stalled = 0;
    for (;;) {
        *iterations = it;
        int err = RS(chain_system)(ch, x0, xl, xl_dir, z, z, wp->halfvector, wp->min_seg, &sys);
        if (err != WALK_OK) return err;
        if (at_resolution) return RS(event_types_ok)(ch, x0, xl, xl_dir) ? WALK_OK : WALK_WRONG_EVENT;
        bool small = RS(converged)(&sys, ch->k, wp->threshold);
        if (!small && it >= wp->max_iterations) return WALK_BUDGET;
        rfloat2 dx[MAX_CHAIN];
        if (!RS(solve_chain)(&sys, ch->k, sys.C, dx)) return WALK_SINGULAR;
        // A small residual is a solution only if Newton would not move the vertices further:
        // near a fold the constraint is flat, and a whole neighbourhood of the double root
        // passes the residual test; counting each point of it as a distinct solution
        // multiplies the (large) contribution there.
        if (small && RS(step_within_threshold)(ch, x0, dx, wp->threshold)) {
            ch->root = ch->v[0].p - (ch->v[0].dp_du * dx[0].x + ch->v[0].dp_dv * dx[0].y);
            return RS(event_types_ok)(ch, x0, xl, xl_dir) ? WALK_OK : WALK_WRONG_EVENT;
        }
        if (RS(predicts_known)(ch, x0, dx, wp)) return WALK_DUPLICATE;
        if (wp->stall_steps > 0 && !small) {
            rfloat r = RS(residual2)(&sys, ch->k);
            if (it == 0 || r < best) {
                best = r;
                stalled = 0;
            } else if (++stalled >= wp->stall_steps) {
                return WALK_STALLED;
            }
        }
        if (it >= wp->max_iterations) return small ? WALK_SINGULAR : WALK_BUDGET;
        // This last step is still taken: it lands within rounding noise of the solution.
        at_resolution = RS(step_below_resolution)(ch, dx);
        for (;;) {
            const RS(MVertex)* v0 = &ch->v[0];
            rfloat3 target = v0->p - (v0->dp_du * dx[0].x + v0->dp_dv * dx[0].y) * beta;
            rfloat3 dir = target - x0;
            rfloat dl = RS(rlen)(dir);
            it += 1;
            *iterations = it;
            int e = WALK_DEGENERATE;
            RS(Chain) next;
            if (dl > wp->min_seg) e = RS(trace_chain)(sc, x0, x0_ng, x0_prim, dir / dl, spec, &next);
            if (e == WALK_OK) {
                *ch = next;
                beta = r_min(RL(1.0), beta * RL(2.0));
                break;
            }
            beta *= RL(0.5);
            if (beta < WALK_MIN_BETA) return WALK_NO_PROGRESS;
            if (it >= wp->max_iterations) return WALK_BUDGET;
        }
    }
}

// Two unit tangents perpendicular to the unit vector n.
inline void RS(tangents)(rfloat3 n, rfloat3* a, rfloat3* b) {
    float3 s, t;
    v3_basis(RS(r3_to_f3)(n), &s, &t);
    // Re-orthonormalize in the walk's precision (v3_basis ran in float).
    *a = RS(rnormalize)(RS(r3_from3)(s) - n * RS(rdot)(n, RS(r3_from3)(s)));
    *b = RS(rcross)(n, *a);
}

// Generalized geometry term of a solution (Zeltner et al. 2020): G = |cos theta_1| / |x0 - x1|^2 *
// |det(dx1/dxl)|, dx1/dxl in orthonormal tangent coordinates at x1 and at the light point,
// from the implicit function theorem on the chain's constraints (any constraint with the same
// solutions gives the same derivative). light_n: the light's normal (area light), or the
// direction from a point light toward the chain. Returns 0 where the system is singular.
// xl_dir: xl is the unit direction toward a directional light (light_n the same axis), and the
// term is |cos theta_1| / |x0 - x1|^2 * |det(dx1/dw)|, w in orthonormal coordinates of the
// sphere of directions at xl: a point light at distance D in the direction xl with intensity
// E D^2 has dx1/dxl = dx1/dw / D, so this is the limit of its term times D^2, to be weighed by
// the irradiance E.
SIMD_SAFE_INLINE rfloat RS(geometry_term)(const RS(Chain)* ch, rfloat3 x0, rfloat3 xl, bool xl_dir, rfloat3 light_n, bool halfvector, rfloat min_seg) {
    rfloat3 e1, e2;
    RS(tangents)(light_n, &e1, &e2);
    RS(ChainSystem) sys;
    if (RS(chain_system)(ch, x0, xl, xl_dir, e1, e2, halfvector, min_seg, &sys) != WALK_OK) return RL(0.0);
    int k = ch->k;
    rfloat2 r[MAX_CHAIN], y0[MAX_CHAIN], y1[MAX_CHAIN];
    for (int i = 0; i < k; ++i) r[i] = (rfloat2)(RL(0.0));
    // Right-hand sides: minus the light's columns, which only the last constraint has.
    r[k - 1] = -(rfloat2)(sys.N[k - 1].x, sys.N[k - 1].z);
    if (!RS(solve_chain)(&sys, k, r, y0)) return RL(0.0);
    r[k - 1] = -(rfloat2)(sys.N[k - 1].y, sys.N[k - 1].w);
    if (!RS(solve_chain)(&sys, k, r, y1)) return RL(0.0);
    rfloat det_uv = y0[0].x * y1[0].y - y1[0].x * y0[0].y;
    const RS(MVertex)* v = &ch->v[0];
    rfloat area = RS(rlen)(RS(rcross)(v->dp_du, v->dp_dv));
    rfloat3 d01 = x0 - v->p;
    rfloat r2 = RS(rdot)(d01, d01);
    rfloat cos1 = r_abs(RS(rdot)(v->gn, d01)) / r_sqrt(r2);
    return cos1 / r2 * r_abs(det_uv) * area;
}
