// Path-tracing pass: one work-item per pixel renders `spp_pass` samples of its own pixel and
// writes their sum, so no pixel has two writers and no atomics are needed.
#include "scene/scene.h"
#include "scene/camera.h"
#include "integrator/path.h"

#ifdef SMS
#define PT_SMS_ARGS , __global SMSRequest* requests
#else
#define PT_SMS_ARGS
#endif

__kernel void pt_pass(SCENE_ARGS, PASS_ARGS PT_SMS_ARGS) {
    int gid = get_global_id(0);
    if (gid >= tile.z * tile.w) return;
    SCENE_INIT(sc);
    int pixel = tile_pixel(gid, tile, sc.cam->width);
    int px = pixel % sc.cam->width, py = pixel / sc.cam->width;
    vec3 sum = v3s(0.0f), caustic_sum = v3s(0.0f);
    int nonfinite = 0;
#ifdef SMS
    // Every slot of this pixel starts empty; a path fills those of its sample it needs.
    for (int k = 0; k < spp_pass * SMS_REQUESTS_PER_SAMPLE; ++k) requests[gid * spp_pass * SMS_REQUESTS_PER_SAMPLE + k].material = -1;
#endif
    for (int s = 0; s < spp_pass; ++s) {
        Rng rng = rng_make((uint)pixel, (uint)(sample_offset + s), seed);
        PathCtx ctx;
#ifdef SMS
        ctx.req = requests + (gid * spp_pass + s) * SMS_REQUESTS_PER_SAMPLE;
        ctx.pixel = pixel;
        ctx.sample = sample_offset + s;
#endif
        vec3 o, d;
        // Drawn in either case, so that the path's own draws do not depend on the sampler.
        float4 u_film = rng_next4(&rng);
#ifdef PIXEL_LOW_DISCREPANCY
        u_film.xy = pixel_position((uint)pixel, (uint)(sample_offset + s), seed);
#endif
        camera_ray(sc.cam, px, py, u_film, center_first && sample_offset + s == 0, &o, &d);
        PathResult r = trace_path(&sc, o, d, &rng, &ctx);
        // A non-finite sample is dropped and counted: the stats must show it, the image must not.
        if (v3_isfinite(r.L) && v3_isfinite(r.caustic)) {
            sum += r.L;
            caustic_sum += r.caustic;
        } else {
            nonfinite += 1;
        }
    }
    out_rgb[gid] = v4_from3(sum, (float)(spp_pass - nonfinite));
    out_nonfinite[gid] = nonfinite;
#ifdef CAUSTICS_LAYER
    out_caustic[gid] = v4_from3(caustic_sum, 0.0f);
#endif
}
