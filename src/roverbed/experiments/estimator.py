"""Reproductions of the estimator chapter (thesis 2.1–2.2): Figures 2-1 to 2-6, thesis mode beside
the time-stamped mode of 4.2.2.

Samples are ground truth plus Gaussian noise of ``SIGMA`` (0.5 mm, 1.1.5) at the receiver's sample
times (a fixed rate, each rover with its own phase); the estimator loop runs at the times of the
scheduling model of :mod:`roverbed.sim.scheduling`. Both modes see the same samples and the same loop:

* thesis mode reads the latest sample at each loop update (:func:`~roverbed.estimation.thesis_loop_tick`);
* time-stamped mode is given, at each loop update, every sample that arrived since the previous one,
  and its estimate is the prediction to the update's time.

Every ``*_metrics`` function returns the metrics dict of one reproduction; ``run_*`` print a summary and
write ``metrics.json`` and the figures under ``--out``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import estimation as est
from .._output import Output, format_table
from ..sim.scheduling import THESIS_SCHEDULE, LoopSchedule, late_period_fraction, loop_periods, loop_tick_times

__all__ = ["SIGMA", "SPEED", "ModeRun", "simulate_modes", "bode_metrics", "periods_metrics", "velocity_metrics",
           "spikes_metrics", "delay_metrics", "turn_accel_psd", "run_bode", "run_periods", "run_velocity", "run_spikes", "run_delay"]

SIGMA = 0.5e-3
"""Receiver position noise per axis, m (thesis 1.1.5: 0.58 mm and 0.13 mm; 0.5 mm both axes here)."""
SPEED = 0.25
"""Rover speed of the reproductions, m/s."""
LINE_HEADING = np.deg2rad(-30.0)   # Vx > 0 and Vy < 0, as in Figure 2-3
CIRCLE_RADIUS = 1.0
N_ROVERS = 8
IDEAL_SCHEDULE = LoopSchedule(granularity_s=0.0, hold_probability=0.0)
IGPS_CENTRE = np.array([6.0, 4.0, 0.4])
"""Where the trajectories run with the simulated receiver: in front of both transmitters, receiver 0.4 m up."""


def _line(t):
    u = np.array([np.cos(LINE_HEADING), np.sin(LINE_HEADING)])
    return SPEED * t[..., None] * u, np.broadcast_to(SPEED * u, t.shape + (2,))


def _circle(t):
    w = SPEED / CIRCLE_RADIUS
    c, s = np.cos(w * t), np.sin(w * t)
    return CIRCLE_RADIUS * np.stack([c, s], -1), SPEED * np.stack([-s, c], -1)


@dataclass(frozen=True)
class ModeRun:
    """Both modes on the same samples and loop. Shapes: ``ticks`` (R, T) loop update times;
    ``truth_v`` (R, T, 2) true velocity at the ticks; ``thesis_x`` (R, T, 4) thesis-mode estimate;
    ``thesis_took`` (R, T); ``read_t`` (R, T) and ``read_z`` (R, T, 2) the latest sample at each tick;
    ``ts_x`` (R, T, 4), ``ts_vel_sigma`` (R, T) and ``ts_vel_cov`` (R, T, 2, 2) the time-stamped
    prediction to each tick; ``sample_t`` (R, N) and ``nis`` / ``used`` (R, N) per sample;
    ``periods`` (R, T − 1) the loop's periods; ``rate_hz`` the receiver rate; ``sigma`` the samples'
    noise per axis (m)."""

    ticks: np.ndarray
    truth_v: np.ndarray
    thesis_x: np.ndarray
    thesis_took: np.ndarray
    read_t: np.ndarray
    read_z: np.ndarray
    ts_x: np.ndarray
    ts_vel_sigma: np.ndarray
    ts_vel_cov: np.ndarray
    sample_t: np.ndarray
    nis: np.ndarray
    used: np.ndarray
    periods: np.ndarray
    rate_hz: float
    sigma: float

    def differenced_velocity(self) -> np.ndarray:
        """Consecutive read samples differenced and divided by the nominal 0.2 s, as the thesis did
        (2.2.1); NaN where either tick took no sample. Shape (R, T − 1, 2)."""
        both = self.thesis_took[:, 1:] & self.thesis_took[:, :-1]
        d = np.diff(self.read_z, axis=1) / est.THESIS_PERIOD
        return np.where(both[..., None], d, np.nan)


def simulate_modes(rng: np.random.Generator, *, trajectory: str = "line", rate_hz: float = 20.0,
                   duration: float = 60.0, n_rovers: int = N_ROVERS, schedule: LoopSchedule = THESIS_SCHEDULE,
                   gains: est.SteadyStateGains | None = None, accel_psd: float | None = None,
                   sigma: float = SIGMA, receiver: str = "gaussian") -> ModeRun:
    """Run thesis mode and time-stamped mode on the same samples and the same scheduled loop.

    ``receiver="gaussian"``: truth plus N(0, sigma²) per axis, each rover with its own sample phase.
    ``receiver="igps"``: the simulated receivers of :mod:`roverbed.igps.receiver` in the default room
    (fixes with their own covariance; no fix → no sample), the trajectory centred on ``IGPS_CENTRE``.
    ``accel_psd`` defaults to the thesis's bandwidth for the samples' noise."""
    truth = {"line": _line, "circle": _circle}[trajectory]
    gains = est.steady_state_gains() if gains is None else gains
    dts = 1.0 / rate_hz
    n_ticks = int(duration / schedule.nominal_period)
    ticks = loop_tick_times(schedule, rng, n_rovers, n_ticks, t0=rng.uniform(dts, dts + 0.2, n_rovers))
    n_samples = int(np.ceil(ticks.max() / dts)) + 2          # the receiver runs past the last update
    if receiver == "gaussian":
        phase = rng.uniform(0.0, dts, n_rovers)
        sample_t = phase[:, None] + dts * np.arange(n_samples)[None]
        z = truth(sample_t)[0] + rng.normal(size=(n_rovers, n_samples, 2)) * sigma
        cov = np.broadcast_to(np.eye(2) * sigma ** 2, (n_rovers, n_samples, 2, 2))
    elif receiver == "igps":
        from ..igps import default_room
        from ..igps.receiver import ReceiverConfig, SimulatedReceivers
        phase = np.full(n_rovers, rng.uniform(0.0, dts))
        rx = SimulatedReceivers(default_room(), ReceiverConfig(rate_hz=rate_hz, phase_s=float(phase[0])), n_rovers, rng)
        times = phase[0] + dts * np.arange(n_samples)
        offset = IGPS_CENTRE.copy()
        offset[:2] -= truth(np.array([0.5 * duration]))[0][0] if trajectory == "line" else 0.0  # mid-run at the centre
        p3 = np.concatenate([truth(times)[0], np.zeros((n_samples, 1))], axis=-1) + offset
        fixes = rx.track(times, np.broadcast_to(p3, (n_rovers, n_samples, 3)).copy())
        sample_t = fixes.time
        z = fixes.position[..., :2] - offset[:2]
        cov = fixes.covariance[..., :2, :2]
        sigma = float(np.sqrt(np.nanmedian(np.trace(cov, axis1=-2, axis2=-1)) / 2))
    else:
        raise ValueError(f"Expected `receiver` to be 'gaussian' or 'igps', got {receiver!r}.")
    q = est.thesis_equivalent_accel_psd(sigma ** 2) if accel_psd is None else accel_psd
    rows = np.arange(n_rovers)
    th = est.thesis_loop_new(n_rovers)
    tr = est.track_new(n_rovers)
    k_prev = np.full(n_rovers, -1)
    k_max = int(np.ceil(0.5 * rate_hz)) + 2
    out = {name: [] for name in ("thesis_x", "took", "read_t", "read_z", "ts_x", "ts_sig", "ts_cov")}
    nis = np.full((n_rovers, n_samples), np.nan)
    used = np.zeros((n_rovers, n_samples), bool)
    for j in range(n_ticks):
        t_now = ticks[:, j]
        k = np.floor((t_now - phase) / dts + 1e-9).astype(int)     # the latest sample
        th, tick = est.thesis_loop_tick(th, t_now, sample_t[rows, k], z[rows, k], gains)
        kk = k_prev[:, None] + 1 + np.arange(k_max)[None]          # every sample since the last tick
        valid = kk <= k[:, None]
        if (k - k_prev > k_max).any():
            raise RuntimeError("loop period longer than the delivery buffer")
        kk = np.minimum(kk, k[:, None])
        tr, rep = est.update(tr, sample_t[rows[:, None], kk], z[rows[:, None], kk], cov[rows[:, None], kk], q,
                             valid=valid)
        ri = np.broadcast_to(rows[:, None], kk.shape)[valid]
        nis[ri, kk[valid]] = rep.nis[valid]
        used[ri, kk[valid]] = rep.used[valid]
        k_prev = k
        x, P = est.predict(tr, t_now, q)
        out["thesis_x"].append(tick.x_hat)
        out["took"].append(tick.took)
        out["read_t"].append(sample_t[rows, k])
        out["read_z"].append(z[rows, k])
        out["ts_x"].append(x)
        out["ts_sig"].append(np.sqrt(P[:, 2, 2] + P[:, 3, 3]))
        out["ts_cov"].append(P[:, 2:, 2:])
    o = {key: np.stack(v, axis=1) for key, v in out.items()}
    return ModeRun(ticks=ticks, truth_v=truth(ticks)[1], thesis_x=o["thesis_x"], thesis_took=o["took"],
                   read_t=o["read_t"], read_z=o["read_z"], ts_x=o["ts_x"], ts_vel_sigma=o["ts_sig"],
                   ts_vel_cov=o["ts_cov"], sample_t=sample_t, nis=nis, used=used, periods=np.diff(ticks, axis=1),
                   rate_hz=rate_hz, sigma=sigma)


WARMUP_S = 10.0


def _velocity_errors_pct(run: ModeRun) -> dict[str, np.ndarray]:
    """|v̂ − v| / speed in %, after the warm-up, per mode, flattened."""
    keep = run.ticks - run.ticks[:, :1] >= WARMUP_S
    err = {
        "thesis": np.linalg.norm(run.thesis_x[..., 2:] - run.truth_v, axis=-1)[keep],
        "timestamped": np.linalg.norm(run.ts_x[..., 2:] - run.truth_v, axis=-1)[keep],
    }
    d = run.differenced_velocity()
    de = np.linalg.norm(d - run.truth_v[:, 1:], axis=-1)[keep[:, 1:]]
    err["differenced"] = de[np.isfinite(de)]
    return {k: 100.0 * v / SPEED for k, v in err.items()}


def _peak_rms(errs: dict[str, np.ndarray]) -> tuple[dict, dict]:
    return ({k: float(v.max()) for k, v in errs.items()}, {k: float(np.sqrt(np.mean(v ** 2))) for k, v in errs.items()})


# --- Figure 2-1 --------------------------------------------------------------------------------------

def _bode_data():
    g = est.steady_state_gains()
    w = np.logspace(-2, np.log10(np.pi / g.period), 400)
    return g, w, {form: est.frequency_response(g, w, form=form) for form in ("current", "prediction")}


def bode_metrics() -> dict:
    """Gains and frequency-response figures of the thesis's estimator (δ = 0.2 s, Qk = 1, Rk = 0.1)."""
    g, w, h = _bode_data()
    cur = h["current"]
    mag_p = np.abs(cur[:, 0])
    rel_v = np.abs(cur[:, 1]) / w
    lag = -np.unwrap(np.angle(cur[:, 1] / (1j * w))) / w
    above = np.nonzero(mag_p < 1 / np.sqrt(2))[0]
    v_band = np.nonzero(rel_v < 1 / np.sqrt(2))[0]
    return {
        "period_s": g.period, "qk": g.q, "rk": g.r,
        "lc_current_gain": g.lc, "l_prediction_gain": g.l, "thesis_eq_2_12_value": g.thesis_eq_2_12,
        "position_bandwidth_hz": float(w[above[0]] / (2 * np.pi)) if len(above) else None,
        "position_peak_gain_db": float(20 * np.log10(mag_p.max())),
        "velocity_differentiator_bandwidth_hz": float(w[v_band[0]] / (2 * np.pi)) if len(v_band) else None,
        "velocity_lag_s": float(lag[0]),
    }


