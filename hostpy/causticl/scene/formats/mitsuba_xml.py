"""Mitsuba 3 (and SMS-fork Mitsuba 2) XML scene importer.

Parsing goes through defusedxml's SAX reader with DTDs, entities and external references
forbidden (a scene file must not be able to expand into gigabytes or read other files), and every
element keeps its line number so that messages point at the file and line.

Semantics follow Mitsuba: `<default>` parameters and `$name` substitution in attribute values,
transforms composed with each later operation left-multiplying, plugin defaults as Mitsuba's.
Anything this importer does not understand is an InputError naming the element, property and
line; nothing that would change the image is skipped silently. Properties that cannot change the
image (output pixel formats, samples per pass, shutter times) are read and dropped.
"""

from __future__ import annotations

import math
import re
import xml.sax
from dataclasses import dataclass, field

import numpy as np

from causticl.errors import InputError
from causticl.scene import ior as ior_tables
from causticl.scene import model
from causticl.scene import transform as tf
from causticl.scene.loader import LoadContext, check_crop, check_film, gray_texture, role_flags
from causticl.scene.meshes import load_mesh

_PARAM_REF = re.compile(r"\$([A-Za-z_][A-Za-z0-9_]*)")
_SPLIT = re.compile(r"[,\s]+")

PROPERTY_TAGS = {"float", "integer", "boolean", "string", "rgb", "spectrum", "point", "vector", "transform"}
PLUGIN_TAGS = {"bsdf", "texture", "emitter", "shape", "sensor", "film", "sampler", "rfilter", "integrator"}
UNSUPPORTED_TAGS = {"medium", "phase", "volume", "include", "alias", "path", "null"}

# Mitsuba's max_depth = -1 means unbounded (paths end by Russian roulette). The kernels need a
# bound for their loop: 64 bounces, where roulette has ended all but a vanishing fraction of paths.
UNBOUNDED_DEPTH = 64
# Mitsuba's default camera: a 50 mm lens on 36 x 24 mm film, fov measured on the diagonal.
DEFAULT_FOCAL_LENGTH_MM = 50.0
FILM_DIAGONAL_MM = math.hypot(36.0, 24.0)
# Reference defaults of the SMS integrators (SMSConfig, manifold.h / path_sms_*.cpp).
SMS_DEFAULTS = dict(max_iterations=20, solver_threshold=1e-5, uniqueness_threshold=1e-4, max_trials=-1)
SMS_MS_DEFAULT_BOUNCES = 2
LINEAR_IMAGE_SUFFIXES = (".exr", ".hdr", ".pfm")
# Rotation axes further than this from unit length get a warning (see _transform_op).
UNIT_AXIS_TOLERANCE = 1e-6
SAMPLER_TYPES = ("independent", "stratified", "multijitter", "orthogonal", "ldsampler")


@dataclass
class _Node:
    tag: str
    attrs: dict[str, str]
    line: int
    children: list["_Node"] = field(default_factory=list)

    def desc(self) -> str:
        t = self.attrs.get("type")
        n = self.attrs.get("name")
        s = f"<{self.tag}"
        if t:
            s += f" type='{t}'"
        if n:
            s += f" name='{n}'"
        return s + ">"


class _Handler(xml.sax.ContentHandler):
    def __init__(self, ctx: LoadContext):
        super().__init__()
        self.ctx = ctx
        self.locator = None
        self.stack: list[_Node] = []
        self.root: _Node | None = None

    def setDocumentLocator(self, locator):
        self.locator = locator

    def line(self) -> int:
        return self.locator.getLineNumber() if self.locator else 0

    def startElement(self, name, attrs):
        node = _Node(name, {k: attrs[k] for k in attrs.getNames()}, self.line())
        if self.stack:
            self.stack[-1].children.append(node)
        elif self.root is None:
            self.root = node
        self.stack.append(node)

    def endElement(self, name):
        self.stack.pop()

    def characters(self, content):
        if content.strip():
            raise self.ctx.error(self.line(), f"unexpected text '{content.strip()[:40]}' (Mitsuba XML holds values in attributes)")


