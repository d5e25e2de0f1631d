"""The large-fleet sensor model: a fix drawn from a precomputed map of the full model's linearised fix.

The full sensor model (:class:`roverbed.igps.receiver.SimulatedReceivers` then
:func:`roverbed.igps.fix.solve_fixes`) costs about 1.9 µs a rover-step (the sweep angles, their
noise, four Gauss–Newton steps). For a fleet of ten or a hundred thousand rovers, the
``"gaussian"`` sensor model (a mission's ``[sensor] model = "gaussian"``) gives each rover the fix
the full model gives to first order instead: its true position plus a bias and a Gaussian error
whose covariance is the full model's at that point, from a map computed once per room, receiver
configuration and receiver height (:func:`fix_map`, kept for the process).

**The map** (:class:`FixMap`): on a grid of ``spacing_m`` (:data:`GRID_SPACING_M`, 5 cm) over the
room's floor, at the receiver's height, each cell's centre ``p`` gives, from the receiver's own
kernel (:func:`roverbed.igps.receiver._measure_kernel`, run noiseless at ``p``: the sweep angles
and the sweep-pair covariances it reports) and the sweep-angle Jacobian ``J = ∂θ/∂R``
(:func:`roverbed.igps.geometry.angle_jacobian`):

* the fix's gain ``G = (Jᵀ W J)⁻¹ Jᵀ W``, with ``W`` the weights the solver uses (the inverse of the
  receiver's reported covariance of each transmitter's sweep pair — the whole budget, static rows
  included — or the solver's default angle sigma for noiseless receivers), over the transmitters
  whose fans both cross ``p``;
* the covariance the fix reports, ``(Jᵀ W J)⁻¹`` (what the onboard filter is given);
* the covariance of its error from sample to sample, ``G C_s Gᵀ + σ_l² I``, with ``C_s`` the
  sweep-pair covariance of the budget's per-sample and averaged rows (the errors drawn anew for
  every sample) and ``σ_l`` the per-sample linear error (detector symmetry), and its Cholesky
  factor ``L``;
* the sensitivity of the fix to the room's static errors, ``S = G D`` (D: an azimuth error turns
  both fans' crossings by itself, an elevation error moves fan j by ∂θ_j/∂e, the receiver's
  closed form), so a run's bias there is ``S @ (static_az, static_el)``; a receiver's static
  linear error (detector offset) moves its fix by itself;
* whether the full model gives a fix there: at least two transmitters whose fans both cross the
  point (none below a transmitter, none out of its fans' coverage), a geometry that is not
  degenerate (the solver's tests: the planes' linear start, the trace of the covariance within
  ``max_position_std²``), and the status the fix would carry (OK with three transmitters or more,
  UNCHECKED with two).

**A fix** (:func:`_gaussian_rows`, the same kernel on the reference and the compiled path): the
receiver's true position ``p`` looks up its cell — *the nearest cell*: the cell ``p`` lies in,
no interpolation — and, where the map gives a fix there, is

    fix = p + b(cell) + static_linear + L(cell) z,   z ~ N(0, I₃)   (three draws per sample)

with the cell's reported covariance. Outside the floor, or where the full model gives none, no
fix (NaN; TOO_FEW or DEGENERATE).

**What it omits**, and what that moves: the full model's second-order terms (the fix's
nonlinearity over the error's few-tenths-of-a-millimetre scale; the covariance evaluated at the
fix instead of at the true point); the nearest cell's step (within a 5 cm cell the covariance is
the centre's, and the edges where a fix starts or stops are placed to within half a cell); the χ²
gate's false alarms (the full model's solver refuses a consistent fix with probability 1e-4;
this model never); multipath outliers, random occlusion and walls (a mission cannot set them;
:class:`GaussianFixes` refuses a receiver configuration with any of them rather than leave them
out). Tests hold the map's covariance to the full model's empirical covariance at points of the
room, the draws to the map, and the closed loop of a line run to the full model's.
"""

from __future__ import annotations

import inspect
import math
from dataclasses import dataclass

import numpy as np
from .._jit import njit

from .._validate import InputError
from .budget import AMPLIFIER_NEAR_RANGE_M, linear_variance
from .fix import FixResult, _inv3, solve_fixes
from .receiver import ALL_KINDS, ReceiverConfig, SimulatedReceivers, _elevation_slope, _local, _measure_kernel
from .room import Room, room_to_toml

