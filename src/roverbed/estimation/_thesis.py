"""Thesis mode: the fixed-step steady-state filter and the estimator loop as the thesis ran it (2.2).

The loop is called often by the rover's main loop; on each call it reads the clock:

* **rate regulation** — fewer than ``period`` seconds since the last update: do nothing (the check
  against over-sampling of 2.2, which keeps the loop never faster than 5 Hz);
* otherwise it updates. If the time since the last update is at most ``period + tolerance``
  (tolerance 0.025 s, 2.2) it reads the **latest** receiver sample and applies the current-estimator
  update (eq. 2.7); if later than that, it only propagates;
* it then propagates one fixed step ``δ = period`` (eq. 2.5 with ``L = A Lc``), whatever the real time.

The filter never looks at a sample's time stamp: a sample read twice, or one read after a skipped
one, enters as if exactly δ after the previous — the synchronisation spikes of Figure 2-4, with the
height factor of eq. 2.13 on a differenced velocity.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from .._jit import njit

from ._gains import SteadyStateGains
from ._model import POS, VEL, array

__all__ = ["fixed_step", "prediction_step", "ThesisLoopState", "ThesisTick", "thesis_loop_new", "thesis_loop_tick",
           "THESIS_TOLERANCE"]

THESIS_TOLERANCE = 0.025
"""Late-update tolerance of the thesis's loop, s (2.2)."""

_CLOCK_EPS = 1e-9  # the regulation compares clock differences; absorb rounding of t + δ − t


def fixed_step(x_pred: np.ndarray, y: np.ndarray, take: np.ndarray, gains: SteadyStateGains
               ) -> tuple[np.ndarray, np.ndarray]:
    """One step of the current estimator (eq. 2.7–2.8) with fixed gains, then the fixed-step
    propagation ``x̄_{n+1} = A x̂_n``.

    ``x_pred`` (R, 4) predicted states x̄_n; ``y`` (R, 2) measured floor positions; ``take`` (R,) bool,
    False (or a NaN in ``y``) to propagate without a measurement. Returns ``(x_hat (R, 4),
    x_pred_next (R, 4))``.
    """
    x_pred = array(x_pred, "x_pred", (4,), 2)
    y = array(y, "y", (2,), 2)
    take = np.asarray(take, dtype=bool)
    if y.shape[0] != x_pred.shape[0] or take.shape != (x_pred.shape[0],):
        raise ValueError(f"Expected `y` (R, 2) and `take` (R,) for R = {x_pred.shape[0]}, got {y.shape} and {take.shape}.")
    e = y - x_pred[:, POS]                                   # eq. 2.4
    e = np.where((take & np.isfinite(e).all(axis=1))[:, None], e, 0.0)
    x_hat = np.empty_like(x_pred)
    x_hat[:, POS] = x_pred[:, POS] + gains.lc[0] * e          # eq. 2.7, position row of Lc
    x_hat[:, VEL] = x_pred[:, VEL] + gains.lc[1] * e          # eq. 2.7, velocity row of Lc
    x_next = x_hat.copy()
    x_next[:, POS] += gains.period * x_hat[:, VEL]            # x̄_{n+1} = A x̂_n
    return x_hat, x_next


def prediction_step(x_pred: np.ndarray, y: np.ndarray, take: np.ndarray, gains: SteadyStateGains) -> np.ndarray:
    """The prediction estimator (eq. 2.5): ``x̄_{n+1} = A x̄_n + L (y_n − C x̄_n)`` with ``L = A Lc``.
    Shapes as :func:`fixed_step`; returns x̄_{n+1} (R, 4). Its trajectory equals the second output of
    :func:`fixed_step`."""
    x_pred = array(x_pred, "x_pred", (4,), 2)
    y = array(y, "y", (2,), 2)
    take = np.asarray(take, dtype=bool)
    e = y - x_pred[:, POS]
    e = np.where((take & np.isfinite(e).all(axis=1))[:, None], e, 0.0)
    out = x_pred.copy()
    out[:, POS] += gains.period * x_pred[:, VEL] + gains.l[0] * e
    out[:, VEL] += gains.l[1] * e
    return out


@dataclass(frozen=True)
class ThesisLoopState:
    """State of R thesis-mode loops. ``x_pred`` (R, 4) the prediction for the next update;
    ``x_hat`` (R, 4) the last output estimate (NaN before the first update); ``t_last`` (R,) clock
    time of the last update (NaN: never ran); ``sample_t`` (R,) time stamp of the last sample read
    (for logs only: the filter does not use it)."""

    x_pred: np.ndarray
    x_hat: np.ndarray
    t_last: np.ndarray
    sample_t: np.ndarray

    def __len__(self) -> int:
        return self.x_pred.shape[0]


