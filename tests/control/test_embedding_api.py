"""The embedding API as another stack would use it (no simulator)."""

import numpy as np
import pytest

import qpdual.control as control
from qpdual.robot import icub

from control_fixtures import PARCEL_CENTER, PARCEL_WIDTH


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
                                           config=control.ControllerConfig(dt=1e-3, lock_torso=True))
    q, dq = grasp_configuration_torso_locked.copy(), np.zeros(17)
    for k in range(300):
        command, status = controller.step(q, dq, {}, k * 1e-3)
        q, dq = command.position, command.velocity
    np.testing.assert_array_equal(q[:3], grasp_configuration_torso_locked[:3])
    assert np.abs(dq[3:]).max() > 0.0 and status.ok
    assert len(icub.JOINT_NAMES) == 17


class CountingPoseSkill:
    """An absolute skill that reports a pose moving at 0.1 m/s along y and counts its calls."""

    def __init__(self):
        self.calls = 0

    def object_motion(self, t, sensors):
        self.calls += 1
        return control.ObjectMotion(np.array([0.0, 0.1, 0.0, 0.0, 0.0, 0.0]),
                                    PARCEL_CENTER + np.array([0.0, 0.1 * t, 0.0]), np.eye(3))


def test_set_weights_skips_zero_weight_skills_and_reactivation_does_not_jump(grasp_configuration):
    grasp = control.Grasp.palms_facing(PARCEL_CENTER, width=PARCEL_WIDTH)
    mover = CountingPoseSkill()
    squeeze_calls = []
    squeeze = control.GraspMaintenance(lambda t, sensors: squeeze_calls.append(t) or 0.0)
    controller = control.DualArmController(grasp=grasp, skills=[(mover, 1.0), (squeeze, 1.0)],
                                           config=control.ControllerConfig(dt=1e-3))
    q, dq = grasp_configuration.copy(), np.zeros(17)
    positions = []
    for k in range(300):
        if k == 100:
            controller.set_weights(absolute=[0.0], relative=[0.0])
        if k == 200:
            controller.set_weights(absolute=[1.0], relative=[1.0])
        command, status = controller.step(q, dq, {}, k * 1e-3)
        q, dq = command.position, command.velocity
        positions.append(controller.object_reference[0])
    assert mover.calls == 200 and len(squeeze_calls) == 200  # not evaluated at weight 0
    steps = np.linalg.norm(np.diff(positions, axis=0), axis=1)
    # 0.1 mm per tick while active, frozen while off, and no jump when it comes back
    # (the first pose after re-activation only re-anchors: one tick without motion).
    np.testing.assert_allclose(steps[:99], 1e-4, rtol=1e-9)
    np.testing.assert_array_equal(steps[99:200], 0.0)
    np.testing.assert_allclose(steps[200:], 1e-4, rtol=1e-9)
    assert controller.absolute[0] == (mover, 1.0) and controller.relative[0] == (squeeze, 1.0)


def test_set_weights_rejects_wrong_lengths_and_non_finite_weights():
    grasp = control.Grasp.palms_facing(PARCEL_CENTER, width=PARCEL_WIDTH)
    controller = control.DualArmController(grasp=grasp, skills=[(CountingPoseSkill(), 1.0)])
    with pytest.raises(ValueError, match=r"absolute: expected 1 weights"):
        controller.set_weights(absolute=[1.0, 0.0])
    with pytest.raises(ValueError, match=r"absolute\[0\]: weight must be finite"):
        controller.set_weights(absolute=[np.nan])
    with pytest.raises(ValueError, match=r"relative: expected 0 weights"):
        controller.set_weights(relative=[1.0])
    controller.set_weights(absolute=(0.5,))
    assert controller.absolute[0][1] == 0.5


# --- ControllerConfig: documented, typed, 100 Hz by default --------------------------------

def test_config_default_period_is_the_100_hz_control_rate():
    assert control.ControllerConfig().dt == 0.01


def test_help_of_the_config_documents_every_field_with_its_default():
    import dataclasses
    doc = control.ControllerConfig.__doc__
    for field in dataclasses.fields(control.ControllerConfig):
        assert f"        {field.name} :" in doc, field.name
    assert "max_feedback_speed : float, m/s, default 0.2" in doc
    assert "dt : float, s, default 0.01" in doc


