"""``roverbed sweep SPEC.toml --out DIR``: scenarios × parameter grid × seeds, each cell simulated
and measured from its log, on a local process pool or on Ray.

A sweep file::

    name = "kp"                                # optional (default: the file's stem)
    scenarios = ["line30_roverbed", "mine.toml"]   # shipped names, or files relative to this file
    seeds = {first = 1, last = 20}             # or a list: [1, 2, 3]
    metrics = ["settling_time_s", "crosstrack_rms_m", "closure_error_m"]   # optional: columns kept

    [set]                                      # optional: dotted scenario keys set in every cell
    duration_s = 20.0

    [grid]                                     # dotted scenario keys, each with its values
    "controller.kp" = [2.0, 2.4, 3.0]
    "vehicle.actuation" = ["ideal", "p3at"]

A key names a field of the scenario file: ``"controller.kp"`` is ``kp`` of its ``[controller]``
table, ``"rover.0.start"`` the ``start`` of its first ``[[rover]]``. Every cell is one scenario
with one grid point (the cartesian product of the grid's values, in the file's order) and one
seed. Before anything runs, every scenario × grid point is checked by the scenario loader
itself (:func:`roverbed.sim.scenario_from_dict`): an unknown key or a bad value is an error
naming the sweep file, the scenario, the grid point and the field.

``DIR`` gets:

- ``cells/NNNNN.json``: each cell as it finishes (written atomically): its parameters, seed,
  metrics (:func:`roverbed.experiments.run.measure_log`) or error, and its CPU time;
- ``results.csv`` (and ``results.parquet`` when pyarrow is installed): one row per cell × rover,
  the cell's parameters, seed, the rover's metrics and the fleet's (``fleet.*``), ``error``;
  floats written exactly (a value read back is the value computed);
- ``summary.csv`` / ``summary.json``: per configuration (scenario × grid point) and metric, the
  count of finite values, median, quartiles, minimum and maximum over seeds and rovers;
- ``distributions.png``: box and strip plots of settling time, cross-track RMS and closure
  error per configuration;
- ``sweep.json``: the spec's fingerprint; ``logs/NNNNN.mcap`` with ``keep_logs``.

A rerun with the same spec skips the cells already finished (a failed cell is run again); a
changed spec (the sweep file, or any scenario file it names) is refused unless ``fresh``, which
discards the old cells. A failing cell is recorded with its error and the sweep goes on.

Engines: a local process pool (``workers``, default the CPU count; 1 runs in this process), or
Ray (``ray``: ``"local"`` starts a Ray instance on this machine, ``"auto"`` joins the running
cluster, otherwise the address given to ``ray.init``; an instance already started in this
process is used as it is). On a cluster every node needs roverbed installed (``pip install
'roverbed[cluster]'``) and any plugin file a scenario names at the same path. The engines give
the same table: a cell is a function of its scenario table and seed alone.
"""

from __future__ import annotations

import concurrent.futures
import copy
import csv
import hashlib
import importlib
import itertools
import json
import math
import multiprocessing
import os
import shutil
import sys
import tempfile
import threading
import time
import traceback
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from .._output import format_table
from .._progress import RateProgress
from .._validate import InputError, check_keys, did_you_mean, read_toml

__all__ = ["SweepSpec", "Cell", "SweepResult", "load_spec", "spec_from_dict", "run_sweep", "run_cell",
           "known_metrics", "PLOT_METRICS", "MAX_CELLS"]

MAX_CELLS = 100_000
"""Cells one sweep may hold (scenarios × grid points × seeds)."""
MAX_VALUES = 1_000
"""Values one grid key, or seeds one list, may hold."""
MAX_SCENARIOS = 100
MAX_KEYS = 32
"""Grid keys (and [set] keys) one sweep may hold."""
MAX_SEED = 2**63 - 1
"""The scenario file's own bound on a seed."""
PLOT_METRICS = ("settling_time_s", "crosstrack_rms_m", "closure_error_m")
"""The per-rover metrics drawn in distributions.png and summarised first."""
FLEET_PREFIX = "fleet."
CELL_COLUMNS = ("cell", "scenario")
"""Columns of results.csv before the grid's keys; after them: seed, rover, the metrics, error."""


