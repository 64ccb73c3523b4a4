"""The visual field: focus and background windows of each pixel (paper Section IV-A).

Each pixel sees a 2-degree *focus* and a 20-degree *background*, centred on its
viewing direction. Equation (1) is the exact perspective mapping of that angular
window onto the screen; on the horizontal axis, with the pixel's offset from
the screen centre ``i = col + 0.5 - W/2``, ``T = tan(alpha_h/2)``,
``t = tan(alpha_p/2)`` and ``n = W``::

    x_left  = 0.5 (2 i n T - n^2 t) / (n T + 2 i T^2 t),   nl = i - x_left
    x_right = 0.5 (2 i n T + n^2 t) / (n T - 2 i T^2 t),   nr = x_right - i

and the same on the vertical axis with the row offset, ``H`` and ``alpha_v``
(the paper's ``nr`` printed with ``j`` and ``nt`` with ``i`` are typos). Extents
are rounded to the nearest whole pixel count, never below 0, so a pixel always
belongs to its own focus. Where the window reaches past 90 degrees from the
axis the extent is unbounded (clipped to the image later).

Weights (Section IV-A, Fig. 4): 1 in the focus; outside it, a pyramid that is
1 at the centre pixel and 0 at the background window's boundary:
``w = max(0, 1 - max(|dx|/hx, |dy|/hy))`` with ``hx = nl+1`` or ``nr+1`` and
``hy = nt+1`` or ``nb+1`` on the side where the pixel lies.

For images without a camera, ``ppd`` (pixels per degree, as in NVIDIA FLIP)
gives every pixel the same extents ``round(ppd * alpha_p / 2)``.

References
----------
Albin et al. 2002, Section IV-A, equation (1) and Fig. 4;
docs/reading-the-paper.md sections 1-2.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

FOCUS_DEG = 2.0
BACKGROUND_DEG = 20.0
_UNBOUNDED = np.iinfo(np.int32).max // 4


def vertical_fov(fov_x: float, width: int, height: int) -> float:
    """Vertical field (degrees) of a pinhole camera with horizontal field ``fov_x``."""
    return math.degrees(2.0 * math.atan(math.tan(math.radians(fov_x) / 2.0) * height / width))


def extents(n: int, aperture_deg: float, alpha_p_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """Equation (1): pixels before and after each of ``n`` pixels covered by ``alpha_p_deg``.

    Returns ``(before, after)`` int32 arrays of length ``n`` (``nl, nr`` on rows,
    ``nt, nb`` on columns), rounded with ``floor(x + 0.5)`` and at least 0.
    """
    if not (0.0 < aperture_deg < 180.0):
        raise ValueError(f"field of view must lie in (0, 180) degrees, got {aperture_deg}")
    i = np.arange(n, dtype=np.float64) + 0.5 - n / 2.0
    T = math.tan(math.radians(aperture_deg) / 2.0)
    t = math.tan(math.radians(alpha_p_deg) / 2.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        den_l = n * T + 2.0 * i * T * T * t
        den_r = n * T - 2.0 * i * T * T * t
        x_left = 0.5 * (2.0 * i * n * T - n * n * t) / den_l
        x_right = 0.5 * (2.0 * i * n * T + n * n * t) / den_r
        before = np.where(den_l > 0, np.floor(i - x_left + 0.5), _UNBOUNDED)
        after = np.where(den_r > 0, np.floor(x_right - i + 0.5), _UNBOUNDED)
    before = np.clip(before, 0, _UNBOUNDED).astype(np.int32)
    after = np.clip(after, 0, _UNBOUNDED).astype(np.int32)
    return before, after


@dataclass(frozen=True)
class VisualField:
    """Per-column and per-row window extents of an image, for focus and background.

    ``focus_x = (left, right)`` arrays of length W, ``focus_y = (top, bottom)`` of
    length H; likewise ``background_x``, ``background_y``.
    """

    width: int
    height: int
    focus_x: tuple[np.ndarray, np.ndarray]
    focus_y: tuple[np.ndarray, np.ndarray]
    background_x: tuple[np.ndarray, np.ndarray]
    background_y: tuple[np.ndarray, np.ndarray]
    params: dict

    @classmethod
    def from_camera(
        cls, width: int, height: int, *, fov_x: float, fov_y: float | None = None,
        focus_deg: float = FOCUS_DEG, background_deg: float = BACKGROUND_DEG,
    ) -> "VisualField":
        """Extents from the camera's horizontal field ``fov_x`` (degrees).

        ``fov_y`` defaults to the pinhole value from the aspect ratio.
        """
        if fov_y is None:
            fov_y = vertical_fov(fov_x, width, height)
        return cls(
            width, height,
            extents(width, fov_x, focus_deg), extents(height, fov_y, focus_deg),
            extents(width, fov_x, background_deg), extents(height, fov_y, background_deg),
            {"fov_x": float(fov_x), "fov_y": float(fov_y), "focus_deg": focus_deg,
             "background_deg": background_deg},
        )

    @classmethod
    def from_ppd(
        cls, width: int, height: int, *, ppd: float,
        focus_deg: float = FOCUS_DEG, background_deg: float = BACKGROUND_DEG,
    ) -> "VisualField":
        """Constant extents for a viewer at ``ppd`` pixels per degree."""
        if not (np.isfinite(ppd) and ppd > 0):
            raise ValueError(f"ppd must be a finite positive number of pixels per degree, got {ppd}")

        def const(n, deg):
            e = np.full(n, math.floor(ppd * deg / 2.0 + 0.5), dtype=np.int32)
            return e, e.copy()

        return cls(
            width, height, const(width, focus_deg), const(height, focus_deg),
            const(width, background_deg), const(height, background_deg),
            {"ppd": float(ppd), "focus_deg": focus_deg, "background_deg": background_deg},
        )

    def window(self, y: int, x: int, *, background: bool = False) -> tuple[int, int, int, int]:
        """Clipped window ``(y0, y1, x0, x1)`` (inclusive) of pixel ``(y, x)``."""
        ex, ey = (self.background_x, self.background_y) if background else (self.focus_x, self.focus_y)
        return (
            max(y - int(ey[0][y]), 0), min(y + int(ey[1][y]), self.height - 1),
            max(x - int(ex[0][x]), 0), min(x + int(ex[1][x]), self.width - 1),
        )
