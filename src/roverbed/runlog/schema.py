"""The run log's topics and their fields, declared once.

Every message a producer writes (:class:`~roverbed.runlog.RunLogWriter` refuses any other), every
field a reader asks for (:meth:`~roverbed.runlog.RunLog.table`), the table in the package doc and
each channel's JSON schema in the MCAP file come from :data:`TOPICS`.

A message is ``{"t": s, ["rover": [ids…],] <field>: value, …}``: ``t`` is the message's time, in s
since the run's start. A per-rover topic carries ``rover``, the ids of the rovers it speaks of, and
every field of it has the rover axis first (``(R,)``, or ``(R, …)`` as ``shape`` says); a value that
a rover lacks in that message is ``null`` (read back as NaN). Units are SI; ``unit`` "" marks a
count, a code or text.
"""

from __future__ import annotations

import json
import textwrap
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from functools import cached_property

from .._validate import did_you_mean

__all__ = ["Field", "Topic", "SchemaError", "TOPICS", "RUN", "PLAN", "TRUTH", "SENSOR", "FIX", "ESTIMATE",
           "COMMAND", "FLEET_STATE", "FLEET_COMMAND", "FLEET_EVENT", "PLANNER_UPDATE", "PLANNER_ERROR", "ONBOARD_ERROR",
           "CONTACT", "ROBOT_ODOMETRY",
           "topic", "topic_table"]

DTYPES = ("float", "int", "bool", "str")


class SchemaError(ValueError):
    """A message or a request that does not match its topic's declaration."""


@dataclass(frozen=True)
class Field:
    """One field: ``name``; ``dtype`` one of "float", "int", "bool", "str" (of each element for a
    per-rover field); ``unit`` (SI, "" for counts, codes and text); ``doc`` one line; ``shape`` the
    axes after the rover axis (e.g. "W, 2"), "" for one value per rover (on a topic that is not
    per rover: the axes of the field's array, "" for a single value); ``optional``: a message may
    leave it out (it is written only when the producer has it: the altitude of a vehicle that
    leaves the floor), and a log written before it existed reads as it was."""

    name: str
    dtype: str
    unit: str
    doc: str
    shape: str = ""
    optional: bool = False

    def __post_init__(self) -> None:
        if self.dtype not in DTYPES:
            raise ValueError(f"field {self.name}: `dtype` must be one of {', '.join(DTYPES)}, got {self.dtype!r}")


@dataclass(frozen=True)
class Topic:
    """One topic: ``name``; ``doc`` one line; ``per_rover`` (messages carry ``rover`` and each field
    has the rover axis first); ``writers`` the programs that write it ("sim": the lockstep
    simulator, "base": the base station, "drive": ``roverbed drive`` and the circle test on a
    robot); ``fields`` in the order they are written; ``columnar``: a batch topic of numbers,
    written as binary columns (protobuf, :mod:`roverbed.runlog._proto`) rather than JSON;
    ``single``: its float fields written as float32 in those columns (the others float64) — values
    that need no more than float32's seven digits (a velocity, a heading to 0.2 µrad, a fix's
    position and covariance: the fix's own noise is a thousand times coarser); the time stamps,
    and the true and estimated positions the metrics read (and difference), stay float64."""

    name: str
    doc: str
    per_rover: bool
    writers: tuple[str, ...]
    fields: tuple[Field, ...]
    columnar: bool = False
    single: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.columnar and (not self.per_rover or any(f.dtype == "str" for f in self.fields)):
            raise ValueError(f"topic {self.name}: a columnar topic is per rover and has no text fields")
        floats = {f.name for f in self.fields if f.dtype == "float"} - {"time"}
        if self.single and (not self.columnar or not set(self.single) <= floats):
            raise ValueError(f"topic {self.name}: `single` names float fields of a columnar topic, not the time")

    @cached_property
    def names(self) -> tuple[str, ...]:
        """The fields' names, in order."""
        return tuple(f.name for f in self.fields)

    @cached_property
    def required(self) -> tuple[str, ...]:
        """The fields every message carries (all but the optional ones), in order."""
        return tuple(f.name for f in self.fields if not f.optional)

    @cached_property
    def keys(self) -> frozenset[str]:
        """Every key a message on this topic must carry: the required fields, with ``rover`` when
        per-rover (not ``t``); it may also carry the optional fields."""
        return frozenset(self.required + (("rover",) if self.per_rover else ()))

    @cached_property
    def allowed(self) -> frozenset[str]:
        """Every key a message on this topic may carry: :attr:`keys` and the optional fields."""
        return self.keys | frozenset(self.names)

    def field(self, name: str) -> Field:
        """The declaration of field ``name``; :class:`SchemaError` naming it if it is not declared."""
        for f in self.fields:
            if f.name == name:
                return f
        raise SchemaError(f"topic {self.name}: no field '{name}'{did_you_mean(name, self.names)}")

    def check(self, keys: Iterable[str]) -> None:
        """Refuse a message whose keys are not this topic's (all of :attr:`keys`, others only from
        :attr:`allowed`), naming the field."""
        given = set(keys)
        if self.keys <= given <= self.allowed:
            return
        missing = [k for k in (("rover",) if self.per_rover else ()) + self.required if k not in given]
        for k in sorted(given - self.allowed):
            if k == "rover":
                raise SchemaError(f"topic {self.name}: field 'rover' given, but the topic is not per-rover")
            # a misspelt field is most likely one of those left out
            raise SchemaError(f"topic {self.name}: field '{k}' is not declared"
                              f"{did_you_mean(k, missing or self.allowed)}")
        raise SchemaError(f"topic {self.name}: field '{missing[0]}' is missing")

    def json_schema(self) -> str:
        """A JSON Schema of this topic's messages (for tools that open the MCAP file), its fields
        described by their unit and doc."""
        def prop(f: Field) -> dict:
            one = {"type": {"float": "number", "int": "integer", "bool": "boolean", "str": "string"}[f.dtype]}
            if f.dtype == "float":
                one = {"type": ["number", "null"]}
            desc = f.doc + (f" [{f.unit}]" if f.unit else "") + (" (optional)" if f.optional else "")
            if not self.per_rover and f.shape:
                return {"type": "array", "description": f"{f.shape}: {desc}"}
            if self.per_rover:
                return {"type": "array", "items": one, "description": f"per rover{f', ' + f.shape if f.shape else ''}"
                                                                       f": {desc}"}
            return dict(one, description=desc)

        props = {"t": {"type": "number", "description": "time of the message [s]"}}
        if self.per_rover:
            props["rover"] = {"type": "array", "items": {"type": "integer"}, "description": "rover ids"}
        props.update({f.name: prop(f) for f in self.fields})
        optional = {f.name for f in self.fields if f.optional}
        return json.dumps({"title": self.name, "description": self.doc, "type": "object", "properties": props,
                           "required": sorted(set(props) - optional)}, ensure_ascii=False, sort_keys=True)


