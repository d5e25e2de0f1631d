import json
import math

import numpy as np
import pytest

import roverbed.fleet as fleet
from roverbed.schema.mission import ControllerSpec, OnboardSpec
from roverbed.fleet.messages import (Command, Heartbeat, MessageError, NeighbourStates, Plan, RoverState,
                                     SensorSample, Truth, WheelCommand, decode, encode, key, rover_id_from_key)


def test_public_api_is_pinned():
    assert set(fleet.__all__) == {"ACTIONS", "MODES", "SCHEMA_VERSION", "Command", "Heartbeat", "MessageError",
                                  "Plan", "RoverState", "SensorSample", "Truth", "WheelCommand", "decode", "encode",
                                  "key", "SafetyConfig", "safety_check", "Bus", "TransportConfig"}


def _examples():
    wp = np.array([[1.0, 2.0], [3.5, -0.25]])
    yield Plan(3, "m/3/1", wp, 0.25, 1.7e9, np.array([0.0, 1.0, 0.5]), 1,
               OnboardSpec(controller=ControllerSpec(kv=4.8, kp=2.4)))
    yield Plan(3, "m/3/1", wp, 0.25, None, np.array([0.0, 1.0, 0.5]))
    yield Command("estop", 12.5, None, 7)
    yield Command("start", 12.5, 4, 8)
    yield RoverState(2, 100.0, np.array([1.0, 2.0]), np.array([0.25, 0.0]), 0.1, "running", "ok", 0.05, "p", 1, 3,
                     0.25, -0.01, 0.002, 0.12, None, None, "abc")
    yield Heartbeat("rover", 5.0, 2, "p", "abc", 9)
    yield Heartbeat("base", 5.0, seq=1)
    cov = np.eye(3) * 1e-6
    yield SensorSample(2, 5.0, np.array([1.0, 2.0, 0.4]), cov, 0, np.array([[0.1, 0.2], [np.nan, np.nan]]))
    yield WheelCommand(2, 5.0, 0.25, -0.05)
    yield Truth(5.0, np.array([1, 2]), np.array([[0.0, 1.0, 2.0], [3.0, 4.0, 5.0]]))
    yield NeighbourStates(5.0, np.array([1, 4]), np.array([4.9, 4.95]), np.array([[1.0, 2.0], [3.0, 4.0]]),
                          np.array([[0.25, 0.0], [0.0, -0.1]]), np.array([0.3555, 0.6]), 0.7)
    yield NeighbourStates(5.0, np.zeros(0, dtype=int), np.zeros(0), np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0), 0.7)


def _same(a, b):
    if isinstance(a, np.ndarray):
        return np.array_equal(a, b, equal_nan=True)
    if isinstance(a, float) and math.isnan(a):
        return math.isnan(b)
    return a == b


@pytest.mark.parametrize("msg", list(_examples()), ids=lambda m: type(m).__name__)
def test_round_trip(msg):
    back = decode(encode(msg))
    assert type(back) is type(msg)
    for name in msg.__struct_fields__:
        assert _same(getattr(msg, name), getattr(back, name)), name


def test_envelope_names_schema_and_version():
    d = json.loads(encode(WheelCommand(1, 2.0, 0.1, 0.0)))
    assert d["schema"] == "roverbed.wheels" and d["version"] == 1 and d["v"] == 0.1


def _plan_dict(**change):
    d = json.loads(encode(Plan(1, "p", np.array([[1.0, 1.0]]), 0.25, None, np.zeros(3))))
    d.update(change)
    return json.dumps(d).encode()


def _neighbours_dict(**change):
    d = json.loads(encode(NeighbourStates(5.0, np.array([1, 2]), np.array([4.9, 4.9]), np.ones((2, 2)),
                                          np.zeros((2, 2)), np.full(2, 0.3), 0.7)))
    d.update(change)
    return json.dumps(d).encode()


@pytest.mark.parametrize("payload, reason", [
    (b"\x00\x01", "not JSON"),
    (b"42", "not a JSON object"),
    (b'{"version": 1}', "unknown schema None"),
    (b'{"schema": "roverbed.nothing", "version": 1}', "unknown schema"),
    (b'{"schema": "roverbed.plan", "version": 2}', "unsupported version 2"),
    (b'{"schema": "roverbed.plan", "version": true}', "unsupported version True"),
    (_plan_dict(speed="fast"), "field 'speed': expected a number"),
    (_plan_dict(speed=-1), "field 'speed': -1 is out of range [0, 10]"),
    (_plan_dict(waypoints=[]), "field 'waypoints'"),
    (_plan_dict(waypoints=[[1, None]]), "field 'waypoints[0][1]': expected a finite number"),
    (_plan_dict(first_waypoint=5), "field 'first_waypoint': 5 is out of range"),
    (_plan_dict(rover=1.5), "field 'rover': expected an integer"),
    (_plan_dict(extra=1), "unknown field 'extra'"),
    (_plan_dict(onboard={"wheels": {}}), "field 'onboard': unknown field 'wheels'"),
    (_plan_dict(onboard={"vehicle": {"latency_s": -1.0}}), "field 'onboard.vehicle.latency_s': -1 is out of range"),
    (_neighbours_dict(rovers=[1, 1]), "an id appears twice"),
    (_neighbours_dict(radius=[0.3]), "field 'radius': expected shape (2,), got (1,)"),
    (_neighbours_dict(position=[[1.0, None], [2.0, 2.0]]), "field 'position[0][1]': expected a finite number"),
    (_neighbours_dict(radius=[0.3, 11.0]), "field 'radius[1]': 11 is out of range [0, 10]"),
    (b'{"schema": "roverbed.command", "version": 1, "action": "explode", "t": 1, "rover": null, "seq": 0}',
     "'explode' is not one of estop, release, start, stop"),
])
def test_malformed_messages_are_refused_with_a_reason(payload, reason):
    with pytest.raises(MessageError, match=None) as e:
        decode(payload)
    assert reason in str(e.value)


def test_expected_kind():
    with pytest.raises(MessageError, match="expected a roverbed.plan message, got roverbed.wheels"):
        decode(encode(WheelCommand(1, 2.0, 0.1, 0.0)), "plan")


def test_encode_refuses_other_objects():
    with pytest.raises(TypeError, match="`message` must be one of"):
        encode({"a": 1})


def test_keys():
    assert key("lab", "rover", 7, "state") == "roverbed/lab/rover/7/state"
    assert rover_id_from_key("roverbed/lab/rover/7/state") == 7
    with pytest.raises(MessageError, match="names no rover"):
        rover_id_from_key("roverbed/lab/base/heartbeat")
    for bad in ("", "a/b", "a*", 3):
        with pytest.raises(ValueError, match="`fleet`"):
            key(bad, "x")
