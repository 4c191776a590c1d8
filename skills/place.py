"""PlaceSkill: run a placing policy closed-loop on a backend.

The skill starts where :class:`skills.transport.TransportSkill` ends (the
held block 0.3 m above its target, the TCP pointing down), runs the policy at
20 Hz through the placing environment's observation and actuation code
(:meth:`skills.placing.PlaceBlockEnv.attach`, so a policy sees on a backend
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

Policies: ``"td3"`` loads the shipped ``skills/policies/place_<block>.zip``
(with the environment options it was trained with, from the ``.env.json``
next to it); ``"scripted"`` uses :class:`skills.placing.scripted.ScriptedPlacer`;
any other string is a path to an SB3 zip.  With ``fallback="scripted"`` a
missing policy falls back to the scripted controller; by default it is an
error, so nobody mistakes the script for the learned policy.

Only backends that can observe block poses and step their physics at the
control rate (the simulation backend) support closed-loop placing; on the
UR10 backend :meth:`PlaceSkill.run` places open-loop (descend, release,
retreat) and says so in the result (``controller="open-loop"``; nothing is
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
the top of the retreat.  After the release the planning world of the backend (``backend.planning_world``, where it has
one) is told the block now stands at its target, and the retreat is checked
against it the same way in reverse: the first 10 mm at ``CONTACT_MARGIN``,
the rest at ``FREE_MARGIN``, nothing held.
"""

from __future__ import annotations

import time
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from skills.base import Failure, Skill, SkillResult
from tamp.errors import TampError

POLICY_DIR = Path(__file__).with_name("policies")
RETREAT = 0.08
"""Straight-up retreat (m) after releasing."""
PREPLACE_HEIGHT = 0.3
"""Height (m) of the held block above its target where transport hands over (its default offset)."""
DROP = 0.002
"""Height (m) of the held block above its target where the open-loop descent releases it."""
CONTACT_ZONE = 0.01
"""Last part (m) of the open-loop descent (first part of its retreat) checked with :data:`CONTACT_MARGIN`."""
FREE_MARGIN = 0.002
"""Collision margin (m) of the open-loop descent and retreat away from the placement."""
CONTACT_MARGIN = -0.0005
"""Collision margin (m) near the placement: contact allowed, a modelled overlap deeper than 0.5 mm refused."""


class PolicyMissing(TampError):
    """A named placing policy file does not exist."""


def shipped_policy(block: str) -> Path:
    """Path of the shipped policy zip for a block type."""
    return POLICY_DIR / f"place_{block}.zip"


@lru_cache(maxsize=8)
def _load_sb3(path: str):  # noqa: ANN202
    import torch
    from stable_baselines3 import TD3

    torch.set_num_threads(1)
    return TD3.load(path, device="cpu")


def load_policy(policy: str, block: str, *, fallback: str | None = None) -> tuple[Any, dict[str, Any], str]:
    """(predictor with ``predict(obs, deterministic=True)``, env kwargs, name) for a policy choice."""
    from skills.placing import PlaceEnvConfig, load_env_kwargs
    from skills.placing.scripted import ScriptedPlacer

    if policy == "scripted":
        kw = {"block": block}
        return ScriptedPlacer.for_config(PlaceEnvConfig(block=block)), kw, "scripted"
    path = shipped_policy(block) if policy == "td3" else Path(policy)
    if not path.is_file():
        if fallback == "scripted":
            return load_policy("scripted", block)
        raise PolicyMissing(
            f"placing policy {path} not found; train one with `python -m skills.train_place --block {block} "
            f"--out DIR` or use --place-policy scripted"
        )
    kw = dict(load_env_kwargs(path) or {})
    kw["block"] = block
    return _load_sb3(str(path)), kw, str(path.name)


