"""Experiments beyond the thesis, written as a user of roverbed would write them: through the
public interfaces only (:class:`roverbed.planning.Planner`, :class:`roverbed.control.protocol.Controller`,
:class:`roverbed.vehicles.Vehicle`), named in shipped missions as ``roverbed.examples.<module>:<Class>``.

Each module here imports nothing private of roverbed (no ``_module``, no ``_name``, only what a
module lists in ``__all__``; a test checks it), so it is also a template for a law of your own —
a copy next to a mission is named there as ``"file.py:Class"``.

* :mod:`roverbed.examples.planners` — planners at the base: a time-coordinated rendezvous (speeds
  scheduled so that the rovers arrive together), leader–follower formation keeping, consensus
  rendezvous without a fixed meeting point, and a mission whose waypoint is moved mid-run.
* :mod:`roverbed.examples.blimp` — a blimp (thesis 4.2.3, "other vehicle types"): the vehicle
  :class:`~roverbed.examples.blimp.Blimp` (thrust, first-order drag, altitude) and its control
  law :class:`~roverbed.examples.blimp.BlimpController` (waypoints at a cruise speed, altitude
  hold from the iGPS's 3-D fixes); the mission ``blimp_square`` flies it.
"""
