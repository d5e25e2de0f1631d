"""The ``roverbed`` command. Argument parsing lives here and nowhere else.

Every command that measures or reproduces something prints a readable summary and, with
``--out DIR``, writes ``DIR/metrics.json`` and its figures as PNG. Bad input gets one line on
stderr naming the problem and exit code 2.
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Callable, Sequence

from ._validate import InputError

__all__ = ["main"]


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line and exit code 2, as for every other bad input
        raise InputError(f"{self.prog}: {message}")


def _room_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--room", metavar="ROOM.toml", default=None,
                   help="room file (transmitter layout); default: the thesis's room")


def _out_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", metavar="DIR", default=None, help="write DIR/metrics.json and PNG figures")


def _given(**kwargs) -> dict:
    """The options the user gave (None: not given, so the library's default holds)."""
    return {k: v for k, v in kwargs.items() if v is not None}


def _seed_arg(p: argparse.ArgumentParser, default: int = 1) -> None:
    p.add_argument("--seed", type=int, default=default, help=f"random seed (default {default})")


# ---------------------------------------------------------------------------------------------
# igps: the positioning sensor (thesis chapter 1)

def _add_igps(sub) -> None:
    igps = sub.add_parser("igps", help="the indoor positioning sensor (thesis ch. 1)")
    isub = igps.add_subparsers(dest="igps_command", required=True, parser_class=_Parser)

    p = isub.add_parser("scatter", help="stationary scatter of Figure 1-2")
    _room_arg(p), _out_arg(p), _seed_arg(p)
    p.add_argument("--duration", type=float, default=60.0, help="seconds of sampling (default 60)")
    p.add_argument("--at", type=float, nargs=3, metavar=("X", "Y", "Z"), default=None,
                   help="receiver position, m (default: the thesis scatter point of the room)")
    p.set_defaults(func=_cmd_igps_scatter)

    p = isub.add_parser("distance", help="distance test of 1.1.5")
    _room_arg(p), _out_arg(p), _seed_arg(p)
    p.set_defaults(func=_cmd_igps_distance)

    p = isub.add_parser("budget", help="the error budget of Table 1.1 and its linear error")
    _room_arg(p), _out_arg(p)
    p.add_argument("--at", type=float, nargs=3, metavar=("X", "Y", "Z"), default=None,
                   help="receiver position, m (default: the room's scatter point)")
    p.add_argument("--rate", type=float, default=10.0, help="receiver sample rate, Hz (default 10)")
    p.set_defaults(func=_cmd_igps_budget)

    p = isub.add_parser("solve", help="positions from recorded measurements (CSV)")
    p.add_argument("room", metavar="ROOM.toml", help="room file ('default' for the thesis's room)")
    p.add_argument("measurements", metavar="MEASUREMENTS.csv", help="recorded measurements")
    p.add_argument("--output", "-o", metavar="FIXES.csv", default=None, help="write here instead of stdout")
    p.add_argument("--sigma-arcsec", type=float, default=None,
                   help="sweep-angle standard deviation, arcsec (default: from the error budget)")
    p.set_defaults(func=_cmd_igps_solve)

    p = isub.add_parser("simulate", help="simulated receiver measurements as CSV (the solve command's format)")
    _room_arg(p), _seed_arg(p)
    p.add_argument("--at", type=float, nargs=3, metavar=("X", "Y", "Z"), required=True)
    p.add_argument("--rate", type=float, default=5.0)
    p.add_argument("--duration", type=float, default=10.0)
    p.add_argument("--kind", choices=("angles", "timings"), default="angles")
    p.add_argument("--output", "-o", metavar="MEASUREMENTS.csv", required=True)
    p.set_defaults(func=_cmd_igps_simulate)


def _cmd_igps_scatter(a) -> int:
    from .experiments import sensor
    return sensor.run_scatter(room=a.room, out=a.out, seed=a.seed, duration=a.duration, at=a.at)


def _cmd_igps_distance(a) -> int:
    from .experiments import sensor
    return sensor.run_distance(room=a.room, out=a.out, seed=a.seed)


def _cmd_igps_budget(a) -> int:
    from .experiments import sensor
    return sensor.run_budget(room=a.room, out=a.out, at=a.at, rate=a.rate)


def _cmd_igps_solve(a) -> int:
    from .experiments import sensor
    return sensor.run_solve(a.room, a.measurements, output=a.output, sigma_arcsec=a.sigma_arcsec)


def _cmd_igps_simulate(a) -> int:
    from .experiments import sensor
    return sensor.run_simulate(room=a.room, at=a.at, rate=a.rate, duration=a.duration, kind=a.kind,
                               output=a.output, seed=a.seed)


# ---------------------------------------------------------------------------------------------
# estimator: the state estimator (thesis 2.1–2.2, 4.2.2)

_ESTIMATOR_COMMANDS = {
    "bode": "Bode plot of the steady-state estimator (Figure 2-1)",
    "periods": "loop-period histogram of the OS scheduling model (Figure 2-2)",
    "velocity": "estimated vs differenced velocity on a straight line (Figure 2-3)",
    "spikes": "synchronisation spikes, thesis mode beside time-stamped mode (Figure 2-4, eq. 2.13)",
    "delay": "velocity delay on a circle (Figures 2-5/2-6)",
}


def _add_estimator(sub) -> None:
    p = sub.add_parser("estimator", help="the state estimator (thesis 2.1-2.2, 4.2.2)")
    esub = p.add_subparsers(dest="estimator_command", required=True, parser_class=_Parser)
    for name, text in _ESTIMATOR_COMMANDS.items():
        q = esub.add_parser(name, help=text)
        _out_arg(q), _seed_arg(q)
        if name in ("velocity", "spikes", "delay"):
            q.add_argument("--receiver", choices=("gaussian", "igps"), default="gaussian",
                           help="samples: truth + 0.5 mm Gaussian noise (default), or the simulated iGPS "
                                "receiver in the default room")
        q.set_defaults(func=_cmd_estimator)


def _cmd_estimator(a) -> int:
    from .experiments import estimator
    extra = {"receiver": a.receiver} if hasattr(a, "receiver") else {}
    return getattr(estimator, f"run_{a.estimator_command}")(out=a.out, seed=a.seed, **extra)


# ---------------------------------------------------------------------------------------------
# control: the rover's model, heading control and guidance (thesis 2.3.2-2.3.3)

def _program_args(p: argparse.ArgumentParser) -> None:
    """What every fleet program takes: how long to run, and the network."""
    p.add_argument("--duration", type=float, default=None, help="run this long, s (default: until stopped)")
    _net_args(p)


def _design_args(p: argparse.ArgumentParser, *, width: bool) -> None:
    """The heading loop's design: the rover's width and speed (default the P3-AT's), the double pole."""
    if width:
        p.add_argument("--width", type=float, default=None,
                       help="effective width L, m (default the P3-AT's identified 150/257)")
    p.add_argument("--speed", type=float, default=None, help="speed V, m/s (default the P3-AT's nominal 0.25)")
    p.add_argument("--pole", type=float, default=-1.0, help="double closed-loop pole, rad/s (default -1)")


def _add_control(sub) -> None:
    ctl = sub.add_parser("control", help="rover model, identification, heading control, guidance (thesis 2.3)")
    csub = ctl.add_subparsers(dest="control_command", required=True, parser_class=_Parser)

    p = csub.add_parser("circle-test", help="circle tests and the effective width (Figure 2-9)")
    _out_arg(p), _seed_arg(p)
    p.add_argument("--runs", type=int, default=3, help="runs per (V, dV) pair (default 3)")
    p.add_argument("--rate", type=float, default=20.0, help="track sample rate, Hz (default 20)")
    p.add_argument("--noise-mm", type=float, default=0.5, help="position noise, mm (default 0.5)")
    p.add_argument("--model", choices=("slip", "plain", "icr"), default="slip",
                   help="vehicle model (default slip; icr: the lateral-friction ICR model)")
    p.add_argument("--width", type=float, default=None, help="plain model's width, m (default 150/257)")
    p.add_argument("--track", metavar="TRACK.csv", default=None,
                   help="fit one recorded run instead (CSV with columns t, x, y)")
    p.add_argument("--differential", type=float, default=None,
                   help="with --track: the run's commanded dV, m/s, to report its width")
    p.add_argument("--robot", default=None, help="drive the runs on a robot (as 'roverbed rover --robot', e.g. "
                   "p3at:/dev/ttyUSB0) and fit its odometry, recorded to DIR/circle_test.mcap")
    p.add_argument("--speeds", type=float, nargs="+", metavar="V", default=None,
                   help="the commanded speeds V, m/s (default the thesis-like grid of 5)")
    p.add_argument("--differentials", type=float, nargs="+", metavar="DV", default=None,
                   help="the commanded differentials dV, m/s (default the grid of 5)")
    p.add_argument("--turns", type=float, default=1.2, help="with --robot: turns each run drives (default 1.2)")
    p.add_argument("--positioning", default="odometry", help="with --robot: fit the robot's odometry (default), "
                   "sim (the world's iGPS fixes of rover --id) or zenoh:KEY (fixes a bridge publishes on KEY)")
    p.add_argument("--id", type=int, default=1, help="with --positioning sim or zenoh:KEY: the rover whose fixes "
                   "they are (default 1)")
    p.add_argument("--room", default="default", help="with --positioning zenoh:KEY: the room whose floor the "
                   "fixes must lie on (default 'default')")
    _robot_options(p)
    _net_args(p)
    p.set_defaults(func=_cmd_control_circle)

    p = csub.add_parser("root-locus", help="root locus and pole-placement gains (Figure 2-13)")
    _out_arg(p), _design_args(p, width=True)
    p.add_argument("--alpha", type=float, default=0.5, help="PD zero alpha, rad/s (default 0.5)")
    p.set_defaults(func=_cmd_control_root_locus)

    p = csub.add_parser("step", help="closed-loop step and offset responses (Figure 2-14)")
    _out_arg(p), _design_args(p, width=True)
    p.set_defaults(func=_cmd_control_step)

    p = csub.add_parser("width", help="L = 0.4 m against L = 150/257 m (Figures 2-10, 2-11)")
    _out_arg(p), _seed_arg(p), _design_args(p, width=False)
    p.set_defaults(func=_cmd_control_width)

    p = csub.add_parser("guidance", help="proportional vs ground-track guidance on true state")
    _out_arg(p), _seed_arg(p)
    p.add_argument("--duration", type=float, default=90.0, help="seconds of the close-waypoint run (default 90)")
    p.add_argument("--rate", type=float, default=20.0, help="control loop rate, Hz (default 20)")
    p.set_defaults(func=_cmd_control_guidance)


def _cmd_control_circle(a) -> int:
    from .experiments import control
    return control.run_circle_test(out=a.out, seed=a.seed, runs=a.runs, rate_hz=a.rate, noise_mm=a.noise_mm,
                                   model=a.model, width_m=a.width, track=a.track, differential=a.differential,
                                   robot=a.robot, speeds=a.speeds, differentials=a.differentials, turns=a.turns,
                                   robot_spec=_robot_spec(a), positioning=a.positioning,
                                   transport=_transport(a) if a.positioning != "odometry" else None, rover=a.id,
                                   room=a.room)


def _cmd_control_root_locus(a) -> int:
    from .experiments import control
    return control.run_root_locus(out=a.out, alpha=a.alpha, pole=a.pole, **_given(width_m=a.width, speed_mps=a.speed))


def _cmd_control_step(a) -> int:
    from .experiments import control
    return control.run_step(out=a.out, pole=a.pole, **_given(width_m=a.width, speed_mps=a.speed))


def _cmd_control_width(a) -> int:
    from .experiments import control
    return control.run_width(out=a.out, pole=a.pole, seed=a.seed, **_given(speed_mps=a.speed))


def _cmd_control_guidance(a) -> int:
    from .experiments import control
    return control.run_guidance(out=a.out, seed=a.seed, duration_s=a.duration, loop_hz=a.rate)


# ---------------------------------------------------------------------------------------------
# run: the lockstep simulator (thesis 3.2-3.3)

def _add_run(sub) -> None:
    p = sub.add_parser("run", help="simulate a scenario file, record it (run.mcap) and measure it from the log")
    p.add_argument("scenario", metavar="SCENARIO.toml", help="scenario file (see scenarios/)")
    p.add_argument("--out", metavar="DIR", default=None,
                   help="write DIR/run.mcap, DIR/metrics.json and PNG figures")
    p.add_argument("--seed", type=int, default=None, help="override the scenario's seed")
    p.add_argument("--duration", type=float, default=None, help="override the scenario's duration, s")
    p.add_argument("--planner", metavar="MODULE:CLASS", default=None,
                   help="run this planner (module:Class or file.py:Class) instead of the scenario's [planner]")
    p.add_argument("--no-avoidance", action="store_true",
                   help="turn the rovers' collision avoidance off (the scenario's [avoidance] enabled = false)")
    p.add_argument("--ideal-vehicle", action="store_true",
                   help="the P3-AT without its actuation: wheels that take each command at once ([vehicle] "
                        "actuation = \"ideal\")")
    p.set_defaults(func=_cmd_run)


def _cmd_run(a) -> int:
    from .experiments import run
    return run.run_scenario(a.scenario, out=a.out, seed=a.seed, duration=a.duration, planner=a.planner,
                            avoidance=False if a.no_avoidance else None, ideal_vehicle=a.ideal_vehicle)


def _add_sweep(sub) -> None:
    p = sub.add_parser("sweep", help="scenarios x parameter grid x seeds: every cell simulated and measured, one "
                                     "results table, distributions per configuration (resumable)",
                       description="Run every cell of a sweep file (scenarios, seeds, a grid of dotted scenario "
                                   "keys) and write DIR/results.csv, summary.csv and distributions.png. A rerun "
                                   "skips the cells already finished.")
    p.add_argument("spec", metavar="SPEC.toml", help="sweep file (README: Sweeps)")
    p.add_argument("--out", metavar="DIR", required=True, help="where the cells and the results go")
    p.add_argument("--workers", type=int, default=None,
                   help="local worker processes (default: the CPU count; 1: in this process); with --ray local, "
                        "the Ray instance's CPUs")
    p.add_argument("--ray", metavar="ADDRESS", default=None,
                   help="run the cells as Ray tasks: 'local' (a Ray instance on this machine), 'auto' (the running "
                        "cluster) or the cluster's address (needs roverbed[cluster])")
    p.add_argument("--keep-logs", action="store_true", help="keep each cell's run log as DIR/logs/NNNNN.mcap")
    p.add_argument("--fresh", action="store_true",
                   help="discard the cells DIR holds (needed when the spec or its scenarios changed)")
    p.set_defaults(func=_cmd_sweep)


def _cmd_sweep(a) -> int:
    from .experiments import sweep
    r = sweep.run_sweep(a.spec, a.out, workers=a.workers, ray=a.ray, keep_logs=a.keep_logs, fresh=a.fresh,
                        stream=sys.stdout)
    return 1 if r.failed else 0


# ---------------------------------------------------------------------------------------------
# fleet: the testbed as it runs — base station, rovers, simulated world (thesis 3.1.2, 3.3, 4.2.3)

def _net_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("network (Zenoh)")
    g.add_argument("--fleet", default="default", help="fleet name: the testbed's key space (default 'default')")
    g.add_argument("--mode", choices=("peer", "client", "router"), default=None,
                   help="peer (default: finds the others by multicast), client (through a router), router")
    g.add_argument("--listen", action="append", metavar="ENDPOINT", default=[], help="e.g. tcp/0.0.0.0:7447")
    g.add_argument("--connect", action="append", metavar="ENDPOINT", default=[], help="e.g. tcp/192.168.1.10:7447")
    g.add_argument("--no-multicast", action="store_true", help="no multicast scouting: only the endpoints given")
    g.add_argument("--join-timeout", type=float, default=None, metavar="S",
                   help="a client's time to reach its router at the start, trying again meanwhile; then it "
                   "exits with an error (default 10 s; 0: one attempt)")
    g.add_argument("--keys", default=None, metavar="DIR", help="the fleet's keys (made by `roverbed keys init`): "
                   "messages are signed and checked, everything else refused (default: unauthenticated)")
    g.add_argument("--encrypt", action="store_true", help="with --keys: encrypt the plans and states this "
                   "program sends (only the rover and the base can read them)")


def _transport(a, default_mode: str = "peer"):
    from .fleet.transport import TransportConfig
    try:
        return TransportConfig(mode=a.mode or default_mode, listen=tuple(a.listen), connect=tuple(a.connect),
                               multicast=not a.no_multicast, fleet=a.fleet, keys=a.keys,
                               encrypt=a.encrypt, **({} if a.join_timeout is None
                                                     else {"join_timeout_s": a.join_timeout}))
    except ValueError as e:
        raise InputError(str(e)) from None


def _add_fleet(sub) -> None:
    p = sub.add_parser("base", help="base station: dispatch a mission's plans, monitor the rovers, record the run")
    p.add_argument("mission", metavar="MISSION.toml", help="mission file (a scenario file, see scenarios/)")
    p.add_argument("--out", metavar="DIR", default="out/base", help="record DIR/run.mcap (default out/base)")
    p.add_argument("--lead", type=float, default=2.0, help="seconds from dispatch to the start (default 2)")
    p.add_argument("--end-after", type=float, default=None, help="end the run this long after the start, s "
                   "(default: the mission's duration)")
    _planner_arg(p)
    _avoidance_arg(p)
    _view_args(p)
    _net_args(p)
    p.set_defaults(func=_cmd_base)

    p = sub.add_parser("rover", help="the rover program: onboard estimation and control of one rover")
    p.add_argument("--id", required=True, help="the rover's id (as in the mission); for simulated rovers also "
                   "a range or list (1-50, 1,3,5): one program for all, their onboard software batched")
    p.add_argument("--robot", default="sim", help="sim (a body in 'roverbed world'), p3at:PORT (a serial device) "
                   "or p3at:tcp:HOST:PORT (a simulator, a serial-to-Wi-Fi bridge) (default sim)")
    _robot_options(p)
    p.add_argument("--positioning", default="sim", help="sim (the world's iGPS), odometry (the robot's own, "
                   "anchored at the plan's start), or zenoh:KEY (fixes an iGPS or motion-capture bridge publishes "
                   "on KEY as roverbed.fix, with the robot's odometry between them) (default sim)")
    p.add_argument("--room", default="default", help="room file or name whose floor external fixes must lie on "
                   "(default 'default')")
    p.add_argument("--fix-timeout", type=float, default=0.5, help="stop when the fix is lost this long, s")
    p.add_argument("--link-timeout", type=float, default=2.0, help="the base silent this long is a lost link, s")
    p.add_argument("--on-link-loss", choices=("stop", "finish"), default="stop",
                   help="on a lost link: stop, or finish the plan (default stop)")
    _loss_arg(p)
    _program_args(p)
    p.set_defaults(func=_cmd_rover)

    p = sub.add_parser("world", help="a simulated room: rover bodies and the iGPS, serving the rovers' sensors")
    p.add_argument("room", metavar="ROOM.toml", help="room file, or 'default', 'thesis', 'four'")
    p.add_argument("--mission", metavar="MISSION.toml", default=None, help="place the mission's rovers")
    p.add_argument("--rovers", type=int, default=None, help="or N rovers on a grid (ids 1..N)")
    p.add_argument("--arcos", type=int, default=None, metavar="PORT0", help="serve every body as an emulated "
                   "Pioneer (ARCOS over TCP; the k-th rover on PORT0+k-1), driven over ARCOS instead of Zenoh")
    p.add_argument("--arcos-host", default="127.0.0.1", help="the address the ARCOS servers listen on "
                   "(default 127.0.0.1)")
    p.add_argument("--arcos-type", default="p3at", help="the emulated robot type, as its SYNC2 subtype "
                   "(default p3at)")
    p.add_argument("--arcos-charge", type=float, default=1.0, metavar="FRACTION", help="the emulated "
                   "batteries' charge at the start, a fraction of their capacity (default 1: 13.0 V)")
    p.add_argument("--arcos-capacity", type=float, default=21.6, metavar="AH", help="the emulated "
                   "batteries' capacity, Ah (default 21.6: a P3-AT's three 7.2 Ah batteries)")
    p.add_argument("--watchdog", type=float, default=None, metavar="S", help="a body without wheel commands "
                   "this long stops, s (default: 2.5 of the mission's loop periods, at least 0.25 s; 0.25 s "
                   "with --rovers)")
    _seed_arg(p)
    _program_args(p)
    p.set_defaults(func=_cmd_world)

    p = sub.add_parser("router", help="a Zenoh router for routed deployments (as zenohd)")
    _program_args(p)
    p.set_defaults(func=_cmd_router)

    p = sub.add_parser("command", help="send start, stop, estop or release to one rover or all, or a rover a plan "
                       "(goto, plan)")
    csub = p.add_subparsers(dest="action", required=True, parser_class=_Parser)
    for action, text in (("start", "drive on (a stopped rover, or one waiting for its start)"),
                         ("stop", "stop (until a start command)"),
                         ("estop", "emergency stop (latched until a release; a plan does not release it)"),
                         ("release", "release an emergency stop: the rover is then stopped, a start drives on")):
        q = csub.add_parser(action, help=text)
        q.add_argument("--rover", type=int, default=None, help="one rover (default: every rover)")
        _net_args(q)
        q.set_defaults(func=_cmd_command)
    about = ("A plan sent to the rover itself: from where its latest state says it is, starting now, named "
             "manual/<rover>/<ms>; the base does not resend its own plan over it. Refused (exit 1) when no state "
             "of the rover is heard, it knows no position, or it is emergency-stopped (--release), and when it "
             "does not show it holds the plan.")
    q = csub.add_parser("goto", help="drive one rover to a point (a plan sent to it directly)", description=about)
    q.add_argument("x", type=float, metavar="X", help="the point, m")
    q.add_argument("y", type=float, metavar="Y", help="the point, m")
    _plan_args(q)
    q = csub.add_parser("plan", help="drive one rover along waypoints (a plan sent to it directly)",
                        description=about)
    q.add_argument("--waypoints", default=None, metavar='"x,y x,y ..."', help="the waypoints, m")
    q.add_argument("--file", default=None, metavar="PLAN.toml", help="or the waypoints (and a speed) from a TOML "
                   "or JSON file: waypoints = [[x, y], ...], speed = V")
    _plan_args(q)

    p = sub.add_parser("live", help="base, world and rovers as processes on this machine: a live run")
    p.add_argument("mission", metavar="MISSION.toml", help="mission file (a scenario file, see scenarios/)")
    p.add_argument("--out", metavar="DIR", required=True, help="write DIR/run.mcap, DIR/metrics.json, DIR/logs/")
    p.add_argument("--fleet", default="live", help="fleet name (default 'live')")
    p.add_argument("--lead", type=float, default=3.0, help="seconds from dispatch to the start (default 3)")
    p.add_argument("--timeout", type=float, default=None, help="give up after this long, s")
    p.add_argument("--per-process", type=int, default=1, help="rovers per rover program (default 1: one "
                   "process per rover; more: their onboard software batched, for many rovers on a small machine)")
    p.add_argument("--arcos", type=int, default=None, metavar="PORT0", help="the world emulates a Pioneer per body "
                   "on TCP PORT0, PORT0+1, ...; the rovers drive them through the real P3-AT driver")
    p.add_argument("--arcos-positioning", choices=("odometry", "sim"), default="odometry",
                   help="with --arcos: the robots' odometry (default) or the world's iGPS")
    p.add_argument("--encrypt", action="store_true", help="the plans and states encrypted as well as signed "
                   "(the fleet's keys, made in DIR/keys/, always sign and check every message)")
    _planner_arg(p)
    _avoidance_arg(p)
    _loss_arg(p)
    _view_args(p)
    p.set_defaults(func=_cmd_live)

    p = sub.add_parser("view", help="replay a run log in the browser: the live page, with a time slider")
    p.add_argument("log", metavar="LOG.mcap", help="a run log (roverbed run, demo, live)")
    p.add_argument("--port", type=int, default=8765, help="serve on this TCP port (default 8765)")
    p.add_argument("--host", default="127.0.0.1", help="serve on this address (default 127.0.0.1)")
    p.add_argument("--duration", type=float, default=None, help="serve this long, s (default: until interrupted)")
    p.set_defaults(func=_cmd_view)


def _plan_args(q: argparse.ArgumentParser) -> None:
    """The options of ``command goto`` and ``command plan``."""
    q.add_argument("--rover", type=int, required=True, help="the rover")
    q.add_argument("--mission", required=True, metavar="MISSION.toml", help="the mission the rover runs (its "
                   "onboard settings go into the plan; its room bounds the waypoints)")
    q.add_argument("--speed", type=float, default=None, help="speed V, m/s (default: the mission controller's)")
    q.add_argument("--wait", type=float, default=3.0, help="how long to wait for the rover's state, and for it to "
                   "show it holds the plan, s (default 3)")
    q.add_argument("--release", action="store_true", help="send it to an emergency-stopped rover too, then "
                   "release the emergency stop and start the rover")
    _net_args(q)
    q.set_defaults(func=_cmd_command)


def _avoidance_arg(p: argparse.ArgumentParser) -> None:
    g = p.add_mutually_exclusive_group()
    g.add_argument("--avoidance", dest="avoidance", action="store_const", const=True, default=None,
                   help="the rovers' collision avoidance on (default: the mission's [avoidance]; on for more "
                   "than one rover)")
    g.add_argument("--no-avoidance", dest="avoidance", action="store_const", const=False,
                   help="the rovers' collision avoidance off")


def _loss_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--neighbour-loss", type=float, default=0.0, metavar="FRACTION", help="drop this fraction of "
                   "the neighbours' states relayed for collision avoidance, at random (fault injection; default 0)")


