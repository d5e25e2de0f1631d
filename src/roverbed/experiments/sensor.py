"""Reproductions of the thesis's sensor experiments (1.1.4–1.1.5) and the sensor commands.

Each experiment is a function returning its data and metrics; ``run_*`` wrap them for the command
line (a printed summary, ``metrics.json`` and PNG figures with ``--out``).
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

from .._output import Output, format_table
from .._validate import InputError
from ..igps.budget import TABLE_1_1, position_error, rss_totals
from ..igps.fix import FixStatus, solve_fixes
from ..igps.measurements import format_fixes, read_measurements, write_measurements
from ..igps.receiver import MAX_RATE_HZ, MIN_RATE_HZ, ReceiverConfig, SimulatedReceivers
from ..igps.room import Room, resolve_room, shipped_room
from ..schema.mission import SensorSpec
from ..units import ARCSEC, MM

__all__ = ["SCATTER_POINT", "SCATTER_RATES_HZ", "scatter", "distance_test", "budget_report", "run_scatter", "run_distance",
           "run_budget", "run_solve", "run_simulate"]

SCATTER_POINT = (15.0, 1.5, 0.4)
"""Where the default room's stationary scatter is taken: beyond transmitter 2 on the baseline's side,
where the two rays cross at a shallow angle (≈ 13°) — an error ellipse elongated along x as in Figure 1-2."""

THESIS_SCATTER = {2: (0.536, 0.113), 5: (0.5848, 0.1254), 10: (0.565, 0.127)}
"""Figure 1-2 and 1.1.5: standard deviations (x, y) in mm at 2, 5 and 10 Hz."""

RECEIVER_HEIGHT_M = SensorSpec().height_m


def _room(room: Room | str | None) -> Room:
    return room if isinstance(room, Room) else resolve_room(room)


def default_point(room: Room) -> np.ndarray:
    """The scatter point of a room: :data:`SCATTER_POINT` in the default room, else the floor's centre."""
    if room.name == "thesis":
        return np.array(SCATTER_POINT)
    if room.floor is not None:
        (x0, x1), (y0, y1) = room.floor
        return np.array([(x0 + x1) / 2, (y0 + y1) / 2, RECEIVER_HEIGHT_M])
    c = room.positions.mean(axis=0)
    return np.array([c[0], c[1], RECEIVER_HEIGHT_M])


def _static_samples(room: Room, point: np.ndarray, rate: float, duration: float, rng: np.random.Generator,
                    budget=TABLE_1_1):
    rx = SimulatedReceivers(room, ReceiverConfig(rate_hz=rate, budget=budget), 1, rng)
    t = rx.sample_times(0.0, duration)
    return rx.track(t, np.broadcast_to(point, (1, t.size, 3)))


MAX_SCATTER_S = 3600.0
"""The longest stationary scatter, s of sampling per rate (an hour: 36,000 fixes at 10 Hz)."""


SCATTER_RATES_HZ = (2.0, 5.0, 10.0)
"""The stationary scatter's sample rates (Figure 1-2 and 1.1.5)."""


