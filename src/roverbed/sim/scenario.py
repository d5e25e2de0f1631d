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

Errors raise :class:`roverbed._validate.InputError` naming the file and the field
(``line.toml: controller.kv: expected a number``), with "did you mean" for mistyped keys.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w

from .._validate import InputError, check_keys, get_int, get_number, get_str, get_vector, read_toml
from ..control import ControllerConfig, Plan
from ..estimation import steady_state_gains
from ..igps.receiver import MAX_RATE_HZ, MIN_RATE_HZ
from ..igps.room import Room, load_room, shipped_room
from ..onboard import MODES, OnboardConfig
from ..units import DEG
from ..vehicles import P3AT, SkidSteer
from .scheduling import LoopSchedule

__all__ = ["Scenario", "SensorSpec", "EstimatorSpec", "ControllerSpec", "VehicleSpec", "RoverSpec",
           "scenario_from_dict", "load_scenario"]

_TOP = ("name", "description", "duration_s", "seed", "room", "record_sensor", "sensor", "estimator",
        "controller", "vehicle", "rover")


def _bool(table: dict, key: str, where: str, default: bool) -> bool:
    if key not in table:
        return default
    v = table[key]
    if not isinstance(v, bool):
        raise InputError(f"{where}.{key}: expected true or false, got {v!r}")
    return v


def _table(data: dict, key: str, where: str) -> dict:
    v = data.get(key, {})
    if not isinstance(v, dict):
        raise InputError(f"{where}.{key}: expected a table, got {v!r}")
    return v


@dataclass(frozen=True)
class SensorSpec:
    """The receivers: rate (Hz), noise scale, static errors on/off, receiver height (m)."""

    rate_hz: float = 20.0
    noise_scale: float = 1.0
    static_errors: bool = True
    height_m: float = 0.4


@dataclass(frozen=True)
class EstimatorSpec:
    """Estimator mode and its parameters (see the module doc)."""

    mode: str = "thesis"
    loop_period_s: float = 0.2
    jitter: bool = True
    qk: float = 1.0
    rk: float = 0.1
    accel_psd: float = 0.05
    min_heading_speed_mps: float = 0.05

    def schedule(self) -> LoopSchedule:
        """The thesis loop's scheduling model (jitter off: an exact period)."""
        if self.jitter:
            return LoopSchedule(nominal_period=self.loop_period_s)
        return LoopSchedule(nominal_period=self.loop_period_s, granularity_s=0.0, hold_probability=0.0)


@dataclass(frozen=True)
class ControllerSpec:
    """Guidance and heading control as written in the file; gains resolved by :meth:`config`."""

    law: str = "ground_track"
    speed_mps: float = P3AT.nominal_speed_mps
    kv: float | None = 4.8
    kp: float | None = 2.4
    design_width_m: float | None = None
    design_poles: tuple[float, float] = (-1.0, -1.0)
    max_intercept_deg: float = 45.0
    acceptance_radius_m: float = 0.1
    max_differential_mps: float = math.inf

    def config(self, loop_dt: float) -> ControllerConfig:
        """The controller for a loop of period ``loop_dt`` s (used by the discrete pole placement)."""
        common = dict(law=self.law, max_intercept_rad=self.max_intercept_deg * DEG,
                      acceptance_radius_m=self.acceptance_radius_m, max_differential_mps=self.max_differential_mps)
        if self.design_width_m is not None:
            return ControllerConfig.designed(self.design_width_m, speed_mps=self.speed_mps, poles=self.design_poles,
                                             loop_dt=loop_dt, **common)
        return ControllerConfig(speed_mps=self.speed_mps, kv=self.kv, tau_s=self.kv / self.kp, **common)


@dataclass(frozen=True)
class VehicleSpec:
    """Vehicle model: "slip" or "plain" (with ``width_m``), disturbances on/off."""

    model: str = "slip"
    width_m: float = P3AT.effective_width_m
    disturbance: bool = True

    def vehicle(self) -> SkidSteer:
        return SkidSteer(slip=self.model == "slip", width_m=self.width_m, disturbance=self.disturbance)


@dataclass(frozen=True)
class RoverSpec:
    """One rover: id, start pose (x, y m; heading rad), waypoints (K, 2) m, sensor phase (s or None)."""

    id: int
    start: tuple[float, float, float]
    waypoints: tuple[tuple[float, float], ...]
    sensor_phase_s: float | None = None


