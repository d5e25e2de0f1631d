"""The rover's model and control, reproduced (thesis 2.3.2–2.3.3): circle tests (Figure 2-9), the
root locus (Figure 2-13), the step response (Figure 2-14), the width mismatch (Figures 2-10/2-11)
and the guidance laws on true state (the proportional algorithm's orbit, line transients).

Each ``run_*`` prints a summary, fills ``DIR/metrics.json`` and writes PNG figures; returns an exit code.
"""

from __future__ import annotations

import contextlib
import csv
import logging

import numpy as np

from .._output import Output, format_table
from .._validate import InputError, read_text
from ..control import (ControllerConfig, Plan, closed_loop_poles, design_pd, design_pd_discrete,
                       discrete_closed_loop_poles, initial_condition_response, root_locus, run_closed_loop,
                       settling_time, step_response)
from ..units import DEG, MM
from ..vehicles import P3AT, CircleTest, SkidSteer, fit_circle, identify_width, simulate_circle_test, \
    summarize_circle_test, thesis_width

log = logging.getLogger(__name__)

__all__ = ["CIRCLE_DIFFERENTIALS", "CIRCLE_SPEEDS", "run_circle_test", "run_guidance", "run_root_locus", "run_step",
           "run_width"]

CIRCLE_SPEEDS = (0.15, 0.2, 0.259, 0.3, 0.35)
"""Commanded V of the simulated circle test, m/s (the thesis's 0.259 among them)."""
CIRCLE_DIFFERENTIALS = (0.04, 0.06, 0.08, 0.10, 0.12)
"""Commanded ΔV of the simulated circle test, m/s (the thesis's 60 mm/s among them): 25 pairs."""
THESIS_WIDTH = P3AT.effective_width_m
LOOP_RATES_HZ = (5.0, 20.0)  # the thesis's loop and roverbed's (the sensor rate)


def _check_positive(value, flag):
    if value is None or not (np.isfinite(value) and value > 0):
        raise InputError(f"{flag}: expected a positive number, got {value!r}")
    return float(value)


def _check_within(value, flag, lo, hi, unit=""):
    """``value`` in (lo, hi]: a bounded option; one line naming it otherwise."""
    if value is None or not (np.isfinite(value) and lo < value <= hi):
        raise InputError(f"{flag}: expected a value in ({lo:g}, {hi:g}]{' ' + unit if unit else ''}, got {value!r}")
    return float(value)


MAX_RATE_HZ = 1000.0      # a sample or loop rate of the simulated tests
MAX_DURATION_S = 3600.0   # one simulated test


def _complex(z) -> list[list[float]]:
    """Complex poles as [[real, imag], ...] for metrics.json."""
    z = np.asarray(z, dtype=complex).ravel()
    return [[float(v.real), float(v.imag)] for v in z]


def _rule(title: str) -> None:
    print(f"\n{title}\n" + "-" * len(title))


# ---------------------------------------------------------------------------------------------
# circle test (2.3.2, Figure 2-9)

def _read_track(path: str):
    text = read_text(path, "track")
    try:
        rows = list(csv.reader(line for line in text.splitlines() if line.strip() and not line.startswith("#")))
    except csv.Error as e:  # a cell past the csv module's 128 KiB field limit
        raise InputError(f"{path}: not CSV ({e})") from None
    if not rows:
        raise InputError(f"{path}: empty file")
    header = [h.strip() for h in rows[0]]
    for col in ("t", "x", "y"):
        if col not in header:
            shown = ",".join(header)
            raise InputError(f"{path}: missing column '{col}' (header is "
                             f"{shown if len(shown) <= 200 else shown[:197] + '...'})")
    idx = [header.index(c) for c in ("t", "x", "y")]
    data = []
    for n, row in enumerate(rows[1:], start=2):
        try:
            data.append([float(row[i]) for i in idx])
        except (ValueError, IndexError):
            raise InputError(f"{path}:{n}: expected numbers in columns t, x, y") from None
    a = np.array(data)
    if len(a) < 5:
        raise InputError(f"{path}: need at least 5 samples, got {len(a)}")
    if not np.isfinite(a).all():
        raise InputError(f"{path}: non-finite value in t, x or y")
    if (np.diff(a[:, 0]) <= 0).any():
        raise InputError(f"{path}: column 't' must increase strictly")
    return a[:, 0], a[:, 1], a[:, 2]