def _view_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--view", type=int, default=None, metavar="PORT", help="serve the live page on this TCP port: "
                   "the room, the rovers, their plans and states, start/stop/e-stop buttons (its URL printed)")
    p.add_argument("--view-host", default="127.0.0.1", metavar="ADDRESS", help="with --view: serve on this "
                   "address (default 127.0.0.1; the page's commands need the printed URL's token)")
    p.add_argument("--foxglove", type=int, default=None, metavar="PORT", help="publish the fleet (room, plans, "
                   "rovers) on a Foxglove WebSocket on this port, for the Foxglove app (needs foxglove-sdk)")


def _planner_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--planner", default=None, metavar="module:Class", help="a planner run at the base "
                   "(roverbed.planning.Planner; 'file.py:Class' for a file) instead of the mission's [planner]; "
                   "if it fails, the rovers are stopped and the program exits 1")


def _cmd_base(a) -> int:
    from .experiments import fleet
    return fleet.run_base(a.mission, a.out, _transport(a), lead_s=a.lead, end_after_s=a.end_after,
                          planner=a.planner, avoidance=a.avoidance, view_port=a.view, view_host=a.view_host,
                          foxglove_port=a.foxglove)


def _cmd_rover(a) -> int:
    from .experiments import fleet
    from .fleet.safety import SafetyConfig
    try:
        safety = SafetyConfig(a.fix_timeout, a.link_timeout, a.on_link_loss)
    except ValueError as e:
        raise InputError(str(e)) from None
    return fleet.run_rover(fleet.parse_ids(a.id), a.robot, a.positioning, _transport(a), safety,
                           duration_s=a.duration, room=a.room, robot_spec=_robot_spec(a),
                           neighbour_loss=a.neighbour_loss)


