"""Place the simulated iCub in a two-hand grasp of the parcel (a small IK, for set-up only).

The closed loop's QP controller moves the robot during a task; this module only puts the
robot *at* a grasp before a run or a test, e.g. to start in the grasp phase. It solves

.. math:: \\min_q \\sum_{i \\in \\{L,R\\}} \\lVert e_i(q) \\rVert^2

for the palms-facing grasp of ``FACTS.md`` (both hands at the rotation
the robot description's ``grasp_rotation``, left hand at :math:`c - h\\,y`, right hand at :math:`c + h\\,y`,
:math:`h` = half width minus ``squeeze``), with damped least squares on MuJoCo's site
Jacobians and clamping to the joint ranges. Each hand's error
:math:`e_i = [p^* - p;\\ \\log(R^* R^\\top)^\\vee]` is in the world (root) frame.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import mujoco
import numpy as np

from qpdual.robot.description import load_robot

if TYPE_CHECKING:
    from qpdual.sim.scene import Scene


class PlacementError(RuntimeError):
    """The IK did not reach the grasp; carries the residual (m, rad) per hand."""

    def __init__(self, message: str, residual: dict[str, tuple[float, float]]) -> None:
        super().__init__(message)
        self.residual = residual




def grasp_hand_targets(
    centre: np.ndarray, half_width: float, offset_x: float,
    rotation: dict[str, np.ndarray] | None = None, sides: tuple[float, float] = (-1.0, 1.0),
) -> dict[str, np.ndarray]:
    r"""4x4 hand targets (root frame) of the palms-facing grasp of a box centred at ``centre``.

    Left hand at :math:`c + o\,x - h\,y`, right hand at :math:`c + o\,x + h\,y`
    (:math:`o` = ``offset_x``, a description's ``grasp_offset_x``), at ``rotation[side]`` (a
    description's ``grasp_rotation``; default the iCub's for both); ``sides``: the
    hands' ``grasp_side`` (-1, +1: the iCub's, left at -y).
    """
    out = {}
    for side, sign in (("left", sides[0]), ("right", sides[1])):
        T = np.eye(4)
        T[:3, :3] = (load_robot("icub").grasp_rotation if rotation is None else rotation)[side]
        T[:3, 3] = np.asarray(centre, dtype=float) + np.array([offset_x, sign * half_width, 0.0])
        out[side] = T
    return out


def _rotation_error(R_target: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Axis-angle vector of :math:`R^* R^\\top` (world frame)."""
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, (R_target @ R.T).ravel())
    err = np.empty(3)
    mujoco.mju_quat2Vel(err, quat, 1.0)
    return err


def solve_hand_poses(
    scene: "Scene",
    targets: dict[str, np.ndarray],
    q0: np.ndarray | None = None,
    iterations: int = 300,
    damping: float = 1e-3,
    tolerance: float = 1e-5,
    *,
    margin: float = 0.0,
    rotation_weight: float = 1.0,
    max_rotation_residual: float = 1e-2,
) -> np.ndarray:
    """Joint configuration (canonical order) that puts the hands at ``targets``.

    Damped least squares with the joints clipped to their limits shrunk by ``margin``
    (rad). ``rotation_weight`` < 1 trades the hands' orientation for joint-limit margin
    (the palms-facing grasp puts the iCub's wrists on their limits), accepting an
    orientation residual up to ``max_rotation_residual`` (rad); positions must converge
    to 1 mm. Leaves the scene at that configuration (kinematics only, no physics step).
    Raises :class:`PlacementError` otherwise.
    """
    m, d = scene.model, scene.data
    q = np.array(scene.robot.nominal) if q0 is None else np.asarray(q0, dtype=float).copy()
    lower = m.jnt_range[scene.joint_ids, 0] + margin
    upper = m.jnt_range[scene.joint_ids, 1] - margin
    q = np.clip(q, lower, upper)
    weights = np.tile(np.r_[np.ones(3), np.full(3, rotation_weight)], 2)
    jacp = np.zeros((3, m.nv))
    jacr = np.zeros((3, m.nv))
    J = np.zeros((12, len(q)))
    e = np.zeros(12)
    residual: dict[str, tuple[float, float]] = {}
    for _ in range(iterations):
        d.qpos[scene.qpos_index] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        for k, side in enumerate(("left", "right")):
            site = scene.hand_site[side]
            T = targets[side]
            e[6 * k : 6 * k + 3] = T[:3, 3] - d.site_xpos[site]
            e[6 * k + 3 : 6 * k + 6] = _rotation_error(T[:3, :3], d.site_xmat[site].reshape(3, 3))
            mujoco.mj_jacSite(m, d, jacp, jacr, site)
            J[6 * k : 6 * k + 3] = jacp[:, scene.qvel_index]
            J[6 * k + 3 : 6 * k + 6] = jacr[:, scene.qvel_index]
        residual = {
            side: (float(np.linalg.norm(e[6 * k : 6 * k + 3])), float(np.linalg.norm(e[6 * k + 3 : 6 * k + 6])))
            for k, side in enumerate(("left", "right"))
        }
        if np.abs(e).max() < tolerance:
            break
        Jw, ew = J * weights[:, None], e * weights
        dq = Jw.T @ np.linalg.solve(Jw @ Jw.T + damping * np.eye(12), ew)
        q = np.clip(q + dq, lower, upper)
    mujoco.mj_forward(m, d)
    if any(p > 1e-3 or r > max_rotation_residual for p, r in residual.values()):
        raise PlacementError(f"grasp IK did not converge: residual (m, rad) {residual}", residual)
    return q


def place_in_grasp(
    scene: "Scene", squeeze: float = 0.0, q0: np.ndarray | None = None, offset_x: float | None = None
) -> np.ndarray:
    """Put the robot in a palms-facing grasp of the scene's parcel (at its current pose).

    ``squeeze`` (m) moves each palm that far *into* the parcel's side: held by the
    position servos, the resulting penetration of the servo targets sets the squeeze
    force. The robot's joint positions are set to the contact configuration (no
    penetration) and the servo targets to the squeezed one; returns the squeezed
    configuration. The parcel must be axis-aligned with ``root_link``.
    """
    if scene.parcel_spec is None:
        raise ValueError("place_in_grasp: the scene has no parcel to grasp")
    centre = scene.parcel_pose()[:3, 3]
    half = scene.parcel_spec.size[1] / 2
    if offset_x is None:
        offset_x = scene.robot.grasp_offset_x
    rotation = dict(scene.robot.grasp_rotation)
    sides = (scene.robot.hands["left"].grasp_side, scene.robot.hands["right"].grasp_side)
    q_contact = solve_hand_poses(scene, grasp_hand_targets(centre, half, offset_x, rotation, sides), q0)
    q_squeeze = solve_hand_poses(scene, grasp_hand_targets(centre, half - squeeze, offset_x, rotation, sides),
                                 q_contact)
    scene.data.qpos[scene.qpos_index] = q_contact
    scene.data.qvel[:] = 0.0
    scene.set_position_targets(q_squeeze)
    mujoco.mj_forward(scene.model, scene.data)
    return q_squeeze
