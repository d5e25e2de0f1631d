"""The rover program: each rover's own estimation and control, told its plan by the base (thesis 3.1.2).

Each loop step reads the fixes the positioning system delivered, runs the onboard software
(:mod:`roverbed.onboard`, the same code the lockstep simulator runs), applies the safety rules
(:mod:`roverbed.fleet.safety`), sends the wheel command to the robot and publishes the rover's
state; a controller that fails (:class:`roverbed.onboard.ControllerError`, a researcher's own
law that raises) stops the program's running rovers with its error as the reason. The loop runs
at the mission's control period (the sensor period in time-stamped mode, the
thesis loop's 0.2 s in thesis mode) on the wall clock.

One program drives one rover — on a real rover, its own computer — or, for simulated rovers
sharing a computer, several: then the onboard software runs once per step for all of them as a
batch (its rows never mix: each rover still estimates and steers itself alone, with its own plan,
mode and safety rules), which is what lets one small machine keep many rovers at 20 Hz.

Every stop (the plan done, a safety stop, a stop command, an emergency stop) is sent to the
robot at once and then again at every loop step, for :data:`STOP_REPEAT_S` or until the robot's
odometry, newer than the stop, shows its wheels standing still (a robot that reports none — the
simulated one — gets every repeat): a stop that was lost on its way (the simulated robot's wheels
are on the network) is made good a step later, not by the robot's watchdog.

Each loop step also reads the robot's own report (:meth:`roverbed.drivers.base.Robot.status`): a
fault (its SIPs stopped, its driver lost the port) stops a running rover with the reason "robot: "
and the robot's words, and its battery, stall, bump and motors-enabled flags go into the rover's
state.

Messages handled as they arrive, on the network's thread: a plan (a plan already held is ignored,
so the base may repeat it; a first plan starts the rover at the plan's start pose, and a
positioning system that is anchored to the start pose, such as the robot's odometry,
:class:`roverbed.drivers.odometry.Anchored`, is anchored to it; another plan for a rover that
has an estimate, with the same onboard settings, is a re-plan, :func:`roverbed.onboard.onboard_replan`: the new waypoints are
driven from where the rover is, its estimate and its positioning's frame kept; the plan's speed
is that rover's own, in the batch the program's rovers share; a plan whose onboard settings do
not make a controller is refused), commands
(start, stop, emergency stop — the wheels are stopped in the handler itself, not at the next loop
step, the first time by the robot's ``estop()``) and the base's heartbeat. A rover's heartbeat says which
plan it holds and its boot name, so a rover restarted is told its plan again.

Collision avoidance (a plan whose onboard settings carry ``avoidance``): each loop step the
controller's wheel commands go through the safety filter (:func:`roverbed.onboard.onboard_avoid`,
what the lockstep simulator runs) against the neighbours' states the base relays
(``roverbed/<fleet>/neighbours``, :class:`roverbed.fleet.messages.NeighbourStates`; the rovers of
this program from their own estimates of this step), each with its age from its time stamp — a
state that did not arrive leaves the one before, older, which the filter treats conservatively.
Without any relayed states for :data:`NEIGHBOURS_LOST_S` a driving rover holds its wheels still
(it cannot know where the others are) and drives on when they are back; ``neighbour_loss`` drops
that fraction of the relayed states at random (fault injection, for experiments with message loss).
A rover without an estimate (no plan yet) broadcasts where its newest fix puts it, standing (its
wheels are not driven), so that the others' filters keep clear of it — unless its positioning is
anchored at its plan's start (odometry), whose frame is not the room's until then.

The rover's mode (idle, armed, running, finished, stopped, estopped) changes only through the pure
mode machine of :mod:`roverbed.fleet.modes`: the handlers and the loop step say which event
happened and carry out the effects it returns. A plan becomes the onboard configuration in
:mod:`roverbed.fleet.mission`; the fixed-rate loop is :mod:`roverbed.fleet.loop`.
"""

from __future__ import annotations

import logging
import math
import threading
import time
import uuid
from collections.abc import Sequence
from dataclasses import replace

import msgspec
import numpy as np

