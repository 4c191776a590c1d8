"""Transporting a grasped block from its pickup pocket to the pre-place pose.

Two motions (paper, section IV-B):

1. *Lift*: straight up by ``lift`` (m) out of the pocket -- 3 or 6 cm more
   where the lifted configuration would still be within the transport's
   planning margin of something, such as a taller block in the next pocket
   (:data:`LIFT_RAISE`).  A pocketed block is
   sunk into the pickup table, so it starts in contact with its fixture;
   the lift is therefore checked *without* the held block's checks against
   the fixture (the paper's trick: "there are no obstacles above the pickup
   location").  The robot itself, and the held block against everything
   else, are still checked, with the small margin ``d_min_lift``.
2. *Transport*: RRT-connect with the attached block from the lifted
   configuration to a *pre-place* pose, ``preplace_offset`` (world frame, m)
   from the block's target pose, where the place policy takes over
   (default 0.3 m above the target, TCP pointing down), with margin
   ``d_min`` for the arm and the held block.

Both trajectories say how they were checked (:class:`skills.motion.Trajectory`
``margin``, the clearance certified everywhere: 1 mm for the lift, 3 mm for
the transport; ``held``, the :class:`tamp.world.Attachment` with the grasp
width; ``ignore_fixture`` for the lift), so a backend that validates them
again (the UR10's) checks them the way they were planned.

Frames: world = robot base frame; the grasp gives the block in the TCP
frame.  Units: metres, radians, seconds.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import replace
from typing import Any, cast

import numpy as np

from robots.kinematics import fk, ik_tcp
from skills.base import Failure, Skill, SkillResult
from skills.grasp import Grasp, tcp_line_deviation
from skills.motion import (
    DEFAULT_SETTINGS,
    PlannerSettings,
    certified,
    distance_fn,
    first_collision,
    plan_motion,
    time_parameterize,
    via_candidates,
)
from skills.timing import make_recheck, time_path
from tamp.backends.base import Backend
from tamp.world import Attachment, BuildState, PlanningWorld

LIFT_RAISE = 0.03
"""How much higher (m) each further try lifts a block out of its pocket when the lifted configuration
is still within the transport's planning margin of something (a taller block in the next pocket)."""
LIFT_TRIES = 3
"""Lift heights tried: ``lift``, then :data:`LIFT_RAISE` and twice that higher."""


