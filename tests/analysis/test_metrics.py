"""Metrics against hand-built logs whose answers are known by construction."""

import math

import numpy as np
import pytest
from scipy.special import lambertw

from roverbed.analysis.metrics import extract_track, fleet_metrics, rover_metrics, run_metrics, settling_times
from roverbed.runlog import RunLogWriter, read_log

DT = 0.05


def _write(path, times, xs, ys, waypoints, starts, cmd_times, targets, dones):
    """A log of R rovers: truth (K, R), commands (K2, R), plans (R, W, 2). The fields the metrics
    do not read (heading, the wheel command, guidance) are NaN: the metrics must not need them."""
    r = xs.shape[1]
    ids = np.arange(1, r + 1)
    wp = np.asarray(waypoints, dtype=float)
    nan = np.full(r, np.nan)
    with RunLogWriter(path) as w:
        w.write("/rover/plan", 0.0, rover=ids, waypoints=wp, count=np.full(r, wp.shape[1]),
                start_x=np.asarray(starts)[:, 0], start_y=np.asarray(starts)[:, 1], start_heading=np.zeros(r),
                speed_mps=np.full(r, 0.25), acceptance_radius_m=np.full(r, 0.1))
        for k in range(times.shape[0]):
            w.write("/rover/truth", float(np.nanmin(times[k])), rover=ids, time=times[k], x=xs[k], y=ys[k],
                    heading=nan)
        for k in range(cmd_times.shape[0]):
            w.write("/rover/command", float(np.nanmin(cmd_times[k])), rover=ids, time=cmd_times[k],
                    target=targets[k], done=dones[k], v=nan, dv=nan, heading_desired=nan, cross_track=nan)
    return read_log(path)


def _single(path, d_of_t, t_end=40.0, t_arrive=36.0, length=9.0):
    t = np.arange(0.0, t_end + 1e-9, DT)
    x = np.minimum(0.25 * t, length)
    y = d_of_t(t)
    arrived = t >= t_arrive
    y = np.where(arrived, d_of_t(np.full_like(t, t_arrive)), y)
    return _write(path, t[:, None], x[:, None], y[:, None], [[(length, 0.0)]], [(0.0, 0.0)],
                  t[:, None], np.zeros((t.size, 1)), arrived[:, None].astype(float))


def test_critically_damped_transient_settling_and_peak(tmp_path):
    # d(t) = A t e^{-t}: peak A/e at t = 1, one-sided (no overshoot); |d| = band at t = −W₋₁(−band/A)
    a, band = 0.125, 0.01
    log = _single(tmp_path / "a.mcap", lambda t: a * t * np.exp(-t))
    m = rover_metrics(extract_track(log), band_m=band)
    t_settle = float(-lambertw(-band / a, -1).real)
    assert m["settling_time_s"][0] == pytest.approx(t_settle, abs=DT)
    assert m["crosstrack_max_m"][0] == pytest.approx(a / math.e, rel=1e-9)
    assert m["overshoot_m"][0] == 0.0
    assert m["arrival_time_s"][0] == pytest.approx(36.0)


def test_relative_settling_is_the_lambert_w_time_of_a_fraction_of_the_peak(tmp_path):
    # d(t) = A t e^{-t} peaks at A/e (t = 1); |d| = f·A/e at t = −W₋₁(−f/e), whatever A is
    a = 0.125
    log = _single(tmp_path / "a.mcap", lambda t: a * t * np.exp(-t))
    m = rover_metrics(extract_track(log))
    for f, key in ((0.02, "settling_time_2pct_s"), (0.05, "settling_time_5pct_s")):
        assert m[key][0] == pytest.approx(float(-lambertw(-f / math.e, -1).real), abs=DT)


def test_settling_times_of_a_sideways_step_at_each_band_and_fraction(tmp_path):
    # a sideways offset d₀ decaying as d₀ (1 + t) e^{-t}: peak d₀ at t = 0 (the initial offset);
    # |d| = b at 1 + t = −W₋₁(−b/(d₀ e)), for an absolute band b or a relative one b = f·d₀
    d0 = 0.2
    log = _single(tmp_path / "s.mcap", lambda t: d0 * (1 + t) * np.exp(-t))
    got = settling_times(extract_track(log), bands_m=(0.005, 0.01, 0.02), fractions=(0.02, 0.05))
    for key, b in (("0.5 cm", 0.005), ("1 cm", 0.01), ("2 cm", 0.02), ("2 %", 0.02 * d0), ("5 %", 0.05 * d0)):
        assert got[key][0] == pytest.approx(float(-1 - lambertw(-b / (d0 * math.e), -1).real), abs=DT)
    assert got["0.5 cm"][0] > got["1 cm"][0] > got["2 cm"][0]


