"""Moving arrays to the device and replaying recorded launches (``dr.freeze``)."""

from __future__ import annotations

import drjit as dr
import numpy as np

from ..backend import jit

#: Byte alignment of the host buffers :func:`launch_input` maps.
ALIGN = 64


def launch_input(kind, a: np.ndarray):
    """``kind`` (a Dr.Jit array type) mapping a copy of ``a`` in a buffer aligned to :data:`ALIGN` bytes.

    A recording of :func:`replay` holds for mapped inputs of one alignment:
    numpy's small buffers vary, and would make every call record anew.
    """
    a = np.asarray(a)
    raw = np.empty(a.nbytes + ALIGN, dtype=np.uint8)
    start = -raw.ctypes.data % ALIGN
    out = raw[start:start + a.nbytes].view(a.dtype)
    out[...] = a.ravel()
    return kind(out)


def sync() -> None:
    """Wait for every launch queued on the device (inputs mapped from host buffers are read by then)."""
    dr.sync_thread()


def to_device(a: np.ndarray):
    """A numeric (H, W[, C]) array as a flat device array (float32, int32, uint32 and int64 as they are, others float64).

    On the CPU backend this may share the numpy buffer: whoever launches on it
    calls :func:`sync` before the caller may overwrite it.
    """
    m = jit()
    a = np.asarray(a)
    kind = {np.dtype(np.float32): m.Float, np.dtype(np.int32): m.Int32, np.dtype(np.uint32): m.UInt32,
            np.dtype(np.int64): m.Int64}.get(a.dtype)
    if kind is not None:
        return kind(np.ascontiguousarray(a).ravel())
    return m.Float64(np.ascontiguousarray(a, dtype=np.float64).ravel())


#: Launches are recorded by dr.freeze and replayed while their inputs keep their types,
#: Python values and mapped memory's alignment (sizes may change), so a call traces no
#: kernel. ``False``: trace every call.
FREEZE = True
#: Recordings kept (least recently used dropped): one per image size, focus width, layout,
#: options and inputs present.
FREEZE_LIMIT = 64
_frozen = dr.freeze(lambda launch, *args: launch(*args), auto_opaque=False, limit=FREEZE_LIMIT,
                    warn_after=1 << 30)


def replay(launch, *args):
    """``launch(*args)`` through its dr.freeze recording (:data:`FREEZE`).

    ``launch`` reads only its arguments: a recording checks those, and would
    replay stale values of arrays it reached any other way.
    """
    return _frozen(launch, *args) if FREEZE else launch(*args)
