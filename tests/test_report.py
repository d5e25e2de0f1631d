from roverbed.analysis.report import Section, comparison_rows, render_report


def test_rows_and_html_escape(tmp_path):
    png = tmp_path / "a_figure.png"
    png.write_bytes(b"\x89PNG\r\n\x1a\nfake")
    comp = {"octagon": {"closure_error_m": {"thesis": None, "roverbed_thesis_mode": 0.0123, "roverbed": 0.004},
                        "note<>": {"thesis": "about 4", "roverbed_thesis_mode": 4.0, "roverbed": float("nan")}}}
    rows = comparison_rows(comp)
    assert rows == [("octagon", "closure_error_m", "–", "0.0123", "0.004"),
                    ("octagon", "note<>", "about 4", "4", "–")]
    html = render_report("T & co", comp, [Section("octagon", "Octagon", "Fig. 3-7", "one\n\ntwo", [png])])
    assert "T &amp; co" in html and "note&lt;&gt;" in html and "<p>one</p><p>two</p>" in html
    assert "data:image/png;base64,iVBORw0KGgpmYWtl" in html


def test_a_rows_definition_and_a_sections_tables_are_shown_escaped():
    from roverbed.analysis.report import Table

    comp = {"line45": {"settling_time_s": {"thesis": 4.1, "roverbed_thesis_mode": 4.07, "roverbed": 3.17,
                                           "definition": "last outside ±1 cm <band>"}}}
    table = Table("Settling by band", ("band", "s"), [("±2 cm", 1.96), ("2 %", float("nan"))])
    html = render_report("T", comp, [Section("line45", "Line", tables=[table])])
    assert html.count("last outside ±1 cm &lt;band&gt;") == 2      # the main table and the section's
    assert "<h3>Settling by band</h3>" in html and "<td class='num'>1.96</td>" in html
    assert "<td class='num'>–</td>" in html                        # NaN shown as a dash
    assert comparison_rows(comp) == [("line45", "settling_time_s", "4.1", "4.07", "3.17")]
