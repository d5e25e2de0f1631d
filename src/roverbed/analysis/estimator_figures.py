"""Figures of the estimator chapter (thesis Figures 2-1 to 2-6). Views only: every number they show
comes from :mod:`roverbed.experiments.estimator`."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

__all__ = ["bode_figure", "periods_figure", "velocity_figure", "spikes_figure", "delay_figure"]


def bode_figure(omega: np.ndarray, responses: dict[str, np.ndarray]) -> Figure:
    """Figure 2-1: magnitude and phase of p̂/y and v̂/y; ``responses`` maps a form name to (W, 2)."""
    fig = Figure(figsize=(7.5, 6))
    ax_m, ax_p = fig.subplots(2, 1, sharex=True)
    f = omega / (2 * np.pi)
    for form, h in responses.items():
        style = "-" if form == "current" else "--"
        for col, name in ((0, "p_hat"), (1, "v_hat")):
            ax_m.semilogx(f, 20 * np.log10(np.abs(h[:, col])), style, label=f"{name} ({form})")
            ax_p.semilogx(f, np.degrees(np.unwrap(np.angle(h[:, col]))), style)
    ax_m.set_ylabel("magnitude, dB (v_hat: re 1/s)")
    ax_p.set_ylabel("phase, deg")
    ax_p.set_xlabel("frequency, Hz")
    ax_m.legend(fontsize=8)
    ax_m.grid(True, which="both", alpha=0.3)
    ax_p.grid(True, which="both", alpha=0.3)
    ax_m.set_title("Estimator response to the measured position (δ = 0.2 s, Qk/Rk = 10)")
    return fig


def periods_figure(periods: np.ndarray) -> Figure:
    """Figure 2-2: histogram of the periods between estimator updates, with the 4.8 Hz line."""
    fig = Figure(figsize=(7, 4))
    ax = fig.subplots()
    ax.hist(np.asarray(periods) * 1e3, bins=60, color="tab:blue")
    ax.axvline(1e3 / 4.8, color="tab:red", ls="--", label="4.8 Hz")
    ax.set_xlabel("period between estimator updates, ms")
    ax.set_ylabel("count")
    ax.set_yscale("log")
    ax.legend()
    return fig


def velocity_figure(run) -> Figure:
    """Figure 2-3: estimated and differenced velocity of one rover on a straight line."""
    fig = Figure(figsize=(8, 4.5))
    ax = fig.subplots()
    t = run.ticks[0] - run.ticks[0, 0]
    d = run.differenced_velocity()[0]
    for axis, name in ((0, "Vx"), (1, "Vy")):
        ax.plot(t[1:], d[:, axis], color="0.6", lw=0.8, label=f"{name} differenced" if axis == 0 else None)
        ax.plot(t, run.thesis_x[0, :, 2 + axis], color="tab:red", lw=1, label="thesis mode" if axis == 0 else None)
        ax.plot(t, run.ts_x[0, :, 2 + axis], color="tab:blue", lw=1, label="time-stamped mode" if axis == 0 else None)
    ax.set_xlabel("time, s")
    ax.set_ylabel("velocity, m/s")
    ax.legend(fontsize=8)
    ax.set_title("Straight line at constant speed: Vx above zero, Vy below")
    return fig


def spikes_figure(run5, run20, window: float = 20.0) -> Figure:
    """Figure 2-4: receiver samples and the samples the thesis loop read (5 Hz receiver), and the
    velocity of both modes for 5 Hz and 20 Hz receivers."""
    fig = Figure(figsize=(9, 7), layout="constrained")
    ax_t, ax_v = fig.subplots(2, 1, gridspec_kw={"height_ratios": [1, 2]})
    t0 = run5.ticks[0, 0]
    st = run5.sample_t[0] - t0
    sel = (st >= 0) & (st <= window)
    ax_t.vlines(st[sel], 0.0, 1.0, color="0.6", lw=1, label="receiver samples (5 Hz)")
    tk = run5.ticks[0] - t0
    read = run5.read_t[0] - t0
    keep = tk <= window
    ax_t.vlines(tk[keep], 1.2, 2.2, color="tab:red", lw=1, label="estimator updates")
    jumps = np.diff(run5.read_t[0]) > 1.5 * (1 / run5.rate_hz)
    ax_t.plot(read[1:][jumps[: len(read) - 1]][tk[1:][jumps] <= window], np.full(int((tk[1:][jumps] <= window).sum()), 1.1),
              "kv", label="sample skipped")
    ax_t.set_yticks([])
    ax_t.set_xlim(0, window)
    ax_t.set_xlabel(f"time, s (the first {window:g} s)")
    ax_t.legend(fontsize=7, loc="upper right")
    ax_t.set_title("The loop drifts against the receiver and skips samples")
    for run, name, color in ((run5, "5 Hz", "tab:red"), (run20, "20 Hz", "tab:orange")):
        t = run.ticks[0] - run.ticks[0, 0]
        speed = np.linalg.norm(run.truth_v[0], axis=-1)
        ax_v.plot(t, 100 * (np.linalg.norm(run.thesis_x[0, :, 2:], axis=-1) / speed - 1), color=color, lw=1,
                  label=f"thesis mode, {name} receiver")
        ax_v.plot(t, 100 * (np.linalg.norm(run.ts_x[0, :, 2:], axis=-1) / speed - 1), lw=1,
                  color="tab:blue" if run is run20 else "tab:cyan", label=f"time-stamped mode, {name} receiver")
    ax_v.axhline(100, color="0.5", ls=":", lw=0.8)
    ax_v.axhline(25, color="0.5", ls=":", lw=0.8)
    ax_v.set_ylim(-40, 110)
    ax_v.set_xlabel("time, s")
    ax_v.set_ylabel("speed error, % (eq. 2.13 bounds dotted)")
    ax_v.legend(fontsize=7)
    return fig


def delay_figure(run) -> Figure:
    """Figures 2-5/2-6: position and estimated velocity per axis on a circle, normalised, so the
    velocity's delay behind its ideal quarter-period lead shows at the zero crossings."""
    fig = Figure(figsize=(9, 6))
    axes = fig.subplots(2, 1, sharex=True)
    t = run.ticks[0] - run.ticks[0, 0]
    keep = t <= 30
    truth_v = run.truth_v[0]
    amp = np.abs(truth_v).max()
    for axis, ax, name in ((0, axes[0], "x"), (1, axes[1], "y")):
        ax.plot(t[keep], truth_v[keep, axis] / amp, color="0.5", lw=1, label=f"true V{name}")
        ax.plot(t[keep], run.thesis_x[0, keep, 2 + axis] / amp, color="tab:red", lw=1, label=f"thesis V{name}")
        ax.plot(t[keep], run.ts_x[0, keep, 2 + axis] / amp, color="tab:blue", lw=1, label=f"time-stamped V{name}")
        p = run.thesis_x[0, keep, axis]
        ax.plot(t[keep], p / np.abs(p).max(), color="k", lw=0.8, ls="--", label=f"estimated {name} (normalised)")
        ax.axhline(0, color="0.8", lw=0.5)
        ax.legend(fontsize=7, loc="upper right")
    axes[1].set_xlabel("time, s")
    axes[0].set_title("Circle at constant speed: estimated velocity lags the true velocity")
    return fig
