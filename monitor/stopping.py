"""Perceptual stopping for progressive rendering: the convergence monitor as a hook.

A progressive loop, any loop, calls :meth:`ConvergenceMonitor.update` after each
pass with plain arrays (the radiance sum, the per-pixel sample count, optionally
the shape ids and the even/odd half buffers) and gets a :class:`Decision`: stop
or go on, why, the estimated perceptual distance of the current image to the
converged one with its standard error, and, with an :class:`~monitor.allocation.Allocator`,
the per-pixel sample budget of the next pass. The monitor knows nothing of the
renderer.

Policies, and how each turns a measured distance into an estimate of the true one
----------------------------------------------------------------------------------
Let ``X_N`` be the estimate from ``N`` samples at a pixel, with per-sample
standard deviation ``s``, so its error has standard deviation ``s / sqrt(N)``.
For small differences Delta E_L is, to first order, a norm of a linear map of
the colour difference, so dist(p) (a mean or median of Delta E_L over the
target) is positively homogeneous of degree 1 in the difference; and the
expected norm of a zero-mean Gaussian difference is proportional to its standard
deviation. Distances between two noisy estimates therefore scale like the
*standard deviation* of their difference (not its variance), and each policy
multiplies the distance it measures at a centre pixel by the ratio of standard
deviations, with the counts summed over that centre's focus (Section IV-A):

- ``reference``: ``d(reference, X_N)``, factor 1. It sees bias as well as noise.
- ``split``: ``d(X_even, X_odd)`` between the even-pass and odd-pass half
  buffers, independent estimates from ``N_e`` and ``N_o`` samples. Their
  difference has variance ``s^2 (1/N_e + 1/N_o)``, the full estimate's error
  ``s^2 / (N_e + N_o)``, so the factor is ``sqrt(N_e N_o) / (N_e + N_o)``:
  1/2 for equal halves (each half has sqrt(2) times the full error, and the
  difference of two independent ones another sqrt(2)).
- ``previous`` (the default): ``d(X_S, X_N)``, an earlier estimate of the same
  accumulation (``S`` samples) against the current one (``N``), ``M = N - S``
  samples apart. The two share ``S`` samples, so ``X_N - X_S = (M / N)(Y_M - X_S)``
  with ``Y_M`` the mean of the new samples alone: variance ``s^2 M / (N S)``. With
  ``lag=1`` (the literal previous pass) the raw distance falls like ``sqrt(M) / N``
  (as 1/k at pass k of equal passes) while the error falls like ``1 / sqrt(N)``;
  uncorrected it would stop far too early. The factor is ``sqrt(S / M)``
  (``sqrt(k - 1)`` at pass k of equal passes), exact for variance-dominated
  error at any per-pixel budgets.

In every case the measured difference is uncorrelated with the current image's
own error (sum and difference of independent estimates), so the estimate
predicts the distance of *this* image, not only its expectation.

Beyond first order: Delta E_L is nearly linear in the noise level over the
range that matters here (measured on smooth images: dist / noise constant
within 4 % from 0.5 % to 8 % relative noise), and the scaling holds there. What
the scaling cannot see is noise the new samples do not show yet: the mean of
few samples of heavy-tailed radiance (rare bright paths) is skewed, and its
mean absolute deviation is smaller than its standard deviation suggests (an
exponential: 0.74 sigma instead of the Gaussian 0.80 sigma), so with ``lag=1``
and small passes the estimate is biased low (measured: -7 % with 4-spp passes
of samples with relative deviation 2, whose pass means are exponential), and
the monitor stops early. The default
``lag="half"`` therefore compares against the kept earlier estimate with the
largest spp not above half the current one (snapshots are kept at doubling
spp): then ``S`` lies in ``(N/4, N/2]``, both sides of the difference hold a
quarter of the samples or more, like the halves of ``split``, and the factor
``sqrt(S / M)`` lies in ``(0.58, 1]``. ``lag=k`` compares ``k`` passes back, and
``scale`` multiplies every policy's factor: the knobs for calibrating on a real
renderer.

Standard error
--------------
``stderr`` combines (i) the Monte Carlo error of the mean over the centres
(Section V-D): ``sd / sqrt(n)`` for uniform draws; for the default stratified
draws (one pixel in each cell of a jittered grid per stage of the sequential
evaluation, every pixel equally likely) the collapsed-strata estimate from
pairs of neighbouring cells, which errs high and at 512 x 512 reads about a
quarter of the uniform variance at 2000 centres (dist pools over a focus, so
neighbouring centres agree), and, for ``previous`` and ``split``, (ii) the
noise realisation of the compared images and (iii) that of the current image
itself, which ``reference`` measures directly. Each of (ii) and (iii) is the
variance of a mean of per-pixel Delta E_L over the ``H W`` pixels, about
``var(dist) A / (H W)`` with ``A`` the mean focus area (dist pools about ``A``
pixels), capped at ``distance^2 / (H W)`` (a per-pixel coefficient of variation
of 1). (ii) and (iii) matter at small images (about 1 % of the distance each
at 48 x 48) and vanish at large ones.

Stop rules
----------
An update is *below* when ``distance + z * stderr < threshold`` (``z`` the
one-sided normal quantile of ``confidence``). The monitor stops with reason
``converged`` after ``patience`` consecutive below updates once the mean spp is
at least ``min_spp``; else ``max_spp`` when the mean spp reaches ``max_spp``;
else ``time_budget`` when the elapsed wall-clock time reaches ``time_budget``.
Otherwise the reason says why it goes on: ``warmup`` (nothing to compare yet),
``continue``, ``patience`` (below, not long enough) or ``min_spp``.

References
----------
Albin et al. 2002, Sections IV-A, V-D and VI-B (threshold 2.5, the imperceptibility
threshold of Section V-B); issue 3, item 3.
"""

