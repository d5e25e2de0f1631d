"""Every input roverbed reads, fuzzed: accepted within the schema's bounds, or refused in one line
with the module's own error — never a traceback, never a hang (each example within the deadline).

The cases (strategies and properties) are in fuzzcases.py; bench/bench_fuzz.py runs the same ones
at 10,000 examples per format. Here a few dozen per format, derandomised."""

from __future__ import annotations

import pytest
from fuzzcases import CASES
from hypothesis import given, settings

settings.load_profile("roverbed-fuzz")

EXAMPLES = {"mission TOML": 60, "mission TOML, run 1 s": 20, "room TOML": 40, "fleet message": 80, "authenticated message": 60, "ARCOS stream": 40, "ARCOS packet body": 40,
            "calibration observations CSV": 30, "calibration survey CSV": 20, "measurements CSV": 30,
            "circle-test track CSV": 20, "plan file": 20, "run log MCAP": 30,
            "driver options": 20, "command-line ids and waypoints": 20}
"""Examples per format in the suite (a few hundred in all; the bench runs 10,000 each)."""


def test_every_case_has_its_examples():
    assert set(EXAMPLES) == set(CASES)


def _property(name: str):
    case = CASES[name]

    @settings(max_examples=EXAMPLES[name])
    @given(case.strategy)
    def prop(example):
        assert case.check(example) in ("accepted", "refused")

    return prop


@pytest.mark.parametrize("name", sorted(CASES))
def test_input_is_accepted_within_bounds_or_refused_in_one_line(name):
    if CASES[name].warm_up is not None:
        CASES[name].warm_up()
    _property(name)()
