"""The rover program's control: each rover of a program at its plan's own speed in one batch (they
arrive at L/v), a new plan for a rover on its way driven from where it is (its estimate and its
positioning's frame kept), a researcher's law (defined in this file) that fails stops the rovers
with the error as the reason, one that cannot be made is a refused plan; and a law of this file
through ``roverbed live`` on loopback.

The rovers are driven in-process on a fake bus by an exact kinematic world (x' = V cos θ,
θ' = ΔV / W) whose true poses are the fixes. This file is loaded by the rover programs of the
live test as a user's law file: it imports nothing at the top but numpy, pytest and roverbed."""

import math
from pathlib import Path

import numpy as np
import pytest

from roverbed.control import ControllerConfig, WaypointController
from roverbed.drivers.base import Fix, RobotStatus
from roverbed.fleet.messages import Heartbeat, MessageError, Plan
from roverbed.schema.mission import ControllerSpec, EstimatorSpec, OnboardSpec
from roverbed.vehicles import P3AT

HERE = Path(__file__).resolve()
T0 = 1_000.0
DT = 0.05
WIDTH = 0.58


class Steady:
    """The built-in law (a user's class wrapping it): what the rovers drive unless a test says otherwise."""

    command_dim = 2

    def __init__(self, speed_mps=0.25, acceptance_radius_m=0.1):
        self.law = WaypointController(ControllerConfig(speed_mps=speed_mps, acceptance_radius_m=acceptance_radius_m))

    def initial_state(self, count):
        return None

    def step(self, plan, plan_state, estimate, state):
        return self.law.step(plan, plan_state, estimate, state)


class Exploding(Steady):
    """Raises once a rover's estimate is past ``x_max`` (a law with a bug)."""

    def __init__(self, x_max=2.5, **kw):
        super().__init__(**kw)
        self.x_max = x_max

    def step(self, plan, plan_state, estimate, state):
        if (estimate.position[:, 0] > self.x_max).any():
            raise ZeroDivisionError("the law divided by zero")
        return super().step(plan, plan_state, estimate, state)


class KinematicRobot:
    """A robot of the Robot protocol moving exactly with the command in force (θ' = ΔV / WIDTH)."""

    def __init__(self, pose):
        self.pose = np.array(pose, dtype=float)
        self.v = self.dv = 0.0
        self.commands = []
        self.stops = 0

    def command(self, t, v, dv):
        self.v, self.dv = v, dv
        self.commands.append((t, v, dv))

    def stop(self):
        self.v = self.dv = 0.0
        self.stops += 1

    def estop(self):
        self.stop()

    def odometry(self):
        return None

    def status(self):
        return RobotStatus()

    def close(self):
        pass

    def move(self, dt):
        w = self.dv / WIDTH
        x, y, th = self.pose
        if abs(w) < 1e-12:
            self.pose = np.array([x + self.v * dt * math.cos(th), y + self.v * dt * math.sin(th), th])
        else:
            r = self.v / w
            self.pose = np.array([x + r * (math.sin(th + w * dt) - math.sin(th)),
                                  y - r * (math.cos(th + w * dt) - math.cos(th)), th + w * dt])


class TruthPositioning:
    """Exact fixes of its robot's true position; records the anchors it is given."""

    def __init__(self, robot):
        self.robot, self.pending, self.anchors = robot, [], []

    def poll(self):
        out, self.pending = self.pending, []
        return out

    def anchor(self, t, pose):
        self.anchors.append((t, np.array(pose)))


class World:
    """Rovers ``starts`` (R, 3) of one program on a fake bus and a fake clock."""

    def __init__(self, starts, onboard):
        from fleetprocs import FakeBus

        from roverbed.fleet.rover import RoverAgent
        from roverbed.fleet.safety import SafetyConfig

        self.now, self.bus, self.onboard = T0, FakeBus(), onboard
        self.ids = list(range(1, len(starts) + 1))
        self.robots = [KinematicRobot(s) for s in starts]
        self.pos = [TruthPositioning(rb) for rb in self.robots]
        self.agent = RoverAgent(self.bus, self.ids, self.robots, self.pos,
                                SafetyConfig(fix_timeout_s=0.5, link_timeout_s=2.0), clock=lambda: self.now)

    def plan(self, rid, waypoints, speed, plan_id="p1", start_time=T0, start=None):
        start = self.robots[rid - 1].pose if start is None else start
        msg = Plan(rid, plan_id, np.array(waypoints, dtype=float), speed, start_time, np.array(start, dtype=float),
                   0, self.onboard)
        self.bus.handlers[f"roverbed/t/rover/{rid}/plan"](f"roverbed/t/rover/{rid}/plan", msg)

    def step(self):
        for rb in self.robots:
            rb.move(DT)
        self.now += DT
        for p in self.pos:
            p.pending.append(Fix(self.now, np.array([*p.robot.pose[:2], 0.4]), np.eye(3) * 1e-8, True))
        self.bus.handlers["roverbed/t/base/heartbeat"]("roverbed/t/base/heartbeat",
                                                      Heartbeat("base", self.now, None, None, "b", 1))
        self.agent.step(self.now)

    def run_until(self, cond, limit_s):
        for _ in range(int(limit_s / DT)):
            if cond():
                return True
            self.step()
        return cond()

    def states(self, rid):
        return [m for k, m in self.bus.sent if k == f"roverbed/t/rover/{rid}/state"]


