// SMS building blocks shared by the SMS pass (sms.cl) and the reuse passes (reuse.cl): the
// receiver context, light points, one walk from a start direction (two-stage where casters carry
// normal maps), the contribution of a solution, and the estimators (Zeltner et al. 2020: Zeltner, Georgiev, Jakob, "Specular Manifold Sampling for Rendering High-Frequency Caustics and Glints").
#pragma once
#include "scene/scene.h"
#include "scene/lights.h"
#include "integrator/sms.h"
#include "manifold/manifold.h"

typedef struct {
    vec3 x0, ng0, wi0_local, base, beta;
    Frame frame0;
#ifdef HAS_BUMPMAP
    vec3 n0_local;  // a bump map's untilted normal in frame0 (scene/bumpmap.h)
#endif
    int prim0, material0, depth0;
} Receiver;

inline Receiver receiver_from_request(__global const SMSRequest* rq) {
    Receiver r;
    r.x0 = v3_from4(rq->p);
    r.ng0 = v3_from4(rq->ng);
    r.frame0.n = v3_from4(rq->ns);
    r.frame0.s = v3_from4(rq->ss);
    r.frame0.t = v3_cross(r.frame0.n, r.frame0.s);
    r.wi0_local = frame_to_local(r.frame0, v3_from4(rq->wi));
#ifdef HAS_BUMPMAP
    r.n0_local = frame_to_local(r.frame0, v3_from4(rq->n0));
#endif
    r.base = v3_from4(rq->base);
    r.beta = v3_from4(rq->beta);
    r.prim0 = rq->prim;
    r.material0 = rq->material;
    r.depth0 = rq->depth;
    return r;
}

typedef struct {
    vec3 p;          // directional light: the unit direction toward it (a point at infinity)
    vec3 n;          // area light: its normal; point light: unused (the chain decides)
    vec3 radiance;   // area: radiance; point, spot: intensity (a spot's profile not applied);
                     // directional: irradiance
    float weight;    // 1 / (pdf of choosing this light and this point), area measure for area lights
    int spot;        // a spot light's index, else -1: its profile depends on the chain's last
                     // segment, known only once a walk has solved the chain
    bool point;      // point or spot: a delta position
    bool directional;  // a delta direction: chains end in the fixed direction p
    bool valid;
} LightPoint;

// A point on a sphere emitter (outward normals) only where some chain's last vertex can see it:
// a point c + r n faces a point x of a caster or bouncer only if dot(n, x - c) > r, and over the
// ball (b, R) bounding them all that needs cos(n, b - c) > (r - R) / |b - c|: uniform on that cap.
// The rest of the sphere faces away from every chain (sms_contribution gives it 0), so leaving
// it out changes no expectation. False where the cap is the whole sphere (area sampling).
inline bool sphere_cap_toward_chains(const SceneData* sc, int shape, float2 u, PositionSample* ps) {
#ifdef HAS_SPHERE
    vec3 c;
    float r;
    if (!outward_sphere(sc, shape, &c, &r)) return false;
    vec3 lo = v3s(INF_F), hi = v3s(-INF_F);
    for (int i = 0; i < sc->consts->num_shapes; ++i) {
        __global const ShapeInfo* s = &sc->surf.shapes[i];
        if (!(s->flags & (SHAPE_CASTER | SHAPE_BOUNCER))) continue;
        lo = v3_min(lo, v3_from4(s->bbox_min));
        hi = v3_max(hi, v3_from4(s->bbox_max));
    }
    if (!(lo.x <= hi.x)) return false;
    vec3 b = (lo + hi) * 0.5f, axis = b - c;
    float R = 0.5f * v3_len(hi - lo), D = v3_len(axis);
    float om = 1.0f - (r - R) / D;  // 1 - cos of the cap's half-angle
    if (!(om < 2.0f) || !(om > 0.0f) || !(D > 0.0f)) return false;
    *ps = sample_sphere_cap(c, r, axis * (1.0f / D), om, u);
    return true;
#else
    return false;
#endif
}

