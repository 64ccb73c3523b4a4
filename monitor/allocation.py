"""Distance-steered sample allocation: a distance map sets the next pass's budget.

A per-pixel distance map (the adaptive quadtree map of Section V-E, cheap, or
the full map of Section V-B) between two estimates says where the image is
still visibly unconverged. :class:`Allocator` turns it into an integer number
of samples per pixel for the next pass:

1. *spread*: the map is dilated (a separable max filter of radius ``spread``)
   and then blurred (a separable box filter of the same radius), so that the
   neighbours of a noisy region are sampled too and the quadtree's block edges
   do not show in the budget;
2. *pixel noise* (when the render's half buffer is given): within the map's regions,
   which hold no detail finer than a focus, the spread map is multiplied by the square
   root of each pixel's noise relative to the image's (:func:`pixel_error`, Cycles'
   per-pixel error; capped at :data:`NOISE_CAP` times the mean, dilated by a pixel), so
   that the samples go to the pixels that are noisy, fireflies first. The first-order
   optimum for a mean of errors that fall like ``1 / sqrt(n)`` puts samples in
   proportion to each pixel's noise to the power 2/3; the square root stays on the safe
   side of it, for a noise measured from a few samples;
3. *floor*: the weights are ``floor + (1 - floor) * map / mean(map)``; their mean
   is 1, so every pixel expects at least ``floor`` times the mean budget and no
   pixel starves (the map is an estimate: a pixel it calls converged may not be);
4. *rounding*: ``spp_per_pixel * weights`` is rounded to integers by systematic
   stochastic rounding (one seeded uniform offset on the running sum), which is
   unbiased per pixel, keeps each pixel within one sample of its real-valued
   share, and spends the total ``spp_per_pixel * H * W`` exactly when that is a
   whole number (otherwise its floor or ceiling).

``mode="uniform"`` returns the constant budget, for comparison.

Steps 1 and 2 run on the device (Dr.Jit, float64), where a pass's per-pixel work is a small
share of the pass; every operation is the one numpy would do, in its order, so a budget does
not depend on where it was computed. The means and the running sum stay on the host (a
parallel sum's order would depend on the threads).

References
----------
Albin et al. 2002, Sections V-B and V-E (the maps). Dammertz, Hanika, Keller and
Lensch, "A hierarchical automatic stopping condition for Monte Carlo global
illumination", WSCG 2010, Section 2.1, as Blender Cycles computes it
(``intern/cycles/kernel/film/adaptive_sampling.h``): the per-pixel error.
"""

from __future__ import annotations

import math

import drjit as dr
import numpy as np

from .backend import jit
from .kernels.device import to_device
from .options import FAR_GROWTH, FAR_RATIO, PASS_GROWTH
from .validation import check_choice, is_number

MODES = ("adaptive", "uniform")
SOURCES = ("quadtree", "full")
QUADTREE_KEYS = ("alpha", "k", "min_size", "n")
#: Draws per quadtree region for allocation maps (the display default is 64): the map is
#: spread, floored and normalised before it sets a budget, so few draws suffice.
ALLOCATION_N = 8
#: A pixel's noise counts at most this many times the image's mean noise (step 2): a
#: firefly seen in a few samples draws at most sqrt(16) = 4 times its region's share.
NOISE_CAP = 16.0


