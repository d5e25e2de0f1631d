"""Fault injection benchmark: the fleet's real programs in network namespaces (root only).

Every program runs in a namespace of its own (``roverbed.experiments.netlab``): the router in one,
the world, the base and each rover program in theirs, each linked to the router's. The faults:
losses and delay on the rovers' links (their Wi-Fi; the base's and the world's links are clean),
one rover's link down and back, the router killed and restarted, kill -9 of the base, the world
or a rover program. What is measured comes from the messages an observer in the router's
namespace recorded (the rovers' own states and time stamps, the world's true poses) and the
base's log — not from the programs' own claims.

Parts (``--only``):

overrun     the final stop at the plan's end: how far past its last waypoint each body comes to
            rest, and how long after the rover said it finished, clean and at 10 % / 30 % loss
estop       e-stop latency (``roverbed command estop`` at the base → each rover's e-stop time)
            and the time until every body stands still, clean, 10 % and 30 % loss, 100 ms delay.
            Target: ≤ 100 ms at 10 % loss.
partition   one rover's link down for 3 s: when it stops (its state's reason, time), how far its
            body coasts, how long after the heal it drives again, that it finishes; with the
            default timeouts (the simulated fix is lost first) and with the fix timeout above the
            link timeout ("link lost")
router      the router killed (kill -9) and restarted 2 s later: the rovers stop, and drive on
kills       kill -9 of a rover program (how far its body coasts; it rejoins), of the world, of
            the base (restarted on its run)
complete    log completeness: the states in the base's log / the states that crossed the router
            / the states the rovers sent, clean and at 10 % / 30 % loss
join        a client joining the router over a lossy link (10 % / 30 % each way, the TCP tuned):
            how many joins fail and how long they take, with one attempt (``--join-timeout 0``,
            Zenoh's default for a client) and with the default (trying again for 10 s)

Usage: sudo python bench/bench_faults.py [--only overrun estop ...] [--runs N] [--programs-from SRC]
(``--programs-from /path/to/checkout/src`` runs another revision's programs in the same lab.)
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from roverbed.experiments.netlab import Lab, LabFleet, lab_unavailable

SPEED = 0.25
CONDITIONS: list[str] = []  # --estop-conditions: only these rows of the e-stop part
MISSION = """name = "{name}"
duration_s = {duration}
seed = {seed}
room = "default"
[sensor]
rate_hz = 20.0
[estimator]
mode = "timestamped"
accel_psd = 0.5
[controller]
law = "ground_track"
speed_mps = 0.25
design_width_m = 0.58366
design_poles = [-1.5, -1.5]
max_intercept_deg = 45.0
acceptance_radius_m = 0.0
[vehicle]
model = "slip"
disturbance = false
"""


def write_mission(path: Path, legs, *, name="faults", duration=60.0, seed=1) -> Path:
    """One rover per leg ((x0, y0), (x1, y1)), heading along it."""
    text = MISSION.format(name=name, duration=duration, seed=seed)
    for i, ((x0, y0), (x1, y1)) in enumerate(legs, start=1):
        h = np.degrees(np.arctan2(y1 - y0, x1 - x0))
        text += f"[[rover]]\nid = {i}\nstart = [{x0}, {y0}, {h:.3f}]\nwaypoints = [[{x1}, {y1}]]\n"
    path.write_text(text)
    return path


def _stats(text: str) -> list[dict]:
    return [json.loads(m) for m in re.findall(r"roverbed-stats (\{.*\})", text)]


def truth_tracks(records, t_from: float = -np.inf) -> dict[int, np.ndarray]:
    """Per rover, its true track (N, 3) t, x, y from the observer's truth records."""
    rows: dict[int, list] = {}
    for r in records:
        m = r["m"]
        if m["t"] < t_from:
            continue
        for rid, pose in zip(m["rovers"], m["pose"]):
            rows.setdefault(int(rid), []).append((m["t"], pose[0], pose[1]))
    return {k: np.array(sorted(v)) for k, v in rows.items()}


