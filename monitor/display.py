"""Pictures of distance maps and renders: false grey, colour maps, tone mapping, plots.

Everything here returns or writes 8-bit pictures; nothing feeds back into the metric.
Matplotlib is used through its object-oriented API with the Agg canvas only, so no
pyplot state is created or changed.

References
----------
Albin, S., Rougeron, G., Peroche, B., Tremeau, A. (2002). Quality Image Metrics for
Synthetic Images Based on Perceptual Color Differences. IEEE TIP 11(9), Section V-B.
"""

from __future__ import annotations

import gc
import math
import threading
from pathlib import Path

import numpy as np

from monitor.colour import srgb_encode
from monitor.io import atomic_path
from monitor.options import ACCEPTABLE, IMPERCEPTIBLE

__all__ = [
    "NAN_COLOUR",
    "false_grey",
    "colour_mapped",
    "tonemap",
    "quadtree_overlay",
    "write_png",
    "plot_convergence",
    "plot_summary",
    "new_figure",
    "save_figure",
    "preload",
    "dispersion_pictures",
    "write_dispersion",
]

#: Colour of NaN (excluded) pixels in :func:`colour_mapped`: a mid grey, which magma
#: and the other perceptually uniform maps never produce exactly.
NAN_COLOUR = (128, 128, 128)
#: zlib level of every PNG written here: level 1 encodes a 512² render about 2.5x faster
#: than PIL's default 6 for files about 7% larger (docs/benchmarks.md, 2026-12-18).
PNG_COMPRESSION = 1
#: Display gamma of the dispersion maps' standard-deviation pictures (see :func:`dispersion_pictures`).
DISPERSION_GAMMA = 2.2


def _map2d(dist, name: str = "dist") -> np.ndarray:
    d = np.asarray(dist, dtype=np.float64)
    if d.ndim != 2:
        raise ValueError(f"{name} must be an (H, W) map, got shape {d.shape}")
    return d


def false_grey(
    dist, *, imperceptible: float = IMPERCEPTIBLE, acceptable: float = ACCEPTABLE
) -> np.ndarray:
    """The paper's false-grey display of a distance map.

    Grey 0 where ``dist < imperceptible``, 255 where ``dist > acceptable``, linear in
    between (rounded to the nearest level). NaN pixels (excluded from the metric) are
    shown as 0; use :func:`colour_mapped` to see them apart.

    Parameters
    ----------
    dist : array_like, (H, W)
        Distances in Delta E_L units.
    imperceptible, acceptable : float
        The thresholds; ``imperceptible < acceptable``.

    Returns
    -------
    ndarray, (H, W) uint8

    References
    ----------
    Albin et al. (2002), Section V-B.
    """
    if not imperceptible < acceptable:
        raise ValueError(
            f"imperceptible must be below acceptable, got {imperceptible} and {acceptable}"
        )
    d = _map2d(dist)
    t = np.clip((d - imperceptible) / (acceptable - imperceptible), 0.0, 1.0)
    return np.rint(np.nan_to_num(t, nan=0.0) * 255.0).astype(np.uint8)


def colour_mapped(dist, *, vmax: float | None = None, cmap: str = "magma") -> np.ndarray:
    """A distance map through a matplotlib colormap, from 0 to ``vmax``.

    Parameters
    ----------
    dist : array_like, (H, W)
        Distances; values outside ``[0, vmax]`` are clipped.
    vmax : float, optional
        The distance drawn with the colormap's top colour; by default the largest
        finite distance (1 when there is none or it is not positive).
    cmap : str
        A registered matplotlib colormap name.

    Returns
    -------
    ndarray, (H, W, 3) uint8
        Non-finite pixels are drawn in :data:`NAN_COLOUR`.
    """
    import matplotlib

    d = _map2d(dist)
    try:
        colormap = matplotlib.colormaps[cmap]
    except KeyError:
        raise ValueError(f"unknown colormap {cmap!r}; use a matplotlib name such as 'magma'") from None
    finite = np.isfinite(d)
    if vmax is None:
        top = float(d[finite].max()) if finite.any() else 0.0
        vmax = top if top > 0 else 1.0
    if not (np.isfinite(vmax) and vmax > 0):
        raise ValueError(f"vmax must be a positive finite distance, got {vmax}")
    lut = np.rint(colormap(np.linspace(0.0, 1.0, 256))[:, :3] * 255.0).astype(np.uint8)
    index = np.rint(np.clip(np.where(finite, d, 0.0) / vmax, 0.0, 1.0) * 255.0).astype(np.intp)
    out = lut[index]
    out[~finite] = NAN_COLOUR
    return out


