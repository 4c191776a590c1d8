"""The gripper of a UR10 cell: the driver the robot config names, or a fake one for dry runs."""

from __future__ import annotations

from typing import TYPE_CHECKING

from robots.models import GRIPPERS, RH_P12_RN, GripperModel
from tamp.backends.grippers import (
    DynamixelSdkTransport,
    GripperDriver,
    PymodbusTransport,
    RHP12RNDriver,
    SchunkEGHDriver,
)
from tamp.backends.ur10_config import (  # re-exported (see __all__): the CLI imports them from here
    GRIPPER_DRIVERS,
    UR10Config,
)

if TYPE_CHECKING:  # a type only (the planning world is built on the scene, not on backends)
    pass
from tamp.errors import (
    TampError,
)


class FakeGripper(GripperDriver):
    """``driver: fake``: no gripper hardware -- commands are accepted and recorded, nothing moves.

    For runs without a gripper (the controller emulator, a dry run of the arm
    motions): arm motions only, the gripper is **not actuated**.  ``width()``
    reports the last commanded opening (closing gives 0: there is no finger
    to stop on a block).  The model is the RH-P12-RN, the gripper the
    planner plans with by default, so the TCP offset matches the plan.
    ``commands`` lists ``(width m, force N or None)`` in order.
    """

    name = "fake gripper (not actuated)"

    def __init__(self, model: GripperModel = RH_P12_RN):
        super().__init__(model, timeout=0.0)
        self._width = model.stroke
        self.commands: list[tuple[float, float | None]] = []

    def move(self, width: float, force: float | None = None, *, wait: bool = True) -> None:
        w, _ = self._clamp(width, force)
        self.commands.append((w, force))
        self._width = w

    def width(self) -> float:
        return self._width


def make_gripper_driver(config: UR10Config) -> GripperDriver | None:
    """The configured gripper driver on its real transport (None for ``driver: none``).

    ``driver: fake`` gives a :class:`FakeGripper` (nothing is actuated).
    """
    g = config.gripper
    if g.driver == "none":
        return None
    if g.driver == "fake":
        return FakeGripper()
    if g.driver == "schunk_egh":
        transport = PymodbusTransport(g.host or config.host, g.port, unit=g.unit, timeout=min(g.timeout, 2.0))
        return SchunkEGHDriver(transport, model=GRIPPERS["schunk_egh"], registers=g.registers, timeout=g.timeout)
    if g.driver == "rh_p12_rn":
        dxl = DynamixelSdkTransport(g.serial_port, baudrate=g.baudrate, dxl_id=g.dxl_id)
        return RHP12RNDriver(dxl, model=GRIPPERS["rh_p12_rn"], timeout=g.timeout)
    raise TampError(f"unknown gripper driver {g.driver!r}; known: {', '.join(GRIPPER_DRIVERS)}")  # pragma: no cover
