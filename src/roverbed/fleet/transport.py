"""Transport: a Zenoh session carrying the fleet's messages.

Zenoh's own defaults make the default deployment: every process is a peer and finds the others
by multicast scouting, on one machine or a LAN, with nothing else to start. For routed or larger
deployments, start a router (``roverbed router --listen tcp/0.0.0.0:7447``, or Zenoh's ``zenohd``)
and run every program with ``--mode client --connect tcp/<router-host>:7447``.

:class:`Bus` publishes messages (:func:`~roverbed.fleet.messages.encode`) and hands received ones,
decoded and checked, to a callback. A message that fails to decode is counted and dropped: a
malformed or unknown message never reaches the program nor crashes it. A callback that raises is
counted the same way. Refusals are logged at most once per :data:`LOG_EVERY_S` (the first in
full, then a summary of the counts by reason), so a flood cannot fill a disk.

With the fleet's keys (``TransportConfig.keys``, a directory made by ``roverbed keys init``) and
the program's role, the bus is authenticated (:mod:`roverbed.fleet.auth`): every message it
sends carries its proof, and every message it receives without a valid one — unauthenticated,
forged, stale, replayed, or on a key this program may not hear from — is refused and counted by
reason in :attr:`Bus.refused`.

Batches (:mod:`roverbed.fleet.messages`): inside :meth:`Bus.batched`, the messages a thread sends
on the per-rover keys of the batched kinds (samples, wheel commands, states, heartbeats; not stops,
which go on the reliable publisher at once) are gathered and sent at its end as one Zenoh message
per block of rovers, each entry encoded and sealed as it would have been on its own. A
subscription to such a key (one rover's, or every rover's with ``*``) hears them in batches too:
each entry is checked as a message on its key is (the batch's kind and block, its proof, its
schema) and refused and counted alone; the entries of rovers nobody subscribed to here are skipped
unread.
"""

from __future__ import annotations

import json
import logging
import math
import threading
import time
from collections import Counter
from collections.abc import Callable
from contextlib import contextmanager, nullcontext
from dataclasses import dataclass, field

from .auth import AuthError, Authenticator, Credentials, load_credentials
from .messages import (MAX_BATCH_ENTRIES, Command, MessageError, Plan, batch_key, batch_of, decode, encode, pack_batch,
                       unpack_batch)

__all__ = ["TransportConfig", "Bus", "MODES", "LOG_EVERY_S", "CLOSE_WAIT_S", "JOIN_TIMEOUT_S", "batching"]

log = logging.getLogger(__name__)

_SIGNED = b'\n{"s":"'  # how the trailer of roverbed.fleet.auth begins

LOG_EVERY_S = 10.0
"""Refused messages are logged at most once per this interval, s (the rest are counted)."""

JOIN_TIMEOUT_S = 10.0
"""A client's default time to join its router at the start, s (:attr:`TransportConfig.join_timeout_s`)."""

MAX_JOIN_TIMEOUT_S = 3600.0

JOIN_RETRY = {"period_init_ms": 100, "period_max_ms": 1000, "period_increase_factor": 2}
"""How often a client tries again to reach its router while it joins (Zenoh's ``connect/retry``):
after 0.1 s, then each wait twice the last, at most 1 s. Zenoh's own default (1 s growing to 4 s)
would leave a program started a moment before its router waiting up to 4 s more than it must."""

CLOSE_WAIT_S = 2.0
"""The longest :meth:`Bus.close` waits for the Zenoh session to close, s. Zenoh's own close sends
its peers a goodbye and waits for its links' senders to finish, up to 10 s before it gives up with
an error; a peer that does not read (a stalled or stopping program with data queued towards it)
holds it that long. Past this bound the close is left to finish, or be cut, at the process's exit,
and the program stops on time (a Ctrl-C, or a launcher's SIGTERM, waits seconds, not ten)."""

