"""Closed loop: the planner with the interaction predictor against constant velocity.

``python -m sinav.bench.predictor_table``, run from the repository root, replays the recorded
crowd (people walk their recorded paths and do not react) on every bundled sequence, transit
and intervention, 3 robots, every seed of ``--seeds`` with ``--episodes`` each, once with the
track bank's Kalman predictor (constant velocity, the default) and once with the interaction
predictor (``PredictionConfig(model="interaction")``, the robots' previous plan as agents).
The same seed draws the same episodes, so the two runs are paired episode by episode. The
settings are the seed table's (:func:`sinav.bench.seed_table.replay_config`), with sinav as
the only planner besides the references the replay always runs (ORCA robots in transit, for
the additional time). It writes ``bench/results/predictor_loop.json`` and renders the README
table between the ``predictor-table`` markers.

``--render`` rewrites the README table from the committed results, ``--check`` only compares
(exit 1 when they differ), ``--print`` prints it.
"""

from __future__ import annotations

import dataclasses
import sys
from collections.abc import Iterable
from pathlib import Path

from sinav.bench import seed_table
from sinav.bench.replay import ReplayConfig
from sinav.bench.tables import table_command
from sinav.data import BUNDLED_SEQUENCES

__all__ = [
    "PREDICTORS",
    "README_MARKERS",
    "RESULTS_PATH",
    "SCENARIOS",
    "load_results",
    "render",
    "replay_config",
    "run",
]

RESULTS_PATH = Path("bench/results/predictor_loop.json")
"""The committed results, relative to the repository root (run the command from there)."""
README_MARKERS = (
    "<!-- predictor-table:begin (python -m sinav.bench.predictor_table --render; do not edit) -->",
    "<!-- predictor-table:end -->",
)
PREDICTORS: tuple[str, ...] = ("kalman", "interaction")
"""The track bank's predictors compared, the reference first."""
SCENARIOS: tuple[str, ...] = ("transit", "intervention")
CROWD = "replay"
"""The recorded crowd: nobody reacts, so a prediction of reactions can only show its cost."""
PAIRED: dict[str, tuple[tuple[str, str], ...]] = {
    "transit": (
        ("contacts", "contacts"),
        ("passive_safety_violations", "passive-safety violations"),
        ("time_to_goal_s", "time to goal [s]"),
    ),
    "intervention": (
        ("contacts", "contacts"),
        ("passive_safety_violations", "passive-safety violations"),
        ("min_clearance_m", "min clearance [m] (higher is better)"),
    ),
}
"""The metrics compared episode by episode, per scenario (zone intrusions are left out: in
the recorded crowd nobody reacts, so they are equal by construction)."""


def replay_config(
    *, predictor: str, sequence: str, scenario: str, seed: int, episodes: int, s_min: float
) -> ReplayConfig:
    """One run: the seed table's recorded-crowd cell, sinav only, with ``predictor``."""
    base = seed_table.replay_config(
        crowd=CROWD, sequence=sequence, scenario=scenario, seed=seed, episodes=episodes,
        s_min=s_min,
    )  # fmt: skip
    return dataclasses.replace(base, planners=("sinav",), predictor=predictor)


def run(
    *, seeds: Iterable[int], episodes: int, jobs: int, work: Path, s_min: float, progress: bool
) -> dict:
    """Run every predictor, sequence, scenario and seed (resumably under ``work``)."""
    seeds = tuple(int(s) for s in seeds)

    def cells() -> Iterable[tuple[dict, ReplayConfig, Path]]:
        for predictor in PREDICTORS:
            for sequence in BUNDLED_SEQUENCES:
                for scenario in SCENARIOS:
                    for seed in seeds:
                        cell = {"predictor": predictor, "crowd": CROWD, "sequence": sequence,
                                "scenario": scenario, "seed": seed}  # fmt: skip
                        config = replay_config(
                            predictor=predictor, sequence=sequence, scenario=scenario,
                            seed=seed, episodes=episodes, s_min=s_min,
                        )  # fmt: skip
                        yield cell, config, work / predictor / f"{sequence}_{scenario}_seed{seed}"

    settings = {
        "seeds": list(seeds), "episodes": episodes, "s_min": s_min, "robots": 3, "crowd": CROWD,
        "sequences": list(BUNDLED_SEQUENCES), "predictors": list(PREDICTORS),
    }  # fmt: skip
    return seed_table.run_cells(
        cells(), jobs=jobs, progress=progress, settings=settings,
        command="python -m sinav.bench.predictor_table " + " ".join(sys.argv[1:]),
    )  # fmt: skip


def load_results(path: Path = RESULTS_PATH) -> dict:
    """The results document at ``path``."""
    return seed_table.load_results(path)