def known_metrics() -> tuple[tuple[str, ...], tuple[str, ...]]:
    """(per-rover, fleet) metric names a sweep records (what :func:`roverbed.analysis.metrics.run_metrics`
    gives; the altitude metrics only for a vehicle that leaves the floor)."""
    from ..analysis.metrics import SETTLING_FRACTIONS
    from .run import ALTITUDE_COLUMNS, METRIC_COLUMNS

    rover = (METRIC_COLUMNS[:1] + tuple(f"settling_time_{f * 100:g}pct_s" for f in SETTLING_FRACTIONS)
             + METRIC_COLUMNS[1:] + ALTITUDE_COLUMNS)
    return rover, ("miss_distance_m", "arrival_spread_s", "min_separation_m", "collisions")


# ---------------------------------------------------------------------------------------------
# the spec and its cells

@dataclass(frozen=True)
class Cell:
    """One run of a sweep: ``scenario`` (its name in the spec) with the grid point ``params``
    (``((key, value), ...)``) and ``seed``; ``config`` the index of its configuration (scenario ×
    grid point) in the spec's order; ``data`` the scenario's table with [set], the grid
    point and the seed applied, ``base`` the directory its relative paths are resolved from."""

    index: int
    scenario: str
    params: tuple[tuple[str, Any], ...]
    seed: int
    config: int
    data: dict = field(repr=False, compare=False)
    base: str = field(repr=False)
    source: str = field(repr=False, compare=False)

    @property
    def label(self) -> str:
        """The configuration, readable: ``line30_roverbed controller.kp=2.4``."""
        return " ".join([self.scenario] + [f"{k}={_text(v)}" for k, v in self.params])

    @property
    def key(self) -> str:
        """What the cell computes, hashed: its scenario table, where it is resolved from."""
        return _digest({"data": self.data, "base": self.base})


def _digest(obj) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:16]


def _text(v) -> str:
    """A parameter's value as a cell of the table: strings bare, numbers as Python writes them
    (exact), arrays and tables as JSON."""
    if isinstance(v, str):
        return v
    if isinstance(v, (bool, int, float)):
        return json.dumps(v) if isinstance(v, bool) else repr(v)
    return json.dumps(v, default=str)


@dataclass(frozen=True)
class SweepSpec:
    """A validated sweep file (:func:`load_spec`). ``scenarios``: ``((name, path), ...)``;
    ``grid`` and ``fixed``: ``((dotted key, values or value), ...)``; ``metrics`` the metric
    names kept (None: all)."""

    name: str
    scenarios: tuple[tuple[str, Path], ...]
    seeds: tuple[int, ...]
    grid: tuple[tuple[str, tuple], ...]
    fixed: tuple[tuple[str, Any], ...]
    metrics: tuple[str, ...] | None
    cells: tuple[Cell, ...] = field(repr=False)
    configs: tuple[str, ...] = field(repr=False)
    text: str = field(default="", repr=False)

    @property
    def fingerprint(self) -> str:
        """Changes when any cell would compute something else, or the metrics kept change."""
        return _digest({"cells": [c.key + str(c.index) for c in self.cells], "metrics": self.metrics,
                        "grid": [k for k, _ in self.grid]})


def load_spec(path: str | Path) -> SweepSpec:
    """Read and validate a sweep file; every cell's scenario table is checked by the scenario
    loader before anything runs (errors name the file, the scenario, the grid point, the field)."""
    path = Path(path)
    data, text = read_toml(path, "sweep")
    spec = spec_from_dict(data, path.name, path.parent)
    return replace(spec, text=text)


