"""Contacts between rovers: which pairs' footprints overlap, found without looking at all pairs.

A rover's footprint is a circle of radius ``r_i`` about its position (the vehicle's
``footprint_radius_m``: :func:`roverbed.vehicles.footprint_of`). Two rovers are in contact when
their centres are closer than the sum of their radii (the *contact distance*). A *collision* is one
entry into contact: a pair that stays in contact over many instants counts once, a pair that
parts and touches again counts twice.

Pairs are found in cells as wide as the largest contact distance (a compiled pass, each rover
measured against the rovers of its 3 × 3 cells; a fleet spread over many more cells than it has
rovers, a k-d tree: :class:`scipy.spatial.cKDTree`): a search costs about ``R`` plus the pairs
near each other, not ``R²``, so 100 or 1000 rovers are checked as cheaply as their neighbourhoods
allow; between searches a :class:`ContactTracker` measures only the pairs
that were close at the last one (two small numba kernels, one pass over the rovers and one over
those pairs). Pure numerics, no I/O; the lockstep simulator writes the events of a
:class:`ContactTracker` on ``/rover/contact`` and the metrics
(:func:`roverbed.analysis.metrics.separation_metrics`) find the same contacts in a log's truth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .._jit import njit

__all__ = ["ContactEvents", "ContactTracker", "close_pairs", "contact_records", "nearest_separation",
           "positions_between", "positions_between_many"]


def close_pairs(position, radius, within_m: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The pairs of rovers whose centres are closer than their contact distance plus ``within_m``.

    position : (R, 2) m (a row with a NaN is left out: a rover not seen). radius : (R,) m.
    Returns ``(i, j, d)``: row indices with ``i < j`` and their centre distance, each (P,), in
    the order of ``(i, j)``.

    The rovers are put in square cells as wide as the largest contact distance (plus
    ``within_m``), so a pair is in one cell or two neighbouring ones: one compiled pass over the
    rovers, each measured against the rovers of its 3 × 3 cells. A fleet spread over more than
    four cells a rover (a rover far off) is searched with a k-d tree instead.
    """
    p = np.asarray(position, dtype=float)
    rad = np.ascontiguousarray(np.broadcast_to(np.asarray(radius, dtype=float), p.shape[:1]))
    x, y = np.ascontiguousarray(p[:, 0]), np.ascontiguousarray(p[:, 1])
    n, x0, x1, y0, y1, rmax = _extent(x, y, rad)
    if n < 2:
        e = np.zeros(0, dtype=np.int64)
        return e, e, np.zeros(0)
    reach = 2.0 * rmax + float(within_m)
    if reach > 0:
        nx, ny = (x1 - x0) // reach + 1, (y1 - y0) // reach + 1
        if nx * ny <= 4 * n + 64:
            return _grid_pairs(x, y, rad, float(within_m), reach, int(nx), int(ny), x0, y0)
    return _tree_pairs(p, rad, np.isfinite(p).all(axis=1), reach, within_m)


@njit(cache=True, nogil=True)
def _extent(x, y, rad):
    """The rovers seen (x and y finite): how many, their x and y ranges, their largest radius."""
    n, x0, x1, y0, y1, rmax = 0, np.inf, -np.inf, np.inf, -np.inf, -np.inf
    for k in range(x.size):
        if np.isfinite(x[k]) and np.isfinite(y[k]):
            n += 1
            x0, x1 = min(x0, x[k]), max(x1, x[k])
            y0, y1 = min(y0, y[k]), max(y1, y[k])
            rmax = max(rmax, rad[k])
    return n, x0, x1, y0, y1, rmax


def _tree_pairs(p, rad, ok, reach, within_m):
    """:func:`close_pairs` by a k-d tree."""
    from scipy.spatial import cKDTree   # here: scipy.spatial's import is a third of a second

    ok = np.flatnonzero(ok)
    pairs = cKDTree(p[ok]).query_pairs(reach, output_type="ndarray")
    if pairs.size == 0:
        e = np.zeros(0, dtype=np.int64)
        return e, e, np.zeros(0)
    i, j = ok[pairs[:, 0]], ok[pairs[:, 1]]
    r = p.shape[0]
    key = np.sort(np.minimum(i, j) * r + np.maximum(i, j))  # ordered by (i, j): one int64 sort
    i, j = key // r, key % r
    x, y = p[:, 0], p[:, 1]           # one axis at a time: 1-D gathers are several times cheaper
    d = np.hypot(x[i] - x[j], y[i] - y[j])
    keep = d < rad[i] + rad[j] + within_m
    return i[keep], j[keep], d[keep]


