"""A dual-arm robot as data: a URDF plus a short YAML, from which everything is built.

The controller, both backends, the kernels and the MuJoCo scene read their robot facts
from one :class:`RobotDescription`; no module under ``control/`` knows a robot. Bundled
descriptions live in ``robots/<name>/robot.yaml`` (:func:`bundled_robots`); any other is a
file path. The file is read with ``yaml.safe_load``; every field error names the file and
the field (:class:`qpdual.errors.InputError`).

File layout (``robots/icub/robot.yaml`` is the annotated example)::

    name: icub
    urdf: icub_upper_body.urdf         # relative to this file, or pkg:<module>/<path>
    mjcf: icub_upper_body.xml          # optional hand-written MuJoCo model (else built
                                       #   from the URDF by qpdual.sim.robot_model)
    root_frame: root_link
    joints: [torso_pitch, ...]         # controlled joints, in the URDF's tree order;
                                       #   other URDF joints are locked at fixed_joints_deg
    fixed_joints_deg: {neck_pitch: 0}  # optional (default 0 for every locked joint)
    locked_joints: [torso_pitch, ...]  # what config.lock_torso locks: leading joints
    hands:
      left:  {frame: l_hand, palm_normal: [0, 0, -1], pad: l_palm_pad,
              pad_half_size: [0.035, 0.03, 0.004], wrist_joint: l_wrist_yaw,
              grasp_side: -1}          # the hand's side of a held box along root y
      right: {...}
    grasp_rotation: [[...], [...], [...]]   # both hands' rotation (root frame) in the
                                            #   palms-facing grasp; or {left: R, right: R}
    velocity_limit_deg: 100            # number, or {joint: deg/s}; default: the URDF's
    effort_limit_nm: {joint: N m}      # optional: the joints' torque limits where the
                                       #   URDF's are placeholders (MuJoCo servo gains)
    position_limits_deg: {joint: [lo, hi]}   # optional overrides of the URDF limits
    dh_limits: arm_dh_v2.yaml          # optional: limits from an iKin DH table (iCub)
    linear_rows:                       # optional: lower <= sum_j c_j q_j <= upper
      - {name: left_arm_row0, coefficients: {l_shoulder_pitch: 1.71, ...},
         lower_deg: -347, upper_deg: null}
    nominal_deg: {joint: deg, ...}     # the ready pose (every joint; default 0)
    self_collision:
      disabled_pairs: [[link_a, link_b], ...]
    demo_grasp: {center: [x, y, z], width: 0.2}   # a reachable box grasp, for examples
    grasp_offset_x: 0.03               # hand frames this far toward the robot (root x)
                                       #   from the parcel centre (default 0)
    task_table_half_extent_xy: [0.2, 0.08]   # optional: the task files' table footprint
                                       #   (half x, y in the task files' axes, m) on this robot

Units in the file are degrees (as robot data sheets give them); in memory, radians.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import yaml

from qpdual.errors import InputError
from qpdual.resources import robots_dir

SIDES = ("left", "right")

#: File name of a bundled robot's description inside ``robots/<name>/``.
DESCRIPTION_FILE = "robot.yaml"


@dataclass(frozen=True)
class HandSpec:
    """One hand: its end-effector ``frame`` (URDF frame name), the unit ``palm_normal``
    (out of the palm, in that frame), the MuJoCo contact ``pad`` geom name and its
    ``pad_half_size`` (m, along the hand's x, y, z; the pad's outer face is the frame's
    palm-side plane), and the ``wrist_joint`` whose link carries the hand (self-collision
    treats its capsules as the hand). ``grasp_side`` (-1 or +1): which side of a held box
    the hand is on, along the root frame's y (the iCub's root y points to its right, so its
    left hand is at -y; Baxter's base y points left, so its left hand is at +y)."""

    frame: str
    palm_normal: np.ndarray
    pad: str
    pad_half_size: tuple[float, float, float]
    wrist_joint: str
    grasp_side: float = 0.0


