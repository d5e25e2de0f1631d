"""Drive a robot open loop and record its odometry: ``roverbed drive`` and the circle test on a robot.

``roverbed drive ROBOT --v V --dv DV --duration S`` opens the robot as ``roverbed rover --robot``
does (:func:`roverbed.experiments.fleet._driver`: the same specs, checked the same way), sends the
wheel command ``(V, ΔV)`` at :data:`RATE_HZ` (a real robot's watchdog stops it when the command
stream stops) for the duration, then stops it and polls until it stands still. Each step it polls
the odometry and the status; every new odometry sample goes to ``DIR/drive.mcap`` on the declared
topic ``/robot/odometry`` (:data:`roverbed.runlog.schema.ROBOT_ODOMETRY`) with the command in force.

Odometry comes over a wire and is checked before it is recorded: a sample must be finite, newer
than the last (the same sample polled twice is not new and is skipped), and no faster than twice
the P3-AT's wheel limit, in what it reports and in how far it moved; anything else is refused and
counted. Nothing here steers on odometry: the drive is open loop.

A fault the robot reports (``status().fault``), or an I/O error from its driver, stops the run:
the robot is stopped, the record keeps everything up to the fault (its last message names the
fault) and the exit code is 1. Ctrl-C stops the robot and keeps the record (exit code 130).

The summary (:func:`summarize_drive`) is computed from the record: the distance as the sum of the
arcs between samples (a segment of constant curvature of chord ``c`` turning ``Δθ`` is
``c · (Δθ/2) / sin(Δθ/2)`` long), the mean speed and turn rate over the commanded duration, the
radius ``V'/|ω|`` and the effective width ``ΔV/ω`` (thesis eq. 2.20, 2.23).

The circle test on a robot (:func:`drive_circles`) drives every ``(V, ΔV)`` pair in turn, long
enough to close a circle, into ``DIR/circle_test.mcap`` (one ``segment`` per run) and fits a circle
to each run's odometry; :func:`roverbed.experiments.control.run_circle_test` reports it as it
reports the simulated test. Odometry measures the robot's own wheel-speed loop (its encoders), not
the ground: the width it identifies is the width of the robot's controller, not the skid-steer
slip the thesis measured with the iGPS (2.3.2). For that, give the circle test a positioning
source (``positioning``: the world's iGPS, or an external source's fixes): each run is then
fitted to the fixes that arrived while its command was in force, past its first second — the
ground's track, as the thesis measured it — and they are written to ``DIR/circle_fixes.csv``
(segment, v_cmd, dv_cmd, t, x, y). A fix is taken if it is usable (``ok``), finite and newer than
the last; the others are counted. Or record the iGPS fixes of a run and fit them with
``roverbed control circle-test --track TRACK.csv --differential DV``.
"""

from __future__ import annotations

import logging
import math
import sys
import time
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from .._output import Output, format_table
from .._validate import InputError
from ..drivers.base import Odometry
from ..runlog import RunLogWriter
from ..runlog.schema import ROBOT_ODOMETRY
from ..vehicles import P3AT, CircleFit, fit_circle
from . import fleet

log = logging.getLogger(__name__)

__all__ = ["RATE_HZ", "MAX_DURATION_S", "WallClock", "CLOCK", "DriveSummary", "open_robot", "check_command",
           "summarize_drive", "run_drive", "circle_duration_s", "drive_circles"]

RATE_HZ = 10.0
"""Commands a second: a steady stream, well inside the P3-AT's 2 s watchdog (thesis 3.1.2)."""
MAX_DURATION_S = 600.0
"""The longest run one command may drive, s."""
FLUSH_S = 1.0
"""The run log is flushed this often (s of odometry): a drive killed half-way keeps all but the last second."""
SETTLE_S = 2.0
"""After the stop, odometry is polled until the robot stands still, at most this long, s."""
STILL_MPS, STILL_RADPS = 1e-3, 1e-3
"""Standing still: reported |v| and |w| below these."""
CIRCLE_SETTLE_S = 1.0
"""The first second of a circle run (the acceleration ramp) is not fitted."""
_SPEED_BOUND = 2.0 * P3AT.max_wheel_speed_mps  # odometry faster than this is refused


