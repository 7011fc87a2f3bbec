"""Task files: what a run does, as YAML (read with ``yaml.safe_load`` only), validated.

A task file is one mapping. All lengths in m, times in s, masses in kg, forces in N,
positions in ``root_link`` (x backward, y right, z up; forward is x < 0): the iCub's, and
on another robot mapped into its root frame by :func:`task_for_robot` (:func:`task_frame`).
Fields::

    name: pick_and_place               # free text identifier
    kind: pick_and_place               # pick_and_place | pick_and_raise | object_frame_only
    description: "..."                 # optional
    seed: 0                            # integer >= 0, seeds every random choice of the run
    control_rate: 100                  # Hz, controller ticks per second
    physics_step: 0.001                # s; the control period must be a multiple of it
    force_sensing: true                # false: distance-based grasp maintenance (eq:grasp_m_d)
    skills:                            # names in the skill library
      task_dynamics: pick_and_place    # absolute: the task's DMP
      obstacle_avoidance: avoid_conservative   # absolute, optional (null)
      grasp_force: hold                # relative, used when force_sensing is true
      grasp_distance: hold_distance    # relative, used when force_sensing is false
    table: {top: -0.08}                # optional fields of TableSpec; null for no table
    parcel:
      size: [0.12, 0.24, 0.10]         # full edge lengths x, y, z
      mass: 0.3
      friction: 1.0
      start: {position: [x, y, z], orientation: [w, x, y, z]}   # orientation optional
    goal: {position: [x, y, z], orientation: [w, x, y, z]}
    phases:                            # in this order, each at most once
      - name: approach                 # approach | grasp | transport | place | release | retreat
        duration: 1.0
        weights: {task_dynamics: 0, obstacle_avoidance: 0, grasp_maintenance: 0}
    obstacles:                         # optional
      - name: ball
        shape: sphere                  # sphere: size = radius; box: size = 3 half extents
        size: 0.04
        events:                        # times strictly increasing
          - {t: 2.0, action: appear, position: [x, y, z]}
          - {t: 2.5, action: move, velocity: [vx, vy, vz]}   # or position: [...]
          - {t: 4.0, action: vanish}
          # or, instead of a position: {t: 2.6, action: appear, ahead_of_hand: 0.01}: the
          # gap (m) to the leading hand along the transport, placed when it appears
    rollouts:                          # object_frame_only only (instead of phases)
      - {name: demonstration, start: [...], goal: [...], duration: 2.0, obstacles: [names]}
    faults:                            # optional, qpdual.sim.faults (any number may be [lo, hi])
      - force_dropout: {probability: 0.3}
      - push: {body: parcel, force: [0.0, 0.0, -30.0], start: 2.5, duration: 0.2}
    campaign:                          # optional, qpdual.sim.campaign (qpdual campaign only)
      ranges: {parcel_mass: [0.05, 0.8], parcel_width: [0.18, 0.30]}
      unranged: keep                   # keep: unranged quantities keep the values above

The merge weights are the :math:`w_j` (absolute: task dynamics, obstacle avoidance) and
:math:`w_k` (relative: grasp maintenance) of eq:merge, active during that phase.

Every problem raises :class:`TaskError` naming the file, the field and what was expected,
e.g. ``tasks/foo.yaml: field 'parcel.mass': expected a positive number in kg, got -1``.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import numpy as np
import yaml

from qpdual.dual_arm.merge import MergeWeights
from qpdual.errors import InputError
from qpdual.resources import tasks_dir
from qpdual.sim.specs import ObstacleShape, ParcelSpec, PhysicsSpec, TableSpec

KINDS = ("pick_and_place", "pick_and_raise", "object_frame_only")
PHASES = ("approach", "grasp", "transport", "place", "release", "retreat")
WEIGHT_NAMES = ("task_dynamics", "obstacle_avoidance", "grasp_maintenance")
SKILL_ROLES = ("task_dynamics", "obstacle_avoidance", "grasp_force", "grasp_distance")
ACTIONS = ("appear", "move", "vanish")
#: Bounds that keep a run's size sane (a run allocates its log for the whole duration).
MIN_PHYSICS_STEP = 1e-5
MIN_CONTROL_RATE, MAX_CONTROL_RATE = 1.0, 10000.0
MAX_DURATION = 3600.0
#: Resting tolerance (m): a parcel "on the table" has its bottom face this close to the top.
RESTING_TOLERANCE = 0.005

_TOP_LEVEL = {
    "name", "kind", "description", "seed", "control_rate", "physics_step", "force_sensing",
    "skills", "table", "parcel", "goal", "phases", "obstacles", "rollouts", "campaign", "faults",
}


class TaskError(InputError):
    """A task file (or dict) is unusable; names the ``source``, the ``field``, what was expected."""

    def __init__(self, source: str, field: str, expected: str, got: Any = None, *, show_got: bool = True) -> None:
        self.got = got
        super().__init__(source, field, expected)
        if show_got:  # the task files' wording: "..., got <value>"
            self.found = _short(got)
            self.args = (f"{self.args[0]}, got {self.found}",)


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


# ---------------------------------------------------------------------------- dataclasses
@dataclass(frozen=True)
class Pose:
    """A position (m) and a unit quaternion (w, x, y, z) in root_link."""

    position: tuple[float, float, float]
    orientation: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)

    def matrix(self) -> np.ndarray:
        """4x4 homogeneous transform."""
        w, x, y, z = self.orientation
        T = np.eye(4)
        T[:3, :3] = [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
        T[:3, 3] = self.position
        return T


@dataclass(frozen=True)
class Parcel:
    size: tuple[float, float, float]
    mass: float
    friction: float
    start: Pose

    def spec(self) -> ParcelSpec:
        """The scene's :class:`ParcelSpec` (placed at the start position)."""
        return ParcelSpec(size=self.size, mass=self.mass, friction=self.friction, position=self.start.position)


