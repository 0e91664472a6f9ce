"""Percentiles and plain-text tables shared by the benchmarks."""

from __future__ import annotations

import json
import os
import time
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


PRINTED: list[str] = []
"""Every table printed in this process, in order: `worldplan bench` writes them beside the
JSON (NAME.md), and the benchmarks page shows the checked-in copy of one run's."""


def print_table(title: str, rows: list[dict], columns: list[str]) -> None:
    """Print `rows` as an aligned Markdown table (and keep it in PRINTED)."""

    def cell(value) -> str:
        if isinstance(value, float):
            return f"{value:.3g}" if abs(value) < 100 else f"{value:.0f}"
        return "" if value is None else str(value)

    table = [[cell(row.get(c)) for c in columns] for row in rows]
    widths = [max(len(c), *(len(r[i]) for r in table)) for i, c in enumerate(columns)]
    lines = [
        "| " + " | ".join(c.ljust(w) for c, w in zip(columns, widths, strict=True)) + " |",
        "|" + "|".join("-" * (w + 2) for w in widths) + "|",
        *(
            "| " + " | ".join(v.ljust(w) for v, w in zip(r, widths, strict=True)) + " |"
            for r in table
        ),
    ]
    PRINTED.append("\n".join([f"**{title}**", "", *lines]))
    print("\n".join(["", title, "", *lines]))


def write_json(path: Path, result: dict) -> None:
    """Write a benchmark's results as indented JSON, creating its folder."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(result, indent=2) + "\n")


def machine() -> str:
    """The processor's model name and the core count: what "this machine" was (the model
    name from what the kernels' cache keys on, `cpu_identity`)."""
    from worldplan.models.kernel import cpu_identity

    lines = cpu_identity().splitlines()
    names = [line.split(":", 1)[1].strip() for line in lines if line.startswith("model name")]
    return f"{names[0] if names else lines[0]}, {os.cpu_count()} cores"


def write_tables(path: Path, command: str) -> None:
    """Every table this process printed (PRINTED), as Markdown under a line that says which
    command made them, when and on what."""
    path.parent.mkdir(parents=True, exist_ok=True)
    head = f"`{command}`, {time.strftime('%Y-%m-%d %H:%M', time.gmtime())} UTC, {machine()}:"
    path.write_text("\n\n".join([head, *PRINTED]) + "\n")
    print(f"wrote {path}")
