"""Episode metrics on recorded trajectories (pure numpy, no I/O).

Conventions
-----------
* Samples ``k = 0..T`` are ``dt`` apart. Between two samples every agent moves on a straight
  line at constant velocity, and distances are minimised over that motion in closed form, so a
  fast pass between samples is not missed.
* **Distance** is centre to centre [m]; **clearance** is distance minus both body radii.
* A **collision** is an *event*: a robot-pedestrian pair's distance falls below
  ``robot_radius + pedestrian_radius`` after having been above it (or the pair first appears in
  contact). It is **robot-caused** when, over the step in which contact began, the robot's own
  velocity had a component of more than ``rest_speed`` toward the pedestrian (the robot moved
  and its motion closed the gap) and the pedestrian was already in the scene at the previous
  sample; otherwise (robot at rest, moving away or tangentially, or a pedestrian that just
  entered the scene and could not have been perceived) it is **pedestrian-caused**.
  Robot-robot collisions are events of distance below ``2 robot_radius``.
* **Personal-space intrusions** are events of clearance falling below each of Hall's bands:
  intimate 0.45 m, personal 1.2 m, social 3.6 m.
* A **zone intrusion** is a pedestrian stepping from outside a restricted-zone polygon to
  inside it between two samples; one already inside when it first appears does not count.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "PROXEMIC_BANDS",
    "CollisionCounts",
    "arrival_times",
    "collision_counts",
    "count_onsets",
    "interval_min_distances",
    "jerk_rms",
    "path_lengths",
    "percentiles",
    "points_in_polygon",
    "proxemic_intrusions",
    "robot_robot_collisions",
    "segment_min_distance",
    "target_coverage",
    "zone_intrusions",
]

PROXEMIC_BANDS: dict[str, float] = {"intimate": 0.45, "personal": 1.2, "social": 3.6}
"""Hall's proxemic distances [m], applied to clearance (surface to surface)."""