TIMESTAMPED = EstimatorSpec(mode="timestamped")
BUILT_IN = OnboardSpec(estimator=TIMESTAMPED)


def _law(name, **params):
    return OnboardSpec(estimator=TIMESTAMPED, controller=ControllerSpec(cls=f"{HERE}:{name}", params=params))


@pytest.mark.parametrize("onboard", [BUILT_IN, _law("Steady")], ids=["built-in", "user's law"])
def test_two_rovers_of_one_program_at_their_own_speeds_arrive_at_length_over_speed(onboard):
    w = World([[2.0, 2.0, 0.0], [2.0, 4.0, 0.0]], onboard)
    w.step()
    length = 2.0
    w.plan(1, [[2.0 + length, 2.0]], 0.2)
    w.plan(2, [[2.0 + length, 4.0]], 0.3)  # another speed: the same batch, its own row
    finished = {}

    def both():
        for rid in (1, 2):
            if rid not in finished and w.agent.modes()[rid - 1] == "finished":
                finished[rid] = w.now
        return len(finished) == 2

    assert w.run_until(both, 30.0)
    assert len(w.agent._ob) == 2 and w.agent._cplan.speed.tolist() == [0.2, 0.3]
    for rid, v in ((1, 0.2), (2, 0.3)):
        commands = w.robots[rid - 1].commands
        assert {c[1] for c in commands} == {v}
        # done within the acceptance radius, (L − 0.1)/v after its first command, within a loop step
        assert finished[rid] - commands[0][0] == pytest.approx((length - 0.1) / v, abs=DT)
        assert w.robots[rid - 1].pose[0] == pytest.approx(2.0 + length - 0.1, abs=v * 2 * DT)


def test_a_new_plan_for_a_rover_on_its_way_keeps_its_estimate_and_frame_and_drives_from_where_it_is():
    w = World([[2.0, 2.0, 0.0]], BUILT_IN)
    w.step()
    w.plan(1, [[6.0, 2.0]], 0.25)
    assert len(w.pos[0].anchors) == 1  # a first plan anchors the positioning at its start, as before
    assert w.run_until(lambda: w.now >= T0 + 2.0, 3.0) and w.agent.modes() == ["running"]
    before = w.agent._ob
    # the new plan's start is the base's idea of where the rover is: deliberately wrong, it must not matter
    w.plan(1, [[4.0, 3.0]], 0.25, plan_id="p2", start_time=w.now, start=[0.0, 0.0, 0.0])
    after = w.agent._ob
    assert w.agent.modes() == ["armed"]
    for f in before.track.__dataclass_fields__:  # the estimator, bit for bit
        np.testing.assert_array_equal(getattr(after.track, f), getattr(before.track, f))
    np.testing.assert_array_equal(after.heading, before.heading)
    np.testing.assert_array_equal(after.plan_state.origin[0], before.track.x[0, :2])  # the new leg from the estimate
    assert after.plan_state.target[0] == 0 and not after.plan_state.done[0]
    assert len(w.pos[0].anchors) == 1  # not re-anchored
    w.step()
    assert w.agent.modes() == ["running"]  # its start time: running again
    assert w.run_until(lambda: w.agent.modes() == ["finished"], 20.0)
    assert np.hypot(*(w.robots[0].pose[:2] - [4.0, 3.0])) < 0.15
    assert w.states(1)[-1].plan_id == "p2"


