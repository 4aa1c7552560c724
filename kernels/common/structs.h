// Structs shared with the host. Each has a twin numpy dtype in hostpy/causticl/opencl/structs.py,
// checked field by field against this declaration by tests/kernels/test_structs.py; the kinds and
// flags below are opencl/constants.py's, probed by the same test. Buffers never hold
// float3 (16 bytes in OpenCL C, 12 in numpy); three-vectors are float4 with a spare w.
#pragma once

// ---- shape kinds ----
#define SHAPE_MESH 0
#define SHAPE_RECTANGLE 1
#define SHAPE_DISK 2
#define SHAPE_SPHERE 3
#define SHAPE_CYLINDER 4

// ---- shape flags ----
#define SHAPE_FLIP_NORMALS 1
#define SHAPE_CASTER 2        // specular manifold walks may place a vertex on it
#define SHAPE_RECEIVER 4      // SMS is evaluated at shading points on it
#define SHAPE_BOUNCER 8       // may appear as a later vertex of a specular chain
#define SHAPE_HAS_NORMALS 16  // mesh with vertex normals (interpolated shading normals)
#define SHAPE_HAS_UV 32       // mesh with texture coordinates
#define SHAPE_PERPENDICULAR_EDGES 64  // rectangle not sheared: a light on it is sampled by solid angle

// An analytic primitive: exact shape parameters, because the manifold walk needs exact
// positions, normals and their derivatives.
//   rectangle, disk: p(x, y) = center + x * ax + y * ay, (x, y) in [-1, 1]^2 or the unit disk;
//                    ax.w, ay.w = |ax|, |ay|; az = unit normal (before flip); local coordinates
//                    x = dot(inv_x, p - center).
//   sphere:  center.xyz, radius center.w; ax, ay, az = unit object axes (uv frame).
//   cylinder: center = p0, radius center.w; az = unit axis, length az.w; ax, ay = unit object axes.
typedef struct {
    float4 center;
    float4 ax;
    float4 ay;
    float4 az;
    float4 inv_x;
    float4 inv_y;
    int kind;
    int shape;
    int pad0;
    int pad1;
} AnalyticPrim;

typedef struct {
    float4 bbox_min;   // world bounds (MNEE aims at the centre)
    float4 bbox_max;
    int kind;
    int material;
    int emitter;       // light index for an emitting shape, else -1
    int flags;
    int prim_begin;    // analytic: index into the analytic primitives; mesh: first entry of its
    int prim_count;    //   triangle list (shape_tris / shape_tri_cdf), and the count
    float area;
    float inv_area;
} ShapeInfo;

// ---- material kinds ----
#define MAT_DIFFUSE 0
#define MAT_CONDUCTOR 1
#define MAT_ROUGHCONDUCTOR 2
#define MAT_DIELECTRIC 3
#define MAT_ROUGHDIELECTRIC 4
#define MAT_PLASTIC 5
#define MAT_THINDIELECTRIC 6
#define MAT_ROUGHPLASTIC 7

// ---- material flags ----
#define MAT_TWOSIDED 1
#define MAT_GGX 2              // microfacet distribution: GGX if set, else Beckmann
#define MAT_SAMPLE_VISIBLE 4   // sample visible normals
#define MAT_NONLINEAR 8        // (rough)plastic: Mitsuba's `nonlinear` (the colour shift of inter-reflection)
// Mitsuba 3's bumpmap options (scene/bumpmap.h): flip_invalid_normals, use_shadowing_function, and
// twosided(bumpmap(...)), where the back side mirrors the directions before the bump frame is built
// (MAT_TWOSIDED then stays clear: that flag is the twosided inside the frame, bumpmap(twosided(...)))
#define MAT_BUMP_FLIP 16
#define MAT_BUMP_SHADOWING 32
#define MAT_BUMP_TWOSIDED 64
// Entries of a rough plastic's transmittance table in the BSDF table buffer (Mitsuba 3's resolution)
#define MAT_TABLE_RES 64

