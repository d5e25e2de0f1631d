import numpy as np
import pytest

from roverbed.control import ControllerConfig, Plan, controller_step, run_closed_loop, settling_time, start_plan
from roverbed.vehicles import SkidSteer

L58 = 150 / 257


def test_small_offset_follows_the_designed_double_pole():
    # a rover 1 cm left of a long leg along +x, on the leg's heading: the linear loop designed for a
    # double pole at −1 rad/s gives d(t) = d0 (1 + t) e^{−t}
    car = SkidSteer(slip=False, width_m=L58, disturbance=False)
    dt = 0.01
    cfg = ControllerConfig.designed(L58, loop_dt=dt)
    plan = Plan.from_lists([[(50.0, 0.0)]])
    st = start_plan(plan, [[0.0, 0.0]])                # the leg from the origin
    s = car.initial_state([[0.0, 0.01, 0.0]])
    d = []
    for _ in range(800):
        out, st = controller_step(cfg, plan, st, s[:, :2], s[:, 2])
        d.append(out.cross_track[0])
        s = car.step(s, out.command, dt)
    t = np.arange(800) * dt
    np.testing.assert_allclose(np.array(d) / 0.01, (1 + t) * np.exp(-t), atol=0.003)


@pytest.mark.parametrize("start_deg", [30.0, -45.0])
def test_angled_start_converges_and_respects_the_intercept(start_deg):
    car = SkidSteer(slip=False, width_m=L58, disturbance=False)
    cfg = ControllerConfig(max_intercept_rad=np.radians(45))
    plan = Plan.from_lists([[(20.0, 0.0)]])
    run = run_closed_loop(car, cfg, plan, [[0.0, 0.0, np.radians(start_deg)]], duration_s=20.0)
    d = run.cross_track[:, 0]
    assert np.sign(d[5]) == np.sign(start_deg)        # turned left of the path at first, or right
    assert abs(d[-1]) < 1e-4
    assert np.all(np.abs(run.heading_desired[:, 0]) <= np.radians(45) + 1e-12)
    ts = settling_time(run.t[1:], d, final=0.0, band=0.01)
    assert 2.0 < ts < 8.0


def _failure_plan():
    # after the first waypoint, the second is 0.5 m away and needs a turn of about 100°,
    # inside the turning circle of a rover limited to ΔV ≤ 0.25 m/s (radius ≈ 0.58 m at 0.25 m/s);
    # the third lies 2 m further on
    return Plan.from_lists([[(2.0, 0.0), (1.8, 0.5), (1.8, 2.5)]])


