"""A rover program's batch of rovers fed their fixes: each row as if that rover were fed alone."""

from dataclasses import fields, is_dataclass

import numpy as np

from roverbed.control import Plan as ControlPlan
from roverbed.drivers import Fix
from roverbed.fleet.mission import receive_fixes
from roverbed.onboard import OnboardConfig, onboard_new, onboard_receive

T_ORIGIN = 1_000.0


def _fix(t, x, y, ok=True):
    return Fix(T_ORIGIN + t, np.array([x, y, 0.4]), np.eye(3) * 1e-4, ok)


def _rows_close(batch, i, one):
    """Every array of ``batch`` (nested dataclasses) at row i equals ``one``'s only row."""
    for f in fields(batch):
        a, b = getattr(batch, f.name), getattr(one, f.name)
        if is_dataclass(a):
            _rows_close(a, i, b)
        elif isinstance(a, np.ndarray):
            assert np.allclose(a[i], b[0], rtol=1e-12, atol=1e-12, equal_nan=True), (f.name, i)
        else:
            assert a is None and b is None, f.name


def test_each_rovers_fixes_reach_its_row_alone_in_order():
    cfg = OnboardConfig(mode="timestamped")
    goals = [[[6.0, 1.0 + k]] for k in range(4)]
    starts = np.array([[2.0, 1.0 + k, 0.0] for k in range(4)])
    fixes = [[_fix(0.05, 2.01, 1.0), _fix(0.10, 2.02, 1.0), _fix(0.15, 2.04, 1.01)],  # three
             [_fix(0.07, 2.0, 2.02)],                                                  # one
             [_fix(0.05, 9.0, 9.0, ok=False), _fix(0.12, 2.03, 3.0)],                  # a refused one first
             [_fix(0.05, 2.0, 4.0), _fix(0.10, 2.0, 4.01)]]                            # a rover not active
    active = np.array([True, True, True, False])
    batch = receive_fixes(cfg, onboard_new(cfg, ControlPlan.from_lists(goals), starts), fixes, active, T_ORIGIN)
    for i in range(4):
        plan = ControlPlan.from_lists([goals[i]])
        alone = onboard_new(cfg, plan, starts[i:i + 1])
        for f in fixes[i] if active[i] else []:
            alone = onboard_receive(cfg, alone, np.array([f.t - T_ORIGIN]), f.position[None], f.covariance[None],
                                    np.array([f.ok]))
        _rows_close(batch, i, alone)
    assert np.isfinite(batch.latest_t[:3]).all() and np.isnan(batch.latest_t[3])  # an inactive row took nothing


def test_no_fixes_leave_the_state_as_it_was():
    cfg = OnboardConfig(mode="thesis")
    state = onboard_new(cfg, ControlPlan.from_lists([[[5.0, 0.0]], [[5.0, 1.0]]]), np.zeros((2, 3)))
    assert receive_fixes(cfg, state, [[], []], np.array([True, True]), T_ORIGIN) is state
