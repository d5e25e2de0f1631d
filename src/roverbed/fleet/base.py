"""The base station: dispatches a mission's plans, monitors the rovers, records the run (thesis 3.1.2).

A mission is a lockstep scenario file (:mod:`roverbed.sim.scenario`): its rovers, their start
poses and waypoints, the controller and estimator settings. The base picks the run's start time
``t0`` (now + ``lead_s``), sends every rover its plan (waypoints, speed, start time ``t0``, the
onboard settings) and resends it to any rover whose heartbeat shows another plan or none — a
rover that starts late, or that was killed and restarted (then from the waypoint it had reached,
at its last reported pose).

Records, in the run-log format of the simulator (:mod:`roverbed.runlog`, topics and fields as
declared in :mod:`roverbed.runlog.schema`; times are s since ``t0``): ``/run`` and ``/rover/plan``
as the simulator writes them (:func:`roverbed.sim.recording.write_header`), ``/rover/estimate``,
``/rover/command`` and ``/rover/truth`` (from a simulated world) with the simulator's fields, so
the metrics of :mod:`roverbed.analysis.metrics` read a live run as they read a simulated one; and,
live only, ``/fleet/state`` (mode, fix age, estimator health, why stopped), ``/fleet/command``
(commands seen on the network) and ``/fleet/event`` (rovers joining, plans sent, rejected
messages).

The log is written in segments, ``DIR/base-NNN.mcap``, flushed every ``flush_s``; ``DIR/run.json``
holds the run's start time. A base restarted on the same DIR adopts the run (same ``t0``, same
plan names: the rovers keep driving and nothing is resent) and writes the next segment; a killed
base loses at most its last ``flush_s``. At the end the segments are merged into ``DIR/run.mcap``.
"""

from __future__ import annotations

import json
import logging
import math
import threading
import time
from collections import deque
from pathlib import Path

import numpy as np

from .._validate import InputError
from ..runlog import RunLog, RunLogWriter, read_log
from ..sim.recording import run_metadata, write_header
from .messages import Command, Heartbeat, MessageError, Plan, RoverState, Truth, key, rover_id_from_key

__all__ = ["BaseStation", "read_fleet_log", "merge_segments", "TERMINAL_MODES"]

log = logging.getLogger(__name__)

TERMINAL_MODES = ("finished", "estopped")
_LOOP_S = 0.05
_HEARTBEAT_S = 0.2
_RESEND_S = 0.5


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
        for lg in logs:
            order = sorted(((m["t"], topic, i) for topic, msgs in lg.messages.items() for i, m in enumerate(msgs)),
                           key=lambda x: (x[0], x[1] != "/run"))
            for _, topic, i in order:
                m = dict(lg.messages[topic][i])
                w.write(topic, m.pop("t"), **m)
    tmp.replace(out_dir / "run.mcap")
    return out_dir / "run.mcap"


