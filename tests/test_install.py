"""The package as a user installs it: a wheel, outside the checkout, runs the demo (the suite's one run of
it: what it writes is checked here, the README's figures tables among it)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[1]


def _run(args, **kw):
    return subprocess.run(args, capture_output=True, text=True, timeout=600, **kw)


def test_demo_runs_from_an_installed_wheel(tmp_path):
    built = _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q",
                  "-w", str(tmp_path / "dist"), str(ROOT)])
    assert built.returncode == 0, built.stderr
    wheel = next((tmp_path / "dist").glob("roverbed-*.whl"))
    site = tmp_path / "site"
    inst = _run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(site), str(wheel)])
    assert inst.returncode == 0, inst.stderr
    work = tmp_path / "elsewhere"
    work.mkdir()
    env = {**os.environ, "PYTHONPATH": str(site)}
    where = _run([sys.executable, "-c", "import roverbed; print(roverbed.__file__)"], cwd=work, env=env)
    assert Path(where.stdout.strip()).is_relative_to(site), where.stdout   # the wheel, not the checkout
    shipped = _run([sys.executable, "-c", "from roverbed.sim.scenario import shipped_scenario_names as n; "
                    "from roverbed.igps.room import shipped_room_names as r; print(len(n()), ' '.join(r()))"],
                   cwd=work, env=env)
    assert shipped.stdout.split() == [str(len(list((ROOT / "src/roverbed/data/scenarios").glob("*.toml")))),
                                      "four", "thesis"], shipped.stderr
    page = _run([sys.executable, "-c", "from roverbed.view.server import _page; print(_page()[:15])"], cwd=work,
                env=env)
    assert page.stdout.strip() == "<!doctype html>", page.stderr  # the live page ships in the wheel
    demo = _run([sys.executable, "-m", "roverbed.cli", "demo", "--out", str(work / "out")], cwd=work, env=env)
    assert demo.returncode == 0, demo.stderr[-2000:]
    assert (work / "out" / "report.html").stat().st_size > 10_000
    assert "the thesis against roverbed" in demo.stdout
    m = json.loads((work / "out" / "metrics.json").read_text())
    assert {"stationary_scatter", "distance_test", "error_budget"} <= set(m)
    for exp, metrics in m.items():
        for name, vals in metrics.items():
            assert {"thesis", "roverbed_thesis_mode", "roverbed"} <= set(vals) <= \
                {"thesis", "roverbed_thesis_mode", "roverbed", "definition", "seeds"}
            if "seeds" in vals:  # the spread over seeds 1-3: seed 1's value is this row's own figure
                spread = vals["seeds"]
                assert spread["seeds"] == [1, 2, 3], (exp, name)
                for column in ("roverbed_thesis_mode", "roverbed"):
                    s = spread[column]
                    own = vals[column]
                    assert len(s["values"]) == 3, (exp, name)
                    assert s["values"][0] == (None if own is None else pytest.approx(own)), (exp, name, column)
                    if s["median"] is not None:
                        assert s["min"] <= s["median"] <= s["max"], (exp, name, column)
            # every row with a thesis figure says how roverbed's is measured (a band, a method)
            assert vals["thesis"] is None or vals.get("definition"), (exp, name)
    assert m["error_budget"]["rss_azimuth_arcsec"]["thesis"] == 2.99
    html = (work / "out" / "report.html").read_text()
    assert html.count("data:image/png;base64,") >= 2 and "src=\"http" not in html  # self-contained
    from roverbed.experiments.beyond import BEYOND
    # seven rover experiments in two configurations, and the missions beyond the thesis
    assert len(list((work / "out" / "logs").glob("*.mcap"))) == 14 + len(BEYOND)
    # the README's figures tables (bench/readme_tables.py) hold for this fresh seed-1 demo, within their spread
    from roverbed.experiments.tables import check_tables
    assert check_tables(ROOT / "README.md", work / "out") == []
