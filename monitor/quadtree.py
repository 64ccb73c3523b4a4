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

from .results import Result


@dataclass(frozen=True)
class AdaptiveMap(Result):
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

    # The open regions of a level as arrays (y0, x0, h, w), and their inherited draws:
    # flat pixel indices with the region of each, grouped by region.
    inherited = np.empty(0, dtype=np.int64)
    if initial is not None:
        inherited = np.asarray(initial[0], dtype=np.int64)
        vals = np.asarray(initial[1], dtype=np.float32)
        if inherited.shape != vals.shape or (inherited.size and (inherited.min() < 0 or inherited.max() >= H * W)):
            raise ValueError("initial must be (centres, values) of equal length with centres in the image")
        value[inherited] = vals
        known[inherited] = True
    y0, x0, h, w = (np.array([v], dtype=np.int64) for v in (0, 0, H, W))
    owner = np.zeros(inherited.size, dtype=np.int64)
    leaves = []
    levels = 0
    while y0.size:
        levels += 1
        R = y0.size
        # Up to n draws per region (at most its area): the inherited ones, then new ones.
        extra = np.maximum(np.minimum(int(n), h * w) - np.bincount(owner, minlength=R), 0)
        new = np.repeat(np.arange(R), extra)
        ys = rng.integers(y0[new], (y0 + h)[new])
        xs = rng.integers(x0[new], (x0 + w)[new])
        lab = np.concatenate([owner, new])
        order = np.argsort(lab, kind="stable")
        idx, lab = np.concatenate([inherited, ys * W + xs])[order], lab[order]
        todo = np.unique(idx)
        todo = todo[~known[todo]]
        if todo.size:
            value[todo] = comparison.dist(todo)
            known[todo] = True
        # Each region's mean of its finite draws, and the percentage of them within k of it.
        v = value[idx].astype(np.float64)
        fin = np.isfinite(v)
        cnt = np.bincount(lab[fin], minlength=R)
        with np.errstate(invalid="ignore", divide="ignore"):
            d = np.bincount(lab[fin], weights=v[fin], minlength=R) / cnt
            close = fin & (np.abs(v - d[lab]) <= k)
            inside = np.where(cnt > 0, 100.0 * np.bincount(lab[close], minlength=R) / cnt, 100.0)
        leaf = (inside >= alpha) | (h < 2 * min_size) | (w < 2 * min_size)
        leaves += [(int(a), int(b), int(c), int(e), float(f))
                   for a, b, c, e, f in zip(y0[leaf], x0[leaf], h[leaf], w[leaf], d[leaf])]
        # The others split at their midpoints into four (top left, top right, bottom left,
        # bottom right), each inheriting the draws that fall inside it.
        split = np.flatnonzero(~leaf)
        hh, hw = h[split] // 2, w[split] // 2
        sy, sx, sh, sw = y0[split], x0[split], h[split], w[split]
        y0 = np.stack([sy, sy, sy + hh, sy + hh], axis=1).ravel()
        x0 = np.stack([sx, sx + hw, sx, sx + hw], axis=1).ravel()
        h = np.stack([hh, hh, sh - hh, sh - hh], axis=1).ravel()
        w = np.stack([hw, sw - hw, hw, sw - hw], axis=1).ravel()
        rank = np.full(R, -1)
        rank[split] = np.arange(split.size)
        go = rank[lab] >= 0
        idx, lab = idx[go], lab[go]
        r = rank[lab]
        child = 4 * r + 2 * (idx // W >= sy[r] + hh[r]) + (idx % W >= sx[r] + hw[r])
        order = np.argsort(child, kind="stable")
        inherited, owner = idx[order], child[order]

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
