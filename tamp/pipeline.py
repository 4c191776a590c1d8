"""The build pipeline: spec -> graph -> order -> grasp, transport, place per step.

:func:`build` runs a whole structure on a backend.  After every step the build
state is updated from what the backend observes (in simulation the actual
block poses, so an error in one block is seen by the next; on the real arm,
which cannot see blocks, the target poses).  A skill that fails to plan is
retried with another planner seed, a bounded number of times; a build that
cannot continue stops with the arm at rest and says which block and why.
A structure with more blocks than pickup pockets is built batch by batch,
the pickup table refilled in between (``_Batches``: by the simulator, or by
the operator through ``BuildOptions.on_refill``).

Frames: world = robot base frame.  Units: metres, radians, seconds.
"""

from __future__ import annotations

import math
import re
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image
from tqdm import tqdm

from robots.kinematics import fk, ik
from skills.base import Skill, SkillResult
from skills.grasp import Grasp, GraspSkill
from skills.motion import time_parameterize
from skills.place import PlaceSkill, descent_check
from skills.regrasp import PUT_DOWN_HEIGHT, PutDownSkill, RegraspPlan, plan_all
from skills.sequence import add_block_skills
from skills.transport import TransportSkill
from tamp.analysis import Layout, supports
from tamp.backends.base import Backend, ObservesBlocks, RefillsPickup, Renders, ValidatesTrajectories, require
from tamp.blocks import BlockType
from tamp.errors import BackendError, BuildStopped, Interrupted, TampError
from tamp.graph import AddBlock
from tamp.order import construction_order
from tamp.plan import with_batch
from tamp.report import DISTURBED_MM, BlockOutcome, BuildReport, SkillOutcome
from tamp.structure import Structure
from tamp.world import BuildState, PlanningWorld

SUCCESS_POS_MM = 5.0
SUCCESS_ROT_DEG = 3.0
UNSTICK_M = 0.006
"""A block picked up again is first eased this far (m) straight up off what it stands on."""
GRIP_LOST_M = 0.003
"""Fingers closed this much (m) past the grasp's width hold nothing."""


def rotation_error_deg(A: np.ndarray, B: np.ndarray) -> float:
    """Angle (deg) of the rotation between two poses' orientations."""
    R = A[:3, :3].T @ B[:3, :3]
    c = max(-1.0, min(1.0, (np.trace(R) - 1.0) / 2.0))
    return math.degrees(math.acos(c))


@dataclass(frozen=True)
class BuildEvent:
    """What :func:`build` tells ``BuildOptions.on_event`` as it goes (a viewer, a recorder).

    ``kind`` and its ``data``: ``"plan"`` (``order``: the block ids), ``"skill"``
    (``block``'s ``skill`` is about to run), ``"trajectory"`` (a
    :class:`skills.motion.Trajectory` ``trajectory`` of ``block``'s ``skill`` is
    about to be executed), ``"placed"`` (``pose``: 4x4 world pose of ``block``
    as observed, its target where nothing is observed; ``outcome``: its
    :class:`tamp.report.BlockOutcome`; ``q``: the arm's joints, rad),
    ``"done"`` (``report``: the finished :class:`tamp.report.BuildReport`).
    The callback runs in the build's thread and must not raise.
    """

    kind: str
    block: str | None = None
    skill: str | None = None
    data: dict[str, Any] = field(default_factory=dict)


@dataclass
class BuildOptions:
    """Knobs of :func:`build` (all have working defaults)."""

    max_attempts: int = 3
    place_policy: str = "scripted"  # "scripted", "td3" (shipped policy), or a path to an SB3 zip
    seed: int = 0
    progress: bool = True
    render_dir: Path | None = None
    gif_every_s: float = 0.25
    on_step: Callable[[str, str], None] | None = None  # (block id, skill name) before each skill
    on_event: Callable[[BuildEvent], None] | None = None  # plan, skill, trajectory, placed, done (BuildEvent)
    observe_blocks: bool | None = None  # None: where the backend can (tamp.backends.base.ObservesBlocks)
    uncertainty: str = "none"  # a preset of skills.placing.uncertainty: how far off the simulated cell is
    place_estimator: str | None = None  # what a hand-written placer reads: "none" or "kalman" (None: the policy's)
    trust_policy: bool = False  # load a user's SB3 zip that can only be unpickled (it may run code)
    planner: str = "rrt_connect"  # the transport's search algorithm: a key of skills.motion.PLANNERS
    # (batch, [(block id, pocket number or None, (x, y) world)]) when the pickup table is refilled
    on_refill: Callable[[int, list[tuple[str, int | None, tuple[float, float]]]], None] | None = None
    tolerance_mm: float = SUCCESS_POS_MM  # a block placed farther (mm) from its target is outside tolerance
    tolerance_deg: float = SUCCESS_ROT_DEG  # ... or turned more (deg)
    max_repairs: int = 2  # re-placements per build step before the build stops (see build)
    grip_check: bool = False  # stop when the closed fingers hold nothing (a gripper that measures its width)
    timing: str = "rest_to_rest"  # free-space motions: "rest_to_rest" (ruckig) or "toppra" (skills.timing)
    extra: dict[str, Any] = field(default_factory=dict)


