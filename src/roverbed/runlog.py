"""Run logs: every run — simulated or live — recorded as an MCAP file, the format robotics tools
(Foxglove, the mcap CLI) open. Metrics and figures are computed from the record.

A log holds JSON messages on topics. Each message is one time step of one kind of data for a set
of rovers: ``{"t": seconds, "rover": [ids…], <field>: [per-rover values…], …}`` — arrays have the
rover axis first. Topics used by roverbed (producers add fields; readers ignore what they do not
know):

    /run             once: what ran (scenario text, seed, configuration)
    /rover/truth     true pose of simulated rovers: position, heading, speed
    /rover/sensor    receiver samples: sweep angles
    /rover/fix       position fixes: position, covariance, status
    /rover/estimate  estimator output: position, velocity, heading, health
    /rover/command   wheel commands: v, dv, and the guidance state
    /rover/plan      plans as dispatched: waypoints, speed, start time

Writing is streamed: messages go into compressed chunks, and :meth:`RunLogWriter.flush` closes the
chunk in progress and flushes the file, so a run killed half-way leaves a log that
:func:`read_log` reads up to its last flush.
"""

from __future__ import annotations

import json
import math
from collections import defaultdict
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ._json import plain
from ._validate import InputError

__all__ = ["RunLogWriter", "RunLog", "read_log", "FORMAT_VERSION"]

FORMAT_VERSION = 1
_PROFILE = "roverbed"
_SCHEMA = json.dumps({"type": "object", "description": "roverbed batch message: t (s), rover ids, per-rover fields"})


class RunLogWriter:
    """Stream messages into an MCAP file. Use as a context manager, or call :meth:`close`."""

    def __init__(self, path: str | Path, *, metadata: Mapping[str, str] | None = None, chunk_size: int = 256 * 1024):
        from mcap.writer import CompressionType, Writer

        self.path = Path(path)
        try:
            self._file = open(self.path, "wb")
        except OSError as e:
            raise InputError(f"{self.path}: cannot write run log ({e.strerror})") from None
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._writer.start(profile=_PROFILE, library="roverbed")
        self._schema = self._writer.register_schema("roverbed.Batch", "jsonschema", _SCHEMA.encode())
        self._channels: dict[str, int] = {}
        self._seq = 0
        self._closed = False
        meta = {"format_version": str(FORMAT_VERSION)}
        meta.update({str(k): str(v) for k, v in (metadata or {}).items()})
        self._writer.add_metadata("roverbed", meta)

    def write(self, topic: str, t: float, **fields: Any) -> None:
        """One message on ``topic`` at time ``t`` (s); field values are numbers, strings or arrays."""
        if self._closed:
            raise ValueError("the run log is closed")
        ch = self._channels.get(topic)
        if ch is None:
            ch = self._writer.register_channel(topic, "json", self._schema)
            self._channels[topic] = ch
        data = {"t": float(t)}
        data.update({k: plain(v) for k, v in fields.items()})
        ns = int(round(float(t) * 1e9))
        self._seq += 1
        self._writer.add_message(ch, log_time=max(ns, 0), data=json.dumps(data, separators=(",", ":")).encode(),
                                 publish_time=max(ns, 0), sequence=self._seq)

    def flush(self) -> None:
        """Close the chunk in progress and flush the file: everything so far survives a crash."""
        if not self._closed:
            self._writer.flush()

    def close(self) -> None:
        if not self._closed:
            self._writer.finish()
            self._file.close()
            self._closed = True

    def __enter__(self) -> "RunLogWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@dataclass
class RunLog:
    """A run log read back: ``messages[topic]`` is the list of decoded messages in log order;
    ``complete`` is False for a log cut short (a killed run)."""

    path: Path
    metadata: dict[str, str]
    messages: dict[str, list[dict]] = field(default_factory=dict)
    complete: bool = True

    @property
    def topics(self) -> list[str]:
        return sorted(self.messages)

    def table(self, topic: str, fields: list[str] | None = None) -> dict[str, np.ndarray]:
        """Stack a topic's messages: ``t`` (K,), ``rover`` (K, R) and each field (K, R, …).

        Messages must carry the same rovers (the case for every roverbed producer); missing
        values (``null``) become NaN.
        """
        msgs = self.messages.get(topic, [])
        if not msgs:
            raise InputError(f"{self.path}: no messages on {topic}")
        keys = fields or [k for k in msgs[0] if k != "t"]
        out = {"t": np.array([m["t"] for m in msgs], dtype=float)}
        for k in keys:
            try:
                values = [_none_to_nan(m[k]) for m in msgs]
            except KeyError:
                raise InputError(f"{self.path}: topic {topic}: field '{k}' is missing in some messages") from None
            try:
                out[k] = np.array(values, dtype=np.int64 if k == "rover" else float)
            except (TypeError, ValueError):
                try:
                    out[k] = np.array(values, dtype=object)
                except ValueError as e:
                    raise InputError(f"{self.path}: topic {topic}: field '{k}' is ragged ({e})") from None
        return out


def _none_to_nan(v: Any) -> Any:
    if v is None:
        return math.nan
    if isinstance(v, list):
        return [_none_to_nan(x) for x in v]
    return v


def read_log(path: str | Path) -> RunLog:
    """Read a run log, also one cut short by a crash (up to its last complete record)."""
    from mcap.records import Channel, Message, Metadata
    from mcap.stream_reader import StreamReader

    path = Path(path)
    try:
        f = open(path, "rb")
    except FileNotFoundError:
        raise InputError(f"{path}: no such run log") from None
    except OSError as e:
        raise InputError(f"{path}: cannot read run log ({e.strerror})") from None
    log = RunLog(path, {})
    topics: dict[int, str] = {}
    messages: dict[str, list[dict]] = defaultdict(list)
    with f:
        try:
            for rec in StreamReader(f, validate_crcs=False).records:
                if isinstance(rec, Channel):
                    topics[rec.id] = rec.topic
                elif isinstance(rec, Message):
                    messages[topics[rec.channel_id]].append(json.loads(rec.data))
                elif isinstance(rec, Metadata) and rec.name == "roverbed":
                    log.metadata = dict(rec.metadata)
        except Exception:  # noqa: BLE001 — a file cut short may end inside any record, with any error
            log.complete = False
    if not log.metadata:
        raise InputError(f"{path}: not a roverbed run log (no roverbed metadata)")
    log.messages = dict(messages)
    return log
