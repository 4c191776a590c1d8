"""The checks a trajectory must pass before it is sent to the real arm (no robot needed)."""

from __future__ import annotations

import re
from types import SimpleNamespace

import numpy as np
import pytest

from robots.models import UR10
from tamp.backends.validation import densify, validate_trajectory
from tamp.errors import TrajectoryRejected

Q0 = np.array([0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0])


def smooth(q0, q1, duration=1.0, n=51):
    """A rest-to-rest cubic from q0 to q1 (rad) over ``duration`` s."""
    t = np.linspace(0.0, duration, n)
    u = t / duration
    s, sd = 3 * u**2 - 2 * u**3, (6 * u - 6 * u**2) / duration
    q0, q1 = np.asarray(q0, float), np.asarray(q1, float)
    return SimpleNamespace(t=t, q=q0 + s[:, None] * (q1 - q0), qd=sd[:, None] * (q1 - q0))


def test_a_good_trajectory_passes():
    validate_trajectory(smooth(Q0, Q0 + 0.3), Q0)


def test_starting_within_tolerance_of_the_actual_state_passes():
    validate_trajectory(smooth(Q0, Q0 + 0.3), Q0 + 0.009, tol_start=0.01)


def test_a_jump_from_the_actual_state_is_refused_naming_the_joint():
    actual = Q0.copy()
    actual[2] += 0.2
    with pytest.raises(TrajectoryRejected) as e:
        validate_trajectory(smooth(Q0, Q0 + 0.3), actual)
    msg = str(e.value)
    assert "0.2000 rad away from the arm's actual position" in msg
    assert "joint 2 (elbow_joint)" in msg and "tolerance 0.0100 rad" in msg


def test_a_position_limit_is_refused_naming_joint_sample_and_limit():
    q0 = Q0.copy()
    q0[5] = 6.0
    traj = smooth(q0, q0 + np.array([0, 0, 0, 0, 0, 0.5]), n=11)
    with pytest.raises(TrajectoryRejected) as e:
        validate_trajectory(traj, q0)
    msg = str(e.value)
    assert "joint 5 (wrist_3_joint)" in msg and "above its upper limit 6.2832 rad" in msg
    assert "sample 6 (t=0.600 s)" in msg  # the first sample past 2*pi


def test_a_velocity_limit_is_refused():
    # 1.5 rad on the shoulder in 0.5 s: peak 4.5 rad/s > 2.094 rad/s.
    traj = smooth(Q0, Q0 + np.array([0, 1.5, 0, 0, 0, 0]), duration=0.5)
    with pytest.raises(
        TrajectoryRejected, match=r"joint 1 \(shoulder_lift_joint\) velocity .* exceeds its limit 2.0940 rad/s"
    ):
        validate_trajectory(traj, Q0)


def test_a_jump_inside_the_trajectory_is_refused_even_with_small_declared_velocities():
    traj = smooth(Q0, Q0 + 0.3)
    traj.q[30:, 0] += 0.5  # positions jump, declared velocities do not show it
    with pytest.raises(
        TrajectoryRejected, match=r"between samples 29 and 30 .* joint 0 \(shoulder_pan_joint\) moves \+0\.5"
    ):
        validate_trajectory(traj, Q0)


def test_a_trajectory_must_end_at_rest():
    traj = smooth(Q0, Q0 + 0.3)
    traj.qd[-1, 3] = 0.4
    with pytest.raises(
        TrajectoryRejected, match=r"must end at rest, but joint 3 \(wrist_1_joint\) has velocity 0.4000"
    ):
        validate_trajectory(traj, Q0)


@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda tr: setattr(tr, "t", tr.t + 0.1), "must start at t=0"),
        (lambda tr: tr.t.__setitem__(10, tr.t[9]), "time does not increase between samples 9 and 10"),
        (lambda tr: tr.q.__setitem__((4, 1), np.nan), "q at sample 4 is not finite"),
        (lambda tr: setattr(tr, "qd", tr.qd[:, :5]), r"qd must have shape \(51, 6\)"),
        (lambda tr: setattr(tr, "t", tr.t[:1]), "N >= 2"),
    ],
)
def test_malformed_trajectories_are_refused(mutate, message):
    traj = smooth(Q0, Q0 + 0.3)
    mutate(traj)
    with pytest.raises(TrajectoryRejected, match=message):
        validate_trajectory(traj, Q0)


def test_collisions_are_checked_densely_between_samples():
    # Two samples 0.4 rad apart; only the middle of the segment is "in collision".
    traj = SimpleNamespace(t=np.array([0.0, 1.0]), q=np.array([Q0, Q0 + 0.4]), qd=np.zeros((2, 6)))
    seen = []

    def in_collision(q, *, margin):
        seen.append((q.copy(), margin))
        return q[0] >= 0.2

    with pytest.raises(TrajectoryRejected) as e:
        validate_trajectory(
            traj,
            Q0,
            in_collision=in_collision,
            margin=0.002,
            explain=lambda q, margin: "wrist_3_link vs place table (1.0 mm)",
        )
    msg = str(e.value)
    assert re.search(
        r"in collision in the planning world \(margin 2.0 mm\) at t=0\.5\d\d s \(between samples 0 and 1\)", msg
    )
    assert msg.endswith("wrist_3_link vs place table (1.0 mm)")
    assert all(m == 0.002 for _, m in seen)
    steps = np.diff([q[0] for q, _ in seen])
    assert len(seen) > 20  # checked between the two samples, not only at them
    assert np.all(steps <= 0.01 + 1e-12)


def test_collision_free_trajectory_passes_and_checks_every_sample():
    traj = smooth(Q0, Q0 + 0.3)
    count = []
    validate_trajectory(traj, Q0, in_collision=lambda q, margin: count.append(1) and False)
    assert len(count) >= len(traj.t)


def test_densify_keeps_the_samples_and_bounds_the_step():
    t = np.array([0.0, 1.0, 1.5])
    q = np.array([Q0, Q0 + 0.05, Q0 + 0.05])
    times, qs = densify(t, q, 0.01)
    assert times[0] == 0.0 and times[-1] == 1.5
    assert np.all(np.abs(np.diff(qs, axis=0)) <= 0.01 + 1e-12)
    for ti in t:
        assert np.any(np.isclose(times, ti))


def test_limits_come_from_the_model():
    assert UR10.vel_max[0] == pytest.approx(2.094)
