"""The per-tick record of one closed-loop run, and its file format.

A :class:`RunLog` is filled by the closed loop once per control tick and read by
:mod:`qpdual.evaluation.metrics` and :mod:`qpdual.evaluation.report`. Every array is
preallocated with a ``capacity`` (number of ticks); :meth:`RunLog.record` writes row
``size`` in place (no list growth; when the capacity is exceeded the arrays double,
amortised, so a wrong estimate costs one copy, not the run). :meth:`RunLog.trim` drops the
unused rows at the end of the run.

Frames and units (SI everywhere): poses are in ``root_link``; positions in m; quaternions
scalar first ``(w, x, y, z)``; forces in N; angles and joint positions in rad; times in s.

Per-tick fields (``N`` ticks, arrays named as on disk)

=====================  ============  ======================================================
``t``                  (N,)          simulation time [s], non-decreasing
``parcel_position``    (N, 3)        parcel centre [m]
``parcel_quaternion``  (N, 4)        parcel orientation (w, x, y, z)
``desired_position``   (N, 3)        desired object position [m] (NaN: none this tick)
``desired_quaternion`` (N, 4)        desired object orientation (NaN: none this tick)
``hand_position``      (N, 2, 3)     palm frames, [left, right] [m]
``hand_quaternion``    (N, 2, 4)     palm orientations, [left, right]
``contact_force``      (N, 2)        palm-parcel normal force [N]; NaN when not sensed
``force_band``         (N, 2)        [lower, upper] = [0.5, 2] F [N], F the squeeze commanded
                                     that tick (default F_d; NaN without F_d)
``clearance``          (N,)          min distance obstacles <-> robot links/parcel [m];
                                     inf when no obstacle is present; <= 0 is contact
``chain_position_err`` (N,)          closed-chain relative-pose error, position [m];
                                     NaN while the chain is open (hands not holding)
``chain_angle_err``    (N,)          closed-chain relative-pose error, angle [rad]
``q``                  (N, 17)       joint positions, :data:`qpdual.robot.icub.JOINT_NAMES`
``joint_margin``       (N, 17)       :math:`\\min(q - q_{lo}, q_{hi} - q)` [rad], < 0: violated
``tick_time``          (N,)          wall time of the controller tick [s]
``status``             (N,)          controller status code (0 = ok; meaning is the
                                     controller's)
``phase``              (N,)          index into :data:`PHASES`
``slip``               (N, 2)        parcel displacement relative to each palm since the
                                     grasp closed [m]; NaN while not held
``dropped``            (N,)          the parcel has been lost (fell / left both palms)
=====================  ============  ======================================================

File format (version :data:`FORMAT_VERSION`): :meth:`RunLog.save` writes ``<stem>.npz``
(the arrays above, trimmed, plus ``format_version``; read with ``allow_pickle=False``) and
``<stem>.json`` (``format``, ``version``, ``size`` and the :class:`RunMetadata`). Loading
checks the version, that every array is present with the expected shape and dtype, and
that fields that must be finite are; errors name the file, the field and the expectation.
"""

from __future__ import annotations

import io
import json
import math
import os
from dataclasses import MISSING, asdict, dataclass, field, fields
from pathlib import Path
from typing import Any, Literal, Sequence

import numpy as np

from qpdual.errors import InputError
from qpdual.files import atomic_write_bytes, atomic_write_text

FORMAT_NAME = "qpdual-runlog"
FORMAT_VERSION = 1

#: The phases of a task, in order; ``RunLog.phase`` stores an index into this tuple.
PHASES: tuple[str, ...] = ("approach", "grasp", "transport", "place", "release", "retreat")
SIDES: tuple[str, str] = ("left", "right")
#: The force band of issue 5's targets, as factors of the desired force F_d.
FORCE_BAND_FACTORS: tuple[float, float] = (0.5, 2.0)
#: The three skills of the paper's library, by role (the keys of ``RunMetadata.skills``).
SKILL_ROLES: tuple[str, ...] = ("task_dynamics", "obstacle_avoidance", "grasp_maintenance")

ObstacleEventKind = Literal["appear", "move", "vanish"]


class EvaluationError(InputError):
    """Unusable evaluation input: names the source (file or argument), field and expectation.

    Attributes
    ----------
    source : str
        File name, or the argument / object the value came from.
    field : str
        The field (array, metadata key, argument) at fault.
    expected : str
        What was expected.
    found : str or None
        What was found instead.
    """


