"""The P3-AT driver against a fake ARCOS controller (conftest.py) with the firmware's real timing
and habits; positions checked against the fake's simulated true pose."""

import math
import os
import signal
import subprocess
import sys
import time

import pytest

from roverbed.drivers.p3at import CLOSE, E_STOP, OPEN, RVEL, STOP, SYNC0, SYNC1, SYNC2, VEL, VEL2, P3ATRobot
from roverbed.schema.driver import P3ATSpec

def _open(fake, **kw):
    return P3ATRobot.open(f"tcp:127.0.0.1:{fake.port}", P3ATSpec(**{"connect_timeout_s": 6.0, **kw}))


def _wait_for(cond, timeout=3.0):
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if cond():
            return True
        time.sleep(0.02)
    return False


def test_slow_duplicated_echoes_give_one_open_session(arcos_server):
    fake = arcos_server(reply_delay_s=0.4, duplicate=True)
    robot = _open(fake)
    try:
        assert _wait_for(lambda: robot.stats["sips"] >= 5)
        cmds = fake.commands()
        assert cmds[:4] == [(SYNC0, None), (SYNC1, None), (SYNC2, None), (OPEN, None)]
        assert (CLOSE, None) not in cmds[3:]  # no late SYNC2 reached the open session (where 2 is CLOSE)
        assert fake.state == "open" and robot.status().fault is None
        assert robot.identity.subtype == "p3at" and robot.params.dist_conv == 0.465
    finally:
        robot.close()


def test_a_dead_session_is_never_a_success(arcos_server):
    fake = arcos_server(sips=False)
    t0 = time.monotonic()
    with pytest.raises(ConnectionError, match="sends no SIP"):
        _open(fake, connect_timeout_s=4.0)
    assert time.monotonic() - t0 < 8.0
    assert _wait_for(lambda: fake.state != "open") and fake.commands().count((OPEN, None)) >= 2  # each attempt closed


def test_a_robot_left_in_a_session_is_closed_and_reconnected(arcos_server):
    fake = arcos_server(in_session=True)
    robot = _open(fake)
    try:
        cmds = fake.commands()
        assert cmds.index((CLOSE, None)) < cmds.index((SYNC1, None))
        assert robot.stats["reconnect_closes"] >= 1 and fake.state == "open"
        assert _wait_for(lambda: robot.status().fault is None and robot.stats["sips"] > 3)
    finally:
        robot.close()


def test_reconnect_after_the_client_is_killed(arcos_server):
    fake = arcos_server()
    code = ("import sys, time; from roverbed.drivers.p3at import P3ATRobot; "
            f"r = P3ATRobot.open('tcp:127.0.0.1:{fake.port}'); r.command(0, 0.3, 0.0); "
            "print('connected', flush=True); time.sleep(60)")
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "connected"
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(5)
        proc.stdout.close()
    assert fake.state == "open"  # the controller still thinks it is in a session
    robot = _open(fake)
    try:
        assert _wait_for(lambda: robot.stats["sips"] > 3 and robot.status().fault is None)
        assert robot.stats["reconnect_closes"] >= 1
    finally:
        robot.close()


def test_sips_that_stop_are_a_fault_within_the_watchdog(arcos_server):
    fake = arcos_server(sip_stop_after_s=1.5)
    robot = _open(fake)
    try:
        assert robot.status().fault is None
        assert _wait_for(lambda: robot.status().fault is not None, timeout=4.0)
        assert "no SIP from the robot for" in robot.status().fault
    finally:
        robot.close()


