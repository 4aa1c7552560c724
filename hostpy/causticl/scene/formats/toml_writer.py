"""Writer of causticl's TOML scene format (docs/scene-format.md): a Scene back to the text that
causticl.scene.formats.toml_format reads into the same Scene.

Analytic shapes are written by their to_world alone, which already holds the centre, radius and
end points; caustic flags are written only for the categories the scene did not infer, so that
reading the file infers the rest again.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np

from causticl.scene import model
from causticl.scene import transform as tf
from causticl.scene.formats.toml_format import FORMAT_VERSION

_BARE_KEY = re.compile(r"^[A-Za-z0-9_-]+$")
_IDENTITY_UV = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def _key(k: str) -> str:
    return k if _BARE_KEY.match(k) else json.dumps(k)


def _value(v) -> str:
    if isinstance(v, (bool, np.bool_)):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        f = float(v)
        return "nan" if math.isnan(f) else repr(f)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, np.ndarray):
        return _value(v.tolist())
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{_key(k)} = {_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def _path_for(filename: str, base_dir: Path | None) -> str:
    p = Path(filename)
    if base_dir is not None:
        try:
            return p.resolve().relative_to(base_dir.resolve()).as_posix()
        except ValueError:
            pass
    return str(p)


def _matrix(m: np.ndarray) -> list:
    return [[float(x) for x in row] for row in np.asarray(m)]


def _texture_dict(tex: model.Texture, base_dir) -> dict | list:
    d: dict = {"kind": tex.kind}
    if tex.kind == "constant":
        d["value"] = tex.value
    elif tex.kind == "bitmap":
        if tex.filename is None:
            raise ValueError("a bitmap texture holding only in-memory data cannot be written to TOML")
        d.update(filename=_path_for(tex.filename, base_dir), filter=tex.filter, raw=bool(tex.raw))
    else:
        d.update(color0=tex.color0, color1=tex.color1)
        if tex.kind == "tiles":
            d.update(tiles=tex.tiles, grout=tex.grout)
    if not np.array_equal(tex.uv_transform, _IDENTITY_UV):
        d["to_uv"] = [{"matrix": _matrix(tf.uv_transform_to_4x4(tex.uv_transform))}]
    return d


def _only_single(role, multi):
    """Inverse of causticl.scene.checks.role_flags: the _single flag to write so that reading
    gives `role` back."""
    return None if role is None else bool(role) and not bool(multi)


def _emitter_flags(e: model.Emitter) -> list[tuple[str, bool]]:
    flags = (("caustic_emitter_single", _only_single(e.caustic, e.caustic_multi)), ("caustic_emitter_multi", e.caustic_multi))
    return [(k, v) for k, v in flags if v is not None]


def _settings_lines(scene: model.Scene) -> list[str]:
    out = []
    for section, obj in (("render", scene.render), ("sms", scene.sms), ("reuse", scene.reuse)):
        out.append(f"[{section}]")
        for f in obj.__dataclass_fields__:
            v = getattr(obj, f)
            if v is not None:
                out.append(f"{f} = {_value(v)}")
        out.append("")
    return out


def _camera_lines(cam: model.Camera) -> list[str]:
    out = ["[camera]", f"matrix = {_value(_matrix(cam.to_world))}", f"fov = {_value(cam.fov)}", f"fov_axis = {_value(cam.fov_axis)}",
           f"near_clip = {_value(cam.near_clip)}", f"far_clip = {_value(cam.far_clip)}", ""]
    out += ["[film]", f"width = {cam.width}", f"height = {cam.height}", f"filter = {_value(cam.rfilter)}",
            f"filter_stddev = {_value(cam.filter_stddev)}"]
    if cam.crop_size is not None:
        out += [f"crop_offset = {_value(list(cam.crop_offset))}", f"crop_size = {_value(list(cam.crop_size))}"]
    out.append("")
    return out


def _material_names(scene: model.Scene) -> list[str]:
    """A distinct table name for each material, in order (unnamed ones get material_INDEX)."""
    names = []
    for i, mat in enumerate(scene.materials):
        name = mat.name or f"material_{i}"
        while name in names:
            name += f"_{i}"
        names.append(name)
    return names


def _normalmap_dict(nm: model.NormalMap, name: str, base: Path | None) -> dict:
    d: dict = {}
    if nm.filename is not None:
        d["filename"] = _path_for(nm.filename, base)
    elif nm.procedural is not None:
        d.update(nm.procedural)
    else:
        raise ValueError(f"material '{name}': a normal map holding only in-memory data cannot be written to TOML")
    d.update(tiles=nm.tiles, use_slopes=nm.use_slopes)
    return d


def _material_lines(mat: model.Material, name: str, base: Path | None) -> list[str]:
    out = [f"[materials.{_key(name)}]", f"kind = {_value(mat.kind)}"]
    if mat.twosided:
        out.append("twosided = true")
    if mat.kind == "diffuse":
        out.append(f"reflectance = {_value(_texture_dict(mat.reflectance, base))}")
    elif mat.is_plastic:
        out += [f"diffuse_reflectance = {_value(_texture_dict(mat.reflectance, base))}",
                f"specular_reflectance = {_value(mat.specular_reflectance)}",
                f"int_ior = {_value(mat.int_ior)}", f"ext_ior = {_value(mat.ext_ior)}", f"nonlinear = {_value(mat.nonlinear)}"]
    elif mat.is_conductor:
        out += [f"eta = {_value(mat.eta)}", f"k = {_value(mat.k)}", f"specular_reflectance = {_value(mat.specular_reflectance)}"]
    else:
        out += [f"int_ior = {_value(mat.int_ior)}", f"ext_ior = {_value(mat.ext_ior)}",
                f"specular_reflectance = {_value(mat.specular_reflectance)}",
                f"specular_transmittance = {_value(mat.specular_transmittance)}"]
    if mat.is_rough:
        out += [f"alpha_u = {_value(mat.alpha_u)}", f"alpha_v = {_value(mat.alpha_v)}",
                f"distribution = {_value(mat.distribution)}", f"sample_visible = {_value(mat.sample_visible)}"]
    if mat.normalmap is not None:
        out.append(f"normalmap = {_value(_normalmap_dict(mat.normalmap, name, base))}")
    out.append("")
    return out


def _shape_lines(s: model.Shape, scene: model.Scene, names: list[str], base: Path | None) -> list[str]:
    src = scene.flag_sources
    out = ["[[shapes]]", f"kind = {_value(s.kind)}", f"name = {_value(s.name)}", f"material = {_value(names[s.material])}"]
    if s.kind == "mesh":
        if s.filename is None:
            raise ValueError(f"shape '{s.name}': a mesh without a file cannot be written to TOML")
        out += [f"filename = {_value(_path_for(s.filename, base))}", f"face_normals = {_value(s.face_normals)}",
                f"flip_tex_coords = {_value(s.flip_tex_coords)}"]
    out.append(f"transform = [{{ matrix = {_value(_matrix(s.to_world))} }}]")
    if s.flip_normals:
        out.append("flip_normals = true")
    flags = []
    if src.get("casters") != "inferred":
        flags += [("caustic_caster_single", _only_single(s.caster, s.caster_multi)), ("caustic_caster_multi", s.caster_multi),
                  ("caustic_bouncer", s.bouncer)]
    if src.get("receivers") != "inferred":
        flags += [("caustic_receiver", s.receiver)]
    out += [f"{k} = {_value(v)}" for k, v in flags if v is not None]
    if s.emitter is not None:
        e = scene.emitters[s.emitter]
        d = {"name": e.name, "radiance": e.radiance}
        if src.get("emitters") != "inferred":
            d.update(_emitter_flags(e))
        out.append(f"emitter = {_value(d)}")
    out.append("")
    return out


def _emitter_lines(e: model.Emitter, scene: model.Scene, base_dir=None) -> list[str]:
    out = ["[[emitters]]", f"kind = {_value(e.kind)}", f"name = {_value(e.name)}"]
    if e.kind == "point":
        out += [f"position = {_value(e.position)}", f"intensity = {_value(e.intensity)}"]
    elif e.kind == "spot":
        out += [f"position = {_value(e.position)}", f"direction = {_value(e.direction)}", f"intensity = {_value(e.intensity)}",
                f"cutoff_angle = {_value(float(e.cutoff_angle))}", f"beam_width = {_value(float(e.beam_width))}"]
    elif e.kind == "directional":
        out += [f"direction = {_value(e.direction)}", f"irradiance = {_value(e.irradiance)}"]
    elif e.kind == "envmap":
        if e.filename is None:
            raise ValueError("an envmap holding only in-memory data cannot be written to TOML")
        out += [f"filename = {_value(_path_for(e.filename, base_dir))}", f"scale = {_value(float(e.scale))}",
                f"to_world = {_value([{'matrix': _matrix(e.to_world)}])}"]
    else:
        out.append(f"radiance = {_value(e.radiance)}")
    if scene.flag_sources.get("emitters") != "inferred":
        out += [f"{k} = {_value(v)}" for k, v in _emitter_flags(e)]
    out.append("")
    return out


def _animation_lines(a: model.AnimationKey) -> list[str]:
    out = ["[[animation]]", f"target = {_value(a.target)}", f"kind = {_value(a.kind)}"]
    if a.kind == "rotate":
        out += [f"axis = {_value(a.axis)}", f"center = {_value(a.center if a.center is not None else [0.0, 0.0, 0.0])}",
                f"degrees_per_frame = {_value(a.degrees_per_frame)}"]
    elif a.kind == "translate":
        out.append(f"offset_per_frame = {_value(a.offset_per_frame)}")
    else:
        out += [f"blur_per_frame = {_value(a.blur_per_frame)}", f"blur_start = {_value(a.blur_start)}"]
    out.append("")
    return out


def dumps_toml(scene: model.Scene, base_dir: Path | str | None = None) -> str:
    """The scene in the TOML format; file names are written relative to `base_dir` where they
    lie below it (pass the folder the TOML file will be saved in)."""
    base = Path(base_dir) if base_dir is not None else None
    out = [f"version = {FORMAT_VERSION}", f"name = {_value(scene.name)}", ""]
    out += _settings_lines(scene)
    out += _camera_lines(scene.camera)
    names = _material_names(scene)
    for mat, name in zip(scene.materials, names):
        out += _material_lines(mat, name, base)
    for s in scene.shapes:
        out += _shape_lines(s, scene, names, base)
    for e in scene.emitters:
        if e.kind != "area":
            out += _emitter_lines(e, scene, base)
    for a in scene.animation:
        out += _animation_lines(a)
    return "\n".join(out)


def save_toml(scene: model.Scene, path: Path | str) -> None:
    path = Path(path)
    path.write_text(dumps_toml(scene, base_dir=path.parent), encoding="utf-8")
