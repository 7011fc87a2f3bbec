"""The embedding API: a dual-arm roll-out controller any stack can drive.

Data flow of one tick (paper, "Framework for Robust Dual-arm Manipulation"):
sensors -> skills -> eq:merge -> hand references -> one QP -> joint commands.

>>> controller = DualArmController(grasp=Grasp.palms_facing(center, width=0.24),
...                                skills=[(trajectory, 1.0)], config=ControllerConfig())
>>> command, status = controller.step(q, dq, sensors={}, t=0.0)
>>> command.velocity, command.position   # (n,) rad/s and rad, robot.joint_names order

No global state, no simulator import, deterministic. Twists: linear first, angular
second, root-frame axes (:mod:`qpdual.dual_arm.grasp_matrix`).
"""

from __future__ import annotations

import enum
import math
from typing import Any, Mapping, NamedTuple, Sequence

import numpy as np
import pinocchio as pin

from qpdual import kernels as kernel_modules
from qpdual.control.backends.base import Backend
from qpdual.control.config import ControllerConfig, HandReferences
from qpdual.control.constraints import JointPositionLimits, StackedLimits, VelocityLimits
from qpdual.control.qp import InfeasibleQPError, QPError, project_velocity
from qpdual.dual_arm.grasp import Grasp
from qpdual.dual_arm.merge import GraspMerge, merge_object_velocities, merge_relative_velocities
from qpdual.dual_arm.skill_sources import AbsoluteSkill, GraspMaintenance, RelativeSkill
from qpdual.robot.description import RobotDescription, load_robot


class StatusCode(enum.IntEnum):
    """Outcome of a tick, from best to worst."""

    OK = 0
    #: The anti-jump filter limited the change of the command.
    RATE_LIMITED = 1
    #: A hand is farther from its reference than ``config.tracking_tolerance`` (target
    #: out of reach or blocked by a limit): the hand tasks absorb it as slack.
    TRACKING_DEGRADED = 2
    #: The closed chain was infeasible with the limits; solved as a weighted task.
    CLOSED_CHAIN_SOFTENED = 3
    #: A skill returned NaN/inf; its contribution was dropped this tick.
    SKILL_OUTPUT_INVALID = 4
    #: No usable QP solution: the command brakes smoothly toward rest.
    SAFE_STOP = 5


class Command(NamedTuple):
    """Joint commands for the next tick, in the robot description's ``joint_names`` order.

    ``velocity`` (n,) rad/s; ``position`` (n,) rad: the position reference
    :math:`q + \\dot q\\,\\Delta t`, always inside the joint limits shrunk by
    ``config.position_limit_margin`` (or, for a joint that starts inside that margin, no
    farther out than it was).
    """

    velocity: np.ndarray
    position: np.ndarray


class ControlStatus(NamedTuple):
    """What happened this tick. Errors are measured at the input ``q`` (before moving):
    hand errors against the hand references (m, rad), relative errors of the right hand
    in the left-hand frame against the grasp geometry (m, rad).

    ``code``: the :class:`StatusCode` (:attr:`ok`: ``OK`` or ``RATE_LIMITED``, the command
    does what was asked); ``message``: the same in words (``"ok"``, or what was given up
    and why); ``culprits``: the constraints or tasks involved in a degradation;
    ``left_position_error``, ``left_orientation_error``, ``right_position_error``,
    ``right_orientation_error`` (m, rad) and ``relative_position_error``,
    ``relative_orientation_error`` (m, rad)."""

    code: StatusCode
    message: str
    #: Constraints or tasks involved in a degradation (e.g. ``("closed_chain",
    #: "joint_position_limits/joint_velocity_limits")``).
    culprits: tuple[str, ...]
    left_position_error: float
    left_orientation_error: float
    right_position_error: float
    right_orientation_error: float
    relative_position_error: float
    relative_orientation_error: float

    @property
    def ok(self) -> bool:
        """``code`` is ``OK`` or ``RATE_LIMITED``: nothing was given up this tick."""
        return self.code <= StatusCode.RATE_LIMITED


