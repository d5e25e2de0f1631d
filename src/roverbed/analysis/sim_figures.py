"""Figures of simulated (or recorded) rover runs, drawn from the run log: the x–y track with its
waypoints (Figures 3-3, 3-5, 3-7, 3-9, 3-10), the velocity against time (Figures 3-4, 3-6, 3-8),
the cross-track error against time within the settling band (the transient the thesis's settling
times are read from), and, for a vehicle that leaves the floor, its altitude against time."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from ..runlog import RunLog

__all__ = ["track_figure", "velocity_figure", "crosstrack_figure", "crosstrack_series", "altitude_figure",
           "has_altitude", "rover_colors", "LEGEND_ROVERS"]

LEGEND_ROVERS = 8
"""Up to this many rovers a figure names each in its legend; beyond, a colour bar does."""

_PALETTE = ["tab:blue", "tab:green", "tab:red", "tab:purple", "tab:orange", "tab:brown", "tab:pink", "tab:gray",
            "tab:olive", "tab:cyan"]  # tab10, blue and green first as the thesis drew its two rovers
_MARKERS = [".", "x", "+", "1", "2", "3", "4", "|"]
_SHOWN = 20  # a view of at most 20 rovers, not a computation


def _title(log: RunLog) -> str:
    run = log.messages.get("/run", [{}])[0]
    return str(run.get("name", log.path.stem))


def rover_colors(n: int) -> list:
    """``n`` distinct colours, one a rover: tab10 up to 10, tab20 up to 20, a continuous colormap
    (viridis) beyond."""
    from matplotlib import colormaps

    if n <= len(_PALETTE):
        return _PALETTE[:n]
    if n <= 20:
        return [colormaps["tab20"](k) for k in range(n)]
    return [colormaps["viridis"](k / (n - 1)) for k in range(n)]


def _rover_key(fig: Figure, ax, ids, colors, handles) -> None:
    """Name the rovers: a legend outside the axes (one entry a rover) for up to
    :data:`LEGEND_ROVERS`, else a colour bar labelled by rover id; ``handles`` (the styles' legend
    entries) go in the legend either way."""
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import BoundaryNorm, ListedColormap

    if len(ids) > LEGEND_ROVERS:
        n = len(ids)
        sm = ScalarMappable(norm=BoundaryNorm(np.arange(n + 1) - 0.5, n), cmap=ListedColormap(colors))
        bar = fig.colorbar(sm, ax=ax, fraction=0.05, pad=0.02)
        step = max(1, n // 10)
        bar.set_ticks(np.arange(0, n, step))
        bar.set_ticklabels([str(ids[k]) for k in range(0, n, step)])
        bar.set_label(f"rover ({ids[0]}–{ids[-1]})")
        if handles:
            ax.legend(handles=handles, fontsize=7, loc="best")
    else:
        ax.legend(handles=handles, fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)


def _first_leg_frame(plan, i: int):
    """(origin, unit vector) of rover row ``i``'s first leg, from its start to its first waypoint."""
    a = np.array([plan["start_x"][i], plan["start_y"][i]], dtype=float)
    b = np.asarray(plan["waypoints"], dtype=float)[i, 0]
    u = b - a
    n = float(np.hypot(*u))
    return a, (u / n if n > 0 else np.array([1.0, 0.0]))


