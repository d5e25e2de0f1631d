"""The fleet's programs: base, rover, world, router, a command sender, and ``live`` (all on one machine).

Each program runs until it is done or gets SIGINT/SIGTERM, then closes its Zenoh session (waiting
for that at most :data:`roverbed.fleet.transport.CLOSE_WAIT_S`) and prints one line
``roverbed-stats {json}`` (loop steps, missed deadlines, rejected messages).

Exit codes: 0 done; 1 a command not delivered (no rover listened, or none confirmed a plan);
2 bad input. A base whose planner failed exits 1 too (the run halted and recorded to its end), as
``roverbed run`` does.
"""

from __future__ import annotations

import json
import logging
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from contextlib import contextmanager
from dataclasses import replace
from functools import partial
from pathlib import Path

import numpy as np

from .._output import Output, format_table
from .._validate import InputError
from ..schema.messages import MAX_ID
from ..schema.mission import MAX_ROVERS

log = logging.getLogger(__name__)

MAX_PROGRAM_S = 1e6
"""The longest a fleet program's --duration, --end-after or --timeout may be, s (a mission's
duration_s bound)."""
MAX_LEAD_S = 3600.0
"""The longest --lead (from dispatch to the start), s."""


def shown(text: str, n: int = 60, *, quote: bool = False) -> str:
    """A user's text as an error shows it: as given (in quotes with ``quote``) if it is one short
    printable line, else quoted and escaped, cut to ``n`` characters."""
    text = str(text)
    if text.isprintable() and len(text) <= n:
        return f"'{text}'" if quote else text
    r = repr(text)
    return r if len(r) <= n else r[:n - 3] + "..."


def check_seconds(value: float | None, flag: str, high: float = MAX_PROGRAM_S) -> float | None:
    """A time option in (0, high] s, or None (not given); one line naming it otherwise."""
    if value is not None and not (0 < value <= high):  # NaN too
        raise InputError(f"{flag} {value:g}: expected a time in (0, {high:g}] s")
    return value

__all__ = ["run_base", "run_rover", "run_world", "run_router", "send_command", "send_plan", "parse_waypoints",
           "check_waypoints", "make_planner", "live", "local_fleet", "LocalFleet", "free_port", "wait_listening",
           "PLANNER_FAILED", "view_log"]

PLANNER_FAILED = 1
"""The exit code of ``roverbed base`` and ``roverbed live`` when the planner failed."""

INTERRUPTED = 130
"""The exit code of ``roverbed live`` stopped by SIGINT or SIGTERM (its log and metrics written)."""


PARENT_ENV = "ROVERBED_PARENT_PID"
"""The environment variable :class:`LocalFleet` gives the programs it starts: its own process id.
A program that finds its parent gone (``os.getppid()`` no longer that id: it was re-parented) stops
as on SIGTERM, so a ``live`` killed from outside leaves no fleet running."""
PARENT_POLL_S = 0.5


def _watch_parent(stop: threading.Event) -> None:
    """Set ``stop`` once the process named by ``$ROVERBED_PARENT_PID`` is no longer this process's
    parent (checked every ``PARENT_POLL_S``); nothing without the variable."""
    try:
        parent = int(os.environ.pop(PARENT_ENV, ""))   # popped: not a guard for this program's own children
    except ValueError:
        return

    def watch():
        while not stop.wait(PARENT_POLL_S):
            if os.getppid() != parent:
                log.warning("the parent process %d is gone: stopping", parent)
                stop.set()

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


SIGNAL_POLL_S = 0.1
"""How often a program that only waits for its stop (the router, ``roverbed view``) wakes to look, s.
The kernel hands a process's signal to any of its threads (Zenoh's, the parent watch), and Python
runs the handler in the main thread only, between two of its steps: a main thread parked in a wait
without a timeout is not woken and sleeps through the SIGTERM (two routers of 25 local fleets
stopped at once never exited until killed)."""


def _wait_stopped(stop: threading.Event, duration_s: float | None) -> None:
    """Wait until ``stop`` is set or ``duration_s`` passed (None: no limit), waking every
    :data:`SIGNAL_POLL_S` so that a signal's handler runs."""
    t_end = math.inf if duration_s is None else time.monotonic() + duration_s
    while not stop.is_set():
        left = t_end - time.monotonic()
        if left <= 0:
            return
        stop.wait(min(left, SIGNAL_POLL_S))


@contextmanager
def _interrupted_by_signals():
    """Within it, SIGINT and SIGTERM raise KeyboardInterrupt in the main thread — SIGINT also where
    the process was started with it ignored, as a script's background job is (Python then leaves
    it ignored, and ``live`` ran on to its time-up instead of stopping)."""
    def interrupt(*_):
        raise KeyboardInterrupt

    old = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            old[sig] = signal.signal(sig, interrupt)
        except ValueError:  # not the main thread (tests calling in-process)
            pass
    try:
        yield
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)


@contextmanager
def _stop_on_signals():
    stop = threading.Event()
    _watch_parent(stop)
    old = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            old[sig] = signal.signal(sig, lambda *_: stop.set())
        except ValueError:  # not the main thread (tests calling in-process)
            pass
    try:
        yield stop
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)


def _stats(name: str, **fields) -> None:
    print("roverbed-stats " + json.dumps({"program": name, **fields}), flush=True)


def _bus(transport, role=None):
    """The program's bus; ``role`` who it is ("base", "world", or its rover ids), whose keys it loads
    from ``transport.keys``."""
    from ..fleet.transport import Bus

    try:
        bus = Bus(transport, role=role)
    except InputError:
        raise
    except Exception as e:  # zenoh raises its own error type for bad endpoints
        where = ""
        if transport.mode == "client" and transport.connect:
            where = f": no router at {', '.join(transport.connect)} within {transport.join_timeout_s:g} s"
        raise InputError(f"cannot join the network{where} ({str(e).split(' at ')[0]})") from None
    return bus


def _warn_if_open(bus) -> None:
    """A program running without the fleet's keys says so, once it is up."""
    if not bus.authenticated:
        print("roverbed: warning: an unauthenticated fleet: any program on the network may command it "
              "(make keys with `roverbed keys init DIR`, give every program --keys DIR)", file=sys.stderr, flush=True)