@dataclass(frozen=True)
class Phase:
    name: str
    duration: float
    weights: MergeWeights
    start: float = 0.0  # s since the beginning of the run (filled in on load)

    @property
    def end(self) -> float:
        return self.start + self.duration


@dataclass(frozen=True)
class SkillNames:
    """Names in the skill library; ``None`` = not used."""

    task_dynamics: str
    obstacle_avoidance: str | None = None
    grasp_force: str | None = None
    grasp_distance: str | None = None


@dataclass(frozen=True)
class ObstacleEvent:
    t: float
    action: str  # appear | move | vanish
    position: tuple[float, float, float] | None = None
    velocity: tuple[float, float, float] | None = None
    #: appear only, instead of ``position``: the gap (m) between the obstacle and the
    #: leading hand's palm along the transport direction, resolved by the closed loop when
    #: it appears (qpdual.sim.faults.place_ahead_of_hand).
    ahead_of_hand: float | None = None


@dataclass(frozen=True)
class Obstacle:
    """An obstacle and its timeline. ``size``: sphere (radius,), box (3 half extents)."""

    name: str
    shape: ObstacleShape
    size: tuple[float, ...]
    events: tuple[ObstacleEvent, ...]

    def state_at(self, t: float) -> tuple[bool, np.ndarray | None]:
        """``(present, position)`` at time ``t``: the events up to ``t`` replayed.

        A ``move`` with a velocity moves the obstacle at that constant velocity from the
        event on (until the next event); with a position it jumps there.
        """
        present, position, velocity, since = False, None, None, 0.0
        for ev in self.events:
            if ev.t > t:
                break
            if ev.action == "vanish":
                present, position, velocity = False, None, None
                continue
            if position is not None and velocity is not None:
                position = position + velocity * (ev.t - since)
            present = True
            if ev.position is not None:
                position = np.asarray(ev.position, dtype=float)
            velocity = None if ev.velocity is None else np.asarray(ev.velocity, dtype=float)
            since = ev.t
        if present and position is not None and velocity is not None:
            position = position + velocity * (t - since)
        return present, (None if position is None else np.array(position, dtype=float))


@dataclass(frozen=True)
class Rollout:
    """One object-frame roll-out of ``object_frame_only`` (no robot)."""

    name: str
    start: tuple[float, float, float]
    goal: tuple[float, float, float]
    duration: float
    obstacles: tuple[str, ...] = ()


@dataclass(frozen=True)
class Task:
    name: str
    kind: str
    source: str
    seed: int
    control_rate: float
    physics_step: float
    force_sensing: bool
    skills: SkillNames
    parcel: Parcel
    goal: Pose
    table: TableSpec | None
    phases: tuple[Phase, ...] = ()
    obstacles: tuple[Obstacle, ...] = ()
    rollouts: tuple[Rollout, ...] = ()
    description: str = ""
    #: ``faults:`` (qpdual.sim.faults), applied by the closed loop; ranges drawn per run.
    faults: tuple = ()
    #: ``campaign:`` section (qpdual.sim.campaign), or None.
    campaign: "CampaignSection | None" = None
    #: The frame of the positions: ``None`` the task files' (the iCub's ``root_link``),
    #: else the name of the robot whose root frame they are in (:func:`task_for_robot`).
    frame: str | None = None

    @property
    def control_period(self) -> float:
        return 1.0 / self.control_rate

    @property
    def physics_steps_per_tick(self) -> int:
        return int(round(self.control_period / self.physics_step))

    @property
    def duration(self) -> float:
        """Total duration (s): the phases' sum, or the longest roll-out."""
        if self.phases:
            return self.phases[-1].end
        return max((r.duration for r in self.rollouts), default=0.0)

    def phase(self, name: str) -> Phase:
        for p in self.phases:
            if p.name == name:
                return p
        raise KeyError(f"task {self.name!r} has no phase {name!r} (phases: {[p.name for p in self.phases]})")

    def phase_at(self, t: float) -> Phase:
        """The phase running at time ``t`` (the last one after the end)."""
        for p in self.phases:
            if t < p.end:
                return p
        return self.phases[-1]

    def physics(self) -> PhysicsSpec:
        return PhysicsSpec(timestep=self.physics_step)

    def grasp_skill(self) -> str | None:
        """The relative grasp-maintenance skill in use (force or distance)."""
        return self.skills.grasp_force if self.force_sensing else self.skills.grasp_distance