from __future__ import annotations

import hashlib
import math
import time
from dataclasses import asdict, dataclass, field, replace
from statistics import NormalDist

import numpy as np

from . import llab
from .allocation import Allocator
from .distance import Comparison, collapsed_strata_variance, stratified_centres
from .io import decode_array, encode_array
from .options import DEFAULT_SCALE, POLICIES, SAMPLINGS, THRESHOLD
from .validation import check_choice

#: How the Monte Carlo centres are drawn (:class:`ConvergenceMonitor`'s ``sampling``).
REASONS = ("warmup", "continue", "patience", "min_spp", "converged", "max_spp", "time_budget")
STATE_VERSION = 4  # 2: snapshots carry their spp (lag="half"); 3: the allocation map; 4: sampling
#: Default imperceptibility threshold in Delta E_L units (Section V-B).
#: Default calibration multiplier. The first-order corrections below read 2-5 %
#: low on the Mitsuba Cornell box (12 % at 8 spp; `monitor experiment stopping`,
#: 30 seeds): with 1.0, 13 % of uniform-allocation stops were marginally early
#: (true distance up to 2.52 at threshold 2.5); 1.05 stopped every tested setup in time.
#: ``previous`` and ``split`` use it by default; ``reference`` needs none (1.0).
#: Sequential sampling: the fewest centres of a first batch (later passes start from
#: what the last one's spread says the margin expected next needs), and the margins
#: (standard errors) that make a decision clear, asymmetric like the errors they guard.
#: Cut short above the threshold, a decision can only delay a stop; and the centre values
#: are right-skewed, so a batch that missed their few large values shows a mean and a
#: spread both too low: a decision below the threshold needs the wider margin, while
#: above it a batch that saw a large value sees its spread too.
SEQUENTIAL_BATCH = 64
SEQUENTIAL_Z = 4.0
SEQUENTIAL_Z_ABOVE = 2.5
#: Centres asked for beyond the estimate of those a decision needs: the spread of the
#: next centres is not known yet, and one more stage costs about as much as 50-100 more
#: centres in the first (its launches, readback and host work).
SEQUENTIAL_HEADROOM = 2.0
#: What :meth:`ConvergenceMonitor._centres_needed` says when no number of centres makes a decision clear.
NEEDED_ALL = 1 << 62
#: The allocation map is made anew when the mean spp has grown by this factor since
#: the last one (the map of where error is visible changes slowly; the budgets
#: follow it every pass). 4 rather than 2: one map fewer per default render (at 8 and
#: 32 spp, not 8, 16 and 32) and the same savings (bundled scene, interpolated adaptive
#: / uniform oracle spp: 128², 10 seeds, 0.912-0.920 over the policies against
#: 0.912-0.922; 512², 6 seeds, 0.910 against 0.911); the 512² default render stopped at
#: 44 spp in 20 of 26 seeds against 18 (the map at 32 spp sees the error near the stop;
#: maps carried to the counts, d sqrt(n then / n now), instead of measured: 13 of 26).
REFRESH = 4.0
#: How the calibrated ``previous`` distance falls, as ``spp^-exponent``, at the updates where
#: the compared snapshot changes (doubling spp): measured on the bundled scene (30 seeds, 4-spp
#: passes) 0.17-0.20 at 16, 32 and 64 spp, where the other updates follow 1/sqrt(spp).
SWITCH_EXPONENT = 0.2


@dataclass(frozen=True)
class Decision:
    """What the monitor says after one update.

    ``distance`` is the calibrated estimate of the current image's distance to
    the converged one (Delta E_L), ``raw_distance`` the distance actually
    measured between the compared images, ``spp`` the mean samples per pixel so
    far, ``eta_spp`` the mean spp at which ``distance`` would reach the threshold
    if it falls like ``1 / sqrt(spp)``, ``centres`` the number of centres
    evaluated, at most ``n`` (sequential sampling stops early when the decision
    is clear). ``next_budget`` is the (H, W) int32
    budget of the next pass (``None`` without an allocator or when stopping);
    ``map`` the calibrated distance map it came from (``None`` when none was made).
    """

    stop: bool
    reason: str
    distance: float
    stderr: float
    raw_distance: float
    spp: float
    pass_index: int
    streak: int
    eta_spp: float
    elapsed: float
    centres: int = 0
    params: dict = field(repr=False, default_factory=dict)
    next_budget: np.ndarray | None = field(repr=False, default=None)
    map: np.ndarray | None = field(repr=False, default=None)

    def to_dict(self) -> dict:
        """Strict-JSON record: no per-pixel arrays (the budget's total and range), None for NaN."""
        out = {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
               for k, v in asdict(self).items() if k not in ("next_budget", "map", "params")}
        b = self.next_budget
        out["next_budget"] = None if b is None else {
            "total": int(b.sum()), "min": int(b.min()), "max": int(b.max())}
        return out


def _digest(a) -> str | None:
    if a is None:
        return None
    a = np.ascontiguousarray(a)
    h = hashlib.sha256(a.dtype.str.encode() + str(a.shape).encode())
    h.update(a.tobytes())
    return h.hexdigest()


