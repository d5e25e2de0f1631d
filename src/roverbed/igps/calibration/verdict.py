"""The verdict: residual statistics and the decisions taken on them.

* the per-observation outlier test: an observation whose squared normalised residual pair exceeds
  the χ²₂ quantile at false-alarm probability :data:`OUTLIER_P` (scaled up by a robust estimate of
  the residuals' spread) is inconsistent (:func:`flag_outliers`); the same gate marks kept rays
  the person should check (:func:`verdict`);
* the angle noise the residuals say (σ·√(χ²/dof)), used for the covariance when χ² fails its 1 %
  test (:func:`noise_estimate`);
* the refusal of a layout that leaves a transmitter nearly free (:func:`check_determined`);
* what a person should do about a solved calibration (:func:`verdict`).
"""

from __future__ import annotations

import math

import numpy as np
from ..._stats import chi2_isf

from ..._validate import InputError
from ...units import ARCSEC
from .result import CalibrationResult

__all__ = ["OUTLIER_P", "outlier_gate", "spread2", "flag_outliers", "noise_estimate", "check_determined", "verdict"]

OUTLIER_P = 1e-4      # false-alarm probability of the per-observation residual test
_MAX_REL_STD = 0.05   # a transmitter position known worse than this fraction of the layout's size is "free"


def outlier_gate() -> float:
    """The χ²₂ quantile at :data:`OUTLIER_P`: the bound on e₁² + e₂² (in σ²) of a consistent observation."""
    return float(chi2_isf(OUTLIER_P, 2))


def spread2(e: np.ndarray, n_params: int) -> float:
    """The factor the residual tests scale their χ² gates by: the square of the normalised residuals'
    robust scale (1.4826·median|e|, corrected for the degrees of freedom) when that exceeds 1, else 1."""
    dof = e.size - n_params
    robust_scale = 1.4826 * float(np.median(np.abs(e))) * math.sqrt(e.size / max(dof, 1))
    return max(1.0, robust_scale) ** 2


def flag_outliers(e: np.ndarray, n_params: int, mask: np.ndarray, pt: np.ndarray, P: int,
                  worst_per_point: bool) -> np.ndarray:
    """Observations (K,) bool that fail the residual test.

    e (K', 2): normalised residuals of the bundle of the observations ``mask`` (K,) (n_params
    parameters); pt (K,) their points (P of them). The gate is :func:`outlier_gate` times the square
    of the residuals' robust scale (1.4826·median|e|, corrected for the degrees of freedom) when that
    exceeds 1. With ``worst_per_point`` only the worst observation of each point is flagged (one bad ray
    makes its point's other rays look bad too). Nothing is flagged with 2 or fewer redundant equations.
    """
    K = mask.shape[0]
    dof = e.size - n_params
    q = np.zeros(K)
    q[mask] = (e**2).sum(1)
    bad = mask & (q > outlier_gate() * spread2(e, n_params))
    if worst_per_point and bad.any():
        worst = np.zeros(P)
        np.maximum.at(worst, pt, q)
        bad &= q >= worst[pt]
    return bad if dof > 2 else np.zeros(K, dtype=bool)


def noise_estimate(e: np.ndarray, n_params: int, sigma: float) -> tuple[float, int, float, float]:
    """(χ², dof, σ estimated, σ used) of the final residuals e (normalised by the stated σ).

    σ estimated = σ·√(χ²/dof); the covariance uses it instead of σ when χ² exceeds its 1 % quantile
    (the residuals say the noise is significantly larger than stated)."""
    chi2 = float((e**2).sum())
    dof = int(e.size - n_params)
    sigma_est = sigma * math.sqrt(chi2 / dof) if dof > 0 else math.nan
    sigma_used = sigma
    if dof > 0 and chi2 > chi2_isf(0.01, dof):
        sigma_used = sigma_est
    return chi2, dof, sigma_est, sigma_used


def check_determined(positions: np.ndarray, position_cov: np.ndarray, ids) -> None:
    """Refuse a solution that leaves a transmitter nearly free: its position's √trace(covariance) over
    :data:`_MAX_REL_STD` of the layout's size (the largest distance between two transmitters)."""
    size = float(np.max(np.linalg.norm(positions[:, None] - positions[None], axis=-1)))
    pstd = np.sqrt(np.trace(position_cov, axis1=1, axis2=2))
    if np.max(pstd) > _MAX_REL_STD * size:
        i = int(np.argmax(pstd))
        raise InputError(f"transmitter {ids[i]} is left nearly free by the observations (±{pstd[i]:.3g} m in a "
                         f"{size:.3g} m layout): points on a line or a plane, or too few; spread the points out")


