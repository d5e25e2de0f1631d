"""A Pioneer emulator in the world: every simulated body served as an ARCOS server over TCP.

``roverbed world --arcos PORT0`` serves rover k (the k-th of the world's rovers) on
``HOST:PORT0+k−1``, so the real driver path (:mod:`roverbed.drivers.p3at`) and ARIA-based programs
drive the world's simulated bodies. The wire is the codec's (:mod:`roverbed.drivers.arcos`); what
this module adds is the firmware's behaviour, as the Pioneer 3 Operations Manual states it and the
reference client (ARIA) relies on it:

* **Server cycle**: one packet out per ``sip_cycle`` (100 ms): a pending reply (a SYNC echo, the
  SYNC2 reply, a CONFIG packet) or, once the session is open, a SIP. Commands take effect when
  they arrive; their replies wait for the next cycle.
* **Session** (:class:`Firmware`): SYNC0 → echo, SYNC1 → echo, SYNC2 → the reply naming the robot
  (name, "Pioneer", the subtype); every SYNC received is echoed, so a client that repeats one
  gets its duplicates. After the handshake the numbers are client commands (0 PULSE, 1 OPEN,
  2 CLOSE): OPEN starts the SIPs and zeroes the odometry where the body stands; CLOSE stops the
  robot and returns to waiting for SYNC0. The session belongs to the robot, not to the TCP
  connection (as a serial robot's does when its host program dies): a new connection finds the
  robot still open and its SIPs flowing, and must CLOSE and re-sync as ARIA does. A new
  connection replaces the old one (counted).
* **Motion**: ENABLE (motors off until ENABLE 1), VEL (mm/s), RVEL/ROTATE (deg/s), VEL2 (wheel
  speeds in units of the type's VEL2 divisor), SETA/SETRA (accelerations > 0, decelerations < 0),
  SETV/SETRV (top speeds), STOP (decelerating), E_STOP (at once), SETO (odometry to 0). The speeds
  ramp to their targets at the accelerations (the type's firmware defaults, :class:`Config`:
  300 mm/s², 100 deg/s² for the P3-AT); a speeding-up ramp uses the acceleration, a slowing one
  the deceleration.
* **Watchdog**: no command packet for ``watchdog`` ms (2 s) while open stops the robot at once;
  the next motion command moves it again.
* **The body**: the firmware is the world's :class:`~roverbed.fleet.world.BodyDriver` for its
  rover: at every world step it hands the body the ramped command ``(V, ΔV)``, ``ΔV = ω · w`` with
  the type's wheel base ``w = 2 / DiffConv`` (ARIA's ``rotVel = (R − L)/2 · DiffConv``), and
  integrates its odometry from the same wheel speeds over the same interval — the speeds its speed
  loop holds, as a real robot's encoders report them. Odometry therefore does not see the
  body's slip, tyre scale or speed-loop errors (the world's vehicle model), and drifts from the
  world's truth as a real robot's does; with an ideal body of that wheel base they agree exactly.
* **Stalls**: the world holds a body its driver would push into the room's wall (the floor's
  edge) or into another body (:meth:`roverbed.fleet.world.World.step`) and says so
  (:meth:`Firmware.moved`). Its wheels then cannot turn: the step's odometry is undone, the
  wheel speeds the SIP reports are 0 (the encoders stand) while the speed profile goes on, and
  each wheel that was being driven has its stall bit set (bit 0 left, bit 8 right) — until a step
  in which the body moves (backing off, turning away) or its wheels are not driven. The bumper bits stay
  0: the emulated P3-AT's CONFIG reports no bumper rings (they are an option on a P3-AT), and the
  world's bodies are circles, with no bumper segments to press.
* **Battery** (:class:`Battery`): a sealed lead-acid pack whose resting voltage falls linearly
  with the charge drawn, from ``v_full`` (13.0 V) to ``v_empty`` (12.0 V) over ``capacity_ah``
  (21.6 Ah: a P3-AT's three 7.2 Ah 12 V batteries), starting at ``charge`` (a fraction of the
  capacity). The current drawn is ``idle_a`` (1.5 A: controller and electronics, always) plus
  ``a_per_mps`` (6 A per m/s) times the wheels' mean speed ``(|v_L| + |v_R|)/2`` plus
  ``a_per_mps2`` (10 A per m/s²) times their mean acceleration — the speeds the firmware drives
  them at, so a stalled wheel still draws its share — integrated at every world step,
  so the charge drawn over any run is ``idle_a·T + a_per_mps·D + a_per_mps2·S`` with ``T`` the
  time, ``D`` the wheels' mean distance and ``S`` the sum of their speed changes. The numbers
  are chosen to be plausible, not measured on a P3-AT; the SIP reports the resting voltage (no
  sag under load) and an empty pack stays at ``v_empty`` without stopping the robot.
* **SIP**: X/Y in the type's distance units (``mm / DistConv``) as 15-bit wrapping counters,
  heading in angle units (4096ths of a turn, 0…4095), wheel speeds in velocity units, battery
  (0.1 V, in both the one-byte and the two-byte field), the stall bits, motors-enabled flag,
  rotational speed.

Untrusted bytes: each connection has a bounded :class:`~roverbed.drivers.arcos.PacketStream`
(garbage, bad checksums and lengths skipped and counted); malformed or out-of-range arguments and
unknown commands are refused and counted (:class:`ArcosCounters`), logged once per kind; pending
replies and unsent bytes are bounded (dropped and counted), so a client can neither crash the
world nor grow its memory.
"""

