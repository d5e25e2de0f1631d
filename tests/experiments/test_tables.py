"""The README's generated tables: written from demo output, read back, and found out when a fresh
demo disagrees beyond what they state."""

import json

import pytest

from roverbed.experiments import tables


@pytest.fixture
def one_table(monkeypatch):
    monkeypatch.setattr(tables, "TABLES", {"t": {"header": ("a", "b"), "rows": [
        ("x", "{metrics|e/v:.2f} m, {metrics|e/w:*100.1f} %"),
        ("y", "{metrics|e/s:.2f~} s ({details|who:s})")]}})


def _demo(path, v, w, s, who="seed"):
    path.mkdir()
    (path / "metrics.json").write_text(json.dumps({"e": {"v": v, "w": w, "s": s}}))
    (path / "details.json").write_text(json.dumps({"who": who}))
    return path


def _readme(tmp_path):
    p = tmp_path / "README.md"
    p.write_text("text\n<!-- figures:t -->\nold\n<!-- /figures:t -->\nmore\n")
    return p


def test_spread_cells_show_median_min_max_and_the_others_the_first_demo(tmp_path, one_table):
    demos = [_demo(tmp_path / f"d{i}", 1.234 + i, 0.0671, s) for i, s in enumerate((4.0, 3.0, 5.5))]
    readme = _readme(tmp_path)
    assert tables.write_tables(readme, demos) == ["t"]
    text = readme.read_text()
    assert "| x | 1.23 m, 6.7 % |" in text and "| y | 4.00 [3.00, 5.50] s (seed) |" in text
    assert text.startswith("text\n<!-- figures:t -->\n|") and text.endswith("<!-- /figures:t -->\nmore\n")


def test_check_passes_inside_the_spread_and_the_rounding_and_fails_outside(tmp_path, one_table):
    readme = _readme(tmp_path)
    tables.write_tables(readme, [_demo(tmp_path / "a", 1.234, 0.0671, 4.0), _demo(tmp_path / "b", 1.3, 0.07, 5.5)])
    # inside [4.00, 5.50] and within half a unit of 1.23 and 6.7 %
    assert tables.check_tables(readme, _demo(tmp_path / "ok", 1.2349, 0.06749, 5.504)) == []
    bad = tables.check_tables(readme, _demo(tmp_path / "bad", 1.236, 0.0671, 5.6, who="other"))
    assert len(bad) == 3 and any("e/v" in b for b in bad) and any("e/s" in b for b in bad) \
        and any("who" in b for b in bad)


def test_check_reports_a_hand_edited_cell_that_no_longer_reads_as_its_template(tmp_path, one_table):
    readme = _readme(tmp_path)
    demo = _demo(tmp_path / "a", 1.234, 0.0671, 4.0)
    tables.write_tables(readme, [demo])
    readme.write_text(readme.read_text().replace("1.23 m", "about 1.2 m"))
    assert any("does not read as" in p for p in tables.check_tables(readme, demo))


def test_nan_is_written_and_checked_as_nan(tmp_path, one_table):
    readme = _readme(tmp_path)
    tables.write_tables(readme, [_demo(tmp_path / "a", None, 0.0671, 4.0)])
    assert "| x | NaN m, 6.7 % |" in readme.read_text()
    assert tables.check_tables(readme, _demo(tmp_path / "b", None, 0.0671, 4.0)) == []
    assert tables.check_tables(readme, _demo(tmp_path / "c", 1.0, 0.0671, 4.0)) != []
