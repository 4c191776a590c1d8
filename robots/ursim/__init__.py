"""A UR controller emulator on loopback, for testing with the real ur_rtde client.

It serves the controller's RTDE (30004), script (30001/30002/30003) and
dashboard (29999) interfaces on a loopback address and simulates a UR10's
joint motion, so that ``rtde_control.RTDEControlInterface``,
``rtde_receive.RTDEReceiveInterface`` and ``rtde_io.RTDEIOInterface`` connect
to it unchanged.  It is not URSim: URScript is not interpreted (the
ur_rtde control script's command loop is emulated), there is no dynamics
and no safety system beyond the injected faults.  See ``README.md`` here.

Run it with ``python -m robots.ursim --host 127.0.0.1``.  ur_rtde's
constructors hold the GIL, so a process that creates ur_rtde interfaces
must run the emulator in another process: :class:`EmulatorProcess` does
that and offers the same fault and query API as
:class:`URControllerEmulator`.
"""

from robots.ursim.controller import (
    CommandRecord,
    ControllerCore,
    RobotMode,
    RuntimeState,
    SafetyMode,
)
from robots.ursim.emulator import DEFAULT_PORTS, DEFAULT_Q0, URControllerEmulator
from robots.ursim.remote import ControlClient, EmulatorProcess

#: Flags for ``RTDEControlInterface(host, frequency, flags)`` against the
#: emulator: upload the control script (the emulator runs its command loop)
#: and skip the remote-control check (the emulator always answers "true",
#: the flag only saves the round trip on PolyScope >= 5.6).
RECOMMENDED_CONTROL_FLAGS = 0x01 | 0x80  # FLAG_UPLOAD_SCRIPT | FLAG_DISABLE_REMOTE_CONTROL_CHECK

__all__ = [
    "CommandRecord",
    "ControlClient",
    "ControllerCore",
    "DEFAULT_PORTS",
    "DEFAULT_Q0",
    "EmulatorProcess",
    "RECOMMENDED_CONTROL_FLAGS",
    "RobotMode",
    "RuntimeState",
    "SafetyMode",
    "URControllerEmulator",
]