def tonemap(rgb, *, exposure: float = 0.0) -> np.ndarray:
    """Linear sRGB to 8-bit sRGB: scale by ``2**exposure``, clip to [0, 1], encode.

    Non-finite values are drawn as 0.

    Parameters
    ----------
    rgb : array_like, (H, W, 3)
        Linear sRGB, 1 = display white.
    exposure : float
        Stops of exposure compensation.

    Returns
    -------
    ndarray, (H, W, 3) uint8
    """
    a = np.asarray(rgb, dtype=np.float64)
    if a.ndim != 3 or a.shape[2] != 3:
        raise ValueError(f"rgb must have shape (H, W, 3), got {a.shape}")
    x = np.clip(np.nan_to_num(a * 2.0**exposure, nan=0.0, posinf=0.0, neginf=0.0), 0.0, 1.0)
    return np.rint(srgb_encode(x) * 255.0).astype(np.uint8)


def quadtree_overlay(image_uint8, leaves, *, colour=(255, 64, 64)) -> np.ndarray:
    """A copy of ``image_uint8`` with the border of every quadtree leaf drawn 1 px wide.

    Parameters
    ----------
    image_uint8 : ndarray, (H, W) or (H, W, 3) uint8
        A grey picture is turned into RGB first.
    leaves : iterable of (y0, x0, h, w, value)
        Leaf rectangles in pixels, as :class:`monitor.distance.AdaptiveMap` gives them;
        each leaf's outermost rows and columns are drawn.
    colour : (r, g, b)

    Returns
    -------
    ndarray, (H, W, 3) uint8
    """
    img = np.asarray(image_uint8)
    if img.dtype != np.uint8 or img.ndim not in (2, 3) or (img.ndim == 3 and img.shape[2] != 3):
        raise ValueError(f"image must be (H, W) or (H, W, 3) uint8, got {img.shape} {img.dtype}")
    out = np.repeat(img[..., None], 3, axis=2) if img.ndim == 2 else img.copy()
    height, width = out.shape[:2]
    for leaf in leaves:
        y0, x0, h, w = (int(v) for v in leaf[:4])
        if h < 1 or w < 1 or y0 < 0 or x0 < 0 or y0 + h > height or x0 + w > width:
            raise ValueError(f"leaf {tuple(leaf[:4])} lies outside the {height}x{width} image")
        out[y0, x0 : x0 + w] = colour
        out[y0 + h - 1, x0 : x0 + w] = colour
        out[y0 : y0 + h, x0] = colour
        out[y0 : y0 + h, x0 + w - 1] = colour
    return out


def write_png(path, array) -> Path:
    """Write a uint8 (H, W) grey or (H, W, 3) RGB picture as PNG, atomically."""
    from PIL import Image

    a = np.asarray(array)
    if a.dtype != np.uint8 or a.ndim not in (2, 3) or (a.ndim == 3 and a.shape[2] != 3):
        raise ValueError(f"a PNG needs (H, W) or (H, W, 3) uint8, got {a.shape} {a.dtype}")
    path = Path(path)
    with atomic_path(path) as tmp:
        Image.fromarray(np.ascontiguousarray(a)).save(tmp, format="PNG", compress_level=PNG_COMPRESSION)
    return path


