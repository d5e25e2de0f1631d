"""The rover program: one rover's own estimation and control, told its plan by the base (thesis 3.1.2).

Each loop step reads the fixes the positioning system delivered, runs the onboard software
(:mod:`roverbed.onboard`, the same code the lockstep simulator runs, here a batch of one), applies
the safety rules (:mod:`roverbed.fleet.safety`), sends the wheel command to the robot and
publishes the rover's state. The loop runs at the mission's control period (the sensor period in
time-stamped mode, the thesis loop's 0.2 s in thesis mode) on the wall clock.

Messages handled as they arrive, on the network's thread: a plan (built into the onboard
software at once; a plan already held is ignored, so the base may repeat it), commands (start,
stop, emergency stop — the wheels are stopped in the handler itself, not at the next loop step)
and the base's heartbeat. The rover's heartbeat says which plan it holds and its boot name, so a
rover restarted is told its plan again (with the waypoint to resume from).
"""

from __future__ import annotations

import logging
import math
import threading
import time
import uuid
from dataclasses import dataclass, replace

import numpy as np

from .._validate import InputError
from ..units import DEG
from .messages import Command, Heartbeat, MessageError, Plan, RoverState, key
from .safety import SafetyConfig, may_resume, safety_check

__all__ = ["RoverAgent", "LoopStats", "onboard_from_plan", "warm_up"]

log = logging.getLogger(__name__)

IDLE_PERIOD_S = 0.05
HEARTBEAT_PERIOD_S = 0.2


@dataclass
class LoopStats:
    """Loop timing: steps run, deadlines missed (a step that ended after the next one was due),
    the longest step (s)."""

    steps: int = 0
    late: int = 0
    max_step_s: float = 0.0

    def as_dict(self) -> dict:
        return {"steps": self.steps, "late": self.late, "max_step_s": self.max_step_s}


def onboard_from_plan(plan: Plan):
    """The onboard configuration, control plan and start pose a Plan message describes, validated as
    a one-rover scenario (the mission's own tables). Returns (OnboardConfig, control.Plan, start (1, 3),
    loop period s). MessageError if the tables are invalid."""
    from ..control import Plan as ControlPlan
    from ..sim.scenario import scenario_from_dict

    wp = np.asarray(plan.waypoints)[plan.first_waypoint:]
    data = {k: v for k, v in plan.onboard.items()}
    ctrl = dict(data.get("controller", {}))
    ctrl["speed_mps"] = plan.speed if plan.speed > 0 else ctrl.get("speed_mps", 0.25)
    data["controller"] = ctrl
    data["rover"] = [{"id": plan.rover, "start": [float(plan.start[0]), float(plan.start[1]),
                                                   float(plan.start[2]) / DEG],
                      "waypoints": wp.tolist()}]
    try:
        sc = scenario_from_dict(data, "plan")
    except InputError as e:
        raise MessageError(f"plan settings: {e}") from None
    return sc.onboard_config(), ControlPlan.from_lists([wp]), sc.start_poses(), sc.loop_period_s


def warm_up() -> None:
    """Compile the onboard software's kernels now (a first loop step must not take seconds)."""
    from ..onboard import OnboardConfig, onboard_new, onboard_receive, onboard_tick
    from ..control import Plan as ControlPlan

    for mode in ("timestamped", "thesis"):
        cfg = OnboardConfig(mode=mode)
        plan = ControlPlan.from_lists([[[1.0, 0.0]]])
        ob = onboard_new(cfg, plan, np.zeros((1, 3)))
        for t in (0.05, 0.1, 0.3, 0.5):
            ob = onboard_receive(cfg, ob, np.array([t]), np.array([[0.01 * t, 0.0, 0.4]]),
                                 np.eye(3)[None] * 1e-6, np.array([True]))
            ob, _ = onboard_tick(cfg, plan, ob, t + 0.01)


