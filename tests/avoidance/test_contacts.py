"""Footprints, contacts and separations: against brute force over all pairs, hand-built logs whose
answers are known by construction, and a simulated head-on pass whose geometry is closed form."""

import itertools

import numpy as np
import pytest

from roverbed.analysis.metrics import run_metrics, separation_metrics
from roverbed.avoidance import ContactTracker, close_pairs, nearest_separation
from roverbed.avoidance.contacts import contact_records
from roverbed.examples.blimp import Blimp
from roverbed.runlog import RunLogWriter, read_log
from roverbed.sim import scenario_from_dict, simulate
from roverbed.vehicles import DEFAULT_FOOTPRINT_RADIUS_M, P3AT, MixedVehicle, SkidSteer, footprint_of

P3AT_R = 0.5 * np.hypot(0.508, 0.497)   # the maker's outline, 50.8 cm × 49.7 cm


def _check_all_pairs(tr, ev, q, rad, before: set) -> set:
    """The tracker's contacts and this instant's events against all pairs by brute force; the pairs
    in contact now."""
    want = {(a, b) for a, b in itertools.combinations(range(len(q)), 2)
            if np.hypot(*(q[a] - q[b])) < rad[a] + rad[b]}
    assert tr.in_contact == want
    assert {tuple(x) for x in ev.begun.tolist()} == want - before
    assert {tuple(x) for x in ev.ended.tolist()} == before - want
    return want


def test_p3at_footprint_is_half_the_diagonal_of_its_outline_and_the_default():
    assert P3AT.footprint_radius_m == pytest.approx(P3AT_R) == pytest.approx(0.35535, abs=1e-5)
    assert DEFAULT_FOOTPRINT_RADIUS_M == pytest.approx(P3AT_R)
    car = SkidSteer(slip=False, disturbance=False)
    np.testing.assert_allclose(footprint_of(car, car.initial_state(np.zeros((3, 3)))), P3AT_R)


def test_a_mixed_fleet_has_each_members_footprint_and_a_vehicle_without_one_the_p3ats():
    mixed = MixedVehicle([SkidSteer(slip=False, disturbance=False), Blimp(footprint_radius_m=0.8)], [1, 0, 1])
    np.testing.assert_allclose(footprint_of(mixed, mixed.initial_state(np.zeros((3, 3)))), [0.8, P3AT_R, 0.8])

    class Bare:   # a plug-in that declares no footprint
        pass
    np.testing.assert_allclose(footprint_of(Bare(), np.zeros((2, 3))), DEFAULT_FOOTPRINT_RADIUS_M)


def _assert_pairs_brute_force(p, rad, within):
    """close_pairs(p, rad, within) against every pair checked one by one (a NaN row in none); the pairs."""
    i, j, d = close_pairs(p, rad, within)
    want = [(a, b) for a, b in itertools.combinations(range(len(p)), 2)
            if np.hypot(*(p[a] - p[b])) < rad[a] + rad[b] + within]
    assert list(zip(i.tolist(), j.tolist())) == want
    np.testing.assert_allclose(d, [np.hypot(*(p[a] - p[b])) for a, b in want])
    return want


def test_close_pairs_are_those_brute_force_finds_over_all_pairs():
    rng = np.random.default_rng(3)
    p = rng.uniform(0.0, 6.0, (60, 2))
    p[7] = np.nan                                               # a rover not seen: never in a pair
    rad = rng.uniform(0.1, 0.4, 60)
    want = _assert_pairs_brute_force(p, rad, 0.2)
    assert len(want) > 10
    brute = min(np.hypot(*(p[a] - p[b])) for a, b in itertools.combinations([k for k in range(60) if k != 7], 2))
    assert nearest_separation(p) == pytest.approx(brute)


def test_close_pairs_with_a_rover_1e12_m_off_are_those_brute_force_finds():
    rng = np.random.default_rng(5)
    p = rng.uniform(0.0, 4.0, (30, 2))
    p[3] = [1e12, 0.0]
    rad = rng.uniform(0.1, 0.4, 30)
    assert len(_assert_pairs_brute_force(p, rad, 0.1)) > 5


