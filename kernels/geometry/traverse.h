// Closest-hit and any-hit ray queries over the scene BVH (built by hostpy/causticl/upload/bvh.py).
//
// The BVH is 8-wide: a node holds the boxes of up to eight children as six float8 rows, so one
// node test is a handful of SIMD instructions, written with explicit vectors because PoCL runs
// each work-item of a looping kernel as scalar code otherwise. Children are visited nearest
// first. Leaves hold packets of four triangles (kernels/geometry/intersect.h) or a run of
// analytic primitives.
//
// Primitive ids: triangles 0..T-1 in the order given to the builder, analytic primitives T + i
// for AnalyticPrim i. Rays are o + t d, t > 0 and t < tmax; d need not be unit length (t is in
// units of |d|) but must not be zero; tmax may be INFINITY.
//
// Hit.u, Hit.v per kind:
//   triangle:         barycentrics of vertices 1 and 2 (p = v0 + u (v1 - v0) + v (v2 - v0))
//   rectangle, disk:  local coordinates x, y (p = center + x ax + y ay)
//   sphere:           n . ax and n . ay, n the unit outward normal (object-frame x and y of n)
//   cylinder:         n . ax, and the axial coordinate over the length (0 at p0, 1 at the far end)
//
// Feature switches (defined by the host when the scene has the kind): HAS_TRIANGLES,
// HAS_RECTANGLE, HAS_DISK, HAS_SPHERE, HAS_CYLINDER. The kernel argument list is the same for every
// subset (GEOMETRY_ARGS; absent kinds get placeholder buffers), their code vanishes.
#pragma once
#include "common/math.h"
#include "common/structs.h"
#include "geometry/intersect.h"

#if defined(HAS_RECTANGLE) || defined(HAS_DISK) || defined(HAS_SPHERE) || defined(HAS_CYLINDER)
#define GEOM_HAS_ANALYTIC 1
#endif

// ---- layout shared with the host (opencl/constants.py; tests/kernels/test_structs.py probes them) ----
#define BVH_WIDTH 8
// Node: rows lo_x, hi_x, lo_y, hi_y, lo_z, hi_z (float8 each), then the child slots (int8).
#define BVH_NODE_ROWS 7
#define BVH_CHILD_ROW 6
// Traversal stack entries. A path pushes at most (children - 1) per node; the builder checks
// that no root-to-leaf path needs more, and its depth limit (40 SAH levels, then medians) keeps
// the need below 7/3 * 72 < 170 for any input.
#define BVH_STACK_SIZE 192
// Child slot encoding: >= 0 an inner node; < 0 a leaf, ~slot = offset << 4 | (count - 1) << 1 | kind,
// kind 0: `count` triangle packets from packet `offset`; kind 1: `count` analytic primitives,
// entries offset.. of analytic_ids. Empty slots have an empty box and are never entered.
#define BVH_LEAF_ANALYTIC 1
#define BVH_LEAF_COUNT_SHIFT 1
#define BVH_LEAF_COUNT_MASK 7
#define BVH_LEAF_OFFSET_SHIFT 4
// Box test slack: with tfar scaled by 1 + 2 gamma(3) a box the ray truly crosses is never culled
// by rounding (Ize 2013, "Robust BVH Ray Traversal"), so the watertight triangle test is not undone.
#define BVH_TFAR_SCALE 1.0000004f
// Replaces zero direction components so that 1/d is finite and (plane - o) / d never meets 0 * inf.
#define BVH_MIN_DIR 1e-30f

typedef struct {
    float t;
    float u;
    float v;
    int prim;
} Hit;

typedef struct {
    __global const float4* nodes;
    __global const float4* tris;
    __global const int* tri_loc;          // triangle id -> packet * 4 + lane
    __global const AnalyticPrim* analytic;
    __global const int* analytic_ids;     // analytic leaf entries -> AnalyticPrim index
    int num_tris;
} Geometry;

#define GEOMETRY_ARGS                                                                             \
    __global const float4 *geom_nodes, __global const float4 *geom_tris, __global const int *geom_tri_loc, \
        __global const AnalyticPrim *geom_analytic, __global const int *geom_analytic_ids, int geom_num_tris

