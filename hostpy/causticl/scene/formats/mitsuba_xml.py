"""Mitsuba 3 (and SMS-fork Mitsuba 2) XML scene importer.

The stages follow Mitsuba's own parser: parse the file into an element tree, transform the tree
(`<default>` parameters and `$name` substitution, ids indexed for `<ref>`), then instantiate the
plugins. The first two live in causticl.scene.formats.mitsuba_tree, the builders of the last in
causticl.scene.formats.mitsuba_plugins; this module checks the document and hands each
top-level element to its builder.
"""

from __future__ import annotations

from causticl.scene import model
from causticl.scene.checks import LoadContext
from causticl.scene.formats.mitsuba_plugins import SceneBuilder
from causticl.scene.formats.mitsuba_tree import UNSUPPORTED_TAGS, Node, XmlDocument, parse_tree

# Mitsuba 0.x scenes name plugins and properties differently; versions 2 and 3 agree.
MIN_SCENE_VERSION = 2
# Top-level elements that only declare a plugin; it is instantiated where a <ref> names it.
DECLARATION_TAGS = ("bsdf", "texture", "film", "sampler", "rfilter", "spectrum", "rgb")


def _check_root(doc: XmlDocument) -> None:
    ctx, root = doc.ctx, doc.root
    if root.tag != "scene":
        raise ctx.error(root.line, f"the root element is <{root.tag}>, expected <scene>")
    doc.check_attrs(root, {"version"})
    version = root.attrs.get("version")
    if not version:
        raise ctx.error(root.line, "<scene> has no version attribute")
    try:
        major = int(version.split(".")[0])
    except ValueError:
        raise ctx.error(root.line, f"<scene version='{version}'> is not a version number") from None
    if major < MIN_SCENE_VERSION:
        raise ctx.error(root.line, f"<scene version='{version}'>: Mitsuba 0.x scenes use other names; upgrade the file to version 2 or 3")


class _TopLevel:
    """Hands the elements directly inside <scene> to the builders; Mitsuba renders with the first
    sensor and allows one integrator."""

    def __init__(self, doc: XmlDocument, builder: SceneBuilder):
        self.doc, self.ctx, self.builder = doc, doc.ctx, builder
        self.sensor_seen = False
        self.integrator_seen = False

    def element(self, node: Node) -> None:
        tag = node.tag
        if tag == "default":
            return
        if tag == "integrator":
            if self.integrator_seen:
                raise self.ctx.error(node.line, "more than one <integrator>")
            self.integrator_seen = True
            self.builder.integrator(node)
        elif tag == "sensor":
            if self.sensor_seen:
                self.ctx.warnings.append(f"{self.ctx.where(node.line)}: extra <sensor> ignored: Mitsuba renders the first one")
                return
            self.sensor_seen = True
            self.builder.sensor(node)
        elif tag == "shape":
            self.builder.shape(node)
        elif tag == "emitter":
            self.builder.emitter(node, shape_index=None)
        elif tag in DECLARATION_TAGS:
            if not node.attrs.get("id"):
                raise self.ctx.error(node.line, f"{node.desc()} at scene level needs an id so that it can be referenced")
        elif tag in UNSUPPORTED_TAGS:
            raise self.ctx.error(node.line, f"{node.desc()} is not supported by causticl")
        else:
            raise self.ctx.error(node.line, f"unknown element {node.desc()} in <scene>")

    def defaults(self) -> None:
        """Mitsuba's default sensor and integrator where the file gives none."""
        root = self.doc.root
        if not self.sensor_seen:
            self.ctx.warnings.append(f"{self.ctx.file}: no <sensor>: Mitsuba's default camera (at the origin, looking along +z)")
            self.builder.sensor(Node("sensor", {"type": "perspective"}, root.line))
        if not self.integrator_seen:
            self.builder.integrator(Node("integrator", {"type": "path"}, root.line))


def parse_xml_scene(ctx: LoadContext, params: dict | None = None) -> model.Scene:
    """Parses the Mitsuba XML file `ctx.file`; `params` override its `<default>` values."""
    user_params = {str(k): v for k, v in (params or {}).items()}
    doc = XmlDocument(ctx, parse_tree(ctx))
    _check_root(doc)
    doc.substitute(user_params)
    doc.index_ids(doc.root)
    scene = model.Scene(name=ctx.file.stem)
    top = _TopLevel(doc, SceneBuilder(doc, scene))
    for child in doc.root.children:
        top.element(child)
    top.defaults()
    ctx.warnings[:] = list(dict.fromkeys(ctx.warnings))
    return scene
