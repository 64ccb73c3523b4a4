"""The perceptual progressive render: render, accumulate, measure, decide, allocate.

:func:`render_until_converged` joins the Mitsuba :class:`~monitor.render.ProgressiveRenderer`
(render, accumulate) to the renderer-independent
:class:`~monitor.stopping.ConvergenceMonitor` (measure, decide) and
:class:`~monitor.allocation.Allocator` (allocate). It writes an atomic checkpoint,
with the pictures of the image so far (``render.png``, ``spp.png``, ``distance.png``; see
:data:`PICTURE_SPACING`), after a pass when ``checkpoint_every`` seconds have passed since
the last one, at the stop and at a Ctrl-C, so a render killed at any point (SIGKILL) resumes from its
last checkpoint with :func:`render_until_converged` ``(resume=True)``, renders the
passes since again, and ends with the same image and decisions as an uninterrupted
run with the same seed (a wall-clock ``time_budget`` is the one input that is not
reproducible). A Ctrl-C is held until the pass in flight ends, then the checkpoint
and the outputs of the image so far are written and :class:`Interrupted` is raised;
a second Ctrl-C raises at once. The output folder is locked (``.lock``) for the
whole render.

Outputs in ``out_dir``: ``render.exr`` (RGB, ``shape_id``, ``spp``), ``render.png``
(tone-mapped), ``distance.png`` (false grey of the image's distance map),
``spp.png`` (the sample-count map), ``log.json`` (one record per pass and the
resolved settings), ``convergence.png`` (distance against spp, thresholds
drawn), ``summary.png`` (render, its distance map and samples per pixel side
by side, with their scales) and ``checkpoint.npz``.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Callable

import numpy as np

from . import options
from .allocation import pass_mean
from .render.checkpoint import CheckpointError
from .render.scene import class_name, parse_parameter
from .validation import check_choice
from .viewing import Viewing

#: The checkpoint's file name in the output folder.
CHECKPOINT = "checkpoint.npz"
#: The lock file a render holds in its output folder.
LOCK = ".lock"
#: The settings a resume may change: they move only where the render stops.
RESUMABLE = ("max_spp", "threshold", "time_budget", "checkpoint_every")
MAX_RESOLUTION = 16384
#: The pictures of the image so far go with a checkpoint once the render has run this many times
#: as long as they last took, so that they take at most 2 % of its time at any size.
PICTURE_SPACING = 50.0


@dataclass(frozen=True)
class RenderSettings:
    """Everything that decides a perceptual render; stored in its checkpoint and log."""

    scene: str | None = None  #: scene file; None is the bundled Cornell box
    #: ``(name, value)`` pairs for the scene file's ``$name`` parameters (``mitsuba -D``)
    parameters: tuple[tuple[str, str], ...] = ()
    sensor: int = 0  #: which of the scene's sensors renders (``mi.render(scene, sensor=...)``)
    #: film size ``(width, height)``; None keeps the scene film's own (an int is a square film)
    resolution: tuple[int, int] | None = None
    policy: str = options.POLICIES[0]
    reference: str | None = None  #: EXR path, for policy="reference"
    threshold: float = options.THRESHOLD
    patience: int = options.PATIENCE
    pass_spp: int = options.PASS_SPP
    min_spp: float = 0.0
    max_spp: float | None = float(options.MAX_SPP)
    time_budget: float | None = None
    allocation: str = options.ALLOCATIONS[0]  #: how the next pass's samples are spread
    seed: int = 0
    n: int = options.GLOBAL_N
    sampling: str = options.MONITOR_SAMPLING  #: how the monitor draws its centres
    lag: int | str = "half"
    scale: float | None = None  #: None: the monitor's default for the policy
    rate: bool = True  #: previous: raise the calibration where the estimate falls slower than 1/sqrt(spp)
    max_depth: int | None = None
    face_ids: bool = False
    box_filter: bool = False  #: render a film with another reconstruction filter with a box
    ppd: float | None = None  #: pixels per degree for the metric instead of the camera's field of view
    floor: float = 0.25
    spread: int = 2
    luminance: float = options.LUMINANCE  #: adapting luminance of the white, cd/m^2
    pool: str = options.POOLS[0]
    surround: str = options.SURROUNDS[0]
    chroma: str = options.CHROMAS[0]
    viewing: str = options.VIEWINGS[0]  #: display, emitter or white (monitor.viewing)
    exposure: float = 0.0  #: display viewing: stops of exposure
    white_luminance: float | None = None  #: an explicit white (the ``white`` viewing)
    checkpoint_every: float = 30.0  #: seconds between checkpoints at most (0: every pass); also at stop and Ctrl-C

    def __post_init__(self):
        check_choice(self.policy, options.POLICIES, "policy")
        check_choice(self.allocation, options.ALLOCATIONS, "allocation")
        check_choice(self.sampling, options.SAMPLINGS, "sampling")
        check_choice(self.pool, options.POOLS, "pool")
        check_choice(self.surround, options.SURROUNDS, "surround")
        check_choice(self.chroma, options.CHROMAS, "chroma")
        if (self.policy == "reference") != (self.reference is not None):
            raise ValueError("give a reference image (--reference FILE) exactly when the policy is 'reference'")
        if int(self.pass_spp) < 1:
            raise ValueError(f"pass_spp must be a positive number of samples per pixel, got {self.pass_spp}")
        # a dict, or the JSON lists of a checkpoint, as sorted (name, value) pairs: one spelling per render
        pairs = self.parameters.items() if isinstance(self.parameters, dict) else self.parameters
        object.__setattr__(self, "parameters", tuple(sorted(parse_parameter(f"{k}={v}") for k, v in pairs)))
        if self.resolution is not None:
            # an int (older settings, the stopping study) is a square film; a JSON list a pair
            size = self.resolution
            pair = (size, size) if isinstance(size, (int, np.integer)) else tuple(size)
            if len(pair) != 2 or not all(isinstance(v, (int, np.integer)) and not isinstance(v, bool) for v in pair):
                raise ValueError(f"resolution must be None, an int or a (width, height) pair of ints, got {size!r}")
            object.__setattr__(self, "resolution", (int(pair[0]), int(pair[1])))
            check_size(*self.resolution, self.pass_spp)
        if self.ppd is not None and not (isinstance(self.ppd, (int, float)) and 0 < self.ppd < float("inf")):
            raise ValueError(f"ppd must be a positive number of pixels per degree, got {self.ppd!r}")
        if not self.checkpoint_every >= 0:
            raise ValueError(f"checkpoint_every must be >= 0 seconds, got {self.checkpoint_every}")
        if self.max_spp is None and self.time_budget is None and self.threshold <= 0:
            raise ValueError("nothing would stop this render: give max_spp, time_budget or a positive threshold")
        self.viewing_of(None)  # a bad viewing fails here, before the scene loads

    def viewing_of(self, renderer) -> Viewing:
        """The resolved viewing; the emitter model takes ``renderer``'s brightest emitter (None: checks only)."""
        def emitter_white():
            if renderer is None:
                return 1.0
            if renderer.white_luminance is None:
                raise ValueError("the scene's emitters have no radiance to take an emitter white from (point, spot "
                                 "and directional lights have none); use --viewing display or --white-luminance Y")
            return renderer.white_luminance
        return Viewing.resolve(self.viewing, exposure=self.exposure, white_luminance=self.white_luminance,
                               emitter_white=emitter_white)


