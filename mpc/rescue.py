"""What the planner tries before it falls back to braking: a lower raised bound, evasive plans.

A QP that failed (infeasible, solver error) or whose plan failed the check does not by itself
mean that braking is the best the robots can do. Before a braking fallback, the planner tries,
in order:

1. *The bound the spacing allows.* When robots are already closer to each other than the
   cycle's caps allow (the realised cohesion follows from their spacing), the cohesion cap
   rises to it and the speed falls to keep the bound; if no speed does, the bound falls to the
   highest the spacing allows (:func:`relaxed_bound`, with a reason on the plan). A plan that
   misses a raised bound (surveillance, intervention) is checked again against the highest
   bound its realised behaviour meets, never below ``s_min`` (:func:`check_relaxed`).
2. *Evasive plans.* Per robot a small set of manoeuvres (the solver's own controls, braking,
   and full acceleration in ``_DIRECTIONS`` directions for ``check_steps + 1`` steps followed by
   braking; unicycle: the nine combinations of full / no / reverse acceleration and full left /
   no / right turn) is rolled out with the model and scored by clearance to the predicted
   pedestrians, the other robots (chosen greedily) and obstacles (a contact over the first
   ``check_steps`` weighs most, then the clearance over the horizon), then by progress toward
   the reference. The team's choice goes through the very same :func:`mpc.check.finalize` as
   a QP plan: limits, exact caps with ``s(g) >= s_bound``, and its safety checks (no closing
   in on a pedestrian within reach and no robot or obstacle contact over the first
   ``check_steps``, no contact with a predicted pedestrian while moving over the whole
   horizon). Only a plan that passes is used; otherwise the planner brakes.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from sinav import edm
from sinav.mpc.caps import spacing_caps
from sinav.mpc.check import CheckedPlan, finalize, realised_caps, realised_rollout
from sinav.mpc.geometry import nearest_on_segments
from sinav.mpc.models import world_velocities
from sinav.mpc.scene import CrowdSamples, CycleScene, crowd_within
from sinav.mpc.structure import QpStructure
from sinav.mpc.terms.pedestrians import REST_SPEED
from sinav.mpc.types import MpcConfig, RobotModel

__all__ = ["STOP_TURNS", "evasive_plan", "relaxed_bound", "safe_stop"]

_DIRECTIONS = 16
#: Angles [deg] by which a safe stop turns its deceleration away from the reverse velocity.
STOP_TURNS = (0.0, 25.0, -25.0, 50.0, -50.0)
_CLEARANCE_CAP = 1.0  # [m] clearance beyond this does not make a manoeuvre better


def relaxed_bound(structure: QpStructure, scene: CycleScene) -> tuple[float, np.ndarray]:
    """The bound and caps the team's current spacing can meet: ``(bound, caps)``.

    The realised cohesion of a plan follows from the smallest robot spacing over it, which
    cannot grow much within a step, and shrinks first where two robots close in on each other
    (by at most ``v^2 / (4 braking_accel)`` for a closing speed ``v``). When that spacing
    needs a higher cohesion than the cycle's caps allow, the cohesion cap rises to it and the
    personal space, the speed and (last) the reaction radius fall to keep the bound
    (:func:`mpc.caps.spacing_caps`); where even that misses the bound, the bound falls to the
    highest ``s`` the spacing allows (also below the caller's ``s_min``: refusing to move
    would not spread the robots out). Returns
    ``(scene.s_bound, scene.caps)`` unchanged when the spacing is not what limits.
    """
    config = structure.config
    if structure.pairs.shape[0] == 0 or config.robot_spread <= 0:
        return scene.s_bound, scene.caps
    first, second = structure.pairs[:, 0], structure.pairs[:, 1]
    offsets = scene.x0[first, :2] - scene.x0[second, :2]
    distance = np.linalg.norm(offsets, axis=-1)
    velocities = world_velocities(config.model, scene.x0[:, None])[:, 0]  # (M, 2)
    relative = velocities[first] - velocities[second]
    closing = -np.einsum("pi,pi->p", relative, offsets) / np.maximum(distance, 1e-9)
    # two robots closing in can shed their relative speed at twice the braking rate
    reach = np.maximum(closing, 0.0) ** 2 / (4.0 * config.braking_accel)
    spacing = float(np.min(distance - reach))
    needed = 1.0 - (spacing - config.robot_clearance) / config.robot_spread
    needed = float(np.clip(needed, edm.LOWER[3], edm.UPPER[3]))
    if needed <= scene.caps[3] + 1e-12:
        return scene.s_bound, scene.caps
    caps = spacing_caps(
        scene.s_bound,
        neighbor_dist=config.nominal_caps.neighbor_dist,
        speed=config.max_speed,
        cohesion=needed,
    )
    return min(scene.s_bound, float(edm.invisibility_unchecked(caps))), caps


def check_relaxed(
    structure: QpStructure, scene: CycleScene, solution: np.ndarray, s_min: float
) -> tuple[CheckedPlan, CycleScene]:
    """:func:`finalize`, and if it fails on a raised bound, again at the highest bound met."""
    checked = finalize(structure, scene, solution)
    if checked.ok or scene.s_bound <= s_min or not checked.bound_failure:
        return checked, scene
    g_need = realised_caps(structure, scene, checked.states)
    s_need = float(edm.invisibility_unchecked(np.clip(g_need, edm.LOWER, edm.UPPER)))
    bound = max(s_min, min(scene.s_bound, s_need - 1e-9))
    if bound >= scene.s_bound:
        return checked, scene
    lowered = dataclasses.replace(scene, s_bound=bound)
    again = finalize(structure, lowered, solution)
    return (again, lowered) if again.ok else (checked, scene)


def _di_candidates(config: MpcConfig, x0: np.ndarray, steps: int, hold: int) -> np.ndarray:
    """Controls (C, N, 2) of one double-integrator robot: brake, then push-and-brake fans."""
    dt, accel = config.dt, config.braking_accel
    push = accel * np.exp(2j * np.pi * np.arange(_DIRECTIONS) / _DIRECTIONS)  # (D,) complex
    count = _DIRECTIONS + 1
    controls = np.zeros((count, steps), dtype=np.complex128)
    velocity = np.full(count, complex(x0[2], x0[3]))
    for k in range(steps):  # velocities as complex numbers: cheap per step
        speed = np.abs(velocity)
        u = -velocity / np.maximum(speed, 1e-12) * np.minimum(accel, speed / dt)
        if k < hold:
            u[1:] = push
        new = velocity + dt * u
        norm = np.abs(new)
        over = norm > config.max_speed
        new = np.where(over, new * config.max_speed / np.maximum(norm, 1e-12), new)
        controls[:, k] = (new - velocity) / dt
        velocity = new
    return np.stack([controls.real, controls.imag], axis=-1)


def _unicycle_candidates(config: MpcConfig, steps: int, hold: int) -> np.ndarray:
    """Controls (9, N, 2) of one unicycle robot: accelerations x turn rates, then braking."""
    options = [(a, w) for a in (-1.0, 0.0, 1.0) for w in (-1.0, 0.0, 1.0)]
    controls = np.zeros((len(options), steps, 2))
    for c, (a, w) in enumerate(options):
        controls[c, :hold, 0] = a * config.max_accel
        controls[c, :hold, 1] = w * config.max_yaw_rate
        controls[c, hold:, 0] = -config.max_accel
    return controls


def _nearby(
    config: MpcConfig, scene: CycleScene, x0: np.ndarray, positions: np.ndarray
) -> CrowdSamples:
    """The pedestrians that can bring a candidate's clearance (C, N+1, 2) under the cap.

    Clearances are only compared up to :data:`_CLEARANCE_CAP` (and below zero), so a
    pedestrian farther than the candidates' reach plus contact distance plus the cap from the
    robot at every step changes no score: leaving it out is exact, and a dense crowd's far
    side costs nothing.
    """
    reach = float(np.linalg.norm(positions - x0[:2], axis=-1).max())
    return crowd_within(scene.crowd, x0[:2], reach + config.collision_distance + _CLEARANCE_CAP)


def _clearance(
    config: MpcConfig, scene: CycleScene, crowd: CrowdSamples, positions: np.ndarray, steps: int
) -> np.ndarray:
    """Smallest pedestrian / obstacle clearance of candidate paths (C, N+1, 2) over steps."""
    part = positions[:, 1 : steps + 1]
    clearance = np.full(part.shape[0], np.inf)
    if crowd.count:
        offsets = part[:, None] - crowd.means[None, :, : part.shape[1]]
        distance = np.sqrt(np.einsum("cpki,cpki->cpk", offsets, offsets))
        clearance = np.min(distance, axis=(1, 2)) - config.collision_distance
    if scene.edges.shape[0]:
        _, distance = nearest_on_segments(part.reshape(-1, 2), scene.edges)
        obstacle = distance.min(axis=1).reshape(part.shape[0], -1).min(axis=1)
        clearance = np.minimum(clearance, obstacle - config.robot_radius)
    return clearance


def evasive_plan(
    structure: QpStructure,
    scene: CycleScene,
    solution: np.ndarray | None,
    s_min: float,
) -> tuple[CheckedPlan, CycleScene] | None:
    """A checked evasive team plan (see the module docs), or None when none passes."""
    config = structure.config
    robots, steps = structure.robot_count, structure.horizon
    hold = min(config.check_steps + 1, steps)
    chosen = np.zeros((robots, steps, 2))
    chosen_paths = np.zeros((robots, steps + 1, 2))
    for i in range(robots):
        x0 = scene.x0[i]
        if config.model is RobotModel.DOUBLE_INTEGRATOR:
            options = _di_candidates(config, x0, steps, hold)
        else:
            options = _unicycle_candidates(config, steps, hold)
        if solution is not None:
            own = solution[structure.u_index[i]]
            if np.all(np.isfinite(own)):
                options = np.concatenate([own[None], options], axis=0)
        states, controls = realised_rollout(
            config, np.repeat(x0[None], options.shape[0], axis=0), options
        )
        positions = states[:, :, :2]
        crowd = _nearby(config, scene, x0, positions)
        near = _clearance(config, scene, crowd, positions, config.check_steps)
        far = _clearance(config, scene, crowd, positions, steps)
        if i:
            others = chosen_paths[:i]
            gaps = np.linalg.norm(positions[:, None] - others[None], axis=-1)  # (C, i, N+1)
            robot_gap = gaps[:, :, 1:].min(axis=(1, 2)) - 2.0 * config.robot_radius
            robot_near = gaps[:, :, 1 : config.check_steps + 1].min(axis=(1, 2)) - (
                2.0 * config.robot_radius
            )
            near = np.minimum(near, robot_near)
            far = np.minimum(far, robot_gap)
        progress = -np.linalg.norm(positions[:, -1] - scene.references[i, -1], axis=-1)
        score = np.minimum(near, 0.0) * 1e6 + np.minimum(far, _CLEARANCE_CAP) * 10.0 + progress
        best = int(np.argmax(score))
        chosen[i] = controls[best]
        chosen_paths[i] = positions[best]
    z = np.zeros(structure.n)
    z[structure.u_index] = chosen
    checked, used = check_relaxed(structure, scene, z, s_min)
    return (checked, used) if checked.ok else None


def _di_stops(config: MpcConfig, x0: np.ndarray, steps: int) -> np.ndarray:
    """Controls (C, N, 2) of one double-integrator robot coming to rest along bent paths.

    The deceleration (``braking_accel``, inside the acceleration polygon) is turned by each of
    :data:`STOP_TURNS` away from the reverse of the velocity, so the braking path bends to one
    side; the last step of a stop takes exactly what is left of the speed.
    """
    dt, accel = config.dt, config.braking_accel
    cos = np.cos(np.deg2rad(np.asarray(STOP_TURNS)))
    turn = np.exp(1j * np.deg2rad(np.asarray(STOP_TURNS)))  # rotations as complex numbers
    controls = np.zeros((turn.size, steps), dtype=np.complex128)
    velocity = np.full(turn.size, complex(x0[2], x0[3]))
    for k in range(steps):  # complex scalars per candidate: 20 steps cost microseconds
        speed = np.abs(velocity)
        u = -accel * turn * velocity / np.maximum(speed, 1e-12)
        last = speed <= accel * dt * np.maximum(cos, 1e-3)
        u[last] = -velocity[last] / dt
        controls[:, k] = u
        velocity = velocity + dt * u
    return np.stack([controls.real, controls.imag], axis=-1)


def _unicycle_stops(config: MpcConfig, x0: np.ndarray, steps: int) -> np.ndarray:
    """Controls (3, N, 2) of one unicycle robot braking straight, turning left or right."""
    controls = np.zeros((3, steps, 2))
    controls[:, :, 0] = -config.max_accel
    for c, side in enumerate((0.0, 1.0, -1.0)):
        controls[c, :, 1] = side * config.max_yaw_rate
    return controls


def _moving_clearance(config: MpcConfig, crowd: CrowdSamples, states: np.ndarray) -> np.ndarray:
    """Smallest clearance (C,) to any predicted pedestrian over the steps a path is moving."""
    positions = states[:, :, :2]
    speeds = np.linalg.norm(world_velocities(config.model, states), axis=-1)
    moving = (speeds[:, :-1] > REST_SPEED) | (speeds[:, 1:] > REST_SPEED)  # (C, N)
    clearance = np.full(states.shape[0], np.inf)
    if crowd.count:
        steps = positions.shape[1] - 1
        track = np.concatenate([crowd.now[:, None], crowd.means[:, :steps]], axis=1)
        gaps = np.linalg.norm(positions[:, None, 1:] - track[None, :, 1:], axis=-1)  # (C, P, N)
        gaps = np.where(moving[:, None], gaps, np.inf)
        clearance = gaps.min(axis=(1, 2)) - config.collision_distance
    return clearance


def safe_stop(structure: QpStructure, scene: CycleScene) -> np.ndarray:
    """Controls (M, N, 2) of the team's safest way to come to rest (the fallback's path).

    Per robot (greedily, each keeping clear of the robots chosen before it), among braking
    paths bent to either side (:func:`_di_stops`, :func:`_unicycle_stops`): the one whose
    smallest clearance to the predicted pedestrians *while it still moves* is largest (a
    contact may find a robot at rest, never moving: passive safety), ties to the shortest
    stop. A robot never brakes along a path that drives it into a predicted pedestrian when
    a bent one stays clear.
    """
    config = structure.config
    robots, steps = structure.robot_count, structure.horizon
    chosen = np.zeros((robots, steps, 2))
    chosen_paths = np.zeros((robots, steps + 1, 2))
    for i in range(robots):
        x0 = scene.x0[i]
        if config.model is RobotModel.DOUBLE_INTEGRATOR:
            options = _di_stops(config, x0, steps)
        else:
            options = _unicycle_stops(config, x0, steps)
        states, controls = realised_rollout(
            config, np.repeat(x0[None], options.shape[0], axis=0), options
        )
        crowd = _nearby(config, scene, x0, states[:, :, :2])
        clearance = np.minimum(_moving_clearance(config, crowd, states), _CLEARANCE_CAP)
        if i:
            gaps = np.linalg.norm(states[:, None, 1:, :2] - chosen_paths[None, :i, 1:], axis=-1)
            clearance = np.minimum(clearance, gaps.min(axis=(1, 2)) - 2.0 * config.robot_radius)
        travel = np.linalg.norm(np.diff(states[:, :, :2], axis=1), axis=-1).sum(axis=1)
        best = int(np.argmax(clearance * 1e3 - travel))
        chosen[i] = controls[best]
        chosen_paths[i] = states[best, :, :2]
    return chosen
