"""The loop tick as one compiled kernel: switching rule, guidance, heading loop (see controller.py).

It computes the same thing as composing :func:`advance_plan`, :func:`cross_track`,
:func:`ground_track_heading` / :func:`proportional_heading` and :func:`heading_command`
(tests hold them to agree), without the per-call overhead of two dozen small numpy operations.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

TWO_PI = 2.0 * math.pi


@njit(cache=True, nogil=True)
def _wrap(a):
    return (a + math.pi) % TWO_PI - math.pi


@njit(cache=True, nogil=True)
def controller_kernel(waypoints, count, target, origin, done, position, heading, proportional, speed, kv, tau,
                      max_intercept, acceptance, passing, vmax, dvmax):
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
        d_out[i] = d
        # guidance
        if proportional:
            th_d = math.atan2(wy - py, wx - px)
        else:
            denom = tau * abs(speed[i])
            if denom > 0.0:
                ic = min(max(d / denom, -max_intercept), max_intercept)
            else:
                ic = max_intercept * (1.0 if d > 0 else (-1.0 if d < 0 else 0.0))
            th_d = _wrap(math.atan2(uy, ux) - ic)
        th_out[i] = th_d
        # heading loop (heading_command)
        raw = kv * v_cmd * _wrap(th_d - heading[i])
        dv = min(max(raw, -limit), limit)
        if dn[i]:
            v_out[i], dv_out[i], sat_out[i] = 0.0, 0.0, False
        else:
            v_out[i], dv_out[i], sat_out[i] = v_cmd, dv, abs(raw) > limit
    return v_out, dv_out, th_out, d_out, sat_out, tgt, org, dn
