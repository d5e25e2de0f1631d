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
