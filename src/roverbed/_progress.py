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
