"""The scene of one planning cycle: what the terms turn into numbers.

The crowd resampled on the planner's grid, the robots' references, obstacle edges, the caps'
box, and the pedestrians each robot plans around.

Everything here is a pure function of the cycle's inputs (and, for the pedestrian selection,
of the linearisation trajectory); the terms (:mod:`sinav.mpc.terms`) turn it into numbers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from sinav.mpc.geometry import (
    obstacle_edges,
    path_reference,
    point_references,
)
from sinav.mpc.types import MpcConfig, RobotModel, RobotStates
from sinav.prediction import PredictedCrowd

if TYPE_CHECKING:
    from sinav.mpc.tactics import ProximitySpeedCaps

__all__ = [
    "CrowdSamples",
    "CycleScene",
    "crowd_at",
    "initial_state",
    "held_uncertainty",
    "make_scene",
    "select_pedestrians",
    "tracking_controls",
    "unit_vectors",
]


@dataclass(frozen=True, slots=True)
class CrowdSamples:
    """The predicted crowd at the planner's times ``robots.stamp + k dt``, k = 0..N.

    Attributes
    ----------
    ids : ndarray, shape (P,)
    now : ndarray, shape (P, 2)
        Positions at the robots' stamp [m].
    means : ndarray, shape (P, N, 2)
        Means at steps 1..N [m].
    covariances : ndarray, shape (P, N, 2, 2)
        [m^2].
    """

    ids: np.ndarray
    now: np.ndarray
    means: np.ndarray
    covariances: np.ndarray

    @property
    def count(self) -> int:
        """Number of pedestrians P."""
        return int(self.ids.shape[0])


def crowd_within(crowd: CrowdSamples, origin: np.ndarray, radius: float) -> CrowdSamples:
    """The pedestrians whose predicted track comes within ``radius`` [m] of ``origin`` (2,).

    Now or at some step 1..N; every other one stays farther than that the whole time. Exact
    pruning for geometric checks over paths that stay within ``radius - d`` of
    ``origin``: a pedestrian left out is farther than ``d`` from every point of them.
    """
    if crowd.count == 0:
        return crowd
    gaps = np.minimum(
        np.linalg.norm(crowd.now - origin, axis=-1),
        np.linalg.norm(crowd.means - origin, axis=-1).min(axis=1),
    )
    keep = gaps <= radius
    if keep.all():
        return crowd
    means, covariances = crowd.means[keep], crowd.covariances[keep]
    return CrowdSamples(crowd.ids[keep], crowd.now[keep], means, covariances)


def crowd_at(crowd: PredictedCrowd, *, stamp: float, dt: float, steps: int) -> CrowdSamples:
    """Resample a prediction at ``stamp + k dt`` (linear interpolation, linear extrapolation).

    The fast path (same stamp and step, long enough horizon) only slices.
    """
    count = crowd.count
    if count == 0:
        return CrowdSamples(
            crowd.ids, np.zeros((0, 2)), np.zeros((0, steps, 2)), np.zeros((0, steps, 2, 2))
        )
    if abs(crowd.stamp - stamp) < 1e-9 and abs(crowd.dt - dt) < 1e-12 and crowd.horizon >= steps:
        return CrowdSamples(
            crowd.ids, crowd.positions, crowd.means[:, :steps], crowd.covariances[:, :steps]
        )
    times = np.concatenate([[0.0], crowd.dt * np.arange(1, crowd.horizon + 1)])
    track = np.concatenate([crowd.positions[:, None], crowd.means], axis=1)  # (P, Nc+1, 2)
    cov0 = crowd.covariances[:, :1] * 0.0 if crowd.horizon else np.zeros((count, 1, 2, 2))
    covs = np.concatenate([cov0, crowd.covariances], axis=1)
    wanted = stamp - crowd.stamp + dt * np.arange(steps + 1)
    last = times.size - 1
    if last == 0:
        velocity = crowd.velocities
    else:
        velocity = (track[:, last] - track[:, last - 1]) / (times[last] - times[last - 1])
    index = np.clip(np.searchsorted(times, wanted, side="right") - 1, 0, max(last - 1, 0))
    if last == 0:
        positions = track[:, :1] + (wanted[None, :, None]) * velocity[:, None]
        covariances = np.repeat(covs[:, :1], steps + 1, axis=1)
    else:
        frac = (wanted - times[index]) / (times[index + 1] - times[index])
        positions = track[:, index] + frac[None, :, None] * (track[:, index + 1] - track[:, index])
        beyond = wanted > times[last]
        if np.any(beyond):
            positions[:, beyond] = (
                track[:, last, None]
                + (wanted[beyond] - times[last])[None, :, None] * velocity[:, None]
            )
        before = wanted < 0.0
        if np.any(before):
            positions[:, before] = (
                track[:, :1] + wanted[before][None, :, None] * crowd.velocities[:, None]
            )
        fc = np.clip(frac, 0.0, 1.0)
        covariances = covs[:, index] + fc[None, :, None, None] * (
            covs[:, index + 1] - covs[:, index]
        )
    return CrowdSamples(crowd.ids, positions[:, 0], positions[:, 1:], covariances[:, 1:])


def held_uncertainty(samples: CrowdSamples, config: MpcConfig) -> CrowdSamples:
    """The samples with their covariances held from ``config.uncertainty_horizon_s`` on.

    The plan is made again every cycle from fresh measurements, and a robot that must stop
    does so on the fallback's own fresh prediction: what a plan needs of the open-loop
    uncertainty is the part it may execute before it is replaced or braked, not its far
    steps. Growing the chance margins over the whole horizon (a standing person's 4 s
    prediction spreads about 0.9 m) asked every plan to *end* at rest metres away from
    people, and robots froze next to anyone standing near their goal.
    """
    horizon = config.uncertainty_horizon_s
    if horizon is None or samples.count == 0:
        return samples
    held = max(int(math.ceil(horizon / config.dt - 1e-9)), 1)  # steps 1..held grow
    if held >= samples.covariances.shape[1]:
        return samples
    covariances = samples.covariances.copy()
    covariances[:, held:] = covariances[:, held - 1 : held]
    return CrowdSamples(samples.ids, samples.now, samples.means, covariances)


def initial_state(robots: RobotStates, model: RobotModel) -> np.ndarray:
    """Model state (M, 4) of the robots: DI (p, v); unicycle (p, heading, forward speed)."""
    if model is RobotModel.DOUBLE_INTEGRATOR:
        return np.concatenate([robots.positions, robots.velocities], axis=1)
    assert robots.headings is not None  # RobotStates.__post_init__ fills it
    return np.concatenate(
        [robots.positions, robots.headings[:, None], robots.forward_speeds[:, None]], axis=1
    )


@dataclass(frozen=True, slots=True, kw_only=True)
class CycleScene:
    """Scene-level quantities of one cycle that do not depend on the linearisation point."""

    x0: np.ndarray  # (M, 4)
    crowd: CrowdSamples
    references: np.ndarray  # (M, N, 2)
    reference_velocities: np.ndarray  # (M, N, 2)
    edges: np.ndarray  # (E, 2, 2)
    edge_polygon: np.ndarray  # (E,) polygon index (-1 for open segments)
    polygons: tuple[np.ndarray, ...]  # closed obstacle polygons
    s_bound: float
    caps: np.ndarray  # (4,) the cycle's caps g = (ND, R, PS, GC), s(caps) >= s_bound
    applied: np.ndarray  # (M, 2) previous applied control
    candidates: np.ndarray  # (M, P) bool: pedestrian within the selection radius now
    robot_radius: float  # [m] body radius of every robot
    speed_caps: ProximitySpeedCaps | None = None  # per-step speed caps near people

    @property
    def selection_radius(self) -> float:
        """The reaction radius: pedestrians beyond the cap ``neighbor_dist`` get no rows [m]."""
        return float(self.caps[0])

    @property
    def personal_space(self) -> float:
        """What the pedestrian rows keep beyond body contact and the safety margin [m].

        The cap ``radius`` R is the seed's RVO agent radius (Eq. 3): the disc the robot's
        avoidance gives it, body included. The rows keep ``R - robot_radius`` beyond the body
        (0 at the study's smallest R, 0.3 m, for a 0.3 m robot).
        """
        return max(float(self.caps[1]) - self.robot_radius, 0.0)

    @property
    def speed_cap(self) -> float:
        """The cap ``pref_speed`` [m/s]."""
        return float(self.caps[2])

    @property
    def cohesion(self) -> float:
        """The cap ``cohesion`` [-]: robot spacing grows as it falls."""
        return float(self.caps[3])


def make_scene(
    config: MpcConfig,
    *,
    robots: RobotStates,
    samples: CrowdSamples,
    paths: tuple[np.ndarray, ...],
    obstacles: tuple[np.ndarray, ...],
    s_bound: float,
    caps: np.ndarray,
    applied: np.ndarray,
    reference_speed: float,
    speed_caps: ProximitySpeedCaps | None = None,
) -> CycleScene:
    """Scene quantities of a cycle: state, resampled crowd, references, obstacle edges, caps.

    ``caps`` (4,) are the cycle's caps (:mod:`sinav.mpc.caps`), ``s(caps) >= s_bound``.

    ``speed_caps`` caps the speed near predicted pedestrians (:mod:`sinav.mpc.tactics`; None:
    not used).
    """
    steps, dt = config.horizon, config.dt
    x0 = initial_state(robots, config.model)
    refs = np.empty((robots.count, steps, 2))
    ref_vel = np.empty((robots.count, steps, 2))
    decel = config.braking_accel
    if all(path.shape[0] == 1 for path in paths):
        refs, ref_vel = point_references(
            robots.positions,
            np.concatenate(paths, axis=0),
            steps=steps,
            dt=dt,
            speed=reference_speed,
            decel=decel,
        )
    else:
        for i, path in enumerate(paths):
            refs[i], ref_vel[i] = path_reference(
                robots.positions[i], path, steps=steps, dt=dt, speed=reference_speed, decel=decel
            )
    edges = obstacle_edges(obstacles)
    owners = []
    polygons: list[np.ndarray] = []
    for item in obstacles:
        count = item.shape[0] if item.shape[0] >= 3 else 1
        owners.append(np.full(count, len(polygons) if item.shape[0] >= 3 else -1))
        if item.shape[0] >= 3:
            polygons.append(item)
    edge_polygon = np.concatenate(owners) if owners else np.zeros(0, dtype=np.int64)
    caps = np.array(caps, dtype=np.float64)
    caps.setflags(write=False)
    radius = float(caps[0])
    if samples.count:
        offsets = robots.positions[:, None, :] - samples.now[None, :, :]
        candidates = np.einsum("mpi,mpi->mp", offsets, offsets) <= radius**2
    else:
        candidates = np.zeros((robots.count, 0), dtype=bool)
    return CycleScene(
        x0=x0,
        crowd=held_uncertainty(samples, config),
        references=refs,
        reference_velocities=ref_vel,
        edges=edges,
        edge_polygon=edge_polygon,
        polygons=tuple(polygons),
        s_bound=s_bound,
        caps=caps,
        applied=applied,
        candidates=candidates,
        robot_radius=config.robot_radius,
        speed_caps=speed_caps,
    )


def unit_vectors(vectors: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    """Normalise (..., 2) vectors; where the norm is tiny use ``fallback`` (already unit)."""
    length = np.linalg.norm(vectors, axis=-1, keepdims=True)
    ok = length > 1e-6
    return np.where(ok, vectors / np.where(ok, length, 1.0), fallback)


def select_pedestrians(scene: CycleScene, lin_positions: np.ndarray, slots: int) -> np.ndarray:
    """K pedestrians per robot: within the selection radius now, closest predicted approach.

    Returns (M, K) crowd indices sorted by track id, -1 for empty slots.
    """
    robots = lin_positions.shape[0]
    crowd = scene.crowd
    if crowd.count == 0:
        return np.full((robots, slots), -1, dtype=np.int64)
    offsets = lin_positions[:, None, 1:, :] - crowd.means[None]  # (M, P, N, 2)
    approach = np.sqrt(np.min(np.einsum("mpki,mpki->mpk", offsets, offsets), axis=2))
    score = np.where(scene.candidates, approach, np.inf)
    if crowd.count > slots:
        chosen = np.argpartition(score, slots - 1, axis=1)[:, :slots]
    else:
        chosen = np.broadcast_to(np.arange(crowd.count), (robots, crowd.count))
    valid = np.isfinite(np.take_along_axis(score, chosen, axis=1))
    ids = np.where(valid, crowd.ids[chosen], np.iinfo(np.int64).max)
    order = np.argsort(ids, axis=1, kind="stable")
    chosen = np.take_along_axis(chosen, order, axis=1)
    valid = np.take_along_axis(valid, order, axis=1)
    out = np.full((robots, slots), -1, dtype=np.int64)
    out[:, : chosen.shape[1]] = np.where(valid, chosen, -1)
    return out


def tracking_controls(config: MpcConfig, scene: CycleScene) -> np.ndarray:
    """Controls (M, N, 2) of a double integrator that follows the reference velocities.

    Each step accelerates toward the reference velocity of the next step, within the braking
    acceleration (inside the acceleration polygon). Used as the linearisation point of a cold
    start: linearised about the robots standing still, the half-planes of pedestrians that
    walk past face every way over the horizon and push a robot at rest backwards or round in a
    loop; about the motion the robot wants, they describe the encounters it will really have
    (and :func:`_pass_by` can tilt them to pass).
    """
    dt = config.dt
    count, steps = scene.references.shape[:2]
    controls = np.zeros((count, steps, 2))
    velocity = scene.x0[:, 2:].copy()
    limit = config.braking_accel
    for k in range(steps):
        change = (scene.reference_velocities[:, k] - velocity) / dt
        norm = np.linalg.norm(change, axis=-1, keepdims=True)
        change *= np.minimum(1.0, limit / np.maximum(norm, 1e-12))
        controls[:, k] = change
        velocity = velocity + dt * change
    return controls