def spec_from_dict(data: dict[str, Any], source: str = "sweep", base: Path | None = None) -> SweepSpec:
    """A :class:`SweepSpec` from parsed TOML; ``source`` names the file in errors, ``base`` is
    the directory scenario files are found relative to."""
    from ..sim import scenario_from_dict

    base = Path(".") if base is None else Path(base)
    check_keys(data, source, ("scenarios", "seeds"), ("name", "grid", "set", "metrics"))
    name = data.get("name", Path(source).stem)
    if not isinstance(name, str) or not name:
        raise InputError(f"{source}: name: expected a non-empty string")
    scenarios = _scenarios(data["scenarios"], source, base)
    seeds = _seeds(data["seeds"], source)
    grid = _table(data.get("grid", {}), f"{source}: grid", values=True)
    fixed = _table(data.get("set", {}), f"{source}: set", values=False)
    both = set(k for k, _ in grid) & set(k for k, _ in fixed)
    if both:
        raise InputError(f"{source}: '{sorted(both)[0]}' is both in [grid] and in [set]")
    metrics = _metrics(data.get("metrics"), source)
    points = list(itertools.product(*[[(k, v) for v in vals] for k, vals in grid]))
    n = len(scenarios) * len(points) * len(seeds)
    if n > MAX_CELLS:
        raise InputError(f"{source}: {len(scenarios)} scenarios × {len(points)} grid points × {len(seeds)} seeds "
                         f"= {n} cells, more than {MAX_CELLS}")
    cells, configs = [], []
    for sc_name, sc_path in scenarios:
        sc_data, _ = read_toml(sc_path, "scenario")
        for point in points:
            table = copy.deepcopy(sc_data)
            for key, value in fixed + tuple(point):
                _set(table, key, copy.deepcopy(value), f"{source}: {sc_name}: '{key}'")
            where = " ".join(f"{k} = {_text(v)}" for k, v in point)
            cell_source = f"{source}: {sc_name}" + (f" [{where}]" if where else "")
            table["seed"] = seeds[0]
            scenario_from_dict(table, cell_source, sc_path.parent)     # the loader's checks, up front
            config = len(configs)
            for seed in seeds:
                cells.append(Cell(len(cells), sc_name, tuple(point), seed, config, {**table, "seed": seed},
                                  str(sc_path.parent.resolve()), cell_source))
            configs.append(cells[-1].label)
    return SweepSpec(name=name, scenarios=scenarios, seeds=seeds, grid=grid, fixed=fixed, metrics=metrics,
                     cells=tuple(cells), configs=tuple(configs))


def _scenarios(value, source: str, base: Path) -> tuple[tuple[str, Path], ...]:
    from ..sim.scenario import SCENARIOS_DIR, shipped_scenario_names

    if isinstance(value, str):
        value = [value]
    if not isinstance(value, list) or not value or not all(isinstance(v, str) and v for v in value):
        raise InputError(f"{source}: scenarios: expected a list of scenario files or shipped names")
    if len(value) > MAX_SCENARIOS:
        raise InputError(f"{source}: scenarios: {len(value)} given, at most {MAX_SCENARIOS}")
    out, seen = [], set()
    shipped = shipped_scenario_names()
    for v in value:
        p = base / v
        if p.is_file():
            path = p
        elif v.removesuffix(".toml") in shipped and "/" not in v:
            path = SCENARIOS_DIR / f"{v.removesuffix('.toml')}.toml"
        else:
            raise InputError(f"{source}: scenarios: '{v}' is neither a file (relative to {base}) nor a shipped "
                             f"scenario{did_you_mean(v, shipped)}")
        label = Path(v).stem
        if label in seen:
            raise InputError(f"{source}: scenarios: '{label}' named twice")
        seen.add(label)
        out.append((label, path))
    return tuple(out)


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _seeds(value, source: str) -> tuple[int, ...]:
    where = f"{source}: seeds"
    if isinstance(value, dict):
        check_keys(value, where, ("first", "last"))
        first, last = value["first"], value["last"]
        if not (_is_int(first) and _is_int(last)) or not 0 <= first <= last <= MAX_SEED:
            raise InputError(f"{where}: first and last must be integers with 0 <= first <= last <= {MAX_SEED}")
        if last - first + 1 > MAX_CELLS:
            raise InputError(f"{where}: {last - first + 1} seeds, at most {MAX_CELLS}")
        return tuple(range(first, last + 1))
    if not isinstance(value, list) or not value:
        raise InputError(f"{where}: expected a list of seeds or {{first = 1, last = 10}}")
    if len(value) > MAX_CELLS:
        raise InputError(f"{where}: {len(value)} seeds, at most {MAX_CELLS}")
    for s in value:
        if not _is_int(s) or not 0 <= s <= MAX_SEED:
            raise InputError(f"{where}: {s!r} is not an integer within [0, {MAX_SEED}]")
    if len(set(value)) != len(value):
        raise InputError(f"{where}: a seed is given twice")
    return tuple(value)


