"""The ActivMedia P3-AT over its serial port, in the ARCOS client–server protocol (thesis 3.1.1–3.1.2).

The thesis's rover laptop talks to the P3-AT's controller on a serial port. ARCOS packets (Pioneer 3
Operations Manual, "Client Commands"):

    0xFA 0xFB  count  command  [argtype  arg_lo  arg_hi]  checksum_hi  checksum_lo

``count`` is the number of bytes after it (command, argument, checksum). An integer argument has
type 0x3B (positive) or 0x1B (negative, the absolute value follows), two bytes, low byte first.
The checksum is the 16-bit sum of the data bytes (from ``command`` on) taken as big-endian pairs,
an odd last byte XOR-ed into the low byte; it is sent high byte first. The server answers with
packets of the same framing (server information packets, SIP, type 0x3X).

The connection: SYNC0, SYNC1, SYNC2 (each echoed by the robot), OPEN, ENABLE 1; then motion
commands, and a PULSE at least every second (the controller stops the motors when its watchdog,
2 s by default, sees nothing). Motion: VEL (mm/s) and RVEL (deg/s); a wheel command V, ΔV
(m/s) is sent as VEL = V and RVEL = ΔV / width (eq. 2.20): the controller's own speed loop turns
them back into wheel speeds V ± ΔV/2 with its track ``width_m``.
"""

from __future__ import annotations

import logging
import math
import os
import threading
import time
from dataclasses import dataclass

__all__ = ["packet", "checksum", "parse_packets", "SIP", "P3ATRobot", "SYNC0", "SYNC1", "SYNC2", "OPEN", "CLOSE",
           "ENABLE", "PULSE", "VEL", "RVEL", "STOP", "E_STOP"]

log = logging.getLogger(__name__)

SYNC0, SYNC1, SYNC2 = 0, 1, 2
PULSE, OPEN, CLOSE, ENABLE = 0, 1, 2, 4
VEL, RVEL, STOP, E_STOP = 11, 21, 29, 55
_POS, _NEG = 0x3B, 0x1B
_HEADER = b"\xfa\xfb"
ANGLE_UNIT_RAD = 2 * math.pi / 4096  # THPOS units of the SIP


def checksum(data: bytes) -> int:
    """ARCOS checksum of the data bytes (command onwards): big-endian pairs summed in 16 bits, an odd
    last byte XOR-ed into the low byte."""
    c = 0
    n = len(data)
    for i in range(0, n - 1, 2):
        c = (c + ((data[i] << 8) | data[i + 1])) & 0xFFFF
    if n % 2:
        c ^= data[-1]
    return c


def packet(command: int, arg: int | None = None) -> bytes:
    """One client command packet, with an optional signed integer argument (|arg| < 32768)."""
    if not (isinstance(command, int) and 0 <= command <= 255):
        raise ValueError(f"`command` must be an integer in [0, 255], got {command!r}")
    data = bytes([command])
    if arg is not None:
        a = int(arg)
        if abs(a) > 0x7FFF:
            raise ValueError(f"`arg` must be within ±32767, got {a}")
        data += bytes([_POS if a >= 0 else _NEG, abs(a) & 0xFF, abs(a) >> 8])
    c = checksum(data)
    return _HEADER + bytes([len(data) + 2]) + data + bytes([c >> 8, c & 0xFF])


def parse_packets(buffer: bytearray) -> list[bytes]:
    """Take the complete, valid packets' data (the bytes between count and checksum) out of
    ``buffer`` (consumed in place); bytes that are not a packet, or fail their checksum, are skipped."""
    out = []
    while True:
        i = buffer.find(_HEADER)
        if i < 0:
            del buffer[:max(0, len(buffer) - 1)]
            return out
        del buffer[:i]
        if len(buffer) < 3:
            return out
        n = buffer[2]
        if len(buffer) < 3 + n:
            return out
        body, chk = bytes(buffer[3:1 + n]), bytes(buffer[1 + n:3 + n])
        if n >= 2 and checksum(body) == (chk[0] << 8 | chk[1]):
            out.append(body)
            del buffer[:3 + n]
        else:
            del buffer[:2]  # not a packet: look for the next header


