"""Safety: limits always hold, graceful degradation with status, clear errors on bad input."""

import numpy as np
import pytest

from qpdual.control.config import ControllerConfig
from qpdual.control.controller import DualArmController, Grasp, StatusCode
from qpdual.dual_arm.skill_sources import MinimumJerkObjectTrajectory, ObjectMotion
from qpdual.robot import icub

from control_fixtures import PARCEL_CENTER, PARCEL_WIDTH

DT = 1e-3


def roll_out(controller, q, ticks, sensors=None):
    dq = np.zeros(17)
    lower, upper = icub.joint_limits()
    previous = dq
    statuses = []
    for k in range(ticks):
        command, status = controller.step(q, dq, sensors or {}, k * DT)
        assert np.all(np.isfinite(command.velocity)) and np.all(np.isfinite(command.position))
        assert np.all(command.position >= lower) and np.all(command.position <= upper)
        assert np.all(np.abs(command.velocity) <= icub.VELOCITY_LIMIT)
        # Never a jump: the command changes by at most max_acceleration * dt per tick.
        # (the exact projection onto the iCub's linear rows may add a hair to it)
        assert np.abs(command.velocity - previous).max() <= 1.05 * controller.config.max_acceleration * DT
        assert icub.arm_constraint_violation(command.position[3:10]) <= 1e-12
        assert icub.arm_constraint_violation(command.position[10:17]) <= 1e-12
        previous = command.velocity
        q, dq = command.position, command.velocity
        statuses.append(status)
    return q, statuses


def test_out_of_reach_object_motion_stops_the_hands_keeps_the_grasp_and_says_so(
        grasp, grasp_configuration):
    far = MinimumJerkObjectTrajectory(PARCEL_CENTER, PARCEL_CENTER + np.array([-0.5, 0.4, 0.4]), 1.0)
    controller = DualArmController(grasp=grasp, skills=[(far, 1.0)], config=ControllerConfig(dt=DT))
    _, statuses = roll_out(controller, grasp_configuration, 2000)
    degraded = [s for s in statuses if s.code == StatusCode.TRACKING_DEGRADED]
    assert degraded and set(degraded[-1].culprits) <= {"left_hand_task", "right_hand_task"}
    assert statuses[-1].left_position_error > 0.05  # really out of reach
    # The hand tasks took the slack; the grasp geometry held.
    assert max(s.relative_position_error for s in statuses) < 1e-3
    assert max(s.relative_orientation_error for s in statuses) < np.deg2rad(0.2)


def test_infeasible_closed_chain_is_softened_and_the_conflicting_limits_are_named(grasp):
    # Start far from the grasp geometry with a hard closed chain: closing the relative
    # error at the chain's gain needs more than the velocity limits allow.
    controller = DualArmController(grasp=grasp, config=ControllerConfig(dt=DT))
    _, statuses = roll_out(controller, icub.nominal_configuration(), 50)
    assert statuses[0].code == StatusCode.CLOSED_CHAIN_SOFTENED
    assert statuses[0].culprits[0] == "closed_chain"
    assert "joint_position_limits/joint_velocity_limits" in statuses[0].culprits


def test_stretched_arms_near_singularity_stay_bounded_and_stop_moving(grasp_configuration):
    # Hands asked 1 m in front of the robot: both arms straighten (singular).
    far_grasp = Grasp.palms_facing(np.array([-1.0, 0.0, 0.1]), PARCEL_WIDTH)
    controller = DualArmController(grasp=far_grasp, config=ControllerConfig(dt=DT, closed_chain="off"))
    q, _ = roll_out(controller, grasp_configuration, 3000)
    command, _ = controller.step(q, np.zeros(17), {}, 3.0)
    assert np.abs(command.velocity).max() < 0.05  # settled, no chattering at the singularity


