"""The rover agent in-process: its modes as the README's fleet section and fleet/safety.py describe them
(a plan arms, a start time or a start command starts, stop holds until start, a lost fix stops and
clears by itself, a silent base stops until start, an emergency stop is handled in the handler and
latched until a new plan, a plan done finishes), on a fake bus, robot and positioning system."""

import numpy as np
import pytest

from roverbed.drivers.base import Fix, RobotStatus
from roverbed.fleet.messages import Command, Heartbeat, NeighbourStates, Plan
from roverbed.fleet.rover import NEIGHBOURS_LOST_S, RoverAgent
from roverbed.fleet.safety import SafetyConfig
from roverbed.schema.mission import AvoidanceSpec, EstimatorSpec, OnboardSpec
from roverbed.vehicles import P3AT

from fleetprocs import FakeBus

T0 = 1_000.0
DT = 0.05
START = np.array([2.0, 2.0, 0.0])
ONBOARD = OnboardSpec(estimator=EstimatorSpec(mode="timestamped"))


class FakeRobot:
    """A robot of the Robot protocol: it records its calls; ``report`` is what status() returns
    (a test sets a fault or flags on it, as a driver's SIP watchdog would)."""

    def __init__(self):
        self.calls = []  # ("stop",), ("estop",) or ("command", t, v, dv), in order
        self.report = RobotStatus()

    def command(self, t, v, dv):
        self.calls.append(("command", t, v, dv))

    def stop(self):
        self.calls.append(("stop",))

    def estop(self):
        self.calls.append(("estop",))

    def odometry(self):
        return None

    def status(self):
        return self.report

    def close(self):
        self.calls.append(("close",))

    def stops(self):
        return sum(c[0] == "stop" for c in self.calls)

    def commands(self):
        return [c for c in self.calls if c[0] == "command"]


class FakePositioning:
    def __init__(self):
        self.pending = []

    def poll(self):
        out, self.pending = self.pending, []
        return out


class Rig:
    """One agent of rovers ``ids`` on a fake clock; each :meth:`steps` call advances the clock,
    delivers a fix at ``at`` to each rover (unless ``fixes`` is False) and the base's heartbeat
    (unless ``base`` is False), then runs the agent's loop step."""

    def __init__(self, ids=(1,), safety=SafetyConfig(fix_timeout_s=0.5, link_timeout_s=2.0), **agent_kw):
        self.now = T0
        self.bus = FakeBus()
        self.robots = [FakeRobot() for _ in ids]
        self.pos = [FakePositioning() for _ in ids]
        self.ids = list(ids)
        self.agent = RoverAgent(self.bus, self.ids, self.robots, self.pos, safety, clock=lambda: self.now, **agent_kw)
        self.heartbeat()

    def plan(self, rid=1, plan_id="p1", start_time=None, waypoints=((3.5, 2.0),), onboard=ONBOARD):
        msg = Plan(rid, plan_id, np.array(waypoints, dtype=float), 0.25, start_time, START.copy(), 0, onboard)
        self.bus.handlers[f"roverbed/t/rover/{rid}/plan"](f"roverbed/t/rover/{rid}/plan", msg)

    def command(self, action, rid=None):
        k = "roverbed/t/command" if rid is None else f"roverbed/t/rover/{rid}/command"
        self.bus.handlers[k](k, Command(action, self.now, rid, 1))

    def heartbeat(self):
        self.bus.handlers["roverbed/t/base/heartbeat"]("roverbed/t/base/heartbeat",
                                                       Heartbeat("base", self.now, None, None, "b", 1))

    def steps(self, n, *, fixes=True, base=True, at=(2.0, 2.0)):
        for _ in range(n):
            self.now += DT
            if fixes:
                for p in self.pos:
                    p.pending.append(Fix(self.now - 0.01, np.array([at[0], at[1], 0.4]), np.eye(3) * 1e-6, True))
            if base:
                self.heartbeat()
            self.agent.step(self.now)

    def states(self, rid=1):
        return [m for k, m in self.bus.sent if k == f"roverbed/t/rover/{rid}/state"]

    def mode(self, rid=1):
        return self.agent.modes()[self.ids.index(rid)]

    def last(self, rid=1):
        return self.states(rid)[-1]


