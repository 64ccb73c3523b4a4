"""The viewing models: display (exposure, clip), emitter, explicit white."""

from __future__ import annotations

import numpy as np
import pytest

from monitor.viewing import Viewing


def test_display_folds_the_exposure_into_the_white_and_the_clip():
    v = Viewing.display()
    assert (v.model, v.white_luminance, v.clip) == ("display", 1.0, 1.0)
    v = Viewing.display(exposure=2)
    assert v.white_luminance == v.clip == 0.25  # rgb * 4 clipped at 1 is rgb clipped at 1/4, white 1/4


def test_emitter_and_white_clip_nothing():
    assert Viewing.emitter(14.4).clip is None and Viewing.emitter(14.4).white_luminance == 14.4
    assert Viewing.white(3.0).params == {"viewing": "white", "exposure": 0.0, "white_luminance": 3.0}


def test_params_round_trip():
    for v in (Viewing.display(-1.5), Viewing.emitter(2.0), Viewing.white(0.5)):
        assert Viewing.from_params(v.params) == v


def test_resolve_takes_what_the_user_gave():
    assert Viewing.resolve() == Viewing.display()
    assert Viewing.resolve(exposure=1) == Viewing.display(1)
    assert Viewing.resolve(white_luminance=2) == Viewing.white(2)
    assert Viewing.resolve("emitter", emitter_white=lambda: 14.4) == Viewing.emitter(14.4)


def _luminance(rgb, exposure):
    return np.percentile(rgb @ np.array([0.2126, 0.7152, 0.0722]) * 2.0**exposure, [99, 50])


def test_the_exposure_hint_brings_a_dark_or_clipped_picture_on_screen():
    rng = np.random.default_rng(0)
    picture = rng.uniform(0.05, 0.9, (32, 48, 3))  # well exposed at 0 EV: no hint
    assert Viewing.display().exposure_hint(picture) is None
    dark = Viewing.display(-7)  # its brightest 1 % under 1/16 of white
    hint = dark.exposure_hint(picture)
    assert hint > -7 and 0.5 <= _luminance(picture, hint)[0] < 1
    clipped = Viewing.display(3)  # the median pixel clipped white
    hint = clipped.exposure_hint(picture)
    assert hint < 3 and _luminance(picture, hint)[1] < 1
    assert Viewing.display().exposure_hint(np.zeros((8, 8, 3))) is None  # black: no exposure helps
    assert Viewing.emitter(2.0).exposure_hint(picture * 1e-6) is None  # nothing shown or clipped


def test_the_white_hint_names_a_white_at_the_brightest_pixels_when_they_pass_twice_the_white():
    picture = np.random.default_rng(0).uniform(0.05, 0.9, (32, 48, 3))
    assert Viewing.white(1.0).white_hint(picture) is None and Viewing.emitter(0.5).white_hint(picture) is None
    assert Viewing.display().white_hint(picture * 100) is None  # a display clips it: nothing lies above its white
    hint = Viewing.white(1.0).white_hint(picture * 10)
    assert hint == pytest.approx(_luminance(picture * 10, 0)[0])


def test_bad_viewings_name_the_way_out():
    with pytest.raises(ValueError, match="viewing must be one of display, emitter, white"):
        Viewing("screen")
    with pytest.raises(ValueError, match="exposure applies to the display viewing only"):
        Viewing("emitter", 1.0, 2.0)
    with pytest.raises(ValueError, match="white luminance must be a finite positive"):
        Viewing.white(0)
    with pytest.raises(ValueError, match="needs --white-luminance"):
        Viewing.resolve("white")
    with pytest.raises(ValueError, match="give it without --viewing or --exposure"):
        Viewing.resolve("emitter", white_luminance=2)
    with pytest.raises(ValueError, match="the emitter viewing needs the scene's emitters"):
        Viewing.resolve("emitter")


# ------------------------------------------------------------------ the metric under each viewing

def _pair(seed=0, shape=(24, 32)):
    rng = np.random.default_rng(seed)
    a = rng.uniform(0.0, 3.0, (*shape, 3))  # a third of the channels above the display's white
    b = a * rng.uniform(0.8, 1.2, a.shape)
    return a, b


def test_the_display_sees_the_clipped_picture():
    from monitor.distance import Comparison

    a, b = _pair()
    shown = Comparison(a, b, fov_x=30.0).full_map()
    clipped = Comparison(np.minimum(a, 1), np.minimum(b, 1), fov_x=30.0, white_luminance=1.0).full_map()
    np.testing.assert_allclose(shown.map, clipped.map, rtol=1e-5, atol=1e-6)
    assert shown.params["viewing"] == "display" and clipped.params["viewing"] == "white"
    # Exposure: rgb * 2**e clipped at 1, white 1, is rgb clipped at 2**-e, white 2**-e.
    brighter = Comparison(a, b, fov_x=30.0, viewing=Viewing.display(exposure=1)).full_map()
    same = Comparison(np.minimum(a * 2, 1), np.minimum(b * 2, 1), fov_x=30.0, white_luminance=1.0).full_map()
    np.testing.assert_allclose(brighter.map, same.map, rtol=1e-4, atol=1e-5)
    assert brighter.params["exposure"] == 1.0 and brighter.params["white_luminance"] == 0.5


