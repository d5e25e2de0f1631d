"""``calibrate``: the calibration as a sequence of named phases (thesis 1.1.2–1.1.3).

1. :func:`_select` — validate the observations and keep those that carry information;
2. :func:`_initial_solution` — an initial guess from bearing vectors, put into the unit gauge;
3. :func:`_fit` — the bundle adjustment, robust first, with inconsistent rays left out and taken back
   (a scale-bar point's too, while two stay; :func:`_check_bar` refuses a bar point left inconsistent);
4. :func:`_covariance` — the unit-gauge covariance, leaving out points their rays do not determine;
5. :func:`_scaled` — the scale from the scale bar, with its uncertainty;
6. :func:`_in_frame` — the solution in the gauge or in the surveyed frame;
7. :func:`_result` — residuals, outliers, the scale bar re-measured, the free-ness check.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation
from ..._stats import chi2_isf

from ..._validate import InputError
from ..fix import solve_fixes
from ..geometry import sweep_angles
from ..room import Room, Transmitter
from .bundle import DENSE_MAX, BundleFit, BundleSolver
from .covariance import UnitCovariance, point_blocks, rotation_covariance, scale_by_bar, unit_gauge_covariance
from .gauge import gauge_frame, similarity_transform, survey_frame_cov
from .initial import FLAT, initial_guess, triangulate
from .model import MIN_POINTS, MIN_POINTS_PER_TRANSMITTER, fan_vectors, local_directions, observation_residuals, \
    refine_points
from .result import CalibrationResult
from .verdict import OUTLIER_P, check_determined, flag_outliers, noise_estimate, outlier_gate, spread2

__all__ = ["calibrate"]


@dataclass(frozen=True)
class _Observations:
    """The validated observations of a calibration: K0 as given (tx0, pt0, sw0), and the K kept ones —
    those of points seen by two or more transmitters (``keep`` (K0,) bool) — with their bearing
    vectors ``dirs`` (K, 3) and measured fan normals ``u`` (K, 2, 3) in the transmitter frames.
    ``used_pts`` (P,): the points seen twice or more; ``special`` (P,): the scale bar's and surveyed
    points (never left out)."""

    fans: Room
    M: int
    P: int
    tx0: np.ndarray
    pt0: np.ndarray
    sw0: np.ndarray
    keep: np.ndarray
    tx: np.ndarray
    pt: np.ndarray
    dirs: np.ndarray
    u: np.ndarray
    used_pts: np.ndarray
    special: np.ndarray
    bar: tuple[int, int] | None
    bar_length: float | None
    survey_point: np.ndarray | None
    survey_xyz: np.ndarray | None
    lab: Callable[[int], str]


def calibrate(fans: Room, transmitter: np.ndarray, point: np.ndarray, sweep: np.ndarray, *, sigma: float,
              bar: tuple[int, int] | None = None, bar_length: float | None = None,
              survey_point: np.ndarray | None = None, survey_xyz: np.ndarray | None = None,
              robust: bool = True, progress: Callable[[str, int, float], None] | None = None,
              labels=None) -> CalibrationResult:
    """Transmitter poses and points from sweep angles by bundle adjustment (thesis 1.1.2; eq. 1.1–1.2).

    Parameters
    ----------
    fans : Room
        Supplies the transmitters (order, ids, fan parameters, spin rates); its poses are ignored.
    transmitter, point : (K,) int arrays
        Per observation, the transmitter index (into ``fans``) and the point index (0 … P−1).
    sweep : (K, 2) array
        Measured sweep angles (rad, in [0, 2π)) of the two fans.
    sigma : float
        Standard deviation of one sweep angle (rad); the covariance uses it (or the estimate from the
        residuals when that is significantly larger).
    bar, bar_length : the scale bar's two point indices and its length (m).
    survey_point, survey_xyz : (S,) point indices and (S, 3) their known coordinates (m), S ≥ 3; the
        result is then expressed in their frame (scaled by them unless a scale bar is given).
    robust : bool
        Find and exclude inconsistent observations (Huber loss, then a residual test; rays the final solution explains are taken back).
    progress : callable(stage, evaluations, cost), optional
        Called as the solver proceeds.
    labels : sequence of str, optional
        Point names for error messages (default: the indices).

    Returns
    -------
    CalibrationResult
    """
    if not (isinstance(sigma, (int, float, np.floating)) and sigma > 0 and math.isfinite(sigma)):
        raise ValueError("`sigma` must be a positive number (rad)")

    def lab(k) -> str:
        return str(labels[int(k)]) if labels is not None and 0 <= int(k) < len(labels) else str(int(k))

    obs = _select(fans, transmitter, point, sweep, bar, bar_length, survey_point, survey_xyz, lab)
    Q, T, X = _initial_solution(obs, sigma)
    solver = BundleSolver(obs.tx, obs.pt, obs.u, obs.M, obs.P, sigma, progress)
    fit, inlier = _fit(obs, solver, Q, T, X, robust)
    if robust:
        _check_bar(obs, fit, inlier)
    fit, cov, inlier, used_pts = _covariance(obs, solver, fit, inlier)
    chi2, dof, sigma_est, sigma_used = noise_estimate(fit.sol.fun.reshape(-1, 2), fit.bundle.n, sigma)
    scale, var_w, pos_cov, Cpp = _scaled(obs, fit, cov)
    room, X_out, pos_cov, rot_cov, Cpp, frame, survey_rms = _in_frame(obs, fit, cov, used_pts, scale, pos_cov, Cpp,
                                                                      (sigma_used / sigma) ** 2)
    return _result(obs, room, X_out, pos_cov, rot_cov, Cpp, frame, survey_rms, inlier, used_pts, fit.points,
                   sigma_used, sigma_est, chi2, dof, (sigma_used / sigma) ** 2 * var_w, solver)


# ---------------------------------------------------------------------------------------------
# 1. the observations

def _check_inputs(fans: Room, transmitter, point, sweep, lab):
    """The arrays as (tx (K,) int64, pt (K,) int64, sweep (K, 2) float), checked: shapes, index ranges,
    finite angles in [0, 2π), no point observed twice by one transmitter."""
    tx = np.asarray(transmitter)
    pt = np.asarray(point)
    sw = np.asarray(sweep, dtype=float)
    if tx.ndim != 1 or pt.shape != tx.shape or sw.shape != tx.shape + (2,):
        raise ValueError(f"Expected `transmitter` and `point` to have shape (K,) and `sweep` (K, 2), got {tx.shape}, {pt.shape} "
                         f"and {sw.shape}.")
    if not (np.issubdtype(tx.dtype, np.integer) and np.issubdtype(pt.dtype, np.integer)):
        raise TypeError("`transmitter` and `point` must be integer indices")
    M = len(fans)
    if tx.size and (tx.min() < 0 or tx.max() >= M):
        raise ValueError(f"`transmitter` indices must be in [0, {M})")
    if pt.size and pt.min() < 0:
        raise ValueError("`point` indices must be non-negative")
    bad = ~np.all(np.isfinite(sw), 1)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise InputError(f"observation {k} (point {lab(pt[k])}, transmitter {fans.ids[tx[k]]}): sweep angle is not a number")
    if np.any((sw < 0) | (sw >= 2 * math.pi)):
        k = int(np.flatnonzero(np.any((sw < 0) | (sw >= 2 * math.pi), 1))[0])
        raise InputError(f"observation {k} (point {lab(pt[k])}, transmitter {fans.ids[tx[k]]}): sweep angle "
                         f"{math.degrees(sw[k].min() if sw[k].min() < 0 else sw[k].max()):.6g}° is outside [0, 360)")
    key = pt.astype(np.int64) * M + tx
    uniq, first, counts = np.unique(key, return_index=True, return_counts=True)
    if np.any(counts > 1):
        k = int(uniq[np.flatnonzero(counts > 1)[0]])
        raise InputError(f"point {lab(k // M)} is observed twice by transmitter {fans.ids[k % M]}; average repeated "
                         "samples before calibrating")
    return tx.astype(np.int64), pt.astype(np.int64), sw


def _select(fans, transmitter, point, sweep, bar, bar_length, survey_point, survey_xyz, lab) -> _Observations:
    """Phase 1. In: the arguments of :func:`calibrate`. Out: the observations it can use; refuses
    (InputError) a missing scale, a bad scale bar or survey, inconsistent angle pairs, too few points
    per calibration or per transmitter, and points on a line."""
    tx, pt, sw = _check_inputs(fans, transmitter, point, sweep, lab)
    M = len(fans)
    P = int(pt.max()) + 1 if pt.size else 0
    if bar is None and survey_point is None:
        raise InputError("a calibration needs a scale bar or surveyed points: angles alone cannot give the scale")
    if bar is not None:
        if bar_length is None or not math.isfinite(bar_length) or bar_length <= 0:
            raise InputError(f"scale bar length must be a positive number of metres, got {bar_length}")
        if bar[0] == bar[1]:
            raise InputError("the scale bar's two points are the same point")
    dirs, consistent = local_directions(fans, tx, sw)
    if not consistent.all():
        k = int(np.flatnonzero(~consistent)[0])
        raise InputError(f"observation {k} (point {lab(pt[k])}, transmitter {fans.ids[tx[k]]}): the two sweep angles "
                         f"({math.degrees(sw[k, 0]):.6g}°, {math.degrees(sw[k, 1]):.6g}°) cannot come from one point "
                         "in the fans' coverage")
    # points seen by one transmitter carry no information
    used_pts = np.bincount(pt, minlength=P) >= 2
    for p_ in bar or ():
        if p_ >= P or not used_pts[p_]:
            raise InputError(f"scale bar point {lab(p_)} is seen by fewer than two transmitters")
    if survey_point is not None:
        survey_point, survey_xyz = _check_survey(survey_point, survey_xyz, P, used_pts, lab)
    keep = used_pts[pt]
    n_used = int(used_pts.sum())
    if n_used < MIN_POINTS:
        raise InputError(f"only {n_used} points are seen by two or more transmitters; a calibration needs at least "
                         f"{MIN_POINTS}")
    per_tx = np.bincount(tx[keep], minlength=M)
    for i in range(M):
        if per_tx[i] < MIN_POINTS_PER_TRANSMITTER:
            raise InputError(f"transmitter {fans.ids[i]} is seen at only {per_tx[i]} points (together with another "
                             f"transmitter); it needs at least {MIN_POINTS_PER_TRANSMITTER}")
    # a line of points is seen by every transmitter along a great circle of directions
    flat = [i for i in range(M) if _in_one_plane(dirs[keep][tx[keep] == i])]
    if len(flat) >= 2:
        raise InputError(f"the points lie (nearly) on a line (or in a plane through transmitters "
                         f"{fans.ids[flat[0]]} and {fans.ids[flat[1]]}, which each see them in one plane): the "
                         "transmitters could turn about it; spread the points out")
    special = np.zeros(P, dtype=bool)
    special[list(bar or ())] = True
    if survey_point is not None:
        special[survey_point] = True
    return _Observations(fans, M, P, tx, pt, sw, keep, tx[keep], pt[keep], dirs[keep], fan_vectors(fans, tx[keep],
                         sw[keep])[0], used_pts, special, bar, bar_length, survey_point, survey_xyz, lab)


def _in_one_plane(d: np.ndarray) -> bool:
    """Whether the bearing vectors d (n, 3) lie (nearly) in one plane through the transmitter."""
    sv = np.linalg.svd(d, compute_uv=False)
    return bool(sv[2] < FLAT * sv[1])


def _check_survey(survey_point, survey_xyz, P, used_pts, lab) -> tuple[np.ndarray, np.ndarray]:
    """The surveyed points as arrays (S,) int64 and (S, 3), checked: at least 3, not on a line, each
    given once and seen by two or more transmitters."""
    survey_point = np.asarray(survey_point, dtype=np.int64)
    survey_xyz = np.asarray(survey_xyz, dtype=float)
    if survey_point.ndim != 1 or survey_xyz.shape != survey_point.shape + (3,):
        raise ValueError("Expected `survey_point` (S,) and `survey_xyz` (S, 3).")
    if survey_point.size < 3:
        raise InputError(f"surveyed points: need at least 3 to fix a frame, got {survey_point.size}")
    sv = np.linalg.svd(survey_xyz - survey_xyz.mean(0), compute_uv=False)
    if not np.all(np.isfinite(survey_xyz)) or sv[1] < 1e-3 * sv[0]:
        raise InputError("surveyed points: they lie (nearly) on a line and leave the frame's rotation free")
    if np.unique(survey_point).size != survey_point.size:
        raise InputError("surveyed points: a point is given twice")
    for p_ in survey_point:
        if p_ >= P or not used_pts[p_]:
            raise InputError(f"surveyed point {lab(p_)} is seen by fewer than two transmitters")
    return survey_point, survey_xyz


# ---------------------------------------------------------------------------------------------
# 2.–3. the solution

def _initial_solution(obs: _Observations, sigma: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Phase 2. In: the observations. Out: poses Q (M, 3, 3), T (M, 3) and points X (P, 3) in the unit
    gauge (transmitter 1 at the origin, transmitter 2 at (1, 0, 0)): the initial guess mapped by
    x → s0·G·(x − T1), then the points moved to the rays' maximum-likelihood intersection."""
    ok_rms = max(50.0 * sigma, 2e-4)
    Q, T, X = initial_guess(obs.tx, obs.pt, obs.dirs, obs.M, obs.P, ok_rms, obs.fans.ids)
    G = gauge_frame(T[0], T[1], Q[0][:, 2])
    s0 = 1.0 / np.linalg.norm(T[1] - T[0])
    Q = np.einsum("ij,mjk->mik", G, Q)
    T, X = s0 * (T - T[0]) @ G.T, s0 * (X - T[0]) @ G.T
    return Q, T, refine_points(Q, T, X, obs.tx, obs.pt, obs.u, obs.P)


