"""The run-log schema: what the simulator and the base station write is what is declared."""

from __future__ import annotations

import fnmatch
import textwrap
import threading
import time

import numpy as np
import pytest

import roverbed.runlog as runlog
from roverbed.fleet.base import BaseStation
from roverbed.fleet.messages import Command, Heartbeat, RoverState, Truth, key
from roverbed.planning import PlanUpdate
from roverbed.runlog import RunLogWriter, SchemaError, read_log
from roverbed.runlog.schema import TOPICS, topic_table
from roverbed.sim import Simulation, scenario_from_dict

MISSION = """
name = "schema"
duration_s = 3.0
seed = 5
[sensor]
rate_hz = 20.0
[estimator]
mode = "{mode}"
[controller]
design_width_m = 0.58366
acceptance_radius_m = 0.0
[vehicle]
model = "plain"
disturbance = false
[[rover]]
id = 4
start = [4.0, 3.0, 0.0]
waypoints = [[7.0, 3.0], [7.0, 5.0]]
[[rover]]
id = 9
start = [8.0, 9.0, 90.0]
waypoints = [[8.0, 12.0]]
"""


def _scenario(mode: str, **over):
    import tomllib

    data = tomllib.loads(MISSION.format(mode=mode))
    data.update(over)
    return scenario_from_dict(data)


def _assert_as_declared(log, writer: str, ids: list[int], *, absent=(), optional=()) -> None:
    """Every topic a ``writer`` writes is in the log but those ``absent`` (written only when
    something happens), no other, and every message carries exactly its topic's required fields
    and of the optional ones those in ``optional`` (``"topic:field"``) — these rovers are planar and
    wheeled, so no other optional one (per-rover fields with one value per rover of the run)."""
    assert set(log.topics) == {name for name, tp in TOPICS.items() if writer in tp.writers} - set(absent)
    for name, msgs in log.messages.items():
        tp = TOPICS[name]
        want = {"t"} | tp.keys | {o.split(":")[1] for o in optional if o.split(":")[0] == name}
        for m in msgs:
            assert set(m) == want, (name, sorted(set(m) ^ want))
            if tp.per_rover:
                assert m["rover"] == ids
                assert all(len(m[f]) == len(ids) for f in tp.names if f in m), name


def test_package_doc_lists_the_declared_topics_and_fields():
    table = textwrap.indent(topic_table(), "    ")
    assert table in runlog.__doc__
    for tp in TOPICS.values():
        assert tp.name in runlog.__doc__ and tp.doc and all(f.doc for f in tp.fields)


class _ReplanThenFail:
    """A planner that gives rover 9 a new plan at its first call and raises at its second: the
    run writes both planner topics."""

    period_s = 1.0

    def __init__(self):
        self.calls = 0

    def update(self, view):
        self.calls += 1
        if self.calls > 1:
            raise RuntimeError("no more plans")
        return [PlanUpdate(9, np.array([[8.0, 10.0], [9.0, 10.0]]), speed=0.2)]


class LawFailingLate:
    """The built-in law until 2.5 s, then a fault: the run writes the control law's error topic."""

    command_dim = 2

    def __init__(self):
        from roverbed.control import ControllerConfig, WaypointController

        self.law = WaypointController(ControllerConfig())

    def initial_state(self, count):
        return None

    def step(self, plan, plan_state, estimate, state):
        if np.max(estimate.t) > 2.5:
            raise RuntimeError("late fault")
        return self.law.step(plan, plan_state, estimate, state)


@pytest.mark.parametrize("mode", ["thesis", "timestamped"])
def test_simulated_run_writes_exactly_the_declared_topics_and_fields(tmp_path, mode):
    from pathlib import Path

    sc = _scenario(mode, record_sensor=True, controller={"class": f"{Path(__file__).resolve()}:LawFailingLate"})
    with Simulation(sc, tmp_path / "sim.mcap", planner=_ReplanThenFail()) as sim:
        while sim.step_window():
            pass
    log = read_log(tmp_path / "sim.mcap")
    # the rovers stay metres apart: no contact; the plan carries the P3-AT's footprint
    _assert_as_declared(log, "sim", [4, 9], absent={"/rover/contact"}, optional={"/rover/plan:footprint_radius_m"})
    assert len(log.messages["/planner/update"]) == 1 and len(log.messages["/planner/error"]) == 1
    assert len(log.messages["/onboard/error"]) == 1 and "late fault" in log.messages["/onboard/error"][0]["error"]
    run = log.messages["/run"][0]
    assert run["live"] is False and run["fleet"] is None and run["mode"] == mode
    # windows of 1/20 s over 3 s, plus the start: the truth topic has a message per window
    assert len(log.messages["/rover/truth"]) == 61