@dataclass(frozen=True)
class LinearRows:
    """Extra linear joint constraints :math:`l \\le C q \\le u` (rad; ``C`` over all the
    description's joints, ``-inf``/``inf`` where a side is open)."""

    matrix: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    names: tuple[str, ...]

    @property
    def size(self) -> int:
        return int(self.matrix.shape[0])


@dataclass(frozen=True, eq=False)
class RobotDescription:
    """Everything qpdual needs to know about a dual-arm robot (see the module docstring).

    Arrays are in :attr:`joint_names` order, radians and rad/s, and read-only:
    ``joint_names`` the controlled joints (the order of ``q``, ``dq`` and every command),
    :attr:`n_joints` of them, ``locked_joints`` what ``config.lock_torso`` locks;
    ``lower``, ``upper`` the position limits (rad) and ``velocity_limit`` (rad/s);
    ``nominal`` the ready pose (rad; the posture task's rest posture unless
    ``config.rest_posture`` is given); ``hands`` the hand frames and palms (:meth:`hand_frame`);
    ``urdf``, ``mjcf`` the models; ``linear`` the extra linear joint rows, or ``None``;
    ``demo_grasp_center``, ``demo_grasp_width`` a box both hands reach (m, root frame).
    """

    name: str
    source: Path
    urdf: Path
    mjcf: Path | None
    root_frame: str
    joint_names: tuple[str, ...]
    locked_joints: tuple[str, ...]
    fixed_joints: Mapping[str, float]
    hands: Mapping[str, HandSpec]
    grasp_rotation: Mapping[str, np.ndarray]
    lower: np.ndarray
    upper: np.ndarray
    velocity_limit: np.ndarray
    linear: LinearRows | None
    nominal: np.ndarray
    self_collision_disabled: tuple[tuple[str, str], ...]
    demo_grasp_center: np.ndarray
    demo_grasp_width: float
    grasp_offset_x: float = 0.0
    #: Torque limits (N m) overriding the URDF's, by joint (the MuJoCo servos' gains and
    #: force ranges are derived from them); empty: the URDF's.
    effort_limit: Mapping[str, float] = field(default_factory=dict)
    package_dirs: tuple[Path, ...] = field(default_factory=tuple)
    #: The task files' table footprint on this robot (half extents x, y, m, in the task
    #: files' axes; :func:`qpdual.sim.tasks.task_for_robot`), or ``None``: the task's own.
    task_table_half_extent_xy: tuple[float, float] | None = None

    @property
    def n_joints(self) -> int:
        """The number of controlled joints (the length of ``q``, ``dq`` and a command)."""
        return len(self.joint_names)

    @property
    def n_locked(self) -> int:
        """The number of leading joints ``config.lock_torso`` locks."""
        return len(self.locked_joints)

    def hand_frame(self, side: str) -> str:
        return self.hands[side].frame

    def joint_index(self, name: str) -> int:
        try:
            return self.joint_names.index(name)
        except ValueError:
            raise KeyError(f"robot {self.name!r}: no joint {name!r}") from None

    def linear_violation(self, q: np.ndarray) -> float:
        """Largest violation (rad, >= 0) of the linear rows at ``q`` (0 without rows)."""
        if self.linear is None:
            return 0.0
        v = self.linear.matrix @ np.asarray(q, dtype=float)
        return float(max(0.0, np.max(self.linear.lower - v), np.max(v - self.linear.upper)))

    def build_model(self):
        """The Pinocchio model of the controlled joints (other URDF joints locked at
        :attr:`fixed_joints`), in :attr:`joint_names` order. Raises ``InputError`` when
        the URDF's joints do not match the description."""
        return _build_model(self)

    def __repr__(self) -> str:
        return f"RobotDescription({self.name!r}, {self.n_joints} joints, {self.source})"


# -- loading --------------------------------------------------------------------------
def bundled_robots() -> dict[str, Path]:
    """Name -> description file of every robot under ``robots/`` (``robots/*/robot.yaml``)."""
    root = robots_dir()
    return {p.parent.name: p for p in sorted(root.glob(f"*/{DESCRIPTION_FILE}"))}


