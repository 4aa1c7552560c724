// Mitsuba 3's bumpmap BSDF adapter: the nested BSDF is evaluated in a shading frame tilted by the
// uv gradient of a height texture (scene/texture.h, tex_grad_x; the host packs scale x luminance),
// and its value is multiplied by bump_weight.
//
// The frame (Mitsuba's BumpMap::frame): with g the scaled gradient and n_s the shading normal,
//   dp_du' = dp_du + n_s (g_u - n_s . dp_du),  dp_dv' = dp_dv + n_s (g_v - n_s . dp_dv),
//   n = normalize(dp_du' x dp_dv'), turned to the geometric normal's side;
// with flip_invalid_normals, an n that wi sees from the other side than n_s has its tangential
// part negated; s is dp_du projected off n. The exact frame depends on dp_du and dp_dv, so it is
// built here at each hit, not baked into a normal map on the host.
//
// Every function exists only with HAS_BUMPMAP.
#pragma once
#include "common/math.h"
#include "common/structs.h"
#include "geometry/interaction.h"
#include "scene/texture.h"

#ifdef HAS_BUMPMAP

// The bump-mapped shading frame at a hit, world space, for the direction wi (world, away from the
// surface); *n0 receives the normal the bump tilted (the shading normal, or its mirror image on a
// twosided back side) in that frame's local coordinates, for bump_weight.
inline Frame bump_frame(const TextureData* td, const Material* m, const SurfaceHit* sh, vec3 wi, vec3* n0) {
    float2 g = tex_grad_x(td, m->bump, sh->uv);
    vec3 ns = sh->ns;
    vec3 dpdu = sh->dpdu + ns * (g.x - v3_dot(ns, sh->dpdu));
    vec3 dpdv = sh->dpdv + ns * (g.y - v3_dot(ns, sh->dpdv));
    vec3 n = v3_normalize(v3_cross(dpdu, dpdv));
    if (v3_dot(sh->ng, n) < 0.0f) n = -n;
    vec3 base = ns;
    // twosided(bumpmap(...)) seen from below: Mitsuba mirrors wi and wo through the tangent plane
    // of n_s and builds the frame above; mirroring the two normals instead is the same, in place.
    if ((m->flags & MAT_BUMP_TWOSIDED) && v3_dot(wi, ns) < 0.0f) {
        n = n - ns * (2.0f * v3_dot(n, ns));
        base = -ns;
    }
    if ((m->flags & MAT_BUMP_FLIP) && v3_dot(wi, base) * v3_dot(wi, n) <= 0.0f) n = base * (2.0f * v3_dot(base, n)) - n;
    Frame f = frame_from_normal_tangent(n, sh->dpdu);
    *n0 = frame_to_local(f, base);
    return f;
}

// Mitsuba's Frame3f::tan_theta_2 of a unit vector whose cosine to the axis is c.
inline float bump_tan2(float c) { return m_max(1.0f - c * c, 0.0f) / (c * c); }

// What the adapter multiplies the nested BSDF's value by for wo (local in the bump frame, n0 from
// bump_frame): 0 unless wo lies on the same side of both normals (Mitsuba's test, which also
// keeps the nested lobe's samples); else, with use_shadowing_function, the microfacet shadowing of
// the tilt that smooths the shadow terminator (Estevez et al., "A Microfacet-Based Shadowing
// Function to Solve the Bump Terminator Problem", Ray Tracing Gems 2019): the tilt's tan^2 / 8 as
// a roughness alpha^2 (at most 1), G1 = 2 / (1 + sqrt(1 + alpha^2 tan^2 theta_o)) with theta_o
// measured from the untilted normal.
inline float bump_weight(const Material* m, vec3 n0, vec3 wo) {
    float c0 = v3_dot(wo, n0);
    if (!(c0 * wo.z > 0.0f)) return 0.0f;
    if (!(m->flags & MAT_BUMP_SHADOWING)) return 1.0f;
    float alpha2 = m_min(0.125f * bump_tan2(n0.z), 1.0f);
    return 2.0f / (1.0f + m_sqrt(1.0f + alpha2 * bump_tan2(c0)));
}

#endif  // HAS_BUMPMAP
