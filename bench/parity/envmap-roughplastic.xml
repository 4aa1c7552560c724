<?xml version="1.0" encoding="utf-8"?>
<!-- Image-based lighting: a lat-long environment map (sky.exr, written by
     bench/pt_throughput.py: a bright sun patch over a sky gradient) lights a rough plastic
     sphere and a glass sphere on a diffuse floor. -->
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
            <lookat origin="0, 2.5, 6" target="0, 0.6, 0" up="0, 1, 0"/>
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
    <shape type="sphere">
        <point name="center" x="-0.9" y="0.7" z="0"/>
        <float name="radius" value="0.7"/>
        <bsdf type="roughplastic">
            <rgb name="diffuse_reflectance" value="0.7, 0.6, 0.2"/>
            <float name="alpha" value="0.15"/>
        </bsdf>
    </shape>
    <shape type="sphere">
        <point name="center" x="0.9" y="0.7" z="0"/>
        <float name="radius" value="0.7"/>
        <bsdf type="dielectric"><float name="int_ior" value="1.5"/></bsdf>
    </shape>
    <emitter type="envmap">
        <string name="filename" value="sky.exr"/>
        <float name="scale" value="1.5"/>
    </emitter>
</scene>