def check_size(width: int, height: int, pass_spp: int, *, film: bool = False) -> None:
    """Refuse a film outside [8, MAX_RESOLUTION] pixels a side, or a pass over Mitsuba's wavefront limit.

    ``film``: the size is the scene film's own (no ``--resolution`` given), which the message names.
    """
    if not (8 <= width <= MAX_RESOLUTION and 8 <= height <= MAX_RESOLUTION):
        if film:
            raise ValueError(f"the scene's film is {width}x{height} pixels, and the metric needs 8 to {MAX_RESOLUTION} "
                             "a side (a 2-degree focus of several pixels); give --resolution WxH")
        raise ValueError(f"resolution must lie in [8, {MAX_RESOLUTION}] pixels a side, got {width}x{height}")
    wavefront = width * height * int(pass_spp)
    if wavefront >= 2**32:
        raise ValueError(
            f"a pass of {width}x{height} pixels at {pass_spp} spp is {wavefront} "
            "samples, over Mitsuba's 2**32 wavefront limit; lower --pass-spp or --resolution"
        )


class Interrupted(KeyboardInterrupt):
    """A Ctrl-C ended the render; ``checkpoint`` is the file it resumes from (None when it wrote none)."""

    def __init__(self, checkpoint: Path | None = None):
        super().__init__()
        self.checkpoint = checkpoint