@pytest.mark.parametrize("slip", [False, True])
def test_proportional_algorithm_circles_a_close_waypoint(slip):
    car = SkidSteer(slip=slip, disturbance=slip)
    rng = np.random.default_rng(2) if slip else None
    prop = ControllerConfig(law="proportional", max_differential_mps=0.25)
    run = run_closed_loop(car, prop, _failure_plan(), [[0.0, 0.0, 0.0]], duration_s=90.0, rng=rng)
    assert np.isnan(run.arrival_time_s[0])
    assert run.target[-1, 0] == 1                      # it did reach the first waypoint
    turns = (np.unwrap(run.pose[:, 0, 2])[-1] - run.pose[0, 0, 2]) / (2 * np.pi)
    assert turns > 3
    late = run.pose[len(run.t) // 2:, 0, :2]
    r = np.hypot(*(late - [1.8, 0.5]).T)
    assert r.max() < 1.5 and r.min() > prop.acceptance_radius_m
    # the ground-track law on the same plan and rover arrives and stops
    gt = ControllerConfig(law="ground_track", max_differential_mps=0.25)
    run2 = run_closed_loop(car, gt, _failure_plan(), [[0.0, 0.0, 0.0]], duration_s=90.0,
                           rng=np.random.default_rng(2) if slip else None)
    assert run2.arrival_time_s[0] < 30.0
    k = int(np.searchsorted(run2.t, run2.arrival_time_s[0]))
    assert np.hypot(*(run2.pose[k, 0, :2] - [1.8, 2.5])) < 0.15
    np.testing.assert_array_equal(run2.pose[k + 1:, 0, :2], np.broadcast_to(run2.pose[k + 1, 0, :2],
                                                                            run2.pose[k + 1:, 0, :2].shape))
    np.testing.assert_array_equal(run2.command[k:, 0], 0.0)


def test_batch_of_rovers_and_determinism():
    car = SkidSteer()
    cfg = ControllerConfig()
    plan = Plan.from_lists([[(3.0, 0.0), (3.0, 3.0)], [(-2.0, 1.0)], [(0.0, 4.0), (4.0, 4.0), (0.0, 0.0)]])
    starts = [[0.0, 0.0, 0.0], [0.0, 0.0, np.pi], [0.0, 0.0, 1.0]]
    a = run_closed_loop(car, cfg, plan, starts, duration_s=60.0, rng=np.random.default_rng(5))
    b = run_closed_loop(car, cfg, plan, starts, duration_s=60.0, rng=np.random.default_rng(5))
    assert a.pose.tobytes() == b.pose.tobytes()
    assert np.all(np.isfinite(a.arrival_time_s))
    final = a.pose[-1, :, :2]
    np.testing.assert_allclose(final, [[3.0, 3.0], [-2.0, 1.0], [0.0, 0.0]], atol=0.15)
    wheels = np.abs(a.command[..., 0:1] + np.array([0.5, -0.5]) * a.command[..., 1:2])
    assert wheels.max() <= 0.7 + 1e-12


class _LaggedUnicycle:
    """A toy vehicle type (not a skid-steer): the turn rate follows ΔV/L with a first-order lag."""

    state_dim = 4
    command_dim = 2

    @property
    def limits(self):
        from roverbed.vehicles import CommandLimits
        return CommandLimits(1.0)

    def initial_state(self, pose, rng=None):
        pose = np.atleast_2d(np.asarray(pose, dtype=float))
        return np.column_stack([pose, np.zeros(len(pose))])

    def move(self, state, command, dt):
        out = state.copy()
        w = state[:, 3]
        out[:, 0] += command[:, 0] * dt * np.cos(state[:, 2])
        out[:, 1] += command[:, 0] * dt * np.sin(state[:, 2])
        out[:, 2] += w * dt
        return out

    def evolve(self, state, command, dt, rng=None):
        out = state.copy()
        out[:, 3] += (command[:, 1] / 0.5 - state[:, 3]) * min(1.0, dt / 0.1)
        return out

    def step(self, state, command, dt, rng=None):
        return self.evolve(self.move(state, command, dt), command, dt, rng)


def test_other_vehicle_types_plug_in():
    from roverbed.vehicles import Vehicle
    car = _LaggedUnicycle()
    assert isinstance(car, Vehicle)
    plan = Plan.from_lists([[(3.0, 0.0), (3.0, 3.0)]])
    run = run_closed_loop(car, ControllerConfig.designed(0.5), plan, [[0.0, 0.5, 0.0]], duration_s=40.0)
    assert np.isfinite(run.arrival_time_s[0])
    assert np.hypot(*(run.pose[-1, 0, :2] - [3.0, 3.0])) < 0.15


def test_proportional_orbit_radius_matches_the_polar_analysis():
    # ρ̇ = −V cos e, ė = (V/ρ) sin e − k e has a stable orbit at e = 90°, ρ* = 2V/(kπ), k = K_v V / L
    L, V, kv = L58, 0.25, 1.0
    car = SkidSteer(slip=False, width_m=L, disturbance=False)
    cfg = ControllerConfig(law="proportional", kv=kv, speed_mps=V, acceptance_radius_m=0.0)
    plan = Plan.from_lists([[(0.0, 0.3)]])
    run = run_closed_loop(car, cfg, plan, [[0.0, 0.0, 0.0]], duration_s=120.0, loop_hz=200.0)
    rho = np.hypot(*(run.pose[-2000:, 0, :2] - [0.0, 0.3]).T)
    expected = 2 * V / (kv * V / L * np.pi)
    np.testing.assert_allclose(rho, expected, rtol=0.01)
    assert not run.saturated[-2000:].any()
