"""Re-orienting a block by regrasping: put it down in another stable rest and grasp it again.

Every grasp of the build points the TCP straight down at the block
(:class:`skills.grasp.GraspSkill` in the pocket, :class:`skills.place.PlaceSkill`
at the target), so a grasp keeps the block's *down* direction (the
block-frame direction that points at the floor): a block that waits in its
pocket on another face than it stands on at its target
(``pickup_rotation`` in the spec) has no direct grasp.  Then the block is
re-oriented (Ali and Lee 2020, conclusion; the classic regrasp of
Tournassoud, Lozano-Perez and Mazer 1987):

1. grasp it from above in the rest it is in,
2. carry it to the scene's *regrasp area* (a free part of the place table)
   and put it down there on another stable face (:mod:`tamp.rests`): the
   TCP is then tilted (horizontal for a box), the fingers and the gripper
   clear of the table,
3. let go, and grasp it again from above in its new rest,

repeated until its down direction is the target's; then the usual
transport and place follow.  :func:`plan_regrasps` finds the fewest
put-downs by breadth-first search on a graph (networkx) whose nodes are the
block's stable rests and whose edges are the grasps that hold it from above
in one rest and put it down, clear of the table, in another.  A block whose
pickup rest is its target's gets no extra steps.

:class:`PutDownSkill` executes step 2's last part (after
:class:`skills.transport.TransportSkill` carried the block above the put-down
pose): straight down to :data:`skills.place.DROP` above the pose, release,
straight back up, checked like the open-loop placement
(:mod:`skills.place`).

Frames: world = robot base frame; grasps in the block frame.  Units: metres, radians.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import networkx as nx
import numpy as np

from robots.kinematics import ik_tcp
from robots.models import RH_P12_RN, UR10, GripperModel
from skills.base import Failure, Skill, SkillResult
from skills.grasp import Grasp, place_grasp_candidates
from skills.motion import first_collision, time_parameterize
from skills.place import CONTACT_MARGIN, DROP, FREE_MARGIN, _open_loop_plan
from skills.placing.structure import release_opening
from skills.placing.targets import finger_boxes_tcp
from tamp.backends.base import Backend, SteppedPhysics
from tamp.errors import RegraspError
from tamp.rests import SAME_REST_DEG, Rest, angle_deg, down_of, rest_of, stable_rests
from tamp.structure import Structure
from tamp.world import Attachment, BuildState, PlanningWorld

TABLE_CLEARANCE = 0.008
"""Least height (m) of the fingers, the gripper body and the wrist above the table at a put-down."""
MAX_PUT_DOWNS = 3
"""Longest regrasp sequence searched (put-downs)."""
YAW_STEPS_DEG = (0.0, 30.0, -30.0, 60.0, -60.0, 90.0, -90.0, 180.0)
"""Turns (deg) about the vertical, from the tool pointing away from the robot, tried for a put-down pose."""
MAX_OPTIONS = 8
"""Put-down options kept per pair of rests (each costs IK)."""
PUT_DOWN_HEIGHT = 0.12
"""Height (m) above a put-down pose where transport leaves the block (the 0.3 m of a placement would need more
than the descent's 0.6 rad of joint motion with the tool horizontal at the UR10's reach)."""
MAX_TCP_UP = 0.2
"""Largest upward component of the TCP z axis at a put-down (0: horizontal)."""

# The gripper body and the wrist behind it, as boxes (centre, half extents) in the TCP frame:
# the RH-P12-RN's housing (robots/grippers/rh_p12_rn.urdf: 0.06 x 0.13 x 0.115 m from the flange)
# and a box round the UR10's last wrist link (0.1 m across, 0.1 m behind the flange).
_HOUSING = ((0.0, 0.0, 0.0575), (0.03, 0.065, 0.0575))
_WRIST = ((0.0, 0.0, -0.05), (0.05, 0.05, 0.05))


@dataclass(frozen=True)
class PutDown:
    """One put-down of a regrasp sequence: the ``rest`` the block is put down in, and the ways to do it
    (``options``: a grasp that holds the block from above in the rest before, and the block's world pose
    (4x4) in the regrasp area with that grasp), best first."""

    rest: Rest
    options: tuple[tuple[Grasp, np.ndarray], ...]

    @property
    def grasps(self) -> list[Grasp]:
        """The distinct grasps of the options, in order."""
        out: list[Grasp] = []
        for g, _ in self.options:
            if all(g is not o for o in out):
                out.append(g)
        return out


@dataclass(frozen=True)
class RegraspPlan:
    """How a block gets from its pickup rest to its target's down direction: ``put_downs`` (empty: a direct
    grasp), ``pickup`` (the rest in its pocket)."""

    block_id: str
    pickup: Rest | None
    put_downs: tuple[PutDown, ...] = ()
    stats: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.put_downs)

    def describe(self) -> list[dict[str, Any]]:
        """JSON-ready: one entry per put-down (the rest's face, its roll/pitch/yaw, the first option's grasp
        approach and the block's position)."""
        out = []
        for pd in self.put_downs:
            g, T = pd.options[0]
            out.append({"rest": pd.rest.name(), "rest_rpy_deg": list(pd.rest.rpy_deg), "grasp_approach": g.approach,
                        "at": [round(float(v), 4) for v in T[:3, 3]], "options": len(pd.options)})  # fmt: skip
        return out


def _top_down(g: Grasp, down: np.ndarray) -> bool:
    """Whether grasp ``g`` points the TCP straight down when the block's ``down`` (block frame) is down."""
    return angle_deg(np.asarray(g.T_block_tcp)[:3, 2], down) < SAME_REST_DEG


def _gripper_low(T_world_tcp: np.ndarray, g: Grasp, gripper: GripperModel) -> float:
    """Lowest point (m, world z) of the fingers (opened to release), the gripper body and the wrist."""
    boxes: list[tuple[np.ndarray, np.ndarray]] = list(
        finger_boxes_tcp(release_opening(float(g.width), gripper), gripper)
    )
    off = float(gripper.tcp_offset)
    for centre, half in (_HOUSING, _WRIST):
        boxes.append((np.array([centre[0], centre[1], centre[2] - off]), np.array(half)))
    low = math.inf
    R, t = T_world_tcp[:3, :3], T_world_tcp[:3, 3]
    for c, h in boxes:
        corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * np.asarray(h)
        low = min(low, float(np.min(((corners + np.asarray(c)) @ R.T + t)[:, 2])))
    return low


def _rotz(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def put_down_options(
    structure: Structure,
    block_id: str,
    before: Rest,
    after: Rest,
    grasps: list[Grasp],
    *,
    gripper: GripperModel,
    max_options: int = MAX_OPTIONS,
) -> list[tuple[Grasp, np.ndarray]]:
    """Ways to put a block held from above in rest ``before`` down in rest ``after`` in the regrasp area:
    (grasp, block pose) pairs with an IK solution, the gripper at least :data:`TABLE_CLEARANCE` above the
    table, best first (highest gripper, then grasp score), each at the smallest turn from the tool
    pointing away from the robot that reaches; at most ``max_options``."""
    scene = structure.scene
    if scene.regrasp_area is None:
        return []
    bt = structure.block(block_id).type
    (cx, cy), _ = scene.regrasp_area
    centre = scene.T_world_place @ np.array([cx, cy, 0.0, 1.0])
    top = float(centre[2])
    radial = math.atan2(centre[1], centre[0])
    Tf = gripper.T_flange_tcp
    # Heights first (cheap, the same at every turn about the vertical), IK only for the best.
    ranked: list[tuple[float, float, Grasp, float]] = []
    for g in grasps:
        if not _top_down(g, np.asarray(before.down)):
            continue
        z0 = after.R @ np.asarray(g.T_block_tcp)[:3, 2]
        if z0[2] > MAX_TCP_UP:
            continue
        yaw0 = radial - math.atan2(z0[1], z0[0]) if math.hypot(z0[0], z0[1]) > 1e-6 else 0.0
        T0 = np.eye(4)
        T0[:3, :3] = after.R
        T0[2, 3] = -float(np.min((bt.bbox_vertices() @ after.R.T)[:, 2]))
        clear = _gripper_low(T0 @ np.asarray(g.T_block_tcp), g, gripper)
        if clear >= TABLE_CLEARANCE:
            ranked.append((-round(clear, 3), -g.score, g, yaw0))
    ranked.sort(key=lambda o: o[:2])
    out: list[tuple[Grasp, np.ndarray]] = []
    for _, _, g, yaw0 in ranked:
        for step in YAW_STEPS_DEG:
            R = _rotz(yaw0 + math.radians(step)) @ after.R
            T = np.eye(4)
            T[:3, :3] = R
            T[:3, 3] = (centre[0], centre[1], top - float(np.min((bt.bbox_vertices() @ R.T)[:, 2])))
            T_tcp = T @ np.asarray(g.T_block_tcp)
            T_up = T_tcp.copy()
            T_up[2, 3] += PUT_DOWN_HEIGHT
            if ik_tcp(T_tcp, Tf, UR10).solutions and ik_tcp(T_up, Tf, UR10).solutions:
                out.append((g, T))
                break  # the smallest turn that reaches
        if len(out) >= max_options:
            break
    return out


def plan_regrasps(structure: Structure, block_id: str, *, gripper: GripperModel = RH_P12_RN) -> RegraspPlan:
    """The fewest put-downs that bring ``block_id`` from its pickup rest to its target's down direction.

    Raises :class:`tamp.errors.RegraspError` naming the block when there is none: no regrasp area, no
    stable rest its target's down direction can be reached in, or no grasp that links the rests.
    """
    t0 = time.perf_counter()
    b = structure.block(block_id)
    bt = b.type
    down_target = down_of(structure.world_pose(block_id)[:3, :3])
    down_pickup = down_of(structure.pickup_rotation(block_id))
    pickup = rest_of(bt, structure.pickup_rotation(block_id))
    if angle_deg(down_pickup, down_target) < SAME_REST_DEG:
        return RegraspPlan(block_id, pickup, (), {"plan_s": time.perf_counter() - t0})
    where = f"{structure.where(block_id)}: block {block_id!r}"
    if structure.scene.regrasp_area is None:
        raise RegraspError(
            f"{where} waits in its pocket on another face than it stands on at its target and must be regrasped; "
            "declare a free part of the place table as scene.regrasp_area"
        )
    if pickup is None:  # pragma: no cover - the spec loader checks pickup_rotation
        raise RegraspError(f"{where}: its pickup orientation is not a stable rest")
    grasps = place_grasp_candidates(bt, gripper)
    rests = list(stable_rests(bt))
    if not any(_top_down(g, down_target) for g in grasps):
        raise RegraspError(f"{where}: no regrasp sequence: no grasp holds it from above at its target")
    start = next(i for i, r in enumerate(rests) if r.matches(np.asarray(pickup.down)))
    goal = {i for i, r in enumerate(rests) if r.matches(down_target)}
    # Breadth-first over rests, edges (put-downs) made as their rest is reached.
    graph: nx.DiGraph = nx.DiGraph()
    graph.add_node(start)
    frontier, found = [start], None
    for _ in range(MAX_PUT_DOWNS):
        nxt = []
        for i in frontier:
            for j in sorted(range(len(rests)), key=lambda k: k not in goal):  # the target's rest first
                rj = rests[j]
                if j in graph:
                    continue
                opts = put_down_options(structure, block_id, rests[i], rj, grasps, gripper=gripper)
                if opts:
                    graph.add_edge(i, j, options=tuple(opts))
                    nxt.append(j)
                    if j in goal:
                        found = j
                        break
            if found is not None:
                break
        if found is not None or not nxt:
            break
        frontier = nxt
    if found is None:
        target = "no stable rest" if not goal else f"its {rests[min(goal)].name()} face"
        raise RegraspError(
            f"{where}: no regrasp sequence from its pickup rest (on its {pickup.name()} face) to its target's "
            f"(down: {target}) within {MAX_PUT_DOWNS} put-downs: no grasp from above puts it down on another face "
            f"with the gripper {TABLE_CLEARANCE * 1000:g} mm clear of the table and within reach; change its "
            "pickup_rotation or move the regrasp area"
        )
    path = nx.shortest_path(graph, start, found)
    steps = tuple(PutDown(rests[j], graph.edges[i, j]["options"]) for i, j in zip(path, path[1:], strict=False))
    return RegraspPlan(block_id, pickup, steps, {"plan_s": time.perf_counter() - t0, "rests": len(rests),
                                                 "edges": graph.number_of_edges()})  # fmt: skip


def plan_all(structure: Structure, *, gripper: GripperModel = RH_P12_RN) -> dict[str, RegraspPlan]:
    """:func:`plan_regrasps` for every block that needs a put-down (the others are left out)."""
    plans = {b.id: plan_regrasps(structure, b.id, gripper=gripper) for b in structure.blocks}
    return {k: v for k, v in plans.items() if len(v)}


class PutDownSkill(Skill):
    """Set a held block down at a pose in the regrasp area, let go and back off straight up.

    Starts where :class:`skills.transport.TransportSkill` (given the put-down pose as its target and
    ``preplace_offset`` :data:`PUT_DOWN_HEIGHT` up) ends: the block above the pose.  Open-loop like
    :class:`skills.place.PlaceSkill` on a backend that cannot
    step physics: down to :data:`skills.place.CONTACT_ZONE` above the release with
    :data:`skills.place.FREE_MARGIN`, the last stretch with :data:`skills.place.CONTACT_MARGIN`, release
    :data:`skills.place.DROP` above the pose with the careful release opening, and the same way back
    up, nothing held; then the fingers open fully.
    """

    name = "put_down"

    def plan(  # type: ignore[override]
        self, world: PlanningWorld, state: BuildState, block_id: str, *, grasp: Grasp, T_world_block: np.ndarray
    ) -> SkillResult:
        """Plan the descent from ``state.q`` (above the pose) to ``T_world_block``; fails (``NO_IK``) without
        IK on the arm's branch."""
        t0 = time.perf_counter()
        plan = _open_loop_plan(world, np.asarray(state.q, dtype=float), block_id, np.asarray(T_world_block), grasp)
        if isinstance(plan, str):
            return SkillResult.fail(self.name, Failure.NO_IK, plan.replace("open-loop descent", "put-down"))
        return SkillResult.ok(self.name, [], stats={"plan_s": time.perf_counter() - t0}, descent=plan,
                              grasp=grasp, T_world_block=np.asarray(T_world_block), block_id=block_id,
                              world=world)  # fmt: skip

    @staticmethod
    def descent_check(
        world: PlanningWorld, block_id: str, grasp: Grasp, T_world_block: np.ndarray
    ) -> Callable[[np.ndarray], str]:
        """For :class:`skills.transport.TransportSkill`'s ``goal_check``: why the put-down from a pre-put-down
        configuration would not do (no IK on its arm branch, or the straight descent, carrying the block,
        comes closer to something than :data:`skills.place.FREE_MARGIN`, or overlaps it by more than
        :data:`skills.place.CONTACT_MARGIN` in the last stretch), ``""`` when it will.  Checked in the
        world as it is synced (the block held)."""
        att = Attachment(block_id, grasp.T_tcp_block, width=float(grasp.width))
        free_cf = world.collision_fn(margin=FREE_MARGIN, held=att)
        contact_cf = world.collision_fn(margin=CONTACT_MARGIN, held=att)
        weights = world.sweep_radii(att)

        def check(q: np.ndarray) -> str:
            plan = _open_loop_plan(world, np.asarray(q, dtype=float), block_id, np.asarray(T_world_block), grasp)
            if isinstance(plan, str):
                return plan
            q0, q_mid, q_dn, _ = plan
            for path, cf, margin in (([q0, q_mid], free_cf, FREE_MARGIN), ([q_mid, q_dn], contact_cf, CONTACT_MARGIN)):
                bad = first_collision(path, cf, weights=weights, step=0.002)
                if bad is not None:
                    return f"the put-down hits {world.describe_collisions(bad[1], margin=margin, held=att)}"
            return ""

        return check

    def execute(self, result: SkillResult, backend: Backend) -> SkillResult:
        """Descend, release, retreat, open; the planning world is told the block stands at the pose.  The
        result's ``data["exec_s"]`` is the motions' duration (s)."""
        result.raise_for_failure()
        q, q_mid, q_dn, held = result.data["descent"]
        world: PlanningWorld | None = result.data.get("world")
        grasp: Grasp = result.data["grasp"]
        model = UR10
        vmax, amax = np.asarray(model.vel_max), np.asarray(model.acc_max)

        def move(path: list[np.ndarray], margin: float, carried: Attachment | None, speed: float) -> float:
            traj = time_parameterize(path, vmax * speed, amax * 2 * speed)
            backend.execute_trajectory(traj.checked_with(margin=margin, held=carried))
            return float(traj.duration)

        t = move([q, q_mid], FREE_MARGIN, held, 0.25)
        t += move([q_mid, q_dn], CONTACT_MARGIN, held, 0.1)
        bid = result.data["block_id"]
        if isinstance(backend, SteppedPhysics):  # as PlaceSkill: no anchored finger contacts drag it on release
            backend.set_block_anchored(bid, False)
        backend.set_gripper(release_opening(float(grasp.width), RH_P12_RN))
        if isinstance(backend, SteppedPhysics):
            backend.set_block_anchored(bid, True)  # it rests: no creeping, and fresh contacts for the regrasp
        if world is not None and world.state.held == result.data["block_id"]:
            qn = tuple(float(x) for x in backend.joint_positions())
            world.sync(world.state.with_placed(result.data["block_id"], result.data["T_world_block"], q=qn))
        q_now = np.asarray(backend.joint_positions(), dtype=float)
        t += move([q_now, q_mid], CONTACT_MARGIN, None, 0.1)
        t += move([q_mid, q], FREE_MARGIN, None, 0.25)
        backend.open_gripper()
        return replace(result, data={**result.data, "exec_s": t})


__all__ = ["DROP", "PutDown", "PutDownSkill", "RegraspPlan", "plan_all", "plan_regrasps", "put_down_options"]
