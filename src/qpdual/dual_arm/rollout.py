"""Roll-out: learned skills as the controller's absolute and relative skill sources.

The paper's second stage ("Framework for Robust Dual-arm Manipulation"): each absolute
skill :math:`\\mathcal{S}_a` rolls out ``eq:dmp_1_c`` and gives the object-frame velocity
:math:`\\dot x_{o_j}`; each relative skill :math:`\\mathcal{S}_r` gives the hands'
velocities :math:`\\dot x_{C_i,k}` in the object space; ``eq:merge``
(:class:`qpdual.dual_arm.merge.GraspMerge`, called by the controller) weights and
merges them. This module adapts the learning module's skills to the controller's skill
protocol (:mod:`qpdual.dual_arm.skill_sources`) without either knowing the other:

- :class:`DMPObjectSkill`: the task-dynamics DMP on the object position, with the
  obstacle-avoidance coupling (``eq:oa_main``) added to its acceleration at every tick,
  scaled by the obstacle-avoidance weight :math:`w_{oa}`:
  :math:`\\tau^2 \\ddot y = \\ldots + \\tau^2 w_{oa} \\sum_m R\\,\\dot y\\,\\dot\\theta_m`.
  Obstacles can appear, move and vanish between ticks: read from the controller's
  ``sensors["obstacles"]`` (the same (m, 4) rows the QP's obstacle clearance uses), or
  set explicitly with :meth:`DMPObjectSkill.set_obstacle`.
- :func:`force_closing_speed` / :func:`distance_closing_speed`: the grasp-maintenance
  skills ``eq:grasp_m`` and ``eq:grasp_m_d`` as closing speeds along the grasp axis for
  :class:`qpdual.dual_arm.skill_sources.GraspMaintenance` (their load-aware, sensor-loss
  tolerant combination is :class:`qpdual.dual_arm.grasp_regulation.LoadAwareGrasp`).
- :class:`OpeningMotion`: a scripted change of the hands' separation (approach and release),
  minimum-jerk in time.

Everything here runs without MuJoCo; the sensors come in the ``sensors`` mapping of
:meth:`qpdual.control.controller.DualArmController.step`.
"""

from __future__ import annotations

import math
from typing import Any, Callable, Mapping

import numpy as np

from qpdual.dual_arm.skill_sources import ObjectMotion, minimum_jerk

#: Sensor keys this module reads.
FORCE_KEY = "grasp_force"  # N, mean palm normal force; absent or NaN when not sensed
DISTANCE_KEY = "grasp_distance"  # m, distance from {O} to each contact point (D_r)
#: (m, 4) rows [x, y, z, radius] (m, root frame); the controller's key (controller.OBSTACLES_KEY).
OBSTACLES_KEY = "obstacles"


class DMPObjectSkill:
    """Absolute skill: a position DMP (3-D) rolled out on the object frame's position.

    ``dmp``: a fitted :class:`qpdual.skills.dmp.DMP` with 3 dimensions (or an object with
    its ``prepare``, ``reset``, ``set_goal``, ``step``, ``y``, ``yd``); ``avoidance``: an
    :class:`qpdual.skills.obstacle_avoidance.ObstacleAvoidance` or ``None``;
    ``max_obstacles``: obstacle slots (positions updated in place, no allocation);
    ``rotation``: the object's constant orientation (3x3) while this skill runs.

    The skill is idle (zero velocity, no pose) until :meth:`start`; it then advances the DMP
    by the time elapsed since the previous call, so the controller's tick defines the rate.

    Obstacles (one source of truth): until :meth:`set_obstacle` is called, every tick reads
    ``sensors["obstacles"]`` (:data:`OBSTACLES_KEY`, the rows ``[x, y, z, radius]`` (m,
    root frame) the controller's obstacle clearance keeps the arms away from; an all-NaN
    row is an empty slot): the first ``max_obstacles`` finite rows are the coupling's
    point obstacles (eq:oa_main steers around the centres; the radius is the QP's). Once
    :meth:`set_obstacle` is called, the slots it sets are the obstacles and the sensors'
    rows are not read (a caller that places obstacles itself, as the simulation does).
    """

    def __init__(self, dmp: Any, avoidance: Any | None = None, *, max_obstacles: int = 4,
                 rotation: np.ndarray | None = None) -> None:
        if getattr(dmp, "n_dims", 3) != 3:
            raise ValueError(f"dmp: expected a 3-D position DMP, got {dmp.n_dims} dimensions")
        self.dmp = dmp
        dmp.prepare()  # the forcing table built now, not on the transport's first tick
        self.avoidance = avoidance
        self.coupling = None
        if avoidance is not None:
            self.coupling = avoidance.coupling_for(np.zeros((max_obstacles, 3)))
            self.coupling.active[:] = False
        #: :math:`w_{oa}`: weight of the obstacle-avoidance coupling (set per phase).
        self.avoidance_weight = 1.0
        self.rotation = np.eye(3) if rotation is None else np.asarray(rotation, dtype=float)
        self._running = False
        self._t: float | None = None
        self._velocity = np.zeros(6)
        self._coupling_acc = [0.0, 0.0, 0.0]
        self._obstacles_set = False  # set_obstacle called: the sensors' rows are not read

    @property
    def running(self) -> bool:
        return self._running

    def start(self, t: float, start, goal, tau: float) -> None:
        """Begin a roll-out at time ``t`` (s) from ``start`` to ``goal`` (3,) m over ``tau`` s."""
        self.dmp.reset(np.asarray(start, dtype=float), np.asarray(goal, dtype=float), tau=tau)
        self._t = float(t)
        self._running = True

    def stop(self) -> None:
        self._running = False
        self._velocity[:] = 0.0

    def set_goal(self, goal) -> None:
        """Move the goal mid-run (the DMP filters it: no jump)."""
        self.dmp.set_goal(np.asarray(goal, dtype=float))

    def set_obstacle(self, slot: int, position) -> None:
        """Obstacle ``slot`` is at ``position`` (3,) m; ``None`` removes it. From the first
        call on, ``sensors["obstacles"]`` is no longer read (see the class docstring)."""
        self._obstacles_set = True
        if self.coupling is None:
            return
        if position is None:
            self.coupling.active[slot] = False
        else:
            self.coupling.obstacles[slot] = position
            self.coupling.active[slot] = True

    def _read_obstacles(self, rows) -> None:
        """The coupling's slots from ``sensors["obstacles"]`` rows (validated by the
        controller): the first finite rows in order, the other slots inactive."""
        assert self.coupling is not None  # called only with a coupling (object_motion)
        active = self.coupling.active
        active[:] = False
        if rows is None:
            return
        positions = self.coupling.obstacles
        slot = 0
        # (m, 4) rows [x, y, z, radius] or (m, 7) with the velocity appended: the centres
        for row in np.atleast_2d(np.asarray(rows, dtype=float)):
            if slot == len(active):
                break
            if np.isfinite(row).all():
                positions[slot] = row[:3]
                active[slot] = True
                slot += 1

    def object_motion(self, t: float, sensors: Mapping[str, Any]) -> ObjectMotion:
        if not self._running:
            return ObjectMotion(self._velocity.copy())
        assert self._t is not None  # start() set it
        dt = t - self._t
        self._t = t
        dmp = self.dmp
        if not self._obstacles_set and self.coupling is not None and sensors:
            self._read_obstacles(sensors.get(OBSTACLES_KEY))
        if dt > 0.0:
            acc = None
            w = self.avoidance_weight
            # (with the kernel, inactive slots add exactly 0: no per-tick numpy reduction)
            if self.coupling is not None and w != 0.0 and (
                    self.coupling.kernels is not None or self.coupling.active.any()):
                c = self.coupling.coupling(dmp._y, dmp._yd)  # the DMP's float lists
                acc = self._coupling_acc
                acc[0], acc[1], acc[2] = w * c[0], w * c[1], w * c[2]
            dmp.step(dt, coupling_acc=acc)
        self._velocity[:3] = dmp.yd
        return ObjectMotion(self._velocity.copy(), dmp.y.copy(), self.rotation)


