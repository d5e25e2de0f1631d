import math

import numpy as np
import pytest

from roverbed.igps import default_room, solve_fixes
from roverbed.igps.budget import (TABLE_1_1, BudgetEntry, position_error, revolutions_averaged, rss_totals,
                                  sweep_covariance)
from roverbed.igps.receiver import ReceiverConfig, SimulatedReceivers
from roverbed.igps.room import shipped_room


def test_table_totals_match_the_thesis():
    tot = rss_totals(TABLE_1_1)
    assert round(tot.azimuth_arcsec, 2) == 2.99
    assert round(tot.elevation_arcsec, 2) == 2.37
    assert round(tot.measurement_arcsec, 2) == 5.07
    # three 0.03 mm entries: RSS sqrt(3)·0.03; the thesis's 0.04 is the two receiver entries
    assert tot.linear_mm == pytest.approx(0.03 * math.sqrt(3))
    receiver = [e for e in TABLE_1_1 if e.source in ("Detector offset", "Detector symmetry")]
    assert round(rss_totals(receiver).linear_mm, 2) == 0.04


def test_revolutions_averaged_is_floor_of_spin_over_rate():
    np.testing.assert_array_equal(revolutions_averaged(np.array([40.0, 43.0]), 5.0), [8, 8])
    np.testing.assert_array_equal(revolutions_averaged(np.array([40.0, 43.0]), 2.0), [20, 21])
    np.testing.assert_array_equal(revolutions_averaged(np.array([40.0, 43.0]), 40.0), [1, 1])


def test_predicted_position_error_matches_monte_carlo_over_rooms_and_samples():
    """Linear propagation of the whole budget against simulation: new static errors each trial."""
    room = default_room()
    point = np.array([9.0, 6.0, 0.4])
    rate = 10.0
    pred = position_error(room, point, rate).covariance
    n = 3000
    errs = np.empty((n, 3))
    for k in range(n):
        rx = SimulatedReceivers(room, ReceiverConfig(rate_hz=rate), 1, np.random.default_rng(k))
        m = rx.measure(point[None])
        f = solve_fixes(room, m.sweep, angle_cov=m.angle_cov)
        assert f.ok[0]
        errs[k] = f.position[0] - point
    emp = np.cov(errs.T)
    # variances of n Gaussian samples: relative standard error sqrt(2/n) ≈ 2.6 %; allow 4 σ plus
    # second-order geometry
    for a in range(3):
        assert emp[a, a] == pytest.approx(pred[a, a], rel=0.12)


def test_four_transmitters_beat_two_and_budget_is_sub_millimetre():
    point = np.array([6.0, 5.0, 0.4])
    two = position_error(default_room(), point, 10.0).total_mm
    four = position_error(shipped_room("four"), point, 10.0).total_mm
    assert four < two
    assert 0.05 < four < 0.5
    assert 0.1 < two < 2.0


def test_sweep_covariance_structure_azimuth_is_common_mode():
    room = default_room()
    p = np.array([[5.0, 5.0, 0.4]])
    va = np.full((1, 2), 1e-10)
    z = np.zeros((1, 2))
    C = sweep_covariance(room, p, va, z, z)
    # an azimuth error turns both crossings together: all four entries equal va
    np.testing.assert_allclose(C, np.full((1, 2, 2, 2), 1e-10), rtol=1e-12)
    C = sweep_covariance(room, p, z, z, va)
    np.testing.assert_allclose(C[0, :, 0, 1], 0.0)
    np.testing.assert_allclose(C[0, :, 0, 0], 1e-10)
    # elevation: the fans move apart by d(theta_j)/de; for the default fans (slant +-30 deg)
    # theta_j = psi - off_j +- asin(tan30 tan e) so the two derivatives are opposite
    C = sweep_covariance(room, p, z, va, z)
    assert np.all(C[0, :, 0, 1] < 0)
    np.testing.assert_allclose(C[0, :, 0, 0], C[0, :, 1, 1], rtol=1e-6)


def test_elevation_derivative_against_closed_form():
    room = default_room()
    p = np.array([[7.0, 3.0, 0.4]])
    d = p[0] - room.positions[0]
    e = math.atan2(d[2], math.hypot(d[0], d[1]))
    t = math.tan(math.radians(30))
    dtheta_de = t / math.cos(e) ** 2 / math.sqrt(1 - (t * math.tan(e)) ** 2)
    z = np.zeros((1, 2))
    C = sweep_covariance(room, p, z, np.ones((1, 2)), z)
    assert math.sqrt(C[0, 0, 0, 0]) == pytest.approx(dtheta_de, rel=1e-6)


def test_budget_entry_kinds_are_known():
    assert {e.kind for e in TABLE_1_1} <= {"static", "sample", "averaged"}
    assert isinstance(TABLE_1_1[0], BudgetEntry)
