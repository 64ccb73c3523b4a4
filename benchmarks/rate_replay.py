"""Replay a scene study's monitor traces under other settings of the rate calibration (docs/stopping.md).

    python benchmarks/rate_replay.py OUT/runs.jsonl [--spans 4 8 2] [--minimums 0.1 0.25 0.3] [--patience 1 2]
    python benchmarks/rate_replay.py OUT/runs.jsonl --late 3
    python benchmarks/rate_replay.py OUT/runs.jsonl --exponent-error off on
    python benchmarks/rate_replay.py OUT/runs.jsonl --spread

Each monitor run's trace holds, per pass, the estimate and the multiplier it used
(``scale``); the estimate over its multiplier is what was measured. The replay fits
the exponent as :mod:`monitor.stopping.rate` does, over the updates since
``spp / span``, takes it in [minimum, 0.5], applies the stop rule (its patience the run's, or
each of ``--patience``) and reports per
scene the false stops and the median spp at stop over the oracle spp. A replayed
stop past the end of a trace (which ends at the later of the recorded stop and the
oracle) counts as a stop at 512 spp there.

``--exponent-error on`` adds the fitted exponent's own standard error to the margin as the
monitor does (:func:`monitor.stopping.rate.rate_stderr`); ``off`` replays the rule without it.
Either is meant for traces recorded without it, whose standard errors are the Monte Carlo ones
alone (the monitor's before 2026-12-24, night).

``--spread`` prints instead, per scene and allocation, over the updates whose true distance lies
within [0.9, 1.2] times the threshold: the median of the measured distance (the estimate over
its multiplier) over the true one, the standard deviations of the log of that ratio and of the
log of the multiplier,
then the medians of the Monte Carlo standard error and of the exponent's (:func:`rate_stderr`),
both over the estimate.
"""

from __future__ import annotations

import argparse
import collections
import itertools
import json
import sys
from types import SimpleNamespace

import numpy as np

from monitor.options import DEFAULT_SCALE
from monitor.stopping import policies
from monitor.stopping.rate import decay_fit, falling, rate_factor, rate_stderr
from monitor.stopping.rule import StopRule


def factor(points, spp, span, minimum) -> tuple[float, object]:
    """The multiplier (the monitor's, at the default scale) and the fit (None with too few points)."""
    fit = decay_fit(points, spp, span=span)
    return max(DEFAULT_SCALE, rate_factor(None if fit is None else fit.alpha, minimum=minimum)), fit


def snapshot_spp(trace):
    """The mean spp of each update's compared snapshot (lag half, as the monitor keeps and picks them), or None."""
    history, out = [], []
    for t in trace:
        at = policies.compared_snapshot(history, t["spp"], "half")
        out.append(None if at is None else history[at].spp)
        new = SimpleNamespace(spp=t["spp"]) if policies.keeps(history, t["spp"], "half") else None
        history = policies.kept_history(history, t["spp"], "half", new)
    return out


def replay(row, span, minimum, patience=None, late=None, exponent_error=False):
    """``(spp, true distance)`` at the replayed converged stop, or None past the trace."""
    rule = StopRule(threshold=row["threshold"], patience=patience or row["patience"], confidence=row["confidence"])
    streak, points = 0, []
    for t, snap in zip(row["trace"], snapshot_spp(row["trace"])):
        if t["distance"] is None:
            continue
        used = t.get("scale") or row["scale"]
        raw, raw_se = t["distance"] / used, t["stderr"] / used
        f, fit = factor(points, t["spp"], span, minimum)  # over the past updates, as the monitor
        points.append((t["spp"], raw))
        se = raw_se * f
        if exponent_error:
            se = float(np.hypot(se, rate_stderr(raw * f, fit, rule.z)))
        alpha = None if fit is None else fit.alpha
        verdict = rule.decide(raw * f, se, spp=t["spp"], streak=streak, falling=falling(True, alpha, raw))
        streak = verdict.streak
        if verdict.stop and verdict.reason == "converged":
            if late is not None and snap is not None and t["spp"] >= late * snap * (1 - 1e-9):
                continue  # late in its snapshot's window: another update confirms it
            return t["spp"], t["true_distance"]
    return None


def spread(rows) -> None:
    """Where the estimates' scatter about the truth comes from near the threshold (``--spread``)."""
    z = StopRule(threshold=1.0).z
    by = collections.defaultdict(list)
    for r in rows:
        if not (r["method"].startswith("monitor") and r.get("oracle_spp")):
            continue
        points = []
        for t in r["trace"]:
            if t["distance"] is None:
                continue
            measured = t["distance"] / t["scale"]
            fit = decay_fit(points, t["spp"])
            points.append((t["spp"], measured))
            if 0.9 <= t["true_distance"] / r["threshold"] <= 1.2:
                by[(r["scene"], r["method"])].append((
                    np.log(measured / t["true_distance"]), np.log(t["scale"]), t["stderr"] / t["distance"],
                    rate_stderr(t["distance"], fit, z) / t["distance"]))
    for (scene, method), v in sorted(by.items()):
        a = np.array(v)
        print(f"{scene} {method}: {len(a)} updates, measured / true median {np.exp(np.median(a[:, 0])):.2f}, "
              f"sd log(measured / true) {a[:, 0].std():.3f}, "
              f"sd log multiplier {a[:, 1].std():.3f}; stderr / estimate {np.median(a[:, 2]):.3f}, "
              f"the exponent's {np.median(a[:, 3]):.3f}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", help="a scene study's runs.jsonl")
    ap.add_argument("--spans", type=float, nargs="+", default=[4.0])
    ap.add_argument("--minimums", type=float, nargs="+", default=[0.1])
    ap.add_argument("--patience", type=int, nargs="+", default=[None], help="default: each run's own")
    ap.add_argument("--late", type=float, help="no stop confirmed at this many times its snapshot's spp or more")
    ap.add_argument("--exponent-error", nargs="+", choices=["off", "on"], default=["off"],
                    help="the fitted exponent's standard error in the margin (the monitor's rule now)")
    ap.add_argument("--spread", action="store_true", help="where the estimates' scatter near the threshold comes from")
    args = ap.parse_args()
    with open(args.runs) as f:
        rows = [json.loads(line) for line in f]
    if args.spread:
        spread(rows)
        return 0
    by = collections.defaultdict(list)
    for r in rows:
        if r["method"].startswith("monitor") and r.get("oracle_spp"):
            by[r["scene"]].append(r)
    for span, minimum, patience, error in itertools.product(args.spans, args.minimums, args.patience,
                                                            args.exponent_error):
        cells = []
        for scene, group in by.items():
            false, ratios, beyond = 0, [], 0
            for r in group:
                oracle = r.get("oracle_interpolated") or r["oracle_spp"]
                got = replay(r, span, minimum, patience, args.late, error == "on")
                if got is None:
                    beyond += 1
                    ratios.append(r["max_spp"] / oracle)
                    continue
                false += got[1] >= r["threshold"]
                ratios.append(got[0] / oracle)
            cells.append(f"{scene} {false}/{len(group)} false, {np.median(ratios):.2f} ({beyond} past)")
        rule = ("" if patience is None else f", patience {patience}") + ("" if args.late is None else f", late {args.late:g}")
        rule += ", exponent error" if error == "on" else ""
        print(f"span {span:g}, alpha >= {minimum:g}{rule}: " + "; ".join(cells))
    return 0


if __name__ == "__main__":
    sys.exit(main())