def test_joint_slightly_past_its_limit_is_handled_by_every_solver(grasp, grasp_configuration):
    lower, upper = icub.joint_limits()
    for solver in ("goldfarb_idnani", "daqp", "proxqp", "osqp", "quadprog", "clarabel", "piqp"):
        q = grasp_configuration.copy()
        q[6] = upper[6] + 2e-7
        q[13] = lower[13] - 2e-7
        hold = MinimumJerkObjectTrajectory(PARCEL_CENTER, PARCEL_CENTER, 1.0)
        controller = DualArmController(grasp=grasp, skills=[(hold, 1.0)],
                                       config=ControllerConfig(dt=DT, solver=solver,
                                                               # goldfarb_idnani: direct only
                                                               direct=solver == "goldfarb_idnani",
                                                               closed_chain="off"))
        command, status = controller.step(q, np.zeros(17), {}, 0.0)
        assert status.code <= StatusCode.TRACKING_DEGRADED, (solver, status)
        assert command.position[6] <= upper[6] and command.position[13] >= lower[13]


def test_solver_failure_brakes_smoothly_to_a_safe_stop_and_says_so(grasp, grasp_configuration):
    config = ControllerConfig(dt=DT, solver="osqp", direct=False,
                              solver_settings={"max_iter": 1, "polishing": False, "verbose": False})
    controller = DualArmController(grasp=grasp, config=config)
    dq0 = np.full(17, 0.2)
    command, status = controller.step(grasp_configuration, dq0, {}, 0.0)
    assert status.code == StatusCode.SAFE_STOP and "solver" in status.culprits
    factor = 1.0 - DT / config.brake_time
    np.testing.assert_allclose(command.velocity, np.clip(dq0 * factor, -1, 1), atol=1e-6)


def test_skill_returning_nan_is_dropped_and_reported(grasp, grasp_configuration):
    class BrokenSkill:
        def object_motion(self, t, sensors):
            return ObjectMotion(np.full(6, np.nan))

    controller = DualArmController(grasp=grasp, skills=[(BrokenSkill(), 1.0)])
    command, status = controller.step(grasp_configuration, np.zeros(17), {}, 0.0)
    assert status.code == StatusCode.SKILL_OUTPUT_INVALID
    assert np.all(np.isfinite(command.velocity))


@pytest.mark.parametrize(
    "q, dq, sensors, t, message",
    [
        (np.zeros(16), np.zeros(17), {}, 0.0, r"q: expected shape \(17,\)"),
        ("nan-at-5", np.zeros(17), {}, 0.0, r"q: NaN or inf at index 5 \(l_shoulder_yaw\)"),
        (None, np.full(17, np.inf), {}, 0.0, r"dq: NaN or inf at index 0 \(torso_pitch\)"),
        (None, np.zeros(17), {"force": np.nan}, 0.0, r"sensors\['force'\]"),
        (None, np.zeros(17), [1, 2], 0.0, r"sensors: expected a mapping"),
        (None, np.zeros(17), {}, float("nan"), r"t: expected a finite time"),
    ],
    ids=["short_q", "nan_q", "inf_dq", "nan_sensor", "sensors_not_mapping", "nan_time"],
)
def test_bad_input_raises_a_clear_error_naming_the_argument(grasp, grasp_configuration, q, dq,
                                                            sensors, t, message):
    controller = DualArmController(grasp=grasp)
    if q is None:
        q = grasp_configuration
    elif isinstance(q, str):
        q = grasp_configuration.copy()
        q[5] = np.nan
    with pytest.raises(ValueError, match=message):
        controller.step(q, dq, sensors, t)


def test_time_must_increase_between_steps(grasp, grasp_configuration):
    controller = DualArmController(grasp=grasp)
    controller.step(grasp_configuration, np.zeros(17), {}, 1.0)
    with pytest.raises(ValueError, match="t: must increase"):
        controller.step(grasp_configuration, np.zeros(17), {}, 1.0)