def run_bode(out=None, seed: int = 1) -> int:
    m = bode_metrics()
    o = Output(out)
    o.add_metrics(m)
    print("Figure 2-1: steady-state estimator (δ = 0.2 s, Qk = 1, Rk = 0.1)")
    print(format_table([
        ("Lc (current, eq. 2.7 = eq. 2.11)", f"[{m['lc_current_gain'][0]:.4f}, {m['lc_current_gain'][1]:.4f}]"),
        ("L = A·Lc (prediction, eq. 2.5)", f"[{m['l_prediction_gain'][0]:.4f}, {m['l_prediction_gain'][1]:.4f}]"),
        ("thesis eq. 2.12 on 2.11 (not used)", f"[{m['thesis_eq_2_12_value'][0]:.4f}, {m['thesis_eq_2_12_value'][1]:.4f}]"),
        ("position −3 dB bandwidth, Hz", m["position_bandwidth_hz"]),
        ("position peak gain, dB", m["position_peak_gain_db"]),
        ("velocity differentiator bandwidth, Hz", m["velocity_differentiator_bandwidth_hz"]),
        ("low-frequency velocity lag, s", m["velocity_lag_s"]),
    ], header=("quantity", "value")))
    if o.dir is not None:
        from ..analysis import estimator_figures as figs
        g, w, h = _bode_data()
        o.save_figure(figs.bode_figure(w, h), "fig2_1_bode")
    return 0


