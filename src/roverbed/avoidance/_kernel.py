"""The safety filter and its deadlock breaker as compiled kernels (see filter.py).

:func:`qp2_kernel` computes what :func:`roverbed.avoidance.filter._solve_numpy` computes — the
nearest feasible of the candidates (the desired point, its projection on each line, each two
lines' meeting point), else the candidate of least worst violation — one rover at a time, without
forming every candidate of every rover at once (tests hold the two to agree).
:func:`filter_geometry_kernel` and :func:`filter_kernel` are the whole of
:func:`roverbed.avoidance.filter.safety_filter` (the same QP inside, :func:`_qp_rows`), and
:func:`escape_kernel` is :func:`roverbed.avoidance.filter.escape_update`; they return what the
numpy references return, to the bit on the crowds tested.
"""

from __future__ import annotations

import math

import numpy as np
from .._jit import njit


@njit(cache=True, nogil=True)
def _worst(a, b, used, r, x, y):
    w = -math.inf
    for m in range(a.shape[1]):
        if used[m]:
            s = (a[r, m, 0] * x + a[r, m, 1] * y - b[r, m]) / math.sqrt(a[r, m, 0] ** 2 + a[r, m, 1] ** 2)
            if s > w:
                w = s
    return w


@njit(cache=True, nogil=True)
def qp2_kernel(a, b, ud):
    """(u (R, 2), feasible (R,)) of ``min |u − ud|²`` s.t. ``a u ≤ b`` per row."""
    rr, mm = a.shape[0], a.shape[1]
    u = np.empty((rr, 2))
    feasible = np.zeros(rr, dtype=np.bool_)
    used = np.empty(mm, dtype=np.bool_)
    tol = 1e-9
    for r in range(rr):
        for m in range(mm):
            used[m] = a[r, m, 0] ** 2 + a[r, m, 1] ** 2 > 1e-18
        dx, dy = ud[r, 0], ud[r, 1]
        best_cost, bx, by = math.inf, 0.0, 0.0
        least, lx, ly = math.inf, 0.0, 0.0
        # the desired point
        w = _worst(a, b, used, r, dx, dy)
        if w <= tol:
            u[r, 0], u[r, 1] = dx, dy
            feasible[r] = True
            continue
        least, lx, ly = w, dx, dy
        for m in range(mm):
            if not used[m]:
                continue
            n2 = a[r, m, 0] ** 2 + a[r, m, 1] ** 2
            t = (a[r, m, 0] * dx + a[r, m, 1] * dy - b[r, m]) / n2
            x, y = dx - t * a[r, m, 0], dy - t * a[r, m, 1]
            w = _worst(a, b, used, r, x, y)
            c = (x - dx) ** 2 + (y - dy) ** 2
            if w <= tol and c < best_cost:
                best_cost, bx, by = c, x, y
            if w < least:
                least, lx, ly = w, x, y
        for i in range(mm):
            for j in range(i + 1, mm):
                det = a[r, i, 0] * a[r, j, 1] - a[r, i, 1] * a[r, j, 0]
                if abs(det) <= 1e-12:
                    continue
                x = (b[r, i] * a[r, j, 1] - b[r, j] * a[r, i, 1]) / det
                y = (a[r, i, 0] * b[r, j] - a[r, j, 0] * b[r, i]) / det
                w = _worst(a, b, used, r, x, y)
                c = (x - dx) ** 2 + (y - dy) ** 2
                if w <= tol and c < best_cost:
                    best_cost, bx, by = c, x, y
                if w < least:
                    least, lx, ly = w, x, y
        if best_cost < math.inf:
            u[r, 0], u[r, 1] = bx, by
            feasible[r] = True
        else:
            u[r, 0], u[r, 1] = lx, ly
    return u, feasible


