r"""Pedestrians: chance-constrained half-planes against each predicted pedestrian.

Rows ``(i, k, j)``, K M N (K = ``max_pedestrian_slots``): for robot ``i`` at step ``k`` and the
pedestrian in slot ``j`` with predicted mean ``m`` and covariance ``Sigma``, ``pbar`` the
linearisation point and ``n = (pbar - m) / ||pbar - m||``:

.. math:: n^T p - \alpha \rho + u\, s_{ikj} \ge n^T m + r_{robot} + r_{ped} + \epsilon
          + \alpha (\text{margin} - \epsilon) + \alpha z_\alpha \sqrt{n^T \Sigma n}

with ``u`` the slack unit, ``rho = max(R - r_robot, 0)`` the personal space of the cap ``R``
(the seed's RVO agent radius, body included), ``epsilon`` = :data:`PHYSICAL_TOLERANCE` and
``alpha`` in [0, 1] the share of the inflation the row keeps (:func:`inflation_factors`; 1
except for a pedestrian already inside a robot's inflated disc). Any ``p`` satisfying a row
with zero slack has ``||p - m|| >= n^T (p - m)``, so the distance it keeps is exact (the
half-plane lies inside the true free set), and the chance margin makes
``P(n^T (p - X) >= r + margin + R) >= chance_confidence`` for ``X ~ N(m, Sigma)``. Pedestrians
are selected per robot: within the cap ``neighbor_dist`` now, the K closest predicted
approaches (:func:`sinav.mpc.scene.select_pedestrians`); unused slots have zero coefficients and
``l = -inf``. Normals of pedestrians the linearisation runs into are tilted so that the robot
can pass (:func:`pass_by`), never so far that the linearisation point leaves the half-plane.

Exact form (reference): ``||p - m|| - rho + u s >= r + margin + z sqrt(n(p)^T Sigma n(p))`` with
``n(p) = (p - m) / ||p - m||``, on the same slots. Checks (:meth:`Pedestrians.check_safety`):
over steps 1..``check_steps``, no robot drives further toward a pedestrian already within
``pedestrian_clearance`` than braking leaves (:func:`closing_in`); over the whole horizon, no
robot touches (body contact) a predicted pedestrian within the selection radius while it
moves (:func:`moving_contact`, passive safety).
"""

from __future__ import annotations

import math
from statistics import NormalDist

import casadi as ca
import numpy as np

from sinav.mpc.models import world_velocities
from sinav.mpc.pattern import Group, stack_columns
from sinav.mpc.scene import CycleScene, unit_vectors
from sinav.mpc.terms.base import (
    ConstraintTerm,
    CycleContext,
    Fidelity,
    NlpBuilder,
    PlanCandidate,
    QpNumbers,
    TermSetup,
)
from sinav.mpc.types import MpcConfig, RobotModel

__all__ = [
    "INFLATION_RECOVERY_S",
    "PHYSICAL_TOLERANCE",
    "Pedestrians",
    "closing_in",
    "inflation_factors",
    "moving_contact",
    "pass_by",
    "predicted_clearance",
]

#: [m] kept beyond body contact when the margins are dropped.
PHYSICAL_TOLERANCE = 0.02
#: [s] margins dropped for a pedestrian inside the inflated disc come back linearly over this.
INFLATION_RECOVERY_S = 1.0
#: Largest tilt of a half-plane normal toward the side the robot passes on [deg].
PASS_BY_TILT_DEG = 60.0
#: Relative speed at which the tilt is fully faded in [m/s].
PASS_BY_SPEED = 0.25
#: [m] beyond the least motion toward a pedestrian that braking allows (:func:`closing_in`).
CLOSING_TOLERANCE = 0.02
#: [m/s] a robot this slow is at rest (passive safety: a contact may only find it at rest).
REST_SPEED = 0.05


