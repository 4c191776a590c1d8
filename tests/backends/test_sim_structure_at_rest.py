"""A built structure stands still in the sim backend: its contacts converge every physics step.

The seven-block SL tower set on its targets (friction anchors on, as after a placement): at the
backend's default 100 solver iterations its contacts converge and it stands still while it stands and
while the arm swings past; at 50 (the backend before) its island does not converge and it creeps, with
SL as 3 boxes by well under the 1 mm a build allows (a block corner 0.35 mm within 1 s; 0.6 mm as 4 boxes).
See tamp.backends.sim.SOLVER_ITERATIONS.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pybullet as p

from skills.motion import time_parameterize
from tamp.backends.sim import SOLVER_ITERATIONS, SimBackend
from tamp.blocks import set_block_pose
from tamp.geometry import quat_xyzw_from_matrix
from tamp.sim_scene import build_sim_scene, set_anchored
from tamp.spec import load_spec

SPECS = Path(__file__).resolve().parents[2] / "specs"


def _standing_tower(solver_iterations: int = SOLVER_ITERATIONS) -> tuple[SimBackend, dict[str, np.ndarray]]:
    structure = load_spec(SPECS / "sl_tower.yaml")
    backend = SimBackend(scene_builder=lambda c: build_sim_scene(c, structure), solver_iterations=solver_iterations)
    for bid in structure.ids:
        T = structure.world_pose(bid)
        body = backend.block_body(bid)
        set_block_pose(backend.client, body, [float(v) for v in T[:3, 3]], quat_xyzw_from_matrix(T[:3, :3]))
        p.resetBaseVelocity(body, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], physicsClientId=backend.client)
        set_anchored(backend.client, body, True)
    corners = {bid: structure.block(bid).type.bbox_vertices() for bid in structure.ids}
    return backend, corners


def _corner_motion_mm(corners: dict[str, np.ndarray], A: dict[str, np.ndarray], B: dict[str, np.ndarray]) -> float:
    """The largest distance (mm) any block's bounding-box corner moved from poses ``A`` to ``B``."""
    moved = 0.0
    for bid, V in corners.items():
        a = V @ A[bid][:3, :3].T + A[bid][:3, 3]
        b = V @ B[bid][:3, :3].T + B[bid][:3, 3]
        moved = max(moved, float(np.max(np.linalg.norm(a - b, axis=1))))
    return moved * 1000.0


def _swing_the_arm(backend: SimBackend) -> None:
    q0 = backend.joint_positions()
    model = backend.robot.robot
    q1 = q0 + np.array([0.6, 0.2, -0.2, 0.0, 0.0, 0.0])
    traj = time_parameterize([q0, q1, q0], np.asarray(model.vel_max) * 0.5, np.asarray(model.acc_max))
    backend.execute_trajectory(traj)


def _moved_at_rest_and_after_a_swing(solver_iterations: int) -> tuple[float, float]:
    backend, corners = _standing_tower(solver_iterations)
    with backend:
        backend.settle(0.3)  # the contacts of the teleported blocks form
        start = backend.block_poses()
        backend.settle(1.0)
        at_rest = _corner_motion_mm(corners, start, backend.block_poses())
        _swing_the_arm(backend)
        backend.settle(0.2)
        return at_rest, _corner_motion_mm(corners, start, backend.block_poses())


def test_an_sl_tower_stands_still_at_rest_and_while_the_arm_moves_when_its_contacts_converge() -> None:
    assert SOLVER_ITERATIONS >= 100
    at_rest, after_swing = _moved_at_rest_and_after_a_swing(SOLVER_ITERATIONS)
    assert at_rest < 0.1 and after_swing < 0.1


def test_at_50_iterations_the_tower_creeps_but_well_inside_the_build_s_1_mm() -> None:
    at_rest, after_swing = _moved_at_rest_and_after_a_swing(50)
    assert at_rest > 0.1  # not converged: the reason for 100
    assert after_swing < 0.5  # SL as 3 boxes; as 4 boxes it was 0.6 mm in the first second


def test_blocks_fall_asleep_and_set_anchored_wakes_a_block_it_moved() -> None:
    """Blocks at rest fall asleep (awake, SL columns placed 0.4 mm off walk about 0.5 mm a minute:
    mixed_field's col0_2 moved 1.1 mm over its build, see tamp.sim_scene.set_anchored); a sleeping
    block lifted by code stays in the air until woken, and set_anchored wakes the block it re-anchors."""
    structure = load_spec(SPECS / "rect_stack_2.yaml")
    with SimBackend(scene_builder=lambda c: build_sim_scene(c, structure)) as backend:
        c, body = backend.client, backend.block_body(structure.ids[0])
        backend.settle(3.0)  # 2 s below Bullet's thresholds: asleep
        pos, orn = p.getBasePositionAndOrientation(body, physicsClientId=c)
        up = (pos[0], pos[1], pos[2] + 0.05)
        p.resetBasePositionAndOrientation(body, up, orn, physicsClientId=c)
        backend.settle(0.5)
        assert p.getBasePositionAndOrientation(body, physicsClientId=c)[0][2] > pos[2] + 0.049  # asleep: it hangs
        set_anchored(c, body, True)
        backend.settle(1.0)
        z = p.getBasePositionAndOrientation(body, physicsClientId=c)[0][2]
        assert abs(z - pos[2]) < 0.001  # woken: it fell back
