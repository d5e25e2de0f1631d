"""The fleet's programs: base, rover, world, router, a command sender, and ``live`` (all on one machine).

Each program runs until it is done or gets SIGINT/SIGTERM, then closes its Zenoh session and prints
one line ``roverbed-stats {json}`` (loop steps, missed deadlines, rejected messages).
"""

from __future__ import annotations

import json
import logging
import math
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

log = logging.getLogger(__name__)

__all__ = ["run_base", "run_rover", "run_world", "run_router", "send_command", "live", "free_port", "wait_listening"]


@contextmanager
def _stop_on_signals():
    stop = threading.Event()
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


def _bus(transport):
    from ..fleet.transport import Bus

    try:
        return Bus(transport)
    except Exception as e:  # zenoh raises its own error type for bad endpoints
        raise InputError(f"cannot join the network ({e})") from None


def run_base(mission: str, out: str, transport, *, lead_s: float = 2.0, end_after_s: float | None = None) -> int:
    from ..fleet.base import BaseStation
    from ..sim.scenario import load_scenario

    sc = load_scenario(mission)
    with _stop_on_signals() as stop, _bus(transport) as bus:
        base = BaseStation(bus, sc, out, lead_s=lead_s, end_after_s=end_after_s)
        print(f"base: mission {sc.name}, {len(sc.rovers)} rovers, start at t0 = {base.t0:.3f}"
              f"{' (run adopted)' if base.adopted else ''}; recording in {out}", flush=True)
        why = base.run(stop)
        rejected = bus.rejected
    print(f"base: run ended ({why})", flush=True)
    _stats("base", ended=why, rejected=rejected, max_loop_s=base.max_loop_s)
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
        return FusedPositioning(ExternalPositioning(bus, arg, FixChecks(floor=floor)), robot)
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


def parse_ids(text: str) -> list[int]:
    """Rover ids from "3", "1-50" or "1,4,7-9"."""
    ids: list[int] = []
    try:
        for part in str(text).split(","):
            a, _, b = part.strip().partition("-")
            lo, hi = int(a), int(b) if b else int(a)
            if lo < 0 or hi < lo or hi - lo > 100_000:
                raise ValueError
            ids.extend(range(lo, hi + 1))
    except ValueError:
        raise InputError(f"--id {text}: expected a rover id, a range like 1-50, or a list like 1,4,7-9") from None
    if len(set(ids)) != len(ids):
        raise InputError(f"--id {text}: an id appears twice")
    return ids


def run_rover(rovers: list[int], robot: str, positioning: str, transport, safety, *,
              duration_s: float | None = None, room: str = "default", robot_spec=None) -> int:
    """The rover program for one rover, or several simulated ones (their onboard software batched);
    ``room`` the room whose floor external fixes must lie on; ``robot_spec`` the real robot's driver
    options (:class:`roverbed.schema.driver.P3ATSpec`)."""
    from ..fleet.rover import RoverAgent, warm_up
    from ..igps.room import resolve_room

    _check_driver(robot, "robot")
    _check_driver(positioning, "positioning")
    if positioning == "odometry" and robot == "sim":
        raise InputError("--positioning odometry: a simulated body reports no odometry; use --robot p3at:… "
                         "(or --positioning sim)")
    if len(rovers) > 1 and robot != "sim":
        raise InputError(f"--robot {robot}: one real robot per rover program (give one --id)")
    warm_up()
    with _stop_on_signals() as stop, _bus(transport) as bus:
        robots = [_driver(robot, "robot", bus, r, robot_spec) for r in rovers]
        floor = resolve_room(room).floor
        sensors = [_positioning(positioning, bus, r, rb, floor) for r, rb in zip(rovers, robots)]
        try:
            agent = RoverAgent(bus, rovers, robots, sensors, safety)
            stats = agent.run(stop, duration_s)
        finally:
            for d in robots + sensors:
                d.close()
        rejected = bus.rejected
    _stats("rover", rover=rovers[0] if len(rovers) == 1 else rovers, rejected=rejected, **stats.as_dict())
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


def _arcos_server(world, port0: int, host: str, robot):
    """ARCOS servers for every body of ``world`` (rover k of its ids on ``port0 + k − 1``), each the
    driver of its body."""
    from ..fleet.arcos_server import ArcosServer, Firmware

    firmwares = [Firmware(robot, f"rover{int(r)}") for r in world.ids]
    try:
        server = ArcosServer(firmwares, host, port0)
    except (OSError, ValueError) as e:
        raise InputError(f"--arcos {port0}: {e}") from None
    for rid, fw in zip(world.ids, firmwares):
        world.drive(int(rid), fw)
    return server


