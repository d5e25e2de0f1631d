"""The world stage: what the room does, once, for the lockstep simulator and the live world.

True poses → receiver samples → fixes; wheel commands → vehicle advance. The lockstep simulator
(:func:`roverbed.sim.simulate`) drives a :class:`Stage` in simulated time, the simulated room of
the live fleet (:class:`roverbed.fleet.world.World`) in wall time; neither samples, solves or
moves a body by itself, so the two give the same fixes for the same seed and the same poses.

* **Sampling** (:meth:`Stage.sample`): one sample of each receiver at its body's true position
  ``(x, y, height_m)`` — ``(x, y, altitude + height_m)`` for a vehicle that leaves the floor
  (one with ``altitude(state)``, :func:`roverbed.vehicles.altitude_of`) —
  (:class:`roverbed.igps.receiver.SimulatedReceivers`), solved by
  :func:`roverbed.igps.fix.solve_fixes` weighted by the receivers' own sweep-angle covariance.
  Noiseless receivers (``noise_scale = 0``) have none to weight by — their covariance is zero —
  so their fixes use the solver's default angle sigma. With ``sensor_model="gaussian"`` (the
  large-fleet model, :mod:`roverbed.igps.fixmap`) a sample is instead the true position plus the
  bias and a Gaussian error of the full model's linearised fix there, from a map computed once;
  the same static errors are drawn, then three standard normals a receiver per sample; there are
  no sweep angles (the measurements are None).
* **Advance**, through the :class:`roverbed.vehicles.Vehicle` protocol only:
  :meth:`Stage.advance` moves the poses with the command held (``Vehicle.move``; the simulator
  calls it at every event, with a time step per body), :meth:`Stage.evolve` steps the vehicles'
  hidden state (``Vehicle.evolve``; the simulator once per sensor period), :meth:`Stage.step`
  does both over one interval (``Vehicle.step``; the world, once per loop). What a zero command
  does is the vehicle model's: the P3-AT (:class:`roverbed.vehicles.SkidSteer`) stands exactly
  still, its wheel errors do not make it creep.
* **Random streams**: two Generators, one for the receivers (their static errors at
  construction, then one set of draws per sample) and one for the vehicles (``initial_state`` at
  construction, then every ``evolve``), always passed (a vehicle without randomness ignores it).
  The simulator and the world take them from the first two children of
  ``numpy.random.SeedSequence(seed).spawn(n)``, which do not depend on ``n``.
"""

from __future__ import annotations

import numpy as np

from .._validate import InputError
from ..igps.fix import FixResult, solve_fixes
from ..igps.fixmap import SENSOR_MODELS, GaussianFixes
from ..igps.receiver import Measurements, ReceiverConfig, SimulatedReceivers
from ..igps.room import Room
from ..vehicles import Vehicle, altitude_of

__all__ = ["Stage"]


