import numpy as np
import pytest

from roverbed.vehicles import (SkidSteer, fit_circle, identify_width, simulate_circle_test, summarize_circle_test,
                               thesis_width)


def circle_track(cx, cy, r, w, t, phase=0.3, noise=0.0, rng=None):
    ang = phase + w * t
    x, y = cx + r * np.cos(ang), cy + r * np.sin(ang)
    if noise:
        x, y = x + noise * rng.standard_normal(t.shape), y + noise * rng.standard_normal(t.shape)
    return x, y


def test_fit_recovers_circle_from_noisy_track():
    rng = np.random.default_rng(5)
    t = np.arange(0, 40, 0.05)
    x, y = circle_track(2.0, -1.0, 1.5, 0.17, t, noise=0.5e-3, rng=rng)
    f = fit_circle(t, x, y)
    # N = 800 samples with 0.5 mm noise: radius and centre error ~ 0.5 mm / sqrt(N/2) ≈ 25 µm
    assert f.radius[0] == pytest.approx(1.5, abs=2e-4)
    np.testing.assert_allclose(f.center[0], [2.0, -1.0], atol=2e-4)
    assert f.turn_rate[0] == pytest.approx(0.17, rel=1e-4)
    assert f.period[0] == pytest.approx(2 * np.pi / 0.17, rel=1e-4)
    assert f.speed[0] == pytest.approx(1.5 * 0.17, rel=2e-4)
    assert f.rms_residual[0] == pytest.approx(0.5e-3 * np.sqrt(1), rel=0.15)


def test_fit_on_partial_clockwise_arc_with_irregular_stamps():
    rng = np.random.default_rng(6)
    t = np.sort(rng.uniform(0, 10, 300))
    x, y = circle_track(-3.0, 4.0, 2.0, -0.15, t)      # 1.5 rad of arc, clockwise
    f = fit_circle(t, x, y)
    assert f.turn_rate[0] == pytest.approx(-0.15, rel=1e-9)
    assert f.radius[0] == pytest.approx(2.0, rel=1e-9)


def test_fit_batches_tracks():
    t = np.tile(np.arange(0, 30, 0.1), (3, 1))
    radii = np.array([[0.5], [1.0], [3.0]])
    x, y = 1 + radii * np.cos(0.4 * t), radii * np.sin(0.4 * t)
    f = fit_circle(t, x, y)
    np.testing.assert_allclose(f.radius, radii[:, 0], rtol=1e-9)


def test_fit_rejects_bad_tracks():
    with pytest.raises(ValueError, match="same shape"):
        fit_circle(np.arange(10.0), np.zeros(10), np.zeros(9))
    with pytest.raises(ValueError, match="increasing"):
        fit_circle(np.zeros(10), np.arange(10.0), np.arange(10.0))


def test_identify_width_least_squares_through_origin():
    dv = np.array([0.04, 0.06, 0.08, 0.1])
    f = identify_width(dv, dv / 0.55)
    assert f.width_m == pytest.approx(0.55)
    assert f.residual_std_radps == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("width", [0.4, 150 / 257])
def test_circle_test_recovers_the_width_of_a_plain_vehicle(width):
    car = SkidSteer(slip=False, width_m=width)           # speed-loop errors on, no slip
    test = simulate_circle_test(car, [0.2, 0.259], [0.06, 0.1], runs=3, duration=70.0,
                                rng=np.random.default_rng(8))
    f = fit_circle(np.broadcast_to(test.t, test.x.shape), test.x, test.y)
    w = identify_width(test.differential, f.turn_rate)
    # wheel errors of 1 mm/s std, correlation 0.5 s, averaged over 70 s: ~0.2 % on ΔV of 60 mm/s
    assert w.width_m == pytest.approx(width, rel=0.01)
    np.testing.assert_allclose(f.speed, test.speed_cmd, rtol=0.02)