def test_tracker_reports_a_contact_once_when_it_begins_and_once_when_it_ends():
    tr = ContactTracker([0.3, 0.3, 0.3])
    seq = [[[0, 0], [1.0, 0], [5, 5]], [[0, 0], [0.5, 0], [5, 5]], [[0, 0], [0.4, 0], [5, 5]],
           [[0, 0], [0.7, 0], [5, 5]]]
    ev = [tr.update(np.array(p, dtype=float)) for p in seq]
    assert [e.begun.tolist() for e in ev] == [[], [[0, 1]], [], []]
    assert [e.ended.tolist() for e in ev] == [[], [], [], [[0, 1]]]
    assert ev[1].begun_m.tolist() == [0.5] and ev[1].begun_contact_m.tolist() == pytest.approx([0.6])



@pytest.mark.parametrize("skin_m", [0.0, 0.3, 0.6])
def test_tracker_keeps_the_contacts_brute_force_finds_at_every_instant_of_a_random_walk(skin_m):
    # 40 rovers wander (steps up to 0.12 m, now and then a jump across the room, rows unseen and
    # seen again): the pairs in contact after each update, and those begun and ended, are the
    # all-pairs answer, whether the tracker searched its tree or checked its candidates
    rng = np.random.default_rng(11)
    rad = rng.uniform(0.2, 0.4, 40)
    p = rng.uniform(0.0, 5.0, (40, 2))
    tr, before, searches = ContactTracker(rad, skin_m=skin_m), set(), []
    unseen = np.zeros(40, dtype=bool)
    for k in range(150):
        if k % 10 == 0:
            unseen = rng.uniform(size=40) < 0.04                # rovers not seen for the next instants
        p = p + rng.uniform(-0.12, 0.12, p.shape) * rng.uniform(0, 1, (40, 1)) ** 4
        if k % 37 == 5:
            p[rng.integers(40)] = rng.uniform(0.0, 5.0, 2)       # a jump
        q = p.copy()
        q[unseen] = np.nan
        ev = tr.update(q)
        want = _check_all_pairs(tr, ev, q, rad, before)
        np.testing.assert_allclose(ev.begun_m, [np.hypot(*(q[a] - q[b])) for a, b in ev.begun.tolist()])
        np.testing.assert_allclose(ev.begun_contact_m, [rad[a] + rad[b] for a, b in ev.begun.tolist()])
        before = want
        searches.append(tr.searches)
    assert len(before) > 0
    if skin_m >= 0.3:     # the candidates served most instants (slow moves), the tree the rest
        assert searches[-1] < 60


def test_tracker_of_a_fleet_driving_in_step_keeps_the_brute_force_contacts_with_few_searches():
    # 40 rovers drift together 0.11 m an instant (past the plain rule's half skin every two
    # instants), each jittering up to 1 cm about the common move, one unseen for a while: the
    # contacts at every instant are the all-pairs answer, and the candidates, checked against the
    # common displacement, served nearly every instant
    rng = np.random.default_rng(7)
    rad = rng.uniform(0.2, 0.4, 40)
    p = rng.uniform(0.0, 4.0, (40, 2))
    tr, before = ContactTracker(rad), set()
    for k in range(120):
        p = p + np.array([0.1, 0.045]) + rng.uniform(-0.01, 0.01, p.shape)
        q = p.copy()
        if 50 <= k < 60:
            q[3] = np.nan
        before = _check_all_pairs(tr, tr.update(q), q, rad, before)
    assert len(before) > 0 and tr.searches <= 4   # the plain rule: a search every second instant


