"""Values made JSON-ready: numpy arrays and scalars to plain Python, non-finite floats to null.

:func:`plain` gives the Python values (for ``json.dump`` with an indent, where people read it);
:func:`encode` the compact JSON bytes directly (msgspec, which writes NaN and ±inf as null): the
encoder of run-log messages and fleet messages."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import msgspec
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


def _numpy(obj: Any) -> Any:
    """The JSON value of a numpy object msgspec does not know."""
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"cannot encode {type(obj).__name__} as JSON")


_ENCODER = msgspec.json.Encoder(enc_hook=_numpy)


def encode(v: Any) -> bytes:
    """``v`` (numbers, strings, None, lists, dicts, numpy arrays and scalars, msgspec Structs) as
    compact JSON bytes; NaN and ±inf become null, as with :func:`plain`."""
    return _ENCODER.encode(v)
