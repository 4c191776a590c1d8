"""The emulator's contact model: a stiff spring where the tool would pass into a surface.

The emulated arm is stiffly position-controlled: it follows its commands
whatever it touches (as a UR10 does, up to its protective-stop limits, which
are not modelled).  What contact adds is a *reading*: where the tool box (the
TCP and what the gripper holds) overlaps a contact surface, the surface
pushes back with a linear spring, ``CONTACT_STIFFNESS * penetration``,
straight up (+z of the base frame).  A guarded motion must therefore stop
before the spring force passes its limit; nothing here stops it.

Geometry is plain data (this package knows no planning world):

- a **contact surface** is an axis-aligned box in the base frame,
  ``{"min": [x, y, z], "max": [x, y, z], "name": str}`` (m), e.g. the place
  table's top slab or a placed block; only its top face pushes (penetration
  is measured down from ``max[2]``), and only while the tool box's bottom is
  between the box's bottom and top;
- ``surface_offset`` (m) shifts every surface up (+) or down (-): the real
  table 3 mm higher than the planning world believes is ``+0.003``;
- the **tool box** is an axis-aligned box given as offsets (m) from the TCP
  position along the base axes, ``{"min": [dx, dy, dz], "max": [...]}``
  (a held block below a TCP that points down: ``dz`` negative); its
  orientation does not follow the TCP (a down-pointing tool is assumed);
  the default is the TCP point alone;
- ``held_mass`` (kg) adds the held payload's weight, ``-held_mass * g`` in z,
  to the reading (a sensor whose payload setting does not include it).

The reading (``actual_TCP_force``) is the external wrench on the tool at the
TCP, base frame, ``[Fx, Fy, Fz, Tx, Ty, Tz]`` (N, N m; torques about the TCP
from a contact force applied at the centre of the overlap on the surface's
top face), minus the bias taken by ``zero_ftsensor()``.
Units: metres, newtons, kilograms.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np

CONTACT_STIFFNESS = 30_000.0
"""Spring constant of every contact surface (N/m: 30 N/mm, a stiff arm pressing on wood/PLA blocks)."""

GRAVITY = 9.81
"""m/s^2."""


def _vec3(v: Any, what: str) -> np.ndarray:
    a = np.asarray(v, dtype=float).reshape(-1)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{what} must be 3 finite numbers, got {v!r}")
    return a


class ContactModel:
    """Contact surfaces, the tool box, the spring and the sensor bias (see the module doc)."""

    def __init__(self, stiffness: float = CONTACT_STIFFNESS) -> None:
        self.stiffness = float(stiffness)
        self.surfaces: list[tuple[np.ndarray, np.ndarray, str]] = []
        self.surface_offset = 0.0
        self.tool_min = np.zeros(3)
        self.tool_max = np.zeros(3)
        self.held_mass = 0.0
        self.bias = np.zeros(6)
        self.external = np.zeros(6)  # external wrench at the TCP now (contact + weight), base frame
        self.contact_force = 0.0  # spring force now (N, >= 0)
        self.penetration = 0.0  # deepest penetration now (m)
        self.peak_force = 0.0  # largest spring force since the last reset_peak (N)

    # -- setup -----------------------------------------------------------------
    def set_surfaces(self, surfaces: Iterable[Mapping[str, Any]], offset: float | None = None) -> None:
        """Replace the contact surfaces (dicts with ``min``, ``max``, optional ``name``); ``offset`` (m) too."""
        out = []
        for k, s in enumerate(surfaces):
            lo, hi = _vec3(s["min"], f"surface {k} min"), _vec3(s["max"], f"surface {k} max")
            if np.any(hi < lo):
                raise ValueError(f"surface {k}: max {hi.tolist()} below min {lo.tolist()}")
            out.append((lo, hi, str(s.get("name", f"surface{k}"))))
        self.surfaces = out
        if offset is not None:
            self.set_offset(offset)

    def set_offset(self, offset: float) -> None:
        """Shift every surface by ``offset`` m in z (+: the real surface is higher than given)."""
        off = float(offset)
        if not np.isfinite(off):
            raise ValueError(f"surface offset must be finite, got {offset!r}")
        self.surface_offset = off

    def set_tool(
        self,
        box_min: Sequence[float] | None = None,
        box_max: Sequence[float] | None = None,
        held_mass: float | None = None,
    ) -> None:
        """Set the tool box (offsets from the TCP, base axes, m; None: the TCP point) and the held mass (kg)."""
        lo = np.zeros(3) if box_min is None else _vec3(box_min, "tool box min")
        hi = np.zeros(3) if box_max is None else _vec3(box_max, "tool box max")
        if np.any(hi < lo):
            raise ValueError(f"tool box max {hi.tolist()} below min {lo.tolist()}")
        self.tool_min, self.tool_max = lo, hi
        if held_mass is not None:
            if not (np.isfinite(held_mass) and held_mass >= 0):
                raise ValueError(f"held mass must be >= 0 kg, got {held_mass!r}")
            self.held_mass = float(held_mass)

    def reset_peak(self) -> None:
        """Forget the peak contact force."""
        self.peak_force = self.contact_force

    def zero(self) -> None:
        """``zero_ftsensor()``: the present reading becomes the bias."""
        self.bias = self.external.copy()

    # -- per tick --------------------------------------------------------------
    def update(self, tcp_position: Sequence[float] | np.ndarray) -> None:
        """Recompute the wrench with the TCP at ``tcp_position`` (base frame, m)."""
        p = np.asarray(tcp_position, dtype=float)[:3]
        lo, hi = p + self.tool_min, p + self.tool_max
        force = 0.0
        torque = np.zeros(3)
        deepest = 0.0
        for s_lo, s_hi, _name in self.surfaces:
            top, bottom = s_hi[2] + self.surface_offset, s_lo[2] + self.surface_offset
            pen = top - lo[2]
            if pen <= 0.0 or lo[2] < bottom:
                continue
            x0, x1 = max(lo[0], s_lo[0]), min(hi[0], s_hi[0])
            y0, y1 = max(lo[1], s_lo[1]), min(hi[1], s_hi[1])
            if x1 < x0 or y1 < y0:
                continue
            f = self.stiffness * pen
            r = np.array([(x0 + x1) / 2, (y0 + y1) / 2, top]) - p
            torque += np.cross(r, [0.0, 0.0, f])
            force += f
            deepest = max(deepest, pen)
        self.contact_force, self.penetration = force, deepest
        self.peak_force = max(self.peak_force, force)
        self.external = np.concatenate([[0.0, 0.0, force - self.held_mass * GRAVITY], torque])

    def reading(self) -> list[float]:
        """``actual_TCP_force``: the external wrench minus the bias (N, N m)."""
        return [float(v) for v in self.external - self.bias]

    def state(self) -> dict[str, Any]:
        """Plain-data summary for the control port."""
        return {
            "force": self.contact_force, "peak_force": self.peak_force, "penetration": self.penetration,
            "reading": self.reading(), "bias": [float(v) for v in self.bias], "stiffness": self.stiffness,
            "surface_offset": self.surface_offset, "held_mass": self.held_mass,
            "tool_box": {"min": self.tool_min.tolist(), "max": self.tool_max.tolist()},
            "surfaces": [{"min": lo.tolist(), "max": hi.tolist(), "name": n} for lo, hi, n in self.surfaces],
        }  # fmt: skip
