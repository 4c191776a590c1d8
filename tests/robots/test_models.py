"""Robot and gripper models: the URDFs load, carry the documented numbers, and
the simulated gripper opens, closes and holds a block."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import numpy as np
import pybullet as p
import pytest

from robots.assembly import RobotHandle, load_robot
from robots.kinematics import ik_tcp
from robots.models import GRIPPERS, UR10, data_path
from robots.urdfgen import render_all


@pytest.fixture
def client():
    c = p.connect(p.DIRECT)
    p.setGravity(0, 0, -9.81, physicsClientId=c)
    yield c
    p.disconnect(c)


def test_shipped_urdfs_are_generated_from_the_models():
    for rel, text in render_all().items():
        assert data_path(*rel.split("/")).read_text() == text, f"{rel} is stale: run python -m robots.urdfgen"


def test_ur10_urdf_numbers():
    root = ET.parse(data_path("ur10", "ur10.urdf")).getroot()
    joints = {j.get("name"): j for j in root.findall("joint")}
    vel = [float(joints[n].find("limit").get("velocity")) for n in UR10.joint_names]
    assert vel == [2.094, 2.094, 3.14, 3.14, 3.14, 3.14]
    for n in UR10.joint_names:
        lim = joints[n].find("limit")
        assert float(lim.get("lower")) == pytest.approx(-2 * math.pi)
        assert float(lim.get("upper")) == pytest.approx(2 * math.pi)
    links = {link.get("name"): link for link in root.findall("link")}
    masses = [float(links[n].find("inertial/mass").get("value")) for n in UR10.link_names]
    assert masses == [7.1, 12.7, 4.27, 2.0, 2.0, 0.365]
    # only primitive collision shapes (fast to check)
    for link in root.findall("link"):
        for geom in link.findall("collision/geometry/*"):
            assert geom.tag in {"cylinder", "box", "sphere", "capsule"}
    assert "flange" in links


@pytest.mark.parametrize("name", sorted(GRIPPERS))
def test_every_model_loads(client, name):
    h = load_robot(client, gripper=name)
    assert len(h.arm_joints) == 6
    assert len(h.finger_joints) == 2
    g = GRIPPERS[name]
    assert h.opening() == pytest.approx(g.stroke)
    # the gripper's own URDF loads on its own too
    body = p.loadURDF(str(g.urdf_path), useFixedBase=True, physicsClientId=client)
    assert p.getNumJoints(body, physicsClientId=client) >= 3


def test_gripper_data_models():
    rh = GRIPPERS["rh_p12_rn"]
    assert rh.stroke == pytest.approx(0.106) and rh.grip_force == 170 and rh.mass == pytest.approx(0.5)
    egh = GRIPPERS["schunk_egh"]
    assert egh.stroke == pytest.approx(0.080)
    for g in GRIPPERS.values():
        assert g.T_flange_tcp[2, 3] == g.tcp_offset > 0


def _hold_pose(h, q_seed):
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T[:3, 3] = [0.7, 0.0, 0.3]
    q = ik_tcp(T, h.gripper.T_flange_tcp, seed=q_seed).nearest(q_seed)
    assert q is not None
    return q


def _servo_arm(h, q, client, max_vel=1.0):
    for j, qi in zip(h.arm_joints, q, strict=False):
        p.setJointMotorControl2(
            h.body,
            j,
            p.POSITION_CONTROL,
            targetPosition=float(qi),
            force=500.0,
            maxVelocity=max_vel,
            physicsClientId=client,
        )


@pytest.mark.parametrize("name", sorted(GRIPPERS))
@pytest.mark.parametrize("width", [0.01, 0.04, 0.07])
def test_gripper_reaches_commanded_opening(client, name, width):
    h = load_robot(client, gripper=name)
    q = _hold_pose(h, np.array([0, -1.57, 1.57, -1.57, -1.57, 0]))
    h.set_arm(q)
    _servo_arm(h, q, client)
    h.command_opening(width)
    for _ in range(480):
        p.stepSimulation(physicsClientId=client)
    assert abs(h.opening() - min(width, GRIPPERS[name].stroke)) < 1e-3


@pytest.mark.parametrize("name", sorted(GRIPPERS))
def test_gripper_holds_block_while_arm_moves(client, name):
    h = load_robot(client, gripper=name)
    q = _hold_pose(h, np.array([0, -1.57, 1.57, -1.57, -1.57, 0]))
    h.set_arm(q)
    _servo_arm(h, q, client)
    col = p.createCollisionShape(p.GEOM_BOX, halfExtents=[0.05, 0.025, 0.025], physicsClientId=client)
    block = p.createMultiBody(0.15, col, basePosition=[0.7, 0, 0.3], physicsClientId=client)
    p.changeDynamics(block, -1, lateralFriction=0.8, physicsClientId=client)
    h.set_opening(0.052)
    h.command_opening(0.0)
    for _ in range(120):
        p.stepSimulation(physicsClientId=client)
    assert 0.045 < h.opening() < 0.052  # stopped by the block, not closed
    q2 = q.copy()
    q2[0] += 0.5
    q2[1] += 0.2
    _servo_arm(h, q2, client)
    for _ in range(720):
        p.stepSimulation(physicsClientId=client)
    tcp = h.tcp_pose()
    pos, _ = p.getBasePositionAndOrientation(block, physicsClientId=client)
    assert np.linalg.norm(np.asarray(pos) - tcp[:3, 3]) < 0.01  # still between the fingers
    assert np.linalg.norm(tcp[:3, 3] - [0.7, 0.0, 0.3]) > 0.2  # and the arm did move


def test_unknown_gripper_is_named():
    c = p.connect(p.DIRECT)
    try:
        with pytest.raises(KeyError, match="rh_p12_rn"):
            load_robot(c, gripper="robotiq")
    finally:
        p.disconnect(c)


def test_opening_drops_the_grip_s_cached_contacts_and_only_them(client, monkeypatch):
    # Bullet keeps a pair's contact points between steps; stale ones at a pad's edge can hold the
    # fingers shut (RobotHandle.forget_finger_contacts).  Forgetting them must clear the cache, not
    # the collision: the next step finds the contacts again and the block stays held.
    h = load_robot(client)
    q = _hold_pose(h, np.array([0, -1.57, 1.57, -1.57, -1.57, 0]))
    h.set_arm(q)
    _servo_arm(h, q, client)
    col = p.createCollisionShape(p.GEOM_BOX, halfExtents=[0.05, 0.025, 0.025], physicsClientId=client)
    block = p.createMultiBody(0.15, col, basePosition=[0.7, 0, 0.3], physicsClientId=client)
    h.set_opening(0.052)
    h.command_opening(0.0)
    for _ in range(120):
        p.stepSimulation(physicsClientId=client)

    def cached():
        return [cp for j in h.finger_joints
                for cp in p.getContactPoints(h.body, block, linkIndexA=j, physicsClientId=client)]  # fmt: skip

    assert len(cached()) >= 2
    h.forget_finger_contacts()
    assert cached() == []
    p.stepSimulation(physicsClientId=client)
    assert len(cached()) >= 2  # the pair still collides
    for _ in range(120):
        p.stepSimulation(physicsClientId=client)
    pos, _ = p.getBasePositionAndOrientation(block, physicsClientId=client)
    assert np.linalg.norm(np.asarray(pos) - h.tcp_pose()[:3, 3]) < 0.01  # still held

    calls = []
    real = RobotHandle.forget_finger_contacts
    monkeypatch.setattr(RobotHandle, "forget_finger_contacts", lambda self: (calls.append(1), real(self))[1])
    h.command_opening(0.0)  # squeezing harder: the grip's contacts are kept
    assert calls == []
    h.command_opening(0.08)  # opening
    assert calls == [1]
    for _ in range(240):
        p.stepSimulation(physicsClientId=client)
    assert h.opening() == pytest.approx(0.08, abs=1e-3)
