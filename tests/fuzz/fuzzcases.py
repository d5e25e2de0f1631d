"""The fuzz cases of every input roverbed reads: a hypothesis strategy per format and the property it must hold.

The property, for every format: the input is either accepted, and the result satisfies the
schema's bounds (checked here by a second reading of the declarations, :func:`check_bounds`), or
refused with the module's own error (InputError for files, MessageError for fleet messages, a
counted refusal or None for ARCOS bytes) in one line — no other exception, and every example
bounded in time (the tests' ``deadline``; the bench prints the slowest).

Strategies come in three kinds, so that the deep paths are reached and not only the first check:

* **structurally valid documents** drawn from the schema's own declarations (:func:`values`): every
  field of its type, mostly within its bounds, sometimes on them or just past them, sometimes an
  extreme (NaN, inf, ±1e308, 2**63) or a value of the wrong type; a table sometimes with an unknown
  key or a required one left out;
* **mutated real files**: a shipped scenario or room with a few leaves set to such values, keys
  deleted or added;
* **garbage**: random text and bytes, valid files truncated or with flipped bits.

Each :class:`Case` is run by the tests (tests/fuzz, a few hundred examples in all, derandomised)
and by bench/bench_fuzz.py (10,000 examples per format, with counts and the slowest example).
``check`` returns "accepted" or "refused" and raises on a failure.
"""

from __future__ import annotations

import atexit
import io
import json
import math
import shutil
import tempfile
import tomllib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import hypothesis.strategies as st
import msgspec
import numpy as np
import tomli_w
from msgspec import inspect as mi

from roverbed._validate import InputError

__all__ = ["Case", "CASES", "check_bounds", "values", "one_line"]

WORK = Path(tempfile.mkdtemp(prefix="roverbed-fuzz-"))
atexit.register(shutil.rmtree, WORK, ignore_errors=True)

MAX_ERROR_CHARS = 1000
"""The longest an error may be: one readable line, even for a megabyte of garbage."""

EXTREME_FLOATS = (0.0, -0.0, 5e-324, -5e-324, 1e-300, -1e-300, 1e-9, -1e-9, 1e9, -1e9, 1e300, -1e300,
                  1.7976931348623157e308, -1.7976931348623157e308, math.nan, math.inf, -math.inf)
EXTREME_INTS = (0, 1, -1, 2**31 - 1, 2**31, -2**31, 2**53, 2**53 + 1, 2**63 - 1, -2**63)
JSON_ONLY_INTS = (2**63, 2**64, 10**30, -10**30)   # beyond TOML's 64-bit integers


@dataclass(frozen=True)
class Case:
    """One format: ``strategy`` draws an input, ``check(input)`` returns "accepted" or "refused"
    (raises on a failure: a traceback, an error of another type, a result out of bounds)."""

    name: str
    strategy: st.SearchStrategy
    check: Callable[[Any], str]
    warm_up: Callable[[], None] | None = None
    """Work done once before the examples (numba compiling the kernels an example would call
    first), so that each example's deadline measures the example."""


def one_line(e: BaseException, *names: str) -> str:
    """The refusal's text, checked: one line, at most MAX_ERROR_CHARS, naming each of ``names``."""
    text = str(e)
    assert "\n" not in text and "\r" not in text, f"a refusal of more than one line: {text!r}"
    assert 0 < len(text) <= MAX_ERROR_CHARS, f"a refusal of {len(text)} characters: {text[:200]!r}..."
    for n in names:
        assert n in text, f"a refusal that does not name {n!r}: {text!r}"
    return "refused"


# ---------------------------------------------------------------------------------------------
# strategies from the declarations

def _unwrap(info):
    while isinstance(info, mi.Metadata):
        info = info.type
    return info


def _wrong(mode: str, *, but=()) -> st.SearchStrategy:
    """A value of some other type."""
    pool = [st.booleans(), st.text(max_size=3), st.builds(list), st.builds(dict), st.integers(-3, 3),
            st.just(1.5)]
    if mode == "json":
        pool.append(st.none())
    return st.one_of(*[p for i, p in enumerate(pool) if i not in but])


def _mostly(valid: st.SearchStrategy, *invalid: st.SearchStrategy, percent: int = 97) -> st.SearchStrategy:
    """``valid`` most of the time (``percent`` %), else one of ``invalid``: a document of ten fields
    is then valid in about three draws in four, so that the checks behind the first one are reached."""
    bad = st.one_of(*invalid)
    cut = set(range(7, 7 + 100 - percent))      # inside the range: hypothesis draws its ends often
    return st.integers(0, 99).flatmap(lambda i: bad if i in cut else valid)


def _bounds(info) -> tuple[float | None, float | None, bool, bool]:
    lo = info.ge if info.ge is not None else info.gt
    hi = info.le if info.le is not None else info.lt
    return lo, hi, info.gt is not None, info.lt is not None


def _floats(info, mode: str) -> st.SearchStrategy:
    lo, hi, lo_open, hi_open = _bounds(info)
    typical = st.floats(-1e3 if lo is None else lo, 1e3 if hi is None else hi, exclude_min=lo_open and lo is not None,
                        exclude_max=hi_open and hi is not None, allow_nan=False, allow_infinity=False)
    if lo is not None and hi is None:
        typical = st.one_of(typical, st.floats(lo, lo + 10.0, exclude_min=lo_open, allow_nan=False))
    on = [v for v, is_open in ((lo, lo_open), (hi, hi_open)) if v is not None and not is_open]
    past = [math.nextafter(v, d) for v, d in ((lo, -math.inf), (hi, math.inf)) if v is not None]
    past += [v for v, is_open in ((lo, lo_open), (hi, hi_open)) if v is not None and is_open]
    valid = st.one_of(typical, st.sampled_from(on)) if on else typical
    return _mostly(valid, st.sampled_from(past or [math.nan]), st.sampled_from(EXTREME_FLOATS), st.integers(-5, 5),
                   _wrong(mode, but=(4, 5)))


def _ints(info, mode: str) -> st.SearchStrategy:
    lo, hi, _, _ = _bounds(info)
    lo_i = -1000 if lo is None else int(lo) + (info.gt is not None)
    hi_i = max(lo_i, 1000 if hi is None else int(hi) - (info.lt is not None))
    typical = st.integers(lo_i, min(hi_i, lo_i + 10**6))
    extreme = EXTREME_INTS + (JSON_ONLY_INTS if mode == "json" else ())
    return _mostly(st.one_of(typical, st.sampled_from([lo_i, hi_i])), st.sampled_from([lo_i - 1, hi_i + 1]),
                   st.sampled_from(extreme), st.sampled_from([1.0, 0.5, -1.0, math.nan]), _wrong(mode, but=(4,)))


def _strs(info, mode: str) -> st.SearchStrategy:
    lo = info.min_length or 0
    hi = info.max_length
    typical = st.text(min_size=lo, max_size=max(lo, min(hi if hi is not None else 12, 12)))
    valid = st.one_of(typical, st.just("a" * hi)) if hi is not None and hi <= 10_000 else typical
    past = [st.just("é" * (hi + 1))] if hi is not None and hi <= 10_000 else []
    if lo:
        past.append(st.just("a" * (lo - 1)))
    return _mostly(valid, *past, st.sampled_from(["", " ", "\x00", "\u202e", "a\nb", "💥" * 3]),
                   _wrong(mode, but=(1,)))


def _literals(info, mode: str) -> st.SearchStrategy:
    near = [f"{v}x" for v in info.values if isinstance(v, str)] + [str(v).upper() for v in info.values]
    return _mostly(st.sampled_from(info.values), st.sampled_from(near or ["?"]), _wrong(mode))


