"""Value types of the planner: configuration, robot states, plans and warm starts.

Every array is float64 with a documented shape; positions and velocities are in the world
frame [m], [m/s]; headings are counter-clockwise from the world x axis [rad]; times in [s].
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np

from sinav import edm, validation
from sinav.edm import GroupParams
from sinav.mpc.errors import ConfigError, ProblemShapeError
from sinav.mpc.models import RobotModel
from sinav.mpc.tactics.guard_posts import GuardPostConfig
from sinav.mpc.tactics.intercepts import InterceptConfig
from sinav.mpc.tactics.proximity_speed import ProximitySpeedConfig

__all__ = [
    "MODES",
    "QP_SOLVERS",
    "SLACK_KINDS",
    "MpcConfig",
    "MpcWeights",
    "Plan",
    "PlanStatus",
    "PlanTimings",
    "RobotModel",
    "RobotStates",
    "WarmStart",
    "braking_plan",
    "shift_controls",
]

#: Solver names accepted by :attr:`MpcConfig.solver` besides ``"osqp"`` and ``"ipopt"``
#: (routed through qpsolvers; only the installed ones work).
QP_SOLVERS: tuple[str, ...] = ("daqp", "piqp", "proxqp", "clarabel", "highs", "qpsolvers-osqp")
#: Kinds of softened constraints, the keys of :attr:`Plan.slack`.
SLACK_KINDS: tuple[str, ...] = ("pedestrian", "robot", "obstacle")
#: Planning modes accepted by :meth:`mpc.Planner.plan`.
MODES: tuple[str, ...] = ("transit", "surveillance", "intervention")


class PlanStatus(enum.Enum):
    """Outcome of one planning cycle. Every ``FALLBACK_*`` plan is a braking plan."""

    OPTIMAL = "optimal"
    #: Solved and checked, but inexact (solver inaccurate/iteration or time cap) or slack used.
    SUBOPTIMAL = "suboptimal"
    FALLBACK_INFEASIBLE = "fallback_infeasible"
    FALLBACK_SOLVER_ERROR = "fallback_solver_error"
    FALLBACK_CHECK_FAILED = "fallback_check_failed"
    FALLBACK_DEADLINE = "fallback_deadline"
    #: Used by the service when its inputs are too old to plan on.
    FALLBACK_STALE_INPUT = "fallback_stale_input"

    @property
    def is_fallback(self) -> bool:
        """True for the braking plans (every ``FALLBACK_*`` status)."""
        return self.name.startswith("FALLBACK_")


def _positive(name: str, value: object, *, allow_zero: bool = False) -> float:
    return validation.number(name, value, low=0.0, strict=not allow_zero, error=ConfigError)


def _integer(name: str, value: object, low: int, high: int | None = None) -> int:
    return validation.integer(name, value, low=low, high=high, error=ConfigError)


@dataclass(frozen=True, slots=True, kw_only=True)
class MpcWeights:
    """Cost weights of the per-cycle problem (all >= 0, dimensionless multipliers).

    Attributes
    ----------
    tracking : float
        Per step, on ``||p_k - r_k||^2`` with ``r_k`` the reference point that advances along
        the goal path [1/m^2].
    terminal : float
        On ``||p_N - r_N||^2`` at the end of the horizon.
    velocity : float
        Per step, on ``||v_k - v_ref_k||^2`` (reference velocity along the path). Every plan
        ends at rest (``v_N = 0``, :mod:`sinav.mpc.terms.terminal_rest`, both models), so no
        weight on the last step's velocity could change a plan.
    effort : float
        Per step, on ``||u_k - u_ref_k||^2``, the squared deviation of the control from the
        reference motion's (:mod:`sinav.mpc.terms.effort`). Double integrator: ``u`` the
        acceleration, ``u_ref`` the acceleration of the reference's stopping profile, so
        cruising up and braking onto the goal cost nothing; unicycle: forward acceleration
        and yaw rate, ``u_ref = 0``.
    smoothness : float
        Per step, on the squared control change (the first against the last applied control).
    slack : float
        Exact L1 penalty per metre of softened-constraint violation; must exceed the
        constraints' multipliers for exactness (large).
    """

    tracking: float = 1.0
    terminal: float = 4.0
    velocity: float = 0.2
    effort: float = 0.05
    smoothness: float = 0.2
    slack: float = 1000.0

    def __post_init__(self) -> None:
        for name in (
            "tracking",
            "terminal",
            "velocity",
            "effort",
            "smoothness",
        ):
            object.__setattr__(
                self, name, _positive(f"MpcWeights.{name}", getattr(self, name), allow_zero=True)
            )
        object.__setattr__(self, "slack", _positive("MpcWeights.slack", self.slack))
        if self.effort + self.smoothness <= 0.0:
            raise ConfigError("MpcWeights.effort + smoothness must be > 0 (strictly convex QP)")


@dataclass(frozen=True, slots=True, kw_only=True)
class MpcConfig:
    """Configuration of :class:`mpc.Planner`, validated once at construction.

    Attributes
    ----------
    model : RobotModel
        Robot dynamics.
    horizon : int
        Number of steps N (>= 2).
    dt : float
        Step length [s].
    robot_radius, pedestrian_radius : float
        Body radii [m].
    safety_margin : float
        Extra clearance on every collision constraint [m].
    max_speed : float
        The robots' own speed limit [m/s]; the cap ``pref_speed`` bounds speed further.
    max_accel : float
        Acceleration limit [m/s^2] (double integrator: norm, by an inscribed polygon;
        unicycle: forward acceleration).
    max_yaw_rate : float
        Turn-rate limit [rad/s]. Unicycle: bound on the yaw-rate control. Double integrator
        with ``turn_free_speed`` set: bound on the rate at which the direction of the
        velocity turns, ``|angle(v_k, v_{k+1})| <= max_yaw_rate * dt`` at every step whose
        speed ``|v_k| >= turn_free_speed`` (the published plan meets it exactly).
    turn_free_speed : float or None
        Double integrator only. None (default): the direction of travel of a holonomic
        robot is not rate-limited (an omnidirectional base need not turn to change
        direction) and the QP has no turn rows. A speed [m/s] enables the limit: below it the
        direction is free (the robot may start or sidestep in any direction), at or above it
        the velocity direction turns at most ``max_yaw_rate``. For robots that must face
        their direction of travel; it makes them less agile in crowds (see the README).
    max_curvature : float
        Unicycle only: ``|yaw rate| <= max_curvature * forward speed`` [1/m].
    max_pedestrian_slots : int
        K: pedestrian constraints per robot and step (nearest within ``neighbor_dist``).
    max_obstacle_slots : int
        Obstacle edges constrained per robot and step (0 disables obstacles).
    obstacle_range : float
        Edges farther than this from the linearisation point are ignored [m].
    chance_confidence : float
        Probability in [0.5, 1) that each pedestrian half-plane holds under the Gaussian
        prediction; the margin is ``z * sqrt(n^T Sigma n)``.
    uncertainty_horizon_s : float or None
        The prediction's covariance grows in the chance margins up to this time [s] and is
        held beyond it (:func:`sinav.mpc.scene.held_uncertainty`): the part of a plan that
        may run before the next cycle replaces it, plus braking from full speed. None: the
        whole horizon.
    robot_spread : float
        Robot-robot distance grows by ``robot_spread * (1 - cohesion)`` above
        ``2 robot_radius + safety_margin`` [m].
    polygon_sides : int
        Sides of the inscribed polygons of the speed and acceleration discs (even, >= 4).
    weights : MpcWeights
        Cost weights.
    nominal_caps : GroupParams
        Only its ``neighbor_dist`` is used: the reaction radius (the caps' ND, the radius
        within which pedestrians get rows; :mod:`sinav.mpc.caps`). Its other entries
        (``radius``, ``pref_speed``, ``cohesion``) are ignored: the cycle's caps follow from
        the bound by the mode's rule, with the speed cap from ``max_speed``.
    sqp_iterations : int
        Linearisation iterations per cycle (1 or 2 in real time).
    restart_distance : float or None
        A warm start keeps each pedestrian's half-planes on the side they were taken on, so a
        plan can keep going round a person long after the other side opened (or its goal lay
        there all along). When the warm-started plan ends farther than this from the end of
        the reference motion [m], the cycle also solves linearised about the reference motion
        (cold) and keeps the answer with the lower QP objective; None never does.
    solver : str
        ``"piqp"`` (default: the proximal interior point solver, set up once and updated each
        cycle), ``"osqp"`` (set up once, warm-started updates), another qpsolvers backend from
        :data:`QP_SOLVERS` (a fresh solve per cycle, for comparisons), or ``"ipopt"`` (the
        nonlinear reference, slow). Why PIQP by default: the README's cycle benchmark.
    tolerance : float or None
        Absolute and relative termination tolerance of the QP solver; None (default) takes
        the backend's: 1e-4 for PIQP, 5e-3 for OSQP (sized for the rescaled slack variables,
        ``sinav.mpc.structure.SLACK_UNIT``; tighter makes its ADMM crawl on real crowds).
    max_iter : int or None
        Iteration cap of the QP solver; None (default) takes the backend's: 60 for PIQP
        (its solves take 10-25), 250 warm-started for OSQP (8 times that cold).
    polish : bool
        OSQP solution polishing (more exact active constraints).
    constraint_margin : float
        Hard speed rows are tightened by this much [m/s] so that solver tolerance never
        breaks the published speed cap.
    time_limit_s : float
        Deadline of the whole planning cycle [s] (0 disables), counted from the ``started``
        argument of :meth:`mpc.Planner.plan` (default: the call): the caller's work before the
        call, building, solving, checking and rescue. A cycle past it returns a braking plan
        (:func:`sinav.mpc.rescue.safe_stop`) with status ``FALLBACK_DEADLINE``; the restart
        solve (``restart_distance``) runs only when it fits. OSQP and IPOPT also get it as
        their own time limit per solve; PIQP has none (its iteration cap bounds the solve).
    check_steps : int
        Steps 1..``check_steps`` of a plan get the near-term checks: no robot drives toward a
        pedestrian already within ``pedestrian_clearance`` further than braking leaves, no
        robot-robot or obstacle contact; ``Plan.min_clearance`` is measured over them, and
        evasive manoeuvres (:mod:`sinav.mpc.rescue`) push for ``check_steps + 1`` steps.
        Contact with predicted pedestrians while moving is checked over the whole horizon.
    heading_trust : float
        Unicycle only: trust region of the heading about the linearisation point [rad].
    surveillance_s_min : float
        Surveillance mode raises the bound to at least this.
    view_distance : float
        Surveillance stand-off distance from a target [m].
    intervention_s_high : float
        Intervention mode's bound when no intrusion is imminent; it falls toward ``s_min``
        as the predicted time to intrusion falls below ``urgency_time_s``.
    urgency_time_s : float
        Predicted time to intrusion at which urgency starts to rise [s].
    guard : GuardPostConfig
        Intervention: where robots stand guard (:mod:`sinav.mpc.tactics.guard_posts`);
        ``guard.enabled = False`` sends them to intercept entrants instead.
    intercept : InterceptConfig
        Intervention: where threats are met and how intercepts are assigned
        (:mod:`sinav.mpc.tactics.intercepts`).
    proximity : ProximitySpeedConfig
        Intervention: speed caps near predicted pedestrians
        (:mod:`sinav.mpc.tactics.proximity_speed`).
    """

    model: RobotModel = RobotModel.DOUBLE_INTEGRATOR
    horizon: int = 20
    dt: float = 0.2
    robot_radius: float = 0.3
    pedestrian_radius: float = 0.3
    safety_margin: float = 0.1
    max_speed: float = 1.5
    max_accel: float = 1.5
    max_yaw_rate: float = 1.5
    turn_free_speed: float | None = None
    max_curvature: float = 2.0
    max_pedestrian_slots: int = 8
    max_obstacle_slots: int = 2
    obstacle_range: float = 5.0
    chance_confidence: float = 0.9
    uncertainty_horizon_s: float | None = 1.4
    robot_spread: float = 1.0
    polygon_sides: int = 8
    weights: MpcWeights = field(default_factory=MpcWeights)
    nominal_caps: GroupParams = field(default_factory=GroupParams)
    sqp_iterations: int = 1
    restart_distance: float | None = 2.0
    solver: str = "piqp"
    tolerance: float | None = None
    max_iter: int | None = None
    polish: bool = False
    constraint_margin: float = 2e-3
    time_limit_s: float = 0.05
    check_steps: int = 3
    heading_trust: float = 0.8
    surveillance_s_min: float = 0.9
    view_distance: float = 3.0
    intervention_s_high: float = 0.9
    urgency_time_s: float = 4.0
    guard: GuardPostConfig = field(default_factory=GuardPostConfig)
    intercept: InterceptConfig = field(default_factory=InterceptConfig)
    proximity: ProximitySpeedConfig = field(default_factory=ProximitySpeedConfig)

    def __post_init__(self) -> None:
        model: object = self.model  # a name (from TOML) until converted
        if not isinstance(model, RobotModel):
            try:
                object.__setattr__(self, "model", RobotModel(model))
            except ValueError:
                names = [m.value for m in RobotModel]
                raise ConfigError(
                    f"MpcConfig.model must be one of {names}; got {self.model!r}"
                ) from None
        object.__setattr__(self, "horizon", _integer("MpcConfig.horizon", self.horizon, 2, 200))
        if self.turn_free_speed is not None:
            object.__setattr__(
                self,
                "turn_free_speed",
                _positive("MpcConfig.turn_free_speed", self.turn_free_speed),
            )
        for name in (
            "dt",
            "robot_radius",
            "max_speed",
            "max_accel",
            "max_yaw_rate",
            "max_curvature",
            "obstacle_range",
            "view_distance",
            "urgency_time_s",
            "heading_trust",
        ):
            object.__setattr__(self, name, _positive(f"MpcConfig.{name}", getattr(self, name)))
        for name in (
            "pedestrian_radius",
            "safety_margin",
            "robot_spread",
            "constraint_margin",
            "time_limit_s",
        ):
            value = _positive(f"MpcConfig.{name}", getattr(self, name), allow_zero=True)
            object.__setattr__(self, name, value)
        object.__setattr__(
            self,
            "max_pedestrian_slots",
            _integer("MpcConfig.max_pedestrian_slots", self.max_pedestrian_slots, 1, 64),
        )
        object.__setattr__(
            self,
            "max_obstacle_slots",
            _integer("MpcConfig.max_obstacle_slots", self.max_obstacle_slots, 0, 32),
        )
        sides = _integer("MpcConfig.polygon_sides", self.polygon_sides, 4, 64)
        if sides % 2:
            raise ConfigError(f"MpcConfig.polygon_sides must be even; got {sides}")
        object.__setattr__(self, "polygon_sides", sides)
        confidence = float(self.chance_confidence)
        if not (0.5 <= confidence < 1.0):
            raise ConfigError(
                f"MpcConfig.chance_confidence must lie in [0.5, 1); got {self.chance_confidence}"
            )
        object.__setattr__(self, "chance_confidence", confidence)
        if not isinstance(self.weights, MpcWeights):
            raise ConfigError(f"MpcConfig.weights must be MpcWeights; got {self.weights!r}")
        if not isinstance(self.nominal_caps, GroupParams):
            raise ConfigError(
                f"MpcConfig.nominal_caps must be edm.GroupParams; got {self.nominal_caps!r}"
            )
        object.__setattr__(
            self, "sqp_iterations", _integer("MpcConfig.sqp_iterations", self.sqp_iterations, 1, 20)
        )
        if self.uncertainty_horizon_s is not None:
            held = _positive("MpcConfig.uncertainty_horizon_s", self.uncertainty_horizon_s)
            object.__setattr__(self, "uncertainty_horizon_s", held)
        if self.restart_distance is not None:
            restart = _positive("MpcConfig.restart_distance", self.restart_distance)
            object.__setattr__(self, "restart_distance", restart)
        allowed = ("osqp", "ipopt", *QP_SOLVERS)
        if self.solver not in allowed:
            raise ConfigError(
                f"MpcConfig.solver must be one of {list(allowed)}; got {self.solver!r}"
            )
        if self.tolerance is not None:
            tolerance = _positive("MpcConfig.tolerance", self.tolerance)
            if tolerance > 1e-2:
                raise ConfigError(f"MpcConfig.tolerance must be <= 1e-2; got {tolerance}")
            object.__setattr__(self, "tolerance", tolerance)
        if self.max_iter is not None:
            object.__setattr__(self, "max_iter", _integer("MpcConfig.max_iter", self.max_iter, 10))
        object.__setattr__(self, "polish", bool(self.polish))
        for name, kind in (
            ("guard", GuardPostConfig),
            ("intercept", InterceptConfig),
            ("proximity", ProximitySpeedConfig),
        ):
            if not isinstance(getattr(self, name), kind):
                raise ConfigError(
                    f"MpcConfig.{name} must be {kind.__name__}; got {getattr(self, name)!r}"
                )
        object.__setattr__(
            self,
            "check_steps",
            _integer("MpcConfig.check_steps", self.check_steps, 1, self.horizon),
        )
        for name in ("surveillance_s_min", "intervention_s_high"):
            value = float(getattr(self, name))
            if not (0.0 <= value <= 1.0):
                raise ConfigError(f"MpcConfig.{name} must lie in [0, 1]; got {value}")
            object.__setattr__(self, name, value)

    @property
    def collision_distance(self) -> float:
        """Centre distance below which a robot touches a pedestrian [m]."""
        return self.robot_radius + self.pedestrian_radius

    @property
    def pedestrian_clearance(self) -> float:
        """Centre distance every pedestrian half-plane keeps before chance and cap margins [m]."""
        return self.robot_radius + self.pedestrian_radius + self.safety_margin

    @property
    def robot_clearance(self) -> float:
        """Robot-robot centre distance at full cohesion [m]."""
        return 2.0 * self.robot_radius + self.safety_margin

    @property
    def speed_limit_cap(self) -> float:
        """Largest useful ``pref_speed`` cap: the robots' own limit, kept inside the study box."""
        return float(np.clip(self.max_speed, edm.LOWER[2], edm.UPPER[2]))

    @property
    def polygon_factor(self) -> float:
        """Apothem of the inscribed regular polygon of the unit disc, ``cos(pi / sides)``."""
        return math.cos(math.pi / self.polygon_sides)

    @property
    def max_turn_per_step(self) -> float:
        """Largest turn of a double integrator's velocity direction per step [rad].

        ``max_yaw_rate * dt``; it binds at steps whose speed is at least ``turn_free_speed``.
        """
        return self.max_yaw_rate * self.dt

    @property
    def limits_turns(self) -> bool:
        """Whether a double integrator's direction of travel is rate-limited."""
        return self.model is RobotModel.DOUBLE_INTEGRATOR and self.turn_free_speed is not None

    def solver_tolerance(self, default: float) -> float:
        """The QP tolerance: :attr:`tolerance`, or the backend's ``default`` when None."""
        return default if self.tolerance is None else self.tolerance

    def solver_iterations(self, default: int) -> int:
        """The iteration cap: :attr:`max_iter`, or the backend's ``default`` when None."""
        return default if self.max_iter is None else self.max_iter

    @property
    def braking_accel(self) -> float:
        """Deceleration used by braking plans [m/s^2], inside the acceleration polygon."""
        if self.model is RobotModel.DOUBLE_INTEGRATOR:
            return self.max_accel * self.polygon_factor
        return self.max_accel


