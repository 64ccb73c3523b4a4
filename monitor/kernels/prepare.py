"""Images and pairs laid out on the device (Section V-A, V-B steps 1-4).

:func:`prepare_image` lays one image (or accumulation, divided by its sample
counts on the way) out in two launches: one over its pixels (validity, XYZ, the
LLAB inputs) and one walking its rows for the background's prefix sums.
:func:`pair` joins two prepared images for the distance launches: a pixel
invalid in either image leaves both.
"""

from __future__ import annotations

from dataclasses import dataclass, field as dc_field, replace

import drjit as dr
import numpy as np

from .. import llab
from ..backend import jit
from ..field import VisualField
from .device import launch_input, replay, sync, to_device

#: Id of pixels excluded from targets and surrounds (non-finite or negative input).
INVALID_ID = 0xFFFFFFFF


@dataclass(frozen=True)
class DeviceImage:
    """One image on the device: scaled luminance, the LLAB inputs and the background's prefix sums."""

    Y: object  # Float (H*W), percent of the white; 0 where a pixel is not valid
    enc: tuple  # Float x3: llab.encode of X/X_N, Y/Y_N, Z/Z_N (one gather per value for f)
    S: object  # Float64 (H*(W+1)*2): per-row prefix sums of Y and of x*Y, paired per column
    valid: object  # Bool (H*W)
    invalid: int  # pixels not valid
    count: object = None  # Float (H*W): the sample counts an accumulation was divided by, or None


@dataclass
class DeviceField:
    """The pair's shared device state: window extents, ids and validity, row tables."""

    width: int
    height: int
    fl: object
    fr: object
    ft: object
    fb: object
    bl: object
    br: object
    bt: object
    bb: object
    ids: object  # UInt32 (H*W); INVALID_ID where a pixel is not valid
    S: tuple  # both images' DeviceImage.S
    V: object | None  # row_prefix_pair of validity (None when every pixel is valid)
    max_focus: int
    focus_width: int  # widest focus (pixels)
    tables: dict = dc_field(default_factory=dict)  # (Table I row, luminance) -> the row's table
    _P: object = None  # the interleaved S, made on first use (:meth:`interleaved`)

    def __post_init__(self):
        # The launches read the sides as opaque scalars: one kernel for every image size.
        m = jit()
        self.W, self.H = dr.opaque(m.Int32, self.width), dr.opaque(m.Int32, self.height)

    @property
    def extents(self) -> tuple:
        """The window extents ``fl, fr, ft, fb, bl, br, bt, bb``, in that order."""
        return self.fl, self.fr, self.ft, self.fb, self.bl, self.br, self.bt, self.bb

    @property
    def has_interleaved(self) -> bool:
        """Whether :meth:`interleaved` has been made."""
        return self._P is not None

    def interleaved(self):
        """Float64 (H*(W+1)*4): both images' row prefix sums of Y and x*Y, interleaved (made once)."""
        if self._P is None:
            self._P = _interleaved(*self.S, self.height, self.width)
            dr.eval(self._P)
        return self._P


@dr.syntax
def row_prefix_pair(Y, h: int, w: int):
    """Per-row exclusive prefix sums of ``Y`` and ``x * Y`` (Float64, H*(W+1)*2): row y, column x at ``2 (y (W+1) + x)``.

    The pair a background row reads at one column shares a cache line; a lane
    per row walks its columns and writes the pairs in place, in one launch.
    """
    m = jit()
    out = dr.empty(m.Float64, h * (w + 1) * 2)  # every entry is written
    row = dr.arange(m.UInt32, h)
    at = row * (2 * (w + 1))
    src = row * w
    s0 = m.Float64(0)
    s1 = m.Float64(0)
    x = m.UInt32(0)
    while x <= w:
        dr.scatter(out, s0, at)
        dr.scatter(out, s1, at + 1)
        v = m.Float64(dr.gather(type(Y), Y, src + x, x < w))
        s0 += v
        s1 += m.Float64(x) * v
        at += 2
        x += 1
    return out


def _interleaved(S1, S2, h: int, w: int):
    """Both images' sums of :func:`row_prefix_pair` as Y1, xY1, Y2, xY2 per column: one cache line a background row reads."""
    m = jit()
    j = dr.arange(m.UInt32, h * (w + 1) * 4)
    k = j & 3
    at = (j >> 2) * 2 + (k & 1)
    return dr.select(k < 2, dr.gather(m.Float64, S1, at, k < 2), dr.gather(m.Float64, S2, at, k >= 2))