def test_positions_equal_the_true_pose_through_the_counters_wrap(arcos_server):
    # starts at (-7.5, 7.5) m facing (-1, 1): a p3at's 15-bit counters (0.465 mm a unit) wrap at ±7.62 m
    fake = arcos_server(pose=(-7.5, 7.5, 0.75 * math.pi), dist_conv=0.465)
    robot = _open(fake)
    try:
        robot.command(0.0, 1.2, 0.0)
        time.sleep(1.6)
        robot.stop()
        assert _wait_for(lambda: robot.odometry() is not None and robot.odometry().v == 0.0)
        time.sleep(0.3)
        odo, (x, y, th) = robot.odometry(), fake.sent_pose
        assert x < -7.7 and y > 7.7  # both counters wrapped
        assert odo.x == pytest.approx(x, abs=0.47e-3) and odo.y == pytest.approx(y, abs=0.47e-3)
        assert odo.heading == pytest.approx(th, abs=2 * math.pi / 4096)
        assert robot.stats["sip_jumps"] == 0
    finally:
        robot.close()


def test_commands_reach_the_wheels_in_the_robots_units(arcos_server):
    fake = arcos_server()
    robot = _open(fake, width_m=0.4)
    try:
        robot.command(0.0, 0.25, 0.4 * math.radians(5))   # 0.25 m/s, turning at 5 deg/s
        robot.command(0.0, -0.1, -0.4 * math.radians(10))  # backwards, -10 deg/s
        robot.stop()
        robot.estop()
        assert _wait_for(lambda: (E_STOP, None) in fake.commands())
        motion = [c for c in fake.commands() if c[0] in (VEL, RVEL, STOP, E_STOP)]
        assert motion == [(VEL, 250), (RVEL, 5), (VEL, -100), (RVEL, -10), (STOP, None), (E_STOP, None)]
    finally:
        robot.close()
    assert _wait_for(lambda: fake.commands()[-2:] == [(STOP, None), (CLOSE, None)])  # close(): stop, then CLOSE


def test_vel2_sends_each_wheel(arcos_server):
    fake = arcos_server()
    robot = _open(fake, drive="vel2")
    try:
        robot.command(0.0, 0.3, 0.2)  # left 0.2, right 0.4 m/s: 10 and 20 steps of 20 mm/s
        assert _wait_for(lambda: (fake.left, fake.right) == (200.0, 400.0))
        robot.command(0.0, -0.3, 0.0)
        assert _wait_for(lambda: (fake.left, fake.right) == (-300.0, -300.0))
        assert any(c == VEL2 and a < 0 for c, a in fake.commands())  # a backward left wheel: a negative argument
    finally:
        robot.close()


def test_default_width_is_the_controllers_design_width():
    from roverbed.vehicles import P3AT

    assert P3ATSpec().width_m == P3AT.effective_width_m


def test_status_reports_battery_stall_and_motors(arcos_server):
    fake = arcos_server(battery_dv=124, stall=0x0100)
    robot = _open(fake)
    try:
        assert _wait_for(lambda: robot.status().motors_enabled)
        s = robot.status()
        assert s.battery_v == pytest.approx(12.4) and s.stalled and not s.bumped and s.fault is None
    finally:
        robot.close()


def test_no_answer_is_an_error(arcos_server):
    import socket

    srv = socket.create_server(("127.0.0.1", 0))  # accepts, never answers
    try:
        with pytest.raises(ConnectionError, match="no answer to SYNC0"):
            P3ATRobot.open(f"tcp:127.0.0.1:{srv.getsockname()[1]}", P3ATSpec(connect_timeout_s=2.0))
    finally:
        srv.close()


@pytest.mark.parametrize("argv, words", [
    (["--robot", "p3at:tcp:nohost"], "expected p3at:tcp:HOST:PORT"),
    (["--robot", "p3at:tcp:127.0.0.1:1", "--robot-width", "0.01"], "width_m: 0.01 is out of range"),
    (["--robot", "p3at:tcp:127.0.0.1:1", "--robot-connect-timeout", "1"], "cannot connect to the robot"),
    (["--robot", "p3at:tcp:127.0.0.1:1", "--robot-connect-timeout", "0"], "connect_timeout_s: 0 is out of range"),
])
def test_robot_options_errors_are_one_line(argv, words, capsys):
    from roverbed.cli import main

    assert main(["rover", "--id", "1", "--no-multicast"] + argv) == 2
    err = capsys.readouterr().err.strip()
    assert words in err and "\n" not in err


