"""The schema: every default declared once; the reference docs are the schema's."""

import ast
from pathlib import Path

import pytest

from roverbed.cli import main
from roverbed.schema import DOCUMENTS, walk_fields
from roverbed.schema.mission import MissionSpec, OnboardSpec

SRC = Path(__file__).parents[1] / "src" / "roverbed"
DOCS = Path(__file__).parents[1] / "docs"


def _schema_fields() -> dict[str, tuple | None]:
    """Field name → its allowed values (a Literal's choices) or None, for every schema field."""
    from msgspec import inspect as mi

    from roverbed.schema._convert import unwrap

    out: dict[str, tuple | None] = {}
    for tp in (MissionSpec, OnboardSpec):
        for name, f in walk_fields(tp):
            t = unwrap(f.type)[0]
            out[name.rsplit(".", 1)[-1]] = t.values if isinstance(t, mi.LiteralType) else None
    return out


def _literal_defaults(tree: ast.AST):
    """(value node, name) of every literal default a module declares for a setting: class-level
    field defaults (dataclasses, Structs) and fallbacks ``mapping.get("name", literal)``."""
    for node in ast.walk(tree):
        if isinstance(node, ast.ClassDef):
            for st in node.body:
                if isinstance(st, ast.AnnAssign) and isinstance(st.target, ast.Name) and st.value is not None:
                    yield st.value, st.target.id
        elif (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr == "get"
              and len(node.args) == 2 and isinstance(node.args[0], ast.Constant)):
            yield node.args[1], str(node.args[0].value)


def test_every_schema_default_is_written_once():
    """Each setting a mission can hold has its default written as a literal in one place at most
    (the schema, or the library module the schema takes it from): a second home is how the
    scenario's kv = 4.8 and the controller's 4.669, or the world's receiver height, drifted apart.
    Functions' own parameters (an experiment's seed, a test rig's rate) are not settings and are
    not counted; neither are true/false switches, nor strings outside a field's choices."""
    fields = _schema_fields()
    assert {"rate_hz", "height_m", "loop_period_s", "speed_mps", "max_intercept_deg", "mode"} <= set(fields)
    homes: dict[str, list[str]] = {}
    for path in sorted(SRC.rglob("*.py")):
        for value, name in _literal_defaults(ast.parse(path.read_text(encoding="utf-8"))):
            if name not in fields or not isinstance(value, ast.Constant) or isinstance(value.value, bool) \
                    or value.value is None:
                continue
            if fields[name] is not None and value.value not in fields[name]:
                continue   # another setting of the same name (a transport's mode)
            homes.setdefault(name, []).append(f"{path.relative_to(SRC)}:{value.lineno} {value.value!r}")
    assert {n: h for n, h in homes.items() if len(h) > 1} == {}


def test_literal_default_finder_finds_what_it_looks_for():
    """The walker above sees the forms it claims to (a check that it can fail)."""
    tree = ast.parse("class C:\n    height_m: float = 0.4\n    mode: str = 'thesis'\n"
                     "x = d.get('speed_mps', 0.25)\n")
    assert sorted((n, v.value) for v, n in _literal_defaults(tree)) == [
        ("height_m", 0.4), ("mode", "thesis"), ("speed_mps", 0.25)]


@pytest.mark.parametrize("what", sorted(DOCUMENTS))
def test_reference_docs_are_rendered_from_the_schema(what, capsys):
    from roverbed.schema import driver, messages, room

    assert main(["schema", what]) == 0
    printed = capsys.readouterr().out
    assert (DOCS / f"{what}-schema.md").read_text(encoding="utf-8").strip() == printed.strip()
    types = {"mission": [MissionSpec], "room": [room.RoomSpec], "driver": [driver.P3ATSpec],
             "messages": [messages.Plan, messages.Command, messages.RoverState, messages.Heartbeat,
                          messages.SensorSample, messages.WheelCommand, messages.Truth, messages.PositionFix]}[what]
    for tp in types:
        assert f"## {tp.__name__}" in printed
        for name, _ in walk_fields(tp):   # every declared field has a row
            assert f"| `{name.rsplit('.', 1)[-1]}` |" in printed, name