# --- Figure 2-2 --------------------------------------------------------------------------------------

def _periods(seed: int, n: int = 3000) -> np.ndarray:
    return loop_periods(THESIS_SCHEDULE, np.random.default_rng(seed), 1, n)[0]


def periods_metrics(seed: int = 1) -> dict:
    """Loop periods of the scheduling model: 3000 updates (10 minutes) of one rover."""
    p = _periods(seed)
    return {"n_periods": len(p), "late_period_fraction": late_period_fraction(p),
            "min_period_s": float(p.min()), "mean_period_s": float(p.mean()),
            "p99_period_s": float(np.quantile(p, 0.99)), "max_period_s": float(p.max()),
            "never_faster_than_nominal": bool(p.min() >= THESIS_SCHEDULE.nominal_period)}


def run_periods(out=None, seed: int = 1) -> int:
    m = periods_metrics(seed)
    o = Output(out)
    o.add_metrics(m)
    print("Figure 2-2: periods between estimator updates (5 Hz nominal, non-real-time OS model)")
    print(format_table([(k, v) for k, v in m.items()], header=("quantity", "value")))
    print(f"slower than 4.8 Hz: {100 * m['late_period_fraction']:.1f} % of periods (thesis: about 7 %)")
    if o.dir is not None:
        from ..analysis import estimator_figures as figs
        o.save_figure(figs.periods_figure(_periods(seed)), "fig2_2_periods")
    return 0


