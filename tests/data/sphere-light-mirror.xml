<?xml version="1.0" encoding="utf-8"?>
<!-- A small sphere emitter (radius 0.4, about 8 units from the scene) over a rough aluminium
     mirror (GGX, alpha 0.08) and a diffuse floor: the light-sampling variance scene of
     the variance-parity suite of bench/pt_throughput.py. Renders the same in Mitsuba 3. -->
<scene version="3.0.0">
    <default name="spp" value="256"/>
    <default name="width" value="64"/>
    <default name="height" value="48"/>
    <integrator type="path">
        <integer name="max_depth" value="6"/>
    </integrator>
    <sensor type="perspective">
        <float name="fov" value="40"/>
        <string name="fov_axis" value="x"/>
        <transform name="to_world">
            <lookat origin="0, 6, 12" target="0, 0.5, 0" up="0, 1, 0"/>
        </transform>
        <sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>
        <film type="hdrfilm">
            <integer name="width" value="$width"/>
            <integer name="height" value="$height"/>
            <rfilter type="box"/>
        </film>
    </sensor>
    <shape type="rectangle">
        <transform name="to_world"><scale value="10"/><rotate x="1" angle="-90"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.6, 0.6, 0.6"/></bsdf>
    </shape>
    <shape type="rectangle">
        <transform name="to_world">
            <scale x="3" y="2" z="1"/>
            <rotate x="1" angle="-60"/>
            <translate x="0" y="1.8" z="-2"/>
        </transform>
        <bsdf type="roughconductor">
            <string name="material" value="Al"/>
            <string name="distribution" value="ggx"/>
            <float name="alpha" value="0.08"/>
        </bsdf>
    </shape>
    <shape type="sphere">
        <point name="center" x="3" y="7" z="3"/>
        <float name="radius" value="0.4"/>
        <bsdf type="diffuse"><rgb name="reflectance" value="0"/></bsdf>
        <emitter type="area">
            <rgb name="radiance" value="60"/>
        </emitter>
    </shape>
</scene>
