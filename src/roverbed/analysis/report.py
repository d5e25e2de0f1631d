"""The experiment report: one self-contained HTML page (figures embedded, opens from disk) with
the table that matters — for each number the thesis reports: the thesis's value, roverbed in the
thesis's configuration, and roverbed in its own.

The comparison is data of the form ``{experiment: {metric: {"thesis": …, "roverbed_thesis_mode": …,
"roverbed": …}}}`` (``metrics.json`` of the demo); values may be numbers, strings or None. A row
may also carry ``"definition"``: how the number is measured (the band of a settling time, the
method of a lag), shown beside it.

Each row is shown in a unit chosen for its magnitude (:func:`display_row`: millimetres for lengths
under half a metre, milliseconds for times under 0.1 s, per cent for fractions — the unit is read
from the metric key's suffix, :func:`metric_unit`), roverbed's values to three significant digits,
the thesis's as it gave them.
"""

from __future__ import annotations

import base64
import html
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = ["Section", "Table", "comparison_rows", "display_row", "metric_label", "metric_unit", "render_report",
           "write_report", "COLUMNS", "LABELS"]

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
    """One experiment in the report: a title, a thesis reference, prose notes, figures (PNG paths),
    their captions (by the file's stem: what the figure shows and what to compare it with) and
    tables (the chosen inputs and how far they move the figures, sensitivities)."""

    key: str
    title: str
    reference: str = ""
    notes: str = ""
    figures: list[Path] = field(default_factory=list)
    tables: list[Table] = field(default_factory=list)
    captions: dict[str, str] = field(default_factory=dict)


LABELS = {
    "std_x_mm": "std x", "std_y_mm": "std y", "std_z_mm": "std z", "max_spread_mm": "largest spread",
    "std_x_2hz_mm": "std x at 2 Hz", "std_y_2hz_mm": "std y at 2 Hz", "std_x_10hz_mm": "std x at 10 Hz",
    "std_y_10hz_mm": "std y at 10 Hz", "mean_error_mm": "mean error", "max_error_mm": "largest error",
    "mean_error_vs_truth_mm": "mean error against the true distance", "rss_linear_mm": "RSS, linear (receiver)",
    "rss_azimuth_arcsec": "RSS, azimuth", "rss_elevation_arcsec": "RSS, elevation",
    "rss_measurement_arcsec": "RSS, measurement", "total_two_transmitters_mm": "total, two transmitters",
    "total_four_transmitters_10hz_mm": "total, four transmitters at 10 Hz",
    "lc_current_gain": "current-estimate gain Lc (position, velocity)", "thesis_eq_2_12_gain": "gain of eq. 2.12",
    "velocity_lag_s": "velocity lag", "late_period_fraction": "periods later than 1/4.8 Hz",
    "never_faster_than_5hz": "never faster than 5 Hz", "peak_velocity_error_pct": "peak velocity error",
    "rms_velocity_error_pct": "RMS velocity error", "spike_factor_5hz": "spike factor, 5 Hz receiver",
    "spike_factor_20hz": "spike factor, 20 Hz receiver",
    "peak_velocity_error_pct_5hz": "peak velocity error, 5 Hz receiver",
    "peak_velocity_error_pct_20hz": "peak velocity error, 20 Hz receiver",
    "velocity_lag_thesis_way_s": "velocity lag, the thesis's way", "inverse_width_per_m": "1/L, inverse effective width",
    "effective_width_m": "effective width L", "kv": "Kv", "kp": "Kp", "closed_loop_pole_radps": "closed-loop pole",
    "settling_time_4_over_sigma_s": "settling time, 4/σ rule", "settling_time_2pct_s": "settling time, 2 % band",
    "settling_time_5pct_s": "settling time, 5 % band", "overshoot_fraction": "overshoot",
    "settling_time_4_over_sigma_L0p4_s": "settling time at L = 0.4 m, 4/σ rule",
    "settling_time_2pct_L0p4_s": "settling time at L = 0.4 m, 2 % band", "settling_time_s": "settling time",
    "overshoot_m": "overshoot", "crosstrack_rms_m": "cross-track error, RMS", "crosstrack_max_m": "cross-track error, largest",
    "closure_error_m": "closure error", "mean_speed_mps": "mean speed", "arrival_time_s": "arrival time",
    "miss_distance_m": "miss distance", "arrival_spread_s": "arrival spread", "formation_rms_m": "formation error, RMS",
    "formation_max_m": "formation error, largest", "final_spread_m": "final spread", "gathered_s": "gathered after",
    "altitude_settling_time_s": "altitude settling time", "altitude_rms_m": "altitude error, RMS",
    "min_separation_m": "closest approach", "collisions": "collisions",
}
"""How the report names each metric key of the comparison (the key itself is in ``metrics.json``)."""

