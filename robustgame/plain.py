"""Plain data for JSON files: the one sanitiser every file robustgame writes goes through."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

__all__ = ["json_safe", "json_round_trip"]


def json_safe(obj: Any) -> Any:
    """``obj`` as JSON can hold it, recursively: non-finite floats become ``None`` (JSON has
    none), tuples lists, mapping keys strings, paths strings, tensors and arrays (nested) lists."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, Path):
        return str(obj)
    if hasattr(obj, "tolist") and not isinstance(obj, (str, bytes)):  # torch tensors, numpy arrays and scalars
        return json_safe(obj.tolist())
    return obj


def json_round_trip(obj: Any) -> Any:
    """``obj`` written to JSON and read back, as a file stores it: so that ``1`` and ``1.0``, or a
    tuple and a list, compare as they will once saved."""
    return json.loads(json.dumps(obj))
