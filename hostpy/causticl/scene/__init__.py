"""Scene model and loaders: `load_scene` turns a built-in name, a TOML scene or a Mitsuba XML
file into a `Scene` (causticl.scene.model)."""

from causticl.scene.checks import MAX_FILM_SIDE
from causticl.scene.infer import describe_inference, infer_flags
from causticl.scene.loader import apply_overrides, load_scene, scenes
from causticl.scene.model import AnimationKey, BumpMap, Camera, Emitter, Material, NormalMap, RenderSettings, ReuseParams, Scene, Shape, SMSParams, Texture

__all__ = [
    "load_scene", "scenes", "apply_overrides", "describe_inference", "infer_flags", "MAX_FILM_SIDE",
    "Scene", "Camera", "Shape", "Material", "Texture", "NormalMap", "BumpMap", "Emitter",
    "RenderSettings", "SMSParams", "ReuseParams", "AnimationKey",
]
