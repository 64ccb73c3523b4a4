"""Equation (1) against direct ray angles; weights; ppd form."""

import numpy as np
import pytest

import reference_impl as R
from monitor.field import VisualField, extents, vertical_fov



@pytest.mark.parametrize("n,fov", [(512, 39.3077), (97, 60.0), (1920, 90.0), (33, 10.0)])
@pytest.mark.parametrize("alpha", [2.0, 20.0])
def test_equation_1_matches_ray_angles(n, fov, alpha):
    before, after = extents(n, fov, alpha)
    rb, ra = R.extent_pair(n, fov, alpha)
    np.testing.assert_array_equal(before, rb)
    np.testing.assert_array_equal(after, ra)


def test_extents_symmetric_and_grow_off_axis():
    b, a = extents(512, 39.3077, 20.0)
    np.testing.assert_array_equal(b, a[::-1])
    assert b[0] > b[256]  # more pixels per degree towards the border of a flat screen


def test_vertical_fov_from_aspect():
    assert vertical_fov(40.0, 100, 100) == pytest.approx(40.0)
    assert vertical_fov(40.0, 200, 100) == pytest.approx(np.degrees(2 * np.arctan(np.tan(np.radians(20)) / 2)))


def test_pyramid_weight():
    assert R.pyramid_weight(0, 0, 5, 5) == 1.0
    assert R.pyramid_weight(5, 0, 5, 5) == 0.0
    assert R.pyramid_weight(2, 1, 4, 4) == pytest.approx(0.5)


def test_ppd_form():
    f = VisualField.from_ppd(64, 48, ppd=10.0)
    assert (f.focus_x[0] == 10).all() and (f.background_y[1] == 100).all()
    assert f.window(0, 0, background=True) == (0, 47, 0, 63)
    with pytest.raises(ValueError, match="ppd must be a finite positive"):
        VisualField.from_ppd(8, 8, ppd=0.0)


def test_bad_fov():
    with pytest.raises(ValueError, match="field of view must lie in"):
        extents(10, 180.0, 2.0)