@dataclass(frozen=True)
class ThesisTick:
    """What one call of :func:`thesis_loop_tick` did, per rover (R,): ``ran`` the rate regulation let
    the update run; ``took`` a measurement was read and used; ``x_hat`` (R, 4) the current estimate."""

    ran: np.ndarray
    took: np.ndarray
    x_hat: np.ndarray


def thesis_loop_new(n_rovers: int) -> ThesisLoopState:
    """R loops that have not run yet; the first update initialises on its sample (velocity 0)."""
    if isinstance(n_rovers, bool) or not isinstance(n_rovers, (int, np.integer)) or n_rovers < 1:
        raise ValueError(f"Expected `n_rovers` to be a positive integer, got {n_rovers!r}.")
    nan = np.full((n_rovers, 4), np.nan)
    return ThesisLoopState(x_pred=nan, x_hat=nan.copy(), t_last=np.full(n_rovers, np.nan),
                           sample_t=np.full(n_rovers, np.nan))


def thesis_loop_tick(state: ThesisLoopState, t_now, latest_t, latest_pos, gains: SteadyStateGains, *,
                     tolerance: float = THESIS_TOLERANCE) -> tuple[ThesisLoopState, ThesisTick]:
    """One call of the thesis's estimator loop for R rovers (2.2).

    ``t_now`` (R,) or scalar: the clock at this call; ``latest_t`` (R,) and ``latest_pos`` (R, 2) the
    newest receiver sample available now (NaN where there is none). The period is ``gains.period``.
    Rovers whose regulation does not let them run keep their state. Returns the new state and a
    :class:`ThesisTick`.
    """
    r = len(state)
    t_now = np.ascontiguousarray(np.broadcast_to(np.asarray(t_now, dtype=float), (r,)))
    latest_t = np.ascontiguousarray(np.broadcast_to(np.asarray(latest_t, dtype=float), (r,)))
    latest_pos = np.ascontiguousarray(array(latest_pos, "latest_pos", (2,), 2))
    if latest_pos.shape[0] != r:
        raise ValueError(f"Expected `latest_pos` to have shape ({r}, 2), got {latest_pos.shape}.")
    if not (np.isfinite(tolerance) and tolerance >= 0):
        raise ValueError(f"Expected `tolerance` to be finite and ≥ 0, got {tolerance!r}.")
    x_pred, x_hat = state.x_pred.copy(), state.x_hat.copy()
    t_last, sample_t = state.t_last.copy(), state.sample_t.copy()
    ran = np.zeros(r, dtype=bool)
    took = np.zeros(r, dtype=bool)
    _tick_kernel(x_pred, x_hat, t_last, sample_t, t_now, latest_t, latest_pos, float(gains.lc[0]),
                 float(gains.lc[1]), float(gains.period), float(tolerance), ran, took)
    new = ThesisLoopState(x_pred=x_pred, x_hat=x_hat, t_last=t_last, sample_t=sample_t)
    return new, ThesisTick(ran=ran, took=took, x_hat=x_hat)


@njit(cache=True, nogil=True)
def tick_row(r, x_pred, x_hat, t_last, sample_t, t_now, latest_t, latest_pos, lp, lv, period, tol, ran, took):
    """Rover r's call of the loop (:func:`thesis_loop_tick`), its state and ``ran``, ``took`` in place."""
    have = math.isfinite(latest_pos[r, 0]) and math.isfinite(latest_pos[r, 1])
    first = math.isnan(t_last[r])
    elapsed = t_now[r] - t_last[r]
    if first:
        if not have:
            return
        x_pred[r, 0] = latest_pos[r, 0]
        x_pred[r, 1] = latest_pos[r, 1]
        x_pred[r, 2] = 0.0
        x_pred[r, 3] = 0.0
    elif not elapsed >= period - _CLOCK_EPS:     # never faster than 1/period
        return
    ran[r] = True
    take = have and (first or elapsed <= period + tol)   # too late: propagate only
    took[r] = take
    for a in range(2):
        e = latest_pos[r, a] - x_pred[r, a] if take else 0.0     # eq. 2.4
        p = x_pred[r, a] + lp * e                                # eq. 2.7
        v = x_pred[r, a + 2] + lv * e
        x_hat[r, a] = p
        x_hat[r, a + 2] = v
        x_pred[r, a] = p + period * v                            # x̄_{n+1} = A x̂_n
        x_pred[r, a + 2] = v
    t_last[r] = t_now[r]
    if take:
        sample_t[r] = latest_t[r]


@njit(cache=True, nogil=True)
def _tick_kernel(x_pred, x_hat, t_last, sample_t, t_now, latest_t, latest_pos, lp, lv, period, tol, ran, took):
    for r in range(x_pred.shape[0]):
        tick_row(r, x_pred, x_hat, t_last, sample_t, t_now, latest_t, latest_pos, lp, lv, period, tol, ran, took)