# ----------------------------------------------------------------------------- rendering
def _of(results: dict, predictor: str) -> dict:
    """The part of ``results`` that one predictor produced, in the seed table's layout."""
    return {
        **results,
        "episodes": [e for e in results["episodes"] if e["predictor"] == predictor],
        "timing": [t for t in results["timing"] if t["predictor"] == predictor],
    }


COLUMNS: dict[str, tuple[seed_table.Column, ...]] = {
    "transit": (
        seed_table.SAFETY_COLUMNS[0],  # success
        seed_table.SAFETY_COLUMNS[1],  # contacts
        seed_table.SAFETY_COLUMNS[2],  # passive-safety violations
        seed_table.SAFETY_COLUMNS[6],  # min clearance
        seed_table.TRANSIT_COLUMNS[0],  # time to goal
        seed_table.TRANSIT_COLUMNS[1],  # additional time vs ORCA
        seed_table.TRANSIT_COLUMNS[2],  # median of it
    ),
    "intervention": (
        seed_table.SAFETY_COLUMNS[0],
        seed_table.SAFETY_COLUMNS[1],
        seed_table.SAFETY_COLUMNS[2],
        seed_table.SAFETY_COLUMNS[5],  # time in contact
        seed_table.SAFETY_COLUMNS[6],
    ),
}
"""The columns of each scenario's table (the seed table's cells)."""


def _table(results: dict, scenario: str) -> list[str]:
    columns = COLUMNS[scenario]
    headers = ["sequence", "predictor", *(c.header for c in columns),
               "cycle p50 / p99 / max [ms] (worst seed)", "x real time"]  # fmt: skip
    lines = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    parts = {p: _of(results, p) for p in PREDICTORS}
    groups = {p: seed_table.episode_groups(part) for p, part in parts.items()}
    for sequence in results["settings"]["sequences"]:
        for predictor in PREDICTORS:
            planners = groups[predictor].get((CROWD, sequence, scenario), {})
            if "sinav" not in planners:
                continue
            episodes = list(planners["sinav"].values())
            cells = [c.cell(episodes, planners) for c in columns]
            cells.append(seed_table.timing_cell(parts[predictor], CROWD, sequence, scenario,
                                                "sinav"))  # fmt: skip
            lines.append(f"| {sequence} | {predictor} | " + " | ".join(cells) + " |")
    return lines


def _paired_table(results: dict) -> list[str]:
    headers = ["scenario", "metric (per episode)", "kalman", "interaction",
               "interaction - kalman (lower/higher) p"]  # fmt: skip
    lines = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    for scenario in SCENARIOS:
        pooled = {
            p: seed_table.pooled_episodes(_of(results, p), scenario, CROWD, "sinav")
            for p in PREDICTORS
        }
        if not all(pooled.values()):
            continue
        for metric, name in PAIRED[scenario]:
            means = [
                seed_table.interval([e["metrics"][metric] for e in pooled[p].values()])
                for p in PREDICTORS
            ]
            paired = seed_table.paired_cell(pooled["interaction"], pooled["kalman"], metric)
            lines.append(f"| {scenario} | {name} | " + " | ".join([*means, paired]) + " |")
    return lines


def _preamble(results: dict) -> str:
    settings = results["settings"]
    commit = (results.get("commit") or "unknown")[:10]
    dirty = " with uncommitted changes" if results.get("uncommitted_changes") else ""
    return (
        f"From `bench/results/predictor_loop.json` (commit {commit}{dirty}): recorded crowd, "
        f"{len(settings['seeds'])} seeds ({', '.join(map(str, settings['seeds']))}) x "
        f"{settings['episodes']} episodes per sequence and scenario, {settings['robots']} "
        f"robots, s_min = {settings['s_min']}, the same episodes for both predictors; the run "
        f"took {results['wall_s'] / 60:.0f} min on {results['machine']['cpu_count']} cores. "
        "Cells: mean per episode [bootstrap 95 % interval]; cycle times are the replay's own "
        "(prediction included, no deadline), on a shared machine with two replays at once."
    )


def render(results: dict) -> str:
    """The README block (Markdown) from a results document."""
    blocks = [
        [_preamble(results)],
        ["Paired, all sequences pooled (two-sided Wilcoxon signed-rank test):", "",
         *_paired_table(results)],
        ["Transit:", "", *_table(results, "transit")],
        ["Intervention:", "", *_table(results, "intervention")],
    ]  # fmt: skip
    return "\n\n".join("\n".join(block) for block in blocks)


def main(argv: list[str] | None = None) -> int:
    """Command line entry point."""
    return table_command(
        argv, description=__doc__.splitlines()[0], results_path=RESULTS_PATH,
        markers=README_MARKERS, what="predictor table", render=render,
        run=seed_table.matrix_runner(run),
        configure=seed_table.matrix_options("predictor-table"), write=seed_table.write_results,
        load=load_results,
    )  # fmt: skip


if __name__ == "__main__":
    sys.exit(main())
