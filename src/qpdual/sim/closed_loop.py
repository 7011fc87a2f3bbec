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
weights of each phase come from the task file. The phases, the skills as controller sources,
the controller and the safe stop are a scene-free
:class:`~qpdual.control.phases.PhaseSequencer` (the ROS 2 controller node drives the same);
this loop senses, steps the physics, records and watches for slip, drops and contacts.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

from qpdual.control.controller import StatusCode
from qpdual.control.obstacle_rows import (  # noqa: F401 (re-exported)
    BOX_CELL,
    BOX_MAX_CELLS,
    box_cells,
    obstacle_spheres,
)
from qpdual.control.phases import (  # noqa: F401 (re-exported: their home before the split)
    PLACE_HEIGHT,
    PREGRASP_GAP,
    RETREAT_DISPLACEMENT,
    TARGET_TOLERANCE,
    PhaseSequencer,
    StatusWatch,
    UnreachableStart,
    _mm3,
)
from qpdual.evaluation.log import RunLog, RunMetadata
from qpdual.robot.description import load_robot
from qpdual.sim.faults import FaultInjector
from qpdual.sim.grasp_io import GraspSensing
from qpdual.sim.options import Progress, RunOptions, task_sequencer  # noqa: F401 (re-exported)
from qpdual.sim.outcome import SafeStop
from qpdual.sim.scene import Scene
from qpdual.sim.sensing import (
    ClearanceMonitor,
    FaultyForceSensor,
    PalmContactForce,
    SelfDistanceMonitor,
    SlipMonitor,
)
from qpdual.sim.tasks import Task, task_for_robot