def _skill_outcome(name: str, res: SkillResult | None, exec_s: float = 0.0) -> SkillOutcome:
    plan_s = float(res.stats.get("total_s", res.stats.get("plan_s", 0.0))) if res is not None else 0.0
    return SkillOutcome(name, bool(res), "" if res else (res.reason if res is not None else ""), round(plan_s, 4),
                        round(exec_s, 3))  # fmt: skip


def build(
    structure: Structure,
    backend: Backend,
    *,
    order: Sequence[AddBlock] | None = None,
    options: BuildOptions | None = None,
    gripper: str = "rh_p12_rn",
) -> BuildReport:
    """Build ``structure`` on ``backend``.

    ``order`` is a sequence of ``AddBlock`` steps (default: the construction
    order).  Returns the :class:`BuildReport`; never raises for a failed
    skill (the report says what failed).  A fault of the backend
    (:class:`BackendError`: protective or emergency stop, lost connection,
    stopped script), Ctrl-C (``KeyboardInterrupt``) or
    :class:`tamp.errors.Interrupted` (SIGTERM, see :mod:`tamp.build`) in any
    phase stops the arm and raises :class:`tamp.errors.BuildStopped`
    carrying the partial report (completed blocks, the block and skill that
    was interrupted, the fault, the arm's joints where they can be read).  Blocks are observed after each
    placement where the backend can (:class:`tamp.backends.base.ObservesBlocks`)
    unless ``options.observe_blocks`` is False; a backend that validates
    trajectories (:class:`tamp.backends.base.ValidatesTrajectories`) is given
    the planning world.
    """
    opt = options or BuildOptions()
    observe = isinstance(backend, ObservesBlocks) and opt.observe_blocks is not False
    t_wall = time.perf_counter()
    steps = order if order is not None else construction_order(structure)
    ids = [s.block_id for s in steps]
    report = BuildReport(spec=str(structure.source), backend=backend.name, order=ids, errors_measured=observe,
                         place_policy=opt.place_policy, planner=opt.planner, uncertainty=opt.uncertainty,
                         place_estimator=opt.place_estimator or "none")  # fmt: skip
    place = PlaceSkill(policy=opt.place_policy, uncertainty=opt.uncertainty, seed=opt.seed,
                       trust_policy=opt.trust_policy, estimator=opt.place_estimator)  # fmt: skip
    batches = _Batches(structure, ids, opt)  # before anything moves: a misfit order is an error
    renderer = _Renderer(backend, opt) if opt.render_dir else None
    state = BuildState(q=tuple(backend.joint_positions()))
    bar = _progress(ids, opt.progress)
    world = PlanningWorld(structure, gripper=gripper)
    try:
        regrasps = plan_all(structure, gripper=world.robot.gripper)  # before anything moves
    except TampError:
        world.close()
        raise
    at_place: dict[str, np.ndarray] = {}  # observed pose of each placed block right after its placement
    if isinstance(backend, ValidatesTrajectories):
        backend.use_planning_world(world)  # the ur10 backend validates every trajectory against it
    stopped: BuildStopped | None = None
    resting_on = _resting_on(structure)
    _emit(opt, "plan", order=list(ids))
    try:
        for i, bid in enumerate(ids):
            if batches.needs_refill(bid):
                world = batches.refill(bid, backend, world, state, gripper)
            out = BlockOutcome(bid)
            report.blocks.append(out)
            if bid in regrasps:
                turned = _reorient(backend, world, state, bid, out, regrasps[bid], opt, bar, observe)
                if turned is None:
                    state = state.with_q(tuple(backend.joint_positions()))
                else:
                    state = _add_block(backend, world, turned, bid, out, place, opt, bar, observe, regrasp=True)
            else:
                state = _add_block(backend, world, state, bid, out, place, opt, bar, observe)
            if out.pos_err_mm is not None:
                at_place[bid] = np.asarray(state.placed[bid], dtype=float)
            if observe and bid in at_place:
                state = _check_and_repair(backend, world, state, bid, report, at_place, resting_on, place, opt,
                                          bar)  # fmt: skip
            if renderer:
                renderer.step_png(i, bid)
            if report.check_stop is not None:
                _stop(backend)
                break
            if not out.success and out.pos_err_mm is None:
                report.message = f"stopped at block {bid!r}: {out.reason}"
                report.check_stop = {"block": bid, "placing": bid, "pos_err_mm": None, "rot_err_deg": None,
                                     "moved_mm": None, "repairs": 0, "reason": out.reason}  # fmt: skip
                break
        else:
            report.message = ""
        if observe and isinstance(backend, ObservesBlocks):
            _final_errors(structure, backend, report, at_place)
    except (BackendError, KeyboardInterrupt, Interrupted) as exc:
        # Whatever stopped it, the arm stops and the partial report says where and why.
        _stop(backend)
        stopped = _stopped(report, backend, bar, exc)
    finally:
        world.close()
        bar.close(completed=stopped is None)
        if renderer:
            renderer.finish()
        report.finish()
        report.wall_s = round(time.perf_counter() - t_wall, 2)
        _emit(opt, "done", report=report)
    if stopped is not None:
        raise stopped
    return report


