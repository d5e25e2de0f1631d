"""The chosen inputs behind the demo's figures, each with the figure it moves and how far.

A model input that no measurement fixes — a point, a rate, an error size, a probability — is
stated beside the figure it moves, with its source (a thesis section or table, a datasheet, or
"assumed") and the figure recomputed at −50 % and +50 % of it (or at the alternatives a
non-numeric input has). Each function here returns the rows of one experiment's table:
``{"input", "value", "source", "figure", "at_value", "at_minus_50pct", "at_plus_50pct", "other"}``
(strings or numbers; ``None`` where a cell does not apply). The recomputations are short: one
rate of the scatter, one seed, one run per circle-test pair.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..igps.budget import TABLE_1_1
from ..igps.room import Room
from ..sim.scheduling import THESIS_SCHEDULE, late_period_fraction, loop_periods

__all__ = ["INPUT_COLUMNS", "scatter_inputs", "distance_inputs", "periods_inputs", "circle_inputs", "input_table"]

INPUT_COLUMNS = ("input", "value", "source", "figure", "at value", "at −50 %", "at +50 %", "other")
_KEYS = ("input", "value", "source", "figure", "at_value", "at_minus_50pct", "at_plus_50pct", "other")
_SCALES = (0.5, 1.5)
WORKING_POINT = (8.0, 5.0)
"""Where the rovers work in the default room (the distance test's start, the line transients'
neighbourhood): the scatter is reproduced there as well as at the chosen point."""
NEAR_POINT = (12.0, 1.5)
"""A point between the chosen scatter point and transmitter 2, on the same side of the baseline."""


def _row(input, value, source, figure, at_value, low=None, high=None, other=None) -> dict:
    return dict(zip(_KEYS, (input, value, source, figure, at_value, low, high, other)))


def input_table(rows: list[dict]) -> list[tuple]:
    """The rows as tuples in :data:`INPUT_COLUMNS` order, for a report table."""
    return [tuple(r.get(k) for k in _KEYS) for r in rows]


def _xy(m: dict) -> str:
    return f"{m['std_x_mm']:.3f} / {m['std_y_mm']:.3f}"


def _spin_scaled(room: Room, factor: float) -> Room:
    return dataclasses.replace(room, transmitters=tuple(dataclasses.replace(t, spin_hz=t.spin_hz * factor)
                                                        for t in room.transmitters))


def scatter_inputs(room: Room, point, seed: int, *, rate: float = 5.0) -> list[dict]:
    """The stationary scatter's chosen inputs (std x / y at ``rate``, mm): the receiver's point,
    the transmitters' spin rates, and the three budget rows drawn anew for every sample."""
    from .sensor import scatter

    point = np.asarray(point, dtype=float)

    def at(r=room, p=point, budget=TABLE_1_1) -> dict:
        return scatter(r, p, rates=(rate,), seed=seed, budget=budget)["metrics"]

    base = at()
    z = point[2]
    fig = f"std x / y at {rate:g} Hz, mm"
    near, work = (np.array([*xy, z]) for xy in (NEAR_POINT, WORKING_POINT))
    rows = [_row("receiver point", f"({', '.join(f'{v:g}' for v in point)}) m",
                 "assumed: beyond transmitter 2, where the rays cross at ≈ 13° (an ellipse along x as in Figure 1-2)",
                 fig, _xy(base), other=f"at ({NEAR_POINT[0]:g}, {NEAR_POINT[1]:g}): {_xy(at(p=near))}; "
                                       f"at ({WORKING_POINT[0]:g}, {WORKING_POINT[1]:g}), where the rovers work: "
                                       f"{_xy(at(p=work))}")]
    spins = ", ".join(f"{s:g}" for s in room.spin_hz)
    rows.append(_row("transmitter spin rates", f"{spins} Hz",
                     "assumed: the thesis gives none (distinct per transmitter, as the receivers need)", fig,
                     _xy(base), *(_xy(at(r=_spin_scaled(room, f))) for f in _SCALES)))
    fresh = tuple(e.source for e in TABLE_1_1 if e.kind == "sample")
    once = tuple(dataclasses.replace(e, kind="static") if e.kind == "sample" else e for e in TABLE_1_1)
    rows.append(_row("drawn anew each sample", ", ".join(fresh),
                     "assumed: Table 1.1 lists them without saying how they vary in time", fig, _xy(base),
                     other=f"drawn once per run instead: {_xy(at(budget=once))}"))
    return rows


