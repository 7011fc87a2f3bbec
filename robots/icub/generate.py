#!/usr/bin/env python3
"""Generate the iCub upper-body URDF (Pinocchio, PlaCo) and MJCF (MuJoCo) from the DH table.

One source of truth: ``arm_dh_v2.yaml`` beside this script (the iKin ``left_v2`` and
``right_v2`` tables) plus the facts in :mod:`qpdual.robot.icub` (velocity limits, masses,
palm side). Run it after changing either; ``tests/robot/test_generated_models.py`` checks
that regenerating reproduces the committed files byte for byte::

    python robots/icub/generate.py            # rewrites robots/icub/*.urdf, *.xml
    python robots/icub/generate.py --out DIR  # writes elsewhere

Kinematic structure. DH link ``i`` is ``H_i(q) = R_z(q) A_i`` with the constant part
``A_i = R_z(offset_i) T_z(d_i) T_x(a_i) R_x(alpha_i)``. The link frame after joint ``i``
is therefore ``F_{i-1} R_z(q_i)``; joint ``i+1`` sits at ``A_i`` in it and turns about
its z axis, and the hand frame (``l_hand``/``r_hand``) sits at ``A_10`` in the last link.
The torso (links 1-3) is shared; link 3's constant part differs per arm, so it becomes
the origin of each shoulder joint.

Geometry: a capsule per link along the segment to the next joint (the URDF spells it as
a cylinder and two spheres, since its parser rejects ``<capsule>``), a flat palm pad on
each hand whose outer face is the hand frame's xy plane on the palm side (+z of
``r_hand``, -z of ``l_hand``), so that the hand frame is the contact point.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
REPO = HERE.parent.parent
if str(REPO / "src") not in sys.path:  # runnable from a checkout without installing
    sys.path.insert(0, str(REPO / "src"))

from qpdual.robot import icub  # noqa: E402

URDF_NAME = "icub_upper_body.urdf"
MJCF_NAME = "icub_upper_body.xml"

# Capsule radii (m) of the link after each DH joint, torso 1-3 then arm 4-10.
TORSO_RADII = (0.035, 0.035, 0.0)  # the chest gets its own geometry below
ARM_RADII = (0.03, 0.03, 0.032, 0.028, 0.026, 0.02, 0.0)  # the hand gets its own
# Effort limits (N m) and position-servo gains (N m/rad, N m s/rad) of the actuators.
TORSO_EFFORT, ARM_EFFORT = (60.0, 60.0, 60.0), (40.0, 40.0, 30.0, 30.0, 10.0, 10.0, 10.0)
TORSO_KP, ARM_KP = (800.0, 800.0, 800.0), (400.0, 400.0, 300.0, 300.0, 80.0, 80.0, 80.0)
TORSO_KV, ARM_KV = (30.0, 30.0, 30.0), (12.0, 12.0, 9.0, 9.0, 1.5, 1.5, 1.5)
ARMATURE, DAMPING = 0.02, 0.5

# The palm pad: half sizes along the hand's x (fingers), y, z (palm normal), in m.
PAD_HALF = (0.035, 0.03, 0.004)


def fmt(x: float) -> str:
    """Shortest text that reads back as the same double (so the files are exact)."""
    x = float(x)
    if x == 0.0:
        return "0"
    return repr(x)


def vec(v) -> str:
    return " ".join(fmt(x) for x in v)


def rpy_from_matrix(R: np.ndarray) -> np.ndarray:
    """URDF roll-pitch-yaw with ``R = Rz(yaw) Ry(pitch) Rx(roll)``, exact at gimbal lock."""
    if abs(R[2, 0]) >= 1.0 - 1e-12:
        pitch = -np.sign(R[2, 0]) * np.pi / 2
        roll = 0.0
        yaw = np.arctan2(-R[0, 1], R[1, 1])
    else:
        pitch = np.arcsin(-R[2, 0])
        roll = np.arctan2(R[2, 1], R[2, 2])
        yaw = np.arctan2(R[1, 0], R[0, 0])
    rpy = np.array([roll, pitch, yaw])
    if np.max(np.abs(matrix_from_rpy(rpy) - R)) > 1e-12:
        raise AssertionError("rpy conversion lost precision")
    return rpy


def matrix_from_rpy(rpy) -> np.ndarray:
    r, p, y = rpy
    Rx = np.array([[1, 0, 0], [0, np.cos(r), -np.sin(r)], [0, np.sin(r), np.cos(r)]])
    Ry = np.array([[np.cos(p), 0, np.sin(p)], [0, 1, 0], [-np.sin(p), 0, np.cos(p)]])
    Rz = np.array([[np.cos(y), -np.sin(y), 0], [np.sin(y), np.cos(y), 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def quat_from_matrix(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of a rotation matrix (Shepperd's method)."""
    tr = np.trace(R)
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = [(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s]
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = [(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = [(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s]
    q = np.array(q)
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def rotation_z_to(direction: np.ndarray) -> np.ndarray:
    """A rotation whose z axis is ``direction`` (for URDF cylinders)."""
    z = direction / np.linalg.norm(direction)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.column_stack([x, y, z])


@dataclass
class Capsule:
    """A capsule between two points of a link frame (zero length means a sphere)."""

    start: np.ndarray
    end: np.ndarray
    radius: float
    name: str


@dataclass
class Box:
    center: np.ndarray
    half: tuple[float, float, float]
    name: str
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))


@dataclass
class Link:
    name: str
    mass: float
    capsules: list[Capsule]
    boxes: list[Box] = field(default_factory=list)
    inertia_com: np.ndarray = field(default_factory=lambda: np.zeros(3))
    inertia: np.ndarray = field(default_factory=lambda: np.eye(3))


@dataclass
class Joint:
    name: str
    parent: str
    child: str
    origin: np.ndarray  # 4x4 in the parent link frame
    lower: float | None = None  # None: fixed joint
    upper: float | None = None
    effort: float = 0.0
    kp: float = 0.0
    kv: float = 0.0


def constant_part(link: icub.DHLink) -> np.ndarray:
    """``A = R_z(offset) T_z(d) T_x(a) R_x(alpha)`` so that ``H(q) = R_z(q) A``."""
    return icub.dh_matrix(link.a, link.d, link.alpha, link.offset)


def capsule_inertia(capsules: list[Capsule], mass: float) -> tuple[np.ndarray, np.ndarray]:
    """Centre of mass and inertia (about it, link axes) of solid cylinders along the capsules.

    The mass is shared in proportion to each capsule's volume; a zero-length capsule is a
    solid sphere. Plausible, not measured: the iCub's real inertias are not in the DH table.
    """
    vols, coms, inertias = [], [], []
    for c in capsules:
        seg = c.end - c.start
        length = float(np.linalg.norm(seg))
        vols.append(np.pi * c.radius**2 * max(length, 4.0 * c.radius / 3.0))
        coms.append(0.5 * (c.start + c.end))
        if length < 1e-9:
            inertias.append(np.eye(3) * 0.4 * c.radius**2)
        else:
            R = rotation_z_to(seg)
            i_perp = (3 * c.radius**2 + length**2) / 12.0
            inertias.append(R @ np.diag([i_perp, i_perp, 0.5 * c.radius**2]) @ R.T)
    shares = np.array(vols) / np.sum(vols) * mass
    com = np.sum([m * p for m, p in zip(shares, coms)], axis=0) / mass
    inertia = np.zeros((3, 3))
    for m, p, unit in zip(shares, coms, inertias):
        r = p - com
        inertia += m * unit + m * (np.dot(r, r) * np.eye(3) - np.outer(r, r))
    return com, inertia


def build_model(table: icub.DHTable) -> tuple[list[Link], list[Joint]]:
    """Links and joints of the upper body, in qpdual's canonical joint order."""
    links: list[Link] = [Link("root_link", 0.0, [])]
    joints: list[Joint] = []
    left, right = table.chain("left"), table.chain("right")

    # Torso: root -> H0 -> pitch -> roll -> yaw (chest), shared by both arms.
    parent, origin = "root_link", table.H0
    for i, jname in enumerate(icub.TORSO_JOINTS):
        lk = left[i]
        child = "chest" if jname == "torso_yaw" else f"{jname}_link"
        joints.append(
            Joint(jname, parent, child, origin, lk.lower, lk.upper,
                  TORSO_EFFORT[i], TORSO_KP[i], TORSO_KV[i])
        )
        A = constant_part(lk)
        if jname == "torso_yaw":
            # The chest: a bar between the shoulders and a trunk down to the torso joints.
            sl = constant_part(left[2])[:3, 3]
            sr = constant_part(right[2])[:3, 3]
            mid = 0.5 * (sl + sr)
            caps = [
                Capsule(sl, sr, 0.055, "chest_shoulders"),
                Capsule(np.zeros(3), mid * 0.7, 0.07, "chest_trunk"),
            ]
        else:
            caps = [Capsule(np.zeros(3), A[:3, 3], TORSO_RADII[i], f"{jname}_link")]
        links.append(Link(child, icub.TORSO_LINK_MASSES[i], caps))
        parent, origin = child, A

    # Arms: shoulder joint origin = the arm's own torso-yaw constant part.
    for side, chain in (("left", left), ("right", right)):
        prefix = icub.PREFIX[side]
        parent, origin = "chest", constant_part(chain[2])
        for k, jname in enumerate(icub.ARM_JOINTS):
            lk = chain[3 + k]
            child = f"{prefix}{jname}_link"
            joints.append(
                Joint(prefix + jname, parent, child, origin, lk.lower, lk.upper,
                      ARM_EFFORT[k], ARM_KP[k], ARM_KV[k])
            )
            A = constant_part(lk)
            if jname == "wrist_yaw":
                caps = hand_capsules(side, A)
                boxes = [palm_pad(side, A)]
            else:
                caps = [Capsule(np.zeros(3), A[:3, 3], ARM_RADII[k], child)]
                boxes = []
            links.append(Link(child, icub.ARM_LINK_MASSES[k], caps, boxes))
            parent, origin = child, A
        hand = icub.HAND_FRAMES[side]
        joints.append(Joint(f"{hand}_fixed", parent, hand, origin))
        links.append(Link(hand, 0.0, []))

    for link in links:
        if link.mass > 0:
            link.inertia_com, link.inertia = capsule_inertia(link.capsules, link.mass)
    return links, joints


def hand_capsules(side: str, A_hand: np.ndarray) -> list[Capsule]:
    """Wrist, back of the hand and fingers, kept behind the palm pad (link frame)."""
    s = icub.PALM_NORMAL[side][2]  # +1 right, -1 left: palm normal along s * z_hand
    R, p = A_hand[:3, :3], A_hand[:3, 3]

    def in_link(point_in_hand):
        return R @ np.asarray(point_in_hand, dtype=float) + p

    prefix = icub.PREFIX[side]
    return [
        Capsule(in_link([-0.045, 0.0, -s * 0.022]), in_link([0.02, 0.0, -s * 0.022]), 0.018,
                f"{prefix}hand_back"),
        Capsule(in_link([0.045, 0.0, -s * 0.016]), in_link([0.1, 0.0, -s * 0.016]), 0.011,
                f"{prefix}fingers"),
    ]


def palm_pad(side: str, A_hand: np.ndarray) -> Box:
    """The pad's outer face is the hand frame's xy plane, on the palm side."""
    s = icub.PALM_NORMAL[side][2]
    R, p = A_hand[:3, :3], A_hand[:3, 3]
    centre_in_hand = np.array([0.0, 0.0, -s * PAD_HALF[2]])
    return Box(R @ centre_in_hand + p, PAD_HALF, f"{icub.PREFIX[side]}palm_pad", R)


# ----------------------------------------------------------------------------- URDF


def urdf_origin(T: np.ndarray) -> str:
    return f'<origin xyz="{vec(T[:3, 3])}" rpy="{vec(rpy_from_matrix(T[:3, :3]))}"/>'


def urdf_capsule(c: Capsule, tag: str) -> list[str]:
    out = []
    seg = c.end - c.start
    length = float(np.linalg.norm(seg))
    ends = [c.start] if length < 1e-9 else [c.start, c.end]
    if length >= 1e-9:
        T = np.eye(4)
        T[:3, :3] = rotation_z_to(seg)
        T[:3, 3] = 0.5 * (c.start + c.end)
        out.append(f'    <{tag} name="{c.name}_cyl">{urdf_origin(T)}<geometry>'
                   f'<cylinder radius="{fmt(c.radius)}" length="{fmt(length)}"/></geometry></{tag}>')
    for k, e in enumerate(ends):
        T = np.eye(4)
        T[:3, 3] = e
        out.append(f'    <{tag} name="{c.name}_sph{k}">{urdf_origin(T)}<geometry>'
                   f'<sphere radius="{fmt(c.radius)}"/></geometry></{tag}>')
    return out


def write_urdf(links: list[Link], joints: list[Joint]) -> str:
    lines = [
        '<?xml version="1.0"?>',
        "<!-- Generated by robots/icub/generate.py from arm_dh_v2.yaml: do not edit. -->",
        '<robot name="icub_upper_body">',
    ]
    for link in links:
        lines.append(f'  <link name="{link.name}">')
        if link.mass > 0:
            I = link.inertia
            lines.append(
                f'    <inertial><origin xyz="{vec(link.inertia_com)}" rpy="0 0 0"/>'
                f'<mass value="{fmt(link.mass)}"/>'
                f'<inertia ixx="{fmt(I[0, 0])}" ixy="{fmt(I[0, 1])}" ixz="{fmt(I[0, 2])}" '
                f'iyy="{fmt(I[1, 1])}" iyz="{fmt(I[1, 2])}" izz="{fmt(I[2, 2])}"/></inertial>'
            )
        for tag in ("visual", "collision"):
            for c in link.capsules:
                lines += urdf_capsule(c, tag)
            for b in link.boxes:
                T = np.eye(4)
                T[:3, :3], T[:3, 3] = b.rotation, b.center
                size = vec(2.0 * np.array(b.half))
                lines.append(f'    <{tag} name="{b.name}">{urdf_origin(T)}<geometry>'
                             f'<box size="{size}"/></geometry></{tag}>')
        lines.append("  </link>")
    for j in joints:
        kind = "fixed" if j.lower is None else "revolute"
        lines.append(f'  <joint name="{j.name}" type="{kind}">')
        lines.append(f'    <parent link="{j.parent}"/><child link="{j.child}"/>')
        lines.append(f"    {urdf_origin(j.origin)}")
        if kind == "revolute":
            lines.append('    <axis xyz="0 0 1"/>')
            lines.append(f'    <limit lower="{fmt(j.lower)}" upper="{fmt(j.upper)}" '
                         f'effort="{fmt(j.effort)}" velocity="{fmt(icub.VELOCITY_LIMIT)}"/>')
        lines.append("  </joint>")
    lines.append("</robot>")
    return "\n".join(lines) + "\n"


# ----------------------------------------------------------------------------- MJCF


def write_mjcf(links: list[Link], joints: list[Joint]) -> str:
    by_name = {l.name: l for l in links}
    children: dict[str, list[Joint]] = {}
    for j in joints:
        children.setdefault(j.parent, []).append(j)

    out = [
        "<!-- Generated by robots/icub/generate.py from arm_dh_v2.yaml: do not edit. -->",
        '<mujoco model="icub_upper_body">',
        '  <compiler angle="radian" autolimits="true"/>',
        "  <default>",
        f'    <joint armature="{fmt(ARMATURE)}" damping="{fmt(DAMPING)}"/>',
        '    <default class="robot">',
        '      <geom contype="2" conaffinity="1" condim="4" friction="1 0.005 0.0001" '
        'rgba="0.85 0.85 0.8 1"/>',
        "    </default>",
        '    <default class="pad">',
        '      <geom contype="2" conaffinity="1" condim="4" friction="1 0.005 0.0001" '
        'rgba="0.2 0.2 0.2 1"/>',
        "    </default>",
        "  </default>",
        "  <worldbody>",
    ]

    def body(link_name: str, T: np.ndarray | None, joint: Joint | None, depth: int) -> None:
        pad = "  " * depth
        link = by_name[link_name]
        attrs = f'name="{link_name}"'
        if T is not None:
            attrs += f' pos="{vec(T[:3, 3])}" quat="{vec(quat_from_matrix(T[:3, :3]))}"'
        out.append(f"{pad}<body {attrs}>")
        if link.mass > 0:
            I = link.inertia
            out.append(
                f'{pad}  <inertial pos="{vec(link.inertia_com)}" mass="{fmt(link.mass)}" '
                f'fullinertia="{vec([I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2]])}"/>'
            )
        if joint is not None and joint.lower is not None:
            out.append(f'{pad}  <joint name="{joint.name}" type="hinge" axis="0 0 1" '
                       f'range="{fmt(joint.lower)} {fmt(joint.upper)}"/>')
        for c in link.capsules:
            if np.linalg.norm(c.end - c.start) < 1e-9:
                out.append(f'{pad}  <geom name="{c.name}" class="robot" type="sphere" '
                           f'pos="{vec(c.start)}" size="{fmt(c.radius)}"/>')
            else:
                out.append(f'{pad}  <geom name="{c.name}" class="robot" type="capsule" '
                           f'fromto="{vec(c.start)} {vec(c.end)}" size="{fmt(c.radius)}"/>')
        for b in link.boxes:
            out.append(f'{pad}  <geom name="{b.name}" class="pad" type="box" '
                       f'pos="{vec(b.center)}" quat="{vec(quat_from_matrix(b.rotation))}" '
                       f'size="{vec(b.half)}"/>')
        if link_name in icub.HAND_FRAMES.values():
            out.append(f'{pad}  <site name="{link_name}" size="0.01" rgba="1 0 0 1"/>')
        if link_name == "root_link":
            out.append(f'{pad}  <site name="root_link" size="0.01" rgba="0 0 1 1"/>')
        for child in children.get(link_name, []):
            body(child.child, child.origin, child, depth + 1)
        out.append(f"{pad}</body>")

    body("root_link", None, None, 2)
    out.append("  </worldbody>")
    out.append("  <actuator>")
    for j in joints:
        if j.lower is None:
            continue
        # A PD servo with velocity feed-forward, as two actuators: the position actuator
        # (stiffness, ctrl = q_ref) and the velocity actuator (damping, ctrl = dq_ref). A
        # position actuator's own kv damps toward zero velocity and lags a moving reference.
        out.append(
            f'    <position name="{j.name}" joint="{j.name}" kp="{fmt(j.kp)}" '
            f'ctrlrange="{fmt(j.lower)} {fmt(j.upper)}" forcerange="{fmt(-j.effort)} {fmt(j.effort)}"/>'
        )
        out.append(
            f'    <velocity name="{j.name}_vel" joint="{j.name}" kv="{fmt(j.kv)}" '
            f'ctrlrange="{fmt(-icub.VELOCITY_LIMIT)} {fmt(icub.VELOCITY_LIMIT)}" '
            f'forcerange="{fmt(-j.effort)} {fmt(j.effort)}"/>'
        )
    out.append("  </actuator>")
    out.append("</mujoco>")
    return "\n".join(out) + "\n"


def generate(table_path: Path | None = None) -> dict[str, str]:
    """File name -> text of every generated file."""
    table = icub.load_dh_table(table_path or HERE / "arm_dh_v2.yaml")
    links, joints = build_model(table)
    return {URDF_NAME: write_urdf(links, joints), MJCF_NAME: write_mjcf(links, joints)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=HERE, help="output folder")
    parser.add_argument("--table", type=Path, default=HERE / "arm_dh_v2.yaml")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    for name, text in generate(args.table).items():
        target = args.out / name
        tmp = target.with_suffix(target.suffix + ".tmp")
        tmp.write_text(text, encoding="utf-8")
        tmp.replace(target)
        print(f"wrote {target}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
