"""The live page's server: snapshots of a running base (or frames of a recorded log) to one HTML page.

Two sources feed the same page (``static/index.html``, inline JS drawing on a canvas, no build
step, nothing from the network): :class:`LiveSource`, a :class:`roverbed.fleet.base.BaseStation`
as it runs, and :class:`ReplaySource`, a run log read back with :func:`roverbed.runlog.read_log`.

:class:`ViewServer` serves them with starlette on uvicorn, in a thread of the program:

``GET /``                      the page (no secret in it: it reads its token from its own URL)
``GET /room?token=``           the room: floor, transmitters, coverage (how many transmitters see
                               each floor cell at the receivers' height)
``WS  /ws?token=``             live: the room and the plans once, then one snapshot per period
                               (:data:`PERIOD_S`), and the plans again when a rover's plan changes
``GET /replay?token=``         replay: the log's time span and its plans
``GET /frame?t=&token=``       replay: the frame at time ``t`` (the newest record at or before it)
``POST /command``              live: ``{"action": "start"|"stop"|"estop"|"release", "rover": id|null}``
                               with the header ``X-Roverbed-Token``; sent by the base's own
                               :meth:`~roverbed.fleet.base.BaseStation.command`, so signed as
                               any of its orders

Every request but the page's must carry the token made at start (random, 128 bits; the URL the
program prints holds it), and one that names an Origin must name the page's own (a browser names it
on every WebSocket and POST: another site's page cannot drive the fleet). Requests refused are
counted by reason (:attr:`ViewServer.refused`).

A snapshot (and a replay frame) is columnar — one array per field, the rovers in the mission's
order: ``t`` (s since the run's start), ``id``, ``x``, ``y`` (m), ``heading`` (rad), ``speed``
(m/s), ``mode`` (the rover's mode), ``shown`` (what the page colours: :data:`SHOWN`), ``reason``,
``fix_age`` (s), ``health``, ``cross_track`` (m), ``battery_v`` (V, null: not reported),
``target`` (the waypoint driven to), ``n_waypoints``, ``revision`` (plan revision), and live
``truth_x``/``truth_y`` (a simulated world's true positions, or null) and ``refused``.
"""

from __future__ import annotations

import asyncio
import json
import math
import secrets
import threading
import time
from collections import Counter
from importlib import resources
from pathlib import Path

import numpy as np

from .._validate import InputError

__all__ = ["ViewServer", "LiveSource", "ReplaySource", "room_json", "shown_modes", "check_view_address", "SHOWN",
           "PERIOD_S",
           "STALE_S", "ACTIONS"]

PERIOD_S = 0.1
"""How often the live page gets a snapshot, s (10 Hz)."""
STALE_S = 1.0
"""A rover whose newest state is older than this at the base is shown "link lost", s."""
SHOWN = ("driving", "holding", "stopped", "fix lost", "link lost", "estopped", "unknown")
"""What the page colours a rover by."""
ACTIONS = ("start", "stop", "estop", "release")
_COVERAGE_CELLS = 48  # per side of the floor's coverage grid


def _mm(a) -> list:
    """Values rounded to 1e-3 of their unit (mm, ms, mrad) for the page; NaN as null."""
    a = np.round(np.asarray(a, dtype=float), 3)
    return [None if not math.isfinite(v) else v for v in a.tolist()]


def shown_modes(mode, reason, age_s, stale_s: float = STALE_S) -> list[str]:
    """What the page shows of each rover (:data:`SHOWN`): "driving" (running), "holding" (idle,
    armed, finished), "stopped", "fix lost" and "link lost" (stopped for that reason, or — link
    lost — not heard for more than ``stale_s``), "estopped", "unknown" (never heard)."""
    out = []
    for m, r, a in zip(mode, reason, age_s):
        if m in (None, "unknown"):
            out.append("unknown")
        elif m == "estopped":
            out.append("estopped")
        elif a is not None and math.isfinite(a) and a > stale_s:
            out.append("link lost")
        elif m == "running":
            out.append("driving")
        elif m in ("idle", "armed", "finished"):
            out.append("holding")
        elif r in ("fix lost", "link lost"):
            out.append(r)
        else:
            out.append("stopped")
    return out