# --- the rest of the filter, compiled (what filter._safety_filter_reference and
# filter._escape_update_reference compute in numpy; tests hold them to agree) -------------------
#
# The helpers below follow numpy's semantics exactly, so that the compiled filter returns what
# the numpy one returns to the last bit: np.maximum / np.minimum (NaN from either side, the
# second operand where equal), np.clip with scalar bounds (_clip_s) and with array bounds
# (_clip_a; they differ in the sign of a zero), and a sum of two terms along an axis, which numpy
# reduces as ``x0 + (0.0 + x1)``. The arc cosines are numpy's own (filter.py takes them between
# the two kernels: numpy's vectorised arccos may differ from libm's in the last bit — on an
# AVX-512 machine, in about one value in ten), as are the headings' sines and cosines.


@njit(cache=True, nogil=True, inline="always")
def _max(a, b):
    if a != a:
        return a
    if b != b:
        return b
    return a if a > b else b


@njit(cache=True, nogil=True, inline="always")
def _min(a, b):
    if a != a:
        return a
    if b != b:
        return b
    return a if a < b else b


@njit(cache=True, nogil=True, inline="always")
def _clip_s(x, lo, hi):
    if x == x and lo == lo:
        x = lo if x < lo else x
    elif lo != lo:
        x = lo
    if x == x and hi == hi:
        x = hi if x > hi else x
    elif hi != hi:
        x = hi
    return x


@njit(cache=True, nogil=True, inline="always")
def _clip_a(x, lo, hi):
    return _min(_max(x, lo), hi)


@njit(cache=True, nogil=True, inline="always")
def _isclose(x, y):
    """np.isclose(x, y, rtol=0, atol=1e-9)."""
    return (abs(x - y) <= 1e-9 + 0.0 * abs(y) and math.isfinite(y)) or x == y


@njit(cache=True, nogil=True, inline="always")
def _s2(x0, x1):
    return x0 + (0.0 + x1)


@njit(cache=True, nogil=True)
def _qp_rows(a, b, sel, ns, used, wk, dx, dy):
    """qp2_kernel's solve of one rover over its rows ``sel[:ns]`` of ``a`` (M, 2), ``b`` (M,), in
    that order (the same candidates in the same order, so the same ties): (x, y, feasible).
    ``used`` (M,) and ``wk`` (M, 4) are work space: the used rows' ``a``, ``b`` and norms.

    Quicker than qp2_kernel, with the same result to the bit: the rows' norms are taken once; a
    candidate's worst violation is left once it is known to be neither feasible nor less than
    the least so far (it changes neither choice); once a feasible candidate is found the least
    violation no longer matters, and a candidate no nearer than the best is not checked."""
    tol = 1e-9
    nu = 0
    for q in range(ns):
        m = sel[q]
        used[q] = a[m, 0] ** 2 + a[m, 1] ** 2 > 1e-18
        if used[q]:
            wk[nu, 0], wk[nu, 1], wk[nu, 2] = a[m, 0], a[m, 1], b[m]
            wk[nu, 3] = math.sqrt(a[m, 0] ** 2 + a[m, 1] ** 2)
            nu += 1
    # the desired point
    w = _worst_used(wk, nu, dx, dy, math.inf)
    if w <= tol:
        return dx, dy, True
    best_cost, bx, by = math.inf, 0.0, 0.0
    least, lx, ly = w, dx, dy
    for q in range(ns):
        if not used[q]:
            continue
        m = sel[q]
        n2 = a[m, 0] ** 2 + a[m, 1] ** 2
        t = (a[m, 0] * dx + a[m, 1] * dy - b[m]) / n2
        x, y = dx - t * a[m, 0], dy - t * a[m, 1]
        best_cost, bx, by, least, lx, ly = _consider(wk, nu, tol, dx, dy, x, y, best_cost, bx, by, least, lx, ly)
    for qi in range(ns):
        i = sel[qi]
        for qj in range(qi + 1, ns):
            j = sel[qj]
            det = a[i, 0] * a[j, 1] - a[i, 1] * a[j, 0]
            if abs(det) <= 1e-12:
                continue
            x = (b[i] * a[j, 1] - b[j] * a[i, 1]) / det
            y = (a[i, 0] * b[j] - a[j, 0] * b[i]) / det
            best_cost, bx, by, least, lx, ly = _consider(wk, nu, tol, dx, dy, x, y, best_cost, bx, by, least, lx,
                                                         ly)
    if best_cost < math.inf:
        return bx, by, True
    return lx, ly, False


