"""Pictures: the paper's false-grey rule, colour maps, tone mapping, overlays and plots."""

import matplotlib
import numpy as np
import pytest
from matplotlib import _pylab_helpers
from PIL import Image

from monitor.display import (
    NAN_COLOUR,
    colour_mapped,
    false_grey,
    plot_convergence,
    plot_summary,
    quadtree_overlay,
    tonemap,
    write_png,
)


def _paper_grey(d, imperceptible, acceptable):
    """Section V-B written out pixel by pixel: 0 below, 255 above, linear in between."""
    if d < imperceptible:
        return 0
    if d > acceptable:
        return 255
    return int(round(255 * (d - imperceptible) / (acceptable - imperceptible)))


@pytest.mark.parametrize("thresholds", [(2.5, 6.0), (1.0, 3.0)])
def test_false_grey_follows_the_paper_around_the_thresholds(thresholds):
    imp, acc = thresholds
    eps = 1e-6
    values = [-1.0, 0.0, imp - eps, imp, imp + eps, imp + 0.01, (imp + acc) / 2,
              acc - 0.01, acc - eps, acc, acc + eps, 100.0]
    d = np.array(values).reshape(3, 4)
    got = false_grey(d, imperceptible=imp, acceptable=acc)
    assert got.dtype == np.uint8 and got.shape == (3, 4)
    want = np.array([_paper_grey(v, imp, acc) for v in values]).reshape(3, 4)
    np.testing.assert_array_equal(got, want)


def test_false_grey_defaults_are_the_papers_and_nan_is_black():
    d = np.array([[2.4, 4.25, 6.1, np.nan]])
    np.testing.assert_array_equal(false_grey(d), [[0, 128, 255, 0]])


def test_false_grey_errors():
    with pytest.raises(ValueError, match=r"imperceptible must be below acceptable, got 6.0 and 2.5"):
        false_grey(np.zeros((2, 2)), imperceptible=6.0, acceptable=2.5)
    with pytest.raises(ValueError, match=r"dist must be an \(H, W\) map, got shape \(4,\)"):
        false_grey(np.zeros(4))


def test_colour_mapped_matches_matplotlib_and_marks_nan():
    cmap = matplotlib.colormaps["viridis"]
    d = np.array([[0.0, 2.0, 4.0], [8.0, 9.0, np.nan]])
    got = colour_mapped(d, vmax=4.0, cmap="viridis")
    assert got.dtype == np.uint8 and got.shape == (2, 3, 3)
    for (y, x), frac in {(0, 0): 0.0, (0, 1): 0.5, (0, 2): 1.0, (1, 0): 1.0}.items():
        want = np.array(cmap(frac)[:3]) * 255
        np.testing.assert_allclose(got[y, x], want, atol=1.5)  # 256-entry table
    assert tuple(got[1, 2]) == NAN_COLOUR
    # default vmax: the largest finite value gets the top colour
    np.testing.assert_array_equal(colour_mapped(d)[1, 1], np.rint(np.array(matplotlib.colormaps["magma"](1.0)[:3]) * 255))


def test_colour_mapped_errors():
    with pytest.raises(ValueError, match=r"unknown colormap 'nope'"):
        colour_mapped(np.zeros((2, 2)), cmap="nope")
    with pytest.raises(ValueError, match=r"vmax must be a positive finite distance, got -1"):
        colour_mapped(np.zeros((2, 2)), vmax=-1)
    # all-NaN map: documented finite result, every pixel in the NaN colour
    assert (colour_mapped(np.full((2, 2), np.nan)) == NAN_COLOUR).all()


def test_tonemap_against_colour_science():
    colour = pytest.importorskip("colour")
    rgb = np.linspace(0.0, 1.2, 2 * 5 * 3).reshape(2, 5, 3)
    want = np.rint(colour.models.eotf_inverse_sRGB(np.clip(rgb, 0, 1)) * 255)
    np.testing.assert_array_equal(tonemap(rgb), want)
    np.testing.assert_array_equal(tonemap(rgb / 2, exposure=1.0), want)
    bad = np.array([[[np.nan, np.inf, -1.0]]])
    np.testing.assert_array_equal(tonemap(bad), [[[0, 0, 0]]])
    with pytest.raises(ValueError, match=r"rgb must have shape \(H, W, 3\), got \(2, 2\)"):
        tonemap(np.zeros((2, 2)))