@dataclass(frozen=True)
class CampaignSection:
    """A task file's ``campaign:`` section: ``ranges`` (name -> (lo, hi), or a number for
    the scalar settings min_travel and moving_probability; the names of
    :class:`qpdual.sim.campaign.SceneRanges`) and ``unranged``: ``keep`` (default: a
    quantity that is not ranged keeps the task's single value) or ``default`` (it is drawn
    from the default range)."""

    ranges: tuple[tuple[str, Any], ...] = ()
    unranged: str = "keep"


# ---------------------------------------------------------------------------- robot frame
#: The robot whose ``root_frame`` the task files are written in (module docstring), and
#: whose ``demo_grasp`` centre their workspace is laid around.
TASK_FILE_ROBOT = "icub"


def task_frame(robot: Any) -> tuple[np.ndarray, np.ndarray]:
    r"""The task files' frame in ``robot``'s root frame: :math:`(A, p)` with a task
    position :math:`x` at :math:`A x + p` on the robot (a direction :math:`v` at :math:`A v`).

    The task files are written for the iCub (:data:`TASK_FILE_ROBOT`: x backward, y to its
    right, z up), their workspace around its description's ``demo_grasp`` centre
    :math:`c_0`. On another robot the same task keeps its meaning for the robot: the hands'
    sides along the root y (``hands.left.grasp_side``; the iCub's left hand is at -y)
    decide whether the root's x and y point the iCub's way (:math:`A = I`) or the opposite
    (:math:`A = \operatorname{diag}(-1, -1, 1)`, a half turn about z: Baxter's x forward,
    y to its left), and the workspace moves to the robot's own ``demo_grasp`` centre
    :math:`c`: :math:`p = c - A c_0`. For the iCub and icub-official (the same demo grasp
    and sides) this is the identity: their tasks run as written."""
    from qpdual.robot.description import load_robot

    reference = load_robot(TASK_FILE_ROBOT)
    description = load_robot(robot)
    flip = description.hands["left"].grasp_side != reference.hands["left"].grasp_side
    A = np.diag([-1.0, -1.0, 1.0]) if flip else np.eye(3)
    p = np.asarray(description.demo_grasp_center, dtype=float) - A @ reference.demo_grasp_center
    return A, p


def task_for_robot(task: Task, robot: Any) -> Task:
    """``task`` with its positions in ``robot``'s root frame (:func:`task_frame`): the
    parcel's start and the goal (positions and orientations), the table, the obstacles'
    positions and velocities and the task file's pushes (``faults:``). Sizes, times and
    skills are unchanged, but for the table's footprint where the description gives one
    (``task_table_half_extent_xy``: Baxter's, robots/baxter/robot.yaml says why). A task
    already in that robot's frame is returned as is; with the identity frame (the iCub
    models) only its ``frame`` changes."""
    import dataclasses

    from qpdual.robot.description import load_robot

    description = load_robot(robot)
    if task.frame == description.name:
        return task
    if task.frame is not None:
        raise ValueError(f"{task.source}: task is in robot {task.frame!r}'s frame, not the task files'")
    A, p = task_frame(description)
    table = task.table
    if table is not None and description.task_table_half_extent_xy is not None:
        table = dataclasses.replace(table, half_extent_xy=description.task_table_half_extent_xy)
    if np.array_equal(A, np.eye(3)) and not np.any(p):
        return dataclasses.replace(task, table=table, frame=description.name)
    signs = np.diag(A)

    def point(x) -> tuple[float, float, float]:
        y = A @ np.asarray(x, dtype=float) + p
        return (float(y[0]), float(y[1]), float(y[2]))

    def direction(v) -> tuple[float, float, float]:
        y = A @ np.asarray(v, dtype=float)
        return (float(y[0]), float(y[1]), float(y[2]))

    def pose(P: Pose) -> Pose:
        # the orientation relative to the frame: R -> A R A^T, i.e. (w, v) -> (w, A v)
        w, *v = P.orientation
        q = direction(v)
        return Pose(point(P.position), (float(w), *q))

    def value(v, sign: float):
        if isinstance(v, tuple):  # a range [lo, hi]
            lo, hi = sorted((sign * v[0], sign * v[1]))
            return (lo, hi)
        return sign * v

    if table is not None:
        centre = point([*table.centre_xy, table.top])
        table = dataclasses.replace(table, top=centre[2], centre_xy=(centre[0], centre[1]))
    obstacles = tuple(dataclasses.replace(ob, events=tuple(dataclasses.replace(
        ev, position=None if ev.position is None else point(ev.position),
        velocity=None if ev.velocity is None else direction(ev.velocity)) for ev in ob.events))
        for ob in task.obstacles)
    faults = tuple(dataclasses.replace(f, force=tuple(value(c, float(sg)) for c, sg in zip(f.force, signs)))
                   if hasattr(f, "force") else f for f in task.faults)
    return dataclasses.replace(
        task, parcel=dataclasses.replace(task.parcel, start=pose(task.parcel.start)), goal=pose(task.goal),
        table=table, obstacles=obstacles, faults=faults, frame=description.name)