# --- Figure 2-3 --------------------------------------------------------------------------------------

def _velocity_run(seed: int, receiver: str) -> ModeRun:
    return simulate_modes(np.random.default_rng(seed), trajectory="line", rate_hz=20.0, duration=60.0,
                          receiver=receiver)


def velocity_metrics(seed: int = 1, receiver: str = "gaussian") -> dict:
    """Straight line at 0.25 m/s, 20 Hz receiver, 5 Hz scheduled loop; velocity errors in % of speed."""
    return _velocity(seed, receiver)[0]


def _velocity(seed: int, receiver: str = "gaussian") -> tuple[dict, ModeRun]:
    run = _velocity_run(seed, receiver)
    peak, rms = _peak_rms(_velocity_errors_pct(run))
    return {"speed_m_s": SPEED, "receiver": receiver, "receiver_rate_hz": run.rate_hz, "n_rovers": run.ticks.shape[0],
            "peak_velocity_error_pct": peak, "rms_velocity_error_pct": rms,
            "late_period_fraction": late_period_fraction(run.periods)}, run


def _print_modes(m: dict) -> None:
    rows = [(k, m["peak_velocity_error_pct"][k], m["rms_velocity_error_pct"][k]) for k in m["peak_velocity_error_pct"]]
    print(format_table(rows, header=("velocity", "peak error %", "RMS error %")))


