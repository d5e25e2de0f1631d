"""The skid-steer step as one compiled kernel (the same computation as SkidSteer.step_reference:
clamp, speed-loop errors, slip width, exact arc — none for a rover commanded to stop —,
Ornstein–Uhlenbeck update), and the actuated vehicle's motion (SkidSteer.move with ``actuation``:
latency queue, acceleration ramps, first-order speed loop, the pose on substeps)."""

from __future__ import annotations

import math

from .._jit import njit

TWO_PI = 2.0 * math.pi


@njit(cache=True, nogil=True)
def skid_steer_kernel(state, command, dt, noise, disturbance, a, err_max, model, width_plain, track_width, chi_ref,
                      k_v, k_w, v_ref, dv_ref, chi_max, icr_width, vmax):
    b = state.shape[0]
    out = state.copy()
    for i in range(b):
        v_c, dv_c = command[i, 0], command[i, 1]
        right = min(max(v_c + 0.5 * dv_c, -vmax), vmax)
        left = min(max(v_c - 0.5 * dv_c, -vmax), vmax)
        if right != 0.0 or left != 0.0:  # a rover commanded to stop keeps its pose
            _arc(state, out, i, right, left, model, width_plain, track_width, chi_ref, k_v, k_w, v_ref, dv_ref,
                 chi_max, icr_width, dt)
        if disturbance:
            for j in range(2):
                e = a * state[i, 3 + j] + noise[i, j]
                out[i, 3 + j] = min(max(e, -err_max), err_max)
    return out


@njit(cache=True, nogil=True)
def _arc(state, out, i, right, left, model, width_plain, track_width, chi_ref, k_v, k_w, v_ref, dv_ref, chi_max,
         icr_width, dt):
    """Row i's pose after ``dt`` on the exact arc of clamped wheel commands ``right``, ``left``."""
    scale = state[i, 6]
    if right != 0.0:
        right += state[i, 3]
    if left != 0.0:
        left += state[i, 4]
    right *= scale
    left *= scale
    v = 0.5 * (right + left)
    dv = right - left
    w = dv / _width(model, v, dv, state[i, 5], width_plain, track_width, chi_ref, k_v, k_w, v_ref, dv_ref, chi_max,
                    icr_width)
    out[i, 0], out[i, 1], out[i, 2] = state[i, 0], state[i, 1], state[i, 2]
    _pose_arc(out, i, v, w, dt)


# -- the actuated vehicle: command latency, acceleration limits, first-order speed loop ----------

ACT = 7            # first actuation column: set V, set ΔV, out V, out ΔV, target V, target ΔV, queued
QUEUE = ACT + 7    # then QUEUE_SLOTS commands in transit, each (V, ΔV, time until it reaches the wheels)
QUEUE_SLOTS = 4
SNAP = 1e-9        # m/s: a speed-loop output this close to a constant set point has reached it


@njit(cache=True, nogil=True)
def _ramp(cur, target, up, down):
    """Slope and duration of the ramp from ``cur`` towards ``target``: away from zero at ``up``,
    towards it at ``down``; a ramp through zero ends at zero (the next one starts from there)."""
    if cur == target:
        return 0.0, math.inf, target
    if cur * target < 0.0:      # opposite signs: slow down to zero first
        return (-down if cur > 0.0 else down), abs(cur) / down, 0.0
    rate = up if abs(target) > abs(cur) else down
    return (rate if target > cur else -rate), abs(target - cur) / rate, target


@njit(cache=True, nogil=True)
def _lag(y0, r0, slope, h, tau):
    """First-order lag ``y' = (r − y)/τ`` behind ``r = r0 + slope·t`` over ``h``: (y(h), mean of y)."""
    if tau <= 0.0:
        return r0 + slope * h, r0 + 0.5 * slope * h
    c = y0 - r0 + slope * tau
    e = math.exp(-h / tau)
    y = r0 + slope * h - slope * tau + c * e
    mean = r0 + 0.5 * slope * h - slope * tau + c * tau * (1.0 - e) / h
    return y, mean


@njit(cache=True, nogil=True)
def _width(model, v, dv, scale, width_plain, track_width, chi_ref, k_v, k_w, v_ref, dv_ref, chi_max, icr_width):
    if model == 1:      # slip
        g = 1.0 + k_v * (abs(v) / v_ref - 1.0) + k_w * (abs(dv) / dv_ref - 1.0)
        chi = min(1.0 + (chi_ref - 1.0) * max(g, 0.0), chi_max)
        return track_width * chi * scale
    if model == 2:      # icr
        return icr_width * scale
    return width_plain


@njit(cache=True, nogil=True)
def _pose_arc(out, i, v, w, h):
    half = 0.5 * w * h
    if abs(half) < 1e-8:
        sinc = 1.0 - half * half / 6.0
    else:
        sinc = math.sin(half) / half
    chord = v * h * sinc
    mid = out[i, 2] + half
    out[i, 0] += chord * math.cos(mid)
    out[i, 1] += chord * math.sin(mid)
    out[i, 2] = (out[i, 2] + 2.0 * half + math.pi) % TWO_PI - math.pi


