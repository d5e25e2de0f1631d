import numpy as np
import pytest

from roverbed.estimation import (fixed_step, prediction_step, steady_state_gains, thesis_loop_new,
                                 thesis_loop_tick)
from roverbed.sim.scheduling import THESIS_SCHEDULE, loop_tick_times

G = steady_state_gains(0.2, 1.0, 0.1)


def test_fixed_step_against_scalar_reference():
    rng = np.random.default_rng(3)
    r, n = 3, 50
    ys = rng.normal(size=(n, r, 2))
    take = rng.uniform(size=(n, r)) < 0.8
    x = np.zeros((r, 4))
    ref = np.zeros((r, 2, 2))   # rover, axis, (p, v): x̄
    lp, lv = G.lc
    for k in range(n):
        x_hat, x = fixed_step(x, ys[k], take[k], G)
        for i in range(r):
            for a in range(2):
                p, v = ref[i, a]
                e = ys[k, i, a] - p if take[k, i] else 0.0
                ph, vh = p + lp * e, v + lv * e
                assert x_hat[i, a] == pytest.approx(ph, abs=1e-12)
                assert x_hat[i, 2 + a] == pytest.approx(vh, abs=1e-12)
                ref[i, a] = (ph + 0.2 * vh, vh)
    np.testing.assert_allclose(x[:, :2], ref[:, :, 0], atol=1e-12)


def test_prediction_form_follows_the_same_trajectory():
    rng = np.random.default_rng(4)
    x1 = x2 = np.zeros((2, 4))
    for _ in range(30):
        y = rng.normal(size=(2, 2))
        _, x1 = fixed_step(x1, y, np.array([True, False]), G)
        x2 = prediction_step(x2, y, np.array([True, False]), G)
    np.testing.assert_allclose(x1, x2, atol=1e-12)


def test_loop_regulation_and_tolerance():
    s = thesis_loop_new(3)
    pos = np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]])
    s, tick = thesis_loop_tick(s, 0.0, 0.0, pos, G)
    assert tick.ran.all() and tick.took.all()
    np.testing.assert_allclose(tick.x_hat[:, :2], pos)
    # rover 0 too early (0.19 s), rover 1 on time (0.22 s), rover 2 too late (0.23 s > 0.2 + 0.025)
    t_now = np.array([0.19, 0.22, 0.23])
    s2, tick = thesis_loop_tick(s, t_now, t_now, pos + 0.05, G)
    assert tick.ran.tolist() == [False, True, True]
    assert tick.took.tolist() == [False, True, False]
    np.testing.assert_allclose(s2.x_pred[0], s.x_pred[0])
    np.testing.assert_allclose(tick.x_hat[2], s.x_pred[2])          # propagated only
    assert tick.x_hat[1, 2] == pytest.approx(G.lc[1] * 0.05)          # velocity moved by Lc_v e
    assert s2.t_last.tolist() == [0.0, 0.22, 0.23]


def _run_thesis_loop(rate_hz, seed, n_rovers=4, duration=120.0, speed=0.25):
    """Noise-free straight line; the loop reads the latest sample at its scheduled calls."""
    rng = np.random.default_rng(seed)
    n_ticks = int(duration / 0.2)
    ticks = loop_tick_times(THESIS_SCHEDULE, rng, n_rovers, n_ticks, t0=rng.uniform(0, 0.2, n_rovers))
    dt_s = 1.0 / rate_hz
    s = thesis_loop_new(n_rovers)
    took, ys, vel = [], [], []
    for j in range(n_ticks):
        k = np.floor(ticks[:, j] / dt_s + 1e-9)
        ts = k * dt_s
        y = np.column_stack([speed * ts, np.zeros(n_rovers)])
        s, tick = thesis_loop_tick(s, ticks[:, j], ts, y, G)
        took.append(tick.took)
        ys.append(y[:, 0])
        vel.append(tick.x_hat[:, 2])
    return np.array(took).T, np.array(ys).T, np.array(vel).T


@pytest.mark.parametrize("rate_hz", [5.0, 20.0])
def test_eq_2_13_spike_factor(rate_hz):
    """Differenced velocity (consecutive read samples / 0.2 s) peaks at 1 + Δt_iGPS/Δt_estim (eq. 2.13)."""
    took, y, _ = _run_thesis_loop(rate_hz, seed=11)
    both = took[:, 1:] & took[:, :-1]
    diff_v = (np.diff(y, axis=1) / 0.2)[both]
    factor = diff_v / 0.25
    expected = 1.0 + (1.0 / rate_hz) / 0.2
    assert factor.max() == pytest.approx(expected, rel=1e-9)
    assert factor.min() == pytest.approx(1.0, rel=1e-9)   # the regulation: never a negative spike


def test_filter_velocity_spikes_in_thesis_mode():
    _, _, v = _run_thesis_loop(5.0, seed=12)
    err = np.abs(v[:, 50:] - 0.25) / 0.25
    # a skipped 5 Hz sample is an innovation of one period's travel (0.05 m): Lc_v · 0.05 m/s at least
    assert err.max() > 0.9 * G.lc[1] * 0.05 / 0.25


def test_loop_waits_for_its_first_sample():
    s = thesis_loop_new(2)
    pos = np.array([[np.nan, np.nan], [1.0, 2.0]])
    s, tick = thesis_loop_tick(s, 0.0, np.array([np.nan, 0.0]), pos, G)
    assert tick.ran.tolist() == [False, True]
    assert np.isnan(s.t_last[0]) and np.isnan(tick.x_hat[0]).all()
    # a later call without a new sample (NaN) propagates only
    s, tick = thesis_loop_tick(s, 0.2, np.array([np.nan, np.nan]), np.full((2, 2), np.nan), G)
    assert tick.ran.tolist() == [False, True] and tick.took.tolist() == [False, False]
