"""Atomic checkpoints of a :class:`~monitor.render.ProgressiveRenderer` plus caller state.

A checkpoint is one ``.npz`` file: the renderer's :meth:`state` arrays and scalars, and
``extra``, a JSON-able dict the caller owns (the monitor's stopping state, the render's
options). It is written to a temporary file in the same folder, flushed to disk, then
moved over the old one with ``os.replace``, so a render killed at any moment (SIGKILL,
Ctrl-C, power loss) leaves either the previous checkpoint or the new one, never a mix.
"""

from __future__ import annotations

import json
import os
import zipfile
from pathlib import Path

import numpy as np

from ..io import atomic_path

__all__ = ["CHECKPOINT_FORMAT", "CheckpointError", "save_checkpoint", "load_checkpoint"]

#: Stored in every checkpoint; a file with another value is refused.
CHECKPOINT_FORMAT = "monitor.render.checkpoint/1"


class CheckpointError(ValueError):
    """A checkpoint that does not exist or cannot be read; the message names the file."""


def save_checkpoint(path, renderer, extra: dict | None = None) -> Path:
    """Write ``renderer.state()`` and ``extra`` to ``path`` atomically.

    Parameters
    ----------
    path : str or Path
        Destination file (any suffix; ``.npz`` is customary). Parent folders are created.
    renderer : ProgressiveRenderer
    extra : dict, optional
        JSON-serialisable caller state, returned as is by :func:`load_checkpoint`.

    Returns
    -------
    Path
        ``path``.
    """
    try:
        extra_json = json.dumps({} if extra is None else extra)
    except (TypeError, ValueError) as e:
        raise ValueError(f"checkpoint extra must be JSON-serialisable: {e}") from None
    arrays = {name: np.asarray(value) for name, value in renderer.state().items()}
    arrays["extra"] = np.array(extra_json)
    arrays["format"] = np.array(CHECKPOINT_FORMAT)
    path = Path(path)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:  # a file object: np.savez would append ".npz" to a name
            np.savez(f, **arrays)
            f.flush()
            os.fsync(f.fileno())
    return path


def load_checkpoint(path) -> tuple[dict, dict]:
    """Read a checkpoint written by :func:`save_checkpoint`.

    Returns
    -------
    state : dict
        For :meth:`ProgressiveRenderer.load_state`: arrays, and ``pass_index``, ``seed``,
        ``width``, ``height`` as ints.
    extra : dict
        The caller's dict.

    Raises
    ------
    CheckpointError
        Missing, truncated or foreign file.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} does not exist; check the render folder")
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {name: data[name] for name in data.files}
    except (ValueError, OSError, EOFError, zipfile.BadZipFile) as e:
        raise CheckpointError(
            f"checkpoint {path} is not readable ({' '.join(str(e).split())}); delete it and restart"
        ) from None
    if str(arrays.pop("format", "")) != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path} is not a monitor checkpoint (format {CHECKPOINT_FORMAT!r})")
    extra = json.loads(str(arrays.pop("extra")))
    state = {
        name: (int(value) if value.ndim == 0 else value) for name, value in arrays.items()
    }
    return state, extra