def running_rig(onboard=ONBOARD, **kw):
    rig = Rig(**kw)
    rig.steps(3)
    rig.plan(onboard=onboard)
    rig.command("start")
    rig.steps(4)
    assert rig.mode() == "running"
    return rig


def test_a_rover_without_a_plan_is_idle_and_never_drives():
    rig = Rig()
    rig.steps(5)
    rig.command("start")
    rig.command("stop")
    rig.steps(5)
    assert rig.mode() == "idle"
    assert {s.mode for s in rig.states()} == {"idle"}
    assert rig.robots[0].commands() == []


def test_a_rover_without_a_plan_broadcasts_where_its_newest_fix_puts_it_standing():
    # so that the others' collision avoidance sees a rover that has not (yet) taken a plan
    rig = Rig()
    rig.steps(3, at=(4.25, 6.5))
    st = rig.last()
    assert st.mode == "idle"
    np.testing.assert_array_equal(st.position, [4.25, 6.5])
    np.testing.assert_array_equal(st.velocity, [0.0, 0.0])


def _odometry_rig():
    """A rig whose rover's positioning is its robot's odometry, standing at (7, −3) heading 1 rad of
    its own frame (10 Hz); the frame is the room's only once a plan's start anchors it."""
    from roverbed.drivers.base import Odometry
    from roverbed.drivers.odometry import OdometryPositioning

    class OdometryRobot(FakeRobot):
        def odometry(self):
            return Odometry(round(rig.now, 1), 7.0, -3.0, 1.0, 0.0, 0.0)

    rig = Rig()
    robot = OdometryRobot()
    rig.agent.robots[0] = robot
    rig.agent.positionings[0] = OdometryPositioning(robot)
    return rig, robot


def test_a_rover_whose_positioning_waits_for_its_plans_start_broadcasts_no_position_before_it():
    rig, _ = _odometry_rig()
    rig.steps(4, fixes=False)
    assert not np.isfinite(rig.last().position).any()


def test_a_plan_arms_and_its_start_time_starts_the_rover():
    rig = Rig()
    rig.plan(start_time=T0 + 0.5)
    assert rig.mode() == "armed"
    rig.steps(9)  # T0 + 0.45: not yet
    assert rig.mode() == "armed" and rig.robots[0].commands() == []
    rig.steps(2)
    assert rig.mode() == "running"
    assert rig.robots[0].commands() and rig.robots[0].commands()[0][2] > 0.0  # it drives forward


def test_without_a_start_time_the_rover_waits_for_a_start_command():
    rig = Rig()
    rig.plan(start_time=None)
    rig.steps(20)
    assert rig.mode() == "armed" and rig.robots[0].commands() == []
    rig.command("start")
    assert rig.mode() == "running"
    rig.steps(2)
    assert rig.robots[0].commands()


def test_stop_command_stops_the_wheels_in_the_handler_and_holds_until_start():
    rig = running_rig()
    stops = rig.robots[0].stops()
    rig.command("stop")
    assert rig.robots[0].stops() == stops + 1  # in the handler, before any loop step
    assert rig.mode() == "stopped"
    n = len(rig.robots[0].commands())
    rig.steps(10)
    assert rig.mode() == "stopped" and rig.last().reason == "stop command"
    assert len(rig.robots[0].commands()) == n
    rig.command("start")
    rig.steps(1)
    assert rig.mode() == "running" and rig.last().reason is None
    assert len(rig.robots[0].commands()) == n + 1


