"""QP constraints of the roll-out controller.

Every constraint keeps :math:`\\dot q = 0` feasible by construction (the position
bounds are computed from the configuration projected into its limits, and the linear
rows are relaxed to include 0 when the current posture already violates them), so the
only constraint that can make the QP infeasible is the closed chain (an equality). When
it does, the controller says so and softens it.

All velocities in rad/s, positions in rad, ``dt`` in s.
"""

from __future__ import annotations

import logging
import math
from typing import Any

import numpy as np

from qpdual.control.collision_cover import (
    CollisionCover,
    segment_closest_points_batch,
)
from qpdual.control.tasks import FrameState, RelativeFrameTask
from qpdual.kernels import LAYOUTS, layout_size, pack


def distances_to_velocity_bounds(lower: np.ndarray, upper: np.ndarray, dt: float, braking: float) -> None:
    r"""Turn the distances to a bound (``lower`` <= 0 <= ``upper``) into velocity bounds, in place:
    :math:`d/\Delta t`, tightened to :math:`\sqrt{2 a d}` so that the motion can stop at the
    bound with deceleration ``braking`` :math:`a` (rad/s^2; ``inf``: no braking term)."""
    if np.isfinite(braking):
        # sqrt(2 a d) computed on the distances before scaling by 1/dt
        stop_lower = -np.sqrt((-2.0 * braking) * lower)
        stop_upper = np.sqrt((2.0 * braking) * upper)
        lower /= dt
        upper /= dt
        np.maximum(lower, stop_lower, out=lower)
        np.minimum(upper, stop_upper, out=upper)
    else:
        lower /= dt
        upper /= dt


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
        distances_to_velocity_bounds(lower, upper, dt, self.braking)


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

    name = "linear_joint_constraints"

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
        distances_to_velocity_bounds(lower, upper, dt, self.braking)  # as joint limits do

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
        assert J is not None  # relative_task.update ran this tick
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
                 linear: LinearJointConstraints | None, dt: float, kernels=None):
        n = position.lower.size
        #: The compiled kernel module (:mod:`qpdual.kernels`) or ``None``.
        self.kernels = kernels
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
        self._braking_finite = bool(np.isfinite(self.two_braking))
        # Signed, flat forms (one product, no broadcasting per tick):
        # sigma (b - M q) = [-l; u] - [-M; M] q, negation being exact.
        self._signed_matrix = np.ascontiguousarray(np.vstack([-self.matrix, self.matrix]))
        self._signed_bounds = np.concatenate([-lower, upper])
        self._speed2 = np.concatenate([self.speed, self.speed])
        self._value = np.empty(2 * m)
        self._distance = np.empty(2 * m)
        self._magnitude = np.empty(2 * m)
        self._stop = np.empty(2 * m)
        self._lower_magnitude = self._magnitude[:m]
        self._upper_magnitude = self._magnitude[m:]
        self._lower, self._upper = self.bounds[0], self.bounds[1]

    def compute(self, q_projected: np.ndarray, out: np.ndarray) -> np.ndarray:
        """Write ``out[0]`` = lower, ``out[1]`` = upper bounds of ``M dq`` (shape (2, m))."""
        if self.kernels is not None:
            self.kernels.stacked_limits(self.matrix, self._lower, self._upper, self.speed,
                                        self.inv_dt, self.two_braking, q_projected,
                                        out[0], out[1])
            return out
        D, F = self._distance, self._magnitude
        np.dot(self._signed_matrix, q_projected, out=self._value)
        np.subtract(self._signed_bounds, self._value, out=D)
        np.maximum(D, 0.0, out=D)
        np.multiply(D, self.inv_dt, out=F)
        np.minimum(F, self._speed2, out=F)
        if self._braking_finite:
            np.multiply(D, self.two_braking, out=self._stop)
            np.sqrt(self._stop, out=self._stop)
            np.minimum(F, self._stop, out=F)
        np.negative(self._lower_magnitude, out=out[0])
        out[1] = self._upper_magnitude
        return out


#: Pinocchio's 1-DoF revolute joint models, which the C kernels' own kinematics handles.
REVOLUTE_JOINTS = ("JointModelRX", "JointModelRY", "JointModelRZ", "JointModelRevoluteUnaligned")


def revolute_joint_table(model) -> tuple[np.ndarray | None, str]:
    """The joint tree as the C kernels' own forward kinematics reads it (the ``"joint"``
    layout of :data:`qpdual.kernels.LAYOUTS`): per joint 1..n its constant placement in
    its parent (R row-major, t), its parent joint (0 = root) and its unit axis in its own
    frame, shape (n, 16); and ``""``. ``(None, reason)`` when the model has a joint the
    kernels do not handle (only 1-DoF revolute joints about any axis, one configuration
    entry each, in joint order, at most :data:`qpdual.kernels.MAX_N`)."""
    import pinocchio as pin

    from qpdual import kernels

    joints = model.njoints - 1
    if joints > kernels.MAX_N:
        return None, f"{joints} joints (the kernels take at most {kernels.MAX_N})"
    if model.nq != joints or model.nv != joints:
        return None, (f"nq {model.nq}, nv {model.nv} for {joints} joints (every joint must "
                      "have one configuration entry)")
    if "joint" not in kernels.LAYOUTS:
        return None, kernels.UNAVAILABLE_REASON or "the kernels export no joint layout"
    data = model.createData()
    pin.forwardKinematics(model, data, pin.neutral(model))
    rows = []
    for j in range(1, model.njoints):
        joint = model.joints[j]
        if joint.shortname() not in REVOLUTE_JOINTS or joint.idx_q != j - 1 or joint.idx_v != j - 1:
            return None, (f"joint {model.names[j]!r} is a {joint.shortname()} (the kernels take "
                          f"revolute joints: {', '.join(REVOLUTE_JOINTS)})")
        axis = np.asarray(data.joints[j].S).reshape(6)[3:]
        placement = model.jointPlacements[j]
        rows.append(kernels.pack("joint", rotation=placement.rotation,
                                 translation=placement.translation, parent=model.parents[j],
                                 axis=axis / np.linalg.norm(axis)))
    return np.array(rows).reshape(-1, kernels.layout_size("joint")), ""