def force_closing_speed(skill: Any, fallback: Callable[[float, Mapping[str, Any]], float] | None = None
                        ) -> Callable[[float, Mapping[str, Any]], float]:
    """``eq:grasp_m`` as a closing speed (m/s): :math:`K (F_d - F_r)` on ``sensors[FORCE_KEY]``.

    When the force is not sensed (key absent or NaN) ``fallback`` runs instead (the paper's
    distance-based variant), or the hands hold still.
    """

    def closing_speed(t: float, sensors: Mapping[str, Any]) -> float:
        force = sensors.get(FORCE_KEY)
        if force is None or not math.isfinite(force):
            return fallback(t, sensors) if fallback is not None else 0.0
        return skill.velocity(float(force))

    return closing_speed


def distance_closing_speed(skill: Any) -> Callable[[float, Mapping[str, Any]], float]:
    """``eq:grasp_m_d`` as a closing speed (m/s): :math:`2 K (D_r - D_d)` for both hands.

    The hands close by twice each contact's speed (both move toward {O}).
    """

    def closing_speed(t: float, sensors: Mapping[str, Any]) -> float:
        distance = sensors.get(DISTANCE_KEY)
        if distance is None or not math.isfinite(distance):
            return 0.0
        return 2.0 * skill.velocity(float(distance))

    return closing_speed


class OpeningMotion:
    """A scripted change ``delta`` (m, > 0 opens) of the hands' separation over ``duration`` s,
    minimum-jerk from ``start_time``: closing speed :math:`-\\delta\\,\\dot\\sigma(s)/T`."""

    def __init__(self) -> None:
        self.delta = 0.0
        self.duration = 1.0
        self.start_time = 0.0

    def schedule(self, start_time: float, delta: float, duration: float) -> None:
        if not duration > 0:
            raise ValueError(f"duration: expected > 0 s, got {duration}")
        self.start_time, self.delta, self.duration = float(start_time), float(delta), float(duration)

    def __call__(self, t: float, sensors: Mapping[str, Any]) -> float:
        _, rate = minimum_jerk((t - self.start_time) / self.duration)
        return -self.delta * rate / self.duration


class LinearObjectMotion:
    """Absolute skill: the object frame moves by ``displacement`` (3,) m over ``duration`` s
    with minimum jerk (the retreat after release). Velocity only; the controller integrates."""

    def __init__(self) -> None:
        self.displacement = np.zeros(3)
        self.duration = 1.0
        self.start_time = math.inf
        self._velocity = np.zeros(6)

    def schedule(self, start_time: float, displacement, duration: float) -> None:
        self.start_time = float(start_time)
        self.displacement = np.asarray(displacement, dtype=float)
        self.duration = float(duration)

    def object_motion(self, t: float, sensors: Mapping[str, Any]) -> ObjectMotion:
        _, rate = minimum_jerk((t - self.start_time) / self.duration)
        self._velocity[:3] = (rate / self.duration) * self.displacement
        return ObjectMotion(self._velocity.copy())
