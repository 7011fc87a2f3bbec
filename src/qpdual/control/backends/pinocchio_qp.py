"""Backend (a): Pinocchio kinematics, the QP of :mod:`qpdual.control.qp`, any solver.

Per tick: both hands' poses and Jacobians (the C composer's own kinematics of the
revolute joint tree, else one Pinocchio ``computeJointJacobians`` pass), the QP composed
in preallocated buffers, solved by DAQP directly or any solver through qpsolvers, and the
result projected so that the limits hold exactly.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path

import numpy as np
import pinocchio as pin

from qpdual import kernels as kernel_modules
from qpdual.control.collision_cover import SelfCollisionPairs
from qpdual.control.config import ControllerConfig, HandReferences
from qpdual.control.constraints import (
    ClosedChainConstraint,
    JointPositionLimits,
    LinearJointConstraints,
    ObstacleClearance,
    SelfCollisionAvoidance,
    StackedLimits,
    VelocityLimits,
    revolute_joint_table,
)
from qpdual.control.qp import QPProblem, build_qp, check_solver, solve_qp
from qpdual.control.tasks import Damping, FrameState, FrameTask, PostureTask, RelativeFrameTask
from qpdual.robot.description import RobotDescription, load_robot


def controller_joint_limits(robot: RobotDescription, margin: float) -> tuple[np.ndarray, np.ndarray]:
    """The position limits the controller plans with (rad, ``robot.joint_names`` order):
    the description's limits (URDF, or its overrides) shrunk by ``margin`` rad on each side
    (:attr:`ControllerConfig.position_limit_margin`)."""
    lower, upper = robot.lower, robot.upper
    if np.any(upper - lower <= 2.0 * margin):
        raise ValueError(f"config.position_limit_margin: {margin} rad leaves an empty joint range")
    return lower + margin, upper - margin


_LWA = pin.LOCAL_WORLD_ALIGNED
#: Closed-chain modes as the C kernel numbers them.
_MODES = {"hard": 0, "soft": 1, "off": 2}


def robot_linear_constraints(robot: RobotDescription, active: slice, braking: float = np.inf,
                             margin: float = 0.0) -> LinearJointConstraints:
    """The description's extra linear joint rows (the iCub's shoulder and elbow rows) over
    the controlled joints ``active``; finite row bounds are shrunk by ``margin`` (rad on
    the row value) as the joint limits are. Raises ``ValueError`` without rows."""
    rows = robot.linear
    if rows is None:
        raise ValueError(f"robot {robot.name!r}: the description has no linear_rows")
    lower, upper = rows.lower + margin, rows.upper - margin  # inf stays inf
    return LinearJointConstraints(np.array(rows.matrix[:, active]), lower, upper,
                                  list(rows.names), braking=braking)


def braking_deceleration(config: ControllerConfig) -> float:
    """Deceleration (rad/s^2) the limits plan with: half the anti-jump filter's bound, so
    a joint can always stop at a limit without the filter cutting the command."""
    return 0.5 * config.max_acceleration


def resolve_grasp_axis(grasp_axis: np.ndarray | None, grasp=None) -> np.ndarray:
    """The grasp axis in the left-hand frame a backend's closed chain needs: ``grasp_axis``
    when given, else ``grasp.axis_in_left_hand()`` of a
    :class:`~qpdual.control.controller.Grasp`, else the palms-facing grasp's
    (``Grasp.palms_facing``, the hands' y apart: ``[0, 0, -1]`` in the left-hand frame)."""
    if grasp_axis is not None:
        if grasp is not None:
            raise ValueError("grasp_axis: give grasp_axis or grasp, not both")
        return np.asarray(grasp_axis, dtype=float)
    if grasp is not None:
        return grasp.axis_in_left_hand()
    from qpdual.control.controller import Grasp

    return Grasp.palms_facing(np.zeros(3), 1.0).axis_in_left_hand()


class PinocchioQPBackend:
    """The IK step: one joint-velocity QP on the Pinocchio iCub model (backend "pinocchio").

    This is the public layer below :class:`~qpdual.control.controller.DualArmController`
    for a benchmark or another controller that makes its own hand references (no skills,
    no eq:merge, no safety filter or anti-jump filter: those are the controller's)::

        backend = PinocchioQPBackend(ControllerConfig())          # palms-facing grasp axis
        references = HandReferences(left_position=..., left_rotation=..., ...)
        references.update_relative()                              # the closed-chain target
        dq = backend.solve(q, references)                         # (n,) rad/s

    Parameters
    ----------
    config:
        :class:`~qpdual.control.config.ControllerConfig`: weights, gains, ``dt`` (the
        joint position limits are integrated over it), solver, torso lock.
    grasp_axis:
        (3,) direction left contact -> right contact in the left-hand frame: the only
        relative motion the hard closed chain allows. ``None``: from ``grasp`` (a
        :class:`~qpdual.control.controller.Grasp`), or the palms-facing grasp's
        ``[0, 0, -1]`` (see :func:`resolve_grasp_axis`).
    urdf:
        Override of the description's URDF (same joints).
    robot:
        :class:`~qpdual.robot.description.RobotDescription`, bundled name or file
        (default ``"icub"``): joints, limits, hands, linear rows, posture.

    :meth:`solve` ``(q, references, closed_chain_mode=None, obstacles=None)``: ``q`` (n,)
    rad in ``robot.joint_names`` order, ``references`` a
    :class:`~qpdual.control.config.HandReferences` (poses and eq:merge twists, root
    frame), ``closed_chain_mode`` ``"hard"``/``"soft"``/``"off"`` (default: the config's),
    ``obstacles`` (m, 4) spheres ``[x, y, z, radius]`` (m). Returns the n joint
    velocities (rad/s, zero on locked joints); raises
    :class:`~qpdual.control.qp.InfeasibleQPError` (naming the conflicting constraints) or
    :class:`~qpdual.control.qp.SolverFailedError`. The composed QP of the last call is
    :attr:`problem` (:class:`~qpdual.control.qp.QPProblem`).
    """

    name = "pinocchio"

    def __init__(self, config: ControllerConfig, grasp_axis: np.ndarray | None = None,
                 urdf: str | Path | None = None, *, grasp=None,
                 robot: RobotDescription | str | None = None):
        self.config = config
        #: The robot description (:mod:`qpdual.robot.description`).
        self.description = robot = load_robot(robot)
        self.urdf = str(urdf or robot.urdf)
        grasp_axis = resolve_grasp_axis(grasp_axis, grasp)
        #: The compiled kernels (:mod:`qpdual.kernels`), or ``None``: pure Python.
        self.kernels = kernel_modules.resolve(config.kernels)
        # ControllerConfig resolves the defaults: a solver and the row count for this backend
        assert config.solver is not None and config.max_obstacle_rows is not None
        self.solver = check_solver(config.solver, direct=config.direct)
        self.model = robot.build_model() if urdf is None else pin.buildModelFromUrdf(self.urdf)
        if tuple(self.model.names[1:]) != robot.joint_names:
            raise ValueError(f"urdf: {self.urdf}: joint order differs from robot "
                             f"{robot.name!r}'s joints {list(robot.joint_names)}")
        self.data = self.model.createData()
        #: Joints of the model (the command's length) and the controlled ones.
        self.n_model = n_model = robot.n_joints
        first = robot.n_locked if config.lock_torso else 0
        self.active = slice(first, n_model)
        self.n = n_model - first
        self.frame_ids = (self.model.getFrameId(robot.hand_frame("left")),
                          self.model.getFrameId(robot.hand_frame("right")))
        # q is projected into the true limits; the bounds use the shrunk ones (their
        # distances are clamped at 0, so a joint inside the margin may not go further out).
        true_lower, true_upper = robot.lower, robot.upper
        self._true_lower = true_lower[self.active].copy()
        self._true_upper = true_upper[self.active].copy()
        lower, upper = controller_joint_limits(robot, config.position_limit_margin)
        braking = braking_deceleration(config)
        self.position_limits = JointPositionLimits(lower[self.active], upper[self.active],
                                                   braking=braking)
        self.velocity_limits = VelocityLimits(np.array(robot.velocity_limit[self.active]))
        self.linear = (robot_linear_constraints(robot, self.active, braking,
                                                config.position_limit_margin)
                       if config.linear_constraints and robot.linear is not None else None)
        self.hand_tasks = tuple(
            FrameTask(robot.hand_frame(side), position_weight=config.hand_position_weight,
                      orientation_weight=config.hand_orientation_weight, gain=config.hand_gain,
                      max_feedback_speed=config.max_feedback_speed)
            for side in ("left", "right"))
        self.relative = RelativeFrameTask(
            robot.hand_frame("left"), robot.hand_frame("right"), position_weight=config.hand_position_weight,
            orientation_weight=config.hand_orientation_weight, gain=config.closed_chain_gain)
        self.closed_chain = ClosedChainConstraint(self.relative, grasp_axis)
        rest = (np.asarray(config.rest_posture) if config.rest_posture is not None
                else robot.nominal)
        if rest.shape != (n_model,):
            raise ValueError(f"config.rest_posture: expected {n_model} joint values (rad) for "
                             f"robot {robot.name!r}, got {rest.shape[0]}")
        self.posture = PostureTask(rest[self.active], weight=config.posture_weight,
                                   gain=config.posture_gain)
        self.damping = Damping(config.damping)
        m_rows = self.linear.size if self.linear is not None else 0
        self.clearance = (ObstacleClearance(
            self.model, self.urdf, capacity=config.max_obstacle_rows,
            influence=config.obstacle_influence_distance,
            safety=config.obstacle_safety_distance, damping=config.obstacle_damping,
            left_hand_frame=self.frame_ids[0], kernels=self.kernels)
            if config.obstacle_clearance else None)
        m_obstacle = config.max_obstacle_rows if self.clearance is not None else 0
        self.self_collision = (self._self_collision(urdf) if config.self_collision else None)
        m_self = config.max_self_collision_rows if self.self_collision is not None else 0
        self._m_rows = m_rows
        self._m_obstacle = m_obstacle
        n_linear = m_rows + m_obstacle + m_self
        self.problem = QPProblem(n=self.n, n_linear=n_linear, n_equality=ClosedChainConstraint.size,
                                 n_soft_rows=12 + (6 if config.relative_task else 0))
        self.problem.linear_groups = [("linear_joint_constraints", slice(0, m_rows)),
                                      ("obstacle_clearance", slice(m_rows, m_rows + m_obstacle)),
                                      ("self_collision", slice(m_rows + m_obstacle, n_linear))]
        if self.self_collision is not None:
            self.problem.row_labels["self_collision"] = lambda: self.self_collision.labels
        if self.linear is not None:
            self.problem.linear_matrix[:m_rows] = self.linear.matrix
        self.stacked_limits = StackedLimits(self.position_limits, self.velocity_limits,
                                            self.linear, config.dt, kernels=self.kernels)
        self._q_projected = np.empty(self.n)
        self._velocity = np.zeros(n_model)
        self.states: tuple[FrameState, FrameState] | None = None
        #: The hands' 4x4 poses (root frame) of the last composition: views of the C
        #: composer's buffers (overwritten by the next tick) when it computes them itself.
        self.hand_transforms: tuple[np.ndarray, np.ndarray] = (np.eye(4), np.eye(4))
        #: This tick's bounds over all n joints + linear rows (2, n + m), when the backend
        #: controls all joints: the controller's safety filter reuses them.
        self.full_bounds: np.ndarray | None = (
            self.problem.bounds[:, :self.n + self.problem.n_linear] if self.n == n_model else None)
        self._setup_fused()

    def _self_collision(self, urdf) -> SelfCollisionAvoidance:
        """The self-collision rows on the collision cover (the obstacle rows' own, when
        built) and the robot's pairs (adjacent, hand-own-arm, touching at the nominal pose,
        and the description's ``self_collision.disabled_pairs`` ignored)."""
        from qpdual.control.collision_cover import CollisionCover

        config = self.config
        cover = (self.clearance.cover if self.clearance is not None else
                 CollisionCover.from_urdf(self.model, self.urdf))
        robot = self.description
        hands = tuple(self.model.getJointId(robot.hands[side].wrist_joint)
                      for side in ("left", "right"))
        pairs = SelfCollisionPairs.from_cover(
            cover, self.model, robot.nominal, hand_joints=hands,
            touching=config.self_collision_safety_distance,
            listed=robot.self_collision_disabled)
        return SelfCollisionAvoidance(
            self.model, cover, pairs, capacity=config.max_self_collision_rows,
            influence=config.self_collision_influence_distance,
            safety=config.self_collision_safety_distance, speed=config.self_collision_speed,
            left_hand_frame=self.frame_ids[0], kernels=self.kernels)

    def compute_frames(self, q: np.ndarray) -> tuple[FrameState, FrameState]:
        """Both hands' poses and Jacobians at ``q`` (n,), from one kinematics pass."""
        model, data = self.model, self.data
        pin.computeJointJacobians(model, data, q)
        states = []
        full = self.n == self.n_model
        for fid in self.frame_ids:
            placement = pin.updateFramePlacement(model, data, fid)
            jacobian = pin.getFrameJacobian(model, data, fid, pin.LOCAL_WORLD_ALIGNED)
            states.append(FrameState(placement.translation, placement.rotation,
                                     jacobian if full else jacobian[:, self.active]))
        return states[0], states[1]

    def hand_kinematics(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                      np.ndarray]:
        """The hands' 4x4 poses ``TL``, ``TR`` and (6, n_model) ``LOCAL_WORLD_ALIGNED``
        Jacobians ``JL``, ``JR`` at ``q`` by Pinocchio (one ``computeJointJacobians``, which
        leaves ``self.data`` at ``q`` for the constraints' Python paths): the specification
        of the C composer's own kinematics (``compose_at``)."""
        model, data = self.model, self.data
        pin.computeJointJacobians(model, data, q)
        fl, fr = self.frame_ids
        return (pin.updateFramePlacement(model, data, fl).homogeneous,
                pin.updateFramePlacement(model, data, fr).homogeneous,
                pin.getFrameJacobian(model, data, fl, _LWA),
                pin.getFrameJacobian(model, data, fr, _LWA))

    def set_references(self, references: HandReferences) -> None:
        left, right = self.hand_tasks
        left.target_position = references.left_position
        left.target_rotation = references.left_rotation
        left.target_velocity = references.left_velocity
        right.target_position = references.right_position
        right.target_rotation = references.right_rotation
        right.target_velocity = references.right_velocity
        self.relative.target_position = references.relative_position
        self.relative.target_rotation = references.relative_rotation
        self.relative.target_velocity = references.relative_velocity

    # -- the composition ------------------------------------------------------------------
    def _setup_fused(self) -> None:
        """Buffers of :meth:`compose`: the rows of :class:`~qpdual.control.qp.QPProblem`
        (``self._rows``, ``self._rhs``: linear rows, closed chain, hand tasks, relative
        task, posture/damping diagonal), with views on the obstacle and self-collision
        rows, and the C composer on them when the kernels are compiled.

        The C composer writes every task row as a small block matrix ``B`` times the
        stacked hand Jacobians :math:`J = [J_L; J_R]` (12 x n), :math:`H = A^T A` and
        :math:`c = (-b)^T A`; :func:`~qpdual.control.qp.build_qp` writes the same rows
        task object by task object (tested equal).
        """
        config, n, problem = self.config, self.n, self.problem
        m_lin = problem.n_linear
        r = 6 if config.relative_task else 0
        k_b = 18 + r  # chain and task rows
        self._rows, self._rhs = problem.rows, problem.rhs
        m_rows = self._m_rows
        # Obstacle rows start unused: the harmless -inf <= dq_0 <= inf.
        self._rows[m_rows:m_lin, 0] = 1.0
        problem.lower[n + m_rows:n + m_lin] = -np.inf
        problem.upper[n + m_rows:n + m_lin] = np.inf
        m_obs = m_rows + self._m_obstacle
        self._obstacle_rows = self._rows[m_rows:m_obs]
        self._obstacle_lower = problem.lower[n + m_rows:n + m_obs]
        self._obstacle_upper = problem.upper[n + m_rows:n + m_obs]
        self._self_rows = self._rows[m_obs:m_lin]
        self._self_lower = problem.lower[n + m_obs:n + m_lin]
        self._self_upper = problem.upper[n + m_obs:n + m_lin]
        self._no_obstacles = np.zeros((0, 4))
        #: The linear rows (iCub rows, then obstacle rows) the safety filter projects on.
        self.safety_rows = self._rows[:m_lin]
        diagonal = math.sqrt(self.posture.weight + self.damping.weight)
        self._rows[m_lin + k_b:] = diagonal * np.eye(n)
        self._posture_scale = -self.posture.weight * self.posture.gain / diagonal
        self._error_norms: tuple[float, ...] | None = (0.0,) * 6
        self._norms = np.zeros(6)
        #: The closed chain's equality bounds (2, 6), written when hard.
        self._equality_bounds = problem.bounds[:, n + m_lin:n + m_lin + 6]
        #: The C composer holding this backend's buffers (None: the Python path).
        self._composer = None
        #: Whether the composer computes the hand kinematics itself (``compose_at``).
        self._own_kinematics = False
        #: Whether a constraint's Python path reads ``self.data`` after the composition
        #: (then Pinocchio's kinematics runs on the composer's own-kinematics path too).
        self._data_needed = any(rows is not None and rows._kernel_module is None
                                for rows in (self.clearance, self.self_collision))
        if self.kernels is not None:
            wp, wo = self.hand_tasks[0].sqrt_weight[0, 0], self.hand_tasks[0].sqrt_weight[3, 0]
            rwp, rwo = self.relative.sqrt_weight[0, 0], self.relative.sqrt_weight[3, 0]
            self._composer = self._make_composer(r, m_lin, float(wp), float(wo), float(rwp),
                                                 float(rwo), diagonal)

    def _make_composer(self, r: int, m_lin: int, wp: float, wo: float, rwp: float, rwo: float,
                       diagonal: float):
        """The C composer (``Composer`` in ``_kernels.c``) on this backend's buffers, with
        its constants packed by name (``LAYOUTS["consts"]``)."""
        problem, limits = self.problem, self.stacked_limits
        hand, chain = self.hand_tasks[0], self.closed_chain
        kinematics = self._kinematics_buffers()
        position_scale, rotation_scale = (math.sqrt(w) for w in self.config.closed_chain_weights)
        self._consts = kernel_modules.pack(
            "consts", n=self.n, first=self.active.start or 0, relative_rows=r, linear_rows=m_lin,
            hand_position_weight=wp, hand_orientation_weight=wo, hand_gain=hand.gain,
            max_feedback_speed=hand.max_feedback_speed, chain_gain=self.relative.gain,
            relative_position_weight=rwp, relative_orientation_weight=rwo,
            chain_position_scale=position_scale, posture_factor=-self._posture_scale,
            diagonal=diagonal, chain_basis=chain.selection[:3, :3].tolist(),
            chain_rotation_scale=rotation_scale, rest=self.posture.rest)
        return self.kernels.Composer(
            consts=self._consts, rows=self._rows, rhs=self._rhs, hessian=problem.hessian,
            gradient=problem.gradient, equality_bounds=self._equality_bounds, norms=self._norms,
            q_active=self._q_projected, true_lower=self._true_lower, true_upper=self._true_upper,
            limits_matrix=limits.matrix, limits_lower=limits.bounds[0],
            limits_upper=limits.bounds[1], limits_speed=limits.speed,
            bounds_lower=problem.bounds[0, :limits.size],
            bounds_upper=problem.bounds[1, :limits.size], inv_dt=limits.inv_dt,
            two_braking=limits.two_braking, joints=self.model.nq, **kinematics)

    def _kinematics_buffers(self) -> dict:
        """The composer's own hand kinematics (``compose_at``), when every joint is
        revolute (:func:`~qpdual.control.constraints.revolute_joint_table`): the joint
        table, the hand frames' placements in their joints (``LAYOUTS["frame"]``) and the
        output buffers, kept as ``self._kernel_poses`` (``TL``, ``TR``, 4x4) and
        ``self._hand_jacobians`` (``JL``, ``JR``, (6, n_model)). Empty (the Pinocchio
        kinematics) otherwise."""
        table, reason = (revolute_joint_table(self.model) if "frame" in kernel_modules.LAYOUTS
                         else (None, "the kernels export no frame layout"))
        if table is None:
            logging.getLogger("qpdual.kernels").warning(
                "PinocchioQPBackend: the hand kinematics run in Pinocchio: %s", reason)
            return {}
        frames = np.array([kernel_modules.pack(
            "frame", rotation=self.model.frames[fid].placement.rotation,
            translation=self.model.frames[fid].placement.translation,
            joint=self.model.frames[fid].parentJoint) for fid in self.frame_ids])
        poses = np.zeros((2, 4, 4))
        jacobians = np.zeros((2, 6, self.model.nv))
        self._own_kinematics = True
        self._kernel_poses = (poses[0], poses[1])
        self._hand_jacobians = (jacobians[0], jacobians[1])
        return dict(joint_table=table, hand_frames=frames, pose_left=poses[0],
                    pose_right=poses[1], jacobian_left=jacobians[0], jacobian_right=jacobians[1])

    def compose(self, q: np.ndarray, references: HandReferences, mode: str,
                obstacles: np.ndarray | None = None) -> None:
        """Kinematics and the QP of this tick into ``self.problem`` (see :meth:`_setup_fused`).

        ``q`` (n,) is projected into the true limits first. One kinematics pass, then the
        composition: the C kernel when compiled (``_kernels.c``, ``Composer``), else the
        task objects through :func:`~qpdual.control.qp.build_qp`, its specification (tested
        equal). On a tree of revolute joints the kernel computes the hands' poses and
        Jacobians itself (``compose_at``, into :attr:`hand_transforms`; no Pinocchio call),
        else Pinocchio does (:meth:`hand_kinematics`, its specification). The kernel
        declines rotation errors near pi (pinocchio's robust branch): those ticks take
        Pinocchio's kinematics and the task objects.
        """
        model, data = self.model, self.data
        composer, mode_number = self._composer, _MODES[mode]
        if (self._own_kinematics and composer is not None
                and composer.compose_at(q, references.data, mode_number)):
            self._error_norms = None
            self.problem.equality_active = mode == "hard"
            self.hand_transforms = poses = self._kernel_poses
            TL = poses[0]
            if self._data_needed:  # a constraint's Python path reads the joint placements
                pin.computeJointJacobians(model, data, q)
        else:
            TL, TR, JL, JR = self.hand_kinematics(q)
            self.hand_transforms = (TL, TR)
            if (not self._own_kinematics and composer is not None
                    and composer.compose(q, JL, JR, TL, TR, references.data, mode_number)):
                self._error_norms = None
                self.problem.equality_active = mode == "hard"
            else:
                self._compose_tasks(q, references, mode, JL, JR, TL, TR)
        clearance = self.clearance
        if clearance is not None and (obstacles is not None or clearance.rows_used):
            clearance.fill(model, data, self._no_obstacles if obstacles is None else obstacles,
                           TL, self.config.dt, self._obstacle_rows,
                           self._obstacle_lower, self._obstacle_upper, self.active, q=q)
        if self.self_collision is not None:
            self.self_collision.fill(model, data, self.config.dt, self._self_rows,
                                     self._self_lower, self._self_upper, self.active, q=q)

    def _compose_tasks(self, q: np.ndarray, references: HandReferences, mode: str,
                       JL: np.ndarray, JR: np.ndarray, TL: np.ndarray, TR: np.ndarray) -> None:
        """The composition by the task and constraint objects
        (:func:`~qpdual.control.qp.build_qp`): ``q`` (n_model,) unprojected, ``JL``, ``JR``
        the hands' (6, n_model) ``LOCAL_WORLD_ALIGNED`` Jacobians, ``TL``, ``TR`` their 4x4
        poses."""
        q_active = np.minimum(np.maximum(q[self.active], self._true_lower), self._true_upper,
                              out=self._q_projected)
        self.set_references(references)
        columns = self.active
        left = FrameState(TL[:3, 3], TL[:3, :3], JL[:, columns])
        right = FrameState(TR[:3, 3], TR[:3, :3], JR[:, columns])
        self.states = (left, right)
        build_qp(self.problem, q=q_active, dt=self.config.dt, left=left, right=right,
                 hand_tasks=self.hand_tasks, posture=self.posture, damping=self.damping,
                 position_limits=self.position_limits, velocity_limits=self.velocity_limits,
                 linear=self.linear, closed_chain=self.closed_chain, closed_chain_mode=mode,
                 closed_chain_weight=self.config.closed_chain_weights,
                 relative_task=self.relative if self.config.relative_task else None,
                 stacked_limits=self.stacked_limits)
        left_error, right_error, relative_error = (
            self.hand_tasks[0].error, self.hand_tasks[1].error, self.relative.error)
        self._error_norms = tuple(
            math.sqrt(float(part @ part)) for error in (left_error, right_error, relative_error)
            for part in (error[:3], error[3:]))

    def solve(self, q: np.ndarray, references: HandReferences,
              closed_chain_mode: str | None = None,
              obstacles: np.ndarray | None = None) -> np.ndarray:
        """Joint velocities (n,) for this tick; raises :class:`~qpdual.control.qp.QPError`.
        ``obstacles``: (m, 4) finite rows ``[x, y, z, radius]`` (m, root frame), or (m, 7)
        with the obstacle's velocity ``[vx, vy, vz]`` (m/s) appended, or ``None``."""
        mode = closed_chain_mode or self.config.closed_chain
        self.compose(q, references, mode, obstacles)
        dq = solve_qp(self.problem, self.solver, direct=self.config.direct,
                      settings=self.config.solver_settings, exact_limits=False)
        if self.n == self.n_model:
            return dq
        velocity = np.zeros(self.n_model)
        velocity[self.active] = dq
        return velocity

    def tracking_errors(self) -> tuple[float, ...]:
        """Norms of this tick's errors: left (m, rad), right (m, rad), relative (m, rad)."""
        if self._error_norms is None:
            self._error_norms = tuple(self._norms.tolist())
        return self._error_norms

    def hand_poses(self, q: np.ndarray) -> tuple[pin.SE3, pin.SE3]:
        """Forward kinematics of both hands at ``q`` (n,) (for tests and tools)."""
        pin.framesForwardKinematics(self.model, self.data, q)
        return (self.data.oMf[self.frame_ids[0]].copy(), self.data.oMf[self.frame_ids[1]].copy())
