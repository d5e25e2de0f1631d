import math

import numpy as np
import pytest

from roverbed.sim.scheduling import THESIS_SCHEDULE, LoopSchedule, late_period_fraction, loop_periods, loop_tick_times


def test_never_faster_than_nominal_and_about_7_percent_late():
    n = 40000
    p = loop_periods(THESIS_SCHEDULE, np.random.default_rng(1), 2, n // 2)
    assert p.shape == (2, n // 2)
    assert p.min() >= 0.2
    f = late_period_fraction(p)
    # with the defaults a period is late exactly when a hold occurs: binomial(n, 0.07), 4 σ
    assert abs(f - 0.07) < 4 * math.sqrt(0.07 * 0.93 / n)
    # without holds nothing exceeds the polling granularity
    q = loop_periods(LoopSchedule(hold_probability=0.0), np.random.default_rng(1), 1, 1000)
    assert q.max() < 0.2 + THESIS_SCHEDULE.granularity_s and late_period_fraction(q) == 0.0


def test_seed_reproduces_and_ticks_accumulate():
    a = loop_tick_times(THESIS_SCHEDULE, np.random.default_rng(5), 3, 100, t0=np.array([0.0, 1.0, 2.0]))
    b = loop_tick_times(THESIS_SCHEDULE, np.random.default_rng(5), 3, 100, t0=np.array([0.0, 1.0, 2.0]))
    np.testing.assert_array_equal(a, b)
    assert a[:, 0].tolist() == [0.0, 1.0, 2.0]
    assert (np.diff(a, axis=1) >= 0.2 - 1e-12).all()
    assert (a[:, -1] - a[:, 0] > 99 * 0.2).all()


def test_bad_arguments():
    with pytest.raises(ValueError, match="hold_probability"):
        LoopSchedule(hold_probability=1.5)
    with pytest.raises(ValueError, match="nominal_period"):
        LoopSchedule(nominal_period=0)
    with pytest.raises(TypeError, match="rng"):
        loop_periods(THESIS_SCHEDULE, 3, 1, 1)
    with pytest.raises(ValueError, match="n_periods"):
        loop_periods(THESIS_SCHEDULE, np.random.default_rng(0), 1, 0)
