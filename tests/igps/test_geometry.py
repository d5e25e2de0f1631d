"""Transmitter geometry against independent derivations (thesis 1.1.2–1.1.3, eqs. 1.1–1.2)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from roverbed.igps.geometry import (angle_jacobian, azel_from_sweep, directions_from_sweep, fan_normals,
                                    sweep_angles, sweep_angles_local, sweep_from_azel, sweep_from_timings,
                                    timings_from_sweep)
from roverbed.igps.room import room_from_dict

N_TX = 6
SPINS = [31.0, 37.0, 40.0, 43.0, 47.0, 53.0]


def _room(truth, seed: int, random_fans: bool):
    rng = np.random.default_rng(seed)
    txs = [truth.random_tx_dict(rng, i + 1, SPINS[i], random_fans=random_fans) for i in range(N_TX)]
    return room_from_dict({"name": "random", "transmitter": txs}), txs


@pytest.fixture(params=[False, True], ids=["default-fans", "random-fans"])
def posed(request, truth):
    """A room of six transmitters at random poses (tilted spin axes), with the default ±30° fans or
    random fans (slants 20–40°, conical ±5°, any head offset)."""
    room, txs = _room(truth, 11 + int(request.param), request.param)
    return room, txs, request.param


def _points_all(truth, txs, n, el_max, el_min=0.0, seed=5):
    """For each transmitter, n points all around it: (M, n, 3) room frame, and their azimuth/elevation (M, n)."""
    rng = np.random.default_rng(seed)
    out = [truth.points_around(rng, tx, n, el_max, el_min) for tx in txs]
    return (np.stack([o[0] for o in out]), np.stack([o[1] for o in out]), np.stack([o[2] for o in out]))


def _brute_force_roots(n0: np.ndarray, f0: np.ndarray, r: np.ndarray, grid: int = 1440) -> list[float]:
    """All head angles θ in [0, 2π) with (Rz(θ)·n0)·r = 0 and (Rz(θ)·f0)·r > 0, by a grid scan refined with brentq."""
    def plane(t: float) -> float:
        c, s = math.cos(t), math.sin(t)
        return (n0[0] * c - n0[1] * s) * r[0] + (n0[0] * s + n0[1] * c) * r[1] + n0[2] * r[2]

    def ray(t: float) -> float:
        c, s = math.cos(t), math.sin(t)
        return (f0[0] * c - f0[1] * s) * r[0] + (f0[0] * s + f0[1] * c) * r[1] + f0[2] * r[2]

    th = np.linspace(0.0, 2 * np.pi, grid + 1)
    vals = np.array([plane(t) for t in th])
    roots = []
    for k in np.flatnonzero(vals[:-1] * vals[1:] <= 0.0):
        t = brentq(plane, th[k], th[k + 1], xtol=1e-15, rtol=4 * np.finfo(float).eps)
        if ray(t) > 0.0:
            roots.append(t % (2 * np.pi))
    # a root exactly at a grid point is found in two adjacent cells
    roots = sorted(roots)
    return [t for k, t in enumerate(roots) if k == 0 or abs(t - roots[k - 1]) > 1e-9]


def test_fan_normals_satisfy_eq_1_1_for_any_pose(posed, truth):
    room, txs, random_fans = posed
    pts, _, _ = _points_all(truth, txs, 400, el_max=45.0)
    for i, tx in enumerate(txs):
        sweep = sweep_angles(room, pts[i])  # (n, M, 2)
        assert np.all(np.isfinite(sweep[:, i])), "every point is inside the fans' coverage"
        assert np.all((sweep[:, i] >= 0) & (sweep[:, i] < 2 * np.pi))
        N = fan_normals(room, sweep)[:, i]  # (n, 2, 3)
        rel = pts[i] - truth.position(tx)
        dot = np.einsum("njk,nk->nj", N, rel)
        assert np.max(np.abs(dot) / np.linalg.norm(rel, axis=1)[:, None]) < 1e-12
        # and on the fan's half-plane: positive along the centre ray Q·Rz(θ)·f0 (independent vectors)
        _, f0 = truth.fan_vectors(tx)
        Q = truth.pose_matrix(tx)
        for j in range(2):
            rays = np.stack([Q @ truth.rot_z(t) @ f0[j] for t in sweep[:, i, j]])
            assert np.all(np.einsum("nk,nk->n", rays, rel) > 0)


def test_fan_normals_match_eq_1_2(posed, truth):
    """N = Q·Rz(θ)·P·ey written out with plain rotation matrices."""
    room, txs, _ = posed
    rng = np.random.default_rng(3)
    sweep = rng.uniform(-7.0, 7.0, (50, N_TX, 2))
    N = fan_normals(room, sweep)
    for i, tx in enumerate(txs):
        n0, _ = truth.fan_vectors(tx)
        Q = truth.pose_matrix(tx)
        for j in range(2):
            expect = np.stack([Q @ truth.rot_z(t) @ n0[j] for t in sweep[:, i, j]])
            np.testing.assert_allclose(N[:, i, j], expect, atol=1e-14)


def test_head_angle_equals_brute_force_solution(posed, truth):
    """The crossing angle is the single root of the plane condition on the fan's half-plane: no mirror root."""
    room, txs, _ = posed
    pts, _, _ = _points_all(truth, txs, 60, el_max=45.0, seed=8)
    for i, tx in enumerate(txs):
        sweep = sweep_angles(room, pts[i])[:, i]
        n0, f0 = truth.fan_vectors(tx)
        local = truth.local_points(tx, pts[i])
        for k in range(len(local)):
            for j in range(2):
                roots = _brute_force_roots(n0[j], f0[j], local[k])
                assert len(roots) == 1, f"transmitter {i}, point {k}, fan {j}: roots {roots}"
                assert abs(truth.wrap(sweep[k, j] - roots[0])) < 1e-10


