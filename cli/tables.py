"""The shared command of the README tables made from committed command reports.

A table module gives its results path, README markers, a ``run()`` that computes the results
document and a ``render(results)`` that turns it into Markdown; :func:`table_command` is its
``main``: without options it runs and writes the results, then renders the README block;
``--render`` only renders, ``--check`` compares (exit 1 when they differ), ``--print`` prints.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path

from sinav.bench.seed_table import README_PATH, readme_block

__all__ = ["load_results", "table_command"]


def load_results(path: Path) -> dict:
    """The results document at ``path``."""
    return json.loads(Path(path).read_text())


def table_command(
    argv: list[str] | None,
    *,
    description: str,
    results_path: Path,
    markers: tuple[str, str],
    what: str,
    run: Callable[[], dict],
    render: Callable[[dict], str],
) -> int:
    """Parse ``argv``, run or not, and render, check or print the README block; exit status."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--results", type=Path, default=results_path)
    parser.add_argument("--readme", type=Path, default=README_PATH)
    mode = parser.add_mutually_exclusive_group()
    mode.add_argument("--render", action="store_true", help="README block from --results only")
    mode.add_argument("--check", action="store_true", help="exit 1 if the README's block differs")
    mode.add_argument("--print", action="store_true", help="print the block from --results")
    args = parser.parse_args(argv)
    if not (args.render or args.check or args.print):
        results = run()
        args.results.parent.mkdir(parents=True, exist_ok=True)
        args.results.write_text(json.dumps(results, indent=1, sort_keys=True) + "\n")
        print(f"written: {args.results}", file=sys.stderr)
    return readme_block(render(load_results(args.results)), args, what=what, markers=markers)