def _sequences(item: st.SearchStrategy, lo: int, hi: int | None, mode: str) -> st.SearchStrategy:
    typical = st.lists(item, min_size=lo, max_size=max(lo, min(hi if hi is not None else 4, 4)))
    out = [_wrong(mode, but=(2,))]
    if lo:
        out.append(st.lists(item, max_size=lo - 1))
    if hi is not None and hi <= 64:       # just past a small bound (larger ones: the count tests)
        out.append(st.lists(item, min_size=hi + 1, max_size=hi + 1))
    return _mostly(typical, *out)


def _tables(info: mi.StructType, mode: str, overrides, depth: int) -> st.SearchStrategy:
    required, optional = {}, {}
    for f in info.fields:
        s = overrides.get((info.cls, f.encode_name))
        if s is None:
            s = values(f.type, mode, overrides, depth + 1)
        (required if f.required else optional)[f.encode_name] = s
    base = st.fixed_dictionaries(required, optional=optional)
    names = [f.encode_name for f in info.fields]

    @st.composite
    def table(draw):
        d = dict(draw(base))
        twist = draw(st.integers(0, 59))                 # (not its ends, which hypothesis draws often)
        if twist == 23:                                  # an unknown key, perhaps a near miss
            key = draw(st.one_of(st.sampled_from([n + "s" for n in names] or ["x"]), st.text(min_size=1, max_size=8)))
            d[key] = draw(st.one_of(st.integers(-3, 3), st.text(max_size=3)))
        elif twist == 37 and d:                          # a key left out
            d.pop(draw(st.sampled_from(sorted(d))))
        return d

    return table()


def values(info, mode: str = "toml", overrides: dict | None = None, depth: int = 0) -> st.SearchStrategy:
    """Values of the msgspec type (or msgspec.inspect info) ``info`` as parsed TOML (``mode``
    "toml": no None) or JSON ("json"); ``overrides`` maps (Struct class, field name) to a
    strategy of its own (a class name from a safe list, a position on the floor)."""
    overrides = overrides or {}
    if not isinstance(info, mi.Type):
        info = mi.type_info(info)
    info = _unwrap(info)
    if isinstance(info, mi.UnionType):
        members = [values(t, mode, overrides, depth) for t in info.types if not isinstance(_unwrap(t), mi.NoneType)]
        if mode == "json" and any(isinstance(_unwrap(t), mi.NoneType) for t in info.types):
            members.append(st.none())
        return st.one_of(*members)
    if isinstance(info, mi.FloatType):
        return _floats(info, mode)
    if isinstance(info, mi.IntType):
        return _ints(info, mode)
    if isinstance(info, mi.StrType):
        return _strs(info, mode)
    if isinstance(info, mi.BoolType):
        return _mostly(st.booleans(), _wrong(mode, but=(0,)))
    if isinstance(info, mi.LiteralType):
        return _literals(info, mode)
    if isinstance(info, mi.NoneType):
        return st.none() if mode == "json" else st.nothing()
    if isinstance(info, (mi.ListType, mi.VarTupleType)):
        return _sequences(values(info.item_type, mode, overrides, depth + 1), info.min_length or 0, info.max_length,
                          mode)
    if isinstance(info, mi.TupleType):
        items = [values(t, mode, overrides, depth + 1) for t in info.item_types]
        return _mostly(st.tuples(*items).map(list), st.tuples(*items[:-1]).map(list),
                       st.tuples(*items, items[-1]).map(list), _wrong(mode, but=(2,)))
    if isinstance(info, mi.DictType):
        keys = st.one_of(st.from_regex(r"[a-z][a-z0-9_]{0,7}", fullmatch=True), st.text(max_size=6))
        hi = info.max_length
        return st.one_of(st.dictionaries(keys, values(info.value_type, mode, overrides, depth + 1), max_size=3),
                         st.builds(dict), _wrong(mode, but=(3,)),
                         *([st.dictionaries(keys, st.integers(), min_size=hi + 1, max_size=hi + 1)]
                           if hi is not None and hi <= 64 else []))
    if isinstance(info, mi.StructType):
        return _tables(info, mode, overrides, depth)
    if isinstance(info, mi.AnyType):
        return json_values(mode)
    raise TypeError(f"no strategy for {info!r}")


def json_values(mode: str = "json", leaves: int = 8) -> st.SearchStrategy:
    """Any JSON (or TOML) value, small, sometimes deeply nested."""
    scalar = st.one_of(st.booleans(), st.integers(-2**63, 2**63 - 1), st.floats(allow_nan=mode == "toml"),
                       st.text(max_size=8), *([st.none()] if mode == "json" else []))
    tree = st.recursive(scalar, lambda kids: st.one_of(st.lists(kids, max_size=3),
                                                       st.dictionaries(st.text(max_size=4), kids, max_size=3)),
                        max_leaves=leaves)
    return st.one_of(tree, tree, tree, st.integers(1, 3000).map(_deep))


def dumps(value: Any) -> bytes:
    """``value`` as JSON bytes, NaN and Infinity as Python writes them; written without recursion,
    so that a value nested thousands deep can be sent."""
    out: list[str] = []
    stack: list[tuple[bool, Any]] = [(False, value)]
    while stack:
        literal, v = stack.pop()
        if literal:
            out.append(v)
        elif isinstance(v, dict):
            out.append("{")
            stack.append((True, "}"))
            for i, (k, x) in reversed(list(enumerate(v.items()))):
                stack += [(False, x), (True, ("," if i else "") + json.dumps(str(k)) + ":")]
        elif isinstance(v, (list, tuple)):
            out.append("[")
            stack.append((True, "]"))
            for i, x in reversed(list(enumerate(v))):
                stack.append((False, x))
                if i:
                    stack.append((True, ","))
        else:
            out.append(json.dumps(v, allow_nan=True))
    return "".join(out).encode()


def _deep(n: int) -> Any:
    """A list nested ``n`` deep (beyond any parser's recursion limit for large ``n``)."""
    v: Any = 1
    for _ in range(n):
        v = [v]
    return v


# ---------------------------------------------------------------------------------------------
# the bounds, read a second time from the declarations

