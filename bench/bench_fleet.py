"""Benchmark of the fleet runtime on loopback (thesis 4.2.3: how far the testbed scales).

1. Latency through a loopback Zenoh router between two processes, as the live testbed runs:
   plan delivery (base → rover: an 8-waypoint plan with its onboard settings, encoded, sent,
   received and decoded) and rover state → base, each p50/p99 over a few hundred messages.
   Target: p99 < 5 ms.
2. Scale: a world process and N rovers (each its own estimator and controller, driving a plan) in
   rover programs of K rovers each (K = 1: one process per rover, as on real rovers; K > 1: their
   onboard software batched) plus the base, at 20 Hz. Measured from the outside, on the messages: a rover (or the
   world) keeps 20 Hz when its consecutive states (truth messages) are at most 1.5 periods apart;
   the programs' own missed-deadline counts are printed beside. Target: >= 50 live rovers; 100
   rovers in programs of 10 at 20.0 Hz median, at most 1 % of state gaps over 75 ms (idle machine).
3. CPU per step of every program over the measured window (user + system time of all its threads,
   from /proc: the world per step it ran, a rover program per step of its loop, the base and the
   router per 20 Hz period), their sum against the 2 × 50 ms a 2-core machine has per step, the
   cores used and the load average — wall-clock rates on a shared machine depend on the others'
   load, CPU per step does much less. ``--profile DIR``: py-spy samples the world, the first rover
   program and the base (threads holding the GIL) into DIR/<program>.txt.

With ``--keys`` every program runs with the fleet's keys (roverbed.fleet.auth: orders signed,
streams MAC'd, everything checked), to measure what authentication costs.

Usage: python bench/bench_fleet.py [--rovers 10 25 50] [--per-process 1 10] [--seconds 20] [--keys]
       python bench/bench_fleet.py --rovers 100 --per-program 10 --skip-latency [--profile DIR]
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
import textwrap
import time
from pathlib import Path

import numpy as np

from roverbed.experiments.fleet import free_port, wait_listening
from roverbed.fleet.messages import key
from roverbed.fleet.transport import Bus, TransportConfig

PERIOD = 0.05

_ECHO = textwrap.dedent("""
    import sys, time, json, threading
    import numpy as np
    from roverbed.fleet.transport import Bus, TransportConfig
    from roverbed.fleet.messages import RoverState, key
    port, fleet, role, n = int(sys.argv[1]), sys.argv[2], sys.argv[3], int(sys.argv[4])
    keys = sys.argv[5] if len(sys.argv) > 5 else None
    bus = Bus(TransportConfig.loopback(port, fleet=fleet, keys=keys), role=(1,))
    lat = []
    done = threading.Event()
    if role == "rover":          # receive plans, report each one's delay
        def on(k, m):
            lat.append(time.time() - m.start_time)
            if len(lat) >= n:
                done.set()
        bus.subscribe(key(fleet, "rover", 1, "plan"), on, expect="plan")
        print("ready", flush=True)
        done.wait(60)
        print(json.dumps(lat), flush=True)
    else:                        # publish states at 20 Hz
        print("ready", flush=True)
        time.sleep(1.0)
        for i in range(n):
            bus.publish(key(fleet, "rover", 1, "state"), RoverState(1, time.time(), np.array([1.0, 2.0]),
                        np.array([0.25, 0.0]), 0.1, "running", "ok", 0.02, "p", 1, 8, 0.25, 0.01, 0.001, 0.1,
                        None, None, "b"))
            time.sleep(0.05)
        print("[]", flush=True)
    bus.close()
""")


def _pct(x):
    x = np.asarray(x) * 1e3
    return float(np.percentile(x, 50)), float(np.percentile(x, 99)), float(x.max())


def _start(args, log):
    return subprocess.Popen([sys.executable, "-m", "roverbed.cli", *args], stdout=log, stderr=subprocess.STDOUT,
                            start_new_session=True)


def _stop(procs):
    for p in procs:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGTERM)
    for p in procs:
        try:
            p.wait(timeout=20)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()


def _cpu_s(pid: int) -> float:
    """The CPU time (user + system, every thread) process ``pid`` has used so far, s."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _keys(tmp: Path, fleet: str, ids, on: bool) -> str | None:
    from roverbed.fleet.auth import init_keys

    if not on:
        return None
    init_keys(tmp / "keys", fleet, ids)
    return str(tmp / "keys")