def stopped_at(track: np.ndarray, after: float, tol_m: float = 1e-4) -> float:
    """The time (s) of the last truth sample after ``after`` at which the body still moved (it stood
    still from then on); ``after`` if it did not move after it."""
    sel = track[track[:, 0] >= after]
    if len(sel) < 2:
        return np.nan
    step = np.hypot(np.diff(sel[:, 1]), np.diff(sel[:, 2]))
    moving = np.flatnonzero(step > tol_m)
    return float(sel[moving[-1] + 1, 0]) if moving.size else float(after)


def states(records, rid: int | None = None) -> list[dict]:
    return [r["m"] for r in records if r["kind"] == "state" and (rid is None or r["m"]["rover"] == rid)]


def first(sts, cond) -> dict | None:
    return next((s for s in sts if cond(s)), None)


def pct(x, q) -> float:
    x = np.asarray([v for v in x if np.isfinite(v)])
    return float(np.percentile(x, q)) if x.size else float("nan")


class Bench:
    """One lab with its router and observer for a whole part; fleets of world, rovers and base started
    and stopped in it, run after run."""

    def __init__(self, tmp: Path, programs_from: str | None, n_rovers: int):
        self.tmp, self.n = tmp, n_rovers
        self.lab = Lab(tmp / "lab")
        self.programs_from = programs_from
        self.run_no = 0
        self.fleet: LabFleet | None = None

    def new_fleet(self, mission: Path, *, rover_args=(), loss: float = 0.0, delay_s: float = 0.0, n: int | None = None,
                  per_rover: dict | None = None) -> LabFleet:
        """World and rover programs of ``mission`` (``n`` rovers), the rovers' links impaired."""
        n = self.n if n is None else n
        self.run_no += 1
        out = self.tmp / f"run{self.run_no:02d}"
        if self.fleet is None:
            self.fleet = LabFleet(self.lab, mission, out, programs_from=self.programs_from)
            self.fleet.start_router()
        f = self.fleet
        f.mission, f.out_dir = str(mission), out
        out.mkdir(parents=True, exist_ok=True)
        for rid in range(1, n + 1):
            self.lab.impair(f"rover-{rid}", loss=loss, delay_s=delay_s)
        f.start_world(name="world")
        for rid in range(1, n + 1):
            f.start_rover(rid, *rover_args, *(per_rover or {}).get(rid, ()))
        f.wait_ready(range(1, n + 1))
        return f

    def end_fleet(self) -> dict[str, list[dict]]:
        """Stop the fleet's programs (SIGTERM); their stats lines, by program."""
        f = self.fleet
        names = [n for n in f.procs if n not in ("router", "observer")]
        for name in names:
            if f.procs[name].poll() is None:
                f.kill(name, signal.SIGTERM)
        out = {name: _stats(f.output(name)) for name in names}
        for name in names:
            del f.procs[name]
        return out

    def close(self) -> None:
        self.lab.close()


def _wait(cond, timeout_s: float, step: float = 0.1) -> bool:
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if cond():
            return True
        time.sleep(step)
    return bool(cond())


def _end(base, timeout_s: float) -> bool:
    """Wait for the base to end its run; interrupt it after ``timeout_s`` (False then)."""
    try:
        base.wait(timeout=timeout_s)
        return True
    except subprocess.TimeoutExpired:
        os.killpg(base.pid, signal.SIGINT)
        base.wait(timeout=20)
        return False


def _t0(out: Path, timeout_s: float = 30.0) -> float:
    assert _wait(lambda: (out / "run.json").exists(), timeout_s), f"no run.json in {out}"
    return json.loads((out / "run.json").read_text())["t0"]


def _rest(track: np.ndarray, waypoint) -> float:
    return float(np.hypot(track[-1, 1] - waypoint[0], track[-1, 2] - waypoint[1]))


def _fin(fin: dict | None, track, waypoint) -> str:
    return "no" if fin is None else f"yes, at rest {_rest(track, waypoint) * 1e3:.0f} mm from its waypoint"


