"""Shared test helpers: plain, independent re-implementations of the conventions the code documents.

Nothing here calls roverbed's numerics; the rotation matrices and fan vectors are written out from
the definitions in the room-file documentation (Q = Rz·Ry·Rx, n0 = Rz(off)·Ry(con)·Rx(slant)·ey,
f0 = Rz(off)·Ry(con)·ex) so that tests compare the code against them.
"""

from __future__ import annotations

import importlib.util
import math
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

# the fleet's test helpers (a fake bus, process runners), importable as `fleetprocs` by any test
# module (the suite imports test files by path)
_spec = importlib.util.spec_from_file_location("fleetprocs", Path(__file__).parent / "fleet" / "fleetprocs.py")
sys.modules["fleetprocs"] = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(sys.modules["fleetprocs"])


# Tests on the wall clock — real processes on loopback, robots emulated at their firmware's timing,
# loops and watchdogs measured in real seconds — run one after another on one pytest-xdist worker
# (the suite runs on two: pyproject's addopts), while the other worker runs the rest: two of them
# side by side on a 2-core machine would make each other's loops late.
WALL_CLOCK_MODULES = ("tests/drivers/", "tests/fleet/test_processes.py", "tests/fleet/test_fleet_cli.py",
                      "tests/fleet/test_replan_live.py", "tests/fleet/test_rogue_live.py",
                      "tests/fleet/test_avoidance_live.py", "tests/fleet/test_faults.py",
                      "tests/fleet/test_rover_control.py", "tests/fleet/test_lost_stop.py", "tests/testbed/",
                      "tests/view/test_browser")


def pytest_collection_modifyitems(config, items):
    root = Path(__file__).parent.parent
    for item in items:
        where = Path(item.fspath).resolve().relative_to(root).as_posix()
        if where.startswith(WALL_CLOCK_MODULES):
            item.add_marker(pytest.mark.xdist_group("wall_clock"))


def rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def pose_matrix(tx: dict) -> np.ndarray:
    """Q = Rz(rz)·Ry(ry)·Rx(rx) of a room-file transmitter table (degrees)."""
    r = [math.radians(tx.get(k, 0.0)) for k in ("rx_deg", "ry_deg", "rz_deg")]
    return rot_z(r[2]) @ rot_y(r[1]) @ rot_x(r[0])


DEFAULT_FAN_TABLES = [{"slant_deg": 30.0, "conical_deg": 0.0, "offset_deg": 0.0},
                      {"slant_deg": -30.0, "conical_deg": 0.0, "offset_deg": 90.0}]


def fan_vectors(tx: dict) -> tuple[np.ndarray, np.ndarray]:
    """(n0, f0), each (2, 3): fan normals and centre rays at head angle 0, transmitter frame."""
    n0, f0 = np.empty((2, 3)), np.empty((2, 3))
    for j, fan in enumerate(tx.get("fans", DEFAULT_FAN_TABLES)):
        head = rot_z(math.radians(fan.get("offset_deg", 0.0))) @ rot_y(math.radians(fan.get("conical_deg", 0.0)))
        n0[j] = head @ rot_x(math.radians(fan["slant_deg"])) @ np.array([0.0, 1.0, 0.0])
        f0[j] = head @ np.array([1.0, 0.0, 0.0])
    return n0, f0


def position(tx: dict) -> np.ndarray:
    return np.array([tx["x"], tx["y"], tx["z"]], dtype=float)


def local_points(tx: dict, points: np.ndarray) -> np.ndarray:
    """Room-frame points (B, 3) → the transmitter's frame (B, 3)."""
    return (np.asarray(points) - position(tx)) @ pose_matrix(tx)


def elevation(tx: dict, points: np.ndarray) -> np.ndarray:
    """Elevation (rad) of room-frame points above the transmitter's spin plane, (B,)."""
    r = local_points(tx, points)
    return np.arctan2(r[:, 2], np.hypot(r[:, 0], r[:, 1]))


def random_tx_dict(rng: np.random.Generator, tid: int, spin_hz: float, *, random_fans: bool) -> dict:
    """A transmitter at a random pose (any orientation, spin axis tilted anywhere)."""
    tx = {"id": tid, "x": float(rng.uniform(-10, 10)), "y": float(rng.uniform(-10, 10)),
          "z": float(rng.uniform(-3, 5)), "rx_deg": float(rng.uniform(-180, 180)),
          "ry_deg": float(rng.uniform(-90, 90)), "rz_deg": float(rng.uniform(-180, 180)), "spin_hz": spin_hz}
    if random_fans:
        s1, s2 = rng.uniform(20, 40), -rng.uniform(20, 40)
        if rng.random() < 0.5:
            s1, s2 = -s1, -s2
        tx["fans"] = [{"slant_deg": float(s1), "conical_deg": float(rng.uniform(-5, 5)),
                       "offset_deg": float(rng.uniform(-180, 180))},
                      {"slant_deg": float(s2), "conical_deg": float(rng.uniform(-5, 5)),
                       "offset_deg": float(rng.uniform(-180, 180))}]
    return tx


def points_around(rng: np.random.Generator, tx: dict, n: int, el_max_deg: float,
                  el_min_deg: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """n room-frame points all around a transmitter: azimuth stratified over the full turn, elevation
    with el_min ≤ |e| ≤ el_max on both sides of the spin plane, range 0.3–20 m.

    Returns (points (n, 3), azimuth (n,), elevation (n,)) — azimuth and elevation in the transmitter frame.
    """
    az = (np.arange(n) + rng.random(n)) * (2 * np.pi / n)
    sign = np.where(np.arange(n) % 2 == 0, 1.0, -1.0)
    el = sign * np.radians(rng.uniform(el_min_deg, el_max_deg, n))
    dist = rng.uniform(0.3, 20.0, n)
    local = dist[:, None] * np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=-1)
    pts = position(tx) + local @ pose_matrix(tx).T
    return pts, az, el


def wrap(a: np.ndarray) -> np.ndarray:
    """Angle(s) wrapped to [−π, π)."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


@pytest.fixture
def truth() -> SimpleNamespace:
    """The independent helpers above, as one namespace."""
    return SimpleNamespace(rot_x=rot_x, rot_y=rot_y, rot_z=rot_z, pose_matrix=pose_matrix, fan_vectors=fan_vectors,
                           position=position, local_points=local_points, elevation=elevation,
                           random_tx_dict=random_tx_dict, points_around=points_around, wrap=wrap,
                           default_fans=DEFAULT_FAN_TABLES)
