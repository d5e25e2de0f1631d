"""``roverbed drive`` and ``roverbed control circle-test --robot``, on a fake Pioneer run on simulated time.

The fake answers as the firmware does: a 100 ms cycle, a command taking effect at the next cycle,
one odometry report (SIP) per cycle stamped with the cycle's time, positions that go negative and a
heading that wraps at ±π. It moves on exact arcs with a known effective width (ω = ΔV / L), written
here independently of the code under test, so distances, turn rates and widths have closed forms.
"""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest

from roverbed.cli import main
from roverbed.drivers.base import Odometry, RobotStatus
from roverbed.experiments import drive, fleet
from roverbed.runlog import read_log
from roverbed.runlog.schema import ROBOT_ODOMETRY

T0 = 1_700_000_000.05           # epoch time, half a cycle after a firmware cycle
CYCLE = 0.1
START = (-0.948, -2.0, 3.0)     # negative positions, a heading about to wrap


class FakeClock:
    """Simulated epoch time: ``sleep`` advances it; Ctrl-C (KeyboardInterrupt) at ``interrupt_at``."""

    def __init__(self, t: float = T0, interrupt_at: float | None = None):
        self.t, self.interrupt_at = t, interrupt_at

    def now(self) -> float:
        return self.t

    def sleep(self, seconds: float) -> None:
        self.t += seconds
        if self.interrupt_at is not None and self.t >= self.interrupt_at:
            raise KeyboardInterrupt


def arc(pose, v, w, dt):
    """Exact pose after dt at speed v and turn rate w (heading unwrapped)."""
    x, y, th = pose
    if abs(w) < 1e-15:
        return x + v * dt * math.cos(th), y + v * dt * math.sin(th), th
    r = v / w
    return x + r * (math.sin(th + w * dt) - math.sin(th)), y - r * (math.cos(th + w * dt) - math.cos(th)), th + w * dt


class FakePioneer:
    """A Robot whose firmware cycles every 100 ms: a command received is taken at the next cycle;
    odometry is the pose at the last cycle. ``noise_m`` white noise on reported x, y; ``fault_at``
    (epoch s): from then on status() reports a fault and no new SIP arrives; ``glitch_at``: the SIP
    of that cycle reports a jump of 1000 m."""

    def __init__(self, clock: FakeClock, width_m: float, *, noise_m: float = 0.0, fault_at: float | None = None,
                 glitch_at: float | None = None, seed: int = 3):
        self.clock, self.width = clock, width_m
        self.noise, self.fault_at, self.glitch_at = noise_m, fault_at, glitch_at
        self.rng = np.random.default_rng(seed)
        self.k = math.floor(clock.t / CYCLE)
        self.pose = START
        self.in_force = (0.0, 0.0)
        self.pending = (0.0, 0.0)
        self.sip: Odometry | None = None
        self.sent: list[tuple[float, float, float]] = []   # (when, v, dv)
        self.stopped = self.closed = False
        self._report()

    def _faulted(self) -> bool:
        return self.fault_at is not None and self.clock.t >= self.fault_at

    def _report(self) -> None:
        x, y, th = self.pose
        t = self.k * CYCLE
        if self.noise:
            x, y = x + self.noise * self.rng.standard_normal(), y + self.noise * self.rng.standard_normal()
        if self.glitch_at is not None and abs(t - self.glitch_at) < CYCLE / 2:
            x += 1000.0
        v, dv = self.in_force
        self.sip = Odometry(t, x, y, math.remainder(th, 2 * math.pi), v, dv / self.width)

    def _advance(self) -> None:
        k_now = math.floor(self.clock.t / CYCLE + 1e-9)
        while self.k < k_now:
            v, dv = self.in_force
            self.pose = arc(self.pose, v, dv / self.width, CYCLE)
            self.k += 1
            self.in_force = self.pending
            if not (self.fault_at is not None and self.k * CYCLE >= self.fault_at):
                self._report()

    def command(self, t, v, dv):
        self._advance()
        self.pending = (float(v), float(dv))
        self.sent.append((self.clock.t, *self.pending))

    def stop(self):
        self.command(self.clock.t, 0.0, 0.0)
        self.stopped = True

    def estop(self):
        self.stop()

    def odometry(self):
        self._advance()
        return self.sip

    def status(self):
        self._advance()
        return RobotStatus(battery_v=12.6, fault="no SIP from the robot for 0.6 s" if self._faulted() else None)

    def close(self):
        self.closed = True


