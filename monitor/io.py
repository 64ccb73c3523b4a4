"""Images in and out: OpenEXR files, display pictures (PNG, JPEG), ID buffers and the paper's ``.dist`` files.

Every reader raises :class:`ImageError` (a ``ValueError``) with a one-line message
naming the file and the fix; every writer is atomic (a temporary file in the same
folder, then ``os.replace``), so a failed write never leaves a half-written file.

Header attributes written by ``monitor`` (all optional):

============================  ======  ==============================================
``monitor.fov_x``             float   horizontal field of view of the camera, degrees
``monitor.ppd``               float   pixels per degree the render was judged at (given instead of a
                                      field of view, e.g. for an orthographic camera)
``monitor.white_luminance``   float   input luminance that maps to Y = 100
``monitor.viewing``           str     how it was judged: display, emitter or white (monitor.viewing)
``monitor.exposure``          float   the display viewing's exposure, stops
``monitor.colour_space``      str     one of ``monitor.colour.SPACES``
``monitor.spp``               int     samples per pixel of the render
``monitor.shape_names``       str     JSON list of shape names, indexed by ``shape_id``
============================  ======  ==============================================

Shape ids are labels (only which pixels share one matters): the channel
``shape_id`` of any pixel type (UINT, HALF, FLOAT holding whole numbers, -1 for
"no hit" included), else Mitsuba's own ``shape_index`` AOV, which its ``aov``
integrator writes as ``<name>.I`` (``aovs="shape_id:shape_index"`` gives
``shape_id.I``); see :data:`SHAPE_ID_CHANNELS`.

References
----------
Albin, S., Rougeron, G., Peroche, B., Tremeau, A. (2002). Quality Image Metrics for
Synthetic Images Based on Perceptual Color Differences. IEEE TIP 11(9), Section V-B
(the ``.dist`` file).
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import secrets
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = [
    "ImageError",
    "ExrImage",
    "SHAPE_ID_CHANNELS",
    "atomic_path",
    "leftovers",
    "write_npz",
    "read_exr",
    "read_image",
    "read_ids",
    "write_exr",
    "write_dist",
    "read_dist",
]

#: The first four bytes of every OpenEXR file.
EXR_MAGIC = b"\x76\x2f\x31\x01"

#: Header attributes OpenEXR manages itself; they are neither returned nor writable.
_STANDARD_ATTRIBUTES = frozenset(
    {
        "channels",
        "compression",
        "dataWindow",
        "displayWindow",
        "lineOrder",
        "pixelAspectRatio",
        "screenWindowCenter",
        "screenWindowWidth",
        "type",
        "tiles",
        "name",
        "version",
        "chunkCount",
    }
)

#: The types each ``monitor.*`` attribute must have when present.
_ATTRIBUTE_TYPES = {
    "monitor.fov_x": (int, float),
    "monitor.ppd": (int, float),
    "monitor.white_luminance": (int, float),
    "monitor.viewing": (str,),
    "monitor.exposure": (int, float),
    "monitor.colour_space": (str,),
    "monitor.spp": (int,),
    "monitor.shape_names": (str,),
}

_INT32 = (-(2**31), 2**31 - 1)

#: Channels read as shape ids, first found first: monitor's own, then Mitsuba's ``shape_index``
#: AOV under the names ``aovs="shape_id:shape_index"`` or ``"shape_index:shape_index"`` give.
#: Another ``<name>.I`` channel may be ``prim_index`` (the same suffix), so it is never guessed.
SHAPE_ID_CHANNELS = ("shape_id", "shape_id.I", "shape_index.I")


class ImageError(ValueError):
    """An image, ID or ``.dist`` file that cannot be used; the message names the file and the fix."""


@dataclass(frozen=True, eq=False)
class ExrImage:
    """An EXR image (or a display picture, :func:`read_image`) as ``monitor`` uses it.

    Attributes
    ----------
    path : str
        The file it was read from.
    rgb : ndarray, (H, W, 3) float32
        The linear colour channels, in the file's (declared) colour space.
    channels : dict of str to ndarray (H, W)
        Every other channel: ``uint32`` where stored as UINT, else ``float32``.
    attributes : dict of str to float, int or str
        The non-standard header attributes (``monitor.*`` and any others of those types).
    picture : bool
        Read from a display picture: decoded sRGB code values, to be judged as shown.
    """

    path: str
    rgb: np.ndarray
    channels: dict = field(default_factory=dict)
    attributes: dict = field(default_factory=dict)
    picture: bool = False

    @property
    def shape(self) -> tuple[int, int]:
        """``(H, W)``."""
        return self.rgb.shape[:2]

    @property
    def fov_x(self) -> float | None:
        """``monitor.fov_x`` in degrees, or None."""
        return _optional(self.attributes.get("monitor.fov_x"), float)

    @property
    def ppd(self) -> float | None:
        """``monitor.ppd`` (pixels per degree), or None."""
        return _optional(self.attributes.get("monitor.ppd"), float)

    @property
    def white_luminance(self) -> float | None:
        """``monitor.white_luminance``, or None."""
        return _optional(self.attributes.get("monitor.white_luminance"), float)

    @property
    def viewing(self):
        """The :class:`monitor.viewing.Viewing` the file records, or None.

        Files with a white luminance but no ``monitor.viewing`` predate the
        viewing models: their white was the scene's emitter's.
        """
        from .viewing import Viewing

        white = self.white_luminance
        model = self.attributes.get("monitor.viewing")
        if model is None:
            return None if white is None else Viewing.emitter(white)
        exposure = _optional(self.attributes.get("monitor.exposure"), float) or 0.0
        return Viewing.from_params({"viewing": str(model), "exposure": exposure,
                                    "white_luminance": 2.0 ** -exposure if white is None else white})

    @property
    def colour_space(self) -> str | None:
        """``monitor.colour_space``, or None."""
        return self.attributes.get("monitor.colour_space")

    @property
    def spp(self) -> int | None:
        """``monitor.spp``, or None."""
        return _optional(self.attributes.get("monitor.spp"), int)

    @property
    def shape_names(self) -> list[str] | None:
        """``monitor.shape_names`` decoded from JSON, or None."""
        raw = self.attributes.get("monitor.shape_names")
        return None if raw is None else json.loads(raw)

    @property
    def ids_channel(self) -> str | None:
        """The channel the shape ids are read from (the first of :data:`SHAPE_ID_CHANNELS`), or None."""
        return next((name for name in SHAPE_ID_CHANNELS if name in self.channels), None)

    @property
    def shape_ids(self) -> np.ndarray | None:
        """The shape ids (:attr:`ids_channel`) as (H, W) labels, or None when the file has none.

        uint32 when every id is in ``[0, 2**32)``, else int64 (negative ids such as -1 kept).
        """
        name = self.ids_channel
        return None if name is None else _as_ids(self.channels[name], f"{self.path}: channel {name}")


def _optional(value, kind):
    return None if value is None else kind(value)


# --------------------------------------------------------------------------- writing


@contextlib.contextmanager
def atomic_path(path):
    """Yield a temporary path next to ``path``; move it onto ``path`` only if the block succeeds.

    The temporary name keeps ``path``'s suffix, so writers that pick a format from the
    extension still work. Parent folders are created. On any exception the temporary
    file is removed and ``path`` is left as it was.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.{secrets.token_hex(4)}.tmp{path.suffix}")
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def write_npz(path, arrays: dict) -> Path:
    """``arrays`` (name: array) as an uncompressed ``.npz`` at ``path``, flushed to disk and moved in atomically."""
    path = Path(path)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:  # a file object: np.savez would append ".npz" to a name
            np.savez(f, **arrays)
            f.flush()
            os.fsync(f.fileno())
    return path


