"""The distance kernel against the plain loop, the three outputs, and bad input."""

from pathlib import Path

import numpy as np
import pytest

import reference_impl as R
from conftest import segmented_pair
from monitor import colour
from monitor.distance import Comparison, PreparedImage, distance_map, global_distance, prepare_image
from monitor.viewing import Viewing

pytestmark = pytest.mark.usefixtures("jit_backend")


def _reference(a, b, ids, cmp, **kw):
    valid = np.isfinite(a).all(-1) & np.isfinite(b).all(-1) & (a >= 0).all(-1) & (b >= 0).all(-1)
    clean = lambda x: np.where(valid[..., None], x, 0.0)  # noqa: E731
    x1 = colour.to_xyz(clean(a), white_luminance=1.0)
    x2 = colour.to_xyz(clean(b), white_luminance=1.0)
    return R.full_map(x1, x2, ids if ids is not None else np.zeros(a.shape[:2], int), cmp.field, valid, **kw)


@pytest.mark.parametrize(
    "opts",
    [
        dict(fov_x=20.0),
        dict(fov_x=20.0, pool="median"),
        dict(fov_x=20.0, surround="table", chroma="fairchild2013"),
        dict(ppd=1.5),
        dict(fov_x=35.0, luminance=250.0),
    ],
)
def test_kernel_matches_plain_loop(opts):
    a, b, ids = segmented_pair()
    cmp = Comparison(a, b, ids=ids, white_luminance=1.0, **opts)
    fast = cmp.full_map().map
    kw = {k: v for k, v in opts.items() if k in ("pool", "surround", "chroma")}
    if "luminance" in opts:
        kw["L"] = opts["luminance"]
    slow = _reference(a, b, ids, cmp, **kw)
    assert np.nanmean(fast) == pytest.approx(np.nanmean(slow), rel=1e-5)
    np.testing.assert_allclose(fast, slow, rtol=2e-4, atol=1e-4)
    if opts.get("pool", "mean") == "mean":  # the layout for scattered centres, at every pixel
        cols = cmp.dist(np.arange(fast.size), layout="columns").reshape(fast.shape)
        np.testing.assert_allclose(cols, slow, rtol=2e-4, atol=1e-4)


def _darken_left(a, b):
    a, b = a.copy(), b.copy()
    a[:, :16] *= 0.01
    b[:, :16] *= 0.01
    return a, b


@pytest.mark.parametrize(
    "scale,transform,surround,rows",
    [
        (0.005, None, "smooth", {0}),  # dark: Yb < 1 everywhere
        (0.9, None, "smooth", {2}),  # average: Yb >= 20
        (0.3, None, "table", {1}),  # dim, a constant row only in the table
        (0.3, _darken_left, "smooth", {-1, 0}),  # centres of both kinds in one call
    ],
)
def test_constant_surround_rows_match_plain_loop(scale, transform, surround, rows, monkeypatch):
    from monitor import llab
    from monitor.kernels import launches

    # Every constant row met takes its table, however few its centres on these small images.
    monkeypatch.setattr(launches, "TABLE_MIN_VISITS", 0.0)
    a, b, ids = segmented_pair(scale=scale, noise=0.2 * scale)
    if transform is not None:
        a, b = transform(a, b)
    cmp = Comparison(a, b, ids=ids, fov_x=20.0, white_luminance=1.0, surround=surround)
    everywhere = np.arange(a.shape[0] * a.shape[1])
    _, yb1, yb2 = cmp.dist(everywhere, with_background=True)
    r1, r2 = llab.constant_row(yb1, surround=surround), llab.constant_row(yb2, surround=surround)
    assert set(np.unique(np.where(r1 == r2, r1, -1))) == rows  # the paths this case is meant to take
    slow = _reference(a, b, ids, cmp, surround=surround)
    for layout in ("centres", "columns"):
        fast = cmp.dist(everywhere, layout=layout).reshape(slow.shape)
        assert np.nanmean(fast) == pytest.approx(np.nanmean(slow), rel=1e-5)
        np.testing.assert_allclose(fast, slow, rtol=2e-4, atol=1e-4)
    med = Comparison(a, b, ids=ids, fov_x=20.0, white_luminance=1.0, surround=surround, pool="median")
    slow = _reference(a, b, ids, med, surround=surround, pool="median")
    fast = med.full_map().map
    assert np.nanmean(fast) == pytest.approx(np.nanmean(slow), rel=1e-5)
    np.testing.assert_allclose(fast, slow, rtol=2e-4, atol=1e-4)


