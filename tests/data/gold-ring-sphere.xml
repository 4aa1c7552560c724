<?xml version="1.0" encoding="utf-8"?>
<!-- The built-in gold-ring with its square light replaced by a small sphere emitter: the
     far-from-the-origin tests translate it by 1e3 .. 1e5. -->
<scene version="3.0.0">
    <default name="spp" value="16"/>
    <default name="width" value="48"/>
    <default name="height" value="36"/>
    <integrator type="path">
        <integer name="max_depth" value="6"/>
    </integrator>
    <sensor type="perspective">
        <float name="fov" value="32"/>
        <string name="fov_axis" value="x"/>
        <transform name="to_world">
            <lookat origin="0, 26, 22" target="0, 0, 0" up="0, 1, 0"/>
        </transform>
        <sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>
        <film type="hdrfilm">
            <integer name="width" value="$width"/>
            <integer name="height" value="$height"/>
            <rfilter type="box"/>
        </film>
    </sensor>
    <shape type="rectangle">
        <transform name="to_world"><scale value="30"/><rotate x="1" angle="-90"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.5, 0.5, 0.55"/></bsdf>
        <boolean name="caustic_receiver" value="true"/>
    </shape>
    <shape type="cylinder">
        <transform name="to_world">
            <scale x="8" y="8" z="3"/>
            <rotate x="1" angle="-90"/>
            <rotate y="1" angle="140"/>
        </transform>
        <bsdf type="twosided"><bsdf type="conductor"><string name="material" value="Au"/></bsdf></bsdf>
        <boolean name="caustic_caster_single" value="true"/>
    </shape>
    <shape type="sphere">
        <point name="center" x="-12" y="14" z="10"/>
        <float name="radius" value="1"/>
        <bsdf type="diffuse"><rgb name="reflectance" value="0"/></bsdf>
        <emitter type="area">
            <rgb name="radiance" value="240"/>
            <boolean name="caustic_emitter_single" value="true"/>
        </emitter>
    </shape>
</scene>
