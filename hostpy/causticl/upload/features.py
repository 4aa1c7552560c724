"""One function from scene and method to the feature set: a program carries no code of a feature
the scene lacks.

Every kernel build takes its `-D` switches from `derive_features` and from nowhere else; code
for an absent feature is compiled out, and the buffers it would need are not allocated.
The switch set is kept small so that the number of distinct programs stays small.

The only other defines are the device's own, which no scene changes: program.device_defines adds
LOCAL_SIZE, CAUSTICL_POCL, CAUSTICL_HAS_FP64 and CAUSTICL_X86_AVX (device.traversal_defines) to
every build. HAS_MICROFACET is derived inside kernels/bsdf/types.h from the rough switches.
bench/specialization.py alone forces extra switches on (engine.build_program's extra_defines), to
time an everything-enabled program.
tests/upload/test_features.py holds the hand-written feature set of every built-in scene.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from causticl.errors import InputError
from causticl.scene.checks import METHODS, SMS_METHODS
from causticl.scene.model import Scene

_SHAPE_SWITCH = {
    "mesh": "HAS_TRIANGLES",
    "rectangle": "HAS_RECTANGLE",
    "disk": "HAS_DISK",
    "sphere": "HAS_SPHERE",
    "cylinder": "HAS_CYLINDER",
}
_MATERIAL_SWITCH = {
    "diffuse": "HAS_DIFFUSE",
    "conductor": "HAS_CONDUCTOR",
    "roughconductor": "HAS_ROUGHCONDUCTOR",
    "dielectric": "HAS_DIELECTRIC",
    "roughdielectric": "HAS_ROUGHDIELECTRIC",
    "plastic": "HAS_PLASTIC",
    "thindielectric": "HAS_THINDIELECTRIC",
    "roughplastic": "HAS_ROUGHPLASTIC",
}
_LIGHT_SWITCH = {
    "area": "HAS_AREA_LIGHT",
    "point": "HAS_POINT_LIGHT",
    "spot": "HAS_SPOT_LIGHT",
    "directional": "HAS_DIRECTIONAL_LIGHT",
    "constant": "HAS_ENV_LIGHT",
    "envmap": "HAS_ENVMAP",
}

# Every switch a scene's content can turn on (what a program built for any scene defines).
SCENE_SWITCHES = (
    *_SHAPE_SWITCH.values(),
    *_MATERIAL_SWITCH.values(),
    "HAS_TEXTURES",
    "HAS_NORMALMAP",
    "HAS_BUMPMAP",
    *_LIGHT_SWITCH.values(),
)

# Cascade buffers of render.outliers=reweight (the SMS contributions split by luminance).
OUTLIER_CASCADES = 8


@dataclass
class FeatureSet:
    """The switches of one program. `defines` go to the compiler as -D; `names` to the stats."""

    method: str
    defines: dict[str, int] = field(default_factory=dict)

    @property
    def names(self) -> list[str]:
        return sorted(self.defines)

    def has(self, name: str) -> bool:
        return name in self.defines

    @property
    def max_chain(self) -> int:
        return self.defines.get("MAX_CHAIN", 0)


def derive_features(
    scene: Scene, method: str = "pt", *, temporal: bool = False, walk_fp64: bool = False, caustics_layer: bool = False
) -> FeatureSet:
    if method not in METHODS:
        raise InputError(f"--method: unknown method '{method}' (choose from {', '.join(METHODS)})")
    d: dict[str, int] = {}
    for s in scene.shapes:
        d[_SHAPE_SWITCH[s.kind]] = 1
    used_materials = {s.material for s in scene.shapes}
    for i in sorted(used_materials):
        m = scene.materials[i]
        d[_MATERIAL_SWITCH[m.kind]] = 1
        if m.reflectance.kind != "constant" and m.has_base_color:
            d["HAS_TEXTURES"] = 1
        if m.normalmap is not None:
            d["HAS_NORMALMAP"] = 1
        if m.bumpmap is not None:
            # The height map lives in the texture buffers.
            d["HAS_BUMPMAP"] = 1
            d["HAS_TEXTURES"] = 1
    for e in scene.emitters:
        d[_LIGHT_SWITCH[e.kind]] = 1
    if caustics_layer:
        d["CAUSTICS_LAYER"] = 1
    if scene.render.sampler == "low-discrepancy":
        d["PIXEL_LOW_DISCREPANCY"] = 1
    if method in SMS_METHODS:
        from causticl.scene.chains import longest_chain

        chain = longest_chain(scene)
        if chain > 0:
            d["SMS"] = 1
            d["MAX_CHAIN"] = chain
            if method == "sms-unbiased":
                d["SMS_UNBIASED"] = 1
            if method == "mnee":
                d["MNEE"] = 1
            if method == "reuse":
                d["REUSE"] = 1
                if temporal:
                    d["TEMPORAL"] = 1
            if walk_fp64:
                d["WALK_FP64"] = 1
            if scene.render.outliers == "reweight":
                d["OUTLIER_CASCADES"] = OUTLIER_CASCADES
    return FeatureSet(method, d)