class InProcessBus:
    """The part of :class:`roverbed.fleet.transport.Bus` the base station uses, with no network:
    handlers by key pattern (``*`` one key chunk), published messages kept."""

    def __init__(self, fleet: str):
        self.fleet = fleet
        self.reasons: list[str] = []
        self.published: list[tuple[str, object]] = []
        self._handlers: list[tuple[str, object]] = []

    def subscribe(self, key_expr, handler, *, expect=None) -> None:
        self._handlers.append((key_expr, handler))

    def publish(self, key_expr, message, *, droppable=None) -> None:
        self.published.append((key_expr, message))

    def deliver(self, key_expr: str, message) -> None:
        for pattern, handler in self._handlers:
            if fnmatch.fnmatchcase(key_expr, pattern) and key_expr.count("/") == pattern.count("/"):
                handler(key_expr, message)


def _state(rid: int, t: float, mode: str, **over) -> RoverState:
    d = dict(rover=rid, t=t, position=np.array([4.0 + 0.1 * rid, 3.0]), velocity=np.array([0.25, 0.0]),
             heading=0.0, mode=mode, health="ok", fix_age=0.05, plan_id=None, waypoint=0, n_waypoints=1,
             v=0.25, dv=0.01, cross_track=0.002, heading_desired=0.01)
    d.update(over)
    return RoverState(**d)


def test_base_station_records_exactly_the_declared_topics_and_fields(tmp_path):
    sc = _scenario("timestamped")
    bus = InProcessBus("schema")
    base = BaseStation(bus, sc, tmp_path / "run", lead_s=0.0, flush_s=0.05)
    now = time.time()
    f = bus.fleet
    for rid in (4, 9):
        bus.deliver(key(f, "rover", rid, "heartbeat"), Heartbeat("rover", now, rover=rid, boot=f"b{rid}"))
    base.dispatch(now)                                                     # plans sent: events
    base.replan(PlanUpdate(4, np.array([[7.0, 4.0]]), speed=0.2))           # a plan update
    base.halt("planner P.update at t = 0.00 s raised ValueError: no")      # a planner's failure
    for k, mode in enumerate(["running", "running", "finished"]):
        bus.deliver(key(f, "rover", 4, "state"), _state(4, now + 0.1 * k, mode, plan_id=base.plan_id(4)))
    bus.deliver(key(f, "rover", 9, "state"), _state(9, now, "estopped", reason="estop", estop_t=now - 0.01))
    # released and driven to its end: a run does not end on an emergency-stopped rover
    bus.deliver(key(f, "rover", 9, "state"), _state(9, now + 0.2, "finished", plan_id=base.plan_id(9)))
    bus.deliver(key(f, "world", "truth"), Truth(now, np.array([9, 4]), np.array([[8.0, 9.1, 1.5], [4.2, 3.0, 0.0]])))
    bus.deliver(key(f, "command"), Command("estop", now, None, 1))
    bus.deliver(key(f, "rover", 9, "command"), Command("stop", now, 9, 2))
    bus.reasons.append("junk on a rover key")                              # a rejected message
    assert base.run(threading.Event()) == "all rovers done"
    log = read_log(tmp_path / "run" / "run.mcap")
    _assert_as_declared(log, "base", [4, 9], absent={"/rover/contact"}, optional={"/rover/plan:footprint_radius_m"})
    run = log.messages["/run"][0]
    assert run["live"] is True and run["fleet"] == "schema" and run["t0_epoch_s"] == pytest.approx(base.t0)
    assert len(log.messages["/fleet/command"]) == 2


