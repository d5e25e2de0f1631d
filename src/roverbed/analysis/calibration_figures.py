"""Figures of a calibration (views only: every number comes from the :class:`CalibrationResult`)."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from ..units import ARCSEC

__all__ = ["residual_figure", "layout_figure"]


def residual_figure(res, tx: np.ndarray, pt: np.ndarray) -> Figure:
    """Per-observation residuals of both fans (arcsec) by point, coloured by transmitter, with ±3σ
    lines and the left-out observations marked; beside it each transmitter's RMS residual."""
    fig = Figure(figsize=(11, 4.2))
    ax, bx = fig.subplots(1, 2, gridspec_kw={"width_ratios": [3, 1]})
    r = res.residuals / ARCSEC
    ids = res.room.ids
    for i in range(len(ids)):
        sel = (tx == i) & ~res.outlier
        for j, mk in enumerate(("o", "^")):
            ax.scatter(pt[sel], r[sel, j], s=10, marker=mk, color=f"C{i}",
                       label=f"transmitter {ids[i]}" if j == 0 else None)
    if res.outlier.any():
        o = res.outlier
        ax.scatter(np.repeat(pt[o], 2), np.clip(r[o].ravel(), -10 * res.sigma / ARCSEC, 10 * res.sigma / ARCSEC),
                   s=40, facecolors="none", edgecolors="k", label="left out (clipped at 10σ)")
    s3 = 3 * res.sigma / ARCSEC
    ax.axhline(s3, color="0.5", ls="--", lw=0.8)
    ax.axhline(-s3, color="0.5", ls="--", lw=0.8, label="±3σ")
    ax.set_xlabel("point")
    ax.set_ylabel("measured − predicted sweep angle (arcsec)")
    ax.set_title("residuals per observation (○ fan 1, △ fan 2)")
    ax.legend(fontsize=7, loc="upper right")
    rms = res.transmitter_rms(tx) / ARCSEC
    bx.bar([str(i) for i in ids], rms, color=[f"C{i}" for i in range(len(ids))])
    bx.axhline(res.sigma / ARCSEC, color="0.3", ls="--", lw=0.8, label="σ used")
    bx.set_xlabel("transmitter")
    bx.set_ylabel("RMS residual (arcsec)")
    bx.legend(fontsize=7)
    fig.tight_layout()
    return fig


def layout_figure(res, tx: np.ndarray, pt: np.ndarray) -> Figure:
    """Plan view (x, y) of the solved transmitters (with their spin-axis tilt and magnified 1σ
    position ellipses) and the points, coloured by their worst normalized residual."""
    fig = Figure(figsize=(6.5, 6))
    ax = fig.subplots()
    P = res.points
    used = np.all(np.isfinite(P), 1)
    worst = np.zeros(P.shape[0])
    np.maximum.at(worst, pt, np.nan_to_num(res.normalized, nan=0.0))
    sc = ax.scatter(P[used, 0], P[used, 1], c=np.minimum(worst[used], 5), s=12, cmap="viridis", vmin=0, vmax=5)
    ax.scatter(P[used & (worst > 5), 0], P[used & (worst > 5), 1], s=50, facecolors="none", edgecolors="r",
               label="a residual above 5σ")
    T = res.room.positions
    std = np.sqrt(np.trace(res.position_cov, axis1=1, axis2=2))
    size = max(float(np.ptp(T[:, 0])), float(np.ptp(T[:, 1])), 1.0)
    mag = 0.05 * size / max(float(std.max()), 1e-12)
    t = np.linspace(0, 2 * np.pi, 64)
    for i, tid in enumerate(res.room.ids):
        ax.plot(T[i, 0], T[i, 1], "s", color=f"C{i}", ms=9)
        C = res.position_cov[i][:2, :2]
        w, V = np.linalg.eigh(C)
        e = (V * np.sqrt(np.maximum(w, 0))) @ np.stack([np.cos(t), np.sin(t)])
        ax.plot(T[i, 0] + mag * e[0], T[i, 1] + mag * e[1], color=f"C{i}", lw=1)
        a = res.room.spin_axes[i]
        ax.annotate(f"{tid}", (T[i, 0], T[i, 1]), textcoords="offset points", xytext=(6, 6))
        ax.arrow(T[i, 0], T[i, 1], 0.1 * size * a[0], 0.1 * size * a[1], color=f"C{i}", width=0.002 * size)
    fig.colorbar(sc, ax=ax, label="worst normalized residual of the point (σ)")
    if np.any(used & (worst > 5)):
        ax.legend(fontsize=7)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"solved layout ({res.frame} frame)\n1σ position ellipses ×{mag:.3g}; arrows: spin-axis tilt ×{0.1 * size:.3g}",
                 fontsize=10)
    fig.tight_layout()
    return fig
