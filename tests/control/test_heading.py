import numpy as np
import pytest
from scipy.linalg import expm

from roverbed.control import (PDGains, closed_loop_poles, design_pd, design_pd_discrete, discrete_closed_loop_poles,
                              heading_command, initial_condition_response, root_locus, settling_time, step_response)

L58 = 150 / 257


def test_thesis_gains():
    g = design_pd([-1, -1], 0.6, 0.25)
    assert (g.kv, g.kp, g.alpha) == (pytest.approx(4.8), pytest.approx(2.4), pytest.approx(0.5))
    assert design_pd([-1, -1], L58, 0.25).kv == pytest.approx(2 * L58 / 0.25)     # ≈ 4.67
    assert design_pd([-1, -1], L58, 0.25).tau_s == pytest.approx(2.0)


@pytest.mark.parametrize("poles", [[-1, -1], [-0.5, -2.0], [-1 + 0.5j, -1 - 0.5j], [-3, -3]])
@pytest.mark.parametrize("width,speed", [(0.4, 0.25), (L58, 0.25), (0.6, 0.5)])
def test_gains_place_the_roots_of_the_characteristic_polynomial(poles, width, speed):
    g = design_pd(poles, width, speed)
    roots = np.roots([width, speed * g.kv, speed * g.kv * g.alpha])   # L s² + V K_v (s + α)
    np.testing.assert_allclose(np.sort_complex(roots), np.sort_complex(np.asarray(poles, complex)), atol=1e-6)
    np.testing.assert_allclose(np.sort_complex(closed_loop_poles(g, width, speed)), np.sort_complex(roots),
                               atol=1e-6)


def test_bad_poles_are_refused():
    with pytest.raises(ValueError, match="left half plane"):
        design_pd([1, -1], 0.5, 0.25)
    with pytest.raises(ValueError, match="conjugate"):
        design_pd([-1 + 1j, -1], 0.5, 0.25)
    with pytest.raises(ValueError, match="`width_m`"):
        design_pd([-1, -1], 0.0, 0.25)


def _zoh(width, speed, dt):
    """ZOH model of d'' = (V/L) u via the matrix exponential of the augmented system."""
    m = np.zeros((3, 3))
    m[0, 1] = 1.0
    m[1, 2] = speed / width
    e = expm(m * dt)
    return e[:2, :2], e[:2, 2]


@pytest.mark.parametrize("dt", [0.2, 0.05])
def test_discrete_design_places_z_poles(dt):
    g = design_pd_discrete([-1, -1], L58, 0.25, dt)
    phi, gam = _zoh(L58, 0.25, dt)
    z = np.linalg.eigvals(phi - np.outer(gam, [g.kv * g.alpha, g.kv]))
    np.testing.assert_allclose(z, [np.exp(-dt)] * 2, atol=1e-6)
    np.testing.assert_allclose(discrete_closed_loop_poles(g, L58, 0.25, dt), z, atol=1e-6)
    cont = design_pd([-1, -1], L58, 0.25)
    assert g.kv < cont.kv        # sampling costs phase: the sampled design asks less gain


def test_discrete_design_tends_to_continuous():
    g = design_pd_discrete([-1, -2], 0.5, 0.25, 1e-4)
    c = design_pd([-1, -2], 0.5, 0.25)
    assert g.kv == pytest.approx(c.kv, rel=1e-3) and g.alpha == pytest.approx(c.alpha, rel=1e-3)


def test_step_response_matches_double_pole_closed_form():
    g = design_pd([-1, -1], L58, 0.25)
    t = np.linspace(0, 12, 601)
    np.testing.assert_allclose(step_response(g, L58, 0.25, t), 1 - np.exp(-t) + t * np.exp(-t), atol=1e-9)
    np.testing.assert_allclose(initial_condition_response(g, L58, 0.25, t), (1 + t) * np.exp(-t), atol=1e-9)


