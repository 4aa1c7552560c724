// Light sampling for next-event estimation and the matching densities for MIS.
#pragma once
#include "scene/scene.h"

typedef struct {
    vec3 p;          // point on the light (area, point); unused for directional/environment
    vec3 wi;         // unit direction from the reference point toward the light
    float dist;      // distance to p, or INFINITY
    vec3 radiance;   // arriving radiance (area, env), intensity/dist^2 (point), irradiance (directional)
    float pdf;       // solid-angle density including the light's selection probability;
                     // for delta lights the selection probability alone
    bool delta;
    int light;
} LightSample;

#ifdef HAS_AREA_LIGHT
// Solid-angle density of reaching point p (normal n) on area light `li` from `ref`.
inline float area_light_pdf(const SceneData* sc, int li, vec3 ref, vec3 p, vec3 n) {
    __global const Light* L = &sc->lights[li];
#ifdef HAS_SPHERE
    // A sphere seen from outside is sampled by its cone (light_sample): the density is uniform in
    // solid angle over it.
    vec3 c;
    float r;
    if (outward_sphere(sc, L->shape, &c, &r)) {
        float om = sphere_cone_one_minus_cos(c, r, ref);
        if (om > 0.0f) return L->select_pdf / (TWO_PI_F * om);
    }
#endif
#ifdef HAS_RECTANGLE
    // A rectangle is sampled uniformly in the solid angle it subtends (light_sample) where it is
    // large for its distance and its solid angle neither too small nor too large to sample in
    // float32 (sph_rect_sampled): the same test on the same inputs here.
    __global const AnalyticPrim* rect = true_rectangle(sc, L->shape);
    SphRect sr;
    if (rect && sph_rect_sampled(rect, ref, &sr)) return L->select_pdf * (1.0f / sr.solid_angle);
#endif
    vec3 d = p - ref;
    float dist2 = v3_len2(d);
    float cos_l = m_abs(v3_dot(n, d)) / m_sqrt(dist2);
    if (!(cos_l > 0.0f)) return 0.0f;
    return L->select_pdf * sc->surf.shapes[L->shape].inv_area * dist2 / cos_l;
}
#endif

#ifdef HAS_SPOT_LIGHT
// Mitsuba 3's spot profile of a unit direction d leaving the light: 1 inside the beam, falling
// linearly in angle to 0 at the cutoff.
inline float spot_falloff(__global const Light* L, vec3 d) {
    float cos_theta = v3_dot(d, v3_from4(L->direction));
    if (!(cos_theta > L->spot.x)) return 0.0f;
    if (cos_theta >= L->spot.y) return 1.0f;
    return m_saturate((L->spot.z - m_acos(m_clamp(cos_theta, -1.0f, 1.0f))) * L->spot.w);
}
#endif

