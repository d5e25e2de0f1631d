"""The baud switch on a serial line: the driver through pyserial on a pseudo-terminal's slave, a fake
ARCOS controller on its master.

A pty carries bytes at any speed, so the fake makes the speed matter as a UART does: it keeps the
rate its own serial port runs at (9600 at power-on, the rate HOSTBAUD names once it has obeyed
it) and sends its bytes intact only while the line's speed — the slave's termios, read on the
master with ``termios.tcgetattr`` — is that rate; otherwise what it sends arrives mangled, as
bytes sent at one rate and read at another do. The truth is the tty's speed itself and what
crosses it. The fake is written from the manual (framing, SYNC replies, SIP layout); its CONFIG
reply is the codec's packet with ``reset_baud`` 2 (a firmware that accepts HOSTBAUD).
"""

import os
import select
import struct
import termios
import threading
import time

import pytest

from roverbed.drivers.arcos import Config
from roverbed.drivers.p3at import P3ATRobot
from roverbed.schema.driver import P3ATSpec

pytest.importorskip("serial")

SPEEDS = {termios.B9600: 9600, termios.B19200: 19200, termios.B38400: 38400, termios.B57600: 57600,
          termios.B115200: 115200}
HOSTBAUD_RATES = {0: 9600, 1: 19200, 2: 38400, 3: 57600, 4: 115200}


def _chk(body: bytes) -> int:
    even = len(body) - len(body) % 2
    total = sum(int.from_bytes(body[i:i + 2], "big") for i in range(0, even, 2)) & 0xFFFF
    return total ^ body[-1] if len(body) % 2 else total


def _frame(body: bytes) -> bytes:
    c = _chk(body)
    return b"\xfa\xfb" + bytes([len(body) + 2]) + body + bytes([c >> 8, c & 0xFF])


class PtyArcos:
    """A P3-AT controller on a pty's master: 100 ms cycles, one reply per cycle, a SIP per cycle
    once open; ``obeys_hostbaud`` False: a firmware that takes HOSTBAUD and stays at 9600, a SIP
    of its cycle leaving just as HOSTBAUD arrives (received whole by a host still at 9600)."""

    def __init__(self, obeys_hostbaud=True):
        self.master, self._slave = os.openpty()     # the slave stays open here: the line lives on
        self.path = os.ttyname(self._slave)
        self.obeys = obeys_hostbaud
        self.rate = 9600
        self.state = "idle"
        self.hostbaud: list[int] = []
        self.log: list[tuple[float, int, int | None]] = []
        self.sent = {"intact": 0, "mangled": 0}
        self.sips_at: list[tuple[float, int]] = []   # (time, the line's speed) of each intact SIP
        self._replies: list[bytes] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def line_speed(self) -> int:
        return SPEEDS[termios.tcgetattr(self.master)[5]]  # ospeed (ispeed is the same here)

    def close(self):
        self._stop.set()
        self._thread.join(2)
        os.close(self.master)
        os.close(self._slave)

    def _send(self, data: bytes) -> bool:
        intact = self.line_speed() == self.rate
        self.sent["intact" if intact else "mangled"] += 1
        os.write(self.master, data if intact else bytes(b ^ 0xA5 for b in data))
        return intact

    def _packets(self, buf: bytearray):
        while True:
            i = buf.find(b"\xfa\xfb")
            if i < 0 or len(buf) < i + 3 or len(buf) < i + 3 + buf[i + 2]:
                return
            n = buf[i + 2]
            body, c = bytes(buf[i + 3:i + 1 + n]), buf[i + 1 + n] << 8 | buf[i + 2 + n]
            ok = bool(body) and _chk(body) == c
            del buf[:i + 3 + n if ok else i + 2]
            if ok:
                arg = None
                if len(body) == 4 and body[1] in (0x3B, 0x1B):
                    arg = (1 if body[1] == 0x3B else -1) * (body[2] | body[3] << 8)
                yield body[0], arg

    def _handle(self, cmd, arg):
        self.log.append((time.monotonic(), cmd, arg))
        if self.state != "open":
            if cmd == 0:
                self.state = "sync1"
                self._replies.append(_frame(b"\x00"))
            elif cmd == 1 and self.state == "sync1":
                self.state = "sync2"
                self._replies.append(_frame(b"\x01"))
            elif cmd == 2 and self.state == "sync2":
                self.state = "synced"
                self._replies.append(_frame(b"\x02pty\x00Pioneer\x00p3at\x00"))
            elif cmd == 1 and self.state == "synced":
                self.state = "open"
            return
        if cmd == 2:
            self.state = "idle"
        elif cmd == 18:                                   # CONFIG
            self._replies.append(Config(reset_baud=2).encode())
        elif cmd == 50:                                   # HOSTBAUD: the firmware changes its own port
            self.hostbaud.append(arg)
            if self.obeys:
                self.rate = HOSTBAUD_RATES[arg]
            else:                                         # its cycle's SIP goes out as the host switches:
                self._send(self._sip())                   # good bytes at 9600, not an answer at 38400

    def _sip(self) -> bytes:
        return _frame(struct.pack("<BHHhhhBHhHBB", 0x32, 0, 0, 0, 0, 0, 130, 0, 0, 1, 0, 0))

    def _run(self):
        buf = bytearray()
        next_cycle = time.monotonic()
        while not self._stop.is_set():
            r, _, _ = select.select([self.master], [], [], 0.005)
            if r:
                try:
                    buf += os.read(self.master, 4096)
                except OSError:
                    return
            for cmd, arg in self._packets(buf):      # commands act when they arrive
                self._handle(cmd, arg)
            now = time.monotonic()
            if now < next_cycle:
                continue
            next_cycle += 0.1
            if self._replies:
                self._send(self._replies.pop(0))
            elif self.state == "open":
                if self._send(self._sip()):
                    self.sips_at.append((now, self.line_speed()))