class PlaceSkill(Skill):
    """Place the held block with a policy, closed-loop; see the module docstring.

    ``policy``: "td3", "scripted" or a path; ``fallback``: None or "scripted";
    ``retreat`` (m): straight-up retreat after release.
    """

    name = "place"

    def __init__(self, *, policy: str = "td3", fallback: str | None = None, retreat: float = RETREAT) -> None:
        self.policy = policy
        self.fallback = fallback
        self.retreat = retreat

    # The placing is closed-loop: there is nothing to plan ahead.
    def plan(self, world: Any, state: Any, block_id: str) -> SkillResult:
        if state.held != block_id:
            return SkillResult.fail(self.name, Failure.BAD_REQUEST, f"block {block_id!r} is not in the gripper")
        return SkillResult.ok(self.name, [], block_id=block_id)

    def execute(self, result: SkillResult, backend: Any) -> None:
        raise TampError("PlaceSkill is closed-loop: call run(backend, structure, block_id, placed=...)")

    def run(
        self,
        backend: Any,
        structure: Any,
        block_id: str,
        *,
        placed: dict[str, np.ndarray],
        grasp: Any = None,
    ) -> SkillResult:
        """Place ``block_id`` (held by the gripper) at its target in ``structure``.

        ``placed``: block id -> observed world pose of the blocks already
        placed.  Returns a result whose ``data`` has ``pos_err`` (m),
        ``rot_err`` (rad), ``base_disp`` (m), ``steps``, ``controller`` and
        ``base`` (the block the observation took, or "virtual").
        """
        t0 = time.perf_counter()
        bt = structure.block(block_id).type
        block = bt.name if bt.name in ("rect", "sl") else "rect"
        T_target = np.asarray(structure.world_pose(block_id), dtype=float)
        if not hasattr(backend, "blocks") or not hasattr(backend, "client"):
            return self._open_loop(backend, block_id, T_target, grasp, t0)  # no policy needed
        try:
            predictor, env_kwargs, name = load_policy(self.policy, block, fallback=self.fallback)
        except PolicyMissing as exc:
            return SkillResult.fail(self.name, Failure.BAD_REQUEST, str(exc))
        base_id, T_base = support_block(structure, block_id, placed)
        from skills.placing import SUBSTEPS, PlaceBlockEnv, PlaceEnvConfig

        options = placing_options(structure, block_id, placed, grasp, getattr(backend.robot, "gripper", None))
        # The scripted controller may take up to SCRIPTED_EPISODES episodes (the env's 3 s each),
        # letting go at the time limit only in the last: a careful descent among placed blocks
        # can take longer than the env's task.  A residual policy adds to that same controller
        # (the env's residual base), episode by episode; any other learned policy gets the one
        # episode it knows.
        from skills.placing.scripted import ScriptedPlacer

        cfg = PlaceEnvConfig.from_dict(env_kwargs)
        if name == "scripted" or cfg.residual:
            # Each further episode doubles the alignment tolerances: a block that will not
            # line up as tightly as asked (it hangs a little turned in the fingers) still goes in.
            last = SCRIPTED_EPISODES - 1
            scripts = [
                ScriptedPlacer.for_config(cfg, release_at_time_limit=k == last, **_relaxed(options, 2.0**k))
                for k in range(SCRIPTED_EPISODES)
            ]
            episodes = [(script, None) if name == "scripted" else (predictor, script) for script in scripts]
        else:
            episodes = [(predictor, None)]
        if cfg.residual and cfg.residual_gate is not None:
            gate = residual_gate_for(cfg.residual_gate, options)
            env_kwargs = {**env_kwargs, "residual_gate": list(gate)}
        # Whatever the controller, the fingers open only to the careful release opening.
        stroke = float(backend.robot.gripper.stroke)
        min_closure = 1.0 - options["release_opening"] / stroke if "release_opening" in options else 0.0
        from tamp.sim_scene import set_anchored

        env = PlaceBlockEnv(**env_kwargs)
        info: dict[str, Any] = {}
        steps = 0
        held_body = backend.blocks[block_id]
        set_anchored(backend.client, held_body, False)  # as in the env: no anchored finger contacts
        for controller, base in episodes:
            if base is not None:
                env.residual_base = base
            try:
                obs = env.attach(
                    client=backend.client,
                    robot=backend.robot,
                    held_body=backend.blocks[block_id],
                    held_type=bt,
                    T_held_target=T_target,
                    base_body=backend.blocks.get(base_id) if base_id else None,
                    T_base=T_base,
                )
                done = False
                while not done:
                    action, _ = controller.predict(obs, deterministic=True)
                    action = np.array(action, dtype=np.float32)
                    if not cfg.residual:  # (a residual policy's base controller opens only that far)
                        action[6] = max(float(action[6]), min_closure)
                    obs, _, terminated, truncated, info = env.step(action)
                    steps += 1
                    done = terminated or truncated
                    if hasattr(backend, "stepped_elsewhere"):
                        backend.stepped_elsewhere(SUBSTEPS)  # its clock and, when recording, the GIF
            finally:
                env.detach()
            if info.get("released") or info.get("too_far"):
                break
        if not hasattr(backend, "stepped_elsewhere"):
            backend.sim_time += steps / 20.0
        if info.get("released"):
            set_anchored(backend.client, held_body, True)  # it rests now: no creeping
        # Up first, the fingers as the release left them, then open them fully.
        self._retreat(backend)
        backend.open_gripper()
        data = {
            "pos_err": info.get("pos_err"), "rot_err": info.get("rot_err"), "base_disp": info.get("base_disp"),
            "released": info.get("released"), "steps": steps, "controller": name, "base": base_id or "virtual",
        }  # fmt: skip
        stats = {"total_s": time.perf_counter() - t0}
        if not info.get("released", False):
            return SkillResult.fail(self.name, Failure.NO_PATH,
                                    f"the controller did not release the block in {steps / 20.0:.1f} s",
                                    stats=stats, **data)  # fmt: skip
        return SkillResult.ok(self.name, [], stats=stats, **data)

    def _retreat(self, backend: Any) -> None:
        from robots.kinematics import fk, ik
        from skills.motion import time_parameterize

        q = np.asarray(backend.joint_positions(), dtype=float)
        T = fk(q)
        T[2, 3] += self.retreat
        q_up = ik(T, seed=q).nearest(q)
        if q_up is None or np.max(np.abs(q_up - q)) > 0.5:
            return  # no straight retreat: the next motion plan backs off on its own
        model = backend.robot.robot
        traj = time_parameterize([q, q_up], np.asarray(model.vel_max) * 0.25, np.asarray(model.acc_max) * 0.5)
        backend.execute_trajectory(traj.checked_with(margin=CONTACT_MARGIN))  # released: nothing held

    def _open_loop(self, backend: Any, block_id: str, T_target: np.ndarray, grasp: Any, t0: float) -> SkillResult:
        """Descend onto the target, release and retreat, without feedback (backends that cannot see blocks).

        See the module docstring for the collision checks.  ``grasp`` (a
        :class:`skills.grasp.Grasp`) places the block exactly; without it (or
        without a known TCP offset) the descent is ``PREPLACE_HEIGHT - DROP``
        straight down from the measured pre-place flange pose.
        """
        from robots.kinematics import fk, ik
        from robots.models import UR10
        from skills.motion import time_parameterize
        from tamp.world import Attachment

        q = np.asarray(backend.joint_positions(), dtype=float)
        T_flange_tcp = _flange_tcp(backend)
        if grasp is not None and T_flange_tcp is not None:
            T_block = T_target.copy()
            T_block[2, 3] += DROP
            T_end = T_block @ np.asarray(grasp.T_block_tcp, dtype=float) @ np.linalg.inv(T_flange_tcp)
            held = Attachment(block_id, grasp.T_tcp_block, width=float(grasp.width))
        else:
            T_end = fk(q)
            T_end[2, 3] -= PREPLACE_HEIGHT - DROP  # transport leaves the block this far above its target
            held = None
        T_mid = T_end.copy()
        T_mid[2, 3] += CONTACT_ZONE
        q_mid, q_dn = ik(T_mid, seed=q).nearest(q), ik(T_end, seed=q).nearest(q)
        plan_s = time.perf_counter() - t0
        if q_mid is None or q_dn is None or float(np.max(np.abs(q_dn - q))) > 0.6:
            return SkillResult.fail(
                self.name, Failure.NO_IK, f"no IK on the pre-place arm branch for the open-loop descent of {block_id!r}"
            )
        m = backend.robot.robot if hasattr(backend, "robot") else UR10
        vmax, amax = np.asarray(m.vel_max), np.asarray(m.acc_max)

        def move(path: list[np.ndarray], margin: float, carried: Any, speed: float) -> None:
            traj = time_parameterize(path, vmax * speed, amax * 2 * speed)
            backend.execute_trajectory(traj.checked_with(margin=margin, held=carried))

        # 25 % of the joint limits in free space, 10 % near the placement.
        move([q, q_mid], FREE_MARGIN, held, 0.25)
        move([q_mid, q_dn], CONTACT_MARGIN, held, 0.1)
        # Let go with the careful release opening (as in simulation), up, then open fully.
        if grasp is not None:
            backend.set_gripper(release_opening(float(grasp.width), _gripper_model(backend)))
        else:
            backend.open_gripper()
        _released_at_target(backend, block_id, T_target)
        q_now = np.asarray(backend.joint_positions(), dtype=float)
        move([q_now, q_mid], CONTACT_MARGIN, None, 0.1)
        move([q_mid, q], FREE_MARGIN, None, 0.25)
        backend.open_gripper()
        # plan_s only (no total_s): the build report counts the motions as execution, not planning.
        stats = {"plan_s": plan_s, "wall_s": time.perf_counter() - t0}
        return SkillResult.ok(self.name, [], stats=stats, controller="open-loop", pos_err=None, rot_err=None,
                              measured=False)  # fmt: skip


