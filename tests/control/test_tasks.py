"""Every task and constraint Jacobian against central finite differences."""

import numpy as np
import pinocchio as pin
import pytest

from qpdual.control.backends.pinocchio_qp import PinocchioQPBackend, robot_linear_constraints
from qpdual.robot.description import load_robot
from qpdual.control.config import ControllerConfig
from qpdual.control.constraints import ClosedChainConstraint
from qpdual.control.tasks import FrameTask, PostureTask, RelativeFrameTask
from qpdual.robot import icub

EPS = 1e-6


@pytest.fixture(scope="module")
def backend():
    return PinocchioQPBackend(ControllerConfig(), grasp_axis=np.array([0.0, 0.0, -1.0]))


def random_configurations(seed: int, count: int):
    rng = np.random.default_rng(seed)
    lower, upper = icub.joint_limits()
    for _ in range(count):
        yield icub.nominal_configuration() + rng.uniform(-0.4, 0.4, 17).clip(lower - icub.nominal_configuration(), upper - icub.nominal_configuration())


def finite_difference(function, q):
    columns = []
    for i in range(q.size):
        step = np.zeros(q.size)
        step[i] = EPS
        columns.append((function(q + step) - function(q - step)) / (2 * EPS))
    return np.array(columns).T


def random_target(rng):
    return rng.normal(scale=0.2, size=3), pin.exp3(rng.normal(scale=0.8, size=3))


def test_frame_task_jacobian_matches_finite_differences_of_its_error(backend):
    rng = np.random.default_rng(10)
    for q in random_configurations(11, 5):
        for side in (0, 1):
            task = FrameTask("hand")
            task.set_target(*random_target(rng))
            J = task.compute_jacobian(backend.compute_frames(q)[side])
            J_fd = finite_difference(lambda x: task.compute_error(backend.compute_frames(x)[side]), q)
            np.testing.assert_allclose(J, J_fd, atol=1e-6)


def test_relative_frame_task_jacobian_matches_finite_differences_of_its_error(backend):
    rng = np.random.default_rng(12)
    for q in random_configurations(13, 5):
        task = RelativeFrameTask("l_hand", "r_hand")
        task.set_target(*random_target(rng))
        J = task.compute_jacobian(*backend.compute_frames(q))
        J_fd = finite_difference(lambda x: task.compute_error(*backend.compute_frames(x)), q)
        np.testing.assert_allclose(J, J_fd, atol=1e-6)


def test_closed_chain_rows_match_finite_differences_in_the_grasp_axis_basis(backend):
    rng = np.random.default_rng(14)
    axis = rng.normal(size=3)
    for q in random_configurations(15, 3):
        task = RelativeFrameTask("l_hand", "r_hand")
        task.set_target(*random_target(rng))
        chain = ClosedChainConstraint(task, axis)
        J = chain.compute_jacobian(*backend.compute_frames(q))
        J_fd = finite_difference(lambda x: chain.compute_error(*backend.compute_frames(x)), q)
        np.testing.assert_allclose(J, J_fd, atol=1e-6)
        # Rows: two lateral directions, the grasp axis (width), three rotations.
        np.testing.assert_allclose(chain.selection @ chain.selection.T, np.eye(6), atol=1e-15)
        np.testing.assert_allclose(chain.selection[2, :3], chain.grasp_axis, atol=1e-15)


def test_frame_task_rows_are_the_weighted_jacobian_and_feedback_rate(backend):
    rng = np.random.default_rng(16)
    q = next(random_configurations(17, 1))
    state = backend.compute_frames(q)[0]
    task = FrameTask("hand", position_weight=4.0, orientation_weight=0.25, gain=30.0,
                     max_feedback_speed=1e9)
    twist = rng.normal(size=6)
    task.set_target(*random_target(rng), velocity=twist)
    rows, rhs = np.empty((6, 17)), np.empty(6)
    task.fill(state, rows, rhs)
    sqrt_w = np.array([2, 2, 2, 0.5, 0.5, 0.5])
    error = task.compute_error(state)
    E = state.rotation @ task.target_rotation.T
    feedforward = np.r_[twist[:3], pin.Jlog3(E) @ twist[3:]]
    np.testing.assert_allclose(rows, sqrt_w[:, None] * task.compute_jacobian(state), atol=1e-12)
    np.testing.assert_allclose(rhs, sqrt_w * (feedforward - 30.0 * error), atol=1e-12)


def test_posture_task_jacobian_is_identity_and_pulls_toward_rest():
    rest = icub.nominal_configuration()
    task = PostureTask(rest, weight=0.5, gain=2.0)
    q = rest + 0.1
    J_fd = finite_difference(task.compute_error, q)
    np.testing.assert_allclose(task.compute_jacobian(q), J_fd, atol=1e-9)
    diagonal, gradient = np.zeros(17), np.zeros(17)
    task.add_to(q, diagonal, gradient)
    # argmin 0.5 w dq^2 + c dq  ->  dq = -K (q - rest)
    np.testing.assert_allclose(-gradient / diagonal, -2.0 * (q - rest), atol=1e-12)