class TransportSkill(Skill):
    """Lift a grasped block out of its pocket and carry it to the pre-place pose.

    ``lift`` (m): straight-up distance out of the pocket; ``d_min`` (m):
    margin for the transport; ``d_min_lift`` (m): margin of the lift's
    checks; ``preplace_offset`` (m, world): pre-place block position minus
    the target position; ``time_limit`` (s): for the whole plan;
    ``max_goals``: pre-place IK solutions tried with a full plan;
    ``settings``: planner settings; ``lift_step`` (m): the lift's check
    resolution; ``lift_speed``: fraction of the joint limits for the lift;
    ``clearance_cap`` (m): farthest distance the clearance-adaptive re-check
    measures; ``via_height`` (m): when the straight line fails, first try
    straight lines through configurations this much higher above the lifted
    block and the pre-place pose (0 disables); ``lift_segment`` (m): when
    given, the lift passes through IK solutions this far apart on the TCP's
    vertical line (one joint-space line over the whole lift strays from it by
    about a millimetre over 8 cm; a block slid out from between touching
    neighbours cannot afford that); ``seed`` makes planning repeatable.
    """

    name = "transport"

    def __init__(
        self,
        *,
        lift: float = 0.05,
        d_min: float = 0.005,
        d_min_lift: float = 0.002,
        preplace_offset: Sequence[float] = (0.0, 0.0, 0.3),
        time_limit: float = 3.0,
        max_goals: int = 4,
        settings: PlannerSettings = DEFAULT_SETTINGS,
        lift_step: float = 0.002,
        lift_speed: float = 0.25,
        clearance_cap: float = 0.05,
        via_height: float = 0.15,
        lift_segment: float | None = None,
        seed: int = 0,
    ) -> None:
        self.lift = lift
        self.d_min = d_min
        self.d_min_lift = d_min_lift
        self.preplace_offset = tuple(float(x) for x in preplace_offset)
        self.time_limit = time_limit
        self.max_goals = max_goals
        self.settings = settings
        self.lift_step = lift_step
        self.lift_speed = lift_speed
        self.clearance_cap = clearance_cap
        self.via_height = via_height
        if lift_segment is not None and not lift_segment > 0:
            raise ValueError(f"lift_segment must be positive, got {lift_segment!r}")
        self.lift_segment = lift_segment
        self.seed = seed

    def preplace_tcp(
        self, world: PlanningWorld, block_id: str, grasp: Grasp, target: np.ndarray | None = None
    ) -> np.ndarray:
        """TCP pose (4x4, world) at pre-place: the block at its target pose (or at ``target``, 4x4 world)
        moved by ``preplace_offset``."""
        T_block = np.asarray(world.structure.world_pose(block_id) if target is None else target, dtype=float).copy()
        T_block[:3, 3] += np.asarray(self.preplace_offset)
        return cast(np.ndarray, T_block @ grasp.T_block_tcp)

    def _lift(
        self,
        world: PlanningWorld,
        block_id: str,
        q0: np.ndarray,
        T_tcp: np.ndarray,
        lift: float,
        att: Attachment,
        weights: Any,
    ) -> tuple[np.ndarray, list[np.ndarray]] | SkillResult:
        """The straight lift by ``lift`` (m): (lifted configuration, path), or the failed result."""
        model = world.robot.robot
        Tf = world.robot.gripper.T_flange_tcp
        T_up = T_tcp.copy()
        T_up[2, 3] += lift
        ik_up = ik_tcp(T_up, Tf, model, seed=q0)
        q_up = ik_up.nearest(q0)
        if q_up is None or float(np.max(np.abs(q_up - q0))) > 0.5:
            return SkillResult.fail(
                self.name,
                Failure.NO_IK,
                f"no IK solution {lift * 1000:.0f} mm above the grasp of block {block_id!r}: "
                f"{ik_up.reason or 'only on another arm branch'}",
            )
        lift_path = [q0, q_up]
        if self.lift_segment is not None:
            n = max(1, math.ceil(lift / self.lift_segment - 1e-9))
            lift_path = [q0]
            for k in range(1, n):
                T_k = T_tcp.copy()
                T_k[2, 3] += lift * k / n
                q_k = ik_tcp(T_k, Tf, model, seed=lift_path[-1]).nearest(lift_path[-1])
                if q_k is None or float(np.max(np.abs(q_k - lift_path[-1]))) > 0.5:
                    return SkillResult.fail(self.name, Failure.NO_IK,
                                            f"no IK solution on the straight lift of block {block_id!r}")  # fmt: skip
                lift_path.append(q_k)
            lift_path.append(q_up)
        lift_cf = world.collision_fn(margin=self.d_min_lift, held=att, ignore_fixture=True)
        bad = first_collision(lift_path, lift_cf, weights=weights, step=self.lift_step)
        if bad is not None:
            why = world.describe_collisions(bad[1], margin=self.d_min_lift, held=att, ignore_fixture=True)
            failure = Failure.START_IN_COLLISION if np.allclose(bad[1], q0) else Failure.NO_PATH
            return SkillResult.fail(
                self.name, failure, f"the lift of block {block_id!r} out of its pocket is blocked: {why}"
            )
        return q_up, lift_path

    def plan(
        self,
        world: PlanningWorld,
        state: BuildState,
        block_id: str,
        *,
        grasp: Grasp | SkillResult | None = None,
        target: np.ndarray | None = None,
        goal_check: Callable[[np.ndarray], str] | None = None,
    ) -> SkillResult:
        """Plan lift and transport of ``block_id``, held with ``grasp``, from ``state``.

        ``target`` (4x4, world): carry the block above this pose instead of its target (a put-down
        in the regrasp area, :mod:`skills.regrasp`); ``goal_check``: why a pre-place configuration will
        not do for what follows (``""``: it will), e.g. its descent hits the table on that arm branch.

        ``grasp`` is a :class:`~skills.grasp.Grasp` or the successful result of
        :class:`~skills.grasp.GraspSkill`.  ``state.q`` must be the grasp
        configuration; if ``state.held`` is ``None`` the block is taken as held.
        The result's ``trajectories`` are (lift, transport), ``q_goal`` the
        pre-place configuration, ``data["T_world_tcp"]`` the pre-place TCP
        pose, ``data["state_after"]`` the build state at pre-place.
        """
        t0 = time.perf_counter()
        if grasp is None:
            return SkillResult.fail(self.name, Failure.BAD_REQUEST, f"transport of block {block_id!r} needs its grasp")
        if isinstance(grasp, SkillResult):
            if not grasp.success:
                return SkillResult.fail(self.name, Failure.BAD_REQUEST, f"the grasp failed: {grasp.reason}")
            grasp = cast(Grasp, grasp.data["grasp"])
        try:
            world.block_type(block_id)
        except KeyError as exc:
            return SkillResult.fail(self.name, Failure.BAD_REQUEST, str(exc).strip("\"'"))
        if state.held is None:
            state = state.with_held(block_id, grasp.T_tcp_block)
        elif state.held != block_id:
            return SkillResult.fail(
                self.name, Failure.BAD_REQUEST, f"the gripper holds block {state.held!r}, not {block_id!r}"
            )
        if block_id in state.placed:
            return SkillResult.fail(self.name, Failure.BAD_REQUEST, f"block {block_id!r} is already placed")
        world.sync(state)
        robot = world.robot
        model = robot.robot
        lower, upper = np.asarray(model.q_lower), np.asarray(model.q_upper)
        att = Attachment(block_id, grasp.T_tcp_block, width=grasp.width)
        world.set_opening(grasp.width)
        weights = world.sweep_radii(att)
        q0 = np.asarray(state.q, dtype=float)
        Tf = robot.gripper.T_flange_tcp

        # 1. Lift straight up, without the held block's checks against its fixture.  Higher where the
        # lifted configuration is still within the transport's planning margin of something (a taller
        # block in the next pocket: a 5 cm lift left a brick's open fingers at an SL block's top edge).
        step = self.settings.step
        plan_margin = self.d_min + step / 2
        plan_cf = world.collision_fn(margin=plan_margin, held=att)
        T_tcp = fk(q0, model) @ Tf
        lifts = [self.lift + k * LIFT_RAISE for k in range(LIFT_TRIES)]
        for n_lift, lift in enumerate(lifts):
            lifted = self._lift(world, block_id, q0, T_tcp, lift, att, weights)
            if isinstance(lifted, SkillResult):
                if n_lift == 0:
                    return lifted
                break  # no higher lift; go on with the last one that was possible
            q_up, lift_path = lifted
            used_lift = lift
            if not plan_cf(q_up):
                break

        # 2. Transport to pre-place with the attached block.
        check_cf = world.collision_fn(margin=self.d_min, held=att)
        T_pre = self.preplace_tcp(world, block_id, grasp, target)
        ik_pre = ik_tcp(T_pre, Tf, model, seed=q_up)
        if not ik_pre.reachable:
            x, y, z = T_pre[:3, 3]
            return SkillResult.fail(
                self.name,
                Failure.NO_IK,
                f"no IK solution for the pre-place pose of block {block_id!r} (TCP at "
                f"({x:.3f}, {y:.3f}, {z:.3f}) m): {ik_pre.reason}",
            )
        goals = sorted(ik_pre.solutions, key=lambda q: distance_fn(q_up, q))
        free = [q for q in goals if not plan_cf(q)]
        if not free:
            why = world.describe_collisions(goals[0], margin=plan_margin, held=att)
            return SkillResult.fail(
                self.name,
                Failure.GOAL_IN_COLLISION,
                f"every IK solution at the pre-place pose of block {block_id!r} is in collision ({why})",
            )
        if goal_check is not None:
            whys = [goal_check(q) for q in free]
            if all(whys):
                return SkillResult.fail(
                    self.name,
                    Failure.GOAL_IN_COLLISION,
                    f"no IK solution at the pre-place pose of block {block_id!r} will do ({whys[0]})",
                )
            free = [q for q, why in zip(free, whys, strict=True) if not why]
        # First the straight line and via points to each goal (cheap), then RRT-connect.
        last = None
        t_motion = time.perf_counter()
        tries = [(k, q, False) for k, q in enumerate(free[: self.max_goals])]
        tries += [(k, q, True) for k, q in enumerate(free[: self.max_goals])]
        for k, q_goal, rrt in tries:
            left = self.time_limit - (time.perf_counter() - t0)
            if left <= 0:
                break
            s = replace(
                self.settings,
                time_limit=min(self.settings.time_limit, left),
                fine_step=min(self.settings.fine_step, self.d_min),
                rrt=rrt,
            )
            m = plan_motion(
                q_up,
                q_goal,
                plan_cf,
                check_cf,
                lower=lower,
                upper=upper,
                weights=weights,
                settings=s,
                seed=self.seed + 31 * k,
                describe=lambda q: world.describe_collisions(q, margin=plan_margin, held=att),
                clearance_fn=world.clearance_fn(cap=self.clearance_cap, held=att),
                d_min=self.d_min,
                via=via_candidates(q_up, q_goal, self.via_height, Tf) if self.via_height else (),
            )
            if m.path is not None:  # m.success
                vel, acc = np.asarray(model.vel_max), np.asarray(model.acc_max)
                try:
                    # Each carries the clearance it is certified to keep everywhere (the check's
                    # margin less half its resolution) and the held block, for a backend that
                    # validates again; the lift without the held block's fixture checks.
                    tr_lift = time_parameterize(lift_path, vel * self.lift_speed, acc * self.lift_speed)
                    tr_lift = tr_lift.checked_with(
                        margin=certified(self.d_min_lift, self.lift_step), held=att, ignore_fixture=True
                    )
                    # Timed as the settings say; a toppra trajectory's executed path is re-checked
                    # exactly like the planned one (same clearance, d_min and resolution).
                    recheck = make_recheck(
                        weights=weights,
                        fine_step=s.fine_step,
                        clearance_fn=world.clearance_fn(cap=self.clearance_cap, held=att),
                        d_min=self.d_min,
                    )
                    tr = time_path(m.path, vel, acc, timing=s.timing, recheck=recheck, weights=weights)
                    tr = tr.checked_with(margin=certified(self.d_min, s.fine_step), held=att)
                except ValueError as exc:
                    return SkillResult.fail(self.name, Failure.TIMING, str(exc))
                stats = {
                    "lift_m": used_lift,
                    "lift_tcp_deviation_m": max(
                        tcp_line_deviation(world, a, b) for a, b in itertools.pairwise(lift_path)
                    ),
                    "transport": m.stats,
                    "goal_index": k,
                    "rrt_pass": rrt,
                    "planner": s.algorithm,
                    "solved_by": "direct" if m.stats.get("direct") else "via" if m.stats.get("via") else s.algorithm,
                    "plan_s": time.perf_counter() - t_motion,
                    "total_s": time.perf_counter() - t0,
                }
                return SkillResult.ok(
                    self.name,
                    (tr_lift, tr),
                    q_goal=np.asarray(m.path[-1]),
                    stats=stats,
                    block_id=block_id,
                    q_lift=q_up,
                    T_world_tcp=T_pre,
                    attachment=att,
                    state_after=state.with_q(tuple(m.path[-1])),
                )
            last = m
            if m.failure == Failure.START_IN_COLLISION:
                break
        if last is None:
            return SkillResult.fail(
                self.name, Failure.NO_PATH, f"no time left to plan the transport of block {block_id!r}"
            )
        return SkillResult.fail(
            self.name,
            last.failure or Failure.NO_PATH,
            f"transport of block {block_id!r}: {last.reason}",
            stats={"transport": last.stats, "total_s": time.perf_counter() - t0},
        )

    def execute(self, result: SkillResult, backend: Backend) -> SkillResult:
        """Run the lift and the transport; raises :class:`tamp.errors.PlanningError` for a failed result."""
        result.raise_for_failure()
        for traj in result.trajectories:
            backend.execute_trajectory(traj)
        return result

    @staticmethod
    def next_state(result: SkillResult) -> Any:
        """The build state after executing ``result``: at pre-place, the block still held."""
        result.raise_for_failure()
        return result.data["state_after"]
