"""Transmitter geometry: sweep timings ↔ sweep angles ↔ fan-plane normals (thesis 1.1.2–1.1.3).

A transmitter's head spins about its z axis at ``spin_hz`` revolutions per second, in the positive
sense (right-hand rule), and its strobe flashes when the head angle is 0. Fan ``j`` is a half-plane
through the transmitter centre; at head angle θ its normal and centre ray are ``Rz(θ)·n0_j`` and
``Rz(θ)·f0_j`` (see :mod:`roverbed.igps.room` for n0, f0). The receiver at ``R`` is hit by fan ``j``
of transmitter ``i`` at the head angle θ_ij for which (eq. 1.1)

    N_ij · (R − T_i) = 0,   N_ij = Q_i · Rz(θ_ij) · n0_j          (eq. 1.2)

and ``R`` lies on the fan's side of the spin axis (the half-plane, so no mirror ambiguity). A fan with
a conical component can sweep a receiver near the edge of its coverage twice per turn, both times on
its half-plane; the crossing with the larger component along the fan's centre ray is returned.

Writing the receiver in the transmitter frame as (ρ cos ψ, ρ sin ψ, h) and n0 = (a, b, c), the
crossing condition is ``a cos u − b sin u = −c h / ρ`` with ``u = θ − ψ``. For the ideal fans
(slant ±φ, no conical component, offset θ_off) it reads ``sin(θ − θ_off − ψ) = ± tan φ · tan e`` with
the elevation ``e = atan2(h, ρ)``: the two fans cross at ψ − θ_off ± asin(tan φ tan e), so the gap
between them gives the elevation and their mean the azimuth. A receiver steeper than 90° − φ
above or below the spin plane is outside the fans' coverage and gets NaN.

The *sweep angles* are the head angles θ_i1, θ_i2 in [0, 2π); the *timings* are the times from
the strobe to each fan's pulse, θ / (2π · spin_hz). The receiver's *azimuth and elevation* are those
of the direction ``n_i1 × n_i2`` (transmitter frame), the line that lies in both fan planes.

All functions take a leading batch axis: points (B, 3) → sweep angles (B, M, 2).
"""

from __future__ import annotations

import math

import numpy as np
from .._jit import njit

from .room import Room

__all__ = ["sweep_angles", "sweep_angles_local", "timings_from_sweep", "sweep_from_timings", "fan_normals",
           "directions_from_sweep", "azel_from_sweep", "sweep_from_azel", "angle_jacobian"]

TWO_PI = 2.0 * math.pi


@njit(cache=True, nogil=True)
def _crossing(rho, psi, r0, r1, r2, c, A, beta, f):
    """The crossing of :func:`_sweep_one` for the transmitter-frame point r given its ρ = hypot(r0,
    r1) and ψ = atan2(r1, r0) and the fan's A = hypot(a, b) and β = atan2(b, a) (the receiver
    computes them once for many fans and points): (head angle — NaN if never —, the branch's sign
    s, x = −c r2 / (ρ A))."""
    if rho < 1e-12 or A < 1e-12:
        return math.nan, 0.0, math.nan
    x = -c * r2 / (rho * A)
    if x > 1.0 or x < -1.0:
        return math.nan, 0.0, x
    ac = math.acos(x)
    best = math.nan
    best_s = 0.0
    best_dot = 0.0
    for s in (1.0, -1.0):
        th = psi - beta + s * ac
        ct, st = math.cos(th), math.sin(th)
        dot = (f[0] * ct - f[1] * st) * r0 + (f[0] * st + f[1] * ct) * r1 + f[2] * r2
        if dot > best_dot:
            best_dot = dot
            best = th
            best_s = s
    if math.isnan(best):
        return best, 0.0, x
    return best % TWO_PI, best_s, x