def write_text(path, text: str) -> Path:
    """Write ``text`` to ``path`` atomically (see :func:`atomic_path`)."""
    path = Path(path)
    with atomic_path(path) as tmp:
        Path(tmp).write_text(text)
    return path


def leftovers(folder, written, pattern: str) -> list[str]:
    """The names of the files in ``folder`` that match ``pattern`` (a regular expression over the whole name)
    and are not among ``written``: what an earlier run left there, for a note (nothing is removed)."""
    import re

    kept = {Path(f).resolve() for f in written}
    match = re.compile(pattern).fullmatch
    return sorted(f.name for f in Path(folder).iterdir() if f.is_file() and match(f.name) and f.resolve() not in kept)


def _channel_array(name: str, values) -> np.ndarray:
    """``values`` as an array EXR can store: float32 (FLOAT), float16 (HALF) or uint32 (UINT)."""
    a = np.asarray(values)
    if a.dtype in (np.float32, np.float16, np.uint32):
        return np.ascontiguousarray(a)
    if a.dtype == np.float64:
        # EXR has no 64-bit pixels; FLOAT is the usual home of float64 data.
        return np.ascontiguousarray(a, dtype=np.float32)
    if np.issubdtype(a.dtype, np.integer) and a.dtype != np.bool_:
        if a.size and (a.min() < 0 or a.max() > np.iinfo(np.uint32).max):
            raise ValueError(
                f"channel {name!r} holds integers outside [0, 2**32 - 1] "
                f"(min {a.min()}, max {a.max()}); UINT channels are unsigned 32-bit"
            )
        return np.ascontiguousarray(a, dtype=np.uint32)
    raise ValueError(
        f"channel {name!r} has dtype {a.dtype}; EXR stores float32 (FLOAT), float16 (HALF) "
        "or uint32 (UINT): cast it to one of those"
    )


