// Test entry points for rectangle lights in kernels/scene/lights.h (tests/kernels/test_rect_light.py):
// the scene's buffers as the renderer uploads them, one reference point and sample per work-item.
#include "scene/lights.h"

// out_p[i] = (light point, solid-angle pdf of light_sample), out_w[i] = (wi, area_light_pdf of
// that point from the same reference point).
__kernel void rect_light_sample_test(SCENE_ARGS, __global const float4* refs, __global const float4* us, __global float4* out_p,
                                     __global float4* out_w, int n) {
    int i = get_global_id(0);
    if (i >= n) return;
    SCENE_INIT(sc);
    vec3 ref = v3_from4(refs[i]);
    float4 u = us[i];
    LightSample ls = light_sample(&sc, ref, u.x, (float2)(u.y, u.z));
    float pdf2 = 0.0f;
    if (ls.pdf > 0.0f) {
        __global const ShapeInfo* shp = &sc.surf.shapes[sc.lights[ls.light].shape];
        vec3 n_l = v3_from4(sc.surf.analytic[shp->prim_begin].az) * ((shp->flags & SHAPE_FLIP_NORMALS) ? -1.0f : 1.0f);
        pdf2 = area_light_pdf(&sc, ls.light, ref, ls.p, n_l);
    }
    out_p[i] = v4_from3(ls.p, ls.pdf);
    out_w[i] = v4_from3(ls.wi, pdf2);
}
