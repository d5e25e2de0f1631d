"""The iGPS error budget (thesis 1.1.4, Table 1.1) and its conversion to a position error.

Table 1.1 lists standard uncertainties by source, in four columns: a linear error (mm), an azimuth
angle error, an elevation angle error and a measurement error (arcsec). The measurement error
(rotation noise and sampling clock) is per revolution and shrinks with averaging; the rest does not.

Reading of the table. The thesis's totals are reproduced exactly by the root sum square of each column
when the rows are assigned as below: azimuth 2.99″ = RSS(1.00, 0.25, 1.00, 2.50, 0.80), elevation 2.37″ =
RSS(2.00, 1.00, 0.80) — beam shape α and head wobble move the vertical angle, as the text says —
and measurement 5.07″ = RSS(5.00, 0.82). The linear column prints 0.03 mm three times but totals
0.04 mm, which is the RSS of the two receiver entries (0.042 mm); with the mis-closure's 0.03 mm it
would be 0.052 mm. :func:`rss_totals` returns the column RSS over the rows it is given, so
``rss_totals(TABLE_1_1)`` has linear 0.052 mm and ``rss_totals(receiver rows)`` the thesis's 0.04.

How the simulated receiver uses each row (``kind``): ``static`` errors are drawn once per run and
transmitter (calibration, beam shape, beam steering and head wobble over time and temperature,
mis-closure) or per receiver (detector offset): they bias fixes but do not scatter them; ``sample``
errors are drawn for every output sample and are not reduced by averaging (beam symmetry,
amplifier, detector symmetry); ``averaged`` errors are drawn per revolution and averaged
(rotation noise, sampling clock), so an output sample that averages n revolutions has them
reduced by √n.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from ..units import ARCSEC, MM
from .fix import _inv3_batch
from .geometry import angle_jacobian, sweep_angles
from .room import Room

__all__ = ["BudgetEntry", "TABLE_1_1", "BudgetTotals", "rss_totals", "AMPLIFIER_NEAR_ARCSEC",
           "AMPLIFIER_FAR_ARCSEC", "AMPLIFIER_NEAR_RANGE_M", "revolutions_averaged", "PositionError",
           "position_error"]


@dataclass(frozen=True)
class BudgetEntry:
    """One row of Table 1.1: standard uncertainties (mm, arcsec) and how the error behaves."""

    source: str
    group: str
    linear_mm: float = 0.0
    azimuth_arcsec: float = 0.0
    elevation_arcsec: float = 0.0
    measurement_arcsec: float = 0.0
    kind: str = "static"  # static | sample | averaged


AMPLIFIER_NEAR_ARCSEC = 2.5
AMPLIFIER_FAR_ARCSEC = 0.5
AMPLIFIER_NEAR_RANGE_M = 10.0

TABLE_1_1: tuple[BudgetEntry, ...] = (
    BudgetEntry("Calibration of phi and theta", "Transmitter calibration", azimuth_arcsec=1.00),
    BudgetEntry("Beam shape - alpha", "Transmitter calibration", elevation_arcsec=2.00),
    BudgetEntry("Beam steering", "Other transmitter error sources", azimuth_arcsec=0.25),
    BudgetEntry("Head wobble", "Other transmitter error sources", elevation_arcsec=1.00),
    BudgetEntry("Beam symmetry", "Other transmitter error sources", azimuth_arcsec=1.00, kind="sample"),
    BudgetEntry("Rotation noise", "Other transmitter error sources", measurement_arcsec=5.00, kind="averaged"),
    BudgetEntry("Detector offset", "Receiver calibration", linear_mm=0.03),
    BudgetEntry("Detector symmetry", "Other receiver error sources", linear_mm=0.03, kind="sample"),
    BudgetEntry("Amplifier", "Other receiver error sources", azimuth_arcsec=AMPLIFIER_NEAR_ARCSEC, kind="sample"),
    BudgetEntry("Sampling clock", "Other receiver error sources", measurement_arcsec=0.82, kind="averaged"),
    BudgetEntry("Mis-closure of the bundle", "Setup", linear_mm=0.03, azimuth_arcsec=0.80, elevation_arcsec=0.80),
)
"""Table 1.1 as data. The amplifier row carries its near value (within 10 m); beyond 10 m it is 0.5″."""


@dataclass(frozen=True)
class BudgetTotals:
    linear_mm: float
    azimuth_arcsec: float
    elevation_arcsec: float
    measurement_arcsec: float


def rss_totals(entries: Iterable[BudgetEntry] = TABLE_1_1) -> BudgetTotals:
    """Root sum square of each column of the given rows."""
    entries = list(entries)

    def rss(attr: str) -> float:
        return math.sqrt(sum(getattr(e, attr) ** 2 for e in entries))

    return BudgetTotals(rss("linear_mm"), rss("azimuth_arcsec"), rss("elevation_arcsec"), rss("measurement_arcsec"))


def revolutions_averaged(spin_hz: np.ndarray | float, rate_hz: float) -> np.ndarray:
    """Revolutions a receiver averages into one output sample: ⌊spin / rate⌋, at least 1."""
    return np.maximum(np.floor(np.asarray(spin_hz, dtype=float) / rate_hz + 1e-9), 1.0)


def _amplifier_arcsec(entry: BudgetEntry, distance: np.ndarray) -> np.ndarray:
    if entry.source != "Amplifier":
        return np.full(distance.shape, entry.azimuth_arcsec)
    return np.where(distance <= AMPLIFIER_NEAR_RANGE_M, entry.azimuth_arcsec,
                    AMPLIFIER_FAR_ARCSEC * entry.azimuth_arcsec / AMPLIFIER_NEAR_ARCSEC)


def angle_variances(entries: Iterable[BudgetEntry], distance: np.ndarray, revolutions: np.ndarray,
                    kinds: Iterable[str] = ("static", "sample", "averaged")) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Azimuth, elevation and per-fan measurement variances (rad²) for receivers at ``distance``
    (..., M) from each transmitter, from the rows of the given kinds."""
    kinds = set(kinds)
    distance = np.asarray(distance, dtype=float)
    va = np.zeros(distance.shape)
    ve = np.zeros(distance.shape)
    vm = np.zeros(distance.shape)
    for e in entries:
        if e.kind not in kinds:
            continue
        va = va + (_amplifier_arcsec(e, distance) * ARCSEC) ** 2
        ve = ve + (e.elevation_arcsec * ARCSEC) ** 2
        vm = vm + (e.measurement_arcsec * ARCSEC) ** 2 / (revolutions if e.kind == "averaged" else 1.0)
    return va, ve, vm