// One point on one caustic emitter, chosen uniformly among them (as in MNEE: shared by every
// trial and every caster of this SMS call).
SIMD_SAFE_INLINE LightPoint sms_light_point(const SceneData* sc, Rng* rng) {
    LightPoint lp;
    lp.valid = false;
    lp.directional = false;
    lp.spot = -1;
    int nl = sc->consts->num_lights, ncaustic = 0;
    for (int i = 0; i < nl; ++i) ncaustic += (sc->lights[i].flags & LIGHT_CAUSTIC) ? 1 : 0;
    float u = rng_next(rng);
    float2 u2 = rng_next2(rng);
    float u_tri = rng_next(rng);
    if (ncaustic == 0) return lp;
    int pick = (int)(u * (float)ncaustic), j = 0, li = -1;
    if (pick >= ncaustic) pick = ncaustic - 1;
    for (int i = 0; i < nl; ++i) {
        if (!(sc->lights[i].flags & LIGHT_CAUSTIC)) continue;
        if (j++ == pick) {
            li = i;
            break;
        }
    }
    __global const Light* L = &sc->lights[li];
    lp.radiance = v3_from4(L->radiance);
    // A delta light is the whole light, chosen with probability 1 / ncaustic (an area light sets
    // its point's normal and density below).
    lp.n = v3s(0.0f);
    lp.weight = (float)ncaustic;
    lp.point = false;
#ifdef HAS_POINT_LIGHT
    if (L->kind == LIGHT_POINT) {
        lp.p = v3_from4(L->position);
        lp.point = true;
        lp.valid = true;
        return lp;
    }
#endif
#ifdef HAS_SPOT_LIGHT
    if (L->kind == LIGHT_SPOT) {
        lp.p = v3_from4(L->position);
        lp.spot = li;
        lp.point = true;
        lp.valid = true;
        return lp;
    }
#endif
#ifdef HAS_DIRECTIONAL_LIGHT
    if (L->kind == LIGHT_DIRECTIONAL) {
        lp.p = -v3_from4(L->direction);
        lp.directional = true;
        lp.valid = true;
        return lp;
    }
#endif
#ifdef HAS_AREA_LIGHT
    if (L->kind == LIGHT_AREA) {
        PositionSample ps;
        if (!sphere_cap_toward_chains(sc, L->shape, u2, &ps)) ps = sample_shape(sc, L->shape, u2, u_tri);
        lp.p = ps.p;
        lp.n = ps.n;
        lp.weight = (float)ncaustic / ps.pdf_area;
        lp.point = false;
        lp.valid = true;
    }
#endif
    return lp;
}

// The distinct solutions of one estimate, identified by direction from x0 and chain length
// (Zeltner et al. 2020, biased SMS); full sets take no more (never below M = SMS_MAX_SOLUTIONS trials).
typedef struct {
    vec3 dir[SMS_MAX_SOLUTIONS];
    int k[SMS_MAX_SOLUTIONS];
    int n;
} SolutionSet;

typedef struct {
    int max_iterations;
    float threshold;
    float uniqueness;
    bool halfvector;
    bool twostage;
    bool clamp;
    int max_depth;
    float min_seg;
    // The solutions this estimate already holds, or 0: a (second-stage) walk whose Newton
    // prediction reaches one of them stops there (WALK_DUPLICATE) instead of converging to it.
    const SolutionSet* known;
    int stall_steps;  // RS(WalkParams).stall_steps: 0 (never) but for walks from reuse records
} WalkConfig;

inline WalkConfig walk_config(const SceneData* sc, __global const SMSConfig* cfg) {
    WalkConfig w;
    w.max_iterations = cfg->max_iterations;
    w.threshold = cfg->solver_threshold;
    w.uniqueness = cfg->uniqueness_threshold;
    w.halfvector = cfg->halfvector != 0;
    w.twostage = cfg->twostage != 0;
    w.clamp = cfg->clamp_geometry != 0;
    w.max_depth = cfg->max_depth;
    w.min_seg = WALK_MIN_SEGMENT_REL * sc->consts->scene_radius;
    w.known = 0;
    w.stall_steps = 0;
    return w;
}

inline void stat_add(int* st, int k, int v) { st[k] += v; }

