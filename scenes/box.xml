<?xml version="1.0" encoding="utf-8"?>
<!-- A diffuse box lit by a square area light in its ceiling, with a diffuse sphere: the plain
     path-tracing test scene (no specular caster). Renders the same in Mitsuba 3. -->
<scene version="3.0.0">
    <default name="spp" value="64"/>
    <default name="res" value="128"/>
    <integrator type="path">
        <integer name="max_depth" value="8"/>
    </integrator>
    <sensor type="perspective">
        <float name="fov" value="40"/>
        <string name="fov_axis" value="x"/>
        <transform name="to_world">
            <lookat origin="0, 1, 3.9" target="0, 1, 0" up="0, 1, 0"/>
        </transform>
        <sampler type="independent">
            <integer name="sample_count" value="$spp"/>
        </sampler>
        <film type="hdrfilm">
            <integer name="width" value="$res"/>
            <integer name="height" value="$res"/>
            <rfilter type="box"/>
        </film>
    </sensor>
    <bsdf type="diffuse" id="white"><rgb name="reflectance" value="0.73, 0.72, 0.70"/></bsdf>
    <bsdf type="diffuse" id="red"><rgb name="reflectance" value="0.63, 0.07, 0.05"/></bsdf>
    <bsdf type="diffuse" id="green"><rgb name="reflectance" value="0.12, 0.45, 0.09"/></bsdf>
    <!-- floor y=0, ceiling y=2, back z=-1, left x=-1, right x=1 -->
    <shape type="rectangle">
        <transform name="to_world"><rotate x="1" angle="-90"/><translate y="0"/></transform>
        <ref id="white"/>
    </shape>
    <shape type="rectangle">
        <transform name="to_world"><rotate x="1" angle="90"/><translate y="2"/></transform>
        <ref id="white"/>
    </shape>
    <shape type="rectangle">
        <transform name="to_world"><translate y="1" z="-1"/></transform>
        <ref id="white"/>
    </shape>
    <shape type="rectangle">
        <transform name="to_world"><rotate y="1" angle="90"/><translate x="-1" y="1"/></transform>
        <ref id="red"/>
    </shape>
    <shape type="rectangle">
        <transform name="to_world"><rotate y="1" angle="-90"/><translate x="1" y="1"/></transform>
        <ref id="green"/>
    </shape>
    <shape type="sphere">
        <point name="center" x="0.3" y="0.4" z="-0.2"/>
        <float name="radius" value="0.4"/>
        <ref id="white"/>
    </shape>
    <shape type="rectangle">
        <transform name="to_world"><scale value="0.25"/><rotate x="1" angle="90"/><translate y="1.99"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0"/></bsdf>
        <emitter type="area"><rgb name="radiance" value="17, 12, 4"/></emitter>
    </shape>
</scene>
