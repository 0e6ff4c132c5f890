"""The interaction predictor: its filter, its forecast, the bank path and its evaluation."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from sinav.data import dataset_dir
from sinav.prediction import (
    PredictionConfig,
    PredictionError,
    TrackBank,
    TrackFrame,
    load_recording,
)
from sinav.prediction.evaluation import FIT_RELAXATION_TIMES, fit_interaction, score_scenes
from sinav.prediction.interaction import (
    InteractionParams,
    NoiseMoments,
    crowd_step,
    cubature_moments,
    cubature_points,
    forecast,
    forecast_points,
    nearest_neighbours,
    propagate,
    social_acceleration,
)
from sinav.prediction.scenes import build_scenes, interaction_scene_forecast

PARAMS = InteractionParams(social_strength=0.2, relaxation_time=5.0)


@pytest.fixture(scope="module")
def zara_scenes():
    return build_scenes(load_recording(dataset_dir("zara01")), obs=8, pred=12)


def _bank_forecast(scenes, row: int, params: InteractionParams):
    """Feed a fresh interaction bank the observed frames of one scene, as a deployment would."""
    bank = TrackBank(PredictionConfig(model="interaction", interaction=params))
    history, present = scenes.history[row], scenes.present[row]
    for k in range(scenes.obs):
        seen = np.flatnonzero(present & np.isfinite(history[:, k, 0]))
        bank.update(TrackFrame(stamp=scenes.dt * k, ids=seen, positions=history[seen, k]))
    return bank.predict(scenes.pred, scenes.dt), np.flatnonzero(present)


@pytest.mark.parametrize("row", [40, 400])
def test_bank_equals_the_batched_scene_evaluation(zara_scenes, row: int) -> None:
    """The evaluation scores exactly what a TrackBank(model="interaction") would predict."""
    one = zara_scenes.subset(np.array([row]))
    means, covariances, _ = interaction_scene_forecast(one, PARAMS)
    crowd, slots = _bank_forecast(zara_scenes, row, PARAMS)
    assert crowd.count == slots.shape[0] >= 2
    np.testing.assert_allclose(crowd.means, means[0, slots], atol=1e-9)
    np.testing.assert_allclose(crowd.covariances, covariances[0, slots], atol=1e-9)


def _random_posteriors(count: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    mean = np.column_stack(
        [
            rng.uniform(-4, 4, (count, 2)),
            rng.normal(0, 0.6, (count, 2)),
            rng.normal(0, 0.6, (count, 2)),
        ]
    )
    factor = rng.normal(0, 0.05, (count, 6, 6))
    return mean, factor @ np.swapaxes(factor, 1, 2) + 1e-3 * np.eye(6)


@pytest.mark.parametrize("strength", [0.05, 0.5])
def test_fast_forecast_equals_the_explicit_ensemble(strength: float) -> None:
    """Waveform relaxation over the horizon = the 12 points simulated step by step.

    With robots and a wall; the means agree to the relaxation tolerance plus the pushes of
    the pairs left out (below NEGLIGIBLE_PUSH along the way), the covariances to rounding.
    """
    rng = np.random.default_rng(5)
    mean, covariance = _random_posteriors(25, seed=3)
    options = {
        "horizon": 15,
        "dt": 0.4,
        "scene": np.zeros(25, dtype=np.int64),
        "q_velocity": np.full(25, 0.03),
        "params": dataclasses.replace(PARAMS, social_strength=strength),
        "robots": np.cumsum(rng.normal(0, 0.3, (2, 16, 2)), axis=1),
        "segments": np.array([[[-3.0, 1.0], [3.0, 1.5]]]),
    }
    fast = forecast(mean, covariance, **options)
    points = forecast_points(mean, covariance, **options)
    free = forecast(
        mean, covariance, **{**options, "params": dataclasses.replace(PARAMS, social_strength=0)}
    )
    assert np.abs(points[0] - free[0]).max() > 0.05  # the pushes matter here
    np.testing.assert_allclose(fast[0], points[0], atol=1e-4)
    np.testing.assert_allclose(fast[1], points[1], atol=1e-9)


def test_closed_form_update_step_equals_the_cubature_transform() -> None:
    """The closed form of propagate equals the 12 points stepped through crowd_step.

    ``A m + h push`` and ``A P A'`` where no point reaches the speed cap, the points where
    one could (a fast walker).
    """
    mean, covariance = _random_posteriors(20, seed=8)
    mean[3, 2:4] = [2.9, 0.0]  # some of its points exceed 3 m/s
    covariance[3, 2:4, 2:4] += 0.1 * np.eye(2)
    params = dataclasses.replace(PARAMS, social_strength=0.4, intent_psd=0.0)
    scene = np.zeros(20, dtype=np.int64)
    fast_mean, fast_cov = propagate(mean, covariance, 0.4, scene, np.zeros(20), params)
    neighbours = nearest_neighbours(
        mean[:, 0:2], scene, count=params.neighbours, radius=params.neighbour_radius
    )
    points = np.ascontiguousarray(np.moveaxis(cubature_points(mean, covariance), 2, 0))
    stepped = crowd_step(points, 0.4, neighbours, params)
    slow_mean, slow_cov = cubature_moments(np.moveaxis(stepped, 0, 2))
    assert np.hypot(stepped[2, :, 3], stepped[3, :, 3]).max() == pytest.approx(3.0)
    np.testing.assert_allclose(fast_mean, slow_mean, atol=1e-12)
    np.testing.assert_allclose(fast_cov, slow_cov, atol=1e-10)


def test_a_lone_walker_relaxes_to_its_intent_in_closed_form() -> None:
    """Without neighbours the step is linear: v_k = u + (1 - h / tau)^k (v_0 - u)."""
    mean = np.array([[0.0, 0.0, 1.0, 0.0, 0.5, 0.5]])
    covariance = 1e-4 * np.eye(6)[None]
    h, tau, steps = 0.4, PARAMS.relaxation_time, 10
    means, covariances = forecast(
        mean,
        covariance,
        horizon=steps,
        dt=h,
        scene=np.zeros(1, dtype=np.int64),
        q_velocity=np.array([0.02]),
        params=PARAMS,
    )
    decay = (1 - h / tau) ** np.arange(1, steps + 1)
    velocity = np.array([0.5, 0.5]) + decay[:, None] * np.array([0.5, -0.5])
    np.testing.assert_allclose(means[0], h * np.cumsum(velocity, axis=0), atol=1e-12)
    eigen = np.linalg.eigvalsh(covariances[0])
    assert np.all(eigen > 0) and np.all(np.diff(covariances[0, :, 0, 0]) > 0)


def _walker_bank(params: InteractionParams) -> TrackBank:
    """One pedestrian walking along +x at 1 m/s, observed for 3.2 s."""
    bank = TrackBank(PredictionConfig(model="interaction", interaction=params))
    for k in range(9):
        bank.update(TrackFrame(stamp=0.4 * k, ids=[7], positions=[[0.4 * k - 3.2, 0.02]]))
    return bank


def test_pedestrians_avoid_a_robot_on_their_path_and_walls() -> None:
    params = dataclasses.replace(PARAMS, social_strength=1.0)
    bank = _walker_bank(params)
    free = bank.predict(10, 0.4)
    robot = np.tile([[2.0, 0.0]], (11, 1))[None]  # standing 2 m ahead, on the line
    avoided = bank.predict(10, 0.4, agents=robot, agent_radius=0.3)
    assert np.abs(free.means[0, :, 1]).max() < 0.05
    assert np.abs(avoided.means[0, -1, 1]) > np.abs(free.means[0, -1, 1]) + 0.1
    assert avoided.means[0, -1, 0] < free.means[0, -1, 0]  # slowed by the robot ahead
    wall = [np.array([[-5.0, 0.6], [10.0, 0.6]])]  # a wall 0.6 m to the left (+y)
    pushed = bank.predict(10, 0.4, obstacles=wall)
    assert pushed.means[0, -1, 1] < free.means[0, -1, 1] - 0.02
    kalman = _walker_bank(params)
    assert np.isfinite(kalman.predict(10, 0.4).means).all()


def _reference_acceleration(positions, velocities, neighbours, params, robots, robot_radius):
    """social_acceleration's documented formula, one pair at a time in plain Python."""
    strength, decay, lam = params.social_strength, params.social_range, params.anisotropy
    sources = [(positions[j], velocities[j], 2 * params.body_radius) for j in range(len(positions))]
    sources += [(robot[0], robot[1], params.body_radius + robot_radius) for robot in robots]
    result, receding = np.zeros_like(positions), 0
    for i, (position, velocity) in enumerate(zip(positions, velocities, strict=True)):
        speed = float(np.hypot(*velocity))
        heading = velocity / max(speed, 1e-6)
        partners = [j for j in neighbours[i] if j < len(positions)]
        partners += [len(positions) + r for r in range(len(robots))]
        for j in partners:
            source, source_velocity, reach = sources[j]
            offset, relative = position - source, velocity - source_velocity
            receding += offset @ relative >= 0.0
            t = min(max(-offset @ relative / (relative @ relative + 1e-9), 0.0), 3.0)
            future = offset + t * relative
            now, then = float(np.hypot(*offset)), float(np.hypot(*future)) + 1e-9
            closest, current = np.exp((reach - then) / decay), np.exp((reach - now) / decay)
            gain = max(strength * closest - strength * current, 0.0)
            cos = offset @ heading / (now + 1e-9)
            weight = lam + (1 - lam) * (1 - cos) / 2  # the source lies at -offset
            result[i] += gain * weight * future / then
    return result, receding


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_social_acceleration_equals_a_pairwise_loop(seed: int) -> None:
    # approaching and receding pairs, robots, agents at rest: the batched force (which
    # evaluates only the approaching pairs) equals the formula pair by pair
    rng = np.random.default_rng(seed)
    count = 40
    positions = rng.uniform(-4.0, 4.0, (count, 2))
    velocities = rng.normal(0.0, 1.0, (count, 2))
    velocities[:5] = 0.0  # at rest: heading 0, approached only by others
    robots = np.stack([rng.uniform(-4.0, 4.0, (3, 2)), rng.normal(0.0, 1.0, (3, 2))], axis=1)
    params = dataclasses.replace(PARAMS, social_strength=1.5, neighbours=4)
    table = nearest_neighbours(
        positions, np.zeros(count, dtype=np.int64), count=params.neighbours, radius=3.0
    )
    batched = social_acceleration(
        positions, velocities, table, params, robots=robots, robot_radius=0.25
    )
    expected, receding = _reference_acceleration(positions, velocities, table, params, robots, 0.25)
    assert np.abs(expected).max() > 0.1  # the scene does interact
    assert 20 <= receding <= 200  # of 280 pairs: both kinds occur
    np.testing.assert_allclose(batched, expected, rtol=1e-9, atol=1e-12)


