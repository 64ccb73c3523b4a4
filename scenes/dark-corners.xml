<?xml version="1.0" encoding="utf-8"?>
<!--
    A small bright light and dark corners: a tiny spherical lamp high in one corner of a
    dim room. Most of the picture is dark or dim (the dark and dim rows of the paper's
    Table I), where noise is hard to see but relative (per-pixel) error is large; the
    far corner is lit only indirectly. Parameters as scenes/cornell-box.xml.
-->
<scene version="3.0.0">
    <default name="res" value="128"/>
    <default name="spp" value="64"/>
    <default name="max_depth" value="6"/>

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
    <bsdf type="diffuse" id="white"><rgb name="reflectance" value="0.7, 0.7, 0.7"/></bsdf>
    <bsdf type="diffuse" id="blue"><rgb name="reflectance" value="0.15, 0.2, 0.5"/></bsdf>
    <shape type="sphere" id="lamp">
        <point name="center" value="0.7, 0.7, -0.6"/><float name="radius" value="0.2"/>
        <emitter type="area"><rgb name="radiance" value="16, 15, 13"/></emitter>
    </shape>
    <shape type="rectangle" id="floor">
        <transform name="to_world"><rotate x="1" angle="-90"/><translate value="0, -1, 0"/></transform>
        <ref id="white"/>
    </shape>
    <shape type="rectangle" id="ceiling">
        <transform name="to_world"><rotate x="1" angle="90"/><translate value="0, 1, 0"/></transform>
        <ref id="white"/>
    </shape>
    <shape type="rectangle" id="back">
        <transform name="to_world"><translate value="0, 0, -1"/></transform>
        <ref id="white"/>
    </shape>
    <shape type="rectangle" id="left-wall">
        <transform name="to_world"><rotate y="1" angle="90"/><translate value="-1, 0, 0"/></transform>
        <ref id="blue"/>
    </shape>
    <shape type="rectangle" id="right-wall">
        <transform name="to_world"><rotate y="1" angle="-90"/><translate value="1, 0, 0"/></transform>
        <ref id="white"/>
    </shape>
    <shape type="cube" id="block">
        <transform name="to_world"><scale value="0.35, 0.5, 0.35"/><rotate y="1" angle="30"/><translate value="0.2, -0.5, -0.2"/></transform>
        <ref id="white"/>
    </shape>
    <shape type="sphere" id="ball">
        <point name="center" value="-0.5, -0.7, 0.3"/><float name="radius" value="0.3"/>
        <ref id="blue"/>
    </shape>
</scene>