def _table(value, where: str, *, values: bool) -> tuple[tuple[str, Any], ...]:
    if not isinstance(value, dict):
        raise InputError(f"{where}: expected a table of dotted scenario keys")
    if len(value) > MAX_KEYS:
        raise InputError(f"{where}: {len(value)} keys, at most {MAX_KEYS}")
    out = []
    for key, v in value.items():
        if isinstance(v, dict):  # an unquoted dotted key (controller.kp = ...) parses as a nested table
            raise InputError(f"{where}: '{key}' is a table; write a dotted key in quotes: \"{key}.…\" = …")
        if key.split(".")[0] == "seed":
            raise InputError(f"{where}: 'seed': seeds are the sweep's own field (seeds = ...)")
        if values:
            if not isinstance(v, list) or not v:
                raise InputError(f"{where}: '{key}': expected a non-empty list of values")
            if len(v) > MAX_VALUES:
                raise InputError(f"{where}: '{key}': {len(v)} values, at most {MAX_VALUES}")
            v = tuple(v)
        out.append((key, v))
    return tuple(out)


def _metrics(value, source: str) -> tuple[str, ...] | None:
    if value is None:
        return None
    rover, fleet = known_metrics()
    known = rover + fleet
    if not isinstance(value, list) or not value or not all(isinstance(m, str) for m in value):
        raise InputError(f"{source}: metrics: expected a list of metric names")
    for m in value:
        if m not in known:
            raise InputError(f"{source}: metrics: unknown metric '{m}'{did_you_mean(m, known)}; "
                             f"known: {', '.join(known)}")
    return tuple(dict.fromkeys(value))


def _set(table: dict, key: str, value, where: str) -> None:
    """``table[a][b]... = value`` for the dotted ``key``; a number as a segment indexes an array
    of tables (``rover.0.start``). A missing table is made (the loader then names an unknown one)."""
    parts = key.split(".")
    if not all(parts):
        raise InputError(f"{where}: not a dotted key")
    node = table
    for i, part in enumerate(parts[:-1]):
        nxt = _child(node, part, where)
        if nxt is None:
            nxt = node[part] = {}
        if not isinstance(nxt, (dict, list)):
            raise InputError(f"{where}: '{'.'.join(parts[:i + 1])}' is a value, not a table")
        node = nxt
    last = parts[-1]
    if isinstance(node, list):
        i = _index(node, last, where)
        node[i] = value
    else:
        node[last] = value


def _index(node: list, part: str, where: str) -> int:
    if not part.isdigit() or int(part) >= len(node):
        raise InputError(f"{where}: '{part}': an index of an array of {len(node)} (0 to {len(node) - 1})")
    return int(part)


def _child(node, part: str, where: str):
    if isinstance(node, list):
        return node[_index(node, part, where)]
    return node.get(part)


# ---------------------------------------------------------------------------------------------
# one cell

def run_cell(data: dict, source: str, base: str, log_path: str | None = None) -> dict:
    """Simulate one cell's scenario table and measure it from its log: ``{"metrics": ...,
    "cpu_s": ...}`` or ``{"error": "Type: message", "cpu_s": ...}``; never raises (a worker's
    function). ``log_path`` keeps the run log there (default: a temporary file)."""
    t0 = time.process_time()
    try:
        from ..sim import scenario_from_dict, simulate
        from .run import measure_log

        sc = scenario_from_dict(data, source, Path(base))
        with tempfile.TemporaryDirectory(prefix="roverbed-sweep-") as tmp:
            log = Path(log_path) if log_path is not None else Path(tmp) / "cell.mcap"
            res = simulate(sc, log)
            m = measure_log(sc, log, res.planner_error, res.controller_error)
        return {"metrics": _plain(m), "cpu_s": time.process_time() - t0}
    except Exception as e:  # noqa: BLE001 — a cell's failure is recorded, the sweep goes on
        last = traceback.extract_tb(e.__traceback__)[-1] if e.__traceback__ else None
        at = f" (at {Path(last.filename).name}:{last.lineno})" if last else ""
        return {"error": f"{type(e).__name__}: {' '.join(str(e).split())}{at}", "cpu_s": time.process_time() - t0}


def _plain(obj):
    """JSON-ready, floats kept exactly (NaN and infinities as the strings Python writes)."""
    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        f = float(obj)
        return f if math.isfinite(f) else repr(f)
    if isinstance(obj, np.ndarray):
        return _plain(obj.tolist())
    return obj


