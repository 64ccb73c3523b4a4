"""A progressive Mitsuba renderer with per-pixel sample budgets and split half buffers.

Each call to :meth:`ProgressiveRenderer.render_pass` traces one wavefront built from the
active pixels only (pixel index repeated by its budget), with box-filtered jitter inside
each pixel, the ``independent`` sampler seeded from ``(seed, pass index)``, and one
``dr.eval``. Samples are accumulated per pixel into a sum, a sample count, and two
half buffers: pass ``k`` goes to half ``k % 2``, so the even and odd halves are
independent estimates of the same image (a reference-free split estimate).

Determinism
-----------
Floating-point atomics are not associative: when the samples of one pixel are added by
several threads (LLVM) or warps (CUDA) in a different order, the sum changes in its last
bits. Each pass therefore scatters *fixed-point* values into 64-bit integers (integer
addition is exact and order-free) and the host adds the pass to float64 accumulators.
The fixed-point unit is a power of two between ``2**-32`` and ``2**-31`` times the
scene's white luminance, so the quantisation (at most ``2**-32`` of the white per
sample) is far below anything visible, and float32 radiance values above ``2**-8`` of
the white are stored exactly. With the per-pass seed a function of ``(seed, pass index)`` only, a renderer
restored from :meth:`~ProgressiveRenderer.state` continues bit-identically.

Non-finite samples (NaN, inf) contribute 0 but are counted; samples beyond (at least)
``2**30 / budget`` times the white, ``budget`` being the pass's largest per-pixel
budget (far beyond any real radiance), are clamped so that a pass cannot overflow the
integers.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass
from typing import Callable

import numpy as np

from .ids import shape_ids
from .scene import SceneError, camera_fov, class_name, ensure_variant, load_scene, mitsuba_errors, white_luminance

__all__ = ["MAX_WAVEFRONT", "PASS_SAMPLES", "PassRecord", "ProgressiveRenderer", "pass_seed"]

#: Mitsuba / Dr.Jit index wavefronts with 32-bit integers.
MAX_WAVEFRONT = 2**32
#: Most samples of one pass of :meth:`ProgressiveRenderer.render_spp`: bounds its memory at any resolution.
PASS_SAMPLES = 1 << 22

#: Fixed-point headroom: per-pixel pass sums stay below 2**62 units (int64 holds 2**63).
_SUM_BITS = 62
#: Fixed-point resolution: the white luminance is about 2**32 units.
_WHITE_BITS = 32

_STATE_ARRAYS = ("sum_even", "count_even", "sum_odd", "count_odd")

#: Sensors that measure something other than a picture, and what they measure.
_METERS = {"RadianceMeter": "the radiance along one ray", "IrradianceMeter": "the irradiance arriving at a shape"}


@dataclass(frozen=True)
class PassRecord:
    """What one :meth:`ProgressiveRenderer.render_pass` call did."""

    #: Index of the pass (0 for the first); it went to half ``index % 2``.
    index: int
    #: Samples traced in this pass (the wavefront size).
    samples: int
    #: Wall-clock seconds of the pass, host work included.
    seconds: float

    def to_dict(self) -> dict:
        return asdict(self)


def pass_seed(seed: int, pass_index: int) -> int:
    """The 32-bit sampler seed of pass ``pass_index`` of a render seeded with ``seed``.

    A hash of the pair (numpy's ``SeedSequence``), so passes are decorrelated and a
    resumed render reseeds exactly as the uninterrupted one.
    """
    return int(np.random.SeedSequence([seed, pass_index]).generate_state(1, np.uint32)[0])


def _fixed_point_scale(white: float | None) -> float:
    """Units per radiance unit: a power of two (so float32 * scale is exact)."""
    reference = white if white is not None and math.isfinite(white) and white > 0 else 1.0
    return 2.0 ** (_WHITE_BITS - math.ceil(math.log2(reference)))


def _check_seed(seed) -> int:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= seed < 2**63:
        raise ValueError(f"seed must be an integer in [0, 2**63), got {seed!r}")
    return int(seed)


def _make_integrator(scene, integrator, max_depth):
    """The scene's integrator, or one built from ``integrator`` (a dict) and ``max_depth``."""
    import mitsuba as mi

    if integrator is None:  # the scene's own, its max_depth set as it loaded (load_scene); else a path tracer
        chosen = scene.integrator()
        if chosen is None:
            chosen = mi.load_dict({"type": "path", **({} if max_depth is None else {"max_depth": max_depth})})
    else:
        spec = dict(integrator)
        if max_depth is not None:
            if "max_depth" in spec and spec["max_depth"] != max_depth:
                raise ValueError(
                    f"max_depth={max_depth} contradicts the integrator dict's max_depth="
                    f"{spec['max_depth']}; give one of them"
                )
            spec["max_depth"] = max_depth
        try:
            chosen = mi.load_dict(spec)
        except (RuntimeError, TypeError) as e:
            raise ValueError(f"integrator {spec!r} did not load: {' '.join(str(e).split())}") from None
    # The loop calls integrator.sample(scene, sampler, ray): particle tracers (ptracer) and
    # Python AD integrators (prb, ...) have no such primal per-ray sample.
    ad_integrator = getattr(mi, "CppADIntegrator", ())
    if not isinstance(chosen, mi.SamplingIntegrator) or isinstance(chosen, ad_integrator):
        raise SceneError(
            f"integrator {class_name(chosen)} cannot be driven pass by pass (it is not a primal "
            "sampling integrator); use 'path' or 'volpath' in the scene (<integrator type=\"path\"/>)"
        )
    # aov returns its nested integrators' radiance (their channels "<name>.R", ...); alone, none: a black image
    if class_name(chosen) == "AOVIntegrator" and not any(n.endswith(".R") for n in chosen.aov_names()):
        raise SceneError("integrator aov has no integrator nested in it, so it renders no radiance; nest one "
                         "(<integrator type=\"aov\"> ... <integrator type=\"path\"/></integrator>) or use 'path'")
    return chosen


class ProgressiveRenderer:
    """Accumulate a Mitsuba render pass by pass, with per-pixel sample budgets.

    Parameters
    ----------
    scene : None, path, dict or mitsuba.Scene
        As for :func:`monitor.render.load_scene`; None is the bundled Cornell box.
    seed : int
        Seeds every pass (see :func:`pass_seed`).
    resolution : int or (width, height), optional
        Film size override (not for an already loaded scene).
    face_ids : bool
        One shape id per face of each box (see :mod:`monitor.render.ids`).
    max_depth : int, optional
        Path depth of the scene's integrator (:func:`monitor.render.load_scene`), or of
        ``integrator``; a scene without an integrator gets a ``path`` tracer of that depth.
    integrator : dict, optional
        A ``mi.load_dict`` integrator description replacing the scene's.
    box_filter : bool
        Render a film whose reconstruction filter is not a box with a box (the loop's
        own) instead of refusing it (:func:`monitor.render.load_scene`).
    ppd : float, optional
        Pixels per degree the metric sees the render at instead of the camera's field of
        view (needed for an orthographic sensor); recorded in :meth:`exr_attributes`.
    parameters : dict, optional
        Values of a scene file's ``$name`` parameters (:func:`monitor.render.load_scene`).
    sensor : int
        Which of the scene's sensors renders, in ``scene.sensors()`` order (as
        ``mi.render(scene, sensor=...)``).

    Attributes
    ----------
    scene, sensor, integrator
        The Mitsuba objects in use.
    width, height : int
        Image size; arrays are ``(height, width, ...)`` with row 0 at the top.
    ids : ndarray, (H, W) uint32
        Primary-ray shape ids (computed once); ``shape_names[ids]`` names them.
    shape_names : list of str
    fov_x, fov_y : float or None
        Camera apertures in degrees (:func:`monitor.render.camera_fov`); None for a
        sensor without a field of view (orthographic), which the metric sees in pixels
        per degree.
    white_luminance : float or None
        :func:`monitor.render.white_luminance`, None when no emitter has a radiance.
    grey : bool
        The film records luminance (``pixel_format`` ``luminance`` or ``luminance_alpha``):
        every sample is its luminance in R, G and B, the grey picture ``mi.render`` develops,
        and so it is judged (alpha is not part of the picture).
    ppd : float or None
        The ``ppd`` given.
    seed, pass_index : int
        The next pass has index ``pass_index``.
    sum_even, sum_odd : ndarray, (H, W, 3) float64
        Radiance sums of the even / odd passes.
    count_even, count_odd : ndarray, (H, W) int64
        Samples per pixel of the even / odd passes.
    """

    def __init__(
        self,
        scene=None,
        *,
        seed: int = 0,
        resolution=None,
        face_ids: bool = False,
        max_depth: int | None = None,
        integrator: dict | None = None,
        box_filter: bool = False,
        ppd: float | None = None,
        parameters: dict | None = None,
        sensor: int = 0,
    ):
        import mitsuba as mi

        ensure_variant()
        self.seed = _check_seed(seed)
        self.scene = load_scene(scene, resolution=resolution, box_filter=box_filter, parameters=parameters,
                                max_depth=max_depth if integrator is None else None)
        self.ppd = None if ppd is None else float(ppd)
        sensors = self.scene.sensors()
        if not (isinstance(sensor, (int, np.integer)) and 0 <= sensor < len(sensors)):
            raise SceneError(f"sensor must be the index of one of the scene's {len(sensors)} sensors "
                             f"(0 to {len(sensors) - 1}), got {sensor!r}")
        self.sensor = sensors[int(sensor)]
        if class_name(self.sensor) in _METERS:
            raise SceneError(
                f"the scene's sensor {int(sensor)} ({class_name(self.sensor)}) measures "
                f"{_METERS[class_name(self.sensor)]}, not a picture to judge; give the scene a perspective, "
                "thinlens or orthographic sensor (--sensor N picks another of its sensors)"
            )
        film = self.sensor.film()
        # A crop window renders that part of the film, as mi.render does: the image is the crop
        # (the sensor maps [0, 1]^2 onto the window).
        self.width, self.height = (int(v) for v in film.crop_size())
        self.grey = film.base_channels_count() in (1, 2)  # Y or YA
        film_width, film_height = (int(v) for v in film.size())
        self.integrator = _make_integrator(self.scene, integrator, max_depth)
        self.ids, self.shape_names = shape_ids(self.scene, face_ids=face_ids, sensor=self.sensor)
        try:
            fov_x, fov_y = camera_fov(self.sensor)
            # the crop's share of the aperture: the pixels per degree stay the film's (equation 1)
            self.fov_x, self.fov_y = fov_x * self.width / film_width, fov_y * self.height / film_height
        except SceneError:  # an orthographic sensor: the metric needs pixels per degree instead
            self.fov_x = self.fov_y = None
        try:
            self.white_luminance = white_luminance(self.scene)
        except SceneError:
            self.white_luminance = None
        self._scale = _fixed_point_scale(self.white_luminance)
        self._sampler = mi.load_dict({"type": "independent"})
        self.pass_index = 0
        self.sum_even = np.zeros((self.height, self.width, 3))
        self.sum_odd = np.zeros((self.height, self.width, 3))
        self.count_even = np.zeros((self.height, self.width), dtype=np.int64)
        self.count_odd = np.zeros((self.height, self.width), dtype=np.int64)

    # ------------------------------------------------------------------ accumulation

    @property
    def shape(self) -> tuple[int, int]:
        """``(H, W)``."""
        return self.height, self.width

    @property
    def sum(self) -> np.ndarray:
        """(H, W, 3) float64 radiance sum over all passes (a new array each call)."""
        return self.sum_even + self.sum_odd

    @property
    def count(self) -> np.ndarray:
        """(H, W) int64 samples per pixel over all passes (a new array each call)."""
        return self.count_even + self.count_odd

    @staticmethod
    def _mean(total: np.ndarray, count: np.ndarray) -> np.ndarray:
        mean = np.zeros(total.shape, dtype=np.float64)
        np.divide(total, count[..., None], out=mean, where=count[..., None] > 0)
        return mean.astype(np.float32)

    def image(self) -> np.ndarray:
        """(H, W, 3) float32 per-pixel mean radiance; 0 where a pixel has no sample."""
        return self._mean(self.sum, self.count)

    def render_spp(self, spp: int, *, pass_spp: int | None = None,
                   progress: Callable[[int, int], None] | None = None) -> None:
        """Add ``spp`` samples to every pixel in uniform passes of at most :data:`PASS_SAMPLES` samples.

        ``pass_spp``: at most this many spp a pass too (``spp // 2`` makes two or more passes, so
        that the even and odd halves both hold samples). ``progress(done, spp)`` after each pass.
        """
        cap = max(1, PASS_SAMPLES // (self.width * self.height))
        if pass_spp is not None:
            cap = max(1, min(cap, int(pass_spp)))
        done = 0
        while done < spp:
            step = min(cap, spp - done)
            self.render_pass(step)
            done += step
            if progress is not None:
                progress(done, spp)

    def exr_attributes(self, spp: int | None = None, *, viewing=None) -> dict:
        """The ``monitor.*`` EXR header attributes of this render (see :mod:`monitor.io`).

        ``spp``: the samples per pixel to record; default the mean count, rounded.
        ``viewing``: the :class:`monitor.viewing.Viewing` it was judged with
        (default: the emitter viewing, where the scene has an emitter white).
        """
        import json

        from ..viewing import Viewing

        if viewing is None and self.white_luminance is not None:
            viewing = Viewing.emitter(self.white_luminance)
        seen = {} if viewing is None else {f"monitor.{k}": v for k, v in viewing.params.items()}
        return {
            **({} if self.fov_x is None else {"monitor.fov_x": float(self.fov_x)}), **seen,
            "monitor.colour_space": "srgb-linear",
            "monitor.spp": int(round(float(self.count.mean()))) if spp is None else int(spp),
            "monitor.shape_names": json.dumps(list(self.shape_names)),
            # the metric's viewing when it was given in pixels per degree: compare reads it back
            **({} if self.ppd is None else {"monitor.ppd": self.ppd}),
        }

    def half_images(self) -> tuple[np.ndarray, np.ndarray]:
        """``(even, odd)``: the means of the even and of the odd passes, as :meth:`image`."""
        return self._mean(self.sum_even, self.count_even), self._mean(self.sum_odd, self.count_odd)

    # ------------------------------------------------------------------ one pass

    def _budget(self, spp) -> np.ndarray:
        """The flat int64 per-pixel budget of ``spp`` (a number for every pixel, or an (H, W) array)."""
        if isinstance(spp, (int, np.integer)) and not isinstance(spp, (bool, np.bool_)):
            if spp < 0:
                raise ValueError(f"spp must be >= 0, got {spp}")
            return np.full(self.width * self.height, int(spp), dtype=np.int64)
        budget = np.asarray(spp)
        if budget.shape != self.shape or not np.issubdtype(budget.dtype, np.integer):
            raise ValueError(
                f"spp must be an int or an integer array of shape {self.shape} (H, W), "
                f"got {budget.dtype} array of shape {budget.shape}"
            )
        flat = budget.ravel().astype(np.int64)
        if flat.size and flat.min() < 0:
            raise ValueError(f"per-pixel budgets must be >= 0, got a minimum of {flat.min()}")
        return flat

    def render_pass(self, spp) -> PassRecord:
        """Trace one pass and add it to the accumulation (half ``pass_index % 2``).

        Parameters
        ----------
        spp : int or ndarray (H, W) of integers
            Samples for every pixel, or a per-pixel budget (zeros allowed: those pixels
            get no sample).

        Returns
        -------
        PassRecord

        Raises
        ------
        ValueError
            A negative or mis-shaped budget, or a pass of ``2**32`` samples or more
            (Mitsuba's 32-bit wavefront limit).
        """
        start = time.perf_counter()
        flat = self._budget(spp)
        total = int(flat.sum())
        if total >= MAX_WAVEFRONT:
            raise ValueError(
                f"a pass of {total} samples ({self.width}x{self.height} pixels) overflows "
                f"Mitsuba's wavefront limit of 2**32 = {MAX_WAVEFRONT}; render fewer samples per pass"
            )
        if total > 0:
            with mitsuba_errors("to render the pass"):
                pass_sum, pass_count = self._trace(flat, total)
            if self.pass_index % 2 == 0:
                self.sum_even += pass_sum
                self.count_even += pass_count
            else:
                self.sum_odd += pass_sum
                self.count_odd += pass_count
        record = PassRecord(self.pass_index, total, time.perf_counter() - start)
        self.pass_index += 1
        return record

    @staticmethod
    def _pixels(flat, total):
        """The wavefront's pixel index per lane (pixel ``i``, ``flat[i]`` times, ``total`` in all), on the device.

        Every pass, uniform or not, traces the same kernel (a new scene or size compiles it once,
        about half a second): Dr.Jit reads a numpy array in place and compiles another kernel for
        one less aligned than its SIMD width, so the indices go in a 64-byte-aligned buffer.
        """
        import mitsuba as mi

        buffer = np.empty(total + 16, dtype=np.uint32)
        start = (-buffer.ctypes.data % 64) // buffer.itemsize
        pixel = buffer[start:start + total]
        pixel[:] = np.repeat(np.arange(flat.size, dtype=np.uint32), flat)
        return mi.UInt32(pixel)

    def _trace(self, flat, total):
        """Trace ``total`` samples; return the pass's (H, W, 3) sum and (H, W) count."""
        import drjit as dr
        import mitsuba as mi

        pixel, max_budget = self._pixels(flat, total), int(flat.max())
        sampler, sensor = self._sampler, self.sensor
        # every scalar that changes between passes is opaque: one kernel for all passes
        sampler.seed(dr.opaque(mi.UInt32, pass_seed(self.seed, self.pass_index)), total)

        x, y = pixel % self.width, pixel // self.width
        position = mi.Point2f(mi.Float(x), mi.Float(y)) + sampler.next_2d()  # box filter
        aperture = sampler.next_2d() if sensor.needs_aperture_sample() else mi.Point2f(0.5)
        when = mi.Float(sensor.shutter_open())
        if sensor.shutter_open_time() > 0:
            when += sampler.next_1d() * sensor.shutter_open_time()
        wavelength = sampler.next_1d() if mi.is_spectral else mi.Float(0.5)
        ray, weight = sensor.sample_ray_differential(
            when, wavelength, position * mi.ScalarVector2f(1 / self.width, 1 / self.height), aperture
        )
        ray.scale_differential(dr.opaque(mi.Float, 1 / math.sqrt(max_budget)))
        # the sensor's medium, as SamplingIntegrator::render passes it (a camera inside fog)
        radiance, _, _ = self.integrator.sample(self.scene, sampler, ray, sensor.get_medium(), True)
        radiance = radiance * weight
        if self.grey:
            radiance = mi.Color3f(mi.luminance(radiance))

        pixels = self.width * self.height
        int64 = dr.int64_array_t(mi.Float)
        limit = dr.opaque(mi.Float, 2.0**_SUM_BITS / (self._scale * max_budget))
        acc = dr.zeros(int64, 3 * pixels)
        count = dr.zeros(mi.UInt32, pixels)
        for c in range(3):
            v = radiance[c]
            v = dr.select(dr.isfinite(v), dr.clip(v, -limit, limit), 0.0)
            dr.scatter_add(acc, int64(dr.round(v * self._scale)), pixel * 3 + c)
        dr.scatter_add(count, mi.UInt32(1), pixel)
        dr.eval(acc, count)

        pass_sum = acc.numpy().reshape(self.height, self.width, 3).astype(np.float64) / self._scale
        return pass_sum, count.numpy().reshape(self.height, self.width).astype(np.int64)

    # ------------------------------------------------------------------ checkpoints

    def state(self) -> dict:
        """Everything needed to continue: the four buffers (copies), pass index, seed, size."""
        state = {name: getattr(self, name).copy() for name in _STATE_ARRAYS}
        state.update(
            pass_index=self.pass_index, seed=self.seed, width=self.width, height=self.height
        )
        return state

    def load_state(self, state: dict) -> ProgressiveRenderer:
        """Continue from :meth:`state` (of a renderer with the same scene, size and seed).

        The next pass is then bit-identical to the one the saved renderer would have
        traced. Returns ``self``.
        """
        missing = [k for k in (*_STATE_ARRAYS, "pass_index", "seed", "width", "height") if k not in state]
        if missing:
            raise ValueError(f"renderer state lacks {', '.join(missing)}; give a dict from state()")
        size = (int(state["width"]), int(state["height"]))
        if size != (self.width, self.height):
            raise ValueError(
                f"state is for a {size[0]}x{size[1]} image, this renderer is "
                f"{self.width}x{self.height}; use the same resolution"
            )
        if int(state["seed"]) != self.seed:
            raise ValueError(
                f"state was rendered with seed {int(state['seed'])}, this renderer has seed "
                f"{self.seed}; create the renderer with the state's seed"
            )
        arrays = {}
        for name in _STATE_ARRAYS:
            want = (self.height, self.width, 3) if name.startswith("sum") else self.shape
            a = np.asarray(state[name])
            if a.shape != want:
                raise ValueError(f"state[{name!r}] has shape {a.shape}, expected {want}")
            arrays[name] = a.astype(np.float64 if name.startswith("sum") else np.int64, copy=True)
        for name, a in arrays.items():
            setattr(self, name, a)
        self.pass_index = int(state["pass_index"])
        return self