// Stage-1 target slope of the two-stage walk (Zeltner et al. 2020): a normal drawn from the map's slope
// distribution (LEAN Gaussian of the whole map), as an offset normal on the smoothed surface.
inline vec3 twostage_offset(const SceneData* sc, int material, Rng* rng) {
#ifdef HAS_NORMALMAP
    int map = sc->materials[material].normalmap;
    if (map >= 0) {
        float2 mu;
        float4 sig;
        nm_lean(sc->nm_infos, sc->nm_texels, sc->nm_moments, map, (float2)(0.5f, 0.5f), 1.0f, &mu, &sig);
        // Cholesky factor of [[sxx, sxy], [sxy, syy]] (variances floored by nm_lean).
        float l11 = m_sqrt(sig.x), l21 = sig.y / l11, l22 = m_safe_sqrt(sig.z - l21 * l21);
        float2 u = rng_next2(rng);
        float r = m_sqrt(-2.0f * m_log(1.0f - u.x));
        float2 sc2 = m_sincos_2pi(u.y);
        float g0 = r * sc2.y, g1 = r * sc2.x;
        float sx = mu.x + l11 * g0, sy = mu.y + l21 * g0 + l22 * g1;
        return v3_normalize(v3(-sx, -sy, 1.0f));
    }
#endif
    rng_next2(rng);
    return v3(0.0f, 0.0f, 1.0f);
}

inline bool vertex_has_normalmap(const SceneData* sc, int material) {
#ifdef HAS_NORMALMAP
    return sc->materials[material].normalmap >= 0;
#else
    return false;
#endif
}

// A stalled walk is a failure to progress; the stats count stalls apart too.
inline int stalled_as_failure(int e, int* st) {
    if (e != WALK_STALLED) return e;
    stat_add(st, SMS_STAT_STALLED, 1);
    return WALK_NO_PROGRESS;
}

// One manifold walk toward the light point lp: trace the seed chain from x0 along `dir` (its
// first hit must be `caster`), then the two-stage walk where casters carry normal maps, else a
// single walk. `seed_ok` tells whether Newton started at all (a seed ray that misses the caster
// is not a walk).
SIMD_SAFE_INLINE int sms_walk_from(const SceneData* sc, const Receiver* rc, vec3 dir, int caster, vec3 offset0, const LightPoint* lp, const WalkConfig* wc,
                         bool use_twostage, Rng* rng, RS(Chain)* ch, int* st, bool* seed_ok) {
    RS(WalkParams) wp;
    wp.max_iterations = wc->max_iterations;
    wp.threshold = (rfloat)wc->threshold;
    wp.halfvector = wc->halfvector;
    wp.min_seg = (rfloat)wc->min_seg;
    wp.known_dir = 0;
    wp.known_k = 0;
    wp.known_n = 0;
    wp.known_threshold = wc->uniqueness;
    wp.stall_steps = wc->stall_steps;
    RS(ChainSpec) spec;
    spec.k = 0;
    for (int i = 0; i < MAX_CHAIN; ++i) {
        spec.shapes[i] = -1;
        spec.offsets[i] = (rfloat3)(RL(0.0), RL(0.0), RL(1.0));
    }
    spec.shapes[0] = caster;
    spec.offsets[0] = RS(r3_from3)(offset0);
    rfloat3 x0 = RS(r3_from3)(rc->x0), rxl = RS(r3_from3)(lp->p);
    bool twostage = use_twostage && wc->twostage && vertex_has_normalmap(sc, sc->surf.shapes[caster].material);
    if (twostage) {
        spec.smoothing = 1.0f;
        spec.offsets[0] = RS(r3_from3)(twostage_offset(sc, sc->surf.shapes[caster].material, rng));
    } else {
        spec.smoothing = 0.0f;
    }
    int e = RS(trace_chain)(sc, x0, rc->ng0, rc->prim0, RS(r3_from3)(dir), &spec, ch);
    *seed_ok = e == WALK_OK;
    if (!*seed_ok) {
        stat_add(st, SMS_STAT_SEED_FAILURES, 1);
        return e;
    }
    int it = 0;
    if (twostage) {
        e = stalled_as_failure(RS(walk)(sc, x0, rc->ng0, rc->prim0, rxl, lp->directional, &spec, ch, &wp, &it), st);
        stat_add(st, SMS_STAT_WALKS_STAGE1, 1);
        stat_add(st, SMS_STAT_ITERATIONS_STAGE1, it);
        stat_add(st, SMS_STAT_ITERATIONS, it);
        if (e != WALK_OK) {
            stat_add(st, SMS_STAT_WALKS, 1);
            stat_add(st, SMS_STAT_FAILURE0 + e, 1);
            return e;
        }
        // Stage 2 starts where stage 1 ended, on the full-resolution map with the true (offset)
        // normal.
        spec.smoothing = 0.0f;
        spec.offsets[0] = RS(r3_from3)(offset0);
        e = RS(trace_chain)(sc, x0, rc->ng0, rc->prim0, RS(rnormalize)(ch->v[0].p - x0), &spec, ch);
        if (e != WALK_OK) {
            stat_add(st, SMS_STAT_WALKS, 1);
            stat_add(st, SMS_STAT_FAILURE0 + e, 1);
            return e;
        }
    }
    int it2 = 0;
    if (wc->known) {
        wp.known_dir = wc->known->dir;
        wp.known_k = wc->known->k;
        wp.known_n = wc->known->n;
    }
    e = stalled_as_failure(RS(walk)(sc, x0, rc->ng0, rc->prim0, rxl, lp->directional, &spec, ch, &wp, &it2), st);
    stat_add(st, SMS_STAT_WALKS, 1);
    stat_add(st, SMS_STAT_WALKS_STAGE2, 1);
    stat_add(st, SMS_STAT_ITERATIONS_STAGE2, it2);
    stat_add(st, SMS_STAT_ITERATIONS, it2);
    // A walk stopped on a known solution converged too: it counts as a success, and apart.
    stat_add(st, e == WALK_OK || e == WALK_DUPLICATE ? SMS_STAT_SUCCESSES : SMS_STAT_FAILURE0 + e, 1);
    if (e == WALK_DUPLICATE) {
        stat_add(st, SMS_STAT_DUPLICATES, 1);
        stat_add(st, SMS_STAT_DUPLICATE_ITERATIONS, it2);
    }
    // A solution whose chain would end the path past max_depth is the path tracer's to leave out
    // too: not counted as found.
    if (e == WALK_OK && wc->max_depth >= 0 && rc->depth0 + ch->k + 2 > wc->max_depth) {
        stat_add(st, SMS_STAT_TOO_DEEP, 1);
        return WALK_TOO_DEEP;
    }
    return e;
}