from __future__ import annotations

import logging
import math
import selectors
import socket
import threading
import time
from collections import deque
from dataclasses import asdict, dataclass, replace

import numpy as np

from ..drivers import arcos
from ..drivers.arcos import Config, RobotParams, SyncReply
from ..vehicles.skid_steer import integrate_arc

__all__ = ["ArcosCounters", "ArcosServer", "Battery", "Firmware"]

log = logging.getLogger(__name__)

_MAX_REPLIES = 8        # replies waiting for a cycle
_MAX_UNSENT = 4096      # bytes a slow client may leave unsent
_MAX_BUFFER = 4096      # bytes of a packet in the making
_RECV = 1024


@dataclass
class ArcosCounters:
    """What one rover's server refused or dropped, and what it saw.

    ``connections`` accepted, ``replaced`` (an older connection closed for a new one), ``packets``
    valid, ``bad_packets`` (checksum or length), ``garbage_bytes`` (not a packet), ``overflow_bytes``
    (a bounded buffer full), ``bad_args`` (a command with a missing, malformed or out-of-range
    argument), ``unknown`` (a command this firmware does not know, or one out of session),
    ``dropped_replies`` (replies beyond the bound), ``unsent_bytes`` (a client not reading),
    ``watchdog_stops``."""

    connections: int = 0
    replaced: int = 0
    packets: int = 0
    bad_packets: int = 0
    garbage_bytes: int = 0
    overflow_bytes: int = 0
    bad_args: int = 0
    unknown: int = 0
    dropped_replies: int = 0
    unsent_bytes: int = 0
    watchdog_stops: int = 0

    def as_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class Battery:
    """The emulated robot's battery (module doc): ``capacity_ah`` (Ah), ``charge`` at the start (a
    fraction of the capacity, 0…1), the resting voltage ``v_empty``…``v_full`` (V), linear in the
    charge left, and the current drawn: ``idle_a`` (A) + ``a_per_mps`` × the wheels' mean speed
    (m/s) + ``a_per_mps2`` × their mean acceleration (m/s²)."""

    capacity_ah: float = 21.6
    charge: float = 1.0
    v_full: float = 13.0
    v_empty: float = 12.0
    idle_a: float = 1.5
    a_per_mps: float = 6.0
    a_per_mps2: float = 10.0

    def __post_init__(self):
        for name in ("capacity_ah", "idle_a", "a_per_mps", "a_per_mps2", "v_empty"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"`{name}` must be a finite number >= 0, got {v!r}")
        if not self.capacity_ah > 0:
            raise ValueError(f"`capacity_ah` must be > 0, got {self.capacity_ah!r}")
        if not (isinstance(self.charge, (int, float)) and 0 <= self.charge <= 1):
            raise ValueError(f"`charge` must be a fraction in [0, 1], got {self.charge!r}")
        if not (isinstance(self.v_full, (int, float)) and self.v_empty <= self.v_full <= 25.5):
            raise ValueError(f"`v_full` must be within [v_empty, 25.5] V, got {self.v_full!r}")

    def voltage(self, drawn_as: float) -> float:
        """The resting voltage after ``drawn_as`` A·s drawn since the start (V)."""
        left = max(0.0, self.charge - drawn_as / (3600.0 * self.capacity_ah))
        return self.v_empty + (self.v_full - self.v_empty) * left

    def drawn(self, speed_mps: float, dspeed_mps: float, dt: float) -> float:
        """The charge drawn over ``dt`` s (A·s) with the wheels at mean speed ``speed_mps`` and
        their speeds changed by ``dspeed_mps`` (the mean of the two wheels' |change|)."""
        return (self.idle_a + self.a_per_mps * speed_mps) * dt + self.a_per_mps2 * dspeed_mps


