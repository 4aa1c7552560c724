"""Mitsuba XML scene files, last stage: the plugin builders, each turning one plugin element
(integrator, sensor with its film and sampler, shape; emitters in mitsuba_emitters.py, BSDFs with
their textures, normal and bump maps in mitsuba_bsdfs.py) into the parts of a Scene.

Plugin defaults are Mitsuba's. Anything a builder does not understand is an InputError naming
the element, property and line; nothing that would change the image is skipped silently.
Properties that cannot change the image (output pixel formats, samples per pass, shutter times)
are read and dropped.
"""

from __future__ import annotations

import math

import numpy as np

from causticl.errors import InputError
from causticl.scene import model
from causticl.scene import transform as tf
from causticl.scene.checks import caster_refusal, check_crop, check_film, role_flags
from causticl.scene.formats.mitsuba_bsdfs import MaterialBuilder
from causticl.scene.formats.mitsuba_emitters import EmitterBuilder
from causticl.scene.formats.mitsuba_instances import ROLE_PROPS, InstanceCopy, Instancing
from causticl.scene.formats.mitsuba_tree import Node, Props, XmlDocument, float_of
from causticl.scene.meshes import cube_mesh, load_mesh

# Mitsuba's max_depth = -1 means unbounded (paths end by Russian roulette). The kernels need a
# bound for their loop: 64 bounces, where roulette has ended all but a vanishing fraction of paths.
UNBOUNDED_DEPTH = 64
# Mitsuba's default camera: a 50 mm lens on 36 x 24 mm film, fov measured on the diagonal.
DEFAULT_FOCAL_LENGTH_MM = 50.0
FILM_DIAGONAL_MM = math.hypot(36.0, 24.0)
# Defaults of the SMS integrators of the reference implementation (Zeltner, Georgiev and Jakob,
# "Specular Manifold Sampling for Rendering High-Frequency Caustics and Glints", 2020).
SMS_DEFAULTS = dict(max_iterations=20, solver_threshold=1e-5, uniqueness_threshold=1e-4, max_trials=-1)
SMS_MS_DEFAULT_BOUNCES = 2
SAMPLER_TYPES = ("independent", "stratified", "multijitter", "orthogonal", "ldsampler")