def track_figure(log: RunLog, band_m: float | None = None) -> Figure:
    """x–y paths of every rover: the true path (line), the estimated positions (markers, as the
    thesis plots them), the waypoints (circles), the waypoints of re-plans (``/planner/update``,
    squares) and the starts (triangles). Rovers that share a path stay apart: the first is drawn
    thick and pale, each next one thinner and dashed over it, with markers of its own. A rover is
    named in a legend beside the axes (up to :data:`LEGEND_ROVERS`), else on a colour bar.

    A run of one rover on one leg (a line transient) gets a second panel: the same path in the
    leg's frame, distance along the leg against the cross-track error in mm, so a transient of a
    few centimetres that is a few pixels at room scale can be read — with the settling band
    ``±band_m`` shaded when given."""
    from matplotlib.lines import Line2D

    plan = log.messages["/rover/plan"][0]
    count = np.asarray(plan["count"], dtype=int)
    n = len(plan["rover"])
    show = min(n, _SHOWN)
    line = n == 1 and int(count[0]) == 1
    fig = Figure(figsize=(7.6, 6.8) if line else (7.6, 5.6), layout="constrained")
    if line:
        ax, ax2 = fig.subplots(2, 1, gridspec_kw={"height_ratios": [1.7, 1.0]})
    else:
        ax, ax2 = fig.subplots(), None
    truth = log.table("/rover/truth", ["time", "x", "y"])
    est = log.table("/rover/estimate", ["time", "x", "y"]) if "/rover/estimate" in log.messages else None
    wp = np.asarray(plan["waypoints"], dtype=float)
    colors = rover_colors(show)
    replans: dict[int, list] = {}
    for u in log.messages.get("/planner/update", []):
        replans.setdefault(u["rover"], []).append(u)
    many = show > LEGEND_ROVERS
    handles = []
    for i in range(show):
        c = colors[i]
        rid = plan["rover"][i]
        # overlapping paths: the first thick and pale under the others, each next thinner, dashed, on top
        lw, ls, alpha = ((0.8, "-", 0.6) if show == 1 or many else
                         (4.0, "-", 0.4) if i == 0 else (max(0.8, 1.4 - 0.15 * i), (0, (5, 2)), 1.0))
        mk = "." if show == 1 or many else _MARKERS[i % len(_MARKERS)]
        ax.plot(truth["x"][:, i], truth["y"][:, i], ls=ls, lw=lw, color=c, alpha=alpha, zorder=3 + i)
        if est is not None:  # the estimates under every true path: a follower's do not bury its leader's line
            ok = np.isfinite(est["x"][:, i])
            ax.plot(est["x"][ok, i], est["y"][ok, i], mk, ms=2.5 if show == 1 else 2.0, mew=0.5, color=c,
                    alpha=0.8 if show == 1 else 0.5, zorder=2)
        ax.plot(wp[i, :count[i], 0], wp[i, :count[i], 1], "o", ms=9, mfc="none", mec=c, zorder=10)
        for u in replans.get(rid, ()):
            w = np.asarray(u["waypoints"], dtype=float).reshape(-1, 2)
            ax.plot(w[:, 0], w[:, 1], "s", ms=8, mfc="none", mec=c, zorder=10)
        ax.plot([plan["start_x"][i]], [plan["start_y"][i]], "^", ms=8, color=c, zorder=11)
        if not many:
            handles.append(Line2D([], [], color=c, ls=ls, lw=min(lw, 2.5), marker=mk, ms=5, alpha=max(alpha, 0.6),
                                  label=f"rover {rid}"))
    if many:  # the styles, in black: the colours are on the bar
        handles = [Line2D([], [], color="k", lw=0.8, label="true path"),
                   Line2D([], [], color="k", ls="none", marker=".", label="estimate")]
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.grid(True, alpha=0.3)
    _rover_key(fig, ax, [plan["rover"][i] for i in range(show)], colors, handles)
    shown = f" (the first {show} of {n})" if show < n else ""
    ax.set_title(f"{_title(log)}: paths{shown} — line true, markers estimated; waypoints ○"
                 f"{', re-planned □' if replans else ''}, starts ▲", fontsize=10)
    if ax2 is not None:
        a, u = _first_leg_frame(plan, 0)
        series = [(truth, dict(ls="-", lw=1.0, label="true"))]
        if est is not None:
            series.append((est, dict(ls="none", marker=".", ms=2.5, label="estimated")))
        for table, style in series:
            ok = np.isfinite(table["x"][:, 0]) & np.isfinite(table["y"][:, 0])
            d = np.column_stack([table["x"][ok, 0], table["y"][ok, 0]]) - a
            along, cross = d @ u, d[:, 1] * u[0] - d[:, 0] * u[1]   # cross: + left of the leg
            ax2.plot(along, cross * 1000.0, color=colors[0], **style)
        if band_m is not None:
            ax2.axhspan(-band_m * 1000.0, band_m * 1000.0, color="tab:green", alpha=0.15,
                        label=f"settling band ±{band_m * 100:g} cm")
        ax2.axhline(0.0, color="k", lw=0.6)
        ax2.set_xlabel("distance along the line from the start (m)")
        ax2.set_ylabel("cross-track (mm, + left)")
        ax2.grid(True, alpha=0.3)
        ax2.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
        ax2.set_title("the same path in the line's frame, cross-track magnified", fontsize=9)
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
    colors = rover_colors(2)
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

    fig = Figure(figsize=(8, 4.2), layout="constrained")
    ax = fig.subplots()
    truth = log.table("/rover/truth", ["time", "z"])
    plan = log.messages["/rover/plan"][0]
    show = min(len(plan["rover"]), _SHOWN)
    colors = rover_colors(show)
    handles = []
    for i in range(show):
        ok = np.isfinite(truth["time"][:, i])
        handles += ax.plot(truth["time"][ok, i], truth["z"][ok, i], "-", lw=1.0, color=colors[i],
                           label=f"rover {plan['rover'][i]} true")
    if show > LEGEND_ROVERS:
        handles = []
    for h in np.unique(altitude_set_point(log)):
        if np.isfinite(h):
            handles.append(ax.axhline(h, color="k", lw=0.8, ls="--", label=f"set point {h:g} m"))
    ax.set_xlabel("time (s)")
    ax.set_ylabel("altitude z (m)")
    ax.grid(True, alpha=0.3)
    _rover_key(fig, ax, [plan["rover"][i] for i in range(show)], colors, handles)
    ax.set_title(f"{_title(log)}: altitude")
    return fig
