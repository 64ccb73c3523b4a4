"""Loading Mitsuba scenes for the progressive renderer, and what the metric needs from them.

:func:`load_scene` takes the bundled Cornell box, a scene file or a scene dict and
returns a Mitsuba scene loaded *without mesh merging* (Mitsuba 3.7+ merges meshes that
share a BSDF, which would fuse the walls and boxes into one shape and blind the shape-ID
buffer). :func:`camera_fov` and :func:`white_luminance` read the viewing parameters the
perceptual distance needs (paper Section IV-A: the apertures alpha_h, alpha_v; Section
V-A: the reference white).

References
----------
Albin, S., Rougeron, G., Peroche, B., Tremeau, A. (2002). Quality Image Metrics for
Synthetic Images Based on Perceptual Color Differences. IEEE TIP 11(9), Sections IV-A
and V-A.
"""

from __future__ import annotations

import contextlib
import hashlib
import math
import os
import re
from pathlib import Path

import numpy as np

from .. import backend

__all__ = [
    "BUNDLED_SCENE",
    "SceneError",
    "ensure_variant",
    "parse_parameter",
    "parse_resolution",
    "scene_digest",
    "load_scene",
    "camera_fov",
    "white_luminance",
]

#: The bundled Cornell box (``scenes/cornell-box.xml``, shipped as package data).
BUNDLED_SCENE = Path(__file__).resolve().parent.parent / "data" / "cornell-box.xml"


class SceneError(ValueError):
    """A scene that cannot be rendered or measured; the message names the problem and the fix."""


def ensure_variant() -> str:
    """Make sure a JIT RGB Mitsuba variant is active and return its name.

    A variant the caller already set is kept when it is one of
    :data:`monitor.backend.VARIANTS` (and, for LLVM, when libLLVM can run kernels);
    otherwise :func:`monitor.backend.variant` picks ``cuda_ad_rgb`` or ``llvm_ad_rgb``.

    Raises
    ------
    monitor.backend.BackendError
        When neither CUDA nor a usable libLLVM is present.
    """
    import mitsuba as mi

    current = mi.variant()
    if current == "cuda_ad_rgb":
        return current
    if current == "llvm_ad_rgb":
        err = backend.llvm_error()
        if err is not None:
            raise backend.BackendError(err)
        return current
    chosen = backend.variant()
    mi.set_variant(chosen)
    return chosen


def _resolution(resolution) -> tuple[int, int] | None:
    """``resolution`` (an int or ``(width, height)``) as a checked ``(width, height)``."""
    if resolution is None:
        return None
    pair = (resolution, resolution) if np.isscalar(resolution) else tuple(resolution)
    if len(pair) != 2 or not all(
        isinstance(v, (int, np.integer)) and not isinstance(v, bool) and v > 0 for v in pair
    ):
        raise SceneError(
            f"resolution must be a positive int or a (width, height) pair of them, got {resolution!r}"
        )
    return int(pair[0]), int(pair[1])


def parse_resolution(text: str) -> tuple[int, int]:
    """``"W"`` or ``"WxH"`` (pixels) as ``(width, height)``; a single number is a square film."""
    parts = str(text).lower().split("x")
    try:
        size = tuple(int(p) for p in parts)
    except ValueError:
        size = ()
    if len(size) == 1:
        size = size * 2
    if len(size) != 2 or min(size) < 1:
        raise SceneError(f"resolution must be W or WxH in pixels (e.g. 256 or 320x180), got {text!r}")
    return size


def scene_digest(scene) -> str | None:
    """SHA-256 of a scene file's bytes (None for a dict or a loaded scene): a resume checks it."""
    if scene is not None and not isinstance(scene, (str, os.PathLike)):
        return None
    path = Path(BUNDLED_SCENE if scene is None else scene)
    return hashlib.sha256(path.read_bytes()).hexdigest()


