"""The skid-steer step as one compiled kernel (the same computation as SkidSteer.step_reference:
clamp, speed-loop errors, slip width, exact arc — none for a rover commanded to stop —,
Ornstein–Uhlenbeck update)."""

from __future__ import annotations

import math

from numba import njit

TWO_PI = 2.0 * math.pi


@njit(cache=True, nogil=True)
def skid_steer_kernel(state, command, dt, noise, disturbance, a, err_max, slip, width_plain, track_width, chi_ref,
                      k_v, k_w, v_ref, dv_ref, chi_max, vmax):
    b = state.shape[0]
    out = state.copy()
    for i in range(b):
        v_c, dv_c = command[i, 0], command[i, 1]
        right = min(max(v_c + 0.5 * dv_c, -vmax), vmax)
        left = min(max(v_c - 0.5 * dv_c, -vmax), vmax)
        if right != 0.0 or left != 0.0:  # a rover commanded to stop keeps its pose
            _arc(state, out, i, right, left, slip, width_plain, track_width, chi_ref, k_v, k_w, v_ref, dv_ref,
                 chi_max, dt)
        if disturbance:
            for j in range(2):
                e = a * state[i, 3 + j] + noise[i, j]
                out[i, 3 + j] = min(max(e, -err_max), err_max)
    return out


@njit(cache=True, nogil=True)
def _arc(state, out, i, right, left, slip, width_plain, track_width, chi_ref, k_v, k_w, v_ref, dv_ref, chi_max, dt):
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
    if slip:
        g = 1.0 + k_v * (abs(v) / v_ref - 1.0) + k_w * (abs(dv) / dv_ref - 1.0)
        chi = min(1.0 + (chi_ref - 1.0) * max(g, 0.0), chi_max)
        width = track_width * chi * state[i, 5]
    else:
        width = width_plain
    w = dv / width
    half = 0.5 * w * dt
    if abs(half) < 1e-8:
        sinc = 1.0 - half * half / 6.0
    else:
        sinc = math.sin(half) / half
    chord = v * dt * sinc
    mid = state[i, 2] + half
    out[i, 0] = state[i, 0] + chord * math.cos(mid)
    out[i, 1] = state[i, 1] + chord * math.sin(mid)
    out[i, 2] = (state[i, 2] + 2.0 * half + math.pi) % TWO_PI - math.pi
