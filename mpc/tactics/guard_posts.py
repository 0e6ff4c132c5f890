r"""Guard posts (intervention): short walls of robots across the flow into a restricted zone.

A lone robot does not keep walkers out of a zone (they pass it a body width away); a short
wall of robots does. The robots of a zone line up across the pedestrian flow just outside the
zone's edge, ``gap`` beyond it and ``spacing`` apart, the larger half on the side more
pedestrians approach from (with hysteresis). The flow axis is the principal axis of the
walking velocities seen near the zone (a decaying average over cycles, :class:`GuardState`),
the zone's longest edge before anyone was seen. The walls face the entrants and stay put: a
robot that left its wall to meet an entrant opened a gap and walked across the flow.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from scipy.optimize import linear_sum_assignment

from sinav import validation
from sinav.mpc.errors import ConfigError

if TYPE_CHECKING:
    from sinav.mpc.scene import CrowdSamples
    from sinav.mpc.types import MpcConfig

__all__ = ["GuardPostConfig", "GuardState", "guard_goals", "guard_posts"]


@dataclass(frozen=True, slots=True, kw_only=True)
class GuardPostConfig:
    """Parameters of the guard posts.

    Attributes
    ----------
    enabled : bool
        Robots without an entrant to block stand guard on the zone's approach sides instead
        of holding their own goals (False: intercept entrants one by one,
        :mod:`sinav.mpc.tactics.intercepts`).
    gap : float
        Posts lie this far beyond the zone's edge along the flow [m], >= 0.
    spacing : float
        Distance between neighbouring posts on one side of a zone [m], > 0.
    flow_range : float
        Pedestrians this close to a zone's centre shape its flow estimate [m], > 0.
    flow_decay : float
        Per-cycle decay of the flow and approach estimates, in (0, 1].
    walking_speed : float
        Slower pedestrians do not count for the flow [m/s], >= 0.
    busy_hysteresis : float
        Approach counts the other side needs beyond the busy side to take the larger half.
    """

    enabled: bool = True
    gap: float = 0.3
    spacing: float = 1.6
    flow_range: float = 8.0
    flow_decay: float = 0.95
    walking_speed: float = 0.3
    busy_hysteresis: float = 1.0

    def __post_init__(self) -> None:
        if not isinstance(self.enabled, bool):
            raise ConfigError(f"GuardPostConfig.enabled must be a bool; got {self.enabled!r}")
        for name, strict in (
            ("gap", False),
            ("spacing", True),
            ("flow_range", True),
            ("walking_speed", False),
            ("busy_hysteresis", False),
        ):
            where = f"GuardPostConfig.{name}"
            value = validation.number(
                where, getattr(self, name), low=0.0, strict=strict, error=ConfigError
            )
            object.__setattr__(self, name, value)
        decay = validation.number(
            "GuardPostConfig.flow_decay",
            self.flow_decay,
            low=0.0,
            high=1.0,
            strict=True,
            error=ConfigError,
        )
        object.__setattr__(self, "flow_decay", decay)


@dataclass(frozen=True, slots=True, kw_only=True)
class GuardState:
    """What guard posts remember between cycles, per zone.

    Attributes
    ----------
    flow : ndarray, shape (Z, 2, 2)
        Decaying sum of ``v v^T`` of the walking velocities seen near each zone [m^2/s^2].
    approach : ndarray, shape (Z, 2)
        Decaying count of pedestrians approaching each zone from the ``+axis`` / ``-axis``
        side.
    busy : ndarray of int, shape (Z,)
        +1 or -1: the side that gets the larger half of the zone's robots.
    """

    flow: np.ndarray
    approach: np.ndarray
    busy: np.ndarray


def _zone_axis(zone: np.ndarray) -> np.ndarray:
    """Unit direction of the zone's longest edge (the first of equal ones)."""
    edges = np.roll(zone, -1, axis=0) - zone
    edge = edges[int(np.argmax(np.round(np.linalg.norm(edges, axis=1), 9)))]
    axis: np.ndarray = edge / max(float(np.linalg.norm(edge)), 1e-12)
    return axis