class FramedDMP:
    r"""A position DMP rolled out in the task files' frame on a robot whose root frame is
    another (:func:`task_frame`: :math:`x_{robot} = A x + p`).

    The DMP's forcing term is in absolute units (Pastor 2009, :mod:`qpdual.skills.dmp`):
    a demonstrated push to the iCub's right stays a push along +y. Rolled out in the
    robot's own frame (Baxter's y points left) the learned shape would fight a goal that
    the task puts on the robot's right. So the DMP runs in task coordinates: start and goal
    are mapped in with :math:`A^\top (x - p)`, the coupling acceleration with
    :math:`A^\top`, and position and velocity out with :math:`A y + p`, :math:`A \dot y`.
    The interface is the one :class:`qpdual.dual_arm.rollout.DMPObjectSkill` uses
    (``prepare``, ``reset``, ``set_goal``, ``step``, ``y``, ``yd`` and the float lists ``_y``,
    ``_yd`` its obstacle coupling reads, all in the robot frame)."""

    def __init__(self, dmp: Any, rotation: np.ndarray, offset: np.ndarray) -> None:
        self.dmp = dmp
        self.n_dims = int(dmp.n_dims)
        self._A = np.asarray(rotation, dtype=float)
        self._p = np.asarray(offset, dtype=float)
        self.y = np.zeros(3)
        self.yd = np.zeros(3)
        self._y = [0.0, 0.0, 0.0]
        self._yd = [0.0, 0.0, 0.0]
        self._acc = np.zeros(3)

    def prepare(self) -> None:
        """The wrapped DMP's :meth:`~qpdual.skills.dmp.DMP.prepare` (its forcing table)."""
        self.dmp.prepare()

    def _inward(self, x) -> np.ndarray:
        return self._A.T @ (np.asarray(x, dtype=float) - self._p)

    def _publish(self) -> None:
        np.matmul(self._A, self.dmp.y, out=self.y)
        self.y += self._p
        np.matmul(self._A, self.dmp.yd, out=self.yd)
        self._y[:] = self.y.tolist()
        self._yd[:] = self.yd.tolist()

    @property
    def goal(self) -> np.ndarray:
        return self._A @ self.dmp.goal + self._p

    @property
    def tau(self) -> float:
        return float(self.dmp.tau)

    def reset(self, y0=None, goal=None, *, tau: float | None = None) -> None:
        self.dmp.reset(None if y0 is None else self._inward(y0), None if goal is None else self._inward(goal),
                       tau=tau)
        self._publish()

    def set_goal(self, goal, *, immediate: bool = False) -> None:
        self.dmp.set_goal(self._inward(goal), immediate=immediate)

    def step(self, dt: float, coupling_acc=None):
        acc = None
        if coupling_acc is not None:
            acc = np.matmul(self._A.T, np.asarray(coupling_acc, dtype=float), out=self._acc)
        self.dmp.step(dt, coupling_acc=acc)
        self._publish()
        return self.y, self.yd


def skills_for_robot(skills: Any, robot: Any) -> Any:
    """``skills`` by role with the task-dynamics DMP rolled out in the task files' frame
    (:class:`FramedDMP`) on a robot whose :func:`task_frame` is not the identity; the same
    mapping otherwise."""
    A, p = task_frame(robot)
    dmp = skills.get("task_dynamics")
    if dmp is None or (np.array_equal(A, np.eye(3)) and not np.any(p)) or isinstance(dmp, FramedDMP):
        return skills
    dmp = getattr(dmp, "position", dmp)  # a pose DMP: its position part
    return {**skills, "task_dynamics": FramedDMP(dmp, A, p)}


