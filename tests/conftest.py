import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(__file__))
os.environ.setdefault("MPLBACKEND", "Agg")


@pytest.fixture(scope="session")
def jit_backend():
    """Skip when no Dr.Jit backend can run kernels here."""
    from monitor.backend import BackendError, backend

    try:
        return backend()
    except BackendError as e:
        pytest.skip(str(e))


def segmented_pair(h=24, w=32, seed=0, noise=0.05, scale=0.3):
    """A small random pair with blocky ids, in linear sRGB, white luminance 1."""
    rng = np.random.default_rng(seed)
    a = rng.random((h, w, 3)) * scale
    b = np.clip(a + noise * rng.standard_normal((h, w, 3)), 0, None)
    ids = (np.arange(w)[None, :] // 10 + 3 * (np.arange(h)[:, None] // 12)).astype(np.uint32)
    return a, b, ids
