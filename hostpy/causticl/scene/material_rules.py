"""What causticl cannot take of a material that Mitsuba 3 accepts, and on which materials SMS
may not walk: the rules the loaders (which give the line) and the model checks
(causticl.scene.checks, for the Python API) share.
"""

from __future__ import annotations

# A manifold walk solves through a surface that reflects or refracts all the light smoothly, so
# that the chain's directions are the surface's to choose. Plastic, smooth or rough, reflects
# part of the light and scatters the rest; a thin dielectric reflects part and lets the rest through unbent, so it
# focuses nothing and SMS treats it as an obstacle (the path tracer carries the light through it).
_NOT_CASTERS = {
    "plastic": "which SMS cannot walk through (it is a receiver: drop the tag or give the shape a conductor or dielectric)",
    "roughplastic": "which SMS cannot walk through (it is a receiver: drop the tag or give the shape a conductor or dielectric)",
    "thindielectric": ("which lets light through without bending it, so no manifold walk solves through it (the path tracer "
                       "carries the light it passes: drop the tag, or model the glass as a closed dielectric shape)"),
}


def caster_refusal(mat) -> str:
    """Why SMS may not walk on a material of _NOT_CASTERS or a bump-mapped one, for a message
    that goes on from 'its material is '."""
    if mat.bumpmap is not None:
        at = f" (<bsdf type='bumpmap'> at {mat.bumpmap.source})" if mat.bumpmap.source else ""
        return (f"a bump-mapped {mat.kind}{at}, which SMS does not walk through: a bump map's normal jumps at every texel edge "
                "and the walk has no derivatives of it (drop the tag: the path tracer renders the light it focuses)")
    return f"{mat.kind}, {_NOT_CASTERS[mat.kind]}"


def bumpmap_problem(m) -> tuple[str, str] | None:
    """(field, why) where a bump-mapped material is one causticl cannot render as Mitsuba 3 does
    (the loaders give the field's line)."""
    if m.bumpmap is None:
        return None
    if m.normalmap is not None:
        return "normalmap", "has both a bump map and a normal map: one tilt of the shading frame per material is supported"
    if m.is_rough and m.alpha_u != m.alpha_v:
        return "alpha_u", (f"alpha_u {m.alpha_u:g} and alpha_v {m.alpha_v:g} differ under a bump map: Mitsuba 3's bumpmap builds the tilted "
                           "frame's tangent from vectors of two coordinate systems, so an anisotropic lobe has no defined orientation (give alpha)")
    return None


def roughplastic_problem(m) -> tuple[str, str] | None:
    """(field, why) where a rough plastic breaks Mitsuba 3's rules for it: its roughness is
    isotropic and its coating must change the index (the loaders give the field's line)."""
    if m.kind != "roughplastic":
        return None
    if m.alpha_u != m.alpha_v:
        return "alpha_u", f"alpha_u {m.alpha_u:g} and alpha_v {m.alpha_v:g} differ: a rough plastic's roughness is isotropic (give alpha)"
    if m.int_ior == m.ext_ior:
        return "int_ior", f"int_ior and ext_ior are both {m.int_ior:g}: a rough plastic's coating must change the index"
    return None
