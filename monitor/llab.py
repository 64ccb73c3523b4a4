"""LLAB colour appearance and the Delta E_L difference (paper Section IV-B).

The paper's form is Luo's original LLAB(l:c) (1996), with no BFD chromatic
adaptation (the scene light is taken as D65, Section V-A). colour-science's
``XYZ_to_LLAB`` implements Fairchild's (2013) revision, whose lightness,
opponent dimensions and hue agree with this form and whose chroma differs;
``chroma="fairchild2013"`` reproduces it exactly.

Every function is vectorised and also accepts Dr.Jit arrays (the kernels in
:mod:`monitor.kernels` call the same code per lane), so the formulas live here
once.

Scales: XYZ in domain 100 (the reference white has Y = 100); ``Y_b`` in
percent of the white's luminance; ``L`` the absolute luminance of the white in
cd/m^2 (paper: 6.83e5); hue in degrees [0, 360).

References
----------
Albin et al. 2002, Section IV-B, Table I and equation (2); Section VI-B-1 for the
smoothed F_S. Luo, Lo and Kuo, "The LLAB(l:c) colour model", Color Res. Appl.
21 (1996). Fairchild, "Color Appearance Models", 3rd ed. (2013), Ch. 13.
Project readings: docs/reading-the-paper.md, sections 4 and 5.
"""

from __future__ import annotations

import math
from types import SimpleNamespace
from typing import NamedTuple

import numpy as np

from .options import CHROMAS, LUMINANCE, SURROUNDS
from .validation import check_choice

#: Reference white D65 (X_N, Y_N, Z_N), domain 100.
XYZ_N = (95.05, 100.0, 108.88)
#: Paper Section V-A: absolute luminance of the light source, cd/m^2.
L_PAPER = LUMINANCE
EPSILON = 0.008856
#: Table I rows (F_S, F_L, F_C): dark (Yb < 1), dim (1 <= Yb < 20), average (Yb >= 20).
TABLE_I = ((4.2, 1.0, 0.95), (3.5, 1.0, 1.15), (3.0, 1.0, 1.0))
#: Where Table I's dim and average rows begin (Y_b in percent).
YB_DIM, YB_AVERAGE = 1.0, 20.0

_NP = SimpleNamespace(
    exp=np.exp, log=np.log, sqrt=np.sqrt, select=np.where, maximum=np.maximum,
    minimum=np.minimum, log1p=np.log1p,
)


def _ops(x):
    """numpy or Dr.Jit elementwise operations, by the type of ``x``."""
    if type(x).__module__.startswith("drjit"):
        import drjit as dr

        return SimpleNamespace(
            exp=dr.exp, log=dr.log, sqrt=dr.sqrt, select=dr.select, maximum=dr.maximum,
            minimum=dr.minimum, log1p=lambda v: dr.log(1 + v),
        )
    return _NP


class LLAB(NamedTuple):
    """LLAB correlates (paper Section IV-B symbols)."""

    L_L: np.ndarray  #: lightness
    A: np.ndarray  #: redness-greenness before chroma compression
    B: np.ndarray  #: yellowness-blueness before chroma compression
    C: np.ndarray  #: sqrt(A^2 + B^2)
    C_L: np.ndarray  #: colourfulness
    h_L: np.ndarray  #: hue angle, degrees in [0, 360)


def surround_factors(Y_b, *, surround: str = "smooth"):
    """F_S, F_L, F_C from the background luminance ``Y_b`` in percent (Table I).

    Table I (its "Yb/100" labels read as Yb in percent): average (Yb >= 20):
    3.0, 1.0, 1.0; dim (1 <= Yb < 20): 3.5, 1.0, 1.15; dark (Yb < 1): 4.2, 1.0,
    0.95. ``surround="smooth"`` (default, Section VI-B-1) interpolates F_S
    linearly from 4.2 at Yb = 1 to 3.0 at Yb = 20; F_L and F_C keep the table.
    """
    check_choice(surround, SURROUNDS, "surround")
    xp = _ops(Y_b)
    (dk_S, _, dk_C), (dm_S, _, dm_C), (av_S, _, av_C) = TABLE_I
    dark = Y_b < YB_DIM
    average = Y_b >= YB_AVERAGE
    F_C = xp.select(dark, dk_C, xp.select(average, av_C, dm_C))
    if surround == "table":
        F_S = xp.select(dark, dk_S, xp.select(average, av_S, dm_S))
    else:
        F_S = dk_S + (xp.minimum(xp.maximum(Y_b, YB_DIM), YB_AVERAGE) - YB_DIM) * ((av_S - dk_S) / (YB_AVERAGE - YB_DIM))
    F_L = 1.0 + 0.0 * Y_b
    return F_S, F_L, F_C


