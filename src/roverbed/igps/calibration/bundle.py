"""The bundle adjustment: parameters, residuals and analytic sparse Jacobian, and the solver.

The bundle solves every transmitter pose (T_i, Q_i) and every point R_k at once by minimising the
angle residuals (:func:`~roverbed.igps.calibration.model.angle_residual`, thesis eq. 1.1–1.2) in the
gauge of :mod:`~roverbed.igps.calibration.gauge` with |T2 − T1| = 1 (the scale comes later).
``scipy.optimize.least_squares`` works on the analytic sparse Jacobian (LSMR steps; exact dense steps
where those stall). The derivative of e = atan2(−c, −s) with respect to r = Qᵀ(R − T) is
(s·u − c·v)/(s² + c²); a small world rotation φ of a transmitter moves r as the rotation of d = R − T.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.optimize import OptimizeResult, least_squares
from scipy.spatial.transform import Rotation

from .model import EY, angle_residual, left_jacobian, ry, rz

__all__ = ["Bundle", "BundleFit", "BundleSolver", "DENSE_MAX"]

DENSE_MAX = 800       # bundles with at most this many parameters may take exact (dense) trust-region steps


class Bundle:
    """Parameter layout, residuals and sparse Jacobian of the bundle in the gauge with |T2 − T1| = 1.

    x = [β, γ (transmitter 1: Q1 = Ry(β)·Rz(γ)), ω_2 (3), (ω_i, T_i) for i ≥ 3, R_k (3 each)] with
    Q_i = Exp(ω_i)·Q0_i; T1 = 0 and T2 = (1, 0, 0) are constants.
    """

    def __init__(self, Q0, tx, pt, u, P, sigma):
        self.M, self.P, self.Q0 = Q0.shape[0], P, Q0
        self.tx, self.pt = tx, pt
        self.u = u                                          # (K, 2, 3) measured fan normals, transmitter frame
        self.v = np.stack([-u[..., 1], u[..., 0], np.zeros(u.shape[:2])], -1)   # ez × u
        self.sigma = sigma
        M = self.M
        # column offsets: rotation columns per transmitter and position columns (−1 when constant)
        rot_col = np.zeros((M, 3), dtype=int)
        pos_col = np.full((M, 3), -1, dtype=int)
        rot_col[0, :2] = [0, 1]
        rot_col[0, 2] = -1
        rot_col[1] = [2, 3, 4]
        off = 5
        for i in range(2, M):
            rot_col[i] = off + np.arange(3)
            pos_col[i] = off + 3 + np.arange(3)
            off += 6
        self.n_tx = off
        self.rot_col, self.pos_col = rot_col, pos_col
        self.n = off + 3 * P
        K = tx.shape[0]
        rows = np.arange(2 * K).reshape(K, 2)
        # Jacobian structure: per residual row, 3 point columns, the rotation columns, the position columns
        pcol = off + 3 * pt[:, None] + np.arange(3)          # (K, 3)
        rc, pc = rot_col[tx], pos_col[tx]                   # (K, 3)
        blocks_r, blocks_c, self._masks = [], [], []
        for cols in (pcol, rc, pc):
            cc = np.broadcast_to(cols[:, None, :], (K, 2, 3))
            rr = np.broadcast_to(rows[:, :, None], (K, 2, 3))
            m = cc >= 0
            self._masks.append(m)
            blocks_r.append(rr[m])
            blocks_c.append(cc[m])
        self._rows = np.concatenate(blocks_r)
        self._cols = np.concatenate(blocks_c)
        self.sparsity = sp.csr_matrix((np.ones(self._rows.size), (self._rows, self._cols)), shape=(2 * K, self.n))

    def pack(self, Q1):
        b = math.atan2(Q1[0, 2], Q1[2, 2])
        Rzg = ry(-b) @ Q1
        x = np.zeros(self.n)
        x[0], x[1] = b, math.atan2(Rzg[1, 0], Rzg[0, 0])
        return x

    def unpack(self, x):
        M = self.M
        Q = np.empty((M, 3, 3))
        T = np.zeros((M, 3))
        Q[0] = ry(x[0]) @ rz(x[1])
        T[1] = [1.0, 0.0, 0.0]
        w = np.zeros((M, 3))
        w[1:] = x[self.rot_col[1:]]
        Q[1:] = Rotation.from_rotvec(w[1:]).as_matrix() @ self.Q0[1:]
        if M > 2:
            T[2:] = x[self.pos_col[2:]]
        R = x[self.n_tx:].reshape(self.P, 3)
        return Q, T, R, w

    def _parts(self, x):
        Q, T, R, w = self.unpack(x)
        d = R[self.pt] - T[self.tx]                          # (K, 3) world
        r = np.einsum("kji,kj->ki", Q[self.tx], d)            # Qᵀ d, transmitter frame
        s = np.einsum("kfi,ki->kf", self.v, r)
        c = np.einsum("kfi,ki->kf", self.u, r)
        return Q, T, R, w, d, r, s, c, angle_residual(c, s)

    def residuals(self, x):
        return (self._parts(x)[-1] / self.sigma).ravel()

    def jacobian(self, x):
        Q, T, R, w, d, r, s, c, e = self._parts(x)
        gl = (s[..., None] * self.u - c[..., None] * self.v) / (s**2 + c**2)[..., None]   # de/dr (K, 2, 3)
        g = np.einsum("kij,kfj->kfi", Q[self.tx], gl) / self.sigma      # de/dR, world
        gxd = np.cross(g, d[:, None, :])                                 # de/dφ (world small rotation)
        Jl = left_jacobian(w)
        drot = np.einsum("kfi,kij->kfj", gxd, Jl[self.tx])
        t0 = self.tx == 0
        a1 = Q[0][:, 2]
        drot[t0, :, 0] = gxd[t0] @ EY
        drot[t0, :, 1] = gxd[t0] @ a1
        data = np.concatenate([g[self._masks[0]], drot[self._masks[1]], -g[self._masks[2]]])
        return sp.csr_matrix((data, (self._rows, self._cols)), shape=(self.sparsity.shape))


@dataclass(frozen=True)
class BundleFit:
    """One solved bundle: the bundle (its layout), scipy's result, the poses Q (M, 3, 3) and T (M, 3), the
    points X (P, 3) (NaN for points not in it) and the indices of the points in it, ``points`` (P',)."""

    bundle: Bundle
    sol: OptimizeResult
    Q: np.ndarray
    T: np.ndarray
    X: np.ndarray
    points: np.ndarray


class BundleSolver:
    """Solves the bundle of a chosen subset of the observations (tx, pt, u: K observations of P points by
    M transmitters, u the measured fan normals (K, 2, 3)), counting residual evaluations (``nfev``) and
    keeping whether the last solve met its tolerances (``converged``)."""

    def __init__(self, tx: np.ndarray, pt: np.ndarray, u: np.ndarray, M: int, P: int, sigma: float,
                 progress: Callable[[str, int, float], None] | None = None):
        self.tx, self.pt, self.u, self.M, self.P, self.sigma = tx, pt, u, M, P, sigma
        self.progress = progress
        self.nfev = 0
        self.converged = True

    def run(self, Q: np.ndarray, T: np.ndarray, X: np.ndarray, mask: np.ndarray, loss: str, stage: str,
            tol: float = 1e-9, f_scale: float = 3.0, dense_max: int = DENSE_MAX) -> BundleFit:
        """Solve the bundle of the observations ``mask`` (K,) from poses Q, T and points X (in the unit
        gauge) with the ``least_squares`` loss ``loss``; ``stage`` names the step for ``progress``."""
        P, pt = self.P, self.pt
        pts_here = np.unique(pt[mask])
        remap = np.full(P, -1)
        remap[pts_here] = np.arange(pts_here.size)
        B = Bundle(Q, self.tx[mask], remap[pt[mask]], self.u[mask], pts_here.size, self.sigma)
        x0 = B.pack(Q[0])
        if self.M > 2:
            x0[B.pos_col[2:]] = T[2:]
        x0[B.n_tx:] = X[pts_here].ravel()

        def fun(x):
            r = B.residuals(x)
            self.nfev += 1
            if self.progress is not None:
                self.progress(stage, self.nfev, 0.5 * float(r @ r))
            return r

        # sparse LSMR trust-region steps; where they stall (ill-conditioned bundles) and the bundle is
        # small enough, exact steps on the dense Jacobian finish the job
        opts = dict(method="trf", loss=loss, f_scale=f_scale, x_scale="jac", ftol=tol, xtol=tol / 10, gtol=tol / 10)
        sol = least_squares(fun, x0, jac=B.jacobian, tr_solver="lsmr", max_nfev=80,
                            tr_options={"atol": 1e-10, "btol": 1e-10}, **opts)
        if sol.status == 0 and B.n <= dense_max:
            sol = least_squares(fun, sol.x, jac=lambda x: B.jacobian(x).toarray(), tr_solver="exact",
                                max_nfev=100, **opts)
        self.converged = sol.status > 0
        Qn, Tn, Rn, _ = B.unpack(sol.x)
        Xn = np.full((P, 3), np.nan)
        Xn[pts_here] = Rn
        return BundleFit(B, sol, Qn, Tn, Xn, pts_here)
