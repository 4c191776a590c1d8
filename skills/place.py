"""PlaceSkill: run a placing policy closed-loop on a backend.

The skill starts where :class:`skills.transport.TransportSkill` ends (the
held block 0.3 m above its target, the TCP pointing down), runs the policy at
20 Hz for at most 3 s through the placing environment's observation and
actuation code (:meth:`skills.place_env.PlaceBlockEnv.attach`, so a policy
sees on a backend exactly what it saw in training), makes sure the gripper
is open, and retreats straight up.

The observation holds two blocks: the held one and the block it is placed
on.  In a structure that is the already-placed block nearest below the
target (the one it rests on, or the nearest one it must not disturb).  A
block that goes straight onto the table has none; the observation then shows
a *virtual* base block exactly under the target (the "stacked" training
configuration), which keeps the policy in the situation it was trained for;
the virtual block has no body and cannot be disturbed.

Policies: ``"td3"`` loads the shipped ``skills/policies/place_<block>.zip``
(with the environment options it was trained with, from the ``.env.json``
next to it); ``"scripted"`` uses :class:`skills.scripted.ScriptedPlacer`;
any other string is a path to an SB3 zip.  With ``fallback="scripted"`` a
missing policy falls back to the scripted controller; by default it is an
error, so nobody mistakes the script for the learned policy.

Only backends that can observe block poses and step their physics at the
control rate (the simulation backend) support closed-loop placing; on the
UR10 backend :meth:`PlaceSkill.run` places open-loop (descend, release,
retreat) and says so in the result.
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
    from skills.place_env import PlaceEnvConfig, load_env_kwargs
    from skills.scripted import ScriptedPlacer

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
        try:
            predictor, env_kwargs, name = load_policy(self.policy, block, fallback=self.fallback)
        except PolicyMissing as exc:
            return SkillResult.fail(self.name, Failure.BAD_REQUEST, str(exc))
        T_target = np.asarray(structure.world_pose(block_id), dtype=float)
        base_id, T_base = support_block(structure, block_id, placed)
        if not hasattr(backend, "blocks") or not hasattr(backend, "client"):
            return self._open_loop(backend, T_target, t0)
        from skills.place_env import PlaceBlockEnv

        env = PlaceBlockEnv(**env_kwargs)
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
            info: dict[str, Any] = {}
            steps = 0
            done = False
            while not done:
                action, _ = predictor.predict(obs, deterministic=True)
                obs, _, terminated, truncated, info = env.step(action)
                steps += 1
                done = terminated or truncated
            backend.sim_time += steps / 20.0
        finally:
            env.detach()
        backend.open_gripper()
        self._retreat(backend)
        data = {
            "pos_err": info.get("pos_err"), "rot_err": info.get("rot_err"), "base_disp": info.get("base_disp"),
            "released": info.get("released"), "steps": steps, "controller": name, "base": base_id or "virtual",
        }  # fmt: skip
        stats = {"total_s": time.perf_counter() - t0}
        if not info.get("released", False):
            return SkillResult.fail(self.name, Failure.NO_PATH, "the policy did not release the block in 3 s",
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
        backend.execute_trajectory(traj)

    def _open_loop(self, backend: Any, T_target: np.ndarray, t0: float) -> SkillResult:
        """Descend onto the target, release and retreat, without feedback (backends that cannot see blocks)."""
        from robots.kinematics import fk, ik
        from skills.motion import time_parameterize

        q = np.asarray(backend.joint_positions(), dtype=float)
        T = fk(q)
        T[2, 3] -= PREPLACE_HEIGHT - 0.002  # transport leaves the block this far above its target
        q_dn = ik(T, seed=q).nearest(q)
        if q_dn is None:
            return SkillResult.fail(self.name, Failure.NO_IK, "no IK for the open-loop descent")
        m = backend.robot.robot if hasattr(backend, "robot") else None
        vmax = np.asarray(m.vel_max if m else (2.094,) * 6) * 0.1
        amax = np.asarray(m.acc_max if m else (3.0,) * 6) * 0.3
        backend.execute_trajectory(time_parameterize([q, q_dn], vmax, amax))
        backend.open_gripper()
        backend.execute_trajectory(time_parameterize([q_dn, q], vmax, amax))
        return SkillResult.ok(self.name, [], stats={"total_s": time.perf_counter() - t0}, controller="open-loop")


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


__all__ = ["PlaceSkill", "PolicyMissing", "load_policy", "shipped_policy", "support_block"]
