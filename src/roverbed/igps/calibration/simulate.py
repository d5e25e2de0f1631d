"""Simulated calibration surveys: random points and a scale bar in a room, with noisy sweep angles
and, on request, a few gross errors (reflections) — the ground truth the tests and the benchmark
check the solver against."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..._validate import InputError
from ..geometry import sweep_angles
from ..room import Room
from .model import unit

__all__ = ["SimulatedCalibration", "simulate_calibration", "working_volume"]


@dataclass(frozen=True)
class SimulatedCalibration:
    """Simulated calibration observations: transmitter (K,), point (K,), sweep (K, 2) rad (noisy),
    points (P, 3) true positions, bar (2,) the scale bar's point indices (the last two), bad (K,) bool
    observations given a gross error."""

    transmitter: np.ndarray
    point: np.ndarray
    sweep: np.ndarray
    points: np.ndarray
    bar: np.ndarray
    bad: np.ndarray


def working_volume(room: Room) -> np.ndarray:
    """The box calibration points are drawn from, (3, 2) [[x0, x1], [y0, y1], [z0, z1]]: the room's floor
    bounds (else the transmitters' extent ± 2 m) and heights from 1.5 m below the lowest transmitter
    (not below 0.2 m) to 0.7 m above the highest."""
    P = room.positions
    if room.floor is not None:
        xy = np.array(room.floor, dtype=float)
    else:
        xy = np.stack([P[:, :2].min(0) - 2.0, P[:, :2].max(0) + 2.0], 1)
    z = np.array([max(0.2, P[:, 2].min() - 1.5), P[:, 2].max() + 0.7])
    return np.concatenate([xy, z[None]], 0)


def simulate_calibration(room: Room, n_points: int, sigma: float, rng: np.random.Generator, *,
                         bar_length: float = 1.0, bad_rays: int = 0, min_views: int = 2) -> SimulatedCalibration:
    """Noisy calibration observations of ``n_points`` random points (and a scale bar) in ``room``.

    Points are drawn uniformly in :func:`working_volume`, kept where at least ``min_views``
    transmitters cover them (:func:`roverbed.igps.geometry.sweep_angles` not NaN) and at least 0.5 m
    from every transmitter; the scale bar (length ``bar_length``, random centre and direction) adds two
    more points, the last two. Every seen sweep angle gets N(0, σ²) noise; ``bad_rays`` random
    observations get a gross error of 0.05°–0.5° on one angle (a reflection).
    """
    if n_points < 0 or bad_rays < 0:
        raise ValueError("`n_points` and `bad_rays` must be non-negative")
    if not sigma >= 0:
        raise ValueError("`sigma` must be non-negative")
    if not bar_length > 0:
        raise ValueError("`bar_length` must be positive")
    vol = working_volume(room)

    def draw(n):
        return vol[:, 0] + rng.random((n, 3)) * (vol[:, 1] - vol[:, 0])

    def good(p):
        s = sweep_angles(room, p)
        views = np.all(np.isfinite(s), -1)
        far = np.all(np.linalg.norm(p[:, None, :] - room.positions, axis=-1) > 0.5, 1)
        return (views.sum(1) >= min_views) & far

    pts = np.empty((0, 3))
    for _ in range(200):
        if pts.shape[0] >= n_points:
            break
        c = draw(max(4 * (n_points - pts.shape[0]), 16))
        pts = np.concatenate([pts, c[good(c)]])
    if pts.shape[0] < n_points:
        raise InputError("the room covers too little of its working volume to place the points")
    pts = pts[:n_points]
    for _ in range(200):
        c = draw(64)
        u = unit(rng.normal(size=(64, 3)))
        a, b = c - 0.5 * bar_length * u, c + 0.5 * bar_length * u
        ok = good(a) & good(b)
        if ok.any():
            k = int(np.argmax(ok))
            pts = np.concatenate([pts, a[k:k + 1], b[k:k + 1]])
            break
    else:
        raise InputError(f"cannot place a {bar_length:g} m scale bar where two transmitters see both ends")
    s = sweep_angles(room, pts)
    seen = np.all(np.isfinite(s), -1)
    pi_, ti_ = np.nonzero(seen)
    sw = s[pi_, ti_] + sigma * rng.normal(size=(pi_.size, 2))
    bad = np.zeros(pi_.size, dtype=bool)
    if bad_rays:
        k = rng.choice(pi_.size, size=min(bad_rays, pi_.size), replace=False)
        bad[k] = True
        fan = rng.integers(0, 2, size=k.size)
        sw[k, fan] += np.radians(rng.uniform(0.05, 0.5, size=k.size)) * rng.choice([-1.0, 1.0], size=k.size)
    sw = np.mod(sw, 2 * math.pi)
    n = pts.shape[0]
    return SimulatedCalibration(ti_.astype(np.int64), pi_.astype(np.int64), sw, pts,
                                np.array([n - 2, n - 1]), bad)
