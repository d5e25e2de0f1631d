"""The large-fleet sensor model's map (roverbed.igps.fixmap) against the full model it stands for:
at points of the room the full receiver-and-solver's fixes scatter with the map's covariance, are
biased by the map's sensitivity times the room's static errors, report the map's covariance and
exist where the map says; the gaussian draws scatter and are biased as their map says.

Sampling tolerances: N fixes at one point; whitened by the map's factor L (L⁻¹ S L⁻ᵀ, S the
empirical covariance) a right map gives the identity up to sampling: diagonal entries with a
standard deviation √(2/N), off-diagonal ones 1/√N; the tests allow 5 of them. The mean error is
held to the map's bias within 5 standard errors plus 2 µm, the full fix's second-order bias (its
mean error with no static errors, measured at 1–2 µm)."""

import numpy as np
import pytest

from roverbed.igps import default_room
from roverbed.igps.fix import FixStatus, solve_fixes
from roverbed.igps.fixmap import GRID_SPACING_M, GaussianFixes, fix_map
from roverbed.igps.receiver import ReceiverConfig, SimulatedReceivers
from roverbed.igps.room import shipped_room

N = 20_000
CFG = ReceiverConfig(rate_hz=20.0)
POINTS = [(6.0, 1.0), (5.0, 5.0), (12.0, 8.0), (2.0, 12.0), (15.5, 15.5)]


def _rooms():
    return {"thesis": default_room(), "four": shipped_room("four")}


def _map(room, cfg=CFG):
    """The thesis room's map as the simulator uses it; the four-transmitter room's at 25 cm (its
    cell centres are what is tested: a coarser grid tests the same, faster)."""
    return fix_map(room, cfg, 0.4) if room.name == "thesis" else fix_map(room, cfg, 0.4, spacing_m=0.25)


def _centre(m, xy):
    iy, ix, inside = m.cell(np.array(xy))
    assert inside
    return m.centre(iy, ix)


def _full(room, p, cfg, seed=7, n=N):
    """n full-model fixes of n receivers standing at p (one receiver set: common static errors)."""
    rx = SimulatedReceivers(room, cfg, n, np.random.default_rng(seed))
    meas = rx.measure(np.repeat(p[None], n, axis=0))
    return rx, solve_fixes(room, meas.sweep, angle_cov=meas.angle_cov)


def _assert_whitened_identity(errors, cov):
    L = np.linalg.cholesky(cov)
    Li = np.linalg.inv(L)
    W = Li @ np.cov(errors.T) @ Li.T
    tol = 5 * np.where(np.eye(3, dtype=bool), np.sqrt(2 / len(errors)), np.sqrt(1 / len(errors)))
    assert np.all(np.abs(W - np.eye(3)) <= tol), W


@pytest.mark.parametrize("room_name", ["thesis", "four"])
def test_full_model_fix_scatter_has_the_maps_covariance(room_name):
    room = _rooms()[room_name]
    m = _map(room)
    for xy in POINTS:
        p = _centre(m, xy)
        _, f = _full(room, p, ReceiverConfig(rate_hz=20.0, static_errors=False))
        assert f.ok.all()
        _assert_whitened_identity(f.position - p, m.noise_covariance(np.array(xy)))


@pytest.mark.parametrize("room_name", ["thesis", "four"])
def test_full_model_fix_bias_is_the_maps_sensitivity_times_the_static_errors(room_name):
    room = _rooms()[room_name]
    m = _map(room)
    for xy in POINTS:
        p = _centre(m, xy)
        rx, f = _full(room, p, CFG)
        e = f.position - p - rx.static_linear          # each receiver's detector offset moves its fix by itself
        bias = m.bias(np.array(xy), rx.static_az, rx.static_el)
        se = np.sqrt(np.diag(m.noise_covariance(np.array(xy))) / N)
        assert np.linalg.norm(bias) > 20 * se.max()     # a bias the test can see
        assert np.all(np.abs(e.mean(axis=0) - bias) <= 5 * se + 2e-6), (xy, e.mean(axis=0), bias)


def test_reported_covariance_and_status_are_the_solvers():
    for room in _rooms().values():
        m = _map(room)
        for xy in POINTS:
            _, f = _full(room, _centre(m, xy), CFG, n=1)
            np.testing.assert_allclose(m.reported_covariance(np.array(xy)), f.covariance[0], rtol=2e-3,
                                       atol=1e-12)
            assert m.status(np.array(xy)) == f.status[0]
    assert fix_map(default_room(), CFG, 0.4).status(np.array([6.0, 1.0])) == FixStatus.UNCHECKED  # two transmitters


