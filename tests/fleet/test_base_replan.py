"""Re-planning at the base, in-process (no network): plan revisions, their dispatch and resumption,
manual plans left alone, the planner's calls and its failures. The base's clock is the test's."""

from __future__ import annotations

import fnmatch
import json
import math

import numpy as np
import pytest

from roverbed.fleet.base import BaseStation, plans_not_taken, read_fleet_log
from roverbed.fleet.messages import Command, Heartbeat, Plan, RoverState, key
from roverbed.planning import FleetView, PlannerError, PlanUpdate
from roverbed.sim.scenario import load_scenario

from fleetprocs import write_mission

T0 = 10_000.0
LEAD = 2.0
ROVERS = [dict(id=1, x=2.0, y=2.0, h=0.0, wp="[[4.0, 2.0], [6.0, 2.0]]"),
          dict(id=2, x=2.0, y=4.0, h=90.0, wp="[[2.0, 6.0]]")]


class Clock:
    def __init__(self, t: float):
        self.t = t

    def __call__(self) -> float:
        return self.t


class Bus:
    """What the base uses of a bus: handlers by key pattern (``*`` one chunk), what it published."""

    fleet = "t"

    def __init__(self):
        self.reasons: list[str] = []
        self.sent: list[tuple[str, object]] = []
        self.handlers: list[tuple[str, object]] = []

    def subscribe(self, key_expr, handler, *, expect=None, link=None):
        self.handlers.append((key_expr, handler))

    def publish(self, key_expr, message, *, droppable=None):
        self.sent.append((key_expr, message))

    def deliver(self, key_expr, message):
        for pattern, handler in self.handlers:
            if fnmatch.fnmatchcase(key_expr, pattern) and key_expr.count("/") == pattern.count("/"):
                handler(key_expr, message)

    def plans(self, rover=None) -> list[Plan]:
        return [m for k, m in self.sent if isinstance(m, Plan) and (rover is None or m.rover == rover)]

    def commands(self) -> list[tuple[str, Command]]:
        return [(k, m) for k, m in self.sent if isinstance(m, Command)]


@pytest.fixture
def rig(tmp_path):
    sc = load_scenario(str(write_mission(tmp_path / "m.toml", ROVERS, duration=30.0)))
    bus, clock = Bus(), Clock(T0 - LEAD)
    base = BaseStation(bus, sc, tmp_path / "out", lead_s=LEAD, clock=clock)
    yield base, bus, clock, tmp_path / "out"
    base.writer.close()


def beat(bus, rid, plan_id, boot="b"):
    bus.deliver(key("t", "rover", rid, "heartbeat"), Heartbeat("rover", T0, rid, plan_id, f"{boot}{rid}"))


def state(bus, rid, t, mode, plan_id, x, y, heading=0.0, waypoint=0, n=1):
    bus.deliver(key("t", "rover", rid, "state"),
                RoverState(rid, t, np.array([x, y]), np.array([0.2, 0.0]), heading, mode, "ok", 0.02, plan_id,
                           waypoint, n, 0.25, 0.0, 0.0))


def test_an_update_is_a_new_revision_from_where_the_rover_is_sent_now_and_recorded(rig):
    base, bus, clock, out = rig
    mission_id = base.plan_id(2)
    assert mission_id == f"test/2/{base.token}" and len(base.token) == 16  # 64 random bits: not guessable
    clock.t = T0 + 3.0
    state(bus, 2, T0 + 2.9, "running", mission_id, 2.01, 4.7, heading=1.5)
    pid = base.replan(PlanUpdate(2, np.array([[5.0, 5.0], [6.0, 6.0]]), speed=0.2))
    assert pid == mission_id + "/1" and base.plan_id(2) == pid
    (plan,) = bus.plans(2)
    assert plan.plan_id == pid and plan.first_waypoint == 0 and plan.speed == 0.2
    np.testing.assert_allclose(plan.waypoints, [[5.0, 5.0], [6.0, 6.0]])
    np.testing.assert_allclose(plan.start, [2.01, 4.7, 1.5])  # the rover's last reported pose
    assert plan.start_time == T0 + 3.0  # None: now
    assert plan.onboard == base.scenario.onboard
    # a second update is a second revision; a start time is of the run, a speed None the controller's
    base.replan(PlanUpdate(2, np.array([[7.0, 7.0]]), start_time_s=5.0))
    plan2 = bus.plans(2)[-1]
    assert plan2.plan_id == mission_id + "/2" and plan2.start_time == T0 + 5.0
    assert plan2.speed == base.scenario.controller.speed_mps
    base.record()
    base.writer.close()
    ups = read_fleet_log(out).messages["/planner/update"]
    assert [(u["rover"], u["revision"]) for u in ups] == [(2, 1), (2, 2)]
    assert ups[0]["waypoints"] == [[5.0, 5.0], [6.0, 6.0]] and ups[0]["speed"] == 0.2
    assert ups[1]["speed"] is None and ups[1]["start_time"] == pytest.approx(5.0)  # null: NaN, the controller's
    assert ups[0]["t"] == pytest.approx(3.0) and ups[0]["start_time"] == pytest.approx(3.0)


