"""Motion grouping of a crowd: who walks with whom, from one frame or a short window of motion.

Two pedestrians are *linked* when, averaged over the samples of a short window in which both
are seen, they stay close (mean centre distance), move alike (mean norm of the velocity
difference) and both actually walk (mean of the smaller of their two speeds): people who stand
still all have the same (zero) velocity, so velocity similarity says nothing about them. Groups
are the connected components of the link graph. A window average is the temporal smoothing of
the grouping: strangers who pass close for an instant are not linked, and a group that
separates for an instant is not split.

Every test uses norms only, so the grouping does not depend on the order of pedestrians or on a
rigid motion of the scene. Positions are in one world frame [m], velocities [m/s], stamps [s].
The window of recent samples is a value (:class:`MotionHistory`) that the caller keeps and
extends, as a warm start is passed explicitly to the planner: nothing here holds state.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from sinav import validation
from sinav.edm.errors import EdmError

__all__ = [
    "GroupingConfig",
    "MotionHistory",
    "PairMotion",
    "group_motion",
    "group_pedestrians",
    "pair_motion",
]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]

_STAMP_TOLERANCE = 1e-6  # [s] samples this close to the window's edge still count


@dataclass(frozen=True, slots=True, kw_only=True)
class GroupingConfig:
    """Link thresholds of the motion grouping (see the module docstring).

    The defaults were tuned on ETH ``seq_eth`` and validated on ``seq_hotel`` and ``zara01``
    (``sinav groups-eval``; the README's "Pedestrian groups" section has the scores).

    Attributes
    ----------
    max_distance : float
        Largest mean centre distance of a linked pair [m], >= 0.
    max_velocity_difference : float
        Largest mean ``|v_i - v_j|`` of a linked pair [m/s], >= 0.
    min_speed : float
        Smallest mean of ``min(|v_i|, |v_j|)`` of a linked pair [m/s], >= 0 (0: no test).
    window : float
        Length of the window [s], >= 0: the newest sample and those at most this much older
        are averaged (0: the newest sample alone).
    """

    max_distance: float = 1.5
    max_velocity_difference: float = 0.5
    min_speed: float = 0.6
    window: float = 6.0

    def __post_init__(self) -> None:
        for name in ("max_distance", "max_velocity_difference", "min_speed", "window"):
            value = validation.number(
                f"GroupingConfig.{name}", getattr(self, name), low=0.0, error=EdmError
            )
            object.__setattr__(self, name, value)


@dataclass(frozen=True, slots=True, kw_only=True)
class MotionHistory:
    """Recent samples of a crowd's motion, by pedestrian id (an immutable value).

    Build it with :meth:`empty` and :meth:`appended`; each call returns a new history.
    Entries of absent pedestrians hold 0 and are masked by ``present``.

    Attributes
    ----------
    stamps : ndarray, shape (T,)
        Sample times [s], strictly increasing.
    ids : ndarray of int64, shape (P,)
        Every pedestrian seen in at least one sample, unique.
    positions : ndarray, shape (T, P, 2)
        Positions [m] (0 where absent).
    velocities : ndarray, shape (T, P, 2)
        Velocities [m/s] (0 where absent).
    present : ndarray of bool, shape (T, P)
        Whether pedestrian ``p`` was seen in sample ``t``.
    """

    stamps: FloatArray
    ids: IntArray
    positions: FloatArray
    velocities: FloatArray
    present: BoolArray

    def __post_init__(self) -> None:
        stamps = validation.array("MotionHistory.stamps", self.stamps, (None,), error=EdmError)
        count = stamps.shape[0]
        if np.any(np.diff(stamps) <= 0.0):
            raise EdmError("MotionHistory.stamps must be strictly increasing")
        ids = integer_ids("MotionHistory.ids", self.ids)
        shape = (count, ids.shape[0])
        positions = validation.array(
            "MotionHistory.positions", self.positions, (*shape, 2), error=EdmError
        )
        velocities = validation.array(
            "MotionHistory.velocities", self.velocities, (*shape, 2), error=EdmError
        )
        present = np.asarray(self.present)
        if present.dtype != np.bool_ or present.shape != shape:
            raise EdmError(f"MotionHistory.present must be a bool array of shape {shape}")
        object.__setattr__(self, "stamps", stamps)
        object.__setattr__(self, "ids", validation.frozen(ids))
        object.__setattr__(self, "positions", positions)
        object.__setattr__(self, "velocities", velocities)
        object.__setattr__(self, "present", validation.frozen(present.copy()))

    @classmethod
    def empty(cls) -> MotionHistory:
        """A history without samples."""
        return cls(
            stamps=np.zeros(0),
            ids=np.zeros(0, dtype=np.int64),
            positions=np.zeros((0, 0, 2)),
            velocities=np.zeros((0, 0, 2)),
            present=np.zeros((0, 0), dtype=bool),
        )

    @property
    def samples(self) -> int:
        """Number of samples T."""
        return int(self.stamps.shape[0])

    def appended(
        self,
        stamp: float,
        ids: object,
        positions: object,
        velocities: object,
        *,
        keep: float,
    ) -> MotionHistory:
        """A copy of the history with one more sample, keeping only the last ``keep`` seconds.

        Parameters
        ----------
        stamp : float
            Time of the new sample [s], later than :attr:`stamps`.
        ids : array_like of int, shape (K,)
            Pedestrians seen in it, unique.
        positions, velocities : array_like, shape (K, 2)
            Their positions [m] and velocities [m/s].
        keep : float
            Samples older than ``stamp - keep`` are dropped [s], >= 0, and so are pedestrians
            seen in none of the remaining samples.
        """
        stamp = validation.number("stamp", stamp, error=EdmError)
        keep = validation.number("keep", keep, low=0.0, error=EdmError)
        if self.samples and stamp <= self.stamps[-1]:
            raise EdmError(f"stamp must be later than the newest sample {self.stamps[-1]}")
        new_ids = integer_ids("ids", ids)
        count = new_ids.shape[0]
        new_positions = validation.array("positions", positions, (count, 2), error=EdmError)
        new_velocities = validation.array("velocities", velocities, (count, 2), error=EdmError)
        kept = self.stamps >= stamp - keep - _STAMP_TOLERANCE
        union = np.union1d(self.ids[self.present[kept].any(axis=0)], new_ids)
        old_columns = np.searchsorted(union, self.ids)
        old_in = np.isin(self.ids, union)
        new_columns = np.searchsorted(union, new_ids)
        shape = (int(np.count_nonzero(kept)) + 1, union.shape[0])
        arrays = [np.zeros((*shape, 2)), np.zeros((*shape, 2)), np.zeros(shape, dtype=bool)]
        for old, merged in zip(
            (self.positions, self.velocities, self.present), arrays, strict=True
        ):
            merged[:-1, old_columns[old_in]] = old[kept][:, old_in]
        arrays[0][-1, new_columns] = new_positions
        arrays[1][-1, new_columns] = new_velocities
        arrays[2][-1, new_columns] = True
        return MotionHistory(
            stamps=np.append(self.stamps[kept], stamp),
            ids=union,
            positions=arrays[0],
            velocities=arrays[1],
            present=arrays[2],
        )


def integer_ids(where: str, value: object, *, unique: bool = True) -> IntArray:
    """``value`` as a new 1-D int64 array (ids or group labels), or :class:`EdmError`."""
    ids = np.asarray(value)
    if ids.ndim != 1 or not (ids.size == 0 or np.issubdtype(ids.dtype, np.integer)):
        raise EdmError(f"{where} must be a 1-D integer array; got {value!r}")
    if unique and np.unique(ids).shape[0] != ids.shape[0]:
        raise EdmError(f"{where} must be unique; got {ids.tolist()}")
    return np.array(ids, dtype=np.int64)


@dataclass(frozen=True, slots=True, kw_only=True)
class PairMotion:
    """Pairwise motion features of a set of pedestrians, averaged over a window.

    Entry ``[i, j]`` describes pedestrians ``ids[i]`` and ``ids[j]`` over the samples of the
    window in which both are seen (the diagonal describes each pedestrian with itself).

    Attributes
    ----------
    ids : ndarray of int64, shape (P,)
    samples : ndarray of int64, shape (P, P)
        Samples in which both are seen, >= 1.
    distance : ndarray, shape (P, P)
        Mean centre distance [m].
    velocity_difference : ndarray, shape (P, P)
        Mean norm of the velocity difference [m/s].
    speed : ndarray, shape (P, P)
        Mean of the smaller of the two speeds [m/s].
    """

    ids: IntArray
    samples: IntArray
    distance: FloatArray
    velocity_difference: FloatArray
    speed: FloatArray

    def linked(self, config: GroupingConfig) -> BoolArray:
        """Which pairs pass every threshold of ``config``, shape (P, P), diagonal False."""
        links = (
            (self.distance <= config.max_distance)
            & (self.velocity_difference <= config.max_velocity_difference)
            & (self.speed >= config.min_speed)
        )
        np.fill_diagonal(links, False)
        return links

    def groups(self, config: GroupingConfig) -> IntArray:
        """Group label of each pedestrian: connected components of :meth:`linked`.

        Labels are numbered 0, 1, ... in order of each group's first member.
        """
        return _components(self.linked(config))


def _components(links: BoolArray) -> IntArray:
    """Connected components of a symmetric link matrix, numbered by their first member.

    Min-label propagation with pointer jumping: each pedestrian repeatedly takes the smallest
    index among itself and its neighbours, until every label is its component's first member.
    """
    count = links.shape[0]
    labels = np.arange(count, dtype=np.int64)
    while True:
        neighbours = np.where(links, labels[None, :], count).min(axis=1, initial=count)
        updated = np.minimum(labels, neighbours)
        updated = updated[updated]
        if np.array_equal(updated, labels):
            break
        labels = updated
    _, numbered = np.unique(labels, return_inverse=True)
    result: IntArray = numbered.astype(np.int64)
    return result


def _window_means(
    positions: FloatArray,
    velocities: FloatArray,
    present: BoolArray,
    *,
    within: float | None = None,
) -> tuple[IntArray, FloatArray, FloatArray, FloatArray]:
    """Co-present sample counts and mean pair features over the leading (sample) axis.

    With ``within`` [m], only pairs closer than it in at least one sample get their means (a
    pair whose mean distance is at most ``within`` must be); the others get distance and
    velocity difference ``inf`` and slower speed 0. Exact for every threshold test up to
    ``within``, and O(S P log P) instead of O(S P^2) in time and memory.
    """
    weights = present.astype(np.float64)
    samples = np.rint(weights.T @ weights).astype(np.int64)
    if within is None:
        return (samples, *_dense_means(positions, velocities, present, samples))
    first, second = _close_pairs(positions, present, within)
    both = present[:, first] & present[:, second]  # (S, K)
    scale = 1.0 / np.maximum(samples[first, second], 1)
    speeds = np.linalg.norm(velocities, axis=2)  # (S, P)

    def mean(values: FloatArray) -> FloatArray:
        result: FloatArray = np.where(both, values, 0.0).sum(axis=0) * scale
        return result

    count = present.shape[1]
    distance = np.full((count, count), np.inf)
    difference = np.full((count, count), np.inf)
    slower = np.zeros((count, count))
    np.fill_diagonal(distance, 0.0)
    np.fill_diagonal(difference, 0.0)
    np.fill_diagonal(
        slower, np.where(present, speeds, 0.0).sum(axis=0) / np.maximum(present.sum(axis=0), 1)
    )
    pair_distance = mean(np.linalg.norm(positions[:, first] - positions[:, second], axis=2))
    pair_difference = mean(np.linalg.norm(velocities[:, first] - velocities[:, second], axis=2))
    pair_slower = mean(np.minimum(speeds[:, first], speeds[:, second]))
    for rows, cols in ((first, second), (second, first)):
        distance[rows, cols] = pair_distance
        difference[rows, cols] = pair_difference
        slower[rows, cols] = pair_slower
    return samples, distance, difference, slower


def _dense_means(
    positions: FloatArray, velocities: FloatArray, present: BoolArray, samples: IntArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    both = present[:, :, None] & present[:, None, :]
    distance = np.linalg.norm(positions[:, :, None] - positions[:, None], axis=3)
    difference = np.linalg.norm(velocities[:, :, None] - velocities[:, None], axis=3)
    speeds = np.linalg.norm(velocities, axis=2)
    slower = np.minimum(speeds[:, :, None], speeds[:, None])
    scale = 1.0 / np.maximum(samples, 1)

    def mean(values: FloatArray) -> FloatArray:
        result: FloatArray = np.where(both, values, 0.0).sum(axis=0) * scale
        return result

    return mean(distance), mean(difference), mean(slower)


def _close_pairs(
    positions: FloatArray, present: BoolArray, within: float
) -> tuple[IntArray, IntArray]:
    """Column pairs ``i < j`` both present and closer than ``within`` in some sample."""
    from scipy.spatial import cKDTree

    found = [np.zeros((0, 2), dtype=np.int64)]
    for sample in range(present.shape[0]):
        columns = np.flatnonzero(present[sample])
        if columns.size < 2:
            continue
        pairs = cKDTree(positions[sample, columns]).query_pairs(within, output_type="ndarray")
        found.append(columns[pairs])
    pairs = np.unique(np.sort(np.concatenate(found), axis=1), axis=0)
    return pairs[:, 0].astype(np.int64), pairs[:, 1].astype(np.int64)


def pair_motion(
    history: MotionHistory, ids: object, *, window: float, within: float | None = None
) -> PairMotion:
    """Pairwise features of ``ids`` over the last ``window`` seconds of ``history``.

    Parameters
    ----------
    history : MotionHistory
        Recent samples; every pedestrian of ``ids`` must be seen in the newest one.
    ids : array_like of int, shape (P,)
        The pedestrians to describe, in the order of the result's rows.
    window : float
        The newest sample and those at most this much older are averaged [s], >= 0.
    within : float, optional
        Only pairs closer than this [m] in some sample of the window get their means; the
        others read distance and velocity difference ``inf`` (exact for thresholds up to it,
        and fast in large crowds). Default: every pair.
    """
    wanted = integer_ids("ids", ids)
    window = validation.number("window", window, low=0.0, error=EdmError)
    columns = np.searchsorted(history.ids, wanted)
    seen = columns < history.ids.shape[0]
    seen[seen] = history.ids[columns[seen]] == wanted[seen]
    if history.samples:
        seen[seen] = history.present[-1, columns[seen]]
    if not seen.all():
        raise EdmError(
            f"ids {wanted[~seen].tolist()} are not in the newest sample of the history; "
            "append the current frame first"
        )
    newest = history.stamps[-1] if history.samples else 0.0
    rows = history.stamps >= newest - window - _STAMP_TOLERANCE
    samples, distance, difference, speed = _window_means(
        history.positions[rows][:, columns],
        history.velocities[rows][:, columns],
        history.present[rows][:, columns],
        within=within,
    )
    return PairMotion(
        ids=validation.frozen(wanted),
        samples=validation.frozen(samples),
        distance=validation.frozen(distance),
        velocity_difference=validation.frozen(difference),
        speed=validation.frozen(speed),
    )


def group_motion(
    history: MotionHistory, ids: object, config: GroupingConfig | None = None
) -> IntArray:
    """Group the pedestrians ``ids`` by their motion over ``config.window``.

    Parameters
    ----------
    history : MotionHistory
        Recent samples; the newest is the current frame and holds every pedestrian of ``ids``.
    ids : array_like of int, shape (P,)
        The pedestrians to group.
    config : GroupingConfig, optional
        Thresholds and window (defaults: :class:`GroupingConfig`).

    Returns
    -------
    ndarray of int64, shape (P,)
        Group label of each pedestrian, numbered 0, 1, ... in order of each group's first
        member.
    """
    config = GroupingConfig() if config is None else config
    return pair_motion(history, ids, window=config.window, within=config.max_distance).groups(
        config
    )


def group_pedestrians(
    positions: object,
    velocities: object,
    *,
    max_distance: float = 2.0,
    max_velocity_difference: float = 0.5,
    min_speed: float = 0.0,
) -> IntArray:
    """Cluster one crowd frame into motion groups (the one-sample case of :func:`group_motion`).

    Two pedestrians are linked when they are within ``max_distance`` [m] of each other, their
    velocities differ by at most ``max_velocity_difference`` [m/s] (vector norm) and both move
    at least ``min_speed`` [m/s]; groups are the connected components of that graph.

    Parameters
    ----------
    positions : array_like, shape (P, 2)
    velocities : array_like, shape (P, 2)

    Returns
    -------
    ndarray of int64, shape (P,)
        Group label of each pedestrian; labels are numbered 0, 1, ... in order of each group's
        first member.
    """
    config = GroupingConfig(
        max_distance=max_distance,
        max_velocity_difference=max_velocity_difference,
        min_speed=min_speed,
        window=0.0,
    )
    where = validation.array("positions", positions, (None, 2), error=EdmError)
    count = where.shape[0]
    motion = validation.array("velocities", velocities, (count, 2), error=EdmError)
    present = np.ones((1, count), dtype=bool)
    samples, distance, difference, speed = _window_means(where[None], motion[None], present)
    features = PairMotion(
        ids=np.arange(count, dtype=np.int64),
        samples=samples,
        distance=distance,
        velocity_difference=difference,
        speed=speed,
    )
    return features.groups(config)
