"""Scene loading, the progressive loop against mi.render, budgets, determinism, checkpoints."""

from __future__ import annotations

import gc
import math
from pathlib import Path

import numpy as np
import pytest

mi = pytest.importorskip("mitsuba")
dr = pytest.importorskip("drjit")

from monitor import backend  # noqa: E402
from monitor.render import (  # noqa: E402
    BUNDLED_SCENE,
    CheckpointError,
    ProgressiveRenderer,
    SceneError,
    camera_fov,
    ensure_variant,
    load_checkpoint,
    load_scene,
    pass_seed,
    save_checkpoint,
    shape_ids,
    white_luminance,
)
from monitor.render.scene import class_name  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
RES = 32
CORNELL_RADIANCE = (18.387, 13.9873, 6.75357)


def _cornell_dict(width=RES, height=RES, **film):
    d = mi.cornell_box()  # its film's Gaussian filter made the loop's box, as the bundled scene has it
    d["sensor"]["film"].update(width=width, height=height, rfilter={"type": "box"}, **film)
    return d


def _budget(seed, high=5, shape=(RES, RES)):
    """A per-pixel budget with many zeros."""
    rng = np.random.default_rng(seed)
    return rng.integers(0, high, size=shape) * (rng.random(shape) < 0.7)


@pytest.fixture(scope="module")
def scene():
    return load_scene(resolution=RES)


# ------------------------------------------------------------------------ the scene file


def test_bundled_scene_is_mitsubas_cornell_box(scene):
    ensure_variant()
    theirs = mi.load_dict(_cornell_dict(), optimize=False)
    mine = {s.id(): s for s in scene.shapes()}
    assert set(mine) == {s.id() for s in theirs.shapes()} and len(mine) == 8
    for shape in theirs.shapes():
        ours = mine[shape.id()]
        np.testing.assert_allclose(ours.bbox().min, shape.bbox().min, atol=1e-5)
        np.testing.assert_allclose(ours.bbox().max, shape.bbox().max, atol=1e-5)
        np.testing.assert_allclose(ours.surface_area(), shape.surface_area(), rtol=1e-5)
        p, q = mi.traverse(ours), mi.traverse(shape)
        np.testing.assert_allclose(p["bsdf.reflectance.value"], q["bsdf.reflectance.value"])
        assert ours.is_emitter() == shape.is_emitter()
    assert [mine[n].is_emitter() for n in ("light", "floor")] == [True, False]
    ps, qs = mi.traverse(scene.sensors()[0]), mi.traverse(theirs.sensors()[0])
    np.testing.assert_allclose(ps["x_fov"], qs["x_fov"])
    np.testing.assert_allclose(ps["to_world"].matrix, qs["to_world"].matrix, atol=1e-6)
    assert "max_depth = 8" in str(scene.integrator())


def test_bundled_scene_parameters_and_package_copy():
    ensure_variant()
    loaded = mi.load_file(str(BUNDLED_SCENE), res=16, spp=4, optimize=False)
    assert tuple(loaded.sensors()[0].film().size()) == (16, 16)
    assert loaded.sensors()[0].sampler().sample_count() == 4
    # the package's copy is the scenes/ file itself
    assert BUNDLED_SCENE.read_bytes() == (ROOT / "scenes" / "cornell-box.xml").read_bytes()


def test_resolution_override_keeps_one_shape_per_object():
    s = load_scene(resolution=(40, 20))
    assert tuple(s.sensors()[0].film().size()) == (40, 20)
    assert len(s.shapes()) == 8  # no mesh merging: walls share a BSDF
    assert tuple(load_scene(_cornell_dict(), resolution=24).sensors()[0].film().size()) == (24, 24)