def test_a_speed_only_update_resends_the_plan_held_from_the_progress_made_at_the_new_speed(rig):
    base, bus, clock, out = rig
    mission_id = base.plan_id(2)
    clock.t = T0 + 3.0
    state(bus, 2, T0 + 2.9, "running", mission_id, 2.01, 4.7, waypoint=0)
    base.replan(PlanUpdate(2, None, speed=0.4))
    (plan,) = bus.plans(2)
    spec = base.scenario.rovers[base._index[2]]
    np.testing.assert_allclose(plan.waypoints, spec.waypoints)   # the mission's plan, unchanged
    assert plan.speed == 0.4 and plan.plan_id == mission_id + "/1"
    base.record()
    base.writer.close()
    (u,) = read_fleet_log(out).messages["/planner/update"]
    assert u["waypoints"] == [] and u["speed"] == 0.4   # recorded as a speed change, no new legs


def test_an_update_before_the_start_starts_at_the_start_from_the_mission_pose(rig):
    base, bus, clock, _ = rig
    base.replan(PlanUpdate(1, np.array([[3.0, 3.0]])))
    (plan,) = bus.plans(1)
    assert plan.start_time == T0
    np.testing.assert_allclose(plan.start, [2.0, 2.0, 0.0])


def test_the_newest_revision_is_resent_until_held_and_a_restarted_rover_resumes_it(rig):
    base, bus, clock, _ = rig
    beat(bus, 1, None)
    base.dispatch(clock.t)
    assert [p.plan_id for p in bus.plans(1)] == [base.plan_id(1)]
    beat(bus, 1, base.plan_id(1))
    clock.t = T0 + 2.0
    state(bus, 1, clock.t, "running", base.plan_id(1), 3.0, 2.0)
    pid = base.replan(PlanUpdate(1, np.array([[3.0, 4.0], [3.0, 6.0], [3.0, 8.0]])))
    n = len(bus.plans(1))
    base.dispatch(clock.t + 0.1)  # sent a moment ago: not again yet
    assert len(bus.plans(1)) == n
    base.dispatch(clock.t + 0.6)  # the heartbeat still shows the older revision: sent again
    assert bus.plans(1)[-1].plan_id == pid and len(bus.plans(1)) == n + 1
    beat(bus, 1, pid)
    base.dispatch(clock.t + 1.2)  # held: no more
    assert len(bus.plans(1)) == n + 1
    # it drives to waypoint 2 of the update, and is restarted: it holds nothing and a new boot
    state(bus, 1, clock.t + 5.0, "running", pid, 3.1, 6.2, heading=1.6, waypoint=2, n=3)
    beat(bus, 1, None, boot="again")
    base.dispatch(clock.t + 6.0)
    plan = bus.plans(1)[-1]
    assert plan.plan_id == pid and plan.first_waypoint == 2  # the newest revision, from where it was on it
    np.testing.assert_allclose(plan.waypoints, [[3.0, 4.0], [3.0, 6.0], [3.0, 8.0]])
    np.testing.assert_allclose(plan.start, [3.1, 6.2, 1.6])


def test_a_manual_plan_is_not_fought_but_a_later_update_is_sent_over_it(rig):
    base, bus, clock, out = rig
    beat(bus, 2, None)
    base.dispatch(clock.t)
    beat(bus, 2, base.plan_id(2))
    n = len(bus.plans(2))
    clock.t = T0 + 4.0
    beat(bus, 2, "manual/2/123")  # a person's plan, taken after the base's
    for k in range(10):
        base.dispatch(clock.t + 0.6 * k)
    assert len(bus.plans(2)) == n  # never resent over it
    base.record()
    assert any("rover 2 took a manual plan" in m for m in _events(base, out))
    # the view shows the plan it drives when the base heard it
    bus.deliver(key("t", "rover", 2, "plan"), Plan(2, "manual/2/123", np.array([[9.0, 9.0]]), 0.2, clock.t,
                                                   np.array([2.0, 5.0, 0.0])))
    state(bus, 2, clock.t, "running", "manual/2/123", 2.0, 5.0)
    v = base.view()
    np.testing.assert_allclose(v.waypoints[1], [[9.0, 9.0]])
    assert v.mode[1] == "running" and v.plan_revision[1] == 0
    # an update made after it is newer: sent, and again until held
    pid = base.replan(PlanUpdate(2, np.array([[4.0, 4.0]])))
    base.dispatch(clock.t + 0.6)
    assert [p.plan_id for p in bus.plans(2)[-2:]] == [pid, pid]
    v = base.view()
    assert v.mode[1] == "armed" and v.target[1] == 0 and v.plan_revision[1] == 1  # on its way to the update
    np.testing.assert_allclose(v.waypoints[1], [[4.0, 4.0]])


