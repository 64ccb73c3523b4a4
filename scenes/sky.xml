<?xml version="1.0" encoding="utf-8"?>
<!--
    Sky light: a constant environment (a uniform sky, no file needed) over a ground plane
    with twelve spheres and boxes, and the sky visible behind them. Much of the picture
    is background that converges at once, the rest soft contact shadows between many
    shapes. Parameters as scenes/cornell-box.xml (res, spp, max_depth).
-->
<scene version="3.0.0">
    <default name="res" value="128"/>
    <default name="spp" value="64"/>
    <default name="max_depth" value="5"/>

    <integrator type="path" id="integrator">
        <integer name="max_depth" value="$max_depth"/>
    </integrator>

    <sensor type="perspective" id="sensor">
        <string name="fov_axis" value="smaller"/>
        <float name="fov" value="40"/>
        <transform name="to_world">
            <lookat origin="0, 1.6, 5" target="0, -0.3, 0" up="0, 1, 0"/>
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
    <emitter type="constant" id="sky"><rgb name="radiance" value="0.55, 0.65, 0.85"/></emitter>
    <bsdf type="diffuse" id="soil"><rgb name="reflectance" value="0.45, 0.4, 0.35"/></bsdf>
    <bsdf type="diffuse" id="red"><rgb name="reflectance" value="0.7, 0.1, 0.1"/></bsdf>
    <bsdf type="diffuse" id="green"><rgb name="reflectance" value="0.1, 0.6, 0.15"/></bsdf>
    <bsdf type="plastic" id="shiny"><rgb name="diffuse_reflectance" value="0.8, 0.75, 0.2"/></bsdf>
    <shape type="rectangle" id="ground">
        <transform name="to_world"><scale value="3, 3, 3"/><rotate x="1" angle="-90"/><translate value="0, -1, 0"/></transform>
        <ref id="soil"/>
    </shape>
    <shape type="cube" id="box-1"><transform name="to_world"><scale value="0.25"/><rotate y="1" angle="23"/><translate value="-1.5, -0.75, -1"/></transform><ref id="green"/></shape>
    <shape type="sphere" id="sphere-2"><point name="center" value="-1.5, -0.7, 0"/><float name="radius" value="0.3"/><ref id="shiny"/></shape>
    <shape type="cube" id="box-3"><transform name="to_world"><scale value="0.25"/><rotate y="1" angle="69"/><translate value="-1.5, -0.75, 1"/></transform><ref id="red"/></shape>
    <shape type="sphere" id="sphere-4"><point name="center" value="-0.5, -0.7, -1"/><float name="radius" value="0.3"/><ref id="green"/></shape>
    <shape type="cube" id="box-5"><transform name="to_world"><scale value="0.25"/><rotate y="1" angle="115"/><translate value="-0.5, -0.75, 0"/></transform><ref id="shiny"/></shape>
    <shape type="sphere" id="sphere-6"><point name="center" value="-0.5, -0.7, 1"/><float name="radius" value="0.3"/><ref id="red"/></shape>
    <shape type="cube" id="box-7"><transform name="to_world"><scale value="0.25"/><rotate y="1" angle="161"/><translate value="0.5, -0.75, -1"/></transform><ref id="green"/></shape>
    <shape type="sphere" id="sphere-8"><point name="center" value="0.5, -0.7, 0"/><float name="radius" value="0.3"/><ref id="shiny"/></shape>
    <shape type="cube" id="box-9"><transform name="to_world"><scale value="0.25"/><rotate y="1" angle="207"/><translate value="0.5, -0.75, 1"/></transform><ref id="red"/></shape>
    <shape type="sphere" id="sphere-10"><point name="center" value="1.5, -0.7, -1"/><float name="radius" value="0.3"/><ref id="green"/></shape>
    <shape type="cube" id="box-11"><transform name="to_world"><scale value="0.25"/><rotate y="1" angle="253"/><translate value="1.5, -0.75, 0"/></transform><ref id="shiny"/></shape>
    <shape type="sphere" id="sphere-12"><point name="center" value="1.5, -0.7, 1"/><float name="radius" value="0.3"/><ref id="red"/></shape>
</scene>
