"""The chosen inputs' tables: each figure recomputed at the input and around it, checked against
what the model implies."""

import math

import numpy as np
import pytest

from roverbed.experiments import inputs, sensor
from roverbed.igps.room import default_room
from roverbed.sim.scheduling import THESIS_SCHEDULE


def test_late_fraction_is_the_hold_probability_within_four_binomial_sigmas():
    # a period is late (> 1/4.8 s) exactly when the loop is held: the latency alone (< 5 ms) never
    # reaches the 8.33 ms margin, a hold (≥ 8.5 ms) always does — so late ~ Binomial(3000, p)/3000
    s = THESIS_SCHEDULE
    assert s.granularity_s < 1 / 4.8 - s.nominal_period < s.hold_min_s
    (row,) = inputs.periods_inputs(seed=3)
    for q, got in ((s.hold_probability, row["at_value"]), (s.hold_probability * 0.5, row["at_minus_50pct"]),
                   (s.hold_probability * 1.5, row["at_plus_50pct"])):
        assert abs(got - q) <= 4 * math.sqrt(q * (1 - q) / 3000)


def test_distance_error_without_hand_errors_is_the_igps_share_alone():
    # with a perfect tape and perfect placement the hand-measured reference is the true distance
    room = default_room()
    m = sensor.distance_test(room, seed=2, hand_measurement_mm=0.0, placement_mm=0.0)["metrics"]
    assert m["mean_error_mm"] == pytest.approx(m["mean_error_vs_truth_mm"], rel=1e-9)
    rows = inputs.distance_inputs(room, seed=2)
    base = sensor.distance_test(room, seed=2)["metrics"]["mean_error_mm"]
    assert all(r["at_value"] == base for r in rows)
    hand = rows[0]
    assert hand["at_minus_50pct"] < hand["at_value"] < hand["at_plus_50pct"]


def test_distance_test_refuses_a_negative_error_size():
    with pytest.raises(ValueError, match="placement_mm"):
        sensor.distance_test(default_room(), placement_mm=-1.0)


def test_scatter_rows_at_the_value_are_the_full_scatters_5hz_figure_and_slower_heads_scatter_more():
    # one rate alone draws the same samples as in the three-rate scatter; fewer revolutions
    # averaged per sample (slower heads) leave more rotation noise
    room = default_room()
    point = sensor.default_point(room)
    full = sensor.scatter(room, point, seed=4)["metrics"]
    rows = inputs.scatter_inputs(room, point, seed=4)
    assert rows[0]["at_value"] == f"{full['std_x_mm']:.3f} / {full['std_y_mm']:.3f}"
    spin = rows[1]
    x = [float(spin[k].split(" / ")[0]) for k in ("at_minus_50pct", "at_value", "at_plus_50pct")]
    assert x[0] > x[1] > x[2]


def test_identified_width_follows_the_slip_anchor():
    (row,) = inputs.circle_inputs(seed=1)
    for key in ("at_minus_50pct", "at_value", "at_plus_50pct"):
        got, anchor = (float(v) for v in row[key].replace("(anchor ", "").rstrip(")").split())
        # the circle test's grid straddles the identification point: within the run scatter (5 %)
        assert got == pytest.approx(anchor, rel=0.05)
    assert np.diff([float(row[k].split()[0]) for k in ("at_minus_50pct", "at_value", "at_plus_50pct")]).min() > 0