def test_a_rover_holding_a_plan_of_an_earlier_run_is_sent_this_runs(rig):
    base, bus, clock, out = rig
    for earlier in ("test/1/5000", "manual/1/77"):  # it never held one of this run's plans
        beat(bus, 1, earlier)
        clock.t += 0.6
        base.dispatch(clock.t)
        assert bus.plans(1)[-1].plan_id == base.plan_id(1)
    base.record()
    assert not any("manual" in m for m in _events(base, out))


def test_a_rover_that_does_not_take_its_plan_for_10s_of_resends_is_named_once_and_not_once_it_holds(rig, caplog):
    from roverbed.fleet.base import PLAN_NOT_TAKEN_S

    base, bus, clock, out = rig
    beat(bus, 1, None)                       # its program refuses the plan: the heartbeat never shows it
    t = clock.t
    for k in range(int(PLAN_NOT_TAKEN_S / 0.5) + 10):
        base.dispatch(t + 0.6 * k)
    beat(bus, 2, None)
    for k in range(5):                       # rover 2: resent for 3 s only, then held
        base.dispatch(t + 0.6 * k)
    beat(bus, 2, base.plan_id(2))
    base.dispatch(t + 100.0)
    base.record()
    named = [m for m in _events(base, out) if "has not taken" in m]
    assert len(named) == 1 and named[0].startswith(f"rover 1 has not taken plan {base.plan_id(1)}")
    assert sum("has not taken" in r.getMessage() for r in caplog.records) == 1
    base.writer.close()
    assert plans_not_taken(read_fleet_log(out)) == named   # what `roverbed live` prints at the end


def _events(base, out):
    base.writer.flush()
    from roverbed.runlog import read_log

    return [m["event"] for m in read_log(sorted(out.glob("base-*.mcap"))[-1]).messages.get("/fleet/event", [])]


def test_a_finished_rover_with_an_update_on_its_way_is_not_done(rig):
    base, bus, clock, _ = rig
    clock.t = T0 + 5.0
    for rid in (1, 2):
        state(bus, rid, clock.t, "finished", base.plan_id(rid), 2.0, 2.0 * rid)
    assert base.finished()
    base.replan(PlanUpdate(1, np.array([[5.0, 2.0]])))
    assert not base.finished()  # its finished state is of the older plan
    state(bus, 1, clock.t + 3, "finished", base.plan_id(1), 5.0, 2.0)
    assert base.finished()


class Recorder:
    """A planner that records its calls and answers ``answers`` in turn (then nothing)."""

    period_s = 0.5

    def __init__(self, *answers, start=None):
        self.calls: list[tuple[str, FleetView]] = []
        self.answers = list(answers)
        self._start = start

    def start(self, view):
        self.calls.append(("start", view))
        return self._start

    def update(self, view):
        self.calls.append(("update", view))
        a = self.answers.pop(0) if self.answers else []
        if isinstance(a, Exception):
            raise a
        return a


class Steps:
    """The base loop's ``stop`` event, never set: each wait between loop steps moves the test's
    clock on 1/16 s (exact in binary: the calls fall on the planner's period exactly; the run ends
    at its time up)."""

    def __init__(self, clock):
        self.clock = clock

    def is_set(self) -> bool:
        return False

    def wait(self, timeout=None) -> bool:
        self.clock.t += 0.0625
        return False


def test_the_planner_starts_before_dispatch_and_is_called_every_period_with_the_fleet(tmp_path):
    sc = load_scenario(str(write_mission(tmp_path / "m.toml", ROVERS, duration=2.2)))
    bus, clock = Bus(), Clock(T0 - LEAD)
    planner = Recorder([PlanUpdate(1, np.array([[3.0, 3.0]]))],
                       start=[PlanUpdate(2, np.array([[2.0, 8.0]]))])
    base = BaseStation(bus, sc, tmp_path / "out", lead_s=LEAD, clock=clock, planner=planner)
    for rid in (1, 2):
        beat(bus, rid, None)
    assert base.run(Steps(clock)) == "time up"
    kinds = [c for c, _ in planner.calls]
    assert kinds[0] == "start" and set(kinds[1:]) == {"update"}
    start_view = planner.calls[0][1]
    assert start_view.t == 0.0
    np.testing.assert_allclose(start_view.position, [[2.0, 2.0], [2.0, 4.0]])
    np.testing.assert_allclose(start_view.heading, [0.0, math.pi / 2])
    # rover 2 was never sent the mission's plan: the start's update replaced it
    assert {p.plan_id for p in bus.plans(2)} == {base.plan_id(2)} and base.plan_id(2).endswith("/1")
    times = np.array([v.t for c, v in planner.calls[1:]])
    assert times.tolist() == [0.5, 1.0, 1.5, 2.0]  # every 0.5 s of the run, from 0.5 s on
    v = planner.calls[2][1]
    assert v.plan_revision.tolist() == [1, 1] and v.rovers.tolist() == [1, 2]
    np.testing.assert_allclose(v.waypoints[0], [[3.0, 3.0]])


