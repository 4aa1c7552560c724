"""Reader of causticl's TOML scene format (the user contract is docs/scene-format.md; the writer
is causticl.scene.formats.toml_writer).

The reader checks every key: an unknown or misspelt key is an InputError naming the table it is
in (tomllib reports no positions for values, so messages name the key path instead of a line).
Semantics are Mitsuba's (transforms, shape parameterisations, material names and defaults), so
a Mitsuba XML scene and its TOML form load into the same Scene.
"""

from __future__ import annotations

import math
import tomllib

import numpy as np

from causticl.errors import InputError
from causticl.imageio import LINEAR_IMAGE_SUFFIXES
from causticl.normalmaps.procedural import MAX_SLOPE_CORRELATION
from causticl.scene import ior as ior_tables
from causticl.scene import model
from causticl.scene import transform as tf
from causticl.scene.checks import (
    MAX_FILM_SIDE,
    TYPE_WORDS,
    LoadContext,
    check_crop,
    check_film,
    convert,
    field_types,
    gray_texture,
    role_flags,
    roughplastic_problem,
)
from causticl.scene.envmap import ENV_NOT_CAUSTIC, ENVIRONMENT_KINDS, load_envmap_file, rotation_problem
from causticl.scene.formats.toml_tables import Table, scene_params, substitute, transform_of, vector_of
from causticl.scene.meshes import load_mesh

FORMAT_VERSION = 1
SHAPE_KINDS = ("rectangle", "disk", "sphere", "cylinder", "mesh")
MATERIAL_KINDS = ("diffuse", "conductor", "roughconductor", "dielectric", "roughdielectric", "plastic", "roughplastic", "thindielectric")
TEXTURE_KINDS = ("constant", "bitmap", "checker", "tiles")
EMITTER_KINDS = ("point", "spot", "directional", "constant", "envmap")
ANIMATION_KINDS = ("rotate", "translate", "blur")
PROCEDURAL_NORMALMAP_KINDS = ("gaussian",)
DEFAULT_MATERIAL_NAME = "default"
# Largest procedural normal-map side: the film's limit, for the same reason (memory, typos).
MAX_NORMALMAP_SIDE = MAX_FILM_SIDE