def check_bounds(value: Any, info, where: str = "") -> None:
    """Assert that an accepted ``value`` (a converted schema Struct, or one of its fields) satisfies
    its declaration ``info``: numbers finite and within ge/gt/le/lt, lengths within min/max, literals
    among their values — read from msgspec's view of the declaration, not by the code that
    converted it. Arrays (a message's fields held as numpy arrays) are checked element by element;
    NaN only where the declaration allows null."""
    if not isinstance(info, mi.Type):
        info = mi.type_info(info)
    info = _unwrap(info)
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if isinstance(info, mi.UnionType):
        nullable = any(isinstance(_unwrap(t), mi.NoneType) for t in info.types)
        if value is None or (nullable and isinstance(value, float) and math.isnan(value)):
            assert nullable, f"{where}: null where the declaration has no null"
            return
        errors = []
        for t in info.types:
            if isinstance(_unwrap(t), mi.NoneType):
                continue
            try:
                check_bounds(value, t, where)
                return
            except AssertionError as e:
                errors.append(str(e))
        raise AssertionError("; ".join(errors))
    if isinstance(info, (mi.FloatType, mi.IntType)):
        if isinstance(info, mi.IntType):
            assert isinstance(value, int) and not isinstance(value, bool), f"{where}: {value!r} is not an integer"
        else:
            assert isinstance(value, (int, float)) and not isinstance(value, bool), f"{where}: {value!r} not a number"
            assert math.isfinite(value), f"{where}: {value!r} is not finite"
        assert info.ge is None or value >= info.ge, f"{where}: {value!r} < {info.ge}"
        assert info.gt is None or value > info.gt, f"{where}: {value!r} <= {info.gt}"
        assert info.le is None or value <= info.le, f"{where}: {value!r} > {info.le}"
        assert info.lt is None or value < info.lt, f"{where}: {value!r} >= {info.lt}"
    elif isinstance(info, mi.StrType):
        assert isinstance(value, str), f"{where}: {value!r} is not a string"
        assert info.max_length is None or len(value) <= info.max_length, f"{where}: {len(value)} characters"
        assert info.min_length is None or len(value) >= info.min_length, f"{where}: {len(value)} characters"
    elif isinstance(info, mi.BoolType):
        assert isinstance(value, bool), f"{where}: {value!r} is not a boolean"
    elif isinstance(info, mi.LiteralType):
        assert value in info.values, f"{where}: {value!r} is not one of {info.values}"
    elif isinstance(info, (mi.ListType, mi.VarTupleType)):
        assert isinstance(value, (list, tuple)), f"{where}: {type(value).__name__} is not a list"
        assert info.max_length is None or len(value) <= info.max_length, f"{where}: {len(value)} items"
        assert info.min_length is None or len(value) >= info.min_length, f"{where}: {len(value)} items"
        for i, v in enumerate(value):
            check_bounds(v, info.item_type, f"{where}[{i}]")
    elif isinstance(info, mi.TupleType):
        assert isinstance(value, (list, tuple)) and len(value) == len(info.item_types), f"{where}: {value!r}"
        for i, (v, t) in enumerate(zip(value, info.item_types)):
            check_bounds(v, t, f"{where}[{i}]")
    elif isinstance(info, mi.DictType):
        assert isinstance(value, dict), f"{where}: {type(value).__name__} is not a table"
        assert info.max_length is None or len(value) <= info.max_length, f"{where}: {len(value)} entries"
        for k, v in value.items():
            check_bounds(v, info.value_type, f"{where}.{k}")
    elif isinstance(info, mi.StructType):
        assert isinstance(value, info.cls), f"{where}: {type(value).__name__} is not a {info.cls.__name__}"
        for f in info.fields:
            check_bounds(getattr(value, f.name), f.type, f"{where}.{f.encode_name}" if where else f.encode_name)
    elif isinstance(info, mi.AnyType):
        json.dumps(value, allow_nan=False)       # JSON values, finite


# ---------------------------------------------------------------------------------------------
# mutations of real documents

# fresh objects each draw (a mutation changes the document in place)
_MUTANTS = st.one_of(st.sampled_from(EXTREME_FLOATS), st.sampled_from(EXTREME_INTS),
                     st.sampled_from(["", "x", "default", "a" * 300, "\x00"]), st.booleans(),
                     st.builds(list), st.builds(dict), st.builds(lambda: [[1.0, 2.0] for _ in range(3)]),
                     st.integers(1, 3000).map(_deep),
                     st.floats(-20, 20, allow_nan=False))


def _paths(doc: Any, prefix: tuple = ()) -> list[tuple]:
    out = [prefix] if prefix else []
    if len(prefix) > 8:                        # not into a mutant nested thousands deep
        return out
    if isinstance(doc, dict):
        for k, v in doc.items():
            out += _paths(v, prefix + (k,))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            out += _paths(v, prefix + (i,))
    return out


def _copy(doc):
    return json.loads(json.dumps(doc, allow_nan=True)) if not _has_dates(doc) else doc


def _has_dates(doc) -> bool:
    if isinstance(doc, dict):
        return any(_has_dates(v) for v in doc.values())
    if isinstance(doc, list):
        return any(_has_dates(v) for v in doc)
    return not isinstance(doc, (str, int, float, bool, type(None)))


@st.composite
def mutated(draw, seeds: str, extra_keys: tuple[str, ...] = ("x", "speed", "id")) -> dict:
    """One of the ``seeds`` (a key of SEEDS: the shipped files of a kind) with one to three
    mutations: a leaf or a table replaced by a strange value, a key deleted, an unknown key added."""
    doc = _copy(draw(st.sampled_from(SEEDS[seeds])))
    for _ in range(draw(st.integers(1, 3))):
        paths = _paths(doc)
        if not paths:
            break
        path = draw(st.sampled_from(paths))
        parent = doc
        for k in path[:-1]:
            parent = parent[k]
        op = draw(st.integers(0, 7))
        if op <= 5:
            parent[path[-1]] = draw(_MUTANTS)
        elif op == 4 and isinstance(parent, dict):
            del parent[path[-1]]
        elif isinstance(parent, dict):
            parent[draw(st.sampled_from(extra_keys))] = draw(_MUTANTS)
    return doc


def _strip_none(v):
    if isinstance(v, dict):
        return {k: _strip_none(x) for k, x in v.items() if x is not None}
    if isinstance(v, list):
        return [_strip_none(x) for x in v if x is not None]
    return v


def toml_text(doc: dict) -> str | None:
    """``doc`` as TOML text (None where TOML cannot say it)."""
    try:
        return tomli_w.dumps(_strip_none(doc))
    except (TypeError, ValueError, RecursionError):
        return None


def flipped(data: bytes, draw) -> bytes:
    """``data`` with a few bits flipped, or cut short."""
    b = bytearray(data)
    if not b:
        return bytes(b)
    if draw(st.booleans()):
        return bytes(b[:draw(st.integers(0, len(b) - 1))])
    for _ in range(draw(st.integers(1, 4))):
        i = draw(st.integers(0, len(b) - 1))
        b[i] ^= 1 << draw(st.integers(0, 7))
    return bytes(b)


@st.composite
def file_bytes(draw, documents: st.SearchStrategy, seeds: str) -> bytes:
    """A file's bytes: a drawn document as TOML, a real file with flipped bits or cut short, or garbage."""
    kind = draw(st.integers(0, 10))
    if kind <= 5:
        text = toml_text(draw(documents))
        if text is not None:
            return text.encode("utf-8")
    if kind == 6:                                  # nested beyond the parser's recursion
        n = draw(st.integers(1, 5000))
        deep = draw(st.sampled_from(["[" * n + "]" * n, "{a = " * n + "1" + "}" * n, "[{a = " * n + "1" + "}]" * n]))
        return (f"x = {deep}\n" + draw(st.sampled_from(SEED_TEXTS[seeds]))).encode("utf-8")
    if kind <= 8:
        return flipped(draw(st.sampled_from(SEED_TEXTS[seeds])).encode("utf-8"), draw)
    return draw(st.one_of(st.binary(max_size=200), st.text(max_size=200).map(lambda s: s.encode("utf-8"))))


def _write(name: str, data: bytes) -> Path:
    path = WORK / name
    path.write_bytes(data)
    return path


# ---------------------------------------------------------------------------------------------
# rooms and scenarios

def _shipped(package: str) -> list[tuple[str, str]]:
    from importlib import resources

    return sorted((p.name, p.read_text(encoding="utf-8")) for p in resources.files(package).iterdir()
                  if p.name.endswith(".toml"))


ROOM_TEXTS = [t for _, t in _shipped("roverbed.data.rooms")]
SCENARIO_TEXTS = [t for _, t in _shipped("roverbed.data.scenarios")]
SEED_TEXTS = {"room": ROOM_TEXTS, "scenario": SCENARIO_TEXTS}
SEEDS = {k: [tomllib.loads(t) for t in v] for k, v in SEED_TEXTS.items()}

# class names a fuzzed file may give: none that runs anything
_CLASSES = st.sampled_from(["nosuchmodule_fuzz:Thing", "nosuch_fuzz.py:Thing", "roverbed.units:DEG", "a", ":", "a:",
                            "a:1x", "roverbed.control:ControllerConfig", "x" * 5000, "x" * 4000 + ":A",
                            "x" * 4000 + ".py:A", "nosuch" + "é" * 300 + ":A", "a\nb:C"])