#: The parcel counts as dropped when it is this far (m) below the hands' midpoint track.
DROP_DISTANCE = 0.03
#: An obstacle displacement faster than this (m/s) between two ticks is a relocation (an
#: event moving it elsewhere), not a motion the controller should give way to.
MAX_OBSTACLE_SPEED = 0.5
#: At most this many obstacle contacts are listed in a run's metadata (all are counted).
MAX_RECORDED_CONTACTS = 50
#: A pre-grasp posture with a robot geom deeper than this (m) in the table is refused. The
#: contacts absorb a few mm: icub-official's finger capsule sits up to 9 mm in the table at
#: the pre-grasp of low parcels, and all those scenes succeed (`qpdual campaign
#: pick_and_place_obstacle --robot icub-official --scenes 60 --seed 2`: 60/60; at 1 mm, 35 of
#: them were refused); Baxter's wrists, 43-48 mm in the tasks' table, drop the parcel.
TABLE_PENETRATION = 0.015
#: The robot's distance to itself (arm-arm, arm-torso; :class:`SelfDistanceMonitor`) is
#: measured every this many ticks (20 ms at 100 Hz: a hand at 0.2 m/s moves 4 mm).
SELF_DISTANCE_EVERY = 2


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

    The phases, skills and controller are a :class:`~qpdual.control.phases.PhaseSequencer`
    (:attr:`sequencer`, scene-free, what another stack embeds); this loop senses, steps the
    physics, records and watches the run (slip, drop, obstacle contacts).
    """

    def __init__(self, task: Task, skills: dict[str, Any], options: RunOptions | None = None) -> None:
        if task.kind == "object_frame_only":
            raise ValueError(f"{task.source}: kind 'object_frame_only' has no robot; use qpdual.sim.object_frame")
        self.options = options or RunOptions()
        self.robot = robot = load_robot(self.options.robot)
        # the task's positions on this robot (the task files are the iCub's: sim.tasks.task_frame)
        self.task = task = task_for_robot(task, robot)
        self.force_sensing = task.force_sensing if self.options.force_sensing is None else self.options.force_sensing
        self.scene = Scene(
            parcel=task.parcel.spec(), table=task.table, physics=task.physics(),
            obstacle_slots=max(1, len(task.obstacles)), gravity_compensation=True,
            robot=robot,
        )
        scene = self.scene
        # built at the nominal posture (the Scene starts there): the pairs in contact by design
        self.self_distance = SelfDistanceMonitor(scene)
        self.dt = task.control_period
        self.n_sub = task.physics_steps_per_tick
        parcel = task.parcel
        self.half_width = parcel.size[1] / 2

        # The phases, the skills as controller sources and the controller (control.phases):
        # refused, in order, for the backend, the pre-grasp posture, the grip (a load no
        # allowed squeeze holds) and the phase targets' reach (sim.options.task_sequencer).
        self.sequencer = task_sequencer(task, skills, self.options, force_sensing=self.force_sensing,
                                        torsional_friction=scene.contact.torsional_friction, robot=robot)
        seq = self.sequencer
        self.q_start = seq.q_start
        scene.reset(self.q_start)
        self._refuse_a_start_inside_the_table()
        self.grasp_sensing = GraspSensing(seq.grasp_regulator, self.force_sensing, scene)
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
        self.skill_names = {
            "task_dynamics": task.skills.task_dynamics,
            **({"obstacle_avoidance": task.skills.obstacle_avoidance} if task.skills.obstacle_avoidance else {}),
            "grasp_maintenance": task.grasp_skill() or "",
        }

    def _refuse_a_start_inside_the_table(self) -> None:
        """Refuse (:class:`~qpdual.control.phases.UnreachableStart`) a pre-grasp posture that
        puts a robot geom more than :data:`TABLE_PENETRATION` into the table: the physics
        would push the arms out of it and off the grasp (Baxter's wrists on the tasks'
        table, robots/baxter/robot.yaml)."""
        m, d = self.scene.model, self.scene.data
        table = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "table")
        if table < 0:
            return
        worst, culprit = 0.0, ""
        for i in range(d.ncon):
            c = d.contact[i]
            other = int(c.geom2) if int(c.geom1) == table else int(c.geom1) if int(c.geom2) == table else -1
            if other < 0 or other == self.scene.parcel_geom or m.body_mocapid[m.geom_bodyid[other]] >= 0:
                continue
            if -float(c.dist) > worst:
                worst, culprit = -float(c.dist), mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, other) or str(other)
        if worst > TABLE_PENETRATION:
            top = self.task.table.top if self.task.table is not None else float("nan")
            raise UnreachableStart(
                self.task.source, f"the pre-grasp posture of a parcel at {_mm3(self.task.parcel.start.position)} "
                f"puts robot {self.robot.name!r}'s geom {culprit!r} {1e3 * worst:.1f} mm into the table (top at "
                f"z = {top:.3f} m, {1e3 * (self.task.parcel.start.position[2] - top):.0f} mm below the grasp): the "
                "arms cannot hold the parcel there without pressing on the table")

    # ------------------------------------------------------------------ the sequencer's parts
    @property
    def controller(self):
        """The :class:`~qpdual.control.controller.DualArmController` (the sequencer's)."""
        return self.sequencer.controller

    @property
    def grasp(self):
        return self.sequencer.grasp

    @property
    def transport(self):
        return self.sequencer.transport

    @property
    def retreat(self):
        return self.sequencer.retreat

    @property
    def opening(self):
        return self.sequencer.opening

    @property
    def grasp_regulator(self):
        return self.sequencer.grasp_regulator

    @property
    def grasp_skill(self):
        return self.sequencer.grasp_skill

    @property
    def scripted(self):
        return self.sequencer.scripted

    @property
    def desired_force(self) -> float | None:
        return self.sequencer.desired_force

    @property
    def retreat_displacement(self) -> np.ndarray:
        """The retreat's displacement, shortened before the run when the full one is out of reach."""
        return self.sequencer.retreat_displacement

    @property
    def stopped(self) -> SafeStop | None:
        """``None`` while running; the :class:`~qpdual.control.outcome.SafeStop` after a safe stop."""
        return self.sequencer.stopped

    @property
    def _parcel_kinematics(self):
        """The reference hand's kinematics the parcel is declared in (the sequencer's)."""
        return self.sequencer._parcel_kinematics

    @property
    def _phase_name(self) -> str | None:
        return self.sequencer.phase

    def _enter_phase(self, name: str, t: float) -> None:
        self.sequencer.enter_phase(name, t)
        if name == "transport":
            self.slip.capture()

    def safe_stop(self, t: float, reason: str, detail: str = "", culprits: tuple[str, ...] = ()) -> None:
        """Stop where the robot is (:meth:`~qpdual.control.phases.PhaseSequencer.safe_stop`:
        the absolute skills halt, the grasp keeps squeezing, the hands hold their
        references). Recorded once (the first reason wins) in the run's metadata
        (``extra["safe_stop"]``)."""
        self.sequencer.safe_stop(t, reason, detail, culprits)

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
        """The parcel's measured pose to the controller
        (:meth:`~qpdual.control.phases.PhaseSequencer.declare_parcel`)."""
        self.sequencer.declare_parcel(q_ref, T_parcel)

    # ------------------------------------------------------------------ run
    def _self_collision(self) -> bool:
        """Whether the controller keeps self-collision rows (its resolved config; a remote
        controller, the ROS 2 sim: the option as given)."""
        config = getattr(self.controller, "config", None)
        return bool(getattr(config, "self_collision", self.options.self_collision))

    def _solver_name(self) -> str | None:
        """The QP solver that runs (the controller's resolved default); a remote controller
        (the ROS 2 sim) keeps its own: the option as given."""
        config = getattr(self.controller, "config", None)
        return getattr(config, "solver", None) or self.options.solver

    def run(self) -> RunResult:
        task, scene, seq = self.task, self.scene, self.sequencer
        controller = seq.controller
        self.obstacle_contacts, self.obstacle_contact_count = [], 0
        self.self_distance.reset()
        seed = task.seed if self.options.seed is None else self.options.seed
        n_ticks = int(round(task.duration / self.dt)) + 1
        lower, upper = self.robot.lower, self.robot.upper
        meta = RunMetadata(
            task=task.name, seed=int(seed), goal_position=tuple(task.goal.position),
            goal_quaternion=tuple(task.goal.orientation), desired_force=self.desired_force,
            skills=self.skill_names, control_dt=self.dt, force_sensing=self.force_sensing,
            joint_names=self.robot.joint_names, joint_lower=tuple(lower), joint_upper=tuple(upper),
            extra={"backend": self.options.backend, "solver": self._solver_name(),
                   "lock_torso": self.options.lock_torso, "self_collision": self._self_collision(),
                   "pregrasp_gap_m": PREGRASP_GAP,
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
        sensors: dict[str, Any] = {}
        phase_name = None
        held = False
        grasp_relative = None
        axial_max = 0.0
        parcel_start_z = scene.parcel_pose()[2, 3]
        T_left, T_right, T_parcel = np.eye(4), np.eye(4), np.eye(4)
        left_site, right_site = scene.hand_site["left"], scene.hand_site["right"]
        dropped = False
        watch = StatusWatch(self.dt, self.options.stop_on_unreachable, self.options.stop_on_controller_stop)
        status_ticks = [0] * len(StatusCode)
        next_progress = 0.0
        wall_start = time.perf_counter()
        for tick in range(n_ticks):
            t = tick * self.dt
            if self.faults is not None:
                self.faults.begin_tick(t)
            if seq.advance(t) == "transport":
                self.slip.capture()
            phase_name = seq.phase
            assert phase_name is not None  # advance() entered a phase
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
            t0 = time.perf_counter()
            command, status, _ = seq.step(t, q_ref, dq_ref, sensors)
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
                gap = float(np.linalg.norm(
                    T_parcel[:3, 3] - midpoint
                    - (T_parcel[:3, :3] @ -np.array([self.robot.grasp_offset_x, 0, 0]))))
                if gap > DROP_DISTANCE:
                    dropped = True
            if T_parcel[2, 3] < parcel_start_z - DROP_DISTANCE:
                dropped = True
            # safety: stop on slip, on a drop, on a target out of reach, on the controller's
            # own safe stop (no usable QP solution) that lasts; each recorded once
            status_ticks[int(status.code)] += 1
            due = watch.update(status)  # (reason, detail, culprits) of a controller-status stop
            if self.stopped is None:
                if slip is not None and np.max(slip) > self.options.stop_on_slip:
                    self.safe_stop(t, "slip", f"parcel slipped {1e3 * float(np.max(slip)):.1f} mm in the palms "
                                   f"(limit {1e3 * self.options.stop_on_slip:.1f} mm)")
                elif dropped:
                    self.safe_stop(t, "dropped", "the parcel left the hands")
                elif due is not None:
                    reason, detail, culprits = due
                    blocking = self._blocking_obstacle() if reason == "unreachable" else None
                    if blocking is not None:  # held back by the clearance rows, not by reach
                        detail += (f"; blocked by an obstacle: the {blocking[0]} is {1e3 * blocking[1]:.1f} mm "
                                   f"from it (the QP keeps {1e3 * blocking[2]:.0f} mm)")
                        culprits = (*culprits, "obstacle_clearance")
                    self.safe_stop(t, reason, detail, culprits)
            if scene.obstacles:
                self._record_contacts(t)
            if tick % SELF_DISTANCE_EVERY == 0:
                self.self_distance.update()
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
        # the robot against itself in MuJoCo (its geoms, not the QP's cover), m, capped at distmax
        log.metadata.extra["self_distance_min_m"] = {"arms": self.self_distance.arms,
                                                     "arm_torso": self.self_distance.torso}
        log.metadata.extra["arm_contact_ticks"] = self.self_distance.arm_contact_ticks
        log.trim()
        return RunResult(task, log, wall, n_ticks * self.dt, qpos_trace[: log.size], mocap_trace[: log.size])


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
