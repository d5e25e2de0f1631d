"""The testbed as processes on loopback: router, world, rovers and base as separate programs."""

from __future__ import annotations

import json
import os
import re
import signal
import time

import numpy as np
import pytest

from roverbed.analysis.metrics import run_metrics
from roverbed.fleet.base import read_fleet_log
from roverbed.fleet.messages import Command, key

from fleetprocs import Watch, wait_for, write_mission

TWO = [dict(id=1, x=2.0, y=2.0, h=0.0, wp="[[3.5, 2.0]]"),
       dict(id=2, x=10.0, y=9.0, h=180.0, wp="[[8.5, 9.0]]")]


def _stats(text: str) -> dict:
    m = re.findall(r"roverbed-stats (\{.*\})", text)
    assert m, text[-2000:]
    return json.loads(m[-1])


def test_plans_arrive_and_rovers_finish(fleet, tmp_path):
    mission = write_mission(tmp_path / "m.toml", TWO, duration=30.0)
    out = tmp_path / "run"
    bus = fleet.bus()
    try:
        states = Watch(bus, key(fleet.fleet, "rover", "*", "state"), "state")
        fleet.world(mission)
        for r in (1, 2):
            fleet.rover(r)
        fleet.ready([1, 2])
        base = fleet.base(mission, out, "--lead", "2")
        base.wait(timeout=45)
        assert "all rovers done" in fleet.output("base"), fleet.output("base")
        seen = states.snapshot()
    finally:
        bus.close()
    run = json.loads((out / "run.json").read_text())
    t0 = run["t0"]
    for rid in (1, 2):
        mine = [m for _, _, m in seen if m.rover == rid]
        assert mine[-1].mode == "finished"
        assert mine[-1].plan_id == f"test/{rid}/{run['token']}"  # the base's plan reached it
        # no rover moves before the start time it was given
        early = [m for m in mine if m.t < t0 - 0.1]
        assert early and all(m.mode in ("idle", "armed") for m in early)
    log = read_fleet_log(out)
    assert log.complete and (out / "run.mcap").exists()
    truth = log.table("/rover/truth", ["time", "x", "y"])
    final = np.array([[3.5, 2.0], [8.5, 9.0]])
    last = np.stack([truth["x"][-1], truth["y"][-1]], axis=1)
    # the true bodies end on their waypoints: the estimate-driven loop closed over the network
    assert np.hypot(*(last - final).T).max() < 0.2  # real time on 2 cores: a late step overshoots
    m = run_metrics(log)
    for rid in ("1", "2"):
        # 1.5 m at 0.25 m/s: at least 6 s, and not much more (the start is aligned with the path)
        assert 5.5 <= m["rovers"][rid]["arrival_time_s"] < 9.0
    fleet.kill("world", signal.SIGTERM)
    world = _stats(fleet.output("world"))
    assert world["rejected"] == 0 and world["steps"] > 100


def test_emergency_stop_reaches_every_rover_within_250ms(fleet, tmp_path):
    # 1 m apart: closer than the avoidance's reach (0.811 m, grown by each neighbour state's age), the
    # rovers' first second would hang on their neighbours' state ages (at 0.8 m two once moved 1–6 cm)
    rovers = [dict(id=i, x=2.0, y=1.5 + 1.0 * i, h=0.0, wp="[[9.0, %.1f]]" % (1.5 + 1.0 * i)) for i in (1, 2, 3)]
    mission = write_mission(tmp_path / "m.toml", rovers, duration=40.0)
    out = tmp_path / "run"
    bus = fleet.bus()
    try:
        states = Watch(bus, key(fleet.fleet, "rover", "*", "state"), "state")
        truth = Watch(bus, key(fleet.fleet, "world", "truth"), "truth")
        fleet.world(mission)
        for r in (1, 2, 3):
            fleet.rover(r)
        fleet.base(mission, out, "--lead", "1.5")
        assert wait_for(lambda: {m.rover for _, _, m in states.snapshot()[-30:] if m.mode == "running"} == {1, 2, 3},
                        30)
        time.sleep(2.0)  # past their start's acceleration (in the first second a rover covers 0.13-0.18 m)
        sent = time.time()
        bus.publish(key(fleet.fleet, "command"), Command("estop", sent, None, 1))
        assert wait_for(lambda: {m.rover for _, _, m in states.snapshot() if m.mode == "estopped"} == {1, 2, 3}, 2)
        time.sleep(1.0)
        # a start command does not undo an emergency stop
        bus.publish(key(fleet.fleet, "command"), Command("start", time.time(), None, 2))
        time.sleep(1.0)
        got = states.snapshot()
        poses = truth.snapshot()
    finally:
        bus.close()
    for rid in (1, 2, 3):
        first = next(m for _, _, m in got if m.rover == rid and m.mode == "estopped")
        # the 100 ms target is measured by bench/bench_fleet.py (all within 19 ms there); here the bound
        # leaves room for a scheduling stall of the shared machine
        assert 0.0 <= first.estop_t - sent < 0.25, (rid, first.estop_t - sent)
        assert got[[i for i, (_, _, m) in enumerate(got) if m.rover == rid][-1]][2].mode == "estopped"
    # the bodies stand still from 0.6 s after the stop on (the world integrates the last command in
    # force until the rovers' zero commands reach it; on a loaded machine that takes a few periods)
    after = np.array([m.pose[:, :2] for tr, _, m in poses if tr > sent + 0.6])
    assert len(after) > 15
    assert np.abs(after - after[0]).max() < 1e-3
    before = np.array([m.pose[:, :2] for tr, _, m in poses if sent - 1.0 < tr < sent])
    assert np.hypot(*(before[-1] - before[0]).T).min() > 0.15  # they were driving


