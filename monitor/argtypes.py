"""argparse value types shared by ``monitor`` and ``monitor experiment``: one-line errors on bad input."""

from __future__ import annotations

import argparse
import math

__all__ = ["folder", "lag", "non_negative_float", "non_negative_int", "positive_float", "positive_int",
           "resolution", "scene_parameter"]


def _number_type(kind, *, zero: bool = False):
    """An argparse type: a finite ``kind`` above 0 (or at least 0 with ``zero``)."""

    def parse(text):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {kind.__name__}, got {text!r}") from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"must be a finite number, got {text}")
        if value < 0 or (value == 0 and not zero):
            raise argparse.ArgumentTypeError(f"must be {'>= 0' if zero else 'positive'}, got {text}")
        return value

    parse.__name__ = kind.__name__  # argparse names the type in its messages
    return parse


positive_float, positive_int = _number_type(float), _number_type(int)
non_negative_float, non_negative_int = _number_type(float, zero=True), _number_type(int, zero=True)


def folder(text):
    """An output folder: a path whose nearest existing part is a folder this user may write in (a file
    there cannot hold the outputs, and a read-only folder would fail only after the work)."""
    import os
    from pathlib import Path

    if not text:
        raise argparse.ArgumentTypeError("give a folder for the outputs (an empty path is the working folder: "
                                         "write '.' for it)")
    path = Path(text)
    try:
        existing = next((p for p in (path, *path.absolute().parents) if p.exists()), None)
    except PermissionError:  # a folder on the way this user may not look into
        raise argparse.ArgumentTypeError(f"{text} lies in a folder this user may not enter; give a folder you "
                                         "may write in") from None
    if existing is not None and not existing.is_dir():
        what = f"{text} is a file" if existing == path else f"{text} lies in {existing}, which is a file"
        raise argparse.ArgumentTypeError(f"{what}, not a folder; give a folder for the outputs")
    if existing is not None and not os.access(existing, os.W_OK | os.X_OK):
        what = f"{text} is" if existing == path else f"{text} lies in {existing}, which is"
        raise argparse.ArgumentTypeError(f"{what} not writable; give a folder you may write in")
    return text


def lag(text):
    """What policy ``previous`` compares against: ``half`` or a positive number of passes back."""
    if text == "half":
        return text
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected 'half' or a positive number of passes, got {text!r}")
    return value


def scene_parameter(text):
    """A scene file's parameter ``NAME=VALUE`` (``mitsuba -D``), as ``(name, value)``."""
    from monitor.render.scene import SceneError, parse_parameter

    try:
        return parse_parameter(text)
    except SceneError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def resolution(text):
    """A film size ``W`` (square) or ``WxH`` in pixels, as ``(width, height)``."""
    from monitor.render.scene import SceneError, parse_resolution  # no Mitsuba import: --help stays fast

    try:
        return parse_resolution(text)
    except SceneError as e:
        raise argparse.ArgumentTypeError(str(e)) from None