def test_robots_and_obstacles_are_validated() -> None:
    bank = _walker_bank(PARAMS)
    with pytest.raises(PredictionError, match=r"agents must have shape \('any', 11, 2\)"):
        bank.predict(10, 0.4, agents=np.zeros((2, 10, 2)))
    with pytest.raises(PredictionError, match="agents must be finite"):
        bank.predict(10, 0.4, agents=np.full((1, 11, 2), np.nan))
    with pytest.raises(PredictionError, match="agent_radius"):
        bank.predict(10, 0.4, agents=np.zeros((1, 11, 2)), agent_radius=0.0)
    with pytest.raises(PredictionError, match=r"obstacles\[0\]"):
        bank.predict(10, 0.4, obstacles=[np.zeros((1, 2))])
    with pytest.raises(PredictionError, match="PredictionConfig.model"):
        PredictionConfig(model="social-lstm")  # type: ignore[arg-type]


@pytest.mark.parametrize(("r", "q"), [(0.0, 0.02), (0.04, 0.05)])
def test_noise_moments_recover_the_sensor_noise(r: float, q: float) -> None:
    """Synthetic walkers with known noise: the pooled moments estimate r and q."""
    rng = np.random.default_rng(11)
    h = 0.4
    tracks, length = 300, 12
    velocity = rng.normal(0, 1, (tracks, 1, 2)) + np.cumsum(
        rng.normal(0, np.sqrt(q * h), (tracks, length, 2)), axis=1
    )
    truth = np.cumsum(h * velocity, axis=1)
    measured = truth + rng.normal(0, max(r, 1e-12), truth.shape) * (r > 0)
    moments = NoiseMoments.empty(1)
    for k in range(3, length):
        moments = moments.added(
            np.zeros(tracks, dtype=np.int64), measured[:, k - 3 : k + 1], np.full((tracks, 3), h)
        )
    prior = InteractionParams(noise_prior_weight=0.0, velocity_psd=0.03)
    r_hat, q_hat = moments.estimate(prior)
    assert r_hat[0] == pytest.approx(max(r, 1e-3), abs=0.006)
    assert q_hat[0] == pytest.approx(q, rel=0.15)