def load_robot(robot: "str | Path | RobotDescription | None" = None) -> RobotDescription:
    """The description ``robot``: a :class:`RobotDescription` (returned as is), a bundled
    name (``"icub"``, ``"icub-official"``, ...), a path to a YAML file, or ``None`` (the
    default ``"icub"``). Bundled descriptions are read once per process."""
    if isinstance(robot, RobotDescription):
        return robot
    if robot is None:
        robot = "icub"
    text = str(robot)
    bundled = bundled_robots()
    if text in bundled:
        return _load_bundled(text)
    path = Path(text)
    if path.suffix.lower() not in (".yaml", ".yml") or not path.is_file():
        raise InputError("robot", "robot", f"a bundled robot ({', '.join(bundled)}) or an "
                         "existing robot description .yaml file", repr(text))
    return read_description(path)


@functools.lru_cache(maxsize=None)
def _load_bundled(name: str) -> RobotDescription:
    return read_description(bundled_robots()[name])


def read_description(path: str | Path) -> RobotDescription:
    """Read and validate one description file (see the module docstring)."""
    path = Path(path)
    src = str(path)
    try:
        with open(path, encoding="utf-8") as stream:
            raw = yaml.safe_load(stream)
    except yaml.YAMLError as error:
        raise InputError(src, "(file)", "valid YAML", str(error).splitlines()[0]) from None
    except OSError as error:
        raise InputError(src, "(file)", "a readable file", str(error)) from None
    if not isinstance(raw, dict):
        raise InputError(src, "(file)", "a mapping of description fields",
                         type(raw).__name__)
    known = {"name", "urdf", "mjcf", "root_frame", "joints", "fixed_joints_deg",
             "locked_joints", "hands", "grasp_rotation", "velocity_limit_deg",
             "position_limits_deg", "dh_limits", "linear_rows", "nominal_deg",
             "self_collision", "demo_grasp", "grasp_offset_x", "package_dirs", "notes",
             "effort_limit_nm", "task_table_half_extent_xy"}
    unknown = sorted(set(raw) - known)
    if unknown:
        raise InputError(src, unknown[0], f"one of {sorted(known)}", "an unknown field")
    reader = _Reader(src, path.parent)

    name = reader.string(raw, "name")
    urdf = reader.file(raw, "urdf")
    mjcf = reader.file(raw, "mjcf") if raw.get("mjcf") is not None else None
    package_dirs = tuple(reader.directory(p, f"package_dirs[{i}]")
                         for i, p in enumerate(raw.get("package_dirs") or []))
    root_frame = reader.string(raw, "root_frame")
    joints = reader.names(raw, "joints")
    if len(set(joints)) != len(joints):
        raise InputError(src, "joints", "distinct joint names", "a repeated name")
    if len(joints) < 2:
        raise InputError(src, "joints", "at least two joints", str(len(joints)))
    n = len(joints)
    locked = reader.names(raw, "locked_joints", required=False)
    if tuple(joints[:len(locked)]) != tuple(locked):
        raise InputError(src, "locked_joints", f"the leading joints of 'joints' "
                         f"({list(joints[:len(locked)])})", repr(list(locked)))
    fixed = {k: math.radians(v) for k, v in
             reader.number_map(raw, "fixed_joints_deg", required=False).items()}
    overlap = sorted(set(fixed) & set(joints))
    if overlap:
        raise InputError(src, "fixed_joints_deg", "joints not in 'joints'", repr(overlap[0]))

    hands_raw = raw.get("hands")
    if not isinstance(hands_raw, dict) or set(hands_raw) != set(SIDES):
        raise InputError(src, "hands", "a mapping with keys left and right",
                         repr(hands_raw if not isinstance(hands_raw, dict) else sorted(hands_raw)))
    hands = {}
    for side in SIDES:
        h = hands_raw[side]
        where = f"hands.{side}"
        if not isinstance(h, dict):
            raise InputError(src, where, "a mapping (frame, palm_normal, pad, wrist_joint)")
        normal = reader.vector(h, "palm_normal", 3, where)
        norm = float(np.linalg.norm(normal))
        if abs(norm - 1.0) > 1e-6:
            raise InputError(src, f"{where}.palm_normal", "a unit vector", f"norm {norm:.6g}")
        half = reader.vector(h, "pad_half_size", 3, where)
        if np.any(half <= 0):
            raise InputError(src, f"{where}.pad_half_size", "three positive half sizes (m)")
        default_sign = -1.0 if side == "left" else 1.0
        side_sign = reader.number(h, "grasp_side", where) if "grasp_side" in h else default_sign
        if side_sign not in (-1.0, 1.0):
            raise InputError(src, f"{where}.grasp_side", "-1 or +1 (the hand's side of a held "
                             "box along the root y)", repr(h.get("grasp_side")))
        wrist = reader.string(h, "wrist_joint", where)
        if wrist not in joints:
            raise InputError(src, f"{where}.wrist_joint", "one of 'joints'", repr(wrist))
        hands[side] = HandSpec(frame=reader.string(h, "frame", where), palm_normal=_ro(normal),
                               pad=reader.string(h, "pad", where),
                               pad_half_size=tuple(float(x) for x in half),  # type: ignore[arg-type]
                               wrist_joint=wrist, grasp_side=side_sign)

    if hands["left"].grasp_side == hands["right"].grasp_side:
        raise InputError(src, "hands.right.grasp_side", "the opposite of hands.left.grasp_side")
    grasp_raw = raw.get("grasp_rotation")
    if isinstance(grasp_raw, dict):
        rotations = {side: reader.rotation(grasp_raw, side, "grasp_rotation") for side in SIDES}
    else:
        R = reader.rotation(raw, "grasp_rotation")
        rotations = {side: R for side in SIDES}

    nominal_map = reader.number_map(raw, "nominal_deg", required=False)
    for key in nominal_map:
        if key not in joints:
            raise InputError(src, f"nominal_deg.{key}", "a joint of 'joints'", repr(key))
    nominal = np.array([math.radians(nominal_map.get(j, 0.0)) for j in joints])

    velocity_raw = raw.get("velocity_limit_deg")
    velocity = None
    if velocity_raw is not None:
        if isinstance(velocity_raw, dict):
            values = reader.number_map(raw, "velocity_limit_deg")
            missing = [j for j in joints if j not in values]
            if missing:
                raise InputError(src, "velocity_limit_deg", "a limit for every joint",
                                 f"none for {missing[0]!r}")
            velocity = np.radians([values[j] for j in joints])
        else:
            velocity = np.full(n, math.radians(reader.number(raw, "velocity_limit_deg")))
        if np.any(velocity <= 0):
            raise InputError(src, "velocity_limit_deg", "positive limits (deg/s)")

    limit_overrides = {k: v for k, v in _limit_pairs(reader, raw).items()}
    dh_file = reader.file(raw, "dh_limits") if raw.get("dh_limits") is not None else None

    rows = _linear_rows(reader, raw.get("linear_rows"), joints)

    disabled: list[tuple[str, str]] = []
    self_raw = raw.get("self_collision") or {}
    if not isinstance(self_raw, dict):
        raise InputError(src, "self_collision", "a mapping with 'disabled_pairs'")
    for i, pair in enumerate(self_raw.get("disabled_pairs") or []):
        if (not isinstance(pair, (list, tuple)) or len(pair) != 2
                or not all(isinstance(x, str) for x in pair)):
            raise InputError(src, f"self_collision.disabled_pairs[{i}]", "two link names",
                             repr(pair))
        disabled.append((pair[0], pair[1]))

    demo = raw.get("demo_grasp")
    if not isinstance(demo, dict):
        raise InputError(src, "demo_grasp", "a mapping {center: [x, y, z], width: m}")
    demo_center = reader.vector(demo, "center", 3, "demo_grasp")
    demo_width = reader.number(demo, "width", "demo_grasp")
    if demo_width <= 0:
        raise InputError(src, "demo_grasp.width", "> 0 m", repr(demo_width))

    description = RobotDescription(
        name=name, source=path, urdf=urdf, mjcf=mjcf, root_frame=root_frame,
        joint_names=tuple(joints), locked_joints=tuple(locked), fixed_joints=fixed,
        hands=hands, grasp_rotation=rotations,
        lower=np.zeros(n), upper=np.zeros(n), velocity_limit=np.zeros(n), linear=rows,
        nominal=_ro(nominal), self_collision_disabled=tuple(disabled),
        demo_grasp_center=_ro(demo_center), demo_grasp_width=float(demo_width),
        grasp_offset_x=(reader.number(raw, "grasp_offset_x")
                        if raw.get("grasp_offset_x") is not None else 0.0),
        effort_limit=_effort_limits(reader, raw, joints),
        package_dirs=package_dirs, task_table_half_extent_xy=_table_extent(reader, raw))
    model = _build_model(description)
    frames = [model.frames[i].name for i in range(model.nframes)]
    for side in SIDES:
        if hands[side].frame not in frames:
            raise InputError(src, f"hands.{side}.frame", f"a frame of {urdf.name}",
                             repr(hands[side].frame))
    if root_frame not in frames:
        raise InputError(src, "root_frame", f"a frame of {urdf.name}", repr(root_frame))
    lower = np.array(model.lowerPositionLimit, dtype=float)
    upper = np.array(model.upperPositionLimit, dtype=float)
    if dh_file is not None:
        from qpdual.robot.icub import dh_joint_limits, load_dh_table

        table = load_dh_table(dh_file)
        for joint, (lo, hi) in dh_joint_limits(table).items():
            if joint in joints:
                k = joints.index(joint)
                lower[k], upper[k] = lo, hi
    for joint, (lo, hi) in limit_overrides.items():
        if joint not in joints:
            raise InputError(src, f"position_limits_deg.{joint}", "a joint of 'joints'",
                             repr(joint))
        k = joints.index(joint)
        lower[k], upper[k] = lo, hi
    bad = [j for k, j in enumerate(joints) if not (np.isfinite(lower[k]) and
                                                   np.isfinite(upper[k]) and lower[k] < upper[k])]
    if bad:
        raise InputError(src, "position_limits_deg", "finite limits lower < upper for every "
                         f"joint (the URDF has none for {bad[0]!r})", None)
    if velocity is None:
        velocity = np.array(model.velocityLimit, dtype=float)
        missing = [j for k, j in enumerate(joints) if not velocity[k] > 0]
        if missing:
            raise InputError(src, "velocity_limit_deg", "a limit (the URDF has none for "
                             f"{missing[0]!r})")
    outside = [j for k, j in enumerate(joints) if not lower[k] <= nominal[k] <= upper[k]]
    if outside:
        raise InputError(src, f"nominal_deg.{outside[0]}", "a value inside the joint limits")
    object.__setattr__(description, "lower", _ro(lower))
    object.__setattr__(description, "upper", _ro(upper))
    object.__setattr__(description, "velocity_limit", _ro(velocity))
    if rows is not None and description.linear_violation(nominal) > 1e-9:
        raise InputError(src, "nominal_deg", "a pose that satisfies linear_rows",
                         f"violated by {description.linear_violation(nominal):.3g} rad")
    return description