def test_a_stop_command_before_the_start_time_keeps_the_rover_stopped_after_it():
    rig = Rig()
    rig.plan(start_time=T0 + 0.2)
    rig.command("stop")
    rig.steps(10)
    assert rig.mode() == "stopped" and rig.last().reason == "stop command"


def test_emergency_stop_is_handled_in_the_handler_and_latched_until_a_release_not_a_plan():
    rig = running_rig()
    stops, sent = rig.robots[0].stops(), len(rig.states())
    t_stop = rig.now
    rig.command("estop")
    assert rig.robots[0].stops() >= stops + 1  # the wheels, in the handler
    st = rig.states()
    assert len(st) == sent + 1 and st[-1].mode == "estopped"  # the state, in the handler
    assert st[-1].reason == "emergency stop" and st[-1].estop_t == t_stop
    n = len(rig.robots[0].commands())
    for action in ("start", "stop", "estop"):  # nothing else undoes it, nor moves its time
        rig.now += 0.3
        rig.command(action)
        rig.steps(3)
        assert rig.mode() == "estopped"
        assert rig.last().reason == "emergency stop" and rig.last().estop_t == t_stop
    rig.plan(plan_id="p1")  # the plan already held: ignored
    assert rig.mode() == "estopped"
    assert len(rig.robots[0].commands()) == n
    rig.plan(plan_id="p2")  # a new plan is held, but does not release the emergency stop
    rig.steps(3)
    assert rig.mode() == "estopped" and rig.last().plan_id == "p2" and rig.last().estop_t == t_stop
    assert len(rig.robots[0].commands()) == n
    rig.command("release")
    rig.steps(1)
    assert rig.mode() == "stopped" and rig.last().reason == "emergency stop released"
    assert rig.last().estop_t is None and len(rig.robots[0].commands()) == n  # released, not driving
    rig.command("start")
    rig.steps(1)
    assert rig.mode() == "running" and len(rig.robots[0].commands()) == n + 1


def test_emergency_stop_of_an_idle_rover_latches_too():
    rig = Rig()
    rig.command("estop")
    assert rig.mode() == "estopped" and rig.robots[0].stops() >= 1 and rig.last().estop_t == T0


def test_a_lost_fix_stops_the_rover_and_a_fresh_one_drives_it_on():
    rig = running_rig()
    stops = rig.robots[0].stops()
    rig.steps(10, fixes=False)  # 0.5 s after the last fix (0.01 s old when it came): lost
    assert rig.mode() == "stopped" and rig.last().reason == "fix lost" and rig.last().health == "lost"
    assert rig.robots[0].stops() == stops + 1
    n = len(rig.robots[0].commands())
    rig.steps(5, fixes=False)
    assert len(rig.robots[0].commands()) == n
    rig.steps(1)
    assert rig.mode() == "running" and rig.last().reason is None and rig.last().health == "ok"
    assert len(rig.robots[0].commands()) == n + 1


def test_a_silent_base_stops_the_rover_until_a_start_command():
    rig = running_rig()
    rig.steps(41, base=False)  # 2.05 s without the base
    assert rig.mode() == "stopped" and rig.last().reason == "link lost"
    rig.steps(10)  # the base is back: the stop holds
    assert rig.mode() == "stopped" and rig.last().reason == "link lost"
    rig.command("start")
    rig.steps(1)
    assert rig.mode() == "running"


def test_the_finish_policy_drives_on_without_the_base():
    rig = running_rig(safety=SafetyConfig(fix_timeout_s=0.5, link_timeout_s=2.0, on_link_loss="finish"))
    rig.steps(60, base=False)
    assert rig.mode() == "running"


def test_a_rover_past_its_last_waypoint_finishes_and_stops():
    rig = running_rig()
    stops = rig.robots[0].stops()
    rig.steps(5, at=(3.6, 2.0))  # beyond the only waypoint (3.5, 2)
    assert rig.mode() == "finished" and rig.last().reason is None
    assert rig.robots[0].stops() == stops + 1
    n = len(rig.robots[0].commands())
    rig.command("start")
    rig.steps(5)
    assert rig.mode() == "finished" and len(rig.robots[0].commands()) == n