def make_planner(scenario, spec: str | None = None):
    """The planner of a run and its period: ``spec`` ("module:Class" or "file.py:Class", a file
    relative to the working directory; built without parameters, its own ``period_s``) or, without
    it, the mission's ``[planner]`` table. Returns (planner or None, period s or None: the
    planner's own). InputError naming what is wrong."""
    if spec is not None:
        from ..planning import Planner
        from ..plugins import make_object, resolve_spec

        return make_object(resolve_spec(spec, Path.cwd()), None, where="--planner", expect=Planner), None
    planner = scenario.make_planner()
    return planner, None if planner is None else scenario.planner.period_s


def run_base(mission: str, out: str, transport, *, lead_s: float = 2.0, end_after_s: float | None = None,
             planner: str | None = None, avoidance: bool | None = None, view_port: int | None = None,
             view_host: str = "127.0.0.1", foxglove_port: int | None = None) -> int:
    """The base program; ``planner`` a planner's "module:Class" (default: the mission's, if any);
    ``avoidance`` True/False turns the rovers' collision avoidance on/off (None: the mission's);
    ``view_port``: serve the live page (:mod:`roverbed.view`) on ``view_host:view_port`` — its URL,
    with the token its requests need, printed as ``view: http://…``; ``foxglove_port``: publish the
    fleet on a Foxglove WebSocket there too (:mod:`roverbed.view.foxglove_live`, on ``view_host``).
    Returns 0, or :data:`PLANNER_FAILED` if the planner failed."""
    from ..fleet.base import BaseStation
    from ..sim.scenario import load_scenario

    check_seconds(lead_s, "--lead", MAX_LEAD_S)
    check_seconds(end_after_s, "--end-after")
    from ..view.server import check_view_address

    for port, flag in ((view_port, "--view"), (foxglove_port, "--foxglove")):
        if port is not None:
            check_view_address(view_host, port, flag)

    sc = load_scenario(mission)
    if avoidance is not None:
        sc = sc.with_avoidance(avoidance)
    obj, period = make_planner(sc, planner)
    with _stop_on_signals() as stop, _bus(transport, "base") as bus:
        try:
            base = BaseStation(bus, sc, out, lead_s=lead_s, end_after_s=end_after_s, planner=obj,
                               planner_period_s=period)
        except ValueError as e:
            raise InputError(str(e)) from None
        print(f"base: mission {sc.name}, {len(sc.rovers)} rovers, start at t0 = {base.t0:.3f}"
              f"{' (run adopted)' if base.adopted else ''}"
              f"{f'; planner {type(obj).__name__} every {base.planner_period_s:g} s' if obj is not None else ''}"
              f"; collision avoidance {'on' if sc.avoidance_on else 'off'}; recording in {out}", flush=True)
        _warn_if_open(bus)
        server = None
        if view_port is not None:
            from ..view import LiveSource, ViewServer

            server = ViewServer(LiveSource(base), host=view_host, port=view_port).start()
            print(f"view: {server.url}", flush=True)
        fox = None
        if foxglove_port is not None:
            from ..view.foxglove_live import FoxgloveLive

            fox = FoxgloveLive(base, host=view_host, port=foxglove_port)
            print(f"foxglove: ws://{view_host}:{fox.port}", flush=True)
        try:
            why = base.run(stop)
        finally:
            if server is not None:
                server.stop()
            if fox is not None:
                fox.stop()
        rejected, refused, reasons = bus.rejected, dict(bus.refused), bus.reasons[:10]
    print(f"base: run ended ({why})", flush=True)
    view_stats = {} if server is None else {"view_refused": dict(server.refused), "view_commands":
                                            dict(server.commands), "view_snapshot_max_s": server.snapshot_s}
    _stats("base", ended=why, rejected=rejected, refused=refused, reasons=reasons, **view_stats,
           max_loop_s=base.max_loop_s,
           max_planner_s=base.max_planner_s, planner_error=base.planner_error,
           states_received={str(int(r)): n for r, n in zip(base.ids, base.states_received)})
    if base.planner_error is not None:
        print(f"roverbed: base: {base.planner_error}; the rovers were told to stop (exit {PLANNER_FAILED})",
              file=sys.stderr, flush=True)
        return PLANNER_FAILED
    return 0


def _check_driver(spec: str, kind: str) -> None:
    name, _, arg = spec.partition(":")
    if name == "sim" and not arg:
        return
    if kind == "positioning":
        _check_positioning(spec)
        return
    if kind == "robot" and name == "p3at":
        if not arg:
            raise InputError("--robot p3at:PORT: give the serial port or tcp:HOST:PORT, e.g. p3at:/dev/ttyUSB0")
        if arg.startswith("tcp:"):
            host, _, port = arg[4:].rpartition(":")
            if not host or not port.isdigit() or not 0 < int(port) < 65536:
                raise InputError(f"--robot {spec}: expected p3at:tcp:HOST:PORT, e.g. p3at:tcp:127.0.0.1:8101")
        return
    choices = "sim, p3at:PORT, p3at:tcp:HOST:PORT" if kind == "robot" else "sim"
    raise InputError(f"--{kind} {spec}: unknown driver (choose from {choices})")


POSITIONING_CHOICES = "sim, odometry, zenoh:KEY"


def _check_positioning(spec: str) -> None:
    name, _, arg = spec.partition(":")
    if name == "odometry" and not arg:
        return
    if name == "zenoh":
        if not arg or any(c in arg for c in " $?#") or arg.startswith("/") or arg.endswith("/"):
            raise InputError(f"--positioning {spec}: give the key the fixes are published on, e.g. zenoh:lab/igps/1")
        return
    raise InputError(f"--positioning {spec}: unknown driver (choose from {POSITIONING_CHOICES})")


def _positioning(spec: str, bus, rover: int, robot, floor):
    """The positioning system ``spec`` of rover ``rover``: the world's iGPS (sim), the robot's
    odometry, or an external source's fixes on a key; the iGPS's or the external fixes with a real
    robot's odometry between them (:mod:`roverbed.drivers.odometry`, :mod:`roverbed.drivers.external`)."""
    from ..drivers.external import ExternalPositioning, FixChecks
    from ..drivers.odometry import FusedPositioning, OdometryPositioning
    from ..drivers.sim import SimRobot

    _check_driver(spec, "positioning")
    name, _, arg = spec.partition(":")
    if name == "odometry":
        return OdometryPositioning(robot)
    if name == "zenoh":
        if floor is None:
            raise InputError(f"--positioning {spec}: the room declares no floor, so fixes off it cannot be "
                             "refused; give --room with a floor")
        return FusedPositioning(ExternalPositioning(bus, arg, FixChecks(floor=floor), rover=rover), robot)
    igps = _driver(spec, "positioning", bus, rover)
    # a real robot's odometry fills in between the iGPS fixes; a simulated body reports none
    return igps if isinstance(robot, SimRobot) else FusedPositioning(igps, robot)


