"""Shared helpers of the benchmark scripts (not tests)."""

from __future__ import annotations

import statistics
import time

import numpy as np

CORNELL_FOV_X = 39.3077


def cornell_pair(res: int, spp_test: int = 16, spp_ref: int = 256, seed: int = 0):
    """A low/high-spp Cornell box pair (linear sRGB), its ids and the white luminance."""
    import mitsuba as mi

    from monitor.backend import variant
    from monitor.colour import luminance

    if mi.variant() is None:
        mi.set_variant(variant())
    d = mi.cornell_box()
    d["sensor"]["film"].update(width=res, height=res, rfilter={"type": "box"})
    scene = mi.load_dict(d, optimize=False)
    test = np.array(mi.render(scene, spp=spp_test, seed=seed + 1))
    ref = np.array(mi.render(scene, spp=spp_ref, seed=seed + 2))
    white = float(luminance(np.array([18.387, 13.9873, 6.75357])))
    try:
        from monitor.render.ids import shape_ids

        ids, _ = shape_ids(scene)
    except ImportError:
        ids = None
    return ref, test, ids, white


def median_time(fn, repeats: int = 3):
    """Median wall time of ``fn()`` over ``repeats`` runs, and its last result."""
    times, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out