def _check_array(name: str, value, shape: tuple[int, ...], labels: Sequence[str] | None = None):
    if (type(value) is np.ndarray and value.shape == shape and value.dtype == np.float64
            and math.isfinite(value @ value)):
        return value  # fast path: one dot product tells NaN/inf apart
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected a float array of shape {shape}, got {value!r}") from None
    if array.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}"
                         f"{' in the robot joint order' if labels else ''}, got {array.shape}")
    bad = ~np.isfinite(array)
    if bad.any():
        index = int(np.flatnonzero(bad)[0])
        label = f" ({labels[index]})" if labels else ""
        raise ValueError(f"{name}: NaN or inf at index {index}{label}")
    return array


def _finite_twist(value, size: int, kernels) -> np.ndarray | None:
    """A skill's output as a finite float64 ``(size,)`` array, or ``None`` (NaN/inf, wrong
    shape or type: the skill is dropped this tick). ``kernels``: the fast check in C."""
    if kernels is not None and kernels.finite_vector(value, size):
        return value
    if (type(value) is np.ndarray and value.dtype == np.float64 and value.shape == (size,)
            and math.isfinite(value @ value)):
        return value
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        return None
    return array if array.shape == (size,) and np.all(np.isfinite(array)) else None


#: Sensor key of the obstacles the QP keeps the robot clear of: an (m, 4) array, each row
#: ``[x, y, z, radius]`` (m, root_link) of a sphere (give a box as spheres that cover it,
#: e.g. :func:`qpdual.sim.closed_loop.obstacle_spheres`' eight octant spheres), or (m, 7)
#: with the sphere's velocity ``[vx, vy, vz]`` (m/s) appended, so that the robot gives way to
#: an obstacle coming at it; an all-NaN row is an empty slot; an absent key or ``None``: no
#: obstacle.
OBSTACLES_KEY = "obstacles"


def _obstacle_rows(value, kernels=None) -> np.ndarray | None:
    """The finite rows of ``sensors["obstacles"]`` after checking them (:func:`_check_obstacles`,
    the specification; ``kernels``: the C fast path for rows with no empty slot)."""
    if value is None:
        return None
    if kernels is not None and kernels.finite_obstacles(value):
        return value
    _check_obstacles(value)
    rows = np.asarray(value, dtype=float)
    finite = ~np.isnan(rows[:, 0])
    return rows if finite.all() else rows[finite]


def _check_obstacles(value) -> None:
    """Raise ``ValueError`` unless ``value`` is an (m, 4) or (m, 7) float array whose rows are
    each either finite with a radius >= 0 or all NaN (an empty slot)."""
    try:
        rows = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"sensors[{OBSTACLES_KEY!r}]: expected an (m, 4) or (m, 7) float array") from None
    if rows.ndim != 2 or rows.shape[1] not in (4, 7):
        raise ValueError(f"sensors[{OBSTACLES_KEY!r}]: expected shape (m, 4) rows [x, y, z, "
                         f"radius] or (m, 7) rows [x, y, z, radius, vx, vy, vz], got {rows.shape}")
    empty = np.isnan(rows).all(axis=1)
    used = rows[~empty]
    if not np.all(np.isfinite(used)):
        raise ValueError(f"sensors[{OBSTACLES_KEY!r}]: a row is partly NaN or inf (a row is "
                         "either all NaN, an empty slot, or finite)")
    if np.any(used[:, 3] < 0):
        raise ValueError(f"sensors[{OBSTACLES_KEY!r}]: negative radius")


