"""Why spp at stop / oracle spp is far above 1 where a scene converges slowly: a scene study's traces.

    python benchmarks/stop_margin.py OUT/runs.jsonl [OUT2/runs.jsonl ...] [--target 1.3]

Near the threshold T the true distance falls like ``spp^-alpha``, so a stop whose true distance
is ``m T`` lies ``m^(-1/alpha)`` times the oracle spp away: the margin the stop keeps below the
threshold is raised to the power ``1/alpha``. Per scene and monitor method (medians over seeds):

- ``alpha``: the log-log slope of the true distance between half and twice the oracle spp;
- ``true / T at stop`` (``m``) and the ``stop / oracle`` it gives, ``m^(-1/alpha)``, beside the
  observed one;
- ``m for target``: the margin a ``--target`` stop / oracle allows, ``target^(-alpha)``;
- ``estimate / true``: the median and the 5th percentile, over every pass whose true distance
  lies within 20 % of T, of the monitor's estimate over the true distance;
- ``floor``: the stop / oracle even a calibration made for the scene would give, its estimate
  scaled so that the 5th percentile reads the truth (a stop is false in about 5 % of passes
  near T): the median stop's margin is then ``p5 / median``, so ``(median / p5)^(1/alpha)``.
  The spread of the estimate, not its bias, is what one global setting cannot take away.
"""

from __future__ import annotations

import argparse
import collections
import json
import statistics
import sys

import numpy as np

MONITORS = ("monitor-adaptive", "monitor-uniform")


def true_slope(trace, oracle: float) -> float | None:
    """The log-log slope (negated) of the true distance over the passes in [oracle / 2, 2 oracle]."""
    points = [(t["spp"], t["true_distance"]) for t in trace
              if t.get("true_distance") and oracle / 2 <= t["spp"] <= 2 * oracle and t["true_distance"] > 0]
    if len(points) < 3:
        return None
    x, y = np.log([p[0] for p in points]), np.log([p[1] for p in points])
    return float(-np.polyfit(x, y, 1)[0])


def rows(paths):
    by = collections.defaultdict(list)
    for path in paths:
        with open(path) as f:
            for line in f:
                r = json.loads(line)
                if r.get("method") in MONITORS and r.get("stop_true") is not None and r.get("oracle_spp"):
                    by[(r["scene"], r["method"])].append(r)
    return by


def summary(runs, target: float) -> dict | None:
    T = runs[0]["threshold"]
    alphas = [a for r in runs if (a := true_slope(r["trace"], r["oracle_spp"])) is not None and a > 0]
    if not alphas:
        return None
    alpha = statistics.median(alphas)
    m = statistics.median(r["stop_true"] / T for r in runs)
    near = [t["distance"] / t["true_distance"] for r in runs for t in r["trace"]
            if t.get("distance") is not None and t.get("true_distance") and abs(t["true_distance"] / T - 1) <= 0.2]
    p5, med = (float(np.percentile(near, q)) for q in (5, 50)) if near else (float("nan"),) * 2
    return {"runs": len(runs), "alpha": alpha, "m": m, "predicted": m ** (-1 / alpha),
            "observed": statistics.median(r["stop_over_oracle"] for r in runs),
            "m_target": target ** (-alpha), "p5": p5, "median": med, "floor": (med / p5) ** (1 / alpha),
            "false": sum(bool(r["false_stop"]) for r in runs)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", help="a scene study's runs.jsonl")
    ap.add_argument("--target", type=float, default=1.3, help="the stop / oracle asked (default 1.3)")
    args = ap.parse_args(argv)
    print("| scene | method | runs (false) | alpha | true / T at stop | stop / oracle it gives | observed "
          f"| m for {args.target:g} | estimate / true, median (p5) | floor |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for (scene, method), runs in sorted(rows(args.runs).items()):
        s = summary(runs, args.target)
        if s is None:
            continue
        print(f"| {scene} | {method} | {s['runs']} ({s['false']}) | {s['alpha']:.2f} | {s['m']:.3f} | "
              f"{s['predicted']:.2f} | {s['observed']:.2f} | {s['m_target']:.3f} | {s['median']:.3f} ({s['p5']:.3f}) | {s['floor']:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