def test_commands_reach_only_the_rover_they_name_and_the_broadcast_reaches_all():
    rig = Rig(ids=(1, 2))
    rig.plan(1)
    rig.plan(2, waypoints=((3.5, 3.0),))
    rig.command("start", 2)
    assert rig.agent.modes() == ["armed", "running"]
    rig.command("estop", 1)
    assert rig.agent.modes() == ["estopped", "running"]
    assert rig.robots[1].stops() == 0
    rig.now += 0.1
    rig.command("estop")
    assert rig.agent.modes() == ["estopped", "estopped"]
    assert rig.last(1).estop_t == T0 and rig.last(2).estop_t == T0 + 0.1
    assert rig.robots[1].stops() >= 1


def test_an_emergency_stop_calls_the_robots_estop_first_in_the_handler():
    rig = running_rig()
    n = len(rig.robots[0].calls)
    rig.command("estop")
    assert rig.robots[0].calls[n] == ("estop",)  # the hardest stop, before anything else
    assert rig.mode() == "estopped"


def test_a_robot_fault_stops_the_running_rover_with_a_reason_naming_it_until_a_start_command():
    rig = running_rig()
    stops, n = rig.robots[0].stops(), len(rig.robots[0].commands())
    rig.robots[0].report = RobotStatus(fault="no SIP for 0.6 s")
    rig.steps(1)
    assert rig.mode() == "stopped" and rig.last().reason == "robot: no SIP for 0.6 s"
    assert rig.last().robot_fault == "robot: no SIP for 0.6 s"
    assert rig.robots[0].stops() == stops + 1 and len(rig.robots[0].commands()) == n  # no command that step
    rig.robots[0].report = RobotStatus()  # the SIPs are back: the stop holds
    rig.steps(10)
    assert rig.mode() == "stopped" and len(rig.robots[0].commands()) == n
    rig.command("start")
    rig.steps(1)
    assert rig.mode() == "running" and len(rig.robots[0].commands()) == n + 1


def test_a_fault_while_armed_stops_the_rover_at_its_start_time_before_any_command():
    rig = Rig()
    rig.robots[0].report = RobotStatus(fault="motors disabled by the robot")
    rig.plan(start_time=T0 + 0.2)
    rig.steps(10)
    assert rig.mode() == "stopped" and rig.last().reason == "robot: motors disabled by the robot"
    assert rig.robots[0].commands() == []


def test_a_status_that_raises_is_a_fault_not_a_crash():
    rig = running_rig()

    def broken():
        raise OSError("port gone")

    rig.robots[0].status = broken
    rig.steps(1)
    assert rig.mode() == "stopped" and rig.last().reason == "robot: status unreadable (OSError: port gone)"


def test_the_robots_battery_stall_bump_and_motors_go_into_the_state():
    rig = running_rig()
    rig.robots[0].report = RobotStatus(battery_v=12.6, motors_enabled=False, stalled=True, bumped=True)
    rig.steps(1)
    st = rig.last()
    assert (st.battery_v, st.motors_enabled, st.stalled, st.bumped, st.robot_fault) == (12.6, False, True, True, None)
    rig.robots[0].report = RobotStatus(battery_v=float("inf"))  # out of any battery's range: not reported
    rig.steps(1)
    assert np.isnan(rig.last().battery_v) and rig.last().motors_enabled is True


def test_a_long_fault_text_is_cut_to_fit_the_states_reason():
    rig = running_rig()
    rig.robots[0].report = RobotStatus(fault="x" * 10_000)
    rig.steps(1)
    assert rig.last().reason == "robot: " + "x" * 150