def test_kernel_without_ids_and_with_invalid_pixels():
    a, b, ids = segmented_pair(seed=5)
    a[3, 4] = np.nan
    b[10, 10:14] = -1.0
    a[0, 0, 1] = np.inf
    cmp = Comparison(a, b, fov_x=20.0, white_luminance=1.0)
    assert cmp.invalid == 6
    fast = cmp.full_map()
    slow = _reference(a, b, None, cmp)
    assert np.isnan(fast.map[3, 4]) and np.isnan(fast.map[10, 12])
    assert fast.undefined == 6
    assert fast.mean == pytest.approx(np.nanmean(slow), rel=1e-5)
    cols = cmp.dist(np.arange(slow.size), layout="columns").reshape(slow.shape)
    np.testing.assert_allclose(cols, slow, rtol=2e-4, atol=1e-4)
    assert np.array_equal(np.isnan(cols), np.isnan(fast.map))


def test_a_few_centres_without_a_host_round_trip_agree_with_a_whole_map():
    # A few centres make no Table I table: their second launch does not wait for Y_b on the host.
    a, b, ids = segmented_pair(seed=4)
    cmp = Comparison(a, b, ids=ids, fov_x=25.0, white_luminance=1.0)
    few = np.array([5, 77, 301])
    d, y1, y2 = cmp.dist(few, with_background=True)
    d_all, z1, z2 = cmp.dist(np.arange(a.shape[0] * a.shape[1]), with_background=True)
    np.testing.assert_allclose(d, d_all[few], rtol=1e-5)
    np.testing.assert_allclose(y1, z1[few], rtol=1e-6)
    np.testing.assert_allclose(y2, z2[few], rtol=1e-6)


def test_scattered_centres_agree_in_both_layouts():
    a, b, ids = segmented_pair(seed=2)
    cmp = Comparison(a, b, ids=ids, fov_x=25.0, white_luminance=1.0)
    centres = np.random.default_rng(0).integers(0, a.shape[0] * a.shape[1], 300)
    d1, y1, y2 = cmp.dist(centres, layout="centres", with_background=True)
    d2, z1, z2 = cmp.dist(centres, layout="columns", with_background=True)
    np.testing.assert_allclose(d2, d1, rtol=1e-5)
    np.testing.assert_allclose(z1, y1, rtol=1e-6)
    np.testing.assert_allclose(z2, y2, rtol=1e-6)
    with pytest.raises(ValueError, match="layout 'columns' pools by mean only"):
        Comparison(a, b, ids=ids, fov_x=25.0, white_luminance=1.0, pool="median").dist(centres, layout="columns")
    with pytest.raises(ValueError, match="layout"):
        cmp.dist(centres, layout="rows")


def test_replayed_launches_match_traced_ones_across_sizes_images_and_options(monkeypatch):
    # dr.freeze records each configuration (preparation and distance launches) once and replays it
    # for any number of centres;
    # a recording that read a stale input or a baked size would show here.
    from monitor.kernels import device

    cases = []
    for seed, (h, w), opts in ((1, (40, 56), {}), (2, (40, 56), {}), (3, (33, 47), dict(surround="table")),
                               (4, (40, 56), dict(luminance=300.0))):
        # Seed 2 bright enough for backgrounds in Table I's average row (its row tables).
        a, b, ids = segmented_pair(h, w, seed=seed, scale=0.9 if seed == 2 else 0.3)
        if seed != 2:
            b[3, 4] = np.nan  # an invalid pixel: the validity's sums enter the background
        cases.append((a, b, ids, opts))

    def run(freeze):
        monkeypatch.setattr(device, "FREEZE", freeze)
        out = []
        for a, b, ids, opts in cases:
            cmp = Comparison(a, b, ids=ids, fov_x=25.0, white_luminance=1.0, **opts)
            for n in (7, 64, 5, 130, 64):
                c = np.random.default_rng(n).integers(0, a.shape[0] * a.shape[1], n)
                for layout in ("columns", "centres"):
                    out.append(cmp.dist(c, layout=layout, with_background=True))
            # Every pixel: enough centres for the Table I row tables.
            out.append(cmp.dist(np.arange(a.shape[0] * a.shape[1])))
            # Accumulations: sums divided by integer counts, and the counts summed over each focus.
            counts = np.random.default_rng(1).integers(1, 9, a.shape[:2])
            acc = Comparison(prepare_image(a * counts[..., None], counts, white_luminance=1.0),
                             prepare_image(b * counts[..., None], 2 * counts, white_luminance=1.0),
                             ids=ids, fov_x=25.0, **opts)
            out.append(acc.dist(np.arange(0, a.shape[0] * a.shape[1], 3), with_counts=True))
        return out

    replayed, traced = run(True), run(False)
    for r, t in zip(replayed, traced):
        for x, y in zip(r, t):
            np.testing.assert_array_equal(x, y)


