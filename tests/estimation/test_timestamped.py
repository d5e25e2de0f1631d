import numpy as np
import pytest

from roverbed.estimation import (SampleStatus, gate_threshold, innovation_health, predict, steady_state_gains,
                                 thesis_equivalent_accel_psd, thesis_loop_new, thesis_loop_tick, track_new,
                                 update)
from roverbed.sim.scheduling import THESIS_SCHEDULE, loop_tick_times

Q = 0.05
SIG = 0.5e-3


def _reference(times, zs, rs, q, v0=1.0):
    """A plain Kalman filter on one rover's samples in the order given (textbook form)."""
    H = np.hstack([np.eye(2), np.zeros((2, 2))])
    x = P = t = None
    for ti, z, r in zip(times, zs, rs):
        if t is None:
            x = np.array([z[0], z[1], 0.0, 0.0])
            P = np.zeros((4, 4))
            P[:2, :2] = r
            P[2, 2] = P[3, 3] = v0
            t = ti
            continue
        dt = ti - t
        F = np.eye(4)
        F[0, 2] = F[1, 3] = dt
        q1 = q * np.array([[dt ** 3 / 3, dt ** 2 / 2], [dt ** 2 / 2, dt]])
        Qm = np.zeros((4, 4))
        Qm[np.ix_([0, 2], [0, 2])] = q1
        Qm[np.ix_([1, 3], [1, 3])] = q1
        x = F @ x
        P = F @ P @ F.T + Qm
        S = H @ P @ H.T + r
        K = P @ H.T @ np.linalg.inv(S)
        x = x + K @ (z - H @ x)
        P = (np.eye(4) - K @ H) @ P
        t = ti
    return t, x, P


def _irregular_samples(rng, r, n):
    dt = rng.uniform(0.01, 0.3, size=(r, n))
    t = np.cumsum(dt, axis=1)
    truth = np.stack([0.3 * t + 0.1 * np.sin(t), -0.2 * t], axis=-1)
    a = rng.normal(size=(r, n, 2, 2)) * SIG
    cov = a @ np.swapaxes(a, -1, -2) + np.eye(2) * (0.2 * SIG) ** 2     # correlated x-y noise
    noise = np.einsum("rnij,rnj->rni", np.linalg.cholesky(cov), rng.normal(size=(r, n, 2)))
    return t, truth + noise, cov