def test_scene_errors(tmp_path):
    with pytest.raises(SceneError, match=r"scene file .*nope\.xml does not exist"):
        load_scene(tmp_path / "nope.xml")
    bad = tmp_path / "bad.xml"
    bad.write_text('<scene version="3.0.0"><shape type="cube"</scene>')
    with pytest.raises(SceneError, match=r"bad\.xml did not load: Parsing of XML file"):
        load_scene(bad)
    bad.write_text(BUNDLED_SCENE.read_text().replace('type="cube"', 'type="nosuchshape"'))
    with pytest.raises(SceneError, match=r"did not load: .*nosuchshape"):
        load_scene(bad)
    no_sensor = {k: v for k, v in mi.cornell_box().items() if k != "sensor"}
    with pytest.raises(SceneError, match="scene dict has no sensor"):
        load_scene(no_sensor)
    no_emitter = {k: v for k, v in mi.cornell_box().items() if k != "light"}
    with pytest.raises(SceneError, match="scene dict has no emitter"):
        load_scene(no_emitter)
    with pytest.raises(SceneError, match="resolution must be a positive int"):
        load_scene(resolution=0)
    with pytest.raises(SceneError, match="resolution must be a positive int"):
        load_scene(resolution=(16, 16, 3))
    with pytest.raises(SceneError, match="scene must be None"):
        load_scene(42)


def test_loaded_scene_passes_through_but_cannot_be_resized(scene):
    assert load_scene(scene) is scene
    assert load_scene(scene, resolution=RES) is scene
    with pytest.raises(SceneError, match=r"cannot resize .* \(32, 32\) to \(64, 64\)"):
        load_scene(scene, resolution=64)


# ------------------------------------------------------------------------ camera and white


def test_camera_fov_matches_ray_angles():
    s = load_scene(resolution=(48, 32))
    fov_x, fov_y = camera_fov(s)
    sensor = s.sensors()[0]

    def angle(a, b):
        ray, _ = sensor.sample_ray(0.0, 0.5, mi.Point2f([a[0], b[0]], [a[1], b[1]]), mi.Point2f(0.5))
        d = np.stack([np.asarray(ray.d[k]) for k in range(3)], -1)
        return math.degrees(math.acos(np.clip(d[0] @ d[1], -1, 1)))

    assert fov_x == pytest.approx(angle((0, 0.5), (1, 0.5)), abs=1e-3)
    assert fov_y == pytest.approx(angle((0.5, 0), (0.5, 1)), abs=1e-3)
    assert fov_y == pytest.approx(39.3077, abs=1e-4)  # fov_axis "smaller": the vertical one
    assert camera_fov(load_scene(resolution=16)) == pytest.approx((39.3077, 39.3077), abs=1e-4)


def test_white_luminance_is_rec709_y_of_the_light(scene):
    import colour

    y_row = colour.RGB_COLOURSPACES["sRGB"].matrix_RGB_to_XYZ[1]
    assert white_luminance(scene) == pytest.approx(float(y_row @ CORNELL_RADIANCE), rel=1e-6)
    assert white_luminance(scene) == pytest.approx(14.4004, abs=1e-3)


def test_white_luminance_without_radiance():
    d = {k: v for k, v in _cornell_dict(8, 8).items() if k != "light"}
    d["point"] = {"type": "point", "position": [0, 0.5, 0], "intensity": {"type": "rgb", "value": 1}}
    with pytest.raises(SceneError, match="has a radiance to take the white from"):
        white_luminance(load_scene(d))


# ------------------------------------------------------------------------ the loop vs mi.render


