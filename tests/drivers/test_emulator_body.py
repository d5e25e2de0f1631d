"""The emulated Pioneer's battery and stall bits, on simulated time (no network, no wall clock).

The truth is the protocol's and the model's, written out here: commands are the manual's packet
bodies, the SIP is read at the manual's byte offsets (BATTERY at 11, STALL at 12–13), and the
battery's charge is the closed form of the model the emulator documents — the current
``idle_a + a_per_mps·(|v_L| + |v_R|)/2 + a_per_mps2·(mean wheel acceleration)`` integrated over a
run is ``idle_a·T + a_per_mps·D + a_per_mps2·S``: T the time, D the wheels' mean distance, S the
sum of their speed changes. For a run of symmetric ramps D and S follow from the commands alone.
"""

import math
import struct

import numpy as np
import pytest

from fleetprocs import FakeBus
from roverbed.drivers.arcos import robot_params
from roverbed.fleet.arcos_server import Battery, Firmware
from roverbed.fleet.world import World, WorldConfig
from roverbed.igps.room import default_room
from roverbed.schema.mission import SensorSpec
from roverbed.vehicles import SkidSteer

DIFF_CONV = 0.0034
WHEEL_BASE_M = 2 / DIFF_CONV / 1000          # the P3-AT firmware's 2/DiffConv
FOOTPRINT_M = 0.5 * math.hypot(0.508, 0.497)  # the P3-AT model body's half diagonal (0.508 m × 0.497 m)
SYNC0, SYNC1, SYNC2, OPEN, ENABLE, VEL, RVEL, VEL2 = 0, 1, 2, 1, 4, 11, 21, 32
DT = 0.02


def body(n: int, arg: int | None = None) -> bytes:
    """A client command's body as the manual defines it (command byte, 0x3B/0x1B, |arg| low first)."""
    if arg is None:
        return bytes([n])
    return bytes([n, 0x3B if arg >= 0 else 0x1B]) + abs(arg).to_bytes(2, "little")


def sip_fields(packet: bytes) -> dict:
    b = packet[3:-2]
    assert b[0] in (0x32, 0x33)
    lv, rv = struct.unpack_from("<hh", b, 7)
    stall = struct.unpack_from("<H", b, 12)[0]
    return {"battery_v": b[11] / 10, "stall_left": bool(stall & 1), "stall_right": bool(stall & 0x100),
            "bumpers": stall & 0xFEFE, "left": lv, "right": rv}


class Sim:
    """Rover bodies in the thesis room (floor x, y in [−1, 17] m), each driven by an emulated P3-AT,
    the world stepped by hand every 20 ms."""

    def __init__(self, start, battery=None):
        start = np.asarray(start, dtype=float)
        self.t = 1000.0
        self.world = World(FakeBus(), default_room(), list(range(1, len(start) + 1)), start,
                           SkidSteer(slip=False, disturbance=False, width_m=WHEEL_BASE_M),
                           WorldConfig(SensorSpec(noise_scale=0.0, static_errors=False), seed=1),
                           clock=lambda: self.t)
        self.fw = [Firmware(robot_params("p3at"), f"rover{k + 1}", battery=battery) for k in range(len(start))]
        for k, fw in enumerate(self.fw):
            self.world.drive(k + 1, fw)
        self.world.step(self.t)

    def open(self, k=0):
        for n in (SYNC0, SYNC1, SYNC2):
            self.fw[k].receive(body(n), self.t)
        self.fw[k].receive(body(OPEN), self.t)
        self.fw[k].receive(body(ENABLE, 1), self.t)

    def send(self, n, arg=None, k=0):
        self.fw[k].receive(body(n, arg), self.t)

    def run(self, seconds):
        for _ in range(round(seconds / DT)):
            self.t += DT
            self.world.step(self.t)
            for fw in self.fw:  # a client that keeps the watchdog fed
                if fw.is_open:
                    fw.receive(body(0), self.t)      # PULSE

    def sip(self, k=0) -> dict:
        out = None
        while True:
            p = self.fw[k].cycle(self.t)
            if p is None or p[3] in (0x32, 0x33):
                out = p
                break
        return sip_fields(out)


def test_battery_charge_drawn_is_the_closed_form_of_time_wheel_distance_and_speed_changes():
    batt = Battery(capacity_ah=0.01, charge=1.0)  # 36 A·s: a run of seconds shows
    sim = Sim([[5.0, 5.0, 0.0]], battery=batt)
    sim.run(1.0)                            # powered on, not yet in a session
    sim.open()
    t0, v0 = sim.t, sim.fw[0].battery_v
    v, w_deg = 0.3, 30.0
    sim.send(VEL, 300)                      # 3 s at 0.3 m/s (ramps of 1 s at 300 mm/s², symmetric)
    sim.run(3.0)
    sim.send(VEL, 0)
    sim.run(1.5)
    sim.send(RVEL, 30)                      # then 2 s on the spot at 30 deg/s (ramps of 0.3 s)
    sim.run(2.0)
    sim.send(RVEL, 0)
    sim.run(1.0)
    T = sim.t - t0
    wheel = math.radians(w_deg) * WHEEL_BASE_M / 2          # each wheel's speed on the spot, m/s
    distance = v * 3.0 + wheel * 2.0                         # the wheels' mean distance, m
    changes = 2 * v + 2 * wheel                              # speed changes: up and down, m/s
    drawn = batt.idle_a * T + batt.a_per_mps * distance + batt.a_per_mps2 * changes
    expected = 13.0 - (13.0 - 12.0) * drawn / 36.0
    assert v0 == pytest.approx(13.0 - batt.idle_a * (t0 - 1000.0) / 36.0, abs=1e-9)  # idle since power-on
    assert sim.fw[0].battery_v - v0 == pytest.approx(expected - 13.0, rel=1e-6)
    assert sim.sip()["battery_v"] == pytest.approx(sim.fw[0].battery_v, abs=0.05 + 1e-9)  # 0.1 V steps
    assert 0.4 < 13.0 - sim.fw[0].battery_v < 1.0           # the drop this test means to see


