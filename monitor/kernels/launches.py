"""The distance launches (paper Section V-B, steps 5-10), written once in Dr.Jit.

For any set of centre pixels of a prepared pair (:mod:`monitor.kernels.prepare`)
:func:`dist` computes, per centre and per image, the background luminance
``Y_b`` over the surround, the LLAB viewing conditions it sets, and Delta E_L
over the target, pooled by mean or median.

Cost per centre: the 20-degree background costs O(rows), not O(rows x columns):
for a fixed row offset the pyramid weight is ``min(a, 1 - |dx|/hx)``, flat in the
middle and linear on both sides, so per-row prefix sums of ``Y`` and ``x Y``
(float64) give each row in O(1). The focus (at most a few hundred pixels) is
walked directly, twice: once to move its pixels from pyramid weight to weight 1
and to take the target out of the surround, once for Delta E_L over the target
with the centre's viewing conditions.

Two launches per call: Y_b at every centre (:func:`_background_at`, with on
request both accumulations' sample counts summed over the focus, which the
monitor's calibration needs), then Delta E_L pooled over each target
(:func:`_pooled`). Where both images' Y_b fall in one constant row of Table I,
f(X), f(Y), f(Z) and C_L do not depend on the centre: a per-pixel table
(:func:`_row_table`) leaves two exponentials per focus pixel instead of two
whole LLABs (paper chroma only). Both launches are replayed from ``dr.freeze``
recordings, so a call traces no kernel.

Each step is written once and laid out on SIMD lanes two ways: a lane per
centre (neighbouring centres read neighbouring pixels, as in the full map) or a
lane per focus column of each centre (:class:`_Columns`; scattered centres, as
in the Monte Carlo draws, where a lane per centre would make every gather touch
a cache line per lane).

References
----------
Albin et al. 2002, Sections IV-A, IV-C and V-B; docs/reading-the-paper.md
sections 1-7.
"""

from __future__ import annotations

from dataclasses import dataclass

import drjit as dr
import numpy as np

from .. import llab
from ..backend import jit
from ..validation import check_choice
from .device import launch_input, replay
from .prepare import INVALID_ID, DeviceField, DeviceImage

#: How :func:`dist` lays centres out on SIMD lanes.
LAYOUTS = ("auto", "centres", "columns")

#: Floats per pixel in a Table I row's table (:func:`_row_table`): log f(Y1), log f(Y2), dC^2 + dH^2, pad.
TABLE_STRIDE = 4

#: A Table I row's table is made when its centres' focus pixels number at least this many
#: times the image's pixels (:func:`_table_pays`): a table costs about one LLAB pass.
TABLE_MIN_VISITS = 3.0

#: Largest focus (pixels) the median scratch buffer accepts per centre.
MEDIAN_MAX_FOCUS = 1 << 16

#: Centres of a launch from which the background reads the interleaved sums (made once per
#: pair): fewer read each image's own, unless an earlier launch of the pair has made them.
INTERLEAVE_MIN = 1000


def _params(Y_b, surround, luminance, chroma):
    F_S, F_L, F_C = llab.surround_factors(Y_b, surround=surround)
    s, slope = llab.f_coefficients(F_S)
    return s, slope, llab.lightness_exponent(Y_b, F_L), F_C * llab.S_C(luminance)


@dr.syntax
def _log_f(v, s, slope):
    """log f from its code ``v`` (:func:`llab.encode`): ``s v`` above EPSILON.

    The linear segment's logarithm is a branch: a SIMD packet with no pixel
    below EPSILON (dark pixels come in regions) skips it.
    """
    out = v * s
    if v <= llab.ENCODED_LINEAR:
        out = dr.log(llab.f_linear_encoded(v, slope))
    return out


def _f_at(enc, q, s, slope):
    """f(X/X_N), f(Y/Y_N), f(Z/Z_N) at pixel q under :func:`llab.f_coefficients`' constants, and log f(Y/Y_N)."""
    m = jit()
    v = [dr.gather(m.Float, enc[k], q) for k in range(3)]
    return [llab.f_encoded(x, s, slope) for x in v], _log_f(v[1], s, slope)


