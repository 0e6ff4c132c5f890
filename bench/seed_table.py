"""The seed's Table III analogue, reproducible: a committed results file and the README tables.

``python -m sinav.bench.seed_table``, run from the repository root, runs, for both crowds
(``replay``: the recording, people do not react; ``reactive``), every bundled sequence and both
scenarios (transit, intervention), 3 robots, every seed of ``--seeds`` with ``--episodes``
each, and writes ``bench/results/seed_table.json``: the commit, the package versions, the
settings, the per-episode non-timing metrics of every planner and the pooled cycle times. It
then renders the README's tables from that file (between the ``seed-table`` markers). Every
run is resumable: each crowd, sequence, scenario and seed has its own folder under ``--work``.

``--render`` rewrites the README's tables from the committed results without running anything;
``--check`` only compares them (exit 1 when they differ); ``--print`` prints them.

Statistics (:mod:`sinav.bench.stats`): every cell is the mean over episodes with a seeded
percentile-bootstrap 95 % interval; the paired tables compare sinav with each baseline on the
same episodes (two-sided Wilcoxon signed-rank test).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

from sinav.bench import stats
from sinav.bench.controllers import controller_spec
from sinav.bench.replay import TIMING_KEYS, ReplayConfig
from sinav.bench.tables import load_json, table_command
from sinav.data import BUNDLED_SEQUENCES

__all__ = [
    "CROWDS",
    "Column",
    "PLANNERS",
    "README_MARKERS",
    "RESULTS_PATH",
    "cell_records",
    "code_state",
    "episode_groups",
    "interval",
    "load_results",
    "matrix_options",
    "matrix_runner",
    "paired_cell",
    "pooled_episodes",
    "render",
    "replay_config",
    "run",
    "run_cells",
    "timing_cell",
    "write_results",
]

RESULTS_PATH = Path("bench/results/seed_table.json")
"""The committed results, relative to the repository root (run the command from there)."""
README_MARKERS = (
    "<!-- seed-table:begin (python -m sinav.bench.seed_table --render; do not edit) -->",
    "<!-- seed-table:end -->",
)
CROWDS: tuple[str, ...] = ("replay", "reactive")
SCENARIOS: tuple[str, ...] = ("transit", "intervention")
PLANNERS: dict[str, tuple[str, ...]] = {
    "transit": ("sinav", "sinav-nosocial", "orca", "straight"),
    "intervention": (
        "sinav",
        "sinav-fixed-s",
        "sinav-nosocial",
        "orca-guard",
        "orca",
        "straight",
        "none",
    ),  # fmt: skip
}
"""Planners per scenario, in table order."""
HEADLINE: dict[str, tuple[tuple[str, str], ...]] = {
    "transit": (
        ("passive_safety_violations", "passive-safety violations"),
        ("contacts", "contacts"),
        ("time_to_goal_s", "time to goal [s]"),
    ),
    "intervention": (
        ("intrusions", "zone intrusions"),
        ("passive_safety_violations", "passive-safety violations"),
    ),
}
"""The metrics of the headline claims (lower is better), per scenario."""
FORMAT = 1


def replay_config(
    *, crowd: str, sequence: str, scenario: str, seed: int, episodes: int, s_min: float
) -> ReplayConfig:
    """The replay of one cell of the matrix (3 robots, the package defaults otherwise)."""
    return ReplayConfig(
        data=sequence, scenario=scenario, crowd=crowd, robots=3, planners=PLANNERS[scenario],
        s_min=s_min, episodes=episodes, seed=seed,
    )  # fmt: skip


# ----------------------------------------------------------------------------- running
def _git(*args: str) -> str | None:
    try:
        done = subprocess.run(
            ["git", *args], capture_output=True, text=True, check=True, timeout=30
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return done.stdout.strip()


def code_state(
    folders: tuple[str, ...] = ("edm", "prediction", "mpc", "sinav", "bench"),
) -> dict:
    """The commit results come from and whether ``folders`` had uncommitted changes."""
    status = _git("status", "--porcelain", "--untracked-files=no", "--", *folders,
                  ":!bench/results")  # fmt: skip
    return {"commit": _git("rev-parse", "HEAD"), "uncommitted_changes": bool(status)}


def cell_records(outcome, cell: dict) -> tuple[list[dict], dict]:
    """Per-episode non-timing metrics of one run (each tagged with ``cell``), and its timing."""
    episodes, timing = [], {}
    for record in outcome.report["episodes"]:
        metrics = {k: v for k, v in record["metrics"].items() if k not in TIMING_KEYS}
        episodes.append(
            {**cell, "index": record["episode"]["index"], "planner": record["planner"],
             "metrics": metrics}
        )  # fmt: skip
    for planner, summary in outcome.report["summary"].items():
        timing[planner] = {
            name: summary[name] for name in ("cycle_ms", "wall_s", "sim_time_s", "realtime_factor")
        }
    return episodes, timing


def run_cells(
    cells: Iterable[tuple[dict, ReplayConfig, Path]],
    *,
    jobs: int,
    progress: bool,
    command: str,
    settings: dict,
) -> dict:
    """Run each ``(cell, config, folder)`` resumably; the results document of them all.

    Each cell's episodes are tagged with its ``cell`` keys; ``settings`` and ``command`` are
    recorded with the commit, the packages and the machine.
    """
    from sinav.bench.runner import environment, run_replay, sigterm_as_interrupt

    started = time.perf_counter()
    records, timing = [], []
    with sigterm_as_interrupt():
        for cell, config, out in cells:
            outcome = run_replay(config, out, jobs=jobs, progress=progress, plots=False)
            cell_episodes, cell_timing = cell_records(outcome, cell)
            records.extend(cell_episodes)
            timing.append({**cell, "planners": cell_timing})
    environment_now = environment()
    return {
        "format": FORMAT,
        **code_state(),
        "command": command,
        "settings": settings,
        "packages": environment_now["packages"],
        "machine": {k: environment_now[k] for k in ("python", "platform", "cpu", "cpu_count")},
        "wall_s": time.perf_counter() - started,
        "timing": timing,
        "episodes": records,
    }


def run(
    *, seeds: Iterable[int], episodes: int, jobs: int, work: Path, s_min: float, progress: bool
) -> dict:
    """Run the matrix (resumably under ``work``) and return the results document."""
    seeds = tuple(int(s) for s in seeds)

    def cells() -> Iterable[tuple[dict, ReplayConfig, Path]]:
        for crowd in CROWDS:
            for sequence in BUNDLED_SEQUENCES:
                for scenario in SCENARIOS:
                    for seed in seeds:
                        cell = {"crowd": crowd, "sequence": sequence, "scenario": scenario,
                                "seed": seed}  # fmt: skip
                        config = replay_config(**cell, episodes=episodes, s_min=s_min)
                        yield cell, config, work / crowd / f"{sequence}_{scenario}_seed{seed}"

    settings = {
        "seeds": list(seeds), "episodes": episodes, "s_min": s_min, "robots": 3,
        "crowds": list(CROWDS), "sequences": list(BUNDLED_SEQUENCES),
        "planners": {k: list(v) for k, v in PLANNERS.items()},
    }  # fmt: skip
    return run_cells(
        cells(), jobs=jobs, progress=progress, settings=settings,
        command="python -m sinav.bench.seed_table " + " ".join(sys.argv[1:]),
    )  # fmt: skip


def write_results(results: dict, path: Path) -> None:
    """Write the results document: the header indented, one episode per line."""
    path.parent.mkdir(parents=True, exist_ok=True)
    head = {k: v for k, v in results.items() if k not in ("episodes", "timing")}
    text = json.dumps(head, indent=1, sort_keys=True)[:-2]
    rows = [json.dumps(item, sort_keys=True) for item in results["timing"]]
    text += ',\n "timing": [\n  ' + ",\n  ".join(rows) + "\n ],"
    rows = [json.dumps(item, sort_keys=True) for item in results["episodes"]]
    text += '\n "episodes": [\n  ' + ",\n  ".join(rows) + "\n ]\n}\n"
    path.write_text(text)


def load_results(path: Path = RESULTS_PATH) -> dict:
    """The results document at ``path``."""
    return load_json(path)


# ----------------------------------------------------------------------------- rendering
@dataclass(frozen=True, slots=True)
class Column:
    """A table column: its header and the cell of a planner's episodes (and their context)."""

    header: str
    cell: Callable[[list[dict], dict | None], str]


