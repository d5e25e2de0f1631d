"""Values made JSON-ready: numpy arrays and scalars to plain Python, non-finite floats to null."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np


def plain(v: Any) -> Any:
    """``v`` with numpy types turned into lists, floats, ints and bools, and NaN/inf into None."""
    if isinstance(v, np.ndarray):
        if v.dtype.kind == "f" and v.ndim == 1:
            return [x if math.isfinite(x) else None for x in v.tolist()]
        if v.dtype.kind in "fcO" or v.ndim > 1:
            return [plain(x) for x in v]
        return v.tolist()
    if isinstance(v, (float, np.floating)):
        f = float(v)
        return f if math.isfinite(f) else None
    if isinstance(v, np.bool_):
        return bool(v)
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, Mapping):
        return {str(k): plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [plain(x) for x in v]
    return v
