"""The compiled safety filter and deadlock breaker against their numpy references
(:func:`roverbed.avoidance.filter._safety_filter_reference`, ``_escape_update_reference``): the
same results on random crowds that reach every branch — stale, NaN and missing neighbours, fewer
neighbours than ``k``, ties in distance, walls and keep-out discs in range and out, parked rovers
making way, detours, rovers unsure of their heading (at the default bound and moved), boxes with no feasible command, blocked
rovers."""

import itertools
from dataclasses import replace

import numpy as np
import pytest
import scipy.spatial
from scipy.spatial import cKDTree

from roverbed.avoidance import (AvoidanceConfig, EscapeState, Neighbours, escape_update, safety_filter,
                                select_neighbours)
from roverbed.avoidance import _kernel
from roverbed.avoidance import filter as filter_module
from roverbed.avoidance.filter import _escape_update_reference, _safety_filter_reference


def _crowd(rng):
    """A random call of the filter: (cfg, own ids, position, heading, command, keywords)."""
    r = int(rng.integers(1, 30))
    side = rng.uniform(2.0, 8.0) * (1.0 if rng.random() < 0.5 else 4.0)
    pos = rng.uniform(0.0, side, (r, 2))
    if r > 3:
        pos[1] = pos[0] + rng.uniform(-0.3, 0.3, 2)          # two rovers overlapping
        pos[3] = pos[2]                                      # two at one point: ties in distance
    heading = rng.uniform(-np.pi, np.pi, r)
    cmd = np.stack([rng.uniform(-0.1, 0.7, r), rng.uniform(-0.4, 0.4, r)], 1)
    cmd[rng.random(r) < 0.15] = 0.0
    ids = np.arange(r) + 10
    extra = int(rng.integers(0, 5))                          # neighbours that are not among the rovers
    n = r + extra
    npos = np.concatenate([pos, rng.uniform(0.0, side, (extra, 2))])
    npos += rng.normal(0.0, 0.05, (n, 2)) * (rng.random((n, 1)) < 0.5)   # states late: not where they are
    nid = np.concatenate([ids, 100 + np.arange(extra)])
    perm = rng.permutation(n)
    npos, nid = npos[perm], nid[perm]
    npos[rng.random(n) < 0.1] = np.nan                       # never heard
    vel = rng.normal(0.0, 0.2, (n, 2)) * (rng.random((n, 1)) < 0.7)
    vel[rng.random(n) < 0.05] = np.nan
    age = rng.uniform(0.0, 0.4, n)
    age[rng.random(n) < 0.05] = np.nan
    age[rng.random(n) < 0.03] = np.inf
    done = rng.random(n) < 0.4 if rng.random() < 0.7 else None
    nb = Neighbours(nid, npos, vel, age, 0.3 + rng.uniform(0.0, 0.1, n), done)
    area = (-0.5, side + 0.5, -0.5, side + 0.5) if rng.random() < 0.7 else None
    keep = tuple(zip(*(rng.uniform(0.0, side, 2), rng.uniform(0.0, side, 2), rng.uniform(0.0, 1.0, 2)))) \
        if rng.random() < 0.6 else ()
    cfg = AvoidanceConfig(area=area, keep_out=keep, neighbours=int(rng.integers(1, 9)),
                          range_m=float(rng.uniform(0.5, 3.0)), yield_m=float(rng.choice([0.0, 0.5, 1.0])))
    goal = pos + rng.normal(0.0, 0.5, (r, 2)) if rng.random() < 0.8 else None
    detour = np.where(rng.random((r, 1)) < 0.3, pos + rng.normal(0.0, 2.0, (r, 2)), np.nan) \
        if rng.random() < 0.6 else None
    kw = dict(width_m=0.4, max_wheel_mps=0.7, radius=0.3 + rng.uniform(0.0, 0.1, r), max_speed_mps=0.7,
              neighbours=nb, driving=rng.random(r) < 0.6 if rng.random() < 0.8 else None, goal=goal,
              heading_error_rad=rng.choice([0.0, 0.2, 0.5, np.pi], r), detour=detour)
    u = rng.random()                                         # the unsure bound: the default 0.4, or moved
    cfg = replace(cfg, unsure_rad=None if u < 0.5 else (0.3 if u < 0.75 else 1.0))
    return cfg, ids, pos, heading, cmd, kw


