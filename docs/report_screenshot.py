"""The README's picture of the report: a demo's ``report.html`` opened in headless Chromium
(Debian's: ``apt-get install chromium``), its top — the summary table and the first figures —
scaled down and saved as ``docs/report.png``.

    python docs/report_screenshot.py OUT/report.html [--out docs/report.png] [--height 1500] [--width 760]
"""

from __future__ import annotations

import argparse
import subprocess
import tempfile
from pathlib import Path

from PIL import Image

HERE = Path(__file__).resolve().parent


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("report", help="a report.html (roverbed demo --out DIR writes DIR/report.html)")
    ap.add_argument("--out", default=str(HERE / "report.png"))
    ap.add_argument("--height", type=int, default=1500, help="CSS pixels of the page to show, from its top")
    ap.add_argument("--width", type=int, default=760, help="width of the picture, pixels")
    ap.add_argument("--chromium", default="/usr/bin/chromium")
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        shot = Path(tmp) / "page.png"
        subprocess.run([a.chromium, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
                        f"--screenshot={shot}", f"--window-size=1200,{a.height}",
                        Path(a.report).resolve().as_uri()], check=True, capture_output=True, timeout=120)
        img = Image.open(shot).convert("RGB")
        img = img.resize((a.width, round(img.height * a.width / img.width)), Image.LANCZOS)
        img.quantize(colors=128).save(a.out, optimize=True)
    print(f"wrote {a.out} ({Path(a.out).stat().st_size // 1024} KiB)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
