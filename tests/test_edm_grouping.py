"""Motion grouping: one frame, and a short window of motion held in a MotionHistory."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sinav import edm

DT = 0.4


def _scene():
    positions = np.array(
        [[0, 0], [1.0, 0.2], [1.8, -0.1], [8, 8], [8.7, 8.2], [-5, 3], [-5.5, 3.2]]
    )
    velocities = np.array(
        [[1.2, 0], [1.2, 0.1], [1.1, 0], [0, -1.3], [0.1, -1.3], [1.4, 0], [-1.4, 0]]
    )
    return positions, velocities


def _history(frames):
    """A MotionHistory from (ids, positions, velocities) per 0.4 s step."""
    history = edm.MotionHistory.empty()
    for step, (ids, positions, velocities) in enumerate(frames):
        history = history.appended(step * DT, ids, positions, velocities, keep=10.0)
    return history


def _walkers(starts, velocities, steps):
    """Constant-velocity walkers: frames of (ids, positions, velocities)."""
    starts, velocities = np.asarray(starts, float), np.asarray(velocities, float)
    ids = np.arange(starts.shape[0])
    return [(ids, starts + step * DT * velocities, velocities) for step in range(steps)]


def test_one_frame_separates_proximity_and_velocity():
    positions, velocities = _scene()
    labels = edm.group_pedestrians(positions, velocities)
    assert labels.tolist() == [0, 0, 0, 1, 1, 2, 3]  # the last two are close but walk apart


def test_one_frame_min_speed_leaves_people_standing_alone():
    positions = np.array([[0.0, 0.0], [0.6, 0.0], [5.0, 0.0], [5.6, 0.0]])
    velocities = np.array([[0.0, 0.0], [0.05, 0.0], [1.2, 0.0], [1.2, 0.0]])
    assert edm.group_pedestrians(positions, velocities).tolist() == [0, 0, 1, 1]
    moving_only = edm.group_pedestrians(positions, velocities, min_speed=0.4)
    assert moving_only.tolist() == [0, 1, 2, 2]


@settings(max_examples=40, deadline=None)
@given(
    st.permutations(range(7)),
    st.floats(-np.pi, np.pi),
    st.tuples(st.floats(-50, 50), st.floats(-50, 50)),
)
def test_grouping_is_invariant_to_order_and_rigid_motion(order, angle, shift):
    positions, velocities = _scene()
    reference = edm.group_pedestrians(positions, velocities)
    rotation = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    order = np.array(order)
    moved = edm.group_pedestrians(
        positions[order] @ rotation.T + np.array(shift), velocities[order] @ rotation.T
    )
    same_group = reference[:, None] == reference[None, :]
    moved_same = np.empty_like(same_group)
    moved_same[np.ix_(order, order)] = moved[:, None] == moved[None, :]
    np.testing.assert_array_equal(moved_same, same_group)


def test_one_frame_validates_input():
    with pytest.raises(edm.EdmError, match=r"velocities must have shape \(2, 2\)"):
        edm.group_pedestrians(np.zeros((2, 2)), np.zeros((3, 2)))
    with pytest.raises(edm.EdmError, match="positions must be finite"):
        edm.group_pedestrians(np.full((2, 2), np.nan), np.zeros((2, 2)))
    with pytest.raises(edm.EdmError, match="GroupingConfig.max_distance must be a finite"):
        edm.group_pedestrians(np.zeros((2, 2)), np.zeros((2, 2)), max_distance=-1.0)
    assert edm.group_pedestrians(np.zeros((0, 2)), np.zeros((0, 2))).shape == (0,)


def test_history_keeps_the_window_and_the_people_in_it():
    history = _history(
        [
            ([1, 2], [[0, 0], [1, 0]], [[1, 0], [1, 0]]),
            ([2, 3], [[1.4, 0], [5, 5]], [[1, 0], [0, 1]]),
            ([3], [[5, 5.4]], [[0, 1]]),
        ]
    )
    assert history.ids.tolist() == [1, 2, 3]
    assert history.present.tolist() == [[1, 1, 0], [0, 1, 1], [0, 0, 1]]
    np.testing.assert_allclose(history.positions[1, 1], [1.4, 0])
    np.testing.assert_allclose(history.positions[0, 2], [0, 0])  # absent: 0, masked
    shorter = history.appended(1.2, [3], [[5, 5.8]], [[0, 1]], keep=0.5)
    assert shorter.stamps.tolist() == pytest.approx([0.8, 1.2])
    assert shorter.ids.tolist() == [3]  # 1 and 2 are seen in no kept sample
    assert not history.positions.flags.writeable


def test_history_rejects_bad_samples():
    history = _history([([1], [[0, 0]], [[1, 0]])])
    with pytest.raises(edm.EdmError, match="stamp must be later"):
        history.appended(0.0, [1], [[0, 0]], [[1, 0]], keep=1.0)
    with pytest.raises(edm.EdmError, match="ids must be unique"):
        history.appended(0.4, [1, 1], [[0, 0], [1, 1]], [[1, 0], [1, 0]], keep=1.0)
    with pytest.raises(edm.EdmError, match=r"velocities must have shape \(1, 2\)"):
        history.appended(0.4, [1], [[0, 0]], [[1, 0], [1, 0]], keep=1.0)
    with pytest.raises(edm.EdmError, match="strictly increasing"):
        edm.MotionHistory(
            stamps=np.array([1.0, 1.0]),
            ids=np.array([1]),
            positions=np.zeros((2, 1, 2)),
            velocities=np.zeros((2, 1, 2)),
            present=np.ones((2, 1), dtype=bool),
        )


def test_pair_features_average_the_samples_both_are_seen():
    history = _history(
        [
            ([1], [[0, 0]], [[1, 0]]),  # 2 not yet seen: this sample does not count for the pair
            ([1, 2], [[0, 0], [3, 4]], [[1, 0], [1, 1]]),
            ([1, 2], [[0, 0], [0, 1]], [[0, 0], [1, 0]]),
        ]
    )
    pairs = edm.pair_motion(history, [2, 1], window=10.0)
    assert pairs.samples.tolist() == [[2, 2], [2, 3]]
    assert pairs.distance[0, 1] == pytest.approx((5.0 + 1.0) / 2)
    assert pairs.velocity_difference[0, 1] == pytest.approx((1.0 + 1.0) / 2)
    assert pairs.speed[0, 1] == pytest.approx((1.0 + 0.0) / 2)
    newest = edm.pair_motion(history, [1, 2], window=0.0)
    assert newest.samples[0, 1] == 1 and newest.distance[0, 1] == pytest.approx(1.0)
    with pytest.raises(edm.EdmError, match=r"ids \[7\] are not in the newest sample"):
        edm.pair_motion(history, [1, 7], window=1.0)


def test_the_window_ignores_a_stranger_passing_close():
    # 0 and 1 walk together; 2 walks the other way and passes within 1 m of them at the end.
    frames = _walkers(
        [[0.0, 0.0], [0.0, 0.8], [4.2, 1.6]],
        [[1.2, 0.0], [1.2, 0.0], [-1.0, 0.0]],
        steps=5,
    )
    history = _history(frames)
    ids = frames[-1][0]
    config = edm.GroupingConfig(max_distance=1.5, max_velocity_difference=2.5, window=1.6)
    assert edm.group_motion(history, ids, config).tolist() == [0, 0, 1]
    instant = edm.GroupingConfig(max_distance=1.5, max_velocity_difference=2.5, window=0.0)
    assert edm.group_motion(history, ids, instant).tolist() == [0, 0, 0]


def test_the_window_keeps_a_group_through_a_brief_gap():
    # Two walk together 0.8 m apart; in the newest sample one steps 1.8 m away (a detour).
    frames = _walkers([[0.0, 0.0], [0.0, 0.8]], [[1.2, 0.0], [1.2, 0.0]], steps=6)
    ids, positions, velocities = frames[-1]
    frames[-1] = (ids, positions + np.array([[0.0, 0.0], [0.0, 1.0]]), velocities)
    history = _history(frames)
    config = edm.GroupingConfig(max_distance=1.5, window=2.0)
    assert edm.group_motion(history, ids, config).tolist() == [0, 0]
    instant = edm.GroupingConfig(max_distance=1.5, window=0.0)
    assert edm.group_motion(history, ids, instant).tolist() == [0, 1]


def test_one_frame_is_the_one_sample_window():
    positions, velocities = _scene()
    ids = np.arange(7) * 10
    history = edm.MotionHistory.empty().appended(3.0, ids, positions, velocities, keep=1.0)
    config = edm.GroupingConfig(
        max_distance=2.0, max_velocity_difference=0.5, min_speed=0.0, window=0.0
    )
    np.testing.assert_array_equal(
        edm.group_motion(history, ids, config), edm.group_pedestrians(positions, velocities)
    )


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_windowed_grouping_is_invariant_to_id_order_and_rigid_motion(seed):
    rng = np.random.default_rng(seed)
    count, steps = 6, 5
    starts = rng.uniform(-4.0, 4.0, size=(count, 2))
    speeds = rng.choice([[1.2, 0.0], [0.0, 1.1], [0.1, 0.0]], size=count)
    frames = _walkers(starts, speeds + 0.1 * rng.standard_normal((count, 2)), steps)
    angle = rng.uniform(-np.pi, np.pi)
    rotation = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    order = rng.permutation(count)
    moved = [
        (ids[order] + 100, positions[order] @ rotation.T + 7.0, velocities[order] @ rotation.T)
        for ids, positions, velocities in frames
    ]
    config = edm.GroupingConfig(max_distance=3.0, max_velocity_difference=0.6, window=1.2)
    reference = edm.group_motion(_history(frames), np.arange(count), config)
    result = edm.group_motion(_history(moved), order + 100, config)  # row j: pedestrian order[j]
    same = reference[:, None] == reference[None, :]
    moved_same = np.empty_like(same)
    moved_same[np.ix_(order, order)] = result[:, None] == result[None, :]
    np.testing.assert_array_equal(moved_same, same)


def test_grouping_config_is_validated():
    with pytest.raises(edm.EdmError, match="GroupingConfig.window must be a finite number >= 0"):
        edm.GroupingConfig(window=float("nan"))
    with pytest.raises(TypeError):
        edm.GroupingConfig(1.0)  # type: ignore[misc]


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(0, 25))
def test_groups_are_the_connected_components_of_the_links(seed, count):
    from scipy.sparse.csgraph import connected_components

    rng = np.random.default_rng(seed)
    positions = rng.uniform(0.0, 6.0, size=(count, 2))
    velocities = rng.choice([[1.2, 0.0], [0.0, 1.2], [1.0, 0.2]], size=count).reshape(count, 2)
    labels = edm.group_pedestrians(positions, velocities, max_distance=1.5)
    links = np.linalg.norm(positions[:, None] - positions[None], axis=2) <= 1.5
    links &= np.linalg.norm(velocities[:, None] - velocities[None], axis=2) <= 0.5
    _, reference = connected_components(links, directed=False)
    np.testing.assert_array_equal(labels[:, None] == labels, reference[:, None] == reference)
    first = [int(np.flatnonzero(labels == label)[0]) for label in range(labels.max(initial=-1) + 1)]
    assert first == sorted(first)  # numbered in order of each group's first member


def test_pruned_pair_means_equal_the_dense_ones_where_a_threshold_can_pass():
    """``within`` computes only pairs that come that close; the rest cannot pass a test."""
    from sinav.edm.grouping import _window_means

    rng = np.random.default_rng(21)
    samples, count = 12, 60
    positions = np.cumsum(rng.normal(0.0, 0.3, (samples, count, 2)), axis=0)
    positions += rng.uniform(-6.0, 6.0, (1, count, 2))
    velocities = rng.normal(0.0, 1.0, (samples, count, 2))
    present = rng.random((samples, count)) > 0.15
    dense = _window_means(positions, velocities, present)
    pruned = _window_means(positions, velocities, present, within=2.0)
    np.testing.assert_array_equal(dense[0], pruned[0])
    close = dense[1] <= 2.0
    assert close.sum() > count  # the test has pairs to compare
    for full, fast in zip(dense[1:], pruned[1:], strict=True):
        np.testing.assert_allclose(fast[close], full[close], rtol=1e-12, atol=1e-12)
    assert np.all(pruned[1][~close] > 2.0)  # and no other pair looks close
    history = edm.MotionHistory.empty()
    for k in range(samples):
        rows = np.flatnonzero(present[k] | (k == samples - 1))
        history = history.appended(0.4 * k, rows, positions[k, rows], velocities[k, rows], keep=6.0)
    ids = np.arange(count)
    config = edm.GroupingConfig(window=6.0)
    expected = edm.pair_motion(history, ids, window=6.0).groups(config)
    np.testing.assert_array_equal(edm.group_motion(history, ids, config), expected)
