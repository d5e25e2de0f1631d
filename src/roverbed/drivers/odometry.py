"""Positioning from a robot's own odometry, alone or between the fixes of an external source.

A robot's :class:`~roverbed.drivers.base.Odometry` is a pose in its *odometry frame*: the pose it
had when its driver connected. The mission's start pose ties that frame to the room: when a plan
arrives, the robot stands at the plan's start, so the rover program calls :meth:`Anchored.anchor`
with it, and from then on an odometry pose ``o`` maps to the world as

    p_world = p_start + R(θ_start − θ_o,anchor) (p_o − p_o,anchor)         (:func:`odometry_to_world`)

where ``o,anchor`` is the odometry pose at the anchor.

The error model (:class:`OdometryNoise`): each metre driven adds independent error to each floor
axis, so the variance grows linearly with the distance driven ``s`` since the anchor,
``σ² = σ₀² + q s`` — the random-walk model of wheel odometry (encoder quantisation, wheel slip and
ground irregularities are independent from one stretch of floor to the next). The defaults,
σ₀ = 5 mm and q = (1 cm)²/m (1 cm after 1 m, 3.2 cm after 10 m), are those of a skid-steer P3-AT
on a lab floor; a systematic error (a wrong DistConv or width) is not in it — calibrate those
(``roverbed drive``, ``roverbed control circle-test --robot``).

Two sources are built on it:

* :class:`OdometryPositioning` — the robot's odometry as fixes, for a robot with no positioning
  system (``--positioning odometry``);
* :class:`FusedPositioning` — an external source's fixes (an iGPS or motion-capture bridge,
  :class:`roverbed.drivers.external.ExternalPositioning`), and between them, positions dead-reckoned
  from the last one by the odometry (odometry as the prediction between fixes): its covariance is
  that fix's plus the growth above, and dead reckoning ends ``max_coast_s`` or ``max_coast_m``
  after the last external fix, so a lost external source still stops the rover ("fix lost").
  The filter takes each as an independent measurement; it overstates their information by the
  anchor fix's share only, which is small when the external fix is millimetre-accurate.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from .base import Fix, Odometry, Positioning

__all__ = ["Anchored", "OdometryNoise", "OdometryPositioning", "FusedPositioning", "odometry_to_world"]


@runtime_checkable
class Anchored(Protocol):
    """A positioning source whose frame is fixed by the rover's start pose: ``anchor(t, pose)``
    says the robot stands at ``pose`` (3,) x, y (m), heading (rad) at ``t`` (epoch s)."""

    def anchor(self, t: float, pose: np.ndarray) -> None: ...


@dataclass(frozen=True)
class OdometryNoise:
    """sigma0_m : the odometry's position error at the anchor, m (per floor axis).
    q_m2_per_m : variance added per metre driven, m²/m (module doc)."""

    sigma0_m: float = 0.005
    q_m2_per_m: float = 1e-4

    def __post_init__(self) -> None:
        for name in ("sigma0_m", "q_m2_per_m"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise ValueError(f"`{name}` must be a positive number, got {v!r}")

    def variance(self, distance_m) -> np.ndarray:
        """Per-axis variance σ₀² + q s after ``distance_m`` (...,) m driven; shape of the input."""
        return self.sigma0_m ** 2 + self.q_m2_per_m * np.asarray(distance_m, dtype=float)


def odometry_to_world(odo, odo_anchor, world_anchor) -> np.ndarray:
    """Odometry poses ``odo`` (..., 3) x, y, heading in the world, given that the odometry pose
    ``odo_anchor`` (3,) is the world pose ``world_anchor`` (3,) (module doc); shape (..., 3)."""
    odo = np.asarray(odo, dtype=float)
    oa, wa = np.asarray(odo_anchor, dtype=float), np.asarray(world_anchor, dtype=float)
    if odo.shape[-1:] != (3,) or oa.shape != (3,) or wa.shape != (3,):
        raise ValueError(f"Expected `odo` (..., 3), `odo_anchor` and `world_anchor` (3,), got {odo.shape}, "
                         f"{oa.shape}, {wa.shape}.")
    phi = wa[2] - oa[2]
    c, s = math.cos(phi), math.sin(phi)
    d = odo[..., :2] - oa[:2]
    out = np.empty(odo.shape)
    out[..., 0] = wa[0] + c * d[..., 0] - s * d[..., 1]
    out[..., 1] = wa[1] + s * d[..., 0] + c * d[..., 1]
    out[..., 2] = np.angle(np.exp(1j * (odo[..., 2] + phi)))
    return out


def _pose(o: Odometry) -> np.ndarray:
    return np.array([o.x, o.y, o.heading], dtype=float)


def _fix(t: float, xy, variance: float) -> Fix:
    return Fix(float(t), np.array([xy[0], xy[1], 0.0]), np.eye(3) * float(variance), True)


class _OdometryTrack:
    """The robot's new odometry readings (finite, later than the last), with the distance driven."""

    def __init__(self, robot):
        self.robot = robot
        self.last: Odometry | None = None
        self.distance = 0.0
        self.refused = 0

    def read(self) -> Odometry | None:
        """The robot's newest reading if it is new and usable, else None."""
        o = self.robot.odometry()
        if o is None or (self.last is not None and not o.t > self.last.t):
            return None
        if not all(math.isfinite(v) for v in (o.t, o.x, o.y, o.heading)):
            self.refused += 1
            return None
        if self.last is not None:
            self.distance += math.hypot(o.x - self.last.x, o.y - self.last.y)
        self.last = o
        return o


