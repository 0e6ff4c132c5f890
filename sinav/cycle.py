"""The planning cycle shared by the Zenoh service and the offline replay (no I/O, no Zenoh).

One call of :func:`plan_cycle` is one cycle of DESIGN.md's data flow::

    tracks -> prediction (means + covariances) -> edm / mpc (QP, warm-started) -> plan

It first checks the inputs' ages (stale pedestrians or robot state give a braking plan with
status ``FALLBACK_STALE_INPUT`` and a reason), then predicts the crowd over the planner's
horizon and calls :meth:`mpc.Planner.plan`. :func:`pedestrian_groups` is the surveillance
output (groups of pedestrians with their features E and invisibility s); it is separate so the
service can publish commands first and describe the crowd afterwards.

Time base
---------
``stamp`` and every input stamp are seconds in the time base of the input messages (the
pedestrian tracker's clock). The *age* of an input is ``stamp - input stamp`` unless the caller
passes ages explicitly (the service does: it judges staleness by local receive time, see
:mod:`sinav.service.node`).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from sinav import edm, validation
from sinav.errors import TaskError
from sinav.mpc import Plan, Planner, PlanStatus, RobotStates, braking_plan
from sinav.mpc.inputs import goal_paths
from sinav.mpc.types import MODES
from sinav.prediction import PredictedCrowd, TrackBank

__all__ = [
    "CycleConfig",
    "CycleOutput",
    "CycleTimings",
    "PedestrianGroup",
    "Task",
    "pedestrian_groups",
    "plan_cycle",
    "predict_crowd",
    "robot_agents",
]


def _finite_number(owner: str, value: object, *, low: float | None = None) -> float:
    return validation.number(owner, value, low=low, error=TaskError)


def _polygons(owner: str, value: object, min_rows: int) -> tuple[np.ndarray, ...]:
    return validation.polygons(owner, value, min_rows=min_rows, error=TaskError)


@dataclass(frozen=True, slots=True, kw_only=True)
class Task:
    """What the team is asked to do; changes only between cycles.

    Attributes
    ----------
    goals : tuple of (ndarray or None)
        Per robot (in the order of the :class:`mpc.RobotStates`) a goal path ``(K_i, 2)``
        [m, world frame] (a goal point is a path of one point), or None to hold position.
        A team larger than ``goals`` holds position with the robots that have none. The same
        forms as the ``goals`` of :meth:`mpc.Planner.plan` (:func:`sinav.validation.goals`).
    s_min : float
        Lower bound on the team's social invisibility, in [0, 1].
    mode : str
        ``"transit"``, ``"surveillance"`` or ``"intervention"``.
    zones : tuple of ndarray
        Restricted-zone polygons ``(K, 2)``, K >= 3 [m]; intervention needs at least one.
    obstacles : tuple of ndarray
        Obstacle polygons or segment chains ``(K >= 2, 2)`` [m].
    targets : tuple of ndarray
        Surveillance targets, points ``(1, 2)`` or polygons ``(K, 2)`` [m].
    """

    goals: tuple[np.ndarray | None, ...] = ()
    s_min: float = 0.6
    mode: str = "transit"
    zones: tuple[np.ndarray, ...] = ()
    obstacles: tuple[np.ndarray, ...] = ()
    targets: tuple[np.ndarray, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(
            self, "goals", validation.goals("Task.goals", self.goals, error=TaskError)
        )
        s_min = _finite_number("Task.s_min", self.s_min)
        if not 0.0 <= s_min <= 1.0:
            raise TaskError(f"Task.s_min must lie in [0, 1]; got {s_min}")
        object.__setattr__(self, "s_min", s_min)
        if self.mode not in MODES:
            raise TaskError(f"Task.mode must be one of {list(MODES)}; got {self.mode!r}")
        object.__setattr__(self, "zones", _polygons("Task.zones", self.zones, 3))
        object.__setattr__(self, "obstacles", _polygons("Task.obstacles", self.obstacles, 2))
        object.__setattr__(self, "targets", _polygons("Task.targets", self.targets, 1))
        if self.mode == "intervention" and not self.zones:
            raise TaskError("Task.mode 'intervention' needs at least one zone in Task.zones")

    def goal_paths(self, robots: RobotStates) -> tuple[np.ndarray, ...]:
        """Per robot a goal path; robots without a goal hold their current position."""
        return goal_paths(self.goals, robots)


@dataclass(frozen=True, slots=True, kw_only=True)
class CycleConfig:
    """Watchdog limits and crowd-description settings of one cycle.

    Attributes
    ----------
    max_track_age : float
        Pedestrian input older than this is stale [s], > 0.
    max_robot_age : float
        Robot state older than this is stale [s], > 0.
    include_tentative : bool
        Also plan around tracks not yet confirmed by the track bank.
    group_distance : float
        :func:`edm.group_pedestrians` ``max_distance`` [m].
    group_velocity_difference : float
        :func:`edm.group_pedestrians` ``max_velocity_difference`` [m/s].
    min_group_size : int
        Smallest group reported by :func:`pedestrian_groups` (1 reports every pedestrian).
    max_groups : int
        At most this many groups are described per cycle (the largest first), >= 0.
    """

    max_track_age: float = 0.5
    max_robot_age: float = 0.5
    include_tentative: bool = False
    group_distance: float = 2.0
    group_velocity_difference: float = 0.5
    min_group_size: int = 2
    max_groups: int = 32

    def __post_init__(self) -> None:
        for name, strict in (
            ("max_track_age", True),
            ("max_robot_age", True),
            ("group_distance", False),
            ("group_velocity_difference", False),
        ):
            where = f"CycleConfig.{name}"
            value = validation.number(
                where, getattr(self, name), low=0.0, strict=strict, error=TaskError
            )
            object.__setattr__(self, name, value)
        for name, low in (("min_group_size", 1), ("max_groups", 0)):
            where = f"CycleConfig.{name}"
            value = validation.integer(where, getattr(self, name), low=low, error=TaskError)
            object.__setattr__(self, name, value)
        object.__setattr__(self, "include_tentative", bool(self.include_tentative))


@dataclass(frozen=True, slots=True, kw_only=True)
class CycleTimings:
    """Wall-clock timings of one cycle [ms]."""

    prediction_ms: float = 0.0
    planning_ms: float = 0.0
    total_ms: float = 0.0


@dataclass(frozen=True, slots=True, kw_only=True)
class PedestrianGroup:
    """One motion group of pedestrians with the entitativity it shows (surveillance output).

    Attributes
    ----------
    label : int
        Group label within this cycle (not stable across cycles).
    ids : ndarray, shape (n,), int64
        Track ids of the members.
    centroid : ndarray, shape (2,)
        Mean member position [m].
    velocity : ndarray, shape (2,)
        Mean member velocity [m/s].
    params : edm.GroupParams
        Estimated group parameters (clipped into the study box).
    features : ndarray, shape (4,)
        E = (Friendliness, Creepiness, Comfort, Unnerving) of ``params``.
    invisibility : float
        s of ``params`` in [0, 1] (1 = least entitative).
    """

    label: int
    ids: np.ndarray
    centroid: np.ndarray
    velocity: np.ndarray
    params: edm.GroupParams
    features: np.ndarray
    invisibility: float

    @property
    def size(self) -> int:
        """Number of members."""
        return int(self.ids.shape[0])


@dataclass(frozen=True, slots=True, kw_only=True)
class CycleOutput:
    """Everything one cycle produced.

    Attributes
    ----------
    plan : mpc.Plan
        The checked plan (a braking plan when ``plan.status.is_fallback``).
    crowd : PredictedCrowd
        The prediction the plan was made on (empty when the input was stale).
    stale : bool
        True when the watchdog braked because an input was too old or missing.
    reason : str
        Why the plan is a fallback ("" for a solved plan).
    track_age, robot_age : float
        Ages of the inputs the cycle judged [s] (inf when never received).
    timings : CycleTimings
        Prediction, planning and total time [ms].
    """

    plan: Plan
    crowd: PredictedCrowd
    stale: bool
    reason: str
    track_age: float
    robot_age: float
    timings: CycleTimings = field(default_factory=CycleTimings)

    @property
    def status(self) -> PlanStatus:
        """The plan's status."""
        return self.plan.status