def test_a_rover_program_on_a_robot_whose_sips_stop_stops_it_and_says_why(arcos_server):
    """End to end: the rover agent drives a P3ATRobot over TCP; when the robot's SIPs stop, the
    driver's watchdog reports a fault and the agent stops the robot with a reason naming it."""
    import numpy as np
    from fleetprocs import FakeBus

    from roverbed.drivers.base import Fix
    from roverbed.fleet.messages import Plan
    from roverbed.fleet.rover import RoverAgent
    from roverbed.schema.mission import EstimatorSpec, OnboardSpec

    class Fixes:  # the positioning system: a good fix of the start pose every step
        def poll(self):
            return [Fix(time.time(), np.array([2.0, 2.0, 0.4]), np.eye(3) * 1e-6, True)]

        def close(self):
            pass

    fake = arcos_server(sip_stop_after_s=2.0)   # then the fake robot falls silent, as a dead controller
    robot = _open(fake)
    calls = []
    for name in ("command", "stop"):       # what the agent asks of the driver, in order
        def spy(*a, _f=getattr(robot, name), _n=name):
            calls.append(_n)
            return _f(*a)
        setattr(robot, name, spy)
    bus = FakeBus()
    try:
        agent = RoverAgent(bus, 1, robot, Fixes())
        plan = Plan(1, "p", np.array([[6.0, 2.0]]), 0.25, time.time(), np.array([2.0, 2.0, 0.0]), 0,
                    OnboardSpec(estimator=EstimatorSpec(mode="timestamped")))
        bus.handlers["roverbed/t/rover/1/plan"]("roverbed/t/rover/1/plan", plan)
        t_end = time.monotonic() + 5.0
        while time.monotonic() < t_end and agent.mode != "stopped":
            bus.handlers["roverbed/t/base/heartbeat"]("roverbed/t/base/heartbeat", _base_heartbeat())
            agent.step()
            time.sleep(0.05)
        assert agent.mode == "stopped"
        states = [m for k, m in bus.sent if k.endswith("/state")]
        assert "no SIP" in states[-1].reason and states[-1].reason.startswith("robot: ")
        assert calls[-1] == "stop" and "command" in calls    # it drove, then was stopped, not driven on
    finally:
        robot.close()


def _base_heartbeat():
    from roverbed.fleet.messages import Heartbeat

    return Heartbeat("base", time.time(), seq=1)


def test_a_server_that_hangs_up_on_close_is_dialled_again(arcos_server):
    # a robot left in a session behind a server that drops the line on CLOSE (AMRISim does): the
    # driver closes the stale session, finds the line gone, dials again and connects
    fake = arcos_server(in_session=True, drop_on_close=True)
    robot = _open(fake)
    try:
        assert robot.stats["reconnect_closes"] >= 1 and robot.stats["redials"] >= 1
        assert fake.connections >= 2 and fake.state == "open"
        assert _wait_for(lambda: robot.odometry() is not None)
    finally:
        robot.close()


@pytest.mark.parametrize("drive, v, dv, received", [
    # RVEL in whole deg/s at the design width 0.5837 m: ΔV 0.05 → round(4.908°/s) = 5°/s → 0.05094 m/s
    ("vel_rvel", 0.2, 0.05, (0.2, math.radians(5) * 0.5837)),
    # VEL2 in 20 mm/s steps: left 175 → 180, right 225 → 220 mm/s → V 0.2, ΔV 0.04
    ("vel2", 0.2, 0.05, (0.2, 0.04)),
    # ΔV below half a degree per second at that width is no turn at all
    ("vel_rvel", 0.2, 0.005, (0.2, 0.0)),
])
def test_the_command_as_the_robot_receives_it(drive, v, dv, received):
    from roverbed.drivers import arcos

    robot = P3ATRobot(None, P3ATSpec(drive=drive, width_m=0.5837))
    robot.params = arcos.robot_params("p3at")
    assert robot.as_received(v, dv) == pytest.approx(received, abs=1e-12)
