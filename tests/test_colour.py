"""monitor/colour.py: the sRGB matrix and transfer function, and no colour-science import on the metric's path."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from monitor import colour

ROOT = Path(__file__).resolve().parents[1]


def test_srgb_matrix_equals_colour_science_to_the_bit():
    # The published IEC 61966-2-1 constant must be the matrix colour-science gives:
    # it feeds every distance, so the two must agree bit for bit, not within a tolerance.
    import colour as colour_science

    want = np.asarray(colour_science.RGB_COLOURSPACES["sRGB"].matrix_RGB_to_XYZ, dtype=np.float64)
    got = colour.to_xyz_matrix("srgb-linear", white_luminance=100.0)
    assert got.dtype == np.float64
    assert got.tobytes() == want.tobytes()


def test_srgb_matrix_is_not_shared():
    # Callers may scale the matrix they get; the module's constant must not change.
    m = colour._matrix("srgb-linear")
    m *= 2.0
    assert colour._matrix("srgb-linear")[0, 0] == 0.4124


def test_no_warning_without_scipy():
    # With SciPy unavailable (None in sys.modules makes its import fail), importing colour.py
    # and converting must print nothing, under -W error, and must not import colour-science.
    code = (
        "import sys; sys.modules['scipy'] = None\n"
        "from monitor import colour\n"
        "m = colour.to_xyz_matrix('srgb-linear', white_luminance=1.0)\n"
        "colour.to_xyz([[0.5, 0.5, 0.5]], white_luminance=1.0)\n"
        "colour.to_srgb_linear([[0.5, 0.5, 0.5]], colour_space='cie-rgb')\n"
        "assert 'colour' not in sys.modules, 'colour-science was imported'\n"
        "print(float(m[1].sum()))\n"
    )
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    res = subprocess.run(
        [sys.executable, "-W", "error", "-c", code],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=60,
    )
    assert res.returncode == 0, res.stderr
    assert res.stderr == ""
    assert abs(float(res.stdout) - 100.0) < 1e-9


def test_srgb_transfer_function_is_colour_sciences():
    from colour.models import eotf_inverse_sRGB, eotf_sRGB

    x = np.linspace(0.0, 1.0, 4097)
    np.testing.assert_allclose(colour.srgb_encode(x), eotf_inverse_sRGB(x), rtol=0, atol=1e-15)
    np.testing.assert_allclose(colour.srgb_decode(x), eotf_sRGB(x), rtol=0, atol=1e-15)
    np.testing.assert_allclose(colour.srgb_decode(colour.srgb_encode(x)), x, rtol=0, atol=1e-15)
    # IEC 61966-2-1's own points: the linear segment's end and mid grey
    assert colour.srgb_decode(0.04045) == 0.04045 / 12.92
    assert colour.srgb_decode(128 / 255) == np.float64(((128 / 255 + 0.055) / 1.055) ** 2.4)
