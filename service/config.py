"""Service configuration: one TOML file, typed with msgspec, with command-line overrides.

The service's own sections (``[service]``, ``[zenoh]``, ``[security]``, ``[ros]``) are frozen
:class:`msgspec.Struct` types whose annotations carry the constraints (``msgspec.Meta``);
msgspec checks the types, the bounds, the patterns and unknown keys, on loading and on every
direct construction alike. The sections of the other packages (``[mpc]``, ``[prediction]``,
``[watchdog]``, ``[task]``, ``[groups]``) are those packages' own validated dataclasses. Every
error is a :class:`service.errors.ConfigError` naming the file, the key, what was expected and
what came::

    sinav.toml: [service] rate: expected a number > 0.0; got -1

See ``examples/sinav.toml`` for every key with its default.
"""

from __future__ import annotations

import dataclasses
import math
import re
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal, get_args, get_origin

import msgspec
import numpy as np

from sinav.cycle import CycleConfig, Task
from sinav.edm import GroupingConfig
from sinav.mpc import MpcConfig
from sinav.prediction import PredictionConfig
from sinav.service import names, ros2
from sinav.service.errors import ConfigError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - exercised on 3.10 only
    import tomli as tomllib

__all__ = [
    "DISTROS",
    "MAX_GROUP_SAMPLES",
    "ZENOH_MODES",
    "RosSettings",
    "SecuritySettings",
    "ServiceConfig",
    "ServiceSettings",
    "ZenohSettings",
    "config_from_mapping",
    "load_config",
]

ZENOH_MODES: tuple[str, ...] = ("peer", "client", "router")
#: ROS 2 distributions whose message definitions the service knows (see :mod:`service.ros2`).
DISTROS: tuple[str, ...] = ("jazzy", "kilted", "rolling")
#: The planner's default endpoint: Zenoh's usual port, loopback only.
DEFAULT_LISTEN = "tcp/127.0.0.1:7447"
#: Most samples the pedestrian groups' motion history may hold (memory and cost are linear).
MAX_GROUP_SAMPLES = 1000


def _text(pattern: str, description: str, **bounds: Any) -> Any:
    return Annotated[str, msgspec.Meta(pattern=pattern, description=description, **bounds)]


_Seconds = Annotated[float, msgspec.Meta(gt=0.0, le=3600.0)]
_ZidText = _text(r"^[1-9a-f][0-9a-f]{0,31}$", "1-32 lower-case hex digits, no leading 0")
_OptionalZid = _text(r"^([1-9a-f][0-9a-f]{0,31})?$", "1-32 lower-case hex digits, no leading 0")
_RobotId = _text(r"^[A-Za-z0-9_\-]{1,64}$", "an id of [A-Za-z0-9_-], 1-64 characters")
_Prefix = _text(
    r"^[A-Za-z0-9_\-]+(/[A-Za-z0-9_\-]+)*$", "key chunks of [A-Za-z0-9_-] joined by '/'"
)
_Endpoint = _text(r"^[a-z][a-z0-9\-]*/.+$", "an endpoint like 'tcp/127.0.0.1:7447'")
_NonEmpty = Annotated[str, msgspec.Meta(min_length=1, description="a non-empty string")]