def test_scene_scores_and_fit_on_a_small_training_set(zara_scenes) -> None:
    training = zara_scenes.subset(np.arange(0, 200, 4))
    fit = fit_interaction([training])
    assert fit.params.relaxation_time in FIT_RELAXATION_TIMES
    assert len(fit.trials) == 4 + 3 + 5 + 4 and fit.windows == training.windows
    assert {trial["parameter"] for trial in fit.trials} == {
        "relaxation_time",
        "social_strength",
        "intent_psd",
        "noise_prior_weight",
    }
    assert len(fit.params.variance_profile) == 12 and fit.params.profile_step == 0.4
    # the profile puts 95 % of the training positions inside the ellipse at every step
    own = score_scenes(training, params=fit.params, kf_config=PredictionConfig())
    np.testing.assert_allclose(own.interaction.coverage_by_step, 0.95, atol=0.005)
    scored = zara_scenes.subset(np.arange(400, 500, 5))
    scores = score_scenes(scored, params=fit.params, kf_config=PredictionConfig())
    assert scores.windows == scored.windows
    assert sum(entry["windows"] for entry in scores.by_density.values()) == scores.windows
    assert len(scores.interaction.coverage_by_step) == 12
    assert 0.5 < scores.interaction.coverage95 <= 1.0
    assert scores.interaction.ade < 2 * scores.cv.ade