@dataclass(frozen=True)
class Scenario:
    """A validated scenario. Build with :meth:`load` (a TOML file) or :func:`scenario_from_dict`."""

    name: str
    rovers: tuple[RoverSpec, ...]
    description: str = ""
    duration_s: float = 60.0
    seed: int = 1
    room_spec: str = "default"
    room: Room = field(default_factory=lambda: shipped_room("thesis"), repr=False, compare=False)
    record_sensor: bool = False
    sensor: SensorSpec = SensorSpec()
    estimator: EstimatorSpec = EstimatorSpec()
    controller: ControllerSpec = ControllerSpec()
    vehicle: VehicleSpec = VehicleSpec()
    text: str = ""

    @classmethod
    def load(cls, path: str | Path) -> Scenario:
        """Read and validate a scenario file."""
        return load_scenario(path)

    @property
    def loop_period_s(self) -> float:
        """Period of the control loop: the thesis loop's, or the sensor's in time-stamped mode."""
        return self.estimator.loop_period_s if self.estimator.mode == "thesis" else 1.0 / self.sensor.rate_hz

    def plan(self) -> Plan:
        return Plan.from_lists([r.waypoints for r in self.rovers])

    def start_poses(self) -> np.ndarray:
        """(R, 3) x, y, heading."""
        return np.array([r.start for r in self.rovers], dtype=float)

    def onboard_config(self) -> OnboardConfig:
        e = self.estimator
        return OnboardConfig(mode=e.mode, controller=self.controller.config(self.loop_period_s),
                             thesis_gains=steady_state_gains(e.loop_period_s, e.qk, e.rk),
                             accel_psd=e.accel_psd, min_heading_speed_mps=e.min_heading_speed_mps)

    def with_seed(self, seed: int) -> Scenario:
        """The same scenario with another seed."""
        return replace(self, seed=int(seed))


def _room(spec: str, base: Path | None, where: str) -> Room:
    if spec == "default":
        return shipped_room("thesis")
    if spec in ("thesis", "four"):
        return shipped_room(spec)
    path = Path(spec)
    if base is not None and not path.is_absolute():
        path = base / path
    if not path.exists():
        raise InputError(f"{where}.room: no room file '{spec}' (use \"default\", a shipped room or a path)")
    return load_room(path)


def _sensor(t: dict, where: str) -> SensorSpec:
    w = f"{where}.sensor"
    check_keys(t, w, (), ("rate_hz", "noise_scale", "static_errors", "height_m"))
    return SensorSpec(rate_hz=get_number(t, "rate_hz", w, default=20.0, low=MIN_RATE_HZ, high=MAX_RATE_HZ),
                      noise_scale=get_number(t, "noise_scale", w, default=1.0, low=0.0),
                      static_errors=_bool(t, "static_errors", w, True),
                      height_m=get_number(t, "height_m", w, default=0.4, low=0.0, high=10.0))


def _estimator(t: dict, where: str) -> EstimatorSpec:
    w = f"{where}.estimator"
    check_keys(t, w, (), ("mode", "loop_period_s", "jitter", "qk", "rk", "accel_psd", "min_heading_speed_mps"))
    return EstimatorSpec(mode=get_str(t, "mode", w, default="thesis", choices=MODES),
                         loop_period_s=get_number(t, "loop_period_s", w, default=0.2, low=0.01, high=5.0),
                         jitter=_bool(t, "jitter", w, True),
                         qk=get_number(t, "qk", w, default=1.0, low=0.0, low_open=True),
                         rk=get_number(t, "rk", w, default=0.1, low=0.0, low_open=True),
                         accel_psd=get_number(t, "accel_psd", w, default=0.05, low=0.0, low_open=True),
                         min_heading_speed_mps=get_number(t, "min_heading_speed_mps", w, default=0.05, low=0.0,
                                                          low_open=True))


