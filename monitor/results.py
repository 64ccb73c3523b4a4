"""The base of every metric result: its resolved parameters and its time."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np


@dataclass(frozen=True)
class Result:
    params: dict
    seconds: float

    def to_dict(self) -> dict:
        """JSON-serialisable summary (no per-pixel arrays)."""
        return {k: v for k, v in asdict(self).items() if not isinstance(v, np.ndarray)}