typedef struct {
    float4 color;      // diffuse, (rough)plastic: reflectance when texture < 0; conductor, (thin)dielectric: specular reflectance
    float4 color2;     // (thin)dielectric: specular transmittance; (rough)plastic: specular reflectance
    float4 eta;        // conductor: real IOR (rgb); (thin)dielectric: x = int_ior / ext_ior; plastic: x the
                       //   same, y fdr_int, z the specular sampling weight (bsdf/plastic.h); roughplastic:
                       //   x the same, y the internal reflectance, z the weight (bsdf/roughplastic.h)
    float4 k;          // conductor: imaginary IOR (rgb)
    int kind;
    int flags;
    int texture;       // index into TextureInfo, or -1
    int normalmap;     // index into the normal maps, or -1
    float alpha_u;
    float alpha_v;
    int table;         // roughplastic: first entry of its transmittance table in the BSDF tables, else -1
    int bump;          // bumpmap: index into TextureInfo of its height (scale x luminance in x), else -1
} Material;

// ---- texture kinds ----
#define TEX_BITMAP 0
#define TEX_CHECKER 1
#define TEX_TILES 2

typedef struct {
    float4 color0;     // checker: first colour; tiles: tile colour
    float4 color1;     // checker: second colour; tiles: grout colour
    float4 uv_row0;    // uv' = (dot(uv_row0.xyz, (u, v, 1)), dot(uv_row1.xyz, (u, v, 1)))
    float4 uv_row1;
    int kind;
    int width;
    int height;
    int offset;        // first texel in the texel buffer (float4 per texel, linear RGB)
    float tiles;       // tiles: tiles per uv unit
    float grout;       // tiles: grout width as a fraction of a tile
    int nearest;       // bitmap: nearest instead of bilinear filtering
    int pad0;
} TextureInfo;

// ---- light kinds ----
#define LIGHT_AREA 0
#define LIGHT_POINT 1
#define LIGHT_DIRECTIONAL 2
#define LIGHT_CONSTANT 3
#define LIGHT_SPOT 4
#define LIGHT_ENVMAP 5

#define LIGHT_CAUSTIC 1  // SMS connects to it (caustic_emitter_*)

typedef struct {
    float4 radiance;   // area, constant: radiance; point, spot: intensity; directional: irradiance; envmap: unused (its texels)
    float4 position;   // point, spot: position
    float4 direction;  // directional: direction the light travels; spot: its axis
    float4 spot;       // spot: cos(cutoff), cos(beam width), cutoff (radians), 1 / (cutoff - beam width)
    int kind;
    int shape;         // area: the emitting shape
    int flags;
    float select_pdf;  // probability of choosing this light in next-event estimation
} Light;

// The one lat-long environment map of a scene (Mitsuba 3's envmap), with its texels and sampling
// tables in scene/envmap.h's buffers.
typedef struct {
    float4 axis_x;     // to_world's rotation: the world directions of the map's local x, y, z
    float4 axis_y;     //   (local y is the map's up, v = 0)
    float4 axis_z;
    int width;         // texels per row (after Mitsuba's padding to at least 2 x 3)
    int height;        // rows
    int pad0;
    int pad1;
} EnvMapInfo;

// ---- filters ----
#define FILTER_BOX 0
#define FILTER_GAUSSIAN 1

typedef struct {
    float4 origin;
    float4 forward;    // unit view direction
    float4 right;      // scaled so that a film position (x, y) in [-1, 1]^2 maps to
    float4 up;         //   forward + x * right + y * up (right, up already hold tan(fov/2))
    int full_width;    // the whole film; the rendered window is a crop of it
    int full_height;
    int crop_x;
    int crop_y;
    int width;         // rendered window
    int height;
    int filter;
    float filter_stddev;
    float near_clip;
    float far_clip;
    int pad0;
    int pad1;
} CameraParams;

// Everything a kernel needs to know about the scene as a whole.
typedef struct {
    float4 bbox_min;
    float4 bbox_max;
    float scene_radius;   // half the bounding-box diagonal: the length scale of epsilons
    int num_lights;
    int num_shapes;
    int num_triangles;
    int num_analytic;
    int env_light;        // index of the environment light (constant or envmap), or -1
    int max_depth;
    int rr_depth;
    int hide_emitters;    // camera rays see no emitter (Mitsuba's path integrator hide_emitters)
    int pad0;
    int pad1;
    int pad2;
} SceneConsts;