def _expand_channels(channels: dict) -> dict[str, np.ndarray]:
    if not isinstance(channels, dict) or not channels:
        raise ValueError("channels must be a non-empty dict of name -> (H, W) array")
    out: dict[str, np.ndarray] = {}
    for name, values in channels.items():
        if not isinstance(name, str) or not name:
            raise ValueError(f"channel names must be non-empty strings, got {name!r}")
        if name == "RGB":
            rgb = np.asarray(values)
            if rgb.ndim != 3 or rgb.shape[2] != 3:
                raise ValueError(f"channel 'RGB' must have shape (H, W, 3), got {rgb.shape}")
            for i, c in enumerate("RGB"):
                if c in channels:
                    raise ValueError(f"give either 'RGB' or {c!r}, not both")
                out[c] = _channel_array(c, rgb[..., i])
        else:
            out[name] = _channel_array(name, values)
    shapes = {name: a.shape for name, a in out.items()}
    first = next(iter(shapes.values()))
    if len(first) != 2 or any(s != first for s in shapes.values()):
        raise ValueError(f"every channel must have the same (H, W) shape, got {shapes}")
    if min(first) < 1:
        raise ValueError(f"channels must hold at least one pixel, got shape {first}")
    return out


def _header_value(name: str, value):
    if not isinstance(name, str) or name in _STANDARD_ATTRIBUTES:
        raise ValueError(
            f"attribute name {name!r} is not allowed; use a non-standard name such as 'monitor.x'"
        )
    if isinstance(value, (bool, np.bool_)):
        raise ValueError(f"attribute {name!r} is a bool; store it as int 0 or 1")
    if isinstance(value, (int, np.integer)):
        if not _INT32[0] <= int(value) <= _INT32[1]:
            raise ValueError(f"attribute {name!r} = {value} does not fit EXR's 32-bit int")
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value)
    if isinstance(value, str):
        return value
    raise ValueError(
        f"attribute {name!r} has type {type(value).__name__}; header attributes must be "
        "float, int or str (JSON-encode lists)"
    )