def _value(v) -> float | int:
    """A metric read back from a cell's record: an integer (a count) as it is, a float exactly
    (NaN and infinities from their strings), anything missing as NaN."""
    if _is_int(v):
        return v
    try:
        return float(v)
    except (TypeError, ValueError):
        return float("nan")


# ---------------------------------------------------------------------------------------------
# engines: each yields (cell, result) as cells finish

Payload = tuple[dict, str, str, str | None]


def _context():
    """How the pool's workers start: forked on Linux when this process runs no other thread (they
    inherit the modules loaded here: no start-up of their own), else spawned (a fresh interpreter;
    forking a process with threads can deadlock its child)."""
    if sys.platform == "linux" and threading.active_count() == 1:
        return multiprocessing.get_context("fork")
    return multiprocessing.get_context("spawn")


def _load_writers() -> None:
    """Import what the results' files take (Matplotlib for the figure, pyarrow for Parquet): the
    parent runs it while its workers run the first cells, so that it is not left for the end."""
    importlib.import_module("matplotlib.figure")
    try:
        importlib.import_module("pyarrow.parquet")
    except ImportError:
        pass


def _local(jobs: list[tuple[Cell, Payload]], workers: int) -> Iterator[tuple[Cell, dict]]:
    if workers == 1:
        for cell, p in jobs:
            yield cell, run_cell(*p)
        return
    with concurrent.futures.ProcessPoolExecutor(max_workers=workers, mp_context=_context()) as pool:
        futures = {pool.submit(run_cell, *p): cell for cell, p in jobs}
        # every worker has started by now (a pool of forks starts them all at the first submit, one of
        # spawned processes one a submit), so the parent, idle until the first cell ends, imports
        # here what it needs at the end
        _load_writers()
        try:
            for f in concurrent.futures.as_completed(futures):
                try:
                    res = f.result()
                except Exception as e:  # noqa: BLE001 — a worker that died: the cell failed
                    res = {"error": f"{type(e).__name__}: {e}", "cpu_s": float("nan")}
                yield futures[f], res
        finally:
            for f in futures:
                f.cancel()


def _ray(jobs: list[tuple[Cell, Payload]], address: str, workers: int | None) -> Iterator[tuple[Cell, dict]]:
    try:
        import ray
    except ImportError:
        raise InputError("--ray needs Ray: pip install 'roverbed[cluster]'") from None
    started = not ray.is_initialized()
    if started:
        try:
            if address == "local":
                ray.init(num_cpus=workers, include_dashboard=False, logging_level="warning")
            else:
                ray.init(address=address, logging_level="warning")
        except (ConnectionError, ValueError, RuntimeError) as e:
            raise InputError(f"--ray {address}: cannot reach a Ray cluster ({' '.join(str(e).split())[:300]})") \
                from None
    try:
        task = ray.remote(num_cpus=1)(run_cell)
        refs = {task.remote(*p): cell for cell, p in jobs}
        pending = list(refs)
        while pending:
            done, pending = ray.wait(pending, num_returns=min(len(pending), 16), timeout=1.0)
            for r in done:
                try:
                    res = ray.get(r)
                except Exception as e:  # noqa: BLE001 — a task whose worker died: the cell failed
                    res = {"error": f"{type(e).__name__}: {' '.join(str(e).split())[:500]}", "cpu_s": float("nan")}
                yield refs[r], res
    finally:
        if started:
            ray.shutdown()


# ---------------------------------------------------------------------------------------------
# the sweep

@dataclass
class SweepResult:
    """What a sweep did: ``cells`` in all, ``run`` simulated now, ``skipped`` finished before,
    ``failed`` with an error; ``rows`` the results table; ``wall_s`` this run's wall time and
    ``cpu_s`` the CPU time of the cells run now (added over workers)."""

    cells: int
    run: int
    skipped: int
    failed: int
    rows: list[dict]
    columns: list[str]
    wall_s: float
    cpu_s: float
    out: Path


def _write_json(path: Path, obj) -> None:
    """Atomically: a reader (or a resumed sweep) sees the old file or the new one, never half."""
    tmp = path.with_name(path.name + f".{os.getpid()}.tmp")
    tmp.write_text(json.dumps(obj, indent=1) + "\n", encoding="utf-8")
    os.replace(tmp, path)