class WallClock:
    """The loop's time: ``now()`` epoch seconds and ``sleep(s)``. The loop reads :data:`CLOCK`,
    so a test can run it on simulated time by replacing that object."""

    @staticmethod
    def now() -> float:
        return time.time()

    @staticmethod
    def sleep(seconds: float) -> None:
        time.sleep(seconds)


CLOCK = WallClock()


class _Fault(Exception):
    """The robot cannot be driven on: why."""


def open_robot(spec: str, robot_spec=None):
    """The robot ``spec`` names, opened through :func:`roverbed.experiments.fleet._driver` with the
    driver's settings ``robot_spec`` (:class:`roverbed.schema.driver.P3ATSpec`, None: defaults); a
    simulated body is refused (it reports no odometry)."""
    fleet._check_driver(spec, "robot")
    if spec.partition(":")[0] == "sim":
        raise InputError(f"--robot {spec}: a simulated body reports no odometry, so there is nothing to record; "
                         "use --robot p3at:… (or roverbed world --arcos for an emulated Pioneer)")
    return fleet._driver(spec, "robot", None, 0, robot_spec)


def check_command(v: float, dv: float, duration_s: float) -> tuple[float, float, float]:
    """``(V, ΔV, duration)`` checked: finite, wheel speeds ``V ± ΔV/2`` within the P3-AT's limit,
    the duration in (0, :data:`MAX_DURATION_S`] s."""
    if not (math.isfinite(duration_s) and 0 < duration_s <= MAX_DURATION_S):
        raise InputError(f"--duration: expected seconds in (0, {MAX_DURATION_S:g}], got {duration_s!r}")
    for name, x in (("--v", v), ("--dv", dv)):
        if not math.isfinite(x):
            raise InputError(f"{name}: expected a finite speed in m/s, got {x!r}")
    top = abs(v) + abs(dv) / 2
    if top > P3AT.max_wheel_speed_mps:
        raise InputError(f"--v {v:g} --dv {dv:g}: a wheel would run at {top:g} m/s, beyond the P3-AT's "
                         f"{P3AT.max_wheel_speed_mps:g} m/s (|V| + |ΔV|/2 must not exceed it)")
    return float(v), float(dv), float(duration_s)