class Pedestrians(ConstraintTerm):
    """Chance-constrained half-planes against the predicted pedestrians (module docstring)."""

    name = "pedestrians"
    fidelity = Fidelity.INNER
    slack_kind = "pedestrian"

    def __init__(self, setup: TermSetup) -> None:
        super().__init__(setup)
        robots, steps = setup.robot_count, setup.horizon
        self.slots = slots = setup.config.max_pedestrian_slots
        # One slack per row: a slack shared by all K rows of a step let one unavoidable
        # violation loosen every other pedestrian's constraint at that step, so the L1 penalty
        # was not exact per pedestrian.
        slack = self.layout.declare_slack("pedestrian", (robots, steps, slots))
        x = self.layout.x_index
        rows = np.arange(robots * steps * slots).reshape(robots, steps, slots)
        cols = stack_columns((robots, steps, slots), x[:, :, None, 0], x[:, :, None, 1], slack)
        setup.pattern.add("ped", np.repeat(rows[..., None], 3, axis=-1), cols, rows.size)
        self.groups = self.step_groups = self.slot_groups = ("ped",)
        self.z = NormalDist().inv_cdf(setup.config.chance_confidence)

    def update(self, cycle: CycleContext, numbers: QpNumbers, groups: dict[str, Group]) -> None:
        """Half-planes about the linearisation trajectory (see the module docstring)."""
        config, scene = self.config, cycle.scene
        robots, steps, slots = self.layout.robot_count, self.layout.horizon, self.slots
        slot_peds = cycle.slot_pedestrians
        used = slot_peds >= 0  # (M, K)
        crowd = scene.crowd
        x0, origin = scene.x0, cycle.origin
        lin_pos = cycle.lin_positions
        values = np.zeros((robots, steps, slots, 3))
        ped_lower = np.full((robots, steps, slots), -np.inf)
        soft = np.zeros((robots, steps, slots))
        if np.any(used):
            safe = np.where(used, slot_peds, 0)
            means = np.transpose(crowd.means[safe], (0, 2, 1, 3))  # (M, N, K, 2)
            covs = np.transpose(crowd.covariances[safe], (0, 2, 1, 3, 4))  # (M, N, K, 2, 2)
            fallback = unit_vectors(
                x0[:, None, None, :2] - crowd.now[safe][:, None, :, :],
                np.array([1.0, 0.0]),
            )
            normals = unit_vectors(
                lin_pos[:, 1:, None, :] - means, np.broadcast_to(fallback, means.shape)
            )
            z = self.z
            previous = np.concatenate([crowd.now[safe][:, None], means[:, :-1]], axis=1)
            alpha = inflation_factors(config, scene, safe, covs, z)  # (M, N, K)
            normals = pass_by(
                normals,
                lin_pos[:, 1:, None, :] - means,
                scene.reference_velocities[:, :, None, :],
                (means - previous) / config.dt,
                config.collision_distance
                + PHYSICAL_TOLERANCE
                + alpha
                * (
                    config.safety_margin
                    + scene.personal_space
                    + z * np.sqrt(np.max(np.linalg.eigvalsh(covs), axis=-1))
                ),
                (config.dt * (steps - 1 - np.arange(steps)))[None, :, None],
            )
            sigma2 = np.einsum("mkji,mkjil,mkjl->mkj", normals, covs, normals)
            # the slack may give up the personal space and the chance margin, never the body
            # contact distance plus the safety margin
            soft = alpha * (scene.personal_space + z * np.sqrt(np.maximum(sigma2, 0.0)))
            rhs_ped = (
                np.einsum("mkji,mkji->mkj", normals, means - origin[:, None, None, :])
                + config.collision_distance
                + PHYSICAL_TOLERANCE
                + alpha * (config.safety_margin - PHYSICAL_TOLERANCE)
                + soft
            )
            mask = used[:, None, :]
            soft = np.where(mask, soft, 0.0)
            values[..., 0] = normals[..., 0]
            values[..., 1] = normals[..., 1]
            values[..., 2] = self.slack_unit
            values *= mask[..., None]
            ped_lower = np.where(mask, rhs_ped, -np.inf)
        numbers.a_data[groups["ped"].entries] = values
        numbers.set_bounds(groups["ped"], lower=ped_lower)
        span = self.layout.slack_span("pedestrian")
        start = groups["slack"].rows.start
        numbers.upper[start + span.start : start + span.stop] = (soft / self.slack_unit).ravel()

    def nlp(self, nlp: NlpBuilder) -> None:
        """Exact distance minus ``R`` against the distance and chance margins, same slots."""
        config, layout = self.config, self.layout
        robots, steps, slots = layout.robot_count, layout.horizon, self.slots
        means = nlp.parameter("pedestrian_means", robots * steps * slots * 2)
        cov = nlp.parameter("pedestrian_covariances", robots * steps * slots * 3)
        mask = nlp.parameter("pedestrian_mask", robots * slots)
        radius = ca.fmax(nlp.caps[1] - config.robot_radius, 0.0)  # see CycleScene.personal_space
        slack_index = layout.slack_index("pedestrian")
        for i in range(robots):
            for k in range(steps):
                absolute = nlp.state(i, k + 1)[0:2]
                for j in range(slots):
                    slack = self.slack_unit * nlp.variable(int(slack_index[i, k, j]))
                    base = (i * steps + k) * slots + j
                    m = means[2 * base : 2 * base + 2]
                    c = cov[3 * base : 3 * base + 3]
                    d = absolute - m
                    dist2 = ca.sumsqr(d) + 1e-9
                    dist = ca.sqrt(dist2)
                    sigma2 = (c[0] * d[0] ** 2 + 2 * c[1] * d[0] * d[1] + c[2] * d[1] ** 2) / dist2
                    chance = self.z * ca.sqrt(sigma2 + 1e-12)
                    margin = config.pedestrian_clearance + chance
                    nlp.add(mask[i * slots + j] * (dist - radius + slack - margin), 0.0, np.inf)
                    nlp.add(mask[i * slots + j] * (slack - radius - chance), -np.inf, 0.0)

    def nlp_parameters(
        self, cycle: CycleContext, numbers: QpNumbers, groups: dict[str, Group]
    ) -> dict[str, np.ndarray]:
        """Means, covariances ``(xx, xy, yy)`` and the used mask of the QP's slots."""
        robots, steps, slots = self.layout.robot_count, self.layout.horizon, self.slots
        slot = cycle.slot_pedestrians
        used = slot >= 0
        means = np.zeros((robots, steps, slots, 2))
        cov = np.zeros((robots, steps, slots, 3))
        crowd = cycle.scene.crowd
        if crowd.count:
            safe = np.maximum(slot, 0)
            means = np.transpose(crowd.means[safe], (0, 2, 1, 3))
            full = np.transpose(crowd.covariances[safe], (0, 2, 1, 3, 4))
            cov = np.stack([full[..., 0, 0], full[..., 0, 1], full[..., 1, 1]], axis=-1)
            means = np.where(used[:, None, :, None], means, 1e6)
        return {
            "pedestrian_means": means.ravel(),
            "pedestrian_covariances": cov.ravel(),
            "pedestrian_mask": used.astype(np.float64).ravel(),
        }

    def check_safety(self, plan: PlanCandidate) -> str | None:
        """No closing in on a pedestrian within reach; no predicted contact while moving."""
        closing = closing_in(self.config, plan.scene, plan.states)
        if closing is not None:
            return closing
        return moving_contact(self.config, plan.scene, plan.states)


