import math
import re
from html.parser import HTMLParser

import pytest

from roverbed.analysis.report import Section, comparison_rows, display_row, metric_unit, render_report


def test_rows_and_html_escape(tmp_path):
    png = tmp_path / "a_figure.png"
    png.write_bytes(b"\x89PNG\r\n\x1a\nfake")
    comp = {"octagon": {"closure_error_m": {"thesis": None, "roverbed_thesis_mode": 0.0123, "roverbed": 0.004},
                        "note<>": {"thesis": "about 4", "roverbed_thesis_mode": 4.0, "roverbed": float("nan")}}}
    rows = comparison_rows(comp)
    # 0.0123 m and 0.004 m are millimetre figures: shown in mm, three significant digits
    assert rows == [("octagon", "closure_error_m", "mm", "–", "12.3", "4.00"),
                    ("octagon", "note<>", "", "about 4", "4.00", "–")]
    html = render_report("T & co", comp, [Section("octagon", "Octagon", "Fig. 3-7", "one\n\ntwo", [png],
                                                  captions={"a_figure": "The path <b>; compare Figure 3-7"})])
    assert "T &amp; co" in html and "note&lt;&gt;" in html and "<p>one</p><p>two</p>" in html
    assert "data:image/png;base64,iVBORw0KGgpmYWtl" in html
    assert "<b>Figure 1.</b> The path &lt;b&gt;; compare Figure 3-7</figcaption>" in html   # the caption, not the file


def test_a_rows_definition_and_a_sections_tables_are_shown_escaped():
    from roverbed.analysis.report import Table

    comp = {"line45": {"settling_time_s": {"thesis": 4.1, "roverbed_thesis_mode": 4.07, "roverbed": 3.17,
                                           "definition": "last outside ±1 cm <band>"}}}
    table = Table("Settling by band", ("band", "s"), [("±2 cm", 1.96), ("2 %", float("nan"))])
    html = render_report("T", comp, [Section("line45", "Line", tables=[table])])
    assert html.count("last outside ±1 cm &lt;band&gt;") == 2      # the main table and the section's
    assert "<h3>Settling by band</h3>" in html and "<td class='num'>1.96</td>" in html
    assert "<td class='num'>–</td>" in html                        # NaN shown as a dash
    assert comparison_rows(comp) == [("line45", "settling_time_s", "s", "4.1", "4.07", "3.17")]


@pytest.mark.parametrize("key, unit", [("std_x_2hz_mm", "mm"), ("peak_velocity_error_pct_5hz", "%"),
                                       ("inverse_width_per_m", "1/m"), ("settling_time_4_over_sigma_L0p4_s", "s"),
                                       ("mean_speed_mps", "m/s"), ("rss_azimuth_arcsec", "arcsec"),
                                       ("never_faster_than_5hz", ""), ("kv", "")])
def test_the_unit_is_read_from_the_keys_last_unit_token(key, unit):
    assert metric_unit(key) == unit


def test_a_rows_unit_follows_its_magnitude_and_every_cell_has_three_significant_digits():
    # the case of the old report: 4.760e-04 m beside 0.002284 m
    assert display_row("overshoot_m", {"thesis": None, "roverbed_thesis_mode": 4.760e-4, "roverbed": 0.002284}) == \
        ("overshoot", "mm", ("–", "0.476", "2.28"))
    assert display_row("arrival_spread_s", {"roverbed": 0.03696})[1:] == ("ms", ("–", "–", "37.0"))
    assert display_row("late_period_fraction", {"thesis": 0.07, "roverbed_thesis_mode": 0.06733})[1:] == \
        ("%", ("7", "6.73", "–"))
    # a row quoting the thesis's text keeps its unit (the text is in it); large and negative numbers
    assert display_row("velocity_lag_s", {"thesis": "0.2–0.3", "roverbed": 0.1301})[1:] == \
        ("s", ("0.2–0.3", "–", "0.130"))
    assert display_row("effective_width_m", {"thesis": 0.58, "roverbed": 0.59644})[1:] == ("m", ("0.58", "–", "0.596"))
    assert display_row("arrival_time_s", {"roverbed": 1234.56})[2][2] == "1235"
    assert display_row("closed_loop_pole_radps", {"roverbed": -0.99996})[2][2] == "−1.00"