(WORK / "rooms").mkdir()
(WORK / "rooms" / "good.toml").write_text(ROOM_TEXTS[0], encoding="utf-8")
(WORK / "rooms" / "bad.toml").write_text("[[transmitter]]\nid = 1\n", encoding="utf-8")
_ROOMS = st.sampled_from(["default", "thesis", "four", "rooms/good.toml", "rooms/bad.toml", "rooms/none.toml",
                          "rooms", "/dev/null", "", "rooms/good.toml\x00", "a" * 300, "a/" * 2000, "r\nm"])
_ON_FLOOR = st.floats(-2.0, 18.0, allow_nan=False)


def _room_overrides():
    from roverbed.schema.room import FanSpec, FloorSpec, RoomSpec, TransmitterSpec

    fan = st.fixed_dictionaries({"slant_deg": st.floats(5.0, 80.0)}, optional={"conical_deg": st.floats(-10, 10),
                                                                               "offset_deg": st.floats(-360, 360)})
    fans = st.tuples(fan, fan).map(lambda f: [f[0], {**f[1], "slant_deg": -f[1]["slant_deg"]}])
    spin = {(TransmitterSpec, "spin_hz"): _mostly(st.floats(1.0, 1000.0), st.sampled_from(EXTREME_FLOATS)),
            (TransmitterSpec, "fans"): _mostly(fans, values(mi.type_info(TransmitterSpec).fields[-1].type,
                                                            "toml", {}), percent=85),
            (FanSpec, "slant_deg"): _mostly(st.floats(-80, -5) | st.floats(5, 80), st.floats(-1, 1))}
    span = _mostly(st.tuples(st.floats(-50, 50), st.floats(0.5, 50)).map(lambda a: [a[0], a[0] + a[1]]),
                   values(mi.type_info(FloorSpec).fields[0].type))
    transmitter = values(mi.type_info(RoomSpec).fields[0].type, "toml", spin)
    two = st.lists(values(TransmitterSpec, "toml", spin), min_size=2, max_size=4, unique_by=lambda t: str(t.get("id")))
    return {**spin, (FloorSpec, "x"): span, (FloorSpec, "y"): span,
            (RoomSpec, "transmitter"): _mostly(two, transmitter, percent=80)}


def _scenario_overrides():
    from roverbed.schema.mission import ControllerSpec, MissionSpec, PlannerSpec, RoverSpec, VehicleSpec

    xy = st.tuples(_ON_FLOOR, _ON_FLOOR).map(list)
    pose = st.tuples(_ON_FLOOR, _ON_FLOOR, st.floats(-400, 400)).map(list)
    declared = {f.encode_name: f.type for f in mi.type_info(RoverSpec).fields}
    return {(MissionSpec, "room"): _ROOMS, (ControllerSpec, "class"): _CLASSES, (VehicleSpec, "class"): _CLASSES,
            (PlannerSpec, "class"): _CLASSES,
            (MissionSpec, "rover"): st.lists(st.fixed_dictionaries(
                {"start": st.one_of(pose, pose, values(declared["start"])),
                 "waypoints": st.one_of(st.lists(xy, min_size=1, max_size=5), values(declared["waypoints"]))},
                optional={"id": st.integers(-1, 5), "sensor_phase_s": st.floats(-0.1, 1.0),
                          "controller": values(ControllerSpec, "toml", {(ControllerSpec, "class"): _CLASSES}),
                          "vehicle": values(VehicleSpec, "toml", {(VehicleSpec, "class"): _CLASSES})}),
                min_size=1, max_size=3)}


def room_documents() -> st.SearchStrategy:
    from roverbed.schema.room import RoomSpec

    return st.one_of(values(RoomSpec, "toml", _room_overrides()), mutated("room"))


def scenario_documents() -> st.SearchStrategy:
    from roverbed.schema.mission import MissionSpec

    return st.one_of(values(MissionSpec, "toml", _scenario_overrides()), mutated("scenario"))


def check_room_file(data: bytes) -> str:
    from roverbed.igps.room import Room, load_room
    from roverbed.schema.room import RoomSpec

    path = _write("room.toml", data)
    try:
        room = load_room(path)
    except InputError as e:
        return one_line(e)
    assert isinstance(room, Room) and len(room) >= 2 and len(set(room.ids.tolist())) == len(room)
    spec = msgspec.convert(tomllib.loads(data.decode()), RoomSpec)
    check_bounds(spec, RoomSpec)
    for a in (room.positions, room.matrices, room.normals0, room.rays0, room.spin_hz):
        assert np.isfinite(a).all()
    np.testing.assert_allclose(room.matrices @ room.matrices.transpose(0, 2, 1), np.broadcast_to(np.eye(3),
                                                                                                 room.matrices.shape),
                               atol=1e-9)
    return "accepted"


def check_scenario_file(data: bytes) -> str:
    from roverbed.schema.mission import (MAX_ROVERS, MAX_WAYPOINTS, ControllerSpec, EstimatorSpec, PlannerSpec,
                                         RoverSpec, SensorSpec, VehicleSpec)
    from roverbed.sim.scenario import FLOOR_MARGIN_M, load_scenario

    path = _write("scenario.toml", data)
    try:
        sc = load_scenario(path)
    except InputError as e:
        return one_line(e)
    for name, tp in (("sensor", SensorSpec), ("estimator", EstimatorSpec), ("controller", ControllerSpec),
                     ("vehicle", VehicleSpec)):
        check_bounds(getattr(sc, name), tp, name)
    if sc.planner is not None:
        check_bounds(sc.planner, PlannerSpec, "planner")
    assert 1 <= len(sc.rovers) <= MAX_ROVERS
    assert 0 < sc.duration_s <= 1e6 and 0 <= sc.seed <= 2**63 - 1
    floor = sc.room.floor
    for i, r in enumerate(sc.rovers):
        check_bounds(r, RoverSpec, f"rover[{i}]")
        assert 1 <= len(r.waypoints) <= MAX_WAYPOINTS
        if floor is not None:
            for x, y in [r.start[:2], *r.waypoints]:
                assert floor[0][0] - FLOOR_MARGIN_M <= x <= floor[0][1] + FLOOR_MARGIN_M, (x, floor)
                assert floor[1][0] - FLOOR_MARGIN_M <= y <= floor[1][1] + FLOOR_MARGIN_M, (y, floor)
    # what a run builds from it before the first step: none of it may fail on an accepted file
    cfg = sc.onboard_config()
    gains = cfg.thesis_gains
    assert np.isfinite(gains.lc).all() and np.isfinite(gains.p_plus).all()
    sc.make_vehicle()
    plan = sc.plan()
    assert np.isfinite(np.asarray(plan.waypoints, dtype=float)).all()
    assert np.isfinite(sc.start_poses()).all()
    return "accepted"


RUN_S = 1.0
"""How long an accepted mission is simulated by the run case, s."""


def warm_scenario_run() -> None:
    """The first second of a shipped mission in each estimator mode, compiled and reference paths:
    every kernel a run calls, compiled (numba's on-disk cache is empty in a fresh checkout)."""
    from dataclasses import replace

    from roverbed.sim import simulate
    from roverbed.sim.scenario import Scenario, SCENARIOS_DIR

    for name in ("line30_thesis", "line30_roverbed"):
        sc = Scenario.load(SCENARIOS_DIR / f"{name}.toml")
        for compiled in (True, False):
            simulate(replace(sc, duration_s=RUN_S), compiled=compiled)


def check_scenario_run(data: bytes) -> str:
    """An accepted mission runs: its first second simulated without a traceback (a planner that
    cannot be made is refused in one line), the rovers' estimates finite or not yet made."""
    from dataclasses import replace

    from roverbed.sim import Simulation
    from roverbed.sim.scenario import load_scenario

    path = _write("run.toml", data)
    try:
        sc = load_scenario(path)
    except InputError as e:
        return one_line(e)
    sc = replace(sc, duration_s=min(sc.duration_s, RUN_S))
    try:
        with Simulation(sc) as sim:
            while sim.step_window():
                pass
            view = sim.observe()
    except InputError as e:
        return one_line(e)
    assert sim.over and view.position.shape == (len(sc.rovers), 2)
    known = np.isfinite(view.time)
    assert np.isfinite(view.position[known]).all(), view.position
    return "accepted"