def test_killed_rover_rejoins_and_is_told_its_plan_again(fleet, tmp_path):
    # legs of 0.5 m: killed past the first waypoint, with two legs still to drive after the restart
    rovers = [dict(id=1, x=2.0, y=2.0, h=0.0, wp="[[2.5, 2.0], [3.0, 2.0], [3.5, 2.0]]")]
    mission = write_mission(tmp_path / "m.toml", rovers, duration=40.0)
    out = tmp_path / "run"
    bus = fleet.bus()
    try:
        states = Watch(bus, key(fleet.fleet, "rover", "1", "state"), "state")
        truth = Watch(bus, key(fleet.fleet, "world", "truth"), "truth")
        fleet.world(mission)
        fleet.rover(1)
        base = fleet.base(mission, out, "--lead", "1.5")
        assert wait_for(lambda: any(m.waypoint >= 1 for _, _, m in states.snapshot()), 30)
        fleet.kill("rover-1")
        killed = time.time()
        boot1 = states.snapshot()[-1][2].boot
        time.sleep(1.5)
        restarted = time.time()
        fleet.rover(1, name="rover-1b")
        base.wait(timeout=40)
        got = [m for _, _, m in states.snapshot()]
    finally:
        bus.close()
    # the world's watchdog stops a body whose commands stop (0.25 s at 20 Hz): it stood still until the restart
    idle = np.array([m.pose[0, :2] for tr, _, m in truth.snapshot() if killed + 0.6 < tr < restarted])
    assert len(idle) > 10 and np.abs(idle - idle[0]).max() < 1e-6
    again = [m for m in got if m.boot != boot1]
    assert again, "the restarted rover never reported"
    assert again[0].mode == "idle" or again[0].plan_id is None or again[0].waypoint >= 1
    held = [m for m in again if m.plan_id is not None]
    assert held and held[0].waypoint >= 1  # told to resume where it was, not from the start
    assert again[-1].mode == "finished"
    assert "all rovers done" in fleet.output("base")
    events = [e["event"] for e in read_fleet_log(out).messages["/fleet/event"]]
    assert any("rover 1 rejoined" in e for e in events)
    assert any(re.search(r"sent to rover 1 from waypoint [1-9]", e) for e in events)
    truth = read_fleet_log(out).table("/rover/truth", ["x", "y"])
    assert np.hypot(truth["x"][-1, 0] - 3.5, truth["y"][-1, 0] - 2.0) < 0.2


