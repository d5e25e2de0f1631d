"""The heading's doubt (roverbed.avoidance.doubt): the read doubt against its closed form and the
time-stamped filter's own lag, the turn doubt against the vehicle models' closed forms and a
simulated vehicle's true turn."""

from types import SimpleNamespace

import numpy as np
import pytest

from roverbed.avoidance import AvoidanceConfig, read_doubt, turn_doubt, turn_error_cover
from roverbed.estimation import track_new, update
from roverbed.vehicles import P3AT
from roverbed.vehicles.skid_steer import MODELS, SkidSteer

W = P3AT.effective_width_m


def _rot(a):
    return np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])


def test_the_read_doubt_is_k_sigma_across_over_speed_plus_the_lag_times_the_turn_rate():
    cfg = AvoidanceConfig(read_sigmas=2.0)
    # velocity along +x: across is y, so σ⊥² = P_vy,vy, the lag P_yy / P_y,vy
    P = np.zeros((4, 4))
    P[0, 0], P[1, 1], P[2, 2], P[3, 3] = 4e-8, 9e-8, 0.004, 0.009
    P[0, 2] = P[2, 0] = 1e-6
    P[1, 3] = P[3, 1] = 2e-6
    v, dv = 0.2, 0.3
    rate = dv / W * (1 + cfg.turn_net_ratio + cfg.turn_spread_ratio)
    want = 2.0 * np.sqrt(0.009) / v + 9e-8 / 2e-6 * rate
    got = read_doubt(cfg, SimpleNamespace(P=P[None]), np.array([[v, 0.0]]), np.array([dv]), W)
    assert got[0] == pytest.approx(want, rel=1e-12)
    # the same velocity and covariance turned by 35°: the same doubt
    r = np.zeros((4, 4))
    r[:2, :2] = r[2:, 2:] = _rot(np.radians(35))
    turned = read_doubt(cfg, SimpleNamespace(P=(r @ P @ r.T)[None]), (r[:2, :2] @ [v, 0.0])[None], np.array([-dv]), W)
    assert turned[0] == pytest.approx(want, rel=1e-9)
    # a thesis-mode estimator (no covariance): the assumed doubt
    assert read_doubt(cfg, None, np.array([[v, 0.0]]), np.array([dv]), W)[0] == cfg.heading_error_rad


def test_the_read_doubts_lag_bounds_the_time_stamped_filters_velocity_lag_under_acceleration():
    # noise-free fixes of x = a t²/2 at 20 Hz into the filter (q = 0.5 m²/s³, fixes of 0.5 mm):
    # at steady state its velocity lags the true a t by a τ, and τ = P_pp / P_pv − T/2
    q, T, a, sd = 0.5, 0.05, 0.4, 5e-4
    s = track_new(1)
    cov = np.diag([sd * sd, sd * sd])[None, None]
    for k in range(200):
        t = k * T
        s, _ = update(s, np.array([[t]]), np.array([[[0.5 * a * t * t, 0.0]]]), cov, q)
    lag = (a * t - s.x[0, 2]) / a
    assert 0.01 < lag < 0.05
    assert s.P[0, 0, 0] / s.P[0, 0, 2] - T / 2 == pytest.approx(lag, rel=1e-3)
    # the read doubt's lag term (velocity along y: across is x) is that ratio, T/2 above the lag
    cfg = AvoidanceConfig(read_sigmas=0.0)
    dv = 0.5
    rate = dv / W * (1 + cfg.turn_net_ratio + cfg.turn_spread_ratio)
    got = read_doubt(cfg, s, np.array([[0.0, 0.25]]), np.array([dv]), W)[0]
    assert got / rate == pytest.approx(lag + T / 2, rel=1e-3)


def test_the_turn_error_cover_is_the_models_closed_form_without_scatter():
    cover = turn_error_cover(runs=1, disturbance=False)
    p = P3AT
    chi_ref = p.effective_width_m / p.track_width_m
    # slip: the widest turn at V = 0, the slowest differential of the grid (0.005 m/s); the
    # narrowest at the expansion's cap, which the fastest turns reach
    g = 1 - p.slip_speed_gain + p.slip_turn_gain * (0.005 / p.slip_ref_differential_mps - 1)
    hi = W / (p.track_width_m * (1 + (chi_ref - 1) * g))
    lo = W / (p.track_width_m * p.slip_max_expansion)
    assert cover["slip"]["centre"] == pytest.approx(abs((hi + lo) / 2 - 1), rel=1e-9)
    assert cover["slip"]["spread"] == pytest.approx((hi - lo) / 2, rel=1e-9)
    # icr: one width at every command, the ICRs'; plain: the design width itself
    assert cover["icr"]["centre"] == pytest.approx(abs(W / p.icr_width_m - 1), rel=1e-9)
    assert cover["icr"]["spread"] == pytest.approx(0.0, abs=1e-9)
    assert cover["plain"]["centre"] == pytest.approx(0.0, abs=1e-9)
    # the defaults cover each model's 99.9th percentile over runs with their scatter
    cfg = AvoidanceConfig()
    for m in cover.values():
        assert m["centre"] <= cfg.turn_net_ratio + 1e-12 and m["spread"] <= cfg.turn_spread_ratio + 1e-12


@pytest.mark.parametrize("model", MODELS)
def test_the_turn_doubt_covers_a_simulated_vehicles_true_turn_error_back_and_forth(model):
    # 300 runs of each model with its disturbances, 5 s of slow commands turning back and forth at
    # random rates (a pause now and then): the true turn against the counted ΔV / W dt
    rng = np.random.default_rng(7)
    n, steps, dt = 300, 100, 0.05
    veh = SkidSteer(model=model)
    s = veh.initial_state(np.zeros((n, 3)), rng)
    cfg = AvoidanceConfig()
    net, turned, carried, true = np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n)
    sign = rng.choice([-1.0, 1.0], n)
    for k in range(steps):
        sign = np.where(rng.random(n) < 0.1, -sign, sign)
        v = rng.uniform(0.0, 0.05, n)
        dv = sign * rng.uniform(0.0, 1.0, n) * 2 * (P3AT.max_wheel_speed_mps - v)
        cmd = np.where((rng.random(n) < 0.1)[:, None], 0.0, np.stack([v, dv], axis=1))
        before = s[:, 2].copy()
        s = veh.step(s, cmd, dt, rng)
        true += (s[:, 2] - before + np.pi) % (2 * np.pi) - np.pi
        step = cmd[:, 1] / W * dt
        net, turned = net + step, turned + np.abs(step)
        carried += np.where(cmd.any(axis=1), dt, 0.0)
    err = np.abs(true - net)
    doubt = turn_doubt(cfg, net, turned, carried)
    assert (err <= doubt).all()
    assert turned.mean() > 4.0 and np.abs(net).mean() < 0.5 * turned.mean()  # back and forth, much turned
    # below the assumed 0.5 · Σ|turn| it replaces, and not vacuous where the model errs
    assert (doubt < cfg.turn_error_ratio * turned).all()
    if model != "plain":
        assert (err / doubt).max() > 0.1


def test_the_unsure_bound_is_twice_the_assumed_read_error_without_the_tracks_read_unless_set():
    assert AvoidanceConfig(heading_doubt="assumed").unsure_above_rad == pytest.approx(0.4)
    # the derived doubt read from the velocity alone (with the track's read: 0, tests/avoidance/test_chord.py)
    assert AvoidanceConfig(heading_doubt="derived", chord_read=False).unsure_above_rad == pytest.approx(0.4)
    assert AvoidanceConfig(unsure_rad=1.0).unsure_above_rad == 1.0
