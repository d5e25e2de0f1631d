"""The Pioneer emulator of the world (``roverbed world --arcos``), driven by a minimal ARCOS client
written here from the Pioneer 3 Operations Manual (framing, checksum, argument types, the SIP's
field offsets) and ARIA's P3-AT parameters (DistConvFactor 0.465, AngleConvFactor 2π/4096,
VelConvFactor 1, DiffConvFactor 0.0034) — not the project's codec or driver — against a world
stepping its bodies in real time."""

import math
import socket
import struct
import threading
import time

import numpy as np
import pytest

from fleetprocs import FakeBus
from roverbed.drivers.arcos import robot_params
from roverbed.drivers.p3at import P3ATRobot
from roverbed.fleet.arcos_server import ArcosServer, Battery, Firmware
from roverbed.fleet.messages import MessageError, WheelCommand
from roverbed.fleet.world import World, WorldConfig
from roverbed.igps.room import default_room
from roverbed.schema.driver import P3ATSpec
from roverbed.schema.mission import SensorSpec
from roverbed.vehicles import SkidSteer

DIST_CONV = 0.465            # mm per position unit, P3-AT
ANGLE_CONV = 2 * math.pi / 4096
DIFF_CONV = 0.0034           # rad/s per mm/s of (right − left)/2
WHEEL_BASE_M = 2 / DIFF_CONV / 1000
SYNC0, SYNC1, SYNC2, PULSE, OPEN, CLOSE, ENABLE, VEL, RVEL, ESTOP = 0, 1, 2, 0, 1, 2, 4, 11, 21, 55


def frame(body: bytes) -> bytes:
    s = 0
    for i in range(0, len(body) - 1, 2):
        s = (s + (body[i] << 8) + body[i + 1]) & 0xFFFF
    if len(body) % 2:
        s ^= body[-1]
    return bytes([0xFA, 0xFB, len(body) + 2]) + body + bytes([s >> 8, s & 0xFF])


def cmd(n: int, arg: int | None = None) -> bytes:
    if arg is None:
        return frame(bytes([n]))
    return frame(bytes([n, 0x3B if arg >= 0 else 0x1B]) + abs(arg).to_bytes(2, "little"))


class Client:
    """A TCP client that timestamps every packet it receives (a reader thread)."""

    def __init__(self, port: int):
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=2.0)
        self.packets: list[tuple[float, bytes]] = []
        self._buf = b""
        self._lock = threading.Lock()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self):
        while True:
            try:
                data = self.sock.recv(4096)
            except OSError:
                return
            if not data:
                return
            t = time.monotonic()
            self._buf += data
            while len(self._buf) >= 3 and len(self._buf) >= 3 + self._buf[2]:
                assert self._buf[:2] == b"\xfa\xfb"  # the server sends nothing but packets
                n = self._buf[2]
                with self._lock:
                    self.packets.append((t, self._buf[3:1 + n]))
                self._buf = self._buf[3 + n:]

    def send(self, data: bytes):
        self.sock.sendall(data)

    def wait_for(self, pred, timeout=3.0, start=0):
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end:
            with self._lock:
                for i in range(start, len(self.packets)):
                    if pred(self.packets[i][1]):
                        return i, self.packets[i]
            time.sleep(0.01)
        raise AssertionError("no such packet")

    def handshake(self) -> list[str]:
        for n in (SYNC0, SYNC1, SYNC2):
            self.send(cmd(n))
            _, (_, body) = self.wait_for(lambda b, n=n: b[:1] == bytes([n]), start=len(self.packets))
        self.send(cmd(OPEN))
        self.send(cmd(ENABLE, 1))
        return body[1:].split(b"\0")[:3]

    def sips(self, start=0):
        with self._lock:
            return [(t, sip(b)) for t, b in self.packets[start:] if b[0] in (0x32, 0x33)]

    def close(self):
        self.sock.close()


