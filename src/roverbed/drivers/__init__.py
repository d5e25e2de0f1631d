"""Drivers: the rover program's robot and positioning system, simulated or real.

The rover program sees two interfaces (:mod:`roverbed.drivers.base`): a :class:`Robot` that takes
wheel commands, and a :class:`Positioning` source of time-stamped fixes. It is the same program
whichever implementation it is given:

* ``sim`` — the simulated room of ``roverbed world`` over the fleet's network
  (:mod:`roverbed.drivers.sim`);
* ``p3at:PORT`` or ``p3at:tcp:HOST:PORT`` — a P3-AT (or another Pioneer) on a serial port or TCP,
  spoken to in its ARCOS protocol (:mod:`roverbed.drivers.p3at`, codec in :mod:`roverbed.drivers.arcos`).
* positioning ``odometry`` — the robot's own dead-reckoned pose, anchored at the plan's start
  (:mod:`roverbed.drivers.odometry`); ``zenoh:KEY`` — fixes an external system publishes, checked
  on arrival, with the robot's odometry between them (:mod:`roverbed.drivers.external`).
"""

from .base import Fix, Positioning, Robot

__all__ = ["Fix", "Positioning", "Robot"]
