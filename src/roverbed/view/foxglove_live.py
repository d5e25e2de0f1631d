"""The running fleet on a Foxglove WebSocket (``roverbed base|live --foxglove PORT``, with the
optional ``foxglove-sdk`` package): the topics of :mod:`roverbed.runlog.foxglove` as they happen,
for the Foxglove app's "Open connection" (``ws://127.0.0.1:PORT``).

Every :data:`PERIOD_S` the base's view of the fleet (each rover's newest estimate) goes out as
``/foxglove/tf`` (time stamps: the wall clock); the scene (room, transmitters, plans, rovers) is
sent again every :data:`SCENE_EVERY_S`, so that a client that connects later has it, and at once
when a rover's plan changes. The server only publishes: it offers no service, and no command
reaches the fleet through it.
"""

from __future__ import annotations

import threading
import time

import numpy as np

from .._validate import InputError
from ..runlog.foxglove import FoxgloveRecorder, schema_data, schema_of

__all__ = ["FoxgloveLive", "PERIOD_S", "SCENE_EVERY_S"]

PERIOD_S = 0.1
"""How often the rovers' transforms are published, s."""
SCENE_EVERY_S = 2.0
"""How often the whole scene is published again, s."""


class FoxgloveLive:
    """Publish the fleet of ``base`` (a :class:`~roverbed.fleet.base.BaseStation`) on a Foxglove
    WebSocket server at ``host:port``, from a thread; :meth:`stop` ends it."""

    def __init__(self, base, *, port: int, host: str = "127.0.0.1"):
        try:
            import foxglove
        except ImportError:
            raise InputError("--foxglove: needs the foxglove-sdk package (pip install foxglove-sdk)") from None
        self._fg = foxglove
        self.base = base
        try:
            self.server = foxglove.start_server(name=f"roverbed {base.scenario.name}", host=host, port=port)
        except Exception as e:  # noqa: BLE001 — the SDK raises its own error types for a port it cannot bind
            raise InputError(f"--foxglove {port}: cannot serve on {host}:{port} ({e})") from None
        self.port = self.server.port
        self._channels: dict = {}
        self._rec = FoxgloveRecorder(self, base.ids, tf_rate_hz=1.0 / PERIOD_S)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="foxglove", daemon=True)
        self._thread.start()

    # the writer the recorder writes to: each topic a channel of the server
    def write_foxglove_raw(self, topic: str, t: float, data: bytes) -> None:
        ch = self._channels.get(topic)
        if ch is None:
            name = schema_of(topic)
            schema = self._fg.Schema(name=name, encoding="protobuf", data=schema_data(name))
            ch = self._channels[topic] = self._fg.Channel(topic, schema=schema, message_encoding="protobuf")
        ch.log(data, log_time=time.time_ns())

    def _scene(self) -> None:
        from ..sim.recording import scenario_extent

        v = self.base.view()
        self._rec.header(self.base.scenario.room, v.waypoints, self.base.footprint_radius_m,
                         extent=scenario_extent(self.base.scenario))

    def _run(self) -> None:
        next_scene, revision = 0.0, None
        while not self._stop.wait(PERIOD_S):
            now = time.time()
            v = self.base.view(now)
            rev = tuple(v.plan_revision.tolist())
            if now >= next_scene or rev != revision:
                self._scene()
                next_scene, revision = now + SCENE_EVERY_S, rev
            heard = np.isfinite(v.time)
            self._rec.poses(now, np.where(heard, v.position[:, 0], np.nan), v.position[:, 1], v.heading)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        self.server.stop()
