"""Simulation: the lockstep simulator, its scenarios, and models of the world around the numerical
layers (operating-system scheduling).

    from roverbed.sim import Scenario, simulate
    sc = Scenario.load("scenarios/line30_roverbed.toml")
    res = simulate(sc, "out/run.mcap")            # SimResult; metrics from the log:
    # roverbed.analysis.metrics.run_metrics(roverbed.runlog.read_log("out/run.mcap"))

    with Simulation(sc, "out/run.mcap") as sim:   # the same run, stepped
        sim.advance_to(5.0)
        view = sim.observe()                      # roverbed.planning.FleetView
        sim.replan(PlanUpdate(view.rovers[0], [(8.0, 5.0)]))
        while sim.step_window():
            pass
"""

from .lockstep import SimResult, Simulation, simulate
from .scenario import (ControllerSpec, EstimatorSpec, PlannerSpec, RoverSpec, Scenario, SensorSpec, VehicleSpec,
                       load_scenario, scenario_from_dict)

__all__ = ["ControllerSpec", "EstimatorSpec", "PlannerSpec", "RoverSpec", "Scenario", "SensorSpec", "SimResult",
           "Simulation", "VehicleSpec", "load_scenario", "scenario_from_dict", "simulate"]
