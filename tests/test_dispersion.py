"""Colour-dispersion maps (paper Section V-C) against plain loops, eigh and known cases."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from monitor import dispersion as D
from monitor.display import dispersion_pictures, write_dispersion

# --------------------------------------------------------------------------- plain loops


def loop_bounds(H, W, window=None, extents=None):
    """Per-pixel clipped inclusive (r0, r1, c0, c1), written out directly."""
    if extents is None:
        n = 10 if window is None else window
        before, after = n // 2, n - 1 - n // 2
        left = right = None
    else:
        left, right, top, bottom = extents
    out = {}
    for y in range(H):
        for x in range(W):
            if extents is None:
                r = (y - before, y + after)
                c = (x - before, x + after)
            else:
                r = (y - top[y], y + bottom[y])
                c = (x - left[x], x + right[x])
            out[y, x] = (max(r[0], 0), min(r[1], H - 1), max(c[0], 0), min(c[1], W - 1))
    return out


def window_pixels(img, valid, b):
    r0, r1, c0, c1 = b
    pts = img[r0 : r1 + 1, c0 : c1 + 1].reshape(-1, 3)
    return pts[valid[r0 : r1 + 1, c0 : c1 + 1].reshape(-1)]


def loop_klt(pts):
    """mean, covariance, principal axis (a.mean >= 0), eigenvalues (descending)."""
    mean = pts.mean(axis=0)
    dev = pts - mean
    cov = dev.T @ dev / len(pts)
    w, v = np.linalg.eigh(cov)
    a = v[:, -1]
    if a @ mean < 0:
        a = -a
    return mean, cov, a, np.maximum(w[::-1], 0.0)


def loop_maps(ref, test, bounds, *, epsilon=1e-4, fisher_axis="own", nmse_axis="reference"):
    H, W = ref.shape[:2]
    valid = np.isfinite(ref).all(-1) & np.isfinite(test).all(-1)
    out = {k: np.zeros((H, W)) for k in ("std1", "std2", "mu1", "sig1", "mu2", "sig2", "d", "nmse")}
    out["axis1"] = np.zeros((H, W, 3))
    out["lam1"] = np.zeros((H, W, 3))
    for (y, x), b in bounds.items():
        p1, p2 = window_pixels(ref, valid, b), window_pixels(test, valid, b)
        n = len(p1)
        m1, C1, a1, l1 = loop_klt(p1)
        m2, C2, a2, l2 = loop_klt(p2)
        out["std1"][y, x] = math.sqrt(np.mean(np.sum((p1 - m1) ** 2, axis=1)))
        out["std2"][y, x] = math.sqrt(np.mean(np.sum((p2 - m2) ** 2, axis=1)))
        out["axis1"][y, x], out["lam1"][y, x] = a1, l1
        out["mu1"][y, x], out["sig1"][y, x] = a1 @ m1, math.sqrt(l1[0])
        out["mu2"][y, x], out["sig2"][y, x] = a2 @ m2, math.sqrt(l2[0])
        # Fisher: the variance of the projected colours, computed from the projections.
        xi1 = p1 @ a1
        xi2 = p2 @ (a2 if fisher_axis == "own" else a1)
        mu1, var1, mu2, var2 = xi1.mean(), xi1.var(), xi2.mean(), xi2.var()
        if var1 <= epsilon and var2 <= epsilon:
            out["d"][y, x] = abs(mu1 - mu2)
        else:
            out["d"][y, x] = n * (mu1 - mu2) ** 2 / (var1 + var2)
        e2 = p2 @ (a1 if nmse_axis == "reference" else a2)
        out["nmse"][y, x] = 1.0 - np.sum((xi1 - e2) ** 2) / np.sum(xi1**2)
    out["fisher"] = np.zeros((H, W))
    for (y, x), (r0, r1, c0, c1) in bounds.items():
        out["fisher"][y, x] = 1.0 - out["d"][y, x] / out["d"][r0 : r1 + 1, c0 : c1 + 1].max()
    return out


def noisy_pair(H, W, seed, noise=0.05):
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:H, 0:W] / max(H, W)
    base = np.stack([0.2 + 0.5 * xx, 0.3 + 0.4 * yy, 0.5 - 0.3 * xx * yy], axis=-1)
    ref = base + noise * rng.standard_normal(base.shape)
    test = base + noise * rng.standard_normal(base.shape)
    return ref, test


def random_extents(H, W, seed):
    rng = np.random.default_rng(seed)
    return tuple(rng.integers(0, 5, size=k) for k in (W, W, H, H))


WINDOWS = [dict(window=5), dict(window=4), dict(window=10), dict(extents=random_extents(19, 23, 3))]


def bounds_for(H, W, kw):
    return loop_bounds(H, W, kw.get("window"), kw.get("extents"))


# --------------------------------------------------------------------------- against loops


@pytest.mark.parametrize("kw", WINDOWS, ids=["w5", "w4", "w10", "extents"])
def test_single_image_maps_match_loop(kw):
    ref, test = noisy_pair(19, 23, seed=1)
    expected = loop_maps(ref, test, bounds_for(19, 23, kw))
    np.testing.assert_allclose(D.local_std(ref, **kw), expected["std1"], rtol=1e-9, atol=1e-12)
    k = D.klt(ref, **kw)
    np.testing.assert_allclose(k.mu, expected["mu1"], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(k.sigma, expected["sig1"], rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(k.eigenvalues, expected["lam1"], rtol=1e-8, atol=1e-12)
    # The axis is eigh's principal eigenvector up to sign, and the sign follows a.mean >= 0.
    dots = np.einsum("...k,...k->...", k.axis, expected["axis1"])
    np.testing.assert_allclose(np.abs(dots), 1.0, atol=1e-9)
    assert np.all(dots > 0)
    np.testing.assert_allclose(np.linalg.norm(k.axis, axis=-1), 1.0, atol=1e-12)


@pytest.mark.parametrize("kw", WINDOWS, ids=["w5", "w4", "w10", "extents"])
@pytest.mark.parametrize("fisher_axis", ["own", "reference"])
@pytest.mark.parametrize("nmse_axis", ["reference", "own"])
def test_pair_maps_match_loop(kw, fisher_axis, nmse_axis):
    ref, test = noisy_pair(19, 23, seed=2)
    expected = loop_maps(ref, test, bounds_for(19, 23, kw), fisher_axis=fisher_axis, nmse_axis=nmse_axis)
    m = D.dispersion_maps(ref, test, fisher_axis=fisher_axis, nmse_axis=nmse_axis, **kw)
    np.testing.assert_allclose(m.std_ref, expected["std1"], rtol=1e-5)
    np.testing.assert_allclose(m.std_test, expected["std2"], rtol=1e-5)
    np.testing.assert_allclose(m.mu_test, expected["mu2"], rtol=1e-5)
    np.testing.assert_allclose(m.sigma_test, expected["sig2"], rtol=1e-5)
    np.testing.assert_allclose(m.d_fisher, expected["d"], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(m.fisher, expected["fisher"], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(m.nmse, expected["nmse"], rtol=1e-5, atol=1e-6)
    assert m.fisher.min() == 0.0  # the window maximum itself


def test_functional_forms_match_dispersion_maps():
    ref, test = noisy_pair(17, 21, seed=4)
    m = D.dispersion_maps(ref, test, window=6, fisher_axis="reference", nmse_axis="own")
    f = D.fisher(ref, test, window=6, axis="reference")
    e = D.nmse(ref, test, window=6, axis="own")
    np.testing.assert_allclose(f, m.fisher, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(e, m.nmse, rtol=1e-6, atol=1e-7)


def test_fisher_both_branches_match_loop():
    """A nearly flat region (variances under epsilon) beside a noisy one."""
    H, W = 20, 30
    rng = np.random.default_rng(5)
    amp = np.where(np.arange(W) < 15, 0.001, 0.2)[None, :, None]
    ref = 0.5 + 0.002 * np.arange(W)[None, :, None] + amp * rng.standard_normal((H, W, 3))
    test = 0.52 + 0.002 * np.arange(W)[None, :, None] + amp * rng.standard_normal((H, W, 3))
    b = loop_bounds(H, W, 6)
    expected = loop_maps(ref, test, b)
    m = D.dispersion_maps(ref, test, window=6)
    flat = (m.sigma_ref**2 <= 1e-4) & (m.sigma_test**2 <= 1e-4)
    assert flat.sum() > 20 and (~flat).sum() > 20
    np.testing.assert_allclose(m.d_fisher, expected["d"], rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(m.fisher, expected["fisher"], rtol=1e-5, atol=1e-6)


def test_non_finite_pixels_are_excluded_and_counted():
    ref, test = noisy_pair(18, 22, seed=6)
    ref[3, 4] = np.nan
    ref[10, 0] = np.inf
    test[3, 4, 1] = np.nan
    test[15, 20, 2] = -np.inf
    m = D.dispersion_maps(ref, test, window=5)
    assert m.invalid == 3
    expected = loop_maps(ref, test, loop_bounds(18, 22, 5))
    np.testing.assert_allclose(m.std_ref, expected["std1"], rtol=1e-5)
    np.testing.assert_allclose(m.fisher, expected["fisher"], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(m.nmse, expected["nmse"], rtol=1e-5, atol=1e-6)
    assert m.card[3, 4] == 24 and m.card[0, 0] == 9
    # Single-image functions exclude their own non-finite pixels.
    k = D.klt(ref, window=5)
    assert np.isfinite(k.axis).all() and np.isfinite(k.mu).all()


def test_window_with_no_valid_pixel_is_finite_and_documented():
    ref, test = noisy_pair(30, 30, seed=7)
    test[8:20, 8:20] = np.nan
    m = D.dispersion_maps(ref, test, window=5)
    for name in ("std_ref", "axis_ref", "mu_ref", "sigma_ref", "d_fisher", "fisher", "nmse"):
        assert np.isfinite(getattr(m, name)).all(), name
    inner = (slice(10, 18), slice(10, 18))
    assert (m.card[inner] == 0).all()
    assert (m.std_ref[inner] == 0).all() and (m.mu_ref[inner] == 0).all()
    assert (m.fisher[inner] == 1).all() and (m.nmse[inner] == 1).all()
    np.testing.assert_allclose(m.axis_ref[inner], 1 / math.sqrt(3), rtol=1e-6)
    assert m.invalid == 144


# --------------------------------------------------------------------------- known answers


def test_flat_patches():
    c1, c2 = np.array([0.2, 0.4, 0.6]), np.array([0.25, 0.4, 0.6])
    ref = np.broadcast_to(c1, (16, 20, 3)).copy()
    test = np.broadcast_to(c2, (16, 20, 3)).copy()
    m = D.dispersion_maps(ref, test)
    assert (m.std_ref == 0).all() and (m.std_test == 0).all()
    assert (m.sigma_ref == 0).all() and (m.sigma_test == 0).all()
    # No principal axis: the mean colour's direction.
    np.testing.assert_allclose(m.axis_ref, np.broadcast_to(c1 / np.linalg.norm(c1), (16, 20, 3)), rtol=1e-6)
    np.testing.assert_allclose(m.mu_ref, np.linalg.norm(c1), rtol=1e-6)
    # Both variances 0: d_Fish = |mu1 - mu2|, constant, so D_Fish = 0 everywhere.
    np.testing.assert_allclose(m.d_fisher, abs(np.linalg.norm(c1) - np.linalg.norm(c2)), rtol=1e-5)
    assert (m.fisher == 0).all()
    r = D.dispersion_maps(ref, test, fisher_axis="reference")
    np.testing.assert_allclose(r.d_fisher, abs(np.linalg.norm(c1) - c1 @ c2 / np.linalg.norm(c1)), rtol=1e-5)
    # NMSE on the reference's axis: xi1 = |c1|, xi2 = c1.c2/|c1|.
    xi1, xi2 = np.linalg.norm(c1), c1 @ c2 / np.linalg.norm(c1)
    np.testing.assert_allclose(m.nmse, 1 - (xi1 - xi2) ** 2 / xi1**2, rtol=1e-6)
    # Identical images: no difference anywhere.
    same = D.dispersion_maps(ref, ref)
    assert (same.fisher == 1).all() and (same.nmse == 1).all() and (same.d_fisher == 0).all()


@pytest.mark.parametrize("nmse_axis", ["reference", "own"])
def test_identical_noisy_images_give_nmse_one(nmse_axis):
    ref, _ = noisy_pair(24, 24, seed=8)
    m = D.dispersion_maps(ref, ref.copy(), nmse_axis=nmse_axis)
    assert (m.nmse == 1).all() and (m.fisher == 1).all()


def test_linear_ramp():
    """c(x) = b + x k: a uniform ramp of n samples has variance (n^2 - 1)/12 per unit step."""
    H, W = 8, 24
    k, b = np.array([0.01, 0.02, 0.03]), np.array([0.1, 0.1, 0.1])
    img = b + np.arange(W)[None, :, None] * k + np.zeros((H, 1, 1))
    kn = np.linalg.norm(k)
    for n, offsets in ((5, (-2, 2)), (4, (-2, 1))):
        std = D.local_std(img, window=n)
        kl = D.klt(img, window=n)
        for x in range(W):
            lo, hi = max(x + offsets[0], 0), min(x + offsets[1], W - 1)
            m = hi - lo + 1
            expect_std = kn * math.sqrt((m * m - 1) / 12)
            np.testing.assert_allclose(std[:, x], expect_std, rtol=1e-9)
            np.testing.assert_allclose(kl.sigma[:, x], expect_std, rtol=1e-9)
            mean = b + 0.5 * (lo + hi) * k
            np.testing.assert_allclose(kl.mu[:, x], mean @ k / kn, rtol=1e-9)
        np.testing.assert_allclose(kl.axis, np.broadcast_to(k / kn, (H, W, 3)), atol=1e-9)
        # Rank one: the other eigenvalues are 0.
        np.testing.assert_allclose(kl.eigenvalues[..., 1:], 0.0, atol=1e-15)


def test_two_patches_known_means_and_variances():
    """Windows equal to two patches (per-pixel extents): flat in A, +-s / +-t along u in B."""
    H, W, half = 16, 16, 8
    x, y = np.arange(W), np.arange(H)
    extents = (
        np.where(x < half, x, x - half),
        np.where(x < half, half - 1 - x, W - 1 - x),
        y,
        H - 1 - y,
    )
    cA, cA2 = np.array([0.3, 0.2, 0.1]), np.array([0.32, 0.2, 0.1])
    cB, u = np.array([0.5, 0.4, 0.6]), np.array([2.0, 1.0, 2.0]) / 3.0
    s, t, delta = 0.05, 0.03, 0.02
    checker = np.where((y[:, None] + x[None, :]) % 2 == 0, 1.0, -1.0)[..., None]
    ref = np.where(x[None, :, None] < half, cA, cB + s * checker * u)
    test = np.where(x[None, :, None] < half, cA2, cB + delta * u + t * checker * u)
    m = D.dispersion_maps(ref, test, extents=extents)
    card = half * H
    assert (m.card == card).all()
    A, B = (slice(None), slice(0, half)), (slice(None), slice(half, W))
    # Patch A: both flat -> |mu1 - mu2| on each image's own (mean-direction) axis.
    np.testing.assert_allclose(m.d_fisher[A], abs(np.linalg.norm(cA) - np.linalg.norm(cA2)), rtol=1e-5)
    # Patch B: axis u, mu1 = u.cB, mu2 = u.cB + delta, variances s^2, t^2.
    np.testing.assert_allclose(m.axis_ref[B], np.broadcast_to(u, (H, half, 3)), atol=1e-6)
    np.testing.assert_allclose(m.sigma_ref[B], s, rtol=1e-5)
    np.testing.assert_allclose(m.sigma_test[B], t, rtol=1e-5)
    np.testing.assert_allclose(m.d_fisher[B], card * delta**2 / (s**2 + t**2), rtol=1e-5)
    assert (m.fisher == 0).all()  # every window holds only its own patch's d
    # NMSE: xi1 - xi2 = -delta +- (s - t); sum xi1^2 = N ((u.cB)^2 + s^2).
    nmse_B = 1 - (delta**2 + (s - t) ** 2) / ((u @ cB) ** 2 + s**2)
    np.testing.assert_allclose(m.nmse[B], nmse_B, rtol=1e-5)
    nA = np.linalg.norm(cA)
    np.testing.assert_allclose(m.nmse[A], 1 - (nA - cA @ cA2 / nA) ** 2 / nA**2, rtol=1e-5)
    own = D.dispersion_maps(ref, test, extents=extents, nmse_axis="own")
    np.testing.assert_allclose(own.nmse[B], nmse_B, rtol=1e-5)
    np.testing.assert_allclose(own.nmse[A], 1 - (nA - np.linalg.norm(cA2)) ** 2 / nA**2, rtol=1e-5)


def test_black_windows_and_zero_nmse_denominator():
    ref = np.zeros((12, 12, 3))
    test = np.zeros((12, 12, 3))
    test[0, 0] = 0.5
    m = D.dispersion_maps(ref, test, window=3)
    np.testing.assert_allclose(m.axis_ref, 1 / math.sqrt(3), rtol=1e-6)
    assert (m.mu_ref == 0).all() and (m.sigma_ref == 0).all()
    # sum xi1^2 = 0: NMSE 1 where the test is black too, 0 where it is not.
    touched = np.zeros((12, 12), bool)
    touched[:2, :2] = True
    assert (m.nmse[touched] == 0).all() and (m.nmse[~touched] == 1).all()


def test_border_windows_are_clipped():
    img = np.zeros((10, 10, 3))
    img[0, 0] = 1.0  # a single bright corner pixel
    k = D.klt(img, window=4)  # offsets -2..+1: it is in windows of centres 0..2
    seen = np.zeros((10, 10), bool)
    seen[:3, :3] = True
    assert (k.sigma[seen] > 0).all() and (k.sigma[~seen] == 0).all()
    # Centre (0, 0): rows and columns 0..1, 4 pixels, one of them (1, 1, 1).
    np.testing.assert_allclose(D.local_std(img, window=4)[0, 0], math.sqrt(3 * (1 / 4) * (3 / 4)))
    np.testing.assert_allclose(k.eigenvalues[0, 0, 0], 3 * 3 / 16)


# --------------------------------------------------------------------------- colour spaces


def test_working_spaces_against_colour_science():
    import colour

    ref, _ = noisy_pair(12, 14, seed=9)
    ref = np.abs(ref) * 2.0  # white luminance 2 below
    xyz = colour.RGB_to_XYZ(ref / 2.0, "sRGB", apply_cctf_decoding=False)
    lab = colour.XYZ_to_Lab(xyz)
    b = loop_bounds(12, 14, 5)
    valid = np.ones((12, 14), bool)
    for space, conv in (("xyz", xyz), ("lab", lab), ("rgb", ref / 2.0)):
        expect = np.zeros((12, 14))
        for (y, x), bx in b.items():
            expect[y, x] = loop_klt(window_pixels(conv, valid, bx))[3][0]
        k = D.klt(ref, window=5, space=space, white_luminance=2.0)
        np.testing.assert_allclose(k.sigma**2, expect, rtol=1e-6)
    scaled = D.local_std(ref, window=5, white_luminance=2.0)
    np.testing.assert_allclose(D.local_std(ref, window=5), 2.0 * scaled)


# --------------------------------------------------------------------------- results, display


def test_result_object():
    ref, test = noisy_pair(16, 16, seed=10)
    m = D.dispersion_maps(ref, test, extents=random_extents(16, 16, 1))
    json.dumps(m.params)
    json.dumps(m.to_dict())
    assert m.params["extents"]["left"] == list(random_extents(16, 16, 1)[0])
    assert m.params["window"] is None and m.params["space"] == "rgb" and m.params["epsilon"] == 1e-4
    assert D.dispersion_maps(ref, test).params["window_offsets"] == [-5, 4]
    assert m.seconds > 0 and m.fisher.dtype == np.float32 and m.axis_ref.shape == (16, 16, 3)
    with pytest.raises(AttributeError):
        m.invalid = 3


def test_pictures():
    ref, test = noisy_pair(16, 18, seed=11)
    m = D.dispersion_maps(ref, test, window=4)
    pics = dispersion_pictures(m, gamma=1.0)
    assert set(pics) == {"std_ref", "std_test", "axis_ref", "axis_test", "fisher", "nmse"}
    for name, p in pics.items():
        assert p.dtype == np.uint8 and p.shape[:2] == (16, 18), name
    var = m.std_ref.astype(np.float64) ** 2
    expect = np.round((var - var.min()) / (var.max() - var.min()) * 255)
    np.testing.assert_array_equal(pics["std_ref"], expect)
    g = dispersion_pictures(m)["std_ref"]  # default gamma 2.2 brightens low variances
    assert g.min() == 0 and g.max() == 255 and g.mean() > pics["std_ref"].mean()
    np.testing.assert_array_equal(pics["fisher"], np.round(np.clip(m.fisher, 0, 1) * 255))
    np.testing.assert_array_equal(pics["nmse"], np.round(np.clip(m.nmse, 0, 1) * 255))
    red = D.dispersion_maps(np.broadcast_to([0.5, 0, 0], (8, 8, 3)), np.full((8, 8, 3), 0.2))
    rp = dispersion_pictures(red)
    assert (rp["axis_ref"] == [255, 0, 0]).all() and (rp["axis_test"] == 255).all()
    assert (rp["std_ref"] == 0).all()  # a constant map is black
    with pytest.raises(ValueError, match="gamma must be a finite number > 0, got 0"):
        dispersion_pictures(m, gamma=0)


def test_write_dispersion(tmp_path):
    from PIL import Image

    from monitor.io import read_exr

    ref, test = noisy_pair(12, 10, seed=12)
    m = D.dispersion_maps(ref, test, window=3)
    paths = write_dispersion(m, tmp_path / "out")
    exr = read_exr(paths["exr"], layer="axis_ref")
    np.testing.assert_array_equal(exr.rgb, m.axis_ref)
    for name in ("std_ref", "std_test", "fisher", "nmse", "d_fisher", "mu_ref", "sigma_test"):
        np.testing.assert_array_equal(exr.channels[name], getattr(m, name))
    np.testing.assert_array_equal(exr.channels["card"], m.card)
    assert json.loads(exr.attributes["monitor.dispersion"])["window"] == 3
    for name, picture in dispersion_pictures(m).items():
        np.testing.assert_array_equal(np.asarray(Image.open(paths[name])), picture)
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == sorted(p.name for p in paths.values())


# --------------------------------------------------------------------------- bad input


Z6, Z8 = np.zeros(6, int), np.zeros(8, int)
BAD = [
    (lambda a: D.dispersion_maps(a, a[:, :5]),
     r"reference and test must have the same shape, got \(8, 6, 3\) and \(8, 5, 3\)"),
    (lambda a: D.local_std(a[..., :2]), r"image must be an \(H, W, 3\) colour image, got shape \(8, 6, 2\)"),
    (lambda a: D.fisher(a[..., 0], a), r"reference must be an \(H, W, 3\) colour image, got shape \(8, 6\)"),
    (lambda a: D.klt(np.zeros((0, 4, 3))), r"image must have at least one pixel"),
    (lambda a: D.klt(a.astype(complex)), r"image must hold real numbers, got dtype complex128"),
    (lambda a: D.local_std(a, window=0), r"window must be an integer >= 1 \(pixels\), got 0"),
    (lambda a: D.local_std(a, window=2.5), r"window must be an integer >= 1 \(pixels\), got 2.5"),
    (lambda a: D.local_std(a, window=3, extents=random_extents(8, 6, 0)), r"give window or extents, not both"),
    (lambda a: D.local_std(a, extents=random_extents(6, 8, 0)),
     r"extents left must have shape \(6,\) \(W\), got \(8,\)"),
    (lambda a: D.local_std(a, extents=(Z6, Z6, Z8 - 1, Z8)), r"extents top must be >= 0, got minimum -1"),
    (lambda a: D.local_std(a, extents=(Z6 * 1.0, Z6, Z8, Z8)), r"extents left must hold integers, got dtype float64"),
    (lambda a: D.local_std(a, extents=(1, 2)), r"extents must be a tuple \(left, right, top, bottom\)"),
    (lambda a: D.local_std(a, space="hsv"), r"space must be one of rgb, xyz, lab, got 'hsv'"),
    (lambda a: D.local_std(a, space="xyz"), r"space='xyz' needs white_luminance"),
    (lambda a: D.local_std(a, colour_space="adobe"),
     r"colour_space must be one of srgb-linear, cie-rgb, xyz, got 'adobe'"),
    (lambda a: D.local_std(a, white_luminance=-1.0), r"white_luminance must be a finite positive luminance, got -1.0"),
    (lambda a: D.fisher(a, a, epsilon=-1e-4), r"epsilon must be a finite variance >= 0, got -0.0001"),
    (lambda a: D.fisher(a, a, axis="test"), r"axis must be one of own, reference, got 'test'"),
    (lambda a: D.nmse(a, a, axis="test"), r"axis must be one of own, reference, got 'test'"),
    (lambda a: D.dispersion_maps(a, a, nmse_axis="both"), r"nmse_axis must be one of own, reference, got 'both'"),
    (lambda a: D.dispersion_maps(a, a, fisher_axis=None), r"fisher_axis must be one of own, reference, got None"),
]


@pytest.mark.parametrize("call, match", BAD)
def test_bad_input(call, match):
    a = np.random.default_rng(0).random((8, 6, 3))
    with pytest.raises(ValueError, match=match):
        call(a)


# --------------------------------------------------------------------------- the KLT eigen-solve


def test_klt_eigen_solve_matches_eigh():
    """klt's 3x3 eigen-solve, on random and on ill-conditioned window covariances.

    Block k of a one-row image holds six colours ``0.5 + L_k z`` with z = +-sqrt(3) e_j,
    whose covariance is ``L_k L_k'``; the extents make pixel 6k's window that block.
    """
    rng = np.random.default_rng(13)
    X = rng.standard_normal((400, 3, 5))
    C = X @ X.transpose(0, 2, 1) * (0.5 + rng.random((400, 1, 1))) * 1e-3
    R, _ = np.linalg.qr(rng.standard_normal((3, 3)))
    hard = [
        np.eye(3), np.diag([2.0, 2.0, 1.0]), np.diag([2.0, 1.0, 1.0]), np.diag([1.0, 1 - 1e-9, 0.5]),
        np.diag([1.0, 1 - 1e-3, 0.5]), np.diag([1.0, 0.0, 0.0]), np.diag([1.0, 1.0, 0.0]),
        np.outer([1.0, 2.0, 3.0], [1.0, 2.0, 3.0]) / 14,
    ]
    C = np.concatenate([C, np.array([R @ h @ R.T for h in hard]) * 1e-3])
    w, V = np.linalg.eigh(C)
    L = V * np.sqrt(np.maximum(w, 0.0))[:, None, :]  # L L' = C
    z = np.concatenate([np.eye(3), -np.eye(3)]) * math.sqrt(3.0)  # mean 0, covariance I
    img = (0.5 + np.einsum("kij,nj->kni", L, z)).reshape(1, -1, 3)
    width = img.shape[1]
    starts = np.arange(0, width, 6)
    ext = (np.zeros(width, np.int64), np.minimum(5, width - 1 - np.arange(width)),
           np.zeros(1, np.int64), np.zeros(1, np.int64))
    k = D.klt(img, extents=ext)
    lam, v = k.eigenvalues[0, starts], k.axis[0, starts]
    scale = w[:, -1:]
    np.testing.assert_allclose(lam / scale, w[:, ::-1] / scale, atol=1e-9)
    rayleigh = np.einsum("ij,ijk,ik->i", v, C, v)
    np.testing.assert_allclose(rayleigh / scale[:, 0], w[:, -1] / scale[:, 0], atol=1e-9)
    # Where the top eigenvalue is simple the axis is eigh's up to sign.
    simple = (w[:, 2] - w[:, 1]) > 1e-6 * w[:, 2]
    assert simple.sum() > 400
    np.testing.assert_allclose(np.abs(np.einsum("ij,ij->i", v, V[:, :, 2]))[simple], 1.0, atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(v, axis=-1), 1.0, atol=1e-12)


def test_isotropic_window_matches_loop():
    """Colours +-s along three orthonormal axes: the covariance is s^2/3 I (no unique axis)."""
    R, _ = np.linalg.qr(np.random.default_rng(14).standard_normal((3, 3)))
    steps = np.concatenate([R, -R]) * 0.1  # six colours around the mean
    img = 0.5 + steps[np.arange(36) % 6].reshape(6, 6, 3)
    ext = (np.arange(6), 5 - np.arange(6), np.arange(6), 5 - np.arange(6))  # whole image
    k = D.klt(img, extents=ext)
    np.testing.assert_allclose(k.eigenvalues, 0.01 / 3, rtol=1e-9)
    np.testing.assert_allclose(k.sigma, 0.1 / math.sqrt(3), rtol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(k.axis, axis=-1), 1.0)
    np.testing.assert_allclose(k.mu, k.axis @ np.full(3, 0.5), rtol=1e-9)
    assert (k.mu >= 0).all()


def test_focus_extents_from_the_visual_field():
    """The focus extents of monitor.field give the same clipped windows as its own window()."""
    from monitor.field import VisualField

    vf = VisualField.from_ppd(24, 16, ppd=3.0)
    ref, test = noisy_pair(16, 24, seed=15)
    m = D.dispersion_maps(ref, test, extents=(*vf.focus_x, *vf.focus_y))
    for y in range(16):
        for x in range(24):
            y0, y1, x0, x1 = vf.window(y, x)
            assert m.card[y, x] == (y1 - y0 + 1) * (x1 - x0 + 1)
            pts = ref[y0 : y1 + 1, x0 : x1 + 1].reshape(-1, 3)
            np.testing.assert_allclose(m.std_ref[y, x], math.sqrt(pts.var(axis=0).sum()), rtol=1e-5)
