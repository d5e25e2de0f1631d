import roverbed.control as c


def test_public_names_are_pinned():
    assert sorted(c.__all__) == sorted([
        "ClosedLoopRun", "ControlOutput", "ControlStep", "Controller", "ControllerConfig", "Estimate", "LegGeometry", "PDGains", "Plan", "PlanState",
        "advance_plan", "closed_loop_poles", "controller_step", "cross_track", "design_pd", "design_pd_discrete",
        "discrete_closed_loop_poles", "ground_track_heading", "heading_command", "heading_from_velocity",
        "initial_condition_response", "proportional_heading", "root_locus", "run_closed_loop", "settling_time",
        "start_plan", "step_response", "WaypointController"])
    for name in c.__all__:
        assert getattr(c, name) is not None


def test_default_config_is_the_thesis_design():
    cfg = c.ControllerConfig()
    g = c.design_pd([-1, -1], 150 / 257, 0.25)
    assert cfg.kv == g.kv and cfg.tau_s == g.tau_s == 2.0 and cfg.law == "ground_track" and cfg.passing
    assert not c.ControllerConfig(law="proportional").passing