def _fields(*rows: tuple) -> tuple[Field, ...]:
    return tuple(Field(*row) for row in rows)


_TIME = ("time", "float", "s", "when it was taken, per rover (NaN: no value in this message)")


def _xy(what: str, note: str = "") -> tuple[tuple, tuple]:
    return ("x", "float", "m", f"{what} position x{note}"), ("y", "float", "m", f"{what} position y")


RUN = Topic("/run", "once: what ran (the scenario's text, seed and settings)", False, ("sim", "base"), _fields(
    ("name", "str", "", "the scenario's name"),
    ("description", "str", "", "the scenario's description"),
    ("scenario", "str", "", "the scenario file's text (TOML)"),
    ("seed", "int", "", "the seed of every random stream"),
    ("mode", "str", "", "estimator mode: \"thesis\" or \"timestamped\""),
    ("duration_s", "float", "s", "the scenario's duration"),
    ("sensor_rate_hz", "float", "Hz", "the positioning sensor's rate"),
    ("loop_period_s", "float", "s", "the control loop's nominal period"),
    ("law", "str", "", "guidance law: \"ground_track\" or \"proportional\", or a user's controller "
                       "(file.py:Class or module:Class; its gains null)"),
    ("kv", "float", "s", "heading gain K_v of H(s) = K_v (s + α), as resolved (thesis 2.3.2)"),
    ("tau_s", "float", "s", "ground-track time constant τ = 1/α, as resolved"),
    ("max_intercept_rad", "float", "rad", "bound on |θ_d − θ_ref|"),
    ("vehicle", "str", "", "vehicle model: \"slip\", \"plain\" or \"icr\" (\"+p3at\" with the actuation on), "
     "or the class of a vehicle of your own"),
    ("designed_for_width_m", "float", "m", "the width the gains were designed for (NaN: gains as given)"),
    ("live", "bool", "", "recorded by the base station from a live run (else by the simulator)"),
    ("t0_epoch_s", "float", "s", "live: the run's start, epoch time (NaN: simulated)"),
    ("fleet", "str", "", "live: the fleet's name (null: simulated)"),
    ("record_every", "int", "", "the per-rover topics were recorded every this many sensor windows "
     "(scenario [record] every; absent: every window)", "", True),
))

