"""QP constraints of the roll-out controller.

Every constraint keeps :math:`\\dot q = 0` feasible by construction (the position
bounds are computed from the configuration projected into its limits, and the linear
rows are relaxed to include 0 when the current posture already violates them), so the
only constraint that can make the QP infeasible is the closed chain (an equality). When
it does, the controller says so and softens it.

All velocities in rad/s, positions in rad, ``dt`` in s.
"""

from __future__ import annotations

import numpy as np

from qpdual.control.tasks import FrameState, RelativeFrameTask


class JointPositionLimits:
    """:math:`q_{min} \\le q + \\dot q\\,\\Delta t \\le q_{max}` (through the tick's integration).

    Bounds on :math:`\\dot q` with :math:`\\bar q` the configuration projected into the true
    limits (``q_min``, ``q_max`` are the shrunk ones, see
    :attr:`~qpdual.control.config.ControllerConfig.position_limit_margin`; distances are
    clamped at 0, so a joint already past them may only move back) and
    braking distance: a joint approaching a limit must be able to stop there with the
    deceleration ``braking`` :math:`a` (rad/s^2), so the command never jumps at a limit:

    .. math::

        \\dot q \\le \\min\\left(\\frac{q_{max} - \\bar q}{\\Delta t},\\;
        \\sqrt{2 a (q_{max} - \\bar q)}\\right)\\quad\\text{(and symmetrically below)}.
    """

    name = "joint_position_limits"

    def __init__(self, lower: np.ndarray, upper: np.ndarray, braking: float = np.inf):
        self.braking = float(braking)
        self.lower = np.array(lower, dtype=float)
        self.upper = np.array(upper, dtype=float)
        if self.lower.shape != self.upper.shape or np.any(self.lower >= self.upper):
            raise ValueError("lower, upper: expected equal shapes with lower < upper")

    def project(self, q: np.ndarray, out: np.ndarray) -> np.ndarray:
        return np.clip(q, self.lower, self.upper, out=out)

    def compute_bounds(self, q_projected: np.ndarray, dt: float, lower: np.ndarray,
                       upper: np.ndarray) -> None:
        np.subtract(self.lower, q_projected, out=lower)
        np.minimum(lower, 0.0, out=lower)  # inside a margin: may not get worse
        np.subtract(self.upper, q_projected, out=upper)
        np.maximum(upper, 0.0, out=upper)
        if np.isfinite(self.braking):
            # sqrt(2 a d) computed on the distances before scaling by 1/dt
            stop_lower = -np.sqrt((-2.0 * self.braking) * lower)
            stop_upper = np.sqrt((2.0 * self.braking) * upper)
            lower /= dt
            upper /= dt
            np.maximum(lower, stop_lower, out=lower)
            np.minimum(upper, stop_upper, out=upper)
        else:
            lower /= dt
            upper /= dt


class VelocityLimits:
    """:math:`|\\dot q| \\le \\dot q_{max}` (rad/s, 100 deg/s on the iCub)."""

    name = "joint_velocity_limits"

    def __init__(self, limit: np.ndarray):
        self.limit = np.array(limit, dtype=float)
        if np.any(self.limit <= 0) or not np.all(np.isfinite(self.limit)):
            raise ValueError("limit: expected finite velocity limits > 0")

    def intersect(self, lower: np.ndarray, upper: np.ndarray) -> None:
        np.maximum(lower, -self.limit, out=lower)
        np.minimum(upper, self.limit, out=upper)


class LinearJointConstraints:
    """The iCub's additional linear joint constraints, through the integration.

    :math:`l \\le C (\\bar q + \\dot q\\,\\Delta t) \\le u` becomes
    :math:`\\min((l - C\\bar q)/\\Delta t, 0) \\le C \\dot q \\le \\max((u - C\\bar q)/\\Delta t, 0)`
    (tightened by the braking distance as in :class:`JointPositionLimits`);
    the relaxation toward 0 only matters when the posture already violates a row
    (then the row may not get worse). ``matrix`` is over the controlled joints.
    ``names`` labels each row for the status.
    """

    name = "icub_linear_joint_constraints"

    def __init__(self, matrix: np.ndarray, lower: np.ndarray, upper: np.ndarray,
                 names: list[str] | None = None, braking: float = np.inf):
        self.braking = float(braking)
        self.matrix = np.ascontiguousarray(matrix, dtype=float)
        self.lower = np.array(lower, dtype=float)
        self.upper = np.array(upper, dtype=float)
        self.names = names or [f"row{i}" for i in range(self.matrix.shape[0])]
        self._value = np.empty(self.matrix.shape[0])

    @property
    def size(self) -> int:
        return self.matrix.shape[0]

    def compute_bounds(self, q_projected: np.ndarray, dt: float, lower: np.ndarray,
                       upper: np.ndarray) -> None:
        value = np.dot(self.matrix, q_projected, out=self._value)
        np.subtract(self.lower, value, out=lower)
        np.minimum(lower, 0.0, out=lower)
        np.subtract(self.upper, value, out=upper)
        np.maximum(upper, 0.0, out=upper)
        if np.isfinite(self.braking):  # stop in time at the row's bound, as joint limits do
            stop_lower = -np.sqrt((-2.0 * self.braking) * lower)
            stop_upper = np.sqrt((2.0 * self.braking) * upper)
            lower /= dt
            upper /= dt
            np.maximum(lower, stop_lower, out=lower)
            np.minimum(upper, stop_upper, out=upper)
        else:
            lower /= dt
            upper /= dt

    def violation(self, q: np.ndarray) -> float:
        """Largest violation (rad) of :math:`l \\le C q \\le u` at ``q``."""
        value = self.matrix @ q
        return float(max(0.0, np.max(self.lower - value), np.max(value - self.upper)))


