// The path loop shared by every method. Mitsuba 3's `path` integrator is the model: emitters
// are one-sided, max_depth counts path vertices (1 = only emitters seen directly, -1 = no
// limit), Russian roulette starts at rr_depth with q = min(max(beta) eta^2, 0.95).
#pragma once
#include "scene/scene.h"
#include "scene/lights.h"
#ifdef SMS
#include "integrator/sms.h"
#endif

#ifdef CAUSTICS_LAYER
#define PASS_CAUSTIC_ARG __global float4* out_caustic,
#else
#define PASS_CAUSTIC_ARG
#endif
// tile: the pixel rectangle (x, y, w, h) of this launch, one work-item per pixel in row-major
// order within it; outputs are indexed by work-item. center_first: sample index 0 goes through
// the pixel centre (the reuse method's phase 1 records its shading point there).
// pt_paths: camera paths a sample averages for the light SMS does not cover (1 without SMS).
#define PASS_ARGS __global float4* out_rgb, __global int* out_nonfinite, PASS_CAUSTIC_ARG int4 tile, int sample_offset, int spp_pass, uint seed, int center_first, int pt_paths

// Salt of the random streams of a sample's paths after its first (rng_fork).
#define PT_PATH_SALT 0x3c6ef372u

inline int tile_pixel(int gid, int4 tile, int width) { return (tile.y + gid / tile.z) * width + tile.x + gid % tile.z; }

// Hard cap on path vertices when max_depth is -1: Russian roulette ends paths long before it.
#define PATH_DEPTH_CAP 1024

// Caustic-layer bookkeeping: light reaching a diffuse vertex through specular casters only.
#define CAUSTIC_NONE 0
#define CAUSTIC_AFTER_DIFFUSE 1  // the last non-emitting vertex was diffuse (a receiver)
#define CAUSTIC_CHAIN 2          // a diffuse vertex followed by caster vertices only

typedef struct {
    vec3 L;
    vec3 caustic;
} PathResult;

// Where a path writes its SMS requests (receiver shading points handed to the SMS pass).
typedef struct {
#ifdef SMS
    __global SMSRequest* req;  // this sample's SMS_REQUESTS_PER_SAMPLE slots
    int pixel, sample;
#endif
    // Whether the path writes its requests: a sample's later paths leave out what SMS covers at
    // their receivers as the first does, but only the first path's receivers are solved.
    bool write_requests;
} PathCtx;

#ifdef SMS
// Receiver -> caster^k -> caustic light paths with 1 <= k <= MAX_CHAIN, starting at a vertex that
// handed SMS a request, are SMS's to estimate, not the path tracer's: the path tracer leaves them out, both
// as emitter hits and as next-event estimation from the last caster, so they count once.
inline bool sms_covers(const SceneData* sc, int sms_depth, bool sms_chain, int k, int light) {
    return sms_depth >= 0 && sms_chain && k >= 1 && k <= MAX_CHAIN && light >= 0 && (sc->lights[light].flags & LIGHT_CAUSTIC);
}

// SMS chains refract at dielectrics and reflect at conductors (the walk's post-check); a path
// that scatters otherwise at a caster (a glass surface's Fresnel reflection) is not SMS's.
inline bool sms_event(const Material* m, bool transmits) {
    bool dielectric = m->kind == MAT_DIELECTRIC || m->kind == MAT_ROUGHDIELECTRIC;
    return transmits == dielectric;
}

// Whether a vertex with these shape flags, at position idx of the chain after the receiver, may
// be one of its vertices: the first a caster, later ones casters or bouncers.
inline bool chain_vertex_allowed(int flags, int idx) {
    int need = idx == 0 ? SHAPE_CASTER : (SHAPE_CASTER | SHAPE_BOUNCER);
    return (flags & need) && idx < MAX_CHAIN;
}

// Whether the chain survives a lobe leaving a vertex: at a caster it must scatter as SMS does.
inline bool lobe_keeps_chain(bool chain, bool is_caster, const Material* m, bool transmit) {
    return chain && !(is_caster && !sms_event(m, transmit));
}