@njit(cache=True, nogil=True)
def _consider(wk, nu, tol, dx, dy, x, y, best_cost, bx, by, least, lx, ly):
    """One candidate (x, y): the nearest feasible so far (best_cost, bx, by) and the least violating
    (least, lx, ly), updated; a candidate no nearer than the best feasible is not checked."""
    c = (x - dx) ** 2 + (y - dy) ** 2
    found = best_cost < math.inf
    if found and not c < best_cost:
        return best_cost, bx, by, least, lx, ly
    w = _worst_used(wk, nu, x, y, -math.inf if found else least)
    if w <= tol and c < best_cost:
        best_cost, bx, by = c, x, y
    if w < least:
        least, lx, ly = w, x, y
    return best_cost, bx, by, least, lx, ly


@njit(cache=True, nogil=True)
def _worst_used(wk, nu, x, y, least):
    """The worst violation at (x, y) over the used rows ``wk[:nu]`` (qp2_kernel's _worst), or a
    lower bound of it above both the tolerance and ``least`` once one is found."""
    w = -math.inf
    for q in range(nu):
        s = (wk[q, 0] * x + wk[q, 1] * y - wk[q, 2]) / wk[q, 3]
        if s > w:
            w = s
            if w > 1e-9 and w >= least:
                return w
    return w


@njit(cache=True, nogil=True)
def _solve_safe_one(a, b, ks, unsure, sel, used, wk, dx, dy, ex, ey, g, wheel, cos_spin):
    """filter._solve_safe for one rover: the first solve over the lookahead point's rows and the
    wheels (all rows when ``unsure``), then, if it had no feasible point, from its least-violating
    point over the centre's rows and the wheels. Rows with ``a`` exactly 0 are left out (the QP
    skips them). (x, y, feasible of the first)."""
    mm = a.shape[0]
    ns = 0
    for m in range(0 if unsure else ks, mm):
        if a[m, 0] != 0.0 or a[m, 1] != 0.0:
            sel[ns] = m
            ns += 1
    x, y, feasible = _qp_rows(a, b, sel, ns, used, wk, dx, dy)
    if not feasible:
        ns = 0
        for m in range(mm):
            if ks <= m < 2 * ks:
                continue
            if a[m, 0] != 0.0 or a[m, 1] != 0.0:
                sel[ns] = m
                ns += 1
        x, y, _ = _qp_rows(a, b, sel, ns, used, wk, x, y)
        # boxed: turned on the spot toward (dx, dy), the fallback's forward speed kept (filter._spin)
        dot = _s2(ex * dx, ey * dy)
        speed = math.hypot(dx, dy)
        if dot < cos_spin * speed:
            cross = ex * dy - ey * dx
            v = _clip_s(_s2(x * ex, y * ey), 0.0, wheel)
            lat = _min(speed, 0.5 * (wheel - v) / g)
            if cross < 0.0:
                lat = -lat
            x, y = v * ex + lat * -ey, v * ey + lat * ex
    return x, y, feasible


_NRM_X = (1.0, -1.0, 0.0, 0.0)                  # the walls' inward normals (filter._static_rows)
_NRM_Y = (0.0, 0.0, 1.0, -1.0)