def robot_agents(
    previous: Plan | None, robots: RobotStates, *, stamp: float, horizon: int, dt: float
) -> np.ndarray:
    """Where the robots will be over the prediction grid, for a predictor whose people react.

    The previous plan shifted to ``stamp`` (:meth:`mpc.Plan.shifted`) when it is for the same
    team on the same grid; otherwise the robots' current velocities held. Returns world
    positions [m], shape (M, horizon + 1, 2), ``[:, k]`` at ``stamp + k dt``.
    """
    if (
        previous is not None
        and previous.robot_count == robots.count
        and previous.horizon == horizon
        and math.isclose(previous.dt, dt)
        and stamp >= previous.stamp
    ):
        planned = previous.shifted(stamp - previous.stamp).positions
        # anchored at the measured positions: the prediction starts where the robots are
        anchored: np.ndarray = planned + (robots.positions[:, None] - planned[:, :1])
        return anchored
    lead = stamp - robots.stamp
    steps = dt * np.arange(horizon + 1)[None, :, None]
    held: np.ndarray = robots.positions[:, None] + (lead + steps) * robots.velocities[:, None]
    return held


def predict_crowd(
    source: TrackBank | PredictedCrowd,
    *,
    stamp: float,
    horizon: int,
    dt: float,
    include_tentative: bool = False,
    agents: np.ndarray | None = None,
    agent_radius: float = 0.3,
    obstacles: tuple[np.ndarray, ...] = (),
) -> PredictedCrowd:
    """The crowd predicted from ``stamp`` over ``horizon`` steps of ``dt``.

    A :class:`prediction.TrackBank` is propagated to ``stamp`` (never before its own stamp);
    its interaction model (``PredictionConfig(model="interaction")``) lets the people avoid
    ``agents`` (shape (A, horizon + 1, 2), see :func:`robot_agents`) and ``obstacles``, the
    Kalman model ignores both. A :class:`prediction.PredictedCrowd` is used as it is when it
    matches ``horizon`` and ``dt``, else it is extrapolated at constant velocity (its
    covariances are dropped).
    """
    if isinstance(source, TrackBank):
        start = stamp if source.stamp is None else max(stamp, source.stamp)
        if source.config.model != "interaction":
            return source.predict(horizon, dt, stamp=start, include_tentative=include_tentative)
        return source.predict(
            horizon,
            dt,
            stamp=start,
            include_tentative=include_tentative,
            agents=agents,
            agent_radius=agent_radius,
            obstacles=obstacles or None,
        )
    if isinstance(source, PredictedCrowd):
        if source.horizon == horizon and math.isclose(source.dt, dt):
            return source
        lead = max(stamp - source.stamp, 0.0)
        return PredictedCrowd.constant_velocity(
            positions=source.positions + lead * source.velocities,
            velocities=source.velocities,
            horizon=horizon,
            dt=dt,
            stamp=source.stamp + lead,
            ids=source.ids,
        )
    raise TaskError(
        f"the crowd source must be a prediction.TrackBank or PredictedCrowd; "
        f"got {type(source).__name__}"
    )