def pass_by(
    normals: np.ndarray,
    offsets: np.ndarray,
    travel: np.ndarray,
    pedestrian_velocity: np.ndarray,
    clearance: np.ndarray | float,
    remaining: np.ndarray,
) -> np.ndarray:
    """Tilt half-plane normals of pedestrians the robot closes in on, so that it can pass.

    Linearised about a plan that runs into a pedestrian (from behind, head-on, or a faster
    pedestrian from behind), the half-planes before the encounter face back along the
    relative motion and those after it face forward: together they leave no way past, and
    the robot stays behind or brakes. Any unit normal gives a valid (conservative)
    half-plane, so each normal is rotated toward the side the robot is on (left when exactly
    in line) by ``PASS_BY_TILT_DEG * cos(angle between -offset and the relative velocity)``,
    faded in with the relative speed (full from ``PASS_BY_SPEED``), and never so far that the
    linearisation point leaves the half-plane: ``|rotation| <= arccos(clearance / distance)``.
    Only encounters within the horizon are tilted (time to closest approach along the
    relative velocity at most the horizon time left after that step): an encounter beyond
    the horizon leaves consistent plain half-planes, which are the least conservative.

    Parameters
    ----------
    normals, offsets, travel, pedestrian_velocity : ndarray, shape (..., 2)
        Unit normals, ``pbar - m``, the robot's reference velocity and the pedestrian's
        predicted velocity.
    clearance : float or ndarray, shape (...)
        Distance each half-plane keeps [m].
    remaining : ndarray, broadcastable to (...)
        Horizon time left after each step [s].
    """
    relative = travel - pedestrian_velocity
    speed = np.linalg.norm(relative, axis=-1)
    direction = relative / np.where(speed > 1e-9, speed, 1.0)[..., None]
    behind = -np.einsum("...i,...i->...", normals, direction)  # cos of angle to -relative
    weight = np.clip(behind, 0.0, 1.0) * np.clip(speed / PASS_BY_SPEED, 0.0, 1.0)
    closest = -np.einsum("...i,...i->...", offsets, relative) / np.maximum(speed**2, 1e-12)
    weight = np.where(closest <= remaining, weight, 0.0)
    side = np.sign(direction[..., 0] * normals[..., 1] - direction[..., 1] * normals[..., 0])
    side = np.where(side == 0.0, 1.0, side)
    distance = np.linalg.norm(offsets, axis=-1)
    limit = np.arccos(np.clip(clearance / np.maximum(distance, 1e-9), 0.0, 1.0))
    angle = -side * np.minimum(np.deg2rad(PASS_BY_TILT_DEG) * weight, limit)
    cos, sin = np.cos(angle), np.sin(angle)
    return np.stack(
        [
            cos * normals[..., 0] - sin * normals[..., 1],
            sin * normals[..., 0] + cos * normals[..., 1],
        ],
        axis=-1,
    )


