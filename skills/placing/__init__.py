"""Placing a held block (the paper's section III), split by concern.

==================  ==========================================================
module              what lives there
==================  ==========================================================
``task``            the task's constants: control rate, episode length, area,
                    success tolerances, simulation constants; held-out seeds
``cost``            the paper's cost terms (III-B) and their weights
``spaces``          the observation layout and the 6-D rotation encoding
``control``         the TCP Jacobian and Cartesian velocity resolution
``targets``         target configurations and grasps of the placing task
``config``          :class:`PlaceEnvConfig` and its JSON file next to a policy
``scripted``        the hand-written controller :class:`ScriptedPlacer`
``guarded``         :class:`GuardedPlacer`: guarded descent on the wrist force,
                    release latch, gains for one step of latency
``uncertainty``     :class:`Uncertainty`: what a real cell gets wrong (presets
                    ``none``, ``cell``, ``cell_camera``), drawn per episode
``env``             :class:`PlaceBlockEnv`, the gymnasium environment
``structure``       placing among placed blocks: support block, controller
                    options, residual gate, release opening
``policies``        loading placing policies (scripted, shipped TD3, a file)
``policy_file``     policy files as data only: actor weights + JSON, SB3 zips
                    read without unpickling, SHA-256 checks
``train``           training TD3 (``python -m skills.train_place``)
``evaluate``        held-out evaluation (``python -m skills.evaluate_place``)
``ship``            shipping a trained policy (``python -m skills.ship_policy``)
==================  ==========================================================

The names most users need are importable from here.
"""

from __future__ import annotations

from skills.placing.config import PlaceEnvConfig, env_kwargs_path, load_env_kwargs, save_env_kwargs
from skills.placing.control import tcp_jacobian, twist_to_joint_velocity
from skills.placing.cost import CostParams, bbox_sq_error, delta_log, phi_acc, phi_pose, phi_vel
from skills.placing.env import PlaceBlockEnv
from skills.placing.guarded import GuardedPlacer
from skills.placing.scripted import ScriptedPlacer
from skills.placing.spaces import OBS_LAYOUT, OBS_LAYOUT_WRENCH, ObsLayout, PlaceObs, layout_for, rot6, rot_from6
from skills.placing.task import (
    CONTROL_HZ,
    DT,
    MAX_STEPS,
    SUBSTEPS,
    SUCCESS_BASE_TOL,
    SUCCESS_POS_TOL,
    SUCCESS_ROT_TOL,
    TEST_SEED_START,
    held_out_seeds,
)
from skills.placing.uncertainty import PRESETS, Uncertainty, UncertaintyDraw

__all__ = [
    "CONTROL_HZ",
    "DT",
    "MAX_STEPS",
    "OBS_LAYOUT",
    "OBS_LAYOUT_WRENCH",
    "PRESETS",
    "SUBSTEPS",
    "SUCCESS_BASE_TOL",
    "SUCCESS_POS_TOL",
    "SUCCESS_ROT_TOL",
    "TEST_SEED_START",
    "CostParams",
    "GuardedPlacer",
    "ObsLayout",
    "PlaceBlockEnv",
    "PlaceEnvConfig",
    "PlaceObs",
    "ScriptedPlacer",
    "Uncertainty",
    "UncertaintyDraw",
    "bbox_sq_error",
    "delta_log",
    "env_kwargs_path",
    "held_out_seeds",
    "layout_for",
    "load_env_kwargs",
    "phi_acc",
    "phi_pose",
    "phi_vel",
    "rot6",
    "rot_from6",
    "save_env_kwargs",
    "tcp_jacobian",
    "twist_to_joint_velocity",
]  # fmt: skip