# ---------------------------------------------------------------------------------------------
# fleet messages

def _message_kinds():
    from roverbed.fleet import messages as M

    return M._KINDS


@st.composite
def message_payloads(draw) -> bytes:
    """A payload: a structurally valid message (from its declaration, extreme values and all) as
    JSON, a real message with flipped bits, random JSON, or random bytes."""
    from roverbed.fleet import messages as M

    kinds = _message_kinds()
    kind = draw(st.sampled_from(sorted(kinds)))
    how = draw(st.integers(0, 11))
    if how <= 6:
        doc = draw(values(kinds[kind], "json", {}))
        if not isinstance(doc, dict):
            doc = {"value": doc}
        head = {"schema": draw(_mostly(st.just(f"roverbed.{kind}"), st.sampled_from(
            [f"roverbed.{k}" for k in kinds] + ["roverbed.", "roverbed", "", "roverbed.plan2"]), st.integers()))}
        head["version"] = draw(_mostly(st.just(M.SCHEMA_VERSION), st.sampled_from([0, 2, 1.0, True, "1", None,
                                                                                   2**64])))
        return dumps({**head, **doc})
    if how <= 8:
        good = draw(st.sampled_from(_GOOD_MESSAGES))
        return flipped(good, draw)
    if how == 9:
        return dumps(draw(json_values("json")))
    if how == 10 and draw(st.booleans()):
        return draw(st.sampled_from(_LONG_MESSAGES))
    if how == 10:
        n = draw(st.integers(1, 5000))
        return draw(st.sampled_from([b"[" * n + b"]" * n, b'{"a":' * n + b"1" + b"}" * n,
                                     b'{"schema":"roverbed.plan","version":1,"onboard":' + b"[" * n + b"]" * n + b"}"]))
    return draw(st.binary(max_size=300))


def _good_messages() -> list[bytes]:
    from roverbed.fleet import messages as M

    return [M.encode(m) for m in (
        M.Plan(rover=3, plan_id="p1", waypoints=[(1.0, 2.0), (3.0, 4.0)], speed=0.25, start_time=1.7e9,
               start=(0.0, 0.0, 0.5)),
        M.Command(action="estop", t=1.7e9, rover=None, seq=4),
        M.RoverState(rover=1, t=1.7e9, position=(1.0, None), velocity=(0.0, 0.0), heading=0.1, mode="running",
                     health="ok", fix_age=0.05, plan_id="p1", waypoint=1, n_waypoints=2, v=0.2, dv=0.01,
                     cross_track=0.0),
        M.Heartbeat(sender="rover", t=1.7e9, rover=2, plan_id=None, boot="b"),
        M.SensorSample(rover=1, t=1.7e9, position=(1.0, 2.0, 0.3), covariance=((1e-6, 0, 0), (0, 1e-6, 0),
                                                                               (0, 0, 1e-6)),
                       status=0, sweep=((0.1, 0.2), (None, None))),
        M.PositionFix(t=1.7e9, position=(1.0, 2.0, None), covariance=((1e-6, 0, 0), (0, 1e-6, 0), (0, 0, 1e-6))),
        M.WheelCommand(rover=1, t=1.7e9, v=0.1, dv=-0.1, command=(0.1, 0.2, 0.3)),
        M.Truth(t=1.7e9, rovers=(1, 2), pose=((0.0, 0.0, 0.0), (1.0, 1.0, 1.0)), z=(0.0, None)),
        M.NeighbourStates(t=1.7e9, rovers=(1, 2), t_state=(1.7e9, 1.7e9), position=((1.0, 2.0), (3.0, 4.0)),
                          velocity=((0.1, 0.0), (0.0, 0.0)), radius=(0.3555, 0.6), max_speed_mps=0.7),
    )]


_GOOD_MESSAGES = _good_messages()


def _long_messages() -> list[bytes]:
    """Messages at and past their lists' and strings' bounds, and past the size bound (built once)."""
    from roverbed.fleet import messages as M
    from roverbed.schema.mission import MAX_WAYPOINTS

    plan = json.loads(_GOOD_MESSAGES[0])
    state = json.loads(_GOOD_MESSAGES[2])
    sensor = json.loads(_GOOD_MESSAGES[4])
    out = [dumps({**plan, "waypoints": [[1.0, 2.0]] * n}) for n in (MAX_WAYPOINTS, MAX_WAYPOINTS + 1)]
    out += [dumps({**plan, "plan_id": "p" * n}) for n in (200, 201, 100_000)]
    out += [dumps({**state, "health": "h" * 201}), dumps({**sensor, "sweep": [[0.1, 0.2]] * 1001})]
    out.append(dumps({**plan, "waypoints": [[1.0, 2.0]] * 120_000}))         # beyond MAX_MESSAGE_BYTES
    assert len(out[-1]) > M.MAX_MESSAGE_BYTES
    return out


_LONG_MESSAGES = _long_messages()


def check_message(payload: bytes) -> str:
    from roverbed.fleet import messages as M

    try:
        msg = M.decode(payload)
    except M.MessageError as e:
        return one_line(e)
    check_bounds(msg, type(msg))
    again = M.decode(M.encode(msg))            # what is accepted goes on the wire again as it is
    assert type(again) is type(msg)
    return "accepted"


# authenticated fleet messages (roverbed.fleet.auth)

_AUTH_KEYS = WORK / "fleet-keys"
_AUTH_KEY_EXPRS = ("roverbed/fuzz/rover/1/plan", "roverbed/fuzz/command", "roverbed/fuzz/rover/1/state",
                   "roverbed/fuzz/rover/1/sensor", "roverbed/fuzz/world/truth", "roverbed/fuzz/rover/2/wheels")
_AUTH_NOW = 1.8e9


def _auth(role, encrypt: bool = False):
    from roverbed.fleet.auth import Authenticator, init_keys, load_credentials

    if not (_AUTH_KEYS / "fleet.toml").exists():
        init_keys(_AUTH_KEYS, "fuzz", [1, 2])
    return Authenticator(load_credentials(_AUTH_KEYS, "fuzz", role), clock=lambda: _AUTH_NOW, encrypt=encrypt)


@st.composite
def sealed_payloads(draw) -> tuple[str, bytes]:
    """(key, payload): a message sealed by the program that may send on the key (encrypted or not),
    then flipped, cut, its trailer's fields replaced, moved to another key, or random bytes."""
    key_expr = draw(st.sampled_from(_AUTH_KEY_EXPRS))
    sender = ("base" if key_expr.endswith(("plan", "command")) else
              "world" if key_expr.endswith(("sensor", "truth")) else [int(key_expr.split("/")[3])])
    body = draw(st.sampled_from(_GOOD_MESSAGES))
    sealed = _auth(sender, encrypt=draw(st.booleans())).seal(key_expr, body)
    how = draw(st.integers(0, 5))
    if how == 0:
        return key_expr, sealed
    if how == 1:
        return key_expr, flipped(sealed, draw)
    if how == 2:
        cut = sealed.rfind(b"\n")
        trailer = json.loads(sealed[cut + 1:])
        field = draw(st.sampled_from(sorted(trailer) + ["e", "extra"]))
        trailer[field] = draw(st.one_of(json_values("json", leaves=3), st.integers(), st.text(max_size=80)))
        return key_expr, sealed[:cut + 1] + dumps(trailer)
    if how == 3:
        return draw(st.sampled_from(_AUTH_KEY_EXPRS + ("roverbed/fuzz/rover/01/plan", "roverbed/fuzz/rover/²/state", "lab/igps/1"))), sealed
    if how == 4:
        return key_expr, draw(st.binary(max_size=300)) + b"\n" + draw(st.binary(max_size=300))
    return key_expr, body + b"\n" + dumps(draw(json_values("json", leaves=4)))


