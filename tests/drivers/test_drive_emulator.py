"""``roverbed drive`` end to end on the real driver path: the P3-AT driver over TCP against the world's
Pioneer emulator (firmware timing: 100 ms cycles, acceleration ramps, DistConv 0.465, wrapping
counters), its body an ideal skid-steer whose wheel base is the P3-AT's 2/DiffConv.

Ramps up and down are symmetric, so the distance and the angle turned are those of the commanded
speeds held for the commanded time, to within the firmware's cycle at the start and at the stop;
their ratio, the radius, does not depend on that timing at all: R = V·L/ΔV with L the driver's
width (RVEL = ΔV/L, chosen here as a whole number of deg/s so that RVEL's 1 deg/s steps are exact).
"""

import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pytest

from roverbed.cli import main
from roverbed.runlog import read_log
from roverbed.runlog.schema import ROBOT_ODOMETRY

_spec = importlib.util.spec_from_file_location("emulator_rig", Path(__file__).with_name("test_emulator.py"))
_rig = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_rig)
world_server, IDEAL = _rig.world_server, _rig.IDEAL                    # the emulator's own fixture

V, WIDTH, DURATION = 0.2, 0.5, 3.0
DV = WIDTH * math.radians(12.0)                                         # RVEL 12 deg/s exactly
CYCLE = 0.1


def test_drive_on_the_emulated_pioneer_gives_the_commanded_arc(world_server, tmp_path):
    start = np.array([[-1.5, -0.7, math.radians(170.0)]])               # negative counters, heading near ±π
    world, server, port, _ = world_server(start, IDEAL)
    assert main(["drive", f"p3at:tcp:127.0.0.1:{port}", "--v", str(V), "--dv", str(DV), "--duration",
                 str(DURATION), "--robot-width", str(WIDTH), "--out", str(tmp_path)]) == 0
    m = json.loads((tmp_path / "metrics.json").read_text())["drive"]
    # each end of the run moves by at most a firmware cycle (plus the loop's lateness)
    assert m["distance_m"] == pytest.approx(V * DURATION, abs=V * 2.5 * CYCLE)
    assert m["turn_rate_radps"] * DURATION == pytest.approx(DV / WIDTH * DURATION, abs=DV / WIDTH * 2.5 * CYCLE)
    assert m["radius_m"] == pytest.approx(V * WIDTH / DV, rel=0.01)
    assert m["effective_width_m"] == pytest.approx(WIDTH, rel=2.5 * CYCLE / DURATION)
    assert m["refused"] == {}
    msgs = read_log(tmp_path / "drive.mcap").messages[ROBOT_ODOMETRY.name]
    assert msgs[-1]["v"] == pytest.approx(0.0, abs=1e-3) and all(mm["fault"] is None for mm in msgs)


def test_a_drive_killed_half_way_keeps_its_record_up_to_the_last_flush(world_server, tmp_path):
    import signal
    import subprocess
    import sys
    import time

    world, server, port, _ = world_server(np.array([[0.0, 0.0, 0.0]]), IDEAL)
    p = subprocess.Popen([sys.executable, "-m", "roverbed.cli", "drive", f"p3at:tcp:127.0.0.1:{port}", "--v", "0.2",
                          "--dv", "0", "--duration", "20", "--out", str(tmp_path)],
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 60.0  # start-up and the handshake: long on a loaded machine
        while not (tmp_path / "drive.mcap").exists() and time.monotonic() < deadline and p.poll() is None:
            time.sleep(0.1)
        time.sleep(3.0)        # then a few seconds of driving
    finally:
        p.send_signal(signal.SIGKILL)
        p.wait(timeout=10)
    log = read_log(tmp_path / "drive.mcap")          # readable although it was never closed
    msgs = log.messages[ROBOT_ODOMETRY.name]
    assert not log.complete and len(msgs) >= 10      # flushed every second of odometry: at least 1 s of 10 Hz
    assert max(m["x"] for m in msgs) > 0.1           # and it had been driving
