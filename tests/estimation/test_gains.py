import numpy as np
import pytest

from roverbed.estimation import (SteadyStateGains, fixed_step, frequency_response, prediction_step,
                                 steady_state_gains)


def _riccati_by_iteration(dt, q, r, n=5000):
    """The Riccati recursion of eq. 2.9–2.10 iterated in a plain loop until it stops changing."""
    a = np.array([[1.0, dt], [0.0, 1.0]])
    c = np.array([[1.0, 0.0]])
    qd = np.array([[0.0, 0.0], [0.0, q]])
    p_minus = np.eye(2) * 100.0
    for _ in range(n):
        k = p_minus @ c.T / (c @ p_minus @ c.T + r)
        p_plus = (np.eye(2) - k @ c) @ p_minus
        nxt = a @ p_plus @ a.T + qd
        if np.allclose(nxt, p_minus, rtol=1e-15, atol=0):
            break
        p_minus = nxt
    return p_minus, p_plus


@pytest.mark.parametrize("dt,q,r", [(0.2, 1.0, 0.1), (0.05, 1.0, 0.1), (0.2, 0.01, 1.0), (1.0, 3.0, 0.5)])
def test_gains_match_iterated_riccati(dt, q, r):
    g = steady_state_gains(dt, q, r)
    p_minus, p_plus = _riccati_by_iteration(dt, q, r)
    np.testing.assert_allclose(g.p_minus, p_minus, rtol=1e-9)
    np.testing.assert_allclose(g.p_plus, p_plus, rtol=1e-9, atol=1e-14)
    # eq. 2.11: P⁺ Cᵀ / R is the current-estimator gain; L = A Lc is the prediction gain
    np.testing.assert_allclose(g.lc, p_plus[:, 0] / r, rtol=1e-9)
    a = np.array([[1.0, dt], [0.0, 1.0]])
    np.testing.assert_allclose(g.l, a @ (p_minus[:, 0] / (p_minus[0, 0] + r)), rtol=1e-9)


def test_dare_residual_and_stability():
    g = steady_state_gains(0.2, 1.0, 0.1)
    a = np.array([[1.0, 0.2], [0.0, 1.0]])
    c = np.array([[1.0, 0.0]])
    p = g.p_minus
    res = a @ p @ a.T - a @ p @ c.T @ np.linalg.inv(c @ p @ c.T + 0.1) @ c @ p @ a.T + np.diag([0.0, 1.0]) - p
    assert np.abs(res).max() < 1e-12
    assert np.all(np.abs(np.linalg.eigvals(a - np.outer(g.l, c))) < 1)


def test_thesis_eq_2_12_differs_from_the_gain():
    g = steady_state_gains(0.2, 1.0, 0.1)
    # A⁻¹ Lc = [Lc_p − δ Lc_v, Lc_v]: not the current gain
    np.testing.assert_allclose(g.thesis_eq_2_12, [g.lc[0] - 0.2 * g.lc[1], g.lc[1]], rtol=1e-12)
    assert abs(g.thesis_eq_2_12[0] - g.lc[0]) > 0.3


def test_only_the_ratio_matters():
    a, b = steady_state_gains(0.2, 1.0, 0.1), steady_state_gains(0.2, 1e-6, 1e-7)
    np.testing.assert_allclose(a.lc, b.lc, rtol=1e-8)
    np.testing.assert_allclose(b.p_minus, a.p_minus * 1e-6, rtol=1e-8)


def test_frequency_response_limits():
    g = steady_state_gains()
    w = np.array([1e-3])
    for form in ("current", "prediction"):
        h = frequency_response(g, w, form=form)
        np.testing.assert_allclose(h[0, 0], 1.0, atol=1e-5)         # position passes at DC
        np.testing.assert_allclose(h[0, 1], 1j * w[0], rtol=1e-3)   # velocity differentiates


@pytest.mark.parametrize("form", ["current", "prediction"])
def test_frequency_response_against_simulated_sinusoid(form):
    """Drive the filter with a sampled sinusoid and fit amplitude and phase of its steady state."""
    g = steady_state_gains()
    w = 2.0
    n = np.arange(400)
    y = np.sin(w * n * g.period)
    x = np.zeros((1, 4))
    out = []
    for k in n:
        if form == "current":
            x_hat, x = fixed_step(x, np.array([[y[k], 0.0]]), np.array([True]), g)
            out.append(x_hat[0, [0, 2]])
        else:
            out.append(x[0, [0, 2]])
            x = prediction_step(x, np.array([[y[k], 0.0]]), np.array([True]), g)
    out = np.array(out)[200:]
    t = n[200:] * g.period
    basis = np.column_stack([np.sin(w * t), np.cos(w * t)])
    coef, *_ = np.linalg.lstsq(basis, out, rcond=None)
    measured = coef[0] + 1j * coef[1]     # response to sin: Im(H e^{jwt}) = |H| sin(wt + φ)
    np.testing.assert_allclose(measured, frequency_response(g, [w], form=form)[0], atol=1e-9)


def test_bad_arguments():
    with pytest.raises(ValueError, match="period"):
        steady_state_gains(0.0)
    with pytest.raises(TypeError, match="`q`"):
        steady_state_gains(0.2, "one")
    with pytest.raises(ValueError, match="form"):
        frequency_response(steady_state_gains(), [1.0], form="future")
    assert isinstance(steady_state_gains(), SteadyStateGains)


def test_covariance_in_state_layout_matches_the_scaled_problem():
    sigma2 = 2.5e-7
    g = steady_state_gains(0.2, 1.0, 0.1)
    c = g.covariance(sigma2)
    scaled = steady_state_gains(0.2, 1.0 * sigma2 / 0.1, sigma2).p_plus
    np.testing.assert_allclose(c[np.ix_([0, 2], [0, 2])], scaled, rtol=1e-8)
    np.testing.assert_allclose(c[np.ix_([1, 3], [1, 3])], scaled, rtol=1e-8)
    assert c[0, 1] == c[0, 3] == c[2, 3] == 0.0


def test_fixed_gain_filter_error_variance_matches_p_plus():
    """Monte Carlo of the model of eq. 2.1–2.2 through the fixed-gain filter: the estimation error's
    covariance is P⁺ (bounds: relative standard error of a variance, sqrt(2/n), times 4)."""
    rng = np.random.default_rng(7)
    g = steady_state_gains(0.2, 1.0, 0.1)
    r, n = 2000, 200
    truth = np.zeros((r, 2))            # (p, v) of axis x only; axis y is a copy of the same process
    x = np.zeros((r, 4))
    errs = []
    for k in range(n):
        y = truth[:, 0] + rng.normal(size=r) * np.sqrt(0.1)
        x_hat, x = fixed_step(x, np.column_stack([y, y]), np.ones(r, bool), g)
        if k >= 50:
            errs.append(x_hat[:, [0, 2]] - truth)
        truth = np.column_stack([truth[:, 0] + 0.2 * truth[:, 1], truth[:, 1] + rng.normal(size=r)])
    e = np.concatenate(errs)
    cov = np.cov(e.T)
    n_eff = len(errs) * r / 20          # successive errors are correlated; 20 steps is generous
    np.testing.assert_allclose(cov, g.p_plus, rtol=4 * np.sqrt(2 / n_eff), atol=0.02 * g.p_plus.max())