@pytest.mark.parametrize("k_per_call", [1, 7])
def test_matches_plain_reference(k_per_call):
    rng = np.random.default_rng(5)
    r, n = 3, 70
    t, z, cov = _irregular_samples(rng, r, n)
    s = track_new(r)
    for j in range(0, n, k_per_call):
        s, rep = update(s, t[:, j:j + k_per_call], z[:, j:j + k_per_call], cov[:, j:j + k_per_call], Q, gate=1e12)
        assert np.isin(rep.status, [SampleStatus.ACCEPTED, SampleStatus.INITIALISED]).all()
    for i in range(r):
        tr, xr, Pr = _reference(t[i], z[i], cov[i], Q)
        assert s.t[i] == tr
        np.testing.assert_allclose(s.x[i], xr, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(s.P[i], Pr, rtol=1e-6, atol=1e-16)


def test_out_of_order_within_a_call_is_sorted():
    rng = np.random.default_rng(6)
    t, z, cov = _irregular_samples(rng, 2, 12)
    perm = rng.permutation(12)
    s1, _ = update(track_new(2), t, z, cov, Q)
    s2, rep = update(track_new(2), t[:, perm], z[:, perm], cov[:, perm], Q)
    np.testing.assert_allclose(s2.x, s1.x, rtol=1e-12)
    assert (rep.status[:, np.argsort(perm)] == np.array([SampleStatus.INITIALISED] + [SampleStatus.ACCEPTED] * 11)).all()


def test_duplicates_and_old_samples_are_stale():
    rng = np.random.default_rng(7)
    t, z, cov = _irregular_samples(rng, 1, 10)
    s, _ = update(track_new(1), t[:, :8], z[:, :8], cov[:, :8], Q)
    # the same sample again, an older one, and one duplicated within a call
    s2, rep = update(s, t[:, [7, 3, 8, 8]], z[:, [7, 3, 8, 8]], cov[:, [7, 3, 8, 8]], Q)
    assert rep.status.tolist() == [[SampleStatus.STALE, SampleStatus.STALE, SampleStatus.ACCEPTED, SampleStatus.STALE]]
    s3, _ = update(s, t[:, 8:9], z[:, 8:9], cov[:, 8:9], Q)
    np.testing.assert_allclose(s2.x, s3.x, rtol=0, atol=0)
    np.testing.assert_allclose(s2.P, s3.P, rtol=0, atol=0)


def test_padding_is_empty_and_input_state_unchanged():
    s, _ = update(track_new(2), np.array([[0.0], [0.0]]), np.zeros((2, 1, 3)), np.broadcast_to(np.eye(3) * SIG ** 2, (2, 1, 3, 3)), Q)
    before = s.x.copy()
    s2, rep = update(s, np.array([[1.0, np.nan], [1.0, 2.0]]), np.ones((2, 2, 2)),
                     np.broadcast_to(np.eye(2) * SIG ** 2, (2, 2, 2, 2)), Q, valid=np.array([[True, True], [False, True]]))
    assert rep.status[0, 1] == SampleStatus.EMPTY and rep.status[1, 0] == SampleStatus.EMPTY
    np.testing.assert_array_equal(s.x, before)
    assert s2.t.tolist() == [1.0, 2.0]


def test_gap_leaves_velocity_right_on_a_straight_line():
    """Noise-free constant velocity with a 3 s hole: a time-stamped filter has nothing to spike on."""
    t = np.concatenate([np.arange(0, 10, 0.05), np.arange(13, 20, 0.05)])[None]
    z = np.stack([0.25 * t, -0.1 * t], axis=-1)
    cov = np.broadcast_to(np.eye(2) * SIG ** 2, t.shape + (2, 2))
    s = track_new(1)
    vs = []
    for j in range(t.shape[1]):
        s, _ = update(s, t[:, j:j + 1], z[:, j:j + 1], cov[:, j:j + 1], Q)
        vs.append(s.x[0, 2:].copy())
    vs = np.array(vs)[100:]
    np.testing.assert_allclose(vs, np.broadcast_to([0.25, -0.1], vs.shape), atol=1e-6)


def test_outlier_gate_and_reset():
    t = np.arange(0, 10, 0.05)[None]
    z = np.stack([0.25 * t, 0 * t], axis=-1)
    z_bad = z.copy()
    z_bad[0, 100] += 0.05          # 5 cm multipath jump, 100 σ
    cov = np.broadcast_to(np.eye(2) * SIG ** 2, t.shape + (2, 2))
    s_good, _ = update(track_new(1), np.delete(t, 100, axis=1), np.delete(z, 100, axis=1), np.delete(cov, 100, axis=1), Q)
    s_bad, rep = update(track_new(1), t, z_bad, cov, Q)
    assert rep.status[0, 100] == SampleStatus.OUTLIER and rep.nis[0, 100] > gate_threshold()
    assert (rep.status[0, 1:100] == SampleStatus.ACCEPTED).all()
    np.testing.assert_allclose(s_bad.x, s_good.x, rtol=1e-12)
    # the rover really jumped (e.g. picked up and put down): after reset_after outliers, a new track
    z_jump = z.copy()
    z_jump[0, 100:] += 1.0
    s_j, rep = update(track_new(1), t, z_jump, cov, Q, reset_after=3)
    assert rep.status[0, 100:102].tolist() == [SampleStatus.OUTLIER] * 2
    assert rep.status[0, 102] == SampleStatus.RESET
    assert s_j.x[0, 0] == pytest.approx(z_jump[0, -1, 0], abs=1e-3)


def _simulate_cwna(rng, r, n, dt, q):
    """Truth from the filter's own model: white acceleration integrated exactly over each step."""
    x = np.zeros((r, 4))
    out = []
    q1 = q * np.array([[dt ** 3 / 3, dt ** 2 / 2], [dt ** 2 / 2, dt]])
    c = np.linalg.cholesky(q1)
    for _ in range(n):
        w = np.einsum("ij,raj->rai", c, rng.normal(size=(r, 2, 2)))     # (R, axis, [p, v])
        x = x + np.concatenate([dt * x[:, 2:], np.zeros((r, 2))], axis=1)
        x[:, :2] += w[:, :, 0]
        x[:, 2:] += w[:, :, 1]
        out.append(x[:, :2].copy())
    return np.stack(out, axis=1)


def test_nis_is_a_health_signal():
    rng = np.random.default_rng(8)
    r, n, dt = 4, 600, 0.05
    truth = _simulate_cwna(rng, r, n, dt, Q)
    t = np.broadcast_to(np.arange(n) * dt, (r, n))
    cov = np.broadcast_to(np.eye(2) * SIG ** 2, (r, n, 2, 2))
    z_ok = truth + rng.normal(size=truth.shape) * SIG
    z_noisy = truth + rng.normal(size=truth.shape) * 2 * SIG     # sensor worse than it claims
    for z, expect in ((z_ok, True), (z_noisy, False)):
        _, rep = update(track_new(r), t, z, cov, Q, gate=1e12)
        h = innovation_health(rep.nis[:, 50:], rep.used[:, 50:], confidence=0.999)
        assert h.consistent.tolist() == [expect] * r, h.mean_nis
        assert h.too_high.tolist() == [not expect] * r


def test_predict_does_not_change_the_state():
    rng = np.random.default_rng(9)
    t, z, cov = _irregular_samples(rng, 2, 20)
    s, _ = update(track_new(2), t, z, cov, Q)
    x0 = s.x.copy()
    x, P = predict(s, s.t + 0.5, Q)
    np.testing.assert_allclose(x[:, :2], s.x[:, :2] + 0.5 * s.x[:, 2:])
    assert (np.diagonal(P, axis1=1, axis2=2) > np.diagonal(s.P, axis1=1, axis2=2)).all()
    np.testing.assert_array_equal(s.x, x0)
    assert np.isnan(predict(track_new(1), 1.0, Q)[0]).all()


def test_no_spike_where_thesis_mode_spikes():
    """The same 20 Hz samples and the same scheduled loop: the thesis loop spikes, the time-stamped
    filter (every sample, own stamps) stays within a few σ of its own velocity uncertainty."""
    rng = np.random.default_rng(10)
    r, speed, rate = 4, 0.25, 20.0
    ticks = loop_tick_times(THESIS_SCHEDULE, rng, r, 300, t0=0.3)
    ts_all = np.arange(0, ticks.max() + 0.1, 1 / rate)
    zs = np.stack([speed * ts_all, 0 * ts_all], axis=-1)[None] + rng.normal(size=(r, len(ts_all), 2)) * SIG
    cov = np.broadcast_to(np.eye(2) * SIG ** 2, (r, len(ts_all), 2, 2))
    g = steady_state_gains()
    q = thesis_equivalent_accel_psd(SIG ** 2)
    th = thesis_loop_new(r)
    tr = track_new(r)
    last = np.full(r, -1)
    err_th, err_ts, sig_ts = [], [], []
    rows = np.arange(r)
    for j in range(ticks.shape[1]):
        k = np.floor(ticks[:, j] * rate + 1e-9).astype(int)
        th, tick = thesis_loop_tick(th, ticks[:, j], ts_all[k], zs[rows, k], g)
        kk = last[:, None] + 1 + np.arange(6)[None]
        valid = kk <= k[:, None]
        kk = np.minimum(kk, len(ts_all) - 1)
        tr, _ = update(tr, ts_all[kk], zs[rows[:, None], kk], cov[rows[:, None], kk], q, valid=valid)
        last = k
        x, P = predict(tr, ticks[:, j], q)
        if j >= 50:
            err_th.append(tick.x_hat[:, 2] - speed)
            err_ts.append(x[:, 2] - speed)
            sig_ts.append(np.sqrt(P[:, 2, 2]))
    err_th, err_ts, sig_ts = map(np.array, (err_th, err_ts, sig_ts))
    assert np.abs(err_ts).max() < 5 * sig_ts.max()
    assert np.abs(err_th).max() > 10 * np.abs(err_ts).max()


def test_bad_arguments():
    s = track_new(2)
    with pytest.raises(ValueError, match="`t`"):
        update(s, np.zeros(2), np.zeros((2, 2)), np.zeros((2, 2, 2)), Q)
    with pytest.raises(ValueError, match="accel_psd"):
        update(s, np.zeros((2, 1)), np.zeros((2, 1, 2)), np.zeros((2, 1, 2, 2)), -1.0)
    with pytest.raises(ValueError, match="covariance"):
        update(s, np.zeros((2, 1)), np.zeros((2, 1, 2)), np.zeros((2, 1, 3, 3)), Q)
    with pytest.raises(ValueError, match="n_rovers"):
        track_new(0)


def test_gate_threshold_closed_form():
    for p in (0.9, 0.99, 0.9999):
        assert gate_threshold(p, 2) == pytest.approx(-2 * np.log(1 - p), rel=1e-12)
    with pytest.raises(ValueError, match="probability"):
        gate_threshold(1.0)


def test_late_sample_is_used_at_its_own_stamp():
    """Delivered after the control loop already asked for a later time, but newer than the last used
    sample: it is used at its stamp, exactly as if it had arrived on time."""
    rng = np.random.default_rng(12)
    t, z, cov = _irregular_samples(rng, 1, 6)
    s, _ = update(track_new(1), t[:, :5], z[:, :5], cov[:, :5], Q)
    predict(s, t[0, 5] + 1.0, Q)                      # the loop ran on; the filter does not move
    s, rep = update(s, t[:, 5:], z[:, 5:], cov[:, 5:], Q)
    assert rep.status[0, 0] == SampleStatus.ACCEPTED
    tr, xr, _ = _reference(t[0], z[0], cov[0], Q)
    np.testing.assert_allclose(s.x[0], xr, rtol=1e-9, atol=1e-12)