class RoverAgent:
    """Rover ``rover`` on ``bus``, driving ``robot`` from the fixes of ``positioning``.

    Call :meth:`run` (blocks until ``stop`` is set or ``duration_s`` passed), or :meth:`step` from
    your own loop. ``clock`` is the wall clock (epoch s)."""

    def __init__(self, bus, rover: int, robot, positioning, safety: SafetyConfig = SafetyConfig(), *,
                 clock=time.time):
        self.bus = bus
        self.rover = int(rover)
        self.robot = robot
        self.positioning = positioning
        self.safety = safety
        self.clock = clock
        self.boot = uuid.uuid4().hex[:12]
        self.stats = LoopStats()
        self._lock = threading.Lock()
        self._t_origin = math.floor(clock())
        self._plan: Plan | None = None
        self._cfg = self._cplan = self._ob = None
        self._period = IDLE_PERIOD_S
        self._mode = "idle"
        self._reason: str | None = None
        self._started_at: float | None = None
        self._estop_t: float | None = None
        self._last_fix_t = -math.inf
        self._last_base_t = -math.inf
        self._last_out = None
        self._hb_seq = 0
        self._next_hb = 0.0
        f = bus.fleet
        self._k_state = key(f, "rover", self.rover, "state")
        self._k_hb = key(f, "rover", self.rover, "heartbeat")
        bus.subscribe(key(f, "rover", self.rover, "plan"), self._on_plan, expect="plan")
        bus.subscribe(key(f, "rover", self.rover, "command"), self._on_command, expect="command")
        bus.subscribe(key(f, "command"), self._on_command, expect="command")
        bus.subscribe(key(f, "base", "heartbeat"), self._on_base, expect="heartbeat")

    # --- messages (network thread) --------------------------------------------------------------

    @property
    def mode(self) -> str:
        return self._mode

    def _on_plan(self, key_expr: str, plan: Plan) -> None:
        if plan.rover != self.rover:
            raise MessageError(f"plan for rover {plan.rover} sent to rover {self.rover}")
        with self._lock:
            if self._plan is not None and self._plan.plan_id == plan.plan_id:
                return
        cfg, cplan, start, period = onboard_from_plan(plan)  # outside the lock: it validates a scenario
        from ..onboard import onboard_new

        ob = onboard_new(cfg, cplan, start)
        with self._lock:
            self._last_base_t = self.clock()  # a plan is word from the base too
            self._plan, self._cfg, self._cplan, self._ob, self._period = plan, cfg, cplan, ob, period
            self._mode, self._reason, self._estop_t, self._started_at = "armed", None, None, None
            self._last_out = None
        log.info("rover %d: plan %s, %d waypoints from %d", self.rover, plan.plan_id, len(plan.waypoints),
                 plan.first_waypoint)

    def _on_command(self, key_expr: str, cmd: Command) -> None:
        if cmd.rover is not None and cmd.rover != self.rover:
            return
        now = self.clock()
        if cmd.action == "estop":
            self.robot.stop()  # first, before anything else
            with self._lock:
                if self._mode != "estopped":
                    self._mode, self._reason, self._estop_t = "estopped", "emergency stop", now
            self.robot.stop()
            self._publish_state(now)
            log.warning("rover %d: emergency stop", self.rover)
        elif cmd.action == "stop":
            with self._lock:
                if self._mode in ("running", "armed"):
                    self._mode, self._reason = "stopped", "stop command"
            self.robot.stop()
        elif cmd.action == "start":
            with self._lock:
                if self._plan is not None and self._mode in ("armed", "stopped"):
                    self._mode, self._reason, self._started_at = "running", None, now

    def _on_base(self, key_expr: str, hb: Heartbeat) -> None:
        if hb.sender == "base":
            self._last_base_t = self.clock()

    # --- the loop ---------------------------------------------------------------------------------

    def step(self, now: float | None = None) -> None:
        """One loop step at ``now`` (epoch s; default the clock)."""
        from ..onboard import onboard_receive, onboard_tick

        now = self.clock() if now is None else now
        fixes = self.positioning.poll()
        command = None
        with self._lock:
            for f in fixes:
                if f.ok:
                    self._last_fix_t = max(self._last_fix_t, f.t)
                if self._ob is not None:
                    self._ob = onboard_receive(self._cfg, self._ob, np.array([f.t - self._t_origin]),
                                               f.position[None, :], f.covariance[None], np.array([f.ok]))
            plan = self._plan
            if self._mode == "armed" and plan is not None and plan.start_time is not None and now >= plan.start_time:
                self._mode, self._started_at = "running", now
            if may_resume(self.safety, self._mode, self._reason, now, self._last_fix_t):
                self._mode, self._reason = "running", None
                log.info("rover %d: fix back, driving on", self.rover)
            reason = safety_check(self.safety, self._mode, now, self._last_fix_t, self._last_base_t)
            stop_now = reason is not None
            if stop_now:
                self._mode, self._reason = "stopped", reason
                log.warning("rover %d stopped: %s (last fix %.3f s ago, base heard %.3f s ago)", self.rover, reason,
                            now - self._last_fix_t, now - self._last_base_t)
            if self._ob is not None:
                ob, out = onboard_tick(self._cfg, self._cplan, self._ob, now - self._t_origin)
                if self._mode == "running":
                    self._ob = ob
                    if out.done[0]:
                        self._mode = "finished"
                        stop_now = True
                    elif out.ran[0]:
                        command = (float(out.command[0, 0]), float(out.command[0, 1]))
                else:  # the estimate moves on; the plan and the command wait
                    self._ob = replace(ob, plan_state=self._ob.plan_state, command=np.zeros((1, 2)))
                self._last_out = out
            if command is not None and self._mode == "running":
                self.robot.command(now, *command)
        if stop_now:
            self.robot.stop()
        self._publish_state(now, command)
        if now >= self._next_hb:
            self._next_hb = now + HEARTBEAT_PERIOD_S
            self._hb_seq += 1
            self.bus.publish(self._k_hb, Heartbeat("rover", now, self.rover, self._plan.plan_id if self._plan
                                                   else None, self.boot, self._hb_seq))

    def _publish_state(self, now: float, command=None) -> None:
        with self._lock:
            out, plan = self._last_out, self._plan
            nan2 = np.full(2, np.nan)
            if out is not None and out.ran[0]:
                pos, vel = out.position[0], out.velocity[0]
                heading, ct, hd = float(out.heading[0]), float(out.cross_track[0]), float(out.heading_desired[0])
                target = int(out.target[0])
            else:
                pos, vel, heading, ct, hd = nan2, nan2, math.nan, math.nan, math.nan
                target = 0 if self._ob is None else int(self._ob.plan_state.target[0])
            health = "lost" if not now - self._last_fix_t <= self.safety.fix_timeout_s else "ok"
            first = plan.first_waypoint if plan else 0
            v, dv = command if command is not None else (0.0, 0.0)
            st = RoverState(self.rover, now, pos, vel, heading, self._mode, health,
                            max(0.0, now - self._last_fix_t) if math.isfinite(self._last_fix_t) else math.nan,
                            plan.plan_id if plan else None, first + target, len(plan.waypoints) if plan else 0,
                            v, dv, ct, hd, self._reason, self._estop_t, self.boot)
        self.bus.publish(self._k_state, st)

    def run(self, stop: threading.Event, duration_s: float | None = None) -> LoopStats:
        """Run the loop until ``stop`` is set (or ``duration_s`` passed); stops the robot at the end."""
        t_end = math.inf if duration_s is None else time.monotonic() + duration_s
        next_t = time.monotonic()
        try:
            while not stop.is_set() and time.monotonic() < t_end:
                t0 = time.monotonic()
                self.step()
                dt = time.monotonic() - t0
                s = self.stats
                s.steps += 1
                s.max_step_s = max(s.max_step_s, dt)
                next_t += self._period
                now = time.monotonic()
                if now > next_t:
                    s.late += 1
                    next_t = now  # no catching up: the next step is due one period from now
                stop.wait(max(0.0, next_t - now))
        finally:
            self.robot.stop()
        return self.stats
