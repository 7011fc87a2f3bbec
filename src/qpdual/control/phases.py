r"""The phase sequencer: a two-hand pick-and-place as per-phase eq:merge weights, scene-free.

:class:`PhaseSequencer` is what a stack embeds to run a task's phases on its own robot,
simulated or real: it owns the skills as controller sources
(:mod:`qpdual.dual_arm.rollout`), the :class:`~qpdual.control.controller.DualArmController`,
the per-phase merge weights and the safe stop, and each tick maps the measured (or
commanded) joint state and the sensors to a joint command:

    ``step(t, q, dq, sensors) -> (command, status, phase)``

It imports no simulator: the MuJoCo closed loop (:class:`qpdual.sim.closed_loop.ClosedLoop`)
and the ROS 2 controller node (:class:`qpdual.ros2.sequencer.TaskSequencer`) both drive
one, and only sense, integrate and record around it.

Phases (each one at most once, in this order; a task uses a subsequence), with the weights
of eq:merge set on entry (:math:`w_{td}`, :math:`w_{oa}`: the task's ``task_dynamics`` and
``obstacle_avoidance``; :math:`w_{gm}`: its ``grasp_maintenance``):

================ ======================================================== ================================
phase            skills                                                   weights (absolute; relative)
================ ======================================================== ================================
``approach``     opening motion closes the hands by :math:`2 g` over it    :math:`(0, 0);\ (w_{gm}, 1)`
``grasp``        the grasp regulator builds the squeeze                     :math:`(0, 0);\ (w_{gm}, 0)`
``transport``    DMP from the held pose to the goal (+ :data:`PLACE_HEIGHT` :math:`(w_{td}, 0);\ (w_{gm}, 0)`,
                 when a place follows), obstacle coupling :math:`w_{oa}`
``place``        the DMP's goal lowered onto the goal                       as transport
``release``      DMP halted; the hands open by :math:`2 g`                  :math:`(0, 0);\ (w_{gm}, 1)`
``retreat``      the open hands move by the retreat displacement            :math:`(0, 1);\ (w_{gm}, 0)`
================ ======================================================== ================================

(absolute: transport DMP, retreat motion; relative: grasp regulator, scripted opening;
:math:`g` = :data:`PREGRASP_GAP`.)

Safe stop (:meth:`PhaseSequencer.safe_stop`): the absolute skills halt (zero object twist,
so the hands hold their references), the grasp keeps squeezing with its current weight, the
scripted opening stops; no later phase is entered. Recorded once, the first reason wins.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, MutableMapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from qpdual.control.config import ControllerConfig
from qpdual.control.controller import (
    Command,
    ControlStatus,
    DualArmController,
    Grasp,
    StatusCode,
)
from qpdual.control.outcome import RunRefused, SafeStop
from qpdual.control.reachability import Convergence, converge_to, grasp_for
from qpdual.dual_arm.grasp_regulation import (
    FORCE_LEFT_KEY,
    FORCE_RIGHT_KEY,
    LOAD_KEY,
    SLIP_KEY,
    ForceReadingCheck,
    GripModel,
    LoadAwareGrasp,
)
from qpdual.dual_arm.merge import MergeWeights
from qpdual.dual_arm.rollout import (
    DISTANCE_KEY,
    FORCE_KEY,
    DMPObjectSkill,
    LinearObjectMotion,
    OpeningMotion,
)
from qpdual.dual_arm.skill_sources import GraspMaintenance
from qpdual.robot.description import RobotDescription, load_robot

#: Palms start this far (m) off the parcel's sides, and open this far on release.
PREGRASP_GAP = 0.03
#: The retreat moves the open hands this far (m, root frame): back toward the robot and up
#: (4 cm back took the outer hand out of reach for goals near the side of the workspace:
#: 13 of 200 campaign scenes stopped there).
RETREAT_DISPLACEMENT = (0.02, 0.0, 0.02)
#: The transport ends this far (m) above a goal on the table; the place phase lowers it.
PLACE_HEIGHT = 0.005
#: A phase target (goal, retreat) whose grasp the hands cannot reach within this (m) before
#: the run is out of reach: the run is refused (half the goal tolerance of the metrics).
TARGET_TOLERANCE = 0.005
#: The phases a sequencer knows, in the only order they may come.
PHASES = ("approach", "grasp", "transport", "place", "release", "retreat")
#: Phases in which the hands hold the parcel (the parcel is declared to the controller).
HOLDING_PHASES = ("grasp", "transport", "place")


class PhaseLike(Protocol):
    """A phase: its name (one of :data:`PHASES`), duration (s) and merge weights
    (``qpdual.sim.tasks.Phase`` is one; :class:`PhaseSpec` is the plain one)."""

    @property
    def name(self) -> str: ...
    @property
    def duration(self) -> float: ...
    @property
    def weights(self) -> MergeWeights: ...


#: A phase's eq:merge weights (:class:`qpdual.dual_arm.merge.MergeWeights`, the task files'
#: too).
PhaseWeights = MergeWeights


@dataclass(frozen=True)
class PhaseSpec:
    """A phase as plain data (see :class:`PhaseLike`)."""

    name: str
    duration: float
    weights: PhaseWeights = PhaseWeights()


@dataclass(frozen=True)
class ScheduledPhase:
    """A phase on the sequencer's clock: it runs for ``start <= t < end`` (s)."""

    name: str
    start: float
    end: float
    weights: MergeWeights

    @property
    def duration(self) -> float:
        return self.end - self.start