def run_velocity(out=None, seed: int = 1, receiver: str = "gaussian") -> int:
    m, run = _velocity(seed, receiver)
    o = Output(out)
    o.add_metrics(m)
    print(f"Figure 2-3: estimated vs differenced velocity, straight line at {SPEED} m/s, 20 Hz receiver")
    _print_modes(m)
    print(f"late loop periods: {100 * m['late_period_fraction']:.1f} %")
    if o.dir is not None:
        from ..analysis import estimator_figures as figs
        o.save_figure(figs.velocity_figure(run), "fig2_3_velocity")
    return 0


# --- Figure 2-4 --------------------------------------------------------------------------------------

def _spike_runs(seed: int, receiver: str) -> dict[str, ModeRun]:
    runs = {}
    for i, rate in enumerate((5.0, 20.0)):
        runs[f"{rate:g}hz"] = simulate_modes(np.random.default_rng([seed, i]), rate_hz=rate, duration=120.0,
                                             receiver=receiver)
        runs[f"{rate:g}hz_ideal_loop"] = simulate_modes(np.random.default_rng([seed, i]), rate_hz=rate,
                                                        duration=120.0, schedule=IDEAL_SCHEDULE, receiver=receiver)
    return runs


def spikes_metrics(seed: int = 1, receiver: str = "gaussian") -> dict:
    """Thesis mode and time-stamped mode on the same samples, 5 Hz and 20 Hz receivers, with the
    scheduled loop and with an ideal loop (exactly 5 Hz: the noise floor of each mode)."""
    return _spikes(seed, receiver)[0]


def _spikes(seed: int, receiver: str = "gaussian") -> tuple[dict, dict[str, ModeRun]]:
    runs = _spike_runs(seed, receiver)
    peak, rms, factor = {}, {}, {}
    for name, run in runs.items():
        p, r = _peak_rms(_velocity_errors_pct(run))
        for mode in ("thesis", "timestamped", "differenced"):
            peak[f"{mode}_{name}"] = p[mode]
            rms[f"{mode}_{name}"] = r[mode]
        if not name.endswith("ideal_loop"):
            # eq. 2.13 is a timing factor: the true span between consecutive reads over the assumed 0.2 s
            both = run.thesis_took[:, 1:] & run.thesis_took[:, :-1]
            span = np.diff(run.read_t, axis=1)[both] / est.THESIS_PERIOD
            noisy = np.linalg.norm(run.differenced_velocity(), axis=-1) / SPEED
            factor[name] = {"measured": float(span.max()), "measured_from_positions": float(np.nanmax(noisy)),
                            "eq_2_13": 1.0 + (1.0 / run.rate_hz) / est.THESIS_PERIOD}
    main = runs["20hz"]
    health = est.innovation_health(main.nis, main.used)
    return {"receiver": receiver, "peak_velocity_error_pct": peak, "rms_velocity_error_pct": rms,
            "spike_factor": factor,
            "timestamped_over_noise_floor": {r: peak[f"timestamped_{r}"] / peak[f"timestamped_{r}_ideal_loop"]
                                             for r in ("5hz", "20hz")},
            "mean_nis": float(np.nanmean(health.mean_nis)), "nis_upper_bound": float(np.nanmax(health.upper)),
            "nis_alarm_fraction": float(health.too_high.mean()),
            "late_period_fraction": late_period_fraction(main.periods)}, runs


def run_spikes(out=None, seed: int = 1, receiver: str = "gaussian") -> int:
    m, runs = _spikes(seed, receiver)
    o = Output(out)
    o.add_metrics(m)
    print("Figure 2-4: synchronisation spikes — thesis mode beside time-stamped mode, same samples and loop")
    rows = []
    for name in ("5hz", "20hz"):
        for mode in ("differenced", "thesis", "timestamped"):
            rows.append((f"{name[:-2]} Hz", mode, m["peak_velocity_error_pct"][f"{mode}_{name}"],
                         m["peak_velocity_error_pct"][f"{mode}_{name}_ideal_loop"],
                         m["rms_velocity_error_pct"][f"{mode}_{name}"]))
    print(format_table(rows, header=("receiver", "velocity", "peak error % (OS loop)", "peak % (ideal loop)",
                                     "RMS % (OS loop)")))
    for name, f in m["spike_factor"].items():
        print(f"differenced velocity spike factor at {name[:-2]} Hz: {f['measured']:.4f} (eq. 2.13: {f['eq_2_13']:.4f})")
    print(f"time-stamped NIS mean {m['mean_nis']:.3f} (2 for a consistent filter; below 2: process noise "
          f"conservative for a straight line), above the {m['nis_upper_bound']:.3f} alarm bound on "
          f"{100 * m['nis_alarm_fraction']:.0f} % of rovers")
    if o.dir is not None:
        from ..analysis import estimator_figures as figs
        o.save_figure(figs.spikes_figure(runs["5hz"], runs["20hz"]), "fig2_4_spikes")
    return 0


