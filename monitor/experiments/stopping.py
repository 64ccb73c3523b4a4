"""The perceptual-stopping study: does the monitor stop when the image is done?

:func:`run` renders the bundled Cornell box over a grid of runs (policy x
threshold x pass size x adaptive or uniform allocation x seed, and ``lag`` for
the ``previous`` policy) with :func:`monitor.loop.passes`, the loop ``monitor
render`` uses, and after every pass also measures the *true* distance: the
global distance (n = 2000, centres drawn with a seed fixed per pass index, the
same for every run) of the current image to a high-spp reference rendered with
a seed no run uses. Each run goes on past the monitor's first stop, until the
true distance is below the threshold (the *oracle* spp), and then on to
``tail`` times the later of the stop and the oracle (so that a replay of the
stop rule under a more cautious calibration finds its stop in the trace), or to
``max_spp``; an adaptive run keeps allocating from the monitor's last map after
it stops, so its oracle spp measures adaptive sampling throughout. The runs are
carried out by :func:`monitor.experiments.sweep.sweep` (local processes or Ray,
resumable); each gives one row of ``runs.jsonl`` with its settings, the
per-pass trace and:

- at the monitor's first stop: spp, reason, the true global distance, the full
  map's mean and 95th percentile against the reference;
- the oracle spp, the final spp and the total samples traced.

The summary (``report.md``, ``report.csv``, ``report.json``) gives, per policy
and allocation: the *false-stop rate* (converged stops whose true distance is
not below the threshold, over converged stops), the median and IQR of spp at
stop over oracle spp, and the mean true distance at stop; adaptive against
uniform: the median oracle spp of each (the samples to reach the threshold, at
equal true distance: the threshold) and their ratio; and the calibration data
of issue 3 (``calibration.csv``): the raw distance each policy measures, its
calibrated estimate, the raw literal previous-pass (lag 1) distance and the true
distance against spp, averaged over seeds, with the ratios true / raw and
true / calibrated. A replay of the recorded traces gives the factor on the
calibration (``scale``) that would have kept the false-stop rate within 5 %:
the estimate and its standard error are both proportional to ``scale``, and
the allocation's weights are scale-free, so the stop under another scale
follows from the trace alone (:func:`replay_stop`). It is exact at factor 1
and close otherwise: the monitor's sequential sampling stops evaluating
centres once its decision is clear, so another scale would have drawn a few
more or fewer of the same centres.

Figures: ``traces.png`` (estimate and true distance against spp, threshold
drawn), ``stop_vs_oracle.png`` (spp at stop against oracle spp),
``adaptive_vs_uniform.png`` (true distance against spp) and ``calibration.png``
(raw, calibrated and true distance, and their ratios, against spp).

References
----------
Albin et al. 2002, Sections V-B (threshold 2.5) and V-D (global distance);
issue 4 item 2; issue 3 ("What it must show": the previous-pass distance against
the true distance, and the calibration).
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from statistics import NormalDist
from typing import Callable

import numpy as np

from ..options import ALLOCATIONS, DEFAULT_SCALE, POLICIES, SAMPLINGS
from ..validation import check_choice
from .sweep import ROWS, sweep

__all__ = ["ALLOCATIONS", "Grid", "REFERENCE_SEED", "Study", "TARGET", "calibrate", "describe",
           "interpolated_oracle", "replay_stop", "reference_image", "run", "run_one", "stop_lines", "summarise"]

#: Renderer seed of the reference image; no run may use it.
REFERENCE_SEED = 2**31 - 1
#: Pixels of the true global distance (Section V-D: about 2000).
TRUE_N = 2000
#: Tag of the per-pass seeds of the true distance's centres.
_TRUE_TAG = 0x74727565
#: Samples per reference pass, bounding the wavefront's memory at any resolution.
PASS_SAMPLES = 1 << 22
#: Fraction of converged stops whose true distance must be below the threshold (issue 3).
TARGET = 0.95
#: Calibration factors the replay tries, on top of the runs' own ``scale``.
REPLAY_FACTORS = tuple(np.round(np.arange(0.5, 4.0001, 0.05), 2))
#: 2: the monitor's centres drawn stratified by default (``sampling`` in the spec).
STUDY_VERSION = 2
#: The spp levels of the report's calibration table.
SPP_LEVELS = tuple(2**k for k in range(1, 16))

Progress = Callable[[int, int, dict], None]


# --------------------------------------------------------------------------- the grid


def _positive_ints(name, values):
    out = tuple(values)
    if not out or any(isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1 for v in out):
        raise ValueError(f"{name} must be one or more positive integers, got {list(out)}")
    return tuple(int(v) for v in out)


@dataclass(frozen=True)
class Grid:
    """The study's runs: every combination of the tuples, at one resolution.

    ``lags`` applies to the ``previous`` policy only (the others have none);
    ``scale`` is the monitor's calibration multiplier for every run; ``tail``
    how far past the later of stop and oracle a run goes on (a factor on spp, 1
    or more).
    """

    policies: tuple = POLICIES
    thresholds: tuple = (2.5,)
    pass_spp: tuple = (4,)
    allocations: tuple = ALLOCATIONS
    seeds: tuple = tuple(range(10))
    lags: tuple = ("half",)
    resolution: int = 128
    max_spp: int = 1024
    reference_spp: int = 4096
    patience: int = 2
    scale: float | None = None  #: None: the monitor's default for the policy
    n: int = 2000
    sampling: str = "stratified"  #: how the monitor draws its centres
    tail: float = 2.0

    def __post_init__(self):
        def set_(name, value):
            object.__setattr__(self, name, value)

        for name, allowed in (("policies", POLICIES), ("allocations", ALLOCATIONS)):
            values = tuple(getattr(self, name))
            bad = [v for v in values if v not in allowed]
            if not values or bad:
                raise ValueError(f"{name} must be one or more of {', '.join(allowed)}, got {list(values)}")
            set_(name, tuple(dict.fromkeys(values)))
        thresholds = tuple(float(t) for t in self.thresholds)
        if not thresholds or not all(math.isfinite(t) and t > 0 for t in thresholds):
            raise ValueError(f"thresholds must be one or more positive numbers, got {list(self.thresholds)}")
        set_("thresholds", tuple(dict.fromkeys(thresholds)))
        set_("pass_spp", tuple(dict.fromkeys(_positive_ints("pass_spp", self.pass_spp))))
        seeds = tuple(self.seeds)
        if not seeds or any(isinstance(s, bool) or not isinstance(s, (int, np.integer)) or s < 0 for s in seeds):
            raise ValueError(f"seeds must be one or more non-negative integers, got {list(seeds)}")
        if REFERENCE_SEED in seeds:
            raise ValueError(f"seed {REFERENCE_SEED} is the reference's; choose other seeds")
        set_("seeds", tuple(dict.fromkeys(int(s) for s in seeds)))
        lags = tuple(self.lags)
        if not lags or any(lag != "half" and (isinstance(lag, bool) or not isinstance(lag, (int, np.integer))
                                              or lag < 1) for lag in lags):
            raise ValueError(f"lags must be 'half' or positive numbers of passes, got {list(lags)}")
        set_("lags", tuple(dict.fromkeys(lag if lag == "half" else int(lag) for lag in lags)))
        for name in ("resolution", "max_spp", "reference_spp", "patience", "n"):
            set_(name, _positive_ints(name, (getattr(self, name),))[0])
        check_choice(self.sampling, SAMPLINGS, "sampling")
        if self.resolution < 8:
            raise ValueError(f"resolution must be at least 8 pixels, got {self.resolution}")
        if self.reference_spp <= self.max_spp:
            raise ValueError(
                f"reference_spp ({self.reference_spp}) must exceed max_spp ({self.max_spp}) so that the "
                "reference is the better estimate; raise --reference-spp or lower --max-spp"
            )
        if max(self.pass_spp) > self.max_spp:
            raise ValueError(f"pass_spp {max(self.pass_spp)} exceeds max_spp {self.max_spp}")
        if self.scale is not None:
            if not (isinstance(self.scale, (int, float)) and math.isfinite(self.scale) and self.scale > 0):
                raise ValueError(f"scale must be a positive number, got {self.scale!r}")
            set_("scale", float(self.scale))
        if not (isinstance(self.tail, (int, float)) and math.isfinite(self.tail) and self.tail >= 1):
            raise ValueError(f"tail must be a factor of at least 1 on the spp, got {self.tail!r}")
        set_("tail", float(self.tail))

    def command(self, out_dir, *, reference=None) -> str | None:
        """The ``monitor experiment stopping`` line that runs this grid (None if the seeds have gaps)."""
        import shlex

        first = self.seeds[0]
        if self.seeds != tuple(range(first, first + len(self.seeds))):
            return None
        words = ["monitor", "experiment", "stopping", "--out", str(out_dir), "--policies", *self.policies,
                 "--thresholds", *(f"{t:g}" for t in self.thresholds), "--pass-spp", *map(str, self.pass_spp),
                 "--allocations", *self.allocations, "--seeds", str(len(self.seeds)), "--first-seed", str(first),
                 "--lags", *map(str, self.lags), *(() if self.scale is None else ("--scale", f"{self.scale:g}")),
                 "--patience", str(self.patience),
                 "--samples", str(self.n), "--sampling", self.sampling,
                 "--resolution", str(self.resolution), "--max-spp", str(self.max_spp),
                 "--reference-spp", str(self.reference_spp), "--tail", f"{self.tail:g}"]
        if reference is not None:
            words += ["--reference", str(reference)]
        return " ".join(shlex.quote(w) for w in words)

    def scale_for(self, policy: str) -> float:
        """The calibration multiplier of ``policy``'s runs: ``scale``, or the monitor's default."""
        if self.scale is not None:
            return self.scale
        return 1.0 if policy == "reference" else DEFAULT_SCALE

    def specs(self, reference_sha256: str) -> list[dict]:
        """One JSON-able spec per run; its hash is the run's id."""
        out = []
        for threshold in self.thresholds:
            for pass_spp in self.pass_spp:
                for policy in self.policies:
                    for lag in (self.lags if policy == "previous" else (None,)):
                        for allocation in self.allocations:
                            for seed in self.seeds:
                                out.append({
                                    "study": "stopping", "version": STUDY_VERSION, "policy": policy,
                                    "allocation": allocation, "threshold": threshold, "pass_spp": pass_spp,
                                    "lag": lag, "seed": seed, "resolution": self.resolution,
                                    "max_spp": self.max_spp, "tail": self.tail, "patience": self.patience,
                                    "scale": self.scale_for(policy), "n": self.n, "sampling": self.sampling,
                                    "true_n": TRUE_N,
                                    "reference_spp": self.reference_spp, "reference_sha256": reference_sha256,
                                })
        return out