def plot_convergence(
    spp,
    distance,
    path,
    *,
    stderr=None,
    thresholds=(IMPERCEPTIBLE, ACCEPTABLE),
    true_distance=None,
    title: str | None = None,
) -> Path:
    """Plot distance against samples per pixel (log x) and write it as PNG, atomically.

    Parameters
    ----------
    spp : array_like, (m,)
        Positive samples per pixel of each measurement.
    distance : array_like, (m,)
        The (global) distance at each ``spp``.
    path : str or Path
        Destination PNG.
    stderr : array_like, (m,), optional
        Standard errors; drawn as a band of +- one standard error.
    thresholds : (imperceptible, acceptable)
        Drawn as labelled horizontal lines; ``()`` draws none.
    true_distance : array_like, (m,), optional
        A second curve, e.g. the full-map mean at the same ``spp``.
    title : str, optional

    Returns
    -------
    Path
        ``path``.
    """
    x = np.asarray(spp, dtype=np.float64)
    y = np.asarray(distance, dtype=np.float64)
    if x.ndim != 1 or x.shape != y.shape or x.size == 0:
        raise ValueError(f"spp and distance must be equal-length 1-D arrays, got {x.shape} and {y.shape}")
    if not np.all(x > 0):
        raise ValueError("spp must be positive for a log axis")
    extras = {"stderr": stderr, "true_distance": true_distance}
    for name, values in extras.items():
        if values is not None and np.shape(values) != x.shape:
            raise ValueError(f"{name} must have the shape of spp {x.shape}, got {np.shape(values)}")

    from matplotlib.ticker import ScalarFormatter

    fig = new_figure(6.4, 4.0)
    ax = fig.add_subplot()
    ax.set_xscale("log", base=2)  # passes double the spp between maps: 8, 16, 32 ... spp
    ax.xaxis.set_major_formatter(ScalarFormatter())
    ax.plot(x, y, marker="o", color="C0", label="distance")
    if stderr is not None:
        s = np.asarray(stderr, dtype=np.float64)
        ax.fill_between(x, y - s, y + s, color="C0", alpha=0.25, label="\u00b1 1 standard error")
    if true_distance is not None:
        ax.plot(x, np.asarray(true_distance, dtype=np.float64), marker="s", color="C1",
                label="full-map distance")
    for value, name, style in zip(thresholds, ("imperceptible", "acceptable"), ("--", ":")):
        ax.axhline(value, color="0.3", linestyle=style, linewidth=1.0, label=f"{name} ({value:g})")
    ax.set_xlabel("samples per pixel")
    ax.set_ylabel(r"distance ($\Delta E_L$)")
    ax.set_ylim(bottom=0.0)
    if title:
        ax.set_title(title, fontsize="medium")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    lines = title.count("\n") + 1 if title else 0
    fig.subplots_adjust(left=0.1, right=0.97, bottom=0.12, top=0.96 - 0.055 * lines)
    return save_figure(fig, path, tight=False)


#: The thread :func:`preload` started, while it may still run: matplotlib's fonts are not
#: thread-safe, so every other figure waits for it (:func:`new_figure`).
_warming: threading.Thread | None = None


def preload() -> threading.Thread:
    """Import matplotlib's figure and Agg canvas, and draw a first text, in a daemon thread; return it.

    ``monitor render`` calls it as its passes begin: the import and the font cache (about
    half a second) then load beside the passes, whose kernels leave the GIL, not after the
    stop. It collects garbage first: a collection on that thread could free Mitsuba objects
    of an earlier scene while a pass traces (Dr.Jit's registry then loses them mid-trace), so
    a process that renders scene after scene should not call it.
    """
    def warm():  # the import, and the font cache and mathtext parser a first text draw loads
        fig = new_figure(1.0, 1.0)
        fig.text(0.5, 0.5, r"0 $\Delta E_L$")
        fig.canvas.draw()

    global _warming
    gc.collect()
    thread = threading.Thread(target=warm, name="monitor-matplotlib", daemon=True)
    _warming = thread
    thread.start()
    return thread


def new_figure(width: float = 6.4, height: float = 4.0):
    """A matplotlib ``Figure`` of ``width`` x ``height`` inches at 100 dpi on an Agg canvas (no pyplot state)."""
    if _warming is not None and _warming is not threading.current_thread():
        _warming.join()
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=100)
    FigureCanvasAgg(fig)
    return fig