def _llab_from_f(fs, log_fY, z, fcsc, chroma):
    """L_L, A, B, C, C_L from the three f's and log f(Y) (Section IV-B)."""
    L_L, A, B = llab.opponent(fs[0], fs[1], fs[2], z, log_fY=log_fY)
    C = dr.sqrt(A * A + B * B)
    return L_L, A, B, C, llab.colourfulness(C, fcsc, L_L=L_L, chroma=chroma)


def _llab_at(enc, q, s, slope, z, fcsc, chroma):
    """LLAB correlates at pixel q under one centre's viewing conditions."""
    return _llab_from_f(*_f_at(enc, q, s, slope), z, fcsc, chroma)


@dataclass
class _Arrays:
    """What the distance launches read of a pair: device arrays (and the focus width) only.

    :func:`~monitor.kernels.device.replay` records the launches with dr.freeze, which checks every input
    of a recording: these arrays, not the pair's caches and counts.
    """

    W: object  # Int32 (1), opaque: the image width
    H: object
    focus_width: int
    ids: object
    extents: tuple  # DeviceField's fl, fr, ft, fb, bl, br, bt, bb
    S: tuple  # both images' DeviceImage.S
    V: object  # DeviceField.V
    Y: tuple  # both images' DeviceImage.Y
    enc: tuple  # both images' DeviceImage.enc

    @classmethod
    def of(cls, F: DeviceField, I1: DeviceImage, I2: DeviceImage) -> "_Arrays":
        return cls(F.W, F.H, F.focus_width, F.ids, F.extents, F.S, F.V, (I1.Y, I2.Y), (I1.enc, I2.enc))


# The window extents by name, as DeviceField has them (dr.freeze traverses the fields only).
for _i, _name in enumerate(("fl", "fr", "ft", "fb", "bl", "br", "bt", "bb")):
    setattr(_Arrays, _name, property(lambda self, i=_i: self.extents[i]))
del _i, _name


class _Centres:
    """Per-centre window geometry (Section IV-A): plain Dr.Jit arrays, one lane per centre."""

    def __init__(self, centres, F: _Arrays):
        m = jit()
        Int, F64 = m.Int32, m.Float64
        W, H = F.W, F.H
        self.W, self.H = W, H
        c = Int(centres)
        self.cy = cy = c // W
        self.cx = cx = c - cy * W
        # An invalid centre matches no pixel: its target is empty and dist is NaN.
        cid = dr.gather(m.UInt32, F.ids, m.UInt32(c))
        self.cid = dr.select(cid == INVALID_ID, INVALID_ID - 1, cid)
        self.bl, self.br = dr.gather(Int, F.bl, cx), dr.gather(Int, F.br, cx)
        self.bt, self.bb = dr.gather(Int, F.bt, cy), dr.gather(Int, F.bb, cy)
        self.hl, self.hr = F64(self.bl + 1), F64(self.br + 1)
        self.ht, self.hb = F64(self.bt + 1), F64(self.bb + 1)
        self.fx0 = dr.maximum(cx - dr.gather(Int, F.fl, cx), 0)
        self.fx1 = dr.minimum(cx + dr.gather(Int, F.fr, cx), W - 1)
        self.fy0 = dr.maximum(cy - dr.gather(Int, F.ft, cy), 0)
        self.fy1 = dr.minimum(cy + dr.gather(Int, F.fb, cy), H - 1)


