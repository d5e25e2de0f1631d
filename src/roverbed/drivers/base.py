"""The two interfaces between the rover program and the outside world."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

__all__ = ["Fix", "Odometry", "RobotStatus", "Robot", "Positioning"]


@dataclass(frozen=True)
class Fix:
    """A position fix: ``t`` when it was taken (epoch s), ``position`` (3,) m, ``covariance``
    (3, 3) m², ``ok`` usable (a fix solved from enough transmitters)."""

    t: float
    position: np.ndarray
    covariance: np.ndarray
    ok: bool


@dataclass(frozen=True)
class Odometry:
    """A robot's own dead-reckoned pose: ``t`` when it was measured (epoch s, the time the robot's
    report arrived), ``x``, ``y`` (m) and ``heading`` (rad, counter-clockwise) in the robot's
    odometry frame (its pose at connection, unless told otherwise), ``v`` forward speed (m/s) and
    ``w`` turn rate (rad/s) as its wheels report them."""

    t: float
    x: float
    y: float
    heading: float
    v: float
    w: float


@dataclass(frozen=True)
class RobotStatus:
    """What a robot reports of itself: ``battery_v`` (NaN: not reported), ``motors_enabled``,
    ``stalled`` (a wheel stalled), ``bumped`` (a bumper pressed), and ``fault``: None, or why the
    robot cannot be driven (e.g. "no SIP from the robot for 0.6 s"); a rover program stops on a
    fault and says so."""

    battery_v: float = float("nan")
    motors_enabled: bool = True
    stalled: bool = False
    bumped: bool = False
    fault: str | None = None


class Robot(Protocol):
    """A robot's drive: ``command(t, v, dv)`` sets speed v and differential dv = right − left
    (m/s); ``stop()`` stops the wheels now and ``estop()`` stops them the hardest way the robot
    has (both callable from any thread); ``odometry()`` its newest dead-reckoned pose (None: it
    has none); ``status()`` what it reports of itself; ``close()`` releases it."""

    def command(self, t: float, v: float, dv: float) -> None: ...

    def stop(self) -> None: ...

    def estop(self) -> None: ...

    def odometry(self) -> Odometry | None: ...

    def status(self) -> RobotStatus: ...

    def close(self) -> None: ...


class Positioning(Protocol):
    """A positioning system: ``poll()`` returns the fixes received since the last call, oldest
    first; ``close()`` releases it."""

    def poll(self) -> list[Fix]: ...

    def close(self) -> None: ...
