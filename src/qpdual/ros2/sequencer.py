"""The task as the controller node runs it: phases, skills and the controller, no transport.

:class:`TaskSequencer` drives the task's :class:`qpdual.control.phases.PhaseSequencer`, the
scene-free sequencer the MuJoCo closed loop (:class:`qpdual.sim.closed_loop.ClosedLoop`) drives
too, built the same way (:func:`qpdual.sim.options.task_sequencer`: skills as controller
sources, the pre-grasp posture, the grip's and the phase targets' checks), from whatever state
arrives. Neither this module nor the sequencer imports MuJoCo.

States (``state``):

- ``waiting``: no valid joint state yet: nothing is commanded;
- ``holding``: the joint reference :math:`q_{ref}` was seeded from the *measured* state and
  is held (a restarted controller starts here: no jump);
- ``running``: the task's phases from ``t0``; :math:`q_{ref} \\leftarrow q_{ref} + \\dot q
  \\Delta t` as in process;
- ``homing``: a minimum-jerk joint motion to the task's start (pre-grasp) posture;
- ``stopped``: safe stop (absolute skills halted, the grasp keeps squeezing);
- ``stale``: the watchdog found the joint states too old: nothing is commanded until fresh
  ones arrive, then :math:`q_{ref}` is re-seeded from them (``holding``).
"""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING, Any

import numpy as np

from qpdual.control.obstacle_rows import obstacle_spheres
from qpdual.control.phases import StatusWatch, set_palm_forces
from qpdual.ros2.messages import Obstacle
from qpdual.sim.options import RunOptions, task_sequencer

if TYPE_CHECKING:
    from qpdual.control.controller import ControlStatus
    from qpdual.sim.tasks import Task

#: The start service refuses when a measured joint is farther than this (rad) from the
#: task's start posture (the grasp would not be where the controller plans it).
START_TOLERANCE = 0.02
#: Peak joint speed (rad/s) of the homing motion.
HOMING_SPEED = 0.3


