import numpy as np
import pytest

from roverbed.vehicles import P3AT, P3ATParams, SkidSteer, Vehicle, integrate_arc, wrap_angle


def plain(width=0.5):
    return SkidSteer(slip=False, width_m=width, disturbance=False)


def test_is_a_vehicle():
    assert isinstance(SkidSteer(), Vehicle)
    assert SkidSteer().limits.max_wheel_speed_mps == 0.7


@pytest.mark.parametrize("theta0,v,dv", [(0.0, 0.25, 0.1), (1.0, 0.3, -0.2), (-2.5, 0.1, 0.05)])
def test_arc_matches_circle_closed_form(theta0, v, dv):
    width = 0.5
    car = plain(width)
    x0, y0 = 1.0, -2.0
    s = car.initial_state([[x0, y0, theta0]])
    w = dv / width
    radius = v / w                                          # signed: positive = centre on the left
    cx, cy = x0 - radius * np.sin(theta0), y0 + radius * np.cos(theta0)
    for k in range(1, 41):
        s = car.step(s, [[v, dv]], 0.25)
        th = theta0 + w * 0.25 * k
        assert s[0, 0] == pytest.approx(cx + radius * np.sin(th), abs=1e-12)
        assert s[0, 1] == pytest.approx(cy - radius * np.cos(th), abs=1e-12)
        assert wrap_angle(s[0, 2] - th) == pytest.approx(0.0, abs=1e-12)
        assert np.hypot(s[0, 0] - cx, s[0, 1] - cy) == pytest.approx(abs(radius), abs=1e-12)


def test_straight_line_is_the_zero_turn_limit():
    car = plain()
    s0 = car.initial_state([[0.5, 0.5, 0.3], [0.5, 0.5, 0.3]])
    s = car.step(s0, [[0.2, 0.0], [0.2, 1e-13]], 10.0)
    assert s[0, 0] == pytest.approx(0.5 + 2.0 * np.cos(0.3), abs=1e-15)
    assert s[0, 1] == pytest.approx(0.5 + 2.0 * np.sin(0.3), abs=1e-15)
    assert np.all(np.isfinite(s))
    np.testing.assert_allclose(s[1, :3], s[0, :3], atol=1e-12)


def test_one_long_step_equals_many_short_ones():
    car = plain()
    s0 = car.initial_state([[0.0, 0.0, 0.0], [1.0, 1.0, 2.0]])
    cmd = [[0.25, 0.12], [0.4, -0.3]]
    a = car.step(s0, cmd, 3.0)
    b = s0
    for _ in range(60):
        b = car.step(b, cmd, 0.05)
    np.testing.assert_allclose(a[:, :3], b[:, :3], atol=1e-12)


def test_batch_rows_are_independent():
    car = SkidSteer()
    rng = np.random.default_rng(4)
    poses = rng.uniform(-1, 1, (5, 3))
    cmds = np.column_stack([rng.uniform(0, 0.5, 5), rng.uniform(-0.2, 0.2, 5)])
    state = car.initial_state(poses, np.random.default_rng(1))
    batch = car.step(state, cmds, 0.05, np.random.default_rng(2))
    v, w = car.motion(state, cmds)
    for i in range(5):
        vi, wi = car.motion(state[i:i + 1], cmds[i:i + 1])
        assert vi[0] == pytest.approx(v[i]) and wi[0] == pytest.approx(w[i])
        np.testing.assert_allclose(batch[i, :3], integrate_arc(state[i:i + 1, :3], vi, wi, 0.05)[0], atol=1e-15)


def test_wheels_are_clamped_at_the_limit():
    car = plain(0.4)
    v, w = car.motion(car.initial_state([[0, 0, 0]]), [[0.7, 0.4]])   # right wheel asks 0.9 m/s
    assert v[0] == pytest.approx((0.7 + 0.5) / 2)
    assert w[0] == pytest.approx((0.7 - 0.5) / 0.4)


def test_speed_loop_errors_stay_within_3_mm_per_s():
    car = SkidSteer(slip=False)
    rng = np.random.default_rng(7)
    s = car.initial_state(np.zeros((200, 3)), rng)
    errs = []
    for _ in range(400):
        s = car.step(s, np.tile([0.25, 0.0], (200, 1)), 0.05, rng)
        errs.append(s[:, 3:5].copy())
    errs = np.array(errs)
    assert np.abs(errs).max() <= 0.003
    # stationary std 1 mm/s (clipping at 3 sigma removes little): 80 000 correlated samples
    assert np.std(errs) == pytest.approx(P3AT.wheel_speed_error_std_mps, rel=0.05)


def test_stopped_rover_stays_put():
    car = SkidSteer()
    rng = np.random.default_rng(3)
    s0 = car.initial_state([[1.0, 2.0, 0.5]], rng)
    s = car.step(s0, [[0.0, 0.0]], 10.0, rng)
    np.testing.assert_array_equal(s[:, :3], s0[:, :3])


def test_same_seed_same_bytes():
    car = SkidSteer()

    def run(seed):
        rng = np.random.default_rng(seed)
        s = car.initial_state(np.zeros((3, 3)), rng)
        for _ in range(50):
            s = car.step(s, np.tile([0.25, 0.05], (3, 1)), 0.05, rng)
        return s.tobytes()

    assert run(11) == run(11)
    assert run(11) != run(12)


