"""Scenarios: what a lockstep simulation runs, as a TOML file validated field by field.

A scenario file (every field but ``[[rover]]`` has a default; units in the names)::

    name = "line30_thesis"
    description = "Line transient from a 30° offset (Figure 3-3)"
    duration_s = 30.0
    room = "default"            # the thesis's room, a shipped room's name, or a room file

    [sensor]                    # one iGPS receiver per rover
    rate_hz = 20.0

    [estimator]
    mode = "thesis"             # the 5 Hz loop with fixed gains, or "timestamped": the loop at each fix

    [controller]
    kv = 4.8                    # or design_width_m = 0.5837: gains by pole placement
    kp = 2.4

    [vehicle]
    model = "slip"              # or a vehicle of your own: class = "mylab.craft:Hover" or "craft.py:Hover",
                                # params = { mass_kg = 1.2 } (its keyword arguments)

    [[rover]]                   # one table per rover
    start = [6.005, 0.927, 62.66]      # x, y (m), heading (degrees, counter-clockwise from +x)
    waypoints = [[7.33, 3.49], [6.0, 6.0]]

    [planner]                   # optional: re-plans the fleet while it runs (roverbed.planning)
    class = "planners.py:Chase" # or "mymodule:Chase"; a file relative to the scenario file
    params = {gap_m = 0.5}      # keyword arguments of the class

    [avoidance]                 # collision avoidance on every rover: on by default for two or more
    enabled = false             # rovers; off here (rovers that are meant to meet), or run --no-avoidance

Every field is declared once, in :mod:`roverbed.schema.mission`: ``roverbed schema`` prints the
reference with every default and bound (also docs/mission-schema.md). Errors raise
:class:`roverbed._validate.InputError` naming the file and the field (``line.toml: controller.kv:
expected a number``), with "did you mean" for mistyped keys.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Any

import msgspec
from msgspec.structs import replace as replace_spec
import numpy as np
import tomli_w

from .._validate import InputError, read_toml
from ..control import Plan
from ..control.mixed import MixedController
from ..igps.room import Room, resolve_room
from ..onboard import OnboardConfig
from ..plugins import make_object, resolve_spec
from ..schema import convert
from ..schema.mission import (AvoidanceSpec, ControllerSpec, EstimatorSpec, MissionSpec, OnboardSpec, PlannerSpec,
                              RecordSpec, RoverSpec, SensorSpec, VehicleSpec, onboard_config)
from ..vehicles import MixedVehicle, Vehicle

__all__ = ["Scenario", "SensorSpec", "EstimatorSpec", "ControllerSpec", "VehicleSpec", "RoverSpec", "PlannerSpec",
           "scenario_from_dict", "load_scenario", "shipped_scenario_names", "SCENARIOS_DIR"]


@dataclass(frozen=True)
class Scenario:
    """A validated scenario. Build with :meth:`load` (a TOML file) or :func:`scenario_from_dict`.
    ``rovers`` have their ids resolved; ``room`` is the room ``room_spec`` names; ``planner`` the
    ``[planner]`` table, its file (if it names one) made absolute; ``source`` the file's name, for
    errors."""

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
    planner: PlannerSpec | None = None
    source: str = field(default="scenario", compare=False)
    avoidance: AvoidanceSpec = AvoidanceSpec()
    rendezvous: bool = False
    record: RecordSpec = RecordSpec()

    @classmethod
    def load(cls, path: str | Path) -> Scenario:
        """Read and validate a scenario file."""
        return load_scenario(path)

    @property
    def onboard(self) -> OnboardSpec:
        """The rovers' onboard settings (what a plan message carries), with the mission's
        ``[controller]`` (a rover's own: :meth:`onboard_for`), the collision avoidance when it
        is on and, for it, the ``[vehicle]`` when its actuation lags the commands."""
        lags = self.avoidance_on and self.vehicle.cls is None and self.vehicle.actuation == "p3at"
        return OnboardSpec(estimator=self.estimator, controller=self.controller, sensor=self.sensor,
                           avoidance=self.avoidance_resolved if self.avoidance_on else None,
                           vehicle=self.vehicle if lags else None)

    @property
    def avoidance_resolved(self) -> AvoidanceSpec:
        """``[avoidance]`` on, with its walls and keep-out discs filled in from the room where the
        mission gives none (:func:`static_obstacles`): what the rovers run."""
        area, keep_out = static_obstacles(self.room, self.sensor.height_m)
        av = self.avoidance
        return replace_spec(av, enabled=True, area=av.area if av.area is not None else area,
                            keep_out=av.keep_out if av.keep_out is not None else keep_out)

    def controller_of(self, i: int) -> ControllerSpec:
        """Rover i's control law: its own ``controller`` table, else the mission's."""
        own = self.rovers[i].controller
        return self.controller if own is None else own

    def onboard_for(self, i: int) -> OnboardSpec:
        """Rover i's onboard settings: :attr:`onboard` with its own control law."""
        return replace_spec(self.onboard, controller=self.controller_of(i))

    @property
    def loop_period_s(self) -> float:
        """Period of the control loop: the thesis loop's, or the sensor's in time-stamped mode."""
        return self.onboard.loop_period_s

    def plan(self) -> Plan:
        """The rovers' plans: their waypoints, each at its controller's ``speed_mps``."""
        return Plan.from_lists([r.waypoints for r in self.rovers],
                               speed=np.array([self.controller_of(i).speed_mps for i in range(len(self.rovers))]))

    def start_poses(self) -> np.ndarray:
        """(R, 3) x, y, heading (rad)."""
        return np.array([r.pose for r in self.rovers], dtype=float)

    def onboard_config(self) -> OnboardConfig:
        """The rovers' onboard software, one batch; for rovers with control laws of their own
        (``[[rover]] controller = {...}``), a :class:`~roverbed.control.mixed.MixedController` of
        the distinct laws."""
        specs, kinds = _groups([self.controller_of(i) for i in range(len(self.rovers))])
        if len(specs) == 1:
            return onboard_config(replace_spec(self.onboard, controller=specs[0]), source=self.source)
        laws = [onboard_config(replace_spec(self.onboard, controller=c), source=self.source).control_law
                for c in specs]
        return replace(onboard_config(self.onboard, source=self.source), controller=MixedController(laws, kinds))

    def vehicle_groups(self) -> tuple[tuple[VehicleSpec, ...], np.ndarray]:
        """The distinct vehicles of the rovers (the mission's ``[vehicle]`` or a rover's own, in
        order of first use) and each rover's index into them, (R,)."""
        return _groups([self.vehicle if r.vehicle is None else r.vehicle for r in self.rovers])

    def make_vehicle(self) -> Vehicle:
        """The rovers' vehicle: the mission's, or a :class:`~roverbed.vehicles.MixedVehicle` when
        rovers bring vehicles of their own (``[[rover]] vehicle = {...}``)."""
        specs, groups = self.vehicle_groups()
        if len(specs) == 1:
            return specs[0].vehicle()
        return MixedVehicle([s.vehicle(where=f"{self.source}: vehicle") for s in specs], groups)

    @property
    def vehicle_label(self) -> str:
        """What the run log's ``/run`` names the vehicle: the one vehicle's label, or ``mixed: ...``."""
        specs, _ = self.vehicle_groups()
        return specs[0].label if len(specs) == 1 else "mixed: " + ", ".join(s.label for s in specs)

    def with_seed(self, seed: int) -> Scenario:
        """The same scenario with another seed."""
        return replace(self, seed=int(seed))

    @property
    def avoidance_on(self) -> bool:
        """Collision avoidance runs: ``[avoidance] enabled``, by default on for more than one rover."""
        e = self.avoidance.enabled
        return len(self.rovers) > 1 if e is None else bool(e)

    def with_avoidance(self, on: bool) -> Scenario:
        """The same scenario with collision avoidance on or off (its text, the log's ``/run``, says so)."""
        import tomllib

        data = tomllib.loads(self.text) if self.text else {}
        data.setdefault("avoidance", {})["enabled"] = bool(on)
        return replace(self, avoidance=replace_spec(self.avoidance, enabled=bool(on)), text=tomli_w.dumps(data))

    def with_ideal_vehicle(self) -> Scenario:
        """The same scenario on the idealised P3-AT: ``actuation = "ideal"`` (and none of its
        numbers) in the mission's ``[vehicle]`` and in every rover's own P3-AT table; a vehicle of
        one's own (``class``) is left as it is. Its text, the log's ``/run``, says so."""
        import tomllib

        fields = ("actuation", "accel_mps2", "decel_mps2", "rot_accel_degps2", "rot_decel_degps2",
                  "speed_loop_time_s", "latency_s")

        def ideal(spec):
            if spec is None or spec.cls is not None:
                return spec
            return replace_spec(spec, **{f: None for f in fields})

        data = tomllib.loads(self.text) if self.text else {}
        for table in [data.get("vehicle")] + [r.get("vehicle") for r in data.get("rover", [])]:
            if isinstance(table, dict) and "class" not in table:
                for f in fields:
                    table.pop(f, None)
                table["actuation"] = "ideal"
        rovers = tuple(replace_spec(r, vehicle=ideal(r.vehicle)) for r in self.rovers)
        return replace(self, vehicle=ideal(self.vehicle), rovers=rovers, text=tomli_w.dumps(data))

    def with_planner(self, spec: str | None) -> Scenario:
        """The same scenario with the planner ``spec`` ("module:Class" or "file.py:Class", a file
        relative to the working directory; no parameters) instead of its own (None: none)."""
        if spec is None:
            return replace(self, planner=None)
        return replace(self, planner=PlannerSpec(cls=resolve_spec(spec, Path.cwd())))

    def make_planner(self):
        """A new instance of the scenario's planner (:class:`roverbed.planning.Planner`), or None;
        InputError naming the file and ``planner.class`` if it cannot be made."""
        if self.planner is None:
            return None
        from ..planning import Planner

        return make_object(self.planner.cls, self.planner.params, where=f"{self.source}: planner.class",
                           expect=Planner)


def static_obstacles(room: Room, receiver_height_m: float):
    """The room's walls and blind spots for the collision avoidance: ``area`` (x_min, x_max,
    y_min, y_max), the room's floor (None: it declares none), and ``keep_out``, for each
    transmitter the disc of the floor where a receiver at ``receiver_height_m`` is nearer its spin
    axis than its fans reach: within φ of the axis, φ its fans' largest slant (their conical
    angles taken as 0, as in the shipped rooms), the fans cross no such point.

    That blind cone meets the receivers' plane, ``h = |z_t − z_r|`` away, in an ellipse whose
    major axis lies in the vertical plane through the spin axis: its ends at ``h·tan(β − φ)`` and
    ``h·tan(β + φ)`` from the point below the transmitter along the axis's horizontal direction,
    β the axis's tilt from the vertical. The disc on that axis as diameter holds the ellipse:
    for an upright transmitter (β = 0) the disc of radius ``h·tan φ`` below it. A transmitter
    tilted so far that the cone reaches the horizontal (β + φ ≥ 90°: the blind region is no
    bounded disc) gets none."""
    area = None if room.floor is None else (room.floor[0][0], room.floor[0][1], room.floor[1][0], room.floor[1][1])
    discs = []
    for t, axis in zip(room.transmitters, room.spin_axes):
        phi = max(abs(f.slant) for f in t.fans)
        h = abs(t.position[2] - receiver_height_m)
        if abs(t.rotation[0]) < 1e-9 and abs(t.rotation[1]) < 1e-9:   # upright: the disc below it
            discs.append((float(t.position[0]), float(t.position[1]), round(h * math.tan(phi), 6)))
            continue
        beta = math.acos(min(1.0, abs(float(axis[2]))))
        if beta + phi >= math.pi / 2 - 1e-9:
            continue
        # the axis's end toward the receivers' plane, its horizontal direction u
        toward = axis if axis[2] * (receiver_height_m - t.position[2]) > 0 else -axis
        horiz = math.hypot(toward[0], toward[1])
        u = (toward[0] / horiz, toward[1] / horiz)
        near, far = h * math.tan(beta - phi), h * math.tan(beta + phi)
        mid = 0.5 * (near + far)
        discs.append((round(float(t.position[0] + mid * u[0]), 6), round(float(t.position[1] + mid * u[1]), 6),
                      round(0.5 * (far - near), 6)))
    return area, tuple(discs)


def scenario_from_dict(data: dict[str, Any], source: str = "scenario", base: Path | None = None) -> Scenario:
    """A :class:`Scenario` from parsed TOML; ``source`` names the file in errors, ``base`` resolves
    a relative room path, a relative planner file, and a relative ``file.py`` of a
    ``controller.class`` or a ``[vehicle] class`` (made absolute, so that the plans sent to rover
    programs name a file they can load, and a vehicle the same file wherever the scenario goes).
    The onboard software (a controller class, the designed gains, the filter's gains) and a vehicle
    class are made once here, so that a bad one is an error of the file
    (:func:`roverbed.schema.mission.onboard_config`; ``source: vehicle.class: ...``)."""
    spec = convert(data, MissionSpec, source)
    if spec.controller.cls is not None:
        spec = msgspec.structs.replace(spec, controller=msgspec.structs.replace(
            spec.controller, cls=resolve_spec(spec.controller.cls, base)))
    # the onboard software made once (the law, its designed gains, the filter's): its errors are the file's
    onboard_config(OnboardSpec(estimator=spec.estimator, controller=spec.controller, sensor=spec.sensor),
                   source=source)
    spec = msgspec.structs.replace(spec, vehicle=_resolved(spec.vehicle, base, f"{source}: vehicle"))
    rovers = tuple(msgspec.structs.replace(r, id=i + 1 if r.id is None else r.id,
                                           vehicle=_resolved(r.vehicle, base, f"{source}: rover[{i}].vehicle"),
                                           controller=_own_controller(r.controller, spec, base,
                                                                      f"{source}: rover[{i}].controller"))
                   for i, r in enumerate(spec.rover))
    planner = spec.planner
    if planner is not None:
        planner = msgspec.structs.replace(planner, cls=resolve_spec(planner.cls, base))
    room = resolve_room(spec.room, base, f"{source}: room")
    _check_on_floor(rovers, room, source)
    _check_command_widths(rovers, spec, source)
    return Scenario(name=spec.name if spec.name is not None else Path(source).stem, rovers=rovers,
                    description=spec.description, duration_s=spec.duration_s, seed=spec.seed, room_spec=spec.room,
                    room=room, record_sensor=spec.record_sensor,
                    sensor=spec.sensor, estimator=spec.estimator, controller=spec.controller, vehicle=spec.vehicle,
                    text=tomli_w.dumps(data), planner=planner, source=source, avoidance=spec.avoidance,
                    rendezvous=spec.rendezvous, record=spec.record)


FLOOR_MARGIN_M = 0.5
"""How far outside the room's floor a rover's start or waypoint may lie, m."""
_FAR_M = 1e4  # a room without a floor: no rover or waypoint beyond this, m


def _check_on_floor(rovers, room: Room, source: str) -> None:
    """Every start and waypoint on the room's floor (± FLOOR_MARGIN_M), or within ±1e4 m of the
    origin when the room declares no floor: a rover placed at x = 1e30 is a typing error."""
    if room.floor is not None:
        (x0, x1), (y0, y1) = room.floor
        x0, x1, y0, y1 = x0 - FLOOR_MARGIN_M, x1 + FLOOR_MARGIN_M, y0 - FLOOR_MARGIN_M, y1 + FLOOR_MARGIN_M
        where = f"the room's floor x [{x0:g}, {x1:g}], y [{y0:g}, {y1:g}] m (its floor ± {FLOOR_MARGIN_M:g} m)"
    else:
        x0 = y0 = -_FAR_M
        x1 = y1 = _FAR_M
        where = f"±{_FAR_M:g} m (the room declares no floor)"
    for i, r in enumerate(rovers):
        points = [("start", r.start[:2])] + [(f"waypoints[{k}]", w) for k, w in enumerate(r.waypoints)]
        for name, (x, y) in points:
            if not (x0 <= x <= x1 and y0 <= y <= y1):
                raise InputError(f"{source}: rover[{i}].{name}: ({x:g}, {y:g}) is off {where}")


def _check_command_widths(rovers, spec: MissionSpec, source: str) -> None:
    """Each rover's control law gives as many command values as its vehicle takes (a blimp's law
    three, a P3-AT two): a rover whose vehicle table was dropped but not its law's would fail at
    its first step. Each distinct law and vehicle is made once here."""
    from ..control import ControllerConfig

    widths: dict[bytes, int] = {}

    def width(kind: str, table, make) -> int:
        key = kind.encode() + msgspec.json.encode(table)
        if key not in widths:
            made = make()
            widths[key] = 2 if isinstance(made, ControllerConfig) else int(made.command_dim)
        return widths[key]

    for i, r in enumerate(rovers):
        law = spec.controller if r.controller is None else r.controller
        vehicle = spec.vehicle if r.vehicle is None else r.vehicle
        onboard = OnboardSpec(estimator=spec.estimator, controller=law, sensor=spec.sensor)
        n_law = width("c", law, lambda: law.controller(onboard.loop_period_s, where=f"{source}: rover[{i}].controller"))
        n_vehicle = width("v", vehicle, lambda: vehicle.vehicle(where=f"{source}: rover[{i}].vehicle"))
        if n_law != n_vehicle:
            raise InputError(f"{source}: rover[{i}]: its control law gives {n_law} command values, its vehicle takes "
                             f"{n_vehicle} (give it a law and a vehicle that go together)")


def _groups(specs: list) -> tuple[tuple, np.ndarray]:
    """The distinct tables among ``specs`` (in order of first use) and each one's index, (R,)."""
    distinct: list = []
    keys: list[bytes] = []
    groups = np.empty(len(specs), dtype=np.int64)
    for i, spec in enumerate(specs):
        key = msgspec.json.encode(spec)
        if key not in keys:
            keys.append(key)
            distinct.append(spec)
        groups[i] = keys.index(key)
    return tuple(distinct), groups


def _own_controller(controller: ControllerSpec | None, spec: MissionSpec, base: Path | None,
                    where: str) -> ControllerSpec | None:
    """A rover's own controller table, its class's relative file made absolute and the law made
    once, so that its errors are the file's (``where.class: ...``)."""
    if controller is None:
        return None
    if controller.cls is not None:
        controller = msgspec.structs.replace(controller, cls=resolve_spec(controller.cls, base))
    controller.controller(OnboardSpec(estimator=spec.estimator, controller=controller, sensor=spec.sensor)
                          .loop_period_s, where=where)
    return controller


def _resolved(vehicle: VehicleSpec | None, base: Path | None, where: str) -> VehicleSpec | None:
    """A vehicle table with its class's relative file made absolute, built once so that its errors
    are the file's (``where.class: ...``)."""
    if vehicle is None or vehicle.cls is None:
        return vehicle
    vehicle = msgspec.structs.replace(vehicle, cls=resolve_spec(vehicle.cls, base))
    vehicle.vehicle(where=where)
    return vehicle


SCENARIOS_DIR = Path(str(resources.files("roverbed.data.scenarios")))
"""The shipped scenarios (package data; ``scenarios/`` in a checkout links to them)."""


def shipped_scenario_names() -> tuple[str, ...]:
    """The names of the shipped scenarios (``line30_thesis``, ...)."""
    return tuple(sorted(p.stem for p in SCENARIOS_DIR.glob("*.toml")))


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario TOML file, or a shipped scenario by its name (errors name the
    file and the field)."""
    path = Path(path)
    if not path.exists() and path.suffix in ("", ".toml") and path.parent == Path(".") \
            and path.stem in shipped_scenario_names():
        path = SCENARIOS_DIR / f"{path.stem}.toml"
    data, text = read_toml(path, "scenario")
    return replace(scenario_from_dict(data, path.name, path.parent), text=text)
