"""Scenarios: what a lockstep simulation runs, as a TOML file validated field by field.

A scenario file (every field but ``[[rover]]`` has a default; units in the names)::

    name = "line30_thesis"
    description = "Line transient from a 30° offset (Figure 3-3)"
    duration_s = 30.0
    seed = 1
    room = "default"            # "default" (the thesis's room), a shipped room name, or a room file
                                # path relative to the scenario file
    record_sensor = false       # also log raw sweep angles (/rover/sensor)

    [sensor]                    # one iGPS receiver per rover
    rate_hz = 20.0              # 1–40 Hz
    noise_scale = 1.0           # scales the error budget (0: noiseless angles)
    static_errors = true        # draw the room's static (calibration) errors
    height_m = 0.4              # receiver height above the floor

    [estimator]
    mode = "thesis"             # "thesis": 5 Hz loop, fixed gains, OS jitter | "timestamped": loop at each fix
    loop_period_s = 0.2         # thesis mode: the loop's nominal period
    jitter = true               # thesis mode: the operating-system scheduling model (sim/scheduling.py)
    qk = 1.0                    # thesis mode: Qk and Rk of the steady-state gains (eq. 2.9–2.11)
    rk = 0.1
    accel_psd = 0.05            # timestamped mode: acceleration spectral density, m²/s³
    min_heading_speed_mps = 0.05

    [controller]
    law = "ground_track"        # or "proportional" (eq. 2.24)
    speed_mps = 0.25
    kv = 4.8                    # heading gain K_v, and K_p = K_v·α (τ = K_v/K_p = 1/α)
    kp = 2.4
    # or, instead of kv and kp, gains by pole placement (discrete, at the loop's period):
    # design_width_m = 0.5837
    # design_poles = [-1.0, -1.0]
    max_intercept_deg = 45.0    # bound on |θ_d − θ_ref|, at most 90
    acceptance_radius_m = 0.1
    max_differential_mps = 0.9  # optional; default: only the wheel limit

    [vehicle]
    model = "slip"              # "slip": effective width from speed and turn rate | "plain": θ̇ = ΔV/width_m
    width_m = 0.5837            # plain model only
    disturbance = true          # speed-loop errors and per-run scatter

    [[rover]]                   # one table per rover
    id = 1                      # optional, default 1, 2, ...
    start = [6.005, 0.927, 62.66]      # x, y (m), heading (degrees, counter-clockwise from +x)
    waypoints = [[7.33, 3.49], [6.0, 6.0]]
    sensor_phase_s = 0.013      # optional, in [0, 1/rate); default drawn from the seed

Every field is declared once, in :mod:`roverbed.schema.mission` (``roverbed schema`` prints the
reference). Errors raise :class:`roverbed._validate.InputError` naming the file and the field
(``line.toml: controller.kv: expected a number``), with "did you mean" for mistyped keys.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
import tomli_w

from .._validate import read_toml
from ..control import Plan
from ..igps.room import Room, resolve_room
from ..onboard import OnboardConfig
from ..schema import convert
from ..schema.mission import (ControllerSpec, EstimatorSpec, MissionSpec, OnboardSpec, RoverSpec, SensorSpec,
                              VehicleSpec, onboard_config)

__all__ = ["Scenario", "SensorSpec", "EstimatorSpec", "ControllerSpec", "VehicleSpec", "RoverSpec",
           "scenario_from_dict", "load_scenario"]


@dataclass(frozen=True)
class Scenario:
    """A validated scenario. Build with :meth:`load` (a TOML file) or :func:`scenario_from_dict`.
    ``rovers`` have their ids resolved; ``room`` is the room ``room_spec`` names."""

    name: str
    rovers: tuple[RoverSpec, ...]
    description: str
    duration_s: float
    seed: int
    room_spec: str
    room: Room = field(repr=False, compare=False)
    record_sensor: bool
    sensor: SensorSpec
    estimator: EstimatorSpec
    controller: ControllerSpec
    vehicle: VehicleSpec
    text: str = ""

    @classmethod
    def load(cls, path: str | Path) -> Scenario:
        """Read and validate a scenario file."""
        return load_scenario(path)

    @property
    def onboard(self) -> OnboardSpec:
        """The rovers' onboard settings (what a plan message carries)."""
        return OnboardSpec(estimator=self.estimator, controller=self.controller, sensor=self.sensor)

    @property
    def loop_period_s(self) -> float:
        """Period of the control loop: the thesis loop's, or the sensor's in time-stamped mode."""
        return self.onboard.loop_period_s

    def plan(self) -> Plan:
        return Plan.from_lists([r.waypoints for r in self.rovers])

    def start_poses(self) -> np.ndarray:
        """(R, 3) x, y, heading (rad)."""
        return np.array([r.pose for r in self.rovers], dtype=float)

    def onboard_config(self) -> OnboardConfig:
        return onboard_config(self.onboard)

    def with_seed(self, seed: int) -> Scenario:
        """The same scenario with another seed."""
        return replace(self, seed=int(seed))


def scenario_from_dict(data: dict[str, Any], source: str = "scenario", base: Path | None = None) -> Scenario:
    """A :class:`Scenario` from parsed TOML; ``source`` names the file in errors, ``base`` resolves
    a relative room path."""
    spec = convert(data, MissionSpec, source)
    rovers = tuple(msgspec.structs.replace(r, id=i + 1) if r.id is None else r for i, r in enumerate(spec.rover))
    return Scenario(name=spec.name if spec.name is not None else Path(source).stem, rovers=rovers,
                    description=spec.description, duration_s=spec.duration_s, seed=spec.seed, room_spec=spec.room,
                    room=resolve_room(spec.room, base, f"{source}: room"), record_sensor=spec.record_sensor,
                    sensor=spec.sensor, estimator=spec.estimator, controller=spec.controller, vehicle=spec.vehicle,
                    text=tomli_w.dumps(data))


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario TOML file (errors name the file and the field)."""
    path = Path(path)
    data, text = read_toml(path, "scenario")
    return replace(scenario_from_dict(data, path.name, path.parent), text=text)
