// What the BSDF lobes and their dispatch (bsdf/bsdf.h) share: the BSDFSample record, its flags
// and the empty sample. Each lobe header includes this one, so it compiles on its own.
#pragma once

#include "common/math.h"
#include "common/structs.h"

#if defined(HAS_ROUGHCONDUCTOR) || defined(HAS_ROUGHDIELECTRIC) || defined(HAS_ROUGHPLASTIC)
#ifndef HAS_MICROFACET
#define HAS_MICROFACET 1
#endif
#endif

// ---- BSDFSample.flags (0: no sample) ----
#define BSDF_REFLECTION 1
#define BSDF_TRANSMISSION 2
#define BSDF_DELTA 4
#define BSDF_DIFFUSE 8
#define BSDF_GLOSSY 16

// Numbers a lobe reads by material that are too many for Material: the host's tables
// (upload/materials.py), indexed by Material.table. Scenes without such a lobe pass none (0).
typedef __global const float* BSDFTables;

typedef struct {
    vec3 wo;
    vec3 weight;  // f |cos(wo)| / pdf; for delta lobes the discrete weight
    float pdf;    // solid-angle density; for delta lobes the discrete probability of the lobe
    float eta;    // relative IOR crossed: 1 for reflection, eta_it for transmission (Mitsuba's bs.eta)
    int flags;
} BSDFSample;

inline BSDFSample bsdf_no_sample(void) {
    BSDFSample bs;
    bs.wo = v3s(0.0f);
    bs.weight = v3s(0.0f);
    bs.pdf = 0.0f;
    bs.eta = 1.0f;
    bs.flags = 0;
    return bs;
}
