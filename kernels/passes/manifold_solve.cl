// Batch entry points of the manifold walk for kernel-level checks (causticl.manifold):
// manifold_solve runs one walk per item, manifold_eval evaluates the chain constraints and their
// Jacobian blocks at given vertex positions.
#include "integrator/sms_core.h"

#define INIT_PRIMARY 0   // init: a primary sample (u1, u2) on the caster, the SMS seed
#define INIT_VERTICES 1  // init: the positions of the chain's vertices

// One ray from a (non-surface) point toward `target`: the offset follows the direction itself,
// since the API's points carry no surface normal.
inline vec3 api_origin(vec3 p, vec3 dir) { return offset_ray_origin(p, dir, dir); }

__kernel void manifold_solve(SCENE_ARGS, __global const float4* shading_points, __global const float4* light_points, __global const float4* init, int init_mode,
                             int init_k, int caster, int halfvector, int twostage, int max_iterations, int stall_steps, float threshold, __global float4* out_vertices,
                             __global int* out_info, int n) {
    int gid = get_global_id(0);
    if (gid >= n) return;
    SCENE_INIT(sc);
    Receiver rc;
    rc.x0 = v3_from4(shading_points[gid]);
    rc.ng0 = v3s(0.0f);
    rc.prim0 = -1;
    rc.depth0 = 0;
    // The API's light points are points (a point light's walk).
    LightPoint lp;
    lp.p = v3_from4(light_points[gid]);
    lp.n = v3s(0.0f);
    lp.radiance = v3s(0.0f);
    lp.weight = 1.0f;
    lp.spot = -1;
    lp.point = true;
    lp.directional = false;
    lp.valid = true;
    vec3 target;
    if (init_mode == INIT_PRIMARY) {
        float4 u = init[gid];
        target = sample_shape(&sc, caster, (float2)(u.x, u.y), u.z).p;
    } else {
        target = v3_from4(init[gid * init_k]);
    }
    vec3 dir = v3_normalize(target - rc.x0);
    // The start direction stands in for x0's surface normal: the walk's rays leave x0 offset
    // along it (as api_origin), while its constraints keep the exact x0. Moving x0 itself would
    // solve for another shading point, off by 2^-20 of its coordinates (1e-2 at 1e4).
    rc.ng0 = dir;
    WalkConfig wc;
    wc.max_iterations = max_iterations;
    wc.threshold = threshold;
    // One walk alone: no solution set to tell its solution apart from (wc.known is 0).
    wc.uniqueness = 0.0f;
    wc.halfvector = halfvector != 0;
    wc.twostage = twostage != 0;
    wc.clamp = false;
    wc.max_depth = -1;
    wc.min_seg = WALK_MIN_SEGMENT_REL * sc.consts->scene_radius;
    wc.known = 0;
    wc.stall_steps = stall_steps;
    int st[SMS_STATS_N];
    for (int i = 0; i < SMS_STATS_N; ++i) st[i] = 0;
    Rng rng = rng_make((uint)gid, 0u, 0x51ed270bu);
    RS(Chain) ch;
    bool seed_ok;
    int e = sms_walk_from(&sc, &rc, dir, caster, v3(0.0f, 0.0f, 1.0f), &lp, &wc, true, &rng, &ch, st, &seed_ok);
    for (int i = 0; i < MAX_CHAIN; ++i) {
        vec3 p = i < ch.k ? RS(r3_to_f3)(ch.v[i].p) : v3s(NAN);
        out_vertices[gid * MAX_CHAIN + i] = v4_from3(p, 0.0f);
    }
    out_info[gid * 4 + 0] = e;
    out_info[gid * 4 + 1] = st[SMS_STAT_ITERATIONS];
    out_info[gid * 4 + 2] = seed_ok ? ch.k : 0;
    out_info[gid * 4 + 3] = st[SMS_STAT_ITERATIONS_STAGE1];
}

// Constraint value and blocks at the chain through the given vertex positions: vertex i is the
// hit of a ray from the previous point toward position i (its shape must be a caster/bouncer).
// Output per item and vertex: C (2), A (4), B (4), N (4) as 14 floats, padded to 16.
__kernel void manifold_eval(SCENE_ARGS, __global const float4* shading_points, __global const float4* light_points, __global const float4* verts, int k,
                            int halfvector, __global float* out, __global int* out_err, int n) {
    int gid = get_global_id(0);
    if (gid >= n) return;
    SCENE_INIT(sc);
    RS(Chain) ch;
    ch.k = k;
    vec3 prev = v3_from4(shading_points[gid]);
    rfloat3 prev_r = RS(r3_from3)(prev);  // in the walk's precision: the true origin of the next ray
    vec3 prev_ng = v3s(0.0f);
    int prev_prim = -1;
    int err = WALK_OK;
    for (int i = 0; i < k && err == WALK_OK; ++i) {
        vec3 target = v3_from4(verts[gid * k + i]);
        vec3 dir = v3_normalize(target - prev);
        vec3 o = prev_prim < 0 ? api_origin(prev, dir) : spawn_ray_origin(sc.geom.num_tris, prev_prim, prev, prev_ng, dir, RAY_OFFSET_REL);
        Hit h;
        if (!trace_closest(&sc.geom, o, dir, INF_F, prev_prim, &h)) {
            err = WALK_MISSED;
            break;
        }
        RS(make_vertex)(&sc, &h, RS(r3_from3)(o), prev_r, RS(r3_from3)(dir), 0.0f, (rfloat3)(RL(0.0), RL(0.0), RL(1.0)), &ch.v[i]);
        prev_r = ch.v[i].p;
        prev = RS(r3_to_f3)(prev_r);
        prev_ng = RS(r3_to_f3)(ch.v[i].gn);
        prev_prim = ch.v[i].prim;
    }
    RS(ChainSystem) sys;
    rfloat3 z = (rfloat3)(RL(0.0));
    if (err == WALK_OK)
        err = RS(chain_system)(&ch, RS(r3_from3)(v3_from4(shading_points[gid])), RS(r3_from3)(v3_from4(light_points[gid])), false, z, z, halfvector != 0,
                               WALK_MIN_SEGMENT_REL * (rfloat)sc.consts->scene_radius, &sys);
    out_err[gid] = err;
    for (int i = 0; i < k; ++i) {
        __global float* o = out + (gid * k + i) * 16;
        if (err != WALK_OK) {
            for (int j = 0; j < 16; ++j) o[j] = NAN;
            continue;
        }
        o[0] = (float)sys.C[i].x;
        o[1] = (float)sys.C[i].y;
        rfloat4 m[3] = {sys.A[i], sys.B[i], sys.N[i]};
        for (int b = 0; b < 3; ++b) {
            o[2 + 4 * b] = (float)m[b].x;
            o[3 + 4 * b] = (float)m[b].y;
            o[4 + 4 * b] = (float)m[b].z;
            o[5 + 4 * b] = (float)m[b].w;
        }
        // The hit positions and the vertex's (u, v) scales, for the caller's finite differences.
        vec3 p = RS(r3_to_f3)(ch.v[i].p);
        o[14] = p.x;
        o[15] = p.y;
    }
}
