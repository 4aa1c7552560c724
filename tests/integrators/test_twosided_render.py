"""Mitsuba 3's `twosided` over every BSDF kind it allows there (those without transmission:
diffuse, conductor, roughconductor, plastic, roughplastic), seen from the back: five panels whose
normals face away from the camera, one of each kind, rendered by the path tracer and by Mitsuba 3
from the same file. Each panel's column of the image must agree (a panel rendered one-sided
would be black). The loader follows Mitsuba's rule on transmissive BSDFs: refused unless
allow_transmission, and then only a thin dielectric, which is the same from both sides."""

from __future__ import annotations

import numpy as np
import pytest

from causticl.errors import InputError
from causticl.scene import load_scene

from mitsuba_oracle import scene_header, write

W, H = 60, 16
PANELS = {
    "diffuse": '<bsdf type="diffuse"><rgb name="reflectance" value="0.6, 0.6, 0.3"/></bsdf>',
    "conductor": '<bsdf type="conductor"><string name="material" value="Cu"/></bsdf>',
    "roughconductor": '<bsdf type="roughconductor"><string name="material" value="Au"/><string name="distribution" value="ggx"/><float name="alpha" value="0.3"/></bsdf>',
    "plastic": '<bsdf type="plastic"><rgb name="diffuse_reflectance" value="0.2, 0.5, 0.8"/><float name="int_ior" value="1.5"/></bsdf>',
    "roughplastic": '<bsdf type="roughplastic"><rgb name="diffuse_reflectance" value="0.7, 0.4, 0.2"/><string name="distribution" value="ggx"/><float name="alpha" value="0.2"/></bsdf>',
}


def panel_scene(twosided: bool = True) -> str:
    """The panels in a row, each tilted 20 degrees down and turned to show the camera its back,
    a gray floor below, a light above and behind the camera, and a dim sky."""
    shapes = []
    for i, bsdf in enumerate(PANELS.values()):
        b = f'<bsdf type="twosided">{bsdf}</bsdf>' if twosided else bsdf
        shapes.append(f"""
    <shape type="rectangle">
        <transform name="to_world"><scale x="0.42" y="0.6"/><rotate y="1" angle="180"/><rotate x="1" angle="20"/><translate x="{(i - 2) * 1.0}"/></transform>
        {b}
    </shape>""")
    return scene_header(W, H, fov=70, lookat='origin="0, 0.2, 3" target="0, 0, 0"') + "".join(shapes) + """
    <shape type="rectangle">
        <transform name="to_world"><scale value="4"/><rotate x="1" angle="-90"/><translate y="-0.8"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.5"/></bsdf>
    </shape>
    <shape type="rectangle">
        <transform name="to_world"><scale value="0.8"/><rotate x="1" angle="120"/><translate y="2.5" z="3.5"/></transform>
        <emitter type="area"><rgb name="radiance" value="12"/></emitter>
    </shape>
    <emitter type="constant"><rgb name="radiance" value="0.2"/></emitter>
</scene>
"""


def test_every_twosided_kind_seen_from_the_back_agrees_with_mitsuba(tmp_path, cl_device):
    pytest.importorskip("mitsuba")
    from mitsuba_oracle import assert_agrees, pt_agreement, region_means, render_mitsuba

    path = write(tmp_path, "twosided.xml", panel_scene())
    assert [m.twosided for m in load_scene(path).materials[:5]] == [True] * 5
    a, ours, theirs = pt_agreement(path, "twosided pt", cl_device, runs=6, seed=300, block=4)
    assert a["nonfinite"] == 0
    assert_agrees(a, 0.01)
    # Each panel fills the middle of its fifth of the image, in the rows above the floor's horizon.
    one_sided = render_mitsuba(write(tmp_path, "onesided.xml", panel_scene(twosided=False)), 64, seed=0, width=str(W), height=str(H))
    for i, kind in enumerate(PANELS):
        mask = np.zeros((H, W), bool)
        mask[3:11, i * W // 5 + 3:(i + 1) * W // 5 - 3] = True
        mean_a, mean_b, se = region_means(ours, theirs, mask)
        dark = one_sided.mean(axis=-1)[mask].mean()
        print(f"  {kind}: causticl {mean_a:.4f}, Mitsuba {mean_b:.4f}, ratio {mean_a / mean_b:.4f} (se {se / mean_b:.4f}); one-sided {dark:.4f}")
        assert mean_b > 2.0 * dark, kind  # the panel's back is lit only through twosided
        assert abs(mean_a - mean_b) < 4.0 * se + 1e-4, kind
        assert abs(mean_a / mean_b - 1.0) < 0.03, kind


@pytest.mark.parametrize("kind", ["dielectric", "roughdielectric", "thindielectric"])
def test_twosided_around_a_transmissive_bsdf_is_mitsubas_error(tmp_path, kind):
    xml = f"""<scene version="3.0.0">
<shape type="sphere">
<bsdf type="twosided">
<bsdf type="{kind}"/>
</bsdf>
</shape>
</scene>
"""
    with pytest.raises(InputError) as err:
        load_scene(write(tmp_path, "t.xml", xml))
    msg = str(err.value)
    assert "\n" not in msg and "t.xml:3:" in msg and "without transmission" in msg and "allow_transmission" in msg, msg


def test_allow_transmission_takes_a_thin_dielectric_only(tmp_path):
    xml = """<scene version="3.0.0">
<shape type="sphere">
<bsdf type="twosided">
<boolean name="allow_transmission" value="true"/>
<bsdf type="{kind}"/>
</bsdf>
</shape>
</scene>
"""
    sc = load_scene(write(tmp_path, "ok.xml", xml.format(kind="thindielectric")))
    assert sc.materials[0].kind == "thindielectric" and sc.materials[0].twosided
    for kind in ("dielectric", "roughdielectric"):
        with pytest.raises(InputError, match=rf"bad.xml:4: .*allow_transmission.*twosided {kind} is not supported"):
            load_scene(write(tmp_path, "bad.xml", xml.format(kind=kind)))


def test_two_nested_bsdfs_are_a_one_line_error(tmp_path):
    xml = """<scene version="3.0.0">
<shape type="sphere">
<bsdf type="twosided">
<bsdf type="diffuse"/><bsdf type="roughplastic"/>
</bsdf>
</shape>
</scene>
"""
    with pytest.raises(InputError, match=r"t.xml:3: <bsdf type='twosided'> with 2 nested BSDFs: only one"):
        load_scene(write(tmp_path, "t.xml", xml))