def write_exr(path, channels: dict, *, attributes: dict | None = None) -> Path:
    """Write a single-part, ZIP-compressed scanline EXR, atomically.

    Parameters
    ----------
    path : str or Path
        Destination; parent folders are created.
    channels : dict of str to ndarray
        ``(H, W)`` arrays by channel name; the key ``'RGB'`` with an ``(H, W, 3)`` array
        expands to channels R, G, B. float32 is stored as FLOAT, float16 as HALF,
        uint32 (and non-negative integers that fit) as UINT, float64 as FLOAT.
    attributes : dict of str to float, int or str, optional
        Header attributes. EXR floats are 32-bit: a float comes back from
        :func:`read_exr` as the shortest decimal that round-trips through float32
        (39.3077 reads back as 39.3077).

    Returns
    -------
    Path
        ``path``.
    """
    import OpenEXR

    arrays = _expand_channels(channels)
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    for name, value in (attributes or {}).items():
        header[name] = _header_value(name, value)
    path = Path(path)
    with atomic_path(path) as tmp:
        with OpenEXR.File(header, arrays) as f:
            try:
                f.write(str(tmp))
            except RuntimeError as e:  # OpenEXR's own error names the temporary file
                reason = " ".join(str(e).replace(str(tmp), str(path)).split())
                raise OSError(f"cannot write {path}: {reason}") from None
    return path


def write_dist(path, dist) -> Path:
    """Write the paper's ``.dist`` file, atomically.

    Format: one float32 per pixel, little-endian, row-major (row 0 first, then along
    the row), no header; the reader must know ``(H, W)``. NaN values are written as NaN.

    References
    ----------
    Albin et al. (2002), Section V-B.
    """
    d = np.asarray(dist)
    if d.ndim != 2:
        raise ValueError(f"dist must be an (H, W) map, got shape {d.shape}")
    path = Path(path)
    with atomic_path(path) as tmp:
        tmp.write_bytes(np.ascontiguousarray(d, dtype="<f4").tobytes())
    return path


# --------------------------------------------------------------------------- reading


def _check_file(path: Path, what: str) -> None:
    if not path.exists():
        raise ImageError(f"{path}: no such {what} file; check the path")
    if path.is_dir():
        raise ImageError(f"{path} is a folder; give the {what} file itself")


def read_dist(path, shape) -> np.ndarray:
    """Read a ``.dist`` file (see :func:`write_dist`) as an ``(H, W)`` float32 map.

    ``shape`` is ``(H, W)`` (a longer shape such as the image's ``(H, W, 3)`` is cut to
    its first two entries); the file must hold exactly ``H * W * 4`` bytes.
    """
    path = Path(path)
    _check_file(path, ".dist")
    h, w = (int(s) for s in tuple(shape)[:2])
    size = path.stat().st_size
    if size != h * w * 4:
        raise ImageError(
            f"{path} holds {size} bytes, but a .dist for shape ({h}, {w}) holds "
            f"{h * w * 4} (one float32 per pixel, no header); give the image's shape"
        )
    return np.fromfile(path, dtype="<f4").astype(np.float32).reshape(h, w)


@contextlib.contextmanager
def _captured_output(messages: list[str]):
    """Collect what OpenEXR prints while reading, instead of letting it reach the terminal.

    OpenEXR's C core writes errors straight to file descriptor 2 and its Python bindings
    print warnings to ``sys.stdout``; either would break a one-line error or a JSON
    stdout. Both are captured and appended to ``messages`` on exit. The descriptor swap is
    process-wide for the duration of the read.
    """
    out = io.StringIO()
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError):  # no usable fd 2 (embedded interpreters): capture stdout only
        saved = None
    with tempfile.TemporaryFile() as sink:
        if saved is not None:
            os.dup2(sink.fileno(), 2)
        try:
            with contextlib.redirect_stdout(out):
                yield
        finally:
            if saved is not None:
                os.dup2(saved, 2)
                os.close(saved)
            sink.seek(0)
            text = sink.read().decode("utf-8", "replace") + out.getvalue()
            messages.extend(line.strip() for line in text.splitlines() if line.strip())


