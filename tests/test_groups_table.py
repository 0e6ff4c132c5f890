"""The README's pedestrian-group table: committed ``groups-eval`` reports, rendered, recomputed."""

import functools
import json
from pathlib import Path

from sinav.bench.tables import update_readme
from sinav.cli import groups_eval, groups_table
from sinav.cli.reports import report_for
from sinav.data import BUNDLED_SEQUENCES

ROOT = Path(__file__).resolve().parents[1]


@functools.cache
def _committed() -> dict:
    return groups_table.load_results(ROOT / groups_table.RESULTS_PATH)


def test_the_readme_table_is_the_committed_reports():
    block = groups_table.render(_committed())
    assert update_readme(
        block, readme=ROOT / "README.md", check=True, markers=groups_table.README_MARKERS
    ), "README groups table differs: run python -m sinav.cli.groups_table --render"


def test_every_run_scores_every_bundled_sequence():
    reports = _committed()["reports"]
    assert set(reports) == set(groups_table.RUNS)
    for name, report in reports.items():
        assert [e["name"] for e in report["sequences"]] == list(BUNDLED_SEQUENCES), name
    assert reports["frame"]["method"] == "frame" and reports["tracked"]["source"] == "tracked"


def test_the_target_sentence_follows_the_numbers():
    results = json.loads(json.dumps(_committed()))
    for entry in results["reports"]["tracked"]["sequences"]:
        entry["scores"]["pair_f1"] = 0.9
    assert "at or above the 0.8 target on each." in groups_table.render(results)
    results["reports"]["tracked"]["sequences"][2]["scores"]["pair_f1"] = 0.5
    assert "below the 0.8 target on 1 (zara01)." in groups_table.render(results)


def test_a_committed_sequence_recomputes_exactly():
    report = groups_table._portable(report_for(groups_eval, ["--data", "zara01"]))
    committed = next(e for e in _committed()["reports"]["window"]["sequences"]
                     if e["name"] == "zara01")  # fmt: skip
    assert json.loads(json.dumps(report["sequences"][0])) == committed
