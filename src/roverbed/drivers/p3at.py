"""A Pioneer (the thesis's P3-AT, or any ARCOS robot) as a :class:`~roverbed.drivers.base.Robot` (thesis 3.1.1–3.1.2).

The thesis's rover laptop talks to the P3-AT's controller on its serial port; simulators and
serial-to-Wi-Fi bridges offer the same byte stream on TCP. The packets are :mod:`.arcos`'s.

The connection, as the reference client makes it (ARIA ``ArRobot::asyncConnectHandler``):

1. SYNC0, SYNC1, SYNC2, one at a time, each waited for ``sync_timeout_s`` (1 s) — a quicker
   re-send reaches the robot after it has moved on, where command 2 is CLOSE. Packets that are
   not the echo awaited (a late echo of an earlier SYNC, a duplicate) are ignored; SIPs mean the
   robot is still in a session left by a client that died: CLOSE, wait a cycle, start again.
   The SYNC2 reply names the robot's type; its parameters (:data:`.arcos.ROBOT_TYPES`) convert
   the robot's units, unless ``robot_type`` overrides it.
2. OPEN; CONFIG requested and waited for up to 1 s (older firmware does not answer); on a serial
   line, HOSTBAUD to the type's ``switch_to_baud`` where CONFIG says the firmware can (the output
   drained at the old rate, what arrived at it dropped, then a SIP within 0.9 s at the new baud,
   else back to the old one); ENABLE 1; SETA/SETRA.
3. Connected only once SIPs arrive: a session that sends none is a failed attempt (CLOSE, start
   again), never a success.

Then a thread reads the packets and sends PULSE every ``pulse_s`` (the firmware's watchdog stops
the motors after 2 s of silence); no SIP for ``sip_timeout_s`` (0.5 s) is a fault in
:meth:`status`, on which the rover program stops.

Odometry: X and Y are 15-bit counters that wrap; the first is read as signed (±16384 units, ±7.6 m
on a P3-AT) and the rest accumulated as deltas wrapped to that range, in the robot's distance
units, times ``dist_conv`` (0.465 mm on a ``p3at``, 1.0 on a ``p3at-sh``). A delta beyond what the
robot's top speed allows since the last SIP is refused and counted (``stats["sip_jumps"]``).

Motion, ``drive``: "vel_rvel" sends VEL = V and RVEL = ΔV / ``width_m`` (eq. 2.20). The default
width is the onboard controller's design width 150/257 m (``P3AT.effective_width_m``, eq. 2.23),
not the 0.40 m track: the controller's gains assume ω = ΔV / 0.584 m, so a robot that executes
RVEL must turn at that rate (the firmware's own DiffConvFactor, 0.0034 for a P3-AT, says the same:
2 / 0.0034 mm = 0.588 m). "vel2" sends each wheel's speed V ∓ ΔV/2 in VEL2 (as the thesis commanded
its wheels), in the type's 20 mm/s steps, so its resolution is coarser.
"""

from __future__ import annotations

import logging
import math
import socket
import threading
import time

from ..schema.driver import P3ATSpec
from . import arcos
from .arcos import (CLOSE, CONFIG, E_STOP, ENABLE, HOSTBAUD, OPEN, PULSE, RVEL, SETA, SETRA, STOP, SYNC0, SYNC1,
                    SYNC2, VEL, VEL2, SIP, Config, PacketStream, RobotParams, SyncReply, checksum, packet,
                    parse_packets)
from .base import Odometry, RobotStatus

__all__ = ["P3ATRobot", "open_transport", "SerialTransport", "TcpTransport", "packet", "checksum", "parse_packets",
           "SIP", "SYNC0", "SYNC1", "SYNC2", "OPEN", "CLOSE", "ENABLE", "PULSE", "VEL", "RVEL", "VEL2", "STOP",
           "E_STOP"]

log = logging.getLogger(__name__)
_WRAP = 0x8000


class SerialTransport:
    """A serial port through pyserial (8N1, raw)."""

    can_switch_baud = True

    def __init__(self, port: str, baud: int):
        import serial

        self.name = port
        try:
            self._s = serial.Serial(port, baudrate=baud, timeout=0)
        except (serial.SerialException, OSError) as e:
            raise ConnectionError(f"{port}: cannot open the robot's serial port ({e})") from None
        self.baud = baud

    def write(self, data: bytes) -> None:
        self._s.write(data)

    def read(self, timeout: float) -> bytes:
        self._s.timeout = max(0.0, timeout)
        first = self._s.read(1)
        return first + self._s.read(self._s.in_waiting) if first else b""

    def set_baud(self, baud: int) -> None:
        """Switch the line to ``baud``: what was written goes out at the old rate first (drained),
        and what arrived at the old rate is dropped — it cannot answer anything asked at the new."""
        self._s.flush()
        self._s.baudrate = baud
        self._s.reset_input_buffer()
        self.baud = baud

    def close(self) -> None:
        self._s.close()


