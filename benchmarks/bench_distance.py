"""Time the full map, the global distance and the quadtree against FLIP-LDR.

    python benchmarks/bench_distance.py [--sizes 512 1024] [--repeats 3] [--peak-4k]
                                        [--save-pairs DIR | --pairs DIR]

Each size renders one Cornell box pair (16 vs 256 spp), then times, side by
side in one run: the full distance map (mean pooling), the Monte Carlo global
distance (n = 2000), the adaptive quadtree map, and FLIP's LDR evaluation of
the tone-mapped pair (PyPI flip-evaluator). Medians of ``--repeats`` runs after
one warm-up (kernel compilation is reported separately). ``--peak-4k`` measures
the peak resident memory of a 3840x2160 comparison in a fresh process.

``--save-pairs DIR`` writes each rendered pair as ``DIR/pair<size>.npz`` (XYZ,
the tone-mapped 8-bit images FLIP sees, ids, fov, white); ``--pairs DIR`` times
those instead of rendering, so the benchmark runs where Mitsuba and
colour-science are not installed (a GPU machine: ``benchmarks/device_check.sh``).
The backend is Dr.Jit's CUDA one where a GPU is usable, else LLVM.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from common import CORNELL_FOV_X, cornell_pair, median_time


def rendered_pair(res: int) -> dict:
    """The Cornell pair of :func:`common.cornell_pair` in XYZ, with the 8-bit images FLIP sees."""
    from monitor.colour import to_xyz
    from monitor.display import tonemap

    ref, test, ids, white = cornell_pair(res)
    return {
        "ref": to_xyz(ref, white_luminance=1.0).astype(np.float32) / 100.0,
        "test": to_xyz(test, white_luminance=1.0).astype(np.float32) / 100.0,
        "ids": ids, "white": white, "fov_x": CORNELL_FOV_X,
        "ref8": tonemap(ref), "test8": tonemap(test),
    }


def bench(pair: dict, repeats: int) -> dict:
    import flip_evaluator as flip

    from monitor.backend import backend
    from monitor.distance import Comparison

    ref, test, ids, white, fov = pair["ref"], pair["test"], pair["ids"], float(pair["white"]), float(pair["fov_x"])
    res = ref.shape[1]
    opts = dict(ids=ids, fov_x=fov, white_luminance=white, colour_space="xyz")
    t0 = time.perf_counter()
    cmp = Comparison(ref, test, **opts)
    prepare = time.perf_counter() - t0
    t0 = time.perf_counter()
    cmp.global_distance(n=16)  # compiles the kernel once
    compile_s = time.perf_counter() - t0
    t_full, full = median_time(cmp.full_map, repeats)
    t_glob, glob = median_time(lambda: cmp.global_distance(n=2000, seed=1), repeats)
    t_prep_glob, _ = median_time(lambda: Comparison(ref, test, **opts).global_distance(n=2000), repeats)
    t_quad, quad = median_time(cmp.adaptive_map, repeats)
    r8 = np.asarray(pair["ref8"]).astype(np.float32) / 255.0
    t8 = np.asarray(pair["test8"]).astype(np.float32) / 255.0
    t_flip, _ = median_time(lambda: flip.evaluate(r8, t8, "LDR"), repeats)
    return {
        "size": res, "backend": backend(), "prepare_s": prepare, "compile_s": compile_s, "full_s": t_full, "global_s": t_glob,
        "prepare_plus_global_s": t_prep_glob, "quadtree_s": t_quad, "flip_ldr_s": t_flip,
        "full_over_flip": t_full / t_flip, "global_over_full": t_glob / t_full,
        "quadtree_over_full": t_quad / t_full, "full_mean": full.mean, "global_mean": glob.mean,
        "global_stderr": glob.stderr, "quadtree_mean": quad.mean, "quadtree_leaves": len(quad.leaves),
        "quadtree_evaluated_fraction": quad.evaluated / (res * res),
    }


def peak_4k() -> dict:
    code = r"""
import resource, numpy as np, json
from monitor.distance import Comparison
rng = np.random.default_rng(0)
h, w = 2160, 3840
ref = rng.random((h, w, 3), dtype=np.float32)
test = np.clip(ref + 0.05 * rng.standard_normal((h, w, 3), dtype=np.float32), 0, None)
ids = (np.arange(w)[None, :] // 480 + 8 * (np.arange(h)[:, None] // 540)).astype(np.uint32)
cmp = Comparison(ref, test, ids=ids, fov_x=39.3077, white_luminance=1.0)
g = cmp.global_distance(n=2000)
# One full-map chunk: the full map runs chunk by chunk, so this is its peak too.
cmp.dist(np.arange(1 << 16))
print(json.dumps({"peak_rss_gib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20,
                  "global_mean": g.mean}))
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="+", default=[512, 1024])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--peak-4k", action="store_true")
    where = ap.add_mutually_exclusive_group()
    where.add_argument("--save-pairs", metavar="DIR", help="also write each rendered pair to DIR/pair<size>.npz")
    where.add_argument("--pairs", metavar="DIR", help="time the pairs saved in DIR instead of rendering")
    args = ap.parse_args()
    rows = []
    for size in args.sizes:
        if args.pairs:
            path = Path(args.pairs) / f"pair{size}.npz"
            if not path.exists():
                ap.error(f"{path} does not exist; make it with --save-pairs {args.pairs} on a machine with Mitsuba")
            pair = dict(np.load(path))
        else:
            pair = rendered_pair(size)
            if args.save_pairs:
                Path(args.save_pairs).mkdir(parents=True, exist_ok=True)
                np.savez(Path(args.save_pairs) / f"pair{size}.npz", **pair)
        rows.append(bench(pair, args.repeats))
    cols = ["size", "backend", "full_s", "global_s", "prepare_plus_global_s", "quadtree_s", "flip_ldr_s",
            "full_over_flip", "global_over_full", "quadtree_over_full", "full_mean", "global_mean",
            "quadtree_mean"]
    print("| " + " | ".join(cols) + " |")
    print("|" + "---|" * len(cols))
    for r in rows:
        print("| " + " | ".join(f"{r[c]:.4g}" if isinstance(r[c], float) else str(r[c]) for c in cols) + " |")
    if args.peak_4k:
        print("3840x2160 peak RSS:", json.dumps(peak_4k()))
    print(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
