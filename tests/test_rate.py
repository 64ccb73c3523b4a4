"""The convergence-rate calibration of ``previous`` (monitor.stopping.rate), on numpy noise processes."""

import math

import numpy as np
import pytest

from monitor.stopping import ConvergenceMonitor
from monitor.stopping.rate import (RATE_MIN, RATE_POINTS, Fit, decay_fit, falling, follows_rate, multiplier, rate_factor,
                                   rate_stderr)

from test_stopping import VIEW, NoiseRenderer, scene


def test_decay_fit_fits_a_power_law_over_the_last_quarter():
    points = [(s, 3.0 * s ** -0.3) for s in range(4, 68, 4)]
    fit = decay_fit(points, 64)
    assert fit.alpha == pytest.approx(0.3, abs=1e-9) and fit.stderr == pytest.approx(0.0, abs=1e-9)
    # only spp in [16, 64] count: a different law below 16 changes nothing
    bent = [(s, d * (5.0 if s < 16 else 1.0)) for s, d in points]
    assert decay_fit(bent, 64).alpha == pytest.approx(0.3, abs=1e-9)


def test_decay_fit_gives_the_slopes_least_squares_standard_error():
    rng = np.random.default_rng(0)
    spp = np.arange(16, 68, 4.0)
    points = list(zip(spp, 3.0 * spp**-0.3 * np.exp(rng.normal(0, 0.05, spp.size))))
    x, y = np.log(spp), np.log([d for _, d in points])
    slope, intercept = np.polyfit(x, y, 1)
    residual = y - (slope * x + intercept)
    expected = math.sqrt(residual @ residual / (x.size - 2) / ((x - x.mean()) @ (x - x.mean())))
    assert decay_fit(points, 64) == pytest.approx(Fit(-slope, expected))
    assert decay_fit(points[:3], 24).stderr > decay_fit(points, 64).stderr  # fewer updates, less sure


def test_decay_fit_needs_enough_positive_points():
    assert decay_fit([(8, 2.0), (12, 1.8)], 12) is None
    assert decay_fit([(8, 2.0), (12, float("nan")), (16, 0.0), (20, None)], 20) is None
    assert RATE_POINTS == 3


def test_the_rates_standard_error_is_that_of_the_multiplier_at_a_slower_fall():
    z = 1.6448536269514722
    assert rate_stderr(3.0, None, z) == 0.0  # not fitted: no term
    assert rate_stderr(3.0, Fit(0.5, 0.02), z) == 0.0  # noise: the default multiplier either way
    fit = Fit(0.2, 0.05)
    slower = multiplier(1.05, 0.2 - z * 0.05)
    assert rate_stderr(3.0, fit, z) == pytest.approx(3.0 * (slower / multiplier(1.05, 0.2) - 1) / z)
    assert rate_stderr(3.0, Fit(0.2, 0.1), z) > rate_stderr(3.0, fit, z) > 0
    assert rate_stderr(3.0, Fit(0.3, math.inf), z) == pytest.approx(
        3.0 * (multiplier(1.05, RATE_MIN) / multiplier(1.05, 0.3) - 1) / z)


def test_rate_factor_is_one_for_noise_and_grows_as_the_fall_slows():
    assert rate_factor(0.5) == 1.0
    assert rate_factor(0.8) == 1.0  # faster than noise reads as noise
    assert rate_factor(None) == 1.0
    assert rate_factor(0.25) == pytest.approx(1.0 / math.sqrt(math.sqrt(2.0) - 1.0))
    assert rate_factor(-1.0) == rate_factor(RATE_MIN)  # a distance that does not fall: the largest factor
    assert rate_factor(0.45) < rate_factor(0.35) < rate_factor(0.25)


def _run(renderer, monitor, passes):
    out = []
    for _ in range(passes):
        renderer.render_pass(4)
        out.append(monitor.update(renderer.sum, renderer.count))
    return out


def test_light_tailed_noise_keeps_the_default_calibration():
    truth, ids = scene()
    m = ConvergenceMonitor(ids=ids, threshold=0.01, **VIEW)  # never converges: every update measured
    decisions = _run(NoiseRenderer(truth, seed=1), m, 24)
    fitted = [d for d in decisions if d.rate_exponent is not None]
    assert len(fitted) >= 15
    assert np.median([d.rate_exponent for d in fitted]) > 0.4
    assert np.median([d.scale for d in fitted]) < 1.1
    assert all(d.scale >= m.scale for d in fitted)


def test_rate_false_keeps_the_scale_as_given():
    truth, ids = scene()
    m = ConvergenceMonitor(ids=ids, threshold=0.01, rate=False, **VIEW)
    decisions = [d for d in _run(NoiseRenderer(truth, seed=1), m, 12) if math.isfinite(d.distance)]
    assert decisions and all(d.scale == m.scale and d.rate_exponent is None for d in decisions)
    assert m.params["rate"] is False


def test_a_stop_needs_the_estimate_seen_falling_where_the_rate_is_followed():
    assert follows_rate(True, "previous", "half") and not follows_rate(False, "previous", "half")
    assert not follows_rate(True, "previous", 1) and not follows_rate(True, "split", None)
    assert falling(True, 0.2) and not falling(True, -0.3) and not falling(True, 0.0)
    assert not falling(True, None)  # not fitted yet: nothing seen falling
    assert falling(True, None, 0.0)  # two images alike everywhere: nothing left to fall
    assert falling(False, None) and falling(False, -0.3)  # split, reference, rate=False: not held back


class RareBrightPaths(NoiseRenderer):
    """Light-tailed noise plus, in one sample in 400, a path 300 times as bright (a caustic through glass)."""

    def render_pass(self, spp):
        super().render_pass(spp)
        hits = self.rng.binomial(spp, 1 / 400, size=self.count.shape)
        s = hits[..., None] * 300.0 * self.truth
        self.sum += s
        i = 2 * ((self.passes - 1) % 2)
        self.halves[i] += s


def test_rare_bright_paths_raise_the_calibration():
    truth, ids = scene()
    light = _run(NoiseRenderer(truth * 0.2, seed=2), ConvergenceMonitor(ids=ids, threshold=0.01, **VIEW), 32)
    heavy = _run(RareBrightPaths(truth * 0.2, seed=2), ConvergenceMonitor(ids=ids, threshold=0.01, **VIEW), 32)
    late = lambda ds: np.median([d.scale for d in ds[-8:]])  # noqa: E731
    assert late(heavy) > 1.2 > late(light)
