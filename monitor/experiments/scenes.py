"""The scene-suite study: the monitor's stop and allocation where error is uneven, against a user's choices.

For every scene of the suite (``scenes/*.xml``, listed in :data:`SUITE`), method
and seed, :func:`run_one` renders with :func:`monitor.loop.passes` (the loop
``monitor render`` uses) and measures after every pass the *true* global
distance to a high-spp reference (as :mod:`monitor.experiments.stopping`: n =
2000, centres fixed per pass index, the viewing of the grid, display by default),
with the reference's own noise taken out in quadrature (:func:`~.stopping.runs.reference_noise`,
:func:`~.stopping.runs.judged`): a reference of rare bright paths is far from the truth itself, and
a distance to it reads the image's error and its own together.
The methods:

- ``monitor-adaptive``, ``monitor-uniform``: the monitor (policy previous, its default
  calibration) with adaptive or uniform allocation; the adaptive run keeps
  allocating from the monitor's last map after it stops;
- ``cycles``: Cycles-style adaptive sampling (:class:`monitor.baselines.CyclesAdaptive`) at the
  noise threshold of the grid (Cycles' default 0.01); after each stop the run goes on
  at half the threshold (a *ladder*: every pixel unconverged again), so that its samples to
  the oracle are Cycles-style throughout;
- ``cycles-sweep``: one Cycles-style render (to its end: every pixel converged, or max samples)
  at each threshold of :data:`CYCLES_SWEEP`; with the ``cycles`` run's stop they give the
  threshold the scene would have needed (log-log where the true distance at the render's end
  crosses the stopping threshold); only that end is read, so only there is the truth measured
  (and the sweep has no oracle);
- ``fixed``: uniform passes stopped at ``fixed_spp`` (what a user sets by hand), timed without any
  monitor, which also gives uniform sampling at *equal time* (the true distance at the wall time
  of the adaptive monitor's stop). Under the same seed those passes are the ``monitor-uniform``
  run's, image for image (uniform allocation: the monitor decides only when to stop), so the
  fixed rows are read off those runs (:func:`fixed_rows`: their pass at ``fixed_spp``, their
  render seconds alone), not rendered a second time.

A run goes on until its first stop and its oracle (the first pass whose true
distance is below the threshold) are both behind it, and ``tail`` times the later of the two
(``cycles-sweep``: its first stop; ``monitor-uniform``: ``fixed_spp`` too; a ``tail`` above 1
gives a replay of another stop rule the passes past the stop, as in the stopping study); or to
``max_spp`` (for Cycles-style runs, Cycles' max samples: every pixel's own count). At the first stop it records
spp, wall time (render plus the method's own work, not the study's truth), the
true distance of the full map (every pixel a centre) against the reference, FLIP-LDR
(:func:`monitor.experiments.judge.flip`) and whether the stop is false (converged
with a true distance not below the threshold). With the judge, every pass also records its
FLIP-LDR, so that :func:`summarise` can give the samples each method needs at *equal FLIP*
(the uniform trace's FLIP where its true distance crosses the threshold). Runs are rows of ``runs.jsonl``
(:func:`monitor.experiments.sweep.sweep`: local processes or Ray, resumable).

Pictures per scene: the true distance against spp of every run (:func:`plot_scene`) and, for
the first seed, each method's stopped image beside its true distance and spp maps
(:func:`plot_stops`, from the images those runs kept at their stop, in ``out/arrays``).

References are rendered once per scene (seed :data:`~.stopping.REFERENCE_SEED`, no run uses it; their
even and odd passes kept as two halves, which give the reference's noise) and cached in :func:`reference_cache` (every study shares them) under the scene file's SHA-256, the
Mitsuba variant, the resolution and the spp.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from monitor import options
from monitor.jsonsafe import number

from .stopping.runs import comparison_view, judged, reference_noise
from .sweep import ROWS, sweep
from .tables import csv_text, fmt, markdown_table

__all__ = ["METHODS", "SCENES_DIR", "STUDY_VERSION", "SUITE", "Grid", "cycles_needed", "describe",
           "fixed_rows", "kept_picture", "reference_cache", "reference_images", "run", "run_one", "summarise"]

#: The repository's scene folder.
SCENES_DIR = Path(__file__).resolve().parents[2] / "scenes"
#: The suite: each scene file ``scenes/<name>.xml`` is chosen for one way a stop rule can fail (scenes/README.md).
SUITE = ("caustics", "textures", "dark-corners", "sky", "indirect", "glossy")
#: The stop rules compared.
METHODS = ("monitor-adaptive", "monitor-uniform", "cycles", "cycles-sweep", "fixed")
#: The methods whose truth is measured after every pass (the sweep's only at its end, the one pass read).
TRACED = tuple(m for m in METHODS if m != "cycles-sweep")
#: The methods read off another's runs rather than rendered: ``fixed`` off ``monitor-uniform`` (:func:`fixed_rows`).
DERIVED = {"fixed": "monitor-uniform"}
#: Noise thresholds of the ``cycles-sweep`` runs, above Cycles' default: where the scene's needed one lies.
CYCLES_SWEEP = (0.16, 0.08, 0.04, 0.02)
#: Part of every spec: raised when a run's results change meaning (10: passes grow while the
#: estimate is far above the threshold; 11: a stop is confirmed after a half pass; 12: the fitted
#: exponent's standard error is in the stop rule's margin).
STUDY_VERSION = 12
#: Lowest rung of the Cycles ladder: below it the run gives up on the threshold.
LADDER_FLOOR = 1e-4


@dataclass(frozen=True)
class Grid:
    """The study's runs: scenes x methods x seeds, at one resolution and pass size."""

    scenes: tuple = SUITE
    methods: tuple = METHODS
    seeds: tuple = (0, 1, 2)
    resolution: int = options.RESOLUTION
    pass_spp: int = options.PASS_SPP
    threshold: float = options.THRESHOLD
    max_spp: int = 512
    reference_spp: int = 4096
    fixed_spp: int = 64
    cycles_threshold: float = 0.01
    viewing: str = options.VIEWINGS[0]
    judge: bool = True  #: FLIP after every pass (needs flip-evaluator)
    tail: float = 1.0  #: traced runs go on to this many times the later of their stop and oracle spp

    def __post_init__(self):
        bad = [m for m in self.methods if m not in METHODS]
        if not self.methods or bad:
            raise ValueError(f"methods must be one or more of {', '.join(METHODS)}, got {list(self.methods)}")
        for m, source in DERIVED.items():
            if m in self.methods and source not in self.methods:
                raise ValueError(f"the {m} method is read off the {source} runs (the same images); "
                                 f"add {source} to --methods")
        for name in ("methods", "scenes", "seeds"):  # a value given twice is one run, not two counted alike
            object.__setattr__(self, name, tuple(dict.fromkeys(getattr(self, name))))
        for s in self.scenes:
            scene_path(s)  # a missing scene fails here, before any rendering
        if self.reference_spp <= self.max_spp:
            raise ValueError(f"reference_spp ({self.reference_spp}) must exceed max_spp ({self.max_spp}); "
                             "raise --reference-spp or lower --max-spp")
        if "fixed" in self.methods and not 0 < self.fixed_spp <= self.max_spp:
            raise ValueError(f"fixed_spp ({self.fixed_spp}) must lie in (0, max_spp = {self.max_spp}]; "
                             "lower --fixed-spp or raise --max-spp")
        if not 8 <= self.resolution:
            raise ValueError(f"resolution must be at least 8 pixels, got {self.resolution}")
        if not (isinstance(self.tail, (int, float)) and math.isfinite(self.tail) and self.tail >= 1):
            raise ValueError(f"tail must be a factor of at least 1 on the spp, got {self.tail!r}")
        object.__setattr__(self, "tail", float(self.tail))
        if not (self.threshold > 0 and self.cycles_threshold > 0):
            raise ValueError("thresholds must be positive numbers; give --threshold T and --cycles-threshold T > 0")

    def specs(self, shas: dict, noise: dict) -> list[dict]:
        """One JSON-able spec per run (``shas``, ``noise``: each scene's reference digest and
        :func:`reference_noise`); its hash is the run's id."""
        base = {k: v for k, v in dataclasses.asdict(self).items() if k not in ("scenes", "methods", "seeds")}
        out = []
        for seed in self.seeds:  # a seed at a time
            for s in self.scenes:
                for m in (m for m in self.methods if m not in DERIVED):
                    spec = {"study": "scenes", "version": STUDY_VERSION, **base, "scene": s, "method": m,
                            "seed": seed, "reference_sha256": shas[s], "reference_noise": noise[s],
                            "true_n": options.GLOBAL_N,
                            "picture": seed == self.seeds[0] and m in PICTURED}
                    thresholds = CYCLES_SWEEP if m == "cycles-sweep" else (self.cycles_threshold,)
                    out += [{**spec, "cycles_threshold": t} for t in thresholds]
        return out

    def command(self, out_dir) -> str:
        """The ``monitor experiment scenes`` line that runs this grid."""
        import shlex

        words = ["monitor", "experiment", "scenes", "--out", str(out_dir), "--scenes", *self.scenes,
                 "--methods", *self.methods, "--seeds", *map(str, self.seeds),
                 "--resolution", str(self.resolution), "--pass-spp", str(self.pass_spp),
                 "--threshold", f"{self.threshold:g}", "--max-spp", str(self.max_spp),
                 "--reference-spp", str(self.reference_spp), "--fixed-spp", str(self.fixed_spp),
                 "--cycles-threshold", f"{self.cycles_threshold:g}", "--viewing", self.viewing,
                 "--tail", f"{self.tail:g}", *(() if self.judge else ("--no-judge",))]
        return " ".join(shlex.quote(w) for w in words)