def _parse_tree(ctx: LoadContext) -> _Node:
    import defusedxml
    import defusedxml.sax

    try:
        data = ctx.file.read_bytes()
    except OSError as e:
        raise ctx.error(None, f"cannot read scene file: {e.strerror or e}") from None
    handler = _Handler(ctx)
    try:
        defusedxml.sax.parseString(data, handler, forbid_dtd=True, forbid_entities=True, forbid_external=True)
    except xml.sax.SAXParseException as e:
        raise InputError(f"{ctx.file}:{e.getLineNumber()}:{e.getColumnNumber()}: XML syntax error: {e.getMessage()}") from None
    except defusedxml.DTDForbidden:
        raise ctx.error(handler.line(), "refused: the file declares a DTD (entity expansion and external entities are not allowed)") from None
    except defusedxml.EntitiesForbidden as e:
        raise ctx.error(handler.line(), f"refused: the file declares the entity '{e.name}' (entity expansion is not allowed)") from None
    except defusedxml.ExternalReferenceForbidden:
        raise ctx.error(handler.line(), "refused: the file refers to an external entity (not allowed)") from None
    except defusedxml.DefusedXmlException as e:
        raise ctx.error(handler.line(), f"refused: {e}") from None
    if handler.root is None:
        raise ctx.error(None, "empty XML document")
    return handler.root


def _float_of(ctx: LoadContext, text: str, line: int, what: str) -> float:
    try:
        v = float(text)
    except (TypeError, ValueError):
        raise ctx.error(line, f"{what}: '{text}' is not a number") from None
    if not math.isfinite(v):
        raise ctx.error(line, f"{what}: '{text}' is not a finite number")
    return v


def _numbers(ctx: LoadContext, text: str, line: int, what: str) -> list[float]:
    parts = [p for p in _SPLIT.split(text.strip()) if p]
    if not parts:
        raise ctx.error(line, f"{what}: empty value")
    return [_float_of(ctx, p, line, what) for p in parts]


@dataclass
class _Prop:
    name: str
    node: _Node  # the property element, or the plugin node it names (refs resolved)
    kind: str  # a PROPERTY_TAGS tag, or 'plugin'
    line: int  # where the property was written (the ref's line for referenced plugins)
    used: bool = False