# --------------------------------------------------------------------------- metadata
@dataclass(frozen=True)
class ObstacleEvent:
    """An obstacle appearing, moving or vanishing at time ``t`` [s].

    ``size`` is a box's three half extents or a sphere's radius [m]; ``position`` its
    centre in root_link [m]. A ``vanish`` event repeats the last shape, size and position
    (so that plots can still draw where it was).
    """

    t: float
    slot: int
    kind: ObstacleEventKind
    shape: Literal["box", "sphere"]
    size: tuple[float, ...]
    position: tuple[float, float, float]

    def __post_init__(self) -> None:
        src = "ObstacleEvent"
        if self.kind not in ("appear", "move", "vanish"):
            raise EvaluationError(src, "kind", "'appear', 'move' or 'vanish'", repr(self.kind))
        if self.shape not in ("box", "sphere"):
            raise EvaluationError(src, "shape", "'box' or 'sphere'", repr(self.shape))
        size = tuple(float(s) for s in np.atleast_1d(np.asarray(self.size, dtype=float)))
        n = 3 if self.shape == "box" else 1
        if len(size) != n or not all(math.isfinite(s) and s > 0 for s in size):
            what = "3 positive half extents [m]" if n == 3 else "1 positive radius [m]"
            raise EvaluationError(src, "size", f"{what} for a {self.shape}", repr(size))
        pos = tuple(float(p) for p in np.asarray(self.position, dtype=float).reshape(-1))
        if len(pos) != 3 or not all(math.isfinite(p) for p in pos):
            raise EvaluationError(src, "position", "3 finite coordinates [m]", repr(self.position))
        if not math.isfinite(float(self.t)):
            raise EvaluationError(src, "t", "a finite time [s]", repr(self.t))
        object.__setattr__(self, "t", float(self.t))
        object.__setattr__(self, "slot", int(self.slot))
        object.__setattr__(self, "size", size)
        object.__setattr__(self, "position", pos)


