"""The compiled sensor period (roverbed.sim._compiled) against the readable reference path
(``compiled=False``): the same scenario and seed give the same run — the bodies' true state, the
estimators', the commands and plan progress after every window, the arrival times — for both
estimator modes, the ideal and the actuated vehicle, the slip and the ICR model, one rover and a
few, on one core and split over the cores; a plugin controller, avoidance or recording fall back
to the reference; a seed reproduces a run."""

import math

import numpy as np
import pytest

from roverbed.igps.receiver import ReceiverConfig
from roverbed.planning import PlanUpdate
from roverbed.schema.mission import SensorSpec
from roverbed.sim import Simulation, _compiled, scenario_from_dict, simulate

TOL = 1e-9


def _fleet(n, mode, *, duration=12.0, seed=3, vehicle=None, **over):
    """n rovers side by side, each a 1.2 m leg then a 0.6 m turn to the left (arrive within ~10 s)."""
    rovers = [{"start": [2.0, 2.0 + 1.5 * i, 5.0 * i], "waypoints": [[3.2, 2.0 + 1.5 * i], [3.2, 2.6 + 1.5 * i]]}
              for i in range(n)]
    ctl = ({"kv": 4.8, "kp": 2.4, "max_intercept_deg": 90.0} if mode == "thesis"
           else {"design_width_m": 150 / 257, "design_poles": [-1.5, -1.5]})
    d = {"name": "compiled", "duration_s": duration, "seed": seed, "estimator": {"mode": mode}, "controller": ctl,
         "rover": rovers, "avoidance": {"enabled": False}, "vehicle": vehicle or {}}
    d.update(over)
    return scenario_from_dict(d)


def _snapshot(sim):
    """Everything a window changes, as one flat vector (NaN where not yet set, compared as equal)."""
    ob = sim.ob
    est = (ob.loop.x_pred, ob.loop.x_hat, ob.loop.t_last) if ob.loop is not None else (ob.track.x, ob.track.P,
                                                                                         ob.track.t)
    parts = [sim.stage.state, ob.command, ob.heading, ob.latest_t, ob.latest_pos, ob.plan_state.target,
             ob.plan_state.origin, ob.plan_state.done, sim.arrival, *est]
    return np.concatenate([np.asarray(p, dtype=float).ravel() for p in parts])


def _assert_same(a, b):
    np.testing.assert_array_equal(np.isnan(a), np.isnan(b))
    ok = ~np.isnan(a)
    assert np.max(np.abs(a[ok] - b[ok]), initial=0.0) <= TOL


def _lockstep(sc, **kw):
    """Run the reference and the compiled path window by window, comparing after each."""
    ref, fast = Simulation(sc, compiled=False, **kw), Simulation(sc, **kw)
    assert fast.compiled and not ref.compiled
    while ref.step_window():
        assert fast.step_window()
        _assert_same(_snapshot(ref), _snapshot(fast))
    assert not fast.step_window()
    return ref, fast


VEHICLES = {"ideal": {}, "p3at": {"actuation": "p3at"}, "icr": {"model": "icr"},
            "icr+p3at": {"model": "icr", "actuation": "p3at"}}


@pytest.mark.parametrize("mode", ["timestamped", "thesis"])
@pytest.mark.parametrize("vehicle", list(VEHICLES))
@pytest.mark.parametrize("n", [1, 3])
def test_compiled_equals_reference_window_by_window(mode, vehicle, n):
    ref, fast = _lockstep(_fleet(n, mode, vehicle=VEHICLES[vehicle]))
    assert np.isfinite(ref.arrival).all()      # the runs got somewhere: every rover arrived
    np.testing.assert_allclose(fast.result().final_pose, ref.result().final_pose, rtol=0, atol=TOL)
    np.testing.assert_allclose(fast.arrival, ref.arrival, rtol=0, atol=TOL)


@pytest.mark.parametrize("mode", ["timestamped", "thesis"])
def test_compiled_run_in_one_call_equals_reference(mode):
    sc = _fleet(3, mode, sensor={"rate_hz": 10.0})
    ref, fast = simulate(sc, compiled=False), simulate(sc)
    np.testing.assert_allclose(fast.final_pose, ref.final_pose, rtol=0, atol=TOL)
    np.testing.assert_allclose(fast.arrival_time_s, ref.arrival_time_s, rtol=0, atol=TOL)
    assert fast.windows == ref.windows == 120