def _values(episodes: list[dict], metric: str) -> list:
    return [e["metrics"][metric] for e in episodes]


def interval(values: list, *, digits: int = 2, scale: float = 1.0, median: bool = False) -> str:
    """``mean [low, high]`` (or the median), seeded bootstrap 95 % interval; ``-`` if none."""
    estimate = stats.bootstrap_median if median else stats.bootstrap_mean
    found = estimate([None if v is None else scale * v for v in values])
    if found is None:
        return "-"
    return f"{found.mean:.{digits}f} [{found.low:.{digits}f}, {found.high:.{digits}f}]"


def _metric(name: str, digits: int = 2, scale: float = 1.0) -> Callable:
    return lambda episodes, _context: interval(_values(episodes, name), digits=digits, scale=scale)


def _bool_metric(name: str) -> Callable:
    def cell(episodes: list[dict], _context) -> str:
        values = [None if v is None else float(v) for v in _values(episodes, name)]
        return interval(values, digits=0, scale=100.0).replace("]", "] %", 1)

    return cell


def _relative(episodes: list[dict], base: dict) -> list:
    result = []
    for e in episodes:
        t = e["metrics"]["time_to_goal_s"]
        ref = base.get(e["key"])
        result.append(None if t is None or ref is None or ref <= 0 else 100.0 * (t - ref) / ref)
    return result