def _gripper_model(backend: Any) -> Any:
    """The gripper model the backend plans with (its planning world's, else its own), or None."""
    for owner in (getattr(backend, "planning_world", None), backend):
        gripper = getattr(getattr(owner, "robot", None), "gripper", None)
        if gripper is not None and hasattr(gripper, "T_flange_tcp") and hasattr(gripper, "stroke"):
            return gripper
    return None


def _flange_tcp(backend: Any) -> np.ndarray | None:
    """The TCP in the flange frame the backend plans with, or None."""
    g = _gripper_model(backend)
    return None if g is None else np.asarray(g.T_flange_tcp, dtype=float)


def _released_at_target(backend: Any, block_id: str, T_target: np.ndarray) -> None:
    """Tell the backend's planning world that the held block now stands at its target (nothing held)."""
    w = getattr(backend, "planning_world", None)
    state = getattr(w, "state", None)
    if state is not None and hasattr(w, "sync") and getattr(state, "held", None) == block_id:
        q = tuple(float(x) for x in backend.joint_positions())
        w.sync(state.with_placed(block_id, T_target, q=q))


def support_block(structure: Any, block_id: str, placed: dict[str, np.ndarray]) -> tuple[str | None, np.ndarray]:
    """The placed block the observation takes as the base, and its pose.

    The nearest placed block whose target lies below the target of
    ``block_id`` (what it rests on); failing that the nearest placed block
    within 0.15 m; failing that a virtual block exactly under the target.
    """
    T_t = np.asarray(structure.world_pose(block_id), dtype=float)
    best: tuple[float, str] | None = None
    for bid, T in placed.items():
        Tt = np.asarray(structure.world_pose(bid), dtype=float)
        d = float(np.linalg.norm(Tt[:3, 3] - T_t[:3, 3]))
        below = Tt[2, 3] < T_t[2, 3] - 1e-3
        key = d if below else d + 1.0
        if (below or d < 0.15) and (best is None or key < best[0]):
            best = (key, bid)
    if best is not None:
        return best[1], np.asarray(placed[best[1]], dtype=float)
    h = structure.block(block_id).type.extents[2]
    T_virtual = T_t.copy()
    T_virtual[2, 3] -= h
    return None, T_virtual