# --- Figures 2-5 / 2-6 -------------------------------------------------------------------------------

def turn_accel_psd(rate_hz: float = 20.0) -> float:
    """Acceleration spectral density for the circle: ``a² T`` with ``a = V²/r`` the centripetal
    acceleration and ``T`` the sample period, so that ``sqrt(q T)``, the velocity change the filter
    expects over a step, is the turn's ``a T`` (Bar-Shalom et al. 2001, 6.2.2). m²/s³."""
    a = SPEED ** 2 / CIRCLE_RADIUS
    return a * a / rate_hz


def _delay_runs(seed: int, receiver: str) -> dict[str, ModeRun]:
    # same seed, same samples and loop: only the time-stamped filter's process noise differs
    return {"turn": simulate_modes(np.random.default_rng(seed), trajectory="circle", rate_hz=20.0, duration=100.0,
                                   accel_psd=turn_accel_psd(20.0), receiver=receiver),
            "thesis_bandwidth": simulate_modes(np.random.default_rng(seed), trajectory="circle", rate_hz=20.0,
                                               duration=100.0, receiver=receiver)}


def _lag(run: ModeRun, x: np.ndarray) -> float:
    """Mean delay of the estimated velocity direction behind the true one, over the rovers, s."""
    keep = run.ticks - run.ticks[:, :1] >= WARMUP_S
    d = np.angle(np.exp(1j * (np.arctan2(run.truth_v[..., 1], run.truth_v[..., 0]) - np.arctan2(x[..., 3], x[..., 2]))))
    return float(np.mean(d[keep]) / (SPEED / CIRCLE_RADIUS))


def _lag_thesis_way(run: ModeRun, x: np.ndarray) -> dict:
    """The thesis's measurement (2.2, Figures 2-5/2-6): the estimated positions centred on their
    mean, against the estimated velocity, from the zero crossings (:func:`circle_velocity_lag`);
    the mean over the rovers, per axis and both."""
    from ..analysis.metrics import circle_velocity_lag

    keep = run.ticks - run.ticks[:, :1] >= WARMUP_S
    t = np.where(keep, run.ticks, np.nan)
    lag = circle_velocity_lag(t, x[..., :2], x[..., 2:4])
    return {"x": float(np.nanmean(lag[:, 0])), "y": float(np.nanmean(lag[:, 1])), "mean": float(np.nanmean(lag))}


def _mean_nis(run: ModeRun) -> float:
    return float(np.nanmean(np.where(run.used, run.nis, np.nan)))


def delay_metrics(seed: int = 1, receiver: str = "gaussian") -> dict:
    """Circle of 1 m radius at 0.25 m/s, 20 Hz receiver: delay of the estimated velocity behind the
    true velocity at the loop's update times (thesis 0.2–0.3 s, Figures 2-5/2-6).

    The time-stamped filter runs with the process noise of the turn (:func:`turn_accel_psd`) and, for
    comparison, with the thesis's bandwidth (``timestamped_thesis_bandwidth``), which is too small
    for the turn: its NIS says so and its gate rejects and resets."""
    return _delay(seed, receiver)[0]