class TaskSequencer:
    """The controller node's logic for one task (see the module docstring)."""

    def __init__(self, task: Task, skills: dict[str, Any], options: RunOptions | None = None, *,
                 torsional_friction: float | None = None) -> None:
        """``torsional_friction`` (m): the pad-parcel contact's, for the grip the grasp
        regulator assumes (default: the simulated contact's, as the closed loop uses)."""
        self.options = options = options or RunOptions()
        self.force_sensing = task.force_sensing if options.force_sensing is None else options.force_sensing
        if torsional_friction is None:
            # the simulated contact's default (a plain dataclass; it lives with the scene)
            from qpdual.sim.specs import ContactSpec

            torsional_friction = ContactSpec().torsional_friction
        #: the task's phases, skills and controller (scene-free)
        self.phases = task_sequencer(task, skills, options, force_sensing=self.force_sensing,
                                     torsional_friction=torsional_friction)
        self.task = task
        self.controller = self.phases.controller
        self.dt = self.phases.dt
        self.q_start = self.phases.q_start.copy()
        self.state = "waiting"
        self.reason = "waiting for joint states"
        self.q_ref = np.zeros_like(self.q_start)
        self.dq_ref = np.zeros_like(self.q_start)
        self.t0: float | None = None
        self.tau_prev = -math.inf
        self.phase: str | None = None
        self.sensors: dict[str, Any] = {}
        self.status: ControlStatus | None = None
        self._watch = StatusWatch(self.dt, options.stop_on_unreachable, options.stop_on_controller_stop)
        self._obstacle_version = -1
        self.n_obstacles = 0
        #: the palms' normal forces (N; NaN = not received) and the parcel's measured pose
        #: (4x4, root_link; None until received), set by the transport
        self.palm_forces = np.full(2, np.nan)
        self.parcel_pose: np.ndarray | None = None
        self._home: tuple[float, float, np.ndarray, np.ndarray] | None = None
        transport = self.phases.transport
        self.capacity = len(transport.coupling.active) if transport.coupling is not None else 1

    # ------------------------------------------------------------------ transitions
    def seed(self, q_measured: np.ndarray) -> None:
        """Hold the measured posture (first state, or fresh states after the watchdog)."""
        self.q_ref[:] = q_measured
        self.dq_ref[:] = 0.0
        self.state, self.reason = "holding", "holding the measured posture"

    def start(self, t: float, q_measured: np.ndarray) -> tuple[bool, str]:
        """Start the task at time ``t`` (s); refused unless holding at its start posture."""
        if self.state != "holding":
            return False, f"cannot start while {self.state} ({self.reason})"
        if self.t0 is not None:
            return False, "the task has run already: restart the node to run it again"
        far = float(np.max(np.abs(q_measured - self.q_start)))
        if far > START_TOLERANCE:
            return False, (f"the robot is {far:.3f} rad from the task's start posture (limit "
                           f"{START_TOLERANCE} rad): call home first")
        self.q_ref[:] = q_measured
        self.t0 = float(t)
        self.state, self.reason = "running", f"running {self.task.name}"
        return True, self.reason

    def stop(self, t: float, reason: str, detail: str) -> None:
        """Safe stop (recorded once by the phase sequencer; the first reason wins)."""
        if self.state == "running":
            assert self.t0 is not None  # set by start()
            self.phases.safe_stop(t - self.t0, reason, detail)
            self.state, self.reason = "stopped", f"{reason}: {detail}"
        elif self.state == "homing":
            self.state, self.reason = "holding", f"homing interrupted: {detail}"

    def home(self, t: float) -> tuple[bool, str]:
        if self.state not in ("holding", "stopped"):
            return False, f"cannot go home while {self.state} ({self.reason})"
        if self.state == "stopped":
            return False, "the task stopped holding the parcel: release it before homing"
        distance = float(np.max(np.abs(self.q_start - self.q_ref)))
        duration = max(0.5, 1.875 * distance / HOMING_SPEED)  # min-jerk peak speed 1.875 d / T
        self._home = (float(t), duration, self.q_ref.copy(), self.q_start.copy())
        self.state, self.reason = "homing", f"homing over {duration:.2f} s"
        return True, self.reason

    def watchdog(self, t: float, age: float, limit: float) -> bool:
        """Joint states ``age`` s old (wall clock) against ``limit``: True when stale now."""
        if age <= limit or self.state in ("waiting", "stale"):
            return False
        detail = f"no joint state for {1e3 * age:.0f} ms (limit {1e3 * limit:.0f} ms)"
        if self.state == "running":
            self.stop(t, "stale_joint_states", detail)
        self.state, self.reason = "stale", f"stale_joint_states: {detail}; stopped commanding"
        return True

    # ------------------------------------------------------------------ one tick
    def set_obstacles(self, items: dict, version: int) -> None:
        if version == self._obstacle_version:
            return
        self._obstacle_version = version
        obstacles = list(items.values())
        self.n_obstacles = len(obstacles)
        transport = self.phases.transport
        for slot in range(self.capacity):
            transport.set_obstacle(slot, obstacles[slot].position if slot < len(obstacles) else None)
        if obstacles:
            self.sensors["obstacles"] = obstacle_spheres(obstacles)
        else:
            self.sensors.pop("obstacles", None)

    def tick(self, t: float, force: float | None) -> bool:
        """One control tick at time ``t`` (s). Returns True when :attr:`q_ref` /
        :attr:`dq_ref` are a command to publish (False: command nothing). The grasp reads
        the per-palm :attr:`palm_forces`; ``force`` (their mean, or ``None``) is not used."""
        if self.state in ("waiting", "stale"):
            return False
        if self.state == "holding":
            self.dq_ref[:] = 0.0
            return True
        if self.state == "homing":
            t_start, duration, q_from, q_to = self._home  # type: ignore[misc]  # (homing: set)
            s = min(1.0, max(0.0, (t - t_start) / duration))
            blend = s ** 3 * (10 - 15 * s + 6 * s * s)
            rate = 30 * s * s * (1 - s) ** 2 / duration
            self.q_ref[:] = q_from + blend * (q_to - q_from)
            self.dq_ref[:] = rate * (q_to - q_from)
            if s >= 1.0:
                self.state, self.reason = "holding", "at the task's start posture"
                self.dq_ref[:] = 0.0
            return True
        tau = t - self.t0  # type: ignore[operator]  # (past the start)
        if tau <= self.tau_prev:  # the same or an older time: the last command stands
            return True
        self.tau_prev = tau
        seq = self.phases
        seq.advance(tau)
        self.phase = seq.phase
        sensors = self.sensors
        # the palms' forces as the closed loop gives them (per palm; a lost one is absent)
        set_palm_forces(sensors, self.palm_forces, self.force_sensing)
        if self.parcel_pose is not None and seq.stopped is None and seq.holding:
            seq.declare_parcel(self.q_ref, self.parcel_pose)  # the measured parcel in the reference hand
        command, status, _ = seq.step(tau, self.q_ref, self.dq_ref, sensors)
        self.q_ref[:] = command.position
        self.dq_ref[:] = command.velocity
        self.status = status
        # the closed loop's runtime stops that the controller itself can see
        due = self._watch.update(status)
        if self.state == "running":
            if due is not None:
                seq.safe_stop(tau, *due)
            if seq.stopped is not None:
                self.state, self.reason = "stopped", f"{seq.stopped.reason}: {seq.stopped.detail}"
        return True

    def report(self) -> dict[str, Any]:
        """The status topic's content (JSON-able)."""
        s = self.status
        doc: dict[str, Any] = {"state": self.state, "reason": self.reason, "phase": self.phase,
                               "obstacles": self.n_obstacles,
                               "safe_stop": None if self.phases.stopped is None else self.phases.stopped.to_json()}
        if s is not None:
            doc.update(code=int(s.code), code_name=s.code.name, message=s.message, culprits=list(s.culprits),
                       errors={"left_position": s.left_position_error, "left_orientation": s.left_orientation_error,
                               "right_position": s.right_position_error,
                               "right_orientation": s.right_orientation_error,
                               "relative_position": s.relative_position_error,
                               "relative_orientation": s.relative_orientation_error})
        return doc


def steady() -> float:
    return time.monotonic()


__all__ = ["START_TOLERANCE", "Obstacle", "TaskSequencer"]