@pytest.fixture
def rig(monkeypatch):
    """Install a fake clock and a fake Pioneer behind fleet._driver; returns a factory of them."""
    made = {}

    def make(width_m=0.5, interrupt_at=None, **kw):
        clock = FakeClock(interrupt_at=interrupt_at)
        robot = FakePioneer(clock, width_m, **kw)
        monkeypatch.setattr(drive, "CLOCK", clock)
        monkeypatch.setattr(fleet, "_driver", lambda spec, kind, bus, rover, *a, **k: robot)
        made.update(clock=clock, robot=robot)
        return robot

    return make


def _metrics(path):
    return json.loads((path / "metrics.json").read_text())


@pytest.mark.parametrize("v, dv, duration", [(0.25, 0.06, 20.0), (0.3, -0.2, 7.5), (0.2, 0.0, 3.0)])
def test_drive_summary_distance_turn_and_width_are_the_closed_form(rig, tmp_path, v, dv, duration):
    robot = rig(width_m=0.5)
    assert main(["drive", "p3at:/dev/ttyFAKE", "--v", str(v), "--dv", str(dv), "--duration", str(duration),
                 "--out", str(tmp_path)]) == 0
    m = _metrics(tmp_path)["drive"]
    w = dv / 0.5
    assert m["distance_m"] == pytest.approx(v * duration, rel=1e-9)
    assert m["mean_speed_mps"] == pytest.approx(v, rel=1e-9)
    assert m["turn_rate_radps"] == pytest.approx(w, rel=1e-9, abs=1e-12)
    if dv:
        assert m["effective_width_m"] == pytest.approx(0.5, rel=1e-9)
        assert m["radius_m"] == pytest.approx(v / abs(w), rel=1e-9)
    else:
        assert m["effective_width_m"] is None and m["radius_m"] is None   # NaN and inf: null in JSON
    assert m["battery_v"] == 12.6 and m["refused"] == {}
    assert robot.stopped and robot.closed and robot.in_force == (0.0, 0.0)
    stream = [c for c in robot.sent if c[1:] == (v, dv)]
    assert len(stream) == round(duration * drive.RATE_HZ) and robot.sent[-1][1:] == (0.0, 0.0)
    np.testing.assert_allclose(np.diff([c[0] for c in stream]), 1 / drive.RATE_HZ, atol=1e-6)  # steady 10 Hz


def test_drive_log_holds_the_declared_fields_and_the_command_in_force(rig, tmp_path):
    rig(width_m=0.5)
    assert main(["drive", "p3at:/dev/ttyFAKE", "--v", "0.2", "--dv", "0.1", "--duration", "2",
                 "--out", str(tmp_path)]) == 0
    log = read_log(tmp_path / "drive.mcap")
    assert set(log.topics) == {ROBOT_ODOMETRY.name}
    msgs = log.messages[ROBOT_ODOMETRY.name]
    assert all(set(m) == {"t"} | ROBOT_ODOMETRY.keys for m in msgs)
    times = [m["time"] for m in msgs]
    assert np.all(np.diff(times) > 0)                                     # each SIP recorded once
    assert msgs[0]["x"] == pytest.approx(START[0]) and msgs[0]["y"] == pytest.approx(START[1])
    driving = [m for m in msgs if m["v_cmd"] == 0.2]
    assert len(driving) == 20 and all(m["dv_cmd"] == 0.1 and m["segment"] == 0 for m in driving)
    assert all(-math.pi <= m["heading"] <= math.pi for m in msgs)
    assert msgs[-1]["v"] == 0.0 and msgs[-1]["v_cmd"] == 0.0 and all(m["fault"] is None for m in msgs)


def test_drive_refuses_an_odometry_jump_and_counts_it(rig, tmp_path):
    rig(width_m=0.5, glitch_at=math.floor(T0 / CYCLE) * CYCLE + 1.0)
    assert main(["drive", "p3at:/dev/ttyFAKE", "--v", "0.2", "--dv", "0.1", "--duration", "3",
                 "--out", str(tmp_path)]) == 0
    m = _metrics(tmp_path)["drive"]
    assert m["refused"] == {"moved faster than the wheel limit": 1}
    assert m["distance_m"] == pytest.approx(0.6, rel=1e-9)               # the arcs around the gap are still arcs
    xs = [msg["x"] for msg in read_log(tmp_path / "drive.mcap").messages[ROBOT_ODOMETRY.name]]
    assert max(xs) < 0.0


