"""Perceptual distance between two rendered images (paper Sections V-B and V-D).

:func:`prepare_image` lays an image (or a progressive accumulation) out on the
device and returns a :class:`PreparedImage`, a value the caller holds and may pass
to any number of pairs. :class:`Comparison` takes two arrays or prepared images
and computes any of the three outputs from the same kernel:

- :meth:`Comparison.full_map`: dist(p) at every pixel (Section V-B);
- :meth:`Comparison.global_distance`: the mean of dist over ``n`` random pixels,
  with its standard error (Section V-D);
- :meth:`Comparison.adaptive_map`: the quadtree map (Section V-E, in
  :mod:`monitor.quadtree`).

Pixels that are NaN, infinite or negative in either image are counted
(``invalid``) and excluded from every target and surround; dist is NaN where a
target holds no valid pixel, and means skip those centres (``undefined``).

References
----------
Albin et al. 2002, Sections IV-V; docs/reading-the-paper.md.
"""

from __future__ import annotations

import inspect
import math
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from . import colour, kernels, llab
from .field import VisualField
from .options import CHROMAS, MONITOR_SAMPLING, POOLS, SAMPLINGS, SURROUNDS
from .quadtree import adaptive_map as _quadtree_map
from .results import Result
from .validation import check_choice, is_number
from .viewing import Viewing

PERCENTILES = (50, 90, 95, 99)
#: Centres per kernel launch for full maps (progress granularity, bounded memory).
CHUNK = 1 << 16


def _percentiles(values: np.ndarray) -> dict[str, float]:
    v = values[np.isfinite(values)]
    if v.size == 0:
        return {f"p{p}": float("nan") for p in PERCENTILES}
    return {f"p{p}": float(x) for p, x in zip(PERCENTILES, np.percentile(v, PERCENTILES))}


@dataclass(frozen=True)
class DistanceMap(Result):
    """dist(p) at every pixel; ``mean`` over the pixels where it is defined."""

    map: np.ndarray = field(repr=False, default=None)
    mean: float = float("nan")
    percentiles: dict = field(default_factory=dict)
    undefined: int = 0


@dataclass(frozen=True)
class GlobalDistance(Result):
    """Section V-D: mean of dist over ``n`` pixels (:meth:`Comparison.global_distance`): one in each cell of a
    jittered grid of at least the number asked (the default), or drawn uniformly with replacement (the paper's);
    ``n`` is the number evaluated."""

    mean: float = float("nan")
    stderr: float = float("nan")
    n: int = 0
    seed: int = 0
    undefined: int = 0
    centres: np.ndarray = field(repr=False, default=None)
    values: np.ndarray = field(repr=False, default=None)


