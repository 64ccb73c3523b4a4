"""The stopping study's grid: which runs there are, and the spec of each.

A spec is a JSON-able dict; its hash is the run's id in ``runs.jsonl``
(:func:`monitor.experiments.sweep.run_id`), so a spec's fields and
:data:`STUDY_VERSION` decide which finished runs a resumed study reuses.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from monitor import options
from monitor.validation import check_choice

__all__ = ["Grid", "REFERENCE_SEED", "STUDY_VERSION", "TRUE_N"]

#: Renderer seed of the reference image; no run may use it.
REFERENCE_SEED = 2**31 - 1
#: Pixels of the true global distance (Section V-D: about 2000).
TRUE_N = options.GLOBAL_N
#: Part of every spec: raised when a run's results change meaning (2: centres drawn stratified by
#: default; 3: the viewing, display by default, is part of the spec; 9: passes grow while the estimate is
#: far above the threshold; 10: a stop is confirmed after a half pass; 11: the fitted exponent's
#: standard error is in the stop rule's margin).
STUDY_VERSION = 11


def _positive_ints(name, values):
    out = tuple(values)
    if not out or any(isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1 for v in out):
        raise ValueError(f"{name} must be one or more positive integers, got {list(out)}")
    return tuple(int(v) for v in out)


@dataclass(frozen=True)
class Grid:
    """The study's runs: every combination of the tuples, at one resolution.

    ``lags`` applies to the ``previous`` policy only (the others have none);
    ``scale`` is the monitor's calibration multiplier for every run (``rate``: raised
    where policy previous's estimate falls slower than ``1 / sqrt(spp)``); ``tail``
    how far past the later of stop and oracle a run goes on (a factor on spp, 1
    or more).
    """

    policies: tuple = options.POLICIES
    thresholds: tuple = (options.THRESHOLD,)
    pass_spp: tuple = (options.PASS_SPP,)
    allocations: tuple = options.ALLOCATIONS
    seeds: tuple = tuple(range(10))
    lags: tuple = ("half",)
    resolution: int = options.RESOLUTION
    max_spp: int = options.MAX_SPP
    reference_spp: int = 4096
    patience: int = options.PATIENCE
    scale: float | None = None  #: None: the monitor's default for the policy
    rate: bool = True  #: policy previous follows its convergence rate (monitor.stopping.rate)
    n: int = options.GLOBAL_N
    sampling: str = options.MONITOR_SAMPLING  #: how the monitor draws its centres
    tail: float = 2.0
    viewing: str = options.VIEWINGS[0]  #: display or emitter (monitor.viewing), for monitor and truth alike

    def __post_init__(self):
        def set_(name, value):
            object.__setattr__(self, name, value)

        for name, allowed in (("policies", options.POLICIES), ("allocations", options.ALLOCATIONS)):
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
        check_choice(self.sampling, options.SAMPLINGS, "sampling")
        check_choice(self.viewing, ("display", "emitter"), "viewing")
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
                 *(() if self.rate else ("--no-rate",)),
                 "--patience", str(self.patience),
                 "--samples", str(self.n), "--sampling", self.sampling,
                 "--resolution", str(self.resolution), "--max-spp", str(self.max_spp),
                 "--reference-spp", str(self.reference_spp), "--tail", f"{self.tail:g}",
                 "--viewing", self.viewing]
        if reference is not None:
            words += ["--reference", str(reference)]
        return " ".join(shlex.quote(w) for w in words)

    def scale_for(self, policy: str) -> float:
        """The calibration multiplier of ``policy``'s runs: ``scale``, or the monitor's default."""
        from ...stopping import default_scale

        return default_scale(policy) if self.scale is None else self.scale

    def specs(self, reference_sha256: str, reference_noise: float | None = None) -> list[dict]:
        """One JSON-able spec per run (``reference_noise``: :func:`~.runs.reference_noise`, None when the
        reference keeps no halves); its hash is the run's id."""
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
                                    "scale": self.scale_for(policy), "rate": self.rate, "n": self.n, "sampling": self.sampling,
                                    "true_n": TRUE_N, "viewing": self.viewing,
                                    "reference_spp": self.reference_spp, "reference_sha256": reference_sha256,
                                    "reference_noise": reference_noise,
                                })
        return out
