"""Backend (a) Pinocchio + QP and backend (b) PlaCo track the same hand trajectories."""

import numpy as np
import pinocchio as pin

from qpdual.control.config import ControllerConfig
from qpdual.control.controller import DualArmController, StatusCode
from qpdual.dual_arm.skill_sources import MinimumJerkObjectTrajectory
from qpdual.resources import icub_urdf
from qpdual.robot import icub

from control_fixtures import PARCEL_CENTER

DT = 1e-3


def hand_trajectory(backend_name, grasp, q0, trajectory, seconds=10.0):
    controller = DualArmController(grasp=grasp, skills=[(trajectory, 1.0)],
                                   config=ControllerConfig(dt=DT, backend=backend_name))
    model = pin.buildModelFromUrdf(str(icub_urdf()))
    data = model.createData()
    frames = [model.getFrameId(icub.HAND_FRAMES[s]) for s in ("left", "right")]
    lower, upper = icub.joint_limits()
    q, dq = q0.copy(), np.zeros(17)
    poses = []
    for k in range(int(round(seconds / DT)) + 1):
        command, status = controller.step(q, dq, {}, k * DT)
        assert status.code <= StatusCode.RATE_LIMITED, status
        q, dq = command.position, command.velocity
        assert np.all(q >= lower) and np.all(q <= upper)
        assert icub.arm_constraint_violation(q[3:10]) <= 1e-9
        assert icub.arm_constraint_violation(q[10:17]) <= 1e-9
        pin.framesForwardKinematics(model, data, q)
        poses.append([data.oMf[f].copy() for f in frames])
    return poses


def test_pinocchio_and_placo_backends_track_the_same_hands_within_1mm_and_half_a_degree(
        grasp, grasp_configuration):
    trajectory = MinimumJerkObjectTrajectory(PARCEL_CENTER, PARCEL_CENTER + np.array([0.0, 0.12, 0.04]), 10.0)
    a = hand_trajectory("pinocchio", grasp, grasp_configuration, trajectory)
    b = hand_trajectory("placo", grasp, grasp_configuration, trajectory)
    position, rotation = 0.0, 0.0
    for pair_a, pair_b in zip(a, b):
        for Ta, Tb in zip(pair_a, pair_b):
            position = max(position, float(np.linalg.norm(Ta.translation - Tb.translation)))
            rotation = max(rotation, float(np.linalg.norm(pin.log3(Ta.rotation @ Tb.rotation.T))))
    assert position <= 1e-3
    assert rotation <= np.deg2rad(0.5)
    # And both really moved the parcel: 12.6 cm of hand travel.
    assert np.linalg.norm(b[-1][0].translation - b[0][0].translation) > 0.12


def test_both_backends_satisfy_the_backend_protocol(grasp, grasp_configuration):
    """Every member the controller reads is declared by both backends (no probing): the
    runtime protocol check, the declared types, and a tick through the protocol only."""
    from qpdual.control.backends import Backend
    from qpdual.control.backends.pinocchio_qp import PinocchioQPBackend
    from qpdual.control.backends.placo_backend import PlacoBackend

    for name, backend_type, lock_torso in (("pinocchio", PinocchioQPBackend, False),
                                           ("pinocchio", PinocchioQPBackend, True),
                                           ("placo", PlacoBackend, False)):
        controller = DualArmController(grasp=grasp, config=ControllerConfig(
            dt=DT, backend=name, lock_torso=lock_torso))
        backend = controller.backend
        assert isinstance(backend, backend_type) and isinstance(backend, Backend)
        assert backend.name == name and backend.description is controller.robot
        assert backend.config is controller.config
        n = controller.robot.n_joints
        if backend.full_bounds is not None:  # all joints controlled: bounds shared
            assert not lock_torso
            m = backend.safety_rows.shape[0]
            assert backend.full_bounds.shape == (2, n + m)
            assert backend.safety_rows.shape == (m, n)
        else:
            assert lock_torso or name == "placo"
        if name == "placo":
            assert backend.safety_rows is None
            assert backend.clearance is None and backend.self_collision is None
        controller.step(grasp_configuration, np.zeros(n), {}, 0.0)  # this tick's references
        velocity = backend.solve(grasp_configuration, controller.references)
        assert velocity.shape == (n,) and np.all(np.isfinite(velocity))
        errors = backend.tracking_errors()
        assert len(errors) == 6 and all(isinstance(e, float) for e in errors)
    assert not isinstance(object(), Backend)