def test_a_plan_with_the_same_waypoints_is_a_new_speed_the_leg_and_progress_kept():
    # the base's speed-only update (PlanUpdate waypoints None): the same waypoints, a new plan_id and speed
    w = World([[2.0, 2.0, 0.0]], BUILT_IN)
    w.step()
    w.plan(1, [[4.0, 2.0], [4.0, 5.0]], 0.25)
    assert w.run_until(lambda: w.agent._ob.plan_state.target[0] == 1, 15.0)   # on its second leg
    w.run_until(lambda: False, 1.0)
    before = w.agent._ob
    w.plan(1, [[4.0, 2.0], [4.0, 5.0]], 0.4, plan_id="p2", start_time=w.now)
    after = w.agent._ob
    assert after.plan_state.target[0] == 1 and not after.plan_state.done[0]      # progress kept
    np.testing.assert_array_equal(after.plan_state.origin, before.plan_state.origin)  # the same leg
    assert w.agent._cplan.speed.tolist() == [0.4]
    w.step()
    y0, t0 = w.robots[0].pose[1], w.now
    assert w.states(1)[-1].waypoint == 1 and w.states(1)[-1].plan_id == "p2"   # reported on the same plan
    assert w.run_until(lambda: w.agent.modes() == ["finished"], 20.0)
    # the rest of the leg at the new speed: (5 − 0.1 − y0) / 0.4, within a loop step
    assert w.now - t0 == pytest.approx((5.0 - 0.1 - y0) / 0.4, abs=2 * DT)


def test_a_new_plan_for_a_rover_without_an_estimate_starts_it_afresh_at_the_plans_start():
    w = World([[2.0, 2.0, 0.0]], BUILT_IN)
    w.plan(1, [[6.0, 2.0]], 0.25, start_time=None)           # no fix yet
    w.plan(1, [[2.0, 5.0]], 0.25, plan_id="p2", start_time=None, start=[2.0, 2.0, math.pi / 2])
    ob = w.agent._ob
    np.testing.assert_array_equal(ob.plan_state.origin[0], [2.0, 2.0])
    assert ob.heading[0] == math.pi / 2 and len(w.pos[0].anchors) == 2


def test_a_law_that_raises_stops_the_running_rovers_with_its_error_as_the_reason():
    w = World([[2.0, 2.0, 0.0], [2.0, 4.0, 0.0]], _law("Exploding", x_max=2.5))
    w.step()
    w.plan(1, [[6.0, 2.0]], 0.25)
    w.plan(2, [[6.0, 4.0]], 0.25)
    assert w.run_until(lambda: "stopped" in w.agent.modes(), 10.0)
    assert w.agent.modes() == ["stopped", "stopped"]  # one batch, one law: every running rover of the program
    for rid, rb in zip((1, 2), w.robots):
        st = w.states(rid)[-1]
        assert st.mode == "stopped" and st.reason.startswith(f"controller {HERE.name}:Exploding: step raised "
                                                             "ZeroDivisionError: the law divided by zero")
        assert rb.stops >= 1 and (rb.v, rb.dv) == (0.0, 0.0) and (st.v, st.dv) == (0.0, 0.0)
        assert 2.5 < rb.pose[0] < 2.5 + 0.25 * 2 * DT    # stopped within the step it raised in
    n = [len(rb.commands) for rb in w.robots]
    w.run_until(lambda: False, 1.0)                       # the stop holds: no command, no crash
    assert [len(rb.commands) for rb in w.robots] == n and w.agent.modes() == ["stopped", "stopped"]


def test_a_law_that_cannot_be_made_is_a_refused_plan():
    w = World([[2.0, 2.0, 0.0]], _law("Nope"))
    with pytest.raises(MessageError, match=rf"plan settings: controller.class: {HERE} has no 'Nope'"):
        w.plan(1, [[6.0, 2.0]], 0.25)
    w.onboard = _law("Steady", gain=2.0)                  # Steady takes no gain
    with pytest.raises(MessageError, match=r"plan settings: controller.class: .*Steady\(gain=.*\) failed "
                                          r"\(TypeError: .*'gain'"):
        w.plan(1, [[6.0, 2.0]], 0.25)
    w.step()
    assert w.agent.modes() == ["idle"] and w.agent._ob is None and w.robots[0].commands == []


def test_a_plan_faster_than_the_wheels_is_refused_for_the_built_in_law():
    w = World([[2.0, 2.0, 0.0]], BUILT_IN)
    with pytest.raises(MessageError, match="plan speed 0.9 m/s exceeds the wheel limit"):
        w.plan(1, [[6.0, 2.0]], 0.9)


