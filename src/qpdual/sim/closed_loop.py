"""The closed loop: MuJoCo physics driving, and driven by, the embeddable controller.

One control tick (``task.control_rate``, 100 Hz by default, the iCub Cartesian
controller's period) runs the data flow of the paper's roll-out stage:

    MuJoCo contacts/joints -> sensors -> skills -> eq:merge -> QP -> joint commands

and then ``task.physics_steps_per_tick`` physics steps (1 ms each). The controller is the
same :class:`qpdual.control.controller.DualArmController` another stack would embed; this
module is only its consumer.

Actuation. The iCub streams *position-direct* references to stiff joint servos, with
gravity compensated below them; so here: every joint has a position servo (the MJCF's
actuators), the robot's bodies are gravity compensated (``Scene(gravity_compensation=True)``;
the parcel is not: its weight loads the palms), and the controller integrates its own
joint reference :math:`q_{ref} \\leftarrow q_{ref} + \\dot q\\,\\Delta t`, which is what it
plans on. Closing the grasp beyond the parcel's surface then compresses the servos: the
squeeze force is the servo stiffness times that penetration, regulated by the
grasp-maintenance skill on the palms' measured contact force (``eq:grasp_m``) or, without
force sensing, on the commanded distance from the object frame to each contact
(``eq:grasp_m_d``; the measured distance cannot fall below the parcel's half width). The
squeeze follows the parcel's load, and a lost palm force falls back per palm, then on
``eq:grasp_m_d`` with a measured :math:`D_d` (:mod:`qpdual.dual_arm.grasp_regulation`;
the sensors and the iCub's grip in :mod:`qpdual.sim.grasp_io`).

Phases (``task.phases``): *approach* closes the hands from the pre-grasp posture (palms
``PREGRASP_GAP`` off the parcel's sides) onto the parcel; *grasp* lets the
grasp-maintenance skill build the force; *transport* rolls out the task-dynamics DMP from
the parcel's pose to the goal, with the obstacle-avoidance coupling; *place* lets the DMP
converge; *release* opens the hands; *retreat* backs them toward the robot. The merge
weights of each phase come from the task file.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import mujoco
import numpy as np

from qpdual.control.config import ControllerConfig
from qpdual.control.controller import DualArmController, Grasp, StatusCode
from qpdual.dual_arm.skill_sources import GraspMaintenance
from qpdual.dual_arm.grasp_regulation import LoadAwareGrasp
from qpdual.dual_arm.rollout import DISTANCE_KEY, DMPObjectSkill, LinearObjectMotion, OpeningMotion
from qpdual.evaluation.log import RunLog, RunMetadata
from qpdual.robot.description import load_robot
from qpdual.control.reachability import Convergence, converge_to, grasp_for
from qpdual.sim.faults import FaultInjector
from qpdual.sim.outcome import RunRefused, SafeStop
from qpdual.sim.grasp_io import GraspSensing, check_grip, grip_model, reading_check
from qpdual.sim.scene import Scene
from qpdual.sim.sensing import ClearanceMonitor, FaultyForceSensor, ForceFault, PalmContactForce, SlipMonitor
from qpdual.sim.tasks import Task

#: Palms start this far (m) off the parcel's sides, and open this far on release.
PREGRASP_GAP = 0.03
#: The retreat moves the open hands this far (m, root frame): back toward the robot and up
#: (4 cm back took the outer hand out of reach for goals near the side of the workspace:
#: 13 of 200 campaign scenes stopped there).
RETREAT_DISPLACEMENT = (0.02, 0.0, 0.02)
#: The transport ends this far (m) above a goal on the table; the place phase lowers it.
PLACE_HEIGHT = 0.005
#: The parcel counts as dropped when it is this far (m) below the hands' midpoint track.
DROP_DISTANCE = 0.03
#: A phase target (goal, retreat) whose grasp the hands cannot reach within this (m) before
#: the run is out of reach: the run is refused (half the goal tolerance of the metrics).
TARGET_TOLERANCE = 0.005
#: An obstacle displacement faster than this (m/s) between two ticks is a relocation (an
#: event moving it elsewhere), not a motion the controller should give way to.
MAX_OBSTACLE_SPEED = 0.5
#: At most this many obstacle contacts are listed in a run's metadata (all are counted).
MAX_RECORDED_CONTACTS = 50

Progress = Callable[[str, float, float], None]


class UnreachableStart(RunRefused):
    """The parcel's start is outside the two-hand grasp's reachable workspace."""

    def __init__(self, source: str, message: str) -> None:
        super().__init__(source, "parcel.start", "unreachable_start", message)


@dataclass
class RunOptions:
    """How to run a task (the task file says what to do; this says how)."""

    #: Override the task's seed.
    seed: int | None = None
    #: Override the task's force sensing (False: distance-based grasp maintenance).
    force_sensing: bool | None = None
    #: Controller backend and solver.
    backend: str = "pinocchio"
    solver: str = "daqp"
    lock_torso: bool = False
    #: The robot: a bundled name (``icub``, ``icub-official``, ``baxter``), a description
    #: file, a :class:`~qpdual.robot.description.RobotDescription`, or ``None`` (``icub``).
    robot: Any = None
    #: A force-sensor fault (dropout, noise, bias) for robustness tests.
    force_fault: ForceFault | None = None
    #: Faults (qpdual.sim.faults: force dropout/loss/noise/bias, pushes, solver failures),
    #: applied after the task file's own ``faults``; ranges are drawn from the run's seed.
    faults: tuple = ()
    #: Called as ``progress(phase, t, duration)`` once per simulated 0.1 s.
    progress: Progress | None = None
    #: Extra controller settings (keyword arguments of ControllerConfig).
    controller: dict[str, Any] = field(default_factory=dict)
    #: Called as ``on_tick(loop, t)`` every tick before the physics steps (disturbances,
    #: scripted pushes, instrumentation); ``loop.scene`` is the MuJoCo scene.
    on_tick: Callable[["ClosedLoop", float], None] | None = None
    #: Safe stop when the parcel slips this far (m) relative to a palm while held.
    stop_on_slip: float = 0.01
    #: Safe stop when a hand stays out of reach of its reference this long (s).
    stop_on_unreachable: float = 0.3
    #: Check before the run that the goal and the retreat are within reach (refuse the task
    #: if not). Off: the run starts anyway and the runtime stops (``unreachable``) catch it.
    check_targets: bool = True
    #: Safe stop of the run when the controller returns SAFE_STOP (no usable QP solution:
    #: it brakes to rest) this long (s); shorter outages are ridden through, counted in
    #: ``extra["status_ticks"]``.
    stop_on_controller_stop: float = 0.1


@dataclass
class RunResult:
    task: Task
    log: RunLog
    wall_time: float
    sim_time: float
    qpos_trace: np.ndarray  # (N, nq) MuJoCo qpos per tick, for videos
    mocap_trace: np.ndarray  # (N, nmocap, 3) obstacle positions per tick

    @property
    def real_time_factor(self) -> float:
        return self.sim_time / self.wall_time if self.wall_time > 0 else math.inf


class ClosedLoop:
    """A task, its skills and a scene, ready to :meth:`run`.

    ``skills``: the loaded skills by role: ``task_dynamics`` (a 3-D position DMP, or a pose
    DMP whose position part is used), ``obstacle_avoidance`` (or ``None``), ``grasp_force``
    and ``grasp_distance`` (one may be ``None``).
    """

    def __init__(self, task: Task, skills: dict[str, Any], options: RunOptions | None = None) -> None:
        if task.kind == "object_frame_only":
            raise ValueError(f"{task.source}: kind 'object_frame_only' has no robot; use qpdual.sim.object_frame")
        self.task = task
        self.options = options or RunOptions()
        self.force_sensing = task.force_sensing if self.options.force_sensing is None else self.options.force_sensing
        dmp = skills["task_dynamics"]
        dmp = getattr(dmp, "position", dmp)  # a pose DMP: its position part
        self.robot = robot = load_robot(self.options.robot)
        self.scene = Scene(
            parcel=task.parcel.spec(), table=task.table, physics=task.physics(),
            obstacle_slots=max(1, len(task.obstacles)), gravity_compensation=True,
            robot=robot,
        )
        scene = self.scene
        self.dt = task.control_period
        self.n_sub = task.physics_steps_per_tick
        parcel = task.parcel
        self.half_width = parcel.size[1] / 2
        centre = np.asarray(parcel.start.position, dtype=float)

        # Backend "pinocchio": the solver and 16 obstacle rows (8 spheres a box). Backend
        # "placo" takes neither (its own QP solver, no clearance): a non-default solver is
        # passed on for ControllerConfig to refuse, and a task with obstacles is refused.
        options = self.options
        if options.backend == "pinocchio":
            backend_options = {"solver": options.solver, "max_obstacle_rows": 32}
        else:
            backend_options = {"solver": options.solver} if options.solver != "daqp" else {}
            if task.obstacles:
                raise RunRefused(task.source, "obstacles", "unsupported_by_backend",
                                 f"option backend {options.backend!r} keeps no obstacle clearance "
                                 f"({len(task.obstacles)} obstacle(s)); run it with backend 'pinocchio'")
        config = ControllerConfig(dt=self.dt, backend=options.backend, lock_torso=options.lock_torso,
                                  **{**backend_options, **options.controller})
        # Pre-grasp posture: palms facing, PREGRASP_GAP off the parcel's sides, found by the
        # controller itself from the nominal pose (so it respects its limits and margins).
        self.grasp = grasp_for(centre, 2.0 * (self.half_width + PREGRASP_GAP), robot=robot)
        start = converge_to(self.grasp, robot.nominal.copy(), lock_torso=config.lock_torso,
                            ticks=400, config=config, robot=robot)
        _refuse_solver_failure(task, start, "finding the pre-grasp posture")
        if start.position_error > 1e-3:
            locked = " with the torso locked (option lock_torso)" if config.lock_torso else ""
            raise UnreachableStart(
                task.source, f"the pre-grasp of a parcel at {_mm3(centre)} is out of {robot.name}'s reach{locked} "
                f"(hands {1e3 * start.position_error:.1f} mm short); see 'qpdual reachability"
                f"{' --lock-torso' if config.lock_torso else ''}'")
        grip = grip_model(task, scene.contact.torsional_friction, lever=robot.grasp_offset_x)
        check_grip(task, grip)  # RunRefused: a load no allowed squeeze holds
        self.q_start = start.q
        #: the retreat's displacement, shortened before the run when the full one is out of reach
        self.retreat_displacement = (self._check_phase_targets(config) if self.options.check_targets
                                     else np.asarray(RETREAT_DISPLACEMENT, dtype=float))
        scene.reset(self.q_start)

        # Skills as controller sources (dual_arm.rollout).
        self.transport = DMPObjectSkill(dmp, skills.get("obstacle_avoidance"),
                                        max_obstacles=max(1, len(task.obstacles)))
        self.retreat = LinearObjectMotion()
        self.opening = OpeningMotion()
        force_skill, distance_skill = skills.get("grasp_force"), skills.get("grasp_distance")
        if self.force_sensing and force_skill is None:
            raise ValueError(f"{task.source}: force sensing is on but no grasp_force skill is loaded")
        if not self.force_sensing and distance_skill is None:
            raise ValueError(f"{task.source}: force sensing is off but no grasp_distance skill is loaded")
        # eq:grasp_m with a load-aware squeeze, eq:grasp_m_d as its measured fallback (sim.grasp_io)
        self.grasp_regulator = LoadAwareGrasp(force_skill, distance_skill, grip, dt=self.dt,
                                              force_sensing=self.force_sensing, check=reading_check())
        self.grasp_sensing = GraspSensing(self.grasp_regulator, self.force_sensing, scene)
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
        self.controller.set_parcel(parcel.size, np.linalg.inv(palm_on_parcel))
        self._parcel_kinematics = _ReferenceHand(robot, robot.hand_frame("left"))
        self.force_sensor = PalmContactForce.from_scene(scene)
        self.faulty = (FaultyForceSensor(self.force_sensor, self.options.force_fault)
                       if self.options.force_fault is not None else None)
        all_faults = tuple(task.faults) + tuple(self.options.faults)
        self.faults = (FaultInjector(all_faults, task.seed if self.options.seed is None else self.options.seed)
                       if all_faults or any(e.ahead_of_hand is not None for o in task.obstacles for e in o.events)
                       else None)
        if self.faults is not None:
            self.faults.attach(self)
        self.slip = SlipMonitor.from_scene(scene)
        self.clearance = ClearanceMonitor(scene)
        #: Obstacle contacts seen by :meth:`_record_contacts` (the run fails with any).
        self.obstacle_contacts: list[dict[str, Any]] = []
        #: Each present obstacle's velocity (m/s) as the controller is told it.
        self._obstacle_velocity: dict[int, np.ndarray] = {}
        self.obstacle_contact_count = 0
        #: ``None`` while running; the :class:`~qpdual.sim.outcome.SafeStop` after a safe stop.
        self.stopped: SafeStop | None = None
        self._phase_name: str | None = None
        self.skill_names = {
            "task_dynamics": task.skills.task_dynamics,
            **({"obstacle_avoidance": task.skills.obstacle_avoidance} if task.skills.obstacle_avoidance else {}),
            "grasp_maintenance": task.grasp_skill() or "",
        }

    # ------------------------------------------------------------------ before the run
    def _check_phase_targets(self, config: ControllerConfig) -> np.ndarray:
        """Refuse a task whose phase targets are out of reach, before the robot moves.

        The controller is run kinematically (as for the start) from the pre-grasp posture to
        the grasp of the parcel at the goal (just above it when a place phase follows), and
        for a retreat, to the opened hands moved by :data:`RETREAT_DISPLACEMENT`. A goal the
        hands cannot reach within :data:`TARGET_TOLERANCE` raises
        :class:`~qpdual.sim.outcome.RunRefused` (``unreachable_goal``, field
        ``goal.position``). A retreat out of reach is shortened (half, then none: the hands
        only open) rather than refused: the parcel is already placed by then. Returns the
        retreat displacement to use (m, root frame)."""
        task = self.task
        phases = {p.name for p in task.phases}
        goal = np.asarray(task.goal.position, dtype=float)
        holding_width = 2.0 * self.half_width
        if "transport" in phases:
            target = goal + ([0.0, 0.0, PLACE_HEIGHT] if "place" in phases else 0.0)
            reach = converge_to(grasp_for(target, holding_width, robot=self.robot), self.q_start,
                                lock_torso=config.lock_torso, ticks=400, config=config,
                                robot=self.robot)
            _refuse_solver_failure(task, reach, "checking the goal's reach")
            if reach.position_error > TARGET_TOLERANCE:
                raise RunRefused(task.source, "goal.position", "unreachable_goal",
                                 f"the grasp of the parcel at the goal {_mm3(target)} is out of {self.robot.name}'s reach "
                                 f"(hands {1e3 * reach.position_error:.1f} mm short); see 'qpdual reachability'")
            q_goal = reach.q
        else:
            q_goal = self.q_start
        displacement = np.asarray(RETREAT_DISPLACEMENT, dtype=float)
        if "retreat" not in phases:
            return displacement
        open_width = 2.0 * (self.half_width + PREGRASP_GAP)
        for scale in (1.0, 0.5, 0.0):
            reach = converge_to(grasp_for(goal + scale * displacement, open_width, robot=self.robot),
                                q_goal, lock_torso=config.lock_torso, ticks=400, config=config,
                                robot=self.robot)
            if reach.position_error <= TARGET_TOLERANCE:
                return scale * displacement
        raise RunRefused(task.source, "goal.position", "unreachable_goal",
                         f"the hands cannot open around the parcel at the goal {_mm3(goal)} (hands "
                         f"{1e3 * reach.position_error:.1f} mm short of the release pose)")

    # ------------------------------------------------------------------ helpers
    def _set_weights(self, transport: float, avoidance: float, retreat: float, grasp: float, scripted: float) -> None:
        # skills in the order given to the controller: (transport, retreat), (grasp, scripted)
        self.controller.set_weights(absolute=(transport, retreat), relative=(grasp, scripted))
        self.transport.avoidance_weight = avoidance

    def _enter_phase(self, name: str, t: float) -> None:
        task = self.task
        phase = task.phase(name)
        w = phase.weights
        if name == "approach":
            self.opening.schedule(t, -PREGRASP_GAP * 2, phase.duration)
            self._set_weights(0.0, 0.0, 0.0, w.grasp_maintenance, 1.0)
        elif name == "grasp":
            self._set_weights(0.0, 0.0, 0.0, w.grasp_maintenance, 0.0)
        elif name == "transport":
            start, _ = self.controller.object_reference
            tau = phase.duration
            goal = np.asarray(task.goal.position, dtype=float)
            if any(p.name == "place" for p in task.phases):
                # carry to just above the goal; the place phase sets the parcel down
                goal = goal + [0.0, 0.0, PLACE_HEIGHT]
            self.transport.start(t, start, goal, tau)
            self.slip.capture()
            self._set_weights(w.task_dynamics, w.obstacle_avoidance, 0.0, w.grasp_maintenance, 0.0)
        elif name == "place":
            self.transport.set_goal(np.asarray(task.goal.position, dtype=float))
            self._set_weights(w.task_dynamics, w.obstacle_avoidance, 0.0, w.grasp_maintenance, 0.0)
        elif name == "release":
            self.transport.stop()
            self.opening.schedule(t, PREGRASP_GAP * 2, phase.duration)
            self._set_weights(0.0, 0.0, 0.0, w.grasp_maintenance, 1.0)
        elif name == "retreat":
            self.retreat.schedule(t, self.retreat_displacement, phase.duration)
            self._set_weights(0.0, 0.0, 1.0, w.grasp_maintenance, 0.0)

    def safe_stop(self, t: float, reason: str, detail: str = "", culprits: tuple[str, ...] = ()) -> None:
        """Stop where the robot is: the absolute skills halt, the grasp keeps squeezing,
        the hands hold their references. Recorded once (the first reason wins) as a
        :class:`~qpdual.sim.outcome.SafeStop` in the run's metadata (``extra["safe_stop"]``)."""
        if self.stopped is not None:
            return
        phase = self.task.phase_at(t).name if self._phase_name is None else self._phase_name
        self.stopped = SafeStop(reason=reason, t=float(t), phase=phase, detail=detail, culprits=tuple(culprits))
        self.transport.stop()
        grasp_weight = self.controller.relative[0][1]
        self._set_weights(0.0, 0.0, 0.0, grasp_weight, 0.0)

    def _update_obstacles(self, t: float, log: RunLog) -> None:
        for slot, ob in enumerate(self.task.obstacles):
            present, position = ob.state_at(t)
            was = slot in self.scene.obstacles
            if present:
                size = ob.size[0] if ob.shape == "sphere" else ob.size
                if not was:
                    self.scene.set_obstacle(slot, ob.shape, size, position)
                    log.obstacle_event(t, slot, "appear", ob.shape, ob.size, position)
                    self._obstacle_velocity[slot] = np.zeros(3)
                elif np.any(self.scene.obstacles[slot].position != position):
                    # the velocity a tracker would see: the last tick's displacement (a jump
                    # faster than MAX_OBSTACLE_SPEED is a relocation, not a motion)
                    velocity = (position - self.scene.obstacles[slot].position) / self.dt
                    fast = float(np.linalg.norm(velocity)) > MAX_OBSTACLE_SPEED
                    self._obstacle_velocity[slot] = np.zeros(3) if fast else velocity
                    self.scene.move_obstacle(slot, position)
                    if np.linalg.norm(position - log_last_position(log, slot)) > 0.005:
                        log.obstacle_event(t, slot, "move", ob.shape, ob.size, position)
                self.transport.set_obstacle(slot, position)
            elif was:
                last = self.scene.obstacles[slot].position
                self.scene.remove_obstacle(slot)
                self.transport.set_obstacle(slot, None)
                log.obstacle_event(t, slot, "vanish", ob.shape, ob.size, last)

    def _blocking_obstacle(self) -> tuple[str, float, float] | None:
        """``(body, distance m, safety distance m)`` when this tick's closest obstacle pair
        sits at the QP's safety distance (within 3 mm): the clearance rows, not the reach,
        hold the hands back."""
        clearance = getattr(self.controller.backend, "clearance", None)
        if clearance is None or not clearance.rows_used:
            return None
        distance, body = clearance.pairs[0]
        return (body, distance, clearance.safety) if distance < clearance.safety + 0.003 else None

    def _record_contacts(self, t: float) -> None:
        """Every MuJoCo contact between an obstacle and a robot geom or the parcel at this
        tick's state: counted (one per contact and tick) in ``obstacle_contact_count``, the
        first :data:`MAX_RECORDED_CONTACTS` kept in ``obstacle_contacts`` as ``{t, slot,
        geom, depth}`` (``depth`` m, MuJoCo's penetration ``-dist``)."""
        for contact in self.clearance.contacts():
            self.obstacle_contact_count += 1
            if len(self.obstacle_contacts) < MAX_RECORDED_CONTACTS:
                self.obstacle_contacts.append({"t": float(t), "slot": int(contact.slot),
                                               "geom": contact.geom_name,
                                               "depth": -float(contact.distance)})

    def _declare_parcel(self, q_ref: np.ndarray, T_parcel: np.ndarray) -> None:
        """Tell the controller where the held parcel is: its measured pose in the left
        hand of the reference ``q_ref`` (the frame the clearance rows attach it to). The
        grasp's planned pose is off by the servos' compression and the parcel's sag in the
        palms (the real corners up to 2.8 mm outside it on the bundled scene, 4.6 mm with a
        0.6 kg parcel, measured), so the rows would not keep the real parcel clear."""
        hand = self._parcel_kinematics.pose(q_ref)
        self.controller.set_parcel(self.task.parcel.size, np.linalg.solve(hand, T_parcel))

    # ------------------------------------------------------------------ run
    def run(self) -> RunResult:
        task, scene, controller = self.task, self.scene, self.controller
        self.obstacle_contacts, self.obstacle_contact_count = [], 0
        seed = task.seed if self.options.seed is None else self.options.seed
        n_ticks = int(round(task.duration / self.dt)) + 1
        lower, upper = self.robot.lower, self.robot.upper
        meta = RunMetadata(
            task=task.name, seed=int(seed), goal_position=tuple(task.goal.position),
            goal_quaternion=tuple(task.goal.orientation), desired_force=self.desired_force,
            skills=self.skill_names, control_dt=self.dt, force_sensing=self.force_sensing,
            joint_names=self.robot.joint_names, joint_lower=tuple(lower), joint_upper=tuple(upper),
            extra={"backend": self.options.backend, "solver": self.options.solver,
                   "lock_torso": self.options.lock_torso, "pregrasp_gap_m": PREGRASP_GAP,
                   "robot": self.robot.name},
        )
        log = RunLog(meta, capacity=n_ticks)
        qpos_trace = np.empty((n_ticks, scene.model.nq))
        mocap_trace = np.empty((n_ticks, scene.model.nmocap, 3))
        q_ref = self.q_start.copy()
        dq_ref = np.zeros_like(q_ref)
        forces = np.zeros(2)
        sensed_buffer = np.zeros(2)
        world_forces = np.zeros((2, 3))
        q_meas = np.empty(self.robot.n_joints)
        sensors: dict[str, float] = {}
        phase_name = None
        held = False
        grasp_relative = None
        axial_max = 0.0
        parcel_start_z = scene.parcel_pose()[2, 3]
        T_left, T_right, T_parcel = np.eye(4), np.eye(4), np.eye(4)
        left_site, right_site = scene.hand_site["left"], scene.hand_site["right"]
        dropped = False
        degraded_ticks = braking_ticks = 0
        status_ticks = [0] * len(StatusCode)
        next_progress = 0.0
        wall_start = time.perf_counter()
        for tick in range(n_ticks):
            t = tick * self.dt
            if self.faults is not None:
                self.faults.begin_tick(t)
            phase = task.phase_at(t)
            if phase.name != phase_name and self.stopped is None:
                phase_name = self._phase_name = phase.name
                self._enter_phase(phase_name, t)
            self._update_obstacles(t, log)
            if scene.obstacles:  # spheres [x, y, z, r] in root_link (boxes: covering spheres)
                sensors["obstacles"] = obstacle_spheres(
                    scene.obstacles.values(), [self._obstacle_velocity[slot] for slot in scene.obstacles])
            else:
                sensors.pop("obstacles", None)
            if self.options.progress is not None and t >= next_progress:
                self.options.progress(phase_name, t, task.duration)
                next_progress += 0.1

            # sensors -> controller (the log records the true force; the controller gets
            # the sensor's reading, faults included)
            self.force_sensor.read(out=forces)
            sensed = self.faulty.read(time=t, out=sensed_buffer) if self.faulty is not None else forces
            if self.faults is not None:
                sensed = self.faults.sense(t, sensed, sensed_buffer)
            self.grasp_sensing.fill(sensors, sensed,
                                    self.force_sensor.read_world(out=world_forces) if self.force_sensing else None,
                                    scene.data.site_xpos[left_site], scene.data.site_xpos[right_site])
            refs = controller.references
            sensors[DISTANCE_KEY] = 0.5 * float(np.linalg.norm(refs.right_position - refs.left_position))
            t0 = time.perf_counter()
            command, status = controller.step(q_ref, dq_ref, sensors, t)
            tick_time = time.perf_counter() - t0
            q_ref[:] = command.position
            dq_ref[:] = command.velocity
            scene.set_position_targets(q_ref, dq_ref)
            if self.faults is not None:
                self.faults.before_physics(t)
            if self.options.on_tick is not None:
                self.options.on_tick(self, t)
            for _ in range(self.n_sub):
                mujoco.mj_step(scene.model, scene.data)

            # measurements: a full forward pass at the state the physics reached, so the next
            # tick's contact forces are those of this state (with only mj_kinematics here, the
            # forces lag a step and the warm start differs: a 5 N push on the parcel then slid
            # it 34 mm instead of 5 mm, measured)
            mujoco.mj_forward(scene.model, scene.data)
            scene.joint_positions(out=q_meas)
            d = scene.data
            scene.fill_pose_in_root(T_left, d.site_xpos[left_site], d.site_xmat[left_site])
            scene.fill_pose_in_root(T_right, d.site_xpos[right_site], d.site_xmat[right_site])
            scene.fill_pose_in_root(T_parcel, d.xpos[scene.parcel_body], d.xmat[scene.parcel_body])
            in_hold = phase_name in ("grasp", "transport", "place")
            chain = None
            slip = None
            if phase_name in ("transport", "place"):
                R_object = controller.object_reference[1]
                if grasp_relative is None:
                    grasp_relative = relative_pose(T_left, T_right, R_object)
                chain, axial = chain_error(relative_pose(T_left, T_right, R_object), grasp_relative)
                axial_max = max(axial_max, axial)
                reading = self.slip.update()
                slip = reading.drift
            self.grasp_sensing.note_slip(slip)
            self.grasp_sensing.note_tick(in_hold)
            held = in_hold
            midpoint = 0.5 * (T_left[:3, 3] + T_right[:3, 3])
            if held and phase_name != "grasp":
                gap = float(np.linalg.norm(T_parcel[:3, 3] - midpoint - (T_parcel[:3, :3] @ -np.array([self.robot.grasp_offset_x, 0, 0]))))
                if gap > DROP_DISTANCE:
                    dropped = True
            if T_parcel[2, 3] < parcel_start_z - DROP_DISTANCE:
                dropped = True
            # safety: stop on slip, on a drop, on a target out of reach, on the controller's
            # own safe stop (no usable QP solution) that lasts; each recorded once
            status_ticks[int(status.code)] += 1
            degraded_ticks = degraded_ticks + 1 if status.code == StatusCode.TRACKING_DEGRADED else 0
            braking_ticks = braking_ticks + 1 if status.code == StatusCode.SAFE_STOP else 0
            if self.stopped is None:
                if slip is not None and np.max(slip) > self.options.stop_on_slip:
                    self.safe_stop(t, "slip", f"parcel slipped {1e3 * float(np.max(slip)):.1f} mm in the palms "
                                   f"(limit {1e3 * self.options.stop_on_slip:.1f} mm)")
                elif dropped:
                    self.safe_stop(t, "dropped", "the parcel left the hands")
                elif degraded_ticks * self.dt >= self.options.stop_on_unreachable - 1e-9:
                    detail, culprits = f"{status.message} for {degraded_ticks * self.dt:.2f} s", status.culprits
                    blocking = self._blocking_obstacle()
                    if blocking is not None:  # held back by the clearance rows, not by reach
                        detail += (f"; blocked by an obstacle: the {blocking[0]} is {1e3 * blocking[1]:.1f} mm "
                                   f"from it (the QP keeps {1e3 * blocking[2]:.0f} mm)")
                        culprits = (*culprits, "obstacle_clearance")
                    self.safe_stop(t, "unreachable", detail, culprits)
                elif braking_ticks * self.dt >= self.options.stop_on_controller_stop - 1e-9:
                    self.safe_stop(t, _controller_stop_reason(status.culprits),
                                   f"controller SAFE_STOP for {braking_ticks * self.dt:.2f} s: {status.message}",
                                   status.culprits)
            if scene.obstacles:
                self._record_contacts(t)
            if in_hold and self.stopped is None:
                self._declare_parcel(q_ref, T_parcel)
            desired = np.eye(4)
            desired[:3, 3], desired[:3, :3] = controller.object_reference
            log.record(
                t=t, phase=phase_name, parcel_pose=T_parcel, hand_poses=(T_left, T_right), q=q_meas,
                desired_pose=desired, contact_force=forces, force_band=self.grasp_sensing.force_band(),
                clearance=self.clearance.minimum() if scene.obstacles else math.inf,
                chain_error=chain, tick_time=tick_time, status=int(status.code), slip=slip, dropped=dropped,
            )
            qpos_trace[tick] = scene.data.qpos
            mocap_trace[tick] = scene.data.mocap_pos
        wall = time.perf_counter() - wall_start
        if self.faults is not None:
            log.metadata.extra.update(self.faults.metadata())
        log.metadata.extra["chain_axial_max_m"] = axial_max
        self.grasp_sensing.record(log.metadata.extra)  # fallback ticks, nominal and largest squeeze
        log.metadata.extra["safe_stop"] = None if self.stopped is None else self.stopped.to_json()
        #: ticks per controller status code, and the fraction of TRACKING_DEGRADED ticks
        log.metadata.extra["status_ticks"] = {code.name: status_ticks[code] for code in StatusCode}
        log.metadata.extra["tracking_degraded_fraction"] = status_ticks[StatusCode.TRACKING_DEGRADED] / max(1, n_ticks)
        log.metadata.extra["obstacle_contacts"] = self.obstacle_contacts
        log.metadata.extra["obstacle_contact_count"] = self.obstacle_contact_count
        log.trim()
        return RunResult(task, log, wall, n_ticks * self.dt, qpos_trace[: log.size], mocap_trace[: log.size])


