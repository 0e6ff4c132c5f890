"""The stateful shell: :class:`Planner` keeps the solver set up and the previous plan."""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from sinav import edm
from sinav.mpc.assembly import CycleData, assemble, primal_guess
from sinav.mpc.check import CheckedPlan, realised_rollout
from sinav.mpc.errors import ConfigError, ProblemShapeError
from sinav.mpc.inputs import PlanInputs, validate_inputs
from sinav.mpc.models import world_velocities
from sinav.mpc.modes import ModeDecision, decide_mode
from sinav.mpc.rescue import check_relaxed, evasive_plan, relaxed_bound, safe_stop
from sinav.mpc.scene import CrowdSamples, CycleScene, crowd_at, make_scene, tracking_controls
from sinav.mpc.solver import (
    OsqpBackend,
    PiqpBackend,
    QpsolversBackend,
    SolveResult,
    SolveStatus,
    make_backend,
)
from sinav.mpc.structure import QpStructure, build_structure
from sinav.mpc.tactics import GuardState, ProximitySpeedCaps
from sinav.mpc.terms.pedestrians import predicted_clearance
from sinav.mpc.types import (
    MpcConfig,
    Plan,
    PlanStatus,
    PlanTimings,
    RobotModel,
    RobotStates,
    WarmStart,
    braking_plan,
    shift_controls,
)
from sinav.prediction import PredictedCrowd

if TYPE_CHECKING:
    from sinav.mpc.reference import IpoptBackend

__all__ = ["Planner"]

_LOG = logging.getLogger(__name__)


#: Time kept free before ``time_limit_s`` for what follows the solve (check, rescue, fallback)
#: at first [s]; it then follows the slowest recent tail, decaying by 20 % a cycle (among 200
#: pedestrians a check takes 2-4 ms and a safe stop 2-5 ms on a 2-core machine).
_INITIAL_TAIL_RESERVE_S = 4e-3