def _drop(obs: _Observations, inlier: np.ndarray, bad: np.ndarray) -> None:
    """Leave the observations ``bad`` out of ``inlier`` (in place), and the rays of points left with one;
    never below what a transmitter needs, and a scale-bar or surveyed point is never left out whole: it
    may lose a ray while two stay, else its rays stay in (:func:`_check_bar` refuses a scale bar whose
    point keeps a ray that fails the test; the verdict reports the others)."""
    tx, pt, P = obs.tx, obs.pt, obs.P
    trial = inlier & ~bad
    left = np.bincount(pt[trial], minlength=P)
    trial[left[pt] < 2] = False
    short = np.bincount(tx[trial], minlength=obs.M) < MIN_POINTS_PER_TRANSMITTER
    need = inlier & ~trial & (short[tx] | (obs.special[pt] & (left[pt] < 2)))
    trial |= inlier & np.isin(pt, pt[need])
    if np.unique(pt[trial]).size < MIN_POINTS:
        raise InputError("too few consistent observations remain: check the angles (are they in the order of "
                         "the fans? from the right transmitters?)")
    inlier[:] = trial


def _flag(obs: _Observations, fit: BundleFit, inlier: np.ndarray, sigma: float) -> np.ndarray:
    """The observations (K,) to leave out: the worst failing ray of each point, except at a scale-bar or
    surveyed point — which cannot be left out whole, so its worst ray must be the right one — where the
    ray is the one whose omission leaves the point's other rays consistent (:func:`_bad_ray`), or none
    when that cannot be told."""
    e = fit.sol.fun.reshape(-1, 2)
    bad = flag_outliers(e, fit.bundle.n, inlier, obs.pt, obs.P, worst_per_point=True)
    for p_ in np.unique(obs.pt[bad & obs.special[obs.pt]]):
        here = obs.pt == p_
        bad[here] = False
        k = _bad_ray(obs, fit, inlier & here, sigma, spread2(e, fit.bundle.n))
        if k >= 0:
            bad[k] = True
    return bad