def _check_number(name, value, *, low=None, allow_none=False, integer=False, low_inclusive=True):
    if value is None and allow_none:
        return None
    ok_type = (int, np.integer) if integer else (int, float, np.integer, np.floating)
    if isinstance(value, bool) or not isinstance(value, ok_type) or not math.isfinite(value):
        kind = "an integer" if integer else "a finite number"
        raise ValueError(f"{name} must be {kind}, got {value!r}")
    if low is not None and (value < low or (value == low and not low_inclusive)):
        bound = ">=" if low_inclusive else ">"
        raise ValueError(f"{name} must be {bound} {low}, got {value}")
    return int(value) if integer else float(value)


def _accumulation(name, accum_sum, count, *, floor=None):
    """Validated (sum (H, W, 3), count (H, W)) of one accumulation, as given (no copies).

    ``floor``: the validated count of an earlier update; the count must not be
    below it anywhere (one comparison then shows it non-negative too).
    """
    s = np.asarray(accum_sum)
    if s.ndim != 3 or s.shape[2] != 3 or not np.issubdtype(s.dtype, np.number):
        raise ValueError(f"{name} sum must be an (H, W, 3) numeric array, got shape {s.shape}")
    c = np.asarray(count)
    if c.ndim == 3 and c.shape[2] == 1:
        c = c[..., 0]
    if c.ndim == 0:
        c = np.full(s.shape[:2], c)
    if c.shape != s.shape[:2] or not np.issubdtype(c.dtype, np.number):
        raise ValueError(f"{name} count must be a number or an {s.shape[:2]} array, got shape {c.shape}")
    if floor is not None and floor.shape != c.shape:
        raise ValueError(f"accumulation shape changed from {floor.shape} to {c.shape} between updates")
    grew = floor is None or not np.any(c < floor)
    if floor is not None and grew and np.issubdtype(c.dtype, np.integer):
        return s, c
    if np.issubdtype(c.dtype, np.integer):  # finite by type: one reduction checks it
        ok = c.size == 0 or c.min() >= 0
    else:
        ok = bool(np.isfinite(c).all() and (c >= 0).all())
    if not ok:
        raise ValueError(f"{name} count must hold finite non-negative sample counts")
    if not grew:
        raise ValueError("count decreased since an earlier update: give the running accumulation, not one pass")
    return s, c


def _at_most_half(t, spp) -> bool:
    """Whether a snapshot of mean count ``t`` is one ``previous`` (lag "half") may compare ``spp`` against."""
    return t <= spp / 2 * (1 + 1e-9)


def _mean(c) -> float:
    """Mean of a count array (integer counts summed exactly)."""
    return int(c.sum()) / c.size if np.issubdtype(c.dtype, np.integer) else float(c.mean())


def _focus_bounds(comparison: Comparison, ys, xs):
    """Each pixel's focus rows ``[y0, y1)`` and columns ``[x0, x1)`` (Section IV-A), clipped."""
    f = comparison.field
    h, w = comparison.shape
    return (np.maximum(ys - f.focus_y[0][ys], 0), np.minimum(ys + f.focus_y[1][ys], h - 1) + 1,
            np.maximum(xs - f.focus_x[0][xs], 0), np.minimum(xs + f.focus_x[1][xs], w - 1) + 1)


def focus_sum(a: np.ndarray, comparison: Comparison) -> np.ndarray:
    """Sum of the (H, W) array ``a`` over each pixel's focus window (Section IV-A), clipped.

    Separable: the window's columns depend on the column only and its rows on the
    row only, so a row pass and a column pass of prefix sums give every window.
    """
    h, w = a.shape
    y0, y1, x0, x1 = _focus_bounds(comparison, np.arange(h), np.arange(w))
    cx = np.zeros((h, w + 1))
    np.cumsum(a, axis=1, out=cx[:, 1:])
    rows = cx[:, x1] - cx[:, x0]
    cy = np.zeros((h + 1, w))
    np.cumsum(rows, axis=0, out=cy[1:])
    return cy[y1] - cy[y0]


def _previous_factor(before, total):
    """``previous``: ``sqrt(S / M)`` from the focus sums of the old count (S) and the current (S + M).

    In place where it can (a whole map's sums: each 2 MB temporary costs its page faults).
    """
    new = np.subtract(total, before, dtype=np.float64)
    out = np.empty(new.shape)
    with np.errstate(invalid="ignore", divide="ignore"):
        np.divide(before, new, out=out)
        np.sqrt(out, out=out)
    out[~(new > 0)] = np.nan
    return out


def _split_factor(ne, no):
    """``split``: ``sqrt(N_e N_o) / (N_e + N_o)`` from the halves' focus sums (in place, as above)."""
    out = np.empty(np.broadcast(ne, no).shape)
    np.multiply(ne, no, out=out)
    with np.errstate(invalid="ignore", divide="ignore"):
        np.sqrt(out, out=out)
        np.divide(out, np.add(ne, no), out=out)
    out[~((np.asarray(ne) > 0) & (np.asarray(no) > 0))] = np.nan
    return out


