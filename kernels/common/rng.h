// Counter-based random numbers: every value is a hash of (pixel, sample, dimension, seed), so an
// image depends only on the seed, never on work-group size, pass size or how the frame is split
// across devices.
#pragma once

// pcg4d (Jarzynski and Olano, "Hash Functions for GPU Rendering", JCGT 2020): a 4D -> 4D
// integer hash of high statistical quality for its cost; multiply, add, xor-shift only.
inline uint4 rng_pcg4d(uint4 v) {
    v = v * 1664525u + 1013904223u;
    v.x += v.y * v.w;
    v.y += v.z * v.x;
    v.z += v.x * v.y;
    v.w += v.y * v.z;
    v ^= v >> 16u;
    v.x += v.y * v.w;
    v.y += v.z * v.x;
    v.z += v.x * v.y;
    v.w += v.y * v.z;
    return v;
}

typedef struct {
    uint stream;  // pixel index, or any other stream id (a trial, a light sample ...)
    uint sample;  // sample index within the stream
    uint dim;     // next dimension to draw
    uint seed;
} Rng;

inline Rng rng_make(uint stream, uint sample, uint seed) {
    Rng r;
    r.stream = stream;
    r.sample = sample;
    r.dim = 0u;
    r.seed = seed;
    return r;
}

// 24 random bits map exactly onto float32 values in [0, 1): the result is never 1.
inline float rng_u01(uint x) { return (float)(x >> 8) * 0x1p-24f; }

inline float rng_next(Rng* r) {
    uint4 h = rng_pcg4d((uint4)(r->stream, r->sample, r->dim, r->seed));
    r->dim += 1u;
    return rng_u01(h.x);
}

inline float2 rng_next2(Rng* r) {
    uint4 h = rng_pcg4d((uint4)(r->stream, r->sample, r->dim, r->seed));
    r->dim += 1u;
    return (float2)(rng_u01(h.x), rng_u01(h.y));
}

inline float4 rng_next4(Rng* r) {
    uint4 h = rng_pcg4d((uint4)(r->stream, r->sample, r->dim, r->seed));
    r->dim += 1u;
    return (float4)(rng_u01(h.x), rng_u01(h.y), rng_u01(h.z), rng_u01(h.w));
}

// A child stream for work spawned from this one (a sample's later camera paths): independent of
// the parent's later draws, still a pure function of the parent's counters. The salt enters only
// after the parent's counters are hashed: folded into the seed (seed ^ salt), the consecutive
// salts of one seed were those of the next seed's children (seed 1 with salt s + 3 is seed 0
// with s + 2), and renders with different seeds shared their later paths.
inline Rng rng_fork(const Rng* r, uint salt) {
    uint4 h = rng_pcg4d((uint4)(r->stream, r->sample, r->dim ^ 0x9e3779b9u, r->seed));
    h = rng_pcg4d((uint4)(h.x, h.y, h.z, h.w ^ salt));
    return rng_make(h.x, h.y, h.z);
}