@njit(cache=True, nogil=True)
def _sweep_one(r0: float, r1: float, r2: float, n0: np.ndarray, f0: np.ndarray) -> float:
    """Head angle at which the fan (n0, f0) crosses the transmitter-frame point r; NaN if never."""
    return _crossing(math.hypot(r0, r1), math.atan2(r1, r0), r0, r1, r2, n0[2], math.hypot(n0[0], n0[1]),
                     math.atan2(n0[1], n0[0]), f0)[0]


@njit(cache=True, nogil=True)
def _sweep_kernel(points, T, Q, n0, f0, out):
    B = points.shape[0]
    M = T.shape[0]
    for k in range(B):
        for i in range(M):
            d0 = points[k, 0] - T[i, 0]
            d1 = points[k, 1] - T[i, 1]
            d2 = points[k, 2] - T[i, 2]
            r0 = Q[i, 0, 0] * d0 + Q[i, 1, 0] * d1 + Q[i, 2, 0] * d2
            r1 = Q[i, 0, 1] * d0 + Q[i, 1, 1] * d1 + Q[i, 2, 1] * d2
            r2 = Q[i, 0, 2] * d0 + Q[i, 1, 2] * d1 + Q[i, 2, 2] * d2
            for j in range(2):
                out[k, i, j] = _sweep_one(r0, r1, r2, n0[i, j], f0[i, j])


@njit(cache=True, nogil=True)
def _sweep_local_kernel(r, n0, f0, out):
    B, M = r.shape[0], r.shape[1]
    for k in range(B):
        for i in range(M):
            for j in range(2):
                out[k, i, j] = _sweep_one(r[k, i, 0], r[k, i, 1], r[k, i, 2], n0[i, j], f0[i, j])


def _points(points: np.ndarray, name: str = "points") -> np.ndarray:
    p = np.asarray(points, dtype=float)
    if p.ndim == 0 or p.shape[-1] != 3:
        raise ValueError(f"Expected `{name}` to have shape (..., 3), got {p.shape}.")
    return p


def _per_fan(room: Room, values: np.ndarray, name: str) -> np.ndarray:
    """``values`` as floats of shape (..., M, 2); a shape that does not say which transmitter and fan is refused."""
    v = np.asarray(values, dtype=float)
    if v.ndim < 2 or v.shape[-2:] != (len(room), 2):
        raise ValueError(f"Expected `{name}` to have shape (..., {len(room)}, 2), got {v.shape}.")
    return v


def sweep_angles(room: Room, points: np.ndarray) -> np.ndarray:
    """Sweep angles of receivers at ``points`` (..., 3): shape (..., M, 2), radians in [0, 2π), NaN outside coverage."""
    p = _points(points)
    flat = np.ascontiguousarray(p.reshape(-1, 3))
    out = np.empty((flat.shape[0], len(room), 2))
    _sweep_kernel(flat, room.positions, room.matrices, room.normals0, room.rays0, out)
    return out.reshape(p.shape[:-1] + (len(room), 2))


def sweep_angles_local(room: Room, local: np.ndarray) -> np.ndarray:
    """Sweep angles of transmitter-frame points ``local`` (..., M, 3) → (..., M, 2)."""
    r = np.asarray(local, dtype=float)
    if r.ndim < 2 or r.shape[-2:] != (len(room), 3):
        raise ValueError(f"Expected `local` to have shape (..., {len(room)}, 3), got {r.shape}.")
    flat = np.ascontiguousarray(r.reshape(-1, len(room), 3))
    out = np.empty((flat.shape[0], len(room), 2))
    _sweep_local_kernel(flat, room.normals0, room.rays0, out)
    return out.reshape(r.shape[:-1] + (2,))


def timings_from_sweep(room: Room, sweep: np.ndarray) -> np.ndarray:
    """Strobe-to-pulse times (s) from sweep angles (..., M, 2)."""
    s = _per_fan(room, sweep, "sweep")
    return np.mod(s, TWO_PI) / (TWO_PI * room.spin_hz[:, None])


def sweep_from_timings(room: Room, timings: np.ndarray) -> np.ndarray:
    """Sweep angles (rad, in [0, 2π)) from strobe-to-pulse times (..., M, 2)."""
    t = _per_fan(room, timings, "timings")
    return np.mod(TWO_PI * room.spin_hz[:, None] * t, TWO_PI)


