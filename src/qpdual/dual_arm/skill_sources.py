"""The skill protocol the controller consumes, and hand-made skill sources.

A skill library is a list of ``(skill, weight)`` pairs; each skill is one of:

- **absolute** (:class:`AbsoluteSkill`): ``object_motion(t, sensors) -> ObjectMotion``,
  the object-frame twist :math:`\\dot x_{o_j}` (6,) and optionally the object pose the
  skill is at (a DMP gives both: ``y`` and ``yd``). Weighted by :math:`w_j` in eq:merge.
- **relative** (:class:`RelativeSkill`): ``hand_velocities(t, sensors) -> (12,)``,
  :math:`[\\dot x_{C_L,k}, \\dot x_{C_R,k}]`. Weighted by :math:`w_k` in eq:merge.

Twists: linear first (m/s), angular second (rad/s), root-frame axes (see
:mod:`qpdual.dual_arm.grasp_matrix`). ``sensors`` is whatever mapping the caller passes
to :meth:`qpdual.control.controller.DualArmController.step` (e.g. ``{"force": 3.2}``).
Sources must be deterministic functions of their inputs and their own state.
"""

from __future__ import annotations

from typing import Any, Callable, Mapping, NamedTuple, Protocol, runtime_checkable

import numpy as np
import pinocchio as pin


class ObjectMotion(NamedTuple):
    """An absolute skill's output at time t.

    ``velocity`` (6,): object twist. ``position`` (3,) / ``rotation`` (3x3): the object
    pose of the skill at t, or ``None`` when the skill only gives a velocity (the
    controller then integrates it). The controller uses the pose's change between ticks,
    anchored at the grasp's object pose on the first tick (see
    :class:`~qpdual.control.controller.DualArmController`): the reference does not jump to
    a pose that differs from where the parcel is held.
    """

    velocity: np.ndarray
    position: np.ndarray | None = None
    rotation: np.ndarray | None = None


@runtime_checkable
class AbsoluteSkill(Protocol):
    def object_motion(self, t: float, sensors: Mapping[str, Any]) -> ObjectMotion: ...


@runtime_checkable
class RelativeSkill(Protocol):
    def hand_velocities(self, t: float, sensors: Mapping[str, Any]) -> np.ndarray: ...


def minimum_jerk(s: float) -> tuple[float, float]:
    """:math:`\\sigma(s) = 10s^3 - 15s^4 + 6s^5` and :math:`d\\sigma/ds` for s in [0, 1]."""
    if s <= 0.0:
        return 0.0, 0.0
    if s >= 1.0:
        return 1.0, 0.0
    s2 = s * s
    return s2 * s * (10.0 - 15.0 * s + 6.0 * s2), 30.0 * s2 * (1.0 - 2.0 * s + s2)


class MinimumJerkObjectTrajectory:
    """Absolute skill: the object moves from ``start`` to ``goal`` with minimum jerk.

    :math:`p(t) = p_0 + \\sigma(\\tfrac{t - t_0}{T})(p_1 - p_0)`,
    :math:`R(t) = R_0 \\exp(\\sigma\\, \\theta)`, :math:`\\theta = \\log_3(R_0^T R_1)`;
    twist :math:`[\\dot\\sigma (p_1 - p_0),\\; \\dot\\sigma R_0 \\theta]`. ``duration`` T in s.
    """

    def __init__(self, start_position, goal_position, duration: float, *,
                 start_rotation=None, goal_rotation=None, start_time: float = 0.0):
        if not duration > 0:
            raise ValueError(f"duration: expected > 0 s, got {duration}")
        self.p0 = np.asarray(start_position, dtype=float)
        self.p1 = np.asarray(goal_position, dtype=float)
        self.R0 = np.eye(3) if start_rotation is None else np.asarray(start_rotation, float)
        R1 = self.R0 if goal_rotation is None else np.asarray(goal_rotation, float)
        self.theta = pin.log3(self.R0.T @ R1)
        self.duration = float(duration)
        self.start_time = float(start_time)
        # per-tick constants on floats (same arithmetic as the array form, element-wise)
        self._p0 = self.p0.tolist()
        self._dp = (self.p1 - self.p0).tolist()
        self._R0_theta = (self.R0 @ self.theta).tolist()
        self._rotates = bool(self.theta.any())

    def pose(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        sigma, _ = minimum_jerk((t - self.start_time) / self.duration)
        return self.p0 + sigma * (self.p1 - self.p0), self.R0 @ pin.exp3(sigma * self.theta)

    def object_motion(self, t: float, sensors: Mapping[str, Any] | None = None) -> ObjectMotion:
        sigma, dsigma = minimum_jerk((t - self.start_time) / self.duration)
        rate = dsigma / self.duration
        (dx, dy, dz), (wx, wy, wz), (x, y, z) = self._dp, self._R0_theta, self._p0
        velocity = np.array([rate * dx, rate * dy, rate * dz, rate * wx, rate * wy, rate * wz])
        rotation = self.R0 @ pin.exp3(sigma * self.theta) if self._rotates else self.R0
        return ObjectMotion(velocity, np.array([x + sigma * dx, y + sigma * dy, z + sigma * dz]),
                            rotation)


class GraspMaintenance:
    """Relative skill: squeeze or release along the grasp axis.

    ``closing_speed(t, sensors) -> float`` (m/s, > 0 closes the grasp), e.g. a wrapper
    around the learning module's ``ForceGraspSkill(K, F_d).velocity(force)``. Each hand
    moves at half the speed toward the other along ``grasp_axis`` (root axes, left to
    right hand; set by the controller from its grasp when left ``None``).
    """

    def __init__(self, closing_speed: Callable[[float, Mapping[str, Any]], float],
                 grasp_axis: np.ndarray | None = None):
        self.closing_speed = closing_speed
        self.grasp_axis = None if grasp_axis is None else np.asarray(grasp_axis, float)

    def hand_velocities(self, t: float, sensors: Mapping[str, Any]) -> np.ndarray:
        half = 0.5 * float(self.closing_speed(t, sensors))
        if self.grasp_axis is None:
            raise RuntimeError("hand_velocities: grasp_axis is not set (the controller sets it "
                               "from the grasp)")
        x, y, z = self.grasp_axis.tolist()
        return np.array([half * x, half * y, half * z, 0.0, 0.0, 0.0,
                         -half * x, -half * y, -half * z, 0.0, 0.0, 0.0])
