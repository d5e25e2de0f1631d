"""What a calibration returns."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..room import Room

__all__ = ["CalibrationResult"]


@dataclass(frozen=True)
class CalibrationResult:
    """A solved calibration. M transmitters (the template's order), P points, K observations.

    room : the solved :class:`Room` (the template's ids, fans and spin rates).
    points (P, 3) : the solved points (NaN for points seen once; points whose rays were all left out are
        fixed from the solved poses). point_std (P,) √trace of their covariance, m (NaN if not solved).
    position_cov (M, 3, 3) m², rotation_cov (M, 3, 3) rad²: covariance of each transmitter's position and of a
        small rotation of its frame (world axes), in the result's frame, from the final Jacobian.
    residuals (K, 2) rad: measured minus predicted sweep angle (:func:`roverbed.igps.geometry.sweep_angles` on the
        solved room; NaN where the solved room puts the point outside coverage).
    normalized (K,) : √(e₁² + e₂²)/σ. outlier (K,) bool: excluded from the final solution.
    sigma : the angle standard deviation the covariance uses (rad); sigma_estimated: from the residuals.
    chi2, dof : of the final solution. frame: "gauge" or "survey".
    bar (2,) point indices or None, bar_length (m): the scale bar's points and given length (or NaN).
    bar_remeasured (m): the distance between the scale bar's points as fixed by :func:`solve_fixes` on the solved room.
    scale_std_ppm : standard deviation of the scale the scale bar gives (1e-6).
    survey_rms (m): RMS residual of the surveyed points after the similarity fit (NaN without surveys).
    nfev : residual evaluations. used_points (P,) bool. converged: the final solve met its tolerances.
    """

    room: Room
    points: np.ndarray
    point_std: np.ndarray
    position_cov: np.ndarray
    rotation_cov: np.ndarray
    residuals: np.ndarray
    normalized: np.ndarray
    outlier: np.ndarray
    sigma: float
    sigma_estimated: float
    chi2: float
    dof: int
    frame: str
    bar: np.ndarray | None
    bar_length: float
    bar_remeasured: float
    scale_std_ppm: float
    survey_rms: float
    nfev: int
    used_points: np.ndarray
    converged: bool = True

    @property
    def position_std(self) -> np.ndarray:
        """Per-axis standard deviation of each transmitter position, (M, 3), m."""
        return np.sqrt(np.maximum(np.diagonal(self.position_cov, axis1=1, axis2=2), 0.0))

    @property
    def rotation_std(self) -> np.ndarray:
        """Per-axis standard deviation of each transmitter's orientation, (M, 3), rad."""
        return np.sqrt(np.maximum(np.diagonal(self.rotation_cov, axis1=1, axis2=2), 0.0))

    def transmitter_rms(self, tx: np.ndarray) -> np.ndarray:
        """RMS residual per transmitter (M,), rad, over its non-outlier observations (``tx`` as given to calibrate)."""
        M = len(self.room)
        ok = ~self.outlier & np.all(np.isfinite(self.residuals), 1)
        ss = np.bincount(tx[ok], weights=(self.residuals[ok] ** 2).sum(1), minlength=M)
        n = np.bincount(tx[ok], minlength=M) * 2
        return np.sqrt(ss / np.maximum(n, 1))