# --------------------------------------------------------------------------- placing among placed blocks

RELEASE_GAP = 0.008
"""Gap (m) the release opens between each finger and the block (the RH-P12-RN
would open to its full 106 mm stroke and sweep whatever stands beside the block)."""
GRIPPER_CLEARANCE = 0.002
"""Least gap (m) between the gripper, opened to release, and any placed block
along the block's approach and the retreat (the grasp approach's margin)."""
ROOMY_CLEARANCE = 0.005
"""Grasps whose gripper clears the placed blocks by less than this (m) come after all others."""
NEIGHBOUR_GAP = 0.005
"""A placed block within this distance (m) of the target's footprint stands beside it."""
HOVER_MARGIN = 0.005
"""Height (m) above the tallest neighbour at which the held block is aligned before it goes down."""
LATERAL_APPROACH = 0.03
"""How far (m) back along a sideways approach direction the held block is aligned."""
NEAR_SPEED = 0.05
"""Greatest speed (m/s) of the held block while it moves in past its neighbours."""
RETREAT_CLEARANCE = 0.003
"""Height (m) of the fingertips above the released block's top where the retreat speeds up."""
FLUSH_GAP = 0.0002
"""Gap (m) left at those faces: pressed against a neighbour by the arm, a block springs off it when let go."""
FLUSH_OFFSET = 0.001
"""How far (m) the held block stays off the side faces it must end up flush against until it is
almost down (see :class:`skills.placing.scripted.ScriptedPlacer`'s ``offset``)."""
RISE = PREPLACE_HEIGHT
"""Height (m) above the approach's start that the gripper's clearance is checked up to (the whole descent)."""
SCRIPTED_EPISODES = 3
"""Most placing-environment episodes (3 s each) the scripted controller may take for one block."""


