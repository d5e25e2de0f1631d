"""Progress of long work on stderr: a bar on a terminal, one line a step elsewhere (logs, CI)."""

from __future__ import annotations

import sys
import time


class Progress:
    """``with Progress(total, "demo") as p: … p.step("octagon")`` — prints what runs and how long it took."""

    def __init__(self, total: int, label: str, stream=None):
        self.total = max(int(total), 1)
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        self.done = 0
        self.t0 = time.perf_counter()
        self._tty = hasattr(self.stream, "isatty") and self.stream.isatty()

    def step(self, name: str) -> None:
        """Announce the next step (the previous one is finished)."""
        elapsed = time.perf_counter() - self.t0
        if self._tty:
            width = 30
            filled = int(width * self.done / self.total)
            self.stream.write(f"\r{self.label} [{'#' * filled}{'.' * (width - filled)}] "
                              f"{self.done}/{self.total} {elapsed:5.1f} s  {name[:40]:<40}")
        else:
            self.stream.write(f"{self.label} [{self.done + 1}/{self.total}] {name} ({elapsed:.1f} s)\n")
        self.stream.flush()
        self.done += 1

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, *exc) -> None:
        elapsed = time.perf_counter() - self.t0
        if self._tty:
            self.stream.write(f"\r{self.label} done: {self.done}/{self.total} steps in {elapsed:.1f} s{' ' * 50}\n")
        else:
            self.stream.write(f"{self.label} done: {self.done}/{self.total} steps in {elapsed:.1f} s\n")
        self.stream.flush()


class RateProgress:
    """Many like items (a sweep's cells): done / total, rate and time left on one line, rewritten
    on a terminal (at most twice a second), a line per tenth elsewhere. ``already``: items done
    before (a resumed sweep), counted as done but not in the rate."""

    def __init__(self, total: int, label: str, stream=None, already: int = 0):
        self.total = max(int(total), 0)
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        self.already = self.done = int(already)
        self.failed = 0
        self.t0 = time.perf_counter()
        self._tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self._shown = 0.0
        self._tenth = -1
        self._width = 0

    def line(self) -> str:
        elapsed = time.perf_counter() - self.t0
        new = self.done - self.already
        rate = new / elapsed if elapsed > 0 else 0.0
        left = self.total - self.done
        eta = f"{left / rate:.0f} s left" if rate > 0 else "-- s left"
        failed = f", {self.failed} failed" if self.failed else ""
        before = f" ({self.already} before)" if self.already else ""
        return (f"{self.label}: {self.done}/{self.total} cells{before}{failed}, {rate:.2f} cells/s, "
                f"{eta}, {elapsed:.0f} s")

    def update(self, n: int = 1, failed: int | None = None) -> None:
        """``n`` more items done; ``failed`` the count that failed so far."""
        self.done += n
        if failed is not None:
            self.failed = failed
        now = time.perf_counter()
        if self._tty:
            if now - self._shown >= 0.5 or self.done == self.total:
                text = self.line()
                self.stream.write(f"\r{text:<{self._width}}")
                self.stream.flush()
                self._width, self._shown = len(text), now
        elif self.total and int(10 * self.done / self.total) > self._tenth:
            self._tenth = int(10 * self.done / self.total)
            self.stream.write(self.line() + "\n")
            self.stream.flush()

    def __enter__(self) -> "RateProgress":
        if not self._tty:
            self._tenth = int(10 * self.done / self.total) if self.total else 0
            self.stream.write(self.line() + "\n")
            self.stream.flush()
        return self

    def __exit__(self, *exc) -> None:
        if self._tty:
            self.stream.write(f"\r{self.line():<{self._width}}\n")
            self.stream.flush()
