<?xml version="1.0" encoding="utf-8"?>
<!--
    Light that arrives mostly indirectly: the lamp hangs behind a wall that hides it from
    the camera; the visible part of the room is lit through a gap between the wall and
    the ceiling, off the ceiling and walls. Every visible pixel is noisy and the noise
    falls slowly (multi-bounce paths). Parameters as scenes/cornell-box.xml.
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
    <bsdf type="diffuse" id="white"><rgb name="reflectance" value="0.8, 0.78, 0.75"/></bsdf>
    <bsdf type="diffuse" id="green"><rgb name="reflectance" value="0.12, 0.4, 0.1"/></bsdf>
    <shape type="rectangle" id="lamp">
        <transform name="to_world"><scale value="0.9, 0.3, 1"/><rotate x="1" angle="-90"/><translate value="0, -0.5, -0.65"/></transform>
        <ref id="white"/>
        <emitter type="area"><rgb name="radiance" value="15, 14, 12"/></emitter>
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
        <ref id="green"/>
    </shape>
    <shape type="rectangle" id="right-wall">
        <transform name="to_world"><rotate y="1" angle="-90"/><translate value="1, 0, 0"/></transform>
        <ref id="white"/>
    </shape>
    <!-- The screen: wall to wall in front of the lamp, from the floor to 0.7 below the ceiling. -->
    <shape type="cube" id="screen">
        <transform name="to_world"><scale value="1, 0.65, 0.02"/><translate value="0, -0.35, -0.3"/></transform>
        <ref id="white"/>
    </shape>
    <shape type="cube" id="box">
        <transform name="to_world"><scale value="0.25"/><rotate y="1" angle="-25"/><translate value="-0.45, -0.75, 0.3"/></transform>
        <ref id="white"/>
    </shape>
</scene>
