"""The simulated room: rover bodies and the iGPS, as a process on the fleet's network.

At every sensor period the world steps every body by the wheel commands in force over the wall
time since the last step, takes one receiver sample per rover at its true position and solves
the fixes — the world stage of the lockstep simulator (:class:`roverbed.sim.stage.Stage`, one
batch for all rovers; any :class:`roverbed.vehicles.Vehicle`) — and serves each rover its sample on
``roverbed/<fleet>/rover/<id>/sensor`` (the samples of one step in batches, one Zenoh message per
block of ten rover ids, :func:`roverbed.fleet.messages.batch_key`); it publishes the true poses on
``roverbed/<fleet>/world/truth`` (with the altitudes of a vehicle that leaves the floor). Wheel
commands arrive on ``…/rover/<id>/wheels`` (``v, dv``; the whole command in ``command`` for a
vehicle whose command is not the wheels', :attr:`Vehicle.command_dim` values — a mixed fleet's
body its own member's, :meth:`roverbed.vehicles.MixedVehicle.command_dims`; ``v = dv = 0``
without ``command`` is a stop for any vehicle); a body whose
commands stop for longer than ``watchdog_s`` is commanded zero, as the P3-AT's own controller
does (the P3-AT model then stands exactly still). The watchdog of a mission's world is 2.5 of its
rovers' loop periods, at least :data:`WATCHDOG_MIN_S` (:func:`watchdog_for`): 0.25 s for the
20 Hz loop of time-stamped missions, 0.5 s for the thesis loop's 0.2 s — so a body whose rover
program dies (or whose link is cut) drives on for at most the watchdog after the last command
that reached it: 6.25 cm at 0.25 m/s with the 20 Hz loop (12.5 cm with the thesis loop), 17.5 cm
at the P3-AT's 0.7 m/s. For the same seed and the same poses the world's samples are the simulator's.

A body can instead be driven by a :class:`BodyDriver` (:meth:`World.drive`; the ARCOS emulator,
:mod:`roverbed.fleet.arcos_server`): at every step the world asks it for the command over the
interval just ended, and the Zenoh wheel commands for that rover are refused (counted in
:attr:`World.refused_wheels`). Such a body meets obstacles, as a real robot does: a step that
would push its footprint (:func:`roverbed.vehicles.footprint_of`, a circle) further across the
edge of the room's floor (its wall, for a body whose centre is on the floor) or deeper into
another body's footprint is not taken — the body is held where it was — while a step that leaves
it touching no deeper (along a wall, turning on the spot, backing off) is; the driver is told
which (``BodyDriver.moved``), so the emulated firmware can report its wheels stalled. Bodies
driven by wheel messages pass through walls and each other as before (the contacts of a run are
counted from the truth, not prevented).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from ..schema.mission import SensorSpec
from ..igps.room import Room
from ..sim.stage import Stage
from ..vehicles import footprint_of
from .messages import MessageError, SensorSample, Truth, WheelCommand, encode_rows, key, rover_id_from_key
from .loop import LoopStats, run_periodic
from .transport import batching

__all__ = ["BodyDriver", "World", "WorldConfig", "WATCHDOG_MIN_S", "watchdog_for"]

log = logging.getLogger(__name__)

WATCHDOG_MIN_S = 0.25
"""The shortest watchdog of a body: a rover loop late by up to 0.2 s (a stall of a shared machine)
still drives it, s."""


def watchdog_for(loop_period_s: float) -> float:
    """The watchdog of bodies driven by rover loops of ``loop_period_s``: 2.5 periods (one command
    lost and a late one), at least :data:`WATCHDOG_MIN_S`."""
    return max(WATCHDOG_MIN_S, 2.5 * float(loop_period_s))


@dataclass(frozen=True)
class WorldConfig:
    """sensor : the receivers (rate: the world's loop; height; error budget); seed : the random
    streams (receivers, vehicles: those of the simulator's seed); watchdog_s : a body without
    commands this long stops (default :data:`WATCHDOG_MIN_S`, for rovers looping at 20 Hz)."""

    sensor: SensorSpec
    seed: int
    watchdog_s: float = WATCHDOG_MIN_S


class BodyDriver(Protocol):
    """What drives a body instead of the Zenoh wheel path: ``command(now, dt)`` is the command
    (``vehicle.command_dim`` values: ``(V, ΔV)`` in m/s for the P3-AT) the body runs with over the
    ``dt`` s ending at ``now`` (epoch s), called once per world step from the world's thread."""

    def command(self, now: float, dt: float) -> tuple[float, ...]: ...

    # optional: ``moved(blocked: bool)``, called after every step with ``dt > 0`` that followed a
    # ``command``: ``blocked`` True when the world held the body where it was (module doc)


class World:
    """Bodies of rovers ``ids`` (R,) starting at ``start`` (R, 3) x, y, heading, in ``room``."""

    def __init__(self, bus, room: Room, ids, start, vehicle, config: WorldConfig, *,
                 clock=time.time):
        ids = np.asarray(ids, dtype=np.int64)
        start = np.asarray(start, dtype=float)
        if ids.ndim != 1 or ids.size < 1 or start.shape != (ids.size, 3):
            raise ValueError(f"Expected `ids` (R,) and `start` (R, 3), got {ids.shape} and {start.shape}")
        self.bus, self.room, self.ids, self.vehicle, self.config, self.clock = bus, room, ids, vehicle, config, clock
        rx_ss, veh_ss = np.random.SeedSequence(config.seed).spawn(2)
        self.stage = Stage(room, config.sensor.receiver_config(), vehicle, start, height_m=config.sensor.height_m,
                           receiver_rng=np.random.default_rng(rx_ss),
                           vehicle_rng=np.random.default_rng(veh_ss))
        self._index = {int(r): i for i, r in enumerate(ids)}
        self._command = np.zeros((ids.size, vehicle.command_dim))
        self._command_t = np.full(ids.size, -math.inf)
        self._lock = threading.Lock()
        self._t = None
        self._drivers: dict[int, BodyDriver] = {}
        self.refused_wheels = 0
        self.stats = LoopStats()
        f = bus.fleet
        self._k_sensor = [key(f, "rover", int(r), "sensor") for r in ids]
        self._k_truth = key(f, "world", "truth")
        bus.subscribe(key(f, "rover", "*", "wheels"), self._on_wheels, expect="wheels")

    @classmethod
    def for_mission(cls, bus, scenario, vehicle=None, **kwargs) -> World:
        """The world of a mission (``roverbed world --mission``): its room, rovers, start poses,
        sensor and seed, the watchdog of its rovers' loop period (:func:`watchdog_for`) unless
        ``watchdog_s`` is given; its vehicle model (a mixed one for rovers with vehicles of their
        own) unless ``vehicle`` is given."""
        watchdog = kwargs.pop("watchdog_s", None)
        return cls(bus, scenario.room, [r.id for r in scenario.rovers], scenario.start_poses(),
                   scenario.make_vehicle() if vehicle is None else vehicle,
                   WorldConfig(sensor=scenario.sensor, seed=scenario.seed,
                               watchdog_s=watchdog_for(scenario.loop_period_s) if watchdog is None else watchdog),
                   **kwargs)

    @property
    def state(self) -> np.ndarray:
        """(R, state_dim) the bodies' true state (columns 0–2 the poses)."""
        return self.stage.state

    @property
    def receivers(self):
        """The simulated receivers (:class:`roverbed.igps.receiver.SimulatedReceivers`)."""
        return self.stage.receivers

    def _on_wheels(self, key_expr: str, cmd: WheelCommand) -> None:
        rid = rover_id_from_key(key_expr)
        if cmd.rover != rid:
            raise MessageError(f"wheel command of rover {cmd.rover} on rover {rid}'s key")
        i = self._index.get(rid)
        if i is None:
            raise MessageError(f"no rover {rid} in this world")
        if i in self._drivers:
            self.refused_wheels += 1
            raise MessageError(f"rover {rid} is driven by {type(self._drivers[i]).__name__}, not by wheel messages")
        values = (cmd.v, cmd.dv) if cmd.command is None else cmd.command
        dims = getattr(self.vehicle, "command_dims", None)      # a mixed fleet: each body its own width
        takes = int(dims(self.stage.state[i:i + 1])[0]) if dims is not None else self._command.shape[1]
        if cmd.command is None and cmd.v == 0.0 and cmd.dv == 0.0:
            values = (0.0,) * takes                            # a stop is a stop, whatever the vehicle's command
        if len(values) != takes:
            what = "v, dv" if cmd.command is None else "command"
            raise MessageError(f"rover {rid}: a command of {len(values)} values ({what}) for a vehicle that takes "
                               f"{takes}")
        with self._lock:
            self._command[i] = 0.0
            self._command[i, :takes] = values                  # the columns past its own are padding
            self._command_t[i] = self.clock()

    def drive(self, rover: int, driver: BodyDriver) -> None:
        """Let ``driver`` command rover ``rover``'s body from the next step on (its wheel messages refused)."""
        i = self._index.get(int(rover))
        if i is None:
            raise ValueError(f"`rover` {rover} is not in this world (rovers {self.ids.tolist()})")
        self._drivers[i] = driver

    def step(self, now: float | None = None) -> None:
        """Move the bodies to ``now`` (epoch s), sample the receivers, serve the samples."""
        now = self.clock() if now is None else now
        dt = 0.0 if self._t is None else max(0.0, now - self._t)
        self._t = now
        with self._lock:
            fresh = now - self._command_t <= self.config.watchdog_s
            cmd = np.where(fresh[:, None], self._command, 0.0)
        for i, driver in self._drivers.items():
            cmd[i] = driver.command(now, dt)
        if dt > 0:
            before = self.stage.state[:, :3].copy() if self._drivers else None
            self.stage.step(cmd, dt)
            radius = footprint_of(self.vehicle, self.stage.state) if self._drivers else None
            for i, driver in self._drivers.items():
                held = self._hold_if_blocked(i, before, radius)
                moved = getattr(driver, "moved", None)
                if moved is not None:
                    moved(held)
        meas, fix = self.stage.sample()
        send = getattr(self.bus, "publish_encoded", None)
        with batching(self.bus):  # one message per block of rovers (roverbed.fleet.messages)
            if send is not None:  # every rover's sample encoded at once
                rows = encode_rows(SensorSample, {"rover": self.ids, "position": fix.position,
                                                  "covariance": fix.covariance, "status": fix.status,
                                                  "sweep": meas.sweep}, {"t": now})
                for k, payload in zip(self._k_sensor, rows):
                    send(k, payload)
            else:
                for i, rid in enumerate(self.ids):
                    self.bus.publish(self._k_sensor[i], SensorSample(int(rid), now, fix.position[i],
                                                                     fix.covariance[i], int(fix.status[i]),
                                                                     meas.sweep[i]))
        z = self.stage.altitude
        self.bus.publish(self._k_truth, Truth(now, self.ids, self.state[:, :3], None if z is None else z))

    def _hold_if_blocked(self, i: int, before: np.ndarray, r: np.ndarray) -> bool:
        """Put body ``i`` back at its pose before the step (``before``, (R, 3)) if the step pushed
        its footprint (radii ``r``, (R,)) further across the floor's edge or deeper into another
        body's (module doc); True if it was held."""
        state = self.stage.state
        old, new = before[i, :2], state[i, :2]
        if np.array_equal(old, new):
            return False
        floor = self.room.floor
        blocked = False
        if floor is not None and floor[0][0] <= old[0] <= floor[0][1] and floor[1][0] <= old[1] <= floor[1][1]:
            (x0, x1), (y0, y1) = floor            # a body placed off the floor has no wall to meet

            def across(p):  # how far the footprint reaches past the floor's edge, m
                return max(0.0, r[i] - (p[0] - x0), r[i] - (x1 - p[0]), r[i] - (p[1] - y0), r[i] - (y1 - p[1]))

            blocked = across(new) > across(old) + 1e-12
        if not blocked and state.shape[0] > 1:
            others = np.arange(state.shape[0]) != i
            reach = r[i] + r[others]
            d_new = np.hypot(*(state[others, :2] - new).T)
            d_old = np.hypot(*(state[others, :2] - old).T)
            blocked = bool(np.any((d_new < reach) & (d_new < d_old - 1e-12)))
        if blocked:
            state[i, :3] = before[i]      # its wheels did not turn: nor did it
        return blocked

    def run(self, stop: threading.Event, duration_s: float | None = None) -> LoopStats:
        """Step at the sensor rate until ``stop`` is set (or ``duration_s`` passed)."""
        period = 1.0 / self.config.sensor.rate_hz
        self.stage.warm_up()  # compile the kernels before the first real step
        run_periodic(self.step, period, stop, duration_s, self.stats)
        return self.stats
