"""How far a rover's heading may be off: the doubt ``δ`` the safety filter takes its barriers over
(every heading within ``±δ`` of the estimate), derived from the estimator and the vehicle models.

The filter's barriers hold only if ``δ`` is at least the true heading error. A rover reads its
heading from its estimated velocity while it moves; while it is too slow (or commanded so) it
carries the heading on by its commands, ``ΔV / L`` over each tick (:func:`roverbed.onboard.onboard_avoid`).
The doubt (``AvoidanceConfig.heading_doubt = "derived"``; not the default, which is the assumed
``heading_error_rad + turn_error_ratio · Σ|turn|``: README):

* **Read from the velocity** (:func:`read_doubt`): ``k σ⊥ / |v| + τ ω``. ``σ⊥²`` is the
  estimator's own variance of the velocity across its direction (the time-stamped filter's
  ``nᵀ P_vv n``, ``n ⊥ v``; first order, ``σ_θ = σ⊥ / |v|`` as
  :func:`roverbed.estimation.heading_from_velocity` has it), ``k`` =
  ``AvoidanceConfig.read_sigmas``. ``τ`` is the estimator's delay: in its steady state the velocity
  of a constant-gain filter lags a constant acceleration by ``τ = K_p / K_v − T / 2`` (the α-β
  filter's ``T (α/β − 1/2)``), and its gain is ``K = P⁺ Hᵀ R⁻¹``, so ``K_p / K_v = P_pp / P_pv``
  from the covariance alone; the ``− T/2`` is left out (a bound). The velocity turns with the rover,
  so its direction lags by ``τ ω``, ``ω`` the turn rate the last command made, ``|ΔV| / L`` times
  the most a vehicle turns beyond it (``1 + turn_net_ratio + turn_spread_ratio``, below). A
  thesis-mode estimator carries no covariance: its doubt is the assumed ``heading_error_rad``.
* **Carried through turns** (:func:`turn_doubt`), added to the doubt of the heading as last read:
  ``a |Σ turn| + b Σ |turn| + c t``. The vehicle turns by ``(1 + ρ) ΔV / L dt`` where the rover
  counts ``ΔV / L dt``; ``ρ`` is a run's own (its width and speed scatter) and depends on the
  command (the slip model's width grows with the speed and the turn rate). Write it as a run's
  centre ``ρ_c`` and a spread ``|ρ − ρ_c| ≤ h``: the error of turns ``t_i`` is
  ``Σ t_i ρ_i = ρ_c Σ t_i + Σ t_i (ρ_i − ρ_c)``, at most ``|ρ_c| |Σ t_i| + h Σ |t_i|`` — a
  width-scale part that cancels over a turn and its return, and a part that does not. The speed
  loop's errors (each side within ``wheel_speed_error_max_mps`` of its command) turn the rover
  at up to ``c`` rad/s more while its wheels turn, whatever the command. ``a``, ``b``, ``c`` are
  measured from :mod:`roverbed.vehicles`' models (:func:`turn_error_cover`: the 99.9th
  percentiles over 2000 runs of each model, the centre and half-range of ``ρ`` over every command
  a carried step may give, ``V ∈ [0, 0.7]``, ``|ΔV| ≤ 2 (0.7 − V)``).
"""

from __future__ import annotations

import numpy as np

__all__ = ["read_doubt", "turn_doubt", "turn_error_cover"]


def read_doubt(cfg, track, velocity, differential, width_m: float) -> np.ndarray:
    """The doubt (R,) rad of headings read from the estimated ``velocity`` (R, 2) m/s: ``k σ⊥ / |v|
    + τ ω`` (module doc) from the time-stamped filter's covariance ``track.P`` (R, 4, 4), at the
    filter's time; ``differential`` (R,) the last command's ``ΔV`` m/s, ``width_m`` the width that
    turns it into a turn rate. ``track`` None (a thesis-mode estimator): ``heading_error_rad``.
    Not clipped (at most π is the caller's)."""
    v = np.asarray(velocity, dtype=float)
    if track is None:
        return np.full(v.shape[0], cfg.heading_error_rad)
    speed = np.hypot(v[:, 0], v[:, 1])
    with np.errstate(invalid="ignore", divide="ignore"):
        n = np.stack([-v[:, 1], v[:, 0]], axis=1) / speed[:, None]
        P = track.P
        s_vv = np.einsum("ri,rij,rj->r", n, P[:, 2:4, 2:4], n)
        s_pp = np.einsum("ri,rij,rj->r", n, P[:, 0:2, 0:2], n)
        s_pv = np.einsum("ri,rij,rj->r", n, P[:, 0:2, 2:4], n)
        sigma = np.sqrt(np.maximum(s_vv, 0.0)) / speed
        lag = np.where(s_pv > 0.0, s_pp / s_pv, 0.0)
    rate = np.abs(np.asarray(differential, dtype=float)) / width_m * (1.0 + cfg.turn_net_ratio + cfg.turn_spread_ratio)
    out = cfg.read_sigmas * sigma + lag * rate
    return np.where(np.isfinite(out), out, np.pi)