def run_world(room_spec: str, transport, *, mission: str | None = None, rovers: int | None = None, seed: int = 1,
              duration_s: float | None = None, arcos_port0: int | None = None, arcos_host: str = "127.0.0.1",
              arcos_type: str = "p3at") -> int:
    """The simulated room; with ``arcos_port0`` every body is an emulated Pioneer of type
    ``arcos_type`` on TCP ``arcos_host`` (rover k on ``arcos_port0 + k − 1``), driven over ARCOS
    instead of by wheel messages."""
    from ..fleet.world import World, WorldConfig
    from ..igps.room import resolve_room
    from ..schema.mission import SensorSpec
    from ..sim.scenario import load_scenario
    from ..vehicles import SkidSteer

    if mission is None and not rovers:
        raise InputError("world: give --mission MISSION.toml (its rovers and start poses) or --rovers N")
    if mission is not None:
        sc = replace(load_scenario(mission), room=resolve_room(room_spec))  # the room named here, not the mission's
        make = partial(World.for_mission, scenario=sc)
    elif rovers:
        make = partial(World, room=resolve_room(room_spec), ids=np.arange(1, rovers + 1), start=_grid(rovers),
                       vehicle=SkidSteer(), config=WorldConfig(sensor=SensorSpec(), seed=seed))
    else:
        raise InputError("world: give --mission MISSION.toml (its rovers and start poses) or --rovers N")
    robot = None if arcos_port0 is None else _arcos_robot(arcos_type)
    with _stop_on_signals() as stop, _bus(transport) as bus:
        world = make(bus)
        server = None if robot is None else _arcos_server(world, arcos_port0, arcos_host, robot)
        print(f"world: {world.ids.size} rovers at {world.config.sensor.rate_hz:g} Hz", flush=True)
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
        rejected = bus.rejected
    _stats("world", rovers=int(world.ids.size), rejected=rejected, **stats.as_dict(), **extra)
    return 0


def run_router(transport, *, duration_s: float | None = None) -> int:
    with _stop_on_signals() as stop, _bus(transport):
        print(f"router: listening on {', '.join(transport.listen) or 'the default endpoints'}", flush=True)
        stop.wait(duration_s)
    return 0


def send_command(action: str, transport, *, rover: int | None = None, repeat: int = 3,
                 wait_s: float = 5.0) -> int:
    """Send ``action`` to one rover or all, once a rover listens (at most ``wait_s``); repeated
    ``repeat`` times 20 ms apart (rovers ignore repeats). Exit code 1 if no rover listened."""
    from ..fleet.messages import Command, key

    with _bus(transport) as bus:
        k = key(bus.fleet, "command") if rover is None else key(bus.fleet, "rover", rover, "command")
        if not bus.wait_for_subscribers(k, wait_s):
            print(f"roverbed: no rover listens on {k} after {wait_s:g} s; {action} not delivered", file=sys.stderr)
            return 1
        for i in range(repeat):
            bus.publish(k, Command(action, time.time(), rover, i + 1))
            time.sleep(0.02)
    print(f"sent {action} to {'every rover' if rover is None else f'rover {rover}'}", flush=True)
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


def _wait_for_rovers(port: int, fleet: str, ids, *, timeout_s: float) -> None:
    """Wait until every rover program heartbeats (they compile their kernels first), so that the run's
    start is not spent waiting for a slow one."""
    from ..fleet.messages import key
    from ..fleet.transport import Bus, TransportConfig

    seen: set[int] = set()
    with Bus(TransportConfig.loopback(port, fleet=fleet)) as bus:
        bus.subscribe(key(fleet, "rover", "*", "heartbeat"), lambda k, m: seen.add(m.rover), expect="heartbeat")
        t_end = time.monotonic() + timeout_s
        while not set(ids) <= seen and time.monotonic() < t_end:
            time.sleep(0.1)
    if not set(ids) <= seen:
        log.warning("rovers %s did not report within %g s; starting anyway", sorted(set(ids) - seen), timeout_s)


