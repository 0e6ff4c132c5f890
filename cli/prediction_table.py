"""The prediction accuracy tables of the README, from committed ``sinav predict-eval`` reports.

``python -m sinav.cli.prediction_table``, run from the repository root, runs
``sinav predict-eval --json`` on every bundled sequence three ways: ``--model interaction``
(leave-one-sequence-out: the interaction priors and the Kalman noise fitted on the other two),
the Kalman predictor alone (``--noise split``: cross-fitted within the sequence), and, for
zara01, ``--model interaction --noise self`` (in-sample: what the model family can reach there
at best). It writes ``bench/results/prediction_eval.json`` and renders the README's tables
between the ``prediction-table`` markers. The reports are deterministic: the same code and
packages give the same numbers, so the committed file can be checked exactly.

``--render`` rewrites the README's tables from the committed reports, ``--check`` only
compares (exit 1 when they differ), ``--print`` prints them.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

from sinav.bench.seed_table import code_state
from sinav.bench.tables import load_json, table_command
from sinav.cli import predict_eval
from sinav.cli.reports import report_for
from sinav.data import BUNDLED_SEQUENCES

__all__ = ["README_MARKERS", "RESULTS_PATH", "RUNS", "load_results", "render", "run"]

RESULTS_PATH = Path("bench/results/prediction_eval.json")
"""The committed reports, relative to the repository root (run the command from there)."""
README_MARKERS = (
    "<!-- prediction-table:begin (python -m sinav.cli.prediction_table --render; do not edit) -->",
    "<!-- prediction-table:end -->",
)
RUNS: dict[str, tuple[str, ...]] = {
    "interaction": ("--model", "interaction"),
    "kalman": ("--model", "kalman"),
}
"""The ``predict-eval`` options of each run on every bundled sequence."""
IN_SAMPLE = ("zara01", ("--model", "interaction", "--noise", "self"))
"""The in-sample run: the sequence and its options."""
ADE_FDE_TARGET = -10.0
"""Issue 14's target: ADE and FDE at least 10 % below constant velocity [%]."""
COVERAGE_TARGET = (0.92, 0.97)
"""Issue 14's target: 95 % coverage within this band at every step of the horizon."""


def _portable(report: dict[str, Any], sequence: str) -> dict[str, Any]:
    """The report with the machine's data path replaced by the bundled sequence's name."""
    return {**report, "data": sequence}


def run() -> dict:
    """Every run on every bundled sequence: the results document."""
    reports: dict[str, dict[str, Any]] = {name: {} for name in RUNS}
    for sequence in BUNDLED_SEQUENCES:
        for name, options in RUNS.items():
            report = report_for(predict_eval, ["--data", sequence, *options])
            reports[name][sequence] = _portable(report, sequence)
    sequence, options = IN_SAMPLE
    in_sample = _portable(report_for(predict_eval, ["--data", sequence, *options]), sequence)
    return {
        "format": 1,
        **code_state(("edm", "prediction", "sinav", "cli")),
        "command": "python -m sinav.cli.prediction_table",
        "runs": {name: list(options) for name, options in RUNS.items()},
        "reports": reports,
        "in_sample": {"options": list(options), "report": in_sample},
    }


def load_results(path: Path = RESULTS_PATH) -> dict:
    """The results document at ``path``."""
    return load_json(path)


# ----------------------------------------------------------------------------- rendering
def _three(values: list[float], digits: int = 3) -> str:
    """``a / b / c``, the smallest in bold."""
    best = min(range(len(values)), key=lambda i: values[i])
    cells = [f"{v:.{digits}f}" for v in values]
    cells[best] = f"**{cells[best]}**"
    return " / ".join(cells)


def _span(values: list[float]) -> str:
    return f"{min(values):.3f}-{max(values):.3f}"


def _change(ours: float, reference: float) -> float:
    return 100.0 * (ours - reference) / reference


def _interaction_table(reports: dict[str, dict]) -> list[str]:
    lines = [
        "| scored (fitted on the other two) | windows | ADE interaction / Kalman / CV [m] "
        "| FDE interaction / Kalman / CV [m] | coverage95 per step (min-max) | NLL |",
        "|---|---|---|---|---|---|",
    ]
    for sequence, r in reports.items():
        ade = [r["interaction"]["ade"], r["kf"]["ade"], r["cv"]["ade"]]
        fde = [r["interaction"]["fde"], r["kf"]["fde"], r["cv"]["fde"]]
        lines.append(
            f"| {sequence} ({' + '.join(r['fitted_on'])}) | {r['windows']} | {_three(ade)} | "
            f"{_three(fde)} | {_span(r['interaction']['coverage_by_step'])} | "
            f"{r['interaction']['nll']:.3f} |"
        )
    return lines


