"""Batches (roverbed.fleet.messages, roverbed.fleet.transport): the per-rover streams of one step as one
message per block of ten rover ids, each entry checked as a message on its own key is — framing,
the key's kind and block, the schema, the authentication — and refused and counted alone; and the
encodings and decodings the streams take the quick way, held equal to the general ones."""

from __future__ import annotations

import math
import threading
import time

import msgspec
import numpy as np
import pytest

from roverbed.experiments.fleet import free_port
from roverbed.fleet.auth import init_keys
from roverbed.fleet.messages import (BATCH_BLOCK, MAX_BATCH_ENTRIES, MessageError, NeighbourStates, RoverState,
                                     SensorSample, WheelCommand, _decode, batch_key, decode, encode, encode_rows,
                                     key, pack_batch, unpack_batch)
from roverbed.fleet.transport import Bus, TransportConfig

FLEET = "bt"


def _state(rover, t=1.8e9, x=1.0):
    return RoverState(rover, t, np.array([x, 2.0]), np.array([0.25, 0.0]), 0.1, "running", "ok", 0.02, "p", 1, 8,
                      0.25, 0.01, 0.001, 0.1, None, None, "b")


def _wait(cond, timeout=5.0):
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end and not cond():
        time.sleep(0.01)
    return cond()


# --- the format ------------------------------------------------------------------------------------------

def test_a_rover_goes_in_the_batch_of_its_block_of_ten_ids_and_only_the_streams_are_batched():
    # block k holds rovers (k − 1)·10 + 1 … k·10: the groups 1–10, 11–20 a mission's programs are made of
    assert BATCH_BLOCK == 10
    for rid, block in ((0, 0), (1, 1), (10, 1), (11, 2), (20, 2), (21, 3), (1_000_000, 100_000)):
        assert batch_key(key(FLEET, "rover", rid, "state")) == f"roverbed/{FLEET}/batch/state/{block}"
    for kind in ("sensor", "wheels", "heartbeat"):
        assert batch_key(key(FLEET, "rover", 5, kind)) == f"roverbed/{FLEET}/batch/{kind}/1"
    for k in (key(FLEET, "rover", 5, "plan"), key(FLEET, "rover", 5, "command"), key(FLEET, "command"),
              key(FLEET, "neighbours"), key(FLEET, "world", "truth"), f"roverbed/{FLEET}/rover/05/state",
              f"roverbed/{FLEET}/rover/x/state", f"roverbed/{FLEET}/rover/1000001/state"):
        assert batch_key(k) is None, k


def test_a_batch_round_trips_its_entries_byte_for_byte():
    rng = np.random.default_rng(3)
    entries = [(key(FLEET, "rover", r, "state"), bytes(rng.integers(0, 256, size=n, dtype=np.uint8)))
               for r, n in ((1, 0), (2, 1), (3, 700), (10, 5000))]
    entries.append((key(FLEET, "rover", 4, "state"), b'{"a":1}\n{"s":"x"}\n'))  # newlines, as a sealed message has
    assert unpack_batch(pack_batch(entries), f"roverbed/{FLEET}/batch/state/1") == entries
    assert unpack_batch(pack_batch([]), f"roverbed/{FLEET}/batch/state/1") == []


@pytest.mark.parametrize("payload, words", [
    (b"junk", "not a roverbed batch"),
    (pack_batch([("roverbed/bt/rover/1/state", b"abc")])[:-1], "cut short"),
    (pack_batch([("roverbed/bt/rover/1/state", b"abc")]) + b"\x00\x00", "cut short"),
    (pack_batch([("roverbed/bt/rover/1/state", b"")] * (MAX_BATCH_ENTRIES + 1)), f"more than {MAX_BATCH_ENTRIES}"),
    (pack_batch([("roverbed/bt/rover/1/state", b"x" * 1_000_001)]), "too large"),
    (b"roverbed.batch/1\n" + (2).to_bytes(4, "big") + (0).to_bytes(4, "big") + b"\xff\xfe", "not UTF-8"),
])
def test_a_malformed_batch_is_refused_whole_with_its_reason(payload, words):
    with pytest.raises(MessageError, match=words):
        unpack_batch(payload, "roverbed/bt/batch/state/1")


