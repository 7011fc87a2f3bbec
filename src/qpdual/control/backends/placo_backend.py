"""Backend (b): PlaCo's ``KinematicsSolver`` with its own tasks and constraints.

The same problem as backend (a), expressed with PlaCo's objects (everything per tick
runs in C++; Python only sets targets):

- hand tasks: ``add_frame_task`` (soft, weights of :class:`ControllerConfig`), target
  = the hand reference advanced by its eq:merge twist over one tick;
- closed chain: ``add_relative_frame_task`` (hard), target = the reference relative
  pose, whose grasp width the relative skills move;
- posture: ``add_joints_task`` (soft); damping: ``add_regularization_task``;
- joint position limits (``enable_joint_limits``), velocity limits
  (``enable_velocity_limits``, 100 deg/s), the iCub linear rows
  (``add_joint_space_half_spaces_constraint``); torso lock: ``mask_dof``.

PlaCo works on joint *displacements* per tick: the velocity is its solution ``dq / dt``
(not applied to PlaCo's state, which stays at this tick's q for the status).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from qpdual import kernels as kernel_modules
from qpdual.control import so3
from qpdual.control.config import ControllerConfig, HandReferences
from qpdual.control.qp import SolverFailedError
from qpdual.resources import icub_urdf
from qpdual.robot import icub


class PlacoBackend:
    """Joint-velocity step with PlaCo; same interface as
    :class:`~qpdual.control.backends.pinocchio_qp.PinocchioQPBackend`."""

    name = "placo"

    def __init__(self, config: ControllerConfig, grasp_axis: np.ndarray,
                 urdf: str | Path | None = None):
        import placo

        self.config = config
        #: The compiled kernels (status errors), or ``None``: numpy + pinocchio.
        self.kernels = kernel_modules.resolve(config.kernels)
        self.robot = placo.RobotWrapper(str(urdf or icub_urdf()), placo.Flags.ignore_collisions)
        names = list(self.robot.joint_names())
        if tuple(names) != icub.JOINT_NAMES:
            raise ValueError("urdf: PlaCo's joint order differs from qpdual.robot.icub.JOINT_NAMES")
        self.offset = self.robot.get_joint_offset(names[0])  # floating base (7) first
        self.robot.set_velocity_limits(icub.VELOCITY_LIMIT)
        from qpdual.control.backends.pinocchio_qp import controller_joint_limits

        # PlaCo plans with the shrunk limits and starts from q projected into them; the
        # controller's safety filter applies the velocity from the true q.
        lower, upper = controller_joint_limits(config.position_limit_margin)
        self._lower, self._upper = lower, upper
        for name, lo, hi in zip(names, lower, upper):
            self.robot.set_joint_limits(name, lo, hi)
        solver = self.solver = placo.KinematicsSolver(self.robot)
        solver.mask_fbase(True)
        solver.dt = config.dt
        solver.enable_joint_limits(True)
        solver.enable_velocity_limits(True)
        if config.lock_torso:
            for name in icub.TORSO_JOINTS:
                solver.mask_dof(name)
        eye = np.eye(4)
        self.hand_tasks = []
        for side in ("left", "right"):
            task = solver.add_frame_task(icub.HAND_FRAMES[side], eye)
            task.configure(f"{side}_hand", "soft", config.hand_position_weight,
                           config.hand_orientation_weight)
            self.hand_tasks.append(task)
        self.relative = None
        if config.closed_chain != "off" or config.relative_task:
            self.relative = solver.add_relative_frame_task("l_hand", "r_hand", eye)
            hard = config.closed_chain == "hard" and not config.relative_task
            self.relative.configure("closed_chain", "hard" if hard else "soft",
                                    config.closed_chain_weight if not hard else 1.0,
                                    config.closed_chain_weight if not hard else 1.0)
        rest = (np.asarray(config.rest_posture) if config.rest_posture is not None
                else icub.nominal_configuration())
        # Backend (a)'s costs written in displacements (divide by 1/dt^2) are
        # w_h |J dx - e|^2 + lambda |dx|^2 + w_p |dx + K dt (q - q_rest)|^2; PlaCo's joints
        # task asks dx = q_rest - q, so weight K dt w_p gives the same pull.
        posture = solver.add_joints_task()
        posture.set_joints({name: float(value) for name, value in zip(names, rest)})
        posture.configure("posture", "soft",
                          config.posture_weight * config.posture_gain * config.dt)
        solver.add_regularization_task(config.damping)
        if config.linear_constraints:
            C, lb, ub = icub.additional_arm_constraints()
            lb, ub = lb + config.position_limit_margin, ub - config.position_limit_margin
            rows, bounds = [], []
            for start in (3, 10):
                for row, lo, hi in zip(C, lb, ub):
                    full = np.zeros(self.robot.model.nq)
                    full[self.offset + start:self.offset + start + 5] = row
                    if np.isfinite(hi):
                        rows.append(full)
                        bounds.append(hi)
                    if np.isfinite(lo):
                        rows.append(-full)
                        bounds.append(-lo)
            self.half_spaces = solver.add_joint_space_half_spaces_constraint(
                np.array(rows), np.array(bounds))
            self.half_spaces.configure("icub_linear_joint_constraints", "hard", 1.0)
        self._q = np.zeros(self.robot.model.nq)
        self._q[6] = 1.0  # identity floating-base quaternion
        self._q_joints = self._q[self.offset:self.offset + 17]  # view: the clip writes here
        v_offset = self.robot.get_joint_v_offset(names[0])  # floating base (6) first
        self._v_slice = slice(v_offset, v_offset + 17)
        # Per-tick handles, looked up once. ``robot.state`` is a reference to PlaCo's state
        # (its setter copies); its ``q`` array is NOT cached: solve(True) would move-assign
        # the Eigen vector and a cached view would dangle. FrameTask/RelativeFrameTask's
        # T setters only assign their sub-tasks' targets: set those directly (no 4x4).
        self._state = self.robot.state
        self._update_kinematics = self.robot.update_kinematics
        self._solve = solver.solve
        self._hand_targets = [(task.position(), task.orientation()) for task in self.hand_tasks]
        self._relative_targets = ((self.relative.position(), self.relative.orientation())
                                  if self.relative is not None else None)
        self._positions = [np.zeros(3) for _ in range(3)]  # advanced targets, reused
        self._rotations = [np.eye(3) for _ in range(3)]
        self._inv_dt = 1.0 / config.dt
        self._errors = np.zeros(6)
        self._references: HandReferences | None = None

    def _advance(self, k: int, position: np.ndarray, rotation: np.ndarray,
                 twist: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The pose one tick ahead along ``twist``: :math:`p + \\Delta t\\, v`,
        :math:`\\exp_3(\\Delta t\\,\\omega) R` (float math), written into target buffer
        ``k``; a zero linear (angular) part returns ``position`` (``rotation``) itself,
        which PlaCo's setters copy."""
        vx, vy, vz, wx, wy, wz = twist.tolist()
        if vx or vy or vz:
            dt = self.config.dt
            px, py, pz = position.tolist()
            position = self._positions[k]
            position[0] = px + dt * vx
            position[1] = py + dt * vy
            position[2] = pz + dt * vz
        if wx or wy or wz:
            dt = self.config.dt
            target = self._rotations[k]
            target[...] = so3.matmul(so3.exp3([dt * wx, dt * wy, dt * wz]), rotation.tolist())
            rotation = target
        return position, rotation

    def solve(self, q: np.ndarray, references: HandReferences,
              closed_chain_mode: str | None = None,
              obstacles: np.ndarray | None = None) -> np.ndarray:
        """Joint velocities (17,) for this tick. ``obstacles`` are not supported by this
        backend (ignored; use backend "pinocchio" for obstacle clearance)."""
        joints = self._q_joints
        np.maximum(q, self._lower, out=joints)
        np.minimum(joints, self._upper, out=joints)
        self._state.q = self._q  # copied into PlaCo's state
        self._update_kinematics()
        # The status errors are those of this (projected) q: tracking_errors() reads the
        # hand frames lazily, which is right because nothing below moves PlaCo's state or
        # kinematics (solve(False) does not apply; even solve(True) would not update the
        # frames). Set before the solve, so a failed solve still reports this tick.
        self._references = references
        # Targets one tick ahead: the references moved by their eq:merge twists.
        (left_position, left_orientation), (right_position, right_orientation) = \
            self._hand_targets
        left_position.target_world, left_orientation.R_world_frame = self._advance(
            0, references.left_position, references.left_rotation, references.left_velocity)
        right_position.target_world, right_orientation.R_world_frame = self._advance(
            1, references.right_position, references.right_rotation, references.right_velocity)
        soften = False
        if self._relative_targets is not None:
            relative_position, relative_orientation = self._relative_targets
            relative_position.target, relative_orientation.R_a_b = self._advance(
                2, references.relative_position, references.relative_rotation,
                references.relative_velocity)
            soften = closed_chain_mode == "soft" and self.config.closed_chain == "hard"
            if soften:
                self.relative.configure("closed_chain", "soft", self.config.closed_chain_weight,
                                        self.config.closed_chain_weight)
        try:
            # PlaCo's solution dq (nv,) is a new array each call: never PlaCo's state.
            # Not applied: q_new - q would only round dq again.
            dq = self._solve(False)
        except RuntimeError as error:
            raise SolverFailedError(f"placo: {error}", problem=None, solver="placo",
                                    result=error) from error
        finally:
            if soften:
                self.relative.configure("closed_chain", "hard", 1.0, 1.0)
        velocity = dq[self._v_slice] * self._inv_dt
        if not math.isfinite(velocity.dot(velocity)):
            raise SolverFailedError("placo: NaN in the solution", problem=None, solver="placo",
                                    result=velocity)
        return velocity

    def _measure(self) -> None:
        import pinocchio as pin

        references = self._references
        if references is None:
            raise RuntimeError("tracking_errors: no solve yet")
        # PlaCo's frames are still those of the last solve's input q (see solve).
        TL = self.robot.get_T_world_frame("l_hand")
        TR = self.robot.get_T_world_frame("r_hand")
        e = self._errors
        if self.kernels is not None:
            self.kernels.pose_errors(TL, TR, references.data, e)
            return
        e[0] = np.linalg.norm(TL[:3, 3] - references.left_position)
        e[1] = np.linalg.norm(pin.log3(TL[:3, :3] @ references.left_rotation.T))
        e[2] = np.linalg.norm(TR[:3, 3] - references.right_position)
        e[3] = np.linalg.norm(pin.log3(TR[:3, :3] @ references.right_rotation.T))
        rel_p = TL[:3, :3].T @ (TR[:3, 3] - TL[:3, 3])
        rel_R = TL[:3, :3].T @ TR[:3, :3]
        e[4] = np.linalg.norm(rel_p - references.relative_position)
        e[5] = np.linalg.norm(pin.log3(rel_R @ references.relative_rotation.T))

    def tracking_errors(self) -> tuple[float, ...]:
        """Norms of this tick's errors at the input q of the last :meth:`solve`: left (m,
        rad), right (m, rad), relative (m, rad)."""
        self._measure()
        return tuple(self._errors.tolist())
