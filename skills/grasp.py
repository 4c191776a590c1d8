"""Grasping a block in its pickup pocket: grasp candidates and a two-stage plan.

Grasp candidates (:func:`grasp_candidates`) come from the block's geometry
alone (a union of boxes in the block frame).  For each approach direction
along a block axis (the TCP's z axis; "-z" is from above for an upright
block) and each closing direction across it (the TCP's y axis), the grasp
centre slides along the remaining axis, the block's *ridge* (the TCP's x
axis), in ``ridge_step`` increments.  The rigid fingers stop at the
outermost block face under their inner faces; a candidate is kept only when
*both* fingers meet a flat face there, the two contact patches overlap
(the squeeze is collinear, through the TCP) and cover at least
``min_contact`` of the pad, and the width fits the gripper's stroke with
clearance.  Depth along the approach axis is as deep as the palm and the
fingertip clearances allow.  Both TCP yaws that differ by pi are kept: the
parallel gripper is symmetric, so they hold the block the same way, with
the wrist turned by pi.  For a rectangular block this gives grasps across
its narrow sides anywhere along its length; for the SL block only the
columns where both sides are flat (the paper's "both fingers meet flat
faces").

:class:`GraspSkill` plans, in the paper's two stages (section IV-B):
RRT-connect to a pre-grasp pose directly above the grasp with margin
``d_min`` (5 mm), then the short approach down to the grasp with the reduced
margin ``d_min_approach`` (2 mm).  Executing it opens the gripper, runs both
trajectories and closes the gripper; the block is then attached (see
:meth:`GraspSkill.next_state`).  Each trajectory says how it was checked
(:class:`skills.motion.Trajectory` ``margin``: the clearance certified
everywhere, the stage's margin less half its re-check step -- 3 mm to the
pre-grasp, 1 mm for the approach and the retreat; nothing held), for a
backend that validates it again.

Frames: block frame at the block's bounding-box centre; TCP frame with z out
of the flange (down for a top grasp), fingers closing along y.  World =
robot base frame.  Units: metres, radians, seconds.
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from robots.kinematics import fk, ik_tcp
from robots.models import RH_P12_RN, GripperModel
from skills.base import Failure, Skill, SkillResult
from skills.motion import (
    DEFAULT_SETTINGS,
    PlannerSettings,
    Trajectory,
    certified,
    distance_fn,
    first_collision,
    plan_motion,
    raised,
    time_parameterize,
    via_candidates,
)
from skills.placing.structure import (
    LATERAL_APPROACH,
    PREPLACE_HEIGHT,
    approach_direction,
    placed_parts,
    release_opening,
)
from skills.placing.targets import FINGER_DEPTH, PALM_GAP, finger_boxes_tcp, fingertip_depth
from skills.timing import make_recheck, time_path
from tamp.backends.base import Backend
from tamp.blocks import BlockType
from tamp.geometry import Convex, depth
from tamp.structure import Structure
from tamp.world import BuildState, PlanningWorld

# Finger geometry of the generated gripper (FINGER_DEPTH, PALM_GAP, fingertip_depth) is
# skills.placing.targets'; tests check it against the URDF.

_AXES = {"+x": (0, 1.0), "-x": (0, -1.0), "+y": (1, 1.0), "-y": (1, -1.0), "+z": (2, 1.0), "-z": (2, -1.0)}


@dataclass(frozen=True, eq=False)
class Grasp:
    """A way to hold a block type.

    ``T_block_tcp``: TCP pose in the block frame (4x4, m).  ``opening``:
    finger opening (m) to approach with.  ``width``: opening (m) at contact,
    the distance between the two squeezed faces.  ``score``: higher is
    better (contact area, centring on the centre of mass).  ``approach``:
    the TCP z axis in the block frame, e.g. ``"-z"`` (from above an upright
    block); ``closing``: the TCP y axis, e.g. ``"+y"``.  ``contact_area``
    (m^2): overlap of the two finger contact patches.
    """

    T_block_tcp: np.ndarray
    opening: float
    width: float
    score: float
    approach: str = "-z"
    closing: str = "+y"
    contact_area: float = 0.0

    @property
    def T_tcp_block(self) -> np.ndarray:
        """Block pose in the TCP frame (4x4, m)."""
        return np.linalg.inv(self.T_block_tcp)

    def flipped(self) -> Grasp:
        """The same grasp with the gripper turned by pi about its z axis (fingers swapped)."""
        T = self.T_block_tcp.copy()
        T[:3, :3] = T[:3, :3] @ np.diag([-1.0, -1.0, 1.0])
        flip = {"+": "-", "-": "+"}
        return replace(self, T_block_tcp=T, closing=flip[self.closing[0]] + self.closing[1])


def _rect_overlap(a: tuple[float, float, float, float], b: tuple[float, float, float, float]) -> float:
    """Area of the intersection of two rectangles (x0, x1, z0, z1)."""
    w = min(a[1], b[1]) - max(a[0], b[0])
    h = min(a[3], b[3]) - max(a[2], b[2])
    return w * h if w > 0 and h > 0 else 0.0


def _frame(approach: str, closing: str) -> np.ndarray:
    """Rotation of the TCP in the block frame for a TCP z (``approach``) and y (``closing``) axis."""
    z = np.zeros(3)
    z[_AXES[approach][0]] = _AXES[approach][1]
    y = np.zeros(3)
    y[_AXES[closing][0]] = _AXES[closing][1]
    return np.column_stack([np.cross(y, z), y, z])


def grasp_candidates(
    block_type: BlockType,
    *,
    gripper: GripperModel = RH_P12_RN,
    approaches: Sequence[str] = ("-z", "+z", "-x", "+x", "-y", "+y"),
    ridge_step: float = 0.005,
    clearance: float = 0.008,
    min_clearance: float = 0.004,
    palm_clearance: float = 0.008,
    bottom_clearance: float = 0.015,
    min_contact: float = 0.25,
    raises: Sequence[float] = (0.0,),
    tip_clearance: float = 0.0,
    tol: float = 1e-6,
) -> list[Grasp]:
    """Grasps of a box-union block where both fingers meet flat faces, best first.

    ``approaches``: TCP z axes (block frame) to try.  ``ridge_step`` (m):
    spacing of grasp centres along the ridge.  ``clearance`` (m): finger gap
    to each face when approaching (the opening is ``width + 2 clearance``,
    capped at the stroke, which must leave at least ``min_clearance``).
    ``palm_clearance`` (m): least gap between the palm and the block.
    ``bottom_clearance`` (m): least height of the fingertips above the
    block's far face (a pocketed block is sunk 10 mm into the table, so
    15 mm keeps the tips 5 mm above it).  ``min_contact``: least overlap of
    the two contact patches as a fraction of the pad area.  ``raises`` (m):
    heights above the deepest grasp at which grasps are also made (each
    kept only where it still meets ``min_contact``): a shallower grasp holds
    only the block's upper part and keeps the fingers off whatever lies
    beside its lower part at the target (the layer an interlocking block
    drops into); the default, ``(0.0,)``, makes the deepest only.
    ``tip_clearance`` (m): least gap between the fingertips and a part of
    the block below them (a shallow grasp's tips above a lower step of the
    block; 0 lets them touch it).  Each grasp
    appears with both TCP yaws (see :meth:`Grasp.flipped`).  Score: the
    contact overlap as a fraction of the pad, minus a quarter of the
    distance from the centre of mass along the ridge (as a fraction of the
    half ridge), plus 1 for grasps from above (``"-z"``, the block's up
    axis), so those come first.  Returns an empty list when nothing fits
    (e.g. a block wider than the stroke).
    """
    if not block_type.boxes:
        return []
    pad_h = gripper.finger_pad_height
    tip = fingertip_depth(gripper)
    pad_area = FINGER_DEPTH * pad_h
    com = np.asarray(block_type.com, dtype=float)
    out: list[Grasp] = []
    for approach in approaches:
        ai = _AXES[approach][0]
        for ci in [i for i in range(3) if i != ai]:
            R = _frame(approach, "+" + "xyz"[ci])
            # Boxes as intervals along the TCP axes (x ridge, y closing, z approach).
            boxes = []
            for c, h in block_type.boxes:
                cc = R.T @ np.asarray(c)
                hh = np.abs(R.T) @ np.asarray(h)
                boxes.append((cc - hh, cc + hh))
            lo = np.min([b[0] for b in boxes], axis=0)
            hi = np.max([b[1] for b in boxes], axis=0)
            # As deep as the palm and fingertip clearances allow (TCP z grows into the
            # block), and ``raises`` above that.
            z_deep = min(lo[2] + PALM_GAP - palm_clearance, hi[2] - bottom_clearance - tip)
            com_t = R.T @ com
            half_len = (hi[0] - lo[0]) / 2
            # Grasp centres on a grid symmetric about the middle of the ridge.
            mid = (lo[0] + hi[0]) / 2
            n = math.floor((hi[0] - lo[0] - FINGER_DEPTH) / (2 * ridge_step) + 1e-9)
            for z_tcp, k in [(z_deep - r, k) for r in raises for k in range(-n, n + 1)]:
                pad = (z_tcp - pad_h / 2, z_tcp + pad_h / 2)
                finger = (z_tcp - PALM_GAP, z_tcp + tip)
                u = mid + k * ridge_step
                reach = (finger[0], finger[1] + tip_clearance)
                g = _grasp_at(boxes, u, z_tcp, pad, reach, tol)
                if g is None:
                    continue
                y_plus, y_minus, area = g
                width = y_plus - y_minus
                if width + 2 * min_clearance > gripper.stroke + 1e-12 or area < min_contact * pad_area:
                    continue
                T = np.eye(4)
                T[:3, :3] = R
                T[:3, 3] = R @ np.array([u, (y_plus + y_minus) / 2, z_tcp])
                off = abs(u - com_t[0]) / max(half_len, 1e-9)
                score = min(area / pad_area, 1.0) - 0.25 * off + (1.0 if approach == "-z" else 0.0)
                gr = Grasp(
                    T,
                    opening=min(gripper.stroke, width + 2 * clearance),
                    width=width,
                    score=float(score),
                    approach=approach,
                    closing="+" + "xyz"[ci],
                    contact_area=float(area),
                )
                out.extend([gr, gr.flipped()])
    out.sort(key=lambda g: -g.score)
    return out


def _grasp_at(
    boxes: list[tuple[np.ndarray, np.ndarray]],
    u: float,
    z_tcp: float,
    pad: tuple[float, float],
    finger: tuple[float, float],
    tol: float,
) -> tuple[float, float, float] | None:
    """Contact planes (y+, y-) and overlap area of the two patches for a grasp centred at ridge ``u``."""
    fx = (u - FINGER_DEPTH / 2, u + FINGER_DEPTH / 2)
    under = [
        (lo, hi)
        for lo, hi in boxes
        if min(hi[0], fx[1]) - max(lo[0], fx[0]) > tol and min(hi[2], finger[1]) - max(lo[2], finger[0]) > tol
    ]
    if not under:
        return None
    y_plus = max(hi[1] for _, hi in under)
    y_minus = min(lo[1] for lo, _ in under)
    patch_plus = [
        (max(lo[0], fx[0]), min(hi[0], fx[1]), max(lo[2], pad[0]), min(hi[2], pad[1]))
        for lo, hi in under
        if abs(hi[1] - y_plus) <= tol
    ]
    patch_minus = [
        (max(lo[0], fx[0]), min(hi[0], fx[1]), max(lo[2], pad[0]), min(hi[2], pad[1]))
        for lo, hi in under
        if abs(lo[1] - y_minus) <= tol
    ]
    area = sum(_rect_overlap(a, b) for a in patch_plus for b in patch_minus)

    # The squeeze must go through the TCP: the grasp axis (x = u, z = z_tcp) lies in both patches.
    def covers(patches: list[tuple[float, float, float, float]]) -> bool:
        return any(x0 - tol <= u <= x1 + tol and z0 - tol <= z_tcp <= z1 + tol for x0, x1, z0, z1 in patches)

    if not (covers(patch_plus) and covers(patch_minus)):
        return None
    return y_plus, y_minus, area


# --------------------------------------------------------------------------- the skill


@dataclass(frozen=True, eq=False)
class CandidateReport:
    """What happened to one grasp candidate: its index in the candidate list, the grasp, the outcome."""

    index: int
    grasp: Grasp
    outcome: str


class _FlipAwareIK:
    """IK of TCP poses (rad solutions, nearest ``seed``), cached, and free for a pose turned by pi
    about the TCP z axis: that is the flange's z axis, so only the last joint changes, by pi."""

    def __init__(self, T_flange_tcp: np.ndarray, model: Any, seed: np.ndarray) -> None:
        self.Tf, self.model, self.seed = T_flange_tcp, model, np.asarray(seed, dtype=float)
        self.lo, self.hi = np.asarray(model.q_lower), np.asarray(model.q_upper)
        self.cache: dict[bytes, tuple[list[np.ndarray], str]] = {}

    @staticmethod
    def _key(T: np.ndarray) -> bytes:
        return np.round(T, 9).tobytes()

    def __call__(self, T: np.ndarray) -> tuple[list[np.ndarray], str]:
        key = self._key(T)
        if key in self.cache:
            return self.cache[key]
        flipped = T.copy()
        flipped[:3, :3] = T[:3, :3] @ np.diag([-1.0, -1.0, 1.0])
        twin = self.cache.get(self._key(flipped))
        if twin is not None:
            sols = []
            for q in twin[0]:
                s = q.copy()
                s[-1] += math.pi
                s = _wrap_towards(s, self.seed, self.lo, self.hi)
                if self.lo[-1] <= s[-1] <= self.hi[-1]:
                    sols.append(s)
            out = (sols, twin[1] if not sols else "")
        else:
            res = ik_tcp(T, self.Tf, self.model, seed=self.seed)
            out = (list(res.solutions), res.reason)
        self.cache[key] = out
        return out


