"""The README's captured-QP table, from ``bench/results/cycle_qps.json``.

The results come from ``python -m sinav.bench.bench_cycle --qps out/qp_real.npz --json
bench/results/cycle_qps.json`` (timings: a run on this shared machine, kept as committed);
``python -m sinav.bench.cycle_table --render`` puts their table into the README between the
``cycle-qps-table`` markers, ``--check`` compares, ``--print`` prints.
"""

from __future__ import annotations

import sys
from pathlib import Path

from sinav.bench.bench_cycle import qp_table
from sinav.bench.tables import table_command

__all__ = ["README_MARKERS", "RESULTS_PATH", "render"]

RESULTS_PATH = Path("bench/results/cycle_qps.json")
"""The committed results, relative to the repository root (run the command from there)."""
README_MARKERS = (
    "<!-- cycle-qps-table:begin (python -m sinav.bench.cycle_table --render; do not edit) -->",
    "<!-- cycle-qps-table:end -->",
)


def render(results: dict) -> str:
    """The README block (Markdown): :func:`sinav.bench.bench_cycle.qp_table` of every QP set."""
    return "\n".join(qp_table(results["sets"]))


def main(argv: list[str] | None = None) -> int:
    """Command line entry point."""
    return table_command(
        argv, description=__doc__.splitlines()[0], results_path=RESULTS_PATH,
        markers=README_MARKERS, what="QP table", render=render,
    )  # fmt: skip


if __name__ == "__main__":
    sys.exit(main())
