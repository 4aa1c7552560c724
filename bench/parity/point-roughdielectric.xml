<?xml version="1.0" encoding="utf-8"?>
<!-- Point light through rough glass: a GGX rough dielectric sphere (alpha 0.2) on a diffuse
     floor; its glow on the floor comes through light sampling at the glass surface. -->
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
            <lookat origin="0, 3, 6" target="0, 0.7, 0" up="0, 1, 0"/>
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
        <point name="center" x="0" y="0.8" z="0"/>
        <float name="radius" value="0.8"/>
        <bsdf type="roughdielectric">
            <float name="alpha" value="0.2"/>
            <float name="int_ior" value="1.5"/>
        </bsdf>
    </shape>
    <emitter type="point">
        <point name="position" x="1" y="4" z="1"/>
        <rgb name="intensity" value="20"/>
    </emitter>
</scene>