def test_circle_test_with_slip_identifies_the_width_it_turned_with():
    car = SkidSteer()
    test = simulate_circle_test(car, [0.2, 0.259, 0.3], [0.04, 0.08, 0.12], runs=3, duration=80.0,
                                rng=np.random.default_rng(9))
    f = fit_circle(np.broadcast_to(test.t, test.x.shape), test.x, test.y)
    # per run, ΔV/ω is the width the run turned with, scaled by the run's wheel-speed scale
    w = identify_width(test.differential, f.turn_rate)
    mean_true = 1.0 / np.mean(1.0 / test.true_width_m)
    assert w.width_m == pytest.approx(mean_true, rel=0.05)
    assert 0.4 < w.width_m < 0.8
    s = summarize_circle_test(test, f)
    assert s["radius"].shape == (9,)


def test_thesis_rule_picks_the_speed_closest_to_the_command():
    v = np.full(6, 0.259)
    dv = np.repeat([0.04, 0.06, 0.08], 2)
    vo = np.array([0.24, 0.25, 0.27, 0.272, 0.30, 0.28])
    w = np.array([0.07, 0.07, 0.10, 0.10, 0.14, 0.14])
    d, vobs, omega, width = thesis_width(v, dv, vo, w, 0.259)
    assert (d, omega) == (0.06, pytest.approx(0.10))
    assert vobs == pytest.approx(0.271)
    assert width == pytest.approx(0.6)


def _friction_balance(v_right, v_left, track, wheelbase, k):
    """Body twist (v_x, v_y, ω) at which the four tyres' Coulomb friction forces and moments balance
    (quasi-static, equal loads, μ_lat/μ_long = k), solved numerically."""
    from scipy.optimize import fsolve

    wheels = [(sx * wheelbase / 2, sy * track / 2, v_left if sy > 0 else v_right) for sx in (1, -1) for sy in (1, -1)]

    def residual(q):
        vx, vy, w = q
        f = np.zeros(3)
        for x, y, rim in wheels:
            sx, sy = vx - w * y - rim, vy + w * x
            n = np.hypot(sx, sy) + 1e-15
            fx, fy = -sx / n, -k * sy / n
            f += [fx, fy, x * fy - y * fx]
        return f

    guess = [(v_right + v_left) / 2, 0.0, (v_right - v_left) / (1.5 * track)]
    return fsolve(residual, guess, xtol=1e-13)


@pytest.mark.parametrize("v,dv,k", [(0.25, 0.06, 1.0), (0.4, 0.3, 1.0), (0.1, 0.2, 0.6), (0.3, -0.1, 1.4)])
def test_icr_width_is_the_one_a_lateral_friction_balance_turns_with(v, dv, k):
    import dataclasses

    from roverbed.vehicles import P3AT

    p = dataclasses.replace(P3AT, lateral_friction_ratio=k)
    vx, vy, w = _friction_balance(v + dv / 2, v - dv / 2, p.track_width_m, p.wheelbase_m, k)
    assert vx == pytest.approx(v, abs=1e-9) and vy == pytest.approx(0.0, abs=1e-9)
    assert dv / w == pytest.approx(p.icr_width_m, rel=1e-7)
    car = SkidSteer(p, model="icr", disturbance=False)
    assert car.motion(car.initial_state([[0, 0, 0]]), [[v, dv]])[1][0] == pytest.approx(w, rel=1e-7)


def test_circle_tests_of_the_icr_model_identify_its_closed_form_width():
    from roverbed.vehicles import P3AT

    car = SkidSteer(model="icr")          # with its per-run scatter (5 %) and speed-loop errors
    test = simulate_circle_test(car, [0.2, 0.259, 0.3], [0.04, 0.06, 0.08], runs=4, rng=np.random.default_rng(2))
    fit = fit_circle(np.broadcast_to(test.t, test.x.shape), test.x, test.y)
    width = identify_width(test.differential, fit.turn_rate).width_m
    # 36 runs, each its own width scatter of 5 %: the fit's mean within 3 σ/√36 = 2.5 %
    assert width == pytest.approx(P3AT.icr_width_m, rel=0.025)
    assert P3AT.icr_width_m == pytest.approx(150 / 257, rel=0.01)   # the thesis's identified width, within 1 %