def _robot_options(p: argparse.ArgumentParser) -> None:
    """A real robot's driver options (``_robot_spec`` turns them into the driver's settings)."""
    p.add_argument("--robot-type", default=None, help="the robot's type (p3at, p3at-sh, p3dx, ...) instead of the "
                   "one it names when connecting")
    p.add_argument("--robot-width", type=float, default=None, help="width turning a wheel-speed difference into "
                   "the robot's turn rate, m (default: the controller's design width 150/257 m)")
    p.add_argument("--robot-drive", choices=("vel_rvel", "vel2"), default="vel_rvel",
                   help="VEL + RVEL, or VEL2 (each wheel) (default vel_rvel)")
    p.add_argument("--robot-connect-timeout", type=float, default=None, metavar="S",
                   help="give up connecting to the robot after S seconds (default 15)")


def _robot_spec(a):
    """The real robot's driver options from a subcommand's (``rover``, ``drive``, ``circle-test``),
    checked by the schema."""
    from .schema import convert
    from .schema.driver import P3ATSpec

    given = {"robot_type": a.robot_type, "width_m": a.robot_width, "drive": a.robot_drive,
             "connect_timeout_s": a.robot_connect_timeout}
    return convert({k: v for k, v in given.items() if v is not None}, P3ATSpec, "--robot options",
                   labels=None)