def scene_path(name: str) -> Path:
    """``scenes/<name>.xml``, or ``name`` itself when it is a scene file."""
    path = Path(name) if str(name).endswith(".xml") else SCENES_DIR / f"{name}.xml"
    if not path.is_file():
        if Path(name).is_file():
            raise ValueError(f"{name} is not a scene file: give a Mitsuba scene ending in .xml, or a name in scenes/")
        names = sorted(f.stem for f in SCENES_DIR.glob("*.xml"))
        raise ValueError(f"no scene {name!r}: expected {path}; choose from {', '.join(names)} (the suite: "
                         f"{', '.join(SUITE)}) or give a scene file")
    return path


# --------------------------------------------------------------------------- references


def reference_cache() -> Path:
    """The folder of cached references: ``$XDG_CACHE_HOME/monitor/references`` (``~/.cache`` without it)."""
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "monitor" / "references"


def reference_images(folder, grid: Grid, *, progress=None) -> dict:
    """``{scene: (ExrImage, path)}``: each scene's reference, rendered once and cached in ``folder``.

    A file's name holds the scene file's SHA-256, the Mitsuba variant, the resolution and the
    spp, so an edited scene or another setting renders a new one; a cached file without the
    halves of :func:`~.stopping.runs.render_reference` (made before they were kept) is rendered again.
    """
    from monitor.backend import variant
    from monitor.io import ImageError, read_exr
    from monitor.render.scene import scene_digest

    from .stopping.runs import render_reference

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    out = {}
    for i, name in enumerate(grid.scenes):
        path = scene_path(name)
        cached = folder / (f"{path.stem}-{scene_digest(path)[:16]}-{variant()}-{grid.resolution}px-"
                           f"{grid.reference_spp}spp.exr")
        try:
            ref = read_exr(cached) if cached.exists() else None
        except ImageError:  # a cache file cut short (a kill while it was copied): it is rendered again
            ref = None
        if ref is None or "monitor.odd_spp" not in ref.attributes:
            ref = render_reference(cached, path, grid.resolution, grid.reference_spp)
        out[name] = (ref, cached)
        if progress is not None:
            progress(i + 1, len(grid.scenes), {"reference": name})
    return out


