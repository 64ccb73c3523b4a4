"""Time the colour-dispersion maps (paper Section V-C) at 512 x 512.

Not a test. The pair is a smooth Cornell-box-like picture (red and green walls, grey
boxes, a lit ceiling, soft shading) under Monte-Carlo-like noise (standard deviation
proportional to the square root of the signal) drawn twice with different seeds, so
windows hold both flat and noisy areas and both branches of the Fisher distance.

Usage::

    PYTHONPATH=. python benchmarks/bench_dispersion.py [--size 512] [--runs 3] [--window 10] [--llab]

``--llab`` also times the full LLAB distance map (``monitor.distance.distance_map``)
on the same pair, when that module exists.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from monitor import dispersion as D


def cornell_like(size: int) -> np.ndarray:
    """A smooth synthetic Cornell-box picture, linear sRGB, white about 1."""
    yy, xx = (np.mgrid[0:size, 0:size] + 0.5) / size
    img = np.empty((size, size, 3))
    img[:] = (0.7, 0.7, 0.7)
    img[xx < 0.2] = (0.63, 0.06, 0.04)  # red wall
    img[xx > 0.8] = (0.14, 0.45, 0.09)  # green wall
    img[yy < 0.12] = (0.9, 0.9, 0.9)  # ceiling
    box = (xx > 0.3) & (xx < 0.5) & (yy > 0.45) & (yy < 0.85)
    img[box] = (0.55, 0.55, 0.55)
    tall = (xx > 0.55) & (xx < 0.72) & (yy > 0.3) & (yy < 0.8)
    img[tall] = (0.6, 0.6, 0.6)
    shade = 0.35 + 0.65 * np.exp(-(((xx - 0.5) / 0.45) ** 2 + ((yy - 0.1) / 0.7) ** 2))
    return img * shade[..., None]


def noisy(img: np.ndarray, spp: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return img + np.sqrt(img / spp) * rng.standard_normal(img.shape)


def median_time(fn, runs: int) -> float:
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--window", type=int, default=D.DEFAULT_WINDOW)
    ap.add_argument("--llab", action="store_true", help="also time the full LLAB distance map")
    args = ap.parse_args()

    base = cornell_like(args.size)
    ref, test = noisy(base, 16384, seed=1), noisy(base, 4096, seed=2)
    w = args.window
    D.local_std(ref[:16, :16], window=w)  # warm-up (imports)
    rows = [
        ("local_std (one image)", lambda: D.local_std(ref, window=w)),
        ("klt (one image)", lambda: D.klt(ref, window=w)),
        ("fisher (pair)", lambda: D.fisher(ref, test, window=w)),
        ("nmse (pair)", lambda: D.nmse(ref, test, window=w)),
        ("dispersion_maps (all four, both images)", lambda: D.dispersion_maps(ref, test, window=w)),
    ]
    if args.llab:
        try:
            from monitor import distance
        except ImportError:
            print("monitor.distance is not available; skipping the LLAB map")
        else:
            def llab():
                return distance.distance_map(ref, test, fov_x=39.3077, white_luminance=1.0)

            rows.append(("LLAB full distance map", llab))

    print(f"dispersion maps, {args.size} x {args.size}, window {w}, median of {args.runs} runs")
    print(f"{'map':<42} {'seconds':>8}")
    for name, fn in rows:
        print(f"{name:<42} {median_time(fn, args.runs):8.3f}")
    m = D.dispersion_maps(ref, test, window=w)
    flat = float(((m.sigma_ref**2 <= D.EPSILON) & (m.sigma_test**2 <= D.EPSILON)).mean())
    print(f"(share of centres in the Fisher |mu1 - mu2| branch: {flat:.2f})")


if __name__ == "__main__":
    main()