def test_identical_images_have_zero_distance():
    a, _, ids = segmented_pair()
    d = distance_map(a, a.copy(), ids=ids, fov_x=30.0, white_luminance=1.0)
    assert np.nanmax(np.abs(d.map)) < 1e-3


def test_all_black_pair_is_finite():
    z = np.zeros((16, 16, 3))
    d = distance_map(z, z, fov_x=30.0, white_luminance=1.0)
    assert np.isfinite(d.map).all() and d.mean == 0.0


def test_global_distance_is_seeded_and_close_to_full_mean():
    a, b, ids = segmented_pair(h=40, w=48, seed=1)
    cmp = Comparison(a, b, ids=ids, fov_x=25.0, white_luminance=1.0)
    g1 = cmp.global_distance(n=500, seed=7)
    g2 = cmp.global_distance(n=500, seed=7)
    assert g1.mean == g2.mean and (g1.centres == g2.centres).all()
    full = cmp.full_map()
    # The sampled values are exactly the full map's values at the centres.
    np.testing.assert_allclose(g1.values, full.map.ravel()[g1.centres], rtol=1e-6)
    assert abs(g1.mean - full.mean) < 4 * g1.stderr
    assert g1.params["n"] == 500 and g1.params["seed"] == 7 and g1.params["fov_x"] == 25.0


def test_functional_api_and_params():
    a, b, ids = segmented_pair()
    g = global_distance(a, b, ids=ids, fov_x=20.0, white_luminance=1.0, n=100, seed=3)
    # the default draw is stratified: one centre per cell of a grid of about n cells
    assert g.params["sampling"] == "stratified" and g.params["n"] == g.n == g.centres.size
    assert abs(g.n - 100) <= 10 and g.params["colour_space"] == "srgb-linear"
    d = g.to_dict()
    assert "centres" not in d and d["mean"] == g.mean


def test_progress_callback_reaches_total():
    a, b, ids = segmented_pair()
    calls = []
    Comparison(a, b, ids=ids, fov_x=20.0, white_luminance=1.0).full_map(progress=lambda d, t: calls.append((d, t)))
    assert calls[-1] == (a.shape[0] * a.shape[1],) * 2


@pytest.mark.parametrize(
    "kwargs,match",
    [
        (dict(test=np.zeros((8, 9, 3))), r"reference and test must have the same shape, got \(8, 8, 3\) and \(8, 9, 3\)"),
        (dict(test=np.zeros((8, 8, 4)), reference=np.zeros((8, 8, 4))), r"must be an \(H, W, 3\) image"),
        (dict(ids=np.zeros((8, 7), int)), r"ids must have the image's shape \(8, 8\), got \(8, 7\)"),
        (dict(ids=np.full((8, 8), 0.5)), r"ids must be whole numbers \(one label per shape\), got 0.5 at pixel \(0, 0\)"),
        (dict(ids=np.full((8, 8), "a")), "ids must be integer labels, got dtype <U1"),
        (dict(white_luminance=0.0), "white luminance must be a finite positive"),
        (dict(viewing=Viewing.display()), "give viewing or white_luminance, not both"),
        (dict(fov_x=None), "give exactly one of fov_x"),
        (dict(ppd=10.0), "give exactly one of fov_x"),
        (dict(fov_x=200.0), r"fov_x must lie in \(0, 180\)"),
        (dict(colour_space="rec2020"), "colour_space must be one of"),
        (dict(pool="max"), "pool must be one of"),
        (dict(luminance=-1.0), "luminance must be a positive"),
        (dict(reference=np.zeros((8, 8, 3), np.uint8)), "reference is uint8: a picture's code values, not linear "
                                                         r"radiance; decode it with monitor.io.read_image \(sRGB\)"),
        (dict(test=np.zeros((8, 8, 3), np.uint16)), "test is uint16: a picture's code values"),
    ],
)
def test_bad_input(kwargs, match):
    base = dict(reference=np.zeros((8, 8, 3)), test=np.zeros((8, 8, 3)), fov_x=30.0, white_luminance=1.0)
    base.update(kwargs)
    ref, tst = base.pop("reference"), base.pop("test")
    with pytest.raises(ValueError, match=match):
        Comparison(ref, tst, **base)


