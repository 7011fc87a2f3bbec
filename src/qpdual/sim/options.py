"""How to run a task (:class:`RunOptions`), apart from the MuJoCo loop that reads them.

MuJoCo-free, so that a controller that runs a task without the simulator (the ROS 2
controller node's :class:`qpdual.ros2.sequencer.TaskSequencer`) takes the same options.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from qpdual.sim.closed_loop import ClosedLoop
    from qpdual.sim.sensing import ForceFault

Progress = Callable[[str, float, float], None]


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