class _Batches:
    """Refills of the pickup table between batches, for a structure with more blocks than pockets.

    The structure given to :func:`build` shows the first batch on the table
    (:func:`tamp.plan.batched`); before the first block of each later batch
    the table is refilled: by the backend where it can
    (:class:`tamp.backends.base.RefillsPickup`, the simulator), else by the
    operator through ``options.on_refill``, which returns once the blocks
    are in their pockets.  The planning world is made again with that batch
    on the table.
    """

    def __init__(self, structure: Structure, ids: Sequence[str], opt: BuildOptions) -> None:
        self.structure, self.opt = structure, opt
        scene = structure.scene
        self.n = len(scene.batches())
        self.loaded = scene.loaded_batch
        if self.n <= 1:
            return
        if self.loaded is None:
            raise TampError(
                f"{structure.source}: {len(ids)} blocks in {self.n} batches of pickup pockets, and the structure "
                "does not say which batch is on the table; build the structure that tamp.plan.plan_structure "
                "returns (or tamp.plan.batched(structure, order))"
            )
        seen = [scene.batch_of(b) for b in ids]
        if any(b < a for a, b in zip(seen, seen[1:], strict=False)) or (seen and seen[0] != self.loaded):
            raise TampError(
                f"{structure.source}: the build order does not take the pickup batches one after the other "
                f"(batches {seen}); plan the structure with this order (tamp.plan.batched(structure, order))"
            )

    def needs_refill(self, bid: str) -> bool:
        return self.n > 1 and self.structure.scene.batch_of(bid) != self.loaded

    def refill(  # noqa: PLR0913 - the build's working set, passed explicitly
        self, bid: str, backend: Backend, world: PlanningWorld, state: BuildState, gripper: str
    ) -> PlanningWorld:
        """Refill the table with ``bid``'s batch; the planning world that shows it (the old one is closed)."""
        batch = self.structure.scene.batch_of(bid)
        view = with_batch(self.structure, batch)
        blocks = view.scene.batches()[batch]
        xy = view.scene.pocket_assignment()
        pockets = [(b, view.scene.pocket_index(b), xy[b]) for b in blocks]
        if isinstance(backend, RefillsPickup):
            backend.refill_pickup({b: np.asarray(view.pocket_pose(b), dtype=float) for b in blocks})
            if self.opt.on_refill is not None:
                self.opt.on_refill(batch, pockets)  # told, nothing to do
        elif self.opt.on_refill is not None:
            self.opt.on_refill(batch, pockets)  # the operator puts the blocks in, then it returns
        else:
            raise BackendError(
                f"batch {batch + 1} of {self.n} must be put on the pickup table, the {backend.name} backend cannot "
                "do it and no one was asked (BuildOptions.on_refill)"
            )
        self.loaded = batch
        world.close()
        world = PlanningWorld(view, gripper=gripper)
        if isinstance(backend, ValidatesTrajectories):
            backend.use_planning_world(world)
        world.sync(state.with_q(tuple(backend.joint_positions())))
        return world


def _stopped(report: BuildReport, backend: Backend, bar: _progress, exc: BaseException) -> BuildStopped:
    """Record in ``report`` the block and skill that ``exc`` interrupted; the error the build raises."""
    block, skill = bar.current, bar.skill
    if isinstance(exc, KeyboardInterrupt):
        fault, status = "interrupted by the operator (Ctrl-C)", 130
    elif isinstance(exc, Interrupted):
        fault, status = str(exc), exc.exit_status
    else:
        fault, status = " ".join(str(exc).split()), 2
    where = f"block {block!r} during {skill}" if block is not None else "before the first block"
    report.message = f"stopped at {where}: {fault}"
    q: list[float] | None
    try:
        q = [round(float(x), 5) for x in backend.joint_positions()]
    except (TampError, OSError, RuntimeError):
        q = None
    report.stopped = {"block": block, "skill": skill, "fault": fault, "fault_type": type(exc).__name__,
                      "q": q, "exit_status": status}  # fmt: skip
    return BuildStopped(report.message, report=report, block=block, skill=skill, fault=fault, exit_status=status)


