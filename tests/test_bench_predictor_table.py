"""Closed loop, interaction predictor against constant velocity: results and README table.

A recomputation of a committed interaction-predictor episode must match its non-timing
metrics exactly.
"""

import functools
import json
import math
from pathlib import Path

from sinav.bench import predictor_table, seed_table, tables
from sinav.bench.replay import TIMING_KEYS, load_scene, run_episode
from sinav.bench.scenarios import make_episode
from sinav.data import BUNDLED_SEQUENCES

ROOT = Path(__file__).resolve().parents[1]


@functools.cache
def _committed() -> dict:
    return predictor_table.load_results(ROOT / predictor_table.RESULTS_PATH)


def _metrics(**values):
    base = {
        "success": True, "contacts": 0, "passive_safety_violations": 0, "unwarned_violations": 0,
        "robot_caused_contacts": 0, "time_in_contact_s": 0.0, "min_clearance_m": 0.5,
        "robot_robot_contacts": 0, "time_to_goal_s": 10.0, "ideal_time_s": 8.0,
        "s_min_satisfied_fraction": 1.0, "intrusions": 3,
    }  # fmt: skip
    base.update(values)
    return base


def _synthetic() -> dict:
    episodes, timing = [], []
    for predictor in predictor_table.PREDICTORS:
        for scenario in predictor_table.SCENARIOS:
            for seed in (0, 1):
                cell = {"predictor": predictor, "crowd": "replay", "sequence": "zara01",
                        "scenario": scenario, "seed": seed}  # fmt: skip
                for index in range(3):
                    extra = 1 if predictor == "interaction" else 0
                    for planner in ("sinav", "orca"):
                        episodes.append({
                            **cell, "index": index, "planner": planner,
                            "metrics": _metrics(contacts=index + extra,
                                                time_to_goal_s=10.0 + index + seed),
                        })  # fmt: skip
                cycle = {"p50": 10.0 + extra, "p99": 20.0, "max": 30.0 + seed}
                timing.append({**cell, "planners": {"sinav": {
                    "cycle_ms": cycle, "wall_s": 2.0, "sim_time_s": 40.0,
                    "realtime_factor": 20.0}}})  # fmt: skip
    return {
        "format": 1, "commit": "fedcba9876543210", "uncommitted_changes": False,
        "settings": {"seeds": [0, 1], "episodes": 3, "s_min": 0.8, "robots": 3,
                     "crowd": "replay", "sequences": ["zara01"],
                     "predictors": list(predictor_table.PREDICTORS)},
        "packages": {"numpy": "2"}, "machine": {"cpu_count": 2}, "wall_s": 180.0,
        "timing": timing, "episodes": episodes,
    }  # fmt: skip


def test_results_round_trip_and_render(tmp_path):
    results = _synthetic()
    path = tmp_path / "results.json"
    seed_table.write_results(results, path)
    assert predictor_table.load_results(path) == results
    text = predictor_table.render(results)
    assert text == predictor_table.render(predictor_table.load_results(path))  # deterministic
    assert "commit fedcba9876" in text and "2 seeds (0, 1) x 3 episodes" in text
    lines = text.splitlines()
    # per predictor rows, each with its own cycle times (worst seed's max)
    kalman = next(line for line in lines if line.startswith("| zara01 | kalman | 100"))
    interaction = next(line for line in lines if line.startswith("| zara01 | interaction |"))
    assert "10.0 / 20.0 / 31.0 | 20" in kalman and "11.0 / 20.0 / 31.0 | 20" in interaction
    # paired: the interaction runs have one more contact on each of the 6 transit episodes
    paired = next(line for line in lines if line.startswith("| transit | contacts |"))
    z = (21 - 10.5) / math.sqrt(6 * 7 * 13 / 24 - (6**3 - 6) / 48)
    assert paired.endswith(f"| +1.00 (0/6) p={math.erfc(z / math.sqrt(2)):.2g} |")
    # equal times to goal: no difference, no test
    times = next(line for line in lines if line.startswith("| transit | time to goal [s] |"))
    assert times.endswith("| +0.00 (0/0) p=- |")


def test_the_readme_table_is_the_committed_results():
    block = predictor_table.render(_committed())
    assert tables.update_readme(
        block, readme=ROOT / "README.md", check=True, markers=predictor_table.README_MARKERS
    ), (
        "README predictor table differs from bench/results/predictor_loop.json: run "
        "python -m sinav.bench.predictor_table --render"
    )


def test_the_committed_results_pair_every_episode():
    committed = _committed()
    settings = committed["settings"]
    assert len(settings["seeds"]) >= 3 and settings["episodes"] >= 10
    assert set(settings["sequences"]) == set(BUNDLED_SEQUENCES)
    keys = {}
    for e in committed["episodes"]:
        if e["planner"] == "sinav":
            cell = (e["sequence"], e["scenario"], e["seed"], e["index"])
            keys.setdefault(e["predictor"], set()).add(cell)
    assert set(keys) == set(predictor_table.PREDICTORS)
    assert keys["kalman"] == keys["interaction"]
    expected = len(BUNDLED_SEQUENCES) * len(predictor_table.SCENARIOS) * len(settings["seeds"])
    assert len(keys["kalman"]) == expected * settings["episodes"]


def test_a_committed_interaction_episode_recomputes_exactly():
    settings = _committed()["settings"]
    entry = next(
        e for e in _committed()["episodes"]
        if e["predictor"] == "interaction" and e["planner"] == "sinav"
        and e["sequence"] == "zara01" and e["scenario"] == "transit"
        and e["seed"] == 1 and e["index"] == 2
    )  # fmt: skip
    config = predictor_table.replay_config(
        predictor="interaction", sequence="zara01", scenario="transit", seed=1,
        episodes=settings["episodes"], s_min=settings["s_min"],
    )  # fmt: skip
    scene = load_scene(config)
    episode = make_episode(
        scene.recorded, scene.geometry, config.scenario_config, seed=1, index=2
    )  # fmt: skip
    result = run_episode(scene, config, episode, "sinav")
    metrics = {k: v for k, v in result.metrics.items() if k not in TIMING_KEYS}
    assert json.loads(json.dumps(metrics)) == entry["metrics"]


def test_the_kalman_runs_are_the_seed_tables_recorded_sinav_episodes():
    # the same cells, episodes and code: a planner change must regenerate both results files
    seed = seed_table.load_results(ROOT / seed_table.RESULTS_PATH)
    ours = _committed()
    assert seed["settings"]["s_min"] == ours["settings"]["s_min"]

    def sinav_episodes(episodes):
        return {
            (e["sequence"], e["scenario"], e["seed"], e["index"]): e["metrics"]
            for e in episodes
            if e["planner"] == "sinav" and e["crowd"] == "replay"
            and e.get("predictor", "kalman") == "kalman"
        }  # fmt: skip

    theirs = sinav_episodes(seed["episodes"])
    kalman = sinav_episodes(ours["episodes"])
    assert kalman and set(kalman) <= set(theirs)
    differing = [key for key in kalman if kalman[key] != theirs[key]]
    assert not differing, f"{len(differing)} episodes differ, e.g. {differing[:3]}"
