"""One controller for every bundled robot description (issue 12): the hand frames are
Pinocchio's on the robot's URDF, and each robot carries a moving held box within the iCub
tests' 1 mm / 0.5 deg (closed chain 0.5 mm / 0.2 deg) in a kinematic loop at 1 kHz."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from qpdual.control.backends.pinocchio_qp import PinocchioQPBackend
from qpdual.control.config import ControllerConfig, HandReferences
from qpdual.control.controller import DualArmController, StatusCode
from qpdual.control.reachability import converge_to, grasp_for
from qpdual.dual_arm.skill_sources import MinimumJerkObjectTrajectory
from qpdual.robot.description import bundled_robots, load_robot

ROBOTS = sorted(bundled_robots())
DT = 1e-3


@pytest.mark.parametrize("lock_torso", [False, True], ids=["all-joints", "torso-locked"])
@pytest.mark.parametrize("name", ROBOTS)
def test_backend_hand_frames_equal_pinocchio_on_the_urdf_over_random_configurations(name, lock_torso):
    """Both kinematics of the backend (Pinocchio's on the reduced model, compute_frames,
    and the C composer's own, compose) against Pinocchio on the URDF file itself with the
    description's fixed joints set: poses, and the LOCAL_WORLD_ALIGNED Jacobians over the
    controlled joints."""
    robot = load_robot(name)
    backend = PinocchioQPBackend(ControllerConfig(lock_torso=lock_torso), robot=robot)
    model = pin.buildModelFromUrdf(str(robot.urdf))  # the file itself, not the reduced model
    data = model.createData()
    frames = [model.getFrameId(robot.hand_frame(s)) for s in ("left", "right")]
    columns = [model.joints[model.getJointId(j)].idx_v for j in robot.joint_names]
    own = backend._own_kinematics  # the C composer's (kernels compiled and on)
    rng = np.random.default_rng(12)
    for k in range(50):
        margin = (0.3 if k % 2 else 0.0) * (robot.upper - robot.lower)  # some past the limits
        q = rng.uniform(robot.lower - margin, robot.upper + margin)
        q_full = pin.neutral(model)
        for i, joint in enumerate(robot.joint_names):
            q_full[model.joints[model.getJointId(joint)].idx_q] = q[i]
        for j, value in robot.fixed_joints.items():
            q_full[model.joints[model.getJointId(j)].idx_q] = value
        pin.framesForwardKinematics(model, data, q_full)
        pin.computeJointJacobians(model, data, q_full)
        left, right = backend.compute_frames(q)
        jacobians = [pin.getFrameJacobian(model, data, f, pin.LOCAL_WORLD_ALIGNED)[:, columns]
                     for f in frames]
        for state, frame, J in zip((left, right), frames, jacobians):
            assert np.abs(state.position - data.oMf[frame].translation).max() < 1e-9
            assert np.abs(state.rotation - data.oMf[frame].rotation).max() < 1e-9
            assert np.abs(state.jacobian - J[:, backend.active]).max() < 1e-9
        if own:
            refs = HandReferences(left_position=left.position, left_rotation=left.rotation,
                                  right_position=right.position, right_rotation=right.rotation)
            backend.compose(q, refs, "hard")
            for side, frame in enumerate(frames):
                assert np.abs(backend.hand_transforms[side] - data.oMf[frame].homogeneous).max() < 1e-9
                assert np.abs(backend._hand_jacobians[side] - jacobians[side]).max() < 1e-9


@pytest.mark.parametrize("name", ROBOTS)
def test_the_robot_carries_a_held_box_within_1mm_and_half_a_degree(name):
    """The description's demo grasp, moved 6 cm sideways and 4 cm up with 10 deg of yaw in
    4 s; every tick OK, the joints inside their limits and speeds."""
    robot = load_robot(name)
    config = ControllerConfig(dt=DT)
    centre = robot.demo_grasp_center
    grasp = grasp_for(centre, robot.demo_grasp_width, robot=robot)
    # the hands onto the grasp without the closed chain first (Baxter's grippers turn by
    # 180 deg relative to each other from its ready pose: a relative error near pi)
    start = converge_to(grasp, robot.nominal.copy(), lock_torso=False, ticks=800,
                        config=ControllerConfig(dt=0.01, closed_chain="off"), robot=robot)
    assert start.position_error < 1e-4 and start.angle_error < 1e-3, start
    trajectory = MinimumJerkObjectTrajectory(
        centre, centre + np.array([0.0, 0.06, 0.04]), 4.0, start_rotation=np.eye(3),
        goal_rotation=pin.exp3(np.array([0.0, 0.0, np.deg2rad(10.0)])))
    controller = DualArmController(grasp=grasp, skills=[(trajectory, 1.0)], config=config,
                                   robot=robot)
    model = robot.build_model()
    data = model.createData()
    frames = [model.getFrameId(robot.hand_frame(s)) for s in ("left", "right")]
    q, dq = start.q.copy(), np.zeros(robot.n_joints)
    worst = dict(hand_position=0.0, hand_orientation=0.0, relative_position=0.0,
                 relative_orientation=0.0)
    TL_o, TR_o = grasp.left_in_object, grasp.right_in_object
    for k in range(int(round(4.5 / DT)) + 1):
        command, status = controller.step(q, dq, {}, k * DT)
        assert status.code == StatusCode.OK, (k, status)
        q, dq = command.position, command.velocity
        assert np.all(q >= robot.lower - 1e-12) and np.all(q <= robot.upper + 1e-12)
        assert np.all(np.abs(dq) <= robot.velocity_limit + 1e-9)
        pin.framesForwardKinematics(model, data, q)
        p, R = trajectory.pose((k + 1) * DT)
        reached = [data.oMf[f] for f in frames]
        wanted = [pin.SE3(R @ T[:3, :3], p + R @ T[:3, 3]) for T in (TL_o, TR_o)]
        for got, ref in zip(reached, wanted):
            worst["hand_position"] = max(worst["hand_position"],
                                         float(np.linalg.norm(got.translation - ref.translation)))
            worst["hand_orientation"] = max(worst["hand_orientation"], float(
                np.linalg.norm(pin.log3(got.rotation @ ref.rotation.T))))
        error = (wanted[0].actInv(wanted[1])).actInv(reached[0].actInv(reached[1]))
        worst["relative_position"] = max(worst["relative_position"],
                                         float(np.linalg.norm(error.translation)))
        worst["relative_orientation"] = max(worst["relative_orientation"],
                                            float(np.linalg.norm(pin.log3(error.rotation))))
    assert worst["hand_position"] <= 1e-3, worst
    assert worst["hand_orientation"] <= np.deg2rad(0.5), worst
    assert worst["relative_position"] <= 0.5e-3, worst
    assert worst["relative_orientation"] <= np.deg2rad(0.2), worst
    if robot.linear is not None:
        assert robot.linear_violation(q) <= 1e-9


def test_a_robot_without_linear_rows_or_torso_runs_the_same_controller(tmp_path):
    """A description written by a user: the iCub's URDF without its linear rows and with no
    lockable joints, in a file of its own (outside the bundled set)."""
    source = load_robot("icub").source
    text = source.read_text()
    start = text.index("linear_rows:")
    end = text.index("# The ready pose")
    text = text[:start] + text[end:]
    text = text.replace("locked_joints: [torso_pitch, torso_roll, torso_yaw]", "locked_joints: []")
    text = text.replace("urdf: icub_upper_body.urdf", f"urdf: {source.parent / 'icub_upper_body.urdf'}")
    text = text.replace("mjcf: icub_upper_body.xml\n", "")
    text = text.replace("dh_limits: arm_dh_v2.yaml", f"dh_limits: {source.parent / 'arm_dh_v2.yaml'}")
    path = tmp_path / "my_robot.yaml"
    path.write_text(text)
    robot = load_robot(path)
    assert robot.linear is None and robot.locked_joints == ()
    grasp = grasp_for(robot.demo_grasp_center, robot.demo_grasp_width, robot=robot)
    start = converge_to(grasp, robot.nominal.copy(), lock_torso=False, ticks=600,
                        config=ControllerConfig(dt=0.01), robot=robot)
    assert start.position_error < 1e-4
    controller = DualArmController(grasp=grasp, robot=path)
    assert controller.backend.linear is None
    with pytest.raises(ValueError, match=r"q: expected shape \(17,\)"):
        controller.step(np.zeros(14), np.zeros(14), {}, 0.0)


@pytest.mark.parametrize("name", ROBOTS)
def test_placo_and_pinocchio_backends_agree_on_every_robot(name):
    """Both backends solve the same velocity-level problem on each description (PlaCo is
    given the URDF's kinematics alone: it cannot resolve the registry robots' meshes)."""
    from qpdual.control.backends.placo_backend import PlacoBackend
    from qpdual.control.config import HandReferences

    robot = load_robot(name)
    grasp = grasp_for(robot.demo_grasp_center, robot.demo_grasp_width, robot=robot)
    q = converge_to(grasp, robot.nominal.copy(), lock_torso=False, ticks=800, robot=robot,
                    config=ControllerConfig(dt=0.01, closed_chain="off")).q
    pinocchio_backend = PinocchioQPBackend(ControllerConfig(dt=0.01), grasp=grasp, robot=robot)
    placo_backend = PlacoBackend(ControllerConfig(dt=0.01, backend="placo"), grasp=grasp, robot=robot)
    left, right = pinocchio_backend.compute_frames(q)
    rng = np.random.default_rng(5)
    worst = 0.0
    for _ in range(5):
        twist = np.r_[rng.normal(scale=0.02, size=3), rng.normal(scale=0.05, size=3)]
        refs = HandReferences(left_position=left.position + rng.normal(scale=1e-3, size=3),
                              left_rotation=left.rotation, left_velocity=twist,
                              right_position=right.position, right_rotation=right.rotation)
        # the right hand moves rigidly with the left (the hard closed chain is feasible)
        refs.right_position = refs.left_position + (right.position - left.position)
        velocity = twist.copy()
        velocity[:3] += np.cross(twist[3:], refs.right_position - refs.left_position)
        refs.right_velocity = velocity
        refs.update_relative()
        va, vb = pinocchio_backend.solve(q, refs), placo_backend.solve(q, refs)
        assert np.abs(va).max() > 1e-2  # the hands move
        worst = max(worst, float(np.abs(va - vb).max()))
    assert worst <= 1e-5, worst
