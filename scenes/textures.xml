<?xml version="1.0" encoding="utf-8"?>
<!--
    High-frequency textures (masking): fine checkerboards on the floor, the back wall and
    two boxes, so that the target and its surround are both textured. The texture masks
    noise for the observer (the paper's surround factor), while a per-pixel error sees the
    same noise everywhere; a stop rule that ignores masking oversamples here.
    Parameters as scenes/cornell-box.xml (res, spp, max_depth).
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
    <bsdf type="diffuse" id="fine">
        <texture type="checkerboard" name="reflectance">
            <rgb name="color0" value="0.05, 0.05, 0.08"/><rgb name="color1" value="0.8, 0.75, 0.6"/>
            <transform name="to_uv"><scale x="48" y="48"/></transform>
        </texture>
    </bsdf>
    <bsdf type="diffuse" id="coarse">
        <texture type="checkerboard" name="reflectance">
            <rgb name="color0" value="0.6, 0.1, 0.1"/><rgb name="color1" value="0.1, 0.5, 0.6"/>
            <transform name="to_uv"><scale x="16" y="16"/></transform>
        </texture>
    </bsdf>
    <bsdf type="diffuse" id="white"><rgb name="reflectance" value="0.75, 0.75, 0.75"/></bsdf>
    <shape type="rectangle" id="light">
        <transform name="to_world"><scale value="0.3, 0.3, 0.3"/><rotate x="1" angle="90"/><translate value="0, 0.99, 0"/></transform>
        <ref id="white"/>
        <emitter type="area"><rgb name="radiance" value="12, 12, 11"/></emitter>
    </shape>
    <shape type="rectangle" id="floor">
        <transform name="to_world"><rotate x="1" angle="-90"/><translate value="0, -1, 0"/></transform>
        <ref id="fine"/>
    </shape>
    <shape type="rectangle" id="ceiling">
        <transform name="to_world"><rotate x="1" angle="90"/><translate value="0, 1, 0"/></transform>
        <ref id="white"/>
    </shape>
    <shape type="rectangle" id="back">
        <transform name="to_world"><translate value="0, 0, -1"/></transform>
        <ref id="fine"/>
    </shape>
    <shape type="rectangle" id="left-wall">
        <transform name="to_world"><rotate y="1" angle="90"/><translate value="-1, 0, 0"/></transform>
        <ref id="coarse"/>
    </shape>
    <shape type="rectangle" id="right-wall">
        <transform name="to_world"><rotate y="1" angle="-90"/><translate value="1, 0, 0"/></transform>
        <ref id="coarse"/>
    </shape>
    <shape type="cube" id="box-a">
        <transform name="to_world"><scale value="0.3"/><rotate y="1" angle="-20"/><translate value="0.4, -0.7, 0.3"/></transform>
        <ref id="coarse"/>
    </shape>
    <shape type="cube" id="box-b">
        <transform name="to_world"><scale value="0.3, 0.6, 0.3"/><rotate y="1" angle="20"/><translate value="-0.35, -0.4, -0.3"/></transform>
        <ref id="fine"/>
    </shape>
</scene>