def _fit_track(track: str, differential: float | None, output: Output) -> int:
    """The fit of one recorded run (``--track``)."""
    t, x, y = _read_track(track)
    f = fit_circle(t, x, y)
    m = {"radius_m": f.radius[0], "period_s": f.period[0], "turn_rate_radps": f.turn_rate[0],
         "observed_speed_mps": f.speed[0], "center_m": f.center[0], "fit_rms_residual_m": f.rms_residual[0],
         "samples": len(t)}
    if differential is not None:
        m["effective_width_m"] = abs(differential) / abs(f.turn_rate[0])
    output.add_metrics(m, section="track")
    print(format_table([(k, v if not isinstance(v, np.ndarray) else np.array2string(v, precision=4))
                        for k, v in m.items()], ("track fit", "value")))
    from ..analysis.control_figures import track_fit_figure
    output.save_figure(track_fit_figure(t, x, y, f), "track_fit")
    return 0


def _grid(values, default, flag) -> tuple[float, ...]:
    """A circle test's speeds or differentials: the default grid, or positive values given."""
    if values is None:
        return default
    vals = tuple(float(v) for v in values)
    if not vals:
        raise InputError(f"{flag}: give at least one value")
    for v in vals:
        _check_positive(v, flag)
    return vals


def run_circle_test(*, out=None, seed: int = 1, runs: int = 3, rate_hz: float = 20.0, noise_mm: float = 0.5,
                    model: str = "slip", width_m: float | None = None, track: str | None = None,
                    differential: float | None = None, robot: str | None = None, speeds=None,
                    differentials=None, turns: float = 1.2, robot_spec=None, positioning: str = "odometry",
                    transport=None, rover: int = 1, room: str | None = "default") -> int:
    """Circle test of 2.3.2: simulated, or with ``robot`` driven on a robot (a ``--robot`` spec;
    its odometry recorded and fitted, :func:`roverbed.experiments.drive.drive_circles`), or with
    ``track`` the fit of one recorded run. ``speeds``, ``differentials`` (m/s) replace the default
    grid; a robot's runs last ``turns`` turns, its driver set up by ``robot_spec``. ``positioning``
    what a robot's runs are fitted to: "odometry" (its own), "sim" (the world's iGPS fixes of
    rover ``rover``) or "zenoh:KEY" (an external source's fixes, checked as the rover checks them,
    on the floor of ``room``), the last two over ``transport``'s network."""
    output = Output(out)
    if track is not None:
        if robot is not None:
            raise InputError("circle-test: give --track TRACK.csv or --robot ROBOT, not both")
        return _fit_track(track, differential, output)
    if not 1 <= runs <= 100:
        raise InputError(f"--runs: expected 1 to 100 runs per pair, got {runs}")
    if positioning != "odometry" and robot is None:
        raise InputError(f"--positioning {positioning}: only with --robot (the simulated test has its own track)")
    speeds = _grid(speeds, CIRCLE_SPEEDS, "--speeds")
    differentials = _grid(differentials, CIRCLE_DIFFERENTIALS, "--differentials")
    if robot is not None:
        if not (np.isfinite(turns) and 0.1 <= turns <= 5):
            raise InputError(f"--turns: expected turns in [0.1, 5], got {turns!r}")
        from .drive import drive_circles
        with _positioning_source(positioning, transport, rover, room) as source:
            speed_cmd, dv_cmd, fit, code = drive_circles(robot, speeds, differentials, runs=runs, turns=turns,
                                                         out=out, robot_spec=robot_spec, positioning=source)
        if fit is None:
            return code
        test = CircleTest(speed_cmd, dv_cmd, np.empty(0), np.empty((dv_cmd.size, 0)), np.empty((dv_cmd.size, 0)),
                          np.full(dv_cmd.size, np.nan))
        what = ("the robot's odometry (its wheel-speed loop, not the ground's slip)" if positioning == "odometry"
                else f"the fixes of {positioning} (the ground's track)")
        title = f"Circle test on {robot}: {dv_cmd.size} runs of {turns:g} turns, fitted to {what}"
        _circle_report(output, test, fit, title, {"robot": robot, "source": positioning, "turns": turns})
        return code
    _check_within(rate_hz, "--rate", 0, MAX_RATE_HZ, "Hz")
    if not (np.isfinite(noise_mm) and 0 <= noise_mm <= 1000):
        raise InputError(f"--noise-mm: expected a number in [0, 1000] mm, got {noise_mm!r}")
    if model == "plain":
        vehicle = SkidSteer(slip=False, width_m=_check_positive(width_m, "--width") if width_m is not None else None)
    else:
        vehicle = SkidSteer(model=model)
    rng = np.random.default_rng(seed)
    test = simulate_circle_test(vehicle, speeds, differentials, runs=runs, rate_hz=rate_hz,
                                position_noise_m=noise_mm * MM, rng=rng)
    fit = fit_circle(np.broadcast_to(test.t, test.x.shape), test.x, test.y)
    title = (f"Circle test: {len(speeds) * len(differentials)} pairs of V and ΔV, {runs} runs each, "
             f"{rate_hz:g} Hz track with {noise_mm:g} mm noise ({vehicle!r})")
    extra = {"vehicle_model": model, "model_mean_width_m": float(np.mean(test.true_width_m))}
    if model == "icr":   # the lateral-friction model's closed form, B (1 + k (l/B)²)
        extra["icr_closed_form_width_m"] = P3AT.icr_width_m
    _circle_report(output, test, fit, title, extra)
    return 0


