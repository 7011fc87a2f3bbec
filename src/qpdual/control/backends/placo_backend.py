"""Backend (b): backend (a)'s per-tick problem expressed with PlaCo's ``KinematicsSolver``.

PlaCo solves for a joint *displacement* :math:`\\Delta q` from task *targets*, where
backend (a) solves for the velocity :math:`\\dot q` from task *rates*. Backend (a)'s cost
times :math:`\\Delta t^2`, with :math:`\\Delta q = \\Delta t\\,\\dot q`, is a displacement
problem; each PlaCo object below is given the target that makes its term equal to
backend (a)'s (the velocity returned is :math:`\\Delta q / \\Delta t`; PlaCo's state is
not moved, it stays at this tick's q for the status):

- hand tasks (``add_frame_task``, soft, ``hand_position_weight`` /
  ``hand_orientation_weight``): target = the *measured* hand pose moved for
  :math:`\\Delta t` by backend (a)'s commanded twist :math:`v = v_d - g (p - p_d)`,
  :math:`\\omega = E\\omega_d - g\\log_3 E`, :math:`E = R R_d^T`, with the saturated gain
  :math:`g = \\min(K, v_{max}/\\|p - p_d\\|)` (``hand_gain``, ``max_feedback_speed``);
- closed chain (``add_relative_frame_task``, hard; soft with ``closed_chain_weight`` when
  the controller softens it): target = the measured relative pose moved by
  :math:`\\dot e^* = v_{rel} - K_c e` (``closed_chain_gain``); the optional soft relative
  task (``relative_task``, hand weights) is a second relative task on the same target;
- posture (``add_joints_task``, weight :math:`w_p K \\Delta t`, target the rest posture)
  and damping (``add_regularization_task``, :math:`\\lambda + w_p (1 - K\\Delta t)`): the
  same linear and quadratic terms as backend (a)'s :math:`w_p\\|\\dot q + K(q - q_{rest})\\|^2
  + \\lambda\\|\\dot q\\|^2`;
- limits: backend (a)'s bounds :math:`l \\le [I; C]\\dot q \\le u` (position limits shrunk
  by the margin with braking, 100 deg/s, the iCub's linear rows; :class:`StackedLimits`)
  as one hard ``add_joint_space_half_spaces_constraint``, its right-hand side updated per
  tick (PlaCo's own ``enable_joint_limits`` / ``enable_velocity_limits`` stay off: they
  are position-level, without braking); torso lock: ``mask_dof``.

The targets are computed by the C kernel ``placo_targets`` when compiled (its Python
specification: :meth:`PlacoBackend._targets`, tested equal to 1e-12).

What still differs (tested in ``tests/control/test_placo_backend.py``): PlaCo weighs the
rotation residual as :math:`\\|\\omega - \\omega^*\\|`, backend (a) through
:math:`J_{\\log}(E) E^T` (equal at zero error; ~2e-4 rad/s apart at 1 cm / 3 deg errors),
and the QP solvers differ (eiquadprog vs DAQP, ~1e-7 rad/s). No obstacle clearance:
``ControllerConfig`` refuses ``obstacle_clearance`` / ``max_obstacle_rows > 0`` /
``solver`` / ``solver_settings`` / ``direct=False`` with backend "placo", and obstacle rows
in ``sensors["obstacles"]`` are a ``ValueError``.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from qpdual import kernels as kernel_modules
from qpdual.control import so3
from qpdual.control.backends.pinocchio_qp import (
    braking_deceleration,
    controller_joint_limits,
    resolve_grasp_axis,
    robot_linear_constraints,
)
from qpdual.control.config import ControllerConfig, HandReferences
from qpdual.control.constraints import JointPositionLimits, StackedLimits, VelocityLimits
from qpdual.control.qp import SolverFailedError
from qpdual.robot.description import RobotDescription, kinematic_urdf, load_robot


def _log3(R: list) -> list:
    """:math:`\\log_3(R)` on Python floats (:func:`qpdual.control.so3.log3_jlog3` without
    the Jacobian)."""
    r0, r1, r2 = R
    cos = 0.5 * (r0[0] + r1[1] + r2[2] - 1.0)
    if cos < -1.0 + 5e-7:  # near pi: pinocchio's robust branch
        return so3.log3_jlog3(R)[0]
    theta = math.acos(cos if cos < 1.0 else 1.0)
    if theta < 1e-2:
        t2 = theta * theta
        half_over_sinc = 0.5 + t2 * (1.0 / 12.0 + t2 * (7.0 / 720.0))
    else:
        half_over_sinc = 0.5 * theta / math.sin(theta)
    return [half_over_sinc * (r2[1] - r1[2]), half_over_sinc * (r0[2] - r2[0]),
            half_over_sinc * (r1[0] - r0[1])]


class PlacoBackend:
    """The IK step with PlaCo (backend "placo"); the same interface and problem as
    :class:`~qpdual.control.backends.pinocchio_qp.PinocchioQPBackend` (``grasp_axis`` is
    accepted for symmetry: PlaCo's closed chain is the full relative frame task)."""

    name = "placo"
    #: No bounds of the tick over all the joints to share, no linear rows, no obstacle or
    #: self-collision rows (:class:`~qpdual.control.backends.base.Backend`): the
    #: controller's safety filter computes its own bounds.
    full_bounds: np.ndarray | None = None
    safety_rows: np.ndarray | None = None
    clearance: None = None
    self_collision: None = None

    def __init__(self, config: ControllerConfig, grasp_axis: np.ndarray | None = None,
                 urdf: str | Path | None = None, *, grasp=None,
                 robot: RobotDescription | str | None = None):
        import placo

        #: The robot description (:mod:`qpdual.robot.description`).
        self.description = description = load_robot(robot)
        n_model = self.n_model = description.n_joints

        grasp_axis = resolve_grasp_axis(grasp_axis, grasp)

        self.config = config
        #: The compiled kernels (targets, limits), or ``None``: pure Python.
        self.kernels = kernel_modules.resolve(config.kernels)
        self.urdf = str(urdf or description.urdf)
        # the kinematics alone: PlaCo would resolve (and fail on) every mesh URI
        self.robot = placo.RobotWrapper(self.urdf, placo.Flags.ignore_collisions,
                                        kinematic_urdf(self.urdf))
        names = list(self.robot.joint_names())
        if tuple(names) != description.joint_names:
            raise ValueError(f"urdf: {self.urdf}: PlaCo's joint order {names} differs from "
                             f"robot {description.name!r}'s joints")
        self.offset = self.robot.get_joint_offset(names[0])  # floating base (7) first
        solver = self.solver = placo.KinematicsSolver(self.robot)
        solver.mask_fbase(True)
        solver.dt = config.dt
        # Not PlaCo's position-level limits: backend (a)'s bounds (see _setup_limits).
        solver.enable_joint_limits(False)
        solver.enable_velocity_limits(False)
        if config.lock_torso:
            for name in description.locked_joints:
                solver.mask_dof(name)
        eye = np.eye(4)
        self._hand_frames = (description.hand_frame("left"), description.hand_frame("right"))
        self.hand_tasks = []
        for side in ("left", "right"):
            task = solver.add_frame_task(description.hand_frame(side), eye)
            task.configure(f"{side}_hand", "soft", config.hand_position_weight,
                           config.hand_orientation_weight)
            self.hand_tasks.append(task)
        # The closed chain (hard, or soft with closed_chain_weight) and, as in backend (a),
        # the optional soft relative task with the hand weights: two tasks on one target.
        self.relative: Any = None
        self.relative_task: Any = None
        if config.closed_chain != "off":
            self.relative = solver.add_relative_frame_task(*self._hand_frames, eye)
            self._configure_chain(config.closed_chain)
        if config.relative_task:
            self.relative_task = solver.add_relative_frame_task(*self._hand_frames, eye)
            self.relative_task.configure("relative", "soft", config.hand_position_weight,
                                         config.hand_orientation_weight)
        rest = (np.asarray(config.rest_posture) if config.rest_posture is not None
                else description.nominal)
        if rest.shape != (n_model,):
            raise ValueError(f"config.rest_posture: expected {n_model} joint values (rad) for "
                             f"robot {description.name!r}, got {rest.shape[0]}")
        # Backend (a)'s costs times dt^2, in displacements dx = dt dq: w_h |J dx - dt r|^2
        # + lambda |dx|^2 + w_p |dx + K dt (q - q_rest)|^2. PlaCo's joints task asks
        # dx = q_rest - q: with weight w_p' = w_p K dt it gives the same linear term, and
        # the regularisation lambda' = lambda + w_p - w_p' the same quadratic one.
        posture_weight = config.posture_weight * config.posture_gain * config.dt
        regularization = config.damping + config.posture_weight - posture_weight
        if regularization <= 0.0:
            raise ValueError(
                "config.posture_gain: backend 'placo' needs posture_gain * dt <= 1 + "
                f"damping / posture_weight, got {config.posture_gain} * {config.dt}")
        posture = solver.add_joints_task()
        posture.set_joints({name: float(value) for name, value in zip(names, rest)})
        posture.configure("posture", "soft", posture_weight)
        solver.add_regularization_task(regularization)
        self._q = np.zeros(self.robot.model.nq)
        self._q[6] = 1.0  # identity floating-base quaternion
        self._q_joints = self._q[self.offset:self.offset + n_model]  # view: q is written here
        self._setup_limits()
        v_offset = self.robot.get_joint_v_offset(names[0])  # floating base (6) first
        self._v_slice = slice(v_offset, v_offset + n_model)
        # Per-tick handles, looked up once. ``robot.state`` is a reference to PlaCo's state
        # (its setter copies); its ``q`` array is NOT cached: solve(True) would move-assign
        # the Eigen vector and a cached view would dangle. FrameTask/RelativeFrameTask's
        # T setters only assign their sub-tasks' targets: set those directly (no 4x4).
        self._state = self.robot.state
        self._update_kinematics = self.robot.update_kinematics
        self._solve = solver.solve
        self._hand_targets = [(task.position(), task.orientation()) for task in self.hand_tasks]
        self._relative_targets = [(task.position(), task.orientation())
                                  for task in (self.relative, self.relative_task)
                                  if task is not None]
        self._frames = self._hand_frames
        self._frame_pose = self.robot.get_T_world_frame
        #: :meth:`_targets` in C (``placo_targets`` of ``_kernels.c``; ``None``: Python,
        #: also for kernels compiled before it existed); it leaves near-pi errors to Python.
        self._targets_kernel = getattr(self.kernels, "placo_targets", None)
        self._target_consts = np.array([config.dt, config.hand_gain, config.max_feedback_speed,
                                        config.closed_chain_gain])
        #: This tick's targets, left, right, relative: position (3) and rotation (9) each.
        self._target_data = np.zeros(36)
        self._positions = [self._target_data[12 * k:12 * k + 3] for k in range(3)]
        self._rotations = [self._target_data[12 * k + 3:12 * k + 12].reshape(3, 3)
                           for k in range(3)]
        self._inv_dt = 1.0 / config.dt
        self._errors = np.zeros(6)
        self._references: HandReferences | None = None

    def _configure_chain(self, mode: str) -> None:
        """The closed-chain task hard (equality) or soft (``config.closed_chain_weights``
        on position and rotation, as backend (a) scales its chain rows)."""
        if mode == "hard":
            self.relative.configure("closed_chain", "hard", 1.0, 1.0)
        else:
            position_weight, rotation_weight = self.config.closed_chain_weights
            self.relative.configure("closed_chain", "soft", position_weight, rotation_weight)

    def _setup_limits(self) -> None:
        """Backend (a)'s inequalities as one PlaCo half-space constraint, updated per tick.

        Backend (a) bounds :math:`l \\le M \\dot q \\le u`, :math:`M = [I; C]` (the
        joint box and the iCub's linear rows, :class:`~qpdual.control.constraints.StackedLimits`:
        position limits shrunk by the margin with braking, velocity limits, distances
        clamped at 0 from q projected into the true limits). PlaCo's constraint is
        :math:`A (q + \\Delta q) \\le b`; with :math:`\\Delta q = \\Delta t\\,\\dot q` the
        rows :math:`A = [M; -M]` take :math:`b = \\Delta t\\,[u; -l] + A q` (rows whose
        bound is infinite, some linear rows, are left out)."""
        config = self.config
        description = self.description
        n_model = description.n_joints
        active = slice(description.n_locked if config.lock_torso else 0, n_model)
        self._active = active
        n = active.stop - active.start
        true_lower, true_upper = description.lower, description.upper
        self._true_lower, self._true_upper = true_lower[active].copy(), true_upper[active].copy()
        lower, upper = controller_joint_limits(description, config.position_limit_margin)
        braking = braking_deceleration(config)
        linear = (robot_linear_constraints(description, active, braking,
                                           config.position_limit_margin)
                  if config.linear_constraints and description.linear is not None else None)
        finite = [np.ones(n, dtype=bool)] * 2
        if linear is not None:
            finite = [np.r_[finite[0], np.isfinite(linear.lower)],
                      np.r_[finite[1], np.isfinite(linear.upper)]]
            # Rows without a bound are left out of the product below; a finite stand-in
            # keeps their (unused) computed bound finite, so 0 x bound stays 0.
            linear.lower[~np.isfinite(linear.lower)] = 0.0
            linear.upper[~np.isfinite(linear.upper)] = 0.0
        self.limits = StackedLimits(
            JointPositionLimits(lower[active], upper[active], braking=braking),
            VelocityLimits(np.array(description.velocity_limit[active])), linear, config.dt,
            kernels=self.kernels)
        m = self.limits.size
        M = self.limits.matrix
        lower_rows, upper_rows = np.flatnonzero(finite[0]), np.flatnonzero(finite[1])
        rows = np.vstack([M[upper_rows], -M[lower_rows]])
        k = rows.shape[0]
        # b = K [q; l; u]: the rows times q plus the selected bounds times +-dt, one product.
        self._limit_product = np.zeros((k, n + 2 * m))
        self._limit_product[:, :n] = rows
        self._limit_product[np.arange(upper_rows.size), n + m + upper_rows] = config.dt
        self._limit_product[upper_rows.size + np.arange(lower_rows.size), n + lower_rows] = \
            -config.dt
        #: [q (n), lower bounds (m), upper bounds (m)] of this tick, the product's input.
        self._limit_input = np.zeros(n + 2 * m)
        self._limit_q = self._limit_input[:n]
        self._limit_bounds = self._limit_input[n:].reshape(2, m)
        self._limit_b = np.empty(k)
        self._q_active = np.empty(n)
        A = np.zeros((k, self.robot.model.nq))
        A[:, self.offset + active.start:self.offset + active.stop] = rows
        self.half_spaces = self.solver.add_joint_space_half_spaces_constraint(A, np.zeros(k))
        self.half_spaces.configure("joint_limits/velocity_limits/linear_joint_constraints",
                                   "hard", 1.0)

    def _update_limits(self, q: np.ndarray) -> None:
        """This tick's half-space bounds :math:`b = \\Delta t\\,[u; -l] + A q` (see
        :meth:`_setup_limits`); the bounds from q projected into the true limits, as in
        backend (a), and :math:`A q` at the q PlaCo starts from."""
        q_raw = self._limit_q
        q_raw[:] = q[self._active]
        q_active = np.minimum(np.maximum(q_raw, self._true_lower, out=self._q_active),
                              self._true_upper, out=self._q_active)
        self.limits.compute(q_active, self._limit_bounds)
        b = np.dot(self._limit_product, self._limit_input, out=self._limit_b)
        self.half_spaces.b = b

    def _targets(self, TL: list, TR: list, refs: list) -> None:
        """This tick's targets into :attr:`_target_data` (left, right, relative: position
        3 + rotation 9 each) and the status error norms into :attr:`_errors`.

        ``TL``, ``TR``: the measured hand poses (4x4 nested lists); ``refs``: the flat
        :attr:`HandReferences.data` as a list. Hand target: the measured pose moved for
        :math:`\\Delta t` by backend (a)'s commanded twist :math:`v = v_d - g (p - p_d)`,
        :math:`\\omega = E\\,\\omega_d - g \\log_3 E`, :math:`E = R R_d^T`, with the saturated
        gain :math:`g = \\min(K, v_{max}/\\|p - p_d\\|)` (``hand_gain``,
        ``max_feedback_speed``). Relative target (right hand in the left-hand frame): the
        measured relative pose moved by the closed-chain rate :math:`v_{rel} - K_c e_p`,
        :math:`E\\,\\omega_{rel} - K_c \\log_3 E` (``closed_chain_gain``, unsaturated, as in
        backend (a))."""
        config = self.config
        dt, gain, vmax = config.dt, config.hand_gain, config.max_feedback_speed
        errors = self._errors
        out: list[float] = []
        RL = [TL[0][:3], TL[1][:3], TL[2][:3]]
        RR = [TR[0][:3], TR[1][:3], TR[2][:3]]
        d = [TR[0][3] - TL[0][3], TR[1][3] - TL[1][3], TR[2][3] - TL[2][3]]
        relative = (so3.matvec_t(RL, d), so3.matmul_at(RL, RR))
        for k, (p, R) in enumerate((([TL[0][3], TL[1][3], TL[2][3]], RL),
                                    ([TR[0][3], TR[1][3], TR[2][3]], RR), relative)):
            base = 18 * k
            ex, ey, ez = p[0] - refs[base], p[1] - refs[base + 1], p[2] - refs[base + 2]
            norm = math.sqrt(ex * ex + ey * ey + ez * ez)
            if k == 2:
                g = config.closed_chain_gain
            else:
                g = gain if gain * norm <= vmax else vmax / norm
            E = so3.matmul_bt(R, [refs[base + 3:base + 6], refs[base + 6:base + 9],
                                  refs[base + 9:base + 12]])
            w = _log3(E)
            vx, vy, vz, ox, oy, oz = refs[base + 12:base + 18]
            omega = so3.matvec(E, [ox, oy, oz])
            errors[2 * k] = norm
            errors[2 * k + 1] = math.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
            out += (p[0] + dt * (vx - g * ex), p[1] + dt * (vy - g * ey),
                    p[2] + dt * (vz - g * ez))
            for row in so3.matmul(so3.exp3([dt * (omega[0] - g * w[0]),
                                            dt * (omega[1] - g * w[1]),
                                            dt * (omega[2] - g * w[2])]), R):
                out += row
        self._target_data[:] = out

    def solve(self, q: np.ndarray, references: HandReferences,
              closed_chain_mode: str | None = None,
              obstacles: np.ndarray | None = None) -> np.ndarray:
        """Joint velocities (n,) for this tick. ``obstacles``: this backend keeps no
        clearance, so any obstacle row is a ``ValueError`` naming ``config.backend`` (use
        backend "pinocchio"); ``None`` or no row is fine."""
        if obstacles is not None and len(obstacles):
            raise ValueError(f"sensors['obstacles']: config.backend 'placo' keeps no obstacle "
                             f"clearance ({len(obstacles)} obstacle(s) given); use backend "
                             "'pinocchio'")
        self._q_joints[:] = q  # kinematics at q itself, as in backend (a)
        self._state.q = self._q  # copied into PlaCo's state
        self._update_limits(q)
        self._update_kinematics()
        # Every target is the measured pose moved by backend (a)'s commanded twist over one
        # tick; the status errors are those of the same q, before the solve: a failed
        # solve still reports this tick.
        self._references = references
        TL, TR = self._frame_pose(self._frames[0]), self._frame_pose(self._frames[1])
        kernel = self._targets_kernel
        if kernel is None or not kernel(TL, TR, references.data, self._target_consts,
                                        self._target_data, self._errors):
            self._targets(TL.tolist(), TR.tolist(), references.data.tolist())
        positions, rotations = self._positions, self._rotations
        (left_position, left_orientation), (right_position, right_orientation) = \
            self._hand_targets
        left_position.target_world = positions[0]
        left_orientation.R_world_frame = rotations[0]
        right_position.target_world = positions[1]
        right_orientation.R_world_frame = rotations[1]
        for relative_position, relative_orientation in self._relative_targets:
            relative_position.target = positions[2]
            relative_orientation.R_a_b = rotations[2]
        soften = (closed_chain_mode == "soft" and self.config.closed_chain == "hard"
                  and self.relative is not None)
        if soften:
            self._configure_chain("soft")
        try:
            # PlaCo's solution dq (nv,) is a new array each call: never PlaCo's state.
            # Not applied: q_new - q would only round dq again.
            dq = self._solve(False)
        except RuntimeError as error:
            raise SolverFailedError(f"placo: {error}", problem=None, solver="placo",
                                    result=error) from error
        finally:
            if soften:
                self._configure_chain("hard")
        velocity = dq[self._v_slice] * self._inv_dt
        if not math.isfinite(velocity.dot(velocity)):
            raise SolverFailedError("placo: NaN in the solution", problem=None, solver="placo",
                                    result=velocity)
        return velocity

    def tracking_errors(self) -> tuple[float, ...]:
        """Norms of this tick's errors at the input q of the last :meth:`solve` (projected
        into the limits): left (m, rad), right (m, rad), relative (m, rad)."""
        if self._references is None:
            raise RuntimeError("tracking_errors: no solve yet")
        return tuple(self._errors.tolist())
