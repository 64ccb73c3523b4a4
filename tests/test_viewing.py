"""The viewing models: display (exposure, clip), emitter, explicit white."""

from __future__ import annotations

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
