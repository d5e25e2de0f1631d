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
        q.set_defaults(func=_cmd_estimator)


def _cmd_estimator(a) -> int:
    from .experiments import estimator
    return getattr(estimator, f"run_{a.estimator_command}")(out=a.out, seed=a.seed)


# ---------------------------------------------------------------------------------------------
# run: the lockstep simulator (thesis 3.2-3.3)

def _add_run(sub) -> None:
    p = sub.add_parser("run", help="simulate a scenario file, record it (run.mcap) and measure it from the log")
    p.add_argument("scenario", metavar="SCENARIO.toml", help="scenario file (see scenarios/)")
    p.add_argument("--out", metavar="DIR", default=None,
                   help="write DIR/run.mcap, DIR/metrics.json and PNG figures")
    p.add_argument("--seed", type=int, default=None, help="override the scenario's seed")
    p.add_argument("--duration", type=float, default=None, help="override the scenario's duration, s")
    p.set_defaults(func=_cmd_run)


def _cmd_run(a) -> int:
    from .experiments import run
    return run.run_scenario(a.scenario, out=a.out, seed=a.seed, duration=a.duration)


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

_REGISTRY: list[Callable] = [_add_igps, _add_estimator, _add_run, _add_demo]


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
