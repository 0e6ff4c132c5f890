"""Fallback reduction: margin-only overlaps, evasive plans, relaxed raised bounds, cold starts."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from sinav import edm, mpc
from sinav.mpc import rescue
from sinav.mpc.rescue import evasive_plan, relaxed_bound, safe_stop
from sinav.mpc.scene import crowd_at, crowd_within, make_scene
from sinav.mpc.structure import build_structure
from sinav.mpc.terms.pedestrians import REST_SPEED, moving_contact
from sinav.prediction import PredictedCrowd

FAST = {"horizon": 12, "time_limit_s": 0.0}


def _crowd(config, positions, velocities, stamp=0.0, std=0.05) -> PredictedCrowd:
    return PredictedCrowd.constant_velocity(
        positions=np.asarray(positions, float).reshape(-1, 2),
        velocities=np.asarray(velocities, float).reshape(-1, 2),
        horizon=config.horizon,
        dt=config.dt,
        stamp=stamp,
        position_std=std,
    )


def _checked(plan: mpc.Plan, config: mpc.MpcConfig, peds: np.ndarray) -> None:
    """Independent check of a non-fallback plan: limits, exact s, no contact early on."""
    assert not plan.is_fallback, plan.reason
    assert float(edm.invisibility(plan.g.as_array())) >= plan.s_bound - 1e-9
    assert plan.s_bound >= plan.s_min - 1e-12
    speeds = np.linalg.norm(plan.velocities, axis=-1)
    assert np.all(speeds <= config.max_speed * (1 + 1e-9))
    assert np.all(np.linalg.norm(plan.controls, axis=-1) <= config.max_accel * (1 + 1e-9))
    gaps = np.linalg.norm(
        plan.positions[:, 1 : config.check_steps + 1, None] - peds[None, :, None], axis=-1
    )
    assert gaps.min() >= config.collision_distance - 1e-9


@pytest.mark.parametrize("gap", [0.62, 0.66, 0.69])
def test_margin_only_overlap_gives_a_checked_plan(gap: float) -> None:
    # A standing pedestrian inside the inflated disc (safety + chance + cap) but not touching:
    # this used to be FALLBACK_INFEASIBLE ("inside the safety disc").
    config = mpc.MpcConfig(**FAST)
    assert config.collision_distance < gap < config.pedestrian_clearance
    ped = np.array([[gap, 0.0]])
    states = mpc.RobotStates(positions=[[0.0, 0.0]], velocities=[[0.0, 0.0]])
    plan = mpc.Planner(config).plan(
        states, _crowd(config, ped, [[0.0, 0.0]]), [[-5.0, 0.0]], s_min=0.5
    )
    _checked(plan, config, ped)
    # and it moves away from the pedestrian, not into it
    assert plan.positions[0, -1, 0] < -0.05


def test_contact_still_gives_flagged_fallback() -> None:
    config = mpc.MpcConfig(**FAST)
    states = mpc.RobotStates(positions=[[0.0, 0.0]], velocities=[[0.0, 0.0]])
    plan = mpc.Planner(config).plan(
        states, _crowd(config, [[0.5, 0.0]], [[0.0, 0.0]]), [[5.0, 0.0]], s_min=0.5
    )
    assert plan.status is mpc.PlanStatus.FALLBACK_INFEASIBLE
    assert "contact" in plan.reason


def test_evasive_plan_passes_the_check_where_braking_would_collide() -> None:
    # Robot at 1 m/s, a pedestrian crossing just ahead: braking straight ahead leaves the
    # robot in its path within the checked steps, a manoeuvre clears it.
    config = mpc.MpcConfig(**FAST)
    structure = build_structure(config, 1)
    states = mpc.RobotStates(positions=[[0.0, 0.0]], velocities=[[1.0, 0.0]])
    crowd = _crowd(config, [[0.6, -1.0]], [[0.0, 1.0]])
    samples = crowd_at(crowd, stamp=0.0, dt=config.dt, steps=config.horizon)
    scene = make_scene(
        config,
        robots=states,
        samples=samples,
        paths=(np.array([[6.0, 0.0]]),),
        obstacles=(),
        s_bound=0.5,
        caps=config.nominal_caps.as_array(),
        applied=np.zeros((1, 2)),
        reference_speed=config.max_speed,
    )
    braking = mpc.braking_plan(
        states, config, status=mpc.PlanStatus.FALLBACK_CHECK_FAILED, reason="test"
    )
    brake_gap = np.linalg.norm(
        braking.positions[0, 1 : config.check_steps + 1] - samples.means[0, : config.check_steps],
        axis=-1,
    ).min()
    assert brake_gap < config.collision_distance  # braking alone would touch
    rescued = evasive_plan(structure, scene, None, 0.5)
    assert rescued is not None
    checked, used = rescued
    assert checked.ok and used.s_bound >= 0.5
    gap = np.linalg.norm(
        checked.states[0, 1 : config.check_steps + 1, :2] - samples.means[0, : config.check_steps],
        axis=-1,
    ).min()
    assert gap >= config.collision_distance
    assert float(edm.invisibility(checked.g)) >= used.s_bound - 1e-9


def test_raised_bound_is_relaxed_to_what_the_spacing_allows_never_below_s_min() -> None:
    config = mpc.MpcConfig(**FAST)
    structure = build_structure(config, 2)
    zone = np.array([[10.0, -1.0], [12.0, -1.0], [12.0, 1.0], [10.0, 1.0]])
    # two robots 0.8 m apart: high realised cohesion, s = 0.9 is out of reach
    states = mpc.RobotStates(positions=[[5.0, 0.0], [5.0, 0.8]], velocities=np.zeros((2, 2)))
    empty = PredictedCrowd.empty(horizon=config.horizon, dt=config.dt)
    samples = crowd_at(empty, stamp=0.0, dt=config.dt, steps=config.horizon)
    scene = make_scene(
        config,
        robots=states,
        samples=samples,
        paths=(states.positions[:1], states.positions[1:]),
        obstacles=(),
        s_bound=0.9,
        caps=config.nominal_caps.as_array(),
        applied=np.zeros((2, 2)),
        reference_speed=config.max_speed,
    )
    lowered, caps = relaxed_bound(structure, scene)
    reach = float(edm.invisibility(np.array([3.0, 0.3, 1.2, caps[3]])))  # box corner, that GC
    assert lowered == pytest.approx(reach) and lowered < 0.9
    # the cohesion the 0.8 m spacing needs (robots at rest: nothing shrinks it)
    assert caps[3] == pytest.approx(1.0 - (0.8 - config.robot_clearance) / config.robot_spread)
    # a bound the spacing allows keeps its value, only the caps move (the speed falls)
    kept, slower = relaxed_bound(structure, dataclasses.replace(scene, s_bound=0.75))
    assert kept == 0.75 and slower[3] == caps[3]
    assert float(edm.invisibility(slower)) >= 0.75 - 1e-12
    # robots spread wide enough: nothing changes
    wide = dataclasses.replace(scene, x0=scene.x0 + np.array([[0, 0, 0, 0], [0, 3.0, 0, 0]]))
    assert relaxed_bound(structure, wide) == (wide.s_bound, wide.caps)
    plan = mpc.Planner(config).plan(
        states, empty, states.positions, s_min=0.3, mode="intervention", zones=[zone]
    )
    assert not plan.is_fallback, plan.reason
    assert plan.s_bound >= 0.3 and plan.s >= plan.s_bound - 1e-9
    assert float(edm.invisibility(plan.g.as_array())) >= plan.s_bound - 1e-9


def test_start_from_rest_among_pedestrians_has_no_backward_motion() -> None:
    # Robot at rest, goal ahead, a pedestrian crossing ahead of it: the cold start used to
    # linearise about standing still and back the robot up / loop.
    config = mpc.MpcConfig(time_limit_s=0.0)
    planner = mpc.Planner(config)
    pos, vel = np.array([[0.0, 0.0]]), np.zeros((1, 2))
    goal = np.array([[8.0, 0.0]])
    ped0, ped_v = np.array([[2.5, -2.0], [3.5, 2.5]]), np.array([[0.0, 1.0], [0.0, -1.0]])
    xs = [0.0]
    for k in range(15):
        t = k * config.dt
        plan = planner.plan(
            mpc.RobotStates(positions=pos, velocities=vel, stamp=t),
            _crowd(config, ped0 + t * ped_v, ped_v, t),
            goal,
            s_min=0.5,
        )
        pos, vel = plan.positions[:, 1].copy(), plan.velocities[:, 1].copy()
        xs.append(float(pos[0, 0]))
    assert min(np.diff(xs)) > -0.02  # never moves back toward the start
    assert xs[-1] > 2.0  # and makes progress


def test_arrival_without_overshoot() -> None:
    config = mpc.MpcConfig(time_limit_s=0.0)
    planner = mpc.Planner(config)
    pos, vel = np.array([[0.0, 0.0], [0.0, 2.0]]), np.zeros((2, 2))
    goals = pos + [6.0, 0.5]
    empty = PredictedCrowd.empty(horizon=config.horizon, dt=config.dt)
    furthest = -np.inf
    for k in range(40):
        plan = planner.plan(
            mpc.RobotStates(positions=pos, velocities=vel, stamp=k * config.dt),
            empty,
            goals,
            s_min=0.5,
        )
        pos, vel = plan.positions[:, 1].copy(), plan.velocities[:, 1].copy()
        direction = (goals - [[0.0, 0.0], [0.0, 2.0]]) / np.linalg.norm([6.0, 0.5])
        along = np.einsum("ij,ij->i", pos - goals, direction)
        furthest = max(furthest, float(along.max()))
    assert furthest < 0.1  # never beyond the goal by more than 10 cm
    assert np.linalg.norm(pos - goals, axis=1).max() < 0.1


def test_intervention_intercept_lies_between_entrant_and_zone() -> None:
    config = mpc.MpcConfig(guard=mpc.GuardPostConfig(enabled=False), time_limit_s=0.0)
    zone = np.array([[10.0, -1.0], [12.0, -1.0], [12.0, 1.0], [10.0, 1.0]])
    # an entrant walking diagonally toward the zone's lower-left face
    crowd = _crowd(config, [[6.0, -3.0]], [[1.0, 0.6]])
    samples = crowd_at(crowd, stamp=0.0, dt=config.dt, steps=config.horizon)
    from sinav.mpc.modes import intrusion_threats

    points, times = intrusion_threats(samples, (zone,), config.dt, config.intercept.offset)
    assert points.shape == (1, 2) and times[0] > 0
    # outside the zone, and closer to the entrant's path than the zone centre is
    from sinav.mpc.geometry import points_in_polygon

    assert not points_in_polygon(points, zone)[0]
    centre = zone.mean(axis=0)
    entrant = samples.now[0]
    assert np.linalg.norm(points[0] - entrant) < np.linalg.norm(centre - entrant)
    planner = mpc.Planner(config)
    states = mpc.RobotStates(positions=[[11.0, 3.0]], velocities=[[0.0, 0.0]])
    plan = planner.plan(
        states, crowd, np.array([[11.0, 3.0]]), s_min=0.3, mode="intervention", zones=[zone]
    )
    assert not plan.is_fallback, plan.reason
    heading = plan.positions[0, -1] - plan.positions[0, 0]
    assert np.dot(heading, points[0] - states.positions[0]) > 0  # moves to block


def test_robots_closing_in_get_the_spacing_they_cannot_avoid() -> None:
    """Closing at v, two robots lose up to v^2 / (4 a) of spacing before they can stop."""
    config = mpc.MpcConfig(**FAST)
    structure = build_structure(config, 2)
    empty = PredictedCrowd.empty(horizon=config.horizon, dt=config.dt)
    samples = crowd_at(empty, stamp=0.0, dt=config.dt, steps=config.horizon)

    def caps_for(velocities):
        states = mpc.RobotStates(positions=[[0.0, 0.0], [0.0, 1.4]], velocities=velocities)
        scene = make_scene(
            config, robots=states, samples=samples,
            paths=(states.positions[:1], states.positions[1:]), obstacles=(), s_bound=1.0,
            caps=edm.LOWER, applied=np.zeros((2, 2)), reference_speed=config.max_speed,
        )  # fmt: skip
        return relaxed_bound(structure, scene)[1]

    closing = 1.2  # m/s, robot 1 heading straight at robot 0
    spacing = 1.4 - closing**2 / (4 * config.braking_accel)
    expected = 1.0 - (spacing - config.robot_clearance) / config.robot_spread
    assert caps_for([[0.0, 0.0], [0.0, -closing]])[3] == pytest.approx(expected)
    apart = 1.0 - (1.4 - config.robot_clearance) / config.robot_spread  # moving apart: as now
    assert caps_for([[0.0, 0.0], [0.0, closing]])[3] == pytest.approx(apart)


def _dense_moving_contact(config, scene, states):
    """Reference for :func:`moving_contact`: every robot, pedestrian and step, in loops."""
    crowd = scene.crowd
    velocities = mpc.models.world_velocities(config.model, states)
    speeds = np.linalg.norm(velocities, axis=-1)
    for i in range(states.shape[0]):
        for p in range(crowd.count):
            if not scene.candidates[i, p]:
                continue
            track = np.concatenate([crowd.now[p][None], crowd.means[p]], axis=0)
            for k in range(states.shape[1] - 1):
                if max(speeds[i, k], speeds[i, k + 1]) <= REST_SPEED:
                    continue
                start = states[i, k, :2] - track[k]
                change = (states[i, k + 1, :2] - states[i, k, :2]) - (track[k + 1] - track[k])
                tau = np.clip(-start @ change / max(change @ change, 1e-12), 0.0, 1.0)
                if np.linalg.norm(start + tau * change) < config.collision_distance:
                    return i, int(crowd.ids[p]), k + 1
    return None


def test_pruning_far_pedestrians_changes_no_fallback_or_check(monkeypatch) -> None:
    # A dense random crowd around a moving team: safe_stop and evasive_plan leave out the
    # pedestrians that cannot change a score, the moving-contact check those outside the
    # selection radius; switched off (everyone kept) the rescue gives the very same controls,
    # and the check agrees with a loop over every robot, pedestrian and step.
    config = mpc.MpcConfig(**FAST)
    structure = build_structure(config, 3)
    rng = np.random.default_rng(7)
    states = mpc.RobotStates(
        positions=[[0.0, 0.0], [1.2, 0.3], [-1.0, 1.0]],
        velocities=[[1.0, 0.2], [0.8, -0.4], [0.0, 1.1]],
    )
    peds = rng.uniform(-12.0, 12.0, (400, 2))
    peds = peds[np.linalg.norm(peds - [0.0, 0.5], axis=1) > 2.5][:200]  # room to evade
    crowd = _crowd(config, peds, rng.normal(0.0, 0.8, (200, 2)))
    samples = crowd_at(crowd, stamp=0.0, dt=config.dt, steps=config.horizon)
    scene = make_scene(
        config,
        robots=states,
        samples=samples,
        paths=tuple(np.array([[8.0, y]]) for y in (0.0, 1.0, 2.0)),
        obstacles=(),
        s_bound=0.5,
        caps=config.nominal_caps.as_array(),
        applied=np.zeros((3, 2)),
        reference_speed=config.max_speed,
    )
    assert crowd_within(samples, scene.x0[0, :2], 3.0).count < 50  # it does prune

    def rescue_controls():
        evasive = evasive_plan(structure, scene, None, 0.5)
        return safe_stop(structure, scene), None if evasive is None else evasive[0].controls

    pruned = rescue_controls()
    monkeypatch.setattr(rescue, "crowd_within", lambda crowd, origin, radius: crowd)
    dense = rescue_controls()
    np.testing.assert_array_equal(pruned[0], dense[0])
    assert pruned[1] is not None and dense[1] is not None
    np.testing.assert_array_equal(pruned[1], dense[1])

    touched = 0
    for _ in range(20):  # random walks from the robots' states, some of them into someone
        steps = rng.normal(0.0, 0.25, (3, config.horizon, 4))
        states_path = np.concatenate([scene.x0[:, None], scene.x0[:, None] + steps.cumsum(1)], 1)
        verdict = moving_contact(config, scene, states_path)
        expected = _dense_moving_contact(config, scene, states_path)
        assert (verdict is None) == (expected is None)
        if expected is not None:
            touched += 1
            i, pedestrian, k = expected
            assert verdict.startswith(f"robot {i} would touch predicted pedestrian {pedestrian} ")
            assert f"at step {k} " in verdict
    assert touched > 0
