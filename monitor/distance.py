"""Perceptual distance between two rendered images (paper Sections V-B and V-D).

:class:`Comparison` validates a pair once, moves it to the device, and then
computes any of the three outputs from the same kernel:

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
import weakref
from dataclasses import asdict, dataclass, field
from typing import Callable

import numpy as np

from . import colour, kernels, llab
from .field import VisualField
from .validation import check_choice

PERCENTILES = (50, 90, 95, 99)
#: Centres per kernel launch for full maps (progress granularity, bounded memory).
CHUNK = 1 << 16


def _percentiles(values: np.ndarray) -> dict[str, float]:
    v = values[np.isfinite(values)]
    if v.size == 0:
        return {f"p{p}": float("nan") for p in PERCENTILES}
    return {f"p{p}": float(x) for p, x in zip(PERCENTILES, np.percentile(v, PERCENTILES))}


@dataclass(frozen=True)
class _Result:
    params: dict
    seconds: float

    def to_dict(self) -> dict:
        """JSON-serialisable summary (no per-pixel arrays)."""
        out = {}
        for k, v in asdict(self).items():
            if isinstance(v, np.ndarray):
                continue
            out[k] = v
        return out


@dataclass(frozen=True)
class DistanceMap(_Result):
    """dist(p) at every pixel; ``mean`` over the pixels where it is defined."""

    map: np.ndarray = field(repr=False, default=None)
    mean: float = float("nan")
    percentiles: dict = field(default_factory=dict)
    undefined: int = 0


@dataclass(frozen=True)
class GlobalDistance(_Result):
    """Section V-D: mean of dist over ``n`` pixels drawn uniformly with replacement."""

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


def _check_ids(ids, shape) -> np.ndarray | None:
    if ids is None:
        return None
    a = np.asarray(ids)
    if a.shape != shape:
        raise ValueError(f"ids must have the image's shape {shape}, got {a.shape}")
    if np.issubdtype(a.dtype, np.floating):
        if not (np.isfinite(a).all() and (a == np.round(a)).all() and (a >= 0).all()):
            raise ValueError("ids must be non-negative whole numbers (one id per shape)")
    elif not np.issubdtype(a.dtype, np.integer):
        raise ValueError(f"ids must be integers, got dtype {a.dtype}")
    if a.size and (a.min() < 0 or a.max() >= 2**32):
        raise ValueError(f"ids must lie in [0, 2**32), got range [{a.min()}, {a.max()}]")
    return a.astype(np.uint32)


def _ref(obj):
    """A weak reference to ``obj`` (``None`` stays ``None``; objects without weak references give a dead one)."""
    if obj is None:
        return None
    try:
        return weakref.ref(obj)
    except TypeError:
        return lambda: None


def _same(kept, obj) -> bool:
    """Whether the weak reference ``kept`` (from :func:`_ref`) still points at ``obj`` itself."""
    if kept is None or obj is None:
        return kept is None and obj is None
    return kept() is obj


@dataclass(frozen=True)
class Prepared:
    """One image of a :class:`Comparison` on the device, and weak references to the arrays it came from."""

    source: Callable
    count: Callable | None
    white: bytes  # the RGB-to-XYZ matrix (with the white's scale) it was converted with
    image: kernels.DeviceImage

    def holds(self, source, count, matrix: np.ndarray) -> bool:
        """Whether it was prepared from these very objects, with this matrix, and is valid everywhere."""
        return (_same(self.source, source) and _same(self.count, count) and self.white == matrix.tobytes()
                and self.image.invalid == 0)


def _reusable(reuse) -> list:
    """``reuse`` as a list of Comparison and Prepared objects (None: empty)."""
    if reuse is None:
        return []
    items = list(reuse) if isinstance(reuse, (list, tuple)) else [reuse]
    for r in items:
        if not isinstance(r, (Comparison, Prepared)):
            raise TypeError(f"reuse must be a Comparison, a Comparison.prepared() image or a list of them, "
                            f"got {type(r).__name__}")
    return items


class Comparison:
    """A reference/test pair, prepared once for any number of distance queries.

    Parameters
    ----------
    reference, test
        (H, W, 3) linear images in ``colour_space``.
    ids
        (H, W) shape ids of each pixel's primary ray (Section IV-C), shared by
        both images; ``None`` makes the whole focus the target.
    fov_x, fov_y
        Camera apertures in degrees (equation 1); ``fov_y`` defaults to the
        pinhole value from the aspect ratio. Or give ``ppd`` (pixels per degree).
    colour_space
        ``srgb-linear`` (Mitsuba), ``cie-rgb`` (the paper's files) or ``xyz``.
    white_luminance
        Input luminance of the reference white, mapped to Y = 100 (the paper:
        the light source). Required: it is a physical input.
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
        ppd: float | None = None, colour_space: str = "srgb-linear",
        white_luminance: float | None = None, luminance: float = llab.L_PAPER,
        pool: str = "mean", surround: str = "smooth", chroma: str = "luo1996",
    ):
        self._init(reference, test, None, ids=ids, fov_x=fov_x, fov_y=fov_y, ppd=ppd,
                   colour_space=colour_space, white_luminance=white_luminance, luminance=luminance,
                   pool=pool, surround=surround, chroma=chroma)

    def _init(self, reference, test, counts, *, ids, fov_x, fov_y, ppd, colour_space, white_luminance,
              luminance, pool, surround, chroma, reuse=None, defer=False):
        kept = _reusable(reuse)
        reuse = next((r for r in kept if isinstance(r, Comparison)), None)
        ref = _check_image("reference", reference)
        tst = _check_image("test", test)
        if ref.shape != tst.shape:
            raise ValueError(f"reference and test must have the same shape, got {ref.shape} and {tst.shape}")
        h, w = ref.shape[:2]
        same_ids = ids is not None and reuse is not None and reuse.shape == (h, w) and _same(reuse._ids_source, ids)
        # The same ids object as the reused pair's, for the same image size: validated and converted then.
        self.ids = reuse.ids if same_ids else _check_ids(ids, (h, w))
        self._ids_source = _ref(ids)
        colour.check_space(colour_space)
        check_choice(pool, ("mean", "median"), "pool")
        check_choice(surround, llab.SURROUNDS, "surround")
        check_choice(chroma, llab.CHROMAS, "chroma")
        if white_luminance is None:
            raise ValueError(
                "white_luminance is required: the input luminance of the reference white "
                "(e.g. the light source's), which maps to Y = 100"
            )
        if not (np.isfinite(luminance) and luminance > 0):
            raise ValueError(f"luminance must be a positive absolute luminance in cd/m^2, got {luminance}")
        if (fov_x is None) == (ppd is None):
            raise ValueError("give exactly one of fov_x (camera aperture, degrees) or ppd (pixels per degree)")
        if fov_x is not None:
            if not (np.isfinite(fov_x) and 0 < fov_x < 180):
                raise ValueError(f"fov_x must lie in (0, 180) degrees, got {fov_x}")
            viewing = ("camera", w, h, float(fov_x), None if fov_y is None else float(fov_y))
        else:
            viewing = ("ppd", w, h, float(ppd))
        # The same viewing as the reused pair's: its field (and its extents on the device) serve.
        same_field = reuse is not None and reuse._viewing == viewing
        if same_field:
            self.field = reuse.field
        elif fov_x is not None:
            self.field = VisualField.from_camera(w, h, fov_x=float(fov_x), fov_y=fov_y)
        else:
            self.field = VisualField.from_ppd(w, h, ppd=float(ppd))
        self._viewing = viewing
        matrix = colour.to_xyz_matrix(colour_space, white_luminance=white_luminance)

        t0 = time.perf_counter()
        self.shape = (h, w)
        self.pool, self.surround, self.chroma, self.luminance = pool, surround, chroma, float(luminance)
        ref_count, test_count = (None, None) if counts is None else counts
        image1 = ids_device = None
        for p in kept:
            for q in ((p.prepared("reference"), p.prepared("test")) if isinstance(p, Comparison) else (p,)):
                if image1 is None and q.holds(reference, ref_count, matrix):
                    image1 = q.image
        if reuse is not None and same_ids and reuse.invalid == 0:
            ids_device = reuse._F.ids
        counts = (None, None) if counts is None else tuple(
            None if c is None else kernels.to_device(c) for c in counts)
        args = dict(rgb1=kernels.to_device(ref), rgb2=kernels.to_device(tst), shape=(h, w), matrix=matrix,
                    field=self.field, ids=self.ids, count1=counts[0], count2=counts[1], image1=image1,
                    ids_device=ids_device, like=reuse._F if same_field else None)
        self._F, self._I1, self._I2, self._invalid = kernels.prepare(**args, settle=not defer)
        # A deferred pair taken to be valid everywhere: checked at the first query (:meth:`_settle`).
        self._pending = args if self._invalid is None else None
        self.prepare_seconds = time.perf_counter() - t0
        # Each image as given (weakly: no copy is kept alive), with its white: what a later pair may reuse.
        self._sources = ((_ref(reference), _ref(ref_count)), (_ref(test), _ref(test_count)), matrix.tobytes())
        self._params = {
            "shape": [h, w], "colour_space": colour_space, "white_luminance": float(white_luminance),
            "luminance": self.luminance, "pool": pool, "surround": surround, "chroma": chroma,
            "ids": self.ids is not None,
        }

    def _settle(self) -> bool:
        """Check a deferred pair (``from_accumulations(defer=True)``); True where it was prepared again.

        Waits for the device: after it the inputs are no longer read. Where the
        test turns out to hold invalid pixels, the pair is prepared again as an
        undeferred one would be, and earlier results must be computed again.
        """
        args = self._pending
        if args is None:
            return False
        self._pending = None
        invalid = self._I2.invalid
        kernels.sync()
        if invalid == 0:
            self._invalid = 0
            return False
        self._F, self._I1, self._I2, self._invalid = kernels.prepare(**args)
        return True

    @property
    def invalid(self) -> int:
        """Pixels invalid in either image (excluded from every target and surround)."""
        self._settle()
        return self._invalid

    @property
    def params(self) -> dict:
        """Resolved parameters of the pair, JSON-serialisable."""
        return {**self._params, "invalid_pixels": self.invalid, **self.field.params}

    def prepared(self, which: str) -> "Prepared":
        """The ``"reference"`` or ``"test"`` image as laid out on the device, for a later pair's ``reuse``.

        It holds the device arrays only, not the comparison (a monitor keeps the
        estimate it will compare against for several passes).
        """
        test = which == "test"
        image = self._image(which)
        source, count = self._sources[test]
        return Prepared(source, count, self._sources[2], image)

    def _image(self, which: str) -> kernels.DeviceImage:
        """The ``"reference"`` or ``"test"`` image on the device, the pair settled first."""
        check_choice(which, ("reference", "test"), "which")
        self._settle()
        return self._I2 if which == "test" else self._I1

    def focus_counts(self, which: str) -> np.ndarray:
        """(H, W) float64: the ``"reference"`` or ``"test"`` accumulation's sample counts summed over each focus.

        Section IV-A's focus, clipped at the edges, as :func:`monitor.stopping.focus_sum`
        sums it on the host (the same values: sums of whole numbers below 2^24 per
        pixel), from the counts already on the device. For pairs made by
        :meth:`from_accumulations`.
        """
        image = self._image(which)
        if image.count is None:
            raise ValueError("focus_counts needs a pair of accumulations (Comparison.from_accumulations)")
        return kernels.focus_sums(image.count, self._F)

    @classmethod
    def from_accumulations(cls, reference_sum, reference_count, test_sum, test_count, *,
                           reuse: "Comparison | None" = None, defer: bool = False, **options) -> "Comparison":
        """The pair as progressive accumulations: each pixel's image is ``sum / count``.

        ``*_sum`` are (H, W, 3) radiance sums, ``*_count`` (H, W) sample counts or
        ``None`` (the sum is the image itself). Pixels with no sample in either
        accumulation are invalid (counted, excluded). Saves dividing and copying
        the images on the host: the division runs in the kernel that prepares them.
        Keyword options are those of :class:`Comparison`.

        ``reuse``: an earlier comparison, or a sequence of comparisons and
        :meth:`prepared` images, one of which holds these very
        ``reference_sum`` and ``reference_count`` objects, unchanged since, as
        its reference or its test (a monitor comparing each pass against one
        kept estimate): that prepared image is taken instead of preparing it
        again, when the white is the same and it is valid everywhere. The first
        comparison also gives its ids, when ``ids`` is the very object it was
        given, and its viewing field. What matches nothing is ignored.

        ``defer``: return without waiting for the device to prepare the pair,
        taking the test to be valid everywhere when the reference is; the first
        query (or ``invalid``, ``params``) checks it, preparing the pair again
        where it was not. The device then prepares the images while the caller
        sets up its first query. The arrays given must stay unchanged until that
        query returns (a render loop's monitor: the update returns after it).
        """
        counts = []
        for name, c, img in (("reference", reference_count, reference_sum), ("test", test_count, test_sum)):
            if c is not None:
                c = np.asarray(c)
                if c.shape != np.shape(img)[:2]:
                    raise ValueError(f"{name} count must have the image's shape {np.shape(img)[:2]}, got {c.shape}")
            counts.append(c)
        options = {**_OPTIONS, **options}
        unknown = set(options) - set(_OPTIONS)
        if unknown:
            raise TypeError(f"unknown options {sorted(unknown)}; the options are those of Comparison")
        obj = cls.__new__(cls)
        obj._init(reference_sum, test_sum, tuple(counts), reuse=reuse, defer=bool(defer), **options)
        return obj

    def dist(self, centres, *, with_background: bool = False, with_counts: bool = False, layout: str = "auto"):
        """dist(p) at the flat pixel indices ``centres`` (row-major), float32.

        With ``with_background`` also returns both images' Y_b (percent) there;
        with ``with_counts`` (a pair from :meth:`from_accumulations` with both
        counts) the two counts summed over each centre's focus window, float64.
        ``layout`` only changes the speed (see :func:`monitor.kernels.dist`).
        """
        c = np.asarray(centres)
        if c.size and (c.min() < 0 or c.max() >= self.shape[0] * self.shape[1]):
            raise ValueError(f"centres must be flat pixel indices in [0, {self.shape[0] * self.shape[1]})")
        while True:
            out = kernels.dist(
                c, self._F, self._I1, self._I2, pool=self.pool, surround=self.surround,
                luminance=self.luminance, chroma=self.chroma, with_background=with_background,
                with_counts=with_counts, layout=layout,
            )
            if not self._settle():
                return out

    def draw_centres(self, n: int, *, seed: int = 0, sampling: str = "uniform") -> np.ndarray:
        """The flat indices of the pixels :meth:`global_distance` evaluates (same arguments)."""
        if int(n) < 1:
            raise ValueError(f"n must be a positive number of sampled pixels, got {n}")
        check_choice(sampling, ("uniform", "stratified"), "sampling")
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

    def global_distance(self, *, n: int = 2000, seed: int = 0, sampling: str = "uniform") -> GlobalDistance:
        """Section V-D: mean of dist over ``n`` random pixels (seeded).

        ``sampling="uniform"`` (the paper) draws pixels uniformly with
        replacement. ``"stratified"`` draws one pixel in each cell of a jittered
        grid of about ``n`` equal cells: still unbiased, with a smaller error
        where the map is spatially smooth; its standard error is the
        conservative collapsed-strata estimate from pairs of neighbouring cells.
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
        from .quadtree import adaptive_map

        return adaptive_map(self, **kwargs)


#: Keyword options of :class:`Comparison` and their defaults, from its signature.
_OPTIONS = {name: p.default for name, p in inspect.signature(Comparison.__init__).parameters.items()
            if p.kind is p.KEYWORD_ONLY}
_COMPARISON_KEYS = tuple(_OPTIONS)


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