def _add_block(  # noqa: PLR0913 - the build's working set, passed explicitly
    backend: Backend,
    world: PlanningWorld,
    state: BuildState,
    bid: str,
    out: BlockOutcome,
    place: PlaceSkill,
    opt: BuildOptions,
    bar: _progress,
    observe: bool,
    *,
    regrasp: bool = False,
) -> BuildState:
    """Grasp, transport and place one block; returns the new build state.

    ``regrasp``: the block is placed already (``state.placed``, where it was
    observed) and is picked up from there to be placed again (a repair).
    """
    structure = world.structure
    others = BuildState({k: v for k, v in state.placed.items() if k != bid}, None, state.q, None)
    for attempt in range(opt.max_attempts):
        out.attempts += 1
        seed = opt.seed + 101 * attempt + (7919 * (out.repairs + 1) if regrasp else 0)
        state = state.with_q(tuple(backend.joint_positions()))
        world.sync(state)
        _announce(bar, opt, bid, "grasp")
        grasp_skill, transport, place = add_block_skills(seed=seed, place=place, regrasp=regrasp, planner=opt.planner,
                                                         timing=opt.timing)  # fmt: skip
        g = grasp_skill.plan(world, state, bid)
        out.skills.append(_skill_outcome("grasp", g))
        if not g:
            out.reason = f"grasp: {g.reason}"
            if g.data.get("at_target"):
                break  # no grasp fits among the placed blocks: another seed will not change that
            continue
        _execute_motion(backend, opt, out, bid, "grasp", grasp_skill, g)
        # A placed block rests on its support (and may touch its neighbours): eased up first, so that
        # transport's lift starts clear of what it stood on.
        held_state, lost = _take_hold(backend, world, g, others, opt, ease_up=regrasp)
        if lost:
            out.reason = f"grasp: {lost}"
            _put_back(backend, g, world, state)
            continue
        _announce(bar, opt, bid, "transport")
        tr = transport.plan(world, held_state, bid, grasp=g, goal_check=descent_check(world, bid, g.data["grasp"]))
        out.skills.append(_skill_outcome("transport", tr))
        out.skills[-1].planner = transport.settings.algorithm
        out.skills[-1].solved_by = tr.stats.get("solved_by")
        if not tr:
            out.reason = f"transport: {tr.reason}"
            _put_back(backend, g, world, state)
            continue
        _execute_motion(backend, opt, out, bid, "transport", transport, tr)
        _announce(bar, opt, bid, "place")
        t0 = time.perf_counter()
        # The placed blocks as observed (the grasp's state), the arm where transport left it.
        at_preplace = TransportSkill.next_state(tr)
        at_preplace = BuildState(dict(others.placed), at_preplace.held, tuple(backend.joint_positions()),
                                 at_preplace.T_tcp_held)  # fmt: skip
        pp = place.plan(world, at_preplace, bid, grasp=g.data["grasp"])
        pr = place.execute(pp, backend) if pp else pp
        out.skills.append(_skill_outcome("place", pr, time.perf_counter() - t0))
        out.skills[-1].controller = pr.data.get("controller")
        # One look at the blocks after the placement serves the new block's error and the build state.
        poses = backend.block_poses() if observe and isinstance(backend, ObservesBlocks) else {}
        T_obs = np.asarray(poses[bid]) if bid in poses else np.asarray(structure.world_pose(bid))
        tol_mm, tol_deg = opt.tolerance_mm, opt.tolerance_deg
        if observe:
            out.pos_err_mm = round(float(np.linalg.norm(T_obs[:3, 3] - structure.world_pose(bid)[:3, 3])) * 1000, 3)
            out.rot_err_deg = round(rotation_error_deg(T_obs, structure.world_pose(bid)), 3)
            out.pos_err_mm_at_place, out.rot_err_deg_at_place = out.pos_err_mm, out.rot_err_deg
            out.success = bool(pr) and out.pos_err_mm <= tol_mm and out.rot_err_deg <= tol_deg
            out.reason = "" if out.success else (f"place: {pr.reason}" if not pr else
                                                 f"placed outside {tol_mm:g} mm / {tol_deg:g} deg")  # fmt: skip
        else:
            # Nothing can be measured (the real arm cannot see blocks): the errors stay None
            # and the block counts as placed when every skill ran without an error and what the
            # arm can feel agrees (the contact at release, see _release_check).
            out.success = bool(pr)
            out.reason = "" if pr else f"place: {pr.reason}"
            if pr:
                off = _release_check(pr, opt)
                if off:
                    out.success, out.reason = False, off
        new = others.with_placed(bid, T_obs, q=tuple(backend.joint_positions()))
        if observe:  # (observe is set only for a backend that ObservesBlocks)
            new = _with_observed(new, poses)
        _emit(opt, "placed", bid, pose=T_obs, outcome=out, q=new.q)
        world.sync(new)  # placed where observed (at its target where nothing is observed), nothing held
        return new
    out.success = False
    return state