def test_a_crowds_contacts_of_one_instant_are_one_message_naming_each_pair_by_ids_smaller_first():
    # rows 0..2 (ids 9, 4, 6) all within 0.6 m of each other: three pairs begin at once; then row 2
    # leaves: its two pairs end, the ended ones listed first
    ids = [9, 4, 6]
    tr = ContactTracker([0.3, 0.3, 0.3])
    tr.update(np.array([[0, 0], [5, 0], [9, 0]], dtype=float))
    first = contact_records(tr.update(np.array([[0, 0], [0.4, 0], [0.2, 0.3]], dtype=float)), ids)
    assert sorted(zip(first["rover_a"], first["rover_b"])) == [(4, 6), (4, 9), (6, 9)]
    assert first["event"] == ["begin"] * 3
    d = {(a, b): s for a, b, s in zip(first["rover_a"], first["rover_b"], first["separation_m"])}
    assert d[(4, 9)] == pytest.approx(0.4) and d[(6, 9)] == pytest.approx(np.hypot(0.2, 0.3), abs=1e-6)
    second = contact_records(tr.update(np.array([[0, 0], [0.4, 0], [3.0, 3.0]], dtype=float)), ids)
    assert second["event"] == ["end", "end"] and sorted(zip(second["rover_a"], second["rover_b"])) == [(4, 6), (6, 9)]
    assert contact_records(tr.update(np.array([[0, 0], [0.4, 0], [3.0, 3.0]], dtype=float)), ids) is None

def _log(path, t, x, y, phase, radius=None):
    """Two rovers sampled at their own phases (times ``t + phase``) on tracks x(t), y(t) (callables
    (K, R) of the sample times); truth messages at ``t``."""
    times = t[:, None] + np.asarray(phase)[None, :]
    ids = np.array([3, 8])
    with RunLogWriter(path) as w:
        w.write("/rover/plan", 0.0, rover=ids, waypoints=np.zeros((2, 1, 2)), count=np.ones(2, dtype=int),
                start_x=np.zeros(2), start_y=np.zeros(2), start_heading=np.zeros(2), speed_mps=np.full(2, 0.25),
                acceptance_radius_m=np.full(2, 0.1), **({} if radius is None else {"footprint_radius_m": radius}))
        for k in range(t.size):
            w.write("/rover/truth", float(t[k]), rover=ids, time=times[k], x=x(times[k]), y=y(times[k]),
                    heading=np.zeros(2))
    return read_log(path)


def test_separation_metrics_of_two_passes_counted_from_the_truth_at_one_instant(tmp_path):
    # rover 3 stands at the origin; rover 8 shuttles along y = 0.4 at 0.5 m/s between x = ±2.5,
    # passing it four times (at 5, 15, 25, 35 s; a contact each time: 0.4 < 2 × 0.3555), sampled
    # 0.03 s after rover 3: the separation is read at one instant, so its minimum is the closed
    # form 0.4, not the 0.015 m more of positions 0.03 s apart
    t = np.arange(0.0, 40.0, 0.05)

    def shuttle(s):
        return np.stack([0 * s[0], 2.5 - 0.5 * np.abs(s[1] % 20.0 - 10.0)])
    log = _log(tmp_path / "a.mcap", t, shuttle, lambda s: np.array([0.0, 0.4]), [0.0, 0.03])
    m = separation_metrics(log)
    assert m["min_separation_m"] == pytest.approx(0.4, abs=1e-6)
    assert m["collisions"] == 4
    assert m["pairs"] == {"3-8": {"min_separation_m": pytest.approx(0.4, abs=1e-6), "collisions": 4,
                                  "contact_distance_m": pytest.approx(2 * P3AT_R)}}
    # with the plan's footprints of 0.15 m the same passes do not touch (0.4 > 0.3), and the pair
    # is listed: it came within 0.5 m of touching
    m = separation_metrics(_log(tmp_path / "b.mcap", t, shuttle, lambda s: np.array([0.0, 0.4]), [0.0, 0.03],
                                radius=np.array([0.15, 0.15])))
    assert m["collisions"] == 0 and m["pairs"]["3-8"]["contact_distance_m"] == pytest.approx(0.3)


HEAD_ON = {"duration_s": 30.0, "seed": 4, "estimator": {"mode": "timestamped"},
           "controller": {"design_width_m": 150 / 257, "acceptance_radius_m": 0.1},
           "vehicle": {"model": "plain", "disturbance": False}, "avoidance": {"enabled": False},
           "rover": [{"id": 1, "start": [3.0, 5.0, 0.0], "waypoints": [[9.0, 5.0]]},
                     {"id": 2, "start": [9.0, 5.2, 180.0], "waypoints": [[3.0, 5.2]]}]}


