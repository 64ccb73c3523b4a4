"""Distance-steered sample budgets (the per-pixel maps on the device, against numpy and scipy; one real Comparison)."""

import numpy as np
import pytest
from scipy import ndimage

from monitor.allocation import NOISE_CAP, Allocator, pixel_error, relative_noise, spread_map, stochastic_round, weights
from monitor.distance import Comparison

pytestmark = pytest.mark.usefixtures("jit_backend")  # the spread and the pixels' noise run on the device
H, W = 32, 48


def step_map(h=H, w=W, low=1.0, high=5.0):
    """A distance map that is high on the right half."""
    m = np.full((h, w), low)
    m[:, w // 2:] = high
    return m


def test_stochastic_round_keeps_the_total_and_each_pixel_within_one_sample():
    rng = np.random.default_rng(0)
    v = rng.random((H, W)) * 7.0
    v *= np.round(v.sum()) / v.sum()  # a whole-number total
    for seed in range(5):
        b = stochastic_round(v, np.random.default_rng(seed))
        assert b.dtype == np.int32 and b.shape == v.shape
        assert int(b.sum()) == round(float(v.sum()))
        assert np.all((b == np.floor(v)) | (b == np.ceil(v)))
    # A total that is not whole: its floor or its ceiling.
    b = stochastic_round(np.full(10, 0.35), np.random.default_rng(1))
    assert int(b.sum()) in (3, 4)


def test_stochastic_round_is_unbiased_per_pixel():
    v = np.array([0.1, 0.5, 1.25, 2.9, 0.0, 3.0])
    mean = np.mean([stochastic_round(v, np.random.default_rng(s)) for s in range(4000)], axis=0)
    # Each pixel is a Bernoulli on its fraction: 4000 draws give a standard error below 0.008.
    np.testing.assert_allclose(mean, v, atol=0.04)


@pytest.mark.parametrize("radius", [0, 1, 3])
def test_spread_is_a_max_filter_then_a_box_filter_with_replicated_edges(radius):
    m = np.random.default_rng(2).random((H, W))
    m[5, 7] = 10.0
    want = m
    if radius:
        want = ndimage.maximum_filter(m, size=2 * radius + 1, mode="nearest")
        want = ndimage.uniform_filter(want, size=2 * radius + 1, mode="nearest")
    np.testing.assert_allclose(spread_map(m, radius), want, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("shape, radius", [((32, 48), 2), ((5, 3), 4), ((1, 7), 1)])
def test_spread_sums_as_a_padded_copy_does_to_the_bit(shape, radius):
    # the sums a budget is rounded from must not depend on the device: the host's, in the same order
    m = np.random.default_rng(4).random(shape) * 7
    want = m
    for reduce in (np.maximum, np.add):
        for axis in (0, 1):
            padded = np.moveaxis(np.pad(want, [(radius, radius) if a == axis else (0, 0) for a in (0, 1)], "edge"),
                                 axis, 0)
            n = want.shape[axis]
            out = padded[0:n]
            for d in range(1, 2 * radius + 1):
                out = reduce(out, padded[d:d + n])
            want = np.moveaxis(out if reduce is np.maximum else out / (2 * radius + 1), 0, axis)
    np.testing.assert_array_equal(spread_map(m, radius), want)


def test_pixel_error_is_the_host_formula_to_the_bit():
    rng = np.random.default_rng(5)
    count = rng.integers(0, 9, (H, W))
    half = count // 2
    total, part = rng.random((H, W, 3)) * count[..., None], rng.random((H, W, 3)) * half[..., None]
    total[3, 4] = np.nan
    with np.errstate(invalid="ignore", divide="ignore"):
        full, odd = total / count[..., None] * 0.5, part / half[..., None] * 0.5
        d = np.abs(full - odd)
        i = full[..., 0] + full[..., 1] + full[..., 2]
        e = (d[..., 0] + d[..., 1] + d[..., 2]) / (1e-4 + np.where(i < 1.0, np.sqrt(np.maximum(i, 0.0)), i))
    want = np.where((count > 0) & (half > 0) & np.isfinite(e), e, np.inf)
    np.testing.assert_array_equal(pixel_error(total, count, part, half, exposure=-1.0), want)


def test_spread_of_a_map_undefined_everywhere_is_zero():
    np.testing.assert_array_equal(spread_map(np.full((64, 64), np.nan), 2), np.zeros((64, 64)))


def test_spread_fills_undefined_pixels_with_the_worst_value():
    m = step_map()
    m[0, 0] = np.nan
    assert spread_map(m, 0)[0, 0] == 5.0
    assert np.all(spread_map(np.full((4, 4), np.nan), 1) == 0.0)


def test_weights_have_mean_one_and_the_floor():
    m = step_map()
    w = weights(m, 0.25)
    assert w.mean() == pytest.approx(1.0)
    assert w.min() >= 0.25
    np.testing.assert_allclose(w, 0.25 + 0.75 * m / m.mean())
    np.testing.assert_array_equal(weights(np.zeros((3, 3)), 0.25), np.ones((3, 3)))


def test_relative_noise_is_the_error_over_its_mean_capped_and_neutral_where_unknown():
    e = np.ones((16, 16))
    e[0, 0], e[1, 1], e[2, 2] = 1000.0, np.inf, 0.0
    v = relative_noise(e)
    mean = e[np.isfinite(e)].mean()
    assert v[0, 0] == NOISE_CAP and v[1, 1] == 1.0  # a firefly is capped; a pixel with no half sample counts as 1
    assert v[3, 3] == pytest.approx(1 / mean) and v[2, 2] == 0.0
    np.testing.assert_array_equal(relative_noise(np.zeros((2, 2))), np.ones((2, 2)))


def test_noise_multiplies_the_spread_map_by_its_square_root_within_a_region():
    """A flat map: the budget follows the square root of each pixel's noise (spread by a pixel)."""
    a = Allocator(floor=0.25, spread=2)
    noise = np.ones((H, W))
    noise[10, 10] = 9.0  # a firefly: 3x (before the spread) the pixel noise around it
    w = a.weights(np.full((H, W), 2.0), noise)
    assert w.mean() == pytest.approx(1.0) and w.min() >= 0.25
    m = np.sqrt(spread_map(noise, 1))
    np.testing.assert_allclose(w, 0.25 + 0.75 * m / m.mean())
    assert w[10, 10] > 1.5 * w[20, 30]
    # no noise: the map's own weights
    np.testing.assert_array_equal(a.weights(step_map()), weights(spread_map(step_map(), 2), 0.25))


def test_pixel_noise_finds_a_firefly_from_the_half_buffer():
    rng = np.random.default_rng(0)
    n = 16
    samples = rng.normal(0.5, 0.05, size=(H, W, n, 3)).clip(0)
    samples[5, 7, 3] = 40.0  # one bright path in one pixel's odd half
    full, odd = samples.sum(axis=2), samples[:, :, 1::2].sum(axis=2)
    e = pixel_error(full, np.full((H, W), n), odd, np.full((H, W), n // 2))
    v = relative_noise(e)
    assert np.unravel_index(np.argmax(v), v.shape) == (5, 7) and v[5, 7] > 10 * np.median(v)


@pytest.mark.parametrize("spp", [4, 8.0, 16])
def test_adaptive_budget_spends_more_where_the_map_is_high_and_keeps_floor_and_total(spp):
    b = Allocator(floor=0.25, spread=2, seed=3).budget(step_map(), spp, (H, W))
    assert b.shape == (H, W) and b.dtype == np.int32
    assert int(b.sum()) == spp * H * W
    low, high = b[:, : W // 2 - 3].mean(), b[:, W // 2 + 3:].mean()
    assert high > 1.5 * low
    # Map 1 vs 5 with mean 3: shares 0.25 + 0.75/3 = 0.5 and 0.25 + 0.75*5/3 = 1.5 of spp.
    assert low == pytest.approx(0.5 * spp, rel=0.06) and high == pytest.approx(1.5 * spp, rel=0.06)
    assert b.min() >= np.floor(0.25 * spp)


def test_uniform_mode_returns_the_constant_budget():
    a = Allocator(mode="uniform")
    np.testing.assert_array_equal(a.budget(step_map(), 8, (H, W)), np.full((H, W), 8, np.int32))
    np.testing.assert_array_equal(a.budget(None, 4, (5, 6)), np.full((5, 6), 4, np.int32))
    b = a.budget(None, 2.5, (H, W))
    assert set(np.unique(b)) == {2, 3} and int(b.sum()) == 2.5 * H * W
    np.testing.assert_array_equal(Allocator(floor=1.0).budget(step_map(), 8), np.full((H, W), 8))


def test_same_seed_and_step_same_budget_other_steps_other_rounding():
    a = Allocator(seed=4)
    m = step_map() + np.random.default_rng(0).random((H, W))
    np.testing.assert_array_equal(a.budget(m, 3.3, step=2), Allocator(seed=4).budget(m, 3.3, step=2))
    assert not np.array_equal(a.budget(m, 3.3, step=2), a.budget(m, 3.3, step=3))


@pytest.mark.parametrize("source", ["quadtree", "full"])
def test_budget_from_a_comparison_follows_where_the_images_differ(jit_backend, source):
    rng = np.random.default_rng(5)
    ref = np.full((H, W, 3), 0.3)
    noise = np.where(np.arange(W)[None, :, None] >= W // 2, 0.06, 0.01)  # right half noisier
    test = np.clip(ref + noise * rng.standard_normal((H, W, 3)), 0, None)
    cmp = Comparison(ref, test, ppd=2.0, white_luminance=1.0)
    a = Allocator(source=source, spread=1, quadtree={"min_size": 8})
    m = a.distance_map(cmp, step=0)
    assert m.shape == (H, W) and m[:, W // 2 + 2:].mean() > 3 * m[:, : W // 2 - 2].mean()
    b = a.budget(cmp, 8, step=0)
    assert int(b.sum()) == 8 * H * W
    assert b[:, W // 2 + 2:].mean() > 1.5 * b[:, : W // 2 - 2].mean()
    assert b.min() >= 2
    # The result objects work as sources too.
    np.testing.assert_array_equal(a.budget(cmp.full_map(), 8, step=1), a.budget(cmp.full_map().map, 8, step=1))


def test_params_rebuild_the_allocator():
    a = Allocator(mode="adaptive", source="full", floor=0.1, spread=4, seed=7, quadtree={"n": 32})
    assert Allocator(**a.params).params == a.params
    assert "floor=0.1" in repr(a)


@pytest.mark.parametrize("kwargs,match", [
    (dict(mode="greedy"), "mode must be one of adaptive, uniform, got 'greedy'"),
    (dict(source="dispersion"), "source must be one of quadtree, full, got 'dispersion'"),
    (dict(floor=1.5), r"floor must be a fraction of the mean budget in \[0, 1\], got 1.5"),
    (dict(floor=-0.1), r"floor must be a fraction of the mean budget in \[0, 1\], got -0.1"),
    (dict(spread=1.5), "spread must be a non-negative whole number of pixels, got 1.5"),
    (dict(spread=-1), "spread must be a non-negative whole number of pixels, got -1"),
    (dict(seed=-3), "seed must be a non-negative integer, got -3"),
    (dict(quadtree={"depth": 3}), "quadtree options must be among alpha, k, min_size, n, got depth"),
])
def test_constructor_errors_are_one_line(kwargs, match):
    with pytest.raises(ValueError, match=match) as e:
        Allocator(**kwargs)
    assert "\n" not in str(e.value)
    assert Allocator(floor=np.float32(0.5)).floor == 0.5  # numpy's numbers are numbers


@pytest.mark.parametrize("args,match", [
    ((step_map(), 0), "spp_per_pixel must be a positive finite mean budget, got 0"),
    ((step_map(), float("inf")), "spp_per_pixel must be a positive finite mean budget, got inf"),
    ((step_map(), "8"), "spp_per_pixel must be a positive finite mean budget, got '8'"),
    ((step_map(), 4, (H + 1, W)), r"distance map has shape \(32, 48\) but the budget asks for \(33, 48\)"),
    ((step_map(), 4, (H,)), r"shape must be \(H, W\) with positive sides, got \(32,\)"),
    ((np.ones(5), 4), r"distance map must be \(H, W\), got shape \(5,\)"),
    ((-step_map(), 4), "distance map must be non-negative"),
    ((None, 4), "give a distance map, a Comparison or a shape to allocate over"),
])
def test_budget_errors_are_one_line(args, match):
    with pytest.raises(ValueError, match=match):
        Allocator().budget(*args)


def test_weights_then_round_is_the_budget():
    alloc = Allocator(seed=3, spread=1, floor=0.3)
    m = step_map()
    w = alloc.weights(m)
    assert w.mean() == pytest.approx(1.0) and w.min() >= 0.3 - 1e-12
    np.testing.assert_array_equal(alloc.round(w, 4.0, step=5), alloc.budget(m, 4.0, step=5))


def _schedule(pass_spp, until, max_spp=None, ratio=None):
    """The spp after each pass of :func:`~monitor.allocation.pass_mean` up to ``until``; ``ratio`` the
    estimate over the threshold at each update, a number or a function of the spp."""
    from monitor.allocation import pass_mean

    spp = [0]
    while spp[-1] < until:
        r = ratio(spp[-1]) if callable(ratio) else ratio
        spp.append(spp[-1] + pass_mean(spp[-1], pass_spp, max_spp, ratio=r))
    return spp[1:]


def test_the_first_passes_are_1_2_4_spp_each_at_most_a_quarter_of_the_spp_so_far():
    assert _schedule(4, 28) == [1, 2, 3, 4, 5, 6, 7, 8, 10, 12, 14, 16, 20, 24, 28]
    assert _schedule(6, 42) == [1, 2, 3, 4, 5, 6, 7, 8, 10, 12, 14, 16, 20, 24, 30, 36, 42]  # pass_spp from 24 on
    assert _schedule(1, 3) == [1, 2, 3]
    assert _schedule(4, 18, max_spp=18)[-2:] == [16, 18]  # the last pass ends at max_spp


def test_passes_grow_while_the_estimate_is_far_above_the_threshold_and_keep_their_size_near_it():
    from monitor.allocation import pass_mean

    # at most half the spp so far, each pass starting at a multiple of itself
    assert _schedule(4, 256, ratio=10.0) == [1, 2, 3, 4, 6, 8, 12, 16, 24, 32, 48, 64, 96, 128, 192, 256]
    # below twice the threshold (from 12 spp on here), the schedule without an estimate
    assert _schedule(4, 32, ratio=lambda spp: 3.0 if spp < 12 else 1.9) == [1, 2, 3, 4, 6, 8, 12, 14, 16, 20, 24,
                                                                           28, 32]
    # no estimate (NaN: nothing measured yet) is the schedule without one
    assert _schedule(4, 28, ratio=float("nan")) == _schedule(4, 28) == [1, 2, 3, 4, 5, 6, 7, 8, 10, 12, 14, 16, 20,
                                                                        24, 28]
    assert _schedule(4, 100, max_spp=100, ratio=10.0)[-2:] == [96, 100]  # the last pass ends at max_spp
    # a doubled pass starts at a multiple of itself: 40 + 8, not 40 + 16, so 64 is a pass's end
    assert pass_mean(40, 4, ratio=10.0) == 8 and pass_mean(48, 4, ratio=10.0) == 16


def test_a_pass_after_an_update_below_the_threshold_halves_and_the_next_ends_on_the_grid():
    from monitor.allocation import pass_mean

    assert pass_mean(76, 4, ratio=0.95) == 2  # a stop waits on the next update: it comes at 78
    assert pass_mean(78, 4, ratio=1.02) == 2 and pass_mean(80, 4, ratio=1.02) == 4  # no stop: 80, then on
    assert pass_mean(7, 4, ratio=0.9) == 1 and pass_mean(8, 4, ratio=0.9) == 1  # at least 1 spp
    assert _schedule(4, 40, ratio=lambda spp: 0.9 if spp == 24 else 1.2)[12:] == [20, 24, 26, 28, 32, 36, 40]
    assert _schedule(4, 40, ratio=lambda spp: 0.9 if spp == 8 else 1.2)[6:11] == [7, 8, 9, 10, 12]
