"""JSON that every reader accepts: NaN and infinities written as ``null``.

Python's ``json.dumps`` writes bare ``NaN`` and ``Infinity``, which are not JSON (``jq``,
browsers and most parsers refuse them). A metric that does not exist (no truth, no test rows)
is NaN inside racer5 and ``null`` in every file and ``--json`` line it writes.
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np


def finite(value: Any) -> Any:
    """``value`` with every non-finite float (also inside lists, tuples, dicts, numpy) as None."""
    if isinstance(value, dict):
        return {k: finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [finite(v) for v in value]
    if isinstance(value, np.ndarray):
        return finite(value.tolist())
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def dumps(value: Any, **kwargs: Any) -> str:
    """``json.dumps`` of :func:`finite` ``(value)``, refusing any NaN left (there is none)."""
    return json.dumps(finite(value), allow_nan=False, **kwargs)