@contextlib.contextmanager
def _assets_beside(path: Path | None):
    """Resolve a scene file's relative asset paths against its own folder, from any working folder.

    Mitsuba looks files up through the thread's file resolver: the scene's folder goes
    first while it loads, and the resolver is restored after.
    """
    import mitsuba as mi

    if path is None:
        yield
        return
    resolver = mi.file_resolver() if hasattr(mi, "file_resolver") else mi.Thread.thread().file_resolver()
    kept = [str(resolver[i]) for i in range(len(resolver))]
    resolver.prepend(str(path.resolve().parent))
    try:
        yield
    finally:
        resolver.clear()
        for folder in kept:
            resolver.append(folder)


def _mitsuba_message(error: Exception) -> str:
    """Mitsuba's error text without its ``[file.cpp:123]`` prefixes, on one line."""
    text = re.sub(r"\[[\w.]+:\d+\]\s*", "", str(error))
    return " ".join(text.split())


def class_name(obj) -> str:
    """A Mitsuba object's own class name (Python integrators report their base class's, some plugins none)."""
    name = obj.class_name()
    return type(obj).__name__ if name in ("", "SamplingIntegrator") else name


@contextlib.contextmanager
def mitsuba_errors(doing: str):
    """Mitsuba's RuntimeErrors while ``doing`` as one-line SceneErrors.

    A scene can load and still fail where a plugin is first evaluated: a blackbody
    spectrum, for one, loads in an RGB variant and cannot be evaluated there.
    """
    import mitsuba as mi

    try:
        yield
    except RuntimeError as e:
        message = _mitsuba_message(e)
        hint = "; the monitor renders Mitsuba's RGB variants: give that plugin RGB values" if "spectral" in message else ""
        raise SceneError(f"Mitsuba failed {doing} in {mi.variant()}: {message}{hint}") from e


def parse_parameter(text: str) -> tuple[str, str]:
    """``"NAME=VALUE"`` (a scene file's ``$NAME``, as ``mitsuba -D``) as ``(name, value)``."""
    name, sep, value = str(text).partition("=")
    if not sep or not re.fullmatch(r"[A-Za-z_]\w*", name):
        raise SceneError(f"a scene parameter is NAME=VALUE (e.g. spp=64), got {text!r}")
    return name, value


def _parse(scene, config, parameters: dict):
    """``(parser state, description)`` of a path or dict scene; ``parameters`` fill a file's ``$name``."""
    import mitsuba as mi

    path = None
    if scene is None or isinstance(scene, (str, os.PathLike)):
        path = Path(BUNDLED_SCENE if scene is None else scene).resolve()
        what = f"scene file {path}"
        if not path.is_file():
            raise SceneError(f"{what} does not exist; give an existing Mitsuba XML scene file")
        parse = lambda: mi.parser.parse_file(config, str(path), **parameters)  # noqa: E731
    elif isinstance(scene, dict):
        what = "scene dict"
        if parameters:
            raise SceneError(f"scene parameters ({', '.join(parameters)}) fill a scene file's $names; "
                             "a dict has none: put the values in the dict")
        parse = lambda: mi.parser.parse_dict(config, scene)  # noqa: E731
    else:
        raise SceneError(
            f"scene must be None (the bundled Cornell box), a path, a dict or a mitsuba.Scene, "
            f"got {type(scene).__name__}"
        )
    try:
        with _assets_beside(path):
            return parse(), what, path
    except RuntimeError as e:
        message = _mitsuba_message(e)
        undefined = re.search(r"undefined parameter: \$(\w+)", message)
        unused = re.findall(r"\$(\w+)=", message) if "unused parameter" in message else []
        hint = (f"; give it a value with -D {undefined[1]}=VALUE" if undefined else
                f"; the scene uses no {', '.join('$' + n for n in unused)}: drop "
                f"{', '.join('-D ' + n for n in unused)}, or check the spelling" if unused else "")
        raise SceneError(f"{what} did not load: {message}{hint}") from None