def check_sealed(example: tuple[str, bytes]) -> str:
    """Opened by the program that hears the key: the message back (then decoded as any message is),
    or an AuthError of one of the documented categories, in one line; never anything else."""
    from roverbed.fleet.auth import REFUSALS, AuthError

    key_expr, payload = example
    receiver = ("base" if key_expr.endswith(("state", "truth")) else "world" if key_expr.endswith("wheels")
                else [1])
    try:
        body = _auth(receiver).open(key_expr, payload)
    except AuthError as e:
        assert e.category in REFUSALS, e.category
        return one_line(e)
    assert body in _GOOD_MESSAGES, body[:80]  # only an untouched message opens: the sender's own bytes
    return check_message(body)


# ---------------------------------------------------------------------------------------------
# ARCOS

def _checksum(body: bytes) -> int:
    """The ARCOS checksum, written again from the protocol's description (pairs big-endian, the
    odd byte XOR-ed into the low byte)."""
    words = sum((body[i] << 8) | body[i + 1] for i in range(0, len(body) - 1, 2)) & 0xFFFF
    return words ^ body[-1] if len(body) % 2 else words


def _frame(body: bytes) -> bytes:
    c = _checksum(body)
    return b"\xfa\xfb" + bytes([len(body) + 2]) + body + bytes([c >> 8, c & 0xFF])


_BODIES = st.one_of(st.binary(min_size=1, max_size=198),
                    st.tuples(st.sampled_from([0x32, 0x33]), st.binary(min_size=19, max_size=80)).map(
                        lambda t: bytes([t[0]]) + t[1]),
                    st.binary(min_size=0, max_size=120).map(lambda b: b"\x20" + b),
                    st.binary(min_size=0, max_size=40).map(lambda b: b"\x02" + b))


@st.composite
def arcos_streams(draw) -> list[bytes]:
    """Chunks of a byte stream: valid packets (of random bodies, SIP-, CONFIG- and SYNC2-like ones),
    some with flipped bits, wrong counts or checksums, cut short, among garbage."""
    parts = []
    for _ in range(draw(st.integers(0, 8))):
        kind = draw(st.integers(0, 5))
        body = draw(_BODIES)
        pkt = _frame(body)
        if kind == 1:
            pkt = flipped(pkt, draw)
        elif kind == 2:
            pkt = pkt[:2] + bytes([draw(st.sampled_from([0, 1, 2, 201, 255, len(body) + 1, len(body) + 3]))]) + pkt[3:]
        elif kind == 3:
            pkt = pkt[:-1] + bytes([pkt[-1] ^ 0x01])
        elif kind == 4:
            pkt = draw(st.binary(max_size=60)) + draw(st.sampled_from([b"\xfa", b"\xfa\xfb", b"\xfb"]))
        parts.append(pkt)
    stream = b"".join(parts)
    cuts = sorted(draw(st.lists(st.integers(0, len(stream)), max_size=6)))
    return [stream[a:b] for a, b in zip([0] + cuts, cuts + [len(stream)])]


def check_arcos(chunks: list[bytes]) -> str:
    from roverbed.drivers import arcos

    s = arcos.PacketStream(max_buffer=512)
    bodies = []
    for c in chunks:
        bodies += s.feed(c)
        assert s.pending <= 512
    assert s.packets == len(bodies)
    for body in bodies:
        assert 1 <= len(body) <= arcos.MAX_COUNT - 2
        framed = _frame(body)
        assert arcos.parse_packets(bytearray(framed)) == [body]
        _check_decoders(body)
    # the driver and the emulator's firmware take any packet body without raising
    _check_firmware(bodies)
    return "accepted" if bodies else "refused"


def _check_decoders(body: bytes) -> None:
    from roverbed.drivers import arcos

    sip = arcos.SIP.decode(body)
    if sip is not None:
        assert 0 <= sip.x < 2**15 and 0 <= sip.y < 2**15 and -2**15 <= sip.th < 2**15
        assert 0 <= sip.battery < 256 and len(sip.sonars) <= 255
        again = arcos.SIP.decode(arcos.parse_packets(bytearray(sip.encode()))[0])
        assert again == sip, (sip, again)
        params = arcos.robot_params("p3at")
        assert math.isfinite(params.heading_rad(sip.th)) and math.isfinite(params.position_m(sip.x))
    cfg = arcos.Config.decode(body)
    if cfg is not None:
        again = arcos.Config.decode(arcos.parse_packets(bytearray(cfg.encode()))[0])
        assert again == cfg
    sync = arcos.SyncReply.decode(body)
    if sync is not None:
        assert all(isinstance(v, str) for v in (sync.name, sync.type, sync.subtype))
    cmd = arcos.decode_command(body)
    if cmd is not None:
        assert cmd.command == body[0]
        assert cmd.arg is None or isinstance(cmd.arg, bytes) or -0xFFFF <= cmd.arg <= 0xFFFF


_FIRMWARE = []


def _check_firmware(bodies: list[bytes]) -> None:
    from roverbed.drivers import arcos
    from roverbed.fleet.arcos_server import Firmware

    if not _FIRMWARE:
        _FIRMWARE.append(Firmware(arcos.robot_params("p3at"), "fuzz"))
    fw = _FIRMWARE[0]
    opening = [bytes([arcos.SYNC0]), bytes([arcos.SYNC1]), bytes([arcos.SYNC2]), bytes([arcos.OPEN]),
               arcos.packet(arcos.ENABLE, 1)[3:-2]]
    now = 1000.0
    for body in opening + bodies:
        fw.receive(body, now)
        out = fw.cycle(now)
        assert out is None or arcos.parse_packets(bytearray(out))
        v, dv = fw.command(now + 0.05, 0.05)
        assert math.isfinite(v) and math.isfinite(dv)
        fw.moved(len(body) % 3 == 0)           # now and then the world holds the body (a wall)
        assert math.isfinite(fw.battery_v) and 0 <= fw.stall <= 0x0101
        now += 0.1
    fw.receive(bytes([arcos.CLOSE]), now)


def single_bodies() -> st.SearchStrategy:
    return _BODIES


def check_body(body: bytes) -> str:
    """A packet body straight into the decoders."""
    from roverbed.drivers import arcos

    _check_decoders(body)
    got = [arcos.SIP.decode(body), arcos.Config.decode(body), arcos.SyncReply.decode(body),
           arcos.decode_command(body)]
    return "accepted" if any(g is not None for g in got) else "refused"


# ---------------------------------------------------------------------------------------------
# CSV files: calibration observations and surveys, receiver measurements, circle-test tracks

def _observations_text() -> str:
    from roverbed.igps.calibration_io import format_observations

    rng = np.random.default_rng(3)
    point = np.repeat(np.arange(6), 2)
    tid = np.tile([1, 2], 6)
    sweep = rng.uniform(0, 2 * math.pi, (12, 2))
    return format_observations([f"p{i}" for i in range(6)], point, tid, sweep, bar=(0, 1), comment="fuzz seed")


OBSERVATIONS_TEXT = _observations_text()
SURVEY_TEXT = "point,x_m,y_m,z_m\np0,0,0,0\np1,1,0,0\np2,0,1,0\np3,1,1,0.5\n"
MEASUREMENTS_TEXT = ("# seed\ntime_s,receiver,transmitter,azimuth_deg,elevation_deg\n"
                     "0.0,r1,1,30.0,10.0\n0.0,r1,2,120.0,12.0\n0.1,r1,1,,\n0.1,r1,2,121.0,11.0\n")
