"""The base station: dispatches a mission's plans, monitors the rovers, records the run (thesis 3.1.2).

A mission is a lockstep scenario file (:mod:`roverbed.sim.scenario`): its rovers, their start
poses and waypoints, the controller and estimator settings. The base picks the run's start time
``t0`` (now + ``lead_s``), sends every rover its plan (waypoints, speed, start time ``t0``, the
onboard settings) and resends it to any rover whose heartbeat shows another plan or none — a
rover that starts late, or that was killed and restarted (then from the waypoint it had reached,
at its last reported pose). A rover that still does not show the plan after
:data:`PLAN_NOT_TAKEN_S` of resends is named once in a warning and an event (its program refuses
the plan; its log says why).

Re-planning (thesis 3.1.2: "the interface to the waypoint planner"): :meth:`BaseStation.replan`
gives a rover a new plan (:class:`roverbed.planning.PlanUpdate`) — a new revision with a name of
its own (``mission/rover/<run token>/k`` for the k-th; the run token is random, so a plan name
cannot be guessed), from where the rover last reported it stood,
dispatched as the mission's plan is (resent until its heartbeat shows it held; a rover restarted
resumes its newest revision from the waypoint it had reached on it) and recorded on
``/planner/update``. A :class:`roverbed.planning.Planner` given to the base is asked for updates
in its loop: ``start(view)`` once before the run (when it defines it), ``update(view)`` every
``period_s`` of the run, with the fleet as the base last heard it (:meth:`BaseStation.view`). A
planner that raises or answers what is not a list of valid updates
(:func:`roverbed.planning.check_updates`) halts the run: the error is recorded
(``/planner/error``), every rover is told to stop, no plan is sent any more, and the run is
recorded until its end (:attr:`BaseStation.planner_error` says so; ``roverbed base`` exits 1).

Stops that arrive: a stop or an emergency stop the base sends (:meth:`BaseStation.command`: its
own at the run's end and when a planner fails, or a script's) or hears on the network (a
person's, ``roverbed command estop``) is sent again to every rover it names, every
:data:`REPEAT_S`, until that rover's latest state shows it — emergency-stopped for
an e-stop; idle, finished, emergency-stopped or stopped for a reason that holds for a stop — or
the run ends (then for at most :data:`SETTLE_S` more); each confirmation is an event ("rover 2
confirmed estop 0.012 s after it was sent"). A rover stopped because it lost the base ("link
lost") is told to start again 0.5 s after its state reaches the base again (by then the base's
heartbeats reach it too), and every 0.5 s until it runs, while
the run goes on — not after a stop or e-stop addressed to it since it last ran (the base's own
or anyone's), nor once a planner failed.

Collision avoidance (the mission's ``[avoidance]``, on by default for more than one rover): each
rover avoids its neighbours by itself (:mod:`roverbed.avoidance`), from their states as the base
relays them. Every loop step (20 Hz) the base publishes every rover's latest state it heard — its
estimate's time stamp, position and velocity, its footprint — on ``roverbed/<fleet>/neighbours``
(:class:`roverbed.fleet.messages.NeighbourStates`, signed by the base as its orders are: a rover
can check it without holding the other rovers' keys, and holding one rover's keys does not make
a phantom neighbour). A rover's states reach the others one relay later (a few ms, and at most one
base step); their age is in their time stamps, and a rover treats an old state conservatively.
The base also records the contacts of the simulated world's true poses on ``/rover/contact``.

A plan the base did not make — one a person sent (``roverbed command goto``) — is not fought: once
a rover that held one of this run's plans shows (its heartbeat) it holds another, the base does
not resend its own over it (an event says "rover N took a manual plan"); only a plan update made
after that is sent to it. (A rover that never held one of this run's plans — its plan is of an
earlier run — is sent this run's.)

Records, in the run-log format of the simulator (:mod:`roverbed.runlog`, topics and fields as
declared in :mod:`roverbed.runlog.schema`; times are s since ``t0``): ``/run`` and ``/rover/plan``
as the simulator writes them (:func:`roverbed.sim.recording.write_header`), ``/rover/estimate``,
``/rover/command`` and ``/rover/truth`` (from a simulated world) with the simulator's fields, so
the metrics of :mod:`roverbed.analysis.metrics` read a live run as they read a simulated one;
``/planner/update`` and ``/planner/error``; and, live only, ``/fleet/state`` (mode, fix age,
estimator health, why stopped), ``/fleet/command`` (commands seen on the network) and
``/fleet/event`` (rovers joining, plans sent, manual plans taken, refused messages: the first ten
with their reasons, then their counts by reason once a second).

The log is written in segments, ``DIR/base-NNN.mcap``, flushed every ``flush_s``; ``DIR/run.json``
holds the run's start time and the plan updates made. A base restarted on the same DIR adopts the
run (same ``t0``, same plan names and updates: the rovers keep driving and nothing is resent; its
planner's ``start`` is not called again) and writes the next segment; a killed base loses at most
its last ``flush_s``. At the end the segments are merged into ``DIR/run.mcap``.
"""

from __future__ import annotations

import json
import logging
import math
import secrets
import threading
import time
from collections import Counter, deque
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from .._validate import InputError
from ..planning import FleetView, PlannerError, check_updates
from ..runlog import RunLog, RunLogWriter, read_log
from ..runlog.schema import PLANNER_ERROR, PLANNER_UPDATE
from ..avoidance.contacts import ContactTracker, contact_records
from ..runlog.schema import CONTACT
from ..runlog.foxglove import FoxgloveRecorder, foxglove_records
from ..sim.recording import plan_waypoints, run_metadata, scenario_extent, write_header
from ..vehicles import footprint_of
from .messages import (Command, Heartbeat, MessageError, NeighbourStates, Plan, RoverState, Truth, key,
                       rover_id_from_key)
from .modes import FIX_LOST, LINK_LOST

__all__ = ["BaseStation", "read_fleet_log", "merge_segments", "TERMINAL_MODES", "REPEAT_S", "SETTLE_S"]