# --------------------------------------------------------------------------- the reference


def _digest(rgb: np.ndarray) -> str:
    import hashlib

    a = np.ascontiguousarray(rgb, dtype=np.float32)
    return hashlib.sha256(str(a.shape).encode() + a.tobytes()).hexdigest()


def reference_image(out_dir, grid: Grid, *, given=None, progress: Progress | None = None):
    """``(rgb (H, W, 3) float32, path)``: the given EXR, or ``out_dir/reference.exr`` (rendered if missing).

    The rendered reference has ``grid.reference_spp`` spp and seed
    :data:`REFERENCE_SEED`; a cached one of another size or spp is an error.
    """
    from monitor.io import read_exr

    shape = (grid.resolution, grid.resolution)
    if given is not None:
        ref = read_exr(given)
        if ref.shape != shape:
            raise ValueError(f"reference {given} is {ref.shape[1]}x{ref.shape[0]} but the study renders "
                             f"{grid.resolution}x{grid.resolution}; give --resolution {ref.shape[1]}")
        return ref.rgb, Path(given)
    path = Path(out_dir) / "reference.exr"
    if path.exists():
        ref = read_exr(path)
        seed = ref.attributes.get("monitor.reference_seed")
        if ref.shape != shape or ref.spp != grid.reference_spp or seed != str(REFERENCE_SEED):
            raise ValueError(
                f"{path} is {ref.shape[1]}x{ref.shape[0]} at {ref.spp} spp (seed {seed}), but this study "
                f"asks for {grid.resolution}x{grid.resolution} at {grid.reference_spp} spp (seed "
                f"{REFERENCE_SEED}); choose another --out or give --reference FILE"
            )
        return ref.rgb, path
    return _render_reference(path, grid, progress), path