class _Recorder:
    """New odometry samples, checked, into the run log; the accepted ones kept for the summary.
    With ``positioning`` (a :class:`~roverbed.drivers.base.Positioning`), its fixes too (module doc)."""

    def __init__(self, writer: RunLogWriter, t0: float, positioning=None):
        self.writer, self.t0, self.positioning = writer, t0, positioning
        self.rows: list[tuple] = []          # (segment, v_cmd, dv_cmd, t, x, y, heading, v, w)
        self.fixes: list[tuple] = []         # (segment, v_cmd, dv_cmd, t, x, y)
        self.fixes_refused: dict[str, int] = {}
        self.refused: dict[str, int] = {}
        self.battery_v = float("nan")
        self._last: Odometry | None = None
        self._sent: list[tuple[float, float, float]] = [(-math.inf, 0.0, 0.0)]   # (when, v, dv), the newest last
        self._flushed = -math.inf

    def sent(self, t: float, v: float, dv: float) -> None:
        """A command sent at ``t``: in force for the samples measured from then on."""
        self._sent = self._sent[-(int(RATE_HZ) * 2):] + [(t, v, dv)]

    def _in_force(self, t: float) -> tuple[float, float]:
        """The command last sent at or before ``t``."""
        for when, v, dv in reversed(self._sent):
            if when <= t:
                return v, dv
        return 0.0, 0.0

    def _refuse(self, why: str) -> None:
        self.refused[why] = self.refused.get(why, 0) + 1
        log.warning("odometry sample refused: %s", why)

    def _check(self, o: Odometry) -> bool:
        values = (o.t, o.x, o.y, o.heading, o.v, o.w)
        if not all(isinstance(x, (int, float)) and math.isfinite(x) for x in values):
            self._refuse("not finite")
            return False
        last = self._last
        if last is not None and o.t <= last.t:
            if o.t < last.t:
                self._refuse("older than the last")
            return False                     # the same sample polled again: not new
        if abs(o.v) > _SPEED_BOUND:
            self._refuse("speed beyond the wheel limit")
            return False
        if last is not None and math.hypot(o.x - last.x, o.y - last.y) > _SPEED_BOUND * (o.t - last.t) + 0.01:
            self._refuse("moved faster than the wheel limit")
            return False
        return True

    def poll(self, robot, segment: int) -> None:
        """Read the robot's status and odometry; record a new sample with the command in force when
        it was measured; :class:`_Fault` on a fault."""
        st = robot.status()
        if math.isfinite(st.battery_v):
            self.battery_v = float(st.battery_v)
        o = robot.odometry()
        if o is not None and self._check(o):
            self._last = o
            v_cmd, dv_cmd = self._in_force(o.t)
            self.rows.append((segment, v_cmd, dv_cmd, o.t, o.x, o.y, o.heading, o.v, o.w))
            self._write(o, segment, v_cmd, dv_cmd, None)
            if o.t >= self._flushed + FLUSH_S:  # a run killed half-way keeps what was flushed
                self.writer.flush()
                self._flushed = o.t
        if self.positioning is not None:
            for f in self.positioning.poll():
                self._take_fix(f, segment)
        if st.fault:
            raise _Fault(str(st.fault))

    def _take_fix(self, f, segment: int) -> None:
        t, p = float(f.t), np.asarray(f.position, dtype=float)
        why = ("not usable" if not f.ok else "not finite" if not (math.isfinite(t) and p.shape[:1] >= (2,)
                                                                   and np.isfinite(p[:2]).all())
               else "older than the last" if self.fixes and t <= self.fixes[-1][3] else None)
        if why is not None:
            self.fixes_refused[why] = self.fixes_refused.get(why, 0) + 1
            return
        self.fixes.append((segment, *self._in_force(t), t, float(p[0]), float(p[1])))

    def fix_track(self, segment: int) -> np.ndarray:
        """The accepted fixes of one segment as (N, 6): segment, v_cmd, dv_cmd, t, x, y."""
        a = np.array(self.fixes, dtype=float).reshape(-1, 6)
        return a[a[:, 0] == segment]

    def _write(self, o: Odometry | None, segment: int, v_cmd: float, dv_cmd: float, fault: str | None) -> None:
        nan = float("nan")
        t, x, y, h, v, w = (o.t - self.t0, o.x, o.y, o.heading, o.v, o.w) if o is not None else (nan,) * 6
        self.writer.write(ROBOT_ODOMETRY, max(CLOCK.now() - self.t0, 0.0), time=t, x=x, y=y, heading=h, v=v, w=w,
                          v_cmd=v_cmd, dv_cmd=dv_cmd, segment=segment, battery_v=self.battery_v, fault=fault)

    def fault(self, why: str, segment: int) -> None:
        """The last message: the robot's last accepted pose and why the run ended."""
        self._write(self._last, segment, 0.0, 0.0, why)
        self.writer.flush()

    def track(self, segment: int | None = None) -> np.ndarray:
        """The accepted samples (of one segment) as (N, 9): segment, v_cmd, dv_cmd, t, x, y, heading, v, w."""
        a = np.array(self.rows, dtype=float).reshape(-1, 9)
        return a if segment is None else a[a[:, 0] == segment]


def _sleep_until(t: float) -> None:
    dt = t - CLOCK.now()
    if dt > 0:
        CLOCK.sleep(dt)


class _Progress:
    """One line of progress on stderr: rewritten in place on a terminal, every 5 s elsewhere."""

    def __init__(self, label: str):
        self.label, self._tty, self._next = label, sys.stderr.isatty(), 0.0

    def show(self, elapsed: float, total: float, rec: _Recorder) -> None:
        if elapsed < self._next:
            return
        self._next = elapsed + (1.0 if self._tty else 5.0)
        last = rec.rows[-1] if rec.rows else None
        pose = (f"x {last[4]:+.3f} y {last[5]:+.3f} m  heading {math.degrees(last[6]):+6.1f}°  v {last[7]:.3f} m/s"
                if last else "no odometry yet")
        line = f"{self.label}: {elapsed:5.1f}/{total:g} s  {pose}  battery {rec.battery_v:.1f} V"
        sys.stderr.write(f"\r{line}   " if self._tty else line + "\n")
        sys.stderr.flush()

    def end(self) -> None:
        if self._tty:
            sys.stderr.write("\n")


