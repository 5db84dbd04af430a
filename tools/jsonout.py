"""The one JSON style of every `cdrpr` output (stdout, reports, summaries).

Objects are indented by two spaces; an array of numbers, strings or nulls stays on one line
(a pose, eight lengths). Floats keep 10 significant digits, and magnitudes below 1e-12 print
as 0 (in SI units that is below a picometre, a piconewton or a picosecond: rounding noise
such as ``6.8e-34``, not a measurement). NumPy scalars and arrays are plain numbers and
arrays. Non-finite floats print as null, never as the non-JSON ``NaN``.
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np

SIGNIFICANT_DIGITS = 10
ZERO_BELOW = 1e-12


def clean(value: Any) -> Any:
    """``value`` with floats rounded (module docstring) and NumPy types made plain."""
    if isinstance(value, np.ndarray):
        return clean(value.tolist())
    if isinstance(value, np.generic):
        return clean(value.item())
    if isinstance(value, float):
        if not math.isfinite(value):
            return None
        if abs(value) < ZERO_BELOW:
            return 0.0
        return float(f"{value:.{SIGNIFICANT_DIGITS}g}")
    if isinstance(value, dict):
        return {str(k): clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [clean(v) for v in value]
    return value


def dumps(value: Any) -> str:
    """``value`` as the tools print JSON (module docstring)."""
    return _dump(clean(value), 0)


def _scalar(v: Any) -> bool:
    return not isinstance(v, dict | list)


def _dump(v: Any, depth: int) -> str:
    pad, inner = "  " * depth, "  " * (depth + 1)
    if isinstance(v, dict):
        if not v:
            return "{}"
        items = [f"{inner}{json.dumps(k)}: {_dump(x, depth + 1)}" for k, x in v.items()]
        return "{\n" + ",\n".join(items) + "\n" + pad + "}"
    if isinstance(v, list):
        if all(_scalar(x) for x in v):
            return "[" + ", ".join(json.dumps(x) for x in v) + "]"
        return "[\n" + ",\n".join(inner + _dump(x, depth + 1) for x in v) + "\n" + pad + "]"
    return json.dumps(v)