def _driver(spec: str, kind: str, bus, rover: int, robot_spec=None):
    from ..drivers.sim import SimPositioning, SimRobot

    _check_driver(spec, kind)
    name, _, arg = spec.partition(":")
    if name == "sim":
        return SimRobot(bus, rover) if kind == "robot" else SimPositioning(bus, rover)
    from ..drivers.p3at import P3ATRobot  # the only real driver: checked above

    try:
        return P3ATRobot.open(arg, robot_spec)
    except (ConnectionError, ValueError) as e:
        raise InputError(f"--robot {spec}: {e}") from None


def make_keys(action: str, directory: str, rovers: list[int], *, fleet: str | None = None,
              force: bool = False) -> int:
    """``roverbed keys init`` / ``add``: a fleet's keys in ``directory`` (:mod:`roverbed.fleet.auth`),
    and which file goes to which program."""
    from ..fleet.auth import add_rovers, fingerprint, fleet_of_keys, init_keys, load_credentials

    d = Path(directory)
    try:
        if action == "init":
            files = init_keys(d, fleet or "default", rovers, force=force)
        else:
            files = add_rovers(d, rovers, force=force)
    except FileExistsError as e:
        raise InputError(f"{e}: keys already there (--force to overwrite them)") from None
    except ValueError as e:
        raise InputError(str(e)) from None
    name = fleet_of_keys(d)
    pub = load_credentials(d, name, "base").base_public
    print(f"keys of fleet {name!r} in {d} (base key {fingerprint(pub)}): {len(files)} files written")
    print("  every program: fleet.toml; the base and `roverbed command`: base.key; the world: world.key;\n"
          "  a positioning bridge: positioning.key; rover N: rover-N.key — copy each only where it runs, and give "
          "every program --keys DIR")
    return 0


def parse_ids(text: str, option: str = "--id") -> list[int]:
    """Rover ids from "3", "1-50" or "1,4,7-9"; errors name ``option``."""
    ids: list[int] = []
    try:
        for part in str(text).split(","):
            a, _, b = part.strip().partition("-")
            lo, hi = int(a), int(b) if b else int(a)
            if lo < 0 or hi < lo or hi > MAX_ID:
                raise ValueError
            ids.extend(range(lo, hi + 1))
    except ValueError:
        raise InputError(f"{option} {shown(text)}: expected a rover id, a range like 1-50, or a list like 1,4,7-9") \
            from None
    if len(set(ids)) != len(ids):
        raise InputError(f"{option} {shown(text)}: an id appears twice")
    if len(ids) > MAX_ROVERS:
        raise InputError(f"{option}: {len(ids)} rovers, at most {MAX_ROVERS} (as in a mission)")
    return ids


def run_rover(rovers: list[int], robot: str, positioning: str, transport, safety, *,
              duration_s: float | None = None, room: str = "default", robot_spec=None,
              neighbour_loss: float = 0.0) -> int:
    """The rover program for one rover, or several simulated ones (their onboard software batched);
    ``room`` the room whose floor external fixes must lie on; ``robot_spec`` the real robot's driver
    options (:class:`roverbed.schema.driver.P3ATSpec`); ``neighbour_loss`` the fraction of the
    neighbours' relayed states dropped at random (fault injection)."""
    from ..fleet.rover import RoverAgent, warm_up
    from ..igps.room import resolve_room

    check_seconds(duration_s, "--duration")
    if not 0.0 <= neighbour_loss < 1.0:
        raise InputError(f"--neighbour-loss {neighbour_loss:g}: expected a fraction in [0, 1)")

    _check_driver(robot, "robot")
    _check_driver(positioning, "positioning")
    if positioning == "odometry" and robot == "sim":
        raise InputError("--positioning odometry: a simulated body reports no odometry; use --robot p3at:… "
                         "(or --positioning sim)")
    if len(rovers) > 1 and robot != "sim":
        raise InputError(f"--robot {robot}: one real robot per rover program (give one --id)")
    warm_up()
    with _stop_on_signals() as stop, _bus(transport, tuple(rovers)) as bus:
        robots = [_driver(robot, "robot", bus, r, robot_spec) for r in rovers]
        floor = resolve_room(room).floor
        sensors = [_positioning(positioning, bus, r, rb, floor) for r, rb in zip(rovers, robots)]
        try:
            agent = RoverAgent(bus, rovers, robots, sensors, safety, neighbour_loss=neighbour_loss)
            _warn_if_open(bus)
            stats = agent.run(stop, duration_s)
        finally:
            for d in robots + sensors:
                d.close()
        rejected, refused, reasons = bus.rejected, dict(bus.refused), bus.reasons[:10]
    _stats("rover", rover=rovers[0] if len(rovers) == 1 else rovers, rejected=rejected, refused=refused, reasons=reasons,
           **stats.as_dict(), states_sent={str(r): n for r, n in zip(rovers, agent.states_sent)},
           avoid_active=agent.avoid_active, avoid_blind=agent.avoid_blind, neighbours_dropped=agent.neighbours_dropped)
    return 0


