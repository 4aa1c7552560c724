// SMS pass: after the path pass has written its SMS requests, one work-item per pixel evaluates
// the requests of its own pixel (biased, unbiased or MNEE per the feature set) and adds the
// result to the pixel's pass sum. The pixel is still the only writer: no atomics.
#include "integrator/sms_core.h"

// The program carries the one estimator its method uses.
#ifndef SMS_UNBIASED
// Biased SMS (Zeltner et al. 2020): M trials per caster, distinct solutions summed, no 1/M.
SIMD_SAFE_INLINE vec3 estimate_biased(const SceneData* sc, const Receiver* rc, int caster, const LightPoint* lp, const WalkConfig* wc, int trials, bool mnee,
                            Rng* rng, int* st, vec3* removed) {
    CasterOffset co = caster_offset(sc, caster, rng);
    vec3 sum = v3s(0.0f);
    SolutionSet set;
    set.n = 0;
    for (int m = 0; m < trials; ++m) {
        RS(Chain) ch;
        bool seed_ok;
        vec3 d0 = trial_direction(sc, rc, caster, lp, mnee, rng);
        if (sms_walk_from(sc, rc, d0, caster, co.m, lp, wc, true, rng, &ch, st, &seed_ok) != WALK_OK) continue;
        if (!solution_set_add(&set, chain_direction(rc, &ch), ch.k, wc->uniqueness, chain_resolution(rc, &ch))) continue;
        vec3 r;
        sum += solution_contribution(sc, rc, &ch, lp, &co, wc, st, &r);
        *removed += r;
    }
    return sum;
}
#endif

#ifdef SMS_UNBIASED
// Whether a trial found the estimate's solution again. Not the uniqueness threshold of biased
// SMS (1 - cos < 1e-5 .. 1e-4, i.e. 4.5e-3 .. 1.4e-2 rad): two distinct solutions that close
// (normal-mapped casters have many, in pairs near every fold of the caustic network) would count
// as one, and the trials would then estimate 1 / (p1 + p2) for each, so the estimate of the pair
// is the p-weighted mean of their contributions instead of their sum (measured: -6.5 % of the
// caustic energy on plane, -12 % on ring-normalmapped, against long path tracing). Two walks converged to the same root
// differ by at most the convergence test's step bound, WALK_STEP_REL x solver threshold in angle
// from x0 each (walk_impl.h, step_within_threshold), so that is the identity's tolerance (a
// tighter user uniqueness threshold still applies). Compared as a chord, |a - b|^2 = 2 (1 - cos),
// which float resolves at these angles where 1 - dot(a, b) rounds to 0. Far from the origin the
// positions themselves are coarser than that angle (a scene translated by 1e4: 1e-3 in float32,
// 1e-4 rad seen from 8 units), and the walks to one root then land up to a few ulps apart; `res`,
// the resolution angle of the solution, then bounds the identity from below (without it the
// trials rarely matched and the estimate of 1/p grew: 2.9x the caustic energy at 1e4).
inline bool same_root(vec3 a, int ka, vec3 b, int kb, const WalkConfig* wc, float res) {
    float angle = 2.0f * (float)WALK_STEP_REL * wc->threshold;
    float chord2 = m_max(m_min(angle * angle, 2.0f * wc->uniqueness), res * res);
    return ka == kb && v3_len2(a - b) < chord2;
}

