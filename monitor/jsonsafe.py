"""Values as plain JSON types, for logs, reports and results files (no numpy import needed)."""

from __future__ import annotations

import math

__all__ = ["jsonable", "number"]


def number(x):
    """A JSON-safe Python number: non-finite floats become None."""
    if x is None:
        return None
    if isinstance(x, (bool, int)) or (hasattr(x, "dtype") and x.dtype.kind in "iu"):
        return int(x)
    x = float(x)
    return x if math.isfinite(x) else None


def jsonable(obj):
    """``obj`` as plain JSON types (numpy scalars and arrays included; non-finite floats as None)."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if hasattr(obj, "tolist"):
        return jsonable(obj.tolist())
    if isinstance(obj, float) or isinstance(obj, int) and not isinstance(obj, bool):
        return number(obj)
    return obj
