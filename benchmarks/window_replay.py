"""Replay recorded monitor traces with an estimate made per snapshot window (docs/stopping.md, "Slow convergence").

    python benchmarks/window_replay.py RUNS.jsonl [RUNS.jsonl ...] [--scales 1 1.05] [--k 0 0.75]

``previous`` (lag half) compares each update at ``N`` spp against one snapshot ``X_S``
until the spp doubles. Under independent noise ``d(X_N, X_S)^2 = E_S^2 (1 - S / N)``, with
``E_S`` the snapshot's own (realised) error, so every update of a window measures ``E_S``
anew. The window estimate averages those over the window, fits the exponent ``alpha`` of
``E_S`` against ``S`` over the last three windows (taken in [0.1, 0.5]) and predicts the current
error as ``mean(E_S) (S / N)^alpha``, times ``scale`` and ``2^(k (1/2 - alpha))``. Each
trace's compared distance comes from its ``raw_distance`` (stopping study) or from its
multiplier ``scale`` and the mean counts' ``sqrt(S / M)`` (scene study, approximate where the
counts are adaptive).

Per scene and allocation it prints first, at each run's recorded stop, the spread of the log of
the recorded estimates since a quarter of its spp about their fitted power law, the RMS of their
relative standard errors, and what of the spread these do not explain (medians over the runs).
Then, over the updates whose true distance lies within
[0.9, 1.2] times the threshold, the median and 5th percentile of estimate / true distance of
the recorded estimate and of the window estimate (scale 1, k 0); then for each scale and k
the replayed false stops, the median spp at stop over the oracle spp and, in brackets, the runs
whose replayed stop lies past the trace (counted at the trace's end).
"""

from __future__ import annotations

import argparse
import collections
import itertools
import json
import math
import sys

import numpy as np

from rate_replay import snapshot_spp

from monitor.stopping.rule import StopRule

WINDOWS = 3


def window_estimates(row):
    """Per update with a compared snapshot: ``(trace entry, window estimate, its stderr, alpha or None)``,
    at scale 1 and k 0."""
    windows = collections.OrderedDict()  # snapshot spp -> the E_S of its updates
    for t, s in zip(row["trace"], snapshot_spp(row["trace"])):
        if t["distance"] is None or s is None:
            continue
        n = t["spp"]
        f = t["distance"] / t["raw_distance"] if "raw_distance" in t else t["scale"] * math.sqrt(s / (n - s))
        windows.setdefault(s, []).append(t["distance"] / f / math.sqrt(1 - s / n))
        last = list(windows)[-WINDOWS:]
        if len(last) < 2:
            yield t, None, None, None
            continue
        alpha = -float(np.polyfit(np.log(last), np.log([np.mean(windows[k]) for k in last]), 1)[0])
        g = (s / n) ** min(max(alpha, 0.1), 0.5)
        yield t, float(np.mean(windows[s])) * g, t["stderr"] / f / math.sqrt(1 - s / n) * g, alpha


def scatter(row):
    """At the recorded stop: ``(s, e, excess)``, the residual spread of log estimate against log spp about
    their least-squares line over the updates since a quarter of the stop's spp, their RMS relative
    standard error and ``sqrt(max(s^2 - e^2, 0))``."""
    kept = [t for t in row["trace"] if t["distance"] and row["stop_spp"] / 4 <= t["spp"] <= row["stop_spp"]]
    if len(kept) < 4:
        return np.nan, np.nan, np.nan
    x = np.log([t["spp"] for t in kept])
    y = np.log([t["distance"] / (t.get("scale") or 1.0) for t in kept])
    residual = y - np.polyval(np.polyfit(x, y, 1), x)
    s2 = float((residual**2).sum() / (len(kept) - 2))
    e2 = float(np.mean([(t["stderr"] / t["distance"]) ** 2 for t in kept]))
    return math.sqrt(s2), math.sqrt(e2), math.sqrt(max(s2 - e2, 0.0))


def replay(row, scale, k):
    """``(spp, true distance)`` at the window estimate's converged stop, or None past the trace."""
    rule = StopRule(threshold=row["threshold"], patience=row["patience"], confidence=row["confidence"])
    streak = 0
    for t, est, se, alpha in window_estimates(row):
        if est is None:
            continue
        c = scale * 2 ** (k * (0.5 - min(max(alpha, 0.1), 0.5)))
        verdict = rule.decide(est * c, se * c, spp=t["spp"], streak=streak, falling=alpha > 0)
        streak = verdict.streak
        if verdict.stop and verdict.reason == "converged":
            return t["spp"], t["true_distance"]
    return None


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", nargs="+", help="runs.jsonl files of scene or stopping studies")
    ap.add_argument("--scales", type=float, nargs="+", default=[1.0, 1.05])
    ap.add_argument("--k", type=float, nargs="+", default=[0.0])
    args = ap.parse_args()
    by = collections.defaultdict(list)
    for path in args.runs:
        with open(path) as f:
            for line in f:
                r = json.loads(line)
                method = r.get("method", "monitor-" + r.get("allocation", ""))
                if method.startswith("monitor") and r.get("policy") == "previous" and r.get("oracle_spp"):
                    by[(r.get("scene", "cornell-box (stopping study)"), method[len("monitor-"):])].append(r)
    for key, group in sorted(by.items()):
        spread = np.median([scatter(r) for r in group], axis=0)
        print(f"{key[0]} {key[1]}: at the stop, spread about the fit {spread[0]:.3f}, relative stderr {spread[1]:.3f}, "
              f"unexplained {spread[2]:.3f}")
    for key, group in sorted(by.items()):
        near = np.array([(t["distance"] / t["true_distance"], est / t["true_distance"])
                         for r in group for t, est, _, _ in window_estimates(r)
                         if est is not None and 0.9 <= t["true_distance"] / r["threshold"] <= 1.2])
        if near.size:
            print(f"{key[0]} {key[1]}: near the threshold, estimate / true: recorded median {np.median(near[:, 0]):.2f} "
                  f"p5 {np.percentile(near[:, 0], 5):.2f}; window median {np.median(near[:, 1]):.2f} "
                  f"p5 {np.percentile(near[:, 1], 5):.2f} ({len(near)} updates)")
    for scale, k in itertools.product(args.scales, args.k):
        cells = []
        for (scene, method), group in sorted(by.items()):
            false, ratios, past = 0, [], 0
            for r in group:
                oracle = r.get("oracle_interpolated") or r["oracle_spp"]
                got = replay(r, scale, k)
                if got is None:
                    past += 1
                    got = (r["trace"][-1]["spp"], None)
                else:
                    false += got[1] >= r["threshold"]
                ratios.append(got[0] / oracle)
            cells.append(f"{scene} {method} {false}/{len(group)} false, {np.median(ratios):.2f} ({past} past)")
        print(f"scale {scale:g}, k {k:g}: " + "; ".join(cells))
    return 0


if __name__ == "__main__":
    sys.exit(main())