SIMD_SAFE_INLINE LightSample light_sample(const SceneData* sc, vec3 ref, float u_select, float2 u) {
    LightSample ls;
    ls.radiance = v3s(0.0f);
    ls.pdf = 0.0f;
    ls.delta = false;
    ls.dist = INF_F;
    int n = sc->consts->num_lights;
    // Selection by the host-chosen probabilities: walk the (short) list once; the remainder of
    // u_select, rescaled to [0, 1), picks the triangle of a mesh light.
    int li = n - 1;
    float acc = 0.0f, u_rest = 0.0f;
    for (int i = 0; i < n; ++i) {
        float p = sc->lights[i].select_pdf;
        if (u_select < acc + p || i == n - 1) {
            li = i;
            u_rest = p > 0.0f ? m_saturate((u_select - acc) / p) : 0.0f;
            break;
        }
        acc += p;
    }
    u_rest = m_min(u_rest, 0x1.fffffep-1f);
    ls.light = li;
    __global const Light* L = &sc->lights[li];
    switch (L->kind) {
#ifdef HAS_AREA_LIGHT
    case LIGHT_AREA: {
        // Spheres seen from outside: the cone they subtend, uniformly in solid angle (Mitsuba 3's
        // sphere sample_direction); area sampling put half the points on the far side.
        // Rectangles: the solid angle they subtend (Urena et al.; Mitsuba 3 samples them by
        // area), where area sampling leaves the cosine and distance at the light to the
        // estimate. Every other shape, a sphere seen from inside and a rectangle small for its
        // distance or of too small or large a solid angle (sph_rect_sampled), by area.
        float cone_pdf = 0.0f;
        PositionSample ps;
#ifdef HAS_RECTANGLE
        __global const AnalyticPrim* rect = true_rectangle(sc, L->shape);
        if (rect) {
            __global const ShapeInfo* shp = &sc->surf.shapes[L->shape];
            // Behind the emitting side nothing arrives, as the area sample below would find.
            vec3 n_emit = v3_from4(rect->az) * ((shp->flags & SHAPE_FLIP_NORMALS) ? -1.0f : 1.0f);
            if (!(v3_dot(ref - v3_from4(rect->center), n_emit) > 0.0f)) return ls;
            SphRect sr;
            if (sph_rect_sampled(rect, ref, &sr)) {
                ps = sph_rect_sample(shp, rect, &sr, u);
                cone_pdf = 1.0f / sr.solid_angle;
            }
        }
#endif
#ifdef HAS_SPHERE
        vec3 c;
        float r;
        if (outward_sphere(sc, L->shape, &c, &r)) {
            float om = sphere_cone_one_minus_cos(c, r, ref);
            if (om > 0.0f) {
                ps = sample_sphere_cone(c, r, ref, om, u);
                cone_pdf = 1.0f / (TWO_PI_F * om);
            }
        }
#endif
        if (!(cone_pdf > 0.0f)) ps = sample_shape(sc, L->shape, u, u_rest);
        vec3 d = ps.p - ref;
        float dist2 = v3_len2(d);
        float dist = m_sqrt(dist2);
        vec3 wi = d * (1.0f / dist);
        float cos_l = -v3_dot(ps.n, wi);
        // One-sided emitters: only the side the normal points to emits (Mitsuba's area light).
        if (!(cos_l > 0.0f) || !(dist > 0.0f)) return ls;
        ls.p = ps.p;
        ls.wi = wi;
        ls.dist = dist;
        ls.pdf = cone_pdf > 0.0f ? L->select_pdf * cone_pdf : L->select_pdf * ps.pdf_area * dist2 / cos_l;
        ls.radiance = v3_from4(L->radiance);
        break;
    }
#endif
#ifdef HAS_POINT_LIGHT
    case LIGHT_POINT: {
        vec3 d = v3_from4(L->position) - ref;
        float dist2 = v3_len2(d);
        float dist = m_sqrt(dist2);
        ls.p = v3_from4(L->position);
        ls.wi = d * (1.0f / dist);
        ls.dist = dist;
        ls.pdf = L->select_pdf;
        ls.delta = true;
        ls.radiance = v3_from4(L->radiance) * (1.0f / dist2);
        break;
    }
#endif
#ifdef HAS_SPOT_LIGHT
    case LIGHT_SPOT: {
        vec3 d = v3_from4(L->position) - ref;
        float dist2 = v3_len2(d);
        float dist = m_sqrt(dist2);
        ls.p = v3_from4(L->position);
        ls.wi = d * (1.0f / dist);
        ls.dist = dist;
        ls.pdf = L->select_pdf;
        ls.delta = true;
        ls.radiance = v3_from4(L->radiance) * (spot_falloff(L, -ls.wi) / dist2);
        break;
    }
#endif
#ifdef HAS_DIRECTIONAL_LIGHT
    case LIGHT_DIRECTIONAL: {
        ls.wi = -v3_from4(L->direction);
        ls.pdf = L->select_pdf;
        ls.delta = true;
        ls.radiance = v3_from4(L->radiance);
        break;
    }
#endif
#ifdef HAS_ENV_LIGHT
    case LIGHT_CONSTANT: {
        ls.wi = square_to_uniform_sphere(u);
        ls.pdf = L->select_pdf * (0.25f * INV_PI_F);
        ls.radiance = v3_from4(L->radiance);
        break;
    }
#endif
#ifdef HAS_ENVMAP
    case LIGHT_ENVMAP: {
        float pdf;
        ls.radiance = envmap_sample(&sc->env, u, &ls.wi, &pdf);
        ls.pdf = L->select_pdf * pdf;
        break;
    }
#endif
    default:
        break;
    }
    return ls;
}

#if defined(HAS_ENV_LIGHT) || defined(HAS_ENVMAP)
// Radiance the environment light `e` sends along -d (d: the unit direction of a ray that left the
// scene), and in *pdf the density, selection included, with which light_sample picks d.
inline vec3 env_light_eval(const SceneData* sc, int e, vec3 d, float* pdf) {
    __global const Light* L = &sc->lights[e];
#ifdef HAS_ENVMAP
    if (L->kind == LIGHT_ENVMAP) {
        vec3 r = envmap_eval(&sc->env, d, pdf);
        *pdf *= L->select_pdf;
        return r;
    }
#endif
    *pdf = L->select_pdf * (0.25f * INV_PI_F);
    return v3_from4(L->radiance);
}
#endif

// Shadow rays stop this fraction short of the light point so as not to hit the emitter itself,
// and also short by twice the ray offset at the light point: far from the origin (a scene
// translated by 1e4) the light point's own float32 rounding exceeds the fraction.
#define SHADOW_RAY_SHORTEN 1e-4f

// The ray leaves from the spawned origin (offset on triangles) and is aimed at the light point
// from there, not sent along wi: moving the origin by the offset toward the light shortens the
// way to the light's surface by offset / cos(angle at the light), which near grazing exceeds any
// fixed margin and lets the ray hit the emitter it is aimed at (gold-ring translated by 1e4: the
// far floor, which sees the light at cos 0.4, lost most of its direct light). wi stays the
// direction the caller shades with.
SIMD_SAFE_INLINE bool shadow_ray_blocked(const SceneData* sc, vec3 p, vec3 ng, int prim, vec3 wi, float dist) {
    vec3 o = spawn_ray_origin(sc->geom.num_tris, prim, p, ng, wi, RAY_OFFSET_REL);
    if (!(dist < INF_F)) return trace_any(&sc->geom, o, wi, INF_F, prim);
    vec3 target = p + wi * dist;
    vec3 to_target = target - o;
    float len = v3_len(to_target);
    if (!(len > 0.0f)) return false;
    float tmax = len * (1.0f - SHADOW_RAY_SHORTEN) - 2.0f * RAY_OFFSET_REL * v3_max_abs(target);
    return trace_any(&sc->geom, o, to_target * (1.0f / len), tmax, prim);
}

// Power heuristic a^2 / (a^2 + b^2) in the ratio form: a density of a far or tiny light (or of
// a grazing sample) can exceed 1.8e19, whose square is inf in float32 and inf / inf NaN.
inline float mis_power(float a, float b) {
    if (!(a > 0.0f)) return 0.0f;
    float r = b / a;
    return 1.0f / (1.0f + r * r);
}
