"""Writes the URDF files in robots/ from the data models.

The URDFs are generated so that every number lives in one place
(``robots/models.py`` for kinematics, limits and masses; the geometry tables
below for collision primitives).  Run ``python -m robots.urdfgen`` after a
change; a test checks that the shipped files are up to date.

Collision and visual geometry are primitives (cylinders, boxes) chosen to
enclose the real links; see robots/ur10/README.md.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from robots.models import GRIPPERS, UR10, GripperModel, RobotModel, data_path


@dataclass(frozen=True)
class Prim:
    """A primitive shape in a link frame.

    kind: "cylinder" (size = (radius, length), axis along the shape's z),
    "box" (size = full extents x, y, z), "sphere" (size = (radius,)).
    """

    kind: str
    size: tuple[float, ...]
    xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)


_HALF_PI = math.pi / 2
# Offsets of the real UR10 links along the joint axes (the DH d4 of 0.163941 m
# is their sum: 0.220941 - 0.1719 + 0.1149).
SHOULDER_OFFSET = 0.220941
ELBOW_OFFSET = -0.1719

# Geometry per link, in the URDF link frame (= DH frame i-1 rotated by q_i).
UR10_GEOMETRY: dict[str, list[Prim]] = {
    "base_link": [Prim("cylinder", (0.080, 0.060), (0, 0, 0.030))],
    "shoulder_link": [
        Prim("cylinder", (0.078, 0.140), (0, 0, 0.1273 - 0.020)),
    ],
    "upper_arm_link": [
        # shoulder-lift housing, around joint 2's axis (z of this frame)
        Prim("cylinder", (0.078, 0.215), (0, 0, 0.1075 + 0.02)),
        # tube towards the elbow (x = a2)
        Prim("cylinder", (0.058, 0.612 - 0.14), (-0.306, 0, SHOULDER_OFFSET), (0, _HALF_PI, 0)),
        # elbow housing
        Prim("cylinder", (0.062, 0.205), (-0.612, 0, 0.1465)),
    ],
    "forearm_link": [
        Prim("cylinder", (0.048, 0.5723 - 0.10), (-0.28615, 0, SHOULDER_OFFSET + ELBOW_OFFSET), (0, _HALF_PI, 0)),
    ],
    "wrist_1_link": [Prim("cylinder", (0.047, 0.155), (0, 0, 0.1639 - 0.0675))],
    "wrist_2_link": [Prim("cylinder", (0.047, 0.145), (0, 0, 0.1157 - 0.0625))],
    "wrist_3_link": [Prim("cylinder", (0.047, 0.075), (0, 0, 0.0922 - 0.0375))],
}


def _origin(xyz: Sequence[float], rpy: Sequence[float] = (0.0, 0.0, 0.0)) -> str:
    f = lambda v: " ".join(f"{x:.9g}" for x in v)  # noqa: E731
    return f'<origin xyz="{f(xyz)}" rpy="{f(rpy)}"/>'


def _geometry(p: Prim) -> str:
    if p.kind == "cylinder":
        return f'<cylinder radius="{p.size[0]:.9g}" length="{p.size[1]:.9g}"/>'
    if p.kind == "box":
        return f'<box size="{p.size[0]:.9g} {p.size[1]:.9g} {p.size[2]:.9g}"/>'
    return f'<sphere radius="{p.size[0]:.9g}"/>'


def _inertial(mass: float, prims: list[Prim]) -> str:
    # Solid-cylinder/box inertia of the first primitive, at its centre: a
    # coarse but physically valid approximation (see README).
    if not prims:
        return (
            f'<inertial><origin xyz="0 0 0"/><mass value="{mass:.9g}"/>'
            '<inertia ixx="1e-5" iyy="1e-5" izz="1e-5" ixy="0" ixz="0" iyz="0"/></inertial>'
        )
    p = prims[0]
    if p.kind == "cylinder":
        r, h = p.size
        ixx = iyy = mass * (3 * r * r + h * h) / 12.0
        izz = mass * r * r / 2.0
    elif p.kind == "box":
        x, y, z = p.size
        ixx, iyy, izz = mass * (y * y + z * z) / 12, mass * (x * x + z * z) / 12, mass * (x * x + y * y) / 12
    else:
        ixx = iyy = izz = 0.4 * mass * p.size[0] ** 2
    return (
        f'<inertial>{_origin(p.xyz, p.rpy)}<mass value="{mass:.9g}"/>'
        f'<inertia ixx="{ixx:.9g}" iyy="{iyy:.9g}" izz="{izz:.9g}" ixy="0" ixz="0" iyz="0"/></inertial>'
    )


def _link(name: str, mass: float, prims: list[Prim], rgba: str) -> str:
    parts = [f'  <link name="{name}">', "    " + _inertial(mass, prims)]
    for p in prims:
        g = _geometry(p)
        parts.append(
            f"    <visual>{_origin(p.xyz, p.rpy)}<geometry>{g}</geometry>"
            f'<material name="{name}_mat"><color rgba="{rgba}"/></material></visual>'
        )
        parts.append(f"    <collision>{_origin(p.xyz, p.rpy)}<geometry>{g}</geometry></collision>")
    parts.append("  </link>")
    return "\n".join(parts)


def _dummy_link(name: str) -> str:
    # Frame-only link; a tiny mass keeps PyBullet from treating it as static.
    return (
        f'  <link name="{name}"><inertial><origin xyz="0 0 0"/><mass value="0.001"/>'
        '<inertia ixx="1e-7" iyy="1e-7" izz="1e-7" ixy="0" ixz="0" iyz="0"/></inertial></link>'
    )


def arm_links_and_joints(model: RobotModel = UR10) -> list[str]:
    """URDF elements of the arm from ``base_link`` to ``flange`` (tool0)."""
    dh = model.dh
    out = [_link("base_link", 4.0, UR10_GEOMETRY["base_link"], "0.3 0.3 0.3 1")]
    parent = "base_link"
    # Joint i's origin in link i-1: the constant part of DH transform i-1
    # (Tz(d) Tx(a) Rx(alpha)); link i's frame is then DH frame i-1 rotated by q_i.
    prev = (0.0, 0.0, 0.0)
    for i, (jn, ln) in enumerate(zip(model.joint_names, model.link_names, strict=False)):
        if i == 0:
            xyz, rpy = (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
        else:
            d, a, al = prev
            xyz, rpy = (a, 0.0, d), (al, 0.0, 0.0)
        color = "0.7 0.7 0.75 1" if i % 2 else "0.2 0.45 0.8 1"
        out.append(_link(ln, model.link_masses[i], UR10_GEOMETRY[ln], color))
        out.append(
            f'  <joint name="{jn}" type="revolute">\n'
            f'    <parent link="{parent}"/><child link="{ln}"/>\n'
            f'    {_origin(xyz, rpy)}<axis xyz="0 0 1"/>\n'
            f'    <limit lower="{model.q_lower[i]:.9g}" upper="{model.q_upper[i]:.9g}" '
            f'effort="{model.effort_max[i]:.9g}" velocity="{model.vel_max[i]:.9g}"/>\n'
            f'    <dynamics damping="0.0" friction="0.0"/>\n'
            "  </joint>"
        )
        parent = ln
        prev = (dh.d[i], dh.a[i], dh.alpha[i])
    d, a, al = prev
    out.append(_dummy_link("flange"))
    out.append(
        f'  <joint name="flange_fixed" type="fixed"><parent link="{parent}"/><child link="flange"/>'
        f"{_origin((a, 0.0, d), (al, 0.0, 0.0))}</joint>"
    )
    return out


def gripper_links_and_joints(g: GripperModel, parent: str) -> list[str]:
    """URDF elements of a parallel gripper on ``parent`` (the flange).

    The housing extends along the flange's z axis; the two fingers slide along
    its y axis (prismatic, ``<name>_finger_left/right_joint``), joint value =
    distance of the finger pad from the centre line, in [0, stroke/2].
    """
    pad_h = g.finger_pad_height
    # The palm sits PALM_GAP above the TCP so that a block grasped at its
    # centre clears it; the fingers reach from the palm to below the pads.
    palm_gap = 0.045
    housing_len = g.tcp_offset - palm_gap
    width = 0.09 if g.stroke < 0.09 else 0.13
    housing = [Prim("box", (0.06, width, housing_len), (0, 0, housing_len / 2))]
    out = [_link(f"{g.name}_base", g.mass * 0.8, housing, "0.15 0.15 0.15 1")]
    out.append(
        f'  <joint name="{g.name}_mount" type="fixed"><parent link="{parent}"/>'
        f'<child link="{g.name}_base"/>{_origin((0, 0, 0))}</joint>'
    )
    thick, depth = 0.012, 0.025
    # finger from the palm (z = -palm_gap in the finger frame) to below the pad
    z_top, z_bottom = -palm_gap, pad_h / 2 + 0.005
    finger_len = z_bottom - z_top
    zc = (z_top + z_bottom) / 2
    for side, sign in (("left", 1.0), ("right", -1.0)):
        # Finger link frame sits on the centre line at the TCP height; the pad's
        # inner face is at y = 0 of the finger frame, the finger body outside it.
        prim = Prim("box", (depth, thick, finger_len), (0, sign * thick / 2, zc))
        ln = f"{g.name}_finger_{side}"
        out.append(_link(ln, g.mass * 0.1, [prim], "0.85 0.85 0.85 1"))
        out.append(
            f'  <joint name="{ln}_joint" type="prismatic"><parent link="{g.name}_base"/><child link="{ln}"/>'
            f'{_origin((0, 0, g.tcp_offset))}<axis xyz="0 {sign:.0f} 0"/>'
            f'<limit lower="0" upper="{g.stroke / 2:.9g}" effort="{g.grip_force:.9g}" velocity="{g.finger_speed:.9g}"/>'
            "</joint>"
        )
    out.append(_dummy_link(f"{g.name}_tcp"))
    out.append(
        f'  <joint name="{g.name}_tcp_fixed" type="fixed"><parent link="{g.name}_base"/>'
        f'<child link="{g.name}_tcp"/>{_origin((0, 0, g.tcp_offset))}</joint>'
    )
    return out


def _doc(name: str, body: list[str]) -> str:
    head = (
        '<?xml version="1.0"?>\n'
        "<!-- Generated by robots/urdfgen.py from robots/models.py; do not edit by hand. -->\n"
        f'<robot name="{name}">\n'
    )
    return head + "\n".join(body) + "\n</robot>\n"


def render_all() -> dict[str, str]:
    """File name (relative to robots/) -> URDF text for every shipped model."""
    files = {"ur10/ur10.urdf": _doc("ur10", arm_links_and_joints())}
    for g in GRIPPERS.values():
        root = [_dummy_link("flange")]
        files[g.urdf] = _doc(g.name, root + gripper_links_and_joints(g, "flange"))
        files[f"ur10/ur10_{g.name}.urdf"] = _doc(
            f"ur10_{g.name}", arm_links_and_joints() + gripper_links_and_joints(g, "flange")
        )
    return files


def main() -> int:
    for rel, text in render_all().items():
        path = data_path(*rel.split("/"))
        path.write_text(text)
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
