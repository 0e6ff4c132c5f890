"""Mode tactics: scene transforms with their own configuration, outside the QP assembly.

Each tactic changes what the planner plans with, never how the QP is built:

* :mod:`~sinav.mpc.tactics.guard_posts` and :mod:`~sinav.mpc.tactics.intercepts` choose where
  intervention robots go (their goals);
* :mod:`~sinav.mpc.tactics.proximity_speed` is a rule a scene carries; the speed term applies
  it to its rows.

Nothing here assumes how people respond to the robots: the only model of pedestrians the
planner uses is the prediction's, learned from recorded data. (An earlier version predicted
that people stop in front of a standing guard, and let guards drop their margins; the benchmark
crowd of that time did exactly that, so the result it gave measured the assumption.)

Each has a config dataclass, a field of :class:`sinav.mpc.MpcConfig` (``guard``,
``intercept``, ``proximity``).
"""

from sinav.mpc.tactics.guard_posts import (
    GuardPostConfig,
    GuardState,
    guard_goals,
    guard_posts,
)
from sinav.mpc.tactics.intercepts import InterceptConfig, intercept_goals
from sinav.mpc.tactics.proximity_speed import ProximitySpeedCaps, ProximitySpeedConfig

__all__ = [
    "GuardPostConfig",
    "GuardState",
    "InterceptConfig",
    "ProximitySpeedCaps",
    "ProximitySpeedConfig",
    "guard_goals",
    "guard_posts",
    "intercept_goals",
]
