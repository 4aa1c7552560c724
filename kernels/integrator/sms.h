// Specular manifold sampling estimators (Zeltner et al. 2020): biased (M trials, distinct
// solutions summed), unbiased (Bernoulli trials until the same solution is found again) and MNEE
// (one deterministic start), over chains of up to MAX_CHAIN specular vertices between a receiver
// shading point and a point on a caustic emitter.
#pragma once
#include "common/math.h"
#include "common/structs.h"

// A receiver shading point at which the path tracer asks for SMS (written by the path pass, read
// by the SMS pass). Declared without feature switches so that its layout can be checked.
typedef struct {
    float4 p;      // shading point
    float4 ng;     // geometric normal (the side the path arrived from is +)
    float4 ns;     // shading normal
    float4 ss;     // shading tangent s (t = ns x ss)
    float4 wi;     // unit direction toward the previous path vertex
    float4 beta;   // path throughput up to this vertex
    float4 base;   // the receiver's base colour (texture already evaluated)
    float4 n0;     // with HAS_BUMPMAP: the normal a bump map tilted (scene/bumpmap.h), world space
    int prim;
    int material;  // -1: empty slot
    int depth;     // path vertex index of the shading point
    int sample;    // sample index (for the random streams)
    int pixel;     // pixel index in the rendered window (for the random streams)
    int slot;      // which request of its sample
    int pad0;
    int pad1;
} SMSRequest;

// Runtime SMS settings (kernel argument buffer; not compile-time, to keep programs few).
typedef struct {
    float solver_threshold;
    float uniqueness_threshold;
    float outlier_min;   // render.outliers=reweight: top of the first cascade (sample luminance)
    float outlier_base;  // ratio of consecutive cascades' thresholds
    int trials;          // M (biased SMS, reuse phase 1)
    int max_trials;      // cap of the unbiased Bernoulli loop
    int max_iterations;
    int halfvector;
    int twostage;
    int clamp_geometry;
    int max_depth;       // the integrator's max_depth (-1: none); chains must fit in it
    int reuse_max_iterations;  // budget of a walk started from a reuse record
} SMSConfig;

// Receiver vertices per path sample that get an SMS estimate: the first sees the caustics that
// are directly visible or seen through specular vertices; the second their diffuse
// interreflection. Deeper receivers are left to path tracing.
#define SMS_REQUESTS_PER_SAMPLE 2

// Per-pixel counters of the SMS pass (summed on the host into the stats' `manifold` block).
#define SMS_STAT_WALKS 0
#define SMS_STAT_SUCCESSES 1
#define SMS_STAT_ITERATIONS 2
#define SMS_STAT_WALKS_STAGE1 3
#define SMS_STAT_ITERATIONS_STAGE1 4
#define SMS_STAT_WALKS_STAGE2 5
#define SMS_STAT_ITERATIONS_STAGE2 6
#define SMS_STAT_SEED_FAILURES 7
#define SMS_STAT_SOLUTIONS 8
#define SMS_STAT_CLAMPED 9
#define SMS_STAT_TRIAL_CAP 10
#define SMS_STAT_FAILURE0 11  // + WALK_* cause (10 causes)
#define SMS_STAT_REUSE_REQUESTS 21  // phase 2: requests seen
#define SMS_STAT_REUSE_STARTS 22    // phase 2: distinct starts gathered (the trials)
#define SMS_STAT_REUSE_EMPTY 23     // phase 2: requests whose range had no record (no walk)
#define SMS_STAT_REUSE_DROPPED 24   // records beyond a pixel's scratch capacity (phase 1, phase 2's fresh ones)
#define SMS_STAT_TOO_DEEP 25        // solutions whose path would exceed max_depth (not summed)
#define SMS_STAT_DUPLICATES 26      // walks stopped on a solution the estimate already held
#define SMS_STAT_DUPLICATE_ITERATIONS 27  // the Newton iterations of those walks
#define SMS_STAT_WEIGHT_FULL 28     // float bits: luminance of the estimates without the clamp
#define SMS_STAT_WEIGHT_REMOVED 29  // float bits: luminance of what the clamp removed
#define SMS_STAT_EXPLORE_WALKS 30      // phase 2: walks of the fresh trials (in walks too)
#define SMS_STAT_EXPLORE_ITERATIONS 31  // the Newton iterations of those walks
#define SMS_STAT_STALLED 32  // walks stopped as stalled (WALK_STALLED; in the no_progress failures too)
#define SMS_STATS_N 33

// Distinct solutions one biased estimate can hold; beyond it new solutions are not summed
// (counted as SMS_STAT_SOLUTIONS overflow by the host: solutions > capacity never happens
// below M = SMS_MAX_SOLUTIONS).
#define SMS_MAX_SOLUTIONS 64
// Salt separating the SMS random streams from the path's own.
#define SMS_RNG_SALT 0x2545f491u