def _delay(seed: int, receiver: str = "gaussian") -> tuple[dict, dict[str, ModeRun]]:
    runs = _delay_runs(seed, receiver)
    run = runs["turn"]
    g = est.steady_state_gains()
    w = SPEED / CIRCLE_RADIUS
    h = est.frequency_response(g, [w])[0, 1]
    keep = run.ticks - run.ticks[:, :1] >= WARMUP_S
    age = float(np.mean((run.ticks - run.read_t)[keep]))
    peak, rms = _peak_rms(_velocity_errors_pct(run))
    peak_tb, rms_tb = _peak_rms(_velocity_errors_pct(runs["thesis_bandwidth"]))
    peak["timestamped_thesis_bandwidth"] = peak_tb["timestamped"]
    rms["timestamped_thesis_bandwidth"] = rms_tb["timestamped"]
    # heading from velocity: predicted σ against the error, which on a circle also carries the lag
    true_h = np.arctan2(run.truth_v[..., 1], run.truth_v[..., 0])
    th_cov = np.broadcast_to(g.covariance(run.sigma ** 2)[2:, 2:], run.ts_vel_cov.shape)
    heading = {"thesis": est.heading_from_velocity(run.thesis_x[..., 2:], th_cov),
               "timestamped": est.heading_from_velocity(run.ts_x[..., 2:], run.ts_vel_cov)}
    head = {
        "heading_sigma_deg": {k: float(np.degrees(np.mean(h.sigma[keep]))) for k, h in heading.items()},
        "heading_rms_error_deg": {k: float(np.degrees(np.sqrt(np.mean(np.angle(np.exp(1j * (h.heading - true_h)))[keep] ** 2))))
                                  for k, h in heading.items()},
        "heading_min_trusted_speed_m_s": {"thesis": float(est.min_trusted_speed(th_cov[0, 0])),
                                          "timestamped": float(np.mean(est.min_trusted_speed(run.ts_vel_cov[keep])))},
    }
    return {"radius_m": CIRCLE_RADIUS, "speed_m_s": SPEED, "receiver": receiver, **head, "timestamped_accel_psd": turn_accel_psd(20.0),
            "velocity_lag_s": {"thesis": _lag(run, run.thesis_x),
                               "thesis_predicted": float(-np.angle(h / (1j * w)) / w) + age,
                               "timestamped": _lag(run, run.ts_x),
                               "timestamped_thesis_bandwidth": _lag(runs["thesis_bandwidth"], runs["thesis_bandwidth"].ts_x)},
            "velocity_lag_thesis_way_s": {"thesis": _lag_thesis_way(run, run.thesis_x),
                                          "timestamped": _lag_thesis_way(run, run.ts_x)},
            "mean_sample_age_s": age, "peak_velocity_error_pct": peak, "rms_velocity_error_pct": rms,
            "mean_nis": {"timestamped": _mean_nis(run), "timestamped_thesis_bandwidth": _mean_nis(runs["thesis_bandwidth"])},
            "late_period_fraction": late_period_fraction(run.periods)}, runs


def run_delay(out=None, seed: int = 1, receiver: str = "gaussian") -> int:
    m, runs = _delay(seed, receiver)
    o = Output(out)
    o.add_metrics(m)
    lag = m["velocity_lag_s"]
    print(f"Figures 2-5/2-6: velocity delay on a circle (r = {CIRCLE_RADIUS} m, {SPEED} m/s, 20 Hz receiver)")
    print(format_table([("thesis mode", lag["thesis"], "-"),
                        ("thesis mode, predicted (frequency response + sample age)", lag["thesis_predicted"], "-"),
                        ("time-stamped, process noise of the turn", lag["timestamped"], m["mean_nis"]["timestamped"]),
                        ("time-stamped, thesis bandwidth", lag["timestamped_thesis_bandwidth"],
                         m["mean_nis"]["timestamped_thesis_bandwidth"])],
                       header=("velocity lag", "s", "mean NIS (2 if consistent)")))
    tw = m["velocity_lag_thesis_way_s"]
    print(format_table([(k, v["x"], v["y"]) for k, v in tw.items()],
                       header=("velocity lag, the thesis's way (centred estimates, zero crossings)", "x s", "y s")))
    print("thesis: between 0.2 and 0.3 s (from the zero crossings, estimated position against estimated velocity)")
    _print_modes(m)
    print(format_table([(k, m["heading_sigma_deg"][k], m["heading_rms_error_deg"][k],
                         m["heading_min_trusted_speed_m_s"][k]) for k in ("thesis", "timestamped")],
                       header=("heading from velocity", "predicted σ, deg", "RMS error, deg (lag included)",
                               "trusted above, m/s (σ ≤ 5°)")))
    if o.dir is not None:
        from ..analysis import estimator_figures as figs
        o.save_figure(figs.delay_figure(runs["turn"]), "fig2_5_6_delay")
    return 0