def _controller(t: dict, where: str) -> ControllerSpec:
    w = f"{where}.controller"
    check_keys(t, w, (), ("law", "speed_mps", "kv", "kp", "design_width_m", "design_poles", "max_intercept_deg",
                          "acceptance_radius_m", "max_differential_mps"))
    law = get_str(t, "law", w, default="ground_track", choices=("ground_track", "proportional"))
    speed = get_number(t, "speed_mps", w, default=P3AT.nominal_speed_mps, low=0.0, high=P3AT.max_wheel_speed_mps,
                       low_open=True)
    designed = "design_width_m" in t
    if designed and ("kv" in t or "kp" in t):
        key = "kv" if "kv" in t else "kp"
        raise InputError(f"{w}.{key}: give either kv and kp or design_width_m, not both")
    if not designed and "design_poles" in t:
        raise InputError(f"{w}.design_poles: needs design_width_m")
    kv = get_number(t, "kv", w, default=4.8, low=0.0, low_open=True) if not designed else None
    kp = get_number(t, "kp", w, default=2.4, low=0.0, low_open=True) if not designed else None
    width = get_number(t, "design_width_m", w, low=0.0, low_open=True, high=5.0) if designed else None
    poles = tuple(get_vector(t, "design_poles", w, 2, default=[-1.0, -1.0]))
    if any(p >= 0 for p in poles):
        raise InputError(f"{w}.design_poles: poles must be negative (rad/s), got {list(poles)}")
    return ControllerSpec(law=law, speed_mps=speed, kv=kv, kp=kp, design_width_m=width,
                          design_poles=poles,  # type: ignore[arg-type]
                          max_intercept_deg=get_number(t, "max_intercept_deg", w, default=45.0, low=0.0, high=90.0,
                                                       low_open=True),
                          acceptance_radius_m=get_number(t, "acceptance_radius_m", w, default=0.1, low=0.0),
                          max_differential_mps=get_number(t, "max_differential_mps", w, default=math.inf,
                                                          low=0.0, low_open=True) if "max_differential_mps" in t
                          else math.inf)


def _vehicle(t: dict, where: str) -> VehicleSpec:
    w = f"{where}.vehicle"
    check_keys(t, w, (), ("model", "width_m", "disturbance"))
    model = get_str(t, "model", w, default="slip", choices=("slip", "plain"))
    if model == "slip" and "width_m" in t:
        raise InputError(f"{w}.width_m: only the plain model takes a width (the slip model's comes from its "
                         f"parameters)")
    return VehicleSpec(model=model,
                       width_m=get_number(t, "width_m", w, default=P3AT.effective_width_m, low=0.05, high=5.0),
                       disturbance=_bool(t, "disturbance", w, True))


def _rovers(items: Any, where: str, rate_hz: float) -> tuple[RoverSpec, ...]:
    if not isinstance(items, list) or not items:
        raise InputError(f"{where}: missing field 'rover' (at least one [[rover]] table)")
    rovers = []
    ids = set()
    for i, t in enumerate(items):
        w = f"{where}.rover[{i}]"
        if not isinstance(t, dict):
            raise InputError(f"{w}: expected a table")
        check_keys(t, w, ("start", "waypoints"), ("id", "sensor_phase_s"))
        rid = get_int(t, "id", w, default=i + 1, low=0)
        if rid in ids:
            raise InputError(f"{w}.id: {rid} is used by another rover")
        ids.add(rid)
        x, y, h = get_vector(t, "start", w, 3)
        wps = t["waypoints"]
        if not isinstance(wps, list) or not wps:
            raise InputError(f"{w}.waypoints: expected a list of [x, y] points, got {wps!r}")
        points = tuple(tuple(get_vector({f"waypoints[{k}]": p}, f"waypoints[{k}]", w, 2)) for k, p in enumerate(wps))
        phase = (get_number(t, "sensor_phase_s", w, low=0.0, high=1.0 / rate_hz, high_open=True)
                 if "sensor_phase_s" in t else None)
        rovers.append(RoverSpec(rid, (x, y, h * DEG), points, phase))  # type: ignore[arg-type]
    return tuple(rovers)


def scenario_from_dict(data: dict[str, Any], source: str = "scenario", base: Path | None = None) -> Scenario:
    """A :class:`Scenario` from parsed TOML; ``source`` names the file in errors, ``base`` resolves
    a relative room path."""
    where = source
    check_keys(data, where, ("rover",), _TOP)
    sensor = _sensor(_table(data, "sensor", where), where)
    room_spec = get_str(data, "room", where, default="default")
    return Scenario(name=get_str(data, "name", where, default=Path(source).stem),
                    description=get_str(data, "description", where, default=""),
                    duration_s=get_number(data, "duration_s", where, default=60.0, low=0.0, low_open=True,
                                          high=1e6),
                    seed=get_int(data, "seed", where, default=1, low=0),
                    room_spec=room_spec, room=_room(room_spec, base, where),
                    record_sensor=_bool(data, "record_sensor", where, False),
                    sensor=sensor, estimator=_estimator(_table(data, "estimator", where), where),
                    controller=_controller(_table(data, "controller", where), where),
                    vehicle=_vehicle(_table(data, "vehicle", where), where),
                    rovers=_rovers(data.get("rover"), where, sensor.rate_hz), text=tomli_w.dumps(data))


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario TOML file (errors name the file and the field)."""
    path = Path(path)
    data, text = read_toml(path, "scenario")
    return replace(scenario_from_dict(data, path.name, path.parent), text=text)