class Planner:
    """Per-cycle MPC planner for a robot team (one QP per cycle, about the previous plan).

    Parameters
    ----------
    config : MpcConfig
        Models, limits, weights and solver.
    robot_count : int, optional
        Team size M. When given, the problem structure is built now and a call with another
        team size raises :class:`ProblemShapeError`; when omitted, the structure is built on
        the first :meth:`plan` call and rebuilt (cold) whenever the team size changes.

    Notes
    -----
    The planner keeps the previous plan: the next call linearises about it, advanced by
    ``robots.stamp - previous.stamp`` (advance stamps as time passes; an equal stamp reuses the
    plan unshifted), and offers the solver that trajectory as its primal guess. What a backend does
    with the guess differs. PIQP (the default, an interior point method) is set up once and
    only its numbers are updated each cycle; it ignores the primal and dual guesses and
    solves from its own starting point every cycle. OSQP is warm-started from the primal
    guess and from the duals of the last good OSQP solve, shifted like the plan (pedestrian
    slots by track id); without such duals it starts cold with a larger iteration budget.
    The qpsolvers backends and IPOPT take the primal guess as initial values only.
    Pass ``warm_start=`` to :meth:`plan` to use another plan instead (e.g. from a replay).
    """

    def __init__(self, config: MpcConfig, *, robot_count: int | None = None) -> None:
        if not isinstance(config, MpcConfig):
            raise ConfigError(f"config must be mpc.MpcConfig; got {type(config).__name__}")
        if robot_count is not None and (
            isinstance(robot_count, bool) or not isinstance(robot_count, int) or robot_count < 1
        ):
            raise ConfigError(f"robot_count must be a positive integer; got {robot_count!r}")
        self.config = config
        self.robot_count = robot_count
        self._fixed_count = robot_count is not None
        self._structure: QpStructure | None = None
        self._backend: IpoptBackend | OsqpBackend | PiqpBackend | QpsolversBackend | None = None
        self._reference = None
        self._previous: Plan | None = None
        self._previous_y: np.ndarray | None = None
        self._dual_stamp = 0.0  # time of index 0 of the solve the duals come from [s]
        self._previous_slots: np.ndarray | None = None
        self._assignment: tuple[int, ...] = ()
        self._guard: GuardState | None = None
        self.last_data: CycleData | None = None
        self.last_scene: CycleScene | None = None
        # time kept free before the deadline for checking and a fallback [s]
        self._tail_reserve = _INITIAL_TAIL_RESERVE_S
        self._solve_estimate = 0.0  # the recent solves' time (assembly included) [s]
        if robot_count is not None:
            self._build(robot_count)

    # ------------------------------------------------------------------ state
    def _build(self, robot_count: int) -> None:
        self._structure = build_structure(self.config, robot_count)
        if self.config.solver == "ipopt":
            from sinav.mpc.reference import IpoptBackend

            self._backend = IpoptBackend(self._structure)
        else:
            self._backend = make_backend(self._structure)
        self.robot_count = robot_count
        self.reset()

    def reset(self) -> None:
        """Forget the previous plan and duals (the next cycle starts cold)."""
        self._previous = None
        self._previous_y = None
        self._previous_slots = None
        self._assignment = ()
        self._guard = None

    @property
    def last_plan(self) -> Plan | None:
        """The plan of the last cycle (None after :meth:`reset` and before the first plan)."""
        return self._previous

    @property
    def structure(self) -> QpStructure | None:
        """The QP pattern (None before the first plan when the team size was not given)."""
        return self._structure

    def qp_snapshot(self) -> dict[str, object]:
        """Copies of the matrices and vectors loaded into the solver in the last solve.

        Keys ``P`` (upper triangle, CSC), ``A`` (CSC), ``q``, ``l``, ``u``. For tests and
        debugging; raises if nothing was solved yet.
        """
        if self._structure is None or not getattr(self._backend, "loaded", None):
            raise ProblemShapeError("qp_snapshot: no QP was solved yet")
        assert self._backend is not None  # it has loaded numbers
        loaded = self._backend.loaded
        return {
            "P": self._structure.P.copy(),
            "A": self._structure.a_matrix(loaded["Ax"]),
            "q": loaded["q"].copy(),
            "l": loaded["l"].copy(),
            "u": loaded["u"].copy(),
        }

    # ------------------------------------------------------------------ API
    def plan(
        self,
        robots: RobotStates,
        crowd: PredictedCrowd,
        goals: np.ndarray | Sequence[np.ndarray] | None,
        *,
        s_min: float,
        mode: str = "transit",
        zones: Sequence[np.ndarray] = (),
        obstacles: Sequence[np.ndarray] = (),
        targets: Sequence[np.ndarray] = (),
        warm_start: WarmStart | None = None,
        started: float | None = None,
    ) -> Plan:
        """Plan one cycle for the whole team.

        Parameters
        ----------
        robots : RobotStates
            Current states (M robots).
        crowd : prediction.PredictedCrowd
            Predicted pedestrians; resampled at ``robots.stamp + k dt`` if its stamp or step
            differ.
        goals : ndarray (M, 2), or sequence of at most M entries, or None
            Goal points or waypoint paths [m, world]: an entry is a point ``(x, y)``, a path
            ``(K_i, 2)`` or None (hold position); robots past the end of the sequence, and
            all robots with ``goals=None``, hold their current positions (surveillance /
            intervention robots without a task). The same forms as :class:`sinav.cycle.Task`.
        s_min : float
            Lower bound on the team's social invisibility, in [0, 1].
        mode : {"transit", "surveillance", "intervention"}
        zones : sequence of (K, 2) arrays
            Restricted zones (intervention).
        obstacles : sequence of (K, 2) arrays
            Static obstacles: K = 2 a segment, K >= 3 a closed polygon.
        targets : sequence of (2,) or (K, 2) arrays
            Surveillance targets (points or regions); default the densest pedestrian groups.
        warm_start : WarmStart, optional
            Linearisation point / initial guess instead of the previous plan.
        started : float, optional
            ``time.perf_counter()`` when the caller's cycle began (default: now). The deadline
            ``MpcConfig.time_limit_s`` counts from it and bounds the whole cycle: the caller's
            work before this call (prediction), building, solving, checking and rescue. A
            solve that ends too late to check it and still fall back within the limit (the
            time its check and fallback recently took) gives a ``FALLBACK_DEADLINE`` plan (the
            safest way to rest), as does a plan checked past the limit.

        Returns
        -------
        Plan
            Checked plan; a braking plan with a ``FALLBACK_*`` status when the problem is
            infeasible, the solver fails or is late, or the check fails.

        Raises
        ------
        ProblemShapeError
            Bad arguments (shapes, NaN, ``s_min`` outside [0, 1], unknown mode).
        """
        start = time.perf_counter() if started is None else float(started)
        if not math.isfinite(start):
            raise ProblemShapeError(f"started: expected a finite perf_counter time; got {started}")
        inputs = validate_inputs(
            robots,
            crowd,
            goals,
            s_min=s_min,
            mode=mode,
            zones=zones,
            obstacles=obstacles,
            targets=targets,
        )
        count = inputs.robots.count
        if self._structure is None or self._structure.robot_count != count:
            if self._fixed_count and self._structure is not None:
                raise ProblemShapeError(
                    f"Planner was built for robot_count={self.robot_count}; got {count} robots"
                )
            if self._structure is not None:
                _LOG.info("team size changed to %d robots: rebuilding the QP structure", count)
            self._build(count)
        if inputs.obstacles and self.config.max_obstacle_slots == 0:
            raise ProblemShapeError("obstacles were given but MpcConfig.max_obstacle_slots is 0")
        if warm_start is not None:
            if not isinstance(warm_start, WarmStart):
                raise ProblemShapeError(
                    f"warm_start must be mpc.WarmStart; got {type(warm_start).__name__}"
                )
            if warm_start.count != count or warm_start.horizon != self.config.horizon:
                raise ProblemShapeError(
                    f"warm_start must be for {count} robots and horizon {self.config.horizon}; "
                    f"got {warm_start.count} robots and horizon {warm_start.horizon}"
                )
        try:
            plan = self._plan(inputs, warm_start, start)
        except (ProblemShapeError, ConfigError):
            raise
        except Exception as error:  # noqa: BLE001 - never let numerical trouble escape
            _LOG.exception("planning cycle failed")
            plan = braking_plan(
                inputs.robots,
                self.config,
                status=PlanStatus.FALLBACK_SOLVER_ERROR,
                reason=f"internal error: {error!r}",
                s_min=inputs.s_min,
                mode=inputs.mode,
                timings=PlanTimings(total_ms=(time.perf_counter() - start) * 1e3),
            )
            self._previous_y = None
        self._previous = plan
        return plan

    # ------------------------------------------------------------------ cycle
    def _warm(
        self, robots: RobotStates, warm_start: WarmStart | None
    ) -> tuple[float, np.ndarray, np.ndarray] | None:
        """(stamp, controls, applied control) of the warm start, or None for a cold start."""
        if warm_start is not None:
            return (
                warm_start.stamp,
                np.array(warm_start.controls),
                np.array(warm_start.applied_controls),
            )
        previous = self._previous
        if previous is None or previous.is_fallback:
            # a braking plan is no motion to linearise about (see tracking_controls)
            return None
        elapsed = robots.stamp - previous.stamp
        if not (0.0 <= elapsed <= previous.dt * previous.horizon):
            return None
        controls, applied = shift_controls(previous.controls, previous.dt, elapsed)
        return robots.stamp, controls, applied

    def _plan(self, inputs: PlanInputs, warm_start: WarmStart | None, start: float) -> Plan:
        """One cycle: mode and scene, pre-checks, SQP solve, check, rescue or fallback."""
        config = self.config
        robots = inputs.robots
        samples = crowd_at(inputs.crowd, stamp=robots.stamp, dt=config.dt, steps=config.horizon)
        decision = decide_mode(config, inputs, samples, self._assignment, self._guard)
        self._assignment = decision.assignment
        self._guard = decision.guard
        limit = config.time_limit_s
        # solving must end early enough for the check and a fallback to fit in the limit too
        reserve = min(self._tail_reserve, 0.5 * limit)
        cycle = _Cycle(
            inputs=inputs,
            start=start,
            s_bound=float(decision.s_bound),
            deadline=start + limit if limit > 0 else math.inf,
            cutoff=start + limit - reserve if limit > 0 else math.inf,
        )
        pointless = _precheck(config, robots, samples)
        if pointless is not None:
            reason, clearance = pointless
            return self._fallback(
                cycle, PlanStatus.FALLBACK_INFEASIBLE, reason, min_clearance=clearance
            )
        warm = self._warm(robots, warm_start)
        if warm is not None:
            _, lin_controls, applied = warm
        else:
            lin_controls = np.zeros((robots.count, config.horizon, 2))
            applied = np.zeros((robots.count, 2))
        build_start = time.perf_counter()
        scene = self._scene(cycle, decision, samples, applied)
        lin_controls = self._linearisation(robots, scene, samples, lin_controls, cold=warm is None)
        cycle.build_ms = (time.perf_counter() - build_start) * 1e3
        if not cycle.left_for(0.5 * self._solve_estimate * 1e3):
            self._solve_estimate *= 0.8  # a skipped solve lowers the estimate: retried soon
            reason = (
                f"no time left for a solve (about {self._solve_estimate * 1e3 / 0.8:.1f} ms) "
                f"before the deadline of {config.time_limit_s * 1e3:.1f} ms"
            )
            return self._stop(cycle, scene, PlanStatus.FALLBACK_DEADLINE, reason)
        solve_start = time.perf_counter()
        result, data = self._solve(cycle, scene, lin_controls)
        took = time.perf_counter() - solve_start
        self._solve_estimate = max(0.8 * self._solve_estimate, took)
        if warm is not None and self._strays(scene, result) and cycle.left_for(result.solve_ms):
            result, data = self._restart(cycle, scene, result, data)
        return self._accept(cycle, scene, result, data)

    def _strays(self, scene: CycleScene, result: SolveResult) -> bool:
        """Whether a warm-started answer ends past ``restart_distance`` from the reference."""
        config, structure = self.config, self._structure
        limit = config.restart_distance
        if limit is None or config.model is not RobotModel.DOUBLE_INTEGRATOR:
            return False
        if result.x is None or result.status not in _USABLE:
            return False
        assert structure is not None
        states = result.x[structure.x_index]  # relative to the current positions
        ends = states[:, -1, :2] + scene.x0[:, :2]
        return bool(np.any(np.linalg.norm(ends - scene.references[:, -1], axis=-1) > limit))

    def _restart(
        self, cycle: _Cycle, scene: CycleScene, warm: SolveResult, warm_data: CycleData
    ) -> tuple[SolveResult, CycleData]:
        """Solve again about the reference motion; keep the answer with the lower objective."""
        structure = self._structure
        assert structure is not None
        assert warm.x is not None  # a warm answer that strays has a solution
        cold, cold_data = self._solve(cycle, scene, tracking_controls(self.config, scene))
        if (
            cold.status in _USABLE
            and cold.x is not None
            and (
                structure.objective(cold.x, cold_data.q) < structure.objective(warm.x, warm_data.q)
            )
        ):
            return cold, cold_data
        self.last_data = warm_data
        return warm, warm_data

    def _fallback(
        self, cycle: _Cycle, status: PlanStatus, reason: str, *, min_clearance: float = math.inf
    ) -> Plan:
        """A braking plan for this cycle (the duals of the last good solve are kept)."""
        inputs = cycle.inputs
        return braking_plan(
            inputs.robots,
            self.config,
            status=status,
            reason=reason,
            s_min=inputs.s_min,
            s_bound=cycle.s_bound,
            mode=inputs.mode,
            timings=cycle.timings(),
            min_clearance=min_clearance,
        )

    def _late_reason(self, cycle: _Cycle) -> str:
        return (
            f"cycle took {cycle.elapsed_ms():.1f} ms, past its deadline of "
            f"{self.config.time_limit_s * 1e3:.1f} ms (solve {cycle.solve_ms:.1f} ms)"
        )

    def _stop(self, cycle: _Cycle, scene: CycleScene, status: PlanStatus, reason: str) -> Plan:
        """The fallback of a planned cycle: the team's safest way to rest (:func:`safe_stop`).

        Its path bends away from predicted pedestrians where straight braking would drive into
        one; the status and reason say why the cycle fell back. The duals of the last good solve
        are kept: the next cycle warm-starts from them, shifted by the time since.
        """
        structure = self._structure
        assert structure is not None
        config, inputs = self.config, cycle.inputs
        states, controls = realised_rollout(config, scene.x0, safe_stop(structure, scene))
        checked = CheckedPlan(
            ok=False,
            reason=reason,
            states=states,
            controls=controls,
            g=np.array(scene.caps),
            s=float(edm.invisibility_unchecked(scene.caps)),
            slack={},
            slack_total=0.0,
            min_clearance=predicted_clearance(config, scene, states),
        )
        return self._make_plan(
            inputs,
            checked,
            status=status,
            reason=reason,
            s_bound=cycle.s_bound,
            iterations=cycle.iterations,
            sqp_done=cycle.sqp_done,
            timings=cycle.timings(),
            solver="braking",
        )

    def _scene(
        self, cycle: _Cycle, decision: ModeDecision, samples: CrowdSamples, applied: np.ndarray
    ) -> CycleScene:
        """The cycle's scene with the mode's transforms, its bound lowered if it must be."""
        config, inputs = self.config, cycle.inputs
        intervention = inputs.mode == "intervention"
        scene = make_scene(
            config,
            robots=inputs.robots,
            samples=samples,
            paths=decision.paths,
            obstacles=inputs.obstacles,
            s_bound=cycle.s_bound,
            caps=decision.caps,
            applied=applied,
            reference_speed=config.max_speed,
            speed_caps=(
                ProximitySpeedCaps(config.proximity)
                if intervention and config.proximity.enabled
                else None
            ),
        )
        assert self._structure is not None
        bound, caps = relaxed_bound(self._structure, scene)
        if caps is not scene.caps:
            if bound < scene.s_bound:
                cycle.notes.append(
                    f"invisibility bound lowered from {scene.s_bound:.3f} to {bound:.3f}: the "
                    "robots are too close to each other for it at any speed"
                )
            scene = dataclasses.replace(scene, s_bound=bound, caps=caps)
            cycle.s_bound = bound
        return scene

    def _linearisation(
        self,
        robots: RobotStates,
        scene: CycleScene,
        samples: CrowdSamples,
        lin_controls: np.ndarray,
        *,
        cold: bool,
    ) -> np.ndarray:
        """Controls to linearise about: the warm start, or the tracking motion when cold."""
        config = self.config
        if cold and config.model is RobotModel.DOUBLE_INTEGRATOR:
            return tracking_controls(config, scene)
        if config.model is RobotModel.UNICYCLE:
            near = np.zeros(robots.count, dtype=bool)
            if samples.count:
                gaps = np.linalg.norm(robots.positions[:, None] - samples.now[None], axis=-1)
                near = gaps.min(axis=1) < _EVASION_RANGE
            return _unicycle_speed_floor(
                config, robots, lin_controls, scene.reference_velocities, near
            )
        return lin_controls

    def _solve(
        self,
        cycle: _Cycle,
        scene: CycleScene,
        lin_controls: np.ndarray,
    ) -> tuple[SolveResult, CycleData]:
        """The SQP iterations: assemble about the linearisation, solve, re-linearise."""
        config, structure, backend = self.config, self._structure, self._backend
        assert structure is not None and backend is not None
        result: SolveResult | None = None
        data: CycleData | None = None
        for sqp in range(config.sqp_iterations):
            build_start = time.perf_counter()
            data = assemble(structure, scene, lin_controls)
            if sqp == 0 or result is None:
                x_guess = primal_guess(structure, data)
                y_guess = self._shift_duals(
                    cycle.inputs.robots.stamp,
                    data,
                    _slot_ids(data.slot_pedestrians, scene.crowd.ids),
                )
            else:
                assert result.x is not None  # the last iterate was usable
                x_guess, y_guess = result.x, result.y
            cycle.build_ms += (time.perf_counter() - build_start) * 1e3
            if hasattr(backend, "solve_scene"):
                result = backend.solve_scene(scene, data, x_guess)
            else:
                result = backend.solve(data.q, data.l, data.u, data.a_data, x_guess, y_guess)
            cycle.solve_ms += result.solve_ms
            cycle.iterations += result.iterations
            cycle.sqp_done += 1
            if result.status not in _USABLE:
                break
            assert result.x is not None  # a usable status carries a solution
            lin_controls = result.x[structure.u_index]
        self.last_data = data
        self.last_scene = scene
        assert result is not None and data is not None
        return result, data

    def _accept(
        self,
        cycle: _Cycle,
        scene: CycleScene,
        result: SolveResult,
        data: CycleData,
    ) -> Plan:
        """:meth:`_judge`, timed: the time it takes is kept free before the next deadlines."""
        began = time.perf_counter()
        plan = self._judge(cycle, scene, result, data)
        tail = time.perf_counter() - began
        self._tail_reserve = max(0.8 * self._tail_reserve, tail, _INITIAL_TAIL_RESERVE_S)
        return plan

    def _judge(
        self,
        cycle: _Cycle,
        scene: CycleScene,
        result: SolveResult,
        data: CycleData,
    ) -> Plan:
        """Check the solver's answer; rescue a failed one, or fall back to braking.

        Checking or rescuing starts only before the cycle's cutoff (the deadline less the
        time this tail recently took), so that even a failed check's fallback is made in time;
        a plan that passes is used if it is done by the deadline itself.
        """
        structure, inputs = self._structure, cycle.inputs
        assert structure is not None and self._backend is not None
        if cycle.past_cutoff():  # no time left to check and still fall back in time
            return self._stop(cycle, scene, PlanStatus.FALLBACK_DEADLINE, self._late_reason(cycle))
        late = result.status is SolveStatus.TIME_LIMIT
        failure: tuple[PlanStatus, str] | None = None
        if result.status in _FAILED:
            failure = (_FAILED[result.status], f"{self._backend.name}: {result.detail}")
        else:
            assert result.x is not None  # only a failed status comes without a solution
            checked, used_scene = check_relaxed(structure, scene, result.x, inputs.s_min)
            if not checked.ok:
                failure = _check_failure(result, checked.reason, late, cycle.solve_ms)
        if failure is None and result.y is not None:
            self._previous_y = result.y  # good duals start the next cycle, even a late one's
            self._dual_stamp = inputs.robots.stamp
        if cycle.past_deadline() or (failure is not None and cycle.past_cutoff()):
            return self._stop(cycle, scene, PlanStatus.FALLBACK_DEADLINE, self._late_reason(cycle))
        if failure is not None:
            rescue_start = time.perf_counter()
            rescued = evasive_plan(structure, scene, result.x, inputs.s_min)
            cycle.build_ms += (time.perf_counter() - rescue_start) * 1e3
            if rescued is None:
                reason = "; ".join([failure[1], *cycle.notes])  # the notes say what the cycle did
                return self._stop(cycle, scene, failure[0], reason)
            checked, used_scene = rescued
            cycle.notes.append(f"evasive plan used ({failure[1]})")
            if cycle.past_deadline():
                reason = f"evasive plan done past the deadline ({cycle.elapsed_ms():.1f} ms)"
                return self._stop(cycle, scene, PlanStatus.FALLBACK_DEADLINE, reason)
        if used_scene.s_bound < scene.s_bound:
            cycle.notes.append(
                f"invisibility bound lowered from {scene.s_bound:.3f} to "
                f"{used_scene.s_bound:.3f} to what the plan's robot spacing allows"
            )
        reasons = list(cycle.notes)
        if failure is None and result.status is not SolveStatus.SOLVED:
            reasons.append(f"{self._backend.name}: {result.detail} (checked iterate used)")
        used = {k: v for k, v in checked.slack.items() if v > 0.0}
        if used:
            reasons.append(
                "softened constraints used: "
                + ", ".join(f"{kind} {value:.3f} m" for kind, value in used.items())
            )
        self._previous_slots = _slot_ids(data.slot_pedestrians, scene.crowd.ids)
        return self._make_plan(
            inputs,
            checked,
            status=PlanStatus.SUBOPTIMAL if reasons else PlanStatus.OPTIMAL,
            reason="; ".join(reasons),
            s_bound=used_scene.s_bound,
            iterations=cycle.iterations,
            sqp_done=cycle.sqp_done,
            timings=cycle.timings(),
        )

    def _make_plan(
        self,
        inputs: PlanInputs,
        checked: CheckedPlan,
        *,
        status: PlanStatus,
        reason: str,
        s_bound: float,
        iterations: int,
        sqp_done: int,
        timings: PlanTimings,
        solver: str | None = None,
    ) -> Plan:
        config = self.config
        robots = inputs.robots
        assert robots.headings is not None and self._backend is not None
        states = checked.states
        if config.model is RobotModel.DOUBLE_INTEGRATOR:
            positions = states[:, :, :2]
            velocities = states[:, :, 2:]
            speed = np.linalg.norm(velocities, axis=-1)
            raw = np.arctan2(velocities[..., 1], velocities[..., 0])
            headings = np.empty_like(raw)
            current = robots.headings.copy()
            for k in range(states.shape[1]):
                current = np.where(speed[:, k] > 1e-6, raw[:, k], current) if k else current
                headings[:, k] = current
            headings[:, 0] = robots.headings
            first_speed = speed[:, 1]
            delta = np.angle(np.exp(1j * (headings[:, 1] - headings[:, 0])))
            # With the limit on, at >= turn_free_speed the checked plan already turns within
            # max_yaw_rate (the clip only removes rounding); otherwise the holonomic robot's
            # direction is free and the diff-drive view gets the clipped turn toward it.
            limit = config.max_yaw_rate
            twist = np.stack([first_speed, np.clip(delta / config.dt, -limit, limit)], axis=1)
        else:
            positions = states[:, :, :2]
            headings = states[:, :, 2]
            velocities = world_velocities(config.model, states)
            twist = np.stack([states[:, 1, 3], checked.controls[:, 0, 1]], axis=1)
        return Plan(
            status=status,
            reason=reason,
            mode=inputs.mode,
            solver=self._backend.name if solver is None else solver,
            model=config.model,
            stamp=robots.stamp,
            dt=config.dt,
            positions=positions,
            velocities=velocities,
            headings=headings,
            controls=checked.controls,
            velocity_commands=velocities[:, 1],
            twist_commands=twist,
            g=edm.GroupParams.from_array(checked.g),
            s=float(checked.s),
            s_min=inputs.s_min,
            s_bound=s_bound,
            slack_total=checked.slack_total,
            slack=checked.slack,
            min_clearance=checked.min_clearance,
            iterations=iterations,
            sqp_iterations=sqp_done,
            timings=timings,
        )

    def _shift_duals(self, stamp: float, data: CycleData, ids: np.ndarray) -> np.ndarray | None:
        """The previous duals advanced like the plan (by whole steps), pedestrian slots by id.

        Each term says which of its row blocks are laid out per step (shifted, zeros at the
        end), which of those hold pedestrian slots (matched by track id) and which keep their
        duals as they are. The duals of ``slack >= 0`` carry the L1 weight when a slack is unused:
        they are advanced with the last step repeated, and a new or empty pedestrian slot
        gets the dual of an unused slack (minus its cost coefficient).
        """
        previous_y, structure = self._previous_y, self._structure
        if previous_y is None or structure is None or previous_y.shape != (structure.m,):
            return None
        elapsed = stamp - self._dual_stamp
        if not 0.0 <= elapsed <= self.config.dt * structure.horizon:
            return None
        shift = int(round(elapsed / self.config.dt))
        shift = min(max(shift, 0), structure.horizon)
        match = None  # (M, K new, K old): which previous slot holds each new slot's track
        if self._previous_slots is not None:
            match = (ids[:, :, None] == self._previous_slots[:, None, :]) & (ids[:, :, None] >= 0)
        y = np.zeros(structure.m)
        slotted_kinds = set()
        for term in structure.constraints:
            if term.slot_groups and term.slack_kind is not None:
                slotted_kinds.add(term.slack_kind)
            for name in term.kept_groups:
                rows = structure.groups[name].rows
                y[rows] = previous_y[rows]
            for name in term.step_groups:
                group = structure.groups[name]
                whole = int(np.prod(group.shape)) == group.row_count
                block = previous_y[group.rows].reshape(group.shape if whole else group.shape[:-1])
                shifted = np.zeros_like(block)
                length = block.shape[1]
                if shift < length:
                    shifted[:, : length - shift] = block[:, shift:]
                if name in term.slot_groups and match is not None:
                    shifted = np.einsum("mjl,mkl->mkj", match.astype(np.float64), shifted)
                y[group.rows] = shifted.ravel()
        slack_rows = structure.groups["slack"].rows
        previous_slack = previous_y[slack_rows]
        out = np.empty_like(previous_slack)
        start = 0
        unused = -self.config.weights.slack * structure.slack_unit
        for slack_block in structure.layout.slack_blocks:
            size = slack_block.index.size
            moved = _advance_steps(
                previous_slack[start : start + size].reshape(slack_block.index.shape), shift
            )
            if slack_block.name in slotted_kinds and match is not None:
                carried = np.einsum("mjl,mkl->mkj", match.astype(np.float64), moved)
                moved = np.where(match.any(axis=2)[:, None, :], carried, unused)
            out[start : start + size] = moved.ravel()
            start += size
        y[slack_rows] = out
        return y