class SceneBuilder(EmitterBuilder, MaterialBuilder):
    """Builds the Scene from the plugin elements the document hands it, sharing BSDFs that
    several shapes reference (by element) and one default diffuse material (the emitter and BSDF
    builders are EmitterBuilder's and MaterialBuilder's)."""

    def __init__(self, doc: XmlDocument, scene: model.Scene):
        self.doc = doc
        self.ctx = doc.ctx
        self.scene = scene
        self._init_materials()
        self.instancing = Instancing(doc, self.shape)

    # -- integrator ----------------------------------------------------------------------------
    def integrator(self, node: Node) -> None:
        self.doc.check_attrs(node, {"type", "id"})
        kind = node.attrs.get("type")
        p = Props(self.doc, node)
        r, sms = self.scene.render, self.scene.sms
        if kind not in ("path", "path_sms_ss", "path_sms_ms"):
            raise self.ctx.error(node.line, f"<integrator type='{kind}'> is not supported (causticl reads path, path_sms_ss, path_sms_ms)")
        max_depth = p.int("max_depth", -1)
        if max_depth == 0 or max_depth < -1:
            raise self.ctx.error(p.line_of("max_depth"), f"{p.where('max_depth')}: {max_depth} must be -1 (unbounded) or positive")
        r.max_depth = UNBOUNDED_DEPTH if max_depth == -1 else max_depth
        r.rr_depth = p.int("rr_depth", 5)
        if r.rr_depth < 1:
            raise self.ctx.error(p.line_of("rr_depth"), f"{p.where('rr_depth')}: must be at least 1")
        r.hide_emitters = p.bool("hide_emitters", False)
        timeout = p.float("timeout", -1.0)
        if timeout > 0:
            r.time = timeout
        p.ignore("samples_per_pass")
        if kind == "path":
            r.method = "pt"
            p.finish()
            return

        biased = p.bool("biased", False)
        mnee = p.bool("mnee_init", False)
        sms.twostage = p.bool("twostage", False)
        sms.constraint = "halfvector" if p.bool("halfvector_constraints", False) else "angle"
        sms.biased_mnee = p.bool("biased_mnee", False)
        for name in ("max_iterations",):
            v = p.int(name, SMS_DEFAULTS[name])
            if v < 1:
                raise self.ctx.error(p.line_of(name), f"{p.where(name)}: {v} must be at least 1")
            setattr(sms, name, v)
        for name in ("solver_threshold", "uniqueness_threshold"):
            v = p.float(name, SMS_DEFAULTS[name])
            if not v > 0:
                raise self.ctx.error(p.line_of(name), f"{p.where(name)}: {v} must be positive")
            setattr(sms, name, v)
        explicit_trials = p.has("max_trials")
        max_trials = p.int("max_trials", SMS_DEFAULTS["max_trials"])
        if max_trials == 0 or max_trials < -1:
            raise self.ctx.error(p.line_of("max_trials"), f"{p.where('max_trials')}: {max_trials} must be -1 or positive")
        step_scale = p.float("step_scale", 1.0)
        if step_scale != 1.0:
            raise self.ctx.error(p.line_of("step_scale"), f"{p.where('step_scale')}: only 1 is supported (other values are for visualisations)")
        if p.bool("disable_reflected_emitters", False):
            raise self.ctx.error(p.line_of("disable_reflected_emitters"), f"{p.where('disable_reflected_emitters')}: true is not supported")
        if kind == "path_sms_ms":
            bounces = p.int("bounces", SMS_MS_DEFAULT_BOUNCES)
            if bounces < 1:
                raise self.ctx.error(p.line_of("bounces"), f"{p.where('bounces')}: {bounces} must be at least 1")
            sms.max_chain = bounces
        else:
            sms.max_chain = 1

        r.method = "mnee" if mnee else ("sms" if biased else "sms-unbiased")
        if biased or mnee:
            if max_trials > 0:
                sms.trials = max_trials
            else:
                self.ctx.warnings.append(
                    f"{self.ctx.where(node.line)}: biased SMS with max_trials=-1 runs zero trials in the reference "
                    f"(black caustics); using sms.trials={sms.trials}"
                )
        elif max_trials > 0:
            sms.max_trials = max_trials
        elif explicit_trials:
            self.ctx.warnings.append(
                f"{self.ctx.where(p.line_of('max_trials'))}: max_trials=-1 (uncapped) is capped at sms.max_trials={sms.max_trials}"
            )
        p.finish()

    # -- sensor, film, sampler -----------------------------------------------------------------
    def sensor(self, node: Node) -> None:
        self.doc.check_attrs(node, {"type", "id"})
        if node.attrs.get("type") != "perspective":
            raise self.ctx.error(node.line, f"<sensor type='{node.attrs.get('type')}'> is not supported (only perspective)")
        p = Props(self.doc, node)
        cam = self.scene.camera
        if p.has("fov") and p.has("focal_length"):
            raise self.ctx.error(p.line_of("focal_length"), "<sensor>: give either fov or focal_length, not both")
        if p.has("fov"):
            cam.fov = p.float("fov")
            if not 0 < cam.fov < 180:
                raise self.ctx.error(p.line_of("fov"), f"{p.where('fov')}: {cam.fov} must be between 0 and 180 degrees")
            axis = p.string("fov_axis", "x").strip().lower()
            if axis not in ("x", "y", "smaller", "larger", "diagonal"):
                raise self.ctx.error(p.line_of("fov_axis"), f"{p.where('fov_axis')}: '{axis}' must be x, y, smaller, larger or diagonal")
            cam.fov_axis = axis
        else:
            text = p.string("focal_length", f"{DEFAULT_FOCAL_LENGTH_MM:g}mm").strip()
            text = text[:-2] if text.endswith("mm") else text
            f = float_of(self.ctx, text, p.line_of("focal_length"), p.where("focal_length"))
            if f <= 0:
                raise self.ctx.error(p.line_of("focal_length"), f"{p.where('focal_length')}: must be positive")
            cam.fov = math.degrees(2.0 * math.atan(FILM_DIAGONAL_MM / (2.0 * f)))
            cam.fov_axis = "diagonal"
            if p.has("fov_axis"):
                raise self.ctx.error(p.line_of("fov_axis"), "<sensor>: fov_axis applies to fov, not to focal_length")
        cam.near_clip = p.float("near_clip", 1e-2)
        cam.far_clip = p.float("far_clip", 1e4)
        if not 0 < cam.near_clip < cam.far_clip:
            raise self.ctx.error(p.line_of("near_clip"), f"<sensor>: need 0 < near_clip < far_clip, got {cam.near_clip}, {cam.far_clip}")
        m = p.transform("to_world")
        if m is not None:
            if not tf.is_affine(m) or abs(np.linalg.det(m[:3, :3])) == 0.0:
                raise self.ctx.error(p.line_of("to_world"), "<sensor> to_world must be an invertible affine transform")
            cam.to_world = m
        for name in ("principal_point_offset_x", "principal_point_offset_y"):
            if p.float(name, 0.0) != 0.0:
                raise self.ctx.error(p.line_of(name), f"{p.where(name)}: an off-centre principal point is not supported")
        p.ignore("shutter_open", "shutter_close")
        film = p.one_child("film")
        if film is not None:
            self._film(film[0])
        sampler = p.one_child("sampler")
        if sampler is not None:
            self._sampler(sampler[0])
        p.finish()

    def _film(self, node: Node) -> None:
        self.doc.check_attrs(node, {"type", "id"})
        if node.attrs.get("type") != "hdrfilm":
            raise self.ctx.error(node.line, f"<film type='{node.attrs.get('type')}'> is not supported (only hdrfilm)")
        p = Props(self.doc, node)
        cam = self.scene.camera
        cam.width, cam.height = p.int("width", 768), p.int("height", 576)
        check_film(self.ctx.where(p.line_of("width")), cam.width, 1, "<film>")
        check_film(self.ctx.where(p.line_of("height")), 1, cam.height, "<film>")
        ox, oy = p.int("crop_offset_x", 0), p.int("crop_offset_y", 0)
        cw, ch = p.int("crop_width", cam.width), p.int("crop_height", cam.height)
        cam.crop_offset, cam.crop_size = (ox, oy), (cw, ch)
        check_crop(self.ctx.where(p.line_of("crop_width")), cam)
        if p.bool("sample_border", False):
            raise self.ctx.error(p.line_of("sample_border"), f"{p.where('sample_border')}: true is not supported")
        p.ignore("pixel_format", "component_format", "file_format", "compensate")
        rf = p.one_child("rfilter")
        cam.rfilter, cam.filter_stddev = "gaussian", 0.5
        if rf is not None:
            rnode = rf[0]
            self.doc.check_attrs(rnode, {"type", "id"})
            rp = Props(self.doc, rnode)
            kind = rnode.attrs.get("type")
            if kind == "gaussian":
                cam.rfilter = "gaussian"
                cam.filter_stddev = rp.float("stddev", 0.5)
                if not cam.filter_stddev > 0:
                    raise self.ctx.error(rp.line_of("stddev"), f"{rp.where('stddev')}: must be positive")
            elif kind == "box":
                cam.rfilter = "box"
            else:
                raise self.ctx.error(rnode.line, f"<rfilter type='{kind}'> is not supported (box or gaussian)")
            rp.finish()
        p.finish()

    def _sampler(self, node: Node) -> None:
        self.doc.check_attrs(node, {"type", "id"})
        kind = node.attrs.get("type")
        if kind not in SAMPLER_TYPES:
            raise self.ctx.error(node.line, f"<sampler type='{kind}'> is not supported")
        p = Props(self.doc, node)
        spp = p.int("sample_count", 4)
        if spp < 1:
            raise self.ctx.error(p.line_of("sample_count"), f"{p.where('sample_count')}: {spp} must be at least 1")
        self.scene.render.spp = spp
        seed = p.int("seed", 0)
        if seed < 0:
            raise self.ctx.error(p.line_of("seed"), f"{p.where('seed')}: must be non-negative")
        self.scene.render.seed = seed
        if kind != "independent":
            p.ignore("jitter", "strength")
            self.scene.render.sampler = "low-discrepancy"
            self.ctx.warnings.append(
                f"{self.ctx.where(node.line)}: <sampler type='{kind}'>: causticl places film samples by its own low-discrepancy sequence and draws the other dimensions independently (same image, different noise)"
            )
        p.finish()

    # -- shapes --------------------------------------------------------------------------------
    def shape(self, node: Node, copy: InstanceCopy | None = None) -> None:
        """A shape element; with `copy`, a shapegroup member as one instance places it (its
        to_world composed with the instance's, its name and roles the copy's)."""
        self.doc.check_attrs(node, {"type", "id"})
        kind = node.attrs.get("type")
        if kind in ("shapegroup", "instance") and copy is None:
            (self.instancing.group if kind == "shapegroup" else self.instancing.instance)(node)
            return
        index = len(self.scene.shapes)
        name = copy.name if copy else node.attrs.get("id") or f"{kind}_{index}"
        desc = copy.desc(node) if copy else node.desc()
        p = Props(self.doc, node)
        m = p.transform("to_world")
        to_world = np.eye(4) if m is None else m
        where_tw = p.line_of("to_world")
        if copy is not None:
            to_world, where_tw = copy.to_world @ to_world, copy.line
        if not np.isfinite(to_world).all():
            raise self.ctx.error(where_tw, f"{desc} to_world has a value that is not finite (a scale, rotation or translation of inf or NaN)")
        if not tf.is_affine(to_world):
            raise self.ctx.error(where_tw, f"{desc} to_world must be affine (last row 0 0 0 1)")
        shape = model.Shape(kind=kind, name=name, source=self.ctx.where(copy.line if copy else node.line))
        shape.flip_normals = p.bool("flip_normals", False)
        roles = {n: p.bool(n) for n in ROLE_PROPS}
        roles.update(copy.roles if copy else {})
        shape.caster, shape.caster_multi = role_flags(roles["caustic_caster_single"], roles["caustic_caster_multi"])
        shape.bouncer, shape.receiver = roles["caustic_bouncer"], roles["caustic_receiver"]
        self._geometry(shape, p, node, to_world, (where_tw, desc))

        bsdf = p.one_child("bsdf")
        emitter = p.one_child("emitter")
        material_name = copy.material_name if copy else name
        shape.material = self._material_index(bsdf[0], material_name) if bsdf else self._default_material(emitting=emitter is not None)
        mat = self.scene.materials[shape.material]
        if mat.bumpmap is not None:
            for tag in ("caustic_caster_single", "caustic_caster_multi", "caustic_bouncer"):
                if roles[tag]:
                    line = copy.line if copy and tag in copy.roles else p.line_of(tag)
                    raise self.ctx.error(line, f"{desc} is tagged {tag}, but its material is {caster_refusal(mat)}")
        self.scene.shapes.append(shape)
        if emitter is not None:
            enode = emitter[0]
            if enode.attrs.get("type") != "area":
                raise self.ctx.error(emitter[1], f"<emitter type='{enode.attrs.get('type')}'> inside a shape: only area emitters attach to shapes")
            shape.emitter = self.emitter(enode, shape_index=index)
        p.finish()

    def _geometry(self, shape: model.Shape, p: Props, node: Node, to_world: np.ndarray, at: tuple[int, str]) -> None:
        """The shape's own parameters placed by `to_world`; `at` is the line and description that
        errors about the placement name (an instance's, for the copy of a shapegroup member)."""
        where_tw, desc = at
        kind = shape.kind
        if kind in ("rectangle", "disk"):
            if abs(np.linalg.det(to_world[:3, :3])) == 0.0:
                raise self.ctx.error(where_tw, f"{desc} to_world is singular (a flat shape needs an invertible transform for its normal)")
            shape.to_world = to_world
        elif kind == "sphere":
            center = p.vec3("center", (0.0, 0.0, 0.0))
            radius = p.float("radius", 1.0)
            try:
                shape.to_world, shape.center, shape.radius = tf.sphere_placement(to_world, center, radius)
            except ValueError as e:
                line = p.line_of("radius") if "radius" in str(e) else where_tw
                raise self.ctx.error(line, f"{desc}{' property radius' if 'radius' in str(e) else ''}: {e}") from None
        elif kind == "cylinder":
            p0 = p.vec3("p0", (0.0, 0.0, 0.0))
            p1 = p.vec3("p1", (0.0, 0.0, 1.0))
            radius = p.float("radius", 1.0)
            try:
                shape.to_world, shape.p0, shape.p1, shape.radius = tf.cylinder_placement(to_world, p0, p1, radius)
            except ValueError as e:
                line = p.line_of("radius") if "radius" in str(e) else (p.line_of("p1") if "p0" in str(e) else where_tw)
                raise self.ctx.error(line, f"{desc}{' property radius' if 'radius' in str(e) else ''}: {e}") from None
        elif kind in ("obj", "ply", "cube"):
            self._mesh(shape, p, node, to_world, at)
        else:
            raise self.ctx.error(node.line, f"<shape type='{kind}'> is not supported (rectangle, disk, sphere, cylinder, cube, obj, ply, shapegroup, instance)")

    def _mesh(self, shape: model.Shape, p: Props, node: Node, to_world: np.ndarray, at: tuple[int, str]) -> None:
        """A mesh file, or Mitsuba's cube, which is a mesh built in memory: both become a
        shape of kind mesh, so every kernel path that takes a mesh takes them."""
        where_tw, desc = at
        if node.attrs.get("type") == "cube":
            line = where_tw
            try:
                mesh = cube_mesh(to_world, label=desc)
            except InputError as e:
                raise self.ctx.error(line, str(e)) from None
            label, filename = desc, None
        else:
            fname = p.string("filename")
            if fname is None:
                raise self.ctx.error(node.line, f"{desc} needs a filename")
            line = p.line_of("filename")
            path = self.ctx.resolve(fname, "mesh file", line)
            shape.face_normals = p.bool("face_normals", False)
            shape.flip_tex_coords = p.bool("flip_tex_coords", node.attrs.get("type") == "obj")  # Mitsuba's defaults
            try:
                mesh = load_mesh(path, to_world=to_world, face_normals=shape.face_normals,
                                 flip_tex_coords=shape.flip_tex_coords, label=fname)
            except InputError as e:
                raise self.ctx.error(line, str(e)) from None
            label, filename = fname, str(path)
        if mesh.dropped_degenerate:
            self.ctx.warnings.append(f"{self.ctx.where(line)}: {label}: dropped {mesh.dropped_degenerate} zero-area triangles")
        shape.kind = "mesh"
        shape.to_world = to_world
        shape.vertices, shape.faces, shape.normals, shape.uvs = mesh.vertices, mesh.faces, mesh.normals, mesh.uvs
        shape.filename = filename