def _source_stamp(source: TrackBank | PredictedCrowd) -> float | None:
    return source.stamp if isinstance(source, (TrackBank, PredictedCrowd)) else None


def plan_cycle(
    planner: Planner,
    source: TrackBank | PredictedCrowd,
    robots: RobotStates | None,
    task: Task,
    *,
    stamp: float,
    config: CycleConfig | None = None,
    track_age: float | None = None,
    robot_age: float | None = None,
    started: float | None = None,
) -> CycleOutput:
    """Run one planning cycle: watchdog, prediction, plan.

    Parameters
    ----------
    planner : mpc.Planner
        Keeps the solver and the previous plan (warm start) between cycles.
    source : prediction.TrackBank or PredictedCrowd
        Where the crowd comes from.
    robots : mpc.RobotStates or None
        Current team state; None when no state was ever received (the cycle then returns a
        zero-velocity braking plan for ``planner.robot_count`` robots, or raises
        :class:`TaskError` if that is unknown).
    task : Task
        Goals, bound, mode, zones, obstacles, targets.
    stamp : float
        Time of this cycle in the inputs' time base [s]; the crowd is predicted from it.
    config : CycleConfig, optional
        Watchdog limits (default :class:`CycleConfig()`).
    track_age, robot_age : float, optional
        Ages of the newest pedestrian input and robot state [s]; by default
        ``stamp - source.stamp`` and ``stamp - robots.stamp``; inf means never received.
    started : float, optional
        ``time.perf_counter()`` when the caller's cycle began (default: this call). The
        planner's ``MpcConfig.time_limit_s`` counts from it, so the caller's own work before
        the call (reading inputs, a late start) is inside the limit (see
        :meth:`mpc.Planner.plan`). The timings count from this call.

    Returns
    -------
    CycleOutput
        Never raises for stale input or numerical trouble; bad ``task`` or mismatched shapes
        raise the :class:`ValueError` subclasses of :mod:`mpc` and :mod:`service`.
    """
    began = time.perf_counter()
    started = began if started is None else float(started)
    config = CycleConfig() if config is None else config
    horizon, dt = planner.config.horizon, planner.config.dt
    if track_age is None:
        source_stamp = _source_stamp(source)
        track_age = math.inf if source_stamp is None else stamp - source_stamp
    if robot_age is None:
        robot_age = math.inf if robots is None else stamp - robots.stamp
    track_age, robot_age = float(track_age), float(robot_age)
    reasons = []
    if robots is None:
        reasons.append("no robot state received")
    elif not robot_age <= config.max_robot_age:
        reasons.append(f"robot state is {robot_age:.3f} s old (limit {config.max_robot_age:.3f} s)")
    if math.isinf(track_age):
        reasons.append("no pedestrian tracks received")
    elif not track_age <= config.max_track_age:
        reasons.append(
            f"pedestrian tracks are {track_age:.3f} s old (limit {config.max_track_age:.3f} s)"
        )
    if reasons:
        if robots is None:
            if planner.robot_count is None:
                raise TaskError("no robot state and the planner's robot_count is unknown")
            robots = RobotStates(
                positions=np.zeros((planner.robot_count, 2)),
                velocities=np.zeros((planner.robot_count, 2)),
                stamp=stamp,
            )
        reason = "; ".join(reasons)
        plan = braking_plan(
            robots,
            planner.config,
            status=PlanStatus.FALLBACK_STALE_INPUT,
            reason=reason,
            s_min=task.s_min,
            mode=task.mode,
        )
        planner.reset()  # the previous plan no longer describes where the robots are going
        total = (time.perf_counter() - began) * 1e3
        return CycleOutput(
            plan=plan,
            crowd=PredictedCrowd.empty(horizon=horizon, dt=dt, stamp=stamp),
            stale=True,
            reason=reason,
            track_age=track_age,
            robot_age=robot_age,
            timings=CycleTimings(total_ms=total),
        )
    assert robots is not None  # a missing state is a reason: the cycle returned above
    agents = None
    if isinstance(source, TrackBank) and source.config.model == "interaction":
        agents = robot_agents(planner.last_plan, robots, stamp=stamp, horizon=horizon, dt=dt)
    crowd = predict_crowd(
        source,
        stamp=stamp,
        horizon=horizon,
        dt=dt,
        include_tentative=config.include_tentative,
        agents=agents,
        agent_radius=planner.config.robot_radius,
        obstacles=tuple(task.obstacles),
    )
    predicted = time.perf_counter()
    plan = planner.plan(
        robots,
        crowd,
        task.goal_paths(robots),
        s_min=task.s_min,
        mode=task.mode,
        zones=task.zones,
        obstacles=task.obstacles,
        targets=task.targets,
        started=started,
    )
    planned = time.perf_counter()
    return CycleOutput(
        plan=plan,
        crowd=crowd,
        stale=False,
        reason=plan.reason if plan.status.is_fallback else "",
        track_age=track_age,
        robot_age=robot_age,
        timings=CycleTimings(
            prediction_ms=(predicted - began) * 1e3,
            planning_ms=(planned - predicted) * 1e3,
            total_ms=(planned - began) * 1e3,
        ),
    )


