"""Metrics of a run, computed from its log (:func:`roverbed.runlog.read_log`), never from the
running system — so a recorded real run gets the same numbers as a simulated one.

Inputs used (fields by their names in :mod:`roverbed.runlog.schema`): ``/rover/plan``
(``waypoints``, ``count``, ``start_x``, ``start_y``), ``/rover/truth`` (per-rover ``time``, ``x``,
``y``; a real run without truth may pass ``source="/rover/estimate"``) and ``/rover/command``
(per-rover ``time``, ``target``, ``done``: which leg each rover was on, and when it arrived).

Definitions, per rover (positions are the ``source`` track; after arrival the rover is stopped and
its samples are not part of the leg statistics):

* cross-track ``d``: signed distance (positive left) from the leg the rover was on at that time —
  from its start to waypoint 0, then from waypoint j−1 to waypoint j (eq. 2.25–2.28); the leg is
  the one of the latest command at or before the sample;
* ``settling_time_s``: for each leg, the time from the leg's first sample to the last sample with
  ``|d| > band`` (``band_m``, default 0.01 m); the rover's value is the largest over its legs, NaN
  if it was still outside the band at a leg's end (it never settled);
* ``settling_time_2pct_s``, ``settling_time_5pct_s``: the same with a band relative to the response,
  2 % and 5 % of the leg's peak ``|d|`` (:data:`SETTLING_FRACTIONS`) — the leg's initial offset
  when the response starts at its largest, as a sideways step's does; a leg that starts on its line
  with a heading offset (the line transients) peaks a little later, and the band is of that peak;
* ``overshoot_m``: per leg, the smaller of the largest excursions to the left and to the right
  (``min(max d⁺, max d⁻)``: how far the rover crossed to the other side of its largest excursion);
  the largest over the legs;
* ``crosstrack_rms_m``, ``crosstrack_max_m``: RMS and maximum of ``|d|`` until arrival;
* ``closure_error_m``: distance from the last position to the final waypoint;
* ``mean_speed_mps``: distance travelled until arrival (or the end) over the time it took, from the
  start (t = 0; a live run's samples during the lead before it are not counted) or the rover's first
  sample if later;
* ``arrival_time_s``: first command with the plan done (NaN: never). With the ground-track law's
  passing rule (the thesis's: a waypoint is passed where the rover crosses the line through it
  square to its leg) a rover pushed far off its way — by the collision avoidance — is done where
  it crosses that line, metres from its goal; hence also
* ``reached_time_s``: the first sample of the track within ``reach_m`` (default
  :data:`DEFAULT_REACH_M`, three times the shipped acceptance radius) of the final waypoint (NaN:
  never; a re-planned rover's newest plan's, at any time).

For a vehicle that leaves the floor (its ``/rover/truth`` carries ``z``), per rover, against the
altitude set point ``h`` (``altitude_m`` of :func:`run_metrics`; by default the ``altitude_m`` of
the rover's control law's params — its ``[[rover]] controller`` table's, else the
``[controller]``'s — as the blimp's law names it; NaN when there is none):

* ``altitude_settling_time_s``: from the rover's first sample to its last with ``|z − h|`` above
  the band (``altitude_band_m``, default 0.01 m, as the cross-track's); NaN if it is outside the
  band at the end (it never settled);
* ``altitude_rms_m``: RMS of ``z − h`` once settled — over the samples after that last one outside
  the band, the hold after arrival included; NaN if it never settled.

A planar run's metrics have no altitude entries (its log has no ``z``).

Re-planned rovers (``/planner/update``: a planner's or an operator's new plan at a time): each
revision's legs count on from the previous ones, its first leg from where the rover was at the
re-plan; the final waypoint is the newest plan's last, the arrival the first done command after
the newest re-plan.

Between rovers (two or more): ``miss_distance_m``, at the meeting time (the last arrival, or the
end of the run if a rover never arrives) the largest distance between a rover and the point it
was sent to (its final waypoint) — how far the party missed its rendezvous; ``arrival_spread_s``,
the latest minus the earliest arrival (NaN if one never arrived).

Separations and contacts (two or more rovers; :func:`separation_metrics`), from ``/rover/truth``
alone so that a simulated and a live run are measured alike. Each rover's truth samples are
interpolated linearly to the truth messages' times ``t`` (the rovers are sampled at their own
phases; this puts them at one instant; a rover is left out before its first and after its last
sample). Footprints: the plan's ``footprint_radius_m`` per rover (absent — a log from before
footprints, or from a base that does not write them: the P3-AT's,
:data:`roverbed.vehicles.DEFAULT_FOOTPRINT_RADIUS_M`).

* ``min_separation_m`` (in ``fleet``, and per pair): the smallest distance between two rovers'
  *centres* over the run — not the gap between their bodies: two P3-ATs touch when it falls
  below the sum of their footprint radii (0.71 m);
* ``collisions``: how many times two footprints came to overlap (centre distance below the sum of
  the radii), each entry into contact counted once, however long it lasts;
* ``pairs``: per pair ``"a-b"`` (ids, a < b) that came within ``near_m`` (default 0.5 m) of
  touching, its ``min_separation_m``, ``collisions`` and ``contact_distance_m``; pairs that stayed
  farther apart are not listed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._validate import InputError
from ..avoidance.contacts import close_pairs, nearest_separation
from ..runlog import RunLog
from ..runlog.schema import COMMAND, PLAN, RUN, TRUTH
from ..vehicles import DEFAULT_FOOTPRINT_RADIUS_M

PLANNER_UPDATE = "/planner/update"

__all__ = ["Track", "extract_track", "settling_times", "rover_metrics", "fleet_metrics", "altitude_metrics", "altitude_set_point",
           "is_rendezvous", "run_metrics", "separation_metrics", "circle_velocity_lag", "footprint_radii", "DEFAULT_BAND_M", "SETTLING_FRACTIONS", "DEFAULT_ALTITUDE_BAND_M",
           "DEFAULT_NEAR_M"]

DEFAULT_BAND_M = 0.01
"""Settling band on the cross-track error, m."""

SETTLING_FRACTIONS = (0.02, 0.05)
"""Relative settling bands: fractions of each leg's peak cross-track error (``settling_time_2pct_s``,
``settling_time_5pct_s``)."""

DEFAULT_ALTITUDE_BAND_M = 0.01
"""Settling band on the altitude error, m."""

DEFAULT_REACH_M = 0.3
"""A rover has reached its final waypoint once its track came within this of it, m."""

DEFAULT_NEAR_M = 0.5
"""A pair is listed in ``pairs`` when its footprints came within this of touching, m."""


@dataclass(frozen=True)
class Track:
    """A run's track as the metrics see it: ``time`` (K, R) s (NaN: no sample), ``position``
    (K, R, 2), ``leg`` (K, R) int index of the leg in force, ``moving`` (K, R) bool (before arrival),
    ``cross_track`` (K, R) m, ``arrival_time_s`` (R,), ``waypoints`` (R, W, 2), ``count`` (R,),
    ``start`` (R, 2), ``ids`` (R,)."""

    time: np.ndarray
    position: np.ndarray
    leg: np.ndarray
    moving: np.ndarray
    cross_track: np.ndarray
    arrival_time_s: np.ndarray
    waypoints: np.ndarray
    count: np.ndarray
    start: np.ndarray
    ids: np.ndarray


def _ffill_index(valid: np.ndarray) -> np.ndarray:
    """(K, R) index of the latest valid row at or before each row (−1: none yet)."""
    idx = np.where(valid, np.arange(valid.shape[0])[:, None], -1)
    return np.maximum.accumulate(idx, axis=0)


def _latest_at(times: np.ndarray, query: np.ndarray) -> np.ndarray:
    """For each rover (column), the row of ``times`` (K2, R; NaN: none, non-decreasing where valid)
    whose time is the latest at or before ``query`` (K, R). Returns (K, R) int, −1 where none."""
    k2, r = times.shape
    valid = np.isfinite(times)
    last = _ffill_index(valid)
    t_ff = np.where(last >= 0, np.take_along_axis(times, np.maximum(last, 0), axis=0), -np.inf)
    # one sorted key per (rover, row): rover offsets keep the columns apart in a single search
    span = np.nanmax(np.abs(np.concatenate([times[valid], query[np.isfinite(query)], [1.0]]))) * 4 + 1
    off = np.arange(r) * span
    keys = np.where(np.isfinite(t_ff), t_ff, -span / 2) + off              # (K2, R), non-decreasing per column
    flat = keys.T.ravel()
    q = np.where(np.isfinite(query), query, -span / 2) + off
    pos = np.searchsorted(flat, q.ravel(), side="right").reshape(q.shape) - 1 - np.arange(r) * k2
    pos = np.where(pos >= 0, pos, -1)
    found = np.take_along_axis(t_ff, np.maximum(pos, 0), axis=0)
    row = np.take_along_axis(last, np.maximum(pos, 0), axis=0)  # the valid row behind a forward-filled one
    return np.where((pos >= 0) & np.isfinite(found) & (found <= np.where(np.isfinite(query), query, -np.inf)),
                    row, -1)


def _plan_updates(log: RunLog, ids: np.ndarray) -> dict[int, list[tuple[float, np.ndarray]]]:
    """The re-plans of ``/planner/update``: per rover column, (time s, waypoints (N, 2)) in time order."""
    col = {int(i): j for j, i in enumerate(ids)}
    out: dict[int, list] = {}
    for m in log.messages.get(PLANNER_UPDATE, []):
        j = col.get(int(m["rover"]))
        wp = np.asarray(m["waypoints"], dtype=float).reshape(-1, 2)
        if j is not None and wp.shape[0] >= 1:
            out.setdefault(j, []).append((float(m["t"]), wp))
    for lst in out.values():
        lst.sort(key=lambda x: x[0])
    return out


def _replanned_legs(updates, time, pos, target, leg, origin, end, wp, count, arrival, cm):
    """Legs, final plans and arrivals of re-planned rovers: each revision's legs follow the last
    ones (leg numbers go on counting), its first leg from where the rover was at the re-plan (the
    track's latest sample then), its arrival the first done command after its last re-plan."""
    k, r = time.shape
    plans = [[(-np.inf, wp[j, :count[j]])] for j in range(r)]
    for j, lst in updates.items():
        plans[j].extend(lst)
    w = max(p[-1][1].shape[0] for p in plans)
    final = np.zeros((r, w, 2))
    final_count = np.zeros(r, dtype=np.int64)
    leg, origin, end, arrival = leg.copy(), origin.copy(), end.copy(), arrival.copy()
    for j, revs in enumerate(plans):
        last_wp = revs[-1][1]
        final[j, :len(last_wp)] = last_wp
        final[j, len(last_wp):] = last_wp[-1]
        final_count[j] = len(last_wp)
        if len(revs) == 1:
            continue
        offset = int(count[j])
        for (t_from, rwp), nxt in zip(revs[1:], revs[2:] + [(np.inf, None)]):
            rows = (time[:, j] >= t_from) & (time[:, j] < nxt[0])
            before = np.flatnonzero(np.isfinite(time[:, j]) & (time[:, j] <= t_from))
            here = pos[before[-1], j] if before.size else rwp[0]
            tg = np.clip(target[rows, j].astype(np.int64), 0, len(rwp) - 1)
            leg[rows, j] = offset + tg
            end[rows, j] = rwp[tg]
            origin[rows, j] = np.where((tg == 0)[:, None], here, rwp[np.maximum(tg - 1, 0)])
            offset += len(rwp)
        if cm is not None:
            t_last = revs[-1][0]
            done = (np.nan_to_num(cm["done"][:, j], nan=0.0) > 0.5) & (cm["time"][:, j] >= t_last)
            arrival[j] = cm["time"][np.argmax(done), j] if done.any() else np.nan
    return leg, origin, end, final, final_count, arrival


def extract_track(log: RunLog, *, source: str = TRUTH.name) -> Track:
    """The :class:`Track` of every rover in ``log`` (see the module doc)."""
    if not isinstance(log, RunLog):
        raise TypeError(f"`log` must be a RunLog (from read_log), got {type(log).__name__}")
    if not log.messages.get(PLAN.name):
        raise InputError(f"{log.path}: no {PLAN.name} message: the metrics need the plan")
    plan = {k: v[0] for k, v in log.table(PLAN, ["rover", "waypoints", "count", "start_x", "start_y"]).items()}
    ids = plan["rover"]
    wp = plan["waypoints"]
    count = plan["count"].astype(np.int64)
    start = np.stack([plan["start_x"], plan["start_y"]], axis=1)
    tr = log.table(source, ["rover", "time", "x", "y"])
    if tr["rover"].shape[1] != ids.size or not (tr["rover"] == ids).all():
        raise InputError(f"{log.path}: {source} does not carry the plan's rovers")
    time = tr["time"]
    pos = np.stack([tr["x"], tr["y"]], axis=-1)
    r = ids.size
    if COMMAND.name in log.messages:
        cm = log.table(COMMAND, ["time", "target", "done"])
        row = _latest_at(cm["time"], time)
        target = np.take_along_axis(cm["target"], np.maximum(row, 0), axis=0)
        target = np.where(row >= 0, target, 0.0)
        cdone = np.nan_to_num(cm["done"], nan=0.0) > 0.5
        first = np.where(cdone.any(axis=0), np.argmax(cdone, axis=0), -1)
        arrival = np.where(first >= 0, cm["time"][np.maximum(first, 0), np.arange(r)], np.nan)
    else:
        target = np.zeros(time.shape)
        arrival = np.full(r, np.nan)
    leg = np.clip(np.nan_to_num(target, nan=0.0).astype(np.int64), 0, np.maximum(count - 1, 0)[None, :])
    # leg geometry: origin = start (leg 0) or waypoint leg−1; end = waypoint leg
    cols = np.broadcast_to(np.arange(r), leg.shape)
    end = wp[cols, leg]
    origin = np.where((leg == 0)[..., None], start[None, :, :], wp[cols, np.maximum(leg - 1, 0)])
    updates = _plan_updates(log, ids)
    if updates:
        target = np.where(np.isfinite(target), target, 0.0)
        leg, origin, end, wp, count, arrival = _replanned_legs(updates, time, pos, target, leg, origin, end, wp,
                                                               count, arrival, cm if COMMAND.name in log.messages
                                                               else None)
    u = end - origin
    n = np.hypot(u[..., 0], u[..., 1])
    u = np.divide(u, n[..., None], out=np.zeros_like(u), where=n[..., None] > 1e-12)
    rel = pos - origin
    d = u[..., 0] * rel[..., 1] - u[..., 1] * rel[..., 0]
    ok = np.isfinite(time) & np.isfinite(pos).all(axis=-1)
    moving = ok & ~(time >= np.where(np.isfinite(arrival), arrival, np.inf)[None, :])
    return Track(time, pos, leg, moving, np.where(ok, d, np.nan), arrival, wp, count, start, ids)


def settling_times(track: Track, *, bands_m=(DEFAULT_BAND_M,), fractions=SETTLING_FRACTIONS) -> dict[str, np.ndarray]:
    """Settling time per rover (R,) at each definition (module doc): an absolute band per entry of
    ``bands_m`` (m; key ``"1 cm"``) and a band relative to each leg's peak ``|d|`` per entry of
    ``fractions`` (key ``"2 %"``). NaN: never settled on a leg, or no leg."""
    for b in bands_m:
        if not (np.isfinite(b) and b > 0):
            raise ValueError(f"`bands_m` must hold positive numbers, got {b!r}")
    for f in fractions:
        if not (np.isfinite(f) and 0 < f < 1):
            raise ValueError(f"`fractions` must hold numbers in (0, 1), got {f!r}")
    k, r = track.time.shape
    m = track.moving
    ad = np.abs(np.where(m, track.cross_track, 0.0))
    n_legs = max(int(track.count.max()), int(track.leg.max(initial=0)) + 1)
    col = np.broadcast_to(np.arange(r), (k, r))[m]
    lg = track.leg[m]
    tm = track.time[m]
    leg_start = np.full((r, n_legs), np.inf)
    np.minimum.at(leg_start, (col, lg), tm)
    leg_last = np.full((r, n_legs), -np.inf)
    np.maximum.at(leg_last, (col, lg), tm)
    used = np.isfinite(leg_start)
    peak = np.zeros((r, n_legs))
    np.maximum.at(peak, (col, lg), ad[m])

    def settling(band: np.ndarray) -> np.ndarray:
        # band (r, n_legs): per leg, the time from its first sample to its last outside the band
        out_t = np.where(ad[m] > band[col, lg], tm, -np.inf)
        last_out = np.full((r, n_legs), -np.inf)
        np.maximum.at(last_out, (col, lg), out_t)
        never_settled = used & (last_out >= leg_last) & np.isfinite(last_out)
        settle = np.where(used & np.isfinite(last_out), last_out - leg_start, 0.0)
        value = np.where(never_settled.any(axis=1), np.nan,
                         np.max(np.where(used, settle, -np.inf), axis=1, initial=-np.inf))
        return np.where(used.any(axis=1), value, np.nan)

    out = {f"{b * 100:g} cm": settling(np.full((r, n_legs), float(b))) for b in bands_m}
    out.update({f"{f * 100:g} %": settling(f * peak) for f in fractions})
    return out


def rover_metrics(track: Track, *, band_m: float = DEFAULT_BAND_M, reach_m: float = DEFAULT_REACH_M
                  ) -> dict[str, np.ndarray]:
    """Per-rover metrics (module doc), each an array (R,)."""
    if not (np.isfinite(band_m) and band_m > 0):
        raise ValueError(f"`band_m` must be a positive number, got {band_m!r}")
    if not (np.isfinite(reach_m) and reach_m > 0):
        raise ValueError(f"`reach_m` must be a positive number, got {reach_m!r}")
    k, r = track.time.shape
    m = track.moving
    d = np.where(m, track.cross_track, 0.0)
    ad = np.abs(d)
    n_legs = max(int(track.count.max()), int(track.leg.max(initial=0)) + 1)
    col = np.broadcast_to(np.arange(r), (k, r))[m]
    lg = track.leg[m]
    sett = settling_times(track, bands_m=(band_m,))
    settled = {"settling_time_s": sett[f"{band_m * 100:g} cm"]}
    settled.update({f"settling_time_{f * 100:g}pct_s": sett[f"{f * 100:g} %"] for f in SETTLING_FRACTIONS})
    pos_ex = np.zeros((r, n_legs))
    neg_ex = np.zeros((r, n_legs))
    np.maximum.at(pos_ex, (col, lg), np.maximum(d[m], 0.0))
    np.maximum.at(neg_ex, (col, lg), np.maximum(-d[m], 0.0))
    overshoot = np.minimum(pos_ex, neg_ex).max(axis=1)
    nm = m.sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        rms = np.sqrt((d * d).sum(axis=0) / nm)
    cmax = np.where(nm > 0, ad.max(axis=0), np.nan)
    # last valid position, and distance travelled while moving
    ok = np.isfinite(track.position).all(axis=-1) & np.isfinite(track.time)
    last_row = np.where(ok.any(axis=0), k - 1 - np.argmax(ok[::-1], axis=0), 0)
    final = track.position[last_row, np.arange(r)]
    final_wp = track.waypoints[np.arange(r), track.count - 1]
    closure = np.hypot(*(final - final_wp).T)
    p = np.where(ok[..., None], track.position, np.nan)
    step = np.hypot(*np.diff(p, axis=0).transpose(2, 0, 1))
    travel_mask = m[1:] | (m[:-1] & ok[1:])
    dist = np.where(travel_mask & np.isfinite(step), step, 0.0).sum(axis=0)
    seen = ok.any(axis=0)  # a rover that never reported (a live run's dead rover) gets NaN, not a warning
    t_ok = np.where(ok[:, seen], track.time[:, seen], np.nan)
    t0, t_last = np.full(r, np.nan), np.full(r, np.nan)
    if seen.any():
        t0[seen], t_last[seen] = np.maximum(np.nanmin(t_ok, axis=0), 0.0), np.nanmax(t_ok, axis=0)
    t_end = np.where(np.isfinite(track.arrival_time_s), track.arrival_time_s, t_last)
    with np.errstate(invalid="ignore", divide="ignore"):
        speed = dist / (t_end - t0)
    near = ok & (np.hypot(*(track.position - final_wp[None]).transpose(2, 0, 1)) <= reach_m)
    first = np.argmax(near, axis=0)
    reached = np.where(near.any(axis=0), track.time[first, np.arange(r)], np.nan)
    return {**settled, "overshoot_m": overshoot, "crosstrack_rms_m": rms,
            "crosstrack_max_m": cmax, "closure_error_m": closure, "mean_speed_mps": speed,
            "arrival_time_s": track.arrival_time_s, "reached_time_s": reached}


def fleet_metrics(track: Track) -> dict[str, float]:
    """Metrics between rovers: ``miss_distance_m`` and ``arrival_spread_s`` (module doc); NaN for
    a single rover."""
    r = track.ids.size
    if r < 2:
        return {"miss_distance_m": float("nan"), "arrival_spread_s": float("nan")}
    arr = track.arrival_time_s
    ok = np.isfinite(track.position).all(axis=-1) & np.isfinite(track.time)
    t_meet = float(np.nanmax(arr)) if np.isfinite(arr).all() else float(np.nanmax(np.where(ok, track.time, np.nan)))
    before = ok & (track.time <= t_meet + 1e-9)
    k = track.time.shape[0]
    row = np.where(before.any(axis=0), k - 1 - np.argmax(before[::-1], axis=0), 0)
    where = track.position[row, np.arange(r)]
    goal = track.waypoints[np.arange(r), track.count - 1]
    miss = float(np.hypot(*(where - goal).T).max())
    spread = float(arr.max() - arr.min()) if np.isfinite(arr).all() else float("nan")
    return {"miss_distance_m": miss, "arrival_spread_s": spread}


def is_rendezvous(log: RunLog) -> bool:
    """True when the run's mission says its rovers are sent to meet (``rendezvous = true`` in
    ``/run``'s scenario text): only then are ``miss_distance_m`` and ``arrival_spread_s`` figures of
    the mission rather than numbers of two unrelated paths."""
    import tomllib

    run = (log.messages.get(RUN.name) or [{}])[0]
    try:
        data = tomllib.loads(run.get("scenario") or "")
    except tomllib.TOMLDecodeError:
        return False
    return data.get("rendezvous") is True


def altitude_set_point(log: RunLog) -> np.ndarray:
    """The altitude each rover's control law held, (R,) in the run's rover order: ``altitude_m``
    of its ``[[rover]] controller`` table's params, else of the ``[controller]``'s (in ``/run``'s
    scenario text); NaN where it names none."""
    import tomllib

    run = (log.messages.get(RUN.name) or [{}])[0]
    try:
        data = tomllib.loads(run.get("scenario") or "")
    except tomllib.TOMLDecodeError:
        data = {}

    def of(table) -> float:
        params = table.get("params") if isinstance(table, dict) else None
        value = params.get("altitude_m") if isinstance(params, dict) else None
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        return float(value) if ok else float("nan")

    rovers = data.get("rover") if isinstance(data.get("rover"), list) else []
    count = len(log.messages[PLAN.name][0]["rover"]) if log.messages.get(PLAN.name) else len(rovers)
    mission = of(data.get("controller"))
    own = [r.get("controller") if isinstance(r, dict) else None for r in rovers] + [None] * count
    return np.array([mission if own[i] is None else of(own[i]) for i in range(count)])


def altitude_metrics(log: RunLog, altitude_m: float | None = None, *,
                     band_m: float = DEFAULT_ALTITUDE_BAND_M) -> dict[str, np.ndarray] | None:
    """``altitude_settling_time_s`` and ``altitude_rms_m`` per rover, each (R,), against the set
    point ``altitude_m`` (one for every rover, or (R,); default :func:`altitude_set_point`; module
    doc); None when the log's truth
    has no ``z`` (a planar vehicle, or a log from before altitudes were recorded)."""
    msgs = log.messages.get(TRUTH.name) or []
    if not msgs or not all("z" in m for m in msgs):
        return None
    if not (np.isfinite(band_m) and band_m > 0):
        raise ValueError(f"`band_m` must be a positive number, got {band_m!r}")
    h = altitude_set_point(log) if altitude_m is None else np.asarray(altitude_m, dtype=float)
    tr = log.table(TRUTH, ["time", "z"])
    t = tr["time"]
    err = tr["z"] - h                                           # (K, R); NaN: no sample (or no set point)
    seen = np.isfinite(err) & np.isfinite(t)
    k, r = err.shape
    rows = np.arange(k)[:, None]
    last_seen = np.where(seen.any(axis=0), np.max(np.where(seen, rows, -1), axis=0), -1)
    outside = seen & ~(np.abs(np.where(seen, err, 0.0)) <= band_m)
    last_out = np.max(np.where(outside, rows, -1), axis=0)      # −1: never outside
    settled = seen.any(axis=0) & (last_out < last_seen)
    cols = np.arange(r)
    first_t = np.where(seen.any(axis=0), t[np.argmax(seen, axis=0), cols], np.nan)
    t_out = np.where(last_out >= 0, t[np.maximum(last_out, 0), cols], first_t)
    after = seen & (rows > last_out[None, :])
    n = after.sum(axis=0)
    e = np.where(after, err, 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        rms = np.sqrt((e * e).sum(axis=0) / n)
    return {"altitude_settling_time_s": np.where(settled, t_out - first_t, np.nan),
            "altitude_rms_m": np.where(settled, rms, np.nan)}


def footprint_radii(log: RunLog) -> np.ndarray:
    """Each rover's footprint radius, (R,) m in the plan's rover order: the plan's
    ``footprint_radius_m``, else the P3-AT's (module doc)."""
    if not log.messages.get(PLAN.name):
        raise InputError(f"{log.path}: no {PLAN.name} message: the metrics need the plan")
    plan = log.messages[PLAN.name][0]
    r = len(plan["rover"])
    given = plan.get("footprint_radius_m")
    radius = np.full(r, DEFAULT_FOOTPRINT_RADIUS_M) if given is None else \
        np.array([DEFAULT_FOOTPRINT_RADIUS_M if v is None else float(v) for v in given])
    if radius.shape != (r,) or not (np.isfinite(radius).all() and (radius >= 0).all()):
        raise InputError(f"{log.path}: {PLAN.name}: footprint_radius_m must be one non-negative number per rover")
    return radius


def _common_time_positions(log: RunLog, source: str) -> tuple[np.ndarray, np.ndarray]:
    """``(t (K,), position (K, R, 2))``: each rover's track interpolated linearly to the messages'
    times (NaN outside its samples)."""
    tr = log.table(source, ["time", "x", "y"])
    grid = tr["t"]
    time, x, y = tr["time"], tr["x"], tr["y"]
    pos = np.full(time.shape + (2,), np.nan)
    for j in range(time.shape[1]):   # one interpolation per rover: R calls, not R² pairs
        ok = np.isfinite(time[:, j]) & np.isfinite(x[:, j]) & np.isfinite(y[:, j])
        if not ok.any():
            continue
        tj = time[ok, j]
        order = np.argsort(tj, kind="stable")
        tj = tj[order]
        inside = (grid >= tj[0]) & (grid <= tj[-1])
        pos[inside, j, 0] = np.interp(grid[inside], tj, x[ok, j][order])
        pos[inside, j, 1] = np.interp(grid[inside], tj, y[ok, j][order])
    return grid, pos


def separation_metrics(log: RunLog, *, source: str = TRUTH.name, near_m: float = DEFAULT_NEAR_M) -> dict:
    """``{"min_separation_m", "collisions", "pairs": {"a-b": {...}}}`` of a run (module doc); for a
    single rover ``min_separation_m`` NaN, ``collisions`` 0 and no pairs."""
    if not (np.isfinite(near_m) and near_m >= 0):
        raise ValueError(f"`near_m` must be a non-negative number, got {near_m!r}")
    radius = footprint_radii(log)
    ids = np.asarray(log.messages[PLAN.name][0]["rover"], dtype=np.int64)
    if ids.size < 2:
        return {"min_separation_m": float("nan"), "collisions": 0, "pairs": {}}
    tr_ids = np.asarray(log.messages[source][0]["rover"], dtype=np.int64) if log.messages.get(source) else None
    if tr_ids is None or tr_ids.shape != ids.shape or not (tr_ids == ids).all():
        raise InputError(f"{log.path}: {source} does not carry the plan's rovers")
    _, pos = _common_time_positions(log, source)
    rows, ii, jj, dd = [], [], [], []
    nearest = np.inf
    for k in range(pos.shape[0]):    # one search per instant (a k-d tree for the nearest, cells for the pairs)
        nearest = min(nearest, nearest_separation(pos[k]))
        i, j, d = close_pairs(pos[k], radius, near_m)
        rows.append(np.full(i.size, k))
        ii.append(i)
        jj.append(j)
        dd.append(d)
    row, i, j, d = (np.concatenate(a) for a in (rows, ii, jj, dd))
    contact = d < radius[i] + radius[j]
    key = i * ids.size + j
    order = np.lexsort((row, key))                  # by pair, then by instant
    row, i, j, d, contact, key = row[order], i[order], j[order], d[order], contact[order], key[order]
    prev_same = np.r_[False, (key[1:] == key[:-1]) & (row[1:] == row[:-1] + 1)]
    prev_contact = np.r_[False, contact[:-1]] & prev_same
    entry = contact & ~prev_contact
    pairs = {}
    if key.size:   # each pair's run of instants: its closest, its entries into contact (reduced at once)
        starts = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
        a, b = i[starts], j[starts]
        lo, hi = np.minimum(ids[a], ids[b]).tolist(), np.maximum(ids[a], ids[b]).tolist()
        closest = np.minimum.reduceat(d, starts).tolist()
        entries = np.add.reduceat(entry.astype(np.int64), starts).tolist()
        reach = (radius[a] + radius[b]).tolist()
        pairs = {f"{ia}-{ib}": {"min_separation_m": m, "collisions": c, "contact_distance_m": r}
                 for ia, ib, m, c, r in zip(lo, hi, closest, entries, reach)}
    return {"min_separation_m": float(nearest) if np.isfinite(nearest) else float("nan"),
            "collisions": int(entry.sum()), "pairs": dict(sorted(pairs.items()))}


def run_metrics(log: RunLog, *, band_m: float = DEFAULT_BAND_M, source: str = TRUTH.name,
                altitude_m=None) -> dict:
    """All metrics of a run: ``{"rovers": {id: {metric: value}}, "fleet": {...}, "pairs": {...},
    "settling_band_m": band, "rendezvous": bool}`` (``rendezvous``: :func:`is_rendezvous`); with the
    altitude metrics when the truth has ``z`` (against ``altitude_m``, default the run's set point:
    :func:`altitude_metrics`); ``fleet`` holds
    :func:`fleet_metrics` and the separations of :func:`separation_metrics` (``min_separation_m``,
    ``collisions``), ``pairs`` the pairs that came close. A log the simulator decimated
    (``[record] every`` N > 1: ``/run``'s ``record_every``) adds ``record_every``: its metrics are
    of the samples it holds, one in N windows — settling and arrival times are then known to N
    sensor periods, maxima and the separations between samples may be missed (``/rover/contact``
    is still written every window)."""
    track = extract_track(log, source=source)
    per = rover_metrics(track, band_m=band_m)
    alt = altitude_metrics(log, altitude_m)
    if alt is not None:
        per.update(alt)
    rovers = {str(int(i)): {k: float(v[j]) for k, v in per.items()} for j, i in enumerate(track.ids)}
    sep = separation_metrics(log, source=source)
    fleet = fleet_metrics(track)
    fleet.update(min_separation_m=sep["min_separation_m"], collisions=sep["collisions"])
    out = {"rovers": rovers, "fleet": fleet, "pairs": sep["pairs"], "settling_band_m": band_m,
           "rendezvous": is_rendezvous(log)}
    every = (log.messages.get(RUN.name) or [{}])[0].get("record_every")
    if isinstance(every, int) and not isinstance(every, bool) and every > 1:
        out["record_every"] = every
    return out


def _crossings(t: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Zero crossings of one sampled signal: times (linear interpolation) and directions (±1)."""
    a, b = s[:-1], s[1:]
    hit = (np.sign(a) != np.sign(b)) & (a != 0) & np.isfinite(a) & np.isfinite(b)
    i = np.flatnonzero(hit)
    tc = t[i] + (t[i + 1] - t[i]) * a[i] / (a[i] - b[i])
    return tc, np.sign(b[i] - a[i])


def circle_velocity_lag(time, position, velocity) -> np.ndarray:
    """The velocity's lag behind the position on a circle, measured as the thesis did (2.2, Figures
    2-5/2-6): the estimated positions centred on their mean, each axis compared with the velocity
    component in phase with it, from the zero crossings.

    On a circle turning at ω (sign s: counter-clockwise +1), ``x − x̄ ∝ s·v_y`` and
    ``y − ȳ ∝ −s·v_x``; a velocity that lags by τ crosses zero τ after the position does. Each
    position crossing is matched with the nearest velocity crossing of the same direction;
    the lag per axis is the mean of their differences. Uses the estimates alone, no truth.

    time : (R, K) s; position, velocity : (R, K, 2). Returns (R, 2): the lag in x and y, s
    (NaN for a rover with no matched crossing).
    """
    t = np.asarray(time, dtype=float)
    p = np.asarray(position, dtype=float)
    v = np.asarray(velocity, dtype=float)
    if t.ndim != 2 or p.shape != t.shape + (2,) or v.shape != p.shape:
        raise ValueError(f"Expected `time` (R, K) and `position`, `velocity` (R, K, 2), got {t.shape}, "
                         f"{p.shape}, {v.shape}.")
    out = np.full((t.shape[0], 2), np.nan)
    for j in range(t.shape[0]):     # per rover: crossings are ragged
        ok = np.isfinite(t[j]) & np.isfinite(p[j]).all(axis=-1) & np.isfinite(v[j]).all(axis=-1)
        tj, pj, vj = t[j, ok], p[j, ok] - p[j, ok].mean(axis=0), v[j, ok]
        if tj.size < 3:
            continue
        s = np.sign(np.mean(pj[:, 0] * vj[:, 1] - pj[:, 1] * vj[:, 0]))
        for axis, ref in ((0, s * vj[:, 1]), (1, -s * vj[:, 0])):
            tp, dp = _crossings(tj, pj[:, axis])
            tv, dv = _crossings(tj, ref)
            lags = []
            for tc, dc in zip(tp, dp):
                same = tv[dv == dc]
                if same.size:
                    lags.append(same[np.argmin(np.abs(same - tc))] - tc)
            if lags:
                out[j, axis] = float(np.mean(lags))
    return out
