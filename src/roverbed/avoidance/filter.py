"""A decentralised safety filter: each rover's own small barrier-function QP between its
controller's command and its wheels.

Why a per-rover barrier QP rather than ORCA: the skid-steer rover is a unicycle, and the
barrier QP on a point ahead of it (the Robotarium's approach: the point ``p = c + l·(cos θ, sin θ)``
moves as a single integrator ``ṗ = u`` with ``V = u·e_θ``, ``ω = u·e_⊥ / l``) takes the wheel
limits as linear constraints of the same small QP, and changes the command only where a barrier
binds (a controller's command that keeps clear passes unchanged). ORCA would need its velocity
turned into wheel speeds afterwards, the limits then cut it after the fact. Each rover solves its
own QP with its ``k`` nearest neighbours only, each taking half of the responsibility (the
reciprocal share), so its cost depends on its neighbours, not on the fleet's size.

For rover ``i`` and a neighbour ``j`` (its broadcast centre ``c_j``, velocity ``v_j``, age ``a_j``):

    h_ij = |p_i − c_j|² − D_ij²,   D_ij = r_i + r_j + margin + l + v_max · a_j

(``|c_i − c_j| ≥ |p_i − c_j| − l``, so ``h ≥ 0`` keeps the footprints ``margin`` apart; a stale
neighbour's radius grows by the distance it may have travelled since its state, ``v_max · age``;
inside a barrier the rover is asked to back away at no more than half its wheel speed,
``b ≥ −|p_i − c_j| v_wheel``),
and the barrier condition ``ḣ ≥ −γ h`` becomes, with the share ``s`` (½ for a neighbour that
moves, which is assumed to do its half; 1 for one that stands, which does not avoid),

    a_j · u_i ≤ b_j,   a_j = −2 (p_i − c_j),   b_j = s γ h_ij

The wheel limits ``|V ± ΔV/2| ≤ v_wheel`` with ``ΔV = L ω`` are four more lines,
``|u·e_θ ± (L / 2l) u·e_⊥| ≤ v_wheel``, and a fifth keeps ``V ≥ 0``: a rover whose heading is the
direction of its estimated velocity cannot drive backwards without its heading flipping (the
least-violating point, below, has its ``V`` clamped to 0 for the same reason). The QP
``min |u − u_d|²`` over at most ``k + 5`` half-planes
in the plane is solved exactly, batched over rovers: the optimum is the desired ``u_d``, or its
projection on one line, or the meeting point of two lines — every candidate is formed at once and
the nearest feasible one kept (no general solver, no iteration; a compiled kernel, one rover at a
time).

Compiled: :func:`safety_filter` and :func:`escape_update` run as numba kernels looping over the
rovers (:mod:`._kernel`: each rover's rows, its station, its solves, its blocked re-solve; the
neighbours found by comparing every rover with every neighbour, or a k-d tree past
:data:`BRUTE_FORCE_MAX`); :func:`_safety_filter_reference` and :func:`_escape_update_reference`
are the same in numpy, every rover at once, which the rest of this doc reads as — the readable
reference that tests hold the compiled ones to, result for result.

When no point satisfies every constraint (the rover already too close, or boxed in), the
candidate of least worst violation — which still steers the rover out — is moved to the nearest
point that meets the **centre's barriers** and the wheels:

    h_c = |c_i − c_j|² − D_c²,   D_c = r_i + r_j + margin + v_max · a_j,   ḣ_c = 2 (Δc·e) V
    −2 (Δc·e_w) (e·u) ≤ s γ_c max(h_c, 0),   γ_c = centre_gain_ratio · γ

which ``u = 0`` always meets: inside a reach the rover comes no closer to anyone (before, the
least-violating point was taken as it was, and rovers boxed in a crowd grazed each other).
Those rows bound ``V`` alone, so a boxed rover whose desired velocity lies more than ``spin_rad``
off its heading keeps that point's ``V`` and **turns on the spot toward its desired velocity**
(:func:`_spin`): a rover facing into a pocket — its point ahead inside a wall's barrier and a
neighbour's, or a wall's and a blind disc's — found no turn in the least-violating point (either
turn moves the point ahead deeper into one of the two, and backing out is ``V < 0``) and stood
there for good: in the hundred-rover permutation, 25 of the 65 rovers not there that ended at a
wall or a disc, replayed (seeds 1–10, 600 s; 138 never reached their goals, 115 with the kept
first solve below, 64 with the turn alone, 56 with both).
``e_w`` is the worst heading within ``±δ`` of the estimate (the angle between the heading and the
direction away from the neighbour grown by ``δ``, at most π): the lookahead point's barrier is
only as good as the heading, and a rover's heading is read from its estimated velocity — noisy
at a crawl — or, while it is slow (or surer so), carried on by its commands, off by a fraction
of the turn that the vehicle's width and speed scatter set. :func:`roverbed.onboard.onboard_avoid`
passes, with ``heading_doubt = "derived"`` (the default), the doubt of :mod:`roverbed.avoidance.doubt`:
``k σ⊥ / |v| + τ ω`` when read from the velocity (the estimator's own variance across it and its
lag in a turn), and that plus ``a |Σ turn| + b Σ |turn| + c t`` carried (measured from the vehicle
models); and, read from the rover's own track (``chord_read``), the chord of its newest fixes turned
on by the commands since, its doubt the fixes' noise over the chord plus the commands' turn within
and since (:func:`~roverbed.avoidance.doubt.chord_read`) — the surest of the three is taken; with
``"assumed"``, ``δ = heading_error_rad + turn_error_ratio · (turn since the heading was last
read)`` as before, which the true error exceeded in 5.2 % of the hundred-rover
permutation's samples on the way (the derived doubt: README). A rover with ``δ >`` ``unsure_above_rad`` (``2
heading_error_rad``; 0, every rover, with the track's read) keeps the centre's barriers in its first solve as well (measured: heading
errors of π in rovers turning in the hundred-rover crowd, which drove into each other believing
they faced away); with the derived doubt that is most rovers on their way (96 % of the
hundred-rover permutation's samples on the way; the doubt's median of headings read at 0.2–0.3
m/s 0.36 rad, at 0.08–0.12 m/s 0.91: README) when the heading is read from the velocity alone.
Read from the track too, the doubt is mostly small (its median 0.10–0.14 rad at every speed:
README), and with the point ahead's barrier alone the twenty-rover swap came 9 mm inside the
margin (0.802 m, seed 5, its headings right within their doubts), so every rover keeps the
centre's barriers then (before the walls, adding them for all slowed the swap into a jam — 8 of
20 never arrived, seed 1; with the track's read all 200 of ten seeds reach their goals). Kept by
every rover, the centre's barriers take twice the point ahead's ``γ`` (``centre_gain_ratio``):
they are the guarantee near contact, and the point ahead's steers from afar. With the same ``γ``
they bound a rover's speed toward any neighbour within range whatever its turn (the centre
closes at ``V cos α``, the point ahead of a rover turning away slower): rovers side by side 1 m
apart, states 0.15 s old, crawled (``2 d V sin δ ≤ s γ h_c``: 0.1 m/s at δ = 0.2), and a rover
turning away from one 2.3 m off was held to 0.24 m/s. Any ``γ_c`` with ``γ_c dt ≤ 1`` keeps
``h_c ≥ 0`` (below); measured, seeds 1–10: the hundred-rover permutation 21 of 1000 rover runs
never reached at 2, 45 at 1, 24 at 4 (0.841, 0.841, 0.832 m at the closest).

Discrete time: the filter runs at each control tick and the command is held until the next. Both
barriers are convex in the rover's position, so for a held straight step ``h⁺ = h + ∇h·Δ + |Δ|² ≥
h + ḣ dt ≥ (1 − γ dt) h`` — the continuous condition already keeps ``h ≥ 0`` at the samples when
``γ dt ≤ 1`` (20 Hz and γ = 0.5: 0.025; the centre's 2γ: 0.05), so no ``v·dt`` is added (the arc
of a turning step departs from the chord by ``O(ω dt)`` of it: at most 2 mm here). What a neighbour does over the step is
its own filter's half; where it was is covered by the ``v_max · age`` growth (ages of 0.05–0.3 s,
states two ticks late, 10 % of the updates lost: tested, and measured in ``bench_avoidance``).

Deadlock: two rovers meeting head on would both slow to a stop on the line between them. A rover
whose filtered speed falls below ``blocked_ratio`` of its desired speed while it is driving solves
again with its desired velocity turned ``bias_rad`` to its right; every rover turning right, a
symmetric standoff unwinds as a pass (left side to left side) — unless the turned solve would
leave it less than ``1 / turn_keep_ratio`` of the speed its first solve gives it: it then keeps
the first. A rover along a wall, the wall on its right and a rover ahead, was turned on the spot
toward its goal by its first solve and held almost still by the turn toward the wall (the knots
of rovers loosened too: 51 of the 138 never reached in the hundred-rover permutation's ten seeds
stood in knots, 29 of the 115 with the first kept). At 2 instead of 3, 90 never reached, but
five rovers swapping through one point (their standoff exactly symmetric) lock: each keeps a
first solve more than twice as fast as the turn. (Turning instead along the tangent round the
neighbour met, keeping it on the left, measured worse: 14 of the 20-rover swap stuck, seed 1,
against none.) A rover that has **arrived** (not ``driving``) and is given its goal keeps
station — back toward the goal at up to ``yield_mps`` once more than ``home_m`` from it — and
makes way: for every neighbour still on its way (its broadcast ``done`` flag, else its speed) within
``yield_m`` of their barrier, a push straight away from it of up to ``yield_mps``, growing as it
comes; the filter keeps that motion safe like any other. While it makes way it does not pull
home: it gives the whole ``yield_m`` and returns once no neighbour on its way is that near
(summed, the pull held a parked rover where the two balanced, about 0.12 m off its goal for a
neighbour standing 0.09 m outside their barrier, and in the hundred-rover permutation rovers
stood locked between parked ones: 105 rover runs of 300 not arrived over seeds 1–3, 50 with the
pull waiting; tested against the closed form of the push). Of the pull only its component across
the push is added while it makes way: the rover slides round toward its goal, giving back none of
the room (rovers pushed far off had stayed there, still making way at the run's end: seeds 1–3,
155 rovers ending more than 0.3 m off their goals, 118 with the slide; 50 not arrived, 37).
A parked rover is then no wall: before,
a rover whose way ran between two parked ones 1.7 m apart could not pass (the lookahead point's
bound needs 2·√((2r + margin + l)² − l²) = 1.81 m).

Static barriers (``area``, ``keep_out``): the room's walls, four half-planes the footprint keeps
``margin_m`` inside, and discs the rover's centre keeps ``margin_m`` out of — below each
transmitter, where a receiver is steeper above its spin plane than the fans reach and gets no fix
(:func:`roverbed.sim.scenario.static_obstacles`). They are rows of the same QP as the neighbours'
(the centre's, robust to the heading's error, and the point ahead's), standing (the whole share),
and left out beyond ``range_m``. Before them a rover pushed by the crowd behind the transmitters
lost its fixes for good, drove on its dead-reckoned estimate and collided.

Deadlock breaker (:func:`escape_update`, per rover, on its own estimate): a rover on its way that
has not come ``progress_m`` nearer its goal for ``stuck_s`` s takes a sub-goal ``detour_m`` square
to the right of its way for ``detour_s`` s, then returns to its plan. Measured on the hundred-rover
permutation (rover runs not arrived over seeds 1–3, 300 in all): 139 without it, 105 with it (94
in a build whose timer differed by one 0.05 s step: a count moves by about ten with such a
change, so the variants below are within that spread but the first and the last). With
``stuck_s`` 15 s: the right 98; a sub-goal away from its neighbours' centroid instead 115; the
right flipped to the left where it lies beyond a wall 98; rovers also allowed to back out at up to
0.03 m/s (below the speed at which the heading is read) 129; a random direction 38 against the
right's 27 (seed 1 only). With 10 s: the walls' barrier on the centre alone (free to turn at a
wall) 102; parked rovers making way from 1 m instead of 0.5 m 92; the blocked rover's turn 1.5
rad instead of 1 112; detours of 3 m for 15 s 109; a blocked rover re-solving with the centre's
barriers alone (free to turn on the spot) 182. The plain right, 2 m for 10 s, is kept. (All
these with a parked rover's pull home summed with its push; with the pull waiting while it makes
way, 50. Tried then, none kept: the sub-goal kept 1.5 m inside the walls instead of 0.6 m 43; the
pull waiting only within 0.5 m of the goal 92, within 1.5 m 53; a parked rover more than 1 m off
its goal taken to be on its way again (its arrival not broadcast, the breaker running) 46. With
the slide round (37; 118 ending more than 0.3 m off their goals): a parked rover making way
across a moving neighbour's velocity instead of straight away from it 46 (167 off); one more than
1 m off its goal on its way again, steered home as to a detour's sub-goal, 93 (156 off). And
before it, with the pull summed: the same sub-goal 95, a rover held still turning on the spot
toward its aim 102, a blocked rover making way for any neighbour on its way with a higher id as a
parked rover does 118, that and the turn 113.)

Pure numerics, no I/O, leading axis = rover; the same function serves the simulator's batch and a
rover program's batch of one.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from ._kernel import escape_kernel, filter_geometry_kernel, filter_kernel, qp2_kernel

__all__ = ["AvoidanceConfig", "EscapeState", "FilterResult", "Neighbours", "escape_update", "safety_filter",
           "select_neighbours"]


@dataclass(frozen=True)
class AvoidanceConfig:
    """The filter's settings.

    margin_m : the clearance kept between footprints, m (default 0.1).
    neighbours : how many nearest neighbours each rover's QP takes (default 6).
    lookahead_m : ``l``, the controlled point's distance ahead of the centre, m (default 0.1).
    gain_per_s : ``γ``, how fast a barrier may be approached, 1/s (default 0.5).
    centre_gain_ratio : the centre's barriers' ``γ`` against a neighbour, as a multiple of
        ``gain_per_s`` (default 2: the centre's barrier is the guarantee near contact, the point
        ahead's steers from afar; at 1 — every rover keeping the centre's barriers — rovers slowed
        far from one another: side by side 1 m apart, live, they crawled, and the hundred-rover
        permutation left 45 of 1000 rover runs short of their goals, 21 at 2, 24 at 4; README).
    range_m : neighbours farther than this (centre to centre, before inflation) are ignored, m
        (default 3).
    blocked_ratio : below this fraction of its desired speed a driving rover is blocked, and
        turns right (default 0.3).
    bias_rad : how far right a blocked rover turns its desired velocity, rad (default 1.0).
    turn_keep_ratio : a blocked rover keeps its first solve instead of the turned one where the
        first moves it more than this many times as fast (default 3: the turn would cut its speed
        to less than a third — its right a wall, or a neighbour, while the first solve turns it out).
    spin_rad : a rover with no command that meets every barrier (boxed), whose desired velocity
        lies more than this off its heading, turns on the spot toward it (default 0.1 rad).
    moving_mps : a neighbour slower than this stands: it gets no share of the avoidance (default
        0.02 m/s).
    home_m : an arrived rover (given its goal) farther than this from it drives back, m (default 0.1,
        the guidance's acceptance radius in the shipped scenarios).
    yield_m : an arrived rover makes way for a neighbour on its way that comes within this of their
        barrier, m (default 0.5; 0: it never does); it returns to its goal once none is.
    yield_mps : the fastest an arrived rover drives to make way or to return, m/s (default 0.2).
    heading_error_rad : how far a heading read from the estimated velocity may be off, rad (default
        0.2; assumed — an estimated velocity's direction just above the 0.05 m/s at which it is
        read); used by :func:`roverbed.onboard.onboard_avoid` — with the derived doubt, for the
        start pose's heading and for headings from a thesis-mode estimator (it has no covariance).
    turn_error_ratio : the fraction of a turn made while too slow for the heading to be read that
        the heading carried on by the commands may be off, with the assumed doubt (default 0.5;
        assumed: the slip model's effective width ranges over about ±50 % of the design width the
        carry uses).
    heading_doubt : how :func:`roverbed.onboard.onboard_avoid` tells the filter how far the heading
        may be off (:mod:`roverbed.avoidance.doubt`): "derived" (default), from the estimator's
        covariance and the vehicle models, ``read_sigmas`` … ``wheel_turn_rate_radps``, and from the
        rover's own track (``chord_read``) — it bounds the true error and, with the track's read,
        leaves fewer rovers stuck than the assumed one, every rover then keeping the centre's
        barriers (README); "assumed", ``heading_error_rad + turn_error_ratio · Σ|turn|`` as before,
        which the true error exceeded in 5.2 % of the hundred-rover permutation's samples on the
        way (both at most π).
    carry_when_surer : with the derived doubt, a rover whose heading carried on by its commands is
        surer than the one its velocity gives (the carried doubt smaller) keeps the carried one
        (default True; False: read whenever fast enough, as before).
    read_sigmas : ``k``, the velocity's standard deviations across its direction a heading read
        from it may be off (default 1: measured, the time-stamped filter's covariance overstates
        the velocity's error — module doc of :mod:`~roverbed.avoidance.doubt`, README).
    chord_read : with the derived doubt, a rover also reads its heading from its own track — the
        chord from its newest fix back to an older one, turned on by the commands since
        (:func:`~roverbed.avoidance.doubt.chord_read`) — where that doubt is the smallest (default
        True; False: the velocity and the carried heading only, as before).
    chord_history : how many of its newest fixes a rover keeps for that (default 40: 2 s at 20 Hz).
    chord_min_m : the shortest chord read, m (default 0.05).
    chord_sigmas : the fixes' standard deviations (each along its covariance's widest axis) a
        chord's ends may be off (default 3.29: the normal's two-sided 99.9 %).
    chord_max_turn_rad : the most the commands may have turned (in absolute value) over a chord
        read (default 0.2 rad: near straight).
    track_slip_rad : how far a rover's track may run off its heading beyond the turn (its
        sideslip), rad (default 1e-6: :func:`~roverbed.avoidance.doubt.sideslip_cover` measures at most
        2.3e-13 rad in every vehicle model, the rounding of their arcs — their centres move along
        their headings).
    unsure_rad : a rover whose doubt exceeds this keeps the centre's barriers in its first solve
        too (default None: 0 with the track's read — every rover, its doubt then mostly small, keeps
        them; measured: with 0.4 the twenty-rover swap came to 0.802 m, inside the margin, its
        headings within their doubts — otherwise ``2 heading_error_rad``, 0.4 rad).
    turn_net_ratio, turn_spread_ratio, wheel_turn_rate_radps : ``a``, ``b``, ``c`` of the carried
        heading's doubt ``a |Σ turn| + b Σ |turn| + c t`` (defaults 0.22, 0.26, 0.015 rad/s: the
        99.9th percentiles of :func:`~roverbed.avoidance.doubt.turn_error_cover`, 0.212, 0.256,
        0.0141, rounded up).
    area : ``(x_min, x_max, y_min, y_max)`` m, the rectangle the rovers' footprints keep within,
        ``margin_m`` inside its edges (the room's walls; None: no walls). Four static barriers of
        every rover's QP, counted only within ``range_m`` of the rover.
    keep_out : discs ``(x, y, radius)`` m the rovers' *centres* keep ``margin_m`` out of (where a
        rover's receiver would get no fix: below a transmitter); static barriers as the walls.
    stuck_s : a rover on its way that has not come ``progress_m`` nearer its goal for this long
        takes a detour (:func:`escape_update`; default 10 s; 0: never).
    progress_m : what counts as coming nearer, m (default 0.25).
    detour_m : how far to the right of its way the detour's sub-goal lies, m (default 2).
    detour_s : how long a detour lasts at most, s (default 10).
    """

    margin_m: float = 0.1
    neighbours: int = 6
    lookahead_m: float = 0.1
    gain_per_s: float = 0.5
    centre_gain_ratio: float = 2.0
    range_m: float = 3.0
    blocked_ratio: float = 0.3
    bias_rad: float = 1.0
    turn_keep_ratio: float = 3.0
    spin_rad: float = 0.1
    moving_mps: float = 0.02
    home_m: float = 0.1
    yield_m: float = 0.5
    yield_mps: float = 0.2
    heading_error_rad: float = 0.2
    turn_error_ratio: float = 0.5
    heading_doubt: str = "derived"
    carry_when_surer: bool = True
    read_sigmas: float = 1.0
    turn_net_ratio: float = 0.22
    turn_spread_ratio: float = 0.26
    wheel_turn_rate_radps: float = 0.015
    unsure_rad: float | None = None
    chord_read: bool = True
    chord_history: int = 40
    chord_min_m: float = 0.05
    chord_sigmas: float = 3.29
    chord_max_turn_rad: float = 0.2
    track_slip_rad: float = 1e-6
    area: tuple[float, float, float, float] | None = None
    keep_out: tuple[tuple[float, float, float], ...] = ()
    stuck_s: float = 10.0
    progress_m: float = 0.25
    detour_m: float = 2.0
    detour_s: float = 10.0

    def __post_init__(self):
        for name in ("margin_m", "range_m", "blocked_ratio", "bias_rad", "turn_keep_ratio", "spin_rad", "moving_mps",
                     "home_m", "yield_m", "yield_mps", "heading_error_rad", "turn_error_ratio", "read_sigmas",
                     "turn_net_ratio", "turn_spread_ratio", "wheel_turn_rate_radps", "stuck_s", "progress_m",
                     "detour_m", "detour_s", "chord_min_m", "chord_sigmas", "chord_max_turn_rad",
                     "track_slip_rad"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"`{name}` must be a finite non-negative number, got {v!r}")
        for name in ("lookahead_m", "gain_per_s", "centre_gain_ratio"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"`{name}` must be a positive number, got {v!r}")
        if self.unsure_rad is not None and not (np.isfinite(self.unsure_rad) and self.unsure_rad >= 0):
            raise ValueError(f"`unsure_rad` must be None or a finite non-negative number, got {self.unsure_rad!r}")
        if self.heading_doubt not in ("derived", "assumed"):
            raise ValueError(f"`heading_doubt` must be 'derived' or 'assumed', got {self.heading_doubt!r}")
        if self.area is not None:
            a = tuple(float(v) for v in self.area)
            if len(a) != 4 or not all(np.isfinite(a)) or not (a[0] < a[1] and a[2] < a[3]):
                raise ValueError(f"`area` must be (x_min, x_max, y_min, y_max) with min < max, got {self.area!r}")
            object.__setattr__(self, "area", a)
        discs = tuple(tuple(float(v) for v in d) for d in self.keep_out)
        if not all(len(d) == 3 and all(np.isfinite(d)) and d[2] >= 0 for d in discs):
            raise ValueError(f"`keep_out` must be discs (x, y, radius ≥ 0), got {self.keep_out!r}")
        object.__setattr__(self, "keep_out", discs)
        if isinstance(self.chord_history, bool) or not isinstance(self.chord_history, int) \
                or not 2 <= self.chord_history <= 1000:
            raise ValueError(f"`chord_history` must be an integer within [2, 1000], got {self.chord_history!r}")
        if isinstance(self.neighbours, bool) or not isinstance(self.neighbours, int) or not 1 <= self.neighbours <= 64:
            raise ValueError(f"`neighbours` must be an integer within [1, 64], got {self.neighbours!r}")

    @property
    def unsure_above_rad(self) -> float:
        """The doubt above which a rover keeps the centre's barriers in its first solve: ``unsure_rad``,
        or by default 0 with the track's read (``heading_doubt`` "derived" and ``chord_read``: every
        rover keeps them), ``2 heading_error_rad`` otherwise."""
        if self.unsure_rad is not None:
            return float(self.unsure_rad)
        return 0.0 if self.heading_doubt == "derived" and self.chord_read else 2.0 * self.heading_error_rad


@dataclass(frozen=True)
class Neighbours:
    """What a rover hears of the others, as broadcast: ``id`` (N,), ``position`` (N, 2) m,
    ``velocity`` (N, 2) m/s, ``age`` (N,) s since each state was taken, ``radius`` (N,) m their
    footprints; ``done`` (N,) bool, optional, which have arrived (None: unknown — a neighbour that
    moves is taken to be on its way)."""

    id: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    age: np.ndarray
    radius: np.ndarray
    done: np.ndarray | None = None


@dataclass(frozen=True)
class FilterResult:
    """``command`` (R, 2) the filtered ``(V, ΔV)``; ``active`` (R,) a barrier or the limits changed
    the command; ``blocked`` (R,) the rover turned right out of a standoff; ``infeasible`` (R,) no
    command met every barrier (the least-violating one was taken)."""

    command: np.ndarray
    active: np.ndarray
    blocked: np.ndarray
    infeasible: np.ndarray


@dataclass(frozen=True)
class EscapeState:
    """Each rover's deadlock breaker (:func:`escape_update`), (R,) unless said: ``best`` m the
    nearest it has come to its goal since it last progressed, ``stuck`` s since then, ``detour``
    (R, 2) m its sub-goal (NaN: none), ``left`` s of the detour left, ``count`` detours taken,
    ``goal`` (R, 2) m the goal they count toward (a new one starts them afresh)."""

    best: np.ndarray
    stuck: np.ndarray
    detour: np.ndarray
    left: np.ndarray
    count: np.ndarray
    goal: np.ndarray

    @staticmethod
    def new(r: int) -> "EscapeState":
        return EscapeState(np.full(r, np.inf), np.zeros(r), np.full((r, 2), np.nan), np.zeros(r),
                           np.zeros(r, dtype=np.int64), np.full((r, 2), np.nan))


def escape_update(cfg: AvoidanceConfig, st: EscapeState, position, goal, driving, dt) -> EscapeState:
    """One step of the deadlock breaker, from the rover's own estimate only (no neighbour's state,
    no central part): a driving rover that has not come ``progress_m`` nearer its goal for
    ``stuck_s`` s takes a sub-goal ``detour_m`` square to the right of its way for ``detour_s`` s
    (or until within ``progress_m`` of it), then returns to its plan, its progress counted afresh
    (as it is when its goal changes: the next waypoint, a new plan).
    The sub-goal is kept half a metre and ``margin_m`` inside the walls (``area``). ``dt`` (R,) s
    since each rover's last step (NaN: its first). Every rover turning right, a knot of rovers
    each holding the others unwinds the way the right-hand rule unwinds a pair.

    Compiled (:func:`._kernel.escape_kernel`); :func:`_escape_update_reference` is the same in
    numpy (tests hold the two to agree)."""
    position = _c(position)
    goal = np.array(goal, dtype=float, order="C")                # (a copy: kept as the state's goal)
    r = position.shape[0]
    if cfg.stuck_s <= 0:
        return st
    dt = _per_rover(dt, r, float)
    driving = _per_rover(driving, r, bool)
    _, area, _, params = _compiled_config(cfg)
    best, stuck, detour, left, count = escape_kernel(
        _c(st.best), _c(st.stuck), _c(st.detour), _c(st.left), _c(st.count, np.int64), _c(st.goal), position, goal,
        driving, dt, params, cfg.area is not None, area)
    return EscapeState(best, stuck, detour, left, count.astype(np.asarray(st.count).dtype, copy=False), goal)


def _escape_update_reference(cfg: AvoidanceConfig, st: EscapeState, position, goal, driving,
                             dt) -> EscapeState:
    """:func:`escape_update` in numpy, all rovers at once: the readable reference of the compiled
    one (tests hold the two to agree)."""
    position = np.asarray(position, dtype=float)
    goal = np.asarray(goal, dtype=float)
    r = position.shape[0]
    if cfg.stuck_s <= 0:
        return st
    dt = np.nan_to_num(np.broadcast_to(np.asarray(dt, dtype=float), (r,)), nan=0.0)
    driving = np.broadcast_to(np.asarray(driving, dtype=bool), (r,))
    d = np.hypot(*(goal - position).T)
    best, stuck, detour, left, count = st.best.copy(), st.stuck.copy(), st.detour.copy(), st.left.copy(), \
        st.count.copy()
    on = np.isfinite(detour[:, 0])
    left = np.where(on, left - dt, left)
    reached = on & (np.hypot(*(detour - position).T) < cfg.progress_m)
    new_goal = ~(goal == st.goal).all(axis=1)         # the next waypoint, or a new plan: afresh
    best = np.where(new_goal, np.inf, best)
    end = on & ((left <= 0) | reached | ~driving | new_goal)
    detour[end] = np.nan
    best = np.where(end, d, best)
    on = on & ~end
    better = d < best - cfg.progress_m
    best = np.where(better | ~driving, d, best)
    stuck = np.where(better | ~driving | on | end, 0.0, stuck + dt)
    take = driving & ~on & (stuck > cfg.stuck_s)
    if take.any():
        idx = np.flatnonzero(take)
        way = goal[idx] - position[idx]
        way = way / np.maximum(np.hypot(*way.T), 1e-12)[:, None]
        sub = position[idx] + cfg.detour_m * np.stack([way[:, 1], -way[:, 0]], axis=1)
        if cfg.area is not None:
            x0, x1, y0, y1 = cfg.area
            pad = 0.5 + cfg.margin_m
            sub = np.stack([np.clip(sub[:, 0], x0 + pad, x1 - pad), np.clip(sub[:, 1], y0 + pad, y1 - pad)], axis=1)
        detour[idx] = sub
        left[idx] = cfg.detour_s
        count[idx] += 1
        stuck[idx] = 0.0
    return EscapeState(best, stuck, detour, left, count, goal.copy())


def select_neighbours(own_id, own_position, nb: Neighbours, k: int, range_m: float) -> np.ndarray:
    """(R, k) rows of ``nb`` that are each rover's ``k`` nearest others within ``range_m`` (−1 where
    fewer), found with a k-d tree over the neighbours (cost ~ R·log N)."""
    own_id = np.asarray(own_id)
    r = own_id.shape[0]
    out = np.full((r, k), -1, dtype=np.int64)
    ok = np.flatnonzero(np.isfinite(nb.position).all(axis=1))
    if ok.size == 0:
        return out
    from scipy.spatial import cKDTree   # here: scipy.spatial's import is a third of a second

    kk = min(k + 1, ok.size)
    d, idx = cKDTree(nb.position[ok]).query(own_position, k=kk, distance_upper_bound=range_m)
    d, idx = d.reshape(r, kk), idx.reshape(r, kk)
    valid = np.isfinite(d)
    rows = np.where(valid, ok[np.minimum(idx, ok.size - 1)], -1)
    rows = np.where((rows >= 0) & (nb.id[np.maximum(rows, 0)] == own_id[:, None]), -1, rows)   # not itself
    # keep the first k that are left, in order of distance
    order = np.argsort(rows < 0, axis=1, kind="stable")
    rows = np.take_along_axis(rows, order, axis=1)[:, :k]
    out[:, :rows.shape[1]] = rows
    return out


def _solve(a: np.ndarray, b: np.ndarray, ud: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``min |u − ud|²`` s.t. ``a u ≤ b`` per row: a (R, M, 2), b (R, M), ud (R, 2) → (u (R, 2),
    feasible (R,)); the compiled kernel (:func:`._kernel.qp2_kernel`)."""
    return qp2_kernel(np.ascontiguousarray(a, dtype=float), np.ascontiguousarray(b, dtype=float),
                      np.ascontiguousarray(ud, dtype=float))