def test_a_law_of_this_file_drives_a_live_rover_through_roverbed_live(tmp_path, capsys):
    import json
    import os

    from fleetprocs import write_mission

    from roverbed.cli import main
    from roverbed.runlog import read_log

    mission = write_mission(tmp_path / "m.toml", [dict(id=1, x=2.0, y=2.0, h=0.0, wp="[[3.0, 2.0]]")],
                            duration=12.0)
    text = mission.read_text()
    builtin = text[text.index("[controller]"):text.index("[vehicle]")]
    mission.write_text(text.replace(builtin, f'[controller]\nclass = "{os.path.relpath(HERE, tmp_path)}:Steady"\n'
                                             "speed_mps = 0.25\nacceptance_radius_m = 0.0\n"))
    out = tmp_path / "out"
    assert main(["live", str(mission), "--out", str(out), "--lead", "1", "--timeout", "60"]) == 0
    m = json.loads((out / "metrics.json").read_text())["rovers"]["1"]
    # 1 m at 0.25 m/s along the path: 4 s, and not much more (real time on 2 cores: a late step overshoots)
    assert 3.5 <= m["arrival_time_s"] < 7.0 and m["closure_error_m"] < 0.2
    log = read_log(out / "run.mcap")
    assert log.messages["/run"][0]["law"] == f"{HERE.name}:Steady"
    assert "plan settings" not in (out / "logs" / "rover-1.log").read_text()


def test_a_plan_message_carries_the_law_and_its_params_unchanged():
    from roverbed.fleet.messages import decode, encode

    onboard = _law("Exploding", x_max=2.5, label="a", gains=[1, [2.0, 3.5]], on=True)
    msg = Plan(1, "p1", np.array([[6.0, 2.0]]), 0.25, T0, np.array([2.0, 2.0, 0.0]), 0, onboard)
    back = decode(encode(msg), "plan")
    assert back.onboard == onboard and back.onboard.controller.params == onboard.controller.params
    assert type(back.onboard.controller.params["gains"][0]) is int


class NoMemory(Steady):
    """Its initial_state fails (a law with a bug at the start)."""

    def initial_state(self, count):
        raise RuntimeError("no memory today")


def test_a_law_whose_initial_state_fails_is_a_refused_plan_and_changes_nothing():
    w = World([[2.0, 2.0, 0.0]], _law("NoMemory"))
    with pytest.raises(MessageError, match=r"plan for rover 1: controller .*NoMemory: initial_state\(1\) raised "
                                           "RuntimeError: no memory today"):
        w.plan(1, [[6.0, 2.0]], 0.25)
    w.step()
    assert w.agent.modes() == ["idle"] and w.agent._ob is None and w.agent._cfg is None


def test_a_plan_on_an_actuated_vehicle_carries_its_actuation_to_the_rovers_avoidance():
    # the mission's [vehicle] with actuation = "p3at" goes out in the plan (with avoidance on), and
    # the rover program's avoidance counts its turns through that actuation; ideal: nothing sent
    from roverbed.fleet.messages import decode, encode
    from roverbed.schema.mission import AvoidanceSpec, VehicleSpec
    from roverbed.sim import scenario_from_dict

    rovers = [{"start": [2.0, 2.0, 0.0], "waypoints": [[6.0, 2.0]]},
              {"start": [2.0, 5.0, 0.0], "waypoints": [[6.0, 5.0]]}]
    lagging = scenario_from_dict({"rover": rovers, "vehicle": {"actuation": "p3at", "latency_s": 0.1}})
    assert lagging.onboard.vehicle == VehicleSpec(actuation="p3at", latency_s=0.1)
    assert scenario_from_dict({"rover": rovers}).onboard.vehicle is None
    assert lagging.with_avoidance(False).onboard.vehicle is None
    onboard = OnboardSpec(estimator=TIMESTAMPED, avoidance=AvoidanceSpec(), vehicle=lagging.onboard.vehicle)
    msg = Plan(1, "p1", np.array([[6.0, 2.0]]), 0.25, T0, np.array([2.0, 2.0, 0.0]), 0, onboard)
    assert decode(encode(msg), "plan").onboard == onboard
    world = World([[2.0, 2.0, 0.0]], onboard)
    world.plan(1, [[6.0, 2.0]], 0.25)
    with world.agent._lock:
        act = world.agent._avoidance().actuator
    # the width that turns ΔV into a turn rate: the controller's design width (the P3-AT's by default)
    assert act.actuation and not act.disturbance and act.params.latency_s == 0.1
    assert act.width_m == P3AT.effective_width_m
    world2 = World([[2.0, 2.0, 0.0]], OnboardSpec(estimator=TIMESTAMPED, avoidance=AvoidanceSpec()))
    world2.plan(1, [[6.0, 2.0]], 0.25)
    with world2.agent._lock:
        assert world2.agent._avoidance().actuator is None


def test_a_vehicle_class_in_a_plan_is_never_loaded_its_turns_taken_to_act_at_once():
    from roverbed.schema.mission import VehicleSpec

    spec = OnboardSpec(estimator=TIMESTAMPED, vehicle=VehicleSpec(cls="no_such_module_here:Craft"))
    assert spec.actuation_model(WIDTH) is None      # loading it would raise: the module does not exist
    with pytest.raises(Exception, match="no_such_module_here"):
        spec.vehicle.vehicle()