def test_battery_starts_at_its_charge_and_an_empty_pack_stays_at_12_v():
    sim = Sim([[5.0, 5.0, 0.0]], battery=Battery(capacity_ah=0.001, charge=0.5))
    sim.open()
    assert sim.fw[0].battery_v == pytest.approx(12.5, abs=1e-9) and sim.sip()["battery_v"] == 12.5
    sim.run(2.0)                            # 3 A·s of 3.6, from half: empty after 1.2 s
    assert sim.fw[0].battery_v == 12.0 and sim.sip()["battery_v"] == 12.0


def test_battery_model_refuses_impossible_numbers():
    for bad in ({"capacity_ah": 0.0}, {"charge": 1.5}, {"idle_a": -1.0}, {"v_full": 11.0}, {"a_per_mps": math.nan}):
        with pytest.raises(ValueError):
            Battery(**bad)


def test_driving_into_the_wall_holds_the_body_at_the_floor_edge_and_stalls_both_wheels():
    wall = 17.0 - FOOTPRINT_M                  # where the footprint meets the floor's edge, x
    sim = Sim([[wall - 0.2, 5.0, 0.0]])
    sim.open()
    sim.send(VEL, 200)
    sim.run(3.0)                               # 0.2 m away at 0.2 m/s: at the wall after about 1.5 s
    x = sim.world.state[0, 0]
    assert wall - 0.2 * DT <= x <= wall         # held at the wall, within one step of it
    s = sim.sip()
    assert s["stall_left"] and s["stall_right"] and s["left"] == s["right"] == 0 and s["bumpers"] == 0
    odo_x = sim.fw[0]._odo[0, 0] / 1000.0
    assert odo_x == pytest.approx(x - (wall - 0.2), abs=1e-6)   # the odometry stopped with the body
    sim.run(1.0)
    assert sim.world.state[0, 0] == x
    sim.send(VEL, -200)                        # backing off: free again once the profile has turned (0.67 s)
    sim.run(1.5)
    s = sim.sip()
    assert not (s["stall_left"] or s["stall_right"]) and s["left"] < 0
    assert sim.world.state[0, 0] < x - 0.05


def test_a_pivot_on_the_left_wheel_into_the_wall_stalls_only_the_right_wheel():
    wall = 17.0 - FOOTPRINT_M
    sim = Sim([[wall - 0.05, 5.0, 0.0]])       # heading at the wall, 5 cm from it
    sim.open()
    sim.send(VEL2, (0 << 8) | 10)              # left 0, right 10 × 20 mm/s: a pivot about the left wheel
    sim.run(2.0)
    s = sim.sip()
    assert s["stall_right"] and not s["stall_left"]


def test_turning_on_the_spot_against_the_wall_is_free_and_stalls_nothing():
    wall = 17.0 - FOOTPRINT_M
    sim = Sim([[wall, 5.0, 0.0]])              # touching the wall
    sim.open()
    sim.send(RVEL, 30)
    sim.run(1.0)
    s = sim.sip()
    assert not (s["stall_left"] or s["stall_right"])
    assert sim.world.state[0, 2] > math.radians(20)          # it turned (a circle's footprint)


def test_driving_into_another_body_stops_at_contact_and_leaves_the_other_where_it_was():
    sim = Sim([[5.0, 5.0, 0.0], [6.0, 5.0, math.pi / 2]])
    sim.open(0)
    sim.open(1)
    sim.send(VEL, 200, k=0)
    sim.run(3.0)
    gap = sim.world.state[1, 0] - sim.world.state[0, 0]
    assert 2 * FOOTPRINT_M <= gap <= 2 * FOOTPRINT_M + 0.2 * DT    # touching, not overlapping
    assert sim.world.state[1, :2].tolist() == [6.0, 5.0]
    s0, s1 = sim.sip(0), sim.sip(1)
    assert s0["stall_left"] and s0["stall_right"] and not (s1["stall_left"] or s1["stall_right"])
    sim.send(VEL, 0, k=0)
    sim.run(1.0)                               # the profile down to 0 (0.67 s)
    assert not sim.sip(0)["stall_left"]        # not driven: not stalled


@pytest.mark.parametrize("flag, value, words", [("--arcos-charge", "1.5", "expected a fraction in [0, 1]"),
                                                ("--arcos-capacity", "0", "expected a capacity")])
def test_the_worlds_battery_options_are_checked_before_it_starts(flag, value, words, capsys):
    from roverbed.cli import main

    assert main(["world", "default", "--rovers", "1", "--arcos", "8101", flag, value, "--no-multicast"]) == 2
    assert words in capsys.readouterr().err