def prepare_image(rgb: np.ndarray, count: np.ndarray | None, matrix: np.ndarray,
                  clip: float | None = None) -> DeviceImage:
    """One (H, W, 3) linear RGB image on the device (Section V-A, V-B steps 1-4).

    ``matrix``: RGB to XYZ with the white's scale folded in (domain 100). With a
    ``count`` ((H, W) sample counts) ``rgb`` is a radiance sum and each pixel's
    estimate is ``sum / count``. A pixel is invalid where its estimate is NaN,
    infinite or negative or its count is 0: it gets zero luminance, so it leaves
    every sum. ``clip``: each channel of a valid pixel is clipped there, as a
    display clips it (:mod:`monitor.viewing`). Returns once the inputs are read
    (the caller may overwrite them).
    """
    h, w = rgb.shape[:2]
    M = np.asarray(matrix, dtype=np.float64).tolist()  # Python floats: numpy scalars would pull lanes to the host
    c = None if count is None else to_device(count)
    Y, enc, ok, kept, S, valid_count = replay(_prepare_launch, to_device(rgb), c, M,
                                              None if clip is None else float(clip), h, w)
    sync()  # the inputs may share the caller's buffers (to_device)
    return DeviceImage(Y=Y, enc=enc, S=S, valid=ok, invalid=h * w - int(valid_count[0]), count=kept)


def _prepare_launch(rgb, count, M, clip, h: int, w: int):
    """:func:`prepare_image`'s two launches (through :func:`replay`)."""
    m = jit()
    idx = dr.arange(m.UInt32, h * w)
    ch = [m.Float64(dr.gather(type(rgb), rgb, idx * 3 + k)) for k in range(3)]
    ok = m.Bool(True)
    if count is not None:
        n = m.Float64(dr.gather(type(count), count, idx))
        inv = 1.0 / n  # one float64 division, not three: the slowest vector instruction here
        ch = [v * inv for v in ch]
        ok &= n > 0
    for v in ch:
        # NaN fails ">= 0"; infinities fail the finiteness test.
        ok &= (v >= 0.0) & dr.isfinite(v)
    if clip is not None:
        ch = [dr.minimum(v, clip) for v in ch]
    # The device's own copy (exact below 2^24 samples): ``count`` may map the caller's buffer.
    kept = None if count is None else m.Float(n)
    xyz = [dr.select(ok, M[k][0] * ch[0] + M[k][1] * ch[1] + M[k][2] * ch[2], 0.0) for k in range(3)]
    enc = tuple(llab.encode(m.Float(xyz[k] * (1.0 / llab.XYZ_N[k]))) for k in range(3))
    Y = m.Float(xyz[1])
    dr.eval(Y, enc, ok, kept)
    # The background's sums from the same float32 Y as the focus's (Section IV-B step 6).
    S = row_prefix_pair(Y, h, w)
    valid_count = dr.count(ok)
    dr.eval(S, valid_count)
    return Y, enc, ok, kept, S, valid_count


def _masked(image: DeviceImage, valid, h: int, w: int) -> DeviceImage:
    """``image`` with the pixels outside ``valid`` made invalid, as :func:`prepare_image` makes them."""
    m = jit()
    zero = llab.encode(m.Float(0.0))
    Y = dr.select(valid, image.Y, 0.0)
    enc = tuple(dr.select(valid, e, zero) for e in image.enc)
    dr.eval(Y, enc)
    S = row_prefix_pair(Y, h, w)
    dr.eval(S)
    return replace(image, Y=Y, enc=enc, S=S, valid=valid)


def pair(I1: DeviceImage, I2: DeviceImage, *, shape, field: VisualField,
         ids: np.ndarray | None) -> tuple[DeviceField, DeviceImage, DeviceImage, int]:
    """Two prepared images of ``shape`` joined for the distance launches, with the viewing ``field``.

    A pixel invalid in either image is invalid in both: it gets
    :data:`INVALID_ID` and leaves every target and surround. ``ids``: (H, W)
    uint32 shape ids or None. Returns the field, both images (masked where the
    other has invalid pixels) and the number of invalid pixels.
    """
    m = jit()
    h, w = shape
    invalid = 0
    ids_d = m.UInt32(0) if ids is None else launch_input(m.UInt32, np.asarray(ids, dtype=np.uint32))
    V = None
    if I1.invalid or I2.invalid:
        valid = I1.valid & I2.valid
        dr.eval(valid)
        invalid = h * w - int(dr.count(valid)[0])
        I1, I2 = _masked(I1, valid, h, w), _masked(I2, valid, h, w)
        ids_d = dr.select(valid, ids_d, m.UInt32(INVALID_ID))
        V = row_prefix_pair(dr.select(valid, m.Float(1.0), 0.0), h, w)
    extents = tuple(launch_input(m.Int32, np.asarray(a, dtype=np.int32))
                    for a in (*field.focus_x, *field.focus_y, *field.background_x, *field.background_y))
    fx = np.minimum(field.focus_x[0] + field.focus_x[1] + 1, w)
    fy = np.minimum(field.focus_y[0] + field.focus_y[1] + 1, h)
    F = DeviceField(w, h, *extents, ids=ids_d, S=(I1.S, I2.S), V=V, max_focus=int(fx.max()) * int(fy.max()),
                    focus_width=int(fx.max()))
    dr.eval(F.ids, F.V)
    return F, I1, I2, invalid
