"""The experiment report: one self-contained HTML page (figures embedded, opens from disk) with
the table that matters — for each number the thesis reports: the thesis's value, roverbed in the
thesis's configuration, and roverbed in its own.

The comparison is data of the form ``{experiment: {metric: {"thesis": …, "roverbed_thesis_mode": …,
"roverbed": …}}}`` (``metrics.json`` of the demo); values may be numbers, strings or None. A row
may also carry ``"definition"``: how the number is measured (the band of a settling time, the
method of a lag), shown beside it.
"""

from __future__ import annotations

import base64
import html
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = ["Section", "Table", "comparison_rows", "render_report", "write_report", "COLUMNS"]

COLUMNS = ("thesis", "roverbed_thesis_mode", "roverbed")
_HEAD = {"thesis": "thesis", "roverbed_thesis_mode": "roverbed, thesis configuration", "roverbed": "roverbed"}


@dataclass
class Table:
    """A table of a section: a title, column names and rows of values (numbers, strings, None)."""

    title: str
    header: tuple[str, ...]
    rows: list[tuple]


@dataclass
class Section:
    """One experiment in the report: a title, a thesis reference, prose notes, figures (PNG paths)
    and tables (the chosen inputs and how far they move the figures, sensitivities)."""

    key: str
    title: str
    reference: str = ""
    notes: str = ""
    figures: list[Path] = field(default_factory=list)
    tables: list[Table] = field(default_factory=list)


def _fmt(v: Any) -> str:
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, (int, float)):
        if isinstance(v, float) and not math.isfinite(v):
            return "–"
        a = abs(v)
        if a != 0 and (a >= 1e5 or a < 1e-3):
            return f"{v:.3e}"
        return f"{v:.4g}"
    if isinstance(v, (list, tuple)):
        return ", ".join(_fmt(x) for x in v)
    return str(v)


def comparison_rows(comparison: Mapping[str, Mapping[str, Mapping[str, Any]]]) -> list[tuple[str, str, str, str, str]]:
    """Rows (experiment, metric, thesis, roverbed in thesis mode, roverbed) as display strings."""
    rows = []
    for exp, metrics in comparison.items():
        for name, vals in metrics.items():
            rows.append((exp, name) + tuple(_fmt(vals.get(c)) for c in COLUMNS))
    return rows


def _definitions(comparison) -> list[str]:
    return [vals.get("definition") or "" for metrics in comparison.values() for vals in metrics.values()]


def _img(path: Path) -> str:
    data = base64.b64encode(Path(path).read_bytes()).decode("ascii")
    return (f'<figure><img alt="{html.escape(Path(path).stem)}" src="data:image/png;base64,{data}">'
            f"<figcaption>{html.escape(Path(path).stem.replace('_', ' '))}</figcaption></figure>")


_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;color:#222}
h1{margin-bottom:.2em} .sub{color:#666;margin-top:0}
table{border-collapse:collapse;width:100%;font-size:14px;margin:1em 0}
th,td{border-bottom:1px solid #ddd;padding:4px 8px;text-align:left;vertical-align:top}
th{background:#f4f4f4;position:sticky;top:0} td.num{font-variant-numeric:tabular-nums}
tr.exp td{border-top:2px solid #bbb}
figure{display:inline-block;margin:.5em;max-width:100%} img{max-width:100%;border:1px solid #eee}
figcaption{font-size:12px;color:#666} section{margin-top:2.5em} .ref{color:#666;font-size:14px}
"""


def render_report(title: str, comparison: Mapping[str, Mapping[str, Mapping[str, Any]]],
                  sections: Sequence[Section], *, subtitle: str = "", footer: str = "") -> str:
    """The report as HTML text."""
    out = [f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
           f"<style>{_CSS}</style></head><body>", f"<h1>{html.escape(title)}</h1>"]
    if subtitle:
        out.append(f"<p class='sub'>{html.escape(subtitle)}</p>")
    out.append("<h2>The thesis against roverbed</h2><table><tr><th>experiment</th><th>metric</th>"
               "<th>measured as</th>" + "".join(f"<th>{html.escape(_HEAD[c])}</th>" for c in COLUMNS) + "</tr>")
    last = None
    for (exp, name, *vals), d in zip(comparison_rows(comparison), _definitions(comparison)):
        cls = " class='exp'" if exp != last else ""
        out.append(f"<tr{cls}><td>{html.escape(exp if exp != last else '')}</td><td>{html.escape(name)}</td>"
                   f"<td>{html.escape(d)}</td>" + "".join(f"<td class='num'>{html.escape(v)}</td>" for v in vals)
                   + "</tr>")
        last = exp
    out.append("</table>")
    for s in sections:
        out.append(f"<section id='{html.escape(s.key)}'><h2>{html.escape(s.title)}</h2>")
        if s.reference:
            out.append(f"<p class='ref'>{html.escape(s.reference)}</p>")
        if s.notes:
            out.append("".join(f"<p>{html.escape(p)}</p>" for p in s.notes.split("\n\n")))
        out.extend(_img(f) for f in s.figures if Path(f).exists())
        if s.key in comparison:
            out.append("<table><tr><th>metric</th><th>measured as</th>"
                       + "".join(f"<th>{html.escape(_HEAD[c])}</th>" for c in COLUMNS) + "</tr>")
            for name, vals in comparison[s.key].items():
                out.append(f"<tr><td>{html.escape(name)}</td><td>{html.escape(vals.get('definition') or '')}</td>"
                           + "".join(f"<td class='num'>{html.escape(_fmt(vals.get(c)))}</td>" for c in COLUMNS)
                           + "</tr>")
            out.append("</table>")
        for t in s.tables:
            out.append(f"<h3>{html.escape(t.title)}</h3><table><tr>"
                       + "".join(f"<th>{html.escape(h)}</th>" for h in t.header) + "</tr>")
            for row in t.rows:
                out.append("<tr>" + "".join(f"<td class='num'>{html.escape(_fmt(v))}</td>" for v in row) + "</tr>")
            out.append("</table>")
        out.append("</section>")
    if footer:
        out.append(f"<hr><p class='sub'>{html.escape(footer)}</p>")
    out.append("</body></html>")
    return "\n".join(out)


def write_report(path: str | Path, *args, **kwargs) -> Path:
    path = Path(path)
    path.write_text(render_report(*args, **kwargs), encoding="utf-8")
    return path
