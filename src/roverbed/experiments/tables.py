"""The README's figures tables, written from the demo's output rather than typed.

Each table is a list of rows whose cells are templates: literal text with placeholders
``{SOURCE|KEY/KEY/…:FORMAT}`` — ``SOURCE`` a JSON file of a demo's output directory (``metrics``
for ``metrics.json``, ``details`` for ``details.json``, ``velocity_delay`` for
``velocity_delay/metrics.json`` …), the keys a path into it, ``FORMAT`` a format spec, optionally
preceded by ``*100`` (a fraction shown in per cent) and followed by ``~`` (a spread). Given the
output of several demos (one per seed, the first seed 1), a ``~`` cell shows ``median [min, max]``
over them, any other cell the first demo's value. NaN is written ``NaN``.

:func:`write_tables` replaces the text between ``<!-- figures:NAME -->`` and
``<!-- /figures:NAME -->`` in a README by the table ``NAME``; :func:`check_tables` reads those
tables back and returns the cells where a fresh demo's value lies outside what the README states —
beyond its spread, or beyond the rounding of a single value.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

__all__ = ["TABLES", "render_table", "write_tables", "check_tables"]

_PLACE = re.compile(r"\{([a-z_]+)\|([^{}|]+?):(\*100)?([^{}~]*)(~?)\}")
_NUM = r"-?\d+(?:\.\d+)?"
_CELL = rf"(NaN|{_NUM}(?: \[{_NUM}, {_NUM}\])?)"

_SEEDS = "seeds 1–3"

TABLES: dict[str, dict] = {
    "sensor": {
        "header": ("figure", "thesis", "roverbed"),
        "rows": [
            ("stationary scatter at 5 Hz at (15, 1.5, 0.4), std x / y", "0.585 / 0.125 mm",
             "{metrics|stationary_scatter/std_x_mm/roverbed:.3f} / {metrics|stationary_scatter/std_y_mm/roverbed:.3f} mm"),
            ("at 2 Hz / 10 Hz, std x", "0.536 / 0.565 mm",
             "{metrics|stationary_scatter/std_x_2hz_mm/roverbed:.3f} / "
             "{metrics|stationary_scatter/std_x_10hz_mm/roverbed:.3f} mm"),
            ("scatter full width", "never over 3.2 mm", "{metrics|stationary_scatter/max_spread_mm/roverbed:.1f} mm at 5 Hz"),
            ("distance test, mean error vs the hand-measured distance", "2 mm (1 mm expected)",
             "{metrics|distance_test/mean_error_mm/roverbed:.2f} mm (iGPS's own share: "
             "{metrics|distance_test/mean_error_vs_truth_mm/roverbed:.2f} mm)"),
            ("budget, two transmitters, at the scatter point", "about 1 mm",
             "{metrics|error_budget/total_two_transmitters_mm/roverbed:.2f} mm"),
            ("budget, four transmitters at 10 Hz", "0.12 mm",
             "{metrics|error_budget/total_four_transmitters_10hz_mm/roverbed:.2f} mm (`four.toml`, same point)"),
        ],
    },
    "sensor_inputs": {
        "header": ("chosen input", "value", "std x / y at 5 Hz, mm", "at −50 %", "at +50 %", "other"),
        "rows": [
            ("receiver point", "{details|stationary_scatter/inputs/0/value:s}",
             "{details|stationary_scatter/inputs/0/at_value:s}", "–", "–",
             "{details|stationary_scatter/inputs/0/other:s}"),
            ("transmitter spin rates", "{details|stationary_scatter/inputs/1/value:s}",
             "{details|stationary_scatter/inputs/1/at_value:s}", "{details|stationary_scatter/inputs/1/at_minus_50pct:s}",
             "{details|stationary_scatter/inputs/1/at_plus_50pct:s}", "–"),
            ("drawn anew each sample", "{details|stationary_scatter/inputs/2/value:s}",
             "{details|stationary_scatter/inputs/2/at_value:s}", "–", "–",
             "{details|stationary_scatter/inputs/2/other:s}"),
        ],
    },
    "distance_inputs": {
        "header": ("chosen input", "value", "mean error vs hand-measured, mm", "at −50 %", "at +50 %"),
        "rows": [
            ("hand-measured reference, std", "{details|distance_test/inputs/0/value:s}",
             "{details|distance_test/inputs/0/at_value:.2f}", "{details|distance_test/inputs/0/at_minus_50pct:.2f}",
             "{details|distance_test/inputs/0/at_plus_50pct:.2f}"),
            ("receiver set over a mark by hand, std per axis", "{details|distance_test/inputs/1/value:s}",
             "{details|distance_test/inputs/1/at_value:.2f}", "{details|distance_test/inputs/1/at_minus_50pct:.2f}",
             "{details|distance_test/inputs/1/at_plus_50pct:.2f}"),
        ],
    },
    "estimator": {
        "header": ("figure", "thesis", "roverbed"),
        "rows": [
            ("2-2: periods slower than 4.8 Hz", "about 7 %, never faster than 5 Hz",
             "{loop_periods|late_period_fraction:*100.1f} % (the model's input: a hold in "
             "{details|estimator/inputs/0/value:*100.0f} % of periods; at ±50 %: "
             "{details|estimator/inputs/0/at_minus_50pct:*100.1f} / {details|estimator/inputs/0/at_plus_50pct:*100.1f} %), "
             "shortest {loop_periods|min_period_s:.4f} s"),
            ("2-4 / eq. 2.13: differenced-velocity spike, 5 Hz receiver", "up to 100 % too high",
             "factor {velocity_spikes|spike_factor/5hz/measured:.3f} (timing), "
             "{velocity_spikes|peak_velocity_error_pct/differenced_5hz:.0f} % with noise"),
            ("2-4 / eq. 2.13: same, 20 Hz receiver", "up to 25 %",
             "factor {velocity_spikes|spike_factor/20hz/measured:.3f}, "
             "{velocity_spikes|peak_velocity_error_pct/differenced_20hz:.1f} % with noise"),
            ("2-4: filter velocity spike, thesis mode, 5 / 20 Hz receiver", "spikes",
             "{velocity_spikes|peak_velocity_error_pct/thesis_5hz:.1f} % / "
             "{velocity_spikes|peak_velocity_error_pct/thesis_20hz:.1f} % peak"),
            ("2-4: time-stamped mode, same samples and loop, 5 / 20 Hz", "(future work)",
             "{velocity_spikes|peak_velocity_error_pct/timestamped_5hz:.1f} % / "
             "{velocity_spikes|peak_velocity_error_pct/timestamped_20hz:.1f} % peak = its noise floor"),
            ("2-5/2-6: velocity lag on a circle (1 m, 0.25 m/s, 20 Hz), behind the true velocity", "0.2–0.3 s",
             "{velocity_delay|velocity_lag_s/thesis:.3f} s (predicted {velocity_delay|velocity_lag_s/thesis_predicted:.3f} "
             "s, of which mean sample age {velocity_delay|mean_sample_age_s:.3f} s)"),
            ("same, measured the thesis's way: centred estimates against the estimated velocity, zero crossings",
             "0.2–0.3 s", "{velocity_delay|velocity_lag_thesis_way_s/thesis/x:.3f} s in x, "
             "{velocity_delay|velocity_lag_thesis_way_s/thesis/y:.3f} s in y"),
            ("same, time-stamped mode (process noise of the turn), both ways", "–",
             "{velocity_delay|velocity_lag_s/timestamped:.3f} s / "
             "{velocity_delay|velocity_lag_thesis_way_s/timestamped/mean:.3f} s, "
             "NIS {velocity_delay|mean_nis/timestamped:.1f}"),
            ("heading from velocity on that circle, RMS error (predicted σ), thesis / time-stamped", "–",
             "{velocity_delay|heading_rms_error_deg/thesis:.1f}° ({velocity_delay|heading_sigma_deg/thesis:.1f}°) / "
             "{velocity_delay|heading_rms_error_deg/timestamped:.1f}° ({velocity_delay|heading_sigma_deg/timestamped:.1f}°)"
             ": the lag, ω·τ"),
        ],
    },
    "control": {
        "header": ("", "thesis", "roverbed"),
        "rows": [
            ("circle test, 25 pairs × 3 runs, 20 Hz, 0.5 mm noise: 1/L", "257/150 = 1.713 1/m (L = 0.58 m)",
             "least squares {circle_test|circle_test/inverse_width_lsq_per_m:.3f} ± "
             "{circle_test|circle_test/inverse_width_lsq_std_per_m:.3f} 1/m (L = "
             "{circle_test|circle_test/effective_width_lsq_m:.3f} m); thesis's rule "
             "{circle_test|circle_test/effective_width_thesis_rule_m:.3f} m"),
            ("same, the slip model's anchor (expansion {details|control/inputs/0/value:s} over the track) at ±50 %",
             "–", "L = {details|control/inputs/0/at_minus_50pct:s} / {details|control/inputs/0/at_plus_50pct:s} m: "
             "the anchor comes back"),
            ("K_v for a double pole at −1 rad/s", "4.8 (L = 0.6 m)",
             "{root_locus|root_locus/kv_thesis_width_0p6:.1f} (L = 0.6 m); {root_locus|root_locus/kv:.3f} (L = 150/257 m)"),
            ("step of Figure 2-14", "\"about 4 s\"",
             "4/σ = {step_response|step/step/rule_4_over_sigma_s:.0f} s; measured "
             "{step_response|step/step/settling_time_2pct_s:.2f} s (2 % band), "
             "{step_response|step/step/settling_time_5pct_s:.2f} s (5 %); "
             "{step_response|step/step/overshoot_fraction:*100.1f} % overshoot from the PD's zero"),
            ("1 m sideways offset, `(1 + t) e^{−t}`", "",
             "{step_response|step/offset/continuous/settling_time_2pct_s:.2f} s (2 %), no overshoot; 5 Hz loop "
             "{step_response|step/offset/5 Hz, continuous gains/settling_time_2pct_s:.2f} s, 20 Hz "
             "{step_response|step/offset/20 Hz, continuous gains/settling_time_2pct_s:.2f} s"),
            ("designed 0.584, plant 0.40", "\"6 s\"",
             "4/σ = {width_mismatch|width/designed_0p584_plant_0p40/rule_4_over_sigma_s:.1f} s; step "
             "{width_mismatch|width/designed_0p584_plant_0p40/step/settling_time_2pct_s:.2f} s (2 %)"),
            ("designed 0.40, plant 0.584", "more oscillation",
             "4/σ = {width_mismatch|width/designed_0p40_plant_0p584/rule_4_over_sigma_s:.1f} s; step "
             "{width_mismatch|width/designed_0p40_plant_0p584/step/settling_time_2pct_s:.2f} s (2 %), "
             "{width_mismatch|width/designed_0p40_plant_0p584/step/overshoot_fraction:*100.0f} % overshoot"),
            ("45° line transient, true state, plain model (L = 0.584), 20 Hz, band ±1 cm: designed for 0.584 / "
             "for 0.40", "4.1 s / ≈ 6 s",
             "{width_mismatch|width/designed_0p584_plant_0p584/line_45deg_true_state/settling_time_1cm_s:.1f} s / "
             "{width_mismatch|width/designed_0p40_plant_0p584/line_45deg_true_state/settling_time_1cm_s:.1f} s"),
        ],
    },
    "rovers": {
        "header": ("experiment", "metric", "thesis", "roverbed, thesis configuration", "roverbed configuration"),
        "rows": [
            ("line 30°", "settling_time_s (±1 cm band)", "≈ 4.0",
             "{metrics|line30/settling_time_s/roverbed_thesis_mode:.2f~}", "{metrics|line30/settling_time_s/roverbed:.2f~}"),
            ("", "settling at 2 % / 5 % of the peak", "–",
             "{metrics|line30/settling_time_2pct_s/roverbed_thesis_mode:.2f~} / "
             "{metrics|line30/settling_time_5pct_s/roverbed_thesis_mode:.2f~}",
             "{metrics|line30/settling_time_2pct_s/roverbed:.2f~} / {metrics|line30/settling_time_5pct_s/roverbed:.2f~}"),
            ("", "overshoot_m / closure_error_m", "–",
             "{metrics|line30/overshoot_m/roverbed_thesis_mode:.4f} / {metrics|line30/closure_error_m/roverbed_thesis_mode:.3f}",
             "{metrics|line30/overshoot_m/roverbed:.4f} / {metrics|line30/closure_error_m/roverbed:.3f}"),
            ("line 45°", "settling_time_s (±1 cm band)", "≈ 4.1",
             "{metrics|line45/settling_time_s/roverbed_thesis_mode:.2f~}", "{metrics|line45/settling_time_s/roverbed:.2f~}"),
            ("", "settling at 2 % / 5 % of the peak", "–",
             "{metrics|line45/settling_time_2pct_s/roverbed_thesis_mode:.2f~} / "
             "{metrics|line45/settling_time_5pct_s/roverbed_thesis_mode:.2f~}",
             "{metrics|line45/settling_time_2pct_s/roverbed:.2f~} / {metrics|line45/settling_time_5pct_s/roverbed:.2f~}"),
            ("", "crosstrack_max_m / closure_error_m", "–",
             "{metrics|line45/crosstrack_max_m/roverbed_thesis_mode:.3f} / "
             "{metrics|line45/closure_error_m/roverbed_thesis_mode:.3f}",
             "{metrics|line45/crosstrack_max_m/roverbed:.3f} / {metrics|line45/closure_error_m/roverbed:.3f}"),
            ("L = 0.4 vs 0.58 (45°)", "settling_time_s (±1 cm band)", "≈ 6 vs ≈ 4",
             "{metrics|width040/settling_time_s/roverbed_thesis_mode:.2f~} vs "
             "{metrics|line45/settling_time_s/roverbed_thesis_mode:.2f~}",
             "{metrics|width040/settling_time_s/roverbed:.2f~} vs {metrics|line45/settling_time_s/roverbed:.2f~}"),
            ("octagon", "settling_time_s (worst turn, ±1 cm band)", "≈ 4 per turn",
             "{metrics|octagon/settling_time_s/roverbed_thesis_mode:.2f~}", "{metrics|octagon/settling_time_s/roverbed:.2f~}"),
            ("", "crosstrack_rms_m / max_m", "–",
             "{metrics|octagon/crosstrack_rms_m/roverbed_thesis_mode:.3f} / "
             "{metrics|octagon/crosstrack_max_m/roverbed_thesis_mode:.3f}",
             "{metrics|octagon/crosstrack_rms_m/roverbed:.3f} / {metrics|octagon/crosstrack_max_m/roverbed:.3f}"),
            ("", "closure_error_m", "\"exactly at its origin\"",
             "{metrics|octagon/closure_error_m/roverbed_thesis_mode:.3f~}", "{metrics|octagon/closure_error_m/roverbed:.3f~}"),
            ("", "mean_speed_mps", "≈ 0.25",
             "{metrics|octagon/mean_speed_mps/roverbed_thesis_mode:.3f~}", "{metrics|octagon/mean_speed_mps/roverbed:.3f~}"),
            ("two-rover octagon", "settling_time_s / closure_error_m (rover 1)", "≈ 4 / both back on start",
             "{metrics|octagon2/settling_time_s/roverbed_thesis_mode:.2f} / "
             "{metrics|octagon2/closure_error_m/roverbed_thesis_mode:.3f}",
             "{metrics|octagon2/settling_time_s/roverbed:.2f} / {metrics|octagon2/closure_error_m/roverbed:.3f}"),
            ("rendezvous", "miss_distance_m / arrival_spread_s", "\"near each other, about the same time\"",
             "{metrics|rendezvous/miss_distance_m/roverbed_thesis_mode:.3f} / "
             "{metrics|rendezvous/arrival_spread_s/roverbed_thesis_mode:.2f}",
             "{metrics|rendezvous/miss_distance_m/roverbed:.3f} / {metrics|rendezvous/arrival_spread_s/roverbed:.2f}"),
            ("proportional failure", "arrival_time_s", "circles for ever",
             "{metrics|proportional_failure/arrival_time_s/roverbed_thesis_mode:.1f}: never arrives",
             "{metrics|proportional_failure/arrival_time_s/roverbed:.1f}: never arrives"),
        ],
    },
    "settling": {
        "header": ("settling band", "line 45°, thesis configuration", "line 45°, roverbed", "octagon, thesis configuration",
                   "octagon, roverbed"),
        "rows": [(label,) + tuple(f"{{details|rover_runs/{run}/settling_by_definition_s/{key}:.2f~}}"
                                  for run in ("line45_thesis", "line45_roverbed", "octagon_thesis", "octagon_roverbed"))
                 for label, key in (("±0.5 cm", "0.5 cm"), ("±1 cm (the comparison's)", "1 cm"), ("±1.5 cm", "1.5 cm"),
                                    ("±2 cm", "2 cm"), ("2 % of the leg's peak", "2 %"), ("5 % of the leg's peak", "5 %"))],
    },
}
"""The README's generated tables by marker name: a header and rows of cell templates (module doc)."""