MODES = ("peer", "client", "router")
_RELIABLE = (Plan, Command)


@dataclass(frozen=True)
class TransportConfig:
    """How a process joins the network.

    mode : "peer" (default), "client" (through a router) or "router".
    listen, connect : Zenoh endpoints, e.g. ``tcp/127.0.0.1:7447``; empty: Zenoh's defaults.
    multicast : multicast scouting (finding peers on the LAN). Off, nothing is sent to any address
        but the endpoints given.
    fleet : the fleet's name, the second part of every key.
    keys : the fleet's key directory (``roverbed keys init``); None: unauthenticated, anyone on the
        network may command the fleet.
    encrypt : with keys, the plans and states this program sends are encrypted as well.
    join_timeout_s : a client's time to reach its router at the start: it tries again after 0.1 s,
        then at most every second (:data:`JOIN_RETRY`), and fails with an error if it has not
        joined by then (an attempt under way may take Zenoh's 10 s to give up); 0: one attempt
        (Zenoh's default for a client). A program started before its router, or whose first
        attempt is refused, still joins.
    """

    mode: str = "peer"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    multicast: bool = True
    fleet: str = "default"
    keys: str | None = None
    encrypt: bool = False
    join_timeout_s: float = JOIN_TIMEOUT_S

    def __post_init__(self) -> None:
        if not (isinstance(self.join_timeout_s, (int, float)) and not isinstance(self.join_timeout_s, bool)
                and math.isfinite(self.join_timeout_s)
                and 0.0 <= self.join_timeout_s <= MAX_JOIN_TIMEOUT_S):
            raise ValueError(f"`join_timeout_s` must be a number of seconds from 0 to {MAX_JOIN_TIMEOUT_S:g}, "
                             f"got {self.join_timeout_s!r}")
        if self.mode not in MODES:
            raise ValueError(f"`mode` must be one of {', '.join(MODES)}, got {self.mode!r}")
        for name in ("listen", "connect"):
            v = getattr(self, name)
            if isinstance(v, str) or not all(isinstance(e, str) and "/" in e for e in v):
                raise ValueError(f"`{name}` must be a sequence of endpoints like 'tcp/127.0.0.1:7447', got {v!r}")
        if self.mode == "client" and not self.connect and not self.multicast:
            raise ValueError("a client needs a router to `connect` to (or multicast scouting to find one)")

    @classmethod
    def loopback(cls, port: int, *, listen: bool = False, mode: str = "client", fleet: str = "default",
                 keys: str | None = None, encrypt: bool = False,
                 join_timeout_s: float = JOIN_TIMEOUT_S) -> "TransportConfig":
        """Loopback only, multicast off: listen on (router) or connect to ``tcp/127.0.0.1:<port>``."""
        ep = (f"tcp/127.0.0.1:{int(port)}",)
        return cls(mode=mode, listen=ep if listen else (), connect=() if listen else ep, multicast=False,
                   fleet=fleet, keys=None if keys is None else str(keys), encrypt=encrypt,
                   join_timeout_s=join_timeout_s)

    def zenoh_config(self):
        import zenoh

        c = zenoh.Config()
        c.insert_json5("mode", json.dumps(self.mode))
        c.insert_json5("scouting/multicast/enabled", json.dumps(bool(self.multicast)))
        if self.listen:
            c.insert_json5("listen/endpoints", json.dumps(list(self.listen)))
        elif not self.multicast and self.mode != "client":
            # without multicast, an unlisted peer must not fall back to listening on every interface
            c.insert_json5("listen/endpoints", json.dumps(["tcp/127.0.0.1:0"]))
        if self.connect:
            c.insert_json5("connect/endpoints", json.dumps(list(self.connect)))
        if self.mode == "client" and self.join_timeout_s > 0:
            c.insert_json5("connect/timeout_ms", json.dumps(int(round(self.join_timeout_s * 1000))))
            c.insert_json5("connect/retry", json.dumps(JOIN_RETRY))
        return c


