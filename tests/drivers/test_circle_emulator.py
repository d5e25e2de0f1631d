"""``roverbed control circle-test --robot`` end to end on the real driver path: the P3-AT driver over
TCP against the world's Pioneer emulator, a short version of the test (two pairs, a fifth of a turn
each).

The truth is the emulated firmware's wheel base. With ``--robot-drive vel2`` each wheel is
commanded, and the P3-AT firmware turns a wheel-speed difference into a turn rate with its
DiffConvFactor 0.0034 (ARIA's ``params/p3at.p``): ω = (v_R − v_L) · 0.0034 / 2 per mm/s, so the
width the circle test identifies, ΔV/ω, is 2/0.0034 mm = 0.5882 m — whatever the driver's own
width setting (left at its default 0.5837 m here, to show it plays no part).

The tolerance: the wheel speeds are chosen on VEL2's 20 mm/s steps (0.20/0.32 and 0.14/0.38 m/s),
so the commands reach the firmware exactly and its odometry is the exact arc of the ramped speeds;
past the fit's first second the ramps are over. What is left is the fit's noise: positions in
0.465 mm units (σ 0.13 mm on radii of 0.64 and 1.27 m: 2e-4 rad) and the SIP times the driver
stamps on arrival — up to a world step (25 ms) after the odometry was integrated, plus the
loaded machine's jitter: σ about 10 ms, ω·σ ≤ 4e-3 rad. The least-squares slope of angle over
time then has σ_ω = σ_θ·√(12/N)/T: 6e-4 rad/s over the 3.6 s and 36 samples of the faster run
(0.16 % of 0.41 rad/s), less for the slower; 3σ is within 0.5 %.
"""

import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pytest

from roverbed.cli import main

_spec = importlib.util.spec_from_file_location("emulator_rig", Path(__file__).with_name("test_emulator.py"))
_rig = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_rig)
world_server, IDEAL = _rig.world_server, _rig.IDEAL                    # the emulator's own fixture

FIRMWARE_WHEEL_BASE_M = 2 / 0.0034 / 1000


def test_circle_test_on_the_emulated_pioneer_identifies_the_firmwares_wheel_base(world_server, tmp_path):
    world, _, port, _ = world_server(np.array([[8.0, 8.0, math.radians(30.0)]]), IDEAL)
    assert main(["control", "circle-test", "--robot", f"p3at:tcp:127.0.0.1:{port}", "--robot-drive", "vel2",
                 "--speeds", "0.26", "--differentials", "0.12", "0.24", "--runs", "1", "--turns", "0.2",
                 "--out", str(tmp_path)]) == 0
    m = json.loads((tmp_path / "metrics.json").read_text())["circle_test"]
    assert m["runs"] == 2 and m["source"] == "odometry"
    assert m["effective_width_lsq_m"] == pytest.approx(FIRMWARE_WHEEL_BASE_M, rel=0.005)
    assert (tmp_path / "circle_test.mcap").exists()


class TrueFixes:
    """An external positioning source that reports the body's true position (the world's
    simulated ground truth), time-stamped when it is read."""

    def __init__(self, world):
        self.world = world

    def poll(self):
        import time

        from roverbed.drivers.base import Fix

        x, y = self.world.state[0, :2]
        return [Fix(time.time(), np.array([x, y, 0.0]), np.eye(3) * 1e-6, True)]

    def close(self):
        pass


def test_circle_test_fitted_to_external_fixes_identifies_the_bodys_width_not_the_firmwares(world_server, tmp_path):
    """A body 0.65 m wide driven by firmware that believes in 0.5882 m: the odometry would say
    0.5882 m, the ground's track — the fixes — says 0.65 m (the body turns at ΔV/0.65). One run,
    the same 0.5 % budget as above."""
    from roverbed.experiments.drive import drive_circles
    from roverbed.schema.driver import P3ATSpec
    from roverbed.vehicles import SkidSteer, identify_width

    wide = SkidSteer(slip=False, disturbance=False, width_m=0.65)
    world, _, port, _ = world_server(np.array([[8.0, 8.0, 0.0]]), wide)
    v, dv, fit, code = drive_circles(f"p3at:tcp:127.0.0.1:{port}", [0.26], [0.24], runs=1, turns=0.2,
                                     out=str(tmp_path), robot_spec=P3ATSpec(drive="vel2"),
                                     positioning=TrueFixes(world))
    assert code == 0 and dv.tolist() == [pytest.approx(0.24)]
    assert identify_width(dv, fit.turn_rate).width_m == pytest.approx(0.65, rel=0.005)
    rows = (tmp_path / "circle_fixes.csv").read_text().splitlines()
    assert rows[0] == "segment,v_cmd,dv_cmd,t,x,y" and len(rows) > 40


