"""The stopping rule a renderer's user would pick instead of the monitor: Cycles-style adaptive sampling.

(The other, a fixed spp, is ``--max-spp`` with uniform passes; the scene study reads it off its
uniform monitor runs, :func:`monitor.experiments.scenes.fixed_rows`.)

It is a small object that :func:`monitor.loop.passes` calls after every pass
in the monitor's place: ``update(sum, count, half=..., elapsed=...)`` returns a
:class:`BaselineDecision` with ``stop`` and the next pass's per-pixel integer
budget (``None``: ``pass_spp`` everywhere), the budget machinery the monitor's
allocator uses.

:class:`CyclesAdaptive` follows Blender Cycles' adaptive sampling
(``intern/cycles/kernel/film/adaptive_sampling.h``,
``film_adaptive_sampling_convergence_check`` and ``film_adaptive_sampling_filter_x/_y``;
``intern/cycles/scene/integrator.cpp``, ``Integrator::get_adaptive_sampling``),
whose per-pixel error is that of Dammertz et al., "A hierarchical automatic
stopping condition for Monte Carlo global illumination" (WSCG 2010), Section 2.1:

- the error of a pixel is ``sum_c |I_c - A_c| / (1e-4 + n(I))`` where ``I`` is the
  mean of all its samples, ``A`` the mean of half of them (Cycles' auxiliary pass
  holds every second sample; here the odd passes' half buffer), and ``n(I)`` the
  square root of the intensity ``I_r + I_g + I_b`` below 1 and the intensity itself above;
- a pixel has converged when its error is below ``5 * threshold`` (Cycles' "arbitrary
  factor" 5 on the user's noise threshold, default 0.01);
- checks run every ``adaptive_step = 16`` samples from the automatic minimum
  ``max(4, ceil(16 / threshold ** 0.3))`` samples on (64 at 0.01);
- a converged pixel is not sampled again, except that the unconverged mask is
  dilated by one pixel in x and then in y (a 3 x 3 box), so that neighbours of
  unconverged pixels go on too;
- the render ends when every pixel has converged, or at ``max_spp`` samples.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .allocation import pixel_error
from .validation import check_number

__all__ = ["ADAPTIVE_STEP", "CYCLES_THRESHOLD", "BaselineDecision", "CyclesAdaptive", "cycles_min_samples"]

#: Cycles' default noise threshold (Render > Sampling > Noise Threshold).
CYCLES_THRESHOLD = 0.01
#: Samples between two convergence checks (Cycles: a power of two, 16).
ADAPTIVE_STEP = 16
#: Cycles' factor on the user's threshold ("makes the threshold more similar to what it was before").
THRESHOLD_FACTOR = 5.0


@dataclass(frozen=True)
class BaselineDecision:
    """What a baseline says after one pass; the fields :func:`monitor.loop.passes` and its callers read."""

    stop: bool
    reason: str  #: "running", "converged" or "max_spp"
    spp: float  #: mean samples per pixel so far
    pass_index: int
    threshold: float | None = None
    active: float = 1.0  #: fraction of pixels the next pass samples
    next_budget: np.ndarray | None = field(repr=False, default=None)
    map: np.ndarray | None = field(repr=False, default=None)  #: the per-pixel error (Cycles), if checked

    def to_dict(self) -> dict:
        return {"stop": self.stop, "reason": self.reason, "spp": self.spp, "pass_index": self.pass_index,
                "threshold": self.threshold, "active": self.active, "distance": None, "stderr": None,
                "raw_distance": None}


def cycles_min_samples(threshold: float) -> int:
    """Cycles' automatic minimum samples: ``max(4, ceil(16 / threshold ** 0.3))`` (64 at 0.01)."""
    return max(4, math.ceil(16.0 / float(threshold) ** 0.3))


def _dilate(mask: np.ndarray) -> np.ndarray:
    """``mask`` grown by one pixel in x, then in y (Cycles' two box-filter passes)."""
    out = mask.copy()
    out[:, 1:] |= mask[:, :-1]
    out[:, :-1] |= mask[:, 1:]
    grown = out.copy()
    out[1:, :] |= grown[:-1, :]
    out[:-1, :] |= grown[1:, :]
    return out


class CyclesAdaptive:
    """Cycles-style adaptive sampling as a stop rule and allocator; see the module docstring.

    Parameters
    ----------
    shape : (H, W)
    threshold : float
        The user's noise threshold (Cycles' default 0.01); pixels converge below 5 times it.
    pass_spp : int
        Samples each unconverged pixel gets per pass.
    max_spp : int
        Samples per pixel (Cycles' "Max Samples") at which the render ends regardless.
    min_samples : int, optional
        Samples before the first check (default: Cycles' automatic minimum for ``threshold``).
    exposure : float
        Stops of film exposure (the display viewing's).
    """

    def __init__(self, shape, *, threshold: float = CYCLES_THRESHOLD, pass_spp: int, max_spp: int,
                 min_samples: int | None = None, exposure: float = 0.0):
        self.shape = tuple(int(s) for s in shape)
        self.pass_spp = check_number("pass_spp", pass_spp, low=0, low_inclusive=False, integer=True)
        self.max_spp = check_number("max_spp", max_spp, low=0, low_inclusive=False, integer=True)
        self.exposure = float(exposure)
        self.pass_index = 0
        self.sample = 0  # Cycles' sample index: passes times pass_spp
        self.reset(threshold, min_samples=min_samples)

    def reset(self, threshold: float, *, min_samples: int | None = None) -> None:
        """Start over at another threshold: every pixel unconverged (Cycles' reset when the threshold changes)."""
        self.threshold = check_number("threshold", threshold, low=0, low_inclusive=False)
        self.min_samples = cycles_min_samples(self.threshold) if min_samples is None else int(min_samples)
        self.converged = np.zeros(self.shape, dtype=bool)
        self._next_check = max(self.sample + 1, self.min_samples)

    def update(self, accum_sum, count, *, half, elapsed=None, next_spp=None, copy=True) -> BaselineDecision:
        """The pass's decision (the monitor's ``update``; ``elapsed``, ``next_spp`` and ``copy`` are
        not used: each unconverged pixel gets ``pass_spp`` samples a pass)."""
        if half is None:
            raise ValueError("Cycles-style sampling needs the half buffers: pass half=(sum_even, count_even, sum_odd, count_odd)")
        self.sample += self.pass_spp
        k, self.pass_index = self.pass_index, self.pass_index + 1
        spp = float(np.mean(count))
        error = None
        if self.sample >= self._next_check:
            _, _, sum_odd, count_odd = half
            error = pixel_error(accum_sum, count, sum_odd, count_odd, exposure=self.exposure)
            # A converged pixel keeps its state (Cycles returns early on it); the rest are checked.
            self.converged |= error < THRESHOLD_FACTOR * self.threshold
            self.converged &= ~_dilate(~self.converged)
            step = ADAPTIVE_STEP
            self._next_check = (self.sample // step + 1) * step
        if self.converged.all():
            return BaselineDecision(True, "converged", spp, k, self.threshold, 0.0, map=error)
        if self.sample >= self.max_spp:
            return BaselineDecision(True, "max_spp", spp, k, self.threshold, 0.0, map=error)
        budget = np.where(self.converged, 0, self.pass_spp).astype(np.int32)
        return BaselineDecision(False, "running", spp, k, self.threshold, float(np.mean(~self.converged)),
                                next_budget=budget, map=error)