@dr.syntax
def _background(g: _Centres, F: _Arrays, P):
    """Pyramid-weighted sums of Y over the background window, one row at a time (O(1) per row).

    ``P``: :meth:`DeviceField.interleaved`, or None to read each image's sums
    (``F.S``) on their own: a launch of few centres does not pay for interleaving.
    """
    m = jit()
    Int, F64 = m.Int32, m.Float64
    W, cx, cy = g.W, g.cx, g.cy
    hl, hr, ht, hb = g.hl, g.hr, g.ht, g.hb
    x0 = dr.maximum(cx - g.bl, 0)
    x1 = dr.minimum(cx + g.br, W - 1)
    y1 = dr.minimum(cy + g.bb, g.H - 1)
    # Plain arrays, not the dataclasses, enter the loop's state (cheaper to trace).
    V = F.V
    S = F.S
    S1 = F64(0)
    S2 = F64(0)
    Wsum = F64(0)
    y = dr.maximum(cy - g.bt, 0)
    while y <= y1:
        dy = dr.abs(F64(y - cy))
        hy = dr.select(y < cy, ht, hb)
        a = 1.0 - dy / hy
        xm_l = dr.maximum(cx - Int(dr.floor(hl * dy / hy)), x0)
        xm_r = dr.minimum(cx + Int(dr.floor(hr * dy / hy)), x1)
        base = y * (W + 1)
        pts = (x0, xm_l, cx + 1, xm_r + 1, x1 + 1)
        cl0, cl1 = 1.0 - F64(cx) / hl, 1.0 / hl
        cr0, cr1 = 1.0 + F64(cx) / hr, -1.0 / hr

        def combine(g0, g1):
            return (a * (g0[3] - g0[1]) + cl0 * (g0[1] - g0[0]) + cl1 * (g1[1] - g1[0])
                    + cr0 * (g0[4] - g0[3]) + cr1 * (g1[4] - g1[3]))

        def row_sum(k):  # image k's sums of Y and of x*Y at the row's points
            if P is None:
                at = [(base + p) * 2 for p in pts]
                return combine([dr.gather(F64, S[k], i) for i in at], [dr.gather(F64, S[k], i + 1) for i in at])
            at = [(base + p) * 4 + 2 * k for p in pts]
            return combine([dr.gather(F64, P, i) for i in at], [dr.gather(F64, P, i + 1) for i in at])

        S1 += row_sum(0)
        S2 += row_sum(1)
        if V is None:
            # Every pixel valid: the weights' sum in closed form.
            xs = [F64(p) for p in pts]
            nL, nR = xs[1] - xs[0], xs[4] - xs[3]
            Wsum += (a * (xs[3] - xs[1]) + cl0 * nL + cl1 * nL * (xs[0] + xs[1] - 1.0) * 0.5
                     + cr0 * nR + cr1 * nR * (xs[3] + xs[4] - 1.0) * 0.5)
        else:
            at = [(base + p) * 2 for p in pts]
            Wsum += combine([dr.gather(F64, V, i) for i in at], [dr.gather(F64, V, i + 1) for i in at])
        y += 1
    return S1, S2, Wsum


def _weight_terms(q, dxf, dyf, cid, ids, Y1, Y2):
    """Focus pixel q: its target terms, and its extra weight (1 instead of the pyramid) times each Y."""
    m = jit()
    qid = dr.gather(m.UInt32, ids, q)
    y1v = dr.gather(m.Float, Y1, q)
    y2v = dr.gather(m.Float, Y2, q)
    extra = dr.select(qid == INVALID_ID, 0.0, dr.minimum(dr.maximum(dxf, dyf), 1.0))
    tgt = qid == cid
    # In the order (T1, T2, Wt, A1, A2, Wa) of :func:`_background_luminance`.
    return (dr.select(tgt, y1v, 0.0), dr.select(tgt, y2v, 0.0), dr.select(tgt, 1.0, 0.0),
            extra * y1v, extra * y2v, extra)


def _added(sums, terms):
    """Elementwise ``sums + terms`` of two tuples (a plain function: ``@dr.syntax`` rewrites comprehensions)."""
    return tuple(a + b for a, b in zip(sums, terms))