class _Props:
    """The properties and nested plugins of one plugin element, with use tracking so that a
    property nobody asked for is reported instead of ignored."""

    def __init__(self, loader: "_XmlLoader", node: _Node):
        self.loader = loader
        self.ctx = loader.ctx
        self.node = node
        self.props: dict[str, _Prop] = {}
        self.nested: list[tuple[_Node, int]] = []  # unnamed plugins (refs resolved), with lines
        self.nested_used: set[int] = set()
        for child in node.children:
            tag = child.tag
            if tag in UNSUPPORTED_TAGS or tag == "default":
                raise self.ctx.error(child.line, f"{child.desc()} inside {node.desc()} is not supported by causticl")
            is_plugin = tag in PLUGIN_TAGS or (tag in ("spectrum", "rgb") and "type" in child.attrs)
            target, line = child, child.line
            if tag == "ref":
                loader.check_attrs(child, {"id", "name"})
                target = loader.lookup(child)
                is_plugin = True
            elif tag not in PROPERTY_TAGS and not is_plugin:
                raise self.ctx.error(child.line, f"unknown element {child.desc()} inside {node.desc()}")
            name = child.attrs.get("name")
            if is_plugin and not name:
                self.nested.append((target, line))
                continue
            if not name:
                raise self.ctx.error(child.line, f"{child.desc()} needs a name attribute")
            if name in self.props:
                raise self.ctx.error(child.line, f"{node.desc()}: property '{name}' is given twice (also line {self.props[name].line})")
            self.props[name] = _Prop(name, target, "plugin" if is_plugin else tag, line)

    # -- generic access ------------------------------------------------------------------------
    def has(self, name: str) -> bool:
        return name in self.props

    def line_of(self, name: str) -> int:
        return self.props[name].line if name in self.props else self.node.line

    def where(self, name: str) -> str:
        return f"{self.node.desc()} property '{name}'"

    def _take(self, name: str, kinds: tuple[str, ...], what: str) -> _Prop | None:
        p = self.props.get(name)
        if p is None:
            return None
        p.used = True
        if p.kind not in kinds:
            raise self.ctx.error(p.line, f"{self.where(name)} must be {what}, not {p.node.desc()}")
        return p

    def _value_attr(self, p: _Prop) -> str:
        self.loader.check_attrs(p.node, {"name", "value"})
        if "value" not in p.node.attrs:
            raise self.ctx.error(p.line, f"{self.where(p.name)} has no value attribute")
        return p.node.attrs["value"]

    def float(self, name: str, default: float | None = None) -> float | None:
        p = self._take(name, ("float", "integer"), "a <float>")
        if p is None:
            return default
        return _float_of(self.ctx, self._value_attr(p), p.line, self.where(name))

    def int(self, name: str, default: int | None = None) -> int | None:
        p = self._take(name, ("integer", "float"), "an <integer>")
        if p is None:
            return default
        text = self._value_attr(p)
        try:
            return int(text)
        except ValueError:
            v = _float_of(self.ctx, text, p.line, self.where(name))
            if v != int(v):
                raise self.ctx.error(p.line, f"{self.where(name)}: '{text}' is not an integer") from None
            return int(v)

    def bool(self, name: str, default: bool | None = None) -> bool | None:
        p = self._take(name, ("boolean",), "a <boolean>")
        if p is None:
            return default
        text = self._value_attr(p).strip().lower()
        if text not in ("true", "false"):
            raise self.ctx.error(p.line, f"{self.where(name)}: '{text}' is not true or false")
        return text == "true"

    def string(self, name: str, default: str | None = None) -> str | None:
        p = self._take(name, ("string",), "a <string>")
        if p is None:
            return default
        return self._value_attr(p)

    def raw_number_or_string(self, name: str):
        """IOR-style properties: a <float> or a <string> naming a material."""
        p = self._take(name, ("float", "integer", "string"), "a <float> or a <string>")
        if p is None:
            return None, None
        text = self._value_attr(p)
        return (text if p.kind == "string" else _float_of(self.ctx, text, p.line, self.where(name))), p.line

    def color(self, name: str, default=None, *, nonnegative: bool = True) -> np.ndarray | None:
        p = self.props.get(name)
        if p is None:
            return None if default is None else model.as_vec3(default)
        if p.kind == "plugin":
            p.used = True
            raise self.ctx.error(p.line, f"{self.where(name)}: a texture is not supported here, only a constant colour")
        p = self._take(name, ("rgb", "spectrum", "float", "integer"), "an <rgb>, <spectrum> or <float>")
        text = self._value_attr(p)
        if p.kind == "spectrum" and ":" in text:
            raise self.ctx.error(p.line, f"{self.where(name)}: wavelength:value spectra are not supported (give an <rgb> or a single value)")
        vals = _numbers(self.ctx, text, p.line, self.where(name))
        if len(vals) not in (1, 3) or (p.kind != "rgb" and len(vals) != 1):
            raise self.ctx.error(p.line, f"{self.where(name)}: expected 1{' or 3' if p.kind == 'rgb' else ''} values, got {len(vals)}")
        c = model.as_vec3(vals)
        if nonnegative and (c < 0).any():
            raise self.ctx.error(p.line, f"{self.where(name)}: colour {c.tolist()} has negative components")
        return c

    def vec3(self, name: str, default=None) -> np.ndarray | None:
        p = self._take(name, ("point", "vector"), "a <point> or <vector>")
        if p is None:
            return None if default is None else np.asarray(default, dtype=np.float64)
        return self.loader.vec3_of(p.node, self.where(name))

    def transform(self, name: str) -> np.ndarray | None:
        p = self._take(name, ("transform",), "a <transform>")
        if p is None:
            return None
        return self.loader.transform_of(p.node)

    def plugin(self, name: str) -> _Prop | None:
        p = self.props.get(name)
        if p is not None and p.kind == "plugin":
            p.used = True
            return p
        return None

    def children(self, tag: str) -> list[tuple[_Node, int]]:
        out = []
        for i, (n, line) in enumerate(self.nested):
            if n.tag == tag or (tag == "texture" and n.tag in ("spectrum", "rgb")):
                self.nested_used.add(i)
                out.append((n, line))
        return out

    def one_child(self, tag: str, required: bool = False) -> tuple[_Node, int] | None:
        found = self.children(tag)
        if len(found) > 1:
            raise self.ctx.error(found[1][1], f"{self.node.desc()} has more than one <{tag}>")
        if not found:
            if required:
                raise self.ctx.error(self.node.line, f"{self.node.desc()} needs a nested <{tag}>")
            return None
        return found[0]

    def ignore(self, *names: str) -> None:
        """Properties read and dropped because they cannot change the rendered image."""
        for n in names:
            if n in self.props:
                self.props[n].used = True

    def finish(self) -> None:
        for p in self.props.values():
            if not p.used:
                raise self.ctx.error(p.line, f"{self.node.desc()}: property '{p.name}' is not supported by causticl")
        for i, (n, line) in enumerate(self.nested):
            if i not in self.nested_used:
                raise self.ctx.error(line, f"{n.desc()} is not supported inside {self.node.desc()}")


