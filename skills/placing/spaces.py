"""Observation layout of the placing environment and the 6-D rotation encoding."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, cast

import numpy as np

ACTION_LOW: tuple[float, ...] = (-1.0,) * 6 + (0.0,)
"""Lower bounds of the placing env's 7 actions (6 motion fractions, then the gripper closure command)."""
ACTION_HIGH: tuple[float, ...] = (1.0,) * 7
"""Upper bounds of the placing env's 7 actions."""


def rot6(R: np.ndarray) -> np.ndarray:
    """The first two columns of a rotation matrix, stacked (6,)."""
    return cast("np.ndarray", R.T[:2].ravel())


def rot_from6(v: np.ndarray) -> np.ndarray:
    """Rotation matrix from two (possibly noisy) columns, by Gram-Schmidt (Zhou et al.)."""
    # Scalar arithmetic: this runs several times per control step, where numpy's per-call
    # overhead on 3-vectors (norm, cross) cost more than the arithmetic.
    a0, a1, a2, b0, b1, b2 = (float(c) for c in v[:6])
    n = max(math.sqrt(a0 * a0 + a1 * a1 + a2 * a2), 1e-12)
    x0, x1, x2 = a0 / n, a1 / n, a2 / n
    d = x0 * b0 + x1 * b1 + x2 * b2
    b0, b1, b2 = b0 - d * x0, b1 - d * x1, b2 - d * x2
    n = max(math.sqrt(b0 * b0 + b1 * b1 + b2 * b2), 1e-12)
    y0, y1, y2 = b0 / n, b1 / n, b2 / n
    return np.array(
        [
            [x0, y0, x1 * y2 - x2 * y1],
            [x1, y1, x2 * y0 - x0 * y2],
            [x2, y2, x0 * y1 - x1 * y0],
        ]
    )


@dataclass(frozen=True)
class PlaceObs:
    """A decoded observation; world frame, metres, radians, seconds.

    ``gripper_closure`` is 1 - opening / stroke (1 closed), ``gripper_rate``
    its rate (1/s).  ``*_rot`` are 3x3 rotation matrices; ``time`` is t / T.
    """

    q: np.ndarray
    qd: np.ndarray
    gripper_closure: float
    gripper_rate: float
    tcp_pos: np.ndarray
    tcp_rot: np.ndarray
    tcp_vel: np.ndarray
    tcp_angvel: np.ndarray
    held_pos: np.ndarray
    held_rot: np.ndarray
    held_vel: np.ndarray
    held_angvel: np.ndarray
    base_pos: np.ndarray
    base_rot: np.ndarray
    base_vel: np.ndarray
    base_angvel: np.ndarray
    held_target_pos: np.ndarray
    held_target_rot: np.ndarray
    base_target_pos: np.ndarray
    base_target_rot: np.ndarray
    time: float
    wrench: np.ndarray | None = None
    """Wrist force (N) and torque (N m) at the flange, world axes (layouts with ``wrench`` only)."""
    prev_action: np.ndarray | None = None
    """The action of the previous control step (7; zeros at the first; layouts with ``prev_action`` only)."""

    def pose(self, name: str) -> np.ndarray:
        """4x4 pose of ``tcp``, ``held``, ``base``, ``held_target`` or ``base_target``."""
        T = np.eye(4)
        T[:3, :3] = getattr(self, f"{name}_rot")
        T[:3, 3] = getattr(self, f"{name}_pos")
        return T