def _reorient(  # noqa: PLR0913 - the build's working set, passed explicitly
    backend: Backend,
    world: PlanningWorld,
    state: BuildState,
    bid: str,
    out: BlockOutcome,
    plan: RegraspPlan,
    opt: BuildOptions,
    bar: _progress,
    observe: bool,
) -> BuildState | None:
    """Put ``bid`` down in the regrasp area once per put-down of ``plan`` (:mod:`skills.regrasp`): grasp it
    from above (in its pocket, then where it was put down), carry it above the put-down pose, set it down,
    let go.  Returns the build state with it standing there (observed where the backend can see it), or
    ``None`` when a put-down cannot be planned (``out.reason`` says why; the block is where it was, or in
    the gripper above the area when only the put-down itself failed)."""
    for k, pd in enumerate(plan.put_downs):
        others = BuildState({b: T for b, T in state.placed.items() if b != bid}, None, state.q, None)
        done = False
        for attempt in range(opt.max_attempts):
            out.attempts += 1
            seed = opt.seed + 101 * attempt + 4999 * (k + 1)
            state = state.with_q(tuple(backend.joint_positions()))
            world.sync(state)
            _announce(bar, opt, bid, "grasp")
            skill = GraspSkill(seed=seed, candidates=_fixed(pd.grasps), regrasp=k > 0)
            g = skill.plan(world, state, bid)
            out.skills.append(_skill_outcome("grasp", g))
            if not g:
                out.reason = f"regrasp {k + 1}: grasp: {g.reason}"
                continue
            _execute_motion(backend, opt, out, bid, "grasp", skill, g)
            # After the first put-down it stands on the place table: eased up first.
            held_state, lost = _take_hold(backend, world, g, others, opt, ease_up=k > 0)
            if lost:
                out.reason = f"regrasp {k + 1}: grasp: {lost}"
                _put_back(backend, g, world, state)
                continue
            chosen = g.data["grasp"]
            T_down = next(T for gg, T in pd.options if gg is chosen)
            _announce(bar, opt, bid, "transport")
            transport = TransportSkill(seed=seed, preplace_offset=(0.0, 0.0, PUT_DOWN_HEIGHT))
            check = PutDownSkill.descent_check(world, bid, chosen, T_down)
            tr = transport.plan(world, held_state, bid, grasp=g, target=T_down, goal_check=check)
            out.skills.append(_skill_outcome("transport", tr))
            if not tr:
                out.reason = f"regrasp {k + 1}: transport to the regrasp area: {tr.reason}"
                _put_back(backend, g, world, state)
                continue
            _execute_motion(backend, opt, out, bid, "transport", transport, tr)
            _announce(bar, opt, bid, "put_down")
            at = TransportSkill.next_state(tr).with_q(tuple(backend.joint_positions()))
            put = PutDownSkill()
            pr = put.plan(world, at, bid, grasp=chosen, T_world_block=T_down)
            if not pr:
                out.skills.append(_skill_outcome("put_down", pr))
                out.reason = f"regrasp {k + 1}: put_down: {pr.reason}"
                return None
            pr = put.execute(pr, backend)
            out.skills.append(_skill_outcome("put_down", pr, float(pr.data.get("exec_s", 0.0))))
            poses = backend.block_poses() if observe and isinstance(backend, ObservesBlocks) else {}
            T_obs = np.asarray(poses[bid], dtype=float) if bid in poses else np.asarray(T_down, dtype=float)
            state = BuildState({**others.placed, bid: T_obs}, None, tuple(backend.joint_positions()), None)
            if observe:
                state = _with_observed(state, poses)
            world.sync(state)
            entry = {**_put_down_entry(pd, chosen, T_down), "observed_at": [round(float(v), 4) for v in T_obs[:3, 3]]}
            if observe:
                entry["rot_err_deg"] = round(rotation_error_deg(T_obs, T_down), 3)
            out.regrasps.append(entry)
            done = True
            break
        if not done:
            return None
    out.reason = ""
    return state


def _fixed(grasps: list[Grasp]) -> Callable[[BlockType], list[Grasp]]:
    """A ``candidates`` function for :class:`GraspSkill` that gives these grasps whatever the type."""
    return lambda _bt: list(grasps)


def _put_down_entry(pd: Any, grasp: Any, T: np.ndarray) -> dict[str, Any]:
    """A put-down as the report lists it: the rest's face and roll/pitch/yaw, the grasp, where (m, world)."""
    return {"rest": pd.rest.name(), "rest_rpy_deg": list(pd.rest.rpy_deg), "grasp_approach": grasp.approach,
            "grasp_closing": grasp.closing, "at": [round(float(v), 4) for v in T[:3, 3]]}  # fmt: skip


def _execute_motion(  # noqa: PLR0913 - the build's working set, passed explicitly
    backend: Backend, opt: BuildOptions, out: BlockOutcome, bid: str, name: str, skill: Skill, result: SkillResult
) -> None:
    """Run a planned grasp or transport: its trajectories to the viewer, then on the backend; the time they
    take goes into the outcome's last skill entry (the one for ``result``)."""
    _emit_trajectories(opt, bid, name, result)
    skill.execute(result, backend)
    out.skills[-1].exec_s = round(sum(tr.duration for tr in result.trajectories), 3)


def _take_hold(
    backend: Backend, world: PlanningWorld, g: SkillResult, others: BuildState, opt: BuildOptions, *, ease_up: bool
) -> tuple[BuildState, str]:
    """After an executed grasp: the build state with the block in the gripper (no longer where it stood),
    synced into the planning world (the ur10 backend validates against it), and why the grip is lost
    ("" when held).  ``ease_up``: the block stood on something it may stick to, so it is first lifted
    straight off it (:func:`_unstick`)."""
    held = GraspSkill.next_state(g)
    held_state = BuildState(others.placed, held.held, tuple(backend.joint_positions()), held.T_tcp_held)
    world.sync(held_state)
    lost = _grip_lost(backend, g, opt)
    if ease_up and not lost:
        lost = _unstick(backend, world)
        held_state = held_state.with_q(tuple(backend.joint_positions()))
        world.sync(held_state)
    return held_state, lost


