"""Metrics of the example experiments, from a run's log (its true poses): how well a formation
kept its slots, and how closely a party gathered. Like :mod:`roverbed.analysis.metrics`, they
read only the log, so a live run is measured as a simulated one."""

from __future__ import annotations

import math

import numpy as np

from roverbed.runlog import RunLog

__all__ = ["formation_error", "gathering"]


def _truth(log: RunLog):
    msgs = log.messages["/rover/truth"]
    ids = np.asarray(msgs[0]["rover"], dtype=np.int64)
    t = np.array([m["time"] for m in msgs], dtype=float)
    x = np.array([m["x"] for m in msgs], dtype=float)
    y = np.array([m["y"] for m in msgs], dtype=float)
    h = np.array([m["heading"] for m in msgs], dtype=float)
    return ids, t, np.stack([x, y], axis=-1), h


def formation_error(log: RunLog, leader: int, offsets: dict, t_from: float = 0.0, **_) -> dict:
    """Followers' distance from their slots (``offsets``: {id: [ahead, left]} m in the leader's
    frame, from the leader's TRUE pose), over the samples from ``t_from`` s until the leader
    stops moving: ``formation_rms_m``, ``formation_max_m``, and per follower ``per_rover``."""
    ids, t, pos, h = _truth(log)
    col = {int(r): j for j, r in enumerate(ids)}
    lj = col[int(leader)]
    lp, lh = pos[:, lj], h[:, lj]
    step = np.hypot(*np.diff(lp, axis=0).T)
    moving = np.concatenate([[False], step > 1e-4])
    last_move = np.flatnonzero(moving)
    t_end = t[last_move[-1], lj] if last_move.size else -math.inf
    rows = np.isfinite(t[:, lj]) & (t[:, lj] >= t_from) & (t[:, lj] <= t_end)
    per = {}
    errs = []
    for f, off in offsets.items():
        off = np.asarray(off, dtype=float)
        c, s = np.cos(lh[rows]), np.sin(lh[rows])
        slot = lp[rows] + np.stack([c * off[0] - s * off[1], s * off[0] + c * off[1]], axis=-1)
        e = np.hypot(*(pos[rows, col[int(f)]] - slot).T)
        per[str(f)] = {"rms_m": float(np.sqrt(np.mean(e ** 2))), "max_m": float(e.max())}
        errs.append(e)
    e = np.concatenate(errs)
    return {"formation_rms_m": float(np.sqrt(np.mean(e ** 2))), "formation_max_m": float(e.max()),
            "samples": int(rows.sum()), "per_rover": per}


def gathering(log: RunLog, within_m: float = 1.0) -> dict:
    """How a party gathered: ``final_spread_m`` (the largest distance of a rover from the party's
    centroid at the end), ``gathered_s`` (the first time every rover was within ``within_m`` of
    the centroid; NaN: never) and ``centroid`` where they met."""
    ids, t, pos, _ = _truth(log)
    ok = np.isfinite(pos).all(axis=(1, 2))
    pos, tt = pos[ok], np.nanmax(t[ok], axis=1)
    centre = pos.mean(axis=1, keepdims=True)
    spread = np.hypot(*(pos - centre).transpose(2, 0, 1)).max(axis=1)
    inside = np.flatnonzero(spread <= within_m)
    return {"final_spread_m": float(spread[-1]), "gathered_s": float(tt[inside[0]]) if inside.size else math.nan,
            "centroid": [float(v) for v in centre[-1, 0]]}