// Glossy casters (Zeltner et al. 2020): one microfacet normal per SMS call and caster, drawn from
// D(m) cos(theta_m) in the caster's shading frame, is the target of every walk on that caster
// (the offset manifold walk); the contribution is the full BSDF times the solid-angle-to-half-
// vector Jacobian, divided by that density. Smooth casters walk on m = n with weight 1. Only
// rough conductors and dielectrics cast (a rough plastic's microfacets are no caster's).
#if defined(HAS_ROUGHCONDUCTOR) || defined(HAS_ROUGHDIELECTRIC)
#define SMS_GLOSSY_CASTERS 1
#endif

typedef struct {
    vec3 m;       // local offset normal
    float pdf;    // D(m) cos(theta_m); 1 for smooth casters
    bool rough;
} CasterOffset;

inline CasterOffset caster_offset(const SceneData* sc, int caster, Rng* rng) {
    CasterOffset co;
    co.m = v3(0.0f, 0.0f, 1.0f);
    co.pdf = 1.0f;
    co.rough = false;
    float2 u = rng_next2(rng);
#ifdef SMS_GLOSSY_CASTERS
    Material mat = sc->materials[sc->surf.shapes[caster].material];
    if (mat.kind == MAT_ROUGHCONDUCTOR || mat.kind == MAT_ROUGHDIELECTRIC) {
        Microfacet d = mf_from_material(&mat);
        float pdf;
        co.m = mf_sample_all(d, u, &pdf);
        co.pdf = pdf;
        co.rough = pdf > 0.0f;
    }
#endif
    return co;
}