@pytest.mark.parametrize("options, message", [
    ({"hand_gain": "50"}, r"config\.hand_gain: expected a number .*got '50' \(str\)"),
    ({"dt": None}, r"config\.dt: expected a number"),
    ({"lock_torso": "yes"}, r"config\.lock_torso: expected True or False"),
    ({"backend": "mujoco"}, r"config\.backend: expected one of 'pinocchio', 'placo'"),
    ({"kernels": "fortran"}, r"config\.kernels: expected one of 'auto', 'c', 'python'"),
    ({"max_feedback_speed": float("nan")}, r"config\.max_feedback_speed: expected a value > 0"),
    ({"closed_chain_rotation_weight": -1.0}, r"config\.closed_chain_rotation_weight"),
    ({"rest_posture": (0.0, float("nan"))}, r"config\.rest_posture: expected finite"),
    ({"solver": 3}, r"config\.solver: expected a solver name"),
])
def test_config_refuses_a_wrong_type_naming_the_field(options, message):
    with pytest.raises(ValueError, match=message):
        control.ControllerConfig(**options)


def test_rest_posture_of_the_wrong_length_is_refused_naming_the_robot():
    config = control.ControllerConfig(rest_posture=(0.0,) * 16)
    with pytest.raises(ValueError, match=r"config\.rest_posture: expected 17 joint values .*"
                                         r"robot 'icub', got 16"):
        control.PinocchioQPBackend(config)


def test_config_choices_are_literals_in_the_annotations():
    from typing import get_args, get_type_hints
    from qpdual.control import config
    hints = get_type_hints(config.ControllerConfig)
    assert get_args(hints["closed_chain"]) == ("hard", "soft", "off")
    assert get_args(hints["backend"]) == ("pinocchio", "placo")
    assert get_args(hints["kernels"]) == ("auto", "c", "python")


def test_the_bundled_dh_table_is_read_once_and_cannot_be_altered():
    assert icub.load_dh_table() is icub.load_dh_table()
    with pytest.raises(ValueError):
        icub.load_dh_table().H0[0, 0] = 2.0
    lower, upper = icub.joint_limits()
    lower[:] = 0.0  # a caller's copy: the next call is unchanged
    assert icub.joint_limits()[0][0] < 0.0


# --- obstacles: one source of truth, sensors["obstacles"] ----------------------------------

def _roll_dmp_skill(sensors, explicit=None, ticks=120):
    from qpdual.dual_arm.rollout import DMPObjectSkill
    from qpdual.skills.dmp import DMP
    from qpdual.skills.obstacle_avoidance import ObstacleAvoidance
    skill = DMPObjectSkill(DMP(n_dims=3, n_basis=10), ObstacleAvoidance(1000.0, 20.0 / np.pi),
                           max_obstacles=2)
    if explicit is not None:
        skill.set_obstacle(0, explicit)
    skill.start(0.0, [0.0, 0.0, 0.0], [0.2, 0.0, 0.0], tau=1.0)
    path = [skill.object_motion(k * 0.01, sensors).position for k in range(1, ticks)]
    return np.array(path)


def test_dmp_skill_avoids_the_obstacles_of_the_sensors_as_if_set_explicitly():
    centre = np.array([0.1, 0.01, 0.0])
    rows = np.array([[np.nan] * 4, [*centre, 0.03]])  # an empty slot, then the sphere
    from_sensors = _roll_dmp_skill({"obstacles": rows})
    explicit = _roll_dmp_skill({}, explicit=centre)
    free = _roll_dmp_skill({})
    np.testing.assert_allclose(from_sensors, explicit, atol=1e-12)
    assert np.abs(from_sensors - free).max() > 1e-3  # the obstacle did bend the path


def test_dmp_skill_reads_moving_obstacle_rows_with_velocities():
    """(m, 7) rows (the sphere's velocity appended, as the controller takes them): the
    skill steers around the same centres as with (m, 4) rows; several rows, and more rows
    than slots (the first finite ones are used)."""
    centres = np.array([[0.1, 0.01, 0.0], [0.15, -0.02, 0.01], [0.3, 0.3, 0.3]])
    four = np.c_[centres, np.full(3, 0.03)]
    seven = np.c_[four, np.tile([0.0, 0.2, -0.1], (3, 1))]
    with_velocity = _roll_dmp_skill({"obstacles": seven})
    np.testing.assert_allclose(with_velocity, _roll_dmp_skill({"obstacles": four}), atol=1e-12)
    two = _roll_dmp_skill({"obstacles": four[:2]})
    np.testing.assert_allclose(with_velocity, two, atol=1e-12)  # 2 slots: the third unused
    assert np.abs(with_velocity - _roll_dmp_skill({})).max() > 1e-3