def _relaxed(options: dict[str, Any], factor: float) -> dict[str, Any]:
    """``options`` with the alignment and release tolerances times ``factor``."""
    out = dict(options)
    for key in ("align_tol", "align_rot_tol", "align_tilt_tol", "release_tol"):
        if key in out:
            out[key] = out[key] * factor
    return out


def release_opening(width: float, gripper: Any = None, gap: float = RELEASE_GAP) -> float:
    """Opening (m) of a careful release of a block grasped ``width`` wide: ``gap`` per side, at most the stroke."""
    from robots.models import RH_P12_RN

    g = gripper or RH_P12_RN
    return float(min(g.stroke, width + 2 * gap))


def gripper_parts_tcp(opening: float, gripper: Any = None) -> list:
    """The gripper's collision boxes in the TCP frame (:class:`tamp.geometry.Convex`): both fingers at
    ``opening`` and the housing (the generated URDF's, robots/urdfgen.py)."""
    from robots.models import RH_P12_RN
    from skills.placing.targets import PALM_GAP, finger_boxes_tcp
    from tamp.geometry import Convex

    g = gripper or RH_P12_RN
    parts = [Convex.box(c, h) for c, h in finger_boxes_tcp(opening, g)]
    length = g.tcp_offset - PALM_GAP
    width = 0.09 if g.stroke < 0.09 else 0.13
    parts.append(Convex.box((0.0, 0.0, -PALM_GAP - length / 2), (0.03, width / 2, length / 2)))
    return parts


def approach_direction(structure: Any, block_id: str) -> np.ndarray:
    """Unit direction (world) of the last motion of ``block_id`` into its target (the spec's ``approach``)."""
    a = np.asarray(structure.block(block_id).approach, dtype=float)
    a = np.asarray(structure.scene.T_world_place, dtype=float)[:3, :3] @ a
    return a / float(np.linalg.norm(a))


def _placed_parts(structure: Any, placed: dict[str, np.ndarray]) -> list[tuple[str, Any]]:
    return [(bid, part.transformed(np.asarray(T, dtype=float))) for bid, T in placed.items()
            for part in structure.block(bid).type.parts]  # fmt: skip


def gripper_clearance(
    structure: Any,
    block_id: str,
    grasp: Any,
    placed: dict[str, np.ndarray],
    *,
    opening: float | None = None,
    gripper: Any = None,
    rise: float = RISE,
    cap: float = 0.05,
) -> tuple[float, str | None]:
    """Least gap (m, at most ``cap``; negative: overlap) between the gripper holding ``block_id`` with
    ``grasp`` and the ``placed`` blocks (id -> world pose), over the block's way in and the retreat.

    The gripper is opened to ``opening`` (default :func:`release_opening` of the
    grasp) everywhere, swept from the target back along the block's approach
    direction by :data:`LATERAL_APPROACH` (sideways approaches) and up by
    ``rise``.  Exact geometry (separating axes: the gap is a lower bound).
    Returns (gap, the nearest block's id or None).
    """
    from tamp.geometry import depth

    T_tcp = np.asarray(structure.world_pose(block_id), dtype=float) @ np.asarray(grasp.T_block_tcp, dtype=float)
    o = release_opening(float(grasp.width), gripper) if opening is None else float(opening)
    a = approach_direction(structure, block_id)
    back = np.zeros(3) if a[2] < -0.999 else -a * LATERAL_APPROACH
    up = np.array([0.0, 0.0, rise])
    sweeps = []
    for part in gripper_parts_tcp(o, gripper):
        pw = part.transformed(T_tcp)
        sweeps.append(pw.swept(back).swept(up) if back.any() else pw.swept(up))
    best, who = cap, None
    for bid, part in _placed_parts(structure, placed):
        if bid == block_id:
            continue
        plo, phi = part.aabb()
        for sw in sweeps:
            slo, shi = sw.aabb()
            if np.any(slo - cap >= phi) or np.any(plo - cap >= shi):
                continue
            d, _ = depth(sw, part)
            if -d < best:
                best, who = -d, bid
    return float(best), who


