"""The policies' measured pairs and their corrections (docs/stopping.md).

Each policy compares two estimates and multiplies the distance measured at a
centre by the ratio of standard deviations of the compared difference and of the
current estimate's error, with the sample counts summed over that centre's focus
(Section IV-A): ``previous`` by ``sqrt(S / M)`` (:func:`previous_factor`),
``split`` by ``sqrt(N_e N_o) / (N_e + N_o)`` (:func:`split_factor`),
``reference`` by 1.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..distance import PreparedImage


@dataclass(frozen=True)
class Snapshot:
    """An accumulation ``previous`` keeps to compare later updates against: its mean ``spp``, arrays and
    their prepared image (None until it is first compared)."""

    spp: float
    sum: np.ndarray
    count: np.ndarray
    prepared: PreparedImage | None = None


def accumulation(name, accum_sum, count, *, floor=None):
    """Validated (sum (H, W, 3), count (H, W)) of one accumulation, as given (no copies).

    ``floor``: the validated count of an earlier update; the count must not be
    below it anywhere (one comparison then shows it non-negative too).
    """
    s = np.asarray(accum_sum)
    if s.ndim != 3 or s.shape[2] != 3 or s.dtype.kind not in "iuf":  # real numbers: not bool, complex or text
        raise ValueError(f"{name} sum must be an (H, W, 3) numeric array, got shape {s.shape} of {s.dtype}")
    c = np.asarray(count)
    if c.ndim == 3 and c.shape[2] == 1:
        c = c[..., 0]
    if c.ndim == 0:
        c = np.full(s.shape[:2], c)
    if c.shape != s.shape[:2] or c.dtype.kind not in "iuf":
        raise ValueError(f"{name} count must be a number or an {s.shape[:2]} array, got shape {c.shape} of {c.dtype}")
    if floor is not None and floor.shape != c.shape:
        raise ValueError(f"accumulation shape changed from {floor.shape} to {c.shape} between updates")
    grew = floor is None or not np.any(c < floor)
    if floor is not None and grew and np.issubdtype(c.dtype, np.integer):
        return s, c
    if np.issubdtype(c.dtype, np.integer):  # finite by type: one reduction checks it
        ok = c.size == 0 or c.min() >= 0
    else:
        ok = bool(np.isfinite(c).all() and (c >= 0).all())
    if not ok:
        raise ValueError(f"{name} count must hold finite non-negative sample counts")
    if not grew:
        raise ValueError("count decreased since an earlier update: give the running accumulation, not one pass")
    return s, c


def mean_count(c) -> float:
    """Mean of a count array (integer counts summed exactly)."""
    return int(c.sum()) / c.size if np.issubdtype(c.dtype, np.integer) else float(c.mean())


def at_most_half(t, spp) -> bool:
    """Whether a snapshot of mean count ``t`` is one ``previous`` (lag "half") may compare ``spp`` against."""
    return t <= spp / 2 * (1 + 1e-9)


def compared_snapshot(history: list, spp: float, lag) -> int | None:
    """Where in ``history`` the snapshot lies that ``previous`` compares an update at mean ``spp`` against,
    or None (warm-up)."""
    if lag == "half":
        older = [i for i, h in enumerate(history) if at_most_half(h.spp, spp)]
        return older[-1] if older else None
    return 0 if len(history) >= lag else None


def keeps(history: list, spp: float, lag) -> bool:
    """Whether ``previous`` keeps the accumulation of an update at mean ``spp``: with lag "half", at doubling spp."""
    return lag != "half" or not history or spp >= 2 * history[-1].spp


def kept_history(history: list, spp: float, lag, new: Snapshot | None) -> list:
    """``history`` after an update at mean ``spp``: those no later update compares against dropped, ``new`` added."""
    h = list(history)
    if lag == "half":
        older = [i for i, s in enumerate(h) if at_most_half(s.spp, spp)]
        if older:
            del h[:older[-1]]
    if new is not None:
        h.append(new)
    if lag != "half":
        del h[:-lag]
    return h


def switches(history: list, spp: float, later: float, keep: bool) -> bool:
    """Whether ``previous`` (lag "half") compares an update at ``later`` spp against a newer snapshot than one at ``spp``.

    ``keep``: the update at ``spp`` is kept too (:func:`keeps`).
    """
    kept = [h.spp for h in history] + ([spp] if keep else [])

    def used(at):
        return max((t for t in kept if at_most_half(t, at)), default=None)

    return used(later) != used(spp)


def focus_bounds(field, shape, ys, xs):
    """Each pixel's focus rows ``[y0, y1)`` and columns ``[x0, x1)`` (Section IV-A), clipped."""
    h, w = shape
    return (np.maximum(ys - field.focus_y[0][ys], 0), np.minimum(ys + field.focus_y[1][ys], h - 1) + 1,
            np.maximum(xs - field.focus_x[0][xs], 0), np.minimum(xs + field.focus_x[1][xs], w - 1) + 1)


def focus_sum(a: np.ndarray, comparison) -> np.ndarray:
    """Sum of the (H, W) array ``a`` over each pixel's focus window (Section IV-A) of ``comparison``, clipped.

    Separable: the window's columns depend on the column only and its rows on the
    row only, so a row pass and a column pass of prefix sums give every window.
    Sums of whole numbers (sample counts) are exact.
    """
    h, w = a.shape
    y0, y1, x0, x1 = focus_bounds(comparison.field, (h, w), np.arange(h), np.arange(w))
    cx = np.zeros((h, w + 1))
    np.cumsum(a, axis=1, out=cx[:, 1:])
    rows = cx[:, x1] - cx[:, x0]
    cy = np.zeros((h + 1, w))
    np.cumsum(rows, axis=0, out=cy[1:])
    return cy[y1] - cy[y0]


def focus_area(comparison) -> np.ndarray:
    """(H, W) float64: each pixel's clipped focus area, the product of its window's height and width."""
    h, w = comparison.shape
    y0, y1, x0, x1 = focus_bounds(comparison.field, (h, w), np.arange(h), np.arange(w))
    return np.outer(y1 - y0, x1 - x0).astype(np.float64)


def previous_factor(before, total):
    """``previous``: ``sqrt(S / M)`` from the focus sums of the old count (S) and the current (S + M).

    In place where it can (a whole map's sums).
    """
    new = np.subtract(total, before, dtype=np.float64)
    out = np.empty(new.shape)
    with np.errstate(invalid="ignore", divide="ignore"):
        np.divide(before, new, out=out)
        np.sqrt(out, out=out)
    out[~(new > 0)] = np.nan
    return out


def split_factor(ne, no):
    """``split``: ``sqrt(N_e N_o) / (N_e + N_o)`` from the halves' focus sums (in place, as above)."""
    out = np.empty(np.broadcast(ne, no).shape)
    np.multiply(ne, no, out=out)
    with np.errstate(invalid="ignore", divide="ignore"):
        np.sqrt(out, out=out)
        np.divide(out, np.add(ne, no), out=out)
    out[~((np.asarray(ne) > 0) & (np.asarray(no) > 0))] = np.nan
    return out
