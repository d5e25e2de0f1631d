"""Experiments beyond the thesis, written as a user of roverbed would write them: through the
public interfaces only (:class:`roverbed.planning.Planner`, :class:`roverbed.control.protocol.Controller`,
:class:`roverbed.vehicles.Vehicle`), named in shipped missions as ``roverbed.examples.<module>:<Class>``.

* :mod:`roverbed.examples.planners` — planners at the base: a time-coordinated rendezvous (speeds
  scheduled so that the rovers arrive together), leader–follower formation keeping, consensus
  rendezvous without a fixed meeting point, and a mission whose waypoint is moved mid-run.
"""