def _bad_ray(obs: _Observations, fit: BundleFit, rays: np.ndarray, sigma: float, spread: float) -> int:
    """The ray of one point (``rays`` (K,) bool, three or more) whose omission leaves the others
    consistent, the poses held: each ray left out in turn, the point fixed again from the rest and their χ²
    tested (the position fix's leave-one-out). −1 when none passes, or, with three rays, when the pair
    left by another ray is not worse than the best by more than the gate (each pair has one degree of
    freedom and can absorb a bad ray: which one is wrong is not known)."""
    idx = np.flatnonzero(rays)
    n = idx.size
    if n < 3:
        return -1
    chi = np.empty(n)
    for j in range(n):
        sub = np.delete(idx, j)
        tx, pt, u = obs.tx[sub], obs.pt[sub], obs.u[sub]
        X = refine_points(fit.Q, fit.T, fit.X, tx, pt, u, obs.P)
        chi[j] = float((observation_residuals(fit.Q, fit.T, X, tx, pt, u, sigma) ** 2).sum())
    gate = float(chi2_isf(OUTLIER_P, 2 * (n - 1) - 3)) * spread
    order = np.argsort(chi)
    best, second = chi[order[0]], chi[order[1]]
    if best > gate or (n == 3 and second - best <= gate):
        return -1
    return int(idx[order[0]])