def _render_reference(path: Path, grid: Grid, progress: Progress | None) -> np.ndarray:
    from monitor.io import write_exr
    from monitor.render import ProgressiveRenderer

    r = ProgressiveRenderer(None, seed=REFERENCE_SEED, resolution=grid.resolution)
    cap = max(1, PASS_SAMPLES // (r.width * r.height))
    done = 0
    while done < grid.reference_spp:
        step = min(cap, grid.reference_spp - done)
        r.render_pass(step)
        done += step
        if progress is not None:
            progress(done, grid.reference_spp, {"reference_spp": done})
    rgb = r.image()
    write_exr(path, {"RGB": rgb, "shape_id": r.ids.astype(np.uint32)}, attributes={
        "monitor.fov_x": float(r.fov_x), "monitor.white_luminance": float(r.white_luminance),
        "monitor.colour_space": "srgb-linear", "monitor.spp": int(grid.reference_spp),
        "monitor.shape_names": json.dumps(list(r.shape_names)), "monitor.reference_seed": str(REFERENCE_SEED),
    })
    return rgb


# --------------------------------------------------------------------------- one run


def _true_seed(pass_index: int) -> int:
    """Centres of the true distance after pass ``pass_index``: the same for every run."""
    return int(np.random.SeedSequence([_TRUE_TAG, int(pass_index)]).generate_state(1)[0])


def _settings(spec: dict, reference_path):
    from monitor.loop import RenderSettings

    extra = {} if spec["lag"] is None else {"lag": spec["lag"]}
    return RenderSettings(
        resolution=spec["resolution"], policy=spec["policy"],
        reference=None if reference_path is None else str(reference_path), threshold=spec["threshold"],
        patience=spec["patience"], pass_spp=spec["pass_spp"], min_spp=0.0, max_spp=float(spec["max_spp"]),
        adaptive=spec["allocation"] == "adaptive", seed=spec["seed"], n=spec["n"], sampling=spec["sampling"],
        scale=spec["scale"], **extra,
    )


def _build(spec: dict, reference: np.ndarray):
    """``(settings, renderer, monitor)``; the reference policy reads the reference from a temporary EXR."""
    from monitor.io import write_exr
    from monitor.loop import _build as build

    with tempfile.TemporaryDirectory(prefix="monitor-stopping-") as tmp:
        path = write_exr(Path(tmp) / "reference.exr", {"RGB": reference}) if spec["policy"] == "reference" else None
        settings = _settings(spec, path)
        renderer, monitor, _ = build(settings)
    return settings, renderer, monitor


def _passes(renderer, monitor, settings):
    """:func:`monitor.loop.passes`, except that an adaptive run keeps its allocation after a stop.

    At a stop the monitor gives no budget (``passes`` would go on uniformly);
    the budget then comes from the monitor's own allocator and its last map.
    """
    from monitor.loop import passes

    budget, elapsed = None, 0.0
    while True:
        for record, decision in passes(renderer, monitor, settings, next_budget=budget, elapsed=elapsed):
            yield record, decision
            if decision.next_budget is None and decision.map is not None and monitor.allocation is not None:
                step = int(np.random.SeedSequence([settings.seed, record["pass_index"], 2]).generate_state(1)[0])
                budget = monitor.allocation.budget(decision.map, float(settings.pass_spp), renderer.shape, step=step)
                elapsed = record["elapsed"]
                break


def _number(x):
    return None if x is None or not math.isfinite(x) else float(x)


def interpolated_oracle(row) -> float | None:
    """spp where the true distance crosses the threshold, interpolated in log-log between passes.

    Removes the pass size's granularity from the oracle spp (distance falls
    about like a power of spp); the oracle pass itself when it is the first.
    """
    k = row["oracle_pass"]
    if k is None:
        return None
    if k == 0:
        return float(row["trace"][0]["spp"])
    threshold = row["threshold"]
    (s0, d0), (s1, d1) = ((t["spp"], t["true_distance"]) for t in row["trace"][k - 1:k + 1])
    if not d0 > d1 > 0:
        return float(s1)
    w = (math.log(d0) - math.log(threshold)) / (math.log(d0) - math.log(d1))
    return float(math.exp(math.log(s0) + w * (math.log(s1) - math.log(s0))))


def run_one(spec: dict, reference: np.ndarray) -> dict:
    """Carry out one run of the study (a :func:`~monitor.experiments.sweep.sweep` task); see the module docstring.

    Returns the row (without its ``run_id``): ``spec``'s fields, the results at
    the stop and the oracle, ``seconds`` (the only fields that vary between
    identical runs) and ``trace`` (one dict per pass).
    """
    from monitor.distance import Comparison

    t_start = time.perf_counter()
    settings, renderer, monitor = _build(spec, np.asarray(reference, dtype=np.float32))
    view = {"ids": renderer.ids, "fov_x": renderer.fov_x, "fov_y": renderer.fov_y,
            "white_luminance": renderer.white_luminance}
    threshold, max_spp = float(spec["threshold"]), float(spec["max_spp"])
    trace, stop, oracle = [], None, None
    seconds = {"render": 0.0, "monitor": 0.0, "truth": 0.0}
    previous = None
    for record, decision in _passes(renderer, monitor, settings):
        seconds["render"] += record["render_seconds"]
        seconds["monitor"] += record["monitor_seconds"]
        t0 = time.perf_counter()
        k = record["pass_index"]
        image = renderer.image()
        truth = Comparison(reference, image, **view)
        g = truth.global_distance(n=spec["true_n"], seed=_true_seed(k))
        lag1 = None if previous is None else Comparison(previous[1], image, **view).global_distance(
            n=spec["true_n"], seed=_true_seed(k)).mean
        trace.append({
            "pass_index": k, "spp": record["spp"], "spp_before": None if previous is None else previous[0],
            "samples": record["samples"], "stop": record["stop"], "reason": record["reason"],
            "raw_distance": record["raw_distance"], "distance": record["distance"], "stderr": record["stderr"],
            "true_distance": _number(g.mean), "true_stderr": _number(g.stderr), "lag1_raw": _number(lag1),
        })
        if stop is None and decision.stop:
            full = truth.full_map()
            stop = {"stop_pass": k, "stop_spp": record["spp"], "stop_reason": record["reason"],
                    "stop_estimate": record["distance"], "stop_stderr": record["stderr"],
                    "stop_true": _number(g.mean), "stop_true_stderr": _number(g.stderr),
                    "stop_full_mean": _number(full.mean), "stop_p95": _number(full.percentiles["p95"])}
        if oracle is None and g.mean < threshold:
            oracle = {"oracle_pass": k, "oracle_spp": record["spp"], "oracle_true": _number(g.mean)}
        seconds["truth"] += time.perf_counter() - t0
        previous = (record["spp"], image)
        if record["spp"] >= max_spp or (stop is not None and oracle is not None and record["spp"]
                                        >= spec["tail"] * max(stop["stop_spp"], oracle["oracle_spp"])):
            break
    oracle = oracle or {"oracle_pass": None, "oracle_spp": None, "oracle_true": None}
    converged = stop["stop_reason"] == "converged"
    seconds["total"] = time.perf_counter() - t_start
    return {
        **spec, **stop, **oracle,
        "converged": converged,
        "false_stop": bool(converged and not stop["stop_true"] < threshold),
        "stop_over_oracle": None if oracle["oracle_spp"] is None else stop["stop_spp"] / oracle["oracle_spp"],
        "final_spp": trace[-1]["spp"], "passes": len(trace),
        "total_samples": int(sum(t["samples"] for t in trace)),
        "confidence": monitor.confidence, "seconds": seconds, "trace": trace,
    }


def describe(row: dict) -> str:
    """One progress line for a finished run."""
    if "reference_spp" in row and "policy" not in row:
        return f"reference: {row['reference_spp']} spp"
    oracle = "not reached" if row["oracle_spp"] is None else f"{row['oracle_spp']:.0f} spp"
    lag = "" if row["lag"] is None else f" lag {row['lag']}"
    true = "n/a" if row["stop_true"] is None else f"{row['stop_true']:.3f}"
    return (f"{row['policy']}{lag} {row['allocation']} seed {row['seed']}: stop at {row['stop_spp']:.0f} spp "
            f"({row['stop_reason']}), true distance {true}; oracle {oracle}; {row['seconds']['total']:.1f} s")


# --------------------------------------------------------------------------- summary


GROUP_KEYS = ("threshold", "pass_spp", "lag", "scale", "policy", "allocation")


def _groups(rows, keys=GROUP_KEYS) -> dict:
    out: dict = {}
    for r in rows:
        out.setdefault(tuple(r[k] for k in keys), []).append(r)
    return out  # in the rows' order: the grid's


def _median(values):
    v = [x for x in values if x is not None]
    return float(np.median(v)) if v else None


def _quantiles(values, qs):
    v = [x for x in values if x is not None]
    return [float(np.percentile(v, q)) if v else None for q in qs]


def _mean(values):
    v = [x for x in values if x is not None]
    return float(np.mean(v)) if v else None


def _stop_table(rows) -> list[dict]:
    """Per policy x allocation (x threshold, pass size, lag, scale): stop quality."""
    table = []
    for key, group in _groups(rows).items():
        conv = [r for r in group if r["converged"]]
        false = [r for r in conv if r["false_stop"]]
        ratios = [r["stop_over_oracle"] for r in group]
        q25, q75 = _quantiles(ratios, (25, 75))
        table.append({
            **dict(zip(GROUP_KEYS, key)), "runs": len(group), "converged_stops": len(conv),
            "max_spp_stops": sum(r["stop_reason"] == "max_spp" for r in group), "false_stops": len(false),
            "false_stop_rate": len(false) / len(conv) if conv else None,
            "stop_over_oracle_median": _median(ratios), "stop_over_oracle_q25": q25, "stop_over_oracle_q75": q75,
            "ratio_runs": sum(x is not None for x in ratios),
            "stop_spp_median": _median([r["stop_spp"] for r in group]),
            "oracle_spp_median": _median([r["oracle_spp"] for r in group]),
            "oracle_missing": sum(r["oracle_spp"] is None for r in group),
            "true_at_stop_mean": _mean([r["stop_true"] for r in group]),
            "true_at_stop_max": max((r["stop_true"] for r in group if r["stop_true"] is not None), default=None),
            "p95_at_stop_mean": _mean([r["stop_p95"] for r in group]),
            "total_samples_mean": _mean([r["total_samples"] for r in group]),
            "meets_target": bool(conv) and len(group) >= 10 and len(false) / len(conv) <= 1 - TARGET,
        })
    return table


def _allocation_table(rows) -> list[dict]:
    """Adaptive against uniform: samples to reach the threshold (oracle spp), paired by seed."""
    keys = tuple(k for k in GROUP_KEYS if k != "allocation")
    table = []
    for key, group in _groups(rows, keys).items():
        by = {a: {r["seed"]: r["oracle_spp"] for r in group if r["allocation"] == a} for a in ALLOCATIONS}
        smooth = {a: {r["seed"]: interpolated_oracle(r) for r in group if r["allocation"] == a}
                  for a in ALLOCATIONS}
        if not (by["adaptive"] and by["uniform"]):
            continue
        seeds = sorted(set(by["adaptive"]) & set(by["uniform"]))
        both = [s for s in seeds if by["adaptive"][s] is not None and by["uniform"][s] is not None]
        med_a = _median([by["adaptive"][s] for s in both])
        med_u = _median([by["uniform"][s] for s in both])
        paired = [by["adaptive"][s] / by["uniform"][s] for s in both]
        table.append({
            **dict(zip(keys, key)), "seeds": len(seeds), "paired": len(both),
            "adaptive_oracle_median": med_a, "uniform_oracle_median": med_u,
            "ratio_of_medians": None if not both else med_a / med_u,
            "paired_ratio_median": _median(paired), "paired_ratio_mean": _mean(paired),
            "interpolated_ratio_of_medians": _ratio(_median([smooth["adaptive"][s] for s in both]),
                                                    _median([smooth["uniform"][s] for s in both])),
            "adaptive_missing": sum(by["adaptive"][s] is None for s in seeds),
            "uniform_missing": sum(by["uniform"][s] is None for s in seeds),
        })
    return table


def _ratio(a, b):
    return None if a is None or b is None or b == 0 else a / b


def _calibration_table(rows) -> list[dict]:
    """Per group and pass: raw, calibrated, lag-1 and true distance, means over seeds, and ratios."""
    table = []
    for key, group in _groups(rows).items():
        by_pass: dict = {}
        for r in group:
            for t in r["trace"]:
                by_pass.setdefault(t["pass_index"], []).append(t)
        for k in sorted(by_pass):
            ts = by_pass[k]

            def lag1_cal(t):
                if t["lag1_raw"] is None or t["spp_before"] is None or t["spp"] <= t["spp_before"]:
                    return None
                return t["lag1_raw"] * math.sqrt(t["spp_before"] / (t["spp"] - t["spp_before"]))

            table.append({
                **dict(zip(GROUP_KEYS, key)), "pass_index": k, "seeds": len(ts),
                "spp": _mean([t["spp"] for t in ts]),
                "raw": _mean([t["raw_distance"] for t in ts]), "estimate": _mean([t["distance"] for t in ts]),
                "true": _mean([t["true_distance"] for t in ts]), "lag1_raw": _mean([t["lag1_raw"] for t in ts]),
                "lag1_calibrated": _mean([lag1_cal(t) for t in ts]),
                "true_over_raw": _mean([_ratio(t["true_distance"], t["raw_distance"]) for t in ts]),
                "true_over_estimate": _mean([_ratio(t["true_distance"], t["distance"]) for t in ts]),
                "true_over_lag1_raw": _mean([_ratio(t["true_distance"], t["lag1_raw"]) for t in ts]),
                "true_over_lag1_calibrated": _mean([_ratio(t["true_distance"], lag1_cal(t)) for t in ts]),
            })
    return table


def replay_stop(trace, *, threshold: float, patience: int, confidence: float, max_spp: float,
                factor: float = 1.0) -> tuple[int | None, str | None]:
    """``(index into trace, reason)`` of the monitor's first stop with its calibration times ``factor``.

    The stop rule of :class:`monitor.stopping.ConvergenceMonitor` (``min_spp``
    0, no time budget): ``converged`` after ``patience`` consecutive passes with
    ``factor * (distance + z stderr) < threshold``, else ``max_spp``.
    ``(None, None)`` when the trace ends first.
    """
    z = NormalDist().inv_cdf(confidence) if confidence > 0.5 else 0.0
    streak = 0
    for i, t in enumerate(trace):
        d, se = t["distance"], t["stderr"]
        below = d is not None and se is not None and factor * (d + z * se) < threshold
        streak = streak + 1 if below else 0
        if below and streak >= patience:
            return i, "converged"
        if t["spp"] >= max_spp:
            return i, "max_spp"
    return None, None


def _replay(group, factor) -> dict:
    """False-stop rate and spp at stop over oracle of ``group``'s runs replayed at ``factor``."""
    conv, false, beyond, ratios = 0, 0, 0, []
    for r in group:
        i, reason = replay_stop(r["trace"], threshold=r["threshold"], patience=r["patience"],
                                confidence=r["confidence"], max_spp=r["max_spp"], factor=factor)
        if reason is None:  # later than the trace, which ends past the oracle: counted as good
            conv, beyond = conv + 1, beyond + 1
            continue
        if reason == "converged":
            conv += 1
            true = r["trace"][i]["true_distance"]
            false += not (true is not None and true < r["threshold"])
        if r["oracle_spp"] is not None:
            ratios.append(r["trace"][i]["spp"] / r["oracle_spp"])
    return {"false_stop_rate": false / conv if conv else None, "converged_stops": conv, "beyond_trace": beyond,
            "stop_over_oracle_median": _median(ratios)}


def calibrate(rows, factors=REPLAY_FACTORS) -> list[dict]:
    """Per group, the smallest factor on the calibration whose replayed false-stop rate is within 1 - TARGET.

    A replayed stop beyond the end of a trace (which ends past the oracle) is
    counted as a good stop and reported in ``beyond_trace``; its spp is left
    out of the median spp at stop over oracle.
    """
    table = []
    for key, group in _groups(rows).items():
        best = {"factor": None, "suggested_scale": None, "false_stop_rate": None, "converged_stops": None,
                "beyond_trace": None, "stop_over_oracle_median": None}
        for f in factors:
            result = _replay(group, float(f))
            if result["false_stop_rate"] is not None and result["false_stop_rate"] <= 1 - TARGET:
                best = {"factor": float(f), "suggested_scale": float(f) * group[0]["scale"], **result}
                break
        table.append({**dict(zip(GROUP_KEYS, key)), "runs": len(group), **best})
    return table


def summarise(rows) -> dict:
    """The study's tables from its rows (see the module docstring)."""
    rows = list(rows)
    return {"stops": _stop_table(rows), "allocation": _allocation_table(rows),
            "calibration": _calibration_table(rows), "replay": calibrate(rows)}


# --------------------------------------------------------------------------- figures


def _figure(width=6.4, height=4.0, ncols=1):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width * ncols, height), dpi=100)
    FigureCanvasAgg(fig)
    return fig, [fig.add_subplot(1, ncols, i + 1) for i in range(ncols)]


