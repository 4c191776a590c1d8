"""Options of the placing environment (:class:`PlaceEnvConfig`), JSON-able, and their files next to a policy."""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

from skills.placing.cost import CostParams
from skills.placing.targets import TARGET_FAMILIES, block_type, target_configs
from skills.placing.task import MAX_PEAK_FORCE, TEST_SEED_START
from skills.placing.uncertainty import Uncertainty
from tamp.errors import did_you_mean

ACTION_SPACES = ("joint", "cartesian")
ESTIMATORS = ("none", "kalman")
"""The env option ``estimator``: the raw readings, or :class:`skills.placing.estimate.PoseFilter`'s estimates."""
RESIDUAL_BASES = ("scripted", "guarded")
"""What a residual action can be added to: the scripted controller or the force-guarded one."""


@dataclass(frozen=True)
class PlaceEnvConfig:
    """Options of :class:`PlaceBlockEnv` (see its docstring); plain values, JSON-able.

    ``uncertainty`` is kept as a preset name or a dict of
    :class:`skills.placing.uncertainty.Uncertainty` fields (whatever is
    passed, an :class:`Uncertainty` included, is normalized to that form).

    This is the schema of a policy's ``.env.json`` (:func:`save_env_kwargs`);
    :meth:`from_dict` parses one, missing keys taking their defaults.
    Raises ValueError naming a bad option (KeyError for the block type).
    """

    block: str = "rect"
    action_space: str = "joint"
    residual: bool = False
    residual_scale: float = 1.0
    residual_gate: tuple[float, float] | None = None
    residual_base: str = "scripted"
    residual_release: bool = False
    residual_lift: float = 0.0
    prev_action_obs: bool = False
    obs_noise: float = 0.0
    max_joint_velocity: float = 1.0
    max_joint_acceleration: float = 10.0
    max_tcp_speed: float = 0.5
    max_tcp_rate: float = 1.0
    grip_force: float = 60.0
    configurations: tuple[str, ...] | None = None
    targets: str = "resting"
    train_structures: int = TEST_SEED_START
    solver_iterations: int | None = None
    exact_reset: bool = False
    cost: CostParams = field(default_factory=CostParams)
    uncertainty: str | dict[str, Any] = "none"
    wrench_obs: bool = False
    wrench_force_noise: float = 1.0
    wrench_torque_noise: float = 0.05
    contact_stiffness: float | None = None
    max_peak_force: float = MAX_PEAK_FORCE
    estimator: str = "none"
    base_cost: float = 0.0

    def __post_init__(self) -> None:
        block_type(self.block)  # KeyError naming the known types
        # A preset name or a dict of fields (JSON-able); ValueError naming a bad preset or field.
        object.__setattr__(self, "uncertainty", Uncertainty.parse(self.uncertainty).to_json())
        for name in ("wrench_force_noise", "wrench_torque_noise"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.contact_stiffness is not None and not self.contact_stiffness > 0:
            raise ValueError(f"contact_stiffness must be positive (N/m) or None, got {self.contact_stiffness}")
        if not self.max_peak_force > 0:
            raise ValueError(f"max_peak_force must be positive (N), got {self.max_peak_force}")
        if self.action_space not in ACTION_SPACES:
            raise ValueError(
                f"unknown action_space '{self.action_space}'{did_you_mean(self.action_space, ACTION_SPACES)};"
                f" known: {', '.join(ACTION_SPACES)}"
            )
        for name in ("max_joint_velocity", "max_joint_acceleration", "max_tcp_speed", "max_tcp_rate", "grip_force"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        if self.obs_noise < 0:
            raise ValueError(f"obs_noise must be >= 0, got {self.obs_noise}")
        if not self.base_cost >= 0:
            raise ValueError(f"base_cost must be >= 0, got {self.base_cost}")
        if self.estimator not in ESTIMATORS:
            raise ValueError(
                f"unknown estimator '{self.estimator}'{did_you_mean(self.estimator, ESTIMATORS)};"
                f" known: {', '.join(ESTIMATORS)}"
            )
        if self.residual_base not in RESIDUAL_BASES:
            raise ValueError(
                f"unknown residual_base '{self.residual_base}'{did_you_mean(self.residual_base, RESIDUAL_BASES)};"
                f" known: {', '.join(RESIDUAL_BASES)}"
            )
        if self.residual_base == "guarded" and not self.wrench_obs:
            raise ValueError("residual_base 'guarded' reads the wrist wrench: set wrench_obs=True too")
        if self.residual_release and not (self.residual and self.residual_base == "guarded"):
            raise ValueError("residual_release needs residual=True and residual_base='guarded'")
        if not self.residual_lift >= 0:
            raise ValueError(f"residual_lift must be >= 0 (m), got {self.residual_lift}")
        if self.residual_lift > 0 and not self.residual_release:
            raise ValueError("residual_lift needs residual_release=True (the policy's 7th entry decides the lift)")
        if self.residual_gate is not None:
            g = tuple(self.residual_gate)
            if len(g) != 2 or not 0.0 <= g[0] < g[1]:
                raise ValueError(f"residual_gate must be (inner, outer) with 0 <= inner < outer (m), got {g}")
        if not 1 <= self.train_structures <= TEST_SEED_START:
            raise ValueError(f"train_structures must be in [1, {TEST_SEED_START}], got {self.train_structures}")
        if self.targets not in TARGET_FAMILIES:
            raise ValueError(
                f"unknown targets '{self.targets}'{did_you_mean(self.targets, TARGET_FAMILIES)};"
                f" known: {', '.join(TARGET_FAMILIES)}"
            )
        if not target_configs(self.block, self.targets):
            raise ValueError(f"{self.block} blocks have no {self.targets} targets; use targets='resting'")
        if self.configurations is not None:
            known = [c.name for c in target_configs(self.block, "all")]
            for name in self.configurations:
                if name not in known:
                    raise ValueError(
                        f"unknown target configuration '{name}' for {self.block} blocks{did_you_mean(name, known)}"
                    )

    def to_dict(self) -> dict[str, Any]:
        """The options as a JSON-able dict (the env kwargs)."""
        d = dataclasses.asdict(self)
        d["configurations"] = list(self.configurations) if self.configurations is not None else None
        d["residual_gate"] = list(self.residual_gate) if self.residual_gate is not None else None
        return d

    @property
    def uncertainty_model(self) -> Uncertainty:
        """``uncertainty`` parsed."""
        return Uncertainty.parse(self.uncertainty)

    @staticmethod
    def from_dict(d: Mapping[str, Any]) -> PlaceEnvConfig:
        """Parse env kwargs (e.g. a ``.env.json``); unknown keys raise ValueError."""
        names = {f.name for f in dataclasses.fields(PlaceEnvConfig)}
        bad = [k for k in d if k not in names]
        if bad:
            raise ValueError(f"unknown env option '{bad[0]}'{did_you_mean(bad[0], names)}")
        kw = dict(d)
        if isinstance(kw.get("uncertainty"), Mapping):
            kw["uncertainty"] = dict(kw["uncertainty"])
        if isinstance(kw.get("cost"), Mapping):
            kw["cost"] = CostParams(**kw["cost"])
        if kw.get("configurations") is not None:
            kw["configurations"] = tuple(kw["configurations"])
        if kw.get("residual_gate") is not None:
            kw["residual_gate"] = tuple(float(x) for x in kw["residual_gate"])
        return PlaceEnvConfig(**kw)


def env_kwargs_path(policy_zip: str | Path) -> Path:
    """Where a trained policy's env kwargs live: ``<stem>.env.json`` next to the policy.

    The stem drops ``.zip`` (an SB3 zip), ``.pt`` or ``.policy.json`` (the safe format).
    """
    z = Path(policy_zip)
    for suffix in (".zip", ".pt", ".policy.json"):
        if z.name.endswith(suffix) and len(z.name) > len(suffix):
            return z.with_name(z.name[: -len(suffix)] + ".env.json")
    return z.with_name(z.name + ".env.json")


def save_env_kwargs(policy_zip: str | Path, config: PlaceEnvConfig) -> Path:
    """Write ``config`` next to a policy zip (see :func:`env_kwargs_path`); returns the path."""
    path = env_kwargs_path(policy_zip)
    path.write_text(json.dumps(config.to_dict(), indent=2, sort_keys=True) + "\n")
    return path


def load_env_kwargs(policy_zip: str | Path) -> dict[str, Any] | None:
    """The env kwargs saved next to a policy zip, or ``None`` when there are none."""
    path = env_kwargs_path(policy_zip)
    if not path.is_file():
        return None
    return cast("dict[str, Any] | None", json.loads(path.read_text()))