def test_bad_queries():
    cmp = Comparison(np.zeros((8, 8, 3)), np.zeros((8, 8, 3)), fov_x=30.0, white_luminance=1.0)
    with pytest.raises(ValueError, match="n must be a positive"):
        cmp.global_distance(n=0)
    with pytest.raises(ValueError, match=r"n must be a positive whole number of sampled pixels, got 2\.5"):
        cmp.global_distance(n=2.5)  # not 2 in silence
    with pytest.raises(ValueError, match="seed must be a non-negative integer, got -1"):
        cmp.global_distance(seed=-1)
    with pytest.raises(ValueError, match=r"centres must be flat pixel indices in \[0, 64\)"):
        cmp.dist([64])
    with pytest.raises(ValueError, match="alpha must be a percentage"):
        cmp.adaptive_map(alpha=120)


def test_median_pooling_refuses_a_focus_beyond_its_scratch_buffer(monkeypatch):
    from monitor.kernels import launches

    cmp = Comparison(np.ones((16, 16, 3)), np.ones((16, 16, 3)), fov_x=30.0, white_luminance=1.0, pool="median")
    f = cmp.field
    focus = int(min(16, (f.focus_x[0] + f.focus_x[1] + 1).max())) * int(min(16, (f.focus_y[0] + f.focus_y[1] + 1).max()))
    monkeypatch.setattr(launches, "MEDIAN_MAX_FOCUS", focus - 1)
    with pytest.raises(ValueError, match=rf"focus of {focus} pixels exceeds {focus - 1}: use pool='mean'"):
        cmp.dist([0])


def test_stratified_sampling_is_unbiased_and_tighter():
    from monitor.io import read_exr
    from pathlib import Path

    data = Path(__file__).resolve().parents[1] / "monitor" / "data"
    ref, test = read_exr(data / "cornell-1024spp.exr"), read_exr(data / "cornell-16spp.exr")
    cmp = Comparison(ref.rgb, test.rgb, ids=ref.shape_ids, fov_x=ref.fov_x, white_luminance=ref.white_luminance)
    full = cmp.full_map().mean
    uni = np.array([cmp.global_distance(n=400, seed=s, sampling="uniform").mean for s in range(40)])
    strat = [cmp.global_distance(n=400, seed=s) for s in range(40)]  # the default draw
    sm = np.array([g.mean for g in strat])
    assert abs(sm.mean() - full) < 3 * sm.std() / np.sqrt(len(sm)) + 1e-3
    assert sm.std() < uni.std()
    # The collapsed-strata standard error is conservative.
    assert np.mean([g.stderr for g in strat]) >= 0.8 * sm.std()
    with pytest.raises(ValueError, match="sampling must be one of"):
        cmp.global_distance(sampling="sobol")


@pytest.mark.parametrize("shape,n,at_most", [((6, 10), 7, True), ((6, 10), 7, False), ((9, 4), 12, True)])
def test_stratified_centres_draw_every_pixel_alike_in_neighbouring_cells(shape, n, at_most):
    from monitor.distance import stratified_centres

    H, W = shape
    draws = [stratified_centres(shape, n, np.random.default_rng(s), at_most=at_most) for s in range(4000)]
    sizes = {d.size for d in draws}
    assert len(sizes) == 1
    size = sizes.pop()
    assert (size <= n) if at_most else (size >= n)
    # Every pixel is drawn with the same probability: its expected count is size / (H W) per draw.
    hits = np.bincount(np.concatenate(draws), minlength=H * W)
    expected = len(draws) * size / (H * W)
    assert np.all(np.abs(hits - expected) < 5 * np.sqrt(expected))
    # Serpentine order: consecutive draws lie in neighbouring cells (their pixels at most two cells apart).
    ys, xs = np.divmod(draws[0], W)
    assert np.all(np.abs(np.diff(ys)) + np.abs(np.diff(xs)) <= 2 * (H + W) / np.sqrt(size) + 2)


