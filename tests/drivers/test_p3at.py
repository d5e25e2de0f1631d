"""The P3-AT driver against a fake controller on a pseudo-terminal; packets checked against the
ARCOS framing worked out by hand from the protocol's definition."""

import os
import threading
import time

import pytest

from roverbed.drivers.p3at import (CLOSE, ENABLE, OPEN, PULSE, RVEL, STOP, SYNC0, SYNC1, SYNC2, VEL, SIP,
                                   P3ATRobot, checksum, packet, parse_packets)


def test_packets_by_hand():
    # SYNC0: no argument; count 3 (command + 2 checksum bytes); checksum of the single byte 0x00 is 0x0000
    assert packet(SYNC0) == bytes.fromhex("FAFB03000000")
    assert packet(SYNC1) == bytes.fromhex("FAFB03010001")  # odd single byte XOR-ed into the low byte
    # ENABLE 1: data 04 3B 01 00 -> 0x043B + 0x0100 = 0x053B
    assert packet(ENABLE, 1) == bytes.fromhex("FAFB06043B0100053B")
    # VEL -100: negative type 0x1B, |arg| = 0x0064 low byte first; 0x0B1B + 0x6400 = 0x6F1B
    assert packet(VEL, -100) == bytes.fromhex("FAFB060B1B64006F1B")
    # VEL 1000 = 0x03E8: data 0B 3B E8 03 -> 0x0B3B + 0xE803 = 0xF33E
    assert packet(VEL, 1000) == bytes.fromhex("FAFB060B3BE803F33E")
    assert checksum(bytes([1, 2, 3])) == (0x0102 ^ 0x03)
    assert checksum(bytes([0xFF, 0xFF, 0x00, 0x02])) == 0x0001  # 16-bit wrap-around


def test_packet_validation():
    with pytest.raises(ValueError, match="`command`"):
        packet(256)
    with pytest.raises(ValueError, match="`arg`"):
        packet(VEL, 40000)


def test_parse_skips_garbage_and_bad_checksums():
    good = packet(VEL, 250)
    bad = bytearray(packet(RVEL, 5))
    bad[-1] ^= 0xFF
    buf = bytearray(b"\x00\x13junk" + bytes(bad) + good + good[:4])
    got = parse_packets(buf)
    assert got == [good[3:-2]]
    assert bytes(buf) == good[:4]  # the partial packet waits for its rest
    buf += good[4:]
    assert parse_packets(buf) == [good[3:-2]] and not buf


def _sip_packet(x_mm, y_mm, th_units, lvel, rvel, batt):
    def s16(v):
        v &= 0xFFFF
        return bytes([v & 0xFF, v >> 8])
    body = bytes([0x32]) + s16(x_mm) + s16(y_mm) + s16(th_units) + s16(lvel) + s16(rvel) + bytes([batt])
    c = checksum(body)
    return b"\xfa\xfb" + bytes([len(body) + 2]) + body + bytes([c >> 8, c & 0xFF])


class FakeController(threading.Thread):
    """The robot's side of the serial line: echoes SYNC packets, records the rest, sends SIPs."""

    def __init__(self, fd):
        super().__init__(daemon=True)
        self.fd, self.got, self.stop_ev, self.next_sip = fd, [], threading.Event(), 0.0

    def run(self):
        import select
        buf = bytearray()
        while not self.stop_ev.is_set():
            r, _, _ = select.select([self.fd], [], [], 0.02)
            if r:
                try:
                    buf += os.read(self.fd, 512)
                except OSError:
                    return
            for body in parse_packets(buf):
                self.got.append(body)
                if body[0] in (SYNC0, SYNC1, SYNC2) and len(body) == 1:
                    os.write(self.fd, packet(body[0]))
            now = time.monotonic()
            if any(b[0] == ENABLE for b in self.got) and now >= self.next_sip:  # a SIP every 100 ms, as ARCOS
                os.write(self.fd, _sip_packet(1500, 2500, -1024, 248, 252, 130))
                self.next_sip = now + 0.1

    def commands(self):
        return [(b[0], None if len(b) == 1 else (1 if b[1] == 0x3B else -1) * (b[2] | b[3] << 8)) for b in self.got]


def test_robot_over_a_pseudo_terminal():
    master, slave = os.openpty()
    fake = FakeController(master)
    fake.start()
    robot = P3ATRobot.open(os.ttyname(slave), width_m=0.4, pulse_s=0.1)
    os.close(slave)
    try:
        robot.command(0.0, 0.25, 0.4 * 0.5 * 3.141592653589793 / 18)  # 0.25 m/s, turning at 5 deg/s
        robot.command(0.0, -0.1, -0.4 * 0.1745329)                     # backwards, -10 deg/s
        robot.stop()
        time.sleep(0.4)
        sip = robot.sip
    finally:
        robot.close()
        time.sleep(0.05)
        fake.stop_ev.set()
        fake.join(1)
        os.close(master)
    cmds = fake.commands()
    assert cmds[:5] == [(SYNC0, None), (SYNC1, None), (SYNC2, None), (OPEN, None), (ENABLE, 1)]
    motion = [c for c in cmds if c[0] in (VEL, RVEL, STOP)]
    assert motion == [(VEL, 250), (RVEL, 5), (VEL, -100), (RVEL, -10), (STOP, None), (STOP, None)]
    assert cmds.count((PULSE, None)) >= 2 and cmds[-1] == (CLOSE, None)
    assert sip == SIP(1.5, 2.5, -1024 * 2 * 3.141592653589793 / 4096, 0.248, 0.252, 13.0)


def test_no_answer_is_an_error():
    master, slave = os.openpty()
    try:
        robot = P3ATRobot(slave)
        with pytest.raises(ConnectionError, match="SYNC0"):
            robot.connect(timeout_s=0.3)
    finally:
        os.close(master)
        os.close(slave)