def test_outside_coverage_is_nan_and_brute_force_agrees(truth):
    """Default fans (±30°): points steeper than 60° above or below the spin plane are never crossed."""
    room, txs = _room(truth, 21, random_fans=False)
    steep, _, _ = _points_all(truth, txs, 60, el_max=89.5, el_min=60.3, seed=9)
    inside, _, _ = _points_all(truth, txs, 60, el_max=59.7, el_min=55.0, seed=10)
    for i, tx in enumerate(txs):
        assert np.all(np.isnan(sweep_angles(room, steep[i])[:, i]))
        assert np.all(np.isfinite(sweep_angles(room, inside[i])[:, i]))
        n0, f0 = truth.fan_vectors(tx)
        local = truth.local_points(tx, steep[i])
        for k in range(0, len(local), 6):
            for j in range(2):
                assert _brute_force_roots(n0[j], f0[j], local[k]) == []
    # a point on the spin axis, and the transmitter's own centre
    for tx in txs:
        Q = truth.pose_matrix(tx)
        on_axis = truth.position(tx) + np.array([2.0, -3.5])[:, None] * Q[:, 2]
        i = tx["id"] - 1
        assert np.all(np.isnan(sweep_angles(room, on_axis)[:, i]))


def test_conical_fans_near_their_coverage_edge(truth):
    """Conical components of ±10° (the largest a room file allows) near the coverage edge: NaN exactly where the
    half-plane never reaches the point; where it reaches it twice per turn, the crossing nearer the centre ray."""
    rng = np.random.default_rng(51)
    txs = [truth.random_tx_dict(rng, i + 1, SPINS[i], random_fans=True) for i in range(N_TX)]
    for tx in txs:
        for fan in tx["fans"]:
            fan["conical_deg"] = float(rng.choice([-10.0, 10.0]))
    room = room_from_dict({"name": "conical", "transmitter": txs})
    pts, _, _ = _points_all(truth, txs, 80, el_max=89.0, el_min=40.0, seed=52)
    counts = {0: 0, 1: 0, 2: 0}
    for i, tx in enumerate(txs):
        sweep = sweep_angles(room, pts[i])[:, i]
        n0, f0 = truth.fan_vectors(tx)
        local = truth.local_points(tx, pts[i])
        for k in range(len(local)):
            for j in range(2):
                roots = _brute_force_roots(n0[j], f0[j], local[k])
                counts[len(roots)] += 1
                if not roots:
                    assert np.isnan(sweep[k, j])
                    continue
                along = [(truth.rot_z(t) @ f0[j]) @ local[k] for t in roots]
                assert abs(truth.wrap(sweep[k, j] - roots[int(np.argmax(along))])) < 1e-10
    assert min(counts.values()) > 10, counts  # all three cases occur


