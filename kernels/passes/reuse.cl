// Spatial (and temporal) reuse of specular path samples (Xu, Wang and Wang, sections 4.3-4.5).
//
// Phase 1 (reuse_record): biased SMS at a low sample rate; every solution found becomes a record
// of its pixel (first specular vertex, caster, path depth of the request, chain length),
// de-duplicated as the paper does: two records are the same when the directions from the
// pixel's anchor (the shading point of its centre sample at that depth) to their vertices agree.
// Records of the previous frame, when given, are solved again at the pixel's anchor and the
// solutions they reach merged in the same way (temporal reuse).
// Phase 2 (reuse_pass): each SMS request gathers the records of its pixel's reuse range (a
// size x size block, shifted by half a block on odd samples: reuse_range), de-duplicates them
// against its own shading point, and starts one second-stage walk from each: as many Bernoulli
// trials as there are distinct records, none where the range has none. The distinct solutions
// are summed (paper eq. 2).
#include "integrator/sms_core.h"

// Records a pixel may collect in phase 1 (the host packs them into the frame's pool).
#define REUSE_SCRATCH 16
// Salt of the random stream that solves the previous frame's records again (temporal reuse).
// The kernel's seed is already the host's phase-1 seed (frame seed ^ PHASE1_SEED_SALT), so this
// must differ from that salt: equal, they cancelled, and record j drew the numbers of the path
// tracer's sample j of the same pixel.
#define TEMPORAL_RNG_SALT 0xbb67ae85u
// Starts one request walks in phase 2: its pixel's records (at most the host's
// MAX_REUSE_RECORDS, 128, which tests/integrators/test_kernel_constants.py checks) and at least
// REUSE_RANGE_STARTS distinct ones of the other pixels of its range.
#define REUSE_RANGE_STARTS 64
#define REUSE_MAX_STARTS (128 + REUSE_RANGE_STARTS)
// A walk from a record that goes this many Newton steps without a new lowest residual has
// stalled (walk_impl.h): most such walks start from a solution that does not exist at this
// shading point and went on to the budget. On plane 3 cut 0.6 of its 3.2 iterations a walk for
// 0.46 % of the caustic energy at 256 spp, 4 cut 0.4 for 0.22 % (docs/architecture.md).
#define REUSE_STALL_STEPS 4
// Distinct casters one request draws offset normals for.
#define REUSE_OFFSETS 8
// Request depths a pixel keeps an anchor for (one per SMS request of a sample).
#define REUSE_ANCHORS SMS_REQUESTS_PER_SAMPLE

// A record is a float4: xyz the first specular vertex, w the bits of
// shape (16) | depth (8) << 16 | chain length (3) << 24 | age in frames (5) << 27.
inline uint rec_pack(int shape, int depth, int k, int age) {
    return (uint)(shape & 0xffff) | ((uint)(depth & 0xff) << 16) | ((uint)(k & 7) << 24) | ((uint)(age & 31) << 27);
}
inline int rec_shape(float4 r) { return (int)(as_uint(r.w) & 0xffffu); }
inline int rec_depth(float4 r) { return (int)((as_uint(r.w) >> 16) & 0xffu); }
inline int rec_k(float4 r) { return (int)((as_uint(r.w) >> 24) & 7u); }
inline int rec_age(float4 r) { return (int)(as_uint(r.w) >> 27); }
// The bits two records of one solution share: shape, depth and chain length (not the age).
#define REC_IDENTITY_BITS 0x07ffffffu

inline bool same_record(float4 a, float4 b, vec3 anchor, float threshold) {
    if (rec_shape(a) != rec_shape(b) || rec_depth(a) != rec_depth(b) || rec_k(a) != rec_k(b)) return false;
    // Records hold float32 positions: their resolution angle is float's (sms_core.h).
    vec3 pa = v3_from4(a), pb = v3_from4(b);
    vec3 da = v3_normalize(pa - anchor), db = v3_normalize(pb - anchor);
    return same_solution(da, 0, db, 0, threshold, resolution_angle(anchor, pa, FLT_EPSILON));
}

// Adds `r` unless an equal record is there; false when the list is full.
inline bool record_list_add(float4* list, int* n, int cap, float4 r, vec3 anchor, float threshold) {
    for (int j = 0; j < *n; ++j)
        if (same_record(list[j], r, anchor, threshold)) return true;
    if (*n == cap) return false;
    list[(*n)++] = r;
    return true;
}

