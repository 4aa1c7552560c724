<?xml version="1.0" encoding="utf-8"?>
<!-- Spot light through a thin pane: a spot (cutoff 30 degrees) lights the floor through a
     thindielectric window and a polished copper sphere beside it. -->
<scene version="3.0.0">
    <default name="spp" value="64"/>
    <default name="width" value="64"/>
    <default name="height" value="48"/>
    <integrator type="path">
        <integer name="max_depth" value="8"/>
    </integrator>
    <sensor type="perspective">
        <float name="fov" value="45"/>
        <string name="fov_axis" value="x"/>
        <transform name="to_world">
            <lookat origin="0, 3, 6" target="0, 0.5, 0" up="0, 1, 0"/>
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
            <scale x="1.2" y="0.8" z="1"/>
            <rotate x="1" angle="90"/>
            <translate x="-0.5" y="1.5" z="0"/>
        </transform>
        <bsdf type="thindielectric"><float name="int_ior" value="1.5"/></bsdf>
    </shape>
    <shape type="sphere">
        <point name="center" x="1.3" y="0.5" z="0.3"/>
        <float name="radius" value="0.5"/>
        <bsdf type="conductor"><string name="material" value="Cu"/></bsdf>
    </shape>
    <emitter type="spot">
        <transform name="to_world"><lookat origin="-0.5, 4, 0.5" target="0, 0, 0" up="0, 0, 1"/></transform>
        <rgb name="intensity" value="30"/>
        <float name="cutoff_angle" value="30"/>
    </emitter>
</scene>