def test_fixes_not_usable_not_finite_or_out_of_order_are_refused_and_counted():
    from roverbed.drivers.base import Fix
    from roverbed.experiments.drive import _Recorder

    rec = _Recorder(None, 0.0)
    rec.sent(0.0, 0.2, 0.1)
    cov = np.eye(3) * 1e-6
    for f in (Fix(1.0, np.array([1.0, 2.0, 0.0]), cov, True), Fix(1.1, np.array([1.0, 2.0, 0.0]), cov, False),
              Fix(1.2, np.array([np.nan, 2.0, 0.0]), cov, True), Fix(math.inf, np.array([1.0, 2.0, 0.0]), cov, True),
              Fix(0.9, np.array([1.0, 2.0, 0.0]), cov, True), Fix(1.3, np.array([1.1, 2.0, 0.0]), cov, True)):
        rec._take_fix(f, 0)
    assert [r[3] for r in rec.fixes] == [1.0, 1.3] and rec.fixes[0][1:3] == (0.2, 0.1)
    assert rec.fixes_refused == {"not usable": 1, "not finite": 2, "older than the last": 1}


@pytest.mark.parametrize("args, message", [
    (["--positioning", "sim"], "only with --robot"),
    (["--robot", "p3at:tcp:127.0.0.1:9", "--positioning", "zenoh:"], "give the key"),
    (["--robot", "p3at:tcp:127.0.0.1:9", "--positioning", "gps"], "unknown driver"),
])
def test_a_bad_positioning_source_is_refused_before_the_robot_is_dialled(args, message, capsys):
    assert main(["control", "circle-test", *args]) == 2
    assert message in capsys.readouterr().err


WIDE_MISSION = """
name = "wide"
duration_s = 60.0
seed = 1
room = "default"
[sensor]
rate_hz = 20.0
noise_scale = 0.0
static_errors = false
[vehicle]
model = "plain"
width_m = 0.65
disturbance = false
[[rover]]
id = 1
start = [8.0, 8.0, 0.0]
waypoints = [[9.0, 8.0]]
"""


def test_circle_test_with_positioning_sim_fits_the_worlds_igps_fixes_over_the_network(tmp_path):
    """The whole path: `roverbed world --arcos` in its own process behind a loopback router, its
    body an ideal 0.65 m one with noiseless receivers; the circle test drives it over ARCOS and
    fits the world's iGPS fixes of rover 1 that reach it over Zenoh: the body's 0.65 m (one run,
    the budget above), not the 0.5882 m of the firmware's odometry."""
    from fleetprocs import Fleet

    from roverbed.experiments.fleet import free_port, wait_listening

    mission = tmp_path / "wide.toml"
    mission.write_text(WIDE_MISSION)
    fleet = Fleet(tmp_path, lifetime_s=90.0)
    try:
        port = free_port()
        fleet.start("world", "world", "default", "--mission", str(mission), "--arcos", str(port),
                    "--duration", "90")
        wait_listening(port, timeout_s=60.0)
        out = tmp_path / "out"
        assert main(["control", "circle-test", "--robot", f"p3at:tcp:127.0.0.1:{port}", "--robot-drive", "vel2",
                     "--speeds", "0.26", "--differentials", "0.24", "--runs", "1", "--turns", "0.2",
                     "--positioning", "sim", "--id", "1", "--out", str(out), *fleet.net]) == 0
        m = json.loads((out / "metrics.json").read_text())["circle_test"]
        assert m["source"] == "sim"
        assert m["effective_width_lsq_m"] == pytest.approx(0.65, rel=0.005)
    finally:
        fleet.stop_all()