def scatter(room: Room, point: np.ndarray, *, rates=SCATTER_RATES_HZ, duration: float = 60.0,
            seed: int = 1, budget=TABLE_1_1) -> dict:
    """Stationary scatter (Figure 1-2): a still receiver sampling for ``duration`` at each rate,
    with the error budget ``budget`` (Table 1.1's rows by default).

    Each rate of :data:`SCATTER_RATES_HZ` draws from its own stream of ``seed`` whichever rates are
    asked for (one rate alone gives the same samples as in the full scatter). Metrics per rate: standard deviations per axis (mm), ``max_spread_mm`` (the largest full width,
    max − min, of the scatter along x, y or z), the fraction of samples with a fix.
    """
    if not 0 < duration <= MAX_SCATTER_S:  # NaN too
        raise InputError(f"--duration must be within (0, {MAX_SCATTER_S:g}] s, got {duration:g}")
    point = np.asarray(point, dtype=float)
    by_rate = {}
    data = {}
    for i, rate in enumerate(rates):
        k = SCATTER_RATES_HZ.index(rate) if rate in SCATTER_RATES_HZ else len(SCATTER_RATES_HZ) + i
        rng = np.random.default_rng([seed, k])
        s = _static_samples(room, point, rate, duration, rng, budget)
        ok = s.ok[0]
        p = s.position[0, ok]
        if p.shape[0] < 2:
            raise InputError(f"no fixes at ({point[0]:g}, {point[1]:g}, {point[2]:g}) in room '{room.name}': "
                             f"fewer than two transmitters see it")
        std = p.std(axis=0, ddof=1) / MM
        spread = (p.max(axis=0) - p.min(axis=0)).max() / MM
        by_rate[f"{rate:g}"] = {"std_x_mm": std[0], "std_y_mm": std[1], "std_z_mm": std[2],
                                "max_spread_mm": spread, "fix_fraction": ok.mean(), "samples": int(ok.size),
                                "mean_offset_mm": float(np.linalg.norm(p.mean(axis=0) - point) / MM)}
        data[rate] = p
    main = by_rate.get("5", next(iter(by_rate.values())))
    metrics = {k: main[k] for k in ("std_x_mm", "std_y_mm", "std_z_mm", "max_spread_mm")}
    metrics["point_m"] = point.tolist()
    metrics["by_rate_hz"] = by_rate
    if room.name == "thesis":
        metrics["thesis"] = {f"{r}": {"std_x_mm": v[0], "std_y_mm": v[1]} for r, v in THESIS_SCATTER.items()}
        metrics["thesis"]["max_spread_mm"] = 3.2
    return {"metrics": metrics, "positions": data, "point": point}


DISTANCE_LENGTHS_M = (0.2, 0.5, 1.0)
DISTANCE_LINE_ANGLES_DEG = (0.0, 45.0, 90.0)
DISTANCE_START = (8.0, 5.0)
HAND_MEASUREMENT_MM = 1.0
"""Standard uncertainty of the reference distances "measured out by hand on the floor" (1.1.5)."""
PLACEMENT_MM = 0.7
"""Standard uncertainty, per horizontal axis, of setting the receiver over a floor mark by hand."""


def distance_test(room: Room, *, seed: int = 1, trials: int = 3, rate: float = 5.0, dwell_s: float = 0.2,
                  start: tuple[float, float] | None = None, hand_measurement_mm: float = HAND_MEASUREMENT_MM,
                  placement_mm: float = PLACEMENT_MM) -> dict:
    """The distance test of 1.1.5: 20 cm, 50 cm and 1 m along three lines at 0°, 45° and 90° to the
    transmitters' baseline, ``trials`` times each.

    Each point is recorded as the mean of the fixes in ``dwell_s`` at ``rate`` (by default one
    sample, the receiver's reading of the mark). As in the thesis the reference is the distance
    between two marks measured by hand (standard uncertainty :data:`HAND_MEASUREMENT_MM`), and the
    receiver is set over each mark by hand (:data:`PLACEMENT_MM` per horizontal axis; both are
    assumed sizes, ``hand_measurement_mm`` and ``placement_mm`` to vary them):
    ``mean_error_mm`` compares the iGPS distance with that hand-measured reference, as the thesis
    did; ``mean_error_vs_truth_mm`` compares it with the true distance between the receiver's
    positions (the iGPS's own share).
    """
    for name, v in (("hand_measurement_mm", hand_measurement_mm), ("placement_mm", placement_mm)):
        if not (np.isfinite(v) and v >= 0):
            raise ValueError(f"`{name}` must be a non-negative number, got {v!r}")
    rng = np.random.default_rng(seed)
    rx = SimulatedReceivers(room, ReceiverConfig(rate_hz=rate), 1, rng)
    base = room.positions[1, :2] - room.positions[0, :2]
    base_angle = math.atan2(base[1], base[0])
    if start is None:
        start = DISTANCE_START if room.name == "thesis" else tuple(default_point(room)[:2])
    origin = np.array([start[0], start[1], RECEIVER_HEIGHT_M])
    t_dwell = rx.sample_times(0.0, dwell_s)

    def record(p: np.ndarray) -> np.ndarray:
        s = rx.track(t_dwell, np.broadcast_to(p, (1, t_dwell.size, 3)))
        ok = s.ok[0]
        if not ok.any():
            raise InputError(f"distance test: no fix at ({p[0]:.3g}, {p[1]:.3g}) in room '{room.name}'")
        return s.position[0, ok].mean(axis=0)

    rows = []
    for line, ang in enumerate(DISTANCE_LINE_ANGLES_DEG):
        u = np.array([math.cos(base_angle + math.radians(ang)), math.sin(base_angle + math.radians(ang)), 0.0])
        for length in DISTANCE_LENGTHS_M:
            for trial in range(trials):
                mark_a = origin + 0.05 * rng.normal(size=3) * np.array([1, 1, 0])  # each trial on new marks
                mark_b = mark_a + length * u
                hand = length + rng.normal(0.0, hand_measurement_mm * MM)
                flat = np.array([1.0, 1.0, 0.0]) * placement_mm * MM
                a = mark_a + rng.normal(size=3) * flat
                b = mark_b + rng.normal(size=3) * flat
                measured = float(np.linalg.norm(record(b) - record(a)))
                true = float(np.linalg.norm(b - a))
                rows.append((ang, length, trial, measured, hand, measured - hand, measured - true))
    arr = np.array([r[5] for r in rows]) / MM
    truth = np.array([r[6] for r in rows]) / MM
    metrics = {"mean_error_mm": float(np.abs(arr).mean()), "max_error_mm": float(np.abs(arr).max()),
               "mean_error_vs_truth_mm": float(np.abs(truth).mean()),
               "max_error_vs_truth_mm": float(np.abs(truth).max()),
               "hand_measurement_std_mm": hand_measurement_mm, "placement_std_mm": placement_mm, "tests": len(rows)}
    if room.name == "thesis":
        metrics["thesis"] = {"mean_error_mm": 2.0, "expected_mean_error_mm": 1.0}
    return {"metrics": metrics, "rows": rows}


