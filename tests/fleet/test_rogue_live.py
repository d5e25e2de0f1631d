"""A live fleet with its keys (``local_fleet``, as ``roverbed live`` runs it: router, world, rover programs and a
base as processes on loopback) and a rogue on the same router: a program with the plain ``zenoh`` package and no
keys. Everything it sends — e-stops, plans, commands, releases, wheel commands, states, truth, and replays of the
fleet's own messages it overhears — has no effect on the rovers or the log, and is refused and counted by the
programs; the same orders from the holder of the base's key work. The fleet encrypts its plans and states: the
rogue cannot read them. Truth is the world's simulated bodies."""

from __future__ import annotations

import json
import threading
import time
from dataclasses import replace

import numpy as np

from fleetprocs import wait_for, write_mission

FORGED_XY = (15.5, 15.5)
ROVERS = [dict(id=1, x=2.0, y=2.0, h=0.0, wp="[[4.5, 2.0]]"), dict(id=2, x=2.0, y=4.0, h=0.0, wp="[[4.5, 4.0]]")]


def _stats(text: str) -> dict:
    line = [ln for ln in text.splitlines() if ln.startswith("roverbed-stats ")][-1]
    return json.loads(line[len("roverbed-stats "):])


def _forged(fleet: str, now: float) -> list[tuple[str, dict]]:
    """Well-formed messages of every kind, without the fleet's keys."""
    def m(kind, **f):
        return {"schema": f"roverbed.{kind}", "version": 1, **f}
    plan = m("plan", rover=2, plan_id="test/2/guess", waypoints=[list(FORGED_XY)], speed=0.5, start_time=now,
             start=[2.0, 4.0, 0.0], first_waypoint=0, onboard={})
    state = m("state", rover=1, t=now, position=list(FORGED_XY), velocity=[3.0, 0.0], heading=0.0, mode="running",
              health="ok", fix_age=0.0, plan_id="test/1/guess", waypoint=0, n_waypoints=1, v=0.25, dv=0.0,
              cross_track=6.0)
    p = f"roverbed/{fleet}"
    return [
        (f"{p}/command", m("command", action="estop", t=now, rover=None, seq=1)),
        (f"{p}/rover/1/command", m("command", action="stop", t=now, rover=1, seq=1)),
        (f"{p}/rover/2/plan", plan),
        (f"{p}/rover/1/wheels", m("wheels", rover=1, t=now, v=0.5, dv=0.5)),
        (f"{p}/rover/1/state", state),
        (f"{p}/rover/2/heartbeat", m("heartbeat", sender="rover", t=now, rover=2, plan_id="test/2/guess", seq=1)),
        (f"{p}/world/truth", m("truth", t=now, rovers=[1, 2], pose=[[*FORGED_XY, 0.0], [*FORGED_XY, 0.0]])),
    ]


class Rogue:
    """A plain Zenoh client of the router: overhears the fleet's messages, sends forged and replayed ones."""

    def __init__(self, port: int, fleet: str):
        import zenoh

        c = zenoh.Config()
        c.insert_json5("mode", '"client"')
        c.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
        c.insert_json5("scouting/multicast/enabled", "false")
        self.fleet = fleet
        self.session = zenoh.open(c)
        self.heard: list[tuple[str, bytes]] = []
        self._lock = threading.Lock()
        self._sub = self.session.declare_subscriber(f"roverbed/{fleet}/**", self._on)

    def _on(self, sample) -> None:
        with self._lock:
            if len(self.heard) < 5000:
                self.heard.append((str(sample.key_expr), sample.payload.to_bytes()))

    def put(self, key: str, payload: bytes) -> None:
        self.session.put(key, payload)

    def attack(self, rounds: int) -> int:
        """Forged messages, then replays of what it overheard (a genuine plan, command or state sent again)."""
        n = 0
        for _ in range(rounds):
            for k, msg in _forged(self.fleet, time.time()):
                self.put(k, json.dumps(msg).encode())
                n += 1
        with self._lock:
            heard = list(self.heard)
        for k, payload in heard[-300:]:
            self.put(k, payload)
            n += 1
        return n

    def close(self) -> None:
        self._sub.undeclare()
        self.session.close()


