"""The loop tick as one compiled kernel: switching rule, guidance, heading loop (see controller.py).

It computes the same thing as composing :func:`advance_plan`, :func:`cross_track`,
:func:`ground_track_heading` / :func:`proportional_heading` and :func:`heading_command`
(tests hold them to agree), without the per-call overhead of two dozen small numpy operations.
"""

from __future__ import annotations

import math

import numpy as np
from .._jit import njit

TWO_PI = 2.0 * math.pi
STOP_CRAWL_MPS = 0.02
"""Braking onto the final waypoint: the slowest speed commanded before it is passed, so that an
estimate a few millimetres short cannot hold the rover there (a stop from it covers ~3 mm on the
actuated P3-AT)."""


@njit(cache=True, nogil=True)
def _wrap(a):
    return (a + math.pi) % TWO_PI - math.pi


@njit(cache=True, nogil=True)
def _fillet(cx, cy, u1x, u1y, u2x, u2y, radius, in_len, out_len):
    """The arc of ``radius`` tangent to a corner at (cx, cy) from direction u1 to u2: its turn's sign,
    tangent distance D from the corner and radius (both shrunk to fit half of each leg); (0, 0, 0)
    for no corner."""
    turn = math.atan2(u1x * u2y - u1y * u2x, u1x * u2x + u1y * u2y)
    if abs(turn) < 1e-6 or abs(turn) > 0.9 * math.pi:
        return 0.0, 0.0, 0.0
    t = math.tan(0.5 * abs(turn))
    dist = min(radius * t, 0.5 * in_len, 0.5 * out_len)
    return (1.0 if turn > 0 else -1.0), dist, dist / t


