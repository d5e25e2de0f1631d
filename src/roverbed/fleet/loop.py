"""The fixed-rate loop of the fleet's programs (the rover's control loop, the world's step), on
the monotonic clock, and its timing statistics."""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass

__all__ = ["LoopStats", "run_periodic"]


@dataclass
class LoopStats:
    """Loop timing: steps run, deadlines missed (a step that ended after the next one was due),
    the longest step (s)."""

    steps: int = 0
    late: int = 0
    max_step_s: float = 0.0

    def as_dict(self) -> dict:
        return {"steps": self.steps, "late": self.late, "max_step_s": self.max_step_s}


def run_periodic(step, period_s: float, stop: threading.Event, duration_s: float | None, stats: LoopStats) -> None:
    """Call ``step()`` every ``period_s`` until ``stop`` is set (or ``duration_s`` passed), counting
    late steps in ``stats``. A late loop does not catch up: the next step is due one period from now."""
    t_end = math.inf if duration_s is None else time.monotonic() + duration_s
    next_t = time.monotonic()
    while not stop.is_set() and time.monotonic() < t_end:
        t0 = time.monotonic()
        step()
        stats.steps += 1
        stats.max_step_s = max(stats.max_step_s, time.monotonic() - t0)
        next_t += period_s
        now = time.monotonic()
        if now > next_t:
            stats.late += 1
            next_t = now
        stop.wait(max(0.0, next_t - now))
