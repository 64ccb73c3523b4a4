"""Measure the paper's Section V-D claim and the quadtree's mean (Section VI-B-3).

    python benchmarks/mc_claim.py [--seeds 100] [--n 2000] [--pairs bundled cornell512]

For each image pair: the full-map mean; over ``--seeds`` seeds, the share of
global distances (n pixels) within 2% of it, and within 1.96 standard errors;
and the adaptive map's area-weighted mean against the full mean.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from common import CORNELL_FOV_X, cornell_pair

DATA = Path(__file__).resolve().parents[1] / "monitor" / "data"


def load_pair(name: str):
    from monitor.io import read_exr

    if name == "bundled":
        ref, test = read_exr(DATA / "cornell-1024spp.exr"), read_exr(DATA / "cornell-16spp.exr")
        return "bundled 128x128, 16 vs 1024 spp", ref.rgb, test.rgb, ref.shape_ids, ref.white_luminance
    res, spp = {"cornell512": (512, 16), "cornell512-64": (512, 64)}[name]
    ref, test, ids, white = cornell_pair(res, spp_test=spp, spp_ref=1024)
    return f"Cornell box {res}x{res}, {spp} vs 1024 spp", ref, test, ids, white


def measure(name: str, seeds: int, n: int) -> dict:
    from monitor.distance import Comparison

    label, ref, test, ids, white = load_pair(name)
    cmp = Comparison(ref, test, ids=ids, fov_x=CORNELL_FOV_X, white_luminance=white)
    full = cmp.full_map()
    values = full.map[np.isfinite(full.map)]
    out = {"pair": label, "full_mean": full.mean, "cv_of_dist": float(values.std() / values.mean()),
           "seeds": seeds, "n": n,
           "n_for_2pct_at_95": int(np.ceil((1.96 * values.std() / (0.02 * values.mean())) ** 2))}
    for sampling in ("uniform", "stratified"):
        g = [cmp.global_distance(n=n, seed=s, sampling=sampling) for s in range(seeds)]
        means = np.array([x.mean for x in g])
        errs = np.array([x.stderr for x in g])
        rel = np.abs(means - full.mean) / full.mean
        out[sampling] = {
            "within_2pct": float(np.mean(rel <= 0.02)),
            "within_1.96_stderr": float(np.mean(np.abs(means - full.mean) <= 1.96 * errs)),
            "max_rel_error": float(rel.max()), "median_rel_error": float(np.median(rel)),
        }
    quad = cmp.adaptive_map()
    return {
        **out,
        "quadtree_mean": quad.mean, "quadtree_rel_error": abs(quad.mean - full.mean) / full.mean,
        "quadtree_leaves": len(quad.leaves), "quadtree_evaluated": quad.evaluated,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=100)
    ap.add_argument("--n", type=int, default=2000)
    ap.add_argument("--pairs", nargs="+", default=["bundled", "cornell512"])
    args = ap.parse_args()
    for p in args.pairs:
        print(json.dumps(measure(p, args.seeds, args.n)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