log = logging.getLogger(__name__)

_REFUSALS_IN_FULL = 10

TERMINAL_MODES = ("finished",)
"""The modes in which a rover is done with the run. An emergency-stopped rover is not: it may be
released and driven on, so a run of emergency-stopped rovers lasts until its time is up."""
_LOOP_S = 0.05
_HEARTBEAT_S = 0.2
_RESEND_S = 0.5
PLAN_NOT_TAKEN_S = 10.0
"""A rover whose heartbeat still does not show the plan the base has been resending for this long is
named in a warning and an event, once per plan (its program refuses it: its log says why;
:func:`plans_not_taken` reads them back)."""
_NOT_TAKEN = "has not taken plan"


def plans_not_taken(run: RunLog) -> list[str]:
    """The events of a base's run log that name a rover not taking its plan (:data:`PLAN_NOT_TAKEN_S`)."""
    return [e["event"] for e in run.messages.get("/fleet/event", [])
            if isinstance(e.get("event"), str) and f" {_NOT_TAKEN} " in e["event"]]
REPEAT_S = 0.2
"""A stop or e-stop not yet confirmed by a rover's state is sent to it again this often, s."""
SETTLE_S = 2.0
"""How long the base waits at the run's end for its last stops to be confirmed, s."""
_STOPS = ("stop", "estop")
_RELEASES = ("release", "start")  # orders that undo the stops sent before them


def stop_confirmed(action: str, st: RoverState | None) -> bool:
    """Whether the rover state ``st`` shows the order ``action`` ("stop" or "estop") carried out: an
    e-stop, emergency-stopped; a stop, a rover that does not drive and will not by itself (idle,
    finished, emergency-stopped, or stopped for a reason a stop command holds — not "fix lost" nor
    "link lost", which clear without one)."""
    if st is None:
        return False
    if action == "estop":
        return st.mode == "estopped"
    return st.mode in ("idle", "finished", "estopped") or (st.mode == "stopped" and st.reason not in (FIX_LOST,
                                                                                                       LINK_LOST))


@dataclass
class _Order:
    """A stop or e-stop the base sent: to the rovers ``left`` (indices) not yet confirmed, at ``t``
    (epoch s) with sequence number ``seq``; sent again at ``next_at``."""

    action: str
    t: float
    seq: int
    left: list
    next_at: float


_STATE_COLUMNS = ("time", "x", "y", "vx", "vy", "heading", "v", "dv", "heading_desired", "cross_track", "target",
                  "fix_age", "estop_t", "battery_v", "motors_enabled", "stalled", "bumped")
"""The numeric columns of a batch of states the base records (time and estop_t in s since t0)."""


def _flag(value: bool | None) -> float:
    """A rover's yes/no report as the log holds it: 1.0, 0.0, NaN for not reported."""
    return math.nan if value is None else float(value)


def _segments(out_dir: Path) -> list[Path]:
    return sorted(out_dir.glob("base-[0-9][0-9][0-9].mcap"))


def read_fleet_log(out_dir: str | Path) -> RunLog:
    """The run recorded in ``out_dir``: ``run.mcap`` if the base finished, else its segments joined
    (each read up to its last flush)."""
    out_dir = Path(out_dir)
    if (out_dir / "run.mcap").exists():
        return read_log(out_dir / "run.mcap")
    segs = _segments(out_dir)
    if not segs:
        raise InputError(f"{out_dir}: no run log (run.mcap or base-NNN.mcap)")
    logs = [read_log(p) for p in segs]
    merged = RunLog(out_dir / "run.mcap", dict(logs[0].metadata), {}, all(lg.complete for lg in logs))
    for lg in logs:
        for topic, msgs in lg.messages.items():
            merged.messages.setdefault(topic, []).extend(msgs)
    return merged


def merge_segments(out_dir: str | Path) -> Path:
    """Join ``out_dir``'s segments into ``out_dir/run.mcap`` (kept: the segments)."""
    out_dir = Path(out_dir)
    segs = _segments(out_dir)
    if not segs:
        raise InputError(f"{out_dir}: no base-NNN.mcap segments")
    logs = [read_log(p) for p in segs]
    tmp = out_dir / "run.mcap.part"
    with RunLogWriter(tmp, metadata={k: v for k, v in logs[0].metadata.items() if k != "format_version"}) as w:
        for p, lg in zip(segs, logs):
            fox = foxglove_records(p)  # (topic, ns, data, schema): the Foxglove views, as they were written
            order = sorted([(m["t"], topic, i) for topic, msgs in lg.messages.items() for i, m in enumerate(msgs)]
                           + [(ns / 1e9, topic, -1 - i) for i, (topic, ns, *_) in enumerate(fox)],
                           key=lambda x: (x[0], x[1] != "/run"))
            for t, topic, i in order:
                if i < 0:
                    w.write_foxglove_raw(topic, t, fox[-1 - i][2], fox[-1 - i][3])
                    continue
                m = dict(lg.messages[topic][i])
                w.write(topic, m.pop("t"), **m)
    tmp.replace(out_dir / "run.mcap")
    return out_dir / "run.mcap"


@dataclass(frozen=True)
class _Revision:
    """A plan update as the base holds it: waypoints (N, 2), speed m/s (None: the controller's),
    start time (epoch s), start pose (3,) where the rover was believed to stand when it was made."""

    waypoints: np.ndarray
    speed: float | None
    start_time: float
    start: np.ndarray

    def as_json(self) -> dict:
        return {"waypoints": self.waypoints.tolist(), "speed": self.speed, "start_time": self.start_time,
                "start": self.start.tolist()}

    @classmethod
    def from_json(cls, d: dict) -> _Revision:
        return cls(np.array(d["waypoints"], dtype=float).reshape(-1, 2), None if d["speed"] is None else
                   float(d["speed"]), float(d["start_time"]), np.array(d["start"], dtype=float).reshape(3))


