"""Mitsuba 3's instancing in XML scene files: `<shape type="shapegroup" id>` holds shapes that
render only through `<shape type="instance">` elements, each a `<ref>` to a group and its own
to_world.

causticl flattens it: every instance becomes copies of its group's shapes, placed by
instance to_world @ shape to_world and built by the ordinary shape builder, so a copy is a plain
shape to the kernels, which have no instance level. Meshes are then transformed vertex by vertex
and analytic shapes go through the placement helpers, which refuse what they cannot represent
(an instance that scales a sphere non-uniformly). The copies of one member share its BSDF, as
Mitsuba's instances share the group's materials.

What Mitsuba 3 refuses (render/shapegroup.cpp, shapes/instance.cpp) is refused here too, as
the same kind of one-line error: an emitter in a group, a group or an instance in a group, any
other object in a group, an instance without a shapegroup or with more than one, or whose
`<ref>` names something else. Mitsuba ignores a group's to_world; so does causticl, with a
warning, because the file's author most likely meant it to apply.

Caustic roles: the `caustic_*` flags an instance gives apply to all its copies, overriding the
members' own; a flag the instance does not give is the member's (or inferred, as for any shape).
Per-instance roles are what instancing adds: one instance near the light a caster, the others
not, while the members' flags stay the default of every instance.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from causticl.scene.formats.mitsuba_tree import PLUGIN_TAGS, Node, Props, XmlDocument

ROLE_PROPS = ("caustic_caster_single", "caustic_caster_multi", "caustic_bouncer", "caustic_receiver")


@dataclass(frozen=True)
class InstanceCopy:
    """One shapegroup member as one instance places it."""

    to_world: np.ndarray  # the instance's; the member's own is applied first
    name: str  # "<instance>/<member>": unique, since ids are unique in a document
    material_name: str  # "<group>/<member>": the member's BSDF, shared by all its copies
    line: int  # the instance's line: errors about the composed placement name it
    instance_desc: str
    roles: dict[str, bool]  # the caustic_* flags the instance gives

    def desc(self, member: Node) -> str:
        return f"{member.desc()} (line {member.line}) of {self.instance_desc}"


class Instancing:
    """The shapegroups of a document, checked once each, and the instances flattened into
    copies that `build_shape(member, copy)` adds to the scene."""

    def __init__(self, doc: XmlDocument, build_shape: Callable[[Node, InstanceCopy], None]):
        self.doc, self.ctx = doc, doc.ctx
        self.build_shape = build_shape
        self.members: dict[int, list[Node]] = {}  # by id() of the group's node
        self.instances = 0

    def group(self, node: Node) -> list[Node]:
        """The member shapes of a shapegroup, after Mitsuba 3's checks."""
        key = id(node)
        if key in self.members:
            return self.members[key]
        self.doc.check_attrs(node, {"type", "id"})
        desc = self._group_desc(node)
        members = []
        for child in node.children:
            target = self.doc.lookup(child) if child.tag == "ref" else child
            if child.tag == "transform" and child.attrs.get("name") == "to_world":
                self.ctx.warnings.append(f"{self.ctx.where(child.line)}: {desc}: to_world is ignored, as Mitsuba 3 ignores it (place the group with its instances' to_world)")
            elif child.attrs.get("name") in ROLE_PROPS:
                raise self.ctx.error(child.line, f"{desc}: caustic_* flags go on its shapes or on its instances, not on the group")
            elif target.tag != "shape":
                raise self.ctx.error(child.line, f"{target.desc()} inside {desc}: a shapegroup holds only shapes (as in Mitsuba 3)")
            else:
                self._check_member(target, child.line, desc)
                members.append(target)
        self.members[key] = members
        return members

    def _group_desc(self, node: Node) -> str:
        gid = node.attrs.get("id")
        return f"<shape type='shapegroup' id='{gid}'>" if gid else "<shape type='shapegroup'>"

    def _check_member(self, member: Node, line: int, desc: str) -> None:
        kind = member.attrs.get("type")
        if kind == "shapegroup":
            raise self.ctx.error(line, f"{member.desc()} inside {desc}: Mitsuba 3 does not nest shapegroups")
        if kind == "instance":
            raise self.ctx.error(line, f"{member.desc()} inside {desc}: Mitsuba 3 does not nest instancing (instance the inner group's shapes directly)")
        for c in member.children:
            target = self.doc.lookup(c) if c.tag == "ref" else c
            if target.tag == "emitter":
                raise self.ctx.error(c.line, f"{target.desc()} on {member.desc()} inside {desc}: Mitsuba 3 does not instance emitters (make the light a shape of its own)")

    def instance(self, node: Node) -> None:
        """Adds the copies of the referenced group's shapes, placed by the instance's to_world."""
        self.doc.check_attrs(node, {"type", "id"})
        group = self._referenced_group(node)
        p = Props(self.doc, node)
        p.children("shape")  # the group, read above
        m = p.transform("to_world")
        roles = {n: v for n in ROLE_PROPS if (v := p.bool(n)) is not None}
        p.finish()
        name = node.attrs.get("id") or self._unused(f"instance_{self.instances}")
        self.instances += 1
        group_name = group.attrs["id"]  # a <ref> found it
        instance_desc = f"<shape type='instance' id='{name}'> (line {node.line})"
        for j, member in enumerate(self.group(group)):
            member_name = member.attrs.get("id") or self._unused(f"{member.attrs.get('type')}_{j}")
            self.build_shape(member, InstanceCopy(
                to_world=np.eye(4) if m is None else m, name=f"{name}/{member_name}",
                material_name=f"{group_name}/{member_name}", line=node.line,
                instance_desc=instance_desc, roles=roles,
            ))

    def _unused(self, name: str) -> str:
        """A generated name that no id of the document takes, so that copy names stay unique."""
        while name in self.doc.named:
            name += "'"
        return name

    def _referenced_group(self, node: Node) -> Node:
        """The one shapegroup the instance names with a <ref>; Mitsuba 3 takes nothing else there
        (its parser also fails on a group written inline)."""
        group = None
        for child in node.children:
            if child.tag != "ref":
                if child.tag in PLUGIN_TAGS:
                    raise self.ctx.error(child.line, f"{child.desc()} inside <shape type='instance'>: an instance takes only a <ref> to a shapegroup (the group's shapes carry the BSDFs)")
                continue
            target = self.doc.lookup(child)
            if target.tag != "shape" or target.attrs.get("type") != "shapegroup":
                raise self.ctx.error(child.line, f"<shape type='instance'>: <ref id='{child.attrs['id']}'> names {target.desc()} (line {target.line}), not a shapegroup")
            if group is not None:
                raise self.ctx.error(child.line, "<shape type='instance'>: only one shapegroup per instance")
            group = target
        if group is None:
            raise self.ctx.error(node.line, "<shape type='instance'> needs a <ref id='...'/> to a shapegroup")
        return group