def constant_row(Y_b, *, surround: str = "smooth") -> np.ndarray:
    """The Table I row whose F_S and F_C hold at each ``Y_b`` (numpy): 0 dark, 1 dim, 2 average.

    -1 where ``surround="smooth"`` makes F_S vary with Y_b (1 <= Yb < 20). Where a
    row holds, f(X), f(Y), f(Z) and C_L do not depend on Y_b; only z does.
    """
    check_choice(surround, SURROUNDS, "surround")
    Y_b = np.asarray(Y_b)
    row = np.where(Y_b < YB_DIM, 0, np.where(Y_b >= YB_AVERAGE, 2, 1))
    return row if surround == "table" else np.where(row == 1, -1, row)


def f_coefficients(F_S):
    """Per-viewing-condition constants of :func:`f`: ``1/F_S`` and the linear segment's slope."""
    xp = _ops(F_S)
    s = 1.0 / F_S
    return s, (xp.exp(math.log(EPSILON) * s) - 16.0 / 116.0) / EPSILON


#: Where :func:`encode`'s linear-segment values begin: below ``log(EPSILON)`` (about -4.73).
ENCODED_LINEAR = -5.0


def encode(w):
    """One float per relative tristimulus value for :func:`f_encoded`: log above EPSILON, a code below.

    ``log(w)`` above EPSILON; below it ``ENCODED_LINEAR - w / EPSILON``, in
    [-6, -5], where float32 keeps ``w`` to about 2e-9 (one ulp of f). Both
    segments of f from one value: a kernel reads one array, not two.
    """
    xp = _ops(w)
    return xp.select(w > EPSILON, xp.log(xp.maximum(w, EPSILON)), ENCODED_LINEAR - w * (1.0 / EPSILON))


def f_linear_encoded(v, slope):
    """:func:`f`'s linear segment from ``v = encode(w)`` (meaningful where ``v <= ENCODED_LINEAR``)."""
    return 16.0 / 116.0 - (slope * EPSILON) * (v - ENCODED_LINEAR)


def f_encoded(v, s, slope):
    """:func:`f` from ``v = encode(w)`` and the constants of :func:`f_coefficients` (for kernels).

    Above EPSILON ``log f = s v``: a kernel needs no logarithm for the lightness there.
    """
    xp = _ops(v)
    return xp.select(v > ENCODED_LINEAR, xp.exp(v * s), f_linear_encoded(v, slope))


def f(w, F_S):
    """The LLAB compressive function f of a relative tristimulus value ``w`` (X/X_N ...).

    ``w**(1/F_S)`` above 0.008856, else the linear segment
    ``((0.008856**(1/F_S) - 16/116) / 0.008856) * w + 16/116``.
    """
    xp = _ops(w)
    s, slope = f_coefficients(F_S)
    return xp.select(w > EPSILON, xp.exp(xp.log(xp.maximum(w, 1e-30)) * s), slope * w + 16.0 / 116.0)


def lightness_exponent(Y_b, F_L):
    """``z = 1 + F_L sqrt(Yb/100)``."""
    return 1.0 + F_L * _ops(Y_b).sqrt(Y_b / 100.0)


def S_C(L):
    """S_C = 1 + 0.47 log10(L) - 0.057 log10(L)^2, L the white's luminance in cd/m^2."""
    lg = math.log10(L)
    return 1.0 + 0.47 * lg - 0.057 * lg * lg


def opponent(fX, fY, fZ, z, *, log_fY=None):
    """L_L, A, B from f(X), f(Y), f(Z) and the exponent ``z``: ``L_L = 116 f(Y)^z - 16``.

    ``log_fY``: ``log f(Y)`` where the caller has it (see :func:`f_encoded`).
    """
    xp = _ops(fY)
    lf = xp.log(fY) if log_fY is None else log_fY
    return 116.0 * xp.exp(z * lf) - 16.0, 500.0 * (fX - fY), 200.0 * (fY - fZ)