def _cmd_world(a) -> int:
    from .experiments import fleet
    return fleet.run_world(a.room, _transport(a), mission=a.mission, rovers=a.rovers, seed=a.seed,
                           duration_s=a.duration, arcos_port0=a.arcos, arcos_host=a.arcos_host,
                           arcos_type=a.arcos_type, watchdog_s=a.watchdog,
                           arcos_charge=a.arcos_charge, arcos_capacity_ah=a.arcos_capacity)


def _cmd_router(a) -> int:
    from .experiments import fleet
    return fleet.run_router(_transport(a, "router"), duration_s=a.duration)


def _cmd_command(a) -> int:
    from .experiments import fleet
    if a.action not in ("goto", "plan"):
        return fleet.send_command(a.action, _transport(a), rover=a.rover)
    if not 0 < a.wait <= 600:
        raise InputError(f"--wait {a.wait:g}: expected a time in (0, 600] s")
    speed = a.speed
    if a.action == "goto":
        waypoints = [[a.x, a.y]]
    elif (a.waypoints is None) == (a.file is None):
        raise InputError('command plan: give --waypoints "x,y x,y ..." or --file PLAN.toml (one of them)')
    elif a.file is not None:
        waypoints, file_speed = fleet.read_plan_file(a.file)
        speed = file_speed if speed is None else speed
    else:
        waypoints = fleet.parse_waypoints(a.waypoints)
    return fleet.send_plan(_transport(a), a.rover, waypoints, mission=a.mission, speed=speed, wait_s=a.wait,
                           release=a.release)