def test_encode_rows_gives_the_bytes_encode_gives_for_each_message():
    rng = np.random.default_rng(7)
    r, m = 6, 5
    pos, cov, sweep = rng.normal(size=(r, 3)), rng.normal(size=(r, 3, 3)), rng.normal(size=(r, m, 2))
    pos[1], sweep[2, 3] = np.nan, np.nan  # no fix; a transmitter not seen
    status = np.array([0, 1, 6, 2, 0, 255], dtype=np.uint8)
    ids = np.array([1, 2, 3, 17, 40, 1_000_000])
    rows = encode_rows(SensorSample, {"rover": ids, "position": pos, "covariance": cov, "status": status,
                                      "sweep": sweep}, {"t": 1.8e9 + 0.125})
    one_by_one = [encode(SensorSample(int(ids[i]), 1.8e9 + 0.125, pos[i], cov[i], int(status[i]), sweep[i]))
                  for i in range(r)]
    assert rows == one_by_one
    back = decode(rows[1], "sensor")
    assert back.rover == 2 and np.isnan(back.position).all() and np.array_equal(back.sweep, sweep[1])
    with pytest.raises(ValueError, match="once"):
        encode_rows(SensorSample, {"rover": ids}, {"t": 1.0})


def _fields_equal(a, b) -> bool:
    for name in a.__struct_fields__:
        x, y = getattr(a, name), getattr(b, name)
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            if not (np.asarray(x).dtype == np.asarray(y).dtype and np.array_equal(x, y, equal_nan=True)):
                return False
        elif not (x == y or (isinstance(x, float) and math.isnan(x) and isinstance(y, float) and math.isnan(y))):
            return False
    return type(a) is type(b)


def test_the_quick_decoding_of_the_streams_gives_what_the_general_one_gives():
    msgs = {"state": _state(3), "sensor": SensorSample(4, 1.0, np.array([1.0, np.nan, 0.0]), np.eye(3), 1,
                                                       np.array([[0.1, np.nan], [0.3, 0.4]])),
            "wheels": WheelCommand(5, 2.0, 0.25, -0.1, (0.1, 0.2, 0.3)),
            "neighbours": NeighbourStates(3.0, np.array([1, 2]), np.array([2.0, 2.5]), np.ones((2, 2)),
                                          np.zeros((2, 2)), np.array([0.4, 0.5]), 0.3, np.array([True, False]))}
    for kind, m in msgs.items():
        b = encode(m)
        assert _fields_equal(decode(b, kind), _decode(b, kind)), kind


@pytest.mark.parametrize("edit", [
    lambda d: d.update(version=2), lambda d: d.update(version=True), lambda d: d.update(schema="roverbed.plan"),
    lambda d: d.update(extra=1), lambda d: d.update(v=11.0), lambda d: d.update(rover=-1),
    lambda d: d.update(position=[1.0, 2.0, 3.0]), lambda d: d.update(mode="flying"), lambda d: d.pop("t"),
    lambda d: d.update(t=float("-0.5")), lambda d: d.update(health="x" * 201),
])
def test_a_state_the_quick_decoding_refuses_is_refused_with_the_general_reason(edit):
    d = msgspec.json.decode(encode(_state(3)))
    edit(d)
    b = msgspec.json.encode(d)
    with pytest.raises(MessageError) as general:
        _decode(b, "state")
    with pytest.raises(MessageError) as quick:
        decode(b, "state")
    assert str(quick.value) == str(general.value)


# --- over Zenoh ------------------------------------------------------------------------------------------

@pytest.fixture
def net(tmp_path):
    """A loopback router and what the tests open on it (closed at the end); ``keys`` their directory."""
    port = free_port()
    init_keys(tmp_path / "keys", FLEET, [1, 2, 3, 12])
    opened = [Bus(TransportConfig.loopback(port, listen=True, mode="router", fleet=FLEET))]

    def bus(role=None, keys=False):
        b = Bus(TransportConfig.loopback(port, fleet=FLEET, keys=str(tmp_path / "keys") if keys else None),
                role=role)
        opened.append(b)
        return b

    yield bus
    for b in reversed(opened):
        b.close()