def _save(fig, path: Path) -> str:
    from monitor.display import save_figure

    return str(save_figure(fig, path))


def _series(rows, field_name):
    """(spp, mean of ``field_name`` over seeds) by pass index."""
    by: dict = {}
    for r in rows:
        for t in r["trace"]:
            if t[field_name] is not None:
                by.setdefault(t["pass_index"], []).append((t["spp"], t[field_name]))
    ks = sorted(by)
    return (np.array([np.mean([a for a, _ in by[k]]) for k in ks]),
            np.array([np.mean([b for _, b in by[k]]) for k in ks]))


def _log_axes(ax, threshold=None):
    ax.set_xscale("log")
    ax.set_xlabel("samples per pixel")
    ax.grid(True, which="both", alpha=0.3)
    if threshold is not None:
        ax.axhline(threshold, color="0.3", linestyle="--", linewidth=1.0, label=f"threshold {threshold:g}")


def plot_traces(rows, path, threshold) -> str:
    policies = list(dict.fromkeys(r["policy"] for r in rows))
    fig, axes = _figure(5.0, 4.0, len(policies))
    for ax, policy in zip(axes, policies):
        for c, allocation in enumerate(ALLOCATIONS):
            group = [r for r in rows if r["policy"] == policy and r["allocation"] == allocation]
            for i, r in enumerate(group):
                t = [x for x in r["trace"] if x["distance"] is not None]
                ax.plot([x["spp"] for x in t], [x["distance"] for x in t], color=f"C{c}", alpha=0.3, lw=0.8,
                        label=f"estimate, {allocation}" if i == 0 else None)
                ax.plot(r["stop_spp"], r["stop_estimate"] or np.nan, "v", color=f"C{c}", ms=4, alpha=0.7)
            if group:
                x, y = _series(group, "true_distance")
                ax.plot(x, y, color=f"C{c}", lw=2.0, ls=":", label=f"true (mean), {allocation}")
        _log_axes(ax, threshold)
        ax.set_yscale("log")
        ax.set_ylabel(r"distance ($\Delta E_L$)")
        ax.set_title(f"policy {policy}")
        ax.legend(fontsize="x-small")
    return _save(fig, Path(path))


