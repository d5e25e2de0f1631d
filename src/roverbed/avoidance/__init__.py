"""Rovers that keep apart: contacts between footprints (:mod:`.contacts`) and each rover's own
safety filter (:mod:`.filter`).

Pure numerics over a batch of rovers (leading axis = rover), no I/O, so that the same code runs
in the lockstep simulator, in the metrics read from a log, and in a rover's program.

* :func:`close_pairs`, :func:`nearest_separation`, :class:`ContactTracker` — which pairs'
  footprints overlap, found with a k-d tree (cost per instant ~ R log R, not R²).
* :func:`safety_filter` (:class:`AvoidanceConfig`, :class:`Neighbours`, :class:`FilterResult`) —
  a rover's desired ``(V, ΔV)`` made safe against its ``k`` nearest neighbours' broadcast states:
  a barrier-function QP on a point ahead of it, solved in closed form, batched over rovers.
* :func:`read_doubt`, :func:`turn_doubt` (:mod:`.doubt`) — how far a rover's heading may be off,
  the doubt the filter's barriers hold over, from the estimator's covariance and the vehicle models.
"""

from .doubt import read_doubt, turn_doubt, turn_error_cover
from .contacts import ContactEvents, ContactTracker, close_pairs, nearest_separation
from .filter import (AvoidanceConfig, EscapeState, FilterResult, Neighbours, escape_update, safety_filter,
                     select_neighbours)

__all__ = ["AvoidanceConfig", "ContactEvents", "ContactTracker", "EscapeState", "FilterResult", "Neighbours",
           "close_pairs", "escape_update", "nearest_separation", "read_doubt", "safety_filter", "select_neighbours",
           "turn_doubt", "turn_error_cover"]