def _coast(track: np.ndarray, t: float, until: float = np.inf) -> tuple[float, float]:
    """(s, m) how long and how far a body moved after ``t`` (and before ``until``)."""
    sel = track[track[:, 0] < until]
    before = sel[sel[:, 0] <= t]
    if not len(before) or len(sel) < 2:
        return np.nan, np.nan
    return stopped_at(sel, t) - t, float(np.hypot(*(sel[-1, 1:] - before[-1, 1:])))


def _dt(st: dict | None, t: float) -> str:
    """How long after ``t`` the state ``st`` was stamped, or — for none."""
    return "—" if st is None else f"{st['t'] - t:.2f} s"


def fmt(x, scale=1.0, nd=0) -> str:
    x = np.asarray([v for v in x if v is not None and np.isfinite(v)], dtype=float) * scale
    if not x.size:
        return "—"
    return f"{np.percentile(x, 50):.{nd}f} / {np.percentile(x, 90):.{nd}f} / {x.max():.{nd}f}"


def part_overrun(b: Bench, runs: int):
    """The final stop: each rover drives one 2 m leg; its body's rest past the last waypoint."""
    legs = [((2.0, 2.0 + 1.0 * i), (4.0, 2.0 + 1.0 * i)) for i in range(b.n)]
    mission = write_mission(b.tmp / "overrun.toml", legs, duration=40.0)
    yield from ["final-waypoint overrun (rest position past the waypoint along the leg; stop delay: the body's last",
             "movement after the rover's first 'finished' state), p50 / p90 / max",
             "  loss   finishes   overrun mm              stop delay ms        stops later than 0.3 s"]
    for loss in (0.0, 0.1, 0.3):
        over, delay = [], []
        for _ in range(runs):
            f = b.new_fleet(mission, loss=loss)
            t_begin = time.time()
            base = f.start_base(f.out_dir / "log", "--lead", "1")
            _end(base, 90)
            time.sleep(1.5)  # the bodies come to rest
            recs = [r for r in f.records() if r["rx"] >= t_begin]
            tracks = truth_tracks([r for r in recs if r["kind"] == "truth"])
            for rid, (a, z) in enumerate(legs, start=1):
                fin = first(states(recs, rid), lambda s: s["mode"] == "finished")
                tr = tracks.get(rid)
                if fin is None or tr is None:
                    continue
                u = np.subtract(z, a) / np.hypot(*np.subtract(z, a))
                over.append(float(np.dot(tr[-1, 1:] - np.asarray(z), u)))
                delay.append(stopped_at(tr, fin["t"]) - fin["t"])
            b.end_fleet()
        late = int(np.sum(np.array(delay) > 0.3))
        yield (f"  {100 * loss:3.0f} %  {len(over):4d}/{runs * b.n:<4d}  {fmt(over, 1e3, 1):22s}  "
                     f"{fmt(delay, 1e3):20s} {late}")


def _release(f: LabFleet) -> None:
    """Before the next trial: an explicit release where the programs have one (a plan clears the
    e-stop where they do not)."""
    from roverbed.fleet.messages import ACTIONS

    if "release" in ACTIONS:
        f.command("release")


