"""A custom pipeline on its own scene, from the public skills API.

    python examples/custom_pipeline.py

Two bricks, defined inline (no spec file): the script grasps each from its
pocket, carries it above its target and places it with ``PlaceSkill``,
printing what every skill reports.  Nothing here is special to the shipped
pipeline: swap a skill, change a margin, or plan against your own scene.
"""

from __future__ import annotations

import numpy as np

from skills import GraspSkill, PlaceSkill, TransportSkill
from tamp.backends.sim import SimBackend
from tamp.sim_scene import build_sim_scene
from tamp.spec import parse_spec
from tamp.world import BuildState, PlanningWorld

SPEC = """
name: my_two_bricks
blocks:
  - {id: first,  type: rect, position: [0.05, 0.10, 0.025], rotation: [0, 0, 30]}
  - {id: second, type: rect, position: [0.05, 0.10, 0.075], rotation: [0, 0, 120]}
"""


def main() -> int:
    structure = parse_spec(SPEC, source="custom_pipeline.py")
    grasp = GraspSkill(d_min=0.005, d_min_approach=0.002)
    transport = TransportSkill(lift=0.05, preplace_offset=(0.0, 0.0, 0.3))
    place = PlaceSkill(policy="td3")
    with (
        SimBackend(scene_builder=lambda c: build_sim_scene(c, structure)) as backend,
        PlanningWorld(structure) as world,
    ):
        state = BuildState(q=tuple(backend.joint_positions()))
        for block in ("first", "second"):
            g = grasp.plan(world, state, block)
            print(f"{block}: grasp {'ok' if g else g.reason} ({g.stats.get('total_s', 0):.2f} s)")
            if not g:
                return 1
            grasp.execute(g, backend)
            held = GraspSkill.next_state(g).with_q(tuple(backend.joint_positions()))
            t = transport.plan(world, held, block, grasp=g)
            print(f"{block}: transport {'ok' if t else t.reason} ({t.stats.get('total_s', 0):.2f} s)")
            if not t:
                return 1
            transport.execute(t, backend)
            at_preplace = TransportSkill.next_state(t).with_q(tuple(backend.joint_positions()))
            r = place.run(world, at_preplace, block, backend, grasp=g.data["grasp"])
            T = backend.block_poses()[block]
            err = np.linalg.norm(T[:3, 3] - structure.world_pose(block)[:3, 3]) * 1000
            print(f"{block}: place {'ok' if r else r.reason}, position error {err:.2f} mm")
            state = state.with_placed(block, T, q=tuple(backend.joint_positions()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
