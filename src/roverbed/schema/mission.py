"""The mission schema: what a scenario file (lockstep simulation) or a mission (live fleet) declares.

Each field is declared once, here: its type, unit, default, bounds and doc. The TOML loader
(:func:`roverbed.sim.load_scenario`), the plan message's onboard settings
(:class:`OnboardSpec`) and the reference (``roverbed schema``) all come from these types.
Defaults that are the library's own parameters (the P3-AT's numbers, the onboard filter's
settings) are taken from where those parameters live, not written again.
"""

from __future__ import annotations

import dataclasses
import inspect
import json
import math
from pathlib import Path
from typing import Annotated, Any, Literal

import msgspec

from .._validate import InputError
from ..avoidance import AvoidanceConfig
from ..control import Controller, ControllerConfig
from ..control.heading import THESIS_KP, THESIS_KV
from ..estimation import steady_state_gains
from ..igps.receiver import MAX_RATE_HZ, MIN_RATE_HZ, ReceiverConfig
from ..onboard import OnboardConfig
from ..units import DEG
from ..vehicles import P3AT, P3ATParams, SkidSteer, Vehicle
from ._convert import Spec, field

__all__ = ["SensorSpec", "EstimatorSpec", "ControllerSpec", "VehicleSpec", "RoverSpec", "OnboardSpec",
           "PlannerSpec", "AvoidanceSpec", "MissionSpec", "MAX_WAYPOINTS", "MAX_ROVERS", "MAX_PARAMS", "MAX_PARAMS_BYTES",
           "onboard_config"]

MAX_WAYPOINTS = 10_000
MAX_DURATION_S = 1e6
"""The longest run, s (about 11.6 days of simulated time)."""
MIN_POLE_RAD_S, MAX_POLE_RAD_S = 0.01, 20.0
"""How slow and how fast a designed closed-loop pole may be (|p|, rad/s): slower is no control,
faster than the rover's loops can place."""
MAX_ROVERS = 100_000
MAX_PARAMS = 64  # keyword arguments of a user's controller or vehicle
MAX_PARAMS_BYTES = 65_536
"""The largest a planner's ``params`` may be, as JSON."""
_MAX_PARAM_ITEMS = 1_000
_MAX_PARAM_TEXT = 1_000
_ParamScalar = bool | int | float | Annotated[str, field("a text value", max_length=_MAX_PARAM_TEXT)]
_ParamList = Annotated[list[_ParamScalar], field("a list of values", max_length=_MAX_PARAM_ITEMS)]
_ParamValue = _ParamScalar | Annotated[list[_ParamScalar | _ParamList],
                                       field("a list of values or of lists", max_length=_MAX_PARAM_ITEMS)]


def _defaults(cls) -> dict:
    """The defaults a library dataclass declares: where those settings live."""
    return {f.name: f.default for f in dataclasses.fields(cls) if f.default is not dataclasses.MISSING}


_ONBOARD = _defaults(OnboardConfig)
_CONTROLLER = _defaults(ControllerConfig)
_RECEIVER = _defaults(ReceiverConfig)
_AVOID = _defaults(AvoidanceConfig)
AVOIDANCE_PASSING_BAND_M = 0.5
"""The ground-track law's passing band (``[controller] passing_band_m``) when the collision avoidance
is on and the mission gives none. With the thesis's rule (a pass anywhere) a rover pushed off its
way by the crowd is done where it crosses the line through its goal, metres from it, and then
takes no detour and is made way for by no parked rover: in the hundred-rover permutation run for
900 s, 30, 19, 16 and 28 rovers (seeds 1–4) never reached their goals, against 5, 18, 7 and 9 with
this band (README)."""
_MAX_INTERCEPT_DEG = round(math.degrees(_CONTROLLER["max_intercept_rad"]), 9)


