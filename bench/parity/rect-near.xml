<?xml version="1.0" encoding="utf-8"?>
<!-- A large rectangle light low over a diffuse floor, a diffuse sphere and a rough gold plate:
     most points see it at a wide angle, where the area density's cos / d^2 varies strongly
     across it and sampling its solid angle lowers the variance of next-event estimation. -->
<scene version="3.0.0">
    <default name="spp" value="64"/>
    <default name="width" value="64"/>
    <default name="height" value="48"/>
    <integrator type="path">
        <integer name="max_depth" value="6"/>
    </integrator>
    <sensor type="perspective">
        <float name="fov" value="50"/>
        <string name="fov_axis" value="x"/>
        <transform name="to_world">
            <lookat origin="0, 2.6, 4.2" target="0, 0.2, -0.3" up="0, 1, 0"/>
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
        <point name="center" x="-1.1" y="0.35" z="0.5"/>
        <float name="radius" value="0.35"/>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.3, 0.5, 0.7"/></bsdf>
    </shape>
    <shape type="rectangle">
        <transform name="to_world"><scale x="0.6" y="0.45"/><rotate x="1" angle="-90"/><translate x="1.0" y="0.01" z="0.7"/></transform>
        <bsdf type="roughconductor"><string name="material" value="Au"/><float name="alpha" value="0.15"/></bsdf>
    </shape>
    <shape type="rectangle">
        <transform name="to_world">
            <scale x="1.3" y="0.7"/><rotate x="1" angle="70"/><rotate y="1" angle="15"/><translate x="0.1" y="0.5" z="-0.7"/>
        </transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0"/></bsdf>
        <emitter type="area"><rgb name="radiance" value="3, 2.7, 2.2"/></emitter>
    </shape>
</scene>
