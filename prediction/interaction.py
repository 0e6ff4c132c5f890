"""Interaction-aware prediction: per-person intent learned online, the crowd simulated jointly.

Model (per pedestrian, world frame): state ``s = (x, y, vx, vy, ux, uy)`` with position
``p`` [m], velocity ``v`` [m/s] and *preferred velocity* (intent) ``u`` [m/s], the motion-model
parameter each person carries (as in BRVO, Kim et al. 2015). One step of ``h`` seconds
(semi-implicit Euler)::

    v+ = v + h ((u - v) / tau + a_social(p, v) + a_robots + a_obstacles) + w_v
    p+ = p + h v+
    u+ = u + w_u,           w_v ~ N(0, q_v h I),  w_u ~ N(0, q_u h I)

``a_social`` is an anisotropic exponential social force (Helbing & Molnar 1995; Helbing,
Farkas & Vicsek 2000) from the ``K`` nearest neighbours, the robots (discs moving along given
trajectories) and static segments; see :func:`social_acceleration`. Without any neighbour the
model is linear and a person walks towards its intent with relaxation time ``tau``.

Inference is Bayesian and online: each track keeps a Gaussian posterior over ``s`` that a
cubature Kalman filter (Arasaratnam & Haykin 2009: a deterministic ensemble of ``2 n = 12``
points ``mean +- sqrt(n) L e_i``) propagates through the nonlinear crowd step, every point of
every person simulated together with the same point of its neighbours; positions are measured
with noise ``r``. The social force is evaluated at each person's ensemble mean (mean field), so
it shifts all of a person's points alike, and the step is linear in the points except where a
point reaches the speed cap: the cubature transform is then computed in closed form (mean
``A m + h push``, covariance ``A P A'``), and the points are simulated only for the tracks
whose points could reach the cap (:func:`propagate`, :func:`forecast`). The measurement noise
``r`` and the velocity noise ``q_v`` of the sensor are learned online as well, from the pooled
second differences of all tracks (:class:`NoiseMoments`), shrunk towards the priors. The
forecast solves everyone's mean trajectory over the whole horizon at once (waveform
relaxation, :func:`forecast`); the position covariances are the ensemble's plus the process
noise accumulated under the linear part of the model (:func:`linear_noise`), times a
calibration per horizon time fitted on training data (:attr:`InteractionParams.variance_knots`).

Everything here is pure and batched: ``n`` agents (any number of independent scenes, linked
only through the neighbour table) in float64 arrays.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, fields

import numpy as np
from scipy.spatial import cKDTree

from sinav.prediction.errors import PredictionError
from sinav.prediction.types import BoolArray, ComplexArray, FloatArray, IntArray
from sinav.validation import number

__all__ = [
    "ANTICIPATION",
    "NEGLIGIBLE_PUSH",
    "POINTS",
    "RELAXATION_TOLERANCE",
    "STATE_SIZE",
    "InteractionParams",
    "NoiseMoments",
    "birth",
    "crowd_step",
    "cubature_moments",
    "cubature_points",
    "filter_update",
    "forecast",
    "forecast_points",
    "linear_noise",
    "nearest_neighbours",
    "propagate",
    "segments_from_polygons",
    "social_acceleration",
]

STATE_SIZE = 6
"""Length of the state ``(x, y, vx, vy, ux, uy)``."""
POINTS = 2 * STATE_SIZE
"""Number of cubature points per person."""

_SPEED_LIMIT = 3.0  # [m/s] no annotated pedestrian walks faster; keeps far-off points sane
_FAR = 1.0e6  # [m] where absent neighbours are parked (no force reaches them)
_MIN_STD = 1.0e-3  # [m] floor of the measurement std (keeps covariances positive definite)
ANTICIPATION = 3.0
"""Look-ahead of the anticipatory force [s]."""


@dataclass(frozen=True, slots=True, kw_only=True)
class InteractionParams:
    """Priors and physical constants of the interaction model.

    The defaults of ``relaxation_time``, ``intent_psd``, ``noise_prior_weight`` and
    ``variance_profile`` were fitted with :func:`prediction.evaluation.fit_interaction` on
    every second scene of all three bundled sequences pooled, repeated from its own result
    until it no longer changed (20 s, 0.1 m^2/s^3, 20 and the profile below, with
    ``covariance_scale`` 1). That fit chose ``social_strength`` 0 by a hair (ADE/FDE
    objective 0.72562 m against 0.72601 m at 0.05 m/s^2); the default keeps 0.05 so that
    pedestrians still give way to robots and walls, which the data (without robots) cannot
    fit. ``sinav predict-eval --model interaction`` re-fits all of them on the sequences it
    does not score. ``neighbours`` is 3: with 3 instead of 6 neighbours the ADE was equal
    or lower on each bundled sequence (social strength 0.05 and 0.2), and the forecast of a
    dense crowd costs about half. The others are physical constants (body radius) or priors
    that the online noise learning outweighs.

    Attributes
    ----------
    relaxation_time : float
        ``tau`` [s], > 0: how fast the velocity returns to the intent.
    velocity_psd : float
        Prior ``q_v`` [m^2/s^3], > 0: intensity of the random velocity changes.
    intent_psd : float
        ``q_u`` [m^2/s^3], >= 0: intensity of the intent's random walk.
    measurement_std : float
        Prior position measurement std ``r`` [m], > 0.
    initial_velocity_std : float
        Std of each velocity component of a newborn track [m/s], > 0 (its velocity starts 0).
    initial_intent_std : float
        Std of each component of ``u - v`` at birth [m/s], > 0.
    noise_prior_weight : float
        Pseudo-count of the noise priors against the moments observed online (number of
        second-difference products), >= 0; 0 trusts the data alone.
    noise_memory : float
        Forgetting of the online noise moments: their weight halves every this many seconds,
        > 0.
    social_strength : float
        ``A`` [m/s^2], >= 0: magnitude of the social force at contact (0 = no interaction).
    social_range : float
        ``B`` [m], > 0: decay length of the social force.
    anisotropy : float
        ``lambda`` in [0, 1]: weight of a neighbour straight behind (1 = isotropic).
    body_radius : float
        Radius of a pedestrian [m], > 0.
    neighbours : int
        ``K``, >= 1: nearest neighbours that act on each person.
    neighbour_radius : float
        Neighbours farther than this at the start of a step are ignored [m], > 0.
    covariance_scale : float
        Factor on every predicted covariance, > 0 (1 = the model's own).
    variance_profile : tuple of float
        Calibration of the predicted covariance per horizon time, each > 0: the factor at
        ``profile_step, 2 profile_step, ...`` seconds ahead, linear in between and held beyond
        the last (:meth:`variance_factors`); empty = ``covariance_scale`` at every step.
        :func:`prediction.evaluation.fit_interaction` fits it so that 95 % of the training
        positions fall inside the 95 % ellipse at each step.
    profile_step : float
        Spacing of ``variance_profile`` [s], > 0.
    """

    relaxation_time: float = 20.0
    velocity_psd: float = 0.03
    intent_psd: float = 0.1
    measurement_std: float = 0.03
    initial_velocity_std: float = 1.0
    initial_intent_std: float = 0.3
    noise_prior_weight: float = 20.0
    noise_memory: float = 40.0
    social_strength: float = 0.05
    social_range: float = 0.3
    anisotropy: float = 0.3
    body_radius: float = 0.3
    neighbours: int = 3
    neighbour_radius: float = 6.0
    covariance_scale: float = 1.0
    variance_profile: tuple[float, ...] = (
        1.137,
        1.207,
        1.060,
        1.109,
        1.070,
        1.006,
        1.010,
        1.024,
        0.972,
        0.971,
        0.959,
        0.982,
    )
    profile_step: float = 0.4

    def __post_init__(self) -> None:
        positive = (
            "relaxation_time",
            "velocity_psd",
            "measurement_std",
            "initial_velocity_std",
            "initial_intent_std",
            "noise_memory",
            "social_range",
            "body_radius",
            "neighbour_radius",
            "covariance_scale",
            "profile_step",
        )
        for name in positive:
            value = number(
                f"InteractionParams.{name}",
                getattr(self, name),
                low=0.0,
                strict=True,
                error=PredictionError,
            )
            object.__setattr__(self, name, value)
        for name in ("intent_psd", "noise_prior_weight", "social_strength"):
            value = number(
                f"InteractionParams.{name}", getattr(self, name), low=0.0, error=PredictionError
            )
            object.__setattr__(self, name, value)
        anisotropy = number(
            "InteractionParams.anisotropy",
            self.anisotropy,
            low=0.0,
            high=1.0,
            error=PredictionError,
        )
        object.__setattr__(self, "anisotropy", anisotropy)
        count = self.neighbours
        if isinstance(count, bool) or not isinstance(count, (int, np.integer)) or count < 1:
            raise PredictionError(
                f"InteractionParams.neighbours must be an integer >= 1; got {count!r}"
            )
        object.__setattr__(self, "neighbours", int(count))
        try:
            profile = tuple(self.variance_profile)
        except TypeError as error:
            raise PredictionError(
                "InteractionParams.variance_profile must be a sequence of numbers > 0; "
                f"got {self.variance_profile!r}"
            ) from error
        checked = tuple(
            number(
                f"InteractionParams.variance_profile[{index}]",
                value,
                low=0.0,
                strict=True,
                error=PredictionError,
            )
            for index, value in enumerate(profile)
        )
        object.__setattr__(self, "variance_profile", checked)

    def as_dict(self) -> dict[str, float | int | list[float]]:
        """Plain-JSON form."""
        result: dict[str, float | int | list[float]] = {}
        for field in fields(self):
            value = getattr(self, field.name)
            result[field.name] = list(value) if isinstance(value, tuple) else value
        return result

    def variance_factors(self, dt: float, steps: int) -> FloatArray:
        """Factor on the predicted covariance at ``dt, 2 dt, ..., steps dt``, shape (steps,).

        ``covariance_scale`` times :attr:`variance_profile` interpolated in horizon time.
        """
        if not self.variance_profile:
            return np.full(steps, self.covariance_scale)
        knots = self.profile_step * np.arange(1, len(self.variance_profile) + 1)
        times = dt * np.arange(1, steps + 1)
        profile = np.interp(times, knots, np.asarray(self.variance_profile))
        factors: FloatArray = self.covariance_scale * profile
        return factors


# ---------------------------------------------------------------------- noise learned online
@dataclass(frozen=True, slots=True, kw_only=True)
class NoiseMoments:
    """Sufficient statistics of the sensor noise, pooled over tracks (per scene).

    For measured positions ``z`` of one track at gaps ``h1, h2, h3``, the velocity differences
    ``e1 = d2 / h2 - d1 / h1`` and ``e2 = d3 / h3 - d2 / h2`` (``d`` the displacements) satisfy,
    per axis, with white measurement noise ``r`` and a velocity random walk ``q``::

        E[e1 . e2] / 2 = -r^2 (1/h2) (1/h1 + 2/h2 + 1/h3)           (noise shared by e1, e2)
        E[e1 . e1] / 2 = q (h1 + h2) / 2 + r^2 (1/h1^2 + (1/h1 + 1/h2)^2 + 1/h2^2)

    so ``r^2`` and ``q`` follow from sums of products and their coefficients (the method of
    moments), shrunk towards the priors with ``noise_prior_weight`` pseudo-products.

    Attributes
    ----------
    cross, cross_weight : ndarray, shape (S,)
        Sum of ``e1 . e2 / 2`` and of its ``r^2`` coefficients, per scene.
    square, square_q, square_r : ndarray, shape (S,)
        Sum of ``e . e / 2``, of its ``q`` coefficients and of its ``r^2`` coefficients.
    """

    cross: np.ndarray
    cross_weight: np.ndarray
    square: np.ndarray
    square_q: np.ndarray
    square_r: np.ndarray

    @classmethod
    def empty(cls, scenes: int) -> NoiseMoments:
        """No observation yet in ``scenes`` scenes."""
        zero = np.zeros(scenes)
        return cls(
            cross=zero,
            cross_weight=zero.copy(),
            square=zero.copy(),
            square_q=zero.copy(),
            square_r=zero.copy(),
        )

    def decayed(self, factor: float) -> NoiseMoments:
        """Every sum multiplied by ``factor`` (forgetting)."""
        return NoiseMoments(
            cross=self.cross * factor,
            cross_weight=self.cross_weight * factor,
            square=self.square * factor,
            square_q=self.square_q * factor,
            square_r=self.square_r * factor,
        )

    def added(
        self,
        scene: np.ndarray,
        positions: np.ndarray,
        gaps: np.ndarray,
    ) -> NoiseMoments:
        """Add tracks whose last four measurements are known.

        Parameters
        ----------
        scene : ndarray, shape (m,), int
            Scene of each track.
        positions : ndarray, shape (m, 4, 2)
            The last four measured positions, oldest first [m].
        gaps : ndarray, shape (m, 3)
            Time between them [s], > 0.
        """
        d = np.diff(positions, axis=1)
        velocity = d / gaps[:, :, None]
        e = np.diff(velocity, axis=1)  # (m, 2, 2): e1, e2
        h1, h2, h3 = gaps[:, 0], gaps[:, 1], gaps[:, 2]
        count = self.cross.shape[0]

        def total(values: np.ndarray) -> np.ndarray:
            return np.bincount(scene, weights=values, minlength=count)

        cross = 0.5 * np.einsum("ij,ij->i", e[:, 0], e[:, 1])
        square = 0.5 * np.einsum("ij,ij->i", e[:, 1], e[:, 1])
        return NoiseMoments(
            cross=self.cross + total(cross),
            cross_weight=self.cross_weight + total((1 / h2) * (1 / h1 + 2 / h2 + 1 / h3)),
            square=self.square + total(square),
            square_q=self.square_q + total(0.5 * (h2 + h3)),
            square_r=self.square_r + total(1 / h2**2 + (1 / h2 + 1 / h3) ** 2 + 1 / h3**2),
        )

    def estimate(self, params: InteractionParams) -> tuple[np.ndarray, np.ndarray]:
        """Posterior measurement std ``r`` [m] and velocity noise ``q_v`` [m^2/s^3] per scene.

        The prior enters as ``noise_prior_weight`` products at the prior values, with the
        coefficients of a uniform 0.4 s step.
        """
        weight = params.noise_prior_weight
        h = 0.4
        prior_r2 = params.measurement_std**2
        cross_w = self.cross_weight + weight * 4.0 / h**2
        cross = self.cross - weight * prior_r2 * 4.0 / h**2
        r2 = np.maximum(-cross / cross_w, _MIN_STD**2)
        square_q = self.square_q + weight * h
        square = (
            self.square
            + weight * (params.velocity_psd * h + prior_r2 * 6.0 / h**2)
            - r2 * (self.square_r + weight * 6.0 / h**2)
        )
        q = np.maximum(square / square_q, 0.05 * params.velocity_psd)
        return np.sqrt(r2), q


# ---------------------------------------------------------------------- cubature points
def cubature_points(mean: FloatArray, covariance: FloatArray) -> FloatArray:
    """The ``2 n`` cubature points of each Gaussian: ``mean +- sqrt(n) L e_i``, ``L L' = P``.

    Parameters
    ----------
    mean : ndarray, shape (m, 6)
    covariance : ndarray, shape (m, 6, 6)
        Symmetric positive semi-definite (a tiny diagonal jitter is added for the factor).

    Returns
    -------
    ndarray, shape (12, m, 6)
    """
    jitter = 1e-12 * np.eye(STATE_SIZE)
    factor = np.linalg.cholesky(covariance + jitter) * math.sqrt(STATE_SIZE)
    spread = np.swapaxes(factor, 1, 2)  # rows are the columns of L
    offsets = np.concatenate([spread, -spread], axis=1)  # (m, 12, 6)
    points: FloatArray = mean[None, :, :] + np.swapaxes(offsets, 0, 1)
    return points


def cubature_moments(points: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Mean and covariance of equally weighted points.

    Parameters
    ----------
    points : ndarray, shape (E, m, d)

    Returns
    -------
    mean : ndarray, shape (m, d)
    covariance : ndarray, shape (m, d, d)
        Symmetric (the population covariance, weights ``1 / E``).
    """
    mean: FloatArray = points.mean(axis=0)
    anomalies = points - mean[None]
    covariance: FloatArray = np.einsum("emi,emj->mij", anomalies, anomalies) / points.shape[0]
    return mean, covariance


# ---------------------------------------------------------------------- interaction
def nearest_neighbours(
    positions: FloatArray, scene: IntArray, *, count: int, radius: float
) -> IntArray:
    """The ``count`` nearest other agents of the same scene within ``radius``.

    Parameters
    ----------
    positions : ndarray, shape (m, 2)
        Agent positions [m].
    scene : ndarray, shape (m,), int
        Scene of each agent; agents of different scenes never interact.
    count : int
        ``K``.
    radius : float
        [m].

    Returns
    -------
    ndarray, shape (m, K), int64
        Indices into the agents, nearest first; ``m`` (one past the last agent, a parked
        dummy) where fewer than ``K`` neighbours are within the radius.
    """
    m = positions.shape[0]
    if m < 2:
        return np.full((m, count), m, dtype=np.int64)
    shifted = positions
    if scene[0] != scene[-1] or np.any(scene != scene[0]):
        # one k-d tree for every scene: scenes are set apart along x by far more than the radius
        spread = float(np.ptp(positions[:, 0])) + 4.0 * radius + 1.0
        shifted = positions.copy()
        shifted[:, 0] += scene * spread
    take = min(count + 1, m)
    _, found = cKDTree(shifted).query(shifted, k=take, distance_upper_bound=radius)
    nearest = np.asarray(found, dtype=np.int64).reshape(m, take)
    if take == count + 1 and np.array_equal(nearest[:, 0], np.arange(m)):
        return nearest[:, 1:]  # each agent itself first, as usual: the rest is the table
    # drop each agent itself (usually the first column; not always with coincident agents)
    others = np.where(nearest == np.arange(m)[:, None], m, nearest)
    order = np.argsort(others == m, axis=1, kind="stable")
    others = np.take_along_axis(others, order, axis=1)[:, :count]
    if others.shape[1] == count:
        return others
    table = np.full((m, count), m, dtype=np.int64)
    table[:, : others.shape[1]] = others
    return table


def segments_from_polygons(polygons: tuple[FloatArray, ...]) -> FloatArray:
    """Edges of closed polygons as segments, shape (M, 2, 2) [m]."""
    edges = [np.stack([polygon, np.roll(polygon, -1, axis=0)], axis=1) for polygon in polygons]
    return np.concatenate(edges) if edges else np.zeros((0, 2, 2))


@dataclass(frozen=True, slots=True)
class _Sources:
    """Who pushes whom: (receiving agent, source) pairs.

    Moving sources: ``agent`` (P,) is pushed by ``source`` (P,), an index into the agents
    followed by the robots (``m + r`` = robot ``r``), at contact distance ``reach`` (P,) [m];
    in any order across agents (each agent's forces are summed in pair order).
    Static sources: ``wall_agent`` (Q,) is pushed by ``segments[wall]`` ((M, 2, 2) [m]);
    ``wall_starts`` are the first pair of each receiving agent (for ``np.add.reduceat``).
    """

    agent: IntArray
    source: IntArray
    reach: FloatArray
    wall_agent: IntArray
    wall: IntArray
    wall_starts: IntArray
    segments: FloatArray

    @classmethod
    def of(
        cls,
        agent: IntArray,
        source: IntArray,
        reach: FloatArray,
        wall_agent: IntArray,
        wall: IntArray,
        segments: FloatArray,
    ) -> _Sources:
        """The pairs, the static ones sorted by receiving agent (stable) with their starts."""
        wall_order = np.argsort(wall_agent, kind="stable")
        wall_agent = wall_agent[wall_order]
        return cls(
            agent=agent,
            source=source,
            reach=reach,
            wall_agent=wall_agent,
            wall=wall[wall_order],
            wall_starts=_group_starts(wall_agent),
            segments=segments,
        )

    def subset(self, movers: BoolArray, walls: BoolArray) -> _Sources:
        """The pairs selected by the two masks."""
        agent, wall_agent = self.agent[movers], self.wall_agent[walls]
        return _Sources(
            agent=agent,
            source=self.source[movers],
            reach=self.reach[movers],
            wall_agent=wall_agent,
            wall=self.wall[walls],
            wall_starts=_group_starts(wall_agent),
            segments=self.segments,
        )

    def receiving(self, agents: BoolArray) -> _Sources:
        """The pairs whose receiving agent is marked in ``agents`` (m,)."""
        return self.subset(agents[self.agent], agents[self.wall_agent])


def _group_starts(sorted_agents: IntArray) -> IntArray:
    """Index of the first entry of each run of equal values."""
    if sorted_agents.shape[0] == 0:
        return np.zeros(0, dtype=np.int64)
    return np.flatnonzero(np.concatenate([[True], sorted_agents[1:] != sorted_agents[:-1]]))


def _sources(
    neighbours: IntArray | None,
    count: int,
    robots: int,
    robot_radius: float,
    segments: FloatArray | None,
    params: InteractionParams,
) -> _Sources:
    """Every pair: the neighbour table's (``m`` = nobody dropped), agents x robots, x segments."""
    if neighbours is None:
        agent = np.zeros(0, dtype=np.int64)
        source = np.zeros(0, dtype=np.int64)
    else:
        agent, column = np.nonzero(neighbours < count)  # row-major: sorted by agent
        source = neighbours[agent, column]
    if robots == 0 and segments is None:
        empty = np.zeros(0, dtype=np.int64)
        return _Sources(
            agent=agent,
            source=source,
            reach=np.full(agent.shape[0], 2.0 * params.body_radius),
            wall_agent=empty,
            wall=empty,
            wall_starts=empty,
            segments=np.zeros((0, 2, 2)),
        )
    walls = np.zeros((0, 2, 2)) if segments is None else segments
    everyone = np.arange(count, dtype=np.int64)
    robot_agent = np.repeat(everyone, robots)
    return _Sources.of(
        agent=np.concatenate([agent.astype(np.int64), robot_agent]),
        source=np.concatenate([source, count + np.tile(np.arange(robots), count)]),
        reach=np.concatenate(
            [
                np.full(agent.shape[0], 2.0 * params.body_radius),
                np.full(robot_agent.shape[0], params.body_radius + robot_radius),
            ]
        ),
        wall_agent=np.repeat(everyone, walls.shape[0]),
        wall=np.tile(np.arange(walls.shape[0], dtype=np.int64), count),
        segments=walls,
    )


def _weight(
    offset: ComplexArray, distance: FloatArray, heading: ComplexArray, lam: float
) -> FloatArray:
    """Anisotropy ``lambda + (1 - lambda) (1 + cos phi) / 2`` of sources at ``offset``.

    Complex plane, elementwise: ``offset = p_agent - p_source`` at ``distance = |offset|``,
    ``heading`` of unit modulus; ``phi`` is the angle between the heading and the direction
    towards the source.
    """
    cos = (offset * heading.conjugate()).real / (distance + 1e-9)
    weight: FloatArray = (lam + 0.5 * (1.0 - lam)) - (0.5 * (1.0 - lam)) * cos
    return weight


def _anticipation(
    offset: ComplexArray,
    relative: ComplexArray,
    heading: ComplexArray,
    reach: FloatArray | float,
    params: InteractionParams,
) -> ComplexArray:
    """Anticipatory force of each moving source on its agent (complex plane, elementwise).

    ``offset = p_agent - p_source`` and ``relative = v_agent - v_source``. The exponential
    force at the closest approach within :data:`ANTICIPATION` seconds (at constant relative
    velocity) minus the one at the current distance, directed along the separation at the
    closest approach: zero for a source that does not come closer (people walking side by
    side), growing with how much closer it will come.
    """
    closing = (offset * relative.conjugate()).real
    speed_sq = (relative * relative.conjugate()).real + 1e-9
    t = -closing / speed_sq
    np.maximum(t, 0.0, out=t)
    np.minimum(t, ANTICIPATION, out=t)
    future = offset + t * relative
    now = np.abs(offset)
    then = np.abs(future) + 1e-9
    decay = 1.0 / params.social_range
    gain = np.exp((reach - then) * decay) - np.exp((reach - now) * decay)
    np.maximum(gain, 0.0, out=gain)
    gain *= _weight(offset, now, heading, params.anisotropy) * (params.social_strength / then)
    force: ComplexArray = gain * future
    return force


def _segment_force(
    position: ComplexArray,
    heading: ComplexArray,
    segments: FloatArray,
    params: InteractionParams,
) -> ComplexArray:
    """Exponential force of the closest point of each segment on its agent.

    Complex plane, elementwise over the last axis: ``segments`` (P, 2, 2) [m] pair with the
    last axis of ``position``.
    """
    start = segments[:, 0, 0] + 1j * segments[:, 0, 1]
    along = (segments[:, 1, 0] - segments[:, 0, 0]) + 1j * (segments[:, 1, 1] - segments[:, 0, 1])
    length_sq = np.maximum((along * along.conjugate()).real, 1e-12)
    relative = position - start
    t = (relative * along.conjugate()).real / length_sq
    np.clip(t, 0.0, 1.0, out=t)
    offset = relative - t * along
    distance = np.abs(offset) + 1e-9
    magnitude = (
        params.social_strength
        * np.exp((params.body_radius - distance) / params.social_range)
        * _weight(offset, distance, heading, params.anisotropy)
        / distance
    )
    force: ComplexArray = magnitude * offset
    return force


def social_acceleration(
    positions: FloatArray,
    velocities: FloatArray,
    neighbours: IntArray,
    params: InteractionParams,
    *,
    robots: FloatArray | None = None,
    robot_radius: float = 0.3,
    segments: FloatArray | None = None,
) -> FloatArray:
    """Social acceleration on each agent [m/s^2], evaluated at the agents' mean states.

    Moving sources, the neighbours (``r_sum = 2 body_radius``) and the robots
    (``body_radius + robot_radius``), push with the anticipatory form: the exponential force
    ``A exp((r_sum - d) / B)`` at the closest approach within :data:`ANTICIPATION` seconds,
    minus the one at the current distance. Static sources (the closest point of each segment,
    ``r_sum = body_radius``) push with ``A exp((r_sum - d) / B)``. Each force is weighted by
    ``lambda + (1 - lambda) (1 + cos phi) / 2``, ``phi`` the angle between the agent's heading
    and the source, and points from the source to the agent.

    Parameters
    ----------
    positions, velocities : ndarray, shape (m, 2)
        Mean positions [m] and velocities [m/s] of the agents.
    neighbours : ndarray, shape (m, K), int
        From :func:`nearest_neighbours` (index ``m`` = nobody).
    params : InteractionParams
    robots : ndarray, shape (R, 2, 2), optional
        Robot positions ``robots[:, 0]`` [m] and velocities ``robots[:, 1]`` [m/s] now.
    robot_radius : float
        [m].
    segments : ndarray, shape (M, 2, 2), optional
        Static obstacle segments [m].

    Returns
    -------
    ndarray, shape (m, 2)
    """
    count = positions.shape[0]
    result = np.zeros((count, 2))
    if params.social_strength == 0.0 or count == 0:
        return result
    robot_count = 0 if robots is None else robots.shape[0]
    state = np.empty((2, 1, count + robot_count), dtype=np.complex128)
    state[0, 0, :count] = positions[:, 0] + 1j * positions[:, 1]
    state[1, 0, :count] = velocities[:, 0] + 1j * velocities[:, 1]
    if robots is not None:
        state[:, 0, count:] = robots[:, :, 0].T + 1j * robots[:, :, 1].T
    sources = _sources(neighbours, count, robot_count, robot_radius, segments, params)
    push = _push(state, count, sources, params)[0]
    result[:, 0] = push.real
    result[:, 1] = push.imag
    return result


def _accumulate(
    total: ComplexArray, force: ComplexArray, agent: IntArray, starts: IntArray
) -> None:
    """Add the pair forces (T, P) to their agents' columns of ``total`` (T, m)."""
    if agent.shape[0]:
        total[:, agent[starts]] += np.add.reduceat(force, starts, axis=1)


def _moving_push(
    state: ComplexArray, count: int, sources: _Sources, params: InteractionParams
) -> ComplexArray:
    """The moving sources' part of :func:`_push`, shape (T, m) complex [m/s^2].

    A source that does not approach its agent (``offset . relative >= 0``) has its closest
    approach now, so its anticipatory force is exactly 0 (:func:`_anticipation`); in a crowd
    most pairs at most instants are such, so the force is evaluated only at the (instant,
    pair) entries that approach and summed per (instant, agent) in pair order.
    """
    steps = state.shape[1]
    agent = sources.agent
    gap = state[:, :, agent] - state[:, :, sources.source]  # offsets and relative velocities
    closing = (gap[0] * gap[1].conjugate()).real
    approaching = np.flatnonzero(closing < 0.0)  # (instant, pair), row-major
    if approaching.shape[0] == 0:
        return np.zeros((steps, count), dtype=np.complex128)
    instant, pair = np.divmod(approaching, agent.shape[0])
    receiver = agent[pair]
    velocity = np.take(state[1], instant * state.shape[2] + receiver)
    force = _anticipation(
        np.take(gap[0], approaching),
        np.take(gap[1], approaching),
        _heading(velocity),
        sources.reach[pair],
        params,
    )
    cell = instant * count + receiver
    cells = steps * count
    total = np.empty((steps, count), dtype=np.complex128)
    total.real = np.bincount(cell, force.real, cells).reshape(steps, count)
    total.imag = np.bincount(cell, force.imag, cells).reshape(steps, count)
    return total


def _push(
    state: ComplexArray, count: int, sources: _Sources, params: InteractionParams
) -> ComplexArray:
    """:func:`social_acceleration` in the complex plane at ``T`` instants at once.

    Parameters
    ----------
    state : ndarray, shape (2, T, n), complex
        Positions ``state[0]`` [m] and velocities ``state[1]`` [m/s] at each instant: the
        ``count`` agents first, then the robots (``n - count`` columns).
    count : int
        Number of agents ``m``.
    sources : _Sources
        The pairs that interact.
    params : InteractionParams

    Returns
    -------
    ndarray, shape (T, m), complex [m/s^2]
    """
    if sources.agent.shape[0]:
        total = _moving_push(state, count, sources, params)
    else:
        total = np.zeros((state.shape[1], count), dtype=np.complex128)
    agent = sources.wall_agent
    if agent.shape[0]:
        receiving = state[:, :, agent]
        force = _segment_force(
            receiving[0], _heading(receiving[1]), sources.segments[sources.wall], params
        )
        _accumulate(total, force, agent, sources.wall_starts)
    return total


def _heading(velocity: ComplexArray) -> ComplexArray:
    """Unit vectors along the velocities (complex; 0 for agents at rest)."""
    heading: ComplexArray = velocity / np.maximum(np.abs(velocity), 1e-6)
    return heading


def _cap_speed(velocity: FloatArray) -> None:
    """Scale the velocities ``velocity[0:2]`` (component-major) down to :data:`_SPEED_LIMIT`."""
    speed_sq = velocity[0] * velocity[0] + velocity[1] * velocity[1]
    if speed_sq.max(initial=0.0) > _SPEED_LIMIT**2:
        velocity *= np.minimum(1.0, _SPEED_LIMIT / np.sqrt(speed_sq + 1e-18))[None]


def _points_step(points: FloatArray, h: float, push: FloatArray, tau: float) -> FloatArray:
    """One step of component-major points (6, E, m) under a given push (2, m) [m/s^2]."""
    result = np.empty_like(points)
    velocity = result[2:4]
    np.subtract(points[4:6], points[2:4], out=velocity)
    velocity *= h / tau
    velocity += points[2:4]
    velocity += h * push[:, None, :]
    _cap_speed(velocity)
    np.multiply(velocity, h, out=result[0:2])
    result[0:2] += points[0:2]
    result[4:6] = points[4:6]
    return result


def crowd_step(
    points: FloatArray,
    h: float,
    neighbours: IntArray,
    params: InteractionParams,
    *,
    robots: FloatArray | None = None,
    robot_radius: float = 0.3,
    segments: FloatArray | None = None,
) -> FloatArray:
    """One noise-free step of ``h`` seconds for every point of every agent (see module doc).

    The social acceleration is evaluated once per agent at the mean of its points (mean
    field) and moves all its points alike; relaxation and the speed cap act on each point.

    Parameters
    ----------
    points : ndarray, shape (6, E, m)
        Component-major points: ``points[c, e, i]`` is state component ``c`` of point ``e``
        of agent ``i`` (contiguous components keep the many small operations fast).
    h : float
        [s], > 0.
    neighbours, params, robots, robot_radius, segments
        As for :func:`social_acceleration`.

    Returns
    -------
    ndarray, shape (6, E, m)
        New array; speeds are capped at 3 m/s.
    """
    centre = points.mean(axis=1)
    push = social_acceleration(
        centre[0:2].T,
        centre[2:4].T,
        neighbours,
        params,
        robots=robots,
        robot_radius=robot_radius,
        segments=segments,
    )
    return _points_step(points, h, push.T, params.relaxation_time)


def _component_major(points: FloatArray) -> FloatArray:
    """(E, m, 6) -> contiguous (6, E, m)."""
    return np.ascontiguousarray(np.moveaxis(points, 2, 0))


_SINGLE_THREAD_PRODUCT = 200_000
"""OpenBLAS multithreads a product of more than ~262,144 multiply-adds; waking its threads
costs milliseconds on a loaded machine, far more than these small products themselves."""


def _rows_product(left: FloatArray, right: FloatArray) -> FloatArray:
    """``left @ right`` in row blocks small enough to stay on one thread."""
    inner, width = right.shape
    block = max(1, _SINGLE_THREAD_PRODUCT // max(inner * width, 1))
    if left.shape[0] <= block:
        product: FloatArray = left @ right
        return product
    return np.concatenate(
        [left[start : start + block] @ right for start in range(0, left.shape[0], block)]
    )


def _full_state(per_axis: FloatArray) -> FloatArray:
    """A (3, 3) block over (p, v, u) of one axis as the (6, 6) matrix of both axes."""
    full = np.zeros((STATE_SIZE, STATE_SIZE))
    full[0::2, 0::2] = per_axis
    full[1::2, 1::2] = per_axis
    return full


@functools.lru_cache(maxsize=32)
def _step_operators(h: float, tau: float, intent_psd: float) -> _StepOperators:
    """The linear part of one step of ``h`` seconds (cached: the forecast step is fixed)."""
    a = h / tau
    transition = np.array([[1.0, h * (1 - a), h * a], [0.0, 1 - a, a], [0.0, 0.0, 1.0]])
    loading = np.array([h, 1.0, 0.0])  # w_v enters v, then p through h v+
    full = _full_state(transition)
    unit_velocity = _full_state(h * np.outer(loading, loading))
    unit_intent = _full_state(np.diag([0.0, 0.0, h * intent_psd]))
    operators = _StepOperators(
        transition=full,
        sandwich=np.multiply.outer(full, full).transpose(0, 2, 1, 3).reshape(36, 36).T,
        unit_velocity_noise=unit_velocity,
        intent_noise=unit_intent,
    )
    for value in (operators.transition, operators.sandwich):
        value.flags.writeable = False
    return operators


@dataclass(frozen=True, slots=True)
class _StepOperators:
    """Matrices of one linear step over the state (x, y, vx, vy, ux, uy)."""

    transition: FloatArray  # (6, 6) A
    sandwich: FloatArray  # (36, 36): P.reshape(m, 36) @ sandwich = (A P A').reshape(m, 36)
    unit_velocity_noise: FloatArray  # (6, 6): Q per unit q_v
    intent_noise: FloatArray  # (6, 6): the intent's random walk, q_u h


def _process_noise(h: float, q_velocity: FloatArray, params: InteractionParams) -> FloatArray:
    """Full-state process noise of one step, shape (m, 6, 6)."""
    ops = _step_operators(h, params.relaxation_time, params.intent_psd)
    noise: FloatArray = q_velocity[:, None, None] * ops.unit_velocity_noise + ops.intent_noise
    return noise


@functools.lru_cache(maxsize=32)
def _noise_growth(
    h: float, steps: int, tau: float, intent_psd: float
) -> tuple[FloatArray, FloatArray]:
    """Position variance per unit ``q_v`` and from the intent walk, over ``1..steps`` steps."""
    ops = _step_operators(h, tau, intent_psd)
    transition = ops.transition[0::2, 0::2]
    unit_velocity = ops.unit_velocity_noise[0::2, 0::2]
    unit_intent = ops.intent_noise[0::2, 0::2]
    velocity_part = np.zeros((3, 3))
    intent_part = np.zeros((3, 3))
    growth_velocity = np.empty(steps)
    growth_intent = np.empty(steps)
    for k in range(steps):
        velocity_part = transition @ velocity_part @ transition.T + unit_velocity
        intent_part = transition @ intent_part @ transition.T + unit_intent
        growth_velocity[k] = velocity_part[0, 0]
        growth_intent[k] = intent_part[0, 0]
    growth_velocity.flags.writeable = False
    growth_intent.flags.writeable = False
    return growth_velocity, growth_intent


def linear_noise(
    h: float, steps: int, q_velocity: FloatArray, params: InteractionParams
) -> FloatArray:
    """Position covariance accumulated by the process noise alone over ``1..steps`` steps.

    ``Sigma_k = A Sigma_{k-1} A' + Q``, ``Sigma_0 = 0``, with the linear part ``A`` of
    :func:`crowd_step` (per axis, over (p, v, u)) and ``Q = q_v h g g' + q_u h e_u e_u'``.

    Parameters
    ----------
    h : float
        Step [s].
    steps : int
        Number of steps.
    q_velocity : ndarray, shape (m,)
        ``q_v`` of each agent [m^2/s^3].
    params : InteractionParams
        ``relaxation_time`` and ``intent_psd``.

    Returns
    -------
    ndarray, shape (m, steps)
        Variance of each position coordinate [m^2] (the noise is isotropic).
    """
    velocity, intent = _noise_growth(h, steps, params.relaxation_time, params.intent_psd)
    noise: FloatArray = q_velocity[:, None] * velocity[None, :] + intent[None, :]
    return noise


# ---------------------------------------------------------------------- filter
def birth(
    positions: FloatArray,
    velocities: FloatArray | None,
    *,
    measurement_std: FloatArray,
    velocity_std: float,
    params: InteractionParams,
) -> tuple[FloatArray, FloatArray]:
    """Posterior of newborn tracks.

    ``v ~ N(v0, velocity_std^2 I)`` (``v0`` = 0 when unknown), ``u = v + N(0,
    initial_intent_std^2 I)``, ``p ~ N(z, r^2 I)``.

    Returns
    -------
    mean : ndarray, shape (m, 6)
    covariance : ndarray, shape (m, 6, 6)
    """
    count = positions.shape[0]
    mean = np.zeros((count, STATE_SIZE))
    mean[:, 0:2] = positions
    if velocities is not None:
        mean[:, 2:4] = velocities
        mean[:, 4:6] = velocities
    covariance = np.zeros((count, STATE_SIZE, STATE_SIZE))
    v2 = velocity_std**2
    for axis in (0, 1):
        covariance[:, axis, axis] = measurement_std**2
        covariance[:, 2 + axis, 2 + axis] = v2
        covariance[:, 2 + axis, 4 + axis] = v2
        covariance[:, 4 + axis, 2 + axis] = v2
        covariance[:, 4 + axis, 4 + axis] = v2 + params.initial_intent_std**2
    return mean, covariance


def _sandwich(covariance: FloatArray, sandwich: FloatArray) -> FloatArray:
    """``A P A'`` for every ``P`` (m, 6, 6), with ``sandwich`` from :class:`_StepOperators`."""
    count = covariance.shape[0]
    return _rows_product(covariance.reshape(count, 36), sandwich).reshape(count, 6, 6)


def _may_reach_cap(velocity: ComplexArray, covariance: FloatArray) -> BoolArray:
    """Tracks one of whose cubature points might exceed the speed cap.

    A point's velocity is the mean plus ``sqrt(6)`` times a column of a square root of the
    velocity covariance, so its speed is at most ``|v| + sqrt(6 lambda_max)``.
    """
    a = covariance[:, 2, 2]
    b = covariance[:, 2, 3]
    c = covariance[:, 3, 3]
    largest = 0.5 * (a + c) + np.sqrt(0.25 * (a - c) ** 2 + b * b)
    bound = np.abs(velocity) + np.sqrt(STATE_SIZE * np.maximum(largest, 0.0))
    flagged: BoolArray = bound >= _SPEED_LIMIT * (1.0 - 1e-9)
    return flagged


def propagate(
    mean: FloatArray,
    covariance: FloatArray,
    h: float,
    scene: IntArray,
    q_velocity: FloatArray,
    params: InteractionParams,
    *,
    neighbours: IntArray | None = None,
) -> tuple[FloatArray, FloatArray]:
    """Predict every track ``h`` seconds ahead (cubature transform of :func:`crowd_step`).

    The social push is evaluated at the means (mean field), so it shifts each track's
    points alike and the step is linear in the points unless one of them reaches the speed
    cap: the cubature transform is then exactly ``A mean + h push`` and ``A P A'``. Those
    closed forms are used, and the points are simulated only for tracks whose points could
    reach the cap (:func:`_may_reach_cap`); the result is the cubature transform either way.

    Parameters
    ----------
    mean, covariance : ndarray, shapes (m, 6) and (m, 6, 6)
    h : float
        [s], > 0.
    scene : ndarray, shape (m,), int
        Scene of each track (tracks interact only within a scene).
    q_velocity : ndarray, shape (m,)
        Velocity noise of each track [m^2/s^3].
    params : InteractionParams
    neighbours : ndarray, shape (m, K), optional
        :func:`nearest_neighbours` of ``mean[:, 0:2]``, if already known.

    Returns
    -------
    mean, covariance : ndarray, shapes (m, 6) and (m, 6, 6)
    """
    ops = _step_operators(h, params.relaxation_time, params.intent_psd)
    velocity = mean[:, 2] + 1j * mean[:, 3]
    intent = mean[:, 4] + 1j * mean[:, 5]
    push = np.zeros(mean.shape[0], dtype=np.complex128)
    if params.social_strength > 0.0 and mean.shape[0] > 1:
        if neighbours is None:
            neighbours = nearest_neighbours(
                mean[:, 0:2], scene, count=params.neighbours, radius=params.neighbour_radius
            )
        position = mean[:, 0] + 1j * mean[:, 1]
        sources = _sources(neighbours, mean.shape[0], 0, 0.0, None, params)
        state = np.stack([position, velocity])[:, None, :]
        push = _push(state, mean.shape[0], sources, params)[0]
    velocity_next = velocity + (h / params.relaxation_time) * (intent - velocity) + h * push
    mean_next = np.empty_like(mean)
    mean_next[:, 0] = mean[:, 0] + h * velocity_next.real
    mean_next[:, 1] = mean[:, 1] + h * velocity_next.imag
    mean_next[:, 2] = velocity_next.real
    mean_next[:, 3] = velocity_next.imag
    mean_next[:, 4:6] = mean[:, 4:6]
    covariance_next = _sandwich(covariance, ops.sandwich)
    capped = np.flatnonzero(_may_reach_cap(velocity_next, covariance_next))
    if capped.shape[0]:
        points = _component_major(cubature_points(mean[capped], covariance[capped]))
        forces = np.stack([push[capped].real, push[capped].imag])
        stepped = _points_step(points, h, forces, params.relaxation_time)
        mean_next[capped], covariance_next[capped] = cubature_moments(np.moveaxis(stepped, 0, 2))
    return mean_next, covariance_next + _process_noise(h, q_velocity, params)


def filter_update(
    mean: FloatArray,
    covariance: FloatArray,
    measured: FloatArray,
    measurement_std: FloatArray,
) -> tuple[FloatArray, FloatArray]:
    """Correct priors with position measurements (the measurement is linear).

    Parameters
    ----------
    mean, covariance : ndarray, shapes (m, 6) and (m, 6, 6)
    measured : ndarray, shape (m, 2)
        Positions [m].
    measurement_std : ndarray, shape (m,)
        [m].

    Returns
    -------
    mean, covariance : ndarray, shapes (m, 6) and (m, 6, 6)
        ``P - K S K'`` (symmetrised), ``K = P H' S^-1``, ``S = H P H' + r^2 I``.
    """
    r2 = measurement_std**2
    sxx = covariance[:, 0, 0] + r2
    sxy = covariance[:, 0, 1]
    syy = covariance[:, 1, 1] + r2
    det = sxx * syy - sxy * sxy
    inverse = np.empty((mean.shape[0], 2, 2))
    inverse[:, 0, 0] = syy / det
    inverse[:, 0, 1] = -sxy / det
    inverse[:, 1, 0] = inverse[:, 0, 1]
    inverse[:, 1, 1] = sxx / det
    cross = covariance[:, :, 0:2]  # P H', (m, 6, 2)
    gain = cross @ inverse
    residual = measured - mean[:, 0:2]
    mean_post = mean + (gain @ residual[:, :, None])[:, :, 0]
    covariance_post = covariance - gain @ np.swapaxes(cross, 1, 2)
    return mean_post, 0.5 * (covariance_post + np.swapaxes(covariance_post, 1, 2))


def _robot_columns(robots: FloatArray, dt: float) -> ComplexArray:
    """Robot positions and velocities on the grid, shape (2, N + 1, R) complex.

    ``robots`` (R, N + 1, 2) [m]; the velocity at step ``k`` is the move to ``k + 1`` (the
    last repeats the one before: no push is evaluated there).
    """
    position = (robots[:, :, 0] + 1j * robots[:, :, 1]).T  # (N + 1, R)
    columns = np.empty((2, *position.shape), dtype=np.complex128)
    columns[0] = position
    columns[1, :-1] = (position[1:] - position[:-1]) / dt
    columns[1, -1] = columns[1, -2] if position.shape[0] > 1 else 0.0
    return columns


def forecast_points(
    mean: FloatArray,
    covariance: FloatArray,
    *,
    horizon: int,
    dt: float,
    scene: IntArray,
    q_velocity: FloatArray,
    params: InteractionParams,
    robots: FloatArray | None = None,
    robot_radius: float = 0.3,
    segments: FloatArray | None = None,
) -> tuple[FloatArray, FloatArray]:
    """Simulate the cubature points of every track jointly ``horizon`` steps of ``dt``.

    The explicit, step-by-step ensemble form of :func:`forecast` (which computes the same
    numbers faster; they differ only where the speed cap acts on some points).

    Parameters
    ----------
    mean, covariance : ndarray, shapes (m, 6) and (m, 6, 6)
        Posteriors at the start.
    horizon : int
        ``N`` >= 1.
    dt : float
        [s], > 0.
    scene, q_velocity, params
        As for :func:`propagate`.
    robots : ndarray, shape (R, N + 1, 2), optional
        Robot positions on the prediction grid (index 0 = now) [m].
    robot_radius : float
        [m].
    segments : ndarray, shape (M, 2, 2), optional
        Static obstacles [m].

    Returns
    -------
    means : ndarray, shape (m, N, 2)
        Mean of the points at ``(k + 1) dt`` [m].
    covariances : ndarray, shape (m, N, 2, 2)
        Their position covariance plus :func:`linear_noise`, times the calibration
        (:meth:`InteractionParams.variance_factors`) [m^2].
    """
    count = mean.shape[0]
    means = np.empty((count, horizon, 2))
    covariances = np.empty((count, horizon, 2, 2))
    if count == 0:
        return means, covariances
    neighbours = nearest_neighbours(
        mean[:, 0:2], scene, count=params.neighbours, radius=params.neighbour_radius
    )
    points = _component_major(cubature_points(mean, covariance))
    scale = 1.0 / points.shape[1]
    for k in range(horizon):
        robot_state = None
        if robots is not None:
            velocity = (robots[:, k + 1] - robots[:, k]) / dt
            robot_state = np.stack([robots[:, k], velocity], axis=1)
        points = crowd_step(
            points,
            dt,
            neighbours,
            params,
            robots=robot_state,
            robot_radius=robot_radius,
            segments=segments,
        )
        centre = points[0:2].mean(axis=1)  # (2, m)
        anomalies = points[0:2] - centre[:, None, :]
        means[:, k] = centre.T
        xx = (anomalies[0] * anomalies[0]).sum(axis=0) * scale
        xy = (anomalies[0] * anomalies[1]).sum(axis=0) * scale
        yy = (anomalies[1] * anomalies[1]).sum(axis=0) * scale
        covariances[:, k, 0, 0] = xx
        covariances[:, k, 0, 1] = xy
        covariances[:, k, 1, 0] = xy
        covariances[:, k, 1, 1] = yy
    return means, _finish_covariances(covariances, dt, q_velocity, params)


def _finish_covariances(
    covariances: FloatArray, dt: float, q_velocity: FloatArray, params: InteractionParams
) -> FloatArray:
    """Add the process noise of the linear part and apply the variance calibration."""
    horizon = covariances.shape[1]
    growth = linear_noise(dt, horizon, q_velocity, params)
    covariances[:, :, 0, 0] += growth
    covariances[:, :, 1, 1] += growth
    covariances *= params.variance_factors(dt, horizon)[None, :, None, None]
    return covariances


@dataclass(frozen=True, slots=True)
class _HorizonOperators:
    """The linear part of ``N`` steps of ``h``: responses of the trajectory to its inputs.

    With ``c = 1 - h / tau`` and the push ``F_j`` acting in step ``j`` (``j = 0..N-1``)::

        v_k = u + c^k (v_0 - u) + h sum_{j<k} c^(k-1-j) F_j
        p_k = p_0 + h k u + h S_k (v_0 - u) + h sum_{i=1..k} (v_i's push part),
        S_k = sum_{i=1..k} c^i

    for ``k = 0..N``.

    Attributes
    ----------
    decay, position_intent, position_velocity : ndarray, shape (N + 1,)
        ``c^k``, ``h k`` and ``h S_k``.
    response : ndarray, shape (2 N + 2, N)
        ``response @ F`` stacks the push parts of ``p_0..p_N`` and of ``v_0..v_N``.
    covariance_map : ndarray, shape (9, N)
        An axis block ``P[a_i, b_j]`` of the covariance (``i, j`` over (p, v, u)), flat, times
        this map gives ``(A^k P A^k')[a, b]`` at ``k = 1..N``.
    """

    decay: FloatArray
    position_intent: FloatArray
    position_velocity: FloatArray
    response: FloatArray
    covariance_map: FloatArray


@functools.lru_cache(maxsize=32)
def _horizon_operators(h: float, steps: int, tau: float) -> _HorizonOperators:
    """:class:`_HorizonOperators` of ``steps`` steps of ``h`` [s] (cached)."""
    c = 1.0 - h / tau
    k = np.arange(steps + 1)
    decay = (c**k).astype(np.float64)
    sums = np.concatenate([[0.0], np.cumsum(decay[1:])])
    lag = k[:, None] - 1 - np.arange(steps)[None, :]
    velocity_push = np.where(lag >= 0, h * c ** np.maximum(lag, 0), 0.0)
    position_push = h * np.cumsum(velocity_push, axis=0)
    # position row of A^k per axis over (p, v, u): p_k = p + h S_k v + h (k - S_k) u
    rows = np.stack([np.ones(steps), h * sums[1:], h * (k[1:] - sums[1:])], axis=1)
    result = _HorizonOperators(
        decay=decay,
        position_intent=h * k.astype(np.float64),
        position_velocity=h * sums,
        response=np.concatenate([position_push, velocity_push]),
        covariance_map=np.einsum("ki,kj->ijk", rows, rows).reshape(9, steps),
    )
    for value in (result.decay, result.response, result.covariance_map):
        value.flags.writeable = False
    return result


def forecast(
    mean: FloatArray,
    covariance: FloatArray,
    *,
    horizon: int,
    dt: float,
    scene: IntArray,
    q_velocity: FloatArray,
    params: InteractionParams,
    robots: FloatArray | None = None,
    robot_radius: float = 0.3,
    segments: FloatArray | None = None,
    neighbours: IntArray | None = None,
) -> tuple[FloatArray, FloatArray]:
    """Predict every track ``horizon`` steps of ``dt``, all simulated together.

    The cubature ensemble of every person simulated jointly (:func:`forecast_points`)
    without simulating the points: the social acceleration is evaluated at each person's
    ensemble mean and moves all its points alike (mean field), so the mean follows
    :func:`crowd_step` applied to the mean, and the points' spread evolves under the linear
    part ``A`` of the step, ``Cov_k = A^k P A^k'`` (exact while no point reaches the speed
    cap). The speed cap acts on the means once, at the start: velocities and intents above it
    are scaled down to it (pushes may then exceed it briefly, as a dodging person would).

    The mean trajectories of all people are solved over the whole horizon at once by waveform
    relaxation (Picard iteration): the pushes at every step are evaluated along the current
    trajectories, and the trajectories are the closed-form response of the linear part to
    those pushes (:class:`_HorizonOperators`); the first sweep has everyone react to where
    the others and the robots would walk unhindered, each further sweep to the others'
    reactions, until no position moves by more than :data:`RELAXATION_TOLERANCE`. Because
    step ``k``'s push depends only on the steps before it, sweep ``j`` fixes the first ``j``
    steps exactly, so at most ``N + 1`` sweeps reproduce the step-by-step simulation. Pairs
    whose unhindered paths (with the anticipation's look-ahead) never come close enough for a
    push above :data:`NEGLIGIBLE_PUSH` are left out.

    Parameters
    ----------
    mean, covariance : ndarray, shapes (m, 6) and (m, 6, 6)
        Posteriors at the start.
    horizon : int
        ``N`` >= 1.
    dt : float
        [s], > 0.
    scene, q_velocity, params
        As for :func:`propagate`.
    robots : ndarray, shape (R, N + 1, 2), optional
        Robot positions on the prediction grid (index 0 = now) [m].
    robot_radius : float
        [m].
    segments : ndarray, shape (M, 2, 2), optional
        Static obstacles [m].
    neighbours : ndarray, shape (m, K), optional
        :func:`nearest_neighbours` of ``mean[:, 0:2]``, if already known.

    Returns
    -------
    means : ndarray, shape (m, N, 2)
        Mean position at ``(k + 1) dt`` [m].
    covariances : ndarray, shape (m, N, 2, 2)
        Ensemble position covariance plus :func:`linear_noise`, times the calibration
        (:meth:`InteractionParams.variance_factors`) [m^2].
    """
    count = mean.shape[0]
    if count == 0:
        return np.empty((0, horizon, 2)), np.empty((0, horizon, 2, 2))
    ops = _horizon_operators(dt, horizon, params.relaxation_time)
    start = mean[:, 0] + 1j * mean[:, 1]
    velocity = _capped(mean[:, 2] + 1j * mean[:, 3])
    intent = _capped(mean[:, 4] + 1j * mean[:, 5])
    lag = velocity - intent
    position = start + ops.position_intent[:, None] * intent + ops.position_velocity[:, None] * lag
    velocity = intent + ops.decay[:, None] * lag  # (N + 1, m), row 0 = now
    if params.social_strength > 0.0:
        if neighbours is None and count > 1:
            neighbours = nearest_neighbours(
                mean[:, 0:2], scene, count=params.neighbours, radius=params.neighbour_radius
            )
        robot_count = 0 if robots is None else robots.shape[0]
        state = np.empty((2, horizon + 1, count + robot_count), dtype=np.complex128)
        state[0, :, :count] = position
        state[1, :, :count] = velocity
        if robots is not None:
            state[:, :, count:] = _robot_columns(robots, dt)
        every = _sources(neighbours, count, robot_count, robot_radius, segments, params)
        sources = _near_sources(state[:, :horizon], count, every, params)
        position, velocity = _relax(state, ops, sources, params, count)
    means = np.empty((count, horizon, 2))
    means[:, :, 0] = position[1:].real.T
    means[:, :, 1] = position[1:].imag.T
    covariances = np.empty((count, horizon, 2, 2))
    for a, b in ((0, 0), (0, 1), (1, 1)):
        block = np.ascontiguousarray(covariance[:, a::2, b::2]).reshape(count, 9)
        covariances[:, :, a, b] = _rows_product(block, ops.covariance_map)
    covariances[:, :, 1, 0] = covariances[:, :, 0, 1]
    return means, _finish_covariances(covariances, dt, q_velocity, params)


RELAXATION_TOLERANCE = 1e-4
"""Waveform relaxation stops once no mean position moved by more than this in a sweep [m]."""
NEGLIGIBLE_PUSH = 1e-4
"""A pair whose push stays below this along the unhindered paths is left out [m/s^2]."""


def _reach_boxes(position: ComplexArray, velocity: ComplexArray) -> FloatArray:
    """Bounding boxes (x0, y0, x1, y1), shape (4, n), of paths and their look-ahead.

    Positions (T, n) and where the anticipation looks from them (``p + t v``, ``t`` up to
    :data:`ANTICIPATION`).
    """
    ahead = position + ANTICIPATION * velocity
    x0 = np.minimum(position.real.min(axis=0), ahead.real.min(axis=0))
    y0 = np.minimum(position.imag.min(axis=0), ahead.imag.min(axis=0))
    x1 = np.maximum(position.real.max(axis=0), ahead.real.max(axis=0))
    y1 = np.maximum(position.imag.max(axis=0), ahead.imag.max(axis=0))
    return np.stack([x0, y0, x1, y1])


def _box_gap(first: FloatArray, second: FloatArray) -> FloatArray:
    """Distance between boxes (4, P) and (4, P) [m] (0 where they overlap)."""
    gap_x = np.maximum(0.0, np.maximum(first[0] - second[2], second[0] - first[2]))
    gap_y = np.maximum(0.0, np.maximum(first[1] - second[3], second[1] - first[3]))
    gap: FloatArray = np.hypot(gap_x, gap_y)
    return gap


def _near_sources(
    state: ComplexArray, count: int, sources: _Sources, params: InteractionParams
) -> _Sources:
    """The pairs whose unhindered paths come close enough for a push that matters.

    A push is at most ``A exp((r_sum - d) / B)``: pairs whose paths' boxes stay farther apart
    than where that falls to :data:`NEGLIGIBLE_PUSH` are dropped.
    """
    beyond = params.social_range * math.log(max(params.social_strength / NEGLIGIBLE_PUSH, 1.0))
    every = _reach_boxes(state[0], state[1])  # the agents, then the robots
    boxes = every[:, :count]
    near = _box_gap(boxes[:, sources.agent], every[:, sources.source]) <= sources.reach + beyond
    walls = np.zeros(sources.wall.shape[0], dtype=bool)
    if walls.shape[0]:
        ends = sources.segments
        wall_boxes = np.stack(
            [ends[:, :, 0].min(1), ends[:, :, 1].min(1), ends[:, :, 0].max(1), ends[:, :, 1].max(1)]
        )
        walls = (
            _box_gap(boxes[:, sources.wall_agent], wall_boxes[:, sources.wall])
            <= params.body_radius + beyond
        )
    return sources.subset(near, walls)


def _response(matrix: FloatArray, push: ComplexArray) -> ComplexArray:
    """``matrix @ push`` for a real matrix and C-contiguous complex columns.

    In real arithmetic: numpy's mixed real-complex product is ten times slower.
    """
    steps, count = push.shape
    columns = push.view(np.float64).reshape(steps, 2 * count)
    result: ComplexArray = np.ascontiguousarray(_rows_product(columns.T, matrix.T).T).view(
        np.complex128
    )
    return result


def _relax(
    state: ComplexArray,
    ops: _HorizonOperators,
    sources: _Sources,
    params: InteractionParams,
    count: int,
) -> tuple[ComplexArray, ComplexArray]:
    """Mean trajectories (N + 1, m) under the pushes they cause (see :func:`forecast`).

    ``state`` (2, N + 1, m + R) holds the unhindered positions and velocities of the agents
    followed by the robots' (which stay as they are); it is updated in place. After the
    first sweep only the agents whose trajectory moved, and those they push, are swept
    again, so the later sweeps cost as much as the interacting clusters that are still
    settling; and sweep ``j`` leaves out the first ``j`` steps, whose pushes are final.
    """
    free = state[:, :, :count].copy()
    steps = state.shape[1] - 1
    push = np.zeros((steps, count), dtype=np.complex128)
    everyone = slice(0, count)
    rows: slice | IntArray = everyone  # a slice while every agent is swept (no gathers)
    active = sources
    changed = np.zeros(state.shape[2], dtype=bool)
    previous = 0.0  # the largest change of the sweep before (none yet)
    for sweep in range(steps + 1):
        # the pushes of the first `sweep` steps are final (they depend only on earlier steps)
        push[sweep:, rows] = _push(state[:, sweep:steps], count, active, params)[:, rows]
        response = _response(ops.response, np.ascontiguousarray(push[:, rows]))
        settled = free[0][:, rows] + response[: steps + 1]
        change = np.abs(settled - state[0][:, rows]).max(axis=0)
        state[0][:, rows] = settled
        state[1][:, rows] = free[1][:, rows] + response[steps + 1 :]
        largest = float(change.max(initial=0.0))
        # converged, or the next sweep would move nothing by more than the tolerance (the
        # changes shrink geometrically: next ~ largest * largest / previous)
        predicted = largest * largest / previous if previous > 0.0 else math.inf
        if largest <= RELAXATION_TOLERANCE or predicted <= RELAXATION_TOLERANCE:
            break
        previous = largest
        changed[:] = False  # agents, then the robots (which never change)
        changed[:count][rows] = change > RELAXATION_TOLERANCE
        affected = changed[:count].copy()
        affected[sources.agent[changed[sources.source]]] = True
        swept = np.flatnonzero(affected)
        rows = everyone if swept.shape[0] == count else swept
        active = sources.receiving(affected) if swept.shape[0] < 0.8 * count else sources
    return state[0, :, :count], state[1, :, :count]


def _capped(velocity: ComplexArray) -> ComplexArray:
    """Velocities (complex) scaled down to at most :data:`_SPEED_LIMIT`."""
    speed = np.abs(velocity)
    if speed.max(initial=0.0) <= _SPEED_LIMIT:
        return velocity
    capped: ComplexArray = velocity * np.minimum(1.0, _SPEED_LIMIT / np.maximum(speed, 1e-9))
    return capped
