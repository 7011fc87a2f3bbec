"""The compiled C kernels (qpdual._kernels) against their pure-Python twins.

Both paths run on the real Pinocchio model and DAQP; the Python path is the
specification. Tolerances: composition and references to 1e-12 (relative to the largest
entry; the two paths only differ by the order of floating-point sums), commands over a
2000-tick closed loop to 1e-9 rad/s (DAQP's output differs by rounding of its input).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from qpdual import kernels
from qpdual.control.config import ControllerConfig, HandReferences
from qpdual.control.constraints import JointPositionLimits, StackedLimits, VelocityLimits
from qpdual.control.controller import DualArmController, StatusCode
from qpdual.control.backends.pinocchio_qp import PinocchioQPBackend, robot_linear_constraints
from qpdual.robot.description import load_robot
from qpdual.dual_arm.merge import GraspMerge, merge_object_velocities, merge_relative_velocities
from qpdual.dual_arm.skill_sources import GraspMaintenance, MinimumJerkObjectTrajectory
from qpdual.robot import icub

from control_fixtures import PARCEL_CENTER

pytestmark = pytest.mark.skipif(not kernels.AVAILABLE, reason=kernels.UNAVAILABLE_REASON)


def relative_error(a: np.ndarray, b: np.ndarray) -> float:
    finite = np.isfinite(a)
    assert np.array_equal(finite, np.isfinite(b)), "inf entries differ"
    scale = max(1.0, float(np.abs(a[finite]).max()))
    return float(np.abs(a[finite] - b[finite]).max()) / scale


def pair(grasp, skills_factory=lambda: [], **options):
    return [DualArmController(grasp=grasp, skills=skills_factory(),
                              config=ControllerConfig(**{"dt": 1e-3, "kernels": k, **options}))
            for k in ("c", "python")]


def composed(backend) -> dict:
    """Everything a composition writes: H, c, all rows (linear, closed chain, tasks,
    posture) and their right-hand sides, the bounds, the tracking errors."""
    problem = backend.problem
    return dict(hessian=problem.hessian.copy(), gradient=problem.gradient.copy(),
                constraint_matrix=problem.constraint_matrix.copy(), rows=problem.rows.copy(),
                rhs=problem.rhs.copy(), bounds=problem.bounds.copy(),
                errors=np.array(backend.tracking_errors()), equality=problem.equality_active)


def assert_same_composition(c_path: dict, python_path: dict) -> None:
    assert c_path["equality"] == python_path["equality"]
    for key in c_path:
        if key != "equality":
            assert relative_error(c_path[key], python_path[key]) < 1e-12, key


@pytest.mark.parametrize("lock_torso", [False, True], ids=["17dof", "14dof"])
@pytest.mark.parametrize("relative_task", [False, True], ids=["chain", "chain+relative"])
@pytest.mark.parametrize("mode", ["hard", "soft", "off"])
def test_compose_equals_the_task_objects_on_random_configurations(grasp, grasp_configuration,
                                                                  lock_torso, relative_task, mode):
    """The C Composer against build_qp on the task objects (the kernels-off path)."""
    controllers = pair(grasp, lock_torso=lock_torso, relative_task=relative_task)
    for c in controllers:
        c.step(grasp_configuration, np.zeros(17), {}, 0.0)
    assert controllers[0].backend._composer is not None
    assert controllers[1].backend._composer is None
    rng = np.random.default_rng(7)
    references = controllers[0].references
    for _ in range(40):
        # around the grasp, some joints pushed past their limits
        q = grasp_configuration + rng.normal(0.0, 0.3, 17)
        references.left_velocity = rng.normal(0.0, 0.1, 6)
        references.right_velocity = rng.normal(0.0, 0.1, 6)
        references.relative_velocity = rng.normal(0.0, 0.1, 6)
        results = []
        for c in controllers:
            c.backend.compose(q, references, mode)
            results.append(composed(c.backend))
        assert_same_composition(*results)
        assert results[0]["equality"] == (mode == "hard")


def random_references(backend, q: np.ndarray, rng, turn: float = 0.3) -> HandReferences:
    """Hand references a few cm and up to ``turn`` rad (per axis, 1 sigma) off the hands
    at ``q``, random twists, and a relative target off the hands' own."""
    (pL, RL), (pR, RR) = [(T.translation, T.rotation) for T in backend.hand_poses(q)]
    references = HandReferences(
        left_position=pL + rng.normal(scale=0.03, size=3),
        left_rotation=RL @ pin.exp3(rng.normal(scale=turn, size=3)),
        left_velocity=rng.normal(scale=0.1, size=6),
        right_position=pR + rng.normal(scale=0.03, size=3),
        right_rotation=RR @ pin.exp3(rng.normal(scale=turn, size=3)),
        right_velocity=rng.normal(scale=0.1, size=6))
    references.update_relative()
    references.relative_position = references.relative_position + rng.normal(scale=0.01, size=3)
    references.relative_rotation = references.relative_rotation @ pin.exp3(
        rng.normal(scale=0.1, size=3))
    references.relative_velocity = rng.normal(scale=0.1, size=6)
    return references


@pytest.mark.parametrize("robot, options", [
    ("icub", {}),
    ("icub", dict(lock_torso=True, relative_task=True)),
    # out of the tuned range: split soft-chain weights, strong gains, no feedback cap
    ("icub", dict(closed_chain_position_weight=3e4, closed_chain_rotation_weight=0.5,
                  hand_gain=400.0, max_feedback_speed=np.inf, posture_weight=2.0)),
    ("icub-official", {}),
    ("icub-official", dict(lock_torso=True)),
    ("baxter", {}),
    ("baxter", dict(relative_task=True, lock_torso=True)),
], ids=["icub", "icub-14dof-relative", "icub-untuned", "icub-official", "icub-official-14dof",
        "baxter", "baxter-relative-locked"])
@pytest.mark.parametrize("mode", ["hard", "soft", "off"])
def test_compose_equals_the_task_objects_on_every_robot(robot, options, mode):
    """Random configurations (some past the limits) and references, on the bundled robots:
    Baxter has 14 joints and no linear rows. The C path computes the hand kinematics
    itself (compose_at), the Python path by Pinocchio."""
    backends = [PinocchioQPBackend(ControllerConfig(kernels=k, **options), robot=robot)
                for k in ("c", "python")]
    assert backends[0]._composer is not None and backends[1]._composer is None
    assert backends[0]._own_kinematics and not backends[1]._own_kinematics
    description = backends[0].description
    rng = np.random.default_rng(31)
    margin = 0.05 * (description.upper - description.lower)
    for _ in range(25):
        q = rng.uniform(description.lower - margin, description.upper + margin)
        references = random_references(backends[0], q, rng)
        results = []
        for backend in backends:
            backend.compose(q, references, mode)
            results.append(composed(backend))
        assert_same_composition(*results)


@pytest.mark.parametrize("turned", ["left", "relative"])
@pytest.mark.parametrize("mode", ["hard", "soft"])
def test_compose_leaves_rotation_errors_near_pi_to_the_task_objects(grasp, grasp_configuration,
                                                                    turned, mode):
    c_path, python_path = pair(grasp)
    for c in (c_path, python_path):
        c.step(grasp_configuration, np.zeros(17), {}, 0.0)
    references = c_path.references
    # a reference turned by pi - 1e-4 about x: log3 is near its singular branch
    name = f"{turned}_rotation"
    setattr(references, name,
            getattr(references, name) @ pin.exp3(np.array([np.pi - 1e-4, 0, 0])))
    backend = c_path.backend
    q = grasp_configuration
    # the kernel itself declines ...
    pin.computeJointJacobians(backend.model, backend.data, q)
    JL = pin.getFrameJacobian(backend.model, backend.data, backend.frame_ids[0], pin.LOCAL_WORLD_ALIGNED)
    JR = pin.getFrameJacobian(backend.model, backend.data, backend.frame_ids[1], pin.LOCAL_WORLD_ALIGNED)
    TL = pin.updateFramePlacement(backend.model, backend.data, backend.frame_ids[0]).homogeneous
    TR = pin.updateFramePlacement(backend.model, backend.data, backend.frame_ids[1]).homogeneous
    problem = backend.problem
    before = problem.hessian.copy()
    mode_number = {"hard": 0, "soft": 1}[mode]
    assert backend._composer.compose(q, JL, JR, TL, TR, references.data, mode_number) is False
    np.testing.assert_array_equal(problem.hessian, before)  # nothing written
    # (so does its own-kinematics entry, which has written the hands' kinematics)
    backend._kernel_poses[0][:] = 0.0
    assert backend._composer.compose_at(q, references.data, mode_number) is False
    np.testing.assert_array_equal(problem.hessian, before)
    np.testing.assert_allclose(backend._kernel_poses[0], TL, rtol=0, atol=1e-12)
    # ... and the backend's compose takes the task objects: the kernels-off path's QP
    results = []
    for c in (c_path, python_path):
        c.backend.compose(q, references, mode)
        results.append(composed(c.backend))
    assert_same_composition(*results)
    assert results[0]["equality"] == (mode == "hard")
    angle = c_path.backend.tracking_errors()[1 if turned == "left" else 5]
    assert angle == pytest.approx(np.pi - 1e-4, abs=1e-3)
    # that tick's poses are Pinocchio's (the task objects' kinematics), not the buffers
    assert not np.shares_memory(backend.hand_transforms[0], backend._kernel_poses[0])
    np.testing.assert_allclose(backend.hand_transforms[1], TR, rtol=0, atol=1e-12)