def _mm3(p) -> str:
    return f"({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) m"


def _refuse_solver_failure(task: Task, result: Convergence, doing: str) -> None:
    """A QP that failed while a posture was being found is a solver failure, not a pose
    out of reach: refuse the run as such."""
    status = result.worst_status
    if status.code == StatusCode.SAFE_STOP:
        raise RunRefused(task.source, "backend", "solver_failure",
                         f"the QP solver failed while {doing} ({status.message}); the run was not started")


def _controller_stop_reason(culprits: tuple[str, ...]) -> str:
    """The :data:`~qpdual.sim.outcome.STOP_REASONS` key of a controller SAFE_STOP."""
    if "solver" in culprits:
        return "solver_failure"
    if "infeasible" in culprits:
        return "infeasible"
    return "controller_safe_stop"


class _ReferenceHand:
    """Forward kinematics of one hand frame (root_link, 4x4) at a reference
    configuration, on its own Pinocchio model and data (the controller's stay untouched)."""

    def __init__(self, robot, frame: str) -> None:
        import pinocchio as pin

        self._pin = pin
        self.model = robot.build_model()
        self.data = self.model.createData()
        self.frame = self.model.getFrameId(frame)

    def pose(self, q: np.ndarray) -> np.ndarray:
        self._pin.forwardKinematics(self.model, self.data, q)
        return self._pin.updateFramePlacement(self.model, self.data, self.frame).homogeneous