def live(mission: str, out: str, *, fleet: str = "live", lead_s: float = 3.0, timeout_s: float | None = None,
         on_link_loss: str = "stop", per_process: int = 1, arcos_port0: int | None = None,
         arcos_positioning: str = "odometry") -> int:
    """Base, world and rover programs (``per_process`` rovers each; 1: one per rover) as processes on
    this machine around a loopback router; waits for the base to end the run, then stops the others
    and writes the metrics.

    With ``arcos_port0`` the world emulates a Pioneer per body (``roverbed world --arcos``) and every
    rover program drives its robot through the real driver path, ``--robot p3at:tcp:127.0.0.1:PORT``,
    positioned by ``arcos_positioning`` ("odometry": the robot's own, as a rover without an iGPS;
    "sim": the world's iGPS)."""
    if per_process < 1:
        raise InputError(f"--per-process must be at least 1, got {per_process}")
    if arcos_port0 is not None:
        if per_process != 1:
            raise InputError("--arcos: one robot per rover program (--per-process 1)")
        if not 1024 <= arcos_port0 <= 65535:
            raise InputError(f"--arcos {arcos_port0}: expected a TCP port in [1024, 65535]")
        if arcos_positioning not in ("odometry", "sim"):
            raise InputError(f"--arcos-positioning {arcos_positioning}: expected odometry or sim")
    from ..analysis.metrics import run_metrics
    from ..fleet.base import read_fleet_log
    from ..igps.room import shipped_room_names
    from ..runlog.schema import ESTIMATE, TRUTH
    from ..sim.scenario import load_scenario

    sc = load_scenario(mission)
    out_dir = Path(out)
    out_dir.mkdir(parents=True, exist_ok=True)
    port = free_port()
    net = ["--fleet", fleet, "--mode", "client", "--connect", f"tcp/127.0.0.1:{port}", "--no-multicast"]
    logs = out_dir / "logs"
    logs.mkdir(exist_ok=True)
    procs: list[subprocess.Popen] = []

    def start(name: str, args: list[str]) -> subprocess.Popen:
        f = open(logs / f"{name}.log", "w")
        p = subprocess.Popen(_cli(*args), stdout=f, stderr=subprocess.STDOUT, start_new_session=True)
        f.close()
        procs.append(p)
        return p

    limit = (timeout_s if timeout_s is not None else sc.duration_s + lead_s + 30.0)
    try:
        start("router", ["router", "--fleet", fleet, "--listen", f"tcp/127.0.0.1:{port}", "--no-multicast"])
        wait_listening(port)
        room = sc.room_spec if sc.room_spec in ("default", *shipped_room_names()) else str(Path(mission).parent / sc.room_spec)
        arcos = [] if arcos_port0 is None else ["--arcos", str(arcos_port0)]
        start("world", ["world", room, "--mission", mission, *arcos, *net])
        ids = [r.id for r in sc.rovers]
        if arcos_port0 is not None:  # the robots answer before their rover programs dial them
            for k in range(len(ids)):
                wait_listening(arcos_port0 + k, timeout_s=60.0)
        for k in range(0, len(ids), per_process):
            group = ids[k:k + per_process]
            name = f"rover-{group[0]}" if len(group) == 1 else f"rovers-{group[0]}-{group[-1]}"
            drivers = (["--robot", "sim", "--positioning", "sim"] if arcos_port0 is None else
                       ["--robot", f"p3at:tcp:127.0.0.1:{arcos_port0 + k}", "--positioning", arcos_positioning])
            start(name, ["rover", "--id", ",".join(str(i) for i in group), *drivers, "--on-link-loss", on_link_loss,
                         *net])
        _wait_for_rovers(port, fleet, ids, timeout_s=60.0)
        base = start("base", ["base", mission, "--out", str(out_dir), "--lead", str(lead_s), *net])
        try:
            base.wait(timeout=limit)
        except subprocess.TimeoutExpired:
            base.send_signal(signal.SIGINT)
            base.wait(timeout=10)
    finally:
        for p in reversed(procs):
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + 10
        for p in procs:
            try:
                p.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
    run = read_fleet_log(out_dir)
    metrics = run_metrics(run, source=TRUTH.name if TRUTH.name in run.messages else ESTIMATE.name)
    rows = [[rid, f"{m['arrival_time_s']:.1f}", f"{m['crosstrack_rms_m'] * 1000:.1f}",
             f"{m['closure_error_m'] * 1000:.0f}", f"{m['mean_speed_mps']:.3f}"] for rid, m in metrics["rovers"].items()]
    print(f"live run of {sc.name}: {len(sc.rovers)} rovers")
    print(format_table(rows, ["rover", "arrival s", "cross-track RMS mm", "closure mm", "speed m/s"]))
    o = Output(out_dir)
    o.add_metrics({"rovers": metrics["rovers"], "fleet": metrics["fleet"], "settling_band_m": metrics["settling_band_m"],
                   "mission": sc.name, "log": "run.mcap"})
    return 0
