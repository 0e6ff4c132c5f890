"""The README's pedestrian-group table, from committed ``sinav groups-eval`` reports.

``python -m sinav.cli.groups_table``, run from the repository root, runs ``sinav groups-eval
--json`` on every bundled sequence three ways: the window grouping on the recorded pedestrians
(the table's main columns), the one-frame grouping (``--method frame``) and the window
grouping on the tracker's view (``--source tracked``, what the service sees). It writes
``bench/results/groups_eval.json`` and renders the README block between the ``groups-table``
markers. ``--render`` / ``--check`` / ``--print`` as :func:`sinav.cli.tables.table_command`.
"""

from __future__ import annotations

import sys
from pathlib import Path

from sinav.bench.seed_table import code_state
from sinav.bench.tables import load_json, table_command
from sinav.cli import groups_eval
from sinav.cli.reports import report_for
from sinav.data import BUNDLED_SEQUENCES

__all__ = ["README_MARKERS", "RESULTS_PATH", "RUNS", "load_results", "render", "run"]

RESULTS_PATH = Path("bench/results/groups_eval.json")
"""The committed reports, relative to the repository root (run the command from there)."""
README_MARKERS = (
    "<!-- groups-table:begin (python -m sinav.cli.groups_table --render; do not edit) -->",
    "<!-- groups-table:end -->",
)
RUNS: dict[str, tuple[str, ...]] = {
    "window": (),
    "frame": ("--method", "frame"),
    "tracked": ("--source", "tracked"),
}
"""The ``groups-eval`` options of each run (on all bundled sequences at once)."""
TUNED_ON = "seq_eth"
"""The sequence ``edm.GroupingConfig()``'s thresholds were tuned on (``--tune``)."""
F1_TARGET = 0.8
"""Issue 12's target: pairwise F1 at least this on each sequence."""


def _portable(report: dict) -> dict:
    """The report without the machine's paths (sequence names identify the data)."""
    sequences = []
    for entry in report["sequences"]:
        annotation = {k: v for k, v in entry["annotation"].items() if k != "path"}
        sequences.append({**entry, "data": entry["name"], "annotation": annotation})
    return {**report, "sequences": sequences}


def run() -> dict:
    """Every run on the bundled sequences: the results document."""
    reports = {
        name: _portable(report_for(groups_eval, ["--data", *BUNDLED_SEQUENCES, *options]))
        for name, options in RUNS.items()
    }
    return {
        "format": 1,
        **code_state(("edm", "prediction", "sinav", "cli")),
        "command": "python -m sinav.cli.groups_table",
        "runs": {name: list(options) for name, options in RUNS.items()},
        "reports": reports,
    }


def load_results(path: Path = RESULTS_PATH) -> dict:
    """The results document at ``path``."""
    return load_json(path)


def _scores(results: dict, run_name: str) -> dict[str, dict]:
    return {e["name"]: e["scores"] for e in results["reports"][run_name]["sequences"]}


def render(results: dict) -> str:
    """The README block (Markdown) from a results document."""
    window, frame, tracked = (_scores(results, name) for name in RUNS)
    commit = (results.get("commit") or "unknown")[:10]
    dirty = " with uncommitted changes" if results.get("uncommitted_changes") else ""
    lines = [
        f"From `bench/results/groups_eval.json` (commit {commit}{dirty}):",
        "",
        "| sequence | role | frames | pair P | pair R | pair F1 | G-MITRE P | G-MITRE R "
        "| G-MITRE F1 | one-frame pair F1 |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, s in window.items():
        role = "tuned" if name == TUNED_ON else "held out"
        lines.append(
            f"| {name} | {role} | {s['frames']} | {s['pair_precision']:.3f} | "
            f"{s['pair_recall']:.3f} | {s['pair_f1']:.3f} | {s['mitre_precision']:.3f} | "
            f"{s['mitre_recall']:.3f} | {s['mitre_f1']:.3f} | {frame[name]['pair_f1']:.3f} |"
        )
    below = [name for name, s in tracked.items() if s["pair_f1"] < F1_TARGET]
    target = (
        f"below the {F1_TARGET} target on {len(below)} ({', '.join(below)})"
        if below
        else f"at or above the {F1_TARGET} target on each"
    )
    lines += [
        "",
        "On the tracker's view (`--source tracked`: a `TrackBank` fed with the recorded "
        "positions, with its filtered velocities and coasting tracks) pairwise F1 is "
        + " / ".join(f"{s['pair_f1']:.3f}" for s in tracked.values())
        + f" on {', '.join(tracked)}, {target}.",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Command line entry point."""
    return table_command(
        argv, description=__doc__.splitlines()[0], results_path=RESULTS_PATH,
        markers=README_MARKERS, what="groups table", render=render, run=lambda _args: run(),
    )  # fmt: skip


if __name__ == "__main__":
    sys.exit(main())
