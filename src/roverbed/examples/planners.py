"""Planners at the base station, written against the public planner interface
(:mod:`roverbed.planning`) — what a researcher would write to try a coordination law.

Each is named in a shipped mission's ``[planner]`` table and runs unchanged in the lockstep
simulator (``roverbed run``) and live (``roverbed live``, or :class:`roverbed.Testbed`).

* :class:`TimedRendezvous` — speeds scheduled so that every rover reaches its final waypoint at
  the same moment: at the start, the common arrival time ``T`` is the slowest rover's path length
  over the nominal speed (times a margin); every ``period_s`` each rover's speed becomes its
  remaining path over the time left, clipped to the vehicle's limits. A feedback on time, not a
  one-shot schedule: what the turns cost is measured by the estimates and made up on the
  straights.
* :class:`LeaderFollower` — the leader drives its mission plan; every follower is sent, each
  period, a point ahead of its slot (an offset in the leader's frame), at the leader's speed plus
  a correction proportional to how far behind its slot it is.
* :class:`ConsensusRendezvous` — no meeting point is given: each period every rover is sent
  towards the average of the others' positions (an all-to-all consensus step of gain ``gain``),
  stopping ``spacing_m`` short of it, so the party gathers where its members' positions agree.
* :class:`MovedWaypoint` — at ``at_s`` one rover's remaining plan is changed (its final waypoint
  moved by ``shift_m``): a mission re-planned mid-run.

Path lengths are along the plan from the rover's estimated position (straight legs through the
remaining waypoints); the rovers' own estimates are all a planner sees (:class:`FleetView`).
"""

from __future__ import annotations

import math

import numpy as np

from roverbed.planning import FleetView, PlanUpdate

__all__ = ["TimedRendezvous", "LeaderFollower", "ConsensusRendezvous", "MovedWaypoint", "remaining_path_m"]

_DRIVING = ("armed", "running")


def remaining_path_m(position, waypoints, target: int) -> float:
    """Length of the path from ``position`` (2,) through ``waypoints[target:]`` (N, 2), m."""
    pts = np.vstack([np.asarray(position, dtype=float)[None, :], np.asarray(waypoints, dtype=float)[target:]])
    return float(np.hypot(*np.diff(pts, axis=0).T).sum())


