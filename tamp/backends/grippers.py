"""Drivers for the real grippers behind one small interface.

:class:`GripperDriver` is what :class:`tamp.backends.ur10.UR10Backend` talks
to: ``move(width, force)``, ``open()``, ``close(force)`` (grip) and
``width()``.  Widths are the distance between the finger pads in metres
(0 = closed, ``model.stroke`` = fully open); forces are newtons.

Each driver sits on an injectable *transport*, so tests run against a fake
and only the real transport imports the vendor client library:

- :class:`SchunkEGHDriver` -- the paper's gripper.  In the paper's cell a
  Schunk server on the UR control box talks Modbus to the gripper; we reach
  it as Modbus TCP through :class:`PymodbusTransport` (``pymodbus``, imported
  only when the transport is created).  The register layout of that server is
  not published; :class:`SchunkRegisterMap` is **our assumption**, and every
  address can be overridden in the robot config (``gripper.registers``).
- :class:`RHP12RNDriver` -- ROBOTIS RH-P12-RN, Dynamixel protocol 2.0 through
  :class:`DynamixelSdkTransport` (``dynamixel_sdk``, imported only when the
  transport is created).  Addresses from the ROBOTIS e-manual's RH-P12-RN
  control table (:class:`DynamixelControlTable`).

Errors: a transport that cannot reach its device raises
:class:`tamp.errors.ConnectionFailed`; a device fault, a refused command or a
motion that does not finish in time raises :class:`tamp.errors.BackendError`.
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

from robots.models import RH_P12_RN, SCHUNK_EGH, GripperModel
from tamp.errors import BackendError, ConnectionFailed, TampError


class GripperDriver(ABC):
    """A parallel gripper: finger opening in metres, grip force in newtons."""

    name: str = "gripper"

    def __init__(self, model: GripperModel, *, timeout: float = 5.0, poll: float = 0.01):
        self.model = model
        self.timeout = float(timeout)  # s, per motion
        self.poll = float(poll)  # s between status reads while waiting

    @abstractmethod
    def move(self, width: float, force: float | None = None, *, wait: bool = True) -> None:
        """Move the fingers to ``width`` (m, clamped to [0, stroke]) pressing at most ``force`` (N).

        ``force`` None means the gripper's full ``model.grip_force``.  With
        ``wait`` the call returns once the fingers stopped: at the width, or
        on a part (a grip).  Raises BackendError on a fault or a timeout.
        """

    @abstractmethod
    def width(self) -> float:
        """Measured distance between the finger pads (m)."""

    def open(self, *, wait: bool = True) -> None:
        """Open fully."""
        self.move(self.model.stroke, wait=wait)

    def close(self, force: float | None = None, *, wait: bool = True) -> None:
        """Close until the fingers meet or grip a part, pressing at most ``force`` (N)."""
        self.move(0.0, force, wait=wait)

    def disconnect(self) -> None:  # noqa: B027 - optional hook: a driver with no transport keeps this no-op
        """Release the transport; idempotent."""

    # -- helpers ---------------------------------------------------------------
    def _clamp(self, width: float, force: float | None) -> tuple[float, float]:
        w = min(max(float(width), 0.0), self.model.stroke)
        f = self.model.grip_force if force is None else float(force)
        if not 0.0 < f <= self.model.grip_force + 1e-9:
            raise BackendError(f"{self.name}: grip force {f:.1f} N is outside (0, {self.model.grip_force:.1f}] N")
        return w, f

    def _wait(self, done: Callable[[], bool], what: str) -> None:
        deadline = time.monotonic() + self.timeout
        while not done():
            if time.monotonic() > deadline:
                raise BackendError(f"{self.name}: {what} did not finish within {self.timeout:g} s")
            time.sleep(self.poll)


# =============================================================================
# Schunk EGH over Modbus
# =============================================================================


class RegisterTransport(Protocol):
    """Modbus holding registers of one device (16-bit unsigned values)."""

    def read_registers(self, address: int, count: int) -> list[int]: ...

    def write_registers(self, address: int, values: Sequence[int]) -> None: ...

    def close(self) -> None: ...


@dataclass(frozen=True)
class SchunkRegisterMap:
    """Holding-register layout assumed for the Schunk server (our assumption, see module doc).

    32-bit values take two registers, high word first.  Positions are in
    micrometres of finger-pad opening, force in percent of the gripper's
    maximum grip force.  ``status`` bits: ``bit_ready`` (referenced, no
    fault), ``bit_done`` (motion finished at the target), ``bit_gripped``
    (stopped on a part), ``bit_fault``; ``error`` holds the fault code.
    Writing ``cmd_move`` to ``control`` starts a move to ``target_position``
    with ``force``; ``cmd_acknowledge`` clears a fault.
    """

    status: int = 0
    actual_position: int = 1  # 2 registers
    error: int = 3
    control: int = 16
    target_position: int = 17  # 2 registers
    force: int = 19
    cmd_move: int = 1
    cmd_acknowledge: int = 2
    bit_ready: int = 0
    bit_done: int = 1
    bit_gripped: int = 2
    bit_fault: int = 3


class PymodbusTransport:
    """Modbus TCP to ``host:port`` (unit ``unit``) with ``pymodbus``, imported here."""

    def __init__(self, host: str, port: int = 502, *, unit: int = 1, timeout: float = 2.0):
        try:
            from pymodbus.client import ModbusTcpClient
            from pymodbus.exceptions import ModbusException
        except ImportError:
            raise TampError(
                "the Schunk EGH driver needs pymodbus: pip install 'pymodbus>=3.5' "
                "(or choose another gripper driver with --gripper-driver / TAMP_GRIPPER)"
            ) from None
        self.where = f"{host}:{port}"
        self.unit = unit
        self._modbus_error = ModbusException
        self._client = ModbusTcpClient(host, port=port, timeout=timeout)
        if not self._client.connect():
            raise ConnectionFailed(
                f"cannot reach the Schunk gripper server at {self.where} (Modbus TCP) -- check that the "
                "Schunk server runs on the control box and gripper.host/gripper.port in the robot config"
            )

    def _request(self, method: str, address: int, *args: Any, **kwargs: Any) -> Any:
        fn = getattr(self._client, method)
        try:
            try:  # pymodbus >= 3.10 names the unit ``device_id``, older 3.x ``slave``
                rr = fn(address, *args, device_id=self.unit, **kwargs)
            except TypeError:
                rr = fn(address, *args, slave=self.unit, **kwargs)
        except (OSError, self._modbus_error) as exc:
            raise ConnectionFailed(f"lost the Schunk gripper server at {self.where}: {exc}") from None
        if rr.isError():
            raise BackendError(f"the Schunk gripper server at {self.where} refused {method}({address}): {rr}")
        return rr

    def read_registers(self, address: int, count: int) -> list[int]:
        return list(self._request("read_holding_registers", address, count=count).registers)

    def write_registers(self, address: int, values: Sequence[int]) -> None:
        self._request("write_registers", address, [int(v) for v in values])

    def close(self) -> None:
        self._client.close()


def _u32(hi: int, lo: int) -> int:
    return ((int(hi) & 0xFFFF) << 16) | (int(lo) & 0xFFFF)


def _words(value: int) -> list[int]:
    value = int(value) & 0xFFFFFFFF
    return [value >> 16, value & 0xFFFF]


class SchunkEGHDriver(GripperDriver):
    """Schunk EGH through the Modbus registers of the Schunk server (see :class:`SchunkRegisterMap`)."""

    name = "schunk_egh"

    def __init__(
        self,
        transport: RegisterTransport,
        *,
        model: GripperModel = SCHUNK_EGH,
        registers: SchunkRegisterMap = SchunkRegisterMap(),
        timeout: float = 5.0,
        poll: float = 0.01,
    ):
        super().__init__(model, timeout=timeout, poll=poll)
        self.transport = transport
        self.reg = registers
        status = self._status()
        if status & (1 << self.reg.bit_fault):
            self.transport.write_registers(self.reg.control, [self.reg.cmd_acknowledge])
            status = self._status()
        self._raise_on_fault(status)

    def _status(self) -> int:
        return int(self.transport.read_registers(self.reg.status, 1)[0])

    def _raise_on_fault(self, status: int) -> None:
        if status & (1 << self.reg.bit_fault):
            code = int(self.transport.read_registers(self.reg.error, 1)[0])
            raise BackendError(
                f"{self.name}: the gripper reports fault code {code:#06x}; acknowledge it on the pendant"
            )
        if not status & (1 << self.reg.bit_ready):
            raise BackendError(f"{self.name}: the gripper is not ready (not referenced?); reference it on the pendant")

    def width(self) -> float:
        hi, lo = self.transport.read_registers(self.reg.actual_position, 2)
        return _u32(hi, lo) * 1e-6

    def move(self, width: float, force: float | None = None, *, wait: bool = True) -> None:
        w, f = self._clamp(width, force)
        percent = max(1, min(100, round(100.0 * f / self.model.grip_force)))
        self.transport.write_registers(self.reg.target_position, _words(round(w * 1e6)))
        self.transport.write_registers(self.reg.force, [percent])
        self.transport.write_registers(self.reg.control, [self.reg.cmd_move])
        if wait:
            finished = (1 << self.reg.bit_done) | (1 << self.reg.bit_gripped)

            def done() -> bool:
                s = self._status()
                self._raise_on_fault(s)
                return bool(s & finished)

            self._wait(done, f"move to {w * 1000:.1f} mm")

    def disconnect(self) -> None:
        self.transport.close()


# =============================================================================
# ROBOTIS RH-P12-RN over Dynamixel protocol 2.0
# =============================================================================


class DynamixelTransport(Protocol):
    """Control-table access of one Dynamixel device (values are unsigned, ``size`` 1, 2 or 4 bytes)."""

    def read(self, address: int, size: int) -> int: ...

    def write(self, address: int, size: int, value: int) -> None: ...

    def close(self) -> None: ...


@dataclass(frozen=True)
class DynamixelControlTable:
    """RH-P12-RN control table (ROBOTIS e-manual, protocol 2.0): (address, size in bytes).

    Positions are ticks from ``position_open`` (0, fully open) to
    ``position_closed`` (1150, fully closed); currents are mA, at most
    ``current_max``.  Operating mode 5 is current-based position control:
    the fingers stop on a part, pressing with the goal current.
    """

    operating_mode: tuple[int, int] = (11, 1)
    torque_enable: tuple[int, int] = (562, 1)
    goal_position: tuple[int, int] = (596, 4)
    goal_current: tuple[int, int] = (604, 2)
    moving: tuple[int, int] = (610, 1)
    present_position: tuple[int, int] = (611, 4)
    hardware_error: tuple[int, int] = (892, 1)
    mode_current_position: int = 5
    position_open: int = 0
    position_closed: int = 1150
    current_max: int = 820


class DynamixelSdkTransport:
    """Dynamixel protocol 2.0 on a serial port with ROBOTIS' ``dynamixel_sdk``, imported here."""

    def __init__(self, port: str = "/dev/ttyUSB0", *, baudrate: int = 57600, dxl_id: int = 1):
        try:
            import dynamixel_sdk as sdk
        except ImportError:
            raise TampError(
                "the RH-P12-RN driver needs ROBOTIS' Dynamixel SDK: pip install dynamixel-sdk "
                "(or choose another gripper driver with --gripper-driver / TAMP_GRIPPER)"
            ) from None
        self._sdk = sdk
        self.where = f"Dynamixel id {dxl_id} on {port} at {baudrate} baud"
        self.id = dxl_id
        self._port = sdk.PortHandler(port)
        self._packet = sdk.PacketHandler(2.0)
        try:
            opened = self._port.openPort() and self._port.setBaudRate(baudrate)
        except Exception as exc:  # noqa: BLE001 - the SDK raises serial.SerialException (pyserial), not ours
            opened = False
            why = f": {exc}"
        else:
            why = ""
        if not opened:
            raise ConnectionFailed(
                f"cannot open the RH-P12-RN gripper, {self.where}{why} -- check the USB-RS485 adapter "
                "and gripper.serial_port / gripper.baudrate in the robot config"
            )

    def _check(self, comm: int, err: int, what: str) -> None:
        if comm != self._sdk.COMM_SUCCESS:
            raise ConnectionFailed(f"RH-P12-RN ({self.where}): {what}: {self._packet.getTxRxResult(comm)}")
        if err:
            raise BackendError(f"RH-P12-RN ({self.where}): {what}: {self._packet.getRxPacketError(err)}")

    def read(self, address: int, size: int) -> int:
        fn = {1: self._packet.read1ByteTxRx, 2: self._packet.read2ByteTxRx, 4: self._packet.read4ByteTxRx}[size]
        value, comm, err = fn(self._port, self.id, address)
        self._check(comm, err, f"read of address {address}")
        return int(value)

    def write(self, address: int, size: int, value: int) -> None:
        fn = {1: self._packet.write1ByteTxRx, 2: self._packet.write2ByteTxRx, 4: self._packet.write4ByteTxRx}[size]
        comm, err = fn(self._port, self.id, address, int(value))
        self._check(comm, err, f"write of address {address}")

    def close(self) -> None:
        self._port.closePort()