def kinematic_urdf(path: str | Path) -> str:
    """The URDF at ``path`` without its ``<visual>`` and ``<collision>`` elements: links,
    joints, inertias and frames only, for a library that would otherwise resolve every mesh
    URI (PlaCo's ``RobotWrapper`` fails on ``package://`` meshes it cannot find)."""
    import xml.etree.ElementTree as ElementTree

    root = ElementTree.parse(str(path)).getroot()
    for link in root.iter("link"):
        for child in [c for c in link if c.tag in ("visual", "collision")]:
            link.remove(child)
    return ElementTree.tostring(root, encoding="unicode")


def _ro(array: np.ndarray) -> np.ndarray:
    array = np.array(array, dtype=float)
    array.setflags(write=False)
    return array


def _effort_limits(reader: "_Reader", raw: dict, joints: list[str]) -> dict[str, float]:
    values = reader.number_map(raw, "effort_limit_nm", required=False)
    for joint, value in values.items():
        if joint not in joints:
            raise InputError(reader.src, f"effort_limit_nm.{joint}", "a joint of 'joints'")
        if not value > 0:
            raise InputError(reader.src, f"effort_limit_nm.{joint}", "a torque > 0 (N m)",
                             repr(value))
    return values


def _table_extent(reader: "_Reader", raw: dict) -> tuple[float, float] | None:
    if raw.get("task_table_half_extent_xy") is None:
        return None
    v = reader.vector(raw, "task_table_half_extent_xy", 2)
    if np.any(v <= 0):
        raise InputError(reader.src, "task_table_half_extent_xy", "two positive half extents (m)",
                         repr(v.tolist()))
    return (float(v[0]), float(v[1]))