@dataclass(frozen=True)
class SIP:
    """The start of a standard server information packet: odometry x, y (m), heading (rad), left and
    right wheel speeds (m/s), battery (V)."""

    x: float
    y: float
    heading: float
    left: float
    right: float
    battery_v: float

    @classmethod
    def parse(cls, body: bytes) -> "SIP | None":
        if len(body) < 12 or (body[0] & 0xF0) != 0x30:
            return None

        def u16(i):
            return body[i] | body[i + 1] << 8

        def s16(i):
            v = u16(i)
            return v - 0x10000 if v & 0x8000 else v

        return cls(u16(1) / 1000.0, u16(3) / 1000.0, s16(5) * ANGLE_UNIT_RAD, s16(7) / 1000.0, s16(9) / 1000.0,
                   body[11] / 10.0)


class P3ATRobot:
    """A P3-AT on a serial port (a file descriptor opened read-write). Use :meth:`open` for a device.

    ``command(t, v, dv)`` sends VEL and RVEL; ``stop()`` sends STOP; a background thread sends the
    PULSE keep-alive and reads the server packets (the newest SIP in :attr:`sip`)."""

    def __init__(self, fd: int, *, width_m: float = 0.40, pulse_s: float = 0.5):
        if not (math.isfinite(width_m) and width_m > 0):
            raise ValueError(f"`width_m` must be a positive number, got {width_m!r}")
        self.fd, self.width_m, self.pulse_s = fd, width_m, pulse_s
        self.sip: SIP | None = None
        self._lock = threading.Lock()
        self._buf = bytearray()
        self._closed = threading.Event()
        self._thread: threading.Thread | None = None

    @classmethod
    def open(cls, port: str, *, baud: int = 9600, **kw) -> "P3ATRobot":
        """Open the serial device ``port`` at ``baud`` (8N1, raw), connect and enable the motors."""
        import termios
        import tty

        from .._validate import InputError

        try:
            fd = os.open(port, os.O_RDWR | os.O_NOCTTY)
        except OSError as e:
            raise InputError(f"{port}: cannot open the robot's serial port ({e.strerror})") from None
        try:
            tty.setraw(fd)
            attrs = termios.tcgetattr(fd)
            speed = getattr(termios, f"B{baud}")
            attrs[4] = attrs[5] = speed
            termios.tcsetattr(fd, termios.TCSANOW, attrs)
        except (termios.error, AttributeError):
            pass  # not a real serial line (a pseudo-terminal, a socket): raw bytes all the same
        robot = cls(fd, **kw)
        robot.connect()
        return robot

    def _write(self, data: bytes) -> None:
        with self._lock:
            os.write(self.fd, data)

    def _read(self, timeout: float) -> list[bytes]:
        import select

        r, _, _ = select.select([self.fd], [], [], timeout)
        if r:
            try:
                self._buf += os.read(self.fd, 512)
            except OSError:
                return []
        return parse_packets(self._buf)

    def connect(self, timeout_s: float = 2.0) -> None:
        """The SYNC0–2 handshake (each echoed), OPEN, ENABLE; then start the keep-alive thread."""
        for sync in (SYNC0, SYNC1, SYNC2):
            t_end = time.monotonic() + timeout_s
            while True:
                self._write(packet(sync))
                got = self._read(0.1)
                if any(b[:1] == bytes([sync]) for b in got):
                    break
                if time.monotonic() > t_end:
                    raise ConnectionError(f"the robot did not answer SYNC{sync}")
        self._write(packet(OPEN))
        self._write(packet(ENABLE, 1))
        self._thread = threading.Thread(target=self._keep_alive, name="p3at", daemon=True)
        self._thread.start()

    def _keep_alive(self) -> None:
        next_pulse = 0.0
        while not self._closed.is_set():
            now = time.monotonic()
            if now >= next_pulse:
                self._write(packet(PULSE))
                next_pulse = now + self.pulse_s
            for body in self._read(0.05):
                sip = SIP.parse(body)
                if sip is not None:
                    self.sip = sip

    def command(self, t: float, v: float, dv: float) -> None:
        vel = int(round(v * 1000.0))
        rvel = int(round(math.degrees(dv / self.width_m)))
        self._write(packet(VEL, vel) + packet(RVEL, rvel))

    def stop(self) -> None:
        self._write(packet(STOP))

    def close(self) -> None:
        if self._closed.is_set():
            return
        try:
            self.stop()
            self._write(packet(CLOSE))
        except OSError:
            pass
        self._closed.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
        os.close(self.fd)
