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


def textbook_qp(backend, q, references, mode):
    """H, c and the closed-chain rows of the tick written out from each task's
    ``compute_error`` / ``compute_jacobian`` (not their ``fill``):
    :math:`H = \\sum J_e^T W J_e + (w_p + \\lambda) I`,
    :math:`c = -\\sum J_e^T W \\dot e^* + w_p K (q - q_{rest})`."""
    config = backend.config
    q_active = np.clip(q, backend.description.lower, backend.description.upper)[backend.active]
    left, right = backend.compute_frames(q)
    n = backend.n
    H = (config.posture_weight + config.damping) * np.eye(n)
    c = config.posture_weight * config.posture_gain * (q_active - backend.posture.rest)

    def add(J, rate, weights):
        nonlocal H, c
        H = H + J.T @ (weights[:, None] * J)
        c = c - J.T @ (weights * rate)

    hand_weights = np.repeat([config.hand_position_weight, config.hand_orientation_weight], 3)
    for task, state, side in zip(backend.hand_tasks, (left, right), ("left", "right")):
        target_rotation, twist = (getattr(references, f"{side}_rotation"),
                                  getattr(references, f"{side}_velocity"))
        error = task.compute_error(state)
        E = state.rotation @ target_rotation.T
        feedforward = np.r_[twist[:3], pin.Jlog3(E) @ twist[3:]]
        gain = min(config.hand_gain, config.max_feedback_speed / np.linalg.norm(error[:3]))
        add(task.compute_jacobian(state), feedforward - gain * error, hand_weights)
    relative, chain = backend.relative, backend.closed_chain
    error = relative.compute_error(left, right)
    E = left.rotation.T @ right.rotation @ references.relative_rotation.T
    twist = references.relative_velocity
    rate = np.r_[twist[:3], pin.Jlog3(E) @ twist[3:]] - config.closed_chain_gain * error
    J = relative.compute_jacobian(left, right)
    if config.relative_task:
        add(J, rate, hand_weights)
    chain_rows, chain_rate = chain.selection @ J, chain.selection @ rate
    np.testing.assert_allclose(chain.compute_jacobian(left, right), chain_rows, atol=1e-14)
    if mode == "soft":
        add(chain_rows, chain_rate, np.repeat(config.closed_chain_weights, 3))
    return H, c, chain_rows, chain_rate


@pytest.mark.parametrize("options", [
    dict(), dict(lock_torso=True), dict(closed_chain="off"), dict(closed_chain="soft"),
    dict(relative_task=True, closed_chain="off", linear_constraints=False),
    # out of the tuned ranges: split soft-chain weights, saturated feedback, heavy posture
    dict(closed_chain="soft", closed_chain_position_weight=3e4, closed_chain_rotation_weight=0.5,
         max_feedback_speed=0.01, posture_weight=2.0, relative_task=True)],
    ids=["17dof_hard_chain", "14dof", "chain_off", "chain_soft", "pink_mink_task_set",
         "untuned"])
def test_the_kernels_off_composition_is_the_textbook_qp_of_the_tasks(options):
    """The kernels-off path (build_qp on the task objects) against the QP written out from
    each task's error and Jacobian; the C composer is tested equal to this path in
    test_kernels.py."""
    from qpdual.control.config import ControllerConfig, HandReferences

    backend = PinocchioQPBackend(ControllerConfig(kernels="python", **options),
                                 grasp_axis=np.array([0.0, 0.0, -1.0]))
    mode = backend.config.closed_chain
    rng = np.random.default_rng(3)
    problem = backend.problem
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
        refs.relative_position = refs.relative_position + rng.normal(scale=0.005, size=3)
        refs.relative_velocity = rng.normal(scale=0.05, size=6)
        backend.compose(q, refs, mode)
        H, c, chain_rows, chain_rate = textbook_qp(backend, q, refs, mode)
        np.testing.assert_allclose(problem.hessian, H, rtol=0, atol=1e-12 * np.abs(H).max())
        np.testing.assert_allclose(problem.gradient, c, rtol=0,
                                   atol=1e-12 * max(1.0, np.abs(c).max()))
        assert problem.equality_active == (mode == "hard")
        if mode == "hard":
            np.testing.assert_allclose(problem.equality_matrix, chain_rows, atol=1e-13)
            np.testing.assert_allclose(problem.equality_rhs, chain_rate, atol=1e-13)
            np.testing.assert_array_equal(problem.lower[-6:], problem.upper[-6:])
        # bounds: the position and velocity limits one by one
        q_active = np.clip(q, backend.description.lower, backend.description.upper)[backend.active]
        lower, upper = np.empty(backend.n), np.empty(backend.n)
        backend.position_limits.compute_bounds(q_active, backend.config.dt, lower, upper)
        backend.velocity_limits.intersect(lower, upper)
        np.testing.assert_allclose(problem.bound_lower, lower, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(problem.bound_upper, upper, rtol=1e-12, atol=1e-12)
        left, right = backend.states
        hand_errors = [task.compute_error(state)
                       for task, state in zip(backend.hand_tasks, (left, right))]
        relative_error = backend.relative.compute_error(left, right)
        reference_errors = [np.linalg.norm(part) for e in (*hand_errors, relative_error)
                            for part in (e[:3], e[3:])]
        np.testing.assert_allclose(backend.tracking_errors(), reference_errors, atol=1e-13)


def test_relative_references_are_the_right_hand_in_the_left_and_its_rate():
    """HandReferences.update_relative against pinocchio's SE3 and central differences of
    the relative pose along the hands' twists (large twists and offsets too)."""
    from qpdual.control.config import HandReferences

    rng = np.random.default_rng(44)
    h = 1e-6
    for scale in (0.1, 3.0):
        refs = HandReferences(
            left_position=rng.normal(scale=scale, size=3), left_rotation=pin.exp3(rng.normal(size=3)),
            left_velocity=rng.normal(scale=scale, size=6),
            right_position=rng.normal(scale=scale, size=3), right_rotation=pin.exp3(rng.normal(size=3)),
            right_velocity=rng.normal(scale=scale, size=6))
        refs.update_relative()
        left = pin.SE3(refs.left_rotation, refs.left_position)
        right = pin.SE3(refs.right_rotation, refs.right_position)
        relative = left.actInv(right)
        np.testing.assert_allclose(refs.relative_position, relative.translation, atol=1e-14)
        np.testing.assert_allclose(refs.relative_rotation, relative.rotation, atol=1e-14)

        def relative_at(t):
            moved = [(p + t * v[:3], pin.exp3(t * v[3:]) @ R) for p, R, v in (
                (refs.left_position, refs.left_rotation, refs.left_velocity),
                (refs.right_position, refs.right_rotation, refs.right_velocity))]
            (pL, RL), (pR, RR) = moved
            return RL.T @ (pR - pL), RL.T @ RR

        (p_plus, R_plus), (p_minus, R_minus) = relative_at(h), relative_at(-h)
        rate = np.r_[(p_plus - p_minus) / (2 * h), pin.log3(R_plus @ R_minus.T) / (2 * h)]
        np.testing.assert_allclose(refs.relative_velocity, rate, atol=1e-7 * scale ** 2)