@pytest.mark.parametrize("braking", [np.inf, 100.0])
def test_stacked_limits_equal_numpy(braking):
    lower, upper = icub.joint_limits()
    position = JointPositionLimits(lower + 0.03, upper - 0.03, braking=braking)
    velocity = VelocityLimits(np.full(17, icub.VELOCITY_LIMIT))
    linear = robot_linear_constraints(load_robot("icub"), slice(0, 17), braking, 0.03)
    stacks = [StackedLimits(position, velocity, linear, 1e-3, kernels=k)
              for k in (kernels._module, None)]
    rng = np.random.default_rng(3)
    for _ in range(200):
        q = rng.uniform(lower - 0.1, upper + 0.1)  # inside, on and past the limits
        out = [s.compute(q, np.empty((2, s.size))) for s in stacks]
        np.testing.assert_allclose(out[0], out[1], rtol=1e-12, atol=1e-12)  # D / dt: 1e3 x rounding
        assert np.all(out[0][0] <= 0.0) and np.all(out[0][1] >= 0.0)  # 0 stays feasible


def test_references_and_commands_equal_python_over_a_closed_loop(grasp, grasp_configuration):
    """A rotating, translating object trajectory plus a squeezing grasp-maintenance skill
    (the relative half of eq:merge): the references, commands and status of both paths."""
    def skills():
        trajectory = MinimumJerkObjectTrajectory(
            PARCEL_CENTER, PARCEL_CENTER + np.array([0.0, 0.10, 0.05]), 1.5,
            goal_rotation=pin.exp3(np.array([0.0, 0.1, 0.3])))
        squeeze = GraspMaintenance(lambda t, sensors: 0.002 * np.sin(3.0 * t))
        return [(trajectory, 1.0), (squeeze, 0.7)]

    controllers = pair(grasp, skills)
    q, dq = grasp_configuration.copy(), np.zeros(17)
    worst_reference = worst_command = 0.0
    codes = set()
    for k in range(2000):
        (c0, s0), (c1, s1) = [c.step(q, dq, {}, k * 1e-3) for c in controllers]
        worst_reference = max(worst_reference, relative_error(controllers[0].references.data,
                                                              controllers[1].references.data))
        worst_command = max(worst_command, float(np.abs(c0.velocity - c1.velocity).max()),
                            float(np.abs(c0.position - c1.position).max()))
        assert s0.code == s1.code and s0.culprits == s1.culprits
        np.testing.assert_allclose(s0[3:], s1[3:], rtol=0, atol=1e-9)
        codes.add(s0.code)
        q, dq = c0.position, c0.velocity
    assert worst_reference < 1e-12
    assert worst_command < 1e-9
    assert StatusCode.OK in codes


@pytest.mark.parametrize("closed_chain", [True, False], ids=["closed_chain", "open_chain"])
def test_references_kernel_equals_grasp_merge(grasp, closed_chain):
    """eq:merge in C (kernel ``references``) against its specification
    (:meth:`GraspMerge.hand_references` and :meth:`HandReferences.update_relative`), tick
    by tick from the first (offsets only anchored) over 300 ticks of a rotating, translating
    object with three weighted absolute and three weighted relative skills (weights outside
    [0, 1] too) and varying dt: the references and the integrated grasp offsets."""
    rng = np.random.default_rng(12)
    axis = grasp.left_in_object[:3, :3] @ grasp.axis_in_left_hand()
    merges = [GraspMerge(grasp.left_in_object, grasp.right_in_object, axis,
                         closed_chain=closed_chain) for _ in range(2)]
    references = [HandReferences(), HandReferences()]
    position, rotation = grasp.object_position.copy(), grasp.object_rotation.copy()
    start = merges[0].offsets.copy()
    worst = 0.0
    for k in range(300):
        rotation = pin.exp3(rng.normal(0.0, 0.05, 3)) @ rotation
        position = position + rng.normal(0.0, 1e-3, 3)
        object_twist = merge_object_velocities([rng.normal(0.0, 0.2, 6) for _ in range(3)],
                                               rng.uniform(-0.5, 1.5, 3))
        relative_twist = merge_relative_velocities([rng.normal(0.0, 0.05, 12) for _ in range(3)],
                                                   rng.uniform(-0.5, 1.5, 3))
        given = relative_twist.copy()
        dt = 0.0 if k == 0 else float(rng.uniform(5e-4, 5e-3))
        kernels._module.references(merges[0].data, position, rotation, object_twist,
                                   relative_twist, references[0].data, closed_chain, dt)
        merges[1].hand_references(position, rotation, object_twist, relative_twist, dt,
                                  references[1])
        references[1].update_relative()
        np.testing.assert_array_equal(relative_twist, given)  # inputs are not modified
        if k == 0:
            for merge in merges:
                np.testing.assert_array_equal(merge.offsets, start)
        worst = max(worst, relative_error(references[0].data, references[1].data),
                    relative_error(merges[0].data, merges[1].data))
    assert worst < 1e-12
    assert np.abs(merges[1].offsets - start).max() > 1e-3  # the offsets did move


def test_references_and_commands_equal_python_with_weighted_relative_skills_open_chain(
        grasp, grasp_configuration):
    """The controller's two paths with the closed chain off: two weighted squeezing skills and
    a relative skill moving the hands freely (not along the grasp axis), on a rotating object."""
    def skills():
        trajectory = MinimumJerkObjectTrajectory(
            PARCEL_CENTER, PARCEL_CENTER + np.array([0.0, 0.05, 0.03]), 0.5,
            goal_rotation=pin.exp3(np.array([0.2, 0.0, 0.4])))
        squeeze = GraspMaintenance(lambda t, sensors: 0.002 * np.sin(3.0 * t))
        release = GraspMaintenance(lambda t, sensors: -0.001)
        return [(trajectory, 1.0), (squeeze, 0.7), (release, 1.3),
                (RelativeTwist(np.array([0.0, 0.0, 0.01, 0.0, 0.02, 0.0,
                                         0.0, 0.0, 0.01, 0.0, 0.0, -0.02])), 0.5)]

    controllers = pair(grasp, skills, closed_chain="off")
    q, dq = grasp_configuration.copy(), np.zeros(17)
    worst = worst_command = 0.0
    for k in range(400):
        (c0, _), (c1, _) = [c.step(q, dq, {}, k * 1e-3) for c in controllers]
        worst = max(worst, relative_error(controllers[0].references.data,
                                          controllers[1].references.data),
                    relative_error(controllers[0].merge.data, controllers[1].merge.data))
        worst_command = max(worst_command, float(np.abs(c0.velocity - c1.velocity).max()))
        q, dq = c0.position, c0.velocity
    assert worst < 1e-12
    assert worst_command < 1e-9
    moved = controllers[0].merge.offsets[0] - grasp.left_in_object[:3, 3]
    assert np.abs(moved).max() > 1e-3  # the free relative motion did move the contact


class RelativeTwist:
    """A relative skill asking constant hand twists (12,), root axes."""

    def __init__(self, twist: np.ndarray):
        self.twist = twist

    def hand_velocities(self, t, sensors):
        return self.twist


@pytest.mark.parametrize("lock_torso", [False, True], ids=["17dof", "14dof"])
def test_safety_filter_equals_python_including_row_projection(grasp, grasp_configuration,
                                                              lock_torso):
    """Wild solver outputs (anti-jump active, box and iCub rows violated): the kernel's
    common path and its row projection equal the Python filter's."""
    controllers = pair(grasp, lock_torso=lock_torso)
    for c in controllers:
        c.step(grasp_configuration, np.zeros(17), {}, 0.0)
    rng = np.random.default_rng(11)
    projected = 0
    for _ in range(300):
        q = grasp_configuration + rng.normal(0.0, 0.2, 17)
        previous = rng.normal(0.0, 0.5, 17)
        velocity = previous + rng.normal(0.0, 0.3, 17)
        out = []
        for c in controllers:
            c._previous_command = previous.copy()
            c.backend.solve(q, c.references, closed_chain_mode="off")  # this tick's bounds
            command, limited = c._safety_filter(q, np.zeros(17), velocity.copy())
            out.append((command, limited))
        (a, la), (b, lb) = out
        assert la == lb
        np.testing.assert_allclose(a.velocity, b.velocity, rtol=0, atol=1e-13)
        np.testing.assert_allclose(a.position, b.position, rtol=0, atol=1e-13)
        # Was the row projection (Python) needed after the kernel's clipping?
        c = controllers[0]
        bounds, rows = c.backend.full_bounds, c.backend.safety_rows
        if bounds is None:
            bounds = c._stacked.compute(np.clip(q, c._true_lower, c._true_upper), c._bounds)
            rows = c._linear.matrix
        step = c.config.max_acceleration * c.config.dt
        x = np.clip(np.clip(velocity, previous - step, previous + step), bounds[0, :17], bounds[1, :17])
        value = rows @ x
        projected += bool(np.any(value < bounds[0, 17:] - 1e-12) or np.any(value > bounds[1, 17:] + 1e-12))
    assert projected > 0  # the row projection was exercised