class SensorSpec(Spec):
    """The receivers: one iGPS receiver per rover."""

    rate_hz: Annotated[float, field("receiver sample rate", unit="Hz", ge=MIN_RATE_HZ, le=MAX_RATE_HZ)] \
        = _RECEIVER["rate_hz"]
    noise_scale: Annotated[float, field("scales the error budget (0: noiseless angles)", ge=0.0, le=100.0)] \
        = _RECEIVER["noise_scale"]
    static_errors: Annotated[bool, field("draw the room's static (calibration) errors")] = True
    height_m: Annotated[float, field("receiver height above the floor", unit="m", ge=0.0, le=10.0)] = 0.4
    model: Annotated[Literal["full", "gaussian"],
                     field('"full": sweep angles with the error budget, solved (default) | "gaussian": for large '
                           "fleets, the true position plus the full model's linearised fix error there, from a "
                           "map over the floor (5 cm cells; no multipath, occlusion or gate false alarms; "
                           "a planar vehicle; roverbed.igps.fixmap). The lockstep simulator's: the live world's room runs "
                           "the full model (its receivers publish sweep angles)")] = "full"

    def receiver_config(self) -> ReceiverConfig:
        """The simulated receivers of these settings."""
        return ReceiverConfig(rate_hz=self.rate_hz, static_errors=self.static_errors, noise_scale=self.noise_scale)


class EstimatorSpec(Spec):
    """The onboard estimator: the thesis's 5 Hz loop, or the time-stamped filter at each fix."""

    mode: Annotated[Literal["thesis", "timestamped"],
                    field('"thesis": fixed gains on a jittered loop (2.2) | "timestamped": at each fix (4.2.2)')] \
        = "thesis"
    loop_period_s: Annotated[float, field("thesis mode: the loop's nominal period", unit="s", ge=0.01, le=5.0)] = 0.2
    jitter: Annotated[bool, field("thesis mode: the operating-system scheduling model")] = True
    qk: Annotated[float, field("thesis mode: Qk of the steady-state gains (eq. 2.9-2.11)", ge=1e-6, le=1e6)] = 1.0
    rk: Annotated[float, field("thesis mode: Rk of the steady-state gains", ge=1e-6, le=1e6)] = 0.1
    accel_psd: Annotated[float, field("timestamped mode: acceleration spectral density", unit="m²/s³", gt=0.0)] \
        = _ONBOARD["accel_psd"]
    min_heading_speed_mps: Annotated[float, field("below this estimated speed the heading is held", unit="m/s",
                                                  gt=0.0)] = _ONBOARD["min_heading_speed_mps"]

    def schedule(self):
        """The thesis loop's scheduling model (jitter off: an exact period)."""
        from ..sim.scheduling import LoopSchedule

        if self.jitter:
            return LoopSchedule(nominal_period=self.loop_period_s)
        return LoopSchedule(nominal_period=self.loop_period_s, granularity_s=0.0, hold_probability=0.0)