def _solve_numpy(a: np.ndarray, b: np.ndarray, ud: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_solve` in numpy, every candidate of every rover at once (the kernel's second
    implementation). Unused constraints have ``a = 0, b ≥ 0``."""
    r, m, _ = a.shape
    na2 = (a * a).sum(axis=2)                                         # (R, M)
    used = na2 > 1e-18
    # candidates: ud, its projection on each line, each two lines' meeting point
    viol = (a * ud[:, None, :]).sum(axis=2) - b
    proj = ud[:, None, :] - np.where(used, viol / np.where(used, na2, 1.0), 0.0)[..., None] * a
    im, jm = np.triu_indices(m, 1)
    a1, a2, b1, b2 = a[:, im], a[:, jm], b[:, im], b[:, jm]
    det = a1[..., 0] * a2[..., 1] - a1[..., 1] * a2[..., 0]
    good = np.abs(det) > 1e-12
    sdet = np.where(good, det, 1.0)
    vx = (b1 * a2[..., 1] - b2 * a1[..., 1]) / sdet
    vy = (a1[..., 0] * b2 - a2[..., 0] * b1) / sdet
    vert = np.stack([vx, vy], axis=-1)
    cand = np.concatenate([ud[:, None, :], proj, vert], axis=1)       # (R, C, 2)
    valid = np.concatenate([np.ones((r, 1), bool), used, good], axis=1)
    slack = np.einsum("rcx,rmx->rcm", cand, a) - b[:, None, :]         # (R, C, M)
    norm = np.sqrt(np.where(used, na2, 1.0))[:, None, :]
    worst = np.max(np.where(used[:, None, :], slack / norm, -np.inf), axis=2, initial=-np.inf)
    tol = 1e-9
    feas = valid & (worst <= tol)
    cost = ((cand - ud[:, None, :]) ** 2).sum(axis=2)
    any_feas = feas.any(axis=1)
    pick = np.where(any_feas, np.argmin(np.where(feas, cost, np.inf), axis=1),
                    np.argmin(np.where(valid, worst, np.inf), axis=1))
    return cand[np.arange(r), pick], any_feas


def _heard(nb: Neighbours) -> Neighbours:
    """``nb``, or, when it holds no one, one neighbour never heard (NaN): the filter's tables index
    a first row (the walls and discs still act)."""
    if np.asarray(nb.position).reshape(-1, 2).shape[0]:
        return nb
    nan2 = np.full((1, 2), np.nan)
    return Neighbours(np.array([-1], dtype=np.int64), nan2, nan2, np.full(1, np.inf), np.zeros(1),
                      None if nb.done is None else np.zeros(1, dtype=bool))


def safety_filter(cfg: AvoidanceConfig, own_id, position, heading, command, *, width_m, max_wheel_mps: float,
                  radius, max_speed_mps: float, neighbours: Neighbours, driving=None,
                  goal=None, heading_error_rad=0.0, detour=None) -> FilterResult:
    """Filter each rover's desired wheel command (module doc).

    own_id (R,); position (R, 2) m and heading (R,) rad, the rover's own estimate; command (R, 2)
    the controller's ``(V, ΔV)`` m/s; width_m (R,) or a float, the width that turns ``ΔV`` into a
    turn rate (``ω = ΔV / L``); max_wheel_mps the wheels' limit; radius (R,) the rovers'
    footprints; max_speed_mps the fastest any neighbour moves (a stale neighbour's radius grows by
    it times its age); neighbours, the others as broadcast (a rover's own entry is skipped by id);
    driving (R,) bool, the rovers on their way (default: those commanded to move); goal (R, 2) m,
    optional, each rover's final waypoint: a rover not driving keeps station there and makes way
    (module doc); heading_error_rad (R,) or a float, how far each rover's heading may be off: the
    centre's barrier holds for every heading within it; detour (R, 2) m, optional: a driving
    rover's sub-goal (NaN: none; :func:`escape_update`), toward which it is steered instead of its
    controller's command (at that command's speed, at least ``yield_mps``).

    Compiled: each rover's neighbours found by comparing it with every one heard (with a k-d tree
    past :data:`BRUTE_FORCE_MAX` of them, and where ties leave the tree's order to it), then each
    rover's rows, its station and its solves in one kernel (:func:`._kernel.filter_kernel`), the
    arc cosines of the worst headings numpy's own between the two kernels;
    :func:`_safety_filter_reference` is the same in numpy (tests hold the two to return the same).
    """
    neighbours = _heard(neighbours)
    position = _c(position)
    r = position.shape[0]
    nb_pos = _c(neighbours.position)
    try:
        own, ids = _id_codes(own_id, neighbours.id)
    except TypeError:                                           # ids of no one kind: numpy compares them
        own = None
    if nb_pos.shape[0] == 0 or own is None:                     # (no one heard: the reference fails)
        return _safety_filter_reference(cfg, own_id, position, heading, command, width_m=width_m,
                                        max_wheel_mps=max_wheel_mps, radius=radius, max_speed_mps=max_speed_mps,
                                        neighbours=neighbours, driving=driving, goal=goal,
                                        heading_error_rad=heading_error_rad, detour=detour)
    params, area, discs, _ = _compiled_config(cfg)
    heading = np.asarray(heading, dtype=float)
    command = _c(command)
    width = _per_rover(width_m, r, float)
    radius = _per_rover(radius, r, float)
    e = np.empty((r, 2))
    np.cos(heading, out=e[:, 0])
    np.sin(heading, out=e[:, 1])
    if driving is None:
        driving = np.hypot(command[:, 0], command[:, 1]) > 1e-9
    driving = _per_rover(driving, r, bool)
    delta = _per_rover(heading_error_rad, r, float)
    k = cfg.neighbours
    ub = cfg.range_m + cfg.lookahead_m
    fin = np.isfinite(nb_pos)
    ok = np.flatnonzero(fin[:, 0] & fin[:, 1])
    has_area = cfg.area is not None
    none = np.zeros((r, 0)), np.zeros((r, 0), dtype=np.int64)
    if 0 < ok.size <= BRUTE_FORCE_MAX:                     # every rover against every neighbour
        rows, x, unsure = filter_geometry_kernel(True, *none, ok, ids, own, k, ub, position, e, nb_pos, has_area,
                                                 discs)
        tree = np.flatnonzero(unsure)                       # (ties, a neighbour on the bound: the tree's order)
    else:
        rows, x, tree = None, None, np.arange(r)
    if ok.size and tree.size:
        from scipy.spatial import cKDTree

        kk = min(k + 1, ok.size)
        d, idx = cKDTree(nb_pos[ok]).query(position[tree], k=kk, distance_upper_bound=ub)
        sub = filter_geometry_kernel(False, d.reshape(-1, kk), idx.reshape(-1, kk), ok, ids, own[tree], k, ub,
                                     position[tree], e[tree], nb_pos, has_area, discs)
        if rows is None:
            rows, x = sub[0], sub[1]
        else:
            rows[tree], x[tree] = sub[0], sub[1]
    elif rows is None:                                      # no neighbour heard
        rows, x, _ = filter_geometry_kernel(False, *none, ok, ids, own, k, ub, position, e, nb_pos, has_area, discs)
    cw = np.cos(np.minimum(np.pi, np.arccos(x) + delta[:, None]))     # numpy's, as the reference's
    nb_done = neighbours.done
    has_done = nb_done is not None
    nb_done = _c(nb_done, bool) if has_done else _NO_DONE
    has_goal, has_detour = goal is not None, detour is not None
    goal = _c(goal) if has_goal else _NO_POINTS
    detour = _c(detour) if has_detour else _NO_POINTS
    out, active, blocked, infeasible = filter_kernel(
        rows, cw, position, e, command, width, radius, delta, driving, goal, has_goal, detour, has_detour, nb_pos,
        _c(neighbours.velocity), _c(neighbours.age), _c(neighbours.radius), nb_done, has_done, has_area, area, discs,
        params, float(max_wheel_mps), float(max_speed_mps))
    return FilterResult(out, active, blocked, infeasible)


BRUTE_FORCE_MAX = 256
"""Up to this many neighbours heard :func:`safety_filter` finds each rover's nearest by comparing
it with every one (in the compiled kernel), beyond it with a k-d tree. Measured, the whole filter's
cost per rover per call (``bench_avoidance.py --cost-only --no-central --brute-force-max N``, two
runs each, every rover hearing every other): by comparison 4.1–5.3 µs at 10 rovers, 2.4–2.8 at
100, 4.8–5.2 at 1000; by the tree 10.5–12.0, 4.0–4.7, 4.4–4.6 (the bound between: the two
about even at a few hundred)."""

_NO_DONE = np.zeros(1, dtype=bool)
_NO_POINTS = np.zeros((1, 2))


def _per_rover(v, r, dtype):
    """``v`` (a scalar or (r,)) as a contiguous, writable (r,) array of ``dtype``."""
    v = np.asarray(v, dtype=dtype)
    if v.shape == (r,):
        return _c(v, dtype)
    out = np.empty(r, dtype=dtype)
    out[...] = v
    return out


def _c(v, dtype=float):
    """``v`` as a C-contiguous, writable array of ``dtype`` (a copy only where it is not one: the
    kernels are compiled for that kind of array alone)."""
    v = np.asarray(v, dtype=dtype)
    return v if v.flags.c_contiguous and v.flags.writeable else np.array(v, dtype=dtype, order="C")


@lru_cache(maxsize=32)
def _compiled_config(cfg: AvoidanceConfig):
    """The kernels' view of ``cfg``: (the filter's params, area (4,), discs (K, 3), the deadlock
    breaker's params). The kernel's ``heading_error`` slot is half the unsure bound (it keeps the
    centre's barriers in the first solve where ``δ > 2 heading_error``): ``unsure_above_rad / 2``."""
    params = np.array([cfg.lookahead_m, cfg.margin_m, cfg.gain_per_s, cfg.range_m, cfg.moving_mps, cfg.home_m,
                       cfg.yield_m, cfg.yield_mps, cfg.blocked_ratio, 0.5 * cfg.unsure_above_rad, np.cos(-cfg.bias_rad),
                       np.sin(-cfg.bias_rad), cfg.turn_keep_ratio, np.cos(cfg.spin_rad),
                       cfg.centre_gain_ratio * cfg.gain_per_s])
    area = np.zeros(4) if cfg.area is None else np.array(cfg.area, dtype=float)
    discs = np.array(cfg.keep_out, dtype=float).reshape(-1, 3)
    escape = np.array([cfg.progress_m, cfg.stuck_s, cfg.detour_m, cfg.detour_s, cfg.margin_m])
    return params, area, discs, escape


def _id_codes(own_id, nb_id):
    """The rovers' and the neighbours' ids as int64 codes that are equal where the ids are."""
    own_id, nb_id = np.asarray(own_id), np.asarray(nb_id)
    if own_id.dtype.kind in "iub" and nb_id.dtype.kind in "iub":
        return _c(own_id, np.int64), _c(nb_id, np.int64)
    _, codes = np.unique(np.concatenate([own_id.astype(object), nb_id.astype(object)]), return_inverse=True)
    codes = codes.astype(np.int64)
    return codes[:own_id.shape[0]], codes[own_id.shape[0]:]


def _safety_filter_reference(cfg: AvoidanceConfig, own_id, position, heading, command, *, width_m,
                             max_wheel_mps: float, radius, max_speed_mps: float, neighbours: Neighbours,
                             driving=None, goal=None, heading_error_rad=0.0, detour=None) -> FilterResult:
    """:func:`safety_filter` in numpy, every rover at once: the readable reference of the compiled
    one (tests hold the two to return the same)."""
    neighbours = _heard(neighbours)
    position = np.asarray(position, dtype=float)
    r = position.shape[0]
    heading = np.asarray(heading, dtype=float)
    command = np.asarray(command, dtype=float)
    width = np.broadcast_to(np.asarray(width_m, dtype=float), (r,))
    radius = np.broadcast_to(np.asarray(radius, dtype=float), (r,))
    l = cfg.lookahead_m
    e = np.stack([np.cos(heading), np.sin(heading)], axis=1)
    n = np.stack([-e[:, 1], e[:, 0]], axis=1)
    p = position + l * e
    v_des, omega = command[:, 0], command[:, 1] / width
    ud = v_des[:, None] * e + (l * omega)[:, None] * n
    if driving is None:
        driving = np.hypot(command[:, 0], command[:, 1]) > 1e-9
    driving = np.broadcast_to(np.asarray(driving, dtype=bool), (r,))
    k = cfg.neighbours
    rows = select_neighbours(own_id, position, neighbours, k, cfg.range_m + l)
    has = rows >= 0
    ri = np.maximum(rows, 0)
    c = neighbours.position[ri]                                       # (R, k, 2)
    vj = neighbours.velocity[ri]
    age = np.maximum(np.nan_to_num(neighbours.age[ri], nan=np.inf), 0.0)
    reach = radius[:, None] + neighbours.radius[ri] + cfg.margin_m + max_speed_mps * np.minimum(age, 1e3)
    speed_j = np.hypot(vj[..., 0], vj[..., 1])
    moving = speed_j >= cfg.moving_mps
    share = np.where(moving, 0.5, 1.0)
    wheel = float(max_wheel_mps)
    # the centre's barrier (the guarantee): h_c = |c_i − c_j|² − D², ḣ_c = 2 (Δc·e) V
    dc = position[:, None, :] - c
    hc = (dc * dc).sum(axis=2) - reach ** 2
    # the worst heading within ±δ of the estimate: the angle α between the heading and the
    # direction away from the neighbour grown to min(π, α + δ)
    delta = np.broadcast_to(np.asarray(heading_error_rad, dtype=float), (r,))[:, None]
    dcn = np.sqrt((dc * dc).sum(axis=2))
    alpha = np.arccos(np.clip((dc * e[:, None, :]).sum(axis=2) / np.maximum(dcn, 1e-12), -1.0, 1.0))
    along = dcn * np.cos(np.minimum(np.pi, alpha + delta))
    a_c = np.where(has[..., None], -2.0 * along[..., None] * e[:, None, :], 0.0)
    gain_c = cfg.centre_gain_ratio * cfg.gain_per_s
    b_c = np.where(has, share * gain_c * np.maximum(hc, 0.0), 1.0)   # inside: come no closer
    # the lookahead point's barrier (the steering): |p − c_j|² ≥ D² + l², the centre's own bound
    # when the rover drives across the line to the neighbour, tighter when it heads for it
    dp = p[:, None, :] - c
    h = (dp * dp).sum(axis=2) - (reach + l) ** 2
    a_nb = np.where(has[..., None], -2.0 * dp, 0.0)
    # inside a barrier (h < 0: too close, or within a stale neighbour's grown radius) the rover is
    # asked to back off along the line at no more than half its wheels' speed, not at γ|h|/2|Δ|
    dist = np.sqrt((dp * dp).sum(axis=2))
    b_nb = np.where(has, np.maximum(share * cfg.gain_per_s * h, -dist * wheel), 1.0)
    # wheel limits: |u·e ± (L/2l) u·n| ≤ v_wheel
    g = (width / (2.0 * l))[:, None]
    a_w = np.stack([e + g * n, e - g * n, -e - g * n, -e + g * n, -e], axis=1)
    b_w = np.concatenate([np.full((r, 4), wheel), np.zeros((r, 1))], axis=1)
    sa_c, sb_c, sa_p, sb_p = _static_rows(cfg, position, p, e, radius, delta[:, 0], wheel)
    a = np.concatenate([a_c, sa_c, a_nb, sa_p, a_w], axis=1)
    b = np.concatenate([b_c, sb_c, b_nb, sb_p, b_w], axis=1)
    ks = k + sa_c.shape[1]                                      # rows per kind: neighbours, then statics
    # a rover that has arrived (not driving) and knows its goal keeps station and makes way
    parked = ~driving
    if goal is not None and parked.any():
        nb_done = None if neighbours.done is None else np.asarray(neighbours.done, dtype=bool)[ri]
        ud = np.where(parked[:, None], _station(cfg, position, np.asarray(goal, dtype=float), dc, hc, has, moving,
                                                nb_done), ud)
    if detour is not None:
        detour = np.asarray(detour, dtype=float)
        dq = driving & np.isfinite(detour).all(axis=1)
        if dq.any():
            to = detour - position
            nt = np.maximum(np.hypot(to[:, 0], to[:, 1]), 1e-12)
            sp = np.maximum(v_des, cfg.yield_mps)
            ud = np.where(dq[:, None], to * (sp / nt)[:, None], ud)
    speed_d = np.hypot(ud[:, 0], ud[:, 1])
    unsure = delta[:, 0] > cfg.unsure_above_rad            # its heading carried through a turn, or doubted
    spin = (e, g[:, 0], wheel, np.cos(cfg.spin_rad))
    u, feasible = _solve_safe(a, b, ud, ks, unsure, spin)
    blocked = (speed_d > 1e-9) & (np.hypot(u[:, 0], u[:, 1]) < cfg.blocked_ratio * speed_d)
    if blocked.any():
        idx = np.flatnonzero(blocked)
        ud2 = _turned(ud[idx], -cfg.bias_rad)
        u2, f2 = _solve_safe(a[idx], b[idx], ud2, ks, unsure[idx], (e[idx], g[idx, 0], wheel, spin[3]))
        # the turn not taken where it would cut the speed the first solve leaves the rover to less
        # than 1 / turn_keep_ratio: turning it on the spot out of a wall's way, where its right is the wall
        turn = ~(np.hypot(u[idx, 0], u[idx, 1]) > cfg.turn_keep_ratio * np.hypot(u2[:, 0], u2[:, 1]))
        blocked[idx[~turn]] = False
        take = idx[turn]
        u[take], feasible[take] = u2[turn], f2[turn]
    v_out = np.clip((u * e).sum(axis=1), 0.0, max_wheel_mps)   # never backwards (the least-violating
    dv_out = width * (u * n).sum(axis=1) / l                    # point may be), and within the wheels
    room = 2.0 * (max_wheel_mps - v_out)
    dv_out = np.clip(dv_out, -room, room)
    out = np.stack([v_out, dv_out], axis=1)
    active = ~np.isclose(out, command, rtol=0.0, atol=1e-9).all(axis=1)
    return FilterResult(np.where(active[:, None], out, command), active, blocked, ~feasible)


def _solve_safe(a, b, ud, k: int, unsure, spin=None):
    """The filter's two solves: first with the lookahead point's barriers (rows ``k:2k``) and the
    wheels; where no command meets them all, its least-violating point (which still steers the
    rover out) is moved to the nearest that meets the centre's barriers (rows ``:k``) and the
    wheels, which ``u = 0`` always meets: the rover then comes no closer to anyone.
    ``feasible`` tells whether the first solve was. Rovers ``unsure`` (R,) of their heading keep the
    centre's barriers (robust to the heading's error) in the first solve too: the lookahead
    point's are only as good as the heading.

    ``spin`` ``(e (R, 2), g (R,), wheel, cos_spin)``: a rover whose first solve is infeasible and
    whose desired velocity lies more than ``spin_rad`` (its cosine ``cos_spin``) off its heading
    turns on the spot toward it (:func:`_spin`)."""
    unsure = np.asarray(unsure, dtype=bool)
    if unsure.any():
        a1, b1 = a.copy(), b.copy()
        a1[~unsure, :k], b1[~unsure, :k] = 0.0, 1.0
        u, feasible = _solve(a1, b1, ud)
    else:                                                       # (the rows left out: a smaller QP)
        u, feasible = _solve(a[:, k:], b[:, k:], ud)
    if not feasible.all():
        idx = np.flatnonzero(~feasible)
        keep = np.r_[0:k, 2 * k:a.shape[1]]
        u[idx] = _solve(a[idx][:, keep], b[idx][:, keep], u[idx])[0]
        if spin is not None:
            e, g, wheel, cos_spin = spin
            u[idx] = _spin(u[idx], ud[idx], e[idx], g[idx], wheel, cos_spin)
    return u, feasible


def _spin(u, ud, e, g, wheel, cos_spin):
    """A boxed rover's command (its first solve infeasible; ``u`` (R, 2) the fallback's, which meets
    the centre's barriers): where its desired velocity ``ud`` lies more than ``spin_rad`` off its
    heading ``e``, the fallback's forward speed kept and its turn replaced by one toward ``ud`` —
    the point ahead moving across at ``|ud|``, at most half of what the wheels leave, ``(wheel −
    V) / 2g``. The centre's barriers bound ``V`` alone (``ḣ_c = 2 (Δc·e) V``), so the command still
    meets them. Before, the least-violating point of a rover whose point ahead was inside a wall's
    and a neighbour's barriers (or a wall's and a blind disc's), facing into that pocket, was
    no turn at all, and it stood there for good: both turns move the point ahead deeper into one
    of the two, and only backing out (``V < 0``) left it. (Turning only rovers sure of their
    heading, with or without the blocked rover's second solve, measured worse: 92 and 141 of the
    hundred-rover permutation's 1000 rover runs never reached their goals, against 56.)"""
    n = np.stack([-e[:, 1], e[:, 0]], axis=1)
    dot = (e * ud).sum(axis=1)
    cross = e[:, 0] * ud[:, 1] - e[:, 1] * ud[:, 0]
    speed = np.hypot(ud[:, 0], ud[:, 1])
    v = np.clip((u * e).sum(axis=1), 0.0, wheel)
    lat = np.minimum(speed, 0.5 * (wheel - v) / g)
    lat = np.where(cross < 0.0, -lat, lat)                 # toward ud (exactly behind: left)
    turn = dot < cos_spin * speed
    return np.where(turn[:, None], v[:, None] * e + lat[:, None] * n, u)


def _static_rows(cfg: AvoidanceConfig, position, p, e, radius, delta, wheel):
    """The walls' and the keep-out discs' barrier rows, for the centre (robust to the heading's
    error ``delta`` (R,)) and for the lookahead point ``p``: ``(a_c, b_c, a_p, b_p)``, (R, S, 2)
    and (R, S). A static barrier takes the whole share (it does not avoid); one farther than
    ``range_m`` is left out (``a = 0``: the kernel skips the row), so that a rover in the middle
    of the floor solves the QP it solved before.

    A wall with inward normal ``n`` at offset ``w`` (the footprint's edge ``margin_m`` inside it):
    ``h = n·c − w − r − margin``, ``ḣ = (n·e) V`` → ``−(n·e_w)(e·u) ≤ γ max(h, 0)`` with ``e_w``
    the worst heading within ``±δ``; for the point ahead ``h_p = h − l`` at ``p``, ``ḣ_p = n·u``
    (inside, backing off at no more than half the wheels' speed). A disc is a standing
    neighbour whose reach is its radius plus the margin (the rover's centre, where its receiver
    is, keeps out of it)."""
    r = position.shape[0]
    l, gam = cfg.lookahead_m, cfg.gain_per_s
    blocks = []
    if cfg.area is not None:                                    # the four walls at once (R, 4)
        x0, x1, y0, y1 = cfg.area
        nrm = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
        w = np.array([x0, -x1, y0, -y1])
        hc = position @ nrm.T - w - radius[:, None] - cfg.margin_m
        hp = p @ nrm.T - w - radius[:, None] - cfg.margin_m - l
        near = hc < cfg.range_m
        along = np.cos(np.minimum(np.pi, np.arccos(np.clip(e @ nrm.T, -1.0, 1.0)) + delta[:, None]))
        a_c = np.where(near[..., None], -along[..., None] * e[:, None, :], 0.0)
        b_c = np.where(near, gam * np.maximum(hc, 0.0), 1.0)
        a_p = np.where(near[..., None], -nrm[None, :, :], 0.0)
        b_p = np.where(near, np.maximum(gam * hp, -0.5 * wheel), 1.0)
        blocks.append((a_c, b_c, a_p, b_p))
    if cfg.keep_out:                                            # the discs at once (R, K)
        disc = np.array(cfg.keep_out)
        dc = position[:, None, :] - disc[None, :, :2]
        dcn = np.sqrt((dc * dc).sum(axis=2))
        reach = disc[None, :, 2] + cfg.margin_m
        hc = dcn ** 2 - reach ** 2
        near = dcn - reach < cfg.range_m
        alpha = np.arccos(np.clip((dc * e[:, None, :]).sum(axis=2) / np.maximum(dcn, 1e-12), -1.0, 1.0))
        along = dcn * np.cos(np.minimum(np.pi, alpha + delta[:, None]))
        a_c = np.where(near[..., None], -2.0 * along[..., None] * e[:, None, :], 0.0)
        b_c = np.where(near, gam * np.maximum(hc, 0.0), 1.0)
        dp = p[:, None, :] - disc[None, :, :2]
        dist = np.sqrt((dp * dp).sum(axis=2))
        hp = dist ** 2 - (reach + l) ** 2
        a_p = np.where(near[..., None], -2.0 * dp, 0.0)
        b_p = np.where(near, np.maximum(gam * hp, -dist * wheel), 1.0)
        blocks.append((a_c, b_c, a_p, b_p))
    if not blocks:
        z2, z1 = np.zeros((r, 0, 2)), np.zeros((r, 0))
        return z2, z1, z2, z1
    return tuple(np.concatenate([blk[i] for blk in blocks], axis=1) for i in range(4))


def _turned(v, angle):
    """Vectors ``v`` (R, 2) turned by ``angle`` (rad, counter-clockwise)."""
    cb, sb = np.cos(angle), np.sin(angle)
    return np.stack([cb * v[:, 0] - sb * v[:, 1], sb * v[:, 0] + cb * v[:, 1]], axis=1)


def _station(cfg: AvoidanceConfig, position, goal, dc, hc, has, moving, nb_done) -> np.ndarray:
    """An arrived rover's desired velocity: for every neighbour still on its way within
    ``yield_m`` of its barrier, a push away from it of up to ``yield_mps`` — growing as the
    neighbour comes closer; with no such neighbour, back toward its goal when it is more than
    ``home_m`` from it (at ``yield_mps`` at most, ``1/s`` of the distance). The pull home waits
    while the rover makes way, so that it gives the whole ``yield_m`` (before, the two summed and a
    parked rover came to rest where they balanced, about 0.12 m aside for a neighbour standing
    0.09 m outside its barrier, and a crowd could not pass between parked rovers 1.7 m apart); only
    the pull's component across the push is added to it, so that the rover slides round toward its
    goal without giving back any of the room."""
    to_goal = goal - position
    dg = np.hypot(to_goal[:, 0], to_goal[:, 1])
    home = np.where((dg > cfg.home_m)[:, None], to_goal * (np.minimum(dg, cfg.yield_mps) / np.maximum(dg, 1e-12))[:, None],
                    0.0)
    if cfg.yield_m <= 0:
        return home
    on_way = has & (~nb_done if nb_done is not None else moving)
    d = np.sqrt(np.maximum((dc * dc).sum(axis=2), 1e-24))
    gap = d - np.sqrt(np.maximum(d * d - hc, 0.0))              # centre distance minus the barrier's reach
    w = np.where(on_way, cfg.yield_mps * np.clip(1.0 - gap / cfg.yield_m, 0.0, 1.0), 0.0)
    # a slot without a neighbour (or with no push) adds nothing: an empty slot carries row 0's
    # state, which may be a rover never heard (NaN), and 0 · NaN would poison the sum
    push = np.where((w > 0)[..., None], (w / d)[..., None] * dc, 0.0).sum(axis=1)
    making_way = (w > 0).any(axis=1)
    # while it makes way, the pull's component across the push: it slides round toward home and
    # gives back none of the room (the push's own direction keeps its full speed)
    u = push / np.maximum(np.hypot(push[:, 0], push[:, 1]), 1e-12)[:, None]
    across = home - (home * u).sum(axis=1)[:, None] * u
    return np.where(making_way[:, None], push + across, home)