def test_settling_times_refuse_a_fraction_outside_zero_one(tmp_path):
    log = _single(tmp_path / "r.mcap", lambda t: 0.1 * t * np.exp(-t))
    with pytest.raises(ValueError, match="fractions"):
        settling_times(extract_track(log), fractions=(1.5,))
    with pytest.raises(ValueError, match="bands_m"):
        settling_times(extract_track(log), bands_m=(0.0,))


def test_damped_oscillation_overshoot(tmp_path):
    # d = A e^{−σt} sin(ωt): the opposite-side peak is at t₁ + π/ω with tan(ω t₁) = ω/σ
    a, s, w = 0.1, 0.8, 2.0
    log = _single(tmp_path / "b.mcap", lambda t: a * np.exp(-s * t) * np.sin(w * t))
    m = rover_metrics(extract_track(log))
    t2 = math.atan(w / s) / w + math.pi / w
    expect = -a * math.exp(-s * t2) * math.sin(w * t2)
    assert expect > 0
    assert m["overshoot_m"][0] == pytest.approx(expect, rel=2e-3)


def test_two_legs_sign_rms_closure_speed_and_the_reach_of_the_goal(tmp_path):
    # an L-shaped plan, the rover 3 cm LEFT of each leg all along: d = +0.03 on both legs
    off = 0.03
    t1 = np.arange(0.0, 20.0, DT)
    t2 = np.arange(20.0, 40.0 + 1e-9, DT)
    x = np.concatenate([0.25 * t1, np.full(t2.size, 5.0 - off)])
    y = np.concatenate([np.full(t1.size, off), 0.25 * (t2 - 20.0)])
    t = np.concatenate([t1, t2])
    target = (t >= 20.0).astype(float)
    done = np.zeros_like(t)
    log = _write(tmp_path / "c.mcap", t[:, None], x[:, None], y[:, None], [[(5.0, 0.0), (5.0, 5.0)]],
                 [(0.0, 0.0)], t[:, None], target[:, None], done[:, None])
    tr = extract_track(log)
    np.testing.assert_allclose(tr.cross_track[:, 0], off, atol=1e-12)
    m = rover_metrics(tr)
    assert m["crosstrack_rms_m"][0] == pytest.approx(off)
    assert m["crosstrack_max_m"][0] == pytest.approx(off)
    assert m["settling_time_s"][0] != m["settling_time_s"][0]  # never inside a 1 cm band: NaN
    assert math.isnan(m["arrival_time_s"][0])
    assert m["closure_error_m"][0] == pytest.approx(math.hypot(off, 0.0), abs=1e-9)
    # reached: the first sample within 0.3 m of (5, 5), y = 0.25 (t − 20) ≥ 5 − √(0.3² − off²)
    t_reach = 20.0 + (5.0 - math.sqrt(0.3 ** 2 - off ** 2)) / 0.25
    assert m["reached_time_s"][0] == pytest.approx(t_reach, abs=DT + 1e-9)
    assert m["reached_time_s"][0] >= t_reach - 1e-9
    assert math.isnan(rover_metrics(tr, reach_m=0.01)["reached_time_s"][0])   # 3 cm off: never within 1 cm
    # distance: 5 m less the corner cut, then 5 m in 20 s, over 40 s
    dist = np.hypot(np.diff(x), np.diff(y)).sum()
    assert m["mean_speed_mps"][0] == pytest.approx(dist / 40.0)
    assert m["mean_speed_mps"][0] == pytest.approx(0.25, abs=2e-3)
    # right of the leg is negative
    log2 = _write(tmp_path / "d.mcap", t[:, None], x[:, None], -y[:, None], [[(5.0, 0.0), (5.0, -5.0)]],
                  [(0.0, 0.0)], t[:, None], target[:, None], done[:, None])
    np.testing.assert_allclose(extract_track(log2).cross_track[:, 0], -off, atol=1e-12)