#define GEOMETRY_INIT(g)                                                                          \
    Geometry g;                                                                                   \
    g.nodes = geom_nodes;                                                                         \
    g.tris = geom_tris;                                                                           \
    g.tri_loc = geom_tri_loc;                                                                     \
    g.analytic = geom_analytic;                                                                   \
    g.analytic_ids = geom_analytic_ids;                                                           \
    g.num_tris = geom_num_tris

// ---- vector helpers for the node test ----
typedef float8 bvh_vf;
typedef int8 bvh_vi;
#ifdef CAUSTICL_POCL
#define bvh_vmin(a, b) __builtin_elementwise_min(a, b)
#define bvh_vmax(a, b) __builtin_elementwise_max(a, b)
#define bvh_ctz(x) __builtin_ctz(x)
#else
#define bvh_vmin(a, b) fmin(a, b)
#define bvh_vmax(a, b) fmax(a, b)
#define bvh_ctz(x) (31 - clz((x) & -(x)))
#endif

// CAUSTICL_X86_AVX (bvh.device_defines: a PoCL CPU device on an x86-64 host with AVX) enables
// two things only such a device allows: vmovmskps for the child mask, and prefetches.
#define BVH_PREFETCH_BYTES 256  // a node (224 bytes) or the first 1.6 packets of a leaf

#ifdef CAUSTICL_X86_AVX
// Bit i set where lane i of the comparison mask is set: one vmovmskps.
inline int bvh_mask_bits(bvh_vi m) { return __builtin_ia32_movmskps256(as_float8(m)); }

// Starts loading a pushed child while the nearer one is traversed (10-20% on incoherent rays).
// PoCL's prefetch() is empty and __builtin_prefetch takes private pointers only; on a CPU device
// all address spaces are one, so the global address goes through an integer.
inline void bvh_prefetch_child(const Geometry* g, int c) {
    if (c >= 0) {
        ulong a = (ulong)(g->nodes + c * (BVH_NODE_ROWS * BVH_WIDTH / 4));
        for (int k = 0; k < BVH_PREFETCH_BYTES; k += 64) __builtin_prefetch((const void*)(a + k), 0, 3);
    }
#ifdef HAS_TRIANGLES
    else if ((~c & BVH_LEAF_ANALYTIC) == 0) {
        ulong a = (ulong)(g->tris + ((~c) >> BVH_LEAF_OFFSET_SHIFT) * TRI_PACKET_FLOAT4S);
        for (int k = 0; k < BVH_PREFETCH_BYTES; k += 64) __builtin_prefetch((const void*)(a + k), 0, 3);
    }
#endif
}
#else
inline void bvh_prefetch_child(const Geometry* g, int c) {}

// Bit i set where lane i of the comparison mask is set.
inline int bvh_mask_bits(bvh_vi m) {
    m &= (bvh_vi)(1, 2, 4, 8, 16, 32, 64, 128);
    int4 a = m.lo | m.hi;
    int2 b = a.lo | a.hi;
    return b.x | b.y;
}
#endif

inline float bvh_safe_dir(float d) { return m_abs(d) < BVH_MIN_DIR ? m_copysign(BVH_MIN_DIR, d) : d; }

#ifdef GEOM_HAS_ANALYTIC
// Local parameters (u, v) of an analytic hit, computed once for the final hit. Forced inline
// although it does not loop: Intel's CPU compiler kept it out of line and it returned wrong (u, v)
// for most rays (common/math.h, SIMD_SAFE_INLINE).
SIMD_SAFE_INLINE void analytic_hit_uv(__global const AnalyticPrim* a, vec3 o, vec3 d, float t, float* u, float* v) {
    vec3 f = o - v3_from4(a->center) + d * t;
    int kind = a->kind;
    if (kind == SHAPE_RECTANGLE || kind == SHAPE_DISK) {
        *u = v3_dot(v3_from4(a->inv_x), f);
        *v = v3_dot(v3_from4(a->inv_y), f);
    } else if (kind == SHAPE_SPHERE) {
        vec3 n = v3_normalize(f);
        *u = v3_dot(n, v3_from4(a->ax));
        *v = v3_dot(n, v3_from4(a->ay));
    } else {
        vec3 axis = v3_from4(a->az);
        float z = v3_dot(f, axis);
        vec3 n = v3_normalize(f - axis * z);
        *u = v3_dot(n, v3_from4(a->ax));
        *v = z / a->az.w;
    }
}

