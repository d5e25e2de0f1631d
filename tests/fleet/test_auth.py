"""The fleet's authentication (roverbed.fleet.auth) against its rules: who may send on which key, what a
trailer binds, replays and stale messages, the key files; and an authenticated bus over a real Zenoh
session on loopback refusing, and counting, what a program without the keys sends."""

from __future__ import annotations

import hashlib
import hmac
import json
import logging
import stat
import time

import numpy as np
import pytest

from roverbed._validate import InputError
from roverbed.fleet.auth import (FRESH_S, AuthError, Authenticator, add_rovers, init_keys, load_credentials,
                                 rule)

FLEET = "lab"
BODY = b'{"schema":"roverbed.command","version":1,"action":"estop","t":1.0,"rover":null,"seq":1}'


def k(*parts):
    return "/".join(["roverbed", FLEET, *map(str, parts)])


@pytest.fixture(scope="module")
def keys(tmp_path_factory):
    d = tmp_path_factory.mktemp("keys")
    init_keys(d, FLEET, [1, 2])
    return d


class Clock:
    def __init__(self, t=1.8e9):
        self.t = t

    def __call__(self):
        return self.t


def auth(keys, role, clock=None):
    return Authenticator(load_credentials(keys, FLEET, role), clock=clock or Clock())


def refused(a, key_expr, payload, **kw):
    with pytest.raises(AuthError) as e:
        a.open(key_expr, payload, **kw)
    return e.value.category


def test_the_rule_of_every_fleet_key_names_its_sender_from_the_key_alone():
    assert rule(FLEET, k("command")) == ("sig", "base", "")
    assert rule(FLEET, k("base", "heartbeat")) == ("sig", "base", "")
    assert rule(FLEET, k("neighbours")) == ("sig", "base", "")  # a phantom neighbour would steer rovers aside
    assert rule(FLEET, k("rover", 7, "plan")) == rule(FLEET, k("rover", 7, "command")) == ("sig", "base", "")
    assert rule(FLEET, k("rover", 7, "state")) == rule(FLEET, k("rover", 7, "heartbeat")) == ("mac", "base", "rover:7")
    assert rule(FLEET, k("rover", 7, "wheels")) == rule(FLEET, k("rover", 7, "sensor")) == ("mac", "world", "rover:7")
    assert rule(FLEET, k("world", "truth")) == ("mac", "base", "world")
    for other in (k("rover", "07", "state"), k("rover", "x", "state"), k("rover", "²", "state"), k("rover", 7, "state", "more"),
                  k("anything"), "roverbed/other/command", "lab/igps/1"):
        assert rule(FLEET, other) is None, other


def test_each_program_can_send_exactly_on_the_keys_of_its_role_and_its_links(keys):
    progs = {"base": auth(keys, "base"), "world": auth(keys, "world"), "rover 1": auth(keys, [1])}
    hears = {"sig": auth(keys, [2]), ("base", "rover:1"): auth(keys, "base"), ("base", "rover:2"): auth(keys, "base"),
             ("base", "world"): auth(keys, "base"), ("world", "rover:1"): auth(keys, [1]),
             ("world", "rover:2"): auth(keys, [2])}
    orders = [k("command"), k("base", "heartbeat"), k("neighbours"), k("rover", 1, "plan"), k("rover", 2, "command")]
    streams = {(s, r): k("rover", r, s) for s in ("state", "heartbeat", "wheels", "sensor") for r in (1, 2)}
    may = {  # orders: the base alone; a stream: either end of its link (the key is theirs)
        "base": orders + [streams[s, r] for s in ("state", "heartbeat") for r in (1, 2)] + [k("world", "truth")],
        "world": [streams[s, r] for s in ("wheels", "sensor") for r in (1, 2)] + [k("world", "truth")],
        "rover 1": [streams[s, 1] for s in ("state", "heartbeat", "wheels", "sensor")],
    }
    every = orders + list(streams.values()) + [k("world", "truth")]
    for name, a in progs.items():
        for key in every:
            how = rule(FLEET, key)
            if key in may[name]:
                assert hears["sig" if how[0] == "sig" else how[1:]].open(key, a.seal(key, BODY)) == BODY, (name, key)
            else:
                with pytest.raises(ValueError):
                    a.seal(key, BODY)


