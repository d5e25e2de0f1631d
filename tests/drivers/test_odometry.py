"""Positioning from odometry: the frame change (a closed-form rotation), the fixes of a robot
driving a known arc, the covariance model σ² = σ₀² + q s, and odometry between external fixes."""

import math

import numpy as np
import pytest

from roverbed.drivers.base import Fix, Odometry, RobotStatus
from roverbed.drivers.odometry import (Anchored, FusedPositioning, OdometryNoise, OdometryPositioning,
                                       odometry_to_world)


class OdometryRobot:
    """A robot whose odometry is whatever the test sets (``odo``)."""

    def __init__(self, odo=None):
        self.odo = odo

    def command(self, t, v, dv): pass
    def stop(self): pass
    def estop(self): pass
    def odometry(self): return self.odo
    def status(self): return RobotStatus()
    def close(self): pass


class QueuePositioning:
    def __init__(self):
        self.pending = []

    def poll(self):
        out, self.pending = self.pending, []
        return out

    def close(self):
        pass


def arc(t, radius=2.0, w=0.25):
    """Odometry of a robot that started at the odometry origin heading +x and turns left at w rad/s
    on a circle of ``radius``: x = R sin(wt), y = R (1 − cos(wt)), heading wt."""
    return Odometry(t, radius * math.sin(w * t), radius * (1 - math.cos(w * t)), w * t, radius * w, w)


def test_odometry_to_world_rotates_and_shifts_by_the_anchor():
    # the odometry pose (1, 2) heading +y is the world pose (5, 5) heading +x: 1 m along +y in
    # odometry is 1 m along +x in the world, 1 m along −x in odometry is 1 m along +y
    got = odometry_to_world(np.array([[1.0, 3.0, math.pi / 2], [0.0, 2.0, math.pi]]), [1.0, 2.0, math.pi / 2],
                            [5.0, 5.0, 0.0])
    np.testing.assert_allclose(got, [[6.0, 5.0, 0.0], [5.0, 6.0, math.pi / 2]], atol=1e-12)


def test_odometry_fixes_follow_the_arc_in_the_world_with_variance_growing_with_distance():
    robot = OdometryRobot(arc(0.0))
    noise = OdometryNoise(sigma0_m=0.005, q_m2_per_m=1e-4)
    pos = OdometryPositioning(robot, noise)
    assert isinstance(pos, Anchored)
    assert pos.poll() == []  # not anchored: nothing
    start = np.array([3.0, 1.0, math.pi / 2])  # the mission's start: at (3, 1) heading +y
    pos.anchor(0.0, start)
    dt, w, radius = 0.1, 0.25, 2.0
    for k in range(1, 41):
        robot.odo = arc(k * dt)
        (f,) = pos.poll()
        a = w * k * dt
        # the arc turned by the start heading: left turn from +y goes towards −x
        want = start[:2] + [-radius * (1 - math.cos(a)), radius * math.sin(a)]
        np.testing.assert_allclose(f.position[:2], want, atol=1e-12)
        chords = k * 2 * radius * math.sin(w * dt / 2)  # the distance summed over the readings
        np.testing.assert_allclose(np.diag(f.covariance)[:2], 0.005 ** 2 + 1e-4 * chords, rtol=1e-12)
        assert f.ok and f.t == k * dt
    assert pos.poll() == []  # the same reading again: no new fix


def test_odometry_readings_that_are_not_finite_are_refused_and_counted():
    robot = OdometryRobot(arc(0.0))
    pos = OdometryPositioning(robot)
    pos.anchor(0.0, np.zeros(3))
    robot.odo = Odometry(0.1, math.nan, 0.0, 0.0, 0.0, 0.0)
    assert pos.poll() == []
    assert pos._track.refused == 1
    robot.odo = arc(0.2)
    assert len(pos.poll()) == 1


@pytest.mark.parametrize("kw", [{"sigma0_m": 0}, {"q_m2_per_m": -1.0}, {"sigma0_m": math.nan}])
def test_odometry_noise_is_validated(kw):
    with pytest.raises(ValueError, match=next(iter(kw))):
        OdometryNoise(**kw)


def straight(t, v=0.3):
    return Odometry(t, v * t, 0.0, 0.0, v, 0.0)


def ext_fix(t, x, y, var=1e-6):
    return Fix(t, np.array([x, y, 0.4]), np.eye(3) * var, True)


def test_fused_positions_are_dead_reckoned_from_the_last_external_fix_between_fixes():
    robot, ext = OdometryRobot(straight(0.0)), QueuePositioning()
    noise = OdometryNoise()
    fused = FusedPositioning(ext, robot, noise, max_coast_s=1.0, max_coast_m=0.3)
    fused.anchor(0.0, np.array([4.0, 4.0, math.pi / 2]))  # the robot's +x is the world's +y
    assert fused.poll() == []
    ext.pending = [ext_fix(0.05, 4.0, 4.02)]
    robot.odo = straight(0.1)
    out = fused.poll()
    assert out[0].t == 0.05 and out[0].position[1] == 4.02  # the external fix, as it came
    # then the odometry from 0.05 (x = 0.015, interpolated) to 0.1 (x = 0.03): 15 mm along the world's +y
    np.testing.assert_allclose(out[1].position[:2], [4.0, 4.02 + 0.015], atol=1e-12)
    np.testing.assert_allclose(out[1].covariance[:2, :2], np.eye(2) * (1e-6 + noise.variance(0.015)), rtol=1e-12)
    assert out[1].t == 0.1 and out[1].position[2] == 0.4
    for k in range(2, 11):  # to 1.0 s: 0.285 m driven since the fix, within both bounds
        robot.odo = straight(0.1 * k)
        (f,) = fused.poll()
        np.testing.assert_allclose(f.position[:2], [4.0, 4.02 + 0.3 * (0.1 * k - 0.05)], atol=1e-12)
    robot.odo = straight(1.1)  # 1.05 s after the last external fix: no more dead reckoning
    assert fused.poll() == []


def test_fused_dead_reckoning_stops_after_max_coast_m_and_needs_the_anchor():
    robot, ext = OdometryRobot(straight(0.0, v=1.0)), QueuePositioning()
    fused = FusedPositioning(ext, robot, max_coast_s=10.0, max_coast_m=0.3)
    ext.pending = [ext_fix(0.0, 2.0, 2.0)]
    assert len(fused.poll()) == 1  # no new odometry, no anchor: the external fix only
    robot.odo = straight(0.1, v=1.0)
    assert len(fused.poll()) == 0  # no anchor: the odometry's heading in the world is unknown
    fused.anchor(0.1, np.array([2.1, 2.0, 0.0]))
    robot.odo = straight(0.2, v=1.0)
    (f,) = fused.poll()
    np.testing.assert_allclose(f.position[:2], [2.2, 2.0], atol=1e-12)
    robot.odo = straight(0.4, v=1.0)  # 0.4 m from the fix
    assert fused.poll() == []


def test_fused_passes_external_fixes_for_a_robot_without_odometry():
    ext = QueuePositioning()
    fused = FusedPositioning(ext, OdometryRobot(None))
    fused.anchor(0.0, np.zeros(3))
    ext.pending = [ext_fix(0.1, 1.0, 1.0), ext_fix(0.2, 1.0, 1.1)]
    assert [f.t for f in fused.poll()] == [0.1, 0.2]