class ControllerSpec(Spec):
    """Guidance and heading control. Gains: ``kv`` and ``kp`` (default the thesis's), or by pole
    placement for ``design_width_m`` (discrete, at the loop's period). Or a control law of your own:
    ``class`` names it (a class of the Controller protocol, roverbed.control.protocol) and
    ``params`` are its keyword arguments; then only ``speed_mps`` (every rover's plan speed, and the
    class's ``speed_mps`` argument if it takes one) and ``acceptance_radius_m`` (its
    ``acceptance_radius_m`` argument if it takes one) of the built-in settings apply."""

    law: Annotated[Literal["ground_track", "proportional"], field("guidance law (eq. 2.32 or eq. 2.24)")] \
        = _CONTROLLER["law"]
    speed_mps: Annotated[float, field("commanded speed V", unit="m/s", ge=0.01, le=P3AT.max_wheel_speed_mps)] \
        = P3AT.nominal_speed_mps
    kv: Annotated[float, field(f"heading gain K_v (default {THESIS_KV:g}, the thesis's)", ge=1e-3, le=1e3)] \
        | None = None
    kp: Annotated[float, field(f"gain K_p = K_v·α, τ = K_v/K_p (default {THESIS_KP:g})", ge=1e-3, le=1e3)] \
        | None = None
    design_width_m: Annotated[float, field("design the gains for this effective width instead", unit="m",
                                                  ge=0.05, le=5.0)] | None = None
    design_poles: Annotated[tuple[float, float],
                            field("closed-loop poles of the design (default -1, -1)", unit="rad/s")] | None = None
    max_intercept_deg: Annotated[float, field("bound on |θ_d − θ_ref|", unit="deg", ge=0.01, le=90.0)] \
        = _MAX_INTERCEPT_DEG
    acceptance_radius_m: Annotated[float, field("switch to the next waypoint within this distance", unit="m",
                                                ge=0.0)] = _CONTROLLER["acceptance_radius_m"]
    passing_band_m: Annotated[float, field("a waypoint passed (ground track) counts as reached only within this "
                                           "distance of its leg's line; passed farther to the side, the leg starts "
                                           "afresh from where the rover is (default: anywhere, the thesis's rule, "
                                           f"with the collision avoidance off; {AVOIDANCE_PASSING_BAND_M:g} m with "
                                           "it on, which pushes rovers off their ways)", unit="m", gt=0.0)] \
        | None = None
    max_differential_mps: Annotated[float, field("limit on |ΔV| (default: only the wheel limit)",
                                                        unit="m/s", gt=0.0)] | None = None
    turn_radius_m: Annotated[float, field("turn anticipation: follow the arc of this radius tangent to both legs "
                                          "of each corner, its curvature fed forward (default: off, the thesis's "
                                          "switch at the waypoint)", unit="m", gt=0.0, le=10.0)] | None = None
    stop_decel_mps2: Annotated[float, field("brake at this deceleration to stand on the final waypoint (default: "
                                            "off)", unit="m/s²", gt=0.0, le=10.0)] | None = None
    cls: Annotated[str, field("a control law of your own: 'file.py:Class' (relative to this file) or "
                              "'module:Class'", max_length=4096)] | None = msgspec.field(default=None, name="class")
    params: Annotated[dict[str, _ParamValue],
                      field("keyword arguments of `class`: numbers, strings, true/false, lists of them (or of lists)",
                            max_length=MAX_PARAMS)] = {}

    def __post_init__(self):
        if self.cls is not None:
            given = [n for n in ("kv", "kp", "design_width_m", "design_poles", "max_differential_mps",
                                 "turn_radius_m", "stop_decel_mps2", "passing_band_m") if getattr(self, n) is not None]
            given += [n for n in ("law", "max_intercept_deg") if getattr(self, n) != _SPEC_DEFAULTS[n]]
            if given:
                raise ValueError(f"{given[0]}: a setting of the built-in law, meaningless with `class` (give the "
                                 "class's own settings in `params`)")
        elif self.params:
            raise ValueError("params: keyword arguments of `class`, which is not given")
        for name in self.params:
            if not name.isidentifier() or name.startswith("_"):
                raise ValueError(f"params: {name!r} is not a keyword argument's name")
            if name in _INJECTED:
                raise ValueError(f"params: give {name} as controller.{name}, not among the class's params")
        if self.design_width_m is not None and (self.kv is not None or self.kp is not None):
            raise ValueError(f"{'kv' if self.kv is not None else 'kp'}: give either kv and kp or design_width_m, "
                             "not both")
        if self.design_width_m is None and self.design_poles is not None:
            raise ValueError("design_poles: needs design_width_m")
        if self.design_poles is not None and not all(-MAX_POLE_RAD_S <= p <= -MIN_POLE_RAD_S
                                                     for p in self.design_poles):
            raise ValueError(f"design_poles: poles must be within [{-MAX_POLE_RAD_S:g}, {-MIN_POLE_RAD_S:g}] rad/s, "
                             f"got {list(self.design_poles)}")

    def config(self, loop_dt: float) -> ControllerConfig:
        """The built-in law's settings for a loop of period ``loop_dt`` s (used by the discrete pole
        placement); not for a ``class``."""
        if self.cls is not None:
            raise ValueError(f"class: {self.cls} is a law of its own, not the built-in one")
        common = dict(law=self.law, max_intercept_rad=self.max_intercept_deg * DEG,
                      acceptance_radius_m=self.acceptance_radius_m,
                      passing_band_m=math.inf if self.passing_band_m is None else self.passing_band_m,
                      max_differential_mps=math.inf if self.max_differential_mps is None
                      else self.max_differential_mps,
                      turn_radius_m=self.turn_radius_m or 0.0, stop_decel_mps2=self.stop_decel_mps2 or 0.0)
        if self.design_width_m is not None:
            return ControllerConfig.designed(self.design_width_m, speed_mps=self.speed_mps,
                                             poles=self.design_poles or (-1.0, -1.0), loop_dt=loop_dt, **common)
        kv = THESIS_KV if self.kv is None else self.kv
        kp = THESIS_KP if self.kp is None else self.kp
        return ControllerConfig(speed_mps=self.speed_mps, kv=kv, tau_s=kv / kp, **common)

    def controller(self, loop_dt: float, *, where: str = "controller") -> ControllerConfig | Controller:
        """The control law: the built-in law's settings (:meth:`config`), or an instance of
        ``class`` made with ``params`` (and ``speed_mps``, ``acceptance_radius_m`` when its
        constructor takes them). InputError naming ``where``.class if the class cannot be made or
        does not implement the Controller protocol."""
        if self.cls is None:
            try:
                return self.config(loop_dt)
            except ValueError as e:  # poles no gains of the sampled loop can place, and the like
                at = f"{where}.design_poles" if self.design_width_m is not None else where
                raise InputError(f"{at}: {e}") from None
        from ..plugins import load_object, make_object

        at = f"{where}.class"
        params = dict(self.params)
        takes = _keywords(load_object(self.cls, where=at))
        for name in _INJECTED:
            if name in takes:
                params[name] = getattr(self, name)
        return make_object(self.cls, params, where=at, expect=Controller)


