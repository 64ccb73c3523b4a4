"""The convergence rate: how fast the estimate falls, and the calibration it implies for ``previous``.

``previous`` (lag half) measures one doubling's change, ``h = d(I_n, I_{n/2})``.
The error left in ``I_n`` is every later doubling's change together: added in
quadrature, each ``2^-alpha`` of the one before when the distance falls like
``spp^-alpha``, they give ``h / sqrt(2^(2 alpha) - 1)``. Noise that falls like
``1 / sqrt(spp)`` (alpha = 1/2) gives ``h`` itself, the calibration the policy
already makes. Rare bright paths (caustics, fireflies through glass) make the
distance fall more slowly, and the half-lag change then misses much of the error:
on the scene suite's caustics the estimate fell like ``spp^-0.24`` to ``spp^-0.36``
and read 0.71 of the true distance, where every other scene fell like ``spp^-0.42``
or faster (docs/stopping.md, "Slow convergence").

The exponent is the least-squares slope of the log of the monitor's own past
estimates (their calibration taken out) against the log of their spp, over the
updates since a quarter of the current spp. Its own standard error goes into the
stop rule's margin: where the fall is slow the factor is steep in the exponent, and
a slope read a little too fast, from a few noisy updates, let the bright caustic
stop early (:func:`rate_stderr`; docs/stopping.md).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from ..options import DEFAULT_SCALE

#: The updates the exponent is fitted over: those since ``spp / RATE_SPAN``.
RATE_SPAN = 4.0
#: The fewest updates a fitted exponent needs.
RATE_POINTS = 3
#: Exponents are taken in [RATE_MIN, 0.5]: faster than noise's 1/2 is read as 1/2 (the
#: policy's own calibration), and a distance that does not fall at all has no finite factor.
RATE_MIN = 0.1


class Fit(NamedTuple):
    """A fitted exponent and its least-squares standard error (infinite from too few points to tell)."""

    alpha: float
    stderr: float


def decay_fit(points, spp: float, *, span: float = RATE_SPAN) -> Fit | None:
    """``alpha`` of a distance falling like ``spp^-alpha``, fitted over ``points`` = ``(spp, distance)`` pairs,
    with the least-squares standard error of the slope.

    Only the points with spp in ``[spp / span, spp]`` and a positive finite
    distance count; None with fewer than :data:`RATE_POINTS` of them or no spread in spp.
    """
    kept = [(s, d) for s, d in points if spp / span <= s <= spp and d is not None and math.isfinite(d) and d > 0]
    if len(kept) < RATE_POINTS:
        return None
    x, y = np.log([s for s, _ in kept]), np.log([d for _, d in kept])
    if np.ptp(x) <= 0:
        return None
    slope, intercept = np.polyfit(x, y, 1)
    residual = y - (slope * x + intercept)
    spread = float((x - x.mean()) @ (x - x.mean()))
    stderr = math.sqrt(float(residual @ residual) / (len(x) - 2) / spread) if len(x) > 2 else math.inf
    return Fit(float(-slope), stderr)


def rate_factor(alpha: float | None, *, minimum: float = RATE_MIN) -> float:
    """``1 / sqrt(2^(2 alpha) - 1)``, alpha taken in [``minimum``, 0.5]: 1 at 1/2 and faster (or None)."""
    if alpha is None or not math.isfinite(alpha):
        return 1.0
    a = min(max(alpha, minimum), 0.5)
    return 1.0 / math.sqrt(2.0 ** (2.0 * a) - 1.0)


def multiplier(scale: float, alpha: float | None) -> float:
    """An update's calibration: ``scale``, raised where the rate asks for more than the default one (noise's):
    ``scale * max(1, rate_factor(alpha) / DEFAULT_SCALE)``."""
    return scale * max(1.0, rate_factor(alpha) / DEFAULT_SCALE)


def rate_stderr(distance: float, fit: Fit | None, z: float) -> float:
    """The standard error a calibrated ``distance`` owes to its fitted exponent: how much larger the
    :func:`multiplier` is at ``alpha`` ``z`` standard errors slower, over ``z`` (one-sided, toward a later stop).

    The stop rule adds it to the Monte Carlo standard error in quadrature, so its margin holds the
    exponent's uncertainty at the rule's own confidence. Zero where even the slower exponent asks
    for no more than the default calibration; large where the fall is slow and the updates scatter.
    The multiplier's ``scale`` cancels in the ratio.
    """
    if fit is None or not math.isfinite(distance) or not z > 0:
        return 0.0
    slower = fit.alpha - z * fit.stderr if math.isfinite(fit.stderr) else RATE_MIN
    return distance * (multiplier(1.0, slower) / multiplier(1.0, fit.alpha) - 1.0) / z


def follows_rate(rate: bool, policy: str, lag) -> bool:
    """Whether a monitor fits the rate and follows it: ``rate`` on, policy ``previous`` with lag ``half``."""
    return bool(rate) and policy == "previous" and lag == "half"


def falling(follows_rate: bool, alpha: float | None, distance: float | None = None) -> bool:
    """Whether a monitor that follows the rate may call an update below: its estimate is seen to fall.

    ``alpha`` is the fitted exponent (None: fewer than :data:`RATE_POINTS` updates
    since ``spp / RATE_SPAN``); an estimate of 0 (the images alike at every centre, as
    a picture clipped white everywhere) has nothing left to fall. An estimate that grows
    with spp (``alpha <= 0``) is not measuring noise that averages out but light the
    samples are still finding, as on scenes/glass-lamp.xml (docs/stopping.md). Monitors
    that do not follow the rate (``split``, ``reference``, ``rate=False``) are not held back.
    """
    return not follows_rate or distance == 0 or (alpha is not None and alpha > 0)