def _array(name: str, value: object, shape: tuple[int | None, ...]) -> np.ndarray:
    return validation.array(name, value, shape, error=ProblemShapeError)


@dataclass(frozen=True, slots=True, kw_only=True)
class RobotStates:
    """Current states of the M robots of the team.

    Attributes
    ----------
    positions : ndarray, shape (M, 2)
        World positions [m].
    velocities : ndarray, shape (M, 2)
        World velocities [m/s].
    headings : ndarray, shape (M,), optional
        Headings [rad]; used by the unicycle model. Defaults to the velocity direction
        (0 for a robot at rest).
    stamp : float
        Time of the states [s].
    """

    positions: np.ndarray
    velocities: np.ndarray
    headings: np.ndarray | None = None
    stamp: float = 0.0

    def __post_init__(self) -> None:
        positions = _array("RobotStates.positions", self.positions, (None, 2))
        count = positions.shape[0]
        if count < 1:
            raise ProblemShapeError(
                "RobotStates.positions must hold at least one robot; got (0, 2)"
            )
        velocities = _array("RobotStates.velocities", self.velocities, (count, 2))
        if self.headings is None:
            headings = np.where(
                np.hypot(velocities[:, 0], velocities[:, 1]) > 1e-9,
                np.arctan2(velocities[:, 1], velocities[:, 0]),
                0.0,
            )
        else:
            headings = self.headings
        headings = _array("RobotStates.headings", headings, (count,))
        if isinstance(self.stamp, bool) or not math.isfinite(float(self.stamp)):
            raise ProblemShapeError(
                f"RobotStates.stamp must be a finite number; got {self.stamp!r}"
            )
        object.__setattr__(self, "positions", positions)
        object.__setattr__(self, "velocities", velocities)
        object.__setattr__(self, "headings", headings)
        object.__setattr__(self, "stamp", float(self.stamp))

    @property
    def count(self) -> int:
        """Number of robots M."""
        return int(self.positions.shape[0])

    @property
    def speeds(self) -> np.ndarray:
        """Speed norms [m/s], shape (M,)."""
        speeds: np.ndarray = np.hypot(self.velocities[:, 0], self.velocities[:, 1])
        return speeds

    @property
    def forward_speeds(self) -> np.ndarray:
        """Velocity along the heading, at least 0 (the unicycle's speed state) [m/s], (M,)."""
        assert self.headings is not None  # __post_init__ fills it
        heading = np.stack([np.cos(self.headings), np.sin(self.headings)], axis=1)
        speeds: np.ndarray = np.maximum(np.einsum("ij,ij->i", self.velocities, heading), 0.0)
        return speeds


