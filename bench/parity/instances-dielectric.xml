<?xml version="1.0" encoding="utf-8"?>
<!-- Instanced glass: three instances of one shape group (a glass sphere and a rough gold
     sphere) on a diffuse floor under a sphere light. -->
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
            <lookat origin="0, 3, 7" target="0, 0.5, 0" up="0, 1, 0"/>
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
    <shape type="shapegroup" id="pair">
        <shape type="sphere">
            <point name="center" x="0" y="0.5" z="0"/>
            <float name="radius" value="0.5"/>
            <bsdf type="dielectric"><float name="int_ior" value="1.33"/></bsdf>
        </shape>
        <shape type="sphere">
            <point name="center" x="0.7" y="0.25" z="0.5"/>
            <float name="radius" value="0.25"/>
            <bsdf type="roughconductor">
                <string name="material" value="Au"/>
                <float name="alpha" value="0.1"/>
            </bsdf>
        </shape>
    </shape>
    <shape type="instance"><ref id="pair"/><transform name="to_world"><translate x="-1.6"/></transform></shape>
    <shape type="instance"><ref id="pair"/></shape>
    <shape type="instance"><ref id="pair"/><transform name="to_world"><rotate y="1" angle="90"/><translate x="1.6"/></transform></shape>
    <shape type="sphere">
        <point name="center" x="0.5" y="4" z="1"/>
        <float name="radius" value="0.3"/>
        <emitter type="area"><rgb name="radiance" value="60"/></emitter>
    </shape>
</scene>
