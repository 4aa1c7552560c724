"""Mitsuba XML scene files, first stages: the element tree and its typed properties.

Parsing goes through defusedxml's SAX reader with DTDs, entities and external references
forbidden (a scene file must not be able to expand into gigabytes or read other files), and every
element keeps its line number so that messages point at the file and line. Then, as Mitsuba's
own parser does before it instantiates any plugin, the tree is transformed in place: `<default>`
parameters and `$name` substitution in attribute values, and an index of the elements by id for
`<ref>`. Props reads one plugin element's properties by type (transforms composed with each
later operation left-multiplying, as Mitsuba's) and reports any property no builder asked for.
"""

from __future__ import annotations

import math
import re
import xml.sax
from dataclasses import dataclass, field

import defusedxml
import defusedxml.sax
import numpy as np

from causticl.errors import InputError
from causticl.scene import model
from causticl.scene import transform as tf
from causticl.scene.checks import LoadContext

_PARAM_REF = re.compile(r"\$([A-Za-z_][A-Za-z0-9_]*)")
_SPLIT = re.compile(r"[,\s]+")

PROPERTY_TAGS = {"float", "integer", "boolean", "string", "rgb", "spectrum", "point", "vector", "transform"}
PLUGIN_TAGS = {"bsdf", "texture", "emitter", "shape", "sensor", "film", "sampler", "rfilter", "integrator"}
UNSUPPORTED_TAGS = {"medium", "phase", "volume", "include", "alias", "path", "null"}
# Rotation axes further than this from unit length get a warning (see XmlDocument.transform_op).
UNIT_AXIS_TOLERANCE = 1e-6


@dataclass
class Node:
    tag: str
    attrs: dict[str, str]
    line: int
    children: list["Node"] = field(default_factory=list)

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
        self.stack: list[Node] = []
        self.root: Node | None = None

    def setDocumentLocator(self, locator):
        self.locator = locator

    def line(self) -> int:
        return self.locator.getLineNumber() if self.locator else 0

    def startElement(self, name, attrs):
        node = Node(name, {k: attrs[k] for k in attrs.getNames()}, self.line())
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


def parse_tree(ctx: LoadContext) -> Node:
    """The document's element tree; a syntax error or a refused construct is an InputError."""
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


def float_of(ctx: LoadContext, text: str, line: int, what: str) -> float:
    try:
        v = float(text)
    except (TypeError, ValueError):
        raise ctx.error(line, f"{what}: '{text}' is not a number") from None
    if not math.isfinite(v):
        raise ctx.error(line, f"{what}: '{text}' is not a finite number")
    return v


def numbers(ctx: LoadContext, text: str, line: int, what: str) -> list[float]:
    parts = [p for p in _SPLIT.split(text.strip()) if p]
    if not parts:
        raise ctx.error(line, f"{what}: empty value")
    return [float_of(ctx, p, line, what) for p in parts]