def test_a_head_on_pass_is_one_collision_in_the_metrics_and_one_contact_in_the_simulators_log(tmp_path):
    # two rovers on parallel lanes 0.2 m apart drive through each other at 0.25 m/s: their
    # centres come within 0.2 m (closed form) and their footprints overlap once, from when
    # |Δx| = sqrt((2r)² − 0.2²) until they are that far apart again
    simulate(scenario_from_dict(HEAD_ON), tmp_path / "h.mcap")
    log = read_log(tmp_path / "h.mcap")
    m = run_metrics(log)
    assert m["fleet"]["min_separation_m"] == pytest.approx(0.2, abs=0.02)
    assert m["fleet"]["collisions"] == 1 and m["pairs"]["1-2"]["collisions"] == 1
    # one message per time with a list per field; here one pair in each
    ev = [{k: (v if k == "t" else v[n]) for k, v in m.items()} for m in log.messages["/rover/contact"]
          for n in range(len(m["event"]))]
    assert [(e["event"], e["rover_a"], e["rover_b"]) for e in ev] == [("begin", 1, 2), ("end", 1, 2)]
    reach = np.sqrt((2 * P3AT_R) ** 2 - 0.2 ** 2)
    speed = 0.25
    assert ev[0]["contact_distance_m"] == pytest.approx(2 * P3AT_R, abs=1e-6)
    assert ev[0]["t"] == pytest.approx((6.0 - reach) / (2 * speed), abs=0.3)
    assert ev[1]["t"] - ev[0]["t"] == pytest.approx(2 * reach / (2 * speed), abs=0.2)
    assert log.messages["/rover/plan"][0]["footprint_radius_m"] == pytest.approx([P3AT_R, P3AT_R], abs=1e-6)


def test_positions_between_samples_are_on_the_segment_and_clipped_to_it():
    from roverbed.avoidance.contacts import positions_between

    t0, p0 = np.array([0.0, 1.0, 2.0, 3.0]), np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 0.0], [5.0, 5.0]])
    t1, p1 = np.array([1.0, 3.0, 2.0, 4.0]), np.array([[2.0, 4.0], [1.0, 3.0], [4.0, 0.0], [6.0, 5.0]])
    out = np.empty((4, 2))
    keep_t, keep_p = t0.copy(), p0.copy()
    positions_between(1.5, keep_t, keep_p, t1, p1, out)
    # rover 0 past its later sample: there; 1 a quarter of the way; 2 (two samples at one time) and 3
    # before their first: there
    np.testing.assert_array_equal(out, [[2.0, 4.0], [1.0, 1.5], [2.0, 0.0], [5.0, 5.0]])
    np.testing.assert_array_equal(keep_t, t1)     # the later samples become the earlier ones
    np.testing.assert_array_equal(keep_p, p1)


def test_a_block_of_instants_updated_at_once_gives_each_instants_events_as_one_by_one_updates():
    # update_many (the simulator's block of windows) against update instant by instant: the same
    # events in the same order, searches and checks mixed (rovers drifting, one jumping)
    rng = np.random.default_rng(4)
    rad = rng.uniform(0.2, 0.4, 30)
    p = rng.uniform(0.0, 4.0, (30, 2))
    walk = []
    for k in range(60):
        p = p + rng.uniform(-0.05, 0.05, p.shape)
        if k % 23 == 7:
            p[rng.integers(30)] = rng.uniform(0.0, 4.0, 2)
        walk.append(p.copy())
    walk[33][4] = np.nan
    one, many = ContactTracker(rad), ContactTracker(rad)
    a = [one.update(q) for q in walk]
    b = many.update_many(np.stack(walk[:25])) + many.update_many(np.stack(walk[25:]))
    assert len(a) == len(b) == 60 and one.searches == many.searches > 1
    for x, y in zip(a, b):
        for f in ("begun", "begun_m", "begun_contact_m", "ended", "ended_m", "ended_contact_m"):
            np.testing.assert_array_equal(getattr(x, f), getattr(y, f))
    assert sum(len(x.begun) for x in a) > 5
