"""When a non-real-time operating system runs the rover's estimator loop (thesis 2.2, Figure 2-2).

The thesis's loop polls the clock from a main loop of unknown, fast rate and updates once
``nominal_period`` has elapsed since its last update, so a period is never shorter than nominal. It is
longer by

* the **polling latency**: the main loop and clock granularity, uniform in ``[0, granularity_s)``;
* now and then an **OS hold** (the scheduler servicing something else): with probability
  ``hold_probability`` per period, a delay of ``hold_min_s`` plus an exponential of mean
  ``hold_mean_s``.

With the defaults (0.2 s nominal, granularity 5 ms < 1/4.8 − 1/5 = 8.3 ms, holds of at least 8.5 ms
with probability 0.07) a period is slower than 4.8 Hz exactly when a hold occurs: about 7 % of
periods, as the thesis measured. Each period restarts from the moment the previous update ran, so
the lag accumulates (it is what makes the loop drift against the receiver's fixed rate, Figure 2-4).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["LoopSchedule", "loop_periods", "loop_tick_times", "late_period_fraction", "THESIS_SCHEDULE"]


@dataclass(frozen=True)
class LoopSchedule:
    """Scheduling model of a clock-regulated loop (s; probabilities per period)."""

    nominal_period: float = 0.2
    granularity_s: float = 0.005
    hold_probability: float = 0.07
    hold_min_s: float = 0.0085
    hold_mean_s: float = 0.010

    def __post_init__(self):
        for name in ("nominal_period", "granularity_s", "hold_min_s", "hold_mean_s"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) or v < 0:
                raise ValueError(f"Expected `{name}` to be a finite number ≥ 0, got {v!r}.")
        if not self.nominal_period > 0:
            raise ValueError(f"Expected `nominal_period` > 0, got {self.nominal_period!r}.")
        p = self.hold_probability
        if isinstance(p, bool) or not isinstance(p, (int, float)) or not 0.0 <= p <= 1.0:
            raise ValueError(f"Expected `hold_probability` in [0, 1], got {p!r}.")


THESIS_SCHEDULE = LoopSchedule()
"""The defaults: the thesis's 5 Hz loop on Windows XP."""


def _count(v, name: str) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
        raise ValueError(f"Expected `{name}` to be a positive integer, got {v!r}.")
    return int(v)


def loop_periods(schedule: LoopSchedule, rng: np.random.Generator, n_rovers: int, n_periods: int) -> np.ndarray:
    """Periods between successive updates, shape (R, N), each ≥ ``schedule.nominal_period``."""
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"Expected `rng` to be a numpy.random.Generator, got {type(rng).__name__}.")
    shape = (_count(n_rovers, "n_rovers"), _count(n_periods, "n_periods"))
    latency = rng.uniform(0.0, 1.0, shape) * schedule.granularity_s
    hold = rng.uniform(0.0, 1.0, shape) < schedule.hold_probability
    extra = schedule.hold_min_s + rng.exponential(1.0, shape) * schedule.hold_mean_s
    return schedule.nominal_period + latency + np.where(hold, extra, 0.0)


def loop_tick_times(schedule: LoopSchedule, rng: np.random.Generator, n_rovers: int, n_ticks: int,
                    t0=0.0) -> np.ndarray:
    """Times of the loop's updates, shape (R, n_ticks): ``t0`` (scalar or (R,)) then the cumulative
    periods of :func:`loop_periods`."""
    periods = loop_periods(schedule, rng, n_rovers, n_ticks - 1) if n_ticks > 1 else np.zeros((n_rovers, 0))
    start = np.broadcast_to(np.asarray(t0, dtype=float), (n_rovers,))
    return start[:, None] + np.concatenate([np.zeros((n_rovers, 1)), np.cumsum(periods, axis=1)], axis=1)


def late_period_fraction(periods, slow_rate_hz: float = 4.8) -> float:
    """Fraction of periods longer than ``1/slow_rate_hz`` (thesis: about 7 % slower than 4.8 Hz)."""
    p = np.asarray(periods, dtype=float)
    return float(np.mean(p > 1.0 / slow_rate_hz))
