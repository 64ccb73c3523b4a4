"""Renderer coupling costs at 512x512: loop throughput and monitor cost per pass.

    python benchmarks/bench_render.py [--resolution 512] [--spp 16] [--repeats 5] [--whole-render]

1. The custom progressive loop (uniform allocation) against ``mi.render`` at the
   same spp, box filter, same scene: throughput ratio (target >= 0.9).
2. The monitor's cost per pass (Monte Carlo global distance plus the allocation
   map, i.e. one ``ConvergenceMonitor.update``) against the render time of one
   4-spp pass (target <= 2%): the median over the first ``--repeats`` updates
   of a render (far from the threshold), each setup run twice with the same
   seeds and timed the second time (the first compiles the kernels).
3. ``--whole-render``: one whole default render (``monitor.loop.render_until_converged``: policy
   previous, adaptive allocation, 4-spp passes) at the same resolution, and the
   monitor's cost over every pass of it, from its log: median, 90th percentile and
   largest ratio to that pass's render time, and the total.
Medians of ``--repeats`` runs, measured side by side in one process (the two
renders of item 1 alternated).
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
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--whole-render", action="store_true")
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
    # Alternated, so that a drift in the machine's speed hits both alike.
    pairs = [(median_time(ours, 1)[0], median_time(theirs, 1)[0]) for _ in range(args.repeats)]
    t_ours, t_mi = (float(np.median(v)) for v in zip(*pairs))

    r4 = ProgressiveRenderer(resolution=args.resolution, seed=1)
    r4.render_pass(4)
    t_pass4, _ = median_time(lambda: r4.render_pass(4), args.repeats)
    rows = {}
    for name, make_alloc in (("global only", lambda: None), ("global + quadtree allocation", lambda: Allocator(seed=0))):
        # Twice the same passes (same seeds): the first compiles every kernel variant they meet.
        for timed in (False, True):
            r = ProgressiveRenderer(resolution=args.resolution, seed=2)
            mon = ConvergenceMonitor(policy="previous", fov_x=r.fov_x, fov_y=r.fov_y, ids=r.ids,
                                     white_luminance=r.white_luminance, allocation=make_alloc(), pass_spp=4,
                                     max_spp=1e9)
            times = []
            budget = 4
            while len(times) < args.repeats:
                r.render_pass(budget)
                total = r.sum, r.count  # the renderer's accumulation (sum of its halves), not the monitor's work
                t0 = time.perf_counter()
                d = mon.update(*total, copy=False)  # as monitor.loop.render_until_converged calls it
                if np.isfinite(d.distance):  # not the warm-up update, which compares nothing
                    times.append(time.perf_counter() - t0)
                budget = 4 if d.next_budget is None else d.next_budget
        rows[name] = float(np.median(times))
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
    if args.whole_render:
        print(json.dumps(whole_render(args.resolution)))
    return 0


def whole_render(resolution: int) -> dict:
    """The monitor's share of every pass of one default render (from its log)."""
    import tempfile

    from monitor.loop import render_until_converged

    with tempfile.TemporaryDirectory() as tmp:
        res = render_until_converged(out_dir=tmp, resolution=resolution, seed=3)
    recs = res.records
    mon = np.array([r["monitor_seconds"] for r in recs])
    ren = np.array([r["render_seconds"] for r in recs])
    ratio = mon / ren
    out = {
        "resolution": resolution, "passes": len(recs), "stop_spp": recs[-1]["spp"], "reason": recs[-1]["reason"],
        "monitor_over_pass_median": float(np.median(ratio)), "monitor_over_pass_p90": float(np.percentile(ratio, 90)),
        "monitor_over_pass_max": float(ratio.max()), "monitor_total_over_render_total": float(mon.sum() / ren.sum()),
        "monitor_median_s": float(np.median(mon)), "pass_median_s": float(np.median(ren)),
    }
    print(f"whole render {resolution}^2: {out['passes']} passes to {out['stop_spp']:.0f} spp ({out['reason']}); "
          f"monitor / pass: median {out['monitor_over_pass_median']:.1%}, p90 {out['monitor_over_pass_p90']:.1%}, "
          f"max {out['monitor_over_pass_max']:.1%}; total {out['monitor_total_over_render_total']:.1%}")
    return out


if __name__ == "__main__":
    sys.exit(main())