// Tests one analytic primitive; returns its hit distance in (0, t_max) or t_max on a miss.
inline float analytic_leaf_test(const Geometry* g, int id, vec3 o, vec3 d, float t_max, int skip_prim) {
    __global const AnalyticPrim* a = g->analytic + id;
    int prim = g->num_tris + id;
    float t = t_max;
    bool hit = false;
    switch (a->kind) {
#ifdef HAS_RECTANGLE
        case SHAPE_RECTANGLE:
            hit = prim != skip_prim && rectangle_intersect(a, o, d, t_max, &t);
            break;
#endif
#ifdef HAS_DISK
        case SHAPE_DISK:
            hit = prim != skip_prim && disk_intersect(a, o, d, t_max, &t);
            break;
#endif
#ifdef HAS_SPHERE
        case SHAPE_SPHERE:
            hit = sphere_intersect(a, o, d, quadric_tmin(a->center.w, o, d, prim == skip_prim), t_max, &t);
            break;
#endif
#ifdef HAS_CYLINDER
        case SHAPE_CYLINDER:
            hit = cylinder_intersect(a, o, d, quadric_tmin(a->center.w, o, d, prim == skip_prim), t_max, &t);
            break;
#endif
        default:
            break;
    }
    return hit ? t : t_max;
}
#endif

