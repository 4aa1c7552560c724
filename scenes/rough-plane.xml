<?xml version="1.0" encoding="utf-8"?>
<!-- A rough (Beckmann, alpha 0.15) gold plane standing on a diffuse floor, reflecting a large
     square light into a soft caustic: glossy transport where path tracing converges quickly.
     Renders the same in Mitsuba 3. -->
<scene version="3.0.0">
    <default name="spp" value="64"/>
    <default name="width" value="96"/>
    <default name="height" value="72"/>
    <default name="alpha" value="0.15"/>
    <integrator type="path">
        <integer name="max_depth" value="6"/>
    </integrator>
    <sensor type="perspective">
        <float name="fov" value="40"/>
        <string name="fov_axis" value="x"/>
        <transform name="to_world">
            <lookat origin="-2, 9, 12" target="-1, 1.5, 0" up="0, 1, 0"/>
        </transform>
        <sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>
        <film type="hdrfilm">
            <integer name="width" value="$width"/>
            <integer name="height" value="$height"/>
            <rfilter type="box"/>
        </film>
    </sensor>
    <shape type="rectangle">
        <transform name="to_world"><scale value="20"/><rotate x="1" angle="-90"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.5"/></bsdf>
        <boolean name="caustic_receiver" value="true"/>
    </shape>
    <shape type="rectangle">
        <transform name="to_world">
            <scale x="3" y="2"/>
            <rotate y="1" angle="-30"/>
            <translate y="2"/>
        </transform>
        <bsdf type="roughconductor">
            <string name="material" value="Au"/>
            <float name="alpha" value="$alpha"/>
            <string name="distribution" value="beckmann"/>
        </bsdf>
        <boolean name="caustic_caster_single" value="true"/>
    </shape>
    <shape type="rectangle">
        <transform name="to_world">
            <scale value="1.5"/>
            <rotate x="1" angle="180"/>
            <translate x="-4" y="6" z="8"/>
        </transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0"/></bsdf>
        <emitter type="area">
            <rgb name="radiance" value="40"/>
            <boolean name="caustic_emitter_single" value="true"/>
        </emitter>
    </shape>
</scene>