def inflation_factors(
    config: MpcConfig,
    scene: CycleScene,
    slots: np.ndarray,
    covariances: np.ndarray,
    z: float,
) -> np.ndarray:
    """Share ``alpha`` in [0, 1] of the inflated margins each pedestrian row keeps, (M, N, K).

    A pedestrian row asks for body contact distance plus ``alpha`` times the inflation
    (safety margin, chance margin and the personal-space cap ``R``). ``alpha = 1`` everywhere
    except for a pedestrian that is already inside the inflated disc of a robot: asking for
    the full inflation at once would need slack (paid at the L1 weight on every step) or
    make a margin-only overlap look like a collision. For such a pedestrian the inflation
    starts at what the current gap allows (down to the physical minimum, contact distance +
    :data:`PHYSICAL_TOLERANCE`) and grows back to the full margins over
    :data:`INFLATION_RECOVERY_S`. Contact itself is never relaxed, and the plan is still
    checked against contact.

    Parameters
    ----------
    slots : ndarray, shape (M, K)
        Crowd index of each slot (any valid index for unused slots).
    covariances : ndarray, shape (M, N, K, 2, 2)
        Slot covariances per step.
    """
    crowd = scene.crowd
    gap = np.linalg.norm(scene.x0[:, None, :2] - crowd.now[slots], axis=-1)  # (M, K)
    sigma = np.sqrt(np.max(np.linalg.eigvalsh(covariances[:, 0]), axis=-1))  # (M, K)
    full = config.safety_margin + scene.personal_space + z * sigma
    room = gap - config.collision_distance - PHYSICAL_TOLERANCE
    start = np.clip(room / np.maximum(full, 1e-9), 0.0, 1.0)  # (M, K)
    steps = covariances.shape[1]
    growth = config.dt * np.arange(1, steps + 1) / INFLATION_RECOVERY_S  # (N,)
    inflation: np.ndarray = np.minimum(1.0, start[:, None, :] + growth[None, :, None])
    return inflation


