"""Accuracy of the roll-out at 1 kHz (kinematic simulation: q_{k+1} = command.position)."""

import numpy as np
import pinocchio as pin
import pytest

from qpdual.control.config import ControllerConfig
from qpdual.control.controller import DualArmController, StatusCode
from qpdual.dual_arm.skill_sources import GraspMaintenance, MinimumJerkObjectTrajectory
from qpdual.resources import icub_urdf
from qpdual.robot import icub

from control_fixtures import PARCEL_CENTER

DT = 1e-3


def run(grasp, q0, skills, config, duration=10.0, check=None):
    controller = DualArmController(grasp=grasp, skills=skills, config=config)
    model = pin.buildModelFromUrdf(str(icub_urdf()))
    data = model.createData()
    frames = [model.getFrameId(icub.HAND_FRAMES[s]) for s in ("left", "right")]
    q, dq = q0.copy(), np.zeros(17)
    lower, upper = icub.joint_limits()
    worst = dict(hand_position=0.0, hand_orientation=0.0, relative_position=0.0,
                 relative_orientation=0.0, max_speed=0.0, joint_limit=0.0, linear=0.0)
    T_rel0 = None
    trajectory = []
    for k in range(int(round(duration / DT)) + 1):
        t = k * DT
        command, status = controller.step(q, dq, {}, t)
        assert status.code == StatusCode.OK, status
        q, dq = command.position, command.velocity
        worst["max_speed"] = max(worst["max_speed"], float(np.abs(dq).max()))
        worst["joint_limit"] = max(worst["joint_limit"], float(np.max(lower - q)), float(np.max(q - upper)))
        worst["linear"] = max(worst["linear"], icub.arm_constraint_violation(q[3:10]),
                              icub.arm_constraint_violation(q[10:17]))
        # The hands reached at t + dt against the references of t + dt.
        pin.framesForwardKinematics(model, data, q)
        TL, TR = data.oMf[frames[0]], data.oMf[frames[1]]
        trajectory.append((TL.translation.copy(), TL.rotation.copy(), TR.translation.copy(), TR.rotation.copy()))
        if check is not None:
            refs = check(t + DT)
            for T, (p_ref, R_ref) in zip((TL, TR), refs):
                worst["hand_position"] = max(worst["hand_position"], float(np.linalg.norm(T.translation - p_ref)))
                worst["hand_orientation"] = max(worst["hand_orientation"], float(np.linalg.norm(pin.log3(T.rotation @ R_ref.T))))
            T_rel = TL.actInv(TR)
            T_rel_ref = pin.SE3(refs[0][1], refs[0][0]).actInv(pin.SE3(refs[1][1], refs[1][0]))
            error = T_rel_ref.actInv(T_rel)
            worst["relative_position"] = max(worst["relative_position"], float(np.linalg.norm(error.translation)))
            worst["relative_orientation"] = max(worst["relative_orientation"], float(np.linalg.norm(pin.log3(error.rotation))))
    return worst, trajectory, controller


def object_trajectory_references(grasp, trajectory):
    TL_o, TR_o = grasp.left_in_object, grasp.right_in_object

    def references(t):
        p, R = trajectory.pose(t)
        return [(p + R @ T[:3, 3], R @ T[:3, :3]) for T in (TL_o, TR_o)]
    return references


@pytest.mark.parametrize(
    "lock_torso, move, yaw_deg",
    # 12 deg of yaw: at 15 deg the right wrist pitch reaches its URDF limit, inside the
    # controller's 2 deg position-limit margin (ControllerConfig.position_limit_margin).
    [(False, (0.0, 0.12, 0.04), 0.0), (False, (0.0, 0.08, 0.03), 12.0),
     (True, (0.0, 0.08, 0.02), 0.0)],
    ids=["17dof_12cm_sideways_4cm_lift", "17dof_8cm_sideways_3cm_lift_12deg_yaw",
         "14dof_torso_locked_8cm_sideways_2cm_lift"],
)
def test_hands_track_a_10s_object_trajectory_within_1mm_and_half_a_degree(
        request, grasp, lock_torso, move, yaw_deg):
    q0 = request.getfixturevalue(
        "grasp_configuration_torso_locked" if lock_torso else "grasp_configuration")
    trajectory = MinimumJerkObjectTrajectory(
        PARCEL_CENTER, PARCEL_CENTER + np.array(move), 10.0, start_rotation=np.eye(3),
        goal_rotation=pin.exp3(np.array([0.0, 0.0, np.deg2rad(yaw_deg)])))
    worst, _, _ = run(grasp, q0, [(trajectory, 1.0)], ControllerConfig(dt=DT, lock_torso=lock_torso),
                      check=object_trajectory_references(grasp, trajectory))
    assert worst["hand_position"] <= 1e-3, worst
    assert worst["hand_orientation"] <= np.deg2rad(0.5), worst
    assert worst["relative_position"] <= 0.5e-3, worst
    assert worst["relative_orientation"] <= np.deg2rad(0.2), worst
    assert worst["joint_limit"] <= 0.0, worst
    assert worst["linear"] <= 1e-12, worst  # rounding of C q only
    assert worst["max_speed"] <= icub.VELOCITY_LIMIT


def test_grasp_maintenance_squeezes_along_the_grasp_axis_while_the_closed_chain_holds(
        grasp, grasp_configuration):
    squeeze = GraspMaintenance(lambda t, sensors: 0.01 if t < 1.0 else 0.0)  # 1 cm in 1 s
    hold = MinimumJerkObjectTrajectory(PARCEL_CENTER, PARCEL_CENTER, 1.0)
    worst, trajectory, controller = run(grasp, grasp_configuration, [(hold, 1.0), (squeeze, 1.0)],
                                        ControllerConfig(dt=DT), duration=1.5)
    pL0, RL0, pR0, _ = trajectory[0]
    pL, RL, pR, RR = trajectory[-1]
    width0 = np.linalg.norm(pR0 - pL0)
    width = np.linalg.norm(pR - pL)
    assert width == pytest.approx(width0 - 0.01, abs=2e-4)
    # Lateral offset and relative orientation unchanged: the hands only moved along the axis.
    axis0 = (pR0 - pL0) / width0
    lateral = (pR - pL) - axis0 * (axis0 @ (pR - pL))
    assert np.linalg.norm(lateral) < 2e-4
    assert np.linalg.norm(pin.log3((RL.T @ RR) @ (RL0.T @ trajectory[0][3]).T)) < np.deg2rad(0.2)