def test_timings_round_trip_and_physical_meaning(posed, truth):
    room, txs, _ = posed
    pts, _, _ = _points_all(truth, txs, 100, el_max=45.0, seed=12)
    pts = pts.reshape(-1, 3)
    sweep = sweep_angles(room, pts)
    ok = np.all(np.isfinite(sweep), axis=(1, 2))
    sweep = sweep[ok]
    t = timings_from_sweep(room, sweep)
    period = 1.0 / np.array([tx["spin_hz"] for tx in txs])
    assert np.all((t >= 0) & (t < period[:, None]))
    # the head turns 2π·spin_hz·t after the strobe: at that angle each fan plane contains the receiver
    head = 2 * np.pi * np.array([tx["spin_hz"] for tx in txs])[:, None] * t
    np.testing.assert_allclose(truth.wrap(head - sweep), 0.0, atol=1e-12)
    N = fan_normals(room, sweep_from_timings(room, t))
    rel = pts[ok][:, None, :] - room.positions
    dot = np.einsum("bmjk,bmk->bmj", N, rel) / np.linalg.norm(rel, axis=-1)[..., None]
    assert np.max(np.abs(dot)) < 1e-11
    np.testing.assert_allclose(sweep_from_timings(room, t), sweep, rtol=0, atol=1e-12)
    # angles outside [0, 2π) are the same head position
    shifted = sweep + 2 * np.pi * np.random.default_rng(1).integers(-3, 4, sweep.shape)
    np.testing.assert_allclose(timings_from_sweep(room, shifted), t, rtol=0, atol=1e-12)
    t_any = np.random.default_rng(2).uniform(0, 1, (30, 1, 1)) * period[None, :, None] * np.ones((1, 1, 2))
    np.testing.assert_allclose(timings_from_sweep(room, sweep_from_timings(room, t_any)), t_any, rtol=0, atol=1e-15)


def test_normals_round_trip_to_sweep_angles(posed, truth):
    """The head angle is recovered from the room-frame normal: Qᵀ·N = Rz(θ)·n0."""
    room, txs, _ = posed
    rng = np.random.default_rng(4)
    sweep = rng.uniform(0.0, 2 * np.pi, (200, N_TX, 2))
    N = fan_normals(room, sweep)
    np.testing.assert_allclose(np.linalg.norm(N, axis=-1), 1.0, atol=1e-14)
    for i, tx in enumerate(txs):
        n0, _ = truth.fan_vectors(tx)
        local = N[:, i] @ truth.pose_matrix(tx)  # (B, 2, 3) = Qᵀ N
        np.testing.assert_allclose(local[..., 2], np.broadcast_to(n0[:, 2], local[..., 2].shape), atol=1e-14)
        back = np.arctan2(local[..., 1], local[..., 0]) - np.arctan2(n0[:, 1], n0[:, 0])
        np.testing.assert_allclose(truth.wrap(back - sweep[:, i]), 0.0, atol=1e-12)


def test_azel_from_sweep_matches_direct_direction(posed, truth):
    room, txs, _ = posed
    pts, az_true, el_true = _points_all(truth, txs, 300, el_max=45.0, seed=13)
    for i, tx in enumerate(txs):
        sweep = sweep_angles(room, pts[i])
        az, el = azel_from_sweep(room, sweep)
        assert az.shape == el.shape == (len(pts[i]), N_TX)
        assert np.all((az[:, i] >= 0) & (az[:, i] < 2 * np.pi))
        local = truth.local_points(tx, pts[i])
        az_direct = np.arctan2(local[:, 1], local[:, 0])
        el_direct = np.arcsin(local[:, 2] / np.linalg.norm(local, axis=1))
        np.testing.assert_allclose(truth.wrap(az[:, i] - az_direct), 0.0, atol=1e-11)
        np.testing.assert_allclose(truth.wrap(az[:, i] - az_true[i]), 0.0, atol=1e-11)
        np.testing.assert_allclose(el[:, i], el_direct, atol=1e-11)
        np.testing.assert_allclose(el[:, i], el_true[i], atol=1e-11)
        d = directions_from_sweep(room, sweep)[:, i]
        np.testing.assert_allclose(d, local / np.linalg.norm(local, axis=1)[:, None], atol=1e-11)