class _TomlLoader:
    def __init__(self, ctx: LoadContext, params: dict | None = None):
        self.ctx = ctx
        self.params = dict(params or {})
        self.scene = model.Scene(name=ctx.file.stem)
        self.material_index: dict[str, int] = {}

    def run(self) -> model.Scene:
        try:
            data = tomllib.loads(self.ctx.file.read_text(encoding="utf-8"))
        except tomllib.TOMLDecodeError as e:
            raise InputError(f"{self.ctx.file}: TOML syntax error: {e}") from None
        except UnicodeDecodeError as e:
            raise InputError(f"{self.ctx.file}: not UTF-8 text ({e.reason} at byte {e.start})") from None
        except OSError as e:
            raise InputError(f"{self.ctx.file}: cannot read scene file: {e.strerror or e}") from None
        values = scene_params(self.ctx, data.get("params"), self.params)
        data = {k: (v if k == "params" else substitute(self.ctx, v, values, k)) for k, v in data.items()}
        root = Table(self.ctx, data, "")
        root.raw("params")
        version = root.integer("version", FORMAT_VERSION)
        if version != FORMAT_VERSION:
            raise root.err("version", f"this causticl reads scene format version {FORMAT_VERSION}, not {version}")
        self.scene.name = root.string("name", self.scene.name)
        for section, target in (("render", self.scene.render), ("sms", self.scene.sms), ("reuse", self.scene.reuse)):
            t = root.table(section)
            if t is not None:
                self._params(t, section, target)
        self._camera(root.table("camera"), root.table("film"))
        mats = root.table("materials")
        if mats is not None:
            for name in mats.data:
                self._material(name, Table(self.ctx, mats.raw(name), f"materials.{name}"))
            mats.finish()
        shapes = root.raw("shapes", [])
        if not isinstance(shapes, list):
            raise root.err("shapes", "expected an array of tables ([[shapes]])")
        for i, raw in enumerate(shapes):
            self._shape(Table(self.ctx, raw, f"shapes[{i}]"))
        emitters = root.raw("emitters", [])
        if not isinstance(emitters, list):
            raise root.err("emitters", "expected an array of tables ([[emitters]])")
        for i, raw in enumerate(emitters):
            self._emitter(Table(self.ctx, raw, f"emitters[{i}]"))
        anim = root.raw("animation", [])
        if not isinstance(anim, list):
            raise root.err("animation", "expected an array of tables ([[animation]])")
        for i, raw in enumerate(anim):
            self._animation(Table(self.ctx, raw, f"animation[{i}]"))
        root.finish()
        return self.scene

    # -- parameters ----------------------------------------------------------------------------
    def _params(self, t: Table, section: str, target) -> None:
        types = field_types(target)
        for key in list(t.data):
            if key not in types:
                raise t.err(key, f"unknown key (known in [{section}]: {', '.join(sorted(types))})")
            typ, optional = types[key]
            value = t.raw(key)
            ok = (typ == "bool" and isinstance(value, bool)) or (typ == "str" and isinstance(value, str)) or (
                typ in ("int", "float") and isinstance(value, (int, float)) and not isinstance(value, bool)
            )
            if not ok or (typ == "int" and not isinstance(value, int)):
                raise t.err(key, f"expected {TYPE_WORDS[typ]}, got {value!r}")
            setattr(target, key, convert(f"{section}.{key}", value, typ, optional))

    # -- camera --------------------------------------------------------------------------------
    def _camera(self, t: Table | None, film: Table | None) -> None:
        cam = self.scene.camera
        if t is not None:
            forms = [k for k in ("origin", "transform", "matrix") if t.has(k)]
            if len(forms) > 1:
                raise t.err(forms[1], "give the camera as origin/target/up, transform or matrix, only one of them")
            try:
                if t.has("origin"):
                    cam.to_world = tf.lookat(t.vector("origin"), t.vector("target", default=[0, 0, 0]), t.vector("up", default=[0, 1, 0]))
                elif t.has("transform"):
                    cam.to_world = transform_of(t, "transform")
                elif t.has("matrix"):
                    mv = t.raw("matrix")
                    flat = [x for row in mv for x in row] if isinstance(mv, list) and mv and isinstance(mv[0], list) else mv
                    cam.to_world = vector_of(t, "matrix", flat, 16).reshape(4, 4)
            except ValueError as e:
                raise t.err(forms[0] if forms else None, str(e)) from None
            if not tf.is_affine(cam.to_world) or abs(np.linalg.det(cam.to_world[:3, :3])) == 0.0:
                raise t.err(None, "the camera transform must be an invertible affine transform")
            cam.fov = t.number("fov", cam.fov)
            if not 0 < cam.fov < 180:
                raise t.err("fov", f"{cam.fov} must be between 0 and 180 degrees")
            cam.fov_axis = t.string("fov_axis", cam.fov_axis, choices=("x", "y", "smaller", "larger", "diagonal"))
            cam.near_clip = t.number("near_clip", cam.near_clip, positive=True)
            cam.far_clip = t.number("far_clip", cam.far_clip, positive=True)
            if not cam.near_clip < cam.far_clip:
                raise t.err("far_clip", f"must exceed near_clip ({cam.near_clip})")
            t.finish()
        if film is not None:
            w, h = film.raw("width", cam.width), film.raw("height", cam.height)
            check_film(f"{self.ctx.file}: film", w, h, "film")
            cam.width, cam.height = w, h
            cam.rfilter = film.string("filter", cam.rfilter, choices=("box", "gaussian"))
            cam.filter_stddev = film.number("filter_stddev", cam.filter_stddev, positive=True)
            off = film.raw("crop_offset", [0, 0])
            size = film.raw("crop_size")
            for key, v in (("crop_offset", off), ("crop_size", size)):
                if v is not None and (not isinstance(v, list) or len(v) != 2 or any(isinstance(x, bool) or not isinstance(x, int) for x in v)):
                    raise film.err(key, f"expected two integers, got {v!r}")
            cam.crop_offset = (off[0], off[1])
            cam.crop_size = None if size is None else (size[0], size[1])
            check_crop(f"{self.ctx.file}: film", cam)
            film.finish()

    # -- materials -----------------------------------------------------------------------------
    def _material(self, name: str, t: Table) -> None:
        kind = t.string("kind", choices=MATERIAL_KINDS)
        if kind is None:
            raise t.err("kind", f"missing (one of {', '.join(MATERIAL_KINDS)})")
        mat = model.Material(kind=kind, name=name)
        mat.twosided = t.boolean("twosided", False)
        if kind == "diffuse":
            mat.reflectance = self._texture(t, "reflectance", 0.5)
        elif kind in ("conductor", "roughconductor"):
            metal = t.string("material")
            if metal is not None and (t.has("eta") or t.has("k")):
                raise t.err("material", "give either material or eta/k, not both")
            if t.has("eta") or t.has("k"):
                mat.eta, mat.k = t.color("eta", 0.0), t.color("k", 1.0)
            else:
                try:
                    mat.eta, mat.k = ior_tables.conductor_ior(metal or ior_tables.DEFAULT_CONDUCTOR)
                except ValueError as e:
                    raise t.err("material", str(e)) from None
            mat.specular_reflectance = t.color("specular_reflectance", 1.0)
        else:
            plastic = kind in ("plastic", "roughplastic")
            int_default = ior_tables.DEFAULT_PLASTIC_INT_IOR if plastic else ior_tables.DEFAULT_INT_IOR
            for key, default in (("int_ior", int_default), ("ext_ior", ior_tables.DEFAULT_EXT_IOR)):
                v = t.raw(key, default)
                try:
                    setattr(mat, key, ior_tables.dielectric_ior(v))
                except (ValueError, TypeError) as e:
                    raise t.err(key, str(e)) from None
            mat.specular_reflectance = t.color("specular_reflectance", 1.0)
            if plastic:
                mat.reflectance = self._texture(t, "diffuse_reflectance", 0.5)
                mat.nonlinear = t.boolean("nonlinear", False)
            else:
                mat.specular_transmittance = t.color("specular_transmittance", 1.0)
        if kind.startswith("rough"):
            if t.has("alpha") and (t.has("alpha_u") or t.has("alpha_v")):
                raise t.err("alpha", "give either alpha or alpha_u/alpha_v")
            if t.has("alpha_u") != t.has("alpha_v"):
                raise t.err("alpha_u", "give both alpha_u and alpha_v")
            if t.has("alpha_u"):
                mat.alpha_u, mat.alpha_v = t.number("alpha_u", positive=True), t.number("alpha_v", positive=True)
            else:
                mat.alpha_u = mat.alpha_v = t.number("alpha", 0.1, positive=True)
            mat.distribution = t.string("distribution", "beckmann", choices=("beckmann", "ggx"))
            mat.sample_visible = t.boolean("sample_visible", True)
        problem = roughplastic_problem(mat)
        if problem:
            raise t.err(problem[0], problem[1])
        nm = t.table("normalmap")
        if nm is not None:
            mat.normalmap = self._normalmap(nm)
        t.finish()
        self.material_index[name] = len(self.scene.materials)
        self.scene.materials.append(mat)

    def _normalmap(self, t: Table) -> model.NormalMap:
        nm = model.NormalMap(tiles=t.number("tiles", 1.0, positive=True), use_slopes=t.boolean("use_slopes", True))
        if t.has("filename") == t.has("kind"):
            raise t.err(None, "a normal map needs either filename (a file) or kind (a procedural recipe)")
        if t.has("filename"):
            nm.filename = str(self.ctx.image_file(t.string("filename"), f"{t.path}.filename: normal map", None))
        else:
            recipe = {"kind": t.string("kind", choices=PROCEDURAL_NORMALMAP_KINDS)}
            for key in ("slope_std", "correlation_length"):
                v = t.raw(key)
                if v is None:
                    raise t.err(key, "missing (needed by the procedural recipe)")
                vals = [v] if not isinstance(v, list) else v
                if len(vals) not in (1, 2) or any(isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x) for x in vals):
                    raise t.err(key, f"expected a number or two, got {v!r}")
                if key == "slope_std" and any(x < 0 for x in vals):
                    raise t.err(key, "must not be negative")
                if key == "correlation_length" and any(not x > 0 for x in vals):
                    raise t.err(key, "must be positive (texels)")
                recipe[key] = v
            res = t.raw("resolution", 512)
            rv = [res] if not isinstance(res, list) else res
            if len(rv) not in (1, 2) or any(isinstance(x, bool) or not isinstance(x, int) or not 1 <= x <= MAX_NORMALMAP_SIDE for x in rv):
                raise t.err("resolution", f"expected one or two integers between 1 and {MAX_NORMALMAP_SIDE}, got {res!r}")
            recipe["resolution"] = res
            if t.has("seed"):
                recipe["seed"] = t.integer("seed", minimum=0)
            if t.has("tileable"):
                recipe["tileable"] = t.boolean("tileable")
            if t.has("num_waves"):
                recipe["num_waves"] = t.integer("num_waves", minimum=1)
            if t.has("slope_correlation"):
                rho = t.number("slope_correlation")
                if not abs(rho) < MAX_SLOPE_CORRELATION:
                    raise t.err("slope_correlation", f"{rho} must lie within +-{MAX_SLOPE_CORRELATION}")
                recipe["slope_correlation"] = rho
            if t.has("blur"):
                recipe["blur"] = t.number("blur", nonnegative=True)
            nm.procedural = recipe
        t.finish()
        return nm

    def _texture(self, t: Table, key: str, default) -> model.Texture:
        v = t.raw(key, default)
        if not isinstance(v, dict):
            return model.Texture(kind="constant", value=t.color(key, default))
        tt = Table(self.ctx, v, t.sub(key))
        kind = tt.string("kind", choices=TEXTURE_KINDS)
        if kind is None:
            raise tt.err("kind", f"missing (one of {', '.join(TEXTURE_KINDS)})")
        tex = model.Texture(kind=kind)
        m = transform_of(tt, "to_uv", uv=True)
        if m is not None:
            tex.uv_transform = tf.uv_transform_from_4x4(m)
        if kind == "constant":
            tex.value = tt.color("value", 0.5)
        elif kind == "bitmap":
            fname = tt.string("filename")
            if fname is None:
                raise tt.err("filename", "missing")
            tex.filter = tt.string("filter", "bilinear", choices=("bilinear", "nearest"))
            raw = tt.boolean("raw", False)
            tt.finish()
            path = self.ctx.texture_file(fname, f"{tt.path}.filename: texture", None)
            if path is None:
                return gray_texture()
            tex.filename = str(path)
            tex.raw = raw or path.suffix.lower() in LINEAR_IMAGE_SUFFIXES
        else:
            tex.color0 = tt.color("color0", 0.4)
            tex.color1 = tt.color("color1", 0.2)
            if kind == "tiles":
                tex.tiles = tt.number("tiles", 1.0, positive=True)
                tex.grout = tt.number("grout", 0.05, nonnegative=True)
                if not tex.grout < 1:
                    raise tt.err("grout", "must be below 1 (a fraction of a tile)")
        tt.finish()
        return tex

    def _material_ref(self, t: Table) -> int:
        name = t.string("material")
        if name is None:
            if DEFAULT_MATERIAL_NAME not in self.material_index:
                self.material_index[DEFAULT_MATERIAL_NAME] = len(self.scene.materials)
                self.scene.materials.append(model.Material(kind="diffuse", name=DEFAULT_MATERIAL_NAME))
            return self.material_index[DEFAULT_MATERIAL_NAME]
        if name not in self.material_index:
            raise t.err("material", f"no material named '{name}' (defined: {', '.join(self.material_index) or 'none'})")
        return self.material_index[name]

    # -- shapes, emitters ----------------------------------------------------------------------
    def _shape(self, t: Table) -> None:
        kind = t.string("kind", choices=SHAPE_KINDS)
        if kind is None:
            raise t.err("kind", f"missing (one of {', '.join(SHAPE_KINDS)})")
        index = len(self.scene.shapes)
        s = model.Shape(kind=kind, name=t.string("name", f"{kind}_{index}"), source=f"{self.ctx.file}: {t.path}")
        m = transform_of(t, "transform")
        to_world = np.eye(4) if m is None else m
        s.flip_normals = t.boolean("flip_normals", False)
        s.caster, s.caster_multi = role_flags(t.boolean("caustic_caster_single"), t.boolean("caustic_caster_multi"))
        s.bouncer = t.boolean("caustic_bouncer")
        s.receiver = t.boolean("caustic_receiver")
        try:
            if kind in ("rectangle", "disk"):
                if abs(np.linalg.det(to_world[:3, :3])) == 0.0:
                    raise t.err("transform", "is singular (a flat shape needs an invertible transform for its normal)")
                s.to_world = to_world
            elif kind == "sphere":
                s.to_world, s.center, s.radius = tf.sphere_placement(to_world, t.vector("center", default=[0, 0, 0]), t.number("radius", 1.0))
            elif kind == "cylinder":
                s.to_world, s.p0, s.p1, s.radius = tf.cylinder_placement(
                    to_world, t.vector("p0", default=[0, 0, 0]), t.vector("p1", default=[0, 0, 1]), t.number("radius", 1.0)
                )
            else:
                fname = t.string("filename")
                if fname is None:
                    raise t.err("filename", "missing (a mesh needs a .obj, .ply or .glb file)")
                path = self.ctx.resolve(fname, f"{t.path}.filename: mesh file", None)
                s.face_normals = t.boolean("face_normals", False)
                s.flip_tex_coords = t.boolean("flip_tex_coords", path.suffix.lower() == ".obj")  # Mitsuba's defaults
                mesh = load_mesh(path, to_world=to_world, face_normals=s.face_normals, flip_tex_coords=s.flip_tex_coords, label=fname)
                if mesh.dropped_degenerate:
                    self.ctx.warnings.append(f"{self.ctx.file}: {t.path}: {fname}: dropped {mesh.dropped_degenerate} zero-area triangles")
                s.to_world, s.filename = to_world, str(path)
                s.vertices, s.faces, s.normals, s.uvs = mesh.vertices, mesh.faces, mesh.normals, mesh.uvs
        except ValueError as e:
            field_ = "radius" if "radius" in str(e) else ("p1" if "p0" in str(e) else "transform")
            raise t.err(field_, str(e)) from None
        except InputError as e:
            if str(e).startswith(str(self.ctx.file)):
                raise
            raise InputError(f"{self.ctx.file}: {t.path}.filename: {e}") from None
        s.material = self._material_ref(t)
        et = t.table("emitter")
        self.scene.shapes.append(s)
        if et is not None:
            kind_e = et.string("kind", "area", choices=("area",))
            e = model.Emitter(kind=kind_e, shape=index, name=et.string("name", f"area_{len(self.scene.emitters)}"))
            e.radiance = et.color("radiance", 1.0)
            e.caustic, e.caustic_multi = role_flags(et.boolean("caustic_emitter_single"), et.boolean("caustic_emitter_multi"))
            et.finish()
            s.emitter = len(self.scene.emitters)
            self.scene.emitters.append(e)
        t.finish()

    def _emitter(self, t: Table) -> None:
        kind = t.string("kind", choices=EMITTER_KINDS)
        if kind is None:
            raise t.err("kind", f"missing (one of {', '.join(EMITTER_KINDS)}; area lights are an emitter table on a shape)")
        e = model.Emitter(kind=kind, name=t.string("name", f"{kind}_{len(self.scene.emitters)}"))
        e.caustic, e.caustic_multi = role_flags(t.boolean("caustic_emitter_single"), t.boolean("caustic_emitter_multi"))
        if kind == "point":
            e.position = t.vector("position", default=[0, 0, 0])
            e.intensity = t.color("intensity", 1.0)
        elif kind in ("directional", "spot"):
            d = t.vector("direction", default=[0, 0, 1])
            n = float(np.linalg.norm(d))
            if not n > 0:
                raise t.err("direction", "has zero length")
            e.direction = d / n
            if kind == "spot":
                e.position = t.vector("position", default=[0, 0, 0])
                e.intensity = t.color("intensity", 1.0)
                e.cutoff_angle = t.number("cutoff_angle", 20.0, positive=True)
                e.beam_width = t.number("beam_width", 0.75 * e.cutoff_angle, nonnegative=True)
                if e.cutoff_angle > 180.0 or e.beam_width > e.cutoff_angle:
                    raise t.err("beam_width" if e.cutoff_angle <= 180.0 else "cutoff_angle",
                                f"needs 0 <= beam_width <= cutoff_angle <= 180 degrees (got {e.beam_width:g} and {e.cutoff_angle:g})")
            else:
                e.irradiance = t.color("irradiance", 1.0)
        elif kind == "envmap":
            self._envmap(t, e)
        else:
            e.radiance = t.color("radiance", 1.0)
        if kind in ENVIRONMENT_KINDS and e.caustic:
            raise t.err("caustic_emitter_multi" if t.has("caustic_emitter_multi") else "caustic_emitter_single",
                        f"an environment cannot be a caustic emitter ({ENV_NOT_CAUSTIC})")
        t.finish()
        self.scene.emitters.append(e)

    def _envmap(self, t: Table, e: model.Emitter) -> None:
        """Mitsuba 3's envmap: filename, scale (1), to_world (operations, a rotation)."""
        e.scale = t.number("scale", 1.0, nonnegative=True)
        m = transform_of(t, "to_world")
        if m is not None and rotation_problem(m):
            raise t.err("to_world", rotation_problem(m))
        e.to_world = np.eye(4) if m is None else m
        fname = t.string("filename")
        if fname is None:
            raise t.err("filename", "missing (the lat-long image of the environment)")
        load_envmap_file(self.ctx, e, fname, None, f"{t.sub('filename')}: envmap")

    def _resolve_target(self, t: Table, kind: str) -> str:
        target = t.string("target")
        if target is None or ":" not in target:
            raise t.err("target", f"expected 'shape:NAME', 'emitter:NAME' or 'normalmap:MATERIAL' (a name or an index), got {target!r}")
        cat, _, ref = target.partition(":")
        if cat == "shape":
            items = [s.name for s in self.scene.shapes]
        elif cat == "emitter":
            items = [e.name for e in self.scene.emitters]
        elif cat == "normalmap":
            items = [m.name for m in self.scene.materials]
        else:
            raise t.err("target", f"unknown target kind '{cat}' (shape, emitter, normalmap)")
        if ref.isdigit() and int(ref) < len(items):
            i = int(ref)
        elif ref in items:
            i = items.index(ref)
        else:
            raise t.err("target", f"no {cat if cat != 'normalmap' else 'material'} '{ref}' (known: {', '.join(items) or 'none'})")
        if (kind == "blur") != (cat == "normalmap"):
            raise t.err("target", f"a {kind} key needs a {'normalmap' if kind == 'blur' else 'shape or emitter'} target")
        if cat == "normalmap" and self.scene.materials[i].normalmap is None:
            raise t.err("target", f"material '{items[i]}' has no normal map to blur")
        return f"{cat}:{i}"

    def _animation(self, t: Table) -> None:
        kind = t.string("kind", choices=ANIMATION_KINDS)
        if kind is None:
            raise t.err("kind", f"missing (one of {', '.join(ANIMATION_KINDS)})")
        key = model.AnimationKey(target=self._resolve_target(t, kind), kind=kind)
        if kind == "rotate":
            axis = t.vector("axis")
            if axis is None or not np.linalg.norm(axis) > 0:
                raise t.err("axis", "a rotation needs a non-zero axis")
            key.axis = axis
            key.center = t.vector("center", default=[0, 0, 0])
            key.degrees_per_frame = t.number("degrees_per_frame", 0.0)
        elif kind == "translate":
            off = t.vector("offset_per_frame")
            if off is None:
                raise t.err("offset_per_frame", "missing")
            key.offset_per_frame = off
        else:
            key.blur_per_frame = t.number("blur_per_frame", 0.0, nonnegative=True)
            key.blur_start = t.number("blur_start", 0.0, nonnegative=True)
        t.finish()
        self.scene.animation.append(key)


def parse_toml_scene(ctx: LoadContext, params: dict | None = None) -> model.Scene:
    """Parses the TOML scene `ctx.file`; `params` ({name: value}) override its [params] defaults."""
    return _TomlLoader(ctx, params).run()