def _targets(reports: dict[str, dict]) -> list[str]:
    low, high = COVERAGE_TARGET
    lines = [
        f"Against the targets (ADE and FDE at least {-ADE_FDE_TARGET:.0f} % below CV; 95 % "
        f"coverage within [{low}, {high}] at every step):",
        "",
    ]
    for sequence, r in reports.items():
        ade = _change(r["interaction"]["ade"], r["cv"]["ade"])
        fde = _change(r["interaction"]["fde"], r["cv"]["fde"])
        accurate = ade <= ADE_FDE_TARGET and fde <= ADE_FDE_TARGET
        steps = r["interaction"]["coverage_by_step"]
        outside = [k + 1 for k, c in enumerate(steps) if not low <= c <= high]
        plural = "s" if len(outside) > 1 else ""
        calibrated = f"not met at step{plural} {', '.join(map(str, outside))}" if outside else "met"
        lines.append(
            f"- {sequence}: ADE {ade:+.0f} %, FDE {fde:+.0f} % against CV "
            f"({'met' if accurate else 'not met'}); coverage per step {_span(steps)} "
            f"({calibrated})."
        )
    return lines


def _calibration_table(reports: dict[str, dict]) -> list[str]:
    lines = [
        "| scored | coverage95 per step, interaction / Kalman | pooled over the steps "
        "| NLL interaction / Kalman |",
        "|---|---|---|---|",
    ]
    for sequence, r in reports.items():
        i, k = r["interaction"], r["kf"]
        lines.append(
            f"| {sequence} | {_span(i['coverage_by_step'])} / {_span(k['coverage_by_step'])} | "
            f"{i['coverage95']:.3f} / {k['coverage95']:.3f} | {i['nll']:.3f} / {k['nll']:.3f} |"
        )
    return lines


def _kalman_table(reports: dict[str, dict]) -> list[str]:
    lines = [
        "| sequence | windows | ADE KF | ADE CV | FDE KF | FDE CV | coverage95 | NLL |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for sequence, r in reports.items():
        kf, cv = r["kf"], r["cv"]
        lines.append(
            f"| {sequence} | {r['windows']} | {kf['ade']:.4f} | {cv['ade']:.4f} | "
            f"{kf['fde']:.4f} | {cv['fde']:.4f} | {kf['coverage95']:.3f} | {kf['nll']:.3f} |"
        )
    return lines


def _in_sample(results: dict) -> str:
    r = results["in_sample"]["report"]
    return (
        f"In-sample bound (`sinav predict-eval --data {r['data']} "
        f"{' '.join(results['in_sample']['options'])} --json`: the interaction model fitted on "
        f"the sequence it is scored on): ADE / FDE {r['interaction']['ade']:.3f} / "
        f"{r['interaction']['fde']:.3f} m against CV's {r['cv']['ade']:.3f} / "
        f"{r['cv']['fde']:.3f} m."
    )


def render(results: dict) -> str:
    """The README's prediction tables (Markdown) from a results document."""
    interaction = results["reports"]["interaction"]
    kalman = results["reports"]["kalman"]
    commit = (results.get("commit") or "unknown")[:10]
    dirty = " with uncommitted changes" if results.get("uncommitted_changes") else ""
    blocks = [
        [f"From `bench/results/prediction_eval.json` (commit {commit}{dirty}), "
         "`sinav predict-eval --data NAME --model interaction --json` for each bundled NAME "
         "(the smallest of the three in bold):", "", *_interaction_table(interaction)],
        _targets(interaction),
        [_in_sample(results)],
        ["Calibration of the two filters on the same windows (leave-one-out runs):", "",
         *_calibration_table(interaction)],
        ["The Kalman predictor alone, cross-fitted within each sequence (`sinav predict-eval "
         "--data NAME --json`, `--noise split`: each sequence's pedestrians cut into two blocks "
         "by start time, each block scored with noise fitted on the other):", "",
         *_kalman_table(kalman)],
    ]  # fmt: skip
    return "\n\n".join("\n".join(block) for block in blocks)


def main(argv: list[str] | None = None) -> int:
    """Command line entry point."""
    return table_command(
        argv, description=__doc__.splitlines()[0], results_path=RESULTS_PATH,
        markers=README_MARKERS, what="prediction tables", render=render,
        run=lambda _args: run(),
    )  # fmt: skip


if __name__ == "__main__":
    sys.exit(main())