@dataclass
class Bus:
    """A Zenoh session for one program. Use as a context manager (the session must be closed).

    role : who this program is, to find its keys when ``config.keys`` is set: "base", "world",
        "positioning", or the ids of the rovers it drives (a rover program); None with keys: a
        program that neither sends nor hears fleet messages (a router). ``credentials`` instead
        of role and keys: credentials already loaded.
    rejected : messages refused (total); refused : the same by reason (:data:`roverbed.fleet.auth.REFUSALS`,
        "invalid" for a message that does not decode, "signed" for an authenticated fleet's message
        heard without keys, "handler" for one its handler refused);
        reasons : the first 100 refusals' texts."""

    config: TransportConfig = field(default_factory=TransportConfig)
    role: object = None
    credentials: Credentials | None = None
    rejected: int = 0
    reasons: list[str] = field(default_factory=list)
    refused: Counter = field(default_factory=Counter)

    def __post_init__(self) -> None:
        import zenoh

        if self.credentials is None and self.config.keys is not None and self.role is not None:
            self.credentials = load_credentials(self.config.keys, self.config.fleet, self.role)
        self.auth = (Authenticator(self.credentials, encrypt=self.config.encrypt) if self.credentials is not None
                     else None)
        self._logged_at = -float("inf")
        self._unlogged = Counter()
        self._zenoh = zenoh
        self._session = zenoh.open(self.config.zenoh_config())
        self._publishers: dict[tuple[str, bool], object] = {}
        self._subscribers: list[object] = []
        self._lock = threading.Lock()
        self._closed = False
        self._gather = threading.local()  # .pending: {batch key: [(key, payload)]} inside batched()
        self._routes: dict[str, tuple[dict, list]] = {}  # batch key subscribed -> ({entry key: [route]}, [route for any])

    @property
    def fleet(self) -> str:
        return self.config.fleet

    @property
    def authenticated(self) -> bool:
        return self.auth is not None

    def publish(self, key_expr: str, message, *, droppable: bool | None = None,
                link: tuple[str, str] | None = None) -> None:
        """Send ``message`` on ``key_expr`` (a declared publisher is kept per key). Streams that are
        sent again at once (states, samples, wheel commands, truth, heartbeats) may be dropped
        under congestion rather than hold up their sender; plans and commands never are.
        ``link`` (hub, peer): who sends to whom on a key outside the fleet's fixed ones
        (:func:`roverbed.fleet.auth.rule`), for an authenticated bus."""
        if droppable is None:
            droppable = not isinstance(message, _RELIABLE)
        self.publish_encoded(key_expr, encode(message), droppable=droppable, link=link)

    def publish_encoded(self, key_expr: str, payload: bytes, *, droppable: bool = True,
                        link: tuple[str, str] | None = None) -> None:
        """Send a message already encoded (:func:`roverbed.fleet.messages.encode` or
        :func:`~roverbed.fleet.messages.encode_rows`) on ``key_expr``, sealed as :meth:`publish` seals it."""
        if self.auth is not None:
            payload = self.auth.seal(key_expr, payload, link=link)
        pending = getattr(self._gather, "pending", None)
        if pending is not None and droppable and link is None:
            bk = batch_key(key_expr)
            if bk is not None:
                pending.setdefault(bk, []).append((key_expr, payload))
                return
        self.publish_raw(key_expr, payload, droppable=droppable)

    @contextmanager
    def batched(self):
        """Within it, this thread's messages on the batched kinds' keys go out as batches at its end
        (module doc; nested, the outermost sends). Batches may be dropped under congestion, as those
        messages may."""
        if getattr(self._gather, "pending", None) is not None:
            yield
            return
        self._gather.pending = {}
        try:
            yield
        finally:
            pending, self._gather.pending = self._gather.pending, None
            for bk, entries in pending.items():
                for i in range(0, len(entries), MAX_BATCH_ENTRIES):  # as many batches as their receivers take
                    self.publish_raw(bk, pack_batch(entries[i:i + MAX_BATCH_ENTRIES]), droppable=True)

    def _publisher(self, key_expr: str, droppable: bool):
        pub = self._publishers.get((key_expr, droppable))
        if pub is None:
            cc = self._zenoh.CongestionControl.DROP if droppable else self._zenoh.CongestionControl.BLOCK
            # orders go at once (express); streams may wait a moment in Zenoh's queue to share a packet
            pub = self._session.declare_publisher(key_expr, congestion_control=cc, express=not droppable)
            self._publishers[(key_expr, droppable)] = pub
        return pub

    def publish_raw(self, key_expr: str, payload: bytes, *, droppable: bool = False) -> None:
        if self._closed:
            return
        self._publisher(key_expr, droppable).put(payload)

    def wait_for_subscribers(self, key_expr: str, timeout_s: float, *, droppable: bool = False) -> bool:
        """Wait until some subscriber matches ``key_expr`` (Zenoh drops what is published before a
        route exists); False if none appeared within ``timeout_s``."""
        pub = self._publisher(key_expr, droppable)
        t_end = time.monotonic() + timeout_s
        while not pub.matching_status.matching:
            if time.monotonic() >= t_end:
                return False
            time.sleep(0.01)
        return True

    def subscribe(self, key_expr: str, handler: Callable[[str, object], None], *, expect: str | None = None,
                  link: tuple[str, str] | None = None) -> None:
        """Call ``handler(key, message)`` for every valid message on ``key_expr`` (wildcards allowed),
        on its own or in a batch (module doc; for the keys ``roverbed/<fleet>/rover/<id or *>/<kind>`` of
        the batched kinds); ``expect`` the message kind; ``link`` as for :meth:`publish`. Called on
        Zenoh's thread: the handler must be quick and thread-safe; a handler refuses a message by
        raising MessageError."""

        def on_sample(sample) -> None:
            k = str(sample.key_expr)
            try:
                payload = sample.payload.to_bytes()
            except Exception as e:  # noqa: BLE001 — whatever arrives must not take the process down
                self._reject(k, "invalid", f"unreadable ({e.__class__.__name__})")
                return
            self._deliver(k, payload, handler, expect, link)

        self._subscribe_batches(key_expr, (handler, expect, link))
        self._subscribers.append(self._session.declare_subscriber(key_expr, on_sample))

    def _subscribe_batches(self, key_expr: str, route: tuple) -> None:
        """Hear the messages on ``key_expr`` that come in batches, too (one Zenoh subscriber per
        batch key, the entries routed by their keys; those of no route here are another program's
        rovers', not read)."""
        p = key_expr.split("/")
        if len(p) == 5 and p[3] == "*":
            b = batch_of("/".join([*p[:3], "0", p[4]]))
            bk, exact = (None if b is None else f"roverbed/{b[0]}/batch/{b[1]}/*"), None
        else:
            bk, exact = batch_key(key_expr), key_expr
        if bk is None:
            return
        routes = self._routes.get(bk)
        if routes is None:
            routes = self._routes[bk] = ({}, [])
            new = True
        else:
            new = False
        if exact is None:
            routes[1].append(route)
        else:
            routes[0].setdefault(exact, []).append(route)
        if not new:
            return

        def on_batch(sample) -> None:
            k = str(sample.key_expr)
            try:
                entries = unpack_batch(sample.payload.to_bytes(), k)
            except MessageError as e:
                self._reject(k, "invalid", str(e))
                return
            except Exception as e:  # noqa: BLE001 — whatever arrives must not take the process down
                self._reject(k, "invalid", f"unreadable batch ({e.__class__.__name__})")
                return
            by_key, anyone = routes
            for ek, payload in entries:
                if batch_key(ek) != k:
                    self._reject(k, "invalid", f"an entry on {ek[:100]!r} in the batch {k} (another kind or block)")
                    continue
                targets = by_key.get(ek, ()) if not anyone else [*by_key.get(ek, ()), *anyone]
                for handler, expect, link in targets:
                    self._deliver(ek, payload, handler, expect, link)

        self._subscribers.append(self._session.declare_subscriber(bk, on_batch))

    def _deliver(self, k: str, payload: bytes, handler, expect: str | None, link) -> None:
        """Open (authenticated bus), decode and check one message on key ``k``, and hand it to
        ``handler``; a refusal is counted by its reason."""
        auth = self.auth
        try:
            if auth is not None:
                payload = auth.open(k, payload, link=link)
            msg = decode(payload, expect)
        except AuthError as e:
            self._reject(k, e.category, str(e))
            return
        except MessageError as e:
            if auth is None and _SIGNED in payload:  # an authenticated fleet's message: this bus has no keys
                self._reject(k, "signed", "a message of an authenticated fleet (this program has no --keys)")
            else:
                self._reject(k, "invalid", str(e))
            return
        except Exception as e:  # noqa: BLE001 — whatever arrives must not take the process down
            self._reject(k, "invalid", f"unreadable ({e.__class__.__name__})")
            return
        try:
            handler(k, msg)
        except MessageError as e:
            self._reject(k, "handler", str(e))
        except Exception as e:  # noqa: BLE001 — a handler's failure must not take the process down
            self._reject(k, "handler", f"handler failed: {e.__class__.__name__}: {e}")

    def _reject(self, key_expr: str, category: str, reason: str) -> None:
        now = time.monotonic()
        with self._lock:
            self.rejected += 1
            self.refused[category] += 1
            if len(self.reasons) < 100:
                self.reasons.append(f"{key_expr}: {reason}")
            self._unlogged[category] += 1
            if now - self._logged_at < LOG_EVERY_S:
                return
            first = self._logged_at == -float("inf")
            self._logged_at, counts, self._unlogged = now, self._unlogged, Counter()
        if first:
            log.warning("refused a message on %s: %s (further refusals are summed up every %g s)", key_expr,
                        reason, LOG_EVERY_S)
        else:
            self._log_counts(counts, f"; the latest on {key_expr}: {reason}")

    @staticmethod
    def _log_counts(counts: Counter, tail: str = "") -> None:
        what = ", ".join(f"{n} {c}" for c, n in counts.most_common())
        log.warning("refused %d messages (%s)%s", sum(counts.values()), what, tail)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        with self._lock:
            counts, self._unlogged = self._unlogged, Counter()
        if counts:
            self._log_counts(counts, " since the last report")
        for s in self._subscribers:
            try:
                s.undeclare()
            except Exception:  # noqa: BLE001 — closing anyway
                pass
        self._close_session()

    def _close_session(self) -> None:
        """Close the Zenoh session, waiting for it at most :data:`CLOSE_WAIT_S`; a close that fails
        or overruns is logged, not raised (the program has stopped either way)."""
        failed = []

        def close() -> None:
            try:
                self._session.close()
            except Exception as e:  # noqa: BLE001 — a close that failed leaves nothing to do
                failed.append(e)

        closer = threading.Thread(target=close, name="zenoh-close", daemon=True)
        closer.start()
        closer.join(CLOSE_WAIT_S)
        if closer.is_alive():
            log.warning("the Zenoh session did not close within %g s (a peer that does not read?): "
                        "left to the process's exit", CLOSE_WAIT_S)
        elif failed:
            log.warning("closing the Zenoh session: %s", failed[0])

    def __enter__(self) -> "Bus":
        return self

    def __exit__(self, *exc) -> None:
        self.close()




def batching(bus):
    """``bus.batched()``, or nothing for a bus that does not batch (a test's)."""
    batched = getattr(bus, "batched", None)
    return batched() if callable(batched) else nullcontext()
