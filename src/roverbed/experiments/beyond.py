"""The demo's experiments beyond the thesis: missions with planners at the base, vehicles of other
kinds — each a shipped mission run in the lockstep simulator, measured from its log.

* ``rendezvous_timed`` — the thesis's rendezvous paths with the speeds scheduled by a planner so
  that the rovers arrive together (:class:`roverbed.examples.planners.TimedRendezvous`); its
  arrival spread beside the thesis's own rendezvous in both configurations (the rows of the
  rendezvous experiment).
* ``rendezvous4_timed`` — four rovers, paths of different lengths, the same planner.
* ``formation_leader`` — leader–follower formation keeping: slot error from the true poses.
* ``consensus_meet`` — gathering without a given meeting point: the party's spread and when it
  gathered.
* ``octagon_moved`` — the octagon with its final waypoint moved mid-run: closure to the new point.
* ``blimp_square`` — another vehicle type (thesis 4.2.3): a blimp (:mod:`roverbed.examples.blimp`)
  flying a square at 1.5 m through the iGPS and the onboard filter; its arrival and altitude hold.
* ``blimp_escort`` — a mixed fleet: the blimp between two P3-ATs, each with its own vehicle and law.
"""

from __future__ import annotations

import math
from pathlib import Path

from .._output import Output
from ..analysis.metrics import run_metrics
from ..analysis.report import Section
from ..runlog import read_log

__all__ = ["BEYOND", "beyond_from_logs"]

BEYOND = {
    "rendezvous_timed": ("Time-coordinated rendezvous", "beyond the thesis (its Figure 3-9's paths)"),
    "rendezvous4_timed": ("Four-rover time-coordinated rendezvous", "beyond the thesis"),
    "formation_leader": ("Leader–follower formation", "beyond the thesis"),
    "consensus_meet": ("Consensus rendezvous, no meeting point given", "beyond the thesis"),
    "octagon_moved": ("The octagon re-planned mid-run", "beyond the thesis"),
    "blimp_square": ("A blimp: another vehicle type", "thesis 4.2.3 (future work: blimps, helicopters)"),
    "blimp_escort": ("A mixed fleet: a blimp between two P3-ATs", "thesis 4.2.3"),
}
"""The missions: shipped scenario name → (title, reference)."""


CAPTIONS = {
    "rendezvous_timed": ("the thesis's rendezvous paths with the speeds scheduled by the planner. Compare thesis "
                         "Figure 3-9 and the rendezvous above, the same paths at one speed: an arrival spread of "
                         "{arrival_spread_s} here"),
    "rendezvous4_timed": ("four rovers from the corners on paths of different lengths, meeting at four points 1 m "
                          "apart at one moment: an arrival spread of {arrival_spread_s}"),
    "formation_leader": ("the leader's plan and the followers' slots 1 m behind and 1 m to each side, squares where "
                         "a follower was sent a new point: an RMS slot error of {formation_rms_m}"),
    "consensus_meet": ("the rovers sent towards the average of the others' estimated positions every second, no "
                       "meeting point given: {final_spread_m} from the party's centre at the end"),
    "octagon_moved": ("the octagon of thesis Figure 3-7 with its final waypoint moved 1 m in +y at 30 s (□): a "
                      "closure of {closure_error_m} to the moved point"),
    "blimp_square": ("a blimp flying a 4 m square at 1.5 m, seen from above (thesis 4.2.3: other vehicle types)"),
    "blimp_escort": ("a blimp between two P3-ATs on parallel 8 m lines: one fleet of mixed vehicles and laws"),
}
"""What each mission's path figure shows (a ``{metric}`` is filled in, with its unit)."""


def _caption(name: str, rows: dict, kind: str) -> str:
    """The caption of a mission's path or altitude figure, with its figures as the report shows
    them (roverbed's value in its row's unit)."""
    from ..analysis.report import display_row

    shown = _Missing()
    for k, v in rows.items():
        _, unit, cells = display_row(k, v)
        shown[k] = f"{cells[2]} {unit}".strip()
    title = BEYOND[name][0]
    if kind == "altitude":
        return (f"{title}: the true altitude against time, the law's set point dashed; within 1 cm of it after "
                f"{shown['altitude_settling_time_s']}, then an RMS error of {shown['altitude_rms_m']}.")
    return (f"{title}: the x–y paths, true (line) and estimated (markers), waypoints ○, re-planned □, starts ▲ — "
            + CAPTIONS[name].format_map(shown) + ".")


class _Missing(dict):
    def __missing__(self, key):
        return "–"


def _row(value) -> dict:
    return {"thesis": None, "roverbed_thesis_mode": None, "roverbed": value}