class OutputBusy(ValueError):
    """Another render holds the output folder's lock."""


class ResumeRefused(ValueError):
    """Settings given to a resume that differ from the render's own and cannot change mid-render (``names``)."""

    def __init__(self, names, out: Path):
        self.names = list(names)
        super().__init__(f"the render in {out} keeps its settings: {', '.join(self.names)} cannot change "
                         f"mid-render (only {', '.join(RESUMABLE)} can)")


class RenderExists(ValueError):
    """The output folder already holds a render (its checkpoint), and neither resume nor overwrite was asked."""


@dataclass
class RenderResult:
    """The finished render: its settings, one record per pass, the final decision and files."""

    settings: RenderSettings
    records: list = field(default_factory=list)
    image: np.ndarray | None = field(default=None, repr=False)
    count: np.ndarray | None = field(default=None, repr=False)
    outputs: list = field(default_factory=list)
    distance_map: np.ndarray | None = field(default=None, repr=False)  #: the last pass's map

    @property
    def final(self) -> dict:
        return self.records[-1] if self.records else {}


def _load_reference(settings: RenderSettings, renderer):
    """The reference image of ``settings``, refused when its EXR header says it is of another render."""
    if settings.reference is None:
        return None
    from .io import read_exr

    ref = read_exr(settings.reference)
    differences = _reference_differences(ref, renderer)
    if differences:
        raise ValueError(f"reference {settings.reference} is not of this render: {'; '.join(differences)}")
    return ref.rgb


def _reference_differences(ref, renderer) -> list[str]:
    """What the reference's EXR header says differs from ``renderer``'s scene (an absent attribute says nothing)."""
    h, w = renderer.shape
    out = []
    if ref.shape != renderer.shape:
        out.append(f"it is {ref.shape[1]}x{ref.shape[0]} but the render is {w}x{h}; render the reference "
                   f"at --resolution {w}x{h}")
    names = ref.attributes.get("monitor.shape_names")
    if names is not None:
        # face ids split a shape into "<shape>/<face>": the same scene either way
        theirs, ours = (list(dict.fromkeys(n.split("/")[0] for n in ns))
                        for ns in (json.loads(names), renderer.shape_names))
        if set(theirs) != set(ours):
            out.append(f"its shapes are not the scene's (only in the reference: "
                       f"{', '.join(n for n in theirs if n not in ours) or '-'}; only in the scene: "
                       f"{', '.join(n for n in ours if n not in theirs) or '-'})")
        elif theirs != ours:
            out.append("its shapes are the scene's in another order")
    if ref.fov_x is not None and renderer.fov_x is not None and not np.isclose(ref.fov_x, renderer.fov_x, rtol=1e-4):
        out.append(f"its field of view is {ref.fov_x:.4g} degrees but the camera's is {renderer.fov_x:.4g}")
    # An emitter white is the scene's light; another viewing's white says nothing of the scene.
    seen = ref.viewing
    if (seen is not None and seen.model == "emitter" and renderer.white_luminance is not None
            and not np.isclose(seen.white_luminance, renderer.white_luminance, rtol=1e-4)):
        out.append(f"its emitter white is {seen.white_luminance:.5g} but the scene's is "
                   f"{renderer.white_luminance:.5g}")
    return out


