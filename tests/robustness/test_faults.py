"""Fault injection in closed loop (real MuJoCo, real Pinocchio + DAQP); each test's name
states the outcome it proves.

Faults: force-sensor dropout, noise and bias (``RunOptions.force_fault``); pushes on the
parcel and on an arm mid-transport (``xfrc_applied`` from ``RunOptions.on_tick``); an
obstacle right in front of the parcel or sitting on the goal; a goal out of reach;
joint-limit saturation; solver failures raised from inside the backend's QP call. Every
test also checks the one invariant that holds whatever happens: no NaN command, ever
(the servo references in ``data.ctrl`` are finite at every tick).

The physical joints overshoot their limits by up to ~0.6 deg at the end of some runs (a
known servo issue being fixed elsewhere): the tests here judge the *commanded* positions
against the limits, exactly, and only bound the measured overshoot.
"""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np
import pytest

import qpdual.control.backends.pinocchio_qp as pinocchio_qp
from qpdual.control.controller import StatusCode
from qpdual.control.qp import SolverFailedError
from qpdual.evaluation import compute_metrics
from qpdual.robot import icub
from qpdual.sim.closed_loop import ClosedLoop, RunOptions
from qpdual.sim.runner import load_skills
from qpdual.sim.sensing import ForceFault
from qpdual.sim.tasks import Obstacle, ObstacleEvent, Pose, load_task

LOWER, UPPER = icub.joint_limits()
#: Bound on the measured (not commanded) joint overshoot, known servo issue (module doc).
MEASURED_OVERSHOOT = math.radians(1.0)


class CommandMonitor:
    """``on_tick`` hook: checks the tick's command (servo references) and applies an
    optional push ``(body, wrench, t_start, t_end)``."""

    def __init__(self, push: tuple[str | None, tuple[float, ...], float, float] | None = None) -> None:
        self.push = push
        self.ticks = 0
        self.nan_ticks = 0
        self.outside_limits = 0
        self._body: int | None = None

    def __call__(self, loop: ClosedLoop, t: float) -> None:
        scene = loop.scene
        self.ticks += 1
        if not np.all(np.isfinite(scene.data.ctrl)):
            self.nan_ticks += 1
        q_command = scene.data.ctrl[scene.actuator_index]
        if np.any(q_command < LOWER) or np.any(q_command > UPPER):
            self.outside_limits += 1
        if self.push is not None:
            body, wrench, t0, t1 = self.push
            if self._body is None:
                self._body = (scene.parcel_body if body is None
                              else mujoco.mj_name2id(scene.model, mujoco.mjtObj.mjOBJ_BODY, body))
                assert self._body >= 0, body
            scene.data.xfrc_applied[self._body] = wrench if t0 <= t < t1 else 0.0


def run(library, task, monitor: CommandMonitor | None = None, **options):
    task = load_task(task) if isinstance(task, str) else task
    monitor = monitor or CommandMonitor()
    loop = ClosedLoop(task, load_skills(task, library), RunOptions(on_tick=monitor, **options))
    result = loop.run()
    log = result.log
    assert monitor.ticks == log.size
    assert monitor.nan_ticks == 0, "a NaN command"
    assert monitor.outside_limits == 0, "a commanded position outside the joint limits"
    assert np.all(np.isfinite(log.q))
    assert log.joint_margin.min() > -MEASURED_OVERSHOOT
    return task, result, compute_metrics(log), monitor


def assert_placed(result, metrics) -> None:
    log = result.log
    assert metrics.success, metrics["goal_position_error"].value  # within 1 cm and 5 deg, never dropped
    assert not log.dropped.any()
    assert log.metadata.extra["safe_stop"] is None
    assert metrics["slip_max"].value <= 0.005


# ---------------------------------------------------------------------------- force sensor
def test_force_dropout_30_percent_falls_back_to_distance_grasping_and_still_places(library):
    """30 % of each palm's readings lost at random: with one palm lost the other one regulates
    (p = 2 * 0.3 * 0.7 = 0.42), with both lost (p = 0.09) eq:grasp_m_d squeezes instead;
    the parcel is placed within 1 cm, never dropped, slips < 5 mm."""
    task, result, metrics, _ = run(library, "pick_and_place", force_fault=ForceFault(dropout_probability=0.3, seed=1))
    log = result.log
    held = log.phase_mask("grasp", "transport", "place")
    fallback = log.metadata.extra["force_fallback_ticks"]
    single = log.metadata.extra["force_single_palm_ticks"]
    # counted per palm since the grasp skill uses the palm still sensed (was: any loss = fallback)
    assert 0.05 * held.sum() < fallback < 0.14 * held.sum()
    assert 0.34 * held.sum() < single < 0.50 * held.sum()
    assert_placed(result, metrics)


