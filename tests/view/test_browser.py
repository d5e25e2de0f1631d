"""The live page in a real browser: `roverbed live --view` on two rovers, the page opened in headless
Chromium (Debian's, never a downloaded one): both rovers drawn, moving, and stopped by its e-stop."""

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from roverbed.experiments.fleet import free_port

from fleetprocs import wait_for, write_mission

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
pytestmark = pytest.mark.skipif(not os.path.exists(CHROMIUM), reason="no chromium installed (apt-get install "
                                                                     "chromium): the browser test needs it")

ROVERS = [dict(id=1, x=2.0, y=2.0, h=0.0, wp="[[8.0, 2.0], [8.0, 6.0]]"),
          dict(id=2, x=2.0, y=5.0, h=0.0, wp="[[8.0, 5.0], [8.0, 9.0]]")]


def live_with_view(tmp: Path, port: int, duration: float = 60.0) -> tuple[subprocess.Popen, str]:
    """``roverbed live`` with the page on ``port``; returns the process and the URL it printed."""
    mission = write_mission(tmp / "m.toml", ROVERS, duration=duration)
    out = open(tmp / "live.log", "w")
    # started with SIGINT ignored, as a script's background job is: live must stop on it all the same
    p = subprocess.Popen([sys.executable, "-m", "roverbed.cli", "live", str(mission), "--out", str(tmp / "run"),
                          "--lead", "1", "--view", str(port)], stdout=out, stderr=subprocess.STDOUT,
                         start_new_session=True, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    out.close()
    url = []

    def printed():
        url.extend(line[6:] for line in (tmp / "live.log").read_text().splitlines() if line.startswith("view: "))
        return bool(url) or p.poll() is not None
    assert wait_for(printed, 60.0) and url, (tmp / "live.log").read_text()
    return p, url[0]


def drawn(page) -> dict:
    return page.evaluate("() => window.roverbed.rovers")


def test_the_page_draws_both_rovers_moving_and_its_estop_stops_them(tmp_path):
    sync_api = pytest.importorskip("playwright.sync_api")
    from roverbed.fleet.base import read_fleet_log

    p, url = live_with_view(tmp_path, free_port())
    assert "token=" in url
    try:
        with sync_api.sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
            page = browser.new_page(viewport={"width": 1200, "height": 700})
            page.goto(url)
            page.wait_for_function("() => Object.values(window.roverbed.rovers).length == 2 && "
                                   "Object.values(window.roverbed.rovers).every(r => r.shown == 'driving')",
                                   timeout=20_000)
            assert sorted(int(k) for k in drawn(page)) == [1, 2]
            assert page.get_attribute("#floor", "data-rovers") in ("[1,2]", "[2,1]")
            first, png1 = drawn(page), page.screenshot()
            page.wait_for_timeout(1500)
            second, png2 = drawn(page), page.screenshot()
            for rid in ("1", "2"):  # 0.25 m/s for 1.5 s: ~0.37 m; the drawn pixels moved with them
                assert second[rid]["x"] - first[rid]["x"] > 0.2
                assert abs(second[rid]["px"] - first[rid]["px"]) > 2
            assert png1 != png2
            sent = []
            page.on("response", lambda r: sent.append(r.status) if r.url.endswith("/command") else None)
            for _ in range(3):  # a click a loaded machine's browser dropped is clicked again
                page.click("#estop-all")
                if wait_for(lambda: sent or page.wait_for_timeout(100), 5.0):
                    break
            assert sent and set(sent) == {200}, sent  # the page's order, taken by the server
            page.wait_for_function("() => Object.values(window.roverbed.rovers).every(r => r.mode == 'estopped')",
                                   timeout=20_000)
            browser.close()
    finally:  # the run ended by hand (the rovers would wait, e-stopped, for its time up): the base
        sent = time.monotonic()
        os.killpg(p.pid, signal.SIGINT)  # records to the end, its segments read below
        p.wait(timeout=60)                # a few seconds; more on a loaded machine
    # a 60-s mission, its rovers e-stopped (they would wait to its time-up): the signal ended the run,
    # the metrics written
    assert p.returncode == 130 and time.monotonic() - sent < 20, (p.returncode, time.monotonic() - sent)
    assert json.loads((tmp_path / "run" / "metrics.json").read_text())["mission"] == "test"
    assert re.search(r"^live: t = +[\d.]+ s, 0/2 rovers done, \d+ states/s$", (tmp_path / "live.log").read_text(),
                     re.M)  # its progress line (not a terminal: one every 10 s)
    run = read_fleet_log(tmp_path / "run")
    assert [m["action"] for m in run.messages["/fleet/command"]][:1] == ["estop"]
    assert run.messages["/fleet/command"][0]["target"] == -1  # all rovers
    events = [m["event"] for m in run.messages["/fleet/event"]]
    assert any("rover 1 confirmed estop" in e for e in events) and any("rover 2 confirmed estop" in e for e in events)
    modes = [m["mode"] for m in run.messages["/fleet/state"]]  # a record holds the rovers heard since the last
    assert [next(m[j] for m in reversed(modes) if m[j] is not None) for j in (0, 1)] == ["estopped", "estopped"]
