"""Backend (a): Pinocchio kinematics, the QP of :mod:`qpdual.control.qp`, any solver.

Per tick: one ``computeJointJacobians`` (every pose and Jacobian from one pass), each
hand pose and Jacobian read once, the QP composed in preallocated buffers, solved by
DAQP directly or any solver through qpsolvers, and the result projected so that the
limits hold exactly.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pinocchio as pin

from qpdual import kernels as kernel_modules
from qpdual.control import so3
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
        self.solver = check_solver(config.solver)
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
                                 n_soft_rows=12 + 6 + 6)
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

    # -- the fused composition ------------------------------------------------------------
    def _setup_fused(self) -> None:
        """Buffers of :meth:`compose`: every task row is a small block matrix ``B`` times
        the stacked hand Jacobians :math:`J = [J_L; J_R]` (12 x n), so the rows of a tick
        are one product :math:`B J`.

        Row layout of ``self._rows`` (and ``self._rhs``): the iCub linear rows (constant),
        the closed chain (6), the two hand tasks (12), the soft relative task (6, when
        ``config.relative_task``), and :math:`\\sqrt{w_p + \\lambda}\\,I` (n, constant),
        whose right-hand side carries the posture pull. Then
        :math:`H = A^T A` and :math:`c = -A^T b` over the task rows :math:`A` are the QP of
        :func:`~qpdual.control.qp.build_qp` (tested equal), and the closed chain and the
        linear rows are already the DAQP constraint matrix.
        """
        config, n, problem = self.config, self.n, self.problem
        m_lin = problem.n_linear
        r = 6 if config.relative_task else 0
        self._r = r
        k_b = 18 + r  # rows of B
        self._rows = np.zeros((m_lin + k_b + n, n))
        self._rhs = np.zeros(m_lin + k_b + n)
        m_rows = self._m_rows
        if m_rows:
            assert self.linear is not None  # m_rows > 0 only with linear rows
            self._rows[:m_rows] = self.linear.matrix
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
        problem.constraint_matrix = self._rows[:m_lin + 6]
        self._task_hard = self._rows[m_lin + 6:]
        self._task_soft = self._rows[m_lin:]
        self._rhs_hard = self._rhs[m_lin + 6:]
        self._rhs_soft = self._rhs[m_lin:]
        self._rhs_posture = self._rhs[m_lin + k_b:]
        self._product = self._rows[m_lin:m_lin + k_b]
        B = self._B = np.zeros((k_b, 12))
        wp, wo = self.hand_tasks[0].sqrt_weight[0, 0], self.hand_tasks[0].sqrt_weight[3, 0]
        self._hand_weights = (float(wp), float(wo))
        B[6:9, 0:3] = wp * np.eye(3)
        B[12:15, 6:9] = wp * np.eye(3)
        rwp, rwo = self.relative.sqrt_weight[0, 0], self.relative.sqrt_weight[3, 0]
        self._relative_weights = (float(rwp), float(rwo))
        # Flat indices of B's varying entries, in the order compose() lists them.
        index = np.arange(B.size).reshape(B.shape)
        blocks = [index[9:12, 3:6], index[15:18, 9:12],  # hands' rotation rows
                  index[0:3, 0:3], index[0:3, 3:6], index[0:3, 6:9],  # closed chain
                  index[3:6, 3:6], index[3:6, 9:12]]
        if r:
            blocks += [index[18:21, 0:3], index[18:21, 3:6], index[18:21, 6:9],
                       index[21:24, 3:6], index[21:24, 9:12]]
        self._B_index = np.concatenate([b.ravel() for b in blocks])
        self._B_flat = B.reshape(-1)
        self._jacobians = np.zeros((12, self.n_model))
        self._basis = self.closed_chain._basis.tolist()
        self._rest = self.posture.rest
        self._hand_gain = self.hand_tasks[0].gain
        self._max_feedback = self.hand_tasks[0].max_feedback_speed
        self._chain_gain = self.relative.gain
        self._chain_scales = tuple(math.sqrt(w) for w in config.closed_chain_weights)
        self._posture_delta = np.zeros(n)
        self._error_norms: tuple[float, ...] | None = (0.0,) * 6
        self._norms = np.zeros(6)
        offset = n + m_lin
        self._equality_bounds = problem.bounds[:, offset:offset + 6]
        #: The C composer holding this backend's buffers (None: the Python path).
        self._composer = None
        if self.kernels is not None:
            self._composer = self._make_composer(r, m_lin, wp, wo, rwp, rwo, diagonal)

    def _make_composer(self, r: int, m_lin: int, wp: float, wo: float, rwp: float, rwo: float,
                       diagonal: float):
        """The C composer (``Composer`` in ``_kernels.c``) on this backend's buffers, with
        its constants packed by name (``LAYOUTS["consts"]``)."""
        problem, limits = self.problem, self.stacked_limits
        self._consts = kernel_modules.pack(
            "consts", n=self.n, first=self.active.start or 0, relative_rows=r, linear_rows=m_lin,
            hand_position_weight=wp, hand_orientation_weight=wo, hand_gain=self._hand_gain,
            max_feedback_speed=self._max_feedback, chain_gain=self._chain_gain,
            relative_position_weight=rwp, relative_orientation_weight=rwo,
            chain_position_scale=self._chain_scales[0], posture_factor=-self._posture_scale,
            diagonal=diagonal, chain_basis=self._basis, chain_rotation_scale=self._chain_scales[1],
            rest=self._rest)
        return self.kernels.Composer(
            consts=self._consts, rows=self._rows, rhs=self._rhs, hessian=problem.hessian,
            gradient=problem.gradient, equality_bounds=self._equality_bounds, norms=self._norms,
            q_active=self._q_projected, true_lower=self._true_lower, true_upper=self._true_upper,
            limits_matrix=limits.matrix, limits_lower=limits.bounds[0],
            limits_upper=limits.bounds[1], limits_speed=limits.speed,
            bounds_lower=problem.bounds[0, :limits.size],
            bounds_upper=problem.bounds[1, :limits.size], inv_dt=limits.inv_dt,
            two_braking=limits.two_braking, joints=self.model.nq)

    def compose(self, q: np.ndarray, references: HandReferences, mode: str,
                obstacles: np.ndarray | None = None) -> None:
        """Kinematics and the QP of this tick into ``self.problem`` (see :meth:`_setup_fused`).

        ``q`` (n,) is projected into the true limits first. One kinematics pass, then the
        composition: the C kernel when compiled (``_kernels.c``, ``Composer``), else
        :meth:`_compose_python`, its specification (tested equal). The kernel leaves
        near-pi rotation errors to Python.
        """
        model, data = self.model, self.data
        pin.computeJointJacobians(model, data, q)
        fl, fr = self.frame_ids
        TL = pin.updateFramePlacement(model, data, fl).homogeneous
        TR = pin.updateFramePlacement(model, data, fr).homogeneous
        JL = pin.getFrameJacobian(model, data, fl, _LWA)
        JR = pin.getFrameJacobian(model, data, fr, _LWA)
        problem = self.problem
        composer = self._composer
        if composer is not None and composer.compose(q, JL, JR, TL, TR, references.data,
                                                     _MODES[mode]):
            self._error_norms = None
            problem.equality_active = mode == "hard"
        else:
            q_active = self._q_projected
            if composer is None:  # (else the kernel projected q and wrote the limits)
                np.minimum(np.maximum(q[self.active] if self.n != self.n_model else q, self._true_lower),
                           self._true_upper, out=q_active)
                self.stacked_limits.compute(q_active,
                                            problem.bounds[:, :self.stacked_limits.size])
            self._jacobians[:6] = JL
            self._jacobians[6:] = JR
            self._compose_python(q_active, references, mode, TL.tolist(), TR.tolist())
        clearance = self.clearance
        if clearance is not None and (obstacles is not None or clearance.rows_used):
            clearance.fill(model, data, self._no_obstacles if obstacles is None else obstacles,
                           TL, self.config.dt, self._obstacle_rows,
                           self._obstacle_lower, self._obstacle_upper, self.active, q=q)
        if self.self_collision is not None:
            self.self_collision.fill(model, data, self.config.dt, self._self_rows,
                                     self._self_lower, self._self_upper, self.active, q=q)

    def _compose_python(self, q_active: np.ndarray, references: HandReferences, mode: str,
                        TL: list, TR: list) -> None:
        """The composition on Python floats (:mod:`qpdual.control.so3`), numpy only for one
        :math:`B J` product, :math:`A^T A` and :math:`A^T b`; ``TL``, ``TR``: the hands'
        4x4 poses as nested lists, ``self._jacobians`` already filled."""
        RL = [TL[0][:3], TL[1][:3], TL[2][:3]]
        RR = [TR[0][:3], TR[1][:3], TR[2][:3]]
        pL = [TL[0][3], TL[1][3], TL[2][3]]
        pR = [TR[0][3], TR[1][3], TR[2][3]]
        wp, wo = self._hand_weights
        gain, vmax = self._hand_gain, self._max_feedback
        values: list[float] = []
        rhs: list[float] = []
        norms: list[float] = []
        for p, R, p_d, R_d, v_d in (
                (pL, RL, references.left_position, references.left_rotation,
                 references.left_velocity),
                (pR, RR, references.right_position, references.right_rotation,
                 references.right_velocity)):
            p_d = p_d.tolist()
            v_d = v_d.tolist()
            E = so3.matmul_bt(R, R_d.tolist())
            w, jlog = so3.log3_jlog3(E)
            M = so3.matmul_bt(jlog, E)  # Jlog(E) E^T
            for row in M:
                values += (wo * row[0], wo * row[1], wo * row[2])
            ex, ey, ez = p[0] - p_d[0], p[1] - p_d[1], p[2] - p_d[2]
            norm = math.sqrt(ex * ex + ey * ey + ez * ez)
            g = gain if gain * norm <= vmax else vmax / norm
            wd = so3.matvec(jlog, v_d[3:])
            # negated rhs: the gradient is then one product
            rhs += (wp * (g * ex - v_d[0]), wp * (g * ey - v_d[1]), wp * (g * ez - v_d[2]),
                    wo * (g * w[0] - wd[0]), wo * (g * w[1] - wd[1]), wo * (g * w[2] - wd[2]))
            norms += (norm, math.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2]))
        # Relative task (right hand in the left-hand frame) and the closed chain.
        d = [pR[0] - pL[0], pR[1] - pL[1], pR[2] - pL[2]]
        RaT = [[RL[0][0], RL[1][0], RL[2][0]], [RL[0][1], RL[1][1], RL[2][1]],
               [RL[0][2], RL[1][2], RL[2][2]]]
        target_p = references.relative_position.tolist()
        target_v = references.relative_velocity.tolist()
        E = so3.matmul_bt(so3.matmul(RaT, RR), references.relative_rotation.tolist())
        w, jlog = so3.log3_jlog3(E)
        local = so3.matvec(RaT, d)
        ep = [local[0] - target_p[0], local[1] - target_p[1], local[2] - target_p[2]]
        norms += (math.sqrt(ep[0] * ep[0] + ep[1] * ep[1] + ep[2] * ep[2]),
                  math.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2]))
        self._error_norms = tuple(norms)
        cg = self._chain_gain
        wd = so3.matvec(jlog, target_v[3:])
        rate = [target_v[0] - cg * ep[0], target_v[1] - cg * ep[1], target_v[2] - cg * ep[2],
                wd[0] - cg * w[0], wd[1] - cg * w[1], wd[2] - cg * w[2]]
        # S(d) = [d]x ; position rows R_a^T [-I, [d]x, I, 0], rotation rows M [0, -I, 0, I]
        dx, dy, dz = d
        Sd = [[0.0, -dz, dy], [dz, 0.0, -dx], [-dy, dx, 0.0]]
        Mr = so3.matmul(so3.matmul_bt(jlog, E), RaT)
        P = so3.matmul(self._basis, RaT)
        PS = so3.matmul(P, Sd)
        chain_p = so3.matvec(self._basis, rate[:3])
        for block in (P, PS, P):
            for row in block:
                values += row
        values[18:27] = [-x for x in values[18:27]]  # the -P block
        for row in Mr:
            values += (-row[0], -row[1], -row[2])
        for row in Mr:
            values += row
        if self._r:
            rwp, rwo = self._relative_weights
            RS = so3.matmul(RaT, Sd)
            for block, scale in ((RaT, -rwp), (RS, rwp), (RaT, rwp), (Mr, -rwo), (Mr, rwo)):
                for row in block:
                    values += (scale * row[0], scale * row[1], scale * row[2])
            rel_rhs = [-rwp * rate[0], -rwp * rate[1], -rwp * rate[2],
                       -rwo * rate[3], -rwo * rate[4], -rwo * rate[5]]
        else:
            rel_rhs = []
        self._B_flat[self._B_index] = values
        chain_rhs = chain_p + rate[3:]
        problem = self.problem
        rows_rhs = self._rhs
        m_lin = problem.n_linear
        rows_rhs[m_lin:m_lin + 18 + self._r] = [-x for x in chain_rhs] + rhs + rel_rhs
        J = self._jacobians if self.n == self.n_model else self._jacobians[:, self.active]
        np.dot(self._B, J, out=self._product)
        # posture: rhs of the diagonal rows, -(w_p K / sqrt(w_p + lambda)) (q - q_rest)
        np.subtract(q_active, self._rest, out=self._posture_delta)
        np.multiply(self._posture_delta, -self._posture_scale, out=self._rhs_posture)
        if mode == "hard":
            A, b = self._task_hard, self._rhs_hard
            offset = problem.n + m_lin
            problem.upper[offset:] = chain_rhs
            problem.lower[offset:] = chain_rhs
            problem.equality_active = True
        else:
            if mode == "soft":
                position_scale, rotation_scale = self._chain_scales
                self._rows[m_lin:m_lin + 3] *= position_scale
                rows_rhs[m_lin:m_lin + 3] *= position_scale
                self._rows[m_lin + 3:m_lin + 6] *= rotation_scale
                rows_rhs[m_lin + 3:m_lin + 6] *= rotation_scale
                A, b = self._task_soft, self._rhs_soft
            else:
                A, b = self._task_hard, self._rhs_hard
            problem.equality_active = False
        np.dot(A.T, A, out=problem.hessian)
        np.dot(b, A, out=problem.gradient)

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

    def solve_reference(self, q: np.ndarray, references: HandReferences,
                        closed_chain_mode: str | None = None) -> np.ndarray:
        """The same tick through the readable :func:`~qpdual.control.qp.build_qp` (task
        objects, one per block); for tests and as the specification of :meth:`compose`."""
        mode = closed_chain_mode or self.config.closed_chain
        self.set_references(references)
        left, right = self.states = self.compute_frames(q)
        q_active = np.minimum(np.maximum(q[self.active], self._true_lower),
                              self._true_upper, out=self._q_projected)
        problem = self.problem
        saved = problem.constraint_matrix
        problem.constraint_matrix = np.array(saved)
        try:
            build_qp(problem, q=q_active, dt=self.config.dt, left=left, right=right,
                     hand_tasks=self.hand_tasks, posture=self.posture, damping=self.damping,
                     position_limits=self.position_limits, velocity_limits=self.velocity_limits,
                     linear=self.linear, closed_chain=self.closed_chain, closed_chain_mode=mode,
                     closed_chain_weight=self.config.closed_chain_weights,
                     relative_task=self.relative if self.config.relative_task else None,
                     stacked_limits=self.stacked_limits)
            dq = solve_qp(problem, self.solver, direct=self.config.direct,
                          settings=self.config.solver_settings, exact_limits=False)
        finally:
            self.reference_problem = (problem.hessian.copy(), problem.gradient.copy(),
                                      problem.constraint_matrix.copy(), problem.bounds.copy())
            problem.constraint_matrix = saved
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
