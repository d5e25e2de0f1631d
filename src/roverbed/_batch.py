"""Rows of a batch: state dataclasses whose array fields have the rovers on their leading axis
(nested dataclasses likewise; other fields are shared by the batch and kept as they are). A
state may also be an array itself (rovers on its leading axis) or None (no state: stays None),
as a controller's own state is (:class:`roverbed.control.Controller`)."""

from __future__ import annotations

from dataclasses import fields, is_dataclass, replace

import numpy as np

__all__ = ["map_arrays", "take_rows", "where_rows", "put_rows"]


def map_arrays(fn, obj, *others):
    """``obj`` with every array field ``v`` replaced by ``fn(v, *the same field of others)``,
    through nested dataclasses; None stays None; an array ``obj`` is ``fn(obj, *others)``."""
    if obj is None:
        return None
    if isinstance(obj, np.ndarray):
        return fn(obj, *others)
    out = {}
    for f in fields(obj):
        v = getattr(obj, f.name)
        if is_dataclass(v):
            out[f.name] = map_arrays(fn, v, *(getattr(o, f.name) for o in others))
        elif isinstance(v, np.ndarray):
            out[f.name] = fn(v, *(getattr(o, f.name) for o in others))
    return replace(obj, **out)


def take_rows(obj, idx: np.ndarray):
    """The rovers ``idx`` of ``obj``."""
    return map_arrays(lambda v: v[idx], obj)


def where_rows(mask: np.ndarray, new, old):
    """Rows of ``new`` where ``mask`` (R,), else of ``old``."""
    return map_arrays(lambda v, w: np.where(mask.reshape((-1,) + (1,) * (v.ndim - 1)), w, v), old, new)


def put_rows(obj, idx: np.ndarray, sub):
    """``obj`` with the rovers ``idx`` replaced by the sub-batch ``sub`` (new arrays)."""
    def put(v, w):
        a = v.copy()
        a[idx] = w
        return a
    return map_arrays(put, obj, sub)