# ---------------------------------------------------------------------------- parsing
class _Reader:
    def __init__(self, source: str) -> None:
        self.source = source

    def error(self, field: str, expected: str, got: Any = None, **kw: Any) -> TaskError:
        return TaskError(self.source, field, expected, got, **kw)

    def mapping(self, obj: Any, field: str, allowed: set[str] | None = None) -> dict:
        if not isinstance(obj, dict):
            raise self.error(field, "a mapping", obj)
        for key in obj:
            if not isinstance(key, str):
                raise self.error(field, "text keys", key)
            if allowed is not None and key not in allowed:
                raise self.error(f"{field}.{key}" if field else key, f"one of the known fields {sorted(allowed)}", key)
        return obj

    def require(self, obj: dict, key: str, prefix: str, what: str) -> Any:
        if key not in obj:
            raise self.error(_join(prefix, key), what + " (missing)", show_got=False)
        return obj[key]

    def number(
        self,
        value: Any,
        field: str,
        what: str,
        *,
        positive: bool = False,
        nonneg: bool = False,
        unit: str = "",
    ) -> float:
        unit_txt = f" in {unit}" if unit else ""
        kind = "a positive number" if positive else "a non-negative number" if nonneg else "a number"
        expected = f"{kind}{unit_txt}" + (f" ({what})" if what else "")
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.error(field, expected, value)
        try:
            x = float(value)
        except OverflowError:
            raise self.error(field, expected, value) from None
        if not math.isfinite(x) or (positive and not x > 0) or (nonneg and not x >= 0):
            raise self.error(field, expected, value)
        return x

    def vector(self, value: Any, field: str, n: int, unit: str = "m", *, positive: bool = False) -> tuple[float, ...]:
        kind = "positive numbers" if positive else "numbers"
        expected = f"a list of {n} {kind} in {unit}"
        if not isinstance(value, (list, tuple)) or len(value) != n:
            raise self.error(field, expected, value)
        return tuple(self.number(v, f"{field}[{i}]", "", positive=positive, unit=unit) for i, v in enumerate(value))

    def text(self, value: Any, field: str, what: str = "text") -> str:
        if not isinstance(value, str) or not value.strip():
            raise self.error(field, f"non-empty {what}", value)
        return value

    def choice(self, value: Any, field: str, options: tuple[str, ...]) -> str:
        if not isinstance(value, str) or value not in options:
            raise self.error(field, f"one of {list(options)}", value)
        return value

    def boolean(self, value: Any, field: str) -> bool:
        if not isinstance(value, bool):
            raise self.error(field, "true or false", value)
        return value

    def integer(self, value: Any, field: str, *, nonneg: bool = True) -> int:
        if isinstance(value, bool) or not isinstance(value, int) or (nonneg and value < 0):
            raise self.error(field, "a non-negative integer" if nonneg else "an integer", value)
        return int(value)

    def pose(self, value: Any, field: str) -> Pose:
        obj = self.mapping(value, field, {"position", "orientation"})
        position = self.vector(self.require(obj, "position", field, "a list of 3 numbers in m"), f"{field}.position", 3)
        if obj.get("orientation") is None:
            return Pose(position)  # type: ignore[arg-type]  # (3 numbers)
        q = np.array(self.vector(obj["orientation"], f"{field}.orientation", 4, unit="(w, x, y, z)"))
        norm = float(np.linalg.norm(q))
        if abs(norm - 1.0) > 1e-3:
            raise self.error(f"{field}.orientation",
                             "a unit quaternion (w, x, y, z), |q| = 1 within 1e-3",
                             obj["orientation"])
        return Pose(position, tuple(float(v) for v in q / norm))  # type: ignore[arg-type]  # (3 and 4 numbers)


def _join(prefix: str, key: str) -> str:
    return f"{prefix}.{key}" if prefix else key


def _parse_skills(r: _Reader, value: Any) -> SkillNames:
    obj = r.mapping(value, "skills", set(SKILL_ROLES))
    names: dict[str, str | None] = {}
    for role in SKILL_ROLES:
        v = obj.get(role)
        if v is None:
            names[role] = None
            continue
        names[role] = r.text(v, f"skills.{role}", "skill name")
    if names["task_dynamics"] is None:
        raise r.error("skills.task_dynamics", "the name of the task's DMP skill in the library", None)
    return SkillNames(**names)  # type: ignore[arg-type]


def _parse_table(r: _Reader, value: Any) -> TableSpec | None:
    if value is None:
        return None
    obj = r.mapping(value, "table", {"top", "centre_xy", "half_extent_xy", "thickness"})
    kw: dict[str, Any] = {}
    if "top" in obj:
        kw["top"] = r.number(obj["top"], "table.top", "height of the top surface", unit="m")
    if "centre_xy" in obj:
        kw["centre_xy"] = r.vector(obj["centre_xy"], "table.centre_xy", 2)
    if "half_extent_xy" in obj:
        kw["half_extent_xy"] = r.vector(obj["half_extent_xy"], "table.half_extent_xy", 2, positive=True)
    if "thickness" in obj:
        kw["thickness"] = r.number(obj["thickness"], "table.thickness", "", positive=True, unit="m")
    return TableSpec(**kw)


def _parse_parcel(r: _Reader, value: Any) -> Parcel:
    obj = r.mapping(value, "parcel", {"size", "mass", "friction", "start"})
    size = r.vector(r.require(obj, "size", "parcel", "3 positive edge lengths in m"), "parcel.size", 3, positive=True)
    mass = r.number(r.require(obj, "mass", "parcel", "a positive number in kg"), "parcel.mass", "",
                    positive=True, unit="kg")
    friction = r.number(obj.get("friction", 1.0), "parcel.friction", "sliding friction coefficient", positive=True)
    start = r.pose(r.require(obj, "start", "parcel", "a pose {position: [x, y, z]}"), "parcel.start")
    return Parcel(size=size, mass=mass, friction=friction, start=start)  # type: ignore[arg-type]