class ObsLayout:
    """Where each quantity sits in the observation vector.

    Fields in order (name: size): joint_sin 6, joint_cos 6, joint_vel 6
    (rad/s), gripper 2 (closure, closure rate), tcp_pos 3, tcp_rot 6,
    tcp_vel 3, tcp_angvel 3, then for ``held`` and ``base`` blocks: pos 3,
    rot 6, vel 3, angvel 3; held_target_pos 3, held_target_rot 6,
    base_target_pos 3, base_target_rot 6; time 1 (t / T).  Block positions are
    the centres of their bounding boxes; velocities are of those points.

    ``ObsLayout(wrench=True)`` (:data:`OBS_LAYOUT_WRENCH`, the env's
    ``wrench_obs=True``) appends ``wrench`` 6: the wrist's force (N) and
    torque (N m, about the flange origin) in world axes, as
    :class:`skills.placing.env.PlaceBlockEnv` reports it in ``info["wrench"]``;
    every other field keeps its place.  ``prev_action=True``
    (:data:`OBS_LAYOUT_RESIDUAL`, the env's ``prev_action_obs=True``) appends
    ``prev_action`` 7 after that: the action the policy gave at the previous
    control step (zeros at an episode's first), as the env received it, clipped
    to the action space.
    """

    FIELDS: tuple[tuple[str, int], ...] = (
        ("joint_sin", 6),
        ("joint_cos", 6),
        ("joint_vel", 6),
        ("gripper", 2),
        ("tcp_pos", 3),
        ("tcp_rot", 6),
        ("tcp_vel", 3),
        ("tcp_angvel", 3),
        ("held_pos", 3),
        ("held_rot", 6),
        ("held_vel", 3),
        ("held_angvel", 3),
        ("base_pos", 3),
        ("base_rot", 6),
        ("base_vel", 3),
        ("base_angvel", 3),
        ("held_target_pos", 3),
        ("held_target_rot", 6),
        ("base_target_pos", 3),
        ("base_target_rot", 6),
        ("time", 1),
    )

    def __init__(self, *, wrench: bool = False, prev_action: bool = False) -> None:
        self.wrench = wrench
        self.prev_action = prev_action
        extra = ((("wrench", 6),) if wrench else ()) + ((("prev_action", 7),) if prev_action else ())
        self.fields = self.FIELDS + extra
        self.slices: dict[str, slice] = {}
        i = 0
        for name, n in self.fields:
            self.slices[name] = slice(i, i + n)
            i += n
        self.size = i

    def __getitem__(self, name: str) -> slice:
        return self.slices[name]

    def decode(self, obs: np.ndarray) -> PlaceObs:
        """Split one observation (``size``,) into named quantities."""
        o = np.asarray(obs, dtype=float)
        if o.shape != (self.size,):
            raise ValueError(f"observation must have shape ({self.size},), got {o.shape}")
        s = self.slices
        g = o[s["gripper"]]
        kw: dict[str, Any] = {
            "q": np.arctan2(o[s["joint_sin"]], o[s["joint_cos"]]),
            "qd": o[s["joint_vel"]],
            "gripper_closure": float(g[0]),
            "gripper_rate": float(g[1]),
            "time": float(o[s["time"]][0]),
            "wrench": o[s["wrench"]] if self.wrench else None,
            "prev_action": o[s["prev_action"]] if self.prev_action else None,
        }
        for name in ("tcp", "held", "base", "held_target", "base_target"):
            kw[f"{name}_pos"] = o[s[f"{name}_pos"]]
            kw[f"{name}_rot"] = rot_from6(o[s[f"{name}_rot"]])
        for name in ("tcp", "held", "base"):
            kw[f"{name}_vel"] = o[s[f"{name}_vel"]]
            kw[f"{name}_angvel"] = o[s[f"{name}_angvel"]]
        return PlaceObs(**kw)


OBS_LAYOUT = ObsLayout()
"""The layout of :class:`PlaceBlockEnv`'s observations (the default, ``wrench_obs=False``; 84 entries)."""

OBS_LAYOUT_WRENCH = ObsLayout(wrench=True)
"""The layout with the wrist wrench appended (``wrench_obs=True``; 90 entries)."""


OBS_LAYOUT_PREV = ObsLayout(prev_action=True)
"""The layout with the previous action appended (``prev_action_obs=True``; 91 entries)."""

OBS_LAYOUT_RESIDUAL = ObsLayout(wrench=True, prev_action=True)
"""The wrench, then the previous action (``wrench_obs=True, prev_action_obs=True``; 97 entries):
what the residual policy over the guarded controller observes."""

LAYOUTS = (OBS_LAYOUT, OBS_LAYOUT_WRENCH, OBS_LAYOUT_PREV, OBS_LAYOUT_RESIDUAL)


def layout_for(size: int) -> ObsLayout:
    """The layout of an observation of ``size`` entries (84, 90, 91 or 97); ValueError otherwise."""
    for layout in LAYOUTS:
        if layout.size == size:
            return layout
    raise ValueError(
        f"observation must have {OBS_LAYOUT.size} entries (or {OBS_LAYOUT_WRENCH.size} with the wrench,"
        f" {OBS_LAYOUT_PREV.size} with the previous action, {OBS_LAYOUT_RESIDUAL.size} with both), got {size}"
    )


def layout_of(*, wrench: bool, prev_action: bool) -> ObsLayout:
    """The layout of an env with these observation options."""
    for layout in LAYOUTS:
        if layout.wrench == wrench and layout.prev_action == prev_action:
            return layout
    raise AssertionError("unreachable: every combination has a layout")
