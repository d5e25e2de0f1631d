"""A fake ARCOS controller on 127.0.0.1 TCP, with the real firmware's awkward habits.

Written from the protocol's definition (Pioneer 3 Operations Manual), not from roverbed's codec:
its own framing, checksum and SIP layout, so a symmetric mistake in the codec shows. Like the
firmware it works in 100 ms cycles: at most one handshake reply per cycle, a SIP per cycle once
open, the session kept across client connections (a serial line does not notice that its client
died), and in a session command 0 is PULSE and command 2 is CLOSE. Options: ``reply_delay_s`` (slow
replies), ``duplicate`` (each echo sent twice), ``sips`` False (a dead session: OPEN answered by
nothing), ``sip_stop_after_s`` (SIPs stop), ``in_session`` (left open by an earlier client),
``dist_conv`` (mm per position unit; 0.465 on a p3at) and a start pose.
"""

from __future__ import annotations

import math
import select
import socket
import struct
import threading
import time

import pytest

ANGLE_UNIT = 2 * math.pi / 4096


def _chk(body: bytes) -> int:
    even = len(body) - len(body) % 2
    total = sum(int.from_bytes(body[i:i + 2], "big") for i in range(0, even, 2)) & 0xFFFF
    return total ^ body[-1] if len(body) % 2 else total


def _frame(body: bytes) -> bytes:
    c = _chk(body)
    return b"\xfa\xfb" + bytes([len(body) + 2]) + body + bytes([c >> 8, c & 0xFF])


