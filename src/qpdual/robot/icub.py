"""The iCub v2 upper body: DH tables, joint names, limits and the extra joint constraints.

This module is the single source of robot facts. The URDF and MJCF in ``robots/icub``
are generated from it (``robots/icub/generate.py``) and tested against
:func:`dh_forward_kinematics`, which evaluates the iCub's own iKin DH chain.

Facts and their sources are in ``shared/icub/FACTS.md``; the DH table is
``robots/icub/arm_dh_v2.yaml`` (a verbatim copy of the iKin ``left_v2``/``right_v2``
tables).

DH convention (iKin, standard DH), with :math:`\\theta = q + \\text{offset}`:

.. math::

    H_i = R_z(\\theta)\\, T_z(d)\\, T_x(a)\\, R_x(\\alpha), \\qquad
    T_{root,hand}(q) = H_0 H_1(q_1) \\cdots H_{10}(q_{10}).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import yaml

from qpdual.resources import robots_dir

Side = Literal["left", "right"]

TORSO_JOINTS: tuple[str, ...] = ("torso_pitch", "torso_roll", "torso_yaw")
ARM_JOINTS: tuple[str, ...] = (
    "shoulder_pitch",
    "shoulder_roll",
    "shoulder_yaw",
    "elbow",
    "wrist_prosup",
    "wrist_pitch",
    "wrist_yaw",
)
PREFIX: dict[str, str] = {"left": "l_", "right": "r_"}

#: Joint names in qpdual's canonical order: torso, left arm, right arm. Every engine's
#: joint order is mapped onto this one.
JOINT_NAMES: tuple[str, ...] = (
    TORSO_JOINTS
    + tuple("l_" + j for j in ARM_JOINTS)
    + tuple("r_" + j for j in ARM_JOINTS)
)

HAND_FRAMES: dict[str, str] = {"left": "l_hand", "right": "r_hand"}
ROOT_FRAME = "root_link"

#: 100 deg/s for every arm and torso joint (iCub Gazebo ``jntVelMax``; FACTS.md).
VELOCITY_LIMIT = float(np.deg2rad(100.0))

#: Palm normal (pointing out of the palm) in each hand frame: +z right, -z left.
PALM_NORMAL: dict[str, np.ndarray] = {
    "left": np.array([0.0, 0.0, -1.0]),
    "right": np.array([0.0, 0.0, 1.0]),
}

#: Link masses in kg (robotology/icub-models iCubGazeboV2_5, summed inertials). The
#: link after DH joint i carries ``LINK_MASSES[i]``; the shoulder-yaw link is the
#: upper arm, so it carries the last shoulder link and the upper arm together.
TORSO_LINK_MASSES: tuple[float, ...] = (0.67, 0.43, 7.64)
ARM_LINK_MASSES: tuple[float, ...] = (0.115, 0.238, 0.359 + 0.746, 0.268, 0.635, 0.036, 0.248)

#: A ready pose (degrees) that satisfies the joint limits and the additional linear
#: constraints (q = 0 does not: the arm would be inside the torso).
NOMINAL_ARM_DEG: tuple[float, ...] = (-30.0, 30.0, 0.0, 50.0, 0.0, 0.0, 0.0)
NOMINAL_TORSO_DEG: tuple[float, ...] = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class DHLink:
    """One standard-DH link: lengths in metres, angles in radians."""

    a: float
    d: float
    alpha: float
    offset: float
    lower: float
    upper: float

    def transform(self, q: float) -> np.ndarray:
        """:math:`H(q) = R_z(q+\\text{offset}) T_z(d) T_x(a) R_x(\\alpha)` (4x4)."""
        return dh_matrix(self.a, self.d, self.alpha, q + self.offset)


@dataclass(frozen=True)
class DHTable:
    """The iCub arm DH tables: ``H0`` and 10 links per side (3 torso + 7 arm)."""

    H0: np.ndarray
    links: dict[str, tuple[DHLink, ...]]
    source: Path

    def chain(self, side: Side) -> tuple[DHLink, ...]:
        return self.links[side]


def dh_matrix(a: float, d: float, alpha: float, theta: float) -> np.ndarray:
    """Homogeneous transform of one standard-DH link (iKinLink::getH)."""
    ct, st = np.cos(theta), np.sin(theta)
    ca, sa = np.cos(alpha), np.sin(alpha)
    return np.array(
        [
            [ct, -st * ca, st * sa, a * ct],
            [st, ct * ca, -ct * sa, a * st],
            [0.0, sa, ca, d],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def default_dh_path() -> Path:
    return robots_dir() / "icub" / "arm_dh_v2.yaml"


def load_dh_table(path: str | Path | None = None) -> DHTable:
    """Read and validate an iKin DH table file (YAML, loaded with ``safe_load``).

    Raises ``ValueError`` naming the file and the field when the file does not match
    the documented layout (``H0`` 4x4; ``left``/``right``: 10 rows of
    ``[a, d, alpha_deg, offset_deg, min_deg, max_deg]``).

    The bundled table (``path`` ``None``) is read once per process and shared
    (:func:`default_dh_table`); an explicit ``path`` is read every call.
    """
    if path is None:
        return default_dh_table()
    return _read_dh_table(Path(path))


@functools.lru_cache(maxsize=1)
def default_dh_table() -> DHTable:
    """The bundled ``robots/icub/arm_dh_v2.yaml``, read once (a package data file that
    does not change while the process runs). ``H0`` is read-only, the links frozen, so
    the shared table cannot be altered by a caller."""
    table = _read_dh_table(default_dh_path())
    table.H0.setflags(write=False)
    return table


def _read_dh_table(path: Path) -> DHTable:
    with open(path, encoding="utf-8") as stream:
        raw = yaml.safe_load(stream)
    if not isinstance(raw, dict):
        raise ValueError(f"{path}: expected a mapping with keys H0, left, right")
    try:
        H0 = np.asarray(raw["H0"], dtype=float)
    except KeyError:
        raise ValueError(f"{path}: field 'H0' is missing (expected a 4x4 matrix)") from None
    if H0.shape != (4, 4) or not np.all(np.isfinite(H0)):
        raise ValueError(f"{path}: field 'H0' must be a finite 4x4 matrix, got shape {H0.shape}")
    links: dict[str, tuple[DHLink, ...]] = {}
    for side in ("left", "right"):
        rows = raw.get(side)
        if not isinstance(rows, list) or len(rows) != 10:
            raise ValueError(f"{path}: field '{side}' must be a list of 10 DH rows")
        parsed = []
        for i, row in enumerate(rows):
            values = np.asarray(row, dtype=float)
            if values.shape != (6,) or not np.all(np.isfinite(values)):
                raise ValueError(
                    f"{path}: {side}[{i}] must be 6 finite numbers "
                    "[a, d, alpha_deg, offset_deg, min_deg, max_deg]"
                )
            a, d, alpha, offset, lo, hi = values
            if lo >= hi:
                raise ValueError(f"{path}: {side}[{i}] has min_deg >= max_deg")
            parsed.append(
                DHLink(
                    a=float(a),
                    d=float(d),
                    alpha=float(np.deg2rad(alpha)),
                    offset=float(np.deg2rad(offset)),
                    lower=float(np.deg2rad(lo)),
                    upper=float(np.deg2rad(hi)),
                )
            )
        links[side] = tuple(parsed)
    for i in range(2):
        if links["left"][i] != links["right"][i]:
            raise ValueError(f"{path}: torso link {i + 1} differs between left and right")
    return DHTable(H0=H0, links=links, source=path)


def dh_forward_kinematics(table: DHTable, side: Side, q_torso, q_arm) -> np.ndarray:
    """:math:`T_{root,hand}` of one arm straight from the DH table (4x4).

    ``q_torso`` = (pitch, roll, yaw) and ``q_arm`` = the 7 arm joints, in radians.
    """
    q = np.concatenate([np.asarray(q_torso, dtype=float), np.asarray(q_arm, dtype=float)])
    T = table.H0.copy()
    for link, qi in zip(table.chain(side), q):
        T = T @ link.transform(qi)
    return T


def joint_limits(table: DHTable | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper position limits (rad) in :data:`JOINT_NAMES` order."""
    table = table or load_dh_table()
    left, right = table.chain("left"), table.chain("right")
    links = list(left[:3]) + list(left[3:]) + list(right[3:])
    return np.array([link.lower for link in links]), np.array([link.upper for link in links])