# --------------------------------------------------------------------------- one run


def _stopper(spec, renderer, settings):
    """The method's stop rule in the monitor's place (None: the monitor ``build`` made)."""
    from monitor.baselines import CyclesAdaptive

    if spec["method"] in ("cycles", "cycles-sweep"):
        return CyclesAdaptive(renderer.shape, threshold=spec["cycles_threshold"], pass_spp=spec["pass_spp"],
                              max_spp=spec["max_spp"], exposure=settings.viewing_of(renderer).exposure)
    return None


def _baseline_passes(renderer, stopper, settings):
    """:func:`monitor.loop.passes` with a baseline; a Cycles stop goes on at half the threshold (the ladder)."""
    from monitor.baselines import CyclesAdaptive
    from monitor.loop import passes

    while True:  # every Cycles pass is of pass_spp: the first (and after a reset) here, the rest its own budget
        for record, decision in passes(renderer, stopper, settings, next_budget=stopper.pass_spp):
            yield record, decision
            if decision.stop and isinstance(stopper, CyclesAdaptive) and decision.reason == "converged":
                stopper.reset(stopper.threshold / 2)
                break
        else:  # pragma: no cover - passes never ends
            return
        if stopper.threshold < LADDER_FLOOR:
            return


def _start(spec: dict):
    """``(settings, renderer, monitor, stopper, loop, view)`` of one run before its first pass."""
    from monitor.loop import RenderSettings, build, passes

    method = spec["method"]
    settings = RenderSettings(scene=str(scene_path(spec["scene"])), resolution=spec["resolution"],
                              policy="previous", threshold=spec["threshold"], pass_spp=spec["pass_spp"],
                              max_spp=float(spec["max_spp"]),
                              allocation="adaptive" if method == "monitor-adaptive" else "uniform",
                              seed=spec["seed"], viewing=spec["viewing"])
    renderer, monitor, _ = build(settings)
    view = comparison_view(settings, renderer)
    stopper = _stopper(spec, renderer, settings)
    loop = passes(renderer, monitor, settings) if stopper is None else _baseline_passes(renderer, stopper, settings)
    return settings, renderer, monitor, stopper, loop, view


def run_one(spec: dict, references: dict) -> dict:
    """Carry out one run (a :func:`~monitor.experiments.sweep.sweep` task); see the module docstring."""
    from monitor.distance import Comparison

    from .stopping.runs import true_seed

    t_start = time.perf_counter()
    reference = np.asarray(references[spec["scene"]], dtype=np.float32)
    method = spec["method"]
    settings, renderer, monitor, stopper, loop, view = _start(spec)
    viewing = view["viewing"]
    threshold, max_spp = float(spec["threshold"]), float(spec["max_spp"])
    trace, ladder, stop, oracle, wall, render_wall = [], [], None, None, 0.0, 0.0
    truth_seconds = 0.0
    if spec["judge"]:
        from .judge import flip as flip_score
    picture, traced = {}, method in TRACED
    # The fixed-spp baseline is this run's pass at fixed_spp (fixed_rows); other runs have none to find.
    keeps_fixed, fixed = method == DERIVED["fixed"], None
    for record, decision in loop:
        wall += record["render_seconds"] + record["monitor_seconds"]
        render_wall += record["render_seconds"]
        t0 = time.perf_counter()
        k, spp = len(trace), record["spp"]
        ends = spp >= max_spp or (method.startswith("cycles") and record["reason"] == "max_spp")
        g = flip = None
        at_fixed = keeps_fixed and fixed is None and spp >= spec["fixed_spp"]
        if traced or decision.stop or ends:
            image = renderer.image()
            truth = Comparison(reference, image, **view)
            g = judged(truth.global_distance(n=spec["true_n"], seed=true_seed(k), sampling="uniform").mean,
                       spec["reference_noise"])
            flip = None if not spec["judge"] else flip_score(
                reference, image, mode="LDR", ppd=renderer.width / renderer.fov_x, exposure=viewing.exposure).mean
        trace.append({"pass_index": k, "spp": spp, "samples": record["samples"], "wall": wall,
                      "render_wall": render_wall,
                      "stop": record["stop"], "reason": record["reason"], "distance": record.get("distance"),
                      "stderr": record.get("stderr"), "scale": record.get("scale"),
                      "rate_exponent": record.get("rate_exponent"),
                      "true_distance": number(g), "flip": number(flip), "threshold": record.get("threshold")})
        if decision.stop and method.startswith("cycles"):
            ladder.append({"threshold": record["threshold"], "spp": spp, "true_distance": number(g),
                           "reason": record["reason"]})
        first_stop = stop is None and decision.stop
        full = truth.full_map() if first_stop or at_fixed else None
        if first_stop:
            stop = _stopped(trace[-1], record["reason"], full, wall, spec["reference_noise"])
            if spec.get("picture"):
                picture.update(_picture(image, renderer, full, viewing.exposure))
        if at_fixed:  # what a render stopped here by hand has, its wall the render's alone
            fixed = _stopped(trace[-1], "max_spp", full, render_wall, spec["reference_noise"])
            if spec.get("picture"):
                picture.update(_picture(image, renderer, full, viewing.exposure, prefix="fixed_"))
        if oracle is None and traced and g < threshold:
            oracle = {"oracle_pass": k, "oracle_spp": spp, "oracle_wall": wall}
        truth_seconds += time.perf_counter() - t0
        done = (stop is not None and oracle is not None and (fixed is not None or not keeps_fixed)
                and spp >= spec["tail"] * max(stop["stop_spp"], oracle["oracle_spp"]))
        # Cycles' max samples ends its render (each pixel's own count); the others go on to their oracle.
        if ends or done or (not traced and stop is not None):  # the sweep's render ends at its first stop
            break
    if spec.get("picture") and "image" not in picture:  # no stop: the picture of its last pass
        picture.update(_picture(image, renderer, truth.full_map(), viewing.exposure))
    oracle = oracle or {"oracle_pass": None, "oracle_spp": None, "oracle_wall": None}
    stop = stop or {"stop_pass": None, "stop_spp": None, "stop_wall": None, "stop_reason": "trace ended",
                    "stop_true": None, "stop_true_global": None, "stop_p95": None, "stop_flip": None}
    converged = stop["stop_reason"] == "converged"
    # The fields the stopping study's replay (stopping.summary.calibrate) groups and replays by.
    rule = {} if stopper is not None else {"policy": "previous", "lag": "half", "scale": monitor.scale,
                                           "patience": settings.patience, "confidence": monitor.confidence,
                                           "allocation": settings.allocation}
    return {
        **spec, **rule, **stop, **oracle, "converged": converged,
        "false_stop": bool(converged and not (stop["stop_true"] is not None and stop["stop_true"] < threshold)),
        "stop_over_oracle": _ratio(stop["stop_spp"], oracle["oracle_spp"]),
        "oracle_interpolated": _crossing(trace, threshold) if traced else None,

        "ladder": ladder, "final_spp": trace[-1]["spp"], "passes": len(trace),
        "seconds": {"method": wall, "truth": truth_seconds, "total": time.perf_counter() - t_start},
        "trace": trace, **({"fixed": fixed} if keeps_fixed else {}),
        **({"arrays": picture} if picture else {}),
    }