def _grid(n: int) -> np.ndarray:
    """n start poses on a 0.8 m grid (heading 0), inside the thesis room's coverage."""
    k = int(math.ceil(math.sqrt(n)))
    i = np.arange(n)
    return np.stack([2.0 + 0.8 * (i % k), 1.5 + 0.8 * (i // k), np.zeros(n)], axis=1)


def _arcos_robot(subtype: str):
    from ..drivers.arcos import robot_params

    try:
        return robot_params(subtype)
    except ValueError as e:
        raise InputError(f"--arcos-type: {e}") from None


def _arcos_battery(charge: float, capacity_ah: float):
    from ..fleet.arcos_server import Battery

    if not (math.isfinite(charge) and 0 <= charge <= 1):
        raise InputError(f"--arcos-charge {charge:g}: expected a fraction in [0, 1]")
    if not (math.isfinite(capacity_ah) and 1e-4 <= capacity_ah <= 1000):
        raise InputError(f"--arcos-capacity {capacity_ah:g}: expected a capacity in [0.0001, 1000] Ah")
    return Battery(capacity_ah=capacity_ah, charge=charge)


def _arcos_server(world, port0: int, host: str, robot, battery=None):
    """ARCOS servers for every body of ``world`` (rover k of its ids on ``port0 + k − 1``), each the
    driver of its body, each with a ``battery`` (:class:`~roverbed.fleet.arcos_server.Battery`)."""
    from ..fleet.arcos_server import ArcosServer, Firmware

    firmwares = [Firmware(robot, f"rover{int(r)}", battery=battery) for r in world.ids]
    try:
        server = ArcosServer(firmwares, host, port0)
    except (OSError, ValueError) as e:
        raise InputError(f"--arcos {port0}: {e}") from None
    for rid, fw in zip(world.ids, firmwares):
        world.drive(int(rid), fw)
    return server


def run_world(room_spec: str, transport, *, mission: str | None = None, rovers: int | None = None, seed: int = 1,
              duration_s: float | None = None, arcos_port0: int | None = None, arcos_host: str = "127.0.0.1",
              arcos_type: str = "p3at", watchdog_s: float | None = None, arcos_charge: float = 1.0,
              arcos_capacity_ah: float = 21.6) -> int:
    """The simulated room; with ``arcos_port0`` every body is an emulated Pioneer of type
    ``arcos_type`` on TCP ``arcos_host`` (rover k on ``arcos_port0 + k − 1``), driven over ARCOS
    instead of by wheel messages, their batteries of ``arcos_capacity_ah`` starting at the fraction
    ``arcos_charge``. ``watchdog_s``: a body without wheel commands this long stops
    (default: :func:`roverbed.fleet.world.watchdog_for` the mission's loop period, or
    :data:`~roverbed.fleet.world.WATCHDOG_MIN_S`)."""
    from ..fleet.world import WATCHDOG_MIN_S, World, WorldConfig
    from ..igps.room import resolve_room
    from ..schema.mission import SensorSpec
    from ..sim.scenario import load_scenario
    from ..vehicles import SkidSteer

    check_seconds(duration_s, "--duration")

    if mission is None and not rovers:
        raise InputError("world: give --mission MISSION.toml (its rovers and start poses) or --rovers N")
    if rovers is not None and not 1 <= rovers <= MAX_ROVERS:
        raise InputError(f"--rovers {rovers}: expected 1 to {MAX_ROVERS} rovers")
    if watchdog_s is not None and not (math.isfinite(watchdog_s) and 0.05 <= watchdog_s <= 10.0):
        raise InputError(f"--watchdog {watchdog_s:g}: expected a time in [0.05, 10] s")
    if mission is not None:
        sc = replace(load_scenario(mission), room=resolve_room(room_spec))  # the room named here, not the mission's
        make = partial(World.for_mission, scenario=sc, watchdog_s=watchdog_s)
    elif rovers:
        make = partial(World, room=resolve_room(room_spec), ids=np.arange(1, rovers + 1), start=_grid(rovers),
                       vehicle=SkidSteer(), config=WorldConfig(sensor=SensorSpec(), seed=seed,
                                                               watchdog_s=watchdog_s or WATCHDOG_MIN_S))
    else:
        raise InputError("world: give --mission MISSION.toml (its rovers and start poses) or --rovers N")
    robot = None if arcos_port0 is None else _arcos_robot(arcos_type)
    battery = None if arcos_port0 is None else _arcos_battery(arcos_charge, arcos_capacity_ah)
    with _stop_on_signals() as stop, _bus(transport, "world") as bus:
        world = make(bus)
        server = None if robot is None else _arcos_server(world, arcos_port0, arcos_host, robot, battery)
        print(f"world: {world.ids.size} rovers at {world.config.sensor.rate_hz:g} Hz, watchdog "
              f"{world.config.watchdog_s:g} s", flush=True)
        _warn_if_open(bus)
        extra = {}
        try:
            if server is not None:
                server.start()
                last = arcos_port0 + world.ids.size - 1
                print(f"world: ARCOS ({arcos_type}) on {arcos_host}:{arcos_port0}"
                      f"{f'..{last}' if last > arcos_port0 else ''}, rover {int(world.ids[0])} first", flush=True)
            stats = world.run(stop, duration_s)
        finally:
            if server is not None:
                server.close()
                extra["arcos"] = {int(r): c.as_dict() for r, c in zip(world.ids, server.counters)}
        rejected, refused, reasons = bus.rejected, dict(bus.refused), bus.reasons[:10]
    _stats("world", rovers=int(world.ids.size), rejected=rejected, refused=refused, reasons=reasons, **stats.as_dict(), **extra)
    return 0


def run_router(transport, *, duration_s: float | None = None) -> int:
    check_seconds(duration_s, "--duration")
    with _stop_on_signals() as stop, _bus(transport):
        print(f"router: listening on {', '.join(transport.listen) or 'the default endpoints'}", flush=True)
        _wait_stopped(stop, duration_s)
    return 0


def send_command(action: str, transport, *, rover: int | None = None, repeat: int = 3,
                 wait_s: float = 5.0) -> int:
    """Send ``action`` to one rover or all, once a rover listens (at most ``wait_s``); repeated
    ``repeat`` times 20 ms apart (rovers ignore repeats). Exit code 1 if no rover listened."""
    from ..fleet.messages import Command, key

    with _bus(transport, "base") as bus:
        k = key(bus.fleet, "command") if rover is None else key(bus.fleet, "rover", rover, "command")
        # the rovers' heartbeats tell an authenticated fleet, which would refuse an order without keys
        bus.subscribe(key(bus.fleet, "rover", "*" if rover is None else rover, "heartbeat"), lambda k, m: None,
                      expect="heartbeat")
        if not bus.wait_for_subscribers(k, wait_s):
            print(f"roverbed: no rover listens on {k} after {wait_s:g} s; {action} not delivered", file=sys.stderr)
            return 1
        if not bus.authenticated:
            time.sleep(0.6)  # rovers heartbeat twice a second
            if bus.refused["signed"]:
                print(f"roverbed: the fleet {bus.fleet!r} is authenticated and would refuse {action} without its "
                      "keys; give --keys DIR (the base's key)", file=sys.stderr)
                return 1
        for i in range(repeat):
            bus.publish(k, Command(action, time.time(), rover, i + 1))
            time.sleep(0.02)
    print(f"sent {action} to {'every rover' if rover is None else f'rover {rover}'}", flush=True)
    return 0


MANUAL_MARGIN_M = 0.5
"""How far outside the room's floor a manual waypoint may lie, m."""


def parse_waypoints(text: str, where: str = "--waypoints") -> np.ndarray:
    """Waypoints (N, 2) from "x,y x,y ..." (pairs apart by spaces or ';')."""
    pairs = [t for t in str(text).replace(";", " ").split() if t]
    if not pairs:
        raise InputError(f"{where}: give waypoints as \"x,y x,y ...\" (m)")
    out = []
    for tok in pairs:
        xy = tok.split(",")
        try:
            if len(xy) != 2:
                raise ValueError
            out.append((float(xy[0]), float(xy[1])))
        except ValueError:
            raise InputError(f"{where}: {shown(tok, quote=True)} is not a waypoint x,y (m)") from None
    return np.array(out, dtype=float)


def read_plan_file(path: str) -> tuple[np.ndarray, float | None]:
    """``waypoints = [[x, y], ...]`` and an optional ``speed`` (m/s) from a TOML or JSON file
    (the waypoints' count, bounds and speed are checked by :func:`send_plan`)."""
    from .._validate import read_text, read_toml
    from ..schema._convert import _short

    where = str(path)
    if where.endswith(".json"):
        try:
            data = json.loads(read_text(path, "plan"))
        except json.JSONDecodeError as e:
            raise InputError(f"{where}: not valid JSON ({e})") from None
        except RecursionError:
            raise InputError(f"{where}: not valid JSON this program reads (arrays nested too deeply)") from None
    else:
        data, _ = read_toml(path, "plan")
    if not isinstance(data, dict) or "waypoints" not in data:
        raise InputError(f"{where}: expected a table with waypoints = [[x, y], ...] (and optionally speed)")
    unknown = sorted(set(data) - {"waypoints", "speed"})
    if unknown:
        name = _short(unknown[0]).strip("'\"")
        raise InputError(f"{where}: {name}: not a field of a plan (waypoints, speed)")
    wp = data["waypoints"]
    number = (lambda v: isinstance(v, (int, float)) and not isinstance(v, bool))
    if not (isinstance(wp, list) and all(isinstance(p, list) and len(p) == 2 and all(map(number, p)) for p in wp)):
        raise InputError(f"{where}: waypoints: expected a list of [x, y] numbers")
    try:
        wp = np.array(wp, dtype=float)
    except OverflowError:  # an integer beyond any float
        raise InputError(f"{where}: waypoints: a number beyond ±1.8e308") from None
    speed = data.get("speed")
    if speed is not None and (isinstance(speed, bool) or not isinstance(speed, (int, float))):
        raise InputError(f"{where}: speed: expected a number (m/s), got {_short(speed)}")
    return wp, None if speed is None else float(speed)


def room_bounds(scenario) -> tuple[tuple[float, float], tuple[float, float]]:
    """The area a manual waypoint must lie in: the room's floor, or (a room that declares none)
    the box of its transmitters and the mission's start poses and waypoints, both ± MANUAL_MARGIN_M
    (± 2 m around the box)."""
    floor = scenario.room.floor
    if floor is not None:
        m = MANUAL_MARGIN_M
        return (floor[0][0] - m, floor[0][1] + m), (floor[1][0] - m, floor[1][1] + m)
    pts = np.concatenate([scenario.room.positions[:, :2], scenario.start_poses()[:, :2],
                          *[np.asarray(r.waypoints, dtype=float) for r in scenario.rovers]])
    lo, hi = pts.min(axis=0) - 2.0, pts.max(axis=0) + 2.0
    return (float(lo[0]), float(hi[0])), (float(lo[1]), float(hi[1]))


def check_waypoints(wp, scenario, where: str = "--waypoints") -> np.ndarray:
    """Manual waypoints checked: (N, 2), 1 ≤ N ≤ MAX_WAYPOINTS, finite, within :func:`room_bounds`."""
    from ..schema.mission import MAX_WAYPOINTS

    wp = np.asarray(wp, dtype=float)
    if wp.ndim != 2 or wp.shape[1] != 2:
        raise InputError(f"{where}: expected waypoints [x, y], got an array of shape {wp.shape}")
    if not 1 <= len(wp) <= MAX_WAYPOINTS:
        raise InputError(f"{where}: expected 1 to {MAX_WAYPOINTS} waypoints, got {len(wp)}")
    bad = np.flatnonzero(~np.isfinite(wp).all(axis=1))
    if bad.size:
        raise InputError(f"{where}: waypoint {bad[0]} ({wp[bad[0], 0]:g}, {wp[bad[0], 1]:g}) is not finite")
    (x0, x1), (y0, y1) = room_bounds(scenario)
    out = np.flatnonzero((wp[:, 0] < x0) | (wp[:, 0] > x1) | (wp[:, 1] < y0) | (wp[:, 1] > y1))
    if out.size:
        k = out[0]
        raise InputError(f"{where}: waypoint {k} ({wp[k, 0]:g}, {wp[k, 1]:g}) is outside the room "
                         f"'{scenario.room.name}' (x in [{x0:g}, {x1:g}], y in [{y0:g}, {y1:g}] m)")
    return wp


def send_plan(transport, rover: int, waypoints, *, mission: str, speed: float | None = None, wait_s: float = 3.0,
              release: bool = False, clock=time.time) -> int:
    """``roverbed command goto`` / ``plan``: a plan for rover ``rover`` from the keyboard, sent to it
    directly. ``mission`` is the mission it runs (its onboard settings go into the plan; its room
    bounds the waypoints). The plan starts now, from where the rover's latest state (heard within
    ``wait_s``) says it is, at ``speed`` (None: the mission controller's); it is named
    ``manual/<rover>/<ms>``, so the base sees a plan it did not send and does not resend its own
    over it. Refused (exit 1) when no state is heard, the rover knows no position, or it is
    emergency-stopped (unless ``release``: the plan is sent, then a release and a start command,
    as a plan never releases an emergency stop); exit 1 too if the rover does not show it holds the
    plan within ``wait_s``. The plan name ends in a random part: nobody can guess it."""
    import secrets

    from ..fleet.messages import Command, Plan, key
    from ..sim.scenario import load_scenario

    sc = load_scenario(mission)
    ids = [int(r.id) for r in sc.rovers]
    if rover not in ids:
        raise InputError(f"--rover {rover}: no rover {rover} in mission {sc.name} (it has {', '.join(map(str, ids))})")
    wp = check_waypoints(waypoints, sc)
    vmax = sc.make_vehicle().limits.max_wheel_speed_mps
    if speed is not None and not (math.isfinite(speed) and 0 < speed <= vmax):
        raise InputError(f"--speed {speed:g}: expected a speed in (0, {vmax:g}] m/s")
    latest: list = []
    with _bus(transport, "base") as bus:
        bus.subscribe(key(bus.fleet, "rover", rover, "state"), lambda k, m: latest.append(m), expect="state")
        t_end = time.monotonic() + wait_s
        while not latest and time.monotonic() < t_end:
            time.sleep(0.02)
        if not latest:
            print(f"roverbed: no state from rover {rover} within {wait_s:g} s: cannot tell where it stands; "
                  "plan not sent", file=sys.stderr)
            return 1
        st = latest[-1]
        if not np.isfinite(st.position).all():
            print(f"roverbed: rover {rover} reports no position (mode {st.mode}: it holds no plan, so it does not "
                  "know where it stands); plan not sent", file=sys.stderr)
            return 1
        if st.mode == "estopped" and not release:
            print(f"roverbed: rover {rover} is emergency-stopped; give --release to release it and drive the plan",
                  file=sys.stderr)
            return 1
        now = clock()
        heading = st.heading if math.isfinite(st.heading) else math.atan2(wp[0, 1] - st.position[1],
                                                                          wp[0, 0] - st.position[0])
        plan_id = f"manual/{rover}/{int(round(now * 1000))}-{secrets.token_hex(4)}"
        i = ids.index(rover)   # its own law in a mixed fleet
        plan = Plan(rover, plan_id, wp, float(sc.controller_of(i).speed_mps if speed is None else speed), now,
                    np.array([st.position[0], st.position[1], heading]), 0, sc.onboard_for(i))
        k = key(bus.fleet, "rover", rover, "plan")
        if not bus.wait_for_subscribers(k, wait_s):
            print(f"roverbed: no rover listens on {k} after {wait_s:g} s; plan not sent", file=sys.stderr)
            return 1
        t_end = time.monotonic() + wait_s
        next_send = 0.0
        while time.monotonic() < t_end and latest[-1].plan_id != plan_id:
            if time.monotonic() >= next_send:  # a rover ignores a plan it holds: sending again is harmless
                bus.publish(k, plan)
                next_send = time.monotonic() + 0.5
            time.sleep(0.02)
        held = latest[-1].plan_id == plan_id
        if held and latest[-1].mode == "estopped":  # release was given: a plan never releases an e-stop
            kc = key(bus.fleet, "rover", rover, "command")
            for seq, action in enumerate(("release", "start"), 1):
                bus.publish(kc, Command(action, clock(), rover, seq))
            while time.monotonic() < t_end + wait_s and latest[-1].mode in ("estopped", "stopped"):
                time.sleep(0.02)
            if latest[-1].mode in ("estopped", "stopped"):
                print(f"roverbed: rover {rover} holds plan {plan_id} but did not drive on after the release "
                      f"(mode {latest[-1].mode})", file=sys.stderr)
                return 1
    if not held:
        print(f"roverbed: rover {rover} did not show plan {plan_id} within {wait_s:g} s (is --mission the "
              "mission it runs? its log says why it refused a plan)", file=sys.stderr)
        return 1
    print(f"rover {rover} took plan {plan_id}: {len(wp)} waypoint{'s' if len(wp) > 1 else ''} to "
          f"({wp[-1, 0]:g}, {wp[-1, 1]:g}) from ({st.position[0]:.3f}, {st.position[1]:.3f})", flush=True)
    return 0


def free_port() -> int:
    """A TCP port on 127.0.0.1 free now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_listening(port: int, timeout_s: float = 15.0) -> None:
    """Wait until something accepts TCP connections on 127.0.0.1:``port`` (a router starting)."""
    t_end = time.monotonic() + timeout_s
    while True:
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.2):
                return
        except OSError:
            if time.monotonic() > t_end:
                raise InputError(f"nothing listens on 127.0.0.1:{port} after {timeout_s:g} s") from None
            time.sleep(0.05)


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "roverbed.cli", *args]


def _wait_for_rovers(transport, ids, *, timeout_s: float) -> None:
    """Wait until every rover program heartbeats (they compile their kernels first), so that the run's
    start is not spent waiting for a slow one."""
    from ..fleet.messages import key
    from ..fleet.transport import Bus

    seen: set[int] = set()
    fleet = transport.fleet
    with Bus(transport, role="base") as bus:
        bus.subscribe(key(fleet, "rover", "*", "heartbeat"), lambda k, m: seen.add(m.rover), expect="heartbeat")
        t_end = time.monotonic() + timeout_s
        while not set(ids) <= seen and time.monotonic() < t_end:
            time.sleep(0.1)
    if not set(ids) <= seen:
        log.warning("rovers %s did not report within %g s; starting anyway", sorted(set(ids) - seen), timeout_s)


class LocalFleet:
    """Programs of one fleet as processes on this machine around a loopback router
    (:func:`local_fleet`): ``port`` the router's, ``fleet`` the name, ``keys`` the fleet's key
    directory, ``net`` the network options that join a program to it, ``procs`` the processes
    started (each one's output in ``logs/NAME.log``)."""

    def __init__(self, logs: Path, port: int, fleet: str, keys: Path, encrypt: bool = False):
        self.logs, self.port, self.fleet, self.keys, self.encrypt = logs, port, fleet, keys, encrypt
        self.net = ["--fleet", fleet, "--mode", "client", "--connect", f"tcp/127.0.0.1:{port}", "--no-multicast",
                    "--keys", str(keys), *(["--encrypt"] if encrypt else [])]
        self.procs: list[subprocess.Popen] = []

    def start(self, name: str, args: list[str]) -> subprocess.Popen:
        """Start ``roverbed ARGS`` as the program ``name``."""
        f = open(self.logs / f"{name}.log", "w")
        env = {**os.environ, PARENT_ENV: str(os.getpid())}
        p = subprocess.Popen(_cli(*args), stdout=f, stderr=subprocess.STDOUT, start_new_session=True, env=env)
        f.close()
        self.procs.append(p)
        return p

    def transport(self):
        """The network options of a program in this process (a client of the router)."""
        from ..fleet.transport import TransportConfig

        return TransportConfig.loopback(self.port, fleet=self.fleet, keys=str(self.keys), encrypt=self.encrypt)

    def stop(self) -> None:
        """SIGTERM every program still running, the last started first; kill any still there after 10 s."""
        for p in reversed(self.procs):
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + 10
        for p in self.procs:
            try:
                p.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def _echo_view_url(log_path: Path, proc, last: str = "view: ", timeout_s: float = 30.0) -> None:
    """Print the base's ``view: URL`` and ``foxglove: URL`` lines (from its log) once the one starting
    with ``last`` is there."""
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end and proc.poll() is None:
        lines = log_path.read_text(errors="replace").splitlines()
        if any(line.startswith(last) for line in lines):
            for line in lines:
                if line.startswith(("view: ", "foxglove: ")):
                    print(line, flush=True)
            return
        time.sleep(0.1)
    log.warning("the base printed no view URL (its log: %s)", log_path)


class _LiveProgress:
    """One progress line on stderr while a live run goes on, at most once a second: the run's time,
    the rovers finished, the states heard per second. On a terminal it rewrites one line (a carriage return);
    elsewhere it prints a line every 10 s."""

    def __init__(self, transport, ids, run_file: Path, stream=None):
        self.transport, self.ids, self.run_file = transport, set(ids), run_file
        self.stream = stream if stream is not None else sys.stderr
        self._tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self._stop = threading.Event()
        self._modes: dict[int, str] = {}
        self._t0: float | None = None
        self._count = 0
        self._thread = threading.Thread(target=self._run, name="progress", daemon=True)

    def _on_state(self, key_expr, st) -> None:
        self._modes[st.rover] = st.mode
        self._count += 1

    def _start(self) -> float | None:
        """The run's start (epoch s), from the base's run.json once it wrote it."""
        if self._t0 is None:
            try:
                info = json.loads(self.run_file.read_text())
                t0 = None if info.get("ended") else info.get("t0")  # not an earlier run's
            except (OSError, ValueError, AttributeError):
                return None
            self._t0 = float(t0) if isinstance(t0, (int, float)) else None
        return self._t0

    def _run(self) -> None:
        from ..fleet.messages import key

        try:
            bus = _bus(self.transport, "base")
        except InputError:
            return
        with bus:
            f = self.transport.fleet
            bus.subscribe(key(f, "rover", "*", "state"), self._on_state, expect="state")
            last, last_count, printed = time.monotonic(), 0, 0.0
            while not self._stop.wait(1.0):
                now = time.monotonic()
                rate = (self._count - last_count) / max(now - last, 1e-9)
                last, last_count = now, self._count
                done = sum(1 for r, m in self._modes.items() if r in self.ids and m == "finished")
                t0 = self._start()
                t = "waiting for the start" if t0 is None else f"t = {time.time() - t0:6.1f} s"
                line = f"live: {t}, {done}/{len(self.ids)} rovers done, {rate:.0f} states/s"
                if self._tty:
                    self.stream.write(f"\r{line}   ")
                elif now - printed >= 10.0:
                    self.stream.write(line + "\n")
                    printed = now
                self.stream.flush()
            if self._tty:
                self.stream.write("\n")
                self.stream.flush()

    def __enter__(self) -> "_LiveProgress":
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(timeout=5)


def view_log(path: str, *, port: int, host: str, duration_s: float | None = None) -> int:
    """``roverbed view LOG.mcap``: the page replaying the run log ``path`` (a time slider), served
    on ``host:port`` until interrupted (or ``duration_s``); prints its URL."""
    from ..runlog import read_log
    from ..view import ReplaySource, ViewServer

    check_seconds(duration_s, "--duration")
    from ..view.server import check_view_address

    check_view_address(host, port, "--port")
    run = read_log(path)
    server = ViewServer(ReplaySource(run), host=host, port=port)
    with _stop_on_signals() as stop, server:
        print(f"view: {server.url}", flush=True)
        _wait_stopped(stop, duration_s)
    return 0


@contextmanager
def local_fleet(mission: str, out_dir: str | Path, *, fleet: str = "live", on_link_loss: str = "stop",
                per_process: int = 1, arcos_port0: int | None = None, arcos_positioning: str = "odometry",
                ready_timeout_s: float = 60.0, encrypt: bool = False, neighbour_loss: float = 0.0):
    """A router on a free loopback port, the simulated room and the rover programs of ``mission``
    (``per_process`` rovers each) as processes on this machine, their output in ``out_dir/logs/``,
    the fleet's keys made anew in ``out_dir/keys/`` (``roverbed command --keys OUT/keys`` commands it;
    ``encrypt``: plans and states encrypted too);
    yields the :class:`LocalFleet` once every rover heartbeats (its kernels compiled; at most
    ``ready_timeout_s``), so that the base can be started (a process, or one in this program on
    ``LocalFleet.transport()``); stops them all on leaving. ``arcos_port0``: the world emulates a
    Pioneer per body and the rovers drive them through the real driver (:func:`live`);
    ``neighbour_loss``: each rover program drops that fraction of its neighbours' relayed states."""
    from ..igps.room import shipped_room_names
    from ..sim.scenario import load_scenario

    if per_process < 1:
        raise InputError(f"--per-process must be at least 1, got {per_process}")
    if arcos_port0 is not None:
        if per_process != 1:
            raise InputError("--arcos: one robot per rover program (--per-process 1)")
        if not 1024 <= arcos_port0 <= 65535:
            raise InputError(f"--arcos {arcos_port0}: expected a TCP port in [1024, 65535]")
        if arcos_positioning not in ("odometry", "sim"):
            raise InputError(f"--arcos-positioning {arcos_positioning}: expected odometry or sim")
    sc = load_scenario(mission)
    from ..fleet.auth import init_keys

    logs = Path(out_dir) / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    keys = Path(out_dir) / "keys"
    try:
        init_keys(keys, fleet, [r.id for r in sc.rovers], force=True)
    except ValueError as e:
        raise InputError(f"--fleet {fleet}: {e}") from None
    lf = LocalFleet(logs, free_port(), fleet, keys, encrypt)
    net = lf.net
    try:
        lf.start("router", ["router", "--fleet", fleet, "--listen", f"tcp/127.0.0.1:{lf.port}", "--no-multicast"])
        wait_listening(lf.port)
        room = sc.room_spec if sc.room_spec in ("default", *shipped_room_names()) else str(Path(mission).parent / sc.room_spec)
        arcos = [] if arcos_port0 is None else ["--arcos", str(arcos_port0)]
        lf.start("world", ["world", room, "--mission", str(mission), *arcos, *net])
        ids = [r.id for r in sc.rovers]
        if arcos_port0 is not None:  # the robots answer before their rover programs dial them
            for k in range(len(ids)):
                wait_listening(arcos_port0 + k, timeout_s=60.0)
        for k in range(0, len(ids), per_process):
            group = ids[k:k + per_process]
            name = f"rover-{group[0]}" if len(group) == 1 else f"rovers-{group[0]}-{group[-1]}"
            drivers = (["--robot", "sim", "--positioning", "sim"] if arcos_port0 is None else
                       ["--robot", f"p3at:tcp:127.0.0.1:{arcos_port0 + k}", "--positioning", arcos_positioning])
            loss = ["--neighbour-loss", repr(float(neighbour_loss))] if neighbour_loss else []
            lf.start(name, ["rover", "--id", ",".join(str(i) for i in group), *drivers, "--on-link-loss",
                            on_link_loss, *loss, *net])
        _wait_for_rovers(lf.transport(), ids, timeout_s=ready_timeout_s)
        yield lf
    finally:
        lf.stop()


def live(mission: str, out: str, *, fleet: str = "live", lead_s: float = 3.0, timeout_s: float | None = None,
         on_link_loss: str = "stop", per_process: int = 1, arcos_port0: int | None = None,
         arcos_positioning: str = "odometry", planner: str | None = None, encrypt: bool = False,
         avoidance: bool | None = None, neighbour_loss: float = 0.0, view_port: int | None = None,
         view_host: str = "127.0.0.1", foxglove_port: int | None = None) -> int:
    """Base, world and rover programs (``per_process`` rovers each; 1: one per rover) as processes on
    this machine around a loopback router (:func:`local_fleet`); waits for the base to end the run,
    then stops the others and writes the metrics. ``planner``: the base's planner, "module:Class"
    (default: the mission's, if any). Returns 0, :data:`PLANNER_FAILED` if the planner failed, or
    :data:`INTERRUPTED` if SIGINT or SIGTERM ended the run (the base told to end it, as at its time-up:
    the log and the metrics of what ran are written; a second signal stops everything at once).

    With ``arcos_port0`` the world emulates a Pioneer per body (``roverbed world --arcos``) and every
    rover program drives its robot through the real driver path, ``--robot p3at:tcp:127.0.0.1:PORT``,
    positioned by ``arcos_positioning`` ("odometry": the robot's own, as a rover without an iGPS;
    "sim": the world's iGPS). ``avoidance`` True/False turns the rovers' collision avoidance on/off
    (None: the mission's); ``neighbour_loss`` the fraction of the neighbours' relayed states each
    rover program drops at random. ``view_port``: the base serves the live page there (on
    ``view_host``); its URL is printed; ``foxglove_port``: the base publishes on a Foxglove
    WebSocket there. While the run goes on, a progress line on stderr
    (:class:`_LiveProgress`)."""
    from ..analysis.metrics import run_metrics
    from ..fleet.base import plans_not_taken, read_fleet_log
    from ..plugins import resolve_spec
    from ..runlog.schema import ESTIMATE, TRUTH
    from ..sim.scenario import load_scenario

    check_seconds(lead_s, "--lead", MAX_LEAD_S)
    check_seconds(timeout_s, "--timeout")
    if not 0.0 <= neighbour_loss < 1.0:
        raise InputError(f"--neighbour-loss {neighbour_loss:g}: expected a fraction in [0, 1)")
    from ..view.server import check_view_address

    for port, flag in ((view_port, "--view"), (foxglove_port, "--foxglove")):
        if port is not None:
            check_view_address(view_host, port, flag)
    sc = load_scenario(mission)
    if avoidance is not None:
        sc = sc.with_avoidance(avoidance)
    if planner is not None:
        planner = resolve_spec(planner, Path.cwd())  # the base program may run elsewhere
    make_planner(sc, planner)  # a planner that cannot be made is an error now, not in the base's log
    out_dir = Path(out)
    out_dir.mkdir(parents=True, exist_ok=True)
    limit = (timeout_s if timeout_s is not None else sc.duration_s + lead_s + 30.0)
    rc = 0
    interrupted = False
    with _interrupted_by_signals(), \
            local_fleet(mission, out_dir, fleet=fleet, on_link_loss=on_link_loss, per_process=per_process,
                        arcos_port0=arcos_port0, arcos_positioning=arcos_positioning, encrypt=encrypt,
                        neighbour_loss=neighbour_loss) as lf:
        avoid = [] if avoidance is None else ["--avoidance" if avoidance else "--no-avoidance"]
        view = ([] if view_port is None else ["--view", str(view_port)]) + \
            ([] if foxglove_port is None else ["--foxglove", str(foxglove_port)]) + ["--view-host", view_host]
        base = lf.start("base", ["base", mission, "--out", str(out_dir), "--lead", str(lead_s),
                                 *(["--planner", planner] if planner is not None else []), *avoid, *view, *lf.net])
        if view_port is not None or foxglove_port is not None:
            _echo_view_url(lf.logs / "base.log", base, "foxglove: " if foxglove_port is not None else "view: ")
        with _LiveProgress(lf.transport(), [r.id for r in sc.rovers], out_dir / "run.json"):
            try:
                rc = base.wait(timeout=limit)
            except (subprocess.TimeoutExpired, KeyboardInterrupt) as e:
                # time up, or Ctrl-C / SIGTERM: the base ends the run and writes its log, the
                # metrics of what ran follow (another signal meanwhile stops everything at once)
                interrupted = isinstance(e, KeyboardInterrupt)
                base.send_signal(signal.SIGINT)
                base.wait(timeout=10)
    run = read_fleet_log(out_dir)
    metrics = run_metrics(run, source=TRUTH.name if TRUTH.name in run.messages else ESTIMATE.name)
    rows = [[rid, f"{m['arrival_time_s']:.1f}", f"{m['crosstrack_rms_m'] * 1000:.1f}",
             f"{m['closure_error_m'] * 1000:.0f}", f"{m['mean_speed_mps']:.3f}"] for rid, m in metrics["rovers"].items()]
    print(f"live run of {sc.name}: {len(sc.rovers)} rovers")
    print(format_table(rows, ["rover", "arrival s", "cross-track RMS mm", "closure mm", "speed m/s"]))
    for text in plans_not_taken(run):   # said in the base's log only, else
        print(f"roverbed: live: warning: {text}; the programs' logs: {out_dir / 'logs'}", file=sys.stderr)
    errors = [m["error"] for m in run.messages.get("/planner/error", [])]
    o = Output(out_dir)
    o.add_metrics({"rovers": metrics["rovers"], "fleet": metrics["fleet"], "settling_band_m": metrics["settling_band_m"],
                   "mission": sc.name, "log": "run.mcap", "planner_error": errors[0] if errors else None})
    if rc == PLANNER_FAILED:
        print(f"roverbed: live: {errors[0] if errors else 'the planner failed'}; the rovers were told to stop",
              file=sys.stderr)
        return PLANNER_FAILED
    if interrupted:
        print(f"roverbed: live: interrupted; the run so far in {out_dir}", file=sys.stderr)
        return INTERRUPTED
    return 0