def _wrap_towards(q: np.ndarray, ref: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """``q`` with each joint moved by whole turns towards ``ref``, staying within [lo, hi] (rad)."""
    k = np.round((ref - q) / (2 * math.pi))
    out = q + 2 * math.pi * k
    return np.where((out >= lo) & (out <= hi), out, q)


def _lift(T: np.ndarray, dz: float) -> np.ndarray:
    out = np.array(T, dtype=float)
    out[2, 3] += dz
    return out


def tcp_line_deviation(world: PlanningWorld, q0: np.ndarray, q1: np.ndarray, n: int = 8) -> float:
    """Largest distance (m) of the TCP from the straight line between its end poses along a joint segment."""
    Tf = world.robot.gripper.T_flange_tcp
    a = (fk(q0) @ Tf)[:3, 3]
    b = (fk(q1) @ Tf)[:3, 3]
    d = b - a
    L = float(np.linalg.norm(d))
    worst = 0.0
    for s in np.linspace(0.0, 1.0, n + 1)[1:-1]:
        x = (fk(q0 + s * (q1 - q0)) @ Tf)[:3, 3] - a
        if L > 1e-12:
            x = x - (x @ d) / (L * L) * d
        worst = max(worst, float(np.linalg.norm(x)))
    return worst


class GraspSkill(Skill):
    """Grasp a block waiting in its pickup pocket, in two stages.

    ``d_min`` (m): margin for the free-space move to the pre-grasp pose;
    ``d_min_approach`` (m): margin for the approach down to the grasp;
    ``pregrasp_height`` (m): pre-grasp pose above the grasp, world z;
    ``time_limit`` (s): for the whole plan; ``max_candidates``: grasps tried
    with a full plan (after IK and collision filtering); ``settings``:
    planner settings of stage 1 (stage 2 uses a finer step);
    ``approach_speed``: fraction of the joint limits for the approach;
    ``candidates``: a function giving the grasp candidates of a block type
    (default :func:`grasp_candidates`); ``grip_force`` (N) for closing
    (``None``: the backend's default); ``clearance_cap`` (m): farthest
    distance the clearance-adaptive re-check measures; ``via_height`` (m):
    when the straight line fails, first try straight lines through
    configurations this much higher above the start and the pre-grasp
    (0 disables); ``ik_batch``: candidates solved for IK at a time, best
    first, until a batch gives a free grasp; ``retreat_height`` (m): when
    the start is closer to something than the planning margin (the arm has
    just placed a block), back off this far straight up first, fingers
    fully open, checked with ``d_min_approach`` (0 disables); ``seed``
    makes planning repeatable.

    ``among_placed``: choose the grasp for building (what the build
    pipeline does): the candidates are :func:`place_grasp_candidates` kept
    only where the gripper, opened to release, clears every placed block of
    ``state`` on the way in and out at the block's target
    (:func:`grasps_for_target`), so the fingers never land on a neighbour;
    when every such grasp is too close to its own block in the pocket for the
    approach margin (a brick held across its length leaves 3 mm a side in the
    stroke), the approach is planned again with a 2 mm margin (1 mm plus half
    the 2 mm check step).  A failure for want of a grasp that fits at the
    target has ``data["at_target"] = True`` (another seed will not change it).
    """

    name = "grasp"

    def __init__(
        self,
        *,
        d_min: float = 0.005,
        d_min_approach: float = 0.002,
        pregrasp_height: float = 0.08,
        time_limit: float = 3.0,
        max_candidates: int = 4,
        settings: PlannerSettings = DEFAULT_SETTINGS,
        approach_step: float = 0.004,
        approach_speed: float = 0.25,
        candidates: Callable[[BlockType], list[Grasp]] | None = None,
        grip_force: float | None = None,
        clearance_cap: float = 0.05,
        via_height: float = 0.15,
        ik_batch: int = 12,
        retreat_height: float = 0.08,
        seed: int = 0,
        among_placed: bool = False,
        regrasp: bool = False,
    ) -> None:
        self.d_min = d_min
        self.d_min_approach = d_min_approach
        self.pregrasp_height = pregrasp_height
        self.time_limit = time_limit
        self.max_candidates = max_candidates
        self.settings = settings
        self.approach_step = approach_step
        self.approach_speed = approach_speed
        self.candidates = candidates
        self.grip_force = grip_force
        self.clearance_cap = clearance_cap
        self.via_height = via_height
        self.ik_batch = ik_batch
        self.retreat_height = retreat_height
        self.seed = seed
        self.among_placed = among_placed
        self.regrasp = regrasp

    # -- planning -------------------------------------------------------------------
    def plan(
        self, world: PlanningWorld, state: BuildState, block_id: str, *, grasp: Grasp | None = None
    ) -> SkillResult:
        """Plan the grasp of ``block_id`` from ``state`` in ``world``; see :meth:`_plan_in_pocket` and
        ``among_placed``.  ``grasp``, when given, is the only candidate."""
        if grasp is not None:
            return copy.copy(self)._with(candidates=lambda _bt: [grasp])._plan_in_pocket(world, state, block_id)
        if not self.among_placed:
            return self._plan_in_pocket(world, state, block_id)
        try:
            bt = world.block_type(block_id)
        except KeyError as exc:
            return SkillResult.fail(self.name, Failure.BAD_REQUEST, str(exc).strip("\"'"))
        neighbours = {k: v for k, v in state.placed.items() if k != block_id}
        cands, why = grasps_for_target(world.structure, block_id, neighbours,
                                       place_grasp_candidates(bt, world.robot.gripper))  # fmt: skip
        if not cands:
            return SkillResult.fail(self.name, Failure.NO_GRASP, why, at_target=True)
        g = self._with(candidates=lambda _bt: cands)._plan_in_pocket(world, state, block_id)
        if not g and g.failure == Failure.GOAL_IN_COLLISION:
            tight = self._with(candidates=lambda _bt: cands, d_min_approach=0.001, approach_step=0.002)
            g2 = tight._plan_in_pocket(world, state, block_id)
            if g2:
                return g2
        return g

    def _with(self, **changes: Any) -> GraspSkill:
        """A copy with some settings changed (never among placed blocks again)."""
        other = copy.copy(self)
        other.among_placed = False
        for k, v in changes.items():
            setattr(other, k, v)
        return other

    def _plan_in_pocket(self, world: PlanningWorld, state: BuildState, block_id: str) -> SkillResult:
        """Plan the grasp of ``block_id`` from ``state`` in ``world`` with this skill's candidates.

        The result's ``trajectories`` are (to pre-grasp, approach), preceded
        by a back-off straight up when the start was too close to something
        (``data["retreat"]``; also ``data["to_pregrasp"]``, ``data["approach"]``);
        ``data["grasp"]`` the chosen :class:`Grasp`, ``data["T_tcp_block"]``
        and ``data["opening"]`` its block pose in the TCP frame and the
        approach opening, ``data["candidates"]`` a :class:`CandidateReport`
        per candidate considered, ``data["state_after"]`` the build state
        with the block held.
        """
        t0 = time.perf_counter()
        try:
            bt = world.block_type(block_id)
        except KeyError as exc:
            return SkillResult.fail(self.name, Failure.BAD_REQUEST, str(exc).strip("\"'"))
        if block_id in state.placed and not self.regrasp:
            return SkillResult.fail(self.name, Failure.BAD_REQUEST, f"block {block_id!r} is already placed")
        if block_id not in state.placed and self.regrasp:
            return SkillResult.fail(self.name, Failure.BAD_REQUEST, f"block {block_id!r} is not placed: no regrasp")
        if state.held is not None:
            return SkillResult.fail(
                self.name, Failure.BAD_REQUEST, f"the gripper already holds block {state.held!r}; place it first"
            )
        world.sync(state)
        robot = world.robot
        model = robot.robot
        q_start = np.asarray(state.q, dtype=float)
        T_block = world.block_pose(block_id)
        cands = (self.candidates or grasp_candidates)(bt)
        reports: list[CandidateReport] = []
        if not cands:
            return SkillResult.fail(
                self.name,
                Failure.NO_GRASP,
                f"block {block_id!r} ({bt.name}) has no grasp where both fingers meet flat faces",
            )
        step = self.settings.step
        pre_cf = world.collision_fn(margin=self.d_min + step / 2)
        world.set_opening(cands[0].opening)  # the gripper opens before it moves
        retreat: Trajectory | None = None
        if pre_cf(q_start):
            # Close to something, e.g. just after placing a block: back off straight
            # up first, fingers fully open, with the approach margin.
            q_start, retreat, why = self._retreat(world, q_start)
            if retreat is None:
                return SkillResult.fail(
                    self.name, Failure.START_IN_COLLISION, f"start configuration is in collision ({why})"
                )
        app_cf = world.collision_fn(margin=self.d_min_approach + self.approach_step / 2)
        # Rank (candidate, IK branch) pairs by IK alone, then collision-check them
        # lazily in that order until enough are free: most candidates are never checked.
        Tf = robot.gripper.T_flange_tcp
        lo, hi = np.asarray(model.q_lower), np.asarray(model.q_upper)
        ik = _FlipAwareIK(Tf, model, q_start)
        down = [(idx, g) for idx, g in enumerate(cands) if (T_block @ g.T_block_tcp)[2, 2] <= -0.99]
        n_down = len(down)  # the TCP must point down: the block sits in a table pocket
        options: list[tuple[float, int, Grasp, np.ndarray, np.ndarray]] = []
        ik_reason, first_why = "", ""
        any_ik = False
        # Candidates come best first; take them in batches (IK is not free) and stop
        # at the first batch that gives a free grasp.
        for b0 in range(0, n_down, self.ik_batch):
            ranked: list[tuple[float, int, Grasp, np.ndarray, np.ndarray]] = []
            for idx, g in down[b0 : b0 + self.ik_batch]:
                T_grasp = T_block @ g.T_block_tcp
                pre_sols, why_pre = ik(_lift(T_grasp, self.pregrasp_height))
                g_sols, why_g = ik(T_grasp)
                if not pre_sols or not g_sols:
                    why = why_pre or why_g
                    ik_reason = ik_reason or why
                    where = "pre-grasp" if not pre_sols else "grasp"
                    reports.append(CandidateReport(idx, g, f"no IK at {where}: {why}"))
                    continue
                paired = 0
                for q_pre in pre_sols:
                    # The grasp on the same arm branch: a short move straight down.
                    q_g = min(
                        (_wrap_towards(s, q_pre, lo, hi) for s in g_sols),
                        key=lambda s: float(np.max(np.abs(s - q_pre))),
                    )
                    if float(np.max(np.abs(q_g - q_pre))) > 0.6:
                        continue
                    paired += 1
                    ranked.append((-g.score + 0.1 * distance_fn(q_start, q_pre) / math.pi, idx, g, q_pre, q_g))
                if not paired:
                    reports.append(CandidateReport(idx, g, "no IK at the grasp on the pre-grasp's arm branch"))
            any_ik = any_ik or bool(ranked)
            ranked.sort(key=lambda o: (o[0], o[1]))
            # Collision-check lazily, best first: most options are never checked.
            for opt in ranked:
                _, idx, g, q_pre, q_g = opt
                world.set_opening(g.opening)
                if pre_cf(q_pre):
                    m = self.d_min + step / 2
                    first_why = first_why or f"pre-grasp in collision: {world.describe_collisions(q_pre, margin=m)}"
                    continue
                if app_cf(q_g):
                    m = self.d_min_approach + self.approach_step / 2
                    first_why = first_why or f"grasp in collision: {world.describe_collisions(q_g, margin=m)}"
                    continue
                options.append(opt)
                if len(options) >= self.max_candidates:
                    break
            if options:
                break
        if not options and first_why:
            reports.append(CandidateReport(down[0][0], down[0][1], first_why))
        stats: dict[str, Any] = {"candidates": len(cands), "top_down": n_down, "feasible": len(options)}
        if n_down == 0:
            return SkillResult.fail(
                self.name,
                Failure.NO_GRASP,
                f"block {block_id!r} has no grasp with the TCP pointing down in its pocket orientation",
                stats=stats,
                candidates=reports,
            )
        if not options:
            if not any_ik:
                return SkillResult.fail(
                    self.name,
                    Failure.NO_IK,
                    f"no IK solution for any of {n_down} grasps of block {block_id!r} at "
                    f"({T_block[0, 3]:.3f}, {T_block[1, 3]:.3f}, {T_block[2, 3]:.3f}) m: {ik_reason or 'out of reach'}",
                    stats=stats,
                    candidates=reports,
                )
            return SkillResult.fail(
                self.name,
                Failure.GOAL_IN_COLLISION,
                f"every reachable grasp of block {block_id!r} is in collision (best: {first_why})",
                stats=stats,
                candidates=reports,
            )
        last: SkillResult | None = None
        t_motion = time.perf_counter()
        spent = {"stage1_plan_s": 0.0, "stage2_plan_s": 0.0}
        # First the straight line and via points for each option (cheap), then RRT-connect.
        top = options
        tries = [(a, o, False) for a, o in enumerate(top)] + [(a, o, True) for a, o in enumerate(top)]
        for attempt, (_, idx, g, q_pre, q_g), rrt in tries:
            left = self.time_limit - (time.perf_counter() - t0)
            if left <= 0:
                break
            res = self._plan_candidate(world, state, block_id, q_start, g, q_pre, q_g, left, attempt, rrt, retreat)
            for k, key in (("stage1", "stage1_plan_s"), ("stage2", "stage2_plan_s")):
                spent[key] += float(res.stats.get(k, {}).get("total_s", 0.0))
            if rrt or res.success or res.failure != Failure.NO_PATH:
                reports.append(CandidateReport(idx, g, "planned" if res.success else res.reason))
            if res.success:
                st = dict(res.stats)
                st.update(stats)
                st["rrt_pass"] = rrt
                st.update(spent)
                st["plan_s"] = time.perf_counter() - t_motion
                st["total_s"] = time.perf_counter() - t0
                return replace(res, stats=st, data={**res.data, "candidates": reports})
            last = res
            if res.failure == Failure.START_IN_COLLISION:
                break
        elapsed = time.perf_counter() - t0
        if last is None:
            return SkillResult.fail(
                self.name,
                Failure.NO_PATH,
                f"no time left to plan a grasp of block {block_id!r} ({elapsed:.2f} s)",
                stats=stats,
                candidates=reports,
            )
        return SkillResult.fail(
            self.name,
            last.failure or Failure.NO_PATH,
            f"block {block_id!r}: {last.reason}",
            stats={**stats, **last.stats, "total_s": elapsed},
            candidates=reports,
        )

    def _plan_candidate(
        self,
        world: PlanningWorld,
        state: BuildState,
        block_id: str,
        q_start: np.ndarray,
        g: Grasp,
        q_pre: np.ndarray,
        q_g: np.ndarray,
        time_left: float,
        attempt: int,
        rrt: bool = True,
        retreat: Trajectory | None = None,
    ) -> SkillResult:
        model = world.robot.robot
        lower, upper = np.asarray(model.q_lower), np.asarray(model.q_upper)
        world.set_opening(g.opening)
        weights = world.sweep_radii()
        step = self.settings.step
        s1 = replace(
            self.settings,
            time_limit=min(self.settings.time_limit, time_left),
            fine_step=min(self.settings.fine_step, self.d_min),
            rrt=rrt,
        )
        m1 = plan_motion(
            q_start,
            q_pre,
            world.collision_fn(margin=self.d_min + step / 2),
            world.collision_fn(margin=self.d_min),
            lower=lower,
            upper=upper,
            weights=weights,
            settings=s1,
            seed=self.seed + 101 * attempt,
            describe=lambda q: world.describe_collisions(q, margin=self.d_min + step / 2),
            clearance_fn=world.clearance_fn(cap=self.clearance_cap),
            d_min=self.d_min,
            via=via_candidates(q_start, q_pre, self.via_height, world.robot.gripper.T_flange_tcp)
            if self.via_height
            else (),
        )
        if not m1.success:
            return SkillResult.fail(
                self.name, m1.failure or Failure.NO_PATH, f"to pre-grasp: {m1.reason}", stats={"stage1": m1.stats}
            )
        # Stage 2: straight down to the grasp, reduced margin, fine resolution.
        s2 = replace(
            self.settings,
            step=self.approach_step,
            fine_step=min(self.approach_step / 2, self.d_min_approach),
            time_limit=max(0.2, min(self.settings.time_limit, time_left - m1.stats.get("total_s", 0.0))),
            smooth_iterations=0,
        )
        m2 = plan_motion(
            q_pre,
            q_g,
            world.collision_fn(margin=self.d_min_approach + self.approach_step / 2),
            world.collision_fn(margin=self.d_min_approach),
            lower=lower,
            upper=upper,
            weights=weights,
            settings=s2,
            seed=self.seed + 101 * attempt + 1,
            describe=lambda q: world.describe_collisions(q, margin=self.d_min_approach + self.approach_step / 2),
            clearance_fn=world.clearance_fn(cap=self.clearance_cap),
            d_min=self.d_min_approach,
        )
        if not m2.success:
            return SkillResult.fail(
                self.name,
                m2.failure or Failure.NO_PATH,
                f"approach to the grasp: {m2.reason}",
                stats={"stage1": m1.stats, "stage2": m2.stats},
            )
        assert m1.path is not None and m2.path is not None  # both succeeded
        vel = np.asarray(model.vel_max)
        acc = np.asarray(model.acc_max)
        try:
            # Each carries the clearance it is certified to keep everywhere (the re-check's
            # margin less half its resolution; nothing held yet), for a backend that validates again.
            recheck = make_recheck(
                weights=weights,
                fine_step=s1.fine_step,
                clearance_fn=world.clearance_fn(cap=self.clearance_cap),
                d_min=self.d_min,
            )
            tr1 = time_path(m1.path, vel, acc, timing=s1.timing, recheck=recheck, weights=weights)
            tr1 = tr1.checked_with(margin=certified(self.d_min, s1.fine_step))
            tr2 = time_parameterize(m2.path, vel * self.approach_speed, acc * self.approach_speed).checked_with(
                margin=certified(self.d_min_approach, s2.fine_step)
            )
        except ValueError as exc:
            return SkillResult.fail(self.name, Failure.TIMING, str(exc))
        T_tcp_block = g.T_tcp_block
        stats = {
            "stage1": m1.stats,
            "stage2": m2.stats,
            "approach_tcp_deviation_m": tcp_line_deviation(world, m2.path[0], m2.path[-1]),
        }
        state_after = state.with_held(block_id, T_tcp_block, q=tuple(q_g))
        return SkillResult.ok(
            self.name,
            (tr1, tr2) if retreat is None else (retreat, tr1, tr2),
            q_goal=q_g,
            stats=stats,
            grasp=g,
            T_tcp_block=T_tcp_block,
            opening=g.opening,
            width=g.width,
            q_pregrasp=q_pre,
            block_id=block_id,
            state_after=state_after,
            retreat=retreat,
            to_pregrasp=tr1,
            approach=tr2,
        )

    def _retreat(self, world: PlanningWorld, q: np.ndarray) -> tuple[np.ndarray, Trajectory | None, str]:
        """Straight up by ``retreat_height`` from ``q``, fingers fully open, checked with the approach
        margin: (configuration above, its trajectory or ``None``, why not)."""
        Tf = world.robot.gripper.T_flange_tcp
        stroke = world.robot.gripper.stroke
        world.set_opening(stroke)
        margin = self.d_min_approach
        cf = world.collision_fn(margin=margin)
        if cf(q):
            return q, None, world.describe_collisions(q, margin=margin)
        up = raised(q, self.retreat_height, Tf) if self.retreat_height > 0 else None
        if up is None:
            return q, None, "it is within the planning margin of an obstacle and cannot back off straight up"
        fine = min(self.approach_step / 2, margin)
        bad = first_collision([q, up], cf, weights=world.sweep_radii(), step=fine)
        if bad is not None:
            return q, None, f"backing off straight up is blocked: {world.describe_collisions(bad[1], margin=margin)}"
        model = world.robot.robot
        vel, acc = np.asarray(model.vel_max), np.asarray(model.acc_max)
        traj = time_parameterize([q, up], vel * self.approach_speed, acc * self.approach_speed)
        return up, traj.checked_with(margin=certified(margin, fine)), ""

    # -- execution ------------------------------------------------------------------
    def execute(self, result: SkillResult, backend: Backend) -> SkillResult:
        """Back off if planned (gripper fully open), open to the approach opening, move to
        pre-grasp, approach, close the gripper.

        Raises :class:`tamp.errors.PlanningError` for a failed result.
        """
        result.raise_for_failure()
        if result.data.get("retreat") is not None:
            backend.open_gripper()
            backend.execute_trajectory(result.data["retreat"])
        backend.set_gripper(float(result.data["opening"]))
        backend.execute_trajectory(result.data["to_pregrasp"])
        backend.execute_trajectory(result.data["approach"])
        backend.close_gripper(force=self.grip_force)
        return result

    @staticmethod
    def next_state(result: SkillResult) -> Any:
        """The build state after executing ``result``: arm at the grasp, the block held (attached)."""
        result.raise_for_failure()
        return result.data["state_after"]


def recheck(
    world: PlanningWorld,
    traj: Trajectory,
    *,
    margin: float,
    held: Any = None,
    ignore_fixture: bool = False,
    step: float = 0.002,
) -> bool:
    """Whether a trajectory's waypoints path is free at ``margin`` (m), checked every ``step`` (m of sweep)."""
    # A toppra trajectory leaves the corners: its executed path is the polyline through its samples.
    path = traj.waypoints if traj.waypoints is not None and traj.timing == "rest_to_rest" else traj.q
    weights = world.sweep_radii(held)
    cf = world.collision_fn(margin=margin, held=held, ignore_fixture=ignore_fixture)
    return first_collision(path, cf, weights=weights, step=step) is None


# --------------------------------------------------------------------------- grasps among placed blocks

GRIPPER_CLEARANCE = 0.002
"""Least gap (m) between the gripper, opened to release, and any placed block
along the block's approach and the retreat (the grasp approach's margin)."""

ROOMY_CLEARANCE = 0.005
"""Grasps whose gripper clears the placed blocks by less than this (m) come after all others."""

RISE = PREPLACE_HEIGHT
"""Height (m) above the approach's start that the gripper's clearance is checked up to (the whole descent)."""


def gripper_parts_tcp(opening: float, gripper: Any = None) -> list:
    """The gripper's collision boxes in the TCP frame (:class:`tamp.geometry.Convex`): both fingers at
    ``opening`` and the housing (the generated URDF's, robots/urdfgen.py)."""
    g = gripper or RH_P12_RN
    parts = [Convex.box(c, h) for c, h in finger_boxes_tcp(opening, g)]
    length = g.tcp_offset - PALM_GAP
    width = 0.09 if g.stroke < 0.09 else 0.13
    parts.append(Convex.box((0.0, 0.0, -PALM_GAP - length / 2), (0.03, width / 2, length / 2)))
    return parts


def gripper_clearance(
    structure: Structure,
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
    for bid, part in placed_parts(structure, placed):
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
    structure: Structure,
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
    return grasp_candidates(block_type, gripper=gripper or RH_P12_RN, min_clearance=0.003, tip_clearance=0.002,
                            raises=tuple(0.0025 * k for k in range(13)))  # fmt: skip
