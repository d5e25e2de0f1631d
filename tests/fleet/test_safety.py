import math

import pytest

from roverbed.fleet.safety import SafetyConfig, may_resume, safety_check

CFG = SafetyConfig(fix_timeout_s=0.5, link_timeout_s=2.0, on_link_loss="stop")


@pytest.mark.parametrize("mode, now, fix, base, want", [
    ("running", 10.0, 9.8, 9.9, None),
    ("running", 10.0, 9.5, 9.9, None),           # exactly the timeout: still in time
    ("running", 10.0, 9.49, 9.9, "fix lost"),
    ("running", 10.0, -math.inf, 9.9, "fix lost"),  # never had a fix
    ("running", 10.0, math.nan, 9.9, "fix lost"),
    ("running", 10.0, 9.9, 7.9, "link lost"),
    ("running", 10.0, 9.0, 7.0, "fix lost"),     # the fix rule first
    ("armed", 10.0, -math.inf, -math.inf, None),  # only a moving rover is stopped
    ("stopped", 10.0, -math.inf, -math.inf, None),
    ("finished", 10.0, -math.inf, -math.inf, None),
])
def test_rules(mode, now, fix, base, want):
    assert safety_check(CFG, mode, now, fix, base) == want


def test_a_robot_fault_stops_a_running_rover_first_with_the_robots_words():
    assert safety_check(CFG, "running", 10.0, 9.8, 9.9, "no SIP for 0.6 s") == "robot: no SIP for 0.6 s"
    assert safety_check(CFG, "running", 10.0, 0.0, 0.0, "no SIP for 0.6 s") == "robot: no SIP for 0.6 s"
    assert safety_check(CFG, "armed", 10.0, 9.8, 9.9, "no SIP for 0.6 s") is None
    assert safety_check(CFG, "running", 10.0, 9.8, 9.9, None) is None


def test_finish_policy_ignores_the_link_but_not_the_fix():
    cfg = SafetyConfig(on_link_loss="finish")
    assert safety_check(cfg, "running", 100.0, 99.9, 0.0) is None
    assert safety_check(cfg, "running", 100.0, 90.0, 0.0) == "fix lost"


@pytest.mark.parametrize("kw, match", [({"fix_timeout_s": 0}, "fix_timeout_s"), ({"link_timeout_s": -1}, "link"),
                                       ({"fix_timeout_s": math.inf}, "fix_timeout_s"),
                                       ({"on_link_loss": "panic"}, "on_link_loss")])
def test_config_validation(kw, match):
    with pytest.raises(ValueError, match=match):
        SafetyConfig(**kw)


@pytest.mark.parametrize("mode, reason, fix, want", [
    ("stopped", "fix lost", 9.8, True),
    ("stopped", "fix lost", 9.4, False),          # still no fresh fix
    ("stopped", "link lost", 9.9, False),         # only a lost fix clears by itself
    ("stopped", "stop command", 9.9, False),
    ("estopped", "emergency stop", 9.9, False),
    ("running", None, 9.9, False),
])
def test_only_a_lost_fix_clears_by_itself(mode, reason, fix, want):
    assert may_resume(CFG, mode, reason, 10.0, fix) is want