def test_quadtree_overlay_draws_leaf_borders_on_a_copy():
    grey = np.full((8, 8), 10, np.uint8)
    leaves = [(0, 0, 4, 4, 1.0), (0, 4, 4, 4, 2.0), (4, 0, 4, 8, 3.0)]
    out = quadtree_overlay(grey, leaves, colour=(1, 2, 3))
    assert out.shape == (8, 8, 3) and (grey == 10).all()
    drawn = (out == (1, 2, 3)).all(axis=2)
    want = np.zeros((8, 8), bool)
    for y0, x0, h, w, _ in leaves:  # each leaf's outline, drawn independently here
        for y in range(y0, y0 + h):
            for x in range(x0, x0 + w):
                if y in (y0, y0 + h - 1) or x in (x0, x0 + w - 1):
                    want[y, x] = True
    np.testing.assert_array_equal(drawn, want)
    assert (out[~drawn] == 10).all()
    with pytest.raises(ValueError, match=r"leaf \(6, 6, 4, 4\) lies outside the 8x8 image"):
        quadtree_overlay(grey, [(6, 6, 4, 4, 0.0)])


def test_write_png_round_trip(tmp_path):
    rgb = np.random.default_rng(0).integers(0, 256, (5, 7, 3), dtype=np.uint8)
    grey = rgb[..., 0].copy()
    for name, a in (("rgb.png", rgb), ("sub/grey.png", grey)):
        path = write_png(tmp_path / name, a)
        with Image.open(path) as im:
            assert im.format == "PNG"
            np.testing.assert_array_equal(np.asarray(im), a)
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["grey.png", "rgb.png", "sub"]
    with pytest.raises(ValueError, match=r"a PNG needs \(H, W\) or \(H, W, 3\) uint8, got \(5, 7\) float64"):
        write_png(tmp_path / "f.png", np.zeros((5, 7)))


def test_plot_convergence_writes_a_png_without_pyplot_state(tmp_path):
    managers = _pylab_helpers.Gcf.get_num_fig_managers()
    spp = np.array([1, 4, 16, 64, 256])
    dist = np.array([12.0, 7.0, 4.0, 2.6, 1.9])
    path = plot_convergence(
        spp, dist, tmp_path / "plots" / "conv.png", stderr=dist * 0.05,
        true_distance=dist * 0.98, title="Cornell box",
    )
    with Image.open(path) as im:
        assert im.format == "PNG" and im.size == (640, 400)
        pixels = np.asarray(im.convert("RGB"))
    assert len(np.unique(pixels.reshape(-1, 3), axis=0)) > 10  # something was drawn
    assert _pylab_helpers.Gcf.get_num_fig_managers() == managers
    plot_convergence(spp, dist, tmp_path / "bare.png", thresholds=())
    assert (tmp_path / "bare.png").stat().st_size > 0


def test_plot_convergence_errors(tmp_path):
    with pytest.raises(ValueError, match=r"equal-length 1-D arrays, got \(3,\) and \(2,\)"):
        plot_convergence([1, 2, 3], [1, 2], tmp_path / "x.png")
    with pytest.raises(ValueError, match=r"spp must be positive"):
        plot_convergence([0, 2], [1, 2], tmp_path / "x.png")
    with pytest.raises(ValueError, match=r"stderr must have the shape of spp \(2,\), got \(3,\)"):
        plot_convergence([1, 2], [1, 2], tmp_path / "x.png", stderr=[1, 2, 3])
    assert not (tmp_path / "x.png").exists()


