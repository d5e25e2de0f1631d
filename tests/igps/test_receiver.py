import math

import numpy as np
import pytest

from roverbed.igps import FixStatus, default_room, solve_fixes, sweep_angles
from roverbed.igps.budget import TABLE_1_1, BudgetEntry, linear_variance, position_error
from roverbed.igps.receiver import ReceiverConfig, SimulatedReceivers
from roverbed.igps.room import shipped_room
from roverbed.units import ARCSEC

ROOM = default_room()
P = np.array([[6.0, 4.0, 0.4]])


def _rx(cfg=ReceiverConfig(), count=1, seed=0, room=ROOM):
    return SimulatedReceivers(room, cfg, count, np.random.default_rng(seed))


def _wrap(a):
    return np.angle(np.exp(1j * a))


def test_noiseless_receiver_gives_the_geometry():
    rx = _rx(ReceiverConfig(noise_scale=0.0))
    m = rx.measure(P)
    np.testing.assert_allclose(m.sweep, sweep_angles(ROOM, P), atol=1e-12)


def test_averaged_noise_shrinks_with_the_revolutions_averaged():
    only = (BudgetEntry("Rotation noise", "t", measurement_arcsec=5.0, kind="averaged"),)
    n = 4000
    for rate in (2.0, 5.0, 20.0):
        rx = _rx(ReceiverConfig(rate_hz=rate, budget=only), count=n, seed=1)
        pts = np.broadcast_to(P, (n, 3))
        err = _wrap(rx.measure(pts).sweep - sweep_angles(ROOM, pts))
        revs = np.floor(ROOM.spin_hz / rate)
        expected = 5.0 * ARCSEC / np.sqrt(revs)
        sd = err.std(axis=0)  # (M, 2)
        # standard error of a std estimate is sd/sqrt(2n) ~ 1.1 %; allow 5 %
        np.testing.assert_allclose(sd, np.broadcast_to(expected[:, None], sd.shape), rtol=0.05)
        # independent per fan
        c = np.corrcoef(err[:, 0, 0], err[:, 0, 1])[0, 1]
        assert abs(c) < 4 / math.sqrt(n)


def test_amplifier_is_azimuth_common_mode_and_depends_on_range():
    only = (BudgetEntry("Amplifier", "r", azimuth_arcsec=2.5, kind="sample"),)
    n = 4000
    near = np.broadcast_to(np.array([4.0, 3.0, 0.4]), (n, 3))  # 5 m from T1, 6.7 m from T2
    far = np.broadcast_to(np.array([16.0, 14.0, 0.4]), (n, 3))  # beyond 10 m from both
    for pts, sigma in ((near, 2.5), (far, 0.5)):
        rx = _rx(ReceiverConfig(budget=only), count=n, seed=2)
        err = _wrap(rx.measure(pts).sweep - sweep_angles(ROOM, pts))
        np.testing.assert_allclose(err[..., 0], err[..., 1], atol=1e-9)  # both fans turn together
        np.testing.assert_allclose(err[..., 0].std(axis=0), sigma * ARCSEC, rtol=0.05)


def test_static_errors_are_shared_by_all_samples():
    only = tuple(e for e in TABLE_1_1 if e.kind == "static")
    rx = _rx(ReceiverConfig(budget=only), count=1, seed=3)
    a = rx.measure(P).sweep
    b = rx.measure(P).sweep
    np.testing.assert_array_equal(a, b)
    assert np.abs(_wrap(a - sweep_angles(ROOM, P))).max() > 0.1 * ARCSEC
    off = _rx(ReceiverConfig(budget=only, static_errors=False), count=1, seed=3)
    np.testing.assert_allclose(off.measure(P).sweep, sweep_angles(ROOM, P), atol=1e-12)


def test_wall_blocks_one_transmitter():
    wall = (((2.0, -1.0), (2.0, 1.0)),)  # between T1 at the origin and a receiver at (6, 0.5)
    rx = _rx(ReceiverConfig(walls=wall))
    m = rx.measure(np.array([[6.0, 0.5, 0.4]]))
    assert np.isnan(m.sweep[0, 0]).all() and np.isfinite(m.sweep[0, 1]).all()
    f = solve_fixes(ROOM, m.sweep, angle_cov=m.angle_cov)
    assert f.status[0] == FixStatus.TOO_FEW and np.isnan(f.position).all()


def test_random_occlusion_rate():
    n, p = 20000, 0.1
    rx = _rx(ReceiverConfig(occlusion_probability=p), count=n, seed=4)
    m = rx.measure(np.broadcast_to(P, (n, 3)))
    frac = np.isnan(m.sweep[..., 0]).mean()
    assert abs(frac - p) < 4 * math.sqrt(p * (1 - p) / (2 * n))


def test_multipath_outliers_are_dropped_with_four_transmitters():
    room = shipped_room("four")
    n, rate = 4000, 0.05
    rx = _rx(ReceiverConfig(multipath_rate=rate, multipath_arcsec=3600.0), count=n, seed=5, room=room)
    pts = np.broadcast_to(np.array([5.0, 6.0, 0.4]), (n, 3))
    m = rx.measure(pts)
    assert abs(m.multipath.mean() - rate) < 4 * math.sqrt(rate * (1 - rate) / (4 * n))
    f = solve_fixes(room, m.sweep, angle_cov=m.angle_cov)
    one = m.multipath.sum(axis=1) == 1
    dropped = f.status == FixStatus.OUTLIER_DROPPED
    # a single gross outlier is found and it is the corrupted transmitter that goes
    assert dropped[one].mean() > 0.97
    sel = one & dropped
    np.testing.assert_array_equal(~f.used[sel], m.multipath[sel])
    err = np.linalg.norm(f.position[f.ok] - pts[f.ok], axis=1)
    assert err.max() < 5e-3


