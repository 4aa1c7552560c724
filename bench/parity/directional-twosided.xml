<?xml version="1.0" encoding="utf-8"?>
<!-- Sun through a two-sided leaf: a directional light over a tilted twosided diffuse card (lit
     on one face, seen on the other) and a twosided rough gold plate. -->
<scene version="3.0.0">
    <default name="spp" value="64"/>
    <default name="width" value="64"/>
    <default name="height" value="48"/>
    <integrator type="path">
        <integer name="max_depth" value="6"/>
    </integrator>
    <sensor type="perspective">
        <float name="fov" value="45"/>
        <string name="fov_axis" value="x"/>
        <transform name="to_world">
            <lookat origin="0, 2.5, 6" target="0, 0.5, 0" up="0, 1, 0"/>
        </transform>
        <sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>
        <film type="hdrfilm">
            <integer name="width" value="$width"/>
            <integer name="height" value="$height"/>
            <rfilter type="box"/>
        </film>
    </sensor>
    <shape type="rectangle">
        <transform name="to_world"><scale value="8"/><rotate x="1" angle="-90"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.6"/></bsdf>
    </shape>
    <shape type="rectangle">
        <transform name="to_world">
            <scale value="0.8"/>
            <rotate x="1" angle="-60"/>
            <rotate y="1" angle="160"/>
            <translate x="-0.8" y="1" z="0"/>
        </transform>
        <bsdf type="twosided">
            <bsdf type="diffuse"><rgb name="reflectance" value="0.2, 0.7, 0.3"/></bsdf>
        </bsdf>
    </shape>
    <shape type="rectangle">
        <transform name="to_world">
            <scale value="0.6"/>
            <rotate x="1" angle="-70"/>
            <rotate y="1" angle="-30"/>
            <translate x="1.2" y="0.8" z="0"/>
        </transform>
        <bsdf type="twosided">
            <bsdf type="roughconductor">
                <string name="material" value="Au"/>
                <float name="alpha" value="0.15"/>
            </bsdf>
        </bsdf>
    </shape>
    <emitter type="directional">
        <vector name="direction" x="0.4" y="-1" z="-0.6"/>
        <rgb name="irradiance" value="3"/>
    </emitter>
</scene>
