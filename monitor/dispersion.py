"""Colour-dispersion maps (paper Section V-C): local standard deviation, KLT, Fisher, NMSE.

The paper's second family of maps looks inside surfaces: for every pixel p a window
f(p) around it is summarised by its colour statistics, and two images are compared
through those statistics.

Windows
-------
``window=n`` (default :data:`DEFAULT_WINDOW` = 10, the paper's figures) is an n x n
square holding the offsets ``-(n // 2) .. n - 1 - n // 2`` on both axes: odd n is
centred (5: -2..+2), even n has one more pixel before the centre than after it
(10: -5..+4, 4: -2..+1). ``extents=(left, right, top, bottom)`` gives per-pixel
windows instead (the focus extents of :mod:`monitor.field`): int arrays, left/right
of length W and top/bottom of length H; the window of pixel (y, x) is rows
``y - top[y] .. y + bottom[y]`` and columns ``x - left[x] .. x + right[x]``. Windows
are clipped at the border, and Card f(p) is the number of valid pixels in the clipped
window.

Working colour space (``space``, the paper does not state one)
-------------------------------------------------------------
``"rgb"`` (default)
    The input's own linear components, divided by ``white_luminance`` when it is given
    (the reference white then has luminance 1). The default because the paper's
    figures show the principal axis as an RGB colour (Section VI-B-1) and because its
    epsilon = 1e-4 on a variance only means something on a unit colour scale
    (a standard deviation of 1 % of white).
``"xyz"``
    CIE XYZ from :func:`monitor.colour.to_xyz`, divided by 100 so the white has Y = 1
    (the same scale as ``"rgb"``; needs ``white_luminance``).
``"lab"``
    CIE 1976 L*a*b* (colour-science ``XYZ_to_Lab``, D65 white of the 2 degree
    observer) of that XYZ; L* in [0, 100], so epsilon is in squared Delta E units.

``epsilon`` and every variance are in squared working-space units.

Definitions, per window (Card n, colours c in the working space)
----------------------------------------------------------------
- ``sigma_f = sqrt(mean ||c - mu_f||^2)`` = sqrt(trace of the covariance C).
- KLT: the principal axis a is the eigenvector of C with the largest eigenvalue
  lambda; the colours projected on it, xi = a.c, have mean ``mu = a.mu_f`` and
  standard deviation ``sigma = sqrt(lambda)``. Sign convention: ``a.mu_f >= 0`` (so
  mu >= 0: the axis points along the window's mean colour); where ``a.mu_f`` is zero
  (to 1e-12 of ``|mu_f|``) the largest-magnitude component of a is made positive.
- Fisher: ``d = |mu1 - mu2|`` if both variances are <= epsilon, else
  ``d = n |mu1 - mu2|^2 / (var1 + var2)``; ``D_Fish(p) = 1 - d(p) / max_{q in f(p)} d(q)``
  (1 where that maximum is 0). ``fisher_axis="own"`` (default, the paper's words: each
  image's own most significant feature) uses mu2, var2 of the test on its own axis;
  ``"reference"`` projects the test on the reference's axis (mu2 = a1.mu_f2,
  var2 = a1' C2 a1).
- NMSE: ``1 - sum_f |xi1 - xi2|^2 / sum_f xi1^2``, xi = a.c (coordinates along the
  axis through the colour-space origin, as NMSE [47] compares signals, not their
  deviations). ``nmse_axis="reference"`` (default) projects both images on the
  reference's axis a1, so xi1 - xi2 = a1.(c1 - c2) is the difference of the same
  feature; ``"own"`` projects each image on its own axis. NMSE is not clipped: it is
  negative where the error energy exceeds the reference's.

Edge cases (all results finite)
-------------------------------
- Non-finite pixels (NaN/Inf in any channel, in either image for the pair functions)
  are excluded from every window and from Card; :class:`DispersionMaps` reports their
  number. A window with no valid pixel has std 0, mu 0, sigma 0, axis (1,1,1)/sqrt(3),
  d_Fish 0, NMSE 1 (nothing to measure).
- A window holding a single colour has no principal axis: its axis is the direction of
  its mean colour (``mu_f / |mu_f|``, or (1,1,1)/sqrt(3) for black) and sigma = 0,
  std = 0. "Single colour" means a variance at or below the rounding floor of the
  window sums, about ``16 eps (W + H w) g / n`` (w the window's width, g the image's
  largest squared colour deviation from its mean); variances under it are set to 0.
- Fisher with both variances 0 takes the paper's ``|mu1 - mu2|`` branch.
- NMSE where ``sum xi1^2`` is 0 (to the same floor): 1 if ``sum |xi1 - xi2|^2`` is 0
  too (identical), else 0, the value at which the error energy equals the reference's
  and the picture turns black.

Implementation: the window sums of c_k and c_k c_l (and c1 - c2 or c1 c2' for a pair)
come from prefix sums in float64, taken along rows then columns: because the window's
row bounds depend only on y and its column bounds only on x, this is the summed-area
table factored into two 1-D passes (the same rectangle sums, each O(1), with prefix
totals of one row or one window-wide column instead of the whole image, so less
cancellation). Colours are first shifted by the reference's mean. The principal axis
comes from a closed-form 3x3 symmetric eigen-solve, with ``np.linalg.eigh`` for the
few ill-conditioned windows (see ``_eig3``); the window maximum of d_Fish from a sparse
table (doubling), separable by rows then columns.

References
----------
Albin, S., Rougeron, G., Peroche, B., Tremeau, A. (2002). Quality Image Metrics for
Synthetic Images Based on Perceptual Color Differences. IEEE TIP 11(9), Section V-C
(definitions) and Section VI-B-1 (Figures 9 and 10). Project readings:
docs/reading-the-paper.md, section 11. Smith, O. K. (1961). Eigenvalues of a
symmetric 3 x 3 matrix. Commun. ACM 4(4), 168.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from .colour import to_xyz
from .options import COLOUR_SPACES, DISPERSION_WINDOW
from .validation import check_choice

__all__ = [
    "DEFAULT_WINDOW",
    "EPSILON",
    "SPACES",
    "AXES",
    "KLT",
    "DispersionMaps",
    "local_std",
    "klt",
    "fisher",
    "nmse",
    "dispersion_maps",
]

#: The paper's window (Figures 9 and 10): 10 x 10 pixels.
DEFAULT_WINDOW = DISPERSION_WINDOW
#: The paper's epsilon for the Fisher distance (Fig. 10).
EPSILON = 1e-4
#: Working colour spaces.
SPACES = ("rgb", "xyz", "lab")
#: Which principal axis a pair measure projects the test image on.
AXES = ("own", "reference")

_GREY_AXIS = np.full(3, 1.0 / math.sqrt(3.0))
# Upper-triangle index pairs (k, l) of the six distinct products c_k c_l.
_IU = (np.array([0, 0, 0, 1, 1, 2]), np.array([0, 1, 2, 1, 2, 2]))
_SYM = np.array([[0, 1, 2], [1, 3, 4], [2, 4, 5]])  # 3x3 position -> index into _IU


# --------------------------------------------------------------------------- checks


def _check_image(image, name: str) -> np.ndarray:
    a = np.asarray(image)
    if a.ndim != 3 or a.shape[2] != 3:
        raise ValueError(f"{name} must be an (H, W, 3) colour image, got shape {a.shape}")
    if a.shape[0] == 0 or a.shape[1] == 0:
        raise ValueError(f"{name} must have at least one pixel, got shape {a.shape}")
    if a.dtype == np.bool_ or not (
        np.issubdtype(a.dtype, np.integer) or np.issubdtype(a.dtype, np.floating)
    ):
        raise ValueError(f"{name} must hold real numbers, got dtype {a.dtype}")
    return a.astype(np.float64)  # a copy: it is edited in place below


def _check_pair(reference, test) -> tuple[np.ndarray, np.ndarray]:
    r = _check_image(reference, "reference")
    t = _check_image(test, "test")
    if r.shape != t.shape:
        raise ValueError(f"reference and test must have the same shape, got {r.shape} and {t.shape}")
    return r, t


def _check_epsilon(epsilon) -> float:
    if isinstance(epsilon, bool) or not isinstance(epsilon, (int, float, np.number)) or not (
        math.isfinite(epsilon) and epsilon >= 0
    ):
        raise ValueError(f"epsilon must be a finite variance >= 0, got {epsilon!r}")
    return float(epsilon)


def _check_white(white_luminance) -> float | None:
    if white_luminance is None:
        return None
    w = white_luminance
    if isinstance(w, bool) or not isinstance(w, (int, float, np.number)) or not (
        math.isfinite(w) and w > 0
    ):
        raise ValueError(f"white_luminance must be a finite positive luminance, got {w!r}")
    return float(w)


# --------------------------------------------------------------------------- windows


class _Window:
    """Clipped inclusive bounds r0[y]..r1[y], c0[x]..c1[x] of every pixel's window."""

    def __init__(self, r0, r1, c0, c1, params: dict):
        self.r0, self.r1, self.c0, self.c1 = r0, r1, c0, c1
        self.params = params

    @classmethod
    def make(cls, shape, window, extents) -> "_Window":
        H, W = shape
        if extents is not None:
            if window is not None:
                raise ValueError("give window or extents, not both")
            left, right, top, bottom = _check_extents(extents, H, W)
            y, x = np.arange(H), np.arange(W)
            bounds = (y - top, y + bottom, x - left, x + right)
            names = ("left", "right", "top", "bottom")
            params = {
                "window": None,
                "extents": {k: v.tolist() for k, v in zip(names, (left, right, top, bottom))},
            }
        else:
            n = DEFAULT_WINDOW if window is None else window
            if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
                raise ValueError(f"window must be an integer >= 1 (pixels), got {window!r}")
            n = int(n)
            lo, hi = n // 2, n - 1 - n // 2
            y, x = np.arange(H), np.arange(W)
            bounds = (y - lo, y + hi, x - lo, x + hi)
            params = {"window": n, "window_offsets": [-lo, hi], "extents": None}
        r0, r1, c0, c1 = bounds
        return cls(
            np.clip(r0, 0, H - 1), np.clip(r1, 0, H - 1), np.clip(c0, 0, W - 1), np.clip(c1, 0, W - 1),
            params,
        )

    @property
    def shape(self) -> tuple[int, int]:
        return len(self.r0), len(self.c0)

    def sums(self, values: np.ndarray) -> np.ndarray:
        """Window sums of ``values`` (H, W, K): prefix sums along rows, then columns."""
        H, W, K = values.shape
        P = np.zeros((H, W + 1, K))
        np.cumsum(values, axis=1, out=P[:, 1:])
        R = P[:, self.c1 + 1] - P[:, self.c0]
        Q = np.zeros((H + 1, W, K))
        np.cumsum(R, axis=0, out=Q[1:])
        return Q[self.r1 + 1] - Q[self.r0]

    def maximum(self, values: np.ndarray) -> np.ndarray:
        """Window maximum of ``values`` (H, W): a sparse table along columns, then rows."""
        return _range_max(_range_max(values, self.c0, self.c1).T, self.r0, self.r1).T

    def rounding_floor(self, n: np.ndarray, g: float) -> np.ndarray:
        """The (H, W) bound on the rounding error of a window covariance (see module notes)."""
        H, W = self.shape
        width = (self.c1 - self.c0 + 1)[None, :]
        return 16.0 * np.finfo(np.float64).eps * g * (W + H * width) / np.maximum(n, 1.0)