def grasps_for_target(
    structure: Any,
    block_id: str,
    placed: dict[str, np.ndarray],
    candidates: list,
    *,
    clearance: float = GRIPPER_CLEARANCE,
    gripper: Any = None,
) -> tuple[list, str]:
    """The ``candidates`` (grasps, best first) whose gripper clears the ``placed`` blocks by
    ``clearance`` at the target of ``block_id`` (see :func:`gripper_clearance`), in their order
    but those clearing by less than :data:`ROOMY_CLEARANCE` last (their score lowered by 1, so
    that the grasp planner, which ranks by score, also tries them last), and, when none does,
    why (the best one's nearest block).
    """
    from dataclasses import replace

    keep, roomy, worst = [], [], None
    cache: dict[bytes, tuple[float, str | None]] = {}
    for g in candidates:
        # Both TCP yaws of a grasp put the symmetric gripper in the same place.
        T = np.asarray(g.T_block_tcp, dtype=float)
        key = np.round(T[:3, 3], 6).tobytes() + np.round(np.abs(T[:3, :3]), 6).tobytes() + str(g.width).encode()
        if key not in cache:
            cache[key] = gripper_clearance(structure, block_id, g, placed, gripper=gripper)
        gap, who = cache[key]
        if gap >= ROOMY_CLEARANCE:
            roomy.append(g)
        elif gap >= clearance:
            # Tight: only where nothing roomier is left (the grasp planner ranks by score).
            keep.append(replace(g, score=g.score - 1.0))
        elif worst is None:
            worst = (gap, who)
    keep = roomy + keep
    why = ""
    if not keep:
        gap, who = worst if worst is not None else (0.0, None)
        why = (f"no grasp of block {block_id!r} keeps the gripper {clearance * 1000:.0f} mm clear of the placed "
               f"blocks at its target (best: {gap * 1000:.1f} mm from {who!r})")  # fmt: skip
    return keep, why


def place_grasp_candidates(block_type: Any, gripper: Any = None) -> list:
    """Grasp candidates for building: :func:`skills.grasp.grasp_candidates` with shallower grasps too
    (every 2.5 mm up to 30 mm above the deepest), the fingers 3 mm from the faces at the widest
    (a brick held across its length in the 106 mm stroke) and the fingertips 2 mm clear of any
    lower step of the block.  Best first."""
    from robots.models import RH_P12_RN
    from skills.grasp import grasp_candidates

    return grasp_candidates(block_type, gripper=gripper or RH_P12_RN, min_clearance=0.003, tip_clearance=0.002,
                            raises=tuple(0.0025 * k for k in range(13)))  # fmt: skip


STRUCTURE_GATE_MARGIN = 0.03
"""Extra distance (m) by which a residual policy's gate is moved out among placed blocks."""


def residual_gate_for(trained: tuple[float, float], options: dict[str, Any]) -> tuple[float, float]:
    """A residual policy's gate (inner, outer, m) for a placement with scripted ``options``.

    In training the residual has faded out by the time the block reaches the
    script's hover point (2 cm above the target); here the gate moves out by
    however much farther this placement's hover point is (a taller
    neighbour, a sideways approach, an offset off flush faces), and by
    :data:`STRUCTURE_GATE_MARGIN` more when the block goes in among placed
    blocks or sideways, so that the learned residual never acts near a
    neighbour: there only the structure-aware script moves the block.
    """
    from skills.placing.scripted import APPROACH_HEIGHT

    inner, outer = (float(x) for x in trained)
    hover = float(options.get("approach_height", APPROACH_HEIGHT))
    shift = max(0.0, hover - APPROACH_HEIGHT) + float(np.linalg.norm(options.get("offset", (0.0, 0.0, 0.0))))
    if "near_speed" in options or "approach" in options:
        shift += STRUCTURE_GATE_MARGIN
    return inner + shift, outer + shift