def _positive(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
        raise ValueError(f"{name} must be a positive number, got {value!r}")
    return float(value)


class TimedRendezvous:
    """Every rover at its final waypoint at the same time (module doc).

    speed_mps : the nominal speed the slowest rover drives at; margin : ``T`` is the slowest
    rover's time at the nominal speed times this (room to make up for turns); min_speed_mps,
    max_speed_mps : limits of a scheduled speed; period_s : how often speeds are revised;
    tolerance : a speed is re-sent only when it differs from the last one sent by more than this
    fraction; freeze_s : no revisions in the last seconds (the final approach is at a steady speed).
    """

    def __init__(self, speed_mps: float = 0.25, margin: float = 1.1, min_speed_mps: float = 0.05,
                 max_speed_mps: float = 0.5, period_s: float = 0.2, tolerance: float = 0.001, freeze_s: float = 0.2):
        self.speed_mps = _positive("speed_mps", speed_mps)
        self.margin = _positive("margin", margin)
        self.min_speed_mps = _positive("min_speed_mps", min_speed_mps)
        self.max_speed_mps = _positive("max_speed_mps", max_speed_mps)
        self.period_s = _positive("period_s", period_s)
        self.tolerance = _positive("tolerance", tolerance)
        self.freeze_s = float(freeze_s)
        if self.margin < 1 or self.min_speed_mps > self.speed_mps or self.speed_mps > self.max_speed_mps:
            raise ValueError("need margin ≥ 1 and min_speed_mps ≤ speed_mps ≤ max_speed_mps")
        self.arrival_s: float | None = None
        self._sent: dict[int, float] = {}

    def start(self, view: FleetView) -> list[PlanUpdate]:
        lengths = [remaining_path_m(view.position[i], view.waypoints[i], 0) for i in range(view.rovers.size)]
        self.arrival_s = view.t + self.margin * max(lengths) / self.speed_mps
        return self._schedule(view, lengths, force=True)

    def update(self, view: FleetView) -> list[PlanUpdate]:
        if self.arrival_s is None:  # no start(): schedule from the first view
            return self.start(view)
        if self.arrival_s - view.t < self.freeze_s:
            return []
        lengths = [remaining_path_m(view.position[i], view.waypoints[i], int(view.target[i]))
                   if view.mode[i] in _DRIVING and np.isfinite(view.position[i]).all() else math.nan
                   for i in range(view.rovers.size)]
        return self._schedule(view, lengths, force=False)

    def _schedule(self, view: FleetView, lengths, *, force: bool) -> list[PlanUpdate]:
        left = self.arrival_s - view.t
        out = []
        for i, rid in enumerate(view.rovers):
            if not math.isfinite(lengths[i]):
                continue
            v = min(max(lengths[i] / left, self.min_speed_mps), self.max_speed_mps)
            last = self._sent.get(int(rid))
            if force or last is None or abs(v - last) > self.tolerance * last:
                self._sent[int(rid)] = v
                out.append(PlanUpdate(int(rid), None, speed=v))  # a new speed, the plan and its legs kept
        return out


class LeaderFollower:
    """Followers keep their slots around a leader (module doc).

    leader : the leader's rover id; offsets : {follower id: [ahead, left]} m, the slot in the
    leader's frame; lookahead_m : how far ahead of its slot a follower is sent; gain : speed
    correction per metre of along-track lag, 1/s; speed_mps : the leader's nominal speed (used
    until its estimate is moving); min_speed_mps, max_speed_mps : the followers' speed limits;
    period_s : how often the followers are re-planned."""

    def __init__(self, leader: int, offsets: dict, lookahead_m: float = 0.6, gain: float = 0.5,
                 speed_mps: float = 0.25, min_speed_mps: float = 0.05, max_speed_mps: float = 0.5,
                 period_s: float = 0.2):
        self.leader = int(leader)
        if not isinstance(offsets, dict) or not offsets:
            raise ValueError("offsets must be a table {follower id: [ahead, left]}")
        self.offsets = {int(k): np.asarray(v, dtype=float).reshape(2) for k, v in offsets.items()}
        if self.leader in self.offsets:
            raise ValueError("the leader cannot follow itself")
        self.lookahead_m = _positive("lookahead_m", lookahead_m)
        self.gain = _positive("gain", gain)
        self.speed_mps = _positive("speed_mps", speed_mps)
        self.min_speed_mps = _positive("min_speed_mps", min_speed_mps)
        self.max_speed_mps = _positive("max_speed_mps", max_speed_mps)
        self.period_s = _positive("period_s", period_s)
        self._heading: float | None = None

    def _leader_heading(self, view: FleetView, i: int) -> float:
        # a heading from the velocity is noise once the leader stands: keep the last one seen moving
        if view.mode[i] == "running" and np.hypot(*view.velocity[i]) > 0.5 * self.speed_mps \
                or self._heading is None:
            self._heading = float(view.heading[i])
        return self._heading

    def slots(self, view: FleetView) -> dict[int, np.ndarray]:
        """Each follower's slot now (2,), m, from the leader's estimate."""
        i = view.index(self.leader)
        h = self._leader_heading(view, i)
        c, s = math.cos(h), math.sin(h)
        rot = np.array([[c, -s], [s, c]])
        return {f: view.position[i] + rot @ off for f, off in self.offsets.items()}

    def update(self, view: FleetView) -> list[PlanUpdate]:
        i = view.index(self.leader)
        if view.mode[i] not in ("running", "finished") or not np.isfinite(view.position[i]).all():
            return []
        slots = self.slots(view)
        heading = np.array([math.cos(self._heading), math.sin(self._heading)])
        leader_v = float(np.hypot(*view.velocity[i])) if view.mode[i] == "running" else 0.0
        out = []
        for f, slot in slots.items():
            j = view.index(f)
            if view.mode[j] not in _DRIVING + ("finished",) or not np.isfinite(view.position[j]).all():
                continue
            lag = float(np.dot(slot - view.position[j], heading))  # > 0: behind its slot
            if view.mode[i] == "finished" and math.hypot(*(slot - view.position[j])) < 0.15:
                continue  # the leader stopped and the follower is in its slot: let it stand
            v = min(max(leader_v + self.gain * lag, self.min_speed_mps), self.max_speed_mps)
            goal = slot + (self.lookahead_m if view.mode[i] == "running" else 0.0) * heading
            out.append(PlanUpdate(f, goal[None, :], speed=v))
        return out


class ConsensusRendezvous:
    """Gather without a given meeting point (module doc).

    gain : the consensus step, the fraction of the way to the others' average a rover is sent
    each period (0 < gain ≤ 1); spacing_m : a rover stops this far short of the average (the party
    gathers around it, not on one point); done_m : once every rover is within this distance of
    the average, no more plans are sent; speed_mps : the rovers' speed; period_s."""

    def __init__(self, gain: float = 1.0, spacing_m: float = 0.6, done_m: float = 0.8, speed_mps: float = 0.25,
                 period_s: float = 1.0):
        self.gain = _positive("gain", gain)
        if self.gain > 1:
            raise ValueError(f"gain must be in (0, 1], got {gain!r}")
        self.spacing_m = _positive("spacing_m", spacing_m)
        self.done_m = _positive("done_m", done_m)
        self.speed_mps = _positive("speed_mps", speed_mps)
        self.period_s = _positive("period_s", period_s)
        self.gathered = False

    def start(self, view: FleetView) -> list[PlanUpdate]:
        return self.update(view)

    def update(self, view: FleetView) -> list[PlanUpdate]:
        ok = np.isfinite(view.position).all(axis=1)
        if self.gathered or ok.sum() < 2:
            return []
        centre = view.position[ok].mean(axis=0)
        if (np.hypot(*(view.position[ok] - centre).T) <= self.done_m).all():
            self.gathered = True
            return []
        out = []
        n = ok.sum()
        for i, rid in enumerate(view.rovers):
            if not ok[i]:
                continue
            others = (view.position[ok].sum(axis=0) - view.position[i]) / (n - 1)
            aim = view.position[i] + self.gain * (others - view.position[i])
            away = view.position[i] - centre
            dist = float(np.hypot(*away))
            if dist <= self.spacing_m:
                continue
            # stop short of the average, on the rover's own side of it
            stop = centre + self.spacing_m * away / dist
            goal = aim if np.hypot(*(aim - centre)) > self.spacing_m else stop
            out.append(PlanUpdate(int(rid), goal[None, :], speed=self.speed_mps))
        return out


class MovedWaypoint:
    """At ``at_s`` rover ``rover``'s final waypoint moves by ``shift_m`` [dx, dy] m; it drives the
    rest of its plan to the moved point (module doc)."""

    def __init__(self, rover: int, at_s: float, shift_m, period_s: float = 0.5):
        self.rover = int(rover)
        self.at_s = _positive("at_s", at_s)
        self.shift = np.asarray(shift_m, dtype=float).reshape(2)
        if not np.isfinite(self.shift).all():
            raise ValueError("shift_m must be two finite numbers")
        self.period_s = _positive("period_s", period_s)
        self.done = False

    def update(self, view: FleetView) -> list[PlanUpdate]:
        if self.done or view.t < self.at_s:
            return []
        i = view.index(self.rover)
        if view.mode[i] != "running":
            return []
        self.done = True
        wp = np.array(view.waypoints[i][int(view.target[i]):], dtype=float)
        wp[-1] += self.shift
        return [PlanUpdate(self.rover, wp)]