def part_estop(b: Bench, runs: int):
    """E-stop latency: ``roverbed command estop`` from the base's namespace while every rover drives."""
    legs = [((2.0, 2.0 + 1.0 * i), (14.0, 2.0 + 1.0 * i)) for i in range(b.n)]
    mission = write_mission(b.tmp / "estop.toml", legs, duration=120.0)
    yield from ["e-stop: `roverbed command estop` at the base -> each rover's e-stop time (its own clock) and its body",
             "standing still (the world's truth), p50 / p90 / max over trials x rovers; target <= 100 ms at 10 % loss",
             "(TCP tuned: every link's routes with rto_min 20 ms, net.ipv4.tcp_thin_linear_timeouts = 1)",
             "  rover links            e-stops    latency ms             standstill ms          target"]
    for label, loss, delay, tuned in (("clean", 0.0, 0.0, False), ("10 % loss", 0.1, 0.0, False),
                                      ("30 % loss", 0.3, 0.0, False), ("100 ms delay", 0.0, 0.1, False),
                                      ("10 % loss, TCP tuned", 0.1, 0.0, True), ("30 % loss, TCP tuned", 0.3, 0.0, True)):
        if CONDITIONS and label not in CONDITIONS:
            continue
        if tuned:
            b.lab.tune_tcp(rto_min_ms=20, thin_linear_timeouts=True)
        f = b.new_fleet(mission, loss=loss, delay_s=delay)
        lat, still, got = [], [], 0
        for k in range(runs):
            if k:
                _release(f)
            out = f.out_dir / f"log{k}"
            t_begin = time.time()
            base = f.start_base(out, "--lead", "1", name=f"base{k}")
            t0 = _t0(out)
            time.sleep(max(0.0, t0 + 2.5 - time.time()))  # every rover driving
            f.command("estop")
            _wait(lambda: {s["rover"] for s in states([r for r in f.records("state") if r["rx"] >= t_begin])
                           if s["mode"] == "estopped"} >= set(range(1, b.n + 1)), 15.0)
            time.sleep(1.0)
            _end(base, 30)
            recs = [r for r in f.records() if r["rx"] >= t_begin]
            sent = [r["m"] for r in recs if r["kind"] == "command" and r["m"]["action"] == "estop"]
            if not sent:
                continue
            t_sent = min(m["t"] for m in sent)
            tracks = truth_tracks([r for r in recs if r["kind"] == "truth"], t_sent - 1.0)
            for rid in range(1, b.n + 1):
                st = first(states(recs, rid), lambda s: s["mode"] == "estopped" and s["estop_t"] is not None
                           and s["estop_t"] >= t_sent - 0.05)  # this trial's (the last one's is latched until its plan)
                lat.append(np.nan if st is None else st["estop_t"] - t_sent)
                got += st is not None
                if rid in tracks:
                    still.append(stopped_at(tracks[rid], t_sent) - t_sent)
        b.end_fleet()
        yield (f"  {label:22s} {got:3d}/{runs * b.n:<4d}  {fmt(lat, 1e3, 1):22s} {fmt(still, 1e3):22s} "
                     f"{'met' if label.startswith('10 % loss') and got == runs * b.n and pct(lat, 100) <= 0.1 else ''}")


def part_partition(b: Bench, runs: int):
    """Rover 1's link down for 3 s while it drives, then up; rover 2 drives on beside it."""
    legs = [((2.0, 2.0), (8.0, 2.0)), ((2.0, 3.5), (8.0, 3.5))]
    mission = write_mission(b.tmp / "partition.toml", legs, duration=80.0)
    yield from ["partition: rover 1's link down 3 s after the start, for 3 s (its rover program cut from the base",
             "and the world: its wheels and its simulated fix are on the network too)",
             "  timeouts                      stopped after  reason       body coasted    runs again after heal"
             "  finished (rest mm)"]
    for label, extra, tuned in (("default (fix 0.5 s, link 2 s)", (), False),
                                ("fix 3 s, link 1 s", ("--fix-timeout", "3", "--link-timeout", "1"), False),
                                ("fix 3 s, link 1 s, TCP tuned", ("--fix-timeout", "3", "--link-timeout", "1"), True)):
        if tuned:
            b.lab.tune_tcp(rto_min_ms=20, thin_linear_timeouts=True)
        for _ in range(runs):
            f = b.new_fleet(mission, n=2, per_rover={1: extra})
            t_begin = time.time()
            out = f.out_dir / "log"
            base = f.start_base(out, "--lead", "1")
            t0 = _t0(out)
            time.sleep(max(0.0, t0 + 3.0 - time.time()))
            t_cut = time.time()
            b.lab.down("rover-1")
            time.sleep(3.0)
            t_heal = time.time()
            b.lab.up("rover-1")
            _end(base, 60)
            time.sleep(1.0)
            recs = [r for r in f.records() if r["rx"] >= t_begin]
            sts = states(recs, 1)
            stop = first(sts, lambda s: s["t"] >= t_cut and s["mode"] == "stopped")
            again = first(sts, lambda s: s["t"] >= t_heal and s["mode"] == "running")
            fin = first(sts, lambda s: s["t"] >= t_heal and s["mode"] == "finished")
            tr = truth_tracks([r for r in recs if r["kind"] == "truth"]).get(1)
            coast = _coast(tr, t_cut, t_heal) if tr is not None else (np.nan, np.nan)
            yield (f"  {label:30s} {_dt(stop, t_cut):13s}  "
                         f"{'—' if stop is None else stop['reason']:11s}  {coast[0]:4.2f} s {coast[1] * 1e3:4.0f} mm   "
                         f"{_dt(again, t_heal):24s}"
                         f"{_fin(fin, tr, legs[0][1])}")
            b.end_fleet()
    # the plan's recovery: rover 1's link down before the base dispatches its plans, up 3 s later
    for tuned in (False, True):
        b.lab.tune_tcp(rto_min_ms=20 if tuned else None, thin_linear_timeouts=tuned)
        for _ in range(runs):
            f = b.new_fleet(mission, n=2)
            t_begin = time.time()
            b.lab.down("rover-1")
            out = f.out_dir / "log"
            base = f.start_base(out, "--lead", "1")
            _t0(out)
            time.sleep(3.0)
            t_heal = time.time()
            b.lab.up("rover-1")
            _end(base, 60)
            time.sleep(1.0)
            recs = [r for r in f.records() if r["rx"] >= t_begin]
            sts = states(recs, 1)
            held = first(sts, lambda s: s["t"] >= t_heal and s["plan_id"] is not None)
            again = first(sts, lambda s: s["t"] >= t_heal and s["mode"] == "running")
            fin = first(sts, lambda s: s["t"] >= t_heal and s["mode"] == "finished")
            tr = truth_tracks([r for r in recs if r["kind"] == "truth"]).get(1)
            yield (f"  link down before the plans were sent, up 3 s later{', TCP tuned' if tuned else ''}: rover 1 "
                   f"held its plan {_dt(held, t_heal)} after the heal, ran {_dt(again, t_heal)} after it; finished: "
                   f"{_fin(fin, tr, legs[0][1])}")
            b.end_fleet()
    b.lab.tune_tcp()