def test_force_noise_of_1_newton_keeps_the_grasp_and_the_force_band(library):
    """Gaussian noise of 1 N std (1/8 of F_d) on both palms: placed, force in band >= 99 %."""
    _, result, metrics, _ = run(library, "pick_and_place", force_fault=ForceFault(noise_std=1.0, seed=2))
    assert_placed(result, metrics)
    assert result.log.metadata.extra["force_fallback_ticks"] == 0
    assert metrics["force_in_band_fraction"].value >= 0.99


@pytest.mark.parametrize("bias", [3.0, (-2.0, 2.0)], ids=["plus_3N_both", "minus_2N_plus_2N"])
def test_force_bias_shifts_the_squeeze_but_the_grasp_still_holds(library, bias):
    """A biased sensor (the controller regulates the *sensed* force to F_d): the true force
    shifts by the bias, the grasp still holds and the parcel is placed."""
    _, result, metrics, _ = run(library, "pick_and_place", force_fault=ForceFault(bias=bias))
    assert_placed(result, metrics)
    log = result.log
    transport = log.phase_mask("transport")
    mean_force = log.contact_force[transport].mean()
    desired = log.metadata.desired_force
    mean_bias = float(np.mean(bias))
    # the mean true force sits below F_d by about the mean bias (within 1.5 N)
    assert abs(mean_force - (desired - mean_bias)) < 1.5, (mean_force, desired, mean_bias)


# ---------------------------------------------------------------------------- pushes
def test_sideways_push_of_5N_on_the_parcel_mid_transport_is_held(library):
    """5 N along +y on the parcel for 0.2 s mid-transport: the grasp holds, placed."""
    monitor = CommandMonitor((None, (0.0, 5.0, 0.0, 0.0, 0.0, 0.0), 2.5, 2.7))
    _, result, metrics, _ = run(library, "pick_and_place", monitor)
    assert_placed(result, metrics)


def test_5N_push_down_on_the_parcel_mid_transport_is_held_below_the_slip_stop(library):
    """5 N down on the parcel for 0.2 s mid-transport (on top of its 2.9 N weight): the
    palms hold it; it creeps (measured ~5 mm) but stays under the 1 cm slip stop; placed."""
    monitor = CommandMonitor((None, (0.0, 0.0, -5.0, 0.0, 0.0, 0.0), 2.5, 2.7))
    _, result, metrics, _ = run(library, "pick_and_place", monitor)
    assert metrics.success and not result.log.dropped.any()
    assert result.log.metadata.extra["safe_stop"] is None
    assert metrics["slip_max"].value < 0.01


@pytest.mark.parametrize("force_z", [-30.0, -60.0], ids=["30N_down", "60N_down"])
def test_hard_push_down_on_the_parcel_slips_and_the_robot_stops_safely(library, force_z):
    """A hard push down on the parcel for 0.2 s mid-transport (t = 2.5 s) beats the
    friction of the palms: the slip monitor catches it within the push and the robot
    stops where it is; the run reports ``safe_stop: slip``."""
    monitor = CommandMonitor((None, (0.0, 0.0, force_z, 0.0, 0.0, 0.0), 2.5, 2.7))
    _, result, metrics, _ = run(library, "pick_and_place", monitor)
    stop = result.log.metadata.extra["safe_stop"]
    assert stop is not None and stop["reason"] == "slip"
    assert 2.5 <= stop["t"] <= 2.7
    assert not metrics.success
    # after the stop the absolute skills are off: the hands stay put (< 2 cm of motion)
    log = result.log
    after = log.t > stop["t"] + 0.2
    assert np.ptp(log.hand_position[after], axis=0).max() < 0.02


def test_20N_push_back_on_the_left_forearm_mid_transport_is_absorbed_and_the_chain_recovers(library):
    """20 N toward the robot on the left forearm (``l_wrist_prosup_link``) for 0.2 s: the
    stiff servos absorb it, the chain opens < 4 mm (measured 2.5 mm), back within 2 mm
    0.3 s later, slip < 5 mm, placed."""
    monitor = CommandMonitor(("l_wrist_prosup_link", (20.0, 0.0, 0.0, 0.0, 0.0, 0.0), 2.5, 2.7))
    _, result, metrics, _ = run(library, "pick_and_place", monitor)
    assert_placed(result, metrics)
    log = result.log
    after = (log.t >= 3.0) & np.isfinite(log.chain_position_err)
    assert metrics["chain_position_error_max"].value < 0.004
    assert after.sum() > 50 and log.chain_position_err[after].max() <= 0.002