def build(settings: RenderSettings):
    """``(renderer, monitor, reference)`` for ``settings``: the render's parts before its first pass."""
    from .allocation import Allocator
    from .render import ProgressiveRenderer
    from .stopping import ConvergenceMonitor

    renderer = ProgressiveRenderer(
        settings.scene, seed=settings.seed, resolution=settings.resolution,
        face_ids=settings.face_ids, max_depth=settings.max_depth, box_filter=settings.box_filter,
        ppd=settings.ppd, parameters=dict(settings.parameters), sensor=settings.sensor,
    )
    if settings.resolution is None:  # the film's own size, known only now
        check_size(renderer.width, renderer.height, settings.pass_spp, film=True)
    if settings.ppd is None and renderer.fov_x is None:
        raise ValueError(
            f"the scene's sensor ({class_name(renderer.sensor)}) has no "
            "field of view; give the viewing distance as pixels per degree with --ppd N"
        )
    reference = _load_reference(settings, renderer)
    allocator = Allocator(
        mode=settings.allocation, floor=settings.floor,
        spread=settings.spread, seed=settings.seed,
    )
    monitor = ConvergenceMonitor(
        policy=settings.policy, reference=reference, threshold=settings.threshold,
        patience=settings.patience, min_spp=settings.min_spp, max_spp=settings.max_spp,
        time_budget=settings.time_budget, n=settings.n, sampling=settings.sampling, seed=settings.seed,
        lag=settings.lag,
        scale=settings.scale, rate=settings.rate, ids=renderer.ids,
        **({"ppd": settings.ppd} if settings.ppd is not None else {"fov_x": renderer.fov_x, "fov_y": renderer.fov_y}),
        viewing=settings.viewing_of(renderer), allocation=allocator, pass_spp=settings.pass_spp,
        luminance=settings.luminance, pool=settings.pool, surround=settings.surround, chroma=settings.chroma,
    )
    return renderer, monitor, reference


def render_until_converged(
    settings: RenderSettings | None = None, *, out_dir, resume: bool = False, overwrite: bool = False,
    progress: Callable[[dict], None] | None = None, **kwargs,
) -> RenderResult:
    """Render until perceptually converged (or a budget runs out); see the module docstring.

    ``settings`` or keyword arguments of :class:`RenderSettings`. With ``resume``
    the settings come from ``out_dir``'s checkpoint; keyword arguments may change
    only those of :data:`RESUMABLE` (where the render stops), others may repeat the
    render's values but not change them (:class:`ResumeRefused`), and a scene or
    reference file whose content changed since the render began is an error.
    A render already in ``out_dir`` is an error unless ``overwrite`` (its files
    are then replaced, each atomically), and so is one still running there
    (:class:`OutputBusy`). ``progress(record)`` is called after every pass. A Ctrl-C
    writes the checkpoint and the outputs of the image so far, then raises
    :class:`Interrupted`.
    """
    out = Path(out_dir)
    ckpt = out / CHECKPOINT
    if resume:
        if settings is not None:
            raise ValueError("a resumed render keeps its checkpoint's settings: give the ones to change "
                             f"({', '.join(RESUMABLE)}) as keyword arguments, not settings")
        if not ckpt.is_file():  # before the lock makes the folder
            raise CheckpointError(f"checkpoint {ckpt} does not exist; check the render folder")
    else:
        settings = settings if settings is not None else RenderSettings(**kwargs)
        settings = _absolute(replace(settings, **kwargs) if kwargs else settings)
        _refuse_existing(out, overwrite)  # before the scene loads, which can take long
        parts = build(settings)[:2]  # before the lock makes the folder: a scene that fails leaves nothing behind
    with _locked(out):
        if resume:
            start = _resumed(ckpt, kwargs)
        else:
            _refuse_existing(out, overwrite)  # again: another render may have ended there meanwhile
            start = RenderStart(settings, *parts, sources=source_digests(settings))
        # a replaced render's checkpoint goes at the first pass: a resume must not find it after a kill
        return _run(start, out, progress, resumed=resume, replacing=not resume and ckpt.exists())


def _refuse_existing(out: Path, overwrite: bool) -> None:
    if (out / CHECKPOINT).exists() and not overwrite:
        raise RenderExists(f"{out} already holds a render; pass --resume {out} to continue it, --force to "
                           "replace it, or choose another --out")


@dataclass
class RenderStart:
    """A render's parts where its passes begin (new or resumed); its records grow as it runs."""

    settings: RenderSettings
    renderer: object
    monitor: object
    sources: dict  #: content digests of the scene and reference files
    records: list = field(default_factory=list)
    next_budget: np.ndarray | None = None
    changes: dict = field(default_factory=dict)  #: the settings a resume changed