def save_figure(fig, path, *, tight: bool = True) -> Path:
    """Write a matplotlib ``Figure`` to ``path`` as PNG, atomically; ``tight`` lays it out first.

    The render's own figures set their margins instead (``tight=False``): the layout
    pass costs about as much as drawing them.
    """
    if tight:
        fig.tight_layout()
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", pil_kwargs={"compress_level": PNG_COMPRESSION})
    return path


#: Panel kinds of :func:`plot_summary`.
PANEL_KINDS = ("image", "distance", "count")


def plot_summary(path, panels, *, thresholds=(IMPERCEPTIBLE, ACCEPTABLE), title: str | None = None,
                 columns: int | None = None) -> Path:
    """Panels side by side (``columns`` to a row, default all), each with its scale, written as one PNG, atomically.

    ``panels``: ``(label, array, kind)`` triples. ``kind`` ``"image"``: an (H, W, 3)
    uint8 picture (:func:`tonemap`); ``"distance"``: an (H, W) Delta E_L map in the
    paper's false grey (black below ``thresholds[0]``, white above
    ``thresholds[1]``, NaN in :data:`NAN_COLOUR`) with a colour bar in Delta E_L;
    ``"count"``: an (H, W) map (samples per pixel) in viridis with its colour bar.
    Pixels are drawn as blocks (no interpolation), so small renders stay legible.
    """
    from matplotlib.colors import ListedColormap

    panels = list(panels)
    if not panels:
        raise ValueError("plot_summary needs at least one panel")
    lo, hi = (float(v) for v in thresholds)
    if not (0 <= lo < hi and np.isfinite(hi)):
        raise ValueError(f"thresholds must be 0 <= imperceptible < acceptable, got {tuple(thresholds)}")
    checked = []
    for label, a, kind in panels:
        if kind not in PANEL_KINDS:
            raise ValueError(f"panel {label!r}: kind must be one of {PANEL_KINDS}, got {kind!r}")
        a = np.asarray(a)
        if kind == "image" and (a.dtype != np.uint8 or a.ndim != 3 or a.shape[2] != 3):
            raise ValueError(f"panel {label!r}: an image panel needs (H, W, 3) uint8, got {a.shape} {a.dtype}")
        if kind != "image":
            a = _map2d(a, f"panel {label!r}")
        checked.append((str(label), a, kind))
    h, w = checked[0][1].shape[:2]
    aspect = h / w
    ncols = len(checked) if columns is None else int(columns)
    if ncols < 1:
        raise ValueError(f"columns must be a positive number of panels a row, got {columns!r}")
    nrows = -(-len(checked) // ncols)
    height = (3.6 * aspect + 0.3) * nrows + 0.3
    fig = new_figure(3.6 * ncols, height)
    grey = ListedColormap(np.linspace(0.0, 1.0, 256)[:, None].repeat(3, axis=1), name="false_grey").with_extremes(
        bad=np.array(NAN_COLOUR) / 255.0)
    for i, (label, a, kind) in enumerate(checked):
        ax = fig.add_subplot(nrows, ncols, i + 1)
        if kind == "image":
            ax.imshow(a, interpolation="nearest")
        elif kind == "distance":
            im = ax.imshow(np.ma.masked_invalid(a), cmap=grey, vmin=lo, vmax=hi, interpolation="nearest")
            bar = fig.colorbar(im, ax=ax, fraction=0.046, pad=0.03, extend="both")
            bar.set_label("\u0394E$_L$")
        else:
            finite = a[np.isfinite(a)]
            vmax = float(finite.max()) if finite.size else 1.0
            vmin = float(finite.min()) if finite.size else 0.0
            if vmax - vmin < 1e-6 * max(abs(vmax), 1.0):  # one count everywhere: a scale from 0 to it
                vmin, vmax = 0.0, max(vmax, 1.0)
            im = ax.imshow(a, cmap="viridis", vmin=vmin, vmax=vmax, interpolation="nearest")
            bar = fig.colorbar(im, ax=ax, fraction=0.046, pad=0.03)
            bar.set_label("samples per pixel")
        ax.set_title(label, fontsize="medium")
        ax.set_xticks([])
        ax.set_yticks([])
    if title:
        fig.suptitle(title)
    # panel titles 0.3 inch, the title 0.3 more; colour bars' labels on the right
    fig.subplots_adjust(left=0.01, right=0.94, bottom=0.02 / nrows, top=1 - (0.62 if title else 0.32) / height,
                        wspace=0.3, hspace=0.35 / (3.6 * aspect))
    return save_figure(fig, path, tight=False)


# --------------------------------------------------------------------------- dispersion maps (Section V-C)


def _grey(t: np.ndarray) -> np.ndarray:
    return np.round(np.clip(t, 0.0, 1.0) * 255.0).astype(np.uint8)


def _std_picture(std: np.ndarray, gamma: float) -> np.ndarray:
    var = np.asarray(std, dtype=np.float64) ** 2
    lo, hi = var.min(), var.max()
    t = (var - lo) / (hi - lo) if hi > lo else np.zeros_like(var)
    return _grey(t ** (1.0 / gamma))


def _axis_picture(axis: np.ndarray) -> np.ndarray:
    a = np.abs(np.asarray(axis, dtype=np.float64))
    return _grey(a / np.maximum(a.max(axis=-1, keepdims=True), 1e-300))


def dispersion_pictures(maps, *, gamma: float = DISPERSION_GAMMA) -> dict[str, np.ndarray]:
    """8-bit pictures of :class:`monitor.dispersion.DispersionMaps`, as in the paper's Figures 9 and 10.

    - ``std_ref``, ``std_test``: grey from black at the image's smallest local variance
      to white at its highest; the normalised variance t is shown as
      ``t ** (1 / gamma)`` (the footnote's gamma correction; ``gamma=2.2`` brightens
      small variances, ``gamma=1`` is linear in variance, ``gamma=2`` linear in std).
    - ``axis_ref``, ``axis_test``: (H, W, 3) the principal axis direction as an RGB
      colour, ``|a| / max_k |a_k|`` (sign-free; a grey axis is white, the red axis red).
    - ``fisher``, ``nmse``: grey ``clip(value, 0, 1)``, black where the difference is
      largest (D_Fish = 0, NMSE <= 0), white where it is smallest.
    """
    if not (isinstance(gamma, (int, float)) and math.isfinite(gamma) and gamma > 0):
        raise ValueError(f"gamma must be a finite number > 0, got {gamma!r}")
    return {
        "std_ref": _std_picture(maps.std_ref, gamma),
        "std_test": _std_picture(maps.std_test, gamma),
        "axis_ref": _axis_picture(maps.axis_ref),
        "axis_test": _axis_picture(maps.axis_test),
        "fisher": _grey(maps.fisher),
        "nmse": _grey(maps.nmse),
    }


def write_dispersion(maps, out_dir, *, prefix: str = "dispersion", gamma: float = DISPERSION_GAMMA) -> dict[str, Path]:
    """Write the maps as one EXR and the :func:`dispersion_pictures` as PNGs, atomically.

    ``{prefix}.exr`` holds float channels std_ref, std_test, mu_ref, mu_test,
    sigma_ref, sigma_test, d_fisher, fisher, nmse, card and axis_ref.R/G/B,
    axis_test.R/G/B, with the resolved parameters as JSON in the header attribute
    ``monitor.dispersion``; ``{prefix}_{name}.png`` holds each picture. Returns the
    paths by name ("exr" and the picture names).
    """
    import json

    from monitor.io import write_exr

    out_dir = Path(out_dir)
    pictures = dispersion_pictures(maps, gamma=gamma)
    names = ("std_ref", "std_test", "mu_ref", "mu_test", "sigma_ref", "sigma_test")
    channels = {name: getattr(maps, name) for name in names + ("d_fisher", "fisher", "nmse")}
    channels["card"] = maps.card.astype(np.float32)
    for name in ("axis_ref", "axis_test"):
        for i, c in enumerate("RGB"):
            channels[f"{name}.{c}"] = getattr(maps, name)[..., i]
    attributes = {"monitor.dispersion": json.dumps({**maps.params, "invalid": maps.invalid})}
    paths = {"exr": write_exr(out_dir / f"{prefix}.exr", channels, attributes=attributes)}
    for name, picture in pictures.items():
        paths[name] = write_png(out_dir / f"{prefix}_{name}.png", picture)
    return paths