def _check_extents(extents, H: int, W: int):
    try:
        left, right, top, bottom = extents
    except (TypeError, ValueError):
        raise ValueError("extents must be a tuple (left, right, top, bottom) of int arrays") from None
    out = []
    for name, e, length, axis in (
        ("left", left, W, "W"), ("right", right, W, "W"), ("top", top, H, "H"), ("bottom", bottom, H, "H"),
    ):
        a = np.asarray(e)
        if a.shape != (length,):
            raise ValueError(f"extents {name} must have shape ({length},) ({axis}), got {a.shape}")
        if a.dtype == np.bool_ or not np.issubdtype(a.dtype, np.integer):
            raise ValueError(f"extents {name} must hold integers, got dtype {a.dtype}")
        if length and a.min() < 0:
            raise ValueError(f"extents {name} must be >= 0, got minimum {a.min()}")
        out.append(a.astype(np.int64))
    return out


def _range_max(a: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """``out[:, j] = a[:, lo[j]:hi[j] + 1].max(axis=1)`` for (M, N) ``a``, by doubling.

    Level k of the table holds maxima of runs of 2**k; a run of length L is covered by
    two overlapping runs of the largest 2**k <= L. Loops over levels (log2 N), not pixels.
    """
    level = np.frexp(hi - lo + 1)[1] - 1  # floor(log2(length)), exact for integers
    out = np.empty_like(a)
    table = a
    for k in range(int(level.max()) + 1):
        if k:
            span = 1 << (k - 1)
            table = np.maximum(table[:, :-span], table[:, span:])
        sel = np.nonzero(level == k)[0]
        if sel.size:
            out[:, sel] = np.maximum(table[:, lo[sel]], table[:, hi[sel] - (1 << k) + 1])
    return out


# --------------------------------------------------------------------------- colours


def _working(x: np.ndarray, space: str, colour_space: str, white_luminance: float | None):
    """Colours in the working space and the mask of finite pixels (invalid ones set to 0)."""
    valid = np.isfinite(x).all(axis=-1)
    x[~valid] = 0.0
    if space == "rgb":
        if white_luminance is not None:
            x /= white_luminance
    else:
        x = to_xyz(x, colour_space=colour_space, white_luminance=white_luminance) / 100.0
        if space == "lab":
            import colour

            x = colour.XYZ_to_Lab(x, colour.CCS_ILLUMINANTS["CIE 1931 2 Degree Standard Observer"]["D65"])
    with np.errstate(invalid="ignore"):
        valid &= np.isfinite(x).all(axis=-1)  # e.g. overflow of huge finite inputs
    x[~valid] = 0.0
    return x, valid


def _resolve_space(space, colour_space, white_luminance) -> tuple[str, str, float | None]:
    check_choice(space, SPACES, "space")
    check_choice(colour_space, COLOUR_SPACES, "colour_space")
    white = _check_white(white_luminance)
    if space != "rgb" and white is None:
        raise ValueError(
            f"space={space!r} needs white_luminance (the input luminance of the reference white)"
        )
    return space, colour_space, white


# --------------------------------------------------------------------------- moments


def _products(a: np.ndarray, b: np.ndarray | None = None) -> np.ndarray:
    """The 6 distinct products a_k a_l (b None) or the 9 products a_k b_l, (H, W, 6 | 9)."""
    if b is None:
        return a[..., _IU[0]] * a[..., _IU[1]]
    return (a[..., :, None] * b[..., None, :]).reshape(a.shape[:-1] + (9,))


def _cov(n: np.ndarray, s: np.ndarray, ss: np.ndarray) -> np.ndarray:
    """(H, W, 3, 3) covariance from window sums s (3) and ss (6 products): ss / n - m m'."""
    nn = np.maximum(n, 1.0)[..., None]
    m = s / nn
    return ss[..., _SYM] / nn[..., None] - m[..., :, None] * m[..., None, :]


class _Image(NamedTuple):
    n: np.ndarray  # (H, W) Card
    mean: np.ndarray  # (H, W, 3) window mean colour (unshifted; 0 in empty windows)
    cov: np.ndarray  # (H, W, 3, 3)
    floor: np.ndarray  # (H, W) rounding floor of cov entries
    shifted_mean: np.ndarray  # (H, W, 3) window mean of the colours minus the offset


def _shifted(x: np.ndarray, valid: np.ndarray, offset: np.ndarray) -> np.ndarray:
    y = x - offset
    y[~valid] = 0.0
    return y


def _image_stats(x, valid, win: _Window, offset, g, n=None) -> tuple[_Image, np.ndarray]:
    """Window stats of one image; also returns the shifted colours for cross moments."""
    y = _shifted(x, valid, offset)
    if n is None:
        n = win.sums(valid[..., None].astype(np.float64))[..., 0]
    S = win.sums(np.concatenate([y, _products(y)], axis=-1))
    shifted_mean = S[..., :3] / np.maximum(n, 1.0)[..., None]
    mean = np.where(n[..., None] > 0, shifted_mean + offset, 0.0)
    cov = _cov(n, S[..., :3], S[..., 3:])
    return _Image(n, mean, cov, win.rounding_floor(n, g), shifted_mean), y


def _scale(y: np.ndarray) -> float:
    """g: the largest squared norm of the shifted colours (floored away from 0)."""
    return max(float(np.max(np.einsum("...k,...k->...", y, y), initial=0.0)), 1e-300)


def _offset(x: np.ndarray, valid: np.ndarray) -> np.ndarray:
    return x[valid].mean(axis=0) if valid.any() else np.zeros(3)


# --------------------------------------------------------------------------- KLT


class KLT(NamedTuple):
    """Local Karhunen-Loeve transform of one image (paper Section V-C)."""

    axis: np.ndarray  #: (H, W, 3) unit principal axis, a . mean >= 0
    mu: np.ndarray  #: (H, W) mean of the colours projected on the axis
    sigma: np.ndarray  #: (H, W) their standard deviation, sqrt(eigenvalues[..., 0])
    eigenvalues: np.ndarray  #: (H, W, 3) covariance eigenvalues, largest first, >= 0


def _eig3(C: np.ndarray, floor: np.ndarray, rtol: float = 1e-4):
    """Eigenvalues (largest first) and principal unit eigenvector of symmetric (..., 3, 3) C.

    Closed form: the largest eigenvalue by the trigonometric solution of the
    characteristic cubic (Smith 1961), its eigenvector as the largest cross product of
    two rows of C - lambda I (a column of the adjugate), the eigenvalue refined by the
    Rayleigh quotient, the other two from the deflated matrix. Where that cross product
    is under ``rtol`` of |C|^2 (the top eigenvalue nearly double, or C isotropic) the
    vector is ill-conditioned and ``np.linalg.eigh`` is used for those windows only.
    """
    a, b, c = C[..., 0, 0], C[..., 1, 1], C[..., 2, 2]
    d, e, f = C[..., 0, 1], C[..., 1, 2], C[..., 0, 2]
    q = (a + b + c) / 3.0
    aq, bq, cq = a - q, b - q, c - q
    p = np.sqrt((aq * aq + bq * bq + cq * cq + 2.0 * (d * d + e * e + f * f)) / 6.0)
    det = aq * (bq * cq - e * e) - d * (d * cq - e * f) + f * (d * e - bq * f)
    with np.errstate(invalid="ignore", divide="ignore"):
        r = np.where(p > 0, np.clip(det / (2.0 * p**3), -1.0, 1.0), 1.0)
    lam1 = q + 2.0 * p * np.cos(np.arccos(r) / 3.0)
    A, B, Cc = a - lam1, b - lam1, c - lam1
    crosses = (
        (d * e - f * B, f * d - A * e, A * B - d * d),
        (d * Cc - f * e, f * f - A * Cc, A * e - d * f),
        (B * Cc - e * e, e * f - d * Cc, d * e - B * f),
    )
    v, best = np.array(crosses[0]), sum(u * u for u in crosses[0])
    for x in crosses[1:]:
        n2 = sum(u * u for u in x)
        v, best = np.where(n2 > best, np.array(x), v), np.maximum(n2, best)
    v = np.moveaxis(v, 0, -1)
    nb = np.sqrt(best)
    bad = (nb <= rtol * (a * a + b * b + c * c + 2.0 * (d * d + e * e + f * f))) & (lam1 > floor)
    v = v / np.where(nb > 0, nb, 1.0)[..., None]
    v0, v1, v2 = v[..., 0], v[..., 1], v[..., 2]
    lam1 = a * v0 * v0 + b * v1 * v1 + c * v2 * v2 + 2.0 * (d * v0 * v1 + e * v1 * v2 + f * v0 * v2)
    a2, b2, c2 = a - lam1 * v0 * v0, b - lam1 * v1 * v1, c - lam1 * v2 * v2
    d2, e2, f2 = d - lam1 * v0 * v1, e - lam1 * v1 * v2, f - lam1 * v0 * v2
    T = a2 + b2 + c2  # lambda2 + lambda3
    E2 = a2 * b2 - d2 * d2 + b2 * c2 - e2 * e2 + a2 * c2 - f2 * f2  # lambda2 lambda3
    lam2 = 0.5 * (T + np.sqrt(np.maximum(T * T - 4.0 * E2, 0.0)))
    lam3 = np.where(lam2 > 0, E2 / np.where(lam2 > 0, lam2, 1.0), 0.0)
    lam = np.stack([lam1, lam2, lam3], axis=-1)
    hard = np.nonzero(bad)
    if hard[0].size:
        w, V = np.linalg.eigh(C[hard])
        lam[hard], v[hard] = w[..., ::-1], V[..., :, 2]
    return lam, v


def _klt(st: _Image) -> KLT:
    lam, axis = _eig3(st.cov, st.floor)
    lam = np.where(lam <= st.floor[..., None], 0.0, lam)
    norm_m = np.linalg.norm(st.mean, axis=-1)
    single = lam[..., 0] == 0.0
    mean_dir = np.where(
        norm_m[..., None] > 0, st.mean / np.where(norm_m > 0, norm_m, 1.0)[..., None], _GREY_AXIS
    )
    axis = np.where(single[..., None], mean_dir, axis)
    am = np.einsum("...k,...k->...", axis, st.mean)
    big = np.take_along_axis(axis, np.abs(axis).argmax(axis=-1)[..., None], axis=-1)[..., 0]
    flip = np.where(np.abs(am) <= 1e-12 * norm_m, big < 0, am < 0)
    axis = np.where(flip[..., None], -axis, axis)
    mu = np.einsum("...k,...k->...", axis, st.mean)
    return KLT(axis, mu, np.sqrt(lam[..., 0]), lam)


def _quad(a, C, b=None) -> np.ndarray:
    return np.einsum("...i,...ij,...j->...", a, C, a if b is None else b)


def _trace_std(st: _Image) -> np.ndarray:
    tr = np.trace(st.cov, axis1=-2, axis2=-1)
    return np.sqrt(np.where(tr <= 3.0 * st.floor, 0.0, tr))


# --------------------------------------------------------------------------- single image


def _single(image, window, extents, space, colour_space, white_luminance):
    x = _check_image(image, "image")
    space, colour_space, white = _resolve_space(space, colour_space, white_luminance)
    win = _Window.make(x.shape[:2], window, extents)
    x, valid = _working(x, space, colour_space, white)
    o = _offset(x, valid)
    g = _scale(_shifted(x, valid, o))
    return _image_stats(x, valid, win, o, g)[0]


def local_std(
    image, *, window=None, extents=None, space="rgb", colour_space="srgb-linear", white_luminance=None
) -> np.ndarray:
    """Local standard deviation of colours sigma_f (paper Section V-C).

    ``sigma_f(p)^2 = 1/Card f(p) sum_{f(p)} ||c - mu_f(p)||^2``, the trace of the window's
    colour covariance.

    Parameters
    ----------
    image : array_like, (H, W, 3)
        Linear colours in ``colour_space``; non-finite pixels are excluded.
    window, extents
        Square window (default 10) or per-pixel extents; see the module notes.
    space, colour_space, white_luminance
        Working colour space; see the module notes.

    Returns
    -------
    ndarray, (H, W) float64, in working-space units.
    """
    return _trace_std(_single(image, window, extents, space, colour_space, white_luminance))


def klt(
    image, *, window=None, extents=None, space="rgb", colour_space="srgb-linear", white_luminance=None
) -> KLT:
    """Local Karhunen-Loeve transform: principal axis, mean and std on it (Section V-C).

    Parameters as :func:`local_std`. Returns a :class:`KLT`; its axis follows the sign
    convention of the module notes, and single-colour windows get the mean-colour
    direction with sigma 0.
    """
    return _klt(_single(image, window, extents, space, colour_space, white_luminance))


# --------------------------------------------------------------------------- pairs


class _Pair(NamedTuple):
    ref: _Image
    test: _Image | None
    klt_ref: KLT
    klt_test: KLT | None
    C12: np.ndarray | None  # cross covariance (own-axis NMSE)
    Cd: np.ndarray | None  # covariance of c1 - c2 (reference-axis NMSE)
    md: np.ndarray | None  # mean of c1 - c2
    invalid: int
    win: _Window
    params: dict


def _pair(
    reference, test, window, extents, space, colour_space, white_luminance, *,
    fisher_axis=None, nmse_axis=None, everything=False,
) -> _Pair:
    """Window statistics of a pair; only what the requested measures need is computed."""
    r, t = _check_pair(reference, test)
    space, colour_space, white = _resolve_space(space, colour_space, white_luminance)
    for value, name in ((fisher_axis, "fisher_axis"), (nmse_axis, "nmse_axis")):
        if value is not None or everything:
            check_choice(value, AXES, name)
    win = _Window.make(r.shape[:2], window, extents)
    x1, v1 = _working(r, space, colour_space, white)
    x2, v2 = _working(t, space, colour_space, white)
    valid = v1 & v2  # a pixel missing in either image leaves both windows
    o = _offset(x1, valid)
    d = x1 - x2
    d[~valid] = 0.0
    g = max(_scale(_shifted(x1, valid, o)), _scale(_shifted(x2, valid, o)), _scale(d))
    n = win.sums(valid[..., None].astype(np.float64))[..., 0]
    ref, y1 = _image_stats(x1, valid, win, o, g, n)
    own = "own" in (fisher_axis, nmse_axis)
    tst = y2 = None
    if fisher_axis is not None or own or everything:
        tst, y2 = _image_stats(x2, valid, win, o, g, n)
    C12 = Cd = md = None
    if nmse_axis == "own":
        S = win.sums(_products(y1, y2))
        m1, m2 = ref.shifted_mean, tst.shifted_mean
        C12 = S.reshape(S.shape[:-1] + (3, 3)) / np.maximum(n, 1.0)[..., None, None] - (
            m1[..., :, None] * m2[..., None, :]
        )
    elif nmse_axis == "reference":
        S = win.sums(np.concatenate([d, _products(d)], axis=-1))
        md = S[..., :3] / np.maximum(n, 1.0)[..., None]
        Cd = _cov(n, S[..., :3], S[..., 3:])
    params = {
        **win.params,
        "space": space,
        "colour_space": colour_space,
        "white_luminance": white,
        "shape": [int(r.shape[0]), int(r.shape[1])],
    }
    klt_test = _klt(tst) if own or everything else None
    return _Pair(ref, tst, _klt(ref), klt_test, C12, Cd, md, int((~valid).sum()), win, params)


def _d_fisher(p: _Pair, epsilon: float, fisher_axis: str) -> np.ndarray:
    """The paper's d_Fish per centre (before the window normalisation)."""
    n = p.ref.n
    mu1, var1 = p.klt_ref.mu, p.klt_ref.eigenvalues[..., 0]
    if fisher_axis == "own":
        mu2, var2 = p.klt_test.mu, p.klt_test.eigenvalues[..., 0]
    else:
        a = p.klt_ref.axis
        mu2 = np.einsum("...k,...k->...", a, p.test.mean)
        var2 = _quad(a, p.test.cov)
        var2 = np.where(var2 <= p.test.floor, 0.0, var2)
    dmu = np.abs(mu1 - mu2)
    flat = (var1 <= epsilon) & (var2 <= epsilon)
    with np.errstate(over="ignore"):
        d = np.where(flat, dmu, n * dmu * dmu / np.where(flat, 1.0, var1 + var2))
    d = np.where(n > 0, d, 0.0)
    return np.minimum(d, np.finfo(np.float64).max)  # an overflow stays finite


def _fisher_map(d: np.ndarray, win: _Window) -> np.ndarray:
    M = win.maximum(d)
    return np.where(M > 0, 1.0 - d / np.where(M > 0, M, 1.0), 1.0)


def _nmse_map(p: _Pair) -> np.ndarray:
    n, floor = p.ref.n, p.ref.floor
    a1 = p.klt_ref.axis
    den = p.klt_ref.eigenvalues[..., 0] + p.klt_ref.mu**2  # sum xi1^2 / n
    if p.Cd is not None:  # xi1 - xi2 = a1.(c1 - c2)
        num = _quad(a1, p.Cd) + np.einsum("...k,...k->...", a1, p.md) ** 2
    else:  # xi1 - xi2 = a1.c1 - a2.c2
        a2 = p.klt_test.axis
        var = _quad(a1, p.ref.cov) - 2.0 * _quad(a1, p.C12, a2) + _quad(a2, p.test.cov)
        num = np.maximum(var, 0.0) + (p.klt_ref.mu - p.klt_test.mu) ** 2
    num = np.where(num <= floor, 0.0, num)
    zero = (den <= floor) | (n == 0)
    out = 1.0 - num / np.where(zero, 1.0, den)
    return np.where(zero, np.where(num == 0.0, 1.0, 0.0), out)


def fisher(
    reference,
    test,
    *,
    window=None,
    extents=None,
    space="rgb",
    colour_space="srgb-linear",
    white_luminance=None,
    epsilon=EPSILON,
    axis="own",
) -> np.ndarray:
    """Local Fisher distance D_Fish (paper Section V-C), (H, W) float64 in [0, 1].

    0 (black in Fig. 10) where d_Fish reaches its window maximum, 1 where the two
    images' principal features agree. ``axis`` is ``fisher_axis`` of the module notes;
    other parameters as :func:`dispersion_maps`.
    """
    check_choice(axis, AXES, "axis")
    eps = _check_epsilon(epsilon)
    p = _pair(reference, test, window, extents, space, colour_space, white_luminance, fisher_axis=axis)
    return _fisher_map(_d_fisher(p, eps, axis), p.win)


def nmse(
    reference,
    test,
    *,
    window=None,
    extents=None,
    space="rgb",
    colour_space="srgb-linear",
    white_luminance=None,
    axis="reference",
) -> np.ndarray:
    """Local normalised mean squared error on the principal feature (Section V-C), (H, W).

    1 where the images agree, <= 0 where the error energy reaches the reference's.
    ``axis`` is ``nmse_axis`` of the module notes; other parameters as
    :func:`dispersion_maps`.
    """
    check_choice(axis, AXES, "axis")
    p = _pair(reference, test, window, extents, space, colour_space, white_luminance, nmse_axis=axis)
    return _nmse_map(p)


# --------------------------------------------------------------------------- result


@dataclass(frozen=True, eq=False)
class DispersionMaps:
    """All dispersion maps of a pair (paper Section V-C), float32 (H, W) or (H, W, 3).

    ``mu_*``/``sigma_*``/``axis_*`` are each image's own KLT (Fig. 9); ``d_fisher`` is
    d_Fish before the window normalisation, ``fisher`` is D_Fish and ``nmse`` NMSE
    (Fig. 10); ``card`` is Card f(p); ``invalid`` the number of pixels excluded as
    non-finite in either image.
    """

    std_ref: np.ndarray
    std_test: np.ndarray
    axis_ref: np.ndarray
    axis_test: np.ndarray
    mu_ref: np.ndarray
    mu_test: np.ndarray
    sigma_ref: np.ndarray
    sigma_test: np.ndarray
    d_fisher: np.ndarray
    fisher: np.ndarray
    nmse: np.ndarray
    card: np.ndarray
    invalid: int
    params: dict = field(default_factory=dict)
    seconds: float = 0.0

    def to_dict(self) -> dict:
        """JSON-able summary: means of the maps, parameters, time."""
        return {
            "mean_std_ref": float(self.std_ref.mean()),
            "mean_std_test": float(self.std_test.mean()),
            "mean_fisher": float(self.fisher.mean()),
            "mean_nmse": float(self.nmse.mean()),
            "invalid": self.invalid,
            "params": self.params,
            "seconds": self.seconds,
        }


def dispersion_maps(
    reference,
    test,
    *,
    window=None,
    extents=None,
    space="rgb",
    white_luminance=None,
    colour_space="srgb-linear",
    epsilon=EPSILON,
    fisher_axis="own",
    nmse_axis="reference",
) -> DispersionMaps:
    """Standard deviation, KLT, Fisher and NMSE maps of a pair (paper Section V-C).

    Parameters
    ----------
    reference, test : array_like, (H, W, 3)
        Linear colours in ``colour_space``. A pixel non-finite in either image is
        excluded from both images' windows.
    window : int, optional
        Square window size in pixels (default 10, the paper's figures); offsets
        ``-(n // 2) .. n - 1 - n // 2``. Exclusive with ``extents``.
    extents : tuple of int arrays, optional
        ``(left, right, top, bottom)``: per-column (length W) and per-row (length H)
        extents of each pixel's window, e.g. the focus of :mod:`monitor.field`.
    space : {"rgb", "xyz", "lab"}
        Working colour space (module notes); default ``"rgb"``.
    white_luminance : float, optional
        Input luminance of the reference white; needed by ``"xyz"`` and ``"lab"``, and
        with ``"rgb"`` it divides the input (white at 1).
    colour_space : str
        The input's space, one of :data:`monitor.colour.SPACES`.
    epsilon : float
        Fisher's variance threshold (paper 1e-4), squared working-space units.
    fisher_axis, nmse_axis : {"own", "reference"}
        Axis the test image is projected on (module notes).

    Returns
    -------
    DispersionMaps
    """
    t0 = time.perf_counter()
    eps = _check_epsilon(epsilon)
    p = _pair(
        reference, test, window, extents, space, colour_space, white_luminance,
        fisher_axis=fisher_axis, nmse_axis=nmse_axis, everything=True,
    )
    d = _d_fisher(p, eps, fisher_axis)
    f32 = lambda a: np.asarray(a, dtype=np.float32)  # noqa: E731
    params = {**p.params, "epsilon": eps, "fisher_axis": fisher_axis, "nmse_axis": nmse_axis}
    return DispersionMaps(
        std_ref=f32(_trace_std(p.ref)),
        std_test=f32(_trace_std(p.test)),
        axis_ref=f32(p.klt_ref.axis),
        axis_test=f32(p.klt_test.axis),
        mu_ref=f32(p.klt_ref.mu),
        mu_test=f32(p.klt_test.mu),
        sigma_ref=f32(p.klt_ref.sigma),
        sigma_test=f32(p.klt_test.sigma),
        d_fisher=f32(d),
        fisher=f32(_fisher_map(d, p.win)),
        nmse=f32(_nmse_map(p)),
        card=p.ref.n.astype(np.int32),
        invalid=p.invalid,
        params=params,
        seconds=time.perf_counter() - t0,
    )