def plot_stop_vs_oracle(rows, path) -> str:
    """spp at stop against oracle spp; each policy x allocation nudged sideways (spp are discrete)."""
    fig, (ax,) = _figure(5.5, 5.0)
    markers = {"previous": "o", "split": "s", "reference": "^"}
    kinds = [(p, a) for p in markers for a in ALLOCATIONS]
    done = [r for r in rows if r["oracle_spp"] is not None]
    values = [r["stop_spp"] for r in rows] + [r["oracle_spp"] for r in done]
    lo, hi = min(values), max(values)
    nudge = 0.006 * (hi - lo + 4 * rows[0]["pass_spp"])
    points: dict = {}  # runs at the same point are drawn once, the marker's area counting them
    for r in done:
        key = (r["policy"], r["allocation"], r["oracle_spp"], r["stop_spp"])
        count, false = points.get(key, (0, 0))
        points[key] = (count + 1, false + r["false_stop"])
    for (policy, allocation, oracle, stop), (count, false) in points.items():
        i = kinds.index((policy, allocation))
        ax.scatter(oracle + nudge * (i - 2.5), stop, marker=markers[policy], s=16 * count, alpha=0.6,
                   color=f"C{ALLOCATIONS.index(allocation)}", edgecolors="red" if false else "none")
    ax.plot([lo, hi], [lo, hi], color="0.3", lw=1.0, label="stop = oracle")
    for p, m in markers.items():
        ax.scatter([], [], marker=m, color="0.5", label=p)
    for a in ALLOCATIONS:
        ax.scatter([], [], marker="o", color=f"C{ALLOCATIONS.index(a)}", label=a)
    ax.scatter([], [], marker="o", color="white", edgecolors="red", label="false stop")
    if hi > 8 * lo:
        ax.set_xscale("log")
        ax.set_yscale("log")
    ax.set_xlabel("oracle spp (true distance first below the threshold; nudged per kind)")
    ax.set_title("marker area: number of runs; red edge: false stops among them", fontsize="small")
    ax.set_ylabel("spp at the monitor's stop")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize="x-small")
    return _save(fig, Path(path))