TIMINGS_TEXT = "time_s,receiver,transmitter,t1_s,t2_s\n0.0,r1,1,0.001,0.01\n0.0,r1,2,0.002,0.012\n"
TRACK_TEXT = "t,x,y\n" + "".join(f"{0.1 * k:.2f},{math.cos(0.1 * k):.6f},{math.sin(0.1 * k):.6f}\n"
                                 for k in range(12))

_CELL = st.one_of(st.sampled_from(["", " ", "1", "-1", "0.5", "1e308", "1e400", "nan", "inf", "-inf", "1_0", "١",
                                   "0x10", "99999999999999999999999", "9223372036854775808", "-0", "bar", "BAR",
                                   "p0", "p1", '"', '"a,b"', "\x00", "a" * 200, "1" * 5000]),
                  st.text(max_size=6), st.integers(-5, 400).map(str), st.floats().map(repr))


@st.composite
def csv_texts(draw, seed: str, columns: list[str]) -> str:
    """CSV text: the seed file with cells replaced, lines dropped, doubled or cut; a random table of
    the format's columns; or garbage."""
    how = draw(st.integers(0, 9))
    if how <= 4:
        lines = seed.splitlines()
        for _ in range(draw(st.integers(1, 4))):
            i = draw(st.integers(0, len(lines) - 1))
            cells = lines[i].split(",")
            op = draw(st.integers(0, 4))
            if op <= 2:
                cells[draw(st.integers(0, len(cells) - 1))] = draw(_CELL)
                lines[i] = ",".join(cells)
            elif op == 3:
                lines.insert(i, lines[i])
            elif len(lines) > 1:
                del lines[i]
        return "\n".join(lines) + draw(st.sampled_from(["\n", "", "\r\n", "\n\n#x\n"]))
    if how <= 7:
        cols = draw(st.lists(st.sampled_from(columns + ["x", "role", ""]), min_size=1, max_size=len(columns) + 1))
        rows = draw(st.lists(st.lists(_CELL, min_size=len(cols), max_size=len(cols)), max_size=6))
        return "\n".join(",".join(r) for r in [cols] + rows) + "\n"
    if how == 8:
        return flipped(seed.encode(), draw).decode("utf-8", errors="replace")
    return draw(st.text(max_size=300))


def check_observations(text: str) -> str:
    from roverbed.igps.calibration_io import parse_observations, parse_survey
    from roverbed.igps.room import default_room

    try:
        table = parse_observations(text, "obs.csv")
        tx, sweep = table.sweep(default_room())
    except InputError as e:
        return one_line(e, "obs.csv")
    K = len(table.point)
    assert K >= 1 and table.values.shape == (K, 2) and sweep.shape == (K, 2) and tx.shape == (K,)
    assert np.isfinite(table.values).all()
    seen = np.isfinite(sweep).all(axis=1)
    assert ((sweep[seen] >= 0) & (sweep[seen] < 2 * math.pi)).all()
    assert len(set(zip(table.point.tolist(), table.transmitter_id.tolist()))) == K
    if table.bar is not None:
        assert len(set(table.bar)) == 2
    try:
        idx, xyz = parse_survey(SURVEY_TEXT, table.labels, "survey.csv")
        assert np.isfinite(xyz).all() and len(set(idx.tolist())) == len(idx) >= 3
    except InputError as e:
        one_line(e, "survey.csv")
    return "accepted"


def check_survey(text: str) -> str:
    from roverbed.igps.calibration_io import parse_survey

    try:
        idx, xyz = parse_survey(text, ["p0", "p1", "p2", "p3", "p4"], "survey.csv")
    except InputError as e:
        return one_line(e, "survey.csv")
    assert len(idx) >= 3 and len(set(idx.tolist())) == len(idx) and np.isfinite(xyz).all() and xyz.shape[1] == 3
    return "accepted"


def check_measurements(text: str) -> str:
    from roverbed.igps.measurements import read_measurements
    from roverbed.igps.room import default_room

    path = _write("measurements.csv", text.encode("utf-8", errors="surrogatepass"))
    room = default_room()
    try:
        m = read_measurements(path, room)
    except InputError as e:
        return one_line(e, str(path))
    B = len(m.time)
    assert B >= 1 and m.sweep.shape == (B, len(room), 2) and np.isfinite(m.time).all()
    seen = np.isfinite(m.sweep)
    assert ((m.sweep[seen] >= 0) & (m.sweep[seen] < 2 * math.pi)).all()
    return "accepted"


def check_track(text: str) -> str:
    from roverbed.experiments.control import _read_track

    path = _write("track.csv", text.encode("utf-8", errors="surrogatepass"))
    try:
        t, x, y = _read_track(str(path))
    except InputError as e:
        return one_line(e, str(path))
    assert len(t) >= 5 and np.isfinite(t).all() and np.isfinite(x).all() and np.isfinite(y).all()
    assert (np.diff(t) > 0).all()
    return "accepted"


# ---------------------------------------------------------------------------------------------
# plan files (roverbed command plan --file), TOML or JSON

@st.composite
def plan_files(draw) -> tuple[str, bytes]:
    wp = st.one_of(st.lists(st.tuples(_ON_FLOOR, _ON_FLOOR).map(list), min_size=1, max_size=4),
                   json_values("json"), st.just([]), st.just([[1, 2, 3]]), st.just([["1", "2"]]),
                   st.just([[2**70, 1]]))
    doc = draw(st.fixed_dictionaries({"waypoints": wp}, optional={"speed": st.one_of(
        st.floats(allow_nan=True), st.integers(), st.text(max_size=3), st.booleans()), "x": st.integers()}))
    suffix = draw(st.sampled_from([".json", ".toml"]))
    how = draw(st.integers(0, 4))
    if how <= 2:
        data = dumps(doc) if suffix == ".json" else (toml_text(doc) or "").encode()
        if data:
            return suffix, data
    if how == 3:
        n = draw(st.integers(1, 5000))
        return suffix, (b'{"waypoints": ' + b"[" * n + b"]" * n + b"}") if suffix == ".json" else \
            b"waypoints = " + b"[" * n + b"]" * n
    return suffix, draw(st.binary(max_size=100))


def check_plan_file(file: tuple[str, bytes]) -> str:
    from roverbed.experiments.fleet import read_plan_file

    suffix, data = file
    path = _write("plan" + suffix, data)
    try:
        wp, speed = read_plan_file(str(path))
    except InputError as e:
        return one_line(e, str(path))
    assert isinstance(wp, np.ndarray) and wp.dtype == float
    assert speed is None or isinstance(speed, float)
    return "accepted"


# ---------------------------------------------------------------------------------------------
# run logs (MCAP)

def _run_log_bytes() -> bytes:
    """A small run log as the simulator writes one: /run, /rover/plan, truth, commands for 2 rovers."""
    from roverbed.runlog import RunLogWriter

    path = WORK / "seed.mcap"
    run = dict(name="fuzz", description="", scenario="x = 1", seed=1, mode="thesis", duration_s=2.0,
               sensor_rate_hz=20.0, loop_period_s=0.2, law="ground_track", kv=4.8, tau_s=2.0,
               max_intercept_rad=0.785, vehicle="slip", designed_for_width_m=None, live=False, t0_epoch_s=None,
               fleet=None)
    with RunLogWriter(path, metadata={"scenario": "fuzz"}, chunk_size=512) as w:
        w.write("/run", 0.0, **run)
        w.write("/rover/plan", 0.0, rover=[1, 2], waypoints=[[[5.0, 0.0], [5.0, 5.0]], [[0.0, 5.0], [5.0, 5.0]]],
                count=[2, 2], start_x=[0.0, 0.0], start_y=[0.0, 0.0], start_heading=[0.0, 1.5],
                speed_mps=[0.25, 0.25], acceptance_radius_m=[0.1, 0.1])
        for k in range(10):
            t = 0.2 * k
            w.write("/rover/truth", t, rover=[1, 2], time=[t, t], x=[0.05 * k, 0.0], y=[0.0, 0.05 * k],
                    heading=[0.0, 1.57])
            w.write("/rover/command", t, rover=[1, 2], time=[t, t], v=[0.25, 0.25], dv=[0.0, 0.0],
                    heading_desired=[0.0, 1.57], cross_track=[0.0, 0.0], target=[0, 0], done=[False, k == 9])
            w.write("/rover/estimate", t, rover=[1, 2], time=[t, t], x=[0.05 * k, 0.0], y=[0.0, 0.05 * k],
                    vx=[0.25, 0.0], vy=[0.0, 0.25], heading=[0.0, 1.57])
            w.flush()
    return path.read_bytes()


