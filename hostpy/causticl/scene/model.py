"""The host scene model: what a scene file (TOML or Mitsuba XML) or a built-in scene becomes.

Everything is in world space, float64, with Mitsuba's conventions: rectangles span [-1, 1]^2 in
their local z = 0 plane with normal +z, disks have radius 1 in that plane, cylinders run along
local z from 0 to 1 with radius 1 unless p0/p1/radius are given, area lights emit from the side
their shape's normal points to. Colours are linear RGB triples.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

Vec3 = tuple[float, float, float]


def as_vec3(v) -> np.ndarray:
    a = np.asarray(v, dtype=np.float64).reshape(-1)
    if a.size == 1:
        a = np.repeat(a, 3)
    if a.size != 3:
        raise ValueError(f"expected 3 values, got {a.size}")
    return a


@dataclass
class Texture:
    """A colour source for diffuse reflectance.

    kind: 'constant' (value), 'bitmap' (data (H, W, 3) linear float32, or filename to load),
    'checker' (color0, color1, over the uv square), 'tiles' (procedural tiles: color0 tiles,
    color1 grout, `tiles` per uv unit, `grout` width as a fraction of a tile).
    uv_transform: 2x3 affine map applied to (u, v, 1) before lookup (Mitsuba's to_uv).
    """

    kind: str = "constant"
    value: np.ndarray = field(default_factory=lambda: np.array([0.5, 0.5, 0.5]))
    filename: str | None = None
    data: np.ndarray | None = None
    color0: np.ndarray = field(default_factory=lambda: np.array([0.4, 0.4, 0.4]))
    color1: np.ndarray = field(default_factory=lambda: np.array([0.2, 0.2, 0.2]))
    tiles: float = 1.0
    grout: float = 0.05
    uv_transform: np.ndarray = field(default_factory=lambda: np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]))
    filter: str = "bilinear"
    raw: bool = False  # bitmap values are linear already (EXR) rather than sRGB-encoded


@dataclass
class NormalMap:
    """Tangent-space normal map: `data` (H, W, 3) unit normals (z up) or `filename`."""

    filename: str | None = None
    data: np.ndarray | None = None
    tiles: float = 1.0
    # Generation recipe for procedural maps (causticl.normalmaps.procedural); kept for animation keys.
    procedural: dict | None = None
    # Interpolate the map's slopes (-nx/nz, -ny/nz) rather than its raw normals: the SMS
    # reference's normalmap default (use_slopes = true).
    use_slopes: bool = True


@dataclass
class BumpMap:
    """Mitsuba 3's bumpmap adapter around a material: the shading frame tilted by the uv
    gradient of `texture`'s luminance (a bitmap) times `scale` (kernels/scene/bumpmap.h).

    flip_invalid_normals and use_shadowing_function are Mitsuba's options of those names.
    inside_twosided: the file nests the bump map inside twosided (twosided(bumpmap(...))), whose
    back side mirrors the directions before the frame is built; otherwise a twosided material is
    bumpmap(twosided(...)), flipped inside the tilted frame. `source` (file:line) names the plugin
    in messages.
    """

    texture: Texture = field(default_factory=lambda: Texture(kind="bitmap"))
    scale: float = 1.0
    flip_invalid_normals: bool = True
    use_shadowing_function: bool = True
    inside_twosided: bool = False
    source: str = ""


@dataclass
class Material:
    """kind: diffuse | conductor | roughconductor | dielectric | roughdielectric | plastic |
    roughplastic | thindielectric.

    plastic (Mitsuba 3's smooth plastic): `reflectance` is its diffuse_reflectance,
    `specular_reflectance` the coating's tint, `int_ior` / `ext_ior` the coating's IORs (the
    loaders give Mitsuba's default, polypropylene, in place of the dielectrics' bk7) and
    `nonlinear` Mitsuba's flag of that name.

    roughplastic (Mitsuba 3's): plastic's fields with a rough coating, `alpha_u` (= `alpha_v`:
    Mitsuba's is isotropic), `distribution` and `sample_visible` as the rough metals'.

    thindielectric (Mitsuba 3's): a pane of glass modelled as one sheet, `int_ior` / `ext_ior`
    its IORs (bk7 in air by default), `specular_reflectance` and `specular_transmittance` the
    tints of its reflection and of the light it lets straight through.
    """

    kind: str = "diffuse"
    name: str = ""
    reflectance: Texture = field(default_factory=Texture)  # diffuse albedo
    specular_reflectance: np.ndarray = field(default_factory=lambda: np.ones(3))
    specular_transmittance: np.ndarray = field(default_factory=lambda: np.ones(3))
    eta: np.ndarray = field(default_factory=lambda: np.ones(3))  # conductor: real part of the IOR
    k: np.ndarray = field(default_factory=lambda: np.zeros(3))  # conductor: imaginary part
    int_ior: float = 1.5046  # Mitsuba's default 'bk7'
    ext_ior: float = 1.000277  # Mitsuba's default 'air'
    alpha_u: float = 0.1
    alpha_v: float = 0.1
    distribution: str = "beckmann"  # or 'ggx'
    sample_visible: bool = True
    twosided: bool = False
    nonlinear: bool = False  # (rough)plastic: the colour shift of the light inter-reflected under the coating
    normalmap: NormalMap | None = None
    bumpmap: BumpMap | None = None

    @property
    def has_base_color(self) -> bool:
        """Whether `reflectance` (a colour or a texture) is part of the BSDF."""
        return self.kind in ("diffuse", "plastic", "roughplastic")

    @property
    def is_dielectric(self) -> bool:
        return self.kind in ("dielectric", "roughdielectric")

    @property
    def has_transmittance(self) -> bool:
        """Whether the BSDF lets light through an interface of relative IOR int_ior / ext_ior,
        tinted by `specular_transmittance`: the dielectrics, the thin one included."""
        return self.is_dielectric or self.kind == "thindielectric"

    @property
    def is_conductor(self) -> bool:
        return self.kind in ("conductor", "roughconductor")

    @property
    def is_plastic(self) -> bool:
        """A dielectric coating over a diffuse base, smooth or rough."""
        return self.kind in ("plastic", "roughplastic")

    @property
    def is_rough(self) -> bool:
        """Whether the BSDF has a microfacet roughness (alpha, distribution, sample_visible)."""
        return self.kind in ("roughconductor", "roughdielectric", "roughplastic")

    @property
    def is_specular(self) -> bool:
        """Smooth or near-smooth reflector/refractor: what specular manifold sampling walks on.
        Plastic is not: its delta lobe is a partial reflection beside a diffuse one. Nor is a
        thin dielectric: it reflects part of the light and lets the rest through unbent, so it
        focuses nothing. Nor is a bump-mapped surface: its normal follows the gradient of a
        bilinear height map, which jumps at every texel edge, and the walk has no derivatives of
        it (the path tracer carries the light it focuses)."""
        return (self.is_dielectric or self.is_conductor) and self.bumpmap is None

    @property
    def eta_rel(self) -> float:
        return self.int_ior / self.ext_ior


@dataclass
class Emitter:
    """kind: area (attached to a shape) | point | spot | directional | constant (environment) |
    envmap (environment).

    A spot (Mitsuba 3's) is a point light whose intensity is full within `beam_width` degrees of
    its axis `direction` and falls linearly in angle to 0 at `cutoff_angle` degrees.
    An envmap (Mitsuba 3's) is a lat-long image of the radiance arriving from each direction:
    `data` (H, W, 3) linear RGB, row 0 toward the map's +y, or `filename` to read it from, times
    `scale`, turned by the rotation of `to_world` (its translation is ignored, as in Mitsuba).
    """

    kind: str
    radiance: np.ndarray = field(default_factory=lambda: np.ones(3))  # area, constant
    intensity: np.ndarray = field(default_factory=lambda: np.ones(3))  # point, spot (W/sr)
    irradiance: np.ndarray = field(default_factory=lambda: np.ones(3))  # directional
    position: np.ndarray = field(default_factory=lambda: np.zeros(3))  # point, spot
    direction: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))  # directional: travel dir; spot: axis
    cutoff_angle: float = 20.0  # spot, degrees (Mitsuba's default)
    beam_width: float = 15.0  # spot, degrees (Mitsuba's default: 3/4 of the cutoff)
    shape: int | None = None  # area: index of the shape in Scene.shapes
    caustic: bool | None = None  # SMS samples it (caustic_emitter_single or _multi); None = inferred
    caustic_multi: bool | None = None  # caustic_emitter_multi: flagged for multi-bounce chains (implies caustic)
    name: str = ""
    filename: str | None = None  # envmap: its image file (resolved path)
    data: np.ndarray | None = None  # envmap: (H, W, 3) linear radiance, read from `filename` when None
    scale: float = 1.0  # envmap: factor on the image's values
    to_world: np.ndarray = field(default_factory=lambda: np.eye(4))  # envmap: its rotation turns the map


@dataclass
class Shape:
    """kind: rectangle | disk | sphere | cylinder | mesh.

    Analytic shapes keep their exact parameters (SMS needs exact derivatives): rectangle and disk
    via `to_world`; sphere via `center`/`radius`, with the rotation of `to_world` for its uv frame;
    cylinder via p0, p1, radius (its uv seam follows the rotation of `to_world`).
    Meshes hold world-space `vertices` (N, 3), `faces` (M, 3), optional `normals` (N, 3), `uvs` (N, 2).
    """

    kind: str
    material: int = 0
    to_world: np.ndarray = field(default_factory=lambda: np.eye(4))
    center: np.ndarray = field(default_factory=lambda: np.zeros(3))
    radius: float = 1.0
    p0: np.ndarray = field(default_factory=lambda: np.zeros(3))
    p1: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))
    vertices: np.ndarray | None = None
    faces: np.ndarray | None = None
    normals: np.ndarray | None = None
    uvs: np.ndarray | None = None
    flip_normals: bool = False
    emitter: int | None = None  # index into Scene.emitters for an area light
    caster: bool | None = None  # SMS walks on it (caustic_caster_single or _multi); None = inferred
    caster_multi: bool | None = None  # caustic_caster_multi: first vertex of multi-bounce chains (implies caster)
    bouncer: bool | None = None  # caustic_bouncer: a later vertex of a chain only (no seeds on it)
    receiver: bool | None = None  # SMS runs at shading points on it; None = inferred
    name: str = ""
    source: str = ""  # where it came from, for error messages
    # Meshes: the file the vertices came from (resolved path; None for a mesh built in memory, as
    # Mitsuba's cube) and how it was read, so a scene can be written back out; `to_world` is then
    # the transform already applied to the vertices.
    filename: str | None = None
    face_normals: bool = False  # file normals ignored: flat shading (Mitsuba's face_normals)
    flip_tex_coords: bool = False  # v was replaced by 1 - v on load (Mitsuba's OBJ default)


@dataclass
class Camera:
    to_world: np.ndarray = field(default_factory=lambda: np.eye(4))  # Mitsuba: looks along +z, up +y
    fov: float = 39.3077
    fov_axis: str = "x"  # x | y | smaller | larger | diagonal
    near_clip: float = 1e-2
    far_clip: float = 1e4
    width: int = 768
    height: int = 576
    crop_offset: tuple[int, int] = (0, 0)
    crop_size: tuple[int, int] | None = None
    rfilter: str = "gaussian"  # box | gaussian (Mitsuba's default)
    filter_stddev: float = 0.5

    @property
    def x_fov(self) -> float:
        """Horizontal field of view in degrees, as Mitsuba derives it from fov and fov_axis
        (the aspect ratio is the full film's, a crop only selects a window of it)."""
        aspect = self.width / self.height
        half = math.tan(math.radians(self.fov) / 2.0)
        axis = self.fov_axis
        if axis == "smaller":
            axis = "y" if aspect > 1.0 else "x"
        elif axis == "larger":
            axis = "x" if aspect > 1.0 else "y"
        if axis == "x":
            return self.fov
        if axis == "y":
            return math.degrees(2.0 * math.atan(half * aspect))
        if axis == "diagonal":
            return math.degrees(2.0 * math.atan(half / math.sqrt(1.0 + 1.0 / (aspect * aspect))))
        raise ValueError(f"unknown fov_axis '{self.fov_axis}'")

    @property
    def origin(self) -> np.ndarray:
        return self.to_world[:3, 3].copy()

    @property
    def forward(self) -> np.ndarray:
        f = self.to_world[:3, 2]
        return f / np.linalg.norm(f)

    @property
    def up(self) -> np.ndarray:
        u = self.to_world[:3, 1]
        return u / np.linalg.norm(u)


@dataclass
class SMSParams:
    """Specular manifold sampling settings (names follow the reference implementation)."""

    trials: int = 16  # M for biased SMS
    max_trials: int = 100000  # cap for the unbiased Bernoulli loop (counted when hit)
    max_iterations: int = 20
    solver_threshold: float = 1e-5
    # 1 - cos between two solutions' predicted roots below which they are one (sms_core.h)
    uniqueness_threshold: float = 1e-7
    constraint: str = "angle"  # angle | halfvector
    twostage: bool | None = None  # None = on where casters carry normal maps
    # The reference's variance clamp |det dx1/dx2| <= 1 (a dimensionless area ratio, so the same
    # for any scene scale). None = by method: on for the biased methods (sms, reuse, mnee), as in
    # every published implementation, off for the unbiased ones (sms-unbiased, pt).
    clamp_geometry: bool | None = None
    max_chain: int | None = None  # None = derived from the scene
    # MNEE only: False (the reference default) adds back, without MIS, the BSDF-sampled
    # receiver->caster->light paths that MNEE's deterministic seed would not have found.
    biased_mnee: bool = False

    def clamp_for(self, method: str) -> bool:
        """Whether `method` clamps the geometry term: the explicit setting, else the method's default."""
        if self.clamp_geometry is not None:
            return bool(self.clamp_geometry)
        return method in CLAMPED_METHODS


# The methods that clamp the geometry term by default (SMSParams.clamp_geometry None).
CLAMPED_METHODS = ("sms", "reuse", "mnee")


# Reuse ranges move by half a range on odd samples, within aligned regions of this many ranges a
# side that every tile holds whole: records spread across the ranges' borders, and the image does
# not depend on the tiling. 8 lets plane's records reach 16 pixels; a region of the whole image
# finds 1 % more of its energy at 16 spp and nothing more by 256.
REUSE_REGION_RANGES = 8


@dataclass
class ReuseParams:
    phase1_spp: int = 2
    size: int = 2  # reuse range is size x size pixels (a power of two)
    trials: int = 16  # M of phase 1
    dedup_threshold: float = 1e-5
    temporal: bool = True
    max_age: int = 4
    # Phase 1's sample rate in the frames of a temporal sequence after the first, at most
    # phase1_spp: the previous frame's records, solved again, stand in for the other samples
    # (moving-light at 2 against 1: 16 against 25 spp in 15 s per frame, and a higher RMSE).
    temporal_phase1_spp: int = 1
    # Budget of a phase-2 walk. It starts at a recorded solution of a neighbour and converges in a
    # few steps or not at all: at 10 the plane and ring scenes keep over 99% of the solutions a
    # budget of 20 finds, for a third fewer iterations (14 % fewer on plane since stalled walks
    # stop early, kernels/passes/reuse.cl). None = sms.max_iterations.
    max_iterations: int | None = 10
    # Progressive reuse: the solutions phase 2 finds that a pixel's records do not lead to join
    # its records, so the record set grows with the samples and the estimate converges to the
    # unbiased one (off: the records stay phase 1's, whose missed solutions stay missed).
    progressive: bool = True
    # Fresh biased-SMS trials per caster and phase-2 request, in expectation (a fraction is a
    # Bernoulli trial): what finds the solutions no record of the range leads to yet.
    explore_rate: float = 0.25
    # Records one pixel keeps (its share of the record pool). A pixel of plane at 64x36 sees
    # about a hundred solutions across its footprint: at 32 records, 256 spp found 0.83 of the
    # energy of biased SMS with 1024 trials; at 128, 0.94 (0.99 with ranges that move).
    max_records: int = 128

    @property
    def region(self) -> int:
        """Side in pixels of the aligned regions that reuse ranges never leave."""
        return int(self.size) * REUSE_REGION_RANGES


@dataclass
class RenderSettings:
    method: str = "pt"
    spp: int | None = None
    time: float | None = None
    max_depth: int = 8
    rr_depth: int = 5
    seed: int = 0
    hide_emitters: bool = False
    # Film positions: independent (Mitsuba's "independent"), or low-discrepancy per pixel, which
    # the XML loader chooses for Mitsuba's stratified, multijitter, orthogonal and ldsampler.
    sampler: str = "independent"
    # Methods with SMS: camera paths a sample averages for the light SMS does not cover (its
    # first path's receivers alone are solved). A path costs a small share of a sample's SMS
    # walks (1/200 on ring-normalmapped, 1/11 to 1/30 on the glass scenes), and what SMS leaves to
    # the path tracer (light through a bouncer alone, highlights smaller than a pixel) limited
    # slab and sphere at equal time; at 4, reuse is below sms and below PT on all four paper
    # scenes (docs/equal-time.md).
    pt_paths: int = 4
    # Fireflies of the unclamped SMS estimators: none | reweight (framebuffer cascades after
    # Zirr, Hanika and Dachsbacher 2018, consistent: it converges to the unclamped image).
    outliers: str = "none"
    outlier_min: float = 0.25  # luminance of one sample at the top of the first cascade
    outlier_base: float = 8.0  # ratio of consecutive cascades' thresholds


@dataclass
class AnimationKey:
    """A per-frame change. target: 'emitter:<i>' | 'shape:<i>' | 'normalmap:<material i>'.

    transform keys carry a 4x4 `matrix(frame)` applied on top of the rest pose; blur keys carry
    the blur radius in texels as a function of the frame.
    """

    target: str
    kind: str  # 'rotate' | 'translate' | 'blur'
    axis: np.ndarray | None = None
    center: np.ndarray | None = None
    degrees_per_frame: float = 0.0
    offset_per_frame: np.ndarray | None = None
    blur_per_frame: float = 0.0
    blur_start: float = 0.0


@dataclass
class Scene:
    camera: Camera = field(default_factory=Camera)
    shapes: list[Shape] = field(default_factory=list)
    materials: list[Material] = field(default_factory=list)
    emitters: list[Emitter] = field(default_factory=list)
    render: RenderSettings = field(default_factory=RenderSettings)
    sms: SMSParams = field(default_factory=SMSParams)
    reuse: ReuseParams = field(default_factory=ReuseParams)
    animation: list[AnimationKey] = field(default_factory=list)
    name: str = "scene"
    path: Path | None = None
    frame: int = 0  # the frame of a sequence this scene shows
    warnings: list[str] = field(default_factory=list)
    # Where the caustic tags came from, per category ('casters', 'receivers', 'emitters'):
    # 'file' (the scene gave at least one flag of that category) or 'inferred' (causticl.scene.infer).
    flag_sources: dict[str, str] = field(default_factory=dict)

    @property
    def width(self) -> int:
        return self.camera.crop_size[0] if self.camera.crop_size else self.camera.width

    @property
    def height(self) -> int:
        return self.camera.crop_size[1] if self.camera.crop_size else self.camera.height