def _stopped(at: dict, reason: str, full, wall: float, noise: float) -> dict:
    """The fields of a stop at trace entry ``at``: where, why, and its truth (``full``: the full map
    against the reference, ``noise`` the reference's own, taken out of its mean; ``stop_p95``, the
    map's 95th percentile, keeps it)."""
    return {"stop_pass": at["pass_index"], "stop_spp": at["spp"], "stop_wall": wall, "stop_reason": reason,
            "stop_true": number(judged(full.mean, noise)), "stop_true_global": at["true_distance"],
            "stop_p95": number(full.percentiles["p95"]), "stop_flip": at["flip"]}


def _picture(image, renderer, full, exposure: float, prefix: str = "") -> dict:
    """What :func:`plot_stops` shows of a run: its image, samples per pixel and true distance map, now."""
    return {f"{prefix}{k}": v for k, v in {
        "image": np.asarray(image, dtype=np.float32), "count": np.asarray(renderer.count, dtype=np.float32),
        "distance": np.asarray(full.map, dtype=np.float32), "exposure": np.float64(exposure)}.items()}


def fixed_rows(rows) -> list[dict]:
    """``rows`` with, after each ``monitor-uniform`` run, the ``fixed`` row read off it.

    Same scene, seed and uniform passes: a render stopped by hand at ``fixed_spp`` makes that
    run's images pass for pass, so its row is the run's pass at ``fixed_spp`` (recorded under
    ``"fixed"``) and its trace, timed by the render seconds alone (no monitor to pay for). Its
    pictures are the run's arrays prefixed ``fixed_`` (:func:`kept_picture`).
    """
    out = []
    for r in rows:
        out.append(r)
        f = r.get("fixed")
        if f is None:  # another method, or fixed_spp beyond the run's end
            continue
        trace = [{**t, "wall": t["render_wall"]} for t in r["trace"]]
        oracle_pass = r["oracle_pass"]
        spec = {k: v for k, v in r.items() if k not in _RUN_ONLY}  # the rest is the fixed row's own, below
        out.append({
            **spec, "method": "fixed", "run_id": f"{r['run_id']}.fixed", "derived_from": r["run_id"], **f,
            "oracle_wall": None if oracle_pass is None else trace[oracle_pass]["wall"],
            "converged": False, "false_stop": False,
            "stop_over_oracle": _ratio(f["stop_spp"], r["oracle_spp"]),
            "ladder": [], "seconds": {"method": trace[-1]["wall"]}, "trace": trace})
    return out


#: A uniform monitor run's fields its fixed row has no counterpart of: its fixed record and its rule (``run_one``).
_RUN_ONLY = ("fixed", "policy", "lag", "scale", "patience", "confidence", "allocation")


def kept_picture(out_dir, row) -> dict | None:
    """The picture run ``row`` kept (:func:`_picture`), or None; a fixed row's is its source run's, prefixed."""
    from .sweep import read_arrays

    source = row.get("derived_from")
    kept = read_arrays(out_dir, source or row["run_id"])
    if kept is None:
        return None
    prefix = "fixed_" if source else ""
    picture = {k[len(prefix):]: v for k, v in kept.items() if k.startswith(prefix)}
    return picture if "image" in picture else None


def _crossing(trace, threshold, key: str = "true_distance") -> float | None:
    """spp where ``key`` (the true distance, or ``flip``) first falls below ``threshold``, log-log between passes."""
    if threshold is None:
        return None
    for i, t in enumerate(trace):
        d = t.get(key)
        if d is not None and d < threshold:
            if i == 0:
                return float(t["spp"])
            return _loglog(trace[i - 1]["spp"], trace[i - 1].get(key), t["spp"], d, threshold)
    return None


