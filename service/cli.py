"""The `worldplan` command line: benchmarks now; serving and simulators as they arrive."""

from __future__ import annotations

import argparse
from pathlib import Path


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="worldplan", description=__doc__)
    commands = parser.add_subparsers(dest="command", required=True)
    bench = commands.add_parser("bench", help="run a benchmark, print a table, write JSON")
    bench.add_argument("target", choices=["engine"], help="what to measure")
    bench.add_argument("--output", type=Path, default=None, help="JSON file to write")
    return parser


def main(argv: list[str] | None = None) -> None:
    """Entry point of the `worldplan` console script."""
    args = _parser().parse_args(argv)
    if args.command == "bench" and args.target == "engine":
        from bench import engine

        engine.main(args.output or Path("bench/results/engine.json"))


if __name__ == "__main__":
    main()
