"""The convergence monitor: a hook a progressive loop calls after each pass (docs/stopping.md)."""

from __future__ import annotations

import hashlib
import math
import time
from dataclasses import asdict, dataclass, field, replace
from typing import Callable

import numpy as np

from .. import llab
from ..allocation import Allocator, pixel_error, relative_noise
from ..distance import Comparison, PreparedImage, check_metric, prepare_image, shape_labels, stratified_centres
from ..options import CONFIDENCE, GLOBAL_N, MONITOR_SAMPLING, PATIENCE, POLICIES, SAMPLINGS, THRESHOLD
from ..validation import check_choice, check_number
from ..viewing import Viewing
from . import policies, sequential
from .policies import Snapshot
from .rate import RATE_MIN, RATE_SPAN, decay_fit, falling, follows_rate, multiplier, rate_stderr
from .rule import StopRule, default_scale
from .sequential import SEQUENTIAL_BATCH, Spread

STATE_VERSION = 7
#: The allocation map is made anew when the mean spp has grown by this factor since the
#: last one: where error is visible changes slowly, and the budgets follow the map every pass.
REFRESH = 4.0


@dataclass(frozen=True)
class Decision:
    """What the monitor says after one update.

    ``distance`` is the calibrated estimate of the current image's distance to
    the converged one (Delta E_L), ``raw_distance`` the distance actually
    measured between the compared images, ``spp`` the mean samples per pixel so
    far, ``eta_spp`` the mean spp at which ``distance`` would reach the threshold
    if it falls like ``spp^-rate_exponent`` (``1 / sqrt(spp)`` where none was fitted), ``centres`` the number of centres
    evaluated, at most ``n`` (sequential sampling stops early when the decision
    is clear). ``next_budget`` is the (H, W) int32
    budget of the next pass, should the caller go on (``None`` without an allocator);
    ``map`` the calibrated distance map it came from (``None`` when none was made), ``map_spp``
    the mean spp it was made at. ``scale`` is the calibration multiplier the update used and
    ``rate_exponent`` the exponent of the estimate's fall it came from (``None``: not fitted).
    ``stderr`` is the standard error of ``distance`` the stop rule uses: the Monte Carlo
    mean's, and where the rate is followed the fitted exponent's share, in quadrature
    (:func:`~monitor.stopping.rate.rate_stderr`).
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
    #: mean spp of the render ``map`` was measured at (maps are refreshed only every few passes)
    map_spp: float | None = None
    scale: float | None = None
    rate_exponent: float | None = None

    def to_dict(self) -> dict:
        """Strict-JSON record: no per-pixel arrays (the budget's total and range), None for NaN."""
        out = {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
               for k, v in asdict(self).items() if k not in ("next_budget", "map", "params")}
        b = self.next_budget
        out["next_budget"] = None if b is None else {
            "total": int(b.sum()), "min": int(b.min()), "max": int(b.max())}
        return out


@dataclass(frozen=True)
class AllocationMap:
    """A calibrated allocation map and the mean spp it was made at."""

    spp: float
    map: np.ndarray


@dataclass(frozen=True)
class Pair:
    """What an update compares: two prepared images, their counts and the policy's correction.

    ``factor(n_a, n_b)``: the calibration (docs/stopping.md) from the counts of
    ``a`` and ``b`` summed over each focus, None where it is 1.
    ``snapshot_at``: for ``previous``, where in the history ``a`` lies.
    """

    a: PreparedImage
    b: PreparedImage
    count_a: np.ndarray | None
    count_b: np.ndarray
    factor: Callable | None = None
    snapshot_at: int | None = None


@dataclass(frozen=True)
class Estimate:
    """The Monte Carlo global distance of a pair (:meth:`ConvergenceMonitor._global`): the centres evaluated,
    their values, the calibrated mean, its standard error and their spread."""

    centres: np.ndarray
    values: np.ndarray
    distance: float
    stderr: float
    spread: Spread


@dataclass(frozen=True)
class Measurement:
    """One update's estimate (:meth:`ConvergenceMonitor._measure`); NaN distances where nothing was compared."""

    distance: float = float("nan")
    stderr: float = float("nan")
    raw: float = float("nan")
    centres: int = 0
    batch: int | None = None  # the next update's first batch
    pair: Pair | None = None  # what was compared
    map: AllocationMap | None = None  # the allocation map the budget follows (made now or kept)
    new_map: bool = False  # whether ``map`` was made at this update
    scale: float | None = None  # the calibration multiplier used
    alpha: float | None = None  # the fitted exponent it came from


#: What each policy compares, for messages.
_COMPARED = {"previous": "the accumulation and an earlier state of it", "split": "its even and odd passes",
             "reference": "the reference and the accumulation"}


def _digest(a) -> str | None:
    if a is None:
        return None
    a = np.ascontiguousarray(a)
    h = hashlib.sha256(a.dtype.str.encode() + str(a.shape).encode())
    h.update(a.tobytes())
    return h.hexdigest()


def _halves(s, half, needs: str):
    """``half``, validated against the accumulation sum ``s``: ``(sum_even, count_even, sum_odd, count_odd)``."""
    if half is None or len(half) != 4:
        raise ValueError(f"{needs} needs half=(sum_even, count_even, sum_odd, count_odd)")
    se, ce = policies.accumulation("even half", half[0], half[1])
    so, co = policies.accumulation("odd half", half[2], half[3])
    if se.shape != s.shape or so.shape != s.shape:
        raise ValueError(f"half buffers must have the accumulation's shape {s.shape}, got {se.shape} and {so.shape}")
    return se, ce, so, co


class ConvergenceMonitor:
    """Decides after each pass of a progressive render whether it is perceptually done.

    Parameters
    ----------
    policy
        ``previous`` (the estimate ``lag`` passes ago), ``reference`` (a given
        high-spp image) or ``split`` (even against odd half buffers); see
        docs/stopping.md for how each is calibrated.
    reference
        (H, W, 3) image for ``policy="reference"``, in ``colour_space``.
    threshold, patience, confidence, min_spp, max_spp, time_budget
        The stop rule (:class:`~monitor.stopping.rule.StopRule`): the
        imperceptibility threshold in Delta E_L (2.5, Section V-B), the
        consecutive below-threshold updates needed to stop, the one-sided
        confidence in [0.5, 1) that the mean is below the threshold, the mean
        spp before which the monitor never converges and at which it stops
        regardless (``None``: no cap), and the wall-clock seconds after which it
        stops (``None``: no budget; measured from construction unless ``update``
        is given ``elapsed``).
    n, seed
        Centres of the Monte Carlo global distance (Section V-D), at most, and
        the seed from which every pass's draws derive.
    lag, scale
        What ``previous`` compares against: ``"half"`` (the kept estimate with
        the largest spp not above half the current one) or a number of passes
        back (1: the literal previous pass); and a multiplier on every
        policy's calibration factor (``None``: :func:`~monitor.stopping.rule.default_scale`).
    rate
        ``previous`` with lag ``"half"`` only: each update's multiplier is ``scale``
        times ``max(1, f / DEFAULT_SCALE)``, ``f`` the
        :func:`~monitor.stopping.rate.rate_factor` of the exponent its past
        estimates fell with (:mod:`monitor.stopping.rate`): about the default
        calibration for noise that falls like ``1 / sqrt(spp)``, more where rare
        bright paths make the distance fall slower and the half-lag change misses
        their error. With the default scale it is ``max(DEFAULT_SCALE, f)``. The
        exponent's own standard error widens the stop rule's margin
        (:func:`~monitor.stopping.rate.rate_stderr`).
    fov_x, fov_y, ppd, ids, colour_space, viewing, white_luminance, luminance, pool, surround, chroma
        Viewing and metric options of :class:`~monitor.distance.Comparison`
        (by default the display viewing: white 1, channels clipped at 1).
    allocation
        An :class:`~monitor.allocation.Allocator` for the next pass's budget, or
        ``None`` (the loop keeps its own, uniform, budget).
    pass_spp
        Mean budget of the next pass; ``None`` repeats the last pass's mean.
    sequential
        Evaluate a first batch of centres, and more only while the decision is
        not yet clear (:mod:`monitor.stopping.sequential`). With uniform draws
        these are prefixes of the same ``n`` draws, so it decides as all ``n``
        would except, rarely, above the threshold, where it can only delay a stop.
    sampling
        ``"stratified"`` (default): each stage of centres is one pixel per cell
        of its own jittered grid over the image
        (:func:`~monitor.distance.stratified_centres`); ``"uniform"``: the
        paper's draws, uniform with replacement.
    """

    def __init__(
        self, *, policy: str = "previous", reference=None, threshold: float = THRESHOLD,
        patience: int = PATIENCE, min_spp: float = 0, max_spp: float | None = None,
        time_budget: float | None = None, n: int = GLOBAL_N, seed: int = 0, lag: int | str = "half",
        scale: float | None = None, confidence: float = CONFIDENCE, fov_x: float | None = None,
        fov_y: float | None = None, ppd: float | None = None, ids=None,
        colour_space: str = "srgb-linear", viewing: Viewing | None = None, white_luminance: float | None = None,
        luminance: float = llab.L_PAPER, pool: str = "mean", surround: str = "smooth",
        chroma: str = "luo1996", allocation: Allocator | None = None, pass_spp: float | None = None,
        sequential: bool = True, sampling: str = MONITOR_SAMPLING, rate: bool = True,
    ):
        check_choice(policy, POLICIES, "policy")
        if (policy == "reference") != (reference is not None):
            raise ValueError("give a reference image exactly when policy='reference'")
        self.rule = StopRule(threshold=threshold, patience=patience, confidence=confidence, min_spp=min_spp,
                             max_spp=max_spp, time_budget=time_budget)
        self.n = check_number("n", n, low=1, integer=True)
        self.seed = check_number("seed", seed, low=0, integer=True)
        if isinstance(lag, str) and lag != "half":
            raise ValueError(f"lag must be 'half' or a positive number of passes, got {lag!r}")
        self.lag = lag if lag == "half" else check_number("lag", lag, low=1, integer=True)
        self.scale = check_number("scale", default_scale(policy) if scale is None else scale, low=0,
                                  low_inclusive=False)
        self.pass_spp = check_number("pass_spp", pass_spp, low=0, low_inclusive=False, allow_none=True)
        if allocation is not None and not isinstance(allocation, Allocator):
            raise TypeError(f"allocation must be a monitor.allocation.Allocator or None, got {type(allocation).__name__}")
        self.viewing = Viewing.of(viewing, white_luminance) or Viewing.display()
        # the metric's options fail here, not at the first comparison, passes later
        check_metric(fov_x=fov_x, ppd=ppd, colour_space=colour_space, luminance=luminance, pool=pool,
                     surround=surround, chroma=chroma)
        self.policy, self.allocation = policy, allocation
        self.sequential = bool(sequential)
        self.rate = bool(rate)
        self.sampling = check_choice(sampling, SAMPLINGS, "sampling")
        # Copies: the monitor's prepared reference serves every update.
        self.reference = None if reference is None else np.array(reference, copy=True)
        if self.reference is not None and (self.reference.ndim != 3 or self.reference.shape[2] != 3):
            raise ValueError(f"reference must be an (H, W, 3) image, got shape {self.reference.shape}")
        self.ids = None if ids is None else np.array(shape_labels(ids), copy=True)  # checked once, here
        self._digests = {"reference_sha256": _digest(self.reference), "ids_sha256": _digest(self.ids)}
        self._metric = {
            "fov_x": fov_x, "fov_y": fov_y, "ppd": ppd, "colour_space": colour_space,
            "viewing": self.viewing, "luminance": luminance, "pool": pool,
            "surround": surround, "chroma": chroma,
        }
        self.pass_index = 0
        self.streak = 0
        self.last_spp = 0.0
        self._history: list[Snapshot] = []  # accumulations kept for `previous`
        self._decay: list[tuple[float, float]] = []  # (spp, estimate / its multiplier) of recent updates
        self._map: AllocationMap | None = None  # the allocation map last made
        self._reference_image: PreparedImage | None = None  # `reference`, prepared at the first update
        self._areas: dict = {}  # image shape -> mean focus area (the viewing is the monitor's)
        self._batch = SEQUENTIAL_BATCH  # centres of the next update's first batch
        self._elapsed0 = 0.0
        self._t0 = time.monotonic()

    threshold = property(lambda self: self.rule.threshold, doc="The stop rule's threshold (Delta E_L).")
    patience = property(lambda self: self.rule.patience, doc="The stop rule's patience (updates).")
    confidence = property(lambda self: self.rule.confidence, doc="The stop rule's one-sided confidence.")
    min_spp = property(lambda self: self.rule.min_spp, doc="The stop rule's least mean spp to converge.")
    max_spp = property(lambda self: self.rule.max_spp, doc="The stop rule's mean spp cap, or None.")
    time_budget = property(lambda self: self.rule.time_budget, doc="The stop rule's time budget (s), or None.")

    # ------------------------------------------------------------------ params
    @property
    def params(self) -> dict:
        """Resolved parameters, JSON-serialisable (the reference and ids by digest)."""
        return {
            "policy": self.policy, "threshold": self.threshold, "patience": self.patience,
            "min_spp": self.min_spp, "max_spp": self.max_spp, "time_budget": self.time_budget,
            "n": self.n, "seed": self.seed, "lag": self.lag, "scale": self.scale,
            "confidence": self.confidence, "pass_spp": self.pass_spp, "sequential": self.sequential,
            "sampling": self.sampling, "rate": self.rate,
            **self._metric, "viewing": self.viewing.params,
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
            ``(sum_even, count_even, sum_odd, count_odd)``, required by ``split``; with
            an adaptive allocation the odd half also sends the next pass's samples to the
            noisy pixels (:mod:`monitor.allocation`, step 2).
        elapsed
            Seconds since the render started (default: the monitor's clock).
        next_spp
            Mean budget of the next pass (default: ``pass_spp``, else the last pass's), or a
            function ``(spp, ratio) -> mean`` of this update's mean spp and its estimate over the
            threshold (NaN without one), as :func:`monitor.loop.passes` sizes its passes.
        copy
            ``False``: ``accum_sum`` and ``count`` are the caller's to give away (fresh
            arrays, such as :class:`~monitor.render.ProgressiveRenderer`'s ``sum`` and
            ``count`` return), so ``previous`` keeps them as they are instead of copying
            them; they must not change afterwards.
        """
        # ``previous`` checks growth against its latest snapshot.
        floor = self._history[-1].count if self.policy == "previous" and self._history else None
        s, c = policies.accumulation("accumulation", accum_sum, count, floor=floor)
        ids = self.ids if ids is None else shape_labels(ids)
        if self.reference is not None and self.reference.shape != s.shape:
            raise ValueError(f"reference has shape {self.reference.shape} but the accumulation has {s.shape}")
        if elapsed is None:
            elapsed = self._elapsed0 + time.monotonic() - self._t0
        elapsed = check_number("elapsed", elapsed, low=0)
        spp = policies.mean_count(c)
        keep = self.policy == "previous" and policies.keeps(self._history, spp, self.lag)
        if keep and copy:  # the caller's loop keeps accumulating into its own buffers
            s, c = np.array(s, copy=True), np.array(c, copy=True)
        measured = self._measure(s, c, half, ids, spp, keep)
        budget_spp = None
        if self.allocation is not None:
            if callable(next_spp):
                next_spp = next_spp(spp, measured.distance / self.threshold)
            if next_spp is not None:
                next_spp = check_number("next_spp (the next pass's mean budget)", next_spp, low=0, low_inclusive=False)
            budget_spp = next_spp if next_spp is not None else (self.pass_spp or spp - self.last_spp)
            if not budget_spp > 0:
                raise ValueError(
                    f"the next pass's mean budget must be positive, got {budget_spp} (the count did not "
                    "grow since the last update); give next_spp or pass_spp"
                )
        budget = self._allocate(measured.map, s, c, half, budget_spp)
        return self._commit(measured, s, c, spp, keep, elapsed, budget)

    def _measure(self, s, c, half, ids, spp, keep) -> Measurement:
        """The calibrated global distance of the accumulation ``s``, ``c`` (and its allocation map when due)."""
        pair = self._pair(s, c, half, spp)
        if pair is None:
            return Measurement()
        cmp = Comparison(pair.a, pair.b, ids=ids, **self._metric)
        if cmp.invalid == cmp.shape[0] * cmp.shape[1]:  # else the estimate stays NaN and nothing ever stops
            raise ValueError(f"every pixel of the images compared at {spp:g} spp is NaN, infinite, negative or "
                             f"without a sample ({self.policy}: {_COMPARED[self.policy]}); check the render's sum "
                             "and count")
        fit = decay_fit(self._decay, spp) if self._follows_rate else None
        alpha = None if fit is None else fit.alpha
        scale = multiplier(self.scale, alpha)
        est = self._global(cmp, pair.factor, scale)
        # the exponent's own uncertainty widens the margin (Monte Carlo's and the rate's, in quadrature)
        stderr = math.hypot(est.stderr, rate_stderr(est.distance, fit, self.rule.z))
        done = np.isfinite(est.values)
        cal_map, new_map = None, False
        if self.allocation is not None and self.allocation.mode == "adaptive":
            cal_map = self._map
            if cal_map is None or spp >= REFRESH * cal_map.spp:
                fresh = self._calibrated_map(self.allocation, cmp, pair, scale, initial=(est.centres, est.values))
                cal_map, new_map = AllocationMap(spp, fresh), True
        return Measurement(
            distance=est.distance, stderr=stderr,
            raw=float(est.values[done].mean()) if done.any() else float("nan"), centres=int(est.values.size),
            batch=self._next_first_batch(est.spread, est.distance, spp, keep), pair=pair, map=cal_map,
            new_map=new_map, scale=scale, alpha=alpha,
        )

    def _calibrated_map(self, allocation: Allocator, cmp, pair: Pair, scale: float, initial=None) -> np.ndarray:
        """``allocation``'s map of ``cmp`` with the policy's correction per pixel, times ``scale``."""
        m = allocation.distance_map(cmp, step=self._seed("allocation"), initial=initial)
        if pair.factor is not None:
            m *= pair.factor(policies.focus_sum(pair.count_a, cmp), policies.focus_sum(pair.count_b, cmp))
        return m * scale

    def distance_map(self, accum_sum, count, *, half=None, ids=None, scale: float | None = None) -> np.ndarray | None:
        """The calibrated (H, W) distance map of an accumulation, as an update of it would make its allocation
        map, or None where the policy has nothing to compare yet; changes nothing.

        The map comes from the allocation's source (the quadtree's, also without an adaptive allocation);
        ``scale`` is the multiplier of the update it goes with (:attr:`Decision.scale`; default the
        monitor's ``scale``). The allocation's own map is made anew only every few passes
        (:data:`REFRESH`): ``monitor render`` draws the stopped image's map with this one.
        """
        s, c = policies.accumulation("accumulation", accum_sum, count)
        pair = self._pair(s, c, half, policies.mean_count(c))
        if pair is None:
            return None
        cmp = Comparison(pair.a, pair.b, ids=self.ids if ids is None else shape_labels(ids), **self._metric)
        adaptive = self.allocation is not None and self.allocation.mode == "adaptive"
        return self._calibrated_map(self.allocation if adaptive else Allocator(seed=self.seed), cmp, pair,
                                    self.scale if scale is None else scale)

    @property
    def _follows_rate(self) -> bool:
        return follows_rate(self.rate, self.policy, self.lag)

    def _noise(self, s, c, half):
        """Each pixel's noise relative to the image's, from the odd passes' half buffer (the
        viewing's white is 1), for the allocation."""
        _, _, sum_odd, count_odd = _halves(s, half, "adaptive allocation")
        white = -math.log2(self.viewing.white_luminance)
        return relative_noise(pixel_error(s, c, sum_odd, count_odd, exposure=white))

    def _allocate(self, cal_map: AllocationMap | None, s, c, half, budget_spp) -> np.ndarray | None:
        """The next pass's budget: ``cal_map``'s weights (uniform without one), with each pixel's
        noise when ``half`` is given (:meth:`~monitor.allocation.Allocator.weights`), rounded."""
        if self.allocation is None:
            return None
        if cal_map is None or cal_map.map.shape != c.shape:
            weights = np.ones(c.shape)
        else:
            weights = self.allocation.weights(cal_map.map, None if half is None else self._noise(s, c, half))
        return self.allocation.round(weights, float(budget_spp), step=self._seed("allocation"))

    def _commit(self, measured: Measurement, s, c, spp, keep, elapsed, budget) -> Decision:
        """Nothing before changed the monitor: the update's outcome is kept here, and decided."""
        if measured.batch is not None:
            self._batch = measured.batch
        if measured.new_map:
            self._map = measured.map
        pair = measured.pair
        if self.policy == "reference" and pair is not None:
            self._reference_image = pair.a
        if self.policy == "previous":
            history = list(self._history)
            if pair is not None:  # the compared snapshot keeps its prepared image
                history[pair.snapshot_at] = replace(history[pair.snapshot_at], prepared=pair.a)
            new = Snapshot(spp, s, c, None if pair is None else pair.b) if keep else None
            self._history = policies.kept_history(history, spp, self.lag, new)
        if measured.scale is not None and math.isfinite(measured.distance):
            self._decay = [p for p in self._decay if p[0] >= spp / RATE_SPAN] + [(spp, measured.distance / measured.scale)]
        verdict = self.rule.decide(measured.distance, measured.stderr, spp=spp, elapsed=elapsed, streak=self.streak,
                                   falling=falling(self._follows_rate, measured.alpha, measured.distance))
        self.streak = verdict.streak
        d = measured.distance
        # where the distance would reach the threshold, falling as fitted (1 / sqrt(spp) when not)
        fall = 0.5 if measured.alpha is None else min(max(measured.alpha, RATE_MIN), 0.5)
        eta = spp * (d / self.threshold) ** (1.0 / fall) if math.isfinite(d) else float("nan")
        decision = Decision(
            stop=verdict.stop, reason=verdict.reason, distance=d, stderr=measured.stderr,
            raw_distance=measured.raw, spp=spp, pass_index=self.pass_index, streak=verdict.streak,
            eta_spp=float(eta), elapsed=elapsed, centres=measured.centres, params=self.params,
            next_budget=budget, map=None if measured.map is None else measured.map.map,
            map_spp=None if measured.map is None else float(measured.map.spp), scale=measured.scale,
            rate_exponent=measured.alpha,
        )
        self.pass_index += 1
        self.last_spp = spp
        return decision

    def _prepare(self, accum_sum, count=None) -> PreparedImage:
        return prepare_image(accum_sum, count, colour_space=self._metric["colour_space"], viewing=self.viewing)

    def _pair(self, s, c, half, spp) -> Pair | None:
        """What the policy compares the accumulation ``s``, ``c`` with, or None (warm-up)."""
        if self.policy == "reference":
            ref = self._reference_image or self._prepare(self.reference)
            return Pair(ref, self._prepare(s, c), None, c)
        if self.policy == "split":
            se, ce, so, co = _halves(s, half, "policy='split'")
            if not (ce.any() and co.any()):
                return None
            return Pair(self._prepare(se, ce), self._prepare(so, co), ce, co, policies.split_factor)
        at = policies.compared_snapshot(self._history, spp, self.lag)
        if at is None:
            return None
        old = self._history[at]
        a = old.prepared or self._prepare(old.sum, old.count)
        return Pair(a, self._prepare(s, c), old.count, c, policies.previous_factor, at)

    def _global(self, cmp, factor, scale: float) -> Estimate:
        """Section V-D with the calibration ``factor``, evaluated in stages (:mod:`monitor.stopping.sequential`).

        ``uniform`` sampling draws the ``n`` centres up front from the pass's
        seed and each stage evaluates a longer prefix of them; ``stratified``
        draws each stage as its own jittered grid over the image (at most ``n``
        centres in all). With ``sequential`` a first batch (``self._batch``) is
        evaluated, and evaluation ends as soon as the calibrated mean is clear
        of the threshold; otherwise the next stage grows the centres to the
        number the measured spread says makes the decision clear, at least
        twice the last, at most ``n``. ``factor``: the policy's calibration from
        both accumulations' counts summed over each centre's focus (which the
        kernel sums in the same launch), or None (1); ``scale`` multiplies it.
        """
        seed = self._seed("global")
        drawn = cmp.draw_centres(self.n, seed=seed, sampling="uniform") if self.sampling == "uniform" else None
        centres = np.empty(0, dtype=np.int64)
        values = np.empty(0, dtype=np.float32)
        f = np.empty(0)
        stages = []  # stratified: where each stage's grid lies in ``values``
        images = {}  # the compared images' own noise (docs/stopping.md), which ``reference`` measures directly
        if self.policy != "reference":
            images = dict(pixels=cmp.shape[0] * cmp.shape[1] - cmp.invalid, focus_area=self._mean_focus_area(cmp))
        stop = self.n if not self.sequential else min(self.n, self._batch)
        while True:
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
            centres, values, f = (np.concatenate(p) for p in ((centres, batch), (values, d), (f, fb * scale)))
            v = values.astype(np.float64) * f
            distance, stderr, spread = sequential.mean_stderr(v, stages, **images)
            if sequential.is_clear(distance, stderr, self.threshold) or stop >= self.n:
                break
            stop = min(self.n, max(2 * stop, sequential.centres_needed(spread, distance, self.threshold)))
        return Estimate(centres, values, distance, stderr, spread)

    def _mean_focus_area(self, cmp) -> float:
        """The mean focus area (pixels) of ``cmp``'s viewing, kept per image shape (the viewing is the monitor's)."""
        if cmp.shape not in self._areas:
            self._areas[cmp.shape] = float(policies.focus_area(cmp).mean())
        return self._areas[cmp.shape]

    def _next_first_batch(self, spread: Spread, distance, spp, keep) -> int:
        """:func:`~monitor.stopping.sequential.next_batch` for the update after this one (``keep``: this one is kept)."""
        step = spp - self.last_spp
        switches = (self.policy == "previous" and self.lag == "half"
                    and policies.switches(self._history, spp, spp + step, keep))
        return sequential.next_batch(spread, distance, threshold=self.threshold, n=self.n, spp=spp, step=step,
                                     switches=switches)

    def _seed(self, what: str) -> int:
        """A seed for this pass's draws of ``what``: a function of (seed, pass, what) only."""
        tag = {"global": 0, "allocation": 1}[what]
        return int(np.random.SeedSequence([self.seed, self.pass_index, tag]).generate_state(1)[0])

    # ------------------------------------------------------------------ state
    def state(self) -> dict:
        """Everything needed to resume with identical decisions: JSON-able values and numpy arrays.

        The arrays are the monitor's own (the estimates ``previous`` compares
        against, the allocation map), not copies: store them (e.g.
        :func:`~monitor.render.save_checkpoint`) before the next update. The
        reference and constructor ids are not stored (give them again to
        :meth:`from_state`), only their digests.
        """
        return {
            "version": STATE_VERSION, "params": self.params, "pass_index": self.pass_index,
            "streak": self.streak, "last_spp": self.last_spp, "batch": self._batch,
            "elapsed": self._elapsed0 + time.monotonic() - self._t0,
            "history": [{"spp": h.spp, "sum": h.sum, "count": h.count} for h in self._history],
            "decay": [list(p) for p in self._decay],
            "map": None if self._map is None else {"spp": self._map.spp, "map": self._map.map},
        }

    @classmethod
    def from_state(cls, state: dict, *, reference=None, ids=None) -> "ConvergenceMonitor":
        """Rebuild a monitor from :meth:`state`; ``reference`` and ``ids`` as originally given."""
        if not isinstance(state, dict) or state.get("version") != STATE_VERSION:
            got = state.get("version") if isinstance(state, dict) else type(state).__name__
            raise ValueError(f"not a monitor state of version {STATE_VERSION} (got {got!r}): made by another "
                             "version of monitor, it cannot be resumed; render again")
        p = dict(state["params"])
        saved = {name: p.pop(f"{name}_sha256") for name in ("reference", "ids")}
        alloc = p.pop("allocation")
        p["viewing"] = Viewing.from_params(p["viewing"])
        m = cls(**p, reference=reference, ids=ids, allocation=None if alloc is None else Allocator(**alloc))
        for name, want in saved.items():  # digests of what the constructor kept (ids as labels), as state() has them
            if m._digests[f"{name}_sha256"] != want:
                raise ValueError(f"{name} differs from the one the state was saved with; pass the same {name}")
        m.pass_index, m.streak, m.last_spp = int(state["pass_index"]), int(state["streak"]), float(state["last_spp"])
        m._elapsed0 = float(state["elapsed"])
        m._batch = int(state.get("batch", SEQUENTIAL_BATCH))
        m._decay = [(float(a), float(b)) for a, b in state["decay"]]
        m._history = [Snapshot(float(h["spp"]), np.array(h["sum"]), np.array(h["count"]))
                      for h in state["history"]]
        if state.get("map") is not None and m.allocation is not None:
            m._map = AllocationMap(float(state["map"]["spp"]), np.array(state["map"]["map"]))
        return m