def _delta_e_at(q, im1, im2, p1, p2, chroma, table):
    """Delta E_L (eq. 2) at pixel q under the centre's viewing conditions ``p1``, ``p2``.

    ``im1``, ``im2``: each image's :attr:`DeviceImage.enc`.
    With a ``table`` (:func:`_row_table`, both images under one Table I row) only
    the lightnesses depend on the centre: two exponentials instead of two LLABs.
    """
    m = jit()
    if table is not None:
        base = q * TABLE_STRIDE
        lf1, lf2, K = (dr.gather(m.Float, table, base + k) for k in range(3))
        dL = 116.0 * (dr.exp(p2[2] * lf2) - dr.exp(p1[2] * lf1))
        return dr.sqrt(dL * dL + K)
    L1, Aa1, Bb1, C1, CL1 = _llab_at(im1, q, *p1, chroma)
    L2, Aa2, Bb2, C2, CL2 = _llab_at(im2, q, *p2, chroma)
    return llab.delta_E_L_opponent(L1, Aa1, Bb1, C1, CL1, L2, Aa2, Bb2, C2, CL2)


def _background_luminance(S, focus):
    """Y_b of both images (Section IV-B step 6): the window's weighted Y less the target's, per weight."""
    m = jit()
    S1, S2, Wsum = S
    T1, T2, Wt, A1, A2, Wa = (m.Float64(v) for v in focus)
    window = Wsum + Wa
    surr = window - Wt
    has_surr = surr > 1e-9
    Yb1 = m.Float(dr.select(has_surr, (S1 + A1 - T1) / surr, (S1 + A1) / dr.maximum(window, 1e-30)))
    Yb2 = m.Float(dr.select(has_surr, (S2 + A2 - T2) / surr, (S2 + A2) / dr.maximum(window, 1e-30)))
    return dr.maximum(Yb1, 0.0), dr.maximum(Yb2, 0.0)


class _Columns:
    """A lane per (centre, focus column) of :class:`_Centres` ``g``: ``width`` lanes per centre.

    ``lane``: ``arange(centres * width)``, made by the caller (a size the recorded
    launches of :func:`~monitor.kernels.device.replay` take from their inputs, not from a literal).
    """

    def __init__(self, g: _Centres, width: int, lane):
        m = jit()
        Int, Float = m.Int32, m.Float
        dr.eval(g.cx, g.cy, g.cid, g.fx0, g.fx1, g.fy0, g.fy1, g.hl, g.hr, g.ht, g.hb)
        self.ci = ci = lane // width
        at = self.at
        self.W, self.cx, self.cy, self.cid = g.W, at(g.cx), at(g.cy), at(g.cid)
        self.fy0, self.fy1 = at(g.fy0), at(g.fy1)
        self.x = at(g.fx0) + Int(lane - ci * width)
        self.active = self.x <= at(g.fx1)
        self.ht, self.hb = Float(at(g.ht)), Float(at(g.hb))
        self.dxf = dr.abs(Float(self.x - self.cx)) / Float(dr.select(self.x < self.cx, at(g.hl), at(g.hr)))

    def at(self, v):
        """Per-centre ``v`` on this centre's column lanes."""
        return dr.gather(type(v), v, self.ci)


def _count_terms(q, counts):
    """Both images' sample counts at pixel q, for their sums over the focus (float64: exact)."""
    m = jit()
    return tuple(m.Float64(dr.gather(m.Float, C, q)) for C in counts)


def _focus_step(sums, totals, q, dxf, dyf, cid, ids, Y1, Y2, counts):
    """``sums`` and ``totals`` with focus pixel q's terms added (:func:`_weight_terms`, :func:`_count_terms`)."""
    sums = _added(sums, _weight_terms(q, dxf, dyf, cid, ids, Y1, Y2))
    if counts is not None:
        totals = _added(totals, _count_terms(q, counts))
    return sums, totals


