// Uniform sampling of the solid angle a rectangle subtends from a point (Urena, Fajardo, King
// 2013, "An Area-Preserving Parametrization for Spherical Rectangles"), for next-event
// estimation toward rectangle emitters, and the solid angle itself for its density.
//
// In the frame of the rectangle's edges with the reference point at the origin, the rectangle
// is [x0, x1] x [y0, y1] at distance h. The solid angle of [x0, x] x [y0, y1] is G(x) - G(x0),
// G(x) = F(x, y1) - F(x, y0), F(x, y) = atan(x y / (h sqrt(x^2 + y^2 + h^2))) (the solid angle of
// [0, x] x [0, y]); x follows from G(x) = t in closed form, and y given x from the uniform
// interpolation of y / sqrt(x^2 + h^2 + y^2) (the paper's two steps). The forms below are
// written against float32 cancellation: the solid angle by Van Oosterom and Strackee's formula
// for the two triangles (its numerator is exact here and its denominator a sum of like-signed
// terms for a far rectangle), differences of like-signed square-root terms rationalised, and
// 1 - cos t as 2 sin^2(t / 2). What cancellation is left (a rectangle far off to one side, seen
// at grazing incidence) comes with a small solid angle, where the light falls back to area
// sampling (SPH_RECT_MIN_SOLID_ANGLE).
#pragma once
#include "common/math.h"
#include "common/structs.h"
#include "geometry/sample_shape.h"

// Below this solid angle the light is sampled by area: the angle offsets of the sampling are
// known to ~1e-7 rad absolute, a 1e-4 relative error of the sample distribution here, and so
// small a light is nearly as well sampled by area.
#define SPH_RECT_MIN_SOLID_ANGLE 1e-3f
// Above it (a point within ~1 % of the hemisphere, all but touching the rectangle) too: the
// edge planes nearly contain the rectangle and the inversion for x loses its precision.
#define SPH_RECT_MAX_SOLID_ANGLE 6.2f
// A rectangle whose half-diagonal is below this fraction of its distance is sampled by area: the
// area density's cos / d^2 then varies by ~15 % (rms, seen at 45 degrees) across it, too little
// of a path's variance to pay for the solid-angle setup and sample (scenes/box.xml's floor sees
// its light at 0.18: sampled by solid angle from everywhere, box had 0.3 % less variance and
// 20 % fewer samples/s).
#define SPH_RECT_MIN_SIZE_RATIO 0.3f
// And below this height over the rectangle's plane, in units of its farthest extent from the
// point's foot on the plane: the sampler's x = h s / sqrt(1 - s^2) (y alike) divides by
// 1 - s^2 = h^2 / (x^2 + h^2), which float32 knows to ~1e-7 absolute. At a height of 1/470 the
// samples missed their distribution by 2 % (measured); here by ~3e-5. Light reaches so grazing a
// point nearly along the rectangle's plane, where its cosine is small.
#define SPH_RECT_MIN_HEIGHT 0.05f

// The rectangle as seen from one reference point, in the frame of its edges with the point at the
// origin; lengths in units of the farthest extent from the point's foot on the plane (or of h if
// larger), which keeps the products of the solid-angle formula (sixth powers) in float range.
typedef struct {
    float x0, x1, y0, y1, h;
    float r00, r01;      // distances to the corners (x0, y0) and (x0, y1)
    float cx, cy;        // its centre
    float hx, hy;        // its half-widths
    float solid_angle;   // 0 when the point lies in the rectangle's plane
} SphRect;

// a, b, c: distances of three corners; ab, ac, bc: the dot products of their directions times
// the distances. Van Oosterom and Strackee: tan(omega / 2) = N / (abc + ab c + ac b + bc a).
inline float vos_denominator(float a, float b, float c, float ab, float ac, float bc) { return a * b * c + ab * c + ac * b + bc * a; }

// ap: a rectangle (ax, ay perpendicular); ref: the reference point.
inline SphRect sph_rect_setup(__global const AnalyticPrim* ap, vec3 ref) {
    vec3 c = v3_from4(ap->center), ax = v3_from4(ap->ax), ay = v3_from4(ap->ay), az = v3_from4(ap->az);
    float hx = ap->ax.w, hy = ap->ay.w;
    vec3 d = c - ref;
    float cx = v3_dot(d, ax) / hx, cy = v3_dot(d, ay) / hy, h = m_abs(v3_dot(d, az));
    float inv = 1.0f / m_max(m_max(m_abs(cx) + hx, m_abs(cy) + hy), h);
    SphRect r;
    r.cx = cx * inv;
    r.cy = cy * inv;
    r.hx = hx * inv;
    r.hy = hy * inv;
    r.h = h * inv;
    r.x0 = r.cx - r.hx;
    r.x1 = r.cx + r.hx;
    r.y0 = r.cy - r.hy;
    r.y1 = r.cy + r.hy;
    float h2 = r.h * r.h;
    r.r00 = m_sqrt(r.x0 * r.x0 + r.y0 * r.y0 + h2);
    r.r01 = m_sqrt(r.x0 * r.x0 + r.y1 * r.y1 + h2);
    float r10 = m_sqrt(r.x1 * r.x1 + r.y0 * r.y0 + h2);
    float r11 = m_sqrt(r.x1 * r.x1 + r.y1 * r.y1 + h2);
    // Triangles (00, 10, 11) and (00, 11, 01): both have the triple product h * width * height.
    float d00_10 = r.x0 * r.x1 + r.y0 * r.y0 + h2, d00_11 = r.x0 * r.x1 + r.y0 * r.y1 + h2;
    float d10_11 = r.x1 * r.x1 + r.y0 * r.y1 + h2, d00_01 = r.x0 * r.x0 + r.y0 * r.y1 + h2;
    float d11_01 = r.x1 * r.x0 + r.y1 * r.y1 + h2;
    float n = r.h * (4.0f * r.hx * r.hy);
    float den1 = vos_denominator(r.r00, r10, r11, d00_10, d00_11, d10_11);
    float den2 = vos_denominator(r.r00, r11, r.r01, d00_11, d00_01, d11_01);
    // The two half-angles added: atan2 of the product (den1 + i n)(den2 + i n).
    float half_angle = m_atan2_poly(n * (den1 + den2), den1 * den2 - n * n);
    r.solid_angle = n > 0.0f ? 2.0f * m_max(half_angle, 0.0f) : 0.0f;
    return r;
}