#: The eight octants of a box, each covered by one sphere (see obstacle_spheres).
_OCTANTS = np.array([[sx, sy, sz] for sx in (-0.5, 0.5) for sy in (-0.5, 0.5) for sz in (-0.5, 0.5)])


def obstacle_spheres(obstacles, velocities=None) -> np.ndarray:
    r"""The controller's obstacle spheres ``[x, y, z, r]`` (root_link, m) for the scene's
    obstacles: a sphere as it is; a box (half extents ``h``) as the eight spheres that
    cover its octants, centred at :math:`\pm h/2` with radius :math:`\lVert h \rVert / 2`.
    One bounding sphere of radius :math:`\lVert h \rVert` bulges about 1.7 cm past the faces
    of a 6 cm box and kept the parcel from goals beside it; the octant spheres bulge about
    half as much and still cover the whole box. (Boxes are axis-aligned with root_link.)

    ``velocities`` (one (3,) m/s per obstacle, in the same order): rows
    ``[x, y, z, r, vx, vy, vz]``, each sphere moving with its obstacle."""
    rows = []
    moving = velocities is not None
    for k, ob in enumerate(obstacles):
        tail = list(velocities[k]) if moving else []
        if ob.shape == "sphere":
            rows.append([*ob.position, float(ob.size[0]), *tail])
        else:
            centres, radius = box_cells(np.asarray(ob.size, dtype=float))
            rows.extend([*(ob.position + c), radius, *tail] for c in centres)
    return np.array(rows)