def _assert_same(a, b):
    for f in ("active", "blocked", "infeasible"):
        assert (getattr(a, f) == getattr(b, f)).all(), f
    np.testing.assert_allclose(a.command, b.command, rtol=0.0, atol=1e-12)


@pytest.mark.parametrize("brute_force_max", [filter_module.BRUTE_FORCE_MAX, 0])
def test_the_compiled_filter_returns_what_the_numpy_reference_returns_on_random_crowds(brute_force_max, monkeypatch):
    # both ways of finding the neighbours: every rover against every neighbour, and the k-d tree
    monkeypatch.setattr(filter_module, "BRUTE_FORCE_MAX", brute_force_max)
    rng = np.random.default_rng(2024)
    seen = dict(active=0, inactive=0, blocked=0, infeasible=0, unsure=0, making_way=0, detour=0, nan_nb=0,
                fewer_than_k=0, wall_near=0, wall_far=0, disc_near=0, disc_far=0)
    for _ in range(150):
        cfg, ids, pos, heading, cmd, kw = _crowd(rng)
        ref = _safety_filter_reference(cfg, ids, pos, heading, cmd, **kw)
        got = safety_filter(cfg, ids, pos, heading, cmd, **kw)
        _assert_same(got, ref)
        # what the draws reached (so that the agreement covers it)
        seen["active"] += ref.active.sum()
        seen["inactive"] += (~ref.active).sum()
        seen["blocked"] += ref.blocked.sum()
        seen["infeasible"] += ref.infeasible.sum()
        seen["unsure"] += (kw["heading_error_rad"] > cfg.unsure_above_rad).sum()
        driving = kw["driving"] if kw["driving"] is not None else np.hypot(*cmd.T) > 1e-9
        if kw["goal"] is not None and cfg.yield_m > 0:       # parked, given a goal, moving: making way or home
            seen["making_way"] += (~driving & (np.hypot(*ref.command.T) > 0)).sum()
        if kw["detour"] is not None:
            seen["detour"] += (driving & np.isfinite(kw["detour"][:, 0])).sum()
        seen["nan_nb"] += np.isnan(kw["neighbours"].position[:, 0]).sum()
        rows = select_neighbours(ids, pos, kw["neighbours"], cfg.neighbours, cfg.range_m + cfg.lookahead_m)
        seen["fewer_than_k"] += (rows < 0).any(axis=1).sum()
        if cfg.area is not None:                             # the nearest wall within range_m, or none
            x0, x1, y0, y1 = cfg.area
            gap = np.min([pos[:, 0] - x0, x1 - pos[:, 0], pos[:, 1] - y0, y1 - pos[:, 1]], axis=0)
            near = gap - kw["radius"] - cfg.margin_m < cfg.range_m
            seen["wall_near"] += near.sum()
            seen["wall_far"] += (~near).sum()
        for x, y, rad in cfg.keep_out:
            near = np.hypot(pos[:, 0] - x, pos[:, 1] - y) - rad - cfg.margin_m < cfg.range_m
            seen["disc_near"] += near.sum()
            seen["disc_far"] += (~near).sum()
    assert min(seen.values()) >= 20, seen


def test_the_compiled_filter_takes_the_same_of_neighbours_tied_in_distance(monkeypatch):
    # eight neighbours on one circle round the rover, four of them at one distance; k = 3 takes
    # three of the tied four, in the k-d tree's order, as the reference does: the comparison of
    # every rover with every neighbour leaves such a rover to the tree
    trees = []
    monkeypatch.setattr(scipy.spatial, "cKDTree", lambda x: trees.append(len(x)) or cKDTree(x))
    ang = np.arange(8) * np.pi / 4
    ring = np.stack([np.cos(ang), np.sin(ang)], 1) * np.where(np.arange(8) % 2 == 0, 1.0, 1.5)[:, None]
    nb = Neighbours(np.arange(1, 9), ring, np.zeros((8, 2)), np.zeros(8), np.full(8, 0.3))
    for k in (1, 3, 4, 6):
        cfg = AvoidanceConfig(neighbours=k, margin_m=0.0, lookahead_m=0.05)
        kw = dict(width_m=0.4, max_wheel_mps=0.7, radius=[0.3], max_speed_mps=0.7, neighbours=nb)
        for h in np.linspace(-np.pi, np.pi, 17):
            cmd = np.array([[0.5, 0.1]])
            n = len(trees)
            got = safety_filter(cfg, [0], np.zeros((1, 2)), [h], cmd, **kw)
            assert len(trees) == n + 1                   # the compiled filter asked the tree
            _assert_same(got, _safety_filter_reference(cfg, [0], np.zeros((1, 2)), [h], cmd, **kw))


