"""Declared linear RGB input spaces to CIE XYZ (paper Section V-A).

The input colour space is always declared, never guessed:

``srgb-linear``
    Linear Rec. 709 / sRGB primaries, D65 white (what Mitsuba's ``*_rgb``
    variants write). Matrix as published in IEC 61966-2-1:1999 (equal to
    colour-science's, checked by a test).
``cie-rgb``
    CIE 1931 RGB (700 / 546.1 / 435.8 nm primaries), the paper's renderer
    output: each channel is first scaled by (0.841, 1.089, 1.033) so that the
    light source R = G = B = 1 becomes D65, then converted with the paper's
    matrix (3), as printed.
``xyz``
    CIE XYZ tristimulus values (Mitsuba spectral variants can write them).

Display pictures (PNG, JPEG) hold sRGB code values: :func:`srgb_decode` turns them into
linear sRGB, :func:`srgb_encode` makes them (IEC 61966-2-1's transfer function).

Scales: inputs are linear, in arbitrary renderer units. ``white_luminance`` is
the luminance Y, in those same units, of the reference white (the paper
normalises to its light source); the output XYZ is scaled so that it has
Y = 100 (colour-science's "Scale - Reference" domain).

References
----------
Albin et al. 2002, Section V-A, equation (3).
IEC 61966-2-1:1999, Multimedia systems and equipment - Colour measurement and
management - Part 2-1: Default RGB colour space - sRGB.
"""

from __future__ import annotations

import numpy as np

from .options import COLOUR_SPACES as SPACES

#: Paper equation (3), CIE 1931 RGB -> XYZ, as printed.
MATRIX_CIE_RGB_TO_XYZ = np.array(
    [[0.49, 0.31, 0.20], [0.17697, 0.81240, 0.01063], [0.00, 0.01, 0.99]]
)
#: IEC 61966-2-1 linear sRGB -> XYZ, the published four-decimal matrix. A constant,
#: not colour-science's copy: importing colour-science warns on every run where the
#: optional SciPy is absent, and this matrix is all the metric took from it.
MATRIX_SRGB_TO_XYZ = np.array(
    [[0.4124, 0.3576, 0.1805], [0.2126, 0.7152, 0.0722], [0.0193, 0.1192, 0.9505]]
)
#: Paper Section V-A: per-channel scale turning the R = G = B = 1 source into D65.
CIE_RGB_D65_SCALE = np.array([0.841, 1.089, 1.033])


def _matrix(colour_space: str) -> np.ndarray:
    if colour_space == "srgb-linear":
        return MATRIX_SRGB_TO_XYZ.copy()
    if colour_space == "cie-rgb":
        return MATRIX_CIE_RGB_TO_XYZ * CIE_RGB_D65_SCALE[None, :]
    if colour_space == "xyz":
        return np.eye(3)
    raise ValueError(f"colour_space must be one of {', '.join(SPACES)}, got {colour_space!r}")


def check_space(colour_space: str) -> str:
    """Return ``colour_space`` if it is known, else raise a ValueError naming the choices."""
    _matrix(colour_space)
    return colour_space


def luminance(rgb, *, colour_space: str = "srgb-linear") -> np.ndarray:
    """Luminance Y of linear ``rgb`` (..., 3), in the input's own units."""
    m = _matrix(colour_space)
    return np.asarray(rgb, dtype=np.float64) @ m[1]


def to_xyz_matrix(colour_space: str = "srgb-linear", *, white_luminance: float) -> np.ndarray:
    """The 3x3 matrix taking linear ``colour_space`` RGB to XYZ with the white at Y = 100."""
    if not (np.isfinite(white_luminance) and white_luminance > 0):
        raise ValueError(
            f"white_luminance must be a finite positive luminance, got {white_luminance!r}"
        )
    return _matrix(colour_space) * (100.0 / float(white_luminance))


def to_xyz(rgb, *, colour_space: str = "srgb-linear", white_luminance: float) -> np.ndarray:
    """Convert linear ``rgb`` (..., 3) to XYZ with the reference white at Y = 100.

    Parameters
    ----------
    rgb
        Linear tristimulus values in ``colour_space``, shape (..., 3).
    colour_space
        One of :data:`SPACES`.
    white_luminance
        Luminance (input units) that maps to Y = 100; must be finite and > 0.

    Returns
    -------
    ndarray, float64, shape (..., 3), domain 100.
    """
    m = to_xyz_matrix(colour_space, white_luminance=white_luminance)
    rgb = np.asarray(rgb)
    if rgb.shape[-1:] != (3,):
        raise ValueError(f"colour input must have 3 channels in its last axis, got shape {rgb.shape}")
    return rgb.astype(np.float64, copy=False) @ m.T


def to_srgb_linear(rgb, *, colour_space: str = "srgb-linear") -> np.ndarray:
    """Linear ``rgb`` (..., 3) in ``colour_space`` as linear sRGB in the same units (for display)."""
    rgb = np.asarray(rgb, dtype=np.float64)
    if check_space(colour_space) == "srgb-linear":
        return rgb
    to_srgb = np.linalg.inv(_matrix("srgb-linear")) @ _matrix(colour_space)
    return rgb @ to_srgb.T


def srgb_encode(linear) -> np.ndarray:
    """sRGB code values in [0, 1] of linear sRGB ``linear`` in [0, 1] (IEC 61966-2-1, 1 = display white)."""
    x = np.asarray(linear, dtype=np.float64)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1.0 / 2.4) - 0.055)


def srgb_decode(encoded) -> np.ndarray:
    """Linear sRGB in [0, 1] of sRGB code values ``encoded`` in [0, 1] (IEC 61966-2-1, 1 = display white)."""
    v = np.asarray(encoded, dtype=np.float64)
    return np.where(v <= 0.04045, v / 12.92, np.power((v + 0.055) / 1.055, 2.4))