def plot_adaptive_vs_uniform(rows, path, threshold) -> str:
    fig, (ax,) = _figure()
    uniform = [r for r in rows if r["allocation"] == "uniform"]
    seen = set()
    if uniform:  # uniform renders are the same under every policy: one curve
        first = uniform[0]["policy"]
        x, y = _series([r for r in uniform if r["policy"] == first], "true_distance")
        ax.plot(x, y, color="C1", lw=2, label="uniform")
    for i, policy in enumerate(dict.fromkeys(r["policy"] for r in rows)):
        group = [r for r in rows if r["allocation"] == "adaptive" and r["policy"] == policy]
        if group and policy not in seen:
            seen.add(policy)
            x, y = _series(group, "true_distance")
            ax.plot(x, y, color="C0", lw=1.5, ls=("-", "--", ":")[i % 3], label=f"adaptive ({policy} maps)")
    _log_axes(ax, threshold)
    ax.set_yscale("log")
    ax.set_ylabel(r"true distance ($\Delta E_L$, mean over seeds)")
    ax.legend(fontsize="small")
    return _save(fig, Path(path))


def plot_calibration(rows, path, threshold) -> str:
    fig, (left, right) = _figure(6.0, 4.2, 2)
    for c, allocation in enumerate(ALLOCATIONS):
        group = [r for r in rows if r["policy"] == "previous" and r["allocation"] == allocation]
        if not group:
            continue
        curves = {}
        for name, style in (("raw_distance", "--"), ("distance", "-"), ("lag1_raw", ":"), ("true_distance", "-.")):
            x, y = _series(group, name)
            curves[name] = dict(zip(x, y))
            left.plot(x, y, color=f"C{c}", ls=style, label=f"{_LABELS[name]}, {allocation}")
        for name, style in (("raw_distance", "--"), ("distance", "-"), ("lag1_raw", ":")):
            xs = [s for s in curves[name] if s in curves["true_distance"]]
            right.plot(xs, [curves["true_distance"][s] / curves[name][s] for s in xs], color=f"C{c}", ls=style,
                       label=f"true / {_LABELS[name]}, {allocation}")
    _log_axes(left, threshold)
    left.set_yscale("log")
    left.set_ylabel(r"distance ($\Delta E_L$, mean over seeds)")
    left.set_title("policy previous")
    left.legend(fontsize="x-small")
    _log_axes(right)
    right.axhline(1.0, color="0.3", lw=1.0)
    right.set_ylabel("ratio of the means")
    right.legend(fontsize="x-small")
    return _save(fig, Path(path))