@pytest.mark.parametrize("mode", ["timestamped", "thesis"])
def test_split_over_cores_equals_reference(monkeypatch, mode):
    monkeypatch.setattr(_compiled, "PARALLEL_MIN_ROVERS", 2)
    ref, fast = _lockstep(_fleet(5, mode, duration=4.0))
    assert fast._kernel.parallel


def test_multipath_and_occlusion_draws_follow_the_reference(monkeypatch):
    # the receivers' optional draws (multipath errors, blocked transmitters) in the reference's order
    def noisy(self):
        return ReceiverConfig(rate_hz=self.rate_hz, static_errors=self.static_errors, noise_scale=self.noise_scale,
                              multipath_rate=0.05, occlusion_probability=0.05)

    monkeypatch.setattr(SensorSpec, "receiver_config", noisy)
    ref, fast = _lockstep(_fleet(2, "timestamped", duration=6.0))
    assert fast.stage.receivers.config.multipath_rate == 0.05


def test_noiseless_receivers_use_the_default_sigma():
    _lockstep(_fleet(2, "timestamped", duration=4.0, sensor={"noise_scale": 0.0}))


def test_chunked_advance_and_a_held_replan_equal_the_reference():
    # compiled chunks of uneven length, a re-plan with a start time to come (held on the reference
    # path), then compiled again: the state handed back and forth, the random streams continued
    sc = _fleet(2, "timestamped", duration=12.0)
    sims = [Simulation(sc, compiled=False), Simulation(sc)]
    for sim in sims:
        sim.advance_to(1.33)
        sim.advance_to(2.0)
        sim.replan(PlanUpdate(int(sim.ids[0]), np.array([[2.5, 1.0], [3.5, 1.0]]), 0.2, start_time_s=3.0))
        sim.advance_to(4.0)
        sim.advance_to(math.inf)
    ref, fast = sims
    assert fast.compiled and fast.k == ref.k == ref.n_windows
    _assert_same(_snapshot(ref), _snapshot(fast))


def test_same_seed_same_run_other_seed_differs():
    sc = _fleet(3, "thesis", duration=6.0)
    a, b, c = simulate(sc), simulate(sc), simulate(sc.with_seed(sc.seed + 1))
    np.testing.assert_array_equal(a.final_pose, b.final_pose)
    assert np.abs(a.final_pose - c.final_pose).max() > 1e-6


def test_plugin_controller_falls_back_to_the_reference(tmp_path):
    law = tmp_path / "law.py"
    law.write_text("import numpy as np\n"
                   "from roverbed.control import ControlStep\n"
                   "class Still:\n"
                   "    command_dim = 2\n"
                   "    def initial_state(self, count):\n"
                   "        return None\n"
                   "    def step(self, plan, plan_state, estimate, state):\n"
                   "        return ControlStep(np.zeros((len(estimate.t), 2)), plan_state, None)\n")
    sc = _fleet(1, "timestamped", duration=2.0, controller={"class": f"{law}:Still"})
    sim = Simulation(sc)
    assert not sim.compiled and "not the built-in law" in sim.compiled_reason
    sim.advance_to(math.inf)
    np.testing.assert_array_equal(sim.result().final_pose, sc.start_poses())   # its law held it still


def test_avoidance_and_recorded_sweep_angles_fall_back_to_the_reference(tmp_path):
    on = _fleet(2, "timestamped", duration=1.0, avoidance={"enabled": True})
    assert "avoidance" in Simulation(on).compiled_reason
    with Simulation(_fleet(1, "timestamped", duration=1.0, record_sensor=True), tmp_path / "s.mcap") as sim:
        assert not sim.compiled and "samples are recorded" in sim.compiled_reason
    assert Simulation(_fleet(1, "timestamped", duration=1.0), compiled=False).compiled_reason == "compiled=False"


def _messages(path):
    """Every message of a log: {topic: [(log time, data)]}."""
    from mcap.reader import make_reader

    out = {}
    with open(path, "rb") as f:
        for _, ch, m in make_reader(f).iter_messages():
            out.setdefault(ch.topic, []).append((m.log_time, m.data))
    return out


