"""How to run a task (:class:`RunOptions`) and its phase sequencer, apart from the MuJoCo loop.

MuJoCo-free, so that a controller that runs a task without the simulator (the ROS 2
controller node's :class:`qpdual.ros2.sequencer.TaskSequencer`) takes the same options.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, cast

from qpdual.control.config import BackendName, ControllerConfig
from qpdual.control.outcome import RunRefused
from qpdual.control.phases import PhaseSequencer
from qpdual.robot.description import load_robot
from qpdual.sim.grasp_io import check_grip, grip_model, reading_check

if TYPE_CHECKING:
    from qpdual.sim.closed_loop import ClosedLoop
    from qpdual.sim.sensing import ForceFault
    from qpdual.sim.tasks import Task

Progress = Callable[[str, float, float], None]


@dataclass
class RunOptions:
    """How to run a task (the task file says what to do; this says how)."""

    #: Override the task's seed.
    seed: int | None = None
    #: Override the task's force sensing (False: distance-based grasp maintenance).
    force_sensing: bool | None = None
    #: Controller backend and QP solver (``None``: the controller's default,
    #: :func:`qpdual.control.config.default_solver`: the compiled Goldfarb-Idnani solver
    #: with the kernels, else DAQP).
    backend: str = "pinocchio"
    solver: str | None = None
    lock_torso: bool = False
    #: Keep the robot clear of itself (``ControllerConfig.self_collision``: dampers between
    #: the arms, the hands, the torso and the held parcel; backend ``pinocchio`` only).
    self_collision: bool = False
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
    on_tick: Callable[[ClosedLoop, float], None] | None = None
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


#: Why backend "placo" takes no self-collision rows (the refusals of every layer say it).
NO_PLACO_SELF_COLLISION = ("(PlaCo's own constraint checks the URDF meshes, not the collision cover "
                           "and the held parcel)")


def controller_config(task: Task, options: RunOptions) -> ControllerConfig:
    """The controller's settings for ``task`` run with ``options``.

    Backend ``pinocchio``: the solver and 32 obstacle rows (a box is several spheres).
    Backend ``placo`` takes neither (its own QP solver, no clearance): a non-default solver
    is passed on for :class:`ControllerConfig` to refuse, and a task with obstacles is
    refused (:class:`~qpdual.control.outcome.RunRefused`, ``unsupported_by_backend``).
    ``options.self_collision`` turns on ``ControllerConfig.self_collision`` (a
    ``ValueError`` naming the option with a backend other than ``pinocchio``)."""
    if options.self_collision is not False and options.self_collision is not True:
        raise ValueError(f"option self_collision: expected True or False, got {options.self_collision!r}")
    if options.self_collision and options.backend != "pinocchio":
        raise ValueError(f"option self_collision: backend {options.backend!r} keeps no self-collision rows "
                         f"{NO_PLACO_SELF_COLLISION}; run it with backend 'pinocchio'")
    if options.backend == "pinocchio":
        backend_options: dict[str, Any] = {"solver": options.solver, "max_obstacle_rows": 32}
    else:
        backend_options = {"solver": options.solver} if options.solver is not None else {}
        if task.obstacles:
            raise RunRefused(task.source, "obstacles", "unsupported_by_backend",
                             f"option backend {options.backend!r} keeps no obstacle clearance "
                             f"({len(task.obstacles)} obstacle(s)); run it with backend 'pinocchio'")
    if options.self_collision:
        backend_options["self_collision"] = True
    # (a str here: ControllerConfig checks it is one of BackendName)
    return ControllerConfig(dt=task.control_period, backend=cast(BackendName, options.backend),
                            lock_torso=options.lock_torso,
                            **{**backend_options, **options.controller})


def task_sequencer(task: Task, skills: Mapping[str, Any], options: RunOptions, *, force_sensing: bool,
                   torsional_friction: float, robot: Any = None) -> PhaseSequencer:
    """The :class:`~qpdual.control.phases.PhaseSequencer` of a task file: its phases, parcel
    and goal, the simulated iCub's grip (:func:`qpdual.sim.grasp_io.grip_model`, with the
    pad-parcel ``torsional_friction``, m) and palm-force checks. Refusals, in order: the
    backend (:func:`controller_config`), the pre-grasp posture, the grip, the phase targets."""
    from qpdual.sim.tasks import skills_for_robot, task_for_robot

    description = load_robot(options.robot if robot is None else robot)
    task = task_for_robot(task, description)  # the task files' positions on this robot
    skills = skills_for_robot(skills, description)  # and the task dynamics in their frame
    config = controller_config(task, options)
    parcel = task.parcel
    return PhaseSequencer(
        task.phases, skills, start_position=parcel.start.position, goal_position=task.goal.position,
        parcel_size=parcel.size, grip=grip_model(task, torsional_friction, lever=description.grasp_offset_x),
        force_sensing=force_sensing, config=config, robot=description, reading_check=reading_check(),
        max_obstacles=len(task.obstacles), check_targets=options.check_targets,
        validate_grip=lambda grip: check_grip(task, grip), source=task.source,
    )
