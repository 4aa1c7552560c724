// One level of the top-down binned-SAH BVH build (hostpy/causticl/bvh.py drives it).
//
// Each work-item owns one task, a contiguous range of the primitives' boxes and ids (src_lo,
// src_hi, src_id in the order of the tasks) whose bounds and centroid bounds its parent
// already computed: it bins the centroids along x, y and z, picks the cheapest split by the
// surface area heuristic, writes its range partitioned into dst and returns the two children's
// bounds, gathered during the partition; a leaf writes its ids to perm. The boxes travel with
// the partition so that every pass reads memory in order. The host turns the decisions into
// nodes and the next level's tasks and swaps src and dst. One work-item per task keeps the build
// deterministic (no atomics) and lets PoCL run the scalar loops at native speed.
#include "common/math.h"

// Bin and partition must classify every centroid identically: no contraction of a*b+c into an
// FMA that the compiler might apply at one place and not at the other.
#pragma OPENCL FP_CONTRACT OFF

// Upper limit of bins per axis; a task with fewer primitives uses one bin per primitive.
#define BUILD_MAX_BINS 32
// Triangles are intersected four at a time (a float4 packet), so a leaf of 1..4 costs the same.
#define BUILD_PACKET 4
// Largest leaf the SAH may choose (two packets); the traversal encodes up to 8.
#define BUILD_MAX_LEAF 8
// Cost of a binary split relative to one packet test: a binary node is about a third of one
// 8-wide node visit, which costs about as much as one packet test.
#define BUILD_NODE_COST 0.35f
// Past this depth splits are object medians, which halve the range and bound the total depth
// (and so the traversal stack) even for inputs the SAH would peel one primitive at a time.
#define BUILD_MAX_SAH_DEPTH 40

// Decisions written to split.x; split.y is the left child's primitive count, split.z and split.w
// the children's analytic primitive counts.
#define SPLIT_LEAF 0
#define SPLIT_SAH 1
#define SPLIT_MEDIAN 2
#define SPLIT_TYPE 3

#ifdef CAUSTICL_POCL
#define v4_min(a, b) __builtin_elementwise_min(a, b)
#define v4_max(a, b) __builtin_elementwise_max(a, b)
#else
#define v4_min(a, b) fmin(a, b)
#define v4_max(a, b) fmax(a, b)
#endif

// A node's box and its centroids' box, as the task records carry them.
typedef struct {
    float4 lo, hi, clo, chi;
} BuildBox;

inline void box_empty(BuildBox* b) {
    b->lo = (float4)(INF_F);
    b->hi = (float4)(-INF_F);
    b->clo = (float4)(INF_F);
    b->chi = (float4)(-INF_F);
}

inline void box_grow(BuildBox* b, float4 lo, float4 hi, float4 c) {
    b->lo = v4_min(b->lo, lo);
    b->hi = v4_max(b->hi, hi);
    b->clo = v4_min(b->clo, c);
    b->chi = v4_max(b->chi, c);
}

inline void box_store(__global float4* out, const BuildBox* b) {
    out[0] = b->lo;
    out[1] = b->hi;
    out[2] = b->clo;
    out[3] = b->chi;
}

inline float half_area(float4 lo, float4 hi) {
    float4 e = hi - lo;
    return e.x * e.y + e.y * e.z + e.z * e.x;
}

inline float leaf_cost(int n) { return (float)((n + BUILD_PACKET - 1) / BUILD_PACKET); }

inline int bin_of(float c, float lo, float scale, int nbins) {
    int b = (int)((c - lo) * scale);
    return b < 0 ? 0 : (b >= nbins ? nbins - 1 : b);
}

inline float axis_of(float4 v, int a) { return a == 0 ? v.x : (a == 1 ? v.y : v.z); }

// Copies a range to dst, gathering the boxes of its first nl and remaining entries.
inline void copy_range(__global const float4* src_lo, __global const float4* src_hi, __global const int* src_id,
                       __global float4* dst_lo, __global float4* dst_hi, __global int* dst_id, int begin, int nl,
                       int count, __global float4* out) {
    BuildBox left, right;
    box_empty(&left);
    box_empty(&right);
    for (int i = begin; i < begin + count; ++i) {
        float4 lo = src_lo[i], hi = src_hi[i];
        box_grow(i < begin + nl ? &left : &right, lo, hi, (lo + hi) * 0.5f);
        dst_lo[i] = lo;
        dst_hi[i] = hi;
        dst_id[i] = src_id[i];
    }
    box_store(out, &left);
    box_store(out + 4, &right);
}