def test_sampled_offset_response_matches_an_independent_zoh_simulation():
    g = design_pd([-1, -1], L58, 0.25)
    dt = 0.2
    phi, gam = _zoh(L58, 0.25, dt)
    x = np.array([1.0, 0.0])
    ref = []
    for _ in range(50):
        ref.append(x[0])
        x = phi @ x - gam * (g.kv * (g.alpha * x[0] + x[1]))
    t = np.arange(50) * dt
    np.testing.assert_allclose(initial_condition_response(g, L58, 0.25, t, dt=dt), ref, atol=1e-12)
    # the 5 Hz loop with continuous gains is visibly off the design; the discrete design is on it
    gd = design_pd_discrete([-1, -1], L58, 0.25, dt)
    exact = (1 + t) * np.exp(-t)
    # same z-poles exp(−dt) as the design, not the same zero: a few mm per metre of offset remain
    assert np.max(np.abs(initial_condition_response(gd, L58, 0.25, t, dt=dt) - exact)) < 0.005
    assert np.max(np.abs(np.array(ref) - exact)) > 0.02


def test_root_locus_rejoins_the_axis_at_minus_two_alpha():
    alpha, L, V = 0.5, 0.6, 0.25
    kv = np.array([0.5, 4 * alpha * L / V, 20.0])
    poles = root_locus(L, V, alpha, kv)
    for k, p in zip(kv, poles):
        np.testing.assert_allclose(np.sort_complex(p), np.sort_complex(np.roots([L, V * k, V * k * alpha])), atol=1e-6)
    np.testing.assert_allclose(poles[1], [-2 * alpha, -2 * alpha], atol=1e-6)
    # below the rejoin gain the branches lie on the circle |s + α| = α
    np.testing.assert_allclose(np.abs(poles[0] + alpha), alpha, atol=1e-9)


def test_settling_time_of_an_exponential():
    t = np.linspace(0, 10, 100001)
    assert settling_time(t, np.exp(-t), final=0.0, band=0.02) == pytest.approx(np.log(50), abs=1e-4)
    assert np.isnan(settling_time(t, np.exp(-t / 10), final=0.0, band=0.02))


def test_mismatch_slows_the_dominant_pole():
    # designed for 150/257 m, plant 0.4 m: s² + 2.92 s + 1.46, dominant pole ≈ −0.64 (4/σ ≈ 6.3 s)
    g = design_pd([-1, -1], L58, 0.25)
    p = closed_loop_poles(g, 0.4, 0.25)
    b1 = 0.25 * g.kv / 0.4
    expected = (-b1 + np.sqrt(b1 * b1 - 4 * b1 * 0.5)) / 2
    assert max(p.real) == pytest.approx(expected)
    assert 4 / -max(p.real) == pytest.approx(6.25, abs=0.1)


def test_heading_command_limits_and_wraps():
    v, dv, sat = heading_command([np.radians(179.0)], [np.radians(-179.0)], 0.25, 4.67, max_wheel_speed=0.7)
    assert dv[0] == pytest.approx(4.67 * 0.25 * np.radians(-2.0))    # the short way round: clockwise
    assert not sat[0]
    v, dv, sat = heading_command([3.0, -3.0], [0.0, 0.0], 0.6, 10.0, max_wheel_speed=0.7)
    np.testing.assert_allclose(np.abs(v + dv / 2).max(), 0.7)
    assert np.all(np.abs(v + dv / 2) <= 0.7 + 1e-12) and np.all(np.abs(v - dv / 2) <= 0.7 + 1e-12)
    assert sat.all() and dv[0] > 0 > dv[1]
    _, dv, sat = heading_command([1.0], [0.0], 0.25, 4.67, max_wheel_speed=0.7, max_differential=0.1)
    assert dv[0] == 0.1 and sat[0]


def test_pd_gains_properties():
    g = PDGains(kv=4.0, alpha=0.25)
    assert g.kp == 1.0 and g.tau_s == 4.0