class _XmlLoader:
    def __init__(self, ctx: LoadContext, params: dict):
        self.ctx = ctx
        self.user_params = {str(k): v for k, v in params.items()}
        self.named: dict[str, _Node] = {}
        self.scene = model.Scene(name=ctx.file.stem)
        self.material_of_node: dict[int, int] = {}
        self.default_material: int | None = None
        self.material_stack: list[_Node] = []  # BSDFs being converted, to catch circular refs
        self.sensor_seen = False
        self.integrator_seen = False

    # -- helpers -------------------------------------------------------------------------------
    def check_attrs(self, node: _Node, allowed: set[str]) -> None:
        for a in node.attrs:
            if a not in allowed:
                raise self.ctx.error(node.line, f"{node.desc()}: unexpected attribute '{a}'")

    def lookup(self, ref: _Node) -> _Node:
        rid = ref.attrs.get("id")
        if not rid:
            raise self.ctx.error(ref.line, "<ref> needs an id attribute")
        if rid not in self.named:
            raise self.ctx.error(ref.line, f"<ref id='{rid}'> refers to an id that is not defined")
        return self.named[rid]

    def vec3_of(self, node: _Node, what: str) -> np.ndarray:
        self.check_attrs(node, {"name", "value", "x", "y", "z"})
        a = node.attrs
        if "value" in a:
            if any(k in a for k in "xyz"):
                raise self.ctx.error(node.line, f"{what}: give either value or x/y/z")
            vals = _numbers(self.ctx, a["value"], node.line, what)
            if len(vals) != 3:
                raise self.ctx.error(node.line, f"{what}: expected 3 values, got {len(vals)}")
            return np.array(vals)
        return np.array([_float_of(self.ctx, a.get(k, "0"), node.line, what) for k in "xyz"])

    def _vec_attr(self, node: _Node, key: str, what: str) -> np.ndarray:
        if key not in node.attrs:
            raise self.ctx.error(node.line, f"{what}: missing attribute '{key}'")
        vals = _numbers(self.ctx, node.attrs[key], node.line, f"{what} {key}")
        if len(vals) != 3:
            raise self.ctx.error(node.line, f"{what} {key}: expected 3 values, got {len(vals)}")
        return np.array(vals)

    def transform_of(self, node: _Node) -> np.ndarray:
        self.check_attrs(node, {"name"})
        m = np.eye(4)
        for op in node.children:
            what = f"<{op.tag}> in <transform name='{node.attrs.get('name', '')}'>"
            try:
                m = self._transform_op(op, what) @ m
            except ValueError as e:
                raise self.ctx.error(op.line, f"{what}: {e}") from None
        if not np.isfinite(m).all():
            raise self.ctx.error(node.line, f"<transform name='{node.attrs.get('name', '')}'> is not finite")
        return m

    def _transform_op(self, op: _Node, what: str) -> np.ndarray:
        a = op.attrs
        if op.tag in ("translate", "scale"):
            self.check_attrs(op, {"value", "x", "y", "z"})
            default = "0" if op.tag == "translate" else "1"
            if "value" in a:
                if any(k in a for k in "xyz"):
                    raise ValueError("give either value or x/y/z")
                vals = _numbers(self.ctx, a["value"], op.line, what)
                if len(vals) == 1 and op.tag == "scale":
                    vals = vals * 3
                if len(vals) != 3:
                    raise ValueError(f"expected {'1 or ' if op.tag == 'scale' else ''}3 values, got {len(vals)}")
            else:
                vals = [_float_of(self.ctx, a.get(k, default), op.line, what) for k in "xyz"]
            return tf.translate(vals) if op.tag == "translate" else tf.scale(vals)
        if op.tag == "rotate":
            self.check_attrs(op, {"value", "x", "y", "z", "angle"})
            if "value" in a:
                axis = _numbers(self.ctx, a["value"], op.line, what)
                if len(axis) != 3:
                    raise ValueError(f"expected 3 axis values, got {len(axis)}")
            else:
                axis = [_float_of(self.ctx, a.get(k, "0"), op.line, what) for k in "xyz"]
            if "angle" not in a:
                raise ValueError("missing attribute 'angle'")
            length = float(np.linalg.norm(axis))
            if abs(length - 1.0) > UNIT_AXIS_TOLERANCE and length > 0:
                self.ctx.warnings.append(
                    f"{self.ctx.where(op.line)}: {what}: the axis {list(axis)} has length {length:.6g}; causticl "
                    "normalises it (Mitsuba 3 would not: its matrix would also scale and shear positions, but not normals)"
                )
            return tf.rotate(axis, _float_of(self.ctx, a["angle"], op.line, what))
        if op.tag == "lookat":
            self.check_attrs(op, {"origin", "target", "up"})
            return tf.lookat(self._vec_attr(op, "origin", what), self._vec_attr(op, "target", what), self._vec_attr(op, "up", what))
        if op.tag == "matrix":
            self.check_attrs(op, {"value"})
            vals = _numbers(self.ctx, a.get("value", ""), op.line, what)
            if len(vals) == 16:
                return np.array(vals).reshape(4, 4)
            if len(vals) == 9:
                m3 = np.array(vals).reshape(3, 3)
                m = np.eye(4)
                m[np.ix_([0, 1, 3], [0, 1, 3])] = m3
                return m
            raise ValueError(f"expected 16 (or 9) values, got {len(vals)}")
        raise self.ctx.error(op.line, f"unknown transform operation <{op.tag}>")

    # -- document level ------------------------------------------------------------------------
    def run(self) -> model.Scene:
        root = _parse_tree(self.ctx)
        if root.tag != "scene":
            raise self.ctx.error(root.line, f"the root element is <{root.tag}>, expected <scene>")
        self.check_attrs(root, {"version"})
        version = root.attrs.get("version")
        if not version:
            raise self.ctx.error(root.line, "<scene> has no version attribute")
        try:
            major = int(version.split(".")[0])
        except ValueError:
            raise self.ctx.error(root.line, f"<scene version='{version}'> is not a version number") from None
        if major < 2:
            raise self.ctx.error(root.line, f"<scene version='{version}'>: Mitsuba 0.x scenes use other names; upgrade the file to version 2 or 3")

        self._substitute(root)
        self._index_ids(root)
        for child in root.children:
            self._top_level(child)
        if not self.sensor_seen:
            self.ctx.warnings.append(f"{self.ctx.file}: no <sensor>: Mitsuba's default camera (at the origin, looking along +z)")
            self._sensor(_Node("sensor", {"type": "perspective"}, root.line))
        if not self.integrator_seen:
            self._integrator(_Node("integrator", {"type": "path"}, root.line))
        self.ctx.warnings[:] = list(dict.fromkeys(self.ctx.warnings))
        return self.scene

    def _substitute(self, root: _Node) -> None:
        params: dict[str, str] = {}
        lines: dict[str, int] = {}
        for child in root.children:
            if child.tag == "default":
                self.check_attrs(child, {"name", "value"})
                if "name" not in child.attrs or "value" not in child.attrs:
                    raise self.ctx.error(child.line, "<default> needs name and value attributes")
                params[child.attrs["name"]] = child.attrs["value"]
                lines[child.attrs["name"]] = child.line
        for k, v in self.user_params.items():
            params[k] = ("true" if v else "false") if isinstance(v, bool) else str(v)
        referenced: set[str] = set()

        def visit(node: _Node):
            if node.tag == "default":
                if not any(node is c for c in root.children):
                    raise self.ctx.error(node.line, "<default> is only allowed directly inside <scene>")
                return
            for key, val in node.attrs.items():
                if "$" not in val:
                    continue

                def repl(m: re.Match) -> str:
                    name = m.group(1)
                    referenced.add(name)
                    if name not in params:
                        raise self.ctx.error(
                            node.line,
                            f"{node.desc()} attribute {key}='{val}' uses the undefined parameter ${name} "
                            f"(define it with <default name='{name}' .../> or pass param.{name}=VALUE)",
                        )
                    return params[name]

                node.attrs[key] = _PARAM_REF.sub(repl, val)
            for c in node.children:
                visit(c)

        visit(root)
        for k in self.user_params:
            if k not in params or (k not in lines and k not in referenced):
                raise InputError(f"param.{k}: {self.ctx.file} has no parameter ${k} (its parameters: {', '.join(sorted(lines)) or 'none'})")
            if k not in referenced:
                raise InputError(f"param.{k}: {self.ctx.file} defines ${k} but never uses it")

    def _index_ids(self, node: _Node) -> None:
        for c in node.children:
            cid = c.attrs.get("id")
            if cid and c.tag != "ref":
                if cid in self.named:
                    raise self.ctx.error(c.line, f"id '{cid}' is defined twice (first on line {self.named[cid].line})")
                self.named[cid] = c
            self._index_ids(c)

    def _top_level(self, node: _Node) -> None:
        tag = node.tag
        if tag == "default":
            return
        if tag == "integrator":
            if self.integrator_seen:
                raise self.ctx.error(node.line, "more than one <integrator>")
            self.integrator_seen = True
            self._integrator(node)
        elif tag == "sensor":
            if self.sensor_seen:
                self.ctx.warnings.append(f"{self.ctx.where(node.line)}: extra <sensor> ignored: Mitsuba renders the first one")
                return
            self.sensor_seen = True
            self._sensor(node)
        elif tag == "shape":
            self._shape(node)
        elif tag == "emitter":
            self._emitter(node, shape_index=None)
        elif tag in ("bsdf", "texture", "film", "sampler", "rfilter", "spectrum", "rgb"):
            # Declarations, instantiated where a <ref> uses them.
            if not node.attrs.get("id"):
                raise self.ctx.error(node.line, f"{node.desc()} at scene level needs an id so that it can be referenced")
        elif tag in UNSUPPORTED_TAGS:
            raise self.ctx.error(node.line, f"{node.desc()} is not supported by causticl")
        else:
            raise self.ctx.error(node.line, f"unknown element {node.desc()} in <scene>")

    # -- integrator ----------------------------------------------------------------------------
    def _integrator(self, node: _Node) -> None:
        self.check_attrs(node, {"type", "id"})
        kind = node.attrs.get("type")
        p = _Props(self, node)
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
    def _sensor(self, node: _Node) -> None:
        self.check_attrs(node, {"type", "id"})
        if node.attrs.get("type") != "perspective":
            raise self.ctx.error(node.line, f"<sensor type='{node.attrs.get('type')}'> is not supported (only perspective)")
        p = _Props(self, node)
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
            f = _float_of(self.ctx, text, p.line_of("focal_length"), p.where("focal_length"))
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

    def _film(self, node: _Node) -> None:
        self.check_attrs(node, {"type", "id"})
        if node.attrs.get("type") != "hdrfilm":
            raise self.ctx.error(node.line, f"<film type='{node.attrs.get('type')}'> is not supported (only hdrfilm)")
        p = _Props(self, node)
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
            self.check_attrs(rnode, {"type", "id"})
            rp = _Props(self, rnode)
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

    def _sampler(self, node: _Node) -> None:
        self.check_attrs(node, {"type", "id"})
        kind = node.attrs.get("type")
        if kind not in SAMPLER_TYPES:
            raise self.ctx.error(node.line, f"<sampler type='{kind}'> is not supported")
        p = _Props(self, node)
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
            self.ctx.warnings.append(
                f"{self.ctx.where(node.line)}: <sampler type='{kind}'>: causticl uses its own independent random numbers (same image, different noise)"
            )
        p.finish()

    # -- shapes --------------------------------------------------------------------------------
    def _shape(self, node: _Node) -> None:
        self.check_attrs(node, {"type", "id"})
        kind = node.attrs.get("type")
        index = len(self.scene.shapes)
        name = node.attrs.get("id") or f"{kind}_{index}"
        p = _Props(self, node)
        m = p.transform("to_world")
        to_world = np.eye(4) if m is None else m
        where_tw = p.line_of("to_world")
        if not tf.is_affine(to_world):
            raise self.ctx.error(where_tw, f"{node.desc()} to_world must be affine (last row 0 0 0 1)")
        shape = model.Shape(kind=kind, name=name, source=self.ctx.where(node.line))
        shape.flip_normals = p.bool("flip_normals", False)
        shape.caster, shape.caster_multi = role_flags(p.bool("caustic_caster_single"), p.bool("caustic_caster_multi"))
        shape.bouncer = p.bool("caustic_bouncer")
        shape.receiver = p.bool("caustic_receiver")

        if kind in ("rectangle", "disk"):
            if abs(np.linalg.det(to_world[:3, :3])) == 0.0:
                raise self.ctx.error(where_tw, f"{node.desc()} to_world is singular (a flat shape needs an invertible transform for its normal)")
            shape.to_world = to_world
        elif kind == "sphere":
            center = p.vec3("center", (0.0, 0.0, 0.0))
            radius = p.float("radius", 1.0)
            try:
                shape.to_world, shape.center, shape.radius = tf.sphere_placement(to_world, center, radius)
            except ValueError as e:
                line = p.line_of("radius") if "radius" in str(e) else where_tw
                raise self.ctx.error(line, f"{node.desc()}{' property radius' if 'radius' in str(e) else ''}: {e}") from None
        elif kind == "cylinder":
            p0 = p.vec3("p0", (0.0, 0.0, 0.0))
            p1 = p.vec3("p1", (0.0, 0.0, 1.0))
            radius = p.float("radius", 1.0)
            try:
                shape.to_world, shape.p0, shape.p1, shape.radius = tf.cylinder_placement(to_world, p0, p1, radius)
            except ValueError as e:
                line = p.line_of("radius") if "radius" in str(e) else (p.line_of("p1") if "p0" in str(e) else where_tw)
                raise self.ctx.error(line, f"{node.desc()}{' property radius' if 'radius' in str(e) else ''}: {e}") from None
        elif kind in ("obj", "ply"):
            fname = p.string("filename")
            if fname is None:
                raise self.ctx.error(node.line, f"{node.desc()} needs a filename")
            line = p.line_of("filename")
            path = self.ctx.resolve(fname, "mesh file", line)
            shape.face_normals = p.bool("face_normals", False)
            shape.flip_tex_coords = p.bool("flip_tex_coords", kind == "obj")  # Mitsuba's defaults
            try:
                mesh = load_mesh(path, to_world=to_world, face_normals=shape.face_normals,
                                 flip_tex_coords=shape.flip_tex_coords, label=fname)
            except InputError as e:
                raise self.ctx.error(line, str(e)) from None
            if mesh.dropped_degenerate:
                self.ctx.warnings.append(f"{self.ctx.where(line)}: {fname}: dropped {mesh.dropped_degenerate} zero-area triangles")
            shape.kind = "mesh"
            shape.to_world = to_world
            shape.vertices, shape.faces, shape.normals, shape.uvs = mesh.vertices, mesh.faces, mesh.normals, mesh.uvs
            shape.filename = str(path)
        else:
            raise self.ctx.error(node.line, f"<shape type='{kind}'> is not supported (rectangle, disk, sphere, cylinder, obj, ply)")

        bsdf = p.one_child("bsdf")
        shape.material = self._material_index(bsdf[0], name) if bsdf else self._default_material()
        emitter = p.one_child("emitter")
        self.scene.shapes.append(shape)
        if emitter is not None:
            enode = emitter[0]
            if enode.attrs.get("type") != "area":
                raise self.ctx.error(emitter[1], f"<emitter type='{enode.attrs.get('type')}'> inside a shape: only area emitters attach to shapes")
            shape.emitter = self._emitter(enode, shape_index=index)
        p.finish()

    # -- emitters ------------------------------------------------------------------------------
    def _emitter(self, node: _Node, shape_index: int | None) -> int:
        self.check_attrs(node, {"type", "id"})
        kind = node.attrs.get("type")
        p = _Props(self, node)
        index = len(self.scene.emitters)
        e = model.Emitter(kind=kind, name=node.attrs.get("id") or f"{kind}_{index}")
        e.caustic, e.caustic_multi = role_flags(p.bool("caustic_emitter_single"), p.bool("caustic_emitter_multi"))
        if kind == "area":
            if shape_index is None:
                raise self.ctx.error(node.line, "<emitter type='area'> must be nested in a <shape>")
            e.shape = shape_index
            e.radiance = p.color("radiance", 1.0)
        elif kind == "point":
            m = p.transform("to_world")
            if m is not None and p.has("position"):
                raise self.ctx.error(p.line_of("position"), "<emitter type='point'>: give either position or to_world")
            e.position = tf.transform_point(m, np.zeros(3)) if m is not None else p.vec3("position", (0.0, 0.0, 0.0))
            e.intensity = p.color("intensity", 1.0)
        elif kind == "directional":
            m = p.transform("to_world")
            if m is not None and p.has("direction"):
                raise self.ctx.error(p.line_of("direction"), "<emitter type='directional'>: give either direction or to_world")
            d = tf.transform_vector(m, np.array([0.0, 0.0, 1.0])) if m is not None else p.vec3("direction", (0.0, 0.0, 1.0))
            n = float(np.linalg.norm(d))
            if not n > 0:
                raise self.ctx.error(p.line_of("direction"), "<emitter type='directional'>: the direction has zero length")
            e.direction = d / n
            e.irradiance = p.color("irradiance", 1.0)
        elif kind == "constant":
            e.radiance = p.color("radiance", 1.0)
        else:
            raise self.ctx.error(node.line, f"<emitter type='{kind}'> is not supported (area, point, directional, constant)")
        p.finish()
        self.scene.emitters.append(e)
        return index

    # -- materials -----------------------------------------------------------------------------
    def _default_material(self) -> int:
        if self.default_material is None:
            self.default_material = len(self.scene.materials)
            self.scene.materials.append(model.Material(kind="diffuse", name="default"))
        return self.default_material

    def _material_index(self, node: _Node, shape_name: str) -> int:
        key = id(node)
        if key not in self.material_of_node:
            mat = self._material(node)
            mat.name = node.attrs.get("id") or f"{shape_name}.bsdf"
            self.material_of_node[key] = len(self.scene.materials)
            self.scene.materials.append(mat)
        return self.material_of_node[key]

    def _material(self, node: _Node) -> model.Material:
        if any(node is n for n in self.material_stack):
            raise self.ctx.error(node.line, f"{node.desc()} contains itself (a circular <ref>)")
        self.material_stack.append(node)
        try:
            return self._material_of(node)
        finally:
            self.material_stack.pop()

    def _material_of(self, node: _Node) -> model.Material:
        self.check_attrs(node, {"type", "id"})
        kind = node.attrs.get("type")
        p = _Props(self, node)
        if kind == "twosided":
            inner = p.children("bsdf")
            if len(inner) != 1:
                raise self.ctx.error(node.line, f"<bsdf type='twosided'> with {len(inner)} nested BSDFs: only one (the same on both sides) is supported")
            mat = self._material(inner[0][0])
            mat.twosided = True
        elif kind == "normalmap":
            inner = p.one_child("bsdf", required=True)
            mat = self._material(inner[0])
            if mat.normalmap is not None:
                raise self.ctx.error(node.line, "nested normal maps are not supported")
            mat.normalmap = self._normalmap(p, node)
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
        elif kind in ("dielectric", "roughdielectric"):
            mat = model.Material(kind=kind)
            for attr, default in (("int_ior", ior_tables.DEFAULT_INT_IOR), ("ext_ior", ior_tables.DEFAULT_EXT_IOR)):
                raw, line = p.raw_number_or_string(attr)
                try:
                    setattr(mat, attr, ior_tables.dielectric_ior(default if raw is None else raw))
                except ValueError as e:
                    raise self.ctx.error(line, f"{p.where(attr)}: {e}") from None
            mat.specular_reflectance = p.color("specular_reflectance", 1.0)
            mat.specular_transmittance = p.color("specular_transmittance", 1.0)
        else:
            raise self.ctx.error(node.line, f"<bsdf type='{kind}'> is not supported (diffuse, conductor, roughconductor, dielectric, roughdielectric, twosided, normalmap)")
        if kind in ("roughconductor", "roughdielectric"):
            self._roughness(p, node, mat)
        p.finish()
        return mat

    def _roughness(self, p: _Props, node: _Node, mat: model.Material) -> None:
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

    def _normalmap(self, p: _Props, node: _Node) -> model.NormalMap:
        fname = p.string("filename")
        line = p.line_of("filename")
        tex = p.plugin("normalmap")
        if (fname is None) == (tex is None):
            raise self.ctx.error(node.line, "<bsdf type='normalmap'> needs exactly one of <string name='filename'> and <texture name='normalmap'>")
        if tex is not None:
            tnode = tex.node
            self.check_attrs(tnode, {"type", "id", "name"})
            if tnode.attrs.get("type") != "bitmap":
                raise self.ctx.error(tex.line, f"{tnode.desc()}: a normal map must be a bitmap")
            tp = _Props(self, tnode)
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

    def _texture_prop(self, p: _Props, name: str, default) -> model.Texture:
        plug = p.plugin(name)
        if plug is None:
            return model.Texture(kind="constant", value=p.color(name, default))
        return self._texture(plug.node, plug.line)

    def _texture(self, node: _Node, line: int) -> model.Texture:
        self.check_attrs(node, {"type", "id", "name"})
        kind = node.attrs.get("type")
        p = _Props(self, node)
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


def parse_xml_scene(ctx: LoadContext, params: dict | None = None) -> model.Scene:
    """Parses the Mitsuba XML file `ctx.file`; `params` override its `<default>` values."""
    return _XmlLoader(ctx, params or {}).run()