def test_an_explicit_white_clips_nothing():
    from monitor.distance import Comparison

    a, b = _pair(1)
    unclipped = Comparison(a, b, fov_x=30.0, white_luminance=3.0).full_map().map
    clipped = Comparison(np.minimum(a, 1), np.minimum(b, 1), fov_x=30.0, white_luminance=3.0).full_map().map
    assert not np.allclose(unclipped, clipped)


def test_the_monitor_resumes_with_its_viewing():
    from monitor.stopping import ConvergenceMonitor

    a, _ = _pair(2)
    rng = np.random.default_rng(3)
    count = np.full(a.shape[:2], 4)
    mon = ConvergenceMonitor(policy="previous", fov_x=30.0, viewing=Viewing.display(exposure=-1), max_spp=64)
    total = np.zeros_like(a)
    for _ in range(3):
        total += rng.gamma(16.0, a / 4.0)
        d = mon.update(total, count * (_ + 1))
    assert d.distance > 0
    again = ConvergenceMonitor.from_state(mon.state())
    assert again.viewing == Viewing.display(exposure=-1)
    assert mon.params["viewing"] == Viewing.display(exposure=-1).params
    total += rng.gamma(16.0, a / 4.0)
    assert again.update(total, count * 4).distance == mon.update(total, count * 4).distance


def test_a_picture_clipped_white_everywhere_is_converged_at_once():
    from monitor.stopping import ConvergenceMonitor

    mon = ConvergenceMonitor(policy="previous", fov_x=30.0, patience=1, max_spp=64)
    rng = np.random.default_rng(4)
    total, count = np.zeros((16, 16, 3)), np.zeros((16, 16))
    for k in range(4):
        total += rng.uniform(8.0, 20.0, total.shape) * 4  # every sample far above the display's white
        count += 4
        d = mon.update(total, count)
    assert d.stop and d.reason == "converged" and d.distance == 0.0


def _lit_wall(light_size: float) -> dict:
    """A wall and a floor lit by a square light behind the camera: its size changes nothing in the picture."""
    import mitsuba as mi

    from monitor.render import ensure_variant

    ensure_variant()
    T = mi.ScalarTransform4f
    diffuse = lambda rgb: {"type": "diffuse", "reflectance": {"type": "rgb", "value": rgb}}  # noqa: E731
    return {
        "type": "scene", "integrator": {"type": "path", "max_depth": 3},
        "sensor": {"type": "perspective", "fov": 40, "to_world": T().look_at(origin=[0, 0, 4], target=[0, 0, 0],
                                                                             up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": 32, "height": 32, "rfilter": {"type": "box"}}},
        "wall": {"type": "rectangle", "to_world": T().scale(3), "bsdf": diffuse([0.7, 0.5, 0.3])},
        "floor": {"type": "rectangle", "to_world": T().translate([0, -1.2, 2]).rotate([1, 0, 0], -90).scale(3),
                  "bsdf": diffuse([0.2, 0.6, 0.3])},
        # Out of frame, behind the camera; radiance times area is fixed, so the irradiance is too.
        "light": {"type": "rectangle", "to_world": T().translate([0, 0, 6]).rotate([1, 0, 0], 180).scale(light_size),
                  "emitter": {"type": "area", "radiance": {"type": "rgb", "value": 12.0 / light_size**2}}},
    }


def test_the_same_picture_lit_by_a_small_bright_light_is_as_far_from_done(jit_backend):
    from monitor.distance import Comparison
    from monitor.render import ProgressiveRenderer

    seen = {}
    for size in (0.2, 0.02):  # the second light: 1/100 the area at 100x the radiance
        ref = ProgressiveRenderer(_lit_wall(size), seed=1)
        ref.render_spp(512)
        test = ProgressiveRenderer(_lit_wall(size), seed=2)
        test.render_pass(2)
        view = dict(ids=ref.ids, fov_x=ref.fov_x)
        seen[size] = {name: Comparison(ref.image(), test.image(), viewing=v, **view).global_distance(
                          n=2000, sampling="stratified")
                      for name, v in (("display", Viewing.display()), ("emitter", Viewing.emitter(ref.white_luminance)))}
    big, small = seen[0.2]["display"], seen[0.02]["display"]
    assert abs(big.mean - small.mean) < 2 * np.hypot(big.stderr, small.stderr)
    # The paper's observer in the scene sees the picture about 100x darker under the small light.
    assert seen[0.2]["emitter"].mean > 30 * seen[0.02]["emitter"].mean
