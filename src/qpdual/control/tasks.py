"""QP tasks of the roll-out controller: each a small class with its error and Jacobian.

Every task is written as a residual :math:`e(q)` with its Jacobian
:math:`J_e = \\partial e / \\partial q` (tested against finite differences) and a desired
error rate :math:`\\dot e^*`. The QP asks :math:`J_e \\dot q \\approx \\dot e^*` in the
least-squares sense with a diagonal weight :math:`W`, i.e. it adds the cost

.. math::

    \\| W^{1/2} (J_e \\dot q - \\dot e^*) \\|^2, \\qquad
    \\dot e^* = \\dot e_{ff} - K e

where :math:`\\dot e_{ff}` is the feed-forward rate coming from the merged skill
velocities (``eq:merge``) and :math:`K` (1/s) the pose-feedback gain that keeps the hands
from drifting. Twists follow :mod:`qpdual.dual_arm.grasp_matrix`: linear first (m/s),
angular second (rad/s), root-frame axes. ``dq`` is in rad/s.

Weights: position rows in [cost]/[(m/s)^2], orientation rows in [cost]/[(rad/s)^2],
joint rows in [cost]/[(rad/s)^2]; only their ratios matter.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin


class FrameState:
    """Pose and Jacobian of one frame at the current tick, computed once and shared.

    ``position`` (3,) and ``rotation`` (3x3) of the frame in the root frame;
    ``jacobian`` (6 x n_active): ``LOCAL_WORLD_ALIGNED`` frame Jacobian restricted to the
    controlled joints (rows: linear, then angular).
    """

    __slots__ = ("position", "rotation", "jacobian")

    def __init__(self, position: np.ndarray, rotation: np.ndarray, jacobian: np.ndarray):
        self.position = position
        self.rotation = rotation
        self.jacobian = jacobian


def _check_weight(name: str, value: float) -> float:
    value = float(value)
    if not np.isfinite(value) or value < 0.0:
        raise ValueError(f"{name}: expected a finite weight >= 0, got {value}")
    return value


def _check_vector(name: str, value, size: int) -> np.ndarray:
    array = np.asarray(value, dtype=float)
    if array.shape != (size,):
        raise ValueError(f"{name}: expected shape ({size},), got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name}: contains NaN or inf")
    return array


def _check_rotation(name: str, value) -> np.ndarray:
    R = np.asarray(value, dtype=float)
    if R.shape != (3, 3) or not np.all(np.isfinite(R)):
        raise ValueError(f"{name}: expected a finite 3x3 rotation matrix, got shape {R.shape}")
    if np.abs(R @ R.T - np.eye(3)).max() > 1e-6 or np.linalg.det(R) < 0:
        raise ValueError(f"{name}: not a rotation matrix (R R^T != I or det < 0)")
    return R


class FrameTask:
    """Track a hand pose and twist: the hand tasks of the controller.

    Residual (root axes), with :math:`E = R R_d^T`:

    .. math::

        e = \\begin{bmatrix} p - p_d \\\\ \\log_3(R R_d^T) \\end{bmatrix}, \\qquad
        J_e = \\begin{bmatrix} J_v \\\\ J_{\\log}(E)\\, E^T J_\\omega \\end{bmatrix}

    and, for a target moving with twist :math:`[v_d, \\omega_d]` (the hand's eq:merge
    command), :math:`\\dot e_{ff} = [v_d;\\; J_{\\log}(E)\\,\\omega_d]`.

    Parameters
    ----------
    frame:
        Frame name in the robot model.
    position_weight:
        [cost]/[(m/s)^2].
    orientation_weight:
        [cost]/[(rad/s)^2].
    gain:
        Pose-feedback gain K (1/s).
    max_feedback_speed:
        Saturation of the feedback term :math:`\\|K e_{pos}\\|` (m/s; the rotational part
        is scaled by the same factor): a far or unreachable target asks a bounded hand
        speed, so the arms do not chatter at the edge of the workspace. ``inf``: none.
    """

    def __init__(self, frame: str, *, position_weight: float = 1.0,
                 orientation_weight: float = 1.0, gain: float = 50.0,
                 max_feedback_speed: float = 0.2):
        self.frame = frame
        self.gain = _check_weight("gain", gain)
        self.max_feedback_speed = float(max_feedback_speed)
        if not self.max_feedback_speed > 0:  # inf (no saturation) is allowed, NaN is not
            raise ValueError(f"max_feedback_speed: expected a value > 0 (m/s, inf allowed), "
                             f"got {max_feedback_speed}")
        self.sqrt_weight = np.sqrt(np.repeat([
            _check_weight("position_weight", position_weight),
            _check_weight("orientation_weight", orientation_weight)], 3))[:, None]
        self.target_position = np.zeros(3)
        self.target_rotation = np.eye(3)
        self.target_velocity = np.zeros(6)
        self.error = np.zeros(6)

    def set_target(self, position, rotation, velocity=None) -> None:
        """Desired pose (root frame) and its twist (6,), linear first."""
        self.target_position = _check_vector("position", position, 3)
        self.target_rotation = _check_rotation("rotation", rotation)
        self.target_velocity = (np.zeros(6) if velocity is None
                                else _check_vector("velocity", velocity, 6))

    def compute_error(self, state: FrameState) -> np.ndarray:
        """:math:`e` (6,): position error (m) and rotation vector (rad)."""
        E = state.rotation @ self.target_rotation.T
        return np.concatenate([state.position - self.target_position, pin.log3(E)])

    def compute_jacobian(self, state: FrameState) -> np.ndarray:
        """:math:`J_e` (6 x n)."""
        E = state.rotation @ self.target_rotation.T
        J = np.empty_like(state.jacobian)
        J[:3] = state.jacobian[:3]
        J[3:] = (pin.Jlog3(E) @ E.T) @ state.jacobian[3:]
        return J

    def fill(self, state: FrameState, rows: np.ndarray, rhs: np.ndarray) -> None:
        """Write :math:`W^{1/2} J_e` into ``rows`` (6 x n) and :math:`W^{1/2}\\dot e^*`
        into ``rhs`` (6,), computing the pose error once (kept in ``self.error``)."""
        E = state.rotation @ self.target_rotation.T
        error = self.error
        np.subtract(state.position, self.target_position, out=error[:3])
        error[3:] = pin.log3(E)
        Jlog = pin.Jlog3(E)
        rows[:3] = state.jacobian[:3]
        np.dot(Jlog @ E.T, state.jacobian[3:], out=rows[3:])
        rows *= self.sqrt_weight
        rhs[:3] = self.target_velocity[:3]
        np.dot(Jlog, self.target_velocity[3:], out=rhs[3:])
        gain = self.gain
        speed = gain * float(np.sqrt(error[:3] @ error[:3]))
        if speed > self.max_feedback_speed:
            gain *= self.max_feedback_speed / speed
        rhs -= gain * error
        rhs *= self.sqrt_weight[:, 0]


class RelativeFrameTask:
    """Keep the pose of frame ``b`` (right hand) in frame ``a`` (left hand): the closed chain.

    With :math:`d = p_b - p_a`, :math:`R_{ab} = R_a^T R_b`, target
    :math:`(p_d, R_d)` expressed in frame ``a`` and :math:`E = R_{ab} R_d^T`:

    .. math::

        e = \\begin{bmatrix} R_a^T d - p_d \\\\ \\log_3(R_a^T R_b R_d^T) \\end{bmatrix},\\quad
        J_e = \\begin{bmatrix} R_a^T (J_{v,b} - J_{v,a} + \\mathbb{S}(d) J_{\\omega,a}) \\\\
              J_{\\log}(E)\\, E^T R_a^T (J_{\\omega,b} - J_{\\omega,a}) \\end{bmatrix}

    Feed-forward: the target's relative twist in frame ``a``, :math:`[\\dot p_d, \\Omega_d]`,
    gives :math:`\\dot e_{ff} = [\\dot p_d;\\; J_{\\log}(E)\\,\\Omega_d]`.

    Weights and gain as in :class:`FrameTask`.
    """

    def __init__(self, frame_a: str, frame_b: str, *, position_weight: float = 1.0,
                 orientation_weight: float = 1.0, gain: float = 50.0):
        self.frame_a = frame_a
        self.frame_b = frame_b
        self.gain = _check_weight("gain", gain)
        self.sqrt_weight = np.sqrt(np.repeat([
            _check_weight("position_weight", position_weight),
            _check_weight("orientation_weight", orientation_weight)], 3))[:, None]
        self.target_position = np.zeros(3)
        self.target_rotation = np.eye(3)
        self.target_velocity = np.zeros(6)
        self.error = np.zeros(6)
        self.jacobian: np.ndarray | None = None
        self.rate = np.zeros(6)

    def set_target(self, position, rotation, velocity=None) -> None:
        """Desired pose of ``b`` in ``a`` and its relative twist in ``a`` (6,)."""
        self.target_position = _check_vector("position", position, 3)
        self.target_rotation = _check_rotation("rotation", rotation)
        self.target_velocity = (np.zeros(6) if velocity is None
                                else _check_vector("velocity", velocity, 6))

    def compute_error(self, state_a: FrameState, state_b: FrameState) -> np.ndarray:
        Ra = state_a.rotation
        E = Ra.T @ state_b.rotation @ self.target_rotation.T
        return np.concatenate([Ra.T @ (state_b.position - state_a.position) - self.target_position,
                               pin.log3(E)])

    def compute_jacobian(self, state_a: FrameState, state_b: FrameState) -> np.ndarray:
        self.update(state_a, state_b)
        assert self.jacobian is not None  # update() allocates it
        return self.jacobian.copy()

    def update(self, state_a: FrameState, state_b: FrameState) -> None:
        """Compute error, Jacobian (unweighted) and desired rate once for this tick."""
        Ra = state_a.rotation
        d = state_b.position - state_a.position
        E = Ra.T @ state_b.rotation @ self.target_rotation.T
        Ja, Jb = state_a.jacobian, state_b.jacobian
        error = self.error
        np.dot(Ra.T, d, out=error[:3])
        error[:3] -= self.target_position
        error[3:] = pin.log3(E)
        Jlog = pin.Jlog3(E)
        S = np.array([[0.0, -d[2], d[1]], [d[2], 0.0, -d[0]], [-d[1], d[0], 0.0]])
        if self.jacobian is None or self.jacobian.shape != Ja.shape:
            self.jacobian = np.empty_like(Ja)
        J = self.jacobian
        np.dot(Ra.T, Jb[:3] - Ja[:3] + S @ Ja[3:], out=J[:3])
        np.dot(Jlog @ E.T @ Ra.T, Jb[3:] - Ja[3:], out=J[3:])
        self.rate[:3] = self.target_velocity[:3]
        np.dot(Jlog, self.target_velocity[3:], out=self.rate[3:])
        self.rate -= self.gain * error

    def fill(self, state_a: FrameState, state_b: FrameState, rows: np.ndarray,
             rhs: np.ndarray) -> None:
        """Soft version: weighted rows (6 x n) and right-hand side (6,)."""
        self.update(state_a, state_b)
        assert self.jacobian is not None  # update() allocates it
        np.multiply(self.jacobian, self.sqrt_weight, out=rows)
        np.multiply(self.rate, self.sqrt_weight[:, 0], out=rhs)


class PostureTask:
    """Low-weight pull toward a rest posture (redundancy resolution).

    :math:`e = q - q_{rest}`, :math:`J_e = I`, :math:`\\dot e^* = -K e`. Cost
    :math:`w \\| \\dot q + K (q - q_{rest}) \\|^2` with ``weight`` w in
    [cost]/[(rad/s)^2] and ``gain`` K in 1/s. Enters the QP as a diagonal (no stacking).
    """

    def __init__(self, rest: np.ndarray, *, weight: float = 1e-2, gain: float = 1.0):
        self.rest = np.array(rest, dtype=float)
        self.weight = _check_weight("weight", weight)
        self.gain = _check_weight("gain", gain)

    def compute_error(self, q: np.ndarray) -> np.ndarray:
        return q - self.rest

    def compute_jacobian(self, q: np.ndarray) -> np.ndarray:
        return np.eye(q.shape[0])

    def add_to(self, q: np.ndarray, hessian_diagonal: np.ndarray, gradient: np.ndarray) -> None:
        """:math:`H \\mathrel{+}= w I`, :math:`c \\mathrel{+}= w K (q - q_{rest})`."""
        hessian_diagonal += self.weight
        self.add_gradient(q, gradient)

    def add_gradient(self, q: np.ndarray, gradient: np.ndarray) -> None:
        """:math:`c \\mathrel{+}= w K (q - q_{rest})` (the Hessian part is the constant w I)."""
        gradient += (self.weight * self.gain) * (q - self.rest)


class Damping:
    """Levenberg-Marquardt style damping :math:`\\lambda \\|\\dot q\\|^2`.

    ``weight`` :math:`\\lambda` in [cost]/[(rad/s)^2]. Keeps the QP strictly convex (a
    unique solution that every solver agrees on) and bounds joint speeds near
    singularities.
    """

    def __init__(self, weight: float = 1e-3):
        self.weight = _check_weight("weight", weight)
        if self.weight <= 0.0:
            raise ValueError("weight: damping must be > 0 to keep the QP strictly convex")

    def compute_error(self, dq: np.ndarray) -> np.ndarray:
        return dq

    def compute_jacobian(self, dq: np.ndarray) -> np.ndarray:
        return np.eye(dq.shape[0])
