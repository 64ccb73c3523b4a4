"""monitor: a perceptual convergence monitor for progressive rendering.

Implements Albin, Rougeron, Péroche and Trémeau, "Quality Image Metrics for
Synthetic Images Based on Perceptual Color Differences", IEEE Trans. Image
Processing 11(9), 2002, and couples it to Mitsuba 3.

Nothing heavy is imported here: ``import monitor`` is cheap; the names below
load their modules on first use.
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"

_LAZY = {
    "Comparison": "distance",
    "PreparedImage": "distance",
    "prepare_image": "distance",
    "DistanceMap": "distance",
    "GlobalDistance": "distance",
    "distance_map": "distance",
    "global_distance": "distance",
    "adaptive_map": "distance",
    "AdaptiveMap": "quadtree",
    "XYZ_to_LLAB": "llab",
    "delta_E_L": "llab",
    "to_xyz": "colour",
    "VisualField": "field",
    "BackendError": "backend",
    "dispersion_maps": "dispersion",
    "ConvergenceMonitor": "stopping",
    "Decision": "stopping",
    "StopRule": "stopping",
    "default_scale": "stopping",
    "Allocator": "allocation",
    "RenderSettings": "loop",
    "render_until_converged": "loop",
}

__all__ = sorted(_LAZY) + ["__version__"]


def __getattr__(name):
    if name in _LAZY:
        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module 'monitor' has no attribute {name!r}")