def _loglog(x0, y0, x1, y1, y) -> float:
    """x where the log-log line through (x0, y0), (x1, y1) takes the value y (x1 when it is flat or rising)."""
    if not (x0 > 0 and x1 > 0 and y0 is not None and y0 > y1 > 0):
        return float(x1)
    w = (math.log(y0) - math.log(y)) / (math.log(y0) - math.log(y1))
    return float(math.exp(math.log(x0) + w * (math.log(x1) - math.log(x0))))


def cycles_needed(points, threshold) -> float | None:
    """The Cycles noise threshold whose render ends at true distance ``threshold``, log-log between runs.

    ``points``: ``(noise threshold, true distance at the render's end)`` of one scene and seed.
    The largest threshold when already below (the needed one is at least that); None when none is.
    """
    pts = sorted(((t, d) for t, d in points if d is not None), reverse=True)
    for i, (t, d) in enumerate(pts):
        if d < threshold:
            return float(t) if i == 0 else _loglog(pts[i - 1][0], pts[i - 1][1], t, d, threshold)
    return None


def describe(row: dict) -> str:
    """One progress line for a finished run (or a reference)."""
    if "reference" in row:
        return f"reference: {row['reference']}"
    if not row:
        return "resumed"
    stop = "no stop" if row["stop_spp"] is None else f"stop at {row['stop_spp']:.0f} spp ({row['stop_reason']}), " \
        f"true {fmt(row['stop_true'])}"
    oracle = "not reached" if row["oracle_spp"] is None else f"{row['oracle_spp']:.0f} spp"
    return f"{row['scene']} {row['method']} seed {row['seed']}: {stop}; oracle {oracle}; {row['seconds']['total']:.0f} s"


# --------------------------------------------------------------------------- summary


def _median(values):
    v = [x for x in values if x is not None]
    return float(np.median(v)) if v else None


def _value_at(row, x, at: str = "wall", key: str = "true_distance") -> float | None:
    """``key`` of ``row``'s trace where ``at`` (wall seconds, or spp) is ``x``, log interpolated between passes."""
    if row is None or x is None:
        return None
    t = [p for p in row["trace"] if p.get(key) is not None]
    if not t:
        return None
    for a, b in zip(t, t[1:]):
        if a[at] <= x <= b[at]:
            w = (x - a[at]) / max(b[at] - a[at], 1e-12)
            return float(math.exp((1 - w) * math.log(a[key]) + w * math.log(b[key])))
    return None if x > t[-1][at] else t[0][key]


def _flip_target(fixed_rows, level: float) -> float | None:
    """The scene's FLIP to reach: the fixed rows' (uniform) FLIP where their true distance crosses ``level``."""
    return _median([_value_at(r, _crossing(r["trace"], level), at="spp", key="flip") for r in fixed_rows])


def _equal_distance(cell, threshold) -> tuple[float | None, dict]:
    """The true distance the methods are compared at, and each one's median spp to reach it.

    The threshold; on a scene where no uniform (fixed) trace reaches it, the distance those
    traces reach at half their last spp, so that the allocations are still compared there.
    """
    def spp_at(level):
        return {m: _median([_crossing(r["trace"], level) for r in cell[m].values()]) for m in TRACED}

    spp = spp_at(threshold)
    if spp["fixed"] is not None or not cell["fixed"]:
        return threshold, spp
    level = _median([_value_at(r, r["final_spp"] / 2, at="spp") for r in cell["fixed"].values()])
    return (None, spp) if level is None else (level, spp_at(level))


def _flip_spp(rows, target) -> tuple[float | None, int]:
    """Median spp at which ``rows``' FLIP falls below ``target``, and how many traces end before it does.

    A trace that ends first counts at its last spp: the median is then a lower bound.
    """
    if target is None or not rows:
        return None, 0
    spp = [_crossing(r["trace"], target, key="flip") for r in rows]
    beyond = sum(s is None for s in spp)
    return _median([s if s is not None else float(r["final_spp"]) for s, r in zip(spp, rows)]), beyond