def test_60N_push_down_on_the_left_forearm_bends_the_chain_by_1cm_then_recovers_and_places(library):
    """60 N down on the left forearm for 0.2 s (6x the squeeze): the arm gives, the closed
    chain opens by up to ~1 cm (measured 9.5 mm) during the push, the grasp holds (slip
    < 5 mm, no safe stop), the chain is back within 2 mm 0.3 s after it, placed."""
    monitor = CommandMonitor(("l_wrist_prosup_link", (0.0, 0.0, -60.0, 0.0, 0.0, 0.0), 2.5, 2.7))
    _, result, metrics, _ = run(library, "pick_and_place", monitor)
    assert_placed(result, metrics)
    log = result.log
    during = (log.t >= 2.5) & (log.t < 2.8)
    after = (log.t >= 3.0) & np.isfinite(log.chain_position_err)
    assert 0.002 < np.nanmax(log.chain_position_err[during]) < 0.015
    assert after.sum() > 50 and log.chain_position_err[after].max() <= 0.002


# ---------------------------------------------------------------------------- obstacles
def test_obstacle_appearing_1cm_in_front_of_the_parcel_mid_transport_is_avoided(library):
    """The bundled scene: a 3 cm sphere 1 cm in front of the parcel 0.6 s into the
    transport. The avoidance skill bends the path: no contact, placed."""
    _, result, metrics, _ = run(library, "pick_and_place_obstacle")
    assert_placed(result, metrics)
    assert metrics["min_clearance"].value > 0.0


def test_obstacle_appearing_1cm_in_front_at_transport_start_is_never_touched_and_the_robot_stops_safely(library):
    """The same sphere 1 cm in front, but 0.2 s into the transport, where the parcel is
    still at its start: the obstacle-avoidance skill alone would let the parcel touch it
    (measured -1.4 mm before the QP's clearance constraint existed); with the parcel kept
    clear inside the QP the obstacle is never touched (measured 8.5 mm), the hands cannot
    follow the skill, and the robot stops safely (``unreachable``) with the parcel held."""
    base = load_task("pick_and_place_obstacle")
    ball = Obstacle("ball", "sphere", (0.03,), (ObstacleEvent(1.7, "appear", (-0.38, -0.07, -0.02)),))
    _, result, metrics, _ = run(library, dataclasses.replace(base, obstacles=(ball,)))
    stop = result.log.metadata.extra["safe_stop"]
    assert stop is not None and stop["reason"] == "unreachable"
    assert metrics["min_clearance"].value > 0.0
    assert not result.log.dropped.any()


def test_obstacle_sitting_on_the_goal_stops_the_robot_safely_before_the_goal(library):
    """A 3 cm sphere resting on the table at the goal (the parcel travels 0.2 m, the ball
    is clear of it at the start): the QP keeps the parcel off it (measured 1.5 mm at the
    closest), the parcel cannot reach the goal, and the robot stops safely
    (``unreachable``) short of it, the parcel still held."""
    base = load_task("pick_and_place_obstacle")
    task = dataclasses.replace(base, parcel=dataclasses.replace(base.parcel, start=Pose((-0.28, -0.10, -0.03))),
                               goal=Pose((-0.28, 0.10, -0.03)),
                               obstacles=(Obstacle("ball", "sphere", (0.03,),
                                                   (ObstacleEvent(0.5, "appear", (-0.28, 0.10, -0.05)),)),))
    _, result, metrics, _ = run(library, task)
    stop = result.log.metadata.extra["safe_stop"]
    assert stop is not None and stop["reason"] == "unreachable"
    assert task.phase("transport").start < stop["t"] < task.phase("place").end
    assert metrics["goal_position_error"].value > 0.03
    assert metrics["min_clearance"].value > 0.0
    assert not result.log.dropped.any()


# ---------------------------------------------------------------------------- reach and limits
def test_goal_out_of_reach_stops_at_the_limit_and_reports_unreachable(library):
    """A goal 0.30 m to the right (the two-hand workspace ends at ~0.12 m), with the check
    before the run turned off (it refuses this task: tests/robustness/test_outcomes.py), so
    that the runtime safety net is what is tested: the hands fall behind their references,
    the controller reports TRACKING_DEGRADED, and after 0.3 s the closed loop stops safely
    with ``unreachable``; the parcel stays held."""
    base = load_task("pick_and_place")
    task = dataclasses.replace(base, goal=Pose((-0.28, 0.30, -0.03)))
    _, result, metrics, _ = run(library, task, check_targets=False)
    log = result.log
    stop = log.metadata.extra["safe_stop"]
    assert stop is not None and stop["reason"] == "unreachable"
    assert task.phase("transport").start < stop["t"] < task.phase("place").end
    assert np.any(log.status == StatusCode.TRACKING_DEGRADED)
    assert not log.dropped.any()
    # stopped at the limit: the parcel got part of the way (> 5 cm), not to the goal
    travelled = log.parcel_position[-1, 1] - base.parcel.start.position[1]
    assert 0.05 < travelled < 0.30


