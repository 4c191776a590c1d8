"""PlaceSkill: run a placing policy closed-loop on a backend.

The skill starts where :class:`skills.transport.TransportSkill` ends (the
held block 0.3 m above its target, the TCP pointing down), runs the policy at
20 Hz through the placing environment's observation and actuation code
(:meth:`skills.placing.env.PlaceBlockEnv.attach`, so a policy sees on a backend
exactly what it saw in training) for up to :data:`SCRIPTED_EPISODES`
episodes of 3 s (the scripted controller, or a residual policy on top of it)
or one episode (a learned policy that acts alone), retreats straight up and
then opens the gripper fully.

Placing among placed blocks (what the placing environment never shows):

- the fingers open only to :func:`release_opening` (the grasped width plus
  :data:`RELEASE_GAP` a side), whatever the controller asks, so they do not
  sweep the neighbours (the RH-P12-RN would open to 106 mm);
- the scripted controller is set up by :func:`placing_options`: the grasped
  width, the spec's approach direction, a tight alignment above the tallest
  neighbour, a slow last stretch, an offset off faces it must end up flush
  against, a slow start of the retreat; a residual policy (the shipped ones)
  adds its action to that same controller (the env's ``residual_base``);
- the grasp itself is chosen so that the gripper clears every placed block
  on the way in and out (:func:`grasps_for_target`, used by
  :func:`tamp.pipeline.build` over :func:`place_grasp_candidates`);
- in simulation the held block has no friction anchors while it is placed
  (as in the env) and gets them back once let go
  (:func:`tamp.sim_scene.set_anchored`).

The observation holds two blocks: the held one and the block it is placed
on.  In a structure that is the already-placed block nearest below the
target (the one it rests on, or the nearest one it must not disturb).  A
block that goes straight onto the table has none; the observation then shows
a *virtual* base block exactly under the target (the "stacked" training
configuration), which keeps the policy in the situation it was trained for;
the virtual block has no body and cannot be disturbed.

Policies: ``"td3"`` loads the shipped ``skills/policies/place_<block>.pt`` (weights only, checked
against ``skills/policies/SHA256SUMS``)
(with the environment options it was trained with, from the ``.env.json``
next to it: a residual over :class:`skills.placing.guarded.GuardedPlacer`, trained under the
``cell`` model); ``"scripted"`` uses :class:`skills.placing.scripted.ScriptedPlacer`, ``"guarded"``
:class:`skills.placing.guarded.GuardedPlacer`; ``"paper"`` the shipped paper-formulation policy
(rect only; it acts alone, one episode); any other string is a path to an SB3 zip.  With ``fallback="scripted"`` a
missing policy falls back to the scripted controller; by default it is an
error, so nobody mistakes the script for the learned policy.

Like every skill it is planned, then executed (:class:`skills.base.Skill`):
:meth:`PlaceSkill.plan` works out the placement (the support block, the
scripted controller's options among the placed blocks, the policy and its
episodes, and the open-loop descent), :meth:`PlaceSkill.execute` runs it.
Backends whose physics a skill can step at the control rate
(:class:`tamp.backends.base.SteppedPhysics`: the simulation backend) place
closed-loop; the others (the UR10 backend) place open-loop (descend, release,
retreat) and say so in the result (``controller="open-loop"``; nothing is
measured, so the result has no placing error).

Open-loop placing and collision checks.  The descent goes straight down from
the pre-place pose to the held block :data:`DROP` (2 mm) above its target,
computed from the target pose and the grasp (not from the measured pre-place
joints, so a tracking error at pre-place is not carried into the placement).
Its end touches, or nearly touches, the structure, so it cannot be
certified free at a positive margin.  It is therefore two trajectories, each
saying how a validating backend must check it (:class:`skills.motion.Trajectory`
``margin``/``held``): down to :data:`CONTACT_ZONE` (10 mm) above the end
with :data:`FREE_MARGIN` (2 mm, the grasp approach's margin), carrying the
block; the last 10 mm with :data:`CONTACT_MARGIN` (-0.5 mm): touching and
flush faces are accepted, any modelled overlap deeper than 0.5 mm (an arm,
finger or held block pushing into something) is refused.  The fingers open
to the careful release opening (:func:`release_opening`), and fully only at
the top of the retreat.  After the release the planning world is told the
block now stands at its target, and the retreat is checked against it the
same way in reverse: the first 10 mm at ``CONTACT_MARGIN``, the rest at
``FREE_MARGIN``, nothing held.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from robots.assembly import RobotHandle
from robots.kinematics import fk, ik
from robots.models import GripperModel, RobotModel
from skills.base import Failure, Skill, SkillResult
from skills.grasp import Grasp
from skills.motion import time_parameterize
from skills.placing.config import ESTIMATORS, PlaceEnvConfig
from skills.placing.env import PlaceBlockEnv
from skills.placing.guarded import GuardedPlacer, guarded_gains
from skills.placing.policies import (
    POLICY_DIR,
    PolicyFileError,
    PolicyMissing,
    load_policy,
    shipped_policy,
    trained_estimator_conflict,
)
from skills.placing.scripted import ScriptedPlacer
from skills.placing.structure import (
    PREPLACE_HEIGHT,
    SCRIPTED_EPISODES,
    placing_options,
    relaxed,
    release_opening,
    residual_gate_for,
    support_block,
)
from skills.placing.task import CONTROL_HZ, SUBSTEPS
from skills.placing.uncertainty import Uncertainty, UncertaintyDraw
from tamp.backends.base import Backend, Contact, GuardedMotion, SensesWrench, SteppedPhysics
from tamp.errors import NotSupported, did_you_mean
from tamp.structure import Structure
from tamp.world import Attachment, BuildState, PlanningWorld

RETREAT = 0.08
"""Straight-up retreat (m) after releasing."""

DROP = 0.002
"""Height (m) of the held block above its target where the open-loop descent releases it."""

CONTACT_ZONE = 0.01
"""Last part (m) of the open-loop descent (first part of its retreat) checked with :data:`CONTACT_MARGIN`."""

FREE_MARGIN = 0.002
"""Collision margin (m) of the open-loop descent and retreat away from the placement."""

CONTACT_MARGIN = -0.0005
"""Collision margin (m) near the placement: contact allowed, a modelled overlap deeper than 0.5 mm refused."""

DESCENT_STEP = 0.02
"""Spacing (m) of the configurations :func:`descent_check` checks on the way down."""

DESCENT_MARGIN = 0.001
"""Clearance (m) the arm must keep on the way down (:func:`descent_check`); the fingers keep 2 mm at the
target by the choice of grasp (:data:`skills.grasp.GRIPPER_CLEARANCE`)."""


def descent_check(world: PlanningWorld, block_id: str, grasp: Grasp) -> Callable[[np.ndarray], str]:
    """For :class:`skills.transport.TransportSkill`'s ``goal_check``: why placing from a pre-place
    configuration would fail, ``""`` when it will not.

    The placing controller moves the TCP down to the target in Cartesian space, on the arm branch it
    starts on; an IK branch can be collision-free at pre-place and still run the arm into the table on
    the way down (a column 0.23 m beside the arm's base: the shoulder near -pi, the upper arm met the
    table 25 cm above the target and the brick was let go from there at the time limit).  Checked:
    the TCP on the straight line from the pre-place pose to :data:`DROP` above the target, every
    :data:`DESCENT_STEP`, has an IK solution on the same branch (no joint jumps more than 0.5 rad
    between neighbours), and the robot (without the held block, which meets its support by design)
    keeps :data:`DESCENT_MARGIN` from everything there.
    """
    structure = world.structure
    Tf = np.asarray(world.robot.gripper.T_flange_tcp, dtype=float)
    T_end = np.asarray(structure.world_pose(block_id), dtype=float).copy()
    T_end[2, 3] += DROP
    T_end = T_end @ np.asarray(grasp.T_block_tcp, dtype=float)
    cf = world.collision_fn(margin=DESCENT_MARGIN)

    def check(q: np.ndarray) -> str:
        q_prev = np.asarray(q, dtype=float)
        p0 = (fk(q_prev) @ Tf)[:3, 3]
        n = max(1, math.ceil(float(np.linalg.norm(T_end[:3, 3] - p0)) / DESCENT_STEP))
        for k in range(1, n + 1):
            T = T_end.copy()
            T[:3, 3] = p0 + (T_end[:3, 3] - p0) * (k / n)
            q_k = ik(T @ np.linalg.inv(Tf), seed=q_prev).nearest(q_prev)
            if q_k is None or float(np.max(np.abs(q_k - q_prev))) > 0.5:
                return f"no IK on its arm branch {T[2, 3] - T_end[2, 3]:.3f} m above the target on the way down"
            if cf(q_k):
                why = world.describe_collisions(q_k, margin=DESCENT_MARGIN)
                return f"on the way down, {T[2, 3] - T_end[2, 3]:.3f} m above the target: {why}"
            q_prev = q_k
        return ""

    return check


@dataclass(frozen=True)
class _Placement:
    """What :meth:`PlaceSkill.plan` worked out for one block (the plan result's ``data["placement"]``)."""

    block_id: str
    held_type: Any
    T_target: np.ndarray
    grasp: Grasp | None
    base_id: str | None
    T_base: np.ndarray
    options: dict[str, Any]
    controller: str
    episodes: tuple[tuple[Any, Any], ...]
    env_kwargs: dict[str, Any]
    residual: bool
    min_closure: float
    world: PlanningWorld
    open_loop: tuple[np.ndarray, np.ndarray, np.ndarray, Attachment | None] | str
    draw: UncertaintyDraw
    others: tuple[tuple[str, float], ...] = ()  # the other placed blocks and their mass factors in this cell


class PlaceSkill(Skill):
    """Place the held block with a policy; see the module docstring.

    ``policy``: "td3", "scripted", "guarded" or a path; ``fallback``: None or
    "scripted"; ``retreat`` (m): straight-up retreat after release; ``trust_policy``: load a
    user's SB3 zip that can only be unpickled (it may run code; see :mod:`skills.placing.policy_file`).
    ``uncertainty`` (a preset name, e.g. ``"cell"``, or an
    :class:`~skills.placing.uncertainty.Uncertainty`): on a simulation backend,
    what the placing controller is told and the physics of the placement are
    off the way a real cell's are (:meth:`skills.placing.env.PlaceBlockEnv.attach`):
    the table height and the friction are drawn once from ``seed`` (one cell),
    the in-hand error, the masses, the noise and the pose-estimate bias per
    block, the in-hand error and the noise again for each later try of a block
    (the skill counts the placements it plans; a build makes one skill); the
    build scores against the true poses.
    ``estimator`` (``"none"`` | ``"kalman"``; default None: the policy's own,
    the raw readings for ``scripted`` and ``guarded``): what the hand-written
    controller reads (:mod:`skills.placing.estimate`); a learned policy reads
    what it was trained with, and asking it for another fails the placement.
    """

    name = "place"

    def __init__(
        self,
        *,
        policy: str = "td3",
        fallback: str | None = None,
        retreat: float = RETREAT,
        uncertainty: Uncertainty | str | None = None,
        seed: int = 0,
        trust_policy: bool = False,
        estimator: str | None = None,
    ) -> None:
        if estimator is not None and estimator not in ESTIMATORS:
            raise ValueError(
                f"unknown estimator '{estimator}'{did_you_mean(estimator, ESTIMATORS)}; known: {', '.join(ESTIMATORS)}"
            )
        self.estimator = estimator
        self.policy = policy
        self.fallback = fallback
        self.retreat = retreat
        self.uncertainty = Uncertainty.parse(uncertainty)
        self.seed = int(seed)
        self.trust_policy = trust_policy
        self._plans: dict[str, int] = {}  # how often each block's placement was planned (its tries)

    def plan(
        self, world: PlanningWorld, state: BuildState, block_id: str, *, grasp: Grasp | None = None
    ) -> SkillResult:
        """Work out the placement of ``block_id`` among ``state.placed`` (observed poses), held with ``grasp``.

        ``state.q`` is the arm at pre-place (where transport ended).  Fails
        (``BAD_REQUEST``) for a policy file that does not exist, (``NO_IK``)
        when the open-loop descent has no inverse kinematics on the arm's branch.
        """
        t0 = time.perf_counter()
        structure = world.structure
        if block_id not in {b.id for b in structure.blocks}:
            return SkillResult.fail(self.name, Failure.BAD_REQUEST, f"no block {block_id!r} in {structure.name}")
        bt = structure.block(block_id).type
        block = bt.name if bt.name in ("rect", "sl") else "rect"
        T_target = np.asarray(structure.world_pose(block_id), dtype=float)
        try:
            predictor, env_kwargs, name = load_policy(self.policy, block, fallback=self.fallback,
                                                      trust=self.trust_policy)  # fmt: skip
        except (PolicyMissing, PolicyFileError) as exc:  # missing, unsafe or tampered with: nothing runs
            return SkillResult.fail(self.name, Failure.BAD_REQUEST, str(exc))
        trained = trained_estimator_conflict(name, env_kwargs, self.estimator)
        if trained is not None:
            return SkillResult.fail(self.name, Failure.BAD_REQUEST,
                                    f"placing policy {name} reads estimator '{trained}' (it was trained with it), "
                                    f"not '{self.estimator}': drop the estimator option")  # fmt: skip
        if self.estimator is not None and name in ("scripted", "guarded"):
            env_kwargs = {**env_kwargs, "estimator": self.estimator}
        placed = dict(state.placed)
        base_id, T_base = support_block(structure, block_id, placed)
        gripper = world.robot.gripper
        options = placing_options(structure, block_id, placed, grasp, gripper)
        # The scripted controller may take up to SCRIPTED_EPISODES episodes (the env's 3 s each),
        # letting go at the time limit only in the last: a careful descent among placed blocks
        # can take longer than the env's task.  A residual policy adds to that same controller
        # (the env's residual base), episode by episode; any other learned policy gets the one
        # episode it knows.
        cfg = PlaceEnvConfig.from_dict(env_kwargs)
        episodes: list[tuple[Any, Any]]
        guarded = name == "guarded" or (cfg.residual and cfg.residual_base == "guarded")
        placer = GuardedPlacer if guarded else ScriptedPlacer
        if name in ("scripted", "guarded") or cfg.residual:
            # Each further episode doubles the alignment tolerances: a block that will not
            # line up as tightly as asked (it hangs a little turned in the fingers) still goes in.
            last = SCRIPTED_EPISODES - 1
            # The guarded controller's gains follow this cell's latency (the env options name no cell).
            gains = guarded_gains(self.uncertainty.latency_steps) if guarded else {}
            scripts = [
                placer.for_config(cfg, release_at_time_limit=k == last, **gains, **relaxed(options, 2.0**k))
                for k in range(SCRIPTED_EPISODES)
            ]
            episodes = [
                (script, None) if name in ("scripted", "guarded") else (predictor, script) for script in scripts
            ]
        else:
            episodes = [(predictor, None)]
        if cfg.residual and cfg.residual_gate is not None:
            gate = residual_gate_for(cfg.residual_gate, options)
            env_kwargs = {**env_kwargs, "residual_gate": list(gate)}
        # Whatever the controller, the fingers open only to the careful release opening.
        stroke = float(gripper.stroke)
        min_closure = 1.0 - options["release_opening"] / stroke if "release_opening" in options else 0.0
        # Planned for every backend; only one that cannot place closed-loop needs it (a reason otherwise).
        open_loop = _open_loop_plan(world, np.asarray(state.q, dtype=float), block_id, T_target, grasp)
        placement = _Placement(block_id, bt, T_target, grasp, base_id, T_base, options, name, tuple(episodes),
                               env_kwargs, bool(cfg.residual), min_closure, world, open_loop,
                               self._draw(structure.ids.index(block_id),
                                          structure.ids.index(base_id) if base_id else None,
                                          try_=self._next_try(block_id)),
                               self._others(structure, block_id, base_id, placed))  # fmt: skip
        return SkillResult.ok(self.name, [], stats={"plan_s": time.perf_counter() - t0}, placement=placement,
                              controller=name, base=base_id or "virtual")  # fmt: skip

    def _next_try(self, block_id: str) -> int:
        """Count a planned placement of ``block_id``: 0 for its first, 1 for the next (an attempt or a repair)."""
        k = self._plans.get(block_id, 0)
        self._plans[block_id] = k + 1
        return k

    def _draw(self, index: int, base_index: int | None = None, *, try_: int = 0) -> UncertaintyDraw:
        """The errors of placing the ``index``-th block of the structure (on the ``base_index``-th), its
        ``try_``-th placement (0: the first).

        The cell's (table height, friction, the blocks' shared mass factor) are drawn once from the
        skill's seed; the block's own (in hand, noise, bias, its own mass spread) from the seed and
        ``index``; the block below keeps its own mass spread, drawn from the seed and ``base_index``.
        A later try of the same block (another attempt, a repair) is a new grasp read by the same
        sensors at another time: its in-hand error and its sensing noise are drawn afresh, from the
        seed, ``index`` and ``try_`` (the rest stays the block's).  Before, every try repeated the first
        one's noise reading for reading, and a placement that failed on noise failed the same way three
        times.
        """
        cell = self.uncertainty.draw(self.seed)
        own = self._own_draw(index)
        if try_ > 0:
            fresh = self._own_draw(index, try_)
            own = dataclasses.replace(own, in_hand_dz=fresh.in_hand_dz, noise_seed=fresh.noise_seed)
        below = 1.0 if base_index is None else self._own_draw(base_index).mass_own
        return dataclasses.replace(
            own, table_dz=cell.table_dz, friction=cell.friction, mass_cell=cell.mass_cell,
            mass_held=cell.mass_cell * own.mass_own, mass_base=cell.mass_cell * below,
        )  # fmt: skip

    def _others(
        self, structure: Structure, block_id: str, base_id: str | None, placed: dict[str, Any]
    ) -> tuple[tuple[str, float], ...]:
        """The placed blocks other than the held and base ones, each with its mass factor in this cell (the
        cell's factor times its own spread): every block of a build weighs what the cell says while one is
        placed, not only the two the placement is about (a counterweight too).  None in the exact cell."""
        if self.uncertainty.is_none:
            return ()
        cell = self.uncertainty.draw(self.seed).mass_cell
        return tuple(
            (bid, cell * self._own_draw(structure.ids.index(bid)).mass_own)
            for bid in placed
            if bid not in (block_id, base_id)
        )

    def _own_draw(self, index: int, try_: int = 0) -> UncertaintyDraw:
        """The ``index``-th block's own draw (in hand, noise, bias, its mass spread), from the skill's seed;
        for a later try (``try_`` > 0) another draw, from the seed, ``index`` and ``try_``."""
        seed = self.seed * 100_003 + index + 1
        return self.uncertainty.draw(seed if try_ == 0 else seed * 1_000_003 + try_)

    def execute(self, result: SkillResult, backend: Backend) -> SkillResult:
        """Place as planned: closed-loop on a :class:`SteppedPhysics` backend, open-loop on any other.

        Returns the outcome: ``data`` has ``pos_err`` (m), ``rot_err`` (rad),
        ``base_disp`` (m), ``released``, ``steps``, ``controller`` and ``base``
        (closed-loop), or ``controller="open-loop"`` and ``measured=False``.
        Raises :class:`tamp.errors.PlanningError` for a failed ``result``.
        """
        result.raise_for_failure()
        placement: _Placement = result.data["placement"]
        if isinstance(backend, SteppedPhysics):
            return self._closed_loop(backend, placement)
        return self._open_loop(backend, placement)

    def _closed_loop(self, backend: Backend, pl: _Placement) -> SkillResult:
        # execute() dispatched on it; narrows the type to a Backend that is SteppedPhysics too.
        assert isinstance(backend, SteppedPhysics)
        t0 = time.perf_counter()
        env = PlaceBlockEnv(**pl.env_kwargs)
        info: dict[str, Any] = {}
        steps = 0
        backend.set_block_anchored(pl.block_id, False)  # as in the env: no anchored finger contacts
        letting_go = False
        for k, (controller, base) in enumerate(pl.episodes):
            if base is not None:
                env.residual_base = base
            guard = _guarded_of(controller, base)
            if letting_go and guard is not None:
                # The last episode ended with the fingers opening: this one goes on letting go.
                guard.continue_release()
            # The block slipped in the fingers once, at the grasp; later episodes keep it where it is.
            draw: UncertaintyDraw | None = None  # the exact cell: nothing drawn, nothing changed
            if not self.uncertainty.is_none:
                draw = (
                    pl.draw
                    if k == 0
                    else dataclasses.replace(pl.draw, in_hand_dz=0.0, noise_seed=pl.draw.noise_seed + k)
                )
            try:
                obs = env.attach(
                    client=backend.physics_client,
                    robot=backend.robot,
                    held_body=backend.block_body(pl.block_id),
                    held_type=pl.held_type,
                    T_held_target=pl.T_target,
                    base_body=backend.block_body(pl.base_id) if pl.base_id else None,
                    T_base=pl.T_base,
                    uncertainty=draw,
                    others=[(backend.block_body(bid), m) for bid, m in pl.others],
                )
                done = False
                while not done:
                    action, _ = controller.predict(obs, deterministic=True)
                    action = np.array(action, dtype=np.float32)
                    if not pl.residual:  # (a residual policy's base controller opens only that far)
                        action[6] = max(float(action[6]), pl.min_closure)
                    obs, _, terminated, truncated, info = env.step(action)
                    steps += 1
                    done = terminated or truncated
                    backend.stepped_elsewhere(SUBSTEPS)  # its clock and, when recording, the GIF
            finally:
                env.detach()
            if info.get("released") or info.get("too_far"):
                break
            letting_go = guard is not None and guard.latched
        if info.get("released"):
            backend.set_block_anchored(pl.block_id, True)  # it rests now: no creeping
        # Up first, the fingers as the release left them, then open them fully.
        self._retreat(backend, backend.robot)
        backend.open_gripper()
        data: dict[str, Any] = {
            "pos_err": info.get("pos_err"), "rot_err": info.get("rot_err"), "base_disp": info.get("base_disp"),
            "released": info.get("released"), "steps": steps, "controller": pl.controller,
            "base": pl.base_id or "virtual", "peak_force_n": info.get("peak_force_n"),
        }  # fmt: skip
        stats = {"total_s": time.perf_counter() - t0}
        if not info.get("released", False):
            return SkillResult.fail(self.name, Failure.NO_PATH,
                                    f"the controller did not release the block in {steps / CONTROL_HZ:.1f} s",
                                    stats=stats, **data)  # fmt: skip
        return SkillResult.ok(self.name, [], stats=stats, **data)

    def _retreat(self, backend: Backend, robot: RobotHandle) -> None:
        q = np.asarray(backend.joint_positions(), dtype=float)
        T = fk(q)
        T[2, 3] += self.retreat
        q_up = ik(T, seed=q).nearest(q)
        if q_up is None or np.max(np.abs(q_up - q)) > 0.5:
            return  # no straight retreat: the next motion plan backs off on its own
        model = robot.robot
        traj = time_parameterize([q, q_up], np.asarray(model.vel_max) * 0.25, np.asarray(model.acc_max) * 0.5)
        backend.execute_trajectory(traj.checked_with(margin=CONTACT_MARGIN))  # released: nothing held

    def _open_loop(self, backend: Backend, pl: _Placement) -> SkillResult:
        """Descend onto the target, release and retreat (backends that cannot see blocks).

        On a backend that senses the wrist wrench and has guarded motion
        (:class:`SensesWrench` and :class:`GuardedMotion`: the UR10) the last
        :data:`CONTACT_ZONE` is force-guarded: the sensor is zeroed at the
        contact-zone start, the descent aims at the block standing exactly on
        its target and stops on contact (the backend's configured force
        threshold), or at its configured maximum push past the target
        without contact -- then the block is not released and the place
        fails.  The result says ``controller="force-guarded"`` with
        ``contact_z`` (m, world z of the TCP at the stop), ``contact_push`` (m
        past the expected contact; negative: above it), ``contact_force`` and
        ``peak_force`` (N, the force rise against the descent).  Otherwise
        (or with guarded motion turned off) the descent is blind, to
        :data:`DROP` above the target (``controller="open-loop"``).
        See the module docstring for the collision checks.
        """
        t0 = time.perf_counter()
        if isinstance(pl.open_loop, str):
            return SkillResult.fail(self.name, Failure.NO_IK, pl.open_loop)
        q, q_mid, q_dn, held = pl.open_loop
        model: RobotModel = pl.world.robot.robot
        vmax, amax = np.asarray(model.vel_max), np.asarray(model.acc_max)

        def move(path: list[np.ndarray], margin: float, carried: Attachment | None, speed: float) -> None:
            traj = time_parameterize(path, vmax * speed, amax * 2 * speed)
            backend.execute_trajectory(traj.checked_with(margin=margin, held=carried))

        # 25 % of the joint limits in free space, 10 % near the placement.
        move([q, q_mid], FREE_MARGIN, held, 0.25)
        contact: Contact | None = None
        if isinstance(backend, SensesWrench) and isinstance(backend, GuardedMotion):
            q_contact = _at_contact(q_dn)
            if q_contact is None:
                return SkillResult.fail(self.name, Failure.NO_IK, f"no IK for the expected contact of {pl.block_id!r}")
            backend.zero_wrench()
            try:
                contact = backend.descend_until_contact(q_mid, q_contact, held=held, margin=CONTACT_MARGIN)
            except NotSupported:
                contact = None  # guarded motion turned off: blind, as below
        if contact is None:
            move([q_mid, q_dn], CONTACT_MARGIN, held, 0.1)
        elif not contact.contact:
            return SkillResult.fail(
                self.name, Failure.NO_PATH,
                f"no contact under {pl.block_id!r} within {contact.push * 1000:.1f} mm past its target (force rise "
                f"{contact.force:.1f} N); the block was not released and the arm stands there",
                stats={"plan_s": 0.0, "wall_s": time.perf_counter() - t0}, controller="force-guarded",
                contact_z=float(contact.T_tcp[2, 3]), contact_push=contact.push, contact_force=contact.force,
                peak_force=contact.peak_force,
            )  # fmt: skip
        # Let go with the careful release opening (as in simulation), up, then open fully.
        gripper: GripperModel = pl.world.robot.gripper
        if pl.grasp is not None:
            backend.set_gripper(release_opening(float(pl.grasp.width), gripper))
        else:
            backend.open_gripper()
        _released_at_target(pl.world, backend, pl.block_id, pl.T_target)
        q_now = np.asarray(backend.joint_positions(), dtype=float)
        move([q_now, q_mid], CONTACT_MARGIN, None, 0.1)
        move([q_mid, q], FREE_MARGIN, None, 0.25)
        backend.open_gripper()
        # plan_s 0 (no total_s): the build report counts the motions as execution, not planning.
        stats = {"plan_s": 0.0, "wall_s": time.perf_counter() - t0}
        if contact is not None:
            return SkillResult.ok(self.name, [], stats=stats, controller="force-guarded", pos_err=None, rot_err=None,
                                  measured=False, contact_z=float(contact.T_tcp[2, 3]), contact_push=contact.push,
                                  contact_force=contact.force, peak_force=contact.peak_force)  # fmt: skip
        return SkillResult.ok(self.name, [], stats=stats, controller="open-loop", pos_err=None, rot_err=None,
                              measured=False)  # fmt: skip


def _guarded_of(controller: Any, base: Any) -> GuardedPlacer | None:
    """The guarded controller that decides when an episode lets go: the controller itself, or a residual
    policy's base; None for any other."""
    for c in (controller, base):
        if isinstance(c, GuardedPlacer):
            return c
    return None


def _at_contact(q_dn: np.ndarray) -> np.ndarray | None:
    """Joints (rad) with the held block exactly on its target: :data:`DROP` straight below ``q_dn``; None: no IK."""
    T = fk(q_dn)
    T[2, 3] -= DROP
    return ik(T, seed=q_dn).nearest(q_dn)


def _open_loop_plan(
    world: PlanningWorld, q: np.ndarray, block_id: str, T_target: np.ndarray, grasp: Grasp | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, Attachment | None] | str:
    """(pre-place q, q at the contact zone, q at release, the held block) of the open-loop descent, or why not.

    ``grasp`` places the block exactly (computed from the target pose and the
    grasp, not from the measured pre-place joints, so a tracking error at
    pre-place is not carried into the placement); without it the descent is
    ``PREPLACE_HEIGHT - DROP`` straight down from the pre-place flange pose.
    """
    T_flange_tcp = np.asarray(world.robot.gripper.T_flange_tcp, dtype=float)
    if grasp is not None:
        T_block = T_target.copy()
        T_block[2, 3] += DROP
        T_end = T_block @ np.asarray(grasp.T_block_tcp, dtype=float) @ np.linalg.inv(T_flange_tcp)
        held: Attachment | None = Attachment(block_id, grasp.T_tcp_block, width=float(grasp.width))
    else:
        T_end = fk(q)
        T_end[2, 3] -= PREPLACE_HEIGHT - DROP  # transport leaves the block this far above its target
        held = None
    T_mid = T_end.copy()
    T_mid[2, 3] += CONTACT_ZONE
    q_mid, q_dn = ik(T_mid, seed=q).nearest(q), ik(T_end, seed=q).nearest(q)
    if q_mid is None or q_dn is None or float(np.max(np.abs(q_dn - q))) > 0.6:
        return f"no IK on the pre-place arm branch for the open-loop descent of {block_id!r}"
    return q, q_mid, q_dn, held


def _released_at_target(world: PlanningWorld, backend: Backend, block_id: str, T_target: np.ndarray) -> None:
    """Tell the planning world that the held block now stands at its target (nothing held)."""
    state = world.state
    if state.held == block_id:
        q = tuple(float(x) for x in backend.joint_positions())
        world.sync(state.with_placed(block_id, T_target, q=q))


__all__ = ["POLICY_DIR", "PlaceSkill", "descent_check", "PolicyMissing", "load_policy", "shipped_policy"]