@dataclasses.dataclass(slots=True)
class _Cycle:
    """What one cycle accumulates on its way: bound, notes, timings and counts."""

    inputs: PlanInputs
    start: float
    s_bound: float
    notes: list[str] = dataclasses.field(default_factory=list)
    build_ms: float = 0.0
    solve_ms: float = 0.0
    iterations: int = 0
    sqp_done: int = 0
    deadline: float = math.inf  # time.perf_counter() by which the plan must be made
    cutoff: float = math.inf  # the last time to start more work (the deadline less a reserve)

    def elapsed_ms(self) -> float:
        """Time since the cycle began [ms]."""
        return (time.perf_counter() - self.start) * 1e3

    def past_deadline(self) -> bool:
        """Whether the cycle's deadline has passed."""
        return time.perf_counter() > self.deadline

    def past_cutoff(self) -> bool:
        """Whether the time to start more work (and still fall back in time) has passed."""
        return time.perf_counter() > self.cutoff

    def left_for(self, solve_ms: float) -> bool:
        """Whether another solve like the last (``solve_ms``) fits before the cutoff, twice."""
        return time.perf_counter() + 2e-3 * solve_ms < self.cutoff

    def timings(self) -> PlanTimings:
        """Build, solve and total time so far [ms]."""
        total = (time.perf_counter() - self.start) * 1e3
        return PlanTimings(build_ms=self.build_ms, solve_ms=self.solve_ms, total_ms=total)