class UnreachableStart(RunRefused):
    """The parcel's start is outside the two-hand grasp's reachable workspace."""

    def __init__(self, source: str, message: str) -> None:
        super().__init__(source, "parcel.start", "unreachable_start", message)


def controller_stop_reason(culprits: tuple[str, ...]) -> str:
    """The :data:`~qpdual.control.outcome.STOP_REASONS` key of a controller SAFE_STOP."""
    if "solver" in culprits:
        return "solver_failure"
    if "infeasible" in culprits:
        return "infeasible"
    return "controller_safe_stop"


class StatusWatch:
    """The runtime stops the controller's own status calls for: a hand out of reach of its
    reference (``TRACKING_DEGRADED``) for ``stop_on_unreachable`` s, or the controller's
    ``SAFE_STOP`` (no usable QP solution: it brakes) for ``stop_on_controller_stop`` s, both
    in consecutive ticks of ``dt`` s. Shorter outages are ridden through."""

    def __init__(self, dt: float, stop_on_unreachable: float, stop_on_controller_stop: float) -> None:
        self.dt = float(dt)
        self.stop_on_unreachable = float(stop_on_unreachable)
        self.stop_on_controller_stop = float(stop_on_controller_stop)
        self.degraded_ticks = 0
        self.braking_ticks = 0

    def update(self, status: ControlStatus) -> tuple[str, str, tuple[str, ...]] | None:
        """Count this tick's status; ``(reason, detail, culprits)`` once a stop is due."""
        code = status.code
        self.degraded_ticks = self.degraded_ticks + 1 if code == StatusCode.TRACKING_DEGRADED else 0
        self.braking_ticks = self.braking_ticks + 1 if code == StatusCode.SAFE_STOP else 0
        if self.degraded_ticks * self.dt >= self.stop_on_unreachable - 1e-9:
            return "unreachable", f"{status.message} for {self.degraded_ticks * self.dt:.2f} s", status.culprits
        if self.braking_ticks * self.dt >= self.stop_on_controller_stop - 1e-9:
            return (controller_stop_reason(status.culprits),
                    f"controller SAFE_STOP for {self.braking_ticks * self.dt:.2f} s: {status.message}",
                    status.culprits)
        return None