def _additional_vs_orca(episodes: list[dict], context: dict | None) -> str:
    base = {k: e["metrics"]["time_to_goal_s"] for k, e in context["orca"].items()}
    return interval(_relative(episodes, base), digits=1) + " %"


def _median_vs_orca(episodes: list[dict], context: dict | None) -> str:
    base = {k: e["metrics"]["time_to_goal_s"] for k, e in context["orca"].items()}
    return interval(_relative(episodes, base), digits=1, median=True) + " %"


def _additional_vs_ideal(episodes: list[dict], _context) -> str:
    base = {e["key"]: e["metrics"]["ideal_time_s"] for e in episodes}
    return interval(_relative(episodes, base), digits=1) + " %"


def _difference(other: str, sign: int) -> Callable:
    def cell(episodes: list[dict], context: dict | None) -> str:
        base = context[other]
        values = [
            sign * (base[e["key"]]["metrics"]["intrusions"] - e["metrics"]["intrusions"])
            if e["key"] in base else None
            for e in episodes
        ]  # fmt: skip
        return interval(values)

    return cell


def _personal_space(episodes: list[dict], _context) -> str:
    return interval([e["metrics"]["personal_space_intrusions"]["personal"] for e in episodes])


SAFETY_COLUMNS = (
    Column("success", _bool_metric("success")),
    Column("contacts", _metric("contacts")),
    Column("passive-safety violations", _metric("passive_safety_violations")),
    Column("of them unwarned", _metric("unwarned_violations")),
    Column("robot-caused (closing speed)", _metric("robot_caused_contacts")),
    Column("time in contact [s]", _metric("time_in_contact_s")),
    Column("min clearance [m]", _metric("min_clearance_m")),
    Column("robot-robot contacts", _metric("robot_robot_contacts")),
)
TRANSIT_COLUMNS = (
    Column("time to goal [s]", _metric("time_to_goal_s", 1)),
    Column("additional time vs ORCA", _additional_vs_orca),
    Column("median of it", _median_vs_orca),
    Column("additional time vs ideal", _additional_vs_ideal),
    Column("s >= s_min [% of steps]", _metric("s_min_satisfied_fraction", 1, 100.0)),
)
INTERVENTION_COLUMNS = (
    Column("zone intrusions", _metric("intrusions")),
    Column("intrusions avoided (vs none)", _difference("none", +1)),
    Column("intrusions vs orca-guard", _difference("orca-guard", -1)),
    Column("personal-space intrusions (< 1.2 m)", _personal_space),
    Column("s >= s_min [% of steps]", _metric("s_min_satisfied_fraction", 1, 100.0)),
)


def episode_groups(results: dict) -> dict[tuple[str, str, str], dict[str, dict[str, dict]]]:
    """Episodes by (crowd, sequence, scenario) -> planner -> episode key ``seed/index``."""
    grouped: dict = {}
    for episode in results["episodes"]:
        key = f"{episode['seed']}/{episode['index']}"
        cell = (episode["crowd"], episode["sequence"], episode["scenario"])
        grouped.setdefault(cell, {}).setdefault(episode["planner"], {})[key] = {
            **episode, "key": key,
        }  # fmt: skip
    return grouped