@contextlib.contextmanager
def _positioning_source(spec: str, transport, rover: int, room):
    """The fixes a robot's circle runs are fitted to (:func:`run_circle_test`): None for its
    odometry, else a positioning source on a bus joined for the test's length."""
    from . import fleet

    if spec == "odometry":
        yield None
        return
    if spec != "sim":
        fleet._check_positioning(spec)
    if not (isinstance(rover, int) and 1 <= rover <= 65535):
        raise InputError(f"--id {rover!r}: expected a rover id in [1, 65535]")
    if transport is None:
        raise InputError(f"--positioning {spec}: needs the network (a transport)")
    from ..drivers.external import ExternalPositioning, FixChecks
    from ..drivers.sim import SimPositioning
    from ..igps.room import resolve_room

    floor = resolve_room(room).floor
    name, _, key = spec.partition(":")
    if name == "zenoh" and floor is None:
        raise InputError(f"--positioning {spec}: the room declares no floor, so fixes off it cannot be refused; "
                         "give --room with a floor")
    with fleet._bus(transport, (rover,)) as bus:
        source = (SimPositioning(bus, rover) if name == "sim"
                  else ExternalPositioning(bus, key, FixChecks(floor=floor), rover=rover))
        try:
            yield source
        finally:
            source.close()