def test_refused_external_fixes_never_steer_the_rover_and_good_ones_do():
    from roverbed.drivers.external import ExternalPositioning, FixChecks
    from roverbed.fleet.messages import PositionFix

    rig = running_rig()
    ext = ExternalPositioning(rig.bus, "lab/igps/1", FixChecks(floor=((-1.0, 17.0), (-1.0, 17.0))),
                              clock=lambda: rig.now)
    rig.agent.positionings[0] = ext
    send = rig.bus.handlers["lab/igps/1"]
    n = len(rig.robots[0].commands())
    for k in range(12):  # off the floor, stale, NaN: every one refused
        rig.now += DT
        for t, pos in ((rig.now, (30.0, 2.0, 0.4)), (rig.now - 1.0, (2.0, 2.0, 0.4)), (rig.now, (np.nan, 2, 0.4))):
            send("lab/igps/1", PositionFix(t, np.array(pos, dtype=float), np.eye(3) * 1e-6, "igps", k))
        rig.heartbeat()
        rig.agent.step(rig.now)
    assert rig.mode() == "stopped" and rig.last().reason == "fix lost"
    assert ext.refused == {"off the floor": 12, "stale": 12, "not finite": 12}
    # commands only while the last good fix (0.01 s old at the last step before) was fresh (0.5 s)
    assert len(rig.robots[0].commands()) - n == 9  # fix ages 0.06 … 0.46 s; at 0.51 s it stops
    n = len(rig.robots[0].commands())
    rig.now += DT
    send("lab/igps/1", PositionFix(rig.now - 0.01, np.array([2.0, 2.0, 0.4]), np.eye(3) * 1e-6, "igps", 99))
    rig.heartbeat()
    rig.agent.step(rig.now)
    assert rig.mode() == "running" and len(rig.robots[0].commands()) == n + 1


def test_odometry_positioning_is_anchored_at_the_plans_start_and_drives_the_rover():
    rig, robot = _odometry_rig()
    rig.steps(3, fixes=False)
    rig.plan()  # START = (2, 2) heading 0: the odometry's (7, −3) is the world's (2, 2)
    rig.command("start")
    rig.steps(6, fixes=False)
    assert rig.mode() == "running" and robot.commands()
    np.testing.assert_allclose(rig.last().position, START[:2], atol=1e-3)


def test_a_stop_is_sent_again_at_every_step_for_the_repeat_time_and_then_no_more():
    from roverbed.fleet.rover import STOP_REPEAT_S

    rig = running_rig()
    while rig.mode() != "finished":  # past the only waypoint: finished, its wheels stopped
        rig.steps(1, at=(3.6, 2.0))
        assert rig.now < T0 + 5.0
    stops, t_stop = rig.robots[0].stops(), rig.now
    rig.steps(10, at=(3.6, 2.0))
    assert rig.robots[0].stops() == stops + 10  # once a step
    rig.steps(30, at=(3.6, 2.0))
    n = STOP_REPEAT_S / DT  # the steps within the repeat time (the last one on its edge)
    assert n - 1 <= rig.robots[0].stops() - stops <= n  # then no more
    assert rig.robots[0].commands()[-1][1] < t_stop  # never a drive command after it


def test_the_repeats_end_once_the_robots_odometry_shows_it_standing():
    from roverbed.drivers.base import Odometry

    rig = running_rig()
    robot = rig.robots[0]
    speed = [0.25]
    robot.odometry = lambda: Odometry(rig.now, 0.0, 0.0, 0.0, speed[0], 0.0)
    rig.command("stop")
    stops = robot.stops()
    rig.steps(3)  # still rolling: the stop goes out again at each step
    assert robot.stops() == stops + 3
    speed[0] = 0.0  # its wheels report standing
    rig.steps(5)
    assert robot.stops() == stops + 3


def test_a_start_ends_the_repeats_of_a_stop_before_them():
    rig = running_rig()
    rig.command("stop")
    rig.steps(2)
    rig.command("start")
    stops, n = rig.robots[0].stops(), len(rig.robots[0].commands())
    rig.steps(5)
    assert rig.mode() == "running" and rig.robots[0].stops() == stops  # driving: no stop between its commands
    assert len(rig.robots[0].commands()) == n + 5