def _read_cell(path: Path, cell: Cell) -> dict | None:
    """A finished cell's record, or None (absent, unreadable, another cell's, or failed)."""
    try:
        rec = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(rec, dict) or rec.get("key") != cell.key or "metrics" not in rec:
        return None
    return rec


def _prepare(out: Path, spec: SweepSpec, fresh: bool, spec_path: str) -> None:
    state = out / "sweep.json"
    if state.exists():
        try:
            old = json.loads(state.read_text(encoding="utf-8")).get("fingerprint")
        except (OSError, ValueError, AttributeError):
            old = None
        if old != spec.fingerprint and not fresh:
            raise InputError(f"--out {out}: holds the cells of another sweep spec (or of scenario files since "
                             f"changed); give another --out, or --fresh to discard them")
        if old != spec.fingerprint or fresh:
            shutil.rmtree(out / "cells", ignore_errors=True)
            shutil.rmtree(out / "logs", ignore_errors=True)
    elif fresh:
        shutil.rmtree(out / "cells", ignore_errors=True)
    (out / "cells").mkdir(parents=True, exist_ok=True)
    _write_json(state, {"name": spec.name, "spec": spec_path, "fingerprint": spec.fingerprint,
                        "cells": len(spec.cells), "configurations": list(spec.configs)})


