"""Atomic checkpoints of a :class:`~monitor.render.ProgressiveRenderer` plus caller state.

A checkpoint is one uncompressed ``.npz`` file: the renderer's :meth:`state` arrays and
scalars, and ``extra``, a dict the caller owns (the monitor's stopping state, the
render's options) of JSON-able values and numpy arrays at any depth. Each array is its
own ``.npz`` member (:func:`flatten`), the rest one UTF-8 JSON member, so writing costs
about the arrays' bytes. It is written to a temporary file in the same folder, flushed
to disk, then moved over the old one with ``os.replace``, so a render killed at any
moment (SIGKILL, Ctrl-C, power loss) leaves either the previous checkpoint or the new
one, never a mix.
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np

from ..io import write_npz

__all__ = ["CHECKPOINT_FORMAT", "CheckpointError", "save_checkpoint", "load_checkpoint", "flatten", "unflatten"]

#: Stored in every checkpoint; a file with another value is refused.
CHECKPOINT_FORMAT = "monitor.render.checkpoint/2"
#: The key of the placeholder :func:`flatten` leaves where an array was.
ARRAY_KEY = "__npz_member__"
_PREFIX = "extra."


class CheckpointError(ValueError):
    """A checkpoint that does not exist or cannot be read; the message names the file."""


def flatten(value, arrays: dict):
    """``value`` with every numpy array moved into ``arrays`` (name -> array) and a placeholder left.

    The result is JSON-able when ``value`` is, arrays apart; :func:`unflatten` undoes it.
    """
    if isinstance(value, np.ndarray):
        name = f"{_PREFIX}{len(arrays)}"
        arrays[name] = value
        return {ARRAY_KEY: name}
    if isinstance(value, dict):
        return {k: flatten(v, arrays) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [flatten(v, arrays) for v in value]
    return value


def unflatten(value, arrays: dict):
    """:func:`flatten`'s ``value`` with its placeholders replaced by the arrays they name."""
    if isinstance(value, dict):
        if set(value) == {ARRAY_KEY}:
            return arrays[value[ARRAY_KEY]]
        return {k: unflatten(v, arrays) for k, v in value.items()}
    if isinstance(value, list):
        return [unflatten(v, arrays) for v in value]
    return value


def save_checkpoint(path, renderer, extra: dict | None = None) -> Path:
    """Write ``renderer.state()`` and ``extra`` to ``path`` atomically.

    Parameters
    ----------
    path : str or Path
        Destination file (any suffix; ``.npz`` is customary). Parent folders are created.
    renderer : ProgressiveRenderer
    extra : dict, optional
        Caller state: JSON-serialisable values and numpy arrays, returned by
        :func:`load_checkpoint` with the same structure (tuples come back as lists).

    Returns
    -------
    Path
        ``path``.
    """
    arrays = {name: np.asarray(value) for name, value in renderer.state().items()}
    stored: dict = {}
    try:
        extra_json = json.dumps(flatten({} if extra is None else extra, stored), allow_nan=True)
    except (TypeError, ValueError) as e:
        raise ValueError(f"checkpoint extra must be JSON-serialisable apart from numpy arrays: {e}") from None
    arrays.update(stored)
    arrays["extra"] = np.frombuffer(extra_json.encode(), dtype=np.uint8)
    arrays["format"] = np.array(CHECKPOINT_FORMAT)
    return write_npz(path, arrays)


def load_checkpoint(path) -> tuple[dict, dict]:
    """Read a checkpoint written by :func:`save_checkpoint`.

    Returns
    -------
    state : dict
        For :meth:`ProgressiveRenderer.load_state`: arrays, and ``pass_index``, ``seed``,
        ``width``, ``height`` as ints.
    extra : dict
        The caller's dict, its arrays restored.

    Raises
    ------
    CheckpointError
        Missing, truncated or foreign file, or one written by another checkpoint format.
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
    found = str(arrays.pop("format", ""))
    if found != CHECKPOINT_FORMAT:
        if found.startswith(CHECKPOINT_FORMAT.rsplit("/", 1)[0] + "/"):
            raise CheckpointError(
                f"checkpoint {path} was written by another version of monitor ({found}, this one reads "
                f"{CHECKPOINT_FORMAT}) and cannot be resumed; render again (--force)"
            )
        raise CheckpointError(f"{path} is not a monitor checkpoint (format {CHECKPOINT_FORMAT!r})")
    stored = {name: arrays.pop(name) for name in list(arrays) if name.startswith(_PREFIX)}
    extra = unflatten(json.loads(arrays.pop("extra").tobytes().decode()), stored)
    state = {
        name: (int(value) if value.ndim == 0 else value) for name, value in arrays.items()
    }
    return state, extra