def _cmd_live(a) -> int:
    from .experiments import fleet
    return fleet.live(a.mission, a.out, fleet=a.fleet, lead_s=a.lead, timeout_s=a.timeout,
                      per_process=a.per_process, arcos_port0=a.arcos, arcos_positioning=a.arcos_positioning,
                      planner=a.planner, encrypt=a.encrypt, avoidance=a.avoidance, neighbour_loss=a.neighbour_loss,
                      view_port=a.view, view_host=a.view_host, foxglove_port=a.foxglove)


def _cmd_view(a) -> int:
    from .experiments import fleet
    return fleet.view_log(a.log, port=a.port, host=a.host, duration_s=a.duration)


# ---------------------------------------------------------------------------------------------
# drive: a robot open loop, its odometry recorded

def _add_keys(sub) -> None:
    p = sub.add_parser("keys", help="the fleet's keys: only their holders may command, drive or report")
    ksub = p.add_subparsers(dest="keys_action", required=True, parser_class=_Parser)
    q = ksub.add_parser("init", help="make a fleet's keys in DIR: fleet.toml (public) and one secret key file "
                        "per program (base.key, world.key, positioning.key, rover-ID.key)")
    q.add_argument("dir", metavar="DIR")
    q.add_argument("--fleet", default="default", help="the fleet's name (default 'default')")
    q.add_argument("--rovers", required=True, metavar="IDS", help="the rovers' ids: 1-8, 1,3,5")
    q.add_argument("--force", action="store_true", help="overwrite the keys in DIR")
    q.set_defaults(func=_cmd_keys)
    q = ksub.add_parser("add", help="keys for more rovers of the fleet whose keys are in DIR")
    q.add_argument("dir", metavar="DIR")
    q.add_argument("--rovers", required=True, metavar="IDS", help="the rovers' ids: 9-12")
    q.add_argument("--force", action="store_true", help="overwrite these rovers' key files")
    q.set_defaults(func=_cmd_keys)