def timing_cell(results: dict, crowd: str, sequence: str, scenario: str, planner: str) -> str:
    """Worst seed's cycle p50 / p99 / max [ms] and the pooled real-time factor of a cell."""
    samples = [
        t["planners"][planner] for t in results["timing"]
        if (t["crowd"], t["sequence"], t["scenario"]) == (crowd, sequence, scenario)
        and planner in t["planners"]
    ]  # fmt: skip
    if not samples or samples[0]["cycle_ms"]["p50"] is None:
        return "- | -"
    worst = {k: max(s["cycle_ms"][k] for s in samples) for k in ("p50", "p99", "max")}
    wall = sum(s["wall_s"] for s in samples)
    simulated = sum(s["sim_time_s"] for s in samples)
    return f"{worst['p50']:.1f} / {worst['p99']:.1f} / {worst['max']:.1f} | {simulated / wall:.0f}"


def _crowd_name(crowd: str) -> str:
    return {"replay": "recorded", "reactive": "reactive"}[crowd]


def _table(
    results: dict, scenario: str, columns, *, timing: bool = False, no_robots: bool = False
) -> list[str]:
    headers = ["crowd", "sequence", "planner", *(c.header for c in columns)]
    if timing:
        headers += ["cycle p50 / p99 / max [ms] (worst seed)", "x real time"]
    lines = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    groups = episode_groups(results)
    for crowd in CROWDS:
        for sequence in results["settings"]["sequences"]:
            planners = groups.get((crowd, sequence, scenario), {})
            for planner in PLANNERS[scenario]:
                if (planner == "none" and not no_robots) or planner not in planners:
                    continue
                episodes = list(planners[planner].values())
                cells = [c.cell(episodes, planners) for c in columns]
                if timing:
                    cells.append(timing_cell(results, crowd, sequence, scenario, planner))
                label = controller_spec(planner).label(scenario)
                lines.append(
                    f"| {_crowd_name(crowd)} | {sequence} | {label} | " + " | ".join(cells) + " |"
                )
    return lines


def paired_cell(sinav: dict[str, dict], other: dict[str, dict], metric: str) -> str:
    """Mean difference ``sinav - other`` on shared episode keys, lower/higher counts, p."""
    a = {k: e["metrics"][metric] for k, e in sinav.items()}
    b = {k: e["metrics"][metric] for k, e in other.items()}
    test = stats.paired_test(a, b)
    if test is None:
        return "-"
    p = "-" if test.p_value is None else f"{test.p_value:.2g}"
    return f"{test.mean_difference:+.2f} ({test.lower}/{test.higher}) p={p}"


def _baselines(scenario: str, metric: str) -> list[str]:
    return [
        p for p in PLANNERS[scenario] if p != "sinav" and (p != "none" or metric == "intrusions")
    ]


def _paired_table(results: dict, scenario: str) -> list[str]:
    baselines = [p for p in PLANNERS[scenario] if p != "sinav"]
    labels = [controller_spec(p).label(scenario) for p in baselines]
    headers = ["crowd", "sequence", "metric", *(f"vs {label}" for label in labels)]
    lines = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    groups = episode_groups(results)
    for crowd in CROWDS:
        for sequence in results["settings"]["sequences"]:
            planners = groups.get((crowd, sequence, scenario), {})
            if "sinav" not in planners:
                continue
            for metric, name in HEADLINE[scenario]:
                cells = [
                    paired_cell(planners["sinav"], planners[p], metric)
                    if p in planners and p in _baselines(scenario, metric) else "-"
                    for p in baselines
                ]  # fmt: skip
                lines.append(
                    f"| {_crowd_name(crowd)} | {sequence} | {name} | " + " | ".join(cells) + " |"
                )
    return lines


def pooled_episodes(results: dict, scenario: str, crowd: str, planner: str) -> dict[str, dict]:
    """One planner's episodes of every sequence, keyed ``sequence/seed/index``."""
    pooled = {}
    for (c, sequence, s), planners in episode_groups(results).items():
        if (c, s) == (crowd, scenario) and planner in planners:
            pooled.update({f"{sequence}/{k}": e for k, e in planners[planner].items()})
    return pooled