#ifdef SMS_GLOSSY_CASTERS
// The first vertex of a glossy chain: f cos(theta_o) times d(omega_o)/d(m), over the density of m.
inline vec3 glossy_vertex_weight(const SceneData* sc, const RS(MVertex)* v, vec3 wi, vec3 wo, const CasterOffset* co) {
    Frame f;
    f.s = RS(r3_to_f3)(v->s);
    f.t = RS(r3_to_f3)(v->t);
    f.n = RS(r3_to_f3)(v->n);
    Material mat = sc->materials[v->material];
    vec3 li = frame_to_local(f, wi), lo = frame_to_local(f, wo);
    vec3 fv = bsdf_eval(&mat, SCENE_BSDF_TABLES(sc), v3s(1.0f), li, lo);
    vec3 h = frame_to_world(f, co->m);
    float jac;
    if (v->eta == RL(1.0)) {
        jac = 4.0f * m_abs(v3_dot(wo, h));
    } else {
        float eta = (float)v->eta;
        if (li.z < 0.0f) eta = 1.0f / eta;  // wi inside the medium (the reference's fix a2e12d98)
        float a = v3_dot(wi, h) + eta * v3_dot(wo, h);
        jac = a * a / (eta * eta * m_abs(v3_dot(wo, h)));
    }
    return fv * (jac / co->pdf);
}
#endif

// Specular throughput of the chain, evaluated in the direction the camera path travels: per
// vertex the conductor's Fresnel reflectance, or a dielectric's (1 - F) with the eta_ti^2
// radiance scaling of the path tracer's BSDF (bsdf/dielectric.h), so SMS and PT agree. wl: the
// unit direction from the last vertex toward the light.
SIMD_SAFE_INLINE vec3 chain_throughput(const SceneData* sc, const RS(Chain)* ch, vec3 x0, vec3 wl, const CasterOffset* co) {
    vec3 T = v3s(1.0f);
    for (int i = 0; i < ch->k; ++i) {
        const RS(MVertex)* v = &ch->v[i];
        vec3 p = RS(r3_to_f3)(v->p), n = RS(r3_to_f3)(v->n);
        vec3 xp = i == 0 ? x0 : RS(r3_to_f3)(ch->v[i - 1].p);
        vec3 wi = v3_normalize(xp - p);
#ifdef SMS_GLOSSY_CASTERS
        if (i == 0 && co->rough) {
#if MAX_CHAIN > 1
            vec3 wo = ch->k == 1 ? wl : v3_normalize(RS(r3_to_f3)(ch->v[1].p) - p);
#else
            vec3 wo = wl;  // one-vertex chains only: v[1] does not exist
#endif
            T *= glossy_vertex_weight(sc, v, wi, wo, co);
            continue;
        }
#endif
        __global const Material* m = &sc->materials[v->material];
        float ci = v3_dot(wi, n);
        if (v->eta == RL(1.0)) {
#if defined(HAS_CONDUCTOR) || defined(HAS_ROUGHCONDUCTOR)
            // A one-sided mirror seen from behind: black, as Mitsuba's conductor. A twosided one
            // never gets here from its back: make_vertex turned its frame toward the ray.
            if (!(ci > 0.0f)) return v3s(0.0f);
            T *= fresnel_conductor(ci, v3_from4(m->eta), v3_from4(m->k)) * v3_from4(m->color);
#endif
        } else {
#if defined(HAS_DIELECTRIC) || defined(HAS_ROUGHDIELECTRIC)
            float cos_t, eta_it, eta_ti;
            float F = fresnel_dielectric(ci, m->eta.x, &cos_t, &eta_it, &eta_ti);
            T *= v3_from4(m->color2) * ((1.0f - F) * eta_ti * eta_ti);
#endif
        }
    }
    return T;
}

// The reference's cap on the irradiance a directional light's single-scatter chain concentrates
// at x0, in multiples of the light's own (its clamp of the directional geometric term).
#define SMS_DIRECTIONAL_MAX_CONCENTRATION 10.0f