__all__ = ["GRID_SPACING_M", "FixMap", "GaussianFixes", "fix_map", "SENSOR_MODELS"]

SENSOR_MODELS = ("full", "gaussian")
"""The sensor models a simulation can run: the full receiver and solver, or :class:`GaussianFixes`."""

GRID_SPACING_M = 0.05
"""The map's cell size, m: 360 × 360 cells over the thesis room's 18 m floor, 17.6 MB for its
table (17 numbers a cell) and 12.4 MB for its sensitivities (3 × 2M numbers a cell: 30.1 MB with
the thesis room's two transmitters, 42.5 MB with four); a run keeps its own copy of the table
(the bias of its static errors filled in). Built in 0.3–0.6 CPU s with two transmitters, 0.5–1.0 s
with four (the receiver's kernel at every cell centre, then one compiled pass;
``bench/bench_sim_parts.py``)."""

_SOLVER = inspect.signature(solve_fixes).parameters
_FIX_SIGMA = _SOLVER["sigma"].default               # noiseless receivers: the solver's default angle sigma
_MAX_VAR = _SOLVER["max_position_std"].default ** 2

# the table's columns: status code, bit mask of the transmitters used, L (l00 l10 l11 l20 l21 l22),
# the reported covariance (xx xy xz yy yz zz), the bias (x y z; filled per run)
_STATUS, _USED, _L, _C, _B = 0, 1, 2, 8, 14
_COLUMNS = 17


@njit(cache=True, nogil=True)
def _slopes(p, T, Q, n0, f0, out):
    """∂θ_ij/∂e at the points p (B, 3), as the receiver's covariance computes them (out (B, M, 2))."""
    M = T.shape[0]
    for b in range(p.shape[0]):
        for i in range(M):
            q0, q1, q2 = _local(T, Q, i, p[b, 0], p[b, 1], p[b, 2])
            rng_ = math.sqrt(q0 * q0 + q1 * q1 + q2 * q2)
            rho, psi = math.hypot(q0, q1), math.atan2(q1, q0)
            cos2 = (rho / rng_) ** 2
            for j in range(2):
                out[b, i, j] = _elevation_slope(rho, psi, q0, q1, q2, cos2, n0[i, j, 2],
                                                math.hypot(n0[i, j, 0], n0[i, j, 1]),
                                                math.atan2(n0[i, j, 1], n0[i, j, 0]), f0[i, j])


