"""The vehicle interface: what the simulator and the controllers need from any vehicle type.

A vehicle is a batch of identical-model vehicles whose state is one float array of shape
``(B, state_dim)``; the first three columns are always the planar pose ``x, y, heading``
(m, m, rad, heading counter-clockwise from +x). Further columns are model-specific hidden
state (wheel-speed errors, slip of the current run, altitude, …). Commands are arrays of
shape ``(B, command_dim)``. Stepping is pure: a new array is returned.

The skid-steer P3-AT (:class:`~roverbed.vehicles.SkidSteer`) is the one implementation today;
blimps and helicopters (thesis 4.2.3) would add their own class with their own command meaning.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

__all__ = ["CommandLimits", "Vehicle", "as_batch"]


@dataclass(frozen=True)
class CommandLimits:
    """What a vehicle accepts: the largest wheel (or actuator) speed, m/s, and the largest
    commanded differential between the sides, m/s (``inf`` when only the wheels limit it)."""

    max_wheel_speed_mps: float
    max_differential_mps: float = float("inf")


@runtime_checkable
class Vehicle(Protocol):
    """A batch of vehicles of one type.

    ``state_dim`` columns of state (the first three: x, y, heading), ``command_dim`` columns of
    command, ``limits`` the command limits. ``initial_state(pose, rng)`` builds a state array
    ``(B, state_dim)`` from poses ``(B, 3)``; ``step(state, command, dt, rng)`` advances every
    vehicle by ``dt`` seconds with the command held constant and returns the new ``(B, state_dim)``.
    """

    state_dim: int
    command_dim: int

    @property
    def limits(self) -> CommandLimits: ...

    def initial_state(self, pose, rng: np.random.Generator | None = None) -> np.ndarray: ...

    def step(self, state, command, dt: float, rng: np.random.Generator | None = None) -> np.ndarray: ...


def as_batch(value, name: str, width: int) -> np.ndarray:
    """``value`` as a float array of shape ``(B, width)``; a single row ``(width,)`` becomes a batch of one."""
    a = np.asarray(value, dtype=float)
    if a.ndim == 1:
        a = a[None, :]
    if a.ndim != 2 or a.shape[1] != width:
        raise ValueError(f"Expected `{name}` to have shape (B, {width}), got {np.shape(value)}.")
    return a