class BaseStation:
    """The base of ``scenario`` on ``bus``, recording into ``out_dir``.

    ``lead_s``: time between dispatch and the start; ``end_after_s``: the run ends at ``t0 +
    end_after_s`` at the latest (default: the scenario's duration), earlier when every rover is
    finished or emergency-stopped."""

    def __init__(self, bus, scenario, out_dir: str | Path, *, lead_s: float = 2.0, end_after_s: float | None = None,
                 flush_s: float = 0.5, clock=time.time):
        self.bus, self.scenario, self.clock = bus, scenario, clock
        self.out_dir = Path(out_dir)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.ids = np.array([r.id for r in scenario.rovers], dtype=np.int64)
        self._index = {int(r): i for i, r in enumerate(self.ids)}
        self.flush_s = flush_s
        self.end_after_s = scenario.duration_s if end_after_s is None else float(end_after_s)
        run_file = self.out_dir / "run.json"
        info = None
        if run_file.exists():
            try:
                info = json.loads(run_file.read_text())
            except (OSError, json.JSONDecodeError):
                info = None
        self.adopted = bool(info and info.get("mission") == scenario.name and not info.get("ended")
                            and isinstance(info.get("t0"), (int, float)))
        if self.adopted:
            self.t0 = float(info["t0"])
        else:
            for p in _segments(self.out_dir) + [self.out_dir / "run.mcap"]:
                p.unlink(missing_ok=True)
            self.t0 = clock() + lead_s
            self._write_run_file(ended=False)
        seg = len(_segments(self.out_dir))
        self.writer = RunLogWriter(self.out_dir / f"base-{seg:03d}.mcap",
                                   metadata={**run_metadata(scenario), "live": "true", "segment": str(seg)})
        r = self.ids.size
        self.modes = ["unknown"] * r
        self.last_state: list[RoverState | None] = [None] * r
        self.boots = [""] * r
        self._held = [None] * r
        self._progress = [0] * r  # the waypoint each rover had reached on its plan
        self._pose: list[tuple | None] = [None] * r  # its last estimated pose on its plan, once it started
        self._resend_at = np.zeros(r)
        self._states: list[deque] = [deque() for _ in range(r)]
        self._truth: deque = deque()
        self._commands: deque = deque()
        self._events: deque = deque()
        self._lock = threading.Lock()
        self._cmd_seq = 0
        self.max_loop_s = 0.0
        f = bus.fleet
        bus.subscribe(key(f, "rover", "*", "state"), self._on_state, expect="state")
        bus.subscribe(key(f, "rover", "*", "heartbeat"), self._on_heartbeat, expect="heartbeat")
        bus.subscribe(key(f, "world", "truth"), self._on_truth, expect="truth")
        bus.subscribe(key(f, "command"), self._on_command, expect="command")
        bus.subscribe(key(f, "rover", "*", "command"), self._on_command, expect="command")
        self._write_header()

    # --- the plan ----------------------------------------------------------------------------------

    def _write_run_file(self, *, ended: bool) -> None:
        tmp = self.out_dir / "run.json.part"
        tmp.write_text(json.dumps({"mission": self.scenario.name, "t0": self.t0, "ended": ended}))
        tmp.replace(self.out_dir / "run.json")

    def plan_id(self, rover: int) -> str:
        return f"{self.scenario.name}/{rover}/{int(round(self.t0 * 1000))}"

    def plan_for(self, i: int) -> Plan:
        """Rover i's plan: from its start, or (a rover restarted mid-run) from the waypoint it had
        reached, at its last reported pose."""
        spec = self.scenario.rovers[i]
        first, start = 0, np.array(spec.pose, dtype=float)
        with self._lock:
            progress, pose = self._progress[i], self._pose[i]
        if pose is not None:
            first = min(progress, len(spec.waypoints) - 1)
            start = np.array([pose[0], pose[1], pose[2] if math.isfinite(pose[2]) else spec.pose[2]])
        return Plan(int(spec.id), self.plan_id(int(spec.id)), np.array(spec.waypoints, dtype=float),
                    float(self.scenario.controller_of(i).speed_mps), self.t0, start, first,
                    self.scenario.onboard_for(i))

    def _write_header(self) -> None:
        if self.adopted:
            self._event("base restarted: run adopted")
            return
        write_header(self.writer, self.scenario, self.ids, live=True, t0_epoch_s=self.t0, fleet=self.bus.fleet)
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
            self._states[i].append(st)
            self.last_state[i] = st
            self.modes[i] = st.mode
            if st.plan_id == self.plan_id(st.rover) and st.mode != "armed" and np.isfinite(st.position).all():
                self._progress[i] = max(self._progress[i], st.waypoint)
                self._pose[i] = (float(st.position[0]), float(st.position[1]), st.heading)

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

    def _on_truth(self, key_expr: str, tr: Truth) -> None:
        with self._lock:
            self._truth.append(tr)

    def _on_command(self, key_expr: str, cmd: Command) -> None:
        with self._lock:
            self._commands.append(cmd)

    def _event(self, text: str) -> None:
        with self._lock:
            self._events.append((self.clock(), text))

    # --- acting ----------------------------------------------------------------------------------

    def command(self, action: str, rover: int | None = None) -> None:
        """Send a command to one rover, or to all (``rover`` None) — e.g. the emergency stop."""
        self._cmd_seq += 1
        cmd = Command(action, self.clock(), rover, self._cmd_seq)
        k = key(self.bus.fleet, "command") if rover is None else key(self.bus.fleet, "rover", rover, "command")
        self.bus.publish(k, cmd)

    def dispatch(self, now: float) -> None:
        """Send its plan to every rover whose heartbeat shows another plan or none (at most every 0.5 s)."""
        for i, rid in enumerate(self.ids):
            with self._lock:
                held, boot = self._held[i], self.boots[i]
            if not boot or held == self.plan_id(int(rid)) or now < self._resend_at[i]:
                continue
            plan = self.plan_for(i)
            self.bus.publish(key(self.bus.fleet, "rover", int(rid), "plan"), plan)
            self._resend_at[i] = now + _RESEND_S
            self._event(f"plan {plan.plan_id} sent to rover {rid} from waypoint {plan.first_waypoint}")

    def record(self) -> None:
        """Write what arrived since the last call."""
        w, t0, r = self.writer, self.t0, self.ids.size
        with self._lock:
            batches = []
            while any(self._states):
                batches.append([q.popleft() if q else None for q in self._states])
            truths, self._truth = list(self._truth), deque()
            cmds, self._commands = list(self._commands), deque()
            events, self._events = list(self._events), deque()
        for b in batches:
            def col(f, default=np.nan):
                return np.array([default if s is None else f(s) for s in b], dtype=float)
            tt = col(lambda s: s.t - t0)
            t_msg = float(np.nanmax(tt))
            w.write("/rover/estimate", t_msg, rover=self.ids, time=tt, x=col(lambda s: s.position[0]),
                    y=col(lambda s: s.position[1]), vx=col(lambda s: s.velocity[0]), vy=col(lambda s: s.velocity[1]),
                    heading=col(lambda s: s.heading))
            driving = [s is not None and s.mode in ("running", "finished") for s in b]
            w.write("/rover/command", t_msg, rover=self.ids, time=np.where(driving, tt, np.nan),
                    v=col(lambda s: s.v), dv=col(lambda s: s.dv), heading_desired=col(lambda s: s.heading_desired),
                    cross_track=col(lambda s: s.cross_track), target=col(lambda s: s.waypoint),
                    done=col(lambda s: float(s.mode == "finished")))
            w.write("/fleet/state", t_msg, rover=self.ids, time=tt,
                    mode=[None if s is None else s.mode for s in b],
                    health=[None if s is None else s.health for s in b], fix_age=col(lambda s: s.fix_age),
                    reason=[None if s is None else s.reason for s in b],
                    estop_t=col(lambda s: np.nan if s.estop_t is None else s.estop_t - t0),
                    battery_v=col(lambda s: s.battery_v), motors_enabled=col(lambda s: _flag(s.motors_enabled)),
                    stalled=col(lambda s: _flag(s.stalled)), bumped=col(lambda s: _flag(s.bumped)),
                    robot_fault=[None if s is None else s.robot_fault for s in b])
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
        for c in cmds:
            w.write("/fleet/command", c.t - t0, action=c.action, target=-1 if c.rover is None else c.rover, seq=c.seq)
        rejected = self.bus.reasons[:]
        for tm, text in events:
            w.write("/fleet/event", tm - t0, event=text)
        if rejected:
            del self.bus.reasons[:len(rejected)]
            for reason in rejected:
                w.write("/fleet/event", self.clock() - t0, event=f"rejected: {reason}")

    def finished(self) -> bool:
        with self._lock:
            return all(m in TERMINAL_MODES for m in self.modes)

    def run(self, stop: threading.Event) -> str:
        """Dispatch, monitor and record until every rover is finished or emergency-stopped, the run's
        time is up (then every rover is told to stop), or ``stop`` is set. Returns why it ended."""
        next_hb = next_flush = 0.0
        seq = 0
        why = "stopped"
        try:
            while True:
                now = self.clock()
                if now >= next_hb:
                    seq += 1
                    self.bus.publish(key(self.bus.fleet, "base", "heartbeat"), Heartbeat("base", now, seq=seq))
                    next_hb = now + _HEARTBEAT_S
                self.dispatch(now)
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
                if now > self.t0 + self.end_after_s:
                    why = "time up"
                    self.command("stop")
                    break
                spent = self.clock() - now
                self.max_loop_s = max(self.max_loop_s, spent)
                stop.wait(max(0.0, _LOOP_S - spent))
            time.sleep(0.1)  # the last states on their way
            self.record()
        finally:
            self.writer.close()
        self._write_run_file(ended=why != "interrupted")
        if why != "interrupted":
            merge_segments(self.out_dir)
        return why