def test_sweep_from_azel_inverts_azel_from_sweep(posed, truth):
    room, txs, _ = posed
    rng = np.random.default_rng(14)
    az = rng.uniform(0, 2 * np.pi, (500, N_TX))
    el = np.radians(rng.uniform(-45, 45, (500, N_TX)))
    sweep = sweep_from_azel(room, az, el)
    assert sweep.shape == (500, N_TX, 2) and np.all(np.isfinite(sweep))
    az2, el2 = azel_from_sweep(room, sweep)
    np.testing.assert_allclose(truth.wrap(az2 - az), 0.0, atol=1e-11)
    np.testing.assert_allclose(el2, el, atol=1e-11)
    # and it agrees with the sweep angles of a room point seen at that azimuth and elevation
    pts, az_t, el_t = _points_all(truth, txs, 100, el_max=45.0, seed=15)
    for i in range(N_TX):
        full = sweep_from_azel(room, np.broadcast_to(az_t[i][:, None], (100, N_TX)),
                               np.broadcast_to(el_t[i][:, None], (100, N_TX)))
        np.testing.assert_allclose(truth.wrap(full[:, i] - sweep_angles(room, pts[i])[:, i]), 0.0, atol=1e-11)


def test_slant_shows_in_elevation_formula(truth):
    """Default fans (slant +30° at offset 0, −30° at offset 90°), transmitter-frame point at azimuth ψ,
    elevation e: fan 1 crosses where sin(θ1 − ψ) = tan30°·tan e with cos(θ1 − ψ) > 0, fan 2 where
    sin(θ2 + π/2 − ψ) = −tan30°·tan e with cos(θ2 + π/2 − ψ) > 0. Hence
        θ1 = ψ + asin(tan30° tan e),  θ2 = ψ − π/2 − asin(tan30° tan e),
        wrap(θ1 − θ2 − π/2) = 2·asin(tan30° tan e),  wrap((θ1 + θ2 + π/2)/2 − ψ) ∈ {0, π}.
    (The gap θ1 − θ2 − π/2 spans (−π, π): the wrap matters below e ≈ −50.8°.)"""
    room, txs = _room(truth, 31, random_fans=False)
    pts, az, el = _points_all(truth, txs, 400, el_max=59.9, seed=16)
    k = math.tan(math.radians(30.0))
    for i in range(N_TX):
        s = sweep_angles(room, pts[i])[:, i]
        gap = truth.wrap(s[:, 0] - s[:, 1] - np.pi / 2)
        np.testing.assert_allclose(gap, 2 * np.arcsin(k * np.tan(el[i])), atol=1e-10)
        np.testing.assert_allclose(truth.wrap(s[:, 0] - az[i] - np.arcsin(k * np.tan(el[i]))), 0.0, atol=1e-10)
        np.testing.assert_allclose(truth.wrap(s[:, 1] - az[i] + np.pi / 2 + np.arcsin(k * np.tan(el[i]))), 0.0,
                                   atol=1e-10)
        # the form ((θ1 − θ2) mod 2π) − π/2 agrees where the gap stays above −π/2, i.e. tan30°·tan e > −sin 45°
        above = k * np.tan(el[i]) > -math.sin(math.pi / 4) + 1e-9
        assert 0 < above.sum() < len(above)
        modform = np.mod(s[:, 0] - s[:, 1], 2 * np.pi) - np.pi / 2
        np.testing.assert_allclose(modform[above], 2 * np.arcsin(k * np.tan(el[i][above])), atol=1e-10)
        np.testing.assert_allclose(modform[~above] - 2 * np.pi, 2 * np.arcsin(k * np.tan(el[i][~above])), atol=1e-10)
    # the gap grows with elevation, from −π at −60° to π at +60°: the higher the receiver, the longer between pulses
    e = np.radians(np.linspace(-59.0, 59.0, 119))
    s = sweep_from_azel(room, np.full((119, N_TX), 1.0), np.broadcast_to(e[:, None], (119, N_TX)))
    gap = truth.wrap(s[:, 0, 0] - s[:, 0, 1] - np.pi / 2)
    assert np.all(np.diff(gap) > 0)