def latency(n: int = 400, keys: bool = False) -> dict:
    from roverbed.fleet.messages import Plan
    from roverbed.sim.scenario import load_scenario

    port, fleet = free_port(), "bench"
    tmp = Path(tempfile.mkdtemp())
    kd = _keys(tmp, fleet, [1], keys)
    extra = [kd] if kd else []
    router = _start(["router", "--fleet", fleet, "--listen", f"tcp/127.0.0.1:{port}", "--no-multicast"],
                    open(tmp / "router.log", "w"))
    wait_listening(port)
    out = {}
    try:
        sc = load_scenario("octagon2_roverbed")
        import tomllib
        tables = {k: v for k, v in tomllib.loads(sc.text).items() if k in ("estimator", "controller", "sensor")}
        wp = np.array(sc.rovers[0].waypoints)
        with Bus(TransportConfig.loopback(port, fleet=fleet, keys=kd), role="base") as bus:
            rover = subprocess.Popen([sys.executable, "-c", _ECHO, str(port), fleet, "rover", str(n), *extra],
                                     stdout=subprocess.PIPE, text=True)
            rover.stdout.readline()
            time.sleep(1.0)
            for i in range(n):
                bus.publish(key(fleet, "rover", 1, "plan"),
                            Plan(1, f"p{i}", wp, 0.25, time.time(), np.array(sc.rovers[0].start), 0, tables))
                time.sleep(0.01)
            lat = json.loads(rover.stdout.readline())
            rover.wait(timeout=10)
            out["plan"] = _pct(lat)

            got = []
            bus.subscribe(key(fleet, "rover", 1, "state"), lambda k, m: got.append(time.time() - m.t), expect="state")
            pub = subprocess.Popen([sys.executable, "-c", _ECHO, str(port), fleet, "state", str(n), *extra],
                                   stdout=subprocess.PIPE, text=True)
            pub.stdout.readline()
            pub.stdout.readline()
            pub.wait(timeout=60)
            time.sleep(0.2)
            out["state"] = _pct(got)
            out["n"] = (len(lat), len(got))
    finally:
        _stop([router])
    return out