@njit(cache=True, nogil=True)
def filter_geometry_kernel(brute, d, idx, ok, nb_id, own_id, k, ub, position, e, nb_pos, has_area, discs):
    """The neighbour rows of each rover, filter.select_neighbours' (R, k), and the arguments of
    the arc cosines (R, k + 4·has_area + K) of the worst headings: neighbours, walls, discs.

    The rows: from the k-d tree's answer ``d``, ``idx`` (R, kk) over the finite rows ``ok`` of
    the neighbours; or, ``brute``, by comparing every rover with every neighbour — the same
    rows, but where the tree's order is not known for sure: two of the nearest within 1e-9 (of
    their squared distances) of each other, or one within 1e-9 of the bound ``ub``, or the
    rover's own position not finite. Those rovers are marked (``unsure`` (R,)) and left to the
    tree. Returns (rows, x, unsure)."""
    rr = position.shape[0]
    nk = discs.shape[0]
    s = (4 if has_area else 0) + nk
    rows = np.full((rr, k), -1, dtype=np.int64)
    x = np.zeros((rr, k + s))
    unsure = np.zeros(rr, dtype=np.bool_)
    kk = min(k + 1, ok.size)                 # the tree's k: the rover's own entry may be among them
    lim = kk + 1
    cand_d = np.empty(lim)
    cand_m = np.empty(lim, dtype=np.int64)
    ub2 = ub * ub
    win = ub2 + 1e-9 * ub2
    for r in range(rr):
        if brute:
            px, py = position[r, 0], position[r, 1]
            if not (math.isfinite(px) and math.isfinite(py)):
                unsure[r] = True
                continue
            n = 0                                # the lim nearest within win, in order
            for c in range(ok.size):
                m = ok[c]
                dx, dy = px - nb_pos[m, 0], py - nb_pos[m, 1]
                d2 = dx * dx + dy * dy
                if not d2 < win or (n == lim and not d2 < cand_d[n - 1]):
                    continue
                i = n if n < lim else lim - 1
                while i > 0 and cand_d[i - 1] > d2:
                    cand_d[i], cand_m[i] = cand_d[i - 1], cand_m[i - 1]
                    i -= 1
                cand_d[i], cand_m[i] = d2, m
                if n < lim:
                    n += 1
            for i in range(n):
                if abs(cand_d[i] - ub2) <= 1e-9 * ub2 or (i + 1 < n and i < kk
                                                          and cand_d[i + 1] - cand_d[i] <= 1e-9 * cand_d[i + 1]):
                    unsure[r] = True
            if unsure[r]:
                continue
            q = 0
            for i in range(min(n, kk)):
                if q >= k or not cand_d[i] < ub2:
                    break
                m = cand_m[i]
                if nb_id[m] == own_id[r]:
                    continue
                rows[r, q] = m
                q += 1
        else:
            q = 0
            for c in range(d.shape[1]):
                if q >= k:
                    break
                if not math.isfinite(d[r, c]):
                    continue
                row = ok[min(idx[r, c], ok.size - 1)]
                if nb_id[row] == own_id[r]:
                    continue
                rows[r, q] = row
                q += 1
        ex, ey = e[r, 0], e[r, 1]
        for j in range(k):
            if rows[r, j] < 0:
                continue
            m = rows[r, j]
            dcx, dcy = position[r, 0] - nb_pos[m, 0], position[r, 1] - nb_pos[m, 1]
            dcn = math.sqrt(_s2(dcx * dcx, dcy * dcy))
            x[r, j] = _clip_s(_s2(dcx * ex, dcy * ey) / _max(dcn, 1e-12), -1.0, 1.0)
        j = k
        if has_area:
            for q in range(4):                  # e @ nrm.T
                x[r, j + q] = _clip_s(ex * _NRM_X[q] + ey * _NRM_Y[q], -1.0, 1.0)
            j += 4
        for q in range(nk):
            dcx, dcy = position[r, 0] - discs[q, 0], position[r, 1] - discs[q, 1]
            dcn = math.sqrt(_s2(dcx * dcx, dcy * dcy))
            x[r, j + q] = _clip_s(_s2(dcx * ex, dcy * ey) / _max(dcn, 1e-12), -1.0, 1.0)
    return rows, x, unsure


