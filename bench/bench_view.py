"""The live page's server at 100 rovers, 10 Hz: snapshot size, the time one takes, the rate a browser
gets them and the CPU the serving program spends.

A base station on an in-process bus hears 100 rovers (each driving a circle) at 10 Hz; the page's
server (uvicorn, in a thread, as in ``roverbed base --view``) sends its snapshots over a WebSocket to
a client in another process (the browser's part, not counted). Printed: the snapshot's JSON size,
the mean and longest time to build one, the snapshots a second the client received, and the
serving process's CPU (base, 1000 states/s handed to it, the server) as a share of one core.

    python bench/bench_view.py [--rovers N] [--seconds S]
"""

from __future__ import annotations

import argparse
import json
import math
import socket
import subprocess
import sys
import tempfile
import threading
import time

import numpy as np

from roverbed.fleet.base import BaseStation
from roverbed.fleet.messages import RoverState
from roverbed.sim import scenario_from_dict
from roverbed.view import LiveSource, ViewServer

CLIENT = """
import json, sys, time
from websockets.sync.client import connect
url, seconds = sys.argv[1], float(sys.argv[2])
n, size, t_end = 0, 0, None
with connect(url, origin=sys.argv[3], max_size=None) as ws:
    while True:
        m = ws.recv()
        if json.loads(m)["type"] != "snapshot":
            continue
        if t_end is None:
            t0, t_end = time.monotonic(), time.monotonic() + seconds
        n, size = n + 1, len(m)
        if time.monotonic() >= t_end:
            break
print(json.dumps({"rate": (n - 1) / (time.monotonic() - t0), "size": size}))
"""


class Bus:
    fleet = "bench"
    reasons: list = []
    refused: dict = {}

    def __init__(self):
        self.handlers = {}

    def subscribe(self, key_expr, handler, *, expect=None, link=None):
        self.handlers[key_expr] = handler

    def publish(self, key_expr, message, *, droppable=None):
        pass


def mission(n: int) -> dict:
    side = math.ceil(math.sqrt(n))
    rovers = [{"id": i + 1, "start": [1.0 + 1.2 * (i % side), 1.0 + 1.2 * (i // side), 0.0],
               "waypoints": [[1.5 + 1.2 * (i % side), 1.0 + 1.2 * (i // side)]]} for i in range(n)]
    return {"name": f"view{n}", "duration_s": 600.0, "rover": rovers, "avoidance": {"enabled": False}}


def feed(base, n: int, stop: threading.Event) -> None:
    """Every rover's state at 10 Hz, each on a 0.5 m circle around its start."""
    on_state = base.bus.handlers[f"roverbed/{base.bus.fleet}/rover/*/state"]
    start = np.array([r.pose for r in base.scenario.rovers])
    k = 0
    while not stop.wait(0.1):
        now, a = time.time(), 0.05 * k
        for i in range(n):
            rid = int(base.ids[i])
            on_state(f"roverbed/bench/rover/{rid}/state", RoverState(
                rid, now, start[i, :2] + 0.5 * np.array([math.cos(a + i), math.sin(a + i)]),
                np.array([-0.25 * math.sin(a + i), 0.25 * math.cos(a + i)]), a + i + math.pi / 2, "running", "ok",
                0.02, base.plan_id(rid), 0, 1, 0.25, 0.01, 0.003, battery_v=12.4))
        k += 1


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--rovers", type=int, default=100)
    ap.add_argument("--seconds", type=float, default=10.0)
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        base = BaseStation(Bus(), scenario_from_dict(mission(a.rovers)), tmp, lead_s=0.0)
        stop = threading.Event()
        feeder = threading.Thread(target=feed, args=(base, a.rovers, stop), daemon=True)
        feeder.start()
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        server = ViewServer(LiveSource(base), port=port).start()
        time.sleep(1.0)
        src = LiveSource(base)
        t = time.perf_counter()
        for _ in range(50):
            json.dumps(src.snapshot(), allow_nan=False)
        build_ms = (time.perf_counter() - t) / 50 * 1e3
        c0, w0 = time.process_time(), time.perf_counter()
        out = subprocess.run([sys.executable, "-c", CLIENT, f"ws://127.0.0.1:{port}/ws?token={server.token}",
                              str(a.seconds), f"http://127.0.0.1:{port}"], capture_output=True, text=True, check=True)
        cpu = (time.process_time() - c0) / (time.perf_counter() - w0)
        got = json.loads(out.stdout)
        stop.set()
        server.stop()
        base.writer.close()
    print(f"{a.rovers} rovers at 10 Hz: snapshot {got['size'] / 1024:.1f} KiB of JSON, built in {build_ms:.2f} ms "
          f"(longest in the server {server.snapshot_s * 1e3:.1f} ms); the client got {got['rate']:.1f} snapshots/s; "
          f"the serving process used {100 * cpu:.0f} % of one core (the base and its 1000 states/s included)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
