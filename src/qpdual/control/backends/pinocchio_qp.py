"""Backend (a): Pinocchio kinematics, the QP of :mod:`qpdual.control.qp`, any solver.

Per tick: one ``computeJointJacobians`` (every pose and Jacobian from one pass), each
hand pose and Jacobian read once, the QP composed in preallocated buffers, solved by
DAQP directly or any solver through qpsolvers, and the result projected so that the
limits hold exactly.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin

from qpdual.control.config import ControllerConfig, HandReferences
from qpdual.control.constraints import (
    ClosedChainConstraint,
    JointPositionLimits,
    LinearJointConstraints,
    StackedLimits,
    VelocityLimits,
)
from qpdual.control.qp import QPProblem, build_qp, check_solver, solve_qp
from qpdual.control.tasks import Damping, FrameState, FrameTask, PostureTask, RelativeFrameTask
from qpdual.resources import icub_urdf
from qpdual.robot import icub


def controller_joint_limits(margin: float) -> tuple[np.ndarray, np.ndarray]:
    """The position limits the controller plans with (rad, :data:`JOINT_NAMES` order): the
    URDF/DH limits shrunk by ``margin`` rad on each side
    (:attr:`ControllerConfig.position_limit_margin`)."""
    lower, upper = icub.joint_limits()
    if np.any(upper - lower <= 2.0 * margin):
        raise ValueError(f"config.position_limit_margin: {margin} rad leaves an empty joint range")
    return lower + margin, upper - margin


def icub_linear_constraints(active: slice, braking: float = np.inf,
                            margin: float = 0.0) -> LinearJointConstraints:
    """Both arms' additional constraints as rows over the controlled joints; finite row
    bounds are shrunk by ``margin`` (rad on the row value) as the joint limits are."""
    C, lower, upper = icub.additional_arm_constraints()
    lower, upper = lower + margin, upper - margin  # inf stays inf
    n_rows = C.shape[0]
    matrix = np.zeros((2 * n_rows, 17))
    names = []
    for k, start in enumerate((3, 10)):
        matrix[k * n_rows:(k + 1) * n_rows, start:start + 5] = C
        names += [f"{'left' if k == 0 else 'right'}_arm_row{i}" for i in range(n_rows)]
    return LinearJointConstraints(matrix[:, active], np.r_[lower, lower], np.r_[upper, upper],
                                  names, braking=braking)


def braking_deceleration(config: ControllerConfig) -> float:
    """Deceleration (rad/s^2) the limits plan with: half the anti-jump filter's bound, so
    a joint can always stop at a limit without the filter cutting the command."""
    return 0.5 * config.max_acceleration


class PinocchioQPBackend:
    """Joint-velocity QP on the Pinocchio iCub model.

    ``solve(q, references, closed_chain_mode)`` returns the 17 joint velocities (rad/s,
    :data:`qpdual.robot.icub.JOINT_NAMES` order; zero on locked joints).
    """

    name = "pinocchio"

    def __init__(self, config: ControllerConfig, grasp_axis: np.ndarray,
                 urdf: str | Path | None = None):
        self.config = config
        self.solver = check_solver(config.solver)
        self.model = pin.buildModelFromUrdf(str(urdf or icub_urdf()))
        if tuple(self.model.names[1:]) != icub.JOINT_NAMES:
            raise ValueError("urdf: joint order differs from qpdual.robot.icub.JOINT_NAMES")
        self.data = self.model.createData()
        self.active = slice(3, 17) if config.lock_torso else slice(0, 17)
        self.n = 14 if config.lock_torso else 17
        self.frame_ids = (self.model.getFrameId(icub.HAND_FRAMES["left"]),
                          self.model.getFrameId(icub.HAND_FRAMES["right"]))
        # q is projected into the true limits; the bounds use the shrunk ones (their
        # distances are clamped at 0, so a joint inside the margin may not go further out).
        true_lower, true_upper = icub.joint_limits()
        self._true_lower = true_lower[self.active].copy()
        self._true_upper = true_upper[self.active].copy()
        lower, upper = controller_joint_limits(config.position_limit_margin)
        braking = braking_deceleration(config)
        self.position_limits = JointPositionLimits(lower[self.active], upper[self.active],
                                                   braking=braking)
        self.velocity_limits = VelocityLimits(np.full(self.n, icub.VELOCITY_LIMIT))
        self.linear = (icub_linear_constraints(self.active, braking,
                                               config.position_limit_margin)
                       if config.linear_constraints else None)
        self.hand_tasks = tuple(
            FrameTask(icub.HAND_FRAMES[side], position_weight=config.hand_position_weight,
                      orientation_weight=config.hand_orientation_weight, gain=config.hand_gain,
                      max_feedback_speed=config.max_feedback_speed)
            for side in ("left", "right"))
        self.relative = RelativeFrameTask(
            "l_hand", "r_hand", position_weight=config.hand_position_weight,
            orientation_weight=config.hand_orientation_weight, gain=config.closed_chain_gain)
        self.closed_chain = ClosedChainConstraint(self.relative, grasp_axis)
        rest = (np.asarray(config.rest_posture) if config.rest_posture is not None
                else icub.nominal_configuration())
        self.posture = PostureTask(rest[self.active], weight=config.posture_weight,
                                   gain=config.posture_gain)
        self.damping = Damping(config.damping)
        n_linear = self.linear.size if self.linear is not None else 0
        self.problem = QPProblem(n=self.n, n_linear=n_linear, n_equality=ClosedChainConstraint.size,
                                 n_soft_rows=12 + 6 + 6)
        if self.linear is not None:
            self.problem.linear_matrix[:] = self.linear.matrix
        self.stacked_limits = StackedLimits(self.position_limits, self.velocity_limits,
                                            self.linear, config.dt)
        self._q_projected = np.empty(self.n)
        #: This tick's bounds over all 17 joints + linear rows (2, 31), when the backend
        #: controls all joints: the controller's safety filter reuses them.
        self.full_bounds: np.ndarray | None = None
        self._velocity = np.zeros(17)
        self.states: tuple[FrameState, FrameState] | None = None
        self._errors = np.zeros((3, 6))
        self._errors_3 = self._errors.reshape(6, 3)

    def compute_frames(self, q: np.ndarray) -> tuple[FrameState, FrameState]:
        """Both hands' poses and Jacobians at ``q`` (17,), from one kinematics pass."""
        model, data = self.model, self.data
        pin.computeJointJacobians(model, data, q)
        states = []
        full = self.n == 17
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

    def solve(self, q: np.ndarray, references: HandReferences,
              closed_chain_mode: str | None = None) -> np.ndarray:
        """Joint velocities (17,) for this tick; raises :class:`~qpdual.control.qp.QPError`."""
        mode = closed_chain_mode or self.config.closed_chain
        self.set_references(references)
        left, right = self.states = self.compute_frames(q)
        q_active = np.minimum(np.maximum(q[self.active], self._true_lower),
                              self._true_upper, out=self._q_projected)
        build_qp(self.problem, q=q_active, dt=self.config.dt, left=left, right=right,
                 hand_tasks=self.hand_tasks, posture=self.posture, damping=self.damping,
                 position_limits=self.position_limits, velocity_limits=self.velocity_limits,
                 linear=self.linear, closed_chain=self.closed_chain, closed_chain_mode=mode,
                 closed_chain_weight=self.config.closed_chain_weight,
                 relative_task=self.relative if self.config.relative_task else None,
                 stacked_limits=self.stacked_limits)
        self.full_bounds = (self.problem.bounds[:, :self.stacked_limits.size]
                            if self.n == 17 else None)
        dq = solve_qp(self.problem, self.solver, direct=self.config.direct,
                      settings=self.config.solver_settings, exact_limits=False)
        if self.n == 17:
            return dq
        velocity = np.zeros(17)
        velocity[self.active] = dq
        return velocity

    def tracking_errors(self) -> tuple[float, ...]:
        """Norms of this tick's errors: left (m, rad), right (m, rad), relative (m, rad)."""
        if self.config.closed_chain == "off" and not self.config.relative_task:
            self.relative.update(*self.states)
        errors = self._errors
        errors[0] = self.hand_tasks[0].error
        errors[1] = self.hand_tasks[1].error
        errors[2] = self.relative.error
        return tuple(np.sqrt(np.einsum("ij,ij->i", self._errors_3, self._errors_3)).tolist())

    def hand_poses(self, q: np.ndarray) -> tuple[pin.SE3, pin.SE3]:
        """Forward kinematics of both hands at ``q`` (17,) (for tests and tools)."""
        pin.framesForwardKinematics(self.model, self.data, q)
        return (self.data.oMf[self.frame_ids[0]].copy(), self.data.oMf[self.frame_ids[1]].copy())