def verdict(res: CalibrationResult, tx: np.ndarray, pt: np.ndarray, labels, sigma_stated: float) -> dict:
    """What a person should do about the result: {"status": "good" | "check", "messages": [...]}."""
    ids = res.room.ids
    M = len(ids)
    checks, notes = [], []
    bar = set() if res.bar is None else {int(b) for b in res.bar}
    # inconsistent observations, by point
    for p in np.unique(pt[res.outlier]):
        sel = res.outlier & (pt == p)
        worst = float(np.nanmax(res.normalized[sel]))
        by = ", ".join(str(ids[t]) for t in np.unique(tx[sel]))
        dropped = " (the point is no longer used)" if not np.any(~res.outlier & (pt == p) & res.used_points[pt]) or \
            np.sum(~res.outlier & (pt == p)) < 2 else ""
        what = "scale bar point" if p in bar else "point"
        kept = " (the scale comes from its other rays)" if p in bar else ""
        checks.append(f"{what} {labels[p]}: its angles from transmitter(s) {by} disagree with the rest by up to "
                      f"{worst:.0f}σ and were left out{dropped}{kept} — check for reflections (multipath) or a "
                      "receiver moved during the measurement")
    gate = outlier_gate()
    kept = ~res.outlier & (res.normalized**2 > gate)
    for p in np.unique(pt[kept]):
        sel = kept & (pt == p)
        checks.append(f"point {labels[p]}: its angles from transmitter(s) "
                      f"{', '.join(str(ids[t]) for t in np.unique(tx[sel]))} disagree with the rest by up to "
                      f"{float(np.max(res.normalized[sel])):.0f}σ but were kept (a transmitter or the scale bar "
                      "needs them) — check them, or measure more points")
    two = [labels[p] for p in sorted(bar) if np.sum(~res.outlier & (pt == p)) == 2]
    if two:
        notes.append(f"scale bar point(s) {', '.join(two)} seen by only two transmitters: a reflection on one of "
                     "their rays is caught only as far as it shows in their one redundant equation, and what it "
                     "hides moves the scale; measure the bar where three or more transmitters see both ends")
    lonely = np.flatnonzero(~res.used_points[: len(labels)] & (np.bincount(pt, minlength=len(labels)) > 0))
    if lonely.size:
        notes.append(f"{lonely.size} point(s) seen by a single transmitter, or along one line, carry no information "
                     "and were not used "
                     f"({', '.join(labels[p] for p in lonely[:5])}{' …' if lonely.size > 5 else ''})")
    # per-transmitter residuals
    rms = res.transmitter_rms(tx)
    ok = ~res.outlier & np.all(np.isfinite(res.residuals), 1)
    n = np.bincount(tx[ok], minlength=M) * 2
    for i in range(M):
        if n[i] and rms[i] > 1.5 * res.sigma and rms[i]**2 * n[i] / res.sigma**2 > chi2_isf(1e-3, n[i]):
            others = np.delete(rms, i)
            checks.append(f"transmitter {ids[i]}: residuals {rms[i] / ARCSEC:.3g} arcsec RMS against "
                          f"{np.median(others) / ARCSEC:.3g} for the others — check its fan parameters and spin rate "
                          "in the template, and that it did not move during the calibration")
    if res.dof >= 10 and res.sigma_estimated > 1.5 * sigma_stated:
        checks.append(f"the residuals say the angle noise is {res.sigma_estimated / ARCSEC:.3g} arcsec, more than the "
                      f"stated {sigma_stated / ARCSEC:.3g}; the uncertainties use the larger value")
    elif res.dof >= 10 and res.sigma_estimated < 0.5 * sigma_stated:
        notes.append(f"the residuals say the angle noise is {res.sigma_estimated / ARCSEC:.3g} arcsec, less than the "
                     f"stated {sigma_stated / ARCSEC:.3g}; the uncertainties are pessimistic")
    elif res.dof < 10:
        notes.append(f"only {res.dof} redundant equations: the residuals cannot check the noise or find bad rays "
                     "well; more points make the calibration checkable")
    pstd = np.sqrt(np.trace(res.position_cov, axis1=1, axis2=2))
    if np.sum(pstd > 0) > 1:
        i = int(np.argmax(pstd))
        if pstd[i] > 3.0 * np.median(pstd[pstd > 0]) and pstd[i] > 1e-3:
            checks.append(f"transmitter {ids[i]} is poorly determined (±{pstd[i] * 1e3:.3g} mm): add points it sees, "
                          "spread in height and across the room")
    if res.bar is not None and math.isfinite(res.bar_remeasured):
        tol = max(5.0 * res.scale_std_ppm, 1.0) * 1e-6 * res.bar_length
        if abs(res.bar_remeasured - res.bar_length) > tol:
            checks.append(f"the scale bar re-measured with the solved room is {res.bar_remeasured:.6f} m, not "
                          f"{res.bar_length:.6f} m — check the bar's angles")
    elif res.bar is not None:
        checks.append("the solved room could not re-measure the scale bar (a bar point has no fix)")
    if res.frame == "survey" and res.survey_rms > 3.0 * float(np.nanmedian(res.point_std)) + 1e-3:
        checks.append(f"the surveyed points disagree with the solution by {res.survey_rms * 1e3:.3g} mm RMS — check "
                      "their coordinates (and the scale bar, if given)")
    if not res.converged:
        checks.append("the solver stopped before converging: the geometry is weak (few points, or points seen from "
                      "far off); add points and solve again before trusting this room")
    if not checks:
        worst = int(np.argmax(pstd))
        notes.insert(0, f"good: every observation agrees with the rest within the noise "
                        f"({res.sigma / ARCSEC:.3g} arcsec); transmitter positions known to ±{pstd[worst] * 1e3:.3g} mm "
                        f"or better (worst: transmitter {ids[worst]})")
    return {"status": "check" if checks else "good", "messages": checks + notes}