def sip(b: bytes) -> dict:
    """The manual's SIP layout: type, XPOS, YPOS (15 bits), THPOS, L VEL, R VEL, BATTERY, STALL, CONTROL, FLAGS."""
    x, y = (struct.unpack_from("<H", b, o)[0] & 0x7FFF for o in (1, 3))
    x, y = (v - 0x8000 if v >= 0x4000 else v for v in (x, y))  # the counters wrap: small negatives
    th, lv, rv = struct.unpack_from("<hhh", b, 5)
    return {"x_m": x * DIST_CONV / 1000, "y_m": y * DIST_CONV / 1000, "th_rad": math.remainder(th * ANGLE_CONV, 2 * math.pi),
            "left_mps": lv / 1000, "right_mps": rv / 1000, "battery_v": b[11] / 10,
            "motors": bool(struct.unpack_from("<H", b, 16)[0] & 1)}


@pytest.fixture
def world_server():
    started = []

    def make(start, vehicle, battery=None):
        bus = FakeBus()
        world = World(bus, default_room(), list(range(1, len(start) + 1)), start, vehicle,
                      WorldConfig(SensorSpec(noise_scale=0.0, static_errors=False), seed=1))
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port0 = s.getsockname()[1]
        fws = [Firmware(robot_params("p3at"), f"rover{k + 1}", battery=battery) for k in range(len(start))]
        for k, fw in enumerate(fws):
            world.drive(k + 1, fw)
        server = ArcosServer(fws, "127.0.0.1", port0)
        stop = threading.Event()
        t = threading.Thread(target=world.run, args=(stop,), daemon=True)
        t.start()
        t_end = time.monotonic() + 60
        while world.stats.steps < 2 and time.monotonic() < t_end:  # its kernels compiled, stepping
            time.sleep(0.02)
        server.start()
        started.append((stop, t, server))
        return world, server, port0, t

    yield make
    for stop, t, server in started:
        server.close()
        stop.set()
        t.join(timeout=5)


IDEAL = SkidSteer(slip=False, disturbance=False, width_m=WHEEL_BASE_M)


def test_pose_read_after_reversing_at_0p2_for_2s_is_the_bodys_displacement_wrapped_and_converted(world_server):
    world, server, port0, _ = world_server([[5.0, 4.0, 2.5]], IDEAL)
    c = Client(port0)
    assert c.handshake() == [b"rover1", b"Pioneer", b"p3at"]
    c.wait_for(lambda b: b[0] in (0x32, 0x33) and sip(b)["motors"], start=len(c.packets))
    start = world.state[0, :3].copy()
    c.send(cmd(VEL, -200))  # backwards: the odometry's X counter goes below zero and wraps
    for _ in range(4):
        time.sleep(0.5)
        c.send(cmd(PULSE))
    c.send(cmd(VEL, 0))
    time.sleep(1.2)  # 200 mm/s at 300 mm/s² stops in 0.67 s
    t_last, last = c.sips()[-1]
    moved = world.state[0, :3] - start
    along = moved[0] * math.cos(start[2]) + moved[1] * math.sin(start[2])  # in the robot's frame at OPEN
    across = -moved[0] * math.sin(start[2]) + moved[1] * math.cos(start[2])
    assert last["left_mps"] == last["right_mps"] == 0
    assert along < -0.35  # about 2 s at 0.2 m/s, less the ramps
    assert last["x_m"] == pytest.approx(along, abs=DIST_CONV / 1000)
    assert last["y_m"] == pytest.approx(across, abs=DIST_CONV / 1000)
    assert last["th_rad"] == pytest.approx(moved[2], abs=ANGLE_CONV)
    c.close()


def test_ramp_measured_from_the_sips_is_300_mm_per_s2_within_10_percent(world_server):
    _, _, port0, _ = world_server([[5.0, 4.0, 0.0]], IDEAL)
    c = Client(port0)
    c.handshake()
    c.wait_for(lambda b: b[0] in (0x32, 0x33) and sip(b)["motors"], start=len(c.packets))
    n0 = len(c.packets)
    c.send(cmd(VEL, 400))
    time.sleep(1.8)
    c.send(cmd(VEL, 0))
    ramp = [(t, (s["left_mps"] + s["right_mps"]) / 2) for t, s in c.sips(n0)]
    ramp = [(t, v) for t, v in ramp if 0.02 < v < 0.38]
    assert len(ramp) >= 8
    t, v = np.array(ramp).T
    slope = np.polyfit(t, v, 1)[0]
    assert slope == pytest.approx(0.300, rel=0.10)
    c.close()


