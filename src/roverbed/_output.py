"""Where a command's results go: a readable summary on stdout and, with ``--out DIR``,
``DIR/metrics.json`` (its figures, named, units in the names) and its figures as PNG."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ._json import plain
from ._validate import InputError

__all__ = ["Output", "format_table"]


class Output:
    """Results of one command. ``out`` None: print only."""

    def __init__(self, out: str | Path | None):
        self.dir = Path(out) if out is not None else None
        if self.dir is not None:
            try:
                self.dir.mkdir(parents=True, exist_ok=True)
            except OSError as e:
                raise InputError(f"--out {self.dir}: cannot create directory ({e.strerror})") from None
        self.metrics: dict[str, Any] = {}
        self.figures: list[Path] = []

    def add_metrics(self, metrics: Mapping[str, Any], section: str | None = None) -> None:
        """Merge metrics (optionally under a section name) and rewrite metrics.json at once,
        so that nothing measured is lost if a later step fails."""
        target = self.metrics.setdefault(section, {}) if section else self.metrics
        target.update(plain(metrics))
        self.write_metrics()

    def write_metrics(self) -> None:
        if self.dir is not None:
            tmp = self.dir / "metrics.json.tmp"
            tmp.write_text(json.dumps(self.metrics, indent=2, sort_keys=False) + "\n", encoding="utf-8")
            tmp.replace(self.dir / "metrics.json")

    def save_figure(self, fig, name: str) -> Path | None:
        """Save a ``matplotlib.figure.Figure`` (made without pyplot) as DIR/name.png."""
        if self.dir is None:
            return None
        path = self.dir / f"{name}.png"
        fig.savefig(path, dpi=110, bbox_inches="tight")
        self.figures.append(path)
        return path

    def path(self, name: str) -> Path | None:
        return None if self.dir is None else self.dir / name


def format_table(rows: list[tuple], header: tuple | None = None) -> str:
    """Plain-text table: columns left-aligned, numbers formatted to 4 significant figures."""
    def cell(v: Any) -> str:
        if isinstance(v, (float, np.floating)):
            return "-" if not math.isfinite(v) else f"{v:.4g}"
        return str(v)

    table = [tuple(cell(c) for c in r) for r in ([header] if header else []) + rows]
    if not table:
        return ""
    widths = [max(len(r[i]) for r in table if i < len(r)) for i in range(max(len(r) for r in table))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in table]
    if header:
        lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)
