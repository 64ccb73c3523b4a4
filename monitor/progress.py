"""Progress printers shared by the command line and the experiments.

Library code takes a ``progress`` callable and never prints; these are the
callables the command-line front ends pass in.
"""

from __future__ import annotations

import math
import sys
from typing import Callable

__all__ = ["ProgressBar", "StageBars", "pass_line", "run_lines"]


class ProgressBar:
    """``progress(done, total)`` drawn as a one-line text bar on a stream."""

    def __init__(self, stream=None, label="full map", width=30):
        self.stream, self.label, self.width = stream or sys.stderr, label, width
        self._last = -1

    def __call__(self, done, total):
        frac = 1.0 if total <= 0 else min(max(done / total, 0.0), 1.0)
        percent = int(frac * 100)
        if percent == self._last and done < total:
            return  # redraw only when the shown percentage changes
        self._last = percent
        filled = int(frac * self.width)
        bar = "#" * filled + "." * (self.width - filled)
        end = "\n" if done >= total else ""
        self.stream.write(f"\rmonitor: {self.label} [{bar}] {percent:3d}% ({done}/{total}){end}")
        self.stream.flush()


class StageBars:
    """``progress(stage, done, total)``: one :class:`ProgressBar` per stage, labelled with it."""

    def __init__(self, stream=None):
        self.stream = stream or sys.stderr
        self._bars: dict = {}

    def __call__(self, stage, done, total):
        if stage not in self._bars:
            self._bars[stage] = ProgressBar(self.stream, label=stage)
        self._bars[stage](done, total)


def _duration(seconds: float) -> str:
    if seconds < 1:
        return "<1 s"
    if seconds < 90:
        return f"~{seconds:.0f} s"
    return f"~{seconds / 60:.0f} min" if seconds < 5400 else f"~{seconds / 3600:.1f} h"


def pass_line(threshold: float, stream=None, *, max_spp: float | None = None) -> Callable[[dict], None]:
    """``progress(record)``: one line per pass with the spp so far, the distance, the spp it would
    stop at (at most ``max_spp``) and in about how long, at the pace of the passes so far, or
    "under the threshold" once that spp lies behind it (a stop waits on its patience, or, where the
    update went on, on the distance clearing the threshold by its margin of standard errors)."""
    # (spp, elapsed) of the first two passes reported: the pace is taken from the second on, past
    # the first update's kernel compilation
    first: list[tuple[float, float]] = []

    def report(r):
        s = stream or sys.stderr
        d = r.get("distance")
        dist = "   -  " if d is None else f"{d:6.3f} +- {r['stderr']:.3f}"
        eta, spp, elapsed = r.get("eta_spp"), r["spp"], r.get("elapsed")
        text = ""
        if eta is not None and math.isfinite(eta) and eta <= spp:  # a stop "near" a passed spp reads as missed
            text = "  under the threshold" + (", within its error" if r["reason"] == "continue" else "")
        elif eta is not None and math.isfinite(eta):
            eta = eta if max_spp is None else min(eta, max_spp)
            text = f"  stop near {eta:.0f} spp"
            if len(first) == 2 and elapsed is not None and spp > first[1][0] and eta > spp:
                pace = (elapsed - first[1][1]) / (spp - first[1][0])  # seconds per spp
                text += f" (in {_duration(pace * (eta - spp))})"
        if len(first) < 2 and elapsed is not None:
            first.append((spp, elapsed))
        bar = "#" * min(30, int(30 * threshold / d)) if d else ""
        s.write(f"pass {r['pass_index']:3d}  spp {spp:7.1f}  distance {dist}  [{bar:<30}]"
                f"{text}  {r['reason']}\n")
        s.flush()

    return report


def run_lines(describe: Callable[[dict], str], stream=None) -> Callable[[int, int, dict], None]:
    """``progress(done, total, row)`` printing ``[done/total] <describe(row)>`` lines."""

    def report(done, total, row):
        s = stream or sys.stderr
        text = describe(row) if row else "already in runs.jsonl"
        s.write(f"[{done}/{total}] {text}\n")
        s.flush()

    return report
