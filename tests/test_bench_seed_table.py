"""The seed's Table III analogue: committed results and the README tables rendered from them.

A recomputation of two committed episodes must match their non-timing metrics exactly.
"""

import functools
import json
import math
from pathlib import Path

import pytest

from sinav.bench import seed_table, tables
from sinav.bench.replay import TIMING_KEYS, load_scene, run_episode
from sinav.bench.scenarios import make_episode
from sinav.bench.stats import bootstrap_mean

ROOT = Path(__file__).resolve().parents[1]


@functools.cache
def _committed() -> dict:
    return seed_table.load_results(ROOT / seed_table.RESULTS_PATH)


def _metrics(**values):
    base = {
        "success": True, "contacts": 0, "passive_safety_violations": 0, "unwarned_violations": 0,
        "robot_caused_contacts": 0, "time_in_contact_s": 0.0, "min_clearance_m": 0.5,
        "robot_robot_contacts": 0, "time_to_goal_s": 10.0, "ideal_time_s": 8.0,
        "s_min_satisfied_fraction": 1.0, "intrusions": 3,
        "personal_space_intrusions": {"intimate": 0, "personal": 1, "social": 2},
    }  # fmt: skip
    base.update(values)
    return base


def _synthetic() -> dict:
    episodes = []
    for crowd in seed_table.CROWDS:
        for scenario, planners in seed_table.PLANNERS.items():
            for planner in planners:
                for seed in (0, 1):
                    for index in range(3):
                        contacts = index + (2 if planner == "straight" else 0)
                        episodes.append({
                            "crowd": crowd, "sequence": "zara01", "scenario": scenario,
                            "seed": seed, "index": index, "planner": planner,
                            "metrics": _metrics(contacts=contacts,
                                                passive_safety_violations=contacts,
                                                time_to_goal_s=10.0 + index + seed),
                        })  # fmt: skip
    return {
        "format": 1, "commit": "0123456789abcdef", "uncommitted_changes": False,
        "settings": {"seeds": [0, 1], "episodes": 3, "s_min": 0.7, "robots": 3,
                     "sequences": ["zara01"]},
        "packages": {"numpy": "2"}, "machine": {"cpu_count": 2}, "wall_s": 120.0,
        "timing": [], "episodes": episodes,
    }  # fmt: skip


def test_results_round_trip_and_render(tmp_path):
    results = _synthetic()
    path = tmp_path / "results.json"
    seed_table.write_results(results, path)
    assert seed_table.load_results(path) == results
    text = seed_table.render(results)
    assert text == seed_table.render(seed_table.load_results(path))  # deterministic
    assert "commit 0123456789" in text and "2 seeds (0, 1) x 3 episodes" in text
    # a safety row: contacts 0, 1, 2 per seed -> mean 1 with the seeded bootstrap interval
    expected = bootstrap_mean([0, 1, 2, 0, 1, 2])
    row = next(
        line for line in text.splitlines() if line.startswith("| recorded | zara01 | sinav |")
    )
    assert f"{expected.mean:.2f} [{expected.low:.2f}, {expected.high:.2f}]" in row
    assert "| reactive | zara01 | orca (naive) |" in text  # the naive guards, labelled
    # paired: straight has 2 more contacts on every one of the 6 episodes
    paired = next(
        line for line in text.splitlines()
        if line.startswith("| recorded | zara01 | contacts |")
    )  # fmt: skip
    # six tied differences: the normal approximation with tie correction, by hand
    z = (21 - 10.5) / math.sqrt(6 * 7 * 13 / 24 - (6**3 - 6) / 48)
    assert f"-2.00 (6/0) p={math.erfc(z / math.sqrt(2)):.2g}" in paired


def test_readme_markers_are_required_and_updated(tmp_path):
    begin, end = seed_table.README_MARKERS
    readme = tmp_path / "README.md"
    readme.write_text(f"intro\n{begin}\nold\n{end}\noutro\n")
    markers = seed_table.README_MARKERS
    assert not tables.update_readme("new", readme=readme, check=True, markers=markers)
    assert "old" in readme.read_text()  # check never writes
    assert not tables.update_readme("new", readme=readme, markers=markers)
    assert readme.read_text() == f"intro\n{begin}\nnew\n{end}\noutro\n"
    assert tables.update_readme("new", readme=readme, check=True, markers=markers)
    readme.write_text("no markers\n")
    with pytest.raises(ValueError, match="markers"):
        tables.update_readme("new", readme=readme, markers=markers)


def test_the_readme_tables_are_the_committed_results():
    block = seed_table.render(_committed())
    assert tables.update_readme(
        block, readme=ROOT / "README.md", check=True, markers=seed_table.README_MARKERS
    ), (
        "README tables differ from bench/results/seed_table.json: run "
        "python -m sinav.bench.seed_table --render"
    )


def test_the_committed_results_cover_the_matrix():
    committed = _committed()
    settings = committed["settings"]
    assert len(settings["seeds"]) >= 3 and settings["episodes"] >= 10
    cells = {
        (e["crowd"], e["sequence"], e["scenario"], e["planner"]) for e in committed["episodes"]
    }
    for crowd in seed_table.CROWDS:
        for sequence in settings["sequences"]:
            for scenario, planners in seed_table.PLANNERS.items():
                for planner in planners:
                    assert (crowd, sequence, scenario, planner) in cells
    assert committed["commit"] and committed["packages"]["numpy"]


def _recompute(entry: dict) -> dict:
    settings = _committed()["settings"]
    config = seed_table.replay_config(
        crowd=entry["crowd"], sequence=entry["sequence"], scenario=entry["scenario"],
        seed=entry["seed"], episodes=settings["episodes"], s_min=settings["s_min"],
    )  # fmt: skip
    scene = load_scene(config)
    episode = make_episode(
        scene.recorded, scene.geometry, config.scenario_config, seed=entry["seed"],
        index=entry["index"],
    )  # fmt: skip
    result = run_episode(scene, config, episode, entry["planner"])
    metrics = {k: v for k, v in result.metrics.items() if k not in TIMING_KEYS}
    return json.loads(json.dumps(metrics))


@pytest.mark.parametrize(
    "wanted",
    [
        {"crowd": "replay", "sequence": "zara01", "scenario": "transit", "planner": "sinav"},
        {"crowd": "replay", "sequence": "seq_eth", "scenario": "intervention", "planner": "sinav"},
        {
            "crowd": "reactive",
            "sequence": "seq_hotel",
            "scenario": "intervention",
            "planner": "orca-guard",
        },
    ],  # fmt: skip
    ids=[
        "sinav-transit-recorded",
        "sinav-intervention-recorded",
        "orca-guard-intervention-reactive",
    ],
)
def test_committed_episodes_recompute_exactly(wanted):
    entry = next(
        e for e in _committed()["episodes"]
        if all(e[k] == v for k, v in wanted.items()) and e["seed"] == 1 and e["index"] == 3
    )  # fmt: skip
    assert _recompute(entry) == entry["metrics"]
