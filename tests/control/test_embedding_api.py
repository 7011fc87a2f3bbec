"""The embedding API as another stack would use it (no simulator)."""

import numpy as np

import qpdual.control as control
from qpdual.robot import icub

from conftest import PARCEL_CENTER, PARCEL_WIDTH


def test_embedding_example_drives_the_controller_with_skills_and_sensors(grasp_configuration):
    grasp = control.Grasp.palms_facing(PARCEL_CENTER, width=PARCEL_WIDTH)
    carry = control.MinimumJerkObjectTrajectory(PARCEL_CENTER, PARCEL_CENTER + [0.0, 0.1, 0.02], 2.0)
    # Grasp maintenance from a force sensor: squeeze while the force is below 5 N.
    squeeze = control.GraspMaintenance(lambda t, sensors: 0.002 * (5.0 - sensors["force"]))
    controller = control.DualArmController(grasp=grasp, skills=[(carry, 1.0), (squeeze, 1.0)],
                                           config=control.ControllerConfig(dt=1e-3))
    q, dq = grasp_configuration.copy(), np.zeros(17)
    for k in range(200):
        command, status = controller.step(q, dq, sensors={"force": 5.0}, t=k * 1e-3)
        assert status.ok, status
        assert command.velocity.shape == (17,) and command.position.shape == (17,)
        np.testing.assert_allclose(command.position, q + 1e-3 * command.velocity, atol=1e-15)
        q, dq = command.position, command.velocity
    assert status.left_position_error < 1e-3 and status.relative_position_error < 0.5e-3
    # The object reference advanced along the carried trajectory.
    position, _ = controller.object_reference
    np.testing.assert_allclose(position, carry.pose(199e-3)[0], atol=1e-12)


def test_locked_torso_never_moves_the_torso(grasp_configuration_torso_locked):
    grasp = control.Grasp.palms_facing(PARCEL_CENTER, width=PARCEL_WIDTH)
    carry = control.MinimumJerkObjectTrajectory(PARCEL_CENTER, PARCEL_CENTER + [0.0, 0.05, 0.0], 0.5)
    controller = control.DualArmController(grasp=grasp, skills=[(carry, 1.0)],
                                           config=control.ControllerConfig(lock_torso=True))
    q, dq = grasp_configuration_torso_locked.copy(), np.zeros(17)
    for k in range(300):
        command, status = controller.step(q, dq, {}, k * 1e-3)
        q, dq = command.position, command.velocity
    np.testing.assert_array_equal(q[:3], grasp_configuration_torso_locked[:3])
    assert np.abs(dq[3:]).max() > 0.0 and status.ok
    assert len(icub.JOINT_NAMES) == 17