def pass_mean(spp: float, pass_spp: int, max_spp: float | None = None, *, ratio: float | None = None) -> int:
    """The next pass's mean budget after a mean of ``spp`` samples per pixel: passes of 1, 2,
    4, ... spp, each at most :data:`~monitor.options.PASS_GROWTH` of the spp so far, up to
    ``pass_spp``; and not past ``max_spp`` (at least 1).

    The stop lands ``patience - 1`` passes after the first update below the threshold;
    passes that grow with the render keep that within a quarter of the spp, also where a
    scene converges in a few passes. Powers of two keep the passes on the grid of
    ``pass_spp`` once they reach it (when it is one).

    ``ratio``: the monitor's estimate over its threshold (the update's, NaN or None where it
    has none). While it is :data:`~monitor.options.FAR_RATIO` or more, the pass doubles, up to
    :data:`~monitor.options.FAR_GROWTH` of the spp so far: far from the stop the passes need no
    fine grid, and each update costs the same at any spp. A doubled pass starts where the spp
    is a multiple of it, so the passes never step over a multiple of a larger one (64 spp is
    always a pass's end). Below 1 (the estimate under the threshold: a stop waits on the next
    update), the pass halves: the confirming update needs new centres more than many samples,
    and a pass after one that did not stop ends back on the grid.
    """
    share = spp * PASS_GROWTH
    size = pass_spp if share >= pass_spp else min(pass_spp, 2 ** math.floor(math.log2(max(share, 1.0))))
    far = spp * FAR_GROWTH
    if ratio is not None and ratio >= FAR_RATIO and far >= 2 * size:  # NaN: not far
        grown = size * 2 ** math.floor(math.log2(far / size))
        while grown > size and math.fmod(spp, grown) != 0:
            grown //= 2
        size = grown
    elif ratio is not None and ratio < 1:  # NaN: no stop waits
        size = max(1, size // 2)
    elif math.fmod(spp, size) >= 1:
        size -= math.floor(math.fmod(spp, size))
    if max_spp is not None and spp + size > max_spp:
        size = max(1, math.floor(max_spp - spp + 1e-9))
    return int(size)


def _filter1d(a, shape: tuple[int, int], radius: int, axis: int, reduce: str):
    """Max or mean of the flat device map ``a`` over a window of ``2 radius + 1`` pixels along ``axis``,
    edges replicated.

    The shifts ``d = -radius .. radius`` are taken in turn (pixel i reads ``a[i + d]``, or the
    edge's value past an edge), the order a padded copy would give them: the sums of a numpy
    filter over a padded copy, bit for bit.
    """
    m = jit()
    h, w = (dr.opaque(m.Int32, v) for v in shape)  # one kernel for every image size
    i = dr.arange(m.Int32, shape[0] * shape[1])
    y, x = i // w, i % w
    out = None
    for d in range(-radius, radius + 1):
        j = dr.clip(y + d, 0, h - 1) * w + x if axis == 0 else y * w + dr.clip(x + d, 0, w - 1)
        v = dr.gather(m.Float64, a, m.UInt32(j))
        out = v if out is None else dr.maximum(out, v) if reduce == "max" else out + v
    # opaque: Dr.Jit turns a division by a literal into a product with its reciprocal, not the same bits
    return out if reduce == "max" else out / dr.opaque(m.Float64, 2 * radius + 1)


def spread_map(distance_map, radius: int) -> np.ndarray:
    """Dilate then box-blur an (H, W) map by ``radius`` pixels (separable, edges replicated), on the device.

    Undefined (NaN) pixels take the map's largest finite value first, so regions
    the metric could not score are sampled as if they were the worst.
    """
    m = np.asarray(distance_map, dtype=np.float64)
    if m.ndim != 2:
        raise ValueError(f"distance map must be (H, W), got shape {m.shape}")
    if int(radius) != radius or radius < 0:
        raise ValueError(f"spread must be a non-negative whole number of pixels, got {radius}")
    r = int(radius)
    finite = np.isfinite(m)
    m = np.where(finite, m, m[finite].max() if finite.any() else 0.0)
    if r == 0 or m.size == 0:
        return m
    a = to_device(m)
    for reduce in ("max", "mean"):
        for axis in (0, 1):
            a = _filter1d(a, m.shape, r, axis, reduce)
    return a.numpy().reshape(m.shape)


def pixel_error(accum_sum, count, sum_half, count_half, *, exposure: float = 0.0) -> np.ndarray:
    """(H, W) per-pixel error of an accumulation from one of its halves; inf where either has no sample.

    ``sum_c |I_c - A_c| / (1e-4 + n(I))`` with ``I`` the mean of all of a pixel's
    samples, ``A`` the mean of half of them and ``n(I)`` the square root of the
    intensity ``I_r + I_g + I_b`` below 1 and the intensity itself above (Dammertz et al.
    2010, Section 2.1, as Cycles computes it). ``exposure``: stops of film exposure,
    which multiply both means (the display viewing's). Computed on the device, in float64,
    each operation as IEEE 754 rounds it on the host.
    """
    j = jit()
    scale = 2.0 ** float(exposure)
    s = np.asarray(accum_sum, dtype=np.float64)
    shape = s.shape[:2]
    n, m = (to_device(np.broadcast_to(np.asarray(c, dtype=np.float64), shape)) for c in (count, count_half))
    full_sum, half_sum = to_device(s), to_device(np.asarray(sum_half, dtype=np.float64))
    i = dr.arange(j.UInt32, shape[0] * shape[1])
    difference = intensity = None
    for c in range(3):  # pixels without samples give inf or NaN here, dropped below
        full = dr.gather(j.Float64, full_sum, 3 * i + c) / n * scale
        part = dr.gather(j.Float64, half_sum, 3 * i + c) / m * scale
        d = dr.abs(full - part)
        difference, intensity = (d, full) if c == 0 else (difference + d, intensity + full)
    normalise = dr.select(intensity < 1.0, dr.sqrt(dr.maximum(intensity, 0.0)), intensity)
    error = difference / (1e-4 + normalise)
    error = dr.select((n > 0) & (m > 0) & dr.isfinite(error), error, dr.inf)
    return error.numpy().reshape(shape)


def relative_noise(error) -> np.ndarray:
    """A :func:`pixel_error` map over its finite mean, capped at :data:`NOISE_CAP`; 1 where it is not finite."""
    e = np.asarray(error, dtype=np.float64)
    finite = np.isfinite(e)
    mean = float(e[finite].mean()) if finite.any() else 0.0
    if not mean > 0:
        return np.ones(e.shape)
    return np.where(finite, np.minimum(e / mean, NOISE_CAP), 1.0)


def weights(distance_map, floor: float) -> np.ndarray:
    """``floor + (1 - floor) * map / mean(map)``: mean 1, at least ``floor`` everywhere.

    A map that is zero everywhere (identical estimates) gives uniform weights.
    """
    m = np.asarray(distance_map, dtype=np.float64)
    mean = float(m.mean())
    if not mean > 0:
        return np.ones_like(m)
    return floor + (1.0 - floor) * m / mean


def stochastic_round(values, rng: np.random.Generator, *, scale: float = 1.0) -> np.ndarray:
    """Round non-negative reals ``scale * values`` to int32 by systematic sampling on their running sum.

    Each output is ``floor(v)`` or ``ceil(v)`` with expectation ``v``; the total
    is ``floor(sum + u)`` for one uniform ``u``, i.e. exactly the sum when the sum
    is a whole number.
    """
    v = np.asarray(values, dtype=np.float64)
    if v.size == 0:
        return np.zeros(v.shape, dtype=np.int32)
    c = np.cumsum(v.ravel())
    scale = float(scale)
    total = float(c[-1]) * scale  # the last scaled value, as the host's product gives it
    # Float round-off must not cost or add a sample.
    last = round(total) if abs(total - round(total)) < 1e-6 * max(1.0, total) else None
    c *= scale
    if last is not None:
        c[-1] = last
    if c.size > 1 and c[-1] < c[-2]:
        c = np.maximum.accumulate(c)  # (a running sum of non-negative values is already monotone)
    c += rng.random()
    edges = np.floor(c, out=c)
    out = np.empty(v.size, dtype=np.int32)
    out[0] = edges[0]  # floor(0 + u) = 0
    np.subtract(edges[1:], edges[:-1], out=out[1:], casting="unsafe")
    return out.reshape(v.shape)


class Allocator:
    """Per-pixel sample budgets from distance maps.

    Parameters
    ----------
    mode
        ``adaptive`` (budgets follow the map) or ``uniform`` (the constant budget).
    source
        Map made from a :class:`~monitor.distance.Comparison`: ``quadtree``
        (Section V-E, a few hundred dist evaluations) or ``full`` (Section V-B,
        every pixel).
    floor
        Fraction in [0, 1] of the mean budget that every pixel expects; 1 is uniform.
    spread
        Radius in pixels of the dilation and blur applied to the map.
    seed
        Seed of the stochastic rounding and of the quadtree's draws, combined
        with the ``step`` of each call so that every pass gets its own draws.
    quadtree
        Options of :meth:`~monitor.distance.Comparison.adaptive_map`
        (``alpha``, ``k``, ``min_size``, ``n``) over the allocation defaults
        (``n = 8``, ``min_size`` the focus width; :meth:`quadtree_options`).
    """

    def __init__(self, *, mode: str = "adaptive", source: str = "quadtree", floor: float = 0.25,
                 spread: int = 2, seed: int = 0, quadtree: dict | None = None):
        check_choice(mode, MODES, "mode")
        check_choice(source, SOURCES, "source")
        if not (is_number(floor) and 0.0 <= floor <= 1.0):
            raise ValueError(f"floor must be a fraction of the mean budget in [0, 1], got {floor!r}")
        if isinstance(spread, bool) or not isinstance(spread, (int, np.integer)) or spread < 0:
            raise ValueError(f"spread must be a non-negative whole number of pixels, got {spread}")
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
        quadtree = dict(quadtree or {})
        unknown = sorted(set(quadtree) - set(QUADTREE_KEYS))
        if unknown:
            raise ValueError(f"quadtree options must be among {', '.join(QUADTREE_KEYS)}, got {', '.join(unknown)}")
        self.mode, self.source, self.floor = mode, source, float(floor)
        self.spread, self.seed, self.quadtree = int(spread), int(seed), quadtree

    @property
    def params(self) -> dict:
        """Resolved parameters, JSON-serialisable; ``Allocator(**params)`` rebuilds it."""
        return {"mode": self.mode, "source": self.source, "floor": self.floor, "spread": self.spread,
                "seed": self.seed, "quadtree": dict(self.quadtree)}

    def __repr__(self) -> str:
        return "Allocator(" + ", ".join(f"{k}={v!r}" for k, v in self.params.items()) + ")"

    def _rng(self, step: int) -> np.random.Generator:
        return np.random.default_rng([self.seed, int(step)])

    def distance_map(self, comparison, *, step: int = 0, initial=None) -> np.ndarray:
        """The (H, W) map of ``comparison`` named by ``source``, float64, NaN where undefined.

        ``initial``: ``(centres, values)`` already evaluated (the global
        distance's draws), reused by the quadtree instead of drawn again.
        """
        if self.source == "full":
            return comparison.full_map().map.astype(np.float64)
        seed = int(self._rng(step).integers(0, 2**31))
        return comparison.adaptive_map(**self.quadtree_options(comparison), seed=seed,
                                       initial=initial).map.astype(np.float64)

    def quadtree_options(self, comparison) -> dict:
        """The quadtree options used on ``comparison``: ``quadtree`` over the allocation defaults.

        dist pools over the focus (2 degrees), so the map holds little detail finer
        than a focus: regions stop splitting at the focus width (``min_size``),
        with ``n = 8`` draws each (:data:`ALLOCATION_N`).
        """
        f = comparison.field
        width = float(np.mean(f.focus_x[0] + f.focus_x[1] + 1))
        return {"n": ALLOCATION_N, "min_size": max(4, int(round(width))), **self.quadtree}

    def budget(self, comparison_or_map, spp_per_pixel: float, shape=None, *, step: int = 0) -> np.ndarray:
        """(H, W) int32 samples for the next pass, ``spp_per_pixel`` on average.

        ``comparison_or_map`` is a :class:`~monitor.distance.Comparison` (its map
        is made from ``source``), a result with a ``.map`` (DistanceMap,
        AdaptiveMap) or an (H, W) array; uniform mode only reads its shape, and
        accepts ``None`` when ``shape`` is given.
        """
        if not (is_number(spp_per_pixel) and spp_per_pixel > 0):
            raise ValueError(f"spp_per_pixel must be a positive finite mean budget, got {spp_per_pixel!r}")
        m, have = self._map(comparison_or_map, step)
        if have is None and shape is None:
            raise ValueError("give a distance map, a Comparison or a shape to allocate over")
        want = have
        if shape is not None:
            want = tuple(int(s) for s in shape)
            if len(want) != 2 or min(want) < 1:
                raise ValueError(f"shape must be (H, W) with positive sides, got {tuple(shape)}")
            if have is not None and have != want:
                raise ValueError(f"distance map has shape {have} but the budget asks for {want}")
        return self.round(np.ones(want) if m is None else self.weights(m), spp_per_pixel, step=step)

    def weights(self, distance_map, noise=None) -> np.ndarray:
        """The (H, W) weights (mean 1) of a distance map: spread, times the square root of
        ``noise`` (a :func:`relative_noise` map, or None), then floored (steps 1-3)."""
        m = spread_map(distance_map, self.spread)
        if noise is not None:
            m = m * np.sqrt(spread_map(noise, 1))
        return weights(m, self.floor)

    def round(self, w, spp_per_pixel: float, *, step: int = 0) -> np.ndarray:
        """Step 4: ``spp_per_pixel * w`` as int32 samples, seeded by ``(seed, step)``.

        With :meth:`weights`, the two halves of :meth:`budget`.
        """
        return stochastic_round(w, self._rng(step), scale=spp_per_pixel)

    def _map(self, source, step):
        """``(map or None, its shape or None)``; no map is made in uniform mode."""
        if source is None:
            return None, None
        if hasattr(source, "dist") and hasattr(source, "field"):  # a Comparison
            shape = tuple(source.shape)
            return (None if self.mode == "uniform" else self.distance_map(source, step=step)), shape
        m = np.asarray(getattr(source, "map", source), dtype=np.float64)
        if m.ndim != 2:
            raise ValueError(f"distance map must be (H, W), got shape {m.shape}")
        if np.any(m[np.isfinite(m)] < 0):
            raise ValueError("distance map must be non-negative (Delta E_L values)")
        return (None if self.mode == "uniform" else m), m.shape