// Contribution of a solved chain to the receiver, without the path throughput; 0 when the light
// is occluded, faces away, or is a spot whose cone misses the chain's last segment. *clamped is
// set when the geometry-term clamp applied.
SIMD_SAFE_INLINE vec3 sms_contribution(const SceneData* sc, const Receiver* rc, const RS(Chain)* ch, const LightPoint* lp, const CasterOffset* co,
                             const WalkConfig* wc, bool* clamped, bool* occluded, vec3* removed) {
    *clamped = false;
    *removed = v3s(0.0f);
    *occluded = false;
    const RS(MVertex)* last = &ch->v[ch->k - 1];
    vec3 pl = RS(r3_to_f3)(last->p);
    vec3 to_light = lp->p - pl;
    float dist = lp->directional ? INF_F : v3_len(to_light);
    vec3 wl = lp->directional ? lp->p : to_light * (1.0f / dist);
    vec3 light_n = lp->point ? -wl : lp->directional ? wl : lp->n;
    if (!lp->point && !lp->directional && !(v3_dot(lp->n, wl) < 0.0f)) return v3s(0.0f);  // one-sided emitter
    vec3 radiance = lp->radiance;
#ifdef HAS_SPOT_LIGHT
    if (lp->spot >= 0) {
        float profile = spot_falloff(&sc->lights[lp->spot], -wl);
        if (!(profile > 0.0f)) return v3s(0.0f);  // outside the cone: no shadow ray
        radiance = radiance * profile;
    }
#endif
    if (shadow_ray_blocked(sc, pl, RS(r3_to_f3)(last->gn), last->prim, wl, dist)) {
        *occluded = true;
        return v3s(0.0f);
    }
    rfloat G = RS(geometry_term)(ch, RS(r3_from3)(rc->x0), RS(r3_from3)(lp->p), lp->directional, RS(r3_from3)(light_n), wc->halfvector,
                                 (rfloat)wc->min_seg);
    float g = (float)G;
    float g_full = g;
    vec3 d1 = v3_normalize(RS(r3_to_f3)(ch->v[0].p) - rc->x0);
    if (wc->clamp && ch->k == 1 && lp->directional) {
        // The reference's clamp for a directional light: the irradiance at x0 at most
        // SMS_DIRECTIONAL_MAX_CONCENTRATION times the light's, i.e. the beam's cross-section over
        // the receiver's area, |dA_perp / dA0| = G cos(theta_0) eta_0^2 / eta_light^2 (the
        // radiance scaling between the media of x0 and of the light, conserved etendue).
        const RS(MVertex)* v = &ch->v[0];
        float media = 1.0f;
        if (v->eta != RL(1.0)) {
            float e2 = (float)(v->eta * v->eta);
            media = v3_dot(RS(r3_to_f3)(v->gn), rc->x0 - RS(r3_to_f3)(v->p)) < 0.0f ? e2 : 1.0f / e2;
        }
        float per_g = m_abs(v3_dot(rc->frame0.n, d1)) * media;
        if (g * per_g > SMS_DIRECTIONAL_MAX_CONCENTRATION) {
            g = SMS_DIRECTIONAL_MAX_CONCENTRATION / per_g;
            *clamped = true;
        }
    } else if (wc->clamp && ch->k == 1) {
        // The reference's variance clamp: |det dx1/dx2| <= 1 in orthonormal coordinates, of
        // single-scatter chains only, as in the reference (its multi-bounce code has the clamp
        // commented out). For a chain, bounding G by the receiver-to-first-vertex point term is no
        // fold test: measured on `slab` (two-vertex chains through the glass, sms, 64x36, 16 spp,
        // seed 3) it cut 1070 of 19780 solutions (5.4 %) on 6.6 % of the pixels and removed
        // 7.1 % of the caustic energy, while the brightest pixel only fell from 6.47 to 5.53;
        // on the single-scatter `ring` (60x45, 16 spp) it cut 1 solution in 27143 (0.18 % of
        // the energy). So chains are left unclamped. (The one outlier bench/bias.py met on slab,
        // a pixel of 88.8 beside a next brightest of 3.1 at 32x18, 256 spp, seed 0, is a
        // path-traced caustic sample, outside SMS: neither this clamp nor reweight sees it.)
        const RS(MVertex)* v = &ch->v[0];
        vec3 d01 = rc->x0 - RS(r3_to_f3)(v->p);
        float r2 = v3_len2(d01);
        float cos1 = m_abs(v3_dot(RS(r3_to_f3)(v->gn), d01)) / m_sqrt(r2);
        float cap = cos1 / r2;
        if (g > cap) {
            g = cap;
            *clamped = true;
        }
    }
    Material m0 = sc->materials[rc->material0];
    vec3 lo = frame_to_local(rc->frame0, d1);
    vec3 f0 = bsdf_eval(&m0, SCENE_BSDF_TABLES(sc), rc->base, rc->wi0_local, lo);
#ifdef HAS_BUMPMAP
    if (m0.bump >= 0) f0 *= bump_weight(&m0, rc->n0_local, lo);
#endif
    vec3 unit = f0 * chain_throughput(sc, ch, rc->x0, wl, co) * radiance;
    if (*clamped) *removed = unit * ((g_full - g) * lp->weight);
    return unit * (g * lp->weight);
}

