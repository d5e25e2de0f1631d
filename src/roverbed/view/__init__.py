"""Watching a run: a page in the browser, live from the base or replaying a run log.

``roverbed live MISSION --view PORT`` and ``roverbed base MISSION --view PORT`` serve it while the
run goes on (:class:`LiveSource`); ``roverbed view LOG.mcap`` replays a recorded run
(:class:`ReplaySource`). The server, its endpoints and its checks: :mod:`roverbed.view.server`.
"""

from .server import LiveSource, ReplaySource, ViewServer, room_json, shown_modes

__all__ = ["ViewServer", "LiveSource", "ReplaySource", "room_json", "shown_modes"]