@dataclass(frozen=True, slots=True, kw_only=True)
class PlanTimings:
    """Wall-clock timings of one cycle [ms]."""

    build_ms: float = 0.0
    solve_ms: float = 0.0
    total_ms: float = 0.0


@dataclass(frozen=True, slots=True, kw_only=True)
class WarmStart:
    """A previous plan shifted one step: the linearisation point and initial guess.

    Attributes
    ----------
    stamp : float
        Time of index 0 [s].
    positions, velocities : ndarray, shape (M, N + 1, 2)
        World positions [m] and velocities [m/s].
    headings : ndarray, shape (M, N + 1)
        Headings [rad].
    controls : ndarray, shape (M, N, 2)
        Model controls (double integrator: world acceleration [m/s^2]; unicycle: forward
        acceleration [m/s^2], yaw rate [rad/s]).
    g : ndarray, shape (4,)
        Caps of the plan.
    applied_controls : ndarray, shape (M, 2)
        Control in effect at ``stamp`` (the smoothness cost starts from it).
    """

    stamp: float
    positions: np.ndarray
    velocities: np.ndarray
    headings: np.ndarray
    controls: np.ndarray
    g: np.ndarray
    applied_controls: np.ndarray | None = None

    def __post_init__(self) -> None:
        positions = _array("WarmStart.positions", self.positions, (None, None, 2))
        count, steps = positions.shape[0], positions.shape[1] - 1
        object.__setattr__(self, "positions", positions)
        object.__setattr__(
            self,
            "velocities",
            _array("WarmStart.velocities", self.velocities, (count, steps + 1, 2)),
        )
        object.__setattr__(
            self, "headings", _array("WarmStart.headings", self.headings, (count, steps + 1))
        )
        object.__setattr__(
            self, "controls", _array("WarmStart.controls", self.controls, (count, steps, 2))
        )
        object.__setattr__(self, "g", _array("WarmStart.g", self.g, (4,)))
        applied = np.zeros((count, 2)) if self.applied_controls is None else self.applied_controls
        object.__setattr__(
            self, "applied_controls", _array("WarmStart.applied_controls", applied, (count, 2))
        )
        object.__setattr__(self, "stamp", float(self.stamp))

    @property
    def count(self) -> int:
        """Number of robots M."""
        return int(self.positions.shape[0])

    @property
    def horizon(self) -> int:
        """Number of steps N."""
        return int(self.controls.shape[1])


