"""How much can any sample allocation save on a scene? (issues 4 and 19, adaptive vs uniform)

    python benchmarks/allocation_bound.py [--scene NAME] [--reference EXR] [--resolution 128] [--pilots 8] [--seeds 5]

``--scene``: the bundled Cornell box by default, or a scene of ``scenes/`` by name
(``caustics``) or path; ``--reference``: a cached high-spp EXR of it (the scene
study's cache, ``~/.cache/monitor/references/``) instead of rendering one. The viewing is the
tool's default, the display (white 1, channels clipped at 1); ``--viewing
emitter`` for the scene's brightest emitter, unclipped.

The global distance is a mean over centres of a mean of Delta E_L over each
centre's target (Section V-B, V-D). For unbiased noise, pixel q's Delta E_L
falls like ``s_q / sqrt(n_q)``, so the global distance is, to first order,
``G(n) = sum_q c_q / sqrt(n_q)`` with ``c_q = W_q s_q``: ``W_q`` how much of the
mean pixel q's Delta E_L carries (the sum over the centres whose target holds q
of one over that target's size, over the number of centres), ``s_q`` its
per-sample perceptual spread. Minimising the total ``sum n_q`` at a given ``G``
gives ``n_q ~ c_q^(2/3)`` and needs

    (mean c^(2/3))^3 / (mean c)^2

of uniform allocation's samples (1 when ``c`` is constant; the lower bound any
allocation can reach on this scene, to first order).

1. *Model*: ``c_q`` from ``--pilots`` independent uniform 16-spp renders against
   a 4096-spp reference (the pilots' mean per-pixel Delta E_L times ``W_q``), and
   the bound above.
2. *End to end*: the renderer with the static oracle budgets ``n_q ~ c_q^(2/3)``
   (from the pilots; fresh seeds) and with uniform budgets, 4-spp passes, the true
   global distance (n = 2000, the same centres per pass for both) after every
   pass; the spp where it crosses 2.5, interpolated in log-log, medians over
   ``--seeds``. A measured allocation that knows the answer in advance, which no
   adaptive scheme beats by much.
"""

from __future__ import annotations

import argparse
import json
import math
import sys

import numpy as np

THRESHOLD = 2.5


def target_weights(cmp, ids: np.ndarray) -> np.ndarray:
    """``W_q``: sum over centres c whose target holds q of 1 / |target(c)|, over the number of centres."""
    f = cmp.field
    h, w = cmp.shape
    W = np.zeros((h, w))
    for y in range(h):
        y0, y1 = max(y - f.focus_y[0][y], 0), min(y + f.focus_y[1][y], h - 1) + 1
        for x in range(w):
            x0, x1 = max(x - f.focus_x[0][x], 0), min(x + f.focus_x[1][x], w - 1) + 1
            t = ids[y0:y1, x0:x1] == ids[y, x]
            W[y0:y1, x0:x1] += t / t.sum()
    return W / (h * w)


def per_pixel_delta_e(ref: np.ndarray, test: np.ndarray, yb_ref: np.ndarray, yb_test: np.ndarray,
                      viewing) -> np.ndarray:
    """Delta E_L at each pixel, each image under its own Y_b there (equation 2), as ``viewing`` sees them."""
    from monitor import llab
    from monitor.colour import to_xyz

    seen = [img if viewing.clip is None else np.minimum(img, viewing.clip) for img in (ref, test)]
    a = llab.XYZ_to_LLAB(to_xyz(seen[0], white_luminance=viewing.white_luminance), yb_ref)
    b = llab.XYZ_to_LLAB(to_xyz(seen[1], white_luminance=viewing.white_luminance), yb_test)
    return llab.delta_E_L(a, b)