def _collect(bus, key_expr, expect):
    got, lock = [], threading.Lock()

    def on(k, m):
        with lock:
            got.append((k, m))

    bus.subscribe(key_expr, on, expect=expect)
    return got


def test_messages_sent_batched_arrive_one_by_one_on_their_keys_and_a_rovers_subscriber_reads_only_its_own(net):
    sender, base, one = net(), net(), net()
    every = _collect(base, key(FLEET, "rover", "*", "state"), "state")
    only2 = _collect(one, key(FLEET, "rover", 2, "state"), "state")
    bk = batch_key(key(FLEET, "rover", 1, "state"))
    assert sender.wait_for_subscribers(bk, 5, droppable=True)
    assert sender.wait_for_subscribers(batch_key(key(FLEET, "rover", 12, "state")), 5, droppable=True)
    sent = []
    with sender.batched():
        for rid in (1, 2, 3, 12):  # two blocks: rovers 1–10 and 11–20
            sender.publish(key(FLEET, "rover", rid, "state"), _state(rid))
            sent.append(rid)
        assert not every  # nothing left before the end of the batch
    assert _wait(lambda: len(every) == 4 and len(only2) == 1)
    assert sorted(m.rover for _, m in every) == sent and all(k == key(FLEET, "rover", m.rover, "state")
                                                            for k, m in every)
    assert only2[0][1].rover == 2 and base.rejected == one.rejected == 0


def test_a_batch_with_bad_entries_refuses_and_counts_each_alone_and_delivers_the_others(net):
    sender, base, five = net(), net(), net()
    got = _collect(base, key(FLEET, "rover", "*", "state"), "state")
    got5 = _collect(five, key(FLEET, "rover", 5, "state"), "state")
    bk = batch_key(key(FLEET, "rover", 1, "state"))
    assert sender.wait_for_subscribers(bk, 5, droppable=True)
    entries = [(key(FLEET, "rover", 1, "state"), encode(_state(1))),
               (key(FLEET, "rover", 2, "state"), b"junk"),                                  # not a message
               (key(FLEET, "rover", 3, "state"), encode(_state(3))[:-1] + b',"v":99.0}'),    # out of bounds
               (key(FLEET, "rover", 12, "state"), encode(_state(12))),                      # another block's rover
               (key(FLEET, "rover", 4, "plan"), encode(_state(4))),                         # another kind's key
               (key(FLEET, "rover", 5, "state"), encode(_state(5)))]
    sender.publish_raw(bk, pack_batch(entries), droppable=True)
    assert _wait(lambda: len(got) == 2 and base.rejected == 4 and len(got5) == 1)
    assert sorted(m.rover for _, m in got) == [1, 5]
    assert base.refused == {"invalid": 4}
    # rover 5's own subscriber: its entry; the bad entries of rovers 2 and 3 are not its to read, the two
    # entries that are in no place in this batch are refused by anyone who reads it
    assert got5[0][1].rover == 5 and five.refused == {"invalid": 2}
    reasons = " | ".join(base.reasons)
    assert "not JSON" in reasons and "another kind or block" in reasons
    sender.publish_raw(bk, b"roverbed.batch/1\n\x00\x00", droppable=True)  # framing broken: refused whole
    assert _wait(lambda: base.rejected == 5) and "cut short" in base.reasons[-1]


def test_an_authenticated_batch_keeps_every_entrys_proof_forged_and_replayed_entries_are_refused_alone(net):
    rovers, base = net((1, 2), keys=True), net("base", keys=True)
    got = _collect(base, key(FLEET, "rover", "*", "state"), "state")
    bk = batch_key(key(FLEET, "rover", 1, "state"))
    assert rovers.wait_for_subscribers(bk, 5, droppable=True)
    now = time.time()
    with rovers.batched():
        rovers.publish(key(FLEET, "rover", 1, "state"), _state(1, now))
        rovers.publish(key(FLEET, "rover", 2, "state"), _state(2, now))
    assert _wait(lambda: len(got) == 2) and base.rejected == 0
    k1, k2 = key(FLEET, "rover", 1, "state"), key(FLEET, "rover", 2, "state")
    genuine = rovers.auth.seal(k1, encode(_state(1, now, x=5.0)))
    forged = rovers.auth.seal(k1, encode(_state(2, now)))        # rover 2's state sealed for rover 1's key
    plain = net()  # a program without the keys
    plain.publish_raw(bk, pack_batch([(k2, forged), (k1, genuine), (k2, encode(_state(2, now)))]), droppable=True)
    assert _wait(lambda: len(got) == 3 and base.rejected == 2)
    assert got[-1][1].rover == 1 and got[-1][1].position[0] == 5.0
    assert base.refused == {"forged": 1, "unauthenticated": 1}
    plain.publish_raw(bk, pack_batch([(k1, genuine)]), droppable=True)  # the genuine entry again: a replay
    assert _wait(lambda: base.rejected == 3) and base.refused["replayed"] == 1 and len(got) == 3


