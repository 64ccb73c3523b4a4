"""Where the default render stops at full size, against a high-spp render (issue 3).

    python benchmarks/stop_check.py [--resolution 512] [--seeds 10] [--reference-spp 1024]
                                    [--samplings stratified uniform]

The stopping study (`monitor experiment stopping`) runs at 128 px, where many runs
are cheap; this check runs the default render (``monitor.loop.render``: policy
previous, adaptive allocation, 4-spp passes) at a full size for a few seeds and
each way of drawing the monitor's centres, and measures the true distance of the
image it stops on: a 20 000-centre stratified global distance to a reference of
``--reference-spp`` samples, rendered as the study renders its own
(``monitor.experiments.stopping.reference_image``), or ``--reference FILE``.
The reference's own noise raises that distance a little, so a stop counted good
here is good.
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
    args = ap.parse_args()

    from monitor.distance import Comparison
    from monitor.experiments.stopping import Grid, reference_image
    from monitor.io import read_exr
    from monitor.loop import RenderSettings, render

    with tempfile.TemporaryDirectory() as tmp:
        grid = Grid(resolution=args.resolution, reference_spp=args.reference_spp, max_spp=args.reference_spp - 1)
        ref = read_exr(reference_image(tmp, grid, given=args.reference)[1])
    rows = []
    for sampling in args.samplings:
        for seed in range(args.seeds):
            with tempfile.TemporaryDirectory() as tmp:
                res = render(RenderSettings(resolution=args.resolution, seed=seed, sampling=sampling), out_dir=tmp)
            cmp = Comparison(ref.rgb, res.image, ids=ref.shape_ids, fov_x=ref.fov_x, white_luminance=ref.white_luminance)
            true = cmp.global_distance(n=TRUE_N, seed=seed, sampling="stratified")
            f = res.final
            rows.append({"sampling": sampling, "seed": seed, "stop_spp": f["spp"], "reason": f["reason"],
                         "estimate": f["distance"], "stderr": f["stderr"], "true": true.mean,
                         "true_stderr": true.stderr, "good": bool(true.mean < res.settings.threshold)})
            print(f"[{sampling} seed {seed}] stop {f['spp']:.0f} spp ({f['reason']}), estimate "
                  f"{f['distance']:.3f} +- {f['stderr']:.3f}, true {true.mean:.3f}", file=sys.stderr, flush=True)
    print(f"| sampling | seeds | converged stops | good stops | spp at stop: median [min, max] | true distance at stop: "
          f"mean [min, max] |")
    print("|---|---|---|---|---|---|")
    for sampling in args.samplings:
        rs = [r for r in rows if r["sampling"] == sampling]
        spp = np.array([r["stop_spp"] for r in rs])
        true = np.array([r["true"] for r in rs])
        print(f"| {sampling} | {len(rs)} | {sum(r['reason'] == 'converged' for r in rs)} | {sum(r['good'] for r in rs)} | "
              f"{np.median(spp):.0f} [{spp.min():.0f}, {spp.max():.0f}] | {true.mean():.2f} [{true.min():.2f}, "
              f"{true.max():.2f}] |")
    print(json.dumps({"resolution": args.resolution, "reference_spp": args.reference_spp, "runs": rows}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
