"""The planner: closed-loop scenes, exact guarantees, fallbacks, determinism, update == rebuild."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sinav import edm, mpc
from sinav.prediction import PredictedCrowd

FAST = {"horizon": 12, "time_limit_s": 0.0}


def _crowd(config: mpc.MpcConfig, positions, velocities, stamp=0.0, std=0.05) -> PredictedCrowd:
    return PredictedCrowd.constant_velocity(
        positions=np.asarray(positions, float).reshape(-1, 2),
        velocities=np.asarray(velocities, float).reshape(-1, 2),
        horizon=config.horizon,
        dt=config.dt,
        stamp=stamp,
        position_std=std,
    )


def simulate(config, robots_pos, goals, ped_pos, ped_vel, *, steps, s_min=0.5, reach=0.3):
    """Closed loop: apply the first step of each plan, pedestrians at constant velocity.

    Runs until every robot is within ``reach`` of its goal (or ``steps`` cycles). Returns the
    smallest robot-pedestrian and robot-robot centre distances seen at the simulated times,
    the final largest distance to the goals and the plans.
    """
    planner = mpc.Planner(config)
    pos = np.array(robots_pos, float)
    vel = np.zeros_like(pos)
    heading = np.zeros(len(pos))
    ped_pos = np.asarray(ped_pos, float).reshape(-1, 2)
    ped_vel = np.asarray(ped_vel, float).reshape(-1, 2)
    min_ped, min_robot, plans = math.inf, math.inf, []
    for k in range(steps):
        t = k * config.dt
        robots = mpc.RobotStates(positions=pos, velocities=vel, headings=heading, stamp=t)
        plan = planner.plan(
            robots, _crowd(config, ped_pos + t * ped_vel, ped_vel, t), goals, s_min=s_min
        )
        plans.append(plan)
        pos, vel, heading = (
            plan.positions[:, 1].copy(),
            plan.velocities[:, 1].copy(),
            plan.headings[:, 1].copy(),
        )
        peds = ped_pos + (t + config.dt) * ped_vel
        min_ped = min(min_ped, float(np.linalg.norm(pos[:, None] - peds[None], axis=-1).min()))
        if len(pos) > 1:
            gaps = np.linalg.norm(pos[:, None] - pos[None], axis=-1)[np.triu_indices(len(pos), 1)]
            min_robot = min(min_robot, float(gaps.min()))
        if np.linalg.norm(pos - np.asarray(goals), axis=1).max() < reach:
            break
    final = float(np.linalg.norm(pos - np.asarray(goals), axis=1).max())
    return min_ped, min_robot, final, plans


def _scene(name: str, robots: int):
    if robots == 1:
        start = np.array([[0.0, 0.0]])
    else:
        start = np.array([[0.0, -1.5], [0.0, 0.0], [0.0, 1.5]])
    goals = start + [10.0, 0.0]
    if name == "head_on":
        return start, goals, [[10.0, 0.1]], [[-1.2, 0.0]]
    if name == "crossing":
        return start, goals, [[5.0, -5.0]], [[0.0, 1.2]]
    if name == "overtaking":
        return start, goals, [[2.0, 0.0]], [[0.5, 0.0]]
    # dense: 50 pedestrians in two counter-flows along the robots' corridor
    rng = np.random.default_rng(3)
    peds = rng.uniform([-8.0, -9.0], [24.0, 9.0], size=(50, 2))
    peds = peds[np.linalg.norm(peds[:, None] - start[None], axis=-1).min(axis=1) > 2.5]
    direction = np.where(rng.random(len(peds)) < 0.5, 1.0, -1.0)
    speed = rng.uniform(0.5, 1.0, len(peds))
    ped_vel = np.stack([direction * speed, rng.normal(scale=0.1, size=len(peds))], axis=1)
    return start, goals, peds, ped_vel


@pytest.mark.parametrize("model", list(mpc.RobotModel))
@pytest.mark.parametrize("robots", [1, 3])
@pytest.mark.parametrize("scene", ["head_on", "crossing", "overtaking", "dense"])
def test_closed_loop_is_collision_free_and_reaches_goals(model, robots, scene) -> None:
    config = mpc.MpcConfig(model=model, **FAST)
    start, goals, peds, ped_vel = _scene(scene, robots)
    steps = 150 if scene == "dense" else 70
    # a unicycle cannot turn on the spot: it parks less precisely than a holonomic robot
    reach = 0.5 if model is mpc.RobotModel.UNICYCLE else 0.3
    min_ped, min_robot, final, plans = simulate(
        config, start, goals, peds, ped_vel, steps=steps, reach=reach
    )
    assert min_ped >= config.collision_distance, f"pedestrian contact {min_ped:.3f} m"
    assert min_robot >= 2 * config.robot_radius, f"robot contact {min_robot:.3f} m"
    assert final < reach, f"goal missed by {final:.2f} m"
    fallbacks = sum(p.is_fallback for p in plans)
    assert fallbacks <= 0.05 * len(plans)
    for plan in plans:
        if not plan.is_fallback:
            assert plan.s >= plan.s_min - 1e-9


def _random_scene(seed: int, robots: int, pedestrians: int):
    rng = np.random.default_rng(seed)
    start = np.stack([np.zeros(robots), 1.6 * np.arange(robots)], axis=1) + rng.normal(
        scale=0.1, size=(robots, 2)
    )
    velocities = rng.uniform(-0.8, 0.8, size=(robots, 2))
    peds = rng.uniform([2.0, -8.0], [16.0, 8.0], size=(pedestrians, 2))
    ped_vel = rng.normal(scale=0.6, size=(pedestrians, 2))
    goals = start + rng.uniform([6.0, -4.0], [12.0, 4.0], size=(robots, 2))
    return start, velocities, goals, peds, ped_vel


@settings(max_examples=25, deadline=None)
@given(
    s_min=st.floats(0.0, 1.0),
    seed=st.integers(0, 10_000),
    robots=st.sampled_from([1, 3]),
    model=st.sampled_from(list(mpc.RobotModel)),
)
def test_every_plan_meets_the_invisibility_bound_and_limits(s_min, seed, robots, model) -> None:
    config = mpc.MpcConfig(model=model, horizon=8, time_limit_s=0.0)
    start, velocities, goals, peds, ped_vel = _random_scene(seed, robots, 15)
    headings = np.arctan2(velocities[:, 1], velocities[:, 0])
    states = mpc.RobotStates(positions=start, velocities=velocities, headings=headings)
    plan = mpc.Planner(config).plan(
        states, _crowd(config, peds, ped_vel, std=0.1), goals, s_min=s_min
    )
    # the bound falls below s_min only for robots too close to each other for it, and says so
    assert plan.s_bound >= s_min or "too close to each other" in plan.reason
    assert plan.s == pytest.approx(float(edm.invisibility(plan.g.as_array())), abs=1e-15)
    assert plan.s >= min(plan.s_min, plan.s_bound) - 1e-9
    if plan.is_fallback:
        return
    assert plan.s >= plan.s_bound - 1e-9
    speeds = np.linalg.norm(plan.velocities[:, 1:], axis=-1)
    assert np.all(speeds <= min(config.max_speed, plan.g.pref_speed) * (1 + 1e-9))
    assert np.allclose(plan.positions[:, 0], start)
    if model is mpc.RobotModel.DOUBLE_INTEGRATOR:
        assert np.allclose(plan.velocities[:, 0], velocities)
        assert np.all(np.linalg.norm(plan.controls, axis=-1) <= config.max_accel * (1 + 1e-9))
        assert np.allclose(plan.velocity_commands, plan.velocities[:, 1])
    else:
        assert np.all(np.abs(plan.twist_commands[:, 1]) <= config.max_yaw_rate + 1e-9)
        speed = np.linalg.norm(plan.velocities, axis=-1)
        assert np.all(np.abs(plan.controls[..., 1]) <= config.max_curvature * speed[:, :-1] + 1e-9)
    assert plan.g.neighbor_dist >= edm.LOWER[0]
    assert plan.min_clearance >= 0.0
    assert plan.timings.total_ms >= plan.timings.solve_ms >= 0.0


def test_pedestrian_inside_safety_disc_gives_flagged_fallback() -> None:
    config = mpc.MpcConfig(**FAST)
    states = mpc.RobotStates(positions=[[0.0, 0.0]], velocities=[[1.0, 0.0]])
    crowd = _crowd(config, [[0.4, 0.1]], [[0.0, 0.0]])
    plan = mpc.Planner(config).plan(states, crowd, np.array([[10.0, 0.0]]), s_min=0.5)
    assert plan.status is mpc.PlanStatus.FALLBACK_INFEASIBLE
    assert "safety disc" in plan.reason
    assert plan.min_clearance < 0.0
    speeds = np.linalg.norm(plan.velocities, axis=-1)
    assert np.all(np.diff(speeds, axis=1) <= 1e-12)


def test_speed_beyond_limit_gives_fallback_not_exception() -> None:
    config = mpc.MpcConfig(**FAST)
    states = mpc.RobotStates(positions=[[0.0, 0.0]], velocities=[[3.0, 0.0]])
    plan = mpc.Planner(config).plan(
        states, PredictedCrowd.empty(horizon=12, dt=0.2), [[5.0, 0.0]], s_min=0.3
    )
    assert plan.status is mpc.PlanStatus.FALLBACK_INFEASIBLE
    assert "speed" in plan.reason


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"s_min": 1.5}, "s_min"),
        ({"s_min": float("nan")}, "s_min"),
        ({"s_min": 0.5, "mode": "parade"}, "mode"),
        ({"s_min": 0.5, "mode": "intervention"}, "zone"),
        ({"s_min": 0.5, "obstacles": [np.zeros((1, 2))]}, "obstacles"),
        ({"s_min": 0.5, "zones": [np.array([[0.0, 0.0], [1.0, np.nan], [0.0, 1.0]])]}, "finite"),
    ],
)
def test_bad_arguments_raise_clear_errors(kwargs, match) -> None:
    config = mpc.MpcConfig(**FAST)
    states = mpc.RobotStates(positions=[[0.0, 0.0]], velocities=[[0.0, 0.0]])
    crowd = PredictedCrowd.empty(horizon=12, dt=0.2)
    with pytest.raises(mpc.MpcError, match=match):
        mpc.Planner(config).plan(states, crowd, [[5.0, 0.0]], **kwargs)


def test_goal_shape_errors_and_waypoint_paths() -> None:
    config = mpc.MpcConfig(**FAST)
    states = mpc.RobotStates(positions=[[0.0, 0.0], [0.0, 2.0]], velocities=np.zeros((2, 2)))
    crowd = PredictedCrowd.empty(horizon=12, dt=0.2)
    planner = mpc.Planner(config)
    with pytest.raises(mpc.ProblemShapeError, match="goals"):
        planner.plan(states, crowd, np.zeros((3, 2)), s_min=0.5)
    with pytest.raises(mpc.ProblemShapeError, match=r"at most one goal .* \(2\); got 3"):
        planner.plan(states, crowd, [[1.0, 0.0]] * 3, s_min=0.5)
    with pytest.raises(mpc.ProblemShapeError, match=r"goals\[1\] must be finite"):
        planner.plan(states, crowd, [[1.0, 0.0], [np.nan, 0.0]], s_min=0.5)
    paths = [np.array([[3.0, 0.0], [3.0, 3.0]]), np.array([[5.0, 2.0]])]
    plan = planner.plan(states, crowd, paths, s_min=0.5)
    assert not plan.is_fallback, plan.reason
    assert plan.velocity_commands[0, 0] > 0.0 and plan.velocity_commands[1, 0] > 0.0
    # the forms of sinav.cycle.Task: a point, None (hold), and a team longer than the goals
    for goals in ([[5.0, 0.0], None], [[5.0, 0.0]]):
        held = mpc.Planner(config).plan(states, crowd, goals, s_min=0.5)
        assert not held.is_fallback, held.reason
        assert held.velocity_commands[0, 0] > 0.0
        np.testing.assert_allclose(held.positions[1], [[0.0, 2.0]] * 13, atol=1e-3)


def test_fixed_team_size_is_enforced_and_free_size_rebuilds() -> None:
    config = mpc.MpcConfig(**FAST)
    crowd = PredictedCrowd.empty(horizon=12, dt=0.2)
    two = mpc.RobotStates(positions=[[0.0, 0.0], [0.0, 2.0]], velocities=np.zeros((2, 2)))
    one = mpc.RobotStates(positions=[[0.0, 0.0]], velocities=np.zeros((1, 2)))
    with pytest.raises(mpc.ProblemShapeError, match="robot_count"):
        mpc.Planner(config, robot_count=1).plan(two, crowd, [[1.0, 0.0], [1.0, 2.0]], s_min=0.5)
    planner = mpc.Planner(config)
    assert planner.plan(two, crowd, [[1.0, 0.0], [1.0, 2.0]], s_min=0.5).robot_count == 2
    assert planner.plan(one, crowd, [[1.0, 0.0]], s_min=0.5).robot_count == 1


def _cycle_inputs(config: mpc.MpcConfig, seed: int, cycles: int):
    rng = np.random.default_rng(seed)
    start = np.array([[0.0, -1.0], [0.0, 1.0]])
    goals = start + [9.0, 0.0]
    peds = rng.uniform([3.0, -4.0], [9.0, 4.0], size=(12, 2))
    ped_vel = rng.normal(scale=0.5, size=(12, 2))
    return start, goals, peds, ped_vel


def test_update_equals_rebuild() -> None:
    """An updated planner loads the same QP and finds the same solution as a fresh one."""
    config = mpc.MpcConfig(horizon=10, time_limit_s=0.0, tolerance=1e-6, max_iter=20_000)
    start, goals, peds, ped_vel = _cycle_inputs(config, 5, 6)
    running = mpc.Planner(config)
    pos, vel = start.copy(), np.zeros_like(start)
    previous = None
    for k in range(6):
        t = k * config.dt
        states = mpc.RobotStates(positions=pos, velocities=vel, stamp=t)
        crowd = _crowd(config, peds + t * ped_vel, ped_vel, t)
        plan = running.plan(states, crowd, goals, s_min=0.6)
        assert not plan.is_fallback
        if previous is not None:
            fresh = mpc.Planner(config)
            rebuilt = fresh.plan(states, crowd, goals, s_min=0.6, warm_start=previous.shifted())
            a, b = running.qp_snapshot(), fresh.qp_snapshot()
            assert (a["P"] != b["P"]).nnz == 0
            assert np.array_equal(a["A"].indices, b["A"].indices)
            assert np.array_equal(a["A"].indptr, b["A"].indptr)
            assert np.array_equal(a["A"].data, b["A"].data)
            for key in ("q", "l", "u"):
                assert np.array_equal(a[key], b[key]), key
            assert rebuilt.status is plan.status
            assert np.allclose(rebuilt.positions, plan.positions, atol=1e-4)
            # neighbor_dist is nearly flat in the cost (no constraint uses it), and the exact
            # repair of caps at the region's boundary amplifies solver tolerance: looser there
            assert np.allclose(
                rebuilt.g.as_array(), plan.g.as_array(), atol=[2e-2, 5e-3, 5e-3, 5e-3]
            )
        previous = plan
        pos, vel = plan.positions[:, 1].copy(), plan.velocities[:, 1].copy()
    assert running._backend.setups == 1  # set up once, updated afterwards


def test_results_are_deterministic() -> None:
    config = mpc.MpcConfig(**FAST)
    start, goals, peds, ped_vel = _cycle_inputs(config, 9, 1)
    runs = []
    for _ in range(2):
        planner = mpc.Planner(config)
        outputs = []
        pos, vel = start.copy(), np.zeros_like(start)
        for k in range(4):
            t = k * config.dt
            states = mpc.RobotStates(positions=pos, velocities=vel, stamp=t)
            plan = planner.plan(
                states, _crowd(config, peds + t * ped_vel, ped_vel, t), goals, s_min=0.4
            )
            outputs.append((plan.positions.copy(), plan.g.as_array(), plan.status))
            pos, vel = plan.positions[:, 1].copy(), plan.velocities[:, 1].copy()
        runs.append(outputs)
    for (pa, ga, sa), (pb, gb, sb) in zip(*runs, strict=True):
        assert np.array_equal(pa, pb) and np.array_equal(ga, gb) and sa is sb


def test_plan_is_translation_invariant() -> None:
    config = mpc.MpcConfig(**FAST)
    start, goals, peds, ped_vel = _cycle_inputs(config, 11, 1)
    shift = np.array([250.0, -75.0])
    plans = []
    for offset in (np.zeros(2), shift):
        states = mpc.RobotStates(positions=start + offset, velocities=np.zeros_like(start))
        plans.append(
            mpc.Planner(config).plan(
                states, _crowd(config, peds + offset, ped_vel), goals + offset, s_min=0.5
            )
        )
    assert np.allclose(plans[0].positions + shift, plans[1].positions, atol=1e-6)


def test_static_obstacles_keep_clearance() -> None:
    config = mpc.MpcConfig(horizon=12, time_limit_s=0.0)
    wall = np.array([[4.0, -0.5], [4.0, 3.0]])  # a segment across the straight path
    box = np.array([[6.5, -4.0], [7.5, -4.0], [7.5, -2.6], [6.5, -2.6]])
    path = np.array([[3.0, -1.5], [8.0, -1.5], [10.0, 0.0]])  # waypoints around the wall
    planner = mpc.Planner(config)
    pos, vel = np.array([[0.0, 0.0]]), np.zeros((1, 2))
    crowd = PredictedCrowd.empty(horizon=12, dt=config.dt)
    from sinav.mpc.geometry import nearest_on_segments, obstacle_edges

    edges = obstacle_edges((wall, box))
    closest = math.inf
    for k in range(80):
        states = mpc.RobotStates(positions=pos, velocities=vel, stamp=k * config.dt)
        plan = planner.plan(states, crowd, [path], s_min=0.5, obstacles=[wall, box])
        assert not plan.is_fallback, plan.reason
        pos, vel = plan.positions[:, 1].copy(), plan.velocities[:, 1].copy()
        closest = min(closest, float(nearest_on_segments(pos, edges)[1].min()))
    assert closest >= config.robot_radius
    assert np.linalg.norm(pos[0] - [10.0, 0.0]) < 0.35


def test_velocity_at_is_the_planned_velocity_at_any_time_of_the_horizon() -> None:
    config = mpc.MpcConfig(**FAST)
    states = mpc.RobotStates(
        positions=[[0.0, 0.0], [0.0, 2.0]], velocities=[[0.3, 0.0], [0.0, 0.0]], stamp=4.0
    )
    plan = mpc.Planner(config).plan(
        states, PredictedCrowd.empty(horizon=12, dt=0.2), [[5.0, 0.0], [5.0, 2.0]], s_min=0.5
    )
    assert not plan.is_fallback, plan.reason
    np.testing.assert_allclose(plan.velocity_at(4.0), plan.velocities[:, 0])
    np.testing.assert_allclose(plan.velocity_at(4.0 + plan.dt), plan.velocity_commands)
    # double integrator: the acceleration of step k acts for the whole step
    for k, fraction in ((0, 0.25), (3, 0.5), (11, 0.9)):
        exact = plan.velocities[:, k] + fraction * plan.dt * plan.controls[:, k]
        np.testing.assert_allclose(plan.velocity_at(4.0 + (k + fraction) * plan.dt), exact)
    np.testing.assert_allclose(plan.velocity_at(100.0), plan.velocities[:, -1], atol=1e-12)
    with pytest.raises(mpc.ProblemShapeError, match="velocity_at: stamp must be .* >= the plan"):
        plan.velocity_at(3.9)


def test_the_deadline_bounds_the_whole_cycle_from_when_the_caller_began() -> None:
    import time

    config = mpc.MpcConfig(horizon=12, time_limit_s=0.05)
    states = mpc.RobotStates(positions=[[0.0, 0.0]], velocities=[[1.0, 0.0]])
    crowd = PredictedCrowd.empty(horizon=12, dt=0.2)
    planner = mpc.Planner(config, robot_count=1)
    # the caller spent the whole budget before planning (prediction): the cycle is late
    late = planner.plan(states, crowd, [[5.0, 0.0]], s_min=0.5, started=time.perf_counter() - 0.06)
    assert late.status is mpc.PlanStatus.FALLBACK_DEADLINE
    assert "no time left for a solve" in late.reason and "deadline of 50.0 ms" in late.reason
    assert late.timings.total_ms >= 60.0 and late.timings.solve_ms == 0.0  # not even tried
    speeds = np.linalg.norm(late.velocities[0], axis=1)
    assert np.all(np.diff(speeds) <= 1e-9) and speeds[-1] <= 1e-9  # brakes to rest
    # a cycle that begins now has the time and plans normally
    fresh = planner.plan(states, crowd, [[5.0, 0.0]], s_min=0.5)
    assert fresh.status is mpc.PlanStatus.OPTIMAL, fresh.reason
    # 3 ms left: less than the time kept for checking and falling back (at least 4 ms), so
    # the planner brakes at once rather than solve and fall back after the limit
    short = planner.plan(
        states, crowd, [[5.0, 0.0]], s_min=0.5, started=time.perf_counter() - 0.047
    )
    assert short.status is mpc.PlanStatus.FALLBACK_DEADLINE
    again = planner.plan(states, crowd, [[5.0, 0.0]], s_min=0.5)  # and plans again after it
    assert again.status is mpc.PlanStatus.OPTIMAL, again.reason
    assert short.timings.solve_ms == 0.0 and "no time left for a solve" in short.reason
    with pytest.raises(mpc.ProblemShapeError, match="started: expected a finite"):
        planner.plan(states, crowd, [[5.0, 0.0]], s_min=0.5, started=float("nan"))
    # the deadline is not the solve's alone: a limit shorter than any cycle always falls back
    tight = mpc.Planner(dataclasses.replace(config, time_limit_s=1e-6), robot_count=1)
    assert tight.plan(states, crowd, [[5.0, 0.0]], s_min=0.5).status is (
        mpc.PlanStatus.FALLBACK_DEADLINE
    )


def test_chance_margins_grow_only_up_to_the_uncertainty_horizon() -> None:
    from sinav.mpc.scene import crowd_at, held_uncertainty

    crowd = PredictedCrowd.constant_velocity(
        positions=[[2.0, 0.0]], velocities=[[0.0, 0.0]], horizon=12, dt=0.2, position_std=0.1
    )
    grown = crowd.covariances * (1.0 + np.arange(12))[None, :, None, None]
    crowd = dataclasses.replace(crowd, covariances=grown)
    samples = crowd_at(crowd, stamp=0.0, dt=0.2, steps=12)
    config = mpc.MpcConfig(horizon=12, uncertainty_horizon_s=0.6)
    held = held_uncertainty(samples, config)
    np.testing.assert_array_equal(held.covariances[:, :3], samples.covariances[:, :3])
    np.testing.assert_array_equal(
        held.covariances[:, 3:], np.broadcast_to(samples.covariances[:, 2:3], (1, 9, 2, 2))
    )
    np.testing.assert_array_equal(held.means, samples.means)
    whole = mpc.MpcConfig(horizon=12, uncertainty_horizon_s=None)
    assert held_uncertainty(samples, whole) is samples
    with pytest.raises(mpc.ConfigError, match="uncertainty_horizon_s"):
        mpc.MpcConfig(uncertainty_horizon_s=-1.0)