def test_dmp_skill_tabulates_the_forcing_term_when_built_not_on_its_first_tick():
    """Building a fitted DMP's forcing table took 12 ms here (a 100 Hz period and more):
    the roll-out skill builds it before the run, so the transport's first tick does not
    stall (it was the one 12-17 ms tick of every ROS 2 benchmark run). The roll-out is
    the same either way."""
    from qpdual.dual_arm.rollout import DMPObjectSkill
    from qpdual.skills.dmp import DMP

    t = np.linspace(0.0, 1.0, 101)
    y = np.c_[0.2 * t**2, 0.05 * np.sin(3 * t), 0.0 * t]

    def fitted():
        return DMP(n_dims=3, n_basis=20).fit(t, y)

    lazy = fitted()
    assert lazy._table is None  # a bare DMP builds it on its first step
    skill = DMPObjectSkill(fitted())
    assert skill.dmp._table is not None and len(skill.dmp._table) > 10_000
    DMP(n_dims=3, n_basis=20).prepare()  # not fitted: nothing to tabulate, no error
    skill.start(0.0, [0.0, 0.0, 0.0], [0.2, 0.0, 0.0], tau=1.0)
    lazy.reset(np.zeros(3), np.array([0.2, 0.0, 0.0]), tau=1.0)
    for k in range(1, 50):
        position = skill.object_motion(k * 0.01, {}).position
        lazy.step(k * 0.01 - (k - 1) * 0.01)  # the skill's own tick from its clock
        np.testing.assert_allclose(position, lazy.y, rtol=0, atol=1e-15)


def test_dmp_skill_with_explicit_obstacles_ignores_the_sensors():
    from qpdual.dual_arm.rollout import DMPObjectSkill
    from qpdual.skills.dmp import DMP
    from qpdual.skills.obstacle_avoidance import ObstacleAvoidance
    rows = np.array([[0.1, 0.01, 0.0, 0.03]])
    skill = DMPObjectSkill(DMP(n_dims=3, n_basis=10), ObstacleAvoidance(1000.0, 20.0 / np.pi))
    skill.set_obstacle(0, None)  # the caller places the obstacles itself: none
    skill.start(0.0, [0.0, 0.0, 0.0], [0.2, 0.0, 0.0], tau=1.0)
    path = np.array([skill.object_motion(k * 0.01, {"obstacles": rows}).position
                     for k in range(1, 120)])
    np.testing.assert_allclose(path, _roll_dmp_skill({}), atol=1e-12)


# --- the public IK-step layer -------------------------------------------------------------

def _references_at(backend, q, shift):
    """The current hand poses moved by ``shift`` (3,) m, as HandReferences."""
    left, right = backend.hand_poses(q)
    references = control.HandReferences(
        left_position=left.translation + shift, left_rotation=left.rotation,
        right_position=right.translation + shift, right_rotation=right.rotation)
    references.update_relative()
    return references


def test_ik_step_is_exported_and_derives_the_palms_facing_grasp_axis(grasp_configuration):
    assert {"PinocchioQPBackend", "PlacoBackend", "QPProblem"} <= set(control.__all__)
    derived = control.PinocchioQPBackend(control.ControllerConfig())
    explicit = control.PinocchioQPBackend(control.ControllerConfig(),
                                          grasp_axis=np.array([0.0, 0.0, -1.0]))
    from_grasp = control.PinocchioQPBackend(
        control.ControllerConfig(), grasp=control.Grasp.palms_facing(PARCEL_CENTER, PARCEL_WIDTH))
    np.testing.assert_allclose(derived.closed_chain.grasp_axis, [0.0, 0.0, -1.0], atol=1e-15)
    references = _references_at(derived, grasp_configuration, np.array([0.0, 0.01, 0.0]))
    dq = derived.solve(grasp_configuration, references)
    np.testing.assert_array_equal(dq, explicit.solve(grasp_configuration, references))
    np.testing.assert_array_equal(dq, from_grasp.solve(grasp_configuration, references))
    assert np.abs(dq).max() > 1e-3  # a 1 cm shift asks a real motion
    placo = control.PlacoBackend(control.ControllerConfig(backend="placo"))
    assert np.abs(placo.solve(grasp_configuration, references) - dq).max() < 1e-3