def test_commands_with_gaps_pick_the_latest_leg(tmp_path):
    # rover 2 ticks only every 4th message (NaN between): its leg must still switch at its own time
    t = np.arange(0.0, 40.0, DT)
    k = t.size
    x = np.stack([np.minimum(0.25 * t, 5.0), np.minimum(0.25 * t, 5.0)], axis=1)
    y = np.stack([np.where(t < 20, 0.0, 0.25 * (t - 20)), np.where(t < 20, 0.0, 0.25 * (t - 20))], axis=1) + 0.0
    x[t >= 20] = 5.0
    ct = np.stack([t, np.where(np.arange(k) % 4 == 0, t + 0.01, np.nan)], axis=1)
    target = np.where(ct >= 20.0, 1.0, 0.0)
    target[np.isnan(ct)] = np.nan
    log = _write(tmp_path / "e.mcap", np.stack([t, t], 1), x, y, [[(5.0, 0.0), (5.0, 5.0)]] * 2,
                 [(0.0, 0.0)] * 2, ct, target, np.where(np.isnan(ct), np.nan, 0.0))
    tr = extract_track(log)
    np.testing.assert_allclose(tr.cross_track, 0.0, atol=1e-12)
    first_leg1 = t[np.argmax(tr.leg[:, 1] == 1)]
    assert 20.0 <= first_leg1 <= 20.0 + 4 * DT + 0.011


def test_fleet_miss_distance_and_arrival_spread(tmp_path):
    # rover 1 stops on its point at 20 s; rover 2 stops 0.1 m short of its point at 21.5 s, then
    # (after the meeting) creeps on by 0.05 m: the miss is 0.1 m, its closure at the end 0.05 m
    t = np.arange(0.0, 30.0, DT)
    goals = np.array([[6.0, 5.5], [6.3, 5.9]])
    stop = goals - [[0.0, 0.0], [0.1, 0.0]]
    arr = np.array([20.0, 21.5])
    x = np.stack([np.where(t < arr[i], stop[i, 0] - 0.25 * (arr[i] - t), stop[i, 0]) for i in range(2)], 1)
    x[t > 25.0, 1] += 0.05
    y = np.tile(goals[:, 1], (t.size, 1))
    done = (t[:, None] >= arr[None, :]).astype(float)
    log = _write(tmp_path / "f.mcap", np.stack([t, t], 1), x, y, goals[:, None, :], stop - [[5.0, 0.0], [5.375, 0.0]],
                 np.stack([t, t], 1), np.zeros((t.size, 2)), done)
    f = fleet_metrics(extract_track(log))
    assert f["miss_distance_m"] == pytest.approx(0.1)
    assert f["arrival_spread_s"] == pytest.approx(1.5, abs=1e-9)
    m = run_metrics(log)
    assert set(m["rovers"]) == {"1", "2"}
    assert m["rovers"]["1"]["closure_error_m"] == pytest.approx(0.0, abs=1e-12)
    assert m["rovers"]["2"]["closure_error_m"] == pytest.approx(0.05)


def test_a_rover_that_never_reported_gets_nan_and_the_other_its_figures(tmp_path):
    # rover 1 drives 2 m straight at 0.25 m/s; rover 2 (a dead rover of a live run) has no row at all
    t = np.arange(0.0, 8.0 + 1e-9, DT)
    xs = np.stack([0.25 * t, np.full_like(t, np.nan)], axis=1)
    ys = np.stack([np.zeros_like(t), np.full_like(t, np.nan)], axis=1)
    times = np.stack([t, np.full_like(t, np.nan)], axis=1)
    done = np.stack([(t >= 8.0).astype(float), np.full_like(t, np.nan)], axis=1)
    log = _write(tmp_path / "dead.mcap", times, xs, ys, [[(2.0, 0.0)], [(2.0, 3.0)]], [(0.0, 0.0), (0.0, 3.0)],
                 times, np.zeros_like(times), done)
    m = rover_metrics(extract_track(log))   # warnings are errors in this suite
    assert m["mean_speed_mps"][0] == pytest.approx(0.25, rel=1e-9)
    assert m["closure_error_m"][0] == pytest.approx(0.0, abs=1e-12)
    assert math.isnan(m["mean_speed_mps"][1]) and math.isnan(m["arrival_time_s"][1])