def moving_contact(config: MpcConfig, scene: CycleScene, states: np.ndarray) -> str | None:
    """Why the plan touches a predicted pedestrian while a robot moves, or None (passive safety).

    Over every step of the horizon, the robot's straight motion from ``p_k`` to ``p_{k+1}``
    against each pedestrian's predicted mean moving from ``m_k`` to ``m_{k+1}`` (``m_0`` its
    current position): their closest approach during the step (closed form) must keep the
    body contact distance, unless the robot is at rest over the whole step (speed at most
    :data:`REST_SPEED` at both ends). A pedestrian walking into a robot at rest cannot be
    prevented; a robot moving into one can. Pedestrians within the selection radius now
    (the ones the plan reacts to) count.
    """
    crowd = scene.crowd
    if crowd.count == 0 or not scene.candidates.any():
        return None
    counted = np.flatnonzero(scene.candidates.any(axis=0))  # only these can touch: skip the rest
    candidates = scene.candidates[:, counted]
    positions = states[:, :, :2]  # (M, N + 1, 2)
    speeds = np.linalg.norm(world_velocities(config.model, states), axis=-1)  # (M, N + 1)
    moving = (speeds[:, :-1] > REST_SPEED) | (speeds[:, 1:] > REST_SPEED)  # (M, N)
    steps = positions.shape[1] - 1
    track = np.concatenate([crowd.now[counted, None], crowd.means[counted, :steps]], axis=1)
    start = positions[:, None, :-1] - track[None, :, :-1]  # (M, P, N, 2)
    change = (positions[:, None, 1:] - positions[:, None, :-1]) - (
        track[None, :, 1:] - track[None, :, :-1]
    )
    length2 = np.einsum("mpki,mpki->mpk", change, change)
    tau = np.clip(-np.einsum("mpki,mpki->mpk", start, change) / np.maximum(length2, 1e-12), 0, 1)
    closest = np.linalg.norm(start + tau[..., None] * change, axis=-1)  # (M, P, N)
    touching = (closest < config.collision_distance) & moving[:, None] & candidates[..., None]
    if not touching.any():
        return None
    i, p, k = (int(v[0]) for v in np.nonzero(touching))
    return (
        f"robot {i} would touch predicted pedestrian {int(crowd.ids[counted[p]])} while moving, "
        f"at step {k + 1} ({float(closest[i, p, k]):.3f} m < {config.collision_distance:.3f} m)"
    )


def predicted_clearance(config: MpcConfig, scene: CycleScene, states: np.ndarray) -> float:
    """Smallest clearance to any predicted pedestrian over steps 1..check_steps [m].

    Centre distance minus ``robot_radius + pedestrian_radius``; inf without pedestrians.
    """
    crowd = scene.crowd
    if crowd.count == 0:
        return math.inf
    steps = config.check_steps
    positions = states[:, 1 : steps + 1, :2]  # (M, S, 2)
    offsets = positions[:, None] - crowd.means[None, :, :steps]
    clearance = float(np.sqrt(np.min(np.einsum("mpki,mpki->mpk", offsets, offsets))))
    return clearance - config.collision_distance


def closing_in(config: MpcConfig, scene: CycleScene, states: np.ndarray) -> str | None:
    """Why the plan's first steps move a robot toward a pedestrian already within reach, or None.

    A pedestrian is within reach when its centre is closer than ``pedestrian_clearance`` (body
    contact plus the safety margin) now. The robot's own displacement toward that pedestrian's
    current position over steps 1..check_steps may not exceed what braking at ``max_accel``
    along that direction leaves (plus :data:`CLOSING_TOLERANCE`): a robot already in contact
    range must not drive further in, whatever the half-planes linearised about a stale plan
    allowed.
    """
    crowd = scene.crowd
    if crowd.count == 0:
        return None
    origin = scene.x0[:, :2]
    offsets = crowd.now[None, :, :] - origin[:, None, :]  # (M, P, 2)
    distance = np.linalg.norm(offsets, axis=-1)
    near = distance < config.pedestrian_clearance
    if not np.any(near):
        return None
    steps = config.check_steps
    if config.model is RobotModel.DOUBLE_INTEGRATOR:
        velocity = scene.x0[:, 2:]
    else:
        velocity = scene.x0[:, 3:4] * np.stack(
            [np.cos(scene.x0[:, 2]), np.sin(scene.x0[:, 2])], axis=1
        )
    times = config.dt * np.arange(1, steps + 1)
    for i, p in zip(*np.nonzero(near), strict=True):
        unit = offsets[i, p] / max(float(distance[i, p]), 1e-9)
        toward = (states[i, 1 : steps + 1, :2] - origin[i]) @ unit  # (S,)
        v_toward = float(velocity[i] @ unit)
        least = np.where(
            times <= max(v_toward, 0.0) / config.max_accel,
            v_toward * times - 0.5 * config.max_accel * times**2,
            max(v_toward, 0.0) ** 2 / (2.0 * config.max_accel),
        )
        excess = float(np.max(toward - np.maximum(least, 0.0)))
        if excess > CLOSING_TOLERANCE:
            return (
                f"robot {int(i)} moves {excess:.3f} m toward pedestrian {int(crowd.ids[p])} "
                f"already within {float(distance[i, p]):.3f} m (< "
                f"{config.pedestrian_clearance:.3f} m) in the first steps"
            )
    return None