def _drive_segment(robot, rec: _Recorder, segment: int, v: float, dv: float, duration_s: float,
                   label: str) -> None:
    """Command ``(v, dv)`` at :data:`RATE_HZ` for ``duration_s``, polling each step; then stop and
    poll until the robot stands still (at most :data:`SETTLE_S`)."""
    progress = _Progress(label)
    start = CLOCK.now()
    steps = int(math.ceil(duration_s * RATE_HZ - 1e-9))
    try:
        for k in range(steps):
            rec.sent(CLOCK.now(), v, dv)
            robot.command(start + k / RATE_HZ, v, dv)
            rec.poll(robot, segment)
            progress.show(CLOCK.now() - start, duration_s, rec)
            _sleep_until(start + min((k + 1) / RATE_HZ, duration_s))
        rec.sent(CLOCK.now(), 0.0, 0.0)
        robot.stop()
        for k in range(int(SETTLE_S * RATE_HZ) + 1):
            _sleep_until(start + duration_s + k / RATE_HZ)
            n = len(rec.rows)
            rec.poll(robot, segment)
            if len(rec.rows) > n and abs(rec.rows[-1][7]) < STILL_MPS and abs(rec.rows[-1][8]) < STILL_RADPS:
                break
    finally:
        progress.end()


@dataclass(frozen=True)
class DriveSummary:
    """What a drive did, from its accepted odometry: ``distance_m`` (the arcs between samples),
    ``mean_speed_mps`` and ``turn_rate_radps`` (signed, counter-clockwise positive) over the
    commanded ``duration_s``, ``radius_m`` = mean speed / |turn rate| (inf: straight),
    ``effective_width_m`` = ΔV / turn rate (eq. 2.20; NaN when ΔV or the turn rate is zero),
    ``samples``."""

    distance_m: float
    mean_speed_mps: float
    turn_rate_radps: float
    radius_m: float
    effective_width_m: float
    duration_s: float
    samples: int