class Stage:
    """Receivers and bodies of R rovers in ``room``.

    Parameters
    ----------
    room : Room
    receivers : ReceiverConfig
        The receivers' rate and error budget.
    vehicle : Vehicle
        The bodies' model (any implementation of the protocol).
    start : (R, 3) array
        Start poses x, y (m), heading (rad).
    height_m : float, keyword-only
        Receiver height above the floor (m); above the body's altitude for a vehicle with one.
    receiver_rng, vehicle_rng : numpy.random.Generator, keyword-only
        The receivers' and the vehicles' random streams.
    sensor_model : "full" or "gaussian", keyword-only
        The receivers and the solver (default), or the large-fleet model
        (:class:`roverbed.igps.fixmap.GaussianFixes`; a planar vehicle only).

    Attributes
    ----------
    state : (R, vehicle.state_dim) array
        The bodies' true state; its first three columns are the poses.
    receivers : SimulatedReceivers
    gaussian : GaussianFixes or None
        The large-fleet sensor model, when it runs.
    """

    def __init__(self, room: Room, receivers: ReceiverConfig, vehicle: Vehicle, start, *, height_m: float,
                 receiver_rng: np.random.Generator, vehicle_rng: np.random.Generator, sensor_model: str = "full"):
        if not isinstance(vehicle, Vehicle):
            raise TypeError(f"`vehicle` must implement the Vehicle protocol, got {type(vehicle).__name__}")
        start = np.asarray(start, dtype=float)
        if start.ndim != 2 or start.shape[1] != 3 or start.shape[0] < 1:
            raise ValueError(f"Expected `start` to have shape (R, 3), got {start.shape}.")
        if not np.isfinite(height_m):
            raise ValueError(f"`height_m` must be a finite number, got {height_m!r}")
        if sensor_model not in SENSOR_MODELS:
            raise ValueError(f"`sensor_model` must be one of {SENSOR_MODELS}, got {sensor_model!r}")
        self.room = room
        self.vehicle = vehicle
        self.height_m = float(height_m)
        self.receivers = SimulatedReceivers(room, receivers, start.shape[0], receiver_rng)
        self._vehicle_rng = vehicle_rng
        self.state = vehicle.initial_state(start, vehicle_rng)
        self.gaussian = None
        if sensor_model == "gaussian":
            if self.altitude is not None:
                raise InputError(f"sensor.model: the gaussian sensor model maps the floor at one height: vehicle "
                                 f"{type(vehicle).__name__} leaves the floor; use the full sensor model")
            self.gaussian = GaussianFixes(room, self.receivers, self.height_m)

    @property
    def pose(self) -> np.ndarray:
        """(R, 3) true x, y, heading."""
        return self.state[:, :3]

    @property
    def altitude(self) -> np.ndarray | None:
        """(R,) the bodies' true altitudes (m), None for a planar vehicle."""
        return altitude_of(self.vehicle, self.state)

    def receiver_positions(self) -> np.ndarray:
        """(R, 3) where the receivers are: the bodies' x, y at the receiver height (above the
        bodies' altitude for a vehicle with one)."""
        z = self.altitude
        height = np.full(self.state.shape[0], self.height_m) if z is None else z + self.height_m
        return np.concatenate([self.state[:, :2], height[:, None]], axis=1)

    def sample(self) -> tuple[Measurements | None, FixResult]:
        """One sample of every receiver at its body's current pose and its fix (R rows each); the
        gaussian model has no measurements (None)."""
        if self.gaussian is not None:
            return None, self.gaussian.sample(self.receiver_positions(), self.receivers.rng)
        meas = self.receivers.measure(self.receiver_positions())
        return meas, self._solve(meas)

    def _solve(self, meas: Measurements) -> FixResult:
        # noiseless receivers have a zero covariance, nothing to weight by: the solver's default sigma
        weighted = self.receivers.config.noise_scale > 0
        return solve_fixes(self.room, meas.sweep, angle_cov=meas.angle_cov if weighted else None)

    def advance(self, command, dt) -> None:
        """Move the poses by ``dt`` s (a float, or (R,): 0 leaves a body where it is) with ``command``
        (R, command_dim) held and the hidden state frozen (``Vehicle.move``)."""
        self.state = self.vehicle.move(self.state, command, dt)

    def evolve(self, command, dt: float) -> None:
        """Step the hidden state by ``dt`` s with ``command`` in force, the poses held (``Vehicle.evolve``)."""
        self.state = self.vehicle.evolve(self.state, command, dt, self._vehicle_rng)

    def step(self, command, dt: float) -> None:
        """:meth:`advance` then :meth:`evolve` over the same ``dt`` (``Vehicle.step``)."""
        self.state = self.vehicle.step(self.state, command, dt, self._vehicle_rng)

    def warm_up(self) -> None:
        """Compile the sensor and vehicle kernels, drawing nothing from the stage's random streams."""
        scratch = np.random.default_rng(0)
        rx = SimulatedReceivers(self.room, self.receivers.config, self.receivers.count, scratch)
        if self.gaussian is not None:
            self.gaussian.sample(self.receiver_positions(), scratch)
        else:
            self._solve(rx.measure(self.receiver_positions()))
        self.vehicle.step(self.state, np.zeros((self.state.shape[0], self.vehicle.command_dim)), 0.0, scratch)
