"""The live page's server: snapshots of a base on a fake bus, the token and Origin checks, replay frames."""

import json
import math

import numpy as np
import pytest

from roverbed.fleet.base import BaseStation
from roverbed.fleet.messages import Command, RoverState, Truth
from roverbed.runlog import RunLogWriter, read_log
from roverbed.sim.scenario import load_scenario
from roverbed.view import LiveSource, ReplaySource, ViewServer, shown_modes

from fleetprocs import FakeBus, write_mission

pytest.importorskip("httpx2")
from starlette.testclient import TestClient  # noqa: E402

T0 = 1_000.0
ROVERS = [dict(id=1, x=2.0, y=2.0, h=0.0, wp="[[3.0, 2.0], [4.0, 2.0]]"),
          dict(id=2, x=2.0, y=4.0, h=0.0, wp="[[3.0, 4.0]]"),
          dict(id=5, x=2.0, y=6.0, h=0.0, wp="[[3.0, 6.0]]")]


class Clock:
    def __init__(self, t):
        self.t = t

    def __call__(self):
        return self.t


def state(rid, t, x, y, mode, reason=None, plan_id=None, **kw):
    return RoverState(rid, t, np.array([x, y]), np.array([0.3, 0.4]), 0.5, mode, "ok", 0.02, plan_id, 1, 2,
                      0.0, 0.0, 0.012, reason=reason, **kw)


@pytest.fixture
def base(tmp_path):
    sc = load_scenario(str(write_mission(tmp_path / "m.toml", ROVERS)))
    bus = FakeBus()
    bus.reasons = []
    clock = Clock(T0)
    b = BaseStation(bus, sc, tmp_path / "out", lead_s=2.0, clock=clock)
    yield b
    b.writer.close()


def test_snapshot_has_one_column_entry_per_rover_with_the_states_the_base_heard(base):
    clock = base.clock
    clock.t = T0 + 5.0
    on_state = base.bus.handlers["roverbed/t/rover/*/state"]
    on_state("roverbed/t/rover/1/state", state(1, T0 + 4.9, 2.5, 2.1, "running", battery_v=12.25,
                                               plan_id=base.plan_id(1)))
    on_state("roverbed/t/rover/2/state", state(2, T0 + 4.9, 2.2, 4.0, "estopped", "emergency stop",
                                               plan_id=base.plan_id(2)))
    base.bus.handlers["roverbed/t/world/truth"]("roverbed/t/world/truth",
                                                Truth(T0 + 4.95, np.array([5, 1]), np.array([[9.0, 9.5, 0.0],
                                                                                             [2.51, 2.11, 0.1]])))
    snap = LiveSource(base).snapshot(refused=3)
    json.dumps(snap, allow_nan=False)  # what goes on the WebSocket: strict JSON
    assert snap["id"] == [1, 2, 5]
    for k in ("x", "y", "heading", "speed", "mode", "shown", "fix_age", "health", "cross_track", "battery_v",
              "target", "n_waypoints", "truth_x", "truth_y"):
        assert len(snap[k]) == 3, k
    assert snap["t"] == pytest.approx(3.0)  # 5 s after the clock's start, t0 = start + lead 2 s
    assert (snap["x"][0], snap["y"][0]) == (2.5, 2.1) and (snap["x"][1], snap["y"][1]) == (2.2, 4.0)
    assert snap["speed"][0] == pytest.approx(0.5)  # |(0.3, 0.4)|
    assert snap["shown"] == ["driving", "estopped", "unknown"] and snap["mode"][2] == "unknown"
    assert snap["battery_v"] == [12.25, None, None] and snap["cross_track"][:2] == [0.012, 0.012]
    assert snap["n_waypoints"] == [2, 1, 1] and snap["target"][:2] == [1, 1]
    assert snap["truth_x"] == [2.51, None, 9.0] and snap["truth_y"] == [2.11, None, 9.5]
    assert snap["refused"] == 3


def test_shown_mode_follows_mode_reason_and_age():
    modes = ["running", "armed", "finished", "stopped", "stopped", "stopped", "estopped", "running", "unknown"]
    reasons = [None, None, None, "stop command", "fix lost", "link lost", "emergency stop", None, None]
    ages = [0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 5.0, 1.5, math.nan]
    assert shown_modes(modes, reasons, ages, stale_s=1.0) == [
        "driving", "holding", "holding", "stopped", "fix lost", "link lost", "estopped", "link lost", "unknown"]


def _client(base, port=8765):
    server = ViewServer(LiveSource(base), port=port, token="s3cret")
    return server, TestClient(server.app, base_url=f"http://127.0.0.1:{port}")


def _commands(bus):
    return [(k, m) for k, m in bus.sent if isinstance(m, Command)]


def test_command_without_the_token_or_from_a_foreign_origin_is_refused_and_counted(base):
    server, client = _client(base)
    body = {"action": "estop", "rover": None}
    assert client.post("/command", json=body).status_code == 403
    assert client.post("/command", json=body, headers={"X-Roverbed-Token": "guess"}).status_code == 403
    assert client.post("/command", json=body, headers={"X-Roverbed-Token": "s3cret",
                                                       "Origin": "http://evil.example"}).status_code == 403
    assert client.post("/command", json={"action": "selfdestruct"},
                       headers={"X-Roverbed-Token": "s3cret"}).status_code == 400
    assert client.post("/command", json={"action": "stop", "rover": 99},
                       headers={"X-Roverbed-Token": "s3cret"}).status_code == 400
    assert client.get("/room").status_code == 403
    assert client.post("/command", json=body, headers={"X-Roverbed-Token": "s3cret", "Host": "192.168.1.5:8765",
                                                       "Origin": "http://evil.example"}).status_code == 403
    assert _commands(base.bus) == []  # nothing reached the fleet
    assert server.refused == {"no token": 2, "wrong token": 1, "foreign origin": 2, "bad request": 2}