def summarise(rows, threshold: float = options.THRESHOLD) -> dict:
    """The study's tables from its rows alone (a report can be made again without rendering)."""
    rows = list(rows)
    by = {}
    for r in rows:
        by.setdefault((r["scene"], _label(r)), []).append(r)
    methods = [(r["scene"], _label(r)) for r in rows]
    methods_table = []
    for key in dict.fromkeys(methods):
        group = by[key]
        conv = [r for r in group if r["converged"]]
        false = sum(r["false_stop"] for r in group)
        methods_table.append({
            "scene": key[0], "method": key[1], "runs": len(group), "converged_stops": len(conv),
            "false_stops": false, "good_stop_rate": None if not conv else 1 - false / len(conv),
            "stop_spp_median": _median([r["stop_spp"] for r in group]),
            "stop_wall_median": _median([r["stop_wall"] for r in group]),
            "true_at_stop_median": _median([r["stop_true"] for r in group]),
            "true_at_stop_max": max((r["stop_true"] for r in group if r["stop_true"] is not None), default=None),
            "flip_at_stop_median": _median([r["stop_flip"] for r in group]),
            "oracle_spp_median": _median([r["oracle_interpolated"] for r in group]),
            "oracle_missing": sum(r["oracle_spp"] is None for r in group),
            "stop_over_oracle_median": _median([r["stop_over_oracle"] for r in group]),
        })
    scenes_table = []
    for scene in dict.fromkeys(r["scene"] for r in rows):
        cell = {m: {r["seed"]: r for r in by.get((scene, m), [])} for m in METHODS}
        level, oracle = _equal_distance(cell, threshold)
        uniform = oracle["fixed"] if oracle["fixed"] is not None else oracle["monitor-uniform"]
        equal_time = [_value_at(cell["fixed"].get(s), r["stop_wall"]) for s, r in cell["monitor-adaptive"].items()]
        target = None if level is None else _flip_target(list(cell["fixed"].values()), level)
        at_flip = {m: _flip_spp(list(cell[m].values()), target) for m in ("monitor-adaptive", "fixed", "cycles")}
        mon = [r for m in ("monitor-adaptive", "monitor-uniform") for r in cell[m].values()]
        points: dict = {}
        for r in rows:
            if r["scene"] == scene and r["method"] in ("cycles", "cycles-sweep"):
                points.setdefault(r["seed"], []).append((r["cycles_threshold"], r["stop_true"]))
        needed = [cycles_needed(p, threshold) for p in points.values()]
        conv = [r for r in mon if r["converged"]]
        scenes_table.append({
            "scene": scene, "reference_noise": _median([r.get("reference_noise") for r in rows if r["scene"] == scene]),
            "monitor_runs": len(mon),
            "monitor_false_stops": sum(r["false_stop"] for r in mon),
            "monitor_good_stop_rate": None if not conv else 1 - sum(r["false_stop"] for r in conv) / len(conv),
            "adaptive_stop_over_oracle": _median([r["stop_over_oracle"] for r in cell["monitor-adaptive"].values()]),
            "uniform_stop_over_oracle": _median([r["stop_over_oracle"] for r in cell["monitor-uniform"].values()]),
            "equal_distance": level,
            "adaptive_oracle_spp": oracle["monitor-adaptive"], "uniform_oracle_spp": uniform,
            "cycles_oracle_spp": oracle["cycles"],
            "adaptive_over_uniform": _ratio(oracle["monitor-adaptive"], uniform),
            "adaptive_over_cycles": _ratio(oracle["monitor-adaptive"], oracle["cycles"]),
            "flip_target": target,
            "adaptive_flip_spp": at_flip["monitor-adaptive"][0], "uniform_flip_spp": at_flip["fixed"][0],
            "cycles_flip_spp": at_flip["cycles"][0],
            "flip_beyond_trace": {m: n for m, (_, n) in at_flip.items() if n},
            "adaptive_over_uniform_at_equal_flip": _ratio(at_flip["monitor-adaptive"][0], at_flip["fixed"][0]),
            "adaptive_over_cycles_at_equal_flip": _ratio(at_flip["monitor-adaptive"][0], at_flip["cycles"][0]),
            "cycles_false_stops": sum(r["false_stop"] for r in cell["cycles"].values()),
            "cycles_true_at_stop": _median([r["stop_true"] for r in cell["cycles"].values()]),
            "cycles_needed_threshold": _median(needed),
            "fixed_true_at_stop": _median([r["stop_true"] for r in cell["fixed"].values()]),
            "uniform_true_at_equal_time": _median(equal_time),
            "adaptive_true_at_stop": _median([r["stop_true"] for r in cell["monitor-adaptive"].values()]),
        })
    return {"threshold": threshold, "methods": methods_table, "scenes": scenes_table, "replay": _replay_table(rows)}


def _replay_table(rows) -> list[dict]:
    """Per scene and allocation: the calibration factor each needs, and every scene at the one that suits all.

    The stopping study's replay of the recorded traces (:func:`~.stopping.summary.calibrate`): the
    smallest factor on the monitor's calibration whose replayed false-stop rate is within 5 %;
    the global factor is the largest of them (over the scenes where one exists), one setting for the suite.
    """
    from .stopping.summary import replay_group, calibrate

    mon = [r for r in rows if r.get("policy") == "previous"]
    table = []
    for allocation in dict.fromkeys(r["allocation"] for r in mon):
        per = {}
        for scene in dict.fromkeys(r["scene"] for r in mon):
            group = [r for r in mon if r["scene"] == scene and r["allocation"] == allocation]
            per[scene] = (group, calibrate(group)[0])
        factors = [c["factor"] for _, c in per.values() if c["factor"] is not None]
        overall = max(factors) if factors else None  # scenes no factor up to 4 saves show their rate at it
        for scene, (group, c) in per.items():
            at = replay_group(group, overall) if overall is not None else {}
            table.append({"scene": scene, "allocation": allocation, "runs": len(group), "factor": c["factor"],
                          "global_factor": overall, "global_scale": None if overall is None
                          else overall * group[0]["scale"],
                          "global_false_stop_rate": at.get("false_stop_rate"),
                          "global_stop_over_oracle_median": at.get("stop_over_oracle_median"),
                          "global_beyond_trace": at.get("beyond_trace")})
    return table


def _label(row) -> str:
    """A method's name in the tables; the sweep's runs by their threshold."""
    return row["method"] if row["method"] != "cycles-sweep" else f"cycles {row['cycles_threshold']:g}"


def _ratio(a, b):
    return None if a is None or b is None or b == 0 else a / b


# --------------------------------------------------------------------------- report


def scene_lines(summary) -> list[str]:
    """The Markdown table of the suite, one line per scene."""
    return markdown_table(
        ("scene", "reference noise", "monitor false stops (runs)", "spp at stop / oracle, adaptive (uniform)",
         "equal true distance: spp of adaptive, uniform, Cycles", "adaptive / uniform", "adaptive / Cycles",
         "Cycles 0.01: true at stop (false stops)", "Cycles threshold needed",
         "fixed: true at fixed spp", "uniform at equal time: true", "adaptive: true at stop"),
        [(s["scene"], s["reference_noise"], f"{s['monitor_false_stops']} ({s['monitor_runs']})",
          f"{fmt(s['adaptive_stop_over_oracle'])} ({fmt(s['uniform_stop_over_oracle'])})",
          f"{fmt(s['equal_distance'])}: {fmt(s['adaptive_oracle_spp'])}, {fmt(s['uniform_oracle_spp'])}, "
          f"{fmt(s['cycles_oracle_spp'])}",
          s["adaptive_over_uniform"], s["adaptive_over_cycles"],
          f"{fmt(s['cycles_true_at_stop'])} ({s['cycles_false_stops']})",
          fmt(s["cycles_needed_threshold"], 2), s["fixed_true_at_stop"], s["uniform_true_at_equal_time"],
          s["adaptive_true_at_stop"]) for s in summary["scenes"]])


