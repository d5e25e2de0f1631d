"""`roverbed report` from run logs: built from the log alone, truncated logs, reruns."""

import json
from pathlib import Path

import numpy as np
import pytest

from roverbed.cli import main
from roverbed.runlog import RunLogWriter, read_log
from roverbed.sim.scenario import SCENARIOS_DIR

SCENARIOS = SCENARIOS_DIR


def _run(tmp_path, name, duration="20"):
    out = tmp_path / name
    assert main(["run", str(SCENARIOS / f"{name}.toml"), "--duration", duration, "--out", str(out)]) == 0
    return out / "run.mcap"


def _rewrite(src: Path, dst: Path, shift_x: float) -> None:
    """Copy a log, moving every true x position by shift_x: the report must follow the log."""
    log = read_log(src)
    order = []
    for topic, msgs in log.messages.items():
        order += [(m["t"], k, topic, m) for k, m in enumerate(msgs)]
    order.sort(key=lambda r: (r[0], r[2], r[1]))
    with RunLogWriter(dst, metadata=log.metadata) as w:
        for t, _, topic, m in order:
            fields = {k: v for k, v in m.items() if k != "t"}
            if topic == "/rover/truth":
                fields["x"] = (np.asarray(fields["x"], dtype=float) + shift_x).tolist()
            w.write(topic, t, **fields)


def test_report_builds_from_a_small_run_and_follows_the_log(tmp_path, capsys):
    thesis = _run(tmp_path, "line30_thesis")
    roverbed = _run(tmp_path, "line30_roverbed")
    out = tmp_path / "rep"
    assert main(["report", str(thesis), str(roverbed), "--out", str(out)]) == 0
    comp = json.loads((out / "metrics.json").read_text())["line30"]
    run_m = json.loads((tmp_path / "line30_roverbed" / "metrics.json").read_text())["rovers"]["1"]
    assert comp["closure_error_m"]["roverbed"] == pytest.approx(run_m["closure_error_m"])
    assert comp["settling_time_s"]["thesis"] == 4.0
    assert comp["settling_time_s"]["roverbed_thesis_mode"] is not None
    html = (out / "report.html").read_text()
    assert "Line transient, 30° offset" in html and html.count("data:image/png;base64,") == 6  # track, cross-track, velocity of each log
    # captions say what a figure shows and what to compare it with, not its file's name
    import re
    captions = re.findall(r"<figcaption><b>Figure (\d+)\.</b> ([^<]*)</figcaption>", html)
    assert [int(n) for n, _ in captions] == [1, 2, 3, 4, 5, 6]
    assert all("line30_" not in c and "Compare" in c for _, c in captions), captions
    assert sum("thesis Figure 3-3" in c for _, c in captions) == 2 and sum("Figure 3-4" in c for _, c in captions) == 2
    # every metric comes from the log: move the recorded truth 0.25 m along x and the closure moves
    moved = tmp_path / "moved" / "line30_roverbed.mcap"
    moved.parent.mkdir()
    _rewrite(roverbed, moved, 0.25)
    out2 = tmp_path / "rep2"
    assert main(["report", str(moved), "--out", str(out2)]) == 0
    comp2 = json.loads((out2 / "metrics.json").read_text())["line30"]
    log = read_log(roverbed)
    plan = log.messages["/rover/plan"][0]
    final = np.asarray(plan["waypoints"], dtype=float)[0, int(plan["count"][0]) - 1]
    truth = log.table("/rover/truth", ["x", "y"])
    last = np.array([truth["x"][-1, 0] + 0.25, truth["y"][-1, 0]])
    assert comp2["closure_error_m"]["roverbed"] == pytest.approx(np.linalg.norm(last - final), abs=1e-6)


def test_report_reads_a_truncated_log(tmp_path, capsys):
    log = _run(tmp_path, "octagon_roverbed", duration="40")
    data = log.read_bytes()
    cut = tmp_path / "cut" / "octagon_roverbed.mcap"
    cut.parent.mkdir()
    cut.write_bytes(data[: len(data) * 2 // 3])
    out = tmp_path / "rep"
    assert main(["report", str(cut), "--out", str(out)]) == 0
    assert "cut short" in capsys.readouterr().out
    comp = json.loads((out / "metrics.json").read_text())["octagon"]
    assert comp["mean_speed_mps"]["roverbed"] == pytest.approx(0.25, rel=0.05)


def test_rerun_same_seed_same_report_metrics(tmp_path):
    outs = []
    for k in range(2):
        d = tmp_path / f"r{k}"
        d.mkdir()
        log = _run(d, "rendezvous_thesis", duration="15")
        assert main(["report", str(log), "--out", str(d / "rep")]) == 0
        outs.append((d / "rep" / "metrics.json").read_text())
    assert outs[0] == outs[1]


def test_report_errors(tmp_path, capsys):
    assert main(["report", str(tmp_path / "none.mcap")]) == 2
    assert "no such run log" in capsys.readouterr().err


def test_rendezvous_metrics_only_where_the_mission_is_a_rendezvous(tmp_path, capsys):
    """Two rovers on one octagon are no rendezvous: no miss distance, neither in the run's summary
    nor in the report; the thesis's rendezvous (``rendezvous = true``) has both."""
    follow = _run(tmp_path, "octagon2_thesis", duration="8")
    meet = _run(tmp_path, "rendezvous_thesis", duration="8")
    printed = capsys.readouterr().out
    assert printed.count("rendezvous: miss_distance_m") == 1      # the rendezvous's summary alone
    for log, expected in ((follow, False), (meet, True)):
        out = tmp_path / f"rep_{log.parent.name}"
        assert main(["report", str(log), "--out", str(out)]) == 0
        comp = json.loads((out / "metrics.json").read_text())
        rows = next(iter(comp.values()))
        assert ("miss_distance_m" in rows, "arrival_spread_s" in rows) == (expected, expected)
        html = (out / "report.html").read_text()
        assert ("miss distance" in html) == expected
        _summary_reads_back_as(html, comp)


_SI = {"mm": 1e-3, "ms": 1e-3, "%": 1e-2, "m": 1.0, "s": 1.0, "m/s": 1.0}


def _summary_reads_back_as(html, comp):
    """Every cell of the report's opening table, scaled back by its row's unit, is metrics.json's
    value to the three significant digits shown."""
    import re

    from roverbed.analysis.report import metric_unit

    summary = html[html.index("<table class='summary'>"):]
    summary = summary[:summary.index("</table>")]
    rows = re.findall(r"<tr data-key='([^']+)' data-unit='([^']*)'>(.*?)</tr>", summary)
    assert len(rows) == sum(len(m) for m in comp.values()) > 0
    (exp, metrics), = comp.items()
    for key, unit, cells in rows:
        shown = re.findall(r"<td class='num'>([^<]*)</td>", cells)
        for col, text in zip(("thesis", "roverbed_thesis_mode", "roverbed"), shown):
            true = metrics[key][col]
            if true is None or isinstance(true, str):
                assert text == ("–" if true is None else true)
                continue
            assert "e" not in text
            value = float(text.replace("−", "-")) * _SI[unit] / _SI[metric_unit(key)]
            if col != "thesis" and true != 0 and abs(true) * _SI[metric_unit(key)] / _SI[unit] < 100:
                assert len(re.sub(r"^0+", "", text.replace(".", "").lstrip("−"))) == 3, text
            assert value == pytest.approx(true, rel=5e-3, abs=1e-12), (key, col, text)