def test_a_live_runs_lead_before_the_start_does_not_lower_the_mean_speed(tmp_path):
    # a live rover reports for 3 s before the start (t < 0), standing, then drives 2 m at 0.25 m/s
    t = np.arange(-3.0, 8.0 + 1e-9, DT)[:, None]
    x = 0.25 * np.clip(t, 0.0, None)
    done = (t >= 8.0).astype(float)
    log = _write(tmp_path / "lead.mcap", t, x, np.zeros_like(t), [[(2.0, 0.0)]], [(0.0, 0.0)], t,
                 np.zeros_like(t), done)
    m = rover_metrics(extract_track(log))
    assert m["mean_speed_mps"][0] == pytest.approx(0.25, rel=1e-9)  # 2 m in 8 s, not in 11 s


def _airborne(path, z, set_point: float | None):
    """A two-rover log whose truth carries altitudes z (K, 2), and a /run naming the set point."""
    from roverbed.runlog.schema import RUN

    k = z.shape[0]
    t = np.arange(k) * DT
    ids = np.array([1, 2])
    nan = np.full(2, np.nan)
    text = "" if set_point is None else f"[controller]\nclass = \"x.py:Law\"\nparams = {{ altitude_m = {set_point} }}\n"
    with RunLogWriter(path) as w:
        w.write(RUN, 0.0, **{f.name: None for f in RUN.fields if not f.optional} | {"scenario": text, "seed": 1, "live": False})
        w.write("/rover/plan", 0.0, rover=ids, waypoints=np.array([[(5.0, 0.0)], [(5.0, 1.0)]]), count=np.ones(2, int),
                start_x=np.zeros(2), start_y=np.array([0.0, 1.0]), start_heading=np.zeros(2),
                speed_mps=np.full(2, 0.3), acceptance_radius_m=np.full(2, 0.2))
        for j in range(k):
            w.write("/rover/truth", t[j], rover=ids, time=np.full(2, t[j]), x=np.full(2, 0.1 * t[j]),
                    y=np.array([0.0, 1.0]), heading=nan, z=z[j])
    return read_log(path)


def test_altitude_metrics_settle_in_the_band_and_count_the_hold_after_it(tmp_path):
    # rover 1 climbs at 0.1 m/s on samples 2.5 mm off the 5 mm grid (so none sits on the band's
    # edge) to 1.5075 m — 7.5 mm over, the last sample outside the 1 cm band is the one at 1.4875 m
    # (t = 297·DT) — then sits 2 mm high for 5 s and 3 mm low for 5 s. Rover 2 crosses the band
    # once on the way and is 2 cm off at the end: it never settles.
    climb = 0.0025 + 0.005 * np.arange(302)                        # 0.0025 … 1.5075 m
    hold = np.concatenate([np.full(100, 1.502), np.full(100, 1.497)])
    z1 = np.concatenate([climb, hold])
    z2 = np.concatenate([np.linspace(1.0, 1.5, 300), np.linspace(1.5, 1.52, 202)])
    log = _airborne(tmp_path / "z.mcap", np.column_stack([z1, z2]), 1.5)
    m = run_metrics(log)["rovers"]
    assert m["1"]["altitude_settling_time_s"] == pytest.approx(297 * DT, rel=1e-9)
    after = np.concatenate([0.0025 + 0.005 * np.arange(298, 302) - 1.5, np.full(100, 0.002), np.full(100, -0.003)])
    assert m["1"]["altitude_rms_m"] == pytest.approx(np.sqrt(np.mean(after ** 2)), rel=1e-9)
    assert math.isnan(m["2"]["altitude_settling_time_s"]) and math.isnan(m["2"]["altitude_rms_m"])
    # the set point given explicitly wins over the run's; without one, NaN
    at = run_metrics(log, altitude_m=1.52)["rovers"]["2"]
    assert at["altitude_rms_m"] < 0.01 and at["altitude_settling_time_s"] > 0
    none = run_metrics(_airborne(tmp_path / "n.mcap", np.column_stack([z1, z2]), None))
    assert math.isnan(none["rovers"]["1"]["altitude_rms_m"])


def test_a_planar_run_has_no_altitude_metrics(tmp_path):
    log = _single(tmp_path / "p.mcap", lambda t: 0.0 * t)
    assert not any(k.startswith("altitude") for k in run_metrics(log)["rovers"]["1"])


