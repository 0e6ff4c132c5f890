"""The service benchmark's committed runs, the README table rendered from them, its interval."""

from __future__ import annotations

import copy
from pathlib import Path

import pytest

from sinav.bench import service_table
from sinav.bench.stats import proportion_interval
from sinav.bench.tables import update_readme

ROOT = Path(__file__).resolve().parents[1]


def _committed() -> dict:
    return service_table.load_results(ROOT / service_table.RESULTS_PATH)


@pytest.mark.parametrize(("events", "trials"), [(0, 1202), (1, 1202), (7, 1202), (5, 5), (3, 10)])
def test_proportion_interval_is_scipys_exact_binomial_interval(events, trials):
    from scipy.stats import binomtest

    reference = binomtest(events, trials).proportion_ci(0.95, method="exact")
    interval = proportion_interval(events, trials)
    assert interval.mean == events / trials and interval.count == trials
    assert interval.low == pytest.approx(reference.low, abs=1e-12)
    assert interval.high == pytest.approx(reference.high, abs=1e-12)
    with pytest.raises(ValueError, match="expected 0 <= events <= trials"):
        proportion_interval(3, 2)


def test_record_replaces_a_run_of_the_same_label_and_render_is_deterministic(tmp_path):
    run = _committed()["runs"][0]
    path = tmp_path / "service.json"
    service_table.record(run, "a", path)
    other = copy.deepcopy(run)
    other["cycles"]["deadline_misses"] = 3
    service_table.record(other, "b", path)
    service_table.record(other, "a", path)  # replaces "a", keeps the order of recording
    results = service_table.load_results(path)
    assert [r["label"] for r in results["runs"]] == ["b", "a"]
    assert all("commit" in r and "uncommitted_changes" in r for r in results["runs"])
    assert all(r["cycles"]["deadline_misses"] == 3 for r in results["runs"])
    text = service_table.render(results)
    assert text == service_table.render(service_table.load_results(path))
    rows = [line for line in text.splitlines() if line.startswith(("| b ", "| a "))]
    count = run["cycles"]["count"]
    assert len(rows) == 2 and all(f"3 of {count} (" in row for row in rows)
    bad = tmp_path / "bad.json"
    bad.write_text('{"runs": 3}')
    with pytest.raises(ValueError, match="expected an object with a list 'runs'"):
        service_table.load_results(bad)


def test_the_readme_service_table_is_rendered_from_the_committed_runs():
    results = _committed()
    assert len(results["runs"]) >= 3  # several runs: the machine's variation shows
    block = service_table.render(results)
    for run in results["runs"]:
        assert f"| {run['label']} |" in block
    assert update_readme(
        block, readme=ROOT / "README.md", check=True, markers=service_table.README_MARKERS
    ), "README service table is stale: python -m sinav.bench.service_table --render"