class BaseStation:
    """The base of ``scenario`` on ``bus``, recording into ``out_dir``.

    ``lead_s``: time between dispatch and the start; ``end_after_s``: the run ends at ``t0 +
    end_after_s`` at the latest (default: the scenario's duration), earlier when every rover is
    finished (on the newest plan the base gave it, or a manual one);
    ``planner``: a :class:`roverbed.planning.Planner` run in the base's loop (module doc), every
    ``planner_period_s`` (default: its own ``period_s``)."""

    def __init__(self, bus, scenario, out_dir: str | Path, *, lead_s: float = 2.0, end_after_s: float | None = None,
                 flush_s: float = 0.5, clock=time.time, planner=None, planner_period_s: float | None = None):
        self.bus, self.scenario, self.clock = bus, scenario, clock
        self.out_dir = Path(out_dir)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.ids = np.array([r.id for r in scenario.rovers], dtype=np.int64)
        self._index = {int(r): i for i, r in enumerate(self.ids)}
        self.flush_s = flush_s
        self.end_after_s = scenario.duration_s if end_after_s is None else float(end_after_s)
        # the fastest plan speed: the vehicle's wheel limit, as in the simulator
        vehicle = scenario.make_vehicle()
        self.max_speed_mps = float(vehicle.limits.max_wheel_speed_mps)
        self.footprint_radius_m = footprint_of(vehicle, vehicle.initial_state(scenario.start_poses(),
                                                                              np.random.default_rng(0)))
        self._contacts = ContactTracker(self.footprint_radius_m) if self.ids.size > 1 else None
        self.planner_period_s = None
        if planner is not None:
            period = getattr(planner, "period_s", None) if planner_period_s is None else planner_period_s
            if isinstance(period, bool) or not isinstance(period, (int, float)) or not 0 < period <= 3600:
                raise ValueError(f"planner {type(planner).__name__}: period_s must be a time in (0, 3600] s, "
                                 f"got {period!r}")
            if not callable(getattr(planner, "update", None)):
                raise ValueError(f"planner {type(planner).__name__}: has no update(view) method")
            self.planner_period_s = float(period)
        self.planner = planner
        self.planner_error: str | None = None
        r = self.ids.size
        self._revision = [0] * r  # how many updates each rover's plan had (0: the mission's)
        self._current: list[_Revision | None] = [None] * r
        self._speed_only = [False] * r  # the newest update changed only the speed: the progress stands
        self._lock = threading.Lock()
        self._send_lock = threading.RLock()  # publishing and run.json: the loop's thread and replan's caller
        run_file = self.out_dir / "run.json"
        info = None
        if run_file.exists():
            try:
                info = json.loads(run_file.read_text())
            except (OSError, ValueError, RecursionError):  # not UTF-8, not JSON, nested beyond the parser
                info = None
        info = info if isinstance(info, dict) else {}
        t0 = info.get("t0")
        self.adopted = bool(info.get("mission") == scenario.name and not info.get("ended")
                            and isinstance(t0, (int, float)) and not isinstance(t0, bool) and math.isfinite(t0))
        if self.adopted:
            self.t0 = float(t0)
            token = info.get("token")
            self.token = token if isinstance(token, str) and 0 < len(token) <= 64 else secrets.token_hex(8)
            revisions = info.get("revisions")
            self._adopt_revisions(revisions if isinstance(revisions, dict) else {})
        else:
            for p in _segments(self.out_dir) + [self.out_dir / "run.mcap"]:
                p.unlink(missing_ok=True)
            self.t0 = clock() + lead_s
            self.token = secrets.token_hex(8)
            self._write_run_file(ended=False)
        seg = len(_segments(self.out_dir))
        self.writer = RunLogWriter(self.out_dir / f"base-{seg:03d}.mcap",
                                   metadata={**run_metadata(scenario), "live": "true", "segment": str(seg)})
        self._fox = FoxgloveRecorder(self.writer, self.ids)  # the rovers' estimates, for Foxglove's 3D panel
        self.modes = ["unknown"] * r
        self.last_state: list[RoverState | None] = [None] * r
        self.boots = [""] * r
        self.last_truth: Truth | None = None
        self._held = [None] * r
        self._progress = [0] * r  # the waypoint each rover had reached on its newest plan
        self._pose: list[tuple | None] = [None] * r  # its last estimated pose once it drove (any plan)
        self._held_own = [False] * r  # it was seen holding a plan of this run
        self._manual: list[str | None] = [None] * r  # the last plan not the base's it took after one of them
        self._pending = [False] * r  # a plan update made after that manual plan, sent until held
        self._heard: dict[str, np.ndarray] = {}  # waypoints of plans heard on the network, by plan_id
        self._resend_at = np.zeros(r)
        self._unheld = [(None, math.nan)] * r  # the plan being resent to each rover and since when
        self._states: list[deque] = [deque() for _ in range(r)]
        self._truth: deque = deque()
        self._commands: deque = deque()
        self._events: deque = deque()
        self._updates: deque = deque()
        self._errors: deque = deque()
        self._end_request: str | None = None
        self._cmd_seq = 0
        self._reasons_written = 0
        self._refusals_counted: Counter = Counter()
        self._refusals_at = self.clock()
        self.states_received = [0] * r  # during the run: each one is in the log
        self._recording = True
        self._orders: list[_Order] = []
        self._order_ids: dict[tuple, None] = {}  # the orders taken, oldest first (at most 1000 kept)
        self._hold = [False] * r  # a stop or e-stop addressed to it was seen since it last ran: no start from the base
        self._start_at = np.zeros(r)  # when a rover stopped for a lost link may next be told to start
        self._restarting = [False] * r
        self.max_loop_s = 0.0
        self.max_planner_s = 0.0
        f = bus.fleet
        bus.subscribe(key(f, "rover", "*", "state"), self._on_state, expect="state")
        bus.subscribe(key(f, "rover", "*", "heartbeat"), self._on_heartbeat, expect="heartbeat")
        bus.subscribe(key(f, "rover", "*", "plan"), self._on_plan, expect="plan")
        bus.subscribe(key(f, "world", "truth"), self._on_truth, expect="truth")
        bus.subscribe(key(f, "command"), self._on_command, expect="command")
        bus.subscribe(key(f, "rover", "*", "command"), self._on_command, expect="command")
        self._write_header()

    # --- the plan ----------------------------------------------------------------------------------

    def _write_run_file(self, *, ended: bool) -> None:
        revisions = {str(int(rid)): {"revision": self._revision[i], **self._current[i].as_json()}
                     for i, rid in enumerate(self.ids) if self._current[i] is not None}
        with self._send_lock:
            tmp = self.out_dir / "run.json.part"
            tmp.write_text(json.dumps({"mission": self.scenario.name, "t0": self.t0, "token": self.token,
                                       "ended": ended, "revisions": revisions}))
            tmp.replace(self.out_dir / "run.json")

    def _adopt_revisions(self, revisions: dict) -> None:
        """The plan updates of the run adopted (kept in run.json): a base restarted goes on with them."""
        for rid, d in revisions.items():
            i = self._index.get(int(rid)) if str(rid).isdigit() else None
            if i is None:
                continue
            try:
                self._current[i], self._revision[i] = _Revision.from_json(d), int(d["revision"])
            except (KeyError, TypeError, ValueError, OverflowError):
                log.warning("run.json: rover %s's plan update unreadable; it keeps the mission's plan", rid)

    def _own_prefix(self, rover: int) -> str:
        return f"{self.scenario.name}/{rover}/{self.token}"

    def plan_id(self, rover: int) -> str:
        """The name of rover ``rover``'s newest plan: ``mission/rover/<run token>`` for the mission's,
        ``…/k`` for its k-th update."""
        rev = self._revision[self._index[int(rover)]]
        return self._own_prefix(rover) + (f"/{rev}" if rev else "")

    def is_own(self, rover: int, plan_id: str | None) -> bool:
        """Whether ``plan_id`` is one the base made for rover ``rover`` (any revision of this run)."""
        prefix = self._own_prefix(rover)
        return plan_id is not None and (plan_id == prefix or plan_id.startswith(prefix + "/"))

    def plan_for(self, i: int) -> Plan:
        """Rover i's newest plan: from its start, or (a rover restarted mid-run) from the waypoint it
        had reached on it, at its last reported pose."""
        spec = self.scenario.rovers[i]
        with self._lock:
            progress, pose, cur = self._progress[i], self._pose[i], self._current[i]
        rid = int(spec.id)
        if cur is None:
            wp, speed, t_start = np.array(spec.waypoints, dtype=float), None, self.t0
            start, heading = np.array(spec.pose, dtype=float), spec.pose[2]
        else:
            wp, speed, t_start, start, heading = cur.waypoints, cur.speed, cur.start_time, cur.start.copy(), cur.start[2]
        first = 0
        if pose is not None:
            first = min(progress, len(wp) - 1)
            start = np.array([pose[0], pose[1], pose[2] if math.isfinite(pose[2]) else heading])
        own_speed = self.scenario.controller_of(i).speed_mps
        return Plan(rid, self.plan_id(rid), wp, float(own_speed if speed is None else speed),
                    t_start, start, first, self.scenario.onboard_for(i))

    def replan(self, update, now: float | None = None) -> str:
        """Give rover ``update.rover`` a new plan (:class:`roverbed.planning.PlanUpdate`): its waypoints
        from the first, at its speed (None: the controller's), from ``t0 + start_time_s`` (None: now,
        or the run's start if it is still to come), from the rover's last reported pose (or its
        mission start). The plan is a new revision with a name of its own, sent now and again until
        the rover's heartbeat shows it held; recorded on ``/planner/update``. Returns its plan_id.
        PlannerError if the update is not valid or the run was halted by a failed planner."""
        (u,) = check_updates([update], self.ids, self.max_speed_mps)
        if self.planner_error is not None:
            raise PlannerError(f"no plan updates after the planner failed ({self.planner_error})")
        now = self.clock() if now is None else now
        i = self._index[u.rover]
        t_start = self.t0 + u.start_time_s if u.start_time_s is not None else max(now, self.t0)
        spec = self.scenario.rovers[i]
        with self._lock:
            pose, st = self._pose[i], self.last_state[i]
            if pose is not None:
                start = np.array(pose, dtype=float)
            elif st is not None and np.isfinite(st.position).all():  # armed: its estimate at the start
                start = np.array([st.position[0], st.position[1], st.heading])
            elif self._current[i] is not None:
                start = self._current[i].start.copy()
            else:
                start = np.array(spec.pose, dtype=float)
            if not math.isfinite(start[2]):
                start[2] = spec.pose[2]
            self._revision[i] += 1
            rev = self._revision[i]
            self._speed_only[i] = u.waypoints is None
            if u.waypoints is None:  # a speed schedule: the plan, and the progress along it, kept
                cur = self._current[i]
                kept = cur.waypoints if cur is not None else np.array(spec.waypoints, dtype=float)
                self._current[i] = _Revision(kept, u.speed, t_start, start)
            else:
                self._current[i] = _Revision(u.waypoints, u.speed, t_start, start)
                self._progress[i] = 0
            self._pending[i] = True
            self._updates.append((now, u.rover, rev, np.zeros((0, 2)) if u.waypoints is None else u.waypoints,
                                  u.speed, t_start))
        self._write_run_file(ended=False)
        plan = self.plan_for(i)
        n = len(plan.waypoints)
        self._send(i, plan, now, f"plan {plan.plan_id} (update {rev}, {n} waypoint{'s' if n > 1 else ''}) sent to "
                                 f"rover {u.rover}")
        return plan.plan_id

    def _send(self, i: int, plan: Plan, now: float, event: str) -> None:
        with self._send_lock:
            self.bus.publish(key(self.bus.fleet, "rover", int(plan.rover), "plan"), plan)
            self._resend_at[i] = now + _RESEND_S
        self._event(event)

    def _write_header(self) -> None:
        self._fox.header(self.scenario.room, plan_waypoints(self.scenario), self.footprint_radius_m,
                         extent=scenario_extent(self.scenario))
        if self.adopted:
            self._event("base restarted: run adopted")
            return
        write_header(self.writer, self.scenario, self.ids, live=True, t0_epoch_s=self.t0, fleet=self.bus.fleet,
                     footprint_radius_m=self.footprint_radius_m)
        self.writer.flush()

    # --- messages (network thread) -----------------------------------------------------------

    def _rover_index(self, key_expr: str, rid: int) -> int:
        if rover_id_from_key(key_expr) != rid:
            raise MessageError(f"message of rover {rid} on another rover's key")
        i = self._index.get(rid)
        if i is None:
            raise MessageError(f"rover {rid} is not in mission {self.scenario.name}")
        return i

    def _on_state(self, key_expr: str, st: RoverState) -> None:
        i = self._rover_index(key_expr, st.rover)
        with self._lock:
            if self._recording:
                self.states_received[i] += 1  # what the log must hold: its last record comes after
            if st.mode == "running":
                self._hold[i] = False
            if st.mode != "stopped" or st.reason != LINK_LOST:
                self._restarting[i] = False
            # done only on the plan the rover should drive: a rover finished on a plan an update has
            # replaced, not yet holding the update, is not done (/rover/command's ``done``)
            self._states[i].append((st, st.mode == "finished" and self._on_newest(i, st.plan_id)))
            self.last_state[i] = st
            self.modes[i] = st.mode
            if st.mode not in ("idle", "armed") and np.isfinite(st.position).all():
                self._pose[i] = (float(st.position[0]), float(st.position[1]), st.heading)
                if st.plan_id == self.plan_id(st.rover):
                    self._progress[i] = max(self._progress[i], st.waypoint)

    def _on_newest(self, i: int, plan_id: str | None) -> bool:
        """Whether ``plan_id`` is the plan rover i should drive: the base's newest, or a manual plan
        no update followed (the lock held)."""
        return plan_id == self.plan_id(int(self.ids[i])) or (plan_id is not None and plan_id == self._manual[i]
                                                              and not self._pending[i])

    def _on_heartbeat(self, key_expr: str, hb: Heartbeat) -> None:
        if hb.sender != "rover":
            return
        i = self._rover_index(key_expr, hb.rover)
        with self._lock:
            if hb.boot != self.boots[i]:
                self._events.append((self.clock(), f"rover {hb.rover} {'rejoined' if self.boots[i] else 'joined'}"
                                                    f" (boot {hb.boot})"))
                self.boots[i] = hb.boot
            self._held[i] = hb.plan_id
            if hb.plan_id == self.plan_id(hb.rover):
                self._pending[i] = False
            if self.is_own(hb.rover, hb.plan_id):
                self._held_own[i] = True
            elif hb.plan_id is not None and self._held_own[i] and hb.plan_id != self._manual[i]:
                # a plan not of this run, taken after one of its plans: a person's (a rover that never
                # held one of this run's holds a plan of an earlier run, and is sent its plan)
                self._manual[i] = hb.plan_id
                self._pending[i] = False  # the newest word is the manual plan's: not sent over it
                self._events.append((self.clock(), f"rover {hb.rover} took a manual plan ({hb.plan_id}): the base "
                                                    "does not resend its own over it"))

    def _on_plan(self, key_expr: str, plan: Plan) -> None:
        self._rover_index(key_expr, plan.rover)
        with self._lock:
            if len(self._heard) >= 1000:
                self._heard.pop(next(iter(self._heard)))
            self._heard[plan.plan_id] = np.asarray(plan.waypoints, dtype=float)

    def _on_truth(self, key_expr: str, tr: Truth) -> None:
        with self._lock:
            self._truth.append(tr)
            self.last_truth = tr  # the newest, for the live page

    def _on_command(self, key_expr: str, cmd: Command) -> None:
        with self._lock:
            self._commands.append(cmd)
            if cmd.action in _STOPS:  # anyone's stop: the base does not start that rover again by itself,
                targets = self._targets(cmd.rover)  # and sends it on until each rover confirms it
                for i in targets:
                    self._hold[i] = True
                self._add_order(cmd.action, cmd.t, cmd.seq, targets)
            elif cmd.action in _RELEASES:
                self._cancel_stops(self._targets(cmd.rover), cmd.t)

    def _cancel_stops(self, targets: list[int], t: float) -> None:
        """A release or start at ``t`` undoes the stops sent before it: they are not sent again to
        ``targets`` (an unconfirmed e-stop resent after a release would stop the rover again; the lock held)."""
        drop = set(targets)
        for o in self._orders:
            if o.t <= t:
                o.left = [i for i in o.left if i not in drop]

    def _add_order(self, action: str, t: float, seq: int, targets: list[int]) -> None:
        """A stop or e-stop to repeat until confirmed, once per order (its copies, the base's own
        repeats heard back, are the same order: same action, time and sequence number; the lock held)."""
        ident = (action, t, seq)
        if not targets or ident in self._order_ids:
            return
        self._order_ids[ident] = None
        while len(self._order_ids) > 1000:
            self._order_ids.pop(next(iter(self._order_ids)))
        self._orders.append(_Order(action, t, seq, list(targets), self.clock() + REPEAT_S))

    def _targets(self, rover: int | None) -> list[int]:
        """The indices of the rovers a command to ``rover`` (None: all) reaches."""
        if rover is None:
            return list(range(self.ids.size))
        i = self._index.get(int(rover))
        return [] if i is None else [i]

    def _event(self, text: str) -> None:
        with self._lock:
            self._events.append((self.clock(), text))

    # --- what the planner sees -------------------------------------------------------------------

    def _waypoints(self, i: int) -> np.ndarray:
        cur = self._current[i]
        return np.array(self.scenario.rovers[i].waypoints, dtype=float) if cur is None else cur.waypoints

    def view(self, now: float | None = None) -> FleetView:
        """The fleet as the base last heard it (:class:`roverbed.planning.FleetView`) at ``now``.

        Position, velocity and heading are each rover's newest estimate (a rover not heard yet, or
        without an estimate: the start pose of its plan, ``time`` NaN). ``waypoints``,
        ``n_waypoints`` and ``target`` are of the plan the rover drives: the base's newest, or a
        manual plan it took; a rover sent a plan update it has not yet reported holding shows the
        update, ``target`` 0 and mode "armed" (it is on its way to it), as a simulated rover is at once
        — unless the update changed only the speed (waypoints None): then its progress as reported."""
        now = self.clock() if now is None else now
        r = self.ids.size
        time_ = np.full(r, np.nan)
        pos, vel, heading = np.full((r, 2), np.nan), np.full((r, 2), np.nan), np.full(r, np.nan)
        mode, target, count, waypoints = [], np.zeros(r, dtype=np.int64), np.zeros(r, dtype=np.int64), []
        with self._lock:
            for i, rid in enumerate(self.ids):
                st, wp = self.last_state[i], self._waypoints(i)
                cur = self._current[i]
                start = cur.start if cur is not None else np.array(self.scenario.rovers[i].pose)
                if self._pose[i] is not None:
                    pos[i], heading[i] = self._pose[i][:2], self._pose[i][2]
                else:
                    pos[i], heading[i] = start[:2], start[2]
                m, tgt = "unknown", 0
                if st is not None:
                    time_[i] = st.t - self.t0
                    if np.isfinite(st.position).all():
                        pos[i], vel[i], heading[i] = st.position, st.velocity, st.heading
                    m, tgt = st.mode, st.waypoint
                    newest = self.plan_id(int(rid))
                    if st.plan_id == newest:
                        pass
                    elif self._on_newest(i, st.plan_id):
                        wp = self._heard.get(st.plan_id, wp)  # a manual plan
                    elif st.plan_id is not None and not self._speed_only[i]:  # an update on its way
                        m, tgt = "armed", 0
                    else:
                        tgt = 0
                if not np.isfinite(vel[i]).all():
                    vel[i] = 0.0
                mode.append(m)
                target[i], count[i] = tgt, len(wp)
                waypoints.append(wp.copy())
            revision = np.array(self._revision, dtype=np.int64)
        return FleetView(float(now - self.t0), self.ids.copy(), time_, pos, vel, heading, tuple(mode), target, count,
                         revision, tuple(waypoints))

    def _start_view(self) -> FleetView:
        """The view ``planner.start`` gets: t 0, every rover at its mission start pose."""
        v = self.view(self.t0)
        start = self.scenario.start_poses()
        return replace(v, position=start[:, :2].copy(), velocity=np.zeros((self.ids.size, 2)),
                       heading=start[:, 2].copy())

    def _call_planner(self, method: str, view: FleetView) -> None:
        """Ask the planner (``start`` or ``update``) and send its updates; a planner that raises or
        answers garbage halts the run (:meth:`halt`)."""
        name = f"{type(self.planner).__name__}.{method}"
        t_call = time.monotonic()
        try:
            answer = getattr(self.planner, method)(view)
        except Exception as e:  # noqa: BLE001 — whatever the experimenter's code raises is reported, not fatal
            self.halt(f"planner {name} at t = {view.t:.2f} s raised {type(e).__name__}: {e}")
            return
        finally:
            self.max_planner_s = max(self.max_planner_s, time.monotonic() - t_call)
        try:
            updates = check_updates(answer, self.ids, self.max_speed_mps)
        except PlannerError as e:
            self.halt(f"planner {name} at t = {view.t:.2f} s answered what is not plan updates: {e}")
            return
        for u in updates:
            self.replan(u)

    def halt(self, error: str) -> None:
        """A planner failed: record ``error`` (``/planner/error``), tell every rover to stop, and stop
        dispatching and planning; the run goes on being recorded until its end."""
        log.error("%s; every rover is told to stop", error)
        with self._lock:
            if self.planner_error is None:
                self.planner_error = error
            self._errors.append((self.clock(), error))
            self._events.append((self.clock(), f"{error}: every rover told to stop"))
        self.command("stop")

    # --- acting ----------------------------------------------------------------------------------

    def command(self, action: str, rover: int | None = None) -> None:
        """Send a command to one rover, or to all (``rover`` None) — e.g. the emergency stop. A stop or
        an e-stop is sent again to each rover until its state confirms it (module doc)."""
        with self._send_lock:
            self._cmd_seq += 1
            now = self.clock()
            cmd = Command(action, now, rover, self._cmd_seq)
            k = key(self.bus.fleet, "command") if rover is None else key(self.bus.fleet, "rover", rover, "command")
            self.bus.publish(k, cmd)
            if action in _STOPS:
                targets = self._targets(rover)
                with self._lock:
                    for i in targets:
                        self._hold[i] = True
                    self._add_order(action, now, self._cmd_seq, targets)
            elif action in _RELEASES:
                with self._lock:
                    self._cancel_stops(self._targets(rover), now)

    def repeat_stops(self, now: float) -> int:
        """Send every stop and e-stop not yet confirmed again to the rovers that have not confirmed it
        (each at most every :data:`REPEAT_S`); record each confirmation. Returns how many orders are
        still unconfirmed."""
        due = []
        with self._lock:
            for o in self._orders:
                for i in [i for i in o.left if stop_confirmed(o.action, self.last_state[i])]:
                    o.left.remove(i)
                    self._events.append((now, f"rover {int(self.ids[i])} confirmed {o.action} {now - o.t:.3f} s after "
                                              "it was sent"))
                if o.left and now >= o.next_at:
                    due.append((o, list(o.left)))
                    o.next_at = now + REPEAT_S
            self._orders = [o for o in self._orders if o.left]
            pending = len(self._orders)
        with self._send_lock:
            for o, left in due:
                for i in left:
                    rid = int(self.ids[i])
                    self.bus.publish(key(self.bus.fleet, "rover", rid, "command"), Command(o.action, o.t, rid, o.seq))
        return pending

    def restart_after_link_loss(self, now: float) -> None:
        """Tell every rover whose state shows it stopped for a lost link to start, 0.5 s after it is heard
        again and every 0.5 s until it runs — unless a stop or e-stop addressed to it came since it
        last ran, or a planner failed."""
        if self.planner_error is not None or self._end_request is not None:
            return
        todo = []
        with self._lock:
            for i, st in enumerate(self.last_state):
                if (st is None or st.mode != "stopped" or st.reason != LINK_LOST or self._hold[i]
                        or now < self._start_at[i]):
                    continue
                self._start_at[i] = now + _RESEND_S
                if not self._restarting[i]:  # heard again: told to start a resend period later, once the
                    self._restarting[i] = True  # base's heartbeats reach it again (else it stops at once)
                    self._events.append((now, f"rover {int(self.ids[i])} stopped for a lost link and is heard again: "
                                              "told to start"))
                    continue
                todo.append(int(self.ids[i]))
        with self._send_lock:
            for rid in todo:
                self._cmd_seq += 1
                self.bus.publish(key(self.bus.fleet, "rover", rid, "command"), Command("start", now, rid, self._cmd_seq))

    def dispatch(self, now: float) -> None:
        """Send its newest plan to every rover whose heartbeat shows an older one or none (at most
        every 0.5 s) — not over a manual plan it took since, and nothing once a planner failed."""
        if self.planner_error is not None:
            return
        for i, rid in enumerate(self.ids):
            with self._lock:
                boot, on_newest = self.boots[i], self._on_newest(i, self._held[i])
            if not boot or on_newest:
                self._unheld[i] = (None, math.nan)
            if not boot or on_newest or now < self._resend_at[i]:
                continue  # held (the base's newest, or a manual plan: the base does not fight it)
            plan = self.plan_for(i)
            self._send(i, plan, now, f"plan {plan.plan_id} sent to rover {rid} from waypoint {plan.first_waypoint}")
            pid, since = self._unheld[i]
            if pid != plan.plan_id:
                self._unheld[i] = (plan.plan_id, now)
            elif now - since >= PLAN_NOT_TAKEN_S:
                self._unheld[i] = (pid, math.inf)  # said once
                text = (f"rover {rid} {_NOT_TAKEN} {pid} in {now - since:.0f} s of resends "
                        "(its program refuses it? see its log)")
                log.warning(text)
                self._event(text)

    def record(self) -> None:
        """Write what arrived since the last call."""
        w, t0, r = self.writer, self.t0, self.ids.size
        with self._lock:
            batches = []
            while any(self._states):
                batches.append([q.popleft() if q else (None, False) for q in self._states])
            truths, self._truth = list(self._truth), deque()
            cmds, self._commands = list(self._commands), deque()
            events, self._events = list(self._events), deque()
            updates, self._updates = list(self._updates), deque()
            errors, self._errors = list(self._errors), deque()
        for pairs in batches:
            b = [s for s, _ in pairs]
            v = np.full((r, len(_STATE_COLUMNS)), np.nan)  # one row per rover, filled in one pass
            for i, s in enumerate(b):
                if s is not None:
                    v[i] = (s.t - t0, s.position[0], s.position[1], s.velocity[0], s.velocity[1], s.heading, s.v,
                            s.dv, s.heading_desired, s.cross_track, s.waypoint, s.fix_age,
                            math.nan if s.estop_t is None else s.estop_t - t0, s.battery_v,
                            _flag(s.motors_enabled), _flag(s.stalled), _flag(s.bumped))
            c = dict(zip(_STATE_COLUMNS, np.ascontiguousarray(v.T)))
            tt = c["time"]
            t_msg = float(np.nanmax(tt))
            w.write("/rover/estimate", t_msg, rover=self.ids, time=tt, x=c["x"], y=c["y"], vx=c["vx"], vy=c["vy"],
                    heading=c["heading"])
            self._fox.poses(t_msg, c["x"], c["y"], c["heading"])
            driving = [s is not None and s.mode in ("running", "finished") for s in b]
            w.write("/rover/command", t_msg, rover=self.ids, time=np.where(driving, tt, np.nan),
                    v=c["v"], dv=c["dv"], heading_desired=c["heading_desired"], cross_track=c["cross_track"],
                    target=c["target"], done=np.array([np.nan if s is None else float(d) for s, d in pairs]))
            w.write("/fleet/state", t_msg, rover=self.ids, time=tt,
                    mode=[None if s is None else s.mode for s in b],
                    health=[None if s is None else s.health for s in b], fix_age=c["fix_age"],
                    reason=[None if s is None else s.reason for s in b], estop_t=c["estop_t"],
                    battery_v=c["battery_v"], motors_enabled=c["motors_enabled"], stalled=c["stalled"],
                    bumped=c["bumped"], robot_fault=[None if s is None else s.robot_fault for s in b])
        for tr in truths:
            tt = np.full(r, np.nan)
            x, y, h, z = np.full(r, np.nan), np.full(r, np.nan), np.full(r, np.nan), np.full(r, np.nan)
            for j, rid in enumerate(tr.rovers):
                i = self._index.get(int(rid))
                if i is not None:
                    tt[i], x[i], y[i], h[i] = tr.t - t0, *tr.pose[j]
                    if tr.z is not None:
                        z[i] = tr.z[j]
            w.write("/rover/truth", tr.t - t0, rover=self.ids, time=tt, x=x, y=y, heading=h,
                    **({} if tr.z is None else {"z": z}))
            if self._contacts is not None:
                self._record_contacts(w, tr.t - t0, np.stack([x, y], axis=1))
        for c in cmds:
            w.write("/fleet/command", c.t - t0, action=c.action, target=-1 if c.rover is None else c.rover, seq=c.seq)
        for tm, rid, rev, wp, speed, t_start in updates:
            w.write(PLANNER_UPDATE, tm - t0, rover=rid, revision=rev, waypoints=wp,
                    speed=math.nan if speed is None else speed, start_time=t_start - t0)
            if len(wp):
                self._fox.plan(tm - t0, rid, wp)
        for tm, text in errors:
            w.write(PLANNER_ERROR, tm - t0, error=text)
        for tm, text in events:
            w.write("/fleet/event", tm - t0, event=text)
        self._record_refusals(w, t0)

    def _record_contacts(self, w, t: float, xy) -> None:
        """``/rover/contact`` events at ``t``: the pairs whose footprints began or ceased to overlap
        at these true positions (a rover the world did not report is left out)."""
        rec = contact_records(self._contacts.update(xy), self.ids)
        if rec is not None:
            w.write(CONTACT, t, **rec)

    def neighbour_states(self, now: float) -> NeighbourStates:
        """Every rover's latest state the base heard with a position (module doc), at ``now``."""
        with self._lock:
            heard = [(i, st) for i, st in enumerate(self.last_state)
                     if st is not None and np.isfinite(st.position).all() and np.isfinite(st.velocity).all()]
        idx = np.array([i for i, _ in heard], dtype=np.int64)
        return NeighbourStates(now, self.ids[idx], np.array([st.t for _, st in heard]),
                               np.array([st.position for _, st in heard]).reshape(-1, 2),
                               np.array([st.velocity for _, st in heard]).reshape(-1, 2),
                               self.footprint_radius_m[idx], self.max_speed_mps,
                               np.array([st.mode == "finished" for _, st in heard], dtype=bool))

    def _record_refusals(self, w, t0: float) -> None:
        """The messages the base's bus refused, on ``/fleet/event``: the first
        :data:`_REFUSALS_IN_FULL` with their reasons, then the counts by reason at most once a
        second — a flood of refused messages is not copied into the log."""
        now = self.clock()
        reasons = self.bus.reasons[self._reasons_written:_REFUSALS_IN_FULL]
        for reason in reasons:
            w.write("/fleet/event", now - t0, event=f"refused: {reason}")
        self._reasons_written += len(reasons)
        if now - self._refusals_at < 1.0:
            return
        counts = Counter(getattr(self.bus, "refused", {}))
        fresh = counts - self._refusals_counted
        if fresh:
            what = ", ".join(f"{n} {c}" for c, n in fresh.most_common())
            w.write("/fleet/event", now - t0, event=f"refused {sum(fresh.values())} messages in the last "
                    f"{now - self._refusals_at:.1f} s ({what})")
        self._refusals_counted, self._refusals_at = counts, now

    def finished(self) -> bool:
        """Every rover finished, on the newest plan the base gave it (or a manual one it took since)."""
        with self._lock:
            for i, rid in enumerate(self.ids):
                st = self.last_state[i]
                if self.modes[i] not in TERMINAL_MODES or st is None:
                    return False
                if not self._on_newest(i, st.plan_id):
                    return False
            return True

    def end(self, why: str = "ended") -> None:
        """Ask :meth:`run` (in another thread) to end the run now, as at its time up: every rover told
        to stop, the log merged; ``why`` is what run returns."""
        self._end_request = why

    def run(self, stop: threading.Event) -> str:
        """Dispatch, plan, monitor and record until every rover is finished, the run's time is up or :meth:`end` is called (then every rover is told to stop), or ``stop`` is
        set. With a planner: ``planner.start(view)`` first (when it has one, and the run is not one
        adopted), then ``planner.update(view)`` every period from t = one period on.
        Returns why it ended; :attr:`planner_error` says whether a planner failed."""
        next_hb = next_flush = 0.0
        seq = 0
        why = "stopped"
        planner = self.planner
        period = self.planner_period_s
        next_plan = self.t0 + (period if planner is not None else 0.0)
        try:
            if planner is not None and not self.adopted and callable(getattr(planner, "start", None)):
                self._call_planner("start", self._start_view())
            while True:
                now = self.clock()
                if now >= next_hb:
                    seq += 1
                    self.bus.publish(key(self.bus.fleet, "base", "heartbeat"), Heartbeat("base", now, seq=seq))
                    next_hb = now + _HEARTBEAT_S
                if planner is not None and self.planner_error is None and now >= next_plan:
                    self._call_planner("update", self.view(now))
                    k = math.floor((self.clock() - self.t0) / period) + 1
                    next_plan = self.t0 + max(k, 1) * period  # a late call does not catch up
                self.dispatch(now)
                if self.scenario.avoidance_on:
                    self.bus.publish(key(self.bus.fleet, "neighbours"), self.neighbour_states(now))
                self.repeat_stops(now)
                self.restart_after_link_loss(now)
                self.record()
                if now >= next_flush:
                    self.writer.flush()
                    next_flush = now + self.flush_s
                if stop.is_set():
                    why = "interrupted"
                    break
                if now > self.t0 and self.finished():
                    why = "all rovers done"
                    break
                if self._end_request is not None or now > self.t0 + self.end_after_s:
                    why = self._end_request or "time up"
                    self.command("stop")
                    break
                spent = self.clock() - now
                self.max_loop_s = max(self.max_loop_s, spent)
                stop.wait(max(0.0, _LOOP_S - spent))
            settle = time.monotonic() + (SETTLE_S if why != "interrupted" else 0.0)
            while self.repeat_stops(self.clock()) and time.monotonic() < settle:  # the last stops confirmed
                self.record()
                time.sleep(_LOOP_S)
            time.sleep(0.1)  # the last states on their way
            with self._lock:
                self._recording = False
            self.record()
            self._fox.close(self.clock() - self.t0)
        finally:
            self.writer.close()
        self._write_run_file(ended=why != "interrupted")
        if why != "interrupted":
            merge_segments(self.out_dir)
        return why