def test_an_emergency_stop_is_repeated_at_the_steps_after_the_handler():
    rig = running_rig()
    rig.command("estop")
    stops = rig.robots[0].stops()
    rig.steps(4)
    assert rig.mode() == "estopped" and rig.robots[0].stops() == stops + 4


def test_the_simulated_robot_sends_a_stop_on_the_reliable_publisher_and_drive_commands_on_the_droppable_one():
    from roverbed.drivers.sim import SimRobot
    from roverbed.fleet.messages import WheelCommand

    bus = FakeBus()
    robot = SimRobot(bus, 3)
    robot.command(T0, 0.25, 0.01)
    robot.stop()
    robot.estop()
    k = "roverbed/t/rover/3/wheels"
    assert [key for key, _ in bus.sent] == [k, k, k]
    assert bus.reliable == [None, k, k]  # the drive command may be dropped under congestion; the stops never
    assert all(isinstance(m, WheelCommand) for _, m in bus.sent)
    assert [(m.v, m.dv) for _, m in bus.sent[1:]] == [(0.0, 0.0), (0.0, 0.0)]


# --- collision avoidance: the neighbours' states the base relays ---------------------------------

AVOIDING = OnboardSpec(estimator=EstimatorSpec(mode="timestamped"), avoidance=AvoidanceSpec(enabled=True))


def relay(rig, rovers, t_state, position, velocity=None, radius=None, top=0.7):
    n = len(rovers)
    msg = NeighbourStates(rig.now, np.array(rovers), np.broadcast_to(t_state, (n,)).astype(float),
                          np.array(position, dtype=float).reshape(n, 2),
                          np.zeros((n, 2)) if velocity is None else np.array(velocity, dtype=float).reshape(n, 2),
                          np.full(n, P3AT.footprint_radius_m) if radius is None else np.array(radius, dtype=float), top)
    rig.bus.handlers["roverbed/t/neighbours"]("roverbed/t/neighbours", msg)


def test_a_relayed_standing_neighbour_ahead_slows_the_rover_to_the_barriers_closed_form():
    # rover at (2, 2) heading +x toward (3.5, 2); a neighbour standing at (3.6, 2), its state one step
    # old when used. The barrier on the point l ahead: h = d² − D², D = r_i + r_j + margin + l + v·age,
    # and for a standing neighbour (the whole share) ḣ ≥ −γh binds at V = γ h / (2 d).
    spec = AvoidanceSpec(enabled=True)
    rig = running_rig(onboard=AVOIDING)
    relay(rig, [7], rig.now, [(3.6, 2.0)])
    rig.steps(1, at=(2.0, 2.0))
    st = rig.last()
    d = 3.6 - (st.position[0] + spec.lookahead_m)
    big_d = 2 * P3AT.footprint_radius_m + spec.margin_m + spec.lookahead_m + 0.7 * DT
    v_barrier = spec.gain_per_s * (d * d - big_d * big_d) / (2 * d)
    assert 0.05 < v_barrier < 0.25  # the barrier binds (the plan's speed is 0.25)
    assert abs(rig.robots[0].commands()[-1][2] - v_barrier) < 2e-3


def test_a_rover_program_runs_the_plans_deadlock_breaker_as_the_simulator_does():
    onboard = OnboardSpec(estimator=EstimatorSpec(mode="timestamped"),
                          avoidance=AvoidanceSpec(enabled=True, stuck_s=5.0))
    rig = running_rig(onboard=onboard)
    relay(rig, [7], rig.now, [(9.0, 9.0)])
    rig.steps(1)
    with rig.agent._lock:
        assert rig.agent._avoidance().filter.stuck_s == 5.0
        assert rig.agent._ob.escape is not None            # its state kept from tick to tick