@dataclass(frozen=True, slots=True, kw_only=True)
class Plan:
    """The team's plan for one cycle, checked before it was returned.

    Attributes
    ----------
    status : PlanStatus
        Outcome; every ``FALLBACK_*`` plan is a braking plan that respects the limits.
    reason : str
        Human-readable explanation (empty when OPTIMAL).
    mode : str
        ``"transit"``, ``"surveillance"`` or ``"intervention"``.
    solver : str
        Backend that produced it (``"braking"`` for fallbacks).
    model : RobotModel
        Dynamics the plan was made for.
    stamp : float
        Time of index 0 (the robots' state stamp) [s].
    dt : float
        Step [s].
    positions, velocities : ndarray, shape (M, N + 1, 2)
        Planned world positions [m] and velocities [m/s]; index 0 is the current state.
    headings : ndarray, shape (M, N + 1)
        Planned headings [rad] (double integrator: velocity direction, held at rest).
    controls : ndarray, shape (M, N, 2)
        Model controls (see :class:`WarmStart`).
    velocity_commands : ndarray, shape (M, 2)
        ``velocities[:, 1]`` [m/s, world]: the velocity the plan reaches one step ``dt``
        after ``stamp``, not the velocity to hold from now. A base that takes one setpoint
        per cycle and ramps toward it within its own acceleration limits (as the replay
        does) applies it as it is; a base whose controller runs at another rate should
        follow :meth:`velocity_at` at its own ticks instead (the planned velocity at that
        time; exact for the double integrator, whose acceleration is constant over a step).
    twist_commands : ndarray, shape (M, 2)
        (forward speed [m/s], yaw rate [rad/s]) for the first step: the view of a
        differential-drive consumer. Unicycle: the planned forward speed and yaw rate.
        Double integrator: the speed of ``velocities[:, 1]`` and the turn of the heading
        (velocity direction) over the first step divided by ``dt``, clipped to
        ``+-max_yaw_rate``. With ``turn_free_speed`` set, at or above it the plan's velocity
        direction already turns within that limit; otherwise (and below it) a holonomic
        robot's direction of travel is free (it may start or sidestep in any direction), so
        the yaw rate published there is only the clipped turn toward the new direction.
    g : GroupParams
        The published caps; the plan's speeds, reaction distance, personal-space offset and
        robot spacing stay within them.
    s : float
        Exact ``s(g)`` (Eq. 6), ``>= s_bound`` for every non-fallback plan.
    s_min : float
        The caller's bound.
    s_bound : float
        The bound the cycle enforced: ``s_min``, raised in surveillance / intervention, and
        below ``s_min`` only when the robots are closer to each other than ``s_min`` allows at
        any speed (the plan's ``reason`` says so; :func:`sinav.mpc.rescue.relaxed_bound`).
    slack_total : float
        Sum of softened-constraint violations [m] (0 when every constraint held).
    slack : Mapping[str, float]
        Per kind (:data:`SLACK_KINDS`): largest violation [m].
    min_clearance : float
        Smallest centre distance to a predicted pedestrian over steps 1..``check_steps`` minus
        ``robot_radius + pedestrian_radius`` [m] (inf without pedestrians).
    iterations : int
        Solver iterations summed over linearisation iterations.
    sqp_iterations : int
        Linearisation iterations done.
    timings : PlanTimings
        Build, solve and total time [ms].
    """

    status: PlanStatus
    reason: str
    mode: str
    solver: str
    model: RobotModel
    stamp: float
    dt: float
    positions: np.ndarray
    velocities: np.ndarray
    headings: np.ndarray
    controls: np.ndarray
    velocity_commands: np.ndarray
    twist_commands: np.ndarray
    g: GroupParams
    s: float
    s_min: float
    s_bound: float
    slack_total: float = 0.0
    slack: Mapping[str, float] = field(default_factory=dict)
    min_clearance: float = math.inf
    iterations: int = 0
    sqp_iterations: int = 0
    timings: PlanTimings = field(default_factory=PlanTimings)

    def __post_init__(self) -> None:
        for name in ("positions", "velocities", "headings", "controls"):
            value = np.array(getattr(self, name), dtype=np.float64)
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        for name in ("velocity_commands", "twist_commands"):
            value = np.array(getattr(self, name), dtype=np.float64)
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        slack = {kind: float(self.slack.get(kind, 0.0)) for kind in SLACK_KINDS}
        object.__setattr__(self, "slack", MappingProxyType(slack))

    @property
    def is_fallback(self) -> bool:
        """True for braking plans."""
        return self.status.is_fallback

    @property
    def robot_count(self) -> int:
        """Number of robots M."""
        return int(self.positions.shape[0])

    @property
    def horizon(self) -> int:
        """Number of steps N."""
        return int(self.controls.shape[1])

    @property
    def times(self) -> np.ndarray:
        """Times of the N + 1 plan indices [s], shape (N + 1,)."""
        times: np.ndarray = self.stamp + self.dt * np.arange(self.horizon + 1)
        return times

    def velocity_at(self, stamp: float) -> np.ndarray:
        """Planned world velocity of every robot at time ``stamp`` [s], shape (M, 2) [m/s].

        Linear between the plan's samples (exact for the double integrator; for the
        unicycle a chord of the turn), held at the last sample past the horizon; ``stamp``
        before the plan's own stamp raises (the plan says nothing about the past).
        """
        if not (math.isfinite(stamp) and stamp >= self.stamp - 1e-9):
            raise ProblemShapeError(
                f"Plan.velocity_at: stamp must be finite and >= the plan stamp {self.stamp}; "
                f"got {stamp!r}"
            )
        position = min(max((stamp - self.stamp) / self.dt, 0.0), float(self.horizon))
        index = min(int(position), self.horizon - 1)
        fraction = position - index
        lo, hi = self.velocities[:, index], self.velocities[:, index + 1]
        velocity: np.ndarray = lo + fraction * (hi - lo)
        return velocity

    def shifted(self, elapsed: float | None = None) -> WarmStart:
        """Advance the plan by ``elapsed`` seconds (default one step ``dt``) into a warm start.

        Controls are piecewise constant over the steps, so the new control ``j`` is the old
        control in effect at ``stamp + elapsed + j dt`` (zero past the horizon); states are
        interpolated linearly and extrapolated at constant velocity past the horizon, which is
        consistent with both models under zero control. The planner re-rolls the model out
        from the measured state with these controls, so only the controls must be exact.
        """
        dt, steps = self.dt, self.horizon
        elapsed = dt if elapsed is None else float(elapsed)
        if not (math.isfinite(elapsed) and elapsed >= 0.0):
            raise ProblemShapeError(f"Plan.shifted: elapsed must be >= 0 s; got {elapsed}")
        times = elapsed + dt * np.arange(steps + 1)
        controls, applied = shift_controls(self.controls, dt, elapsed)
        grid = dt * np.arange(steps + 1)
        index = np.clip(np.searchsorted(grid, times, side="right") - 1, 0, steps - 1)
        fraction = np.clip((times - grid[index]) / dt, 0.0, 1.0)
        beyond = np.maximum(times - grid[-1], 0.0)

        def sample(values: np.ndarray) -> np.ndarray:
            lo, hi = values[:, index], values[:, index + 1]
            shape = (1, -1) + (1,) * (values.ndim - 2)
            sampled: np.ndarray = lo + fraction.reshape(shape) * (hi - lo)
            return sampled

        positions = sample(self.positions) + beyond[None, :, None] * self.velocities[:, -1:]
        velocities = sample(self.velocities)
        headings = sample(np.unwrap(self.headings, axis=1))
        return WarmStart(
            stamp=self.stamp + elapsed,
            positions=positions,
            velocities=velocities,
            headings=headings,
            controls=controls,
            g=self.g.as_array(),
            applied_controls=applied,
        )


