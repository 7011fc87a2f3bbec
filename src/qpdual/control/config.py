"""Configuration and per-tick references shared by the controller and its backends."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, get_args

import numpy as np

from qpdual import kernels as kernel_modules

#: Backends: ``"pinocchio"`` (a: Pinocchio + a QP solver) or ``"placo"`` (b: PlaCo).
BackendName = Literal["pinocchio", "placo"]
#: How the closed chain of the two hands enters the QP.
ClosedChainMode = Literal["hard", "soft", "off"]
#: Which implementation runs the per-tick arithmetic.
KernelChoice = Literal["auto", "c", "python"]

#: Fields by validation rule (see :meth:`ControllerConfig._check_types`).
_POSITIVE = ("dt", "hand_position_weight", "hand_gain", "closed_chain_gain",
             "closed_chain_weight", "damping", "max_acceleration", "obstacle_influence_distance",
             "obstacle_damping", "tracking_tolerance", "tracking_tolerance_rotation",
             "brake_time", "self_collision_influence_distance", "self_collision_speed")
_NON_NEGATIVE = ("hand_orientation_weight", "posture_weight", "posture_gain",
                 "position_limit_margin", "obstacle_safety_distance", "self_collision_safety_distance")
_OPTIONAL_POSITIVE = ("closed_chain_position_weight", "closed_chain_rotation_weight")
_BOOLEANS = ("lock_torso", "direct", "relative_task", "linear_constraints", "self_collision")
_CHOICES = {"backend": BackendName, "closed_chain": ClosedChainMode, "kernels": KernelChoice}


def default_solver(kernels: str = "auto", direct: bool = True) -> str:
    """The QP solver of ``solver=None`` (backend "pinocchio"): ``"goldfarb_idnani"`` when
    ``kernels`` (:attr:`ControllerConfig.kernels`, ``"auto"`` deferring to
    ``QPDUAL_KERNELS``: :func:`qpdual.kernels.resolve`) picks the compiled kernels and the
    solver is called ``direct``, else ``"daqp"`` (the readable path)."""
    try:
        module = kernel_modules.resolve(kernels)
    except (RuntimeError, ValueError):  # the backend raises the kernels' own error
        return "daqp"
    return "goldfarb_idnani" if module is not None and direct else "daqp"


def _is_number(value) -> bool:
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(
        value, (bool, np.bool_))


def _expected_number(name: str, value, what: str) -> ValueError:
    return ValueError(f"config.{name}: expected a number {what}, got {value!r} "
                      f"({type(value).__name__})")


@dataclass(frozen=True)
class ControllerConfig:
    """Every tunable of the roll-out controller, with its unit.

    All fields are keyword arguments with the defaults below; a wrong type or value is a
    ``ValueError`` naming the field (``config.<name>: expected ...``). Weights are
    relative ([cost] per squared residual unit): only their ratios matter.

    Timing
        dt : float, s, default 0.01
            Control period: the 100 Hz of the bundled tasks and the simulation. The QP
            integrates the joint position limits over it and the anti-jump filter scales
            with it. A controller stepped at another rate must be built with that rate:
            ``step`` is called every ``dt`` (the first tick uses ``dt``, later ones the
            measured ``t - t_prev``).
        brake_time : float, s, default 0.1
            Time to brake to rest on a safe stop.
        max_acceleration : float, rad/s^2, default 200
            Largest change of the velocity command per second (the anti-jump filter).

    Backend and solver
        backend : ``"pinocchio"`` | ``"placo"``, default ``"pinocchio"``
            (a) Pinocchio kinematics + a QP solver, or (b) the same problem in PlaCo,
            solved by PlaCo's own QP solver (no obstacle clearance, see
            :mod:`qpdual.control.backends.placo_backend`). An option backend "placo"
            cannot honour (``solver``, ``solver_settings``, ``direct=False``,
            ``obstacle_clearance``, ``max_obstacle_rows > 0``) is a ``ValueError``
            naming it, never ignored.
        solver : str or None, default None
            QP solver name for backend "pinocchio" (``qpdual.control.qp.SOLVERS``);
            ``None``: :func:`default_solver`, ``"goldfarb_idnani"`` (the compiled kernels'
            dense solver) when ``kernels`` picks the C kernels and ``direct`` is on, else
            ``"daqp"`` (backend "placo" takes no solver: stays ``None``). An explicit
            ``"goldfarb_idnani"`` needs the kernels compiled, whatever ``kernels`` says.
        solver_settings : dict or None, default None
            Override of the solver's settings (default
            ``qpdual.control.qp.SOLVER_SETTINGS``; backend "pinocchio" only).
        direct : bool, default True
            Call the solver directly on the preallocated buffers (``"goldfarb_idnani"``,
            which has no other path, and ``"daqp"``), else through qpsolvers.
        kernels : ``"auto"`` | ``"c"`` | ``"python"``, default ``"auto"``
            Per-tick arithmetic: the compiled C kernels when installed, required, or the
            pure-Python specification. Both give the same commands (tested to 1e-12).
            ``"auto"`` defers to the environment variable ``QPDUAL_KERNELS`` (same values;
            :func:`qpdual.kernels.resolve`, the one switch every kernel user goes through).

    Robot
        lock_torso : bool, default False
            Lock the robot description's ``locked_joints`` (the iCub's three torso joints:
            14 controlled DoF, the arms only).
        linear_constraints : bool, default True
            Enforce the description's extra linear joint rows (the iCub's shoulder and
            elbow constraints); a robot without rows has none.
        position_limit_margin : float, rad, default 0.0349 (2 deg)
            Margin by which the QP's and the safety filter's joint position limits (and
            the bounds of the linear rows, on the row value) are shrunk inside the URDF/DH
            limits: the joints overshoot a position reference by up to ~0.5 deg. A
            configuration already inside the margin may stay or move back, never further
            out (no jump).
        rest_posture : tuple of floats (rad), one per joint, or None, default None
            Rest posture of the posture task; ``None``: the robot description's nominal pose.

    Hand tasks (eq:merge's hand twists tracked with pose feedback)
        hand_position_weight : float, [cost]/[(m/s)^2], default 1
        hand_orientation_weight : float, [cost]/[(rad/s)^2], default 0.1
        hand_gain : float, 1/s, default 50
            Pose-feedback gain K: the hand velocity asked is the skill twist plus
            ``-K e``.
        max_feedback_speed : float, m/s, default 0.2
            Saturation of the feedback term ``||K e_pos||`` (the rotational part is
            scaled by the same factor): a far or unreachable target asks a bounded hand
            speed. ``float("inf")``: no saturation.

    Closed chain (the parcel held between the palms)
        closed_chain : ``"hard"`` | ``"soft"`` | ``"off"``, default ``"hard"``
            An equality, a weighted task, or nothing.
        closed_chain_gain : float, 1/s, default 50
            Pose-feedback gain of the closed chain.
        closed_chain_weight : float, default 1000
            Weight of the softened closed chain, setting both of the next two when they
            are ``None`` (the single weight of earlier versions).
        closed_chain_position_weight : float or None, [cost]/[(m/s)^2], default None
            Weight of the three relative-position rows when softened.
        closed_chain_rotation_weight : float or None, [cost]/[(rad/s)^2], default None
            Weight of the three relative-rotation rows when softened.
        relative_task : bool, default False
            Add the 6-D relative frame task as a soft task (the pink/mink comparison
            task set).

    Regularisation
        posture_weight : float, [cost]/[(rad/s)^2], default 1e-4
        posture_gain : float, 1/s, default 1
        damping : float, [cost]/[(rad/s)^2], default 1e-3
            > 0: a strictly convex QP, bounded near singularities.

    Obstacles (the spheres of ``sensors["obstacles"]``, see
    :class:`~qpdual.control.controller.DualArmController`)
        obstacle_clearance : bool or None, default None
            Keep the arms' links and the held parcel clear of the obstacles (velocity
            dampers, :class:`~qpdual.control.constraints.ObstacleClearance`; backend
            "pinocchio" only). ``None``: on for "pinocchio", off for "placo" (``True``
            there is an error).
        obstacle_influence_distance : float, m, default 0.08
            Influence distance d_i: pairs farther apart add no row.
        obstacle_safety_distance : float, m, default 0.01
            Safety distance d_s the surfaces keep (below d_i).
        obstacle_damping : float, dimensionless, default 0.1
            Damper xi: the fraction of the clearance d - d_s closable per tick.
        max_obstacle_rows : int or None, default None
            Rows reserved for the closest obstacle-body pairs; ``None``: 8 with obstacle
            clearance, 0 without (backend "placo" takes only 0).

    Self-collision (the robot's own links, beyond the paper; issue 17)
        self_collision : bool, default False
            Keep the robot clear of itself: velocity dampers between capsules of different
            branches (left arm, right arm, torso/chest, hands) and the held parcel against
            the torso and the arms (:class:`~qpdual.control.constraints.SelfCollisionAvoidance`;
            backend "pinocchio" only, ``True`` with backend "placo" is an error). Opt-in.
        self_collision_influence_distance : float, m, default 0.06
            Influence distance d_i: pairs farther apart add no row; the rows' bound goes
            continuously to -inf as d -> d_i (no chatter).
        self_collision_safety_distance : float, m, default 0.01
            Safety distance d_s the robot's own surfaces keep (below d_i).
        self_collision_speed : float, m/s, default 0.25
            Damper speed xi: near d_s a pair closes at most at xi (d - d_s)/(d_i - d_s).
        max_self_collision_rows : int, default 16
            Rows reserved for the closest self-collision capsule pairs.

    Status
        tracking_tolerance : float, m, default 5e-3
        tracking_tolerance_rotation : float, rad, default 0.05
            Hand errors above which the status reports TRACKING_DEGRADED.
    """

    dt: float = 0.01
    lock_torso: bool = False
    backend: BackendName = "pinocchio"
    solver: str | None = None
    solver_settings: dict | None = None
    direct: bool = True
    kernels: KernelChoice = "auto"
    hand_position_weight: float = 1.0
    hand_orientation_weight: float = 0.1
    hand_gain: float = 50.0
    max_feedback_speed: float = 0.2
    closed_chain: ClosedChainMode = "hard"
    closed_chain_gain: float = 50.0
    closed_chain_weight: float = 1e3
    posture_weight: float = 1e-4
    posture_gain: float = 1.0
    damping: float = 1e-3
    relative_task: bool = False
    linear_constraints: bool = True
    position_limit_margin: float = 0.0349
    max_acceleration: float = 200.0
    obstacle_clearance: bool | None = None
    obstacle_influence_distance: float = 0.08
    obstacle_safety_distance: float = 0.01
    obstacle_damping: float = 0.1
    max_obstacle_rows: int | None = None
    self_collision: bool = False
    self_collision_influence_distance: float = 0.06
    self_collision_safety_distance: float = 0.01
    self_collision_speed: float = 0.25
    max_self_collision_rows: int = 16
    tracking_tolerance: float = 5e-3
    tracking_tolerance_rotation: float = 0.05
    brake_time: float = 0.1
    rest_posture: tuple[float, ...] | None = None
    closed_chain_position_weight: float | None = None
    closed_chain_rotation_weight: float | None = None

    def __post_init__(self) -> None:
        self._check_types()
        self._resolve_backend_options()
        if self.obstacle_safety_distance >= self.obstacle_influence_distance:
            raise ValueError("config.obstacle_safety_distance: must be below "
                             "config.obstacle_influence_distance")
        if not self.self_collision_safety_distance < self.self_collision_influence_distance:
            raise ValueError("config.self_collision_safety_distance: expected below "
                             "config.self_collision_influence_distance, got "
                             f"{self.self_collision_safety_distance!r}")
        rows = self.max_self_collision_rows
        if isinstance(rows, bool) or not isinstance(rows, (int, np.integer)) or rows < 1:
            raise ValueError(f"config.max_self_collision_rows: expected an integer >= 1, got {rows!r}")

    @property
    def closed_chain_weights(self) -> tuple[float, float]:
        """(position, rotation) weights of the softened closed chain: the per-part
        fields, or ``closed_chain_weight`` for a part left ``None``."""
        position, rotation = self.closed_chain_position_weight, self.closed_chain_rotation_weight
        return (float(self.closed_chain_weight if position is None else position),
                float(self.closed_chain_weight if rotation is None else rotation))

    def _check_types(self) -> None:
        """Every field against its type and range; the error names the field."""
        for name in _POSITIVE:
            value = getattr(self, name)
            if not _is_number(value):
                raise _expected_number(name, value, "(finite, > 0)")
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"config.{name}: expected a finite value > 0, got {value!r}")
        for name in _NON_NEGATIVE:
            value = getattr(self, name)
            if not _is_number(value):
                raise _expected_number(name, value, "(finite, >= 0)")
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"config.{name}: expected a finite value >= 0, got {value!r}")
        for name in _OPTIONAL_POSITIVE:
            value = getattr(self, name)
            if value is None:
                continue
            if not _is_number(value):
                raise _expected_number(name, value, "(finite, > 0) or None")
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"config.{name}: expected a finite value > 0, got {value!r}")
        speed = self.max_feedback_speed
        if not _is_number(speed):
            raise _expected_number("max_feedback_speed", speed, "(> 0, inf allowed)")
        if not speed > 0:  # NaN fails too
            raise ValueError(f"config.max_feedback_speed: expected a value > 0 (m/s, inf "
                             f"allowed), got {speed!r}")
        for name in _BOOLEANS:
            value = getattr(self, name)
            if not isinstance(value, (bool, np.bool_)):
                raise ValueError(f"config.{name}: expected True or False, got {value!r} "
                                 f"({type(value).__name__})")
        if self.obstacle_clearance is not None and not isinstance(
                self.obstacle_clearance, (bool, np.bool_)):
            raise ValueError(f"config.obstacle_clearance: expected True, False or None, got "
                             f"{self.obstacle_clearance!r}")
        for name, choice in _CHOICES.items():
            allowed = get_args(choice)
            if getattr(self, name) not in allowed:
                raise ValueError(f"config.{name}: expected one of "
                                 f"{', '.join(map(repr, allowed))}, got {getattr(self, name)!r}")
        if self.solver is not None and not isinstance(self.solver, str):
            raise ValueError(f"config.solver: expected a solver name (str) or None, got "
                             f"{self.solver!r}")
        if self.solver_settings is not None and not isinstance(self.solver_settings, dict):
            raise ValueError(f"config.solver_settings: expected a dict or None, got "
                             f"{self.solver_settings!r}")
        rest = self.rest_posture
        if rest is not None:
            if isinstance(rest, (str, bytes)) or not hasattr(rest, "__len__"):
                raise ValueError(f"config.rest_posture: expected one value per joint (rad), "
                                 f"got {rest!r}")
            if not all(_is_number(v) and np.isfinite(v) for v in rest):
                raise ValueError("config.rest_posture: expected finite numbers (rad)")
            # the count (one per joint of the robot) is checked by the backend

    def _resolve_backend_options(self) -> None:
        """Fill the backend-dependent defaults (``None``) and refuse what the backend
        cannot honour, naming the option and ``backend``."""
        if self.backend not in ("pinocchio", "placo"):
            raise ValueError(
                f"config.backend: expected 'pinocchio' or 'placo', got {self.backend!r}")
        pinocchio = self.backend == "pinocchio"
        if self.obstacle_clearance is None:
            object.__setattr__(self, "obstacle_clearance", pinocchio)
        if self.max_obstacle_rows is None:
            object.__setattr__(self, "max_obstacle_rows", 8 if self.obstacle_clearance else 0)
        rows = self.max_obstacle_rows
        if isinstance(rows, bool) or not isinstance(rows, (int, np.integer)) or rows < 0:
            raise ValueError(f"config.max_obstacle_rows: expected an integer >= 0, got {rows!r}")
        if pinocchio:
            if self.solver is None:
                object.__setattr__(self, "solver", default_solver(self.kernels, self.direct))
            if self.obstacle_clearance and rows == 0:
                raise ValueError("config.max_obstacle_rows: expected > 0 with "
                                 "config.obstacle_clearance on (or obstacle_clearance=False)")
            return
        refused = [(name, value) for name, value, honoured in (
            ("solver", self.solver, self.solver is None),
            ("solver_settings", self.solver_settings, self.solver_settings is None),
            ("direct", self.direct, self.direct is True),
            ("obstacle_clearance", self.obstacle_clearance, not self.obstacle_clearance),
            ("max_obstacle_rows", rows, rows == 0),
            # PlaCo's AvoidSelfCollisionsConstraint checks the URDF's meshes through
            # hpp-fcl with a hard margin: not this cover, no parcel, no smooth activation
            ("self_collision", self.self_collision, not self.self_collision)) if not honoured]
        if refused:
            name, value = refused[0]
            raise ValueError(
                f"config.{name}: config.backend 'placo' cannot honour {name}={value!r} "
                "(it solves with PlaCo's own QP solver and keeps no obstacle clearance nor "
                "self-collision rows); "
                f"use backend 'pinocchio' or leave {name} at its default")


#: Layout of :attr:`HandReferences.data` (54,): per block (left, right, relative) the
#: position (3), the rotation (9, row-major) and the twist (6).
_REFERENCE_FIELDS = {
    f"{side}_{name}": (base + offset, shape)
    for side, base in (("left", 0), ("right", 18), ("relative", 36))
    for name, offset, shape in (("position", 0, (3,)), ("rotation", 3, (3, 3)),
                                ("velocity", 12, (6,)))
}


class HandReferences:
    """What the QP tracks this tick (all in the root frame unless stated).

    ``*_position`` (3,) m and ``*_rotation`` (3x3): the hands' reference poses;
    ``*_velocity`` (6,): the hands' eq:merge twists (linear first). ``relative_position``
    and ``relative_rotation``: the right hand's reference pose in the left-hand frame,
    ``relative_velocity`` (6,) its rate in the left-hand frame.

    All nine live in one flat buffer :attr:`data` (54,), updated in place every tick
    (the C kernels write it directly); each attribute is a view into it (a plain
    attribute read), and assigning one copies the values in (shape-checked).
    """

    data: np.ndarray
    # Views into :attr:`data`, set in __init__ (declared here for type checkers; no class
    # attribute is created).
    left_position: np.ndarray
    left_rotation: np.ndarray
    left_velocity: np.ndarray
    right_position: np.ndarray
    right_rotation: np.ndarray
    right_velocity: np.ndarray
    relative_position: np.ndarray
    relative_rotation: np.ndarray
    relative_velocity: np.ndarray

    def __init__(self, **values) -> None:
        data = np.zeros(54)
        object.__setattr__(self, "data", data)
        for name, (start, shape) in _REFERENCE_FIELDS.items():
            view = data[start:start + int(np.prod(shape))].reshape(shape)
            if len(shape) == 2:
                view[:] = np.eye(3)
            object.__setattr__(self, name, view)
        for name, value in values.items():
            if name not in _REFERENCE_FIELDS:
                raise TypeError(f"HandReferences: unknown field {name!r}")
            setattr(self, name, value)

    def __setattr__(self, name: str, value) -> None:
        field = _REFERENCE_FIELDS.get(name)
        if field is None:
            if name == "data":
                raise AttributeError("references.data: assign its entries (data[:] = ...)")
            object.__setattr__(self, name, value)
            return
        start, shape = field
        array = np.asarray(value, dtype=float)
        if array.shape != shape:
            raise ValueError(f"references.{name}: expected shape {shape}, got {array.shape}")
        self.data[start:start + array.size] = array.reshape(-1)

    def __repr__(self) -> str:
        fields = ", ".join(f"{name}={getattr(self, name).tolist()}" for name in _REFERENCE_FIELDS)
        return f"HandReferences({fields})"

    def copy(self) -> "HandReferences":
        other = HandReferences()
        other.data[:] = self.data
        return other

    def update_relative(self) -> None:
        """Derive the relative target (right in left) from the two hand references.

        With :math:`d = p_R - p_L` (root frame), in the left-hand frame:

        .. math::

            p_{rel} = R_L^T d,\\quad R_{rel} = R_L^T R_R,\\quad
            \\dot p_{rel} = R_L^T (v_R - v_L - \\omega_L \\times d),\\quad
            \\omega_{rel} = R_L^T (\\omega_R - \\omega_L).

        Written in place into :attr:`data` (the ``references`` kernel's C twin is tested
        equal).
        """
        rotation_t = self.left_rotation.T
        d = self.right_position - self.left_position
        v_left, w_left = self.left_velocity[:3], self.left_velocity[3:]
        v_right, w_right = self.right_velocity[:3], self.right_velocity[3:]
        np.dot(rotation_t, d, out=self.relative_position)
        np.dot(rotation_t, self.right_rotation, out=self.relative_rotation)
        wx, wy, wz = w_left.tolist()
        # [omega_L]x, the cross product as a matrix (np.cross costs ~50 us on 3-vectors)
        w_left_cross = np.array([[0.0, -wz, wy], [wz, 0.0, -wx], [-wy, wx, 0.0]])
        np.dot(rotation_t, v_right - v_left - w_left_cross @ d, out=self.relative_velocity[:3])
        np.dot(rotation_t, w_right - w_left, out=self.relative_velocity[3:])