def placing_options(
    structure: Any, block_id: str, placed: dict[str, np.ndarray], grasp: Any = None, gripper: Any = None
) -> dict[str, Any]:
    """:class:`skills.placing.scripted.ScriptedPlacer` options for placing ``block_id`` among the ``placed`` blocks.

    The grasped width, a careful release opening (:func:`release_opening`) and
    a slow start of the retreat until the fingertips clear the block's top;
    the spec's approach direction; when placed blocks stand beside the
    target (within :data:`NEIGHBOUR_GAP` of its footprint, rising above its
    bottom), the block is aligned tightly (0.5 mm, turned 0.2 deg, tilted 0.6 deg) :data:`HOVER_MARGIN`
    above the tallest of them and moves in at most :data:`NEAR_SPEED`; where it
    must end up flush against side faces of placed blocks (all on one side),
    it comes down :data:`FLUSH_OFFSET` away from them, closes in to
    :data:`FLUSH_GAP` over the last 3 mm and is let go only within 0.5 mm of
    its target.
    """
    from skills.placing.targets import fingertip_depth

    opts: dict[str, Any] = {}
    a = approach_direction(structure, block_id)
    bt = structure.block(block_id).type
    T_t = np.asarray(structure.world_pose(block_id), dtype=float)
    corners = bt.bbox_vertices() @ T_t[:3, :3].T + T_t[:3, 3]
    lo, hi = corners.min(axis=0), corners.max(axis=0)
    if grasp is not None:
        opts["width"] = float(grasp.width)
        opts["release_opening"] = release_opening(float(grasp.width), gripper)
        # The opened fingers rise slowly until their tips clear the block's top.
        opts["retreat_clear"] = float(hi[2] - T_t[2, 3]) + fingertip_depth() + RETREAT_CLEARANCE
    from tamp.geometry import face_contact

    held = [part.transformed(T_t) for part in bt.parts]
    top = -np.inf
    flush: list[tuple[np.ndarray, float]] = []
    for bid, part in _placed_parts(structure, placed):
        if bid == block_id:
            continue
        plo, phi = part.aabb()
        beside = np.all(plo[:2] < hi[:2] + NEIGHBOUR_GAP) and np.all(phi[:2] > lo[:2] - NEIGHBOUR_GAP)
        if beside and phi[2] > lo[2] + 1e-3:
            top = max(top, float(phi[2]))
            for h in held:
                c = face_contact(h, part, tol=0.001)
                if c is not None and abs(c.normal[2]) < 0.1:
                    flush.append((np.asarray(c.normal, dtype=float), float(c.area)))
    if a[2] > -0.999:
        opts["approach"] = tuple(float(x) for x in a)
        opts["approach_height"] = LATERAL_APPROACH
    if np.isfinite(top):
        opts.update(align_tol=0.0005, align_ramp=0.001, align_rot_tol=0.003, align_tilt_tol=0.01,
                    align_rot_ramp=0.005, near_speed=NEAR_SPEED)  # fmt: skip
        if "approach" not in opts:
            opts["approach_height"] = max(0.02, top - lo[2] + HOVER_MARGIN)
        opts["near_height"] = opts["approach_height"]
    if flush:
        away = -sum(n * area for n, area in flush)
        away[2] = 0.0
        norm = float(np.linalg.norm(away))
        if norm > 1e-9 and all(float(away @ n) / norm < -0.2 for n, _ in flush):
            opts["offset"] = tuple(float(x) for x in away / norm * FLUSH_OFFSET)
            opts["offset_kept"] = FLUSH_GAP
            opts["release_tol"] = 0.0005
    return opts


__all__ = [
    "PlaceSkill", "PolicyMissing", "approach_direction", "grasps_for_target", "gripper_clearance",
    "load_policy", "place_grasp_candidates", "placing_options", "release_opening", "residual_gate_for",
    "shipped_policy",
    "support_block",
]  # fmt: skip