def test_watchdog_stops_a_silent_session_2s_after_its_last_command(world_server):
    world, server, port0, _ = world_server([[5.0, 4.0, 0.0]], IDEAL)
    c = Client(port0)
    c.handshake()
    c.send(cmd(VEL, 200))
    t_last = time.monotonic()
    c.wait_for(lambda b: b[0] in (0x32, 0x33) and sip(b)["left_mps"] > 0.19, start=len(c.packets))
    i, (t_stop, _) = c.wait_for(lambda b: b[0] in (0x32, 0x33) and sip(b)["left_mps"] == 0, timeout=4.0,
                                start=len(c.packets))
    assert t_stop - t_last == pytest.approx(2.0, abs=0.2)
    x = world.state[0, 0]
    time.sleep(0.3)
    assert world.state[0, 0] == x  # the body stopped with it
    assert server.counters[0].watchdog_stops == 1
    c.close()


def test_one_reply_per_cycle_even_for_duplicate_syncs_and_each_sync_echoed(world_server):
    _, _, port0, _ = world_server([[5.0, 4.0, 0.0]], IDEAL)
    c = Client(port0)
    c.send(cmd(SYNC0) * 4)  # a client that repeats its SYNC0 gets every echo, one per cycle
    time.sleep(0.7)
    echoes = [t for t, b in c.packets if b == b"\x00"]
    assert len(echoes) == 4
    c.handshake()
    time.sleep(1.0)
    times = np.array([t for t, _ in c.packets])
    gaps = np.diff(times)
    assert gaps.min() > 0.07  # never two replies in a cycle (arrival jitter allowed for)
    assert np.median(gaps) == pytest.approx(0.1, abs=0.01)
    c.close()


def test_garbage_truncated_and_corrupt_packets_are_counted_and_a_clean_session_follows(world_server):
    world, server, port0, world_thread = world_server([[5.0, 4.0, 0.0]], IDEAL)
    rng = np.random.default_rng(7)
    c = Client(port0)
    good = cmd(VEL, 100)
    c.send(rng.integers(0, 256, 3000, dtype=np.uint8).tobytes())        # noise
    c.send(good[:4])                                                      # truncated …
    c.send(b"\xfa\xfb\x02\x00" + b"\xfa\xfb\xff" + bytes(10))             # count too small, too large
    c.send(good[:-1] + bytes([good[-1] ^ 0x55]))                          # bad checksum
    c.send(frame(bytes([VEL, 0x3B, 1])))                                  # an argument one byte short
    c.send(frame(bytes([ENABLE, 0x99, 1, 0])))                            # an unknown argument type
    c.send(bytes(300))                                                    # flush the truncated one's count
    assert c.handshake() == [b"rover1", b"Pioneer", b"p3at"]
    c.send(cmd(VEL, 100))
    c.send(cmd(200, 5))                                                   # no such command
    c.wait_for(lambda b: b[0] == 0x33 and sip(b)["left_mps"] > 0.09, start=len(c.packets))
    k = server.counters[0]
    assert k.garbage_bytes > 0 and k.bad_packets >= 2 and k.bad_args >= 1 and k.unknown >= 1
    assert world_thread.is_alive() and world.state[0, 0] > 5.0
    c.close()


def test_two_rovers_on_two_ports_are_independent_and_their_wheel_messages_refused(world_server):
    world, server, port0, _ = world_server([[3.0, 3.0, 0.0], [6.0, 5.0, math.pi / 2]], IDEAL)
    a, b = Client(port0), Client(port0 + 1)
    assert a.handshake()[0] == b"rover1" and b.handshake()[0] == b"rover2"
    start = world.state[:, :3].copy()
    b.send(cmd(RVEL, 30))
    a.send(cmd(VEL, 150))
    time.sleep(1.5)
    a.send(cmd(ESTOP))
    b.send(cmd(ESTOP))
    time.sleep(0.3)
    moved = world.state[:, :3] - start
    assert moved[0, 0] > 0.1 and abs(moved[0, 2]) < 1e-9   # rover 1 went straight
    assert np.abs(moved[1, :2]).max() < 1e-9 and moved[1, 2] > 0.3  # rover 2 turned on the spot
    with pytest.raises(MessageError, match="driven by Firmware"):
        world._on_wheels("roverbed/t/rover/1/wheels", WheelCommand(1, time.time(), 0.3, 0.0))
    assert world.refused_wheels == 1
    a.close()
    b.close()


