"""The FLIP judge and its Spearman agreement (monitor.experiments.judge)."""

import numpy as np
import pytest
from PIL import Image

flip_evaluator = pytest.importorskip("flip_evaluator")
stats = pytest.importorskip("scipy.stats")

from conftest import segmented_pair  # noqa: E402

from monitor.display import tonemap  # noqa: E402
from monitor.experiments.judge import (  # noqa: E402
    Judgement,
    JudgedPair,
    flip,
    judge,
    plot_agreement,
    spearman,
)


# --------------------------------------------------------------------------- ranks and Spearman


@pytest.mark.parametrize("seed", range(5))
def test_spearman_matches_scipy(seed):
    rng = np.random.default_rng(seed)
    x = rng.integers(0, 8, size=30).astype(float)
    y = x + rng.normal(0, 3, size=30)
    y[:5] = y[0]  # ties in y too
    assert spearman(x, y) == pytest.approx(stats.spearmanr(x, y).statistic, abs=1e-12)


def test_spearman_of_monotone_transforms():
    x = np.array([0.3, 1.0, 2.5, 7.0, 9.0])
    assert spearman(x, np.exp(x)) == pytest.approx(1.0)
    assert spearman(x, -(x**3)) == pytest.approx(-1.0)
    assert np.isnan(spearman(x, np.ones_like(x)))
    # one swap of neighbours among 5: 1 - 6 * 2 / (5 * 24) = 0.9 exactly, which meets a 0.9 target
    assert spearman([1, 2, 3, 4, 5], [2, 1, 3, 4, 5]) == 0.9


@pytest.mark.parametrize("x, y, match", [
    ([1.0, 2.0], [1.0, 2.0, 3.0], "1-D of equal length"),
    ([1.0], [2.0], "at least 2 pairs"),
    ([1.0, np.nan], [1.0, 2.0], "finite"),
])
def test_spearman_bad_input(x, y, match):
    with pytest.raises(ValueError, match=match):
        spearman(x, y)


# --------------------------------------------------------------------------- FLIP


def _images(seed=0, noise=0.05):
    a, b, ids = segmented_pair(h=32, w=40, seed=seed, noise=noise, scale=0.8)
    return a.astype(np.float32), b.astype(np.float32), ids


def test_flip_ldr_is_flip_of_the_tonemapped_images():
    a, b, _ = _images()
    score = flip(a, b, mode="LDR", ppd=12.0)
    _, mean, _ = flip_evaluator.evaluate(
        tonemap(a).astype(np.float32) / 255, tonemap(b).astype(np.float32) / 255, "LDR",
        applyMagma=False, parameters={"ppd": 12.0})
    assert score.mean == pytest.approx(mean, rel=1e-6)
    assert score.map.shape == a.shape[:2] and score.map.dtype == np.float32
    assert score.map.mean() == pytest.approx(score.mean, rel=1e-4)


def test_flip_hdr_takes_linear_values():
    a, b, _ = _images()
    score = flip(a, b, mode="HDR", ppd=12.0)
    _, mean, _ = flip_evaluator.evaluate(a, b, "HDR", applyMagma=False, parameters={"ppd": 12.0})
    assert score.mean == pytest.approx(mean, rel=1e-6)


def test_flip_of_identical_images_is_zero():
    a, _, _ = _images()
    assert flip(a, a.copy(), mode="LDR", ppd=10.0).mean == 0.0


@pytest.mark.parametrize("kwargs, match", [
    (dict(mode="SDR", ppd=10.0), "mode must be one of LDR, HDR"),
    (dict(mode="LDR", ppd=0.0), "ppd must be a positive"),
])
def test_flip_bad_options(kwargs, match):
    a, b, _ = _images()
    with pytest.raises(ValueError, match=match):
        flip(a, b, **kwargs)


def test_flip_bad_images():
    a, b, _ = _images()
    with pytest.raises(ValueError, match="same shape"):
        flip(a, b[:-1], ppd=10.0)
    with pytest.raises(ValueError, match=r"must be an \(H, W, 3\) image"):
        flip(a[..., 0], b[..., 0], ppd=10.0)
    with pytest.raises(ValueError, match="HDR reference holds no positive value"):
        flip(np.zeros_like(a), b, mode="HDR", ppd=10.0)


# --------------------------------------------------------------------------- the judge


