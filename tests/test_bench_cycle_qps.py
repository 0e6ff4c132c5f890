"""Captured real-crowd QPs for the cycle benchmark.

The capture is what the planner solved, the file round-trips, and every replayed solver meets
the rows and agrees with an independent exact solve.
"""

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp

from sinav.bench import bench_cycle, cycle_table
from sinav.bench.controllers import watch_sinav
from sinav.bench.qp_capture import (
    CaptureError,
    capture_replays,
    load_capture,
    row_violation,
    save_capture,
)
from sinav.bench.tables import load_json, update_readme

ROW_TOLERANCE_IP = 1e-3
"""Rows [m] an interior point answer at tolerance 1e-4 (PIQP, Clarabel) may miss by."""
CONTROL_TOLERANCE_IP = 0.1
"""First-control distance [m/s^2] from the exact optimum allowed at tolerance 1e-4."""


@pytest.fixture(scope="module")
def captured():
    """A few cycles of sinav among zara01's recorded crowd, and the planner that solved them."""
    controllers = []
    with watch_sinav(controllers.append):
        qps = capture_replays(
            sequences=("zara01",), crowds=("replay",), episodes=1, seed=0, duration=3.2
        )
    return qps, controllers


@pytest.fixture(scope="module")
def replayed(captured):
    qps, _ = captured
    return bench_cycle.replay_qps(qps)


def test_the_capture_holds_the_qps_the_planner_loaded(captured):
    qps, controllers = captured
    assert qps.count >= 6 and qps.sources == ("zara01/replay",)
    # the capture's planner (rebuilt with the loop solver) is the one the controller kept
    (controller,) = controllers
    snapshot = controller.planner.qp_snapshot()
    last = qps.count - 1
    for name, mine in (("q", qps.q), ("l", qps.lower), ("u", qps.upper)):
        np.testing.assert_array_equal(snapshot[name], mine[last])
    assert (snapshot["A"] != qps.a_matrix(last)).nnz == 0
    assert (snapshot["P"] != qps.pattern.p).nnz == 0
    # real pedestrians were near: some pedestrian rows carry a bound
    ped = qps.pattern.rows_of("ped")
    assert ped.size and np.isfinite(qps.lower[:, ped]).any()
    # cycles count up within the episode; warm cycles carry the shifted duals
    assert np.all(np.diff(qps.cycle) >= 0) and qps.has_dual[1:].any()
    assert not qps.has_dual[0]  # the first cycle of an episode is cold


def test_the_capture_file_round_trips(captured, tmp_path):
    qps, _ = captured
    path = save_capture(qps, tmp_path / "qps.npz")
    back = load_capture(path)
    assert back.count == qps.count and back.sources == qps.sources and back.meta == qps.meta
    assert back.pattern.same_as(qps.pattern)
    for field in dataclasses.fields(qps):
        if field.name in {"pattern", "sources", "meta"}:
            continue
        np.testing.assert_array_equal(
            getattr(back, field.name), getattr(qps, field.name), err_msg=field.name
        )
    # the constant template entries of A are stored once, not per QP
    with np.load(path) as data:
        assert data["a_data__varying"].shape[1] < qps.pattern.nnz


def test_a_missing_or_foreign_file_is_refused(tmp_path):
    with pytest.raises(CaptureError, match="python -m sinav.bench.qp_capture"):
        load_capture(tmp_path / "none.npz")
    path = tmp_path / "other.npz"
    np.savez(path, meta=np.array('{"format": 99}'))
    with pytest.raises(CaptureError, match="format 99"):
        load_capture(path)


def test_row_violation_is_the_distance_outside_the_bounds():
    a = sp.csc_matrix(np.array([[1.0, 0.0], [0.0, 2.0], [1.0, 1.0]]))
    x = np.array([1.0, 1.0])  # Ax = (1, 2, 2)
    lower = np.array([1.5, -np.inf, 0.0])
    upper = np.array([np.inf, 1.0, 3.0])
    np.testing.assert_allclose(row_violation(a, x, lower, upper), [0.5, 1.0, 0.0])


def test_the_reference_is_exact_and_agrees_with_an_independent_solver(captured, replayed):
    qps, _ = captured
    status = np.array(replayed["reference"]["status"])
    assert set(status) <= {"solved", "infeasible"} and np.sum(status == "solved") >= 6
    assert np.max(np.array(replayed["reference"]["violation"])[status == "solved"]) <= 1e-7
    tight = dataclasses.replace(
        qps,
        meta={
            **qps.meta,
            "settings": {
                **qps.meta["settings"],
                "piqp": {
                    **qps.meta["settings"]["piqp"],
                    **dict.fromkeys(
                        ("eps_abs", "eps_rel", "eps_duality_gap_abs", "eps_duality_gap_rel"), 1e-9
                    ),
                    "max_iter": 200,
                },
            },
        },
    )
    first = qps.pattern.first_controls
    for k in range(qps.count):
        clarabel = bench_cycle.reference_solution(qps, k)
        piqp = bench_cycle._PiqpRun(tight, k, cold=True).run(k, warm=False)
        assert piqp.status == clarabel.status
        if clarabel.status != "solved":
            continue
        # the cost is flat in places (slacks carry no curvature): agree to 1e-4 [m/s^2]
        np.testing.assert_allclose(piqp.x[first], clarabel.x[first], rtol=0, atol=1e-4)
        p = qps.pattern.p
        cost = [
            0.5 * x @ (p @ x + p.T @ x - p.diagonal() * x) + qps.q[k] @ x
            for x in (piqp.x, clarabel.x)
        ]
        assert abs(cost[0] - cost[1]) <= 1e-6 * max(1.0, abs(cost[1]))