def _load(path: Path) -> tuple[dict, dict]:
    """``(attributes, channels)`` of the first part of an EXR file, or ImageError."""
    import OpenEXR

    _check_file(path, "EXR")
    with open(path, "rb") as f:
        magic = f.read(4)
    if magic != EXR_MAGIC:
        raise ImageError(f"{path} is not an OpenEXR file (no EXR magic number); give an .exr image")

    messages: list[str] = []
    failure = None
    with _captured_output(messages):
        try:
            with OpenEXR.File(str(path), separate_channels=True) as f:
                header = dict(f.header())
                # copy: the arrays belong to the file object and die with it
                channels = {n: c.pixels.copy() for n, c in f.channels().items()}
        except (RuntimeError, ValueError, TypeError, OSError, MemoryError) as e:
            failure = e
    if failure is not None or messages:
        # the C core's own line is the informative one; it starts with the path
        detail = messages[0].split(": ", 1)[-1] if messages else str(failure)
        raise ImageError(
            f"{path} is truncated or corrupt (OpenEXR: {detail}); write it again (or delete it, where a study "
            "renders it)"
        )
    return _attributes(path, header), channels


def _f32_float(value: float) -> float:
    # EXR float attributes are 32-bit; the shortest float32 decimal is the value written.
    return float(str(np.float32(value)))


def _attributes(path: Path, header: dict) -> dict:
    attrs = {}
    for name, value in header.items():
        if name in _STANDARD_ATTRIBUTES:
            continue
        if isinstance(value, float):
            attrs[name] = _f32_float(value)
        elif isinstance(value, (int, str)):
            attrs[name] = value
    for name, kinds in _ATTRIBUTE_TYPES.items():
        if name in attrs and not isinstance(attrs[name], kinds):
            raise ImageError(
                f"{path}: header attribute {name} is {attrs[name]!r} "
                f"({type(attrs[name]).__name__}); it must be {kinds[-1].__name__}"
            )
    if "monitor.shape_names" in attrs:
        try:
            names = json.loads(attrs["monitor.shape_names"])
        except json.JSONDecodeError:
            names = None
        if not (isinstance(names, list) and all(isinstance(n, str) for n in names)):
            raise ImageError(
                f"{path}: monitor.shape_names must be a JSON list of strings, "
                f"got {attrs['monitor.shape_names']!r}"
            )
    return attrs


def _as_ids(values: np.ndarray, where: str) -> np.ndarray:
    """Whole-valued (H, W) labels: uint32 when all lie in [0, 2**32), else int64; ImageError otherwise.

    Ids are labels (any integers, -1 for "no hit" too); :func:`monitor.distance.shape_labels`
    renumbers them for the kernels. The error names the first bad pixel's value as stored.
    """
    a = np.asarray(values)
    if a.dtype == np.uint32:
        return a
    if a.dtype == np.bool_ or not (
        np.issubdtype(a.dtype, np.integer) or np.issubdtype(a.dtype, np.floating)
    ):
        raise ImageError(f"{where} has dtype {a.dtype}; shape ids must be integers")
    if np.issubdtype(a.dtype, np.floating):
        # float64 holds every HALF and FLOAT value exactly: no overflow in the tests below
        wide = a.astype(np.float64)
        with np.errstate(invalid="ignore"):
            bad = ~np.isfinite(wide) | (wide != np.round(wide)) | (np.abs(wide) >= 2.0**63)
        if bad.any():
            y, x = (int(i) for i in np.argwhere(bad)[0])
            raise ImageError(
                f"{where} holds shape ids that are not whole numbers (e.g. {a[y, x].item()!r} at row {y}, "
                f"column {x}); store one whole-numbered label per shape (UINT, or whole HALF/FLOAT "
                "values; -1 is fine), e.g. a Mitsuba shape_index AOV rendered with a box filter at 1 spp"
            )
        a = wide.astype(np.int64)
    if a.size and a.min() >= 0 and a.max() <= np.iinfo(np.uint32).max:
        return a.astype(np.uint32)
    return a.astype(np.int64)


