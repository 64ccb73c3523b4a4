"""Argument checks shared by the public functions: one-line errors that name the value and the fix."""

from __future__ import annotations


def check_choice(value, choices, name: str):
    """``value`` if it is one of ``choices``, else a ValueError listing them."""
    if value not in choices:
        raise ValueError(f"{name} must be one of {', '.join(choices)}, got {value!r}")
    return value
