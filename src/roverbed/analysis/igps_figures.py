"""Figures of the sensor experiments (views of the data the experiments return)."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Ellipse


def scatter_figure(res: dict) -> Figure:
    """Figure 1-2: the stationary scatter at 5 Hz (mm about its mean), with the mean and 2σ ellipse,
    beside the standard deviations at each rate."""
    fig = Figure(figsize=(10, 4.2))
    ax, ax2 = fig.subplots(1, 2, gridspec_kw={"width_ratios": [1.4, 1]})
    rates = sorted(res["positions"])
    rate = 5.0 if 5.0 in res["positions"] else rates[0]
    p = res["positions"][rate]
    mean = p.mean(axis=0)
    d = (p - mean) * 1e3
    ax.plot(d[:, 0], d[:, 1], ".", ms=4, color="tab:blue", label=f"fixes at {rate:g} Hz")
    ax.plot([0], [0], "s", ms=9, mfc="none", mec="k", label="mean")
    C = np.cov(d[:, :2].T)
    w, v = np.linalg.eigh(C)
    ang = np.degrees(np.arctan2(v[1, 1], v[0, 1]))
    ax.add_patch(Ellipse((0, 0), 4 * np.sqrt(w[1]), 4 * np.sqrt(w[0]), angle=ang, fill=False, color="tab:red",
                         label="2σ ellipse"))
    ax.set_xlabel("x − mean (mm)")
    ax.set_ylabel("y − mean (mm)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    ax.set_title("Stationary receiver, 1 minute (Figure 1-2)")
    m = res["metrics"]["by_rate_hz"]
    xs = [float(r) for r in m]
    ax2.plot(xs, [m[r]["std_x_mm"] for r in m], "o-", label="roverbed x")
    ax2.plot(xs, [m[r]["std_y_mm"] for r in m], "o-", label="roverbed y")
    th = res["metrics"].get("thesis")
    if th:
        tr = [k for k in th if k.isdigit()]
        ax2.plot([float(k) for k in tr], [th[k]["std_x_mm"] for k in tr], "s--", mfc="none", label="thesis x")
        ax2.plot([float(k) for k in tr], [th[k]["std_y_mm"] for k in tr], "s--", mfc="none", label="thesis y")
    ax2.set_xlabel("sample rate (Hz)")
    ax2.set_ylabel("standard deviation (mm)")
    ax2.set_ylim(bottom=0)
    ax2.grid(True, alpha=0.3)
    ax2.legend(fontsize=8)
    ax2.set_title("Scatter against sample rate")
    return fig


def distance_figure(res: dict) -> Figure:
    """The distance test: error of each measured distance against the hand-measured and the true length."""
    rows = res["rows"]
    fig = Figure(figsize=(7, 3.8))
    ax = fig.subplots()
    angles = sorted({r[0] for r in rows})
    for k, ang in enumerate(angles):
        sel = [r for r in rows if r[0] == ang]
        x = np.array([r[1] for r in sel]) + (k - 1) * 0.02
        ax.plot(x, [r[5] * 1e3 for r in sel], "o", label=f"line at {ang:g}° (vs hand-measured)")
        ax.plot(x, [r[6] * 1e3 for r in sel], "x", color=ax.lines[-1].get_color(), label=f"line at {ang:g}° (vs truth)")
    ax.axhline(0, color="k", lw=0.8)
    ax.set_xlabel("distance (m)")
    ax.set_ylabel("measured − reference (mm)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    ax.set_title("Distance test (1.1.5)")
    return fig


def budget_map_figure(maps: list[tuple[str, object, np.ndarray, np.ndarray, np.ndarray]]) -> Figure:
    """Predicted total position error over the floor, one panel a room: (name, room, xs, ys, error mm)."""
    fig = Figure(figsize=(5.2 * len(maps), 4.4))
    axes = np.atleast_1d(fig.subplots(1, len(maps)))
    levels = [0.05, 0.1, 0.2, 0.3, 0.5, 1.0, 2.0, 5.0]
    for ax, (name, room, xs, ys, err) in zip(axes, maps):
        cs = ax.contourf(xs, ys, np.clip(err, levels[0], levels[-1]), levels=levels, cmap="viridis_r")
        ax.contour(xs, ys, err, levels=levels, colors="k", linewidths=0.4)
        ax.plot(room.positions[:, 0], room.positions[:, 1], "r^", ms=9, label="transmitters")
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_title(f"{name}: {len(room)} transmitters")
        ax.legend(loc="upper right", fontsize=8)
        fig.colorbar(cs, ax=ax, label="predicted total error (mm)", shrink=0.85)
    return fig