@njit(cache=True, nogil=True)
def _linearise(pts, sweep, c_all, c_s, je, Q, n0, T, axes, weighted, sigma, lin_var, max_var, table, sens):
    """The map's rows at the points pts (B, 3) from the receiver's noiseless sweep angles there
    (B, M, 2), its reported (c_all) and per-sample (c_s) sweep-pair covariances (B, M, 2, 2) and
    ∂θ/∂e (je): per point the sweep-angle Jacobian J = −N / ((a × N)·(R − T)) of the seen
    transmitters (both fans cross), the weights W (the inverse of c_all, or 1/sigma² for noiseless
    receivers), H = Σ Jᵀ W J, the reported covariance H⁻¹, the gain G = H⁻¹ Jᵀ W, the
    sample-to-sample covariance Σ G C_s Gᵀ + lin_var·I and its Cholesky factor, the sensitivity to
    the static errors, the status (the solver's tests: the planes' linear start, det H > 0, the
    trace of H⁻¹ within max_var)."""
    B, M = sweep.shape[0], sweep.shape[1]
    J = np.zeros((M, 2, 3))
    W = np.zeros((M, 2, 2))
    seen = np.zeros(M, dtype=np.bool_)
    H, Hi, Hl, Hli = np.zeros((3, 3)), np.zeros((3, 3)), np.zeros((3, 3)), np.zeros((3, 3))
    G = np.zeros((3, M, 2))
    C = np.zeros((3, 3))
    for b in range(B):
        H[:, :] = 0.0
        Hl[:, :] = 0.0
        n_seen = 0
        mask = 0
        for i in range(M):
            seen[i] = math.isfinite(sweep[b, i, 0]) and math.isfinite(sweep[b, i, 1])
            if not seen[i]:
                continue
            n_seen += 1
            mask += 1 << i
            r0, r1, r2 = pts[b, 0] - T[i, 0], pts[b, 1] - T[i, 1], pts[b, 2] - T[i, 2]
            a0, a1, a2 = axes[i, 0], axes[i, 1], axes[i, 2]
            for j in range(2):     # the fan's plane normal at its sweep angle (fix._fix_rows)
                ct, st = math.cos(sweep[b, i, j]), math.sin(sweep[b, i, j])
                hx = n0[i, j, 0] * ct - n0[i, j, 1] * st
                hy = n0[i, j, 0] * st + n0[i, j, 1] * ct
                hz = n0[i, j, 2]
                N0 = Q[i, 0, 0] * hx + Q[i, 0, 1] * hy + Q[i, 0, 2] * hz
                N1 = Q[i, 1, 0] * hx + Q[i, 1, 1] * hy + Q[i, 1, 2] * hz
                N2 = Q[i, 2, 0] * hx + Q[i, 2, 1] * hy + Q[i, 2, 2] * hz
                s = (a1 * N2 - a2 * N1) * r0 + (a2 * N0 - a0 * N2) * r1 + (a0 * N1 - a1 * N0) * r2
                J[i, j, 0], J[i, j, 1], J[i, j, 2] = -N0 / s, -N1 / s, -N2 / s
                n = (N0, N1, N2)
                for p in range(3):
                    for q in range(3):
                        Hl[p, q] += n[p] * n[q]
            if weighted:
                c00, c01, c10, c11 = c_all[b, i, 0, 0], c_all[b, i, 0, 1], c_all[b, i, 1, 0], c_all[b, i, 1, 1]
                det = c00 * c11 - c01 * c10
                W[i, 0, 0], W[i, 1, 1], W[i, 0, 1], W[i, 1, 0] = c11 / det, c00 / det, -c01 / det, -c10 / det
            else:
                W[i, 0, 0] = W[i, 1, 1] = 1.0 / sigma ** 2
                W[i, 0, 1] = W[i, 1, 0] = 0.0
            for p in range(3):
                for q in range(3):
                    for j in range(2):
                        for k in range(2):
                            H[p, q] += J[i, j, p] * W[i, j, k] * J[i, k, q]
        code = 2
        if n_seen >= 2:
            tr = Hl[0, 0] + Hl[1, 1] + Hl[2, 2]
            code = 3
            if _inv3(Hl, Hli) > 1e-14 * tr * tr * tr:
                det = _inv3(H, Hi)
                if det > 0.0 and math.isfinite(det) and Hi[0, 0] + Hi[1, 1] + Hi[2, 2] <= max_var:
                    code = 6 if n_seen == 2 else 0
        t = table[b]
        t[0] = code
        t[1] = mask
        for c in range(2, t.shape[0]):
            t[c] = math.nan
        sens[b, :, :] = 0.0
        if code != 0 and code != 6:
            continue
        for p in range(3):
            for i in range(M):
                for j in range(2):
                    g = 0.0
                    if seen[i]:
                        for q in range(3):
                            for k in range(2):
                                g += Hi[p, q] * J[i, k, q] * W[i, k, j]
                    G[p, i, j] = g
        for p in range(3):
            for q in range(3):
                v = lin_var if p == q else 0.0
                for i in range(M):
                    if seen[i]:
                        for j in range(2):
                            for k in range(2):
                                v += G[p, i, j] * c_s[b, i, j, k] * G[q, i, k]
                C[p, q] = v
        # the lower Cholesky factor (a zero pivot, a noiseless receiver's, gives a zero column)
        l00 = math.sqrt(max(C[0, 0], 0.0))
        l10 = C[1, 0] / l00 if l00 > 0.0 else 0.0
        l20 = C[2, 0] / l00 if l00 > 0.0 else 0.0
        l11 = math.sqrt(max(C[1, 1] - l10 * l10, 0.0))
        l21 = (C[2, 1] - l20 * l10) / l11 if l11 > 0.0 else 0.0
        l22 = math.sqrt(max(C[2, 2] - l20 * l20 - l21 * l21, 0.0))
        t[2], t[3], t[4], t[5], t[6], t[7] = l00, l10, l11, l20, l21, l22
        t[8], t[9], t[10], t[11], t[12], t[13] = Hi[0, 0], Hi[0, 1], Hi[0, 2], Hi[1, 1], Hi[1, 2], Hi[2, 2]
        t[14] = t[15] = t[16] = 0.0
        for p in range(3):
            for i in range(M):
                if seen[i]:   # an azimuth error turns both fans by itself, an elevation error fan j by je
                    sens[b, p, i] = G[p, i, 0] + G[p, i, 1]
                    sens[b, p, M + i] = G[p, i, 0] * je[b, i, 0] + G[p, i, 1] * je[b, i, 1]


