<?xml version="1.0" encoding="utf-8"?>
<!-- A glass sphere resting on a diffuse floor under a large square light: its caustic is a
     two-vertex chain on one shape (enter and leave the sphere). Path tracing converges on it in
     seconds at low resolution. Renders the same in Mitsuba 3. -->
<scene version="3.0.0">
    <default name="spp" value="64"/>
    <default name="width" value="96"/>
    <default name="height" value="72"/>
    <integrator type="path">
        <integer name="max_depth" value="8"/>
    </integrator>
    <sensor type="perspective">
        <float name="fov" value="35"/>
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
        <transform name="to_world"><scale value="10"/><rotate x="1" angle="-90"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.6"/></bsdf>
        <boolean name="caustic_receiver" value="true"/>
    </shape>
    <shape type="sphere">
        <point name="center" x="0" y="1" z="0"/>
        <float name="radius" value="1"/>
        <bsdf type="dielectric">
            <float name="int_ior" value="1.5"/>
            <float name="ext_ior" value="1.0"/>
        </bsdf>
        <boolean name="caustic_caster_multi" value="true"/>
    </shape>
    <shape type="rectangle">
        <transform name="to_world">
            <scale value="0.6"/>
            <rotate x="1" angle="90"/>
            <translate x="0.8" y="5" z="-0.4"/>
        </transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0"/></bsdf>
        <emitter type="area">
            <rgb name="radiance" value="60"/>
            <boolean name="caustic_emitter_multi" value="true"/>
        </emitter>
    </shape>
</scene>