def _cmd_keys(a) -> int:
    from .experiments import fleet
    return fleet.make_keys(a.keys_action, a.dir, fleet.parse_ids(a.rovers, "--rovers"), fleet=getattr(a, "fleet", None),
                           force=a.force)


def _add_drive(sub) -> None:
    p = sub.add_parser("drive", help="drive a robot open loop at (V, dV) and record its odometry (drive.mcap)")
    p.add_argument("robot", metavar="ROBOT", help="the robot, as 'roverbed rover --robot' names it "
                   "(e.g. p3at:/dev/ttyUSB0); a simulated body has no odometry and is refused")
    p.add_argument("--v", type=float, required=True, help="speed V, m/s")
    p.add_argument("--dv", type=float, default=0.0, help="differential dV = V_right - V_left, m/s (default 0)")
    p.add_argument("--duration", type=float, required=True, help="seconds of driving (at most 600)")
    p.add_argument("--out", metavar="DIR", default=None,
                   help="write DIR/drive.mcap and DIR/metrics.json (default out/drive)")
    _robot_options(p)
    p.set_defaults(func=_cmd_drive)


def _cmd_drive(a) -> int:
    from .experiments import drive
    return drive.run_drive(a.robot, v=a.v, dv=a.dv, duration_s=a.duration, out=a.out, robot_spec=_robot_spec(a))