def _grip_lost(backend: Backend, grasp: SkillResult, opt: BuildOptions) -> str:
    """Why the gripper, closed on the block, holds nothing (its fingers closed past the block), or "".

    Only with ``opt.grip_check`` (a gripper that measures its fingers: not
    the ur10 backend's ``fake`` one, which reports the commanded width).
    """
    if not opt.grip_check:
        return ""
    width = float(grasp.data["grasp"].width)
    now = float(backend.gripper_width())
    if now < width - GRIP_LOST_M:
        return (f"the gripper closed to {now * 1000:.1f} mm on a {width * 1000:.1f} mm grasp: the block is not "
                "in the fingers")  # fmt: skip
    return ""


def _unstick(backend: Backend, world: PlanningWorld, lift: float = UNSTICK_M) -> str:
    """Lift the held block straight up by ``lift`` (m), slowly; why not, or "".

    Nothing rests on a block that is picked up again (see :func:`_check_and_repair`), and the
    grasp's approach came straight down to it, so the straight line back up is the way it came.
    """
    q = np.asarray(backend.joint_positions(), dtype=float)
    T = fk(q)
    T[2, 3] += lift
    q_up = ik(T, seed=q).nearest(q)
    if q_up is None or float(np.max(np.abs(q_up - q))) > 0.2:
        return f"no straight lift of {lift * 1000:.0f} mm from where the block stands"
    model = world.robot.robot
    traj = time_parameterize([q, q_up], np.asarray(model.vel_max) * 0.05, np.asarray(model.acc_max) * 0.1)
    backend.execute_trajectory(traj.checked_with(margin=0.0))
    return ""


def _release_check(pr: SkillResult, opt: BuildOptions) -> str:
    """What the arm felt at release, where it cannot see the block: contact farther from where the block
    should touch down than the tolerance means it lands on something else or is not where planned."""
    push = pr.data.get("contact_push")
    if push is None:
        return ""
    if abs(float(push)) * 1000 > opt.tolerance_mm:
        where = "above" if push < 0 else "below"
        return (
            f"released with contact {abs(float(push)) * 1000:.1f} mm {where} where the block touches down "
            f"(force {float(pr.data.get('contact_force') or 0.0):.1f} N; limit {opt.tolerance_mm:g} mm)"
        )
    return ""


def _resting_on(structure: Structure) -> dict[str, set[str]]:
    """Block id -> the blocks that rest on it (support relations at the targets)."""
    out: dict[str, set[str]] = {}
    for sup in supports(Layout(structure)):
        out.setdefault(sup.lower, set()).add(sup.upper)
    return out


@dataclass(frozen=True)
class _Deviation:
    """A placed block that the post-placement check finds wrong: which, how far, why."""

    block: str
    pos_err_mm: float
    rot_err_deg: float
    moved_mm: float | None
    reason: str


def _deviation(
    structure: Structure, state: BuildState, bid: str, at_place: dict[str, np.ndarray], opt: BuildOptions
) -> _Deviation | None:
    """The first problem after ``bid`` was placed: ``bid`` outside tolerance, else an earlier placed block
    that moved more than :data:`DISTURBED_MM` since its own placement (the one that moved most) and did not
    settle into its seat (:func:`_settled`); None if all is well.  ``state.placed`` holds the observed poses."""

    def errs(k: str) -> tuple[float, float]:
        T, T0 = np.asarray(state.placed[k], dtype=float), structure.world_pose(k)
        return float(np.linalg.norm(T[:3, 3] - T0[:3, 3])) * 1000, rotation_error_deg(T, T0)

    pos, rot = errs(bid)
    if pos > opt.tolerance_mm or rot > opt.tolerance_deg:
        return _Deviation(bid, round(pos, 3), round(rot, 3), None,
                          f"placed {pos:.1f} mm / {rot:.1f} deg from its target "
                          f"(tolerance {opt.tolerance_mm:g} mm / {opt.tolerance_deg:g} deg)")  # fmt: skip
    worst: tuple[float, str] | None = None
    for k, T0 in at_place.items():
        if k == bid or k not in state.placed:
            continue
        corners = structure.block(k).type.bbox_vertices()
        T = np.asarray(state.placed[k], dtype=float)
        moved = _corner_motion(corners, T0, T) * 1000
        if moved <= DISTURBED_MM or _settled(corners, T0, T, structure.world_pose(k), opt):
            continue
        if worst is None or moved > worst[0]:
            worst = (moved, k)
    if worst is None:
        return None
    moved, k = worst
    pos, rot = errs(k)
    return _Deviation(k, round(pos, 3), round(rot, 3), round(moved, 3),
                      f"moved {moved:.1f} mm (limit {DISTURBED_MM:g} mm) while {bid!r} was placed; "
                      f"now {pos:.1f} mm / {rot:.1f} deg from its target")  # fmt: skip