def _keywords(cls) -> set[str]:
    """The keyword arguments ``cls(...)`` names (not those a ``**kwargs`` would take)."""
    try:
        sig = inspect.signature(cls)
    except (TypeError, ValueError):
        return set()
    return {n for n, p in sig.parameters.items() if p.kind in (p.KEYWORD_ONLY, p.POSITIONAL_OR_KEYWORD)}


_INJECTED = ("speed_mps", "acceptance_radius_m")  # the built-in settings a user's class may take
_SPEC_DEFAULTS = {"law": _CONTROLLER["law"], "max_intercept_deg": _MAX_INTERCEPT_DEG}


class VehicleSpec(Spec):
    """The vehicle model: the P3-AT (``model``, ``width_m``, ``disturbance``, ``actuation`` and its
    numbers), or a vehicle of your own (``class``, ``params``: any :class:`roverbed.vehicles.Vehicle`;
    the built-in fields are then refused)."""

    model: Annotated[Literal["slip", "plain", "icr"],
                     field('"slip" (default): effective width from speed and turn rate | "plain": '
                           'θ̇ = ΔV/width_m | "icr": the wheel tracks\' centres of rotation from a lateral-friction '
                           f"balance, width B(1 + k(l/B)²) = {P3AT.icr_width_m:.4f}")] | None = None
    width_m: Annotated[float, field("plain model only: its width (default the identified "
                                           f"{P3AT.effective_width_m:.4f})", unit="m", ge=0.05, le=5.0)] | None = None
    disturbance: Annotated[bool, field("speed-loop errors and per-run scatter (default true)")] | None = None
    actuation: Annotated[Literal["ideal", "p3at"],
                         field('"ideal" (default): the wheels take each command at once | "p3at": command '
                               "latency, the firmware's acceleration ramps and the speed loop's lag (the numbers "
                               "below)")] | None = None
    accel_mps2: Annotated[float, field(f"p3at actuation: acceleration limit (default {P3AT.accel_mps2:g}, ARCOS "
                                       "TransAccel)", unit="m/s²", gt=0.0, le=100.0)] | None = None
    decel_mps2: Annotated[float, field(f"p3at actuation: deceleration limit (default {P3AT.decel_mps2:g}, ARCOS "
                                       "TransDecel)", unit="m/s²", gt=0.0, le=100.0)] | None = None
    rot_accel_degps2: Annotated[float, field("p3at actuation: rotational acceleration limit (default "
                                             f"{math.degrees(P3AT.rot_accel_radps2):g}, ARCOS RotAccel)",
                                             unit="deg/s²", gt=0.0, le=10_000.0)] | None = None
    rot_decel_degps2: Annotated[float, field("p3at actuation: rotational deceleration limit (default "
                                             f"{math.degrees(P3AT.rot_decel_radps2):g}, ARCOS RotDecel)",
                                             unit="deg/s²", gt=0.0, le=10_000.0)] | None = None
    speed_loop_time_s: Annotated[float, field("p3at actuation: the speed loop's time constant (default "
                                              f"{P3AT.speed_loop_time_s:g}: no figure at hand)", unit="s", ge=0.0,
                                              le=10.0)] | None = None
    latency_s: Annotated[float, field(f"p3at actuation: fix-to-wheels command latency (default {P3AT.latency_s:g}: "
                                      "no figure at hand)", unit="s", ge=0.0, le=10.0)] | None = None
    cls: Annotated[str, field("a vehicle of your own: 'file.py:Class' (relative to this file) or 'module:Class'",
                              max_length=4096)] | None = msgspec.field(default=None, name="class")
    params: Annotated[dict[str, _ParamValue],
                      field("keyword arguments of `class`: numbers, strings, true/false, lists of them (or of lists)",
                            max_length=MAX_PARAMS)] = {}

    def __post_init__(self):
        if self.cls is not None:
            given = [k for k in ("model", "width_m", "disturbance", "actuation", *_ACTUATION)
                     if getattr(self, k) is not None]
            if given:
                raise ValueError(f"{given[0]}: a P3-AT field, refused with class (a vehicle of your own takes its "
                                 "settings in params)")
            for name in self.params:
                if not name.isidentifier() or name.startswith("_"):
                    raise ValueError(f"params: {name!r} is not a keyword argument's name")
            return
        if self.params:
            raise ValueError("params: keyword arguments of `class`, which is not given")
        if self.model not in (None, "plain") and self.width_m is not None:
            raise ValueError(f"width_m: only the plain model takes a width (the {self.model or 'slip'} model's comes "
                             "from its parameters)")
        if self.actuation != "p3at":
            given = [k for k in _ACTUATION if getattr(self, k) is not None]
            if given:
                raise ValueError(f"{given[0]}: a setting of actuation = \"p3at\" (the ideal vehicle has none)")

    @property
    def label(self) -> str:
        """What the run log's ``/run`` names the vehicle: the P3-AT's model (and ``+p3at`` with the
        actuation on), or the class."""
        if self.cls is not None:
            return self.cls
        return (self.model or "slip") + ("+p3at" if self.actuation == "p3at" else "")

    def params_p3at(self) -> P3ATParams:
        """The P3-AT's numbers with this table's actuation settings in them."""
        changes = {k: getattr(self, k) for k in ("accel_mps2", "decel_mps2", "speed_loop_time_s", "latency_s")
                   if getattr(self, k) is not None}
        for k in ("rot_accel", "rot_decel"):
            if getattr(self, f"{k}_degps2") is not None:
                changes[f"{k}_radps2"] = getattr(self, f"{k}_degps2") * DEG
        return dataclasses.replace(P3AT, **changes) if changes else P3AT

    def vehicle(self, *, where: str = "vehicle", base: str | Path | None = None) -> Vehicle:
        """The vehicle these settings describe: a :class:`~roverbed.vehicles.SkidSteer`, or the
        class built with its params (:func:`roverbed.plugins.make_object`; errors are
        :class:`~roverbed._validate.InputError` naming ``{where}.class``; a relative file against
        ``base``)."""
        if self.cls is not None:
            from ..plugins import make_object

            return make_object(self.cls, dict(self.params), where=f"{where}.class", base=base, expect=Vehicle)
        return SkidSteer(self.params_p3at(), model=self.model or "slip",
                         width_m=self.width_m or P3AT.effective_width_m, disturbance=self.disturbance is not False,
                         actuation=self.actuation == "p3at")