@pytest.mark.parametrize("answer, words", [
    (ValueError("no path"), "raised ValueError: no path"),
    ("go north", "answered what is not plan updates: expected a list of PlanUpdate, got str"),
    ([PlanUpdate(7, np.array([[1.0, 1.0]]))], "no rover 7"),
    ([PlanUpdate(1, np.array([[np.nan, 1.0]]))], "finite"),
    ([PlanUpdate(1, np.array([[1.0, 1.0]]), speed=5.0)], "speed must be in"),
])
def test_a_failing_planner_halts_the_run_stops_every_rover_and_is_recorded(tmp_path, answer, words):
    sc = load_scenario(str(write_mission(tmp_path / "m.toml", ROVERS, duration=2.0)))
    bus, clock = Bus(), Clock(T0 - LEAD)
    planner = Recorder([], answer, [PlanUpdate(1, np.array([[3.0, 3.0]]))])
    base = BaseStation(bus, sc, tmp_path / "out", lead_s=LEAD, clock=clock, planner=planner)
    for rid in (1, 2):
        beat(bus, rid, None)
    assert base.run(Steps(clock)) == "time up"  # the run is recorded to its end
    assert words in base.planner_error and "Recorder.update at t = 1.0" in base.planner_error
    assert [c for c, _ in planner.calls] == ["start", "update", "update"]  # not asked again
    stops = [(k, c) for k, c in bus.commands() if c.action == "stop"]
    assert stops[0][0] == key("t", "command") and stops[0][1].rover is None  # every rover
    first_stop = bus.sent.index(next(m for m in bus.sent if m[0] == stops[0][0]))
    assert not any(isinstance(m, Plan) for _, m in bus.sent[first_stop:])  # no plan sent after it
    with pytest.raises(PlannerError, match="after the planner failed"):
        base.replan(PlanUpdate(1, np.array([[3.0, 3.0]])))
    log = read_fleet_log(tmp_path / "out")
    (err,) = log.messages["/planner/error"]
    assert words in err["error"] and err["t"] == 1.0
    assert "/planner/update" not in log.messages


def test_a_restarted_base_keeps_the_updates_it_made(rig):
    base, bus, clock, out = rig
    pid = base.replan(PlanUpdate(1, np.array([[5.0, 5.0]]), speed=0.3))
    base.writer.close()
    info = json.loads((out / "run.json").read_text())
    assert info["revisions"]["1"]["revision"] == 1
    bus2 = Bus()
    base2 = BaseStation(bus2, base.scenario, out, lead_s=LEAD, clock=clock)
    assert base2.adopted and base2.plan_id(1) == pid and base2.plan_id(2) == base.plan_id(2)
    beat(bus2, 1, None)
    base2.dispatch(clock.t)
    (plan,) = bus2.plans(1)
    base2.writer.close()
    assert plan.plan_id == pid and plan.speed == 0.3
    np.testing.assert_allclose(plan.waypoints, [[5.0, 5.0]])


def test_done_is_recorded_only_on_the_plan_the_rover_should_drive(rig):
    base, bus, clock, out = rig
    old = base.plan_id(1)
    clock.t = T0 + 3.0
    state(bus, 1, T0 + 2.9, "finished", old, 4.0, 2.0)    # done with the mission's plan
    base.replan(PlanUpdate(1, np.array([[5.0, 3.0]])))
    new = base.plan_id(1)
    state(bus, 1, T0 + 3.05, "finished", old, 4.0, 2.0)   # the update not taken yet: not done
    state(bus, 1, T0 + 3.2, "running", new, 4.1, 2.1)
    state(bus, 1, T0 + 7.0, "finished", new, 5.0, 3.0)    # done with the update
    base.record()
    base.writer.close()
    cmd = read_fleet_log(out).table("/rover/command", ["time", "done"])
    assert cmd["time"][:, 0].tolist() == pytest.approx([2.9, 3.05, 3.2, 7.0])
    assert cmd["done"][:, 0].tolist() == [1.0, 0.0, 0.0, 1.0]