def _assert_same_log(ref_path, fast_path):
    """The two logs hold the same messages at the same times: the batch topics' values equal to
    ``TOL`` (the estimated heading: numpy's arctan2 against libm's, an ulp apart), NaN where the
    other has NaN; every other message byte for byte."""
    from roverbed.runlog import read_log
    from roverbed.runlog.schema import TOPICS

    a, b = _messages(ref_path), _messages(fast_path)
    assert sorted(a) == sorted(b)
    batch = [t for t in a if t in TOPICS and TOPICS[t].columnar]
    assert {"/rover/truth", "/rover/fix", "/rover/estimate", "/rover/command"} <= set(batch)
    for topic in a:
        assert [m[0] for m in a[topic]] == [m[0] for m in b[topic]], topic
        if topic not in batch:
            assert a[topic] == b[topic], topic
    la, lb = read_log(ref_path), read_log(fast_path)
    for topic in batch:
        ta, tb = la.table(topic), lb.table(topic)
        assert sorted(ta) == sorted(tb)
        for k in ta:
            _assert_same(np.asarray(ta[k], dtype=float).ravel(), np.asarray(tb[k], dtype=float).ravel())


@pytest.mark.parametrize("mode", ["timestamped", "thesis"])
@pytest.mark.parametrize("vehicle", ["ideal", "p3at"])
@pytest.mark.parametrize("n", [1, 3])
@pytest.mark.parametrize("record", [{}, {"every": 3}, {"encoding": "json"}])
def test_recorded_run_compiled_writes_the_reference_log(tmp_path, mode, vehicle, n, record):
    # the compiled windows' truth, fixes, estimates and commands written as the reference writes
    # them — also decimated, and as JSON
    sc = _fleet(n, mode, duration=4.0, vehicle=VEHICLES[vehicle], record=record)
    with Simulation(sc, tmp_path / "fast.mcap") as fast:
        assert fast.compiled, fast.compiled_reason
        fast.advance_to(math.inf)
    with Simulation(sc, tmp_path / "ref.mcap", compiled=False) as ref:
        ref.advance_to(math.inf)
    _assert_same(_snapshot(ref), _snapshot(fast))
    _assert_same_log(tmp_path / "ref.mcap", tmp_path / "fast.mcap")


@pytest.mark.parametrize("sensor", ["full", "gaussian"])
def test_recorded_run_split_over_cores_in_small_blocks_writes_the_reference_log(monkeypatch, tmp_path, sensor):
    # the parallel path, its draws in blocks of 7 windows, the messages written in blocks of 3
    # (record_block's memory bound) and the run stepped unevenly, with rovers in contact
    monkeypatch.setattr(_compiled, "PARALLEL_MIN_ROVERS", 2)
    monkeypatch.setattr(_compiled, "_MAX_BLOCK", 7)
    monkeypatch.setattr(_compiled, "RECORD_BLOCK_BYTES", 3 * 5 * _compiled.record_bytes(1))
    rovers = [{"start": [2.0, 2.0 + 0.5 * i, 0.0], "waypoints": [[4.0, 2.0 + 0.5 * i]]} for i in range(5)]
    sc = _fleet(5, "timestamped", duration=3.0, sensor={"model": sensor}, rover=rovers)
    assert _compiled.record_block(5, 20) == 3
    with Simulation(sc, tmp_path / "fast.mcap") as fast:
        assert fast.compiled and fast._kernel.parallel
        for t in (0.33, 1.7, math.inf):
            fast.advance_to(t)
    simulate(sc, tmp_path / "ref.mcap", compiled=False)
    _assert_same_log(tmp_path / "ref.mcap", tmp_path / "fast.mcap")
    assert "/rover/contact" in _messages(tmp_path / "fast.mcap")


def test_decimated_blocks_with_lost_fixes_write_the_reference_log(monkeypatch, tmp_path):
    # every 3rd window kept, in blocks of 2 windows (an interval spans blocks; some blocks keep no
    # window), a third of the transmitters blocked so that fixes fail and loops skip: each rover's
    # latest pass since the last kept window, merged for the whole block at once, as the reference
    # merges them tick by tick; and a planner's held rover on the reference path in between
    def blocked(self):
        return ReceiverConfig(rate_hz=self.rate_hz, static_errors=self.static_errors, noise_scale=self.noise_scale,
                              occlusion_probability=0.35)

    monkeypatch.setattr(SensorSpec, "receiver_config", blocked)
    monkeypatch.setattr(_compiled, "RECORD_BLOCK_BYTES", 2 * 3 * _compiled.record_bytes(1))
    sc = _fleet(3, "timestamped", duration=4.0, record={"every": 3})
    for path, compiled in (("ref.mcap", False), ("fast.mcap", True)):
        with Simulation(sc, tmp_path / path, planner=_Planner(), compiled=compiled) as sim:
            for t in (0.37, 2.9, math.inf):
                sim.advance_to(t)
    _assert_same_log(tmp_path / "ref.mcap", tmp_path / "fast.mcap")
    from roverbed.runlog import read_log

    log = read_log(tmp_path / "fast.mcap")
    fix, est = log.table("/rover/fix"), log.table("/rover/estimate")
    assert len(log.messages["/rover/truth"]) == 1 + 27   # the start, then windows 0, 3, …, 78 of 80
    assert (np.asarray(fix["status"]) > 1).any()          # fixes lost
    assert np.isnan(np.asarray(est["time"], dtype=float)).any()   # rovers with no estimate yet: no pass