def test_the_map_has_a_fix_where_the_full_model_has_one():
    # every cell without a fix (below the transmitters) and 3000 others, one full-model fix at each centre
    room = default_room()
    m = fix_map(room, CFG, 0.4)
    code = m.table[..., 0]
    none = np.argwhere((code != 0) & (code != 6))
    assert len(none) > 100                               # the thesis room has cells without a fix
    rng = np.random.default_rng(3)
    some = np.stack([rng.integers(0, m.shape[0], 3000), rng.integers(0, m.shape[1], 3000)], axis=1)
    cells = np.concatenate([none, some])
    p = m.centre(cells[:, 0], cells[:, 1])
    rx = SimulatedReceivers(room, CFG, len(p), np.random.default_rng(5))
    meas = rx.measure(p)
    f = solve_fixes(room, meas.sweep, angle_cov=meas.angle_cov)
    mapped = np.isin(code[cells[:, 0], cells[:, 1]], (0, 6))
    differ = mapped != f.ok
    # the only difference allowed: the full model's gate refusing a consistent fix (probability 1e-4)
    assert differ.sum() <= 3 and np.all(f.status[differ] == FixStatus.INCONSISTENT)
    assert not mapped[:len(none)].any() and mapped[len(none):].mean() > 0.95
    # below transmitter 1: no fix in either
    assert m.status(np.array([0.0, 0.0])) == FixStatus.TOO_FEW


def test_gaussian_draws_scatter_and_are_biased_as_their_map_says():
    room = default_room()
    for xy in POINTS:
        rx = SimulatedReceivers(room, CFG, N, np.random.default_rng(11))
        g = GaussianFixes(room, rx, 0.4)
        p = _centre(g.map, xy)
        f = g.sample(np.repeat(p[None], N, axis=0), np.random.default_rng(12))
        assert f.ok.all() and np.all(f.status == FixStatus.UNCHECKED) and f.used.all()
        e = f.position - p - rx.static_linear
        cov = g.map.noise_covariance(np.array(xy))
        _assert_whitened_identity(e, cov)
        se = np.sqrt(np.diag(cov) / N)
        assert np.all(np.abs(e.mean(axis=0) - g.map.bias(np.array(xy), rx.static_az, rx.static_el)) <= 5 * se)
        np.testing.assert_array_equal(f.covariance, np.broadcast_to(g.map.reported_covariance(np.array(xy)),
                                                                    (N, 3, 3)))


def test_gaussian_fixes_none_off_the_floor_or_below_a_transmitter():
    room = default_room()
    rx = SimulatedReceivers(room, CFG, 4, np.random.default_rng(1))
    g = GaussianFixes(room, rx, 0.4)
    f = g.sample(np.array([[0.0, 0.0, 0.4], [17.5, 3.0, 0.4], [np.nan, 1.0, 0.4], [6.0, 1.0, 0.4]]),
                 np.random.default_rng(2))
    np.testing.assert_array_equal(f.ok, [False, False, False, True])
    assert np.isnan(f.position[:3]).all() and np.isfinite(f.position[3]).all()


def test_the_thesis_rooms_map_is_small_and_made_once():
    room = default_room()
    m = fix_map(room, CFG, 0.4)
    assert m.shape == (360, 360) and GRID_SPACING_M == 0.05
    assert m.nbytes <= 50e6
    assert fix_map(room, CFG, 0.4) is m


def test_gaussian_model_refuses_what_it_does_not_model():
    room = default_room()
    for cfg in (ReceiverConfig(multipath_rate=0.01), ReceiverConfig(occlusion_probability=0.01),
                ReceiverConfig(walls=(((1.0, 1.0), (2.0, 2.0)),))):
        with pytest.raises(ValueError, match="no multipath, occlusion or walls"):
            GaussianFixes(room, SimulatedReceivers(room, cfg, 1, np.random.default_rng(0)), 0.4)


def test_noiseless_receivers_map_to_exact_fixes_with_the_solvers_default_sigma():
    room = default_room()
    cfg = ReceiverConfig(noise_scale=0.0)
    rx = SimulatedReceivers(room, cfg, 2, np.random.default_rng(0))
    g = GaussianFixes(room, rx, 0.4, spacing_m=0.25)
    p = np.repeat(_centre(g.map, (5.0, 5.0))[None], 2, axis=0)
    f = g.sample(p, np.random.default_rng(1))
    np.testing.assert_array_equal(f.position, p)
    meas = rx.measure(p)
    full = solve_fixes(room, meas.sweep)                 # the solver's default sigma, as the stage runs it
    np.testing.assert_allclose(f.covariance, full.covariance, rtol=1e-6)