def budget_report(room: Room, point: np.ndarray, rate: float) -> dict:
    """Table 1.1's totals and the predicted position error at ``point`` for the room and, beside it,
    the four-transmitter room (thesis: 0.12 mm with four transmitters at 10 Hz, about 1 mm with two)."""
    if not MIN_RATE_HZ <= rate <= MAX_RATE_HZ:
        raise InputError(f"--rate must be within [{MIN_RATE_HZ:g}, {MAX_RATE_HZ:g}] Hz, got {rate:g}")
    tot = rss_totals(TABLE_1_1)
    receiver_rows = [e for e in TABLE_1_1 if e.group in ("Receiver calibration", "Other receiver error sources")]
    metrics = {"rss_linear_mm": tot.linear_mm, "rss_linear_receiver_mm": rss_totals(receiver_rows).linear_mm,
               "rss_azimuth_arcsec": tot.azimuth_arcsec, "rss_elevation_arcsec": tot.elevation_arcsec,
               "rss_measurement_arcsec": tot.measurement_arcsec, "rate_hz": rate, "point_m": list(point)}
    errors = {}
    for label, r in ((room.name, room), ("four", shipped_room("four"))):
        pe = position_error(r, point, rate)
        pe_noise = position_error(r, point, rate, kinds=("sample", "averaged"))
        errors[label] = {"transmitters": len(r), "total_mm": float(pe.total_mm),
                         "std_mm": (np.sqrt(np.diag(pe.covariance)) / MM).tolist(),
                         "per_sample_total_mm": float(pe_noise.total_mm)}
    metrics["position_error"] = errors
    maps = []
    for label, r in ((room.name, room), ("four", shipped_room("four"))):
        (x0, x1), (y0, y1) = r.floor if r.floor is not None else ((-1.0, 17.0), (-1.0, 17.0))
        xs = np.linspace(x0, x1, 73)
        ys = np.linspace(y0, y1, 73)
        gx, gy = np.meshgrid(xs, ys)
        grid = np.stack([gx, gy, np.full(gx.shape, point[2])], axis=-1)
        maps.append((label, r, xs, ys, position_error(r, grid, rate).total_mm))
    metrics["thesis"] = {"rss_linear_mm": 0.04, "rss_azimuth_arcsec": 2.99, "rss_elevation_arcsec": 2.37,
                         "rss_measurement_arcsec": 5.07, "total_four_transmitters_10hz_mm": 0.12,
                         "total_two_transmitters_mm": 1.0}
    return {"metrics": metrics, "maps": maps}