# ---------------------------------------------------------------------------------------------
# report: from run logs

def _add_report(sub) -> None:
    p = sub.add_parser("report", help="metrics, figures and report.html from recorded run logs")
    p.add_argument("logs", nargs="+", metavar="LOG.mcap", help="run logs (roverbed run, demo, live)")
    _out_arg(p)
    p.set_defaults(func=_cmd_report)


def _cmd_report(a) -> int:
    from .experiments import report
    return report.run_report(a.logs, out=a.out)

# calibration: locate the transmitters by bundle adjustment (thesis 1.1.2)

def _add_calibration(sub) -> None:
    p = sub.add_parser("calibrate", help="locate the transmitters from calibration observations (thesis 1.1.2)",
                       description="Solve OBSERVATIONS.csv for the transmitter poses (writes DIR/room.toml, "
                                   "metrics.json, residuals.csv, plots), or with --simulate ROOM.toml write "
                                   "DIR/observations.csv and DIR/truth.toml from a simulated room.")
    p.add_argument("observations", nargs="?", metavar="OBSERVATIONS.csv", help="calibration observations (CSV)")
    p.add_argument("--scale-bar", type=float, metavar="METRES", default=None,
                   help="length of the scale bar (its two points have role 'bar'); with --simulate, default 1")
    p.add_argument("--survey", metavar="SURVEY.csv", default=None,
                   help="known coordinates of some points (point,x_m,y_m,z_m): solve in their frame")
    p.add_argument("--template", metavar="ROOM.toml", default=None,
                   help="fan parameters and spin rates by transmitter id (poses ignored); default: --truth if "
                        "given, else the thesis's room")
    p.add_argument("--truth", metavar="ROOM.toml", default=None, help="report the errors against this true room")
    p.add_argument("--sigma-arcsec", type=float, default=3.0,
                   help="sweep-angle standard deviation, arcsec (default 3, Table 1.1)")
    p.add_argument("--name", default=None, help="name of the solved room (default: the file's stem)")
    p.add_argument("--no-robust", dest="robust", action="store_false",
                   help="plain least squares: keep every observation")
    p.add_argument("--simulate", metavar="ROOM.toml", default=None,
                   help="simulate observations from this room ('default' for the thesis's room) instead of solving")
    p.add_argument("--points", type=int, default=20, help="with --simulate: number of points (default 20)")
    p.add_argument("--noise", type=float, metavar="ARCSEC", default=1.0,
                   help="with --simulate: sweep-angle noise, arcsec (default 1)")
    p.add_argument("--bad-rays", type=int, default=0, help="with --simulate: observations given a gross error")
    _out_arg(p), _seed_arg(p)
    p.set_defaults(func=_cmd_calibrate)