def test_command_with_the_token_and_own_origin_goes_through_the_bases_command(base):
    server, client = _client(base)
    r = client.post("/command", json={"action": "estop", "rover": 2},
                    headers={"X-Roverbed-Token": "s3cret", "Origin": "http://127.0.0.1:8765"})
    assert r.status_code == 200
    r = client.post("/command", json={"action": "stop", "rover": None}, headers={"X-Roverbed-Token": "s3cret"})
    assert r.status_code == 200
    r = client.post("/command", json={"action": "release", "rover": 2}, headers={  # the page on a LAN address
        "X-Roverbed-Token": "s3cret", "Host": "192.168.1.5:8765", "Origin": "http://192.168.1.5:8765"})
    assert r.status_code == 200
    sent = _commands(base.bus)
    assert [(k, m.action, m.rover) for k, m in sent] == [("roverbed/t/rover/2/command", "estop", 2),
                                                          ("roverbed/t/command", "stop", None),
                                                          ("roverbed/t/rover/2/command", "release", 2)]
    assert [m.seq for _, m in sent] == [1, 2, 3]  # the base's own sequence: its orders
    assert server.refused == {} and server.commands == {"estop": 1, "stop": 1, "release": 1}


def test_websocket_without_the_token_is_refused_and_with_it_gets_room_plans_snapshots(base):
    from starlette.websockets import WebSocketDisconnect

    server, client = _client(base)
    with client:  # the lifespan runs the snapshot producer
        with pytest.raises(WebSocketDisconnect):
            with client.websocket_connect("/ws?token=nope") as ws:
                ws.receive_text()
        assert server.refused == {"wrong token": 1}
        with client.websocket_connect("/ws?token=s3cret") as ws:
            kinds = [json.loads(ws.receive_text())["type"] for _ in range(3)]
    assert kinds == ["room", "plans", "snapshot"]


def _small_log(path):
    ids = np.array([3, 7])
    with RunLogWriter(path, metadata={"scenario": "t", "seed": "1"}) as w:
        for k, t in enumerate([0.0, 0.5, 1.0, 1.5]):
            x = np.array([1.0 + 0.1 * k, 2.0 - 0.2 * k])
            if k == 2:
                x[1] = np.nan  # rover 7 missing from this record: it keeps its last position
            w.write("/rover/estimate", t, rover=ids, time=np.full(2, t), x=x, y=np.array([5.0, 6.0 + k]),
                    vx=np.zeros(2), vy=np.zeros(2), heading=np.array([0.0, 1.0]))
    return read_log(path)


def test_replay_frame_is_the_log_record_at_or_before_the_time(tmp_path):
    src = ReplaySource(_small_log(tmp_path / "run.mcap"))
    f = src.frame(0.7)
    assert f["t"] == 0.5 and f["id"] == [3, 7]
    assert f["x"] == [1.1, 1.8] and f["y"] == [5.0, 7.0]
    f = src.frame(1.2)
    assert f["t"] == 1.0 and f["x"] == [1.2, 1.8] and f["y"] == [5.0, 8.0]  # rover 7's x held from t = 0.5
    assert src.frame(-3.0)["t"] == 0.0 and src.frame(99.0)["t"] == 1.5
    assert src.span()["t0"] == 0.0 and src.span()["t1"] == 1.5 and src.span()["count"] == 4


def test_replay_frames_are_served_by_time_with_the_token(tmp_path):
    server = ViewServer(ReplaySource(_small_log(tmp_path / "run.mcap")), port=8766, token="tok")
    client = TestClient(server.app, base_url="http://127.0.0.1:8766")
    assert client.get("/frame?t=1.0").status_code == 403
    r = client.get("/frame?t=1.0&token=tok")
    assert r.status_code == 200 and r.json()["x"] == [1.2, 1.8]
    assert client.get("/frame?t=abc&token=tok").status_code == 400
    assert client.post("/command", json={"action": "estop"}, headers={"X-Roverbed-Token": "tok"}).status_code == 400
    assert client.get("/").text.startswith("<!doctype html>")


def test_a_view_port_that_cannot_be_served_is_one_line_and_exit_2(tmp_path, capsys):
    import socket

    from roverbed.cli import main

    mission = write_mission(tmp_path / "m.toml", ROVERS)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        taken = s.getsockname()[1]
        assert main(["base", str(mission), "--out", str(tmp_path / "o"), "--view", str(taken)]) == 2
    assert main(["live", str(mission), "--out", str(tmp_path / "o"), "--view", "70000"]) == 2
    assert main(["view", str(tmp_path / "missing.mcap")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"roverbed: error: --view {taken}: cannot serve on 127.0.0.1:{taken} (Address already in use)",
                   "roverbed: error: --view 70000: expected a TCP port in [1, 65535]",
                   f"roverbed: error: {tmp_path / 'missing.mcap'}: no such run log"]
    assert not (tmp_path / "o").exists()  # refused before anything ran
