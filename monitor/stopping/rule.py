"""The stop rule: one update's estimate, the mean spp and the time so far, and the rule's parameters decide.

:class:`ConvergenceMonitor <monitor.stopping.ConvergenceMonitor>` applies it
after every update; the stopping study replays it over recorded traces.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from statistics import NormalDist

from ..options import CONFIDENCE, DEFAULT_SCALE, PATIENCE, POLICIES, THRESHOLD
from ..validation import check_choice, check_number


def default_scale(policy: str) -> float:
    """The calibration multiplier ``policy`` uses by default: 1 for ``reference`` (it measures the distance itself),
    :data:`monitor.options.DEFAULT_SCALE` for ``previous`` and ``split``."""
    check_choice(policy, POLICIES, "policy")
    return 1.0 if policy == "reference" else DEFAULT_SCALE


@dataclass(frozen=True)
class Verdict:
    """What the stop rule says of one update: ``stop``, its ``reason``, and the ``streak`` of below updates."""

    stop: bool
    reason: str
    streak: int


@dataclass(frozen=True)
class StopRule:
    """When a progressive render is perceptually done.

    An update is *below* when ``distance + z * stderr < threshold`` (``z`` the
    one-sided normal quantile of ``confidence``; 0 at 0.5). It stops with
    reason ``converged`` after ``patience`` consecutive below updates once the
    mean spp is at least ``min_spp``; else ``max_spp`` when the mean spp reaches
    ``max_spp``; else ``time_budget`` when the elapsed time reaches
    ``time_budget``. Otherwise the reason says why it goes on: ``warmup``
    (no distance yet), ``continue``, ``patience`` (below, not long enough),
    ``min_spp`` or ``unsettled`` (below, but the estimate has not been seen to
    fall: see :meth:`decide`).
    """

    threshold: float = THRESHOLD
    patience: int = PATIENCE
    confidence: float = CONFIDENCE
    min_spp: float = 0.0
    max_spp: float | None = None
    time_budget: float | None = None

    def __post_init__(self):
        set_ = object.__setattr__
        set_(self, "threshold", check_number("threshold", self.threshold, low=0, low_inclusive=False))
        set_(self, "patience", check_number("patience", self.patience, low=1, integer=True))
        set_(self, "min_spp", check_number("min_spp", self.min_spp, low=0))
        set_(self, "max_spp", check_number("max_spp", self.max_spp, low=0, low_inclusive=False, allow_none=True))
        if self.max_spp is not None and self.max_spp < self.min_spp:
            raise ValueError(f"max_spp ({self.max_spp:g}) must not be below min_spp ({self.min_spp:g})")
        set_(self, "time_budget", check_number("time_budget", self.time_budget, low=0, low_inclusive=False,
                                               allow_none=True))
        set_(self, "confidence", check_number("confidence", self.confidence, low=0.5))
        if self.confidence >= 1:
            raise ValueError(f"confidence must lie in [0.5, 1), got {self.confidence}")

    @property
    def z(self) -> float:
        """The one-sided normal quantile of ``confidence`` (0 at 0.5: the mean itself is compared)."""
        return NormalDist().inv_cdf(self.confidence) if self.confidence > 0.5 else 0.0

    def decide(self, distance: float, stderr: float, *, spp: float, elapsed: float = 0.0, streak: int = 0,
               factor: float = 1.0, falling: bool = True) -> Verdict:
        """The verdict on an update with estimate ``distance`` +- ``stderr`` at mean ``spp``.

        ``streak``: the below updates just before this one (the last verdict's);
        ``elapsed``: seconds so far; ``factor``: a multiplier on ``distance + z
        stderr`` (a replay trying another calibration; 1 leaves it as it is).
        NaN or None distances (nothing to compare yet) are never below.
        ``falling``: whether the estimate has been seen to fall with spp; an update
        whose estimate has not is never below (reason ``unsettled``): samples that
        have not yet found the light (a lamp inside a glass globe) show two
        nearly black images alike, and the estimate then rises as they find it.
        """
        finite = distance is not None and stderr is not None and math.isfinite(distance)
        under = finite and factor * (distance + self.z * stderr) < self.threshold
        below = under and falling
        streak = streak + 1 if below else 0
        if below and streak >= self.patience and spp >= self.min_spp:
            return Verdict(True, "converged", streak)
        if self.max_spp is not None and spp >= self.max_spp:
            return Verdict(True, "max_spp", streak)
        if self.time_budget is not None and elapsed >= self.time_budget:
            return Verdict(True, "time_budget", streak)
        if not finite:
            reason = "warmup"
        elif streak >= self.patience:
            reason = "min_spp"
        else:
            reason = "patience" if below else "unsettled" if under else "continue"
        return Verdict(False, reason, streak)