def _mission(path: Path, n: int, seconds: float) -> None:
    k = int(np.ceil(np.sqrt(n)))
    lines = [f'name = "bench{n}"', f"duration_s = {seconds + 30}", "seed = 1", 'room = "default"',
             "[sensor]", "rate_hz = 20.0", "[estimator]", 'mode = "timestamped"', "accel_psd = 0.5",
             "[controller]", "speed_mps = 0.25", "design_width_m = 0.58366", "design_poles = [-1.5, -1.5]",
             "acceptance_radius_m = 0.0"]
    for i in range(n):
        x, y = 2.0 + 0.8 * (i % k), 1.5 + 0.8 * (i // k)
        lines += ["[[rover]]", f"id = {i + 1}", f"start = [{x}, {y}, 0.0]", f"waypoints = [[{x + 8.0}, {y}]]"]  # on the floor: x ≤ 15.6 m
    path.write_text("\n".join(lines) + "\n")


def scale(n: int, seconds: float, per_process: int = 1, keys: bool = False, profile: str | None = None) -> dict:
    port, fleet = free_port(), f"scale{n}"
    tmp = Path(tempfile.mkdtemp())
    mission = tmp / "m.toml"
    _mission(mission, n, seconds)
    kd = _keys(tmp, fleet, range(1, n + 1), keys)
    net = ["--fleet", fleet, "--mode", "client", "--connect", f"tcp/127.0.0.1:{port}", "--no-multicast",
           *(["--keys", kd] if kd else [])]
    procs = [_start(["router", "--fleet", fleet, "--listen", f"tcp/127.0.0.1:{port}", "--no-multicast"],
                    open(tmp / "router.log", "w"))]
    wait_listening(port)
    beats: set[int] = set()
    bus = Bus(TransportConfig.loopback(port, fleet=fleet, keys=kd), role="base")
    groups = [(i + 1, min(n, i + per_process)) for i in range(0, n, per_process)]
    try:
        # the bench only listens to heartbeats (2 Hz a rover); the states are measured in the base's log
        bus.subscribe(key(fleet, "rover", "*", "heartbeat"), lambda k, m: beats.add(m.rover), expect="heartbeat")
        procs.append(_start(["world", "default", "--mission", str(mission), *net], open(tmp / "world.log", "w")))
        procs += [_start(["rover", "--id", f"{a}-{b}", *net], open(tmp / f"rover{a}.log", "w")) for a, b in groups]
        t_end = time.monotonic() + 120
        while len(beats) < n and time.monotonic() < t_end:
            time.sleep(0.5)
        procs.append(_start(["base", str(mission), "--out", str(tmp / "run"), "--lead", "2", *net],
                            open(tmp / "base.log", "w")))
        t_end = time.monotonic() + 30
        while not (tmp / "run" / "run.json").exists() and time.monotonic() < t_end:
            time.sleep(0.1)
        t0 = json.loads((tmp / "run" / "run.json").read_text())["t0"]
        time.sleep(max(0.0, t0 + 3.0 - time.time()))
        cpu0, load0 = [_cpu_s(p.pid) for p in procs], os.getloadavg()
        spies = [] if profile is None else [
            subprocess.Popen(["py-spy", "record", "--pid", str(p.pid), "--duration", str(int(seconds)), "--rate", "50",
                              "--format", "raw", "--gil", "--nonblocking", "-o", str(Path(profile) / f"{name}.txt")],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            for name, p in (("world", procs[1]), ("rover", procs[2]), ("base", procs[-1]))]
        time.sleep(max(0.0, t0 + 3.0 + seconds - time.time()))
        cpu1, load1 = [_cpu_s(p.pid) for p in procs], os.getloadavg()
        for spy in spies:
            spy.wait(timeout=60)
        time.sleep(1.0)
    finally:
        bus.close()
        _stop(procs[::-1])
    from roverbed.fleet.base import read_fleet_log

    log = read_fleet_log(tmp / "run")
    w0, w1 = 3.0, 3.0 + seconds  # s after the start: every rover driving
    fs = log.messages["/fleet/state"]
    st = [(r, t, m) for msg in fs for r, t, m in zip(msg["rover"], msg["time"], msg["mode"]) if t is not None]
    truth = log.table("/rover/truth", ["time"])["time"]
    tr = np.array(sorted({float(x) for x in np.nanmax(truth, axis=1) if w0 <= x <= w1}))
    gaps, rates = [], []
    for r in range(1, n + 1):
        t = np.array(sorted(tt for rr, tt, m in st if rr == r and w0 <= tt <= w1 and m == "running"))
        if t.size > 1:
            gaps.append(np.diff(t))
            rates.append((t.size - 1) / (t[-1] - t[0]))
        else:
            rates.append(0.0)
    g = np.concatenate(gaps) if gaps else np.array([np.inf])
    late_rovers = sum(int(np.any(x > 1.5 * PERIOD)) for x in gaps) + (n - len(gaps))
    own = []
    for a, _ in groups:
        m = re.findall(r"roverbed-stats (\{.*\})", (tmp / f"rover{a}.log").read_text())
        own.append(json.loads(m[-1]) if m else None)
    wm = re.findall(r"roverbed-stats (\{.*\})", (tmp / "world.log").read_text())
    tgap = np.diff(tr) if tr.size > 1 else np.array([np.inf])
    # CPU per step over the window, µs (procs: router, world, the rover programs, base): per step the
    # program ran (the world's truth messages; a rover program's states of its first rover, any mode),
    # per 20 Hz period for the base and the router
    nominal = seconds / PERIOD
    first = [sum(1 for rr, tt, _ in st if rr == a and w0 <= tt <= w1) for a, _ in groups]
    steps = [nominal, max(tr.size, 1), *[max(k, 1) for k in first], nominal]
    used = [(b - a) / k * 1e6 for a, b, k in zip(cpu0, cpu1, steps)]
    cpu = {"router": used[0], "world": used[1], "rover": float(np.mean(used[2:-1])), "rovers": float(sum(used[2:-1])),
           "base": used[-1], "total": float(sum(used)),
           "share": float(sum(b - a for a, b in zip(cpu0, cpu1)) / seconds)}  # cores used
    return {"n": n, "processes": len(groups), "rate_min": float(min(rates)), "rate_median": float(np.median(rates)),
            "rate_p5": float(np.percentile(rates, 5)), "late75": float(np.mean(g > 0.075)), "cpu_us": cpu,
            "load": (load0, load1),
            "gap_p99_ms": float(np.percentile(g, 99) * 1e3), "gap_max_ms": float(g.max() * 1e3),
            "late_share": float(np.mean(g > 1.5 * PERIOD)), "rovers_with_late": late_rovers,
            "world_rate": float((tr.size - 1) / (tr[-1] - tr[0])) if tr.size > 1 else 0.0,
            "world_gap_max_ms": float(tgap.max() * 1e3), "world_late_share": float(np.mean(tgap > 1.5 * PERIOD)),
            "own_late": sum(o["late"] for o in own if o), "own_steps": sum(o["steps"] for o in own if o),
            "world_own": json.loads(wm[-1]) if wm else None}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rovers", type=int, nargs="+", default=[10, 25, 50])
    ap.add_argument("--per-process", "--per-program", type=int, nargs="+", default=[1, 10],
                    help="rovers per rover program (1: one process per rover, as on real rovers)")
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--skip-latency", action="store_true")
    ap.add_argument("--keys", action="store_true", help="every program with the fleet's keys (authenticated)")
    ap.add_argument("--profile", metavar="DIR", help="py-spy (pip install py-spy) records the world, the first rover "
                    "program and the base over the window into DIR/<program>.txt (collapsed stacks; the CPU figures "
                    "then include py-spy's sampling)")
    a = ap.parse_args()
    print(f"fleet benchmark on {os.cpu_count()} cores, loopback router, "
          f"{'authenticated (--keys)' if a.keys else 'unauthenticated'}\n")
    if not a.skip_latency:
        lat = latency(keys=a.keys)
        print("latency (ms)            p50     p99     max    target p99 < 5 ms")
        for name, label in (("plan", "plan delivery"), ("state", "state to base")):
            p50, p99, mx = lat[name]
            print(f"  {label:<20} {p50:6.2f}  {p99:6.2f}  {mx:6.2f}   {'met' if p99 < 5 else 'MISSED'}")
        print(f"  ({lat['n'][0]} plans, {lat['n'][1]} states)\n")
    print("live rovers at 20 Hz (rover loop + world + base, measured on the states and truth messages)")
    print("  rovers  programs  rate min/median Hz  gap p99/max ms  late gaps  rovers late  world Hz  world max gap ms"
          "  own late/steps")
    runs = []
    for k, n in ((k, n) for k in a.per_process for n in a.rovers):
        s = scale(n, a.seconds, k, a.keys, a.profile)
        runs.append(((k, n), s))
        print(f"  {n:6d}  {s['processes']:8d}  {s['rate_min']:7.2f} / {s['rate_median']:5.2f}    "
              f"{s['gap_p99_ms']:6.1f} / {s['gap_max_ms']:6.1f}  {100 * s['late_share']:7.2f} %  "
              f"{s['rovers_with_late']:6d}     {s['world_rate']:6.2f}   {s['world_gap_max_ms']:8.1f}        "
              f"{s['own_late']}/{s['own_steps']}", flush=True)
    print("\n(a gap is the time between consecutive states of one rover; late: a gap > 1.5 periods = 75 ms)")
    print("\nCPU per step, µs (user + system, every thread, over the measured window; per step each program ran —"
          " the base and router per 20 Hz period)")
    print("  rovers  programs  rate p5/median Hz  gaps > 75 ms    world  rover prog   all rovers     base   router"
          "    total  (of 2 × 50,000)  cores used  load avg 1 min")
    for (k, n), s in runs:
        c = s["cpu_us"]
        print(f"  {n:6d}  {s['processes']:8d}  {s['rate_p5']:7.2f} / {s['rate_median']:5.2f}    {100 * s['late75']:7.2f} %"
              f"  {c['world']:7.0f}  {c['rover']:10.0f}  {c['rovers']:11.0f}  {c['base']:7.0f}  {c['router']:7.0f}"
              f"  {c['total']:7.0f}   {100 * c['total'] / 100_000:5.1f} %          {c['share']:5.2f}      "
              f"{s['load'][0][0]:.2f} → {s['load'][1][0]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