def _rgb_names(path: Path, names, layer: str | None) -> tuple[str, str, str]:
    if layer is not None:
        wanted = tuple(f"{layer}.{c}" for c in "RGB")
        if not set(wanted) <= set(names):
            raise ImageError(
                f"{path} has no layer {layer!r} with R, G, B (found channels: "
                f"{', '.join(sorted(names))}); pick another layer"
            )
        return wanted
    if {"R", "G", "B"} <= set(names):
        return ("R", "G", "B")
    if {"X", "Y", "Z"} <= set(names):  # a Mitsuba film with pixel_format xyz
        return ("X", "Y", "Z")
    if "Y" in names and not set(names) & {"R", "G", "B", "X", "Z"}:  # pixel_format luminance (_alpha)
        return ("Y", "Y", "Y")
    layers = sorted(
        {n[:-2] for n in names if n.endswith(".R") and {n[:-2] + ".G", n[:-2] + ".B"} <= set(names)}
    )
    if len(layers) == 1:
        return tuple(f"{layers[0]}.{c}" for c in "RGB")
    if layers:
        raise ImageError(
            f"{path} has several RGB layers ({', '.join(layers)}) and no plain R, G, B; "
            "choose one with layer= (monitor compare --layer NAME)"
        )
    raise ImageError(
        f"{path} has no R, G, B (or X, Y, Z, or Y) channels (found: {', '.join(sorted(names)) or 'none'}); "
        "write linear RGB as channels R, G, B"
    )


def read_exr(path, *, layer: str | None = None) -> ExrImage:
    """Read an EXR image: linear RGB, its other channels and ``monitor``'s header attributes.

    Parameters
    ----------
    path : str or Path
        An OpenEXR file; the first part is read.
    layer : str, optional
        Read ``<layer>.R``, ``<layer>.G``, ``<layer>.B`` as the colour. By default the
        plain R, G, B channels, else X, Y, Z (CIE XYZ, as a Mitsuba film with ``pixel_format``
        xyz writes it; converted to linear sRGB, its ``colour_space`` then), else a Y channel
        alone (luminance, as ``pixel_format`` luminance writes it: grey, R = G = B = Y in linear
        sRGB), else the only layer that has R, G, B.

    Returns
    -------
    ExrImage
        ``rgb`` as float32; HALF channels are widened to float32, UINT ones stay uint32.

    Raises
    ------
    ImageError
        Missing file, not an EXR, truncated or corrupt, no R/G/B channels, an ids channel
        (:data:`SHAPE_ID_CHANNELS`) that is not whole-valued, or a ``monitor.*`` attribute of
        the wrong type.
    """
    path = Path(path)
    attributes, raw = _load(path)
    names = _rgb_names(path, list(raw), layer)
    rgb = np.stack([raw[n].astype(np.float32, copy=False) for n in names], axis=-1)
    channels = {}
    for name, values in raw.items():
        if name in names:
            continue
        channels[name] = values if values.dtype == np.uint32 else values.astype(np.float32)
    if names == ("X", "Y", "Z"):  # CIE XYZ (a Mitsuba film with pixel_format xyz): linear sRGB from here on
        from .colour import to_srgb_linear

        rgb = to_srgb_linear(rgb, colour_space="xyz").astype(np.float32)
        attributes["monitor.colour_space"] = "srgb-linear"
    elif names == ("Y", "Y", "Y"):  # luminance alone: the grey of that luminance (D65, sRGB's white)
        attributes["monitor.colour_space"] = "srgb-linear"
    image = ExrImage(path=str(path), rgb=rgb, channels=channels, attributes=attributes)
    image.shape_ids  # noqa: B018 -- a bad ids channel fails the read, naming the file
    return image