def test_a_new_connection_finds_the_session_open_and_closes_and_resyncs(world_server):
    _, server, port0, _ = world_server([[5.0, 4.0, 0.0]], IDEAL)
    a = Client(port0)
    a.handshake()
    a.sock.close()  # the host program died; the robot stays in its session
    b = Client(port0)
    b.wait_for(lambda p: p[0] in (0x32, 0x33))  # SIPs already flowing to the new connection
    b.send(cmd(CLOSE))
    time.sleep(0.3)
    n = len(b.packets)
    time.sleep(0.3)
    assert len(b.packets) == n  # closed: silent
    assert b.handshake() == [b"rover1", b"Pioneer", b"p3at"]
    b.wait_for(lambda p: p[0] in (0x32, 0x33), start=len(b.packets))
    assert server.counters[0].connections == 2
    b.close()


def test_the_drivers_status_shows_the_battery_falling_by_the_model_and_a_stall_at_the_wall(world_server):
    """Through the P3-AT driver: the battery's drop over a stand and a straight run is the model's
    closed form (module doc of the emulator: ``idle_a·T + a_per_mps·D + a_per_mps2·S`` over the
    capacity, 1 V from full to empty), T between the two SIPs read, D the body's true distance, S
    the run's speed changes (up and down); the readings are in 0.1 V steps (±0.05 V each) and up
    to a cycle old (0.1 s of drain). Then the robot drives into the room's wall (the floor's edge
    at x = 17 m): its status says stalled, the body stays at the wall; backing off frees it."""
    batt = Battery(capacity_ah=20.0 / 3600.0)                  # 20 A·s: about 0.9 V over this run
    wall = 17.0 - 0.5 * math.hypot(0.508, 0.497)                # the footprint meets the floor's edge
    world, _, port0, _ = world_server([[wall - 0.9, 5.0, 0.0]], IDEAL, battery=batt)
    robot = P3ATRobot.open(f"tcp:127.0.0.1:{port0}", P3ATSpec(connect_timeout_s=10.0))
    try:
        def reading():
            return robot.sip.battery_x10 / 10.0, robot.odometry().t

        time.sleep(0.3)
        v0, t0 = reading()
        x0 = world.state[0, 0]
        assert robot.status().battery_v == v0 and 12.0 < v0 <= 13.0
        time.sleep(1.5)                                         # standing: the idle current alone
        for _ in range(20):                                     # 2 s at 0.3 m/s (1 s ramps)
            robot.command(time.time(), 0.3, 0.0)
            time.sleep(0.1)
        robot.stop()
        time.sleep(1.5)
        v1, t1 = reading()
        distance = world.state[0, 0] - x0
        assert distance == pytest.approx(0.6, abs=0.08)
        drawn = batt.idle_a * (t1 - t0) + batt.a_per_mps * distance + batt.a_per_mps2 * 2 * 0.3
        rate = (batt.idle_a + batt.a_per_mps * 0.3) / 20.0      # V/s at the most
        assert v0 - v1 == pytest.approx(drawn / 20.0, abs=0.1 + 0.1 * rate + 1e-9)
        assert not robot.status().stalled
        for _ in range(25):                                     # 0.3 m from the wall at 0.2 m/s: into it
            robot.command(time.time(), 0.2, 0.0)
            time.sleep(0.1)
        st = robot.status()
        assert st.stalled and not st.bumped and st.fault is None
        assert world.state[0, 0] <= wall and world.state[0, 0] == pytest.approx(wall, abs=0.01)
        assert robot.odometry().v == 0.0                        # its wheels do not turn
        for _ in range(15):                                     # backing off
            robot.command(time.time(), -0.2, 0.0)
            time.sleep(0.1)
        assert not robot.status().stalled and world.state[0, 0] < wall - 0.02
    finally:
        robot.close()