_ACTUATION = ("accel_mps2", "decel_mps2", "rot_accel_degps2", "rot_decel_degps2", "speed_loop_time_s", "latency_s")


class RoverSpec(Spec):
    """One rover of the mission."""

    start: Annotated[tuple[float, float, float], field("start pose: x, y (m), heading (deg, counter-clockwise "
                                                       "from +x)")]
    waypoints: Annotated[tuple[tuple[float, float], ...], field("waypoints [x, y] driven in order", unit="m",
                                                                min_length=1, max_length=MAX_WAYPOINTS)]
    id: Annotated[int, field("rover id (default 1, 2, ... in file order)", ge=0, le=1_000_000)] | None = None
    sensor_phase_s: Annotated[float, field("receiver phase in [0, 1/rate) (default drawn from the seed)",
                                                  unit="s", ge=0.0)] | None = None
    vehicle: Annotated[VehicleSpec, field("this rover's own vehicle, as a [vehicle] table (default the "
                                          "mission's): a mixed fleet")] | None = None
    controller: Annotated[ControllerSpec, field("this rover's own control law, as a [controller] table (default "
                                                "the mission's)")] | None = None

    @property
    def pose(self) -> tuple[float, float, float]:
        """The start pose in SI: x, y (m), heading (rad)."""
        return (self.start[0], self.start[1], self.start[2] * DEG)