class PhaseSequencer:
    """A task's phases, skills and controller, driven tick by tick (see the module doc).

    Parameters
    ----------
    phases
        The phases in order (:class:`PhaseLike`: name, duration s, merge weights); their
        clock starts at ``t = 0``.
    skills
        The loaded skills by role: ``task_dynamics`` (a 3-D position DMP, or a pose DMP whose
        position part is used), ``obstacle_avoidance`` (or ``None``), ``grasp_force`` and
        ``grasp_distance`` (the one the sensing uses must be there).
    start_position, goal_position
        The parcel's centre at the start and the goal (3,), m, root frame.
    parcel_size
        The parcel's full size (3,) m, box axes; ``size[1]`` is its width along the grasp
        axis.
    grip
        The grip the load-aware grasp regulator assumes (:class:`GripModel`).
    force_sensing
        Whether the grasp regulator gets the palms' forces (``eq:grasp_m``) or regulates the
        commanded distance (``eq:grasp_m_d``).
    config
        The controller's settings.
    robot
        The robot (name, description file, description or ``None`` for ``icub``).
    reading_check
        The palm-force checks (default :class:`ForceReadingCheck`'s).
    max_obstacles
        Obstacle slots of the transport DMP's avoidance coupling.
    check_targets
        Check before the run that the goal and the retreat are within reach
        (:meth:`check_phase_targets`): refuse the task if not, shorten the retreat if only it
        is too far. Off: :data:`RETREAT_DISPLACEMENT` as it is.
    validate_grip
        Called with ``grip`` once the start posture is found (a caller's refusal of a load
        its arms cannot hold, raised in the same order as before the split).
    source
        The task file (or caller) named in refusals.

    Raises
    ------
    UnreachableStart
        The pre-grasp posture is out of reach.
    RunRefused
        A phase target is out of reach (``unreachable_goal``), or the QP failed while a
        posture was found (``solver_failure``).
    """

    def __init__(self, phases: Sequence[PhaseLike], skills: Mapping[str, Any], *,
                 start_position: Sequence[float], goal_position: Sequence[float],
                 parcel_size: Sequence[float], grip: GripModel, force_sensing: bool,
                 config: ControllerConfig, robot: Any = None,
                 reading_check: ForceReadingCheck | None = None, max_obstacles: int = 1,
                 check_targets: bool = True,
                 validate_grip: Callable[[GripModel], None] | None = None,
                 source: str = "phases") -> None:
        self.source = source
        self.schedule = _schedule(phases, source)
        self.names = tuple(p.name for p in self.schedule)
        robot = load_robot(robot)
        self.robot: RobotDescription = robot
        self.config = config
        self.dt = float(config.dt)
        self.force_sensing = bool(force_sensing)
        self.goal = np.asarray(goal_position, dtype=float).reshape(3)
        self.parcel_size = np.asarray(parcel_size, dtype=float).reshape(3)
        self.half_width = float(self.parcel_size[1]) / 2
        centre = np.asarray(start_position, dtype=float).reshape(3)
        dmp = skills["task_dynamics"]
        dmp = getattr(dmp, "position", dmp)  # a pose DMP: its position part

        # Pre-grasp posture: palms facing, PREGRASP_GAP off the parcel's sides, found by the
        # controller itself from the nominal pose (so it respects its limits and margins).
        self.grasp: Grasp = grasp_for(centre, 2.0 * (self.half_width + PREGRASP_GAP), robot=robot)
        start = converge_to(self.grasp, robot.nominal.copy(), lock_torso=config.lock_torso,
                            ticks=400, config=config, robot=robot)
        self._refuse_solver_failure(start, "finding the pre-grasp posture")
        if start.position_error > 1e-3:
            locked = " with the torso locked (option lock_torso)" if config.lock_torso else ""
            raise UnreachableStart(
                source, f"the pre-grasp of a parcel at {_mm3(centre)} is out of the reach of robot "
                f"{robot.name!r}{locked} "
                f"(hands {1e3 * start.position_error:.1f} mm short); see 'qpdual reachability"
                f"{' --lock-torso' if config.lock_torso else ''}'")
        if validate_grip is not None:
            validate_grip(grip)
        #: the start (pre-grasp) posture, (n,) rad
        self.q_start: np.ndarray = start.q
        #: the retreat's displacement (m, root frame), shortened when the full one is out of reach
        self.retreat_displacement = (self.check_phase_targets() if check_targets
                                     else np.asarray(RETREAT_DISPLACEMENT, dtype=float))

        # Skills as controller sources (dual_arm.rollout).
        self.transport = DMPObjectSkill(dmp, skills.get("obstacle_avoidance"), max_obstacles=max(1, max_obstacles))
        self.retreat = LinearObjectMotion()
        self.opening = OpeningMotion()
        force_skill, distance_skill = skills.get("grasp_force"), skills.get("grasp_distance")
        if self.force_sensing and force_skill is None:
            raise ValueError(f"{source}: force sensing is on but no grasp_force skill is loaded")
        if not self.force_sensing and distance_skill is None:
            raise ValueError(f"{source}: force sensing is off but no grasp_distance skill is loaded")
        # eq:grasp_m with a load-aware squeeze, eq:grasp_m_d as its measured fallback
        self.grasp_regulator = LoadAwareGrasp(force_skill, distance_skill, grip, dt=self.dt,
                                              force_sensing=self.force_sensing,
                                              check=reading_check if reading_check is not None else ForceReadingCheck())
        #: the grasp skill's force set-point (N), or ``None`` without a force skill
        self.desired_force = float(force_skill.F_d) if force_skill is not None else None
        self.grasp_skill = GraspMaintenance(self.grasp_regulator)
        self.scripted = GraspMaintenance(self.opening)
        self.controller = DualArmController(
            grasp=self.grasp,
            skills=[(self.transport, 0.0), (self.retreat, 0.0), (self.grasp_skill, 0.0), (self.scripted, 0.0)],
            config=config, robot=robot,
        )
        # The parcel for the QP's obstacle clearance: held with the left palm on its side.
        palm_on_parcel = self.grasp.left_in_object.copy()
        palm_on_parcel[1, 3] = -self.half_width
        self.controller.set_parcel(self.parcel_size, np.linalg.inv(palm_on_parcel))
        self._parcel_kinematics = _ReferenceHand(robot, robot.hand_frame("left"))
        #: ``None`` while running; the :class:`~qpdual.control.outcome.SafeStop` after a safe stop.
        self.stopped: SafeStop | None = None
        #: the phase entered last (``None`` before the first tick; frozen by a safe stop)
        self.phase: str | None = None

    # ------------------------------------------------------------------ before the run
    def check_phase_targets(self) -> np.ndarray:
        """Refuse a task whose phase targets are out of reach, before the robot moves.

        The controller is run kinematically (as for the start) from the pre-grasp posture to
        the grasp of the parcel at the goal (just above it when a place phase follows), and
        for a retreat, to the opened hands moved by :data:`RETREAT_DISPLACEMENT`. A goal the
        hands cannot reach within :data:`TARGET_TOLERANCE` raises
        :class:`~qpdual.control.outcome.RunRefused` (``unreachable_goal``, field
        ``goal.position``). A retreat out of reach is shortened (half, then none: the hands
        only open) rather than refused: the parcel is already placed by then. Returns the
        retreat displacement to use (m, root frame)."""
        names, goal, config, robot = set(self.names), self.goal, self.config, self.robot
        if "transport" in names:
            target = goal + ([0.0, 0.0, PLACE_HEIGHT] if "place" in names else 0.0)
            reach = converge_to(grasp_for(target, 2.0 * self.half_width, robot=robot), self.q_start,
                                lock_torso=config.lock_torso, ticks=400, config=config, robot=robot)
            self._refuse_solver_failure(reach, "checking the goal's reach")
            if reach.position_error > TARGET_TOLERANCE:
                raise RunRefused(
                    self.source, "goal.position", "unreachable_goal",
                    f"the grasp of the parcel at the goal {_mm3(target)} is out of the reach of "
                    f"robot {robot.name!r} (hands {1e3 * reach.position_error:.1f} mm short); "
                    "see 'qpdual reachability'")
            q_goal = reach.q
        else:
            q_goal = self.q_start
        displacement = np.asarray(RETREAT_DISPLACEMENT, dtype=float)
        if "retreat" not in names:
            return displacement
        open_width = 2.0 * (self.half_width + PREGRASP_GAP)
        for scale in (1.0, 0.5, 0.0):
            reach = converge_to(grasp_for(goal + scale * displacement, open_width, robot=robot),
                                q_goal, lock_torso=config.lock_torso, ticks=400, config=config, robot=robot)
            if reach.position_error <= TARGET_TOLERANCE:
                return scale * displacement
        raise RunRefused(self.source, "goal.position", "unreachable_goal",
                         f"the hands cannot open around the parcel at the goal {_mm3(goal)} (hands "
                         f"{1e3 * reach.position_error:.1f} mm short of the release pose)")

    def _refuse_solver_failure(self, result: Convergence, doing: str) -> None:
        """A QP that failed while a posture was being found is a solver failure, not a pose
        out of reach: refuse the run as such."""
        status = result.worst_status
        if status.code == StatusCode.SAFE_STOP:
            raise RunRefused(self.source, "backend", "solver_failure",
                             f"the QP solver failed while {doing} ({status.message}); the run was not started")

    # ------------------------------------------------------------------ phases
    @property
    def duration(self) -> float:
        """The phases' total duration (s)."""
        return self.schedule[-1].end

    def phase_at(self, t: float) -> ScheduledPhase:
        """The phase running at time ``t`` (the last one after the end)."""
        for p in self.schedule:
            if t < p.end:
                return p
        return self.schedule[-1]

    def set_weights(self, transport: float, avoidance: float, retreat: float, grasp: float, scripted: float) -> None:
        """eq:merge weights: absolute (transport DMP, retreat motion), relative (grasp
        regulator, scripted opening), and the transport's obstacle-coupling weight."""
        self.controller.set_weights(absolute=(transport, retreat), relative=(grasp, scripted))
        self.transport.avoidance_weight = avoidance

    def enter_phase(self, name: str, t: float) -> None:
        """Schedule the skills of phase ``name`` at time ``t`` (s) and set its weights
        (module doc's table)."""
        phase = next((p for p in self.schedule if p.name == name), None)
        if phase is None:
            raise KeyError(f"{self.source}: no phase {name!r} (phases: {list(self.names)})")
        w = phase.weights
        self.phase = name
        if name == "approach":
            self.opening.schedule(t, -PREGRASP_GAP * 2, phase.duration)
            self.set_weights(0.0, 0.0, 0.0, w.grasp_maintenance, 1.0)
        elif name == "grasp":
            self.set_weights(0.0, 0.0, 0.0, w.grasp_maintenance, 0.0)
        elif name == "transport":
            start, _ = self.controller.object_reference
            goal = self.goal
            if "place" in self.names:
                # carry to just above the goal; the place phase sets the parcel down
                goal = goal + [0.0, 0.0, PLACE_HEIGHT]
            self.transport.start(t, start, goal, phase.duration)
            self.set_weights(w.task_dynamics, w.obstacle_avoidance, 0.0, w.grasp_maintenance, 0.0)
        elif name == "place":
            self.transport.set_goal(self.goal)
            self.set_weights(w.task_dynamics, w.obstacle_avoidance, 0.0, w.grasp_maintenance, 0.0)
        elif name == "release":
            self.transport.stop()
            self.opening.schedule(t, PREGRASP_GAP * 2, phase.duration)
            self.set_weights(0.0, 0.0, 0.0, w.grasp_maintenance, 1.0)
        elif name == "retreat":
            self.retreat.schedule(t, self.retreat_displacement, phase.duration)
            self.set_weights(0.0, 0.0, 1.0, w.grasp_maintenance, 0.0)

    def advance(self, t: float) -> str | None:
        """Enter the phase running at ``t`` (s) if it is not the current one and no safe stop
        happened; returns its name when one was entered, else ``None``."""
        name = self.phase_at(t).name
        if name == self.phase or self.stopped is not None:
            return None
        self.enter_phase(name, t)
        return name

    @property
    def holding(self) -> bool:
        """The current phase holds the parcel (:data:`HOLDING_PHASES`)."""
        return self.phase in HOLDING_PHASES

    def safe_stop(self, t: float, reason: str, detail: str = "", culprits: tuple[str, ...] = ()) -> None:
        """Stop where the robot is: the absolute skills halt, the grasp keeps squeezing,
        the hands hold their references. Recorded once (the first reason wins) as
        :attr:`stopped` (``reason``: a key of
        :data:`~qpdual.control.outcome.STOP_REASONS`)."""
        if self.stopped is not None:
            return
        phase = self.phase_at(t).name if self.phase is None else self.phase
        self.stopped = SafeStop(reason=reason, t=float(t), phase=phase, detail=detail, culprits=tuple(culprits))
        self.transport.stop()
        grasp_weight = self.controller.relative[0][1]
        self.set_weights(0.0, 0.0, 0.0, grasp_weight, 0.0)

    # ------------------------------------------------------------------ one tick
    def declare_parcel(self, q_ref: np.ndarray, parcel_pose: np.ndarray) -> None:
        """Tell the controller where the held parcel is: its measured pose ``parcel_pose``
        (4x4, root frame) in the left hand of the reference ``q_ref`` (the frame the
        clearance rows attach it to). The grasp's planned pose is off by the servos'
        compression and the parcel's sag in the palms (the real corners up to 2.8 mm
        outside it on the bundled scene, 4.6 mm with a 0.6 kg parcel, measured), so the
        rows would not keep the real parcel clear."""
        hand = self._parcel_kinematics.pose(q_ref)
        self.controller.set_parcel(self.parcel_size, np.linalg.solve(hand, parcel_pose))

    def step(self, t: float, q: np.ndarray, dq: np.ndarray, sensors: MutableMapping[str, Any]
             ) -> tuple[Command, ControlStatus, str]:
        """One control tick at ``t`` (s): enter the phase due (:meth:`advance`), set the
        grasp distance :math:`D_r` the distance skill reads (``sensors[DISTANCE_KEY]``: half
        the reference hands' distance) and step the controller from ``q``, ``dq`` (the
        joint reference the controller plans on, (n,) rad and rad/s). Returns the command,
        the controller's status and the phase name."""
        self.advance(t)
        refs = self.controller.references
        sensors[DISTANCE_KEY] = 0.5 * float(np.linalg.norm(refs.right_position - refs.left_position))
        command, status = self.controller.step(q, dq, sensors, t)
        return command, status, self.phase  # type: ignore[return-value]