@njit(cache=True, nogil=True)
def control_row(i, waypoints, count, tgt, org, dn, position, heading, proportional, speed, kv, tau, max_intercept,
                acceptance, passing, band, vmax, dvmax, turn_radius, width_ff, stop_decel, stop_lead):
    """Rover i's tick: its plan progress ``tgt[i]``, ``org[i]``, ``dn[i]`` advanced in place; returns
    (V, ΔV, θ_d, cross-track d, saturated)."""
    v_cmd = min(max(speed[i], -vmax), vmax)
    limit = min(dvmax, 2.0 * (vmax - abs(v_cmd)))
    px, py = position[i, 0], position[i, 1]
    # switching rule (advance_plan)
    k = tgt[i]
    wx, wy = waypoints[i, k, 0], waypoints[i, k, 1]
    if not dn[i]:
        ax, ay = org[i, 0], org[i, 1]
        rx, ry = wx - ax, wy - ay
        length = math.hypot(rx, ry)
        switch = math.hypot(wx - px, wy - py) <= acceptance
        if passing and not switch:
            if length < 1e-9:
                # zero-length leg: along-track progress is measured towards the target itself
                ux, uy = wx - px, wy - py
                nrm = math.hypot(ux, uy)
                s = 0.0 if nrm == 0.0 else ((px - ax) * ux + (py - ay) * uy) / nrm
            else:
                s = ((px - ax) * rx + (py - ay) * ry) / length
            switch = s >= length
            if switch and length >= 1e-9 and abs((rx * (py - ay) - ry * (px - ax)) / length) > band:
                # passed far to the side (pushed off its way): not reached; the leg starts afresh here
                switch = False
                org[i, 0], org[i, 1] = px, py
            if not switch and turn_radius > 0.0 and length >= 1e-9 and k < count[i] - 1:
                # anticipating turns: the leg ends where the arc crosses the corner's bisector
                nx, ny = waypoints[i, k + 1, 0] - wx, waypoints[i, k + 1, 1] - wy
                nl = math.hypot(nx, ny)
                if nl > 1e-9:
                    bx, by = rx / length + nx / nl, ry / length + ny / nl
                    switch = math.hypot(bx, by) > 1e-6 and (px - wx) * bx + (py - wy) * by >= 0.0
        if switch:
            org[i, 0], org[i, 1] = wx, wy
            if k >= count[i] - 1:
                dn[i] = True
            else:
                tgt[i] = k + 1
                k += 1
                wx, wy = waypoints[i, k, 0], waypoints[i, k, 1]
    # leg geometry (cross_track)
    ax, ay = org[i, 0], org[i, 1]
    rx, ry = wx - ax, wy - ay
    length = math.hypot(rx, ry)
    degenerate = length < 1e-9
    if degenerate:
        rx, ry = wx - px, wy - py
    nrm = math.hypot(rx, ry)
    if nrm > 0.0:
        ux, uy = rx / nrm, ry / nrm
    else:
        ux, uy = 1.0, 0.0
    d = 0.0 if degenerate else ux * (py - ay) - uy * (px - ax)
    # turn anticipation: on the arc of turn_radius tangent to the corner ahead or just behind
    arc, ff = False, 0.0
    cx, cy, u1x, u1y = 0.0, 0.0, 1.0, 0.0
    g_ux, g_uy, g_d = ux, uy, d
    v_leg = speed[i]
    if turn_radius > 0.0 and not proportional and not degenerate and not dn[i]:
        s_along = ux * (px - ax) + uy * (py - ay)
        sgn, dist, rad = 0.0, 0.0, 0.0
        if k < count[i] - 1:                   # the corner at the target
            nx, ny = waypoints[i, k + 1, 0] - wx, waypoints[i, k + 1, 1] - wy
            nl = math.hypot(nx, ny)
            if nl > 1e-9:
                sgn, dist, rad = _fillet(wx, wy, ux, uy, nx / nl, ny / nl, turn_radius, length, nl)
                if sgn != 0.0 and length - s_along <= dist:
                    arc = True
                    cx, cy, u1x, u1y = wx, wy, ux, uy
        if not arc and k >= 2:                 # the corner at the leg's start
            qx, qy = ax - waypoints[i, k - 2, 0], ay - waypoints[i, k - 2, 1]
            ql = math.hypot(qx, qy)
            if ql > 1e-9:
                sgn, dist, rad = _fillet(ax, ay, qx / ql, qy / ql, ux, uy, turn_radius, ql, length)
                if sgn != 0.0 and s_along <= dist:
                    arc = True
                    cx, cy, u1x, u1y = ax, ay, qx / ql, qy / ql
        if arc:
            ccx = cx - dist * u1x - sgn * rad * u1y
            ccy = cy - dist * u1y + sgn * rad * u1x
            rx_, ry_ = px - ccx, py - ccy
            rho = math.hypot(rx_, ry_)
            if rho > 1e-9:
                g_ux, g_uy = -sgn * ry_ / rho, sgn * rx_ / rho   # the arc's direction here
                g_d = sgn * (rad - rho)
                ff = sgn * width_ff / rad
    if stop_decel > 0.0 and not degenerate and not dn[i] and k == count[i] - 1:  # stand on the last waypoint
        # v = √(2a(s − v·lead)): the speed the wheels will still have when the command reaches them
        togo = max(length - (ux * (px - ax) + uy * (py - ay)), 0.0)
        al = stop_decel * stop_lead
        v_stop = max(math.sqrt(al * al + 2.0 * stop_decel * togo) - al, STOP_CRAWL_MPS)
        if v_stop < abs(v_leg):
            v_leg = v_stop if v_leg > 0 else -v_stop
    if v_leg != speed[i]:
        v_cmd = min(max(v_leg, -vmax), vmax)
        limit = min(dvmax, 2.0 * (vmax - abs(v_cmd)))
    # guidance
    if proportional:
        th_d = math.atan2(wy - py, wx - px)
    else:
        denom = tau * abs(speed[i])
        if denom > 0.0:
            ic = min(max(g_d / denom, -max_intercept), max_intercept)
        else:
            ic = max_intercept * (1.0 if g_d > 0 else (-1.0 if g_d < 0 else 0.0))
        th_d = _wrap(math.atan2(g_uy, g_ux) - ic)
    # heading loop (heading_command), with the arc's curvature fed forward
    raw = kv * v_cmd * _wrap(th_d - heading[i]) + ff * v_cmd
    dv = min(max(raw, -limit), limit)
    if dn[i]:
        return 0.0, 0.0, th_d, d, False
    return v_cmd, dv, th_d, d, abs(raw) > limit

@njit(cache=True, nogil=True)
def controller_kernel(waypoints, count, target, origin, done, position, heading, proportional, speed, kv, tau,
                      max_intercept, acceptance, passing, band, vmax, dvmax, turn_radius, width_ff, stop_decel,
                      stop_lead):
    b = position.shape[0]
    v_out = np.empty(b)
    dv_out = np.empty(b)
    th_out = np.empty(b)
    d_out = np.empty(b)
    sat_out = np.empty(b, dtype=np.bool_)
    tgt = target.copy()
    org = origin.copy()
    dn = done.copy()
    for i in range(b):
        v_out[i], dv_out[i], th_out[i], d_out[i], sat_out[i] = control_row(
            i, waypoints, count, tgt, org, dn, position, heading, proportional, speed, kv, tau, max_intercept,
            acceptance, passing, band, vmax, dvmax, turn_radius, width_ff, stop_decel, stop_lead)
    return v_out, dv_out, th_out, d_out, sat_out, tgt, org, dn