def test_a_rogue_without_the_keys_has_no_effect_and_the_base_key_holder_commands_the_fleet(tmp_path, capsys):
    from roverbed.experiments.fleet import local_fleet, send_command
    from roverbed.fleet.base import read_fleet_log
    from roverbed.fleet.messages import key
    from roverbed.fleet.transport import Bus

    mission = write_mission(tmp_path / "m.toml", ROVERS, duration=40.0)
    out = tmp_path / "run"
    with local_fleet(str(mission), out, fleet="rogue", encrypt=True) as lf:
        rogue = Rogue(lf.port, lf.fleet)
        watch = Bus(lf.transport(), role="base")  # a holder of the base's key, listening
        states: list = []
        watch.subscribe(key(lf.fleet, "rover", "*", "state"), lambda k, m: states.append(m), expect="state")
        try:
            base = lf.start("base", ["base", str(mission), "--out", str(out), "--lead", "1.0", *lf.net])
            assert wait_for(lambda: {m.rover for m in states[-20:] if m.mode == "running"} == {1, 2}, 30)
            time.sleep(0.5)
            t_attack = time.time()
            sent = rogue.attack(40)
            time.sleep(0.5)
            sent += rogue.attack(10)  # replays of what it heard meanwhile, and more forgeries
            time.sleep(0.3)
            after_attack = [m for m in states if m.t > t_attack]
            assert {m.mode for m in after_attack} == {"running"}  # no stop, no e-stop, no plan of the rogue
            assert {m.plan_id.split("/")[-1] for m in after_attack} != {"guess"}
            # `roverbed command` without the keys says it would be refused, and sends nothing
            assert send_command("estop", replace(lf.transport(), keys=None)) == 1
            # the base's key holder: the e-stop works, the rogue's release does not, the base's release does
            assert send_command("estop", lf.transport()) == 0
            assert wait_for(lambda: {m.rover for m in states[-10:] if m.mode == "estopped"} == {1, 2}, 2)
            for k, msg in _forged(lf.fleet, time.time()):
                if msg["schema"] == "roverbed.command":
                    rogue.put(k, json.dumps({**msg, "action": "release"}).encode())
            time.sleep(0.5)
            assert {m.mode for m in states[-10:]} == {"estopped"}
            assert send_command("release", lf.transport()) == 0 and send_command("start", lf.transport()) == 0
            base.wait(timeout=40)
            heard = list(rogue.heard)
        finally:
            rogue.close()
            watch.close()
        for p in lf.procs:  # let the others write their counts
            if p.poll() is None:
                p.terminate()
        for p in lf.procs:
            p.wait(timeout=15)
    from roverbed.fleet.messages import unpack_batch

    # the streams travel in batches (one message per block of rovers): the rogue reads their entries
    heard = [e for k, p in heard for e in (unpack_batch(p, k) if "/batch/" in k else [(k, p)])]
    genuine = [(k, p) for k, p in heard if b'\n{"s":' in p]  # the fleet's (the rogue hears its own too)
    plans = [p for k, p in genuine if k.endswith("/plan")]
    states_heard = [p for k, p in genuine if k.endswith("/state")]
    assert plans and len(states_heard) > 50
    assert not any(b"waypoints" in p or b"4.5" in p for p in plans)  # encrypted: the goals are not readable
    assert not any(b"position" in p for p in states_heard)
    assert any(b"roverbed.command" in p for k, p in genuine if k.endswith("command"))  # orders: signed, not secret
    assert "is authenticated and would refuse estop without its keys" in capsys.readouterr().err
    base_log = (out / "logs" / "base.log").read_text()
    assert "all rovers done" in base_log
    assert sent > 300
    # refused and counted where they arrived: at the rovers (orders), the world (wheels) and the base (states, truth)
    rover1, world, base_stats = (_stats((out / "logs" / f"{n}.log").read_text()) for n in ("rover-1", "world", "base"))
    assert rover1["refused"].get("unauthenticated", 0) >= 40 * 2  # the fleet's e-stop and rover 1's stop, each round
    assert rover1["refused"].get("replayed", 0) > 0  # the overheard orders sent again
    assert world["refused"].get("unauthenticated", 0) >= 40  # the wheel commands
    assert base_stats["refused"].get("unauthenticated", 0) >= 40 * 3  # states, heartbeats, truth
    assert base_stats["refused"].get("replayed", 0) > 0
    for text in (rover1, world, base_stats):
        assert set(text["refused"]) <= {"unauthenticated", "replayed", "stale"}, text["refused"]
    # nothing forged reached the log, and the rovers drove their own plans to their own goals
    log = read_fleet_log(out)
    events = [e["event"] for e in log.messages["/fleet/event"]]
    in_full = [e for e in events if e.startswith("refused: ")]
    counted = [e for e in events if e.startswith("refused ") and " messages in the last " in e]
    span = log.messages["/fleet/event"][-1]["t"] - log.messages["/fleet/event"][0]["t"]
    assert len(in_full) == 10 and 1 <= len(counted) <= span + 2  # the flood is counted, not copied, in the log
    est = log.table("/rover/estimate", ["x", "y"])
    truth = log.table("/rover/truth", ["time", "x", "y"])
    for t in (est, truth):
        assert np.nanmax(np.abs(t["x"])) < 10 and np.nanmax(np.abs(t["y"])) < 10
    last = [np.flatnonzero(np.isfinite(truth["x"][:, j]))[-1] for j in range(2)]
    final = np.array([[truth["x"][last[j], j], truth["y"][last[j], j]] for j in range(2)])
    assert np.hypot(*(final - [[4.5, 2.0], [4.5, 4.0]]).T).max() < 0.1
    speed = np.hypot(np.diff(truth["x"], axis=0), np.diff(truth["y"], axis=0)) / np.diff(truth["time"], axis=0)
    assert np.nanmax(speed) < 0.6  # never the rogue's 3 m/s, nor its wheels' spin