// Unbiased SMS (Zeltner et al. 2020): one solution, weighted by the number of Bernoulli trials it takes to
// find it again, an unbiased estimate of 1/p. A cap on the trials (counted) bounds the loop.
SIMD_SAFE_INLINE vec3 estimate_unbiased(const SceneData* sc, const Receiver* rc, int caster, const LightPoint* lp, const WalkConfig* wc, int max_trials, Rng* rng,
                              int* st, vec3* removed) {
    CasterOffset co = caster_offset(sc, caster, rng);
    RS(Chain) ch;
    bool seed_ok;
    vec3 d0 = trial_direction(sc, rc, caster, lp, false, rng);
    if (sms_walk_from(sc, rc, d0, caster, co.m, lp, wc, true, rng, &ch, st, &seed_ok) != WALK_OK) return v3s(0.0f);
    vec3 r;
    vec3 c = solution_contribution(sc, rc, &ch, lp, &co, wc, st, &r);
    if (v3_is_black(c)) return c;
    vec3 d = chain_direction(rc, &ch);
    float res = chain_resolution(rc, &ch);
    int k = ch.k;
    for (int n = 1; n <= max_trials; ++n) {
        RS(Chain) tr;
        vec3 dt = trial_direction(sc, rc, caster, lp, false, rng);
        if (sms_walk_from(sc, rc, dt, caster, co.m, lp, wc, true, rng, &tr, st, &seed_ok) == WALK_OK && same_root(chain_direction(rc, &tr), tr.k, d, k, wc, res)) {
            *removed += r * (float)n;
            return c * (float)n;
        }
    }
    stat_add(st, SMS_STAT_TRIAL_CAP, 1);
    return v3s(0.0f);
}
#endif

__kernel void sms_pass(SCENE_ARGS, __global const SMSRequest* requests, int slots, __global const SMSConfig* cfg, __global float4* out_rgb,
                       __global int* out_nonfinite, PASS_CAUSTIC_ARG PASS_CLAMPED_ARG PASS_CASCADE_ARG __global int* sms_stats, int4 tile, uint seed) {
    int gid = get_global_id(0);
    if (gid >= tile.z * tile.w) return;
    SCENE_INIT(sc);
    WalkConfig wc = walk_config(&sc, cfg);
    int st[SMS_STATS_N];
    for (int i = 0; i < SMS_STATS_N; ++i) st[i] = 0;
    vec3 sum = v3s(0.0f);
    PixelTally tally;
    tally_init(&tally);
    for (int r = 0; r < slots; ++r) {
        __global const SMSRequest* rq = &requests[gid * slots + r];
        if (rq->material < 0) continue;
        Receiver rc = receiver_from_request(rq);
        // Own random stream per request: (pixel, sample) of the path, salted by the slot.
        Rng rng = rng_make((uint)rq->pixel, (uint)rq->sample, seed ^ SMS_RNG_SALT ^ ((uint)rq->slot * 0x85ebca6bu));
        LightPoint lp = sms_light_point(&sc, &rng);
        if (!lp.valid) continue;
        vec3 est = v3s(0.0f), removed = v3s(0.0f);
        for (int c = 0; c < sc.consts->num_shapes; ++c) {
            if (!(sc.surf.shapes[c].flags & SHAPE_CASTER)) continue;
#if defined(SMS_UNBIASED)
            est += estimate_unbiased(&sc, &rc, c, &lp, &wc, cfg->max_trials, &rng, st, &removed);
#elif defined(MNEE)
            est += estimate_biased(&sc, &rc, c, &lp, &wc, 1, true, &rng, st, &removed);
#else
            est += estimate_biased(&sc, &rc, c, &lp, &wc, cfg->trials, false, &rng, st, &removed);
#endif
        }
        vec3 c = est * rc.beta;
        // A non-finite estimate is dropped and counted, like a non-finite path sample.
        if (v3_isfinite(c)) sum += tally_request(&tally, c, removed * rc.beta, cfg);
        else out_nonfinite[gid] += 1;
    }
    float4 acc = out_rgb[gid];
    out_rgb[gid] = acc + v4_from3(sum, 0.0f);
#ifdef CAUSTICS_LAYER
    out_caustic[gid] = out_caustic[gid] + v4_from3(sum, 0.0f);
#endif
    tally_write(&tally, gid, TALLY_CLAMPED, TALLY_CASCADES);
    tally_stats(&tally, st);
    for (int i = 0; i < SMS_STATS_N; ++i) sms_stats[gid * SMS_STATS_N + i] = st[i];
}