from .._batch import where_rows
from .loop import LoopStats, run_periodic
from .messages import Command, Heartbeat, MessageError, NeighbourStates, Plan, RoverState, key, rover_id_from_key
from ..drivers.base import RobotStatus
from .mission import onboard_from_plan, receive_fixes, warm_up
from .modes import Effect, Event, first_effects, transition
from .transport import batching
from .safety import SafetyConfig, controller_fault_reason, fix_fresh, robot_fault_reason, safety_check

__all__ = ["RoverAgent", "LoopStats", "onboard_from_plan", "warm_up"]

log = logging.getLogger(__name__)

IDLE_PERIOD_S = 0.05
HEARTBEAT_PERIOD_S = 0.5
STOP_REPEAT_S = 1.0
"""How long a stop is repeated at every loop step (unless the robot shows it standing first), s."""
NEIGHBOURS_LOST_S = 0.5
"""With collision avoidance on, a driving rover that heard no neighbours' states for this long holds
its wheels still, s."""


class RoverAgent:
    """The rovers ``rovers`` (ids; one int for one rover) on ``bus``, each driving its robot from the
    fixes of its positioning system (``robots``, ``positionings``: one each, in the same order).

    Call :meth:`run` (blocks until ``stop`` is set or ``duration_s`` passed), or :meth:`step` from
    your own loop. ``clock`` is the wall clock (epoch s)."""

    def __init__(self, bus, rovers: int | Sequence[int], robots, positionings, safety: SafetyConfig = SafetyConfig(),
                 *, clock=time.time, neighbour_loss: float = 0.0, rng: np.random.Generator | None = None):
        single = isinstance(rovers, (int, np.integer))
        self.ids = [int(rovers)] if single else [int(r) for r in rovers]
        self.robots = [robots] if single else list(robots)
        self.positionings = [positionings] if single else list(positionings)
        r = len(self.ids)
        if r < 1 or len(set(self.ids)) != r or len(self.robots) != r or len(self.positionings) != r:
            raise ValueError("`rovers` must be distinct ids with one robot and one positioning system each")
        self.bus, self.safety, self.clock = bus, safety, clock
        if not (isinstance(neighbour_loss, (int, float)) and 0.0 <= neighbour_loss < 1.0):
            raise ValueError(f"`neighbour_loss` must be a fraction in [0, 1), got {neighbour_loss!r}")
        self.neighbour_loss = float(neighbour_loss)
        self._rng = rng if rng is not None else np.random.default_rng()
        self._nb = _NO_NEIGHBOURS  # the last relayed: (ids sorted, t_state, position, velocity, radius, done)
        self._nb_heard = -math.inf  # when relayed states last arrived (this program's clock)
        self._nb_max_speed = math.nan
        self._blind_logged = -math.inf  # when holding still for want of them was last logged
        self._tick_t = np.full(r, np.nan)
        self.neighbours_dropped = 0
        self.avoid_active = 0  # rover-steps whose command the safety filter changed
        self.avoid_blind = 0  # rover-steps held still for want of neighbours' states
        self.boot = [uuid.uuid4().hex[:12] for _ in range(r)]
        self.stats = LoopStats()
        self._index = {rid: i for i, rid in enumerate(self.ids)}
        self._lock = threading.Lock()
        self._t_origin = math.floor(clock())
        self._plans: list[Plan | None] = [None] * r
        self._waypoints: list[np.ndarray] = [np.zeros((1, 2))] * r
        self._speeds = np.full(r, np.nan)  # each rover's plan speed (NaN: the controller's)
        self._modes = ["idle"] * r
        self._reasons: list[str | None] = [None] * r
        self._estop_t: list[float | None] = [None] * r
        self._stop_t = np.full(r, np.nan)  # the latest stop sent to each robot (NaN: none to repeat)
        self.states_sent = [0] * r
        self._last_fix_t = np.full(r, -math.inf)
        # the newest good fix's x, y of a rover whose positioning is in the room's frame (not one
        # anchored at its plan's start): what it broadcasts while it has no estimate (module doc)
        self._last_fix_xy = np.full((r, 2), np.nan)
        self._last_base_t = -math.inf
        self._status = [RobotStatus() for _ in range(r)]
        self._cfg = self._cfg_key = self._cplan = self._ob = self._out = None
        self._has_plan = np.zeros(r, dtype=bool)
        self._period = IDLE_PERIOD_S
        self._hb_seq = 0
        self._next_hb = 0.0
        f = bus.fleet
        self._k_state = [key(f, "rover", rid, "state") for rid in self.ids]
        self._k_hb = [key(f, "rover", rid, "heartbeat") for rid in self.ids]
        for rid in self.ids:
            bus.subscribe(key(f, "rover", rid, "plan"), self._on_plan, expect="plan")
            bus.subscribe(key(f, "rover", rid, "command"), self._on_command, expect="command")
        bus.subscribe(key(f, "command"), self._on_command, expect="command")
        bus.subscribe(key(f, "base", "heartbeat"), self._on_base, expect="heartbeat")
        bus.subscribe(key(f, "neighbours"), self._on_neighbours, expect="neighbours")

    # --- messages (network thread) --------------------------------------------------------------

    @property
    def mode(self) -> str:
        """The first rover's mode."""
        return self._modes[0]

    def modes(self) -> list[str]:
        with self._lock:
            return list(self._modes)

    def _on_plan(self, key_expr: str, plan: Plan) -> None:
        if rover_id_from_key(key_expr) != plan.rover or plan.rover not in self._index:
            raise MessageError(f"plan for rover {plan.rover} on the key {key_expr}")
        i = self._index[plan.rover]
        with self._lock:
            held = self._plans[i]
        if held is not None and held.plan_id == plan.plan_id:
            return
        # outside the lock: it validates the settings and may load a user's controller
        cfg, wp, start, period, speed = onboard_from_plan(plan)
        cfg_key = plan.onboard  # the settings cfg was built from; each rover's speed is its own row
        from ..control import Plan as ControlPlan
        from ..onboard import ControllerError, onboard_join, onboard_new, onboard_replan

        with self._lock:
            others = self._has_plan.copy()
            others[i] = False
            same = self._cfg is not None and cfg_key == self._cfg_key
            if not same and others.any():
                raise MessageError(f"plan for rover {plan.rover}: its onboard settings differ from those of the "
                                   "other rovers of this program")
            self._last_base_t = now = self.clock()  # a plan is word from the base too
            replan = same and bool(self._has_plan[i]) and _has_estimate(self._ob, i)
            # the same waypoints as the plan held: a new speed (or start time), the progress kept
            speed_only = replan and held is not None and np.array_equal(held.waypoints, plan.waypoints)
            waypoints = list(self._waypoints)
            if speed_only:
                plan = msgspec.structs.replace(plan, first_waypoint=held.first_waypoint)
            else:
                waypoints[i] = wp
            speeds = self._speeds.copy()
            speeds[i] = speed
            cplan = ControlPlan.from_lists(waypoints, speed=speeds)
            try:
                if speed_only:
                    ob = self._ob
                elif not same:  # a new batch with these settings
                    starts = np.zeros((len(self.ids), 3))
                    starts[:, :2] = [w[0] for w in waypoints]
                    starts[i] = start
                    ob = onboard_new(cfg, cplan, starts)
                elif replan:  # a rover on its way: the new plan from where it is, its estimate kept
                    ob = onboard_replan(self._cfg, self._ob, cplan, np.array([i]))
                else:
                    ob = onboard_join(self._ob, [i],
                                      onboard_new(self._cfg, ControlPlan.from_lists([wp], speed=[speed]), start[None]))
            except ControllerError as e:  # its initial_state failed: nothing changed
                raise MessageError(f"plan for rover {plan.rover}: {e}") from None
            if not same:
                self._cfg, self._out = cfg, None
            self._ob = ob
            self._cfg_key, self._cplan, self._waypoints, self._speeds, self._period = \
                cfg_key, cplan, waypoints, speeds, period
            self._plans[i] = plan
            self._has_plan[i] = True
            self._apply(i, Event.PLAN, now)  # no wheels to stop, nothing to publish at once
        anchor = getattr(self.positionings[i], "anchor", None)
        if callable(anchor) and not replan:  # the frame is the start pose's (roverbed.drivers.odometry.Anchored)
            anchor(now, np.asarray(plan.start, dtype=float))
        log.info("rover %d: plan %s, %d waypoints from %d%s", plan.rover, plan.plan_id, len(plan.waypoints),
                 plan.first_waypoint, ", from its estimate" if replan else "")

    def _on_command(self, key_expr: str, cmd: Command) -> None:
        targets = range(len(self.ids)) if cmd.rover is None else (
            [self._index[cmd.rover]] if cmd.rover in self._index else [])
        event, now = Event(cmd.action), self.clock()
        publish = []
        for i in targets:
            if Effect.STOP_WHEELS in first_effects(event):  # first, before anything else (a loop step may hold the lock)
                self._stop(i, now, hard=event is Event.ESTOP)  # an e-stop: the hardest stop the robot has
            with self._lock:
                effects = self._apply(i, event, now)
            if Effect.STOP_WHEELS in effects:
                self._stop(i, now)
            if event is Event.ESTOP:
                log.warning("rover %d: emergency stop", self.ids[i])
            if Effect.PUBLISH_STATE in effects:
                publish.append(i)
        for i in publish:
            self._publish_state(i, now)

    def _stop(self, i: int, now: float, *, hard: bool = False) -> None:
        """Stop rover i's wheels now (``hard``: the robot's emergency stop), and repeat the stop at the
        loop steps that follow (:meth:`_repeat_stops`)."""
        self._stop_t[i] = now
        if hard:
            self.robots[i].estop()
        else:
            self.robots[i].stop()

    def _repeat_stops(self, now: float, skip: np.ndarray) -> None:
        """Send again the stop of every rover that is not running, stopped less than
        :data:`STOP_REPEAT_S` ago and not shown standing by its robot's odometry since (``skip``: the
        rovers stopped or commanded in this step already)."""
        with self._lock:
            halted = [m != "running" for m in self._modes]
        for i in range(len(self.ids)):
            t = self._stop_t[i]
            if skip[i] or not halted[i] or not now - t <= STOP_REPEAT_S:
                continue
            if _standing(self.robots[i], t):
                self._stop_t[i] = np.nan  # acknowledged: the wheels stand still
                continue
            self.robots[i].stop()

    def _apply(self, i: int, event: Event, now: float, cause: str | None = None) -> Effect:
        """Rover i's mode after ``event`` at ``now`` (:func:`roverbed.fleet.modes.transition`; the lock
        held); returns the effects left to carry out: stopping the wheels, publishing the state."""
        self._modes[i], self._reasons[i], effects = transition(self._modes[i], self._reasons[i], event, cause)
        if Effect.RECORD_ESTOP_TIME in effects:
            self._estop_t[i] = now
        if Effect.CLEAR_ESTOP_TIME in effects:
            self._estop_t[i] = None
        return effects & (Effect.STOP_WHEELS | Effect.PUBLISH_STATE)

    def _on_base(self, key_expr: str, hb: Heartbeat) -> None:
        if hb.sender == "base":
            self._last_base_t = self.clock()

    def _on_neighbours(self, key_expr: str, nb: NeighbourStates) -> None:
        keep = self._rng.random(len(nb.rovers)) >= self.neighbour_loss if self.neighbour_loss else None
        done = nb.done if nb.done is not None else np.zeros(len(nb.rovers), dtype=bool)
        rows = (nb.rovers, nb.t_state, nb.position, nb.velocity, nb.radius, done)
        if keep is not None:
            self.neighbours_dropped += int((~keep).sum())
            rows = tuple(x[keep] for x in rows)
        with self._lock:
            self._nb_heard = self.clock()
            self._nb_max_speed = nb.max_speed_mps
            self._nb = _merge_newer(self._nb, rows)  # never an older state over a newer one

    def _avoidance(self):
        """The safety filter of the plan's settings (None: avoidance off, or the commands are not
        the wheels' (V, ΔV)); the lock held. The footprints and the fleet's top speed are the relayed
        ones (the P3-AT's and this rover's wheel limit until they arrive)."""
        spec = self._cfg_key.avoidance if self._cfg_key is not None else None
        if spec is None or int(self._cfg.control_law.command_dim) != 2:
            return None
        from ..onboard import OnboardAvoidance
        from ..vehicles import DEFAULT_FOOTPRINT_RADIUS_M, P3AT

        width = getattr(self._cfg_key.controller, "design_width_m", None) or P3AT.effective_width_m
        wheel = float(getattr(self._cfg.controller, "max_wheel_speed_mps", P3AT.max_wheel_speed_mps))
        radius = _lookup(self._nb[0], self._nb[4], np.array(self.ids), DEFAULT_FOOTPRINT_RADIUS_M)
        top = self._nb_max_speed if math.isfinite(self._nb_max_speed) else wheel
        return OnboardAvoidance(spec.config(), np.array(self.ids), radius, float(width), wheel, top,
                                self._cfg_key.actuation_model(float(width)))

    def _neighbours(self, now: float, out):
        """The others as last relayed, and this program's rovers from this step's estimates (those
        that ran), with their ages at ``now``; the lock held."""
        from ..avoidance import Neighbours
        from ..vehicles import DEFAULT_FOOTPRINT_RADIUS_M

        ids = np.array(self.ids, dtype=np.int64)
        own = out.ran & np.isfinite(out.position).all(axis=1)
        radius = _lookup(self._nb[0], self._nb[4], ids, DEFAULT_FOOTPRINT_RADIUS_M)
        mine = (ids[own], np.full(int(own.sum()), now), out.position[own], out.velocity[own], radius[own],
                out.done[own].astype(bool))
        ids, t, pos, vel, rad, done = _merge_newer(self._nb, mine, always=True)
        return Neighbours(ids, pos.reshape(-1, 2), vel.reshape(-1, 2), now - t, rad, done)

    # --- the loop ---------------------------------------------------------------------------------

    def step(self, now: float | None = None) -> None:
        """One loop step of every rover at ``now`` (epoch s; default the clock). What it sends — the
        wheel commands of simulated robots, the states, the heartbeats — goes out at its end in
        batches (:meth:`roverbed.fleet.transport.Bus.batched`: one message per block of ten rover
        ids, not one per rover); stops go at once."""
        with batching(self.bus):
            self._step(self.clock() if now is None else now)

    def _step(self, now: float) -> None:
        from ..onboard import ControllerError, onboard_tick

        r = len(self.ids)
        fixes = [p.poll() for p in self.positionings]
        status = [_robot_status(rb) for rb in self.robots]
        commands: list[tuple[float, float] | None] = [None] * r
        stop_now = np.zeros(r, dtype=bool)
        with self._lock:
            self._status = status
            for i, fl in enumerate(fixes):
                good = [f for f in fl if f.ok]
                if good:
                    newest = max(good, key=lambda f: f.t)
                    if newest.t >= self._last_fix_t[i]:
                        self._last_fix_t[i] = newest.t
                        if not hasattr(self.positionings[i], "anchor") and np.isfinite(newest.position[:2]).all():
                            self._last_fix_xy[i] = newest.position[:2]
            if self._ob is not None:
                self._ob = receive_fixes(self._cfg, self._ob, fixes, self._has_plan, self._t_origin)
            for i in range(r):
                plan = self._plans[i]
                if plan is not None and plan.start_time is not None and now >= plan.start_time:
                    stop_now[i] |= Effect.STOP_WHEELS in self._apply(i, Event.START_TIME, now)
                if fix_fresh(self.safety, now, self._last_fix_t[i]):
                    was = self._modes[i]
                    stop_now[i] |= Effect.STOP_WHEELS in self._apply(i, Event.FIX_BACK, now)
                    if self._modes[i] != was:
                        log.info("rover %d: fix back, driving on", self.ids[i])
                reason = safety_check(self.safety, self._modes[i], now, self._last_fix_t[i], self._last_base_t,
                                      status[i].fault)
                if reason is not None:
                    stop_now[i] |= Effect.STOP_WHEELS in self._apply(i, Event.SAFETY_STOP, now, reason)
                    log.warning("rover %d stopped: %s (last fix %.3f s ago, base heard %.3f s ago)", self.ids[i],
                                reason, now - self._last_fix_t[i], now - self._last_base_t)
            if self._ob is not None:
                try:
                    ob, out = onboard_tick(self._cfg, self._cplan, self._ob, now - self._t_origin, self._has_plan)
                except ControllerError as e:  # a user's law that fails: every running rover stops, none is commanded
                    reason = controller_fault_reason(e)
                    for i in range(r):
                        was = self._modes[i]
                        stop_now[i] |= Effect.STOP_WHEELS in self._apply(i, Event.SAFETY_STOP, now, reason)
                        if self._modes[i] != was:
                            log.error("rover %d stopped: %s", self.ids[i], reason)
                    self._ob = replace(self._ob, command=np.zeros_like(self._ob.command))
                    self._out = None
                    ob = None
                if ob is not None:
                    running = np.array([m == "running" for m in self._modes])
                    ob, out = self._filter(now, ob, out, running)
                    # the estimate moves on for every rover with a plan; plan progress, the controller's
                    # memory and command only when driving
                    self._ob = replace(ob, plan_state=where_rows(running, ob.plan_state, self._ob.plan_state),
                                       controller_state=where_rows(running, ob.controller_state,
                                                                   self._ob.controller_state),
                                       command=np.where(running[:, None], ob.command, 0.0))
                    self._out = out
                    for i in np.flatnonzero(running):
                        if out.done[i]:
                            stop_now[i] |= Effect.STOP_WHEELS in self._apply(i, Event.DONE, now)
                        elif out.ran[i]:
                            commands[i] = tuple(float(c) for c in out.command[i])
                            self.robots[i].command(now, *commands[i])
        for i in np.flatnonzero(stop_now):
            self._stop(i, now)
        self._repeat_stops(now, stop_now | np.array([c is not None for c in commands]))
        for i in range(r):
            self._publish_state(i, now, commands[i])
        if now >= self._next_hb:
            self._next_hb = now + HEARTBEAT_PERIOD_S
            self._hb_seq += 1
            for i, rid in enumerate(self.ids):
                plan = self._plans[i]
                self.bus.publish(self._k_hb[i], Heartbeat("rover", now, rid, plan.plan_id if plan else None,
                                                          self.boot[i], self._hb_seq))

    def _filter(self, now: float, ob, out, running):
        """The tick's commands through the collision avoidance, when the plan has it (module doc);
        the lock held."""
        from ..onboard import onboard_avoid, target_waypoints

        avoid = self._avoidance()
        if avoid is None:
            return ob, out
        t = now - self._t_origin
        dt = np.where(out.ran, t - self._tick_t, np.nan)
        self._tick_t = np.where(out.ran, t, self._tick_t)
        if now - self._nb_heard > NEIGHBOURS_LOST_S:  # blind: the driving rovers hold still
            blind = running & out.ran
            if blind.any():
                self.avoid_blind += int(blind.sum())
                if not now - self._blind_logged < 10.0:
                    self._blind_logged = now
                    log.warning("no neighbours' states for %.1f s: rovers %s hold still", now - self._nb_heard,
                                [self.ids[i] for i in np.flatnonzero(blind)])
                command = np.where(blind[:, None], 0.0, ob.command)
                return replace(ob, command=command), replace(out, command=command)
            return ob, out
        ob2, out2 = onboard_avoid(self._cfg, avoid, self._ob, ob, out, self._neighbours(now, out), dt,
                                  goal=target_waypoints(self._cplan, out.target))
        self.avoid_active += int((running & out.ran & ~np.isclose(out2.command, out.command).all(axis=1)).sum())
        return ob2, out2

    def _publish_state(self, i: int, now: float, command=None) -> None:
        with self._lock:
            out, plan = self._out, self._plans[i]
            if out is not None and self._has_plan[i] and out.ran[i]:
                pos, vel = out.position[i], out.velocity[i]
                heading, ct, hd = float(out.heading[i]), float(out.cross_track[i]), float(out.heading_desired[i])
                target = int(out.target[i])
            else:   # no estimate: where its newest fix put it, standing (its wheels are not driven)
                pos = self._last_fix_xy[i].copy()
                vel = np.zeros(2) if np.isfinite(pos).all() else np.full(2, np.nan)
                heading = ct = hd = math.nan
                target = 0 if self._ob is None else int(self._ob.plan_state.target[i])
            age = now - self._last_fix_t[i]
            health = "ok" if fix_fresh(self.safety, now, self._last_fix_t[i]) else "lost"
            first = plan.first_waypoint if plan else 0
            v, dv = (tuple(command) + (math.nan, math.nan))[:2] if command is not None else (0.0, 0.0)
            rs = self._status[i]
            st = RoverState(self.ids[i], now, pos, vel, heading, self._modes[i], health,
                            max(0.0, age) if math.isfinite(age) else math.nan, plan.plan_id if plan else None,
                            first + target if plan else 0, len(plan.waypoints) if plan else 0, v, dv, ct, hd,
                            self._reasons[i], self._estop_t[i], self.boot[i],
                            rs.battery_v if 0.0 <= rs.battery_v <= 100.0 else math.nan, bool(rs.motors_enabled),
                            bool(rs.stalled), bool(rs.bumped), robot_fault_reason(rs.fault))
            self.states_sent[i] += 1
        self.bus.publish(self._k_state[i], st)

    def run(self, stop: threading.Event, duration_s: float | None = None) -> LoopStats:
        """Run the loop until ``stop`` is set (or ``duration_s`` passed); stops the robots at the end."""
        try:
            run_periodic(self.step, self._period, stop, duration_s, self.stats)
        finally:
            for rb in self.robots:
                rb.stop()
        return self.stats