def summarize_drive(t, x, y, heading, dv: float, duration_s: float) -> DriveSummary:
    """The summary of one drive from its odometry samples ``t, x, y, heading`` (N,) (see :class:`DriveSummary`)."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    th = np.unwrap(np.asarray(heading, dtype=float))
    chord = np.hypot(np.diff(x), np.diff(y))
    half = 0.5 * np.diff(th)
    with np.errstate(invalid="ignore", divide="ignore"):
        arc = np.where(np.abs(half) > 1e-9, chord * half / np.sin(half), chord)
    distance = float(arc.sum())
    turned = float(th[-1] - th[0]) if th.size else 0.0
    speed, w = distance / duration_s, turned / duration_s
    radius = speed / abs(w) if w != 0 else math.inf
    width = dv / w if (w != 0 and dv != 0) else math.nan
    return DriveSummary(distance, speed, w, radius, width, duration_s, int(len(np.asarray(t))))


def _ended(robot, rec: _Recorder, segment: int, why: Exception) -> int:
    """Stop the robot after a fault or an interruption; the record keeps its reason. Exit code."""
    _stop_quietly(robot)
    if isinstance(why, KeyboardInterrupt):
        rec.fault("interrupted (Ctrl-C)", segment)
        print("roverbed: drive: interrupted; the robot is stopped and the record kept", file=sys.stderr)
        return 130
    rec.fault(str(why), segment)
    print(f"roverbed: drive: robot fault: {why}; the robot is stopped and the record kept", file=sys.stderr)
    return 1


def _stop_quietly(robot) -> None:
    try:
        robot.stop()
    except OSError as e:
        log.warning("stopping the robot failed: %s", e)


def _print_summary(s: DriveSummary, v: float, dv: float, sent: tuple[float, float], rec: _Recorder,
                   path: Path) -> dict:
    refused = sum(rec.refused.values())
    rows = [("command", f"V = {v:g} m/s, ΔV = {dv:g} m/s for {s.duration_s:g} s")]
    if sent != (v, dv):
        rows.append(("as the robot received it", f"V = {sent[0]:.4g} m/s, ΔV = {sent[1]:.4g} m/s (the protocol's "
                                                  "resolution; the width below uses it)"))
    print(format_table(rows + [
        ("distance", f"{s.distance_m:.4f} m"), ("mean speed", f"{s.mean_speed_mps:.4f} m/s"),
        ("turn rate", f"{s.turn_rate_radps:.4f} rad/s"),
        ("radius", f"{s.radius_m:.4g} m" if math.isfinite(s.radius_m) else "none: no turn"),
        ("effective width ΔV/ω (eq. 2.20)",
         f"{s.effective_width_m:.4f} m" if math.isfinite(s.effective_width_m) else "none: needs ΔV ≠ 0 and a turn"),
        ("battery", f"{rec.battery_v:.1f} V"),
        ("odometry samples", f"{s.samples} recorded, {refused} refused"),
        ("record", str(path)),
    ], ("drive", "value")))
    m = {f.name: getattr(s, f.name) for f in fields(s)}
    m.update(v_cmd_mps=v, dv_cmd_mps=dv, v_sent_mps=sent[0], dv_sent_mps=sent[1], battery_v=rec.battery_v,
             refused=dict(rec.refused))
    return m


def run_drive(robot: str, *, v: float, dv: float, duration_s: float, out: str | None = None,
              robot_spec=None) -> int:
    """``roverbed drive``: drive ``robot`` (a ``--robot`` spec; its driver set up by ``robot_spec``)
    open loop, record its odometry to ``out/drive.mcap`` (default out/drive), print the summary and
    write ``out/metrics.json``. Exit code 0, 1 on a robot fault, 130 on Ctrl-C."""
    v, dv, duration_s = check_command(v, dv, duration_s)
    output = Output(out if out is not None else "out/drive")
    path = output.path("drive.mcap")
    bot = open_robot(robot, robot_spec)
    code = 0
    try:
        with RunLogWriter(path, metadata={"program": "drive", "robot": robot}) as writer:
            rec = _Recorder(writer, CLOCK.now())
            try:
                rec.poll(bot, 0)
                _drive_segment(bot, rec, 0, v, dv, duration_s, "drive")
            except (_Fault, OSError, KeyboardInterrupt) as e:
                code = _ended(bot, rec, 0, e)
    finally:
        _stop_quietly(bot)
        bot.close()
    track = rec.track()
    if len(track) < 2:
        print(f"drive: fewer than 2 odometry samples; nothing to summarise (record: {path})")
        return code or 1
    sent = bot.as_received(v, dv) if hasattr(bot, "as_received") else (v, dv)   # what the wire carries of it
    if dv and abs(sent[1] - dv) > 0.02 * abs(dv):
        log.warning("ΔV = %g m/s reaches the robot as %g m/s (the protocol's resolution)", dv, sent[1])
    # after a fault the run was shorter than commanded: its speeds over the time it drove
    driven = duration_s if code == 0 else min(duration_s, float(track[-1, 3] - track[0, 3]))
    s = summarize_drive(track[:, 3], track[:, 4], track[:, 5], track[:, 6], sent[1], driven)
    output.add_metrics(_print_summary(s, v, dv, sent, rec, path), section="drive")
    return code


def circle_duration_s(dv: float, turns: float) -> float:
    """How long a circle run at ``ΔV`` drives to turn ``turns`` times at 1.5× the thesis's width
    (room for slip, as the simulated test allows)."""
    return turns * 2.0 * math.pi * 1.5 * P3AT.effective_width_m / abs(dv)


def _fit_runs(rec: _Recorder, runs: list[tuple[float, float]], fixes: bool = False) -> CircleFit:
    """A circle fitted to each run's odometry (``fixes``: its positioning's fixes) while its command
    was in force, past the ramp."""
    fits = []
    what = "fixes" if fixes else "odometry samples"
    for i, (v, dv) in enumerate(runs):
        a = rec.fix_track(i) if fixes else rec.track(i)
        a = a[(a[:, 1] == v) & (a[:, 2] == dv)]
        a = a[a[:, 3] >= a[0, 3] + CIRCLE_SETTLE_S] if len(a) else a
        if len(a) < 5:
            raise InputError(f"circle run {i + 1} (V = {v:g}, ΔV = {dv:g}): only {len(a)} {what} to fit")
        fits.append(fit_circle(a[:, 3], a[:, 4], a[:, 5]))
    return CircleFit(*(np.concatenate([getattr(f, k.name) for f in fits]) for k in fields(CircleFit)))


def drive_circles(robot: str, speeds, differentials, *, runs: int, turns: float, out: str | None,
                  robot_spec=None, positioning=None):
    """The circle test's runs on a robot: every (V, ΔV) pair ``runs`` times, each for
    :func:`circle_duration_s`, recorded to ``out/circle_test.mcap`` (default out/circle_test). Returns ``(speed_cmd,
    differential, fit, code)``: the commands of the runs done (R,) as the robot received them, their :class:`CircleFit` (None:
    no run was done) and the exit code (1: a fault stopped the test, 130: Ctrl-C; the runs done
    before are fitted). The fits are of the robot's odometry, or with ``positioning`` (a
    :class:`~roverbed.drivers.base.Positioning`) of its fixes, also written to ``out/circle_fixes.csv``."""
    plan = [(float(v), float(d)) for v in speeds for d in differentials for _ in range(runs)]
    for v, d in plan:
        check_command(v, d, circle_duration_s(d, turns))
    total = sum(circle_duration_s(d, turns) + SETTLE_S for _, d in plan)
    output = Output(out if out is not None else "out/circle_test")
    path = output.path("circle_test.mcap")
    bot = open_robot(robot, robot_spec)
    # the identification uses the commands as the robot received them (RVEL in whole deg/s, ...)
    received = [bot.as_received(v, d) if hasattr(bot, "as_received") else (v, d) for v, d in plan]
    print(f"circle test on {robot}: {len(plan)} runs, about {total / 60:.1f} min of driving; radii up to "
          f"{max(abs(v) * 1.5 * P3AT.effective_width_m / abs(d) for v, d in plan):.2f} m; recording {path}",
          flush=True)
    code, done = 0, 0
    try:
        with RunLogWriter(path, metadata={"program": "circle-test", "robot": robot}) as writer:
            rec = _Recorder(writer, CLOCK.now(), positioning)
            try:
                for i, (v, d) in enumerate(plan):
                    rec.poll(bot, i)
                    _drive_segment(bot, rec, i, v, d, circle_duration_s(d, turns),
                                   f"circle {i + 1}/{len(plan)} V {v:g} ΔV {d:g}")
                    done = i + 1
            except (_Fault, OSError, KeyboardInterrupt) as e:
                code = _ended(bot, rec, done, e)
    finally:
        _stop_quietly(bot)
        bot.close()
    if positioning is not None:
        fixes_path = output.path("circle_fixes.csv")
        with open(fixes_path, "w", encoding="utf-8") as fh:
            fh.write("segment,v_cmd,dv_cmd,t,x,y\n")
            fh.writelines(f"{int(g)},{v!r},{d!r},{t!r},{x!r},{y!r}\n" for g, v, d, t, x, y in rec.fixes)
        refused = ", ".join(f"{n} {why}" for why, n in rec.fixes_refused.items()) or "none refused"
        print(f"circle test: {len(rec.fixes)} fixes ({refused}) in {fixes_path}")
    if done == 0:
        print(f"circle test: no run was completed (record: {path})", file=sys.stderr)
        return np.empty(0), np.empty(0), None, code or 1
    return (np.array([p[0] for p in received[:done]]), np.array([p[1] for p in received[:done]]),
            _fit_runs(rec, plan[:done], fixes=positioning is not None), code)