@njit(cache=True, nogil=True)
def filter_kernel(rows, cw, position, e, command, width, radius, delta, driving, goal, has_goal, detour,
                  has_detour, nb_pos, nb_vel, nb_age, nb_rad, nb_done, has_done, has_area, area, discs, params, wheel,
                  max_speed):
    """filter._safety_filter_reference from the neighbour rows and ``cw`` (R, k + S), the cosines
    of the worst headings' angles: (command (R, 2), active, blocked, infeasible). ``params``:
    lookahead, margin, gain, range, moving, home, yield_m, yield_mps, blocked_ratio,
    heading_error, cos(−bias), sin(−bias), turn_keep_ratio, cos(spin), the centre's gain;
    ``wheel`` the wheels' limit, ``max_speed`` a neighbour's."""
    (l, margin, gam, range_m, moving_mps, home_m, yield_m, yield_mps, blocked_ratio, heading_error, cb,
     sb, keep_ratio, cos_spin, gam_c) = (params[0], params[1], params[2], params[3], params[4], params[5], params[6],
                                         params[7], params[8], params[9], params[10], params[11], params[12],
                                         params[13], params[14])
    rr, k = rows.shape[0], rows.shape[1]
    nk = discs.shape[0]
    nw = 4 if has_area else 0
    s = nw + nk
    ks = k + s
    mm = 2 * ks + 5
    out = np.empty((rr, 2))
    active = np.zeros(rr, dtype=np.bool_)
    blocked = np.zeros(rr, dtype=np.bool_)
    infeasible = np.zeros(rr, dtype=np.bool_)
    a = np.zeros((mm, 2))
    b = np.ones(mm)
    sel = np.empty(mm, dtype=np.int64)
    used = np.empty(mm, dtype=np.bool_)
    wk = np.empty((mm, 4))
    dcx = np.empty(k)
    dcy = np.empty(k)
    hcs = np.empty(k)
    movs = np.empty(k, dtype=np.bool_)
    for r in range(rr):
        ex, ey = e[r, 0], e[r, 1]
        nx, ny = -ey, ex
        px, py = position[r, 0] + l * ex, position[r, 1] + l * ey
        v_des = command[r, 0]
        omega = command[r, 1] / width[r]
        udx = v_des * ex + (l * omega) * nx
        udy = v_des * ey + (l * omega) * ny
        for m in range(mm):
            a[m, 0], a[m, 1], b[m] = 0.0, 0.0, 1.0
        # the neighbours: the centre's rows 0:k, the lookahead point's ks:ks + k
        for j in range(k):
            row = rows[r, j]
            has = row >= 0
            ri = max(row, 0)
            cx, cy = nb_pos[ri, 0], nb_pos[ri, 1]
            age = nb_age[ri]
            if age != age:
                age = math.inf
            age = _max(age, 0.0)
            reach = radius[r] + nb_rad[ri] + margin + max_speed * _min(age, 1e3)
            moving = math.hypot(nb_vel[ri, 0], nb_vel[ri, 1]) >= moving_mps
            share = 0.5 if moving else 1.0
            ddx, ddy = position[r, 0] - cx, position[r, 1] - cy
            hc = _s2(ddx * ddx, ddy * ddy) - reach * reach
            dcx[j], dcy[j], hcs[j], movs[j] = ddx, ddy, hc, moving
            if not has:
                continue
            dcn = math.sqrt(_s2(ddx * ddx, ddy * ddy))
            along = dcn * cw[r, j]
            a[j, 0], a[j, 1] = -2.0 * along * ex, -2.0 * along * ey
            b[j] = share * gam_c * _max(hc, 0.0)
            dpx, dpy = px - cx, py - cy
            h = _s2(dpx * dpx, dpy * dpy) - (reach + l) * (reach + l)
            a[ks + j, 0], a[ks + j, 1] = -2.0 * dpx, -2.0 * dpy
            dist = math.sqrt(_s2(dpx * dpx, dpy * dpy))
            b[ks + j] = _max(share * gam * h, -dist * wheel)
        # the walls: the centre's rows k:k + 4, the lookahead point's ks + k: ks + k + 4
        if has_area:
            for q in range(4):
                sx, sy = _NRM_X[q], _NRM_Y[q]
                w = area[q] if q % 2 == 0 else -area[q]
                pc = position[r, 0] * sx + position[r, 1] * sy      # position @ nrm.T
                pp = px * sx + py * sy
                hc = pc - w - radius[r] - margin
                hp = pp - w - radius[r] - margin - l
                if hc < range_m:
                    along = cw[r, k + q]
                    a[k + q, 0], a[k + q, 1] = -along * ex, -along * ey
                    b[k + q] = gam * _max(hc, 0.0)
                    a[ks + k + q, 0], a[ks + k + q, 1] = -sx, -sy
                    b[ks + k + q] = _max(gam * hp, -0.5 * wheel)
        # the discs, after the walls
        for q in range(nk):
            j = k + nw + q
            ddx, ddy = position[r, 0] - discs[q, 0], position[r, 1] - discs[q, 1]
            dcn = math.sqrt(_s2(ddx * ddx, ddy * ddy))
            reach = discs[q, 2] + margin
            hc = dcn * dcn - reach * reach
            if dcn - reach < range_m:
                along = dcn * cw[r, j]
                a[j, 0], a[j, 1] = -2.0 * along * ex, -2.0 * along * ey
                b[j] = gam * _max(hc, 0.0)
                dpx, dpy = px - discs[q, 0], py - discs[q, 1]
                dist = math.sqrt(_s2(dpx * dpx, dpy * dpy))
                hp = dist * dist - (reach + l) * (reach + l)
                a[ks + j, 0], a[ks + j, 1] = -2.0 * dpx, -2.0 * dpy
                b[ks + j] = _max(gam * hp, -dist * wheel)
        # the wheels: |u·e ± g u·n| ≤ v_wheel, and V ≥ 0
        g = width[r] / (2.0 * l)
        m0 = 2 * ks
        a[m0, 0], a[m0, 1] = ex + g * nx, ey + g * ny
        a[m0 + 1, 0], a[m0 + 1, 1] = ex - g * nx, ey - g * ny
        a[m0 + 2, 0], a[m0 + 2, 1] = -ex - g * nx, -ey - g * ny
        a[m0 + 3, 0], a[m0 + 3, 1] = -ex + g * nx, -ey + g * ny
        a[m0 + 4, 0], a[m0 + 4, 1] = -ex, -ey
        b[m0], b[m0 + 1], b[m0 + 2], b[m0 + 3], b[m0 + 4] = wheel, wheel, wheel, wheel, 0.0
        # an arrived rover that knows its goal keeps station and makes way
        if has_goal and not driving[r]:
            tgx, tgy = goal[r, 0] - position[r, 0], goal[r, 1] - position[r, 1]
            dg = math.hypot(tgx, tgy)
            hx, hy = 0.0, 0.0
            if dg > home_m:
                f = _min(dg, yield_mps) / _max(dg, 1e-12)
                hx, hy = tgx * f, tgy * f
            if yield_m <= 0:
                udx, udy = hx, hy
            else:
                pushx, pushy = 0.0, 0.0
                making_way = False
                for j in range(k):
                    row = rows[r, j]
                    ri = max(row, 0)
                    if row < 0:
                        on_way = False
                    elif has_done:
                        on_way = not nb_done[ri]
                    else:
                        on_way = movs[j]
                    dd = math.sqrt(_max(_s2(dcx[j] * dcx[j], dcy[j] * dcy[j]), 1e-24))
                    w = 0.0
                    if on_way:
                        gap = dd - math.sqrt(_max(dd * dd - hcs[j], 0.0))
                        w = yield_mps * _clip_s(1.0 - gap / yield_m, 0.0, 1.0)
                    if w > 0:
                        making_way = True
                    tx, ty = ((w / dd) * dcx[j], (w / dd) * dcy[j]) if w > 0 else (0.0, 0.0)
                    if j == 0:
                        pushx, pushy = tx, ty
                    else:
                        pushx, pushy = pushx + tx, pushy + ty
                if making_way:
                    nrm = _max(math.hypot(pushx, pushy), 1e-12)
                    ux, uy = pushx / nrm, pushy / nrm
                    dot = _s2(hx * ux, hy * uy)
                    udx, udy = pushx + (hx - dot * ux), pushy + (hy - dot * uy)
                else:
                    udx, udy = hx, hy
        # a driving rover on a detour steers to its sub-goal
        if has_detour and driving[r] and math.isfinite(detour[r, 0]) and math.isfinite(detour[r, 1]):
            tx, ty = detour[r, 0] - position[r, 0], detour[r, 1] - position[r, 1]
            nt = _max(math.hypot(tx, ty), 1e-12)
            sp = _max(v_des, yield_mps)
            udx, udy = tx * (sp / nt), ty * (sp / nt)
        speed_d = math.hypot(udx, udy)
        unsure = delta[r] > 2.0 * heading_error
        ux, uy, feasible = _solve_safe_one(a, b, ks, unsure, sel, used, wk, udx, udy, ex, ey, g, wheel, cos_spin)
        blk = (speed_d > 1e-9) and (math.hypot(ux, uy) < blocked_ratio * speed_d)
        if blk:
            ux2, uy2, feasible2 = _solve_safe_one(a, b, ks, unsure, sel, used, wk, cb * udx - sb * udy,
                                                  sb * udx + cb * udy, ex, ey, g, wheel, cos_spin)
            if math.hypot(ux, uy) > keep_ratio * math.hypot(ux2, uy2):   # the turn would cut it to < 1/ratio
                blk = False
            else:
                ux, uy, feasible = ux2, uy2, feasible2
        v_out = _clip_s(_s2(ux * ex, uy * ey), 0.0, wheel)
        dv_out = width[r] * _s2(ux * nx, uy * ny) / l
        room = 2.0 * (wheel - v_out)
        dv_out = _clip_a(dv_out, -room, room)
        act = not (_isclose(v_out, command[r, 0]) and _isclose(dv_out, command[r, 1]))
        active[r], blocked[r], infeasible[r] = act, blk, not feasible
        if act:
            out[r, 0], out[r, 1] = v_out, dv_out
        else:
            out[r, 0], out[r, 1] = command[r, 0], command[r, 1]
    return out, active, blocked, infeasible