def distance_inputs(room: Room, seed: int) -> list[dict]:
    """The distance test's chosen inputs: the hand-measurement and the placement errors (figure:
    the mean |error| against the hand-measured distance, mm)."""
    from . import sensor

    def at(hand=sensor.HAND_MEASUREMENT_MM, place=sensor.PLACEMENT_MM) -> float:
        return sensor.distance_test(room, seed=seed, hand_measurement_mm=hand, placement_mm=place)["metrics"][
            "mean_error_mm"]

    base = at()
    fig = "mean |error| vs the hand-measured distance, mm"
    hand, place = sensor.HAND_MEASUREMENT_MM, sensor.PLACEMENT_MM
    neither = at(hand=0.0, place=0.0)
    return [_row("hand-measured reference, std", f"{hand:g} mm",
                 "assumed: the thesis says \"measured out by hand\" (1.1.5), not how well", fig, base,
                 at(hand=hand * _SCALES[0]), at(hand=hand * _SCALES[1]), other=f"both at 0: {neither:.3f}"),
            _row("receiver set over a mark by hand, std per axis", f"{place:g} mm", "assumed, likewise", fig, base,
                 at(place=place * _SCALES[0]), at(place=place * _SCALES[1]))]


def periods_inputs(seed: int, n: int = 3000) -> list[dict]:
    """The loop-period model's chosen input: the probability that the operating system holds the
    loop in a period (figure: the fraction of periods slower than 4.8 Hz — the input returning)."""
    p = THESIS_SCHEDULE.hold_probability

    def at(prob: float) -> float:
        sched = dataclasses.replace(THESIS_SCHEDULE, hold_probability=prob)
        return late_period_fraction(loop_periods(sched, np.random.default_rng(seed), 1, n)[0])

    return [_row("hold probability per period", p,
                 "thesis Figure 2-2 (about 7 % of periods late): fitted, so the late fraction is the input coming back",
                 "late-period fraction", at(p), at(p * _SCALES[0]), at(p * _SCALES[1]))]


def circle_inputs(seed: int, *, runs: int = 1) -> list[dict]:
    """The circle test's chosen input: the slip model's anchor — its expansion over the track at
    the thesis's identification point, ``χ_ref − 1`` with ``χ_ref = (150/257)/0.4`` (figure: the
    identified width, m, from ``runs`` run per pair)."""
    from ..vehicles import P3AT, SkidSteer, fit_circle, identify_width, simulate_circle_test
    from .control import CIRCLE_DIFFERENTIALS, CIRCLE_SPEEDS

    track = P3AT.track_width_m
    excess = P3AT.effective_width_m / track - 1.0

    def at(e: float) -> float:
        params = dataclasses.replace(P3AT, effective_width_m=track * (1.0 + e))
        test = simulate_circle_test(SkidSteer(params), CIRCLE_SPEEDS, CIRCLE_DIFFERENTIALS, runs=runs,
                                    rng=np.random.default_rng(seed))
        fit = fit_circle(np.broadcast_to(test.t, test.x.shape), test.x, test.y)
        return identify_width(test.differential, fit.turn_rate).width_m

    def width(e: float) -> str:
        return f"{at(e):.3f} (anchor {track * (1 + e):.3f})"

    return [_row("slip anchor: expansion over the 0.4 m track at 0.259 m/s, 60 mm/s", f"{excess:.3f}",
                 "thesis eq. 2.23 (L = 150/257 m there): the identified width is the anchor coming back",
                 f"identified width L, m ({runs} run per pair)", width(excess), width(excess * _SCALES[0]),
                 width(excess * _SCALES[1]))]
