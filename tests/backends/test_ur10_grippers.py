"""Gripper drivers against fake transports, and through the UR10 backend's gripper calls."""

from __future__ import annotations

import builtins

import pytest

from robots.models import RH_P12_RN, SCHUNK_EGH
from tamp.backends.grippers import (
    DynamixelControlTable,
    DynamixelSdkTransport,
    PymodbusTransport,
    RHP12RNDriver,
    SchunkEGHDriver,
    SchunkRegisterMap,
)
from tamp.errors import BackendError, TampError

REG = SchunkRegisterMap()


class FakeSchunkServer:
    """Holding registers of the Schunk server, with fingers that move a little per status read."""

    def __init__(self, *, width=0.08, part_width: float | None = None, fault=False, step=0.01):
        self.width = width
        self.part = part_width
        self.step = step
        self.regs = {a: 0 for a in range(64)}
        self.fault = fault
        self.target = width
        self.force_percent = None
        self.writes: list[tuple[int, list[int]]] = []
        self.closed = False
        self.gripped = False

    def _sync(self):
        um = round(self.width * 1e6)
        self.regs[REG.actual_position], self.regs[REG.actual_position + 1] = um >> 16, um & 0xFFFF
        done = abs(self.width - self.target) < 1e-9
        self.regs[REG.status] = (
            (1 << REG.bit_ready)
            | (done << REG.bit_done)
            | (self.gripped << REG.bit_gripped)
            | (self.fault << REG.bit_fault)
        )
        self.regs[REG.error] = 0x0042 if self.fault else 0

    def read_registers(self, address, count):
        if address == REG.status and not self.gripped:  # fingers advance between polls
            d = self.target - self.width
            nxt = self.width + max(-self.step, min(self.step, d))
            if self.part is not None and d < 0 and nxt <= self.part:
                nxt, self.gripped = self.part, True
            self.width = nxt
        self._sync()
        return [self.regs[a] for a in range(address, address + count)]

    def write_registers(self, address, values):
        self.writes.append((address, list(values)))
        for i, v in enumerate(values):
            self.regs[address + i] = v
        if address == REG.control and values[0] == REG.cmd_move:
            self.target = ((self.regs[REG.target_position] << 16) | self.regs[REG.target_position + 1]) * 1e-6
            self.force_percent = self.regs[REG.force]
            self.gripped = False
        if address == REG.control and values[0] == REG.cmd_acknowledge:
            self.fault = False

    def close(self):
        self.closed = True


def test_schunk_moves_to_a_width_in_micrometres_and_waits():
    dev = FakeSchunkServer()
    g = SchunkEGHDriver(dev, poll=0.0)
    g.move(0.05, 50.0)
    assert (dev.regs[REG.target_position] << 16 | dev.regs[REG.target_position + 1]) == 50_000
    assert dev.force_percent == 50  # 50 N of the EGH's 100 N
    assert g.width() == pytest.approx(0.05)
    g.open()
    assert g.width() == pytest.approx(SCHUNK_EGH.stroke)


def test_schunk_close_stops_on_the_part():
    dev = FakeSchunkServer(part_width=0.031)
    g = SchunkEGHDriver(dev, poll=0.0)
    g.close(30.0)
    assert dev.gripped and g.width() == pytest.approx(0.031)


def test_schunk_acknowledges_an_old_fault_then_reports_a_new_one():
    dev = FakeSchunkServer(fault=True)
    g = SchunkEGHDriver(dev, poll=0.0)  # acknowledged at start
    assert (REG.control, [REG.cmd_acknowledge]) in dev.writes
    dev.fault = True
    with pytest.raises(BackendError, match=r"schunk_egh: the gripper reports fault code 0x0042"):
        g.move(0.02)


def test_schunk_force_and_timeout_errors():
    dev = FakeSchunkServer(step=1e-5)
    g = SchunkEGHDriver(dev, poll=0.0, timeout=0.05)
    with pytest.raises(BackendError, match=r"grip force 150.0 N is outside \(0, 100.0\] N"):
        g.move(0.02, 150.0)
    with pytest.raises(BackendError, match=r"move to 10.0 mm did not finish within 0.05 s"):
        g.move(0.01)
    g.move(0.0, wait=False)  # no wait: returns at once


