<?xml version="1.0" encoding="utf-8"?>
<!--
    A lamp inside a glass globe: the room of scenes/caustics.xml lit only by a small
    bright sphere inside a glass (dielectric) sphere. Next-event estimation cannot reach
    the lamp through the glass, so a pixel receives light only when its path happens to
    refract into the globe and hit the lamp (well under 1 % of samples). For the first
    hundreds of spp the image is black with a few fireflies where the reference is a lit
    room: a limit of every rule that judges an image by its own samples (scenes/README.md).
    Not in the default suite. Parameters as scenes/cornell-box.xml (res, spp, max_depth).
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
    <shape type="sphere" id="globe">
        <point name="center" value="0, 0.3, 0"/><float name="radius" value="0.3"/>
        <ref id="glass"/>
    </shape>
    <shape type="sphere" id="lamp">
        <point name="center" value="0, 0.3, 0"/><float name="radius" value="0.04"/>
        <ref id="grey"/>
        <emitter type="area"><rgb name="radiance" value="400, 380, 340"/></emitter>
    </shape>
</scene>
