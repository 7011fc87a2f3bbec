"""The grasp geometry of a two-hand hold: the object's pose and each hand's pose on it.

The grasp offsets :math:`r_i` of the grasp matrices (:mod:`qpdual.dual_arm.grasp_matrix`,
eq:merge) are the translations of the hand poses in the object frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from qpdual.robot.description import load_robot

#: Palms-facing, thumbs-up two-hand grasp rotation of both hands in the root frame
#: (FACTS.md): fingers forward, hand y down, hand z toward the robot's left (the bundled
#: ``icub`` description's ``grasp_rotation``).
PALMS_FACING_ROTATION = np.array([[-1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, -1.0, 0.0]])


@dataclass(frozen=True)
class Grasp:
    """The grasp geometry: object pose at the start and each hand's pose in the object frame.

    ``object_position`` (3,) m and ``object_rotation`` (3x3) in the root frame;
    ``left_in_object`` / ``right_in_object``: 4x4 homogeneous hand poses in the object
    frame. The grasp offsets :math:`r_i` of the grasp matrices are their translations.
    """

    object_position: np.ndarray
    object_rotation: np.ndarray
    left_in_object: np.ndarray
    right_in_object: np.ndarray

    def axis_in_left_hand(self) -> np.ndarray:
        """Unit grasp axis (left contact to right contact) in the left-hand frame: the
        direction the closed chain lets the hands move apart (3,)."""
        offset = self.right_in_object[:3, 3] - self.left_in_object[:3, 3]
        norm = np.linalg.norm(offset)
        if norm < 1e-6:
            raise ValueError("grasp: the two contact points coincide")
        return self.left_in_object[:3, :3].T @ (offset / norm)

    @staticmethod
    def palms_facing(center, width: float, rotation=None, *, robot=None) -> "Grasp":
        """Two-hand box grasp: palms facing, hands at ``center -/+ width/2 y`` (object frame).

        ``center`` (3,) m, root frame; ``width`` m between the palms; the object frame is
        root-aligned (or ``rotation``). The hands' rotations are the robot description's
        ``grasp_rotation`` (``robot``: a
        :class:`~qpdual.robot.description.RobotDescription` or bundled name; default the
        iCub's, palms facing and thumbs up)."""
        center = np.asarray(center, dtype=float)
        if center.shape != (3,) or not np.all(np.isfinite(center)):
            raise ValueError(f"center: expected a finite 3-vector, got {center!r}")
        if not (np.isfinite(width) and width > 0):
            raise ValueError(f"width: expected > 0 m, got {width!r}")
        R_o = np.eye(3) if rotation is None else np.asarray(rotation, dtype=float)
        description = load_robot(robot) if robot is not None else None
        grasp_rotation = (description.grasp_rotation if description is not None
                          else {"left": PALMS_FACING_ROTATION, "right": PALMS_FACING_ROTATION})
        hands = []
        for side in ("left", "right"):
            sign = (description.hands[side].grasp_side if description is not None
                    else (-1.0 if side == "left" else 1.0))
            T = np.eye(4)
            T[:3, :3] = R_o.T @ grasp_rotation[side]
            T[:3, 3] = R_o.T @ np.array([0.0, sign * 0.5 * width, 0.0])
            hands.append(T)
        return Grasp(center, R_o, hands[0], hands[1])

    def hand_poses(self) -> tuple[np.ndarray, np.ndarray]:
        """Both hands' 4x4 poses in the root frame at the start."""
        T_o = np.eye(4)
        T_o[:3, :3] = self.object_rotation
        T_o[:3, 3] = self.object_position
        return T_o @ self.left_in_object, T_o @ self.right_in_object