def _parse_phases(r: _Reader, value: Any) -> tuple[Phase, ...]:
    if not isinstance(value, list) or not value:
        raise r.error("phases", f"a non-empty list of phases in the order {list(PHASES)}", value)
    phases = []
    t = 0.0
    last = -1
    for i, item in enumerate(value):
        f = f"phases[{i}]"
        obj = r.mapping(item, f, {"name", "duration", "weights"})
        name = r.choice(r.require(obj, "name", f, f"one of {list(PHASES)}"), f"{f}.name", PHASES)
        order = PHASES.index(name)
        if order <= last:
            raise r.error(f"{f}.name",
                          f"phases in the order {list(PHASES)}, each at most once, "
                          f"but '{name}' comes after '{PHASES[last]}'",
                          name)
        last = order
        duration = r.number(r.require(obj, "duration", f, "a positive number in s"),
                            f"{f}.duration", "", positive=True, unit="s")
        w = r.mapping(
            r.require(obj, "weights", f, f"a mapping of merge weights {list(WEIGHT_NAMES)}"),
            f"{f}.weights", set(WEIGHT_NAMES))
        weights = MergeWeights(**{
            k: r.number(w.get(k, 0.0), f"{f}.weights.{k}", "merge weight", nonneg=True)
            for k in WEIGHT_NAMES
        })
        if t + duration > MAX_DURATION:
            raise r.error(f"{f}.duration", f"phases lasting at most {MAX_DURATION:g} s in all", obj["duration"])
        phases.append(Phase(name=name, duration=duration, weights=weights, start=t))
        t += duration
    return tuple(phases)


def _parse_obstacles(r: _Reader, value: Any) -> tuple[Obstacle, ...]:
    if value is None:
        return ()
    if not isinstance(value, list):
        raise r.error("obstacles", "a list of obstacles", value)
    out = []
    names = set()
    for i, item in enumerate(value):
        f = f"obstacles[{i}]"
        obj = r.mapping(item, f, {"name", "shape", "size", "events"})
        name = r.text(obj.get("name", f"obstacle_{i}"), f"{f}.name", "obstacle name")
        if name in names:
            raise r.error(f"{f}.name", "a name not used by another obstacle", name)
        names.add(name)
        shape = cast(ObstacleShape, r.choice(r.require(obj, "shape", f, "'box' or 'sphere'"), f"{f}.shape",
                                             ("box", "sphere")))
        raw_size = r.require(obj, "size", f, "a radius (sphere) or 3 half extents (box) in m")
        if shape == "sphere":
            size: tuple[float, ...] = (r.number(raw_size, f"{f}.size", "sphere radius", positive=True, unit="m"),)
        else:
            size = r.vector(raw_size, f"{f}.size", 3, positive=True)
        events = r.require(obj, "events", f, "a list of events (appear, move, vanish)")
        if not isinstance(events, list) or not events:
            raise r.error(f"{f}.events", "a non-empty list of events, the first an 'appear'", events)
        parsed = []
        present = False
        t_last = -math.inf
        for j, ev in enumerate(events):
            fe = f"{f}.events[{j}]"
            e = r.mapping(ev, fe, {"t", "action", "position", "velocity", "ahead_of_hand"})
            t = r.number(r.require(e, "t", fe, "a time in s"), f"{fe}.t", "event time", nonneg=True, unit="s")
            if t <= t_last:
                raise r.error(f"{fe}.t", f"event times strictly increasing (after {t_last} s)", e["t"])
            t_last = t
            action = r.choice(r.require(e, "action", fe, f"one of {list(ACTIONS)}"), f"{fe}.action", ACTIONS)
            position = velocity = None
            if action == "appear":
                if present:
                    raise r.error(f"{fe}.action", "'move' or 'vanish' (the obstacle is already present)", action)
                ahead = None
                if e.get("ahead_of_hand") is not None:
                    if e.get("position") is not None:
                        raise r.error(fe, "either 'position' (m) or 'ahead_of_hand' (m) for an appear, not both", ev)
                    ahead = r.number(e["ahead_of_hand"], f"{fe}.ahead_of_hand",
                                     "gap to the leading hand", nonneg=True, unit="m")
                else:
                    position = r.vector(r.require(e, "position", fe, "a position [x, y, z] in m"), f"{fe}.position", 3)
                if e.get("velocity") is not None:
                    velocity = r.vector(e["velocity"], f"{fe}.velocity", 3, unit="m/s")
                present = True
            elif action == "move":
                if not present:
                    raise r.error(f"{fe}.action", "'appear' first (the obstacle is not present)", action)
                has_p, has_v = e.get("position") is not None, e.get("velocity") is not None
                if has_p == has_v:
                    raise r.error(fe, "exactly one of 'position' (m) or 'velocity' (m/s) for a move", ev)
                if has_p:
                    position = r.vector(e["position"], f"{fe}.position", 3)
                else:
                    velocity = r.vector(e["velocity"], f"{fe}.velocity", 3, unit="m/s")
            else:
                if not present:
                    raise r.error(f"{fe}.action", "'appear' first (the obstacle is not present)", action)
                if e.get("position") is not None or e.get("velocity") is not None:
                    raise r.error(fe, "no position or velocity for a vanish", ev)
                present = False
            if action != "appear" and e.get("ahead_of_hand") is not None:
                raise r.error(f"{fe}.ahead_of_hand", "ahead_of_hand only on an 'appear' event", e["ahead_of_hand"])
            parsed.append(ObstacleEvent(t=t, action=action, position=position, velocity=velocity,  # type: ignore[arg-type]
                                        ahead_of_hand=ahead if action == "appear" else None))
        out.append(Obstacle(name=name, shape=shape, size=size, events=tuple(parsed)))
    return tuple(out)