def test_same_seed_same_bytes_and_different_seed_differs():
    cfg = ReceiverConfig(rate_hz=10.0, multipath_rate=0.01, occlusion_probability=0.01)
    t = _rx(cfg, seed=7).sample_times(0, 5)
    path = np.broadcast_to(P, (1, t.size, 3))
    a = _rx(cfg, seed=7).track(t, path)
    b = _rx(cfg, seed=7).track(t, path)
    c = _rx(cfg, seed=8).track(t, path)
    assert a.sweep.tobytes() == b.sweep.tobytes() and a.position.tobytes() == b.position.tobytes()
    assert a.sweep.tobytes() != c.sweep.tobytes()


def test_sample_times_rate_and_phase():
    rx = _rx(ReceiverConfig(rate_hz=20.0, phase_s=0.01))
    t = rx.sample_times(0.0, 1.0)
    assert t.size == 20
    np.testing.assert_allclose(t, 0.01 + np.arange(20) / 20.0)
    np.testing.assert_allclose(rx.sample_times(0.5, 0.6), [0.51, 0.56])


@pytest.mark.parametrize("kw, match", [({"rate_hz": 0.5}, "rate_hz"), ({"rate_hz": 41.0}, "rate_hz"),
                                       ({"rate_hz": 10.0, "phase_s": 0.1}, "phase_s"),
                                       ({"occlusion_probability": 1.5}, "occlusion_probability"),
                                       ({"multipath_rate": -0.1}, "multipath_rate")])
def test_config_errors_name_the_argument(kw, match):
    with pytest.raises(ValueError, match=match):
        ReceiverConfig(**kw)


def test_tracked_fixes_agree_with_their_covariance_and_the_budget():
    """Moving receivers: errors against ground truth are within the reported covariance, which is the
    budget's total at each point."""
    n = 200
    rx = _rx(ReceiverConfig(rate_hz=10.0), count=n, seed=9)
    t = rx.sample_times(0, 2.0)
    rng = np.random.default_rng(10)
    start = np.column_stack([rng.uniform(1, 14, n), rng.uniform(1, 14, n), np.full(n, 0.4)])
    vel = np.column_stack([rng.uniform(-0.3, 0.3, (n, 2)), np.zeros(n)])
    path = start[:, None, :] + vel[:, None, :] * t[None, :, None]
    s = rx.track(t, path)
    assert s.ok.mean() > 0.95
    e = (s.position - path)[s.ok]
    C = s.covariance[s.ok]
    d2 = np.einsum("ki,kij,kj->k", e, np.linalg.inv(C), e)
    # static errors are drawn once, so samples are correlated; the mean stays near 3 (chi-square, 3 dof)
    # when the covariance is right; a wrong covariance by a factor 2 would give 1.5 or 6
    assert 1.8 < d2.mean() < 4.5
    # the budget adds the receiver's linear errors, which no angle shows, isotropically
    pe = position_error(ROOM, path[s.ok], 10.0).covariance
    lin = 3 * linear_variance(TABLE_1_1)
    np.testing.assert_allclose(np.trace(C, axis1=1, axis2=2) + lin, np.trace(pe, axis1=1, axis2=2), rtol=0.02)


def test_covariance_elevation_term_is_the_derivative_of_the_sweep_angles():
    # the receiver's covariance of each transmitter's two sweep angles: azimuth variance common
    # to both, elevation variance through ∂θ_j/∂e, measurement variance per fan; ∂θ_j/∂e here
    # by Richardson-extrapolated central differences of the geometry's sweep_from_azel
    from roverbed.igps.budget import AMPLIFIER_NEAR_RANGE_M
    from roverbed.igps.geometry import sweep_from_azel

    room = default_room()
    rng = np.random.default_rng(4)
    b = 400
    pts = np.column_stack([rng.uniform(0.5, 20.0, b), rng.uniform(0.5, 14.0, b), np.full(b, 0.4)])
    rx = SimulatedReceivers(room, ReceiverConfig(static_errors=False), b, np.random.default_rng(5))
    cov = rx.measure(pts).angle_cov
    local = np.einsum("bia,iac->bic", pts[:, None, :] - room.positions[None], room.matrices)
    az = np.arctan2(local[..., 1], local[..., 0])
    el = np.arctan2(local[..., 2], np.hypot(local[..., 0], local[..., 1]))

    def slope(h):
        d = sweep_from_azel(room, az, el + h) - sweep_from_azel(room, az, el - h)
        return ((d + np.pi) % (2 * np.pi) - np.pi) / (2 * h)

    je = (4 * slope(5e-5) - slope(1e-4)) / 3
    var = np.stack([rx._variance_table(("static", "sample", "averaged"))[k] for k in (0, 1)])   # (2, 3, M)
    near = np.linalg.norm(pts[:, None, :] - room.positions[None], axis=-1) <= AMPLIFIER_NEAR_RANGE_M
    v = np.where(near[..., None], var[0].T[None], var[1].T[None])                              # (B, M, 3)
    va, ve, vm = v[..., 0], v[..., 1], v[..., 2]
    expected = np.empty(cov.shape)
    expected[..., 0, 0] = va + je[..., 0] ** 2 * ve + vm
    expected[..., 1, 1] = va + je[..., 1] ** 2 * ve + vm
    expected[..., 0, 1] = expected[..., 1, 0] = va + je[..., 0] * je[..., 1] * ve
    seen = np.isfinite(cov).all(axis=(-2, -1)) & np.isfinite(expected).all(axis=(-2, -1))
    assert seen.mean() > 0.5
    np.testing.assert_allclose(cov[seen], expected[seen], rtol=1e-7)
