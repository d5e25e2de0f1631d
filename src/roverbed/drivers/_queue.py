"""The fixes a positioning system received and not yet delivered: filled on the network's thread,
emptied by the rover's loop, oldest first."""

from __future__ import annotations

import threading

from .base import Fix


class FixQueue:
    """At most ``max_queue`` fixes (the newest kept), thread-safe."""

    def __init__(self, max_queue: int = 200):
        self._queue: list[Fix] = []
        self._max = int(max_queue)
        self._lock = threading.Lock()

    def push(self, fix: Fix) -> None:
        with self._lock:
            self._queue.append(fix)
            del self._queue[:-self._max]

    def poll(self) -> list[Fix]:
        """The fixes received since the last call, oldest first."""
        with self._lock:
            out, self._queue = self._queue, []
        out.sort(key=lambda f: f.t)
        return out