def _head_vectors(v0: np.ndarray, sweep: np.ndarray) -> np.ndarray:
    """Rz(θ)·v0 for v0 (M, 2, 3) and θ (..., M, 2) → (..., M, 2, 3), transmitter frame."""
    c, s = np.cos(sweep), np.sin(sweep)
    x = v0[..., 0] * c - v0[..., 1] * s
    y = v0[..., 0] * s + v0[..., 1] * c
    z = np.broadcast_to(v0[..., 2], x.shape)
    return np.stack([x, y, z], axis=-1)


def fan_normals(room: Room, sweep: np.ndarray) -> np.ndarray:
    """Room-frame fan-plane normals N_ij (eq. 1.2) from sweep angles (..., M, 2) → (..., M, 2, 3)."""
    local = _head_vectors(room.normals0, _per_fan(room, sweep, "sweep"))
    return np.einsum("mab,...mjb->...mja", room.matrices, local)


def directions_from_sweep(room: Room, sweep: np.ndarray) -> np.ndarray:
    """Unit directions from each transmitter to the receiver, transmitter frame, (..., M, 3).

    The line common to both fan planes, oriented to the fans' side (the half-planes).
    """
    sweep = _per_fan(room, sweep, "sweep")
    n = _head_vectors(room.normals0, sweep)
    f = _head_vectors(room.rays0, sweep)
    d = np.cross(n[..., 0, :], n[..., 1, :])
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    sign = np.sign(np.einsum("...i,...i->...", d, f[..., 0, :]))
    return d * sign[..., None]


def azel_from_sweep(room: Room, sweep: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Azimuth in [0, 2π) and elevation in [−π/2, π/2] of the receiver in each transmitter's frame, (..., M)."""
    d = directions_from_sweep(room, sweep)
    az = np.mod(np.arctan2(d[..., 1], d[..., 0]), TWO_PI)
    el = np.arcsin(np.clip(d[..., 2], -1.0, 1.0))
    return az, el


def sweep_from_azel(room: Room, azimuth: np.ndarray, elevation: np.ndarray) -> np.ndarray:
    """Sweep angles (..., M, 2) of receivers seen at azimuth, elevation (..., M) in the transmitter frames."""
    try:
        az, el = np.broadcast_arrays(np.asarray(azimuth, dtype=float), np.asarray(elevation, dtype=float))
    except ValueError:
        raise ValueError(f"Expected `azimuth` and `elevation` to broadcast together, got shapes "
                         f"{np.shape(azimuth)} and {np.shape(elevation)}.") from None
    if az.ndim < 1 or az.shape[-1] != len(room):
        raise ValueError(f"Expected `azimuth` and `elevation` to have shape (..., {len(room)}), got {az.shape}.")
    local = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=-1)
    return sweep_angles_local(room, local)


def angle_jacobian(room: Room, points: np.ndarray, sweep: np.ndarray | None = None) -> np.ndarray:
    """∂θ_ij/∂R at the receiver positions: (..., M, 2, 3).

    Differentiating N(θ)·(R − T) = 0 gives dθ/dR = −N / ((a × N)·(R − T)) with ``a`` the spin axis,
    since dN/dθ = a × N.
    """
    p = _points(points)
    if sweep is None:
        sweep = sweep_angles(room, p)
    elif np.shape(sweep) != p.shape[:-1] + (len(room), 2):
        raise ValueError(f"Expected `sweep` to have shape {p.shape[:-1] + (len(room), 2)} (the points' batch "
                         f"shape, then {len(room)}, 2), got {np.shape(sweep)}.")
    N = fan_normals(room, sweep)
    axis = room.spin_axes[:, None, :]
    rel = p[..., None, :] - room.positions  # (..., M, 3)
    s = np.einsum("...mjk,...mk->...mj", np.cross(axis, N), rel)
    return -N / s[..., None]
