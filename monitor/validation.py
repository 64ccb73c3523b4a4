"""Argument checks shared by the public functions: one-line errors that name the value and the fix."""

from __future__ import annotations

import math

import numpy as np


def check_choice(value, choices, name: str):
    """``value`` if it is one of ``choices``, else a ValueError listing them."""
    if value not in choices:
        raise ValueError(f"{name} must be one of {', '.join(choices)}, got {value!r}")
    return value


def is_number(value, *, integer: bool = False) -> bool:
    """Whether ``value`` is a finite real number (an integer with ``integer``), numpy's included, bools not."""
    ok_type = (int, np.integer) if integer else (int, float, np.integer, np.floating)
    return not isinstance(value, bool) and isinstance(value, ok_type) and math.isfinite(value)


def check_number(name: str, value, *, low=None, allow_none: bool = False, integer: bool = False,
                 low_inclusive: bool = True):
    """``value`` as a float (an int with ``integer``), or a one-line ValueError naming it and its bound."""
    if value is None and allow_none:
        return None
    if not is_number(value, integer=integer):
        kind = "an integer" if integer else "a finite number"
        raise ValueError(f"{name} must be {kind}, got {value!r}")
    if low is not None and (value < low or (value == low and not low_inclusive)):
        bound = ">=" if low_inclusive else ">"
        raise ValueError(f"{name} must be {bound} {low}, got {value}")
    return int(value) if integer else float(value)