def segment_min_distance(
    a0: np.ndarray, a1: np.ndarray, b0: np.ndarray, b1: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Smallest distance between two points moving linearly from ``a0->a1`` and ``b0->b1``.

    Parameters
    ----------
    a0, a1, b0, b1 : ndarray, shape (..., 2)
        Start and end positions [m] (broadcast together).

    Returns
    -------
    distance : ndarray, shape (...)
        ``min over tau in [0, 1] of |(a0 - b0) + tau ((a1 - a0) - (b1 - b0))|`` [m].
    tau : ndarray, shape (...)
        The minimising fraction of the step.
    """
    d0 = np.asarray(a0) - np.asarray(b0)
    dd = (np.asarray(a1) - np.asarray(a0)) - (np.asarray(b1) - np.asarray(b0))
    denominator = np.einsum("...i,...i->...", dd, dd)
    numerator = -np.einsum("...i,...i->...", d0, dd)
    with np.errstate(divide="ignore", invalid="ignore"):
        safe = np.where(denominator > 0, denominator, 1.0)
        tau = np.where(denominator > 1e-15, numerator / safe, 0.0)
    tau = np.clip(tau, 0.0, 1.0)
    closest = d0 + tau[..., None] * dd
    return np.linalg.norm(closest, axis=-1), tau


def interval_min_distances(
    robots: np.ndarray, pedestrians: np.ndarray, present: np.ndarray
) -> np.ndarray:
    """Per step, robot and pedestrian: the smallest distance during the step [m].

    Parameters
    ----------
    robots : ndarray, shape (T + 1, M, 2)
        Robot positions [m].
    pedestrians : ndarray, shape (T + 1, P, 2)
        Pedestrian positions [m] (any value where absent).
    present : ndarray of bool, shape (T + 1, P)
        Whether each pedestrian is in the scene at each sample.

    Returns
    -------
    ndarray, shape (T + 1, M, P)
        Entry ``k < T`` covers the motion from sample ``k`` to ``k + 1`` (when the pedestrian
        is present at both; the distance at ``k`` alone when it leaves after ``k``); entry
        ``T`` is the distance at the last sample. ``inf`` where the pedestrian is absent.
    """
    robots = np.asarray(robots, dtype=np.float64)
    pedestrians = np.asarray(pedestrians, dtype=np.float64)
    present = np.asarray(present, dtype=bool)
    point = np.linalg.norm(robots[:, :, None, :] - pedestrians[:, None, :, :], axis=-1)
    result = np.where(present[:, None, :], point, np.inf)
    if robots.shape[0] >= 2:
        moving, _ = segment_min_distance(
            robots[:-1, :, None, :],
            robots[1:, :, None, :],
            pedestrians[:-1, None, :, :],
            pedestrians[1:, None, :, :],
        )
        both = (present[:-1] & present[1:])[:, None, :]
        result[:-1] = np.where(both, np.minimum(moving, result[:-1]), result[:-1])
    return result


def count_onsets(inside: np.ndarray, present: np.ndarray | None = None) -> np.ndarray:
    """Onsets of a condition along axis 0: true now and not true at the previous sample.

    ``inside`` (T, ...) bool. With ``present`` (same shape), a sample where the subject was
    absent resets the condition (the next true sample is a new onset). Returns the bool mask of
    onsets (T, ...); the first sample counts when true.
    """
    inside = np.asarray(inside, dtype=bool)
    previous = np.zeros_like(inside)
    previous[1:] = inside[:-1]
    if present is not None:
        present = np.asarray(present, dtype=bool)
        was_present = np.zeros_like(present)
        was_present[1:] = present[:-1]
        previous &= was_present
    return inside & ~previous


@dataclass(frozen=True, slots=True, kw_only=True)
class CollisionCounts:
    """Robot-pedestrian collision events of one episode.

    Attributes
    ----------
    robot_caused, pedestrian_caused : int
        Events by cause (see the module docstring).
    steps : ndarray, shape (E, 3), int64
        ``(step, robot, pedestrian column)`` of every event.
    robot_caused_mask : ndarray of bool, shape (E,)
        Cause of each event.
    """

    robot_caused: int
    pedestrian_caused: int
    steps: np.ndarray
    robot_caused_mask: np.ndarray

    @property
    def total(self) -> int:
        """All events."""
        return self.robot_caused + self.pedestrian_caused


def collision_counts(
    robots: np.ndarray,
    pedestrians: np.ndarray,
    present: np.ndarray,
    *,
    dt: float,
    collision_distance: float,
    rest_speed: float = 0.05,
    distances: np.ndarray | None = None,
) -> CollisionCounts:
    """Count robot-pedestrian collision events and attribute each one.

    Parameters
    ----------
    robots : ndarray, shape (T + 1, M, 2)
    pedestrians : ndarray, shape (T + 1, P, 2)
    present : ndarray of bool, shape (T + 1, P)
    dt : float
        Sample step [s].
    collision_distance : float
        ``robot_radius + pedestrian_radius`` [m].
    rest_speed : float
        Closing speeds of the robot up to this are "at rest" [m/s].
    distances : ndarray, shape (T + 1, M, P), optional
        Precomputed :func:`interval_min_distances`.
    """
    robots = np.asarray(robots, dtype=np.float64)
    pedestrians = np.asarray(pedestrians, dtype=np.float64)
    present = np.asarray(present, dtype=bool)
    if distances is None:
        distances = interval_min_distances(robots, pedestrians, present)
    contact = distances < collision_distance
    onsets = count_onsets(contact, np.broadcast_to(present[:, None, :], contact.shape))
    events = np.argwhere(onsets)
    if events.shape[0] == 0:
        empty = np.zeros((0, 3), dtype=np.int64)
        return CollisionCounts(
            robot_caused=0, pedestrian_caused=0, steps=empty, robot_caused_mask=np.zeros(0, bool)
        )
    k, i, j = events[:, 0], events[:, 1], events[:, 2]
    last = robots.shape[0] - 1
    nxt = np.minimum(k + 1, last)
    prv = np.maximum(k - 1, 0)
    # the robot's own motion over the step that brought contact (the step before, at the end)
    velocity = (
        np.where((k < last)[:, None], robots[nxt, i] - robots[k, i], robots[k, i] - robots[prv, i])
        / dt
    )
    toward = pedestrians[k, j] - robots[k, i]
    norm = np.linalg.norm(toward, axis=1)
    unit = toward / np.maximum(norm, 1e-12)[:, None]
    closing = np.einsum("ij,ij->i", velocity, unit)
    # a pedestrian that entered the scene at this very sample could not be perceived before
    appeared = (k > 0) & ~present[prv, j]
    robot_caused = (closing > rest_speed) & ~appeared
    return CollisionCounts(
        robot_caused=int(robot_caused.sum()),
        pedestrian_caused=int((~robot_caused).sum()),
        steps=events.astype(np.int64),
        robot_caused_mask=robot_caused,
    )


def robot_robot_collisions(robots: np.ndarray, *, robot_radius: float) -> int:
    """Events of two robots closer than ``2 robot_radius`` (interval minimum)."""
    robots = np.asarray(robots, dtype=np.float64)
    count = robots.shape[1]
    if count < 2:
        return 0
    rows, cols = np.triu_indices(count, k=1)
    a, b = robots[:, rows], robots[:, cols]
    point = np.linalg.norm(a - b, axis=-1)
    if robots.shape[0] >= 2:
        moving, _ = segment_min_distance(a[:-1], a[1:], b[:-1], b[1:])
        point[:-1] = np.minimum(point[:-1], moving)
    return int(count_onsets(point < 2.0 * robot_radius).sum())


def proxemic_intrusions(
    distances: np.ndarray,
    present: np.ndarray,
    *,
    body_radii: float,
    bands: dict[str, float] = PROXEMIC_BANDS,
) -> dict[str, int]:
    """Events of clearance (``distances - body_radii``) falling below each band [m]."""
    clearance = np.asarray(distances) - body_radii
    mask = np.broadcast_to(np.asarray(present)[:, None, :], clearance.shape)
    return {name: int(count_onsets(clearance < limit, mask).sum()) for name, limit in bands.items()}


def points_in_polygon(points: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """Even-odd test of points (..., 2) in a polygon (K, 2); boundary points may go either way."""
    points = np.asarray(points, dtype=np.float64)
    polygon = np.asarray(polygon, dtype=np.float64)
    x, y = points[..., 0][..., None], points[..., 1][..., None]
    x0, y0 = polygon[:, 0], polygon[:, 1]
    x1, y1 = np.roll(x0, -1), np.roll(y0, -1)
    crosses = (y0 > y) != (y1 > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_cross = x0 + (y - y0) * (x1 - x0) / np.where(y1 != y0, y1 - y0, 1.0)
    return (np.count_nonzero(crosses & (x < x_cross), axis=-1) % 2) == 1


def zone_intrusions(
    pedestrians: np.ndarray, present: np.ndarray, zones: tuple[np.ndarray, ...]
) -> tuple[int, int]:
    """Zone entry events and the number of distinct pedestrians that entered.

    Parameters
    ----------
    pedestrians : ndarray, shape (T + 1, P, 2)
    present : ndarray of bool, shape (T + 1, P)
    zones : tuple of ndarray (K, 2)

    Returns
    -------
    (events, intruders) : tuple of int
    """
    present = np.asarray(present, dtype=bool)
    if not zones or present.size == 0:
        return 0, 0
    inside = np.zeros(present.shape, dtype=bool)
    for zone in zones:
        inside |= points_in_polygon(pedestrians, zone)
    inside &= present
    entered = inside[1:] & ~inside[:-1] & present[:-1]
    return int(entered.sum()), int(entered.any(axis=0).sum())


def path_lengths(robots: np.ndarray) -> np.ndarray:
    """Travelled distance of each robot [m], shape (M,)."""
    robots = np.asarray(robots, dtype=np.float64)
    return np.linalg.norm(np.diff(robots, axis=0), axis=-1).sum(axis=0)


def jerk_rms(velocities: np.ndarray, dt: float) -> float:
    """Root mean square of the jerk norm over robots and steps [m/s^3] (0 with < 3 samples)."""
    velocities = np.asarray(velocities, dtype=np.float64)
    if velocities.shape[0] < 3:
        return 0.0
    jerk = np.diff(velocities, n=2, axis=0) / dt**2
    return float(np.sqrt(np.mean(np.sum(jerk**2, axis=-1))))


def arrival_times(
    robots: np.ndarray, goals: np.ndarray, *, dt: float, tolerance: float
) -> np.ndarray:
    """Time [s] each robot first comes within ``tolerance`` of its goal; inf if never, (M,)."""
    robots = np.asarray(robots, dtype=np.float64)
    near = np.linalg.norm(robots - np.asarray(goals)[None], axis=-1) <= tolerance
    first = np.argmax(near, axis=0).astype(np.float64)
    return np.where(near.any(axis=0), first * dt, np.inf)


def target_coverage(
    robots: np.ndarray,
    pedestrians: np.ndarray,
    present: np.ndarray,
    target_columns: np.ndarray,
    *,
    observe_range: float,
) -> float | None:
    """Share of samples with a robot within ``observe_range`` of the target group's centroid.

    Only samples with a target member present count; None when no member is ever present.
    """
    target_columns = np.asarray(target_columns, dtype=np.int64)
    if target_columns.shape[0] == 0:
        return None
    mask = np.asarray(present)[:, target_columns]
    visible = mask.any(axis=1)
    if not visible.any():
        return None
    points = np.asarray(pedestrians)[:, target_columns]
    counts = np.maximum(mask.sum(axis=1), 1)
    centroid = (points * mask[..., None]).sum(axis=1) / counts[:, None]
    distance = np.linalg.norm(np.asarray(robots) - centroid[:, None], axis=-1).min(axis=1)
    return float(np.mean(distance[visible] <= observe_range))


def percentiles(values: np.ndarray) -> dict[str, float | None]:
    """``{"p50", "p95", "p99", "max"}`` of ``values`` (None when empty)."""
    values = np.asarray(values, dtype=np.float64)
    if values.size == 0:
        return {"p50": None, "p95": None, "p99": None, "max": None}
    p50, p95, p99 = np.percentile(values, [50, 95, 99])
    return {"p50": float(p50), "p95": float(p95), "p99": float(p99), "max": float(values.max())}