class RHP12RNDriver(GripperDriver):
    """ROBOTIS RH-P12-RN in current-based position control (see :class:`DynamixelControlTable`).

    The opening is taken as linear in the motor position; the grip force as
    linear in the goal current (``model.grip_force`` at ``current_max``).
    """

    name = "rh_p12_rn"

    def __init__(
        self,
        transport: DynamixelTransport,
        *,
        model: GripperModel = RH_P12_RN,
        table: DynamixelControlTable = DynamixelControlTable(),
        timeout: float = 5.0,
        poll: float = 0.01,
        tolerance: int = 10,
    ):
        super().__init__(model, timeout=timeout, poll=poll)
        self.transport = transport
        self.table = table
        self.tolerance = tolerance  # ticks
        self._check_hardware()
        self._write(table.torque_enable, 0)  # the operating mode can only change with torque off
        self._write(table.operating_mode, table.mode_current_position)
        self._write(table.torque_enable, 1)

    def _write(self, field: tuple[int, int], value: int) -> None:
        self.transport.write(field[0], field[1], value)

    def _read(self, field: tuple[int, int]) -> int:
        return self.transport.read(field[0], field[1])

    def _check_hardware(self) -> None:
        err = self._read(self.table.hardware_error)
        if err:
            raise BackendError(
                f"{self.name}: hardware error status {err:#04x} (see the RH-P12-RN e-manual); power-cycle the gripper"
            )

    def _ticks(self, width: float) -> int:
        t = self.table
        frac = 1.0 - width / self.model.stroke
        return round(t.position_open + frac * (t.position_closed - t.position_open))

    def width(self) -> float:
        t = self.table
        raw = self._read(t.present_position)
        ticks = raw - (1 << 32) if raw >= 1 << 31 else raw  # signed 32-bit
        frac = (ticks - t.position_open) / (t.position_closed - t.position_open)
        return min(max((1.0 - frac) * self.model.stroke, 0.0), self.model.stroke)

    def move(self, width: float, force: float | None = None, *, wait: bool = True) -> None:
        w, f = self._clamp(width, force)
        goal = self._ticks(w)
        current = max(1, min(self.table.current_max, round(self.table.current_max * f / self.model.grip_force)))
        self._write(self.table.goal_current, current)
        self._write(self.table.goal_position, goal)
        if wait:
            started = time.monotonic()

            def done() -> bool:
                self._check_hardware()
                raw = self._read(self.table.present_position)
                at = raw - (1 << 32) if raw >= 1 << 31 else raw
                if abs(at - goal) <= self.tolerance:
                    return True
                # Stopped on a part: not moving any more, once it had time to start.
                return time.monotonic() - started > 0.1 and self._read(self.table.moving) == 0

            self._wait(done, f"move to {w * 1000:.1f} mm")

    def disconnect(self) -> None:
        self.transport.close()
