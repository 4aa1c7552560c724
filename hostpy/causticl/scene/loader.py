"""Scene loading entry points: load_scene, built-in scene names, `--set KEY=VALUE` overrides.

The dispatcher only: it finds the file, hands it to the reader of its format
(causticl.scene.formats), validates the Scene (causticl.scene.checks) and applies overrides.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from causticl import paths
from causticl.errors import InputError
from causticl.scene import infer, model
from causticl.scene.checks import MISSING_TEXTURE_MODES, PARAM_SECTIONS, LoadContext, check_film, check_params, convert, field_types, validate_scene
from causticl.scene.formats.mitsuba_xml import parse_xml_scene
from causticl.scene.formats.toml_format import parse_toml_scene

SCENE_SUFFIXES = (".toml", ".xml")


# ---------------------------------------------------------------------------------------------
# Parameter overrides (`--set KEY=VALUE`)


def normalize_key(key: str) -> str:
    """`sms__trials` (usable as a Python keyword) is the same key as `sms.trials`."""
    return key.strip().replace("__", ".")


def apply_overrides(scene: model.Scene, overrides: dict) -> model.Scene:
    """Applies `{'sms.trials': '16', 'render.max_depth': 4, ...}` to the scene's parameter
    dataclasses (render, sms, reuse, camera), converting strings to the field's type. An unknown
    key is an InputError naming it. Returns the same scene, changed in place."""
    applied = []
    for raw_key, value in overrides.items():
        key = normalize_key(raw_key)
        if key.startswith("param.") or key == "textures.missing":
            raise InputError(f"{key}: takes effect only while a scene file is read; pass it to load_scene")
        section, _, name = key.partition(".")
        if section not in PARAM_SECTIONS or not name:
            raise InputError(f"unknown parameter '{key}' (known sections: {', '.join(PARAM_SECTIONS)}, param.NAME, textures.missing)")
        target = getattr(scene, PARAM_SECTIONS[section])
        types = field_types(target)
        if name not in types:
            raise InputError(f"unknown parameter '{key}' (known in {section}: {', '.join(sorted(types))})")
        typ, optional = types[name]
        setattr(target, name, convert(key, value, typ, optional))
        if section == "camera" and name in ("width", "height"):
            target.crop_size, target.crop_offset = None, (0, 0)
        applied.append(key)
    check_params(scene, applied)
    return scene


# ---------------------------------------------------------------------------------------------
# Entry points


def scenes() -> list[str]:
    """Names of the built-in scenes (files in the package's scenes folder)."""
    try:
        folder = paths.package_data_dir("scenes")
    except FileNotFoundError:
        return []
    return sorted({p.stem for p in folder.iterdir() if p.suffix in SCENE_SUFFIXES and p.is_file()})


def _find_scene_file(name_or_path) -> tuple[Path, bool]:
    """-> (path, is_builtin). A bare name (no suffix, no folder) is a built-in scene."""
    p = Path(name_or_path)
    if isinstance(name_or_path, str) and p.suffix == "" and p.name == name_or_path:
        try:
            folder = paths.package_data_dir("scenes")
        except FileNotFoundError:
            folder = None
        if folder is not None:
            for suffix in SCENE_SUFFIXES:
                cand = folder / f"{name_or_path}{suffix}"
                if cand.is_file():
                    return cand, True
        known = ", ".join(scenes()) or "none installed"
        raise InputError(f"unknown scene '{name_or_path}' (built-in scenes: {known}; or give a .toml or .xml path)")
    if p.suffix.lower() not in SCENE_SUFFIXES:
        raise InputError(f"{p}: unsupported scene file type '{p.suffix}' (expected .toml or Mitsuba .xml)")
    if not p.is_file():
        raise InputError(f"{p}: scene file not found")
    return p, False


def load_scene(
    name_or_path,
    *,
    width: int | None = None,
    height: int | None = None,
    allow_outside_paths: bool = False,
    missing_textures: str | None = None,
    **overrides,
) -> model.Scene:
    """Loads a built-in scene by name or a `.toml` / Mitsuba `.xml` file.

    width/height replace the film size and drop any crop (only one of them given: the other
    follows the film's aspect ratio). `overrides` are `--set` style keys, dotted or with `__`
    for the dot: `sms.trials=16`, `render.max_depth=4`, `param.light_angle=-40` (a Mitsuba
    `<default>` parameter), `textures.missing=gray` (same as missing_textures='gray': a colour
    texture file that is missing becomes constant 0.5 gray, with a warning in scene.warnings).
    """
    path, _builtin = _find_scene_file(name_or_path)
    params, rest = {}, {}
    for raw_key, value in overrides.items():
        key = normalize_key(raw_key)
        if key.startswith("param."):
            params[key[len("param."):]] = value
        elif key == "textures.missing":
            missing_textures = value
        else:
            rest[key] = value
    mode = "error" if missing_textures is None else str(missing_textures).strip().lower()
    if mode not in MISSING_TEXTURE_MODES:
        raise InputError(f"textures.missing={missing_textures!r}: must be one of {', '.join(MISSING_TEXTURE_MODES)}")
    ctx = LoadContext(file=path, allow_outside_paths=allow_outside_paths, missing_textures=mode)

    # Arithmetic on hostile values (1e300 positions, say) overflows to inf or NaN, which the
    # checks then refuse by name; numpy's RuntimeWarnings about it would only add noise.
    with np.errstate(over="ignore", invalid="ignore", divide="ignore", under="ignore"):
        if path.suffix.lower() == ".xml":
            scene = parse_xml_scene(ctx, params)
        else:
            scene = parse_toml_scene(ctx, params)
        scene.path = path
        scene.warnings = ctx.warnings + scene.warnings
        validate_scene(scene, str(path))

    cam = scene.camera
    if width is not None or height is not None:
        w = width if width is not None else max(1, round(height * cam.width / cam.height))
        h = height if height is not None else max(1, round(width * cam.height / cam.width))
        check_film(f"{path} (width/height override)", w, h)
        cam.width, cam.height = int(w), int(h)
        cam.crop_size, cam.crop_offset = None, (0, 0)
    apply_overrides(scene, rest)
    infer.infer_flags(scene)
    return scene
