"""LLAB against colour-science (Fairchild 2013 implementation of Luo 1996)."""

import colour
import numpy as np
import pytest

from monitor import llab

WHITE = np.array([95.05, 100.0, 108.88])


def _colour_spec(XYZ, Y_b, L, F_S, F_L, F_C):
    return colour.XYZ_to_LLAB(XYZ, WHITE, Y_b, L, colour.appearance.InductionFactors_LLAB(1, F_S, F_L, F_C))


@pytest.fixture
def samples():
    rng = np.random.default_rng(3)
    XYZ = np.concatenate([rng.random((200, 3)) * [95, 100, 109], rng.random((20, 3)) * 0.5])
    Y_b = np.concatenate([rng.random(200) * 60, rng.random(20) * 2])
    return XYZ, Y_b


@pytest.mark.parametrize("surround", ["smooth", "table"])
def test_lightness_opponents_and_hue_match_colour_science(samples, surround):
    XYZ, Y_b = samples
    ours = llab.XYZ_to_LLAB(XYZ, Y_b, L=318.31, surround=surround)
    F_S, F_L, F_C = llab.surround_factors(Y_b, surround=surround)
    for i in range(len(Y_b)):
        ref = _colour_spec(XYZ[i], Y_b[i], 318.31, F_S[i], F_L[i], F_C[i])
        L_L, a, b = colour.appearance.llab.opponent_colour_dimensions(XYZ[i], Y_b[i], F_S[i], F_L[i])
        np.testing.assert_allclose(ours.L_L[i], ref.J, rtol=1e-6)
        np.testing.assert_allclose(ours.L_L[i], L_L, rtol=1e-6)
        np.testing.assert_allclose([ours.A[i], ours.B[i]], [a, b], rtol=1e-6, atol=1e-9)
        np.testing.assert_allclose(ours.h_L[i], ref.h, rtol=1e-6, atol=1e-9)


def test_fairchild2013_matches_colour_science_fully(samples):
    XYZ, Y_b = samples
    ours = llab.XYZ_to_LLAB(XYZ, Y_b, L=1000.0, chroma="fairchild2013")
    F_S, F_L, F_C = llab.surround_factors(Y_b)
    ref = [_colour_spec(XYZ[i], Y_b[i], 1000.0, F_S[i], F_L[i], F_C[i]) for i in range(len(Y_b))]
    np.testing.assert_allclose(ours.C_L, [r.M for r in ref], rtol=1e-6, atol=1e-9)
    # The whole difference from colour-science's correlates.
    half = len(Y_b) // 2
    mine = llab.delta_E_L(llab.LLAB(*(v[:half] for v in ours)), llab.LLAB(*(v[half:2 * half] for v in ours)))
    J = np.array([r.J for r in ref]); M = np.array([r.M for r in ref]); h = np.array([r.h for r in ref])
    dH = 2 * np.sqrt(M[:half] * M[half:2 * half]) * np.sin(np.radians(h[half:2 * half] - h[:half]) / 2)
    theirs = np.sqrt((J[half:2 * half] - J[:half]) ** 2 + (M[half:2 * half] - M[:half]) ** 2 + dH**2)
    np.testing.assert_allclose(mine, theirs, rtol=1e-6)


def test_luo1996_chroma_formula_and_clamp():
    C = np.array([0.0, 1.0, 10.0, 50.0])
    expected = np.maximum((4.907 + 0.162 * C + 10.92 * np.log(0.638 + 0.07216 * C)) * 1.15 * 2.0, 0)
    np.testing.assert_allclose(llab.colourfulness(C, 1.15 * 2.0), expected)
    assert llab.colourfulness(np.array([0.0]), 1.0)[0] == 0.0


def test_surround_factors_table_and_smooth():
    Y_b = np.array([0.5, 1.0, 10.5, 19.99, 20.0, 80.0])
    F_S, F_L, F_C = llab.surround_factors(Y_b, surround="table")
    np.testing.assert_array_equal(F_S, [4.2, 3.5, 3.5, 3.5, 3.0, 3.0])
    np.testing.assert_array_equal(F_C, [0.95, 1.15, 1.15, 1.15, 1.0, 1.0])
    np.testing.assert_array_equal(F_L, 1.0)
    F_S, _, _ = llab.surround_factors(Y_b)
    np.testing.assert_allclose(F_S, [4.2, 4.2, 3.6, 3.0 + 1.2 * 0.01 / 19, 3.0, 3.0])


def test_opponent_delta_e_equals_hue_angle_form(samples):
    XYZ, Y_b = samples
    a = llab.XYZ_to_LLAB(XYZ[:100], Y_b[:100])
    b = llab.XYZ_to_LLAB(XYZ[100:200], Y_b[100:200])
    fast = llab.delta_E_L_opponent(a.L_L, a.A, a.B, a.C, a.C_L, b.L_L, b.A, b.B, b.C, b.C_L)
    np.testing.assert_allclose(fast, llab.delta_E_L(a, b), rtol=1e-9, atol=1e-9)


def test_f_linear_segment_is_continuous():
    for F_S in (3.0, 3.5, 4.2):
        lo = llab.f(np.array([0.008856 * (1 - 1e-9)]), F_S)
        hi = llab.f(np.array([0.008856 * (1 + 1e-9)]), F_S)
        np.testing.assert_allclose(lo, hi, rtol=1e-6)


def test_bad_choices_raise():
    with pytest.raises(ValueError, match="chroma must be one of"):
        llab.XYZ_to_LLAB(np.ones(3), 20.0, chroma="ciecam")
    with pytest.raises(ValueError, match="surround must be one of"):
        llab.surround_factors(np.ones(1), surround="bright")


@pytest.mark.parametrize("F_S", [3.0, 3.5, 3.77, 4.2])
def test_encoded_f_matches_f_in_float32(F_S):
    # The kernels read one float32 per value (log above EPSILON, a code in [-6, -5] below).
    e = llab.EPSILON
    w = np.array([0.0, 1e-9, 1e-6, 1e-4, 0.5 * e, e * (1 - 1e-6), e, e * (1 + 1e-6), 0.01, 0.5, 1.0, 3.0])
    v = llab.encode(w.astype(np.float32))
    assert v.dtype == np.float32
    assert np.all((v > llab.ENCODED_LINEAR) == (w.astype(np.float32) > e))
    assert np.all(v[w <= e] >= llab.ENCODED_LINEAR - 1.0)
    s, slope = llab.f_coefficients(np.float32(F_S))
    np.testing.assert_allclose(llab.f_encoded(v, s, slope), llab.f(w, F_S), rtol=2e-6)