def _check_parsed(state, what: str, box_filter: bool) -> None:
    import mitsuba as mi

    types = {node.type for node in state.nodes}
    if mi.ObjectType.Sensor not in types:
        raise SceneError(f"{what} has no sensor; add one (e.g. a perspective camera with an hdrfilm)")
    if mi.ObjectType.Emitter not in types:
        raise SceneError(f"{what} has no emitter; add a light (e.g. an area emitter on a shape)")
    # The loop adds each sample to the pixel it lands in (a box filter), so that per-pixel
    # budgets and sample counts stay exact; a film naming another filter is refused, never
    # rendered differently in silence. A film that names none gets the loop's box.
    for node in state.nodes:
        if node.type == mi.ObjectType.ReconstructionFilter:
            name = node.props.plugin_name()
            if name == "box":
                continue
            if not box_filter:
                raise SceneError(
                    f"{what}'s film has a '{name}' reconstruction filter; the progressive loop adds each "
                    "sample to its own pixel (a box filter): use <rfilter type=\"box\"/> or --box-filter")
            node.props = _box_filter_props(node.props)


def _box_filter_props(props):
    import mitsuba as mi

    box = mi.Properties("box")
    if props.id():
        box.set_id(props.id())
    return box


def _set_film_size(state, size: tuple[int, int], what: str) -> None:
    import mitsuba as mi

    films = [node for node in state.nodes if node.type == mi.ObjectType.Film]
    if not films:
        raise SceneError(f"{what} has a sensor without a film; add an hdrfilm to set the resolution")
    for node in films:
        crop = [k for k in ("crop_offset_x", "crop_offset_y", "crop_width", "crop_height") if k in node.props]
        if crop:  # a crop window is in the film's pixels: resizing the film would move it
            raise SceneError(f"{what} has a film with a crop window ({', '.join(crop)}); drop --resolution "
                             "to render the crop, or remove the crop to resize the film")
        node.props["width"], node.props["height"] = size


def _nested(state, node, kind):
    """The nodes of type ``kind`` that ``node``'s properties refer to."""
    import mitsuba as mi

    refs = [node.props[k] for k in node.props.keys() if node.props.type(k) == mi.Properties.Type.ResolvedReference]
    return [child for child in (state.nodes[r.index()] for r in refs) if child.type == kind]


def _set_max_depth(state, max_depth: int) -> None:
    """Set ``max_depth`` on the integrators that trace the scene's paths: its own, or those nested in a
    wrapper (``aov``, ``moment``), which has no depth of its own."""
    import mitsuba as mi

    todo = _nested(state, state.root, mi.ObjectType.Integrator)
    while todo:
        node = todo.pop()
        inner = _nested(state, node, mi.ObjectType.Integrator)
        if inner:
            todo.extend(inner)
        else:
            node.props["max_depth"] = int(max_depth)


def _check_loaded(scene, what: str) -> None:
    if not scene.sensors():
        raise SceneError(f"{what} has no sensor; add one (e.g. a perspective camera with an hdrfilm)")
    if not scene.emitters():
        raise SceneError(f"{what} has no emitter; add a light (e.g. an area emitter on a shape)")


