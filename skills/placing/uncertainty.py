"""What a real cell gets wrong, as one model: :class:`Uncertainty` and its per-episode draw.

The placing environment (and a simulation backend through
:meth:`skills.placing.env.PlaceBlockEnv.attach`) simulates the TRUE world;
an :class:`Uncertainty` corrupts what the controller is told about it and
perturbs the physics the way a calibrated cell differs from its model.
Scoring (cost, ``pos_err``, success) always uses the true poses.

Named presets (:data:`PRESETS`, :meth:`Uncertainty.from_name`):

- ``none``: today's exact cell (nothing drawn, nothing changed: rollouts
  are bit for bit the env's without the option);
- ``cell``: a calibrated cell where blocks are known from the plan and the
  held block only through forward kinematics and the planned grasp: the
  place table's height is off by U(-3, 3) mm (the observed base block pose
  and both targets are shifted by it, the true world is not); the held
  block sits U(-3, 3) mm deeper or higher between the fingers, along its up
  axis, than the observation says; white noise sigma = 1 mm on every
  observed position, and sigma = 0.001 in their own units on the other
  sensed entries (joint sin/cos, rotation columns, velocities, gripper);
  one control step (50 ms) of actuation latency; the blocks' friction
  x U(0.5, 1.5); the blocks' mass x U(0.5, 2), one factor for the cell
  (the blocks are of one material, its density unknown), and each block's
  own x U(0.9, 1.1) on top (its own spread).  Until 2026-12-25 each block
  drew its own U(0.5, 2): an SL block hooked over one four times lighter
  falls by itself, no controller can hold that (docs/results.md);
- ``cell_camera``: ``cell`` plus a per-episode pose-estimate bias of every
  observed block (held and base; the targets follow the base block's
  estimate, they are placed relative to it): N(0, 1 mm) per horizontal axis
  and N(0, 1 deg) in yaw.

Every knob is a field and can be set alone (``Uncertainty(latency_steps=1)``,
``Uncertainty.parse({"preset": "cell", "latency_steps": 2})``).  A draw
(:meth:`Uncertainty.draw`) depends only on the episode seed (and the model),
through its own random stream: the episode's scene is the same whatever the
uncertainty, and held-out seeds reproduce.

Frames: world = robot base frame, z up, the table top at z = 0.  Units:
metres, radians, kilograms, seconds.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from tamp.errors import did_you_mean

_STREAM = 0x5EED_12
"""Mixed into the episode seed so the uncertainty's draws never share the scene's random stream."""


@dataclass(frozen=True)
class Uncertainty:
    """The cell's errors; every field is one knob (0 / 1.0 / (1, 1): off).

    ``table_height`` (m): half-range of the uniform place-table height error;
    the true table (and all on it) stays where it is and the observed base
    pose and targets are shifted by minus the draw, which is the same relative
    error.  ``in_hand`` (m): half-range of the uniform error of the held
    block along its up axis (z of the block frame) in the grasp; the block is
    truly shifted in the fingers at reset, its observation is not.
    ``obs_pos_noise`` (m): std of white noise on every observed position
    (TCP, held, base); ``obs_noise`` (their units): std on the other sensed
    entries (joint sin/cos and velocities, gripper, rotation columns, linear
    and angular velocities); targets and time are never noisy.
    ``latency_steps``: control steps (50 ms each) between an action and its
    execution (the env holds still, gripper closed, for the first ones).
    ``friction_scale`` (lo, hi): the factor drawn uniformly for the friction
    of every contact of the blocks (blocks, table, fingers; each body's
    coefficient gets its square root, PyBullet multiplies the pair's).
    ``mass_scale`` (lo, hi): the factor drawn uniformly, once for the cell
    (an episode; a whole build), for every block's mass and inertia;
    ``mass_spread``: half-range of each block's own factor on top of it,
    U(1 - s, 1 + s) (0: the blocks are alike).  ``pose_bias_xy`` (m) and ``pose_bias_yaw`` (rad):
    std of a per-episode bias of each observed block's pose estimate, per
    horizontal axis and about the vertical through the block's centre.
    """

    table_height: float = 0.0
    in_hand: float = 0.0
    obs_pos_noise: float = 0.0
    obs_noise: float = 0.0
    latency_steps: int = 0
    friction_scale: tuple[float, float] = (1.0, 1.0)
    mass_scale: tuple[float, float] = (1.0, 1.0)
    mass_spread: float = 0.0
    pose_bias_xy: float = 0.0
    pose_bias_yaw: float = 0.0

    def __post_init__(self) -> None:
        for name in ("table_height", "in_hand", "obs_pos_noise", "obs_noise", "pose_bias_xy", "pose_bias_yaw"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"uncertainty {name} must be a finite number >= 0, got {v!r}")
        if not (isinstance(self.mass_spread, (int, float)) and 0 <= self.mass_spread < 1):
            raise ValueError(f"uncertainty mass_spread must be a number in [0, 1), got {self.mass_spread!r}")
        if int(self.latency_steps) != self.latency_steps or self.latency_steps < 0:
            raise ValueError(f"uncertainty latency_steps must be an integer >= 0, got {self.latency_steps!r}")
        for name in ("friction_scale", "mass_scale"):
            r = tuple(float(x) for x in getattr(self, name))
            if len(r) != 2 or not 0 < r[0] <= r[1]:
                raise ValueError(f"uncertainty {name} must be (lo, hi) with 0 < lo <= hi, got {getattr(self, name)!r}")
            object.__setattr__(self, name, r)
        object.__setattr__(self, "latency_steps", int(self.latency_steps))

    # -- presets and parsing ------------------------------------------------------
    @staticmethod
    def from_name(name: str) -> Uncertainty:
        """The preset ``name`` (:data:`PRESETS`); ValueError naming it (and the closest) otherwise."""
        if name not in PRESETS:
            raise ValueError(
                f"unknown uncertainty preset '{name}'{did_you_mean(name, PRESETS)}; known: {', '.join(PRESETS)}"
            )
        return PRESETS[name]

    @staticmethod
    def parse(spec: Uncertainty | str | Mapping[str, Any] | None) -> Uncertainty:
        """An :class:`Uncertainty` from a preset name, a dict of fields, or one (``None``: ``none``).

        A dict may name a ``preset`` to start from; its other keys override
        that preset's fields.  ValueError names a bad preset or field.
        """
        if spec is None:
            return NONE
        if isinstance(spec, Uncertainty):
            return spec
        if isinstance(spec, str):
            return Uncertainty.from_name(spec)
        if isinstance(spec, Mapping):
            kw = dict(spec)
            base = Uncertainty.from_name(str(kw.pop("preset"))) if "preset" in kw else NONE
            names = {f.name for f in dataclasses.fields(Uncertainty)}
            bad = [k for k in kw if k not in names]
            if bad:
                raise ValueError(f"unknown uncertainty field '{bad[0]}'{did_you_mean(bad[0], names)}")
            return dataclasses.replace(base, **kw)
        raise ValueError(f"uncertainty must be a preset name, a dict or an Uncertainty, got {type(spec).__name__}")

    def to_json(self) -> str | dict[str, Any]:
        """The preset's name where this is one, else a dict of the fields (JSON-able)."""
        for name, u in PRESETS.items():
            if u == self:
                return name
        d = dataclasses.asdict(self)
        d["friction_scale"] = list(self.friction_scale)
        d["mass_scale"] = list(self.mass_scale)
        return d

    @property
    def is_none(self) -> bool:
        """Whether nothing is uncertain (the env then draws nothing and changes nothing)."""
        return self == NONE

    # -- drawing ---------------------------------------------------------------------
    def draw(self, seed: int) -> UncertaintyDraw:
        """This episode's (or this place's) errors, a function of ``seed`` alone.

        Every quantity is drawn, in a fixed order, whether its knob is on or
        not, so that turning one knob on changes no other draw.
        """
        rng = np.random.default_rng([int(seed) & 0xFFFF_FFFF_FFFF_FFFF, _STREAM])
        u = rng.uniform(-1.0, 1.0, size=2)
        f = rng.uniform(0.0, 1.0, size=3)
        bias = rng.normal(0.0, 1.0, size=(2, 3))
        noise_seed = int(rng.integers(2**63))
        own = 1.0 + self.mass_spread * rng.uniform(-1.0, 1.0, size=2)  # drawn last: the draws above stay
        lo, hi = self.friction_scale
        mlo, mhi = self.mass_scale
        mass_cell = float(mlo + (mhi - mlo) * f[1])
        scale = np.array([self.pose_bias_xy, self.pose_bias_xy, self.pose_bias_yaw])
        return UncertaintyDraw(
            model=self,
            table_dz=float(u[0] * self.table_height),
            in_hand_dz=float(u[1] * self.in_hand),
            friction=float(lo + (hi - lo) * f[0]),
            mass_cell=mass_cell,
            mass_own=float(own[0]),
            mass_held=mass_cell * float(own[0]),
            mass_base=mass_cell * float(own[1]),
            bias_held=tuple(float(x) for x in bias[0] * scale),  # type: ignore[arg-type]
            bias_base=tuple(float(x) for x in bias[1] * scale),  # type: ignore[arg-type]
            noise_seed=noise_seed,
        )


@dataclass(frozen=True)
class UncertaintyDraw:
    """One episode's errors (see :class:`Uncertainty`).

    ``table_dz`` (m): the true table height minus the believed one (the
    observed base block and targets are shifted by ``-table_dz``).
    ``in_hand_dz`` (m): how far along its up axis the held block truly sits
    from the planned grasp.  ``friction``, ``mass_held``, ``mass_base``:
    factors (the blocks' masses: ``mass_cell`` times each one's own spread;
    ``mass_own`` is the held block's, which a build gives each block from its
    own draw).  ``bias_held``, ``bias_base``: (dx m, dy m, dyaw rad) added to
    the observed block poses.  ``noise_seed``: seeds the observation noise
    of the episode.
    """

    model: Uncertainty
    table_dz: float = 0.0
    in_hand_dz: float = 0.0
    friction: float = 1.0
    mass_cell: float = 1.0
    mass_own: float = 1.0
    mass_held: float = 1.0
    mass_base: float = 1.0
    bias_held: tuple[float, float, float] = (0.0, 0.0, 0.0)
    bias_base: tuple[float, float, float] = (0.0, 0.0, 0.0)
    noise_seed: int = 0

    @property
    def observation_shifted(self) -> bool:
        """Whether any pose the controller observes is off the true one (beyond noise)."""
        return self.table_dz != 0.0 or self.in_hand_dz != 0.0 or any(self.bias_held) or any(self.bias_base)


NONE = Uncertainty()
CELL = Uncertainty(
    table_height=0.003,
    in_hand=0.003,
    obs_pos_noise=0.001,
    obs_noise=0.001,
    latency_steps=1,
    friction_scale=(0.5, 1.5),
    mass_scale=(0.5, 2.0),
    mass_spread=0.1,
)
CELL_CAMERA = dataclasses.replace(CELL, pose_bias_xy=0.001, pose_bias_yaw=math.radians(1.0))

PRESETS: dict[str, Uncertainty] = {"none": NONE, "cell": CELL, "cell_camera": CELL_CAMERA}
"""The named uncertainty models (see the module docstring)."""
