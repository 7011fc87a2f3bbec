"""Backend (b) PlaCo: what one solve hands PlaCo and what the status reads back."""

import numpy as np
import pinocchio as pin
import pytest

from qpdual.control.backends.pinocchio_qp import controller_joint_limits
from qpdual.control.backends.placo_backend import PlacoBackend
from qpdual.control.config import ControllerConfig, HandReferences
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


def test_tracking_errors_are_those_of_the_input_configuration_not_the_solved_one(
        kinematics, grasp_configuration):
    backend = PlacoBackend(ControllerConfig(relative_task=True, closed_chain="off",
                                            linear_constraints=False),
                           grasp_axis=np.array([0.0, 0.0, -1.0]))
    lower, upper = controller_joint_limits(backend.config.position_limit_margin)
    rng = np.random.default_rng(7)
    q = grasp_configuration.copy()
    q[0] = upper[0] + 0.05  # outside the limits: PlaCo starts from (and measures at) the projection
    refs = offset_references(kinematics, q, rng)
    velocity = backend.solve(q, refs)
    q_projected = np.clip(q, lower, upper)
    measured = np.array(backend.tracking_errors())
    np.testing.assert_allclose(measured, errors_at(kinematics, q_projected, refs), atol=1e-12)
    # Discriminative: the solved configuration has other errors.
    solved = errors_at(kinematics, q_projected + DT * velocity, refs)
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


def test_targets_are_the_references_advanced_one_tick_and_references_stay_untouched(
        kinematics, grasp_configuration):
    backend = PlacoBackend(ControllerConfig(relative_task=True, closed_chain="off"),
                           grasp_axis=np.array([0.0, 0.0, -1.0]))
    q = grasp_configuration
    rng = np.random.default_rng(3)
    moving = offset_references(kinematics, q, rng)
    moving.right_velocity[3:] = 0.0  # linear only
    moving.update_relative()
    still = offset_references(kinematics, q, rng, twists=False)
    for refs in (moving, still, moving, still):  # a still tick after a moving one: no stale target
        before = {name: getattr(refs, name).copy() for name in (
            "left_position", "left_rotation", "left_velocity", "right_position",
            "right_rotation", "right_velocity", "relative_position", "relative_rotation",
            "relative_velocity")}
        first = backend.solve(q, refs)
        for name, value in before.items():
            np.testing.assert_array_equal(getattr(refs, name), value, err_msg=name)
        targets = (backend.hand_tasks[0].T_world_frame, backend.hand_tasks[1].T_world_frame,
                   backend.relative.T_a_b)
        for target, side in zip(targets, ("left", "right", "relative")):
            twist = getattr(refs, f"{side}_velocity")
            np.testing.assert_allclose(
                target[:3, 3], getattr(refs, f"{side}_position") + DT * twist[:3], atol=1e-15)
            np.testing.assert_allclose(
                target[:3, :3], pin.exp3(DT * twist[3:]) @ getattr(refs, f"{side}_rotation"),
                atol=1e-15)
        # A new array every tick, never a view of PlaCo's memory.
        second = backend.solve(q, refs)
        assert not np.shares_memory(first, second)
        np.testing.assert_array_equal(first, second)
        first[:] = np.nan
        np.testing.assert_array_equal(backend.solve(q, refs), second)