def shift_controls(
    controls: np.ndarray, dt: float, elapsed: float
) -> tuple[np.ndarray, np.ndarray]:
    """Piecewise-constant controls (M, N, 2) advanced by ``elapsed`` [s] (zero past the end).

    Returns the shifted controls and the control in effect at the new start (the one the
    robots are executing), shape (M, 2).
    """
    steps = controls.shape[1]
    start = elapsed / dt
    index = np.floor(start + np.arange(steps) + 1e-9).astype(np.int64)
    shifted = np.where(
        (index < steps)[None, :, None], controls[:, np.minimum(index, steps - 1)], 0.0
    )
    applied_index = min(max(int(np.ceil(start - 1e-9)) - 1, 0), steps - 1)
    return shifted, controls[:, applied_index].copy()


def braking_plan(
    robots: RobotStates,
    config: MpcConfig,
    *,
    status: PlanStatus,
    reason: str,
    s_min: float = 0.0,
    s_bound: float | None = None,
    g: GroupParams | None = None,
    mode: str = "transit",
    timings: PlanTimings | None = None,
    min_clearance: float = math.inf,
) -> Plan:
    """A plan that brings every robot to rest at ``config.braking_accel`` and then holds.

    Pure function of its inputs; it respects the acceleration, speed and turn-rate limits (the
    speed only falls, the heading is held). The service uses it for stale input too.

    Parameters
    ----------
    robots : RobotStates
        Current states.
    config : MpcConfig
        Limits, horizon and step.
    status : PlanStatus
        A ``FALLBACK_*`` status saying why.
    reason : str
        Human-readable reason.
    s_min, s_bound : float
        The caller's and the enforced invisibility bound (``s_bound`` defaults to ``s_min``).
    g : GroupParams, optional
        Caps to publish; default the invisible caps of ``s_bound``
        (:func:`sinav.mpc.caps.invisible_caps`, cached).
    mode : str
        Mode that was requested.
    timings : PlanTimings, optional
        Timings to report.
    min_clearance : float
        Clearance to report [m].
    """
    if not isinstance(status, PlanStatus) or not status.is_fallback:
        raise ProblemShapeError(f"braking_plan needs a FALLBACK_* status; got {status!r}")
    if not isinstance(robots, RobotStates):
        raise ProblemShapeError(f"braking_plan needs RobotStates; got {type(robots).__name__}")
    s_min = float(s_min)
    s_bound = s_min if s_bound is None else float(s_bound)
    if g is None:
        from sinav.mpc.caps import invisible_caps  # noqa: PLC0415 - caps imports this module

        caps = invisible_caps(
            min(max(s_bound, 0.0), 1.0),
            neighbor_dist=config.nominal_caps.neighbor_dist,
            speed=config.max_speed,
        )
        g = GroupParams.from_array(caps)
    steps, dt, decel = config.horizon, config.dt, config.braking_accel
    count = robots.count
    positions = np.empty((count, steps + 1, 2))
    velocities = np.empty((count, steps + 1, 2))
    controls = np.zeros((count, steps, 2))
    assert robots.headings is not None  # RobotStates.__post_init__ fills it
    headings = np.repeat(robots.headings[:, None], steps + 1, axis=1)
    if config.model is RobotModel.UNICYCLE:
        speed = robots.forward_speeds.copy()
        direction = np.stack([np.cos(robots.headings), np.sin(robots.headings)], axis=1)
    else:
        speed = robots.speeds.copy()
        safe = np.where(speed > 0.0, speed, 1.0)
        direction = robots.velocities / safe[:, None]
    positions[:, 0] = robots.positions
    velocities[:, 0] = speed[:, None] * direction
    for k in range(steps):
        accel = np.minimum(decel, speed / dt)
        new_speed = speed - accel * dt
        positions[:, k + 1] = positions[:, k] + 0.5 * dt * (speed + new_speed)[:, None] * direction
        velocities[:, k + 1] = new_speed[:, None] * direction
        if config.model is RobotModel.UNICYCLE:
            controls[:, k, 0] = -accel
        else:
            controls[:, k] = -accel[:, None] * direction
        speed = new_speed
    first = velocities[:, 1]
    twist = np.stack([np.hypot(first[:, 0], first[:, 1]), np.zeros(count)], axis=1)
    return Plan(
        status=status,
        reason=str(reason),
        mode=mode,
        solver="braking",
        model=config.model,
        stamp=robots.stamp,
        dt=dt,
        positions=positions,
        velocities=velocities,
        headings=headings,
        controls=controls,
        velocity_commands=first,
        twist_commands=twist,
        g=g,
        s=float(edm.invisibility(g.as_array())),
        s_min=s_min,
        s_bound=s_bound,
        min_clearance=min_clearance,
        timings=timings if timings is not None else PlanTimings(),
    )