@dataclass
class RunMetadata:
    """What a run was: task, seed, goal, F_d, skills, obstacles and the robot's limits.

    Attributes
    ----------
    task : str
        Task name (the task file's ``name``).
    seed : int
        Seed of every random choice in the run.
    goal_position : tuple of 3 floats
        Goal of the parcel centre in root_link [m].
    goal_quaternion : tuple of 4 floats
        Goal orientation of the parcel (w, x, y, z).
    desired_force : float or None
        F_d of the grasp-maintenance skill [N]; the default force band is
        :data:`FORCE_BAND_FACTORS` times it.
    skills : dict
        Skill name used for each role of :data:`SKILL_ROLES` (``{"task_dynamics":
        "pick_and_place", ...}``); the report names these when it asks for a reteach.
    control_dt : float or None
        Control period [s]; the tick-time budget.
    force_sensing : bool
        Whether palm forces were sensed (else the distance-based grasp variant ran).
    obstacle_events : list of ObstacleEvent
        Obstacles appearing, moving, vanishing, in time order.
    joint_names, joint_lower, joint_upper
        The joints of ``q`` and their position limits [rad].
    extra : dict
        Any other JSON-able facts about the run.
    """

    task: str
    seed: int
    goal_position: tuple[float, ...]  # (3,)
    goal_quaternion: tuple[float, ...] = (1.0, 0.0, 0.0, 0.0)  # (4,)
    desired_force: float | None = None
    skills: dict[str, str] = field(default_factory=dict)
    control_dt: float | None = None
    force_sensing: bool = True
    obstacle_events: list[ObstacleEvent] = field(default_factory=list)
    joint_names: tuple[str, ...] = ()
    joint_lower: tuple[float, ...] = ()
    joint_upper: tuple[float, ...] = ()
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.validate("RunMetadata")

    def validate(self, source: str) -> None:
        """Check types and values; raise :class:`EvaluationError` naming ``source``."""
        goal = np.asarray(self.goal_position, dtype=float).reshape(-1)
        if goal.shape != (3,) or not np.all(np.isfinite(goal)):
            raise EvaluationError(source, "goal_position", "3 finite coordinates [m]", repr(self.goal_position))
        self.goal_position = (float(goal[0]), float(goal[1]), float(goal[2]))
        quat = np.asarray(self.goal_quaternion, dtype=float).reshape(-1)
        if quat.shape != (4,) or not np.all(np.isfinite(quat)) or abs(np.linalg.norm(quat) - 1.0) > 1e-6:
            raise EvaluationError(source, "goal_quaternion", "a unit quaternion (w, x, y, z)",
                                  repr(self.goal_quaternion))
        self.goal_quaternion = (float(quat[0]), float(quat[1]), float(quat[2]), float(quat[3]))
        if self.desired_force is not None:
            fd = float(self.desired_force)
            if not (math.isfinite(fd) and fd > 0):
                raise EvaluationError(source, "desired_force", "a positive force F_d [N] or None",
                                      repr(self.desired_force))
            self.desired_force = fd
        if self.control_dt is not None:
            dt = float(self.control_dt)
            if not (math.isfinite(dt) and dt > 0):
                raise EvaluationError(source, "control_dt", "a positive period [s] or None", repr(self.control_dt))
            self.control_dt = dt
        if not isinstance(self.skills, dict) or not all(
            isinstance(k, str) and isinstance(v, str) for k, v in self.skills.items()
        ):
            raise EvaluationError(source, "skills", "a mapping role -> skill name (strings)", repr(self.skills))
        unknown = sorted(set(self.skills) - set(SKILL_ROLES))
        if unknown:
            raise EvaluationError(source, "skills", f"roles among {SKILL_ROLES}", f"unknown roles {unknown}")
        events = []
        for i, ev in enumerate(self.obstacle_events):
            if isinstance(ev, dict):
                try:
                    ev = ObstacleEvent(**ev)
                except TypeError as exc:
                    raise EvaluationError(source, f"obstacle_events[{i}]",
                                          "keys t, slot, kind, shape, size, position",
                                          str(exc)) from None
            if not isinstance(ev, ObstacleEvent):
                raise EvaluationError(source, f"obstacle_events[{i}]", "an ObstacleEvent", type(ev).__name__)
            events.append(ev)
        times = [ev.t for ev in events]
        if times != sorted(times):
            raise EvaluationError(source, "obstacle_events", "events in time order", f"times {times}")
        self.obstacle_events = events
        if not self.joint_names:
            from qpdual.robot import icub

            lower, upper = icub.joint_limits()
            self.joint_names = tuple(icub.JOINT_NAMES)
            self.joint_lower = tuple(float(v) for v in lower)
            self.joint_upper = tuple(float(v) for v in upper)
        self.joint_names = tuple(str(n) for n in self.joint_names)
        nj = len(self.joint_names)
        lo = np.asarray(self.joint_lower, dtype=float).reshape(-1)
        hi = np.asarray(self.joint_upper, dtype=float).reshape(-1)
        if lo.shape != (nj,) or hi.shape != (nj,) or np.any(~(lo < hi)):
            raise EvaluationError(source, "joint_lower/joint_upper",
                                  f"{nj} limits each with lower < upper [rad]",
                                  f"{lo.size} and {hi.size} values")
        self.joint_lower = tuple(float(v) for v in lo)
        self.joint_upper = tuple(float(v) for v in hi)
        if not isinstance(self.extra, dict):
            raise EvaluationError(source, "extra", "a JSON object (dict)", type(self.extra).__name__)
        self.seed = int(self.seed)
        self.task = str(self.task)

    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        d["obstacle_events"] = [asdict(ev) for ev in self.obstacle_events]
        return d

    @classmethod
    def from_json(cls, d: dict[str, Any], source: str) -> "RunMetadata":
        if not isinstance(d, dict):
            raise EvaluationError(source, "metadata", "a JSON object", type(d).__name__)
        required = ("task", "seed", "goal_position")
        for key in required:
            if key not in d:
                raise EvaluationError(source, f"metadata.{key}", "present", "missing")
        known = {f for f in cls.__dataclass_fields__}
        unknown = sorted(set(d) - known)
        if unknown:
            raise EvaluationError(source, "metadata", f"keys among {sorted(known)}", f"unknown keys {unknown}")
        meta = cls.__new__(cls)
        for f in fields(cls):
            if f.name in d:
                value = d[f.name]
            elif f.default is not MISSING:
                value = f.default
            else:
                value = f.default_factory()  # type: ignore[operator]  # (a field with a factory)
            setattr(meta, f.name, value)
        meta.validate(source)
        return meta