def test_angle_jacobian_matches_finite_differences(posed, truth):
    room, txs, _ = posed
    pts, _, _ = _points_all(truth, txs, 40, el_max=45.0, seed=17)
    pts = pts.reshape(-1, 3)
    J = angle_jacobian(room, pts)
    assert J.shape == (len(pts), N_TX, 2, 3)
    h = 1e-6
    fd = np.empty_like(J)
    for c in range(3):
        step = np.zeros(3)
        step[c] = h
        fd[..., c] = truth.wrap(sweep_angles(room, pts + step) - sweep_angles(room, pts - step)) / (2 * h)
    ok = np.all(np.isfinite(fd), axis=(-1))
    assert ok.sum() > 0.5 * ok.size
    scale = np.linalg.norm(fd, axis=-1, keepdims=True)
    err = np.abs(J - fd) / scale
    assert np.nanmax(np.where(ok[..., None], err, np.nan)) < 1e-5
    # a precomputed sweep gives the same Jacobian
    np.testing.assert_allclose(angle_jacobian(room, pts, sweep_angles(room, pts)), J, rtol=0, atol=0)


def test_shapes_follow_the_batch_axes(truth):
    room, txs = _room(truth, 41, random_fans=False)
    pts = np.random.default_rng(0).uniform(-5, 5, (4, 5, 3))
    assert sweep_angles(room, pts).shape == (4, 5, N_TX, 2)
    assert sweep_angles(room, pts[0, 0]).shape == (N_TX, 2)
    assert fan_normals(room, sweep_angles(room, pts)).shape == (4, 5, N_TX, 2, 3)
    assert angle_jacobian(room, pts).shape == (4, 5, N_TX, 2, 3)
    # a point that is not a number is not crossed
    assert np.all(np.isnan(sweep_angles(room, np.array([[np.nan, 0.0, 0.0], [1.0, np.inf, 2.0]]))))
    # a batch equals its elements one by one
    flat = sweep_angles(room, pts.reshape(-1, 3))
    one = np.stack([sweep_angles(room, p) for p in pts.reshape(-1, 3)])
    np.testing.assert_array_equal(flat, one)


def test_bad_shapes_raise_value_error_naming_the_argument(truth):
    room, _ = _room(truth, 41, random_fans=False)
    with pytest.raises(ValueError, match="`points`"):
        sweep_angles(room, np.zeros((5, 2)))
    with pytest.raises(ValueError, match="`points`"):
        sweep_angles(room, 1.0)
    with pytest.raises(ValueError, match="`points`"):
        angle_jacobian(room, np.zeros((5, 4)))
    with pytest.raises(ValueError, match="`local`"):
        sweep_angles_local(room, np.zeros((5, N_TX + 1, 3)))
    # sweep-shaped arguments must say which transmitter and fan: (..., M, 2); a bare (2,) is not broadcast
    for bad in (np.zeros(2), np.zeros((N_TX, 3)), np.zeros((4, N_TX + 1, 2))):
        with pytest.raises(ValueError, match="`sweep`"):
            timings_from_sweep(room, bad)
        with pytest.raises(ValueError, match="`sweep`"):
            fan_normals(room, bad)
        with pytest.raises(ValueError, match="`sweep`"):
            azel_from_sweep(room, bad)
        with pytest.raises(ValueError, match="`sweep`"):
            directions_from_sweep(room, bad)
        with pytest.raises(ValueError, match="`timings`"):
            sweep_from_timings(room, bad)
    with pytest.raises(ValueError, match="`sweep`"):
        angle_jacobian(room, np.zeros((5, 3)), np.zeros((4, N_TX, 2)))
    with pytest.raises(ValueError, match="`azimuth`"):
        sweep_from_azel(room, np.zeros(N_TX + 1), np.zeros(N_TX + 1))
    with pytest.raises(ValueError, match="`azimuth` and `elevation`"):
        sweep_from_azel(room, np.zeros((3, N_TX)), np.zeros((4, N_TX)))
    # broadcasting azimuth against elevation is fine
    assert sweep_from_azel(room, np.zeros(N_TX), np.zeros((4, N_TX))).shape == (4, N_TX, 2)
