"""The run-log reader: a log read back, and its topics stacked into arrays by the declared names."""

from __future__ import annotations

import json
import math
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .._validate import InputError
from .schema import TOPICS, Topic

__all__ = ["RunLog", "read_log"]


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

    def table(self, topic: str | Topic, fields: list[str] | None = None) -> dict[str, np.ndarray]:
        """Stack a topic's messages: ``t`` (K,), ``rover`` (K, R) and each field (K, R, …).

        ``fields``: the fields wanted (default: all the first message has); on a declared topic
        each must be one of its declared fields (or ``rover``), else
        :class:`~roverbed.runlog.schema.SchemaError` names it. Messages must carry the same rovers
        (the case for every roverbed producer); missing values (``null``) become NaN.
        """
        name = topic.name if isinstance(topic, Topic) else topic
        declared = TOPICS.get(name)
        if declared is not None and fields is not None:
            for k in fields:
                if k != "rover":
                    declared.field(k)
        msgs = self.messages.get(name, [])
        if not msgs:
            raise InputError(f"{self.path}: no messages on {name}")
        keys = fields or [k for k in msgs[0] if k != "t"]
        out = {"t": np.array([m["t"] for m in msgs], dtype=float)}
        for k in keys:
            try:
                values = [_none_to_nan(m[k]) for m in msgs]
            except KeyError:
                raise InputError(f"{self.path}: topic {name}: field '{k}' is missing in some messages") from None
            try:
                out[k] = np.array(values, dtype=np.int64 if k == "rover" else float)
            except (TypeError, ValueError):
                try:
                    out[k] = np.array(values, dtype=object)
                except ValueError as e:
                    raise InputError(f"{self.path}: topic {name}: field '{k}' is ragged ({e})") from None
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
