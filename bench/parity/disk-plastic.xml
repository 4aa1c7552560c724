<?xml version="1.0" encoding="utf-8"?>
<!-- Disk emitter over plastic: a smooth plastic sphere (a Fresnel-weighted specular coat over a
     diffuse base) and a plastic floor under a small disk light. -->
<scene version="3.0.0">
    <default name="spp" value="64"/>
    <default name="width" value="64"/>
    <default name="height" value="48"/>
    <integrator type="path">
        <integer name="max_depth" value="6"/>
    </integrator>
    <sensor type="perspective">
        <float name="fov" value="40"/>
        <string name="fov_axis" value="x"/>
        <transform name="to_world">
            <lookat origin="0, 3, 6" target="0, 0.6, 0" up="0, 1, 0"/>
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
        <bsdf type="plastic"><rgb name="diffuse_reflectance" value="0.3, 0.5, 0.7"/></bsdf>
    </shape>
    <shape type="sphere">
        <point name="center" x="0" y="0.8" z="0"/>
        <float name="radius" value="0.8"/>
        <bsdf type="plastic">
            <rgb name="diffuse_reflectance" value="0.8, 0.2, 0.1"/>
            <float name="int_ior" value="1.6"/>
        </bsdf>
    </shape>
    <shape type="disk">
        <transform name="to_world">
            <scale value="0.5"/>
            <rotate x="1" angle="90"/>
            <translate x="1.2" y="3.5" z="0.5"/>
        </transform>
        <emitter type="area"><rgb name="radiance" value="20"/></emitter>
    </shape>
</scene>
