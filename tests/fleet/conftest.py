"""Fixtures of the fleet tests. The helpers live in fleetprocs.py (registered under that name by
tests/conftest.py, so any test module can import them)."""

import fleetprocs
import pytest


@pytest.fixture
def fleet(tmp_path):
    f = fleetprocs.Fleet(tmp_path)
    try:
        yield f
    finally:
        f.stop_all()