def test_without_avoidance_in_the_plan_a_relayed_neighbour_changes_nothing():
    rig = running_rig()
    relay(rig, [7], rig.now, [(3.6, 2.0)])
    rig.steps(1)
    assert rig.robots[0].commands()[-1][2] == 0.25


def test_a_far_neighbour_leaves_the_command_as_the_controller_made_it():
    rig = running_rig(onboard=AVOIDING)
    relay(rig, [7], rig.now, [(9.0, 9.0)])
    rig.steps(1)
    assert rig.robots[0].commands()[-1][2] == 0.25
    assert rig.agent.avoid_active == 0


def test_without_relayed_states_the_driving_rover_holds_still_and_drives_on_when_they_return():
    rig = running_rig(onboard=AVOIDING)
    relay(rig, [7], rig.now, [(9.0, 9.0)])
    rig.steps(int(NEIGHBOURS_LOST_S / DT) - 1)
    assert rig.robots[0].commands()[-1][2] == 0.25
    rig.steps(2)  # now more than NEIGHBOURS_LOST_S since the last relay
    assert rig.robots[0].commands()[-1][2:] == (0.0, 0.0)
    assert rig.agent.avoid_blind >= 1 and rig.mode() == "running"
    relay(rig, [7], rig.now, [(9.0, 9.0)])
    rig.steps(1)
    assert rig.robots[0].commands()[-1][2] == 0.25


def test_an_older_relayed_state_never_replaces_a_newer_one():
    rig = running_rig(onboard=AVOIDING)
    relay(rig, [7], rig.now, [(3.6, 2.0)])
    relay(rig, [7], rig.now - 1.0, [(9.0, 9.0)])  # late, out of order: the neighbour ahead stays
    rig.steps(1)
    assert rig.robots[0].commands()[-1][2] < 0.25


def test_neighbour_loss_drops_that_fraction_of_the_relayed_states():
    rig = Rig(neighbour_loss=0.1, rng=np.random.default_rng(3))
    n = 50
    for k in range(100):
        relay(rig, list(range(10, 10 + n)), rig.now + k, np.tile([9.0, 9.0], (n, 1)))
    # 5000 Bernoulli(0.1) drops: mean 500, standard deviation sqrt(5000 · 0.1 · 0.9) = 21
    assert abs(rig.agent.neighbours_dropped - 500) < 4 * 21


@pytest.mark.parametrize("stuck_s", [0.0, 10.0])
def test_a_rover_whose_plan_comes_after_its_program_mates_drove_with_avoidance_takes_it_and_drives(stuck_s):
    # the avoidance keeps per-rover state (the turn since the heading was read; the deadlock
    # breaker's, stuck_s > 0) once the batch ticked; the late rover's fresh rows must join it: with
    # the breaker the plan was refused at every resend (the rover never drove, and stood unseen)
    onboard = OnboardSpec(estimator=EstimatorSpec(mode="timestamped"),
                          avoidance=AvoidanceSpec(enabled=True, stuck_s=stuck_s))
    rig = Rig(ids=(1, 2))
    rig.steps(3)
    rig.plan(rid=1, onboard=onboard)
    rig.command("start", rid=1)
    relay(rig, [7], rig.now, [(9.0, 9.0)])
    rig.steps(4)
    assert rig.mode(1) == "running" and rig.mode(2) == "idle"
    with rig.agent._lock:
        assert rig.agent._ob.turned is not None
    rig.plan(rid=2, plan_id="p2", onboard=onboard)
    with rig.agent._lock:                               # its rows fresh: nothing turned (was NaN, None put in)
        assert rig.agent._ob.turned[1] == 0.0
    rig.command("start", rid=2)
    relay(rig, [7], rig.now, [(9.0, 9.0)])
    rig.steps(4)
    assert rig.mode(2) == "running"
    assert rig.robots[1].commands() and rig.robots[1].commands()[-1][2] != 0.0   # driven (its mate beside it
    # at the same fix: the filter's command, not the plan's speed)
