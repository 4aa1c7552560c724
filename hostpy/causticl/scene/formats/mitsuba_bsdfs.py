"""Mitsuba XML scene files: the BSDF plugins and what they nest (textures, normal maps, bump
maps, twosided), a part of the plugin builders of causticl.scene.formats.mitsuba_plugins, whose
SceneBuilder takes these methods from MaterialBuilder.

Plugin defaults are Mitsuba's. Anything a builder does not understand is an InputError naming
the element, property and line.
"""

from __future__ import annotations

import numpy as np

from causticl.imageio import LINEAR_IMAGE_SUFFIXES
from causticl.scene import ior as ior_tables
from causticl.scene import model
from causticl.scene import transform as tf
from causticl.scene.checks import bumpmap_problem, gray_texture, roughplastic_problem
from causticl.scene.formats.mitsuba_tree import Node, Props

class MaterialBuilder:
    """The BSDF builders of SceneBuilder: they read its doc, ctx and scene, and share BSDFs that
    several shapes reference (by element) and one default diffuse material."""

    doc: object
    ctx: object
    scene: model.Scene

    def _init_materials(self) -> None:
        self.material_of_node: dict[int, int] = {}
        self.default_material: dict[bool, int] = {}  # by whether the shape emits
        self.material_stack: list[Node] = []  # BSDFs being converted, to catch circular refs

    def _default_material(self, emitting: bool = False) -> int:
        """Mitsuba's default BSDF: diffuse 0.5, but black on a shape that emits (shape.cpp), so
        a light without a BSDF reflects nothing."""
        if emitting not in self.default_material:
            self.default_material[emitting] = len(self.scene.materials)
            mat = model.Material(kind="diffuse", name="default_emitter" if emitting else "default")
            if emitting:
                mat.reflectance = model.Texture(kind="constant", value=np.zeros(3))
            self.scene.materials.append(mat)
        return self.default_material[emitting]

    def _material_index(self, node: Node, shape_name: str) -> int:
        key = id(node)
        if key not in self.material_of_node:
            mat = self._material(node)
            mat.name = node.attrs.get("id") or f"{shape_name}.bsdf"
            self.material_of_node[key] = len(self.scene.materials)
            self.scene.materials.append(mat)
        return self.material_of_node[key]

    def _material(self, node: Node) -> model.Material:
        if any(node is n for n in self.material_stack):
            raise self.ctx.error(node.line, f"{node.desc()} contains itself (a circular <ref>)")
        self.material_stack.append(node)
        try:
            return self._material_of(node)
        finally:
            self.material_stack.pop()

    def _material_of(self, node: Node) -> model.Material:
        self.doc.check_attrs(node, {"type", "id"})
        kind = node.attrs.get("type")
        p = Props(self.doc, node)
        if kind == "twosided":
            inner = p.children("bsdf")
            if len(inner) != 1:
                raise self.ctx.error(node.line, f"<bsdf type='twosided'> with {len(inner)} nested BSDFs: only one (the same on both sides) is supported")
            mat = self._material(inner[0][0])
            self._twosided_transmission(p, node, mat)
            if mat.bumpmap is not None:
                mat.bumpmap.inside_twosided = True
            mat.twosided = True
        elif kind == "normalmap":
            inner = p.one_child("bsdf", required=True)
            mat = self._material(inner[0])
            if mat.normalmap is not None:
                raise self.ctx.error(node.line, "nested normal maps are not supported")
            if mat.bumpmap is not None:
                raise self.ctx.error(node.line, "<bsdf type='normalmap'> around a bump map: one tilt of the shading frame per material is supported")
            mat.normalmap = self._normalmap(p, node)
        elif kind == "bumpmap":
            mat = self._bumpmap(p, node)
        elif kind == "diffuse":
            mat = model.Material(kind="diffuse")
            mat.reflectance = self._texture_prop(p, "reflectance", 0.5)
        elif kind in ("conductor", "roughconductor"):
            mat = model.Material(kind=kind)
            name = p.string("material")
            if name is not None and (p.has("eta") or p.has("k")):
                raise self.ctx.error(p.line_of("material"), f"{node.desc()}: give either material or eta/k, not both")
            if p.has("eta") or p.has("k"):
                mat.eta = p.color("eta", 0.0)
                mat.k = p.color("k", 1.0)
            else:
                try:
                    mat.eta, mat.k = ior_tables.conductor_ior(name if name is not None else ior_tables.DEFAULT_CONDUCTOR)
                except ValueError as e:
                    raise self.ctx.error(p.line_of("material"), f"{p.where('material')}: {e}") from None
            mat.specular_reflectance = p.color("specular_reflectance", 1.0)
        elif kind in ("dielectric", "roughdielectric", "thindielectric"):
            mat = model.Material(kind=kind)
            self._iors(p, mat, ior_tables.DEFAULT_INT_IOR)
            mat.specular_reflectance = p.color("specular_reflectance", 1.0)
            mat.specular_transmittance = p.color("specular_transmittance", 1.0)
        elif kind in ("plastic", "roughplastic"):
            mat = model.Material(kind=kind)
            self._iors(p, mat, ior_tables.DEFAULT_PLASTIC_INT_IOR)
            mat.reflectance = self._texture_prop(p, "diffuse_reflectance", 0.5)
            mat.specular_reflectance = p.color("specular_reflectance", 1.0)
            mat.nonlinear = p.bool("nonlinear", False)
        else:
            raise self.ctx.error(node.line, f"<bsdf type='{kind}'> is not supported (diffuse, conductor, roughconductor, dielectric, roughdielectric, plastic, roughplastic, thindielectric, twosided, normalmap, bumpmap)")
        if kind in ("roughconductor", "roughdielectric", "roughplastic"):
            self._roughness(p, node, mat)
        problem = roughplastic_problem(mat) if kind == "roughplastic" else None
        if problem:
            raise self.ctx.error(p.line_of(problem[0]), f"{node.desc()}: {problem[1]}")
        problem = bumpmap_problem(mat) if kind == "bumpmap" else None
        if problem:
            raise self.ctx.error(node.line, f"{node.desc()}: the nested BSDF {problem[1]}")
        p.finish()
        return mat

    def _bumpmap(self, p: Props, node: Node) -> model.Material:
        """Mitsuba 3's bumpmap: one nested BSDF and one nested texture, whatever their names
        (Mitsuba's own errors for none or two of either), `scale` and its two options."""
        found = {tag: p.objects(tag) for tag in ("bsdf", "texture")}
        for tag, what in (("bsdf", "BSDF"), ("texture", "texture (the height map)")):
            if len(found[tag]) != 1:
                line = found[tag][1][1] if len(found[tag]) > 1 else node.line
                raise self.ctx.error(line, f"{node.desc()} needs exactly one nested {what}, found {len(found[tag])}")
        (inner, _), (tnode, tline) = found["bsdf"][0], found["texture"][0]
        mat = self._material(inner)
        if mat.bumpmap is not None:
            raise self.ctx.error(node.line, f"{node.desc()} around another bump map: nested bump maps are not supported")
        if mat.normalmap is not None:
            raise self.ctx.error(node.line, f"{node.desc()} around a normal map: one tilt of the shading frame per material is supported")
        if tnode.attrs.get("type") != "bitmap":
            raise self.ctx.error(tline, f"{tnode.desc()} inside {node.desc()}: the height map must be a bitmap (Mitsuba 3 has the uv gradient of bitmaps only)")
        height = self._texture(tnode, tline)
        scale = p.float("scale", 1.0)  # a finite number (Props refuses inf and NaN)
        flip, shadowing = p.bool("flip_invalid_normals", True), p.bool("use_shadowing_function", True)
        if height.kind == "bitmap":  # else its file is missing and gray stands in: a flat height, no tilt
            mat.bumpmap = model.BumpMap(texture=height, scale=scale, flip_invalid_normals=flip, use_shadowing_function=shadowing,
                                        source=self.ctx.where(node.line))
        return mat

    def _twosided_transmission(self, p: Props, node: Node, mat: model.Material) -> None:
        """Mitsuba 3 nests only BSDFs without transmission unless allow_transmission; a thin pane
        is the same from both sides, a dielectric entered from outside on both has no inside."""
        if not p.bool("allow_transmission", False) and mat.has_transmittance:
            raise self.ctx.error(node.line, f"<bsdf type='twosided'> around {mat.kind}: only BSDFs without transmission can be nested (Mitsuba 3's rule; allow_transmission overrides it)")
        if mat.is_dielectric:
            raise self.ctx.error(p.line_of("allow_transmission"), f"{p.where('allow_transmission')}: a twosided {mat.kind} is not supported (a thindielectric is; a dielectric is two-sided by nature)")

    def _iors(self, p: Props, mat: model.Material, default_int: str) -> None:
        for attr, default in (("int_ior", default_int), ("ext_ior", ior_tables.DEFAULT_EXT_IOR)):
            raw, line = p.raw_number_or_string(attr)
            try:
                setattr(mat, attr, ior_tables.dielectric_ior(default if raw is None else raw))
            except ValueError as e:
                raise self.ctx.error(line, f"{p.where(attr)}: {e}") from None

    def _roughness(self, p: Props, node: Node, mat: model.Material) -> None:
        if p.has("alpha") and (p.has("alpha_u") or p.has("alpha_v")):
            raise self.ctx.error(p.line_of("alpha"), f"{node.desc()}: give either alpha or alpha_u/alpha_v")
        for name in ("alpha", "alpha_u", "alpha_v"):
            if p.plugin(name) is not None:
                raise self.ctx.error(p.line_of(name), f"{p.where(name)}: a roughness texture is not supported")
        if p.has("alpha_u") != p.has("alpha_v"):
            raise self.ctx.error(p.line_of("alpha_u" if p.has("alpha_u") else "alpha_v"), f"{node.desc()}: give both alpha_u and alpha_v")
        if p.has("alpha_u"):
            mat.alpha_u, mat.alpha_v = p.float("alpha_u"), p.float("alpha_v")
        else:
            mat.alpha_u = mat.alpha_v = p.float("alpha", 0.1)
        for name, v in (("alpha", mat.alpha_u), ("alpha_v", mat.alpha_v)):
            if not v > 0:
                raise self.ctx.error(p.line_of(name), f"{node.desc()}: roughness {v} must be positive")
        dist = p.string("distribution", "beckmann").strip().lower()
        if dist not in ("beckmann", "ggx"):
            raise self.ctx.error(p.line_of("distribution"), f"{p.where('distribution')}: '{dist}' must be beckmann or ggx")
        mat.distribution = dist
        mat.sample_visible = p.bool("sample_visible", True)

    def _normalmap(self, p: Props, node: Node) -> model.NormalMap:
        fname = p.string("filename")
        line = p.line_of("filename")
        tex = p.plugin("normalmap")
        if (fname is None) == (tex is None):
            raise self.ctx.error(node.line, "<bsdf type='normalmap'> needs exactly one of <string name='filename'> and <texture name='normalmap'>")
        if tex is not None:
            tnode = tex.node
            self.doc.check_attrs(tnode, {"type", "id", "name"})
            if tnode.attrs.get("type") != "bitmap":
                raise self.ctx.error(tex.line, f"{tnode.desc()}: a normal map must be a bitmap")
            tp = Props(self.doc, tnode)
            fname = tp.string("filename")
            line = tp.line_of("filename")
            if fname is None:
                raise self.ctx.error(tnode.line, f"{tnode.desc()} needs a filename")
            if tp.string("filter_type", "bilinear") != "bilinear":
                raise self.ctx.error(tp.line_of("filter_type"), "normal maps are interpolated bilinearly only")
            if tp.string("wrap_mode", "repeat") != "repeat":
                raise self.ctx.error(tp.line_of("wrap_mode"), "normal maps support wrap_mode repeat only")
            tp.ignore("raw", "format")
            tp.finish()
        path = self.ctx.image_file(fname, "normal map", line)
        tiles = p.float("tiles", 1.0)
        if not tiles > 0:
            raise self.ctx.error(p.line_of("tiles"), f"{p.where('tiles')}: {tiles} must be positive")
        return model.NormalMap(filename=str(path), tiles=tiles, use_slopes=p.bool("use_slopes", True))

    def _texture_prop(self, p: Props, name: str, default) -> model.Texture:
        plug = p.plugin(name)
        if plug is None:
            return model.Texture(kind="constant", value=p.color(name, default))
        return self._texture(plug.node, plug.line)

    def _texture(self, node: Node, line: int) -> model.Texture:
        self.doc.check_attrs(node, {"type", "id", "name"})
        kind = node.attrs.get("type")
        p = Props(self.doc, node)
        tex = model.Texture()
        m = p.transform("to_uv")
        if m is not None:
            tex.uv_transform = tf.uv_transform_from_4x4(m)
        if kind == "bitmap":
            fname = p.string("filename")
            if fname is None:
                raise self.ctx.error(node.line, f"{node.desc()} needs a filename")
            path = self.ctx.texture_file(fname, "texture", p.line_of("filename"))
            filt = p.string("filter_type", "bilinear").strip().lower()
            if filt not in ("bilinear", "nearest"):
                raise self.ctx.error(p.line_of("filter_type"), f"{p.where('filter_type')}: '{filt}' must be bilinear or nearest")
            wrap = p.string("wrap_mode", "repeat").strip().lower()
            if wrap != "repeat":
                raise self.ctx.error(p.line_of("wrap_mode"), f"{p.where('wrap_mode')}: only repeat is supported")
            raw = p.bool("raw", False)
            p.ignore("format")
            p.finish()
            if path is None:
                return gray_texture()
            tex.kind, tex.filename, tex.filter = "bitmap", str(path), filt
            tex.raw = raw or path.suffix.lower() in LINEAR_IMAGE_SUFFIXES
        elif kind == "checkerboard":
            tex.kind = "checker"
            tex.color0 = p.color("color0", 0.4)
            tex.color1 = p.color("color1", 0.2)
            p.finish()
        else:
            raise self.ctx.error(line, f"{node.desc()}: texture type '{kind}' is not supported (bitmap, checkerboard)")
        return tex