@pytest.mark.parametrize("joints, rows, duplicated", [(17, 6, 0), (17, 40, 3), (30, 64, 8)],
                         ids=["icub-rows", "obstacle-rows", "many-rows"])
def test_safety_filter_row_projection_equals_project_velocity(joints, rows, duplicated):
    """The kernel's row projection against its specification, project_velocity, on random
    rows around 0 (the controller's rows always admit 0): 1 to 12 of them violated by
    1e-9 to 1e-4 rad/s (a solver's tolerance, and far past it), some with the box active,
    with exactly repeated rows (a dependent Gram matrix); the other rows hold with margin.
    Equal to 1e-12, rows held to ROW_TOLERANCE, no tick handed back."""
    from qpdual.control.qp import ROW_TOLERANCE, project_velocity

    rng = np.random.default_rng(joints + rows)
    lower, upper = -rng.uniform(0.2, 1.0, joints), rng.uniform(0.2, 1.0, joints)
    matrix = rng.normal(0.0, 1.0, (rows, joints))
    matrix[rows - duplicated:] = matrix[:duplicated]  # dependent rows
    box = np.zeros((2, joints + rows))
    box[0, :joints], box[1, :joints] = lower, upper
    kernel = kernels._module.SafetyFilter(
        true_lower=np.full(joints, -10.0), true_upper=np.full(joints, 10.0),
        limit_lower=np.full(joints, -9.0), limit_upper=np.full(joints, 9.0), box=box,
        matrix=matrix, q_projected=np.zeros(joints), dt=0.01, step=1e9, locked=0,
        joints=joints)
    for _ in range(200):
        velocity = rng.uniform(lower, upper)
        at_box = rng.random(joints) < 0.2
        velocity[at_box] = np.where(rng.random(at_box.sum()) < 0.5, lower[at_box], upper[at_box])
        value = matrix @ velocity
        row_lower = np.minimum(value - rng.uniform(1e-3, 1e-1, rows), 0.0)
        row_upper = np.maximum(value + rng.uniform(1e-3, 1e-1, rows), 0.0)
        row_lower[rng.random(rows) < 0.2] = -np.inf
        violated = rng.choice(rows - duplicated, size=rng.integers(1, min(13, rows - duplicated + 1)),
                              replace=False)
        side = value[violated] < 0.0  # the violated side still admits 0
        miss = 10.0 ** rng.uniform(-9, -4, violated.size)
        row_lower[violated[side]] = value[violated[side]] + miss[side]
        row_upper[violated[~side]] = value[violated[~side]] - miss[~side]
        row_lower[rows - duplicated:] = row_lower[:duplicated]
        row_upper[rows - duplicated:] = row_upper[:duplicated]
        box[0, joints:], box[1, joints:] = row_lower, row_upper
        out_v, out_p = np.empty(joints), np.empty(joints)
        limited, rows_ok = kernel.filter(np.zeros(joints), velocity, velocity, out_v, out_p)
        expected = project_velocity(velocity, lower, upper, matrix, row_lower, row_upper)
        assert rows_ok and not limited
        np.testing.assert_allclose(out_v, expected, rtol=0, atol=1e-12)
        check = matrix @ out_v
        assert np.all(check >= row_lower - ROW_TOLERANCE)
        assert np.all(check <= row_upper + ROW_TOLERANCE)
        assert np.all(out_v >= lower) and np.all(out_v <= upper)
        np.testing.assert_allclose(out_p, 0.01 * out_v, rtol=0, atol=1e-15)


def test_safety_filter_hands_back_rows_it_cannot_meet_at_once():
    """More violated independent rows than joints: no step meets them all, project_velocity
    takes lstsq's least-squares step; the kernel hands the tick back untouched (rows_ok
    False, the clipped velocity) and the controller's Python filter runs."""
    joints, rows = 6, 9
    rng = np.random.default_rng(5)
    matrix = rng.normal(0.0, 1.0, (rows, joints))
    box = np.zeros((2, joints + rows))
    box[0, :joints], box[1, :joints] = -1.0, 1.0
    velocity = rng.uniform(-0.5, 0.5, joints)
    value = matrix @ velocity
    box[0, joints:], box[1, joints:] = value + 1e-4, np.inf  # every row missed by 1e-4
    kernel = kernels._module.SafetyFilter(
        true_lower=np.full(joints, -10.0), true_upper=np.full(joints, 10.0),
        limit_lower=np.full(joints, -9.0), limit_upper=np.full(joints, 9.0), box=box,
        matrix=matrix, q_projected=np.zeros(joints), dt=0.01, step=1e9, locked=0,
        joints=joints)
    out_v, out_p = np.empty(joints), np.empty(joints)
    limited, rows_ok = kernel.filter(np.zeros(joints), velocity, velocity, out_v, out_p)
    assert not limited and not rows_ok
    np.testing.assert_array_equal(out_v, velocity)


def composer_buffers(backend, **extra):
    """The keyword arguments the backend builds its ``Composer`` from (its own buffers)."""
    problem, limits = backend.problem, backend.stacked_limits
    return dict(consts=backend._consts, rows=backend._rows, rhs=backend._rhs,
                hessian=problem.hessian, gradient=problem.gradient,
                equality_bounds=backend._equality_bounds, norms=backend._norms,
                q_active=backend._q_projected, true_lower=backend._true_lower,
                true_upper=backend._true_upper, limits_matrix=limits.matrix,
                limits_lower=limits.bounds[0], limits_upper=limits.bounds[1],
                limits_speed=limits.speed, bounds_lower=problem.bounds[0, :limits.size],
                bounds_upper=problem.bounds[1, :limits.size], inv_dt=limits.inv_dt,
                two_braking=limits.two_braking, **extra)


def test_kernels_reject_bad_arrays_by_name(grasp, grasp_configuration):
    controller = DualArmController(grasp=grasp, config=ControllerConfig(kernels="c"))
    controller.step(grasp_configuration, np.zeros(17), {}, 0.0)
    composer = controller.backend._composer
    J = np.zeros((6, 17))
    T = np.eye(4)
    good = [grasp_configuration, J, J, T, T, controller.references.data, 0]
    for index, bad, message in ((1, np.zeros((6, 16)), r"J_left: expected shape \(6, 17\)"),
                                (5, np.zeros(53), r"refs: expected shape \(54,\)"),
                                (0, np.zeros(17, dtype=np.float32), "q: expected float64"),
                                (0, np.zeros(16), r"q: expected shape \(17,\)"),
                                (3, "eye", "T_left: expected a float64 array"),
                                (6, 5, "mode: expected 0")):
        args = list(good)
        args[index] = bad
        with pytest.raises(ValueError, match=message):
            composer.compose(*args)
    # buffers the composer writes must be writable, float64, with unit stride
    backend = controller.backend
    buffers = composer_buffers(backend, joints=17)
    kernels._module.Composer(**buffers)  # the backend's own: accepted
    readonly = backend._norms.copy()
    readonly.flags.writeable = False
    for name, bad, message in (("norms", readonly, "norms: expected a writable float64 array"),
                               ("hessian", np.zeros((17, 17)).T[:, ::2], "hessian: expected shape"),
                               ("rows", np.zeros((3, 17)), "rows: expected shape"),
                               ("consts", backend._consts[:-1], "consts: inconsistent layout"),
                               ("joints", 65, "joints: expected 1 to 64 joints, got 65"),
                               ("joints", 16, r"consts: inconsistent layout .*for 16 joints")):
        with pytest.raises(ValueError, match=message):
            kernels._module.Composer(**{**buffers, name: bad})
    # keywords only: two same-shaped arrays (true_lower, true_upper) cannot be swapped
    with pytest.raises(TypeError, match="keyword arguments only"):
        kernels._module.Composer(*buffers.values())
    with pytest.raises(TypeError, match="two_braking"):
        kernels._module.Composer(**{k: v for k, v in buffers.items() if k != "two_braking"})


def test_config_kernels_choice(monkeypatch, grasp):
    with pytest.raises(ValueError, match="config.kernels"):
        ControllerConfig(kernels="fortran")
    assert DualArmController(grasp=grasp, config=ControllerConfig(kernels="python")).backend.kernels is None
    assert DualArmController(grasp=grasp, config=ControllerConfig(kernels="auto")).backend.kernels is kernels._module
    monkeypatch.setattr(kernels, "_module", None)  # as if installed without a compiler
    assert kernels.resolve("auto") is None
    with pytest.raises(RuntimeError, match="config.kernels: 'c' requested"):
        kernels.resolve("c")