def set_palm_forces(sensors: MutableMapping[str, Any], forces: Sequence[float] | np.ndarray,
                    force_sensing: bool, slip: float = 0.0) -> None:
    """The grasp regulator's sensor keys from the palms' normal forces ``forces`` (2,) N,
    left then right (NaN: lost): each finite one as its palm's key, their mean as
    ``FORCE_KEY`` when both are; a lost reading is an absent key (the controller refuses
    NaN). No load key (no contact force vectors) and ``SLIP_KEY`` = ``slip`` (m). Without
    ``force_sensing`` only the slip key is set. (The MuJoCo loop's
    :class:`qpdual.sim.grasp_io.GraspSensing` fills the same keys, and the load.)"""
    for key in (FORCE_KEY, FORCE_LEFT_KEY, FORCE_RIGHT_KEY, LOAD_KEY):
        sensors.pop(key, None)
    if force_sensing:
        left, right = float(forces[0]), float(forces[1])
        if math.isfinite(left):
            sensors[FORCE_LEFT_KEY] = left
        if math.isfinite(right):
            sensors[FORCE_RIGHT_KEY] = right
        if math.isfinite(left) and math.isfinite(right):
            sensors[FORCE_KEY] = 0.5 * (left + right)
    sensors[SLIP_KEY] = slip