@njit(cache=True, nogil=True)
def _drive(out, i, h, model, width_plain, track_width, chi_ref, k_v, k_w, v_ref, dv_ref, chi_max, icr_width, vmax,
           accel, decel, dv_accel, dv_decel, tau, h_max):
    """Row i over ``h`` s with its wheel target held: the ramps, the speed loop, the pose."""
    tr = min(max(out[i, ACT + 4] + 0.5 * out[i, ACT + 5], -vmax), vmax)
    tl = min(max(out[i, ACT + 4] - 0.5 * out[i, ACT + 5], -vmax), vmax)
    tv, tdv = 0.5 * (tr + tl), tr - tl
    left = h
    while left > 0.0:
        sv, yv = out[i, ACT], out[i, ACT + 2]
        sd, yd = out[i, ACT + 1], out[i, ACT + 3]
        slope_v, end_v, to_v = _ramp(sv, tv, accel, decel)
        slope_d, end_d, to_d = _ramp(sd, tdv, dv_accel, dv_decel)
        steady = slope_v == 0.0 and slope_d == 0.0 and yv == sv and yd == sd
        sub = left if steady else min(left, h_max)
        sub = min(sub, end_v, end_d)
        nv = to_v if sub == end_v else sv + slope_v * sub
        nd = to_d if sub == end_d else sd + slope_d * sub
        yv1, mv = _lag(yv, sv, slope_v, sub, tau)
        yd1, md = _lag(yd, sd, slope_d, sub, tau)
        if slope_v == 0.0 and abs(yv1 - nv) < SNAP:
            yv1 = nv
        if slope_d == 0.0 and abs(yd1 - nd) < SNAP:
            yd1 = nd
        if mv != 0.0 or md != 0.0:
            # the speed loop's error rides on a side whose set point is not zero
            er = out[i, 3] if (sv + 0.5 * sd != 0.0 or nv + 0.5 * nd != 0.0) else 0.0
            el = out[i, 4] if (sv - 0.5 * sd != 0.0 or nv - 0.5 * nd != 0.0) else 0.0
            scale = out[i, 6]
            v = (mv + 0.5 * (er + el)) * scale
            dv = (md + er - el) * scale
            width = _width(model, v, dv, out[i, 5], width_plain, track_width, chi_ref, k_v, k_w, v_ref, dv_ref,
                           chi_max, icr_width)
            _pose_arc(out, i, v, dv / width, sub)
        out[i, ACT], out[i, ACT + 1], out[i, ACT + 2], out[i, ACT + 3] = nv, nd, yv1, yd1
        left = 0.0 if sub >= left else left - sub


@njit(cache=True, nogil=True)
def actuated_row(out, i, cv, cdv, dt_i, model, width_plain, track_width, chi_ref, k_v, k_w, v_ref, dv_ref, chi_max,
                 icr_width, vmax, accel, decel, dv_accel, dv_decel, tau, latency, h_max):
    """Row i of ``out`` (in place) after ``dt_i`` s with the command ``cv``, ``cdv`` held."""
    n = int(out[i, ACT + 6])
    if latency > 0.0:
        if n > 0:
            lv, ld = out[i, QUEUE + 3 * (n - 1)], out[i, QUEUE + 3 * (n - 1) + 1]
        else:
            lv, ld = out[i, ACT + 4], out[i, ACT + 5]
        if cv != lv or cdv != ld:               # a new command: it reaches the wheels in `latency` s
            if n == QUEUE_SLOTS:                # full: the oldest goes through now
                out[i, ACT + 4], out[i, ACT + 5] = out[i, QUEUE], out[i, QUEUE + 1]
                for j in range(n - 1):
                    for c in range(3):
                        out[i, QUEUE + 3 * j + c] = out[i, QUEUE + 3 * (j + 1) + c]
                n -= 1
            out[i, QUEUE + 3 * n], out[i, QUEUE + 3 * n + 1], out[i, QUEUE + 3 * n + 2] = cv, cdv, latency
            n += 1
    else:
        out[i, ACT + 4], out[i, ACT + 5] = cv, cdv
    left = dt_i
    while True:
        piece = left
        if n > 0 and out[i, QUEUE + 2] < piece:
            piece = max(out[i, QUEUE + 2], 0.0)
        if piece > 0.0:
            _drive(out, i, piece, model, width_plain, track_width, chi_ref, k_v, k_w, v_ref, dv_ref, chi_max,
                   icr_width, vmax, accel, decel, dv_accel, dv_decel, tau, h_max)
            for j in range(n):
                out[i, QUEUE + 3 * j + 2] -= piece
            left -= piece
        if n > 0 and out[i, QUEUE + 2] <= 0.0:  # the oldest command reaches the wheels
            out[i, ACT + 4], out[i, ACT + 5] = out[i, QUEUE], out[i, QUEUE + 1]
            for j in range(n - 1):
                for c in range(3):
                    out[i, QUEUE + 3 * j + c] = out[i, QUEUE + 3 * (j + 1) + c]
            n -= 1
            for c in range(3):
                out[i, QUEUE + 3 * n + c] = 0.0
            continue
        if left <= 0.0:
            break
    out[i, ACT + 6] = n

@njit(cache=True, nogil=True)
def actuated_move_kernel(state, command, dt, model, width_plain, track_width, chi_ref, k_v, k_w, v_ref, dv_ref,
                         chi_max, icr_width, vmax, accel, decel, dv_accel, dv_decel, tau, latency, h_max):
    """Poses and actuation state after ``dt[i]`` s with ``command`` held (SkidSteer.move, actuated)."""
    b = state.shape[0]
    out = state.copy()
    for i in range(b):
        actuated_row(out, i, command[i, 0], command[i, 1], dt[i], model, width_plain, track_width, chi_ref, k_v, k_w,
                     v_ref, dv_ref, chi_max, icr_width, vmax, accel, decel, dv_accel, dv_decel, tau, latency, h_max)
    return out
