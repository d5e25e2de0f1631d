"""The two interfaces between the rover program and the outside world."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

__all__ = ["Fix", "Robot", "Positioning"]


@dataclass(frozen=True)
class Fix:
    """A position fix: ``t`` when it was taken (epoch s), ``position`` (3,) m, ``covariance``
    (3, 3) m², ``ok`` usable (a fix solved from enough transmitters)."""

    t: float
    position: np.ndarray
    covariance: np.ndarray
    ok: bool


class Robot(Protocol):
    """A robot's drive: ``command(t, v, dv)`` sets speed v and differential dv = right − left
    (m/s); ``stop()`` stops the wheels now (callable from any thread); ``close()`` releases it."""

    def command(self, t: float, v: float, dv: float) -> None: ...

    def stop(self) -> None: ...

    def close(self) -> None: ...


class Positioning(Protocol):
    """A positioning system: ``poll()`` returns the fixes received since the last call, oldest
    first; ``close()`` releases it."""

    def poll(self) -> list[Fix]: ...

    def close(self) -> None: ...