def turn_doubt(cfg, net, turned, carried_s) -> np.ndarray:
    """The doubt (R,) rad a heading carried through turns adds to its read one: ``a |net| + b
    turned + c carried_s`` — ``net`` (R,) rad the signed turn the commands made since the heading
    was read, ``turned`` (R,) the same in absolute value, ``carried_s`` (R,) s the time carried with
    the wheels turning (module doc)."""
    return (cfg.turn_net_ratio * np.abs(np.asarray(net, dtype=float)) + cfg.turn_spread_ratio * np.asarray(turned)
            + cfg.wheel_turn_rate_radps * np.asarray(carried_s))


def turn_error_cover(models=None, runs: int = 2000, seed: int = 0, percentile: float = 99.9, width_m=None,
                     dt: float = 0.05, disturbance: bool = True) -> dict:
    """Measured from :class:`roverbed.vehicles.SkidSteer`'s models (each with its disturbances:
    per-run width and speed scatter, the speed loop's errors): for ``runs`` runs of each model, a
    step of every command a carried rover may give (``V`` 0–0.7 m/s in 15 steps, ``|ΔV|`` 0.005–1.4
    m/s in 60, within the wheels' ``|V ± ΔV/2| ≤ 0.7``), its wheel errors set aside, gives the
    run's ratio ``1 + ρ`` of the true turn to the counted ``ΔV / width_m dt``; and a slow straight
    second (V = 0.02 m/s) with both sides' errors at their bound, opposite, the turn rate they make.
    Returns per model ``{"centre": percentile of |ρ_c|, "spread": of the half-range h, "wheels":
    of that turn rate (rad/s)}`` over the runs (module doc). ``disturbance`` False: the models
    without their scatter and errors (one run's figures are then the model's own)."""
    from ..vehicles.skid_steer import ERR_LEFT, ERR_RIGHT, HEADING, MODELS, P3AT, SkidSteer

    width = float(P3AT.effective_width_m if width_m is None else width_m)
    wheel = P3AT.max_wheel_speed_mps
    vv, dd = np.meshgrid(np.linspace(0.0, wheel, 15), np.linspace(0.005, 2 * wheel, 60))
    vv, dd = vv.ravel(), dd.ravel()
    ok = dd <= 2.0 * (wheel - vv) + 1e-12
    vv, dd = vv[ok], dd[ok]
    rng = np.random.default_rng(seed)
    out = {}
    for model in (MODELS if models is None else models):
        veh = SkidSteer(model=model, disturbance=disturbance)
        s0 = veh.initial_state(np.zeros((runs, 3)), rng if disturbance else None)
        s = np.repeat(s0, vv.size, axis=0)
        s[:, ERR_RIGHT] = s[:, ERR_LEFT] = 0.0
        cmd = np.tile(np.stack([vv, dd], axis=1), (runs, 1))
        after = veh.move(s, cmd, dt)
        true = (after[:, HEADING] - s[:, HEADING] + np.pi) % (2 * np.pi) - np.pi
        rho = (true / (cmd[:, 1] / width * dt)).reshape(runs, -1) - 1.0
        lo, hi = rho.min(axis=1), rho.max(axis=1)
        s = s0.copy()
        bound = veh.params.wheel_speed_error_max_mps
        s[:, ERR_RIGHT], s[:, ERR_LEFT] = bound, -bound
        after = veh.move(s, np.tile([0.02, 0.0], (runs, 1)), 1.0)
        rate = np.abs((after[:, HEADING] - s[:, HEADING] + np.pi) % (2 * np.pi) - np.pi)
        out[model] = {"centre": float(np.percentile(np.abs(0.5 * (lo + hi)), percentile)),
                      "spread": float(np.percentile(0.5 * (hi - lo), percentile)),
                      "wheels": float(np.percentile(rate, percentile))}
    return out
