"""Percentiles and plain-text tables shared by the benchmarks."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np


def percentiles(seconds: list[float]) -> dict[str, float]:
    """p50 and p99 in microseconds, and the sample count."""
    values = np.array(seconds) * 1e6
    return {
        "p50_us": float(np.percentile(values, 50)),
        "p99_us": float(np.percentile(values, 99)),
        "samples": len(values),
    }


def print_table(title: str, rows: list[dict], columns: list[str]) -> None:
    """Print `rows` as an aligned Markdown table."""

    def cell(value) -> str:
        if isinstance(value, float):
            return f"{value:.3g}" if abs(value) < 100 else f"{value:.0f}"
        return "" if value is None else str(value)

    table = [[cell(row.get(c)) for c in columns] for row in rows]
    widths = [max(len(c), *(len(r[i]) for r in table)) for i, c in enumerate(columns)]
    print(f"\n{title}\n")
    print("| " + " | ".join(c.ljust(w) for c, w in zip(columns, widths, strict=True)) + " |")
    print("|" + "|".join("-" * (w + 2) for w in widths) + "|")
    for r in table:
        print("| " + " | ".join(v.ljust(w) for v, w in zip(r, widths, strict=True)) + " |")


def write_json(path: Path, result: dict) -> None:
    """Write a benchmark's results as indented JSON, creating its folder."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(result, indent=2) + "\n")
