"""Heading from the estimated velocity, or from two receivers on one rover, with its uncertainty.

Heading is counter-clockwise from +x, in (−π, π]. Uncertainties are first order (the Jacobian of
``atan2``), valid while the standard deviation is small — which is exactly the condition for
trusting a heading from velocity: ``σ_θ ≈ σ_v⊥ / |v|``, so below the speed
``σ_v,max / σ_θ,max`` (:func:`min_trusted_speed`) a heading from velocity is noise, not a heading.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..units import DEG
from ._model import positive

__all__ = ["HeadingEstimate", "heading_from_velocity", "heading_from_receivers", "min_trusted_speed",
           "DEFAULT_MAX_HEADING_SIGMA"]

DEFAULT_MAX_HEADING_SIGMA = 5.0 * DEG
"""Largest heading standard deviation (rad) for which a heading is called trusted by default."""


@dataclass(frozen=True)
class HeadingEstimate:
    """Shapes (...,): ``heading`` (rad, CCW from +x), ``sigma`` its standard deviation (rad; inf
    where undefined), ``trusted`` bool (``sigma ≤ max_sigma``)."""

    heading: np.ndarray
    sigma: np.ndarray
    trusted: np.ndarray


def _vec_cov(v, cov, vname: str, cname: str) -> tuple[np.ndarray, np.ndarray]:
    v = np.asarray(v, dtype=float)
    c = np.asarray(cov, dtype=float)
    if v.ndim < 1 or v.shape[-1] != 2:
        raise ValueError(f"Expected `{vname}` to have shape (..., 2), got {v.shape}.")
    if c.shape[-2:] != (2, 2):
        raise ValueError(f"Expected `{cname}` to have shape (..., 2, 2), got {c.shape}.")
    return v, c


def _angle_and_sigma(d: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    # θ = atan2(dy, dx); ∂θ/∂d = [−dy, dx] / |d|²
    n2 = d[..., 0] ** 2 + d[..., 1] ** 2
    theta = np.arctan2(d[..., 1], d[..., 0])
    jx, jy = -d[..., 1], d[..., 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        var = (jx * jx * c[..., 0, 0] + 2 * jx * jy * c[..., 0, 1] + jy * jy * c[..., 1, 1]) / (n2 * n2)
        sigma = np.where(n2 > 0, np.sqrt(np.maximum(var, 0.0)), np.inf)
    return theta, sigma


def heading_from_velocity(velocity, covariance, *, max_sigma: float = DEFAULT_MAX_HEADING_SIGMA) -> HeadingEstimate:
    """Heading of the velocity ``(vx, vy)`` (..., 2) with velocity covariance (..., 2, 2) — for the
    filters of this package ``P[:, 2:, 2:]``. ``σ_θ² = J Σ_v Jᵀ``, ``J = [−v_y, v_x]/|v|²``."""
    v, c = _vec_cov(velocity, covariance, "velocity", "covariance")
    max_sigma = positive(max_sigma, "max_sigma")
    theta, sigma = _angle_and_sigma(v, c)
    return HeadingEstimate(heading=theta, sigma=sigma, trusted=sigma <= max_sigma)


def min_trusted_speed(covariance, *, max_sigma: float = DEFAULT_MAX_HEADING_SIGMA) -> np.ndarray:
    """Speed (m/s) above which a heading from velocity has ``σ_θ ≤ max_sigma`` in every direction:
    ``sqrt(λ_max(Σ_v)) / max_sigma``. Shape (...,)."""
    c = np.asarray(covariance, dtype=float)
    if c.shape[-2:] != (2, 2):
        raise ValueError(f"Expected `covariance` to have shape (..., 2, 2), got {c.shape}.")
    max_sigma = positive(max_sigma, "max_sigma")
    lam = np.linalg.eigvalsh(0.5 * (c + np.swapaxes(c, -1, -2)))[..., -1]
    return np.sqrt(np.maximum(lam, 0.0)) / max_sigma


def heading_from_receivers(rear, front, rear_cov, front_cov, *, mount_angle: float = 0.0,
                           max_sigma: float = DEFAULT_MAX_HEADING_SIGMA) -> HeadingEstimate:
    """Heading from two receivers on one rover: the direction from ``rear`` to ``front`` (..., 2) minus
    ``mount_angle`` (the angle of that baseline in the rover's frame, rad). Covariances (..., 2, 2) are
    taken independent, so the baseline's covariance is their sum; ``σ_θ ≈ σ_⊥ / b`` for baseline b.
    Works at any speed, standing still included."""
    p1, c1 = _vec_cov(rear, rear_cov, "rear", "rear_cov")
    p2, c2 = _vec_cov(front, front_cov, "front", "front_cov")
    max_sigma = positive(max_sigma, "max_sigma")
    theta, sigma = _angle_and_sigma(p2 - p1, c1 + c2)
    theta = np.angle(np.exp(1j * (theta - float(mount_angle))))
    return HeadingEstimate(heading=theta, sigma=sigma, trusted=sigma <= max_sigma)