def part_router(b: Bench, runs: int):
    """The router killed (kill -9) 3 s after the start and restarted 2 s later."""
    legs = [((2.0, 2.0), (8.0, 2.0)), ((2.0, 3.5), (8.0, 3.5))]
    mission = write_mission(b.tmp / "router.toml", legs, duration=80.0)
    yield from ["router: kill -9 3 s after the start, restarted 2 s later (every program cut from every other; the",
             "observer too: what happened meanwhile is read from the rovers' output and the poses before and after)",
             "  rover  stopped for (its output)   body moved while the router was down   runs again after restart"
             "   finished"]
    for _ in range(runs):
        f = b.new_fleet(mission, n=2)
        t_begin = time.time()
        out = f.out_dir / "log"
        base = f.start_base(out, "--lead", "1")
        t0 = _t0(out)
        time.sleep(max(0.0, t0 + 3.0 - time.time()))
        t_kill = time.time()
        f.kill("router")
        time.sleep(2.0)
        t_back = time.time()
        f.start_router(name="router")
        _end(base, 60)
        time.sleep(1.0)
        recs = [r for r in f.records() if r["rx"] >= t_begin]
        tracks = truth_tracks([r for r in recs if r["kind"] == "truth"])
        back = {}
        for what, cond in (("the world", lambda r: r["kind"] == "truth"),
                           ("the base", lambda r: r["kind"] == "heartbeat" and r["m"]["sender"] == "base"),
                           ("rover 1", lambda r: r["kind"] == "heartbeat" and r["m"].get("rover") == 1),
                           ("rover 2", lambda r: r["kind"] == "heartbeat" and r["m"].get("rover") == 2)):
            r = first([r for r in recs if r["rx"] >= t_back], cond)
            back[what] = np.nan if r is None else r["rx"] - t_back
        yield ("  reconnected after the restart: " + ", ".join(f"{k} {v:.2f} s" for k, v in back.items()))
        for rid in (1, 2):
            why = re.findall(rf"rover {rid} stopped: (.*?) \(last fix", f.output(f"rover-{rid}"))
            tr = tracks[rid]
            before, after = tr[tr[:, 0] <= t_kill], tr[tr[:, 0] >= t_kill]
            moved = float(np.hypot(*(after[0, 1:] - before[-1, 1:]))) if len(before) and len(after) else np.nan
            sts = states(recs, rid)
            again = first(sts, lambda s: s["t"] >= t_back and s["mode"] == "running")
            fin = first(sts, lambda s: s["t"] >= t_back and s["mode"] == "finished")
            yield (f"  {rid:5d}  {', '.join(why) or '—':26s} {moved * 1e3:6.0f} mm"
                         f"{'':32s}{_dt(again, t_back):25s}  {_fin(fin, tr, legs[rid - 1][1])}")
        b.end_fleet()