__kernel void bvh_split_level(__global const float4* src_lo, __global const float4* src_hi, __global const int* src_id,
                              __global float4* dst_lo, __global float4* dst_hi, __global int* dst_id,
                              __global int* perm, __global const int4* tasks,
                              __global const float4* task_box, __global int4* split_out, __global float4* child_box,
                              int num_tasks, int num_groups, int num_triangles) {
    // Consecutive tasks go to different work-groups: the first levels have only a few tasks and
    // PoCL gives each work-group to one thread.
    int t = (int)get_local_id(0) * num_groups + (int)get_group_id(0);
    if (t >= num_tasks) return;
    int4 task = tasks[t];
    int begin = task.x, count = task.y, depth = task.z, n_analytic = task.w;
    float4 nlo = task_box[4 * t], nhi = task_box[4 * t + 1];
    float4 clo = task_box[4 * t + 2], chi = task_box[4 * t + 3];
    __global float4* kids = child_box + 8 * t;
    bool mixed = n_analytic > 0 && n_analytic < count;

    bool leaf = count <= 1 || (count <= BUILD_PACKET && !mixed);
    int nbins = count < BUILD_MAX_BINS ? count : BUILD_MAX_BINS;
    int cnt_x[BUILD_MAX_BINS], cnt_y[BUILD_MAX_BINS], cnt_z[BUILD_MAX_BINS];
    float4 lo_x[BUILD_MAX_BINS], lo_y[BUILD_MAX_BINS], lo_z[BUILD_MAX_BINS];
    float4 hi_x[BUILD_MAX_BINS], hi_y[BUILD_MAX_BINS], hi_z[BUILD_MAX_BINS];
    // A flat axis cannot separate centroids; scale 0 puts everything in bin 0, and no split
    // position there has primitives on both sides.
    float4 ext = chi - clo;
    float4 scale = (float4)(ext.x > 0.0f ? (float)nbins / ext.x : 0.0f, ext.y > 0.0f ? (float)nbins / ext.y : 0.0f,
                            ext.z > 0.0f ? (float)nbins / ext.z : 0.0f, 0.0f);
    float best_cost = INF_F;
    int best_axis = -1, best_bin = 0, best_left = 0;
    if (!leaf) {
        for (int b = 0; b < nbins; ++b) {
            cnt_x[b] = cnt_y[b] = cnt_z[b] = 0;
            lo_x[b] = lo_y[b] = lo_z[b] = (float4)(INF_F);
            hi_x[b] = hi_y[b] = hi_z[b] = (float4)(-INF_F);
        }
        for (int i = begin; i < begin + count; ++i) {
            float4 lo = src_lo[i], hi = src_hi[i];
            float4 c = (lo + hi) * 0.5f;
            int bx = bin_of(c.x, clo.x, scale.x, nbins);
            int by = bin_of(c.y, clo.y, scale.y, nbins);
            int bz = bin_of(c.z, clo.z, scale.z, nbins);
            cnt_x[bx] += 1;
            lo_x[bx] = v4_min(lo_x[bx], lo);
            hi_x[bx] = v4_max(hi_x[bx], hi);
            cnt_y[by] += 1;
            lo_y[by] = v4_min(lo_y[by], lo);
            hi_y[by] = v4_max(hi_y[by], hi);
            cnt_z[bz] += 1;
            lo_z[bz] = v4_min(lo_z[bz], lo);
            hi_z[bz] = v4_max(hi_z[bz], hi);
        }
        for (int a = 0; a < 3; ++a) {
            int* cnt = a == 0 ? cnt_x : (a == 1 ? cnt_y : cnt_z);
            float4* blo = a == 0 ? lo_x : (a == 1 ? lo_y : lo_z);
            float4* bhi = a == 0 ? hi_x : (a == 1 ? hi_y : hi_z);
            float right_area[BUILD_MAX_BINS];
            float4 rlo = (float4)(INF_F), rhi = (float4)(-INF_F);
            for (int b = nbins - 1; b > 0; --b) {
                rlo = v4_min(rlo, blo[b]);
                rhi = v4_max(rhi, bhi[b]);
                right_area[b] = half_area(rlo, rhi);
            }
            float4 llo = (float4)(INF_F), lhi = (float4)(-INF_F);
            int nl = 0;
            for (int b = 0; b < nbins - 1; ++b) {
                llo = v4_min(llo, blo[b]);
                lhi = v4_max(lhi, bhi[b]);
                nl += cnt[b];
                if (nl == 0 || nl == count) continue;
                float cost = half_area(llo, lhi) * leaf_cost(nl) + right_area[b + 1] * leaf_cost(count - nl);
                if (cost < best_cost) {
                    best_cost = cost;
                    best_axis = a;
                    best_bin = b;
                    best_left = nl;
                }
            }
        }
    }

    float area = half_area(nlo, nhi);
    float split_cost = BUILD_NODE_COST + (area > 0.0f ? best_cost / area : 0.0f);
    bool sah_ok = best_axis >= 0 && depth < BUILD_MAX_SAH_DEPTH;
    bool want_leaf = leaf || (count <= BUILD_MAX_LEAF && (!sah_ok || leaf_cost(count) <= split_cost));

    if (want_leaf && !mixed) {
        for (int i = begin; i < begin + count; ++i) perm[i] = src_id[i];
        split_out[t] = (int4)(SPLIT_LEAF, 0, 0, 0);
        return;
    }
    if (want_leaf || (mixed && !sah_ok)) {
        // Leaves hold one kind of primitive: triangles first, analytic shapes after.
        BuildBox left, right;
        box_empty(&left);
        box_empty(&right);
        int nt = count - n_analytic, nl = 0, nr = 0;
        for (int i = begin; i < begin + count; ++i) {
            float4 lo = src_lo[i], hi = src_hi[i];
            int id = src_id[i];
            int j = id < num_triangles ? begin + nl++ : begin + nt + nr++;
            box_grow(j < begin + nt ? &left : &right, lo, hi, (lo + hi) * 0.5f);
            dst_lo[j] = lo;
            dst_hi[j] = hi;
            dst_id[j] = id;
        }
        box_store(kids, &left);
        box_store(kids + 4, &right);
        split_out[t] = (int4)(SPLIT_TYPE, nt, 0, n_analytic);
        return;
    }
    if (!sah_ok) {
        // Object median in the current order: arbitrary but balanced, see BUILD_MAX_SAH_DEPTH.
        int nl = count / 2, al = 0;
        for (int i = begin; i < begin + nl; ++i) al += src_id[i] >= num_triangles;
        copy_range(src_lo, src_hi, src_id, dst_lo, dst_hi, dst_id, begin, nl, count, kids);
        split_out[t] = (int4)(SPLIT_MEDIAN, nl, al, n_analytic - al);
        return;
    }

    // Partition by the chosen bin into dst (the left count is known from the bins), gathering
    // both children's boxes.
    float lo_a = axis_of(clo, best_axis), sc = axis_of(scale, best_axis);
    BuildBox left, right;
    box_empty(&left);
    box_empty(&right);
    int nl = 0, nr = 0, al = 0;
    for (int i = begin; i < begin + count; ++i) {
        float4 lo = src_lo[i], hi = src_hi[i];
        float4 c = (lo + hi) * 0.5f;
        int id = src_id[i];
        int j;
        if (bin_of(axis_of(c, best_axis), lo_a, sc, nbins) <= best_bin) {
            j = begin + nl++;
            box_grow(&left, lo, hi, c);
            al += id >= num_triangles;
        } else {
            j = begin + best_left + nr++;
            box_grow(&right, lo, hi, c);
        }
        dst_lo[j] = lo;
        dst_hi[j] = hi;
        dst_id[j] = id;
    }
    box_store(kids, &left);
    box_store(kids + 4, &right);
    split_out[t] = (int4)(SPLIT_SAH, nl, al, n_analytic - al);
}