@dr.syntax
def _focus_sums(g: _Centres, F: _Arrays, counts=None):
    """Focus (a lane per centre): weight 1 instead of the pyramid; the target leaves the surround.

    With ``counts`` (both images' :attr:`DeviceImage.count`) also their sums over
    the (clipped) focus, every pixel of it: two more sums after the six.
    """
    m = jit()
    Int, Float = m.Int32, m.Float
    # Plain arrays, not the dataclasses, enter the loops' state (cheaper to trace).
    W, cx, cy, cid = g.W, g.cx, g.cy, g.cid
    hl, hr, ht, hb = (Float(v) for v in (g.hl, g.hr, g.ht, g.hb))
    fx0, fx1, fy0, fy1 = g.fx0, g.fx1, g.fy0, g.fy1
    ids, (Y1, Y2) = F.ids, F.Y
    # Float32 is enough over a focus of at most a few thousand pixels.
    sums = tuple(Float(0) for _ in range(6))
    totals = () if counts is None else (m.Float64(0), m.Float64(0))
    y = Int(fy0)
    while y <= fy1:
        dyf = dr.abs(Float(y - cy)) / dr.select(y < cy, ht, hb)
        x = Int(fx0)
        while x <= fx1:
            dxf = dr.abs(Float(x - cx)) / dr.select(x < cx, hl, hr)
            q = m.UInt32(y * W + x)
            sums, totals = _focus_step(sums, totals, q, dxf, dyf, cid, ids, Y1, Y2, counts)
            x += 1
        y += 1
    return sums + totals


@dr.syntax
def _focus_sums_columns(k: _Columns, F: _Arrays, counts=None):
    """:func:`_focus_sums` with a lane per focus column (sums per column; the caller adds them up)."""
    m = jit()
    Int, Float = m.Int32, m.Float
    W, x, cy, cid, fy1, active = k.W, k.x, k.cy, k.cid, k.fy1, k.active
    ht, hb, dxf = k.ht, k.hb, k.dxf
    ids, (Y1, Y2) = F.ids, F.Y
    sums = tuple(Float(0) for _ in range(6))
    totals = () if counts is None else (m.Float64(0), m.Float64(0))
    y = Int(k.fy0)
    while active & (y <= fy1):
        dyf = dr.abs(Float(y - cy)) / dr.select(y < cy, ht, hb)
        q = m.UInt32(y * W + x)
        sums, totals = _focus_step(sums, totals, q, dxf, dyf, cid, ids, Y1, Y2, counts)
        y += 1
    return sums + totals


@dr.syntax
def _pool(g: _Centres, p1, p2, F: _Arrays, chroma, table, scratch=None, max_focus=0):
    """Delta E_L summed over each centre's target (a lane per centre); ``scratch`` keeps each value."""
    m = jit()
    Int, Float = m.Int32, m.Float
    W, cid, ids = g.W, g.cid, F.ids
    fx0, fx1, fy0, fy1 = g.fx0, g.fx1, g.fy0, g.fy1
    im1, im2 = F.enc
    acc = Float(0)
    n = Int(0)
    lane = dr.arange(m.UInt32, dr.width(cid))
    y = Int(fy0)
    while y <= fy1:
        x = Int(fx0)
        while x <= fx1:
            q = m.UInt32(y * W + x)
            tgt = dr.gather(m.UInt32, ids, q) == cid
            dE = _delta_e_at(q, im1, im2, p1, p2, chroma, table)
            acc += dr.select(tgt, dE, 0.0)
            if scratch is not None:
                dr.scatter(scratch, dE, lane * max_focus + m.UInt32(n), tgt)
            n += dr.select(tgt, 1, 0)
            x += 1
        y += 1
    return acc, n


@dr.syntax
def _pool_columns(k: _Columns, p1, p2, F: _Arrays, chroma, table):
    """:func:`_pool` with a lane per focus column (sums per column; the caller adds them up)."""
    m = jit()
    Int, Float = m.Int32, m.Float
    W, x, cid, fy1, active, ids = k.W, k.x, k.cid, k.fy1, k.active, F.ids
    p1 = tuple(k.at(v) for v in p1)
    p2 = tuple(k.at(v) for v in p2)
    im1, im2 = F.enc
    acc = Float(0)
    n = Float(0)
    y = Int(k.fy0)
    while active & (y <= fy1):
        q = m.UInt32(y * W + x)
        tgt = dr.gather(m.UInt32, ids, q) == cid
        dE = _delta_e_at(q, im1, im2, p1, p2, chroma, table)
        acc += dr.select(tgt, dE, 0.0)
        n += dr.select(tgt, 1.0, 0.0)
        y += 1
    return acc, n


