"""The reference docs of a schema type, rendered from its declarations."""

from __future__ import annotations

import msgspec
from msgspec import inspect as mi

from ._convert import unwrap

__all__ = ["reference", "reference_of", "DOCUMENTS"]


def _type_name(t) -> str:
    t, _, _, optional = unwrap(t)
    name = _base_name(t)
    return f"{name} or null" if optional else name


def _base_name(t) -> str:
    if isinstance(t, mi.LiteralType):
        return " \\| ".join(repr(v) for v in t.values)
    if isinstance(t, mi.TupleType):
        return "[" + ", ".join(_type_name(x) for x in t.item_types) + "]"
    if isinstance(t, (mi.ListType, mi.VarTupleType)):
        return f"list of {_type_name(t.item_type)}"
    if isinstance(t, mi.StructType):
        return f"table ({t.cls.__name__})"
    if isinstance(t, mi.DictType):  # its values are the field's meaning to say
        return "table"
    return {mi.FloatType: "number", mi.IntType: "integer", mi.StrType: "string", mi.BoolType: "true/false"}.get(
        type(t), type(t).__name__)


def _bounds(t) -> str:
    t = unwrap(t)[0]
    parts = []
    for attr, sym in (("ge", "≥"), ("gt", ">"), ("le", "≤"), ("lt", "<"), ("min_length", "length ≥"),
                      ("max_length", "length ≤")):
        v = getattr(t, attr, None)
        if v is not None:
            parts.append(f"{sym} {v:g}" if isinstance(v, float) else f"{sym} {v}")
    return ", ".join(parts)


def _default(f) -> str:
    if f.required:
        return "required"
    v = f.default if f.default is not msgspec.NODEFAULT else f.default_factory()
    if isinstance(v, msgspec.Struct):
        return "(table)"
    if v is None:
        return "—"
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, str):
        return f'"{v}"'
    return f"{v:g}" if isinstance(v, float) else str(v)


def _struct(t):
    t = unwrap(t)[0]
    while isinstance(t, (mi.ListType, mi.VarTupleType)):
        t = unwrap(t.item_type)[0]
    return t.cls if isinstance(t, mi.StructType) else None


def reference(tp: type, *, title: str | None = None) -> str:
    """Markdown: one table per Struct type reachable from ``tp``, a row per field (name, type,
    unit, default, bounds, meaning)."""
    out: list[str] = [f"# {title}\n"] if title else []
    seen: set[type] = set()
    todo = [tp]
    while todo:
        cls = todo.pop(0)
        if cls in seen:
            continue
        seen.add(cls)
        doc = " ".join((cls.__doc__ or "").split())
        out.append(f"## {cls.__name__}\n\n{doc}\n")
        out.append("| field | type | unit | default | bounds | meaning |\n|---|---|---|---|---|---|")
        for f in mi.type_info(cls).fields:
            _, meaning, unit, _ = unwrap(f.type)
            if (sub := _struct(f.type)) is not None:
                todo.append(sub)
            meaning = meaning.replace("|", "\\|")
            out.append(f"| `{f.encode_name}` | {_type_name(f.type)} | {unit} | {_default(f)} | {_bounds(f.type)} | "
                       f"{meaning} |")
        out.append("")
    return "\n".join(out)


DOCUMENTS = {"mission": "Mission and scenario files", "room": "Room files", "messages": "The fleet's messages",
             "driver": "The real robot's driver options"}
"""The reference documents: name → title (``roverbed schema NAME``; docs/NAME-schema.md)."""


def reference_of(what: str) -> str:
    """The reference document ``what`` (a key of :data:`DOCUMENTS`)."""
    from . import driver, messages, mission, room

    if what == "driver":
        return reference(driver.P3ATSpec, title=DOCUMENTS[what])
    if what == "mission":
        return reference(mission.MissionSpec, title=DOCUMENTS[what])
    if what == "room":
        return reference(room.RoomSpec, title=DOCUMENTS[what])
    if what == "messages":
        intro = ("Every message is a JSON object `{\"schema\": \"roverbed.<kind>\", \"version\": 1, ...fields}`; "
                 "the kinds: plan, command, state, heartbeat, sensor, wheels, truth (in this order below). Times "
                 "are seconds of the Unix epoch, units SI, headings counter-clockwise from +x in radians; `null` "
                 "stands for a missing number.\n")
        return "\n".join([f"# {DOCUMENTS[what]}\n", intro] +
                         [reference(cls) for cls in (messages.Plan, messages.Command, messages.RoverState,
                                                     messages.Heartbeat, messages.SensorSample,
                                                     messages.WheelCommand, messages.Truth, messages.PositionFix)])
    raise ValueError(f"`what` must be one of {', '.join(DOCUMENTS)}, got {what!r}")