class ClosedChainConstraint:
    """The closed-chain relative-pose constraint between the two hands (equality, 6 rows).

    Uses the residual of :class:`RelativeFrameTask` (right hand in the left-hand frame),
    written in a basis aligned with the grasp axis ``a`` (unit, left-hand frame):

    .. math::

        S J_e \\dot q = S (\\dot e_{ff} - K e),\\qquad
        S = \\begin{bmatrix} u_1^T & 0 \\\\ u_2^T & 0 \\\\ a^T & 0 \\\\ 0 & I_3 \\end{bmatrix},
        \\quad u_1 \\perp u_2 \\perp a.

    Rows 0, 1 (lateral offset) and 3-5 (relative orientation) hold the grasp geometry;
    row 2 is the grasp width, whose reference and rate :math:`\\dot e_{ff}` the relative
    skills (grasp maintenance, eq:merge) move, so the hands move along the grasp axis
    and only along it.
    """

    name = "closed_chain"
    size = 6

    def __init__(self, relative_task: RelativeFrameTask, grasp_axis: np.ndarray):
        axis = np.asarray(grasp_axis, dtype=float)
        norm = np.linalg.norm(axis)
        if axis.shape != (3,) or not np.isfinite(norm) or norm < 1e-9:
            raise ValueError(f"grasp_axis: expected a non-zero 3-vector, got {grasp_axis!r}")
        self.relative_task = relative_task
        self.grasp_axis = axis / norm
        # Orthonormal complement of the grasp axis (constant in the left-hand frame).
        helper = np.eye(3)[np.argmin(np.abs(self.grasp_axis))]
        u1 = np.cross(self.grasp_axis, helper)
        u1 /= np.linalg.norm(u1)
        u2 = np.cross(self.grasp_axis, u1)
        self.selection = np.zeros((6, 6))
        self.selection[0, :3] = u1
        self.selection[1, :3] = u2
        self.selection[2, :3] = self.grasp_axis
        self.selection[3:, 3:] = np.eye(3)
        self._basis = np.ascontiguousarray(self.selection[:3, :3])

    def compute_error(self, state_a: FrameState, state_b: FrameState) -> np.ndarray:
        return self.selection @ self.relative_task.compute_error(state_a, state_b)

    def compute_jacobian(self, state_a: FrameState, state_b: FrameState) -> np.ndarray:
        return self.selection @ self.relative_task.compute_jacobian(state_a, state_b)

    def fill(self, rows: np.ndarray, rhs: np.ndarray) -> None:
        """Write :math:`S J_e` (6 x n) and :math:`S\\dot e^*` (6,) from the relative task's
        values of this tick (call ``relative_task.update`` first)."""
        J = self.relative_task.jacobian
        rate = self.relative_task.rate
        np.dot(self._basis, J[:3], out=rows[:3])
        rows[3:] = J[3:]
        np.dot(self._basis, rate[:3], out=rhs[:3])
        rhs[3:] = rate[3:]


class StackedLimits:
    """All inequality bounds of a tick in one pass: position limits (with braking),
    velocity limits and the linear rows, stacked as ``M = [I; C]``.

    Gives exactly the bounds of :class:`JointPositionLimits` + :class:`VelocityLimits` +
    :class:`LinearJointConstraints` (tested), with ~10 vector operations instead of ~30:
    with :math:`\\sigma = (-1, +1)` for (lower, upper) and :math:`b` the stacked bounds,

    .. math::

        D = \\max(\\sigma (b - M\\bar q), 0),\\quad
        \\text{bound} = \\sigma \\min\\left(D/\\Delta t,\\; \\dot q_{max},\\; \\sqrt{2 a D}\\right).
    """

    def __init__(self, position: JointPositionLimits, velocity: VelocityLimits,
                 linear: LinearJointConstraints | None, dt: float):
        n = position.lower.size
        blocks = [np.eye(n)] + ([linear.matrix] if linear is not None else [])
        self.matrix = np.ascontiguousarray(np.vstack(blocks))
        m = self.matrix.shape[0]
        lower = np.concatenate([position.lower] + ([linear.lower] if linear is not None else []))
        upper = np.concatenate([position.upper] + ([linear.upper] if linear is not None else []))
        self.bounds = np.array([lower, upper])
        self.sign = np.array([[-1.0], [1.0]])
        self.speed = np.concatenate([velocity.limit, np.full(m - n, np.inf)])
        self.inv_dt = 1.0 / dt
        braking = min(position.braking, linear.braking if linear is not None else np.inf)
        self.two_braking = 2.0 * braking
        self.size = m
        self._distance = np.empty((2, m))
        self._magnitude = np.empty((2, m))
        self._stop = np.empty((2, m))

    def compute(self, q_projected: np.ndarray, out: np.ndarray) -> np.ndarray:
        """Write ``out[0]`` = lower, ``out[1]`` = upper bounds of ``M dq`` (shape (2, m))."""
        D, F = self._distance, self._magnitude
        np.subtract(self.bounds, self.matrix @ q_projected, out=D)
        np.multiply(D, self.sign, out=D)
        np.maximum(D, 0.0, out=D)
        np.multiply(D, self.inv_dt, out=F)
        np.minimum(F, self.speed, out=F)
        if np.isfinite(self.two_braking):
            np.multiply(D, self.two_braking, out=self._stop)
            np.sqrt(self._stop, out=self._stop)
            np.minimum(F, self._stop, out=F)
        np.multiply(F, self.sign, out=out)
        return out