class _Checked(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Base of the service's sections: every field is checked against its annotation."""

    def __post_init__(self) -> None:
        section = f"[{_SECTION_NAMES[type(self)]}]"
        for info in msgspec.structs.fields(self):
            value = getattr(self, info.name)
            try:
                checked = msgspec.convert(value, info.type, strict=True)
            except msgspec.ValidationError as error:
                raise _translate(
                    error, section, type(self), {info.name: value}, field=info.name
                ) from None
            msgspec.structs.force_setattr(self, info.name, checked)
        self._check()

    def _check(self) -> None:
        """Checks across fields (none by default)."""

    def as_dict(self) -> dict[str, Any]:
        """Plain JSON-ready values."""
        return msgspec.to_builtins(self)


class SecuritySettings(_Checked, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Transport security and access control of the planner's Zenoh session.

    Attributes
    ----------
    tls_root_ca : str
        PEM file of the CA that signs peer certificates ("" disables TLS settings).
    tls_certificate, tls_private_key : str
        This node's certificate and key (PEM), used to listen and, with mTLS, to connect.
    tls_mtls : bool
        Require client certificates (mutual TLS); needed for ``trusted_cert_common_names``.
    access_control : bool
        Enforce the access list below on the planner's own session: only trusted subjects
        may put goals and configuration; everyone may publish sensing input and read output.
    trusted_zids : tuple of str
        Zenoh ids (lower-case hex) allowed to change goals and configuration.
    trusted_cert_common_names : tuple of str
        Certificate common names allowed to change goals and configuration (TLS + mTLS).
    trusted_usernames : tuple of str
        Usernames (user-password authentication) allowed to change goals and configuration.
    trusted_interfaces : tuple of str
        Local network interfaces through which trusted peers connect (AND-ed with the
        lists above, as Zenoh's subjects are).
    """

    tls_root_ca: str = ""
    tls_certificate: str = ""
    tls_private_key: str = ""
    tls_mtls: bool = False
    access_control: bool = False
    trusted_zids: tuple[_ZidText, ...] = ()
    trusted_cert_common_names: tuple[_NonEmpty, ...] = ()
    trusted_usernames: tuple[_NonEmpty, ...] = ()
    trusted_interfaces: tuple[_NonEmpty, ...] = ()

    def _check(self) -> None:
        if self.access_control and not (
            self.trusted_zids or self.trusted_cert_common_names or self.trusted_usernames
        ):
            raise ConfigError(
                "[security] access_control: expected at least one of trusted_zids, "
                "trusted_cert_common_names or trusted_usernames; got none (nobody could "
                "change goals or configuration)"
            )
        if self.trusted_cert_common_names and not self.tls_mtls:
            raise ConfigError(
                "[security] trusted_cert_common_names: expected tls_mtls = true (a peer's "
                "certificate is only known with mutual TLS); got tls_mtls = false"
            )

    @property
    def summary(self) -> str:
        """One phrase for the start-up line, e.g. ``"TLS + mTLS, access control"``."""
        parts = []
        if self.tls_root_ca or self.tls_certificate:
            parts.append("TLS + mTLS" if self.tls_mtls else "TLS")
        if self.access_control:
            parts.append("access control")
        return ", ".join(parts) or "none (plain TCP, no access control)"


class ZenohSettings(_Checked, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """How the planner joins the Zenoh network.

    Attributes
    ----------
    mode : str
        ``"peer"`` (default: no router needed on one machine), ``"client"`` or ``"router"``.
    listen : tuple of str
        Endpoints to listen on; default ``tcp/127.0.0.1:7447`` (loopback only: use
        ``tcp/0.0.0.0:7447`` to serve robots on other hosts); empty = Zenoh's default.
    connect : tuple of str
        Endpoints to connect to (a router, or peers).
    multicast_scouting : bool
        UDP multicast discovery; off by default, so that a planner on a shared network finds
        only the endpoints it is told (and nobody else's planner finds it).
    gossip_scouting : bool
        Gossip discovery through connected peers and routers.
    lease_ms : int
        Transport lease [ms]: how long until a silent peer (and its liveliness) is dropped.
    retry_period_ms : int
        Reconnect period [ms] (initial = maximum, no exponential backoff).
    config_file : str
        Optional Zenoh JSON5 file loaded first; the settings above are applied on top.
    zid : str
        Optional fixed Zenoh id (lower-case hex), e.g. for access lists; "" = random.
    max_message_bytes : int
        Largest accepted payload [bytes] (larger ones are rejected as ``too_large``).
    """

    mode: Literal["peer", "client", "router"] = "peer"
    listen: tuple[_Endpoint, ...] = (DEFAULT_LISTEN,)
    connect: tuple[_Endpoint, ...] = ()
    multicast_scouting: bool = False
    gossip_scouting: bool = True
    lease_ms: Annotated[int, msgspec.Meta(ge=100, le=600_000)] = 3000
    retry_period_ms: Annotated[int, msgspec.Meta(ge=10, le=600_000)] = 500
    config_file: str = ""
    zid: _OptionalZid = ""
    max_message_bytes: Annotated[int, msgspec.Meta(ge=256, le=1 << 30)] = 1 << 20


class RosSettings(_Checked, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """ROS 2 interop over rmw_zenoh (CDR payloads on rmw_zenoh key expressions).

    Topic names are templates in which ``{robot}`` is replaced by each robot id; a template
    without ``{robot}`` names one topic shared by the team. A relative name (no leading
    ``/``) is resolved in ``namespace``, as rcl does. Every resulting name must pass ROS 2's
    naming rules (:mod:`service.names`). An empty template turns that topic off.

    Attributes
    ----------
    enabled : bool
        Speak ROS 2 on the keys below (both ways).
    domain_id : int
        ``ROS_DOMAIN_ID`` of the robots (0..232).
    distro : str
        Message definitions and type hashes of ``"jazzy"``, ``"kilted"`` or ``"rolling"``.
    node_name, namespace : str
        The planner's ROS node (``ros2 node list`` shows ``<namespace>/<node_name>``).
    cmd_vel_topic : str
        Velocity commands (out): ``geometry_msgs/msg/Twist`` in the body frame, or
        ``TwistStamped`` with ``cmd_vel_stamped``.
    cmd_vel_stamped : bool
        Publish ``geometry_msgs/msg/TwistStamped`` (Jazzy's ``diff_drive_controller``).
    base_frame : str
        ``header.frame_id`` of stamped commands (the robot's body frame).
    path_topic : str
        Planned path per robot (out, ``nav_msgs/msg/Path``); none before the robot's first
        state.
    markers_topic : str
        Predicted pedestrians and plans (out, ``visualization_msgs/msg/MarkerArray``).
    odom_topic : str
        Robot state (in, ``nav_msgs/msg/Odometry``).
    goal_pose_topic, goal_path_topic : str
        Goals (in, ``geometry_msgs/msg/PoseStamped`` and ``nav_msgs/msg/Path``).
    detections_topic : str
        Pedestrian detections without ids (in, ``geometry_msgs/msg/PoseArray``).
    people_topic : str
        Tracked pedestrians with ids (in, ``people_msgs/msg/People``; a person's ``name`` is
        its id: a decimal name is taken as it is, any other is hashed).
    frame_id : str
        The world frame of the plan: ``header.frame_id`` of every output, and the only frame
        accepted on inputs (an input in another frame is rejected; no tf lookup is made).
    """

    enabled: bool = False
    domain_id: Annotated[int, msgspec.Meta(ge=0, le=232)] = 0
    distro: Literal["jazzy", "kilted", "rolling"] = "jazzy"
    node_name: str = "sinav_planner"
    namespace: str = "/"
    cmd_vel_topic: str = "/{robot}/cmd_vel"
    cmd_vel_stamped: bool = False
    base_frame: str = "base_link"
    path_topic: str = "/{robot}/plan"
    markers_topic: str = "/sinav/markers"
    odom_topic: str = "/{robot}/odom"
    goal_pose_topic: str = "/{robot}/goal_pose"
    goal_path_topic: str = "/{robot}/goal_path"
    detections_topic: str = "/sinav/detections"
    people_topic: str = "/sinav/people"
    frame_id: _NonEmpty = "map"

    def _check(self) -> None:
        _ros_error("node_name", names.node_name_error(self.node_name), self.node_name)
        _ros_error("namespace", names.namespace_error(self.namespace), self.namespace)
        for name in _ROS_TOPICS:
            template = getattr(self, name)
            if template:
                topic = names.resolve(template.replace("{robot}", "robot0"), self.namespace)
                _ros_error(name, names.topic_error(topic), template)

    def topic(self, name: str, robot: str = "") -> str:
        """The fully qualified name of topic field ``name`` for ``robot`` ("" if off)."""
        template = getattr(self, name)
        return names.resolve(template.replace("{robot}", robot), self.namespace) if template else ""


_ROS_TOPICS = (
    "cmd_vel_topic",
    "path_topic",
    "markers_topic",
    "odom_topic",
    "goal_pose_topic",
    "goal_path_topic",
    "detections_topic",
    "people_topic",
)


def _ros_error(key: str, problem: str | None, value: str) -> None:
    if problem is not None:
        raise ConfigError(f"[ros] {key}: expected a valid ROS 2 name ({problem}); got {value!r}")


class ServiceSettings(_Checked, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """The planner loop and its message limits.

    Attributes
    ----------
    prefix : str
        Key-expression prefix of every key (see the README table), e.g. ``"sinav"``.
    robots : tuple of str
        Ids of the robots of the team, in planning order.
    rate : float
        Cycle rate [Hz].
    deadline_ms : float
        Budget from a cycle's scheduled start to its commands being published [ms]; 0 = 80 %
        of the period. Later commands count as deadline misses. Planning (``[mpc]
        time_limit_s``, counted from the scheduled start: inputs and the whole planning cycle)
        gets at most 80 % of it (or ``time_limit_s`` if smaller), less when publishing needs
        more (see :meth:`service.node.PlannerNode._tune_solver_budget`).
    time_jump_tolerance : float
        A source's stamps may drift from its receive times by at most this [s] between two
        messages; a larger jump (a simulator restart, a clock set an hour ahead) resets that
        source (counted as ``time_jump`` and logged) instead of locking it out.
    max_pedestrians : int
        Largest accepted pedestrian (or detection) count per message.
    max_path_points : int
        Largest accepted goal path / polygon length.
    max_polygons : int
        Largest accepted number of zones, obstacles or targets.
    crowd_every, groups_every : int
        Publish the predicted crowd / pedestrian groups every n-th cycle (0 = never); an
        output that would delay the next cycle waits for a later one.
    groups_interval : float
        The motion history the groups come from (``[groups]``, :func:`edm.group_motion` over
        ``[groups] window``) keeps a sample of the predicted crowd at most this often [s]
        (0: every planned cycle). 0.4 s is the step of the annotated data the grouping was
        tuned and scored on (``sinav groups-eval``); a finer history gives nearly the same
        window means for several times the cost (the pairs over every sample).
    status_errors : int
        Number of recent errors kept for the status queryable.
    realtime_priority : int
        Run the planner under ``SCHED_FIFO`` at this priority (1-99; 0 = the normal
        scheduler), as a robot computer gives its planner priority over other work. Needs root
        or ``CAP_SYS_NICE``; when refused the planner runs normally and its start-up line says
        why.
    """

    prefix: _Prefix = "sinav"
    robots: Annotated[tuple[_RobotId, ...], msgspec.Meta(min_length=1)] = ("robot0",)
    rate: Annotated[float, msgspec.Meta(gt=0.0, le=1000.0)] = 10.0
    deadline_ms: Annotated[float, msgspec.Meta(ge=0.0, le=3_600_000.0)] = 0.0
    time_jump_tolerance: _Seconds = 1.0
    max_pedestrians: Annotated[int, msgspec.Meta(ge=1, le=100_000)] = 500
    max_path_points: Annotated[int, msgspec.Meta(ge=1, le=100_000)] = 256
    max_polygons: Annotated[int, msgspec.Meta(ge=0, le=10_000)] = 64
    crowd_every: Annotated[int, msgspec.Meta(ge=0)] = 1
    groups_every: Annotated[int, msgspec.Meta(ge=0)] = 5
    groups_interval: Annotated[float, msgspec.Meta(ge=0.0, le=60.0)] = 0.4
    status_errors: Annotated[int, msgspec.Meta(ge=1, le=1000)] = 20
    realtime_priority: Annotated[int, msgspec.Meta(ge=0, le=99)] = 0

    def _check(self) -> None:
        if len(set(self.robots)) != len(self.robots):
            raise ConfigError(f"[service] robots: expected unique ids; got {list(self.robots)}")
        if self.deadline_ms > 1e3 / self.rate:
            raise ConfigError(
                f"[service] deadline_ms: expected at most the period {1e3 / self.rate:g} ms; "
                f"got {self.deadline_ms:g}"
            )

    @property
    def period(self) -> float:
        """Cycle period [s]."""
        return 1.0 / self.rate

    @property
    def deadline(self) -> float:
        """Cycle deadline [s]."""
        return (self.deadline_ms or 0.8e3 / self.rate) * 1e-3


_SECTION_NAMES: dict[type, str] = {
    ServiceSettings: "service",
    ZenohSettings: "zenoh",
    SecuritySettings: "security",
    RosSettings: "ros",
}


# ---------------------------------------------------------------------- msgspec errors
_MESSAGE = re.compile(r"(?P<message>.*?)(?: - at `\$(?P<path>[^`]*)`)?", re.DOTALL)
_STEP = re.compile(r"\.(\w+)|\[(\d+)\]")
_TYPES = {
    "`float`": "a number",
    "`int`": "an integer",
    "`str`": "a string",
    "`bool`": "true or false",
    "`array`": "a list",
    "`object`": "a table",
}


def _unwrap(annotation: Any) -> tuple[Any, list[msgspec.Meta]]:
    metas: list[msgspec.Meta] = []
    while get_origin(annotation) is Annotated:
        annotation, *extra = get_args(annotation)
        metas += [m for m in extra if isinstance(m, msgspec.Meta)]
    return annotation, metas


def _leaf(cls: type, steps: list[tuple[str, str]]) -> Any:
    """The annotation that ``steps`` (field names and indices) lead to in ``cls``."""
    annotation: Any = cls
    for name, _index in steps:
        annotation, _ = _unwrap(annotation)
        if name:
            fields = {f.name: f.type for f in msgspec.structs.fields(annotation)}
            annotation = fields.get(name)
        else:
            args = get_args(annotation)
            annotation = args[0] if args else None
        if annotation is None:
            return None
    return annotation


def _lookup(data: Any, steps: list[tuple[str, str]]) -> Any:
    for name, index in steps:
        try:
            data = data[name] if name else data[int(index)]
        except (KeyError, IndexError, TypeError):
            return None
    return data


_BASE = {float: "a number", int: "an integer", str: "a string", bool: "true or false"}
_PLURAL = {float: "numbers", int: "integers", str: "strings", bool: "booleans"}
_BOUNDS = (("gt", ">"), ("ge", ">="), ("lt", "<"), ("le", "<="))


def _expected(message: str, leaf: Any) -> str:
    """What the annotation ``leaf`` expects, in words (msgspec's ``message`` as a fallback)."""
    annotation, metas = _unwrap(leaf)
    if get_origin(annotation) is Literal:
        return f"one of {list(get_args(annotation))}"
    described = [m.description for m in metas if m.description]
    if described:
        return described[0]
    if get_origin(annotation) in (tuple, list):
        item, _ = _unwrap(get_args(annotation)[0])
        text = f"a list of {_PLURAL.get(item, 'values')}"
        lengths = [m.min_length for m in metas if m.min_length is not None]
        return text + (f" with at least {lengths[0]} entry" if lengths else "")
    if annotation in _BASE:
        bounds = [
            f"{symbol} {getattr(meta, name)}"
            for meta in metas
            for name, symbol in _BOUNDS
            if getattr(meta, name) is not None
        ]
        return " and ".join([_BASE[annotation] + (f" {bounds[0]}" if bounds else ""), *bounds[1:]])
    text = message.removeprefix("Expected ").split(", got")[0]
    for token, plain in _TYPES.items():
        text = text.replace(token, plain)
    return text


def _translate(
    error: msgspec.ValidationError,
    where: str,
    cls: type,
    data: Mapping[str, Any],
    *,
    field: str = "",
) -> ConfigError:
    """``error`` as ``"<where> <key>: expected ...; got ..."`` (msgspec's path resolved).

    ``field`` names the field when ``error`` came from converting that field's value alone.
    """
    parsed = _MESSAGE.fullmatch(str(error))
    message, path = parsed["message"], parsed["path"] or ""
    if field:
        path = f".{field}{path}"
    unknown = re.match(r"Object contains unknown field `(.*)`", message)
    steps = _STEP.findall(path)
    if unknown:
        allowed = sorted(f.name for f in msgspec.structs.fields(cls))
        return ConfigError(f"{where}: unknown key {unknown[1]!r}; expected one of {allowed}")
    if not steps:  # a check across fields, already worded
        return ConfigError(message)
    key = steps[0][0] + "".join(f"[{index}]" for _name, index in steps[1:] if index)
    got = _lookup(data, steps)
    return ConfigError(
        f"{where} {key}: expected {_expected(message, _leaf(cls, steps))}; got {got!r}"
    )


def _section(source: str, cls: type, table: object) -> Any:
    """Convert a TOML table into section ``cls``; errors name ``source`` and the section."""
    where = f"[{_SECTION_NAMES[cls]}]"
    if not isinstance(table, Mapping):
        raise ConfigError(f"{source}: {where}: expected a table; got {table!r}")
    try:
        return msgspec.convert(dict(table), cls, strict=True)
    except msgspec.ValidationError as error:
        raise _prefixed(source, _translate(error, where, cls, table)) from None


def _prefixed(source: str, error: ConfigError) -> ConfigError:
    message = str(error)
    return ConfigError(message if message.startswith(f"{source}:") else f"{source}: {message}")


# ---------------------------------------------------------------------- the whole file
@dataclass(frozen=True, slots=True, kw_only=True)
class ServiceConfig:
    """The whole configuration of ``sinav serve``.

    Attributes
    ----------
    service : ServiceSettings
        Loop, key prefix, team and limits.
    zenoh : ZenohSettings
        Session mode and endpoints.
    security : SecuritySettings
        TLS and access control.
    ros : RosSettings
        ROS 2 interop.
    mpc : mpc.MpcConfig
        Planner settings (TOML ``[mpc]``, ``[mpc.weights]``, ``[mpc.nominal_caps]``).
    prediction : prediction.PredictionConfig
        Track bank settings (TOML ``[prediction]``).
    cycle : CycleConfig
        Watchdog limits and crowd description (TOML ``[watchdog]``).
    task : Task
        Initial task (TOML ``[task]``, with ``[task.goals]`` by robot id).
    groups : edm.GroupingConfig
        Thresholds and window of the pedestrian groups (TOML ``[groups]``).
    source : str
        Where the configuration came from (file name or ``"<defaults>"``).
    """

    service: ServiceSettings = field(default_factory=ServiceSettings)
    zenoh: ZenohSettings = field(default_factory=ZenohSettings)
    security: SecuritySettings = field(default_factory=SecuritySettings)
    ros: RosSettings = field(default_factory=RosSettings)
    mpc: MpcConfig = field(default_factory=MpcConfig)
    prediction: PredictionConfig = field(default_factory=PredictionConfig)
    cycle: CycleConfig = field(default_factory=CycleConfig)
    task: Task = field(default_factory=Task)
    groups: GroupingConfig = field(default_factory=GroupingConfig)
    source: str = "<defaults>"

    def __post_init__(self) -> None:
        if not isinstance(self.groups, GroupingConfig):
            raise ConfigError(
                f"{self.source}: [groups]: expected edm.GroupingConfig; got {self.groups!r}"
            )
        self._check_group_history()
        if len(self.task.goals) > len(self.service.robots):
            raise ConfigError(
                f"{self.source}: [task.goals]: expected at most {len(self.service.robots)} goals "
                f"(one per robot); got {len(self.task.goals)}"
            )
        if self.ros.enabled:
            self._check_ros_names()

    def _check_group_history(self) -> None:
        """The history must span the window with a bounded number of samples."""
        window, interval = self.groups.window, self.service.groups_interval
        if window > 0.0 and interval > window:
            raise ConfigError(
                f"{self.source}: [service] groups_interval: expected at most [groups] window "
                f"({window:g} s); got {interval:g}"
            )
        samples = window / max(interval, self.service.period) + 1.0
        if samples > MAX_GROUP_SAMPLES:
            raise ConfigError(
                f"{self.source}: [groups] window: expected at most {MAX_GROUP_SAMPLES} samples "
                f"of history (window / max([service] groups_interval, period) + 1); got "
                f"{samples:.0f} ({window:g} s every {max(interval, self.service.period):g} s)"
            )

    def _check_ros_names(self) -> None:
        for robot in self.service.robots:
            for name in _ROS_TOPICS:
                if "{robot}" in getattr(self.ros, name):
                    problem = names.topic_error(self.ros.topic(name, robot))
                    if problem is not None:
                        raise ConfigError(
                            f"{self.source}: [service] robots: {robot!r} makes [ros] {name} "
                            f"{self.ros.topic(name, robot)!r}, which ROS 2 rejects "
                            f"({problem}); expected ids of [A-Za-z0-9_] not starting "
                            "with a digit"
                        )
        seen: dict[tuple[str, str], str] = {}
        for endpoint in ros2.planner_topics(self.ros, self.service.robots):
            owner = f"{endpoint.role}" + (f" of {endpoint.robot}" if endpoint.robot else "")
            earlier = seen.setdefault((endpoint.kind, endpoint.topic.name), owner)
            if earlier != owner:
                raise ConfigError(
                    f"{self.source}: [ros]: expected one topic per endpoint; {owner} and "
                    f"{earlier} would share {endpoint.topic.name!r} (put '{{robot}}' in the "
                    "template)"
                )

    def with_overrides(
        self,
        *,
        prefix: str | None = None,
        listen: Sequence[str] | None = None,
        connect: Sequence[str] | None = None,
        mode: str | None = None,
        rate: float | None = None,
        multicast_scouting: bool | None = None,
    ) -> ServiceConfig:
        """Return a copy with command-line overrides applied (None keeps the file's value).

        A new ``rate`` resets ``deadline_ms`` to its default (80 % of the new period).
        """
        service_changes = {"prefix": prefix, "rate": rate}
        zenoh_changes = {
            "listen": None if listen is None else tuple(listen),
            "connect": None if connect is None else tuple(connect),
            "mode": mode,
            "multicast_scouting": multicast_scouting,
        }
        if rate is not None:
            service_changes["deadline_ms"] = 0.0
        try:
            service = _replace(self.service, service_changes)
            zenoh_ = _replace(self.zenoh, zenoh_changes)
            return dataclasses.replace(self, service=service, zenoh=zenoh_)
        except ConfigError as error:
            raise ConfigError(f"command line: {error}") from None

    def as_dict(self) -> dict[str, Any]:
        """A JSON-ready summary (for the status queryable)."""
        return {
            "source": self.source,
            "service": self.service.as_dict(),
            "zenoh": self.zenoh.as_dict(),
            "security": {
                "tls": bool(self.security.tls_root_ca),
                "mtls": self.security.tls_mtls,
                "access_control": self.security.access_control,
            },
            "ros": self.ros.as_dict(),
            "mpc": {
                "model": self.mpc.model.value,
                "horizon": self.mpc.horizon,
                "dt": self.mpc.dt,
                "solver": self.mpc.solver,
                "weights": _plain(dataclasses.asdict(self.mpc.weights)),
            },
            "watchdog": _plain(dataclasses.asdict(self.cycle)),
            "groups": _plain(dataclasses.asdict(self.groups)),
        }


def _replace(section: Any, changes: Mapping[str, Any]) -> Any:
    changes = {name: value for name, value in changes.items() if value is not None}
    return msgspec.structs.replace(section, **changes) if changes else section


def _plain(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


# ---------------------------------------------------------------------- other packages' sections
def _check_keys(where: str, table: Mapping[str, Any], allowed: Sequence[str]) -> None:
    unknown = sorted(set(table) - set(allowed))
    if unknown:
        raise ConfigError(f"{where}: unknown key {unknown[0]!r}; expected one of {sorted(allowed)}")


def _table(where: str, value: object) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise ConfigError(f"{where}: expected a table; got {value!r}")
    return value


def _dataclass_from(source: str, section: str, cls: type, table: object, **nested: Any) -> Any:
    """``cls(**table)`` after checking the keys; the class validates its own values."""
    where = f"{source}: [{section}]"
    table = _table(where, table)
    _check_keys(where, table, [f.name for f in dataclasses.fields(cls)])
    try:
        return cls(**{**table, **nested})
    except (ValueError, TypeError) as error:
        raise ConfigError(f"{where}: {error}") from None


def _mpc_from(source: str, table: object) -> MpcConfig:
    table = dict(_table(f"{source}: [mpc]", table))
    nested = {}
    for name, cls in _MPC_SECTIONS.items():
        if name in table:
            nested[name] = _dataclass_from(source, f"mpc.{name}", cls, table.pop(name))
    return _dataclass_from(source, "mpc", MpcConfig, table, **nested)


#: The dataclass-valued fields of MpcConfig, each a sub-table ``[mpc.<name>]`` of the file.
_MPC_SECTIONS: dict[str, type] = {
    item.name: type(item.default_factory())
    for item in dataclasses.fields(MpcConfig)
    if item.default_factory is not dataclasses.MISSING
    and dataclasses.is_dataclass(item.default_factory())
}


def _task_from(source: str, table: object, robots: Sequence[str]) -> Task:
    table = dict(_table(f"{source}: [task]", table))
    goals_table = _table(f"{source}: [task.goals]", table.pop("goals", {}))
    unknown = sorted(set(goals_table) - set(robots))
    if unknown:
        raise ConfigError(
            f"{source}: [task.goals]: unknown robot {unknown[0]!r}; expected one of {list(robots)}"
        )
    goals = tuple(goals_table.get(robot) for robot in robots)
    while goals and goals[-1] is None:
        goals = goals[:-1]
    return _dataclass_from(source, "task", Task, table, goals=goals)


_SECTIONS = (
    "service",
    "zenoh",
    "security",
    "ros",
    "mpc",
    "prediction",
    "watchdog",
    "task",
    "groups",
)


def config_from_mapping(data: Mapping[str, Any], *, source: str = "<mapping>") -> ServiceConfig:
    """Build a :class:`ServiceConfig` from parsed TOML (a nested mapping).

    Raises
    ------
    ConfigError
        Naming ``source``, the section and key, what was expected and what came.
    """
    data = _table(source, data)
    _check_keys(source, data, _SECTIONS)
    sections = {
        name: _section(source, cls, data.get(name, {})) for cls, name in _SECTION_NAMES.items()
    }
    try:
        return ServiceConfig(
            **sections,
            mpc=_mpc_from(source, data.get("mpc", {})),
            prediction=_dataclass_from(
                source, "prediction", PredictionConfig, data.get("prediction", {})
            ),
            cycle=_dataclass_from(source, "watchdog", CycleConfig, data.get("watchdog", {})),
            task=_task_from(source, data.get("task", {}), sections["service"].robots),
            groups=_dataclass_from(source, "groups", GroupingConfig, data.get("groups", {})),
            source=source,
        )
    except ConfigError as error:
        raise _prefixed(source, error) from None


def load_config(path: str | Path) -> ServiceConfig:
    """Read and validate a TOML configuration file.

    Raises
    ------
    ConfigError
        If the file is missing, not TOML (with the parser's line and column), or invalid.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as error:
        raise ConfigError(f"{path}: cannot read the configuration ({error.strerror})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise ConfigError(f"{path}: not valid TOML: {error}") from None
    return config_from_mapping(data, source=str(path))
