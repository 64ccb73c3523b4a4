"""Renderer coupling costs at 512x512 (issue 3): loop throughput and monitor cost per pass.

    python benchmarks/bench_render.py [--resolution 512] [--spp 16] [--repeats 3]

1. The custom progressive loop (uniform allocation) against ``mi.render`` at the
   same spp, box filter, same scene: throughput ratio (target >= 0.9).
2. The monitor's cost per pass (Monte Carlo global distance plus the allocation
   map, i.e. one ``ConvergenceMonitor.update``) against the render time of one
   4-spp pass (target <= 2%).
Medians of ``--repeats`` runs, measured side by side in one process.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from common import median_time


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--resolution", type=int, default=512)
    ap.add_argument("--spp", type=int, default=16)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()

    import mitsuba as mi

    from monitor.allocation import Allocator
    from monitor.render import ProgressiveRenderer
    from monitor.stopping import ConvergenceMonitor

    r = ProgressiveRenderer(resolution=args.resolution, seed=0)

    def ours():
        r.render_pass(args.spp)

    def theirs():
        np.asarray(mi.render(r.scene, integrator=r.integrator, spp=args.spp, seed=r.pass_index))

    ours(), theirs()  # compile both
    t_ours, _ = median_time(ours, args.repeats)
    t_mi, _ = median_time(theirs, args.repeats)

    r4 = ProgressiveRenderer(resolution=args.resolution, seed=1)
    r4.render_pass(4)
    t_pass4, _ = median_time(lambda: r4.render_pass(4), args.repeats)
    rows = {}
    for name, alloc in (("global only", None), ("global + quadtree allocation", Allocator(seed=0))):
        r = ProgressiveRenderer(resolution=args.resolution, seed=2)
        mon = ConvergenceMonitor(policy="previous", fov_x=r.fov_x, fov_y=r.fov_y, ids=r.ids,
                                 white_luminance=r.white_luminance, allocation=alloc, pass_spp=4,
                                 max_spp=1e9)
        times = []
        while len(times) < args.repeats + 1:  # the first measured update also compiles
            r.render_pass(4)
            t0 = time.perf_counter()
            d = mon.update(r.sum, r.count)
            if np.isfinite(d.distance):
                times.append(time.perf_counter() - t0)
        rows[name] = float(np.median(times[1:]))
    out = {
        "variant": mi.variant(), "resolution": args.resolution, "spp": args.spp,
        "loop_s": t_ours, "mi_render_s": t_mi, "throughput_ratio": t_mi / t_ours,
        "pass_4spp_s": t_pass4, **{f"monitor_{k.replace(' ', '_')}_s": v for k, v in rows.items()},
        **{f"monitor_{k.replace(' ', '_')}_over_pass": v / t_pass4 for k, v in rows.items()},
    }
    print(f"| variant | {args.resolution}^2 loop {args.spp} spp | mi.render | throughput ratio | 4-spp pass | "
          "monitor (global) | monitor (global+allocation) | ratios to the pass |")
    print("|---|---|---|---|---|---|---|---|")
    print(f"| {out['variant']} | {t_ours:.3f} s | {t_mi:.3f} s | {out['throughput_ratio']:.3f} | {t_pass4:.3f} s | "
          f"{rows['global only']:.3f} s | {rows['global + quadtree allocation']:.3f} s | "
          f"{rows['global only'] / t_pass4:.1%} / {rows['global + quadtree allocation'] / t_pass4:.1%} |")
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
