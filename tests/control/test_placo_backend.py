"""Backend (b) PlaCo: the same problem as backend (a), what it refuses, what the status reads."""

import numpy as np
import pinocchio as pin
import pytest

from qpdual.control.backends.pinocchio_qp import PinocchioQPBackend, controller_joint_limits
from qpdual.control.backends.placo_backend import PlacoBackend
from qpdual.control.config import ControllerConfig, HandReferences, default_solver
from qpdual.control.controller import DualArmController
from qpdual.control.qp import SolverFailedError
from qpdual.resources import icub_urdf
from qpdual.robot import icub

DT = 1e-3


@pytest.fixture(scope="module")
def kinematics():
    model = pin.buildModelFromUrdf(str(icub_urdf()))
    frames = [model.getFrameId(icub.HAND_FRAMES[side]) for side in ("left", "right")]
    return model, model.createData(), frames


def hand_poses(kinematics, q):
    model, data, frames = kinematics
    pin.framesForwardKinematics(model, data, q)
    return [data.oMf[frame].copy() for frame in frames]


def errors_at(kinematics, q, refs):
    """The six status norms at ``q``, from pinocchio's forward kinematics."""
    TL, TR = hand_poses(kinematics, q)
    relative = TL.actInv(TR)
    return np.array([
        np.linalg.norm(TL.translation - refs.left_position),
        np.linalg.norm(pin.log3(TL.rotation @ refs.left_rotation.T)),
        np.linalg.norm(TR.translation - refs.right_position),
        np.linalg.norm(pin.log3(TR.rotation @ refs.right_rotation.T)),
        np.linalg.norm(relative.translation - refs.relative_position),
        np.linalg.norm(pin.log3(relative.rotation @ refs.relative_rotation.T))])


def offset_references(kinematics, q, rng, twists=True):
    TL, TR = hand_poses(kinematics, q)
    refs = HandReferences(
        left_position=TL.translation + [0.02, -0.01, 0.01],
        left_rotation=TL.rotation @ pin.exp3(np.array([0.1, 0.0, -0.05])),
        left_velocity=rng.normal(scale=0.1, size=6) if twists else np.zeros(6),
        right_position=TR.translation + [-0.01, 0.02, 0.0],
        right_rotation=TR.rotation @ pin.exp3(np.array([0.0, 0.08, 0.0])),
        right_velocity=rng.normal(scale=0.1, size=6) if twists else np.zeros(6))
    refs.update_relative()
    return refs


def pinocchio_backend(**options):
    return PinocchioQPBackend(ControllerConfig(**options), grasp_axis=np.array([0.0, 0.0, -1.0]))


def placo_backend(**options):
    return PlacoBackend(ControllerConfig(backend="placo", **options),
                        grasp_axis=np.array([0.0, 0.0, -1.0]))


def test_tracking_errors_are_those_of_the_input_configuration_as_in_backend_a(
        kinematics, grasp_configuration):
    options = dict(relative_task=True, closed_chain="off", linear_constraints=False)
    backend, reference = placo_backend(**options), pinocchio_backend(**options)
    _, upper = controller_joint_limits(backend.description, backend.config.position_limit_margin)
    rng = np.random.default_rng(7)
    q = grasp_configuration.copy()
    q[0] = upper[0] + 0.05  # outside the limits: measured at q itself, as backend (a) does
    refs = offset_references(kinematics, q, rng)
    velocity = backend.solve(q, refs)
    reference.solve(q, refs)
    measured = np.array(backend.tracking_errors())
    np.testing.assert_allclose(measured, errors_at(kinematics, q, refs), atol=1e-12)
    np.testing.assert_allclose(measured, reference.tracking_errors(), atol=1e-12)
    # Discriminative: the solved configuration has other errors.
    solved = errors_at(kinematics, q + DT * velocity, refs)
    assert np.abs(solved - measured).max() > 1e-6
    # Read again: the same (nothing moved PlaCo's frames in between).
    assert backend.tracking_errors() == tuple(measured.tolist())