class _Summary(HTMLParser):
    """The opening table's rows: (experiment group, key, unit, cells)."""

    def __init__(self):
        super().__init__()
        self.rows, self.groups, self._row, self._cell, self._in, self._done = [], [], None, None, False, False

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "table" and "summary" in (a.get("class") or "") and not self._done:
            self._in = True
        elif self._in and tag == "tr" and "data-experiment" in a:
            self.groups.append(a["data-experiment"])
        elif self._in and tag == "tr" and "data-key" in a:
            self._row = [self.groups[-1], a["data-key"], a["data-unit"], []]
        elif self._row is not None and tag == "td" and a.get("class") == "num":
            self._cell = ""

    def handle_data(self, data):
        if self._cell is not None:
            self._cell += data

    def handle_endtag(self, tag):
        if tag == "td" and self._cell is not None:
            self._row[3].append(self._cell)
            self._cell = None
        elif tag == "tr" and self._row is not None:
            self.rows.append(tuple(self._row))
            self._row = None
        elif tag == "table" and self._in:
            self._in, self._done = False, True


_SI = {"mm": 1e-3, "ms": 1e-3, "%": 1e-2}  # of the unit shown; m, s, a fraction: 1


def test_summary_cells_read_back_as_the_comparisons_values_in_their_units():
    """Every number of the opening table, parsed and scaled back by its unit, is the comparison's
    value to the three significant digits shown; rows come grouped under their experiment."""
    comp = {
        "stationary_scatter": {"std_x_mm": {"thesis": 0.5848, "roverbed_thesis_mode": 0.55571, "roverbed": 0.55571}},
        "octagon": {"overshoot_m": {"thesis": None, "roverbed_thesis_mode": 0.086581, "roverbed": 2.4251e-4},
                    "closure_error_m": {"thesis": 0, "roverbed_thesis_mode": 0.16083, "roverbed": 0.0029470},
                    "arrival_time_s": {"thesis": None, "roverbed_thesis_mode": 96.431, "roverbed": 91.262}},
        "loop_periods": {"late_period_fraction": {"thesis": 0.07, "roverbed_thesis_mode": 0.067333, "roverbed": None}},
        "rendezvous_timed": {"arrival_spread_s": {"thesis": None, "roverbed_thesis_mode": None, "roverbed": 0.036962}},
    }
    p = _Summary()
    p.feed(render_report("T", comp, [], groups={"octagon": "Octagon — thesis Figure 3-7"}))
    assert p.groups == list(comp)
    assert [(g, k) for g, k, _, _ in p.rows] == [(e, k) for e, m in comp.items() for k in m]
    seen_units = set()
    for exp, key, unit, cells in p.rows:
        seen_units.add(unit)
        assert len(cells) == 3
        for col, text in zip(("thesis", "roverbed_thesis_mode", "roverbed"), cells):
            true = comp[exp][key][col]
            if true is None:
                assert text == "–"
                continue
            assert not re.search("[eE]", text), text            # never an exponent
            shown = float(text.replace("−", "-")) * _SI.get(unit, 1.0) / _SI.get(metric_unit(key), 1.0)
            if col != "thesis" and true != 0:
                assert len(re.sub(r"^0+", "", text.replace(".", "").lstrip("−"))) == 3, text   # significant digits
                assert shown == pytest.approx(true, rel=5e-3), (key, col, text)
            else:
                assert shown == pytest.approx(true, rel=1e-3, abs=1e-12)
    assert seen_units == {"mm", "s", "%", "ms"}
    assert not any(math.isnan(float(c.replace("−", "-"))) for *_, cells in p.rows for c in cells if c != "–")
