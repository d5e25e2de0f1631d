import json

import numpy as np
import pytest

from roverbed.cli import main
from roverbed.experiments import estimator


@pytest.mark.parametrize("name", ["bode", "periods", "velocity", "spikes", "delay"])
def test_each_command_writes_metrics_and_figure(name, tmp_path, capsys):
    assert main(["estimator", name, "--out", str(tmp_path), "--seed", "3"]) == 0
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert list(tmp_path.glob("fig2_*.png"))
    assert capsys.readouterr().out.strip()
    if name in ("velocity", "spikes", "delay"):
        assert 0.03 < m["late_period_fraction"] < 0.11
        modes = ("thesis_20hz", "timestamped_20hz") if name == "spikes" else ("thesis", "timestamped")
        assert all(m["peak_velocity_error_pct"][k] > 0 for k in modes)
    if name == "periods":
        assert 0.03 < m["late_period_fraction"] < 0.11 and m["min_period_s"] >= 0.2
    if name in ("bode", "delay"):
        assert "velocity_lag_s" in m


def test_spikes_show_eq_2_13_and_no_spike_in_time_stamped_mode():
    m = estimator.spikes_metrics(seed=2)
    for rate, factor in (("5hz", 2.0), ("20hz", 1.25)):
        f = m["spike_factor"][rate]
        assert f["eq_2_13"] == factor
        assert f["measured"] == pytest.approx(factor, rel=1e-9)
        peak = m["peak_velocity_error_pct"]
        # thesis mode spikes far above its own ideal-loop floor; the time-stamped mode stays at its floor
        assert peak[f"thesis_{rate}"] > 5 * peak[f"thesis_{rate}_ideal_loop"]
        assert peak[f"timestamped_{rate}"] < 1.3 * peak[f"timestamped_{rate}_ideal_loop"]


def test_delay_matches_the_frequency_response_and_the_thesis_range():
    m = estimator.delay_metrics(seed=2)
    lag = m["velocity_lag_s"]
    assert lag["thesis"] == pytest.approx(lag["thesis_predicted"], abs=0.03)
    assert 0.2 < lag["thesis"] < 0.35
    assert m["mean_nis"]["timestamped_thesis_bandwidth"] > m["mean_nis"]["timestamped"]
    # on a circle a velocity delayed by τ points ω τ behind: the heading error is mostly that lag
    w = m["speed_m_s"] / m["radius_m"]
    for mode in ("thesis", "timestamped"):
        lag_deg = np.degrees(w * lag[mode])
        noise = m["heading_sigma_deg"][mode]
        assert lag_deg <= m["heading_rms_error_deg"][mode] <= np.hypot(lag_deg, 3 * noise)


def test_bad_input_exits_2(capsys):
    assert main(["estimator", "spikez"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert main(["estimator", "bode", "--seed", "x"]) == 2


def test_with_the_simulated_igps_receiver(tmp_path):
    assert main(["estimator", "velocity", "--receiver", "igps", "--out", str(tmp_path)]) == 0
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["receiver"] == "igps"
    peak = m["peak_velocity_error_pct"]
    # the receiver's fixes are sub-millimetre: the thesis loop still spikes, the time-stamped filter does not
    assert peak["thesis"] > 5 * peak["timestamped"]
    assert peak["timestamped"] < 5.0