def test_variance_profile_is_interpolated_in_horizon_time_and_validated() -> None:
    params = InteractionParams(
        variance_profile=(1.0, 2.0, 4.0), profile_step=0.4, covariance_scale=2
    )
    # 0.2 s steps: 0.2 s before the first knot holds it, 1.4 s past the last holds it
    np.testing.assert_allclose(
        params.variance_factors(0.2, 7), 2 * np.array([1.0, 1.0, 1.5, 2.0, 3.0, 4.0, 4.0])
    )
    flat = InteractionParams(variance_profile=(), covariance_scale=1.5)
    np.testing.assert_allclose(flat.variance_factors(0.4, 3), 1.5)
    with pytest.raises(PredictionError, match=r"variance_profile\[1\]"):
        InteractionParams(variance_profile=(1.0, -2.0))
    with pytest.raises(PredictionError, match="variance_profile must be a sequence"):
        InteractionParams(variance_profile=3.0)  # type: ignore[arg-type]
    assert params.as_dict()["variance_profile"] == [1.0, 2.0, 4.0]


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_nearest_neighbours_are_the_nearest_of_the_same_scene(seed: int) -> None:
    rng = np.random.default_rng(seed)
    count, k, radius = 60, 3, 2.0
    positions = rng.uniform(-4.0, 4.0, (count, 2))
    coincident = seed % 2 == 0  # then kd-tree rows need not list each agent itself first
    if coincident:
        positions[1] = positions[0]  # each is the other's nearest neighbour, not itself
    scene = np.sort(rng.integers(0, 2 + seed % 2, count))
    table = nearest_neighbours(positions, scene, count=k, radius=radius)
    distance = np.linalg.norm(positions[:, None] - positions[None], axis=2)
    for i in range(count):
        others = [j for j in range(count) if j != i and scene[j] == scene[i]]
        near = sorted(distance[i, j] for j in others if distance[i, j] < radius)[:k]
        chosen = [j for j in table[i] if j < count]
        assert all(j != i and scene[j] == scene[i] for j in chosen)
        np.testing.assert_allclose([distance[i, j] for j in chosen], near, rtol=0, atol=1e-12)
        assert list(table[i, len(chosen) :]) == [count] * (k - len(chosen))
    if coincident:
        assert table[0, 0] == 1 and table[1, 0] == 0