def test_raise_far_above_the_workspace_saturates_joints_with_commands_inside_the_limits(library):
    """Raising the parcel to z = 0.45 m drives joints to their limits (measured: both
    wrist yaws): every commanded position stays inside the limits (checked each tick), no NaN,
    and the run stops safely with ``unreachable`` (the check before the run, which refuses
    this goal, turned off)."""
    base = load_task("pick_and_raise")
    task = dataclasses.replace(base, goal=Pose((-0.26, 0.0, 0.45)))
    _, result, metrics, monitor = run(library, task, check_targets=False)
    log = result.log
    stop = log.metadata.extra["safe_stop"]
    assert stop is not None and stop["reason"] == "unreachable"
    at_limit = [icub.JOINT_NAMES[j] for j in range(len(LOWER))
                if min(log.q[-1, j] - LOWER[j], UPPER[j] - log.q[-1, j]) < math.radians(2.0)]
    assert len(at_limit) >= 2, at_limit
    assert not log.dropped.any()


# ---------------------------------------------------------------------------- solver failure
class FailingSolve:
    """Wraps the backend's real ``solve_qp``: raises the solver's own failure type on the
    calls of a time window (the first call of a tick only, or every call)."""

    def __init__(self, real, window: tuple[float, float], every_call: bool) -> None:
        self.real, self.window, self.every_call = real, window, every_call
        self.t = -1.0
        self.failed = 0
        self._tick_seen = None

    def hook(self, loop: ClosedLoop, t: float) -> None:
        self.t = round(t + loop.dt, 9)  # the next tick's time: the next solve belongs to it

    def __call__(self, problem, *args, **kwargs):
        first_of_tick = self._tick_seen != self.t
        self._tick_seen = self.t
        if self.window[0] <= self.t < self.window[1] and (self.every_call or first_of_tick):
            self.failed += 1
            raise SolverFailedError("injected: daqp exit flag -3 (iteration limit)", problem=problem, solver="daqp")
        return self.real(problem, *args, **kwargs)


class SolverFaultMonitor(CommandMonitor):
    def __init__(self, failing: FailingSolve) -> None:
        super().__init__()
        self.failing = failing

    def __call__(self, loop: ClosedLoop, t: float) -> None:
        super().__call__(loop, t)
        self.failing.hook(loop, t)


def test_solver_failure_on_10_ticks_runs_the_softened_fallback_and_the_task_succeeds(library, monkeypatch):
    """The first QP of each tick fails for 0.1 s mid-transport: the controller re-solves
    with the closed chain as a weighted task (CLOSED_CHAIN_SOFTENED on exactly those
    ticks); the parcel is placed."""
    failing = FailingSolve(pinocchio_qp.solve_qp, (2.5, 2.6), every_call=False)
    monkeypatch.setattr(pinocchio_qp, "solve_qp", failing)
    _, result, metrics, _ = run(library, "pick_and_place", SolverFaultMonitor(failing))
    log = result.log
    window = (log.t >= 2.5 - 1e-9) & (log.t < 2.6 - 1e-9)
    assert failing.failed == window.sum() == 10
    assert np.all(log.status[window] == StatusCode.CLOSED_CHAIN_SOFTENED)
    assert not np.any(log.status[~window] == StatusCode.CLOSED_CHAIN_SOFTENED)
    assert_placed(result, metrics)


def test_solver_failing_twice_per_tick_brakes_to_a_safe_stop_without_nan(library, monkeypatch):
    """Both the QP and its softened retry fail for 0.05 s mid-transport: SAFE_STOP on those
    ticks, the command brakes smoothly (finite, inside the limits), and the loop resumes
    when the solver recovers: the parcel is still held and placed."""
    failing = FailingSolve(pinocchio_qp.solve_qp, (2.5, 2.55), every_call=True)
    monkeypatch.setattr(pinocchio_qp, "solve_qp", failing)
    _, result, metrics, _ = run(library, "pick_and_place", SolverFaultMonitor(failing))
    log = result.log
    window = (log.t >= 2.5 - 1e-9) & (log.t < 2.55 - 1e-9)
    assert window.sum() == 5 and failing.failed == 10
    assert np.all(log.status[window] == StatusCode.SAFE_STOP)
    assert np.all(log.status[~window] < StatusCode.SAFE_STOP)
    assert not log.dropped.any()
    assert_placed(result, metrics)