@njit(cache=True, nogil=True)
def escape_kernel(best, stuck, detour, left, count, goal_before, position, goal, driving, dt, params, has_area,
                  area):
    """filter._escape_update_reference, rover by rover: the new (best, stuck, detour, left, count),
    the inputs untouched. ``params``: progress_m, stuck_s, detour_m, detour_s, margin_m."""
    progress, stuck_s, detour_m, detour_s, margin = params[0], params[1], params[2], params[3], params[4]
    rr = position.shape[0]
    best, stuck, detour, left, count = best.copy(), stuck.copy(), detour.copy(), left.copy(), count.copy()
    maxf = np.finfo(np.float64).max
    for r in range(rr):
        t = dt[r]                                           # np.nan_to_num(dt, nan=0.0)
        if t != t:
            t = 0.0
        elif t == math.inf:
            t = maxf
        elif t == -math.inf:
            t = -maxf
        d = math.hypot(goal[r, 0] - position[r, 0], goal[r, 1] - position[r, 1])
        on = math.isfinite(detour[r, 0])
        if on:
            left[r] = left[r] - t
        reached = on and math.hypot(detour[r, 0] - position[r, 0], detour[r, 1] - position[r, 1]) < progress
        new_goal = not (goal[r, 0] == goal_before[r, 0] and goal[r, 1] == goal_before[r, 1])
        if new_goal:
            best[r] = math.inf
        end = on and (left[r] <= 0 or reached or not driving[r] or new_goal)
        if end:
            detour[r, 0], detour[r, 1] = math.nan, math.nan
            best[r] = d
        on = on and not end
        better = d < best[r] - progress
        if better or not driving[r]:
            best[r] = d
        if better or not driving[r] or on or end:
            stuck[r] = 0.0
        else:
            stuck[r] = stuck[r] + t
        if driving[r] and not on and stuck[r] > stuck_s:
            wx, wy = goal[r, 0] - position[r, 0], goal[r, 1] - position[r, 1]
            nw = _max(math.hypot(wx, wy), 1e-12)
            wx, wy = wx / nw, wy / nw
            sx, sy = position[r, 0] + detour_m * wy, position[r, 1] + detour_m * -wx
            if has_area:
                pad = 0.5 + margin
                sx = _clip_s(sx, area[0] + pad, area[1] - pad)
                sy = _clip_s(sy, area[2] + pad, area[3] - pad)
            detour[r, 0], detour[r, 1] = sx, sy
            left[r] = detour_s
            count[r] += 1
            stuck[r] = 0.0
    return best, stuck, detour, left, count