class FakeDynamixel:
    """RH-P12-RN control table; the motor reaches its goal (or a part) a bit per read."""

    T = DynamixelControlTable()

    def __init__(self, *, part_ticks: int | None = None, hw_error=0):
        self.mem = {self.T.present_position[0]: 0, self.T.hardware_error[0]: hw_error, self.T.moving[0]: 0}
        self.part = part_ticks
        self.writes: list[tuple[int, int, int]] = []
        self.closed = False

    def read(self, address, size):
        if address == self.T.present_position[0]:
            goal = self.mem.get(self.T.goal_position[0], self.mem[address])
            pos = self.mem[address]
            step = max(-200, min(200, goal - pos))
            nxt = pos + step
            if self.part is not None and nxt >= self.part and goal > self.part:
                nxt = self.part
                self.mem[self.T.moving[0]] = 0
            else:
                self.mem[self.T.moving[0]] = int(step != 0)
            self.mem[address] = nxt
        return self.mem.get(address, 0)

    def write(self, address, size, value):
        self.writes.append((address, size, value))
        self.mem[address] = value

    def close(self):
        self.closed = True


def test_rh_p12_rn_sets_current_based_position_mode_with_torque_off_first():
    dev = FakeDynamixel()
    RHP12RNDriver(dev, poll=0.0)
    T = FakeDynamixel.T
    assert dev.writes == [(562, 1, 0), (T.operating_mode[0], 1, 5), (562, 1, 1)]


def test_rh_p12_rn_moves_in_ticks_and_limits_current():
    dev = FakeDynamixel()
    g = RHP12RNDriver(dev, poll=0.0)
    g.close(85.0)  # half the 170 N -> half the 820 mA
    assert (604, 2, 410) in dev.writes and (596, 4, 1150) in dev.writes
    assert g.width() == pytest.approx(0.0)
    g.move(RH_P12_RN.stroke / 2)
    assert dev.mem[596] == 575 and g.width() == pytest.approx(RH_P12_RN.stroke / 2)
    g.open()
    assert g.width() == pytest.approx(RH_P12_RN.stroke)


def test_rh_p12_rn_close_stops_on_a_part():
    dev = FakeDynamixel(part_ticks=700)
    g = RHP12RNDriver(dev, poll=0.0)
    g.close(40.0)
    assert dev.mem[611] == 700
    assert g.width() == pytest.approx(RH_P12_RN.stroke * (1 - 700 / 1150))


def test_rh_p12_rn_hardware_error():
    with pytest.raises(BackendError, match=r"rh_p12_rn: hardware error status 0x04"):
        RHP12RNDriver(FakeDynamixel(hw_error=4), poll=0.0)


@pytest.mark.parametrize(
    "make, module, hint",
    [
        (lambda: PymodbusTransport("127.0.0.1"), "pymodbus", r"needs pymodbus: pip install 'pymodbus>=3.5'"),
        (
            lambda: DynamixelSdkTransport("/dev/null"),
            "dynamixel_sdk",
            r"needs ROBOTIS' Dynamixel SDK: pip install dynamixel-sdk",
        ),
    ],
)
def test_vendor_libraries_are_imported_only_when_used_with_an_install_hint(monkeypatch, make, module, hint):
    real_import = builtins.__import__

    def no_vendor(name, *args, **kwargs):
        if name == module or name.startswith(module + "."):
            raise ImportError(f"No module named {name!r}")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_vendor)
    with pytest.raises(TampError, match=hint):
        make()


def test_the_backend_drives_the_gripper_through_its_driver():
    from tests.backends.test_ur10 import fake_backend

    dev = FakeSchunkServer()
    b, _c, r = fake_backend(gripper_driver=SchunkEGHDriver(dev, poll=0.0))
    b.close_gripper(force=20.0)
    assert b.gripper_width() == pytest.approx(0.0) and dev.force_percent == 20
    b.set_gripper(0.04)
    assert b.gripper_width() == pytest.approx(0.04)
    b.open_gripper()
    assert b.gripper_width() == pytest.approx(SCHUNK_EGH.stroke)
    r.pstop = True
    from tamp.errors import RobotStopped

    with pytest.raises(RobotStopped, match="protective stop during a gripper command"):
        b.set_gripper(0.01)
    b.close()
    assert dev.closed
