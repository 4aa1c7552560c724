<?xml version="1.0" encoding="utf-8"?>
<!-- A bump-mapped receiver: a glass sphere casts its caustic onto a floor whose diffuse
     surface is bump-mapped (bumps.png, written by bench/pt_throughput.py), under a square
     light. -->
<scene version="3.0.0">
    <default name="spp" value="64"/>
    <default name="width" value="64"/>
    <default name="height" value="48"/>
    <integrator type="path">
        <integer name="max_depth" value="8"/>
    </integrator>
    <sensor type="perspective">
        <float name="fov" value="40"/>
        <string name="fov_axis" value="x"/>
        <transform name="to_world">
            <lookat origin="0, 3.2, 5" target="0, 0.6, 0" up="0, 1, 0"/>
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
        <bsdf type="bumpmap">
            <texture type="bitmap">
                <string name="filename" value="bumps.png"/>
                <boolean name="raw" value="true"/>
            </texture>
            <float name="scale" value="0.3"/>
            <bsdf type="diffuse"><rgb name="reflectance" value="0.6"/></bsdf>
        </bsdf>
    </shape>
    <shape type="sphere">
        <point name="center" x="0" y="1" z="0"/>
        <float name="radius" value="1"/>
        <bsdf type="dielectric"><float name="int_ior" value="1.5"/></bsdf>
    </shape>
    <shape type="rectangle">
        <transform name="to_world">
            <scale value="0.6"/>
            <rotate x="1" angle="90"/>
            <translate x="0.8" y="5" z="-0.4"/>
        </transform>
        <emitter type="area"><rgb name="radiance" value="60"/></emitter>
    </shape>
</scene>