def test_merged_passes_of_a_block_are_the_recorders_tick_by_tick_merge():
    # random loops that run or not, every 3rd window kept, a run cut into uneven blocks: the block
    # merge (lockstep._merged_passes) against Recorder.tick's rule applied pass by pass
    from roverbed.sim.lockstep import _TICK_FIELDS, _merged_passes

    rng = np.random.default_rng(5)
    w, r, every = 40, 4, 3
    v, ok = rng.normal(size=(w, r, len(_TICK_FIELDS))), rng.random((w, r)) < 0.4
    want, merged = [], None
    for j in range(w):   # the Recorder's rule: a pass replaces the merged one where its rover ran
        p = np.where(ok[j][:, None], v[j], np.nan)
        merged = p if merged is None or ok[j].all() else np.where(ok[j][:, None], p, merged)
        if j % every == 0:
            want.append(merged)
            merged = None
    got, pending = [], None
    for a, b in ((0, 5), (5, 6), (6, 7), (7, 19), (19, 40)):
        kept = np.flatnonzero(np.arange(a, b) % every == 0)
        passes, pending = _merged_passes(v[a:b], ok[a:b], kept, pending)
        got += [np.stack([passes[k][u] for k in _TICK_FIELDS], axis=1) for u in range(kept.size)]
    np.testing.assert_array_equal(np.array(got), np.array(want))


@pytest.mark.parametrize("every", [1, 2])
def test_recorded_thesis_loop_faster_than_its_sensor_writes_the_reference_log(tmp_path, every):
    # a 0.03 s loop against 20 Hz fixes: two ticks of a rover in some windows, before and after
    # its sample, so a window's control passes are split over several messages as the reference
    # splits them
    sc = _fleet(3, "thesis", duration=3.0, estimator={"mode": "thesis", "loop_period_s": 0.03},
                record={"every": every})
    with Simulation(sc, tmp_path / "fast.mcap") as fast:
        assert fast.compiled
        assert _compiled.tick_slots(fast._ticks, fast.period) >= 2
        fast.advance_to(math.inf)
    simulate(sc, tmp_path / "ref.mcap", compiled=False)
    _assert_same_log(tmp_path / "ref.mcap", tmp_path / "fast.mcap")
    msgs = _messages(tmp_path / "fast.mcap")
    assert len(msgs["/rover/estimate"]) > len(msgs["/rover/truth"]) // every   # passes split within windows


def test_tick_slots_count_the_most_ticks_within_a_period():
    ticks = np.array([[0.0, 0.04, 0.05, 0.12, np.inf], [0.0, 0.1, 0.2, 0.3, np.inf]])
    assert _compiled.tick_slots(ticks, 0.05) == 2     # 0.0 and 0.04 within 0.05 s; not 0.05
    assert _compiled.tick_slots(ticks, 0.051) == 3    # 0.0, 0.04, 0.05
    assert _compiled.tick_slots(np.full((2, 1), np.inf), 0.05) == 1


def test_recorded_planner_run_compiled_writes_the_reference_log(tmp_path):
    # the planner's updates and the held rover's windows (reference path) between compiled blocks
    sc = _fleet(2, "timestamped", duration=6.0)
    for path, compiled in (("ref.mcap", False), ("fast.mcap", True)):
        with Simulation(sc, tmp_path / path, planner=_Planner(), compiled=compiled) as sim:
            assert sim.compiled == compiled
            sim.advance_to(math.inf)
    _assert_same_log(tmp_path / "ref.mcap", tmp_path / "fast.mcap")



class _Planner:
    """Every second: at 2 s sends rover 0 to a new leg, at 3 s slows rover 1 from 3.6 s on (it is
    held until then); what it saw of the fleet is kept."""

    period_s = 1.0

    def __init__(self):
        self.seen = []

    def update(self, view):
        self.seen.append((view.t, view.position.copy(), view.target.copy()))
        if abs(view.t - 2.0) < 1e-9:
            return [PlanUpdate(int(view.rovers[0]), np.array([[3.0, 1.2], [3.6, 1.2]]))]
        if abs(view.t - 3.0) < 1e-9:
            return [PlanUpdate(int(view.rovers[1]), None, 0.15, start_time_s=3.6)]
        return []


