"""roverbed's chi-square quantiles against scipy.stats.chi2's, and the import they spare."""

import subprocess
import sys

import numpy as np
from scipy.stats import chi2

from roverbed._stats import chi2_isf, chi2_ppf

P = np.array([1e-9, 1e-4, 1e-3, 0.01, 0.025, 0.05, 0.5, 0.95, 0.975, 0.99, 0.999, 0.9999])
DOF = np.arange(1, 200)[:, None]


def test_the_quantiles_equal_scipy_stats_chi2s_bit_for_bit():
    np.testing.assert_array_equal(chi2_ppf(P, DOF), chi2.ppf(P, DOF))
    np.testing.assert_array_equal(chi2_isf(P, DOF), chi2.isf(P, DOF))


def test_the_command_line_and_the_fleet_programs_load_without_scipy_stats():
    code = ("import sys, roverbed.cli, roverbed.experiments.fleet, roverbed.sim, roverbed.igps.calibration; "
            "print('scipy.stats' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"
