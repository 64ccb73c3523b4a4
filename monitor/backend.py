"""Finding a usable Dr.Jit backend before the first kernel runs.

Dr.Jit 1.5's LLVM backend emits ``fminimum``/``fmaximum`` intrinsics that LLVM
15 and 16 cannot select: the first kernel then aborts the whole process. The
check below reads the LLVM version *before* any kernel is traced, so a user gets
a clear error instead of a crash.
"""

from __future__ import annotations

import functools
import os

MIN_LLVM = (17, 0, 0)

#: Mitsuba variants the renderer can use, best first.
VARIANTS = ("cuda_ad_rgb", "llvm_ad_rgb")


class BackendError(RuntimeError):
    """No Dr.Jit backend can run kernels on this machine."""


def _cuda_usable() -> bool:
    if os.environ.get("MONITOR_BACKEND", "").lower() == "llvm":
        return False
    import drjit as dr

    try:
        return bool(dr.has_backend(dr.JitBackend.CUDA))
    except Exception:  # noqa: BLE001 - drjit raises various types without a driver
        return False


def llvm_error() -> str | None:
    """Why the LLVM backend cannot run, or None when it can."""
    import drjit as dr

    try:
        version = tuple(dr.detail.llvm_version())
    except Exception:  # noqa: BLE001
        version = None
    if not version or version == (0, 0, 0) or not dr.has_backend(dr.JitBackend.LLVM):
        return (
            "Dr.Jit found no libLLVM on this machine; install LLVM >= 17 "
            "(Debian: apt-get install libllvm19) or set DRJIT_LIBLLVM_PATH"
        )
    if version < MIN_LLVM:
        v = ".".join(map(str, version))
        return (
            f"Dr.Jit loaded libLLVM {v}, which cannot compile its kernels (needs >= 17); "
            "install a newer one (Debian: apt-get install libllvm19) or point "
            "DRJIT_LIBLLVM_PATH at it"
        )
    return None


@functools.lru_cache(maxsize=None)
def backend() -> str:
    """``"cuda"`` where a CUDA device is usable, else ``"llvm"``; raises BackendError otherwise.

    ``MONITOR_BACKEND=llvm`` forces the CPU backend.
    """
    if _cuda_usable():
        return "cuda"
    err = llvm_error()
    if err is not None:
        raise BackendError(err)
    return "llvm"


def variant() -> str:
    """The Mitsuba variant matching :func:`backend`."""
    return "cuda_ad_rgb" if backend() == "cuda" else "llvm_ad_rgb"


def jit():
    """The Dr.Jit array namespace of the chosen backend (``drjit.llvm`` or ``drjit.cuda``)."""
    import drjit as dr

    b = backend()
    return dr.cuda if b == "cuda" else dr.llvm