class ConvergenceMonitor:
    """Decides after each pass of a progressive render whether it is perceptually done.

    Parameters
    ----------
    policy
        ``previous`` (the estimate ``lag`` passes ago), ``reference`` (a given
        high-spp image) or ``split`` (even against odd half buffers); see the
        module docstring for how each is calibrated.
    reference
        (H, W, 3) image for ``policy="reference"``, in ``colour_space``.
    threshold
        Imperceptibility threshold in Delta E_L (2.5, Section V-B).
    patience
        Consecutive below-threshold updates needed to stop.
    min_spp, max_spp
        Mean samples per pixel before which the monitor never converges, and at
        which it stops regardless (``None``: no cap).
    time_budget
        Wall-clock seconds after which it stops (``None``: no budget); measured
        from construction unless ``update`` is given ``elapsed``.
    n, seed
        Centres of the Monte Carlo global distance (Section V-D), at most, and
        the seed from which every pass's draws derive.
    lag, scale
        What ``previous`` compares against: ``"half"`` (the kept estimate with
        the largest spp not above half the current one) or a number of passes
        back (1: the literal previous pass); and a multiplier on every
        policy's calibration factor.
    confidence
        One-sided confidence in [0.5, 1) that the Monte Carlo mean is below the
        threshold; 0.5 compares the mean itself.
    fov_x, fov_y, ppd, ids, colour_space, white_luminance, luminance, pool, surround, chroma
        Viewing and metric options of :class:`~monitor.distance.Comparison`.
    allocation
        An :class:`~monitor.allocation.Allocator` for the next pass's budget, or
        ``None`` (the loop keeps its own, uniform, budget).
    pass_spp
        Mean budget of the next pass; ``None`` repeats the last pass's mean.
    sequential
        Evaluate a first batch of centres (64, or what the last update's spread
        says the margin expected now needs), and more only while the decision
        is not yet clear (the mean within 2.5 standard errors above the
        threshold or 4 below it), as many as the measured spread says it takes.
        With uniform draws these are prefixes of the same ``n`` draws, so it
        skips work and decides as all ``n`` would except, rarely, above the
        threshold, where it can only delay a stop.
    sampling
        ``"stratified"`` (default): each stage of centres is one pixel per cell
        of its own jittered grid over the image
        (:func:`~monitor.distance.stratified_centres`); ``"uniform"``: the
        paper's draws, uniform with replacement. Both are unbiased; stratified
        draws need fewer centres for the same standard error (module docstring).
    """

    def __init__(
        self, *, policy: str = "previous", reference=None, threshold: float = THRESHOLD,
        patience: int = 2, min_spp: float = 0, max_spp: float | None = None,
        time_budget: float | None = None, n: int = 2000, seed: int = 0, lag: int | str = "half",
        scale: float | None = None, confidence: float = 0.95, fov_x: float | None = None,
        fov_y: float | None = None, ppd: float | None = None, ids=None,
        colour_space: str = "srgb-linear", white_luminance: float | None = None,
        luminance: float = llab.L_PAPER, pool: str = "mean", surround: str = "smooth",
        chroma: str = "luo1996", allocation: Allocator | None = None, pass_spp: float | None = None,
        sequential: bool = True, sampling: str = "stratified",
    ):
        if policy not in POLICIES:
            raise ValueError(f"policy must be one of {', '.join(POLICIES)}, got {policy!r}")
        if (policy == "reference") != (reference is not None):
            raise ValueError("give a reference image exactly when policy='reference'")
        self.threshold = _check_number("threshold", threshold, low=0, low_inclusive=False)
        self.patience = _check_number("patience", patience, low=1, integer=True)
        self.min_spp = _check_number("min_spp", min_spp, low=0)
        self.max_spp = _check_number("max_spp", max_spp, low=0, low_inclusive=False, allow_none=True)
        if self.max_spp is not None and self.max_spp < self.min_spp:
            raise ValueError(f"max_spp ({max_spp}) must not be below min_spp ({min_spp})")
        self.time_budget = _check_number("time_budget", time_budget, low=0, low_inclusive=False, allow_none=True)
        self.n = _check_number("n", n, low=1, integer=True)
        self.seed = _check_number("seed", seed, low=0, integer=True)
        if isinstance(lag, str) and lag != "half":
            raise ValueError(f"lag must be 'half' or a positive number of passes, got {lag!r}")
        self.lag = lag if lag == "half" else _check_number("lag", lag, low=1, integer=True)
        if scale is None:  # `reference` measures the distance itself: no margin needed
            scale = 1.0 if policy == "reference" else DEFAULT_SCALE
        self.scale = _check_number("scale", scale, low=0, low_inclusive=False)
        self.confidence = _check_number("confidence", confidence, low=0.5)
        if self.confidence >= 1:
            raise ValueError(f"confidence must lie in [0.5, 1), got {confidence}")
        self.pass_spp = _check_number("pass_spp", pass_spp, low=0, low_inclusive=False, allow_none=True)
        if allocation is not None and not isinstance(allocation, Allocator):
            raise TypeError(f"allocation must be a monitor.allocation.Allocator or None, got {type(allocation).__name__}")
        if white_luminance is None:
            raise ValueError("white_luminance is required: the input luminance of the reference white (e.g. the light's)")
        if (fov_x is None) == (ppd is None):
            raise ValueError("give exactly one of fov_x (camera aperture, degrees) or ppd (pixels per degree)")
        self.policy, self.allocation = policy, allocation
        self.sequential = bool(sequential)
        self.sampling = check_choice(sampling, SAMPLINGS, "sampling")
        # A copy: the monitor reuses its prepared form from pass to pass (Comparison's ``reuse``).
        self.reference = None if reference is None else np.array(reference, copy=True)
        if self.reference is not None and (self.reference.ndim != 3 or self.reference.shape[2] != 3):
            raise ValueError(f"reference must be an (H, W, 3) image, got shape {self.reference.shape}")
        self.ids = None if ids is None else np.array(ids, copy=True)  # reused from pass to pass, like the reference
        self._digests = {"reference_sha256": _digest(self.reference), "ids_sha256": _digest(self.ids)}
        self._metric = {
            "fov_x": fov_x, "fov_y": fov_y, "ppd": ppd, "colour_space": colour_space,
            "white_luminance": white_luminance, "luminance": luminance, "pool": pool,
            "surround": surround, "chroma": chroma,
        }
        self._z = NormalDist().inv_cdf(self.confidence) if self.confidence > 0.5 else 0.0
        self.pass_index = 0
        self.streak = 0
        self.last_spp = 0.0
        self._history: list = []  # (mean spp, sum, count) snapshots kept for `previous`
        self._map = None  # (mean spp, calibrated allocation map) last made
        self._area = None  # (viewing key, focus area per pixel, its mean)
        self._weights = None  # (the allocation map, its weights, their running sum): made once per map
        self._counts_kept = []  # the last two (count array, shape, its focus sums)
        self._last = None  # the last Comparison: its prepared reference serves the next while it is the same
        self._batch = SEQUENTIAL_BATCH  # centres of the next update's first batch (sequential sampling)
        self._elapsed0 = 0.0
        self._t0 = time.monotonic()

    # ------------------------------------------------------------------ params
    @property
    def params(self) -> dict:
        """Resolved parameters, JSON-serialisable (the reference and ids by digest)."""
        return {
            "policy": self.policy, "threshold": self.threshold, "patience": self.patience,
            "min_spp": self.min_spp, "max_spp": self.max_spp, "time_budget": self.time_budget,
            "n": self.n, "seed": self.seed, "lag": self.lag, "scale": self.scale,
            "confidence": self.confidence, "pass_spp": self.pass_spp, "sequential": self.sequential,
            "sampling": self.sampling,
            **self._metric,
            "allocation": None if self.allocation is None else self.allocation.params,
            **self._digests,
        }

    # ------------------------------------------------------------------ update
    def update(self, accum_sum, count, *, ids=None, half=None, elapsed: float | None = None,
               next_spp: float | None = None, copy: bool = True) -> Decision:
        """Take the accumulation after a pass and decide.

        Parameters
        ----------
        accum_sum, count
            (H, W, 3) radiance sum and the (H, W) sample count (or one number).
        ids
            (H, W) shape ids for this update (default: the constructor's).
        half
            ``(sum_even, count_even, sum_odd, count_odd)``, required by ``split``.
        elapsed
            Seconds since the render started (default: the monitor's clock).
        next_spp
            Mean budget of the next pass (default: ``pass_spp``, else the last pass's).
        copy
            ``False``: ``accum_sum`` and ``count`` are the caller's to give away (fresh
            arrays, such as :class:`~monitor.render.ProgressiveRenderer`'s ``sum`` and
            ``count`` return), so ``previous`` keeps them as they are instead of copying
            them; they must not change afterwards.
        """
        # ``previous`` checks growth against its latest snapshot.
        floor = self._history[-1][2] if self.policy == "previous" and self._history else None
        s, c = _accumulation("accumulation", accum_sum, count, floor=floor)
        ids = self.ids if ids is None else np.asarray(ids)
        if self.reference is not None and self.reference.shape != s.shape:
            raise ValueError(f"reference has shape {self.reference.shape} but the accumulation has {s.shape}")
        if elapsed is None:
            elapsed = self._elapsed0 + time.monotonic() - self._t0
        elapsed = _check_number("elapsed", elapsed, low=0)
        spp = _mean(c)
        budget_spp = None
        if self.allocation is not None:
            budget_spp = next_spp if next_spp is not None else (self.pass_spp or spp - self.last_spp)
            if not budget_spp > 0:
                raise ValueError(
                    f"the next pass's mean budget must be positive, got {budget_spp} (the count did not "
                    "grow since the last update); give next_spp or pass_spp"
                )
        # Copied before it is compared (the caller's loop keeps accumulating into its own buffers),
        # so that the copy's prepared image serves when a later update compares against it.
        keep = self._keeps(spp)
        if keep and copy:
            s, c = np.array(s, copy=True), np.array(c, copy=True)
        pair = self._pair(s, c, half, spp)
        distance = stderr = raw = float("nan")
        cal_map = new_map = None
        evaluated = 0
        if pair is not None:
            a, b, factor, prepared = pair
            # The split halves are the loop's own buffers, changed in place: never reused.
            reuse = None if self.policy == "split" else [r for r in (self._last, prepared) if r is not None]
            # Deferred: the device prepares the new estimate while the first batch is set up; the
            # batch's dist checks the pair before the update returns.
            cmp = Comparison.from_accumulations(*a, *b, ids=ids, reuse=reuse, defer=True, **self._metric)
            centres, values, distance, stderr, spread = self._global(cmp, factor)
            batch = self._next_batch(spread, distance, spp, keep)
            evaluated = int(values.size)
            done = np.isfinite(values)
            raw = float(values[done].mean()) if done.any() else float("nan")
            if self.allocation is not None and self.allocation.mode == "adaptive":
                if self._map is None or spp >= REFRESH * self._map[0]:
                    known = (centres, values)
                    fresh = self.allocation.distance_map(cmp, step=self._seed("allocation"), initial=known)
                    if factor is not None:
                        fresh *= factor(self._focus_counts(a[1], cmp, "reference"),
                                        self._focus_counts(b[1], cmp, "test"))
                    fresh *= self.scale
                    new_map = (spp, fresh)
                cal_map = (new_map or self._map)[1]
        budget = None
        if self.allocation is not None:
            kept = self._weights
            if kept is None or kept[0] is not cal_map or kept[1].shape != c.shape:
                w = np.ones(c.shape) if cal_map is None else self.allocation.weights(cal_map)
                kept = (cal_map, w, np.cumsum(w.ravel()))
            budget = self.allocation.round(kept[1], float(budget_spp), step=self._seed("allocation"), running=kept[2])
        # Nothing above changed the monitor; from here on the update is committed.
        if pair is not None:
            self._last, self._batch = cmp, batch
        if self.allocation is not None:
            self._weights = kept
        if new_map is not None:
            self._map = new_map
        if self.policy == "previous":
            self._remember(s, c, spp, keep, None if pair is None else cmp.prepared("test"))
        decision = self._decide(distance, stderr, raw, spp, elapsed)
        if decision.stop:
            budget = None
        decision = replace(decision, params=self.params, next_budget=budget, map=cal_map, centres=evaluated)
        self.pass_index += 1
        self.last_spp = spp
        return decision

    def _global(self, cmp, factor):
        """Section V-D with the calibration ``factor``, evaluated in stages (sequential sampling).

        ``uniform`` sampling draws the ``n`` centres up front from the pass's
        seed and each stage evaluates a longer prefix of them; ``stratified``
        draws each stage as its own jittered grid over the image
        (:func:`~monitor.distance.stratified_centres`, at most ``n`` centres in
        all), whose standard error is the collapsed-strata one. With
        ``sequential`` a first batch is evaluated, and evaluation ends as soon
        as the calibrated mean is clear of the threshold (:meth:`_clear`:
        ``SEQUENTIAL_Z_ABOVE`` standard errors above it, or ``SEQUENTIAL_Z``
        below it), where more centres would not change the decision (far from
        convergence, a few dozen suffice). Otherwise the next stage grows the
        centres to the number the measured spread says makes the decision clear
        (:meth:`_centres_needed`), at least twice the last, at most ``n``. The
        first batch is ``self._batch`` (:meth:`_next_batch`). ``factor``: the
        policy's calibration from both accumulations' counts summed over each
        centre's focus (which the kernel sums in the same launch), or None (1).
        Returns the centres evaluated, their values, the mean, its stderr and
        the spread that sized the stages (:meth:`_mean_stderr`).
        """
        seed = self._seed("global")
        drawn = cmp.draw_centres(self.n, seed=seed) if self.sampling == "uniform" else None
        centres = np.empty(0, dtype=np.int64)
        values = np.empty(0, dtype=np.float32)
        f = np.empty(0)
        stages = []  # stratified: where each stage's grid lies in ``values``
        stop = self.n if not self.sequential else min(self.n, self._batch)
        while True:
            # Each stage also costs its launches, readback and host work: few stages, each sized by the last.
            if drawn is not None:
                batch = drawn[centres.size:stop]
            else:
                rng = np.random.default_rng([seed, len(stages)])
                batch = stratified_centres(cmp.shape, stop - centres.size, rng, at_most=True)
                stages.append(slice(centres.size, centres.size + batch.size))
            if factor is None:
                d, fb = cmp.dist(batch), np.ones(batch.size)
            else:
                d, n_a, n_b = cmp.dist(batch, with_counts=True)
                fb = factor(n_a, n_b)
            centres, values, f = (np.concatenate(p) for p in ((centres, batch), (values, d), (f, fb * self.scale)))
            v = values.astype(np.float64) * f
            distance, stderr, spread = self._mean_stderr(v, cmp, stages)
            if self._clear(distance, stderr) or stop >= self.n:
                break
            stop = min(self.n, max(2 * stop, self._centres_needed(spread, distance)))
        return centres, values, distance, stderr, spread

    def _next_batch(self, spread, distance, spp, keep) -> int:
        """The next update's first batch: the centres the margin expected then needs, from this spread.

        The next distance is foreseen as falling like ``1 / sqrt(spp)`` over one
        more pass like the last, or like ``spp^-SWITCH_EXPONENT`` where
        ``previous`` will compare against a newer snapshot then (``keep``: this
        update's accumulation is kept); the spread (``spread``, as
        :meth:`_global` returns it) follows the distance. The centres that make
        that margin clear (:meth:`_centres_needed`'s rule), 1.25 times: one launch
        where two would do the same; at least ``SEQUENTIAL_BATCH``, at most ``n``,
        and ``n`` where the distance is foreseen at or across the threshold.
        """
        if not math.isfinite(distance):
            return SEQUENTIAL_BATCH
        per_centre, rest, drawn, finite = spread
        ratio = drawn / max(finite, 1)
        step = spp - self.last_spp
        exponent = SWITCH_EXPONENT if self._switches(spp, spp + step, keep) else 0.5
        ahead = distance * (spp / (spp + step)) ** exponent if step > 0 else distance
        margin, room = distance - self.threshold, ahead - self.threshold
        # Foreseen at or across the threshold, or no spread measured (one finite value): all of n.
        if margin * room <= 0 or not math.isfinite(per_centre * rest):
            return self.n
        shrink = (ahead / distance) ** 2
        clear = (room / self._clear_z(ahead)) ** 2 - rest * shrink
        if not clear > 0:
            return self.n
        want = 1.25 * SEQUENTIAL_HEADROOM * per_centre * shrink / clear * ratio
        return int(min(self.n, max(SEQUENTIAL_BATCH, math.ceil(want))))

    def _switches(self, spp, later, keep) -> bool:
        """Whether ``previous`` (lag "half") compares an update at ``later`` spp against a newer snapshot than now."""
        if self.policy != "previous" or self.lag != "half":
            return False
        kept = [h[0] for h in self._history] + ([spp] if keep else [])

        def used(at):
            return max((t for t in kept if _at_most_half(t, at)), default=None)

        return used(later) != used(spp)

    def _clear_z(self, distance) -> float:
        """Standard errors between ``distance`` and the threshold that make a decision clear."""
        return SEQUENTIAL_Z_ABOVE if distance > self.threshold else SEQUENTIAL_Z

    def _clear(self, distance, stderr) -> bool:
        """Whether more centres would not change the decision: the mean ``distance`` is clear of the threshold."""
        return abs(distance - self.threshold) > self._clear_z(distance) * stderr

    def _centres_needed(self, spread, distance):
        """Centres (of those drawn) after which ``distance`` would be clear (:meth:`_clear`), with headroom.

        ``spread``: :meth:`_mean_stderr`'s. The Monte Carlo part of the error,
        ``per_centre`` over the finite values, falls as 1/n; the images' part
        does not, and when it alone fills the margin no number of centres makes
        the decision clear: all of them are evaluated.
        """
        per_centre, rest, drawn, finite = spread
        margin = abs(distance - self.threshold)
        if finite < 2 or not math.isfinite(margin):
            return NEEDED_ALL
        room = (margin / self._clear_z(distance)) ** 2 - rest
        if not room > 0:
            return NEEDED_ALL
        return int(math.ceil(SEQUENTIAL_HEADROOM * per_centre / room * drawn / finite))

    def _mean_stderr(self, v, cmp, stages=()):
        """Mean of the calibrated centre values' finite ones, its standard error (module docstring),
        and their spread ``(per_centre, rest, drawn, finite)``: the Monte Carlo variance per
        centre (the first part of the error times the centres), the rest of the error's
        variance (the images'), the centres drawn (``v.size``) and the finite values among them.

        ``stages``: slices of ``v``, each one grid of stratified draws (collapsed
        strata); none: uniform draws (the sample variance).
        """
        ok = np.isfinite(v)
        k = int(np.count_nonzero(ok))
        nan = float("nan")
        if k == 0:
            return nan, nan, (nan, nan, v.size, 0)
        w = v[ok]
        mean = float(w.mean())
        if k == 1:
            return mean, float("inf"), (float("inf"), nan, v.size, 1)
        var = float(w.var(ddof=1))
        if stages:
            per_centre = sum(collapsed_strata_variance(v[s][np.isfinite(v[s])]) for s in stages) / k
        else:
            per_centre = var
        se2 = per_centre / k
        if self.policy != "reference":
            pixels = cmp.shape[0] * cmp.shape[1] - cmp.invalid
            se2 += 2.0 * min(var * self._focus_area(cmp), mean * mean) / max(pixels, 1)
        stderr = math.sqrt(se2)
        return mean, stderr, (per_centre, stderr ** 2 - per_centre / k, v.size, k)

    def _focus_area(self, cmp, *, mean: bool = True):
        """Focus area (pixels) per pixel, or its mean; it depends on the viewing only, so it is kept."""
        key = (cmp.shape, tuple(sorted(cmp.field.params.items())))
        if self._area is None or self._area[0] != key:
            # The clipped window's rows depend on the row only and its columns on the column only.
            y0, y1, x0, x1 = _focus_bounds(cmp, np.arange(cmp.shape[0]), np.arange(cmp.shape[1]))
            area = np.outer(y1 - y0, x1 - x0).astype(np.float64)
            self._area = (key, area, float(area.mean()))
        return self._area[2] if mean else self._area[1]

    def _seed(self, what: str) -> int:
        """A seed for this pass's draws of ``what``: a function of (seed, pass, what) only."""
        tag = {"global": 0, "allocation": 1}[what]
        return int(np.random.SeedSequence([self.seed, self.pass_index, tag]).generate_state(1)[0])

    def _pair(self, s, c, half, spp):
        """``((sum, count) a, (sum, count) b, factor, prepared)`` to compare, or None (warm-up).

        ``factor(n_a, n_b)``: the policy's calibration (module docstring) from the
        counts of ``a`` and ``b`` summed over each focus; None where it is 1.
        ``prepared``: ``a`` as laid out on the device when it was compared as
        the test of an earlier update, or None.
        """
        if self.policy == "reference":
            return (self.reference, None), (s, c), None, None
        if self.policy == "split":
            if half is None or len(half) != 4:
                raise ValueError("policy='split' needs half=(sum_even, count_even, sum_odd, count_odd)")
            se, ce = _accumulation("even half", half[0], half[1])
            so, co = _accumulation("odd half", half[2], half[3])
            if se.shape != s.shape or so.shape != s.shape:
                raise ValueError(f"half buffers must have the accumulation's shape {s.shape}, got {se.shape} and {so.shape}")
            if not (ce.any() and co.any()):
                return None

            return (se, ce), (so, co), _split_factor, None
        old = self._reference_snapshot(spp)
        if old is None:
            return None
        return old[:2], (s, c), _previous_factor, old[2]

    def _focus_counts(self, count, cmp, which) -> np.ndarray:
        """(H, W) samples summed over each pixel's focus, for a whole map's calibration.

        ``count``: the ``which`` accumulation's of ``cmp``. A uniform count needs
        no sums; the sums of the last two snapshots' counts are kept (the one
        ``previous`` compares against stays for several passes); the others are
        summed on the device (:meth:`~monitor.distance.Comparison.focus_counts`).
        """
        flat = count.ravel()
        if flat[0] == flat.min() == flat.max():
            return flat[0] * self._focus_area(cmp, mean=False)
        for kept in self._counts_kept:
            if kept[0] is count and kept[1] == cmp.shape:
                return kept[2]
        sums = cmp.focus_counts(which)
        if any(h[2] is count for h in self._history):
            self._counts_kept = [(count, cmp.shape, sums), *self._counts_kept[:1]]
        return sums

    def _reference_snapshot(self, spp):
        """The kept (sum, count, prepared image or None) that ``previous`` compares against now, or None."""
        if self.lag == "half":
            older = [h for h in self._history if _at_most_half(h[0], spp)]
            return older[-1][1:] if older else None
        return self._history[0][1:] if len(self._history) >= self.lag else None

    def _keeps(self, spp) -> bool:
        """Whether ``previous`` keeps this accumulation (``spp`` its mean count): a later update may compare against it."""
        if self.policy != "previous":
            return False
        # With lag "half": snapshots at doubling spp.
        return self.lag != "half" or not self._history or spp >= 2 * self._history[-1][0]

    def _remember(self, s, c, spp, keep, prepared):
        """Keep the monitor's own copies ``s``, ``c`` when ``keep`` (:meth:`_keeps`), with their prepared image."""
        h = self._history
        if self.lag == "half":
            # Those older than the snapshot used now are never used again.
            older = [i for i, (t, *_) in enumerate(h) if _at_most_half(t, spp)]
            if older:
                del h[:older[-1]]
        if keep:
            h.append((spp, s, c, prepared))
        if self.lag != "half":
            del h[:-self.lag]

    def _decide(self, distance, stderr, raw, spp, elapsed) -> Decision:
        below = math.isfinite(distance) and distance + self._z * stderr < self.threshold
        self.streak = self.streak + 1 if below else 0
        stop = True
        if below and self.streak >= self.patience and spp >= self.min_spp:
            reason = "converged"
        elif self.max_spp is not None and spp >= self.max_spp:
            reason = "max_spp"
        elif self.time_budget is not None and elapsed >= self.time_budget:
            reason = "time_budget"
        else:
            stop = False
            if not math.isfinite(distance):
                reason = "warmup"
            elif self.streak >= self.patience:
                reason = "min_spp"
            else:
                reason = "patience" if below else "continue"
        eta = spp * (distance / self.threshold) ** 2 if math.isfinite(distance) else float("nan")
        return Decision(
            stop=stop, reason=reason, distance=distance, stderr=stderr, raw_distance=raw, spp=spp,
            pass_index=self.pass_index, streak=self.streak, eta_spp=float(eta), elapsed=elapsed,
        )

    # ------------------------------------------------------------------ state
    def state(self) -> dict:
        """Everything needed to resume with identical decisions, JSON-serialisable.

        Arrays the monitor holds (the estimates ``previous`` compares against)
        are stored exactly, base64-encoded; the reference and constructor ids
        are not stored (give them again to :meth:`from_state`), only their digests.
        """
        return {
            "version": STATE_VERSION, "params": self.params, "pass_index": self.pass_index,
            "streak": self.streak, "last_spp": self.last_spp, "batch": self._batch,
            "elapsed": self._elapsed0 + time.monotonic() - self._t0,
            "history": [{"spp": t, "sum": encode_array(s), "count": encode_array(c)} for t, s, c, _ in self._history],
            "map": None if self._map is None else {"spp": self._map[0], "map": encode_array(self._map[1])},
        }

    @classmethod
    def from_state(cls, state: dict, *, reference=None, ids=None) -> "ConvergenceMonitor":
        """Rebuild a monitor from :meth:`state`; ``reference`` and ``ids`` as originally given."""
        if not isinstance(state, dict) or state.get("version") != STATE_VERSION:
            got = state.get("version") if isinstance(state, dict) else type(state).__name__
            raise ValueError(f"not a monitor state of version {STATE_VERSION} (got {got!r}): made by another "
                             "version of monitor, it cannot be resumed; render again")
        p = dict(state["params"])
        for name, given in (("reference", reference), ("ids", ids)):
            want = p.pop(f"{name}_sha256")
            if _digest(None if given is None else np.asarray(given)) != want:
                raise ValueError(f"{name} differs from the one the state was saved with; pass the same {name}")
        alloc = p.pop("allocation")
        m = cls(**p, reference=reference, ids=ids, allocation=None if alloc is None else Allocator(**alloc))
        m.pass_index, m.streak, m.last_spp = int(state["pass_index"]), int(state["streak"]), float(state["last_spp"])
        m._elapsed0 = float(state["elapsed"])
        m._batch = int(state.get("batch", SEQUENTIAL_BATCH))
        m._history = [(float(h["spp"]), decode_array(h["sum"]), decode_array(h["count"]), None) for h in state["history"]]
        if state.get("map") is not None:
            m._map = (float(state["map"]["spp"]), decode_array(state["map"]["map"]))
        return m