def crossing(spp: list, dist: list, threshold: float = THRESHOLD) -> float:
    """spp where ``dist`` first falls below ``threshold``, interpolated in log-log."""
    for i in range(1, len(dist)):
        if dist[i] < threshold <= dist[i - 1]:
            t = (math.log(threshold) - math.log(dist[i - 1])) / (math.log(dist[i]) - math.log(dist[i - 1]))
            return math.exp(math.log(spp[i - 1]) + t * (math.log(spp[i]) - math.log(spp[i - 1])))
    return float("nan")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", help="a scene of scenes/ by name, or a scene file (default: the bundled box)")
    ap.add_argument("--reference", metavar="EXR", help="a cached reference of the scene at --resolution")
    ap.add_argument("--viewing", choices=("display", "emitter"), default="display")
    ap.add_argument("--resolution", type=int, default=128)
    ap.add_argument("--pilots", type=int, default=8)
    ap.add_argument("--pilot-spp", type=int, default=16)
    ap.add_argument("--reference-spp", type=int, default=4096)
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--max-spp", type=int, default=256)
    args = ap.parse_args()

    from monitor.allocation import stochastic_round
    from monitor.distance import Comparison
    from monitor.experiments.scenes import scene_path
    from monitor.io import read_exr
    from monitor.render import ProgressiveRenderer
    from monitor.viewing import Viewing

    scene = None if args.scene is None else str(scene_path(args.scene))

    def render(spp, seed):
        r = ProgressiveRenderer(scene, resolution=args.resolution, seed=seed)
        left = spp
        while left > 0:
            r.render_pass(min(left, 64))
            left -= min(left, 64)
        return r

    ref_r = render(0 if args.reference else args.reference_spp, 2**31 - 1)
    ref = read_exr(args.reference).rgb if args.reference else ref_r.image()
    ids = ref_r.ids
    viewing = Viewing.display() if args.viewing == "display" else Viewing.emitter(ref_r.white_luminance)
    opts = dict(ids=ids, fov_x=ref_r.fov_x, fov_y=ref_r.fov_y, viewing=viewing)
    H, W_ = ref.shape[:2]
    everywhere = np.arange(H * W_)

    # 1. The model's bound from pilot renders.
    dE = np.zeros((H, W_))
    G_pilot = []
    for k in range(args.pilots):
        test = render(args.pilot_spp, 1000 + k).image()
        cmp = Comparison(ref, test, **opts)
        _, yb1, yb2 = cmp.dist(everywhere, with_background=True)
        dE += per_pixel_delta_e(ref, test, yb1.reshape(H, W_), yb2.reshape(H, W_), viewing) / args.pilots
        G_pilot.append(cmp.global_distance(n=2000, seed=k, sampling="uniform").mean)
    Wq = target_weights(cmp, ids)
    c = Wq * dE
    bound = float(np.mean(c ** (2 / 3)) ** 3 / np.mean(c) ** 2)
    model_G = float(c.sum())

    # 2. End to end: static oracle budgets against uniform, same centres per pass.
    share = c ** (2 / 3)
    share = share / share.mean()
    rng_round = np.random.default_rng(7)
    out = {"uniform": [], "oracle": []}
    for s in range(args.seeds):
        for name in out:
            r = ProgressiveRenderer(scene, resolution=args.resolution, seed=2000 + s)
            spp, dist = [], []
            while not spp or (dist[-1] >= THRESHOLD and spp[-1] < args.max_spp):
                r.render_pass(4 if name == "uniform" else stochastic_round(4 * share, rng_round))
                cmp = Comparison(ref, r.image(), **opts)
                spp.append(float(r.count.mean()))
                dist.append(cmp.global_distance(n=2000, seed=len(spp), sampling="uniform").mean)
            out[name].append(crossing(spp, dist))
    med = {k: float(np.nanmedian(v)) for k, v in out.items()}
    result = {
        "scene": args.scene or "cornell-box", "viewing": args.viewing, "resolution": args.resolution, "pilots": args.pilots, "pilot_spp": args.pilot_spp,
        "reference_spp": args.reference_spp, "model_bound": bound,
        "model_global_at_pilot_spp": model_G, "measured_global_at_pilot_spp": float(np.mean(G_pilot)),
        "c_q_p95_over_median": float(np.percentile(c, 95) / np.median(c)),
        "oracle_spp_uniform": out["uniform"], "oracle_spp_oracle_allocation": out["oracle"],
        "median_uniform": med["uniform"], "median_oracle_allocation": med["oracle"],
        "end_to_end_ratio": med["oracle"] / med["uniform"],
    }
    print(f"model: the best allocation needs {bound:.3f} of uniform's samples "
          f"(first-order G at {args.pilot_spp} spp: {model_G:.3f}, measured {np.mean(G_pilot):.3f}; "
          f"c_q p95/median {result['c_q_p95_over_median']:.2f})")
    print(f"end to end ({args.seeds} seeds): uniform reaches {THRESHOLD} at {med['uniform']:.1f} spp, "
          f"the static oracle allocation at {med['oracle']:.1f} spp: ratio {result['end_to_end_ratio']:.3f}")
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