def test_tracking_errors_after_a_failed_solve_are_those_of_its_input(kinematics,
                                                                    grasp_configuration):
    backend = PlacoBackend(ControllerConfig(), grasp_axis=np.array([0.0, 0.0, -1.0]))
    q = grasp_configuration.copy()
    backend.solve(q, offset_references(kinematics, q, np.random.default_rng(1), twists=False),
                  closed_chain_mode="soft")
    q[8] -= 0.01  # left wrist pitch: inside the limits, outside the linear rows
    refs = offset_references(kinematics, q, np.random.default_rng(2))
    refs.relative_position = refs.relative_position + [0.05, 0.0, 0.0]  # hard: infeasible
    with pytest.raises(SolverFailedError):
        backend.solve(q, refs)
    np.testing.assert_allclose(backend.tracking_errors(), errors_at(kinematics, q, refs),
                               atol=1e-12)


def chain_consistent(refs, q, kinematics):
    """``refs`` with the right hand moved so that the relative reference is the measured
    relative pose at ``q`` and the hands move rigidly (the hard closed chain is feasible)."""
    TL, TR = hand_poses(kinematics, q)
    relative = TL.actInv(TR)
    refs.right_position = refs.left_position + refs.left_rotation @ relative.translation
    refs.right_rotation = refs.left_rotation @ relative.rotation
    velocity = refs.left_velocity.copy()
    velocity[:3] += np.cross(velocity[3:], refs.right_position - refs.left_position)
    refs.right_velocity = velocity
    refs.update_relative()
    return refs


GAINS = dict(hand_gain=10.0, max_feedback_speed=0.05, closed_chain_gain=20.0, posture_gain=5.0,
             posture_weight=1e-3)


@pytest.mark.parametrize("options", [
    dict(dt=1e-2), dict(dt=1e-3), dict(dt=1e-2, **GAINS), dict(dt=1e-2, lock_torso=True),
    dict(dt=1e-2, closed_chain="soft"), dict(dt=1e-2, relative_task=True)],
    ids=["dt10ms", "dt1ms", "other-gains", "torso-locked", "soft-chain", "relative-task"])
def test_placo_and_pinocchio_backends_command_the_same_velocity_within_1e_5_rad_per_s(
        kinematics, grasp_configuration, options):
    """Issue 16: the old PlaCo backend (position targets, PlaCo's own limits) was 1.7e-2 rad
    apart per tick at dt = 0.01. Hand position errors, twists, limits (the grasp posture has
    joints at the iCub's linear rows): the same problem, solver tolerance apart."""
    a, b = pinocchio_backend(**options), placo_backend(**options)
    rng = np.random.default_rng(11)
    worst, active_limits = 0.0, 0
    for _ in range(8):
        q = grasp_configuration + rng.normal(scale=0.002, size=17)
        refs = offset_references(kinematics, q, rng)
        refs.left_rotation, refs.right_rotation = hand_poses(kinematics, q)[0].rotation, \
            hand_poses(kinematics, q)[1].rotation
        refs = chain_consistent(refs, q, kinematics)
        va, vb = a.solve(q, refs), b.solve(q, refs)
        worst = max(worst, float(np.abs(va - vb).max()))
        np.testing.assert_allclose(b.tracking_errors(), a.tracking_errors(), atol=1e-12)
        bounds = a.problem.bounds[:, :a.stacked_limits.size]
        rows = a.stacked_limits.matrix @ va[a.active]
        active_limits += int(np.sum(np.isclose(rows, bounds[0], atol=1e-9)
                                    | np.isclose(rows, bounds[1], atol=1e-9)))
    assert worst <= 1e-5, worst
    assert active_limits > 0  # the limits were part of the problem, not idle


def test_rotation_errors_are_weighed_differently_by_placo_but_stay_within_1e_3_rad_per_s(
        kinematics, grasp_configuration):
    """The one documented difference: PlaCo weighs the rotation residual in omega, backend
    (a) through Jlog(E) E^T; equal at zero error, a small gap at 3 degrees."""
    a, b = pinocchio_backend(dt=1e-2), placo_backend(dt=1e-2)
    rng = np.random.default_rng(5)
    q = grasp_configuration
    refs = chain_consistent(offset_references(kinematics, q, rng), q, kinematics)
    gap = float(np.abs(a.solve(q, refs) - b.solve(q, refs)).max())
    assert 1e-6 < gap <= 1e-3, gap