def _check_and_repair(  # noqa: PLR0913 - the build's working set, passed explicitly
    backend: Backend,
    world: PlanningWorld,
    state: BuildState,
    bid: str,
    report: BuildReport,
    at_place: dict[str, np.ndarray],
    resting_on: dict[str, set[str]],
    place: PlaceSkill,
    opt: BuildOptions,
    bar: _progress,
) -> BuildState:
    """Never build on a failed block: after ``bid`` was placed, look at every placed block and repair
    (pick the wrong block up again and re-place it, at most ``opt.max_repairs`` times) or stop.

    A block that another placed block rests on is not picked up (the build stops).  A stop sets
    ``report.check_stop`` and ``report.message``, naming the block, its deviation and the reason.
    Returns the build state (the observed poses after any repair).
    """
    structure = world.structure
    outcomes = {b.id: b for b in report.blocks}
    repairs = 0
    while True:
        dev = _deviation(structure, state, bid, at_place, opt)
        if dev is None:
            return state
        out = outcomes[dev.block]
        on_top = sorted(resting_on.get(dev.block, set()) & set(state.placed))
        why = ""
        if on_top:
            why = f"not repaired: {', '.join(repr(b) for b in on_top)} rest on it"
        elif repairs >= opt.max_repairs:
            why = f"not repaired after {repairs} re-placement{'s' * (repairs != 1)}"
        if why:
            out.success = False
            out.reason = f"{dev.reason}; {why}"
            report.message = f"stopped after placing {bid!r}: block {dev.block!r} {out.reason}"
            report.check_stop = {"block": dev.block, "placing": bid, "pos_err_mm": dev.pos_err_mm,
                                 "rot_err_deg": dev.rot_err_deg, "moved_mm": dev.moved_mm, "repairs": repairs,
                                 "reason": out.reason}  # fmt: skip
            return state
        repairs += 1
        out.repairs += 1
        out.repair_reasons.append(dev.reason)
        state = _add_block(backend, world, state, dev.block, out, place, opt, bar, True, regrasp=True)
        if out.pos_err_mm is not None and dev.block in state.placed:
            at_place[dev.block] = np.asarray(state.placed[dev.block], dtype=float)
            out.moved_after_place_mm = None
        if dev.block not in state.placed:  # pragma: no cover - a regrasp leaves the block placed or stops
            return state


def _announce(bar: _progress, opt: BuildOptions, bid: str, skill: str) -> None:
    """Show the skill about to run and call ``opt.on_step``."""
    bar.set(bid, skill)
    if opt.on_step is not None:
        opt.on_step(bid, skill)
    _emit(opt, "skill", bid, skill)


def _emit(opt: BuildOptions, kind: str, block: str | None = None, skill: str | None = None, **data: Any) -> None:
    if opt.on_event is not None:
        opt.on_event(BuildEvent(kind, block, skill, data))


def _emit_trajectories(opt: BuildOptions, bid: str, skill: str, res: SkillResult) -> None:
    for traj in res.trajectories if res else ():
        _emit(opt, "trajectory", bid, skill, trajectory=traj)


def _with_observed(state: BuildState, poses: dict[str, np.ndarray]) -> BuildState:
    placed = {k: poses.get(k, v) for k, v in state.placed.items()}
    return BuildState(placed, None, state.q, None)


def _put_back(backend: Backend, grasp_result: SkillResult, world: PlanningWorld, state: BuildState) -> None:
    """Release a block that cannot be transported back into its pocket and back off to the pre-grasp.

    The planning world goes back to ``state`` (the block in its pocket, nothing
    held) first, so the reversed motions are validated the way they were
    planned; a retreat from the previous placement is not undone.
    """
    backend.set_gripper(float(grasp_result.data["opening"]))
    world.sync(state.with_q(tuple(backend.joint_positions())))
    retreat = grasp_result.data.get("retreat")
    for traj in reversed(grasp_result.trajectories):
        if traj is not retreat:
            backend.execute_trajectory(traj.backwards())  # keeps how it was checked


def _final_errors(
    structure: Structure, backend: ObservesBlocks, report: BuildReport, at_place: dict[str, np.ndarray]
) -> None:
    """Re-measure every placed block at the end: its errors, and how far it moved after its own placement.

    ``at_place``: the observed pose of each placed block right after it was
    placed.  Every placed block counts, whatever its outcome (a block placed
    outside tolerance that later blocks pushed further is still measured).
    """
    poses = backend.block_poses()
    for b in report.blocks:
        if b.id not in at_place or b.id not in poses:
            continue
        T = np.asarray(poses[b.id], dtype=float)
        corners = structure.block(b.id).type.bbox_vertices()
        moved = _corner_motion(corners, at_place[b.id], T) * 1000
        err = float(np.linalg.norm(T[:3, 3] - structure.world_pose(b.id)[:3, 3])) * 1000
        b.pos_err_mm = round(err, 3)
        b.rot_err_deg = round(rotation_error_deg(T, structure.world_pose(b.id)), 3)
        b.moved_after_place_mm = round(moved, 3)
        b.settled = moved > DISTURBED_MM and _settled(corners, at_place[b.id], T, structure.world_pose(b.id))
        b.disturbed = moved > DISTURBED_MM and not b.settled
        was = b.success
        b.success = b.success and err <= SUCCESS_POS_MM and b.rot_err_deg <= SUCCESS_ROT_DEG
        if was and not b.success:
            b.reason = "disturbed by later blocks"
        elif b.disturbed and b.success:
            b.reason = f"moved {moved:.1f} mm by later blocks"
        elif b.settled and b.success and not b.reason:
            b.reason = f"settled {moved:.1f} mm into its seat as later blocks were placed"