def load_scene(scene=None, *, resolution=None, box_filter: bool = False, parameters: dict | None = None,
               max_depth: int | None = None):
    """Load a scene for progressive rendering, one shape per object.

    Parameters
    ----------
    scene : None, str, os.PathLike, dict or mitsuba.Scene
        None for the bundled Cornell box (:data:`BUNDLED_SCENE`), a Mitsuba XML file, a
        ``mi.load_dict``-style dict, or an already loaded scene (returned as is after the
        checks).
    resolution : int or (width, height), optional
        Overrides the size of every film in the scene (None keeps the film's). Not possible
        for an already loaded scene unless it matches.
    box_filter : bool
        Render a film whose reconstruction filter is not a box with a box filter (the
        loop's own) instead of refusing it.
    parameters : dict, optional
        Values of a scene file's ``$name`` parameters (``mitsuba -D name=value``); they
        override the file's defaults.
    max_depth : int, optional
        Path depth of the scene's own integrator (of those nested in it, for a wrapper such
        as ``aov``); a scene without one keeps none (the caller picks its integrator).

    Returns
    -------
    mitsuba.Scene
        Loaded with ``merge_meshes`` off, in the variant :func:`ensure_variant` chose.

    Raises
    ------
    SceneError
        A file that does not exist or does not load, a dict Mitsuba rejects, no sensor,
        no emitter, a bad resolution, a film filter other than a box (without
        ``box_filter``), or a ``max_depth`` for an integrator that has none (or for an
        already loaded scene).
    """
    import mitsuba as mi

    variant = ensure_variant()
    size = _resolution(resolution)
    parameters = {str(k): str(v) for k, v in (parameters or {}).items()}
    if isinstance(scene, mi.Scene):
        if parameters:
            raise SceneError("scene parameters fill a scene file's $names; a loaded scene has none: pass its path")
        _check_loaded(scene, "scene")
        if max_depth is not None:
            raise SceneError("max_depth is set on a scene's integrator as it loads; pass the scene's path or "
                             "dict, or an integrator dict")
        film = scene.sensors()[0].film()
        if size is not None and tuple(film.size()) != size:
            raise SceneError(
                f"cannot resize an already loaded scene's film from {tuple(film.size())} to {size}; "
                "pass the scene's path or dict instead"
            )
        return scene

    config = mi.parser.ParserConfig(variant)
    config.merge_meshes = False
    state, what, path = _parse(scene, config, parameters)
    _check_parsed(state, what, box_filter)
    if size is not None:
        _set_film_size(state, size, what)
    try:
        with _assets_beside(path):
            mi.parser.transform_all(config, state)
            if max_depth is not None:
                _set_max_depth(state, max_depth)
            loaded = mi.parser.instantiate(config, state)
    except RuntimeError as e:
        message = _mitsuba_message(e)
        unused = re.search(r'unreferenced propert.* of type "(\w+)".*"max_depth"', message)
        if max_depth is not None and unused:
            raise SceneError(f"{what}'s integrator '{unused[1]}' has no path depth to set; drop --max-depth "
                             "(it sets the depth of the scene's own path tracer)") from None
        # the loop renders in an RGB variant (backend.VARIANTS): a spectral plugin cannot load there
        hint = "; monitor renders in RGB: use an hdrfilm and RGB values" if "spectral" in message else ""
        raise SceneError(f"{what} did not load: {message}{hint}") from None
    if not isinstance(loaded, mi.Scene):
        raise SceneError(f"{what} describes a {type(loaded).__name__}, not a scene; use type 'scene'")
    _check_loaded(loaded, what)
    return loaded


def _sensor(scene_or_sensor):
    import mitsuba as mi

    if isinstance(scene_or_sensor, mi.Scene):
        if not scene_or_sensor.sensors():
            raise SceneError("scene has no sensor; add one (e.g. a perspective camera)")
        return scene_or_sensor.sensors()[0]
    return scene_or_sensor


def camera_fov(scene) -> tuple[float, float]:
    """Horizontal and vertical field of view of the scene's (first) sensor over its whole film, in degrees.

    The horizontal aperture is the sensor's ``x_fov``; the vertical one follows from the
    film aspect, ``tan(fov_y / 2) = tan(fov_x / 2) * H / W`` (a pinhole with square
    pixels).

    Parameters
    ----------
    scene : mitsuba.Scene or mitsuba.Sensor

    Returns
    -------
    (fov_x, fov_y) : tuple of float, degrees

    References
    ----------
    Albin et al. (2002), Section IV-A (alpha_h and alpha_v of equation 1).
    """
    import mitsuba as mi

    sensor = _sensor(scene)
    params = mi.traverse(sensor)
    if "x_fov" not in params.keys():
        raise SceneError(
            f"sensor {class_name(sensor)} has no field of view (no 'x_fov' parameter); "
            "use a perspective sensor or give the metric pixels per degree"
        )
    fov_x = float(np.asarray(params["x_fov"]).ravel()[0])
    width, height = (int(v) for v in sensor.film().size())
    fov_y = math.degrees(2 * math.atan(math.tan(math.radians(fov_x) / 2) * height / width))
    return fov_x, fov_y