_NO_NEIGHBOURS = (np.zeros(0, dtype=np.int64), np.zeros(0), np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0),
                  np.zeros(0, dtype=bool))
_MAX_NEIGHBOURS = 100_000


def _merge_newer(held: tuple, new: tuple, *, always: bool = False) -> tuple:
    """The neighbours ``held`` (ids sorted, t_state, position, velocity, radius, done) with the rows
    of ``new`` (the same columns, ids distinct, any order) merged in: a new id added, a held one
    replaced by a newer state (``always``: by any); at most :data:`_MAX_NEIGHBOURS` kept (the newest)."""
    ids = np.union1d(held[0], new[0])
    if ids.size == held[0].size and np.array_equal(ids, held[0]):
        out = [x.copy() for x in held]
    else:
        ih = np.searchsorted(ids, held[0])
        out = [np.full(ids.size, -math.inf), np.full((ids.size, 2), np.nan), np.full((ids.size, 2), np.nan),
               np.zeros(ids.size), np.zeros(ids.size, dtype=bool)]
        for col, x in zip(out, held[1:]):
            col[ih] = x
        out = [ids, *out]
    at = np.searchsorted(ids, new[0])
    take = np.ones(at.size, dtype=bool) if always else new[1] > out[1][at]
    for col, x in zip(out[1:], new[1:]):
        col[at[take]] = x[take]
    if ids.size > _MAX_NEIGHBOURS:  # bounded, whatever the base relays
        keep = np.sort(np.argsort(out[1], kind="stable")[-_MAX_NEIGHBOURS:])
        out = [x[keep] for x in out]
    return tuple(out)