@njit(cache=True, nogil=True)
def _gaussian_rows(lo, hi, p, z, static_linear, table, x0, y0, inv_h, pos, cov, status):
    """The fixes of receivers at p (B, 3), rows lo .. hi: the nearest cell's bias, factor and
    reported covariance, the standard normal draws z (B, 3) (module doc)."""
    ny, nx = table.shape[0], table.shape[1]
    for b in range(lo, hi):
        fx = (p[b, 0] - x0) * inv_h
        fy = (p[b, 1] - y0) * inv_h
        code = 2
        ix, iy = 0, 0
        if fx >= 0.0 and fy >= 0.0 and fx < nx and fy < ny:    # NaN is outside
            ix, iy = int(fx), int(fy)
            code = int(table[iy, ix, 0])
        status[b] = code
        if code != 0 and code != 6:
            for a in range(3):
                pos[b, a] = math.nan
                for c in range(3):
                    cov[b, a, c] = math.nan
            continue
        t = table[iy, ix]
        z0, z1, z2 = z[b, 0], z[b, 1], z[b, 2]
        pos[b, 0] = p[b, 0] + t[14] + static_linear[b, 0] + t[2] * z0
        pos[b, 1] = p[b, 1] + t[15] + static_linear[b, 1] + t[3] * z0 + t[4] * z1
        pos[b, 2] = p[b, 2] + t[16] + static_linear[b, 2] + t[5] * z0 + t[6] * z1 + t[7] * z2
        cov[b, 0, 0] = t[8]
        cov[b, 0, 1] = cov[b, 1, 0] = t[9]
        cov[b, 0, 2] = cov[b, 2, 0] = t[10]
        cov[b, 1, 1] = t[11]
        cov[b, 1, 2] = cov[b, 2, 1] = t[12]
        cov[b, 2, 2] = t[13]


@njit(cache=True, nogil=True)
def _gaussian_kernel(p, z, static_linear, table, x0, y0, inv_h, pos, cov, status):
    _gaussian_rows(0, p.shape[0], p, z, static_linear, table, x0, y0, inv_h, pos, cov, status)


