"""Transmitter calibration by bundle adjustment (thesis 1.1.2–1.1.3).

A receiver is placed at P unknown points and every transmitter that sees it records its two sweep
angles. Each fan crossing says that the point lies in a fan plane (eq. 1.1–1.2)

    N_ij · (R_k − T_i) = 0,   N_ij = Q_i · Rz(θ_ij) · n0_j,

the same model the position fix uses (:mod:`roverbed.igps.fix`). The bundle adjustment solves for
every transmitter pose (T_i, Q_i) and every point R_k at once by minimising the angle residuals

    e_ijk = atan2(−N_ij·(R_k − T_i), −(a_i × N_ij)·(R_k − T_i))      (a_i = Q_i·ez, the spin axis)

which near a fit is N·(R − T)/((a × N)·(R − T)) — to first order the measured minus the predicted
sweep angle, the form :func:`solve_fixes` uses — and stays within ±π, reaching ±π on the far half of
the fan plane (where (a × N)·(R − T) > 0; it is < 0 on the fan itself). ``scipy.optimize.least_squares``
works on an analytic sparse Jacobian (LSMR steps; exact dense steps where those stall), first with a
Huber loss whose knee comes down to 3σ, to find the odd bad ray; rays that fail a χ² test (one per
point per round) are left out, rays the solution explains are taken back, and a final plain
least-squares pass gives the solution and, from its Jacobian, the covariance (Schur complement on
the points).

The package, by responsibility (``calibrate`` runs them as named phases, :mod:`.solve`):

* :mod:`.model` — the measurement model above, bearing vectors, points refined with poses held;
* :mod:`.gauge` — the gauge and the maps between frames. Angles fix the layout only up to a
  similarity; roverbed's gauge: transmitter 1 (the lowest id) at the origin, transmitter 2 on the +X
  axis, transmitter 1's spin axis in the XZ plane (+Z side), the scale from the scale bar — or the
  surveyed points' frame by a similarity (Umeyama);
* :mod:`.initial` — the initial guess (essential matrix on bearing vectors, resection, multi-start);
* :mod:`.bundle` — the bundle's parameters, residuals, analytic sparse Jacobian and solver;
* :mod:`.covariance` — the covariance from the final Jacobian (Schur complement on the points);
* :mod:`.verdict` — residual statistics, the outlier test and what a person should do about a result;
* :mod:`.simulate` — simulated calibration surveys with ground truth.
"""

from .gauge import similarity_transform, to_gauge, transform_room
from .model import MIN_POINTS, MIN_POINTS_PER_TRANSMITTER
from .result import CalibrationResult
from .simulate import SimulatedCalibration, simulate_calibration, working_volume
from .solve import calibrate
from .verdict import verdict

__all__ = ["CalibrationResult", "SimulatedCalibration", "calibrate", "simulate_calibration", "to_gauge",
           "similarity_transform", "transform_room", "working_volume", "verdict", "MIN_POINTS",
           "MIN_POINTS_PER_TRANSMITTER"]