def test_loop_matches_mi_render_sample_for_sample():
    """Same seed, same wavefront order: the loop traces exactly mi.render's samples."""
    r = ProgressiveRenderer(resolution=RES, seed=5)
    r.render_pass(8)
    ref = np.asarray(mi.render(r.scene, integrator=r.integrator, spp=8, seed=pass_seed(5, 0)))
    np.testing.assert_allclose(r.image(), ref, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("pixel_format", ["luminance", "luminance_alpha"])
def test_a_luminance_film_renders_the_grey_picture_mi_render_develops(pixel_format):
    ensure_variant()
    r = ProgressiveRenderer(_cornell_dict(pixel_format=pixel_format), seed=5)
    assert r.grey and not ProgressiveRenderer(_cornell_dict(pixel_format="rgba")).grey
    r.render_pass(8)
    y = np.asarray(mi.render(r.scene, spp=8, seed=pass_seed(5, 0)))[..., :1]  # Y (and alpha)
    np.testing.assert_allclose(r.image(), np.repeat(y, 3, axis=-1), rtol=1e-5, atol=1e-5)


def test_a_camera_inside_a_medium_sees_it_as_mi_render_does():
    """The sensor's medium goes to the integrator (fog between the camera and the box)."""
    ensure_variant()
    d = _cornell_dict()
    d["integrator"] = {"type": "volpath", "max_depth": 4}
    d["fog"] = {"type": "homogeneous", "albedo": 0.5, "sigma_t": 2.0}
    d["sensor"]["medium"] = {"type": "ref", "id": "fog"}
    r = ProgressiveRenderer(d, seed=5)
    r.render_pass(8)
    ref = np.asarray(mi.render(r.scene, spp=8, seed=pass_seed(5, 0)))
    np.testing.assert_allclose(r.image(), ref, rtol=1e-5, atol=1e-5)
    clear = ProgressiveRenderer({**d, "sensor": {k: v for k, v in d["sensor"].items() if k != "medium"}}, seed=5)
    clear.render_pass(8)
    assert clear.image().mean() > 1.5 * r.image().mean()  # the fog dims what the camera sees


def test_loop_matches_mi_render_within_monte_carlo_error():
    """Independent seeds at 64x64, 64 spp: per-region mean differences are noise-sized."""
    r = ProgressiveRenderer(resolution=64, seed=11)
    for _ in range(4):
        r.render_pass(16)
    ours = r.image().astype(np.float64)
    theirs = np.asarray(mi.render(r.scene, integrator=r.integrator, spp=64, seed=987654), np.float64)
    e = ours - theirs

    def z_scores(err):
        blocks = err.reshape(8, 8, 8, 8, 3).transpose(0, 2, 1, 3, 4).reshape(64, 64, 3)
        sd = blocks.std(axis=1, ddof=1)
        lit = sd > 0  # all-background blocks are 0 in both images
        assert np.all(blocks[~np.broadcast_to(lit[:, None], blocks.shape)] == 0)
        return blocks.mean(axis=1)[lit] / (sd[lit] / 8)

    assert np.abs(z_scores(e)).max() < 5
    whole = e.reshape(-1, 3)
    z_all = whole.mean(0) / (whole.std(0, ddof=1) / math.sqrt(len(whole)))
    assert np.abs(z_all).max() < 4
    # and the test can see a 7% bias (at 64 spp it resolves a few percent)
    biased = (ours * 1.07 - theirs).reshape(-1, 3)
    assert (np.abs(biased.mean(0) / (biased.std(0, ddof=1) / math.sqrt(len(whole)))) > 5).all()


def test_max_depth_one_sees_only_the_light():
    """Direct emission only: each pixel is the light's radiance times the fraction of its
    samples that landed on the light (0, 1/2 or 1 at 2 spp)."""
    r = ProgressiveRenderer(resolution=64, seed=0, max_depth=1)
    r.render_pass(2)
    fraction = r.image() / np.array(CORNELL_RADIANCE, dtype=np.float32)
    np.testing.assert_allclose(fraction, fraction[..., :1].repeat(3, -1), rtol=1e-5, atol=1e-7)
    assert set(np.round(np.unique(fraction), 5)) <= {0.0, 0.5, 1.0} and fraction.max() == pytest.approx(1)
    light = np.array(r.shape_names)[r.ids] == "light"
    near = np.zeros_like(light)  # the light and its neighbours: partly covered footprints
    near[1:-1, 1:-1] = np.any(
        [light[1 + dy : 63 + dy, 1 + dx : 63 + dx] for dy in (-1, 0, 1) for dx in (-1, 0, 1)], axis=0
    )
    assert np.all(fraction[~near] == 0) and (fraction[light] > 0).mean() > 0.5


def test_max_depth_sets_the_scenes_own_integrators_depth(scene):
    """--max-depth keeps the scene's integrator (volpath stays volpath, in its fog); a wrapper's nested
    integrator takes it; one with no depth, or a scene already loaded, is refused by name."""
    ensure_variant()
    d = _cornell_dict()
    d["integrator"] = {"type": "volpath", "max_depth": 8, "rr_depth": 7}
    d["fog"] = {"type": "homogeneous", "albedo": 0.5, "sigma_t": 2.0}
    d["sensor"]["medium"] = {"type": "ref", "id": "fog"}
    r = ProgressiveRenderer(d, seed=5, max_depth=3)
    assert class_name(r.integrator) == "VolumetricPathIntegrator"
    assert "max_depth = 3" in str(r.integrator) and "rr_depth = 7" in str(r.integrator)
    r.render_pass(8)
    ref = np.asarray(mi.render(mi.load_dict({**d, "integrator": {**d["integrator"], "max_depth": 3}}),
                               spp=8, seed=pass_seed(5, 0)))
    np.testing.assert_allclose(r.image(), ref, rtol=1e-5, atol=1e-5)  # the fog is rendered, to depth 3

    d["integrator"] = {"type": "aov", "aovs": "dd.y:depth", "main": {"type": "path"}}
    nested = ProgressiveRenderer(d, max_depth=2).integrator
    assert "max_depth = 2" in str(nested) and class_name(nested) == "AOVIntegrator"
    d["integrator"] = {"type": "direct"}
    with pytest.raises(SceneError, match="integrator 'direct' has no path depth to set; drop --max-depth"):
        ProgressiveRenderer(d, max_depth=2)
    with pytest.raises(SceneError, match="max_depth is set on a scene's integrator as it loads"):
        ProgressiveRenderer(scene, max_depth=2)
    # a scene with no integrator renders with a path tracer of that depth
    del d["integrator"]
    assert "max_depth = 2" in str(ProgressiveRenderer(d, max_depth=2).integrator)


# ------------------------------------------------------------------------ budgets and halves


def test_per_pixel_budgets_are_spent_exactly(scene):
    r = ProgressiveRenderer(scene, seed=1)
    first, second = _budget(0), _budget(1)
    rec = r.render_pass(first)
    assert (rec.index, rec.samples) == (0, int(first.sum())) and rec.seconds > 0
    assert np.array_equal(r.count_even, first) and not r.count_odd.any()
    assert np.all(r.image()[first == 0] == 0)
    r.render_pass(second)
    assert np.array_equal(r.count_odd, second)
    assert np.array_equal(r.count, first + second)
    even, odd = r.half_images()
    assert np.all(even[first == 0] == 0) and np.all(odd[second == 0] == 0)
    assert r.count.dtype == np.int64 and r.sum.dtype == np.float64


def test_zero_budget_pass_is_a_pass_without_samples(scene):
    r = ProgressiveRenderer(scene, seed=1)
    rec = r.render_pass(np.zeros((RES, RES), dtype=np.int32))
    assert (rec.index, rec.samples, r.pass_index) == (0, 0, 1)
    assert not r.count.any() and not r.sum.any()
    assert not r.render_pass(0).samples


def test_uniform_int_and_uniform_array_trace_the_same_samples(scene):
    a, b = ProgressiveRenderer(scene, seed=2), ProgressiveRenderer(scene, seed=2)
    a.render_pass(3)
    b.render_pass(np.full((RES, RES), 3, dtype=np.int64))
    assert np.array_equal(a.sum, b.sum) and np.array_equal(a.count, b.count)


def test_halves_are_independent_estimates_of_the_image(scene):
    r = ProgressiveRenderer(scene, seed=4)
    for _ in range(4):
        r.render_pass(4)
    assert np.all(r.count_even == 8) and np.all(r.count_odd == 8)
    even, odd = r.half_images()
    np.testing.assert_allclose((even + odd) / 2, r.image(), rtol=1e-5, atol=1e-6)
    assert not np.array_equal(even, odd)


# ------------------------------------------------------------------------ determinism


def test_same_seed_same_image_different_seed_differs(scene):
    def run(seed):
        r = ProgressiveRenderer(scene, seed=seed)
        r.render_pass(2)
        r.render_pass(_budget(7))
        return r.image()

    assert np.array_equal(run(3), run(3))
    assert not np.array_equal(run(3), run(4))
    assert pass_seed(3, 0) != pass_seed(3, 1) != pass_seed(4, 1)


def test_every_pass_traces_one_kernel(scene):
    # uniform or budgeted, any seed, wherever numpy put the indices: one kernel, compiled once
    r = ProgressiveRenderer(scene, seed=0)
    hashes, hits = [], []
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        dr.kernel_history()  # clear
        for spp in (_budget(1), 2, _budget(2), 3, 1, _budget(3, high=9)):
            r.render_pass(spp)
            traced = max((k for k in dr.kernel_history() if k["type"] == dr.KernelType.JIT),
                         key=lambda k: k["operation_count"])
            hashes.append(traced["hash"])
            hits.append(traced["cache_hit"])
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    assert len(set(hashes)) == 1 and all(hits[1:])


def test_resume_is_bit_identical(scene, tmp_path):
    plan = [_budget(10), 2, _budget(11, high=9), 3, _budget(12)]
    full = ProgressiveRenderer(scene, seed=9)
    for spp in plan:
        full.render_pass(spp)

    first = ProgressiveRenderer(scene, seed=9)
    for spp in plan[:2]:
        first.render_pass(spp)
    path = save_checkpoint(tmp_path / "run" / "state.npz", first, {"policy": "split", "spp": [1, 2]})
    state, extra = load_checkpoint(path)
    assert extra == {"policy": "split", "spp": [1, 2]}
    resumed = ProgressiveRenderer(scene, seed=9).load_state(state)
    for spp in plan[2:]:
        resumed.render_pass(spp)

    assert resumed.pass_index == full.pass_index == len(plan)
    for name in ("sum_even", "sum_odd", "count_even", "count_odd"):
        assert np.array_equal(getattr(resumed, name), getattr(full, name)), name
    assert np.array_equal(resumed.image(), full.image())


# ------------------------------------------------------------------------ bad input


def test_wavefront_overflow(scene):
    r = ProgressiveRenderer(scene, seed=0)
    with pytest.raises(ValueError, match=r"pass of 4294967296 samples \(32x32 pixels\) overflows .*2\*\*32"):
        r.render_pass(2**32 // (RES * RES))
    with pytest.raises(ValueError, match=r"pass of 4294967296 samples"):
        r.render_pass(np.full((RES, RES), 2**22, dtype=np.int64))
    assert r.pass_index == 0


def test_bad_budgets_and_seeds(scene):
    r = ProgressiveRenderer(scene, seed=0)
    with pytest.raises(ValueError, match="spp must be >= 0, got -1"):
        r.render_pass(-1)
    with pytest.raises(ValueError, match=r"per-pixel budgets must be >= 0, got a minimum of -2"):
        r.render_pass(np.full((RES, RES), -2))
    with pytest.raises(ValueError, match=r"integer array of shape \(32, 32\).*shape \(16, 16\)"):
        r.render_pass(np.ones((16, 16), dtype=np.int32))
    with pytest.raises(ValueError, match=r"integer array .* got float64"):
        r.render_pass(np.ones((RES, RES)))
    with pytest.raises(ValueError, match="seed must be an integer"):
        ProgressiveRenderer(scene, seed=-1)


def test_bad_integrators_and_films(scene):
    with pytest.raises(ValueError, match="max_depth=3 contradicts the integrator dict's max_depth=5"):
        ProgressiveRenderer(scene, max_depth=3, integrator={"type": "path", "max_depth": 5})
    with pytest.raises(ValueError, match="PRBIntegrator cannot be driven pass by pass"):
        ProgressiveRenderer(scene, integrator={"type": "prb"})
    with pytest.raises(ValueError, match="integrator .* did not load"):
        ProgressiveRenderer(scene, integrator={"type": "nosuchintegrator"})


def test_a_plugin_the_rgb_variant_cannot_evaluate_is_one_line_error():
    ensure_variant()
    d = _cornell_dict()
    d["light"]["emitter"]["radiance"] = {"type": "blackbody", "temperature": 5000.0}
    r = ProgressiveRenderer(d)  # it loads: only evaluating it fails
    with pytest.raises(SceneError, match=r"render the pass in \w+_rgb: \[BlackBodySpectrum\] Not implemented "
                                         r"for non-spectral modes; .* give that plugin RGB values"):
        r.render_pass(1)
    with pytest.raises(SceneError, match=r"emitter 'light'.*BlackBodySpectrum"):
        white_luminance(r.scene)
    # While it lives, the scene's emitters are in Dr.Jit's registry, in every later render's calls.
    del r
    gc.collect()


def test_the_sensor_index_picks_the_camera_as_mi_render_does():
    ensure_variant()
    d = _cornell_dict()
    d["sensor2"] = {**d["sensor"], "to_world": mi.ScalarTransform4f().look_at(
        origin=[0.5, 0.5, 3.0], target=[0, 0, 0], up=[0, 1, 0])}
    first, second = ProgressiveRenderer(d, seed=0), ProgressiveRenderer(d, seed=0, sensor=1)
    assert second.sensor is second.scene.sensors()[1]
    assert (first.ids != second.ids).any()  # another view of the same shapes
    np.testing.assert_array_equal(second.ids, shape_ids(second.scene, sensor=second.scene.sensors()[1])[0])
    second.render_spp(64)
    theirs = np.asarray(mi.render(second.scene, sensor=1, spp=256, seed=3))
    assert abs(second.image().mean() - theirs.mean()) < 0.03 * theirs.mean()
    with pytest.raises(SceneError, match=r"one of the scene's 2 sensors \(0 to 1\), got 2"):
        ProgressiveRenderer(d, sensor=2)


def test_a_crop_window_renders_that_part_of_the_film():
    """As mi.render does: the image is the crop, its rays those of the film's pixels there."""
    ensure_variant()
    full = ProgressiveRenderer(_cornell_dict(), seed=0)
    crop = ProgressiveRenderer(_cornell_dict(crop_offset_x=8, crop_offset_y=4, crop_width=16, crop_height=12), seed=1)
    assert crop.shape == (12, 16) and crop.shape_names == full.shape_names
    np.testing.assert_array_equal(crop.ids, full.ids[4:16, 8:24])
    # the crop's share of the aperture: the same pixels per degree
    assert crop.fov_x == pytest.approx(full.fov_x / 2) and crop.fov_y == pytest.approx(full.fov_y * 12 / 32)
    full.render_spp(64)
    crop.render_spp(64)
    window = full.image()[4:16, 8:24]
    error = np.abs(crop.image() - window).mean()
    # a window one pixel off in x or y is further from the crop than the right one
    for dy, dx in ((0, 1), (1, 0), (0, -1), (-1, 0)):
        assert error < np.abs(crop.image() - full.image()[4 + dy:16 + dy, 8 + dx:24 + dx]).mean()
    with pytest.raises(SceneError, match=r"scene parameters \(light\) fill a scene file's \$names; a dict has none"):
        load_scene(_cornell_dict(), parameters={"light": 2})
    with pytest.raises(SceneError, match=r"crop window \(crop_width, crop_height\); drop --resolution"):
        load_scene(_cornell_dict(crop_width=16, crop_height=16), resolution=24)


def test_state_mismatch(scene):
    state = ProgressiveRenderer(scene, seed=1).state()
    with pytest.raises(ValueError, match="seed 1, this renderer has seed 2"):
        ProgressiveRenderer(scene, seed=2).load_state(state)
    with pytest.raises(ValueError, match=r"16x16 image, this renderer is 32x32"):
        ProgressiveRenderer(scene, seed=1).load_state({**state, "width": 16, "height": 16})
    with pytest.raises(ValueError, match="lacks sum_odd"):
        ProgressiveRenderer(scene, seed=1).load_state({k: v for k, v in state.items() if k != "sum_odd"})


def test_checkpoint_errors_leave_the_old_file(scene, tmp_path):
    r = ProgressiveRenderer(scene, seed=1)
    r.render_pass(1)
    path = save_checkpoint(tmp_path / "ckpt", r, {"a": 1})  # no suffix needed
    before = path.read_bytes()
    with pytest.raises(ValueError, match="extra must be JSON-serialisable"):
        save_checkpoint(path, r, {"a": object()})
    assert path.read_bytes() == before and list(tmp_path.iterdir()) == [path]
    with pytest.raises(CheckpointError, match="does not exist"):
        load_checkpoint(tmp_path / "missing.npz")
    junk = tmp_path / "junk.npz"
    junk.write_bytes(before[: len(before) // 2])
    with pytest.raises(CheckpointError, match=r"junk\.npz is not readable"):
        load_checkpoint(junk)
    np.savez(tmp_path / "other.npz", x=np.zeros(3))
    with pytest.raises(CheckpointError, match="not a monitor checkpoint"):
        load_checkpoint(tmp_path / "other.npz")


def test_ensure_variant_keeps_a_usable_variant_and_replaces_others():
    before = mi.variant()
    try:
        mi.set_variant("scalar_rgb")
        assert ensure_variant() in backend.VARIANTS and mi.variant() in backend.VARIANTS
        mi.set_variant("llvm_ad_rgb")
        assert ensure_variant() == "llvm_ad_rgb"  # already usable: kept
    finally:
        mi.set_variant(before)


def test_render_settings_sizes_allocation_and_ppd():
    from monitor.loop import RenderSettings

    assert RenderSettings().resolution is None  # the film's own size
    assert RenderSettings(resolution=64).resolution == (64, 64)  # the stopping study's square int
    assert RenderSettings(resolution=[32, 16]).resolution == (32, 16)  # as a JSON log stores it
    with pytest.raises(ValueError, match=r"resolution must lie in \[8, 16384\] pixels a side, got 4x64"):
        RenderSettings(resolution=(4, 64))
    with pytest.raises(ValueError, match=r"a pass of 16384x8192 pixels at 32 spp is 4294967296 samples.*--pass-spp"):
        RenderSettings(resolution=(16384, 8192), pass_spp=32)
    RenderSettings(resolution=(16384, 8192), pass_spp=31)  # non-square sizes count width times height
    with pytest.raises(ValueError, match=r"resolution must be None, an int or a \(width, height\) pair of ints, got \(32, 16, 1\)"):
        RenderSettings(resolution=(32, 16, 1))
    with pytest.raises(ValueError, match=r"allocation must be one of adaptive, uniform, got 'greedy'"):
        RenderSettings(allocation="greedy")
    with pytest.raises(ValueError, match=r"ppd must be a positive number of pixels per degree, got -1"):
        RenderSettings(ppd=-1)


def test_readme_mi_render_loop_stops_below_the_threshold(jit_backend, monkeypatch):
    """The README's plain mi.render loop with the monitor as its hook, as it stands there."""
    from monitor.distance import Comparison

    text = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    block = next(b.split("```")[0] for b in text.split("```python\n")[1:] if "mi.render(" in b)
    ns = {}
    exec(compile(block, "README_MI_RENDER_LOOP", "exec"), ns)
    d, scene, ids = ns["decision"], ns["scene"], ns["ids"]
    assert d.stop and d.reason == "converged" and d.spp == ns["spp"] < 1024
    reference = np.asarray(mi.render(scene, spp=2048, seed=10**6), np.float64)
    true = Comparison(reference, ns["image"], ids=ids, fov_x=ns["camera_fov"](scene)[0]).full_map().mean
    assert true < 2.5