// The traversal shared by both queries; any_hit is a constant at each call site, so each gets
// its own specialised copy.
__attribute__((always_inline)) inline bool bvh_trace(const Geometry* g, vec3 o, vec3 d, float tmax, int skip_prim,
                                                     const bool any_hit, Hit* hit) {
    // A ray with a NaN or infinite component misses. Its box tests would otherwise all pass (the
    // min/max of the slab test drop NaN operands), empty child slots included, whose slot 0 is
    // the root: the traversal would push the root again and again past the end of its stack.
    if (!(v3_isfinite(o) && v3_isfinite(d)) || m_isnan(tmax)) return false;
    float ix = 1.0f / bvh_safe_dir(d.x), iy = 1.0f / bvh_safe_dir(d.y), iz = 1.0f / bvh_safe_dir(d.z);
    // Rows of the near and far planes per axis follow the direction's sign: no min/max per axis.
    int nx = ix < 0.0f, ny = iy < 0.0f, nz = iz < 0.0f;
    int row_nx = nx, row_fx = 1 - nx, row_ny = 2 + ny, row_fy = 3 - ny, row_nz = 4 + nz, row_fz = 5 - nz;
    bvh_vf vox = (bvh_vf)(o.x), voy = (bvh_vf)(o.y), voz = (bvh_vf)(o.z);
    bvh_vf vix = (bvh_vf)(ix), viy = (bvh_vf)(iy), viz = (bvh_vf)(iz);
#ifdef HAS_TRIANGLES
    TriRay tr = tri_ray_setup(o, d);
#endif
    int stack_node[BVH_STACK_SIZE];
    float stack_t[BVH_STACK_SIZE];
    int sp = 0;
    int cur = 0;
    float t_best = tmax;
    float bu = 0.0f, bv = 0.0f;
    int prim = -1;

    for (;;) {
        if (cur >= 0) {
            __global const bvh_vf* nd = (__global const bvh_vf*)g->nodes + cur * BVH_NODE_ROWS;
            bvh_vf tnx = (nd[row_nx] - vox) * vix, tfx = (nd[row_fx] - vox) * vix;
            bvh_vf tny = (nd[row_ny] - voy) * viy, tfy = (nd[row_fy] - voy) * viy;
            bvh_vf tnz = (nd[row_nz] - voz) * viz, tfz = (nd[row_fz] - voz) * viz;
            bvh_vf tn = bvh_vmax(bvh_vmax(tnx, tny), bvh_vmax(tnz, (bvh_vf)(0.0f)));
            bvh_vf tf = bvh_vmin(bvh_vmin(bvh_vmin(tfx, tfy), tfz), (bvh_vf)(t_best)) * BVH_TFAR_SCALE;
            int bits = bvh_mask_bits(tn <= tf);
            // The builder bounds the stack a finite ray needs (BVH_STACK_SIZE); this bound holds
            // it whatever the ray: a node that could push past the end ends the query as a miss.
            if (bits && sp > BVH_STACK_SIZE - BVH_WIDTH) return false;
            if (bits) {
                __global const int* child = (__global const int*)(nd + BVH_CHILD_ROW);
                int i0 = bvh_ctz(bits);
                bits &= bits - 1;
                if (!bits) {
                    cur = child[i0];
                    continue;
                }
                union {
                    bvh_vf v;
                    float a[BVH_WIDTH];
                } dist;
                dist.v = tn;
                int i1 = bvh_ctz(bits);
                bits &= bits - 1;
                if (!bits) {
                    bool first_near = dist.a[i0] <= dist.a[i1];
                    int near = first_near ? i0 : i1, far = first_near ? i1 : i0;
                    stack_node[sp] = child[far];
                    bvh_prefetch_child(g, child[far]);
                    stack_t[sp] = dist.a[far];
                    ++sp;
                    cur = child[near];
                    continue;
                }
                // Three or more: push all, then insertion-sort them so the nearest is on top (an
                // occlusion query takes them in any order: sorting cost it more than it saved).
                int base = sp;
                stack_node[sp] = child[i0];
                bvh_prefetch_child(g, child[i0]);
                stack_t[sp++] = dist.a[i0];
                stack_node[sp] = child[i1];
                bvh_prefetch_child(g, child[i1]);
                stack_t[sp++] = dist.a[i1];
                do {
                    int i = bvh_ctz(bits);
                    bits &= bits - 1;
                    stack_node[sp] = child[i];
                    bvh_prefetch_child(g, child[i]);
                    stack_t[sp++] = dist.a[i];
                } while (bits);
                for (int i = base + 1; i < sp && !any_hit; ++i) {
                    int n = stack_node[i];
                    float t = stack_t[i];
                    int j = i - 1;
                    while (j >= base && stack_t[j] < t) {
                        stack_node[j + 1] = stack_node[j];
                        stack_t[j + 1] = stack_t[j];
                        --j;
                    }
                    stack_node[j + 1] = n;
                    stack_t[j + 1] = t;
                }
                cur = stack_node[--sp];
                continue;
            }
        } else {
            int leaf = ~cur;
            int count = ((leaf >> BVH_LEAF_COUNT_SHIFT) & BVH_LEAF_COUNT_MASK) + 1;
            int offset = leaf >> BVH_LEAF_OFFSET_SHIFT;
            // The kind bit is tested even when only one kind is compiled in, so that a program
            // missing a switch skips those leaves instead of misreading them.
#ifdef HAS_TRIANGLES
            if ((leaf & BVH_LEAF_ANALYTIC) == 0) {
                __global const float4* pk = g->tris + offset * TRI_PACKET_FLOAT4S;
                for (int k = 0; k < count; ++k, pk += TRI_PACKET_FLOAT4S) {
                    if (any_hit) {
                        if (tri_packet_any(pk, &tr, t_best, skip_prim)) return true;
                    } else {
                        tri_packet_closest(pk, &tr, skip_prim, &t_best, &bu, &bv, &prim);
                    }
                }
            }
#endif
#ifdef GEOM_HAS_ANALYTIC
            if (leaf & BVH_LEAF_ANALYTIC) {
                for (int k = 0; k < count; ++k) {
                    int id = g->analytic_ids[offset + k];
                    float t = analytic_leaf_test(g, id, o, d, t_best, skip_prim);
                    if (t < t_best) {
                        if (any_hit) return true;
                        t_best = t;
                        prim = g->num_tris + id;
                    }
                }
            }
#endif
        }
        // Pop the nearest pending entry that can still hold a nearer hit.
        for (;;) {
            if (sp == 0) {
                if (any_hit || prim < 0) return false;
                hit->t = t_best;
                hit->prim = prim;
#ifdef GEOM_HAS_ANALYTIC
                if (prim >= g->num_tris) analytic_hit_uv(g->analytic + (prim - g->num_tris), o, d, t_best, &bu, &bv);
#endif
                hit->u = bu;
                hit->v = bv;
                return true;
            }
            --sp;
            if (stack_t[sp] <= t_best) break;
        }
        cur = stack_node[sp];
    }
}

