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
        uint sample = (uint)(sample_offset + s);
        PathCtx ctx;
        ctx.write_requests = true;
#ifdef SMS
        ctx.req = requests + (gid * spp_pass + s) * SMS_REQUESTS_PER_SAMPLE;
        ctx.pixel = pixel;
        ctx.sample = (int)sample;
#endif
        // With SMS, the sample's first path hands SMS its receivers; the light SMS does not cover
        // is the mean of pt_paths paths, the others tracing the same coverage without requests
        // (docs/architecture.md, "Path-traced paths per sample").
        vec3 L = v3s(0.0f), C = v3s(0.0f);
        for (int k = 0; k < pt_paths; ++k) {
            Rng rng = rng_make((uint)pixel, sample, seed);
            if (k > 0) rng = rng_fork(&rng, PT_PATH_SALT + (uint)k);
            vec3 o, d;
            // Drawn in either case, so that the path's own draws do not depend on the sampler.
            float4 u_film = rng_next4(&rng);
#ifdef PIXEL_LOW_DISCREPANCY
            u_film.xy = pixel_position((uint)pixel, sample * (uint)pt_paths + (uint)k, seed);
#endif
            camera_ray(sc.cam, px, py, u_film, k == 0 && center_first && sample == 0u, &o, &d);
            PathResult r = trace_path(&sc, o, d, &rng, &ctx);
            ctx.write_requests = false;
            L += r.L;
            C += r.caustic;
        }
        // Exact at one path: 1.0f / 1 is 1, and x * 1 is x.
        float inv = 1.0f / (float)pt_paths;
        L *= inv;
        C *= inv;
        // A non-finite sample is dropped and counted: the stats must show it, the image must not.
        if (v3_isfinite(L) && v3_isfinite(C)) {
            sum += L;
            caustic_sum += C;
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
