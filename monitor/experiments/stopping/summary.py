"""The stopping study's summary: stop quality, adaptive against uniform, calibration, replay.

All of them are functions of the rows of ``runs.jsonl`` alone, so a report can
be made again from a finished study without rendering.
"""

from __future__ import annotations

import math

import numpy as np

from monitor.options import ALLOCATIONS
from monitor.stopping.rate import falling, follows_rate

__all__ = ["GROUP_KEYS", "TARGET", "calibrate", "groups", "interpolated_oracle", "replay_group", "replay_stop", "summarise"]

#: Fraction of converged stops whose true distance must be below the threshold.
TARGET = 0.95
#: Calibration factors the replay tries, on top of the runs' own ``scale``.
REPLAY_FACTORS = tuple(np.round(np.arange(0.5, 4.0001, 0.05), 2))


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



GROUP_KEYS = ("threshold", "pass_spp", "lag", "scale", "policy", "allocation")


def groups(rows, keys=GROUP_KEYS) -> dict:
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
    for key, group in groups(rows).items():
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
    for key, group in groups(rows, keys).items():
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
    for key, group in groups(rows).items():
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
                factor: float = 1.0, rate_follows: bool = False) -> tuple[int | None, str | None]:
    """``(index into trace, reason)`` of the monitor's first stop with its calibration times ``factor``.

    The stop rule of :class:`monitor.stopping.ConvergenceMonitor` (``min_spp``
    0, no time budget): ``converged`` after ``patience`` consecutive passes with
    ``factor * (distance + z stderr) < threshold`` and, where the run followed the
    rate (``rate_follows``), an estimate seen to fall (each pass's recorded
    ``rate_exponent``), else ``max_spp``. ``(None, None)`` when the trace ends first.
    """
    from ...stopping import StopRule

    rule = StopRule(threshold=threshold, patience=patience, confidence=confidence, max_spp=max_spp)
    streak = 0
    for i, t in enumerate(trace):
        verdict = rule.decide(t["distance"], t["stderr"], spp=t["spp"], streak=streak, factor=factor,
                              falling=falling(rate_follows, t.get("rate_exponent"), t["distance"]))
        streak = verdict.streak
        if verdict.stop:
            return i, verdict.reason
    return None, None


def replay_group(group, factor) -> dict:
    """False-stop rate and spp at stop over oracle of ``group``'s runs replayed at ``factor``."""
    conv, false, beyond, ratios = 0, 0, 0, []
    for r in group:
        i, reason = replay_stop(r["trace"], threshold=r["threshold"], patience=r["patience"],
                                confidence=r["confidence"], max_spp=r["max_spp"], factor=factor,
                                rate_follows=follows_rate(r.get("rate", True), r["policy"], r.get("lag")))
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
    for key, group in groups(rows).items():
        best = {"factor": None, "suggested_scale": None, "false_stop_rate": None, "converged_stops": None,
                "beyond_trace": None, "stop_over_oracle_median": None}
        for f in factors:
            result = replay_group(group, float(f))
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