@pytest.mark.parametrize("mode", ["timestamped", "thesis"])
def test_planner_between_kernel_calls_equals_reference(mode):
    sc = _fleet(2, mode, duration=8.0)
    planners = [_Planner(), _Planner()]
    ref = Simulation(sc, compiled=False, planner=planners[0])
    fast = Simulation(sc, planner=planners[1])
    assert fast.compiled
    ref.advance_to(math.inf)
    fast.advance_to(math.inf)
    _assert_same(_snapshot(ref), _snapshot(fast))
    assert len(planners[1].seen) == len(planners[0].seen) == 7   # update(view) at 1, 2, ... 7 s
    for (ta, pa, ga), (tb, pb, gb) in zip(*(p.seen for p in planners)):
        assert ta == tb
        np.testing.assert_allclose(pb, pa, rtol=0, atol=TOL)
        np.testing.assert_array_equal(gb, ga)


@pytest.mark.parametrize("mode", ["timestamped", "thesis"])
@pytest.mark.parametrize("vehicle", ["ideal", "p3at"])
def test_gaussian_sensor_compiled_equals_reference_window_by_window(mode, vehicle):
    # the large-fleet sensor model (roverbed.igps.fixmap): the map's kernel on both paths, its three
    # draws a rover in the same order
    ref, fast = _lockstep(_fleet(3, mode, vehicle=VEHICLES[vehicle], sensor={"model": "gaussian"}))
    assert fast.stage.gaussian is not None and ref.stage.gaussian is not None
    assert np.isfinite(ref.arrival).all()
    np.testing.assert_allclose(fast.arrival, ref.arrival, rtol=0, atol=TOL)


@pytest.mark.parametrize("mode", ["timestamped", "thesis"])
def test_gaussian_sensor_split_over_cores_equals_reference(monkeypatch, mode):
    monkeypatch.setattr(_compiled, "PARALLEL_MIN_ROVERS", 2)
    ref, fast = _lockstep(_fleet(5, mode, duration=4.0, sensor={"model": "gaussian"}))
    assert fast._kernel.parallel


def test_gaussian_sensor_noiseless_and_without_a_fix_follow_the_reference():
    # noiseless receivers (exact fixes, the solver's default sigma); a rover starting below
    # transmitter 1 (no fix there) and one off the floor (none there either)
    _lockstep(_fleet(2, "timestamped", duration=3.0, sensor={"noise_scale": 0.0, "model": "gaussian"}))
    sc = scenario_from_dict({"name": "nofix", "duration_s": 3.0, "seed": 2, "estimator": {"mode": "timestamped"},
                             "sensor": {"model": "gaussian"}, "avoidance": {"enabled": False},
                             "rover": [{"start": [0.0, 0.0, 0.0], "waypoints": [[1.0, 0.0]]},
                                       {"start": [17.5, 2.0, 0.0], "waypoints": [[16.0, 2.0]]},
                                       {"start": [5.0, 5.0, 0.0], "waypoints": [[6.0, 5.0]]}]})
    ref, fast = _lockstep(sc)
    assert np.isnan(ref.ob.latest_t[:2]).all() and np.isfinite(ref.ob.latest_t[2])   # never a fix for the two


@pytest.mark.parametrize("mode", ["timestamped", "thesis"])
@pytest.mark.parametrize("sensor", ["full", "gaussian"])
def test_split_over_cores_in_blocks_of_windows_equals_reference(monkeypatch, mode, sensor):
    # the parallel path runs each chunk of rovers through a block of windows (7 here, their draws
    # made first); uneven chunks of advance leave part blocks; the state handed back is the reference's
    monkeypatch.setattr(_compiled, "PARALLEL_MIN_ROVERS", 2)
    monkeypatch.setattr(_compiled, "_MAX_BLOCK", 7)
    sc = _fleet(5, mode, duration=6.0, sensor={"model": sensor})
    ref, fast = Simulation(sc, compiled=False), Simulation(sc)
    assert fast._kernel.parallel and fast._kernel.block == 7
    for t in (0.33, 1.7, 4.0, math.inf):
        ref.advance_to(t)
        fast.advance_to(t)
        assert fast.k == ref.k
        _assert_same(_snapshot(ref), _snapshot(fast))