def _circle_report(output: Output, test: CircleTest, fit, title: str, extra: dict) -> None:
    """The circle test's table, identification, metrics and figure, for simulated and robot runs."""
    width = identify_width(test.differential, fit.turn_rate)
    nominal = P3AT.slip_ref_speed_mps
    if np.isclose(test.speed_cmd, nominal).any():
        dv, vo, w, l_rule = thesis_width(test.speed_cmd, test.differential, fit.speed, fit.turn_rate, nominal)
    else:
        dv = vo = w = l_rule = float("nan")
    summary = summarize_circle_test(test, fit)
    _rule(title)
    rows = [(v, d * 1e3, r, p, om, vv, d / om) for v, d, r, p, om, vv in
            zip(summary["speed_cmd"], summary["differential"], summary["radius"], summary["period"],
                summary["turn_rate"], summary["observed_speed"])]
    print(format_table(rows, ("V m/s", "ΔV mm/s", "R m", "T s", "ω rad/s", "V' m/s", "ΔV/ω m")))
    metrics = {
        "runs": int(test.speed_cmd.size), "pairs": len(rows), **extra,
        "inverse_width_lsq_per_m": width.inverse_width_per_m, "inverse_width_lsq_std_per_m": width.inverse_width_std_per_m,
        "effective_width_lsq_m": width.width_m, "turn_rate_residual_std_radps": width.residual_std_radps,
        "thesis_rule_differential_mps": dv, "thesis_rule_observed_speed_mps": vo, "thesis_rule_turn_rate_radps": w,
        "effective_width_thesis_rule_m": l_rule, "thesis_inverse_width_per_m": 257.0 / 150.0,
        "track_width_m": P3AT.track_width_m,
        "fit_rms_residual_max_m": float(fit.rms_residual.max()),
        "per_pair": {k: v for k, v in summary.items()},
    }
    output.add_metrics(metrics, section="circle_test")
    print()
    print(format_table([
        ("1/L, least squares over all runs", f"{width.inverse_width_per_m:.4f} ± {width.inverse_width_std_per_m:.4f} 1/m",
         f"L = {width.width_m:.4f} m"),
        (f"thesis rule (V = {nominal:g}, V' closest)",
         f"ΔV = {dv * 1e3:.0f} mm/s, V' = {vo:.4f} m/s" if np.isfinite(l_rule) else f"no run at V = {nominal:g}",
         f"L = {l_rule:.4f} m"),
        ("thesis (eq. 2.23)", f"{257 / 150:.4f} 1/m", f"L = {THESIS_WIDTH:.4f} m"),
        ("measured track width", "", f"L = {P3AT.track_width_m:.2f} m"),
    ], ("identification", "value", "width")))
    from ..analysis.control_figures import circle_test_figure
    output.save_figure(circle_test_figure(test, fit, summary, width), "circle_test")


# ---------------------------------------------------------------------------------------------
# root locus (Figure 2-13)

def _check_design(width_m: float, speed_mps: float, pole: float) -> tuple[float, float]:
    """The design inputs checked: (L, V); the pole within a mission's ``design_poles`` bounds,
    the width and speed within a mission's (a width to 5 m, the P3-AT's wheel speed)."""
    from ..schema.mission import MAX_POLE_RAD_S, MIN_POLE_RAD_S

    L = _check_within(width_m, "--width", 0, 5.0, "m")
    V = _check_within(speed_mps, "--speed", 0, P3AT.max_wheel_speed_mps, "m/s")
    if not (np.isfinite(pole) and -MAX_POLE_RAD_S <= pole <= -MIN_POLE_RAD_S):
        raise InputError(f"--pole: expected a pole in [{-MAX_POLE_RAD_S:g}, {-MIN_POLE_RAD_S:g}] rad/s, got {pole!r}")
    return L, V


