"""The gauge: which similarity of the room the calibration reports, and maps between frames.

Angles fix the layout only up to a similarity (7 degrees of freedom). The thesis fixes
transmitter 1 at the origin with its spin axis along Z, and transmitter 2 on the X axis; that is 8
constraints (with the scale bar) and holds only when transmitter 2 is level in transmitter 1's
frame. The parameters the thesis actually eliminates — X, Y, Z and the tilt about x of transmitter
1, Y and Z of transmitter 2 — are 6, and with the scale they make a consistent 7-dof gauge, which
roverbed uses:

* transmitter 1 (the lowest id) at the origin;
* transmitter 2 (the next id) on the +X axis (Y = Z = 0);
* transmitter 1's spin axis in the XZ plane, pointing to +Z (its rotation is Ry(β)·Rz(γ));
* the scale from the scale bar: two observed points a known distance apart.

Surveyed points (known coordinates) may be given instead of, or beside, the scale bar; the solution
is then mapped into their frame by a similarity (:func:`similarity_transform`, Umeyama's method) —
the "simple linear transformation" of 1.1.2 — and :func:`survey_frame_cov` carries the frame's own
uncertainty into the transmitters' covariance.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from ..._validate import InputError
from ..room import Room, Transmitter
from .model import unit

__all__ = ["similarity_transform", "transform_room", "to_gauge", "gauge_frame", "survey_frame_cov"]


def similarity_transform(src: np.ndarray, dst: np.ndarray, *, with_scale: bool = True
                         ) -> tuple[float, np.ndarray, np.ndarray]:
    """Least-squares similarity ``dst ≈ s·R·src + t`` (Umeyama 1991) for point sets (N, 3), N ≥ 3.

    Returns (s, R (3, 3) proper rotation, t (3,)); s = 1 when ``with_scale`` is False.
    """
    a = np.asarray(src, dtype=float)
    b = np.asarray(dst, dtype=float)
    if a.ndim != 2 or a.shape[1] != 3 or a.shape != b.shape:
        raise ValueError(f"Expected `src` and `dst` to have the same shape (N, 3), got {a.shape} and {b.shape}.")
    if a.shape[0] < 3:
        raise ValueError("`src` needs at least 3 points")
    ma, mb = a.mean(0), b.mean(0)
    A, B = a - ma, b - mb
    U, S, Vt = np.linalg.svd(B.T @ A / a.shape[0])
    D = np.ones(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        D[2] = -1.0
    R = U @ np.diag(D) @ Vt
    s = float((S * D).sum() / (A**2).sum(1).mean()) if with_scale else 1.0
    return s, R, mb - s * R @ ma


def transform_room(room: Room, s: float, R: np.ndarray, t: np.ndarray, name: str | None = None) -> Room:
    """The room mapped by the similarity x → s·R·x + t (transmitter positions and orientations)."""
    txs = []
    for tr in room.transmitters:
        p = s * R @ np.asarray(tr.position) + t
        Q = R @ tr.matrix
        txs.append(Transmitter(tr.id, tuple(float(v) for v in p),
                               tuple(float(v) for v in Rotation.from_matrix(Q).as_euler("xyz")), tr.spin_hz, tr.fans))
    return Room(tuple(txs), name=name or room.name, floor=None)


def gauge_frame(T1: np.ndarray, T2: np.ndarray, a1: np.ndarray) -> np.ndarray:
    """Rotation G (rows ex', ey', ez') putting T2 − T1 on +X and the spin axis a1 in the XZ plane, +Z side."""
    ex = unit(T2 - T1)
    ey = np.cross(a1, ex)
    n = np.linalg.norm(ey)
    if n < 1e-6:
        raise InputError("transmitter 2 lies on transmitter 1's spin axis: the gauge (transmitter 2 on the X axis, "
                         "transmitter 1's spin axis in the XZ plane) is undefined")
    ey /= n
    return np.stack([ex, ey, np.cross(ex, ey)])


def to_gauge(room: Room) -> tuple[Room, np.ndarray, np.ndarray]:
    """The room in the calibration gauge (rigid motion, no scaling): its first transmitter at the
    origin with its spin axis in the XZ plane (+Z side), its second on the +X axis.

    Returns (room in the gauge, R (3, 3), t (3,)) with x_gauge = R·x + t.
    """
    G = gauge_frame(room.positions[0], room.positions[1], room.spin_axes[0])
    t = -G @ room.positions[0]
    return transform_room(room, 1.0, G, t), G, t


def survey_frame_cov(B, x, Ccc, Y, Z, Dinv, pts_here, survey_point, survey_xyz, bar, bar_length):
    """Covariance (unit variance) of the transmitter positions and orientations in the surveyed frame,
    (M, 3, 3) each: the frame itself is fitted to estimated points, so its uncertainty is carried by a
    first-order (finite-difference) propagation of the map unit-gauge parameters → surveyed frame."""
    nc = B.n_tx
    rows = [int(np.searchsorted(pts_here, p)) for p in survey_point]
    if bar is not None:
        rows += [int(np.searchsorted(pts_here, p)) for p in bar]
    S = len(survey_point)
    Xset0 = x[nc:].reshape(-1, 3)[rows]

    def fmap(xc, Xset):
        xx = x.copy()
        xx[:nc] = xc
        Qm, Tm, _, _ = B.unpack(xx)
        sc = 1.0 if bar is None else bar_length / np.linalg.norm(Xset[S] - Xset[S + 1])
        ss, Rs, ts = similarity_transform(sc * Xset[:S], survey_xyz, with_scale=bar is None)
        return ss * sc * Tm @ Rs.T + ts, np.einsum("ij,mjk->mik", Rs, Qm)

    T0, Q0 = fmap(x[:nc], Xset0)
    z0 = np.concatenate([x[:nc], Xset0.ravel()])
    h = 1e-7
    GT, GR = [], []
    for j in range(z0.size):
        z = z0.copy()
        z[j] += h
        T1, Q1 = fmap(z[:nc], z[nc:].reshape(-1, 3))
        GT.append(((T1 - T0) / h).ravel())
        GR.append((Rotation.from_matrix(Q1) * Rotation.from_matrix(Q0).inv()).as_rotvec().ravel() / h)
    GT, GR = np.array(GT).T, np.array(GR).T
    Cz = np.zeros((z0.size, z0.size))
    Cz[:nc, :nc] = Ccc
    for a, ka in enumerate(rows):
        Cz[:nc, nc + 3 * a:nc + 3 * a + 3] = -Ccc @ Y[ka].T
        Cz[nc + 3 * a:nc + 3 * a + 3, :nc] = -Y[ka] @ Ccc
        for b, kb in enumerate(rows):
            blk = Z[ka] @ Y[kb].T + (Dinv[ka] if ka == kb else 0.0)
            Cz[nc + 3 * a:nc + 3 * a + 3, nc + 3 * b:nc + 3 * b + 3] = blk
    M = T0.shape[0]
    pos = (GT @ Cz @ GT.T).reshape(M, 3, M, 3)[np.arange(M), :, np.arange(M), :]
    rot = (GR @ Cz @ GR.T).reshape(M, 3, M, 3)[np.arange(M), :, np.arange(M), :]
    return pos, rot