inline void write_sms_request(PathCtx* ctx, int slot, const SurfaceHit* sh, Frame f, vec3 wi, vec3 beta, vec3 base, int material, int depth) {
    __global SMSRequest* rq = &ctx->req[slot];
    rq->p = v4_from3(sh->p, 0.0f);
    rq->ng = v4_from3(sh->ng, 0.0f);
    rq->ns = v4_from3(f.n, 0.0f);
    rq->ss = v4_from3(f.s, 0.0f);
    rq->wi = v4_from3(wi, 0.0f);
    rq->beta = v4_from3(beta, 0.0f);
    rq->base = v4_from3(base, 0.0f);
    rq->prim = sh->prim;
    rq->material = material;
    rq->depth = depth;
    rq->sample = ctx->sample;
    rq->pixel = ctx->pixel;
    rq->slot = slot;
}
#endif

#ifdef HAS_AREA_LIGHT
// Area emitters a camera ray passes through under hide_emitters before the next one counts as
// seen: more than any scene stacks in front of a camera, and a bound on the loop.
#define HIDE_EMITTERS_MAX_SKIPS 64

// hide_emitters (Mitsuba 3's path integrator): a camera ray passes through every area emitter in
// its way to what lies behind it. Returns whether it still hits something (then *h, *sh).
inline bool skip_area_emitters(const SceneData* sc, vec3 d, Hit* h, SurfaceHit* sh, bool hit) {
    for (int n = 0; hit && sc->surf.shapes[sh->shape].emitter >= 0 && n < HIDE_EMITTERS_MAX_SKIPS; ++n) {
        vec3 o = spawn_ray_origin(sc->geom.num_tris, sh->prim, sh->p, sh->ng, d, RAY_OFFSET_REL);
        hit = trace_closest(&sc->geom, o, d, INF_F, sh->prim, h);
        if (hit) surface_interaction(&sc->surf, o, d, h, sh);
    }
    return hit;
}
#endif

#if defined(HAS_DIELECTRIC) || defined(HAS_THINDIELECTRIC)
// Emission behind glass, counted over every lobe (docs/architecture.md, "Emission behind glass").
// A glass vertex picks reflection or refraction with probability F or 1 - F at weight 1, so a
// bright light behind the rarely picked lobe came as rare samples of its full radiance: the
// highlight on sphere's ball, the light seen through slab, and the reflection caustics. Paths
// through delta surfaces only, past the camera or past a vertex that is not delta, sum every lobe
// up to DELTA_TREE_DEPTH vertices (delta_tree_emission); at any other glass vertex the lobe not
// taken (delta_lobe) gets one extra ray (trace_emission), and the taken one's light at the next
// vertex is scaled by its probability (emit_scale). The expectation is unchanged, and no random
// number is drawn for it, so every other sample stays as it was.
#if defined(HAS_AREA_LIGHT) || defined(HAS_ENV_LIGHT) || defined(HAS_ENVMAP)
#define SPLIT_DELTA_LOBES
#endif
#endif

// Light c that a path counts: into the image, and into the caustics layer where it came by a
// caustic chain (caustic, CAUSTIC_*, the state after the vertex it left).
inline void count_light(PathResult* res, vec3 c, int caustic) {
    res->L += c;
#ifdef CAUSTICS_LAYER
    if (caustic == CAUSTIC_CHAIN) res->caustic += c;
#endif
}

#ifdef CAUSTICS_LAYER
// The caustics layer's state after a vertex with these shape flags. Casters and bouncers (the
// slab's second pane) both carry caustic chains. A delta surface that is neither (a thin
// dielectric, an untagged mirror) is no receiver, and light that passed it came through more
// than casters: it starts no chain and ends one.
inline int caustic_after(int state, int flags, bool delta) {
    if (flags & (SHAPE_CASTER | SHAPE_BOUNCER)) return state != CAUSTIC_NONE ? CAUSTIC_CHAIN : CAUSTIC_NONE;
    return delta ? CAUSTIC_NONE : CAUSTIC_AFTER_DIFFUSE;
}
// The path's caustics-layer state, where there is a layer to count into.
#define PATH_CAUSTIC caustic_state
#else
#define PATH_CAUSTIC CAUSTIC_NONE
#endif