class TcpTransport:
    """A TCP connection (a simulator, a serial-to-Wi-Fi bridge): no baud to switch."""

    can_switch_baud = False

    def __init__(self, host: str, port: int, timeout_s: float = 5.0):
        self.name = f"tcp:{host}:{port}"
        try:
            self._s = socket.create_connection((host, port), timeout=timeout_s)
        except OSError as e:
            raise ConnectionError(f"{self.name}: cannot connect to the robot ({e.strerror or e})") from None
        self._s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

    def write(self, data: bytes) -> None:
        self._s.sendall(data)

    def read(self, timeout: float) -> bytes:
        self._s.settimeout(max(1e-4, timeout))
        try:
            data = self._s.recv(4096)
        except socket.timeout:
            return b""
        if not data:
            raise ConnectionError(f"{self.name}: the robot closed the connection")
        return data

    def set_baud(self, baud: int) -> None:
        raise ValueError("a TCP connection has no baud")

    def close(self) -> None:
        self._s.close()


def open_transport(target: str, baud: int = 9600):
    """``tcp:HOST:PORT`` or a serial device path."""
    if target.startswith("tcp:"):
        host, _, port = target[4:].rpartition(":")
        if not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise ValueError(f"{target}: expected tcp:HOST:PORT")
        return TcpTransport(host, int(port))
    return SerialTransport(target, baud)