def _limit_pairs(reader: "_Reader", raw: dict) -> dict[str, tuple[float, float]]:
    value = raw.get("position_limits_deg")
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise InputError(reader.src, "position_limits_deg", "a mapping joint -> [lo, hi] (deg)")
    out = {}
    for joint, pair in value.items():
        v = reader.vector(value, joint, 2, "position_limits_deg")
        if not v[0] < v[1]:
            raise InputError(reader.src, f"position_limits_deg.{joint}", "lo < hi", repr(pair))
        out[str(joint)] = (math.radians(v[0]), math.radians(v[1]))
    return out


def _linear_rows(reader: "_Reader", value: Any, joints: list[str]) -> LinearRows | None:
    if value is None:
        return None
    src = reader.src
    if not isinstance(value, list) or not value:
        raise InputError(src, "linear_rows", "a non-empty list of rows")
    matrix = np.zeros((len(value), len(joints)))
    lower, upper, names = np.empty(len(value)), np.empty(len(value)), []
    for i, row in enumerate(value):
        where = f"linear_rows[{i}]"
        if not isinstance(row, dict):
            raise InputError(src, where, "a mapping {name, coefficients, lower_deg, upper_deg}")
        names.append(reader.string(row, "name", where))
        coefficients = reader.number_map(row, "coefficients", where=where)
        for joint, c in coefficients.items():
            if joint not in joints:
                raise InputError(src, f"{where}.coefficients.{joint}", "a joint of 'joints'")
            matrix[i, joints.index(joint)] = c
        lo, hi = row.get("lower_deg"), row.get("upper_deg")
        lower[i] = -np.inf if lo is None else math.radians(reader.number(row, "lower_deg", where))
        upper[i] = np.inf if hi is None else math.radians(reader.number(row, "upper_deg", where))
        if not lower[i] < upper[i]:
            raise InputError(src, where, "lower_deg < upper_deg (null: open)")
    matrix.setflags(write=False)
    lower.setflags(write=False)
    upper.setflags(write=False)
    return LinearRows(matrix, lower, upper, tuple(names))


