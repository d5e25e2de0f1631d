"""The actuated P3-AT: command latency, acceleration ramps, the speed loop's lag — against closed
forms and an independent fine-step integration."""

import dataclasses
import math

import numpy as np
import pytest

from roverbed.drivers.arcos import Config
from roverbed.vehicles import P3AT, SkidSteer


def car(latency=0.0, lag=0.0, accel=0.3, decel=0.3, model="plain", **kw):
    p = dataclasses.replace(P3AT, latency_s=latency, speed_loop_time_s=lag, accel_mps2=accel, decel_mps2=decel, **kw)
    return SkidSteer(p, model=model, disturbance=False, actuation=True)


def drive(vehicle, state, command, seconds, dt=0.05):
    for _ in range(int(round(seconds / dt))):
        state = vehicle.step(state, [command], dt)
    return state


def test_defaults_are_the_firmware_numbers_of_the_p3at():
    cfg = Config()
    assert P3AT.accel_mps2 == cfg.trans_accel / 1000 == 0.3
    assert P3AT.decel_mps2 == cfg.trans_decel / 1000 == 0.3
    assert P3AT.rot_accel_radps2 == pytest.approx(math.radians(100))
    assert P3AT.rot_decel_radps2 == pytest.approx(math.radians(cfg.rot_decel))


@pytest.mark.parametrize("latency,lag,decel", [(0.0, 0.0, 0.3), (0.05, 0.0, 0.3), (0.0, 0.05, 0.3),
                                               (0.05, 0.05, 0.3), (0.12, 0.08, 0.6)])
def test_stopping_distance_is_v_times_latency_plus_lag_plus_v2_over_2a(latency, lag, decel):
    v = 0.25
    c = car(latency, lag, decel=decel)
    s = drive(c, c.initial_state([[0.0, 0.0, 0.0]]), [v, 0.0], 3.0)
    assert c.wheel_speeds(s)[0] == pytest.approx([v, 0.0], abs=1e-9)
    x0 = s[0, 0]
    s = drive(c, s, [0.0, 0.0], 3.0)
    # ∫ of a first-order lag's output = ∫ of its input + T·(y0 − y∞); the ramp covers v²/(2a)
    assert s[0, 0] - x0 == pytest.approx(v * (latency + lag) + v * v / (2 * decel), abs=1e-9)


def test_the_p3at_stops_from_quarter_speed_in_about_a_tenth_of_a_metre_plus_latency_and_lag():
    c = SkidSteer(model="plain", disturbance=False, actuation=True)
    s = drive(c, c.initial_state([[0.0, 0.0, 0.0]]), [0.25, 0.0], 3.0)
    x0 = s[0, 0]
    s = drive(c, s, [0.0, 0.0], 2.0)
    assert s[0, 0] - x0 == pytest.approx(0.25 ** 2 / 0.6 + 0.25 * (P3AT.latency_s + P3AT.speed_loop_time_s))
    before = s.copy()
    s = drive(c, s, [0.0, 0.0], 5.0)
    np.testing.assert_array_equal(s[:, :3], before[:, :3])   # stopped means stopped: not a µm of creep


def test_speed_reaches_its_command_at_v_over_a_and_the_distance_is_vt_minus_v2_over_2a():
    v, a = 0.25, 0.3
    c = car(accel=a)
    s0 = c.initial_state([[0.0, 0.0, 0.0]])
    t_up = v / a
    s = c.step(s0, [[v, 0.0]], t_up - 0.01)
    assert c.wheel_speeds(s)[0, 0] == pytest.approx(a * (t_up - 0.01))
    assert s[0, 0] == pytest.approx(0.5 * a * (t_up - 0.01) ** 2)
    s = c.step(s0, [[v, 0.0]], 2.0)
    assert c.wheel_speeds(s)[0, 0] == v
    assert s[0, 0] == pytest.approx(v * 2.0 - v * v / (2 * a), abs=1e-12)


def test_the_differential_ramps_at_the_rotational_limit_times_the_effective_width():
    c = car()
    rate = P3AT.rot_accel_radps2 * P3AT.effective_width_m
    s = c.step(c.initial_state([[0.0, 0.0, 0.0]]), [[0.0, 0.2]], 0.1)
    assert c.wheel_speeds(s)[0, 1] == pytest.approx(rate * 0.1)
    # spinning on the spot from rest: heading = ½ (rate/L) t² while ramping
    assert s[0, 2] == pytest.approx(0.5 * rate / P3AT.effective_width_m * 0.1 ** 2)


