<?xml version="1.0" encoding="utf-8"?>
<!-- Uniform sky over metals: a constant environment lights rough aluminium and smooth silver
     spheres on a diffuse floor. -->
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
        <bsdf type="roughconductor">
            <string name="material" value="Al"/>
            <float name="alpha" value="0.25"/>
        </bsdf>
    </shape>
    <shape type="sphere">
        <point name="center" x="0.9" y="0.7" z="0"/>
        <float name="radius" value="0.7"/>
        <bsdf type="conductor"><string name="material" value="Ag"/></bsdf>
    </shape>
    <emitter type="constant"><rgb name="radiance" value="1"/></emitter>
</scene>
