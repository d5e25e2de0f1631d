"""`roverbed run` in-process: files written, one-line errors with exit code 2."""

import json
import re

from roverbed.cli import main
from roverbed.sim.scenario import SCENARIOS_DIR

SCENARIOS = SCENARIOS_DIR


def test_run_writes_log_metrics_and_figures(tmp_path, capsys):
    out = tmp_path / "o"
    assert main(["run", str(SCENARIOS / "octagon2_roverbed.toml"), "--out", str(out), "--duration", "3"]) == 0
    for name in ("run.mcap", "metrics.json", "track.png", "velocity.png"):
        assert (out / name).stat().st_size > 0
    m = json.loads((out / "metrics.json").read_text())
    assert set(m["rovers"]) == {"1", "2"} and m["duration_s"] == 3.0 and m["seed"] == 1
    assert "crosstrack_rms_m" in m["rovers"]["1"] and "miss_distance_m" in m["fleet"]
    text = capsys.readouterr().out
    assert "octagon2_roverbed" in text and "settling band 0.01 m" in text


def test_run_bad_input_one_line(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text('[[rover]]\nstart = [1, 2, 0]\nwaypoints = [[3, 2]]\n[controller]\nkv = "x"\n')
    assert main(["run", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "controller.kv" in err[0]
    assert main(["run", str(tmp_path / "missing.toml")]) == 2
    assert main(["run", str(SCENARIOS / "line30_thesis.toml"), "--duration", "-1"]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 2
    # the override is held to the mission file's bound (1e6 s), not run for hours silently
    assert main(["run", str(SCENARIOS / "line30_thesis.toml"), "--duration", "1e9"]) == 2
    assert capsys.readouterr().err.strip().splitlines() == ["roverbed: error: --duration must be within (0, 1e+06] s, "
                                                             "got 1e+09"]


def test_same_seed_same_log_and_metrics_files(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    for d in (a, b):
        assert main(["run", str(SCENARIOS / "rendezvous_thesis.toml"), "--duration", "3", "--out", str(d)]) == 0
    assert (a / "run.mcap").read_bytes() == (b / "run.mcap").read_bytes()
    assert (a / "metrics.json").read_text() == (b / "metrics.json").read_text()


def test_run_with_noiseless_receivers_exits_zero(tmp_path, capsys):
    quiet = tmp_path / "quiet.toml"
    quiet.write_text('duration_s = 4.0\n[sensor]\nnoise_scale = 0\n[[rover]]\nstart = [4, 3, 0]\nwaypoints = [[7, 3]]\n')
    assert main(["run", str(quiet), "--out", str(tmp_path / "o")]) == 0
    assert capsys.readouterr().err == ""
    m = json.loads((tmp_path / "o" / "metrics.json").read_text())
    assert set(m["rovers"]) == {"1"}


class _Terminal:
    """A stream that says it is a terminal, keeping what is written."""

    def __init__(self, tty: bool):
        self.text, self.tty = "", tty

    def isatty(self) -> bool:
        return self.tty

    def write(self, s: str) -> None:
        self.text += s

    def flush(self) -> None:
        pass


def test_a_long_run_shows_its_progress_and_runs_exactly_as_simulate(tmp_path):
    from dataclasses import replace

    import numpy as np

    from roverbed.experiments.run import simulate_with_progress
    from roverbed.runlog import read_log
    from roverbed.sim import Scenario, simulate

    sc = replace(Scenario.load(SCENARIOS / "line30_thesis.toml"), duration_s=4.0)
    simulate(sc, tmp_path / "plain.mcap")
    for tty in (True, False):
        stream = _Terminal(tty)
        simulate_with_progress(sc, tmp_path / "shown.mcap", stream, after_s=0.0)
        if tty:   # one line updated in place, cleared at the end
            assert "\r" in stream.text and "\n" not in stream.text and stream.text.endswith("\r")
            assert "line30_thesis: " in stream.text and "of 4 s simulated (" in stream.text
        else:     # a log: a line per tenth of the duration
            lines = stream.text.splitlines()
            assert len(lines) == 10 and lines[-1].startswith("line30_thesis: 4 of 4 s simulated (100 %)")
            assert all(re.search(r", [01]/1 rovers done, \d+x real time, \d+ s$", ln) for ln in lines)
        a, b = read_log(tmp_path / "plain.mcap"), read_log(tmp_path / "shown.mcap")
        for topic in ("/rover/truth", "/rover/estimate"):
            np.testing.assert_array_equal(a.table(topic)["x"], b.table(topic)["x"])
