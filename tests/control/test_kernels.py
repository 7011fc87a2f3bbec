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
from qpdual.control.backends.pinocchio_qp import robot_linear_constraints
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


@pytest.mark.parametrize("lock_torso", [False, True], ids=["17dof", "14dof"])
@pytest.mark.parametrize("relative_task", [False, True], ids=["chain", "chain+relative"])
@pytest.mark.parametrize("mode", ["hard", "soft", "off"])
def test_compose_equals_python_on_random_configurations(grasp, grasp_configuration, lock_torso,
                                                        relative_task, mode):
    controllers = pair(grasp, lock_torso=lock_torso, relative_task=relative_task)
    for c in controllers:
        c.step(grasp_configuration, np.zeros(17), {}, 0.0)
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
            backend = c.backend
            backend.compose(q, references, mode)
            problem = backend.problem
            results.append((problem.hessian.copy(), problem.gradient.copy(),
                            problem.constraint_matrix.copy(), problem.bounds.copy(),
                            np.array(backend.tracking_errors()), problem.equality_active))
        for a, b in zip(results[0][:5], results[1][:5]):
            assert relative_error(a, b) < 1e-12
        assert results[0][5] == results[1][5] == (mode == "hard")


def test_compose_leaves_rotation_errors_near_pi_to_python(grasp, grasp_configuration):
    c_path, python_path = pair(grasp)
    for c in (c_path, python_path):
        c.step(grasp_configuration, np.zeros(17), {}, 0.0)
    references = c_path.references
    # left reference turned by pi - 1e-4 about x: log3 is near its singular branch
    references.left_rotation = references.left_rotation @ pin.exp3(np.array([np.pi - 1e-4, 0, 0]))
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
    assert backend._composer.compose(q, JL, JR, TL, TR, references.data, 0) is False
    np.testing.assert_array_equal(problem.hessian, before)  # nothing written
    # ... and the backend's compose falls back to Python: same QP as the Python path
    results = []
    for c in (c_path, python_path):
        c.backend.compose(q, references, "hard")
        results.append((c.backend.problem.hessian.copy(), c.backend.problem.gradient.copy()))
    for a, b in zip(*results):
        assert relative_error(a, b) < 1e-12
    assert c_path.backend.tracking_errors()[1] == pytest.approx(np.pi - 1e-4, abs=1e-4)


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
    common path and its hand-over to the Python row projection."""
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
    assert projected > 0  # the hand-over to the row projection was exercised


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
    problem = backend.problem
    limits = backend.stacked_limits
    buffers = [backend._consts, backend._rows, backend._rhs, problem.hessian, problem.gradient,
               backend._equality_bounds, backend._norms, backend._q_projected,
               backend._true_lower, backend._true_upper, limits.matrix, limits.bounds[0],
               limits.bounds[1], limits.speed, problem.bounds[0, :limits.size],
               problem.bounds[1, :limits.size], limits.inv_dt, limits.two_braking]
    kernels._module.Composer(*buffers)  # the backend's own: accepted
    readonly = backend._norms.copy()
    readonly.flags.writeable = False
    for index, bad, message in ((6, readonly, "norms: expected a writable float64 array"),
                                (3, np.zeros((17, 17)).T[:, ::2], "hessian: expected shape"),
                                (1, np.zeros((3, 17)), "rows: expected shape"),
                                (0, backend._consts[:-1], "consts: inconsistent layout")):
        args = list(buffers)
        args[index] = bad
        with pytest.raises(ValueError, match=message):
            kernels._module.Composer(*args)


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
    check = kernels._module.finite_joint_vectors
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
        np.testing.assert_allclose(r0, r1, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(np.isinf(l0), np.isinf(l1))
        np.testing.assert_allclose(l0[np.isfinite(l0)], l1[np.isfinite(l1)], rtol=1e-12, atol=1e-12)
        np.testing.assert_array_equal(u0, u1)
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
