"""`causticl render` of one scene file that uses every Mitsuba 3 plugin added for scenes as users
bring them (plastic, roughplastic, thindielectric, twosided, bumpmap, cube, shapegroup and
instance, spot, envmap): the command exits 0 and writes a finite, lit image of the asked size.
Their agreement with Mitsuba 3 is tested per plugin in tests/integrators/ and tests/scene/."""

import numpy as np
import pytest
from envmaps import write_height_map, write_map
from mitsuba_oracle import scene_header, write


def test_causticl_render_of_a_scene_with_every_added_plugin(tmp_path):
    from causticl.commands.cli import main as cli_main
    from causticl.imageio import read_image

    pytest.importorskip("OpenImageIO")
    write_height_map(tmp_path / "h.png", 8, seed=1)
    sky = np.ones((8, 16, 3), np.float32) * np.linspace(0.2, 1.0, 8, dtype=np.float32)[:, None, None]
    write_map(tmp_path / "sky.exr", sky)
    text = scene_header(12, 8, fov=50, lookat='origin="0, 2, 5" target="0, 0.5, 0"') + """
    <shape type="rectangle">
        <transform name="to_world"><scale value="4"/><rotate x="1" angle="-90"/></transform>
        <bsdf type="bumpmap"><texture type="bitmap"><string name="filename" value="h.png"/><boolean name="raw" value="true"/></texture>
            <float name="scale" value="0.1"/>
            <bsdf type="roughplastic"><float name="alpha" value="0.2"/></bsdf>
        </bsdf>
    </shape>
    <shape type="rectangle">
        <transform name="to_world"><scale value="0.6"/><translate x="-1" y="0.8"/></transform>
        <bsdf type="thindielectric"/>
    </shape>
    <shape type="rectangle">
        <transform name="to_world"><scale value="0.5"/><rotate y="1" angle="150"/><translate x="1.2" y="0.6"/></transform>
        <bsdf type="twosided"><bsdf type="conductor"/></bsdf>
    </shape>
    <shape type="shapegroup" id="ball">
        <shape type="sphere"><float name="radius" value="0.3"/><bsdf type="plastic"/></shape>
    </shape>
    <shape type="instance"><ref id="ball"/><transform name="to_world"><translate y="0.3"/></transform></shape>
    <shape type="instance"><ref id="ball"/><transform name="to_world"><translate x="0.7" y="0.3" z="0.8"/></transform></shape>
    <shape type="cube">
        <transform name="to_world"><scale value="0.1"/><translate x="-0.5" y="2" z="1"/></transform>
        <emitter type="area"><rgb name="radiance" value="5"/></emitter>
    </shape>
    <emitter type="spot">
        <transform name="to_world"><lookat origin="0, 3, 1" target="0, 0, 0" up="0, 0, 1"/></transform>
        <rgb name="intensity" value="10"/>
    </emitter>
    <emitter type="envmap"><string name="filename" value="sky.exr"/><float name="scale" value="0.5"/></emitter>
</scene>
"""
    path = write(tmp_path, "plugins.xml", text)
    out = tmp_path / "plugins.exr"
    assert cli_main(["render", str(path), "--spp", "2", "-o", str(out), "--quiet"]) == 0
    img = read_image(out)
    assert img.shape == (8, 12, 3) and np.isfinite(img).all() and img.mean() > 0.05