#: Target half size (m) of the cells a box obstacle is cut into (obstacle_spheres): each
#: cell's covering sphere bulges (sqrt(3) - 1) x 7.5 mm = 5.5 mm past the box at most.
BOX_CELL = 0.0075
#: At most this many cells along one axis (a large box bulges more instead of using more rows).
BOX_MAX_CELLS = 4


def box_cells(half: np.ndarray) -> tuple[np.ndarray, float]:
    r"""Cover a box of half extents ``half`` (m, centred at 0) with equal spheres: cut it
    into :math:`n_i = \min(\lceil h_i / c \rceil, n_{max})` cells per axis (``c`` =
    :data:`BOX_CELL`), one sphere per cell through its corners (radius the cell's half
    diagonal). Returns the centres (k, 3) and the radius. The worst bulge past a face is the
    radius minus the cell's half size along that axis: 5.5 mm for cells of 7.5 mm (the
    eight octant spheres of a 3 x 6 x 6 cm box bulged 15 mm through its thin faces, and
    kept parcels from goals beside such boxes: 7 of 1000 campaign scenes)."""
    n = np.minimum(np.maximum(np.ceil(half / BOX_CELL - 1e-9), 1), BOX_MAX_CELLS).astype(int)
    cell = half / n
    axes = [(-half[i] + cell[i] * (2 * np.arange(n[i]) + 1)) for i in range(3)]
    centres = np.array([[x, y, z] for x in axes[0] for y in axes[1] for z in axes[2]])
    return centres, float(np.linalg.norm(cell))


