"""Figures of the rover's model and control (thesis Figures 2-9, 2-10/2-11, 2-13, 2-14), from data
computed elsewhere. Matplotlib's object API only (no pyplot)."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

__all__ = ["circle_test_figure", "guidance_figure", "root_locus_figure", "step_figure", "track_fit_figure",
           "width_figure"]


def circle_test_figure(test, fit, summary, width) -> Figure:
    """ω against ΔV for every run with the widths 0.4 m, 150/257 m and the fit; V' against ΔV per V."""
    fig = Figure(figsize=(11, 4.2))
    ax1, ax2 = fig.subplots(1, 2)
    dv = np.linspace(0, test.differential.max() * 1.1, 50)
    ax1.plot(test.differential * 1e3, np.abs(fit.turn_rate), "o", ms=3, alpha=0.6, label="runs")
    ax1.plot(dv * 1e3, dv / 0.4, "--", label="ΔV / 0.40 m (track width)")
    ax1.plot(dv * 1e3, dv * 257 / 150, "-", label="ΔV · 257/150 (eq. 2.23)")
    ax1.plot(dv * 1e3, dv * width.inverse_width_per_m, ":", label=f"least squares: L = {width.width_m:.3f} m")
    ax1.set_xlabel("ΔV (mm/s)")
    ax1.set_ylabel("ω (rad/s)")
    ax1.set_title("Turn rate of the circle runs")
    ax1.legend(fontsize=8)
    for v in np.unique(summary["speed_cmd"]):
        sel = summary["speed_cmd"] == v
        ax2.errorbar(summary["differential"][sel] * 1e3, summary["observed_speed"][sel],
                     yerr=summary["observed_speed_std"][sel], marker="o", ms=4, capsize=2, label=f"V = {v:g} m/s")
        ax2.axhline(v, lw=0.5, color="grey")
    ax2.set_xlabel("ΔV (mm/s)")
    ax2.set_ylabel("observed speed V' = Rω (m/s)")
    ax2.set_title("Observed speed (cf. Figure 2-9), mean ± std of runs")
    ax2.legend(fontsize=8)
    fig.tight_layout()
    return fig


def track_fit_figure(t, x, y, fit) -> Figure:
    fig = Figure(figsize=(5, 5))
    ax = fig.subplots()
    ax.plot(x, y, ".", ms=2, label="track")
    a = np.linspace(0, 2 * np.pi, 200)
    ax.plot(fit.center[0, 0] + fit.radius[0] * np.cos(a), fit.center[0, 1] + fit.radius[0] * np.sin(a), "-",
            label=f"fit: R = {fit.radius[0]:.3f} m, T = {fit.period[0]:.2f} s")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend(fontsize=8)
    return fig


def root_locus_figure(kv, poles, gains, design_poles, width_m, speed_mps, alpha) -> Figure:
    """Figure 2-13: the closed-loop poles of V/(L s²) · K_v (s + α) as K_v grows."""
    fig = Figure(figsize=(6, 4.5))
    ax = fig.subplots()
    for j in range(2):
        ax.plot(poles[:, j].real, poles[:, j].imag, "-", color="C0")
    ax.plot([0], [0], "x", color="k", ms=9, label="open-loop poles (double)")
    ax.plot([-alpha], [0], "o", mfc="none", color="k", ms=8, label=f"zero at −α = {-alpha:g}")
    if design_poles is not None:
        ax.plot(design_poles.real, design_poles.imag, "s", color="C3", label=f"design: K_v = {gains.kv:.3f}")
    ax.axhline(0, color="grey", lw=0.5)
    ax.axvline(0, color="grey", lw=0.5)
    ax.set_xlim(-3 * alpha * 2, 0.5 * alpha)
    ax.set_aspect("equal")
    ax.set_xlabel("real (rad/s)")
    ax.set_ylabel("imaginary (rad/s)")
    ax.set_title(f"Root locus, L = {width_m:.3f} m, V = {speed_mps:g} m/s")
    ax.legend(fontsize=8)
    return fig


def step_figure(t, y, offsets, gains, width_m, speed_mps) -> Figure:
    """Figure 2-14 (step of the commanded cross-track) beside the offset responses, continuous and sampled."""
    fig = Figure(figsize=(11, 4.2))
    ax1, ax2 = fig.subplots(1, 2)
    ax1.plot(t, y, label="continuous")
    ax1.axhspan(0.98, 1.02, color="grey", alpha=0.2, label="±2 %")
    ax1.set_xlabel("t (s)")
    ax1.set_ylabel("cross-track (m per m of step)")
    ax1.set_title(f"Step response (Fig. 2-14), K_v = {gains.kv:.3f}, α = {gains.alpha:g}")
    ax1.legend(fontsize=8)
    for name, yy in offsets.items():
        ax2.plot(t, yy, label=name, lw=1.2 if name == "continuous" else 1.0)
    ax2.axhspan(-0.02, 0.02, color="grey", alpha=0.2)
    ax2.set_xlabel("t (s)")
    ax2.set_ylabel("cross-track (m per m of offset)")
    ax2.set_title("1 m sideways offset, continuous and sampled loops")
    ax2.legend(fontsize=7)
    fig.tight_layout()
    return fig


def width_figure(t, curves, paths) -> Figure:
    """Figures 2-11 and 2-10: step responses and 45° line transients for matched and mismatched widths."""
    fig = Figure(figsize=(11, 4.2))
    ax1, ax2 = fig.subplots(1, 2)
    for name, y in curves.items():
        ax1.plot(t, y, label=name)
    ax1.axhspan(0.98, 1.02, color="grey", alpha=0.2)
    ax1.set_xlabel("t (s)")
    ax1.set_ylabel("cross-track (m per m of step)")
    ax1.set_title("Step response with the width mismatch (Fig. 2-11)")
    ax1.legend(fontsize=8)
    for name, p in paths.items():
        ax2.plot(p[:, 0], p[:, 1], label=name)
    ax2.axhline(0, color="k", lw=0.5)
    ax2.set_xlabel("x (m)")
    ax2.set_ylabel("y (m)")
    ax2.set_title("45° line transient on true state (Fig. 2-10)")
    ax2.legend(fontsize=8)
    fig.tight_layout()
    return fig


def guidance_figure(runs, failure_plan) -> Figure:
    """Proportional vs ground-track on a close waypoint; ground-track line transients."""
    fig = Figure(figsize=(11, 4.6))
    ax1, ax2 = fig.subplots(1, 2)
    for law in ("proportional", "ground_track"):
        p = runs[law].pose[:, 0, :2]
        ax1.plot(p[:, 0], p[:, 1], lw=0.8, label=law.replace("_", " "))
    wp = np.asarray(failure_plan)
    ax1.plot(wp[:, 0], wp[:, 1], "ko", mfc="none", ms=9, label="waypoints")
    ax1.plot([0, *wp[:, 0]], [0, *wp[:, 1]], "k:", lw=0.6)
    ax1.set_aspect("equal")
    ax1.set_xlabel("x (m)")
    ax1.set_ylabel("y (m)")
    ax1.set_title("A waypoint needing a ~100° turn, close by")
    ax1.legend(fontsize=8)
    for name, run in runs.items():
        if name.startswith("line"):
            ax2.plot(run.t[1:], run.cross_track[:, 0] * 100, label=name)
    ax2.axhspan(-1, 1, color="grey", alpha=0.2, label="±1 cm")
    ax2.set_xlabel("t (s)")
    ax2.set_ylabel("cross-track d (cm, positive left)")
    ax2.set_title("Ground-track line transients")
    ax2.legend(fontsize=8)
    fig.tight_layout()
    return fig