def room_json(room, *, height_m: float, extent=None) -> dict:
    """The room as the page draws it: ``floor`` [[x0, x1], [y0, y1]] (the room's, or ``extent``
    when it declares none), ``transmitters`` (id, x, y, z) and ``coverage``: a grid over the floor
    of how many transmitters see a receiver at ``height_m`` (both fans sweep it)."""
    from ..igps.geometry import sweep_angles

    floor = room.floor if room.floor is not None else extent
    if floor is None:
        p = room.positions
        floor = ((float(p[:, 0].min()) - 1, float(p[:, 0].max()) + 1), (float(p[:, 1].min()) - 1,
                                                                          float(p[:, 1].max()) + 1))
    (x0, x1), (y0, y1) = floor
    n = _COVERAGE_CELLS
    xs = x0 + (np.arange(n) + 0.5) * (x1 - x0) / n
    ys = y0 + (np.arange(n) + 0.5) * (y1 - y0) / n
    gx, gy = np.meshgrid(xs, ys)  # rows: y
    pts = np.stack([gx, gy, np.full_like(gx, height_m)], axis=-1)
    seen = np.isfinite(sweep_angles(room, pts)).all(axis=-1).sum(axis=-1)
    return {"name": room.name, "floor": [[float(x0), float(x1)], [float(y0), float(y1)]],
            "transmitters": [{"id": int(t.id), "x": float(t.position[0]), "y": float(t.position[1]),
                              "z": float(t.position[2])} for t in room.transmitters],
            "coverage": {"nx": n, "ny": n, "count": seen.astype(int).ravel().tolist()}}


def _plans_json(ids, waypoints, revision, start) -> dict:
    """The plans as the page draws them: each rover's ``waypoints`` from where it was when it got
    the plan (``start`` (R, 2) m)."""
    return {"type": "plans", "id": [int(r) for r in ids], "revision": [int(v) for v in revision],
            "waypoints": [np.round(np.asarray(w, dtype=float), 3).tolist() for w in waypoints],
            "start": [_mm(p) for p in np.asarray(start, dtype=float).reshape(-1, 2)]}


class LiveSource:
    """A running :class:`~roverbed.fleet.base.BaseStation` as the page sees it."""

    live = True

    def __init__(self, base, *, stale_s: float = STALE_S):
        self.base, self.stale_s = base, stale_s
        sc = base.scenario
        self._room = room_json(sc.room, height_m=sc.sensor.height_m)

    def room(self) -> dict:
        return self._room

    def plans(self) -> dict:
        base = self.base
        v = base.view()
        start = base.scenario.start_poses()[:, :2].copy()
        for i, cur in enumerate(base._current):  # a plan update: from where the rover was then
            if cur is not None:
                start[i] = cur.start[:2]
        return _plans_json(v.rovers, v.waypoints, v.plan_revision, start)

    def plan_version(self) -> tuple:
        return tuple(self.base._revision) + tuple(self.base._manual)

    def snapshot(self, refused: int = 0) -> dict:
        """The fleet now (module doc)."""
        base = self.base
        now = base.clock()
        v = base.view(now)
        states = list(base.last_state)
        truth = getattr(base, "last_truth", None)

        def col(f, default=math.nan):
            return [default if s is None else f(s) for s in states]
        age = [math.nan if s is None else now - s.t for s in states]
        reason = col(lambda s: s.reason, None)
        out = {"type": "snapshot", "t": round(float(v.t), 3), "id": v.rovers.tolist(),
               "x": _mm(v.position[:, 0]), "y": _mm(v.position[:, 1]), "heading": _mm(v.heading),
               "speed": _mm(np.hypot(v.velocity[:, 0], v.velocity[:, 1])), "mode": list(v.mode),
               "shown": shown_modes(v.mode, reason, age, self.stale_s), "reason": reason,
               "fix_age": _mm(col(lambda s: math.nan if s.fix_age is None else s.fix_age)),
               "health": col(lambda s: s.health, None), "cross_track": _mm(col(lambda s: s.cross_track)),
               "battery_v": _mm(col(lambda s: math.nan if s.battery_v is None else s.battery_v)),
               "target": v.target.tolist(), "n_waypoints": v.n_waypoints.tolist(),
               "revision": v.plan_revision.tolist(), "truth_x": None, "truth_y": None, "refused": refused}
        if truth is not None:
            tx, ty = np.full(len(v.rovers), np.nan), np.full(len(v.rovers), np.nan)
            for j, rid in enumerate(truth.rovers):
                i = base._index.get(int(rid))
                if i is not None:
                    tx[i], ty[i] = truth.pose[j, 0], truth.pose[j, 1]
            out["truth_x"], out["truth_y"] = _mm(tx), _mm(ty)
        return out

    def rover_ids(self) -> set[int]:
        return {int(r) for r in self.base.ids}

    def command(self, action: str, rover: int | None) -> None:
        self.base.command(action, rover)