// Direction from x0 to the first vertex: what identifies a solution (with the chain length).
inline vec3 chain_direction(const Receiver* rc, const RS(Chain)* ch) { return v3_normalize(RS(r3_to_f3)(ch->root) - rc->x0); }

// Two first vertices that agree to this many units in the last place of their coordinates are
// one solution (walk_impl.h's WALK_ROOT_ULPS).
#define SMS_ROOT_ULPS ((float)WALK_ROOT_ULPS)

// The angle under which x0 sees SMS_ROOT_ULPS ulps (relative epsilon `eps`) of the larger
// coordinate of x0 and p: directions from x0 closer than that cannot tell two points apart. Near
// the world origin it is far below every threshold; a scene translated by 1e4 has float32
// positions on a 1e-3 grid, and there it exceeds the thresholds, which are angles only.
inline float resolution_angle(vec3 x0, vec3 p, float eps) {
    float dist = v3_len(p - x0);
    float coord = m_max(v3_max_abs(x0), v3_max_abs(p));
    return dist > 0.0f ? SMS_ROOT_ULPS * eps * coord / dist : INF_F;
}

// Same chain length and directions within the threshold (1 - cos) or within the resolution
// angle (compared as a chord, |a - b|^2 = 2 (1 - cos), which float resolves at small angles).
inline bool same_solution(vec3 a, int ka, vec3 b, int kb, float threshold, float res) {
    return ka == kb && v3_len2(a - b) < m_max(2.0f * threshold, res * res);
}

// The resolution angle of a solution's first vertex seen from x0, at the walk's precision.
inline float chain_resolution(const Receiver* rc, const RS(Chain)* ch) { return resolution_angle(rc->x0, RS(r3_to_f3)(ch->v[0].p), (float)R_EPS); }

SIMD_SAFE_INLINE bool solution_set_add(SolutionSet* set, vec3 d, int k, float threshold, float res) {
    for (int j = 0; j < set->n; ++j)
        if (same_solution(d, k, set->dir[j], set->k[j], threshold, res)) return false;
    if (set->n == SMS_MAX_SOLUTIONS) return false;
    set->dir[set->n] = d;
    set->k[set->n] = k;
    set->n += 1;
    return true;
}

// Adds a solution's contribution, with its bookkeeping; *removed gets what the clamp took off it.
SIMD_SAFE_INLINE vec3 solution_contribution(const SceneData* sc, const Receiver* rc, const RS(Chain)* ch, const LightPoint* lp, const CasterOffset* co,
                                  const WalkConfig* wc, int* st, vec3* removed);

// Start direction of a trial: toward a uniform area sample on the caster (SMS), or toward the
// caster's bounding-box centre (conductors) / the light (dielectrics) for MNEE (Hanika et al. 2015).
#ifdef MNEE
inline vec3 mnee_direction(__global const ShapeInfo* shp, const SceneData* sc, vec3 x0, const LightPoint* lp) {
    int kind = sc->materials[shp->material].kind;
    bool dielectric = kind == MAT_DIELECTRIC || kind == MAT_ROUGHDIELECTRIC;
    if (dielectric && lp->directional) return lp->p;
    return v3_normalize((dielectric ? lp->p : (v3_from4(shp->bbox_min) + v3_from4(shp->bbox_max)) * 0.5f) - x0);
}
#endif

inline vec3 trial_direction(const SceneData* sc, const Receiver* rc, int caster, const LightPoint* lp, bool mnee, Rng* rng) {
    float2 u = rng_next2(rng);
    float ut = rng_next(rng);
#ifdef MNEE
    if (mnee) return mnee_direction(&sc->surf.shapes[caster], sc, rc->x0, lp);
#endif
    return v3_normalize(sample_shape(sc, caster, u, ut).p - rc->x0);
}

SIMD_SAFE_INLINE vec3 solution_contribution(const SceneData* sc, const Receiver* rc, const RS(Chain)* ch, const LightPoint* lp, const CasterOffset* co,
                                  const WalkConfig* wc, int* st, vec3* removed) {
    bool clamped, occluded;
    vec3 c = sms_contribution(sc, rc, ch, lp, co, wc, &clamped, &occluded, removed);
    stat_add(st, SMS_STAT_SOLUTIONS, 1);
    stat_add(st, SMS_STAT_CLAMPED, clamped ? 1 : 0);
    if (occluded) stat_add(st, SMS_STAT_FAILURE0 + WALK_OCCLUDED, 1);
    return c;
}