def linear_variance(entries: Iterable[BudgetEntry], kinds: Iterable[str] = ("static", "sample", "averaged")) -> float:
    """Per-axis variance (m²) of the linear (receiver-side) errors of the given kinds."""
    kinds = set(kinds)
    return sum((e.linear_mm * MM) ** 2 for e in entries if e.kind in kinds)


def sweep_covariance(room: Room, points: np.ndarray, va: np.ndarray, ve: np.ndarray, vm: np.ndarray,
                     step: float = 1e-6) -> np.ndarray:
    """2×2 covariance of each transmitter's sweep-angle pair, (..., M, 2, 2).

    An azimuth error turns both fans' crossings by the same angle; an elevation error moves them
    apart by ∂θ_j/∂e (computed by central differences of the geometry); measurement errors are
    independent per fan.
    """
    from .geometry import directions_from_sweep, sweep_from_azel

    sweep = sweep_angles(room, points)
    d = directions_from_sweep(room, sweep)
    az = np.arctan2(d[..., 1], d[..., 0])
    el = np.arcsin(np.clip(d[..., 2], -1, 1))
    up = sweep_from_azel(room, az, el + step)
    dn = sweep_from_azel(room, az, el - step)
    je = np.angle(np.exp(1j * (up - dn))) / (2 * step)  # (..., M, 2)
    C = np.empty(sweep.shape[:-1] + (2, 2))
    for a in range(2):
        for b in range(2):
            C[..., a, b] = va + je[..., a] * je[..., b] * ve + (vm if a == b else 0.0)
    return C


@dataclass(frozen=True)
class PositionError:
    """Predicted position error at receiver points: covariance (..., 3, 3) in m², and the total
    RSS error sqrt(trace) in mm including the linear errors."""

    covariance: np.ndarray
    total_mm: np.ndarray


def position_error(room: Room, points: np.ndarray, rate_hz: float, *, entries: Iterable[BudgetEntry] = TABLE_1_1,
                   kinds: Iterable[str] = ("static", "sample", "averaged")) -> PositionError:
    """Convert the budget into a position error for a layout and receiver positions (thesis 1.1.4).

    The angle errors are propagated through the fix's geometry: with J the sweep-angle Jacobian
    ∂θ/∂R (2 rows per transmitter) and C the sweep-pair covariance, the position covariance is
    (Σ Jᵀ C⁻¹ J)⁻¹; the linear errors add isotropically. Transmitters out of coverage are left out.
    """
    entries = tuple(entries)
    p = np.asarray(points, dtype=float)
    flat = p.reshape(-1, 3)
    dist = np.linalg.norm(flat[:, None, :] - room.positions, axis=-1)
    revs = revolutions_averaged(room.spin_hz, rate_hz)
    va, ve, vm = angle_variances(entries, dist, np.broadcast_to(revs, dist.shape), kinds)
    C = sweep_covariance(room, flat, va, ve, vm)
    J = angle_jacobian(room, flat)  # (B, M, 2, 3)
    seen = np.all(np.isfinite(J), axis=(-1, -2))
    Ci = np.linalg.inv(np.where(seen[..., None, None], C, np.eye(2)))
    Jz = np.where(seen[..., None, None], J, 0.0)
    H = np.einsum("bmia,bmij,bmjc->bac", Jz, Ci, Jz)
    cov = _inv3_batch(H) + np.eye(3) * linear_variance(entries, kinds)
    total = np.sqrt(np.trace(cov, axis1=-2, axis2=-1)) / MM
    return PositionError(cov.reshape(p.shape[:-1] + (3, 3)), total.reshape(p.shape[:-1]))