@pytest.fixture(scope="module")
def noise_ladder():
    """A reference and copies with growing noise: every metric must rank them in order."""
    a, _, ids = _images(noise=0.0)
    rng = np.random.default_rng(3)
    pairs = []
    for k, sigma in enumerate((0.01, 0.03, 0.08, 0.2)):
        test = np.clip(a * (1 + sigma * rng.standard_normal(a.shape)), 0, None).astype(np.float32)
        pairs.append((f"noise {sigma}", a, test))
    return pairs, ids


def test_judge_agrees_on_growing_noise(jit_backend, noise_ladder):
    pairs, ids = noise_ladder
    seen = []
    result = judge(pairs, ids=ids, fov_x=30.0, white_luminance=1.0, n=500, seed=1,
                   progress=lambda d, t: seen.append((d, t)))
    assert seen[-1] == (4, 4)
    for mode in ("LDR", "HDR"):
        flips = [p.flip[mode] for p in result.pairs]
        assert np.all(np.diff(flips) > 0)
        assert result.spearman[mode] == pytest.approx(1.0)
        assert "same order" in result.disagreement(mode)
    assert np.all(np.diff([p.llab for p in result.pairs]) > 0)
    assert result.params["ppd"] == pytest.approx(40 / 30.0)
    rows = result.rows()
    assert [r["label"] for r in rows] == [p[0] for p in pairs]
    assert result.to_dict()["spearman"]["LDR"] == pytest.approx(1.0)


def test_judge_llab_is_the_global_distance(jit_backend, noise_ladder):
    from monitor.distance import Comparison

    pairs, ids = noise_ladder
    result = judge(pairs[:2], ids=ids, fov_x=30.0, white_luminance=1.0, n=300, seed=4, modes=("LDR",))
    for (_, ref, test), judged in zip(pairs, result.pairs):
        g = Comparison(ref, test, ids=ids, fov_x=30.0, white_luminance=1.0).global_distance(n=300, seed=4, sampling="uniform")
        assert judged.llab == g.mean and judged.llab_stderr == g.stderr
    assert set(result.pairs[0].flip) == {"LDR"}


def _judgement(llab, flip_ldr):
    pairs = [JudgedPair(label=f"p{i}", llab=d, llab_stderr=0.1, flip={"LDR": f}, seconds={})
             for i, (d, f) in enumerate(zip(llab, flip_ldr))]
    return Judgement(pairs=pairs, spearman={"LDR": spearman(llab, flip_ldr)}, params={"modes": ["LDR"]})


def test_disagreement_names_the_pair_whose_ranks_differ_most():
    # p3 is last for LLAB (rank 4) but first for FLIP (rank 1); the others keep their order
    j = _judgement([1.0, 2.0, 3.0, 9.0], [0.2, 0.3, 0.4, 0.1])
    sentence = j.disagreement("LDR")
    assert "p3" in sentence and "ranks it 4 of 4" in sentence and "FLIP 1" in sentence
    assert j.spearman["LDR"] == pytest.approx(stats.spearmanr([1, 2, 3, 9], [0.2, 0.3, 0.4, 0.1]).statistic)
    with pytest.raises(ValueError, match="one of the judged modes LDR"):
        j.disagreement("HDR")


def test_plot_agreement_writes_a_png(tmp_path):
    j = _judgement([1.0, 2.0, 3.0], [0.1, 0.3, 0.2])
    path = plot_agreement(j, tmp_path / "agree.png")
    with Image.open(path) as im:
        assert im.format == "PNG" and im.size == (640, 480)


@pytest.mark.parametrize("kwargs, match", [
    (dict(modes=("XDR",)), "modes must be a non-empty subset"),
    (dict(modes=()), "modes must be a non-empty subset"),
])
def test_judge_bad_modes(kwargs, match, noise_ladder):
    pairs, ids = noise_ladder
    with pytest.raises(ValueError, match=match):
        judge(pairs, ids=ids, fov_x=30.0, white_luminance=1.0, **kwargs)


def test_judge_needs_two_distinct_pairs(noise_ladder):
    pairs, ids = noise_ladder
    with pytest.raises(ValueError, match="at least 2 pairs"):
        judge(pairs[:1], ids=ids, fov_x=30.0, white_luminance=1.0)
    with pytest.raises(ValueError, match="labels must be distinct"):
        judge([pairs[0], pairs[0]], ids=ids, fov_x=30.0, white_luminance=1.0)