class XmlDocument:
    """The parsed file: its elements by id, and the readers of the values that appear in
    property elements (vectors, transforms) and of elements' attributes."""

    def __init__(self, ctx: LoadContext, root: Node):
        self.ctx = ctx
        self.root = root
        self.named: dict[str, Node] = {}

    def check_attrs(self, node: Node, allowed: set[str]) -> None:
        for a in node.attrs:
            if a not in allowed:
                raise self.ctx.error(node.line, f"{node.desc()}: unexpected attribute '{a}'")

    def lookup(self, ref: Node) -> Node:
        rid = ref.attrs.get("id")
        if not rid:
            raise self.ctx.error(ref.line, "<ref> needs an id attribute")
        if rid not in self.named:
            raise self.ctx.error(ref.line, f"<ref id='{rid}'> refers to an id that is not defined")
        return self.named[rid]

    def vec3_of(self, node: Node, what: str) -> np.ndarray:
        self.check_attrs(node, {"name", "value", "x", "y", "z"})
        a = node.attrs
        if "value" in a:
            if any(k in a for k in "xyz"):
                raise self.ctx.error(node.line, f"{what}: give either value or x/y/z")
            vals = numbers(self.ctx, a["value"], node.line, what)
            if len(vals) != 3:
                raise self.ctx.error(node.line, f"{what}: expected 3 values, got {len(vals)}")
            return np.array(vals)
        return np.array([float_of(self.ctx, a.get(k, "0"), node.line, what) for k in "xyz"])

    def vec_attr(self, node: Node, key: str, what: str) -> np.ndarray:
        if key not in node.attrs:
            raise self.ctx.error(node.line, f"{what}: missing attribute '{key}'")
        vals = numbers(self.ctx, node.attrs[key], node.line, f"{what} {key}")
        if len(vals) != 3:
            raise self.ctx.error(node.line, f"{what} {key}: expected 3 values, got {len(vals)}")
        return np.array(vals)

    def transform_of(self, node: Node) -> np.ndarray:
        self.check_attrs(node, {"name"})
        m = np.eye(4)
        for op in node.children:
            what = f"<{op.tag}> in <transform name='{node.attrs.get('name', '')}'>"
            try:
                m = self.transform_op(op, what) @ m
            except ValueError as e:
                raise self.ctx.error(op.line, f"{what}: {e}") from None
        if not np.isfinite(m).all():
            raise self.ctx.error(node.line, f"<transform name='{node.attrs.get('name', '')}'> is not finite")
        return m

    def transform_op(self, op: Node, what: str) -> np.ndarray:
        a = op.attrs
        if op.tag in ("translate", "scale"):
            self.check_attrs(op, {"value", "x", "y", "z"})
            default = "0" if op.tag == "translate" else "1"
            if "value" in a:
                if any(k in a for k in "xyz"):
                    raise ValueError("give either value or x/y/z")
                vals = numbers(self.ctx, a["value"], op.line, what)
                if len(vals) == 1 and op.tag == "scale":
                    vals = vals * 3
                if len(vals) != 3:
                    raise ValueError(f"expected {'1 or ' if op.tag == 'scale' else ''}3 values, got {len(vals)}")
            else:
                vals = [float_of(self.ctx, a.get(k, default), op.line, what) for k in "xyz"]
            return tf.translate(vals) if op.tag == "translate" else tf.scale(vals)
        if op.tag == "rotate":
            self.check_attrs(op, {"value", "x", "y", "z", "angle"})
            if "value" in a:
                axis = numbers(self.ctx, a["value"], op.line, what)
                if len(axis) != 3:
                    raise ValueError(f"expected 3 axis values, got {len(axis)}")
            else:
                axis = [float_of(self.ctx, a.get(k, "0"), op.line, what) for k in "xyz"]
            if "angle" not in a:
                raise ValueError("missing attribute 'angle'")
            length = float(np.linalg.norm(axis))
            if abs(length - 1.0) > UNIT_AXIS_TOLERANCE and length > 0:
                self.ctx.warnings.append(
                    f"{self.ctx.where(op.line)}: {what}: the axis {list(axis)} has length {length:.6g}; causticl "
                    "normalises it (Mitsuba 3 would not: its matrix would also scale and shear positions, but not normals)"
                )
            return tf.rotate(axis, float_of(self.ctx, a["angle"], op.line, what))
        if op.tag == "lookat":
            self.check_attrs(op, {"origin", "target", "up"})
            return tf.lookat(self.vec_attr(op, "origin", what), self.vec_attr(op, "target", what), self.vec_attr(op, "up", what))
        if op.tag == "matrix":
            self.check_attrs(op, {"value"})
            vals = numbers(self.ctx, a.get("value", ""), op.line, what)
            if len(vals) == 16:
                return np.array(vals).reshape(4, 4)
            if len(vals) == 9:
                m3 = np.array(vals).reshape(3, 3)
                m = np.eye(4)
                m[np.ix_([0, 1, 3], [0, 1, 3])] = m3
                return m
            raise ValueError(f"expected 16 (or 9) values, got {len(vals)}")
        raise self.ctx.error(op.line, f"unknown transform operation <{op.tag}>")

    def substitute(self, user_params: dict[str, object]) -> None:
        """Mitsuba's `$name` references in attribute values replaced by the `<default>` values,
        those overridden by `user_params` (param.NAME=VALUE). A given name the file does not
        define, or defines but never uses, is an error: it would change nothing."""
        root = self.root
        params: dict[str, str] = {}
        lines: dict[str, int] = {}
        for child in root.children:
            if child.tag == "default":
                self.check_attrs(child, {"name", "value"})
                if "name" not in child.attrs or "value" not in child.attrs:
                    raise self.ctx.error(child.line, "<default> needs name and value attributes")
                params[child.attrs["name"]] = child.attrs["value"]
                lines[child.attrs["name"]] = child.line
        for k, v in user_params.items():
            params[k] = ("true" if v else "false") if isinstance(v, bool) else str(v)
        referenced: set[str] = set()

        def visit(node: Node):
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
        for k in user_params:
            if k not in params or (k not in lines and k not in referenced):
                raise InputError(f"param.{k}: {self.ctx.file} has no parameter ${k} (its parameters: {', '.join(sorted(lines)) or 'none'})")
            if k not in referenced:
                raise InputError(f"param.{k}: {self.ctx.file} defines ${k} but never uses it")

    def index_ids(self, node: Node) -> None:
        for c in node.children:
            cid = c.attrs.get("id")
            if cid and c.tag != "ref":
                if cid in self.named:
                    raise self.ctx.error(c.line, f"id '{cid}' is defined twice (first on line {self.named[cid].line})")
                self.named[cid] = c
            self.index_ids(c)