def stratified_centres(shape, n: int, rng: np.random.Generator, *, at_most: bool = False) -> np.ndarray:
    """Flat indices of one pixel drawn uniformly in each cell of a grid of about ``n`` equal cells.

    The grid's cells have the image's aspect: ``rows * cols`` is at least ``n``
    (``at_most``: at most ``n``, at least one cell). Each pixel is drawn with
    the same probability, so the mean of any function over the draws is
    unbiased; the cells come in serpentine order (each row reversed from the
    last), so consecutive draws lie in neighbouring cells for
    :func:`collapsed_strata_variance`.
    """
    H, W = shape
    rows = max(1, min(H, n, round(math.sqrt(n * H / W))))
    if at_most:  # the most cells up to n, with rows within 20 % of the square grid's
        near = range(max(1, int(rows * 0.8)), min(H, n, int(rows * 1.2) + 1) + 1)
        rows = max(near, key=lambda r: (r * min(W, n // r), -abs(r - rows)))
    cols = max(1, min(W, n // rows if at_most else math.ceil(n / rows)))
    r, c = np.divmod(np.arange(rows * cols), cols)
    ys = ((r + rng.random(r.size)) * (H / rows)).astype(np.int64).clip(0, H - 1)
    xs = ((c + rng.random(c.size)) * (W / cols)).astype(np.int64).clip(0, W - 1)
    out = ys * W + xs
    flip = out.reshape(rows, cols)[1::2]
    flip[:] = flip[:, ::-1].copy()
    return out


def collapsed_strata_variance(values: np.ndarray) -> float:
    """Variance of the sum of one value per cell of :func:`stratified_centres`, from pairs of neighbours.

    Neighbouring cells (consecutive values) are taken as one stratum of two: each
    pair's ``(a - b)^2`` estimates the variance of ``a + b``, with the difference of
    their cells' means on top, so the estimate errs high. An odd last value counts
    as the mean pair's half. Zero for fewer than two values.
    """
    v = np.asarray(values, dtype=np.float64)
    pairs = v.size // 2
    if pairs == 0:
        return 0.0
    d = v[0:2 * pairs:2] - v[1:2 * pairs:2]
    return float(np.dot(d, d)) * (v.size / (2 * pairs))


def _check_image(name: str, img) -> np.ndarray:
    a = np.asarray(img)
    if a.ndim != 3 or a.shape[2] != 3:
        raise ValueError(f"{name} must be an (H, W, 3) image, got shape {a.shape}")
    if not np.issubdtype(a.dtype, np.number) or np.iscomplexobj(a):
        raise ValueError(f"{name} must hold real numbers, got dtype {a.dtype}")
    if a.shape[0] < 1 or a.shape[1] < 1:
        raise ValueError(f"{name} is empty, shape {a.shape}")
    return a


def _radiance(name: str, a: np.ndarray) -> np.ndarray:
    """``a``, refused when it holds a picture's 8- or 16-bit code values (they would be read as radiance,
    and a display would show them all clipped white)."""
    if a.dtype in (np.uint8, np.uint16):
        raise ValueError(f"{name} is {a.dtype}: a picture's code values, not linear radiance; decode it with "
                         "monitor.io.read_image (sRGB), or give linear floats")
    return a


def shape_labels(ids, shape=None) -> np.ndarray | None:
    """(H, W) shape ids as the kernels' uint32 labels (Section IV-C: only equality matters).

    Any integer labels are accepted, negative ones (-1 for "no hit") and
    0xFFFFFFFF included, and whole-valued floats (EXR channels); they are
    renumbered where they fall outside [0, 0xFFFFFFFF), the kernels' mark of an
    invalid pixel, keeping which pixels share a label. ``shape``: the image's
    (H, W), checked when given.
    """
    if ids is None:
        return None
    a = np.asarray(ids)
    if shape is not None and a.shape != tuple(shape):
        raise ValueError(f"ids must have the image's shape {tuple(shape)}, got {a.shape}")
    if a.ndim != 2:
        raise ValueError(f"ids must be an (H, W) array of labels, got shape {a.shape}")
    if np.issubdtype(a.dtype, np.floating):
        bad = ~(np.isfinite(a) & (a == np.round(a)))
        if bad.any():
            y, x = np.argwhere(bad)[0]
            raise ValueError(f"ids must be whole numbers (one label per shape), got {a[y, x].item()!r} at pixel ({y}, {x})")
        a = a.astype(np.int64)
    elif not (np.issubdtype(a.dtype, np.integer) or a.dtype == np.bool_):
        raise ValueError(f"ids must be integer labels, got dtype {a.dtype}")
    if a.size == 0:
        return a.astype(np.uint32)
    if a.dtype == np.uint32 and a.max() < kernels.INVALID_ID:
        return a
    if a.min() >= 0 and a.max() < kernels.INVALID_ID:
        return a.astype(np.uint32)
    return np.unique(a, return_inverse=True)[1].reshape(a.shape).astype(np.uint32)


@dataclass(frozen=True)
class PreparedImage:
    """An image or accumulation laid out on the device (:func:`prepare_image`): a value to pass to :class:`Comparison`.

    It holds the device arrays only, not the host arrays it came from: the
    caller may change those once it is made.
    """

    shape: tuple
    colour_space: str
    viewing: Viewing
    image: kernels.DeviceImage = field(repr=False)

    @property
    def white_luminance(self) -> float:
        """The input luminance mapped to Y = 100 (:attr:`viewing`'s white)."""
        return self.viewing.white_luminance

    @property
    def accumulation(self) -> bool:
        """Whether it was prepared from a radiance sum and sample counts."""
        return self.image.count is not None

    @property
    def invalid(self) -> int:
        """Pixels whose estimate is NaN, infinite or negative, or that hold no sample."""
        return self.image.invalid


def prepare_image(image, count=None, *, colour_space: str = "srgb-linear", viewing: Viewing | None = None,
                  white_luminance: float | None = None) -> PreparedImage:
    """An (H, W, 3) linear image in ``colour_space`` on the device, for any number of :class:`Comparison` s.

    With ``count`` ((H, W) sample counts, or None) ``image`` is a progressive
    accumulation's radiance sum and each pixel's estimate is ``sum / count``
    (divided on the device); pixels with no sample are invalid.
    ``viewing``: how the observer sees it (:class:`monitor.viewing.Viewing`;
    default the display, white 1, clipped at 1); ``white_luminance``: the
    explicit white instead (the input luminance mapped to Y = 100, nothing clipped).
    """
    img = _check_image("image", image)
    if count is None:  # a sum with its counts may be integer (fixed point)
        _radiance("image", img)
    colour.check_space(colour_space)
    seen = Viewing.of(viewing, white_luminance) or Viewing.display()
    if count is not None:
        count = np.asarray(count)
        if count.shape != img.shape[:2]:
            raise ValueError(f"count must have the image's shape {img.shape[:2]}, got {count.shape}")
    matrix = colour.to_xyz_matrix(colour_space, white_luminance=seen.white_luminance)
    return PreparedImage(img.shape[:2], colour_space, seen, kernels.prepare_image(img, count, matrix, seen.clip))


def _prepared(name: str, image, colour_space, viewing) -> PreparedImage:
    """``image`` as a :class:`PreparedImage` in ``colour_space`` seen with ``viewing`` (None: as prepared, or the display)."""
    if not isinstance(image, PreparedImage):
        return prepare_image(_radiance(name, _check_image(name, image)), colour_space=colour_space or "srgb-linear",
                             viewing=viewing)
    for option, want in (("colour_space", colour_space), ("viewing", viewing)):
        got = getattr(image, option)
        if want is not None and want != got:
            raise ValueError(f"{name} was prepared with {option} {str(got)!r}, not {str(want)!r}: "
                             "prepare it again or pass the same")
    return image


def check_metric(*, fov_x=None, ppd=None, colour_space=None, luminance=llab.L_PAPER, pool="mean",
                 surround="smooth", chroma="luo1996") -> None:
    """Refuse :class:`Comparison`'s options (other than the images and the viewing) in one line each;
    a monitor checks its own with it when it is made, before any pass."""
    if colour_space is not None:
        colour.check_space(colour_space)
    check_choice(pool, POOLS, "pool")
    check_choice(surround, SURROUNDS, "surround")
    check_choice(chroma, CHROMAS, "chroma")
    if not (is_number(luminance) and luminance > 0):
        raise ValueError(f"luminance must be a positive absolute luminance in cd/m^2, got {luminance!r}")
    if (fov_x is None) == (ppd is None):
        raise ValueError("give exactly one of fov_x (camera aperture, degrees) or ppd (pixels per degree)")
    if fov_x is not None and not (is_number(fov_x) and 0 < fov_x < 180):
        raise ValueError(f"fov_x must lie in (0, 180) degrees, got {fov_x!r}")
    if ppd is not None and not (is_number(ppd) and ppd > 0):
        raise ValueError(f"ppd must be a finite positive number of pixels per degree, got {ppd!r}")


class Comparison:
    """A reference/test pair, prepared once for any number of distance queries.

    Parameters
    ----------
    reference, test
        (H, W, 3) linear images in ``colour_space``, or images (and
        accumulations) made by :func:`prepare_image`.
    ids
        (H, W) shape ids of each pixel's primary ray (Section IV-C), shared by
        both images; ``None`` makes the whole focus the target.
    fov_x, fov_y
        Camera apertures in degrees (equation 1); ``fov_y`` defaults to the
        pinhole value from the aspect ratio. Or give ``ppd`` (pixels per degree).
    colour_space
        ``srgb-linear`` (Mitsuba; the default for arrays), ``cie-rgb`` (the
        paper's files) or ``xyz``; a prepared image's by default.
    viewing, white_luminance
        How the observer sees the images (:class:`monitor.viewing.Viewing`):
        by default the display (white 1, channels clipped at 1; a prepared
        image's viewing if it has one), or ``white_luminance``, an explicit
        input luminance mapped to Y = 100 with nothing clipped (the paper's
        light source).
    luminance
        Absolute luminance of the white in cd/m^2, for S_C (paper 6.83e5).
    pool
        ``mean`` (Section V-B step 10) or ``median`` (Section VI-B-1).
    surround
        ``smooth`` (F_S interpolated, Section VI-B-1) or ``table`` (Table I).
    chroma
        ``luo1996`` (the paper) or ``fairchild2013`` (colour-science).
    """

    def __init__(
        self, reference, test, *, ids=None, fov_x: float | None = None, fov_y: float | None = None,
        ppd: float | None = None, colour_space: str | None = None, viewing: Viewing | None = None,
        white_luminance: float | None = None, luminance: float = llab.L_PAPER,
        pool: str = "mean", surround: str = "smooth", chroma: str = "luo1996",
    ):
        check_metric(fov_x=fov_x, ppd=ppd, colour_space=colour_space, luminance=luminance, pool=pool,
                     surround=surround, chroma=chroma)
        seen = Viewing.of(viewing, white_luminance)
        ref = _prepared("reference", reference, colour_space, seen)
        tst = _prepared("test", test, ref.colour_space, ref.viewing)
        if ref.shape != tst.shape:
            raise ValueError(f"reference and test must have the same shape, got {(*ref.shape, 3)} and {(*tst.shape, 3)}")
        h, w = ref.shape
        self.ids = shape_labels(ids, (h, w))
        if fov_x is not None:
            self.field = VisualField.from_camera(w, h, fov_x=float(fov_x), fov_y=fov_y)
        else:
            self.field = VisualField.from_ppd(w, h, ppd=float(ppd))
        self.shape = (h, w)
        self.pool, self.surround, self.chroma, self.luminance = pool, surround, chroma, float(luminance)
        self._F, self._I1, self._I2, self.invalid = kernels.pair(ref.image, tst.image, shape=(h, w),
                                                                 field=self.field, ids=self.ids)
        self._params = {
            "shape": [h, w], "colour_space": ref.colour_space, **ref.viewing.params,
            "luminance": self.luminance, "pool": pool, "surround": surround, "chroma": chroma,
            "ids": self.ids is not None,
        }

    @property
    def params(self) -> dict:
        """Resolved parameters of the pair, JSON-serialisable."""
        return {**self._params, "invalid_pixels": self.invalid, **self.field.params}

    def dist(self, centres, *, with_background: bool = False, with_counts: bool = False, layout: str = "auto"):
        """dist(p) at the flat pixel indices ``centres`` (row-major), float32.

        With ``with_background`` also returns both images' Y_b (percent) there;
        with ``with_counts`` (both images prepared as accumulations) the two
        counts summed over each centre's focus window, float64.
        ``layout`` only changes the speed (see :func:`monitor.kernels.dist`).
        """
        c = np.asarray(centres)
        if c.size and (c.min() < 0 or c.max() >= self.shape[0] * self.shape[1]):
            raise ValueError(f"centres must be flat pixel indices in [0, {self.shape[0] * self.shape[1]})")
        return kernels.dist(
            c, self._F, self._I1, self._I2, pool=self.pool, surround=self.surround,
            luminance=self.luminance, chroma=self.chroma, with_background=with_background,
            with_counts=with_counts, layout=layout,
        )

    def draw_centres(self, n: int, *, seed: int = 0, sampling: str = MONITOR_SAMPLING) -> np.ndarray:
        """The flat indices of the pixels :meth:`global_distance` evaluates (same arguments)."""
        if not (is_number(n, integer=True) and n >= 1):
            raise ValueError(f"n must be a positive whole number of sampled pixels, got {n!r}")
        if not (is_number(seed, integer=True) and seed >= 0):
            raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
        check_choice(sampling, SAMPLINGS, "sampling")
        rng = np.random.default_rng(seed)
        H, W = self.shape
        if sampling == "uniform":
            return rng.integers(0, H * W, size=int(n), dtype=np.int64)
        return stratified_centres(self.shape, int(n), rng)

    def full_map(self, *, progress: Callable[[int, int], None] | None = None) -> DistanceMap:
        """dist(p) at every pixel (Section V-B). ``progress(done, total)`` is called per chunk."""
        t0 = time.perf_counter()
        total = self.shape[0] * self.shape[1]
        out = np.empty(total, dtype=np.float32)
        chunk = CHUNK if self.pool == "mean" else max(1024, (1 << 24) // max(self._F.max_focus, 1))
        for start in range(0, total, chunk):
            stop = min(start + chunk, total)
            out[start:stop] = self.dist(np.arange(start, stop, dtype=np.uint32))
            if progress is not None:
                progress(stop, total)
        m = out.reshape(self.shape)
        finite = np.isfinite(m)
        return DistanceMap(
            params=dict(self.params), seconds=time.perf_counter() - t0, map=m,
            mean=float(m[finite].mean()) if finite.any() else float("nan"),
            percentiles=_percentiles(m), undefined=int((~finite).sum()),
        )

    def global_distance(self, *, n: int = 2000, seed: int = 0, sampling: str = MONITOR_SAMPLING) -> GlobalDistance:
        """Section V-D: mean of dist over ``n`` random pixels (seeded).

        ``sampling="stratified"`` (the default, as in the command line and the
        convergence monitor) draws one pixel in each cell of a jittered grid of
        about ``n`` equal cells: unbiased, with a smaller error where the map is
        spatially smooth; its standard error is the conservative collapsed-strata
        estimate from pairs of neighbouring cells. ``"uniform"`` (the paper's)
        draws pixels uniformly with replacement.
        """
        t0 = time.perf_counter()
        centres = self.draw_centres(n, seed=seed, sampling=sampling)
        values = self.dist(centres)
        ok = np.isfinite(values)
        k = int(ok.sum())
        mean = float(values[ok].mean()) if k else float("nan")
        if k < 2:
            stderr = float("nan")
        elif sampling == "uniform":
            stderr = float(values[ok].std(ddof=1) / math.sqrt(k))
        else:
            stderr = float(math.sqrt(collapsed_strata_variance(values[ok])) / k)
        return GlobalDistance(
            params={**self.params, "n": int(centres.size), "seed": seed, "sampling": sampling},
            seconds=time.perf_counter() - t0,
            mean=mean, stderr=stderr, n=int(centres.size), seed=seed, undefined=int(centres.size) - k,
            centres=centres, values=values,
        )

    def adaptive_map(self, **kwargs):
        """Section V-E quadtree map; see :func:`monitor.quadtree.adaptive_map`."""
        return _quadtree_map(self, **kwargs)


#: Keyword options of :class:`Comparison`, from its signature.
_COMPARISON_KEYS = tuple(name for name, p in inspect.signature(Comparison.__init__).parameters.items()
                         if p.kind is p.KEYWORD_ONLY)


def _split(kwargs):
    cmp = {k: kwargs.pop(k) for k in list(kwargs) if k in _COMPARISON_KEYS}
    return cmp, kwargs


def distance_map(reference, test, **kwargs) -> DistanceMap:
    """Full map (Section V-B); keyword options as :class:`Comparison` plus ``progress``."""
    cmp, rest = _split(kwargs)
    return Comparison(reference, test, **cmp).full_map(**rest)


def global_distance(reference, test, **kwargs) -> GlobalDistance:
    """Global distance (Section V-D); options as :class:`Comparison` plus ``n``, ``seed``."""
    cmp, rest = _split(kwargs)
    return Comparison(reference, test, **cmp).global_distance(**rest)


def adaptive_map(reference, test, **kwargs):
    """Adaptive map (Section V-E); options as :class:`Comparison` plus the quadtree's."""
    cmp, rest = _split(kwargs)
    return Comparison(reference, test, **cmp).adaptive_map(**rest)