def test_the_compiled_deadlock_breaker_steps_as_the_numpy_reference_does():
    rng = np.random.default_rng(7)
    r = 40
    for area in (None, (0.0, 6.0, 0.0, 6.0)):
        cfg = AvoidanceConfig(area=area, stuck_s=0.5, detour_s=0.4)
        a = b = EscapeState.new(r)
        goal = rng.uniform(0.0, 6.0, (r, 2))
        pos = rng.uniform(0.0, 6.0, (r, 2))
        taken = ended = 0
        for step in range(60):
            if step % 15 == 0:
                goal = np.where(rng.random((r, 1)) < 0.3, rng.uniform(0.0, 6.0, (r, 2)), goal)   # new goals
            pos = pos + rng.normal(0.0, 0.05, (r, 2)) + 0.02 * (rng.random((r, 1)) < 0.2) * (goal - pos)
            driving = rng.random(r) < 0.9
            dt = np.where(rng.random(r) < 0.05, np.nan, 0.05)
            a2 = _escape_update_reference(cfg, a, pos, goal, driving, dt)
            b = escape_update(cfg, b, pos, goal, driving, dt)
            for f in ("best", "stuck", "detour", "left", "count", "goal"):
                np.testing.assert_array_equal(getattr(b, f), getattr(a2, f), err_msg=f)
            taken += (a2.count > a.count).sum()
            ended += (np.isfinite(a.detour[:, 0]) & ~np.isfinite(a2.detour[:, 0])).sum()
            a = a2
        assert taken >= 10 and ended >= 5


SPECIAL = [-np.inf, -1.0, -0.0, 0.0, 1.0, np.inf, np.nan]


def _same(x, y):
    return (np.isnan(x) and np.isnan(y)) or (x == y and np.signbit(x) == np.signbit(y))


def test_the_kernels_max_min_and_clip_follow_numpy_in_nans_and_signed_zeros():
    for x, y in itertools.product(SPECIAL, SPECIAL):
        assert _same(_kernel._max(x, y), np.maximum(np.array([x]), y)[0]), (x, y)
        assert _same(_kernel._min(x, y), np.minimum(np.array([x]), y)[0]), (x, y)
    for x, lo, hi in itertools.product(SPECIAL, SPECIAL, SPECIAL):
        assert _same(_kernel._clip_s(x, lo, hi), np.clip(np.array([x]), lo, hi)[0]), (x, lo, hi)
        assert _same(_kernel._clip_a(x, lo, hi), np.clip(np.array([x]), np.array([lo]), np.array([hi]))[0]), \
            (x, lo, hi)
    with np.errstate(invalid="ignore"):                 # inf − inf
        for x, y in itertools.product(SPECIAL, SPECIAL):
            assert _same(_kernel._s2(x, y), np.array([x, y]).sum()), (x, y)


@pytest.mark.parametrize("ids", [np.array(["a", "b", "c"]), np.array([0, 1, 2]),
                                 np.array([1, "b", 2.5], dtype=object)])
def test_a_rover_skips_its_own_broadcast_whatever_its_ids_are(ids):
    # three rovers in a row 1 m apart, each heading +x at 0.5 m/s: only the last, with nothing
    # ahead, keeps its command — as in the reference, the rover's own entry is skipped by id
    pos = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]])
    nb = Neighbours(ids, pos, np.zeros((3, 2)), np.zeros(3), np.full(3, 0.3))
    kw = dict(width_m=0.4, max_wheel_mps=0.7, radius=np.full(3, 0.3), max_speed_mps=0.7, neighbours=nb)
    cmd = np.tile([0.5, 0.0], (3, 1))
    cfg = AvoidanceConfig()
    got = safety_filter(cfg, ids, pos, np.zeros(3), cmd, **kw)
    _assert_same(got, _safety_filter_reference(cfg, ids, pos, np.zeros(3), cmd, **kw))
    assert got.active.tolist() == [True, True, False]