def test_a_signature_is_checked_with_the_base_public_key_only(keys):
    r1, r2 = auth(keys, [1]), auth(keys, [2])
    order = auth(keys, "base").seal(k("command"), BODY)
    assert r1.open(k("command"), order) == BODY and r2.open(k("command"), order) == BODY
    other = keys.parent / "other-fleet"
    init_keys(other, FLEET, [1])  # another fleet of the same name: its base is not ours
    foreign = auth(other, "base").seal(k("command"), BODY)
    assert refused(r1, k("command"), foreign) == "forged"


def test_the_tag_binds_the_key_the_body_the_time_and_the_sequence_number(keys):
    base, r1 = auth(keys, "base"), auth(keys, [1])
    sealed = base.seal(k("rover", 1, "plan"), BODY)
    body, trailer = sealed.rsplit(b"\n", 1)
    tr = json.loads(trailer)
    assert refused(auth(keys, [1]), k("rover", 1, "command"), sealed) == "forged"  # moved to another key
    assert refused(r1, k("rover", 1, "plan"), body.replace(b"estop", b"start") + b"\n" + trailer) == "forged"
    for field, value in (("t", tr["t"] + 1), ("n", tr["n"] + 1), ("s", "0" * 16)):
        bad = {**tr, field: value}
        assert refused(r1, k("rover", 1, "plan"), body + b"\n" + json.dumps(bad).encode()) == "forged", field
    assert r1.open(k("rover", 1, "plan"), sealed) == BODY  # untouched, it passes


def test_a_mac_made_with_another_rovers_key_is_refused(keys):
    base = auth(keys, "base")
    r2 = auth(keys, [2])
    # rover 2's program holds the keys of rover 2: a state it seals for rover 1's key does not check
    k2 = load_credentials(keys, FLEET, [2]).link("base", "rover:2")
    sealed = r2.seal(k("rover", 2, "state"), BODY)
    body, trailer = sealed.rsplit(b"\n", 1)
    tr = json.loads(trailer)
    data = b"\n".join((b"roverbed-auth-1", k("rover", 1, "state").encode(), f"{tr['s']}|{tr['n']}|{tr['t']}|0".encode(),
                       body))
    tr["x"] = hmac.digest(k2, data, hashlib.sha256)[:16].hex()
    assert refused(base, k("rover", 1, "state"), body + b"\n" + json.dumps(tr).encode()) == "forged"


@pytest.mark.parametrize("payload, category", [
    (BODY, "unauthenticated"),
    (BODY + b"\nnot json", "malformed"),
    (BODY + b'\n{"s":"ab","n":1,"t":1,"x":"zz"}', "malformed"),
    (BODY + b'\n{"s":"ab","n":1,"t":1,"x":"00","extra":1}', "malformed"),
    (BODY + b'\n{"s":"","n":1,"t":1,"x":"00"}', "malformed"),
    (BODY + b'\n{"s":"ab","n":-1,"t":1,"x":"00"}', "malformed"),
    (BODY + b"\n" + b"x" * 500, "malformed"),
    (BODY + b'\n{"s":"ab","n":1,"t":1800000000000000,"x":"' + b"00" * 64 + b'"}', "forged"),
])
def test_a_message_without_a_valid_trailer_is_refused_by_category(keys, payload, category):
    assert refused(auth(keys, [1]), k("command"), payload) == category