// What a pixel's SMS estimates add up beside the image: the clamp's removed energy (stats and the
// `clamped` layer) and, with render.outliers=reweight, the cascade buffers.
typedef struct {
    vec3 removed;       // sum of the removed parts (times the path throughput)
    float lum_full;     // luminance of the unclamped estimates
    float lum_removed;  // luminance of the removed parts
#ifdef OUTLIER_CASCADES
    vec3 casc[OUTLIER_CASCADES];
#endif
} PixelTally;

inline float luminance(vec3 c) { return 0.2126f * c.x + 0.7152f * c.y + 0.0722f * c.z; }

inline void tally_init(PixelTally* t) {
    t->removed = v3s(0.0f);
    t->lum_full = 0.0f;
    t->lum_removed = 0.0f;
#ifdef OUTLIER_CASCADES
    for (int k = 0; k < OUTLIER_CASCADES; ++k) t->casc[k] = v3s(0.0f);
#endif
}

#ifdef OUTLIER_CASCADES
// Splits a sample between the two cascades whose thresholds tau_k = min * base^k bracket its
// luminance, linearly in log space (the framebuffer cascades of Zirr, Hanika and Dachsbacher 2018).
inline void cascade_splat(PixelTally* t, vec3 c, __global const SMSConfig* cfg) {
    float l = luminance(c);
    if (!(l > cfg->outlier_min)) {
        t->casc[0] += c;
        return;
    }
    float x = m_log(l / cfg->outlier_min) / m_log(cfg->outlier_base);
    int j = (int)m_floor(x);
    if (j >= OUTLIER_CASCADES - 1) {
        t->casc[OUTLIER_CASCADES - 1] += c;
        return;
    }
    float f = x - (float)j;
    t->casc[j] += c * (1.0f - f);
    t->casc[j + 1] += c * f;
}
#endif

// Adds one request's estimate c (finite, with the path throughput) and what the clamp removed of
// it; returns what goes to the pixel's pass sum (nothing under reweight: the cascades hold it).
inline vec3 tally_request(PixelTally* t, vec3 c, vec3 removed, __global const SMSConfig* cfg) {
    if (v3_isfinite(removed)) {
        t->removed += removed;
        t->lum_full += luminance(c + removed);
        t->lum_removed += luminance(removed);
    }
#ifdef OUTLIER_CASCADES
    cascade_splat(t, c, cfg);
    return v3s(0.0f);
#else
    return c;
#endif
}

// The tally's stats slots (float bits: the host sums them as floats).
inline void tally_stats(const PixelTally* t, int* st) {
    st[SMS_STAT_WEIGHT_FULL] = as_int(t->lum_full);
    st[SMS_STAT_WEIGHT_REMOVED] = as_int(t->lum_removed);
}

#ifdef CAUSTICS_LAYER
#define PASS_CLAMPED_ARG __global float4* out_clamped,
#else
#define PASS_CLAMPED_ARG
#endif
#ifdef OUTLIER_CASCADES
#define PASS_CASCADE_ARG __global float4* out_cascades,
#else
#define PASS_CASCADE_ARG
#endif

// Writes the tally's per-pixel outputs of one launch (this launch's own: the host adds them up;
// the SMS pass is their only writer). The buffers a program lacks are passed as 0.
inline void tally_write(const PixelTally* t, int gid, __global float4* clamped_out, __global float4* cascades_out) {
#ifdef CAUSTICS_LAYER
    clamped_out[gid] = v4_from3(t->removed, 0.0f);
#endif
#ifdef OUTLIER_CASCADES
    for (int k = 0; k < OUTLIER_CASCADES; ++k) cascades_out[gid * OUTLIER_CASCADES + k] = v4_from3(t->casc[k], 0.0f);
#endif
}
#ifdef CAUSTICS_LAYER
#define TALLY_CLAMPED out_clamped
#else
#define TALLY_CLAMPED 0
#endif
#ifdef OUTLIER_CASCADES
#define TALLY_CASCADES out_cascades
#else
#define TALLY_CASCADES 0
#endif
