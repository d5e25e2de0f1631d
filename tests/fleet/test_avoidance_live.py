"""Collision avoidance live: two rover programs, each avoiding the other from the states the base
relays (signed), with a tenth of them dropped, on loopback through `roverbed live`."""

from __future__ import annotations

import json
import re

import numpy as np

from roverbed.analysis.metrics import run_metrics
from roverbed.cli import main
from roverbed.fleet.base import read_fleet_log
from roverbed.vehicles import P3AT

from fleetprocs import write_mission

# head on, 3 m apart on one line: driven straight, their centres would meet at (7.5, 8)
HEAD_ON = [dict(id=1, x=6.0, y=8.0, h=0.0, wp="[[9.0, 8.0]]"), dict(id=2, x=9.0, y=8.0, h=180.0, wp="[[6.0, 8.0]]")]
MARGIN_M = 0.1  # the mission's [avoidance] margin (the default)


def _stats(text: str) -> dict:
    return json.loads(re.findall(r"roverbed-stats (\{.*\})", text)[-1])


def test_two_live_rovers_head_on_keep_the_margin_with_a_tenth_of_the_relayed_states_lost(tmp_path):
    mission = write_mission(tmp_path / "m.toml", HEAD_ON, name="headon", duration=45.0)
    mission.write_text(mission.read_text().replace("acceptance_radius_m = 0.0", "acceptance_radius_m = 0.1"))
    out = tmp_path / "run"
    assert main(["live", str(mission), "--out", str(out), "--lead", "1", "--neighbour-loss", "0.1",
                 "--timeout", "80"]) == 0
    log = read_fleet_log(out)
    m = run_metrics(log)  # from the world's true poses
    assert m["fleet"]["collisions"] == 0
    assert m["fleet"]["min_separation_m"] >= 2 * P3AT.footprint_radius_m + MARGIN_M
    assert "/rover/contact" not in log.messages  # the base saw no contact either
    for rid in ("1", "2"):
        assert np.isfinite(m["rovers"][rid]["arrival_time_s"])  # the standoff resolved
        assert m["rovers"][rid]["reached_time_s"] <= m["rovers"][rid]["arrival_time_s"] + 1.0  # done at its goal
        assert m["rovers"][rid]["crosstrack_max_m"] > 0.2      # by a pass: each left its line
    for rid in (1, 2):
        st = _stats((out / "logs" / f"rover-{rid}.log").read_text())
        assert st["refused"] == {}  # every relayed state was signed by the base and checked
        assert st["neighbours_dropped"] > 0 and st["avoid_active"] > 0
        # blind (no relayed state for 0.5 s: wheels held): a tenth lost would need ten in a row (p = 1e-10
        # a step); a loaded machine's stall of the base's relay may make a second of it (seen at load 3.5 and
        # more: 4 and 17 steps)
        assert st["avoid_blind"] <= 20, st