def log_last_position(log: RunLog, slot: int) -> np.ndarray:
    for ev in reversed(log.metadata.obstacle_events):
        if ev.slot == slot and ev.position is not None:
            return np.asarray(ev.position, dtype=float)
    return np.full(3, np.inf)


def relative_pose(T_left: np.ndarray, T_right: np.ndarray, R_object: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The closed chain's relative pose: the contact offset :math:`R_o^T (p_R - p_L)` in the
    object frame (m) and the relative rotation :math:`R_L^T R_R`.

    The offset is taken in the object frame, not the left hand's, so that a small hand
    rotation is not counted twice (through the 0.24 m lever it would move the right hand
    2.5 mm per half degree in the left-hand frame, while the hands stay put).
    """
    return R_object.T @ (T_right[:3, 3] - T_left[:3, 3]), T_left[:3, :3].T @ T_right[:3, :3]


def chain_error(relative: tuple[np.ndarray, np.ndarray], grasp: tuple[np.ndarray, np.ndarray]
                ) -> tuple[tuple[float, float], float]:
    """Closed-chain relative-pose error against the relative pose when the grasp closed.

    Returns ``((position, angle), along)``: the offset error *across* the grasp axis (m),
    the relative rotation's angle (rad), and the component *along* the axis (m), which is the
    squeeze that the relative skills move on purpose and the force band measures.
    """
    d = relative[0] - grasp[0]
    axis = grasp[0] / np.linalg.norm(grasp[0])
    along = float(d @ axis)
    across = float(np.linalg.norm(d - along * axis))
    R = grasp[1].T @ relative[1]
    sin = 0.5 * math.sqrt((R[2, 1] - R[1, 2]) ** 2 + (R[0, 2] - R[2, 0]) ** 2 + (R[1, 0] - R[0, 1]) ** 2)
    angle = math.atan2(sin, 0.5 * (np.trace(R) - 1.0))
    return (across, angle), abs(along)