@dataclass(frozen=True)
class FixMap:
    """The full model's linearised fix on a grid over the floor (module doc). Cell (iy, ix) is the
    square ``x0 + ix·h ≤ x < x0 + (ix+1)·h`` (likewise y) of side ``h = spacing_m``; its values are
    those at its centre, at ``height_m``.

    ``table`` (ny, nx, 17): the status code (:class:`~roverbed.igps.fix.FixStatus`: OK, UNCHECKED —
    a fix —, TOO_FEW, DEGENERATE), the bit mask of the transmitters used, the Cholesky factor of
    the sample-to-sample error covariance (6), the reported covariance (6), the bias (3, zero
    here: :meth:`table_for` fills it for a run's static errors). ``sensitivity`` (ny, nx, 3, 2M):
    ∂fix/∂(static_az, static_el) per transmitter."""

    x0: float
    y0: float
    spacing_m: float
    height_m: float
    table: np.ndarray
    sensitivity: np.ndarray

    @property
    def shape(self) -> tuple[int, int]:
        return self.table.shape[0], self.table.shape[1]

    @property
    def nbytes(self) -> int:
        return self.table.nbytes + self.sensitivity.nbytes

    def cell(self, xy) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(iy, ix, inside) of the cells the points ``xy`` (..., 2) lie in (the kernel's lookup)."""
        xy = np.asarray(xy, dtype=float)
        fx = (xy[..., 0] - self.x0) * (1.0 / self.spacing_m)
        fy = (xy[..., 1] - self.y0) * (1.0 / self.spacing_m)
        ny, nx = self.shape
        inside = (fx >= 0) & (fy >= 0) & (fx < nx) & (fy < ny)
        return np.where(inside, fy, 0).astype(int), np.where(inside, fx, 0).astype(int), inside

    def centre(self, iy, ix) -> np.ndarray:
        """The receiver position (..., 3) at the centre of cells (iy, ix)."""
        iy, ix = np.broadcast_arrays(np.asarray(iy), np.asarray(ix))
        h = self.spacing_m
        return np.stack([self.x0 + (ix + 0.5) * h, self.y0 + (iy + 0.5) * h, np.full(ix.shape, self.height_m)],
                        axis=-1)

    def _at(self, xy) -> np.ndarray:
        iy, ix, inside = self.cell(xy)
        t = self.table[iy, ix]
        return np.where(inside[..., None], t, np.where(np.arange(_COLUMNS) == _STATUS, 2.0, np.nan))

    def status(self, xy) -> np.ndarray:
        """The status code of the fix at ``xy`` (..., 2) (TOO_FEW outside the floor)."""
        return self._at(xy)[..., _STATUS].astype(np.int8)

    def noise_covariance(self, xy) -> np.ndarray:
        """The covariance of the fix's error from sample to sample at ``xy`` (..., 3, 3), m²: L Lᵀ."""
        return _unpack_lower(self._at(xy)[..., _L:_L + 6], square=True)

    def reported_covariance(self, xy) -> np.ndarray:
        """The covariance the fix reports at ``xy`` (..., 3, 3), m²."""
        return _unpack_sym(self._at(xy)[..., _C:_C + 6])

    def bias(self, xy, static_az, static_el) -> np.ndarray:
        """The fix's bias (..., 3), m, for the room's static errors (M,) each."""
        iy, ix, inside = self.cell(xy)
        s = np.concatenate([np.asarray(static_az, dtype=float), np.asarray(static_el, dtype=float)])
        return np.where(inside[..., None], self.sensitivity[iy, ix] @ s, np.nan)

    def table_for(self, static_az, static_el) -> np.ndarray:
        """The table with the bias of these static errors filled in (a copy)."""
        t = self.table.copy()
        s = np.concatenate([np.asarray(static_az, dtype=float), np.asarray(static_el, dtype=float)])
        t[..., _B:_B + 3] = self.sensitivity @ s
        return t


def _unpack_lower(v: np.ndarray, square: bool) -> np.ndarray:
    L = np.zeros(v.shape[:-1] + (3, 3))
    L[..., 0, 0], L[..., 1, 0], L[..., 1, 1] = v[..., 0], v[..., 1], v[..., 2]
    L[..., 2, 0], L[..., 2, 1], L[..., 2, 2] = v[..., 3], v[..., 4], v[..., 5]
    return L @ np.swapaxes(L, -1, -2) if square else L


def _unpack_sym(v: np.ndarray) -> np.ndarray:
    C = np.empty(v.shape[:-1] + (3, 3))
    C[..., 0, 0], C[..., 1, 1], C[..., 2, 2] = v[..., 0], v[..., 3], v[..., 5]
    C[..., 0, 1] = C[..., 1, 0] = v[..., 1]
    C[..., 0, 2] = C[..., 2, 0] = v[..., 2]
    C[..., 1, 2] = C[..., 2, 1] = v[..., 4]
    return C


def build_fix_map(room: Room, config: ReceiverConfig, height_m: float,
                  spacing_m: float = GRID_SPACING_M) -> FixMap:
    """The map of ``room`` for receivers of ``config`` at ``height_m`` (module doc); :func:`fix_map`
    keeps it for the process."""
    if room.floor is None:
        raise InputError(f"sensor.model: room '{room.name}': the gaussian sensor model needs the room's floor "
                         f"(its map's extent)")
    if not spacing_m > 0:
        raise ValueError(f"`spacing_m` must be positive, got {spacing_m!r}")
    (fx0, fx1), (fy0, fy1) = room.floor
    nx = max(1, int(math.ceil((fx1 - fx0) / spacing_m - 1e-9)))
    ny = max(1, int(math.ceil((fy1 - fy0) / spacing_m - 1e-9)))
    M = len(room)
    ys, xs = np.meshgrid(fy0 + (np.arange(ny) + 0.5) * spacing_m, fx0 + (np.arange(nx) + 0.5) * spacing_m,
                         indexing="ij")
    pts = np.ascontiguousarray(np.stack([xs.ravel(), ys.ravel(), np.full(xs.size, float(height_m))], axis=1))
    B = pts.shape[0]
    scratch = SimulatedReceivers(room, config, 1, np.random.default_rng(0))   # its tables only
    per_sample, everything = scratch._variance_table(("sample", "averaged")), scratch._variance_table(ALL_KINDS)
    linear_var = linear_variance(config.budget, ("sample",)) * config.noise_scale ** 2
    zero_m, zero_bm, zero_bm2 = np.zeros(M), np.zeros((B, M)), np.zeros((B, M, 2))
    sweep, c_all, c_s = np.empty((B, M, 2)), np.empty((B, M, 2, 2)), np.empty((B, M, 2, 2))
    args = (pts, np.zeros((B, 3)), room.positions, room.matrices, room.normals0, room.rays0, zero_m, zero_m, zero_bm,
            zero_bm, zero_bm2, zero_bm2, np.zeros((B, M), dtype=np.bool_), per_sample)
    _measure_kernel(*args, everything, AMPLIFIER_NEAR_RANGE_M, sweep, c_all)
    _measure_kernel(*args, per_sample, AMPLIFIER_NEAR_RANGE_M, np.empty((B, M, 2)), c_s)
    je = np.empty((B, M, 2))
    _slopes(pts, room.positions, room.matrices, room.normals0, room.rays0, je)
    table = np.empty((B, _COLUMNS))
    sens = np.empty((B, 3, 2 * M))
    _linearise(pts, sweep, c_all, c_s, je, room.matrices, room.normals0, room.positions,
               np.ascontiguousarray(room.spin_axes), config.noise_scale > 0, _FIX_SIGMA, linear_var, _MAX_VAR, table,
               sens)
    return FixMap(float(fx0), float(fy0), float(spacing_m), float(height_m),
                  np.ascontiguousarray(table.reshape(ny, nx, _COLUMNS)),
                  np.ascontiguousarray(sens.reshape(ny, nx, 3, 2 * M)))


_MAPS: dict[tuple, FixMap] = {}
_MAX_MAPS = 4


def fix_map(room: Room, config: ReceiverConfig, height_m: float, spacing_m: float = GRID_SPACING_M) -> FixMap:
    """:func:`build_fix_map`, computed once per room, receiver settings that move it (budget, noise
    scale, rate) and height in a process (the last few kept)."""
    key = (room_to_toml(room), config.budget, config.noise_scale, config.rate_hz, float(height_m), float(spacing_m))
    m = _MAPS.get(key)
    if m is None:
        m = build_fix_map(room, config, height_m, spacing_m)
        if len(_MAPS) >= _MAX_MAPS:
            _MAPS.pop(next(iter(_MAPS)))
        _MAPS[key] = m
    return m


class GaussianFixes:
    """The ``"gaussian"`` sensor model of a set of receivers (module doc): their static errors
    (``receivers``, drawn as the full model draws them) turned into the map's bias, and
    :meth:`sample`, which draws three standard normals a receiver from the receivers' Generator.

    Refuses (InputError, a ValueError) a receiver configuration with multipath, random occlusion or walls, which
    this model does not have."""

    def __init__(self, room: Room, receivers: SimulatedReceivers, height_m: float,
                 spacing_m: float = GRID_SPACING_M):
        cfg = receivers.config
        if cfg.multipath_rate > 0 or cfg.occlusion_probability > 0 or cfg.walls:
            raise InputError("sensor.model: the gaussian sensor model has no multipath, occlusion or walls; "
                             "use the full sensor model")
        self.room = room
        self.receivers = receivers
        self.map = fix_map(room, cfg, height_m, spacing_m)
        self.table = self.map.table_for(receivers.static_az, receivers.static_el)
        self.static_linear = np.ascontiguousarray(receivers.static_linear)

    def sample(self, points: np.ndarray, rng: np.random.Generator) -> FixResult:
        """One fix of each receiver at its true position ``points`` (B, 3) (B the receivers' count)."""
        p = np.ascontiguousarray(points, dtype=float)
        B, M = self.receivers.count, len(self.room)
        if p.shape != (B, 3):
            raise ValueError(f"Expected `points` to have shape ({B}, 3), got {p.shape}.")
        z = rng.normal(0.0, 1.0, (B, 3))
        pos, cov, status = np.empty((B, 3)), np.empty((B, 3, 3)), np.empty(B, dtype=np.int8)
        m = self.map
        _gaussian_kernel(p, z, self.static_linear, self.table, m.x0, m.y0, 1.0 / m.spacing_m, pos, cov, status)
        ok = (status == 0) | (status == 6)
        iy, ix, _ = m.cell(p[:, :2])
        mask = np.where(ok, self.table[iy, ix, _USED], 0).astype(np.int64)
        used = (mask[:, None] >> np.arange(M)) & 1 == 1
        dof = np.where(ok, 2 * used.sum(axis=1) - 3, 0).astype(np.int64)
        nan = np.full(B, np.nan)
        return FixResult(pos, cov, nan, dof, nan.copy(), used, status)
