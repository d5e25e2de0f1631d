"""Fixtures of the fleet tests. The helpers live in fleetprocs.py, registered here under that name
so the test modules can import them (the suite imports test files by path)."""

import importlib.util
import sys
from pathlib import Path

import pytest

_spec = importlib.util.spec_from_file_location("fleetprocs", Path(__file__).with_name("fleetprocs.py"))
fleetprocs = importlib.util.module_from_spec(_spec)
sys.modules["fleetprocs"] = fleetprocs
_spec.loader.exec_module(fleetprocs)


@pytest.fixture
def fleet(tmp_path):
    f = fleetprocs.Fleet(tmp_path)
    try:
        yield f
    finally:
        f.stop_all()