def read_image(path, *, layer: str | None = None) -> ExrImage:
    """Read an OpenEXR file (:func:`read_exr`) or a display picture (PNG, JPEG, TIFF, ... as Pillow reads them).

    A picture is display-referred: its sRGB code values (8 bits; a 16-bit grey picture's 16,
    while Pillow reads 16-bit colour at 8) are decoded to linear sRGB in [0, 1], white 1
    (:func:`monitor.colour.srgb_decode`), and it records the display
    viewing at 0 EV, the only one under which the metric sees what a screen shows of it. It has
    no field of view and no shape ids; grey and palette pictures become RGB, alpha is dropped
    (the colour as stored).
    """
    path = Path(path)
    _check_file(path, "image")
    with open(path, "rb") as f:
        if f.read(4) == EXR_MAGIC:
            return read_exr(path, layer=layer)
    from PIL import Image, UnidentifiedImageError

    from .colour import srgb_decode

    if layer is not None:
        raise ImageError(f"{path} is a picture, not an EXR: it has no layer {layer!r}; drop --layer")
    try:
        with Image.open(path) as picture:
            picture.load()
            mode = picture.mode
            if mode in ("I", "I;16", "I;16B", "I;16L", "I;16N"):  # 16-bit grey
                code = np.asarray(picture, dtype=np.float64)[..., None].repeat(3, axis=-1) / 65535.0
            elif mode == "F":
                raise ImageError(f"{path} holds floating-point values, which are not display code values; "
                                 "give linear images as EXR")
            else:
                code = np.asarray(picture.convert("RGB"), dtype=np.float64) / 255.0
    except UnidentifiedImageError:
        raise ImageError(f"{path} is neither an OpenEXR file nor a picture Pillow reads; give an .exr, .png "
                         "or .jpg image") from None
    except Image.DecompressionBombError as e:  # Pillow's guard against pictures that claim to be huge
        raise ImageError(f"{path}: {' '.join(str(e).split()).rstrip('.')} (Pillow's guard); give an image that "
                         "large as EXR") from None
    except OSError as e:  # truncated or corrupt
        raise ImageError(f"{path} is truncated or corrupt ({' '.join(str(e).split())}); export it again") from None
    rgb = srgb_decode(np.clip(code, 0.0, 1.0)).astype(np.float32)
    attributes = {"monitor.viewing": "display", "monitor.exposure": 0.0, "monitor.colour_space": "srgb-linear"}
    return ExrImage(path=str(path), rgb=rgb, attributes=attributes, picture=True)


def read_ids(path, shape) -> np.ndarray:
    """Read an ID buffer as (H, W) labels: uint32, or int64 when some lie outside [0, 2**32).

    Parameters
    ----------
    path : str or Path
        ``.npy`` (a 2-D integer or whole-valued float array) or ``.exr`` (the first
        of :data:`SHAPE_ID_CHANNELS`, or the file's only channel).
    shape : tuple
        The image's ``(H, W)``; a longer shape such as ``(H, W, 3)`` is cut to ``(H, W)``.
    """
    path = Path(path)
    want = tuple(int(s) for s in tuple(shape)[:2])
    suffix = path.suffix.lower()
    if suffix == ".npy":
        _check_file(path, "ID")
        try:
            values = np.load(path, allow_pickle=False)
        except (ValueError, OSError, EOFError) as e:
            raise ImageError(f"{path} is not a readable .npy array ({e}); save ids with numpy.save")
        where = str(path)
    elif suffix == ".exr":
        _, raw = _load(path)
        name = next((n for n in SHAPE_ID_CHANNELS if n in raw), None)
        if name is None and len(raw) == 1:
            name = next(iter(raw))
        elif name is None:
            raise ImageError(
                f"{path} has none of the id channels {', '.join(SHAPE_ID_CHANNELS)} and several channels "
                f"({', '.join(sorted(raw))}); store the ids as a channel named shape_id (Mitsuba: "
                "aovs=\"shape_id:shape_index\")"
            )
        values, where = raw[name], f"{path}: channel {name}"
    else:
        raise ImageError(f"{path}: ids must be an .exr or .npy file, got {suffix or 'no suffix'!r}")
    if values.shape != want:
        raise ImageError(f"ids must have the image's shape {want}, got {values.shape} ({path})")
    return _as_ids(values, where)