# --- command-line wrappers -------------------------------------------------------------------

def _point_arg(room: Room, at) -> np.ndarray:
    return default_point(room) if at is None else np.asarray(at, dtype=float)


def run_scatter(*, room=None, out=None, seed=1, duration=60.0, at=None) -> int:
    from ..analysis import igps_figures

    r = _room(room)
    res = scatter(r, _point_arg(r, at), duration=duration, seed=seed)
    m = res["metrics"]
    rows = []
    for rate, v in m["by_rate_hz"].items():
        th = m.get("thesis", {}).get(rate, {})
        rows.append((f"{rate} Hz", v["std_x_mm"], v["std_y_mm"], v["std_z_mm"], v["max_spread_mm"],
                     th.get("std_x_mm", math.nan), th.get("std_y_mm", math.nan)))
    p = res["point"]
    print(f"Stationary scatter (Figure 1-2), room '{r.name}', receiver at ({p[0]:g}, {p[1]:g}, {p[2]:g}) m, "
          f"{duration:g} s per rate")
    print(format_table(rows, ("rate", "std x mm", "std y mm", "std z mm", "spread mm", "thesis x", "thesis y")))
    o = Output(out)
    o.add_metrics(m, section="stationary_scatter")
    o.save_figure(igps_figures.scatter_figure(res), "fig1-2_stationary_scatter")
    return 0


def run_distance(*, room=None, out=None, seed=1) -> int:
    from ..analysis import igps_figures

    r = _room(room)
    res = distance_test(r, seed=seed)
    m = res["metrics"]
    print(f"Distance test (1.1.5), room '{r.name}': {m['tests']} tests, 20 cm / 50 cm / 1 m along lines at "
          f"0°, 45°, 90° to the baseline")
    print(format_table([("mean |error| vs hand-measured mm", m["mean_error_mm"], m.get("thesis", {}).get("mean_error_mm", "")),
                        ("max |error| vs hand-measured mm", m["max_error_mm"], ""),
                        ("mean |error| vs truth mm", m["mean_error_vs_truth_mm"], ""),
                        ("max |error| vs truth mm", m["max_error_vs_truth_mm"], "")],
                       ("metric", "roverbed", "thesis")))
    o = Output(out)
    o.add_metrics(m, section="distance_test")
    o.save_figure(igps_figures.distance_figure(res), "distance_test")
    return 0


def run_budget(*, room=None, out=None, at=None, rate=10.0) -> int:
    r = _room(room)
    point = _point_arg(r, at)
    res = budget_report(r, point, rate)
    m = res["metrics"]
    rows = [(e.source, e.group, e.linear_mm or "", e.azimuth_arcsec or "", e.elevation_arcsec or "",
             e.measurement_arcsec or "", e.kind) for e in TABLE_1_1]
    rows.append(("Total RSS", "", m["rss_linear_mm"], m["rss_azimuth_arcsec"], m["rss_elevation_arcsec"],
                 m["rss_measurement_arcsec"], ""))
    print("Error budget (Table 1.1); thesis totals 0.04 mm, 2.99″, 2.37″, 5.07″ "
          f"(the receiver rows' linear RSS is {m['rss_linear_receiver_mm']:.3f} mm)")
    print(format_table(rows, ("source", "group", "linear mm", "azimuth ″", "elevation ″", "measurement ″", "kind")))
    print(f"\nPredicted position error at ({point[0]:g}, {point[1]:g}, {point[2]:g}) m, {rate:g} Hz "
          f"(thesis: 0.12 mm with four transmitters at 10 Hz, about 1 mm with two)")
    print(format_table([(k, v["transmitters"], v["total_mm"], v["per_sample_total_mm"])
                        for k, v in m["position_error"].items()],
                       ("room", "transmitters", "total mm", "noise only mm")))
    from ..analysis import igps_figures

    o = Output(out)
    o.add_metrics(m, section="error_budget")
    o.save_figure(igps_figures.budget_map_figure(res["maps"]), "error_budget_map")
    return 0