def test_slip_width_anchored_at_thesis_point_and_grows_with_turn():
    car = SkidSteer()
    p = P3AT
    assert car.effective_width(p.slip_ref_speed_mps, p.slip_ref_differential_mps)[()] == pytest.approx(150 / 257)
    widths = car.effective_width(0.259, np.array([0.02, 0.06, 0.1, 0.3, 0.9]))
    assert np.all(np.diff(widths) >= 0)
    assert widths.max() <= p.track_width_m * p.slip_max_expansion + 1e-12
    assert widths.min() >= p.track_width_m
    assert car.effective_width(0.35, 0.06) > car.effective_width(0.15, 0.06)


def test_errors_name_the_argument():
    car = SkidSteer()
    with pytest.raises(ValueError, match="`pose`"):
        car.initial_state([[0.0, 0.0]], np.random.default_rng(0))
    with pytest.raises(TypeError, match="`rng`"):
        car.initial_state([[0.0, 0.0, 0.0]])
    with pytest.raises(ValueError, match="`command`"):
        plain().step(plain().initial_state([[0, 0, 0]]), [[0.1]], 0.1)
    with pytest.raises(ValueError, match="`dt`"):
        plain().step(plain().initial_state([[0, 0, 0]]), [[0.1, 0.0]], -1.0)
    with pytest.raises(ValueError, match="`track_width_m`"):
        P3ATParams(track_width_m=0.0)


@pytest.mark.parametrize("car", [SkidSteer(), SkidSteer(slip=False), SkidSteer(slip=False, disturbance=False)])
def test_compiled_step_matches_the_numpy_reference(car):
    rng = np.random.default_rng(21)
    b = 64
    state = car.initial_state(np.column_stack([rng.uniform(-5, 5, (b, 2)), rng.uniform(-4, 4, b)]),
                              np.random.default_rng(1))
    cmds = np.column_stack([rng.uniform(-0.8, 0.8, b), rng.uniform(-1.5, 1.5, b)])
    cmds[:4] = [[0.25, 0.0], [0.0, 0.0], [0.7, 0.0], [0.0, 0.3]]
    for dt in (0.05, 0.2, 3.0):
        a = car.step(state, cmds, dt, np.random.default_rng(5))
        r = car.step_reference(state, cmds, dt, np.random.default_rng(5))
        np.testing.assert_allclose(a, r, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("car", [SkidSteer(), SkidSteer(slip=False)])
def test_stopped_rover_keeps_its_pose_to_the_bit_in_move_and_step(car):
    s0 = car.initial_state([[1.0, 2.0, 0.0], [3.0, 1.0, 0.0]], np.random.default_rng(3))
    s0[:, 2] = [0.1, -0.3]                  # headings that a wrap to [-π, π) would round by an ulp
    assert np.all(wrap_angle(s0[:, 2]) != s0[:, 2]) and np.all(s0[:, 3:5] != 0)
    stop = np.zeros((2, 2))
    np.testing.assert_array_equal(car.move(s0, stop, np.array([0.7, 10.0]))[:, :3], s0[:, :3])
    np.testing.assert_array_equal(car.step(s0, stop, 10.0, np.random.default_rng(4))[:, :3], s0[:, :3])
    np.testing.assert_array_equal(car.step_reference(s0, stop, 10.0, np.random.default_rng(4))[:, :3], s0[:, :3])


def test_move_takes_one_time_step_per_rover_and_draws_nothing():
    car = SkidSteer()
    rng = np.random.default_rng(8)
    state = car.initial_state(rng.uniform(-2, 2, (4, 3)), np.random.default_rng(1))
    cmds = np.column_stack([rng.uniform(0.1, 0.5, 4), rng.uniform(-0.2, 0.2, 4)])
    dt = np.array([0.0, 0.05, 0.3, 2.0])
    moved = car.move(state, cmds, dt)
    v, w = car.motion(state, cmds)
    for i in range(4):
        np.testing.assert_array_equal(moved[i], car.move(state[i:i + 1], cmds[i:i + 1], dt[i])[0])
        # the chord of a circular arc of radius v/ω turned through ω·dt, along the mean heading
        chord = 2.0 * v[i] / w[i] * np.sin(0.5 * w[i] * dt[i])
        mid = state[i, 2] + 0.5 * w[i] * dt[i]
        np.testing.assert_allclose(moved[i, :2], state[i, :2] + chord * np.array([np.cos(mid), np.sin(mid)]),
                                   atol=1e-12)
    np.testing.assert_array_equal(moved[:, 3:], state[:, 3:])      # hidden state held
    np.testing.assert_array_equal(moved[0, :2], state[0, :2])      # no time, no motion
    with pytest.raises(ValueError, match="`dt`"):
        car.move(state, cmds, np.array([0.1, -0.1, 0.1, 0.1]))
    with pytest.raises(ValueError, match="`dt`"):
        car.move(state, cmds, np.array([0.1, 0.1]))


def test_evolve_holds_the_pose_and_steps_the_errors_as_step_does():
    car = SkidSteer()
    state = car.initial_state(np.zeros((6, 3)), np.random.default_rng(2))
    cmds = np.tile([0.25, 0.05], (6, 1))
    ev = car.evolve(state, cmds, 0.05, np.random.default_rng(9))
    np.testing.assert_array_equal(ev[:, :3], state[:, :3])
    # the compiled step is an independent implementation of the same Ornstein–Uhlenbeck update
    np.testing.assert_allclose(ev[:, 3:], car.step(state, cmds, 0.05, np.random.default_rng(9))[:, 3:], atol=1e-15)
    assert np.all(ev[:, 3:5] != state[:, 3:5])
    assert np.abs(ev[:, 3:5]).max() <= P3AT.wheel_speed_error_max_mps