def source_digests(settings: RenderSettings) -> dict:
    """Content digests of ``settings``' scene and reference files (a resume checks them)."""
    from .render.scene import scene_digest

    return {"scene": scene_digest(settings.scene),
            "reference": None if settings.reference is None else scene_digest(settings.reference)}


def _absolute(settings: RenderSettings) -> RenderSettings:
    """``settings`` with its file paths absolute: a resume from another working folder finds the same files."""
    return replace(settings, **{k: str(Path(v).absolute()) for k in ("scene", "reference")
                                if (v := getattr(settings, k)) is not None})


def _resumed(ckpt: Path, given: dict) -> RenderStart:
    """The render checkpointed in ``ckpt``, with the settings ``given`` that differ from its own applied
    (those of :data:`RESUMABLE`; any other that differs is refused)."""
    from .render import load_checkpoint
    from .stopping import ConvergenceMonitor

    state, extra = load_checkpoint(ckpt)
    stored = RenderSettings(**extra["settings"])
    settings = _absolute(replace(stored, **given))  # spelled as a new render's: "scene.xml" is its absolute path
    changes = {k: getattr(settings, k) for k in given if getattr(settings, k) != getattr(stored, k)}
    refused = [k for k in changes if k not in RESUMABLE]
    if refused:
        raise ResumeRefused(refused, ckpt.parent)
    for kind, path in (("scene", settings.scene), ("reference", settings.reference)):
        if extra["sources"][kind] is None:
            continue
        shown = "the bundled scene" if path is None else f"the {kind} {path}"
        if path is not None and not Path(path).is_file():
            raise ValueError(f"{shown} of the render in {ckpt.parent} no longer exists; restore it")
        if source_digests(settings)[kind] != extra["sources"][kind]:
            raise ValueError(f"{shown} changed since the render in {ckpt.parent} began; restore it, "
                             "or render it again (--force)")
    renderer, _, reference = build(settings)
    renderer.load_state(state)
    monitor_state = extra["monitor"]
    monitor_state["params"].update({k: v for k, v in changes.items() if k in monitor_state["params"]})
    monitor = ConvergenceMonitor.from_state(monitor_state, reference=reference, ids=renderer.ids)
    return RenderStart(settings, renderer, monitor, extra["sources"], extra["records"], extra["next_budget"], changes)


def _run(start: RenderStart, out: Path, progress, resumed: bool, replacing: bool) -> RenderResult:
    """Passes from ``start`` to the monitor's stop, checkpointed every ``checkpoint_every`` seconds, at the stop
    and at a Ctrl-C; the outputs at the end."""
    settings, renderer, monitor, records = start.settings, start.renderer, start.monitor, start.records
    ckpt = out / CHECKPOINT
    if records and records[-1]["stop"] and not start.changes:  # finished: its outputs again
        result = _finish(settings, renderer, records, out, *_image_map(monitor, renderer, records))
        result.outputs.append(str(ckpt))
        return result
    written = resumed  # whether ckpt is this render's, for an interrupt's resume hint
    last_write = -math.inf if replacing else time.monotonic()
    last_pictures, picture_cost = -math.inf, 0.0
    try:
        with _interrupt_between_passes() as interrupted:
            for record, decision in passes(renderer, monitor, settings, next_budget=start.next_budget,
                                           elapsed=records[-1]["elapsed"] if records else 0.0):
                records.append(record)
                if progress is not None:
                    progress(record)
                if decision.stop:
                    break
                if interrupted.is_set() or time.monotonic() - last_write >= settings.checkpoint_every:
                    write_checkpoint(ckpt, start, decision.next_budget)
                    written, last_write = True, time.monotonic()
                    # the image so far, for a viewer that reloads it
                    if not interrupted.is_set() and last_write - last_pictures >= PICTURE_SPACING * picture_cost:
                        _pictures(settings, renderer, out, renderer.image(), renderer.count,
                                  _image_map(monitor, renderer, records)[0])
                        last_pictures, picture_cost = last_write, time.monotonic() - last_write
                if interrupted.is_set():
                    _finish(settings, renderer, records, out, *_image_map(monitor, renderer, records))
                    raise Interrupted(ckpt)
        # The stop's checkpoint is written while the outputs are: its zip writes and fsync leave the GIL.
        with ThreadPoolExecutor(1) as pool:
            saved = pool.submit(write_checkpoint, ckpt, start, None)
            try:
                result = _finish(settings, renderer, records, out, *_image_map(monitor, renderer, records))
            finally:
                saved.result()  # waited for even on a Ctrl-C: the file is whole either way
                written = True
        result.outputs.append(str(ckpt))
        return result
    except Interrupted:
        raise
    except KeyboardInterrupt:  # a second Ctrl-C, or one the caller's handler let through mid-pass
        raise Interrupted(ckpt if written else None) from None