def colourfulness(C, F_C_S_C, *, L_L=None, chroma: str = "luo1996"):
    """C_L from the chroma C = sqrt(A^2 + B^2) and the product ``F_C * S_C``.

    ``luo1996`` (the paper): ``(4.907 + 0.162 C + 10.92 ln(0.638 + 0.07216 C)) F_C S_C``,
    clamped at 0 (at C = 0 it is about -0.0008 F_C S_C). ``fairchild2013``:
    ``25 ln(1 + 0.05 C) S_M S_C F_C`` with ``S_M = 0.7 + 0.02 L_L - 0.0002 L_L^2``.
    """
    xp = _ops(C)
    if chroma == "luo1996":
        return xp.maximum((4.907 + 0.162 * C + 10.92 * xp.log(0.638 + 0.07216 * C)) * F_C_S_C, 0.0)
    if chroma == "fairchild2013":
        S_M = 0.7 + 0.02 * L_L - 0.0002 * L_L * L_L
        return 25.0 * xp.log1p(0.05 * C) * S_M * F_C_S_C
    return check_choice(chroma, CHROMAS, "chroma")


def XYZ_to_LLAB(
    XYZ, Y_b, *, L: float = L_PAPER, surround: str = "smooth", chroma: str = "luo1996"
) -> LLAB:
    """LLAB correlates of ``XYZ`` (..., 3), domain 100, seen on a background ``Y_b`` (%)."""
    check_choice(chroma, CHROMAS, "chroma")
    XYZ = np.asarray(XYZ, dtype=np.float64)
    Y_b = np.asarray(Y_b, dtype=np.float64)
    F_S, F_L, F_C = surround_factors(Y_b, surround=surround)
    fX, fY, fZ = (f(XYZ[..., i] / XYZ_N[i], F_S) for i in range(3))
    L_L, A, B = opponent(fX, fY, fZ, lightness_exponent(Y_b, F_L))
    C = np.hypot(A, B)
    C_L = colourfulness(C, F_C * S_C(L), L_L=L_L, chroma=chroma)
    h_L = np.degrees(np.arctan2(B, A)) % 360.0
    return LLAB(L_L, A, B, C, C_L, h_L)


def delta_E_L(llab1: LLAB, llab2: LLAB) -> np.ndarray:
    """Equation (2): ``sqrt(dL_L^2 + dC_L^2 + dH_L^2)``, ``dH_L = 2 sqrt(C_L1 C_L2) sin(dh/2)``."""
    dL = llab2.L_L - llab1.L_L
    dC = llab2.C_L - llab1.C_L
    dH = 2.0 * np.sqrt(np.maximum(llab1.C_L * llab2.C_L, 0.0)) * np.sin(
        np.radians(llab2.h_L - llab1.h_L) / 2.0
    )
    return np.sqrt(dL * dL + dC * dC + dH * dH)


def delta_E_L_opponent(L1, A1, B1, C1, CL1, L2, A2, B2, C2, CL2):
    """Equation (2) without hue angles (for kernels): ``sqrt(dL^2 + dC^2 + dH^2)``.

    ``dC^2 + dH^2`` as :func:`chroma_hue_difference2`.
    """
    xp = _ops(L1)
    dL = L2 - L1
    return xp.sqrt(dL * dL + chroma_hue_difference2(A1, B1, C1, CL1, A2, B2, C2, CL2))


def chroma_hue_difference2(A1, B1, C1, CL1, A2, B2, C2, CL2):
    """``dC_L^2 + dH_L^2`` of equation (2), without hue angles.

    ``dH^2 = 4 C_L1 C_L2 sin^2(dh/2) = C_L1 C_L2 |u1 - u2|^2`` with ``u = (A, B) / C``
    the unit hue vectors (the chord of the hue circle: no atan2, and no
    cancellation in ``1 - cos dh`` for nearly equal hues). Where a chroma C is 0
    its hue is undefined and ``C_L`` is 0 up to the clamp, so ``dH`` is 0.
    """
    xp = _ops(C1)
    i1 = xp.select(C1 > 0.0, 1.0 / xp.maximum(C1, 1e-30), 0.0)
    i2 = xp.select(C2 > 0.0, 1.0 / xp.maximum(C2, 1e-30), 0.0)
    du = A1 * i1 - A2 * i2
    dv = B1 * i1 - B2 * i2
    chord2 = xp.select((C1 > 0.0) & (C2 > 0.0), du * du + dv * dv, 0.0)
    dC = CL2 - CL1
    return dC * dC + xp.maximum(CL1 * CL2 * chord2, 0.0)