class OdometryPositioning:
    """The odometry of ``robot`` (a :class:`~roverbed.drivers.base.Robot`) as fixes in the world,
    once anchored (module doc); ``noise`` its error model. Nothing before the anchor."""

    def __init__(self, robot, noise: OdometryNoise = OdometryNoise()):
        self._track = _OdometryTrack(robot)
        self.noise = noise
        self._anchor: tuple[np.ndarray, np.ndarray, float] | None = None  # odometry pose, world pose, distance

    def anchor(self, t: float, pose: np.ndarray) -> None:
        o = self._track.robot.odometry()
        if o is not None:
            self._anchor = (_pose(o), np.asarray(pose, dtype=float), self._track.distance)

    def poll(self) -> list[Fix]:
        o = self._track.read()
        if o is None or self._anchor is None:
            return []
        oa, wa, s0 = self._anchor
        w = odometry_to_world(_pose(o), oa, wa)
        return [_fix(o.t, w[:2], self.noise.variance(self._track.distance - s0))]

    def close(self) -> None:
        pass


class FusedPositioning:
    """Fixes of ``external`` (a :class:`~roverbed.drivers.base.Positioning`), and between them
    positions dead-reckoned by ``robot``'s odometry from the last one (module doc), for at most
    ``max_coast_s`` s and ``max_coast_m`` m. The odometry's heading is tied to the world's by the
    anchor (the start pose); before it, or for a robot without odometry, only the external fixes."""

    def __init__(self, external: Positioning, robot, noise: OdometryNoise = OdometryNoise(), *,
                 max_coast_s: float = 1.0, max_coast_m: float = 0.3, history: int = 100):
        self.external = external
        self.noise = noise
        self.max_coast_s, self.max_coast_m = float(max_coast_s), float(max_coast_m)
        self._track = _OdometryTrack(robot)
        self._history: deque[tuple[float, np.ndarray, float]] = deque(maxlen=history)  # t, pose, distance
        self._phi: float | None = None  # world heading − odometry heading
        self._last_ext: Fix | None = None

    def anchor(self, t: float, pose: np.ndarray) -> None:
        o = self._track.robot.odometry()
        if o is not None and math.isfinite(o.heading):
            self._phi = float(pose[2]) - o.heading
        if isinstance(self.external, Anchored):
            self.external.anchor(t, pose)

    def _odometry_at(self, t: float) -> tuple[np.ndarray, float] | None:
        """The odometry pose and distance at ``t``, interpolated in the readings held (None: outside)."""
        h = self._history
        if not h or not h[0][0] <= t <= h[-1][0]:
            return None
        ts = np.array([r[0] for r in h])
        j = int(np.searchsorted(ts, t))
        if ts[j] == t or j == 0:
            return h[j][1], h[j][2]
        (t0, p0, s0), (t1, p1, s1) = h[j - 1], h[j]
        a = (t - t0) / (t1 - t0)
        dh = math.remainder(p1[2] - p0[2], math.tau)
        return np.array([*(p0[:2] + a * (p1[:2] - p0[:2])), p0[2] + a * dh]), s0 + a * (s1 - s0)

    def poll(self) -> list[Fix]:
        o = self._track.read()
        if o is not None:
            self._history.append((o.t, _pose(o), self._track.distance))
        out = self.external.poll()
        good = [f for f in out if f.ok]
        if good:
            newest = max(good, key=lambda f: f.t)
            if self._last_ext is None or newest.t > self._last_ext.t:
                self._last_ext = newest
        ext = self._last_ext
        if o is None or ext is None or self._phi is None or not o.t > ext.t or o.t - ext.t > self.max_coast_s:
            return out
        at = self._odometry_at(ext.t)
        if at is None:
            return out
        pose_at, s_at = at
        driven = self._track.distance - s_at
        if driven > self.max_coast_m:
            return out
        world_at = np.array([ext.position[0], ext.position[1], pose_at[2] + self._phi])
        w = odometry_to_world(_pose(o), pose_at, world_at)
        cov = np.array(ext.covariance, dtype=float)
        cov[:2, :2] += np.eye(2) * self.noise.variance(driven)
        return out + [Fix(o.t, np.array([w[0], w[1], ext.position[2]]), cov, True)]

    def close(self) -> None:
        self.external.close()