_LABELS = {"raw_distance": "raw (lag half)", "distance": "calibrated", "lag1_raw": "raw previous pass (lag 1)",
           "true_distance": "true"}


# --------------------------------------------------------------------------- report


@dataclass(frozen=True)
class Study:
    """What :func:`run` measured and wrote."""

    out_dir: Path
    grid: Grid
    reference: str
    rows: list = field(repr=False, default_factory=list)
    summary: dict = field(repr=False, default_factory=dict)
    files: list = field(default_factory=list)
    markdown: str = field(repr=False, default="")
    seconds: float = 0.0

    def to_dict(self) -> dict:
        from monitor.cli import _jsonable

        return _jsonable({"out_dir": str(self.out_dir), "grid": dataclasses.asdict(self.grid),
                          "reference": self.reference, "summary": self.summary, "files": self.files,
                          "seconds": self.seconds, "runs": len(self.rows)})


def _f(x, digits=3) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "n/a"
    if isinstance(x, bool):
        return "yes" if x else "no"
    return f"{x:.{digits}g}" if isinstance(x, float) else str(x)


def _table(header, lines) -> list[str]:
    return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)] + [
        "| " + " | ".join(_f(c) if not isinstance(c, str) else c for c in line) + " |" for line in lines]


def _name(r) -> str:
    return r["policy"] + ("" if r["lag"] is None else f" (lag {r['lag']})")


def _combo(r) -> str:
    return f"threshold {r['threshold']:g}, pass {r['pass_spp']} spp, scale {r['scale']:g}"


def stop_lines(summary) -> list[str]:
    """The Markdown table of stop quality."""
    return _table(
        ("setting", "policy", "allocation", "runs", "converged stops", "false stops", "false-stop rate",
         "spp at stop / oracle: median [IQR]", "median spp at stop", "median oracle spp",
         "mean true distance at stop (max)", "mean p95 at stop", f">= {TARGET:.0%} good stops"),
        [(_combo(s), _name(s), s["allocation"], s["runs"], s["converged_stops"], s["false_stops"],
          "n/a" if s["false_stop_rate"] is None else f"{s['false_stop_rate']:.0%}",
          f"{_f(s['stop_over_oracle_median'])} [{_f(s['stop_over_oracle_q25'])}, {_f(s['stop_over_oracle_q75'])}]",
          s["stop_spp_median"], s["oracle_spp_median"],
          f"{_f(s['true_at_stop_mean'])} ({_f(s['true_at_stop_max'])})", s["p95_at_stop_mean"],
          "yes" if s["meets_target"] else "no") for s in summary["stops"]])


def _markdown(study: Study, command: str | None) -> str:
    g, s = study.grid, study.summary
    lines = [
        "# Perceptual-stopping study",
        "",
        f"Bundled Cornell box at {g.resolution} x {g.resolution} px; policies {', '.join(g.policies)}; "
        f"thresholds {', '.join(f'{t:g}' for t in g.thresholds)}; passes of {', '.join(map(str, g.pass_spp))} spp; "
        f"{' and '.join(g.allocations)} allocation; {len(g.seeds)} seeds ({g.seeds[0]}..{g.seeds[-1]}); "
        f"patience {g.patience}; lag {', '.join(map(str, g.lags))} (policy previous); scale {'default' if g.scale is None else format(g.scale, 'g')}; "
        f"the monitor's centres: at most {g.n}, {g.sampling}; "
        f"max {g.max_spp} spp; runs go on to {g.tail:g} x the later of stop and oracle. True distance: global "
        f"distance (n = {TRUE_N}, centres fixed per pass) to the "
        f"reference {study.reference} ({g.reference_spp} spp, seed {REFERENCE_SEED}). {len(study.rows)} runs.",
        "",
    ]
    if command:
        lines += ["Command:", "", f"    {command}", ""]
    lines += [
        "## When the monitor stops",
        "",
        "A false stop is a converged stop whose true distance is not below the threshold; the target is at "
        f"most {1 - TARGET:.0%} false stops over at least 10 seeds (with 10 seeds: none). The oracle spp is the "
        "first spp at which the true distance is below the threshold.",
        "",
        *stop_lines(s),
        "",
        "## Adaptive against uniform allocation",
        "",
        "Samples per pixel to bring the true distance below the threshold (the oracle spp), medians over "
        "the seeds where both reached it; the target is a ratio of at most 0.5. The interpolated oracle is "
        "the spp where the true distance crosses the threshold, interpolated in log-log between passes "
        "(free of the pass size's granularity).",
        "",
        *_table(("setting", "policy (maps)", "seeds", "adaptive oracle spp", "uniform oracle spp",
                 "ratio of medians", "median paired ratio", "ratio, interpolated oracles",
                 "not reached (adaptive, uniform)"),
                [(_combo(a), _name(a), a["paired"], a["adaptive_oracle_median"], a["uniform_oracle_median"],
                  a["ratio_of_medians"], a["paired_ratio_median"], a["interpolated_ratio_of_medians"],
                  f"{a['adaptive_missing']}, {a['uniform_missing']}") for a in s["allocation"]]),
        "",
        "## Calibration (issue 3): measured distance against the true distance",
        "",
        "Means over seeds at each spp, policy previous. raw: the distance the monitor measures (against "
        "the kept estimate at about half the spp, lag half, or lag passes back); calibrated: its estimate "
        "of the true distance; lag 1 raw: the literal previous-pass distance; lag 1 calibrated: that times "
        "sqrt(S / M). Ratios are means over seeds of true / measured. All passes are in calibration.csv.",
        "",
    ]
    cal = [c for c in s["calibration"] if c["policy"] == "previous"
           and any(abs(c["spp"] - level) < 1e-6 for level in SPP_LEVELS)]
    lines += _table(
        ("setting", "allocation", "spp", "seeds", "raw", "calibrated", "lag 1 raw", "true", "true / raw",
         "true / calibrated", "true / lag 1 raw", "true / lag 1 calibrated"),
        [(_combo(c), c["allocation"], c["spp"], c["seeds"], c["raw"], c["estimate"], c["lag1_raw"], c["true"],
          c["true_over_raw"], c["true_over_estimate"], c["true_over_lag1_raw"], c["true_over_lag1_calibrated"])
         for c in cal])
    lines += [
        "",
        "## Replayed calibration",
        "",
        f"The smallest factor on the calibration (``scale``) at which at most {1 - TARGET:.0%} of the replayed "
        "converged stops have a true distance not below the threshold, from the recorded traces. A replayed "
        "stop beyond a trace's end is counted as good (the trace ends past the oracle).",
        "",
        *_table(("setting", "policy", "allocation", "runs", "factor", "scale", "false-stop rate",
                 "median spp at stop / oracle", "stops beyond the trace"),
                [(_combo(r), _name(r), r["allocation"], r["runs"], r["factor"], r["suggested_scale"],
                  "n/a" if r["false_stop_rate"] is None else f"{r['false_stop_rate']:.0%}",
                  r["stop_over_oracle_median"], r["beyond_trace"]) for r in s["replay"]]),
        "",
        "## Figures",
        "",
        "- traces: estimate per run and mean true distance against spp, threshold drawn (traces*.png)",
        "- spp at stop against oracle spp (stop_vs_oracle*.png)",
        "- adaptive against uniform: mean true distance against spp (adaptive_vs_uniform*.png)",
        "- calibration: raw, calibrated, lag 1 and true distance, and their ratios (calibration*.png)",
        "",
        f"Wall time {study.seconds:.0f} s.",
        "",
    ]
    return "\n".join(lines)


