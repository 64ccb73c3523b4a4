"""Progressive Mitsuba rendering for the convergence monitor.

- :mod:`.scene`: :func:`load_scene` (bundled Cornell box, files, dicts; no mesh
  merging), :func:`camera_fov`, :func:`white_luminance`, :func:`emitter_rgb`.
- :mod:`.ids`: :func:`shape_ids`, the exact primary-ray shape-ID buffer.
- :mod:`.progressive`: :class:`ProgressiveRenderer`, passes with per-pixel budgets,
  split half buffers, bit-identical resume.
- :mod:`.checkpoint`: atomic :func:`save_checkpoint` / :func:`load_checkpoint`.
"""

from .checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from .ids import BACKGROUND, shape_ids
from .progressive import MAX_WAVEFRONT, PASS_SAMPLES, PassRecord, ProgressiveRenderer, pass_seed
from .scene import (
    BUNDLED_SCENE,
    SceneError,
    camera_fov,
    emitter_rgb,
    ensure_variant,
    load_scene,
    uv_grid,
    white_luminance,
)

__all__ = [
    "BACKGROUND",
    "BUNDLED_SCENE",
    "MAX_WAVEFRONT",
    "PASS_SAMPLES",
    "CheckpointError",
    "PassRecord",
    "ProgressiveRenderer",
    "SceneError",
    "camera_fov",
    "emitter_rgb",
    "ensure_variant",
    "load_checkpoint",
    "load_scene",
    "pass_seed",
    "save_checkpoint",
    "shape_ids",
    "uv_grid",
    "white_luminance",
]