def part_kills(b: Bench, runs: int):
    """kill -9 of a rover program, of the world, of the base, 3 s after the start; each restarted."""
    legs = [((2.0, 2.0), (8.0, 2.0)), ((2.0, 3.5), (8.0, 3.5))]
    mission = write_mission(b.tmp / "kills.toml", legs, duration=80.0)
    yield "kill -9, 3 s after the start, of:"
    for _ in range(runs):
        # a rover program: its body stops on the world's watchdog; restarted 2 s later, it is told its plan again
        f = b.new_fleet(mission, n=2)
        t_begin = time.time()
        out = f.out_dir / "log"
        base = f.start_base(out, "--lead", "1")
        t0 = _t0(out)
        time.sleep(max(0.0, t0 + 3.0 - time.time()))
        t_kill = time.time()
        f.kill("rover-1")
        time.sleep(2.0)
        t_back = time.time()
        f.start_rover(1, name="rover-1")
        _end(base, 60)
        time.sleep(1.0)
        recs = [r for r in f.records() if r["rx"] >= t_begin]
        tr = truth_tracks([r for r in recs if r["kind"] == "truth"])[1]
        coast = _coast(tr, t_kill, t_back)
        sts = [s for s in states(recs, 1) if s["t"] >= t_back]
        held = first(sts, lambda s: s["plan_id"] is not None)
        again = first(sts, lambda s: s["mode"] == "running")
        fin = first(sts, lambda s: s["mode"] == "finished")
        yield (f"  rover 1's program: its body coasted {coast[0]:.2f} s, {coast[1] * 1e3:.0f} mm; restarted, it "
                     f"held its plan (from waypoint {'—' if held is None else held.get('waypoint')}) after "
                     f"{_dt(held, t_back)}, ran after "
                     f"{_dt(again, t_back)}, finished: "
                     f"{_fin(fin, tr, legs[0][1])}")
        b.end_fleet()

        # the world: the rovers lose their fix and stop; a world restarted puts the bodies at their start again
        f = b.new_fleet(mission, n=2)
        t_begin = time.time()
        out = f.out_dir / "log"
        base = f.start_base(out, "--lead", "1")
        t0 = _t0(out)
        time.sleep(max(0.0, t0 + 3.0 - time.time()))
        t_kill = time.time()
        f.kill("world")
        time.sleep(2.0)
        t_back = time.time()
        f.start_world(name="world")
        _end(base, 60)
        recs = [r for r in f.records() if r["rx"] >= t_begin]
        for rid in (1, 2):
            sts = states(recs, rid)
            stop = first(sts, lambda s: s["t"] >= t_kill and s["mode"] == "stopped")
            again = first(sts, lambda s: s["t"] >= t_back and s["mode"] == "running")
            fin = first(sts, lambda s: s["t"] >= t_back and s["mode"] == "finished")
            yield (f"  the world, rover {rid}: stopped after {_dt(stop, t_kill)}"
                         f" ({'—' if stop is None else stop['reason']}); the world restarted, it ran again after "
                         f"{_dt(again, t_back)}, finished: "
                         f"{'no' if fin is None else 'yes'}")
        b.end_fleet()

        # the base: the rovers lose the link and stop; the base restarted adopts the run and starts them again
        f = b.new_fleet(mission, n=2)
        t_begin = time.time()
        out = f.out_dir / "log"
        base = f.start_base(out, "--lead", "1")
        t0 = _t0(out)
        time.sleep(max(0.0, t0 + 3.0 - time.time()))
        t_kill = time.time()
        f.kill("base")
        time.sleep(3.0)
        t_back = time.time()
        base2 = f.start_base(out, name="base2")
        _end(base2, 60)
        time.sleep(0.5)
        recs = [r for r in f.records() if r["rx"] >= t_begin]
        for rid in (1, 2):
            sts = states(recs, rid)
            stop = first(sts, lambda s: s["t"] >= t_kill and s["mode"] == "stopped")
            again = first(sts, lambda s: s["t"] >= t_back and s["mode"] == "running")
            fin = first(sts, lambda s: s["t"] >= t_back and s["mode"] == "finished")
            yield (f"  the base, rover {rid}: stopped after {_dt(stop, t_kill)}"
                         f" ({'—' if stop is None else stop['reason']}); the base restarted, it ran again after "
                         f"{_dt(again, t_back)}, finished: "
                         f"{'no' if fin is None else 'yes'}")
        seen = {(s["rover"], round(s["t"], 4)) for s in states(recs)}
        logged = _logged_states(out)
        t0 = _t0(out)
        lost = {(r, t) for r, t in seen if t0 - 1.0 <= t <= t_kill - 1.0} - logged
        yield (f"  the base, its log: {len(logged)} states; of the states that crossed the router from 1 s "
                     f"before the start to 1 s before the kill, {len(lost)} missing (flushed every 0.5 s)")
        b.end_fleet()