def _ramp(cur: float, target: float, accel: float, decel: float, dt: float) -> float:
    """``cur`` moved toward ``target`` over ``dt`` s: at ``accel`` when speeding up, ``decel`` when slowing."""
    if cur == target:
        return cur
    speeding_up = abs(target) > abs(cur) and cur * target >= 0
    step = (accel if speeding_up else decel) * dt
    return min(cur + step, target) if target > cur else max(cur - step, target)


class Firmware:
    """The controller of one emulated Pioneer of type ``robot``, configured by ``config`` (its
    accelerations, top speeds, watchdog and cycle; default: the type's firmware defaults).

    Thread-safe: the server thread calls :meth:`receive` and :meth:`cycle`, the world's thread
    :meth:`command`. Times are epoch seconds passed in.
    """

    def __init__(self, robot: RobotParams, name: str, *, config: Config | None = None,
                 battery: Battery | None = None):
        if not isinstance(robot, RobotParams):
            raise TypeError(f"`robot` must be a RobotParams, got {type(robot).__name__}")
        if battery is not None and not isinstance(battery, Battery):
            raise TypeError(f"`battery` must be a Battery, got {type(battery).__name__}")
        self.robot = robot
        self.config = replace(config or Config(), subtype=robot.subtype, robot_name=name)
        self.name = name
        self.battery = battery or Battery()
        self.drawn_as = 0.0                 # charge drawn since the start, A·s
        self.stall = 0                      # the SIP's stall bits (0x0001 left, 0x0100 right)
        self._undo: tuple | None = None     # the odometry before the last step, and the wheels it drove
        self.width_mm = 2.0 / robot.diff_conv
        self.counters = ArcosCounters()
        self._lock = threading.Lock()
        self._replies: deque[bytes] = deque()
        self.state = "sync0"  # sync0, sync1, sync2, ready (handshake done), open
        self.motors = False
        c = self.config
        self._accel = [float(c.trans_accel), float(c.trans_decel), float(c.rot_accel), float(c.rot_decel)]
        self._vmax, self._wmax = float(c.trans_vel_max), float(c.rot_vel_max)
        self._v = self._w = 0.0             # speeds now, mm/s and deg/s
        self._v_target = self._w_target = 0.0
        self._odo = np.zeros((1, 3))        # x, y (mm), heading (rad) since OPEN / SETO
        self._last_command_t = -math.inf
        self._watchdog_tripped = False
        self._warned: set[str] = set()

    # -- the session ----------------------------------------------------------------------------
    @property
    def is_open(self) -> bool:
        return self.state == "open"

    @property
    def battery_v(self) -> float:
        """The battery's resting voltage now (V)."""
        return self.battery.voltage(self.drawn_as)

    def _refuse(self, kind: str, what: str) -> None:
        setattr(self.counters, kind, getattr(self.counters, kind) + 1)
        (log.warning if kind not in self._warned else log.debug)("ARCOS %s: refused %s", self.name, what)
        self._warned.add(kind)

    def _reply(self, data: bytes) -> None:
        if len(self._replies) >= _MAX_REPLIES:
            self.counters.dropped_replies += 1
            return
        self._replies.append(data)

    def receive(self, body: bytes, now: float) -> None:
        """Act on one valid packet's body (a client command) arriving at ``now``."""
        cmd = arcos.decode_command(body)
        with self._lock:
            if cmd is None:
                self._refuse("bad_args", f"a command {body[:1].hex()} with a malformed argument")
                return
            if self.state in ("sync0", "sync1", "sync2"):
                self._sync(cmd.command)
                return
            self._last_command_t = now
            self._client_command(cmd.command, cmd.arg)

    def _sync(self, n: int) -> None:
        expected = int(self.state[-1])
        if n == arcos.SYNC0 or n == expected:
            if n == arcos.SYNC2:
                self._reply(SyncReply(self.name, "Pioneer", self.robot.subtype).encode())
                self.state = "ready"
            else:
                self._reply(arcos.server_packet(n))
                self.state = f"sync{n + 1}"
        else:
            self._refuse("unknown", f"command {n} before the handshake")

    def _int_arg(self, n: int, arg, lo: float, hi: float) -> int | None:
        if not isinstance(arg, int) or not lo <= arg <= hi:
            self._refuse("bad_args", f"command {n} with argument {arg!r} (expected an integer in [{lo:g}, {hi:g}])")
            return None
        return arg

    def _client_command(self, n: int, arg) -> None:
        a = arcos
        if n == a.PULSE:
            return
        if n == a.OPEN:
            if self.state != "open":
                self.state = "open"
                self._odo, self._undo = np.zeros((1, 3)), None
            return
        if n == a.CLOSE:
            self._halt()
            self.motors = False
            self.state = "sync0"
            self._replies.clear()
            return
        if n == a.CONFIG:
            self._reply(self._config().encode())
            return
        if n in (a.HOSTBAUD, a.SONAR, a.ENCODER, a.POLLING, a.SAY):
            return  # accepted: nothing to emulate over TCP (no baud, sonars or tones)
        if self.state != "open":
            self._refuse("unknown", f"command {n} before OPEN")
            return
        self._motion_command(n, arg)

    def _motion_command(self, n: int, arg) -> None:
        a = arcos
        if n in (a.STOP, a.E_STOP, a.SETO):
            if n == a.E_STOP:
                self._halt()
            elif n == a.STOP:
                self._v_target = self._w_target = 0.0
            else:
                self._odo, self._undo = np.zeros((1, 3)), None
            return
        if n == a.ENABLE:
            if self._int_arg(n, arg, 0, 1) is not None:
                self.motors = arg == 1
                if not self.motors:
                    self._halt()
            return
        if n in (a.SETA, a.SETRA):
            top = self.config.trans_accel_top if n == a.SETA else self.config.rot_accel_top
            v = self._int_arg(n, arg, -top, top)
            if v is not None and v != 0:
                self._accel[(0 if n == a.SETA else 2) + (v < 0)] = float(abs(v))
            return
        if n in (a.SETV, a.SETRV):
            top = self.config.trans_vel_top if n == a.SETV else self.config.rot_vel_top
            v = self._int_arg(n, arg, 0, top)
            if v is not None:
                if n == a.SETV:
                    self._vmax = float(v)
                else:
                    self._wmax = float(v)
            return
        if n == a.VEL:
            v = self._int_arg(n, arg, -32768, 32767)
            if v is not None:
                self._v_target = float(np.clip(v, -self._vmax, self._vmax))
                self._watchdog_tripped = False
            return
        if n in (a.RVEL, a.ROTATE):
            w = self._int_arg(n, arg, -32768, 32767)
            if w is not None:
                self._w_target = float(np.clip(w, -self._wmax, self._wmax))
                self._watchdog_tripped = False
            return
        if n == a.VEL2:
            v2 = self._int_arg(n, arg, -32768, 32767)
            if v2 is not None:
                left, right = arcos.vel2_split(v2, self.robot.vel2_divisor)
                self._v_target = float(np.clip(0.5 * (left + right), -self._vmax, self._vmax))
                w = math.degrees((right - left) / self.width_mm)
                self._w_target = float(np.clip(w, -self._wmax, self._wmax))
                self._watchdog_tripped = False
            return
        self._refuse("unknown", f"command {n}")

    def _halt(self) -> None:
        self._v = self._w = self._v_target = self._w_target = 0.0

    def _config(self) -> Config:
        acc = self._accel
        return replace(self.config, trans_accel=int(acc[0]), trans_decel=int(acc[1]), rot_accel=int(acc[2]),
                       rot_decel=int(acc[3]), trans_vel_max=int(self._vmax), rot_vel_max=int(self._wmax))

    # -- the server cycle -----------------------------------------------------------------------
    def cycle(self, now: float) -> bytes | None:
        """The one packet of the server cycle at ``now``: a pending reply, else a SIP when open."""
        with self._lock:
            self._check_watchdog(now)
            if self._replies:
                return self._replies.popleft()
            return self._sip().encode() if self.state == "open" else None

    def _check_watchdog(self, now: float) -> None:
        if (self.state == "open" and not self._watchdog_tripped and (self._v or self._w or self._v_target
                or self._w_target) and now - self._last_command_t > self.config.watchdog / 1000.0):
            self._halt()
            self._watchdog_tripped = True
            self.counters.watchdog_stops += 1
            log.warning("ARCOS %s: no command for %g s: robot stopped", self.name, self.config.watchdog / 1000.0)

    def _sip(self) -> arcos.SIP:
        r = self.robot
        x, y, th = self._odo[0]
        v, w = (0.0, 0.0) if self.stall else (self._v, self._w)   # stalled wheels do not turn
        half = 0.5 * math.radians(w) * self.width_mm
        left, right = v - half, v + half
        th_units = int(round(th / r.angle_conv)) % round(2 * math.pi / r.angle_conv)
        tenths = int(round(self.battery_v * 10))
        return arcos.SIP(
            x=int(round(x / r.dist_conv)), y=int(round(y / r.dist_conv)), th=th_units,
            left_vel=int(round(left / r.vel_conv)), right_vel=int(round(right / r.vel_conv)),
            battery=tenths, stall=self.stall, control=th_units, flags=int(self.motors),
            moving=bool(v or w), analog_select=0, analog=0, digin=0, digout=0,
            battery_x10=tenths, charge_state=0, rot_vel=int(round(w * 10)), fault_flags=0)

    # -- the body -------------------------------------------------------------------------------
    def command(self, now: float, dt: float) -> tuple[float, float]:
        """The body's command ``(V, ΔV)`` (m/s) over the ``dt`` s ending at ``now``: the mean of the
        ramped speeds over the interval (exact for a ramp or a constant speed); the odometry
        integrates the same speeds over the same interval, and the battery gives the current they
        draw. :meth:`moved` then says whether the body could move."""
        with self._lock:
            self._check_watchdog(now)
            if self.state != "open" or not self.motors:
                self._halt()
            acc = self._accel
            v0, w0 = self._v, self._w
            self._v = _ramp(v0, self._v_target, acc[0], acc[1], dt)
            self._w = _ramp(w0, self._w_target, acc[2], acc[3], dt)
            v_mm, w_rad = 0.5 * (v0 + self._v), math.radians(0.5 * (w0 + self._w))
            half = 0.5 * w_rad * self.width_mm              # each wheel's share of the turn, mm/s
            self._undo = (self._odo, abs(v_mm - half) > 1e-6, abs(v_mm + half) > 1e-6)
            if dt > 0 and (v_mm or w_rad):
                self._odo = integrate_arc(self._odo, v_mm, w_rad, dt)
            if dt > 0:
                h0, h1 = 0.5 * math.radians(w0) * self.width_mm, 0.5 * math.radians(self._w) * self.width_mm
                change = 0.5 * (abs((self._v - h1) - (v0 - h0)) + abs((self._v + h1) - (v0 + h0)))
                self.drawn_as += self.battery.drawn(0.5 * (abs(v_mm - half) + abs(v_mm + half)) / 1000.0,
                                                    change / 1000.0, dt)
            return v_mm / 1000.0, w_rad * self.width_mm / 1000.0

    def moved(self, blocked: bool) -> None:
        """The world's word on the step :meth:`command` just gave: ``blocked``, the body was held
        where it was (a wall, another body). Its wheels did not turn: that step's odometry is
        undone and each wheel that was driven stalls (module doc)."""
        with self._lock:
            if self._undo is None:
                return
            odo, left, right = self._undo
            self._undo = None
            if blocked and (left or right):
                self._odo = odo
                self.stall = (0x0001 if left else 0) | (0x0100 if right else 0)
            else:
                self.stall = 0


