"""Adaptive distance map by recursive subdivision (paper Section V-E).

Reading of the printed (inverted) condition, docs/reading-the-paper.md
section 9: a region's value ``d`` is the Monte Carlo mean of dist over pixels
drawn in it; if at least ``alpha`` percent of the drawn values lie within
``[d - k, d + k]`` the region is a leaf with value ``d``, otherwise it is split
at its midpoints into four (images need not be 2^n x 2^n) until a side would
fall below ``min_size``.

Children reuse the draws of their parent that fall inside them and draw only
the rest, and a pixel is never evaluated twice; each level of the tree is one
kernel launch. The area-weighted mean of the leaves is the map's global
distance.

References
----------
Albin et al. 2002, Section V-E and Section VI-B-3.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .distance import _Result


@dataclass(frozen=True)
class AdaptiveMap(_Result):
    """Quadtree leaves ``(y0, x0, h, w, value)`` and the map they paint."""

    leaves: list = field(default_factory=list, repr=False)
    map: np.ndarray = field(default=None, repr=False)
    mean: float = float("nan")
    evaluated: int = 0
    levels: int = 0

    def to_dict(self) -> dict:
        d = super().to_dict()
        d.pop("leaves", None)
        d["n_leaves"] = len(self.leaves)
        return d


def adaptive_map(comparison, *, alpha: float = 90.0, k: float = 1.0, min_size: int = 16,
                 n: int = 64, seed: int = 0, initial=None) -> AdaptiveMap:
    """Quadtree distance map of a :class:`~monitor.distance.Comparison`.

    Parameters
    ----------
    alpha
        Percentage in [0, 100] of a region's drawn values that must lie within
        ``k`` of its mean for the region to be a leaf.
    k
        Half-width of that interval, in Delta E_L units.
    min_size
        Regions are not split below this side length (pixels).
    n
        Pixels drawn per region (at most its area), with replacement.
    seed
        Seed of the draws.
    initial
        ``(centres, values)`` already evaluated (e.g. a global distance's draws,
        ``GlobalDistance.centres`` and ``.values``): the root inherits them as its
        draws, so they are reused instead of drawn again.
    """
    if not 0.0 <= alpha <= 100.0:
        raise ValueError(f"alpha must be a percentage in [0, 100], got {alpha}")
    if not k >= 0:
        raise ValueError(f"k must be a non-negative distance, got {k}")
    if int(min_size) < 1 or int(n) < 1:
        raise ValueError(f"min_size and n must be positive, got {min_size} and {n}")
    t0 = time.perf_counter()
    H, W = comparison.shape
    rng = np.random.default_rng(seed)
    known = np.zeros(H * W, dtype=bool)
    value = np.full(H * W, np.nan, dtype=np.float32)

    # Each open region: (y0, x0, h, w, inherited draws as flat indices).
    root = np.empty(0, dtype=np.int64)
    if initial is not None:
        root = np.asarray(initial[0], dtype=np.int64)
        vals = np.asarray(initial[1], dtype=np.float32)
        if root.shape != vals.shape or (root.size and (root.min() < 0 or root.max() >= H * W)):
            raise ValueError("initial must be (centres, values) of equal length with centres in the image")
        value[root] = vals
        known[root] = True
    regions = [(0, 0, H, W, root)]
    leaves = []
    levels = 0
    while regions:
        levels += 1
        draws = []
        for y0, x0, h, w, inherited in regions:
            want = min(int(n), h * w)
            extra = max(want - len(inherited), 0)
            ys = rng.integers(y0, y0 + h, size=extra)
            xs = rng.integers(x0, x0 + w, size=extra)
            draws.append(np.concatenate([inherited, ys * W + xs]))
        todo = np.unique(np.concatenate(draws))
        todo = todo[~known[todo]]
        if todo.size:
            value[todo] = comparison.dist(todo)
            known[todo] = True
        nxt = []
        for (y0, x0, h, w, _), idx in zip(regions, draws):
            v = value[idx]
            v = v[np.isfinite(v)]
            d = float(v.mean()) if v.size else float("nan")
            inside = float(np.mean(np.abs(v - d) <= k)) * 100.0 if v.size else 100.0
            if inside >= alpha or h < 2 * min_size or w < 2 * min_size:
                leaves.append((y0, x0, h, w, d))
                continue
            hh, hw = h // 2, w // 2
            ry, rx = idx // W, idx % W
            for cy0, ch in ((y0, hh), (y0 + hh, h - hh)):
                for cx0, cw in ((x0, hw), (x0 + hw, w - hw)):
                    sel = (ry >= cy0) & (ry < cy0 + ch) & (rx >= cx0) & (rx < cx0 + cw)
                    nxt.append((cy0, cx0, ch, cw, idx[sel]))
        regions = nxt

    m = np.full((H, W), np.nan, dtype=np.float32)
    area = total = 0.0
    for y0, x0, h, w, d in leaves:
        m[y0:y0 + h, x0:x0 + w] = d
        if np.isfinite(d):
            area += h * w
            total += h * w * d
    return AdaptiveMap(
        params={**comparison.params, "alpha": alpha, "k": k, "min_size": int(min_size), "n": int(n), "seed": seed},
        seconds=time.perf_counter() - t0, leaves=leaves, map=m,
        mean=total / area if area else float("nan"), evaluated=int(known.sum()), levels=levels,
    )
