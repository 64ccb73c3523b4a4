"""Where the default render stops at full size, against a high-spp render.

    python benchmarks/stop_check.py [--resolution 512] [--seeds 10] [--reference-spp 1024]
                                    [--samplings stratified uniform] [--centres 2000 ...]

The stopping study (`monitor experiment stopping`) runs at 128 px, where many runs
are cheap; this check runs the default render (``monitor.loop.render_until_converged``: policy
previous, adaptive allocation, 4-spp passes) at a full size for a few seeds and
each way of drawing the monitor's centres, and measures the true distance of the
image it stops on: a 20 000-centre stratified global distance to a reference of
``--reference-spp`` samples, rendered as the study renders its own
(``monitor.experiments.stopping.reference_image``), or ``--reference FILE``.
The reference's own noise raises that distance a little, so a stop counted good
here is good.

``--centres``: the monitor's most centres per update (``RenderSettings.n``; the
paper's global distance is about 2000 pixels), each run for every sampling. The
table also gives each run's wall time to its stop (renderer and monitor, from its
log) and the monitor's share of it: fewer centres cost less per update, and may
stop later.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile

import numpy as np

TRUE_N = 20000


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--resolution", type=int, default=512)
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--reference-spp", type=int, default=1024)
    ap.add_argument("--reference", metavar="FILE", help="reference EXR at --resolution instead of rendering one")
    ap.add_argument("--samplings", nargs="+", choices=("stratified", "uniform"), default=["stratified", "uniform"])
    ap.add_argument("--centres", nargs="+", type=int, default=[2000], metavar="N",
                    help="the monitor's most centres per update, each run in turn (default: 2000)")
    args = ap.parse_args()

    from monitor.distance import Comparison
    from monitor.experiments.stopping import Grid, reference_image
    from monitor.loop import RenderSettings, render_until_converged

    with tempfile.TemporaryDirectory() as tmp:
        grid = Grid(resolution=args.resolution, reference_spp=args.reference_spp, max_spp=args.reference_spp - 1)
        ref = reference_image(tmp, grid, given=args.reference)[0]
    rows = []
    runs = [(sampling, n) for n in args.centres for sampling in args.samplings]
    for sampling, n in runs:
        for seed in range(args.seeds):
            with tempfile.TemporaryDirectory() as tmp:
                res = render_until_converged(RenderSettings(resolution=args.resolution, seed=seed, sampling=sampling, n=n),
                             out_dir=tmp)
            cmp = Comparison(ref.rgb, res.image, ids=ref.shape_ids, fov_x=ref.fov_x, white_luminance=ref.white_luminance)
            true = cmp.global_distance(n=TRUE_N, seed=seed, sampling="stratified")
            f = res.final
            monitor = sum(r["monitor_seconds"] for r in res.records)
            renderer = sum(r["render_seconds"] for r in res.records)
            rows.append({"sampling": sampling, "centres": n, "seed": seed, "stop_spp": f["spp"], "reason": f["reason"],
                         "estimate": f["distance"], "stderr": f["stderr"], "true": true.mean,
                         "true_stderr": true.stderr, "good": bool(true.mean < res.settings.threshold),
                         "render_seconds": renderer, "monitor_seconds": monitor})
            print(f"[{sampling} n {n} seed {seed}] stop {f['spp']:.0f} spp ({f['reason']}), estimate "
                  f"{f['distance']:.3f} +- {f['stderr']:.3f}, true {true.mean:.3f}; monitor {monitor:.2f} s of "
                  f"{renderer + monitor:.1f} s", file=sys.stderr, flush=True)
    print("| sampling | centres | seeds | converged stops | good stops | spp at stop: median [min, max] | true distance "
          "at stop: mean [min, max] | time to stop: median | the monitor's share: median [min, max] |")
    print("|---|---|---|---|---|---|---|---|---|")
    for sampling, n in runs:
        rs = [r for r in rows if (r["sampling"], r["centres"]) == (sampling, n)]
        spp = np.array([r["stop_spp"] for r in rs])
        true = np.array([r["true"] for r in rs])
        wall = np.array([r["render_seconds"] + r["monitor_seconds"] for r in rs])
        share = np.array([r["monitor_seconds"] for r in rs]) / wall
        print(f"| {sampling} | {n} | {len(rs)} | {sum(r['reason'] == 'converged' for r in rs)} | "
              f"{sum(r['good'] for r in rs)} | {np.median(spp):.0f} [{spp.min():.0f}, {spp.max():.0f}] | "
              f"{true.mean():.2f} [{true.min():.2f}, {true.max():.2f}] | {np.median(wall):.1f} s | "
              f"{np.median(share):.1%} [{share.min():.1%}, {share.max():.1%}] |")
    print(json.dumps({"resolution": args.resolution, "reference_spp": args.reference_spp, "runs": rows}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
