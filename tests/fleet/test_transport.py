import threading
import time

import pytest

from roverbed.experiments.fleet import free_port
from roverbed.fleet.messages import Command, WheelCommand, key
from roverbed.fleet.transport import Bus, TransportConfig


def _wait(cond, timeout=3.0):
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end and not cond():
        time.sleep(0.01)
    return cond()


def _pair(mode):
    port = free_port()
    if mode == "peer":  # peer to peer: one listens, the other connects, no multicast
        a = Bus(TransportConfig(mode="peer", listen=(f"tcp/127.0.0.1:{port}",), multicast=False, fleet="t"))
        b = Bus(TransportConfig(mode="peer", connect=(f"tcp/127.0.0.1:{port}",), multicast=False, fleet="t"))
        return [a, b], a, b
    r = Bus(TransportConfig.loopback(port, listen=True, mode="router", fleet="t"))
    a = Bus(TransportConfig.loopback(port, fleet="t"))
    b = Bus(TransportConfig.loopback(port, fleet="t"))
    return [r, a, b], a, b


@pytest.mark.parametrize("mode", ["peer", "router"])
def test_valid_messages_pass_and_bad_ones_are_counted(mode):
    buses, a, b = _pair(mode)
    got = []
    lock = threading.Lock()
    try:
        def on(k, m):
            with lock:
                got.append((k, m))

        def boom(k, m):
            raise RuntimeError("handler bug")

        a.subscribe(key("t", "rover", "*", "wheels"), on, expect="wheels")
        a.subscribe(key("t", "command"), boom, expect="command")
        k = key("t", "rover", 4, "wheels")
        # Zenoh drops what is published before its route exists: warm the very publisher used below
        # (a fixed sleep is a race on a loaded machine)
        # (wheel commands are telemetry a congested link may drop; this test is about validation, so
        # it sends them reliably)
        assert _wait(lambda: b.publish(k, WheelCommand(4, 0.0, 0.0, 0.0), droppable=False) or bool(got), timeout=10.0)
        time.sleep(0.1)
        with lock:
            got.clear()  # (a late warm-up message, t = 0, is left out below)
        b.publish(k, WheelCommand(4, 1.0, 0.2, 0.0), droppable=False)
        b.publish_raw(k, b"junk")
        b.publish(k, Command("stop", 1.0))                 # the wrong kind on this key
        b.publish(key("t", "command"), Command("stop", 1.0))  # a handler that raises
        b.publish(k, WheelCommand(4, 2.0, 0.3, 0.1), droppable=False)  # and the next valid one still arrives
        assert _wait(lambda: len([m for _, m in got if m.t != 0.0]) == 2 and a.rejected == 3)
    finally:
        for x in reversed(buses):
            x.close()
    got = [(k_, m) for k_, m in got if m.t != 0.0]
    assert [m.t for _, m in got] == [1.0, 2.0] and got[0][0] == k
    assert any("not JSON" in r for r in a.reasons)
    assert any("expected a roverbed.wheels message" in r for r in a.reasons)
    assert any("handler failed: RuntimeError: handler bug" in r for r in a.reasons)


def test_config_validation():
    with pytest.raises(ValueError, match="`mode`"):
        TransportConfig(mode="mesh")
    with pytest.raises(ValueError, match="`listen`"):
        TransportConfig(listen="tcp/127.0.0.1:1")
    with pytest.raises(ValueError, match="a client needs a router"):
        TransportConfig(mode="client", multicast=False)
    c = TransportConfig.loopback(7447)
    assert c.connect == ("tcp/127.0.0.1:7447",) and not c.multicast and c.mode == "client"


def test_command_program_waits_for_a_listener_then_delivers(capsys):
    from roverbed.cli import main

    port = free_port()
    got = []
    rover = Bus(TransportConfig(mode="peer", listen=(f"tcp/127.0.0.1:{port}",), multicast=False, fleet="c"))
    try:
        rover.subscribe(key("c", "command"), lambda k, m: got.append(m), expect="command")
        assert main(["command", "estop", "--fleet", "c", "--mode", "peer", "--connect", f"tcp/127.0.0.1:{port}",
                     "--no-multicast"]) == 0
        assert _wait(lambda: len(got) >= 1)
    finally:
        rover.close()
    assert {m.action for m in got} == {"estop"} and "sent estop to every rover" in capsys.readouterr().out


def test_command_program_says_so_when_nobody_listens(capsys):
    from roverbed.experiments.fleet import send_command

    port = free_port()
    lone = TransportConfig(mode="peer", listen=(f"tcp/127.0.0.1:{port}",), multicast=False, fleet="nobody")
    assert send_command("stop", lone, wait_s=0.5) == 1
    assert "no rover listens" in capsys.readouterr().err


def test_a_client_started_before_its_router_joins_once_the_router_is_up():
    port = free_port()
    box = {}

    def join():  # Zenoh's own default for a client is one attempt: it would fail at once here
        t0 = time.monotonic()
        box["bus"] = Bus(TransportConfig.loopback(port, fleet="j", join_timeout_s=5.0))
        box["took"] = time.monotonic() - t0

    t0 = time.monotonic()
    client = threading.Thread(target=join, daemon=True)
    client.start()
    time.sleep(0.8)
    assert client.is_alive()  # still trying
    router = Bus(TransportConfig.loopback(port, listen=True, mode="router", fleet="j"))
    up = time.monotonic() - t0
    try:
        client.join(timeout=5.0)
        assert "bus" in box
        # it tries again after 0.1 s, then each wait twice the last up to 1 s: joined within one wait
        # (and one attempt) of the router's start
        assert 0.8 <= box["took"] < up + 1.0 + 0.5, (box["took"], up)
        got = []
        router.subscribe(key("j", "command"), lambda k, m: got.append(m), expect="command")
        assert _wait(lambda: box["bus"].publish(key("j", "command"), Command("stop", 1.0)) or bool(got), timeout=5.0)
    finally:
        if "bus" in box:
            box["bus"].close()
        router.close()


def test_a_client_with_no_router_fails_after_its_join_timeout_with_the_reason():
    from roverbed.experiments.fleet import _bus
    from roverbed._validate import InputError

    port = free_port()
    t0 = time.monotonic()
    with pytest.raises(InputError, match=f"cannot join the network: no router at tcp/127.0.0.1:{port} within 0.6 s"):
        _bus(TransportConfig.loopback(port, fleet="j", join_timeout_s=0.6))
    assert 0.6 <= time.monotonic() - t0 < 2.0


def test_join_timeout_validation():
    for bad in (-1.0, float("nan"), float("inf"), True, "10", 1e6):
        with pytest.raises(ValueError, match="`join_timeout_s`"):
            TransportConfig.loopback(7447, join_timeout_s=bad)