def dh_joint_limits(table: DHTable) -> dict[str, tuple[float, float]]:
    """Joint name -> (lower, upper) limits (rad) of a DH table (the iCub's limits as iKin
    has them; a robot description's ``dh_limits`` reads them through this)."""
    return dict(zip(JOINT_NAMES, zip(*(a.tolist() for a in joint_limits(table)))))


def nominal_configuration() -> np.ndarray:
    """The ready pose in :data:`JOINT_NAMES` order (rad)."""
    deg = np.array(NOMINAL_TORSO_DEG + NOMINAL_ARM_DEG + NOMINAL_ARM_DEG)
    return np.deg2rad(deg)


def additional_arm_constraints() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The iCub's extra linear joint constraints for one arm: ``lb <= C q_arm[:5] <= ub``.

    From icub-main ``iKinIpOpt.cpp`` (``iCubAdditionalArmConstraints``, robots older than
    v3), with q0..q4 = shoulder pitch, shoulder roll, shoulder yaw, elbow, wrist prosup.
    The published rows are in degrees; since they are linear and homogeneous in q, the
    same coefficients hold in radians with the bounds converted.

    Returns ``(C, lb, ub)`` with ``C`` of shape (7, 5) over the first five arm joints and
    bounds in radians (``-inf``/``inf`` where a side is open).
    """
    inf = np.inf
    rows = [
        # coefficients over (q0, q1, q2, q3, q4)   lower    upper   (degrees)
        ([1.71, -1.71, 0.0, 0.0, 0.0], -347.0, inf),
        ([1.71, -1.71, -1.71, 0.0, 0.0], -366.57, 112.42),
        ([0.0, 1.0, 1.0, 0.0, 0.0], -66.6, 213.3),
        ([0.0, 1.0, 0.0427, 0.0, 0.0], 26.42, inf),  # arm away from the torso
        ([0.0, 1.0, 0.0, 0.0, 0.0], -inf, 100.0),  # maximum abduction
        ([0.0, 0.0, 0.0, 2.5, 1.0], -inf, 302.5),
        ([0.0, 0.0, 0.0, -2.5, 1.0], -302.5, inf),
    ]
    C = np.array([r[0] for r in rows])
    lb = np.deg2rad([r[1] for r in rows])
    ub = np.deg2rad([r[2] for r in rows])
    return C, lb, ub


def arm_constraint_violation(q_arm_rad) -> float:
    """Largest violation (rad, >= 0) of :func:`additional_arm_constraints` at ``q_arm``."""
    C, lb, ub = additional_arm_constraints()
    v = C @ np.asarray(q_arm_rad, dtype=float)[:5]
    return float(max(0.0, np.max(lb - v), np.max(v - ub)))


#: Shape pairs the self-collision rows ignore beyond those computed from the cover
#: (:class:`qpdual.control.collision_cover.SelfCollisionPairs`, which computes the
#: adjacent, hand-own-arm and touching-at-nominal pairs): the short shoulder-roll links sit
#: 20 mm from the chest at every posture (they turn about the shoulder centre), well inside
#: the influence distance; a row there would only waste the budget. The robot description
#: ``robots/icub/robot.yaml`` carries the same pairs (``self_collision.disabled_pairs``,
#: tested equal), and the controller reads them from there.
SELF_COLLISION_DISABLED: tuple[tuple[str, str], ...] = tuple(
    (chest, f"{side}_shoulder_roll_link") for chest in ("chest_trunk", "chest_shoulders")
    for side in ("l", "r"))
