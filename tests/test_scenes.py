"""Scenes as users write them: relative asset paths, any film size, filters, emitters, integrators."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("mitsuba")

from monitor.render import ProgressiveRenderer, SceneError, load_scene, white_luminance  # noqa: E402
from monitor.render.scene import parse_resolution, scene_digest  # noqa: E402

QUAD = "v -1 -1 0\nv 1 -1 0\nv 1 1 0\nv -1 1 0\nvt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nf 1/1 2/2 3/3\nf 1/1 3/3 4/4\n"

SCENE = """<scene version="3.0.0">
  <integrator type="{integrator}"/>
  <sensor type="perspective">
    <float name="fov" value="40"/>
    <transform name="to_world"><lookat origin="0, 0, 4" target="0, 0, 0" up="0, 1, 0"/></transform>
    <film type="hdrfilm">
      <integer name="width" value="40"/><integer name="height" value="24"/>{rfilter}
    </film>
  </sensor>
  <shape type="obj">
    <string name="filename" value="meshes/quad.obj"/>
    <bsdf type="diffuse">
      <texture type="bitmap" name="reflectance"><string name="filename" value="textures/checker.png"/></texture>
    </bsdf>
  </shape>
  {emitter}
</scene>
"""

POINT = '<emitter type="point"><point name="position" value="0, 0, 3"/><rgb name="intensity" value="10"/></emitter>'


def write_scene(folder, *, integrator="path", rfilter="", emitter=POINT, name="scene.xml"):
    """A scene whose mesh and texture are given by paths relative to its own folder."""
    from PIL import Image

    (folder / "meshes").mkdir(parents=True, exist_ok=True)
    (folder / "textures").mkdir(exist_ok=True)
    (folder / "meshes" / "quad.obj").write_text(QUAD)
    checker = (np.indices((16, 16)).sum(0) % 2 * 200 + 30).astype(np.uint8)
    Image.fromarray(np.stack([checker] * 3, axis=-1)).save(folder / "textures" / "checker.png")
    path = folder / name
    path.write_text(SCENE.format(integrator=integrator, rfilter=rfilter, emitter=emitter))
    return path


@pytest.fixture(scope="module")
def scene_file(tmp_path_factory):
    return write_scene(tmp_path_factory.mktemp("user-scene"))


def test_relative_assets_load_from_any_working_folder(scene_file, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # neither the scene's folder nor its parent
    r = ProgressiveRenderer(scene_file)
    r.render_pass(2)
    image = r.image()
    assert image.shape == (24, 40, 3)  # the film's own, non-square size
    centre = image[6:18, 10:30].mean(axis=-1)
    assert centre.std() > 0.1 * centre.mean()  # the checker texture is there
    relative = scene_file.relative_to(scene_file.parents[1])
    monkeypatch.chdir(scene_file.parents[1])
    assert ProgressiveRenderer(relative).shape == (24, 40)


def test_the_resolver_is_restored_after_loading(scene_file):
    import mitsuba as mi

    resolver = mi.file_resolver() if hasattr(mi, "file_resolver") else mi.Thread.thread().file_resolver()
    before = [str(resolver[i]) for i in range(len(resolver))]
    load_scene(scene_file)
    assert [str(resolver[i]) for i in range(len(resolver))] == before


def test_resolution_override_and_its_text_form(scene_file):
    assert tuple(load_scene(scene_file, resolution=(20, 12)).sensors()[0].film().size()) == (20, 12)
    assert parse_resolution("320x180") == (320, 180)
    assert parse_resolution("64") == (64, 64)
    assert parse_resolution("32X16") == (32, 16)
    for bad in ("", "x", "0x10", "10x", "1x2x3", "-4"):
        with pytest.raises(SceneError, match="resolution must be W or WxH"):
            parse_resolution(bad)


def test_a_film_filter_other_than_box_is_refused_or_replaced(tmp_path):
    path = write_scene(tmp_path, rfilter='<rfilter type="gaussian"/>')
    with pytest.raises(SceneError, match=r"'gaussian' reconstruction filter.*--box-filter"):
        load_scene(path)
    film = load_scene(path, box_filter=True).sensors()[0].film()
    assert type(film.rfilter()).__name__ == "BoxFilter" or "Box" in str(film.rfilter())
    boxed = write_scene(tmp_path / "boxed", rfilter='<rfilter type="box"/>')
    assert "Box" in str(load_scene(boxed).sensors()[0].film().rfilter())


@pytest.mark.parametrize("integrator", ["ptracer", "prb"])
def test_integrators_the_loop_cannot_drive_get_one_line(tmp_path, integrator):
    path = write_scene(tmp_path, integrator=integrator)
    with pytest.raises(SceneError, match=r"cannot be driven pass by pass.*use 'path'") as info:
        ProgressiveRenderer(path)
    assert "\n" not in str(info.value)


def test_an_aov_integrator_renders_its_nested_integrators_radiance_or_is_refused(scene_file):
    aov = {"type": "aov", "aovs": "dd.y:depth"}
    with pytest.raises(SceneError, match=r"aov has no integrator nested in it.*or use 'path'") as info:
        ProgressiveRenderer(scene_file, integrator=aov)
    assert "\n" not in str(info.value)
    r = ProgressiveRenderer(scene_file, integrator={**aov, "inner": {"type": "path"}})
    r.render_pass(1)
    assert np.isfinite(r.image()).all() and r.image().mean() > 0


@pytest.mark.parametrize("integrator", ["direct", "volpath"])
def test_other_sampling_integrators_render(tmp_path, integrator):
    r = ProgressiveRenderer(write_scene(tmp_path, integrator=integrator))
    r.render_pass(1)
    assert np.isfinite(r.image()).all() and r.image().mean() > 0


DELTA = {
    "point": POINT,
    "spot": '<emitter type="spot"><transform name="to_world"><lookat origin="0, 0, 3" target="0, 0, 0" '
            'up="0, 1, 0"/></transform><rgb name="intensity" value="20"/></emitter>',
    "directional": '<emitter type="directional"><vector name="direction" value="0, 0, -1"/>'
                   '<rgb name="irradiance" value="2"/></emitter>',
}


@pytest.mark.parametrize("kind", sorted(DELTA))
def test_delta_lights_render_but_give_no_emitter_white(tmp_path, kind):
    path = write_scene(tmp_path, emitter=DELTA[kind])
    r = ProgressiveRenderer(path)
    r.render_pass(1)
    assert r.image().mean() > 0
    with pytest.raises(SceneError, match="has a radiance to take the white from.*explicitly"):
        white_luminance(r.scene)


def test_environment_whites_look_at_every_direction(tmp_path):
    constant = write_scene(tmp_path, emitter='<emitter type="constant"><rgb name="radiance" value="2"/></emitter>')
    assert white_luminance(load_scene(constant)) == pytest.approx(2.0, rel=1e-5)
    from PIL import Image

    env = np.full((16, 32, 3), 20, dtype=np.uint8)
    env[3:5, 20:23] = 255  # a bright patch away from any one axis direction
    Image.fromarray(env).save(tmp_path / "sky.png")
    sky = write_scene(tmp_path, name="sky.xml",
                      emitter='<emitter type="envmap"><string name="filename" value="sky.png"/></emitter>')
    dim = write_scene(tmp_path / "dim", name="sky.xml",
                      emitter='<emitter type="envmap"><string name="filename" value="../sky.png"/>'
                              '<float name="scale" value="0.5"/></emitter>')
    bright = white_luminance(load_scene(sky))
    assert bright > 0.5  # the patch (1.0 after sRGB decoding), not the dim sky (about 0.007)
    assert white_luminance(load_scene(dim)) == pytest.approx(bright / 2, rel=1e-4)


def test_scene_digest_follows_the_file(tmp_path):
    path = write_scene(tmp_path)
    first = scene_digest(path)
    assert first == scene_digest(str(path)) and len(first) == 64
    path.write_text(path.read_text().replace('value="40"', 'value="41"'))
    assert scene_digest(path) != first
    assert scene_digest({"type": "scene"}) is None


def test_an_orthographic_sensor_renders_without_a_field_of_view(tmp_path):
    path = write_scene(tmp_path)
    path.write_text(path.read_text().replace('<sensor type="perspective">\n    <float name="fov" value="40"/>',
                                             '<sensor type="orthographic">'))
    r = ProgressiveRenderer(path)
    r.render_pass(1)
    assert r.fov_x is None and r.fov_y is None and r.image().mean() > 0


def test_the_renderer_takes_box_filter_and_records_ppd(tmp_path):
    path = write_scene(tmp_path, rfilter='<rfilter type="gaussian"/>', emitter='<emitter type="constant"/>')
    with pytest.raises(SceneError, match=r"'gaussian' reconstruction filter.*--box-filter"):
        ProgressiveRenderer(path)
    r = ProgressiveRenderer(path, box_filter=True, ppd=25)
    assert (r.width, r.height) == (40, 24)  # the film's own size, not a square
    attrs = r.exr_attributes(spp=0)
    assert attrs["monitor.ppd"] == 25.0 and attrs["monitor.fov_x"] == pytest.approx(40.0)
    assert "monitor.ppd" not in ProgressiveRenderer(path, box_filter=True).exr_attributes(spp=0)
