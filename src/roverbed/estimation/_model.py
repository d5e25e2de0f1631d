"""The constant-velocity model (thesis eq. 2.1–2.3) and the array checks shared by the filters.

State layout, for every filter in this package: ``x`` has shape (R, 4) = ``[px, py, vx, vy]`` (m, m/s),
one row a rover; covariances have shape (R, 4, 4) in the same order. Measurements are floor positions
``(x, y)``, shape (R, 2) or (R, K, 2), with covariance (..., 2, 2); a sample given with ``z`` (and a 3×3
covariance) is cut to its floor part by :func:`floor_part`.
"""

from __future__ import annotations

import numpy as np

__all__ = ["transition", "process_noise_velocity", "process_noise_cwna", "floor_part"]

POS = slice(0, 2)
VEL = slice(2, 4)


def transition(dt: float) -> np.ndarray:
    """Per-axis transition matrix ``A = [[1, δ], [0, 1]]`` (eq. 2.3), shape (2, 2)."""
    return np.array([[1.0, float(dt)], [0.0, 1.0]])


def process_noise_velocity(q: float) -> np.ndarray:
    """Per-axis process noise of the thesis model, ``B Qk Bᵀ`` with ``B = [0, 1]ᵀ`` (eq. 2.1, 2.3):
    the noise enters the velocity only. Shape (2, 2)."""
    return np.array([[0.0, 0.0], [0.0, float(q)]])


def process_noise_cwna(dt: np.ndarray, accel_psd: float) -> np.ndarray:
    """Per-axis process noise of a continuous white-noise acceleration of spectral density ``q``
    (m²/s³) over a step ``dt``: ``q [[dt³/3, dt²/2], [dt²/2, dt]]`` (Bar-Shalom, Li & Kirubarajan,
    *Estimation with Applications to Tracking and Navigation*, 2001, eq. 6.2.3-8). Shape (..., 2, 2)."""
    dt = np.asarray(dt, dtype=float)
    out = np.empty(dt.shape + (2, 2))
    out[..., 0, 0] = dt ** 3 / 3.0
    out[..., 0, 1] = out[..., 1, 0] = dt ** 2 / 2.0
    out[..., 1, 1] = dt
    return accel_psd * out


def positive(value, name: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise TypeError(f"Expected `{name}` to be a number, got {value!r}.") from None
    if not (v > 0.0 and np.isfinite(v)):
        raise ValueError(f"Expected `{name}` to be positive and finite, got {value!r}.")
    return v


def array(value, name: str, shape_tail: tuple[int, ...], ndim: int) -> np.ndarray:
    """A float array of ``ndim`` dimensions whose trailing dimensions are ``shape_tail``."""
    a = np.asarray(value, dtype=float)
    if a.ndim != ndim or a.shape[a.ndim - len(shape_tail):] != shape_tail:
        want = "(" + ", ".join(["R", "K"][:ndim - len(shape_tail)] + [str(s) for s in shape_tail]) + ")"
        raise ValueError(f"Expected `{name}` to have shape {want}, got {a.shape}.")
    return a


def floor_part(position: np.ndarray, covariance: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Floor coordinates of samples given as (..., 2) or (..., 3) with covariance (..., 2, 2) or
    (..., 3, 3): returns ``(position (..., 2), covariance (..., 2, 2))``."""
    p = np.asarray(position, dtype=float)
    c = np.asarray(covariance, dtype=float)
    if p.ndim < 1 or p.shape[-1] not in (2, 3):
        raise ValueError(f"Expected `position` to have shape (..., 2) or (..., 3), got {p.shape}.")
    d = p.shape[-1]
    if c.shape != p.shape + (d,):
        raise ValueError(f"Expected `covariance` to have shape {p.shape + (d,)}, got {c.shape}.")
    return p[..., :2], c[..., :2, :2]
