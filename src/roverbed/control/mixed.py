"""Rovers of different kinds in one batch: each row driven by its own kind's control law.

A mixed mission (P3-ATs and blimps, say) runs as one onboard batch, so its controller is a
composite: :class:`MixedController` holds one :class:`~roverbed.control.protocol.Controller` per
kind and the kind of every rover, and at each tick hands each member the rows of its rovers. The
kind of a row travels in the composite's own state (column 0), so the sub-batches the onboard
software takes of a batch keep every row with its law. Commands are padded with zeros to the
widest member's ``command_dim`` (the mixed vehicle, :class:`roverbed.vehicles.MixedVehicle`, reads
each row's own columns); a member's state is kept flattened beside the kind, NaN-padded.
"""

from __future__ import annotations

import numpy as np

from .guidance import Plan, PlanState
from .protocol import ControlStep, Controller, Estimate

__all__ = ["MixedController"]


class MixedController:
    """Members ``controllers`` (one per kind) and ``kinds`` (R,) the member index of every rover."""

    def __init__(self, controllers, kinds):
        self.controllers = tuple(controllers)
        if not self.controllers or not all(isinstance(c, Controller) for c in self.controllers):
            raise TypeError("`controllers` must be Controller instances")
        self.kinds = np.asarray(kinds, dtype=np.int64)
        if self.kinds.ndim != 1 or self.kinds.size < 1 or self.kinds.min() < 0 \
                or self.kinds.max() >= len(self.controllers):
            raise ValueError(f"`kinds` must be indices into the {len(self.controllers)} controllers")
        self.command_dim = max(int(c.command_dim) for c in self.controllers)
        self._shapes: list[tuple[int, ...] | None] = [None] * len(self.controllers)
        self._width = 0

    def initial_state(self, count: int) -> np.ndarray:
        if count != self.kinds.size:
            raise ValueError(f"this MixedController is for {self.kinds.size} rovers, not {count}")
        parts = []
        for k, c in enumerate(self.controllers):
            n = int((self.kinds == k).sum())
            s = c.initial_state(n) if n else None
            self._shapes[k] = None if s is None else np.asarray(s).shape[1:]
            parts.append(s)
        self._width = max((int(np.prod(sh)) for sh in self._shapes if sh is not None), default=0)
        state = np.full((count, 1 + self._width), np.nan)
        state[:, 0] = self.kinds
        for k, s in enumerate(parts):
            if s is not None:
                flat = np.asarray(s, dtype=float).reshape(s.shape[0], -1)
                state[self.kinds == k, 1:1 + flat.shape[1]] = flat
        return state

    def step(self, plan: Plan, plan_state: PlanState, estimate: Estimate, state) -> ControlStep:
        b = plan_state.target.shape[0]
        kinds = state[:, 0].astype(np.int64)
        command = np.zeros((b, self.command_dim))
        target, origin, done = plan_state.target.copy(), plan_state.origin.copy(), plan_state.done.copy()
        heading_desired, cross_track = np.full(b, np.nan), np.full(b, np.nan)
        new_state = state.copy()
        for k, c in enumerate(self.controllers):
            idx = np.flatnonzero(kinds == k)
            if idx.size == 0:
                continue
            shape = self._shapes[k]
            sub_state = None if shape is None else state[idx, 1:1 + int(np.prod(shape))].reshape((idx.size, *shape))
            sub = c.step(plan.rows(idx), PlanState(plan_state.target[idx], plan_state.origin[idx],
                                                   plan_state.done[idx]),
                         Estimate(*(getattr(estimate, f)[idx] for f in ("t", "position", "velocity", "heading",
                                                                        "altitude"))), sub_state)
            command[idx, :c.command_dim] = sub.command
            target[idx], origin[idx], done[idx] = sub.plan_state.target, sub.plan_state.origin, sub.plan_state.done
            if sub.heading_desired is not None:
                heading_desired[idx] = sub.heading_desired
            if sub.cross_track is not None:
                cross_track[idx] = sub.cross_track
            if shape is not None:
                new_state[idx, 1:1 + int(np.prod(shape))] = np.asarray(sub.state, dtype=float).reshape(idx.size, -1)
        return ControlStep(command, PlanState(target, origin, done), new_state, heading_desired, cross_track)