@pytest.mark.parametrize("argv, words", [
    (["drive", "sim", "--v", "0.2", "--duration", "5"], "--robot sim: a simulated body reports no odometry"),
    (["drive", "p3at:/dev/ttyFAKE", "--v", "0.2", "--duration", "0"], "--duration: expected seconds in"),
    (["drive", "p3at:/dev/ttyFAKE", "--v", "0.2", "--duration", "-3"], "--duration: expected seconds in"),
    (["drive", "p3at:/dev/ttyFAKE", "--v", "0.2", "--duration", "601"], r"--duration: expected seconds in \(0, 600\]"),
    (["drive", "p3at:/dev/ttyFAKE", "--v", "0.2", "--duration", "nan"], "--duration: expected seconds in"),
    (["drive", "p3at:/dev/ttyFAKE", "--v", "0.6", "--dv", "0.4", "--duration", "5"], "beyond the P3-AT's 0.7 m/s"),
    (["drive", "p3at:/dev/ttyFAKE", "--v", "inf", "--duration", "5"], "--v: expected a finite speed"),
    (["drive", "tank:1", "--v", "0.2", "--duration", "5"], "--robot tank:1: unknown driver"),
])
def test_drive_bad_input_is_one_line_and_exit_2(rig, tmp_path, capsys, argv, words):
    robot = rig()
    assert main(argv + ["--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1
    assert re.search(words, err), err
    assert robot.sent == []


def test_drive_fault_mid_run_stops_with_exit_1_and_keeps_a_readable_record(rig, tmp_path, capsys):
    robot = rig(width_m=0.5, fault_at=T0 + 2.0)
    assert main(["drive", "p3at:/dev/ttyFAKE", "--v", "0.25", "--dv", "0.05", "--duration", "10",
                 "--out", str(tmp_path)]) == 1
    err = [line for line in capsys.readouterr().err.splitlines() if not line.startswith("drive:")]  # no progress
    assert err == ["roverbed: drive: robot fault: no SIP from the robot for 0.6 s; the robot is stopped and the "
                   "record kept"]
    assert robot.stopped and robot.closed and len(robot.sent) < 30
    msgs = read_log(tmp_path / "drive.mcap").messages[ROBOT_ODOMETRY.name]
    assert msgs[-1]["fault"] == "no SIP from the robot for 0.6 s"
    assert all(m["fault"] is None for m in msgs[:-1]) and max(m["time"] for m in msgs) < 2.0
    # moving from the cycle at 0.05 s to the last SIP, of the cycle at 1.95 s (none from 2.0 s on)
    assert msgs[-1]["time"] == pytest.approx(1.95, abs=1e-6)
    assert _metrics(tmp_path)["drive"]["distance_m"] == pytest.approx(0.25 * 1.9, rel=1e-9)


def test_drive_ctrl_c_stops_the_robot_and_keeps_the_record(rig, tmp_path):
    robot = rig(width_m=0.5, interrupt_at=T0 + 1.0)
    assert main(["drive", "p3at:/dev/ttyFAKE", "--v", "0.2", "--duration", "10", "--out", str(tmp_path)]) == 130
    assert robot.stopped and robot.pending == (0.0, 0.0) and robot.closed
    msgs = read_log(tmp_path / "drive.mcap").messages[ROBOT_ODOMETRY.name]
    assert msgs[-1]["fault"] == "interrupted (Ctrl-C)" and len(msgs) >= 10


@pytest.mark.parametrize("noise_m", [0.0, 0.002])
def test_circle_test_on_a_robot_identifies_its_width_within_1_percent(rig, tmp_path, noise_m):
    rig(width_m=0.5, noise_m=noise_m)
    assert main(["control", "circle-test", "--robot", "p3at:/dev/ttyFAKE", "--speeds", "0.2", "0.3",
                 "--differentials", "0.1", "0.2", "--runs", "1", "--out", str(tmp_path)]) == 0
    m = _metrics(tmp_path)["circle_test"]
    assert m["runs"] == 4 and m["pairs"] == 4 and m["source"] == "odometry"
    assert m["effective_width_lsq_m"] == pytest.approx(0.5, rel=0.01)
    pp = m["per_pair"]
    radius = np.array(pp["speed_cmd"]) * 0.5 / np.array(pp["differential"])   # R = V L / ΔV
    np.testing.assert_allclose(pp["radius"], radius, rtol=0.01)
    assert (tmp_path / "circle_test.png").exists()
    segments = {msg["segment"] for msg in read_log(tmp_path / "circle_test.mcap").messages[ROBOT_ODOMETRY.name]}
    assert segments == {0, 1, 2, 3}


def test_circle_test_on_sim_is_refused_in_one_line(capsys):
    assert main(["control", "circle-test", "--robot", "sim", "--speeds", "0.2", "--differentials", "0.1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "a simulated body reports no odometry" in err[0]