// Phase 2 holds a start as the unit direction from the shading point to its record's vertex,
// with the record's bits in w.
inline float4 start_from(float4 rec, vec3 x0) { return v4_from3(v3_normalize(v3_from4(rec) - x0), rec.w); }

// Adds record `rec`, seen from x0, to the starts unless one of them is the same record.
inline void start_list_add(float4* starts, int* n, float4 rec, vec3 x0, float threshold) {
    vec3 p = v3_from4(rec);
    vec3 d = v3_normalize(p - x0);
    // Records hold float32 positions: their resolution angle is float's (sms_core.h).
    float res = resolution_angle(x0, p, FLT_EPSILON);
    uint key = as_uint(rec.w) & REC_IDENTITY_BITS;
    for (int j = 0; j < *n; ++j)
        if ((as_uint(starts[j].w) & REC_IDENTITY_BITS) == key && same_solution(d, 0, v3_from4(starts[j]), 0, threshold, res)) return;
    starts[(*n)++] = v4_from3(d, rec.w);
}

// The reuse range of pixel (px, py) at sample `sample`: [x, z) x [y, w). Ranges are the aligned
// size x size blocks of the pixel's region (an aligned region x region block, which every tile
// of the frame holds whole), on odd samples shifted by half a block and cut at the region's
// edges. A range never leaves the region, so no launch reads the records of another tile, and
// the image does not depend on how the frame is cut into tiles or shared among devices.
inline int4 reuse_range(int px, int py, int sample, int size, int region, int w, int h) {
    int shift = (sample & 1) ? size / 2 : 0;
    int rx0 = px / region * region, ry0 = py / region * region;
    int bx = rx0 + (px - rx0 + shift) / size * size - shift;
    int by = ry0 + (py - ry0 + shift) / size * size - shift;
    return (int4)(max(bx, rx0), max(by, ry0), min(min(bx + size, rx0 + region), w), min(min(by + size, ry0 + region), h));
}

inline Rng request_rng(__global const SMSRequest* rq, uint seed) {
    return rng_make((uint)rq->pixel, (uint)rq->sample, seed ^ SMS_RNG_SALT ^ ((uint)rq->slot * 0x85ebca6bu));
}