def test_collapsed_strata_variance_is_unbiased_for_independent_values_and_small_for_smooth_ones():
    from monitor.distance import collapsed_strata_variance

    rng = np.random.default_rng(0)
    # Independent values of variance 1: the variance of a sum of 101 of them is 101.
    est = [collapsed_strata_variance(rng.normal(size=101)) for _ in range(2000)]
    assert np.mean(est) == pytest.approx(101, rel=0.05)
    # A smooth field (a ramp plus a little noise) sampled in neighbouring cells: far below the spread.
    smooth = np.linspace(0, 10, 100) + 0.01 * rng.normal(size=100)
    assert collapsed_strata_variance(smooth) < 0.05 * smooth.var() * smooth.size
    assert collapsed_strata_variance([1.0]) == 0.0


def test_adaptive_map_reuses_initial_draws():
    a, b, ids = segmented_pair(h=64, w=64, seed=2)
    cmp = Comparison(a, b, ids=ids, fov_x=25.0, white_luminance=1.0)
    g = cmp.global_distance(n=300, seed=1)
    seeded = cmp.adaptive_map(initial=(g.centres, g.values), min_size=8, n=32)
    full = cmp.full_map()
    # Every leaf value is the mean of real dist values inside it.
    for y0, x0, h, w, d in seeded.leaves:
        block = full.map[y0:y0 + h, x0:x0 + w]
        assert block.min() - 1e-4 <= d <= block.max() + 1e-4
    assert seeded.evaluated >= len(np.unique(g.centres))
    with pytest.raises(ValueError, match="initial must be"):
        cmp.adaptive_map(initial=(g.centres, g.values[:-1]))


def test_adaptive_mean_tracks_full_mean():
    from pathlib import Path

    from monitor.io import read_exr

    data = Path(__file__).resolve().parents[1] / "monitor" / "data"
    ref, test = read_exr(data / "cornell-1024spp.exr"), read_exr(data / "cornell-16spp.exr")
    cmp = Comparison(ref.rgb, test.rgb, ids=ref.shape_ids, fov_x=ref.fov_x, white_luminance=ref.white_luminance)
    full = cmp.full_map()
    quad = cmp.adaptive_map(seed=0)
    assert abs(quad.mean - full.mean) / full.mean < 0.03
    assert quad.evaluated < 0.5 * ref.rgb.shape[0] * ref.rgb.shape[1]
    painted = np.isfinite(quad.map)
    assert painted.all()


def test_paper_claim_on_the_bundled_pair():
    """Section V-D over 100 seeds on the bundled 128x128 pair (16 vs 1024 spp).

    Uniform draws are unbiased and their standard error is right (about 95% of
    the seeds within 1.96 stderr); on this noise-dominated pair n = 2000 uniform
    draws are within 2% of the full mean in about 85% of the seeds, not 95%
    (the spread of dist is large, CV 0.58); stratified draws are within 2% in all.
    """
    from pathlib import Path

    from monitor.io import read_exr

    data = Path(__file__).resolve().parents[1] / "monitor" / "data"
    ref, test = read_exr(data / "cornell-1024spp.exr"), read_exr(data / "cornell-16spp.exr")
    cmp = Comparison(ref.rgb, test.rgb, ids=ref.shape_ids, fov_x=ref.fov_x, white_luminance=ref.white_luminance)
    full = cmp.full_map().mean
    uni = [cmp.global_distance(n=2000, seed=s, sampling="uniform") for s in range(100)]
    covered = np.mean([abs(g.mean - full) <= 1.96 * g.stderr for g in uni])
    assert 0.88 <= covered <= 0.99
    strat = np.array([cmp.global_distance(n=2000, seed=s, sampling="stratified").mean for s in range(100)])
    assert np.mean(np.abs(strat - full) / full <= 0.02) >= 0.95


