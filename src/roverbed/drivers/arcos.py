"""The ARCOS client–server protocol of the Pioneer robots' controllers: packets, SIPs, robot types.

A codec only (no I/O): the driver (:mod:`roverbed.drivers.p3at`) and an ARCOS server emulator
both build on it. What it encodes was learnt from the Pioneer 3 Operations Manual ("Client
Commands", "Server Information Packets") and from how the reference client reads the wire: ARIA
(the AriaCoda repository), ``ArRobotPacket.cpp`` (framing, checksum), ``ArRobotPacketSender.cpp``
(integer and string arguments), ``ArRobotPacketReceiver.cpp`` (the 200-byte packet bound),
``ArRobot.cpp`` (``processMotorPacket``: the SIP; ``asyncConnectHandler``: the handshake and the
SYNC2 reply), ``ArRobotConfigPacketReader.cpp`` (the CONFIG packet) and ``params/*.p`` (the robot
types). No code of it is used here; the numbers of the robot types are facts quoted from those files.

Framing, both directions::

    0xFA 0xFB  count  body…  checksum_hi  checksum_lo

``count`` is the number of bytes after it (the body and the two checksum bytes), 3…200. The body's
first byte is the client's command number or the server packet's type. The checksum is the 16-bit
sum of the body taken as big-endian pairs, an odd last byte XOR-ed into the low byte.

A client command's argument, after the command byte: an integer is 0x3B (≥ 0) or 0x1B (< 0, the
absolute value follows) and two bytes low first; a string is 0x2B, a length byte and the bytes
(the reference client adds a NUL after them, and so does :func:`packet`).

All multi-byte numbers in server packets are little-endian. Units on the wire are the robot's own
and differ per robot type (:class:`RobotParams` converts): distance units × ``dist_conv`` = mm,
angle units × ``angle_conv`` = rad, velocity units × ``vel_conv`` = mm/s.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

__all__ = ["checksum", "frame", "packet", "server_packet", "parse_packets", "decode_command", "ClientCommand",
           "PacketStream", "SIP", "SyncReply", "Config", "RobotParams", "ROBOT_TYPES", "robot_params",
           "vel2_arg", "vel2_split", "baud_code", "BAUD_CODES", "MAX_COUNT", "HEADER",
           "SYNC0", "SYNC1", "SYNC2", "PULSE", "OPEN", "CLOSE", "POLLING", "ENABLE", "SETA", "SETV", "SETO",
           "MOVE", "ROTATE", "SETRV", "VEL", "HEAD", "DHEAD", "SAY", "CONFIG", "ENCODER", "RVEL", "SETRA", "SONAR",
           "STOP", "VEL2", "HOSTBAUD", "E_STOP", "INTARG", "NINTARG", "STRARG", "SIP_STOPPED", "SIP_MOVING",
           "CONFIG_PACKET"]

HEADER = b"\xfa\xfb"
MAX_COUNT = 200
"""The largest ``count`` a packet may have (the reference client refuses more)."""

SYNC0, SYNC1, SYNC2 = 0, 1, 2
# client commands (number: argument, unit)
PULSE = 0      # none: keep-alive for the controller's watchdog
OPEN = 1       # none: start the session (SIPs begin)
CLOSE = 2      # none: end the session (SIPs stop, motors stop)
POLLING = 3    # string: sonar polling sequence
ENABLE = 4     # int: 1 enables the motors, 0 disables
SETA = 5       # int: translational acceleration (> 0) or deceleration (< 0), mm/s²
SETV = 6       # int: maximum translational speed, mm/s
SETO = 7       # none: reset the odometry origin to 0, 0, 0
MOVE = 8       # int: translate by, mm
ROTATE = 9     # int: rotational speed, deg/s (as RVEL)
SETRV = 10     # int: maximum rotational speed, deg/s
VEL = 11       # int: translational speed, mm/s
HEAD = 12      # int: absolute heading setpoint, deg
DHEAD = 13     # int: relative heading setpoint, deg
SAY = 15       # string: tones
CONFIG = 18    # int: request a CONFIG packet
ENCODER = 19   # int: encoder packets (> 0 continuous, 0 stop)
RVEL = 21      # int: rotational speed, deg/s
SETRA = 23     # int: rotational acceleration (> 0) or deceleration (< 0), deg/s²
SONAR = 28     # int: sonars on (1) or off (0)
STOP = 29      # none: stop (decelerating)
VEL2 = 32      # int: wheel speeds, left in bits 8–15, right in bits 0–7, signed, units of vel2_divisor mm/s
HOSTBAUD = 50  # int: host serial port's baud: 0=9600, 1=19200, 2=38400, 3=57600, 4=115200
E_STOP = 55    # none: emergency stop, overrides deceleration

INTARG, NINTARG, STRARG = 0x3B, 0x1B, 0x2B
SIP_STOPPED, SIP_MOVING = 0x32, 0x33
CONFIG_PACKET = 0x20
BAUD_CODES = {9600: 0, 19200: 1, 38400: 2, 57600: 3, 115200: 4}


def checksum(data: bytes) -> int:
    """ARCOS checksum of a packet's body: big-endian pairs summed in 16 bits, an odd last byte
    XOR-ed into the low byte."""
    c = 0
    n = len(data)
    for i in range(0, n - 1, 2):
        c = (c + ((data[i] << 8) | data[i + 1])) & 0xFFFF
    if n % 2:
        c ^= data[-1]
    return c


def frame(body: bytes) -> bytes:
    """A packet with header, count and checksum around ``body`` (1…198 bytes)."""
    if not 1 <= len(body) <= MAX_COUNT - 2:
        raise ValueError(f"`body` must be 1 to {MAX_COUNT - 2} bytes, got {len(body)}")
    c = checksum(body)
    return HEADER + bytes([len(body) + 2]) + bytes(body) + bytes([c >> 8, c & 0xFF])


def packet(command: int, arg: int | str | bytes | None = None) -> bytes:
    """One client command packet: ``arg`` None, a signed integer (−32768…32767) or a string
    (at most 195 bytes, sent length-prefixed and NUL-terminated)."""
    if not (isinstance(command, int) and 0 <= command <= 255):
        raise ValueError(f"`command` must be an integer in [0, 255], got {command!r}")
    data = bytes([command])
    if isinstance(arg, (str, bytes)):
        s = arg.encode("ascii") if isinstance(arg, str) else bytes(arg)
        if len(s) > MAX_COUNT - 5 - 1 or b"\x00" in s:
            raise ValueError(f"`arg` must be at most {MAX_COUNT - 6} bytes without NUL, got {len(s)}")
        data += bytes([STRARG, len(s)]) + s + b"\x00"
    elif arg is not None:
        a = int(arg)
        if not -0x8000 <= a <= 0x7FFF:
            raise ValueError(f"`arg` must be within [-32768, 32767], got {a}")
        data += bytes([INTARG if a >= 0 else NINTARG, abs(a) & 0xFF, abs(a) >> 8])
    return frame(data)


def server_packet(ptype: int, payload: bytes = b"") -> bytes:
    """One server packet of type ``ptype`` (SIP 0x32/0x33, CONFIG 0x20, a SYNC echo 0–2…)."""
    if not (isinstance(ptype, int) and 0 <= ptype <= 255):
        raise ValueError(f"`ptype` must be an integer in [0, 255], got {ptype!r}")
    return frame(bytes([ptype]) + bytes(payload))


@dataclass(frozen=True)
class ClientCommand:
    """A decoded client command: ``command`` number and ``arg`` (None, an int, or the string's bytes)."""

    command: int
    arg: int | bytes | None = None


def decode_command(body: bytes) -> ClientCommand | None:
    """A client packet's body as a command; None if its argument is malformed (unknown type,
    wrong length)."""
    if not body:
        return None
    if len(body) == 1:
        return ClientCommand(body[0])
    kind = body[1]
    if kind in (INTARG, NINTARG) and len(body) == 4:
        v = body[2] | body[3] << 8
        return ClientCommand(body[0], v if kind == INTARG else -v)
    if kind == STRARG and len(body) >= 3 and len(body) - 3 in (body[2], body[2] + 1):
        return ClientCommand(body[0], bytes(body[3:3 + body[2]]))
    return None


class PacketStream:
    """A resynchronising parser of a byte stream: :meth:`feed` returns the bodies of the complete,
    valid packets; what is not one is skipped and counted, never raised.

    Counters: ``packets`` accepted, ``bad_checksum``, ``bad_length`` (count < 3 or > 200),
    ``garbage_bytes`` (bytes skipped before a header), ``overflow`` (bytes dropped because the
    buffer, bounded by ``max_buffer``, was full). After a refusal the parser looks for the next
    header from one byte on, so a packet that starts inside a broken one is still found."""

    def __init__(self, max_buffer: int = 4096):
        self._buf = bytearray()
        self._max = int(max_buffer)
        self.packets = self.bad_checksum = self.bad_length = self.garbage_bytes = self.overflow = 0

    @property
    def refused(self) -> int:
        """Packets refused (bad checksum or length)."""
        return self.bad_checksum + self.bad_length

    @property
    def pending(self) -> int:
        """Bytes waiting for the rest of a packet."""
        return len(self._buf)

    def clear(self) -> None:
        """Forget the bytes waiting."""
        self._buf.clear()

    def feed(self, data: bytes) -> list[bytes]:
        buf = self._buf
        buf += data
        if len(buf) > self._max:
            self.overflow += len(buf) - self._max
            del buf[:len(buf) - self._max]
        out = []
        while True:
            i = buf.find(HEADER)
            if i < 0:
                keep = 1 if buf[-1:] == HEADER[:1] else 0
                self.garbage_bytes += len(buf) - keep
                del buf[:len(buf) - keep]
                return out
            if i:
                self.garbage_bytes += i
                del buf[:i]
            if len(buf) < 3:
                return out
            n = buf[2]
            if n < 3 or n > MAX_COUNT:
                self.bad_length += 1
                del buf[:1]
                continue
            if len(buf) < 3 + n:
                return out
            body = bytes(buf[3:1 + n])
            if checksum(body) == (buf[1 + n] << 8 | buf[2 + n]):
                out.append(body)
                self.packets += 1
                del buf[:3 + n]
            else:
                self.bad_checksum += 1
                del buf[:1]


def parse_packets(buffer: bytearray) -> list[bytes]:
    """Take the complete, valid packets' bodies out of ``buffer`` (consumed in place; an incomplete
    packet stays). Uncounted; a connection keeps a :class:`PacketStream`."""
    s = PacketStream(max_buffer=max(4096, len(buffer)))
    out = s.feed(bytes(buffer))
    buffer[:] = s._buf
    return out


def _cstr(body: bytes, i: int) -> tuple[str, int]:
    """The NUL-terminated string at ``i`` (to the end if unterminated) and the index after it."""
    j = body.find(b"\x00", i)
    j = len(body) if j < 0 else j
    return body[i:j].decode("latin-1"), j + 1


@dataclass(frozen=True)
class SyncReply:
    """The SYNC2 reply: the robot's ``name``, ``type`` (class, e.g. "Pioneer") and ``subtype`` (its
    model, e.g. "p3at"; the key of :data:`ROBOT_TYPES`, compared lower-case)."""

    name: str
    type: str
    subtype: str

    @classmethod
    def decode(cls, body: bytes) -> "SyncReply | None":
        """From a SYNC2 echo's body (type byte 2 then three NUL-terminated strings); None if it is
        not one."""
        if not body or body[0] != SYNC2:
            return None
        name, i = _cstr(body, 1)
        rtype, i = _cstr(body, i)
        sub, _ = _cstr(body, i)
        return cls(name, rtype, sub)

    def encode(self) -> bytes:
        """The whole SYNC2 reply packet."""
        return server_packet(SYNC2, b"".join(s.encode("latin-1") + b"\x00" for s in (self.name, self.type,
                                                                                     self.subtype)))


def _s16(v: int) -> int:
    v &= 0xFFFF
    return v - 0x10000 if v & 0x8000 else v


@dataclass(frozen=True)
class SIP:
    """A standard server information packet, in the robot's units (as ``processMotorPacket`` reads it).

    ``moving`` type 0x33 (else 0x32); ``x``, ``y`` position counters, distance units, 15 bits that
    wrap (the top bit of the 16 sent is not part of them); ``th`` heading, angle units (signed);
    ``left_vel``, ``right_vel`` wheel speeds, velocity units (signed); ``battery`` 0.1 V (one byte);
    ``stall`` stall and bumpers: bit 0 the left wheel stalled, bits 1–7 the rear bumpers, bit 8 the
    right wheel stalled, bits 9–15 the front bumpers; ``control`` the heading setpoint, angle units;
    ``flags`` bit 0 motors enabled, bits 1–4 sonar arrays on, bit 5 e-stop pressed; ``compass``
    2° units; ``sonars`` (number, range in range units) pairs. Then the optional tail later
    firmware sends, each present only if the ones before are: ``analog_select``, ``analog``,
    ``digin``, ``digout`` (a group of four), ``battery_x10`` 0.1 V (two bytes), ``charge_state``,
    ``rot_vel`` 0.1 deg/s, ``fault_flags``."""

    x: int = 0
    y: int = 0
    th: int = 0
    left_vel: int = 0
    right_vel: int = 0
    battery: int = 0
    stall: int = 0
    control: int = 0
    flags: int = 0
    compass: int = 0
    sonars: tuple[tuple[int, int], ...] = ()
    moving: bool = False
    analog_select: int | None = None
    analog: int | None = None
    digin: int | None = None
    digout: int | None = None
    battery_x10: int | None = None
    charge_state: int | None = None
    rot_vel: int | None = None
    fault_flags: int | None = None

    motors_enabled = property(lambda self: bool(self.flags & 0x01), doc="flags bit 0")
    estop_pressed = property(lambda self: bool(self.flags & 0x20), doc="flags bit 5")
    left_stalled = property(lambda self: bool(self.stall & 0x0001), doc="stall bit 0")
    right_stalled = property(lambda self: bool(self.stall & 0x0100), doc="stall bit 8")
    front_bumped = property(lambda self: bool(self.stall & 0xFE00), doc="stall bits 9-15")
    rear_bumped = property(lambda self: bool(self.stall & 0x00FE), doc="stall bits 1-7")

    _TAIL = (("analog_select", "<H"), ("analog", "<B"), ("digin", "<B"), ("digout", "<B"), ("battery_x10", "<H"),
             ("charge_state", "<B"), ("rot_vel", "<h"), ("fault_flags", "<H"))

    @classmethod
    def decode(cls, body: bytes) -> "SIP | None":
        """From a packet's body; None if it is not a well-formed SIP (wrong type, too short, sonar
        count beyond the packet)."""
        if len(body) < 20 or body[0] not in (SIP_STOPPED, SIP_MOVING):
            return None
        x, y, th, lv, rv, batt, stall, control, flags, compass, ns = struct.unpack_from("<HHhhhBHhHBB", body, 1)
        i = 20
        if len(body) < i + 3 * ns:
            return None
        sonars = tuple(struct.unpack_from("<BH", body, i + 3 * k) for k in range(ns))
        i += 3 * ns
        tail = {}
        for name, fmt in cls._TAIL:
            size = struct.calcsize(fmt)
            if len(body) < i + size:
                break
            tail[name] = struct.unpack_from(fmt, body, i)[0]
            i += size
        return cls(x & 0x7FFF, y & 0x7FFF, th, lv, rv, batt, stall, control, flags, compass, sonars,
                   body[0] == SIP_MOVING, **tail)

    def encode(self) -> bytes:
        """The whole SIP packet (position counters sent modulo 2¹⁵; every field bounded to its width)."""
        out = struct.pack("<HHhhhBHhHBB", self.x & 0x7FFF, self.y & 0x7FFF, _s16(self.th), _s16(self.left_vel),
                          _s16(self.right_vel), self.battery & 0xFF, self.stall & 0xFFFF, _s16(self.control),
                          self.flags & 0xFFFF, self.compass & 0xFF, len(self.sonars))
        out += b"".join(struct.pack("<BH", n & 0xFF, r & 0xFFFF) for n, r in self.sonars)
        for name, fmt in self._TAIL:
            v = getattr(self, name)
            if v is None:
                break
            out += struct.pack(fmt, _s16(v) if fmt == "<h" else v & (0xFF if fmt == "<B" else 0xFFFF))
        return server_packet(SIP_MOVING if self.moving else SIP_STOPPED, out)


# The CONFIG packet (type 0x20), the prefix every firmware sends: (field, format); "s" a
# NUL-terminated string. Units: velocities mm/s and deg/s, accelerations mm/s² and deg/s²,
# low_battery 0.1 V, watchdog ms, sip_cycle ms, bauds as HOSTBAUD codes.
_CONFIG_FIELDS = (
    ("type", "s"), ("subtype", "s"), ("serial", "s"), ("four_motors", "B"), ("rot_vel_top", "H"),
    ("trans_vel_top", "H"), ("rot_accel_top", "H"), ("trans_accel_top", "H"), ("pwm_max", "H"),
    ("robot_name", "s"),
    ("sip_cycle", "B"), ("host_baud", "B"), ("aux_baud", "B"), ("gripper", "H"), ("front_sonar", "H"),
    ("rear_sonar", "B"), ("low_battery", "H"), ("rev_count", "H"), ("watchdog", "H"), ("p2mpacs", "B"),
    ("stall_val", "H"), ("stall_count", "H"), ("joy_vel", "H"), ("joy_rvel", "H"), ("rot_vel_max", "H"),
    ("trans_vel_max", "H"), ("rot_accel", "H"), ("rot_decel", "H"), ("rot_kp", "H"), ("rot_kv", "H"),
    ("rot_ki", "H"), ("trans_accel", "H"), ("trans_decel", "H"), ("trans_kp", "H"), ("trans_kv", "H"),
    ("trans_ki", "H"), ("front_bumps", "B"), ("rear_bumps", "B"), ("charger", "B"), ("sonar_cycle", "B"),
    ("reset_baud", "B"))


@dataclass(frozen=True)
class Config:
    """The CONFIG packet's standard prefix (the reply to CONFIG, where the firmware answers it);
    fields in the order sent, units as in the comment above ``_CONFIG_FIELDS``. ``reset_baud`` 2:
    the firmware accepts HOSTBAUD. Bytes after the prefix (later firmware) are ignored."""

    type: str = "Pioneer"
    subtype: str = "p3at"
    serial: str = ""
    four_motors: int = 0
    rot_vel_top: int = 300
    trans_vel_top: int = 1200
    rot_accel_top: int = 300
    trans_accel_top: int = 1000
    pwm_max: int = 1000
    robot_name: str = ""
    sip_cycle: int = 100
    host_baud: int = 0
    aux_baud: int = 0
    gripper: int = 0
    front_sonar: int = 1
    rear_sonar: int = 0
    low_battery: int = 110
    rev_count: int = 16570
    watchdog: int = 2000
    p2mpacs: int = 1
    stall_val: int = 255
    stall_count: int = 0
    joy_vel: int = 500
    joy_rvel: int = 50
    rot_vel_max: int = 100
    trans_vel_max: int = 1000
    rot_accel: int = 100
    rot_decel: int = 100
    rot_kp: int = 40
    rot_kv: int = 20
    rot_ki: int = 0
    trans_accel: int = 300
    trans_decel: int = 300
    trans_kp: int = 40
    trans_kv: int = 20
    trans_ki: int = 0
    front_bumps: int = 0
    rear_bumps: int = 0
    charger: int = 0
    sonar_cycle: int = 40
    reset_baud: int = 2

    @classmethod
    def decode(cls, body: bytes) -> "Config | None":
        """From a packet's body; None if it is not a CONFIG packet or is shorter than the prefix."""
        if not body or body[0] != CONFIG_PACKET:
            return None
        i, kw = 1, {}
        for name, fmt in _CONFIG_FIELDS:
            if fmt == "s":
                if i >= len(body):
                    return None
                kw[name], i = _cstr(body, i)
                continue
            size = struct.calcsize("<" + fmt)
            if len(body) < i + size:
                return None
            kw[name] = struct.unpack_from("<" + fmt, body, i)[0]
            i += size
        return cls(**kw)

    def encode(self) -> bytes:
        """The whole CONFIG packet."""
        out = b""
        for name, fmt in _CONFIG_FIELDS:
            v = getattr(self, name)
            out += v.encode("latin-1") + b"\x00" if fmt == "s" else struct.pack("<" + fmt, int(v) & (
                0xFF if fmt == "B" else 0xFFFF))
        return server_packet(CONFIG_PACKET, out)


@dataclass(frozen=True)
class RobotParams:
    """One robot type's parameters, as ARIA's ``params/<subtype>.p`` states them.

    ``dist_conv`` mm per distance unit (position counters); ``angle_conv`` rad per angle unit
    (2π/4096); ``vel_conv`` mm/s per velocity unit; ``diff_conv`` (wheel speed difference, mm/s) →
    turn rate (rad/s) factor; ``vel2_divisor`` mm/s per VEL2 unit; ``width_mm``, ``length_mm`` the
    body's size; ``max_velocity_mmps`` the top translational speed; ``switch_to_baud`` the baud
    to switch the serial line to after connecting (0: stay); ``trans_accel_mmps2``,
    ``rot_accel_degps2``: the accelerations to set (0: the firmware's own, as the files have it)."""

    subtype: str
    dist_conv: float
    diff_conv: float
    width_mm: float
    length_mm: float
    max_velocity_mmps: float
    angle_conv: float = 2 * math.pi / 4096
    vel_conv: float = 1.0
    vel2_divisor: float = 20.0
    switch_to_baud: int = 38400
    trans_accel_mmps2: float = 0.0
    rot_accel_degps2: float = 0.0

    def position_m(self, counts: int) -> float:
        """A position counter (distance units) in m."""
        return counts * self.dist_conv / 1000.0

    def speed_mps(self, units: int) -> float:
        """A SIP wheel speed (velocity units) in m/s."""
        return units * self.vel_conv / 1000.0

    def heading_rad(self, units: int) -> float:
        """A SIP heading (angle units) in rad, wrapped to (−π, π]."""
        a = math.remainder(units * self.angle_conv, 2 * math.pi)
        return math.pi if a == -math.pi else a


def _p(subtype, dist, diff, width, length, vmax, **kw):
    return RobotParams(subtype, dist, diff, width, length, vmax, **kw)


ROBOT_TYPES: dict[str, RobotParams] = {p.subtype: p for p in (
    # params/<subtype>.p: DistConvFactor, DiffConvFactor, RobotWidth, RobotLength, MaxVelocity
    _p("p3at", 0.465, 0.0034, 505.0, 626.0, 1200.0),
    _p("p3at-sh", 1.0, 0.0034, 505.0, 626.0, 1200.0),
    _p("p3atiw-sh", 1.0, 0.0034, 490.0, 626.0, 1200.0),
    _p("p3dx", 0.485, 0.0056, 425.0, 511.0, 2200.0),
    _p("p3dx-sh", 1.0, 0.0056, 425.0, 511.0, 2200.0),
    _p("p2at", 1.32, 0.0034, 505.0, 626.0, 1200.0),
    _p("p2at8", 1.32, 0.0034, 505.0, 626.0, 1200.0),
    _p("p2at8+", 0.465, 0.0034, 505.0, 626.0, 1200.0),
    _p("p2dx", 0.84, 0.0056, 425.0, 511.0, 2200.0),
    _p("p2de", 0.969, 0.0056, 425.0, 511.0, 2200.0),
    _p("p2d8", 0.485, 0.0056, 425.0, 511.0, 2200.0),
    _p("p2d8+", 0.485, 0.0056, 425.0, 511.0, 2200.0),
    _p("amigo", 0.5083, 0.011, 279.0, 330.0, 1000.0, vel_conv=0.6154),
    _p("amigo-sh", 1.0, 0.011, 279.0, 330.0, 1000.0),
    _p("peoplebot-sh", 1.0, 0.006, 425.0, 513.0, 2200.0),
    _p("powerbot", 0.5813, 0.00373, 680.0, 911.0, 2000.0),
)}
"""The robot types by SYNC2 subtype (lower-case)."""


def robot_params(subtype: str) -> RobotParams:
    """The parameters of robot type ``subtype`` (case-insensitive); ValueError naming the known ones."""
    p = ROBOT_TYPES.get(str(subtype).strip().lower())
    if p is None:
        raise ValueError(f"robot type {subtype!r} unknown (known: {', '.join(sorted(ROBOT_TYPES))})")
    return p


def vel2_arg(left_mmps: float, right_mmps: float, divisor: float) -> int:
    """VEL2's integer argument for wheel speeds (mm/s): each rounded to units of ``divisor`` mm/s,
    bounded to ±127, left in the high byte and right in the low one as two's-complement bytes;
    the 16 bits sent as a signed integer (so a negative left wheel gives a NINTARG packet)."""
    lo = max(-127, min(127, round(left_mmps / divisor)))
    ro = max(-127, min(127, round(right_mmps / divisor)))
    return _s16(((lo & 0xFF) << 8) | (ro & 0xFF))


def vel2_split(arg: int, divisor: float) -> tuple[float, float]:
    """The wheel speeds (left, right; mm/s) of a VEL2 argument: the inverse of :func:`vel2_arg`."""
    u = arg & 0xFFFF
    hi, lo = u >> 8, u & 0xFF
    return (hi - 256 if hi & 0x80 else hi) * divisor, (lo - 256 if lo & 0x80 else lo) * divisor


def baud_code(baud: int) -> int:
    """HOSTBAUD's argument for ``baud``; ValueError if the firmware has no such rate."""
    if baud not in BAUD_CODES:
        raise ValueError(f"`baud` must be one of {sorted(BAUD_CODES)}, got {baud!r}")
    return BAUD_CODES[baud]