def _build_model(description: RobotDescription):
    """See :meth:`RobotDescription.build_model` (the full URDF model, reduced)."""
    import pinocchio as pin

    src = str(description.source)
    try:
        full = pin.buildModelFromUrdf(str(description.urdf))
    except Exception as error:  # noqa: BLE001 - Pinocchio raises ValueError/RuntimeError
        raise InputError(src, "urdf", "a URDF Pinocchio can load", str(error)) from None
    names = list(full.names[1:])
    missing = [j for j in description.joint_names if j not in names]
    if missing:
        raise InputError(src, "joints", f"joints of {description.urdf.name}",
                         f"no joint {missing[0]!r}")
    for j in description.joint_names:
        joint = full.joints[full.getJointId(j)]
        if joint.nq != 1 or joint.nv != 1:
            raise InputError(src, "joints", "one-degree-of-freedom joints (revolute or "
                             "prismatic)", f"{j!r} has nq={joint.nq}")
    lock = [full.getJointId(j) for j in names if j not in description.joint_names]
    q_ref = pin.neutral(full)
    for j, value in description.fixed_joints.items():
        if j not in names:
            raise InputError(src, f"fixed_joints_deg.{j}", f"a joint of {description.urdf.name}")
        q_ref[full.joints[full.getJointId(j)].idx_q] = value
    model = pin.buildReducedModel(full, lock, q_ref) if lock else full
    order = tuple(model.names[1:])
    if order != description.joint_names:
        raise InputError(src, "joints", f"the URDF's tree order {list(order)}",
                         repr(list(description.joint_names)))
    return model


