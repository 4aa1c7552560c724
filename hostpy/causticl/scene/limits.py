"""The limits on what a scene may ask for, and the names of its choices: shared by the scene
loaders, the validation of a scene model (causticl.scene.checks), the Python API and the
command line."""

from __future__ import annotations


# Every rendering method, in the order the documentation and `--help` list them.
METHODS = ("pt", "sms", "sms-unbiased", "mnee", "reuse")
# The methods that solve specular chains with manifold walks (everything but the path tracer).
SMS_METHODS = tuple(m for m in METHODS if m != "pt")

# Films above this many pixels per side are refused: 16384 x 16384 float4 accumulation is already
# 4 GiB; anything larger is a typo (or a hostile file), not a render.
MAX_FILM_SIDE = 16384
# Image files (textures, normal maps) above this many pixels per side are refused before their
# pixels are read: 16384^2 RGB float is 3 GiB already.
MAX_IMAGE_SIDE = MAX_FILM_SIDE
# Samples per pixel: far beyond any render; keeps sample indices (pixel x spp) within the kernels'
# 32-bit counters.
MAX_SPP = 1 << 24
# The kernels take these as 32-bit integers; anything larger would wrap or fail to convert.
INT32_MAX = 2**31 - 1
UINT32_MAX = 2**32 - 1
# Bounces per path. Russian roulette ends all but a vanishing fraction of paths long before this
# (Mitsuba's unbounded -1 becomes 64 here); a larger bound only turns a typo into a hang.
MAX_PATH_DEPTH = 1024
# Manifold-walk trials per shading point (biased SMS's M, reuse's M): the paper uses 1..32; more
# than this is hours per frame, not a setting.
MAX_TRIALS = 1 << 16
# Newton iterations of one walk: the reference uses 20 and converges within about 10.
MAX_NEWTON_ITERATIONS = 1000
# Phase-1 samples per pixel of method reuse (the paper: 1 or 2); each sizes the request buffers.
MAX_PHASE1_SPP = 1024
# Reuse range side in pixels (the paper: 2..8); every pixel gathers size^2 pixels' records.
MAX_REUSE_SIZE = 64
# Records one pixel of method reuse keeps: a phase-2 request walks at most 192 starts
# (kernels/passes/reuse.cl, REUSE_MAX_STARTS), its own records and at least 64 of its range's.
MAX_REUSE_RECORDS = 128
# Emitted radiance, intensity or irradiance above this is refused: the paper's lights are 1e5,
# and float32 path weights (emission x BSDF x geometry / density) need the remaining headroom.
MAX_EMISSION = 1e20
# Scene coordinates (vertices, centres, radii, light and camera positions) above this magnitude
# are refused: the kernels work in float32, whose squared lengths overflow near 1.8e19, and
# ray offsets scaled to such magnitudes leave no precision for the geometry anyway.
MAX_COORDINATE = 1e15

FOV_AXES = ("x", "y", "smaller", "larger", "diagonal")
RFILTERS = ("box", "gaussian")
CONSTRAINTS = ("angle", "halfvector")
# Camera paths a sample of the SMS methods may average (render.pt_paths): each is a path-traced
# sample's cost, so a pass's time grows with it; past this the SMS part is the smaller cost.
MAX_PT_PATHS = 64
# render.sampler: film positions drawn independently, or from a low-discrepancy sequence per pixel
# (every other dimension is independent either way).
SAMPLERS = ("independent", "low-discrepancy")
# render.outliers: keep every sample, or re-weight fireflies by framebuffer cascades.
OUTLIER_MODES = ("none", "reweight")
MISSING_TEXTURE_MODES = ("error", "gray")
# What a missing colour texture becomes with missing_textures='gray'.
MISSING_TEXTURE_GRAY = 0.5


def one_line(text: str) -> str:
    """`text` with newlines and other unprintable characters escaped: messages quote what a
    file holds (keys, values, names), and an error message must stay one line."""
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)
# Indices of refraction above this are refused: the densest real materials stay below 5, and the
# walk's refraction divides by the relative index.
MAX_IOR = 1e3
# Microfacet roughness above this is refused: past alpha ~ 1 the surface is already a diffuser,
# and the float32 densities of much larger alphas underflow to 0 (a NaN path weight).
MAX_ROUGHNESS = 1e3
