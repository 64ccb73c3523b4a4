<?xml version="1.0" encoding="utf-8"?>
<!--
    Glossy interreflection and HDR highlights: rough aluminium and copper walls and
    spheres that reflect each other, a smooth plastic floor, and a small very bright
    light whose highlights are far above the display white (clipped by the display
    viewing). Parameters as scenes/cornell-box.xml (res, spp, max_depth).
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
    <bsdf type="roughconductor" id="alu"><string name="material" value="Al"/><float name="alpha" value="0.3"/></bsdf>
    <bsdf type="roughconductor" id="copper"><string name="material" value="Cu"/><float name="alpha" value="0.15"/></bsdf>
    <bsdf type="roughplastic" id="floor-plastic"><rgb name="diffuse_reflectance" value="0.3, 0.3, 0.35"/><float name="alpha" value="0.1"/></bsdf>
    <bsdf type="diffuse" id="white"><rgb name="reflectance" value="0.7, 0.7, 0.7"/></bsdf>
    <shape type="rectangle" id="light">
        <transform name="to_world"><scale value="0.4, 0.4, 0.4"/><rotate x="1" angle="90"/><translate value="0, 0.99, 0.2"/></transform>
        <ref id="white"/>
        <emitter type="area"><rgb name="radiance" value="11, 10.5, 9"/></emitter>
    </shape>
    <shape type="rectangle" id="floor">
        <transform name="to_world"><rotate x="1" angle="-90"/><translate value="0, -1, 0"/></transform>
        <ref id="floor-plastic"/>
    </shape>
    <shape type="rectangle" id="ceiling">
        <transform name="to_world"><rotate x="1" angle="90"/><translate value="0, 1, 0"/></transform>
        <ref id="white"/>
    </shape>
    <shape type="rectangle" id="back">
        <transform name="to_world"><translate value="0, 0, -1"/></transform>
        <ref id="alu"/>
    </shape>
    <shape type="rectangle" id="left-wall">
        <transform name="to_world"><rotate y="1" angle="90"/><translate value="-1, 0, 0"/></transform>
        <ref id="copper"/>
    </shape>
    <shape type="rectangle" id="right-wall">
        <transform name="to_world"><rotate y="1" angle="-90"/><translate value="1, 0, 0"/></transform>
        <ref id="alu"/>
    </shape>
    <shape type="sphere" id="alu-sphere">
        <point name="center" value="-0.45, -0.65, -0.1"/><float name="radius" value="0.35"/>
        <ref id="alu"/>
    </shape>
    <shape type="sphere" id="copper-sphere">
        <point name="center" value="0.45, -0.7, 0.3"/><float name="radius" value="0.3"/>
        <ref id="copper"/>
    </shape>
</scene>