class _Reader:
    """Typed field access with errors naming the file and the field."""

    def __init__(self, src: str, folder: Path) -> None:
        self.src = src
        self.folder = folder

    def _where(self, key: str, where: str | None) -> str:
        return f"{where}.{key}" if where else key

    def string(self, raw: dict, key: str, where: str | None = None) -> str:
        value = raw.get(key)
        if not isinstance(value, str) or not value:
            raise InputError(self.src, self._where(key, where), "a non-empty string", repr(value))
        return value

    def number(self, raw: dict, key: str, where: str | None = None) -> float:
        value = raw.get(key)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise InputError(self.src, self._where(key, where), "a finite number", repr(value))
        return float(value)

    def vector(self, raw: dict, key: str, size: int, where: str | None = None) -> np.ndarray:
        value = raw.get(key)
        try:
            array = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            array = np.zeros(0)
        if array.shape != (size,) or not np.all(np.isfinite(array)):
            raise InputError(self.src, self._where(key, where), f"{size} finite numbers",
                             repr(value))
        return array

    def rotation(self, raw: dict, key: str, where: str | None = None) -> np.ndarray:
        value = raw.get(key)
        try:
            R = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            R = np.zeros(0)
        if R.shape != (3, 3) or not np.all(np.isfinite(R)):
            raise InputError(self.src, self._where(key, where), "a 3x3 rotation matrix",
                             repr(value))
        if np.abs(R @ R.T - np.eye(3)).max() > 1e-6 or np.linalg.det(R) < 0:
            raise InputError(self.src, self._where(key, where),
                             "a rotation matrix (orthonormal, det +1)")
        return _ro(R)

    def names(self, raw: dict, key: str, required: bool = True) -> list[str]:
        value = raw.get(key)
        if value is None and not required:
            return []
        if not isinstance(value, list) or not all(isinstance(x, str) and x for x in value):
            raise InputError(self.src, key, "a list of names", repr(value))
        return list(value)

    def number_map(self, raw: dict, key: str, required: bool = True,
                   where: str | None = None) -> dict[str, float]:
        value = raw.get(key)
        if value is None and not required:
            return {}
        if not isinstance(value, dict):
            raise InputError(self.src, self._where(key, where), "a mapping name -> number",
                             repr(value))
        return {str(k): self.number(value, k, self._where(key, where)) for k in value}

    def file(self, raw: dict, key: str) -> Path:
        value = self.string(raw, key)
        path = _resolve(value, self.folder)
        if not path.is_file():
            raise InputError(self.src, key, "an existing file (relative to the description, "
                             "or pkg:<module>/<path>)", repr(value))
        return path

    def directory(self, value: Any, key: str) -> Path:
        if not isinstance(value, str):
            raise InputError(self.src, key, "a folder path", repr(value))
        path = _resolve(value, self.folder)
        if not path.is_dir():
            raise InputError(self.src, key, "an existing folder", repr(value))
        return path


def _resolve(value: str, folder: Path) -> Path:
    """``pkg:<module>/<rest>``: ``<rest>`` inside installed module ``<module>``'s folder
    (or, for a cmeel package, its ``share`` prefix); else a path relative to ``folder``."""
    if value.startswith("pkg:"):
        module, _, rest = value[4:].partition("/")
        import importlib.util

        try:
            spec = importlib.util.find_spec(module) if module.isidentifier() else None
        except (ImportError, ValueError):
            spec = None
        if spec is not None and spec.submodule_search_locations:
            return Path(list(spec.submodule_search_locations)[0]) / rest
        import sys

        for entry in sys.path:  # a cmeel package (no module): <site>/cmeel.prefix/share/<name>
            share = Path(entry or ".") / "cmeel.prefix" / "share" / module
            if share.is_dir():
                return share / rest
        return Path("/nonexistent") / value
    path = Path(value)
    return path if path.is_absolute() else (folder / path).resolve()