def _check_sensors(sensors: Mapping[str, Any] | None,
                   kernels=None) -> tuple[Mapping[str, Any], np.ndarray | None]:
    """``sensors`` checked (every number finite, the obstacle rows well formed) and the
    finite obstacle rows, or ``None``; raises ``ValueError`` naming the key. ``kernels``:
    the C fast paths of the array checks (the same verdicts)."""
    if type(sensors) is not dict:
        if sensors is None:
            return {}, None
        if not isinstance(sensors, Mapping):
            raise ValueError(f"sensors: expected a mapping name -> value, got {type(sensors).__name__}")
    obstacles = None
    for key, value in sensors.items():
        if key == OBSTACLES_KEY:
            obstacles = _obstacle_rows(value, kernels)
        elif isinstance(value, float):  # float and np.float64
            if not math.isfinite(value):
                raise ValueError(f"sensors[{key!r}]: contains NaN or inf: {value!r}")
        elif kernels is not None and type(value) is np.ndarray and kernels.finite_array(value):
            continue
        elif isinstance(value, (float, int, np.ndarray, np.floating, list, tuple)):
            array = np.asarray(value, dtype=float)
            if not np.all(np.isfinite(array)):
                raise ValueError(f"sensors[{key!r}]: contains NaN or inf: {value!r}")
    return sensors, obstacles