def _cmd_calibrate(a) -> int:
    from .experiments import calibration
    if a.simulate is not None:
        if a.observations is not None:
            raise InputError("calibrate: give OBSERVATIONS.csv or --simulate ROOM.toml, not both")
        return calibration.run_simulate(a.simulate, points=a.points, noise_arcsec=a.noise, out=a.out,
                                        scale_bar=a.scale_bar, bad_rays=a.bad_rays, seed=a.seed)
    if a.observations is None:
        raise InputError("calibrate: give OBSERVATIONS.csv (or --simulate ROOM.toml)")
    return calibration.run_calibrate(a.observations, out=a.out, scale_bar=a.scale_bar, survey=a.survey,
                                     template=a.template, truth=a.truth, sigma_arcsec=a.sigma_arcsec, name=a.name,
                                     robust=a.robust)


# ---------------------------------------------------------------------------------------------
# demo: the main job

def _add_demo(sub) -> None:
    p = sub.add_parser("demo", help="run the thesis's experiments and write a report")
    _out_arg(p), _seed_arg(p)
    p.set_defaults(func=_cmd_demo)


def _cmd_demo(a) -> int:
    from .experiments import demo
    return demo.run_demo(out=a.out, seed=a.seed)


# ---------------------------------------------------------------------------------------------

def _add_schema(sub) -> None:
    p = sub.add_parser("schema", help="the reference of every field a mission file, a room file or a message holds")
    p.add_argument("what", nargs="?", choices=("mission", "room", "messages", "driver"), default="mission",
                   help="mission and scenario files (default), room files, the fleet's messages, or the real "
                        "robot's driver options")
    p.set_defaults(func=_cmd_schema)


def _cmd_schema(a) -> int:
    from .schema import reference_of

    print(reference_of(a.what))
    return 0


_REGISTRY: list[Callable] = [_add_igps, _add_calibration, _add_estimator, _add_control, _add_run, _add_sweep,
                             _add_report, _add_fleet, _add_keys, _add_drive, _add_demo, _add_schema]


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="roverbed", description="roverbed: an indoor multi-vehicle testbed (iGPS, estimation, "
                                                  "control, simulation, fleet)")
    parser.add_argument("-v", "--verbose", action="store_true", help="log progress details")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for add in _REGISTRY:
        add(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit code (tests call it in-process)."""
    try:
        args = build_parser().parse_args(argv)
        logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                            format="%(levelname)s %(name)s: %(message)s")
        return int(args.func(args) or 0)
    except InputError as e:
        print(f"roverbed: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("roverbed: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