def test_hand_references_are_views_of_one_buffer():
    refs = HandReferences(left_position=[0.1, 0.2, 0.3])
    assert refs.left_position.base is refs.data or refs.left_position.base is refs.data.base
    np.testing.assert_array_equal(refs.data[:3], [0.1, 0.2, 0.3])
    np.testing.assert_array_equal(refs.relative_rotation, np.eye(3))
    refs.right_velocity = np.arange(6.0)
    np.testing.assert_array_equal(refs.data[30:36], np.arange(6.0))
    with pytest.raises(ValueError, match=r"references.left_rotation: expected shape \(3, 3\)"):
        refs.left_rotation = np.eye(4)
    with pytest.raises(TypeError, match="unknown field"):
        HandReferences(middle_position=np.zeros(3))


def test_finite_joint_vectors_accepts_only_finite_float64_17_vectors(grasp, grasp_configuration):
    def check(a, b):
        return kernels._module.finite_joint_vectors(a, b, 17)

    assert kernels._module.finite_joint_vectors(np.zeros(14), np.zeros(14), 14) is True
    q = np.zeros(17)
    assert check(q, q) is True
    assert check(np.zeros(34)[::2], q) is True  # strided is fine
    for bad in (np.full(17, np.nan), np.r_[np.zeros(16), np.inf], np.zeros(16),
                np.zeros(17, dtype=np.float32), [0.0] * 17, None, np.zeros((17, 1))):
        assert check(bad, q) is False and check(q, bad) is False
    vector = kernels._module.finite_vector
    assert vector(np.zeros(6), 6) is True and vector(np.zeros(12)[::1], 12) is True
    for bad in (np.r_[np.zeros(5), np.nan], np.zeros(5), np.zeros(6, dtype=np.float32),
                [0.0] * 6, np.zeros((6, 1)), "abcdef"):
        assert vector(bad, 6) is False
    # the controller then names the culprit, as on the Python path
    controller = DualArmController(grasp=grasp, config=ControllerConfig(kernels="c"))
    bad = grasp_configuration.copy()
    bad[5] = np.nan
    with pytest.raises(ValueError, match=r"q: NaN or inf at index 5 \(l_shoulder_yaw\)"):
        controller.step(bad, np.zeros(17), {}, 0.0)
    assert controller._t_prev is None  # nothing advanced


def _python_obstacle_verdict(value) -> str:
    """The Python specification's verdict on ``sensors["obstacles"]``: "error", or "as is"
    (the rows pass through unchanged), or "filtered" (empty slots dropped)."""
    from qpdual.control.controller import _obstacle_rows

    try:
        rows = _obstacle_rows(value)
    except ValueError:
        return "error"
    return "as is" if rows is value else "filtered"


def test_sensor_and_obstacle_checks_give_the_python_verdicts():
    """finite_array / finite_obstacles say True only where the Python checks pass the
    value through as it is; otherwise the controller takes the Python path, which then
    names the problem: over random arrays (NaN, inf, negative radii, widths, dtypes,
    strides, empty slots) both paths reach the same verdict and the same rows."""
    from qpdual.control.controller import _check_sensors, _obstacle_rows

    module = kernels._module
    rng = np.random.default_rng(7)
    cases = [np.zeros((0, 4)), np.zeros((2, 5)), np.zeros(4), np.zeros((1, 4), dtype=np.float32),
             np.zeros((3, 8))[:, :7], np.zeros((4, 4))[::2], np.full((1, 4), 1e308), [[0.0] * 4]]
    for _ in range(400):
        rows = rng.normal(size=(int(rng.integers(1, 5)), int(rng.choice([4, 7]))))
        rows[:, 3] = np.abs(rows[:, 3])
        kind = int(rng.integers(0, 5))
        if kind == 1:
            rows[rng.integers(len(rows)), rng.integers(rows.shape[1])] = rng.choice([np.nan, np.inf, -np.inf])
        elif kind == 2:
            rows[rng.integers(len(rows)), 3] = -0.01
        elif kind == 3:
            rows[rng.integers(len(rows))] = np.nan  # an empty slot
        cases.append(rows)
    verdicts = set()
    for value in cases:
        python = _python_obstacle_verdict(value)
        assert module.finite_obstacles(value) is (python == "as is"), value
        verdicts.add(python)
        if python != "error":  # the controller's check gives the Python rows either way
            _, c_rows = _check_sensors({"obstacles": value}, module)
            np.testing.assert_array_equal(c_rows, _obstacle_rows(value))
        else:
            with pytest.raises(ValueError, match=r"sensors\['obstacles'\]"):
                _check_sensors({"obstacles": value}, module)
        array = np.asarray(value, dtype=float) if not isinstance(value, list) else None
        if array is not None and array.ndim in (1, 2) and np.asarray(value).dtype == np.float64:
            assert module.finite_array(value) is bool(np.all(np.isfinite(array)))
    assert verdicts == {"error", "as is", "filtered"}
    for bad in ([1.0, 2.0], np.zeros((2, 2, 2)), np.zeros(3, dtype=np.float32), "abc", None):
        assert module.finite_array(bad) is False
    with pytest.raises(ValueError, match=r"sensors\['wrench'\]: contains NaN"):
        _check_sensors({"wrench": np.array([0.0, np.nan])}, module)


def test_add_difference_equals_numpy():
    rng = np.random.default_rng(3)
    for weight in (1.0, 0.5, -2.0, 0.0):
        out, a, b = rng.normal(size=3), rng.normal(size=3), rng.normal(size=6)[::2]
        expected = out + weight * (a - b)
        kernels._module.add_difference(out, a, b, weight)
        np.testing.assert_allclose(out, expected, rtol=0, atol=1e-15)
    with pytest.raises(ValueError, match="b"):
        kernels._module.add_difference(np.zeros(3), np.zeros(3), np.zeros(4), 1.0)
    with pytest.raises(ValueError, match="out"):
        kernels._module.add_difference(np.zeros(3)[None], np.zeros(3), np.zeros(3), 1.0)


def test_pose_errors_equal_pinocchio_including_near_pi(grasp, grasp_configuration):
    """The PlaCo backend's status errors: the kernel's rotation angle atan2 form against
    pinocchio's log3 norm, at random poses and 1e-6 rad short of pi."""
    rng = np.random.default_rng(5)
    out = np.zeros(6)
    for k in range(300):
        refs = HandReferences(
            left_position=rng.normal(0, 0.3, 3), right_position=rng.normal(0, 0.3, 3),
            relative_position=rng.normal(0, 0.3, 3),
            left_rotation=pin.exp3(rng.normal(0, 1.0, 3)),
            right_rotation=pin.exp3(rng.normal(0, 1.0, 3)),
            relative_rotation=pin.exp3(rng.normal(0, 1.0, 3)))
        TL, TR = np.eye(4), np.eye(4)
        TL[:3, 3], TR[:3, 3] = rng.normal(0, 0.3, 3), rng.normal(0, 0.3, 3)
        if k % 3 == 0:  # the left error a rotation by pi - 1e-6
            axis = rng.normal(size=3)
            TL[:3, :3] = pin.exp3((np.pi - 1e-6) * axis / np.linalg.norm(axis)) @ refs.left_rotation
        else:
            TL[:3, :3] = pin.exp3(rng.normal(0, 1.0, 3))
        TR[:3, :3] = pin.exp3(rng.normal(0, 1.0, 3))
        kernels._module.pose_errors(TL, TR, refs.data, out)
        rel_p = TL[:3, :3].T @ (TR[:3, 3] - TL[:3, 3])
        rel_R = TL[:3, :3].T @ TR[:3, :3]
        expected = [np.linalg.norm(TL[:3, 3] - refs.left_position),
                    np.linalg.norm(pin.log3(TL[:3, :3] @ refs.left_rotation.T)),
                    np.linalg.norm(TR[:3, 3] - refs.right_position),
                    np.linalg.norm(pin.log3(TR[:3, :3] @ refs.right_rotation.T)),
                    np.linalg.norm(rel_p - refs.relative_position),
                    np.linalg.norm(pin.log3(rel_R @ refs.relative_rotation.T))]
        np.testing.assert_allclose(out, expected, rtol=0, atol=1e-9)