def pedestrian_groups(
    crowd: PredictedCrowd,
    config: CycleConfig | None = None,
    *,
    history: edm.MotionHistory | None = None,
    grouping: edm.GroupingConfig | None = None,
) -> tuple[PedestrianGroup, ...]:
    """Group the crowd by motion and describe each group's entitativity (surveillance output).

    With ``history`` (recent samples of the crowd whose newest is this crowd, see
    :class:`edm.MotionHistory`), groups come from :func:`edm.group_motion` over
    ``grouping.window`` (defaults: :class:`edm.GroupingConfig`, validated against annotated
    groups by ``sinav groups-eval``); without it, from :func:`edm.group_pedestrians` on the
    current estimates alone (``config.group_distance``, ``config.group_velocity_difference``).
    Each group's parameters come from :func:`edm.realised_params` on that instant, the same
    definition the planner's check and the benchmark use, with a walking group's declared
    reaction radius and personal space at the study's defaults (ND 5 m, R 0.7 m: people, not a
    planner, so nothing declares them), then E and s from the exact model. Groups smaller than
    ``config.min_group_size`` are skipped; at most ``config.max_groups`` are described, the
    largest first (ties by label).
    """
    config = CycleConfig() if config is None else config
    if crowd.count == 0 or config.max_groups == 0:
        return ()
    if history is not None:
        labels = edm.group_motion(history, crowd.ids, grouping)
    else:
        labels = edm.group_pedestrians(
            crowd.positions,
            crowd.velocities,
            max_distance=config.group_distance,
            max_velocity_difference=config.group_velocity_difference,
        )
    sizes = np.bincount(labels)
    order = np.lexsort((np.arange(sizes.shape[0]), -sizes))
    chosen = [int(label) for label in order if sizes[label] >= config.min_group_size]
    groups = []
    for label in chosen[: config.max_groups]:
        members = labels == label
        positions = crowd.positions[members]
        velocities = crowd.velocities[members]
        estimate = edm.realised_params(
            positions[None],
            velocities[None],
            dt=crowd.dt,
            neighbor_dist=float(edm.DEFAULTS[0]),
            radius=float(edm.DEFAULTS[1]),
        )
        g = estimate.params.as_array()
        ids = crowd.ids[members].copy()
        ids.setflags(write=False)
        groups.append(
            PedestrianGroup(
                label=label,
                ids=ids,
                centroid=positions.mean(axis=0),
                velocity=velocities.mean(axis=0),
                params=estimate.params,
                features=edm.features(g),
                invisibility=float(estimate.invisibility),
            )
        )
    return tuple(groups)