def test_icub_linear_constraint_rows_reproduce_the_arm_constraint_table():
    rng = np.random.default_rng(18)
    constraints = robot_linear_constraints(load_robot("icub"), slice(0, 17))
    C, lower, upper = icub.additional_arm_constraints()
    q = rng.normal(size=17)
    np.testing.assert_allclose(constraints.matrix @ q, np.r_[C @ q[3:8], C @ q[10:15]], atol=1e-14)
    assert constraints.violation(icub.nominal_configuration()) == 0.0
    assert constraints.violation(np.zeros(17)) > 0.0  # q = 0 has the arm inside the torso


def test_stacked_limits_give_the_same_bounds_as_the_separate_limit_constraints():
    from qpdual.control.constraints import JointPositionLimits, StackedLimits, VelocityLimits

    rng = np.random.default_rng(19)
    lower, upper = icub.joint_limits()
    position = JointPositionLimits(lower, upper, braking=100.0)
    velocity = VelocityLimits(np.full(17, icub.VELOCITY_LIMIT))
    linear = robot_linear_constraints(load_robot("icub"), slice(0, 17), braking=100.0)
    stacked = StackedLimits(position, velocity, linear, dt=1e-3)
    for _ in range(50):
        q = np.clip(icub.nominal_configuration() + rng.normal(scale=0.5, size=17), lower, upper)
        box = np.empty((2, 17))
        rows = np.empty((2, 14))
        position.compute_bounds(q, 1e-3, box[0], box[1])
        velocity.intersect(box[0], box[1])
        linear.compute_bounds(q, 1e-3, rows[0], rows[1])
        out = stacked.compute(q, np.empty((2, 31)))
        np.testing.assert_allclose(out[:, :17], box, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(out[:, 17:], rows, rtol=1e-12, atol=1e-12)
        assert np.all(out[0] <= 0.0) and np.all(out[1] >= 0.0)  # dq = 0 always feasible


def test_float_so3_log_jlog_exp_match_pinocchio_to_1e12():
    from qpdual.control import so3

    rng = np.random.default_rng(7)
    for scale in (1e-7, 1e-3, 0.5, 3.0, np.pi - 1e-4):
        for _ in range(50):
            axis = rng.normal(size=3)
            w = scale * axis / np.linalg.norm(axis)
            R = pin.exp3(w)
            log, jlog = so3.log3_jlog3(R.tolist())
            np.testing.assert_allclose(log, pin.log3(R), atol=1e-12)
            # pinocchio's own closed form loses ~1e-16 / theta^2 near theta = 1e-3
            np.testing.assert_allclose(jlog, pin.Jlog3(R), atol=1e-10)
            np.testing.assert_allclose(so3.exp3(w.tolist()), R, atol=1e-14)


@pytest.mark.parametrize("options", [
    dict(), dict(lock_torso=True), dict(closed_chain="off"),
    dict(relative_task=True, closed_chain="off", linear_constraints=False)],
    ids=["17dof_hard_chain", "14dof", "chain_off", "pink_mink_task_set"])
def test_fused_qp_composition_equals_the_task_by_task_build(options):
    from qpdual.control.config import ControllerConfig, HandReferences

    backend = PinocchioQPBackend(ControllerConfig(**options), grasp_axis=np.array([0.0, 0.0, -1.0]))
    rng = np.random.default_rng(3)
    for q in random_configurations(11, 20):
        (pL, RL), (pR, RR) = [(T.translation, T.rotation) for T in backend.hand_poses(q)]
        refs = HandReferences(
            left_position=pL + rng.normal(scale=0.01, size=3),
            left_rotation=RL @ pin.exp3(rng.normal(scale=0.05, size=3)),
            left_velocity=rng.normal(scale=0.05, size=6),
            right_position=pR + rng.normal(scale=0.01, size=3),
            right_rotation=RR @ pin.exp3(rng.normal(scale=0.05, size=3)),
            right_velocity=rng.normal(scale=0.05, size=6))
        refs.update_relative()
        for mode in (None, "soft"):
            problem = backend.problem
            try:
                backend.solve(q, refs, mode)
            except Exception:
                pass
            fused = (problem.hessian.copy(), problem.gradient.copy(),
                     problem.constraint_matrix.copy(), problem.bounds.copy())
            errors = np.array(backend.tracking_errors())
            try:
                backend.solve_reference(q, refs, mode)
            except Exception:
                pass
            for a, b in zip(fused, backend.reference_problem):
                finite = np.isfinite(b)
                np.testing.assert_array_equal(a[~finite], b[~finite])
                np.testing.assert_allclose(a[finite], b[finite], rtol=1e-12, atol=1e-10)
            backend.relative.update(*backend.states)
            reference_errors = [np.linalg.norm(e) for e in (
                backend.hand_tasks[0].error[:3], backend.hand_tasks[0].error[3:],
                backend.hand_tasks[1].error[:3], backend.hand_tasks[1].error[3:],
                backend.relative.error[:3], backend.relative.error[3:])]
            np.testing.assert_allclose(errors, reference_errors, atol=1e-13)
