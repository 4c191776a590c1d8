"""RTDE wire format: package framing, variable types and the variable tables.

Written from Universal Robots' public RTDE guide ("Real-Time Data Exchange
(RTDE) Guide") and checked against what the ur_rtde client sends and parses.

Every package is ``uint16 size`` (header included) + ``uint8 type`` +
payload, all big-endian (network order).  Package types used here:

=====  ===  =====================================================
char   int  meaning
=====  ===  =====================================================
``V``  86   request protocol version (payload ``uint16``; reply ``uint8`` accepted)
``v``  118  get controller version (reply 4 x ``uint32``: major, minor, bugfix, build)
``M``  77   text message
``O``  79   setup outputs (v2: ``double`` frequency + names; reply ``uint8`` id + types)
``I``  73   setup inputs (names; reply ``uint8`` id + types)
``S``  83   start data synchronisation (reply ``uint8`` success)
``P``  80   pause data synchronisation (reply ``uint8`` success)
``U``  85   data package (v2: ``uint8`` recipe id + packed values)
=====  ===  =====================================================

Variable types and their packed form: ``BOOL`` (1 byte), ``UINT8``,
``UINT32``, ``UINT64``, ``INT32``, ``DOUBLE``, ``VECTOR3D`` (3 doubles),
``VECTOR6D`` (6 doubles), ``VECTOR6INT32``, ``VECTOR6UINT32``.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

HEADER = struct.Struct(">HB")
HEADER_SIZE = HEADER.size  # 3 bytes

REQUEST_PROTOCOL_VERSION = ord("V")
GET_URCONTROL_VERSION = ord("v")
TEXT_MESSAGE = ord("M")
DATA_PACKAGE = ord("U")
CONTROL_PACKAGE_SETUP_OUTPUTS = ord("O")
CONTROL_PACKAGE_SETUP_INPUTS = ord("I")
CONTROL_PACKAGE_START = ord("S")
CONTROL_PACKAGE_PAUSE = ord("P")

SUPPORTED_PROTOCOL_VERSIONS = (1, 2)

# type name -> (struct code without byte order, number of elements)
TYPE_CODES: dict[str, tuple[str, int]] = {
    "BOOL": ("?", 1),
    "UINT8": ("B", 1),
    "UINT32": ("I", 1),
    "UINT64": ("Q", 1),
    "INT32": ("i", 1),
    "DOUBLE": ("d", 1),
    "VECTOR3D": ("3d", 3),
    "VECTOR6D": ("6d", 6),
    "VECTOR6INT32": ("6i", 6),
    "VECTOR6UINT32": ("6I", 6),
}


def _register_names(prefix: str, n: int, type_name: str) -> dict[str, str]:
    return {f"{prefix}{i}": type_name for i in range(n)}


#: Controller outputs a client can subscribe to (name -> RTDE type).
OUTPUT_TYPES: dict[str, str] = {
    "timestamp": "DOUBLE",
    "target_q": "VECTOR6D",
    "target_qd": "VECTOR6D",
    "target_qdd": "VECTOR6D",
    "target_current": "VECTOR6D",
    "target_moment": "VECTOR6D",
    "actual_q": "VECTOR6D",
    "actual_qd": "VECTOR6D",
    "actual_qdd": "VECTOR6D",
    "actual_current": "VECTOR6D",
    "actual_moment": "VECTOR6D",
    "joint_control_output": "VECTOR6D",
    "actual_TCP_pose": "VECTOR6D",
    "actual_TCP_speed": "VECTOR6D",
    "actual_TCP_force": "VECTOR6D",
    "target_TCP_pose": "VECTOR6D",
    "target_TCP_speed": "VECTOR6D",
    "actual_digital_input_bits": "UINT64",
    "joint_temperatures": "VECTOR6D",
    "actual_execution_time": "DOUBLE",
    "robot_mode": "INT32",
    "joint_mode": "VECTOR6INT32",
    "safety_mode": "INT32",
    "safety_status": "INT32",
    "actual_tool_accelerometer": "VECTOR3D",
    "speed_scaling": "DOUBLE",
    "target_speed_fraction": "DOUBLE",
    "actual_momentum": "DOUBLE",
    "actual_main_voltage": "DOUBLE",
    "actual_robot_voltage": "DOUBLE",
    "actual_robot_current": "DOUBLE",
    "actual_joint_voltage": "VECTOR6D",
    "actual_digital_output_bits": "UINT64",
    "runtime_state": "UINT32",
    "elbow_position": "VECTOR3D",
    "elbow_velocity": "VECTOR3D",
    "robot_status_bits": "UINT32",
    "safety_status_bits": "UINT32",
    "analog_io_types": "UINT32",
    "standard_analog_input0": "DOUBLE",
    "standard_analog_input1": "DOUBLE",
    "standard_analog_output0": "DOUBLE",
    "standard_analog_output1": "DOUBLE",
    "io_current": "DOUBLE",
    "euromap67_input_bits": "UINT32",
    "euromap67_output_bits": "UINT32",
    "euromap67_24V_voltage": "DOUBLE",
    "euromap67_24V_current": "DOUBLE",
    "tool_mode": "UINT32",
    "tool_analog_input_types": "UINT32",
    "tool_analog_input0": "DOUBLE",
    "tool_analog_input1": "DOUBLE",
    "tool_output_voltage": "INT32",
    "tool_output_current": "DOUBLE",
    "tool_temperature": "DOUBLE",
    "tool_output_mode": "UINT8",
    "tool_digital_output0_mode": "UINT8",
    "tool_digital_output1_mode": "UINT8",
    "tcp_force_scalar": "DOUBLE",
    "output_bit_registers0_to_31": "UINT32",
    "output_bit_registers32_to_63": "UINT32",
    "input_bit_registers0_to_31": "UINT32",
    "input_bit_registers32_to_63": "UINT32",
    "payload": "DOUBLE",
    "payload_cog": "VECTOR3D",
    "payload_inertia": "VECTOR6D",
    "script_control_line": "UINT32",
    "ft_raw_wrench": "VECTOR6D",
    "joint_position_deviation_ratio": "DOUBLE",
    "collision_detection_ratio": "DOUBLE",
    "actual_robot_energy_consumed": "DOUBLE",
    "actual_robot_braking_energy_dissipated": "DOUBLE",
}
OUTPUT_TYPES.update(_register_names("output_int_register_", 48, "INT32"))
OUTPUT_TYPES.update(_register_names("output_double_register_", 48, "DOUBLE"))
OUTPUT_TYPES.update(_register_names("input_int_register_", 48, "INT32"))
OUTPUT_TYPES.update(_register_names("input_double_register_", 48, "DOUBLE"))
OUTPUT_TYPES.update({f"output_bit_register_{i}": "BOOL" for i in range(64, 128)})
OUTPUT_TYPES.update({f"input_bit_register_{i}": "BOOL" for i in range(64, 128)})

#: Controller inputs a client can write (name -> RTDE type).
INPUT_TYPES: dict[str, str] = {
    "speed_slider_mask": "UINT32",
    "speed_slider_fraction": "DOUBLE",
    "standard_digital_output_mask": "UINT8",
    "standard_digital_output": "UINT8",
    "configurable_digital_output_mask": "UINT8",
    "configurable_digital_output": "UINT8",
    "tool_digital_output_mask": "UINT8",
    "tool_digital_output": "UINT8",
    "standard_analog_output_mask": "UINT8",
    "standard_analog_output_type": "UINT8",
    "standard_analog_output_0": "DOUBLE",
    "standard_analog_output_1": "DOUBLE",
    "input_bit_registers0_to_31": "UINT32",
    "input_bit_registers32_to_63": "UINT32",
    "external_force_torque": "VECTOR6D",
}
INPUT_TYPES.update(_register_names("input_int_register_", 48, "INT32"))
INPUT_TYPES.update(_register_names("input_double_register_", 48, "DOUBLE"))
INPUT_TYPES.update({f"input_bit_register_{i}": "BOOL" for i in range(64, 128)})


def pack_package(ptype: int, payload: bytes = b"") -> bytes:
    """Frame ``payload`` as one RTDE package of type ``ptype``."""
    size = HEADER_SIZE + len(payload)
    if size > 0xFFFF:
        raise ValueError(f"RTDE package too large: {size} bytes")
    return HEADER.pack(size, ptype) + payload


def split_packages(buf: bytearray) -> list[tuple[int, bytes]]:
    """Remove and return every complete package at the front of ``buf``.

    Raises ``ValueError`` on a header whose size is smaller than the header
    itself (the stream cannot be resynchronised after that).
    """
    out: list[tuple[int, bytes]] = []
    while len(buf) >= HEADER_SIZE:
        size, ptype = HEADER.unpack_from(buf, 0)
        if size < HEADER_SIZE:
            raise ValueError(f"malformed RTDE header (size {size})")
        if len(buf) < size:
            break
        out.append((ptype, bytes(buf[HEADER_SIZE:size])))
        del buf[:size]
    return out


def parse_names(payload: bytes) -> list[str]:
    """Comma-separated variable names (a trailing comma is allowed)."""
    text = payload.decode("utf-8", errors="replace")
    return [n.strip() for n in text.split(",") if n.strip()]


@dataclass
class Recipe:
    """An output or input recipe: variable names, their types and a codec.

    ``valid`` is false where any name was ``NOT_FOUND`` or ``IN_USE``; such a
    recipe gets id 0 in the reply, as on the controller.
    """

    recipe_id: int
    names: list[str]
    types: list[str]
    frequency: float = 0.0  # Hz, outputs only
    next_send: float = 0.0  # controller time (s) of the next data package
    fmt: struct.Struct = field(init=False)
    sizes: list[int] = field(init=False)

    def __post_init__(self) -> None:
        codes = []
        sizes = []
        for t in self.types:
            code, n = TYPE_CODES.get(t, ("", 0))
            codes.append(code)
            sizes.append(struct.calcsize(">" + code) if code else 0)
        self.fmt = struct.Struct(">" + "".join(codes))
        self.sizes = sizes

    @property
    def valid(self) -> bool:
        return all(t in TYPE_CODES for t in self.types)

    def pack(self, values: Sequence[Any]) -> bytes:
        """Pack one value per variable (vectors as sequences)."""
        flat: list[Any] = []
        for t, v in zip(self.types, values, strict=False):
            n = TYPE_CODES[t][1]
            if n == 1:
                flat.append(v)
            else:
                flat.extend(v)
        return self.fmt.pack(*flat)

    def unpack(self, data: bytes) -> tuple[dict[str, Any], bool]:
        """Decode ``data``; returns (values by name, complete?).

        A short package is decoded as far as its complete fields go (the
        rest is left unset), so that a client which packs fewer values than
        its recipe declares still gets those values applied.
        """
        out: dict[str, Any] = {}
        off = 0
        for name, t, size in zip(self.names, self.types, self.sizes, strict=False):
            if off + size > len(data):
                return out, False
            code, n = TYPE_CODES[t]
            vals = struct.unpack_from(">" + code, data, off)
            out[name] = vals[0] if n == 1 else list(vals)
            off += size
        return out, True


def text_message_payload(message: str, source: str = "URControl", level: int = 1) -> bytes:
    """Payload of a v2 text message ('M'): length-prefixed message and source, level.

    ``level``: 0 exception, 1 error, 2 warning, 3 info.
    """
    m = message.encode()[:255]
    s = source.encode()[:255]
    return bytes([len(m)]) + m + bytes([len(s)]) + s + bytes([level & 0xFF])