def flip_lines(summary) -> list[str]:
    """The Markdown table of the samples each method needs at equal FLIP, one line per scene."""
    def spp(s, key, method):
        n = s["flip_beyond_trace"].get(method, 0)
        return fmt(s[key]) + (f" ({n} beyond)" if n else "")

    return markdown_table(
        ("scene", "FLIP-LDR target", "spp at it: adaptive", "uniform", "Cycles",
         "adaptive / uniform at equal FLIP", "adaptive / Cycles at equal FLIP"),
        [(s["scene"], fmt(s["flip_target"]), spp(s, "adaptive_flip_spp", "monitor-adaptive"),
          spp(s, "uniform_flip_spp", "fixed"), spp(s, "cycles_flip_spp", "cycles"),
          s["adaptive_over_uniform_at_equal_flip"], s["adaptive_over_cycles_at_equal_flip"])
         for s in summary["scenes"]])


def markdown(study) -> str:
    g, s = study.grid, study.summary
    lines = [
        "# Scene-suite study", "",
        f"Scenes {', '.join(g.scenes)} at {g.resolution} x {g.resolution} px; methods {', '.join(g.methods)}; "
        f"seeds {', '.join(map(str, g.seeds))}; passes of {g.pass_spp} spp; threshold {g.threshold:g} "
        f"Delta E_L; viewing {g.viewing}; fixed spp {g.fixed_spp}; Cycles noise threshold {g.cycles_threshold:g} "
        f"(and {', '.join(f'{t:g}' for t in CYCLES_SWEEP)} for the threshold needed); max {g.max_spp} spp; references {g.reference_spp} spp. "
        f"{len(study.rows)} runs.", "",
        "Command:", "", f"    {g.command(study.out_dir)}", "",
        "## Per scene", "",
        "True distance: the distance to the reference with the reference's own noise (its two halves' "
        "distance, halved: the reference noise column) taken out in quadrature. "
        "False stop: a converged stop whose true distance (full map against the reference) is not below "
        "the threshold. Oracle spp: where the true global distance first falls below the threshold "
        "(log-log interpolated; medians over seeds). Equal true distance: the threshold, or on a scene "
        "where no uniform trace reaches it, the true distance they reach at half their last spp (the "
        "column's first number); then the samples each method needs to reach it, likewise. "
        "Uniform: the fixed rows' trace (the monitor-uniform runs' passes, timed by their render "
        "seconds alone). Cycles threshold "
        "needed: the noise threshold whose render ends at the threshold's true distance (log-log between "
        f"the Cycles-style runs at {', '.join(f'{t:g}' for t in CYCLES_SWEEP)} and {g.cycles_threshold:g}; "
        f"{max(CYCLES_SWEEP):g} means at least that). Equal time: uniform sampling for the "
        "adaptive monitor's wall time at its stop.", "",
        *scene_lines(s), "",
        "## At equal FLIP", "",
        "The FLIP-LDR target of a scene: the fixed rows' FLIP (their uniform trace) where their true "
        "distance crosses the threshold, median over seeds; then the spp at which each method's FLIP "
        "first falls below it (log-log between passes; medians over seeds). A trace that ends first "
        "(n beyond) counts at its last spp, so such a median is a lower bound.", "",
        *(flip_lines(s) if g.judge else ["No FLIP: the study ran with --no-judge."]), "",
        "## Per scene and method", "",
        *markdown_table(
            ("scene", "method", "runs", "converged", "false stops", "spp at stop", "wall s at stop",
             "true at stop (max)", "FLIP-LDR at stop", "oracle spp", "stop / oracle"),
            [(m["scene"], m["method"], m["runs"], m["converged_stops"], m["false_stops"], m["stop_spp_median"],
              m["stop_wall_median"], f"{fmt(m['true_at_stop_median'])} ({fmt(m['true_at_stop_max'])})",
              m["flip_at_stop_median"], m["oracle_spp_median"], m["stop_over_oracle_median"])
             for m in s["methods"]]), "",
        "## One global setting (replayed)", "",
        "The stopping study's replay of the recorded traces: per scene, the smallest factor on the "
        "monitor's calibration (0.5 to 4) at which at most 5 % of the converged stops are false; the "
        "global factor is the largest over the scenes that have one (n/a: none up to 4 does), and each scene replayed at it (a stop beyond a "
        "trace's end, which lies past the oracle, counts as good; its spp is left out).", "",
        *markdown_table(("scene", "allocation", "runs", "factor needed", "global factor (scale)",
                         "false-stop rate at it", "spp at stop / oracle at it", "beyond the trace"),
                        [(r["scene"], r["allocation"], r["runs"], r["factor"],
                          f"{fmt(r['global_factor'])} ({fmt(r['global_scale'])})",
                          "n/a" if r["global_false_stop_rate"] is None else f"{r['global_false_stop_rate']:.0%}",
                          r["global_stop_over_oracle_median"], r["global_beyond_trace"]) for r in s["replay"]]), "",
        "Figures: true distance against spp per scene, every method, stops marked (distance-<scene>.png); "
        "the first seed's stopped images beside their true distance and spp maps (stops-<scene>.png).", "",
        f"Wall time {study.seconds:.0f} s.", "",
    ]
    return "\n".join(lines)


#: The methods :func:`plot_stops` shows, one row each.
PICTURED = TRACED