def _headline_table(results: dict, scenario: str) -> list[str]:
    baselines = [p for p in PLANNERS[scenario] if p != "sinav"]
    labels = [controller_spec(p).label(scenario) for p in baselines]
    headers = ["crowd", "metric (per episode)", "sinav", *labels]
    lines = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    for crowd in CROWDS:
        sinav = pooled_episodes(results, scenario, crowd, "sinav")
        if not sinav:
            continue
        for metric, name in HEADLINE[scenario]:
            cells = [interval([e["metrics"][metric] for e in sinav.values()])]
            for planner in baselines:
                other = pooled_episodes(results, scenario, crowd, planner)
                if planner not in _baselines(scenario, metric) or not other:
                    cells.append("-")
                    continue
                theirs = interval([e["metrics"][metric] for e in other.values()])
                cells.append(f"{theirs}; {paired_cell(sinav, other, metric)}")
            lines.append(f"| {_crowd_name(crowd)} | {name} | " + " | ".join(cells) + " |")
    return lines


def _preamble(results: dict) -> list[str]:
    settings = results["settings"]
    packages = ", ".join(f"{k} {v}" for k, v in sorted(results["packages"].items()) if v)
    commit = (results.get("commit") or "unknown")[:10]
    dirty = " with uncommitted changes" if results.get("uncommitted_changes") else ""
    return [
        f"From `bench/results/seed_table.json` (commit {commit}{dirty}; {packages}): "
        f"{len(settings['seeds'])} seeds ({', '.join(map(str, settings['seeds']))}) x "
        f"{settings['episodes']} episodes per crowd, sequence and scenario, "
        f"{settings['robots']} robots, s_min = {settings['s_min']}; the full run took "
        f"{results['wall_s'] / 60:.0f} min on {results['machine']['cpu_count']} cores. Cells: "
        "mean per episode [bootstrap 95 % interval]. Paired cells: mean of sinav minus the "
        "baseline on the same episodes (episodes where sinav was lower/higher), two-sided "
        "Wilcoxon signed-rank p-value.",
    ]


def render(results: dict) -> str:
    """The README's tables (Markdown) from a results document."""
    blocks = [
        _preamble(results),
        ["Transit, headline (all sequences pooled; lower is better; baseline cells: its mean "
         "[interval]; paired sinav - baseline):", "", *_headline_table(results, "transit")],
        ["Intervention, headline (the same):", "", *_headline_table(results, "intervention")],
        ["Transit, safety:", "", *_table(results, "transit", SAFETY_COLUMNS)],
        ["Transit, efficiency and invisibility:", "",
         *_table(results, "transit", TRANSIT_COLUMNS, timing=True)],
        ["Intervention, safety:", "", *_table(results, "intervention", SAFETY_COLUMNS)],
        ["Intervention, deterrence:", "",
         *_table(results, "intervention", INTERVENTION_COLUMNS, no_robots=True)],
        ["Transit, paired with each baseline:", "", *_paired_table(results, "transit")],
        ["Intervention, paired with each baseline:", "", *_paired_table(results, "intervention")],
    ]  # fmt: skip
    return "\n\n".join("\n".join(block) for block in blocks)


def matrix_options(work: str) -> Callable[[argparse.ArgumentParser], None]:
    """The options of a replay-matrix command (seeds, episodes, jobs, s_min, run folders)."""

    def configure(parser: argparse.ArgumentParser) -> None:
        parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
        parser.add_argument("--episodes", type=int, default=10)
        parser.add_argument("--jobs", type=int, default=1)
        parser.add_argument("--s-min", type=float, default=0.8)
        parser.add_argument("--work", type=Path, default=Path(work), help="run folders")
        parser.add_argument("--quiet", action="store_true")

    return configure


def matrix_runner(run: Callable[..., dict]) -> Callable[[argparse.Namespace], dict]:
    """``run`` (a matrix's) called with the options of :func:`matrix_options`."""

    def run_matrix(args: argparse.Namespace) -> dict:
        return run(
            seeds=args.seeds, episodes=args.episodes, jobs=args.jobs, work=args.work,
            s_min=args.s_min, progress=not args.quiet,
        )  # fmt: skip

    return run_matrix


def main(argv: list[str] | None = None) -> int:
    """Command line entry point."""
    return table_command(
        argv, description=__doc__.splitlines()[0], results_path=RESULTS_PATH,
        markers=README_MARKERS, what="tables", render=render, run=matrix_runner(run),
        configure=matrix_options("seed-table"), write=write_results, load=load_results,
    )  # fmt: skip


if __name__ == "__main__":
    sys.exit(main())