def _load(demo: Path, source: str, cache: dict):
    key = (demo, source)
    if key not in cache:
        name = f"{source}.json" if source in ("metrics", "details") else f"{source}/metrics.json"
        cache[key] = json.loads((Path(demo) / name).read_text(encoding="utf-8"))
    return cache[key]


def _lookup(data, path: str):
    for k in path.split("/"):
        data = data[int(k)] if isinstance(data, list) else data[k]
    return data


def _value(demo, source, path, cache):
    v = _lookup(_load(demo, source, cache), path)
    return float("nan") if v is None else v


def _fmt(v, scale: bool, spec: str) -> str:
    if isinstance(v, str):
        return v
    v = float(v) * (100.0 if scale else 1.0)
    return "NaN" if not math.isfinite(v) else format(v, spec)


def _median(values: list[float]) -> float:
    s = sorted(values)
    n = len(s)
    return s[n // 2] if n % 2 else 0.5 * (s[n // 2 - 1] + s[n // 2])


def _cell(template: str, demos: list[Path], cache: dict) -> str:
    def sub(m: re.Match) -> str:
        source, path, scale, spec, spread = m.groups()
        vals = [_value(d, source, path, cache) for d in demos]
        if not spread or len(demos) == 1 or isinstance(vals[0], str):
            return _fmt(vals[0], bool(scale), spec)
        finite = [float(v) for v in vals if isinstance(v, (int, float)) and math.isfinite(v)]
        if len(finite) < len(vals):
            return _fmt(vals[0], bool(scale), spec)
        f = lambda x: _fmt(x, bool(scale), spec)  # noqa: E731
        return f"{f(_median(finite))} [{f(min(finite))}, {f(max(finite))}]"
    return _PLACE.sub(sub, template)


def render_table(name: str, demos: list[str | Path]) -> str:
    """The markdown table ``name`` from the demo output directories ``demos`` (first: seed 1)."""
    spec = TABLES[name]
    demos = [Path(d) for d in demos]
    cache: dict = {}
    lines = ["| " + " | ".join(spec["header"]) + " |", "|" + "---|" * len(spec["header"])]
    for row in spec["rows"]:
        lines.append("| " + " | ".join(_cell(c, demos, cache) for c in row) + " |")
    return "\n".join(lines)


def _markers(name: str) -> tuple[str, str]:
    return f"<!-- figures:{name} -->", f"<!-- /figures:{name} -->"


def _block(text: str, name: str) -> tuple[int, int]:
    start, end = _markers(name)
    i, j = text.find(start), text.find(end)
    if i < 0 or j < i:
        raise ValueError(f"README: no {start} … {end} block")
    return i + len(start), j


def write_tables(readme: str | Path, demos: list[str | Path]) -> list[str]:
    """Replace every generated table present in ``readme`` (by its markers); returns their names."""
    path = Path(readme)
    text = path.read_text(encoding="utf-8")
    done = []
    for name in TABLES:
        if _markers(name)[0] not in text:
            continue
        i, j = _block(text, name)
        text = text[:i] + "\n" + render_table(name, demos) + "\n" + text[j:]
        done.append(name)
    path.write_text(text, encoding="utf-8")
    return done


def _pattern(template: str) -> tuple[re.Pattern, list[tuple]]:
    parts, places, pos = [], [], 0
    for m in _PLACE.finditer(template):
        parts.append(re.escape(template[pos:m.start()]))
        source, path, scale, spec, _ = m.groups()
        parts.append("(.+?)" if spec.endswith("s") else _CELL)
        places.append((source, path, bool(scale), spec))
        pos = m.end()
    parts.append(re.escape(template[pos:]))
    return re.compile("^" + "".join(parts) + "$"), places


def _decimals(s: str) -> int:
    return len(s.split(".")[1]) if "." in s else 0


def check_tables(readme: str | Path, demo: str | Path) -> list[str]:
    """Cells of ``readme``'s generated tables that a fresh demo (output directory ``demo``) does not
    reproduce: a value outside the stated ``[min, max]`` (or, for a single value, beyond half a unit
    of its last digit), a string that differs, a row that does not match its template. Empty: all agree."""
    text = Path(readme).read_text(encoding="utf-8")
    cache: dict = {}
    problems = []
    for name, spec in TABLES.items():
        if _markers(name)[0] not in text:
            problems.append(f"{name}: no table in the README")
            continue
        i, j = _block(text, name)
        lines = [ln for ln in text[i:j].strip().splitlines()[2:]]
        if len(lines) != len(spec["rows"]):
            problems.append(f"{name}: {len(lines)} rows in the README, {len(spec['rows'])} in the table")
            continue
        for line, row in zip(lines, spec["rows"]):
            cells = [c.strip() for c in line.strip().strip("|").split(" | ")]
            if len(cells) != len(row):
                problems.append(f"{name}: row {line!r} has {len(cells)} cells, expected {len(row)}")
                continue
            for got, template in zip(cells, row):
                pat, places = _pattern(template)
                m = pat.match(got)
                if m is None:
                    problems.append(f"{name}: {got!r} does not read as {template!r}")
                    continue
                for shown, (source, path, scale, fmt) in zip(m.groups(), places):
                    fresh = _value(Path(demo), source, path, cache)
                    if isinstance(fresh, str) or fmt.endswith("s"):
                        if str(fresh) != shown:
                            problems.append(f"{name}: {path}: README {shown!r}, demo {fresh!r}")
                        continue
                    fresh = float(fresh) * (100.0 if scale else 1.0)
                    if shown == "NaN" or not math.isfinite(fresh):
                        if not (shown == "NaN" and not math.isfinite(fresh)):
                            problems.append(f"{name}: {path}: README {shown}, demo {fresh:g}")
                        continue
                    nums = re.findall(_NUM, shown)
                    lo, hi = (float(nums[1]), float(nums[2])) if len(nums) == 3 else (float(nums[0]),) * 2
                    tol = 0.5 * 10.0 ** -max(_decimals(n) for n in nums) * (1 + 1e-9)
                    if not lo - tol <= fresh <= hi + tol:
                        problems.append(f"{name}: {path}: README {shown}, demo {fresh:.6g}")
    return problems