class RecordSpec(Spec):
    """How the lockstep simulator records a run (``roverbed run``, the demo; a live base records
    every state it receives, its batch topics as protobuf)."""

    every: Annotated[int, field("record the per-rover topics (/rover/truth, /rover/fix, /rover/estimate, "
                                "/rover/command, /rover/sensor) every this many sensor windows: each rover's "
                                "latest control pass then; events (/rover/contact, /planner/update) every time",
                                ge=1, le=100_000)] = 1
    encoding: Annotated[Literal["protobuf", "json"],
                        field('the per-rover topics\' encoding: "protobuf" (binary columns: time stamps and the '
                              'true and estimated positions float64, the other values float32) | "json" (values '
                              'rounded to 1e-6)')] = "protobuf"
    compression: Annotated[Literal["lz4", "zstd"],
                           field('the log\'s chunks: "lz4" (several times faster to write; logs about 30 % '
                                 'larger) | "zstd"')] = "lz4"
    crc: Annotated[bool, field("the chunks' CRC-32, MCAP's check of what a reader decompresses (false: written as "
                               "0, 'not computed' in the MCAP specification: about 0.5 % less time for a "
                               "thousand-rover run, and a flipped bit in a chunk goes unseen)")] = True


class AvoidanceSpec(Spec):
    """Collision avoidance on every rover (:func:`roverbed.avoidance.safety_filter`): a safety
    filter between each rover's controller and its wheels, fed by its neighbours' broadcast
    estimates; for rovers commanded through their wheels (V, ΔV). In the lockstep simulator."""

    enabled: Annotated[bool, field("on (default: on for a mission of more than one rover; roverbed run "
                                   "--no-avoidance turns it off)")] | None = None
    margin_m: Annotated[float, field("clearance kept between footprints", unit="m", ge=0.0, le=2.0)] \
        = _AVOID["margin_m"]
    neighbours: Annotated[int, field("how many nearest neighbours each rover avoids", ge=1, le=64)] \
        = _AVOID["neighbours"]
    lookahead_m: Annotated[float, field("the controlled point's distance ahead of the rover's centre", unit="m",
                                        gt=0.0, le=1.0)] = _AVOID["lookahead_m"]
    gain_per_s: Annotated[float, field("how fast a rover may close on its barrier (γ)", unit="1/s", gt=0.0,
                                       le=20.0)] = _AVOID["gain_per_s"]
    range_m: Annotated[float, field("neighbours farther than this are not considered", unit="m", ge=0.0,
                                    le=100.0)] = _AVOID["range_m"]
    extra_delay_s: Annotated[float, field("lockstep simulator: each neighbour's state reaches the filter this much "
                                          "later than it was broadcast (a slower network)", unit="s", ge=0.0,
                                          le=5.0)] = 0.0
    drop_ratio: Annotated[float, field("lockstep simulator: the fraction of neighbours' state updates lost at "
                                       "random (the last one heard is kept, its age growing)", ge=0.0,
                                       le=0.9)] = 0.0
    area: Annotated[tuple[float, float, float, float],
                    field("[x_min, x_max, y_min, y_max]: the walls, the rectangle every rover's footprint keeps "
                          "the margin inside (default: the room's floor)", unit="m")] | None = None
    keep_out: Annotated[tuple[tuple[float, float, float], ...],
                        field("discs [x, y, radius] every rover's centre keeps the margin out of (default: below "
                              "each transmitter, where a receiver is outside its fans' reach)", unit="m",
                              max_length=64)] | None = None
    stuck_s: Annotated[float, field("deadlock breaker: a rover on its way that has not come progress_m nearer its "
                                    "goal for this long takes a detour (0: never)", unit="s", ge=0.0, le=600.0)] \
        = _AVOID["stuck_s"]
    progress_m: Annotated[float, field("deadlock breaker: what counts as coming nearer", unit="m", gt=0.0,
                                       le=10.0)] = _AVOID["progress_m"]
    detour_m: Annotated[float, field("deadlock breaker: how far to the right of its way the detour's sub-goal lies",
                                     unit="m", gt=0.0, le=20.0)] = _AVOID["detour_m"]
    detour_s: Annotated[float, field("deadlock breaker: how long a detour lasts at most", unit="s", gt=0.0,
                                     le=600.0)] = _AVOID["detour_s"]
    heading_doubt: Annotated[Literal["assumed", "derived"],
                             field('how far a rover takes its heading to be off: "derived" (from the estimator\'s '
                                   'covariance, the vehicle models and the rover\'s own track: a bound of the true '
                                   'error; every rover keeps its centre\'s barriers too) | "assumed" (0.2 rad, and '
                                   'half of every turn carried on: the true error exceeded it; README)')] \
        = _AVOID["heading_doubt"]

    def __post_init__(self):
        if self.area is not None and not (self.area[0] < self.area[1] and self.area[2] < self.area[3]):
            raise ValueError(f"area: expected [x_min, x_max, y_min, y_max] with min < max, got {list(self.area)}")
        if self.keep_out is not None and any(d[2] < 0 for d in self.keep_out):
            raise ValueError("keep_out: a disc's radius must be ≥ 0")

    def config(self) -> AvoidanceConfig:
        """The filter of these settings (the walls and discs as given: none where not given)."""
        return AvoidanceConfig(margin_m=self.margin_m, neighbours=self.neighbours, lookahead_m=self.lookahead_m,
                               gain_per_s=self.gain_per_s, range_m=self.range_m, area=self.area,
                               keep_out=self.keep_out or (), stuck_s=self.stuck_s, progress_m=self.progress_m,
                               detour_m=self.detour_m, detour_s=self.detour_s, heading_doubt=self.heading_doubt)