@dataclass
class Prop:
    name: str
    node: Node  # the property element, or the plugin node it names (refs resolved)
    kind: str  # a PROPERTY_TAGS tag, or 'plugin'
    line: int  # where the property was written (the ref's line for referenced plugins)
    used: bool = False


class Props:
    """The properties and nested plugins of one plugin element, with use tracking so that a
    property nobody asked for is reported instead of ignored."""

    def __init__(self, doc: XmlDocument, node: Node):
        self.doc = doc
        self.ctx = doc.ctx
        self.node = node
        self.props: dict[str, Prop] = {}
        self.nested: list[tuple[Node, int]] = []  # unnamed plugins (refs resolved), with lines
        self.nested_used: set[int] = set()
        for child in node.children:
            tag = child.tag
            if tag in UNSUPPORTED_TAGS or tag == "default":
                raise self.ctx.error(child.line, f"{child.desc()} inside {node.desc()} is not supported by causticl")
            is_plugin = tag in PLUGIN_TAGS or (tag in ("spectrum", "rgb") and "type" in child.attrs)
            target, line = child, child.line
            if tag == "ref":
                doc.check_attrs(child, {"id", "name"})
                target = doc.lookup(child)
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
            self.props[name] = Prop(name, target, "plugin" if is_plugin else tag, line)

    # -- generic access ------------------------------------------------------------------------
    def has(self, name: str) -> bool:
        return name in self.props

    def line_of(self, name: str) -> int:
        return self.props[name].line if name in self.props else self.node.line

    def where(self, name: str) -> str:
        return f"{self.node.desc()} property '{name}'"

    def _take(self, name: str, kinds: tuple[str, ...], what: str) -> Prop | None:
        p = self.props.get(name)
        if p is None:
            return None
        p.used = True
        if p.kind not in kinds:
            raise self.ctx.error(p.line, f"{self.where(name)} must be {what}, not {p.node.desc()}")
        return p

    def _value_attr(self, p: Prop) -> str:
        self.doc.check_attrs(p.node, {"name", "value"})
        if "value" not in p.node.attrs:
            raise self.ctx.error(p.line, f"{self.where(p.name)} has no value attribute")
        return p.node.attrs["value"]

    def float(self, name: str, default: float | None = None) -> float | None:
        p = self._take(name, ("float", "integer"), "a <float>")
        if p is None:
            return default
        return float_of(self.ctx, self._value_attr(p), p.line, self.where(name))

    def int(self, name: str, default: int | None = None) -> int | None:
        p = self._take(name, ("integer", "float"), "an <integer>")
        if p is None:
            return default
        text = self._value_attr(p)
        try:
            return int(text)
        except ValueError:
            v = float_of(self.ctx, text, p.line, self.where(name))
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
        return (text if p.kind == "string" else float_of(self.ctx, text, p.line, self.where(name))), p.line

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
        vals = numbers(self.ctx, text, p.line, self.where(name))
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
        return self.doc.vec3_of(p.node, self.where(name))

    def transform(self, name: str) -> np.ndarray | None:
        p = self._take(name, ("transform",), "a <transform>")
        if p is None:
            return None
        return self.doc.transform_of(p.node)

    def plugin(self, name: str) -> Prop | None:
        p = self.props.get(name)
        if p is not None and p.kind == "plugin":
            p.used = True
            return p
        return None

    def children(self, tag: str) -> list[tuple[Node, int]]:
        out = []
        for i, (n, line) in enumerate(self.nested):
            if n.tag == tag or (tag == "texture" and n.tag in ("spectrum", "rgb")):
                self.nested_used.add(i)
                out.append((n, line))
        return out

    def objects(self, tag: str) -> list[tuple[Node, int]]:
        """Every nested plugin of one tag, named or not, in file order: what a Mitsuba plugin
        that looks at its objects whatever their names (bumpmap) receives."""
        out = self.children(tag)
        for p in self.props.values():
            if p.kind == "plugin" and (p.node.tag == tag or (tag == "texture" and p.node.tag in ("spectrum", "rgb"))):
                p.used = True
                out.append((p.node, p.line))
        return sorted(out, key=lambda nl: nl[1])

    def one_child(self, tag: str, required: bool = False) -> tuple[Node, int] | None:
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