def _measure(name: str, log, scenario) -> tuple[dict, dict, str]:
    """(comparison rows, details, notes) of one mission's log."""
    from ..examples.metrics import formation_error, gathering

    m = run_metrics(log)
    first = next(iter(m["rovers"].values()))
    fleet = m["fleet"]
    if name.startswith("rendezvous"):
        rows = {"arrival_spread_s": _row(fleet["arrival_spread_s"]), "miss_distance_m": _row(fleet["miss_distance_m"])}
        notes = ("Speeds are re-scheduled by the planner every 0.2 s (until 0.2 s before the arrival) so that each rover's remaining path takes the time "
                 "left to a common arrival time (the slowest path at 0.25 m/s, times 1.1). Compare the arrival spread "
                 "with the thesis's rendezvous rows above, the same paths driven at one speed.")
        return rows, m, notes
    if name == "formation_leader":
        e = formation_error(log, **scenario.planner.params, t_from=0.0)
        rows = {"formation_rms_m": _row(e["formation_rms_m"]), "formation_max_m": _row(e["formation_max_m"])}
        notes = ("Rover 1 drives its plan; every 0.2 s each follower is sent a point 0.6 m ahead of its slot (1 m "
                 "behind the leader, 1 m to its side, in the leader's frame) at the leader's speed plus 0.5 /s times "
                 "its lag. The error is the followers' distance from their slots by the true poses while the leader "
                 "moves; most of it is the 90° turn, where the outer slot swings faster than a follower can drive.")
        return rows, {**m, "formation": e}, notes
    if name == "consensus_meet":
        g = gathering(log, within_m=1.0)
        rows = {"final_spread_m": _row(g["final_spread_m"]), "gathered_s": _row(g["gathered_s"])}
        notes = ("No meeting point is given: every second each rover is sent towards the average of the others' "
                 "estimated positions, stopping 0.6 m short of the party's centroid. Spread: the largest distance of a "
                 "rover from the centroid at the end (true poses); gathered: when all were within 1 m of it.")
        return rows, {**m, "gathering": g}, notes
    if name.startswith("blimp"):
        # the blimp: the rover whose altitude settled (the P3-ATs' z stays 0), else the first
        air = next((v for v in m["rovers"].values() if math.isfinite(v.get("altitude_rms_m", math.nan))), first)
        rows = {"arrival_time_s": _row(air["arrival_time_s"]),
                "altitude_settling_time_s": _row(air["altitude_settling_time_s"]),
                "altitude_rms_m": _row(air["altitude_rms_m"])}
        if name == "blimp_escort":
            rows["arrival_spread_s"] = _row(fleet["arrival_spread_s"])
            notes = ("A blimp (thrust against first-order drag, its own law: cruise to the waypoint, hold 1.5 m on "
                     "the fixes' z) flies between two P3-ATs driving parallel 8 m lines with the ground-track law, "
                     "one batch of onboard software (a mixed controller) and of bodies (a mixed vehicle). The "
                     "altitude rows are the blimp's; the spread is the three arrivals'.")
        else:
            notes = ("The blimp takes off from the floor and flies a 4 m square at 0.3 m/s, holding 1.5 m on the z of "
                     "its iGPS fixes with its own filter; waypoints count within 0.2 m. Altitude settling: the last "
                     "sample more than 1 cm from 1.5 m (true z); RMS after it.")
        return rows, m, notes
    rows = {"closure_error_m": _row(first["closure_error_m"]), "crosstrack_rms_m": _row(first["crosstrack_rms_m"])}
    notes = ("At 30 s the planner moves the octagon's final waypoint 1 m in +y; the rover drives the rest of its plan "
             "to the moved point. Closure is to the moved point (the metrics follow re-plans).")
    return rows, m, notes


def beyond_from_logs(logs: dict[str, str | Path], o: Output) -> tuple[dict, list[Section], dict]:
    """Comparison rows, report sections (figures into ``o``) and details of the missions' logs
    (``{mission name: log path}``)."""
    from ..analysis.sim_figures import altitude_figure, has_altitude, track_figure
    from ..sim.scenario import load_scenario

    comparison, sections, details = {}, [], {}
    for name, path in logs.items():
        log = read_log(path)
        rows, det, notes = _measure(name, log, load_scenario(name))
        comparison[name] = rows
        details[name] = det
        figs = [o.save_figure(track_figure(log), f"beyond_{name}_track")]
        if has_altitude(log):
            figs.append(o.save_figure(altitude_figure(log), f"beyond_{name}_altitude"))
        title, ref = BEYOND[name]
        caps = {f"beyond_{name}_track": _caption(name, rows, "track"),
                f"beyond_{name}_altitude": _caption(name, rows, "altitude")}
        sections.append(Section(name, title, ref, notes, [f for f in figs if f], captions=caps))
    return comparison, sections, details