def _scale_limit(v: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> float:
    """Largest :math:`\alpha \\ge 0` with :math:`l \\le \alpha v \\le u` (0 inside the
    bounds), capped at 1."""
    alpha = 1.0
    with np.errstate(divide="ignore", invalid="ignore"):
        up = np.where(v > 0.0, upper / v, np.inf)
        down = np.where(v < 0.0, lower / v, np.inf)
    limit = float(min(up.min(initial=np.inf), down.min(initial=np.inf)))
    return max(0.0, min(alpha, limit))


def _braking_scale(previous: np.ndarray, bounds: np.ndarray, matrix: np.ndarray | None,
                   decay: float, step: float) -> float:
    r"""The safe stop's braking factor :math:`\alpha`: the command becomes
    :math:`\alpha\,\dot q_{prev}`, the *whole* last command scaled, so that every hand keeps
    the direction it was moving in and the two hands their relative motion (the closed
    chain, and the squeeze on a held parcel: braking each joint on its own, clipped at its
    bound, turned the hands apart and dropped the parcel in 5 of 100 campaign scenes).

    :math:`\alpha = \min(\max(1 - \Delta t/T_b,\; 1 - s/\lVert\dot q_{prev}\rVert_\infty),\;
    \alpha_{max})`: the geometric decay over the brake time :math:`T_b`, no faster than the
    anti-jump step :math:`s` allows, and no larger than what keeps :math:`\alpha\,\dot
    q_{prev}` inside this tick's bounds (box and linear rows; :math:`\dot q = 0` is always
    inside them, so :math:`\alpha_{max} \ge 0` exists)."""
    n = previous.shape[0]
    peak = float(np.abs(previous).max(initial=0.0))
    alpha = max(0.0, 1.0 - decay)
    if peak > 0.0:
        alpha = max(alpha, 1.0 - step / peak)
    alpha = min(alpha, _scale_limit(previous, bounds[0, :n], bounds[1, :n]))
    if matrix is not None and matrix.shape[0]:
        alpha = min(alpha, _scale_limit(matrix @ previous, bounds[0, n:], bounds[1, n:]))
    return alpha


def _failure_culprits(error: QPError) -> tuple[str, ...]:
    """Culprits of a safe stop: ``("solver",)`` when the solver gave up (iteration limit,
    numerical failure), ``("infeasible", *constraints)`` when the QP had no solution even
    with the closed chain softened."""
    if isinstance(error, InfeasibleQPError):
        return ("infeasible", *error.constraints)
    return ("solver",)


class DualArmController:
    """Merged primitive skills (eq:merge) executed by one QP per tick.

    Parameters
    ----------
    grasp:
        :class:`Grasp`: the parcel's start pose and the hands' grasp poses on it.
    skills:
        Skill library: ``[(skill, weight), ...]``; each skill an
        :class:`~qpdual.dual_arm.skill_sources.AbsoluteSkill` (weight :math:`w_j`) or a
        :class:`~qpdual.dual_arm.skill_sources.RelativeSkill` (weight :math:`w_k`).
    config:
        :class:`~qpdual.control.config.ControllerConfig` (backend, solver, weights, dt).
    robot:
        The robot: a :class:`~qpdual.robot.description.RobotDescription`, a bundled name
        (``"icub"``, ``"icub-official"``, ``"baxter"``) or a description file; default
        ``"icub"``. Joint count, names, limits, hands and posture all come from it.
    urdf:
        Override of the description's URDF (same joints; e.g. a modified model in a test).

    Sensors (the ``sensors`` mapping of :meth:`step`): passed to every skill as is (e.g.
    ``{"grasp_force": 3.2}``); numbers must be finite. One key is the controller's own:
    ``sensors["obstacles"]``, an (m, 4) float array of spheres ``[x, y, z, radius]`` (m,
    root frame; an all-NaN row is an empty slot, m may vary between ticks). The QP keeps
    the arms' links and the held parcel (:meth:`set_parcel`) at least
    ``config.obstacle_safety_distance`` from every sphere (velocity dampers, backend
    "pinocchio"), and a :class:`~qpdual.dual_arm.rollout.DMPObjectSkill` reads the same rows
    for its obstacle-avoidance coupling (eq:oa_main).

    The object reference: it starts at ``grasp.object_position`` /
    ``grasp.object_rotation`` (where the parcel is held) and moves by the skills' motions.
    An absolute skill giving a pose moves it by the change of that pose between ticks
    (weighted), not to the pose itself: on the first tick (and when a skill is re-weighted
    from 0) the pose only anchors, so a skill whose pose at ``t`` differs from the grasp
    (a DMP started elsewhere) adds no jump; with one skill of weight 1 the reference is
    ``grasp.object_position + p(t) - p(t_0)``. A skill giving only a velocity is
    integrated from the second tick on.
    """

    def __init__(self, *, grasp: Grasp, skills: Sequence[tuple[Any, float]] = (),
                 config: ControllerConfig | None = None,
                 robot: RobotDescription | str | None = None, urdf=None):
        self.config = config or ControllerConfig()
        self.robot = robot = load_robot(robot)
        n = self.n_joints = robot.n_joints
        self.grasp = grasp
        self.absolute: list[tuple[AbsoluteSkill, float]] = []
        self.relative: list[tuple[RelativeSkill, float]] = []
        for index, entry in enumerate(skills):
            try:
                skill, weight = entry
            except (TypeError, ValueError):
                raise ValueError(f"skills[{index}]: expected a (skill, weight) pair") from None
            if not np.isfinite(weight):
                raise ValueError(f"skills[{index}]: weight must be finite, got {weight!r}")
            if isinstance(skill, AbsoluteSkill):
                self.absolute.append((skill, float(weight)))
            elif isinstance(skill, RelativeSkill):
                self.relative.append((skill, float(weight)))
            else:
                raise ValueError(f"skills[{index}]: {type(skill).__name__} has neither "
                                 "object_motion(t, sensors) nor hand_velocities(t, sensors)")
        # Grasp axis (left contact to right contact), object frame and left-hand frame.
        axis_left = grasp.axis_in_left_hand()
        #: eq:merge on this grasp (its state: the grasp offsets the relative skills move).
        self.merge = GraspMerge(grasp.left_in_object, grasp.right_in_object,
                                grasp.left_in_object[:3, :3] @ axis_left,
                                closed_chain=self.config.closed_chain != "off")
        self.backend: Backend
        if self.config.backend == "pinocchio":
            from qpdual.control.backends.pinocchio_qp import PinocchioQPBackend

            self.backend = PinocchioQPBackend(self.config, axis_left, urdf=urdf, robot=robot)
        else:
            from qpdual.control.backends.placo_backend import PlacoBackend

            self.backend = PlacoBackend(self.config, axis_left, urdf=urdf, robot=robot)
        from qpdual.control.backends.pinocchio_qp import (
            braking_deceleration,
            controller_joint_limits,
            robot_linear_constraints,
        )

        braking = braking_deceleration(self.config)
        margin = self.config.position_limit_margin
        self._true_lower, self._true_upper = robot.lower.copy(), robot.upper.copy()
        lower, upper = controller_joint_limits(robot, margin)
        self._limits = JointPositionLimits(lower, upper, braking=braking)
        velocity_limit = robot.velocity_limit.copy()
        if self.config.lock_torso:
            velocity_limit[:robot.n_locked] = 1e-300  # locked: the box collapses to 0
        self._velocity_limits = VelocityLimits(velocity_limit)
        self._linear = (robot_linear_constraints(robot, slice(0, n), braking, margin)
                        if self.config.linear_constraints and robot.linear is not None else None)
        self._kernels = kernel_modules.resolve(self.config.kernels)
        self._stacked = StackedLimits(self._limits, self._velocity_limits, self._linear,
                                      self.config.dt, kernels=self._kernels)
        self._no_rows = np.zeros((0, n))
        self._object_twist = np.zeros(6)
        self._relative_twist = np.zeros(12)
        self._no_relative_twist = np.zeros(12)  # no relative skill this tick (never written)
        self._bounds = np.empty((2, self._stacked.size))
        self._q_projected = np.empty(n)
        self._position_lower = np.empty(n)
        self._position_upper = np.empty(n)
        self.references = HandReferences()
        # The C safety filter on this controller's fixed arrays: the backend's bounds of
        # the tick when it has them for all the joints, else this controller's own.
        self._filter = None
        full_bounds, safety_rows = self.backend.full_bounds, self.backend.safety_rows
        self._own_bounds = full_bounds is None or safety_rows is None
        if self._kernels is not None:
            box: np.ndarray
            rows: np.ndarray
            if full_bounds is None or safety_rows is None:
                box = self._bounds
                rows = self._linear.matrix if self._linear is not None else self._no_rows
            else:
                box, rows = full_bounds, safety_rows
            self._filter = self._kernels.SafetyFilter(
                true_lower=self._true_lower, true_upper=self._true_upper,
                limit_lower=self._limits.lower, limit_upper=self._limits.upper, box=box,
                matrix=rows, q_projected=self._q_projected, dt=self.config.dt,
                step=self.config.max_acceleration * self.config.dt,
                locked=robot.n_locked if self.config.lock_torso else 0,
                joints=n)
        self.reset()

    # -- state -------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the reference and the previous command (start of a new roll-out)."""
        self._t_prev: float | None = None
        self._object_position = np.array(self.grasp.object_position, dtype=float)
        self._object_rotation = np.array(self.grasp.object_rotation, dtype=float)
        self.merge.reset()  # the grasp offsets r_L, r_R back to the grasp's
        self._previous_poses: list[tuple[np.ndarray, np.ndarray] | None] = [None] * len(self.absolute)
        self._previous_command: np.ndarray | None = None

    @property
    def object_reference(self) -> tuple[np.ndarray, np.ndarray]:
        """The object's reference pose (position, rotation) of the last tick."""
        return self._object_position.copy(), self._object_rotation.copy()

    @property
    def grasp_axis(self) -> np.ndarray:
        """Unit grasp axis (left to right contact) in root axes, at the reference pose."""
        return self._object_rotation @ self.merge.axis

    def set_parcel(self, size, parcel_in_left_hand=None) -> None:
        """Declare the held parcel for obstacle clearance: a box of edge lengths ``size``
        (3,) m whose centre pose in the left-hand frame is the 4x4 ``parcel_in_left_hand``
        (default: the grasp's, the object frame seen from the left hand); ``size=None``
        removes it. The box moves rigidly with the left hand (backend "pinocchio"); with
        ``config.self_collision`` it also counts as part of both hands."""
        if size is not None and parcel_in_left_hand is None:
            parcel_in_left_hand = np.linalg.inv(self.grasp.left_in_object)
        for rows in (self.backend.clearance, self.backend.self_collision):
            if rows is not None:  # obstacle clearance, self-collision (part of both hands)
                rows.set_parcel(size, parcel_in_left_hand)

    def set_weights(self, absolute: Sequence[float] | None = None,
                    relative: Sequence[float] | None = None) -> None:
        """Set the eq:merge weights: :math:`w_j` of the absolute skills and :math:`w_k` of
        the relative skills, one per skill in the order the library gave them (``None``
        keeps that group's weights). Dimensionless, finite; e.g. per task phase.

        A skill of weight exactly 0 is not evaluated (it contributes nothing to eq:merge).
        When its weight becomes non-zero again, its first pose only re-anchors the
        position-difference integration of the object reference (no jump); a stateful
        skill that advances on its own clock (a DMP) sees the time elapsed since its
        previous call then. Raises ``ValueError`` naming the argument on a wrong length or
        a non-finite weight.
        """
        groups: tuple[tuple[str, list[Any], Any], ...] = (
            ("absolute", self.absolute, absolute), ("relative", self.relative, relative))
        for name, group, weights in groups:
            if weights is None:
                continue
            try:
                values = [float(w) for w in weights]
            except (TypeError, ValueError):
                raise ValueError(f"{name}: expected a sequence of floats, got {weights!r}") from None
            if len(values) != len(group):
                raise ValueError(f"{name}: expected {len(group)} weights (one per {name} skill), "
                                 f"got {len(values)}")
            for index, value in enumerate(values):
                if not math.isfinite(value):
                    raise ValueError(f"{name}[{index}]: weight must be finite, got {value!r}")
            group[:] = [(skill, value) for (skill, _), value in zip(group, values)]

    # -- one tick ------------------------------------------------------------------------
    def step(self, q, dq, sensors: Mapping[str, Any] | None = None,
             t: float = 0.0) -> tuple[Command, ControlStatus]:
        """One control tick.

        ``q``, ``dq`` (n,): measured joint positions (rad) and velocities (rad/s) in
        ``robot.joint_names`` order; ``sensors``: mapping passed to the
        skills; ``t`` (s): time, strictly increasing between calls. Returns the
        :class:`Command` for the next tick and a :class:`ControlStatus`. Raises
        ``ValueError`` naming the argument on malformed input.
        """
        if self._kernels is None or not self._kernels.finite_joint_vectors(q, dq, self.n_joints):
            names = self.robot.joint_names
            q = _check_array("q", q, (len(names),), names)
            dq = _check_array("dq", dq, (len(names),), names)
        sensors, obstacles = _check_sensors(sensors, self._kernels)
        if not math.isfinite(t):
            raise ValueError(f"t: expected a finite time in s, got {t!r}")
        if self._t_prev is not None and t <= self._t_prev:
            raise ValueError(f"t: must increase between steps (previous {self._t_prev}, got {t})")
        code, message = StatusCode.OK, "ok"
        culprits: tuple[str, ...] = ()

        skills_ok = self._update_references(t, sensors)
        if not skills_ok:
            code, message = StatusCode.SKILL_OUTPUT_INVALID, "a skill returned NaN/inf; dropped"
            culprits = ("skills",)

        try:
            velocity = self.backend.solve(q, self.references, obstacles=obstacles)
        except InfeasibleQPError as error:
            try:
                velocity = self.backend.solve(q, self.references, closed_chain_mode="soft",
                                              obstacles=obstacles)
                code = max(code, StatusCode.CLOSED_CHAIN_SOFTENED)
                message = f"closed chain softened: {error}"
                culprits = error.constraints or ("closed_chain",)
            except QPError as second:
                velocity, code = None, StatusCode.SAFE_STOP
                message, culprits = f"safe stop: {second}", _failure_culprits(second)
        except QPError as error:
            try:
                velocity = self.backend.solve(q, self.references, closed_chain_mode="soft",
                                              obstacles=obstacles)
                code = max(code, StatusCode.CLOSED_CHAIN_SOFTENED)
                message, culprits = f"solver failed, closed chain softened: {error}", ("solver",)
            except QPError as second:
                velocity, code = None, StatusCode.SAFE_STOP
                message, culprits = f"safe stop: {second}", _failure_culprits(second)

        command, limited = self._safety_filter(q, dq, velocity)
        if limited and code == StatusCode.OK:
            code, message = StatusCode.RATE_LIMITED, "anti-jump filter limited the command"
        errors = self.backend.tracking_errors()
        if code <= StatusCode.RATE_LIMITED:
            config = self.config
            position, rotation = config.tracking_tolerance, config.tracking_tolerance_rotation
            left_late = errors[0] > position or errors[1] > rotation
            right_late = errors[2] > position or errors[3] > rotation
            if left_late or right_late:
                code = StatusCode.TRACKING_DEGRADED
                culprits = (("left_hand_task",) if left_late else ()) + (
                    ("right_hand_task",) if right_late else ())
                message = "hand references not reached (out of reach or at a limit)"
        return command, ControlStatus(code, message, culprits, *errors)

    def _update_references(self, t: float, sensors: Mapping[str, Any]) -> bool:
        """Advance the object reference by the weighted skill motions, then eq:merge
        (:class:`~qpdual.dual_arm.merge.GraspMerge`: the summed relative motion projected on
        the grasp axis with the closed chain, integrated into the grasp offsets, and merged
        into the hand references; the C kernel ``references`` when kernels are on)."""
        dt = self.config.dt if self._t_prev is None else t - self._t_prev
        first = self._t_prev is None
        self._t_prev = t
        R_o = self._object_rotation
        kernels = self._kernels
        ok = True
        velocities, weights = [], []
        for index, (skill, weight) in enumerate(self.absolute):
            if weight == 0.0:  # not evaluated; re-anchored when it comes back
                self._previous_poses[index] = None
                continue
            motion = skill.object_motion(t, sensors)
            velocity = _finite_twist(motion.velocity, 6, kernels)
            if velocity is None:
                ok = False
                continue
            velocities.append(velocity)
            weights.append(weight)
            if motion.position is not None and motion.rotation is not None:
                position, rotation = motion.position, motion.rotation
                previous = self._previous_poses[index]
                self._previous_poses[index] = (position, rotation)
                if previous is None or first:
                    continue
                if kernels is not None:
                    kernels.add_difference(self._object_position, position, previous[0], weight)
                elif weight == 1.0:
                    self._object_position += position - previous[0]
                else:
                    self._object_position += weight * (position - previous[0])
                if rotation is not previous[1]:  # a constant rotation is the same object
                    increment = rotation @ previous[1].T
                    if weight != 1.0:
                        increment = pin.exp3(weight * pin.log3(increment))
                    R_o = increment @ R_o
            elif not first:
                self._previous_poses[index] = None  # a pose later re-anchors, no jump
                self._object_position += weight * dt * velocity[:3]
                if velocity[3:].any():
                    R_o = pin.exp3(weight * dt * velocity[3:]) @ R_o
        self._object_rotation = R_o

        # The relative skills, then eq:merge: in C (kernel "references") or its
        # specification, GraspMerge.hand_references, on the same grasp state.
        merge = self.merge
        relative_velocities, relative_weights = [], []
        for relative_skill, weight in self.relative:
            if weight == 0.0:
                continue
            if isinstance(relative_skill, GraspMaintenance):
                relative_skill.grasp_axis = merge.grasp_axis(R_o)
            velocity = _finite_twist(relative_skill.hand_velocities(t, sensors), 12, kernels)
            if velocity is None:
                ok = False
                continue
            relative_velocities.append(velocity)
            relative_weights.append(weight)
        # (one skill of weight 1, the common case: its own twist is the sum)
        object_twist = (velocities[0] if len(velocities) == 1 and weights[0] == 1.0 else
                        merge_object_velocities(velocities, weights, out=self._object_twist))
        relative_twist = (relative_velocities[0]
                          if len(relative_velocities) == 1 and relative_weights[0] == 1.0 else
                          self._no_relative_twist if not relative_velocities else
                          merge_relative_velocities(relative_velocities, relative_weights,
                                                    out=self._relative_twist))
        step = 0.0 if first else dt  # the first tick only anchors the grasp offsets
        refs = self.references
        if kernels is not None:
            kernels.references(merge.data, self._object_position, R_o, object_twist,
                               relative_twist, refs.data, merge.closed_chain, step)
        else:
            merge.hand_references(self._object_position, R_o, object_twist, relative_twist,
                                  step, refs)
            refs.update_relative()
        return ok

    def _safety_filter(self, q: np.ndarray, dq: np.ndarray,
                       velocity: np.ndarray | None) -> tuple[Command, bool]:
        """Anti-jump, exact position/velocity limits, linear rows: never NaN, never a jump.

        The C kernel (``SafetyFilter``) runs it, row projection included; the safe stop,
        and the rare tick the kernel hands back (more violated rows than the joints can
        meet at once, see ``project_velocity``), run here."""
        safety = self._filter
        if safety is not None and velocity is not None:
            if self._own_bounds:
                q_projected = np.minimum(np.maximum(q, self._true_lower), self._true_upper,
                                         out=self._q_projected)
                self._stacked.compute(q_projected, self._bounds)
            previous = self._previous_command if self._previous_command is not None else dq
            out_velocity, out_position = np.empty(self.n_joints), np.empty(self.n_joints)
            limited, rows_ok = safety.filter(q, previous, velocity, out_velocity, out_position)
            if rows_ok:
                self._previous_command = out_velocity
                return Command(out_velocity, out_position), limited
            # rows the kernel could not meet at once: project here (anti-jump done)
            return self._safety_filter_python(q, dq, out_velocity, limited=limited)
        return self._safety_filter_python(q, dq, velocity)

    def _safety_filter_python(self, q: np.ndarray, dq: np.ndarray, velocity: np.ndarray | None,
                              limited: bool | None = None) -> tuple[Command, bool]:
        """The safety filter in numpy (the kernel's specification). ``limited`` given: the
        kernel already applied the anti-jump step to ``velocity``."""
        dt = self.config.dt
        limits = self._limits
        # Project into the true limits; the bounds use the shrunk ones with distances
        # clamped at 0, so a joint inside the margin may stay or move back, not go out.
        q_projected = np.minimum(np.maximum(q, self._true_lower), self._true_upper,
                                 out=self._q_projected)
        # The backend's bounds of this tick (box, iCub rows, obstacle rows) when it has them.
        bounds = self.backend.full_bounds
        matrix = self.backend.safety_rows
        if bounds is None or velocity is None or matrix is None:
            bounds = self._stacked.compute(q_projected, self._bounds)
            matrix = self._linear.matrix if self._linear is not None else None
        if limited is None:
            previous = self._previous_command if self._previous_command is not None else dq
            step = self.config.max_acceleration * dt
            if velocity is None:  # safe stop: brake along the last command's direction
                velocity = previous * _braking_scale(previous, bounds, matrix, dt / self.config.brake_time, step)
            limited = bool(np.abs(velocity - previous).max() > step)
            if limited:
                velocity = np.minimum(np.maximum(velocity, previous - step), previous + step)
        assert velocity is not None  # (given with ``limited``: the kernel's filtered command)
        if matrix is not None and matrix.shape[0]:
            n = self.n_joints
            velocity = project_velocity(velocity, bounds[0, :n], bounds[1, :n],
                                        matrix, bounds[0, n:], bounds[1, n:])
        else:
            velocity = np.minimum(np.maximum(velocity, bounds[0]), bounds[1])
        if self.config.lock_torso:
            velocity[:self.robot.n_locked] = 0.0
        position = q_projected + dt * velocity
        lower = np.minimum(limits.lower, q_projected, out=self._position_lower)
        upper = np.maximum(limits.upper, q_projected, out=self._position_upper)
        np.minimum(np.maximum(position, lower, out=position), upper, out=position)
        self._previous_command = velocity
        return Command(velocity, position), limited
