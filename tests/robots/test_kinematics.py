"""FK against PyBullet and the closed-form IK round trip."""

from __future__ import annotations

import math

import numpy as np
import pybullet as p
import pytest

from robots.assembly import load_robot
from robots.kinematics import fk, fk_all, ik, ik_tcp, pose_error, wrap
from robots.models import GRIPPERS, UR10

N_FK = 500
N_IK = 1000


@pytest.fixture
def client():
    c = p.connect(p.DIRECT)
    yield c
    p.disconnect(c)


def test_dh_reference_pose():
    # At q = 0 the UR arm is stretched along -x of the base frame (a2 + a3
    # negative), flange offset by d4 along -y... as the controller reports:
    # x = a2 + a3, y = -(d4 + d6), z = d1 - d5 (UR10 documentation values).
    T = fk(np.zeros(6))
    assert T[:3, 3] == pytest.approx([-0.612 - 0.5723, -(0.163941 + 0.0922), 0.1273 - 0.1157], abs=1e-12)


@pytest.mark.parametrize("gripper", sorted(GRIPPERS))
def test_pybullet_link_frames_match_dh(client, gripper):
    h = load_robot(client, gripper=gripper)
    rng = np.random.default_rng(123)
    worst_p = worst_r = 0.0
    for _ in range(N_FK):
        q = rng.uniform(UR10.q_lower, UR10.q_upper)
        h.set_arm(q)
        frames = fk_all(q)
        # URDF link i's frame is DH frame i-1 rotated by q_i about its z axis.
        for i, link in enumerate(h.arm_joints):
            prev = np.eye(4) if i == 0 else frames[i - 1]
            Rz = np.eye(4)
            Rz[:2, :2] = [[math.cos(q[i]), -math.sin(q[i])], [math.sin(q[i]), math.cos(q[i])]]
            dp, dr = pose_error(h.link_pose(link), prev @ Rz)
            worst_p, worst_r = max(worst_p, dp), max(worst_r, dr)
        dp, dr = pose_error(h.flange_pose(), frames[-1])
        worst_p, worst_r = max(worst_p, dp), max(worst_r, dr)
        dp, dr = pose_error(h.tcp_pose(), frames[-1] @ h.gripper.T_flange_tcp)
        worst_p, worst_r = max(worst_p, dp), max(worst_r, dr)
    assert worst_p <= 1e-6
    assert worst_r <= 1e-6


def test_ik_round_trip_finds_every_branch():
    rng = np.random.default_rng(7)
    worst_p = worst_r = 0.0
    for _ in range(N_IK):
        q = rng.uniform(-math.pi, math.pi, 6)
        T = fk(q)
        res = ik(T)
        assert res.reachable, res.reason
        for s in res.solutions:
            dp, dr = pose_error(fk(s), T)
            worst_p, worst_r = max(worst_p, dp), max(worst_r, dr)
        # the configuration we started from is one of the branches
        assert any(np.max(np.abs(wrap(s - q))) < 1e-6 for s in res.solutions)
        assert len(res.solutions) <= 8
    assert worst_p <= 1e-6 and worst_r <= 1e-6


def test_ik_generic_pose_has_eight_distinct_branches():
    q = np.array([0.3, -1.2, 1.4, -1.6, -1.4, 0.2])
    sols = ik(fk(q)).solutions
    assert len(sols) == 8
    # shoulder (q1), wrist (sign of q5) and elbow (sign of q3) combinations differ
    keys = {(round(float(s[0]), 3), bool(math.sin(s[4]) > 0), bool(math.sin(s[2]) > 0)) for s in sols}
    assert len(keys) == 8


def test_ik_seed_picks_nearest_equivalent():
    q = np.array([-0.3, -1.2, 1.4, -1.6, -1.4, 0.2])
    seed = q + np.array([2 * math.pi, 0, 0, 0, 0, -2 * math.pi]) + 0.01
    res = ik(fk(q), seed=seed)
    best = res.nearest(seed)
    assert best is not None
    assert np.max(np.abs(best - (q + [2 * math.pi, 0, 0, 0, 0, -2 * math.pi]))) < 1e-6


@pytest.mark.parametrize(
    "xyz",
    [(2.0, 0.0, 0.3), (0.0, 0.0, 1.6), (-1.0, -1.0, 0.5), (0.0, 0.0, -1.4)],
)
def test_out_of_reach_is_a_result_not_an_exception(xyz):
    T = np.eye(4)
    T[:3, 3] = xyz
    res = ik(T)
    assert not res.reachable
    assert res.solutions == []
    assert res.reason
    assert res.nearest(np.zeros(6)) is None


def test_ik_tcp_accounts_for_the_gripper():
    g = GRIPPERS["rh_p12_rn"]
    T_tcp = np.eye(4)
    T_tcp[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T_tcp[:3, 3] = [0.7, 0.1, 0.2]
    res = ik_tcp(T_tcp, g.T_flange_tcp)
    assert res.reachable
    for s in res.solutions:
        dp, dr = pose_error(fk(s) @ g.T_flange_tcp, T_tcp)
        assert dp < 1e-9 and dr < 1e-9


def test_joint_limit_filtering():
    q = np.array([0.3, -1.2, 1.4, -1.6, -1.4, 0.2])
    from dataclasses import replace

    tight = replace(UR10, q_lower=(-0.5,) * 6, q_upper=(0.5,) * 6)
    res = ik(fk(q), tight)
    for s in res.solutions:
        assert tight.within_limits(s)