def test_package_exports_load_lazily():
    import subprocess
    import sys

    code = ("import sys, monitor; assert 'drjit' not in sys.modules and 'mitsuba' not in sys.modules; "
            "monitor.ConvergenceMonitor, monitor.Allocator, monitor.dispersion_maps, monitor.render_until_converged; "
            "assert 'mitsuba' not in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=Path(__file__).resolve().parents[1])


def test_accumulations_compare_like_their_images_and_empty_pixels_are_invalid():
    a, b, ids = segmented_pair(seed=2)
    rng = np.random.default_rng(1)
    ca = rng.integers(1, 9, size=a.shape[:2])
    cb = rng.integers(1, 9, size=a.shape[:2])
    cb[4, 5] = 0  # no sample yet
    sa, sb = a * ca[..., None], b * cb[..., None]
    test = prepare_image(sb, cb, white_luminance=1.0)
    assert test.accumulation and test.invalid == 1 and test.shape == a.shape[:2]
    acc = Comparison(prepare_image(sa, ca, white_luminance=1.0), test, ids=ids, fov_x=20.0)
    bb = b.copy()
    bb[4, 5] = np.nan
    img = Comparison(a, bb, ids=ids, fov_x=20.0, white_luminance=1.0)
    assert acc.invalid == img.invalid == 1
    centres = np.arange(a.shape[0] * a.shape[1])
    before = acc.dist(centres)
    sb[:] = 0.0  # the caller reuses its buffers: the prepared image holds its own copy
    np.testing.assert_allclose(acc.dist(centres), before)
    np.testing.assert_allclose(before, img.dist(centres), rtol=1e-5, atol=1e-6)
    # A count of None: the sum is the image itself.
    same = Comparison(prepare_image(a, white_luminance=1.0), prepare_image(sb + b, white_luminance=1.0), ids=ids,
                      fov_x=20.0)
    np.testing.assert_array_equal(same.dist(centres), Comparison(a, b, ids=ids, fov_x=20.0, white_luminance=1.0).dist(centres))


def test_accumulation_errors_are_one_line():
    a, b, ids = segmented_pair()
    with pytest.raises(ValueError, match=r"count must have the image's shape \(24, 32\), got \(3, 3\)"):
        prepare_image(b, np.ones((3, 3)), white_luminance=1.0)
    with pytest.raises(TypeError, match="viewing must be a monitor.viewing.Viewing, got float"):
        prepare_image(a, viewing=1.0)


def test_a_prepared_image_serves_several_pairs_like_its_array():
    a, b, ids = segmented_pair(seed=2)
    rng = np.random.default_rng(3)
    ca = rng.integers(1, 9, size=a.shape[:2])
    sa = a * ca[..., None]
    kw = dict(ids=ids, fov_x=20.0, white_luminance=1.0)
    centres = np.arange(a.shape[0] * a.shape[1])
    ref = prepare_image(sa, ca, white_luminance=1.0)
    assert isinstance(ref, PreparedImage) and ref.invalid == 0
    for k in range(2):
        test = b * (1.0 + 0.1 * k)
        fresh = Comparison(prepare_image(sa, ca, white_luminance=1.0), test, **kw)
        np.testing.assert_array_equal(Comparison(ref, test, **kw).dist(centres), fresh.dist(centres))
    # Invalid test pixels leave the prepared reference's targets and surrounds too, as arrays do.
    bad = b.copy()
    bad[4, 5] = np.nan
    mixed = Comparison(ref, bad, **kw)
    assert mixed.invalid == 1 and ref.invalid == 0
    np.testing.assert_array_equal(mixed.dist(centres), Comparison(a, bad, **kw).dist(centres))
    # The prepared image as a test, or against another prepared image with invalid pixels.
    back = Comparison(prepare_image(bad, white_luminance=1.0), ref, **kw)
    np.testing.assert_array_equal(back.dist(centres), Comparison(bad, a, **kw).dist(centres))
    # The white and colour space are the prepared images' unless asked otherwise; a mismatch is refused.
    assert Comparison(ref, ref, fov_x=20.0).params["white_luminance"] == 1.0
    with pytest.raises(ValueError, match=r"reference was prepared with viewing 'explicit white 1', not 'explicit white 2': prepare it again"):
        Comparison(ref, b, fov_x=20.0, white_luminance=2.0)
    with pytest.raises(ValueError, match=r"test was prepared with colour_space 'srgb-linear', not 'xyz'"):
        Comparison(b, ref, fov_x=20.0, white_luminance=1.0, colour_space="xyz")
    with pytest.raises(ValueError, match="ids must have the image's shape"):
        Comparison(ref, ref, ids=ids[:-1], fov_x=20.0)


@pytest.mark.parametrize("labels", [
    lambda ids: ids.astype(np.int64) - 1,                        # -1 for "no hit"
    lambda ids: np.where(ids == 0, 0xFFFFFFFF, ids).astype(np.uint32),  # the uint32 "none"
    lambda ids: ids.astype(np.float16),                          # a half-float EXR channel
    lambda ids: ids.astype(np.int64) * -1000 + 2**40,             # any integers
])
def test_shape_ids_are_labels(labels):
    a, b, ids = segmented_pair(seed=4)
    kw = dict(fov_x=20.0, white_luminance=1.0)
    centres = np.arange(a.shape[0] * a.shape[1])
    want = Comparison(a, b, ids=ids, **kw).dist(centres)
    np.testing.assert_array_equal(Comparison(a, b, ids=labels(ids), **kw).dist(centres), want)
