"""The service benchmark's committed runs and the README table rendered from them.

Usage::

    python -m sinav.bench.bench_service --service-realtime 20 --record "20 Hz, real-time"
    python -m sinav.bench.service_table --render    # README table from the committed runs
    python -m sinav.bench.service_table --check     # exit 1 if the README differs

``--record LABEL`` (of :mod:`sinav.bench.bench_service`) stores the run's report under that
label in :data:`RESULTS_PATH`, replacing an earlier run with the same label. The table gives,
per run: the cycle rate and crowd, cycles, late cycles (commands published past the deadline
after the scheduled start) with their Clopper-Pearson 95 % interval, the cycles that planned
(not a braking fallback) and those that braked for lack of time, the idle cycle, the latency
from a pedestrian frame to the first command that used it, the planning limit and the load
average the run began at (this machine is shared: compare runs recorded together).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from sinav.bench.seed_table import code_state
from sinav.bench.stats import proportion_interval
from sinav.bench.tables import table_command

__all__ = ["README_MARKERS", "RESULTS_PATH", "load_results", "record", "render"]

RESULTS_PATH = Path("bench/results/service.json")
"""The committed runs, relative to the repository root (run the command from there)."""
README_MARKERS = (
    "<!-- service-table:begin (python -m sinav.bench.service_table --render; do not edit) -->",
    "<!-- service-table:end -->",
)


def load_results(path: Path = RESULTS_PATH) -> dict:
    """The committed runs: ``{"runs": [report, ...]}``, each report with its ``label``."""
    results = json.loads(Path(path).read_text())
    if not isinstance(results, dict) or not isinstance(results.get("runs"), list):
        raise ValueError(f"{path}: expected an object with a list 'runs'")
    return results


def record(report: dict, label: str, path: Path = RESULTS_PATH) -> None:
    """Store ``report`` under ``label`` in ``path`` (replacing a run of the same label)."""
    path = Path(path)
    results = load_results(path) if path.exists() else {"runs": []}
    runs = [run for run in results["runs"] if run.get("label") != label]
    folders = ("edm", "prediction", "mpc", "sinav", "service", "bench", "cli")
    runs.append({**report, "label": label, **code_state(folders)})
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"runs": runs}, indent=2) + "\n")


def _row(run: dict) -> str:
    settings, cycles, idle = run["settings"], run["cycles"], run["idle"]
    count, late = cycles["count"], cycles["deadline_misses"]
    rate = proportion_interval(late, count)
    statuses = cycles["statuses"]
    braked = sum(v for k, v in statuses.items() if k.startswith("fallback"))
    for_time = statuses.get("fallback_deadline", 0)
    latency = run["latency_ms"]["tracks_to_command"]
    cells = [
        run["label"],
        f"{settings['cycle_rate_hz']:g} Hz / {settings['deadline_ms']:.0f} ms",
        f"{settings['pedestrians']} / {settings['robots']}",
        f"{late} of {count} ({100 * rate.mean:.2f} %, "
        f"[{100 * rate.low:.2f}, {100 * rate.high:.2f}])",
        f"{100 * (count - braked) / count:.1f} %",
        f"{100 * for_time / count:.1f} %",
        f"{idle['cycle_ms']['p50']:.2f} / {idle['cycle_ms']['p99']:.2f} "
        f"({idle['deadline_misses']} late)",
        f"{latency['median']:.1f} / {latency['p99']:.1f}",
        f"{settings['solver_budget_ms']:.1f} ms",
        f"{settings['load_average_at_start'][0]:.1f}",
    ]
    return "| " + " | ".join(cells) + " |"


def render(results: dict) -> str:
    """The README block: one row per committed run, in the order they were recorded."""
    head = [
        "| run | rate / deadline | pedestrians / robots | late cycles [95 % CI] "
        "| planned | braked for time | idle cycle p50 / p99 [ms] "
        "| track -> command p50 / p99 [ms] | planning limit | load at start |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    runs = results["runs"]
    lines = [*head, *(_row(run) for run in runs)]
    commits = sorted({str(run.get("commit"))[:10] for run in runs})
    dirty = any(run.get("uncommitted_changes", True) for run in runs)
    notes = [
        f"Recorded at commit {', '.join(commits)}"
        + (" (with uncommitted changes)" if dirty else "")
        + f"; {len(runs)} runs, one after another.",
        "",
    ]
    for run in runs:
        cycles, messages = run["cycles"], run["messages"]
        reasons = ", ".join(f"{k} ({v})" for k, v in cycles["fallback_reasons"].items())
        notes.append(
            f"- {run['label']}: {cycles['count']} cycles over {run['settings']['duration_s']:g} s; "
            f"{messages['tracks_received']} of {messages['tracks_sent']} track frames received, "
            f"{messages['rejected_total']} rejected, {messages['commands_lost']} of "
            f"{messages['commands_received']} commands lost; memory "
            f"{run['memory']['rss_after_warmup_mb']:.0f} -> {run['memory']['rss_end_mb']:.0f} MB; "
            f"plan_cycle p50 / p99 {cycles['cycle_ms']['median']:.1f} / "
            f"{cycles['cycle_ms']['p99']:.1f} ms; fallbacks: {reasons or 'none'}."
        )
    return "\n".join([*lines, "", *notes])


def main(argv: list[str] | None = None) -> int:
    """Command line entry point."""
    return table_command(
        argv, description=__doc__.splitlines()[0], results_path=RESULTS_PATH,
        markers=README_MARKERS, what="service table", render=render, load=load_results,
    )  # fmt: skip


if __name__ == "__main__":
    sys.exit(main())