class P3ATRobot:
    """An ARCOS robot over ``transport`` (:func:`open_transport`), set up by ``spec``. Use
    :meth:`open` to connect; :attr:`params` the robot type's, :attr:`identity` its SYNC2 reply,
    :attr:`config` its CONFIG packet (None: not answered), :attr:`stats` counters."""

    def __init__(self, transport, spec: P3ATSpec | None = None, *, reopen=None):
        self.spec = spec or P3ATSpec()
        self._t = transport
        self._reopen = reopen  # a new transport to the same robot (None: none can be had)
        self._lock = threading.Lock()
        self._stream = PacketStream()
        self._closed = threading.Event()
        self._thread: threading.Thread | None = None
        self.params: RobotParams | None = None
        self.identity: SyncReply | None = None
        self.config: Config | None = None
        self.sip: SIP | None = None
        self._t_sip = math.nan
        self._raw: tuple[int, int] | None = None
        self._acc = [0, 0]
        self._odo: Odometry | None = None
        self._error: str | None = None
        self.stats = {"sips": 0, "sip_jumps": 0, "reconnect_closes": 0, "attempts": 0}

    @classmethod
    def open(cls, target: str, spec: P3ATSpec | None = None) -> "P3ATRobot":
        """Open ``target`` (``tcp:HOST:PORT`` or a serial device), connect and enable the motors."""
        spec = spec or P3ATSpec()
        t_end = time.monotonic() + spec.connect_timeout_s
        while True:  # a robot behind a bridge, or a simulator between sessions, may refuse for a moment
            try:
                transport = open_transport(target, spec.baud)
                break
            except ConnectionError:
                if time.monotonic() + 0.2 > t_end:
                    raise
                time.sleep(0.2)
        robot = cls(transport, spec, reopen=lambda: open_transport(target, spec.baud))
        try:
            robot.connect()
        except BaseException:
            robot._t.close()
            raise
        return robot

    # -- the wire
    def _write(self, data: bytes) -> None:
        with self._lock:
            self._t.write(data)

    def _packets(self, timeout: float) -> list[bytes]:
        return self._stream.feed(self._t.read(timeout))

    def _wait(self, want, timeout: float):
        """Read packets for up to ``timeout`` s until ``want(body)`` returns a value (returned);
        SIPs are taken as they pass. None on timeout."""
        t_end = time.monotonic() + timeout
        while (left := t_end - time.monotonic()) > 0:
            for body in self._packets(min(left, 0.05)):
                self._take_sip(body)
                got = want(body)
                if got is not None:
                    return got
        return None

    # -- the handshake
    def _sync(self) -> SyncReply | None:
        """SYNC0–2; the SYNC2 reply, or None to start again (no echo, or a session left open: closed)."""
        for sync in (SYNC0, SYNC1, SYNC2):
            self._write(packet(sync))
            got = self._wait(lambda b: "sip" if b[:1] in (b"\x32", b"\x33") else (b if b[0] == sync else None),
                             self.spec.sync_timeout_s)
            if got is None:
                log.info("%s: no echo of SYNC%d", self._t.name, sync)
                return None
            if got == "sip":
                log.info("%s: the robot is still in a session: closing it", self._t.name)
                self.stats["reconnect_closes"] += 1
                self._write(packet(CLOSE))
                self._wait(lambda b: (self._write(packet(CLOSE)) if b[:1] in (b"\x32", b"\x33") else None),
                           2 * self.spec.sync_timeout_s)
                self._stream.clear()
                return None
            if sync == SYNC2:
                return SyncReply.decode(got)
        return None

    def connect(self) -> None:
        """Connect (the module's steps 1–3), then start the reader thread; ConnectionError if no
        attempt within ``connect_timeout_s`` gets SIPs flowing."""
        t_end = time.monotonic() + self.spec.connect_timeout_s
        why = "no answer to SYNC0"
        while time.monotonic() < t_end:
            self.stats["attempts"] += 1
            try:
                reply = self._sync()
            except OSError as e:  # ConnectionError too: a server that drops the line on CLOSE
                if self._reopen is None:
                    raise
                why = f"the connection dropped ({e}); dialled again"
                self._redial(t_end)
                continue
            if reply is None:
                continue
            try:
                self.params = arcos.robot_params(self.spec.robot_type or reply.subtype)
            except ValueError as e:
                raise ConnectionError(f"{self._t.name}: {e}; give the type with --robot-type") from None
            self.identity = reply
            self._write(packet(OPEN))
            self._write(packet(CONFIG, 1))
            self.config = self._wait(Config.decode, 1.0)
            self._switch_baud()
            self._write(packet(ENABLE, 1))
            self._set_accelerations()
            self._t_sip = math.nan
            if self._wait(lambda b: True if b[:1] in (b"\x32", b"\x33") else None, 2 * self.spec.sync_timeout_s):
                self._thread = threading.Thread(target=self._run, name="p3at", daemon=True)
                self._thread.start()
                log.info("%s: connected to %s (%s, %s)", self._t.name, reply.name, reply.type, self.params.subtype)
                return
            why = "the robot answered the handshake but sends no SIP"
            self._write(packet(CLOSE))
        raise ConnectionError(f"{self._t.name}: cannot connect to the robot: {why}")

    def _redial(self, t_end: float) -> None:
        """A new transport in place of a dropped one (retrying until ``t_end``)."""
        self._t.close()
        self._stream.clear()
        self.stats["redials"] = self.stats.get("redials", 0) + 1
        while True:
            try:
                self._t = self._reopen()
                return
            except ConnectionError:
                if time.monotonic() + 0.2 > t_end:
                    raise
                time.sleep(0.2)

    def _switch_baud(self) -> None:
        target = self.spec.switch_baud if self.spec.switch_baud is not None else self.params.switch_to_baud
        if not (self._t.can_switch_baud and target and self.config is not None and self.config.reset_baud == 2
                and target > self._t.baud and target in arcos.BAUD_CODES):
            return
        old = self._t.baud
        self._write(packet(HOSTBAUD, arcos.baud_code(target)))
        time.sleep(0.01)
        self._t.set_baud(target)
        self._stream.clear()
        self._write(packet(PULSE))
        # the session is open, so the controller sends a SIP every cycle: one read at the new rate
        # says it switched (any packet would do as well, but a SIP is what must flow)
        if self._wait(lambda b: True if b[:1] in (b"\x32", b"\x33") else None, 0.9) is None:
            log.warning("%s: the controller did not switch to %d baud; staying at %d", self._t.name, target, old)
            self._t.set_baud(old)
            self._stream.clear()
        else:
            log.info("%s: switched to %d baud", self._t.name, target)

    def _set_accelerations(self) -> None:
        p, c, s = self.params, self.config, self.spec
        a = s.trans_accel_mps2 * 1000.0 if s.trans_accel_mps2 else (p.trans_accel_mmps2 or (c and c.trans_accel))
        r = s.rot_accel_degps2 or p.rot_accel_degps2 or (c and c.rot_accel)
        for cmd, v in ((SETA, a), (SETRA, r)):
            if v:
                self._write(packet(cmd, min(32767, round(v))) + packet(cmd, -min(32767, round(v))))

    # -- the SIPs
    def _take_sip(self, body: bytes) -> None:
        sip = SIP.decode(body)
        if sip is None or self.params is None:
            return
        now = time.time()
        p = self.params
        if self._raw is None:
            self._acc = [v - _WRAP if v >= _WRAP // 2 else v for v in (sip.x, sip.y)]
        else:
            dt = max(0.1, now - self._t_wall)
            bound = 2.0 * p.max_velocity_mmps * dt / p.dist_conv + 50
            d = [((v - old + _WRAP // 2) % _WRAP) - _WRAP // 2 for v, old in zip((sip.x, sip.y), self._raw)]
            if abs(d[0]) > bound or abs(d[1]) > bound:
                self.stats["sip_jumps"] += 1
            else:
                self._acc = [self._acc[0] + d[0], self._acc[1] + d[1]]
        self._raw, self._t_wall = (sip.x, sip.y), now
        v = p.speed_mps(sip.left_vel + sip.right_vel) / 2.0
        w = (math.radians(sip.rot_vel / 10.0) if sip.rot_vel is not None
             else p.speed_mps(sip.right_vel - sip.left_vel) * 1000.0 / 2.0 * p.diff_conv)
        self._odo = Odometry(now, p.position_m(self._acc[0]), p.position_m(self._acc[1]), p.heading_rad(sip.th),
                             v, w)
        self.sip = sip
        self._t_sip = time.monotonic()
        self.stats["sips"] += 1

    def _run(self) -> None:
        next_pulse = 0.0
        while not self._closed.is_set():
            try:
                now = time.monotonic()
                if now >= next_pulse:
                    self._write(packet(PULSE))
                    next_pulse = now + self.spec.pulse_s
                for body in self._packets(0.05):
                    self._take_sip(body)
            except (OSError, ConnectionError) as e:
                if not self._closed.is_set():
                    self._error = f"the connection to the robot failed ({e})"
                    log.error("%s: %s", self._t.name, self._error)
                return

    # -- the Robot protocol
    def _args(self, v: float, dv: float) -> tuple[int, int]:
        """The command (V, ΔV) as the protocol carries it: (VEL mm/s, RVEL whole deg/s), or for VEL2
        (its argument, 0): the wheels in the type's steps."""
        if not (math.isfinite(v) and math.isfinite(dv)):
            raise ValueError(f"`v` and `dv` must be finite, got {v!r}, {dv!r}")
        if self.spec.drive == "vel2":
            return arcos.vel2_arg((v - dv / 2) * 1000.0, (v + dv / 2) * 1000.0, self.params.vel2_divisor), 0
        return (max(-32767, min(32767, round(v * 1000.0))),
                max(-32767, min(32767, round(math.degrees(dv / self.spec.width_m)))))

    def as_received(self, v: float, dv: float) -> tuple[float, float]:
        """The command (V, ΔV) m/s as the robot receives it, after the protocol's rounding: RVEL in whole
        degrees per second is ΔV in steps of width·1°/s (10 mm/s at 0.584 m), VEL2 the wheels in the
        type's steps (20 mm/s on a P3-AT)."""
        a, b = self._args(v, dv)
        if self.spec.drive == "vel2":
            left, right = arcos.vel2_split(a, self.params.vel2_divisor)
            return (left + right) / 2000.0, (right - left) / 1000.0
        return a / 1000.0, math.radians(b) * self.spec.width_m

    def command(self, t: float, v: float, dv: float) -> None:
        a, b = self._args(v, dv)
        self._write(packet(VEL2, a) if self.spec.drive == "vel2" else packet(VEL, a) + packet(RVEL, b))

    def stop(self) -> None:
        self._write(packet(STOP))

    def estop(self) -> None:
        self._write(packet(E_STOP))

    def odometry(self) -> Odometry | None:
        return self._odo

    def status(self) -> RobotStatus:
        sip, age = self.sip, time.monotonic() - self._t_sip
        fault = self._error
        if fault is None and not age <= self.spec.sip_timeout_s:
            fault = (f"no SIP from the robot for {age:.1f} s" if math.isfinite(age)
                     else "no SIP from the robot since connecting")
        if sip is None:
            return RobotStatus(fault=fault)
        if fault is None and sip.estop_pressed:
            fault = "the robot's e-stop is pressed"
        tenths = sip.battery_x10 if sip.battery_x10 is not None else sip.battery
        # a controller without a battery reading sends 0 (AMRISim's pioneer-lx): unknown, not 0 V
        return RobotStatus(battery_v=tenths / 10.0 if tenths else math.nan,
                           motors_enabled=sip.motors_enabled, stalled=sip.left_stalled or sip.right_stalled,
                           bumped=sip.front_bumped or sip.rear_bumped, fault=fault)

    def close(self) -> None:
        if self._closed.is_set():
            return
        try:
            self.stop()
            self._write(packet(CLOSE))
        except (OSError, ConnectionError):
            pass
        self._closed.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
        self._t.close()