def _settled(
    corners: np.ndarray, T_place: np.ndarray, T_now: np.ndarray, T_target: np.ndarray, opt: BuildOptions | None = None
) -> bool:
    """Whether a placed block that moved since its placement (``T_place`` to ``T_now``) settled into its seat:
    every corner of its bounding box ``corners`` (block frame) is now, at most, as far from where it belongs
    (``T_target``) as the farthest one was at placement, and the block is within the build's tolerance
    (``opt``; default 5 mm / 3 deg).  A later block pressing a tilted one flat moves it that way (in
    ``mixed_field`` under ``cell`` an SL block let go 1.6 deg tilted moved 1.3 mm as the next was seated on
    it, and ended 0.6 mm and 0.04 deg from its target); such a block is not disturbed."""
    tol_mm = SUCCESS_POS_MM if opt is None else opt.tolerance_mm
    tol_deg = SUCCESS_ROT_DEG if opt is None else opt.tolerance_deg
    if float(np.linalg.norm(T_now[:3, 3] - T_target[:3, 3])) * 1000 > tol_mm:
        return False
    if rotation_error_deg(T_now, T_target) > tol_deg:
        return False
    return _corner_motion(corners, T_now, T_target) <= _corner_motion(corners, T_place, T_target)


def _corner_motion(corners: np.ndarray, A: np.ndarray, B: np.ndarray) -> float:
    """Largest displacement (m) of the bounding-box ``corners`` (block frame, (8, 3)) between poses A and B."""
    a = corners @ A[:3, :3].T + A[:3, 3]
    b = corners @ B[:3, :3].T + B[:3, 3]
    return float(np.max(np.linalg.norm(a - b, axis=1)))


def _stop(backend: Backend) -> None:
    try:
        backend.stop()
    except TampError:
        pass


class _progress:  # noqa: N801 - a tiny wrapper used like a function
    """The build's progress bar: one step per block, counted once when the build moves on from it (a block
    picked up again by a repair after later ones does not count twice)."""

    def __init__(self, ids: list[str], enabled: bool) -> None:
        self.bar: tqdm[Any] | None = tqdm(total=len(ids), unit="block", desc="build", leave=True) if enabled else None
        self.current: str | None = None
        self.skill: str | None = None
        self.counted: set[str] = set()

    def _count(self, bid: str) -> None:
        if bid not in self.counted:
            self.counted.add(bid)
            if self.bar is not None:
                self.bar.update(1)

    def set(self, bid: str, skill: str) -> None:
        if self.current is not None and self.current != bid:
            self._count(self.current)
        self.current, self.skill = bid, skill
        if self.bar is not None:
            self.bar.set_postfix_str(f"{bid}: {skill}" + (" (again)" if bid in self.counted else ""))

    def close(self, *, completed: bool = True) -> None:
        """Close the bar; the block in progress counts only when ``completed`` (not when the build was stopped)."""
        if self.bar is not None:
            if self.current is not None and completed:
                self._count(self.current)
            elif not completed:
                self.bar.set_postfix_str(f"stopped at {self.current}: {self.skill}")
            self.bar.close()


class _Renderer:
    """PNG of the scene after each step and a GIF of the whole build (backends that render)."""

    def __init__(self, backend: Backend, opt: BuildOptions) -> None:
        # Renders is a runtime-checkable Protocol: isinstance works, mypy wants a concrete class for type[F].
        self.backend = require(backend, Renders, "--render")  # type: ignore[type-abstract]
        self.dir = Path(opt.render_dir) if opt.render_dir is not None else Path(".")
        self.dir.mkdir(parents=True, exist_ok=True)
        self.backend.start_recording(opt.gif_every_s)

    def step_png(self, i: int, bid: str) -> None:
        safe = re.sub(r"[^A-Za-z0-9_.-]", "_", bid)[:64]  # ids are checked by the spec loader; be safe anyway
        Image.fromarray(self.backend.render(width=640, height=480)).save(self.dir / f"step_{i + 1:02d}_{safe}.png")

    def finish(self) -> None:
        frames = [Image.fromarray(f) for f in self.backend.stop_recording()]
        if frames:
            frames[0].save(self.dir / "build.gif", save_all=True, append_images=frames[1:], duration=80, loop=0)