def test_infinite_feedback_speed_removes_the_saturation(grasp_configuration):
    far = np.array([0.0, 0.05, 0.0])  # 5 cm: 50/s * 0.05 m = 2.5 m/s asked, > 0.2 m/s
    steps = {}
    for speed in (0.2, float("inf")):
        backend = control.PinocchioQPBackend(control.ControllerConfig(
            max_feedback_speed=speed, closed_chain="off", obstacle_clearance=False,
            max_obstacle_rows=0))
        references = _references_at(backend, grasp_configuration, far)
        steps[speed] = np.abs(backend.solve(grasp_configuration, references)).max()
    # unsaturated, a joint hits its velocity limit; saturated at 0.2 m/s, none comes near
    assert steps[float("inf")] == pytest.approx(icub.VELOCITY_LIMIT, rel=1e-9)
    assert steps[0.2] < 0.65 * icub.VELOCITY_LIMIT


def test_closed_chain_weight_splits_into_position_and_rotation_weights(grasp_configuration):
    def softened(**weights):
        backend = control.PinocchioQPBackend(control.ControllerConfig(closed_chain="soft", **weights))
        backend.compose(grasp_configuration, _references_at(backend, grasp_configuration,
                                                            np.zeros(3)), "soft", None)
        rows = backend._rows[backend.problem.n_linear:backend.problem.n_linear + 6]
        return np.linalg.norm(rows, axis=1)

    single = softened(closed_chain_weight=400.0)
    both = softened(closed_chain_position_weight=400.0, closed_chain_rotation_weight=400.0)
    split = softened(closed_chain_weight=400.0, closed_chain_rotation_weight=4.0)
    np.testing.assert_allclose(single, both, rtol=1e-14)  # the old weight sets both
    np.testing.assert_allclose(split[:3], single[:3], rtol=1e-14)
    np.testing.assert_allclose(split[3:], single[3:] / 10.0, rtol=1e-12)  # sqrt(400/4)
    assert control.ControllerConfig(closed_chain_weight=7.0).closed_chain_weights == (7.0, 7.0)


def test_soft_chain_weights_agree_between_the_kernels_and_the_task_objects(grasp_configuration):
    fast, readable = (control.PinocchioQPBackend(control.ControllerConfig(
        kernels=kernels, closed_chain_position_weight=300.0, closed_chain_rotation_weight=3.0))
        for kernels in ("c", "python"))
    references = _references_at(fast, grasp_configuration, np.array([0.0, 0.01, 0.005]))
    np.testing.assert_allclose(
        fast.solve(grasp_configuration, references, closed_chain_mode="soft"),
        readable.solve(grasp_configuration, references, closed_chain_mode="soft"), atol=1e-9)


def test_first_tick_anchors_a_skill_pose_at_the_grasp_as_documented(grasp_configuration):
    grasp = control.Grasp.palms_facing(PARCEL_CENTER, width=PARCEL_WIDTH)
    offset = np.array([0.0, 0.03, 0.0])  # the skill starts 3 cm away from the held parcel
    carry = control.MinimumJerkObjectTrajectory(PARCEL_CENTER + offset,
                                                PARCEL_CENTER + offset + [0.0, 0.05, 0.0], 1.0)
    controller = control.DualArmController(grasp=grasp, skills=[(carry, 1.0)],
                                           config=control.ControllerConfig())
    q, dq = grasp_configuration.copy(), np.zeros(17)
    t0 = 0.2
    for k in range(30):
        command, _ = controller.step(q, dq, {}, t0 + 0.01 * k)
        q, dq = command.position, command.velocity
        expected = PARCEL_CENTER + carry.pose(t0 + 0.01 * k)[0] - carry.pose(t0)[0]
        np.testing.assert_allclose(controller.object_reference[0], expected, atol=1e-12)