// Shading normals (interpolated or mapped) can send a sample to the wrong side of the actual
// surface; such samples carry no energy in a consistent model.
inline bool leaves_wrong_side(vec3 ng, vec3 wi, vec3 wo, bool transmit) {
    float side_in = v3_dot(wi, ng), side_out = v3_dot(wo, ng);
    return transmit ? (side_in * side_out >= 0.0f) : (side_in * side_out <= 0.0f);
}

#ifdef SPLIT_DELTA_LOBES
// What a ray from o along d (leaving primitive skip) meets first: whether it hits a surface (then
// *s), and the emission seen along it in *le, from an area light hit from the front or from the
// environment it escapes to, with the light's index in *light (-1: none, or the environment, at
// which no SMS chain ends).
inline bool trace_emission(const SceneData* sc, vec3 o, vec3 d, int skip, SurfaceHit* s, vec3* le, int* light) {
    *le = v3s(0.0f);
    *light = -1;
    Hit h;
    if (trace_closest(&sc->geom, o, d, INF_F, skip, &h)) {
        surface_interaction(&sc->surf, o, d, &h, s);
#ifdef HAS_AREA_LIGHT
        int e = sc->surf.shapes[s->shape].emitter;
        if (e >= 0 && v3_dot(s->ng, d) < 0.0f) {
            *le = v3_from4(sc->lights[e].radiance);
            *light = e;
        }
#endif
        return true;
    }
#if defined(HAS_ENV_LIGHT) || defined(HAS_ENVMAP)
    int e = sc->consts->env_light;
    if (e >= 0) {
        float env_pdf;
        *le = env_light_eval(sc, e, d, &env_pdf);
    }
#endif
    return false;
}

// Past the camera or a vertex that is not delta, the lights met through delta surfaces only are
// not sampled but summed over every lobe, up to this many vertices behind the first delta one:
// each lobe choice on such a path is a factor F or 1 - F of rarity. On slab the light seen after
// two reflections inside the glass came as a weight-1 sample of 1e5 about once in five million,
// and the floor's light after reflections inside it as a sample of about 6e4 in one pixel of a
// 32-spp reference whose neighbours are about 0.1 (summed, it is 25 in that pixel).
// 4 takes in those (two reflections between entering and leaving) and costs at most 2 + 4 + 8 +
// 16 rays, only where the ray meets glass (a convex glass body: about 2 a level).
#define DELTA_TREE_DEPTH 4
// A depth-first walk of the lobe tree holds at most one pending sibling a level.
#define DELTA_TREE_STACK (DELTA_TREE_DEPTH + 1)

// One lobe of the delta material m at sh, met along d, in its shading frame f (wi = -d there;
// bump_n0 the unperturbed normal where m is bump-mapped): u_lobe 0 picks the first lobe
// (reflection where F > 0), 1 the second. Its probability in *pdf (1: the material's only lobe),
// its world direction in *wo, its weight with that probability folded in, in *w, whether it
// refracts in *transmit. False where it leaves by the wrong side of the actual surface or carries
// nothing.
inline bool delta_lobe(const SceneData* sc, const Material* m, const SurfaceHit* sh, vec3 d, Frame f, vec3 wi, vec3 base, vec3 bump_n0, float u_lobe, float* pdf, vec3* wo, vec3* w, bool* transmit) {
    BSDFSample b = bsdf_sample(m, SCENE_BSDF_TABLES(sc), base, wi, u_lobe, (float2)(0.5f, 0.5f));
    *pdf = b.flags != 0 ? b.pdf : 1.0f;
    if (b.flags == 0) return false;
    *w = b.weight * b.pdf;
#ifdef HAS_BUMPMAP
    if (m->bump >= 0) *w *= bump_weight(m, bump_n0, b.wo);
#endif
    *wo = frame_to_world(f, b.wo);
    *transmit = (b.flags & BSDF_TRANSMISSION) != 0;
    return !leaves_wrong_side(sh->ng, -d, *wo, *transmit) && v3_max_comp(*w) > 0.0f;
}