class PlannerSpec(Spec):
    """A planner run at the base during the run (:class:`roverbed.planning.Planner`): called with
    the fleet as the rovers report it, it sends them new plans."""

    cls: Annotated[str, field('"module:Class" or "file.py:Class" (a file relative to this file)', min_length=3,
                              max_length=4096)] = msgspec.field(name="class")
    params: Annotated[dict[str, Any], field("keyword arguments of the class (JSON values)", max_length=256)] = {}
    period_s: Annotated[float, field("how often it is called (default: the planner's own period_s)", unit="s",
                                     ge=0.01, le=3600.0)] | None = None

    def __post_init__(self):
        try:
            text = json.dumps(self.params, allow_nan=False)
        except (TypeError, ValueError) as e:
            raise ValueError(f"params: expected JSON values (numbers, strings, booleans, lists, tables), {e}") \
                from None
        if len(text.encode()) > MAX_PARAMS_BYTES:
            raise ValueError(f"params: {len(text.encode())} bytes as JSON, at most {MAX_PARAMS_BYTES}")


class OnboardSpec(Spec):
    """The settings of a rover's onboard software, as a plan message carries them."""

    estimator: EstimatorSpec = EstimatorSpec()
    controller: ControllerSpec = ControllerSpec()
    sensor: SensorSpec = SensorSpec()
    avoidance: Annotated[AvoidanceSpec, field("the collision avoidance the rover runs (none: off)")] | None = None
    vehicle: Annotated[VehicleSpec, field('the rovers\' vehicle where its actuation lags the commands (actuation = '
                                          '"p3at"): the collision avoidance counts the rover\'s turns through it '
                                          '(none: the commands act at once)')] | None = None

    def actuation_model(self, width_m: float):
        """The rovers' actuation as :class:`roverbed.onboard.OnboardAvoidance` takes it (None: none
        given, or the wheels take each command at once)."""
        v = self.vehicle
        return None if v is None or v.cls is not None else v.vehicle().actuation_model(width_m)

    @property
    def loop_period_s(self) -> float:
        """Period of the control loop: the thesis loop's, or the sensor's in time-stamped mode."""
        return self.estimator.loop_period_s if self.estimator.mode == "thesis" else 1.0 / self.sensor.rate_hz