def test_a_key_without_a_rule_is_refused_unless_the_link_is_named(keys):
    d = keys
    bridge, r1 = auth(d, "positioning"), auth(d, [1])
    fix_key = "lab/igps/1"
    with pytest.raises(ValueError):
        bridge.seal(fix_key, BODY)
    sealed = bridge.seal(fix_key, BODY, link=("positioning", "rover:1"))
    assert refused(r1, fix_key, sealed) == "unauthorized"
    assert r1.open(fix_key, sealed, link=("positioning", "rover:1")) == BODY
    assert refused(auth(d, [2]), fix_key, sealed, link=("positioning", "rover:2")) == "forged"


def test_stale_messages_are_refused_either_side_of_the_window(keys):
    send_clock, recv_clock = Clock(), Clock()
    base, r1 = auth(keys, "base", send_clock), auth(keys, [1], recv_clock)
    old = base.seal(k("command"), BODY)
    recv_clock.t += FRESH_S + 0.1
    assert refused(r1, k("command"), old) == "stale"
    send_clock.t = recv_clock.t + FRESH_S + 0.1  # from the future
    assert refused(r1, k("command"), base.seal(k("command"), BODY)) == "stale"
    send_clock.t = recv_clock.t - FRESH_S + 0.5
    assert r1.open(k("command"), base.seal(k("command"), BODY)) == BODY


def test_replays_are_refused_and_reordering_within_the_window_is_not(keys):
    r1 = auth(keys, [1])
    base = auth(keys, "base")
    msgs = [base.seal(k("command"), BODY) for _ in range(100)]
    order = np.random.default_rng(5).permutation(40)  # 40 < 64: any order of them passes once
    for i in order:
        assert r1.open(k("command"), msgs[i]) == BODY
    for i in order[:10]:
        assert refused(r1, k("command"), msgs[i]) == "replayed"
    assert r1.open(k("command"), msgs[99]) == BODY
    assert refused(r1, k("command"), msgs[99 - 64]) == "replayed"  # older than the window: refused too
    # the same message on another key is another stream, but its tag binds the key it was made for
    assert refused(r1, k("rover", 1, "command"), msgs[50]) == "forged"
    # a new session of the sender (a restarted base) is heard from its first message on
    assert r1.open(k("command"), auth(keys, "base").seal(k("command"), BODY)) == BODY


def test_encrypted_plans_and_states_are_read_only_with_the_rovers_key(keys):
    base = Authenticator(load_credentials(keys, FLEET, "base"), clock=Clock(), encrypt=True)
    r1 = Authenticator(load_credentials(keys, FLEET, [1]), clock=Clock(), encrypt=True)
    plan = b'{"schema":"roverbed.plan","waypoints":[[4.5,2.0]]}'
    for sender, receiver, key in ((base, r1, k("rover", 1, "plan")), (r1, base, k("rover", 1, "state"))):
        sealed = sender.seal(key, plan)
        assert b"waypoints" not in sealed and b"4.5" not in sealed  # what a listener sees
        assert receiver.open(key, sealed) == plan
    # orders to every rover and the other streams are signed or tagged, not secret
    assert b"estop" in base.seal(k("command"), BODY)
    assert BODY in r1.seal(k("rover", 1, "wheels"), BODY)
    # the world holds no key of rover 1's plans: it cannot read one, though the signature is good
    world = Authenticator(load_credentials(keys, FLEET, "world"), clock=Clock())
    assert refused(world, k("rover", 1, "plan"), base.seal(k("rover", 1, "plan"), plan)) == "unauthorized"
    # an unencrypting sender's plan is still read
    assert r1.open(k("rover", 1, "plan"), auth(keys, "base").seal(k("rover", 1, "plan"), plan)) == plan