def _lookup(ids: np.ndarray, values: np.ndarray, want: np.ndarray, default: float) -> np.ndarray:
    """``values`` of the ids ``want`` (``ids`` sorted), ``default`` for those not there."""
    at = np.minimum(np.searchsorted(ids, want), max(ids.size - 1, 0))
    found = (ids[at] == want) if ids.size else np.zeros(want.size, dtype=bool)
    return np.where(found, values[at] if ids.size else default, default).astype(float)


def _has_estimate(state, i: int) -> bool:
    """Rover i of the onboard ``state`` has an estimate of its position (it has had a fix)."""
    x = state.loop.x_hat if state.loop is not None else state.track.x
    return bool(np.isfinite(x[i, 0:2]).all())


def _standing(robot, since: float) -> bool:
    """The robot's odometry, measured after ``since`` (epoch s), shows its wheels standing still
    (False when it reports none or cannot be read)."""
    try:
        odo = robot.odometry()
    except Exception:  # noqa: BLE001 — an unreadable robot is not shown standing
        return False
    return odo is not None and odo.t > since and odo.v == 0.0 and odo.w == 0.0


def _robot_status(robot) -> RobotStatus:
    """``robot.status()``; a status that cannot be read is a fault (it names the error), so a
    broken driver stops its rover instead of taking the program down."""
    try:
        st = robot.status()
    except Exception as e:  # noqa: BLE001 — any failure of the driver is the robot's fault
        return RobotStatus(fault=f"status unreadable ({e.__class__.__name__}: {e})")
    if not isinstance(st, RobotStatus):
        return RobotStatus(fault=f"status() returned {type(st).__name__}, not a RobotStatus")
    return st