def _lanes(c, A: _Arrays, layout: str):
    """The column layout's lane indices for the centres ``c`` (None for a lane per centre)."""
    if layout != "columns":
        return None
    lane = dr.arange(jit().UInt32, dr.width(c) * A.focus_width)
    dr.eval(lane)
    return lane


def _background_launch(c, lane, A: _Arrays, P, counts):
    """Both images' Y_b at the centres ``c`` (column lanes with ``lane``) and the focus sums of ``counts``, evaluated."""
    g = _Centres(c, A)
    S = _background(g, A, P)
    if lane is not None:
        focus = _focus_sums_columns(_Columns(g, A.focus_width, lane), A, counts)
        # One launch per stage, not one per consumer.
        dr.eval(focus, S)
        focus = tuple(dr.block_sum(v, A.focus_width) for v in focus)
    else:
        focus = _focus_sums(g, A, counts)
    Yb1, Yb2 = _background_luminance(S, focus[:6])
    dr.eval(Yb1, Yb2, focus[6:])
    return Yb1, Yb2, focus[6:]


def _pool_launch(c, lane, Yb1, Yb2, A: _Arrays, surround, luminance, chroma, table, scratch=None, max_focus=0):
    """Delta E_L summed over each target at the centres ``c`` (column lanes with ``lane``) and the target sizes, evaluated.

    ``scratch``: each value kept for median pooling (a lane per centre; :func:`_pool`).
    """
    m = jit()
    g = _Centres(c, A)
    p1, p2 = _params(Yb1, surround, luminance, chroma), _params(Yb2, surround, luminance, chroma)
    if lane is not None:
        k = _Columns(g, A.focus_width, lane)
        dr.eval(p1, p2)
        acc, n = _pool_columns(k, p1, p2, A, chroma, table)
        dr.eval(acc, n)
        acc, n = dr.block_sum(acc, A.focus_width), m.Int32(dr.block_sum(n, A.focus_width))
    else:
        acc, n = _pool(g, p1, p2, A, chroma, table, scratch, max_focus)
    dr.eval(acc, n)
    return acc, n


def _background_at(c, lane, F: DeviceField, A: _Arrays, counts=None):
    """Section IV-B step 6: both images' Y_b at the centres ``c`` (evaluated; ``lane``: :func:`_lanes`).

    With ``counts`` (as in :func:`_focus_sums`) also returns their focus sums, from the same launch.
    """
    # Interleaved sums once a launch of this pair has made them (the same values as S).
    P = F.interleaved() if F.has_interleaved or dr.width(c) >= INTERLEAVE_MIN else None
    return replay(_background_launch, c, lane, A, P, counts)


def _pooled(c, lane, Yb1, Yb2, F: DeviceField, A: _Arrays, *, surround, luminance, chroma, table=None,
            scratch=None):
    """Section V-B steps 8-10 at the centres ``c`` seen on ``Yb1``, ``Yb2``: target sum and count."""
    if scratch is not None:  # median pooling writes each value: traced, not replayed
        return _pool_launch(c, None, Yb1, Yb2, A, surround, luminance, chroma, table, scratch, F.max_focus)
    return replay(_pool_launch, c, lane, Yb1, Yb2, A, surround, luminance, chroma, table)


