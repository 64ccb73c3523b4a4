"""A plain, obviously-correct per-pixel implementation of Section V-B, for tests only.

Loops over every pixel of every window with the definitions of
docs/reading-the-paper.md, sections 1-7; no prefix sums, no kernels.
"""

from __future__ import annotations

import math

import numpy as np

from monitor import llab


def extent_pair(n, aperture, alpha_p):
    """Equation (1) by direct ray angles: pixel-centre angle +- alpha_p/2, mapped back."""
    T = math.tan(math.radians(aperture) / 2)
    out_b, out_a = [], []
    for col in range(n):
        i = col + 0.5 - n / 2
        theta = math.atan(2 * i * T / n)
        lo = theta - math.radians(alpha_p) / 2
        hi = theta + math.radians(alpha_p) / 2
        x_lo = n / 2 * math.tan(lo) / T
        x_hi = n / 2 * math.tan(hi) / T
        out_b.append(max(math.floor(i - x_lo + 0.5), 0))
        out_a.append(max(math.floor(x_hi - i + 0.5), 0))
    return np.array(out_b), np.array(out_a)


def pyramid_weight(dx, dy, hx, hy):
    """Background weight ``max(0, 1 - max(|dx|/hx, |dy|/hy))`` (Fig. 4)."""
    return max(0.0, 1.0 - max(abs(dx) / hx, abs(dy) / hy))


def dist_at(y, x, xyz1, xyz2, ids, fld, valid, *, pool="mean", surround="smooth",
            L=llab.L_PAPER, chroma="luo1996"):
    H, W = ids.shape
    fl, fr = fld.focus_x[0][x], fld.focus_x[1][x]
    ft, fb = fld.focus_y[0][y], fld.focus_y[1][y]
    bl, br = fld.background_x[0][x], fld.background_x[1][x]
    bt, bb = fld.background_y[0][y], fld.background_y[1][y]
    if not valid[y, x]:
        return float("nan")  # an invalid centre has no target
    target = []
    sums = [0.0, 0.0]
    wsum = 0.0
    for yy in range(max(y - bt, 0), min(y + bb, H - 1) + 1):
        for xx in range(max(x - bl, 0), min(x + br, W - 1) + 1):
            if not valid[yy, xx]:
                continue
            dx, dy = xx - x, yy - y
            in_focus = -fl <= dx <= fr and -ft <= dy <= fb
            if in_focus and ids[yy, xx] == ids[y, x]:
                target.append((yy, xx))
                continue
            if in_focus:
                w = 1.0
            else:
                hx = bl + 1 if dx < 0 else br + 1
                hy = bt + 1 if dy < 0 else bb + 1
                w = pyramid_weight(dx, dy, hx, hy)
            wsum += w
            sums[0] += w * xyz1[yy, xx, 1]
            sums[1] += w * xyz2[yy, xx, 1]
    if not target:
        return float("nan")
    if wsum > 0:
        Yb = [s / wsum for s in sums]
    else:  # no surround: the whole window, target included
        Yb = [np.mean([img[p][1] for p in target]) for img in (xyz1, xyz2)]
    t = np.array(target)
    c1 = llab.XYZ_to_LLAB(xyz1[t[:, 0], t[:, 1]], Yb[0], L=L, surround=surround, chroma=chroma)
    c2 = llab.XYZ_to_LLAB(xyz2[t[:, 0], t[:, 1]], Yb[1], L=L, surround=surround, chroma=chroma)
    dE = llab.delta_E_L(c1, c2)
    return float(np.median(dE) if pool == "median" else np.mean(dE))


def full_map(xyz1, xyz2, ids, fld, valid=None, **kw):
    H, W = ids.shape
    if valid is None:
        valid = np.ones((H, W), bool)
    return np.array([[dist_at(y, x, xyz1, xyz2, ids, fld, valid, **kw) for x in range(W)] for y in range(H)])