SIMD_SAFE_INLINE bool trace_closest(const Geometry* g, vec3 o, vec3 d, float tmax, int skip_prim, Hit* hit) {
    return bvh_trace(g, o, d, tmax, skip_prim, false, hit);
}

SIMD_SAFE_INLINE bool trace_any(const Geometry* g, vec3 o, vec3 d, float tmax, int skip_prim) {
    Hit unused;
    return bvh_trace(g, o, d, tmax, skip_prim, true, &unused);
}

// ---- surface data of a hit ----

#ifdef HAS_TRIANGLES
inline void tri_vertices(const Geometry* g, int prim, vec3* v0, vec3* v1, vec3* v2) {
    int loc = g->tri_loc[prim];
    __global const float* pk = (__global const float*)(g->tris + (loc >> 2) * TRI_PACKET_FLOAT4S) + (loc & 3);
    *v0 = (vec3)(pk[0], pk[4], pk[8]);
    *v1 = (vec3)(pk[12], pk[16], pk[20]);
    *v2 = (vec3)(pk[24], pk[28], pk[32]);
}
#endif

// Unit geometric normal, not flipped toward the ray: triangles (v1 - v0) x (v2 - v0); rectangle
// and disk az; sphere outward; cylinder outward from the axis.
inline vec3 hit_geometric_normal(const Geometry* g, const Hit* h, vec3 o, vec3 d) {
#ifdef HAS_TRIANGLES
    if (h->prim < g->num_tris) {
        vec3 v0, v1, v2;
        tri_vertices(g, h->prim, &v0, &v1, &v2);
        return v3_normalize(v3_cross(v1 - v0, v2 - v0));
    }
#endif
    __global const AnalyticPrim* a = g->analytic + (h->prim - g->num_tris);
    int kind = a->kind;
    if (kind == SHAPE_RECTANGLE || kind == SHAPE_DISK) return v3_from4(a->az);
    vec3 f = o - v3_from4(a->center) + d * h->t;
    if (kind == SHAPE_CYLINDER) {
        vec3 axis = v3_from4(a->az);
        f = f - axis * v3_dot(f, axis);
    }
    return v3_normalize(f);
}

// Hit point computed from the surface rather than o + t d, whose error grows with |o| and t:
// barycentric interpolation for triangles, local coordinates for rectangles and disks, projection
// onto the surface for spheres and cylinders. Its error is a few ulps of max |p|, which is what
// spawn_ray_origin (kernels/geometry/ray.h) and the quadrics' re-hit bound cover.
inline vec3 hit_position(const Geometry* g, const Hit* h, vec3 o, vec3 d) {
#ifdef HAS_TRIANGLES
    if (h->prim < g->num_tris) {
        vec3 v0, v1, v2;
        tri_vertices(g, h->prim, &v0, &v1, &v2);
        return v0 + (v1 - v0) * h->u + (v2 - v0) * h->v;
    }
#endif
    __global const AnalyticPrim* a = g->analytic + (h->prim - g->num_tris);
    vec3 c = v3_from4(a->center);
    int kind = a->kind;
    if (kind == SHAPE_RECTANGLE || kind == SHAPE_DISK) return c + v3_from4(a->ax) * h->u + v3_from4(a->ay) * h->v;
    vec3 f = o - c + d * h->t;
    if (kind == SHAPE_SPHERE) return c + f * (a->center.w / v3_len(f));
    vec3 axis = v3_from4(a->az);
    float z = v3_dot(f, axis);
    vec3 radial = f - axis * z;
    return c + axis * z + radial * (a->center.w / v3_len(radial));
}