def test_the_track_and_altitude_figures_draw_an_airborne_run(tmp_path):
    from roverbed.analysis.sim_figures import altitude_figure, has_altitude, track_figure

    z = np.column_stack([np.linspace(0.0, 1.5, 50), np.full(50, 1.0)])
    log = _airborne(tmp_path / "f.mcap", z, 1.5)
    assert has_altitude(log) and not has_altitude(_single(tmp_path / "p.mcap", lambda t: 0.0 * t))
    lines = altitude_figure(log).axes[0].get_lines()
    np.testing.assert_array_equal(lines[0].get_ydata(), z[:, 0])
    np.testing.assert_array_equal(lines[1].get_ydata(), z[:, 1])
    assert list(lines[2].get_ydata()) == [1.5, 1.5]                  # the set point
    track = track_figure(log).axes[0].get_lines()
    np.testing.assert_allclose(track[0].get_xdata(), 0.1 * DT * np.arange(50))


@pytest.mark.parametrize("turn", [1.0, -1.0])
def test_circle_velocity_lag_recovers_a_known_delay_from_the_estimates_alone(turn):
    # a circle about (3, −2) at ω = ±0.25 rad/s, sampled at uneven times, velocity delayed by τ
    from roverbed.analysis.metrics import circle_velocity_lag

    rng = np.random.default_rng(5)
    w, r, tau = 0.25 * turn, 1.0, np.array([[0.3], [0.12]])
    n = 2000
    t = (np.arange(n) + rng.uniform(0.0, 0.5, (2, n))) * (4 * 2 * np.pi / abs(w)) / n  # 4 turns, uneven steps
    p = np.stack([3 + r * np.cos(w * t), -2 + r * np.sin(w * t)], axis=-1)
    v = r * w * np.stack([-np.sin(w * (t - tau)), np.cos(w * (t - tau))], axis=-1)
    lag = circle_velocity_lag(t, p + rng.normal(0, 1e-4, p.shape), v)
    # whole turns: the mean is the centre; 0.1 mm of noise moves a crossing by 0.1 mm / (rω) = 0.4 ms
    np.testing.assert_allclose(lag, np.broadcast_to(tau, (2, 2)), atol=0.005)


def test_circle_velocity_lag_refuses_mismatched_shapes():
    from roverbed.analysis.metrics import circle_velocity_lag

    with pytest.raises(ValueError, match="velocity"):
        circle_velocity_lag(np.zeros((1, 5)), np.zeros((1, 5, 2)), np.zeros((1, 4, 2)))


def test_the_crosstrack_figure_plots_each_rovers_error_in_mm_its_new_legs_and_the_band(tmp_path):
    from roverbed.analysis.sim_figures import crosstrack_figure, crosstrack_series

    t = np.arange(0.0, 10.0, DT)
    d = np.column_stack([0.05 * np.exp(-t), -0.02 * np.exp(-0.5 * t)])    # m, two rovers
    target = np.column_stack([(t >= 4.0).astype(float), np.zeros(t.size)])  # rover 1 begins leg 2 at 4 s
    ids = np.array([1, 2])
    nan = np.full(2, np.nan)
    with RunLogWriter(tmp_path / "c.mcap") as w:
        w.write("/rover/plan", 0.0, rover=ids, waypoints=np.zeros((2, 2, 2)), count=np.full(2, 2),
                start_x=np.zeros(2), start_y=np.zeros(2), start_heading=np.zeros(2),
                speed_mps=np.full(2, 0.25), acceptance_radius_m=np.full(2, 0.1))
        for k in range(t.size):
            w.write("/rover/command", float(t[k]), rover=ids, time=np.full(2, t[k]), target=target[k],
                    done=np.zeros(2), v=nan, dv=nan, heading_desired=nan, cross_track=d[k])
    log = read_log(tmp_path / "c.mcap")
    ts, ds, legs = crosstrack_series(log, 0)
    np.testing.assert_array_equal(ts, t)
    np.testing.assert_array_equal(ds, d[:, 0].astype(np.float32))   # the log's cross-track is float32
    assert legs.tolist() == [t[t >= 4.0][0]]
    ax = crosstrack_figure(log, band_m=0.02).axes[0]
    lines = [ln for ln in ax.get_lines() if len(ln.get_xdata()) == t.size]
    np.testing.assert_allclose(lines[0].get_ydata(), d[:, 0] * 1000.0)
    np.testing.assert_allclose(lines[1].get_ydata(), d[:, 1] * 1000.0)
    band = ax.patches[0].get_extents()  # the shaded ±20 mm band, in display units
    lo, hi = ax.transData.inverted().transform([[0, band.y0], [0, band.y1]])[:, 1]
    assert lo == pytest.approx(-20.0, abs=0.1) and hi == pytest.approx(20.0, abs=0.1)