def run_root_locus(*, out=None, width_m: float = THESIS_WIDTH, speed_mps: float = P3AT.nominal_speed_mps, alpha: float = 0.5,
                   pole: float = -1.0) -> int:
    L, V = _check_design(width_m, speed_mps, pole)
    a = _check_within(alpha, "--alpha", 0, 20.0, "rad/s")
    output = Output(out)
    g = design_pd([pole, pole], L, V)
    kv = np.concatenate([np.linspace(0, 4 * a * L / V, 200), np.geomspace(4 * a * L / V, 200 * L / V, 200)[1:]])
    poles = root_locus(L, V, a, kv)
    kv_rejoin = 4 * a * L / V
    _rule(f"Root locus of V/(L s²) · K_v (s + α): L = {L:.4f} m, V = {V:g} m/s, α = {a:g}")
    rows = [("double pole at", f"{pole:g} rad/s"), ("K_v", f"{g.kv:.4f}"), ("K_p = α K_v", f"{g.kp:.4f}"),
            ("α from the poles", f"{g.alpha:.4f}"), ("thesis K_v (L = 0.60 m)", f"{design_pd([pole, pole], 0.6, V).kv:.4f}"),
            (f"rejoin point (α = {a:g})", f"s = {-2 * a:g} at K_v = {kv_rejoin:.4f}")]
    disc = {}
    for hz in LOOP_RATES_HZ:
        z = discrete_closed_loop_poles(g, L, V, 1 / hz)
        gd = design_pd_discrete([pole, pole], L, V, 1 / hz)
        disc[f"{hz:g}hz"] = {"z_poles_continuous_gains": _complex(z),
                             "s_equivalent_poles_continuous_gains": _complex(np.log(z.astype(complex)) * hz),
                             "kv_discrete_design": gd.kv, "alpha_discrete_design": gd.alpha}
        rows.append((f"{hz:g} Hz loop, continuous gains: s-equivalent poles",
                     ", ".join(f"{s.real:.3f}{s.imag:+.3f}j" for s in np.log(z.astype(complex)) * hz)))
        rows.append((f"{hz:g} Hz loop, gains for z = e^(p dt)", f"K_v = {gd.kv:.4f}, α = {gd.alpha:.4f}"))
    print(format_table(rows, ("design", "value")))
    output.add_metrics({"width_m": L, "speed_mps": V, "alpha": a, "design_pole_radps": pole, "kv": g.kv, "kp": g.kp,
                        "alpha_from_poles": g.alpha, "closed_loop_poles": _complex(closed_loop_poles(g, L, V)),
                        "kv_thesis_width_0p6": design_pd([pole, pole], 0.6, V).kv,
                        "rejoin_point_radps": -2 * a, "kv_at_rejoin": kv_rejoin, "discrete": disc}, section="root_locus")
    from ..analysis.control_figures import root_locus_figure
    output.save_figure(root_locus_figure(kv, poles, g, closed_loop_poles(g, L, V) if abs(g.alpha - a) < 1e-9 else None,
                                         L, V, a), "root_locus")
    return 0


# ---------------------------------------------------------------------------------------------
# step response (Figure 2-14)

def _response_metrics(t, y, final, scale):
    """overshoot (fraction of the change), 2 % and 5 % settling (bands relative to the change)."""
    change = abs(final - y[0]) if scale is None else scale
    beyond = (y - final) if final > y[0] else (final - y)
    over = max(0.0, float(beyond.max()) / change)
    return {"overshoot_fraction": over, "peak_time_s": float(t[np.argmax(beyond)]) if over > 0 else float("nan"),
            "settling_time_2pct_s": settling_time(t, y, final=final, band=0.02 * change),
            "settling_time_5pct_s": settling_time(t, y, final=final, band=0.05 * change)}


def run_step(*, out=None, width_m: float = THESIS_WIDTH, speed_mps: float = P3AT.nominal_speed_mps, pole: float = -1.0) -> int:
    L, V = _check_design(width_m, speed_mps, pole)
    output = Output(out)
    g = design_pd([pole, pole], L, V)
    t = np.linspace(0.0, 12.0, 2401)
    y = step_response(g, L, V, t)
    m = _response_metrics(t, y, 1.0, None)
    m["rule_4_over_sigma_s"] = 4.0 / -pole
    offsets = {"continuous": initial_condition_response(g, L, V, t)}
    for hz in LOOP_RATES_HZ:
        offsets[f"{hz:g} Hz, continuous gains"] = initial_condition_response(g, L, V, t, dt=1 / hz)
        offsets[f"{hz:g} Hz, sampled design"] = initial_condition_response(design_pd_discrete([pole, pole], L, V, 1 / hz),
                                                                          L, V, t, dt=1 / hz)
    _rule(f"Closed-loop responses, double pole at {pole:g} rad/s (K_v = {g.kv:.4f}, α = {g.alpha:g}), "
          f"L = {L:.4f} m, V = {V:g} m/s")
    rows = [("step of the commanded cross-track (Fig. 2-14)", m["overshoot_fraction"] * 100, m["peak_time_s"],
             m["settling_time_2pct_s"], m["settling_time_5pct_s"])]
    om = {}
    for name, yy in offsets.items():
        mm = _response_metrics(t, yy, 0.0, 1.0)
        om[name] = mm
        rows.append((f"1 m sideways offset, {name}", mm["overshoot_fraction"] * 100, mm["peak_time_s"],
                     mm["settling_time_2pct_s"], mm["settling_time_5pct_s"]))
    print(format_table(rows, ("response", "overshoot %", "peak s", "settle 2 % s", "settle 5 % s")))
    print(f"4/σ rule: {4.0 / -pole:.3g} s (the thesis's \"about 4 seconds\"); bands are relative to the change.")
    output.add_metrics({"width_m": L, "speed_mps": V, "kv": g.kv, "alpha": g.alpha, "step": m,
                        "offset": om, "band_note": "settling bands 2 % and 5 % of the change"}, section="step")
    from ..analysis.control_figures import step_figure
    output.save_figure(step_figure(t, y, offsets, g, L, V), "step")
    return 0