def _parse_rollouts(r: _Reader, value: Any, obstacle_names: set[str]) -> tuple[Rollout, ...]:
    if not isinstance(value, list) or not value:
        raise r.error("rollouts", "a non-empty list of roll-outs (object_frame_only)", value)
    out = []
    for i, item in enumerate(value):
        f = f"rollouts[{i}]"
        obj = r.mapping(item, f, {"name", "start", "goal", "duration", "obstacles"})
        name = r.text(r.require(obj, "name", f, "a roll-out name"), f"{f}.name", "roll-out name")
        start = r.vector(r.require(obj, "start", f, "a position [x, y, z] in m"), f"{f}.start", 3)
        goal = r.vector(r.require(obj, "goal", f, "a position [x, y, z] in m"), f"{f}.goal", 3)
        duration = r.number(r.require(obj, "duration", f, "a positive number in s"),
                            f"{f}.duration", "", positive=True, unit="s")
        if duration > MAX_DURATION:
            raise r.error(f"{f}.duration", f"at most {MAX_DURATION:g} s", obj["duration"])
        used = obj.get("obstacles") or []
        if not isinstance(used, list):
            raise r.error(f"{f}.obstacles", "a list of obstacle names", used)
        for j, n in enumerate(used):
            if n not in obstacle_names:
                raise r.error(f"{f}.obstacles[{j}]", f"one of the task's obstacles {sorted(obstacle_names)}", n)
        out.append(Rollout(name=name, start=start, goal=goal, duration=duration, obstacles=tuple(used)))  # type: ignore[arg-type]
    return tuple(out)


def parse_task(raw: Any, source: str = "<task>") -> Task:
    """Validate a task mapping (already loaded from YAML) into a :class:`Task`."""
    r = _Reader(source)
    obj = r.mapping(raw, "", _TOP_LEVEL) if isinstance(raw, dict) else None
    if obj is None:
        raise r.error("(document)", "a mapping of task fields", raw)
    name = r.text(r.require(obj, "name", "", "the task's name"), "name", "task name")
    kind = r.choice(r.require(obj, "kind", "", f"one of {list(KINDS)}"), "kind", KINDS)
    description = obj.get("description", "")
    if not isinstance(description, str):
        raise r.error("description", "text", description)
    seed = r.integer(obj.get("seed", 0), "seed")
    rate = r.number(obj.get("control_rate", 100), "control_rate", "controller ticks per second",
                    positive=True, unit="Hz")
    step = r.number(obj.get("physics_step", 0.001), "physics_step", "", positive=True, unit="s")
    if step > 0.01 or step < MIN_PHYSICS_STEP:
        raise r.error("physics_step", f"between {MIN_PHYSICS_STEP} and 0.01 s", obj["physics_step"])
    if not MIN_CONTROL_RATE <= rate <= MAX_CONTROL_RATE:
        raise r.error("control_rate", f"between {MIN_CONTROL_RATE:g} and {MAX_CONTROL_RATE:g} Hz",
                      obj.get("control_rate", 100))
    ratio = (1.0 / rate) / step
    if ratio < 1.0 - 1e-9 or abs(ratio - round(ratio)) > 1e-6:
        raise r.error("control_rate",
                      "a control period (1/control_rate) that is a whole multiple of "
                      f"physics_step = {step} s",
                      obj.get("control_rate", 100))
    force_sensing = r.boolean(obj.get("force_sensing", True), "force_sensing")
    skills = _parse_skills(r, r.require(obj, "skills", "", "a mapping of skill names"))
    table = _parse_table(r, obj.get("table", {}))
    parcel = _parse_parcel(r, r.require(obj, "parcel", "", "a mapping with size, mass, start"))
    goal = r.pose(r.require(obj, "goal", "", "a pose {position: [x, y, z]}"), "goal")
    obstacles = _parse_obstacles(r, obj.get("obstacles"))
    phases: tuple[Phase, ...] = ()
    rollouts: tuple[Rollout, ...] = ()
    if kind == "object_frame_only":
        for i, ob in enumerate(obstacles):
            if any(e.ahead_of_hand is not None for e in ob.events):
                raise r.error(f"obstacles[{i}].events", "positions for kind 'object_frame_only' (no hand to be "
                              "ahead of)", "ahead_of_hand")
        if "phases" in obj:
            raise r.error("phases", "no phases for kind 'object_frame_only' (it has rollouts)", obj["phases"])
        rollouts = _parse_rollouts(r, r.require(obj, "rollouts", "", "a list of roll-outs"),
                                   {o.name for o in obstacles})
    else:
        if "rollouts" in obj:
            raise r.error("rollouts", f"no rollouts for kind '{kind}' (it has phases)", obj["rollouts"])
        phases = _parse_phases(r, r.require(obj, "phases", "", f"a list of phases in the order {list(PHASES)}"))
        if "transport" not in [p.name for p in phases]:
            raise r.error("phases", f"a 'transport' phase for kind '{kind}'", [p.name for p in phases])
        if force_sensing and skills.grasp_force is None:
            raise r.error("skills.grasp_force", "a force grasp skill name when force_sensing is true", None)
        if not force_sensing and skills.grasp_distance is None:
            raise r.error("skills.grasp_distance", "a distance grasp skill name when force_sensing is false", None)
        if table is not None:
            bottom = parcel.start.position[2] - parcel.size[2] / 2
            if abs(bottom - table.top) > RESTING_TOLERANCE:
                raise r.error(
                    "parcel.start.position",
                    "the parcel resting on the table: z = table.top + size_z/2 = "
                    f"{table.top + parcel.size[2] / 2:.4f} m (within {RESTING_TOLERANCE} m)",
                    list(parcel.start.position),
                )
            if kind == "pick_and_place":
                bottom = goal.position[2] - parcel.size[2] / 2
                if abs(bottom - table.top) > RESTING_TOLERANCE:
                    raise r.error(
                        "goal.position",
                        f"a place on the table: z = {table.top + parcel.size[2] / 2:.4f} m "
                        f"(within {RESTING_TOLERANCE} m)",
                        list(goal.position),
                    )
    from qpdual.sim.faults import parse_faults

    faults = parse_faults(obj.get("faults"), source)
    campaign = _parse_campaign(r, obj["campaign"]) if obj.get("campaign") is not None else None
    return Task(
        name=name, kind=kind, source=source, seed=seed, control_rate=rate, physics_step=step,
        force_sensing=force_sensing, skills=skills, parcel=parcel, goal=goal, table=table,
        phases=phases, obstacles=obstacles, rollouts=rollouts, description=description,
        faults=faults, campaign=campaign,
    )


