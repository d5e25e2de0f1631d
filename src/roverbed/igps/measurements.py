"""Recorded receiver measurements (CSV) in, fixes (CSV) out — how real receiver data comes in.

Measurements file: UTF-8 CSV with a header line; lines starting with ``#`` are comments. One row is
what one receiver saw of one transmitter at one time; the rows with the same time and receiver
form one fix. Columns (in any order), either with angles::

    time_s,receiver,transmitter,azimuth_deg,elevation_deg

(azimuth and elevation of the receiver in the transmitter's own frame, degrees — what a receiver's
position computing engine reports per transmitter), or with timings::

    time_s,receiver,transmitter,t1_s,t2_s

(seconds from the transmitter's strobe to the pulse of fan 1 and of fan 2). ``receiver`` is any
name without commas; ``transmitter`` is the id in the room file. An empty angle or timing cell
means the transmitter was not seen.

Fixes file::

    time_s,receiver,status,x_m,y_m,z_m,std_x_mm,std_y_mm,std_z_mm,cov_xx,cov_xy,cov_xz,cov_yy,cov_yz,cov_zz,
    rms_residual_arcsec,chi2,dof,transmitters

with the covariance in m², ``status`` the :class:`~roverbed.igps.fix.FixStatus` name, and
``transmitters`` the ids used, separated by ``;``. Rows without a fix have empty numbers.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .._validate import InputError, read_text
from ..units import ARCSEC, DEG
from .fix import FixResult, FixStatus
from .geometry import sweep_from_azel, sweep_from_timings
from .room import Room

__all__ = ["MeasurementTable", "read_measurements", "write_measurements", "format_fixes"]

_KEYS = ("time_s", "receiver", "transmitter")
_KINDS = {"angles": ("azimuth_deg", "elevation_deg"), "timings": ("t1_s", "t2_s")}


@dataclass(frozen=True)
class MeasurementTable:
    """Measurements grouped into fixes: time (B,), receiver names (B,), sweep angles (B, M, 2)."""

    time: np.ndarray
    receiver: np.ndarray
    sweep: np.ndarray
    kind: str


def _data_lines(text: str):
    for n, line in enumerate(text.splitlines(), start=1):
        if line.strip() and not line.lstrip().startswith("#"):
            yield n, line


def read_measurements(path: str | Path, room: Room) -> MeasurementTable:
    """Read a measurements file; every error names the file, line and column."""
    path = Path(path)
    text = read_text(path, "measurements")
    lines = list(_data_lines(text))
    if not lines:
        raise InputError(f"{path}: no header line (expected {','.join(_KEYS)},azimuth_deg,elevation_deg "
                         f"or {','.join(_KEYS)},t1_s,t2_s)")
    header_no, header_line = lines[0]
    header = [h.strip() for h in next(csv.reader([header_line]))]
    for key in _KEYS:
        if key not in header:
            raise InputError(f"{path}:{header_no}: missing column '{key}'")
    kinds = [k for k, cols in _KINDS.items() if all(c in header for c in cols)]
    if len(kinds) != 1:
        raise InputError(f"{path}:{header_no}: expected either the columns azimuth_deg,elevation_deg "
                         f"or t1_s,t2_s (exactly one pair)")
    kind = kinds[0]
    cols = {name: header.index(name) for name in _KEYS + _KINDS[kind]}
    M = len(room)
    groups: dict[tuple[float, str], np.ndarray] = {}
    seen: set[tuple[tuple[float, str], int]] = set()
    for n, line in lines[1:]:
        row = next(csv.reader([line]))
        where = f"{path}:{n}"
        if len(row) != len(header):
            raise InputError(f"{where}: expected {len(header)} fields, got {len(row)}")

        def number(col: str, allow_empty: bool = False) -> float:
            cell = row[cols[col]].strip()
            if cell == "" and allow_empty:
                return math.nan
            try:
                v = float(cell)
            except ValueError:
                raise InputError(f"{where}: column {col}: '{cell}' is not a number") from None
            if not math.isfinite(v):
                raise InputError(f"{where}: column {col}: '{cell}' is not a finite number")
            return v

        t = number("time_s")
        receiver = row[cols["receiver"]].strip()
        if not receiver:
            raise InputError(f"{where}: column receiver is empty")
        try:
            tid = int(row[cols["transmitter"]].strip())
        except ValueError:
            raise InputError(f"{where}: column transmitter: '{row[cols['transmitter']]}' is not an integer id") from None
        hits = np.flatnonzero(room.ids == tid)
        if hits.size == 0:
            raise InputError(f"{where}: column transmitter: room '{room.name}' has no transmitter {tid}")
        i = int(hits[0])
        a, b = (number(c, allow_empty=True) for c in _KINDS[kind])
        if math.isnan(a) != math.isnan(b):
            raise InputError(f"{where}: give both {' and '.join(_KINDS[kind])}, or neither")
        if kind == "angles" and not math.isnan(a):
            if not -360.0 <= a <= 360.0:
                raise InputError(f"{where}: column azimuth_deg: {a:g} is out of range [-360, 360]")
            if not -90.0 <= b <= 90.0:
                raise InputError(f"{where}: column elevation_deg: {b:g} is out of range [-90, 90]")
        if kind == "timings" and not math.isnan(a):
            period = 1.0 / room.spin_hz[i]
            for col, v in zip(_KINDS[kind], (a, b)):
                if not 0.0 <= v < period:
                    raise InputError(f"{where}: column {col}: {v:g} s is outside one revolution "
                                     f"[0, {period:.6g}) of transmitter {tid}")
        key = (t, receiver)
        g = groups.setdefault(key, np.full((M, 2), np.nan))
        if (key, i) in seen:
            raise InputError(f"{where}: transmitter {tid} appears twice for receiver '{receiver}' at time {t:g}")
        seen.add((key, i))
        g[i] = (a, b)
    if not groups:
        raise InputError(f"{path}: no measurements after the header")
    keys = sorted(groups, key=lambda k: (k[0], k[1]))
    raw = np.array([groups[k] for k in keys])
    if kind == "angles":
        sweep = sweep_from_azel(room, raw[..., 0] * DEG, raw[..., 1] * DEG)
        seen = np.isfinite(raw).all(axis=-1)
        if np.any(seen & ~np.isfinite(sweep).all(axis=-1)):
            k = int(np.argwhere(seen & ~np.isfinite(sweep).all(axis=-1))[0][0])
            raise InputError(f"{path}: receiver '{keys[k][1]}' at time {keys[k][0]:g}: an elevation is outside "
                             f"the fan beams' coverage")
    else:
        sweep = sweep_from_timings(room, raw)
    return MeasurementTable(np.array([k[0] for k in keys]), np.array([k[1] for k in keys], dtype=object), sweep, kind)


def write_measurements(path_or_buffer, room: Room, time: np.ndarray, receiver: np.ndarray, sweep: np.ndarray,
                       kind: str = "angles") -> None:
    """Write sweep angles (B, M, 2) as a measurements file (the format :func:`read_measurements` reads)."""
    from .geometry import azel_from_sweep, timings_from_sweep

    if kind not in _KINDS:
        raise ValueError(f"`kind` must be one of {', '.join(_KINDS)}, got {kind!r}")
    if kind == "angles":
        az, el = azel_from_sweep(room, sweep)
        cols = np.stack([np.degrees(az), np.degrees(el)], axis=-1)
        fmt = "{:.9f}"
    else:
        cols = timings_from_sweep(room, sweep)
        fmt = "{:.12e}"
    own = isinstance(path_or_buffer, (str, Path))
    f = open(path_or_buffer, "w", encoding="utf-8", newline="") if own else path_or_buffer
    try:
        f.write("# roverbed iGPS measurements\n")
        f.write(",".join(_KEYS + _KINDS[kind]) + "\n")
        for k in range(len(time)):
            for i, tid in enumerate(room.ids):
                a, b = cols[k, i]
                cells = ("", "") if not (np.isfinite(a) and np.isfinite(b)) else (fmt.format(a), fmt.format(b))
                f.write(f"{time[k]:.6f},{receiver[k]},{tid},{cells[0]},{cells[1]}\n")
    finally:
        if own:
            f.close()


_FIX_HEADER = ("time_s,receiver,status,x_m,y_m,z_m,std_x_mm,std_y_mm,std_z_mm,cov_xx,cov_xy,cov_xz,cov_yy,cov_yz,"
               "cov_zz,rms_residual_arcsec,chi2,dof,transmitters")


def format_fixes(room: Room, time: np.ndarray, receiver: np.ndarray, fixes: FixResult) -> str:
    """The fixes file (see the module docstring) as text."""
    out = io.StringIO()
    out.write(_FIX_HEADER + "\n")
    for k in range(len(fixes)):
        status = FixStatus(int(fixes.status[k])).name
        if fixes.ok[k]:
            p = fixes.position[k]
            C = fixes.covariance[k]
            std = np.sqrt(np.diag(C)) * 1e3
            nums = [f"{v:.6f}" for v in p] + [f"{v:.4f}" for v in std] + \
                   [f"{C[a, b]:.6e}" for a, b in ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))] + \
                   [f"{fixes.rms_residual[k] / ARCSEC:.4f}", f"{fixes.chi2[k]:.4f}", str(int(fixes.dof[k]))]
            used = ";".join(str(t) for t in room.ids[fixes.used[k]])
        else:
            nums = [""] * 16
            used = ""
        out.write(",".join([f"{time[k]:.6f}", str(receiver[k]), status] + nums + [used]) + "\n")
    return out.getvalue()