def run_sweep(spec: SweepSpec | str | Path, out: str | Path, *, workers: int | None = None, ray: str | None = None,
              keep_logs: bool = False, fresh: bool = False, stream=None, progress=None) -> SweepResult:
    """Run every cell of ``spec`` not finished in ``out`` yet, write the results (module doc) and
    return what was done. ``workers``: local worker processes (default the CPU count; on Ray: the
    CPUs of a ``"local"`` instance); ``ray``: run on Ray (module doc); ``stream``: where the
    summary goes (None: not printed); ``progress``: where the progress line goes (default stderr)."""
    spec_path = str(spec) if not isinstance(spec, SweepSpec) else spec.name
    if not isinstance(spec, SweepSpec):
        spec = load_spec(spec)
    if workers is not None and not 1 <= workers <= 1024:
        raise InputError(f"--workers must be within [1, 1024], got {workers}")
    workers_n = workers or os.cpu_count() or 1
    out = Path(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise InputError(f"--out {out}: cannot create directory ({e.strerror})") from None
    _prepare(out, spec, fresh, spec_path)
    cells_dir = out / "cells"
    if keep_logs:
        (out / "logs").mkdir(exist_ok=True)
    records: dict[int, dict] = {}
    jobs: list[tuple[Cell, Payload]] = []
    for cell in spec.cells:
        rec = _read_cell(cells_dir / f"{cell.index:05d}.json", cell)
        if rec is not None:
            records[cell.index] = rec
        else:
            log = str(out / "logs" / f"{cell.index:05d}.mcap") if keep_logs else None
            jobs.append((cell, (cell.data, cell.source, cell.base, log)))
    skipped = len(records)
    engine: Callable[[], Iterator[tuple[Cell, dict]]] = (
        (lambda: _ray(jobs, ray, workers)) if ray is not None else (lambda: _local(jobs, min(workers_n, max(len(jobs), 1)))))
    t0 = time.perf_counter()
    failed, cpu = 0, 0.0
    bar = RateProgress(len(spec.cells), f"sweep {spec.name}", stream=progress, already=skipped)
    with bar:
        if jobs:
            for cell, res in engine():
                rec = {"key": cell.key, "index": cell.index, "scenario": cell.scenario,
                       "params": {k: v for k, v in cell.params}, "seed": cell.seed, **res}
                _write_json(cells_dir / f"{cell.index:05d}.json", rec)
                records[cell.index] = rec
                failed += "error" in res
                cpu += res["cpu_s"] if math.isfinite(res.get("cpu_s", float("nan"))) else 0.0
                bar.update(failed=failed)
    wall = time.perf_counter() - t0
    rows, columns = results_table(spec, records)
    _write_table(out / "results.csv", rows, columns)
    _write_parquet(out / "results.parquet", rows, columns)
    summary = summarise(spec, rows)
    _write_summary(out, summary)
    _write_figure(out / "distributions.png", spec, rows)
    result = SweepResult(cells=len(spec.cells), run=len(jobs), skipped=skipped, failed=failed, rows=rows,
                         columns=columns, wall_s=wall, cpu_s=cpu, out=out)
    if stream is not None:
        _print_summary(stream, spec, summary, result)
    return result


def results_table(spec: SweepSpec, records: dict[int, dict]) -> tuple[list[dict], list[str]]:
    """One row per cell × rover (one row for a failed cell), in cell order, and the columns."""
    rover_names, fleet_names = known_metrics()
    keep = spec.metrics
    rover_cols = [m for m in rover_names if keep is None or m in keep]
    fleet_cols = [m for m in fleet_names if keep is None or m in keep]
    # the altitude metrics only when some cell has them
    has = set()
    for rec in records.values():
        for per in rec.get("metrics", {}).get("rovers", {}).values():
            has.update(per)
    rover_cols = [m for m in rover_cols if m in has or not records or m not in ("altitude_settling_time_s",
                                                                                 "altitude_rms_m")]
    columns = list(CELL_COLUMNS) + [k for k, _ in spec.grid] + ["seed", "rover"] + rover_cols \
        + [FLEET_PREFIX + m for m in fleet_cols] + ["error"]
    rows = []
    for cell in spec.cells:
        rec = records.get(cell.index)
        if rec is None:
            continue
        head = {"cell": cell.index, "scenario": cell.scenario, **{k: v for k, v in cell.params}, "seed": cell.seed}
        m = rec.get("metrics")
        if m is None:
            rows.append({**head, "rover": "", "error": rec.get("error", "")})
            continue
        fault = "; ".join(str(m[k]) for k in ("planner_error", "controller_error") if m.get(k))
        fleet = {FLEET_PREFIX + k: _value(m.get("fleet", {}).get(k)) for k in fleet_cols}
        for rid, per in m.get("rovers", {}).items():
            rows.append({**head, "rover": rid, **{c: _value(per.get(c)) for c in rover_cols}, **fleet,
                         "error": fault})
    return rows, columns


def _write_table(path: Path, rows: list[dict], columns: list[str]) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(columns)
        for r in rows:
            w.writerow(["" if c not in r else (repr(r[c]) if isinstance(r[c], float) else _text(r[c]))
                        for c in columns])
    os.replace(tmp, path)


def _write_parquet(path: Path, rows: list[dict], columns: list[str]) -> None:
    """results.csv as Parquet, when pyarrow is installed; a column whose values are of several
    types (a grid key given 2 and "ideal") is written as text, as the CSV has it."""
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        return
    arrays = []
    for c in columns:
        values = [r.get(c) for r in rows]
        try:
            if any(isinstance(v, (list, dict)) for v in values):
                raise TypeError
            arrays.append(pa.array(values))
        except (TypeError, pa.ArrowInvalid, pa.ArrowTypeError):
            arrays.append(pa.array([None if v is None else _text(v) for v in values], type=pa.string()))
    tmp = path.with_name(path.name + ".tmp")
    pq.write_table(pa.Table.from_arrays(arrays, names=columns), tmp)
    os.replace(tmp, path)


def summarise(spec: SweepSpec, rows: list[dict]) -> list[dict]:
    """Per configuration and metric: ``n`` (finite values), ``median``, ``q25``, ``q75``, ``min``,
    ``max`` over its seeds and rovers, with ``cells`` and ``failed`` (cells with an error)."""
    by: dict[int, list[dict]] = {}
    cell_of = {c.index: c for c in spec.cells}
    for r in rows:
        by.setdefault(cell_of[r["cell"]].config, []).append(r)
    cells_of: dict[int, list[Cell]] = {}
    for c in spec.cells:
        cells_of.setdefault(c.config, []).append(c)
    out = []
    for cfg, label in enumerate(spec.configs):
        rs = by.get(cfg, [])
        metrics = [c for c in (rs[0].keys() if rs else ()) if c in set(known_metrics()[0])]
        failed = len({r["cell"] for r in rs if "rover" in r and r["rover"] == ""})
        entry = {"configuration": label, "cells": len(cells_of.get(cfg, [])), "done": len({r["cell"] for r in rs}),
                 "failed": failed, "metrics": {}}
        for m in metrics:
            v = np.array([r[m] for r in rs if r.get("rover") != ""], dtype=float)
            v = v[np.isfinite(v)]
            q = np.percentile(v, [0, 25, 50, 75, 100]) if v.size else [float("nan")] * 5
            entry["metrics"][m] = {"n": int(v.size), "median": float(q[2]), "q25": float(q[1]),
                                   "q75": float(q[3]), "min": float(q[0]), "max": float(q[4])}
        out.append(entry)
    return out


def _write_summary(out: Path, summary: list[dict]) -> None:
    _write_json(out / "summary.json", _plain(summary))
    tmp = out / "summary.csv.tmp"
    with open(tmp, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(["configuration", "metric", "n", "median", "q25", "q75", "min", "max", "failed_cells"])
        for e in summary:
            for m, s in e["metrics"].items():
                w.writerow([e["configuration"], m, s["n"]] + [repr(s[k]) for k in ("median", "q25", "q75", "min",
                                                                                   "max")] + [e["failed"]])
    os.replace(tmp, out / "summary.csv")


def _write_figure(path: Path, spec: SweepSpec, rows: list[dict]) -> None:
    """Box plots with every value as a dot on them, one row per configuration, one panel per
    metric of PLOT_METRICS kept; NaN values (a rover that never settled) are counted at the right."""
    import matplotlib
    from matplotlib.figure import Figure

    # horizontal boxes: `orientation` from Matplotlib 3.10, `vert` before it (deprecated since)
    horizontal = {"orientation": "horizontal"} if tuple(int(x) for x in matplotlib.__version__.split(".")[:2]) \
        >= (3, 10) else {"vert": False}
    metrics = [m for m in PLOT_METRICS if rows and any(m in r for r in rows)]
    if not metrics:
        return
    cell_of = {c.index: c for c in spec.cells}
    n = len(spec.configs)
    fig = Figure(figsize=(4.2 * len(metrics) + 2.5, 1.2 + 0.42 * n))
    axes = fig.subplots(1, len(metrics), sharey=True, squeeze=False)[0]
    rng = np.random.default_rng(0)  # the dots' vertical jitter only
    pos = np.arange(n)
    for ax, m in zip(axes, metrics):
        data, missing = [], []
        for cfg in range(n):
            v = np.array([r[m] for r in rows if cell_of[r["cell"]].config == cfg and r.get("rover") != ""], float)
            data.append(v[np.isfinite(v)])
            missing.append(v.size - data[-1].size)
        shown = [d if d.size else np.array([np.nan]) for d in data]
        ax.boxplot(shown, positions=pos, **horizontal, widths=0.6, showfliers=False, manage_ticks=False)
        for i, d in enumerate(data):
            ax.plot(d, i + rng.uniform(-0.18, 0.18, d.size), ".", color="tab:blue", alpha=0.5, ms=4)
            if missing[i]:
                ax.text(0.99, i, f"{missing[i]} NaN", transform=ax.get_yaxis_transform(), ha="right",
                        va="center", fontsize=7, color="tab:red")
        ax.set_xlabel(m)
        ax.grid(axis="x", alpha=0.3)
    axes[0].set_yticks(pos, list(spec.configs), fontsize=8)  # the panels share it
    axes[0].invert_yaxis()
    fig.suptitle(f"sweep {spec.name}: {len(spec.cells)} cells, seeds × rovers per configuration")
    fig.savefig(path, dpi=100, bbox_inches="tight")


def _print_summary(stream, spec: SweepSpec, summary: list[dict], r: SweepResult) -> None:
    print(f"sweep {spec.name}: {r.cells} cells ({len(spec.configs)} configurations × {len(spec.seeds)} seeds); "
          f"{r.run} run now in {r.wall_s:.1f} s, {r.skipped} finished before, {r.failed} failed", file=stream)
    shown = [m for m in PLOT_METRICS if summary and m in summary[0]["metrics"]]
    rows = [(e["configuration"], *[f"{s['median']:.4g} [{s['q25']:.4g}, {s['q75']:.4g}]" if s["n"] else "-"
                                   for s in (e["metrics"][m] for m in shown)]) for e in summary]
    if shown:
        print("median [quartiles] over seeds and rovers", file=stream)
        print(format_table(rows, ("configuration", *shown)), file=stream)
    print(f"wrote {r.out / 'results.csv'}, summary.csv and distributions.png", file=stream)
    if r.failed:
        print(f"roverbed sweep: {r.failed} cell(s) failed; their errors are in results.csv", file=sys.stderr)