def _kernel_fallback(constraint: str, reason: str) -> None:
    """Say why a constraint's C kernel is not used (its Python path runs, ~4x slower)."""
    logging.getLogger("qpdual.kernels").warning(
        "%s: the C kernel is not used, the Python path runs: %s", constraint, reason)


def _approach(obstacles: np.ndarray, index: int, n: list[float]) -> float:
    r""":math:`\max(0, n^T v_o)`: how fast obstacle row ``index`` moves toward the body along
    the pair's normal ``n`` (m/s); 0 for rows without a velocity (shape (m, 4))."""
    if obstacles.shape[1] < 7:
        return 0.0
    vx, vy, vz = obstacles[index, 4:7].tolist()
    return max(0.0, n[0] * vx + n[1] * vy + n[2] * vz)


class ObstacleClearance:
    """Velocity dampers that keep the arms' links and the held parcel clear of obstacles.

    Beyond the paper (issue 5, item 4); Faverjon & Tournassoud's velocity damper. For every
    pair (obstacle sphere :math:`(s, r_o)`, robot body) closer than the influence distance
    :math:`d_i`, with :math:`d` the distance between their surfaces, :math:`c` the body's
    point closest to :math:`s` and :math:`n = (c - s)/\\|c - s\\|`:

    .. math::

        \\dot d = n^T J_c(q)\\,\\dot q - n^T v_o
        \\;\\ge\\; \\min\\left(0,\\; -\\xi\\,\\frac{d - d_s}{\\Delta t}\\right),
        \\qquad J_c = J_v + [c - o]_\\times^T J_\\omega

    (:math:`J_v, J_\\omega` the ``LOCAL_WORLD_ALIGNED`` Jacobian of the body's joint frame at
    :math:`o`; by the envelope theorem the closest point may be held fixed on the body).
    :math:`\\xi` (dimensionless, per tick) is the fraction of the remaining clearance
    :math:`d - d_s` the robot may close in one tick, so :math:`d` approaches :math:`d_s`
    geometrically and never crosses it (to first order). The ``min(0, .)`` keeps
    :math:`\\dot q = 0` feasible: a body already inside :math:`d_s` (an obstacle that
    appeared there) may not get closer, it is not pushed out. A moving obstacle (rows
    ``[x, y, z, r, vx, vy, vz]``, velocity :math:`v_o` in m/s) adds its approach speed
    :math:`\\max(0, n^T v_o)` to the bound: the body gives way at the speed the obstacle comes
    (an obstacle moving away does not loosen the bound). Without it, a slowly drifting
    obstacle walked into a robot that had stopped in front of it (22 of 100 campaign scenes
    with obstacles appearing just ahead of the hand touched).

    Bodies: the capsules of the robot's :class:`~qpdual.control.collision_cover.CollisionCover`
    (every collision shape of the URDF, torso and hands included, each inside its capsules:
    capsules and spheres exactly, the palm pad box as a grid of capsules that bulges at most
    a few mm past it; ``cover`` overrides the one built from ``urdf``), and the held parcel,
    an exact box attached to the left hand (:meth:`set_parcel`). Obstacles are spheres (a
    box obstacle arrives as spheres covering it, see
    :func:`qpdual.sim.closed_loop.obstacle_spheres`).
    At most ``capacity`` rows (the closest pairs) per tick.
    """

    name = "obstacle_clearance"

    def __init__(self, model, urdf: str, *, capacity: int, influence: float, safety: float,
                 damping: float, left_hand_frame: int, kernels=None,
                 cover: CollisionCover | None = None):
        if not 0.0 <= safety < influence:
            raise ValueError(f"obstacle distances: expected 0 <= d_s < d_i, got {safety}, {influence}")
        self.capacity = int(capacity)
        self.influence = float(influence)
        self.safety = float(safety)
        self.damping = float(damping)
        self.left_hand_frame = left_hand_frame
        #: What the rows keep clear (every collision shape of the robot, module
        #: :mod:`qpdual.control.collision_cover`); the parcel is added by :meth:`set_parcel`.
        self.cover = cover if cover is not None else CollisionCover.from_urdf(model, urdf)
        #: The cover's capsules as (joint id, a, b, radius, name), a and b in the joint frame.
        self.capsules = [(c.joint, list(c.a), list(c.b), c.radius, c.name)
                         for c in self.cover.capsules]
        self.joints = self.cover.joints
        self._setup_culling(model)
        self.parcel_half: list[float] | None = None
        self.parcel_in_hand: np.ndarray | None = None
        self.rows_used = 0
        self._pairs: list[tuple[float, str]] | None = []
        self._setup_kernel(model, kernels)

    @property
    def pairs(self) -> list[tuple[float, str]]:
        """This tick's pairs within the influence distance: (distance m, body name),
        closest first (at most ``capacity``)."""
        if self._pairs is None:  # written by the kernel
            self._pairs = [(float(d), "parcel" if body < 0 else self.capsules[int(body)][4])
                           for d, body in self._kernel_pairs[:self.rows_used].tolist()]
        return self._pairs

    def _setup_kernel(self, model, kernels) -> None:
        """The C kernel's description of the model (``Clearance`` in ``_kernels.c``): every
        joint revolute (:func:`revolute_joint_table`), at most 64 rows; else the Python path
        runs, and :attr:`kernel_fallback` (logged) says why."""
        self._kernel_module = None
        self._kernel: Any = None
        #: Why the C kernel is not used ("" when it is, or when kernels are off).
        self.kernel_fallback = ""
        if kernels is None:
            return
        table, reason = revolute_joint_table(model)
        if table is not None and self.capacity > 64:
            reason = f"max_obstacle_rows {self.capacity} (the kernel takes at most 64)"
        if reason:
            self.kernel_fallback = reason
            _kernel_fallback(self.name, reason)
            return
        self._kernel_module = kernels
        self._joint_table = table
        self._capsule_table = self.cover.table()
        self._arm_table = np.array([[root, reach] for root, reach, _ in self._arms],
                                   dtype=float).reshape(-1, 2)
        self._entry_table = np.array([[k, joint, radius]
                                      for k, (_, _, entries) in enumerate(self._arms)
                                      for joint, radius in entries], dtype=float).reshape(-1, 3)
        self._parcel_table = np.zeros(layout_size("parcel"))
        self._kernel_pairs = np.zeros((self.capacity, 2))
        self._hand_joint = int(model.frames[self.left_hand_frame].parentJoint)
        self._kernel_rows: np.ndarray | None = None

    def set_parcel(self, size, parcel_in_left_hand) -> None:
        """The held parcel: ``size`` (3,) edge lengths (m), ``parcel_in_left_hand`` its 4x4
        pose in the left-hand frame; ``size=None`` removes it."""
        if size is None:
            self.parcel_half = self.parcel_in_hand = None
            if self._kernel_module is not None:
                self._parcel_table[LAYOUTS["parcel"]["present"][0]] = 0.0
            return
        size = np.asarray(size, dtype=float)
        T = np.asarray(parcel_in_left_hand, dtype=float)
        if size.shape != (3,) or not np.all(size > 0) or T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise ValueError("set_parcel: expected size (3,) > 0 m and a finite 4x4 pose")
        self.parcel_half = (0.5 * size).tolist()
        self.parcel_in_hand = T
        # early exit: the box lies within its half-diagonal of its centre
        self._parcel_centre_in_hand = T[:3, 3].tolist()
        self._parcel_bound = math.sqrt(sum(h * h for h in self.parcel_half)) + 1e-9
        if self._kernel_module is not None:
            pack("parcel", self._parcel_table, present=1.0, half=self.parcel_half,
                 rotation=T[:3, :3], translation=T[:3, 3], bound=self._parcel_bound)

    def _setup_culling(self, model) -> None:
        """Bounding spheres for the early exit of :meth:`pairs_in_range`, two levels.

        Per branch (an unbranched chain of joints, origin :math:`o_A` at its first joint
        A, whose parent is the root or a joint with several children: on the iCub the
        torso up to the chest, and each arm from its shoulder):
        a revolute chain keeps each joint origin at a constant distance from its parent's,
        so every capsule point lies within :math:`B_A = \\max_j (\\ell_j + \\max(|a_j|, |b_j|)
        + r_j)` of :math:`o_A` whatever q (:math:`\\ell_j` the summed link offsets from A to
        the capsule's joint). Per joint: the sphere about the joint origin covering its
        capsules. A pair is skipped when the surface distance
        bound :math:`\\|s - c\\| - B - r_o` is at least the influence distance, so the kept
        pairs are exactly those of the full check (the capsules themselves bound nothing
        finer: their distance is exact).
        """
        slack = 1e-9  # m: the bounds stay conservative under float rounding
        by_joint: dict[int, list] = {}
        for capsule in self.capsules:
            by_joint.setdefault(capsule[0], []).append(capsule)
        # (joint id, bound radius about the joint origin): only its translation is needed
        joints = [(joint, max(max(math.hypot(*c[1]), math.hypot(*c[2])) + c[3] for c in group)
                   + slack) for joint, group in by_joint.items()]
        children = [0] * model.njoints
        for j in range(1, model.njoints):
            children[model.parents[j]] += 1
        arms: dict[int, list] = {}
        for joint, group in by_joint.items():
            root, length = joint, 0.0
            while model.parents[root] != 0 and children[model.parents[root]] == 1:
                length += float(np.linalg.norm(model.jointPlacements[root].translation))
                root = model.parents[root]
            reach = max(length + max(math.hypot(*c[1]), math.hypot(*c[2])) + c[3] for c in group)
            arm = arms.setdefault(root, [0.0, []])
            arm[0] = max(arm[0], reach)
            arm[1].append(joint)
        self._arms = [(root, reach + slack, [j for j in joints if j[0] in members])
                      for root, (reach, members) in arms.items()]

    @staticmethod
    def segment_distance(a, b, s) -> tuple[float, list[float]]:
        """Distance from ``s`` to the segment [a, b] and the closest point (floats)."""
        ux, uy, uz = b[0] - a[0], b[1] - a[1], b[2] - a[2]
        length2 = ux * ux + uy * uy + uz * uz
        t = 0.0
        if length2 > 0.0:
            t = ((s[0] - a[0]) * ux + (s[1] - a[1]) * uy + (s[2] - a[2]) * uz) / length2
            t = 0.0 if t < 0.0 else (1.0 if t > 1.0 else t)
        c = [a[0] + t * ux, a[1] + t * uy, a[2] + t * uz]
        dx, dy, dz = c[0] - s[0], c[1] - s[1], c[2] - s[2]
        return math.sqrt(dx * dx + dy * dy + dz * dz), c

    def pairs_in_range(self, data, obstacles, hand_pose) -> list[tuple]:
        """Every (distance, closest point c, obstacle centre s, joint id or -1 for the parcel,
        joint origin o, body name, signed centre distance, obstacle row index) within the
        influence distance, closest first.

        Arms, then links, whose bounding sphere (:meth:`_setup_culling`) is beyond the
        influence distance of an obstacle are skipped: a far obstacle costs two sphere
        tests."""
        found = []
        placements: dict[int, Any] = {}
        origins: dict[int, Any] = {}
        oMi = data.oMi
        influence = self.influence
        parcel: list[Any] | None = None
        for index, row in enumerate(obstacles):
            s = row[:3]
            r_o = row[3]
            sx, sy, sz, r_f = row[:4].tolist()
            point = (sx, sy, sz)  # floats: numpy scalars would slow the arithmetic
            alive = None
            for root, reach, entries in self._arms:
                o = origins.get(root)
                if o is None:
                    o = origins[root] = oMi[root].translation.tolist()
                if math.dist(o, point) - reach - r_f >= influence:
                    continue  # the whole arm is out of range
                for joint, radius in entries:
                    o = origins.get(joint)
                    if o is None:
                        o = origins[joint] = oMi[joint].translation.tolist()
                    if math.dist(o, point) - radius - r_f < influence:
                        if alive is None:
                            alive = set()
                        alive.add(joint)
            if alive is not None:
                for joint, a_local, b_local, radius, name in self.capsules:
                    if joint not in alive:
                        continue
                    M = placements.get(joint)
                    if M is None:
                        M = placements[joint] = (oMi[joint].rotation.tolist(), origins[joint])
                    R, o = M
                    (R00, R01, R02), (R10, R11, R12), (R20, R21, R22) = R
                    ax, ay, az = a_local
                    bx, by, bz = b_local
                    a = [o[0] + R00 * ax + R01 * ay + R02 * az, o[1] + R10 * ax + R11 * ay + R12 * az,
                         o[2] + R20 * ax + R21 * ay + R22 * az]
                    b = [o[0] + R00 * bx + R01 * by + R02 * bz, o[1] + R10 * bx + R11 * by + R12 * bz,
                         o[2] + R20 * bx + R21 * by + R22 * bz]
                    distance, c = self.segment_distance(a, b, point)
                    d = distance - r_o - radius
                    if d < influence and distance > 0.0:
                        found.append((d, c, s, joint, o, name, distance, index))
            if self.parcel_half is not None:
                if parcel is None:
                    (h0, h1, h2, hx), (h3, h4, h5, hy), (h6, h7, h8, hz), _ = hand_pose.tolist()
                    px, py, pz = self._parcel_centre_in_hand
                    parcel = [(hx + h0 * px + h1 * py + h2 * pz, hy + h3 * px + h4 * py + h5 * pz,
                               hz + h6 * px + h7 * py + h8 * pz), None]
                if math.dist(parcel[0], point) - self._parcel_bound - r_f >= influence:
                    continue  # the whole box is out of range
                if parcel[1] is None:  # the parcel box in the root frame, float rows
                    parcel[1] = (hand_pose @ self.parcel_in_hand).tolist()
                (R00, R01, R02, cx), (R10, R11, R12, cy), (R20, R21, R22, cz), _ = parcel[1]
                half = self.parcel_half
                vx, vy, vz = sx - cx, sy - cy, sz - cz
                local = [R00 * vx + R10 * vy + R20 * vz, R01 * vx + R11 * vy + R21 * vz,
                         R02 * vx + R12 * vy + R22 * vz]  # R^T (s - centre)
                clamped = [min(max(v, -h), h) for v, h in zip(local, half)]
                inside = clamped == local
                if inside:  # centre inside the box: the nearest face, negative distance
                    gaps = [h - abs(v) for v, h in zip(local, half)]
                    axis = gaps.index(min(gaps))
                    clamped[axis] = half[axis] if local[axis] >= 0.0 else -half[axis]
                kx, ky, kz = clamped
                c = [cx + R00 * kx + R01 * ky + R02 * kz, cy + R10 * kx + R11 * ky + R12 * kz,
                     cz + R20 * kx + R21 * ky + R22 * kz]
                distance = math.dist(c, point)
                # inside, n = (c - s)/|c - s| points out through the face: -distance is
                # the signed distance and -n its gradient direction (distance < 0 flags it)
                d = (-distance if inside else distance) - r_o
                if d < influence and distance > 0.0:
                    found.append((d, c, s, -1, hand_pose[:3, 3].tolist(), "parcel",
                                  -distance if inside else distance, index))
        found.sort(key=lambda pair: pair[0])
        return found[: self.capacity]

    def fill(self, model, data, obstacles, hand_pose: np.ndarray, dt: float,
             rows: np.ndarray, lower: np.ndarray, upper: np.ndarray,
             columns: slice, q: np.ndarray | None = None) -> int:
        """Write this tick's rows (after ``computeJointJacobians`` at q); returns how many.
        Unused rows become the harmless :math:`-\\infty \\le \\dot q_0 \\le \\infty`.
        With ``q`` (the model's configuration) given and the kernels compiled, the C kernel
        computes the same rows from its own kinematics of the joint frames (tested equal)."""
        import pinocchio as pin

        if q is not None and self._kernel_module is not None:
            if self._kernel is None or self._kernel_rows is not rows:
                self._kernel = self._kernel_module.Clearance(
                    joints=self._joint_table, capsules=self._capsule_table,
                    arms=self._arm_table, entries=self._entry_table, parcel=self._parcel_table,
                    rows=rows, lower=lower, upper=upper, pairs=self._kernel_pairs,
                    influence=self.influence, safety=self.safety, damping=self.damping,
                    first_column=columns.start or 0, hand_joint=self._hand_joint)
                self._kernel_rows = rows
            self.rows_used = self._kernel.fill(q, hand_pose, obstacles, dt, self.rows_used)
            self._pairs = None
            return self.rows_used

        pairs = self.pairs_in_range(data, obstacles, hand_pose) if len(obstacles) else []
        self._pairs = [(p[0], p[5]) for p in pairs]
        count = len(pairs)
        jacobians: dict[int, Any] = {}
        for k, (d, c, s, joint, o, _, distance, index) in enumerate(pairs):
            J = jacobians.get(joint)
            if J is None:
                J = jacobians[joint] = (
                    pin.getFrameJacobian(model, data, self.left_hand_frame,
                                         pin.LOCAL_WORLD_ALIGNED) if joint < 0 else
                    pin.getJointJacobian(model, data, joint, pin.LOCAL_WORLD_ALIGNED))
            inv = 1.0 / distance  # a negative distance (inside the parcel) flips n
            n = [(c[0] - s[0]) * inv, (c[1] - s[1]) * inv, (c[2] - s[2]) * inv]
            r = [c[0] - o[0], c[1] - o[1], c[2] - o[2]]
            rxn = [r[1] * n[2] - r[2] * n[1], r[2] * n[0] - r[0] * n[2], r[0] * n[1] - r[1] * n[0]]
            row = np.dot(n + rxn, J)  # n^T J_v + (r x n)^T J_w
            rows[k] = row[columns]
            lower[k] = min(0.0, -self.damping * (d - self.safety) / dt) + _approach(obstacles, index, n)
            upper[k] = np.inf
        if count < self.rows_used:  # clear the rows of the previous tick
            rows[count:self.rows_used] = 0.0
            rows[count:self.rows_used, 0] = 1.0
            lower[count:self.rows_used] = -np.inf
            upper[count:self.rows_used] = np.inf
        self.rows_used = count
        return count

    def distance_jacobian(self, model, data, obstacle, hand_pose: np.ndarray,
                          pair_index: int = 0) -> tuple[float, np.ndarray, str]:
        """Distance (m), its gradient row :math:`n^T J_c` (nv,) and the body name of the
        ``pair_index``-th closest pair with ``obstacle`` (4,) at the current kinematics
        (after ``computeJointJacobians``); for tests and tools."""
        import pinocchio as pin

        pairs = self.pairs_in_range(data, np.asarray([obstacle], dtype=float), hand_pose)
        d, c, s, joint, o, name, distance, _ = pairs[pair_index]
        J = (pin.getFrameJacobian(model, data, self.left_hand_frame, pin.LOCAL_WORLD_ALIGNED)
             if joint < 0 else pin.getJointJacobian(model, data, joint, pin.LOCAL_WORLD_ALIGNED))
        n = (np.asarray(c) - s) / distance
        r = np.asarray(c) - np.asarray(o)
        return d, n @ J[:3] + np.cross(r, n) @ J[3:], name


