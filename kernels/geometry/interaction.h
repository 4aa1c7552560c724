// Surface interaction for shading: the float instance of the precision-generic differential
// geometry (geometry/diffgeom_impl.h), filled from a traversal hit.
#pragma once
#include "common/math.h"
#include "common/structs.h"
#include "geometry/traverse.h"

// Buffers the differential geometry reads besides the traversal's own.
typedef struct {
    __global const ShapeInfo* shapes;
    __global const AnalyticPrim* analytic;
#ifdef HAS_TRIANGLES
    __global const int4* tri_vidx;     // vertex indices and the shape of each triangle
    __global const float4* vert_pos;
    __global const float4* vert_n;     // w unused
    __global const float2* vert_uv;
#endif
    int num_triangles;
} SurfaceData;

#undef REAL_DOUBLE
#include "geometry/diffgeom_impl.h"

typedef DiffGeom_f SurfaceHit;

inline void surface_interaction(const SurfaceData* sd, vec3 o, vec3 d, const Hit* h, SurfaceHit* sh) {
    diffgeom_f(sd, h->prim, o + d * h->t, h->u, h->v, sh);
}

inline int prim_shape(const SurfaceData* sd, int prim) {
#ifdef HAS_TRIANGLES
    if (prim < sd->num_triangles) return sd->tri_vidx[prim].w;
#endif
    return sd->analytic[prim - sd->num_triangles].shape;
}
