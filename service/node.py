"""The planner node: Zenoh declarations around :func:`sinav.cycle.plan_cycle`.

Threading and timing
--------------------
Every subscription hands its samples to an :class:`service.inputs.InputRing` (a bounded ring
filled on Zenoh's indirect callback thread, which only stores and counts), so a long solve can
never stall the session and every message is counted, including those overwritten before a
cycle read them. One thread runs the fixed-rate loop: each cycle drains the rings, applies
configuration and goals received since the previous cycle (and answers each on
``<prefix>/ack``), plans, publishes the commands and the plan, then the crowd and the groups
when due and when they fit before the next cycle, then answers queued status / config
queries.

Pedestrian groups
-----------------
The groups (``<prefix>/groups``, the surveillance output) come from :func:`edm.group_motion`
over the last ``[groups] window`` seconds of the predicted crowd, as ``sinav groups-eval``
scored them: every planned cycle offers its crowd to an :class:`edm.MotionHistory`, which
keeps one sample per ``[service] groups_interval`` at most (the grouping's window means are
over these samples), and the groups of a cycle are those of its own crowd over that history.
A crowd stamp a little behind the newest sample (the tracker's latency jitters, and the crowd
is predicted from the last track stamp plus the time since it arrived) is placed just after
it; the history starts afresh when the pedestrians' time base changes (a track-bank reset, or
a crowd stamp more than ``[service] time_jump_tolerance`` behind the newest sample).

Time
----
Staleness is judged by arrival time on the planner's monotonic clock, because robots and
trackers need not share a clock with the planner. Each source (the tracker, each robot's state,
each ROS input) has its own :class:`service.inputs.SourceClock`: a stamp not newer than the
source's last one is rejected as ``out_of_order``, unless it is off by more than
``[service] time_jump_tolerance`` from what the arrival times predict -- then the source's
time base changed (a simulator restart, a clock an hour ahead): the source is reset (the
track bank starts afresh for pedestrians), the jump is counted as ``time_jump`` and logged,
and the message is accepted. The crowd is predicted from ``last track stamp + time since it
arrived``, i.e. in the tracker's time base.

While an input is stale the node brakes without calling the solver: the commands ramp the
velocity down from the robot's reported velocity (or, if the robot state itself is stale, from
the last command) at ``MpcConfig.braking_accel`` per second of wall time, the plan published is
the braking plan, and its reason names the cause (never received, too old, or the last
messages rejected and why). Such a cycle costs well under a millisecond.
"""

from __future__ import annotations

import collections
import dataclasses
import gc
import logging
import math
import os
import signal
import threading
import time
from collections.abc import Callable
from functools import lru_cache
from importlib.metadata import PackageNotFoundError, version
from typing import Any

import numpy as np
import zenoh

from sinav import edm
from sinav.cycle import CycleOutput, CycleTimings, Task, pedestrian_groups, plan_cycle
from sinav.mpc import MpcConfig, Plan, Planner, PlanStatus, RobotModel, RobotStates, braking_plan
from sinav.prediction import (
    DetectionFrame,
    FrameError,
    FrameRejectedError,
    PredictedCrowd,
    TrackBank,
    TrackFrame,
)
from sinav.service import codec, ros2
from sinav.service.config import ServiceConfig
from sinav.service.errors import MessageError, ServiceError
from sinav.service.inputs import Arrival, InputRing, SourceClock, StampVerdict
from sinav.service.keys import Keys
from sinav.service.zenoh_config import check_endpoints, planner_session_config
from sinav.validation import finite_or_none

__all__ = ["Counters", "PlannerNode", "main", "run"]

log = logging.getLogger(__name__)

#: Sources that feed the track bank (a time jump in any of them starts the bank afresh).
_PEDESTRIAN_SOURCES = ("tracks", "detections", "ros_detections", "ros_people")
#: [s] a crowd stamped at or before the newest history sample is added this much after it.
_JITTER_STEP = 1e-6


def _versions() -> dict[str, str]:
    found = {}
    for name in (
        "sinav",
        "eclipse-zenoh",
        "numpy",
        "scipy",
        "osqp",
        "casadi",
        "filterpy",
        "msgspec",
        "rosbags",
    ):
        try:
            found[name] = version(name)
        except PackageNotFoundError:
            found[name] = "not installed"
    return found


