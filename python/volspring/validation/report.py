"""What the validation reports share."""
from __future__ import annotations

import math

import numpy as np


def jsonable(o):
    """`o` with numpy scalars and arrays as Python numbers and lists, and
    non-finite floats as None (JSON has no NaN)."""
    if isinstance(o, dict):
        return {k: jsonable(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [jsonable(v) for v in o]
    if isinstance(o, np.ndarray):
        return jsonable(o.tolist())
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        o = o.item()
    if isinstance(o, float) and not math.isfinite(o):
        return None
    return o