def test_the_gains_set_placos_targets_measured_pose_moved_by_the_commanded_twist(
        kinematics, grasp_configuration):
    config = dict(dt=1e-2, hand_gain=10.0, max_feedback_speed=0.05, closed_chain="off")
    backend = placo_backend(**config)
    q = grasp_configuration
    rng = np.random.default_rng(3)
    refs = offset_references(kinematics, q, rng)
    before = {name: getattr(refs, name).copy() for name in (
        "left_position", "left_rotation", "left_velocity", "right_position",
        "right_rotation", "right_velocity", "relative_position", "relative_rotation",
        "relative_velocity")}
    first = backend.solve(q, refs)
    for name, value in before.items():
        np.testing.assert_array_equal(getattr(refs, name), value, err_msg=name)
    for T, task, side in zip(hand_poses(kinematics, q), backend.hand_tasks, ("left", "right")):
        error = T.translation - getattr(refs, f"{side}_position")
        gain = min(10.0, 0.05 / np.linalg.norm(error))  # saturated at 5 cm/s here
        assert gain < 10.0
        twist = getattr(refs, f"{side}_velocity")
        np.testing.assert_allclose(task.T_world_frame[:3, 3],
                                   T.translation + 1e-2 * (twist[:3] - gain * error), atol=1e-12)
        E = T.rotation @ getattr(refs, f"{side}_rotation").T
        omega = E @ twist[3:] - gain * pin.log3(E)
        np.testing.assert_allclose(task.T_world_frame[:3, :3],
                                   pin.exp3(1e-2 * omega) @ T.rotation, atol=1e-12)
    # A new array every tick, never a view of PlaCo's memory.
    second = backend.solve(q, refs)
    assert not np.shares_memory(first, second)
    np.testing.assert_array_equal(first, second)
    first[:] = np.nan
    np.testing.assert_array_equal(backend.solve(q, refs), second)


@pytest.mark.parametrize("option, value", [
    ("max_obstacle_rows", 16), ("obstacle_clearance", True), ("solver", "osqp"),
    ("solver_settings", {"eps_abs": 1e-9}), ("direct", False)])
def test_an_option_placo_cannot_honour_is_refused_at_construction_naming_it(option, value):
    with pytest.raises(ValueError, match=f"config.{option}.*backend 'placo'"):
        ControllerConfig(backend="placo", **{option: value})


def test_placo_defaults_have_no_obstacle_rows_and_pinocchio_keeps_its_own():
    placo_config, pinocchio_config = ControllerConfig(backend="placo"), ControllerConfig()
    assert (placo_config.obstacle_clearance, placo_config.max_obstacle_rows,
            placo_config.solver) == (False, 0, None)
    assert (pinocchio_config.obstacle_clearance, pinocchio_config.max_obstacle_rows,
            pinocchio_config.solver) == (True, 8, default_solver())


def test_obstacles_given_to_the_placo_backend_are_an_error_naming_the_backend(
        grasp, grasp_configuration):
    controller = DualArmController(grasp=grasp, config=ControllerConfig(backend="placo"))
    controller.step(grasp_configuration, np.zeros(17), {"obstacles": None}, 0.0)  # none: fine
    with pytest.raises(ValueError, match="backend 'placo' keeps no obstacle clearance"):
        controller.step(grasp_configuration, np.zeros(17),
                        {"obstacles": np.array([[-0.3, 0.0, 0.0, 0.02]])}, 0.01)


def test_the_c_targets_equal_their_python_specification_including_near_pi(
        kinematics, grasp_configuration):
    from qpdual import kernels

    if not kernels.AVAILABLE or not hasattr(kernels._module, "placo_targets"):
        pytest.skip(f"compiled kernels without placo_targets: {kernels.UNAVAILABLE_REASON}")
    options = dict(dt=1e-2, closed_chain="off", relative_task=True)
    c, python = placo_backend(kernels="c", **options), placo_backend(kernels="python", **options)
    assert c._targets_kernel is not None and python._targets_kernel is None
    rng = np.random.default_rng(2)
    for k in range(6):
        q = grasp_configuration + rng.normal(scale=0.002, size=17)
        refs = offset_references(kinematics, q, rng)
        if k == 5:  # a rotation error of pi - 1e-4: the kernel hands it to Python
            refs.left_rotation = (hand_poses(kinematics, q)[0].rotation
                                  @ pin.exp3(np.array([0.0, 0.0, np.pi - 1e-4])))
            refs.update_relative()
        np.testing.assert_allclose(c.solve(q, refs), python.solve(q, refs), rtol=0, atol=1e-12)
        np.testing.assert_allclose(c._target_data, python._target_data, rtol=0, atol=1e-12)
        np.testing.assert_allclose(c.tracking_errors(), python.tracking_errors(), rtol=0, atol=1e-12)
    assert c.tracking_errors()[1] > np.pi - 1e-3  # the near-pi branch was reached
