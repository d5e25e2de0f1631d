import roverbed.vehicles as v


def test_public_names_are_pinned():
    assert sorted(v.__all__) == sorted([
        "P3AT", "CircleFit", "CircleTest", "CommandLimits", "P3ATParams", "SkidSteer", "Vehicle", "WidthFit",
        "as_batch", "clamp_wheel_command", "fit_circle", "identify_width", "integrate_arc", "simulate_circle_test",
        "summarize_circle_test", "thesis_width", "wrap_angle"])
    for name in v.__all__:
        assert getattr(v, name) is not None


def test_p3at_numbers_have_one_home():
    assert v.P3AT.track_width_m == 0.40 and v.P3AT.max_wheel_speed_mps == 0.7
    assert v.P3AT.effective_width_m == 150 / 257 and v.P3AT.wheel_speed_error_max_mps == 0.003