def test_malformed_messages_are_refused_and_nothing_crashes(fleet, tmp_path):
    rovers = [dict(id=1, x=2.0, y=2.0, h=0.0, wp="[[3.0, 2.0]]")]
    mission = write_mission(tmp_path / "m.toml", rovers, duration=30.0)
    out = tmp_path / "run"
    bus = fleet.bus()
    try:
        states = Watch(bus, key(fleet.fleet, "rover", "1", "state"), "state")
        fleet.world(mission)
        rover = fleet.rover(1)
        assert wait_for(lambda: states.snapshot(), 20)
        k_plan = key(fleet.fleet, "rover", 1, "plan")
        bad = [b"\xff\xfe not json", b"[1, 2]", b'{"schema": "roverbed.plan", "version": 99}',
               b'{"schema": "other.thing", "version": 1}',
               b'{"schema": "roverbed.plan", "version": 1, "rover": 1, "plan_id": "x", "waypoints": [[1, 2, 3]],'
               b' "speed": 0.2, "start_time": null, "start": [0, 0, 0], "first_waypoint": 0, "onboard": {}}',
               b'{"schema": "roverbed.command", "version": 1, "action": "self-destruct", "t": 1, "rover": 1, "seq": 1}']
        for b in bad:
            bus.publish_raw(k_plan if b"command" not in b else key(fleet.fleet, "rover", 1, "command"), b)
        bus.publish_raw(key(fleet.fleet, "rover", 1, "sensor"), b'{"schema": "roverbed.sensor", "version": 1}')
        time.sleep(0.5)
        # still alive and well: it takes the real plan and finishes it
        base = fleet.base(mission, out, "--lead", "1.5")
        base.wait(timeout=40)
        assert "all rovers done" in fleet.output("base")
        assert rover.poll() is None
        fleet.kill("rover-1", signal.SIGTERM)
    finally:
        bus.close()
    text = fleet.output("rover-1")
    stats = _stats(text)
    assert stats["rejected"] == len(bad) + 1 and stats["refused"] == {"invalid": len(bad) + 1}
    reasons = " | ".join(stats["reasons"])
    for reason in ("not JSON", "not a JSON object", "unsupported version 99", "unknown schema 'other.thing'",
                   "field 'waypoints[0]': expected a list of 2 numbers", "'self-destruct' is not one of", "field 'rover'"):
        assert reason in reasons, reason
    # the log is not a copy of the flood: the first refusal in full, the others summed up (at the latest on exit)
    assert "not JSON" in text and text.count("refused") <= 3
    assert "Traceback" not in text


def test_base_restart_keeps_the_log_and_the_run(fleet, tmp_path):
    rovers = [dict(id=1, x=2.0, y=2.0, h=0.0, wp="[[4.5, 2.0]]"),
              dict(id=2, x=2.0, y=3.5, h=0.0, wp="[[4.5, 3.5]]")]
    mission = write_mission(tmp_path / "m.toml", rovers, duration=40.0)
    out = tmp_path / "run"
    bus = fleet.bus()
    try:
        states = Watch(bus, key(fleet.fleet, "rover", "*", "state"), "state")
        beats = Watch(bus, key(fleet.fleet, "base", "heartbeat"), "heartbeat")
        fleet.world(mission)
        fleet.rover(1, "--on-link-loss", "finish", "--link-timeout", "0.5")
        fleet.rover(2, "--on-link-loss", "stop", "--link-timeout", "0.5")
        fleet.base(mission, out, "--lead", "1.5")
        assert wait_for(lambda: sum(m.mode == "running" for _, _, m in states.snapshot()[-10:]) >= 2, 30)
        time.sleep(1.5)
        fleet.kill("base")
        killed = time.time()
        t0 = json.loads((out / "run.json").read_text())["t0"]
        assert wait_for(lambda: any(m.rover == 2 and m.reason == "link lost" for _, _, m in states.snapshot()), 3)
        time.sleep(0.5)
        base2 = fleet.base(mission, out, name="base2")
        restarted = time.time()
        assert wait_for(lambda: any(t > restarted for t, _, _ in beats.snapshot()), 20)  # the base is back
        bus.publish(key(fleet.fleet, "rover", 2, "command"), Command("start", time.time(), 2, 1))
        base2.wait(timeout=40)
        got = states.snapshot()
    finally:
        bus.close()
    assert "run adopted" in fleet.output("base2") and "all rovers done" in fleet.output("base2")
    r1 = [m for _, _, m in got if m.rover == 1]
    # rover 1 (policy "finish") drove on alone: never stopped for the lost link (a loaded machine may
    # stop it for a late fix, a safety rule of its own that clears by itself)
    stops = [(m.mode, m.reason) for m in r1 if m.mode == "stopped"]
    assert all(reason == "fix lost" for _, reason in stops), stops
    assert r1[-1].mode == "finished", r1[-1]
    log = read_fleet_log(out)
    est = log.table("/rover/estimate", ["time"])
    t = est["time"]
    # states from before the kill survived it (flushed every 0.5 s), and the run went on in the next segment
    assert np.nanmin(t) < 1.0 and np.nanmax(t) > killed - t0 + 2.0
    assert np.sum((t > 0) & (t < killed - t0 - 0.6)) > 20
    assert len(list(out.glob("base-*.mcap"))) == 2
    assert len(log.messages["/rover/plan"]) == 1
    assert any("base restarted" in e["event"] for e in log.messages["/fleet/event"])
    m = run_metrics(log)
    assert all(np.isfinite(m["rovers"][r]["arrival_time_s"]) for r in ("1", "2"))