def plot_stops(rows, out_dir, path, threshold) -> str | None:
    """One seed's stopped images of one scene, a row per method: the image, its true distance map, its spp.

    ``rows``: that scene's runs of one seed; each pictured run (:data:`PICTURED`) kept its image at
    its first stop, or at its last pass where it has none, in ``out_dir/arrays`` (:func:`_picture`).
    None without a run to show.
    """
    from monitor.display import plot_summary, tonemap

    panels = []
    for method in PICTURED:
        row = next((r for r in rows if r["method"] == method), None)
        kept = None if row is None else kept_picture(out_dir, row)
        if kept is None:
            continue
        spp = float(kept["count"].mean())
        stopped = (f"{spp:.4g} spp" if method == "fixed" else f"{row['stop_reason']} at {spp:.4g} spp"
                   if row["stop_pass"] is not None else f"no stop, {spp:.4g} spp")
        panels += [(f"{method}: {stopped}", tonemap(kept["image"], exposure=float(kept["exposure"])), "image"),
                   # the map against the reference as it is: its own noise is in it (the tables take it out)
                   (f"distance to the reference, mean {float(np.nanmean(kept['distance'])):.2f}", kept["distance"],
                    "distance"),
                   ("samples per pixel", kept["count"], "count")]
    if not panels:
        return None
    return str(plot_summary(path, panels, thresholds=(threshold, options.ACCEPTABLE), columns=3,
                            title=f"{rows[0]['scene']}, seed {rows[0]['seed']}: the stopped images"))


def plot_scene(rows, path, threshold) -> str:
    """True distance against spp for every method and seed of one scene, the stops marked."""
    from monitor.display import new_figure, save_figure

    fig = new_figure(6.0, 4.2)
    ax = fig.add_subplot(1, 1, 1)
    sweep_ends = [r for r in rows if r["method"] == "cycles-sweep" and r["stop_spp"] is not None]
    if sweep_ends:  # renders that end at their stop: their ends only
        ax.scatter([r["stop_spp"] for r in sweep_ends], [r["stop_true_global"] for r in sweep_ends], marker="*",
                   color="k", s=30, label=f"Cycles-style at {', '.join(f'{t:g}' for t in CYCLES_SWEEP)} (ends)")
    for c, method in enumerate(TRACED):
        group = [r for r in rows if r["method"] == method]
        for i, r in enumerate(group):
            if method not in DERIVED:  # a derived row's trace is its source run's, drawn already
                t = [x for x in r["trace"] if x["true_distance"] is not None]
                ax.plot([x["spp"] for x in t], [x["true_distance"] for x in t], color=f"C{c}", lw=0.9, alpha=0.6,
                        label=method if i == 0 else None)
            if r["stop_spp"] is not None:
                label = f"{method} (stops on the {DERIVED[method]} traces)" if method in DERIVED and i == 0 else None
                ax.plot(r["stop_spp"], r["stop_true_global"] or np.nan, "x" if r["false_stop"] else "v",
                        color=f"C{c}", ms=7, label=label, ls="none")
    ax.axhline(threshold, color="0.3", ls="--", lw=1.0, label=f"threshold {threshold:g}")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("samples per pixel (mean)")
    ax.set_ylabel(r"true distance ($\Delta E_L$)")
    noise = rows[0].get("reference_noise")
    taken = "" if noise is None else f"; the reference's noise, {noise:.2f}, taken out"
    ax.set_title(f"{rows[0]['scene']}: stops marked (v; x: false stop){taken}", fontsize="small")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize="x-small")
    return str(save_figure(fig, Path(path)))


def write_reports(out: Path, study, text: str) -> list[str]:
    from monitor.io import write_text

    s = study.summary
    contents = {
        "report.md": text,
        "report.csv": csv_text(s["methods"], list(s["methods"][0]) if s["methods"] else ["scene"]),
        "scenes.csv": csv_text(s["scenes"], list(s["scenes"][0]) if s["scenes"] else ["scene"]),
        "report.json": json.dumps(study.to_dict(), indent=1, allow_nan=False) + "\n",
    }
    return [str(write_text(out / name, body)) for name, body in contents.items()]


def run(out_dir, grid: Grid | None = None, *, workers: int | None = None, ray: str | None = None,
        references=None, progress=None):
    """Run (or resume) the study in ``out_dir`` and write its report and figures.

    ``references``: the folder of cached references (default :func:`reference_cache`).
    """
    from monitor.loop import RenderSettings

    from .stopping import Study
    from .stopping.runs import digest

    t0 = time.perf_counter()
    grid = grid or Grid()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    refs = reference_images(reference_cache() if references is None else references, grid, progress=progress)
    shared = {name: ref.rgb for name, (ref, _) in refs.items()}
    noise = {name: reference_noise(ref, RenderSettings(scene=str(scene_path(name)), resolution=grid.resolution,
                                                       viewing=grid.viewing)) for name, (ref, _) in refs.items()}
    specs = grid.specs({name: digest(rgb) for name, rgb in shared.items()}, noise)
    rows = sweep(run_one, specs, out, shared=shared, workers=workers, ray=ray, progress=progress)
    if "fixed" in grid.methods:
        rows = fixed_rows(rows)
    # The stopping study's record of a study; its reference here is one EXR per scene.
    study = Study(out_dir=out, grid=grid, reference={n: str(p) for n, (_, p) in refs.items()}, rows=rows,
                  summary=summarise(rows, grid.threshold), seconds=time.perf_counter() - t0)
    files = [str(out / ROWS)]
    for scene in grid.scenes:
        files.append(plot_scene([r for r in rows if r["scene"] == scene], out / f"distance-{scene}.png",
                                grid.threshold))
        first = [r for r in rows if r["scene"] == scene and r["seed"] == grid.seeds[0]]
        files.append(plot_stops(first, out, out / f"stops-{scene}.png", grid.threshold))
    files = [f for f in files if f is not None]
    text = markdown(study)
    files += write_reports(out, dataclasses.replace(study, files=files), text)
    return dataclasses.replace(study, files=files, markdown=text)