PLAN = Topic("/rover/plan", "once: the plans as dispatched", True, ("sim", "base"), _fields(
    ("waypoints", "float", "m", "waypoints x, y, padded with NaN to the longest plan", "W, 2"),
    ("count", "int", "", "how many waypoints the rover's plan has"),
    ("start_x", "float", "m", "start position x"),
    ("start_y", "float", "m", "start position y"),
    ("start_heading", "float", "rad", "start heading"),
    ("speed_mps", "float", "m/s", "commanded speed V"),
    ("acceptance_radius_m", "float", "m", "a waypoint counts as reached within this distance"),
    ("footprint_radius_m", "float", "m", "the body's footprint seen from above, a circle about the pose "
     "(roverbed.vehicles.footprint_of; absent: the P3-AT's)", "", True),
))

TRUTH = Topic("/rover/truth", "true poses of simulated vehicles (also of a live run's simulated world)", True,
              ("sim", "base"), _fields(
    _TIME,
    *_xy("true"),
    ("heading", "float", "rad", "true heading, counter-clockwise from +x"),
    ("z", "float", "m", "true altitude of the body (only for a vehicle that leaves the floor)", "", True),
), columnar=True, single=("heading",))

SENSOR = Topic("/rover/sensor", "receiver samples (when the scenario records them)", True, ("sim",), _fields(
    _TIME,
    ("sweep", "float", "rad", "sweep angles (azimuth, elevation) per transmitter; NaN: not seen", "M, 2"),
), columnar=True)

FIX = Topic("/rover/fix", "position fixes", True, ("sim",), _fields(
    _TIME,
    *_xy("fixed", " (NaN: no fix)"),
    ("z", "float", "m", "fixed position z"),
    ("status", "int", "", "fix status code (roverbed.igps.fix.FixStatus; 0, 1 and 6 carry a position: has_position)"),
    ("cov_xx_mm2", "float", "mm²", "covariance of the fix, xx"),
    ("cov_xy_mm2", "float", "mm²", "covariance of the fix, xy"),
    ("cov_yy_mm2", "float", "mm²", "covariance of the fix, yy"),
), columnar=True, single=("x", "y", "z", "cov_xx_mm2", "cov_xy_mm2", "cov_yy_mm2"))

ESTIMATE = Topic("/rover/estimate", "the onboard estimator's output, each control step", True, ("sim", "base"),
                 _fields(
    _TIME,
    *_xy("estimated"),
    ("vx", "float", "m/s", "estimated velocity x"),
    ("vy", "float", "m/s", "estimated velocity y"),
    ("heading", "float", "rad", "estimated heading"),
), columnar=True, single=("vx", "vy", "heading"))

COMMAND = Topic("/rover/command", "the commands and the guidance state, each control step", True,
                ("sim", "base"), _fields(
    ("time", "float", "s", "when the rover's loop ran (NaN: it did not, or it was not driving)"),
    ("v", "float", "m/s", "commanded speed V"),
    ("dv", "float", "m/s", "commanded differential ΔV = V_right − V_left"),
    ("heading_desired", "float", "rad", "guidance's desired heading θ_d"),
    ("cross_track", "float", "m", "cross-track error, positive left of the leg"),
    ("target", "float", "", "index of the waypoint driven to"),
    ("done", "float", "", "1 once the plan is done, else 0"),
    ("command", "float", "", "the command's columns, for a vehicle whose command is not the wheels' (V, ΔV) "
     "(v and dv then NaN)", "C", True),
), columnar=True, single=("v", "dv", "heading_desired", "cross_track", "target", "done"))

FLEET_STATE = Topic("/fleet/state", "live: the rovers' states as reported", True, ("base",), _fields(
    _TIME,
    ("mode", "str", "", "the rover's mode (roverbed.fleet.messages.MODES)"),
    ("health", "str", "", "estimator health, e.g. \"ok\", \"coasting\", \"lost\""),
    ("fix_age", "float", "s", "time since the last good fix"),
    ("reason", "str", "", "why it stopped (null: it did not)"),
    ("estop_t", "float", "s", "when it received an emergency stop (NaN: never)"),
    ("battery_v", "float", "V", "the robot's battery voltage (NaN: not reported)"),
    ("motors_enabled", "float", "", "1: the robot's motors are enabled, 0: not (NaN: not reported)"),
    ("stalled", "float", "", "1: a wheel stalled, 0: none (NaN: not reported)"),
    ("bumped", "float", "", "1: a bumper pressed, 0: none (NaN: not reported)"),
    ("robot_fault", "str", "", "why the robot cannot be driven (null: it can, or not reported)"),
))

FLEET_COMMAND = Topic("/fleet/command", "live: a command seen on the network", False, ("base",), _fields(
    ("action", "str", "", "start, stop or estop"),
    ("target", "int", "", "the rover it was sent to (−1: every rover)"),
    ("seq", "int", "", "the sender's sequence number"),
))