# --------------------------------------------------------------------------- pose helpers
def quaternion_from_matrix(R: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Unit quaternion (w, x, y, z), ``w >= 0``, of a rotation matrix (Shepperd's method).

    Writes into ``out`` (shape (4,)) when given, so the closed loop converts poses without
    allocating.
    """
    q = np.empty(4) if out is None else out
    # plain Python floats: ~5x faster than indexing numpy scalars, for the per-tick path
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = (row[:3] for row in R[:3].tolist())
    trace = m00 + m11 + m22
    if trace > 0.0:
        s = 2.0 * math.sqrt(1.0 + trace)
        w, x, y, z = 0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s
    elif m00 > m11 and m00 > m22:
        s = 2.0 * math.sqrt(1.0 + m00 - m11 - m22)
        w, x, y, z = (m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s
    elif m11 > m22:
        s = 2.0 * math.sqrt(1.0 + m11 - m00 - m22)
        w, x, y, z = (m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s
    else:
        s = 2.0 * math.sqrt(1.0 + m22 - m00 - m11)
        w, x, y, z = (m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s
    norm = math.sqrt(w * w + x * x + y * y + z * z)
    if w < 0.0:
        norm = -norm
    q[0], q[1], q[2], q[3] = w / norm, x / norm, y / norm, z / norm
    return q


def quaternions_from_matrices(R: np.ndarray) -> np.ndarray:
    """Vectorised :func:`quaternion_from_matrix`: rotations (..., 3, 3) -> (..., 4), w >= 0.

    Each row below is :math:`4 q_c\\, q` for one component c; the row whose diagonal term
    :math:`4 q_c^2` is largest is the best conditioned (Shepperd), normalised.
    """
    R = np.asarray(R, dtype=float)
    r00, r01, r02 = R[..., 0, 0], R[..., 0, 1], R[..., 0, 2]
    r10, r11, r12 = R[..., 1, 0], R[..., 1, 1], R[..., 1, 2]
    r20, r21, r22 = R[..., 2, 0], R[..., 2, 1], R[..., 2, 2]
    rows = np.stack([
        np.stack([1.0 + r00 + r11 + r22, r21 - r12, r02 - r20, r10 - r01], axis=-1),
        np.stack([r21 - r12, 1.0 + r00 - r11 - r22, r01 + r10, r02 + r20], axis=-1),
        np.stack([r02 - r20, r01 + r10, 1.0 - r00 + r11 - r22, r12 + r21], axis=-1),
        np.stack([r10 - r01, r02 + r20, r12 + r21, 1.0 - r00 - r11 + r22], axis=-1),
    ], axis=-2)  # (..., 4 cases, 4 components)
    diag = np.stack([rows[..., c, c] for c in range(4)], axis=-1)
    best = np.argmax(diag, axis=-1)
    q = np.take_along_axis(rows, best[..., None, None], axis=-2)[..., 0, :]
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0.0, -q, q)


def quaternion_angle(q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """Rotation angle between unit quaternions [rad]: :math:`2\\arccos|\\langle q_1, q_2\\rangle|`.

    Broadcasts over leading axes; the absolute value makes q and -q the same rotation.
    """
    dot = np.abs(np.sum(np.asarray(q1, dtype=float) * np.asarray(q2, dtype=float), axis=-1))
    return 2.0 * np.arccos(np.clip(dot, 0.0, 1.0))


def _check_pose(pose: Any, name: str, tick: int) -> np.ndarray:
    """A 4x4 homogeneous matrix or a 7-vector [x, y, z, w, qx, qy, qz], as an array."""
    a = pose if isinstance(pose, np.ndarray) else np.asarray(pose, dtype=float)
    if a.shape != (4, 4) and a.shape != (7,):
        raise EvaluationError("RunLog.record", name,
                              f"a 4x4 pose matrix or [x, y, z, qw, qx, qy, qz] (tick {tick})",
                              f"shape {a.shape}")
    return a


#: Pose fields: key -> (position array, quaternion array, leading shape per tick).
_POSE_FIELDS: dict[str, tuple[str, str, tuple[int, ...]]] = {
    "parcel": ("parcel_position", "parcel_quaternion", ()),
    "desired": ("desired_position", "desired_quaternion", ()),
    "hand": ("hand_position", "hand_quaternion", (2,)),
}
_POSE_ARRAYS = frozenset(n for pos, quat, _ in _POSE_FIELDS.values() for n in (pos, quat))


# --------------------------------------------------------------------------- the log
# name -> (trailing shape builder, dtype, fill value, must be finite)
def _array_specs(n_joints: int) -> dict[str, tuple[tuple[int, ...], Any, Any, bool]]:
    return {
        "t": ((), np.float64, np.nan, True),
        "parcel_position": ((3,), np.float64, np.nan, True),
        "parcel_quaternion": ((4,), np.float64, np.nan, True),
        "desired_position": ((3,), np.float64, np.nan, False),
        "desired_quaternion": ((4,), np.float64, np.nan, False),
        "hand_position": ((2, 3), np.float64, np.nan, True),
        "hand_quaternion": ((2, 4), np.float64, np.nan, True),
        "contact_force": ((2,), np.float64, np.nan, False),
        "force_band": ((2,), np.float64, np.nan, False),
        "clearance": ((), np.float64, np.inf, False),
        "chain_position_err": ((), np.float64, np.nan, False),
        "chain_angle_err": ((), np.float64, np.nan, False),
        "q": ((n_joints,), np.float64, np.nan, True),
        "joint_margin": ((n_joints,), np.float64, np.nan, True),
        "tick_time": ((), np.float64, np.nan, False),
        "status": ((), np.int32, 0, True),
        "phase": ((), np.int8, 0, True),
        "slip": ((2,), np.float64, np.nan, False),
        "dropped": ((), np.bool_, False, True),
    }


class RunLog:
    """Per-tick record of one run (see the module docstring for every field).

    Parameters
    ----------
    metadata : RunMetadata
        The run's facts; its joint limits give the joint margins.
    capacity : int
        Ticks to preallocate (e.g. ``ceil(duration / control_dt) + 1``).

    Examples
    --------
    >>> log = RunLog(RunMetadata(task="t", seed=0, goal_position=(0, 0.1, 0)), capacity=100)
    >>> log.record(t=0.0, phase="approach", parcel_pose=np.eye(4), hand_poses=(np.eye(4), np.eye(4)),
    ...            q=np.zeros(17))
    >>> log.size
    1
    """

    def __init__(self, metadata: RunMetadata, capacity: int) -> None:
        if not isinstance(metadata, RunMetadata):
            raise EvaluationError("RunLog", "metadata", "a RunMetadata", type(metadata).__name__)
        capacity = int(capacity)
        if capacity < 1:
            raise EvaluationError("RunLog", "capacity", "at least 1 tick", str(capacity))
        self.metadata = metadata
        self.size = 0
        self._specs = _array_specs(metadata.n_joints)
        self._arrays: dict[str, np.ndarray] = {
            name: np.full((capacity, *shape), fill, dtype=dtype)
            for name, (shape, dtype, fill, _) in self._specs.items()
        }
        # 4x4 poses are stored raw and converted to quaternions in bulk, vectorised, when
        # read (``_flush``): a per-tick conversion in Python would cost more than the rest
        self._raw_pose = {k: np.zeros((capacity, *lead, 4, 4)) for k, (_, _, lead) in _POSE_FIELDS.items()}
        self._raw_pending = {k: np.zeros((capacity, *lead), dtype=bool) for k, (_, _, lead) in _POSE_FIELDS.items()}
        self._n_pending = 0
        self._lower = np.asarray(metadata.joint_lower, dtype=float)
        self._upper = np.asarray(metadata.joint_upper, dtype=float)
        self._margin_tmp = np.empty(metadata.n_joints)
        self._default_band = (
            np.array(FORCE_BAND_FACTORS) * metadata.desired_force
            if metadata.desired_force is not None
            else np.full(2, np.nan)
        )

    # -------------------------------------------------------------- access
    @property
    def capacity(self) -> int:
        return int(self._arrays["t"].shape[0])

    @property
    def field_names(self) -> tuple[str, ...]:
        return tuple(self._specs)

    def __len__(self) -> int:
        return self.size

    def __getattr__(self, name: str) -> np.ndarray:
        # The recorded rows of a per-tick field, as a view: ``log.t``, ``log.contact_force``.
        arrays = self.__dict__.get("_arrays")
        if arrays is not None and name in arrays:
            if name in _POSE_ARRAYS and self._n_pending:
                self._flush()
            return arrays[name][: self.size]
        raise AttributeError(f"RunLog has no field {name!r}")

    def phase_mask(self, *phases: str) -> np.ndarray:
        """Boolean mask of the ticks in any of the named phases."""
        idx = [self._phase_index(p, "phase_mask") for p in phases]
        return np.isin(self.phase, idx)

    @staticmethod
    def _phase_index(phase: str | int, where: str) -> int:
        if isinstance(phase, (int, np.integer)):
            if not 0 <= int(phase) < len(PHASES):
                raise EvaluationError(where, "phase", f"an index in [0, {len(PHASES)})", str(phase))
            return int(phase)
        try:
            return PHASES.index(phase)
        except ValueError:
            raise EvaluationError(where, "phase", f"one of {PHASES}", repr(phase)) from None

    # -------------------------------------------------------------- recording
    def _flush(self) -> None:
        """Convert the raw 4x4 poses recorded since the last flush (vectorised)."""
        n = self.size
        for key, (pos_name, quat_name, _) in _POSE_FIELDS.items():
            pending = self._raw_pending[key][:n]
            if np.any(pending):
                T = self._raw_pose[key][:n][pending]
                self._arrays[pos_name][:n][pending] = T[..., :3, 3]
                self._arrays[quat_name][:n][pending] = quaternions_from_matrices(T[..., :3, :3])
                pending[:] = False
        self._n_pending = 0

    def _put_pose(self, key: str, index: tuple[int, ...], pose: Any, name: str, tick: int) -> None:
        a = _check_pose(pose, name, tick)
        pos_name, quat_name, _ = _POSE_FIELDS[key]
        if a.shape == (4, 4):
            self._raw_pose[key][index] = a
            self._raw_pending[key][index] = True
            self._n_pending += 1
        else:
            self._arrays[pos_name][index] = a[:3]
            self._arrays[quat_name][index] = a[3:]
            self._raw_pending[key][index] = False

    def _grow(self) -> None:
        new_cap = 2 * self.capacity
        for key in _POSE_FIELDS:
            for store in (self._raw_pose, self._raw_pending):
                old = store[key]
                grown = np.zeros((new_cap, *old.shape[1:]), dtype=old.dtype)
                grown[: self.size] = old[: self.size]
                store[key] = grown
        for name, arr in self._arrays.items():
            shape, dtype, fill, _ = self._specs[name]
            grown = np.full((new_cap, *shape), fill, dtype=dtype)
            grown[: self.size] = arr[: self.size]
            self._arrays[name] = grown

    def record(
        self,
        *,
        t: float,
        phase: str | int,
        parcel_pose: Any,
        hand_poses: Sequence[Any],
        q: Any,
        desired_pose: Any | None = None,
        contact_force: Sequence[float] | np.ndarray | None = None,
        force_band: Sequence[float] | None = None,
        clearance: float = math.inf,
        chain_error: tuple[float, float] | None = None,
        tick_time: float = math.nan,
        status: int = 0,
        slip: Sequence[float] | np.ndarray | None = None,
        dropped: bool = False,
    ) -> int:
        """Write one tick into row :attr:`size`; return that row index.

        Poses are 4x4 matrices in root_link or 7-vectors ``[x, y, z, qw, qx, qy, qz]``;
        ``hand_poses`` is ``(left, right)``. ``contact_force``: (left, right) normal force
        [N] (omit when not sensed: NaN). ``force_band`` defaults to
        :data:`FORCE_BAND_FACTORS` times ``metadata.desired_force``. ``chain_error`` is
        ``(position [m], angle [rad])``, omitted while the chain is open. ``slip``: (left,
        right) [m], omitted while not held. Time must not decrease.
        """
        i = self.size
        if i == self.capacity:
            self._grow()
        a = self._arrays
        t = float(t)
        if not math.isfinite(t) or (i > 0 and t < a["t"][i - 1]):
            prev = a["t"][i - 1] if i > 0 else None
            raise EvaluationError("RunLog.record", "t",
                                  f"a finite time not before the previous tick {prev} (tick {i})",
                                  repr(t))
        a["t"][i] = t
        a["phase"][i] = self._phase_index(phase, "RunLog.record")
        self._put_pose("parcel", (i,), parcel_pose, "parcel_pose", i)
        if len(hand_poses) != 2:
            raise EvaluationError("RunLog.record", "hand_poses", f"(left, right) poses (tick {i})",
                                  f"{len(hand_poses)} poses")
        self._put_pose("hand", (i, 0), hand_poses[0], "hand_poses[0]", i)
        self._put_pose("hand", (i, 1), hand_poses[1], "hand_poses[1]", i)
        if desired_pose is not None:
            self._put_pose("desired", (i,), desired_pose, "desired_pose", i)
        try:
            a["q"][i] = q
            if contact_force is not None:
                a["contact_force"][i] = contact_force
            a["force_band"][i] = self._default_band if force_band is None else force_band
            if chain_error is not None:
                a["chain_position_err"][i], a["chain_angle_err"][i] = chain_error
            if slip is not None:
                a["slip"][i] = slip
        except (ValueError, TypeError) as exc:
            raise EvaluationError("RunLog.record", "q/contact_force/force_band/chain_error/slip",
                                  f"shapes ({self.metadata.n_joints},), (2,), (2,), (2,), (2,) "
                                  f"(tick {i})",
                                  str(exc)) from None
        a["clearance"][i] = clearance
        a["tick_time"][i] = tick_time
        a["status"][i] = status
        a["dropped"][i] = dropped
        margin = a["joint_margin"][i]
        np.subtract(a["q"][i], self._lower, out=margin)
        np.subtract(self._upper, a["q"][i], out=self._margin_tmp)
        np.minimum(margin, self._margin_tmp, out=margin)
        self.size = i + 1
        return i

    def obstacle_event(
        self,
        t: float,
        slot: int,
        kind: ObstacleEventKind,
        shape: Literal["box", "sphere"],
        size: Any,
        position: Any,
    ) -> ObstacleEvent:
        """Append an obstacle event (appear / move / vanish) to the metadata."""
        ev = ObstacleEvent(t=t, slot=slot, kind=kind, shape=shape, size=size, position=position)
        events = self.metadata.obstacle_events
        if events and ev.t < events[-1].t:
            raise EvaluationError("RunLog.obstacle_event", "t",
                                  f"not before the previous event ({events[-1].t})", repr(ev.t))
        events.append(ev)
        return ev

    def trim(self) -> "RunLog":
        """Drop the unused capacity (copies the recorded rows); validate; return ``self``."""
        self._flush()
        for name in self._arrays:
            self._arrays[name] = self._arrays[name][: self.size].copy()
        for key in _POSE_FIELDS:
            self._raw_pose[key] = self._raw_pose[key][: self.size].copy()
            self._raw_pending[key] = self._raw_pending[key][: self.size].copy()
        self.validate("RunLog.trim")
        return self

    # -------------------------------------------------------------- validation
    def validate(self, source: str = "RunLog") -> None:
        """Check the recorded rows: finite where required, quaternions unit, phases valid."""
        if self.size == 0:
            raise EvaluationError(source, "t", "at least one recorded tick", "an empty log")
        self._flush()
        for name, (_shape, _dtype, _, finite) in self._specs.items():
            arr = self._arrays[name][: self.size]
            if finite and arr.dtype.kind == "f":
                bad = ~np.isfinite(arr)
                if np.any(bad):
                    idx = tuple(int(v) for v in np.argwhere(bad)[0])
                    raise EvaluationError(source, name, "finite values", f"NaN or inf at index {idx} (tick {idx[0]})")
        t = self._arrays["t"][: self.size]
        if np.any(np.diff(t) < 0):
            i = int(np.argmax(np.diff(t) < 0)) + 1
            raise EvaluationError(source, "t", "non-decreasing times", f"t[{i}]={t[i]} after t[{i - 1}]={t[i - 1]}")
        for name in ("parcel_quaternion", "hand_quaternion"):
            norms = np.linalg.norm(self._arrays[name][: self.size], axis=-1)
            if np.any(np.abs(norms - 1.0) > 1e-6):
                raise EvaluationError(source, name, "unit quaternions (|q| = 1 within 1e-6)",
                                      f"|q| in [{norms.min():.6g}, {norms.max():.6g}]")
        ph = self._arrays["phase"][: self.size]
        if np.any((ph < 0) | (ph >= len(PHASES))):
            raise EvaluationError(source, "phase", f"indices in [0, {len(PHASES)}) into {PHASES}",
                                  f"values {sorted(set(ph.tolist()))}")
        cl = self._arrays["clearance"][: self.size]
        if np.any(np.isnan(cl)) or np.any(cl == -np.inf):
            raise EvaluationError(source, "clearance", "finite distances or +inf (no obstacle)", "NaN or -inf")

    # -------------------------------------------------------------- files
    @staticmethod
    def _paths(path: str | os.PathLike[str]) -> tuple[Path, Path]:
        p = Path(path)
        stem = p.with_suffix("") if p.suffix in (".npz", ".json") else p
        return stem.with_name(stem.name + ".npz"), stem.with_name(stem.name + ".json")

    def save(self, path: str | os.PathLike[str]) -> tuple[Path, Path]:
        """Write ``<stem>.npz`` and ``<stem>.json`` (``path`` may end in either or neither)."""
        npz_path, json_path = self._paths(path)
        self.validate(str(npz_path))
        npz_path.parent.mkdir(parents=True, exist_ok=True)
        arrays = {name: arr[: self.size] for name, arr in self._arrays.items()}
        arrays["format_version"] = np.array(FORMAT_VERSION, dtype=np.int64)
        buffer = io.BytesIO()
        np.savez_compressed(buffer, **arrays)  # type: ignore[arg-type]  # (mypy matches **arrays to allow_pickle)
        atomic_write_bytes(npz_path, buffer.getvalue())
        doc = {"format": FORMAT_NAME, "version": FORMAT_VERSION, "size": self.size,
               "phases": list(PHASES), "metadata": self.metadata.to_json()}
        _atomic_write_text(json_path, json.dumps(doc, indent=2, allow_nan=False) + "\n")
        return npz_path, json_path

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> "RunLog":
        """Read a log written by :meth:`save`; raise :class:`EvaluationError` on bad files."""
        npz_path, json_path = cls._paths(path)
        for p in (npz_path, json_path):
            if not p.exists():
                raise EvaluationError(str(p), "file", "an existing file (RunLog.save writes .npz and .json)", "missing")
        try:
            doc = json.loads(json_path.read_text(encoding="utf-8"))
        except json.JSONDecodeError as exc:
            raise EvaluationError(str(json_path), "file", "valid JSON", str(exc)) from None
        src = str(json_path)
        if not isinstance(doc, dict):
            raise EvaluationError(src, "file", "a JSON object", type(doc).__name__)
        if doc.get("format") != FORMAT_NAME:
            raise EvaluationError(src, "format", repr(FORMAT_NAME), repr(doc.get("format")))
        if doc.get("version") != FORMAT_VERSION:
            raise EvaluationError(src, "version", f"{FORMAT_VERSION}", repr(doc.get("version")))
        if doc.get("phases", list(PHASES)) != list(PHASES):
            raise EvaluationError(src, "phases", f"{list(PHASES)}", repr(doc.get("phases")))
        if "metadata" not in doc:
            raise EvaluationError(src, "metadata", "present", "missing")
        meta = RunMetadata.from_json(doc["metadata"], src)
        size = doc.get("size")
        if not isinstance(size, int) or size < 1:
            raise EvaluationError(src, "size", "a positive tick count", repr(size))
        src = str(npz_path)
        try:
            npz = np.load(npz_path, allow_pickle=False)
        except (ValueError, OSError) as exc:
            raise EvaluationError(src, "file", "an NPZ archive without pickled objects", str(exc)) from None
        with npz:
            version = npz["format_version"] if "format_version" in npz.files else None
            if version is None or version.shape != () or int(version) != FORMAT_VERSION:
                raise EvaluationError(src, "format_version", f"{FORMAT_VERSION}",
                                      repr(None if version is None else version.tolist()))
            log = cls(meta, capacity=size)
            for name, (shape, dtype, _, _) in log._specs.items():
                if name not in npz.files:
                    raise EvaluationError(src, name, f"an array of shape {(size, *shape)}", "missing")
                try:
                    arr = npz[name]
                except ValueError as exc:  # object arrays need pickle: refused
                    raise EvaluationError(src, name,
                                          f"a numeric array of dtype {np.dtype(dtype)} "
                                          "(no pickled objects)",
                                          str(exc)) from None
                if arr.shape != (size, *shape):
                    raise EvaluationError(src, name, f"shape {(size, *shape)}", f"shape {arr.shape}")
                if not np.can_cast(arr.dtype, dtype, casting="same_kind"):
                    raise EvaluationError(src, name, f"dtype {np.dtype(dtype)}", f"dtype {arr.dtype}")
                log._arrays[name][:] = arr
        log.size = size
        log.validate(src)
        return log


#: The name metrics.py imports.
_atomic_write_text = atomic_write_text