// prev_*: the previous frame's pool (temporal reuse), prev_offsets == 0 for none.
__kernel void reuse_record(SCENE_ARGS, __global const SMSRequest* requests, int slots, __global const SMSConfig* cfg, float dedup_threshold,
                           __global const float4* prev_pool, __global const int* prev_offsets, __global const int* prev_counts, int use_prev,
                           int max_age, __global float4* scratch, __global int* scratch_counts, __global int* sms_stats, int4 tile, uint seed) {
    int gid = get_global_id(0);
    if (gid >= tile.z * tile.w) return;
    SCENE_INIT(sc);
    WalkConfig wc = walk_config(&sc, cfg);
    int st[SMS_STATS_N];
    for (int i = 0; i < SMS_STATS_N; ++i) st[i] = 0;
    float4 list[REUSE_SCRATCH];
    int nrec = 0, dropped = 0;
    vec3 anchor_p[REUSE_ANCHORS];
    int anchor_d[REUSE_ANCHORS];
    int nanchor = 0;
#ifdef TEMPORAL
    // Where the previous frame's records are solved again: each anchor's receiver and light point.
    Receiver anchor_rc[REUSE_ANCHORS];
    LightPoint anchor_lp[REUSE_ANCHORS];
#endif
    for (int r = 0; r < slots; ++r) {
        __global const SMSRequest* rq = &requests[gid * slots + r];
        if (rq->material < 0) continue;
        Receiver rc = receiver_from_request(rq);
        // The anchor of this depth: the first request at it, which is the centre sample's.
        int a = -1;
        bool new_anchor = false;
        for (int j = 0; j < nanchor; ++j)
            if (anchor_d[j] == rc.depth0) a = j;
        if (a < 0 && nanchor < REUSE_ANCHORS) {
            a = nanchor++;
            anchor_p[a] = rc.x0;
            anchor_d[a] = rc.depth0;
            new_anchor = true;
        }
        vec3 anchor = a >= 0 ? anchor_p[a] : rc.x0;
        Rng rng = request_rng(rq, seed);
        LightPoint lp = sms_light_point(&sc, &rng);
#ifdef TEMPORAL
        if (new_anchor) {
            anchor_rc[a] = rc;
            anchor_lp[a] = lp;
        }
#endif
        if (!lp.valid) continue;
        for (int c = 0; c < sc.consts->num_shapes; ++c) {
            if (!(sc.surf.shapes[c].flags & SHAPE_CASTER)) continue;
            CasterOffset co = caster_offset(&sc, c, &rng);
            for (int m = 0; m < cfg->trials; ++m) {
                RS(Chain) ch;
                bool seed_ok;
                vec3 d0 = trial_direction(&sc, &rc, c, &lp, false, &rng);
                if (sms_walk_from(&sc, &rc, d0, c, co.m, &lp, &wc, true, &rng, &ch, st, &seed_ok) != WALK_OK) continue;
                float4 rec = v4_from3(RS(r3_to_f3)(ch.root), as_float(rec_pack(c, rc.depth0, ch.k, 0)));
                if (!record_list_add(list, &nrec, REUSE_SCRATCH, rec, anchor, dedup_threshold)) dropped += 1;
            }
        }
    }
#ifdef TEMPORAL
    // Only a temporal sequence's program merges the previous frame's records. They are starting
    // points only: each is solved again at this pixel's anchor of its depth, against this
    // frame's light and casters, and the solution it reaches is merged, de-duplicated against
    // this frame's own. (Merging the old vertices themselves, which a moving light had carried
    // past the de-duplication threshold, doubled the starts gathered in phase 2 for the same
    // solutions.) A record whose depth has no anchor here, or whose walk fails, is dropped.
    if (use_prev) {
        int pixel = tile_pixel(gid, tile, sc.cam->width);
        WalkConfig resolve = wc;
        resolve.max_iterations = cfg->reuse_max_iterations;
        int off = prev_offsets[pixel];
        for (int j = 0; j < prev_counts[pixel]; ++j) {
            float4 rec = prev_pool[off + j];
            int age = rec_age(rec) + 1;
            if (age > max_age) continue;
            int q = -1;
            for (int i = 0; i < nanchor; ++i)
                if (anchor_d[i] == rec_depth(rec)) q = i;
            if (q < 0 || !anchor_lp[q].valid) continue;
            int c = rec_shape(rec);
            Rng rng = rng_make((uint)pixel, (uint)j, seed ^ TEMPORAL_RNG_SALT);
            CasterOffset co = caster_offset(&sc, c, &rng);
            vec3 d0 = v3_normalize(v3_from4(rec) - anchor_rc[q].x0);
            RS(Chain) ch;
            bool seed_ok;
            if (sms_walk_from(&sc, &anchor_rc[q], d0, c, co.m, &anchor_lp[q], &resolve, false, &rng, &ch, st, &seed_ok) != WALK_OK) continue;
            float4 solved = v4_from3(RS(r3_to_f3)(ch.root), as_float(rec_pack(c, rec_depth(rec), ch.k, age)));
            if (!record_list_add(list, &nrec, REUSE_SCRATCH, solved, anchor_p[q], dedup_threshold)) dropped += 1;
        }
    }
#endif
    for (int j = 0; j < nrec; ++j) scratch[gid * REUSE_SCRATCH + j] = list[j];
    scratch_counts[gid] = nrec;
    st[SMS_STAT_REUSE_DROPPED] += dropped;
    for (int i = 0; i < SMS_STATS_N; ++i) sms_stats[gid * SMS_STATS_N + i] = st[i];
}

