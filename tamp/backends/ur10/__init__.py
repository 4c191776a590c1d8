"""The real UR10 backend, on ur_rtde.

==================  =========================================================
module              what lives there
==================  =========================================================
``backend``         :class:`UR10Backend`: validation, servoJ streaming, faults
``connection``      reaching the controller: probe, RTDE interfaces, slider, bounded calls
``gripper``         the cell's gripper driver, or :class:`FakeGripper`
``preview``         showing a trajectory before it is sent (:class:`SimPreview`)
``__main__``        ``python -m tamp.backends.ur10``: a connection check
==================  =========================================================

The names below are importable from here; the robot config
(:mod:`tamp.backends.ur10_config`) is re-exported for the CLI.
"""

from __future__ import annotations

from tamp.backends.ur10.backend import UR10Backend, open_ur10_backend
from tamp.backends.ur10.connection import (
    RtdeInterfaces,
    connect_rtde,
    pose_vector_to_matrix,
    probe_controller,
    set_speed_slider,
)
from tamp.backends.ur10.gripper import FakeGripper, make_gripper_driver
from tamp.backends.ur10.preview import SimPreview
from tamp.backends.ur10_config import (
    DEFAULT_HOST,
    ENV_CONFIG,
    ENV_GRIPPER,
    ENV_HOST,
    ENV_SPEED,
    GRIPPER_DRIVERS,
    GripperConfig,
    UR10Config,
    add_ur10_arguments,
    default_config_path,
    load_ur10_config,
    ur10_config_from_args,
)

__all__ = [
    "DEFAULT_HOST", "ENV_CONFIG", "ENV_GRIPPER", "ENV_HOST", "ENV_SPEED", "GRIPPER_DRIVERS", "FakeGripper",
    "GripperConfig", "RtdeInterfaces", "SimPreview", "UR10Backend", "UR10Config", "add_ur10_arguments",
    "connect_rtde", "default_config_path", "load_ur10_config", "make_gripper_driver", "open_ur10_backend",
    "pose_vector_to_matrix", "probe_controller", "set_speed_slider", "ur10_config_from_args",
]  # fmt: skip
