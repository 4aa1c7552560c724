// Test entry points for kernels/scene/envmap.h (tests/kernels/test_envmap.py): the envmap's
// buffers as the renderer uploads them (upload/envmap.py), one direction or sample per work-item.
#include "scene/envmap.h"
#include "common/rng.h"

#define ENVMAP_ARGS __global const EnvMapInfo* info, __global const float4* texels, __global const float* tables

inline EnvMapData make_envmap(ENVMAP_ARGS) {
    EnvMapData em;
    em.info = info;
    em.texels = texels;
    em.tables = tables;
    return em;
}

// out[i] = (radiance arriving from dirs[i], its solid-angle density under envmap_sample)
__kernel void envmap_eval_test(ENVMAP_ARGS, __global const float4* dirs, __global float4* out, int n) {
    int i = get_global_id(0);
    if (i >= n) return;
    EnvMapData em = make_envmap(info, texels, tables);
    float pdf;
    vec3 r = envmap_eval(&em, v3_from4(dirs[i]), &pdf);
    out[i] = v4_from3(r, pdf);
}

// Sample i from the counter-based RNG: dir_pdf[i] = (direction, pdf), radiance[i] = (radiance, 0).
__kernel void envmap_sample_test(ENVMAP_ARGS, uint seed, __global float4* dir_pdf, __global float4* radiance, int n) {
    int i = get_global_id(0);
    if (i >= n) return;
    EnvMapData em = make_envmap(info, texels, tables);
    Rng rng = rng_make((uint)i, 0u, seed);
    vec3 wi;
    float pdf;
    vec3 r = envmap_sample(&em, rng_next2(&rng), &wi, &pdf);
    dir_pdf[i] = v4_from3(wi, pdf);
    radiance[i] = v4_from3(r, 0.0f);
}
