"""The README's prediction tables: committed ``predict-eval`` reports, rendered and recomputed."""

import functools
import json
from pathlib import Path

from sinav.bench.tables import update_readme
from sinav.cli import predict_eval, prediction_table
from sinav.cli.reports import report_for
from sinav.data import BUNDLED_SEQUENCES

ROOT = Path(__file__).resolve().parents[1]


@functools.cache
def _committed() -> dict:
    return prediction_table.load_results(ROOT / prediction_table.RESULTS_PATH)


def test_the_readme_tables_are_the_committed_reports():
    block = prediction_table.render(_committed())
    assert update_readme(
        block, readme=ROOT / "README.md", check=True, markers=prediction_table.README_MARKERS
    ), (
        "README prediction tables differ from bench/results/prediction_eval.json: run "
        "python -m sinav.cli.prediction_table --render"
    )


def test_every_sequence_is_scored_leave_one_out():
    reports = _committed()["reports"]
    assert set(reports) == set(prediction_table.RUNS)
    for sequence in BUNDLED_SEQUENCES:
        interaction = reports["interaction"][sequence]
        assert interaction["scored"] == sequence and not interaction["in_sample"]
        assert sorted(interaction["fitted_on"]) == sorted(set(BUNDLED_SEQUENCES) - {sequence})
        assert reports["kalman"][sequence]["noise_mode"] == "split"
    assert _committed()["in_sample"]["report"]["in_sample"] is True


def test_the_targets_line_follows_the_numbers():
    results = json.loads(json.dumps(_committed()))
    report = results["reports"]["interaction"]["seq_eth"]
    report["interaction"]["coverage_by_step"][4] = 0.99  # outside the band at step 5
    report["interaction"]["ade"] = report["cv"]["ade"]  # no gain over CV
    line = next(
        line for line in prediction_table.render(results).splitlines()
        if line.startswith("- seq_eth:")
    )  # fmt: skip
    assert "ADE +0 %" in line and "(not met); coverage" in line
    assert line.endswith("(not met at step 5).")


def test_a_committed_report_recomputes_exactly():
    # the leave-one-out interaction report of the smallest sequence (about 12 s)
    committed = _committed()["reports"]["interaction"]["seq_hotel"]
    options = prediction_table.RUNS["interaction"]
    report = report_for(predict_eval, ["--data", "seq_hotel", *options])
    assert json.loads(json.dumps({**report, "data": "seq_hotel"})) == committed
