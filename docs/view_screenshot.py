"""The README's picture of the live page: ``roverbed live scenarios/avoid_crossing4.toml --view``,
the page opened in headless Chromium (Debian's: ``apt-get install chromium``) once the rovers have
driven ``--after`` seconds, saved as ``docs/view.png``.

    python docs/view_screenshot.py [--after 14] [--out docs/view.png]
"""

from __future__ import annotations

import argparse
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--mission", default=str(HERE.parent / "scenarios" / "avoid_crossing4.toml"))
    ap.add_argument("--after", type=float, default=14.0, help="seconds of driving before the picture")
    ap.add_argument("--out", default=str(HERE / "view.png"))
    ap.add_argument("--chromium", default="/usr/bin/chromium")
    a = ap.parse_args(argv)
    from playwright.sync_api import sync_playwright

    from roverbed.experiments.fleet import free_port

    with tempfile.TemporaryDirectory() as tmp:
        log = Path(tmp) / "live.log"
        with open(log, "w") as out:
            p = subprocess.Popen([sys.executable, "-m", "roverbed.cli", "live", a.mission, "--out", str(Path(tmp) / "run"),
                                  "--lead", "1", "--view", str(free_port())], stdout=out, stderr=subprocess.STDOUT,
                                 start_new_session=True)
        try:
            url = None
            t_end = time.monotonic() + 120
            while url is None and time.monotonic() < t_end and p.poll() is None:
                m = re.search(r"^view: (\S+)", log.read_text(), re.M)
                url = m.group(1) if m else None
                time.sleep(0.2)
            if url is None:
                print(log.read_text(), file=sys.stderr)
                return 1
            with sync_playwright() as pw:
                browser = pw.chromium.launch(executable_path=a.chromium, args=["--no-sandbox"])
                page = browser.new_page(viewport={"width": 1280, "height": 720})
                page.goto(url)
                page.wait_for_function("() => Object.values(window.roverbed.rovers).some(r => r.shown == 'driving')",
                                       timeout=60_000)
                page.wait_for_timeout(a.after * 1000)
                page.screenshot(path=a.out)
                browser.close()
        finally:
            os.killpg(p.pid, signal.SIGINT)
            p.wait(timeout=30)
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