def onboard_config(spec: OnboardSpec, *, source: str | None = None) -> OnboardConfig:
    """The onboard software's configuration for these settings; a user's controller class is
    made here (InputError naming ``source``: controller.class if it cannot be)."""
    e = spec.estimator
    where = f"{source}: controller" if source else "controller"
    law = spec.controller.controller(spec.loop_period_s, where=where)
    if spec.avoidance is not None and isinstance(law, ControllerConfig) and spec.controller.passing_band_m is None:
        law = dataclasses.replace(law, passing_band_m=AVOIDANCE_PASSING_BAND_M)
    return OnboardConfig(mode=e.mode, controller=law,
                         thesis_gains=steady_state_gains(e.loop_period_s, e.qk, e.rk),
                         accel_psd=e.accel_psd, min_heading_speed_mps=e.min_heading_speed_mps)


class MissionSpec(Spec):
    """A scenario or mission file (every field but ``rover`` has a default)."""

    rover: Annotated[tuple[RoverSpec, ...], field("one [[rover]] table per rover", min_length=1,
                                                  max_length=MAX_ROVERS)]
    name: Annotated[str, field("the run's name (default the file's stem)", max_length=200)] | None = None
    description: Annotated[str, field("one line on what it is", max_length=10_000)] = ""
    duration_s: Annotated[float, field("simulated or live duration", unit="s", gt=0.0, le=MAX_DURATION_S)] = 60.0
    seed: Annotated[int, field("seed of every random stream", ge=0, le=2**63 - 1)] = 1
    room: Annotated[str, field('"default" (the thesis\'s room), a shipped room, or a room file relative to this '
                               "file", max_length=4096)] = "default"
    record_sensor: Annotated[bool, field("also log raw sweep angles (/rover/sensor)")] = False
    rendezvous: Annotated[bool, field("the rovers are sent to meet: their final waypoints are one meeting place, "
                                      "reached at about the same time (thesis 3.3.1); only then do the summary "
                                      "and the report give the fleet's miss distance and arrival spread")] = False
    record: Annotated[RecordSpec, field("how the run is recorded: decimation, encoding, compression")] = RecordSpec()
    sensor: SensorSpec = SensorSpec()
    estimator: EstimatorSpec = EstimatorSpec()
    controller: ControllerSpec = ControllerSpec()
    vehicle: VehicleSpec = VehicleSpec()
    planner: Annotated[PlannerSpec, field("optional: a planner that re-plans the fleet during the run")] | None = None
    avoidance: AvoidanceSpec = AvoidanceSpec()

    def __post_init__(self):
        if self.name is not None and not self.name.isprintable():
            raise ValueError("name: expected one line of printable characters")
        seen = set()
        period = 1.0 / self.sensor.rate_hz
        for i, r in enumerate(self.rover):
            rid = i + 1 if r.id is None else r.id
            if rid in seen:
                raise ValueError(f"rover[{i}].id: {rid} is used by another rover")
            seen.add(rid)
            if r.sensor_phase_s is not None and r.sensor_phase_s >= period:
                raise ValueError(f"rover[{i}].sensor_phase_s: {r.sensor_phase_s:g} is out of range [0, {period:g})")
        if self.record_sensor and self.sensor.model == "gaussian":
            raise ValueError('record_sensor: the "gaussian" sensor model has no sweep angles to record')