# ---------------------------------------------------------------------------------------------
# width mismatch (Figures 2-10, 2-11)

def _line_transient(vehicle, cfg, start_deg, rng, duration=25.0, loop_hz=20.0):
    plan = Plan.from_lists([[(20.0, 0.0)]])
    run = run_closed_loop(vehicle, cfg, plan, [[0.0, 0.0, start_deg * DEG]], duration_s=duration, loop_hz=loop_hz,
                          rng=rng)
    d = run.cross_track[:, 0]
    t = run.t[1:]
    sign = np.sign(start_deg)
    return run, {"settling_time_1cm_s": settling_time(t, d, final=0.0, band=0.01),
                 "crosstrack_max_m": float(np.abs(d).max()),
                 "overshoot_m": float(max(0.0, -(sign * d).min())),
                 "crosstrack_rms_m": float(np.sqrt(np.mean(d * d)))}


def run_width(*, out=None, speed_mps: float = P3AT.nominal_speed_mps, pole: float = -1.0, seed: int = 1) -> int:
    _, V = _check_design(THESIS_WIDTH, speed_mps, pole)
    output = Output(out)
    t = np.linspace(0.0, 20.0, 4001)
    cases = [("designed 0.584, plant 0.584", THESIS_WIDTH, THESIS_WIDTH),
             ("designed 0.584, plant 0.40", THESIS_WIDTH, 0.4),
             ("designed 0.40, plant 0.584", 0.4, THESIS_WIDTH)]
    rows, metrics, curves, paths = [], {}, {}, {}
    for name, l_design, l_plant in cases:
        g = design_pd([pole, pole], l_design, V)
        p = closed_loop_poles(g, l_plant, V)
        sigma = -p.real.max()
        y = step_response(g, l_plant, V, t)
        ms = _response_metrics(t, y, 1.0, None)
        rng = np.random.default_rng(seed)
        run, mt = _line_transient(SkidSteer(slip=False, width_m=l_plant, disturbance=True),
                                  ControllerConfig(kv=g.kv, tau_s=g.tau_s, speed_mps=V), 45.0, rng)
        key = name.replace(" ", "_").replace(",", "").replace(".", "p")
        metrics[key] = {"design_width_m": l_design, "plant_width_m": l_plant, "kv": g.kv, "closed_loop_poles": _complex(p),
                        "rule_4_over_sigma_s": 4 / sigma, "step": ms, "line_45deg_true_state": mt}
        curves[name] = y
        paths[name] = run.pose[:, 0, :2]
        rows.append((name, g.kv, ", ".join(f"{s.real:.3f}{s.imag:+.3f}j" for s in p), 4 / sigma,
                     ms["settling_time_2pct_s"], ms["overshoot_fraction"] * 100, mt["settling_time_1cm_s"],
                     mt["overshoot_m"] * 100))
    _rule(f"Width mismatch (Figures 2-10/2-11): poles at {pole:g} rad/s by design, V = {V:g} m/s")
    print(format_table(rows, ("case", "K_v", "closed-loop poles", "4/σ s", "step 2 % s", "step over %",
                              "45° line 1 cm s", "45° overshoot cm")))
    print("Step: unit step of the commanded cross-track, 2 % band. 45° line: true state, plain model of the plant "
          "width with speed-loop errors, 20 Hz loop, band ±1 cm.")
    output.add_metrics(metrics, section="width")
    from ..analysis.control_figures import width_figure
    output.save_figure(width_figure(t, curves, paths), "width")
    return 0