def test_keys_are_secret_files_and_are_not_overwritten(keys, tmp_path):
    files = init_keys(tmp_path / "k", "lab2", [3])
    names = sorted(p.name for p in files)
    assert names == ["base.key", "fleet.toml", "positioning.key", "rover-3.key", "world.key"]
    for p in files:
        if p.suffix == ".key":
            assert stat.S_IMODE(p.stat().st_mode) == 0o600, p
    assert stat.S_IMODE((tmp_path / "k").stat().st_mode) == 0o700
    with pytest.raises(FileExistsError):
        init_keys(tmp_path / "k", "lab2", [3])
    before = (tmp_path / "k" / "rover-3.key").read_text()
    add_rovers(tmp_path / "k", [4])
    assert (tmp_path / "k" / "rover-3.key").read_text() == before
    # a rover added later shares its keys with the base and the world as the first ones do
    r4 = Authenticator(load_credentials(tmp_path / "k", "lab2", [4]), clock=Clock())
    base = Authenticator(load_credentials(tmp_path / "k", "lab2", "base"), clock=Clock())
    key4 = "roverbed/lab2/rover/4/state"
    assert base.open(key4, r4.seal(key4, BODY)) == BODY


@pytest.mark.parametrize("role, edit, words", [
    ("base", None, "not of 'other'"),
    ([9], None, "rover-9.key: no such key file"),
    ("world", ("world.key", lambda t: t.replace('role = "world"', 'role = "base"')), "not a world key file"),
    ("base", ("base.key", lambda t: t.replace("signing", "#signing")), "missing field 'signing'"),
    ([1], ("rover-1.key", lambda t: t.replace("rover = 1", "rover = 2")), "not of rover 1"),
    ([1], ("rover-1.key", lambda t: t.replace('world = "', 'world = "zz')), "expected 64 hex digits"),
    ("base", ("fleet.toml", lambda t: t.replace("base_public", "#")), "base_public"),
])
def test_bad_key_files_are_refused_with_a_line_naming_the_file(tmp_path, role, edit, words):
    d = tmp_path / "k"
    init_keys(d, FLEET, [1])
    if edit is not None:
        p = d / edit[0]
        p.write_text(edit[1](p.read_text()))
    fleet = "other" if edit is None and role == "base" else FLEET
    with pytest.raises(InputError, match=None) as e:
        load_credentials(d, fleet, role)
    assert words in str(e.value) and "\n" not in str(e.value)


# --- over a real Zenoh session on loopback ------------------------------------------------------------------

def test_an_authenticated_bus_refuses_and_counts_what_comes_without_the_keys_and_logs_it_once(keys, caplog):
    from roverbed.experiments.fleet import free_port
    from roverbed.fleet.messages import Command, key
    from roverbed.fleet.transport import Bus, TransportConfig

    port = free_port()
    net = dict(fleet=FLEET, keys=str(keys))
    router = Bus(TransportConfig.loopback(port, listen=True, mode="router", fleet=FLEET))
    rover = Bus(TransportConfig.loopback(port, **net), role=(1,))
    base = Bus(TransportConfig.loopback(port, **net), role="base")
    plain = Bus(TransportConfig.loopback(port, fleet=FLEET))  # no keys: what any program could send
    got = []
    try:
        rover.subscribe(key(FLEET, "command"), lambda _k, m: got.append(m), expect="command")
        assert base.wait_for_subscribers(key(FLEET, "command"), 5)
        with caplog.at_level(logging.WARNING, logger="roverbed.fleet.transport"):
            for i in range(200):
                plain.publish(key(FLEET, "command"), Command("estop", time.time(), None, i))
            base.publish(key(FLEET, "command"), Command("estop", time.time(), None, 1))
            t_end = time.monotonic() + 5
            while (not got or rover.rejected < 200) and time.monotonic() < t_end:
                time.sleep(0.01)
            assert [m.seq for m in got] == [1] and got[0].action == "estop"
            assert rover.refused == {"unauthenticated": 200} and rover.rejected == 200
            rover.close()
        lines = [r.getMessage() for r in caplog.records if "refused" in r.getMessage()]
        assert len(lines) == 2, lines  # the first in full, the other 199 in one summary (at close)
        assert "no authentication trailer" in lines[0] and lines[1].startswith("refused 199 messages (199 unauthenticated)")
    finally:
        for b in (plain, base, rover, router):
            b.close()
