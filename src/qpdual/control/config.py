"""Configuration and per-tick references shared by the controller and its backends."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ControllerConfig:
    """Every tunable of the roll-out controller, with units.

    Weights are relative ([cost] per squared residual unit); only ratios matter.
    """

    #: Control period (s); the QP integrates the joint limits over it.
    dt: float = 1e-3
    #: Lock the three torso joints (14 controlled DoF, arms only).
    lock_torso: bool = False
    #: ``"pinocchio"`` (backend a: Pinocchio + QP solver) or ``"placo"`` (backend b: the
    #: same problem in PlaCo, solved by its own QP solver; no obstacle clearance, see
    #: :mod:`qpdual.control.backends.placo_backend`). An option backend "placo" cannot
    #: honour (``solver``, ``solver_settings``, ``direct=False``, ``obstacle_clearance``,
    #: ``max_obstacle_rows > 0``) is a ``ValueError`` naming it, never ignored.
    backend: str = "pinocchio"
    #: QP solver name for backend a (see ``qpdual.control.qp.SOLVERS``); ``None``:
    #: ``"daqp"`` for backend "pinocchio" (backend "placo" takes no solver: stays ``None``).
    solver: str | None = None
    #: Override of the solver's settings (default: ``qpdual.control.qp.SOLVER_SETTINGS``;
    #: backend "pinocchio" only).
    solver_settings: dict | None = None
    #: Call DAQP directly on the preallocated buffers (else through qpsolvers; backend
    #: "pinocchio" only).
    direct: bool = True
    #: Per-tick arithmetic: ``"auto"`` (the compiled C kernels when installed, else
    #: Python), ``"c"`` (required) or ``"python"`` (the pure-Python specification).
    #: Both give the same commands (tested to 1e-12); see :mod:`qpdual.kernels`.
    kernels: str = "auto"
    #: Hand task weights: [cost]/[(m/s)^2] and [cost]/[(rad/s)^2].
    hand_position_weight: float = 1.0
    hand_orientation_weight: float = 0.1
    #: Hand pose-feedback gain (1/s).
    hand_gain: float = 50.0
    #: Saturation of the hand pose feedback (m/s).
    max_feedback_speed: float = 0.2
    #: Closed chain: ``"hard"`` (equality), ``"soft"`` (weighted task) or ``"off"``.
    closed_chain: str = "hard"
    #: Closed-chain pose-feedback gain (1/s).
    closed_chain_gain: float = 50.0
    #: Weight of the closed chain when softened, [cost]/[(m/s)^2].
    closed_chain_weight: float = 1e3
    #: Posture task weight [cost]/[(rad/s)^2] and gain (1/s).
    posture_weight: float = 1e-4
    posture_gain: float = 1.0
    #: Damping weight [cost]/[(rad/s)^2] (> 0: strictly convex QP, bounded near singularities).
    damping: float = 1e-3
    #: Add the 6-D relative frame task as a soft task (the pink/mink comparison task set).
    relative_task: bool = False
    #: Enforce the iCub's additional linear joint constraints.
    linear_constraints: bool = True
    #: Margin (rad) by which the QP's and the safety filter's joint position limits, and
    #: the bounds of the iCub's linear rows (on the row value, rad), are shrunk inside the
    #: URDF/DH limits. The simulated (or real) joints overshoot a position reference by up
    #: to ~0.5 deg (soft joint limits, servo dynamics); 2 deg keeps them inside the true
    #: limits. A configuration already inside the margin may stay there or move back
    #: inside, never further out (no jump).
    position_limit_margin: float = 0.0349
    #: Largest change of the velocity command per second (rad/s^2): the anti-jump filter.
    max_acceleration: float = 200.0
    #: Keep the arms' links and the held parcel clear of the obstacles of
    #: ``sensors["obstacles"]`` (velocity dampers, :class:`~qpdual.control.constraints.ObstacleClearance`;
    #: backend "pinocchio" only). ``None``: on for backend "pinocchio", off for "placo"
    #: (which cannot keep it: ``True`` there is an error).
    obstacle_clearance: bool | None = None
    #: Influence distance d_i (m): pairs farther apart add no row.
    obstacle_influence_distance: float = 0.08
    #: Safety distance d_s (m) the surfaces keep.
    obstacle_safety_distance: float = 0.01
    #: Damper xi (dimensionless): fraction of the clearance d - d_s closable per tick.
    obstacle_damping: float = 0.1
    #: Rows reserved for the closest obstacle-body pairs; ``None``: 8 with obstacle
    #: clearance (backend "pinocchio"), 0 without (backend "placo" takes only 0).
    max_obstacle_rows: int | None = None
    #: Keep the robot clear of itself: velocity dampers between capsules of different
    #: branches (left arm, right arm, torso/chest, hands) and the held parcel against the
    #: torso and the arms (:class:`~qpdual.control.constraints.SelfCollisionAvoidance`;
    #: backend "pinocchio" only, ``True`` with backend "placo" is an error). Opt-in.
    self_collision: bool = False
    #: Influence distance d_i (m) of the self-collision rows: pairs farther apart add no row;
    #: the rows' bound goes continuously to -inf as d -> d_i (no chatter).
    self_collision_influence_distance: float = 0.06
    #: Safety distance d_s (m) the robot's own surfaces keep.
    self_collision_safety_distance: float = 0.01
    #: Damper speed xi (m/s): near d_s a pair closes at most at xi (d - d_s)/(d_i - d_s).
    self_collision_speed: float = 0.25
    #: Rows reserved for the closest self-collision capsule pairs (``self_collision`` on).
    max_self_collision_rows: int = 16
    #: Hand errors above which the status reports TRACKING_DEGRADED (m, rad).
    tracking_tolerance: float = 5e-3
    tracking_tolerance_rotation: float = 0.05
    #: Time to brake to rest on a safe stop (s).
    brake_time: float = 0.1
    #: Rest posture of the posture task (17,) rad; ``None``: the iCub nominal pose.
    rest_posture: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        def positive(name: str, value: float) -> None:
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"config.{name}: expected a finite value > 0, got {value!r}")

        self._resolve_backend_options()
        for name in ("obstacle_influence_distance", "obstacle_damping",
                     "self_collision_influence_distance", "self_collision_speed"):
            positive(name, getattr(self, name))
        if self.obstacle_safety_distance >= self.obstacle_influence_distance:
            raise ValueError("config.obstacle_safety_distance: must be below "
                             "config.obstacle_influence_distance")
        if not 0.0 <= self.self_collision_safety_distance < self.self_collision_influence_distance:
            raise ValueError("config.self_collision_safety_distance: expected >= 0 m and below "
                             "config.self_collision_influence_distance, got "
                             f"{self.self_collision_safety_distance!r}")
        rows = self.max_self_collision_rows
        if isinstance(rows, bool) or not isinstance(rows, (int, np.integer)) or rows < 1:
            raise ValueError(f"config.max_self_collision_rows: expected an integer >= 1, got {rows!r}")
        for name in ("dt", "hand_gain", "closed_chain_gain", "closed_chain_weight", "damping",
                     "max_acceleration", "brake_time", "hand_position_weight"):
            positive(name, getattr(self, name))
        for name in ("hand_orientation_weight", "posture_weight", "posture_gain",
                     "position_limit_margin", "obstacle_safety_distance"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"config.{name}: expected a finite value >= 0, got {value!r}")
        if self.closed_chain not in ("hard", "soft", "off"):
            raise ValueError(
                f"config.closed_chain: expected 'hard', 'soft' or 'off', got {self.closed_chain!r}")
        if self.kernels not in ("auto", "c", "python"):
            raise ValueError(
                f"config.kernels: expected 'auto', 'c' or 'python', got {self.kernels!r}")
        if self.rest_posture is not None and len(self.rest_posture) != 17:
            raise ValueError(
                f"config.rest_posture: expected 17 joint values, got {len(self.rest_posture)}")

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
                object.__setattr__(self, "solver", "daqp")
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

        :math:`p_{rel} = R_L^T d`, :math:`R_{rel} = R_L^T R_R`, and with
        :math:`d = p_R - p_L`, :math:`\\frac{d}{dt}(R_L^T d) = R_L^T (v_R - v_L - \\omega_L
        \\times d)`, :math:`\\omega_{rel} = R_L^T (\\omega_R - \\omega_L)` (left-hand frame).
        Float arithmetic: numpy's dispatch costs more than these 3x3 products.
        """
        (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = self.left_rotation.tolist()
        lx, ly, lz = self.left_position.tolist()
        rx, ry, rz = self.right_position.tolist()
        dx, dy, dz = rx - lx, ry - ly, rz - lz
        self.data[36:39] = (a00 * dx + a10 * dy + a20 * dz, a01 * dx + a11 * dy + a21 * dz,
                            a02 * dx + a12 * dy + a22 * dz)
        (b00, b01, b02), (b10, b11, b12), (b20, b21, b22) = self.right_rotation.tolist()
        self.data[39:48] = (
            a00 * b00 + a10 * b10 + a20 * b20, a00 * b01 + a10 * b11 + a20 * b21,
            a00 * b02 + a10 * b12 + a20 * b22,
            a01 * b00 + a11 * b10 + a21 * b20, a01 * b01 + a11 * b11 + a21 * b21,
            a01 * b02 + a11 * b12 + a21 * b22,
            a02 * b00 + a12 * b10 + a22 * b20, a02 * b01 + a12 * b11 + a22 * b21,
            a02 * b02 + a12 * b12 + a22 * b22)
        vlx, vly, vlz, wx, wy, wz = self.left_velocity.tolist()
        vrx, vry, vrz, wrx, wry, wrz = self.right_velocity.tolist()
        ux = vrx - vlx - (wy * dz - wz * dy)
        uy = vry - vly - (wz * dx - wx * dz)
        uz = vrz - vlz - (wx * dy - wy * dx)
        ox, oy, oz = wrx - wx, wry - wy, wrz - wz
        self.data[48:54] = (
            a00 * ux + a10 * uy + a20 * uz, a01 * ux + a11 * uy + a21 * uz,
            a02 * ux + a12 * uy + a22 * uz, a00 * ox + a10 * oy + a20 * oz,
            a01 * ox + a11 * oy + a21 * oz, a02 * ox + a12 * oy + a22 * oz)