// Every lobe of the delta material m at sh, met along d, into wo, w (weights with their
// probabilities folded in) and transmit; how many (a glass surface 2, a mirror 1, fewer where a
// lobe carries nothing).
inline int delta_lobes(const SceneData* sc, const Material* m, const SurfaceHit* sh, vec3 d, vec3 wo[2], vec3 w[2], bool transmit[2]) {
    Frame f = shading_frame(sc, m, sh);
    vec3 n0 = v3(0.0f, 0.0f, 1.0f);
#ifdef HAS_BUMPMAP
    if (m->bump >= 0) f = bump_frame(&sc->tex, m, sh, -d, &n0);
#endif
    vec3 wi = frame_to_local(f, -d);
    vec3 base = material_base_color(sc, m, sh->uv);
    int n = 0;
    float p, p2;
    if (delta_lobe(sc, m, sh, d, f, wi, base, n0, 0.0f, &p, &wo[n], &w[n], &transmit[n])) n += 1;
    if (p < 1.0f && delta_lobe(sc, m, sh, d, f, wi, base, n0, 1.0f, &p2, &wo[n], &w[n], &transmit[n])) n += 1;
    return n;
}

// The state a branch of the lobe tree carries for SMS's coverage rule and the caustics layer, as
// the path's own (trace_path) would be after the vertex the branch leaves.
typedef struct {
    bool sms_chain;   // every vertex since the SMS receiver may be a vertex of its chain
    int caustic;      // CAUSTIC_* after that vertex
} TreeBranchState;

// Add to *res the emission that paths through delta vertices only meet at vertices depth + 1 ..
// depth + last, summed over every lobe of every such vertex, weighted by beta: sh is the path's
// vertex depth, a delta surface of material m met along d, the first past the camera or past a
// vertex that is not delta. at is the path's state after that vertex (sms_depth its receiver's
// depth, -1: none). What the tree's vertices that are not delta scatter further is the path's to
// sample, as for any vertex.
inline void delta_tree_emission(const SceneData* sc, SurfaceHit s, Material mat, vec3 dir, int depth, int last, vec3 beta, int sms_depth, TreeBranchState at, PathResult* res) {
    vec3 st_o[DELTA_TREE_STACK], st_d[DELTA_TREE_STACK], st_w[DELTA_TREE_STACK];
    int st_prim[DELTA_TREE_STACK], st_vertex[DELTA_TREE_STACK];
    TreeBranchState st[DELTA_TREE_STACK];
    int top = 0;
    int end = depth + last;
    vec3 weight = beta;
    for (;;) {
        // Expand the delta vertex s (index depth) into its lobes.
        vec3 wo[2], w[2];
        bool transmit[2];
        int n = delta_lobes(sc, &mat, &s, dir, wo, w, transmit);
        bool is_caster = (sc->surf.shapes[s.shape].flags & SHAPE_CASTER) != 0;
        for (int k = 0; k < n && top < DELTA_TREE_STACK; ++k) {
            st_o[top] = spawn_ray_origin(sc->geom.num_tris, s.prim, s.p, s.ng, wo[k], RAY_OFFSET_REL);
            st_d[top] = wo[k];
            st_w[top] = weight * w[k];
            st_prim[top] = s.prim;
            st_vertex[top] = depth + 1;
            st[top] = at;
#ifdef SMS
            st[top].sms_chain = lobe_keeps_chain(at.sms_chain, is_caster, &mat, transmit[k]);
#endif
            top += 1;
        }
        // Trace pending branches until one meets a delta vertex within reach.
        bool expand = false;
        while (top > 0 && !expand) {
            top -= 1;
            int light;
            vec3 le;
            SurfaceHit hit_s;
            bool hit = trace_emission(sc, st_o[top], st_d[top], st_prim[top], &hit_s, &le, &light);
            int v = st_vertex[top];
            TreeBranchState b = st[top];
            bool covered = false;
#ifdef SMS
            covered = light >= 0 && sms_covers(sc, sms_depth, b.sms_chain, v - sms_depth - 1, light);
#endif
            if (!covered && !v3_is_black(le)) count_light(res, st_w[top] * le, b.caustic);
            if (!hit || v >= end) continue;
            Material next = sc->materials[sc->surf.shapes[hit_s.shape].material];
            if (!bsdf_is_delta(&next)) continue;
            // The branch's state after vertex v, as the path's would be.
#ifdef SMS
            if (sms_depth >= 0 && !chain_vertex_allowed(sc->surf.shapes[hit_s.shape].flags, v - sms_depth - 1)) b.sms_chain = false;
#endif
#ifdef CAUSTICS_LAYER
            b.caustic = caustic_after(b.caustic, sc->surf.shapes[hit_s.shape].flags, true);
#endif
            s = hit_s;
            mat = next;
            dir = st_d[top];
            weight = st_w[top];
            depth = v;
            at = b;
            expand = true;
        }
        if (!expand) break;
    }
}
#endif