_UNIT_TOKENS = {"mm": "mm", "m": "m", "s": "s", "pct": "%", "arcsec": "arcsec", "mps": "m/s", "radps": "rad/s",
                "fraction": "fraction", "deg": "°", "hz": "Hz"}


def metric_unit(key: str) -> str:
    """The unit a metric key states (its last unit token: ``std_x_2hz_mm`` → mm,
    ``peak_velocity_error_pct_5hz`` → %, ``inverse_width_per_m`` → 1/m); "" for none."""
    tokens = key.split("_")
    for k in range(len(tokens) - 1, -1, -1):
        if tokens[k] == "m" and k > 0 and tokens[k - 1] == "per":
            return "1/m"
        if tokens[k] in _UNIT_TOKENS:
            return _UNIT_TOKENS[tokens[k]]
    return ""


def metric_label(key: str) -> str:
    """A reader's name for a metric key: :data:`LABELS`, else the key without its unit, in words."""
    if key in LABELS:
        return LABELS[key]
    unit = metric_unit(key)
    tokens = key.split("_")
    if unit and tokens[-1] in _UNIT_TOKENS:
        tokens = tokens[:-2] if unit == "1/m" else tokens[:-1]
    return " ".join(tokens) or key


def _numbers(v: Any) -> list[float]:
    if isinstance(v, bool) or v is None or isinstance(v, str):
        return []
    if isinstance(v, (int, float)):
        return [float(v)] if math.isfinite(v) else []
    if isinstance(v, (list, tuple)):
        return [x for e in v for x in _numbers(e)]
    return []


def _display_unit(unit: str, values: list) -> tuple[str, float]:
    """(unit shown, factor) for a row of ``values`` in ``unit``: millimetres for lengths under
    0.5 m, milliseconds for times under 0.1 s, per cent for fractions; a row that quotes text (a
    thesis's "0.2–0.3") keeps its unit."""
    nums = [abs(x) for v in values for x in _numbers(v)]
    quoted = any(isinstance(v, str) for v in values)
    if unit == "fraction":
        return "%", 100.0
    if quoted or not nums:
        return unit, 1.0
    if unit == "m" and max(nums) < 0.5:
        return "mm", 1000.0
    if unit == "s" and max(nums) < 0.1:
        return "ms", 1000.0
    return unit, 1.0


def _sig(x: float, digits: int) -> str:
    """``x`` in fixed point to ``digits`` significant digits (never an exponent)."""
    if x == 0:
        return "0"
    if abs(x) >= 10 ** (digits - 1):  # the integer digits all stay: 1234, not 1230
        return f"{x:.0f}".replace("-", "−")
    r = float(f"{x:.{digits - 1}e}")  # rounded first: 9.996 is 10.0, not 10.00
    return f"{r:.{max(0, digits - 1 - math.floor(math.log10(abs(r))))}f}".replace("-", "−")


def _fmt(v: Any, factor: float = 1.0, digits: int = 3, quoted: bool = False) -> str:
    """A value as shown: numbers times ``factor`` to ``digits`` significant digits (a quoted
    number, the thesis's, as it was given: up to four, no trailing zeros), booleans yes/no,
    None/NaN a dash, lists joined."""
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int) and factor == 1.0:
        return str(v).replace("-", "−")
    if isinstance(v, (int, float)):
        if not math.isfinite(v):
            return "–"
        x = float(v) * factor
        if quoted:
            text = _sig(x, 4)
            return text.rstrip("0").rstrip(".") if "." in text else text
        return _sig(x, digits)
    if isinstance(v, (list, tuple)):
        return ", ".join(_fmt(x, factor, digits, quoted) for x in v)
    return str(v)


def display_row(key: str, vals: Mapping[str, Any]) -> tuple[str, str, tuple[str, ...]]:
    """(label, unit, cells) of one comparison row: the unit chosen for the row's magnitude, the
    thesis's value as it gave it, roverbed's to three significant digits in that unit."""
    unit, factor = _display_unit(metric_unit(key), [vals.get(c) for c in COLUMNS])
    cells = tuple(_fmt(vals.get(c), factor, quoted=(c == "thesis")) for c in COLUMNS)
    return metric_label(key), unit, cells


def comparison_rows(comparison: Mapping[str, Mapping[str, Mapping[str, Any]]]) -> list[tuple[str, ...]]:
    """Rows (experiment, metric key, unit, thesis, roverbed in thesis mode, roverbed) as display
    strings, in the units and precision of the report."""
    rows = []
    for exp, metrics in comparison.items():
        for name, vals in metrics.items():
            _, unit, cells = display_row(name, vals)
            rows.append((exp, name, unit) + cells)
    return rows