def test_lost_fix_stops_the_rover_and_a_fresh_one_lets_it_drive_on(fleet, tmp_path):
    rovers = [dict(id=1, x=2.0, y=2.0, h=0.0, wp="[[9.0, 2.0]]")]
    mission = write_mission(tmp_path / "m.toml", rovers, duration=40.0)
    bus = fleet.bus()
    try:
        states = Watch(bus, key(fleet.fleet, "rover", "1", "state"), "state")
        fleet.world(mission)
        fleet.rover(1, "--fix-timeout", "0.4")
        fleet.base(mission, tmp_path / "run", "--lead", "1.5")
        assert wait_for(lambda: any(m.mode == "running" for _, _, m in states.snapshot()), 30)
        time.sleep(1.0)
        fleet.kill("world")  # the positioning system goes away
        killed = time.time()
        assert wait_for(lambda: any(m.reason == "fix lost" for _, _, m in states.snapshot()), 3)
        stop = next(m for _, _, m in states.snapshot() if m.reason == "fix lost")
        before = [m for _, _, m in states.snapshot() if m.t < stop.t]
        fleet.start("world2", "world", "default", "--mission", str(mission), "--duration", "30")
        assert wait_for(lambda: states.snapshot()[-1][2].mode == "running", 30)
    finally:
        bus.close()
    # stopped once its last fix was older than the timeout, within a loop step or two of that
    assert 0.4 < stop.fix_age < 0.4 + 0.4 and stop.t - killed < 0.4 + 0.6
    assert stop.mode == "stopped" and stop.health == "lost"
    assert before[-1].mode == "running" and before[-1].fix_age < 0.4


def test_one_program_drives_several_rovers_each_on_its_own_plan(fleet, tmp_path):
    rovers = [dict(id=1, x=2.0, y=2.0, h=0.0, wp="[[3.0, 2.0]]"),
              dict(id=2, x=2.0, y=3.0, h=0.0, wp="[[3.0, 3.0], [3.0, 3.75]]"),
              dict(id=3, x=2.0, y=5.5, h=0.0, wp="[[3.5, 5.5]]"),
              dict(id=4, x=2.0, y=7.0, h=0.0, wp="[[3.25, 7.0]]")]
    mission = write_mission(tmp_path / "m.toml", rovers, duration=30.0)
    out = tmp_path / "run"
    fleet.world(mission)
    fleet.start("rovers-1-3", "rover", "--id", "1-3", "--duration", "60")
    fleet.rover(4)
    fleet.ready([1, 2, 3, 4])
    base = fleet.base(mission, out, "--lead", "2")
    base.wait(timeout=45)
    assert "all rovers done" in fleet.output("base")
    log = read_fleet_log(out)
    truth = log.table("/rover/truth", ["x", "y"])
    last = np.stack([truth["x"][-1], truth["y"][-1]], axis=1)
    final = np.array([[3.0, 2.0], [3.0, 3.75], [3.5, 5.5], [3.25, 7.0]])
    assert np.hypot(*(last - final).T).max() < 0.2  # real time on 2 cores: a late step overshoots
    arrival = np.array([run_metrics(log)["rovers"][str(i)]["arrival_time_s"] for i in (1, 2, 3, 4)])
    # each at its own pace: path length / 0.25 m/s, plus at most ~2 s for the turn and the start
    length = np.array([1.0, 1.75, 1.5, 1.25])
    assert np.all(arrival >= length / 0.25 - 0.5) and np.all(arrival < length / 0.25 + 2.5)


_PARENT = """
import sys, time
from pathlib import Path
from roverbed.experiments.fleet import LocalFleet, free_port, wait_listening
port = free_port()
lf = LocalFleet(Path(sys.argv[1]), port, "orphan", Path(sys.argv[1]))
p = lf.start("router", ["router", "--fleet", "orphan", "--listen", f"tcp/127.0.0.1:{port}", "--no-multicast"])
wait_listening(port, 30.0)
print(p.pid, flush=True)
time.sleep(120)
"""