# ---------------------------------------------------------------------------------------------
# guidance on true state: the proportional algorithm's orbit, ground-track line transients

FAILURE_PLAN = ((2.0, 0.0), (1.8, 0.5), (1.8, 2.5))
"""A plan whose second waypoint, 0.5 m past the first, needs a turn of about 100°: inside the turning
circle of a rover limited to ΔV ≤ 0.25 m/s (radius ≈ 0.6–0.7 m at 0.25 m/s); the third is 2 m on."""
FAILURE_MAX_DIFFERENTIAL = 0.25


def run_guidance(*, out=None, seed: int = 1, duration_s: float = 90.0, loop_hz: float = 20.0) -> int:
    _check_within(duration_s, "--duration", 0, MAX_DURATION_S, "s")
    _check_within(loop_hz, "--rate", 0, MAX_RATE_HZ, "Hz")
    output = Output(out)
    plan = Plan.from_lists([FAILURE_PLAN])
    runs, rows, metrics = {}, [], {}
    for law in ("proportional", "ground_track"):
        cfg = ControllerConfig(law=law, max_differential_mps=FAILURE_MAX_DIFFERENTIAL)
        run = run_closed_loop(SkidSteer(), cfg, plan, [[0.0, 0.0, 0.0]], duration_s=duration_s, loop_hz=loop_hz,
                              rng=np.random.default_rng(seed))
        runs[law] = run
        turns = float((np.unwrap(run.pose[:, 0, 2])[-1] - run.pose[0, 0, 2]) / (2 * np.pi))
        last = run.pose[len(run.t) // 2:, 0, :2]
        dist = np.hypot(*(last - FAILURE_PLAN[1]).T)
        arrived = bool(np.isfinite(run.arrival_time_s[0]))
        stop = float(np.hypot(*(run.pose[-1, 0, :2] - FAILURE_PLAN[-1]))) if arrived else float("nan")
        reached = int(run.target[-1, 0]) + int(arrived)
        metrics[law] = {"arrived": arrived, "arrival_time_s": run.arrival_time_s[0], "waypoints_reached": reached,
                        "turns": turns, "stop_distance_m": stop,
                        "late_distance_to_close_waypoint_min_m": dist.min(),
                        "late_distance_to_close_waypoint_max_m": dist.max(),
                        "saturated_fraction": float(run.saturated.mean())}
        rows.append((law, f"{reached} of {len(FAILURE_PLAN)}", run.arrival_time_s[0], stop, turns, dist.min(),
                     dist.max()))
    _rule(f"Close waypoint needing a ~100° turn ({duration_s:g} s, |ΔV| ≤ {FAILURE_MAX_DIFFERENTIAL} m/s, slip model)")
    print(format_table(rows, ("law", "waypoints", "arrival s", "stop dist m", "turns", "orbit dist min m",
                              "orbit dist max m")))
    print("orbit dist: distance to the close (second) waypoint over the run's second half.")
    trans, trows = {}, []
    for start in (30.0, 45.0):
        for model in ("plain", "slip"):
            vehicle = SkidSteer() if model == "slip" else SkidSteer(slip=False)
            run, m = _line_transient(vehicle, ControllerConfig(), start, np.random.default_rng(seed), loop_hz=loop_hz)
            trans[f"{start:g}deg_{model}"] = m
            runs[f"line {start:g}° ({model})"] = run
            trows.append((f"{start:g}°", model, m["settling_time_1cm_s"], m["overshoot_m"] * 100,
                          m["crosstrack_max_m"] * 100, m["crosstrack_rms_m"] * 100))
    _rule("Ground-track line transients on true state (thesis: settling about 4.0 s and 4.1 s)")
    print(format_table(trows, ("start", "vehicle", "settle ±1 cm s", "overshoot cm", "max |d| cm", "rms d cm")))
    metrics["line_transients"] = trans
    metrics["band_note"] = "settling_time_1cm_s: cross-track within ±1 cm for good; 20 Hz loop on true state"
    output.add_metrics(metrics, section="guidance")
    from ..analysis.control_figures import guidance_figure
    output.save_figure(guidance_figure(runs, FAILURE_PLAN), "guidance")
    return 0