RUN_LOG = _run_log_bytes()
_TOPICS = ["/run", "/rover/plan", "/rover/truth", "/rover/command", "/rover/estimate", "/fleet/event", "/x"]


@st.composite
def run_logs(draw) -> bytes:
    """A run log: the seed cut short or with flipped bits, a well-formed MCAP file whose messages
    are garbage (random bytes, random JSON, declared topics with fields of the wrong shape), or
    random bytes."""
    how = draw(st.integers(0, 9))
    if how <= 3:
        return flipped(RUN_LOG, draw)
    if how <= 8:
        from mcap.writer import Writer

        buf = io.BytesIO()
        w = Writer(buf)
        w.start(profile="roverbed", library="fuzz")
        if draw(st.integers(0, 9)):
            w.add_metadata("roverbed", draw(st.one_of(st.just({"format_version": "1", "scenario": "fuzz"}),
                                                      st.dictionaries(st.text(max_size=5), st.text(max_size=5),
                                                                      max_size=3))))
        channels = {}
        for _ in range(draw(st.integers(0, 12))):
            topic = draw(st.sampled_from(_TOPICS))
            if topic not in channels:
                channels[topic] = w.register_channel(topic, "json", 0)
            data = draw(st.one_of(_log_message(topic), st.binary(max_size=40),
                                  json_values("json").map(dumps)))
            w.add_message(channels[topic], log_time=0, data=data, publish_time=0)
        w.finish()
        return buf.getvalue()
    return draw(st.binary(max_size=300))


def _log_message(topic: str) -> st.SearchStrategy:
    from roverbed.runlog.schema import TOPICS

    tp = TOPICS.get(topic)
    num = st.one_of(st.floats(-10, 10), st.none(), st.sampled_from([math.nan, 1e308, -1e308]), st.integers(-3, 3),
                    st.text(max_size=2), st.booleans())
    if tp is None:
        return st.dictionaries(st.text(max_size=4), num, max_size=3).map(dumps)
    n = st.integers(0, 3)

    @st.composite
    def msg(draw):
        r = draw(n)
        d: dict[str, Any] = {"t": draw(st.one_of(st.floats(0, 10), num))}
        if tp.per_rover:
            d["rover"] = draw(st.one_of(st.just(list(range(1, r + 1))), st.lists(num, max_size=3), num))
        for f in tp.fields:
            if f.optional and draw(st.booleans()):
                continue
            if draw(st.integers(0, 15)) == 0:
                continue
            size = r if tp.per_rover else None
            if f.shape:
                cell = st.lists(st.one_of(st.lists(num, min_size=2, max_size=2), num), max_size=3)
            else:
                cell = num
            d[f.name] = draw(st.lists(cell, min_size=size, max_size=size) if size is not None
                             else st.one_of(cell, json_values("json")))
        return dumps(d)

    return msg()


def check_run_log(data: bytes) -> str:
    from roverbed.analysis.metrics import run_metrics
    from roverbed.runlog import RunLog, read_log

    path = _write("run.mcap", data)
    try:
        log = read_log(path)
    except InputError as e:
        return one_line(e, str(path))
    assert isinstance(log, RunLog) and isinstance(log.metadata, dict)
    for topic, msgs in log.messages.items():
        assert isinstance(topic, str)
        for m in msgs:
            assert isinstance(m, dict) and isinstance(m.get("t"), (int, float)) and math.isfinite(m["t"])
    # what `roverbed report` computes from a log: a result, or a one-line refusal
    try:
        run_metrics(log)
    except InputError as e:
        one_line(e, str(path))
    return "accepted"


# ---------------------------------------------------------------------------------------------
# the real robot's driver options, and the command line's lists (rover ids, waypoints)

def driver_options() -> st.SearchStrategy:
    from roverbed.schema.driver import P3ATSpec

    return values(P3ATSpec, "json")


def check_driver_options(doc: Any) -> str:
    from roverbed.schema import convert
    from roverbed.schema.driver import P3ATSpec

    try:
        spec = convert(doc, P3ATSpec, "--robot options")
    except InputError as e:
        return one_line(e, "--robot options")
    check_bounds(spec, P3ATSpec)
    return "accepted"


_TOKENS = st.sampled_from(["1", "-", ",", " ", ";", "0", "50", "1e308", "nan", "inf", "-1", "x", "1000001",
                           "99999999999999999999", "1-100000", "2,3", "1.5", "\t", "١"])


def command_line_lists() -> st.SearchStrategy:
    return st.tuples(st.sampled_from(["ids", "waypoints"]),
                     st.one_of(st.lists(_TOKENS, max_size=8).map("".join), st.text(max_size=20)))


def check_command_line_list(arg: tuple[str, str]) -> str:
    from roverbed.experiments.fleet import parse_ids, parse_waypoints
    from roverbed.schema.messages import MAX_ID
    from roverbed.schema.mission import MAX_ROVERS

    kind, text = arg
    try:
        out = parse_ids(text) if kind == "ids" else parse_waypoints(text)
    except InputError as e:
        return one_line(e)
    if kind == "ids":
        assert 1 <= len(out) <= MAX_ROVERS and len(set(out)) == len(out) and all(0 <= i <= MAX_ID for i in out)
    else:
        assert out.ndim == 2 and out.shape[1] == 2 and len(out) >= 1
    return "accepted"


# ---------------------------------------------------------------------------------------------

def _cases() -> dict[str, Case]:
    rooms, scenarios = room_documents(), scenario_documents()
    cases = [
        Case("mission TOML", file_bytes(scenarios, "scenario"), check_scenario_file),
        Case("mission TOML, run 1 s", file_bytes(scenarios, "scenario"), check_scenario_run, warm_scenario_run),
        Case("room TOML", file_bytes(rooms, "room"), check_room_file),
        Case("fleet message", message_payloads(), check_message),
        Case("authenticated message", sealed_payloads(), check_sealed),
        Case("ARCOS stream", arcos_streams(), check_arcos),
        Case("ARCOS packet body", single_bodies(), check_body),
        Case("calibration observations CSV", csv_texts(OBSERVATIONS_TEXT,
                                                       ["point", "transmitter", "sweep1_deg", "sweep2_deg", "role",
                                                        "t1_s", "t2_s", "azimuth_deg"]), check_observations),
        Case("calibration survey CSV", csv_texts(SURVEY_TEXT, ["point", "x_m", "y_m", "z_m"]), check_survey),
        Case("measurements CSV", st.one_of(csv_texts(MEASUREMENTS_TEXT, ["time_s", "receiver", "transmitter",
                                                                         "azimuth_deg", "elevation_deg"]),
                                           csv_texts(TIMINGS_TEXT, ["time_s", "receiver", "transmitter", "t1_s",
                                                                    "t2_s"])), check_measurements),
        Case("circle-test track CSV", csv_texts(TRACK_TEXT, ["t", "x", "y"]), check_track),
        Case("plan file", plan_files(), check_plan_file),
        Case("run log MCAP", run_logs(), check_run_log),
        Case("driver options", driver_options(), check_driver_options),
        Case("command-line ids and waypoints", command_line_lists(), check_command_line_list),
    ]
    return {c.name: c for c in cases}


CASES = _cases()