@pytest.mark.parametrize("mode", bench_cycle.QP_MODES)
@pytest.mark.parametrize("solver", ["piqp", "clarabel"])
def test_interior_point_answers_meet_the_rows_and_the_optimum(replayed, solver, mode):
    record = replayed["runs"][f"{solver}/{mode}"]
    feasible = np.array(replayed["reference"]["status"]) == "solved"
    assert feasible.sum() >= 6  # the checks below are about real answers
    # an infeasible QP is found infeasible (the reference's word) and yields no answer
    status = np.array(record["status"])
    assert set(status[feasible]) == {"solved"} and set(status[~feasible]) <= {"infeasible"}
    assert np.max(np.array(record["violation"])[feasible]) <= ROW_TOLERANCE_IP
    assert np.max(np.array(record["control_error"])[feasible]) <= CONTROL_TOLERANCE_IP


def test_osqp_answers_meet_its_own_termination_bound(captured, replayed):
    qps, _ = captured
    eps = qps.meta["settings"]["osqp"]["eps_abs"]
    assert qps.meta["settings"]["osqp"]["eps_rel"] == eps
    checked = 0
    for mode in bench_cycle.QP_MODES:
        record = replayed["runs"][f"osqp/{mode}"]
        for position, k in enumerate(replayed["order"]):
            if record["status"][position] != "solved":
                continue  # an answer stopped at the cap is reported, not trusted
            answer = bench_cycle._OsqpRun(qps, k, cold=True).run(k, warm=False)
            ax = qps.a_matrix(k) @ answer.x
            # OSQP stops when ||Ax - z|| <= eps_abs + eps_rel max(||Ax||, ||z||), z in [l, u]
            bound = eps * (1.0 + np.abs(ax).max()) * 1.01
            if mode == "cold":
                assert record["violation"][position] == pytest.approx(
                    row_violation(qps.a_matrix(k), answer.x, qps.lower[k], qps.upper[k]).max()
                )
            assert record["violation"][position] <= bound
            checked += 1
    assert checked >= qps.count  # most answers converged, so the bound was really tested


def test_the_warm_osqp_replay_repeats_the_closed_loop(captured, replayed):
    qps, _ = captured
    order = replayed["order"]
    np.testing.assert_array_equal(
        replayed["runs"]["osqp/warm"]["iterations"], qps.loop_iterations[order]
    )
    run = bench_cycle._OsqpRun(qps, 0, cold=False)
    for k in range(qps.count):
        if k:
            run.update(k)
        np.testing.assert_allclose(run.run(k, warm=True).x, qps.loop_x[k], rtol=0, atol=1e-9)
    # a solve is capped when it used its budget: 250 iterations with duals, 8x without
    settings = qps.meta["settings"]
    cap = settings["osqp"]["max_iter"]
    budget = np.where(qps.has_dual[order], cap, cap * settings["osqp_cold_iteration_factor"])
    np.testing.assert_array_equal(
        replayed["runs"]["osqp/warm"]["capped"], qps.loop_iterations[order] >= budget
    )
    summary = bench_cycle.summarise_replay(replayed, qps)
    assert summary["osqp/warm"]["loop_iterations_matched"] == 1.0
    # the table has one row per solver and start, with the QP count
    rows = bench_cycle.qp_table({"zara01": {"qps": qps.count, "summary": summary}})[2:]
    assert len(rows) == len(bench_cycle.QP_SOLVERS) * len(bench_cycle.QP_MODES)
    assert all(row.startswith(f"| zara01 {qps.count} (") for row in rows)


def test_infeasible_qps_are_told_apart_by_their_cause(captured):
    qps, _ = captured
    pattern = qps.pattern
    # a slack that must be >= 0.2 but is capped at 0.1: only the cap makes it infeasible
    capped = qps.select([0])
    row = pattern.bound_rows[0]
    lower, upper = capped.lower.copy(), capped.upper.copy()
    lower[0, row], upper[0, row] = 0.2, 0.1
    capped = dataclasses.replace(capped, lower=lower, upper=upper)
    assert bench_cycle.reference_solution(capped, 0).status == "infeasible"
    assert bench_cycle._feasible_without_slack_caps(capped, 0)
    # a control row whose bounds cross stays infeasible whatever the slacks may do
    crossed = qps.select([0])
    row = pattern.rows_of("ctrl")[0]
    lower, upper = crossed.lower.copy(), crossed.upper.copy()
    lower[0, row], upper[0, row] = 1.0, -1.0
    crossed = dataclasses.replace(crossed, lower=lower, upper=upper)
    assert bench_cycle.reference_solution(crossed, 0).status == "infeasible"
    assert not bench_cycle._feasible_without_slack_caps(crossed, 0)
    replayed = bench_cycle.replay_qps(capped, solvers=("piqp",), modes=("warm",))
    summary = bench_cycle.summarise_replay(replayed, capped)
    assert summary["reference"]["infeasible_solved_without_slack_caps"] == 1
    assert summary["reference"]["infeasible_first_cycles"] == 1
    assert summary["piqp/warm"]["infeasible"] == {"infeasible": 1}


def test_the_readme_qp_table_is_the_committed_results():
    root = Path(__file__).resolve().parents[1]
    block = cycle_table.render(load_json(root / cycle_table.RESULTS_PATH))
    assert update_readme(
        block, readme=root / "README.md", check=True, markers=cycle_table.README_MARKERS
    ), "README QP table differs: run python -m sinav.bench.cycle_table --render"