def _logged_rows(out: Path) -> int:
    """How many rover states the base's log holds (/fleet/state entries)."""
    from roverbed.fleet.base import read_fleet_log

    return sum(int(np.isfinite(np.array(m["time"], dtype=float)).sum())
               for m in read_fleet_log(out).messages.get("/fleet/state", []))


def _logged_states(out: Path) -> set[tuple[int, float]]:
    from roverbed.fleet.base import read_fleet_log

    log = read_fleet_log(out)
    t0 = float(log.metadata.get("t0_epoch_s", _t0(out)))
    got = set()
    for m in log.messages.get("/fleet/state", []):
        for rid, t in zip(m["rover"], m["time"]):
            if t is not None and np.isfinite(t):
                got.add((int(rid), round(float(t) + t0, 4)))
    return got


def part_complete(b: Bench, runs: int):
    """Log completeness: states the rovers sent, that crossed the router, that the base received and logged."""
    legs = [((2.0, 2.0 + 1.0 * i), (5.0, 2.0 + 1.0 * i)) for i in range(b.n)]
    mission = write_mission(b.tmp / "complete.toml", legs, duration=60.0)
    yield from ["log completeness: the states the rover programs sent (their own count), that crossed the router",
                "(the observer; during the base's run: from its first heartbeat to its last), that the base received",
                "during its run (its count) and that are in its log",
                "  loss   sent    at router (share)     during the base's run: at router  received  logged"]
    for loss in (0.0, 0.1, 0.3):
        for _ in range(runs):
            t_fleet = time.time()
            f = b.new_fleet(mission, loss=loss)
            out = f.out_dir / "log"
            base = f.start_base(out, "--lead", "1")
            t_base = time.time()
            _end(base, 90)
            t_end = time.time()
            stats = b.end_fleet()
            time.sleep(0.5)
            recs = [r for r in f.records("state") if r["rx"] >= t_fleet]
            sent = sum(sum(s.get("states_sent", {}).values()) for n, st in stats.items() if n.startswith("rover")
                       for s in st[-1:])
            base_stats = (stats.get("base") or [{}])[-1]
            received = sum(base_stats.get("states_received", {}).values())
            beats = [r["rx"] for r in f.records("heartbeat") if r["m"]["sender"] == "base" and t_base <= r["rx"] <= t_end]
            in_run = sum(1 for r in recs if beats and beats[0] <= r["rx"] <= beats[-1])  # the base heard from
            logged = _logged_rows(out)
            yield (f"  {100 * loss:3.0f} %  {sent:6d}  {len(recs):6d} ({len(recs) / max(sent, 1):6.1%})"
                   f"                       {in_run:6d}    {received:6d}  {logged:6d}"
                   f"  {'none lost' if logged == received else f'{received - logged} received, not logged'}")