@pytest.fixture
def pty_arcos():
    made = []

    def make(**kw):
        made.append(PtyArcos(**kw))
        return made[-1]

    yield make
    for f in made:
        f.close()


def _sips_flow(robot, n=5, timeout=3.0) -> bool:
    n0, t_end = robot.stats["sips"], time.monotonic() + timeout
    while time.monotonic() < t_end:
        if robot.stats["sips"] >= n0 + n:
            return True
        time.sleep(0.02)
    return False


def test_hostbaud_switches_the_tty_from_9600_to_38400_and_packets_flow_both_ways(pty_arcos):
    fake = pty_arcos()
    assert fake.line_speed() != 9600               # a new pty: the driver must set 9600 to be understood
    robot = P3ATRobot.open(fake.path, P3ATSpec(connect_timeout_s=6.0))
    try:
        assert fake.hostbaud == [2]                                       # asked for the P3-AT's 38400
        assert fake.line_speed() == 38400 and fake.rate == 38400          # the tty's speed really changed
        assert _sips_flow(robot) and robot.status().fault is None          # SIPs read at the new rate
        assert fake.sips_at[-1][1] == 38400
        t = time.monotonic()
        robot.command(t, 0.2, 0.0)                                        # and commands reach the robot
        time.sleep(0.3)
        assert any(c == 11 and a == 200 for tc, c, a in fake.log if tc >= t)  # VEL 200 mm/s
    finally:
        robot.close()


def test_a_controller_that_stays_at_9600_is_heard_again_at_9600(pty_arcos):
    fake = pty_arcos(obeys_hostbaud=False)
    robot = P3ATRobot.open(fake.path, P3ATSpec(connect_timeout_s=6.0))
    try:
        assert fake.hostbaud == [2] and fake.rate == 9600
        assert fake.sent["mangled"] >= 1                 # what it sent while the driver listened at 38400
        assert fake.line_speed() == 9600                 # the driver went back
        assert _sips_flow(robot) and robot.status().fault is None
    finally:
        robot.close()


def test_no_switch_when_the_spec_keeps_the_connection_baud(pty_arcos):
    fake = pty_arcos()
    robot = P3ATRobot.open(fake.path, P3ATSpec(connect_timeout_s=6.0, switch_baud=0))
    try:
        assert fake.hostbaud == [] and fake.line_speed() == 9600
        assert _sips_flow(robot)
    finally:
        robot.close()