class FakeArcos:
    def __init__(self, *, subtype="p3at", dist_conv=0.465, reply_delay_s=0.0, duplicate=False, sips=True,
                 sip_stop_after_s=None, in_session=False, pose=(0.0, 0.0, 0.0), battery_dv=131, stall=0,
                 drop_on_close=False):
        self.subtype, self.dist_conv = subtype, dist_conv
        self.reply_delay_s, self.duplicate, self.sips = reply_delay_s, duplicate, sips
        self.sip_stop_after_s, self.battery_dv, self.stall = sip_stop_after_s, battery_dv, stall
        self.drop_on_close = drop_on_close  # CLOSE also hangs up the TCP line (as AMRISim does)
        self.connections = 0
        self.x_mm, self.y_mm, self.th = pose[0] * 1000.0, pose[1] * 1000.0, pose[2]
        self.left = self.right = 0.0  # wheel speeds, mm/s
        self.state = "open" if in_session else "idle"
        self.t_open = time.monotonic()
        self.enabled = in_session
        self.log: list[tuple[float, int, object]] = []  # (time, command, argument)
        self.sent_pose = None
        self._replies: list[tuple[float, bytes]] = []
        self._last_cmd = time.monotonic()
        self._srv = socket.create_server(("127.0.0.1", 0))
        self.port = self._srv.getsockname()[1]
        self._client = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def close(self):
        self._stop.set()
        self._thread.join(2)
        self._srv.close()
        if self._client:
            self._client.close()

    def commands(self):
        return [(c, a) for _, c, a in self.log]

    # -- the wire
    def _packets(self, buf: bytearray):
        out = []
        while True:
            i = buf.find(b"\xfa\xfb")
            if i < 0 or len(buf) < i + 3 or len(buf) < i + 3 + buf[i + 2]:
                return out
            n = buf[i + 2]
            body, c = bytes(buf[i + 3:i + 1 + n]), buf[i + 1 + n] << 8 | buf[i + 2 + n]
            ok = bool(body) and _chk(body) == c
            del buf[:i + 3 + n if ok else i + 2]
            if not ok:
                continue
            arg = None
            if len(body) == 4 and body[1] in (0x3B, 0x1B):
                arg = (1 if body[1] == 0x3B else -1) * (body[2] | body[3] << 8)
            out.append((body[0], arg))

    def _send(self, data: bytes):
        if self._client is not None:
            try:
                self._client.sendall(data)
            except OSError:
                self._client = None

    def _sip(self) -> bytes:
        xr = round(self.x_mm / self.dist_conv) & 0xFFFF  # 16 bits sent; the client keeps 15
        yr = round(self.y_mm / self.dist_conv) & 0xFFFF
        th = round(math.remainder(self.th, 2 * math.pi) / ANGLE_UNIT)
        flags = 1 if self.enabled else 0
        moving = 0x33 if (self.left or self.right) else 0x32
        body = struct.pack("<BHHhhhBHhHBB", moving, xr, yr, th, round(self.left), round(self.right),
                           self.battery_dv, self.stall, 0, flags, 0, 0)
        self.sent_pose = (self.x_mm / 1000.0, self.y_mm / 1000.0, math.remainder(self.th, 2 * math.pi))
        return _frame(body)

    # -- the firmware
    def _handle(self, cmd, arg, now, replied):
        self.log.append((now, cmd, arg))
        self._last_cmd = now
        if self.state != "open":
            want = {"idle": 0, "sync1": 1, "sync2": 2}.get(self.state)
            if cmd == 0:
                self.state, reply = "sync1", _frame(b"\x00")
            elif cmd == want:
                self.state = {1: "sync2", 2: "synced"}[cmd]
                reply = _frame(b"\x01") if cmd == 1 else _frame(b"\x02fake\x00Pioneer\x00" + self.subtype.encode()
                                                                 + b"\x00")
            elif cmd == 1 and self.state == "synced":  # OPEN
                self.state, self.t_open, reply = "open", now, None
            else:
                if cmd in (1, 2):
                    self.state = "idle"
                reply = None
            if reply is not None and not replied:
                self._replies.append((now + self.reply_delay_s, reply))
                if self.duplicate:
                    self._replies.append((now + self.reply_delay_s + 0.1, reply))
                return True
            return replied
        if cmd == 2:  # CLOSE
            self.state, self.enabled, self.left, self.right = "idle", False, 0.0, 0.0
            if self.drop_on_close and self._client:
                self._client.close()
                self._client = None
        elif cmd == 4:
            self.enabled = arg == 1
        elif cmd == 11:
            self._v, self._w = float(arg), getattr(self, "_w", 0.0)
            self._wheels()
        elif cmd == 21:
            self._v, self._w = getattr(self, "_v", 0.0), math.radians(arg)
            self._wheels()
        elif cmd == 32:
            u = arg & 0xFFFF
            self.left, self.right = [(b - 256 if b & 0x80 else b) * 20.0 for b in (u >> 8, u & 0xFF)]
        elif cmd in (29, 55):
            self._v = self._w = self.left = self.right = 0.0
        return replied

    def _wheels(self):
        half = 1000.0 / 0.0034  # mm: the firmware turns w into ±w·(2/DiffConv)/2 per wheel
        self.left, self.right = self._v - self._w * half / 2, self._v + self._w * half / 2

    def _run(self):
        buf = bytearray()
        next_cycle = time.monotonic()
        while not self._stop.is_set():
            r, _, _ = select.select([self._srv] + ([self._client] if self._client else []), [], [], 0.01)
            if self._srv in r:
                if self._client:
                    self._client.close()
                self._client, _ = self._srv.accept()
                self.connections += 1
                buf.clear()
            elif self._client in r:
                try:
                    data = self._client.recv(4096)
                except OSError:
                    data = b""
                if not data:
                    self._client.close()
                    self._client = None
                buf += data
            now = time.monotonic()
            if now < next_cycle:
                continue
            dt, next_cycle = 0.1, next_cycle + 0.1
            replied = False
            for cmd, arg in self._packets(buf):
                replied = self._handle(cmd, arg, now, replied)
            due = [p for t, p in self._replies if t <= now]
            self._replies = [(t, p) for t, p in self._replies if t > now]
            for p in due[:1]:
                self._send(p)
            self._replies = [(now, p) for p in due[1:]] + self._replies  # one reply per cycle
            if self.state == "open" and now - self._last_cmd > 2.0:
                self.left = self.right = 0.0  # the firmware's watchdog
            v, w = (self.left + self.right) / 2, (self.right - self.left) * 0.0034 / 2
            self.x_mm += v * dt * math.cos(self.th)
            self.y_mm += v * dt * math.sin(self.th)
            self.th += w * dt
            stopped = self.sip_stop_after_s is not None and now - self.t_open > self.sip_stop_after_s
            if self.state == "open" and self.sips and not stopped:
                self._send(self._sip())


@pytest.fixture
def arcos_server():
    made = []

    def make(**kw):
        made.append(FakeArcos(**kw))
        return made[-1]

    yield make
    for f in made:
        f.close()