def run_solve(room: str, measurements: str, *, output: str | None = None, sigma_arcsec: float | None = None) -> int:
    """Fixes from a measurements file, as CSV; the angle noise from the budget unless given."""
    r = resolve_room(room)
    table = read_measurements(measurements, r)
    if sigma_arcsec is not None:
        if not sigma_arcsec > 0:
            raise InputError(f"--sigma-arcsec must be positive, got {sigma_arcsec:g}")
        fixes = solve_fixes(r, table.sweep, sigma=sigma_arcsec * ARCSEC)
    else:
        # first pass for the ranges, then the budget's per-sample covariance at each position
        first = solve_fixes(r, table.sweep, sigma=3.0 * ARCSEC, reject_outliers=True, false_alarm=1e-9)
        fixes = first
        if first.ok.any():
            rate = _rate_estimate(table)
            rx = SimulatedReceivers(r, ReceiverConfig(rate_hz=rate), 1, np.random.default_rng(0))
            from ..igps.budget import sweep_covariance

            pts = np.where(first.ok[:, None], first.position, r.positions.mean(axis=0))
            va, ve, vm = rx.noise_variances(pts, kinds=("static", "sample", "averaged"))
            cov = sweep_covariance(r, pts, va, ve, vm)
            cov = np.where(np.isfinite(cov), cov, np.eye(2) * (3.0 * ARCSEC) ** 2)
            fixes = solve_fixes(r, table.sweep, angle_cov=cov)
    text = format_fixes(r, table.time, table.receiver, fixes)
    if output is None:
        sys.stdout.write(text)
    else:
        try:
            Path(output).write_text(text, encoding="utf-8")
        except OSError as e:
            raise InputError(f"--output {output}: cannot write ({e.strerror})") from None
    counts = {FixStatus(s).name: int(n) for s, n in zip(*np.unique(fixes.status, return_counts=True))}
    print(f"roverbed igps solve: {len(fixes)} fixes from {measurements} ({table.kind}): "
          + ", ".join(f"{k} {v}" for k, v in counts.items()), file=sys.stderr)
    return 0


def _rate_estimate(table) -> float:
    """The receivers' sample rate from the time stamps (median step), clamped to the receiver's range."""
    steps = []
    for name in set(table.receiver):
        t = np.unique(table.time[table.receiver == name])
        if t.size > 1:
            steps.append(np.diff(t))
    if not steps:
        return 20.0
    dt = float(np.median(np.concatenate(steps)))
    return float(np.clip(1.0 / dt if dt > 0 else 20.0, MIN_RATE_HZ, MAX_RATE_HZ))


def run_simulate(*, room=None, at, rate=5.0, duration=10.0, kind="angles", output, seed=1) -> int:
    r = _room(room)
    if not MIN_RATE_HZ <= rate <= MAX_RATE_HZ:
        raise InputError(f"--rate must be within [{MIN_RATE_HZ:g}, {MAX_RATE_HZ:g}] Hz, got {rate:g}")
    if not 0 < duration <= MAX_SCATTER_S:  # NaN too
        raise InputError(f"--duration must be within (0, {MAX_SCATTER_S:g}] s, got {duration:g}")
    rx = SimulatedReceivers(r, ReceiverConfig(rate_hz=rate), 1, np.random.default_rng(seed))
    t = rx.sample_times(0.0, duration)
    point = np.asarray(at, dtype=float)
    sweeps = np.array([rx.measure(point[None]).sweep[0] for _ in t])
    try:
        write_measurements(output, r, t, np.full(t.size, "rx1", dtype=object), sweeps, kind=kind)
    except OSError as e:
        raise InputError(f"--output {output}: cannot write ({e.strerror})") from None
    print(f"wrote {t.size} samples of receiver rx1 at ({point[0]:g}, {point[1]:g}, {point[2]:g}) to {output}",
          file=sys.stderr)
    return 0
