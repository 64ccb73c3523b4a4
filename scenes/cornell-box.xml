<?xml version="1.0" encoding="utf-8"?>
<!--
    Mitsuba 3's own Cornell box (mitsuba.cornell_box()) as a scene file: the same
    geometry, materials, light and camera. Every wall, each box and the light is a
    separate shape with an id, so that the primary-ray shape-ID buffer can tell them
    apart; load it without mesh merging (monitor.render.load_scene does).

    Parameters (mi.load_file(path, res=64, spp=16)):
      res        film width and height in pixels (square film)
      spp        the sampler's sample count (mi.render's default spp)
      max_depth  the path tracer's maximum depth

    Differences from mitsuba.cornell_box(): the film's reconstruction filter is a box
    (the dict uses a Gaussian), so that mi.render(scene) averages the samples that
    land in each pixel, exactly as monitor's progressive loop does.

    Transforms: Mitsuba applies the operations inside <transform> in the order
    written, so "scale, rotate, translate" here is the dict's
    T().translate(...).rotate(...).scale(...).
-->
<scene version="3.0.0">
    <default name="res" value="256"/>
    <default name="spp" value="64"/>
    <default name="max_depth" value="8"/>

    <integrator type="path" id="integrator">
        <integer name="max_depth" value="$max_depth"/>
    </integrator>

    <sensor type="perspective" id="sensor">
        <string name="fov_axis" value="smaller"/>
        <float name="fov" value="39.3077"/>
        <float name="near_clip" value="0.001"/>
        <float name="far_clip" value="100.0"/>
        <float name="focus_distance" value="1000"/>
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

    <!-- Materials -->
    <bsdf type="diffuse" id="white">
        <rgb name="reflectance" value="0.885809, 0.698859, 0.666422"/>
    </bsdf>
    <bsdf type="diffuse" id="green">
        <rgb name="reflectance" value="0.105421, 0.37798, 0.076425"/>
    </bsdf>
    <bsdf type="diffuse" id="red">
        <rgb name="reflectance" value="0.570068, 0.0430135, 0.0443706"/>
    </bsdf>

    <!-- Light: a small rectangle just below the ceiling -->
    <shape type="rectangle" id="light">
        <transform name="to_world">
            <scale value="0.23, 0.19, 0.19"/>
            <rotate x="1" angle="90"/>
            <translate value="0, 0.99, 0.01"/>
        </transform>
        <ref id="white"/>
        <emitter type="area">
            <rgb name="radiance" value="18.387, 13.9873, 6.75357"/>
        </emitter>
    </shape>

    <!-- Walls -->
    <shape type="rectangle" id="floor">
        <transform name="to_world">
            <rotate x="1" angle="-90"/>
            <translate value="0, -1, 0"/>
        </transform>
        <ref id="white"/>
    </shape>
    <shape type="rectangle" id="ceiling">
        <transform name="to_world">
            <rotate x="1" angle="90"/>
            <translate value="0, 1, 0"/>
        </transform>
        <ref id="white"/>
    </shape>
    <shape type="rectangle" id="back">
        <transform name="to_world">
            <translate value="0, 0, -1"/>
        </transform>
        <ref id="white"/>
    </shape>
    <shape type="rectangle" id="green-wall">
        <transform name="to_world">
            <rotate y="1" angle="-90"/>
            <translate value="1, 0, 0"/>
        </transform>
        <ref id="green"/>
    </shape>
    <shape type="rectangle" id="red-wall">
        <transform name="to_world">
            <rotate y="1" angle="90"/>
            <translate value="-1, 0, 0"/>
        </transform>
        <ref id="red"/>
    </shape>

    <!-- Boxes (12 triangles each; face-level ids split them into their 6 faces) -->
    <shape type="cube" id="small-box">
        <transform name="to_world">
            <scale value="0.3"/>
            <rotate y="1" angle="-17"/>
            <translate value="0.335, -0.7, 0.38"/>
        </transform>
        <ref id="white"/>
    </shape>
    <shape type="cube" id="large-box">
        <transform name="to_world">
            <scale value="0.3, 0.61, 0.3"/>
            <rotate y="1" angle="18.25"/>
            <translate value="-0.33, -0.4, -0.28"/>
        </transform>
        <ref id="white"/>
    </shape>
</scene>
