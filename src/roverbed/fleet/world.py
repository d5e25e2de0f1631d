"""The simulated room: rover bodies and the iGPS, as a process on the fleet's network.

At every sensor period the world moves every body by the wheel commands in force (the vehicle
model of :mod:`roverbed.vehicles`, exact arcs, one batch for all rovers), takes one receiver
sample per rover at its true position (:class:`roverbed.igps.receiver.SimulatedReceivers`),
solves the fixes (:func:`roverbed.igps.fix.solve_fixes`) and serves each rover its sample on
``roverbed/<fleet>/rover/<id>/sensor``; it publishes the true poses on
``roverbed/<fleet>/world/truth``. Wheel commands arrive on ``…/rover/<id>/wheels``; a body whose
commands stop for longer than ``watchdog_s`` is stopped, as the P3-AT's own controller does.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass

import numpy as np

from ..igps.fix import solve_fixes
from ..igps.receiver import ReceiverConfig, SimulatedReceivers
from ..igps.room import Room
from .messages import MessageError, SensorSample, Truth, WheelCommand, key, rover_id_from_key
from .loop import LoopStats, run_periodic

__all__ = ["World", "WorldConfig"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class WorldConfig:
    """rate_hz : sensor rate (the world's loop); height_m : receiver height; noise_scale,
    static_errors : the receivers' error budget; watchdog_s : a body without commands this long
    stops; seed : the random streams (receivers, vehicles)."""

    rate_hz: float = 20.0
    height_m: float = 0.4
    noise_scale: float = 1.0
    static_errors: bool = True
    watchdog_s: float = 0.5
    seed: int = 1


class World:
    """Bodies of rovers ``ids`` (R,) starting at ``start`` (R, 3) x, y, heading, in ``room``."""

    def __init__(self, bus, room: Room, ids, start, vehicle, config: WorldConfig = WorldConfig(), *,
                 clock=time.time):
        ids = np.asarray(ids, dtype=np.int64)
        start = np.asarray(start, dtype=float)
        if ids.ndim != 1 or ids.size < 1 or start.shape != (ids.size, 3):
            raise ValueError(f"Expected `ids` (R,) and `start` (R, 3), got {ids.shape} and {start.shape}")
        self.bus, self.room, self.ids, self.vehicle, self.config, self.clock = bus, room, ids, vehicle, config, clock
        rx_ss, veh_ss = np.random.SeedSequence(config.seed).spawn(2)
        self._veh_rng = np.random.default_rng(veh_ss)
        self.receivers = SimulatedReceivers(room, ReceiverConfig(rate_hz=config.rate_hz, noise_scale=config.noise_scale,
                                                                 static_errors=config.static_errors),
                                            ids.size, np.random.default_rng(rx_ss))
        self.state = vehicle.initial_state(start, self._veh_rng) if vehicle.disturbance else vehicle.initial_state(start)
        self._index = {int(r): i for i, r in enumerate(ids)}
        self._command = np.zeros((ids.size, 2))
        self._command_t = np.full(ids.size, -math.inf)
        self._lock = threading.Lock()
        self._t = None
        self.stats = LoopStats()
        f = bus.fleet
        self._k_sensor = [key(f, "rover", int(r), "sensor") for r in ids]
        self._k_truth = key(f, "world", "truth")
        bus.subscribe(key(f, "rover", "*", "wheels"), self._on_wheels, expect="wheels")

    def _on_wheels(self, key_expr: str, cmd: WheelCommand) -> None:
        rid = rover_id_from_key(key_expr)
        if cmd.rover != rid:
            raise MessageError(f"wheel command of rover {cmd.rover} on rover {rid}'s key")
        i = self._index.get(rid)
        if i is None:
            raise MessageError(f"no rover {rid} in this world")
        with self._lock:
            self._command[i] = (cmd.v, cmd.dv)
            self._command_t[i] = self.clock()

    def step(self, now: float | None = None) -> None:
        """Move the bodies to ``now`` (epoch s), sample the receivers, serve the samples."""
        now = self.clock() if now is None else now
        dt = 0.0 if self._t is None else max(0.0, now - self._t)
        self._t = now
        with self._lock:
            fresh = now - self._command_t <= self.config.watchdog_s
            cmd = np.where(fresh[:, None], self._command, 0.0)
        if dt > 0:
            new = (self.vehicle.step(self.state, cmd, dt, self._veh_rng) if self.vehicle.disturbance
                   else self.vehicle.step(self.state, cmd, dt))
            # a stopped robot's speed loop holds it still: its wheel errors do not make it creep
            still = (cmd == 0.0).all(axis=1)
            new[still, :3] = self.state[still, :3]
            self.state = new
        h = np.full((self.ids.size, 1), self.config.height_m)
        meas = self.receivers.measure(np.concatenate([self.state[:, :2], h], axis=1))
        # noiseless receivers (noise_scale 0) have no covariance to weight by: the solver's default sigma
        fix = solve_fixes(self.room, meas.sweep, angle_cov=meas.angle_cov if self.config.noise_scale > 0 else None)
        for i, rid in enumerate(self.ids):
            self.bus.publish(self._k_sensor[i], SensorSample(int(rid), now, fix.position[i], fix.covariance[i],
                                                             int(fix.status[i]), meas.sweep[i]))
        self.bus.publish(self._k_truth, Truth(now, self.ids, self.state[:, :3]))

    def run(self, stop: threading.Event, duration_s: float | None = None) -> LoopStats:
        """Step at the sensor rate until ``stop`` is set (or ``duration_s`` passed)."""
        period = 1.0 / self.config.rate_hz
        # compile the sensor kernels before the first real step
        solve_fixes(self.room, self.receivers.measure(np.concatenate(
            [self.state[:1, :2].repeat(self.ids.size, 0), np.full((self.ids.size, 1), 0.4)], axis=1)).sweep[:1])
        run_periodic(self.step, period, stop, duration_s, self.stats)
        return self.stats