def _schedule(phases: Sequence[PhaseLike], source: str) -> tuple[ScheduledPhase, ...]:
    """The phases on one clock from ``t = 0`` (checked: known names, in order, durations > 0)."""
    if not phases:
        raise ValueError(f"{source}: phases: expected a non-empty sequence of phases in the order {list(PHASES)}")
    out: list[ScheduledPhase] = []
    t, last = 0.0, -1
    for i, p in enumerate(phases):
        if p.name not in PHASES:
            raise ValueError(f"{source}: phases[{i}].name: expected one of {list(PHASES)}, got {p.name!r}")
        order = PHASES.index(p.name)
        if order <= last:
            raise ValueError(f"{source}: phases[{i}].name: expected the order {list(PHASES)}, each at most once; "
                             f"{p.name!r} comes after {PHASES[last]!r}")
        if not p.duration > 0:
            raise ValueError(f"{source}: phases[{i}].duration: expected > 0 s, got {p.duration}")
        last = order
        out.append(ScheduledPhase(p.name, t, t + float(p.duration), p.weights))
        t += float(p.duration)
    return tuple(out)


def _mm3(p: Sequence[float] | np.ndarray) -> str:
    return f"({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) m"


class _ReferenceHand:
    """Forward kinematics of one hand frame (root_link, 4x4) at a reference
    configuration, on its own Pinocchio model and data (the controller's stay untouched)."""

    def __init__(self, robot: RobotDescription, frame: str) -> None:
        import pinocchio as pin

        self._pin = pin
        self.model = robot.build_model()
        self.data = self.model.createData()
        self.frame = self.model.getFrameId(frame)

    def pose(self, q: np.ndarray) -> np.ndarray:
        self._pin.forwardKinematics(self.model, self.data, q)
        return self._pin.updateFramePlacement(self.model, self.data, self.frame).homogeneous
