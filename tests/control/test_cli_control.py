import json

import numpy as np
import pytest

from roverbed.cli import main


def _metrics(path):
    return json.loads((path / "metrics.json").read_text())


def test_root_locus_and_step(tmp_path, capsys):
    assert main(["control", "root-locus", "--width", "0.6", "--out", str(tmp_path / "rl")]) == 0
    m = _metrics(tmp_path / "rl")["root_locus"]
    assert m["kv"] == pytest.approx(4.8) and m["kp"] == pytest.approx(2.4)
    assert (tmp_path / "rl" / "root_locus.png").stat().st_size > 0
    assert main(["control", "step", "--out", str(tmp_path / "st")]) == 0
    m = _metrics(tmp_path / "st")["step"]
    assert m["step"]["overshoot_fraction"] == pytest.approx(np.exp(-2), abs=1e-3)   # 1 + e^{-2} at t = 2 s
    assert m["step"]["rule_4_over_sigma_s"] == 4.0
    assert (tmp_path / "st" / "step.png").exists()
    assert "4/σ rule" in capsys.readouterr().out


def test_circle_test_identifies_the_slip_width(tmp_path):
    assert main(["control", "circle-test", "--runs", "1", "--out", str(tmp_path)]) == 0
    m = _metrics(tmp_path)["circle_test"]
    assert m["runs"] == 25 and m["pairs"] == 25
    assert 0.5 < m["effective_width_lsq_m"] < 0.7                  # turns as if ≈ 150/257 m wide, not 0.4
    assert (tmp_path / "circle_test.png").exists()


def test_circle_fit_of_a_recorded_track(tmp_path):
    t = np.arange(0, 30, 0.05)
    x, y = 1.0 + 2.0 * np.cos(0.1 * t), 2.0 * np.sin(0.1 * t)
    f = tmp_path / "track.csv"
    f.write_text("t,x,y\n" + "\n".join(f"{a},{b},{c}" for a, b, c in zip(t, x, y)) + "\n")
    assert main(["control", "circle-test", "--track", str(f), "--differential", "0.06", "--out",
                 str(tmp_path / "o")]) == 0
    m = _metrics(tmp_path / "o")["track"]
    assert m["radius_m"] == pytest.approx(2.0) and m["turn_rate_radps"] == pytest.approx(0.1)
    assert m["effective_width_m"] == pytest.approx(0.6)


def test_width_and_guidance(tmp_path):
    assert main(["control", "width", "--out", str(tmp_path / "w")]) == 0
    m = _metrics(tmp_path / "w")["width"]
    assert m["designed_0p584_plant_0p40"]["rule_4_over_sigma_s"] == pytest.approx(6.24, abs=0.01)
    assert main(["control", "guidance", "--duration", "60", "--out", str(tmp_path / "g")]) == 0
    g = _metrics(tmp_path / "g")["guidance"]
    assert g["proportional"]["arrived"] is False and g["ground_track"]["arrived"] is True
    assert (tmp_path / "g" / "guidance.png").exists()


@pytest.mark.parametrize("argv,needle", [
    (["control", "step", "--speed", "-1"], "--speed"),
    (["control", "root-locus", "--pole", "1"], "--pole"),
    (["control", "circle-test", "--runs", "0"], "--runs"),
    (["control", "circle-test", "--track", "/nonexistent/track.csv"], "no such track file"),
    (["control", "spin"], "invalid choice"),
])
def test_bad_input_exits_2_with_one_line(argv, needle, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert needle in err and err.count("\n") == 1 and "Traceback" not in err


def test_bad_track_file(tmp_path, capsys):
    f = tmp_path / "bad.csv"
    f.write_text("t,x\n0,1\n")
    assert main(["control", "circle-test", "--track", str(f)]) == 2
    assert "missing column 'y'" in capsys.readouterr().err