def _guard_update(
    crowd: CrowdSamples,
    zones: tuple[np.ndarray, ...],
    dt: float,
    state: GuardState | None,
    settings: GuardPostConfig,
) -> tuple[GuardState, np.ndarray]:
    """Advance the flow estimate; return it and the flow axis (Z, 2) of every zone."""
    count = len(zones)
    if state is None or state.flow.shape[0] != count:
        state = GuardState(
            flow=np.zeros((count, 2, 2)), approach=np.zeros((count, 2)), busy=np.ones(count, int)
        )
    flow = settings.flow_decay * state.flow
    approach = settings.flow_decay * state.approach
    busy = state.busy.copy()
    axes = np.empty((count, 2))
    if crowd.count:
        velocity = (crowd.means[:, 0] - crowd.now) / dt  # (P, 2)
        walking = np.linalg.norm(velocity, axis=1) > settings.walking_speed
    for z, zone in enumerate(zones):
        centre = zone.mean(axis=0)
        reference = _zone_axis(zone)
        if crowd.count:
            near = walking & (np.linalg.norm(crowd.now - centre, axis=1) <= settings.flow_range)
            flow[z] += velocity[near].T @ velocity[near]
        if np.trace(flow[z]) > 1e-9:
            _, vectors = np.linalg.eigh(flow[z])
            axis = vectors[:, 1]
        else:
            axis = reference
        # the sign is free; tie it to the zone so that the sides keep their names
        axis = axis if axis @ reference >= 0.0 else -axis
        axes[z] = axis
        if crowd.count:
            toward = np.einsum("pi,pi->p", velocity, centre - crowd.now) > 0.0
            side = (crowd.now - centre) @ axis >= 0.0
            coming = near & toward
            approach[z] += [np.count_nonzero(coming & side), np.count_nonzero(coming & ~side)]
        plus, minus = approach[z]
        if busy[z] > 0 and minus > plus + settings.busy_hysteresis:
            busy[z] = -1
        elif busy[z] < 0 and plus > minus + settings.busy_hysteresis:
            busy[z] = 1
    return GuardState(flow=flow, approach=approach, busy=busy), axes


def guard_posts(
    zones: tuple[np.ndarray, ...],
    axes: np.ndarray,
    busy: np.ndarray,
    count: int,
    *,
    gap: float,
    spacing: float,
) -> np.ndarray:
    """Guard posts (count, 2) [m]: short walls across the flow on each zone's approach sides.

    Robots are shared among the zones in turn (robot ``i`` to zone ``i mod Z``). The ``n``
    robots of a zone stand on its two sides along ``axes[z]``, ``ceil(n / 2)`` on the
    ``busy[z]`` side, each wall centred on the zone's centre line, its posts ``spacing`` apart
    and ``gap`` beyond the zone's extent along the axis.
    """
    shares = np.bincount(np.arange(count) % len(zones), minlength=len(zones))
    posts = []
    for zone, axis, side, n in zip(zones, axes, busy, shares, strict=True):
        centre = zone.mean(axis=0)
        across = np.array([-axis[1], axis[0]])
        for direction, size in ((side, (n + 1) // 2), (-side, n // 2)):
            reach = float(np.max((zone - centre) @ (direction * axis))) + gap
            for j in range(size):
                posts.append(
                    centre + direction * reach * axis + spacing * (j - (size - 1) / 2) * across
                )
    return np.array(posts).reshape(count, 2)


def guard_goals(
    config: MpcConfig,
    zones: tuple[np.ndarray, ...],
    crowd: CrowdSamples,
    positions: np.ndarray,
    state: GuardState | None,
) -> tuple[np.ndarray, GuardState]:
    """Each robot's guard post (M, 2) [m] this cycle, and the updated flow estimate.

    The posts of :func:`guard_posts` for the flow seen so far, assigned to the robots at
    ``positions`` (M, 2) by the shortest total distance.
    """
    settings = config.guard
    state, axes = _guard_update(crowd, zones, config.dt, state, settings)
    posts = guard_posts(
        zones,
        axes,
        state.busy,
        positions.shape[0],
        gap=settings.gap,
        spacing=settings.spacing,
    )
    rows, cols = linear_sum_assignment(np.linalg.norm(positions[:, None] - posts[None], axis=-1))
    goals = np.empty_like(posts)
    goals[rows] = posts[cols]
    return goals, state
