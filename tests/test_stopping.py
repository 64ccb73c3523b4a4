"""The convergence monitor on a plain numpy noise process (no Mitsuba)."""

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from monitor.allocation import Allocator
from monitor.distance import Comparison, prepare_image, stratified_centres
from monitor.render.checkpoint import flatten, unflatten
from monitor.viewing import Viewing
from monitor.stopping import (REFRESH, SAMPLINGS, SEQUENTIAL_BATCH, STATE_VERSION, SEQUENTIAL_Z, SEQUENTIAL_Z_ABOVE,
                              ConvergenceMonitor, Decision, focus_sum, policies)

H = W = 48
VIEW = dict(fov_x=40.0, white_luminance=1.0)


def scene(h=H, w=W):
    """A smooth image with two flat regions, each its own shape id, linear sRGB in [0, 1]."""
    y, x = np.mgrid[0:h, 0:w] / np.array([h - 1, w - 1])[:, None, None]
    truth = np.stack([0.15 + 0.6 * x, 0.2 + 0.5 * y * (1 - x), 0.1 + 0.3 * x * y], axis=-1)
    ids = np.zeros((h, w), np.uint32)
    ids[: h // 3, : w // 2] = 1
    truth[: h // 3, : w // 2] = (0.6, 0.1, 0.1)
    ids[h // 2:, w // 2:] = 2
    truth[h // 2:, w // 2:] = (0.1, 0.5, 0.2)
    return truth, ids


class NoiseRenderer:
    """A stand-in progressive renderer: every sample is ``truth * Gamma(k, 1/k)``.

    The sum of ``c`` such samples is exactly ``Gamma(c k, truth / k)``: non-negative
    like radiance, per-sample relative standard deviation ``1 / sqrt(k)`` (``k`` may
    be an (H, W) map). ``grow`` makes the per-sample deviation grow by that
    fraction per pass (a diverging render), ``bias`` the mean by that fraction.
    Same attributes as the Mitsuba renderer: ``sum``, ``count``, even/odd halves.
    """

    def __init__(self, truth, *, k=4.0, seed=0, grow=0.0, bias=0.0):
        self.truth, self.rng = truth, np.random.default_rng(seed)
        self.k = np.broadcast_to(np.asarray(k, dtype=float), truth.shape[:2])
        self.grow, self.bias, self.passes = grow, bias, 0
        h, w = truth.shape[:2]
        self.sum, self.count = np.zeros((h, w, 3)), np.zeros((h, w), np.int64)
        self.halves = [np.zeros((h, w, 3)), np.zeros((h, w), np.int64), np.zeros((h, w, 3)), np.zeros((h, w), np.int64)]

    def render_pass(self, spp):
        spp = np.broadcast_to(np.asarray(spp, dtype=np.int64), self.count.shape)
        k = (self.k / (1.0 + self.grow * self.passes) ** 2)[..., None]
        s = self.rng.gamma(spp[..., None] * k, self.truth * (1.0 + self.bias * self.passes) / k)
        self.sum += s
        self.count += spp
        i = 2 * (self.passes % 2)
        self.halves[i] += s
        self.halves[i + 1] += spp
        self.passes += 1

    def image(self):
        return self.sum / self.count[..., None]

    def half(self):
        return tuple(self.halves)


def record(d):
    """A decision as strict JSON, without the wall-clock time (NaN-safe equality)."""
    rec = d.to_dict()
    rec.pop("elapsed")
    return json.dumps(rec, sort_keys=True, allow_nan=False)


def true_distance(truth, image, ids, seed=0):
    return Comparison(truth, image, ids=ids, **VIEW).global_distance(n=2000, seed=seed).mean


def make(policy, truth, ids, **kw):
    if policy == "reference":
        kw.setdefault("reference", truth)
    return ConvergenceMonitor(policy=policy, ids=ids, **VIEW, **kw)


def run(monitor, proc, spp=8, passes=200, elapsed=None):
    out = []
    budget = spp
    for i in range(passes):
        proc.render_pass(budget)
        d = monitor.update(proc.sum, proc.count, half=proc.half(),
                           elapsed=None if elapsed is None else elapsed * (i + 1))
        out.append(d)
        if d.stop:
            break
        if d.next_budget is not None:
            budget = d.next_budget
    return out


@pytest.fixture(scope="module")
def world(jit_backend):
    return scene()


@pytest.mark.parametrize("policy", ["previous", "split", "reference"])
def test_every_policy_stops_on_a_converging_render_below_the_threshold(world, policy):
    truth, ids = world
    for seed in (0, 1):
        proc = NoiseRenderer(truth, seed=seed)
        ds = run(make(policy, truth, ids, seed=seed, max_spp=4000), proc)
        assert ds[-1].stop and ds[-1].reason == "converged"
        # The image it stops on is below the threshold against the truth...
        assert true_distance(truth, proc.image(), ids) < 2.5
        # ...and it did not render far past the first pass where that held (oracle).
        assert ds[-1].spp < 400
        assert all(not d.stop for d in ds[:-1])


@pytest.mark.parametrize("policy", ["previous", "split", "reference"])
def test_no_policy_stops_when_the_noise_grows(world, policy):
    truth, ids = world
    proc = NoiseRenderer(truth, seed=3, grow=1.0)
    ds = run(make(policy, truth, ids, max_spp=160), proc)
    assert [d.reason for d in ds if d.stop] == ["max_spp"]
    assert all(d.reason != "converged" for d in ds)
    later = [d.distance for d in ds[2:]]
    assert later[-1] > later[0] > 2.5  # diverging, and seen to diverge


@pytest.mark.parametrize("policy", ["previous", "reference"])
def test_previous_and_reference_do_not_stop_when_a_bias_grows(world, policy):
    truth, ids = world
    proc = NoiseRenderer(truth, k=1e4, seed=4, bias=0.2)  # nearly noiseless, drifting
    ds = run(make(policy, truth, ids, max_spp=160), proc)
    assert ds[-1].reason == "max_spp"
    assert all(d.distance > 2.5 for d in ds[1:])


def test_calibrated_distances_track_the_true_distance_and_the_raw_previous_one_does_not(world):
    truth, ids = world
    proc = NoiseRenderer(truth, seed=5)
    # The first-order corrections alone (scale 1; DEFAULT_SCALE adds the Mitsuba margin), over all
    # 2000 centres: far from the threshold sequential sampling stops at a Monte Carlo error of 5-10 %.
    opts = dict(scale=1.0, sequential=False)
    mons = {
        "lag1": make("previous", truth, ids, lag=1, **opts),
        "half": make("previous", truth, ids, **opts),
        "split": make("split", truth, ids, **opts),
        "reference": make("reference", truth, ids, **opts),
    }
    for k in range(1, 25):
        proc.render_pass(8)
        ds = {name: m.update(proc.sum, proc.count, half=proc.half()) for name, m in mons.items()}
        if k in (4, 12, 24):
            true = true_distance(truth, proc.image(), ids, seed=7)
            for name, d in ds.items():
                assert abs(d.distance / true - 1) < 0.08, (name, k, d.distance, true)
            # Successive accumulations share their samples: the raw previous-pass
            # distance is about true / sqrt(k - 1), shrinking like 1/k, not 1/sqrt(k).
            assert ds["lag1"].raw_distance * math.sqrt(k - 1) / true == pytest.approx(1.0, abs=0.1)


def test_patience_is_consecutive_below_threshold_updates(world):
    truth, ids = world
    # A monitor that never stops gives the below/above sequence; decisions are
    # a function of the seed, so patience only changes when the stop comes.
    ref = run(make("previous", truth, ids, patience=10**6, max_spp=400), NoiseRenderer(truth, seed=6))
    below = [math.isfinite(d.distance) and d.distance + 1.6448536269514722 * d.stderr < 2.5 for d in ref]
    for patience in (1, 3):
        ds = run(make("previous", truth, ids, patience=patience, max_spp=400), NoiseRenderer(truth, seed=6))
        first = next(i for i in range(len(below)) if all(below[i - patience + 1:i + 1]) and i >= patience - 1)
        assert len(ds) - 1 == first and ds[-1].reason == "converged"
        assert ds[-1].streak == patience
        assert [d.distance for d in ds[1:]] == [d.distance for d in ref[1:len(ds)]]
        if patience == 3:
            assert ds[-2].reason == "patience" and ds[-2].streak == 2
    assert ref[0].reason == "warmup" and math.isnan(ref[0].distance)


def test_min_spp_holds_a_converged_render_back(world):
    truth, ids = world
    ds = run(make("reference", truth, ids, min_spp=600, max_spp=2000), NoiseRenderer(truth, seed=7))
    assert ds[-1].reason == "converged" and ds[-1].spp >= 600
    assert ds[-2].spp < 600 and "min_spp" in [d.reason for d in ds]


def test_max_spp_and_time_budget_stop_with_their_reason(world):
    truth, ids = world
    ds = run(make("reference", truth, ids, max_spp=100), NoiseRenderer(truth, seed=8, grow=1.0))
    assert ds[-1].reason == "max_spp" and ds[-1].spp >= 100 > ds[-2].spp
    ds = run(make("reference", truth, ids, time_budget=35.0), NoiseRenderer(truth, seed=8, grow=1.0), elapsed=10.0)
    assert [d.reason for d in ds][-1] == "time_budget" and len(ds) == 4 and ds[-1].elapsed == 40.0
    # Without `elapsed` the monitor's own clock counts from its construction.
    m = make("reference", truth, ids, time_budget=1e-9)
    proc = NoiseRenderer(truth)
    proc.render_pass(4)
    assert m.update(proc.sum, proc.count).reason == "time_budget"


def test_same_seed_same_decisions_and_another_seed_other_draws(world):
    truth, ids = world

    def decisions(seed):
        m = make("previous", truth, ids, seed=seed, max_spp=96, allocation=Allocator(seed=seed))
        return run(m, NoiseRenderer(truth, seed=1))

    a, b, c = decisions(0), decisions(0), decisions(1)
    assert [record(d) for d in a] == [record(d) for d in b]
    assert all(np.array_equal(x.next_budget, y.next_budget) for x, y in zip(a[:-1], b[:-1]))
    assert a[3].distance != c[3].distance


@pytest.mark.parametrize("sampling", SAMPLINGS)
def test_sequential_sampling_evaluates_what_the_decision_needs_and_decides_alike(world, sampling):
    truth, ids = world
    counts = []
    # All of n: the uniform draws, or at least the largest stratified grid of at most n cells.
    top = 2000 if sampling == "uniform" else stratified_centres((H, W), 2000, np.random.default_rng(0), at_most=True).size
    for seed in (3, 4):
        # rate=False: the clarity the stages test is the Monte Carlo mean's (the exponent's share of the
        # margin is not the centres' to shrink)
        kw = dict(seed=4, max_spp=4000, sampling=sampling, rate=False)
        seq = run(make("previous", truth, ids, **kw), NoiseRenderer(truth, seed=seed))
        full = run(make("previous", truth, ids, sequential=False, **kw), NoiseRenderer(truth, seed=seed))
        if sampling == "uniform":  # the same draws: a prefix decides as all n would
            assert [(d.stop, d.reason) for d in seq] == [(d.stop, d.reason) for d in full]
        else:  # each stage is its own grid: other draws, the same stop within a pass
            assert seq[-1].reason == full[-1].reason == "converged"
            assert abs(seq[-1].spp - full[-1].spp) <= 8
        assert all(d.centres == top for d in full if np.isfinite(d.distance))
        assert all(d.centres == 0 for d in seq if not np.isfinite(d.distance))
        measured = [d for d in seq if np.isfinite(d.distance)]
        # Each update stopped evaluating only once its decision was clear (or at n): 2.5 standard
        # errors above the threshold, 4 below it.
        for d in measured:
            z = SEQUENTIAL_Z_ABOVE if d.distance > 2.5 else SEQUENTIAL_Z
            assert d.centres >= top or abs(d.distance - 2.5) > z * d.stderr
        counts += [d.centres for d in measured]
        assert json.loads(record(seq[-1]))["centres"] == seq[-1].centres
    # Far from the threshold the smallest first batch; nearer, a stage sized by the spread or all of n.
    assert counts[0] == SEQUENTIAL_BATCH and all(SEQUENTIAL_BATCH <= c <= 2000 for c in counts)
    assert any(SEQUENTIAL_BATCH < c < top for c in counts) and max(counts) >= top


@pytest.mark.parametrize("n", [1, 2000])
def test_stratified_stages_on_an_image_smaller_than_n_stop_in_time(world, n):
    # A 10 x 12 crop holds 120 pixels: a stage is at most a 120-cell grid, and the stages end at n.
    truth, ids = world
    truth, ids = truth[:10, :12].copy(), ids[:10, :12].copy()
    proc = NoiseRenderer(truth, seed=5)
    ds = run(make("previous", truth, ids, seed=1, n=n, max_spp=600), proc)
    assert ds[-1].stop and all(d.centres <= n for d in ds)
    measured = [d for d in ds if np.isfinite(d.distance)]
    assert measured and all(d.centres >= 1 for d in measured)
    if n > 1:
        assert ds[-1].reason == "converged" and true_distance(truth, proc.image(), ids) < 2.5


def test_an_update_starts_from_what_the_last_one_needed_and_resumes_with_it(world):
    truth, ids = world
    m = make("previous", truth, ids, seed=4, max_spp=4000)
    proc = NoiseRenderer(truth, seed=3)
    d = None
    while d is None or d.centres <= SEQUENTIAL_BATCH:
        assert d is None or not d.stop
        proc.render_pass(8)
        d = m.update(proc.sum, proc.count)
    saved = stored(m.state())
    # The next first batch: what this update needed, with room to spare (1.5x), within n.
    assert SEQUENTIAL_BATCH < saved["batch"] <= 2000
    resumed = ConvergenceMonitor.from_state(saved, ids=ids)
    proc.render_pass(8)
    a, b = m.update(proc.sum, proc.count, elapsed=1.0), resumed.update(proc.sum, proc.count, elapsed=1.0)
    # The first stage: the largest stratified grid of at most that many centres.
    first = stratified_centres(truth.shape[:2], min(saved["batch"], 2000), np.random.default_rng(0), at_most=True)
    assert record(a) == record(b) and a.centres >= first.size


def stored(state, flat=False):
    """``state`` as a checkpoint stores it (JSON text and array members) and reads it back.

    ``flat``: the JSON part and copies of the arrays instead, to compare two states.
    """
    arrays = {}
    text = json.dumps(flatten(state, arrays), allow_nan=True)
    copies = {k: np.array(v, copy=True) for k, v in arrays.items()}
    return (json.loads(text), copies) if flat else unflatten(json.loads(text), copies)


def test_state_holds_arrays_not_text(world):
    truth, ids = world
    m = make("previous", truth, ids, allocation=Allocator(seed=3))
    proc = NoiseRenderer(truth, seed=1)
    budget = 8
    for _ in range(4):
        proc.render_pass(budget)
        budget = m.update(proc.sum, proc.count).next_budget
    st = m.state()
    assert st["history"] and all(isinstance(h["sum"], np.ndarray) and isinstance(h["count"], np.ndarray)
                                 for h in st["history"])
    assert isinstance(st["map"]["map"], np.ndarray)
    json.dumps(flatten(st, {}))  # everything else is JSON


@pytest.mark.parametrize("policy,lag", [("previous", "half"), ("previous", 2), ("split", "half"), ("reference", "half")])
def test_state_round_trip_resumes_with_identical_decisions(world, policy, lag):
    truth, ids = world
    kw = dict(seed=2, lag=lag, max_spp=400, allocation=Allocator(seed=3, spread=1))
    m = make(policy, truth, ids, **kw)
    proc = NoiseRenderer(truth, seed=9)
    budget = 8
    for _ in range(5):
        proc.render_pass(budget)
        budget = m.update(proc.sum, proc.count, half=proc.half()).next_budget
    saved = stored(m.state())
    resumed = ConvergenceMonitor.from_state(saved, reference=truth if policy == "reference" else None, ids=ids)
    assert resumed.params == m.params
    for _ in range(6):
        proc.render_pass(budget)
        d1 = m.update(proc.sum, proc.count, half=proc.half(), elapsed=1.0)
        d2 = resumed.update(proc.sum, proc.count, half=proc.half(), elapsed=1.0)
        assert record(d1) == record(d2)
        assert np.array_equal(d1.next_budget, d2.next_budget)
        budget = d1.next_budget
    assert d1.pass_index == 10


def test_from_state_refuses_another_reference_or_a_foreign_state(world):
    truth, ids = world
    m = make("reference", truth, ids)
    st = m.state()
    with pytest.raises(ValueError, match="reference differs from the one the state was saved with"):
        ConvergenceMonitor.from_state(st, reference=truth * 0.5, ids=ids)
    with pytest.raises(ValueError, match="ids differs"):
        ConvergenceMonitor.from_state(st, reference=truth, ids=None)
    with pytest.raises(ValueError, match=f"not a monitor state of version {STATE_VERSION}"):
        ConvergenceMonitor.from_state({"version": 99})
    # the ids as the user gave them (labels of any integer type, -1 for no hit; read_exr's int64) resume
    labels = ids.astype(np.int64) - 1
    for given in (labels, labels.tolist(), labels.astype(np.float32)):
        st = make("reference", truth, given).state()
        assert ConvergenceMonitor.from_state(st, reference=truth, ids=given).state()["params"] == st["params"]


def kept(monitor):
    """The snapshots ``previous`` keeps, as :meth:`ConvergenceMonitor.state` saves them."""
    return [policies.Snapshot(h["spp"], None, None) for h in monitor.state()["history"]]


def test_previous_keeps_snapshots_at_doubling_spp_and_compares_near_half(world):
    truth, ids = world
    m = make("previous", truth, ids)
    proc = NoiseRenderer(truth)
    used = []
    for _ in range(16):
        proc.render_pass(4)
        spp = proc.count.mean()
        history = kept(m)
        at = policies.compared_snapshot(history, spp, "half")
        used.append(None if at is None else history[at].spp)
        m.update(proc.sum, proc.count)
        assert len(kept(m)) <= 3
    assert used[0] is None
    for k, s in enumerate(used[1:], start=2):
        n = 4 * k
        assert n / 4 < s <= n / 2  # the largest kept power-of-two spp not above half


def test_given_away_arrays_and_copies_decide_alike(world):
    # copy=False: fresh arrays handed over (a renderer's sum and count) are kept, not copied; with
    # copy=True the caller may go on writing into its arrays.
    truth, ids = world
    monitors = [make("previous", truth, ids) for _ in range(3)]
    proc = NoiseRenderer(truth)
    for _ in range(6):
        proc.render_pass(4)
        total = proc.sum.copy(), proc.count.copy()
        scribbled = proc.sum.copy(), proc.count.copy()
        given, copied = monitors[0].update(*total, copy=False), monitors[1].update(*total)
        overwritten = monitors[2].update(*scribbled)
        scribbled[0][:] = 0.0
        assert record(given) == record(copied) == record(overwritten)


def test_the_forecast_knows_when_previous_will_compare_against_a_newer_snapshot(world):
    # The first batch's forecast takes the doubling updates' slower fall (SWITCH_EXPONENT): the
    # switch it foresees at each update is the one the next update makes.
    truth, ids = world
    m = make("previous", truth, ids)
    proc = NoiseRenderer(truth)
    foreseen, used = [], []
    for _ in range(12):
        proc.render_pass(4)
        spp = float(proc.count.mean())
        history = kept(m)
        at = policies.compared_snapshot(history, spp, "half")
        used.append(None if at is None else history[at].spp)
        foreseen.append(policies.switches(history, spp, spp + 4, policies.keeps(history, spp, "half")))
        m.update(proc.sum, proc.count)
    assert foreseen[:-1] == [a != b for a, b in zip(used[:-1], used[1:])]
    assert any(foreseen) and not all(foreseen)


def test_factor_counts_match_a_plain_loop_over_each_focus(world):
    truth, ids = world
    cmp = Comparison(truth, truth, ids=ids, **VIEW)
    a = np.random.default_rng(0).integers(0, 9, size=(H, W)).astype(float)
    got = focus_sum(a, cmp)
    for y, x in [(0, 0), (5, 17), (H - 1, W - 1), (20, 0)]:
        y0, y1, x0, x1 = cmp.field.window(y, x)
        assert got[y, x] == a[y0:y1 + 1, x0:x1 + 1].sum()
    # The focus area (uniform counts) is the product of the clipped window's height and width.
    np.testing.assert_array_equal(policies.focus_area(cmp), focus_sum(np.ones((H, W)), cmp))
    # The kernel's sums at the centres it evaluates (both layouts), of both accumulations' counts.
    b = a + np.random.default_rng(1).integers(1, 5, size=(H, W))
    acc = Comparison(prepare_image(truth * a[..., None], a, white_luminance=1.0),
                     prepare_image(truth * b[..., None], b, white_luminance=1.0), ids=ids, **VIEW)
    at = np.array([0, 17 + 5 * W, H * W - 1, 20 * W, 123, 124])
    for layout in ("centres", "columns"):
        _, n_a, n_b = acc.dist(at, with_counts=True, layout=layout)
        np.testing.assert_array_equal(n_a, got.ravel()[at])
        np.testing.assert_array_equal(n_b, focus_sum(b, cmp).ravel()[at])
    with pytest.raises(ValueError, match="with_counts needs both images prepared from accumulations"):
        cmp.dist(at, with_counts=True)


def test_adaptive_budgets_follow_the_noise_and_keep_the_total(world):
    truth, ids = world
    k = np.where(np.arange(W)[None, :] < W // 2, 16.0, 1.0) * np.ones((H, 1))  # right half 4x noisier
    proc = NoiseRenderer(truth, k=k, seed=10)
    m = make("previous", truth, ids, max_spp=10**4, allocation=Allocator(spread=1), pass_spp=8)
    ds = run(m, proc, passes=12)
    assert all(int(d.next_budget.sum()) == 8 * H * W for d in ds if d.next_budget is not None)
    left, right = proc.count[:, : W // 2 - 3].mean(), proc.count[:, W // 2 + 3:].mean()
    assert right > 1.5 * left
    assert proc.count.min() >= 8 + 11 * 2  # the floor: 0.25 x 8 spp in each of the 11 steered passes


def test_next_spp_may_be_planned_from_the_updates_own_estimate(world):
    """A function for next_spp gets the update's spp and estimate over the threshold, and the budget it
    returns is allocated."""
    truth, ids = world
    proc = NoiseRenderer(truth, seed=11)
    m = make("previous", truth, ids, allocation=Allocator(spread=1), pass_spp=4)
    asked, budget = [], 4
    for _ in range(6):
        proc.render_pass(budget)

        def plan(spp, ratio):
            asked.append((spp, ratio))
            return 8 if ratio > 2 else 4

        d = m.update(proc.sum, proc.count, half=proc.half(), next_spp=plan)
        spp, ratio = asked[-1]
        assert spp == d.spp
        assert ratio == d.distance / m.threshold or (math.isnan(ratio) and math.isnan(d.distance))
        assert int(d.next_budget.sum()) == plan(spp, ratio) * H * W
        budget = d.next_budget
    assert len(asked) == 12  # called once an update by the monitor, once here


def test_the_half_buffers_send_the_samples_to_the_noisiest_pixels_and_the_budget_outlives_a_stop(world):
    truth, ids = world
    k = np.full((H, W), 4.0)
    k[H // 4, W // 4] = 0.01  # one pixel's samples spread 20 times as wide: a firefly
    budgets = {}
    for halves in (True, False):
        proc = NoiseRenderer(truth, k=k, seed=12)
        m = make("previous", truth, ids, max_spp=48, allocation=Allocator(spread=1), pass_spp=8)
        budget = 8
        for _ in range(6):
            proc.render_pass(budget)
            d = m.update(proc.sum, proc.count, half=proc.half() if halves else None)
            budget = d.next_budget if d.next_budget is not None else budget
        assert d.stop and d.reason == "max_spp" and d.next_budget is not None  # should the caller go on
        budgets[halves] = d.next_budget
    y, x = H // 4, W // 4
    assert budgets[True][y, x] > 2 * budgets[False][y, x]
    assert int(budgets[True].sum()) == int(budgets[False].sum()) == 8 * H * W


def test_allocation_map_is_made_anew_when_the_spp_has_grown_by_refresh(world):
    truth, ids = world
    proc = NoiseRenderer(truth, seed=11)
    m = make("previous", truth, ids, max_spp=10**4, allocation=Allocator(spread=1), pass_spp=4)
    maps, budget = [], 4
    while proc.count.mean() < 80:
        proc.render_pass(budget)
        d = m.update(proc.sum, proc.count, elapsed=1.0)
        assert not d.stop, d  # the schedule is read over passes that go on
        if d.map is not None:
            maps.append((d.spp, d.map))
        budget = d.next_budget
    made = [maps[0][0]] + [t for (t, a), (_, b) in zip(maps[1:], maps) if a is not b]
    first = made[0]  # 4-spp passes: every REFRESH multiple of it is a pass's spp
    assert len(made) >= 2 and made == [first * REFRESH**k for k in range(len(made))]
    assert maps[-1][0] < first * REFRESH ** len(made)


def test_decision_is_frozen_and_json_serialisable(world):
    truth, ids = world
    m = make("reference", truth, ids, allocation=Allocator())
    proc = NoiseRenderer(truth)
    proc.render_pass(4)
    d = m.update(proc.sum, proc.count)
    assert isinstance(d, Decision)
    rec = json.loads(json.dumps(d.to_dict()))
    assert rec["reason"] == "continue" and rec["next_budget"]["total"] == 4 * H * W
    assert json.loads(json.dumps(d.params))["policy"] == "reference"
    with pytest.raises(AttributeError):
        d.stop = True
    assert d.map.shape == (H, W) and d.next_budget.dtype == np.int32


@pytest.mark.parametrize("kwargs,match", [
    (dict(policy="oracle"), "policy must be one of previous, split, reference, got 'oracle'"),
    (dict(policy="reference"), "give a reference image exactly when policy='reference'"),
    (dict(reference=np.zeros((4, 4, 3))), "give a reference image exactly when policy='reference'"),
    (dict(policy="reference", reference=np.zeros((4, 4))), r"reference must be an \(H, W, 3\) image"),
    (dict(threshold=0), "threshold must be > 0, got 0"),
    (dict(patience=0), "patience must be >= 1, got 0"),
    (dict(patience=1.5), "patience must be an integer, got 1.5"),
    (dict(min_spp=64, max_spp=32), r"max_spp \(32\) must not be below min_spp \(64\)"),
    (dict(time_budget=-1), "time_budget must be > 0, got -1"),
    (dict(n=0), "n must be >= 1, got 0"),
    (dict(sampling="sobol"), "sampling must be one of stratified, uniform, got 'sobol'"),
    (dict(lag="quarter"), "lag must be 'half' or a positive number of passes, got 'quarter'"),
    (dict(lag=0), "lag must be >= 1, got 0"),
    (dict(scale=float("nan")), "scale must be a finite number, got nan"),
    (dict(confidence=1.0), r"confidence must lie in \[0.5, 1\), got 1.0"),
    (dict(confidence=0.2), "confidence must be >= 0.5, got 0.2"),
    (dict(viewing=Viewing.display()), "give viewing or white_luminance, not both"),
    (dict(ppd=30.0), "give exactly one of fov_x"),
])
def test_constructor_errors_are_one_line(kwargs, match):
    base = dict(fov_x=40.0, white_luminance=1.0)
    base.update(kwargs)
    if "ppd" in kwargs:
        base["fov_x"] = 40.0
    with pytest.raises(ValueError, match=match) as e:
        ConvergenceMonitor(**base)
    assert "\n" not in str(e.value)


def test_allocation_must_be_an_allocator():
    with pytest.raises(TypeError, match="allocation must be a monitor.allocation.Allocator or None, got dict"):
        ConvergenceMonitor(fov_x=40.0, white_luminance=1.0, allocation={"mode": "adaptive"})


def test_update_errors_are_one_line(world):
    truth, ids = world
    proc = NoiseRenderer(truth)
    proc.render_pass(4)
    m = make("previous", truth, ids)
    with pytest.raises(ValueError, match=r"accumulation sum must be an \(H, W, 3\) numeric array, got shape \(48, 48\)"):
        m.update(proc.sum[..., 0], proc.count)
    with pytest.raises(ValueError, match=r"accumulation count must be a number or an \(48, 48\) array, got shape \(4, 4\)"):
        m.update(proc.sum, np.ones((4, 4)))
    with pytest.raises(ValueError, match=r"count must be a number or an \(48, 48\) array, got shape \(48, 48\) of bool"):
        m.update(proc.sum, proc.count > 0)
    with pytest.raises(ValueError, match=r"sum must be an \(H, W, 3\) numeric array, got shape \(48, 48, 3\) of complex"):
        m.update(proc.sum.astype(complex), proc.count)
    alloc = make("previous", truth, ids, allocation=Allocator())
    for bad, says in ((0, "must be > 0, got 0"), (float("inf"), "must be a finite number, got inf"),
                      ("4", "must be a finite number, got '4'")):
        with pytest.raises(ValueError, match=rf"next_spp \(the next pass's mean budget\) {says}"):
            alloc.update(proc.sum, proc.count, next_spp=bad)
    for bad in (-proc.count, np.where(proc.count > 0, np.nan, 0.0), proc.count * np.inf):  # integer and float counts
        with pytest.raises(ValueError, match="count must hold finite non-negative sample counts"):
            m.update(proc.sum, bad)
    m.update(proc.sum, proc.count)
    with pytest.raises(ValueError, match="count decreased since an earlier update"):
        m.update(proc.sum, proc.count - 1)
    with pytest.raises(ValueError, match="policy='split' needs half="):
        make("split", truth, ids).update(proc.sum, proc.count)
    with pytest.raises(ValueError, match=r"reference has shape \(48, 48, 3\) but the accumulation has \(8, 8, 3\)"):
        make("reference", truth, ids).update(np.ones((8, 8, 3)), 4)
    with pytest.raises(ValueError, match="the next pass's mean budget must be positive"):
        a = make("reference", truth, ids, allocation=Allocator())
        a.update(proc.sum, proc.count)
        a.update(proc.sum, proc.count)  # nothing rendered in between: no pass size to repeat
    with pytest.raises(ValueError, match="elapsed must be >= 0"):
        m.update(proc.sum, proc.count, elapsed=-1.0)


def test_a_failed_update_leaves_the_monitor_unchanged(world):
    truth, ids = world
    proc = NoiseRenderer(truth)
    m = make("previous", truth, ids)
    proc.render_pass(4)
    m.update(proc.sum, proc.count)
    before, arrays_before = stored(m.state(), flat=True)
    with pytest.raises(ValueError):
        m.update(proc.sum + 1, proc.count + 4, ids=np.zeros((3, 3), np.uint32))
    after, arrays_after = stored(m.state(), flat=True)
    before.pop("elapsed"), after.pop("elapsed")
    assert before == after and arrays_before.keys() == arrays_after.keys()
    assert all(np.array_equal(arrays_before[k], arrays_after[k]) for k in arrays_before)


def test_the_hook_does_not_import_mitsuba():
    code = "import sys, monitor.stopping, monitor.allocation; sys.exit(2 * ('mitsuba' in sys.modules))"
    root = Path(__file__).resolve().parents[1]
    env = {**os.environ, "PYTHONPATH": str(root)}
    assert subprocess.run([sys.executable, "-c", code], cwd=root, env=env).returncode == 0


def _readme_hook_example() -> str:
    """The README's hook example (the python block that builds a ConvergenceMonitor), as it stands there."""
    text = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    blocks = text.split("```python\n")[1:]
    return next(b.split("```")[0] for b in blocks if "ConvergenceMonitor(" in b)


README_EXAMPLE = _readme_hook_example()


def test_readme_example_runs_and_stops_below_the_threshold(jit_backend, capsys):
    ns = {}
    exec(compile(README_EXAMPLE, "README_EXAMPLE", "exec"), ns)
    d = ns["decision"]
    assert d.stop and d.reason == "converged"
    assert "converged" in capsys.readouterr().out
    true = Comparison(ns["truth"], ns["image"], ids=ns["ids"], **VIEW).global_distance(n=2000).mean
    assert true < 2.5


def test_the_stop_rule_gives_each_reason_and_counts_the_streak():
    from monitor.stopping import StopRule, default_scale

    rule = StopRule(threshold=2.5, patience=2, confidence=0.5, min_spp=16, max_spp=64, time_budget=10.0)
    assert rule.z == 0.0 and StopRule().z > 1.6
    v = rule.decide(float("nan"), float("nan"), spp=4)
    assert (v.stop, v.reason, v.streak) == (False, "warmup", 0)
    v = rule.decide(3.0, 0.1, spp=8, streak=1)
    assert (v.stop, v.reason, v.streak) == (False, "continue", 0)
    v = rule.decide(2.0, 0.1, spp=8)
    assert (v.stop, v.reason, v.streak) == (False, "patience", 1)
    v = rule.decide(2.0, 0.1, spp=8, streak=v.streak)
    assert (v.stop, v.reason, v.streak) == (False, "min_spp", 2)
    v = rule.decide(2.0, 0.1, spp=16, streak=1)
    assert (v.stop, v.reason, v.streak) == (True, "converged", 2)
    assert rule.decide(3.0, 0.1, spp=64).reason == "max_spp"
    assert rule.decide(3.0, 0.1, spp=32, elapsed=10.0).reason == "time_budget"
    # A replay's factor multiplies the estimate and its margin; None (a trace's NaN) is never below.
    assert rule.decide(2.4, 0.0, spp=16, streak=1, factor=1.1).reason == "continue"
    assert rule.decide(None, None, spp=16, streak=1).reason == "warmup"
    # Under the threshold, but not yet seen to fall: not below, and the streak starts again.
    v = rule.decide(2.0, 0.1, spp=16, streak=1, falling=False)
    assert (v.stop, v.reason, v.streak) == (False, "unsettled", 0)
    assert default_scale("reference") == 1.0 and default_scale("previous") == default_scale("split") > 1.0
    with pytest.raises(ValueError, match="policy must be one of"):
        default_scale("oracle")
    with pytest.raises(ValueError, match=r"max_spp \(8\) must not be below min_spp \(16\)"):
        StopRule(min_spp=16, max_spp=8)


def test_the_monitor_decides_as_its_stop_rule(world):
    from monitor.stopping import StopRule

    truth, ids = world
    m = make("previous", truth, ids, max_spp=200, confidence=0.9, patience=3)
    rule = StopRule(threshold=2.5, patience=3, confidence=0.9, max_spp=200)
    streak = 0
    for d in run(m, NoiseRenderer(truth, seed=2)):
        v = rule.decide(d.distance, d.stderr, spp=d.spp, elapsed=d.elapsed, streak=streak)
        assert (v.stop, v.reason, v.streak) == (d.stop, d.reason, d.streak)
        streak = v.streak


def test_the_monitor_takes_any_labels_and_checks_them_once():
    rng = np.random.default_rng(0)
    h, w = 16, 24
    truth = rng.uniform(0.1, 0.6, (h, w, 3))
    ids = np.broadcast_to((np.arange(w) >= w // 2).astype(np.int64) - 1, (h, w))  # -1 and 0
    with pytest.raises(ValueError, match="ids must be whole numbers"):
        ConvergenceMonitor(fov_x=40.0, ids=np.full((h, w), 0.5))
    mon = ConvergenceMonitor(fov_x=40.0, ids=ids, max_spp=64)
    total, count = np.zeros((h, w, 3)), np.zeros((h, w))
    for _ in range(3):
        total += rng.gamma(16.0, truth / 4.0)
        count += 4
        d = mon.update(total, count)
    assert np.isfinite(d.distance)


def test_readme_api_example_runs(jit_backend, monkeypatch):
    text = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    block = text.split("```python\n")[1].split("```")[0]
    assert "monitor.Comparison(" in block
    monkeypatch.chdir(Path(__file__).resolve().parents[1])  # its paths are the repository's
    ns = {}
    exec(compile(block, "README_API_EXAMPLE", "exec"), ns)
    assert ns["g"].params["viewing"] == "display" and abs(ns["full"].mean - ns["quad"].mean) < 0.1 * ns["full"].mean


def test_distance_map_maps_an_accumulation_without_changing_the_monitor():
    truth, ids = scene()
    alike, probed = (make("previous", truth, ids, allocation=Allocator(seed=0)) for _ in range(2))
    proc, twin = NoiseRenderer(truth, seed=3), NoiseRenderer(truth, seed=3)
    assert probed.distance_map(np.zeros((*ids.shape, 3)), np.zeros(ids.shape)) is None  # nothing to compare yet
    for _ in range(6):
        proc.render_pass(8), twin.render_pass(8)
        d = probed.update(proc.sum, proc.count, half=proc.half())
        m = probed.distance_map(proc.sum, proc.count, half=proc.half(), scale=d.scale)
        e = alike.update(twin.sum, twin.count, half=twin.half())
        assert (d.distance, d.stderr, d.reason) == (e.distance, e.stderr, e.reason)  # the probe changed nothing
        assert np.array_equal(d.next_budget, e.next_budget)
    assert m.shape == ids.shape and np.isfinite(m).all()
    assert np.mean(m) == pytest.approx(d.distance, rel=0.3)  # the map of the image the estimate is of


@pytest.mark.parametrize("policy", ["previous", "reference"])
def test_an_accumulation_with_no_valid_pixel_is_an_error_not_a_warmup_forever(policy):
    nan = np.full((32, 48, 3), np.nan)
    m = ConvergenceMonitor(policy=policy, fov_x=40.0, **({"reference": nan} if policy == "reference" else {}))
    if policy == "previous":
        assert m.update(nan, 8).reason == "warmup"  # nothing to compare with yet
    with pytest.raises(ValueError, match=rf"every pixel of the images compared at 16 spp is NaN, infinite, "
                                         rf"negative or without a sample \({policy}: "):
        m.update(nan, 16)
    assert m.pass_index == (1 if policy == "previous" else 0)  # the failed update changed nothing


@pytest.mark.parametrize("options,match", [
    (dict(fov_x=200.0), r"fov_x must lie in \(0, 180\) degrees, got 200.0"),
    (dict(fov_x="40"), r"fov_x must lie in \(0, 180\) degrees, got '40'"),
    (dict(ppd=-5.0), "ppd must be a finite positive number of pixels per degree, got -5.0"),
    (dict(fov_x=40.0, colour_space="rgb"), "colour_space must be one of"),
    (dict(fov_x=40.0, pool="max"), "pool must be one of mean, median, got 'max'"),
    (dict(fov_x=40.0, luminance=0), "luminance must be a positive absolute luminance"),
])
def test_the_metrics_options_are_refused_when_the_monitor_is_made(options, match):
    with pytest.raises(ValueError, match=match):  # not at the first comparison, passes later
        ConvergenceMonitor(**options)