class _Port:
    """One rover's listening socket, its client connection and the connection's buffers."""

    def __init__(self, firmware: Firmware, sock: socket.socket):
        self.firmware, self.listener = firmware, sock
        self.client: socket.socket | None = None
        self.stream = arcos.PacketStream(_MAX_BUFFER)
        self.unsent = bytearray()

    def account(self) -> None:
        """Fold the connection's parser counters into the firmware's."""
        c, s = self.firmware.counters, self.stream
        c.packets += s.packets
        c.bad_packets += s.refused
        c.garbage_bytes += s.garbage_bytes
        c.overflow_bytes += s.overflow
        s.packets = s.bad_checksum = s.bad_length = s.garbage_bytes = s.overflow = 0


class ArcosServer:
    """ARCOS servers for ``firmwares`` on TCP ``host``: the k-th (from 0) on ``port0 + k``; one
    thread serves them all (:meth:`start`, :meth:`close`; a context manager).

    The cycle's schedule is the monotonic clock's; the firmwares are told epoch time (``clock``),
    the world's."""

    def __init__(self, firmwares, host: str = "127.0.0.1", port0: int = 8101, *, clock=time.time):
        self.firmwares = list(firmwares)
        if not self.firmwares:
            raise ValueError("`firmwares` must name at least one robot")
        if not (isinstance(port0, int) and 1 <= port0 and port0 + len(self.firmwares) - 1 <= 65535):
            raise ValueError(f"`port0` must leave room for {len(self.firmwares)} ports below 65536, got {port0!r}")
        self.host, self.port0, self.clock = host, port0, clock
        self.cycle_s = self.firmwares[0].config.sip_cycle / 1000.0
        self._sel = selectors.DefaultSelector()
        self._ports: list[_Port] = []
        try:
            for k, fw in enumerate(self.firmwares):
                s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
                s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                self._ports.append(_Port(fw, s))
                s.bind((host, port0 + k))
                s.listen(2)
                s.setblocking(False)
                self._sel.register(s, selectors.EVENT_READ, ("listen", self._ports[-1]))
        except OSError as e:
            self._close_sockets()
            raise OSError(f"ARCOS server: cannot listen on {host}:{port0 + len(self._ports) - 1} ({e.strerror})") \
                from None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def __enter__(self) -> ArcosServer:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    def start(self) -> ArcosServer:
        self._thread = threading.Thread(target=self._run, name="arcos-server", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self._close_sockets()

    def _close_sockets(self) -> None:
        for p in self._ports:
            self._drop(p)
            p.listener.close()
        self._sel.close()

    @property
    def counters(self) -> list[ArcosCounters]:
        """Each rover's counters (parser counts folded in at every cycle)."""
        return [p.firmware.counters for p in self._ports]

    def _run(self) -> None:
        next_t = time.monotonic()
        while not self._stop.is_set():
            timeout = next_t - time.monotonic()
            if timeout <= 0:
                now = self.clock()
                for p in self._ports:
                    self._serve_cycle(p, now)
                next_t += self.cycle_s
                if next_t < time.monotonic():  # late: the next cycle one period from now, no burst
                    next_t = time.monotonic() + self.cycle_s
                continue
            for k, _ in self._sel.select(timeout):
                kind, port = k.data
                if kind == "listen":
                    self._accept(port)
                else:
                    self._read(port)

    def _accept(self, p: _Port) -> None:
        try:
            conn, peer = p.listener.accept()
        except OSError:
            return
        if p.client is not None:
            p.firmware.counters.replaced += 1
            log.info("ARCOS %s: a new connection from %s replaces the old one", p.firmware.name, peer)
            self._drop(p)
        conn.setblocking(False)
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        p.client = conn
        p.firmware.counters.connections += 1
        self._sel.register(conn, selectors.EVENT_READ, ("client", p))

    def _drop(self, p: _Port) -> None:
        if p.client is not None:
            try:
                self._sel.unregister(p.client)
            except (KeyError, ValueError):
                pass
            p.client.close()
            p.client = None
        p.account()
        p.stream.clear()
        p.unsent.clear()

    def _read(self, p: _Port) -> None:
        try:
            data = p.client.recv(_RECV)
        except BlockingIOError:
            return
        except OSError:
            data = b""
        if not data:
            self._drop(p)  # the robot stays in its session, as a serial robot whose host died
            return
        now = self.clock()
        for body in p.stream.feed(data):
            p.firmware.receive(body, now)

    def _serve_cycle(self, p: _Port, now: float) -> None:
        out = p.firmware.cycle(now)
        p.account()
        if p.client is None:
            return
        if out is not None:
            if len(p.unsent) + len(out) > _MAX_UNSENT:
                p.firmware.counters.unsent_bytes += len(out)
            else:
                p.unsent += out
        if not p.unsent:
            return
        try:
            n = p.client.send(p.unsent)
        except BlockingIOError:
            return
        except OSError:
            self._drop(p)
            return
        del p.unsent[:n]