def _row_table(F: DeviceField, I1: DeviceImage, I2: DeviceImage, row: int, luminance: float):
    """Per pixel, both images under Table I row ``row``: log f(Y) of each and dC_L^2 + dH_L^2 (cached).

    Under one row F_S and F_C are fixed, so f(X), f(Y), f(Z), A, B and C_L do not
    depend on the centre; only L_L = 116 f(Y)^z - 16 does, through z.
    """
    key = (row, float(luminance))
    if key not in F.tables:
        F_S, _, F_C = llab.TABLE_I[row]
        s, slope = (float(v) for v in llab.f_coefficients(F_S))  # Python floats keep the arrays float32
        fcsc = float(F_C * llab.S_C(luminance))
        F.tables[key] = replay(_row_table_launch, I1.enc, I2.enc, s, slope, fcsc, F.width * F.height)
    return F.tables[key]


def _row_table_launch(enc1, enc2, s: float, slope: float, fcsc: float, pixels: int):
    """:func:`_row_table`'s launch (through :func:`~monitor.kernels.device.replay`)."""
    m = jit()
    q = dr.arange(m.UInt32, pixels)
    f1, f2 = (_f_at(enc, q, s, slope) for enc in (enc1, enc2))
    z = m.Float(1.0)  # any z: L_L is not kept
    (_, A1, B1, C1, CL1), (_, A2, B2, C2, CL2) = (_llab_from_f(*f, z, fcsc, "luo1996") for f in (f1, f2))
    lf = [f[1] for f in (f1, f2)]
    K = llab.chroma_hue_difference2(A1, B1, C1, CL1, A2, B2, C2, CL2)
    table = dr.empty(m.Float, pixels * TABLE_STRIDE)  # the pad is never read
    for k, v in enumerate((lf[0], lf[1], K)):
        dr.scatter(table, m.Float(v), q * TABLE_STRIDE + k)
    dr.eval(table)
    return table


def _table_pays(centres: int, F: DeviceField) -> bool:
    """Whether a new Table I row table pays for itself over ``centres`` centres (:data:`TABLE_MIN_VISITS`).

    A table costs about one full LLAB pass over the image and saves most of each
    focus pixel's: not worth it for a few hundred centres (a monitor's batches).
    """
    return centres * F.max_focus >= TABLE_MIN_VISITS * F.width * F.height