_USABLE = (SolveStatus.SOLVED, SolveStatus.INACCURATE, SolveStatus.MAX_ITER)
_FAILED = {
    SolveStatus.INFEASIBLE: PlanStatus.FALLBACK_INFEASIBLE,
    SolveStatus.ERROR: PlanStatus.FALLBACK_SOLVER_ERROR,
}


def _precheck(
    config: MpcConfig, robots: RobotStates, samples: CrowdSamples
) -> tuple[str, float] | None:
    """Why planning is pointless this cycle (reason, clearance), or None.

    Only body contact makes planning pointless; a pedestrian inside the inflated margins is
    planned around with the margins dropped (:func:`sinav.mpc.terms.pedestrians.
    inflation_factors`). A robot faster than braking can bring under the limit in one step
    cannot be planned for either.
    """
    if samples.count:
        offsets = robots.positions[:, None] - samples.now[None]
        distance = np.sqrt(np.einsum("mpi,mpi->mp", offsets, offsets))
        robot, ped = np.unravel_index(int(np.argmin(distance)), distance.shape)
        closest = float(distance[robot, ped])
        if closest < config.collision_distance:
            return (
                f"pedestrian {int(samples.ids[ped])} inside the safety disc of robot "
                f"{int(robot)} ({closest:.3f} m < {config.collision_distance:.3f} m: "
                "body contact)",
                closest - config.collision_distance,
            )
    speed0 = robots.forward_speeds if config.model is RobotModel.UNICYCLE else robots.speeds
    reachable = float(np.max(speed0)) - config.braking_accel * config.dt
    if reachable > config.max_speed - config.constraint_margin:
        return (
            f"robot speed {float(np.max(speed0)):.3f} m/s cannot be brought under the limit "
            f"{config.max_speed} m/s in one step",
            math.inf,
        )
    return None