def uv_grid(k: int = 4) -> np.ndarray:
    """(k*k, 2) surface coordinates at the centres of a k x k grid."""
    u = (np.arange(k) + 0.5) / k
    return np.stack(np.meshgrid(u, u), axis=-1).reshape(-1, 2)


def emitter_rgb(emitter, uv: np.ndarray) -> np.ndarray:
    """(n, 3) RGB radiance of ``emitter`` seen head-on at surface coordinates ``uv``."""
    import drjit as dr
    import mitsuba as mi

    si = dr.zeros(mi.SurfaceInteraction3f, len(uv))
    si.uv = mi.Point2f(uv[:, 0], uv[:, 1])
    si.wi = mi.Vector3f(0, 0, 1)  # local frame: looking straight at the emitting side
    value = emitter.eval(si)
    return np.stack([np.asarray(value[c], dtype=np.float64) for c in range(3)], axis=-1)


def _environment_rgb(emitter, n: int = 32) -> np.ndarray:
    """(2 n^2, 3) RGB radiance of an environment emitter over a latitude-longitude grid of directions."""
    import drjit as dr
    import mitsuba as mi

    theta = (np.arange(n) + 0.5) * np.pi / n
    phi = (np.arange(2 * n) + 0.5) * np.pi / n
    t, p = (a.ravel() for a in np.meshgrid(theta, phi))
    d = np.stack([np.sin(t) * np.cos(p), np.cos(t), np.sin(t) * np.sin(p)], axis=-1)
    si = dr.zeros(mi.SurfaceInteraction3f, len(d))
    si.wi = mi.Vector3f(-d[:, 0], -d[:, 1], -d[:, 2])  # arriving from direction d
    value = emitter.eval(si)
    return np.stack([np.asarray(value[c], dtype=np.float64) for c in range(3)], axis=-1)


def white_luminance(scene) -> float:
    """Luminance of the brightest emitter's radiance, in the renderer's units (the ``emitter`` viewing).

    Area emitters are evaluated head-on at a 4x4 grid of surface coordinates (a
    textured light counts its brightest sampled texel), environment emitters over a
    grid of directions (the brightest); the luminance is Rec. 709 Y of the linear
    sRGB radiance (:func:`monitor.colour.luminance`). Point, spot and directional
    lights have no radiance and count as 0.

    For the bundled Cornell box the light's radiance is RGB (18.387, 13.9873, 6.75357),
    Y = 14.40.

    Raises
    ------
    SceneError
        No emitter has a finite, positive radiance: view the picture on a display
        instead, or give the white luminance explicitly.

    References
    ----------
    Albin et al. (2002), Section V-A (the white the XYZ values are scaled to).
    """
    import mitsuba as mi

    from ..colour import luminance

    uv = uv_grid(4)
    delta = mi.EmitterFlags.DeltaPosition | mi.EmitterFlags.DeltaDirection
    best = 0.0
    for emitter in scene.emitters():
        if mi.has_flag(emitter.flags(), delta):
            continue
        infinite = mi.has_flag(emitter.flags(), mi.EmitterFlags.Infinite)
        shape = emitter.get_shape()  # an area light is named by its shape
        with mitsuba_errors(f"to evaluate emitter {(shape.id() if shape else '') or emitter.id()!r}"):
            y = luminance(_environment_rgb(emitter) if infinite else emitter_rgb(emitter, uv))
        y = y[np.isfinite(y)]
        if y.size:
            best = max(best, float(y.max()))
    if not best > 0:
        raise SceneError(
            f"none of the scene's {len(scene.emitters())} emitters has a radiance to take the white from "
            "(point, spot and directional lights have none); view it as a display shows it, or give the "
            "white luminance explicitly"
        )
    return best