def _pooled_values(acc, cnt, scratch, max_focus: int) -> np.ndarray:
    """dist per centre from the target sums and counts, or (median) from each target's values."""
    if scratch is None:
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(cnt > 0, acc / cnt, np.nan).astype(np.float32)
    vals = np.sort(scratch.reshape(-1, max_focus), axis=1)
    rows = np.arange(len(cnt))
    lo = vals[rows, np.maximum((cnt - 1) // 2, 0)]
    hi = vals[rows, np.maximum(cnt // 2, 0)]
    return np.where(cnt > 0, 0.5 * (lo + hi), np.nan).astype(np.float32)


def dist(centres: np.ndarray, F: DeviceField, I1: DeviceImage, I2: DeviceImage, *,
         pool: str = "mean", surround: str = "smooth", luminance: float = llab.L_PAPER,
         chroma: str = "luo1996", with_background: bool = False, with_counts: bool = False,
         layout: str = "auto"):
    """dist(p) for the flat pixel indices ``centres`` (Section V-B step 10).

    Returns a float32 array (NaN where the target holds no valid pixel), and with
    ``with_background`` also the two images' ``Y_b`` (percent) at each centre,
    and with ``with_counts`` the two images' sample counts summed over each
    centre's focus (float64; both images prepared from accumulations).
    ``layout``: ``"centres"`` (a lane per centre: best for runs of neighbouring
    centres, and the one median pooling uses), ``"columns"`` (a lane per focus
    column of each centre: best for scattered centres), ``"auto"`` (columns for
    mean pooling when fewer than half the sorted centres follow their neighbour).

    Two launches: Y_b at every centre, then Delta E_L over the targets. For the
    paper's chroma, centres where both images' Y_b fall in one constant row of
    Table I (:func:`monitor.llab.constant_row`) take a per-pixel table of the
    parts that do not depend on the centre; the others the whole LLAB. Either
    pooling takes either path.
    """
    check_choice(layout, LAYOUTS, "layout")
    if with_counts and (I1.count is None or I2.count is None):
        raise ValueError("with_counts needs both images prepared from accumulations (sums and sample counts)")
    m = jit()
    centres = np.asarray(centres)
    # Sorted centres walk memory in order (neighbouring lanes share cache lines).
    order = np.argsort(centres, kind="stable")
    sorted_c = np.ascontiguousarray(centres[order], dtype=np.uint32)
    if layout == "auto":
        runs = np.count_nonzero(np.diff(sorted_c.astype(np.int64)) == 1)
        layout = "columns" if pool == "mean" and 2 * runs < sorted_c.size else "centres"
    if layout == "columns" and pool != "mean":
        raise ValueError(f"layout 'columns' pools by mean only, got pool={pool!r}")
    if pool == "median" and F.max_focus > MEDIAN_MAX_FOCUS:
        raise ValueError(
            f"median pooling holds the whole focus per centre; focus of {F.max_focus} pixels "
            f"exceeds {MEDIAN_MAX_FOCUS}: use pool='mean' or a smaller image"
        )
    c = launch_input(m.UInt32, sorted_c)
    # Both launches replay their recordings (device.replay): any number of centres, no tracing.
    A = _Arrays.of(F, I1, I2)
    lane = _lanes(c, A, layout)
    Yb1, Yb2, counts = _background_at(c, lane, F, A, (I1.count, I2.count) if with_counts else None)
    opts = dict(surround=surround, luminance=luminance, chroma=chroma)
    # Too few centres for a new table and none made: no need to see Y_b on the host before the
    # second launch, which is then queued behind the first.
    tables = chroma == "luo1996" and (any(k[1] == float(luminance) for k in F.tables)
                                      or _table_pays(sorted_c.size, F))
    if not tables:
        row = np.full(sorted_c.size, -1)
        yb1 = yb2 = None
    else:
        yb1, yb2 = Yb1.numpy(), Yb2.numpy()
        row1 = llab.constant_row(yb1, surround=surround)
        row = np.where(row1 == llab.constant_row(yb2, surround=surround), row1, -1)
    for r in np.unique(row[row >= 0]):
        if (int(r), float(luminance)) not in F.tables and not _table_pays(np.count_nonzero(row == r), F):
            row[row == r] = -1
    launched = []
    for r in np.unique(row):
        sel = np.flatnonzero(row == r)
        if sel.size == sorted_c.size:
            cs, ls, b1, b2 = c, lane, Yb1, Yb2
        else:  # from the host copies: no device round trip
            cs, b1, b2 = (launch_input(t, v[sel]) for t, v in ((m.UInt32, sorted_c), (m.Float, yb1), (m.Float, yb2)))
            ls = _lanes(cs, A, layout)
        table = None if r < 0 else _row_table(F, I1, I2, int(r), luminance)
        scratch = None if pool == "mean" else dr.full(m.Float, np.inf, sel.size * F.max_focus)
        acc, n = _pooled(cs, ls, b1, b2, F, A, table=table, scratch=scratch, **opts)
        dr.eval(acc, n, scratch)
        launched.append((sel, acc, n, scratch))
    # Read back only once every group is launched: the next group is set up while one runs.
    out = np.empty(sorted_c.size, dtype=np.float32)
    for sel, acc, n, scratch in launched:
        out[sel] = _pooled_values(acc.numpy(), n.numpy(), None if scratch is None else scratch.numpy(), F.max_focus)
    unsort = np.empty_like(order)
    unsort[order] = np.arange(order.size)
    result = [out[unsort]]
    if with_background:
        if yb1 is None:
            yb1, yb2 = Yb1.numpy(), Yb2.numpy()
        result += [yb1[unsort], yb2[unsort]]
    result += [v.numpy()[unsort] for v in counts]
    return result[0] if len(result) == 1 else tuple(result)
