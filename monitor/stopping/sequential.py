"""Sequential sampling: evaluating the centres a decision needs, and the standard error of their mean.

An update evaluates a first batch of centres and more only while the
calibrated mean is not clear of the threshold. The margins (standard errors)
that make a decision clear are asymmetric like the errors they guard: cut short
above the threshold a decision can only delay a stop, while the centre values are
right-skewed, so a batch that missed their few large values shows a mean and a
spread both too low, and a decision below the threshold needs the wider margin.
docs/stopping.md gives the standard error's parts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..distance import collapsed_strata_variance

#: The fewest centres of an update's first batch.
SEQUENTIAL_BATCH = 64
#: Standard errors between the mean and the threshold that make a decision clear, below and above it.
SEQUENTIAL_Z = 4.0
SEQUENTIAL_Z_ABOVE = 2.5
#: Centres asked for beyond the estimate of those a decision needs: the spread of the next
#: centres is not known yet, and one more stage costs about as much as many more centres.
SEQUENTIAL_HEADROOM = 2.0
#: What :func:`centres_needed` says when no number of centres makes a decision clear.
NEEDED_ALL = 1 << 62
#: How the calibrated ``previous`` distance falls, as ``spp^-exponent``, at the updates where
#: the compared snapshot changes (doubling spp); the other updates follow 1/sqrt(spp).
SWITCH_EXPONENT = 0.2


@dataclass(frozen=True)
class Spread:
    """The spread of an update's calibrated centre values, which sizes the next stage and the next update's first batch.

    ``per_centre``: the Monte Carlo variance per centre (the first part of the
    error's variance times the centres); ``rest``: the rest of the error's
    variance (the images'); ``drawn``: centres evaluated; ``finite``: those
    with a value.
    """

    per_centre: float
    rest: float
    drawn: int
    finite: int


def mean_stderr(v: np.ndarray, stages=(), *, pixels: int | None = None, focus_area: float = 0.0):
    """Mean of the finite calibrated centre values ``v``, its standard error and their :class:`Spread`.

    ``stages``: slices of ``v``, each one grid of stratified draws (collapsed
    strata); none: uniform draws (the sample variance). ``pixels`` (the valid
    pixels) and ``focus_area`` (the mean focus area) where the compared images'
    own noise adds to the error (``previous``, ``split``); None: it does not.
    """
    ok = np.isfinite(v)
    k = int(np.count_nonzero(ok))
    nan = float("nan")
    if k == 0:
        return nan, nan, Spread(nan, nan, v.size, 0)
    w = v[ok]
    mean = float(w.mean())
    if k == 1:
        return mean, float("inf"), Spread(float("inf"), nan, v.size, 1)
    var = float(w.var(ddof=1))
    if stages:
        per_centre = sum(collapsed_strata_variance(v[s][np.isfinite(v[s])]) for s in stages) / k
    else:
        per_centre = var
    se2 = per_centre / k
    if pixels is not None:
        se2 += 2.0 * min(var * focus_area, mean * mean) / max(pixels, 1)
    stderr = math.sqrt(se2)
    return mean, stderr, Spread(per_centre, stderr ** 2 - per_centre / k, v.size, k)


def clear_z(distance: float, threshold: float) -> float:
    """Standard errors between ``distance`` and the threshold that make a decision clear."""
    return SEQUENTIAL_Z_ABOVE if distance > threshold else SEQUENTIAL_Z


def is_clear(distance: float, stderr: float, threshold: float) -> bool:
    """Whether more centres would not change the decision: the mean ``distance`` is clear of the threshold."""
    return abs(distance - threshold) > clear_z(distance, threshold) * stderr


def centres_needed(spread: Spread, distance: float, threshold: float) -> int:
    """Centres (of those drawn) after which ``distance`` would be clear (:func:`is_clear`), with headroom.

    The Monte Carlo part of the error falls as 1/n; the images' part does not,
    and when it alone fills the margin no number of centres makes the decision
    clear: :data:`NEEDED_ALL`.
    """
    margin = abs(distance - threshold)
    if spread.finite < 2 or not math.isfinite(margin):
        return NEEDED_ALL
    room = (margin / clear_z(distance, threshold)) ** 2 - spread.rest
    if not room > 0:
        return NEEDED_ALL
    return int(math.ceil(SEQUENTIAL_HEADROOM * spread.per_centre / room * spread.drawn / spread.finite))


def next_batch(spread: Spread, distance: float, *, threshold: float, n: int, spp: float, step: float,
               switches: bool) -> int:
    """The next update's first batch: the centres the margin expected then needs, from this ``spread``.

    The next distance is foreseen as falling like ``1 / sqrt(spp)`` over one
    more pass of ``step`` spp, or like ``spp^-SWITCH_EXPONENT`` where
    ``previous`` will compare against a newer snapshot then (``switches``); the
    spread follows the distance. The centres that make that margin clear, 1.25
    times (one launch where two would do the same); at least
    :data:`SEQUENTIAL_BATCH`, at most ``n``, and ``n`` where the distance is
    foreseen at or across the threshold.
    """
    if not (math.isfinite(distance) and distance > 0):  # nothing to see (e.g. a picture clipped white)
        return SEQUENTIAL_BATCH
    ratio = spread.drawn / max(spread.finite, 1)
    exponent = SWITCH_EXPONENT if switches else 0.5
    ahead = distance * (spp / (spp + step)) ** exponent if step > 0 else distance
    margin, room = distance - threshold, ahead - threshold
    # Foreseen at or across the threshold, or no spread measured (one finite value): all of n.
    if margin * room <= 0 or not math.isfinite(spread.per_centre * spread.rest):
        return n
    shrink = (ahead / distance) ** 2
    clear = (room / clear_z(ahead, threshold)) ** 2 - spread.rest * shrink
    if not clear > 0:
        return n
    want = 1.25 * SEQUENTIAL_HEADROOM * spread.per_centre * shrink / clear * ratio
    return int(min(n, max(SEQUENTIAL_BATCH, math.ceil(want))))