def _caption(path: Path, captions: Mapping[str, str]) -> str:
    return captions.get(Path(path).stem) or Path(path).stem.replace("_", " ")


def _img(path: Path, number: int, caption: str) -> str:
    data = base64.b64encode(Path(path).read_bytes()).decode("ascii")
    return (f'<figure id="fig{number}"><img alt="{html.escape(caption)}" src="data:image/png;base64,{data}">'
            f"<figcaption><b>Figure {number}.</b> {html.escape(caption)}</figcaption></figure>")


_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;color:#222}
h1{margin-bottom:.2em} .sub{color:#666;margin-top:0}
table{border-collapse:collapse;width:100%;font-size:14px;margin:1em 0}
th,td{border-bottom:1px solid #ddd;padding:3px 8px;text-align:left;vertical-align:top}
th{background:#f4f4f4;position:sticky;top:0} th.num{text-align:right} td.num{font-variant-numeric:tabular-nums;text-align:right;white-space:nowrap}
td.unit{color:#555;white-space:nowrap} td.def{color:#666;font-size:12px}
tr.group th{background:#e9eef5;position:static;border-top:2px solid #9ab;font-weight:600}
tr.group th a{color:inherit;text-decoration:none} tr.group .ref{font-weight:normal}
figure{display:block;margin:1.2em 0;max-width:100%} img{max-width:min(100%,820px);border:1px solid #eee}
figcaption{font-size:13px;color:#444;max-width:800px} section{margin-top:2.5em} .ref{color:#666;font-size:14px}
"""

_COMPARISON_HEAD = ("<tr><th>metric</th><th>unit</th>" + "".join(f"<th class='num'>{html.escape(_HEAD[c])}</th>" for c in COLUMNS)
                    + "<th>measured as</th></tr>")


def _comparison_row(key: str, vals: Mapping[str, Any]) -> str:
    label, unit, cells = display_row(key, vals)
    return (f"<tr data-key='{html.escape(key)}' data-unit='{html.escape(unit)}'><td title='{html.escape(key)}'>"
            f"{html.escape(label)}</td><td class='unit'>{html.escape(unit)}</td>"
            + "".join(f"<td class='num'>{html.escape(v)}</td>" for v in cells)
            + f"<td class='def'>{html.escape(vals.get('definition') or '')}</td></tr>")


def render_report(title: str, comparison: Mapping[str, Mapping[str, Mapping[str, Any]]],
                  sections: Sequence[Section], *, subtitle: str = "", footer: str = "",
                  groups: Mapping[str, str] | None = None) -> str:
    """The report as HTML text: the comparison, grouped by experiment (``groups`` names each
    experiment key; else its section's title, else the key), every value in its row's unit; then a
    section per experiment with its figures, numbered and captioned, and its tables."""
    titles = {s.key: (s.title + (f" — {s.reference}" if s.reference else "")) for s in sections}
    titles.update(groups or {})
    anchors = {s.key for s in sections}
    out = [f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
           f"<style>{_CSS}</style></head><body>", f"<h1>{html.escape(title)}</h1>"]
    if subtitle:
        out.append(f"<p class='sub'>{html.escape(subtitle)}</p>")
    out.append("<h2>The thesis against roverbed</h2><p class='ref'>The thesis's values as it gives them; roverbed's "
               "to three significant digits, in the unit of the row. A dash: not reported, or not defined for "
               "that configuration (a settling time that never came, a figure of the other mode).</p>")
    out.append("<table class='summary'>" + _COMPARISON_HEAD)
    for exp, metrics in comparison.items():
        name = html.escape(titles.get(exp, exp))
        head = f"<a href='#{html.escape(exp)}'>{name}</a>" if exp in anchors else name
        out.append(f"<tr class='group' data-experiment='{html.escape(exp)}'><th colspan='{len(COLUMNS) + 3}'>"
                   f"{head}</th></tr>")
        out.extend(_comparison_row(key, vals) for key, vals in metrics.items())
    out.append("</table>")
    number = 0
    for s in sections:
        out.append(f"<section id='{html.escape(s.key)}'><h2>{html.escape(s.title)}</h2>")
        if s.reference:
            out.append(f"<p class='ref'>{html.escape(s.reference)}</p>")
        if s.notes:
            out.append("".join(f"<p>{html.escape(p)}</p>" for p in s.notes.split("\n\n")))
        for f in s.figures:
            if Path(f).exists():
                number += 1
                out.append(_img(f, number, _caption(f, s.captions)))
        if s.key in comparison:
            out.append("<table>" + _COMPARISON_HEAD)
            out.extend(_comparison_row(key, vals) for key, vals in comparison[s.key].items())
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