class Counters:
    """Counts and recent errors of a running node (what the status queryable reports).

    Per channel: ``received`` counts every sample that arrived; each ends ``accepted``,
    ``rejected`` (by reason) or ``overwritten`` (replaced in its ring by a newer sample before
    a cycle read it). ``time_jumps`` counts resets per source.
    """

    def __init__(self, *, errors: int = 20, window: int = 1000) -> None:
        self.received: collections.Counter[str] = collections.Counter()
        self.accepted: collections.Counter[str] = collections.Counter()
        self.overwritten: collections.Counter[str] = collections.Counter()
        self.rejected: dict[str, collections.Counter[str]] = collections.defaultdict(
            collections.Counter
        )
        self.time_jumps: collections.Counter[str] = collections.Counter()
        self.published: collections.Counter[str] = collections.Counter()
        self.statuses: collections.Counter[str] = collections.Counter()
        self.cycles = 0
        self.deadline_misses = 0
        self.skipped_cycles = 0
        self.stale_cycles = 0
        self.cycle_errors = 0
        self.config_changes = 0
        self.solver_budget_ms = 0.0
        self.solver_budget_changes = 0
        self.errors: collections.deque[dict[str, Any]] = collections.deque(maxlen=errors)
        self.cycle_ms: collections.deque[float] = collections.deque(maxlen=window)
        self.stage_ms: dict[str, collections.deque[float]] = {
            stage: collections.deque(maxlen=window)
            for stage in ("inputs", "plan", "publish", "crowd", "groups", "queries")
        }
        self.deferred: collections.Counter[str] = collections.Counter()
        # where the time of the latest late cycles went [ms], to tell load from a slow stage
        self.late_cycles: collections.deque[dict[str, Any]] = collections.deque(maxlen=errors)

    def reject(self, channel: str, reason: str, message: str) -> None:
        """Count a dropped message and remember why."""
        self.rejected[channel][reason] += 1
        self.errors.append(
            {"time": time.time(), "channel": channel, "reason": reason, "message": message[:300]}
        )

    @property
    def rejected_total(self) -> int:
        """Number of dropped messages over every channel."""
        return sum(sum(c.values()) for c in self.rejected.values())

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready counters."""
        times = np.array(self.cycle_ms) if self.cycle_ms else np.zeros(1)
        return {
            "cycles": self.cycles,
            "deadline_misses": self.deadline_misses,
            "skipped_cycles": self.skipped_cycles,
            "stale_cycles": self.stale_cycles,
            "cycle_errors": self.cycle_errors,
            "config_changes": self.config_changes,
            "solver_budget_ms": self.solver_budget_ms,
            "solver_budget_changes": self.solver_budget_changes,
            "received": dict(self.received),
            "accepted": dict(self.accepted),
            "overwritten": dict(self.overwritten),
            "rejected": {k: dict(v) for k, v in self.rejected.items()},
            "rejected_total": self.rejected_total,
            "time_jumps": dict(self.time_jumps),
            "published": dict(self.published),
            "deferred": dict(self.deferred),
            "statuses": dict(self.statuses),
            "cycle_ms": {
                "p50": float(np.percentile(times, 50)),
                "p99": float(np.percentile(times, 99)),
                "max": float(times.max()),
                "window": len(self.cycle_ms),
            },
            "stage_ms": {
                stage: {
                    "p50": float(np.percentile(values, 50)) if values else None,
                    "p99": float(np.percentile(values, 99)) if values else None,
                }
                for stage, values in self.stage_ms.items()
            },
            "last_errors": list(self.errors),
            "last_late_cycles": list(self.late_cycles),
        }


def _restamped(record: Any, **fields: Any) -> Any:
    """A copy of a validated frozen record with only ``fields`` (a stamp, a reason) replaced.

    ``dataclasses.replace`` would validate every array again; the idle cycle re-stamps the
    same braking plan and empty crowd 20 times a second, and only numbers it made change.
    """
    copy = object.__new__(type(record))
    for field in dataclasses.fields(record):
        object.__setattr__(copy, field.name, fields.get(field.name, getattr(record, field.name)))
    return copy


@dataclasses.dataclass(slots=True)
class _Source:
    """What the node knows of one input source: its clock and its recent rejections."""

    clock: SourceClock
    received: float = -math.inf  # monotonic arrival of the last accepted message [s]
    rejected_since: int = 0  # messages rejected since the last accepted one
    last_rejection: str = ""

    def describe(self) -> str:
        """Why nothing was accepted lately, for a stale reason ("" if nothing was rejected)."""
        if not self.rejected_since:
            return ""
        return f"; its last {self.rejected_since} message(s) were rejected: {self.last_rejection}"


@dataclasses.dataclass(slots=True)
class _RobotInput:
    sample: codec.RobotSample | None = None
    received: float = -math.inf  # monotonic [s]
    command: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(2))
    heading: float = 0.0
    version: int = 0  # accepted states so far (a new state changes the braking plan)


@lru_cache(maxsize=64)
def _caps(s_bound: float) -> edm.GroupParams:
    """The caps of a braking plan: a pure function of s, computed once per value."""
    return edm.caps_for(min(max(s_bound, 0.0), 1.0))


class PlannerNode:
    """Declares the service's Zenoh entities on ``session`` and runs cycles with :meth:`step`.

    Parameters
    ----------
    config : ServiceConfig
        Validated configuration.
    session : zenoh.Session
        An open session; the node never closes it (the caller's context manager does).
    clock : callable
        Monotonic clock [s] (tests may pass their own).
    """

    def __init__(
        self,
        config: ServiceConfig,
        session: zenoh.Session,
        *,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.config = config
        self.session = session
        self.clock = clock
        service = config.service
        self.keys = Keys(service.prefix, service.robots)
        self.robots = service.robots
        self.limits = codec.Limits(
            max_bytes=config.zenoh.max_message_bytes,
            max_pedestrians=service.max_pedestrians,
            max_path_points=service.max_path_points,
            max_polygons=service.max_polygons,
        )
        self.counters = Counters(errors=service.status_errors)
        self.task: Task = config.task
        self.mpc_config = self._with_deadline(config.mpc)
        self._budget_cap = self.mpc_config.time_limit_s
        self._overheads: collections.deque[float] = collections.deque(maxlen=200)
        self._planned_since_tuning = 0
        self.planner = Planner(self.mpc_config, robot_count=len(self.robots))
        self.counters.solver_budget_ms = self.mpc_config.time_limit_s * 1e3
        self.bank = TrackBank(config.prediction)
        self.started = time.time()
        self.state = "starting"
        self.last_output: CycleOutput | None = None
        self._track_received = -math.inf
        self._inputs = {robot: _RobotInput() for robot in self.robots}
        self._sources: dict[str, _Source] = {}
        self._seq = 0
        self._ros_seq = 0
        self._stopped = False
        self.commands_published_at = -math.inf  # monotonic time of the latest commands [s]
        self.planned_at = -math.inf  # monotonic time the latest planning ended [s]
        self._due = {"crowd": False, "groups": False}
        self.group_history = edm.MotionHistory.empty()
        self._sampled: PredictedCrowd | None = None  # the crowd of the newest history sample
        # recent costs of the outputs that follow the commands [s]
        self._extra_costs: dict[str, collections.deque[float]] = {
            name: collections.deque(maxlen=20) for name in ("crowd", "groups")
        }
        self._stale_cache: tuple[tuple, Plan] | None = None
        self._empty_crowd: PredictedCrowd | None = None  # re-stamped by every stale cycle
        self._rings: dict[str, InputRing] = {}
        self._subscribers: list[Any] = []
        keys = self.keys
        self._subscribe("tracks", keys.tracks, 4)
        self._subscribe("detections", keys.detections, 4)
        for robot in self.robots:
            self._subscribe(f"state/{robot}", keys.state(robot), 1)
        self._subscribe("goal", keys.any_goal, 4 * len(self.robots))
        self._subscribe("config", keys.config, 8)
        self._config_queries = session.declare_queryable(keys.config, zenoh.handlers.RingChannel(8))
        self._status_queries = session.declare_queryable(keys.status, zenoh.handlers.RingChannel(8))
        json = zenoh.Encoding.APPLICATION_JSON
        self._commands = {
            robot: session.declare_publisher(
                keys.command(robot),
                encoding=json,
                congestion_control=zenoh.CongestionControl.DROP,
                priority=zenoh.Priority.REAL_TIME,
                express=True,
            )
            for robot in self.robots
        }
        self._plan = session.declare_publisher(keys.plan, encoding=json)
        self._crowd = session.declare_publisher(keys.crowd, encoding=json)
        self._groups = session.declare_publisher(keys.groups, encoding=json)
        self._ack = session.declare_publisher(keys.ack, encoding=json)
        self._ros_out: dict[tuple[str, str | None], tuple[Any, bytes]] = {}
        self._ros_tokens: list[Any] = []
        if config.ros.enabled:
            self._declare_ros()
        self.scheduling = "normal scheduling"  # set by run() after apply_priority
        self._warm_up()
        self._token = session.liveliness().declare_token(keys.alive)
        self.state = "running"

    # ------------------------------------------------------------------ setup helpers
    def _with_deadline(self, mpc_config: MpcConfig) -> MpcConfig:
        """Planning gets at most 80 % of the cycle deadline to start with.

        ``time_limit_s`` counts from the cycle's scheduled start and bounds reading the inputs
        and the whole :func:`sinav.cycle.plan_cycle` (prediction, building, solving, checking,
        rescue); the rest of the deadline is for publishing the commands
        (:meth:`_tune_solver_budget` then fits it to what that takes).
        """
        budget = 0.8 * self.config.service.deadline
        if mpc_config.time_limit_s == 0.0 or mpc_config.time_limit_s > budget:
            return dataclasses.replace(mpc_config, time_limit_s=budget)
        return mpc_config

    def _subscribe(self, channel: str, key: str, capacity: int) -> None:
        ring = InputRing(capacity, clock=self.clock)
        self._rings[channel] = ring
        handler = zenoh.handlers.Callback(ring)
        self._subscribers.append(self.session.declare_subscriber(key, handler))

    def _source(self, name: str) -> _Source:
        source = self._sources.get(name)
        if source is None:
            source = self._sources[name] = _Source(
                SourceClock(self.config.service.time_jump_tolerance)
            )
        return source

    def _warm_up(self) -> None:
        """Pay one-time costs (caps, first braking plan, encoders) before the first cycle."""
        robots = self._placeholder_states(0.0)
        plan = self._braking(robots, "warm-up")
        codec.encode_plan(plan, robots=self.robots, seq=0)
        if self.config.ros.enabled:  # rosbags builds each type's serializer on first use
            distro = self.config.ros.distro
            self._encode_cmd_vel(0.0, 0.0, 0.0, 0.0)
            ros2.encode_path(
                plan.positions[0], plan.headings[0], stamp=0.0, dt=1.0, frame_id="", distro=distro
            )
            empty = np.zeros((0, 2))
            ros2.encode_markers(
                pedestrians=empty,
                predictions=np.zeros((0, 2, 2)),
                plans=[plan.positions[0]],
                stamp=0.0,
                frame_id="",
                lifetime=1.0,
                distro=distro,
            )

    def _declare_ros(self) -> None:
        settings = self.config.ros
        zid = str(self.session.zid())
        liveliness = self.session.liveliness()
        self._ros_tokens.append(
            liveliness.declare_token(
                ros2.node_token(settings.domain_id, zid, 0, settings.node_name, settings.namespace)
            )
        )
        cdr = zenoh.Encoding.APPLICATION_CDR
        for entity, endpoint in enumerate(ros2.planner_topics(settings, self.robots), start=1):
            token = ros2.endpoint_token(
                endpoint.topic,
                kind=endpoint.kind,
                zid=zid,
                node_id=0,
                entity_id=entity,
                node_name=settings.node_name,
                namespace=settings.namespace,
            )
            self._ros_tokens.append(liveliness.declare_token(token))
            if endpoint.kind == ros2.PUBLISHER:
                publisher = self.session.declare_publisher(endpoint.topic.key, encoding=cdr)
                self._ros_out[(endpoint.role, endpoint.robot)] = (publisher, ros2.gid_for(token))
            else:
                channel = f"ros_{endpoint.role}" + (f"/{endpoint.robot}" if endpoint.robot else "")
                self._subscribe(channel, endpoint.topic.key, 1 if endpoint.role == "odom" else 2)

    # ------------------------------------------------------------------ inputs
    def _drain(self, channel: str) -> list[Arrival]:
        """The samples of ``channel`` since the last cycle (counted; DELETEs rejected)."""
        arrivals, arrived, overwritten = self._rings[channel].drain()
        name = channel.split("/")[0]
        if arrived:
            self.counters.received[name] += arrived
        if overwritten:
            self.counters.overwritten[name] += overwritten
        kept = []
        for arrival in arrivals:
            if arrival.sample.kind != zenoh.SampleKind.PUT:
                self.counters.reject(name, "decode", "DELETE samples are not accepted")
            else:
                kept.append(arrival)
        return kept

    def _reject(
        self, channel: str, source: str | None, error: MessageError, prefix: str = ""
    ) -> None:
        self.counters.reject(channel, error.reason, f"{prefix}{error}")
        if source is not None:
            entry = self._source(source)
            entry.rejected_since += 1
            entry.last_rejection = f"{error.reason}: {prefix}{error}"[:200]

    def _stamp_ok(self, channel: str, source: str, stamp: float, received: float) -> bool:
        """Judge ``stamp`` of ``source``; count and log a time jump, reject out-of-order."""
        entry = self._source(source)
        verdict = entry.clock.judge(stamp, received)
        if verdict is StampVerdict.OUT_OF_ORDER:
            self._reject(
                channel,
                source,
                MessageError(
                    f"{source}: stamp {stamp:.6f} is not newer than {entry.clock.stamp:.6f}",
                    reason="out_of_order",
                ),
            )
            return False
        if verdict is StampVerdict.TIME_JUMP:
            offset = stamp - (entry.clock.stamp + (received - entry.clock.received))
            self.counters.time_jumps[source] += 1
            log.warning(
                "%s: time base jumped by %+.3f s (tolerance %.3f s); source reset",
                source,
                offset,
                entry.clock.tolerance,
            )
            if source in _PEDESTRIAN_SOURCES:
                self.bank = TrackBank(self.config.prediction)
                self.group_history = edm.MotionHistory.empty()  # ids and stamps start afresh
                self._sampled = None
        return True

    def _accepted(self, channel: str, source: str, stamp: float, received: float) -> None:
        entry = self._source(source)
        entry.clock.accept(stamp, received)
        entry.received = received
        entry.rejected_since = 0
        self.counters.accepted[channel] += 1

    def _update_bank(self, channel: str, source: str, frame: Any, received: float) -> None:
        if not self._stamp_ok(channel, source, frame.stamp, received):
            return
        try:
            self.bank.update(frame)
        except FrameRejectedError as error:
            reason = error.reason.value
            if reason not in codec.REASONS:
                reason = "out_of_order" if reason == "duplicate_stamp" else "invalid"
            self._reject(channel, source, MessageError(str(error), reason=reason))
            return
        self._accepted(channel, source, frame.stamp, received)
        self._track_received = received

    def _drain_pedestrians(self) -> None:
        for channel, decode in (
            ("tracks", codec.decode_tracks),
            ("detections", codec.decode_detections),
        ):
            for arrival in self._drain(channel):
                try:
                    frame = decode(arrival.sample.payload.to_bytes(), self.limits)
                except MessageError as error:
                    self._reject(channel, channel, error)
                    continue
                self._update_bank(channel, channel, frame, arrival.received)
        for channel, decode in (
            ("ros_detections", self._ros_detections),
            ("ros_people", self._ros_people),
        ):
            if channel not in self._rings:
                continue
            for arrival in self._drain(channel):
                try:
                    frame = decode(arrival.sample.payload.to_bytes())
                except MessageError as error:
                    self._reject(channel, channel, error)
                    continue
                self._update_bank(channel, channel, frame, arrival.received)

    def _accept_state(
        self, channel: str, robot: str, sample: codec.RobotSample, received: float
    ) -> None:
        source = f"{channel}/{robot}"
        if not self._stamp_ok(channel, source, sample.stamp, received):
            return
        entry = self._inputs[robot]
        entry.sample = sample
        entry.received = received
        entry.version += 1
        self._accepted(channel, source, sample.stamp, received)

    def _drain_states(self) -> None:
        for robot in self.robots:
            for arrival in self._drain(f"state/{robot}"):
                try:
                    sample = codec.decode_robot_state(
                        arrival.sample.payload.to_bytes(), self.limits
                    )
                except MessageError as error:
                    self._reject("state", f"state/{robot}", error, f"{robot}: ")
                    continue
                self._accept_state("state", robot, sample, arrival.received)
            if f"ros_odom/{robot}" in self._rings:
                for arrival in self._drain(f"ros_odom/{robot}"):
                    try:
                        sample = self._ros_odometry(arrival.sample.payload.to_bytes())
                    except MessageError as error:
                        self._reject("ros_odom", f"ros_odom/{robot}", error, f"{robot}: ")
                        continue
                    self._accept_state("ros_odom", robot, sample, arrival.received)

    # ------------------------------------------------------------------ control (acknowledged)
    def _acknowledge(
        self,
        channel: str,
        request_id: str | None,
        *,
        robot: str | None = None,
        error: MessageError | None = None,
    ) -> None:
        if error is None:
            self.counters.accepted[channel] += 1
        else:
            self.counters.reject(channel, error.reason, f"{robot + ': ' if robot else ''}{error}")
        self._ack.put(
            codec.encode_ack(
                channel="goal" if channel.endswith("goal") or "goal_" in channel else "config",
                request_id=request_id,
                applied=error is None,
                seq=self._seq + 1,
                robot=robot,
                reason="" if error is None else str(error),
            )
        )
        self.counters.published["ack"] += 1

    def _apply_config(self) -> None:
        for arrival in self._drain("config"):
            payload = arrival.sample.payload.to_bytes()
            request_id = codec.request_id_of(payload)
            try:
                update = codec.decode_config(payload, self.limits)
                task = Task(
                    goals=self.task.goals,
                    s_min=self.task.s_min if update.s_min is None else update.s_min,
                    mode=self.task.mode if update.mode is None else update.mode,
                    zones=self.task.zones if update.zones is None else update.zones,
                    obstacles=self.task.obstacles if update.obstacles is None else update.obstacles,
                    targets=self.task.targets if update.targets is None else update.targets,
                )
                weights = update.apply_weights(self.mpc_config.weights)
            except MessageError as error:
                self._acknowledge("config", request_id, error=error)
                continue
            except ValueError as error:  # TaskError, MpcError: well-formed but refused
                self._acknowledge(
                    "config", request_id, error=MessageError(str(error), reason="invalid")
                )
                continue
            self.task = task
            if weights != self.mpc_config.weights:
                self.mpc_config = dataclasses.replace(self.mpc_config, weights=weights)
                self.planner = Planner(self.mpc_config, robot_count=len(self.robots))
            self.counters.config_changes += 1
            self._acknowledge("config", request_id)

    def _set_goal(self, robot: str, path: np.ndarray | None) -> None:
        goals = list(self.task.goals) + [None] * (len(self.robots) - len(self.task.goals))
        goals[self.robots.index(robot)] = path
        self.task = dataclasses.replace(self.task, goals=tuple(goals))

    def _apply_goals(self) -> None:
        prefix_parts = len(self.keys.prefix.split("/"))
        for arrival in self._drain("goal"):
            robot = str(arrival.sample.key_expr).split("/")[prefix_parts + 1]
            payload = arrival.sample.payload.to_bytes()
            request_id = codec.request_id_of(payload)
            if robot not in self.robots:
                error = MessageError(
                    f"unknown robot {robot!r}; the team is {list(self.robots)}",
                    reason="unknown_robot",
                )
                self._acknowledge("goal", request_id, robot=robot, error=error)
                continue
            try:
                path, request_id = codec.decode_goal(payload, self.limits)
                self._set_goal(robot, path)
            except MessageError as error:
                self._acknowledge("goal", request_id, robot=robot, error=error)
                continue
            except ValueError as error:
                error = MessageError(str(error), reason="invalid")
                self._acknowledge("goal", request_id, robot=robot, error=error)
                continue
            self._acknowledge("goal", request_id, robot=robot)
        for robot in self.robots:
            for role, decode in (
                ("goal_pose", ros2.decode_pose_stamped),
                ("goal_path", ros2.decode_goal_path),
            ):
                channel = f"ros_{role}/{robot}"
                if channel not in self._rings:
                    continue
                for arrival in self._drain(channel):
                    try:
                        points = self._ros_frame_checked(decode, arrival.sample.payload.to_bytes())
                        self._set_goal(robot, codec.goal_path(points, self.limits))
                    except MessageError as error:
                        self._acknowledge(f"ros_{role}", None, robot=robot, error=error)
                        continue
                    self._acknowledge(f"ros_{role}", None, robot=robot)

    # ------------------------------------------------------------------ ROS inputs
    def _ros_decode(self, decode: Callable[..., Any], payload: bytes) -> Any:
        if len(payload) > self.limits.max_bytes:
            raise MessageError(
                f"payload of {len(payload)} bytes exceeds the limit of {self.limits.max_bytes}",
                reason="too_large",
            )
        try:
            return decode(payload, distro=self.config.ros.distro)
        except Exception as error:  # rosbags raises assorted errors on malformed CDR
            raise MessageError(
                f"not valid CDR: {type(error).__name__}: {error}", reason="decode"
            ) from None

    def _check_frame(self, frame_id: str) -> None:
        expected = self.config.ros.frame_id
        if frame_id != expected:
            raise MessageError(
                f"frame_id {frame_id!r} is not the planner's frame {expected!r} (no tf lookup "
                "is made; set [ros] frame_id or publish in that frame)",
                reason="invalid",
            )

    def _finite_stamp(self, stamp: float) -> float:
        if not math.isfinite(stamp):
            raise MessageError(f"stamp must be finite; got {stamp}", reason="non_finite")
        return stamp

    def _ros_frame_checked(self, decode: Callable[..., Any], payload: bytes) -> np.ndarray:
        points, frame_id = self._ros_decode(decode, payload)
        self._check_frame(frame_id)
        return points

    def _ros_odometry(self, payload: bytes) -> codec.RobotSample:
        odometry = self._ros_decode(ros2.decode_odometry, payload)
        self._check_frame(odometry.frame_id)
        values = codec.checked_positions(
            "odom", [odometry.position, odometry.velocity], self.limits
        )
        if not math.isfinite(odometry.heading):
            raise MessageError("odom orientation must be finite", reason="non_finite")
        return codec.RobotSample(
            stamp=self._finite_stamp(odometry.stamp),
            position=values[0],
            velocity=values[1],
            heading=odometry.heading,
        )

    def _ros_detections(self, payload: bytes) -> DetectionFrame:
        stamp, frame_id, positions = self._ros_decode(ros2.decode_pose_array, payload)
        self._check_frame(frame_id)
        positions = codec.checked_positions("detections", positions, self.limits)
        try:
            return DetectionFrame(stamp=self._finite_stamp(stamp), positions=positions)
        except FrameError as error:
            raise MessageError(str(error), reason="invalid") from None

    def _ros_people(self, payload: bytes) -> TrackFrame:
        stamp, frame_id, ids, positions, velocities = self._ros_decode(ros2.decode_people, payload)
        self._check_frame(frame_id)
        positions = codec.checked_positions("people", positions, self.limits)
        velocities = codec.checked_positions("people.velocity", velocities, self.limits)
        try:
            return TrackFrame(
                stamp=self._finite_stamp(stamp),
                ids=ids,
                positions=positions,
                velocities=velocities,
            )
        except FrameError as error:
            raise MessageError(str(error), reason="invalid") from None

    # ------------------------------------------------------------------ the team's state
    def _placeholder_states(self, stamp: float) -> RobotStates:
        count = len(self.robots)
        return RobotStates(
            positions=np.zeros((count, 2)), velocities=np.zeros((count, 2)), stamp=stamp
        )

    def _robot_states(self, now: float, stamp: float) -> tuple[RobotStates | None, float]:
        """Team state and the age of its oldest member [s] (inf if one never reported)."""
        if any(entry.sample is None for entry in self._inputs.values()):
            return None, math.inf
        samples = [entry.sample for entry in self._inputs.values()]
        positions = np.array([s.position for s in samples])
        velocities = np.array([s.velocity for s in samples])
        headings = []
        for entry, sample in zip(self._inputs.values(), samples, strict=True):
            if sample.heading is not None:
                entry.heading = sample.heading
            elif np.hypot(*sample.velocity) > 1e-6:
                entry.heading = math.atan2(sample.velocity[1], sample.velocity[0])
            headings.append(entry.heading)
        age = max(now - entry.received for entry in self._inputs.values())
        return (
            RobotStates(
                positions=positions, velocities=velocities, headings=np.array(headings), stamp=stamp
            ),
            age,
        )

    def _robot_source(self, robot: str) -> _Source | None:
        """The robot's source that told it most recently (JSON state or ROS odometry)."""
        sources = [self._sources.get(f"{c}/{robot}") for c in ("state", "ros_odom")]
        known = [s for s in sources if s is not None]
        return max(known, key=lambda s: s.received) if known else None

    def _stale_reason(self, now: float) -> str:
        """Why the inputs are stale, naming the real cause ("" when they are fresh)."""
        watchdog = self.config.cycle
        reasons = []
        for robot, entry in self._inputs.items():
            source = self._robot_source(robot)
            why = "" if source is None else source.describe()
            if entry.sample is None:
                reasons.append(f"no state of {robot} accepted yet{why}")
            elif now - entry.received > watchdog.max_robot_age:
                reasons.append(
                    f"robot state of {robot} is {now - entry.received:.3f} s old "
                    f"(limit {watchdog.max_robot_age:.3f} s){why}"
                )
        pedestrians = [self._sources.get(name) for name in _PEDESTRIAN_SOURCES]
        why = "".join(s.describe() for s in pedestrians if s is not None)
        if math.isinf(self._track_received):
            reasons.append(f"no pedestrian tracks accepted yet{why}")
        elif now - self._track_received > watchdog.max_track_age:
            reasons.append(
                f"pedestrian tracks are {now - self._track_received:.3f} s old "
                f"(limit {watchdog.max_track_age:.3f} s){why}"
            )
        return "; ".join(reasons)

    # ------------------------------------------------------------------ cycle
    def _cycle_stamp(self, now: float) -> float:
        if self.bank.stamp is not None and math.isfinite(self._track_received):
            return self.bank.stamp + (now - self._track_received)
        stamps = [(e.sample.stamp, e.received) for e in self._inputs.values() if e.sample]
        if stamps:
            stamp, received = max(stamps)
            return stamp + (now - received)
        return 0.0

    def _braking(
        self, robots: RobotStates, reason: str, status: PlanStatus = PlanStatus.FALLBACK_STALE_INPUT
    ) -> Plan:
        s_min = self.task.s_min
        return braking_plan(
            robots,
            self.mpc_config,
            status=status,
            reason=reason,
            s_min=s_min,
            mode=self.task.mode,
            g=_caps(s_min),
        )

    def _stale_plan(self, robots: RobotStates | None, stamp: float, reason: str) -> Plan:
        """The braking plan of a stale cycle; while nothing changed, the last one re-stamped.

        A braking plan is a pure function of the robots' states, the task's bound and mode and
        the planner's limits; with the same inputs only its stamp and reason change (16 us
        instead of 0.6 ms per idle cycle).
        """
        mpc = self.mpc_config
        key = (
            tuple(entry.version for entry in self._inputs.values()),
            self.task.s_min,
            self.task.mode,
            (mpc.model, mpc.horizon, mpc.dt, mpc.braking_accel),
        )
        cached = self._stale_cache
        if cached is not None and cached[0] == key:
            return _restamped(cached[1], stamp=float(stamp), reason=str(reason))
        plan = self._braking(self._placeholder_states(stamp) if robots is None else robots, reason)
        self._stale_cache = (key, plan)
        return plan

    def _stale_output(
        self, robots: RobotStates | None, stamp: float, reason: str, robot_age: float, now: float
    ) -> CycleOutput:
        """The watchdog's braking cycle, without prediction or solver (well under 1 ms)."""
        started = time.perf_counter()
        plan = self._stale_plan(robots, stamp, reason)
        self.planner.reset()  # the previous plan no longer describes where the robots are going
        mpc = self.mpc_config
        empty = self._empty_crowd
        if empty is None or (empty.horizon, empty.dt) != (mpc.horizon, mpc.dt):
            empty = self._empty_crowd = PredictedCrowd.empty(horizon=mpc.horizon, dt=mpc.dt)
        return CycleOutput(
            plan=plan,
            crowd=_restamped(empty, stamp=float(stamp)),
            stale=True,
            reason=reason,
            track_age=now - self._track_received,
            robot_age=robot_age,
            timings=CycleTimings(total_ms=(time.perf_counter() - started) * 1e3),
        )

    def _stale_commands(self, period: float) -> np.ndarray:
        """Velocity commands ramping down at the braking deceleration (see module notes)."""
        decel = self.mpc_config.braking_accel
        commands = np.zeros((len(self.robots), 2))
        now = self.clock()
        for index, entry in enumerate(self._inputs.values()):
            fresh = entry.sample is not None and (
                now - entry.received <= self.config.cycle.max_robot_age
            )
            base = entry.sample.velocity if fresh else entry.command
            speed = float(np.hypot(*base))
            if speed > 0.0:
                commands[index] = base * max(0.0, 1.0 - decel * period / speed)
        return commands

    def step(self, *, scheduled: float | None = None) -> CycleOutput:
        """Run one cycle: inputs, configuration, plan, commands, extras, queries.

        Parameters
        ----------
        scheduled : float, optional
            The cycle's scheduled start on :attr:`clock` (default: now); crowd and groups are
            published only if they fit before ``scheduled + period``.
        """
        now = self.clock()
        scheduled = now if scheduled is None else scheduled
        # the planning limit counts from the scheduled start: reading the inputs and a late
        # start are inside it, so whatever they take is what the planner does not get
        started = time.perf_counter() - max(0.0, now - scheduled)
        stages = self.counters.stage_ms
        self._apply_config()
        self._apply_goals()
        self._drain_pedestrians()
        self._drain_states()
        stamp = self._cycle_stamp(now)
        robots, robot_age = self._robot_states(now, stamp)
        reason = self._stale_reason(now)
        mark = self.clock()
        stages["inputs"].append((mark - now) * 1e3)
        try:
            if reason:
                out = self._stale_output(robots, stamp, reason, robot_age, now)
            else:
                out = plan_cycle(
                    self.planner,
                    self.bank,
                    robots,
                    self.task,
                    stamp=stamp,
                    config=self.config.cycle,
                    track_age=now - self._track_received,
                    robot_age=robot_age,
                    started=started,
                )
        except Exception as error:  # last resort: never leave the robots without a command
            log.exception("planning cycle failed")
            self.counters.cycle_errors += 1
            self.counters.reject("cycle", "error", f"{type(error).__name__}: {error}")
            out = self._error_output(robots, stamp, f"cycle error: {type(error).__name__}: {error}")
        planned = self.planned_at = self.clock()
        stages["plan"].append((planned - mark) * 1e3)
        self._publish(out)
        published = self.clock()
        stages["publish"].append((published - planned) * 1e3)
        self.counters.cycles += 1
        self.counters.statuses[out.status.value] += 1
        self.counters.stale_cycles += int(out.stale)
        self.last_output = out
        if not out.stale:
            self._sample_crowd(out.crowd)
        self._publish_extras(out, scheduled + self.config.service.period)
        published = self.clock()
        self._answer_queries()
        stages["queries"].append((self.clock() - published) * 1e3)
        return out

    def _error_output(self, robots: RobotStates | None, stamp: float, reason: str) -> CycleOutput:
        robots = self._placeholder_states(stamp) if robots is None else robots
        plan = self._braking(robots, reason, PlanStatus.FALLBACK_SOLVER_ERROR)
        return CycleOutput(
            plan=plan,
            crowd=PredictedCrowd.empty(horizon=self.mpc_config.horizon, dt=self.mpc_config.dt),
            stale=True,
            reason=reason,
            track_age=math.inf,
            robot_age=math.inf,
        )

    # ------------------------------------------------------------------ outputs
    def _publish(self, out: CycleOutput) -> None:
        plan = out.plan
        self._seq += 1
        commands = (
            self._stale_commands(self.config.service.period)
            if out.stale
            else np.asarray(plan.velocity_commands)
        )
        for index, robot in enumerate(self.robots):
            self._inputs[robot].command = commands[index].copy()
            sample = self._inputs[robot].sample
            self._commands[robot].put(
                codec.encode_command(
                    robot,
                    self._seq,
                    plan.stamp,
                    plan,
                    index,
                    commands[index],
                    tracks_stamp=self.bank.stamp,
                    state_stamp=None if sample is None else sample.stamp,
                )
            )
            self.counters.published["cmd"] += 1
        if self._ros_out:
            self._publish_ros(plan, commands)
        self.commands_published_at = self.clock()
        self._plan.put(codec.encode_plan(plan, robots=self.robots, seq=self._seq, cycle=out))
        self.counters.published["plan"] += 1

    def _publish_crowd(self, out: CycleOutput) -> None:
        self._crowd.put(codec.encode_crowd(out.crowd, seq=self._seq))
        self.counters.published["crowd"] += 1
        markers = self._ros_out.get(("markers", None))
        if markers is not None:
            crowd, plan = out.crowd, out.plan
            payload = ros2.encode_markers(
                pedestrians=crowd.positions,
                predictions=crowd.means,
                plans=[
                    plan.positions[i]
                    for i, robot in enumerate(self.robots)
                    if self._inputs[robot].sample is not None
                ],
                stamp=plan.stamp,
                frame_id=self.config.ros.frame_id,
                lifetime=max(1.0, 3.0 * self.config.service.period),
                distro=self.config.ros.distro,
            )
            self._ros_put(markers, payload)

    def _publish_extras(self, out: CycleOutput, until: float) -> None:
        """Crowd and groups when due, each only if it fits before ``until`` (else next cycle).

        These surveillance outputs must never delay the next cycle's commands: an output whose
        worst cost over its last 20 runs (plus 20 % and 2 ms) would not fit before the next
        scheduled start waits for a later cycle (``deferred`` counters). The worst, not the
        mean: the groups of a dense crowd cost 10 ms at the median and 35 ms at the p99 on a
        loaded 2-core machine, and a mean let the slow ones push the next cycle late. Each
        deferral lowers the worst cost by 20 %, so a one-off spike cannot starve the output.
        """
        service = self.config.service
        if service.crowd_every and self._seq % service.crowd_every == 0:
            self._due["crowd"] = True
        if service.groups_every and self._seq % service.groups_every == 0:
            self._due["groups"] = True
        for name, action in (("crowd", self._publish_crowd), ("groups", self._publish_groups)):
            if not self._due[name]:
                continue
            started = self.clock()
            costs = self._extra_costs[name]
            if costs and until - started < 1.2 * max(costs) + 0.002:
                self.counters.deferred[name] += 1
                peak = max(costs)  # the estimate decays, so a one-off spike cannot starve it
                costs.remove(peak)
                costs.append(0.8 * peak)
                continue
            action(out)
            cost = self.clock() - started
            costs.append(cost)
            self.counters.stage_ms[name].append(cost * 1e3)
            self._due[name] = False

    def _ros_put(self, publisher_and_gid: tuple[Any, bytes], payload: bytes) -> None:
        publisher, gid = publisher_and_gid
        publisher.put(payload, attachment=ros2.attachment(self._ros_seq, time.time_ns(), gid))
        self.counters.published["ros"] += 1

    def _ros_twist(
        self, plan: Plan, commands: np.ndarray, index: int
    ) -> tuple[float, float, float]:
        """(forward, left, yaw rate) of robot ``index`` in its body frame."""
        if plan.model is RobotModel.UNICYCLE:
            if plan.is_fallback:
                return float(np.hypot(*commands[index])), 0.0, 0.0
            return float(plan.twist_commands[index, 0]), 0.0, float(plan.twist_commands[index, 1])
        heading = self._inputs[self.robots[index]].heading
        c, s = math.cos(heading), math.sin(heading)
        vx, vy = commands[index]
        return c * vx + s * vy, -s * vx + c * vy, 0.0

    def _encode_cmd_vel(self, forward: float, left: float, yaw_rate: float, stamp: float) -> bytes:
        ros = self.config.ros
        return ros2.encode_twist(
            forward,
            left,
            yaw_rate,
            distro=ros.distro,
            stamp=stamp if ros.cmd_vel_stamped else None,
            frame_id=ros.base_frame,
        )

    def _publish_ros(self, plan: Plan, commands: np.ndarray) -> None:
        self._ros_seq += 1
        ros = self.config.ros
        for index, robot in enumerate(self.robots):
            cmd_vel = self._ros_out.get(("cmd_vel", robot))
            if cmd_vel is not None:
                twist = self._ros_twist(plan, commands, index)
                self._ros_put(cmd_vel, self._encode_cmd_vel(*twist, plan.stamp))
            path = self._ros_out.get(("path", robot))
            if path is not None and self._inputs[robot].sample is not None:
                payload = ros2.encode_path(
                    plan.positions[index],
                    plan.headings[index],
                    stamp=plan.stamp,
                    dt=plan.dt,
                    frame_id=ros.frame_id,
                    distro=ros.distro,
                )
                self._ros_put(path, payload)

    def _placement(self, crowd: PredictedCrowd) -> tuple[edm.MotionHistory, float, bool]:
        """Where ``crowd`` goes in :attr:`group_history` (module notes).

        Returns the history to extend (empty on a new time base), the stamp to add ``crowd``
        at, and whether a sample is due (``[service] groups_interval`` passed since the newest
        sample kept, or the history starts with ``crowd``).
        """
        history = self.group_history
        if not history.samples:
            return history, crowd.stamp, True
        newest = float(history.stamps[-1])
        if crowd.stamp < newest - self.config.service.time_jump_tolerance:
            return edm.MotionHistory.empty(), crowd.stamp, True
        stamp = max(crowd.stamp, newest + _JITTER_STEP)
        return history, stamp, stamp - newest >= self.config.service.groups_interval - 1e-9

    def _extended(
        self, history: edm.MotionHistory, stamp: float, crowd: PredictedCrowd
    ) -> edm.MotionHistory:
        return history.appended(
            stamp, crowd.ids, crowd.positions, crowd.velocities, keep=self.config.groups.window
        )

    def _sample_crowd(self, crowd: PredictedCrowd) -> None:
        """Keep ``crowd`` in :attr:`group_history` when a sample is due (a bad one: afresh)."""
        history, stamp, due = self._placement(crowd)
        if not due:
            return
        try:
            self.group_history = self._extended(history, stamp, crowd)
        except ValueError as error:  # never stop the loop for the surveillance output
            self.counters.reject("groups", "error", f"history: {error}")
            self.group_history, self._sampled = edm.MotionHistory.empty(), None
            return
        self._sampled = crowd

    def _groups_history(self, crowd: PredictedCrowd) -> edm.MotionHistory:
        """The history this cycle's groups come from: the kept one, ending with ``crowd``."""
        if crowd is self._sampled:
            return self.group_history
        history, stamp, _ = self._placement(crowd)
        return self._extended(history, stamp, crowd)

    def _publish_groups(self, out: CycleOutput) -> None:
        try:
            history = None if out.stale else self._groups_history(out.crowd)
            groups = pedestrian_groups(
                out.crowd, self.config.cycle, history=history, grouping=self.config.groups
            )
        except ValueError as error:
            self.counters.reject("groups", "error", str(error))
            return
        self._groups.put(codec.encode_groups(groups, stamp=out.crowd.stamp, seq=self._seq))
        self.counters.published["groups"] += 1

    # ------------------------------------------------------------------ queries
    def task_message(self) -> codec.TaskMsg:
        """The current task and weights (the config queryable's reply)."""
        task = self.task
        return codec.TaskMsg(
            s_min=task.s_min,
            mode=task.mode,
            zones=[z.tolist() for z in task.zones],
            obstacles=[o.tolist() for o in task.obstacles],
            targets=[t.tolist() for t in task.targets],
            weights=dataclasses.asdict(self.mpc_config.weights),
            goals={
                robot: (
                    task.goals[i].tolist()
                    if i < len(task.goals) and task.goals[i] is not None
                    else None
                )
                for i, robot in enumerate(self.robots)
            },
        )

    def task_dict(self) -> dict[str, Any]:
        """:meth:`task_message` as plain JSON values."""
        return codec.msgspec.to_builtins(self.task_message())

    def status_message(self) -> codec.StatusMsg:
        """Health, counters, last errors, versions and configuration."""
        out = self.last_output
        now = self.clock()
        health = "ok"
        if out is None:
            health = "starting"
        elif out.stale:
            health = "stale_input"
        elif out.status.is_fallback:
            health = "fallback"
        return codec.StatusMsg(
            state=self.state,
            health=health,
            zid=str(self.session.zid()),
            uptime_s=time.time() - self.started,
            rate_hz=self.config.service.rate,
            deadline_ms=self.config.service.deadline * 1e3,
            last=None
            if out is None
            else {
                "status": out.status.value,
                "reason": out.reason or out.plan.reason,
                "stale": out.stale,
                "s": out.plan.s,
                "s_min": out.plan.s_min,
                "pedestrians": out.crowd.count,
                "timings_ms": dataclasses.asdict(out.timings),
            },
            inputs={
                "tracks_age_s": finite_or_none(now - self._track_received),
                "tracks": len(self.bank),
                "group_history_samples": self.group_history.samples,
                "robots": {
                    robot: finite_or_none(now - entry.received)
                    for robot, entry in self._inputs.items()
                },
            },
            counters=self.counters.as_dict(),
            process={"rss_bytes": _rss_bytes(), "threads": threading.active_count()},
            task=self.task_message(),
            versions=_versions(),
            config=self.config.as_dict(),
        )

    def status_dict(self) -> dict[str, Any]:
        """:meth:`status_message` as plain JSON values."""
        return codec.msgspec.to_builtins(self.status_message())

    def _answer_queries(self) -> None:
        for queryable, build in (
            (self._status_queries, self.status_message),
            (self._config_queries, self.task_message),
        ):
            while (query := queryable.try_recv()) is not None:
                try:
                    query.reply(
                        query.key_expr,
                        codec.encode(build()),
                        encoding=zenoh.Encoding.APPLICATION_JSON,
                    )
                except zenoh.ZError as error:
                    self.counters.reject("query", "error", str(error))
                finally:
                    query.drop()

    def startup_line(self) -> str:
        """One line saying how the planner runs: mode, endpoints, prefix, robots, rate, security."""
        zenoh_settings, service, ros = self.config.zenoh, self.config.service, self.config.ros
        scouting = "on" if zenoh_settings.multicast_scouting else "off"
        ros_text = (
            f"ROS 2 {ros.distro} domain {ros.domain_id} node "
            f"{ros.namespace.rstrip('/')}/{ros.node_name}"
            if ros.enabled
            else "ROS 2 off"
        )
        return (
            f"sinav planner {self.session.zid()} running: mode {zenoh_settings.mode}, listening "
            f"on {', '.join(zenoh_settings.listen) or 'Zenoh defaults'}, connecting to "
            f"{', '.join(zenoh_settings.connect) or 'nothing'}, multicast scouting {scouting}; "
            f"prefix '{service.prefix}', robots {', '.join(self.robots)} at {service.rate:g} Hz "
            f"(deadline {service.deadline * 1e3:.0f} ms, {self.scheduling}); security: "
            f"{self.config.security.summary}; {ros_text}"
        )

    # ------------------------------------------------------------------ loop and shutdown
    def loop(self, stop_event: threading.Event) -> None:
        """Run cycles at the configured rate until ``stop_event`` is set.

        A cycle misses its deadline when its commands are published later than
        ``deadline`` after the cycle's scheduled start (a late start counts against it). The
        crowd, groups and queries that follow the commands may use the rest of the period; a
        cycle running more than a whole period late skips the missed starts instead of
        bursting (``skipped_cycles``).
        """
        period = self.config.service.period
        deadline = self.config.service.deadline
        next_start = self.clock()
        while not stop_event.is_set():
            started = self.clock()
            out = self.step(scheduled=next_start)
            elapsed = self.clock() - started
            self.counters.cycle_ms.append(elapsed * 1e3)
            latency = self.commands_published_at - next_start
            if latency > deadline:
                self.counters.deadline_misses += 1
                late = self._late_cycle(started - next_start, latency, out)
                self.counters.late_cycles.append(late)
            self._tune_solver_budget(out, self.commands_published_at - self.planned_at)
            next_start += period
            delay = next_start - self.clock()
            if delay < -period:  # more than a whole period behind: skip, do not burst
                skipped = int(-delay // period)
                self.counters.skipped_cycles += skipped
                next_start += skipped * period
                delay = next_start - self.clock()
            if delay > 0.0:
                stop_event.wait(delay)

    def _late_cycle(self, late_start: float, latency: float, out: CycleOutput) -> dict[str, Any]:
        """Where the time of a cycle that missed its deadline went [ms]."""
        stages = self.counters.stage_ms
        return {
            "seq": self._seq,
            "latency_ms": latency * 1e3,
            "late_start_ms": late_start * 1e3,
            "inputs_ms": stages["inputs"][-1],
            "plan_ms": stages["plan"][-1],
            "publish_ms": (self.commands_published_at - self.planned_at) * 1e3,
            "status": out.status.value,
            "reason": (out.reason or out.plan.reason)[:200],
        }

    def _tune_solver_budget(self, out: CycleOutput, after_planning: float) -> None:
        """Give the planner what publishing the commands leaves of the deadline.

        The planning time limit (``time_limit_s``) counts from the cycle's scheduled start, so
        it covers reading the inputs, a late start and the whole :func:`sinav.cycle.plan_cycle`
        (the planner brakes rather than overrun it). It starts at 80 % of the deadline (or the
        configured one if smaller). What follows planning on the way to the commands
        (``after_planning`` [s]: encoding and publishing them) is measured on every cycle that
        planned; every 100 of them the limit becomes the deadline less the worst of that over
        the last 200 and 2 ms, within [25 %, 100 %] of the starting limit (the worst, not a
        percentile: the goal is at most 0.1 % late cycles). A change of more than 10 %
        rebuilds the planner (1-2 ms, and one cold start).
        """
        if out.stale:
            return
        self._overheads.append(after_planning)
        self._planned_since_tuning += 1
        if self._planned_since_tuning < 100:
            return
        self._planned_since_tuning = 0
        deadline, cap = self.config.service.deadline, self._budget_cap
        spare = deadline - max(self._overheads) - 0.002
        budget = min(max(spare, 0.25 * cap), cap)
        current = self.mpc_config.time_limit_s
        if abs(budget - current) <= 0.1 * current:
            return
        log.info("solver budget %.1f ms -> %.1f ms", current * 1e3, budget * 1e3)
        self.mpc_config = dataclasses.replace(self.mpc_config, time_limit_s=budget)
        self.planner = Planner(self.mpc_config, robot_count=len(self.robots))
        self.counters.solver_budget_ms = budget * 1e3
        self.counters.solver_budget_changes += 1

    def shutdown(self, reason: str = "planner shutting down") -> None:
        """Publish a final zero-velocity command to every robot and withdraw the tokens."""
        if self._stopped:
            return
        self._stopped = True
        self.state = "stopping"
        self._seq += 1
        self._ros_seq += 1
        stamp = self._cycle_stamp(self.clock())
        for robot in self.robots:
            try:
                self._commands[robot].put(codec.stop_command(robot, self._seq, stamp, reason))
                cmd_vel = self._ros_out.get(("cmd_vel", robot))
                if cmd_vel is not None:
                    self._ros_put(cmd_vel, self._encode_cmd_vel(0.0, 0.0, 0.0, stamp))
            except zenoh.ZError as error:  # the session may already be closing
                log.warning("final stop command for %s failed: %s", robot, error)
        self._token.undeclare()
        for token in self._ros_tokens:
            token.undeclare()
        for subscriber in self._subscribers:
            subscriber.undeclare()


def _rss_bytes() -> int | None:
    """Resident set size of this process [bytes] (Linux /proc; None elsewhere)."""
    try:
        with open("/proc/self/statm", encoding="ascii") as statm:
            return int(statm.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError):
        return None


def apply_priority(priority: int) -> str:
    """Put this process under ``SCHED_FIFO`` at ``priority`` (0: leave it); say what came of it.

    Called before the session opens, so that Zenoh's threads and the subscription callback
    thread, created afterwards, inherit the policy.
    """
    if priority <= 0:
        return "normal scheduling"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (AttributeError, OSError) as error:  # not Linux, or no CAP_SYS_NICE
        log.warning("SCHED_FIFO priority %d refused: %s", priority, error)
        return f"normal scheduling (SCHED_FIFO {priority} refused: {error})"
    return f"SCHED_FIFO priority {priority}"


def open_session(config: ServiceConfig) -> zenoh.Session:
    """Open the planner's session; a busy port or a bad endpoint is one clear error.

    Raises
    ------
    ServiceError
        Naming the endpoint and the cause (checked first by
        :func:`service.zenoh_config.check_endpoints`, then Zenoh's own refusal in one line).
    """
    check_endpoints(config.zenoh)
    try:
        return zenoh.open(planner_session_config(config))
    except zenoh.ZError as error:
        first = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
        raise ServiceError(
            f"cannot open the Zenoh session (mode {config.zenoh.mode}, listen "
            f"{list(config.zenoh.listen)}, connect {list(config.zenoh.connect)}): {first}"
        ) from None


def run(
    config: ServiceConfig,
    *,
    stop_event: threading.Event,
    ready: Callable[[PlannerNode], None] | None = None,
) -> int:
    """Open the session, run the node until ``stop_event`` is set, shut down cleanly.

    Parameters
    ----------
    config : ServiceConfig
        Validated configuration.
    stop_event : threading.Event
        Set it (from a signal handler or a test) to stop; the loop reacts within one cycle.
    ready : callable, optional
        Called with the node once every entity is declared (tests use it to synchronise).

    Returns
    -------
    int
        0 after a clean shutdown.

    Raises
    ------
    ServiceError
        When the session cannot be opened (a busy port, an endpoint that does not resolve).
    """
    scheduling = apply_priority(config.service.realtime_priority)
    with open_session(config) as session:
        node = PlannerNode(config, session)
        node.scheduling = scheduling
        log.info("%s", node.startup_line())
        try:
            if ready is not None:
                ready(node)
            node.loop(stop_event)
        finally:
            node.shutdown()
    return 0


def main(config: ServiceConfig, *, announce: Callable[[str], None] | None = None) -> int:
    """Run the service in the foreground; SIGINT and SIGTERM stop it within one cycle.

    ``announce`` receives the start-up line once the planner runs (``sinav serve`` prints it).
    """
    stop = threading.Event()

    def _stop(signum: int, _frame: object) -> None:
        log.info("signal %s: stopping", signal.Signals(signum).name)
        stop.set()

    def _ready(node: PlannerNode) -> None:
        # Everything imported and built so far lives as long as the process: keep it out of
        # the cyclic collector's full passes, whose pauses otherwise reach tens of ms per
        # cycle (measured with bench/bench_service.py: deadline misses 1.5 % -> 0.1 %).
        gc.collect()
        gc.freeze()
        if announce is not None:
            announce(node.startup_line())

    previous = {sig: signal.signal(sig, _stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        return run(config, stop_event=stop, ready=_ready)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
