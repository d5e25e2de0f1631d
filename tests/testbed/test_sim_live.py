"""An experimenter's own planner, control law and vehicle — defined here, in the test file, not in
the package — run through `roverbed run` (the lockstep simulator) and `roverbed live` (base, world
and rover programs on loopback), and arrive at the same times in both."""

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np

from roverbed.control import advance_plan
from roverbed.control.protocol import ControlStep
from roverbed.planning import PlanUpdate


class Unicycle:
    """A vehicle of our own: commands (v m/s, ω rad/s), exact arcs, no hidden state."""

    state_dim = 3
    command_dim = 2

    @property
    def limits(self):
        from roverbed.vehicles import CommandLimits

        return CommandLimits(max_wheel_speed_mps=0.7)

    def initial_state(self, pose, rng=None):
        return np.array(pose, dtype=float).reshape(-1, 3).copy()

    def move(self, state, command, dt):
        x, y, th = state[:, 0], state[:, 1], state[:, 2]
        v, w = command[:, 0], command[:, 1]
        dt = np.broadcast_to(np.asarray(dt, dtype=float), v.shape)
        small = np.abs(w) < 1e-9
        ws = np.where(small, 1.0, w)
        th1 = th + w * dt
        nx = np.where(small, x + v * dt * np.cos(th), x + v / ws * (np.sin(th1) - np.sin(th)))
        ny = np.where(small, y + v * dt * np.sin(th), y - v / ws * (np.cos(th1) - np.cos(th)))
        return np.stack([nx, ny, (th1 + math.pi) % (2 * math.pi) - math.pi], axis=1)

    def evolve(self, state, command, dt, rng=None):
        return state.copy()

    def step(self, state, command, dt, rng=None):
        return self.move(state, command, dt)


class Pursuit:
    """A control law of our own for the unicycle: turn towards the waypoint at rate k·(bearing error)."""

    command_dim = 2

    def __init__(self, speed_mps=0.25, acceptance_radius_m=0.1, turn_gain=1.5):
        self.speed, self.radius, self.k = speed_mps, acceptance_radius_m, turn_gain

    def initial_state(self, count):
        return None

    def step(self, plan, plan_state, estimate, state):
        ps = advance_plan(plan, plan_state, estimate.position, acceptance_radius_m=self.radius,
                          switch_on_passing=False)
        target = ps.target_point(plan)
        bearing = np.arctan2(target[:, 1] - estimate.position[:, 1], target[:, 0] - estimate.position[:, 0])
        err = (bearing - estimate.heading + math.pi) % (2 * math.pi) - math.pi
        v = np.where(ps.done, 0.0, plan.speeds(self.speed))
        w = np.where(ps.done, 0.0, np.clip(self.k * err, -1.0, 1.0))
        return ControlStep(np.stack([v, w], axis=1), ps, None, bearing, np.zeros(len(v)))


class MoveTheGoal:
    """A planner of our own: at 4 s, rover 2's goal moves 1 m in +y, driven at 0.3 m/s."""

    period_s = 0.5

    def __init__(self):
        self.sent = False

    def update(self, view):
        if self.sent or view.t < 4.0:
            return []
        self.sent = True
        return [PlanUpdate(2, np.array([[6.0, 6.0]]), speed=0.3)]


MISSION = f'''
name = "own_parts"
duration_s = 25.0
seed = 3
[estimator]
mode = "timestamped"
[controller]
class = "{Path(__file__).resolve()}:Pursuit"
speed_mps = 0.25
[vehicle]
class = "{Path(__file__).resolve()}:Unicycle"
[planner]
class = "{Path(__file__).resolve()}:MoveTheGoal"
[[rover]]
start = [3.0, 3.0, 0.0]
waypoints = [[6.0, 3.0]]
[[rover]]
start = [3.0, 5.0, 0.0]
waypoints = [[6.0, 5.0]]
'''


def _cli(*args, timeout):
    return subprocess.run([sys.executable, "-m", "roverbed.cli", *args], capture_output=True, text=True,
                          timeout=timeout)


def test_own_planner_law_and_vehicle_arrive_at_the_same_times_in_run_and_live(tmp_path):
    mission = tmp_path / "own_parts.toml"
    mission.write_text(MISSION)
    sim = _cli("run", str(mission), "--out", str(tmp_path / "sim"), timeout=120)
    assert sim.returncode == 0, sim.stderr[-2000:]
    live = _cli("live", str(mission), "--out", str(tmp_path / "live"), "--lead", "1", timeout=180)
    assert live.returncode == 0, live.stderr[-2000:] + live.stdout[-2000:]
    ms = json.loads((tmp_path / "sim" / "metrics.json").read_text())["rovers"]
    ml = json.loads((tmp_path / "live" / "metrics.json").read_text())["rovers"]
    # closed form (exact fixes aside): rover 1 drives 3 m − 0.1 m at 0.25 m/s straight ahead
    assert abs(ms["1"]["arrival_time_s"] - 2.9 / 0.25) < 0.3
    for rid in ("1", "2"):
        assert abs(ms[rid]["arrival_time_s"] - ml[rid]["arrival_time_s"]) <= 0.2, (ms[rid], ml[rid])
        assert ms[rid]["closure_error_m"] < 0.12 and ml[rid]["closure_error_m"] < 0.12   # within the radius
    # rover 2 went to the moved goal (closure above is its newest plan's): re-planned at 4 s from (4, 5),
    # it drives hypot(2, 1) − 0.1 m at 0.3 m/s (the turn towards it costs a little more)
    expected = 4.0 + (math.hypot(2.0, 1.0) - 0.1) / 0.3
    assert expected - 0.1 < ms["2"]["arrival_time_s"] < expected + 0.4