SIMD_SAFE_INLINE PathResult trace_path(const SceneData* sc, vec3 o, vec3 d, Rng* rng, PathCtx* ctx) {
    PathResult res;
    res.L = v3s(0.0f);
    res.caustic = v3s(0.0f);
    vec3 beta = v3s(1.0f);
    float eta = 1.0f;
    bool prev_delta = true;
    float prev_pdf = 0.0f;
    vec3 prev_p = o;
    int skip = -1;
#ifdef CAUSTICS_LAYER
    int caustic_state = CAUSTIC_NONE;
#endif
    int max_depth = sc->consts->max_depth < 0 ? PATH_DEPTH_CAP : sc->consts->max_depth;
    // The share of the emission at the next vertex that this path counts: the taken lobe's
    // probability behind a split vertex (SPLIT_DELTA_LOBES), else all of it.
    float emit_scale = 1.0f;
    // The last vertex whose light delta_tree_emission counted (-1: none), and whether no tree has
    // started since the camera or the last vertex that is not delta. A tree starts at the first
    // glass vertex past either: a mirror before it has one lobe, whose ray the path traces anyway.
    int tree_end = -1;
    bool tree_allowed = true;
#ifdef SMS
    int sms_depth = -1;     // depth of the receiver whose SMS request covers the chain that follows
    bool sms_chain = false; // every vertex after it so far may be a vertex of an SMS chain
    int req_used = 0;
#endif
    for (int depth = 0;; ++depth) {
        Hit h;
        SurfaceHit sh;
        bool hit = trace_closest(&sc->geom, o, d, INF_F, skip, &h);
        if (hit) surface_interaction(&sc->surf, o, d, &h, &sh);
#ifdef HAS_AREA_LIGHT
        if (depth == 0 && sc->consts->hide_emitters) hit = skip_area_emitters(sc, d, &h, &sh, hit);
#endif
        if (!hit) {
#if defined(HAS_ENV_LIGHT) || defined(HAS_ENVMAP)
            // hide_emitters hides the environment from camera rays too; seen through a specular
            // surface it shows, as in Mitsuba 3 (whose test is that the path met a surface).
            int e = sc->consts->env_light;
            if (e >= 0 && !(depth == 0 && sc->consts->hide_emitters) && depth > tree_end) {
                float env_pdf;
                vec3 le = env_light_eval(sc, e, d, &env_pdf);
                float w = prev_delta ? 1.0f : mis_power(prev_pdf, env_pdf);
                count_light(&res, beta * le * (w * emit_scale), PATH_CAUSTIC);
            }
#endif
            break;
        }
        __global const ShapeInfo* shp = &sc->surf.shapes[sh.shape];
        bool is_caster = (shp->flags & SHAPE_CASTER) != 0;
        bool covered = false;
#ifdef SMS
        covered = sms_covers(sc, sms_depth, sms_chain, depth - sms_depth - 1, shp->emitter);
        if (sms_depth >= 0 && !chain_vertex_allowed(shp->flags, depth - sms_depth - 1)) sms_chain = false;
#endif
#ifdef HAS_AREA_LIGHT
        // Only area lights are hit: every other kind has no shape.
        if (shp->emitter >= 0 && v3_dot(sh.ng, d) < 0.0f && !covered && depth > tree_end) {
            float w = prev_delta ? 1.0f : mis_power(prev_pdf, area_light_pdf(sc, shp->emitter, prev_p, sh.p, sh.ng));
            count_light(&res, beta * v3_from4(sc->lights[shp->emitter].radiance) * (w * emit_scale), PATH_CAUSTIC);
        }
#endif
        if (depth + 1 >= max_depth) break;
        Material mat = sc->materials[shp->material];
        const Material* m = &mat;
#ifdef CAUSTICS_LAYER
        caustic_state = caustic_after(caustic_state, shp->flags, bsdf_is_delta(m));
#endif
        Frame f = shading_frame(sc, m, &sh);
        vec3 bump_n0 = v3(0.0f, 0.0f, 1.0f);  // the unperturbed normal, where m is bump-mapped
#ifdef HAS_BUMPMAP
        if (m->bump >= 0) f = bump_frame(&sc->tex, m, &sh, -d, &bump_n0);
#endif
        vec3 wi = frame_to_local(f, -d);
        vec3 base = material_base_color(sc, m, sh.uv);
        if (!bsdf_is_delta(m)) {
            LightSample ls = light_sample(sc, sh.p, rng_next(rng), rng_next2(rng));
            if (ls.pdf > 0.0f) {
                vec3 wo = frame_to_local(f, ls.wi);
                vec3 fv = bsdf_eval(m, SCENE_BSDF_TABLES(sc), base, wi, wo);
#ifdef HAS_BUMPMAP
                if (m->bump >= 0) fv *= bump_weight(m, bump_n0, wo);
#endif
                bool nee_covered = false;
#ifdef SMS
                bool nee_transmits = v3_dot(sh.ng, -d) * v3_dot(sh.ng, ls.wi) < 0.0f;
                nee_covered = is_caster && sms_event(m, nee_transmits) && sms_covers(sc, sms_depth, sms_chain, depth - sms_depth, ls.light);
#endif
                if (!nee_covered && !v3_is_black(fv) && !shadow_ray_blocked(sc, sh.p, sh.ng, sh.prim, ls.wi, ls.dist)) {
                    float w = ls.delta ? 1.0f : mis_power(ls.pdf, bsdf_pdf(m, SCENE_BSDF_TABLES(sc), wi, wo));
                    count_light(&res, beta * fv * ls.radiance * (w / ls.pdf), PATH_CAUSTIC);
                }
            }
        } else {
            rng_next(rng);
            rng_next2(rng);
        }
#ifdef SMS
        // Any vertex that cannot be part of a chain (neither a caster nor a bouncer) ends the
        // chain after the last receiver; a receiver then starts a new one with its request.
        if (!(shp->flags & (SHAPE_CASTER | SHAPE_BOUNCER))) {
            sms_depth = -1;
            if ((shp->flags & SHAPE_RECEIVER) && !bsdf_is_delta(m) && req_used < SMS_REQUESTS_PER_SAMPLE) {
                if (ctx->write_requests) {
                    write_sms_request(ctx, req_used, &sh, f, -d, beta, base, shp->material, depth);
#ifdef HAS_BUMPMAP
                    ctx->req[req_used].n0 = v4_from3(frame_to_world(f, bump_n0), 0.0f);
#endif
                }
                req_used += 1;
                sms_depth = depth;
                sms_chain = true;
            }
        }
#endif
#ifdef SPLIT_DELTA_LOBES
        if (tree_allowed && bsdf_has_two_delta_lobes(m)) {
            // depth + 1 < max_depth here, so the tree reaches at least one vertex.
            int last = max_depth - 1 - depth < DELTA_TREE_DEPTH ? max_depth - 1 - depth : DELTA_TREE_DEPTH;
            TreeBranchState at;
            at.caustic = PATH_CAUSTIC;
#ifdef SMS
            at.sms_chain = sms_chain;
#else
            at.sms_chain = false;
            int sms_depth = -1;
#endif
            delta_tree_emission(sc, sh, mat, d, depth, last, beta, sms_depth, at, &res);
            tree_end = depth + last;
            tree_allowed = false;
        }
#endif
        float u_lobe = rng_next(rng);
        BSDFSample bs = bsdf_sample(m, SCENE_BSDF_TABLES(sc), base, wi, u_lobe, rng_next2(rng));
#ifdef HAS_BUMPMAP
        if (m->bump >= 0) bs.weight *= bump_weight(m, bump_n0, bs.wo);
#endif
        emit_scale = 1.0f;
#ifdef SPLIT_DELTA_LOBES
        // Before the taken lobe is judged: the other lobe's emission counts even where the taken
        // one ends the path.
        if (bsdf_is_delta(m) && bs.flags != 0 && bs.pdf < 1.0f && depth + 1 > tree_end) {
            emit_scale = bs.pdf;
            vec3 wo_o, w_o, le;
            float p_o;
            bool transmit_o;
            int light;
            SurfaceHit so;
            if (delta_lobe(sc, m, &sh, d, f, wi, base, bump_n0, (bs.flags & BSDF_REFLECTION) ? 1.0f : 0.0f, &p_o, &wo_o, &w_o, &transmit_o)) {
                vec3 o_o = spawn_ray_origin(sc->geom.num_tris, sh.prim, sh.p, sh.ng, wo_o, RAY_OFFSET_REL);
                trace_emission(sc, o_o, wo_o, sh.prim, &so, &le, &light);
                bool covered_o = false;
#ifdef SMS
                covered_o = light >= 0 && sms_covers(sc, sms_depth, lobe_keeps_chain(sms_chain, is_caster, m, transmit_o), depth - sms_depth, light);
#endif
                if (!covered_o && !v3_is_black(le)) count_light(&res, beta * w_o * le, PATH_CAUSTIC);
            }
        }
#endif
        if (bs.flags == 0 || !(v3_max_comp(bs.weight) > 0.0f)) break;
        vec3 wo_world = frame_to_world(f, bs.wo);
        bool transmit = (bs.flags & BSDF_TRANSMISSION) != 0;
        if (leaves_wrong_side(sh.ng, -d, wo_world, transmit)) break;
#ifdef SMS
        sms_chain = lobe_keeps_chain(sms_chain, is_caster, m, transmit);
        // SMS weighs its chains by bsdf_eval at the receiver, which has no delta lobe: a path
        // that leaves the receiver by one (plastic's coating) is not in SMS's estimate, so the
        // path tracer keeps what it finds.
        if (sms_depth == depth && (bs.flags & BSDF_DELTA)) sms_chain = false;
#endif
        if (!bsdf_is_delta(m)) {
            tree_allowed = true;
            tree_end = -1;
        }
        beta *= bs.weight;
        eta *= bs.eta;
        prev_delta = (bs.flags & BSDF_DELTA) != 0;
        prev_pdf = bs.pdf;
        prev_p = sh.p;
        if (depth + 1 >= sc->consts->rr_depth) {
            float q = m_min(v3_max_comp(beta) * eta * eta, 0.95f);
            if (rng_next(rng) >= q) break;
            beta *= 1.0f / q;
        }
        o = spawn_ray_origin(sc->geom.num_tris, sh.prim, sh.p, sh.ng, wo_world, RAY_OFFSET_REL);
        d = wo_world;
        skip = sh.prim;
    }
    return res;
}