def self_collision_lower_bound(d: float, safety: float, influence: float, speed: float) -> float:
    """The damper's bound (m/s) on :math:`\\dot d` of :class:`SelfCollisionAvoidance`:
    :math:`\\min(0, -\\xi\\,\\rho/(1 - \\rho))` with :math:`\\rho = (d - d_s)/(d_i - d_s)`,
    :math:`-\\infty` for :math:`d \\ge d_i` (no row)."""
    if d >= influence:
        return -math.inf
    rho = (d - safety) / (influence - safety)
    return min(0.0, -speed * rho / (1.0 - rho))


class SelfCollisionAvoidance:
    """Velocity dampers between the robot's own capsules: arm-arm, arm-torso, hand-hand,
    hand-arm, hand-torso, and the held parcel against the torso and the arms (issue 17).

    For every checked pair (:class:`~qpdual.control.collision_cover.SelfCollisionPairs`)
    of capsules :math:`([a_i, b_i], r_i)`, :math:`([a_j, b_j], r_j)` with closest segment
    points :math:`p_i, p_j`, surface distance :math:`d = \\|p_i - p_j\\| - r_i - r_j` and
    normal :math:`n = (p_i - p_j)/\\|p_i - p_j\\|`:

    .. math::

        \\dot d = n^T (J_{p_i} - J_{p_j})\\,\\dot q \\;\\ge\\;
        \\min\\left(0,\\; -\\xi\\,\\frac{\\rho}{1 - \\rho}\\right),\\qquad
        \\rho = \\frac{d - d_s}{d_i - d_s}\\quad (d < d_i),

    :math:`J_p = J_v + [p - o]_\\times^T J_\\omega` the point Jacobian on the capsule's
    joint frame (origin :math:`o`, ``LOCAL_WORLD_ALIGNED``; the closest points may be held
    fixed on the bodies, envelope theorem). Near the safety distance :math:`d_s` this is
    the classic damper :math:`\\dot d \\ge -\\xi (d - d_s)/(d_i - d_s)`: the distance
    decays at most exponentially toward :math:`d_s` (time constant
    :math:`(d_i - d_s)/\\xi`) and never crosses it. Toward the influence distance
    :math:`d_i` the bound goes continuously to :math:`-\\infty`, so a row entering or
    leaving the active set changes nothing (no chatter, issue 17 item 2). The ``min(0, .)``
    keeps :math:`\\dot q = 0` feasible: a pair already inside :math:`d_s` may not get
    closer. :math:`\\xi` (m/s) is ``speed``.

    Nearly parallel segments (two palm pads facing) have many closest point pairs, and
    :math:`d` has a kink there: turning one way brings one end closer, turning the other
    way the other end, while the row of one closest pair sees a zero rate. So each end
    point of either segment whose distance to the other segment is within
    :data:`END_TOLERANCE` of :math:`d` (and that is not the closest point itself) adds its
    own row, the point-to-segment distance: :math:`d = \\min` of these distances, and the
    rows of all the nearly active ones bound its rate on either side of the kink.

    Every capsule pair gives its own row, at most ``capacity`` rows, closest first (one row
    per shape pair, its closest capsules, is not enough: two parallel palm pads, each a
    grid of capsules, then trade the closest pair tick after tick and creep inside
    :math:`d_s`, the other capsules closing while one is held).

    Culling: every capsule's centre :math:`m` and half length :math:`h` are fixed on its
    joint, so :math:`d \\ge \\|m_i - m_j\\| - h_i - h_j - r_i - r_j`: one vectorised pass over
    all checked pairs per tick, the exact segment distance only for pairs whose bound is
    below :math:`d_i`.

    The held parcel (:meth:`set_parcel`) is covered by capsules
    (:func:`~qpdual.control.collision_cover.box_capsules`) fixed on the left hand's joint;
    it counts as part of both hands: no pair with either hand nor with the two forearm
    links that end in a hand (the wrists lie against the parcel's sides by the grasp
    itself, inside its cover), so holding it never pushes one arm away from the other;
    it is checked against the torso and both arms' elbows, upper arms and shoulders.
    """

    name = "self_collision"
    #: (m) An end point this much farther than the closest points still adds a row.
    END_TOLERANCE = 0.002
    #: The damper's bound ``(d, d_s, d_i, xi) -> m/s`` of the Python path (the C kernel
    #: writes the same); an instance may set another one to study activations.
    lower_bound = staticmethod(self_collision_lower_bound)

    def __init__(self, model, cover: CollisionCover, pairs, *, capacity: int, influence: float,
                 safety: float, speed: float, left_hand_frame: int, kernels=None):
        if not 0.0 <= safety < influence:
            raise ValueError(f"self-collision distances: expected 0 <= d_s < d_i, got {safety}, {influence}")
        if not (math.isfinite(speed) and speed > 0.0):
            raise ValueError(f"self-collision speed: expected > 0 m/s, got {speed}")
        self.capacity = int(capacity)
        self.influence = float(influence)
        self.safety = float(safety)
        self.speed = float(speed)
        self.cover = cover
        self.pair_set = pairs
        self.model = model
        frame = model.frames[left_hand_frame]
        self._hand_joint = int(frame.parentJoint)
        self._hand_in_joint = frame.placement.homogeneous.copy()
        self._robot = self._capsule_arrays([(c.joint, c.a, c.b, c.radius, c.name, c.shape)
                                            for c in cover.capsules])
        hands = {c.joint for c, b in zip(cover.capsules, pairs.branches) if b.startswith("hand:")}
        #: The joints holding the parcel: both hands and their two forearm links (the
        #: wrists touch the parcel's sides by the grasp itself).
        self._holding_joints = hands | {model.parents[j] for j in hands} | {
            model.parents[model.parents[j]] for j in hands}
        self._robot_pairs = np.array(pairs.pairs, dtype=int).reshape(-1, 2)
        self._parcel_capsules: list = []
        self._setup_kernel(model, kernels)
        self._set_tables(self._robot_pairs, self._robot)
        self.rows_used = 0
        self._labels: list[str] | None = []
        self._pairs: list[tuple[float, str]] | None = []

    def _setup_kernel(self, model, kernels) -> None:
        """The C kernel's description of the model (``SelfCollision`` in ``_kernels.c``):
        every joint revolute (:func:`revolute_joint_table`); else the Python path runs, and
        :attr:`kernel_fallback` (logged) says why."""
        self._kernel_module = None
        self._kernel: Any = None
        #: Why the C kernel is not used ("" when it is, or when kernels are off).
        self.kernel_fallback = ""
        if kernels is None:
            return
        table, reason = revolute_joint_table(model)
        if reason:
            self.kernel_fallback = reason
            _kernel_fallback(self.name, reason)
            return
        self._kernel_module = kernels
        self._joint_table = table
        self._kernel_out = np.zeros((self.capacity, 3))
        self._kernel_rows: np.ndarray | None = None

    @staticmethod
    def _capsule_arrays(capsules) -> dict:
        joints = np.array([c[0] for c in capsules], dtype=int)
        a = np.array([c[1] for c in capsules], dtype=float).reshape(-1, 3)
        b = np.array([c[2] for c in capsules], dtype=float).reshape(-1, 3)
        return {"joint": joints, "a": a, "b": b, "radius": np.array([c[3] for c in capsules]),
                "name": [c[4] for c in capsules], "shape": [c[5] for c in capsules],
                "mid": 0.5 * (a + b), "half": 0.5 * np.linalg.norm(b - a, axis=1)}

    def _set_tables(self, pair_index: np.ndarray, capsules: dict) -> None:
        self._caps = capsules
        self._pi, self._pj = pair_index[:, 0].copy(), pair_index[:, 1].copy()
        self._slack = (capsules["half"][self._pi] + capsules["half"][self._pj]
                       + capsules["radius"][self._pi] + capsules["radius"][self._pj])
        self._joints = sorted(set(capsules["joint"].tolist()))
        self._rotations = np.zeros((self.model.njoints, 3, 3))
        self._origins = np.zeros((self.model.njoints, 3))
        shape_pairs: dict[tuple[str, str], int] = {}
        self._shape_pair = [shape_pairs.setdefault(
            (capsules["shape"][i], capsules["shape"][j]), len(shape_pairs))
            for i, j in pair_index.tolist()]
        capsules["radius_list"] = capsules["radius"].tolist()
        capsules["joint_list"] = capsules["joint"].tolist()
        self._kernel = None  # rebuilt on the new tables at the next fill
        self._capsule_table = np.column_stack([capsules["joint"].astype(float), capsules["a"],
                                               capsules["b"], capsules["radius"]])
        self._pair_table = np.column_stack([self._pi, self._pj]).astype(float).reshape(-1, 2)
        capsules["points"] = np.stack([capsules["a"], capsules["b"], capsules["mid"]], axis=1)

    def set_parcel(self, size, parcel_in_left_hand) -> None:
        """The held parcel: ``size`` (3,) edge lengths (m), ``parcel_in_left_hand`` its 4x4
        pose in the left-hand frame; ``size=None`` removes it."""
        from qpdual.control.collision_cover import box_capsules

        if size is None:
            self._set_tables(self._robot_pairs, self._robot)
            return
        size = np.asarray(size, dtype=float)
        T = np.asarray(parcel_in_left_hand, dtype=float)
        if size.shape != (3,) or not np.all(size > 0) or T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise ValueError("set_parcel: expected size (3,) > 0 m and a finite 4x4 pose")
        segments, radius, _ = box_capsules(0.5 * size)
        M = self._hand_in_joint @ T  # parcel in the hand joint's frame
        R, t = M[:3, :3], M[:3, 3]
        robot = self._robot
        n = len(robot["joint"])
        parcel = [(self._hand_joint, R @ a + t, R @ b + t, radius, f"parcel[{k}]", "parcel")
                  for k, (a, b) in enumerate(segments)]
        rows = [(robot["joint"][k], robot["a"][k], robot["b"][k], robot["radius"][k],
                 robot["name"][k], robot["shape"][k]) for k in range(n)]
        capsules = self._capsule_arrays(rows + parcel)
        extra = [(k, n + p) for p in range(len(parcel)) for k in range(n)
                 if int(robot["joint"][k]) not in self._holding_joints]
        self._set_tables(np.vstack([self._robot_pairs, np.array(extra, dtype=int).reshape(-1, 2)]),
                         capsules)

    @property
    def pairs(self) -> list[tuple[float, str]]:
        """This tick's rows: (distance m, ``"shape_a|shape_b"``), closest first."""
        if self._pairs is None:  # written by the kernel
            shapes = self._caps["shape"]
            self._pairs = [(d, f"{shapes[int(i)]}|{shapes[int(j)]}")
                           for d, i, j in self._kernel_out[:self.rows_used].tolist()]
        return self._pairs

    @property
    def labels(self) -> list[str]:
        """The pair named by each row in use (``"self_collision:shape_a|shape_b"``)."""
        if self._labels is None:
            self._labels = [f"{self.name}:{name}" for _, name in self.pairs]
        return self._labels

    @property
    def capsule_names(self) -> list[str]:
        """Every capsule (the cover's, then the parcel's) by index."""
        return list(self._caps["name"])

    def capsule_in_world(self, data, index: int) -> tuple[np.ndarray, np.ndarray, float, str]:
        """Capsule ``index``'s end points (m, root frame) at the kinematics of ``data``, its
        radius (m) and shape name; for tests and tools."""
        caps = self._caps
        M = data.oMi[int(caps["joint"][index])]
        return (M.act(caps["a"][index]), M.act(caps["b"][index]), float(caps["radius"][index]),
                caps["shape"][index])

    def pairs_in_range(self, data) -> list[tuple]:
        """Every row candidate within the influence distance, closest first (at most
        ``capacity``): (d, capsule i, capsule j, p_i, p_j, |p_i - p_j|), the points in the
        root frame (the closest points of the two segments, or an end point and its
        closest point on the other segment)."""
        oMi = data.oMi
        R, o = self._rotations, self._origins
        for j in self._joints:
            M = oMi[j]
            R[j] = M.rotation
            o[j] = M.translation
        caps = self._caps
        joint = caps["joint"]
        # [a; b; m] of every capsule in the root frame: P R^T + o, one product
        points = np.matmul(caps["points"], R[joint].transpose(0, 2, 1))
        points += o[joint][:, None, :]
        mid = points[:, 2]
        gap = mid[self._pi] - mid[self._pj]
        bound = np.sqrt(np.einsum("ki,ki->k", gap, gap)) - self._slack
        near = np.flatnonzero(bound < self.influence)
        if near.size == 0:
            return []
        pi, pj = self._pi[near], self._pj[near]
        distance, p_all, q_all = segment_closest_points_batch(points[pi, 0], points[pi, 1],
                                                              points[pj, 0], points[pj, 1])
        d_all = distance - caps["radius"][pi] - caps["radius"][pj]
        keep = np.flatnonzero((d_all < self.influence) & (distance > 0.0))
        if keep.size == 0:
            return []
        order = keep[np.argsort(d_all[keep], kind="stable")]
        found = [(d, i, j, p, q, e) for d, i, j, p, q, e in zip(
            d_all[order].tolist(), pi[order].tolist(), pj[order].tolist(),
            p_all[order].tolist(), q_all[order].tolist(), distance[order].tolist())]
        # The end points as well, when (nearly) as close (class docstring). An end point is
        # no closer than its pair, so only pairs up to the capacity-th closest can add one
        # that makes the cut.
        ends = self.END_TOLERANCE
        last = found[self.capacity - 1][0] if len(found) >= self.capacity else math.inf
        top = order[: int(np.searchsorted(d_all[order], last, side="right"))]
        ti, tj = pi[top], pj[top]
        # 4 queries per pair: a_i, b_i against segment j, a_j, b_j against segment i
        ends_points = np.concatenate([points[ti, 0], points[ti, 1], points[tj, 0], points[tj, 1]])
        seg0 = np.concatenate([points[tj, 0], points[tj, 0], points[ti, 0], points[ti, 0]])
        seg1 = np.concatenate([points[tj, 1], points[tj, 1], points[ti, 1], points[ti, 1]])
        e_all, _, other_all = segment_closest_points_batch(ends_points, ends_points, seg0, seg1)
        m = top.size
        base = np.tile(distance[top], 4)
        own = np.concatenate([p_all[top], p_all[top], q_all[top], q_all[top]])
        moved = ends_points - own
        add = np.flatnonzero((e_all - base < ends) & (e_all > 0.0)
                             & (np.einsum("ki,ki->k", moved, moved) > ends * ends))
        if add.size:
            r_pair = np.tile(caps["radius"][ti] + caps["radius"][tj], 4)
            for k, e, point, other in zip(add.tolist(), e_all[add].tolist(),
                                          ends_points[add].tolist(), other_all[add].tolist()):
                i, j = int(ti[k % m]), int(tj[k % m])
                d = e - float(r_pair[k])
                found.append((d, i, j, point, other, e) if k < 2 * m else (d, i, j, other, point, e))
            found.sort(key=lambda pair: pair[0])
        return found[: self.capacity]

    def _row(self, model, data, i: int, j: int, p, q, distance: float, jacobians: dict) -> np.ndarray:
        """:math:`n^T (J_{p_i} - J_{p_j})` (nv,)."""
        import pinocchio as pin

        inv = 1.0 / distance
        n = [(p[0] - q[0]) * inv, (p[1] - q[1]) * inv, (p[2] - q[2]) * inv]
        row: np.ndarray | None = None
        joints = self._caps["joint_list"]
        for k, point in ((i, p), (j, q)):
            joint = joints[k]
            J = jacobians.get(joint)
            if J is None:
                J = jacobians[joint] = (
                    pin.getJointJacobian(model, data, joint, pin.LOCAL_WORLD_ALIGNED),
                    self._origins[joint].tolist())
            J, o = J
            r = [point[0] - o[0], point[1] - o[1], point[2] - o[2]]
            rxn = [r[1] * n[2] - r[2] * n[1], r[2] * n[0] - r[0] * n[2], r[0] * n[1] - r[1] * n[0]]
            term = np.dot(n + rxn, J)
            row = term if row is None else row - term
        assert row is not None  # two points, two terms
        return row

    def fill(self, model, data, dt: float, rows: np.ndarray, lower: np.ndarray,
             upper: np.ndarray, columns: slice, q: np.ndarray | None = None) -> int:
        """Write this tick's rows (after ``computeJointJacobians`` at q); returns how many.
        Unused rows become the harmless :math:`-\\infty \\le \\dot q_0 \\le \\infty`.
        With ``q`` (the model's configuration) given and the kernels compiled, the C kernel
        computes the same rows from its own kinematics of the joint frames (tested equal)."""
        if q is not None and self._kernel_module is not None:
            if self._kernel is None or self._kernel_rows is not rows:
                self._kernel = self._kernel_module.SelfCollision(
                    joints=self._joint_table, capsules=self._capsule_table,
                    pairs=self._pair_table, rows=rows, lower=lower, upper=upper,
                    out=self._kernel_out, influence=self.influence, safety=self.safety,
                    speed=self.speed, end_tolerance=self.END_TOLERANCE,
                    first_column=columns.start or 0)
                self._kernel_rows = rows
            self.rows_used = self._kernel.fill(q, self.rows_used)
            self._pairs = self._labels = None
            return self.rows_used
        pairs = self.pairs_in_range(data)
        shapes = self._caps["shape"]
        self._pairs = [(d, f"{shapes[i]}|{shapes[j]}") for d, i, j, *_ in pairs]
        self._labels = [f"{self.name}:{name}" for _, name in self._pairs]
        jacobians: dict = {}
        count = len(pairs)
        for k, (d, i, j, p, q, distance) in enumerate(pairs):
            rows[k] = self._row(model, data, i, j, p, q, distance, jacobians)[columns]
            lower[k] = self.lower_bound(d, self.safety, self.influence, self.speed)
            upper[k] = np.inf
        if count < self.rows_used:
            rows[count:self.rows_used] = 0.0
            rows[count:self.rows_used, 0] = 1.0
            lower[count:self.rows_used] = -np.inf
            upper[count:self.rows_used] = np.inf
        self.rows_used = count
        return count

    def distance_jacobian(self, model, data, pair_index: int = 0) -> tuple[float, np.ndarray, str]:
        """Distance (m), its gradient row (nv,) and the ``"shape|shape"`` name of the
        ``pair_index``-th closest pair at the current kinematics (after
        ``computeJointJacobians``); for tests and tools."""
        d, i, j, p, q, distance = self.pairs_in_range(data)[pair_index]
        row = self._row(model, data, i, j, p, q, distance, {})
        return d, row, f"{self._caps['shape'][i]}|{self._caps['shape'][j]}"

    def distance_of(self, data, name: str) -> float:
        """Surface distance (m) of the shape pair ``"shape_a|shape_b"`` at the current
        kinematics (inf when beyond the influence distance); for tests and tools."""
        for d, i, j, *_ in self.pairs_in_range_all(data):
            if f"{self._caps['shape'][i]}|{self._caps['shape'][j]}" == name:
                return d
        return math.inf

    def pairs_in_range_all(self, data) -> list[tuple]:
        capacity = self.capacity
        self.capacity = 10 ** 9
        try:
            return self.pairs_in_range(data)
        finally:
            self.capacity = capacity
