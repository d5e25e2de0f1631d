import roverbed.estimation as estimation


def test_public_names_are_pinned():
    assert sorted(estimation.__all__) == sorted([
        "DEFAULT_MAX_HEADING_SIGMA", "HeadingEstimate", "InnovationHealth", "SampleStatus", "SteadyStateGains",
        "THESIS_PERIOD", "THESIS_QK", "THESIS_RK", "THESIS_TOLERANCE", "ThesisLoopState", "ThesisTick",
        "TrackState", "UpdateReport", "fixed_step", "frequency_response", "gate_threshold",
        "heading_from_receivers", "heading_from_velocity", "innovation_health", "min_trusted_speed", "predict",
        "prediction_step", "process_noise_cwna", "process_noise_velocity", "steady_state_gains",
        "thesis_equivalent_accel_psd", "thesis_loop_new", "thesis_loop_tick", "track_new", "transition", "update"])
    for name in estimation.__all__:
        assert hasattr(estimation, name)