def _image_map(monitor, renderer, records) -> tuple[np.ndarray | None, float | None]:
    """The distance map of the image so far (:meth:`ConvergenceMonitor.distance_map`, the last update's
    multiplier) and its spp: the allocation's last map may be several passes older than the image."""
    half = (renderer.sum_even, renderer.count_even, renderer.sum_odd, renderer.count_odd)
    scale = records[-1].get("scale") if records else None
    m = monitor.distance_map(renderer.sum, renderer.count, half=half, scale=scale)
    return m, None if m is None else float(renderer.count.mean())


def write_checkpoint(path, start: RenderStart, next_budget) -> Path:
    """Write what a resume needs of the render ``start`` (its records and monitor as they are now) to ``path``."""
    from .render import save_checkpoint

    extra = {"settings": asdict(start.settings), "sources": start.sources, "monitor": start.monitor.state(),
             "records": start.records, "next_budget": next_budget}
    return save_checkpoint(path, start.renderer, extra)


@contextlib.contextmanager
def _locked(out: Path):
    """Hold an exclusive lock on ``out`` (``out/.lock``): a second render into it is refused at once."""
    import fcntl

    out.mkdir(parents=True, exist_ok=True)
    fd = os.open(out / LOCK, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise OutputBusy(f"another render is writing into {out} (it holds {out / LOCK}); wait for it to end, "
                             "or choose another --out") from None
        yield
    finally:
        os.close(fd)  # the lock goes with it; the file stays (removing it would race a second render)


@contextlib.contextmanager
def _interrupt_between_passes():
    """Hold a first SIGINT until the pass in flight ends (the caller checkpoints); a second one raises at once.

    A KeyboardInterrupt raised inside Dr.Jit (a traced loop, a kernel launch) can
    leave its state half-built; deferring it to a pass boundary keeps every
    interrupt on a clean, resumable state. Off the main thread, or when the caller
    has its own SIGINT handler, nothing is changed.
    """
    flag = threading.Event()
    if threading.current_thread() is not threading.main_thread() or signal.getsignal(signal.SIGINT) is not signal.default_int_handler:
        yield flag
        return

    def held(signum, frame):
        if flag.is_set():
            signal.signal(signal.SIGINT, signal.default_int_handler)
            raise KeyboardInterrupt
        flag.set()

    signal.signal(signal.SIGINT, held)
    try:
        yield flag
    finally:
        signal.signal(signal.SIGINT, signal.default_int_handler)


def passes(renderer, monitor, settings: RenderSettings, *, next_budget=None, elapsed: float = 0.0):
    """Render pass after pass, forever; yield ``(record, decision)`` after each.

    The one place where a pass is rendered, measured and decided. The caller
    stops when it likes (:func:`render_until_converged` at the monitor's stop; the stopping
    study later, to find the oracle spp). Each pass's mean budget is
    :func:`~monitor.allocation.pass_mean` of ``settings.pass_spp`` (passes of 1, 2, 4 ...
    spp at first, larger while the update's estimate is far above its threshold); the monitor
    spreads it over the pixels, or it goes to every pixel when the monitor gives no budget.
    """
    t_start = time.perf_counter() - elapsed

    def planned(spp, ratio=None):
        return pass_mean(spp, settings.pass_spp, settings.max_spp, ratio=ratio)

    while True:
        # a budget from the update before, or (the first pass, a baseline's stop) the schedule's mean
        rec = renderer.render_pass(planned(float(renderer.count.mean())) if next_budget is None else next_budget)
        half = (renderer.sum_even, renderer.count_even, renderer.sum_odd, renderer.count_odd)
        total = renderer.sum, renderer.count  # the renderer's accumulation, not the monitor's work
        t0 = time.perf_counter()
        # The renderer's sum and count are new arrays each call: the monitor may keep them.
        decision = monitor.update(*total, half=half, elapsed=time.perf_counter() - t_start, next_spp=planned,
                                  copy=False)
        record = {**decision.to_dict(), "render_seconds": rec.seconds, "monitor_seconds": time.perf_counter() - t0,
                  "samples": int(rec.samples), "elapsed": time.perf_counter() - t_start}
        next_budget = decision.next_budget
        yield record, decision


def _pictures(settings, renderer, out: Path, image, count, monitor_map) -> tuple[list[Path], np.ndarray]:
    """``render.png`` (the viewing's picture, as the metric sees it), ``spp.png`` and ``distance.png``
    (``monitor_map``) of the image so far; returns their paths and the picture."""
    from .display import colour_mapped, false_grey, tonemap, write_png

    shown = tonemap(image, exposure=settings.viewing_of(renderer).exposure)
    paths = [write_png(out / "render.png", shown),
             write_png(out / "spp.png", colour_mapped(count.astype(np.float32), cmap="viridis"))]
    if monitor_map is not None:
        paths.append(write_png(out / "distance.png", false_grey(np.asarray(monitor_map, dtype=np.float32))))
    return paths, shown


def _finish(settings, renderer, records, out: Path, monitor_map, map_spp=None) -> RenderResult:
    from .display import plot_convergence, plot_summary
    from .io import write_exr, write_text

    image = renderer.image().astype(np.float32)
    count = renderer.count
    viewing = settings.viewing_of(renderer)
    attrs = renderer.exr_attributes(viewing=viewing)
    spp = [r["spp"] for r in records if r.get("distance") is not None]
    dist = [r["distance"] for r in records if r.get("distance") is not None]
    err = [r["stderr"] for r in records if r.get("distance") is not None]
    title, stopped = f"policy {settings.policy}, {settings.allocation} sampling, {viewing}", ""
    if records:  # both figures say where the render stopped, and why
        last = records[-1]
        stopped = f"{last['reason']} at {last['spp']:.4g} spp"
        if last.get("distance") is not None:
            stopped += f", distance {last['distance']:.2f} \u00b1 {last['stderr']:.2f}"
    thresholds = (settings.threshold, options.ACCEPTABLE)
    # The EXR's and the PNGs' encoders leave the GIL: they are written while the plot is drawn.
    import matplotlib  # noqa: F401  (both threads use it: imported by one, not half-made for the other)

    with ThreadPoolExecutor(1) as pool:
        exr = pool.submit(write_exr, out / "render.exr", {"RGB": image, "shape_id": renderer.ids.astype(np.uint32),
                                                          "spp": count.astype(np.float32)}, attributes=attrs)
        pictures = pool.submit(_pictures, settings, renderer, out, image, count, monitor_map)
        convergence = [plot_convergence(spp, dist, out / "convergence.png", stderr=err, thresholds=thresholds,
                                        title=f"{title}\n{stopped}".strip())] if dist else []
        paths, shown = pictures.result()
        outputs = [exr.result(), *paths, *convergence]
    panels = [(f"render, {float(count.mean()):.4g} spp", shown, "image")]
    if monitor_map is not None:
        made = "" if map_spp is None else f", {map_spp:.4g} spp"
        panels.append((f"distance map{made}", monitor_map, "distance"))
    panels.append(("samples per pixel", count, "count"))
    outputs.append(plot_summary(out / "summary.png", panels, thresholds=thresholds,
                                title=f"{title}: {stopped}" if stopped else title))
    log = {"settings": asdict(settings), "records": records}
    outputs.append(write_text(out / "log.json", json.dumps(log, indent=1) + "\n"))
    return RenderResult(settings, records, image, count, [str(p) for p in outputs], monitor_map)