def _parse_campaign(r: _Reader, value: Any) -> CampaignSection:
    from qpdual.sim.campaign import RANGE_UNITS, SCALAR_SETTINGS

    obj = r.mapping(value, "campaign", {"ranges", "unranged"})
    unranged = r.choice(obj.get("unranged", "keep"), "campaign.unranged", ("keep", "default"))
    raw = obj.get("ranges") or {}
    ranges = r.mapping(raw, "campaign.ranges", set(RANGE_UNITS))
    out: list[tuple[str, Any]] = []
    for name, v in ranges.items():
        f = f"campaign.ranges.{name}"
        unit, low, high = RANGE_UNITS[name]
        bounds = (f" in {unit}" if unit else "") + (f", within [{low:g}, {high:g}]" if low is not None else "")
        if name in SCALAR_SETTINGS:
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (low <= float(v) <= high):
                raise r.error(f, f"a number{bounds}", v)
            out.append((name, float(v)))
            continue
        expected = f"a range [lo, hi] with lo <= hi{bounds}"
        if not isinstance(v, list) or len(v) != 2:
            raise r.error(f, expected, v)
        lo, hi = (r.number(x, f"{f}[{i}]", "", unit=unit) for i, x in enumerate(v))
        if lo > hi or (low is not None and not (low <= lo and hi <= high)):
            raise r.error(f, expected, v)
        out.append((name, (lo, hi)))
    return CampaignSection(ranges=tuple(out), unranged=unranged)


def load_task(path: str | os.PathLike[str]) -> Task:
    """Load and validate a task file (YAML, ``yaml.safe_load``: no Python tags).

    A bare name (``pick_and_place``) is looked up among the bundled tasks.
    """
    p = Path(path)
    if not _exists(p) and p.suffix == "" and len(p.parts) == 1:
        p = tasks_dir() / f"{p.name}.yaml"
    source = str(path) if _exists(Path(path)) else str(p)
    if not _exists(p) or not p.is_file():
        raise TaskError(source, "(file)", "an existing task file (YAML)", str(path))
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise TaskError(source, "(file)", "a readable UTF-8 text file", type(exc).__name__) from None
    return loads_task(text, source)


def _exists(p: Path) -> bool:
    try:
        return p.exists()
    except (OSError, ValueError):  # a name too long for the file system, a NUL byte
        return False


def loads_task(text: str, source: str = "<task>") -> Task:
    """Parse and validate task YAML text."""
    try:
        raw = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise TaskError(source, "(document)", f"plain YAML (safe_load: no Python tags){where}", problem) from None
    return parse_task(raw, source)


def bundled_tasks() -> list[Path]:
    """The task files shipped in ``tasks/``."""
    return sorted(tasks_dir().glob("*.yaml"))


def task_skill_names(task: Task) -> list[str]:
    """The library skills ``task`` names, in role order (task dynamics, obstacle avoidance,
    force grasp, distance grasp)."""
    s = task.skills
    return [n for n in (s.task_dynamics, s.obstacle_avoidance, s.grasp_force, s.grasp_distance) if n]


def load_skills(task: Task, library: Any) -> dict[str, Any]:
    """The task's skills by role, loaded from ``library`` (a
    :class:`~qpdual.skills.library.SkillLibrary`); absent roles are ``None``."""
    s = task.skills
    return {
        "task_dynamics": library.load(s.task_dynamics),
        "obstacle_avoidance": library.load(s.obstacle_avoidance) if s.obstacle_avoidance else None,
        "grasp_force": library.load(s.grasp_force) if s.grasp_force else None,
        "grasp_distance": library.load(s.grasp_distance) if s.grasp_distance else None,
    }
