<?xml version="1.0" encoding="utf-8"?>
<!--
    Brighter caustics: scenes/caustics.xml with a light of a quarter of the area at four
    times the radiance (the same power). The paths through the glass that find the lamp
    are rarer and four times brighter, so the fireflies are heavier-tailed: two 4096-spp
    references differ by 1.7 Delta E_L (1.2 on caustics.xml), and the distance falls like
    spp^-0.2. Parameters as scenes/cornell-box.xml (res, spp, max_depth).
-->
<scene version="3.0.0">
    <default name="res" value="128"/>
    <default name="spp" value="64"/>
    <default name="max_depth" value="8"/>

    <integrator type="path" id="integrator">
        <integer name="max_depth" value="$max_depth"/>
    </integrator>

    <sensor type="perspective" id="sensor">
        <string name="fov_axis" value="smaller"/>
        <float name="fov" value="39.3"/>
        <transform name="to_world">
            <lookat origin="0, 0, 3.9" target="0, 0, 0" up="0, 1, 0"/>
        </transform>
        <sampler type="independent">
            <integer name="sample_count" value="$spp"/>
        </sampler>
        <film type="hdrfilm">
            <integer name="width" value="$res"/>
            <integer name="height" value="$res"/>
            <string name="pixel_format" value="rgb"/>
            <string name="component_format" value="float32"/>
            <rfilter type="box"/>
        </film>
    </sensor>
    <bsdf type="diffuse" id="grey"><rgb name="reflectance" value="0.6, 0.6, 0.6"/></bsdf>
    <bsdf type="diffuse" id="warm"><rgb name="reflectance" value="0.7, 0.45, 0.3"/></bsdf>
    <bsdf type="dielectric" id="glass"><float name="int_ior" value="1.5"/></bsdf>
    <bsdf type="roughconductor" id="metal">
        <string name="material" value="Au"/>
        <float name="alpha" value="0.08"/>
    </bsdf>
    <shape type="rectangle" id="light">
        <transform name="to_world"><scale value="0.09, 0.09, 0.09"/><rotate x="1" angle="90"/><translate value="0, 0.99, 0"/></transform>
        <ref id="grey"/>
        <emitter type="area"><rgb name="radiance" value="120, 112, 96"/></emitter>
    </shape>
    <shape type="rectangle" id="floor">
        <transform name="to_world"><rotate x="1" angle="-90"/><translate value="0, -1, 0"/></transform>
        <ref id="grey"/>
    </shape>
    <shape type="rectangle" id="ceiling">
        <transform name="to_world"><rotate x="1" angle="90"/><translate value="0, 1, 0"/></transform>
        <ref id="grey"/>
    </shape>
    <shape type="rectangle" id="back">
        <transform name="to_world"><translate value="0, 0, -1"/></transform>
        <ref id="grey"/>
    </shape>
    <shape type="rectangle" id="left-wall">
        <transform name="to_world"><rotate y="1" angle="90"/><translate value="-1, 0, 0"/></transform>
        <ref id="warm"/>
    </shape>
    <shape type="rectangle" id="right-wall">
        <transform name="to_world"><rotate y="1" angle="-90"/><translate value="1, 0, 0"/></transform>
        <ref id="grey"/>
    </shape>
    <shape type="sphere" id="glass-sphere">
        <point name="center" value="-0.4, -0.6, 0.1"/><float name="radius" value="0.4"/>
        <ref id="glass"/>
    </shape>
    <shape type="sphere" id="metal-sphere">
        <point name="center" value="0.45, -0.65, -0.3"/><float name="radius" value="0.35"/>
        <ref id="metal"/>
    </shape>
</scene>