def test_base_station_records_the_altitudes_a_world_of_airborne_bodies_publishes(tmp_path):
    sc = _scenario("timestamped")
    bus = InProcessBus("schema")
    base = BaseStation(bus, sc, tmp_path / "run", lead_s=0.0, flush_s=0.05)
    now = time.time()
    f = bus.fleet
    bus.deliver(key(f, "world", "truth"), Truth(now, np.array([9, 4]), np.zeros((2, 3)), np.array([1.5, 0.25])))
    bus.deliver(key(f, "world", "truth"), Truth(now + 0.05, np.array([4]), np.zeros((1, 3)), np.array([0.5])))
    base.record()
    base.writer.close()
    (seg,) = (tmp_path / "run").glob("base-*.mcap")
    msgs = read_log(seg).messages["/rover/truth"]
    assert len(msgs) == 2                                         # the log's rover order 4, 9; 9 not in the second
    np.testing.assert_array_equal(np.asarray(msgs[0]["z"], dtype=float), [0.25, 1.5])
    np.testing.assert_array_equal(np.asarray(msgs[1]["z"], dtype=float), [0.5, np.nan])


def _fix_fields(r: int, **over):
    d = {"rover": list(range(r)), "time": np.zeros(r), "x": np.zeros(r), "y": np.zeros(r), "z": np.zeros(r),
         "status": np.zeros(r, dtype=int), "cov_xx_mm2": np.ones(r), "cov_xy_mm2": np.zeros(r),
         "cov_yy_mm2": np.ones(r)}
    d.update(over)
    return {k: v for k, v in d.items() if v is not None}


@pytest.mark.parametrize("fields, words", [
    (_fix_fields(2, zz=np.zeros(2)), "topic /rover/fix: field 'zz' is not declared"),
    (_fix_fields(2, cov_yx_mm2=np.zeros(2), cov_xy_mm2=None), "field 'cov_yx_mm2' is not declared "
                                                              r"\(did you mean 'cov_xy_mm2'\?\)"),
    (_fix_fields(2, z=None), "topic /rover/fix: field 'z' is missing"),
    (_fix_fields(2, rover=None), "topic /rover/fix: field 'rover' is missing"),
    (_fix_fields(2, x=np.zeros(3)), "topic /rover/fix: field 'x' must have one value per rover \\(2\\), got 3"),
    (_fix_fields(2, status=0), "field 'status' must have one value per rover \\(2\\), got a scalar"),
])
def test_writer_refuses_a_message_that_is_not_as_declared(tmp_path, fields, words):
    path = tmp_path / "bad.mcap"
    with RunLogWriter(path) as w:
        w.write("/rover/fix", 0.0, **_fix_fields(2))
        with pytest.raises(SchemaError, match=words):
            w.write("/rover/fix", 0.05, **fields)
    assert len(read_log(path).messages["/rover/fix"]) == 1                # the refused one is not written


def test_writer_refuses_an_undeclared_topic_and_rover_on_a_run_wide_topic(tmp_path):
    with RunLogWriter(tmp_path / "bad.mcap") as w:
        with pytest.raises(SchemaError, match=r"unknown run-log topic '/rover/fixes' \(did you mean '/rover/fix'\?\)"):
            w.write("/rover/fixes", 0.0, **_fix_fields(1))
        with pytest.raises(SchemaError, match="topic /fleet/event: field 'rover' given, "
                                              "but the topic is not per-rover"):
            w.write("/fleet/event", 0.0, rover=[1], event="joined")


def test_reader_refuses_an_undeclared_field_of_a_declared_topic(tmp_path):
    path = tmp_path / "ok.mcap"
    with RunLogWriter(path) as w:
        w.write("/rover/fix", 0.0, **_fix_fields(2))
    log = read_log(path)
    np.testing.assert_array_equal(log.table("/rover/fix", ["rover", "status"])["rover"], [[0, 1]])
    with pytest.raises(SchemaError, match=r"topic /rover/fix: no field 'stat' \(did you mean 'status'\?\)"):
        log.table("/rover/fix", ["stat"])