def _ffill(a: np.ndarray) -> np.ndarray:
    """Each rover's newest finite value at or before each row (K, R): a rover missing from a
    message keeps its last value; NaN before its first."""
    a = np.asarray(a, dtype=float)
    ok = np.isfinite(a)
    idx = np.where(ok, np.arange(a.shape[0])[:, None], 0)
    np.maximum.accumulate(idx, axis=0, out=idx)
    out = a[idx, np.arange(a.shape[1])[None, :]]
    out[~np.maximum.accumulate(ok, axis=0)] = np.nan
    return out


class ReplaySource:
    """A recorded run (a :class:`~roverbed.runlog.RunLog`) as the page sees it: frames by time.

    Positions and headings from ``/rover/estimate`` (or ``/rover/truth`` when there is no
    estimate); modes, reasons, fix ages, health and battery from ``/fleet/state`` (a live run's);
    cross-track error and target from ``/rover/command``; a rover missing from a record keeps its
    last value. A simulated run has no modes: its rovers are "running" until their command says
    done, then "finished"."""

    live = False

    def __init__(self, run):
        from ..runlog.schema import COMMAND, ESTIMATE, FLEET_STATE, PLAN, TRUTH

        self.run = run
        src = ESTIMATE.name if ESTIMATE.name in run.messages else TRUTH.name
        if src not in run.messages:
            raise InputError(f"{run.path}: no /rover/estimate or /rover/truth to replay")
        est = run.table(src, ["rover", "x", "y", "heading"])
        self.ids = est["rover"][0]
        self.times = est["t"]
        self.x, self.y, self.heading = _ffill(est["x"]), _ffill(est["y"]), _ffill(est["heading"])
        self._cmd = None
        if COMMAND.name in run.messages:
            c = run.table(COMMAND.name, ["cross_track", "target", "done"])
            self._cmd = (c["t"], _ffill(c["cross_track"]), _ffill(c["target"]), _ffill(c["done"]))
        self._state = None
        if FLEET_STATE.name in run.messages:
            msgs = run.messages[FLEET_STATE.name]
            self._state = (np.array([m["t"] for m in msgs]), msgs)
        plan = run.messages.get(PLAN.name, [{}])[0]
        r = len(self.ids)
        count = plan.get("count", [len(w) for w in plan.get("waypoints", [])])
        self._plans = _plans_json(self.ids, [w[:c] for w, c in zip(plan.get("waypoints", [[]] * r), count)],
                                  np.zeros(r), np.stack([_nan(plan.get("start_x", [None] * r)),
                                                         _nan(plan.get("start_y", [None] * r))], axis=1))
        self._room = self._room_of(run)

    def _room_of(self, run) -> dict | None:
        """The room of the scenario the log's ``/run`` holds (None: it cannot be read back)."""
        import tomllib

        from ..sim.scenario import scenario_from_dict

        head = run.messages.get("/run", [{}])[0]
        try:
            sc = scenario_from_dict(tomllib.loads(head.get("scenario") or ""), "the log's scenario",
                                    Path(run.path).parent)
        except (InputError, ValueError, TypeError, AttributeError, OSError):
            return None
        ext = ((float(np.nanmin(self.x)) - 1, float(np.nanmax(self.x)) + 1),
               (float(np.nanmin(self.y)) - 1, float(np.nanmax(self.y)) + 1))
        return room_json(sc.room, height_m=sc.sensor.height_m, extent=ext)

    def room(self) -> dict | None:
        return self._room

    def plans(self) -> dict:
        return self._plans

    def span(self) -> dict:
        return {"t0": float(self.times[0]), "t1": float(self.times[-1]), "count": int(self.times.size),
                "plans": self._plans}

    def frame(self, t: float) -> dict:
        """The frame at ``t``: the newest record at or before it (the first one before the first)."""
        k = max(int(np.searchsorted(self.times, t, side="right")) - 1, 0)
        r = len(self.ids)
        out = {"type": "snapshot", "t": float(self.times[k]), "id": self.ids.tolist(), "x": _mm(self.x[k]),
               "y": _mm(self.y[k]), "heading": _mm(self.heading[k]), "speed": _mm(self._speed(k)),
               "mode": ["unknown"] * r, "reason": [None] * r, "fix_age": [None] * r, "health": [None] * r,
               "cross_track": [None] * r, "battery_v": [None] * r, "target": [0] * r,
               "n_waypoints": [len(w) for w in self._plans["waypoints"]], "revision": [0] * r,
               "truth_x": None, "truth_y": None, "refused": 0}
        if self._cmd is not None:
            tc, ct, tg, done = self._cmd
            j = int(np.searchsorted(tc, self.times[k], side="right")) - 1
            if j >= 0:
                out["cross_track"] = _mm(ct[j])
                out["target"] = [0 if not math.isfinite(v) else int(v) for v in tg[j]]
                out["mode"] = ["finished" if d == 1.0 else "running" for d in done[j]]
        if self._state is not None:
            ts, msgs = self._state
            j = int(np.searchsorted(ts, self.times[k], side="right")) - 1
            if j >= 0:
                m = msgs[j]
                out["mode"] = [md or "unknown" for md in m["mode"]]
                out["reason"], out["health"] = m["reason"], m["health"]
                out["fix_age"], out["battery_v"] = _mm(_nan(m["fix_age"])), _mm(_nan(m["battery_v"]))
        out["shown"] = shown_modes(out["mode"], out["reason"], [math.nan] * r)
        return out

    def _speed(self, k: int) -> np.ndarray:
        if k == 0:
            return np.zeros(len(self.ids))
        dt = self.times[k] - self.times[k - 1]
        return np.hypot(self.x[k] - self.x[k - 1], self.y[k] - self.y[k - 1]) / dt if dt > 0 else \
            np.zeros(len(self.ids))