def test_relayed_neighbours_merge_as_row_by_row_newest_first_would():
    from roverbed.fleet.rover import _NO_NEIGHBOURS, _merge_newer

    rng = np.random.default_rng(11)
    held, ref = _NO_NEIGHBOURS, {}
    for _ in range(30):
        ids = rng.choice(40, size=int(rng.integers(0, 15)), replace=False).astype(np.int64)
        t = rng.integers(0, 20, size=ids.size).astype(float)  # ties and older states among them
        pos, vel = rng.normal(size=(ids.size, 2)), rng.normal(size=(ids.size, 2))
        rad, done = rng.uniform(0.2, 0.6, ids.size), rng.random(ids.size) < 0.5
        held = _merge_newer(held, (ids, t, pos, vel, rad, done))
        for j, rid in enumerate(ids.tolist()):  # the rule: never an older (nor as old) state over a newer one
            if rid not in ref or t[j] > ref[rid][0]:
                ref[rid] = (t[j], pos[j], vel[j], rad[j], done[j])
    assert held[0].tolist() == sorted(ref)
    for i, rid in enumerate(held[0].tolist()):
        t, p, v, r, d = ref[rid]
        assert held[1][i] == t and np.array_equal(held[2][i], p) and np.array_equal(held[3][i], v)
        assert held[4][i] == r and held[5][i] == d


def test_more_entries_than_a_batch_may_hold_go_in_several_and_all_arrive(net):
    sender, base = net(), net()
    got = _collect(base, key(FLEET, "rover", "*", "state"), "state")
    bk = batch_key(key(FLEET, "rover", 1, "state"))
    assert sender.wait_for_subscribers(bk, 5, droppable=True)
    n = MAX_BATCH_ENTRIES + 5
    with sender.batched():
        for i in range(n):  # one rover's states, many in one step (a script's)
            sender.publish(key(FLEET, "rover", 1, "state"), _state(1, t=1.8e9 + i))
    assert _wait(lambda: len(got) == n)
    assert sorted(m.t for _, m in got) == [1.8e9 + i for i in range(n)] and base.rejected == 0


def test_inside_a_batch_only_this_threads_streams_wait_for_its_end_a_stop_and_other_threads_go_at_once(net):
    sender, world = net(), net()
    got = _collect(world, key(FLEET, "rover", "*", "wheels"), "wheels")
    k1, k2 = key(FLEET, "rover", 1, "wheels"), key(FLEET, "rover", 2, "wheels")
    assert sender.wait_for_subscribers(batch_key(k1), 5, droppable=True)
    assert sender.wait_for_subscribers(k1, 5, droppable=False)
    assert sender.wait_for_subscribers(k2, 5, droppable=True)
    with sender.batched():
        sender.publish(k1, WheelCommand(1, 1.0, 0.25, 0.0))                      # a drive command: waits
        sender.publish(k1, WheelCommand(1, 2.0, 0.0, 0.0), droppable=False)      # a stop: at once
        other = threading.Thread(target=lambda: sender.publish(k2, WheelCommand(2, 3.0, 0.2, 0.0)))
        other.start()
        other.join()                                                             # another thread's: at once
        assert _wait(lambda: len(got) == 2)
        assert sorted(m.t for _, m in got) == [2.0, 3.0]
    assert _wait(lambda: len(got) == 3) and got[-1][1].t == 1.0