def test_bad_configuration_is_rejected_naming_the_field():
    with pytest.raises(ValueError, match="config.dt"):
        ControllerConfig(dt=0.0)
    with pytest.raises(ValueError, match="config.closed_chain"):
        ControllerConfig(closed_chain="maybe")
    with pytest.raises(ValueError, match=r"skills\[0\]"):
        DualArmController(grasp=Grasp.palms_facing(PARCEL_CENTER, PARCEL_WIDTH),
                          skills=[(object(), 1.0)])


def test_controller_is_deterministic_and_has_no_shared_state(grasp, grasp_configuration):
    trajectory = MinimumJerkObjectTrajectory(PARCEL_CENTER, PARCEL_CENTER + 0.05, 0.2)
    runs = []
    for _ in range(2):
        controller = DualArmController(grasp=grasp, skills=[(trajectory, 1.0)], config=ControllerConfig(dt=DT))
        q, _ = roll_out(controller, grasp_configuration, 200)
        runs.append(q)
    np.testing.assert_array_equal(runs[0], runs[1])


def test_commands_stay_inside_the_limits_shrunk_by_the_margin_when_pushed_against_them(
        grasp, grasp_configuration):
    # Out-of-reach targets drive joints (a wrist, the shoulder pitch) onto their limits.
    lower, upper = icub.joint_limits()
    margin = ControllerConfig().position_limit_margin
    assert margin == pytest.approx(np.deg2rad(2.0), abs=1e-4)
    for target in ([-0.5, 0.4, 0.4], [0.2, 0.0, -0.3]):
        far = MinimumJerkObjectTrajectory(PARCEL_CENTER, PARCEL_CENTER + np.array(target), 1.0)
        controller = DualArmController(grasp=grasp, skills=[(far, 1.0)], config=ControllerConfig(dt=DT))
        q, dq = grasp_configuration.copy(), np.zeros(17)
        closest = -np.inf  # > 0: a command outside the shrunk limits
        for k in range(2000):
            command, _ = controller.step(q, dq, {}, k * DT)
            q, dq = command.position, command.velocity
            closest = max(closest, float(np.max(np.maximum(lower + margin - q, q - upper + margin))))
        assert -1e-6 < closest <= 1e-12, (target, closest)  # reached the shrunk limit, not past it


def test_joint_inside_the_margin_moves_back_smoothly_and_never_further_out(
        grasp, grasp_configuration):
    lower, _ = icub.joint_limits()
    config = ControllerConfig(dt=DT, closed_chain="off")
    margin = config.position_limit_margin
    q = grasp_configuration.copy()
    q[0] = lower[0] + 0.5 * margin  # torso pitch between the true and the shrunk limit
    controller = DualArmController(grasp=grasp, config=config)
    dq = previous = np.zeros(17)
    pitch = []
    for k in range(1000):
        command, _ = controller.step(q, dq, {}, k * DT)
        assert np.abs(command.velocity - previous).max() <= config.max_acceleration * DT + 1e-12
        previous = command.velocity
        q, dq = command.position, command.velocity
        pitch.append(q[0])
    pitch = np.array(pitch)
    assert pitch.min() >= lower[0] + 0.5 * margin - 1e-15  # never further out
    assert pitch[100] > lower[0] + margin  # back inside the shrunk limits within 0.1 s
    assert np.all(pitch[100:] > lower[0] + margin)


def test_linear_rows_are_shrunk_by_the_margin_on_the_row_value():
    from qpdual.control.backends.pinocchio_qp import robot_linear_constraints
    from qpdual.robot.description import load_robot

    _, lb, ub = icub.additional_arm_constraints()
    rows = robot_linear_constraints(load_robot("icub"), slice(0, 17), margin=0.01)
    np.testing.assert_array_equal(rows.lower, np.r_[lb, lb] + 0.01)
    np.testing.assert_array_equal(rows.upper, np.r_[ub, ub] - 0.01)
