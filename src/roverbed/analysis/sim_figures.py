"""Figures of simulated (or recorded) rover runs, drawn from the run log: the x–y track with its
waypoints (Figures 3-3, 3-5, 3-7, 3-9, 3-10), the velocity against time (Figures 3-4, 3-6, 3-8),
the cross-track error against time within the settling band (the transient the thesis's settling
times are read from), and, for a vehicle that leaves the floor, its altitude against time."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from ..runlog import RunLog

__all__ = ["track_figure", "velocity_figure", "crosstrack_figure", "crosstrack_series", "altitude_figure",
           "has_altitude"]


def _title(log: RunLog) -> str:
    run = log.messages.get("/run", [{}])[0]
    return str(run.get("name", log.path.stem))


def track_figure(log: RunLog) -> Figure:
    """x–y paths of every rover: estimated positions (dots, as the thesis plots them), the true
    path (line), the waypoints (circles), the waypoints of re-plans (``/planner/update``, squares)
    and the starts (triangles)."""
    fig = Figure(figsize=(6.4, 5.6))
    ax = fig.subplots()
    plan = log.messages["/rover/plan"][0]
    truth = log.table("/rover/truth", ["time", "x", "y"])
    est = log.table("/rover/estimate", ["time", "x", "y"]) if "/rover/estimate" in log.messages else None
    wp = np.asarray(plan["waypoints"], dtype=float)
    count = np.asarray(plan["count"], dtype=int)
    colors = ["tab:blue", "tab:green", "tab:red", "tab:purple", "tab:orange"]
    replans: dict[int, list] = {}
    for u in log.messages.get("/planner/update", []):
        replans.setdefault(u["rover"], []).append(u)
    show = min(len(plan["rover"]), 20)
    for i in range(show):  # a view of at most 20 rovers, not a computation
        c = colors[i % len(colors)]
        rid = plan["rover"][i]
        ax.plot(truth["x"][:, i], truth["y"][:, i], "-", lw=0.8, color=c, alpha=0.6, label=f"rover {rid} true")
        if est is not None:
            ok = np.isfinite(est["x"][:, i])
            ax.plot(est["x"][ok, i], est["y"][ok, i], ".", ms=2.5, color=c, label=f"rover {rid} estimate")
        ax.plot(wp[i, :count[i], 0], wp[i, :count[i], 1], "o", ms=9, mfc="none", mec=c)
        for u in replans.get(rid, ()):
            w = np.asarray(u["waypoints"], dtype=float).reshape(-1, 2)
            ax.plot(w[:, 0], w[:, 1], "s", ms=8, mfc="none", mec=c)
        ax.plot([plan["start_x"][i]], [plan["start_y"][i]], "^", ms=8, color=c)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="best")
    ax.set_title(f"{_title(log)}: paths (waypoints ○{', re-planned □' if replans else ''}, starts ▲)")
    return fig


def velocity_figure(log: RunLog) -> Figure:
    """Estimated velocity (x, y) against time, beside the velocity differenced from consecutive
    estimated positions (as Figures 3-4/3-6/3-8 plot it), for the first rover."""
    fig = Figure(figsize=(8, 4.2))
    ax = fig.subplots()
    est = log.table("/rover/estimate", ["time", "x", "y", "vx", "vy"])
    ok = np.isfinite(est["time"][:, 0])
    t = est["time"][ok, 0]
    ax.plot(t, est["vx"][ok, 0], "-", lw=1.0, color="tab:blue", label="$\\hat v_x$ estimated")
    ax.plot(t, est["vy"][ok, 0], "-", lw=1.0, color="tab:green", label="$\\hat v_y$ estimated")
    if t.size > 1:
        dt = np.diff(t)
        ax.plot(t[1:], np.diff(est["x"][ok, 0]) / dt, ".", ms=2, color="tab:blue", alpha=0.5,
                label="$\\Delta \\hat x / \\Delta t$")
        ax.plot(t[1:], np.diff(est["y"][ok, 0]) / dt, ".", ms=2, color="tab:green", alpha=0.5,
                label="$\\Delta \\hat y / \\Delta t$")
    ax.plot(t, np.hypot(est["vx"][ok, 0], est["vy"][ok, 0]), "-", lw=0.8, color="k", alpha=0.6, label="speed")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("velocity (m/s)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="best", ncol=2)
    ax.set_title(f"{_title(log)}: velocity of rover {log.messages['/rover/plan'][0]['rover'][0]}")
    return fig


def crosstrack_series(log: RunLog, i: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(t, d, leg_starts)`` of rover row ``i``: the times (s) of its ticks while it drove, its
    cross-track error there (m, positive left of the leg), and the times at which it began a new leg
    (the waypoint it drives to changed)."""
    cmd = log.table("/rover/command", ["time", "cross_track", "target"])
    t, d, target = cmd["time"][:, i], cmd["cross_track"][:, i], cmd["target"][:, i]
    ok = np.isfinite(t) & np.isfinite(d)
    t, d, target = t[ok], d[ok], target[ok]
    return t, d, t[1:][np.diff(target) != 0]


def crosstrack_figure(log: RunLog, band_m: float = 0.01) -> Figure:
    """Cross-track error against time of the first rover (both, for a run of two), in mm, with the
    settling band ``±band_m`` shaded and each new leg marked: the figure a settling time is read
    from."""
    fig = Figure(figsize=(8, 4.0))
    ax = fig.subplots()
    plan = log.messages["/rover/plan"][0]
    colors = ["tab:blue", "tab:red"]
    for i in range(min(len(plan["rover"]), 2)):
        t, d, legs = crosstrack_series(log, i)
        ax.plot(t, d * 1000.0, "-", lw=1.0, color=colors[i], label=f"rover {plan['rover'][i]}")
        for tl in legs:
            ax.axvline(tl, color=colors[i], lw=0.6, ls=":", alpha=0.7)
    ax.axhspan(-band_m * 1000.0, band_m * 1000.0, color="tab:green", alpha=0.15,
               label=f"settling band ±{band_m * 100:g} cm")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("cross-track error (mm, + left of the leg)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="best")
    ax.set_title(f"{_title(log)}: cross-track error (dotted: a new leg begins)")
    return fig


def has_altitude(log: RunLog) -> bool:
    """True when the log's truth carries altitudes (``z``: a vehicle that leaves the floor)."""
    msgs = log.messages.get("/rover/truth") or []
    return bool(msgs) and all("z" in m for m in msgs)


def altitude_figure(log: RunLog) -> Figure:
    """True altitude of every rover (at most 20) against time, with the set points the run's laws
    held (:func:`roverbed.analysis.metrics.altitude_set_point`) where they name one."""
    from .metrics import altitude_set_point

    fig = Figure(figsize=(8, 4.2))
    ax = fig.subplots()
    truth = log.table("/rover/truth", ["time", "z"])
    plan = log.messages["/rover/plan"][0]
    colors = ["tab:blue", "tab:green", "tab:red", "tab:purple", "tab:orange"]
    for i in range(min(len(plan["rover"]), 20)):  # a view of at most 20 rovers, not a computation
        ok = np.isfinite(truth["time"][:, i])
        ax.plot(truth["time"][ok, i], truth["z"][ok, i], "-", lw=1.0, color=colors[i % len(colors)],
                label=f"rover {plan['rover'][i]} true")
    for h in np.unique(altitude_set_point(log)):
        if np.isfinite(h):
            ax.axhline(h, color="k", lw=0.8, ls="--", label=f"set point {h:g} m")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("altitude z (m)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="best")
    ax.set_title(f"{_title(log)}: altitude")
    return fig
