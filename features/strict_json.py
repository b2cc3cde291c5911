"""Strict JSON for every file the package writes: no ``NaN`` or ``Infinity`` (strict parsers
— browsers, ``jq``, other languages — refuse them), numpy values as plain numbers.

Light on purpose (no numpy import): numpy scalars and arrays are recognised by their
``item`` / ``tolist`` methods.
"""

from __future__ import annotations

import json
import math
from pathlib import Path


def to_strict(obj):
    """``obj`` with non-finite floats as None, numpy values as Python ones, tuples and sets as
    lists and paths as strings, recursively."""
    if isinstance(obj, dict):
        return {str(k): to_strict(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple, set, frozenset)):
        return [to_strict(v) for v in obj]
    if isinstance(obj, bool) or obj is None or isinstance(obj, (int, str)):
        return obj
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, Path):
        return str(obj)
    if hasattr(obj, "tolist") and hasattr(obj, "dtype"):  # numpy array or scalar
        return to_strict(obj.tolist())
    if hasattr(obj, "item"):
        return to_strict(obj.item())
    return str(obj)


def dumps_strict(obj, indent: int | None = 2, sort_keys: bool = True) -> str:
    """JSON text of ``obj`` through :func:`to_strict` (never NaN / Infinity)."""
    return json.dumps(to_strict(obj), indent=indent, sort_keys=sort_keys, allow_nan=False)