def test_plot_summary_draws_each_panel_with_its_scale(tmp_path):
    managers = _pylab_helpers.Gcf.get_num_fig_managers()
    rng = np.random.default_rng(0)
    image = rng.integers(0, 256, (16, 24, 3), dtype=np.uint8)
    dist = np.linspace(0.0, 8.0, 16 * 24).reshape(16, 24)
    dist[0, 0] = np.nan
    count = rng.integers(4, 40, (16, 24))
    one = plot_summary(tmp_path / "one.png", [("render", image, "image")])
    three = plot_summary(tmp_path / "sub" / "three.png",
                         [("render", image, "image"), ("distance", dist, "distance"), ("spp", count, "count")],
                         title="Cornell box")
    with Image.open(one) as a, Image.open(three) as b:
        assert a.format == b.format == "PNG" and b.size[0] == 3 * a.size[0] and b.size[1] == a.size[1]
        pixels = np.asarray(b.convert("RGB"))
    assert len(np.unique(pixels.reshape(-1, 3), axis=0)) > 50  # three pictures and two colour bars
    assert _pylab_helpers.Gcf.get_num_fig_managers() == managers


def test_plot_summary_lays_panels_out_in_rows(tmp_path):
    image = np.zeros((16, 24, 3), np.uint8)
    row = [("render", image, "image"), ("distance", np.ones((16, 24)), "distance"),
           ("spp", np.full((16, 24), 352.0), "count")]  # one count everywhere: a scale from 0
    one_row = plot_summary(tmp_path / "one.png", row)
    two_rows = plot_summary(tmp_path / "two.png", row * 2, columns=3)
    with Image.open(one_row) as a, Image.open(two_rows) as b:
        assert b.size[0] == a.size[0] and b.size[1] > 1.8 * a.size[1] - 60


def test_plot_summary_errors(tmp_path):
    image = np.zeros((4, 4, 3), np.uint8)
    with pytest.raises(ValueError, match="at least one panel"):
        plot_summary(tmp_path / "x.png", [])
    with pytest.raises(ValueError, match=r"panel 'a': kind must be one of \('image', 'distance', 'count'\), got 'map'"):
        plot_summary(tmp_path / "x.png", [("a", image, "map")])
    with pytest.raises(ValueError, match=r"panel 'a': an image panel needs \(H, W, 3\) uint8, got \(4, 4\) float64"):
        plot_summary(tmp_path / "x.png", [("a", np.zeros((4, 4)), "image")])
    with pytest.raises(ValueError, match=r"panel 'd' must be an \(H, W\) map, got shape \(4, 4, 3\)"):
        plot_summary(tmp_path / "x.png", [("d", image, "distance")])
    with pytest.raises(ValueError, match=r"thresholds must be 0 <= imperceptible < acceptable, got \(6.0, 2.5\)"):
        plot_summary(tmp_path / "x.png", [("a", image, "image")], thresholds=(6.0, 2.5))
    with pytest.raises(ValueError, match="columns must be a positive number of panels a row, got 0"):
        plot_summary(tmp_path / "x.png", [("a", image, "image")], columns=0)
    assert not (tmp_path / "x.png").exists()


@pytest.mark.parametrize("space", ["srgb-linear", "cie-rgb", "xyz"])
def test_display_conversion_keeps_the_colour(space):
    from monitor.colour import to_srgb_linear, to_xyz

    rgb = np.random.default_rng(1).random((4, 5, 3))
    shown = to_srgb_linear(rgb, colour_space=space)
    # The same XYZ, whichever space the input was declared in.
    np.testing.assert_allclose(to_xyz(shown, white_luminance=1.0), to_xyz(rgb, colour_space=space, white_luminance=1.0),
                               rtol=1e-12, atol=1e-12)
    if space == "xyz":
        colour = pytest.importorskip("colour")
        # The standard's XYZ-to-sRGB matrix is published to 4 decimals, not as the exact inverse.
        want = rgb @ np.asarray(colour.RGB_COLOURSPACES["sRGB"].matrix_XYZ_to_RGB).T
        np.testing.assert_allclose(shown, want, atol=2e-4)
    with pytest.raises(ValueError, match="colour_space must be one of"):
        to_srgb_linear(rgb, colour_space="adobe")