def _alive(pid: int) -> bool:
    """The process runs (a zombie, exited but not yet reaped by its new parent, does not)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def test_a_program_whose_launcher_is_killed_stops_within_5s(tmp_path):
    import subprocess
    import sys

    with subprocess.Popen([sys.executable, "-c", _PARENT, str(tmp_path)], stdout=subprocess.PIPE, text=True) as parent:
        try:
            router = int(parent.stdout.readline())
            time.sleep(1.0)
            assert _alive(router)          # the guard does not stop a program whose parent is there
            parent.kill()                  # SIGKILL: the launcher cleans up nothing
            parent.wait(timeout=10)
            t_end = time.monotonic() + 5.0
            while _alive(router) and time.monotonic() < t_end:
                time.sleep(0.1)
            gone = not _alive(router)
        finally:
            parent.kill()
    if not gone:
        os.kill(router, signal.SIGKILL)
    assert gone, (tmp_path / "router.log").read_text()


_STALLED = """
import sys, time, zenoh
c = zenoh.Config()
c.insert_json5("mode", '"client"')
c.insert_json5("connect/endpoints", '["tcp/127.0.0.1:%s"]' % sys.argv[1])
c.insert_json5("scouting/multicast/enabled", "false")
s = zenoh.open(c)
sub = s.declare_subscriber("flood/**", lambda sample: None)
print("up", flush=True)
time.sleep(120)
"""


def test_a_router_stops_within_3s_of_sigterm_while_a_client_that_does_not_read_has_data_queued(fleet):
    import subprocess
    import sys

    import zenoh

    from roverbed.fleet.transport import CLOSE_WAIT_S, TransportConfig

    # a client that stops reading (SIGSTOP: as a stalled program would) while a flood for it fills the
    # router's queue towards it; Zenoh's own session close would wait 10 s for that link, then fail
    cfg = TransportConfig.loopback(fleet.port, fleet=fleet.fleet).zenoh_config()
    with subprocess.Popen([sys.executable, "-c", _STALLED, str(fleet.port)], stdout=subprocess.PIPE,
                          text=True) as stalled, zenoh.open(cfg) as flooder:
        try:
            assert stalled.stdout.readline().strip() == "up"
            pub = flooder.declare_publisher("flood/x", congestion_control=zenoh.CongestionControl.DROP)
            time.sleep(0.3)
            os.kill(stalled.pid, signal.SIGSTOP)
            t_end = time.monotonic() + 0.5
            while time.monotonic() < t_end:
                pub.put(b"x" * 1000)
            router = fleet.procs["router"]
            sent = time.monotonic()
            os.killpg(router.pid, signal.SIGTERM)
            router.wait(timeout=20)
            took = time.monotonic() - sent
        finally:
            stalled.kill()
    assert router.returncode == 0
    assert took < CLOSE_WAIT_S + 1.0, took
    assert "did not close within" in fleet.output("router")  # it was that case: the bound cut the close short


_WAITS_FOR_ITS_STOP = """
import threading
from roverbed.experiments.fleet import _stop_on_signals, _wait_stopped
with _stop_on_signals() as stop:
    other = threading.Event()
    threading.Thread(target=lambda: [other.wait(0.5) for _ in range(240)], daemon=True).start()
    print("up", flush=True)
    _wait_stopped(stop, None)   # as the router waits
print("stopped", flush=True)
"""


def test_a_sigterm_taken_by_another_thread_than_the_main_one_still_stops_a_waiting_program_within_2s():
    import ctypes
    import subprocess
    import sys

    tgkill = getattr(ctypes.CDLL(None, use_errno=True), "tgkill", None)
    if tgkill is None:
        pytest.skip("no tgkill in this libc")
    # the kernel gives a process's signal to any of its threads; Python runs the handler in the main
    # thread only, which a wait without a timeout would never leave (the router's missed SIGTERM)
    with subprocess.Popen([sys.executable, "-c", _WAITS_FOR_ITS_STOP], stdout=subprocess.PIPE, text=True) as p:
        try:
            assert p.stdout.readline().strip() == "up"
            other = next(int(t) for t in os.listdir(f"/proc/{p.pid}/task") if int(t) != p.pid)
            sent = time.monotonic()
            assert tgkill(p.pid, other, signal.SIGTERM) == 0
            p.wait(timeout=10)
            took = time.monotonic() - sent
        finally:
            p.kill()
        said = p.stdout.read()
    assert p.returncode == 0 and "stopped" in said
    assert took < 2.0, took  # the handler within a poll (0.1 s), then the exit; the untimed wait: never