def _check_failure(
    result: SolveResult, reason: str, late: bool, solve_ms: float
) -> tuple[PlanStatus, str]:
    """Status and reason of a solver answer that failed the check."""
    # An unconverged iterate (deadline / iteration cap) is used only if it passes.
    if late:
        return (
            PlanStatus.FALLBACK_DEADLINE,
            f"solve stopped at the deadline ({solve_ms:.1f} ms) and its iterate "
            f"failed the check: {reason}",
        )
    if result.status is SolveStatus.MAX_ITER:
        return (
            PlanStatus.FALLBACK_SOLVER_ERROR,
            f"iteration cap reached and the iterate failed the check: {reason}",
        )
    return PlanStatus.FALLBACK_CHECK_FAILED, reason


def _advance_steps(part: np.ndarray, shift: int) -> np.ndarray:
    """``part`` (M, N, ...) moved ``shift`` steps earlier along axis 1, the last step repeated."""
    moved = part.copy()
    if shift:
        kept = max(part.shape[1] - shift, 0)
        moved[:, :kept] = part[:, shift:]
        moved[:, kept:] = part[:, -1:]
    return moved


def _unicycle_speed_floor(
    config: MpcConfig,
    robots: RobotStates,
    controls: np.ndarray,
    reference: np.ndarray,
    near: np.ndarray,
) -> np.ndarray:
    """Raise the linearisation speed of a unicycle to a floor by adding forward acceleration.

    At zero speed the unicycle's linearisation loses the effect of the heading on the position
    (``d p / d heading = v ...``), so a robot at rest would see no way to steer out of a
    pedestrian's path. Only the expansion point moves; the QP stays the model's linearisation
    there, and the plan is rolled out with the nonlinear model and checked. Applied only where
    the reference asks for motion or a pedestrian is within ``_EVASION_RANGE`` (not when
    holding at a goal in free space).
    """
    floor = min(_LIN_SPEED_FLOOR, 0.5 * config.max_speed)
    controls = controls.copy()
    speed = robots.forward_speeds.copy()
    moving = (np.linalg.norm(reference, axis=-1) > floor) | near[:, None]  # (M, N)
    for k in range(controls.shape[1]):
        wanted = (floor - speed) / config.dt
        controls[:, k, 0] = np.where(
            moving[:, k] & (speed + config.dt * controls[:, k, 0] < floor),
            np.minimum(config.max_accel, wanted),
            controls[:, k, 0],
        )
        speed = np.maximum(speed + config.dt * controls[:, k, 0], 0.0)
    return controls


_LIN_SPEED_FLOOR = 0.3  # [m/s]
_EVASION_RANGE = 3.0  # [m]


def _slot_ids(slots: np.ndarray, ids: np.ndarray) -> np.ndarray:
    """Track ids (M, K) of the pedestrians in the slots, -1 for empty slots."""
    if ids.size == 0:
        return np.full(slots.shape, -1, dtype=np.int64)
    return np.where(slots >= 0, ids[np.maximum(slots, 0)], -1)