// Whether the light samples rectangle `ap` by solid angle from ref, with *r its setup then:
// light_sample and area_light_pdf both decide by this on the same inputs. The size test comes
// first, so that a small or far rectangle costs no setup; h is in the setup's unit.
inline bool sph_rect_sampled(__global const AnalyticPrim* ap, vec3 ref, SphRect* r) {
    float size2 = ap->ax.w * ap->ax.w + ap->ay.w * ap->ay.w;
    if (!(size2 >= m_sqr(SPH_RECT_MIN_SIZE_RATIO) * v3_len2(v3_from4(ap->center) - ref))) return false;
    *r = sph_rect_setup(ap, ref);
    return r->solid_angle >= SPH_RECT_MIN_SOLID_ANGLE && r->solid_angle <= SPH_RECT_MAX_SOLID_ANGLE && r->h >= SPH_RECT_MIN_HEIGHT;
}

// p - q for p = a / sqrt(a^2 + k), q = b / sqrt(b^2 + k) (sa, sb the square roots): rationalised
// when a and b have one sign, where the plain difference cancels.
inline float unit_ratio_difference(float a, float b, float sa, float sb, float k) {
    if (a * b > 0.0f) return k * (a - b) * (a + b) / (sa * sb * (a * sb + b * sa));
    return a / sa - b / sb;
}

// The point of the rectangle `ap` (r = sph_rect_setup(ap, ref)) for the primary sample u; its
// density is 1 / r->solid_angle in solid angle at ref, pdf_area is left 0.
inline PositionSample sph_rect_sample(__global const ShapeInfo* shp, __global const AnalyticPrim* ap, const SphRect* r, float2 u) {
    float h = r->h, h2 = h * h;
    float x0 = r->x0, x1 = r->x1, y0 = r->y0, y1 = r->y1;
    // G(x0) = atan2(x0 h (y1 r00 - y0 r01), h^2 r00 r01 + x0^2 y0 y1), the difference
    // rationalised for like-signed y0, y1: y1^2 r00^2 - y0^2 r01^2 = (y1^2 - y0^2)(x0^2 + h^2).
    float rdiff = y0 * y1 > 0.0f ? (y1 - y0) * (y1 + y0) * (x0 * x0 + h2) / (y1 * r->r00 + y0 * r->r01) : y1 * r->r00 - y0 * r->r01;
    float g0 = m_atan2_poly(x0 * h * rdiff, h2 * r->r00 * r->r01 + x0 * x0 * y0 * y1);
    float t = m_clamp(g0 + u.x * r->solid_angle, -PI_F, PI_F);
    // G(x) = asin(s alpha) - asin(s beta), s = x / sqrt(x^2 + h^2), alpha = y1 / sqrt(y1^2 + h^2),
    // beta likewise: G = t gives s = sin t sign(alpha - beta cos t) / sqrt(alpha^2 + beta^2 - 2 alpha beta cos t).
    float b0 = m_sqrt(y0 * y0 + h2), b1 = m_sqrt(y1 * y1 + h2);
    float alpha = y1 / b1, beta = y0 / b0;
    float amb = unit_ratio_difference(y1, y0, b1, b0, h2);
    float2 sc = m_sincos_pi(0.5f * t);
    float sh2 = sc.x * sc.x;  // (1 - cos t) / 2
    float q = amb + 2.0f * beta * sh2;
    float den2 = amb * amb + 4.0f * alpha * beta * sh2;
    float s = den2 > 0.0f ? 2.0f * sc.x * sc.y * m_copysign(1.0f, q) / m_sqrt(den2) : 0.0f;
    float one_s2 = 1.0f - s * s;
    float x = one_s2 > 0.0f ? s * h / m_sqrt(one_s2) : (s > 0.0f ? x1 : x0);
    x = m_clamp(x, x0, x1);
    // y given x: uniform in y / sqrt(dd^2 + y^2), dd^2 = x^2 + h^2.
    float dd2 = x * x + h2;
    float e0 = y0 / m_sqrt(dd2 + y0 * y0), e1 = y1 / m_sqrt(dd2 + y1 * y1);
    float e = e0 + u.y * (e1 - e0);
    float one_e2 = 1.0f - e * e;
    float y = one_e2 > 0.0f ? e * m_sqrt(dd2 / one_e2) : (e > 0.0f ? y1 : y0);
    y = m_clamp(y, y0, y1);
    // Back on the rectangle through its own parametrisation, so that the point lies on it as
    // exactly as an area sample does.
    float lx = m_clamp((x - r->cx) / r->hx, -1.0f, 1.0f);
    float ly = m_clamp((y - r->cy) / r->hy, -1.0f, 1.0f);
    PositionSample ps;
    ps.p = v3_from4(ap->center) + v3_from4(ap->ax) * lx + v3_from4(ap->ay) * ly;
    ps.n = v3_from4(ap->az) * ((shp->flags & SHAPE_FLIP_NORMALS) ? -1.0f : 1.0f);
    ps.pdf_area = 0.0f;
    return ps;
}
