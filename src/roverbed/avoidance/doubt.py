"""How far a rover's heading may be off: the doubt ``δ`` the safety filter takes its barriers over
(every heading within ``±δ`` of the estimate), derived from the estimator and the vehicle models.

The filter's barriers hold only if ``δ`` is at least the true heading error. A rover reads its
heading from its estimated velocity while it moves; while it is too slow (or commanded so) it
carries the heading on by its commands, ``ΔV / L`` over each tick (:func:`roverbed.onboard.onboard_avoid`).
The doubt (``AvoidanceConfig.heading_doubt = "derived"``, the default; ``"assumed"`` is the
former ``heading_error_rad + turn_error_ratio · Σ|turn|``, which the true error exceeded: README):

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
* **Read from the track** (:func:`chord_read`, ``AvoidanceConfig.chord_read``): a rover keeps its
  newest fixes (:class:`TrackHistory`, ``chord_history`` of them) with the running sums of its
  commands' turn ``Θ`` (signed), ``S`` (absolute) and wheel time ``W`` at each. The chord from
  the newest fix back to an older one is the mean of the directions the rover moved in over the
  window, so it lies within ``max |θ(s) − θ*|`` of any heading ``θ*`` of the window. The
  commands turned ``Θ`` over it through a range ``[Θ_lo, Θ_hi]``, so some instant ``s*`` has
  ``Θ(s*) = Θ_ref``, the range's middle, and every heading of the window is within
  ``(1 + a) dev + b ΔS + c ΔW`` of ``θ(s*)`` (``dev = (Θ_hi − Θ_lo) / 2``, the turn model above
  over the window). The fixes' errors move the chord's direction by at most
  ``asin(k (σ₀ + σ_j) / |chord|)``: their difference has a standard deviation of at most
  ``σ₀ + σ_j`` whatever their correlation (each ``σ`` along its fix covariance's widest axis),
  and is taken within ``k = chord_sigmas`` of them; and
  the vehicle's centre moves along its heading (the models' sideslip, :func:`sideslip_cover`,
  measured at most 2.3e-13 rad: ``track_slip_rad``). So the heading at ``s*`` is the chord's
  direction within ``read = asin(k (σ₀ + σ_j) / |chord|) + (1 + a) dev + b ΔS + c ΔW + slip``,
  and the heading now is that plus ``Θ_now − Θ_ref``, its doubt ``read + a |Θ_now − Θ_ref| + b
  (S_now − S_j) + c (W_now − W_j)`` — carried on from there like any read. A fix's place in the
  sums is the tick that took it, somewhere within that tick's step: the step widens ``dev``,
  ``ΔS`` and ``ΔW``. Chords shorter than ``chord_min_m`` or over which the commands turned more
  than ``chord_max_turn_rad`` are not read; of the rest the surest is taken, and
  :func:`roverbed.onboard.onboard_avoid` takes, per rover and tick, the surest of the track's
  read, the velocity's and the carried heading (each bound sound, so their least is).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["TrackHistory", "chord_read", "read_doubt", "sideslip_cover", "track_step", "turn_doubt",
           "turn_error_cover"]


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


@dataclass(frozen=True)
class TrackHistory:
    """A rover's own recent fixes, newest first (R, N): ``t`` s, ``x``, ``y`` m, ``sigma`` m (the
    fix's standard deviation along its covariance's widest axis), and the commands' running sums
    at the tick that took it — ``turn`` rad (signed, ``Σ ΔV / L dt``), ``spread`` rad (``Σ |ΔV /
    L dt|``), ``wheels`` s (time with the wheels turning) — with ``slop`` rad / ``slop_s`` s the
    last tick's share of them (the fix was taken within it); ``now_turn``, ``now_spread``,
    ``now_wheels`` (R,) the sums now. NaN ``t``: no fix there yet. Bounded: N fixes kept
    (``AvoidanceConfig.chord_history``)."""

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    sigma: np.ndarray
    turn: np.ndarray
    spread: np.ndarray
    wheels: np.ndarray
    slop: np.ndarray
    slop_s: np.ndarray
    now_turn: np.ndarray
    now_spread: np.ndarray
    now_wheels: np.ndarray

    @staticmethod
    def new(r: int, n: int) -> "TrackHistory":
        """``r`` rovers with no fix kept, ``n`` kept at most."""
        nan, z = np.full((r, n), np.nan), np.zeros((r, n))
        return TrackHistory(t=nan, x=nan.copy(), y=nan.copy(), sigma=nan.copy(), turn=z, spread=z.copy(),
                            wheels=z.copy(), slop=z.copy(), slop_s=z.copy(), now_turn=np.zeros(r),
                            now_spread=np.zeros(r), now_wheels=np.zeros(r))

    def __len__(self) -> int:
        return self.t.shape[0]


def track_step(hist: TrackHistory, ran, step, moved, fix_t, fix_xy, fix_sigma) -> TrackHistory:
    """``hist`` after a tick: for the rovers that ``ran`` (R,), the command's turn ``step`` (R,) rad
    (``ΔV / L dt``) and wheel time ``moved`` (R,) s since their last tick added to the sums, and
    their newest fix (``fix_t`` (R,), ``fix_xy`` (R, 2), ``fix_sigma`` (R,)) put first where it is
    newer than the newest kept."""
    ran = np.asarray(ran, dtype=bool)
    step = np.where(ran, step, 0.0)
    moved = np.where(ran, moved, 0.0)
    now_turn, now_spread, now_wheels = hist.now_turn + step, hist.now_spread + np.abs(step), hist.now_wheels + moved
    fix_t = np.asarray(fix_t, dtype=float)
    new = ran & np.isfinite(fix_t) & ~(fix_t <= hist.t[:, 0]) & np.isfinite(fix_xy).all(axis=1) \
        & np.isfinite(fix_sigma)
    out = {}
    for name, value in (("t", fix_t), ("x", fix_xy[:, 0]), ("y", fix_xy[:, 1]), ("sigma", fix_sigma),
                        ("turn", now_turn), ("spread", now_spread), ("wheels", now_wheels), ("slop", np.abs(step)),
                        ("slop_s", moved)):
        a = getattr(hist, name)
        shifted = np.concatenate([np.asarray(value, dtype=float)[:, None], a[:, :-1]], axis=1)
        out[name] = np.where(new[:, None], shifted, a)
    return TrackHistory(now_turn=now_turn, now_spread=now_spread, now_wheels=now_wheels, **out)


def chord_read(cfg, hist: TrackHistory):
    """The heading read from each rover's track (module doc, *read from the track*): over every
    chord from its newest kept fix back to an older one at least ``chord_min_m`` long whose
    commands turned at most ``chord_max_turn_rad`` in all, the surest. Returns ``heading`` (R,)
    rad now, ``doubt`` (R,) rad now, and, to carry it on from, ``read`` (R,) the doubt of the
    heading at the chord's reference instant, ``net``, ``turned`` rad and ``carried`` s the commands'
    turn (signed, absolute) and wheel time since then — ``doubt = read + turn_doubt(net, turned,
    carried)``. Rovers without such a chord: doubt ``inf`` (heading NaN)."""
    a, b, c = cfg.turn_net_ratio, cfg.turn_spread_ratio, cfg.wheel_turn_rate_radps
    x0, y0, s0 = hist.x[:, :1], hist.y[:, :1], hist.sigma[:, :1]
    dx, dy = x0 - hist.x[:, 1:], y0 - hist.y[:, 1:]                   # (R, N-1): chords to each older fix
    length = np.hypot(dx, dy)
    # the commanded turn's range over the chord's window (its newest fix back to fix j), widened by
    # fix j's tick (the fix was taken within it)
    hi = np.maximum.accumulate(hist.turn, axis=1)[:, 1:]
    lo = np.minimum.accumulate(hist.turn, axis=1)[:, 1:]
    slop, slop_s = hist.slop[:, 1:], hist.slop_s[:, 1:]
    ref = 0.5 * (hi + lo)                                             # Θ at the reference instant
    dev = 0.5 * (hi - lo) + slop                                      # |Θ(s) − Θ_ref| over the window
    spread = hist.spread[:, :1] - hist.spread[:, 1:] + slop           # Σ |turn| over the window
    wheels = hist.wheels[:, :1] - hist.wheels[:, 1:] + slop_s
    with np.errstate(invalid="ignore", divide="ignore"):
        noise = np.arcsin(np.minimum(1.0, cfg.chord_sigmas * (s0 + hist.sigma[:, 1:]) / length))
        read = noise + (1.0 + a) * dev + b * spread + c * wheels + cfg.track_slip_rad
    ok = (length >= cfg.chord_min_m) & (spread <= cfg.chord_max_turn_rad) & np.isfinite(read) & (noise < 0.5 * np.pi)
    net = hist.now_turn[:, None] - ref
    turned = hist.now_spread[:, None] - hist.spread[:, 1:] + slop      # since the window's start: a bound
    carried = hist.now_wheels[:, None] - hist.wheels[:, 1:] + slop_s
    doubt = np.where(ok, read + turn_doubt(cfg, net, turned, carried), np.inf)
    r = doubt.shape[0]
    if doubt.shape[1] == 0:
        nan = np.full(r, np.nan)
        return nan, np.full(r, np.inf), nan, nan, nan, nan
    j = np.argmin(doubt, axis=1)
    rows = np.arange(r)
    pick = lambda v: v[rows, j]                                        # noqa: E731
    best = pick(doubt)
    found = np.isfinite(best)
    heading = np.arctan2(pick(dy), pick(dx)) + pick(net)
    heading = np.where(found, (heading + np.pi) % (2 * np.pi) - np.pi, np.nan)
    return (heading, best, np.where(found, pick(read), np.nan), np.where(found, pick(net), np.nan),
            np.where(found, pick(turned), np.nan), np.where(found, pick(carried), np.nan))


def sideslip_cover(models=None, runs: int = 200, seed: int = 0, dt: float = 0.05, disturbance: bool = True) -> dict:
    """The largest angle, per model of :mod:`roverbed.vehicles`, between the way a rover's centre
    moves over a step and its heading at the step's middle (its sideslip), over ``runs`` runs of
    every command :func:`turn_error_cover` takes, held for ``dt`` and for 1 s: what the chord of a
    track may lie off the heading beyond its curvature (module doc)."""
    from ..vehicles.skid_steer import HEADING, MODELS, P3AT, SkidSteer, X, Y

    wheel = P3AT.max_wheel_speed_mps
    vv, dd = np.meshgrid(np.linspace(0.05, wheel, 14), np.linspace(-2 * wheel, 2 * wheel, 61))
    vv, dd = vv.ravel(), dd.ravel()
    ok = np.abs(dd) <= 2.0 * (wheel - vv) + 1e-12
    vv, dd = vv[ok], dd[ok]
    rng = np.random.default_rng(seed)
    out = {}
    for model in (MODELS if models is None else models):
        veh = SkidSteer(model=model, disturbance=disturbance)
        s0 = veh.initial_state(rng.uniform(-1.0, 1.0, (runs, 3)) * [5.0, 5.0, np.pi], rng if disturbance else None)
        s = np.repeat(s0, vv.size, axis=0)
        cmd = np.tile(np.stack([vv, dd], axis=1), (runs, 1))
        worst = 0.0
        for h in (dt, 1.0):
            after = veh.move(s, cmd, h)
            turn = (after[:, HEADING] - s[:, HEADING] + np.pi) % (2 * np.pi) - np.pi
            way = np.arctan2(after[:, Y] - s[:, Y], after[:, X] - s[:, X])
            moved = np.hypot(after[:, Y] - s[:, Y], after[:, X] - s[:, X]) > 1e-6
            off = np.abs((way - (s[:, HEADING] + 0.5 * turn) + np.pi) % (2 * np.pi) - np.pi)
            worst = max(worst, float(off[moved].max(initial=0.0)))
        out[model] = worst
    return out