FLEET_EVENT = Topic("/fleet/event", "live: rovers joining, plans sent, messages rejected", False, ("base",), _fields(
    ("event", "str", "", "what happened, in words"),
))

PLANNER_UPDATE = Topic("/planner/update", "a new plan for one rover, from the planner (or the experimenter) during "
                       "the run", False, ("sim", "base"), _fields(
    ("rover", "int", "", "the rover it is for"),
    ("revision", "int", "", "how many new plans that rover has been given, this one included (1: the first)"),
    ("waypoints", "float", "m", "waypoints x, y, driven in order from where the rover is (none: its plan and its "
     "progress kept, only the speed or start time changed)", "N, 2"),
    ("speed", "float", "m/s", "commanded speed V (NaN: the controller's)"),
    ("start_time", "float", "s", "when the rover starts driving it, s of the run"),
))

PLANNER_ERROR = Topic("/planner/error", "the planner raised or answered wrongly; the rovers were stopped", False,
                      ("sim", "base"), _fields(
    ("error", "str", "", "the planner and what it did, in words"),
))

ONBOARD_ERROR = Topic("/onboard/error", "the rovers' control law raised or answered wrongly; the rovers were stopped",
                      False, ("sim",), _fields(
    ("error", "str", "", "the law and what it did, in words"),
))

CONTACT = Topic("/rover/contact", "pairs of rovers whose footprints began or ceased to overlap (true poses: at "
                "the simulator's window start, or as a live world reports them); one message per time, a pair per "
                "element", False, ("sim", "base"), _fields(
    ("event", "str", "", "\"begin\": the footprints came to overlap; \"end\": they are apart again", "N"),
    ("rover_a", "int", "", "the pair's first rover (the smaller id)", "N"),
    ("rover_b", "int", "", "the pair's second rover", "N"),
    ("separation_m", "float", "m", "the distance between their centres then", "N"),
    ("contact_distance_m", "float", "m", "the sum of their footprint radii: closer than this, they touch", "N"),
))

ROBOT_ODOMETRY = Topic("/robot/odometry", "a robot driven open loop: its odometry as it reports it, and the "
                       "command in force", False, ("drive",), _fields(
    ("time", "float", "s", "when the robot measured it, since the drive's start"),
    ("x", "float", "m", "odometry position x, in the robot's odometry frame"),
    ("y", "float", "m", "odometry position y"),
    ("heading", "float", "rad", "odometry heading, counter-clockwise"),
    ("v", "float", "m/s", "forward speed as the wheels report it"),
    ("w", "float", "rad/s", "turn rate as the wheels report it"),
    ("v_cmd", "float", "m/s", "commanded speed V in force when it was measured"),
    ("dv_cmd", "float", "m/s", "commanded differential ΔV = V_right − V_left in force"),
    ("segment", "int", "", "which run of the drive it belongs to (0 for roverbed drive; the circle test's run)"),
    ("battery_v", "float", "V", "the robot's battery voltage (NaN: not reported)"),
    ("fault", "str", "", "why the robot stopped being driven (null: it did not)"),
))

TOPICS: Mapping[str, Topic] = {tp.name: tp for tp in (RUN, PLAN, TRUTH, SENSOR, FIX, ESTIMATE, COMMAND, FLEET_STATE,
                                                      FLEET_COMMAND, FLEET_EVENT, PLANNER_UPDATE, PLANNER_ERROR,
                                                      ONBOARD_ERROR, CONTACT, ROBOT_ODOMETRY)}
"""Every topic of a run log, by name."""


def topic(name: str | Topic) -> Topic:
    """The declaration of topic ``name`` (a :class:`Topic` passes through); :class:`SchemaError` if
    it is not declared."""
    if isinstance(name, Topic):
        return name
    tp = TOPICS.get(name)
    if tp is None:
        raise SchemaError(f"unknown run-log topic '{name}'{did_you_mean(str(name), TOPICS)}")
    return tp


def topic_table(width: int = 100) -> str:
    """The topics as the package doc lists them: name, what it holds, who writes it, its fields."""
    lines = []
    for tp in TOPICS.values():
        who = ", ".join({"sim": "simulator", "base": "base", "drive": "drive"}[w] for w in tp.writers)
        lines.append(f"{tp.name:<16} {tp.doc}")
        head = f"{'per rover' if tp.per_rover else 'one value each'}; by {who}: "
        optional = [f.name for f in tp.fields if f.optional]
        text = head + ", ".join(tp.required) + (f"; optional: {', '.join(optional)}" if optional else "")
        lines += textwrap.wrap(text, width, initial_indent=" " * 17,
                               subsequent_indent=" " * 19)
    return "\n".join(lines)