def test_latency_shifts_the_whole_motion_by_the_latency():
    lat = 0.15
    a, b = car(0.0, 0.05), car(lat, 0.05)
    rng = np.random.default_rng(3)
    cmds = np.column_stack([rng.uniform(0.0, 0.4, 30), rng.uniform(-0.3, 0.3, 30)])
    sa, sb = a.initial_state([[1.0, 2.0, 0.5]]), b.initial_state([[1.0, 2.0, 0.5]])
    dt = 0.05
    track_a, track_b = [], []
    for k in range(60):
        cmd = cmds[min(k // 2, 29)][None]
        sa, sb = a.step(sa, cmd, dt), b.step(sb, cmd, dt)
        track_a.append(sa[0, :3].copy())
        track_b.append(sb[0, :3].copy())
    shift = int(round(lat / dt))
    np.testing.assert_allclose(np.array(track_b)[shift:], np.array(track_a)[:-shift], atol=1e-9)


def _fine_reference(commands, dt, latency, lag, accel, decel, dv_rate, width, h=1e-4):
    """An independent Euler integration of the actuated vehicle's equations (slow, tiny steps)."""
    x = y = th = 0.0
    sv = sd = yv = yd = 0.0
    t_end = len(commands) * dt
    n = int(round(t_end / h))
    out = []
    for k in range(n):
        t = k * h
        i = int(math.floor((t - latency) / dt + 1e-9))
        cv, cd = (0.0, 0.0) if i < 0 else commands[min(i, len(commands) - 1)]
        for name in ("v", "d"):
            cur, tgt = (sv, cv) if name == "v" else (sd, cd)
            up, down = (accel, decel) if name == "v" else (dv_rate, dv_rate)
            rate = up if (abs(tgt) > abs(cur) and cur * tgt >= 0) else down
            new = cur + math.copysign(min(rate * h, abs(tgt - cur)), tgt - cur)
            if cur * tgt < 0 and new * cur < 0:
                new = 0.0 if abs(new) < rate * h else new
            if name == "v":
                sv_next = new
            else:
                sd_next = new
        yv += (sv - yv) * h / lag if lag > 0 else sv - yv
        yd += (sd - yd) * h / lag if lag > 0 else sd - yd
        sv, sd = sv_next, sd_next
        x += yv * math.cos(th) * h
        y += yv * math.sin(th) * h
        th += yd / width * h
        if (k + 1) % int(round(dt / h)) == 0:
            out.append((x, y, th))
    return np.array(out)


def test_the_actuated_vehicle_matches_a_fine_step_integration_of_its_equations():
    dt, lat, lag = 0.05, 0.05, 0.05
    rng = np.random.default_rng(11)
    cmds = [(float(v), float(d)) for v, d in zip(rng.uniform(0.05, 0.4, 12), rng.uniform(-0.4, 0.4, 12))
            for _ in range(4)]
    c = car(lat, lag)
    s = c.initial_state([[0.0, 0.0, 0.0]])
    track = []
    for cmd in cmds:
        s = c.step(s, [cmd], dt)
        track.append(s[0, :3].copy())
    ref = _fine_reference(cmds, dt, lat, lag, 0.3, 0.3, P3AT.rot_accel_radps2 * P3AT.effective_width_m,
                          P3AT.effective_width_m)
    err = np.hypot(*(np.array(track)[:, :2] - ref[:, :2]).T)
    assert err.max() < 2e-4          # Euler at 0.1 ms over 2.4 s and ~1 m of travel
    np.testing.assert_allclose(np.array(track)[:, 2], ref[:, 2], atol=2e-4)


def test_move_over_uneven_pieces_equals_one_move():
    c = car(0.05, 0.05)
    s0 = c.initial_state([[0.0, 0.0, 0.0]])
    s0 = c.step(s0, [[0.3, 0.2]], 0.3)
    one = c.move(s0, [[0.1, -0.3]], 0.37)
    parts = s0
    for h in (0.01, 0.123, 0.0, 0.2, 0.037):
        parts = c.move(parts, [[0.1, -0.3]], h)
    np.testing.assert_allclose(parts[:, :3], one[:, :3], atol=1e-7)
    np.testing.assert_allclose(parts[:, 7:], one[:, 7:], atol=1e-12)


def test_an_actuated_batch_moves_each_row_as_it_moves_alone():
    c = SkidSteer(actuation=True)
    rng = np.random.default_rng(5)
    s = c.initial_state(rng.uniform(-1, 1, (6, 3)), np.random.default_rng(1))
    cmds = np.column_stack([rng.uniform(0, 0.5, 6), rng.uniform(-0.3, 0.3, 6)])
    dts = rng.uniform(0.0, 0.1, 6)
    batch = c.move(s, cmds, dts)
    for i in range(6):
        np.testing.assert_array_equal(batch[i], c.move(s[i:i + 1], cmds[i:i + 1], dts[i])[0])


def test_the_ideal_vehicle_keeps_its_seven_columns_and_instant_wheels():
    c = SkidSteer(slip=False, disturbance=False)
    assert c.state_dim == 7 and not c.actuation
    s = c.step(c.initial_state([[0.0, 0.0, 0.0]]), [[0.25, 0.0]], 1.0)
    assert s[0, 0] == pytest.approx(0.25)


def test_a_mission_vehicle_table_builds_the_actuated_p3at_with_its_numbers():
    import msgspec

    from roverbed.schema.mission import VehicleSpec

    v = msgspec.convert({"actuation": "p3at", "latency_s": 0.1, "rot_accel_degps2": 50.0}, VehicleSpec).vehicle()
    assert v.actuation and v.params.latency_s == 0.1 and v.params.accel_mps2 == P3AT.accel_mps2
    assert v.params.rot_accel_radps2 == pytest.approx(math.radians(50.0))
    assert not msgspec.convert({}, VehicleSpec).vehicle().actuation
    with pytest.raises(ValueError, match="latency_s"):
        VehicleSpec(latency_s=0.1)                      # a setting of the actuated vehicle, on the ideal one
    with pytest.raises(ValueError, match="width_m"):
        VehicleSpec(model="icr", width_m=0.5)


def test_the_shipped_configurations_run_the_actuated_p3at_and_can_run_the_ideal_one():
    from roverbed.sim import Scenario
    from roverbed.sim.scenario import SCENARIOS_DIR

    for name in ("octagon_thesis", "octagon_roverbed"):
        sc = Scenario.load(SCENARIOS_DIR / f"{name}.toml")
        assert sc.make_vehicle().actuation and sc.vehicle_label == "slip+p3at"
        ideal = sc.with_ideal_vehicle()
        assert not ideal.make_vehicle().actuation and ideal.vehicle_label == "slip"
        assert 'actuation = "ideal"' in ideal.text