def _rays_fixed(obs: _Observations, fit: BundleFit, lost: np.ndarray, X: np.ndarray) -> np.ndarray:
    """X (P, 3) with the points ``lost`` (P,) fixed from the solved poses: their rays intersected,
    then refined."""
    sel = lost[obs.pt]
    tx, pt = obs.tx[sel], obs.pt[sel]
    Xt, _ = triangulate(fit.T[tx], np.einsum("kij,kj->ki", fit.Q[tx], obs.dirs[sel]), pt, obs.P)
    X = X.copy()
    X[lost] = Xt[lost]
    X[lost] = refine_points(fit.Q, fit.T, X, tx, pt, obs.u[sel], obs.P)[lost]
    return X


def _fit(obs: _Observations, solver: BundleSolver, Q, T, X, robust: bool) -> tuple[BundleFit, np.ndarray]:
    """Phase 3. In: the unit-gauge start. Out: the solved bundle and the observations in it (K,) bool.

    Robust: a Huber loss whose knee comes down from the start's residual scale to 3σ, then plain
    least-squares rounds that leave out rays failing the χ² test (one per point per round) and take
    back rays the solution explains (a good ray can look bad beside a bad one)."""
    pt, P = obs.pt, obs.P
    inlier = np.ones(obs.tx.shape[0], dtype=bool)
    gate = outlier_gate()
    if robust:
        r0 = np.abs(observation_residuals(Q, T, X, obs.tx, pt, obs.u, solver.sigma))
        f_scale = max(3.0, 3.0 * float(np.percentile(r0, 75)))
        while True:
            fit = solver.run(Q, T, X, inlier, "huber", "robust", tol=1e-6, f_scale=f_scale, dense_max=DENSE_MAX // 4)
            Q, T, X = fit.Q, fit.T, fit.X
            if f_scale <= 3.0:
                break
            f_scale = max(3.0, f_scale / 10.0)
        _drop(obs, inlier, _flag(obs, fit, inlier, solver.sigma))
    for _round in range(8):
        fit = solver.run(Q, T, X, inlier, "linear", "final" if _round else "least squares")
        Q, T, X = fit.Q, fit.T, fit.X
        if not robust:
            break
        bad = _flag(obs, fit, inlier, solver.sigma)
        if bad.any():
            before = inlier.copy()
            _drop(obs, inlier, bad)
            if not np.array_equal(before, inlier):
                continue
        out = ~inlier
        if not out.any():
            break
        lost = ~np.all(np.isfinite(X), 1)
        Xr = _rays_fixed(obs, fit, lost, X) if lost.any() else X.copy()   # points left out whole
        e_out = observation_residuals(Q, T, Xr, obs.tx[out], pt[out], obs.u[out], solver.sigma)
        back = np.flatnonzero(out)[np.nan_to_num((e_out**2).sum(1), nan=np.inf) < gate]
        before = inlier.copy()
        inlier[back] = True
        inlier[np.bincount(pt[inlier], minlength=P)[pt] < 2] = False
        if np.array_equal(before, inlier):
            break
        X = Xr
    else:
        fit = solver.run(Q, T, X, inlier, "linear", "final")
    return fit, inlier


def _check_bar(obs: _Observations, fit: BundleFit, inlier: np.ndarray) -> None:
    """Refuse (InputError, naming the point) a scale bar whose point keeps a ray that fails the residual
    test: with two rays neither can be left out, with more which one is wrong could not be told; either
    way the point is wrong, and so would be the scale."""
    if obs.bar is None:
        return
    e = fit.sol.fun.reshape(-1, 2)
    bad = flag_outliers(e, fit.bundle.n, inlier, obs.pt, obs.P, worst_per_point=True) & np.isin(obs.pt, obs.bar)
    if not bad.any():
        return
    k = int(np.flatnonzero(bad)[0])
    q = np.zeros(inlier.shape[0])
    q[inlier] = (e**2).sum(1)
    rays = inlier & (obs.pt == obs.pt[k])
    ids = [str(obs.fans.ids[t]) for t in obs.tx[rays]]
    by = ", ".join(ids[:-1]) + " and " + ids[-1]
    why = ("with two rays neither can be left out" if rays.sum() <= 2 else
           "which of them is wrong cannot be told")
    raise InputError(f"scale bar point {obs.lab(obs.pt[k])}: its rays from transmitters {by} disagree by "
                     f"{math.sqrt(q[k]):.0f}σ (a reflection, or the receiver moved?), and {why}: the scale would be "
                     "wrong; measure the bar again, where more transmitters see this end")


def _covariance(obs: _Observations, solver: BundleSolver, fit: BundleFit, inlier: np.ndarray
                ) -> tuple[BundleFit, UnitCovariance, np.ndarray, np.ndarray]:
    """Phase 4. In: the solved bundle. Out: the bundle (solved again without the points its rays do not
    determine — rays that (nearly) coincide), its unit-gauge covariance, the observations in it and the
    points used (P,) bool."""
    inlier, used_pts = inlier.copy(), obs.used_pts.copy()
    for _attempt in range(4):
        H, D = point_blocks(fit.bundle, fit.sol.x)
        evD = np.linalg.eigvalsh(D)
        weak = fit.points[evD[:, 0] <= 1e-10 * evD[:, 2]]
        if weak.size == 0:
            break
        if obs.special[weak].any():
            k = int(weak[obs.special[weak]][0])
            raise InputError(f"point {obs.lab(k)} (of the scale bar or surveyed) is not determined by its rays (its "
                             "rays nearly coincide): measure it where two transmitters see it from different sides")
        inlier[np.isin(obs.pt, weak)] = False
        used_pts[weak] = False
        if np.unique(obs.pt[inlier]).size < MIN_POINTS:
            raise InputError("too few points are determined by their rays (most lie along the transmitters' lines)")
        fit = solver.run(fit.Q, fit.T, fit.X, inlier, "linear", "final")
    else:
        raise InputError("the points are not determined by their rays (they lie along the transmitters' lines)")
    return fit, unit_gauge_covariance(fit.bundle, H, D), inlier, used_pts


# ---------------------------------------------------------------------------------------------
# 5.–7. scale, frame, result

def _scaled(obs: _Observations, fit: BundleFit, cov: UnitCovariance
            ) -> tuple[float, float, np.ndarray, np.ndarray]:
    """Phase 5. In: the unit-gauge solution and covariance. Out: (scale, relative variance of the bar's
    solved length, transmitter position covariance (M, 3, 3), point covariance (P', 3, 3)), unit angle
    variance; without a scale bar the scale is 1 and the covariances stay as they are."""
    if obs.bar is None:
        return 1.0, 0.0, cov.positions(fit.bundle), cov.Cpp
    pts_here, Xh = fit.points, fit.X[fit.points]
    ka, kb = int(np.searchsorted(pts_here, obs.bar[0])), int(np.searchsorted(pts_here, obs.bar[1]))
    if float(np.linalg.norm(Xh[ka] - Xh[kb])) < 1e-9:
        raise InputError(f"the scale bar's points {obs.bar[0]} and {obs.bar[1]} come out at the same place: they are "
                         "the same point, or their angles are")
    return scale_by_bar(fit.bundle, cov, fit.T, Xh, ka, kb, obs.bar_length)


def _in_frame(obs: _Observations, fit: BundleFit, cov: UnitCovariance, used_pts: np.ndarray, scale: float,
              pos_cov: np.ndarray, Cpp: np.ndarray, var: float):
    """Phase 6. In: the scaled solution. Out: (room, points (P, 3), position_cov, rotation_cov, point
    covariance, frame, survey RMS) in the gauge — or, with surveyed points, in their frame — with the
    covariances scaled by the angle variance ``var`` (σ used / σ stated)²."""
    Q, T, X, pts_here = fit.Q, fit.T, fit.X, fit.points
    rot_cov = rotation_covariance(fit.bundle, fit.sol.x, Q[0], cov.Ccc)
    T_out, X_out = scale * T, np.full((obs.P, 3), np.nan)
    X_out[pts_here] = scale * X[pts_here]
    lost = used_pts & ~np.all(np.isfinite(X), 1)
    if lost.any():      # points whose rays were all left out: fixed from the solved poses, for their residuals
        X_out[lost] = scale * _rays_fixed(obs, fit, lost, X)[lost]
    Q_out = Q
    frame = "gauge"
    survey_rms = math.nan
    if obs.survey_point is not None:
        src = X_out[obs.survey_point]
        ss, Rs, ts = similarity_transform(src, obs.survey_xyz, with_scale=obs.bar is None)
        survey_rms = float(np.sqrt(np.mean(((ss * src @ Rs.T + ts - obs.survey_xyz) ** 2).sum(1))))
        T_out = ss * T_out @ Rs.T + ts
        X_out = ss * X_out @ Rs.T + ts
        Q_out = np.einsum("ij,mjk->mik", Rs, Q_out)
        Cpp = ss**2 * Rs @ Cpp @ Rs.T       # the points' covariance leaves out the frame's own uncertainty
        pos_cov, rot_cov = survey_frame_cov(fit.bundle, fit.sol.x, cov.Ccc, cov.Y, cov.Z, cov.Dinv, pts_here,
                                            obs.survey_point, obs.survey_xyz, obs.bar, obs.bar_length)
        frame = "survey"
    pos_cov, Cpp, rot_cov = var * pos_cov, var * Cpp, var * rot_cov
    if frame == "gauge":
        T_out[0] = 0.0
        T_out[1, 1:] = 0.0
    txs = tuple(Transmitter(t.id, tuple(float(v) for v in T_out[i]),
                            tuple(float(v) for v in Rotation.from_matrix(Q_out[i]).as_euler("xyz")), t.spin_hz, t.fans)
                for i, t in enumerate(obs.fans.transmitters))
    return Room(txs, name=obs.fans.name), X_out, pos_cov, rot_cov, Cpp, frame, survey_rms


def _result(obs: _Observations, room: Room, X_out, pos_cov, rot_cov, Cpp, frame, survey_rms, inlier, used_pts,
            pts_here, sigma_used, sigma_est, chi2, dof, var_scale, solver: BundleSolver) -> CalibrationResult:
    """Phase 7. In: the solution in its frame. Out: the result, with every given observation's residuals
    on the solved room, the outliers, and the scale bar re-measured by :func:`solve_fixes`; refuses a
    solution that leaves a transmitter nearly free."""
    tx0, pt0, sw0, M, P = obs.tx0, obs.pt0, obs.sw0, obs.M, obs.P
    check_determined(room.positions, pos_cov, obs.fans.ids)
    resid = np.full((tx0.shape[0], 2), np.nan)
    pred = sweep_angles(room, np.where(np.isfinite(X_out[pt0]), X_out[pt0], 0.0))[np.arange(tx0.shape[0]), tx0]
    resid[:] = np.mod(sw0 - pred + math.pi, 2 * math.pi) - math.pi
    resid[~used_pts[pt0]] = np.nan
    outlier = np.zeros(tx0.shape[0], dtype=bool)
    outlier[np.flatnonzero(obs.keep)[~inlier]] = True
    outlier &= used_pts[pt0]
    normalized = np.sqrt((resid**2).sum(1)) / sigma_used
    remeasured = math.nan
    bar = obs.bar
    if bar is not None:
        sweeps = np.full((2, M, 2), np.nan)
        for j, p_ in enumerate(bar):
            sel = (pt0 == p_) & ~outlier
            sweeps[j, tx0[sel]] = sw0[sel]
        fx = solve_fixes(room, sweeps, sigma=sigma_used, reject_outliers=False)
        if np.all(fx.ok):
            remeasured = float(np.linalg.norm(fx.position[0] - fx.position[1]))
    point_std = np.full(P, np.nan)
    point_std[pts_here] = np.sqrt(np.maximum(np.trace(Cpp, axis1=1, axis2=2), 0.0))
    return CalibrationResult(room=room, points=X_out, point_std=point_std, position_cov=pos_cov, rotation_cov=rot_cov,
                             residuals=resid, normalized=normalized, outlier=outlier, sigma=float(sigma_used),
                             sigma_estimated=float(sigma_est), chi2=chi2, dof=dof, frame=frame,
                             bar=np.array(bar) if bar is not None else None,
                             bar_length=float(obs.bar_length) if bar is not None else math.nan,
                             bar_remeasured=remeasured, scale_std_ppm=math.sqrt(var_scale) * 1e6,
                             survey_rms=survey_rms, nfev=solver.nfev, used_points=used_pts,
                             converged=bool(solver.converged))
