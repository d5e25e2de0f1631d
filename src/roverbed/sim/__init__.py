"""Simulation: the lockstep simulator, its scenarios, and models of the world around the numerical
layers (operating-system scheduling).

    from roverbed.sim import Scenario, simulate
    sc = Scenario.load("scenarios/line30_roverbed.toml")
    res = simulate(sc, "out/run.mcap")            # SimResult; metrics from the log:
    # roverbed.analysis.metrics.run_metrics(roverbed.runlog.read_log("out/run.mcap"))
"""

from .lockstep import SimResult, simulate
from .scenario import (ControllerSpec, EstimatorSpec, RoverSpec, Scenario, SensorSpec, VehicleSpec, load_scenario,
                       scenario_from_dict)

__all__ = ["ControllerSpec", "EstimatorSpec", "RoverSpec", "Scenario", "SensorSpec", "SimResult", "VehicleSpec",
           "load_scenario", "scenario_from_dict", "simulate"]