@njit(cache=True, nogil=True)
def _grid_pairs(x, y, rad, within, cell, nx, ny, x0, y0):
    """:func:`close_pairs` by cells of side ``cell`` (``nx`` × ``ny`` of them from ``x0``, ``y0``)."""
    r = x.size
    of = np.full(r, -1, dtype=np.int64)
    start = np.zeros(nx * ny + 1, dtype=np.int64)
    for k in range(r):
        if np.isfinite(x[k]) and np.isfinite(y[k]):
            cx = min(int((x[k] - x0) // cell), nx - 1)
            cy = min(int((y[k] - y0) // cell), ny - 1)
            of[k] = cy * nx + cx
            start[of[k] + 1] += 1
    for c in range(nx * ny):
        start[c + 1] += start[c]
    members = np.empty(start[-1], dtype=np.int64)   # each cell's rovers, in row order
    fill = start[:-1].copy()
    for k in range(r):
        if of[k] >= 0:
            members[fill[of[k]]] = k
            fill[of[k]] += 1
    cap = 16 * r
    oi = np.empty(cap, dtype=np.int64)
    oj = np.empty(cap, dtype=np.int64)
    od = np.empty(cap)
    nb = np.empty(r, dtype=np.int64)   # one rover's partners, then sorted
    nd = np.empty(r)
    m = 0
    for a in range(r):
        c = of[a]
        if c < 0:
            continue
        cx, cy = c % nx, c // nx
        q = 0
        for yy in range(max(cy - 1, 0), min(cy + 2, ny)):
            for xx in range(max(cx - 1, 0), min(cx + 2, nx)):
                cc = yy * nx + xx
                for t in range(start[cc], start[cc + 1]):
                    b = members[t]
                    if b <= a:
                        continue
                    dx, dy = x[a] - x[b], y[a] - y[b]
                    lim = rad[a] + rad[b] + within
                    if dx * dx + dy * dy > lim * lim * (1.0 + 1e-9):
                        continue                     # clearly beyond: the exact test only near it
                    d = math.hypot(dx, dy)
                    if d < lim:
                        nb[q] = b
                        nd[q] = d
                        q += 1
        for u in range(1, q):       # insertion sort by row: a few partners each
            b, d = nb[u], nd[u]
            v = u - 1
            while v >= 0 and nb[v] > b:
                nb[v + 1] = nb[v]
                nd[v + 1] = nd[v]
                v -= 1
            nb[v + 1] = b
            nd[v + 1] = d
        if m + q > cap:
            cap = 2 * (m + q)
            oi, oj, od = _grown(oi, cap), _grown(oj, cap), _grown(od, cap)
        for u in range(q):
            oi[m] = a
            oj[m] = nb[u]
            od[m] = nd[u]
            m += 1
    return oi[:m].copy(), oj[:m].copy(), od[:m].copy()


@njit(cache=True, nogil=True)
def _grown(a, n):
    out = np.empty(n, dtype=a.dtype)
    out[:a.size] = a
    return out


def nearest_separation(position) -> float:
    """The smallest centre distance between any two rovers at one instant, m (inf: fewer than two
    seen)."""
    p = np.asarray(position, dtype=float)
    p = p[np.isfinite(p).all(axis=1)]
    if p.shape[0] < 2:
        return float("inf")
    from scipy.spatial import cKDTree

    d, _ = cKDTree(p).query(p, k=2)
    return float(d[:, 1].min())


@dataclass(frozen=True)
class ContactEvents:
    """What changed at one instant: ``begun`` and ``ended``, each ``(n, 2)`` row-index pairs
    ``i < j``, with the centre distances ``begun_m``, ``ended_m`` (n,) and the contact distances
    ``begun_contact_m``, ``ended_contact_m`` (n,)."""

    begun: np.ndarray
    begun_m: np.ndarray
    begun_contact_m: np.ndarray
    ended: np.ndarray
    ended_m: np.ndarray
    ended_contact_m: np.ndarray


_NO_EVENTS = ContactEvents(*(np.zeros((0, 2), np.int64), np.zeros(0), np.zeros(0)) * 2)
for _a in (_NO_EVENTS.begun, _NO_EVENTS.begun_m, _NO_EVENTS.begun_contact_m):
    _a.flags.writeable = False     # shared by every update that changes nothing


class ContactTracker:
    """The pairs in contact, instant by instant: :meth:`update` with the positions of one instant
    returns the contacts that began and ended since the last one. ``radius`` (R,) m, the
    footprints.

    Between instants the rovers move a little, so the pairs are not searched every time: the
    tracker keeps the *candidate* pairs, those within their contact distance plus ``skin_m`` at the
    positions of the last search (a Verlet list, as molecular dynamics keeps its neighbour lists),
    and each update measures only those. While the rovers' displacements since that search all lie
    within ``skin_m / 2`` of one common displacement ``c`` (the centre of their bounding box), every
    pair now in contact is among them: a pair ``a, b`` that was not a candidate was at least its
    contact distance plus the skin apart, and ``|Δa - Δb| <= |Δa - c| + |c - Δb| <= skin_m``, so it
    is still at least its contact distance apart. ``c = 0`` is the plain Verlet rule (no rover moved
    more than half the skin); a common ``c`` lets a fleet that drives in step (a formation, a
    crowd on parallel legs) go much further between searches. Once the rule fails, or a rover
    unseen then is seen now, the rovers are searched again."""

    def __init__(self, radius, skin_m: float = 0.3):
        self.radius = np.asarray(radius, dtype=float)
        self.skin_m = float(skin_m)
        self.searches = 0                     # searches so far (the rest were candidate checks)
        self._ref: np.ndarray | None = None   # positions of the last search
        self._ci = self._cj = np.zeros(0, dtype=np.int64)  # its candidates, ordered by (i, j)
        self._cin = np.zeros(0, dtype=bool)   # which candidates are in contact (valid while _ref holds)
        self._reach2 = np.zeros(0)            # their contact distances, squared

    @property
    def in_contact(self) -> set[tuple[int, int]]:
        """The pairs (row indices, ``i < j``) in contact now."""
        return set(zip(self._ci[self._cin].tolist(), self._cj[self._cin].tolist()))

    def update_many(self, positions) -> list[ContactEvents]:
        """:meth:`update` of each instant of ``positions`` (W, R, 2), in order: the instants the
        candidates hold through are measured in one compiled call (a block of windows' contacts
        at once), each search as :meth:`update` makes it."""
        pos = np.ascontiguousarray(positions, dtype=float)
        out: list[ContactEvents] = []
        k, w = 0, pos.shape[0]
        while k < w:
            if self._ref is not None and self._ref.shape == pos.shape[1:]:
                n, b, bd, bc, bo, e, ed, ec, eo = _check_many(pos, k, self._ref, (0.5 * self.skin_m) ** 2, self._ci,
                                                              self._cj, self._reach2, self._cin, self.radius)
                for u in range(n):
                    b0, b1, e0, e1 = bo[u], bo[u + 1], eo[u], eo[u + 1]
                    out.append(_NO_EVENTS if b0 == b1 and e0 == e1 else
                               ContactEvents(b[b0:b1], bd[b0:b1], bc[b0:b1], e[e0:e1], ed[e0:e1], ec[e0:e1]))
                k += n
                if k >= w:
                    break
            out.append(self._search(pos[k]))
            k += 1
        return out

    def update(self, position) -> ContactEvents:
        """Contacts at ``position`` (R, 2) against those of the last update (class doc)."""
        p = np.ascontiguousarray(position, dtype=float)
        rad = self.radius
        ref = self._ref
        held = False
        if ref is not None and ref.shape == p.shape:   # the candidates measured, if they still hold
            held, b, bd, bc, e, ed, ec = _check(p, ref, (0.5 * self.skin_m) ** 2, self._ci, self._cj, self._reach2,
                                                self._cin, rad)
        if held:   # self._cin now as they are
            if b.shape[0] == 0 and e.shape[0] == 0:
                return _NO_EVENTS
            return ContactEvents(b, bd, bc, e, ed, ec)
        return self._search(p)

    def _search(self, p) -> ContactEvents:
        """A new search at ``p``: the candidates from it, and what changed since the last update."""
        rad = self.radius
        r = max(rad.size, 1)
        was = self._ci[self._cin] * r + self._cj[self._cin]  # in contact until now (ascending, as the candidates)
        ci, cj, cd = close_pairs(p, rad, self.skin_m)
        self.searches += 1
        self._ref, self._ci, self._cj = p.copy(), ci, cj
        self._reach2 = (rad[ci] + rad[cj]) ** 2
        self._cin = cd < rad[ci] + rad[cj]
        i, j, d = ci[self._cin], cj[self._cin], cd[self._cin]
        now = i * r + j                      # ascending: close_pairs orders by (i, j)
        if now.size == was.size and (now == was).all():
            return _NO_EVENTS
        new = ~_in_sorted(now, was)
        gone = was[~_in_sorted(was, now)]
        b = np.stack([i[new], j[new]], axis=1)
        e = np.stack([gone // r, gone % r], axis=1)
        ended_d = np.hypot(*(p[e[:, 0]] - p[e[:, 1]]).T) if e.size else np.zeros(0)
        return ContactEvents(b, d[new], rad[b[:, 0]] + rad[b[:, 1]], e, ended_d, rad[e[:, 0]] + rad[e[:, 1]])


def _in_sorted(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Which of ``a`` are in ``b``, ``b`` ascending (np.isin of sorted keys, by bisection)."""
    if b.size == 0:
        return np.zeros(a.shape, dtype=bool)
    at = np.minimum(np.searchsorted(b, a), b.size - 1)
    return b[at] == a


@njit(cache=True, nogil=True)
def _within(p, ref, limit2) -> bool:
    """Every rover seen in ``p`` was seen in ``ref``, and the displacements ``p - ref`` all lie
    within sqrt(``limit2``) of one displacement (their bounding box's centre): the rovers moved
    apart from one another by at most twice that (:class:`ContactTracker`)."""
    x0, x1, y0, y1 = np.inf, -np.inf, np.inf, -np.inf
    for k in range(p.shape[0]):
        px, py = p[k, 0], p[k, 1]
        if not (np.isfinite(px) and np.isfinite(py)):
            continue                          # not seen now
        rx, ry = ref[k, 0], ref[k, 1]
        if not (np.isfinite(rx) and np.isfinite(ry)):
            return False                      # a rover not in the last search
        dx, dy = px - rx, py - ry
        x0, x1, y0, y1 = min(x0, dx), max(x1, dx), min(y0, dy), max(y1, dy)
    if x0 > x1:
        return True                           # none seen
    cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
    if (x1 - cx) ** 2 + (y1 - cy) ** 2 <= limit2:
        return True                           # the whole box within reach of its centre
    for k in range(p.shape[0]):
        px, py = p[k, 0], p[k, 1]
        if not (np.isfinite(px) and np.isfinite(py)):
            continue
        dx, dy = px - ref[k, 0] - cx, py - ref[k, 1] - cy
        if dx * dx + dy * dy > limit2:
            return False
    return True


@njit(cache=True, nogil=True)
def _check(p, ref, limit2, ci, cj, reach2, cin, rad):
    """The candidates still hold at ``p`` (:func:`_within`) and, if they do, :func:`_measure`'s
    answer as events: (held, begun pairs (n, 2), their distances and contact distances, the same of
    those ended); not held: nothing measured, ``cin`` as it was."""
    if not _within(p, ref, limit2):
        e = np.zeros((0, 2), dtype=np.int64)
        return False, e, np.zeros(0), np.zeros(0), e, np.zeros(0), np.zeros(0)
    began, ended, d2b, d2e = _measure(p, ci, cj, reach2, cin)
    b, e = np.empty((began.size, 2), dtype=np.int64), np.empty((ended.size, 2), dtype=np.int64)
    bc, ec = np.empty(began.size), np.empty(ended.size)
    for u in range(began.size):
        b[u, 0], b[u, 1] = ci[began[u]], cj[began[u]]
        bc[u] = rad[b[u, 0]] + rad[b[u, 1]]
    for u in range(ended.size):
        e[u, 0], e[u, 1] = ci[ended[u]], cj[ended[u]]
        ec[u] = rad[e[u, 0]] + rad[e[u, 1]]
    return True, b, np.sqrt(d2b), bc, e, np.sqrt(d2e), ec


@njit(cache=True, nogil=True)
def _check_many(pos, k0, ref, limit2, ci, cj, reach2, cin, rad):
    """:func:`_check` of instants ``k0, k0 + 1, …`` of ``pos`` (W, R, 2) while the candidates hold:
    (how many held, then the begun pairs, distances, contact distances and each instant's offsets
    into them (n + 1,), the same of the ended), ``cin`` as of the last instant held."""
    w = pos.shape[0]
    n = 0
    bs, es = [], []
    while k0 + n < w:
        held, b, bd, bc, e, ed, ec = _check(pos[k0 + n], ref, limit2, ci, cj, reach2, cin, rad)
        if not held:
            break
        bs.append((b, bd, bc))
        es.append((e, ed, ec))
        n += 1
    return (n,) + _joined(bs) + _joined(es)


@njit(cache=True, nogil=True)
def _joined(parts):
    """(pairs, distances, contact distances, offsets) of a list of (pairs, d, c)."""
    m = 0
    for p in parts:
        m += p[0].shape[0]
    pairs, d, c = np.empty((m, 2), dtype=np.int64), np.empty(m), np.empty(m)
    off = np.zeros(len(parts) + 1, dtype=np.int64)
    at = 0
    for u, p in enumerate(parts):
        q = p[0].shape[0]
        pairs[at:at + q] = p[0]
        d[at:at + q] = p[1]
        c[at:at + q] = p[2]
        at += q
        off[u + 1] = at
    return pairs, d, c, off


@njit(cache=True, nogil=True)
def positions_between(t, t0, p0, t1, p1, out):
    """Each rover's position at time ``t``, linearly between its samples ``(t0, p0)`` and ``(t1,
    p1)`` ((R,), (R, 2) each; clipped to them), into ``out`` (R, 2); then ``t0``, ``p0`` take
    ``t1``, ``p1`` (the next call's earlier samples)."""
    for k in range(out.shape[0]):
        a = (t - t0[k]) / max(t1[k] - t0[k], 1e-12)
        a = min(max(a, 0.0), 1.0)
        for c in range(2):
            out[k, c] = p0[k, c] + a * (p1[k, c] - p0[k, c])
            p0[k, c] = p1[k, c]
        t0[k] = t1[k]


@njit(cache=True, nogil=True)
def positions_between_many(t, t0, p0, t1, p1, out):
    """:func:`positions_between` of the instants ``t`` (W,) in order, their later samples ``t1``
    (W, R) and ``p1`` (W, R, 2), into ``out`` (W, R, 2) (a block of windows in one call)."""
    for w in range(t.shape[0]):
        positions_between(t[w], t0, p0, t1[w], p1[w], out[w])


@njit(cache=True, nogil=True)
def _measure(p, ci, cj, reach2, cin):
    """The candidates (``ci``, ``cj``) measured at ``p``: which of them began and which ended a
    contact since ``cin`` (updated in place to now; a rover not seen: NaN, not in contact), as
    indices into the candidates, and the squared centre distances of those."""
    n = ci.size
    began = np.empty(n, dtype=np.int64)
    ended = np.empty(n, dtype=np.int64)
    nb = ne = 0
    for k in range(n):
        a, b = ci[k], cj[k]
        dx, dy = p[a, 0] - p[b, 0], p[a, 1] - p[b, 1]
        now = dx * dx + dy * dy < reach2[k]
        if now != cin[k]:
            cin[k] = now
            if now:
                began[nb] = k
                nb += 1
            else:
                ended[ne] = k
                ne += 1
    began, ended = began[:nb], ended[:ne]
    d2b = np.empty(nb)
    d2e = np.empty(ne)
    for u in range(nb):
        a, b = ci[began[u]], cj[began[u]]
        dx, dy = p[a, 0] - p[b, 0], p[a, 1] - p[b, 1]
        d2b[u] = dx * dx + dy * dy
    for u in range(ne):
        a, b = ci[ended[u]], cj[ended[u]]
        dx, dy = p[a, 0] - p[b, 0], p[a, 1] - p[b, 1]
        d2e[u] = dx * dx + dy * dy
    return began, ended, d2b, d2e


def contact_records(events: ContactEvents, ids) -> dict | None:
    """The ``/rover/contact`` message of ``events`` (None: nothing began or ended): one list per
    field, a pair per element — those that ended first, then those that began: ``event`` "end" |
    "begin", ``rover_a`` < ``rover_b`` the ids (``ids`` (R,) of the rows), ``separation_m`` and
    ``contact_distance_m`` rounded to the µm. One message for all of a time's events: a crowd
    begins and ends hundreds of contacts a window, and each message costs the writer its own
    overhead."""
    ended, begun = events.ended.reshape(-1, 2), events.begun.reshape(-1, 2)
    n_end, n_begin = ended.shape[0], begun.shape[0]
    if n_end + n_begin == 0:
        return None
    ab = np.asarray(ids)[np.concatenate([ended, begun])]
    ab.sort(axis=1)                      # each pair's smaller id first
    return {"event": ["end"] * n_end + ["begin"] * n_begin, "rover_a": ab[:, 0].tolist(),
            "rover_b": ab[:, 1].tolist(),
            "separation_m": np.concatenate([events.ended_m, events.begun_m]).round(6).tolist(),
            "contact_distance_m": np.concatenate([events.ended_contact_m, events.begun_contact_m]).round(6).tolist()}