@pytest.mark.parametrize("moving", [False, True], ids=["still", "moving"])
@pytest.mark.parametrize("lock_torso", [False, True], ids=["17dof", "14dof"])
@pytest.mark.parametrize("parcel", [False, True], ids=["arms", "arms+parcel"])
def test_clearance_rows_equal_python(grasp, grasp_configuration, lock_torso, parcel, moving):
    """Obstacle rows from the kernel's own joint kinematics against the Python path on
    pinocchio's: obstacles scattered around both arms (and inside the parcel) and the
    chest, capacity reached, rows of the previous tick cleared; the rows cover every kind
    of body of the collision cover (palm-pad grid cells, hand, arm and torso capsules)."""
    from qpdual.control.backends.pinocchio_qp import PinocchioQPBackend

    config = ControllerConfig(lock_torso=lock_torso, obstacle_influence_distance=0.1,
                              max_obstacle_rows=8)
    backends = [PinocchioQPBackend(ControllerConfig(**{**config.__dict__, "kernels": k}),
                                   grasp_axis=np.array([0.0, 0.0, -1.0])) for k in ("c", "python")]
    for b in backends:
        if parcel:
            b.clearance.set_parcel((0.12, 0.24, 0.12), np.linalg.inv(grasp.left_in_object))
    assert backends[0].clearance._kernel_module is not None
    assert backends[1].clearance._kernel_module is None
    rng = np.random.default_rng(9)
    counts = set()
    parcel_rows = 0
    bodies = set()
    for trial in range(120):
        q = grasp_configuration + rng.normal(0.0, 0.1, 17)
        m = int(rng.integers(0, 6))
        around = PARCEL_CENTER if trial % 4 else np.array([-0.05, 0.0, -0.05])  # the chest
        obstacles = np.c_[around + rng.normal(0.0, 0.15, (m, 3)),
                          rng.uniform(0.0, 0.05, m)]
        if moving:  # rows [x, y, z, r, vx, vy, vz]: the bound adds the approach speed
            obstacles = np.c_[obstacles, rng.normal(0.0, 0.05, (m, 3))]
        outputs = []
        for b in backends:
            pin.computeJointJacobians(b.model, b.data, q)
            hand = pin.updateFramePlacement(b.model, b.data, b.frame_ids[0]).homogeneous
            count = b.clearance.fill(b.model, b.data, obstacles, hand, 1e-3, b._obstacle_rows,
                                     b._obstacle_lower, b._obstacle_upper, b.active, q=q)
            outputs.append((count, b._obstacle_rows.copy(), b._obstacle_lower.copy(),
                            b._obstacle_upper.copy(), b.clearance.pairs))
        (c0, r0, l0, u0, p0), (c1, r1, l1, u1, p1) = outputs
        assert c0 == c1
        counts.add(c0)
        # rows matched by (distance, body): capsules sharing an end sphere tie in distance
        # (to 1e-17, so the two paths may order them either way)
        k0, k1 = (sorted(range(c0), key=lambda k: (round(p[k][0], 9), p[k][1])) for p in (p0, p1))
        idle = slice(c0, None)  # the unused rows
        for a, b in ((r0, r1), (l0, l1), (u0, u1)):
            a[:c0], b[:c0] = a[k0], b[k1]
        p0, p1 = [p0[k] for k in k0], [p1[k] for k in k1]
        np.testing.assert_allclose(r0, r1, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(np.isinf(l0), np.isinf(l1))
        np.testing.assert_allclose(l0[np.isfinite(l0)], l1[np.isfinite(l1)], rtol=1e-12, atol=1e-12)
        np.testing.assert_array_equal(u0, u1)
        np.testing.assert_array_equal(r0[idle], r1[idle])
        assert [name for _, name in p0] == [name for _, name in p1]
        np.testing.assert_allclose([d for d, _ in p0], [d for d, _ in p1], rtol=0, atol=1e-12)
        parcel_rows += sum(name == "parcel" for _, name in p0)
        bodies.update(name for _, name in p0)
    assert 0 in counts and 8 in counts and len(counts) > 4  # none, some, capacity
    assert any(name.startswith("r_palm_pad[") for name in bodies)
    assert any(name.startswith("l_palm_pad[") for name in bodies)
    assert bodies & {"chest_trunk", "chest_shoulders", "torso_pitch_link", "torso_roll_link"}
    assert bodies & {"l_hand_back", "r_hand_back"} and bodies & {"l_fingers", "r_fingers"}
    assert (parcel_rows > 20) == parcel


# -- models that are not the 17 revolute-z joints of the bundled iCub ------------------------
def turned_joint_urdf(tmp_path, turn: str) -> str:
    """The bundled iCub URDF with every revolute joint's frame turned by Q (``"x90"``: 90 deg
    about x, its axis then y; ``"tilted"``: a random rotation per joint, its axis then
    unaligned), the joint's child link contents and child joints turned back by Q^T: the
    same kinematics and geometry in the root frame, other joint axes."""
    import xml.etree.ElementTree as ET
    from qpdual.resources import icub_urdf

    tree = ET.parse(str(icub_urdf()))
    root = tree.getroot()
    rng = np.random.default_rng(21)

    def read(element):
        origin = element.find("origin")
        if origin is None:
            origin = ET.SubElement(element, "origin", xyz="0 0 0", rpy="0 0 0")
        xyz = np.array([float(x) for x in origin.get("xyz", "0 0 0").split()])
        rpy = np.array([float(x) for x in origin.get("rpy", "0 0 0").split()])
        return origin, pin.rpy.rpyToMatrix(rpy), xyz

    def write(origin, R, t):
        origin.set("xyz", " ".join(repr(float(x)) for x in t))
        origin.set("rpy", " ".join(repr(float(x)) for x in pin.rpy.matrixToRpy(R)))

    links = {link.get("name"): link for link in root.findall("link")}
    joints = root.findall("joint")
    turns = {}
    for joint in joints:
        if joint.get("type") not in ("revolute", "continuous"):
            continue
        Q = pin.exp3(np.array([np.pi / 2, 0.0, 0.0]) if turn == "x90" else rng.normal(0.0, 1.0, 3))
        origin, R, t = read(joint)
        write(origin, R @ Q, t)
        axis = np.array([float(x) for x in joint.find("axis").get("xyz").split()])
        joint.find("axis").set("xyz", " ".join(repr(float(x)) for x in Q.T @ axis))
        turns[joint.find("child").get("link")] = Q
    for name, Q in turns.items():
        for element in list(links[name]):
            if element.tag in ("inertial", "visual", "collision"):
                origin, R, t = read(element)
                write(origin, Q.T @ R, Q.T @ t)
        for joint in joints:
            if joint.find("parent").get("link") == name:
                origin, R, t = read(joint)
                write(origin, Q.T @ R, Q.T @ t)
    path = tmp_path / f"icub_{turn}.urdf"
    tree.write(path)
    return str(path)


@pytest.fixture(scope="module", params=["x90", "tilted"])
def turned_urdf(request, tmp_path_factory):
    return request.param, turned_joint_urdf(tmp_path_factory.mktemp("urdf"), request.param)


def test_the_turned_models_are_the_same_robot_on_other_axes(turned_urdf):
    from qpdual.resources import icub_urdf

    turn, path = turned_urdf
    original, turned = pin.buildModelFromUrdf(str(icub_urdf())), pin.buildModelFromUrdf(path)
    kinds = {turned.joints[j].shortname() for j in range(1, turned.njoints)}
    assert kinds == ({"JointModelRY"} if turn == "x90" else {"JointModelRevoluteUnaligned"})
    rng = np.random.default_rng(4)
    data_o, data_t = original.createData(), turned.createData()
    for _ in range(20):
        q = rng.uniform(-1.0, 1.0, 17)
        pin.framesForwardKinematics(original, data_o, q)
        pin.framesForwardKinematics(turned, data_t, q)
        for name in ("l_hand", "r_hand"):
            a = data_o.oMf[original.getFrameId(name)]
            b = data_t.oMf[turned.getFrameId(name)]
            np.testing.assert_allclose(b.homogeneous, a.homogeneous, atol=1e-12)


def test_rows_equal_python_on_turned_joint_axes(grasp, grasp_configuration, turned_urdf):
    """Obstacle and self-collision rows of the kernels' own kinematics (revolute-y and
    unaligned axes) against the Python path on pinocchio's, to 1e-12."""
    from qpdual.control.backends.pinocchio_qp import PinocchioQPBackend

    _, path = turned_urdf
    config = dict(obstacle_influence_distance=0.1, max_obstacle_rows=8, self_collision=True,
                  max_self_collision_rows=64)
    backends = [PinocchioQPBackend(ControllerConfig(kernels=k, **config), urdf=path,
                                   grasp_axis=np.array([0.0, 0.0, -1.0])) for k in ("c", "python")]
    assert backends[0].clearance._kernel_module is not None
    assert backends[0].self_collision._kernel_module is not None
    assert backends[0].clearance.kernel_fallback == ""
    rng = np.random.default_rng(9)
    obstacle_rows = self_rows = 0
    for trial in range(60):
        q = grasp_configuration + rng.normal(0.0, 0.3 if trial % 2 else 0.1, 17)
        m = int(rng.integers(1, 6))
        obstacles = np.c_[PARCEL_CENTER + rng.normal(0.0, 0.15, (m, 3)), rng.uniform(0.0, 0.05, m),
                          rng.normal(0.0, 0.05, (m, 3))]
        if trial % 3 == 0:
            for b in backends:
                b.clearance.set_parcel((0.12, 0.24, 0.12), np.linalg.inv(grasp.left_in_object))
        out = []
        for b in backends:
            pin.computeJointJacobians(b.model, b.data, q)
            hand = pin.updateFramePlacement(b.model, b.data, b.frame_ids[0]).homogeneous
            count = b.clearance.fill(b.model, b.data, obstacles, hand, 1e-3, b._obstacle_rows,
                                     b._obstacle_lower, b._obstacle_upper, b.active, q=q)
            # rows matched by (distance, body): capsules sharing an end sphere tie in distance
            cp = b.clearance.pairs
            ko = sorted(range(count), key=lambda k: (round(cp[k][0], 9), cp[k][1]))
            sc = b.self_collision
            sc.rows_used = 0
            n_self = sc.fill(b.model, b.data, 1e-3, b._self_rows, b._self_lower, b._self_upper,
                             b.active, q=q)
            pairs = sc.pairs
            order = sorted(range(n_self), key=lambda k: (pairs[k][1], round(pairs[k][0], 9),
                                                         round(b._self_lower[k], 6)))
            out.append((count, b._obstacle_rows[ko], b._obstacle_lower[ko],
                        [cp[k][1] for k in ko], n_self, b._self_rows[order], b._self_lower[order]))
        (c0, r0, l0, p0, s0, sr0, sl0), (c1, r1, l1, p1, s1, sr1, sl1) = out
        assert c0 == c1 and p0 == p1 and s0 == s1
        np.testing.assert_allclose(r0, r1, rtol=0, atol=1e-12)
        np.testing.assert_allclose(l0, l1, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(sr0, sr1, rtol=0, atol=1e-12)
        np.testing.assert_allclose(sl0, sl1, rtol=1e-12, atol=1e-12)
        obstacle_rows += c0
        self_rows += s0
    assert obstacle_rows > 50 and self_rows > 50


def test_commands_equal_python_on_turned_joint_axes(grasp, grasp_configuration, turned_urdf):
    """The whole tick (Composer, obstacle and self-collision rows, SafetyFilter) on the
    turned model, an obstacle beside the right forearm: the same commands as Python."""
    _, path = turned_urdf

    def skills():
        return [(MinimumJerkObjectTrajectory(PARCEL_CENTER, PARCEL_CENTER + np.array([0.0, 0.1, 0.05]),
                                             0.4), 1.0)]

    controllers = [DualArmController(grasp=grasp, skills=skills(), urdf=path, config=ControllerConfig(
        dt=1e-3, kernels=k, self_collision=True)) for k in ("c", "python")]
    assert controllers[0]._filter is not None and controllers[0].backend._composer is not None
    sensors = {"obstacles": np.array([[-0.22, 0.26, 0.10, 0.03]])}
    q, dq = grasp_configuration.copy(), np.zeros(17)
    worst = 0.0
    for k in range(500):
        (c0, s0), (c1, s1) = [c.step(q, dq, sensors, k * 1e-3) for c in controllers]
        assert s0.code == s1.code
        worst = max(worst, float(np.abs(c0.velocity - c1.velocity).max()),
                    float(np.abs(c0.position - c1.position).max()))
        q, dq = c0.position, c0.velocity
    assert worst < 1e-9
    assert controllers[0].backend.clearance.rows_used > 0


def test_rows_equal_python_on_a_14_joint_model(grasp, grasp_configuration):
    """The torso joints locked out of the model (pinocchio's buildReducedModel): 14 joints,
    q (14,); the kernels' rows equal the Python path's, to 1e-12."""
    from qpdual.control.collision_cover import CollisionCover, SelfCollisionPairs
    from qpdual.control.constraints import ObstacleClearance, SelfCollisionAvoidance
    from qpdual.resources import icub_urdf

    urdf = str(icub_urdf())
    full = pin.buildModelFromUrdf(urdf)
    q_torso = grasp_configuration.copy()
    model = pin.buildReducedModel(full, [1, 2, 3], q_torso)
    assert model.nq == 14
    hand = model.getFrameId("l_hand")
    cover = CollisionCover.from_urdf(model, urdf)
    names = {c.name for c in cover.capsules} | {s.name for s in cover.shapes}
    pairs = SelfCollisionPairs.from_cover(
        cover, model, icub.nominal_configuration()[3:],
        hand_joints=(model.getJointId("l_wrist_yaw"), model.getJointId("r_wrist_yaw")),
        touching=0.01, listed=tuple(p for p in icub.SELF_COLLISION_DISABLED
                                    if p[0] in names and p[1] in names))
    assert len(pairs.pairs) > 100
    built = {}
    for k in ("c", "python"):
        module = kernels._module if k == "c" else None
        built[k] = (ObstacleClearance(model, urdf, capacity=8, influence=0.1, safety=0.01,
                                      damping=0.5, left_hand_frame=hand, kernels=module,
                                      cover=cover),
                    SelfCollisionAvoidance(model, cover, pairs, capacity=32, influence=0.08,
                                           safety=0.01, speed=0.2, left_hand_frame=hand,
                                           kernels=module))
    assert built["c"][0]._kernel_module is not None and built["c"][1]._kernel_module is not None
    data = model.createData()
    rng = np.random.default_rng(14)
    totals = [0, 0]
    for trial in range(40):
        q = grasp_configuration[3:] + rng.normal(0.0, 0.3, 14)
        m = int(rng.integers(1, 6))
        obstacles = np.c_[PARCEL_CENTER + rng.normal(0.0, 0.15, (m, 3)), rng.uniform(0.0, 0.05, m)]
        pin.computeJointJacobians(model, data, q)
        pose = pin.updateFramePlacement(model, data, hand).homogeneous
        out = {}
        for k, (clearance, sc) in built.items():
            rows, lo, up = np.zeros((8, 14)), np.zeros(8), np.zeros(8)
            n_obs = clearance.fill(model, data, obstacles, pose, 1e-3, rows, lo, up,
                                   slice(0, 14), q=q if k == "c" else None)
            cp = clearance.pairs
            ko = sorted(range(n_obs), key=lambda i: (round(cp[i][0], 9), cp[i][1]))
            srows, slo, sup = np.zeros((32, 14)), np.zeros(32), np.zeros(32)
            sc.rows_used = 0
            n_self = sc.fill(model, data, 1e-3, srows, slo, sup, slice(0, 14),
                             q=q if k == "c" else None)
            p = sc.pairs
            order = sorted(range(n_self), key=lambda i: (p[i][1], round(p[i][0], 9), round(slo[i], 6)))
            out[k] = (n_obs, rows[ko], lo[ko], n_self, srows[order], slo[order])
        a, b = out["c"], out["python"]
        assert a[0] == b[0] and a[3] == b[3]
        for x, y in zip(a, b):
            np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-12)
        totals[0] += a[0]
        totals[1] += a[3]
    assert totals[0] > 30 and totals[1] > 30


# -- the Composer's own hand kinematics (compose_at) ------------------------------------------
def pinocchio_hands(backend, q: np.ndarray) -> list[np.ndarray]:
    """TL, TR (framesForwardKinematics) and JL, JR (getFrameJacobian LOCAL_WORLD_ALIGNED) at
    q by Pinocchio, on a data of their own."""
    model = backend.model
    data = model.createData()
    pin.framesForwardKinematics(model, data, q)
    pin.computeJointJacobians(model, data, q)
    return ([data.oMf[f].homogeneous for f in backend.frame_ids] +
            [pin.getFrameJacobian(model, data, f, pin.LOCAL_WORLD_ALIGNED)
             for f in backend.frame_ids])


def own_hands(backend) -> list[np.ndarray]:
    return [*backend._kernel_poses, *backend._hand_jacobians]


def sample_configuration(description, rng, k: int) -> np.ndarray:
    """Every other sample inside the joint limits, the others up to half the range past
    them."""
    margin = (0.5 if k % 2 else 0.0) * (description.upper - description.lower)
    return rng.uniform(description.lower - margin, description.upper + margin)


@pytest.mark.parametrize("lock_torso", [False, True], ids=["all-joints", "torso-locked"])
@pytest.mark.parametrize("robot", ["icub", "icub-official", "baxter"])
def test_the_composers_own_hand_kinematics_equal_pinocchio_on_every_robot(robot, lock_torso):
    """TL, TR, JL, JR of compose_at (the joint frames of the kernels' revolute tree, then
    each hand frame's placement in its joint) against Pinocchio's, to 1e-12, over 300
    configurations inside and outside the limits; the backend's hand_transforms are views
    of the kernel's buffers."""
    backend = PinocchioQPBackend(ControllerConfig(kernels="c", lock_torso=lock_torso), robot=robot)
    assert backend._own_kinematics and backend._composer is not None
    assert backend.n == backend.n_model - (backend.description.n_locked if lock_torso else 0)
    description = backend.description
    rng = np.random.default_rng(17)
    outside = kernel_ticks = 0
    for k in range(300):
        q = sample_configuration(description, rng, k)
        outside += bool(np.any((q < description.lower) | (q > description.upper)))
        backend.compose(q, random_references(backend, q, rng), ("hard", "soft", "off")[k % 3])
        for mine, theirs in zip(own_hands(backend), pinocchio_hands(backend, q)):
            assert np.abs(mine - theirs).max() < 1e-12
        if backend._error_norms is None:  # the kernel's tick (not declined near pi)
            kernel_ticks += 1
            assert all(np.shares_memory(a, b)
                       for a, b in zip(backend.hand_transforms, backend._kernel_poses))
    assert outside == 150 and kernel_ticks > 290


@pytest.mark.parametrize("lock_torso", [False, True], ids=["17dof", "14dof"])
def test_the_composers_own_kinematics_and_qp_on_turned_joint_axes(turned_urdf, lock_torso):
    """Revolute-y and unaligned joint axes (the turned iCub models): the own kinematics
    equal Pinocchio's to 1e-12, and the composed QP (H, c, rows, bounds, errors) the
    kernels-off path's."""
    turn, path = turned_urdf
    backends = [PinocchioQPBackend(ControllerConfig(kernels=k, lock_torso=lock_torso,
                                                    relative_task=True), urdf=path,
                                   grasp_axis=np.array([0.0, 0.0, -1.0])) for k in ("c", "python")]
    assert backends[0]._own_kinematics
    kinds = {backends[0].model.joints[j].shortname() for j in range(1, 18)}
    assert kinds == ({"JointModelRY"} if turn == "x90" else {"JointModelRevoluteUnaligned"})
    description = backends[0].description
    rng = np.random.default_rng(23)
    for k in range(100):
        q = sample_configuration(description, rng, k)
        references = random_references(backends[0], q, rng)
        mode = ("hard", "soft", "off")[k % 3]
        results = []
        for backend in backends:
            backend.compose(q, references, mode)
            results.append(composed(backend))
        for mine, theirs in zip(own_hands(backends[0]), pinocchio_hands(backends[0], q)):
            assert np.abs(mine - theirs).max() < 1e-12
        assert_same_composition(*results)


def test_a_constraint_on_its_python_path_still_gets_pinocchios_kinematics(grasp, grasp_configuration):
    """Obstacle rows past the kernel's 64 (their Python path reads the Pinocchio data):
    with the composer's own kinematics, the backend still runs Pinocchio's for them, and
    the whole QP equals the kernels-off path's."""
    config = dict(obstacle_influence_distance=0.3, max_obstacle_rows=65)
    backends = [PinocchioQPBackend(ControllerConfig(kernels=k, **config),
                                   grasp_axis=np.array([0.0, 0.0, -1.0])) for k in ("c", "python")]
    assert backends[0]._own_kinematics and backends[0].clearance._kernel_module is None
    assert backends[0]._data_needed and not PinocchioQPBackend(
        ControllerConfig(kernels="c", obstacle_influence_distance=0.3))._data_needed
    rng = np.random.default_rng(29)
    rows = 0
    for _ in range(20):
        q = grasp_configuration + rng.normal(0.0, 0.2, 17)
        obstacles = np.c_[PARCEL_CENTER + rng.normal(0.0, 0.1, (3, 3)), rng.uniform(0.0, 0.04, 3)]
        references = random_references(backends[0], q, rng)
        results = []
        for backend in backends:
            backend.compose(q, references, "hard", obstacles)
            results.append(composed(backend))
        assert_same_composition(*results)
        rows += backends[0].clearance.rows_used
    assert rows > 20


def test_the_composers_own_kinematics_are_all_or_nothing(grasp_configuration):
    """compose_at needs the six kinematics arrays; half of them, or a hand frame on no
    joint of the table, is refused by name."""
    backend = PinocchioQPBackend(ControllerConfig(kernels="c"))
    buffers = composer_buffers(backend, joints=17)
    plain = kernels._module.Composer(**buffers)
    with pytest.raises(RuntimeError, match="built without joint_table"):
        plain.compose_at(grasp_configuration, HandReferences().data, 0)
    table = revolute_joint_table_of(backend)
    frames = np.array([kernels.pack("frame", rotation=np.eye(3), translation=np.zeros(3), joint=j)
                       for j in (10, 17)])
    out = dict(pose_left=np.zeros((4, 4)), pose_right=np.zeros((4, 4)),
               jacobian_left=np.zeros((6, 17)), jacobian_right=np.zeros((6, 17)))
    with pytest.raises(ValueError, match="give all or none"):
        kernels._module.Composer(**buffers, joint_table=table, hand_frames=frames)
    bad = frames.copy()
    bad[1, kernels.LAYOUTS["frame"]["joint"][0]] = 18.0
    with pytest.raises(ValueError, match=r"hand_frames: row 1: expected a joint 0 \.\. 17"):
        kernels._module.Composer(**buffers, joint_table=table, hand_frames=bad, **out)
    with pytest.raises(ValueError, match=r"jacobian_left: expected shape \(6, 17\)"):
        kernels._module.Composer(**buffers, joint_table=table, hand_frames=frames,
                                 **{**out, "jacobian_left": np.zeros((6, 14))})
    # a frame on the root: a constant pose and a zero Jacobian
    root = frames.copy()
    root[0, kernels.LAYOUTS["frame"]["joint"][0]] = 0.0
    own = kernels._module.Composer(**buffers, joint_table=table, hand_frames=root, **out)
    own.compose_at(grasp_configuration, HandReferences().data, 2)
    np.testing.assert_array_equal(out["pose_left"], np.eye(4))
    np.testing.assert_array_equal(out["jacobian_left"], 0.0)
    assert np.abs(out["jacobian_right"][:, 10:]).max() > 0.1  # the right arm's joints


def revolute_joint_table_of(backend) -> np.ndarray:
    from qpdual.control.constraints import revolute_joint_table

    table, reason = revolute_joint_table(backend.model)
    assert table is not None, reason
    return table


def test_composer_and_safety_filter_take_the_models_joint_count(grasp, grasp_configuration):
    """Joints past the controlled ones (q and Jacobians of 20 joints, 3 of them idle) change
    nothing; more than MAX_N joints, or a box too short for them, is refused by name."""
    controller = DualArmController(grasp=grasp, config=ControllerConfig(kernels="c"))
    controller.step(grasp_configuration, np.zeros(17), {}, 0.0)
    backend = controller.backend
    problem = backend.problem
    buffers = composer_buffers(backend)
    wide = kernels._module.Composer(**buffers, joints=20)
    rng = np.random.default_rng(2)
    refs = controller.references.data
    for _ in range(10):
        q = grasp_configuration + rng.normal(0.0, 0.2, 17)
        pin.computeJointJacobians(backend.model, backend.data, q)
        TL = pin.updateFramePlacement(backend.model, backend.data, backend.frame_ids[0]).homogeneous
        TR = pin.updateFramePlacement(backend.model, backend.data, backend.frame_ids[1]).homogeneous
        JL = pin.getFrameJacobian(backend.model, backend.data, backend.frame_ids[0], pin.LOCAL_WORLD_ALIGNED)
        JR = pin.getFrameJacobian(backend.model, backend.data, backend.frame_ids[1], pin.LOCAL_WORLD_ALIGNED)
        assert backend._composer.compose(q, JL, JR, TL, TR, refs, 0)
        expected = (problem.hessian.copy(), problem.gradient.copy(), problem.bounds.copy())
        pad = rng.normal(size=(6, 3))
        assert wide.compose(np.r_[q, 1.0, 2.0, 3.0], np.c_[JL, pad], np.c_[JR, pad], TL, TR, refs, 0)
        for a, b in zip(expected, (problem.hessian, problem.gradient, problem.bounds)):
            np.testing.assert_array_equal(a, b)
        with pytest.raises(ValueError, match=r"q: expected shape \(20,\)"):
            wide.compose(q, JL, JR, TL, TR, refs, 0)
    # the safety filter on 17 joints and on the same 17 plus 3 idle ones
    c = controller
    box, rows = c.backend.full_bounds, c.backend.safety_rows
    m = rows.shape[0]
    step = c.config.max_acceleration * c.config.dt
    narrow = dict(true_lower=c._true_lower, true_upper=c._true_upper,
                  limit_lower=c._limits.lower, limit_upper=c._limits.upper, box=box,
                  matrix=rows, q_projected=np.empty(17), dt=c.config.dt, step=step, locked=0)
    big = np.full(3, 10.0)
    wide_box = np.c_[box[:, :17], [[-1.0] * 3, [1.0] * 3], box[:, 17:17 + m]]
    filters = [kernels._module.SafetyFilter(**narrow, joints=17),
               kernels._module.SafetyFilter(
                   true_lower=np.r_[c._true_lower, -big], true_upper=np.r_[c._true_upper, big],
                   limit_lower=np.r_[c._limits.lower, -big], limit_upper=np.r_[c._limits.upper, big],
                   box=wide_box, matrix=np.c_[rows, np.zeros((m, 3))], q_projected=np.empty(20),
                   dt=c.config.dt, step=step, locked=0, joints=20)]
    for _ in range(100):
        q = grasp_configuration + rng.normal(0.0, 0.2, 17)
        previous = rng.normal(0.0, 0.5, 17)
        velocity = previous + rng.normal(0.0, 0.3, 17)
        out17, pos17, out20, pos20 = np.zeros(17), np.zeros(17), np.zeros(20), np.zeros(20)
        flags17 = filters[0].filter(q, previous, velocity, out17, pos17)
        flags20 = filters[1].filter(np.r_[q, 0, 0, 0], np.r_[previous, 0, 0, 0],
                                    np.r_[velocity, 0, 0, 0], out20, pos20)
        assert flags17 == flags20
        np.testing.assert_array_equal(out20[:17], out17)
        if flags17[1]:
            np.testing.assert_array_equal(pos20[:17], pos17)
    with pytest.raises(ValueError, match="joints: expected 1 to 64 joints, got 65"):
        kernels._module.SafetyFilter(**narrow, joints=65)
    with pytest.raises(ValueError, match=r"true_lower: expected shape \(18,\)"):
        kernels._module.SafetyFilter(**narrow, joints=18)
    with pytest.raises(ValueError, match="locked: expected 0 to 17"):
        kernels._module.SafetyFilter(**{**narrow, "locked": 18}, joints=17)
    with pytest.raises(TypeError, match="keyword arguments only"):
        kernels._module.SafetyFilter(*narrow.values(), 17)


def test_clearance_and_self_collision_kernels_take_keywords_and_check_the_joint_table(
        grasp, grasp_configuration):
    from qpdual.control.backends.pinocchio_qp import PinocchioQPBackend

    backend = PinocchioQPBackend(ControllerConfig(kernels="c", self_collision=True))
    sc = backend.self_collision
    table = sc._joint_table
    assert table.shape == (17, kernels.layout_size("joint"))
    arguments = dict(joints=table, capsules=sc._capsule_table, pairs=sc._pair_table,
                     rows=np.zeros((4, 17)), lower=np.zeros(4), upper=np.zeros(4),
                     out=np.zeros((4, 3)), influence=0.05, safety=0.01, speed=0.1,
                     end_tolerance=0.002, first_column=0)
    kernels._module.SelfCollision(**arguments)
    with pytest.raises(TypeError, match="keyword arguments only"):
        kernels._module.SelfCollision(*arguments.values())
    axis = kernels.LAYOUTS["joint"]["axis"][0]
    bad = table.copy()
    bad[4, axis:axis + 3] = [0.0, 0.0, 2.0]
    with pytest.raises(ValueError, match="joints: row 4: expected a unit joint axis"):
        kernels._module.SelfCollision(**{**arguments, "joints": bad})
    bad = table.copy()
    bad[2, kernels.LAYOUTS["joint"]["parent"][0]] = 5.0
    with pytest.raises(ValueError, match="joints: row 2: expected a topologically ordered tree"):
        kernels._module.SelfCollision(**{**arguments, "joints": bad})
    with pytest.raises(ValueError, match="joints: expected 1 to 64 joints, got 65"):
        kernels._module.SelfCollision(**{**arguments, "joints": np.zeros((65, table.shape[1]))})
    with pytest.raises(ValueError, match="capsules: row 0: joint out of range 1 .. 3"):
        kernels._module.SelfCollision(**{**arguments, "joints": table[:3],
                                         "rows": np.zeros((4, 3))})
    clearance = backend.clearance
    with pytest.raises(TypeError, match="keyword arguments only"):
        kernels._module.Clearance(table, clearance._capsule_table)


def test_a_model_the_kernels_do_not_take_runs_python_and_says_why(tmp_path, caplog):
    """A prismatic joint (the obstacle rows' culling assumes revolute chains): the Python
    path runs for both constraints, and the log names the joint."""
    import logging
    from qpdual.control.collision_cover import CollisionCover
    from qpdual.control.constraints import ObstacleClearance, revolute_joint_table
    from qpdual.resources import icub_urdf

    text = open(icub_urdf(), encoding="utf-8").read()
    text = text.replace('<joint name="l_elbow" type="revolute">', '<joint name="l_elbow" type="prismatic">')
    path = tmp_path / "prismatic.urdf"
    path.write_text(text, encoding="utf-8")
    model = pin.buildModelFromUrdf(str(path))
    table, reason = revolute_joint_table(model)
    assert table is None and "'l_elbow' is a JointModelP" in reason
    with caplog.at_level(logging.WARNING, logger="qpdual.kernels"):
        clearance = ObstacleClearance(model, str(path), capacity=8, influence=0.1, safety=0.01,
                                      damping=0.5, left_hand_frame=model.getFrameId("l_hand"),
                                      kernels=kernels._module,
                                      cover=CollisionCover.from_urdf(model, str(path)))
    assert clearance._kernel_module is None and clearance.kernel_fallback == reason
    assert "obstacle_clearance: the C kernel is not used" in caplog.text and "l_elbow" in caplog.text


def test_layouts_set_every_entry_exactly_once():
    """Every exported layout covers its vector without gaps or overlaps; pack() sets each
    field once, by name, and refuses missing, unknown and wrongly sized ones; the Python
    HandReferences views agree with the kernels' "references" layout."""
    from qpdual.control.config import _REFERENCE_FIELDS

    assert set(kernels.LAYOUTS) >= {"consts", "references", "grasp", "parcel", "placo", "joint",
                                    "frame"}
    for name, spec in kernels.LAYOUTS.items():
        counts = {size: 5 for _, size in spec.values() if isinstance(size, str)}
        length = kernels.layout_size(name, **counts)
        hits = np.zeros(length, dtype=int)
        for offset, size in spec.values():
            hits[offset:offset + (counts[size] if isinstance(size, str) else size)] += 1
        np.testing.assert_array_equal(hits, 1, err_msg=name)
        # pack: distinct values per field land where the layout says
        fields = {}
        for k, (field, (offset, size)) in enumerate(spec.items()):
            size = counts[size] if isinstance(size, str) else size
            fields[field] = 5 if field in counts else 100.0 * (k + 1) + np.arange(size)
        packed = kernels.pack(name, **fields)
        assert packed.shape == (length,)
        for field, (offset, size) in spec.items():
            size = counts[size] if isinstance(size, str) else size
            np.testing.assert_array_equal(packed[offset:offset + size], np.ravel(fields[field]))
        with pytest.raises(ValueError, match="missing fields"):
            kernels.pack(name, **dict(list(fields.items())[1:]))
        with pytest.raises(ValueError, match=r"unknown fields \['extra'\]"):
            kernels.pack(name, **fields, extra=1.0)
    with pytest.raises(ValueError, match="chain_basis: expected 9 values, got 4"):
        kernels.pack("consts", **{**{f: 1 for f in kernels.LAYOUTS["consts"]}, "rest": np.zeros(1),
                                  "chain_basis": np.zeros(4)})
    references = kernels.LAYOUTS["references"]
    assert {f: (o, s) for f, (o, s) in references.items()} == {
        f: (start, int(np.prod(shape))) for f, (start, shape) in _REFERENCE_FIELDS.items()}


def test_one_switch_config_and_environment(monkeypatch, grasp):
    """config.kernels "auto" defers to QPDUAL_KERNELS; "c"/"python" in the config win."""
    monkeypatch.setenv("QPDUAL_KERNELS", "python")
    assert kernels.resolve("auto") is None
    assert kernels.resolve("c") is kernels._module
    controller = DualArmController(grasp=grasp, config=ControllerConfig())
    assert controller.backend.kernels is None and controller._filter is None
    assert controller.backend.clearance is None or controller.backend.clearance._kernel_module is None
    monkeypatch.setenv("QPDUAL_KERNELS", "C")
    assert kernels.resolve("auto") is kernels._module
    assert DualArmController(grasp=grasp, config=ControllerConfig()).backend._composer is not None
    monkeypatch.setenv("QPDUAL_KERNELS", "auto")
    assert kernels.resolve() is kernels._module
    monkeypatch.delenv("QPDUAL_KERNELS")
    assert kernels.resolve() is kernels._module
    assert kernels.resolve("python") is None
    monkeypatch.setenv("QPDUAL_KERNELS", "fortran")
    with pytest.raises(ValueError, match="QPDUAL_KERNELS='fortran': expected one of auto, c, python"):
        kernels.resolve("auto")
    assert kernels.resolve("python") is None  # the config's explicit choice does not read it
    with pytest.raises(ValueError, match="config.kernels"):
        kernels.resolve("fast")
    monkeypatch.setenv("QPDUAL_KERNELS", "c")
    monkeypatch.setattr(kernels, "_module", None)
    with pytest.raises(RuntimeError, match="QPDUAL_KERNELS: 'c' requested"):
        kernels.resolve("auto")