def _nan(values) -> list:
    return [math.nan if v is None else v for v in values]


def check_view_address(host: str, port, flag: str = "--view") -> None:
    """InputError (one line naming ``flag``) unless ``port`` is a TCP port that ``host`` can serve on now."""
    import socket

    if isinstance(port, bool) or not isinstance(port, int) or not 0 < port <= 65535:
        raise InputError(f"{flag} {port!r}: expected a TCP port in [1, 65535]")
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
        with socket.socket(infos[0][0], socket.SOCK_STREAM) as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.bind(infos[0][4])
    except OSError as e:
        raise InputError(f"{flag} {port}: cannot serve on {host}:{port} ({e.strerror or e})") from None


def _page() -> str:
    return resources.files("roverbed.view").joinpath("static/index.html").read_text(encoding="utf-8")


class ViewServer:
    """The page's server for ``source`` (:class:`LiveSource` or :class:`ReplaySource`) on
    ``host:port`` (module doc); ``token``: the requests' secret (default: a random one).
    :meth:`start` runs it in a thread; :attr:`url` is the page's address with the token."""

    def __init__(self, source, *, port: int, host: str = "127.0.0.1", token: str | None = None,
                 period_s: float = PERIOD_S):
        if isinstance(port, bool) or not isinstance(port, int) or not 0 < port <= 65535:
            raise InputError(f"port {port!r}: expected a TCP port in [1, 65535]")
        self.source, self.host, self.port, self.period_s = source, host, port, period_s
        self.token = token or secrets.token_urlsafe(16)
        self.refused: Counter = Counter()
        self.commands: Counter = Counter()
        self._lock = threading.Lock()
        self._latest: str | None = None
        self._fresh = None  # an asyncio.Event set when a new snapshot is made
        self._server = None
        self._thread: threading.Thread | None = None
        self.snapshot_s = 0.0  # the longest snapshot took, s
        self.app = self._make_app()

    @property
    def url(self) -> str:
        shown_host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{shown_host}:{self.port}/?token={self.token}"

    @property
    def origins(self) -> set[str]:
        hosts = {self.host, "127.0.0.1", "localhost"} if self.host in ("127.0.0.1", "localhost") else {self.host}
        return {f"http://{h}:{self.port}" for h in hosts}

    def _refuse(self, reason: str) -> None:
        with self._lock:
            self.refused[reason] += 1

    def _check(self, token: str | None, origin: str | None, host: str | None = None) -> str | None:
        """Why a request with ``token`` and ``origin`` (to ``host``, its Host header) is refused, or
        None. An Origin is the page's own when it is one of :attr:`origins` or the address the
        browser asked for (``http://`` + Host: a server on ``--view-host 0.0.0.0`` reached by its
        LAN address)."""
        if not token:
            return "no token"
        if not secrets.compare_digest(token.encode(), self.token.encode()):
            return "wrong token"
        if origin is not None and origin not in self.origins and (host is None or origin != f"http://{host}"):
            return "foreign origin"
        return None

    def _make_app(self):
        from starlette.applications import Starlette
        from starlette.concurrency import run_in_threadpool
        from starlette.responses import HTMLResponse, JSONResponse, Response
        from starlette.routing import Route, WebSocketRoute
        from starlette.websockets import WebSocketDisconnect

        page = _page()
        src = self.source

        def refused(request, why):
            self._refuse(why)
            return JSONResponse({"error": why}, status_code=403)

        async def index(request):
            return HTMLResponse(page, headers={"Cache-Control": "no-store"})

        async def favicon(request):
            return Response(status_code=204)

        def gate(request):
            return self._check(request.query_params.get("token") or request.headers.get("x-roverbed-token"),
                               request.headers.get("origin"), request.headers.get("host"))

        async def room(request):
            if (why := gate(request)) is not None:
                return refused(request, why)
            return JSONResponse({"type": "room", "live": src.live, "room": src.room()})

        async def replay(request):
            if (why := gate(request)) is not None:
                return refused(request, why)
            if src.live:
                return JSONResponse({"error": "a live run: no replay"}, status_code=404)
            return JSONResponse(src.span())

        async def frame(request):
            if (why := gate(request)) is not None:
                return refused(request, why)
            if src.live:
                return JSONResponse({"error": "a live run: no frames"}, status_code=404)
            try:
                t = float(request.query_params.get("t", "nan"))
            except ValueError:
                t = math.nan
            if not math.isfinite(t):
                self._refuse("bad request")
                return JSONResponse({"error": "t: expected a time, s"}, status_code=400)
            return Response(json.dumps(src.frame(t), allow_nan=False), media_type="application/json")

        async def command(request):
            why = self._check(request.headers.get("x-roverbed-token"), request.headers.get("origin"),
                              request.headers.get("host"))
            if why is not None:
                return refused(request, why)
            if not src.live:
                self._refuse("bad request")
                return JSONResponse({"error": "a replay: no commands"}, status_code=400)
            try:
                body = json.loads(await request.body())
                action, rover = body["action"], body.get("rover")
                ok = action in ACTIONS and (rover is None or (isinstance(rover, int) and not isinstance(rover, bool)
                                                              and rover in src.rover_ids()))
            except (ValueError, TypeError, KeyError, RecursionError):
                ok = False
            if not ok:
                self._refuse("bad request")
                return JSONResponse({"error": "expected {\"action\": start|stop|estop|release, \"rover\": an id "
                                              "of the mission or null}"}, status_code=400)
            await run_in_threadpool(src.command, action, rover)
            with self._lock:
                self.commands[action] += 1
            return JSONResponse({"sent": action, "rover": rover})

        async def ws(websocket):
            why = self._check(websocket.query_params.get("token"), websocket.headers.get("origin"),
                              websocket.headers.get("host"))
            if why is not None:
                self._refuse(why)
                await websocket.close(code=1008)
                return
            await websocket.accept()
            try:
                await websocket.send_text(json.dumps({"type": "room", "live": src.live, "room": src.room()}))
                version, sent = None, None
                while True:
                    v = src.plan_version() if src.live else 0
                    if v != version:
                        await websocket.send_text(json.dumps(await run_in_threadpool(src.plans)))
                        version = v
                    latest = self._latest
                    if latest is not None and latest is not sent:
                        await websocket.send_text(latest)
                        sent = latest
                    fresh = self._fresh
                    if fresh is None:
                        await asyncio.sleep(self.period_s)
                    else:
                        try:
                            await asyncio.wait_for(fresh.wait(), timeout=1.0)
                        except asyncio.TimeoutError:
                            pass
            except (WebSocketDisconnect, RuntimeError, OSError):
                return

        async def produce():
            """One snapshot every period, on the period's ticks (a late one does not shift the next)."""
            self._fresh = asyncio.Event()
            tick = time.monotonic()
            while True:
                t = time.perf_counter()
                snap = await run_in_threadpool(src.snapshot, sum(self.refused.values()))
                self._latest = json.dumps(snap, allow_nan=False)
                self.snapshot_s = max(self.snapshot_s, time.perf_counter() - t)
                fresh, self._fresh = self._fresh, asyncio.Event()
                fresh.set()  # every connection waiting sends it
                tick = max(tick + self.period_s, time.monotonic() - self.period_s)
                await asyncio.sleep(max(0.0, tick - time.monotonic()))

        from contextlib import asynccontextmanager

        @asynccontextmanager
        async def lifespan(app):
            task = asyncio.create_task(produce()) if src.live else None
            try:
                yield
            finally:
                if task is not None:
                    task.cancel()

        return Starlette(routes=[Route("/", index), Route("/favicon.ico", favicon), Route("/room", room), Route("/replay", replay),
                                 Route("/frame", frame), Route("/command", command, methods=["POST"]),
                                 WebSocketRoute("/ws", ws)], lifespan=lifespan)

    def start(self, timeout_s: float = 10.0) -> "ViewServer":
        """Serve in a daemon thread; returns once it listens (InputError if it cannot, e.g. the port is taken)."""
        import uvicorn

        config = uvicorn.Config(self.app, host=self.host, port=self.port, log_level="warning", ws="websockets-sansio",
                                lifespan="on", access_log=False)
        self._server = uvicorn.Server(config)
        self._thread = threading.Thread(target=self._server.run, name="view", daemon=True)
        self._thread.start()
        t_end = time.monotonic() + timeout_s
        while not self._server.started:
            if not self._thread.is_alive() or time.monotonic() > t_end:
                raise InputError(f"--view {self.port}: cannot serve on {self.host}:{self.port} (is the port taken?)")
            time.sleep(0.02)
        return self

    def stop(self) -> None:
        if self._server is not None:
            self._server.should_exit = True
            if self._thread is not None:
                self._thread.join(timeout=5)

    def __enter__(self) -> "ViewServer":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