// Phase 2. reuse_size: side of the reuse range in pixels (a power of two; 1 = own pixel only).
// explore_rate: fresh trials per caster and request (biased SMS trials from a random point of
// the caster) beside the recorded starts, in expectation: its fraction is a Bernoulli trial. fresh / fresh_counts: where the solutions this launch
// found that the pixel's own records do not lead to are written (REUSE_SCRATCH per pixel) when
// record_fresh is set; the host merges them into the pixel's records for the next launch
// (progressive reuse). A solution that an own record leads to is walked first, so it is never
// fresh: own starts come first in the list.
__kernel void reuse_pass(SCENE_ARGS, __global const SMSRequest* requests, int slots, __global const SMSConfig* cfg, __global const float4* pool,
                         __global const int* offsets, __global const int* counts, int reuse_size, int reuse_region, float dedup_threshold, float explore_rate,
                         int record_fresh, __global float4* fresh_out, __global int* fresh_counts, __global float4* out_rgb, __global int* out_nonfinite,
                         PASS_CAUSTIC_ARG PASS_CLAMPED_ARG PASS_CASCADE_ARG __global int* sms_stats, int4 tile, uint seed) {
    int gid = get_global_id(0);
    if (gid >= tile.z * tile.w) return;
    SCENE_INIT(sc);
    WalkConfig wc = walk_config(&sc, cfg);
    // An exploring trial starts anywhere on the caster: it gets the full budget of biased SMS.
    WalkConfig explore = wc;
    // A walk that starts at a recorded vertex converges in a few steps or not at all.
    wc.max_iterations = cfg->reuse_max_iterations;
    wc.stall_steps = REUSE_STALL_STEPS;
    int st[SMS_STATS_N];
    for (int i = 0; i < SMS_STATS_N; ++i) st[i] = 0;
    int w = sc.cam->width, h = sc.cam->height;
    int pixel = tile_pixel(gid, tile, w);
    int px = pixel % w, py = pixel / w;
    bool progressive = record_fresh != 0;
    // The solutions this launch found that the pixel's records did not lead to, as records.
    float4 fresh[REUSE_SCRATCH];
    int nfresh = 0, fresh_dropped = 0;
    vec3 sum = v3s(0.0f);
    PixelTally tally;
    tally_init(&tally);
    for (int r = 0; r < slots; ++r) {
        __global const SMSRequest* rq = &requests[gid * slots + r];
        if (rq->material < 0) continue;
        Receiver rc = receiver_from_request(rq);
        // Gather the records of this depth: the pixel's own first, all of them (its pool records,
        // then this launch's fresh ones), then the range's, distinct as seen from this shading
        // point. Own records are not de-duplicated: two distinct solutions closer than the
        // threshold would merge into one start, the other would be found fresh at every sample
        // and fill the pixel's records with copies of itself. A start is held as the direction
        // from this shading point to its record's vertex: each record is normalised once.
        float4 starts[REUSE_MAX_STARTS];
        int nstart = 0;
        int off = offsets[pixel];
        for (int j = 0; j < counts[pixel] && nstart < REUSE_MAX_STARTS; ++j)
            if (rec_depth(pool[off + j]) == rc.depth0) starts[nstart++] = start_from(pool[off + j], rc.x0);
        for (int j = 0; j < nfresh && nstart < REUSE_MAX_STARTS; ++j)
            if (rec_depth(fresh[j]) == rc.depth0) starts[nstart++] = start_from(fresh[j], rc.x0);
        int nown = nstart;
        // The range's grid moves by half a range on odd samples (reuse_range), so that records
        // cross the ranges' borders and spread through the region as the samples go on.
        int4 range = reuse_range(px, py, rq->sample, reuse_size, reuse_region, w, h);
        for (int qy = range.y; qy < range.w; ++qy)
            for (int qx = range.x; qx < range.z; ++qx) {
                int q = qy * w + qx;
                if (q == pixel) continue;
                int qoff = offsets[q];
                for (int j = 0; j < counts[q] && nstart < REUSE_MAX_STARTS; ++j) {
                    float4 rec = pool[qoff + j];
                    if (rec_depth(rec) == rc.depth0) start_list_add(starts, &nstart, rec, rc.x0, dedup_threshold);
                }
            }
        stat_add(st, SMS_STAT_REUSE_REQUESTS, 1);
        stat_add(st, SMS_STAT_REUSE_STARTS, nstart);  // the recorded starts this request walks
        if (nstart == 0) stat_add(st, SMS_STAT_REUSE_EMPTY, 1);
        if (nstart == 0 && explore_rate == 0.0f) continue;  // no records in the range: no walk at all
        Rng rng = request_rng(rq, seed);
        LightPoint lp = sms_light_point(&sc, &rng);
        if (!lp.valid) continue;
        int explore_trials = (int)explore_rate;
        float explore_frac = explore_rate - (float)explore_trials;
        if (explore_frac > 0.0f && rng_next(&rng) < explore_frac) explore_trials += 1;
        if (nstart == 0 && explore_trials == 0) continue;
        SolutionSet set;
        set.n = 0;
        // Most starts of a range are the same solution seen from neighbouring pixels: their walks
        // stop as soon as Newton predicts one this request already holds.
        wc.known = &set;
        explore.known = &set;
        vec3 est = v3s(0.0f), removed = v3s(0.0f);
        // One offset normal per caster and request, drawn when the caster is first met.
        int offset_caster[REUSE_OFFSETS];
        CasterOffset offsets_drawn[REUSE_OFFSETS];
        int noff = 0;
        int ncasters = sc.consts->num_shapes;
        // The recorded starts, then explore_trials fresh trials on every caster.
        for (int j = 0; j < nstart + ncasters * explore_trials; ++j) {
            bool recorded = j < nstart;
            int c = recorded ? rec_shape(starts[j]) : (j - nstart) / explore_trials;
            if (!recorded && !(sc.surf.shapes[c].flags & SHAPE_CASTER)) continue;
            int o = -1;
            for (int q = 0; q < noff; ++q)
                if (offset_caster[q] == c) o = q;
            if (o < 0) {
                o = noff < REUSE_OFFSETS ? noff++ : REUSE_OFFSETS - 1;
                offset_caster[o] = c;
                offsets_drawn[o] = caster_offset(&sc, c, &rng);
            }
            CasterOffset co = offsets_drawn[o];
            RS(Chain) ch;
            bool seed_ok;
            vec3 d0 = recorded ? v3_from4(starts[j]) : trial_direction(&sc, &rc, c, &lp, false, &rng);
            int walks0 = st[SMS_STAT_WALKS], it0 = st[SMS_STAT_ITERATIONS];
            int e = sms_walk_from(&sc, &rc, d0, c, co.m, &lp, recorded ? &wc : &explore, !recorded, &rng, &ch, st, &seed_ok);
            if (!recorded) {
                stat_add(st, SMS_STAT_EXPLORE_WALKS, st[SMS_STAT_WALKS] - walks0);
                stat_add(st, SMS_STAT_EXPLORE_ITERATIONS, st[SMS_STAT_ITERATIONS] - it0);
            }
            if (e != WALK_OK) continue;
            if (!solution_set_add(&set, chain_direction(&rc, &ch), ch.k, wc.uniqueness, chain_resolution(&rc, &ch))) continue;
            if (progressive && j >= nown) {
                float4 rec = v4_from3(RS(r3_to_f3)(ch.root), as_float(rec_pack(c, rc.depth0, ch.k, 0)));
                // Distinct by the solutions' identity (the set's), not by the coarser threshold
                // that merges a range's records: two distinct solutions closer than that would
                // keep only one record, and the other would be found fresh at every sample.
                if (!record_list_add(fresh, &nfresh, REUSE_SCRATCH, rec, rc.x0, wc.uniqueness)) fresh_dropped += 1;
            }
            vec3 rm;
            est += solution_contribution(&sc, &rc, &ch, &lp, &co, &wc, st, &rm);
            removed += rm;
        }
        vec3 c = est * rc.beta;
        if (v3_isfinite(c)) sum += tally_request(&tally, c, removed * rc.beta, cfg);
        else out_nonfinite[gid] += 1;
    }
    out_rgb[gid] = out_rgb[gid] + v4_from3(sum, 0.0f);
#ifdef CAUSTICS_LAYER
    out_caustic[gid] = out_caustic[gid] + v4_from3(sum, 0.0f);
#endif
    if (progressive) {
        for (int j = 0; j < nfresh; ++j) fresh_out[gid * REUSE_SCRATCH + j] = fresh[j];
        fresh_counts[gid] = nfresh;
        st[SMS_STAT_REUSE_DROPPED] += fresh_dropped;
    }
    tally_write(&tally, gid, TALLY_CLAMPED, TALLY_CASCADES);
    tally_stats(&tally, st);
    for (int i = 0; i < SMS_STATS_N; ++i) sms_stats[gid * SMS_STATS_N + i] = st[i];
}
