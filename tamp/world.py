"""The planning world: a PyBullet DIRECT scene of a structure in a build state.

A :class:`PlanningWorld` owns its own PyBullet client (no global client) with
the arm and gripper, the tables, the blocks waiting in their pickup pockets,
the blocks already placed (at the poses actually observed), and optionally a
floor.  It answers one question fast: *is the arm (and the held block) at a
configuration closer than a margin to anything it must not touch?*

What is checked, each with the same distance margin ``d_min`` (a
configuration within ``d_min`` of an obstacle counts as a collision):

* self-collision, over the link pairs that can touch (see
  :func:`self_collision_pairs`);
* robot vs. obstacles (tables, floor, pocketed and placed blocks);
* once a block is held (:class:`Attachment`): the held block vs. the robot
  (except the fingers that hold it) and vs. the obstacles.  For the lift out
  of its pocket the held block's checks against its fixture (the pickup
  table) can be switched off (``ignore_fixture=True``), because a pocketed
  block starts sunk into the table.

Why it is fast (collision checks dominate planning time):

* every shape is a primitive: the arm's cylinders are loaded as true
  cylinders (not the convex hulls PyBullet makes of them by default), the
  gripper and the blocks are boxes;
* all static obstacles are merged into *one* body (:func:`compound_body`: 16
  shapes in its base and in each of its links, PyBullet's limit per compound
  shape) whose bounding volume trees cull far-away boxes in C; the robot's base and shoulder never
  move (cylinders about the first joint's axis), so copies of them join it and
  their self-collision pairs come for free;
* the gripper (housing and fingers, rigid on the flange for a given opening)
  and a held block are one compound *tool proxy* that follows the flange: one
  call against the world and one per arm link it can meet;
* only self-collision pairs that can come within the margin are queried
  (:func:`self_collision_pairs`);
* joints are set with one ``resetJointStatesMultiDof`` call, and not at all
  when ``q`` did not change.

A check then costs about 15 ``getClosestPoints`` calls (50-60 us on one core;
``benchmarks/motion.py`` measures it).

Frames: world = robot base frame, z up, robot mounted at z = 0.  Poses are
4x4 matrices in metres.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import cast

import numpy as np
import pybullet as p

from robots.assembly import RobotHandle
from robots.models import GRIPPERS, UR10, data_path
from tamp.blocks import MAX_PARTS, BlockType
from tamp.geometry import Vector, matrix_from_quat_xyzw, quat_xyzw_from_matrix
from tamp.structure import Structure

HOME_Q: tuple[float, ...] = (3 * math.pi / 4, -math.pi / 2, math.pi / 2, -math.pi / 2, -math.pi / 2, 0.0)
"""Default arm configuration (rad): TCP pointing down about 0.49 m above the
table level, between the pickup table (-y) and the place table (+x)."""

FLOOR_HOLE = 0.11
"""Half size (m) of the square hole the floor leaves around the robot base
(the base and shoulder housings have radius 0.08 m)."""


# --------------------------------------------------------------------------- state


@dataclass(frozen=True, eq=False)
class BuildState:
    """What changes during a build (the :class:`~tamp.spec.Structure` does not).

    ``placed``: block id -> 4x4 world pose where the block was actually
    observed after placing (m).  ``held``: id of the block in the gripper, or
    ``None``.  ``q``: arm joint positions (rad).  ``T_tcp_held``: pose (4x4,
    m) of the held block's frame in the TCP frame, when known (set by the
    grasp); it lets :meth:`PlanningWorld.sync` attach the block.  Blocks that
    are neither placed nor held wait in their pickup pockets.
    """

    placed: Mapping[str, np.ndarray] = field(default_factory=dict)
    held: str | None = None
    q: tuple[float, ...] = HOME_Q
    T_tcp_held: np.ndarray | None = None

    def __post_init__(self) -> None:
        placed = {k: np.array(v, dtype=float).reshape(4, 4) for k, v in dict(self.placed).items()}
        object.__setattr__(self, "placed", MappingProxyType(placed))
        object.__setattr__(self, "q", tuple(float(x) for x in self.q))
        if self.T_tcp_held is not None:
            object.__setattr__(self, "T_tcp_held", np.array(self.T_tcp_held, dtype=float).reshape(4, 4))

    def with_placed(self, block_id: str, T_world_block: np.ndarray, *, q: Vector | None = None) -> BuildState:
        """A new state with ``block_id`` placed at ``T_world_block`` and nothing held."""
        placed = dict(self.placed)
        placed[block_id] = np.asarray(T_world_block, dtype=float)
        return BuildState(placed, None, self.q if q is None else tuple(q), None)

    def with_held(self, block_id: str, T_tcp_block: np.ndarray, *, q: Vector | None = None) -> BuildState:
        """A new state with ``block_id`` in the gripper at ``T_tcp_block``."""
        return BuildState(self.placed, block_id, self.q if q is None else tuple(q), T_tcp_block)

    def with_q(self, q: Vector) -> BuildState:
        """A new state with the arm at ``q`` (rad)."""
        return BuildState(self.placed, self.held, tuple(q), self.T_tcp_held)


@dataclass(frozen=True, eq=False)
class Attachment:
    """A block rigidly held in the gripper: ``T_tcp_block`` is the block frame in the TCP frame (4x4, m)."""

    block_id: str
    T_tcp_block: np.ndarray
    width: float | None = None
    """Finger opening (m) while holding it; ``None`` leaves the fingers as they are."""


# --------------------------------------------------------------------------- self-collision pairs

_PAIR_CACHE: dict[tuple, tuple[tuple[int, int], ...]] = {}


def _collision_links(client: int, body: int) -> list[int]:
    links = [-1] + list(range(p.getNumJoints(body, physicsClientId=client)))
    return [k for k in links if p.getCollisionShapeData(body, k, physicsClientId=client)]


def _moving_joints_between(client: int, body: int, a: int, b: int) -> set[int]:
    """Revolute joints on the kinematic path between links ``a`` and ``b`` (the sampled finger
    openings cover the prismatic ones)."""

    def chain(k: int) -> list[int]:
        out = []
        while k >= 0:
            out.append(k)
            k = p.getJointInfo(body, k, physicsClientId=client)[16]
        return out

    ca, cb = set(chain(a)), set(chain(b))
    joints = ca ^ cb  # joint index == child link index
    return {j for j in joints if p.getJointInfo(body, j, physicsClientId=client)[2] == p.JOINT_REVOLUTE}


def self_collision_pairs(
    robot: RobotHandle,
    *,
    samples: int = 600,
    structural: float = 0.01,
    never: float = 0.02,
    seed: int = 0,
) -> tuple[tuple[int, int], ...]:
    """Link pairs of ``robot`` whose self-collision must be checked.

    A pair is dropped when it is *structural*: within ``structural`` (m) of
    each other in every one of ``samples`` random configurations (a joint
    housing overlapping its neighbour; checking it would flag everything),
    or when it *never* comes within ``never`` (m) and its relative pose
    depends on at most two revolute joints (so the samples cover it
    densely; finger openings are sampled at closed, half and fully open).  Every
    other pair is kept.  The elbow folding back (upper arm vs. forearm, a
    structural pair) is still caught: the wrist hits the upper arm first,
    and that pair is checked.  Results are cached per robot and gripper.
    """
    key = (robot.robot.name, robot.gripper.name, samples, structural, never, seed)
    if key in _PAIR_CACHE:
        return _PAIR_CACHE[key]
    c, b = robot.client, robot.body
    links = _collision_links(c, b)
    pairs = list(itertools.combinations(links, 2))
    rng = np.random.default_rng(seed)
    lo, hi = np.asarray(robot.robot.q_lower), np.asarray(robot.robot.q_upper)
    lo, hi = np.maximum(lo, -math.pi), np.minimum(hi, math.pi)
    q_saved, w_saved = robot.get_arm(), robot.opening()
    dmin = {pr: math.inf for pr in pairs}
    dmax = {pr: -math.inf for pr in pairs}
    for i in range(samples):
        robot.set_arm(rng.uniform(lo, hi))
        robot.set_opening(robot.gripper.stroke * (i % 3) / 2.0)
        for pr in pairs:
            pts = p.getClosestPoints(b, b, never + 0.05, pr[0], pr[1], physicsClientId=c)
            d = min(pt[8] for pt in pts) if pts else never + 0.05
            dmin[pr] = min(dmin[pr], d)
            dmax[pr] = max(dmax[pr], d)
    robot.set_arm(q_saved)
    robot.set_opening(w_saved)
    keep = []
    fingers = set(robot.finger_joints)
    for pr in pairs:
        if pr[0] in fingers and pr[1] in fingers:
            continue  # the fingers of one gripper meet when it closes on nothing
        if dmax[pr] < structural:
            continue
        if dmin[pr] > never and len(_moving_joints_between(c, b, *pr)) <= 2:
            continue
        keep.append(pr)
    _PAIR_CACHE[key] = tuple(keep)
    return _PAIR_CACHE[key]


# --------------------------------------------------------------------------- the world

Shape = tuple[str, tuple[float, float, float], tuple[float, ...], tuple[float, float, float, float]]
"""(kind, centre, size, quaternion xyzw), world frame: ``"box"`` with half extents (m) or
``"cylinder"`` with (radius, length) (m), the cylinder's axis along its frame's z."""


@dataclass(frozen=True)
class Obstacle:
    """A named static obstacle of the planning world (for messages and diagnostics).

    ``shapes``: its primitive shapes in the world frame (:data:`Shape`).
    ``fixture``: part of the pickup fixture (the pickup table, the floor),
    which a block sunk in its pocket touches at the start of its lift.
    """

    name: str
    shapes: tuple[Shape, ...]
    fixture: bool = False


def _pose_pq(T: np.ndarray) -> tuple[list[float], tuple[float, float, float, float]]:
    T = np.asarray(T, dtype=float)
    return [float(x) for x in T[:3, 3]], quat_xyzw_from_matrix(T[:3, :3])


COMPOUND_SHAPES_MAX = MAX_PARTS
"""The most child shapes PyBullet keeps in one ``createCollisionShapeArray`` (16); it drops the
rest *silently*, so :func:`compound_body` spreads longer lists over links."""


def compound_body(client: int, shapes: Sequence[Shape]) -> int:
    """A static body (mass 0) made of ``shapes`` (world frame; boxes and cylinders), however many.

    The shapes go into the base and, :data:`COMPOUND_SHAPES_MAX` at a time, into links on fixed joints,
    so ``getClosestPoints`` against the body (all links: leave the link index out, or pass -2) sees every
    one.  One ``createCollisionShapeArray`` of more than 16 shapes would keep the first 16 only.
    """
    if not shapes:
        raise ValueError("compound_body needs at least one shape")
    n = COMPOUND_SHAPES_MAX
    parts = []
    for k in range(0, len(shapes), n):
        chunk = shapes[k : k + n]
        parts.append(
            p.createCollisionShapeArray(
                shapeTypes=[p.GEOM_BOX if kind == "box" else p.GEOM_CYLINDER for kind, _, _, _ in chunk],
                halfExtents=[list(d) if kind == "box" else [0.0, 0.0, 0.0] for kind, _, d, _ in chunk],
                radii=[d[0] if kind == "cylinder" else 0.0 for kind, _, d, _ in chunk],
                lengths=[d[1] if kind == "cylinder" else 0.0 for kind, _, d, _ in chunk],
                collisionFramePositions=[list(c) for _, c, _, _ in chunk],
                collisionFrameOrientations=[list(q) for _, _, _, q in chunk],
                physicsClientId=client,
            )
        )
    links = len(parts) - 1
    body = p.createMultiBody(
        0.0,
        parts[0],
        -1,
        [0, 0, 0],
        [0, 0, 0, 1],
        linkMasses=[0.0] * links,
        linkCollisionShapeIndices=parts[1:],
        linkVisualShapeIndices=[-1] * links,
        linkPositions=[[0.0, 0.0, 0.0]] * links,
        linkOrientations=[[0.0, 0.0, 0.0, 1.0]] * links,
        linkInertialFramePositions=[[0.0, 0.0, 0.0]] * links,
        linkInertialFrameOrientations=[[0.0, 0.0, 0.0, 1.0]] * links,
        linkParentIndices=[0] * links,
        linkJointTypes=[p.JOINT_FIXED] * links,
        linkJointAxis=[[0.0, 0.0, 1.0]] * links,
        physicsClientId=client,
    )
    return cast("int", body)


def _block_shapes(bt: BlockType, T_world_block: np.ndarray) -> tuple[Shape, ...]:
    R, t = T_world_block[:3, :3], T_world_block[:3, 3]
    quat = quat_xyzw_from_matrix(R)
    return tuple(
        ("box", cast("tuple[float, float, float]", tuple(float(x) for x in R @ np.asarray(c) + t)), tuple(h), quat)
        for c, h in bt.boxes
    )


def _box(centre: Vector, half: Vector, quat: Vector = (0.0, 0.0, 0.0, 1.0)) -> Shape:
    return ("box", tuple(float(x) for x in centre), tuple(float(x) for x in half), tuple(float(x) for x in quat))  # type: ignore[return-value]


def _floor_shapes(z: float) -> tuple[Shape, ...]:
    """A 6 x 6 m floor slab (top at ``z``) with a square hole around the robot base."""
    big, h, thick = 3.0, FLOOR_HOLE, 0.05
    zc = z - thick / 2
    w = (big - h) / 2
    return (
        _box((h + w, 0.0, zc), (w, big, thick / 2)),
        _box((-(h + w), 0.0, zc), (w, big, thick / 2)),
        _box((0.0, h + w, zc), (h, w, thick / 2)),
        _box((0.0, -(h + w), zc), (h, w, thick / 2)),
    )


def _static_robot_shapes(robot: RobotHandle) -> tuple[list[int], list[Obstacle]]:
    """Links whose geometry never moves (the base, and a shoulder that is a cylinder
    coaxial with the first joint), with their shapes in the world frame."""
    c, b = robot.client, robot.body
    static = [-1]
    first = robot.arm_joints[0]
    pos_b, orn_b = p.getBasePositionAndOrientation(b, physicsClientId=c)
    axis_origin = np.asarray(pos_b)
    st = p.getLinkState(b, first, physicsClientId=c)
    axis = matrix_from_quat_xyzw(st[1]) @ np.asarray(p.getJointInfo(b, first, physicsClientId=c)[13], dtype=float)
    axis_origin = np.asarray(st[4])
    shapes_of: dict[int, list[Shape]] = {}
    for link in (-1, first):
        if link == -1:
            com_p, com_q = pos_b, orn_b
        else:
            com_p, com_q = st[0], st[1]
        out: list[Shape] = []
        invariant: bool | np.bool_ = True
        for d in p.getCollisionShapeData(b, link, physicsClientId=c):
            gtype, dims, lpos, lorn = d[2], d[3], d[5], d[6]
            wp, wq = p.multiplyTransforms(com_p, com_q, lpos, lorn)
            R = matrix_from_quat_xyzw(wq)
            if gtype == p.GEOM_CYLINDER:
                out.append(("cylinder", tuple(wp), (float(dims[1]), float(dims[0])), tuple(wq)))
                off = np.asarray(wp) - axis_origin
                on_axis = np.linalg.norm(off - (off @ axis) * axis) < 1e-7 and abs(abs(R[:, 2] @ axis) - 1.0) < 1e-7
            elif gtype == p.GEOM_BOX:
                out.append(_box(wp, np.asarray(dims) / 2, wq))
                on_axis = False
            else:
                on_axis = False
            invariant = invariant and on_axis
        shapes_of[link] = out
        if link == first and invariant and out:
            static.append(first)
    names = {-1: "robot base", first: "robot shoulder"}
    return static, [Obstacle(names[k], tuple(shapes_of[k])) for k in static]


def load_planning_robot(client: int, gripper: str = "rh_p12_rn") -> RobotHandle:
    """The arm with ``gripper`` for collision checking, its cylinders kept as true cylinders.

    Like :func:`robots.assembly.load_robot`, but PyBullet keeps URDF cylinders
    as implicit cylinder shapes (``URDF_USE_IMPLICIT_CYLINDER``) instead of
    turning them into convex hull meshes: exact, and cheaper for GJK.
    """
    if gripper not in GRIPPERS:
        raise KeyError(f"unknown gripper '{gripper}'; known: {', '.join(GRIPPERS)}")
    g = GRIPPERS[gripper]
    path = data_path("ur10", f"{UR10.name}_{g.name}.urdf")
    flags = p.URDF_USE_INERTIA_FROM_FILE | p.URDF_USE_IMPLICIT_CYLINDER
    body = p.loadURDF(str(path), [0, 0, 0], [0, 0, 0, 1], useFixedBase=True, flags=flags, physicsClientId=client)
    names: dict[str, int] = {}
    joint_index: dict[str, int] = {}
    for j in range(p.getNumJoints(body, physicsClientId=client)):
        info = p.getJointInfo(body, j, physicsClientId=client)
        joint_index[info[1].decode()] = j
        names[info[12].decode()] = j
    arm = tuple(joint_index[n] for n in UR10.joint_names)
    fingers = (joint_index[f"{g.name}_finger_left_joint"], joint_index[f"{g.name}_finger_right_joint"])
    h = RobotHandle(client, body, UR10, g, arm, fingers, names)
    h.set_opening(g.stroke)
    return h


class PlanningWorld:
    """A PyBullet DIRECT scene of a structure for collision checking.

    Use as a context manager (or call :meth:`close`); it owns its client.
    ``structure`` is a :class:`tamp.spec.Structure`; ``gripper`` names the
    gripper model.  ``floor_z`` (m) adds a floor whose top is at that height
    with a hole around the robot base (``None``: no floor), so the arm stays
    above the tables' plane.  ``max_margin`` (m) is the largest margin the
    world is asked about; self-collision pairs that never come that close
    are not checked.  Call :meth:`sync` with a :class:`BuildState` before
    checking.

    Fast path: the robot's base and shoulder never move (cylinders about
    the first joint's axis), so copies of them join the obstacles, and each
    moving link is checked against everything static, itself included, in
    one ``getClosestPoints`` call; the remaining self-collision pairs are
    queried one by one.
    """

    def __init__(
        self,
        structure: Structure,
        *,
        gripper: str = "rh_p12_rn",
        floor_z: float | None = 0.0,
        max_margin: float = 0.012,
    ) -> None:
        self.structure = structure
        self.floor_z = floor_z
        self.max_margin = max_margin
        self.client = p.connect(p.DIRECT)
        try:
            self.robot: RobotHandle = load_planning_robot(self.client, gripper)
            self._body = self.robot.body
            self._joints = list(self.robot.arm_joints)
            self.pairs = self_collision_pairs(self.robot, never=max_margin + 0.002)
            self._link_names = {v: k for k, v in self.robot.link_index.items()}
            self._link_names[-1] = "base_link"
            self._finger_links = set(self.robot.finger_joints)
            static, self._robot_static = _static_robot_shapes(self.robot)
            self._plan_checks(static)
            self._q: tuple[float, ...] | None = None
            self._opening = self.robot.opening()
            self._env_all = self._env_obs = self._env_nofix = -1
            self._held_bodies: dict[str, tuple] = {}
            self._proxies: dict[tuple, tuple[int, bool]] = {}
            self._radii_cache: dict[object, np.ndarray] = {}
            self._key: tuple | None = None
            self.obstacles: tuple[Obstacle, ...] = ()
            self.state = BuildState()
            self.attachment: Attachment | None = None
            self.checks = 0
            self.sync(self.state)
        except Exception:
            p.disconnect(self.client)
            raise

    def _plan_checks(self, static: list[int]) -> None:
        """Split the checks into per-link calls against the static world and explicit pairs."""
        links = _collision_links(self.client, self._body)
        kept = set(self.pairs)
        self.static_links = tuple(static)
        link_env: list[tuple[int, bool]] = []
        explicit: list[tuple[int, int]] = []
        for k in links:
            if k in static:
                continue
            with_static = [s for s in static if (min(s, k), max(s, k)) in kept]
            if len(with_static) == len(static):
                link_env.append((k, True))  # the static copies cover every (static, k) pair
            else:
                link_env.append((k, False))
                explicit.extend((min(s, k), max(s, k)) for s in with_static)
        explicit.extend(pr for pr in self.pairs if pr[0] not in static and pr[1] not in static)
        self._link_env = tuple(link_env)
        self._self_pairs = tuple(explicit)
        # The tool (gripper housing and fingers) is rigid on the flange for a given
        # opening, so one compound "tool proxy" body, moved with the flange, stands
        # in for all its links (and for a held block): one call against the
        # world and one per arm link it can meet, instead of one per pair.
        flange = self.robot.flange_link
        tool = [k for k in links if k not in static and self._descends(k, flange)]
        env_ok = all(static_ok for k, static_ok in link_env if k in tool)
        if tool and env_ok:
            self._tool_links = tuple(tool)
            self._arm_link_env = tuple((k, st) for k, st in link_env if k not in tool)
            self._tool_partners = tuple(
                sorted({a for pr in explicit for a in pr if a not in tool and (pr[0] in tool or pr[1] in tool)})
            )
            self._arm_pairs = tuple(pr for pr in explicit if pr[0] not in tool and pr[1] not in tool)
        else:  # no rigid tool: check link by link
            self._tool_links = ()
            self._arm_link_env = self._link_env
            self._tool_partners = ()
            self._arm_pairs = self._self_pairs

    def _descends(self, k: int, ancestor: int) -> bool:
        while k >= 0:
            if k == ancestor:
                return True
            k = p.getJointInfo(self._body, k, physicsClientId=self.client)[16]
        return False

    # -- lifetime ------------------------------------------------------------------
    def close(self) -> None:
        """Disconnect the client; the world cannot be used afterwards."""
        if self.client >= 0:
            p.disconnect(self.client)
            self.client = -1

    def __enter__(self) -> PlanningWorld:  # noqa: PYI034
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- scene ---------------------------------------------------------------------
    def block_type(self, block_id: str) -> BlockType:
        """Type of a block of the structure; ``KeyError`` naming close ids."""
        return self.structure.block(block_id).type

    def block_pose(self, block_id: str, state: BuildState | None = None) -> np.ndarray:
        """World pose (4x4) of a block in ``state`` (default: the synced one): placed or in its pocket."""
        state = self.state if state is None else state
        if block_id in state.placed:
            return np.array(state.placed[block_id])
        return np.asarray(self.structure.pocket_pose(block_id), dtype=float)

    def _obstacles(self, state: BuildState) -> list[Obstacle]:
        scene = self.structure.scene
        out: list[Obstacle] = []
        Tp = scene.T_world_place
        pt = scene.place_table
        c_place = Tp @ np.array([pt.center[0], pt.center[1], pt.center[2] - pt.thickness / 2.0, 1.0])
        half = (pt.size[0] / 2, pt.size[1] / 2, pt.thickness / 2)
        out.append(Obstacle("place table", (_box(c_place[:3], half, quat_xyzw_from_matrix(Tp[:3, :3])),)))
        kt = scene.pickup_table
        kc = (kt.center[0], kt.center[1], kt.center[2] - kt.thickness / 2)
        out.append(
            Obstacle("pickup table", (_box(kc, (kt.size[0] / 2, kt.size[1] / 2, kt.thickness / 2)),), fixture=True)
        )
        if self.floor_z is not None:
            # The floor's top is the tables' plane, so a pocketed block is
            # sunk into it as well: it belongs to the fixture.
            out.append(Obstacle("floor", _floor_shapes(self.floor_z), fixture=True))
        for b in self.structure.blocks:
            if b.id == state.held:
                continue
            where = "placed" if b.id in state.placed else "in its pocket"
            if b.type.hulls:
                raise NotImplementedError(
                    f"block {b.id!r}: mesh block types are not supported by the planning world yet"
                )
            out.append(Obstacle(f"block {b.id!r} ({where})", _block_shapes(b.type, self.block_pose(b.id, state))))
        return out

    def _build_env(self, obstacles: Sequence[Obstacle]) -> None:
        for body in (self._env_all, self._env_obs, self._env_nofix):
            if body >= 0:
                p.removeBody(body, physicsClientId=self.client)
        # PyBullet keeps a removed body's collision shape marked as used, so
        # removeCollisionShape would only warn; the few shapes stay allocated.
        self._env_obs = self._compound(obstacles)
        self._env_all = self._compound([*obstacles, *self._robot_static])
        self._env_nofix = self._compound([o for o in obstacles if not o.fixture])

    def _compound(self, obstacles: Sequence[Obstacle]) -> int:
        """One static body of every shape of ``obstacles`` (see :func:`compound_body`)."""
        shapes = [s for o in obstacles for s in o.shapes]
        if not shapes:
            shapes = [_box((0.0, 0.0, -100.0), (0.01, 0.01, 0.01))]
        return compound_body(self.client, shapes)

    def sync(self, state: BuildState) -> None:
        """Make the world show ``state``: obstacles, arm configuration, held block.

        Obstacles are rebuilt only when the set of placed blocks, their poses
        or the held block changed.
        """
        key = (state.held, tuple(sorted((k, tuple(np.round(v, 9).ravel())) for k, v in state.placed.items())))
        if key != self._key:
            self.obstacles = tuple(self._obstacles(state))
            self._build_env(self.obstacles)
            self._key = key
        self.state = state
        self.set_q(state.q)
        if state.held is not None and state.T_tcp_held is not None:
            self.attachment = Attachment(state.held, state.T_tcp_held)
        else:
            self.attachment = None

    # -- configuration ---------------------------------------------------------------
    def set_q(self, q: Vector) -> None:
        """Put the arm at ``q`` (rad); a no-op when it is there already."""
        qt = tuple(q)
        if qt != self._q:
            p.resetJointStatesMultiDof(self._body, self._joints, [[x] for x in qt], physicsClientId=self.client)
            self._q = qt

    def set_opening(self, width: float) -> None:
        """Set the finger opening (m) used for collision checks."""
        if abs(width - self._opening) > 1e-9:
            self.robot.set_opening(width)
            self._opening = self.robot.opening()

    @property
    def opening(self) -> float:
        """Finger opening (m) the collision checks use."""
        return self._opening

    def tcp_pose(self, q: Vector | None = None) -> np.ndarray:
        """World pose (4x4) of the TCP at ``q`` (default: the current configuration)."""
        if q is not None:
            self.set_q(q)
        st = p.getLinkState(self._body, self.robot.tcp_link, physicsClientId=self.client)
        T = np.eye(4)
        T[:3, :3] = matrix_from_quat_xyzw(st[5])
        T[:3, 3] = st[4]
        return T

    # -- sweep bound --------------------------------------------------------------------
    def sweep_radii(self, held: Attachment | None = None) -> np.ndarray:
        """Per arm joint, a bound (m/rad) on how far any robot point moves per radian of that joint.

        ``R_i`` is an upper bound on the distance of every collision shape
        downstream of joint ``i`` (and of the held block) from joint ``i``'s
        origin, a point on its axis: the sum of the rigid distances between
        the link frames along the chain plus the shape's reach from its own
        link frame (from its bounding box), fingers fully open.  A straight
        joint-space segment then moves no point farther than
        ``sum_i R_i |dq_i|``; the planners space their checks by that bound.
        """
        key = None if held is None else (held.block_id, tuple(np.round(np.asarray(held.T_tcp_block), 9).ravel()))
        cached = self._radii_cache.get(key)
        if cached is not None:
            return cast("np.ndarray", cached.copy())
        c, b = self.client, self._body
        q_saved, w_saved = self._q, self._opening
        self.set_opening(self.robot.gripper.stroke)
        n = p.getNumJoints(b, physicsClientId=c)
        parent = {k: p.getJointInfo(b, k, physicsClientId=c)[16] for k in range(n)}
        origin = {k: np.array(p.getLinkState(b, k, physicsClientId=c)[4]) for k in range(n)}
        origin[-1] = np.array(p.getBasePositionAndOrientation(b, physicsClientId=c)[0])
        # Any configuration's bounding box encloses a link's shapes, so the
        # farthest box corner bounds the shapes' reach from the link frame;
        # the smallest such bound over a few configurations is the tightest.
        links = _collision_links(c, b)
        reach = {k: math.inf for k in links}
        rng = np.random.default_rng(1)
        for i in range(24):
            self._q = None
            self.set_q(rng.uniform(-math.pi, math.pi, len(self._joints)) if i else np.zeros(len(self._joints)))
            for k in links:
                o = np.array(p.getLinkState(b, k, physicsClientId=c)[4]) if k >= 0 else origin[-1]
                lo, hi = (np.array(v) for v in p.getAABB(b, k, physicsClientId=c))
                corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
                reach[k] = min(reach[k], float(np.max(np.linalg.norm(corners - o, axis=1))))
        if held is not None:
            bt = self.block_type(held.block_id)
            T = np.asarray(held.T_tcp_block, dtype=float)
            verts = bt.bbox_vertices() @ T[:3, :3].T + T[:3, 3]
            reach[self.robot.tcp_link] = max(
                reach.get(self.robot.tcp_link, 0.0), float(np.max(np.linalg.norm(verts, axis=1)))
            )
        self._q = None
        self.set_q(np.zeros(len(self._joints)))
        origin = {k: np.array(p.getLinkState(b, k, physicsClientId=c)[4]) for k in range(n)}
        origin[-1] = np.array(p.getBasePositionAndOrientation(b, physicsClientId=c)[0])
        movable = {k: p.getJointInfo(b, k, physicsClientId=c)[2] != p.JOINT_FIXED for k in range(n)}
        radii = np.zeros(len(self._joints))
        for i, j in enumerate(self._joints):
            st = p.getLinkState(b, j, physicsClientId=c)
            # PyBullet gives the joint axis in the child link's inertial frame (st[1]).
            axis = matrix_from_quat_xyzw(st[1]) @ np.asarray(p.getJointInfo(b, j, physicsClientId=c)[13], dtype=float)
            best = 0.0
            for k, rk in reach.items():
                path, m = [], k
                while m != j and m >= 0:
                    path.append(m)
                    m = parent[m]
                if m != j:
                    continue  # not downstream of joint i
                path.reverse()  # links after j, towards k
                # The first link entered through a movable joint has its origin
                # fixed in a frame rigid with link j: its distance from the axis
                # does not change as joint i turns.  Beyond it, chain lengths.
                t = next((s for s, ml in enumerate(path) if movable[ml]), len(path) - 1) if path else -1
                r = path[t] if path else j
                d = origin[r] - origin[j]
                bound = float(np.linalg.norm(d - (d @ axis) * axis))
                for s_ in range(t + 1, len(path)):
                    bound += float(np.linalg.norm(origin[path[s_]] - origin[path[s_ - 1]]))
                best = max(best, bound + rk)
            radii[i] = best * 1.02 + 1e-3  # slack for rounding
        self.set_opening(w_saved)
        if q_saved is not None:
            self._q = None
            self.set_q(q_saved)
        self._radii_cache[key] = radii
        return cast("np.ndarray", radii.copy())

    # -- held block --------------------------------------------------------------------
    def _held_body(self, att: Attachment) -> tuple[int, list[float], list[float]]:
        """Collision body of a held block and the pose of its base (COM) frame in the TCP frame."""
        entry = self._held_bodies.get(att.block_id)
        if entry is not None and entry[3] is att:
            return entry[0], entry[1], entry[2]
        bt = self.block_type(att.block_id)
        body = entry[0] if entry is not None else bt.create_body(self.client, [0, 0, -50.0], [0, 0, 0, 1], fixed=True)
        T_block_com = np.eye(4)
        T_block_com[:3, 3] = bt.com
        rel_p, rel_q = _pose_pq(np.asarray(att.T_tcp_block, dtype=float) @ T_block_com)
        self._held_bodies[att.block_id] = (body, rel_p, list(rel_q), att)
        return body, rel_p, list(rel_q)

    def place_held(self, att: Attachment) -> int:
        """Move the held block's collision body to follow the TCP at the current ``q``; returns its body id."""
        body, rel_p, rel_q = self._held_body(att)
        st = p.getLinkState(self._body, self.robot.tcp_link, physicsClientId=self.client)
        pos, orn = p.multiplyTransforms(st[4], st[5], rel_p, rel_q)
        p.resetBasePositionAndOrientation(body, pos, orn, physicsClientId=self.client)
        return body

    # -- tool proxy ---------------------------------------------------------------------
    def _proxy(self, held: Attachment | None) -> tuple[int, bool]:
        """The tool proxy for the current opening (with ``held`` in it), and whether the held
        block can come near the wrist links the proxy is not checked against."""
        key = (
            round(self._opening, 9),
            None if held is None else (held.block_id, np.asarray(held.T_tcp_block).tobytes()),
        )
        hit = self._proxies.get(key)
        if hit is not None:
            return hit
        c, b = self.client, self._body
        fl = p.getLinkState(b, self.robot.flange_link, physicsClientId=c)
        inv_p, inv_q = p.invertTransform(fl[4], fl[5])
        shapes: list[Shape] = []
        for k in self._tool_links:
            st = p.getLinkState(b, k, physicsClientId=c)
            for d in p.getCollisionShapeData(b, k, physicsClientId=c):
                wp, wq = p.multiplyTransforms(st[0], st[1], d[5], d[6])
                rp, rq = p.multiplyTransforms(inv_p, inv_q, wp, wq)
                if d[2] == p.GEOM_BOX:
                    shapes.append(_box(rp, np.asarray(d[3]) / 2, rq))
                elif d[2] == p.GEOM_CYLINDER:
                    shapes.append(("cylinder", tuple(rp), (float(d[3][1]), float(d[3][0])), tuple(rq)))
                else:
                    raise NotImplementedError(
                        f"tool link {self._link_names.get(k)}: only boxes and cylinders are supported"
                    )
        near_wrist = False
        if held is not None:
            T = self.robot.gripper.T_flange_tcp @ np.asarray(held.T_tcp_block, dtype=float)
            shapes.extend(_block_shapes(self.block_type(held.block_id), T))
            near_wrist = self._held_near_wrist(held)
        body = self._compound([Obstacle("tool", tuple(shapes))])
        self._proxies[key] = (body, near_wrist)
        return body, near_wrist

    def _held_near_wrist(self, held: Attachment) -> bool:
        """Whether the held block can come within ``max_margin`` of an arm link the proxy
        does not meet (the wrist links next to the flange), over the last joint's turn."""
        c, b = self.client, self._body
        others = [
            k
            for k in _collision_links(c, b)
            if k not in self._tool_links and k not in self._tool_partners and k not in self.static_links
        ]
        if not others:
            return False
        q_saved = self._q if self._q is not None else tuple(HOME_Q)
        near = False
        for a in np.linspace(-math.pi, math.pi, 73):
            q = list(q_saved)
            q[-1] = float(a)
            self.set_q(q)
            hb = self.place_held(held)
            if any(p.getClosestPoints(hb, b, self.max_margin + 0.005, -1, k, physicsClientId=c) for k in others):
                near = True
                break
        self.set_q(q_saved)
        return near

    def _place_proxy(self, held: Attachment | None) -> tuple[int, bool]:
        body, near = self._proxy(held)
        fl = p.getLinkState(self._body, self.robot.flange_link, physicsClientId=self.client)
        p.resetBasePositionAndOrientation(body, fl[4], fl[5], physicsClientId=self.client)
        return body, near

    # -- collision ---------------------------------------------------------------------
    def in_collision(
        self,
        q: Vector,
        *,
        margin: float,
        held: Attachment | None = None,
        ignore_fixture: bool = False,
    ) -> bool:
        """Whether the arm at ``q`` (rad) is within ``margin`` (m) of a collision.

        Checks the self-collision pairs, robot vs. obstacles and, with
        ``held``, the held block vs. robot (except its fingers) and obstacles
        (except the fixture, pickup table and floor, when ``ignore_fixture``).
        ``margin`` must not exceed ``max_margin``.
        """
        self.checks += 1
        c, b = self.client, self._body
        closest = p.getClosestPoints
        self.set_q(q)
        if held is not None and held.width is not None:
            self.set_opening(held.width)
        env_all, env_obs = self._env_all, self._env_obs
        for k, static in self._arm_link_env:
            if closest(b, env_all if static else env_obs, margin, k, physicsClientId=c):
                return True
        separate = held is not None and ignore_fixture
        if self._tool_links:
            proxy, near = self._place_proxy(None if separate else held)
            if closest(proxy, env_all, margin, physicsClientId=c):
                return True
            for a in self._tool_partners:
                if closest(proxy, b, margin, -2, a, physicsClientId=c):  # -2: every link of the proxy
                    return True
            separate = separate or (held is not None and near)
        for la, lb in self._arm_pairs:
            if closest(b, b, margin, la, lb, physicsClientId=c):
                return True
        if held is None or not (separate or not self._tool_links):
            return False
        hb = self.place_held(held)
        if closest(hb, self._env_nofix if ignore_fixture else env_obs, margin, physicsClientId=c):
            return True
        fingers = self._finger_links
        for pt in closest(hb, b, margin, physicsClientId=c):
            if pt[4] not in fingers:
                return True
        return False

    def clearance(
        self,
        q: Vector,
        *,
        cap: float,
        held: Attachment | None = None,
        ignore_fixture: bool = False,
        stop_below: float = -math.inf,
    ) -> float:
        """Smallest distance (m) over everything :meth:`in_collision` checks, at most ``cap``.

        Negative for penetration.  Returns early once a distance is below
        ``stop_below``.  Pairs dropped from the self-collision checks
        because they never come within ``max_margin`` are not measured.
        """
        self.checks += 1
        c, b = self.client, self._body
        closest = p.getClosestPoints
        self.set_q(q)
        if held is not None and held.width is not None:
            self.set_opening(held.width)
        env_all, env_obs = self._env_all, self._env_obs
        d = cap

        def low(points: Sequence, skip: set[int] | None = None) -> float:
            m = d
            for pt in points:
                if pt[8] < m and (skip is None or pt[4] not in skip):
                    m = pt[8]
            return m

        for k, static in self._arm_link_env:
            d = low(closest(b, env_all if static else env_obs, d, k, physicsClientId=c))
            if d < stop_below:
                return d
        separate = held is not None and ignore_fixture
        if self._tool_links:
            proxy, near = self._place_proxy(None if separate else held)
            d = low(closest(proxy, env_all, d, physicsClientId=c))
            for a in self._tool_partners:
                d = low(closest(proxy, b, d, -2, a, physicsClientId=c))
            if d < stop_below:
                return d
            separate = separate or (held is not None and near)
        for la, lb in self._arm_pairs:
            d = low(closest(b, b, d, la, lb, physicsClientId=c))
            if d < stop_below:
                return d
        if held is not None and (separate or not self._tool_links):
            hb = self.place_held(held)
            d = low(closest(hb, self._env_nofix if ignore_fixture else env_obs, d, physicsClientId=c))
            d = low(closest(hb, b, d, physicsClientId=c), self._finger_links)
        return d

    def collision_fn(
        self,
        *,
        margin: float,
        held: Attachment | None = None,
        ignore_fixture: bool = False,
    ) -> Callable[..., bool]:
        """A ``collision_fn(q) -> bool`` for planners (pybullet-planning's signature; extra kwargs ignored)."""
        if margin > self.max_margin + 1e-12:
            raise ValueError(f"margin {margin} m exceeds the world's max_margin {self.max_margin} m")
        check = self.in_collision

        def collision(q: Vector, **_: object) -> bool:
            return check(q, margin=margin, held=held, ignore_fixture=ignore_fixture)

        return collision

    def clearance_fn(
        self,
        *,
        cap: float,
        held: Attachment | None = None,
        ignore_fixture: bool = False,
    ) -> Callable[..., float]:
        """A ``clearance_fn(q, stop_below=-inf) -> float`` (m, at most ``cap``) for certified re-checks."""
        measure = self.clearance

        def clearance(q: Vector, stop_below: float = -math.inf) -> float:
            return measure(q, cap=cap, held=held, ignore_fixture=ignore_fixture, stop_below=stop_below)

        return clearance

    def collisions(
        self,
        q: Vector,
        *,
        margin: float,
        held: Attachment | None = None,
        ignore_fixture: bool = False,
    ) -> list[tuple[str, str, float]]:
        """Every pair within ``margin`` at ``q``: (thing, other thing, distance m), closest first.

        Slower than :meth:`in_collision`; use it to explain a failure.
        """
        c, b = self.client, self._body
        self.set_q(q)
        if held is not None and held.width is not None:
            self.set_opening(held.width)
        out: dict[tuple[str, str], float] = {}

        def add(a: str, o: str, d: float) -> None:
            out[(a, o)] = min(d, out.get((a, o), math.inf))

        for k, static in self._link_env:
            env = self._env_all if static else self._env_obs
            for pt in p.getClosestPoints(b, env, margin, k, physicsClientId=c):
                add(self._link_names.get(k, str(k)), self._obstacle_at(pt[6], static), pt[8])
        for la, lb in self._self_pairs:
            for pt in p.getClosestPoints(b, b, margin, la, lb, physicsClientId=c):
                add(self._link_names[la], self._link_names[lb], pt[8])
        if held is not None:
            hb = self.place_held(held)
            name = f"held block {held.block_id!r}"
            env = self._env_nofix if ignore_fixture else self._env_obs
            for pt in p.getClosestPoints(hb, env, margin, physicsClientId=c):
                add(name, self._obstacle_at(pt[6], False), pt[8])
            for pt in p.getClosestPoints(hb, b, margin, physicsClientId=c):
                if pt[4] not in self._finger_links:
                    add(name, self._link_names.get(pt[4], str(pt[4])), pt[8])
        return sorted(((a, o, d) for (a, o), d in out.items()), key=lambda x: x[2])

    def _obstacle_at(self, point: Vector, with_robot: bool) -> str:
        """Name of the obstacle whose shape lies nearest a contact point on it."""
        x = np.asarray(point, dtype=float)
        best, best_d = "obstacle", math.inf
        for o in (*self.obstacles, *(self._robot_static if with_robot else ())):
            for kind, centre, size, quat in o.shapes:
                local = matrix_from_quat_xyzw(quat).T @ (x - np.asarray(centre))
                if kind == "box":
                    d = float(np.linalg.norm(np.maximum(np.abs(local) - np.asarray(size), 0.0)))
                else:
                    radial = max(math.hypot(local[0], local[1]) - size[0], 0.0)
                    d = math.hypot(radial, max(abs(local[2]) - size[1] / 2, 0.0))
                if d < best_d:
                    best, best_d = o.name, d
        return best

    def describe_collisions(
        self,
        q: Vector,
        *,
        margin: float,
        held: Attachment | None = None,
        ignore_fixture: bool = False,
        limit: int = 3,
    ) -> str:
        """One line naming the closest offending pairs at ``q``, e.g. ``"wrist_3_link vs place table (1.2 mm)"``."""
        hits = self.collisions(q, margin=margin, held=held, ignore_fixture=ignore_fixture)
        if not hits:
            return "no contact within the margin"
        parts = [f"{a} vs {o} ({d * 1000:.1f} mm)" for a, o, d in hits[:limit]]
        more = f" and {len(hits) - limit} more" if len(hits) > limit else ""
        return ", ".join(parts) + more