_JOIN = """
import sys, time
from roverbed.fleet.transport import Bus, TransportConfig
t0 = time.monotonic()
try:
    Bus(TransportConfig(mode="client", connect=(sys.argv[1],), multicast=False,
                        join_timeout_s=float(sys.argv[2]))).close()
    print("join-result joined", time.monotonic() - t0)
except Exception:
    print("join-result failed", time.monotonic() - t0)
"""


JOIN_LOSSES = [0.1, 0.3]


def part_join(b: Bench, runs: int):
    """A bare client's join over a lossy link, one attempt against the default's retries."""
    from roverbed.experiments.netlab import ROUTER

    trials = 10 * runs
    yield f"join: a client joins the router over its link, {trials} trials each (the link's TCP tuned)"
    yield "  loss  join timeout   failed   joined in: median   slowest   (failed after)"
    lab = b.lab
    lab.tune_tcp(rto_min_ms=20, thin_linear_timeouts=True)
    lab.popen(ROUTER, [sys.executable, "-m", "roverbed.cli", "router", "--listen", "tcp/0.0.0.0:7447",
                       "--no-multicast"], b.tmp / "router.log")          # stopped with the lab
    lab.wait_listening(ROUTER, "127.0.0.1", 7447)
    link = lab.node("joiner")
    for loss in JOIN_LOSSES:
        lab.impair("joiner", loss=loss)
        for timeout in ("0", "10"):
            took, failed = [], []
            for i in range(trials):
                log = b.tmp / f"join_{loss}_{timeout}_{i}.log"
                lab.popen("joiner", [sys.executable, "-c", _JOIN, f"tcp/{link.router}:7447", timeout],
                          log).wait(timeout=120)
                said = [ln.split()[1:3] for ln in log.read_text().splitlines() if ln.startswith("join-result ")]
                what, t = said[-1] if said else ("failed", "nan")     # (Zenoh logs its warnings there too)
                (took if what == "joined" else failed).append(float(t))
            yield (f"  {100 * loss:3.0f} %  {timeout:>8s} s   {len(failed):3d}/{trials}"
                   f"   {pct(np.array(took), 50):9.2f} s  {max(took, default=np.nan):7.2f} s"
                   f"   {', '.join(f'{t:.1f} s' for t in failed) or '—'}")


PARTS = {"overrun": part_overrun, "estop": part_estop, "partition": part_partition, "router": part_router,
         "kills": part_kills, "complete": part_complete,
         "join": part_join}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="+", choices=list(PARTS), default=list(PARTS))
    ap.add_argument("--runs", type=int, default=3, help="runs (or trials) per condition (default 3)")
    ap.add_argument("--rovers", type=int, default=4)
    ap.add_argument("--programs-from", default=None, metavar="SRC",
                    help="run the fleet's programs from this source tree (another revision's src/)")
    ap.add_argument("--estop-conditions", nargs="+", default=[], metavar="LABEL",
                    help='only these rows of the e-stop part, e.g. "10 %% loss" "10 %% loss, TCP tuned"')
    ap.add_argument("--join-loss", nargs="+", type=float, default=JOIN_LOSSES, metavar="P",
                    help="the join part's losses, each way (default 0.1 0.3)")
    a = ap.parse_args()
    CONDITIONS[:] = a.estop_conditions
    JOIN_LOSSES[:] = a.join_loss
    reason = lab_unavailable()
    if reason is not None:
        print(f"bench_faults: skipped: {reason}")
        return 0
    print(f"fault-injection benchmark on {os.cpu_count()} cores; programs from "
          f"{a.programs_from or 'this checkout'}\n", flush=True)
    for name in a.only:
        with tempfile.TemporaryDirectory(prefix=f"bench_faults_{name}_") as tmp:
            b = Bench(Path(tmp), a.programs_from, a.rovers)
            try:
                for line in PARTS[name](b, a.runs):
                    print(line, flush=True)
            finally:
                b.close()
        print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