def _csv(rows, columns) -> str:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=columns, lineterminator="\n", extrasaction="ignore")
    writer.writeheader()
    for r in rows:
        writer.writerow({k: "" if r.get(k) is None else r[k] for k in columns})
    return buf.getvalue()


def _write_reports(out: Path, study: Study, markdown: str) -> list[str]:
    from monitor.io import write_text

    s = study.summary
    stop_cols = list(s["stops"][0]) if s["stops"] else list(GROUP_KEYS)
    cal_cols = list(s["calibration"][0]) if s["calibration"] else list(GROUP_KEYS)
    contents = {
        "report.md": markdown,
        "report.csv": _csv(s["stops"], stop_cols),
        "calibration.csv": _csv(s["calibration"], cal_cols),
        "report.json": json.dumps(study.to_dict(), indent=1, allow_nan=False) + "\n",
    }
    return [str(write_text(out / name, text)) for name, text in contents.items()]


def _figures(out: Path, rows) -> list[str]:
    # Policies differ in their default scale, so a figure holds every scale of a threshold and pass.
    combos = _groups(rows, ("threshold", "pass_spp"))
    files = []
    for (threshold, pass_spp), group in combos.items():
        suffix = "" if len(combos) == 1 else f"-t{threshold:g}-p{pass_spp}"
        lags = list(dict.fromkeys(r["lag"] for r in group if r["lag"] is not None))
        main = [r for r in group if r["lag"] in (None, lags[0] if lags else None)]
        files.append(plot_traces(main, out / f"traces{suffix}.png", threshold))
        files.append(plot_stop_vs_oracle(group, out / f"stop_vs_oracle{suffix}.png"))
        if len({r["allocation"] for r in group}) == 2:
            files.append(plot_adaptive_vs_uniform(main, out / f"adaptive_vs_uniform{suffix}.png", threshold))
        if any(r["policy"] == "previous" for r in group):
            files.append(plot_calibration(main, out / f"calibration{suffix}.png", threshold))
    return files


# --------------------------------------------------------------------------- run


def run(out_dir, grid: Grid | None = None, *, reference=None, workers: int | None = None, ray: str | None = None,
        progress: Progress | None = None) -> Study:
    """Run (or resume) the study in ``out_dir`` and write its summary and figures.

    Parameters
    ----------
    out_dir : str or Path
        Folder of ``reference.exr``, ``runs.jsonl``, the reports and figures.
    grid : Grid, optional
        The runs (default: :class:`Grid`'s defaults).
    reference : str or Path, optional
        An EXR of the scene at the grid's resolution to use as the reference
        instead of rendering ``out_dir/reference.exr``.
    workers, ray
        As :func:`monitor.experiments.sweep.sweep`.
    progress : callable(done, total, row), optional
        After the reference's passes and after every run (see :func:`describe`).

    The report quotes the command line that runs the same grid (:meth:`Grid.command`).
    """
    t0 = time.perf_counter()
    grid = grid or Grid()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rgb, ref_path = reference_image(out, grid, given=reference, progress=progress)
    specs = grid.specs(_digest(rgb))
    rows = sweep(run_one, specs, out, shared=rgb, workers=workers, ray=ray, progress=progress)
    study = Study(out_dir=out, grid=grid, reference=str(ref_path), rows=rows, summary=summarise(rows),
                  seconds=time.perf_counter() - t0)
    files = [str(ref_path), str(out / ROWS), *_figures(out, rows)]
    markdown = _markdown(study, grid.command(out, reference=reference))
    files += _write_reports(out, dataclasses.replace(study, files=files), markdown)
    return dataclasses.replace(study, files=files, markdown=markdown)

